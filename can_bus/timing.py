"""How long a CAN frame occupies the bus: its exact bit sequence, stuff bits included.

Classic CAN (ISO 11898-1 CAN 2.0 data and remote frames). Bit stuffing covers SOF to the
end of the CRC sequence: after five equal bits the transmitter inserts one complementary
bit, and that stuff bit counts towards the next run. A run that reaches five on the last
CRC bit still gets its stuff bit, before the CRC delimiter (can-utils' canframelen.c
counts it the same way).

"Bits on the wire" always include the 3-bit interframe space, as can-utils' canbusload
does: back-to-back frames cannot be closer than that, so the IFS is bus time a frame
uses up even though it carries nothing. The unstuffed length is then 47 + 8n bits for an
11-bit id and 67 + 8n for a 29-bit id (Davis et al. 2007, Real-Time Systems 35(3)).

CAN FD (ISO 11898-1:2015 FD frames, the ISO CRC): see `fd_frame_bits`.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Iterable, Sequence
from typing import NamedTuple

CRC15_POLY = 0x4599
CRC17_POLY = 0x1685B
CRC21_POLY = 0x102899

STD_ID_MAX = 0x7FF
# classic CAN (ISO 11898): the bitrates every runtime of the package accepts
CLASSIC_BITRATE_MIN_BPS = 10_000
CLASSIC_BITRATE_MAX_BPS = 1_000_000
EXT_ID_MAX = 0x1FFFFFFF
CLASSIC_MAX_BYTES = 8

# CRC delimiter, ACK slot, ACK delimiter, 7-bit EOF, 3-bit IFS: never stuffed.
CLASSIC_TRAILER_BITS = 1 + 1 + 1 + 7 + 3
# ACK slot, ACK delimiter, EOF, IFS; the FD CRC delimiter is counted separately because
# the bit rate switches back inside it.
FD_TRAILER_BITS = 1 + 1 + 7 + 3
# Bits covered by stuffing, less the data: SOF, id, RTR, IDE, r0, DLC, CRC-15 (Davis's g).
_STUFFED_OVERHEAD_BITS = {False: 34, True: 54}

FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
# Padding an FD payload up to the next valid length: what SocketCAN leaves in a zeroed
# canfd_frame. The value matters only through the stuff bits it causes.
FD_PADDING_BYTE = 0x00
# ISO 11898-1:2015 codes the stuff count (mod 8) in Gray code so a single bit error in
# the count changes it by one.
_GRAY3 = (0b000, 0b001, 0b011, 0b010, 0b110, 0b111, 0b101, 0b100)


def check_frame(frame_id: int, n_bytes: int, extended: bool = False, max_bytes: int = CLASSIC_MAX_BYTES) -> None:
    """ValueError unless frame_id fits the id format and n_bytes the frame."""
    id_max = EXT_ID_MAX if extended else STD_ID_MAX
    if not 0 <= frame_id <= id_max:
        raise ValueError(f"frame id {frame_id:#x} does not fit {'29' if extended else '11'} bits")
    if not 0 <= n_bytes <= max_bytes:
        raise ValueError(f"{n_bytes} data bytes; a frame carries 0..{max_bytes}")


def _crc(bits: Iterable[int], width: int, poly: int, init: int = 0) -> int:
    top = 1 << (width - 1)
    mask = (1 << width) - 1
    crc = init
    for bit in bits:
        feedback = bool(crc & top) != bool(bit)
        crc = (crc << 1) & mask
        if feedback:
            crc ^= poly
    return crc


def crc15(bits: Iterable[int]) -> int:
    """CRC-15 of classic CAN (poly 0x4599, init 0, MSB first) over a sequence of 0/1 bits."""
    return _crc(bits, 15, CRC15_POLY)


def _crc15_table() -> tuple[int, ...]:
    return tuple(_crc(((byte >> (7 - i)) & 1 for i in range(8)), 15, CRC15_POLY, 0) for byte in range(256))


# Busload runs this for every frame of a log, hundreds of thousands of them: a table
# makes it one look-up per byte instead of eight loop turns.
_CRC15_TABLE = _crc15_table()


def _crc15_of_int(value: int, n_bits: int) -> int:
    # Leading zeros leave a zero-initialised CRC at zero, so padding the message at the
    # front to whole bytes does not change it.
    crc = 0
    table = _CRC15_TABLE
    for byte in value.to_bytes((n_bits + 7) // 8, "big"):
        crc = table[((crc >> 7) ^ byte) & 0xFF] ^ ((crc << 8) & 0x7FFF)
    return crc


def insert_stuff_bits(bits: Sequence[int]) -> list[int]:
    """bits with a complementary bit after every five equal consecutive bits, stuff bits
    counting towards the next run, including a stuff bit after the very last bit."""
    out: list[int] = []
    last, run = None, 0
    for bit in bits:
        out.append(bit)
        run = run + 1 if bit == last else 1
        last = bit
        if run == 5:
            last = 1 - bit
            out.append(last)
            run = 1
    return out


# Only runs of four or more equal bits can end in a stuff bit (four when a stuff bit of
# their value precedes them), and this pattern matches exactly those runs, whole.
_LONG_RUN_RE = re.compile(r"0{4,}|1{4,}")


def _count_stuff_bits(bit_string: str) -> int:
    # Run arithmetic instead of a per-bit loop (busload counts every frame of a log): a
    # run of L equal bits that starts with c bits of its value already counted (c = 1
    # right after a stuff bit, which has the run's value) gets floor((L + c) / 5) stuff
    # bits and hands c = 1 on when its last bit was stuffed. insert_stuff_bits is the
    # per-bit reference.
    stuffed = carry = 0
    previous_end = -1
    for match in _LONG_RUN_RE.finditer(bit_string):
        start, end = match.span()
        counted = end - start + (carry if start == previous_end else 0)
        stuffed += counted // 5
        carry = 1 if counted % 5 == 0 else 0
        previous_end = end
    return stuffed


def _dlc_code(data: bytes, rtr: bool, dlc: int | None) -> int:
    if dlc is None:
        return len(data)
    if not 0 <= dlc <= 15:
        raise ValueError(f"DLC {dlc} does not fit 4 bits")
    if not rtr and min(dlc, CLASSIC_MAX_BYTES) != len(data):
        raise ValueError(f"DLC {dlc} does not match {len(data)} data bytes")
    return dlc


def _classic_header(frame_id: int, extended: bool, rtr: bool, dlc_code: int) -> tuple[int, int]:
    """SOF .. DLC as (value, n_bits), MSB first."""
    r = int(rtr)
    if extended:
        base, ext = frame_id >> 18, frame_id & 0x3FFFF
        # SOF 0, base id, SRR 1, IDE 1, extended id, RTR, r1 0, r0 0, DLC
        value = (((((base << 2 | 0b11) << 18 | ext) << 1 | r) << 2) << 4) | dlc_code
        return value, 1 + 11 + 1 + 1 + 18 + 1 + 2 + 4
    # SOF 0, id, RTR, IDE 0, r0 0, DLC
    value = (((frame_id << 1 | r) << 2) << 4) | dlc_code
    return value, 1 + 11 + 1 + 2 + 4


def _classic_region(frame_id, data, extended, rtr, dlc) -> tuple[int, int]:
    data = bytes(data)
    if rtr and data:
        raise ValueError("a remote frame has no data field; give its DLC with dlc=")
    dlc_code = _dlc_code(data, rtr, dlc)
    check_frame(frame_id, len(data), extended, CLASSIC_MAX_BYTES)
    header, n_header = _classic_header(frame_id, extended, rtr, dlc_code)
    n_data = 8 * len(data)
    message = (header << n_data) | int.from_bytes(data, "big")
    n_message = n_header + n_data
    crc = _crc15_of_int(message, n_message)
    return (message << 15) | crc, n_message + 15


def stuffing_region(frame_id: int, data: bytes = b"", extended: bool = False, rtr: bool = False,
                    dlc: int | None = None) -> list[int]:
    """The unstuffed bits SOF .. end of the CRC-15 sequence of a classic frame (what bit
    stuffing covers), 0 = dominant. dlc only for a remote frame (no data field)."""
    value, n_bits = _classic_region(frame_id, data, extended, rtr, dlc)
    return [int(c) for c in format(value, f"0{n_bits}b")]


@functools.lru_cache(maxsize=65536)
def _classic_stuff_bits(frame_id: int, data: bytes, extended: bool, rtr: bool, dlc: int | None) -> int:
    value, n_bits = _classic_region(frame_id, data, extended, rtr, dlc)
    return _count_stuff_bits(format(value, f"0{n_bits}b"))


def stuff_bits(frame_id: int, data: bytes = b"", extended: bool = False, rtr: bool = False,
               dlc: int | None = None) -> int:
    """Number of stuff bits a controller inserts into this classic frame."""
    return _classic_stuff_bits(frame_id, bytes(data), bool(extended), bool(rtr), dlc)


def nominal_bits(n_bytes: int, extended: bool = False) -> int:
    """Bits of a classic data frame without stuff bits, IFS included: 47+8n / 67+8n."""
    check_frame(0, n_bytes, extended, CLASSIC_MAX_BYTES)
    return _STUFFED_OVERHEAD_BITS[bool(extended)] + 8 * n_bytes + CLASSIC_TRAILER_BITS


def worst_case_bits(n_bytes: int, extended: bool = False) -> int:
    """Upper bound on the bits of a classic data frame, IFS included (Davis et al. 2007):
    stuff bits after the 5th stuffed-region bit and every 4th after it, floor((g-1)/4) for
    a region of g = 34+8n / 54+8n bits. 135 bits for 8 bytes and an 11-bit id."""
    g = _STUFFED_OVERHEAD_BITS[bool(extended)] + 8 * n_bytes
    return nominal_bits(n_bytes, extended) + (g - 1) // 4


def frame_bits(frame_id: int, data: bytes = b"", extended: bool = False, rtr: bool = False,
               dlc: int | None = None) -> int:
    """Exact bits a classic frame occupies: nominal length + its stuff bits, IFS included.

    A remote frame (rtr=True) has no data field; its DLC (the length requested) still
    goes on the wire and still can cause stuff bits.
    """
    data = bytes(data)
    n_bytes = 0 if rtr else len(data)
    return nominal_bits(n_bytes, extended) + _classic_stuff_bits(frame_id, data, bool(extended), bool(rtr), dlc)


def frame_duration_s(frame_id: int, data: bytes = b"", extended: bool = False, rtr: bool = False,
                     *, bitrate_bps: float, dlc: int | None = None) -> float:
    """Bus time of a classic frame at bitrate_bps, IFS included."""
    _check_bitrate("bitrate_bps", bitrate_bps)
    return frame_bits(frame_id, data, extended, rtr, dlc) / bitrate_bps


def _check_bitrate(name: str, bitrate_bps) -> None:
    if not bitrate_bps > 0:
        raise ValueError(f"{name} must be > 0 (got {bitrate_bps})")


class FdFrameBits(NamedTuple):
    """Bits of an FD frame at the nominal rate, bits at the data rate, and its bus time."""

    arbitration_bits: int
    data_phase_bits: int
    duration_s: float


def fd_length(n_bytes: int) -> int:
    """The smallest valid FD data length holding n_bytes (0..8, 12, 16, 20, 24, 32, 48, 64)."""
    for length in FD_LENGTHS:
        if length >= n_bytes:
            return length
    raise ValueError(f"{n_bytes} data bytes; an FD frame carries 0..64")


def fd_dlc(length: int) -> int:
    """The DLC code of a valid FD data length."""
    try:
        return FD_LENGTHS.index(length)
    except ValueError:
        raise ValueError(f"{length} is not an FD data length; use one of {FD_LENGTHS}") from None


def fd_stuff_count_bits(dynamic_stuff_bits: int) -> list[int]:
    """The 4-bit stuff count field: the count mod 8 in Gray code, then its even parity."""
    gray = _GRAY3[dynamic_stuff_bits % 8]
    bits = [(gray >> 2) & 1, (gray >> 1) & 1, gray & 1]
    return bits + [sum(bits) % 2]


def _bits_of(value: int, n_bits: int) -> list[int]:
    return [(value >> (n_bits - 1 - i)) & 1 for i in range(n_bits)]


def _fd_fields(frame_id: int, data: bytes, extended: bool, brs: bool, esi: bool) -> tuple[list[int], list[int]]:
    """(SOF .. BRS, ESI .. last data bit), unstuffed."""
    if extended:
        arbitration = ([0] + _bits_of(frame_id >> 18, 11) + [1, 1] + _bits_of(frame_id & 0x3FFFF, 18)
                       + [0, 1, 0, int(brs)])  # RRS, FDF, res, BRS
    else:
        arbitration = [0] + _bits_of(frame_id, 11) + [0, 0, 1, 0, int(brs)]  # RRS, IDE, FDF, res, BRS
    control = [int(esi)] + _bits_of(fd_dlc(len(data)), 4)
    payload = [b for byte in data for b in _bits_of(byte, 8)]
    return arbitration, control + payload


def _fd_dynamic_stuffing(bits: Sequence[int]) -> tuple[list[int], list[int]]:
    """The stuffed sequence and, per stuff bit, the index of the original bit it follows.

    A run of five that ends on the last data bit gets no dynamic stuff bit: the fixed
    stuff bit that opens the CRC field follows anyway and is complementary, and the
    stuff count does not count it (ISO 11898-1:2015).
    """
    out: list[int] = []
    after: list[int] = []
    last, run = None, 0
    for i, bit in enumerate(bits):
        out.append(bit)
        run = run + 1 if bit == last else 1
        last = bit
        if run == 5 and i < len(bits) - 1:
            last = 1 - bit
            out.append(last)
            after.append(i)
            run = 1
    return out, after


def fd_crc_field(frame_id: int, data: bytes, extended: bool = False, brs: bool = True,
                 esi: bool = False) -> list[int]:
    """The FD CRC field as sent: fixed stuff bit, stuff count, fixed stuff bit, CRC-17
    (data <= 16 bytes) or CRC-21 with a fixed stuff bit after every 4 bits; no delimiter.

    The CRC follows ISO 11898-1:2015: it covers SOF .. data with the dynamic stuff bits,
    then the stuff count and its parity, but no fixed stuff bit; its register starts with
    a 1 in the top bit. data is padded to the next FD length as in fd_frame_bits.
    """
    data = _fd_payload(data)
    check_frame(frame_id, len(data), extended, 64)
    arbitration, rest = _fd_fields(frame_id, data, extended, brs, esi)
    stuffed, after = _fd_dynamic_stuffing(arbitration + rest)
    count = fd_stuff_count_bits(len(after))
    if len(data) <= 16:
        crc = _crc(stuffed + count, 17, CRC17_POLY, 1 << 16)
        crc_bits = _bits_of(crc, 17)
    else:
        crc = _crc(stuffed + count, 21, CRC21_POLY, 1 << 20)
        crc_bits = _bits_of(crc, 21)
    out: list[int] = []
    for i, bit in enumerate(count + crc_bits):
        if i % 4 == 0:
            out.append(1 - (out[-1] if out else stuffed[-1]))
        out.append(bit)
    return out


def _fd_payload(data: bytes) -> bytes:
    data = bytes(data)
    return data + bytes([FD_PADDING_BYTE]) * (fd_length(len(data)) - len(data))


def _fd_duration_s(arbitration_bits: int, data_phase_bits: int, nominal_bitrate_bps, data_bitrate_bps) -> float:
    return arbitration_bits / nominal_bitrate_bps + (data_phase_bits / data_bitrate_bps if data_phase_bits else 0.0)


def _fd_rates(brs: bool, nominal_bitrate_bps, data_bitrate_bps):
    _check_bitrate("nominal_bitrate_bps", nominal_bitrate_bps)
    if brs:
        if data_bitrate_bps is None:
            raise ValueError("an FD frame with bit rate switch needs data_bitrate_bps")
        _check_bitrate("data_bitrate_bps", data_bitrate_bps)
    return nominal_bitrate_bps, data_bitrate_bps


@functools.lru_cache(maxsize=16384)
def _fd_split(frame_id: int, payload: bytes, extended: bool, brs: bool, esi: bool) -> tuple[int, int]:
    arbitration, rest = _fd_fields(frame_id, payload, extended, brs, esi)
    _, after = _fd_dynamic_stuffing(arbitration + rest)
    # A stuff bit after the BRS bit already goes at the data rate: the rate switches
    # inside BRS.
    stuff_arbitration = sum(1 for i in after if i < len(arbitration) - 1)
    stuff_data = len(after) - stuff_arbitration
    crc_field = (4 + 17 + 6) if len(payload) <= 16 else (4 + 21 + 7)
    return len(arbitration) + stuff_arbitration, len(rest) + stuff_data + crc_field


def fd_frame_bits(frame_id: int, data: bytes, extended: bool = False, brs: bool = True, *,
                  nominal_bitrate_bps: float, data_bitrate_bps: float | None = None,
                  esi: bool = False) -> FdFrameBits:
    """Bits and bus time of an ISO CAN FD data frame: (arbitration_bits, data_phase_bits,
    duration_s).

    Modelled exactly: the FD control bits (RRS, IDE/SRR, FDF, res, BRS, ESI), the FD DLC
    (data padded with FD_PADDING_BYTE up to the next valid length), dynamic stuffing from
    SOF to the last data bit with the real bit values, and the CRC field with its stuff
    count and 6 (CRC-17) or 7 (CRC-21) fixed stuff bits; see fd_crc_field for its
    content, which does not change its length.

    Simplifications. The rate switches at the sample points inside BRS and inside the CRC
    delimiter; here BRS and the CRC delimiter count whole at the nominal rate, so the
    duration is overestimated, by less than 2 * (1/nominal - 1/data bit rate). The ACK
    slot counts as one bit (receivers must accept two in FD, the transmitter sends one).
    With brs=False every bit is at the nominal rate and data_phase_bits is 0.

    arbitration_bits = SOF .. BRS (with their stuff bits) + CRC delimiter, ACK slot,
    ACK delimiter, EOF, IFS; data_phase_bits = ESI .. end of the CRC field.
    """
    nominal_bitrate_bps, data_bitrate_bps = _fd_rates(brs, nominal_bitrate_bps, data_bitrate_bps)
    payload = _fd_payload(data)
    check_frame(frame_id, len(payload), extended, 64)
    arbitration, data_phase = _fd_split(frame_id, payload, bool(extended), bool(brs), bool(esi))
    arbitration += 1 + FD_TRAILER_BITS
    if not brs:
        arbitration, data_phase = arbitration + data_phase, 0
    return FdFrameBits(arbitration, data_phase,
                       _fd_duration_s(arbitration, data_phase, nominal_bitrate_bps, data_bitrate_bps))


def fd_worst_case_bits(n_bytes: int, extended: bool = False, brs: bool = True) -> tuple[int, int]:
    """Upper bound (arbitration_bits, data_phase_bits) of an FD data frame of n_bytes
    (padded to the next FD length), split as in fd_frame_bits.

    Dynamic stuffing covers g = 22+8n (41+8n extended) bits; stuff bits fall at most
    after the 5th bit and every 4th after that, and never after the last data bit, so at
    most floor((g-2)/4), of which at most floor((g_a-2)/4) before the data rate starts
    (g_a = 17 / 36 bits SOF .. BRS). Putting as many as possible in the slower
    arbitration phase bounds the duration too.
    """
    length = fd_length(n_bytes)
    check_frame(0, length, extended, 64)
    g_arbitration = 36 if extended else 17
    g = g_arbitration + 5 + 8 * length
    stuff_total = (g - 2) // 4
    stuff_arbitration = (g_arbitration - 2) // 4
    crc_field = (4 + 17 + 6) if length <= 16 else (4 + 21 + 7)
    arbitration = g_arbitration + stuff_arbitration + 1 + FD_TRAILER_BITS
    data_phase = 5 + 8 * length + (stuff_total - stuff_arbitration) + crc_field
    if not brs:
        return arbitration + data_phase, 0
    return arbitration, data_phase


def fd_worst_case_duration_s(n_bytes: int, extended: bool = False, brs: bool = True, *,
                             nominal_bitrate_bps: float, data_bitrate_bps: float | None = None) -> float:
    """Upper bound on the bus time of an FD data frame of n_bytes."""
    nominal_bitrate_bps, data_bitrate_bps = _fd_rates(brs, nominal_bitrate_bps, data_bitrate_bps)
    arbitration, data_phase = fd_worst_case_bits(n_bytes, extended, brs)
    return _fd_duration_s(arbitration, data_phase, nominal_bitrate_bps, data_bitrate_bps)


def classic_bitrate_problem(bitrate_bps) -> str | None:
    """None for a classic CAN bitrate every runtime accepts, else what is wrong."""
    if isinstance(bitrate_bps, bool) or not isinstance(bitrate_bps, int) \
            or not CLASSIC_BITRATE_MIN_BPS <= bitrate_bps <= CLASSIC_BITRATE_MAX_BPS:
        return (f"classic CAN runs at {CLASSIC_BITRATE_MIN_BPS:,} .. {CLASSIC_BITRATE_MAX_BPS:,} bit/s "
                f"(got {bitrate_bps!r})")
    return None
