"""The FMI-LS-BUS 1.0 CAN codec (can_bus.lsbus_can) against the standard's layouts.

What is checked against something independent of the code under test: three buffers
from real runs byte for byte, and every other operation against a struct.pack written
here from the packed structs of fmi3LsBusCan.h (modelica/fmi-ls-bus, headers/). The
properties hold the decoder to its promise of never raising, whatever the bytes.
"""

from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fmu_setm.can_bus import lsbus_can as ls
from fmu_setm.can_bus.lsbus_can import (ArbitrationLost, ArbitrationLostConfiguration, BaudRateConfiguration, BusError,
                               CanFdTransmit, CanTransmit, CanXlTransmit, Confirm, FormatError, MalformedBuffer,
                               Status, Wakeup, decode, decode_strict, encode, encode_all)

EXAMPLES = settings(max_examples=200, deadline=None)

GOLDEN = [
    (CanTransmit(1, False, False, bytes([1, 2, 3, 4])), "1000000014000000010000000000040001020304"),
    (Confirm(1), "200000000C00000001000000"),
    (BaudRateConfiguration(ls.CONFIG_CAN_BAUDRATE, 100_000), "400000000D00000001A0860100"),
]


@pytest.mark.parametrize("op, hex_bytes", GOLDEN)
def test_golden_buffers_both_ways(op, hex_bytes):
    buffer = bytes.fromhex(hex_bytes)
    assert encode(op) == buffer
    assert decode(buffer) == ls.Decoded(operations=(op,))


def _hand(op_code, fmt, *fields):
    args = struct.pack("<" + fmt, *fields)
    return struct.pack("<II", op_code, 8 + len(args)) + args


HAND_BUILT = [
    (CanTransmit(0x1ABCDEF, True, False, b"\xAA" * 8), _hand(0x10, "IBBH8s", 0x1ABCDEF, 1, 0, 8, b"\xAA" * 8), 24),
    (CanTransmit(0x7FF, False, True, b""), _hand(0x10, "IBBH", 0x7FF, 0, 1, 0), 16),
    (CanFdTransmit(0x123, False, True, False, bytes(range(12))),
     _hand(0x11, "IBBBH12s", 0x123, 0, 1, 0, 12, bytes(range(12))), 17 + 12),
    (CanFdTransmit(0x1FFFFFFF, True, False, True, b"\x55" * 64),
     _hand(0x11, "IBBBH64s", 0x1FFFFFFF, 1, 0, 1, 64, b"\x55" * 64), 17 + 64),
    (CanXlTransmit(0x42, False, True, 7, 3, 0xDEADBEEF, b"\x01\x02\x03"),
     _hand(0x12, "IBBBBIH3s", 0x42, 0, 1, 7, 3, 0xDEADBEEF, 3, b"\x01\x02\x03"), 22 + 3),
    (ArbitrationLost(0x100), _hand(0x30, "I", 0x100), 12),
    (BusError(0x100, ls.ERROR_CRC, ls.ERROR_FLAG_SECONDARY, True), _hand(0x31, "IBBB", 0x100, 4, 2, 1), 15),
    (BaudRateConfiguration(ls.CONFIG_CANFD_BAUDRATE, 2_000_000), _hand(0x40, "BI", 2, 2_000_000), 13),
    (BaudRateConfiguration(ls.CONFIG_CANXL_BAUDRATE, 10_000_000), _hand(0x40, "BI", 3, 10_000_000), 13),
    (ArbitrationLostConfiguration(ls.ARBITRATION_LOST_DISCARD_AND_NOTIFY), _hand(0x40, "BB", 4, 2), 10),
    (Status(ls.STATUS_BUS_OFF), _hand(0x41, "B", 3), 9),
    (Wakeup(), struct.pack("<II", 0x42, 8), 8),
    (FormatError(b"\x10\x00"), _hand(0x01, "H2s", 2, b"\x10\x00"), 12),
]


@pytest.mark.parametrize("op, buffer, length", HAND_BUILT)
def test_layouts_match_the_header(op, buffer, length):
    assert struct.unpack_from("<I", buffer, 4)[0] == length == len(buffer)
    assert encode(op) == buffer
    assert decode(buffer) == ls.Decoded(operations=(op,))


def test_enum_values_of_the_header():
    assert (ls.ERROR_BIT, ls.ERROR_BIT_STUFFING, ls.ERROR_FORM, ls.ERROR_CRC, ls.ERROR_ACK,
            ls.ERROR_BROKEN_ERROR_FRAME) == (1, 2, 3, 4, 5, 6)
    assert (ls.ERROR_FLAG_PRIMARY, ls.ERROR_FLAG_SECONDARY) == (1, 2)
    assert (ls.STATUS_ERROR_ACTIVE, ls.STATUS_ERROR_PASSIVE, ls.STATUS_BUS_OFF) == (1, 2, 3)
    assert (ls.CONFIG_CAN_BAUDRATE, ls.CONFIG_CANFD_BAUDRATE, ls.CONFIG_CANXL_BAUDRATE,
            ls.CONFIG_ARBITRATION_LOST_BEHAVIOR) == (1, 2, 3, 4)
    assert (ls.ARBITRATION_LOST_BUFFER_AND_RETRANSMIT, ls.ARBITRATION_LOST_DISCARD_AND_NOTIFY) == (1, 2)
    assert ls.MIME_TYPE == 'application/org.fmi-standard.fmi-ls-bus.can; version="1.0.0"'


# ---------------------------------------------------------------------------- strategies

_ide_id = st.one_of(st.tuples(st.just(False), st.integers(0, 0x7FF)),
                    st.tuples(st.just(True), st.integers(0, 0x1FFFFFFF)))


@st.composite
def _can(draw):
    ide, ident = draw(_ide_id)
    rtr = draw(st.booleans())
    data = b"" if rtr else draw(st.binary(max_size=8))
    return CanTransmit(ident, ide, rtr, data)


@st.composite
def _canfd(draw):
    ide, ident = draw(_ide_id)
    size = draw(st.sampled_from(sorted(ls.CANFD_DATA_LENGTHS)))
    return CanFdTransmit(ident, ide, draw(st.booleans()), draw(st.booleans()),
                         draw(st.binary(min_size=size, max_size=size)))


@st.composite
def _canxl(draw):
    ide, ident = draw(_ide_id)
    size = draw(st.one_of(st.integers(1, 16), st.integers(1, 2048)))
    return CanXlTransmit(ident, ide, draw(st.booleans()), draw(st.integers(0, 255)), draw(st.integers(0, 255)),
                         draw(st.integers(0, 0xFFFFFFFF)), draw(st.binary(min_size=size, max_size=size)))


_ids = st.integers(0, 0x1FFFFFFF)
OPERATIONS = st.one_of(
    _can(), _canfd(), _canxl(),
    st.builds(Confirm, _ids),
    st.builds(ArbitrationLost, _ids),
    st.builds(BusError, _ids, st.integers(1, 6), st.integers(1, 2), st.booleans()),
    st.builds(BaudRateConfiguration, st.integers(1, 3), st.integers(1, 0xFFFFFFFF)),
    st.builds(ArbitrationLostConfiguration, st.integers(1, 2)),
    st.builds(Status, st.integers(1, 3)),
    st.just(Wakeup()),
    st.builds(FormatError, st.binary(max_size=20)),
)
OP_LISTS = st.lists(OPERATIONS, max_size=6)


def _boundaries(ops):
    ends, offset = [0], 0
    for op in ops:
        offset += len(encode(op))
        ends.append(offset)
    return ends


# ---------------------------------------------------------------------------- properties

@EXAMPLES
@given(OP_LISTS)
def test_round_trip(ops):
    buffer = encode_all(ops)
    assert decode(buffer) == ls.Decoded(operations=tuple(ops))
    assert decode_strict(buffer) == tuple(ops)


@EXAMPLES
@given(st.one_of(st.binary(max_size=64),
                 # mostly well-framed garbage, so the argument checks are reached too
                 st.lists(st.tuples(st.sampled_from([0x01, 0x10, 0x11, 0x12, 0x20, 0x30, 0x31, 0x40, 0x41, 0x42, 0x99]),
                                    st.binary(max_size=24)), max_size=4)
                 .map(lambda ops: b"".join(struct.pack("<II", c, 8 + len(a)) + a for c, a in ops))))
def test_any_bytes_decode_without_raising(buffer):
    decoded = decode(buffer)
    assert all(isinstance(e, str) and e.startswith("offset ") for e in decoded.errors)
    # the decoder only hands out operations the encoder accepts
    reencoded = encode_all(decoded.operations)
    if not decoded.errors and not decoded.skipped:
        assert reencoded == buffer
    if decoded.errors:
        with pytest.raises(MalformedBuffer) as raised:
            decode_strict(buffer)
        assert str(raised.value) == decoded.errors[0] and raised.value.errors == decoded.errors
    else:
        assert decode_strict(buffer) == decoded.operations


@EXAMPLES
@given(st.lists(OPERATIONS, min_size=1, max_size=4))
def test_a_cut_buffer_keeps_the_operations_before_the_cut(ops):
    buffer = encode_all(ops)
    ends = _boundaries(ops)
    for cut in range(len(buffer) + 1):
        decoded = decode(buffer[:cut])
        complete = sum(1 for end in ends[1:] if end <= cut)
        assert decoded.operations == tuple(ops[:complete])
        assert len(decoded.errors) == (0 if cut in ends else 1)
        if cut not in ends:
            assert decoded.errors[0].startswith(f"offset {ends[complete]}:")


@EXAMPLES
@given(OPERATIONS)
def test_every_too_small_length_is_an_error(op):
    buffer = encode(op)
    for length in range(len(buffer)):
        patched = buffer[:4] + struct.pack("<I", length) + buffer[8:]
        decoded = decode(patched)
        assert decoded.errors, length
        assert decoded.errors[0].startswith("offset 0:")
        assert op not in decoded.operations
        if length < 8:
            assert decoded.operations == () and len(decoded.errors) == 1


@EXAMPLES
@given(st.integers(0, 0xFFFFFFFF).filter(lambda c: c not in (0x01, 0x10, 0x11, 0x12, 0x20, 0x30, 0x31, 0x40, 0x41, 0x42)),
       st.binary(max_size=32), OP_LISTS)
def test_unknown_operations_are_skipped(op_code, arguments, ops):
    unknown = struct.pack("<II", op_code, 8 + len(arguments)) + arguments
    decoded = decode(unknown + encode_all(ops))
    assert decoded == ls.Decoded(operations=tuple(ops), skipped=((0, op_code),))
    assert decode_strict(unknown + encode_all(ops)) == tuple(ops)


# ---------------------------------------------------------------------------- decoding faults

def _can_raw(ident, ide, rtr, data, data_length=None):
    return _hand(0x10, f"IBBH{len(data)}s", ident, ide, rtr, len(data) if data_length is None else data_length, data)


FAULTS = [
    ("id over 0x7FF, ide 0", _can_raw(0x800, 0, 0, b""), "id 0x800 is over 0x7FF"),
    ("id over 0x1FFFFFFF, ide 1", _can_raw(0x20000000, 1, 0, b""), "id 0x20000000 is over 0x1FFFFFFF"),
    ("ide not boolean", _can_raw(1, 2, 0, b""), "ide is 2"),
    ("rtr not boolean", _can_raw(1, 0, 7, b""), "rtr is 7"),
    ("remote frame with data", _can_raw(1, 0, 1, b"\x01"), "remote frame"),
    ("CAN data over 8", _can_raw(1, 0, 0, bytes(9)), "9 data bytes, over 8"),
    ("dataLength disagrees", _can_raw(1, 0, 0, b"\x01\x02", data_length=3), "dataLength 3 disagrees"),
    ("CAN FD data over 64", _hand(0x11, "IBBBH65s", 1, 0, 0, 0, 65, bytes(65)), "65 data bytes"),
    ("CAN FD length without a DLC", _hand(0x11, "IBBBH9s", 1, 0, 0, 0, 9, bytes(9)), "9 data bytes"),
    ("CAN FD brs not boolean", _hand(0x11, "IBBBH", 1, 0, 2, 0, 0), "brs is 2"),
    ("CAN XL data over 2048", _hand(0x12, "IBBBBIH2049s", 1, 0, 0, 0, 0, 0, 2049, bytes(2049)), "2049 data bytes"),
    ("CAN XL without data", _hand(0x12, "IBBBBIH", 1, 0, 0, 0, 0, 0, 0), "0 data bytes"),
    ("Transmit under its fixed bytes", _hand(0x10, "IB", 1, 0), "under its 16 fixed bytes"),
    ("Confirm too short", _hand(0x20, "H", 1), "Confirm length is 10, must be 12"),
    ("Confirm too long", _hand(0x20, "IB", 1, 0), "Confirm length is 13, must be 12"),
    ("Bus Error code 7", _hand(0x31, "IBBB", 1, 7, 1, 0), "errorCode 7"),
    ("Bus Error flag 0", _hand(0x31, "IBBB", 1, 1, 0, 0), "errorFlag 0"),
    ("Bus Error isSender 2", _hand(0x31, "IBBB", 1, 1, 1, 2), "isSender is 2"),
    ("Configuration kind 5", _hand(0x40, "BI", 5, 1), "parameterType 5"),
    ("Configuration baud rate short", _hand(0x40, "BB", 1, 1), "must be 13"),
    ("Configuration zero baud rate", _hand(0x40, "BI", 1, 0), "baud rate (bit/s) 0"),
    ("Configuration behaviour 3", _hand(0x40, "BB", 4, 3), "arbitrationLostBehavior 3"),
    ("Configuration without arguments", struct.pack("<II", 0x40, 8), "no parameterType"),
    ("Status 0", _hand(0x41, "B", 0), "status 0"),
    ("Wakeup with arguments", _hand(0x42, "B", 0), "Wakeup length is 9, must be 8"),
]


@pytest.mark.parametrize("case, bad, text", FAULTS, ids=[f[0] for f in FAULTS])
def test_a_faulty_operation_is_dropped_and_decoding_goes_on(case, bad, text):
    after = encode(Confirm(5))
    decoded = decode(encode(Wakeup()) + bad + after)
    assert decoded.operations == (Wakeup(), Confirm(5)), case
    assert len(decoded.errors) == 1 and decoded.errors[0].startswith("offset 8:")
    assert text in decoded.errors[0]
    with pytest.raises(MalformedBuffer, match="offset 8:"):
        decode_strict(encode(Wakeup()) + bad)


def test_an_unusable_length_stops_decoding():
    tail = encode(Confirm(5))
    decoded = decode(encode(Wakeup()) + struct.pack("<II", 0x20, 4) + tail)
    assert decoded.operations == (Wakeup(),)
    assert decoded.errors == ("offset 8: opCode 0x20 length 4 is under the 8-byte header",)
    decoded = decode(encode(Wakeup()) + struct.pack("<II", 0x20, 1000) + tail)
    assert decoded.operations == (Wakeup(),) and "runs past the buffer" in decoded.errors[0]
    assert decode(b"") == ls.Decoded()


# ---------------------------------------------------------------------------- encoding refusals

REFUSED = [
    (CanTransmit(0x800, False, False, b""), "id of a standard"),
    (CanTransmit(0x20000000, True, False, b""), "id of an extended"),
    (CanTransmit(-1, False, False, b""), "id of a standard"),
    (CanTransmit(1, 2, False, b""), "ide must be a boolean"),
    (CanTransmit(1, False, 2, b""), "rtr must be a boolean"),
    (CanTransmit(1, False, False, bytes(9)), "data of a CAN frame is 0..8"),
    (CanTransmit(1, False, True, b"\x01"), "data of a remote"),
    (CanTransmit(1, False, False, "abc"), "data must be bytes"),
    (CanFdTransmit(1, False, False, False, bytes(65)), "data of a CAN FD frame"),
    (CanFdTransmit(1, False, False, False, bytes(10)), "data of a CAN FD frame"),
    (CanFdTransmit(1, False, 3, False, b""), "brs must be a boolean"),
    (CanFdTransmit(1, False, False, 3, b""), "esi must be a boolean"),
    (CanXlTransmit(1, False, False, 0, 0, 0, bytes(2049)), "data of a CAN XL frame is 1..2048"),
    (CanXlTransmit(1, False, False, 0, 0, 0, b""), "data of a CAN XL frame is 1..2048"),
    (CanXlTransmit(1, False, False, 256, 0, 0, b"\x01"), "sdt must be in 0..255"),
    (CanXlTransmit(1, False, False, 0, 256, 0, b"\x01"), "vcid must be in 0..255"),
    (CanXlTransmit(1, False, False, 0, 0, 1 << 32, b"\x01"), "af must be in 0..4294967295"),
    (Confirm(0x20000000), "id must be in 0..536870911"),
    (ArbitrationLost(-1), "id must be in"),
    (BusError(1, 0, 1, False), "error_code must be in 1..6"),
    (BusError(1, 1, 3, False), "error_flag must be in 1..2"),
    (BusError(1, 1, 1, 2), "is_sender must be a boolean"),
    (BaudRateConfiguration(4, 500_000), "parameter_type must be one of [1, 2, 3]"),
    (BaudRateConfiguration(1, 0), "baud_rate_bps must be in 1..4294967295"),
    (BaudRateConfiguration(1, 1 << 32), "baud_rate_bps must be in 1..4294967295"),
    (BaudRateConfiguration(1, 500_000.0), "baud_rate_bps must be an integer"),
    (ArbitrationLostConfiguration(0), "behavior must be in 1..2"),
    (Status(4), "status must be in 1..3"),
    (Status(True), "status must be an integer"),
    (FormatError(bytes(0x10000)), "data of a Format Error is 0..65535"),
    ("not an operation", "op must be one of"),
]


@pytest.mark.parametrize("op, text", REFUSED, ids=[t for _, t in REFUSED])
def test_encode_refuses_what_a_receiver_would_refuse(op, text):
    with pytest.raises(ValueError) as raised:
        encode(op)
    assert text in str(raised.value)
    with pytest.raises(ValueError):
        encode_all([Wakeup(), op])
