"""The simulated bus: arbitration, exact frame time, delivery at end of frame, queues."""

import re
import subprocess
import sys
import time
import uuid
from pathlib import Path

import can
import pytest
from conftest import drain, simbus_channel

from fmu_setm.can_bus.busload import busload
from fmu_setm.can_bus.interfaces.simbus import IFS_BITS, SimChannel
from fmu_setm.can_bus.timing import fd_frame_bits, frame_bits

BITRATE = 500_000
BIT_S = 1.0 / BITRATE


@pytest.fixture
def channel():
    yield from simbus_channel("sim", BITRATE)


def msg(fid, data, t):
    return can.Message(arbitration_id=fid, data=data, timestamp=t, is_extended_id=False)


def test_lowest_identifier_wins_and_frames_take_their_exact_time(channel):
    name, node = channel
    a, b, rx = node(), node(), node()
    a.send(msg(0x200, b"\x01\x02", 0.0))
    b.send(msg(0x100, b"\x00" * 8, 0.0))
    SimChannel.get(name).advance(0.01)
    got = drain(rx)
    assert [m.arbitration_id for m in got] == [0x100, 0x200]
    first = frame_bits(0x100, b"\x00" * 8)
    second = frame_bits(0x200, b"\x01\x02")
    assert got[0].timestamp == pytest.approx((first - IFS_BITS) * BIT_S)
    # the loser starts after the winner's interframe space
    assert got[1].timestamp == pytest.approx((first + second - IFS_BITS) * BIT_S)
    # each sender hears the other's frame, never its own
    assert [m.arbitration_id for m in drain(a)] == [0x100]
    assert [m.arbitration_id for m in drain(b)] == [0x200]


def test_sender_does_not_hear_itself_but_everyone_else_does(channel):
    name, node = channel
    a, b, c = node(), node(), node()
    a.send(msg(0x123, b"\x11", 0.0))
    SimChannel.get(name).advance(0.001)
    assert drain(a) == []
    assert [m.arbitration_id for m in drain(b)] == [0x123]
    assert [m.arbitration_id for m in drain(c)] == [0x123]


def test_no_frame_arrives_before_the_simulation_clock_reaches_its_end(channel):
    name, node = channel
    a, rx = node(), node()
    a.send(msg(0x10, b"\x00" * 8, 0.0))
    end = (frame_bits(0x10, b"\x00" * 8) - IFS_BITS) * BIT_S
    ch = SimChannel.get(name)
    ch.advance(end * 0.99)
    assert drain(rx) == []
    ch.advance(end)
    assert len(drain(rx)) == 1


def test_a_started_frame_is_not_preempted(channel):
    name, node = channel
    a, b, rx = node(), node(), node()
    a.send(msg(0x300, b"\xff" * 8, 0.0))
    ch = SimChannel.get(name)
    ch.advance(50e-6)                       # 0x300 is on the wire now
    b.send(msg(0x001, b"", 50e-6))          # higher priority, but too late
    ch.advance(0.01)
    assert [m.arbitration_id for m in drain(rx)] == [0x300, 0x001]


def test_a_burst_takes_as_long_as_a_real_500k_bus_needs(channel):
    """1000 eight-byte frames need >= 1000 * 111 bits = 222 ms at 500 kbit/s."""
    name, node = channel
    a, rx = node(tx_queue_depth=1000), node()
    for k in range(1000):
        a.send(msg(0x100 + k % 16, bytes([k % 256]) * 8, 0.0))
    ch = SimChannel.get(name)
    ch.advance(1.0)
    got = drain(rx)
    assert len(got) == 1000
    total_bits = sum(frame_bits(m.arbitration_id, bytes(m.data)) for m in got)
    assert got[-1].timestamp == pytest.approx((total_bits - IFS_BITS) * BIT_S)
    assert got[-1].timestamp >= 0.222
    stamps = [m.timestamp for m in got]
    assert stamps == sorted(stamps)


def test_full_queue_drops_and_counts(channel):
    name, node = channel
    a, rx = node(tx_queue_depth=4, node_name="ecu"), node()
    for k in range(10):
        a.send(msg(0x100, bytes([k]), 0.0))
    ch = SimChannel.get(name)
    ch.advance(0.1)
    assert len(drain(rx)) == 4
    assert ch.stats.drops == {"ecu": 6}
    assert ch.stats.drops_by_id == {0x100: 6}


def test_latency_is_queueing_plus_transmission(channel):
    name, node = channel
    a, b = node(), node()
    a.send(msg(0x100, b"\x00" * 8, 0.0))
    b.send(msg(0x101, b"\x00" * 8, 0.0))
    ch = SimChannel.get(name)
    ch.advance(0.01)
    tr = {t.frame_id: t for t in ch.stats.delivered}
    assert tr[0x100].start_s == 0.0
    assert tr[0x101].start_s == pytest.approx(tr[0x100].bits * BIT_S)
    assert tr[0x101].delivered_s - tr[0x101].queued_s > tr[0x100].delivered_s - tr[0x100].queued_s


# ---- every kind of frame: 29-bit, remote, CAN FD, error, malformed ------------------------

DATA_BIT_S = 1.0 / 2_000_000     # the default data bitrate


def test_a_29_bit_frame_is_timed_in_the_extended_format(channel):
    """Issue 11: one 29-bit frame ended a run; its id and flag reach the bit count."""
    name, node = channel
    a, rx = node(), node()
    a.send(can.Message(arbitration_id=0x1ABCDEF0, data=b"\x01\x02", timestamp=0.0))   # python-can's default: 29 bits
    ch = SimChannel.get(name)
    ch.advance(0.01)
    (got,) = drain(rx)
    assert got.is_extended_id and got.arbitration_id == 0x1ABCDEF0
    bits = frame_bits(0x1ABCDEF0, b"\x01\x02", extended=True)
    assert bits >= 67 + 16                     # 67 + 8n bits unstuffed, IFS included
    assert got.timestamp == pytest.approx((bits - IFS_BITS) * BIT_S)
    assert ch.stats.sent_by_kind == {"extended": 1}


@pytest.mark.parametrize("brs", [True, False])
def test_a_64_byte_fd_frame_is_timed_at_both_rates(channel, brs):
    """Issue 11: a 64-byte CAN FD frame raised inside advance."""
    name, node = channel
    a, rx = node(), node()
    data = bytes(range(64))
    a.send(can.Message(arbitration_id=0x123, is_extended_id=False, is_fd=True, bitrate_switch=brs, data=data,
                       timestamp=0.0))
    ch = SimChannel.get(name)
    assert ch.data_bitrate_bps == 2_000_000
    ch.advance(0.01)
    (got,) = drain(rx)
    assert got.is_fd and bytes(got.data) == data and got.bitrate_switch == brs
    fd = fd_frame_bits(0x123, data, False, brs, nominal_bitrate_bps=BITRATE,
                       data_bitrate_bps=2_000_000 if brs else None)
    (tr,) = ch.stats.delivered
    assert tr.kind == "fd" and tr.bits == fd.arbitration_bits + fd.data_phase_bits
    assert tr.wire_s == pytest.approx(fd.duration_s)
    # the arbitration phase and the trailer at the nominal rate, the data phase at the data rate
    expected_s = fd.arbitration_bits * BIT_S + fd.data_phase_bits * DATA_BIT_S
    assert tr.wire_s == pytest.approx(expected_s)
    assert got.timestamp == pytest.approx(expected_s - IFS_BITS * BIT_S)
    assert ch.busy_s() == pytest.approx(expected_s)
    assert (fd.data_phase_bits > 500) == brs      # 512 data bits at least, when they are at the data rate


def test_one_data_bitrate_per_channel(channel):
    name, node = channel
    a = node(data_bitrate=5_000_000)
    assert SimChannel.get(name).data_bitrate_bps == 5_000_000
    node()                                       # joining without one takes the channel's
    with pytest.raises(ValueError, match="one data bitrate per bus"):
        node(data_bitrate=2_000_000)
    a.send(can.Message(arbitration_id=0x10, is_extended_id=False, is_fd=True, bitrate_switch=True, data=bytes(64),
                       timestamp=0.0))
    ch = SimChannel.get(name)
    ch.advance(0.01)
    fd = fd_frame_bits(0x10, bytes(64), nominal_bitrate_bps=BITRATE, data_bitrate_bps=5_000_000)
    assert ch.stats.delivered[0].wire_s == pytest.approx(fd.duration_s)


def test_arbitration_compares_the_bits_of_either_format(channel):
    """Dominant wins bit by bit: a 29-bit id whose first 11 bits are lower beats an
    11-bit id; an 11-bit frame beats a 29-bit one with the same first 11 bits (RTR or
    SRR, then IDE); a data frame beats the remote frame of its id."""
    name, node = channel
    nodes = [node() for _ in range(5)]
    rx = node()
    frames = [
        can.Message(arbitration_id=0x100, is_extended_id=False, is_remote_frame=True, dlc=2, timestamp=0.0),
        can.Message(arbitration_id=0x100 << 18, is_extended_id=True, data=b"\x01", timestamp=0.0),
        can.Message(arbitration_id=0x100, is_extended_id=False, data=b"\x02", timestamp=0.0),
        can.Message(arbitration_id=(0x0FF << 18) | 0x3FFFF, is_extended_id=True, data=b"\x03", timestamp=0.0),
        can.Message(arbitration_id=0x0FF, is_extended_id=False, is_fd=True, data=bytes(12), timestamp=0.0),
    ]
    for n, m in zip(nodes, frames):
        n.send(m)
    SimChannel.get(name).advance(0.01)
    got = [(m.arbitration_id, m.is_extended_id, m.is_remote_frame) for m in drain(rx)]
    assert got == [(0x0FF, False, False), ((0x0FF << 18) | 0x3FFFF, True, False), (0x100, False, False),
                   (0x100, False, True), (0x100 << 18, True, False)]


def test_what_cannot_go_on_a_wire_is_counted_by_kind_and_never_raises(channel):
    name, node = channel
    a, rx = node(), node()
    for m in [can.Message(),                                                     # 29-bit id 0, no data: fine
              can.Message(is_error_frame=True),
              can.Message(arbitration_id=0x800, is_extended_id=False),          # 11-bit id out of range
              can.Message(arbitration_id=2 ** 29),                               # 29-bit id out of range
              can.Message(arbitration_id=0x10, is_extended_id=False, data=bytes(9)),
              can.Message(arbitration_id=0x10, is_extended_id=False, is_fd=True, data=bytes(9)),
              can.Message(arbitration_id=0x10, is_extended_id=False, is_fd=True, is_remote_frame=True),
              can.Message(arbitration_id=0x10, is_extended_id=False, is_remote_frame=True, dlc=16)]:
        a.send(m)
    ch = SimChannel.get(name)
    ch.advance(0.01)
    assert [(m.arbitration_id, m.is_extended_id) for m in drain(rx)] == [(0, True)]
    assert ch.stats.rejected_by_kind == {"error": 1, "malformed": 6}
    assert ch.stats.sent_by_kind == {"extended": 1}


def test_a_remote_frame_takes_its_dlc_onto_the_wire_and_a_data_frame_its_data(channel):
    name, node = channel
    a, rx = node(), node()
    a.send(can.Message(arbitration_id=0x55, is_extended_id=False, is_remote_frame=True, dlc=8, timestamp=0.0))
    lying = can.Message(arbitration_id=0x56, is_extended_id=False, data=b"\x01\x02", dlc=7, timestamp=0.0)
    a.send(lying)
    lying.data[0] = 0xEE                          # the queue holds its own copy
    ch = SimChannel.get(name)
    ch.advance(0.01)
    remote, data = drain(rx)
    assert remote.is_remote_frame and remote.dlc == 8
    assert (bytes(data.data), data.dlc) == (b"\x01\x02", 2)
    trs = ch.stats.delivered
    assert trs[0].bits == frame_bits(0x55, b"", rtr=True, dlc=8)
    assert trs[1].bits == frame_bits(0x56, b"\x01\x02")


def test_transmissions_give_busload_their_format(channel):
    """What the run's summary counts the load from: busload over the transmissions'
    frames (29-bit, remote, FD with bit rate switch) agrees with the bus's own time."""
    name, node = channel
    a, b = node(), node()
    a.send(can.Message(arbitration_id=0x1ABCDEF0, data=b"\x01", timestamp=0.0))
    a.send(can.Message(arbitration_id=0x101, is_extended_id=False, is_remote_frame=True, dlc=6, timestamp=0.0))
    b.send(can.Message(arbitration_id=0x123, is_extended_id=False, is_fd=True, bitrate_switch=True,
                       error_state_indicator=True, data=bytes(range(48)), timestamp=0.0))
    b.send(msg(0x081, b"\x01\x02\x03", 0.0))
    ch = SimChannel.get(name)
    ch.advance(0.01)
    trs = ch.stats.delivered
    assert [t.kind for t in trs] == ["classic", "remote", "fd", "extended"]     # 0x081, 0x101, 0x123, base 0x6AF
    load = busload([t.frame() for t in trs], BITRATE, fd_bitrate_bps=ch.data_bitrate_bps)
    assert load["frames"] == 4 and load["fd_frames"] == 1
    assert load["total_bits"] == sum(t.bits for t in trs)
    assert load["busy_s"] == pytest.approx(ch.busy_s())


def test_pending_and_dropped_frames_count_their_bus_time(channel):
    name, node = channel
    a = node(tx_queue_depth=2, node_name="ecu")
    fd = dict(arbitration_id=0x20, is_extended_id=False, is_fd=True, bitrate_switch=True, data=bytes(64),
              timestamp=0.0)
    for _ in range(3):
        a.send(can.Message(**fd))
    a.send(can.Message(arbitration_id=0x1ABCDEF0, data=b"\x01", timestamp=0.0))
    ch = SimChannel.get(name)
    one = fd_frame_bits(0x20, bytes(64), nominal_bitrate_bps=BITRATE, data_bitrate_bps=2_000_000)
    ext_bits = frame_bits(0x1ABCDEF0, b"\x01", extended=True)
    assert ch.stats.drops == {"ecu": 2}
    assert ch.stats.dropped_bits == one.arbitration_bits + one.data_phase_bits + ext_bits
    assert ch.stats.dropped_s == pytest.approx(one.duration_s + ext_bits * BIT_S)
    ch.advance(1e-4)                              # the first is on the wire, the second queued
    assert len(ch.pending()) == 2
    assert ch.pending_bits() == 2 * (one.arbitration_bits + one.data_phase_bits)
    assert ch.pending_s() == pytest.approx(2 * one.duration_s)


# ---- driving a channel: the README's snippet, and clock="wall" --------------------------

README = Path(__file__).resolve().parents[1] / "README.md"


def readme_snippet(after: str) -> str:
    """The first indented code block after the paragraph that starts with `after`."""
    text = README.read_text(encoding="utf-8")
    start = text.index(after)
    block = re.search(r"\n\n((?:    .*\n|\n)+)", text[start:])
    return "\n".join(line[4:] for line in block.group(1).splitlines())


def test_the_readme_simbus_snippet_runs_as_written():
    code = readme_snippet("A `simbus` channel delivers nothing")
    assert 'can.Bus(interface="simbus"' in code and 'clock="wall"' in code and ".advance(" in code
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""                      # every bus shut down, nothing warned
    # what the snippet's comments say it prints
    assert proc.stdout.splitlines() == ["None", "0.000144", "0x123 [1, 2, 3]"]
    assert (frame_bits(0x123, b"\x01\x02\x03") - IFS_BITS) * BIT_S == pytest.approx(0.000144)


@pytest.fixture
def wall_channel():
    yield from simbus_channel("wall", BITRATE, clock="wall")


def test_a_wall_clock_channel_delivers_by_itself_after_the_frame_time(wall_channel):
    name, node = wall_channel
    a, rx = node(), node()
    data = b"\x00" * 8
    on_wire = (frame_bits(0x10, data) - IFS_BITS) * BIT_S
    sent_at = SimChannel.get(name).wall_s()
    a.send(msg(0x10, data, 123.0))                # the timestamp is ignored: queued now
    got = rx.recv(1.0)
    assert got is not None and got.arbitration_id == 0x10
    received_at = SimChannel.get(name).wall_s()
    # stamped with its end of frame on the channel's clock, not before it could arrive
    assert sent_at + on_wire <= got.timestamp <= received_at
    assert got.timestamp < 1.0


def test_a_wall_clock_recv_waits_for_its_timeout_when_nothing_comes(wall_channel):
    _, node = wall_channel
    rx = node()
    t0 = time.monotonic()
    assert rx.recv(0.05) is None
    assert time.monotonic() - t0 >= 0.05


def test_a_wall_clock_channel_serves_a_notifier_thread_in_order_and_in_time(wall_channel):
    name, node = wall_channel
    a, rx = node(tx_queue_depth=64), node()
    reader = can.BufferedReader()
    notifier = can.Notifier(rx, [reader], timeout=0.01)
    try:
        for k in range(50):
            a.send(msg(0x100 + k % 8, bytes([k]), 0.0))
        got = []
        deadline = time.monotonic() + 5.0
        while len(got) < 50 and time.monotonic() < deadline:
            m = reader.get_message(0.1)
            if m is not None:
                got.append(m)
    finally:
        notifier.stop()
    assert len(got) == 50
    assert sorted(m.data[0] for m in got) == list(range(50))
    # one identifier's frames leave in the order they were queued
    for fid in range(0x100, 0x108):
        seq = [m.data[0] for m in got if m.arbitration_id == fid]
        assert seq == sorted(seq)
    # queued faster than the bus carries them: back to back on the wire
    stamps = [m.timestamp for m in got]
    assert stamps == sorted(stamps)
    assert stamps[-1] - stamps[0] >= 49 * frame_bits(0x100, b"\x00") * BIT_S * 0.99


def test_one_clock_per_channel_and_no_manual_advance_on_a_wall_clock(wall_channel):
    name, node = wall_channel
    node()
    with pytest.raises(ValueError, match="one clock per bus"):
        can.Bus(interface="simbus", channel=name, clock="sim")
    joined = can.Bus(interface="simbus", channel=name)   # no clock given: joins the wall clock
    try:
        assert SimChannel.get(name).clock == "wall"
    finally:
        joined.shutdown()
    with pytest.raises(ValueError, match="wall clock"):
        SimChannel.get(name).advance(1.0)
    with pytest.raises(ValueError, match="clock must be one of"):
        can.Bus(interface="simbus", channel=f"bad-{uuid.uuid4().hex[:8]}", clock="tai")


def test_acceptance_filters_are_python_cans_rule_applied_where_the_channel_delivers(channel):
    """can_filters / set_filters on a simbus node: exactly the frames python-can's own
    rule (BusABC._matches_filters) admits reach it, standard and extended, with an
    exact-id list (the ECUs' filters) and with masks; the frames are filtered before
    they are copied into its queue (a filtered node's queue never holds the others),
    and a node without filters still hears everything. Changing the filters drops what
    the new ones do not admit from the queue."""
    import can
    name, node = channel
    tx = node()
    exact = node(can_filters=[{"can_id": 0x103, "can_mask": 0x7FF, "extended": False},
                              {"can_id": 0x082, "can_mask": 0x7FF, "extended": False}])
    masked = node(can_filters=[{"can_id": 0x100, "can_mask": 0x700},                    # any 0x1xx, both formats
                               {"can_id": 0x18DA0000, "can_mask": 0x1FFF0000, "extended": True}])
    everyone = node()
    frames = [(0x103, False), (0x104, False), (0x082, False), (0x182, False), (0x103, True),
              (0x18DAF110, True), (0x18DB0001, True), (0x1FF, False), (0x100, True)]
    for k, (fid, ext) in enumerate(frames):
        tx.send(can.Message(arbitration_id=fid, is_extended_id=ext, data=bytes([k]), timestamp=0.0))
    ch = SimChannel.get(name)
    ch.advance(0.05)
    assert len(exact.rx_queue) == 2          # filtered on delivery, not on recv
    sent = [(m.arbitration_id, m.is_extended_id) for m in drain(everyone)]
    assert sorted(sent) == sorted(frames)
    for rx in (exact, masked):
        want = [f for f in sent if rx._matches_filters(can.Message(arbitration_id=f[0], is_extended_id=f[1]))]
        assert [(m.arbitration_id, m.is_extended_id) for m in drain(rx)] == want
    assert sorted(want) == sorted([(0x103, False), (0x104, False), (0x182, False), (0x103, True),
                                   (0x18DAF110, True), (0x1FF, False), (0x100, True)])
    # new filters: what is queued and not admitted is gone, what comes later obeys them
    tx.send(msg(0x104, b"\x01", 0.05))
    tx.send(msg(0x103, b"\x02", 0.05))
    ch.advance(0.1)
    masked.set_filters([{"can_id": 0x103, "can_mask": 0x7FF, "extended": False}])
    assert [m.arbitration_id for m in drain(masked)] == [0x103]
    masked.set_filters(None)
    tx.send(msg(0x104, b"\x03", 0.1))
    ch.advance(0.15)
    assert [m.arbitration_id for m in drain(masked)] == [0x104]
