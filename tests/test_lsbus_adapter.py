"""The LS-BUS CAN terminal as a python-can bus (can_bus.interfaces.lsbus).

The bytes it writes are checked against lsbus_can.encode and the standard's golden
Transmit; what it reads, against frames and faults built here. The properties hold
deliver() to never raising on bus data and to counting every fault it meets.
"""

from __future__ import annotations

import math
import struct
import time

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fmu_setm.can_bus import lsbus_can as ls
from fmu_setm.can_bus.interfaces.lsbus import RECENT_PROBLEMS, LsBusCanBus
from fmu_setm.can_bus.lsbus_can import (ArbitrationLost, BaudRateConfiguration, BusError, CanFdTransmit, CanTransmit,
                               CanXlTransmit, Confirm, Status, decode, encode, encode_all)

EXAMPLES = settings(max_examples=150, deadline=None)
GOLDEN_TRANSMIT = bytes.fromhex("1000000014000000010000000000040001020304")


@pytest.fixture
def make_bus():
    buses = []

    def make(**kwargs):
        bus = LsBusCanBus(**kwargs)
        buses.append(bus)
        return bus

    yield make
    for bus in buses:
        bus.shutdown()


def frame(fid, data=b"", **kwargs):
    return can.Message(arbitration_id=fid, data=data, is_extended_id=kwargs.pop("is_extended_id", False), **kwargs)


def drain(bus):
    out = []
    while (msg := bus.recv(0)) is not None:
        out.append(msg)
    return out


def bad_can_transmit(fid=5):
    """A CAN Transmit whose length frames it but whose dataLength (3) disagrees with
    its (0) data bytes: decode drops it and goes on."""
    args = struct.pack("<IBBH", fid, 0, 0, 3)
    return struct.pack("<II", ls.OP_CAN_TRANSMIT, 8 + len(args)) + args


# ------------------------------------------------------------------------------ sending

def test_send_gives_exactly_the_encoded_operations_in_order_in_one_buffer(make_bus):
    bus = make_bus(fd=True)
    assert not bus.tx_clock_due() and bus.take_tx() == b""
    bus.send(frame(0x123, b"\x01\x02\x03"))
    bus.send(frame(0x1ABCDEF, bytes(range(12)), is_extended_id=True, is_fd=True, bitrate_switch=True,
                   error_state_indicator=True))
    bus.send(frame(0x7FF, is_remote_frame=True, dlc=4))
    assert bus.tx_clock_due()
    assert bus.take_tx() == (encode(CanTransmit(0x123, False, False, b"\x01\x02\x03"))
                             + encode(CanFdTransmit(0x1ABCDEF, True, True, True, bytes(range(12))))
                             + encode(CanTransmit(0x7FF, False, True, b"")))
    assert not bus.tx_clock_due()
    assert bus.take_tx() == b""
    assert bus.stats()["frames_sent"] == 3


def test_golden_transmit_is_what_send_writes(make_bus):
    bus = make_bus()
    bus.send(frame(1, b"\x01\x02\x03\x04"))
    assert bus.take_tx() == GOLDEN_TRANSMIT


def test_a_refused_frame_leaves_the_pending_buffer_alone(make_bus):
    bus = make_bus()
    bus.send(frame(0x10, b"\xAA"))
    with pytest.raises(can.CanOperationError):
        bus.send(frame(0x800, b"\xBB"))
    bus.send(frame(0x11, b"\xCC"))
    assert bus.take_tx() == encode_all([CanTransmit(0x10, False, False, b"\xAA"),
                                        CanTransmit(0x11, False, False, b"\xCC")])
    assert bus.stats()["frames_sent"] == 2


@pytest.mark.parametrize("kwargs, bus_kwargs, words", [
    (dict(arbitration_id=0x100, data=b"\x01", is_fd=True), {}, ["is_fd", "fd=True"]),
    (dict(arbitration_id=0x800, data=b"\x01", is_extended_id=False), {}, ["id", "0x7FF", "2048"]),
    (dict(arbitration_id=0x20000000, is_extended_id=True), {}, ["id", "0x1FFFFFFF"]),
    (dict(arbitration_id=0x100, data=bytes(9), is_extended_id=False), {}, ["data", "0..8", "9"]),
    (dict(arbitration_id=0x100, data=b"", is_remote_frame=True, is_fd=True, is_extended_id=False),
     dict(fd=True), ["is_remote_frame", "CAN FD"]),
    (dict(arbitration_id=0x100, data=bytes(10), is_fd=True, is_extended_id=False), dict(fd=True),
     ["CAN FD", "10"]),
    (dict(arbitration_id=0x100, data=b"\x01", bitrate_switch=True, is_extended_id=False), {},
     ["bitrate_switch", "classic"]),
    (dict(arbitration_id=0x100, data=b"\x01", error_state_indicator=True, is_extended_id=False), {},
     ["error_state_indicator", "classic"]),
    (dict(arbitration_id=0x100, data=b"\x01\x02", dlc=5, is_extended_id=False), {}, ["dlc 5", "2 data"]),
    (dict(arbitration_id=0x100, is_error_frame=True, is_extended_id=False), {}, ["is_error_frame"]),
])
def test_refused_frames_raise_can_operation_error_naming_the_problem(make_bus, kwargs, bus_kwargs, words):
    bus = make_bus(**bus_kwargs)
    with pytest.raises(can.CanOperationError) as info:
        bus.send(can.Message(check=False, **kwargs))
    for word in words:
        assert word in str(info.value)
    assert not bus.tx_clock_due() and bus.stats()["frames_sent"] == 0


def test_a_remote_frame_with_data_is_refused(make_bus):
    bus = make_bus()
    msg = frame(0x100, is_remote_frame=True, dlc=1)
    # python-can's constructor drops a remote frame's data; it can still be set after
    msg.data = bytearray(b"\x01")
    with pytest.raises(can.CanOperationError, match=r"remote \(rtr 1\) frame must be empty"):
        bus.send(msg)
    assert not bus.tx_clock_due()


def test_send_of_no_message_is_refused(make_bus):
    with pytest.raises(can.CanOperationError, match="can.Message"):
        make_bus().send(b"\x01\x02")


def test_message_timestamps_are_not_the_bus_time(make_bus):
    bus = make_bus()
    bus.send(frame(1, b"\x01\x02\x03\x04", timestamp=123.0))
    assert bus.take_tx() == GOLDEN_TRANSMIT


# ------------------------------------------------------------------------------ receiving

def test_golden_transmit_delivered_reaches_recv_at_its_event_time(make_bus):
    bus = make_bus(channel="ecu1")
    bus.deliver(GOLDEN_TRANSMIT, 0.25)
    msg = bus.recv(0)
    assert msg.timestamp == 0.25 and msg.arbitration_id == 1 and bytes(msg.data) == b"\x01\x02\x03\x04"
    assert msg.is_rx and not msg.is_extended_id and not msg.is_remote_frame and not msg.is_fd
    assert msg.channel == "ecu1" and msg.dlc == 4
    assert bus.recv(0) is None


def test_two_deliveries_keep_order_and_their_own_times(make_bus):
    bus = make_bus()
    bus.deliver(encode_all([CanTransmit(3, False, False, b"\x03"), CanTransmit(1, False, False, b"\x01")]), 0.5)
    bus.deliver(encode(CanTransmit(2, True, False, b"\x02")), 0.5)      # same instant: allowed
    bus.deliver(encode(CanTransmit(0, False, True, b"")), 0.75)
    got = drain(bus)
    assert [(m.arbitration_id, m.timestamp) for m in got] == [(3, 0.5), (1, 0.5), (2, 0.5), (0, 0.75)]
    assert got[2].is_extended_id and got[3].is_remote_frame and got[3].dlc == 0
    assert bus.stats()["frames_delivered"] == 4 and bus.stats()["buffers_delivered"] == 3


def test_fd_flags_survive_delivery(make_bus):
    bus = make_bus(fd=True)
    bus.deliver(encode(CanFdTransmit(0x1234, True, True, False, bytes(64))), 1.0)
    msg = bus.recv(0)
    assert msg.is_fd and msg.bitrate_switch and not msg.error_state_indicator
    assert msg.is_extended_id and msg.dlc == 64 and bus.protocol == can.CanProtocol.CAN_FD


def test_fd_and_xl_frames_on_a_classic_bus_are_dropped_and_counted(make_bus):
    bus = make_bus()
    assert bus.protocol == can.CanProtocol.CAN_20
    bus.deliver(encode_all([CanFdTransmit(0x10, False, False, False, b"\x01"),
                            CanXlTransmit(0x11, False, False, 0, 0, 0, b"\x02"),
                            CanTransmit(0x12, False, False, b"\x03")]), 0.0)
    assert [m.arbitration_id for m in drain(bus)] == [0x12]
    stats = bus.stats()
    assert stats["frames_rejected"] == 2 and stats["frames_delivered"] == 1
    assert any("CAN FD" in p for p in stats["recent_problems"])


def test_a_malformed_operation_between_two_good_ones(make_bus):
    bus = make_bus()
    buffer = (encode(CanTransmit(1, False, False, b"\x01")) + bad_can_transmit()
              + encode(CanTransmit(2, False, False, b"\x02")))
    bus.deliver(buffer, 0.1)
    assert [(m.arbitration_id, bytes(m.data)) for m in drain(bus)] == [(1, b"\x01"), (2, b"\x02")]
    stats = bus.stats()
    assert stats["decode_errors"] == 1 and "dataLength" in stats["recent_problems"][0]
    assert stats["recent_problems"][0].startswith("t=0.1 s: offset 17:")   # after the 17-byte frame


def test_a_truncated_tail_keeps_the_frames_before_it(make_bus):
    bus = make_bus()
    good = encode(CanTransmit(7, False, False, b"\x07"))
    bus.deliver(good + encode(CanTransmit(8, False, False, b"\x08"))[:-1], 0.0)
    assert [m.arbitration_id for m in drain(bus)] == [7]
    assert bus.stats()["decode_errors"] == 1


def test_unknown_operations_are_skipped_and_counted(make_bus):
    bus = make_bus()
    unknown = struct.pack("<II", 0x7F, 12) + b"\xDE\xAD\xBE\xEF"
    bus.deliver(unknown + GOLDEN_TRANSMIT + unknown, 0.0)
    assert len(drain(bus)) == 1
    stats = bus.stats()
    assert stats["skipped_ops"] == 2 and stats["decode_errors"] == 0
    assert "opCode 0x7F" in stats["recent_problems"][-1]


def test_problem_texts_are_bounded_but_every_one_is_counted(make_bus):
    bus = make_bus()
    for i in range(5 * RECENT_PROBLEMS):
        bus.deliver(b"\x01\x02\x03", i * 0.01)
    stats = bus.stats()
    assert stats["decode_errors"] == 5 * RECENT_PROBLEMS
    assert len(stats["recent_problems"]) == RECENT_PROBLEMS
    assert stats["recent_problems"][-1].startswith(f"t={(5 * RECENT_PROBLEMS - 1) * 0.01!r} s:")


@EXAMPLES
@given(st.binary(max_size=300), st.booleans(), st.booleans())
def test_random_bytes_never_raise_and_every_fault_is_counted(buffer, fd, notifications):
    with LsBusCanBus(fd=fd, bus_notifications=notifications) as bus:
        bus.deliver(buffer, 0.0)
        expected = decode(buffer)
        stats = bus.stats()
        assert stats["decode_errors"] == len(expected.errors)
        assert stats["skipped_ops"] == len(expected.skipped)
        frames = [op for op in expected.operations if isinstance(op, (CanTransmit, CanFdTransmit, CanXlTransmit))]
        assert stats["frames_delivered"] + stats["frames_rejected"] + stats["dropped_by_filter"] == len(frames)
        assert len(drain(bus)) == stats["frames_delivered"]


def _frames():
    classic = st.builds(lambda ext, fid, data, rtr: frame(fid % ((0x1FFFFFFF if ext else 0x7FF) + 1),
                                                          b"" if rtr else data, is_extended_id=ext,
                                                          is_remote_frame=rtr),
                        st.booleans(), st.integers(0, 0x1FFFFFFF), st.binary(max_size=8), st.booleans())
    fd = st.builds(lambda ext, fid, n, brs, esi: frame(fid % ((0x1FFFFFFF if ext else 0x7FF) + 1), bytes(range(n)),
                                                       is_extended_id=ext, is_fd=True, bitrate_switch=brs,
                                                       error_state_indicator=esi),
                   st.booleans(), st.integers(0, 0x1FFFFFFF), st.sampled_from(sorted(ls.CANFD_DATA_LENGTHS)),
                   st.booleans(), st.booleans())
    return st.lists(st.one_of(classic, fd), max_size=12)


@EXAMPLES
@given(_frames(), st.binary(max_size=40), st.floats(0, 1e6))
def test_frames_cross_from_one_terminal_to_another_whole_even_after_garbage(frames, garbage, t_s):
    with LsBusCanBus(fd=True) as tx, LsBusCanBus(channel="rx", fd=True) as rx:
        for msg in frames:
            tx.send(msg)
        buffer = tx.take_tx()
        # garbage after the good operations can only cost what comes after it
        rx.deliver(buffer + garbage, t_s)
        got = drain(rx)
        assert len(got) >= len(frames)
        for sent, received in zip(frames, got):
            assert received.equals(sent, timestamp_delta=None, check_channel=False, check_direction=False)
            assert received.timestamp == t_s and received.is_rx and received.channel == "rx"


# ------------------------------------------------------------------------------ filters

def test_a_frame_outside_the_filters_never_reaches_recv_and_is_counted(make_bus):
    bus = make_bus(can_filters=[{"can_id": 0x100, "can_mask": 0x7FF, "extended": False}])
    bus.deliver(encode_all([CanTransmit(0x100, False, False, b"\x01"), CanTransmit(0x200, False, False, b"\x02"),
                            CanTransmit(0x100, True, False, b"\x03")]), 0.0)
    assert [bytes(m.data) for m in drain(bus)] == [b"\x01"]
    assert bus.stats()["dropped_by_filter"] == 2 and bus.stats()["frames_delivered"] == 1


def test_set_filters_drops_queued_frames_it_does_not_admit(make_bus):
    bus = make_bus()
    bus.deliver(encode_all([CanTransmit(0x100, False, False, b""), CanTransmit(0x101, False, False, b""),
                            CanTransmit(0x200, False, False, b"")]), 0.0)
    bus.set_filters([{"can_id": 0x100, "can_mask": 0x700}])
    assert [m.arbitration_id for m in drain(bus)] == [0x100, 0x101]
    assert bus.stats()["dropped_by_filter"] == 1
    bus.filters = None                      # BusABC's property: admits everything again
    bus.deliver(encode(CanTransmit(0x300, False, False, b"")), 0.0)
    assert [m.arbitration_id for m in drain(bus)] == [0x300]


def test_a_malformed_filter_is_refused_at_set_filters(make_bus):
    with pytest.raises(ValueError, match="can_mask"):
        make_bus(can_filters=[{"can_id": 1}])


# ------------------------------------------------------------------------------ notifications

def test_confirm_clears_the_oldest_awaiting_frame_of_its_id(make_bus):
    bus = make_bus(bus_notifications=True)
    for fid in (0x100, 0x200, 0x100):
        bus.send(frame(fid, b"\x00"))
    assert bus.awaiting() == {0x100: 2, 0x200: 1}
    bus.take_tx()
    assert bus.stats()["confirmed"] == 0        # taken is not confirmed: the bus answers
    bus.deliver(encode(Confirm(0x100)), 0.01)
    assert bus.awaiting() == {0x100: 1, 0x200: 1} and bus.stats()["confirmed"] == 1
    bus.deliver(encode_all([Confirm(0x300), Confirm(0x100), Confirm(0x100)]), 0.02)
    stats = bus.stats()
    assert bus.awaiting() == {0x200: 1}
    assert stats["confirmed"] == 2 and stats["unexpected_confirms"] == 2


def test_bus_error_as_sender_clears_the_frame_as_not_delivered(make_bus):
    bus = make_bus(bus_notifications=True)
    bus.send(frame(0x200, b"\x01"))
    bus.deliver(encode(BusError(0x200, ls.ERROR_ACK, ls.ERROR_FLAG_PRIMARY, False)), 0.0)
    assert bus.awaiting() == {0x200: 1}        # someone else's frame
    bus.deliver(encode_all([BusError(0x200, ls.ERROR_CRC, ls.ERROR_FLAG_PRIMARY, True),
                            BusError(0x200, ls.ERROR_CRC, ls.ERROR_FLAG_PRIMARY, True)]), 0.0)
    stats = bus.stats()
    assert bus.awaiting() == {} and stats["awaiting"] == 0
    assert stats["bus_errors_by_id"] == {0x200: 3}
    assert stats["bus_errors_by_code"] == {ls.ERROR_ACK: 1, ls.ERROR_CRC: 2}
    assert stats["not_delivered"] == 1 and stats["unmatched_notifications"] == 1
    assert stats["confirmed"] == 0


def test_arbitration_lost_sends_the_frame_again_as_it_was_sent(make_bus):
    """A bus that discarded the frame (DISCARD_AND_NOTIFY) leaves its repetition to the
    node: the same bytes go into the next Tx buffer, and the frame awaits its answer."""
    bus = make_bus(bus_notifications=True)
    bus.send(frame(0x201, b"\x01\x02"))
    bus.send(frame(0x300, b"\x03"))
    bus.take_tx()
    bus.deliver(encode_all([ArbitrationLost(0x201), ArbitrationLost(0x7FF)]), 0.0)
    assert bus.tx_clock_due()
    assert bus.take_tx() == encode(CanTransmit(0x201, False, False, b"\x01\x02"))
    stats = bus.stats()
    assert stats["retransmitted"] == 1 and stats["frames_sent"] == 2
    assert stats["arbitration_lost_by_id"] == {0x201: 1, 0x7FF: 1} and stats["unmatched_notifications"] == 1
    assert bus.awaiting() == {0x201: 1, 0x300: 1}
    bus.deliver(encode_all([Confirm(0x201), Confirm(0x300)]), 0.001)
    assert bus.awaiting() == {} and bus.stats()["confirmed"] == 2


def test_without_bus_notifications_nothing_awaits_and_taken_frames_count_confirmed(make_bus):
    bus = make_bus()
    bus.send(frame(0x100, b"\x01"))
    bus.send(frame(0x101, b"\x01"))
    assert bus.awaiting() == {} and bus.stats()["awaiting"] == 0
    assert bus.stats()["confirmed"] == 0
    bus.take_tx()
    assert bus.stats()["confirmed"] == 2
    # notifications it does not expect are ignored: nothing sent again, no problem kept
    bus.deliver(encode_all([Confirm(0x100), ArbitrationLost(0x101),
                            BusError(0x101, ls.ERROR_CRC, ls.ERROR_FLAG_PRIMARY, True)]), 0.0)
    stats = bus.stats()
    assert stats["notifications_ignored"] == 3 and stats["unexpected_confirms"] == 0
    assert stats["retransmitted"] == 0 and not bus.tx_clock_due()
    assert stats["arbitration_lost_by_id"] == {} and stats["bus_errors_by_id"] == {}
    assert stats["recent_problems"] == ()


def test_configuration_and_status_received_are_ignored(make_bus):
    """They are the bus simulation's to consume (FMI-LS-BUS: a network FMU "shall ignore"
    them): the node's own configuration and its state stay as they were."""
    bus = make_bus()
    bus.configure(500_000)
    bus.deliver(bytes.fromhex("400000000D00000001A0860100")
                + encode_all([BaudRateConfiguration(ls.CONFIG_CANFD_BAUDRATE, 2_000_000),
                              ls.ArbitrationLostConfiguration(ls.ARBITRATION_LOST_DISCARD_AND_NOTIFY),
                              Status(ls.STATUS_BUS_OFF), ls.Wakeup()]), 0.0)
    assert bus.configuration() == {"baud_rate_bps": 500_000, "fd_baud_rate_bps": None, "xl_baud_rate_bps": None,
                                   "arbitration_lost_behavior": ls.ARBITRATION_LOST_BUFFER_AND_RETRANSMIT}
    assert bus.state == can.BusState.ACTIVE
    stats = bus.stats()
    assert stats["ignored_ops"] == {"BaudRateConfiguration": 2, "ArbitrationLostConfiguration": 1, "Status": 1}
    assert stats["wakeups"] == 1 and stats["decode_errors"] == 0 and stats["format_errors_sent"] == 0
    assert stats["frames_delivered"] == 0 and drain(bus) == []
    # nothing answered: the Tx buffer holds the node's own Configuration only
    assert decode(bus.take_tx()).operations == (BaudRateConfiguration(ls.CONFIG_CAN_BAUDRATE, 500_000),
                                                ls.ArbitrationLostConfiguration(
                                                    ls.ARBITRATION_LOST_BUFFER_AND_RETRANSMIT))


@pytest.mark.parametrize("kwargs,fd,words", [
    ({}, True, "fd_baud_rate_bps: a CAN FD terminal"),
    ({"fd_baud_rate_bps": 2_000_000}, False, "classic CAN"),
    ({"arbitration_lost_behavior": 3}, False, "behavior must be in 1..2"),
])
def test_configure_refuses_what_the_terminal_cannot_say(make_bus, kwargs, fd, words):
    bus = make_bus(fd=fd)
    with pytest.raises(ValueError, match=words):
        bus.configure(500_000, **kwargs)
    assert not bus.tx_clock_due() and bus.configuration()["baud_rate_bps"] is None


# ------------------------------------------------------------------------------ refused calls

@pytest.mark.parametrize("t_s", [math.nan, math.inf, -math.inf, None, "0.5", True])
def test_deliver_refuses_an_event_time_that_is_no_finite_number(make_bus, t_s):
    bus = make_bus()
    with pytest.raises(ValueError, match="t_s"):
        bus.deliver(GOLDEN_TRANSMIT, t_s)
    assert bus.recv(0) is None and bus.stats()["buffers_delivered"] == 0


def test_deliver_refuses_time_going_back_and_takes_nothing(make_bus):
    bus = make_bus()
    bus.deliver(GOLDEN_TRANSMIT, 1.0)
    with pytest.raises(ValueError, match="back"):
        bus.deliver(GOLDEN_TRANSMIT, 0.999)
    assert [m.timestamp for m in drain(bus)] == [1.0]
    bus.deliver(GOLDEN_TRANSMIT, 1.0)
    assert bus.stats()["frames_delivered"] == 2 and bus.stats()["last_delivery_s"] == 1.0


def test_deliver_refuses_a_buffer_that_is_no_bytes(make_bus):
    with pytest.raises(TypeError):
        make_bus().deliver("10000000", 0.0)


def test_after_shutdown_send_deliver_and_recv_raise(make_bus):
    bus = make_bus()
    bus.send(frame(1, b"\x01\x02\x03\x04"))
    bus.shutdown()
    bus.shutdown()                                 # safe twice, as python-can promises
    with pytest.raises(can.CanOperationError, match="shut down"):
        bus.send(frame(1, b"\x01"))
    with pytest.raises(can.CanOperationError, match="shut down"):
        bus.deliver(GOLDEN_TRANSMIT, 0.0)
    with pytest.raises(can.CanOperationError, match="shut down"):
        bus.recv(0)
    assert bus.take_tx() == GOLDEN_TRANSMIT        # accepted before the shutdown


# ------------------------------------------------------------------------------ python-can's API

def test_works_through_busabc_generic_api(make_bus):
    bus: can.BusABC = make_bus(fd=True)
    assert isinstance(bus, can.BusABC) and "lsbus" in str(bus)
    bus.send(frame(1, b"\x01\x02\x03\x04"))
    assert bus.take_tx() == GOLDEN_TRANSMIT
    bus.deliver(GOLDEN_TRANSMIT * 3, 2.0)
    assert can.BusABC.recv(bus, 0).timestamp == 2.0      # BusABC's own recv, our _recv_internal
    assert bus.recv(0) is not None
    assert [m.timestamp for m in bus] == [2.0]           # iteration drains, then ends
    start = time.monotonic()
    assert bus.recv(5.0) is None and bus.recv() is None  # nothing can arrive: no waiting
    assert time.monotonic() - start < 1.0


def test_context_manager_shuts_down():
    with LsBusCanBus() as bus:
        bus.send(frame(1))
    with pytest.raises(can.CanOperationError):
        bus.send(frame(1))


def test_periodic_sending_is_refused(make_bus):
    with pytest.raises(can.CanOperationError, match="wall clock"):
        make_bus().send_periodic(frame(1), 0.01)


def test_the_bus_state_cannot_be_set(make_bus):
    with pytest.raises(NotImplementedError):
        make_bus().state = can.BusState.PASSIVE
