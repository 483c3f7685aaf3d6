"""Frame lengths: hand-derived frames, the Davis bounds, and an independent brute force.

The hand derivations below count stuff bits run by run over the stuffing region
(SOF .. CRC-15, 34 + 8n bits with an 11-bit id, 54 + 8n with a 29-bit id): a run of L
equal bits that follows a stuff bit of its own value counts L + 1, else L; it gets one
stuff bit per 5 counted, and if the count is a multiple of 5 its last stuff bit (of the
opposite value) opens the next run. Bits on the wire = region + stuff bits + 13
(CRC delimiter, ACK slot, ACK delimiter, 7 EOF, 3 IFS). The CRC-15 values quoted come
from _reference_crc15, a polynomial long division independent of can_bus.timing.
"""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fmu_setm.can_bus import timing
from fmu_setm.can_bus.timing import (
    crc15,
    fd_crc_field,
    fd_dlc,
    fd_frame_bits,
    fd_length,
    fd_stuff_count_bits,
    fd_worst_case_bits,
    fd_worst_case_duration_s,
    frame_bits,
    frame_duration_s,
    insert_stuff_bits,
    nominal_bits,
    stuff_bits,
    stuffing_region,
    worst_case_bits,
)

# x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1, the CAN generator with its top term.
CAN_GENERATOR = "1100010110011001"


# --- an independent model: strings of '0'/'1', long division, look-back stuffing -------

def _reference_crc15(message: str) -> str:
    """Remainder of message * x^15 divided by the CAN generator (mod-2 long division)."""
    work = list(message + "0" * 15)
    for i in range(len(message)):
        if work[i] == "1":
            for k, g in enumerate(CAN_GENERATOR):
                work[i + k] = "0" if work[i + k] == g else "1"
    return "".join(work[-15:])


def _reference_region(frame_id, data, extended, rtr=False, dlc=None):
    dlc = len(data) if dlc is None else dlc
    r = "1" if rtr else "0"
    if extended:
        head = ("0" + format(frame_id >> 18, "011b") + "11" + format(frame_id & 0x3FFFF, "018b")
                + r + "00" + format(dlc, "04b"))
    else:
        head = "0" + format(frame_id, "011b") + r + "00" + format(dlc, "04b")
    message = head + "".join(format(b, "08b") for b in data)
    return message + _reference_crc15(message)


def _reference_stuffed(region: str) -> str:
    """Append bit by bit; whenever the last five bits sent are equal, send the opposite."""
    out = ""
    for bit in region:
        out += bit
        if out[-5:] == "00000":
            out += "1"
        elif out[-5:] == "11111":
            out += "0"
    return out


def _reference_frame_bits(frame_id, data, extended, rtr=False, dlc=None):
    return len(_reference_stuffed(_reference_region(frame_id, data, extended, rtr, dlc))) + 13


# --- hand-derived frames ----------------------------------------------------------------

def test_id_000_eight_zero_bytes():
    # Region (98 bits): SOF, id, RTR, IDE, r0 = 15 zeros; DLC 1000; 64 zero data bits;
    # CRC-15 = 0x145B = 001010001011011.
    # Runs: 15 zeros -> stuff after the 5th, 10th, 15th: 3; the last (a 1) opens the
    # DLC's 1: 1 + 1 = 2, none. Then 000 + 64 data zeros + the CRC's leading 00 = 69
    # zeros -> 13 (69 = 13 * 5 + 4). The rest of the CRC, 1010001011011, has no run
    # over 3. Stuff bits 16; 98 + 16 + 13 = 127 (nominal 111 + 16).
    assert _reference_crc15("0" * 15 + "1000" + "0" * 64) == format(0x145B, "015b")
    assert stuff_bits(0x000, bytes(8)) == 16
    assert frame_bits(0x000, bytes(8)) == 127


def test_id_7ff_eight_ff_bytes():
    # Region: SOF 0; id 11 ones; RTR, IDE, r0 000; DLC 1 000; 64 ones; CRC-15 = 0x4C89
    # = 100110010001001. Runs: 0 | 11 ones -> stuff after the 5th, 10th: 2 | 000 | 1 |
    # 000 | 64 data ones + the CRC's leading 1 = 65 ones -> 13, the last one after the
    # 65th bit, a 0 that opens the CRC's 00: 1 + 2 = 3, none | 2,2,1,3,1,2,1: none.
    # Stuff bits 15; 111 + 15 = 126.
    assert _reference_crc15("0" + "1" * 11 + "000" + "1000" + "1" * 64) == format(0x4C89, "015b")
    assert stuff_bits(0x7FF, b"\xff" * 8) == 15
    assert frame_bits(0x7FF, b"\xff" * 8) == 126


def test_zero_byte_frame():
    # id 0x000, no data: all 19 bits SOF .. DLC are 0, and a zero-initialised CRC of
    # zeros stays 0, so the region is 34 zeros. A stuff 1 after every 5: floor(34/5) =
    # 6 (34 is no multiple of 5). 47 + 6 = 53.
    assert _reference_crc15("0" * 19) == "0" * 15
    assert frame_bits(0x000, b"") == 53


def test_extended_frame_all_ones_id():
    # id 0x1FFFFFFF, no data: SOF 0; base id 11 ones, SRR 1, IDE 1, id extension 18
    # ones = 31 ones; RTR, r1, r0, DLC 0000 = 7 zeros; CRC-15 = 0x1C88 =
    # 001110010001000. Runs: 0 | 31 ones -> 6 (31 = 6 * 5 + 1) | 7 zeros + the CRC's 00
    # = 9 zeros -> 1 | 3,2,1,3,1,3: none. Stuff bits 7; 67 + 7 = 74.
    assert _reference_crc15("0" + "1" * 31 + "0" * 7) == format(0x1C88, "015b")
    assert frame_bits(0x1FFFFFFF, b"", extended=True) == 74


def test_extended_frame_with_data():
    # id 0x18DAF110 (base 11000110110, extension 101111000100010000), 8 zero bytes.
    # Region 118 bits; CRC-15 = 0x64CD = 110010011001101. The only runs of 4 or more:
    # the extension's last 4 zeros + RTR, r1, r0 = 7 zeros -> 1 (count ends at 2, no
    # carry), then after the DLC's 1 its 000 + 64 data zeros = 67 zeros -> 13 (67 = 13 *
    # 5 + 2). Stuff bits 14; 131 + 14 = 145.
    assert stuff_bits(0x18DAF110, bytes(8), extended=True) == 14
    assert frame_bits(0x18DAF110, bytes(8), extended=True) == 145


def test_remote_frame_stuff_bit_counts_towards_next_run():
    # Remote frame, id 0x000, DLC 8, no data field: SOF + id = 12 zeros, RTR 1, IDE r0
    # 00, DLC 1000, CRC-15 = 0x07C2 = 000011111000010. Runs: 12 zeros -> 2 | 1 | 00 | 1 |
    # the DLC's 000 + the CRC's 0000 = 7 zeros -> 1 | 11111 -> 1, a 0 that opens the next
    # run: 0000 counts 1 + 4 = 5 -> 1, a 1 that opens the next run: 1 counts 2 | 0.
    # Stuff bits 5; 47 + 5 = 52.
    assert _reference_crc15("0" * 12 + "1" + "00" + "1000") == format(0x07C2, "015b")
    assert frame_bits(0x000, b"", rtr=True, dlc=8) == 52


def test_length_formulas():
    # 11-bit id: 47 + 8n, worst 47 + 8n + floor((34 + 8n - 1) / 4); 29-bit: 67 / 54.
    assert (nominal_bits(0), worst_case_bits(0)) == (47, 47 + 33 // 4) == (47, 55)
    assert (nominal_bits(8), worst_case_bits(8)) == (111, 111 + 97 // 4) == (111, 135)
    assert (nominal_bits(0, True), worst_case_bits(0, True)) == (67, 67 + 53 // 4) == (67, 80)
    assert (nominal_bits(8, True), worst_case_bits(8, True)) == (131, 131 + 117 // 4) == (131, 160)
    # 135 bits at 500 kbit/s: 270 us.
    assert worst_case_bits(8) / 500_000 == pytest.approx(270e-6)


def test_frame_duration():
    assert frame_duration_s(0x000, bytes(8), bitrate_bps=500_000) == pytest.approx(127 / 500_000)
    with pytest.raises(ValueError):
        frame_duration_s(0x000, bytes(8), bitrate_bps=0)


def test_crc15_check_value():
    # CRC-15/CAN of the ASCII bytes "123456789": 0x059E (the CRC catalogue's check value).
    bits = [int(c) for c in "".join(format(b, "08b") for b in b"123456789")]
    assert crc15(bits) == 0x059E
    assert int(_reference_crc15("".join(map(str, bits))), 2) == 0x059E


@pytest.mark.parametrize("kwargs", [
    dict(frame_id=0x800, data=b""),                     # 12-bit id as a standard frame
    dict(frame_id=0x20000000, data=b"", extended=True),
    dict(frame_id=0x1, data=bytes(9)),
    dict(frame_id=0x1, data=b"\x00", rtr=True),         # a remote frame has no data
    dict(frame_id=0x1, data=b"\x00", dlc=2),
])
def test_invalid_frames_raise(kwargs):
    with pytest.raises(ValueError):
        frame_bits(**kwargs)


# --- properties ------------------------------------------------------------------------

@st.composite
def classic_frames(draw):
    extended = draw(st.booleans())
    frame_id = draw(st.integers(0, 0x1FFFFFFF if extended else 0x7FF))
    # Plenty of 0x00 / 0xFF: long runs are where stuffing happens.
    data = draw(st.lists(st.sampled_from([0x00, 0xFF, 0x0F, 0xF0]) | st.integers(0, 255), max_size=8))
    return frame_id, bytes(data), extended


@settings(max_examples=300, deadline=None)
@given(classic_frames())
def test_exact_length_against_brute_force_and_bounds(frame):
    frame_id, data, extended = frame
    exact = frame_bits(frame_id, data, extended)
    assert exact == _reference_frame_bits(frame_id, data, extended)
    assert exact == nominal_bits(len(data), extended) + stuff_bits(frame_id, data, extended)
    assert nominal_bits(len(data), extended) <= exact <= worst_case_bits(len(data), extended)
    region = stuffing_region(frame_id, data, extended)
    assert "".join(map(str, region)) == _reference_region(frame_id, data, extended)
    assert crc15(region[:-15]) == int("".join(map(str, region[-15:])), 2)
    assert len(insert_stuff_bits(region)) - len(region) == stuff_bits(frame_id, data, extended)


@settings(max_examples=100, deadline=None)
@given(st.booleans(), st.integers(0, 0x7FF), st.integers(0, 15))
def test_remote_frames_against_brute_force(extended, frame_id, dlc):
    exact = frame_bits(frame_id, b"", extended, rtr=True, dlc=dlc)
    assert exact == _reference_frame_bits(frame_id, b"", extended, rtr=True, dlc=dlc)
    assert exact <= worst_case_bits(0, extended)


# --- CAN FD ----------------------------------------------------------------------------

def test_fd_lengths_and_dlc():
    assert [fd_length(n) for n in (0, 8, 9, 12, 13, 17, 21, 25, 33, 49, 64)] == \
        [0, 8, 12, 12, 16, 20, 24, 32, 48, 64, 64]
    assert [fd_dlc(n) for n in (8, 12, 16, 20, 24, 32, 48, 64)] == list(range(8, 16))
    with pytest.raises(ValueError):
        fd_length(65)
    with pytest.raises(ValueError):
        fd_dlc(10)


def test_fd_stuff_count_is_gray_coded_with_even_parity():
    gray = ["000", "001", "011", "010", "110", "111", "101", "100"]
    for count in range(16):
        bits = fd_stuff_count_bits(count)
        assert "".join(map(str, bits[:3])) == gray[count % 8]
        assert sum(bits) % 2 == 0


@pytest.mark.parametrize("n_bytes, crc_bits, fixed", [(0, 17, 6), (16, 17, 6), (20, 21, 7), (64, 21, 7)])
def test_fd_crc_field_has_fixed_stuff_bits(n_bytes, crc_bits, fixed):
    field = fd_crc_field(0x123, bytes(range(n_bytes)), brs=True)
    assert len(field) == 4 + crc_bits + fixed
    # a fixed stuff bit opens the field and follows every 4 bits, always the complement
    # of the bit before it
    for i in range(5, len(field), 5):
        assert field[i] != field[i - 1]


def test_fd_crc_polynomials_check_values():
    # CRC-17/CAN-FD and CRC-21/CAN-FD of "123456789" with a zero start (the catalogue's
    # parameters): 0x04F03 and 0x0ED841. The ISO CRC differs only in its start value.
    bits = [int(c) for c in "".join(format(b, "08b") for b in b"123456789")]
    assert timing._crc(bits, 17, timing.CRC17_POLY) == 0x04F03
    assert timing._crc(bits, 21, timing.CRC21_POLY) == 0x0ED841


def test_fd_frame_hand_derived():
    # id 0x000, no data, BRS. SOF, id, RRS, IDE = 14 zeros -> 2 stuff bits; FDF 1, res 0,
    # BRS 1: arbitration 17 + 2 bits. ESI 0, DLC 0000: five zeros that end on the last
    # dynamically stuffed bit, so no stuff bit (the CRC field's fixed one follows).
    # Data phase 5 + CRC field 4 + 17 + 6 = 32; nominal rate again: CRC delimiter, ACK,
    # ACK delimiter, EOF, IFS = 13, so arbitration_bits = 19 + 13 = 32.
    # 32 / 500 kbit/s + 32 / 2 Mbit/s = 64 + 16 us.
    bits = fd_frame_bits(0x000, b"", nominal_bitrate_bps=500_000, data_bitrate_bps=2_000_000)
    assert (bits.arbitration_bits, bits.data_phase_bits) == (32, 32)
    assert bits.duration_s == pytest.approx(80e-6)
    # Without BRS the BRS bit is 0: after FDF, res BRS ESI DLC = 7 zeros -> 1 more stuff
    # bit; everything at the nominal rate: 17 + 5 + 3 + 27 + 13 = 65.
    bits = fd_frame_bits(0x000, b"", brs=False, nominal_bitrate_bps=500_000)
    assert (bits.arbitration_bits, bits.data_phase_bits) == (65, 0)
    assert bits.duration_s == pytest.approx(130e-6)


def test_fd_pads_to_the_next_length():
    a = fd_frame_bits(0x123, bytes(9), nominal_bitrate_bps=500_000, data_bitrate_bps=2_000_000)
    b = fd_frame_bits(0x123, bytes(12), nominal_bitrate_bps=500_000, data_bitrate_bps=2_000_000)
    assert a == b


def test_fd_needs_data_bitrate_with_brs():
    with pytest.raises(ValueError):
        fd_frame_bits(0x1, b"", nominal_bitrate_bps=500_000)


def _reference_fd_bits(frame_id, data, extended, brs):
    """Total FD bits: dynamic stuffing SOF .. data without a stuff bit after the last data
    bit, then the fixed-length CRC field, delimiter, ACK, ACK delimiter, EOF, IFS."""
    b = "1" if brs else "0"
    if extended:
        head = "0" + format(frame_id >> 18, "011b") + "11" + format(frame_id & 0x3FFFF, "018b") + "010" + b
    else:
        head = "0" + format(frame_id, "011b") + "0010" + b
    dynamic = head + "0" + format(fd_dlc(len(data)), "04b") + "".join(format(x, "08b") for x in data)
    stuffed = _reference_stuffed(dynamic)
    if len(stuffed) >= 6 and stuffed[-6:-1] in ("00000", "11111"):
        stuffed = stuffed[:-1]
    crc_field = 27 if len(data) <= 16 else 32
    return len(stuffed) + crc_field + 1 + 12


@settings(max_examples=150, deadline=None)
@given(st.booleans(), st.booleans(), st.integers(0, 0x1FFFFFFF),
       st.sampled_from(timing.FD_LENGTHS), st.sampled_from([0x00, 0xFF, 0x55, None]), st.randoms())
def test_fd_exact_against_reference_and_worst_case(extended, brs, frame_id, length, fill, rnd):
    frame_id &= 0x1FFFFFFF if extended else 0x7FF
    data = bytes([fill] * length) if fill is not None else bytes(rnd.randrange(256) for _ in range(length))
    nominal_bps, data_bps = 500_000, 2_000_000
    exact = fd_frame_bits(frame_id, data, extended, brs, nominal_bitrate_bps=nominal_bps,
                          data_bitrate_bps=data_bps)
    assert exact.arbitration_bits + exact.data_phase_bits == _reference_fd_bits(frame_id, data, extended, brs)
    worst = fd_worst_case_bits(length, extended, brs)
    assert exact.arbitration_bits + exact.data_phase_bits <= sum(worst)
    assert exact.duration_s <= fd_worst_case_duration_s(length, extended, brs, nominal_bitrate_bps=nominal_bps,
                                                         data_bitrate_bps=data_bps) + 1e-15
