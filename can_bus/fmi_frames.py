"""CAN frames as FMI 2.0 Integer signals.

FMI 2.0 has neither a binary type nor FMI 3.0's clocks, so a frame travels between
FMUs as Integers: a running `count` (a new frame whenever it changes), the data bytes
as little-endian 32-bit words and, where the receiver needs it, `time_s`, the
simulation time at which the frame's end of frame reached the receivers. The
identifier is fixed per variable, so it is not sent.

Two slot layouts, chosen per system (the security mode decides which frames it carries):

- classic (data_bytes = 8): `data_lo` (bytes 0-3) and `data_hi` (bytes 4-7); the length
  comes from the DBC with the identifier, the frame is a classic data frame;
- FD (data_bytes = 16, SecOC's secured frames, can_bus.secoc): `data_lo`, `data_hi`,
  `data_w2` (bytes 8-11), `data_w3` (bytes 12-15) and `format`, the frame's data
  length in bits 0-6 with FORMAT_FD (bit 8: a CAN FD frame) and FORMAT_BRS (bit 9: bit
  rate switch): what the receiver needs to rebuild the frame the sender put on the bus
  (a secured id may still carry a shorter classic frame, which its receiver refuses).

FMI Integers are signed 32-bit: a word is carried in two's complement.
"""

from __future__ import annotations

import struct

FRAME_BYTES = 8
FD_FRAME_BYTES = 16
LAYOUTS = (FRAME_BYTES, FD_FRAME_BYTES)
FORMAT_LENGTH_MASK = 0x7F
FORMAT_FD = 1 << 8
FORMAT_BRS = 1 << 9
_WORDS = struct.Struct("<ii")
_WORD_NAMES = ("data_lo", "data_hi", "data_w2", "data_w3")


def pack(data: bytes) -> tuple[int, int]:
    """(data_lo, data_hi) of an 8-byte payload (shorter payloads are zero-padded)."""
    if len(data) > FRAME_BYTES:
        raise ValueError(f"a classic CAN frame has at most 8 data bytes, got {len(data)}")
    return _WORDS.unpack(bytes(data).ljust(FRAME_BYTES, b"\0"))


def unpack(data_lo: int, data_hi: int, length: int = FRAME_BYTES) -> bytes:
    """The first `length` data bytes back from the two words."""
    if not 0 <= length <= FRAME_BYTES:
        raise ValueError(f"a classic CAN frame has 0..8 data bytes, got {length}")
    return _WORDS.pack(_int32(data_lo), _int32(data_hi))[:length]


def pack_words(data: bytes, data_bytes: int = FRAME_BYTES) -> tuple[int, ...]:
    """The data words of a payload in a slot of data_bytes (8: two words, 16: four);
    shorter payloads are zero-padded."""
    _check_layout(data_bytes)
    if len(data) > data_bytes:
        raise ValueError(f"a {data_bytes}-byte frame slot holds at most {data_bytes} data bytes, got {len(data)}")
    n = data_bytes // 4
    return struct.unpack(f"<{n}i", bytes(data).ljust(data_bytes, b"\0"))


def unpack_words(words, length: int) -> bytes:
    """The first `length` data bytes back from the data words."""
    n = len(words)
    if not 0 <= length <= 4 * n:
        raise ValueError(f"{n} data words hold 0..{4 * n} data bytes, got {length}")
    return struct.pack(f"<{n}i", *(_int32(w) for w in words))[:length]


def frame_format(length: int, is_fd: bool = False, bitrate_switch: bool = False) -> int:
    """The `format` word of an FD slot."""
    if not 0 <= length <= FORMAT_LENGTH_MASK:
        raise ValueError(f"a frame length is 0..64 bytes, got {length}")
    return int(length) | (FORMAT_FD if is_fd else 0) | (FORMAT_BRS if bitrate_switch else 0)


def parse_format(word: int) -> tuple[int, bool, bool]:
    """(length, is_fd, bitrate_switch) of a `format` word; a length beyond the slot is
    the caller's to refuse."""
    word = _int32(word) & 0xFFFFFFFF
    return word & FORMAT_LENGTH_MASK, bool(word & FORMAT_FD), bool(word & FORMAT_BRS)


def _int32(word: int) -> int:
    # a master may hand back an unsigned reading of the same 32 bits
    word = int(word) & 0xFFFFFFFF
    return word - (1 << 32) if word & 0x80000000 else word


def _check_layout(data_bytes: int) -> None:
    if data_bytes not in LAYOUTS:
        raise ValueError(f"a frame slot carries 8 (classic) or 16 (FD) data bytes, not {data_bytes}")


def signal_names(prefix: str, with_time: bool = False, data_bytes: int = FRAME_BYTES) -> tuple[str, ...]:
    """The variable names of one frame slot: prefix_count, prefix_data_lo, prefix_data_hi
    (16-byte slots: then prefix_data_w2, prefix_data_w3, prefix_format), and
    prefix_time_s with_time."""
    _check_layout(data_bytes)
    names = (f"{prefix}_count",) + tuple(f"{prefix}_{w}" for w in _WORD_NAMES[:data_bytes // 4])
    if data_bytes > FRAME_BYTES:
        names += (f"{prefix}_format",)
    return names + ((f"{prefix}_time_s",) if with_time else ())


class Slot:
    """The variable names of one frame slot, by role (signal_names' order in `names`)."""

    __slots__ = ("names", "count", "words", "format", "time", "data_bytes")

    def __init__(self, prefix: str, with_time: bool = False, data_bytes: int = FRAME_BYTES):
        self.names = signal_names(prefix, with_time, data_bytes)
        self.data_bytes = data_bytes
        n = data_bytes // 4
        self.count = self.names[0]
        self.words = self.names[1:1 + n]
        self.format = self.names[1 + n] if data_bytes > FRAME_BYTES else None
        self.time = self.names[-1] if with_time else None

    def read(self, obj, classic_length: int) -> tuple[bytes, bool, bool]:
        """(data, is_fd, bitrate_switch) of the frame held in obj's attributes; a classic
        slot's length is classic_length (the DBC's). ValueError for a format whose
        length does not fit the slot."""
        words = [getattr(obj, w) for w in self.words]
        if self.format is None:
            return unpack_words(words, classic_length), False, False
        length, fd, brs = parse_format(getattr(obj, self.format))
        if length > self.data_bytes or (not fd and length > FRAME_BYTES):
            raise ValueError(f"format {getattr(obj, self.format)!r} gives {length} data bytes "
                             f"({'FD' if fd else 'classic'}), beyond the {self.data_bytes}-byte slot")
        return unpack_words(words, length), fd, brs

    def write(self, obj, msg) -> None:
        """Put msg's data (and its format) in obj's attributes; the count is the caller's."""
        for name, word in zip(self.words, pack_words(bytes(msg.data), self.data_bytes)):
            setattr(obj, name, word)
        if self.format is not None:
            setattr(obj, self.format, frame_format(len(msg.data), bool(msg.is_fd), bool(msg.bitrate_switch)))
