"""CAN frames as FMI 2.0 Integer signals.

FMI 2.0 has no binary type and pythonfmu no FMI 3.0 clocks, so a frame travels between
FMUs as Integers: a running `count` (a new frame whenever it changes), the 8 data bytes
as two little-endian 32-bit words `data_lo` (bytes 0-3) and `data_hi` (bytes 4-7), and,
where the receiver needs it, `time_s`, the simulation time at which the frame's end of
frame reached the receivers. The identifier is fixed per variable and the length comes
with it from the DBC, so neither is sent.

FMI Integers are signed 32-bit: a word is carried in two's complement.
"""

from __future__ import annotations

import struct

_WORDS = struct.Struct("<ii")
FRAME_BYTES = 8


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


def _int32(word: int) -> int:
    # a master may hand back an unsigned reading of the same 32 bits
    word = int(word) & 0xFFFFFFFF
    return word - (1 << 32) if word & 0x80000000 else word


def signal_names(prefix: str, with_time: bool = False) -> tuple[str, ...]:
    """The variable names of one frame slot: prefix_count, prefix_data_lo, prefix_data_hi
    (and prefix_time_s)."""
    names = (f"{prefix}_count", f"{prefix}_data_lo", f"{prefix}_data_hi")
    return names + ((f"{prefix}_time_s",) if with_time else ())
