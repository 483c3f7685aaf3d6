"""No frame crashes anything (issue 11, item 4): arbitrary python-can messages into the
simulated bus, the bus monitor and its candump log, the gateway and an ECU.

What is checked against something independent of the code under test: a frame's time
on the wire against can_bus.timing's exact bit counts at the channel's rates (the
interframe space at the nominal rate), the order of frames queued together against the
arbitration fields' bits as can_bus.timing lays them out (dominant 0 wins), what can go
on a wire against can_bus.frames.frame_kind and the 4-bit DLC field, and the candump
log against python-can's reader and can-utils' log2long / log2asc.
"""

from __future__ import annotations

import math
import os
import random
import shutil
import subprocess
import tempfile
import time
import traceback
import uuid
from collections import Counter
from pathlib import Path

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fmu_setm.can_bus.codec import FrameCodec
from fmu_setm.can_bus.dbc import actuator_frame_id, state_frame_id
from fmu_setm.can_bus.frames import CLASSIC, ERROR, EXTENDED, FD, MALFORMED, REMOTE, frame_kind
from fmu_setm.can_bus.interfaces.simbus import IFS_BITS, SimChannel
from fmu_setm.can_bus.log import DEFAULT_LOG_EPOCH_S, CandumpLogger
from fmu_setm.can_bus.timing import fd_frame_bits, frame_bits, stuffing_region
from fmu_setm.nodes.ecu import Ecu
from fmu_setm.nodes.gateway import Gateway
from fmu_setm.nodes.monitor import Monitor
from fmu_setm.scenario import load_scenario

BITRATE_BPS = 500_000
DATA_BITRATE_BPS = 2_000_000
N_VEHICLES = 4
PLATOON_IDS = [actuator_frame_id(v) for v in range(1, N_VEHICLES + 1)] + \
              [state_frame_id(v) for v in range(1, N_VEHICLES + 1)]
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
WIRE_KINDS = (CLASSIC, EXTENDED, REMOTE, FD)

# derandomized: the same examples on every run; no example database written
PROPERTY = settings(derandomize=True, database=None, deadline=None, max_examples=200,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
_CODEC = FrameCodec()


# ---- the messages ----------------------------------------------------------------------

def _platoon_payload(rng_vehicle: int, is_state: bool, counter: int, a: float, b: float) -> bytes:
    """A payload the receivers take for real: the DBC layout with a good CRC."""
    if is_state:
        return _CODEC.encode_state(rng_vehicle, 50.0 + a, b / 100.0, 20.0 + a / 100.0, 0.0, counter)
    return _CODEC.encode_actuator(rng_vehicle, a, b, counter)


payloads = st.one_of(
    st.binary(max_size=64),
    st.sampled_from(FD_LENGTHS).flatmap(lambda n: st.binary(min_size=n, max_size=n)),
    st.builds(_platoon_payload, st.integers(1, N_VEHICLES), st.booleans(), st.integers(0, 15),
              st.floats(-500, 500), st.floats(-500, 500)),
    st.none(),
)
frame_ids = st.one_of(st.sampled_from(PLATOON_IDS), st.integers(0, 0x7FF), st.integers(0, 0x1FFFFFFF),
                      st.integers(0, 2 ** 32))
rarely = st.integers(0, 5).map(lambda x: x == 0)


@st.composite
def messages(draw, t_max_s: float = 0.02):
    """Any python-can message: any id, either format, remote, error, FD, BRS, ESI, data
    of 0..64 bytes whatever the kind, a DLC that need not match the data."""
    kw = dict(arbitration_id=draw(frame_ids), is_extended_id=draw(st.booleans()),
              is_remote_frame=draw(rarely), is_error_frame=draw(rarely), is_fd=draw(st.booleans()),
              bitrate_switch=draw(st.booleans()), error_state_indicator=draw(st.booleans()),
              data=draw(payloads), timestamp=draw(st.floats(0.0, t_max_s)))
    dlc = draw(st.one_of(st.none(), st.integers(0, 70)))
    if dlc is not None:
        kw["dlc"] = dlc
    return can.Message(check=False, **kw)


def goes_on_wire(m: can.Message) -> bool:
    """What a controller can transmit: a data frame of a valid kind, or a remote frame
    whose DLC fits the 4-bit field."""
    kind = frame_kind(m)
    if kind == REMOTE:
        return 0 <= m.dlc <= 15
    return kind in (CLASSIC, EXTENDED, FD)


def expected_kind(m: can.Message) -> str:
    kind = frame_kind(m)
    return MALFORMED if kind == REMOTE and not goes_on_wire(m) else kind


def wire_time_s(m: can.Message) -> float:
    """The frame's bus time, IFS included, from can_bus.timing at the test's rates."""
    kind = frame_kind(m)
    fid, ext = m.arbitration_id, m.is_extended_id
    if kind == REMOTE:
        return frame_bits(fid, b"", ext, rtr=True, dlc=m.dlc) / BITRATE_BPS
    if kind == FD:
        return fd_frame_bits(fid, bytes(m.data), ext, m.bitrate_switch, nominal_bitrate_bps=BITRATE_BPS,
                             data_bitrate_bps=DATA_BITRATE_BPS if m.bitrate_switch else None,
                             esi=m.error_state_indicator).duration_s
    return frame_bits(fid, bytes(m.data), ext) / BITRATE_BPS


def frame_key(m: can.Message) -> tuple:
    """What identifies a frame on the wire (a remote frame carries its DLC, no data)."""
    kind = frame_kind(m)
    head = (m.arbitration_id, bool(m.is_extended_id), kind)
    if kind == REMOTE:
        return head + (int(m.dlc),)
    if kind == FD:
        return head + (bytes(m.data), bool(m.bitrate_switch), bool(m.error_state_indicator))
    return head + (bytes(m.data),)


def arbitration_bits(m: can.Message) -> tuple[int, ...]:
    """SOF's successors up to IDE (11-bit) or RTR (29-bit), as timing lays them out:
    what bitwise arbitration compares. FD frames send RRS = 0 where RTR is."""
    remote = frame_kind(m) == REMOTE
    bits = stuffing_region(m.arbitration_id, b"", bool(m.is_extended_id), remote, dlc=0)
    return tuple(bits[1:33] if m.is_extended_id else bits[1:14])


class Channel:
    """A fresh simbus channel with named nodes, shut down on exit."""

    def __init__(self, *names: str, depth: int = 64, bitrate_bps: int = BITRATE_BPS):
        self.name = f"prop-{uuid.uuid4().hex[:10]}"
        self.nodes = {n: can.Bus(interface="simbus", channel=self.name, bitrate=bitrate_bps,
                                 data_bitrate=DATA_BITRATE_BPS, tx_queue_depth=depth, node_name=n)
                      for n in names}
        self.sim = SimChannel.get(self.name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        for b in self.nodes.values():
            b.shutdown()
        SimChannel.discard(self.name)


def drain(bus) -> list[can.Message]:
    out = []
    while (m := bus.recv(0)) is not None:
        out.append(m)
    return out


# ---- simbus ----------------------------------------------------------------------------

@PROPERTY
@given(st.lists(st.tuples(st.sampled_from("ab"), messages()), max_size=40),
       st.lists(st.floats(0.0, 0.05), max_size=5))
def test_simbus_carries_or_rejects_every_message_and_times_it_exactly(sends, advances_s):
    with Channel("a", "b", "rx") as ch:
        queue = sorted(sends, key=lambda s: s[1].timestamp)
        for t_s in sorted(advances_s):
            # the frames stamped before t_s are sent before the medium runs to t_s
            while queue and queue[0][1].timestamp < t_s:
                sender, m = queue.pop(0)
                ch.nodes[sender].send(m)
            ch.sim.advance(t_s)
        for sender, m in queue:
            ch.nodes[sender].send(m)
        # long enough for every frame: 40 frames of at most ~0.7 ms
        ch.sim.advance(ch.sim.now_s + 1.0)
        got = {n: drain(b) for n, b in ch.nodes.items()}
        stats = ch.sim.stats

        accepted = [(s, m) for s, m in sends if goes_on_wire(m)]
        rejected = Counter(expected_kind(m) for _, m in sends if not goes_on_wire(m))
        assert stats.rejected_by_kind == dict(rejected)
        assert stats.sent_by_kind == dict(Counter(frame_kind(m) for _, m in accepted))
        assert not stats.drops and ch.sim.pending() == []
        # every frame is delivered to every other node, never to its sender
        assert Counter(map(frame_key, got["rx"])) == Counter(frame_key(m) for _, m in accepted)
        for me, other in (("a", "b"), ("b", "a")):
            assert Counter(map(frame_key, got[me])) == Counter(frame_key(m) for s, m in accepted if s == other)

        trs = stats.delivered
        assert len(trs) == len(got["rx"])
        assert all(x.delivered_s <= y.start_s for x, y in zip(trs, trs[1:]))   # one frame at a time
        assert [m.timestamp for m in got["rx"]] == [tr.delivered_s for tr in trs]
        for tr, m in zip(trs, got["rx"]):
            on_wire_s = wire_time_s(m)
            assert tr.frame_id == m.arbitration_id and tr.kind == frame_kind(m)
            assert tr.wire_s == pytest.approx(on_wire_s, rel=1e-12)
            assert tr.delivered_s - tr.start_s == pytest.approx(on_wire_s - IFS_BITS / BITRATE_BPS, rel=1e-9)
            assert tr.start_s >= tr.queued_s
            # a data frame's DLC on the wire is its data's length, whatever msg.dlc said
            assert m.dlc == (tr.dlc if tr.kind == REMOTE else len(m.data))
        assert ch.sim.busy_s() == pytest.approx(sum(wire_time_s(m) for m in got["rx"]))


@PROPERTY
@given(st.lists(st.tuples(st.sampled_from("ab"), messages(t_max_s=0.0)), min_size=1, max_size=30))
def test_frames_queued_together_leave_in_arbitration_order(sends):
    """All frames ready at once: each arbitration is won by the lowest arbitration bits
    (11-bit before 29-bit with the same base id, data before remote); equal bits, first
    queued."""
    with Channel("a", "b", "rx") as ch:
        for sender, m in sends:
            ch.nodes[sender].send(m)
        ch.sim.advance(1.0)
        got = drain(ch.nodes["rx"])
    expected = sorted((m for _, m in sends if goes_on_wire(m)), key=arbitration_bits)   # stable: send order
    assert [frame_key(m) for m in got] == [frame_key(m) for m in expected]


# ---- the monitor and its candump log ---------------------------------------------------

def _read_back(path) -> list[can.Message]:
    return list(can.LogReader(str(path)))


def _same_on_log(written: can.Message, back: can.Message) -> None:
    kind = frame_kind(written)
    assert frame_kind(back) == kind
    if kind == ERROR:
        return
    assert back.arbitration_id == written.arbitration_id
    assert back.is_extended_id == bool(written.is_extended_id)
    if kind == REMOTE:
        assert back.dlc == min(written.dlc, 8)       # candump writes SocketCAN's length
    else:
        assert bytes(back.data) == bytes(written.data)
    if kind == FD:
        assert (back.bitrate_switch, back.error_state_indicator) == (
            bool(written.bitrate_switch), bool(written.error_state_indicator))


@PROPERTY
@given(st.lists(messages(t_max_s=5.0), max_size=40), st.sampled_from([0.0, DEFAULT_LOG_EPOCH_S]))
def test_the_monitor_logs_and_counts_every_kind_and_the_log_reads_back(msgs, epoch_s):
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "bus.log")
        mon = Monitor(path, log_epoch_s=epoch_s)
        for m in msgs:
            mon.on_frame(m, 1.0)
        written = mon.frames_written
        logger = mon.logger
        mon.stop()
        kinds = Counter(expected_kind(m) for m in msgs)
        assert mon.kinds == kinds
        loggable = [m for m in msgs if expected_kind(m) != MALFORMED]
        assert written == len(loggable) and not logger.skipped      # the monitor logs no malformed one
        back = _read_back(path)
        assert len(back) == len(loggable)
        for w, b in zip(loggable, back):
            _same_on_log(w, b)
        stamps = [b.timestamp for b in back]
        assert stamps == sorted(stamps)
        # kept for the metrics: what took bus time (data and remote frames)
        kept = [m for m in loggable if frame_kind(m) != ERROR]
        assert [f[1] for f in mon.frames] == [m.arbitration_id for m in kept]
        loads = mon.load_frames()
        assert [(f.extended, f.rtr, f.fd) for f in loads] == [
            (bool(m.is_extended_id) and frame_kind(m) != CLASSIC, frame_kind(m) == REMOTE, frame_kind(m) == FD)
            for m in kept]


@PROPERTY
@given(st.lists(messages(t_max_s=5.0), max_size=40))
def test_the_candump_logger_writes_what_candump_could_and_counts_the_rest(msgs):
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "bus.log")
        with CandumpLogger(path, offset_s=DEFAULT_LOG_EPOCH_S) as logger:
            for m in msgs:
                logger(m)
        loggable = [m for m in msgs if expected_kind(m) != MALFORMED]
        assert logger.frames_written == len(loggable)
        assert sum(logger.skipped.values()) == len(msgs) - len(loggable)
        back = _read_back(path)
        assert len(back) == len(loggable)
        last_s = 0.0
        for w, b in zip(loggable, back):
            _same_on_log(w, b)
            # simulation time moved onto the epoch, to the microsecond; never back in time
            last_s = max(last_s, w.timestamp)
            assert b.timestamp - DEFAULT_LOG_EPOCH_S == pytest.approx(last_s, abs=1e-6)


@pytest.mark.parametrize("stamp", [None, math.nan, math.inf, -math.inf, -1.0, 2.0 ** 33, "soon"])
def test_a_stamp_candump_cannot_write_takes_the_last_one(tmp_path, stamp):
    path = tmp_path / "bus.log"
    with CandumpLogger(path) as logger:
        logger(can.Message(arbitration_id=0x101, is_extended_id=False, data=b"\x01", timestamp=1.5))
        bad = can.Message(arbitration_id=0x102, is_extended_id=False, data=b"\x02", check=False)
        bad.timestamp = stamp
        logger(bad)
    assert (logger.frames_written, logger.restamped) == (2, 1)
    assert [m.timestamp for m in _read_back(path)] == [1.5, 1.5]


def _one_of_each_kind() -> list[can.Message]:
    t = iter(range(1, 100))
    m = lambda **kw: can.Message(timestamp=next(t) * 1e-3, check=False, **kw)    # noqa: E731
    return [
        m(arbitration_id=0x101, is_extended_id=False, data=b"\x01\x02"),
        m(arbitration_id=0x101, is_extended_id=True, data=bytes(range(8))),
        m(arbitration_id=0x1ABCDEF0, data=b"\xff"),
        m(arbitration_id=0x081, is_extended_id=False, is_remote_frame=True, dlc=4),
        m(arbitration_id=0x1ABCDEF0, is_remote_frame=True, dlc=8),
        m(arbitration_id=0x123, is_extended_id=False, is_fd=True, bitrate_switch=True, data=bytes(range(64))),
        m(arbitration_id=0x12345678, is_fd=True, error_state_indicator=True, data=bytes(range(12))),
        m(arbitration_id=0x7FF, is_extended_id=False, is_fd=True, data=b""),
        m(is_error_frame=True, arbitration_id=0x4, data=bytes(3)),
        m(arbitration_id=0x800, is_extended_id=False, data=b"\x01"),            # malformed: skipped
        m(arbitration_id=0x100, is_extended_id=False, data=bytes(9)),           # malformed: skipped
        m(arbitration_id=0x100, is_extended_id=False, is_fd=True, data=bytes(9)),   # malformed: skipped
    ]


@pytest.fixture(scope="module")
def kinds_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("kinds") / "bus.log"
    msgs = _one_of_each_kind()
    mon = Monitor(path, log_epoch_s=DEFAULT_LOG_EPOCH_S)
    for msg in msgs:
        mon.on_frame(msg, 0.0)
    mon.stop()
    return path, [msg for msg in msgs if frame_kind(msg) != MALFORMED]


def test_every_kind_reads_back_with_python_can(kinds_log):
    path, written = kinds_log
    back = _read_back(path)
    assert [frame_kind(b) for b in back] == [CLASSIC, EXTENDED, EXTENDED, REMOTE, REMOTE, FD, FD, FD, ERROR]
    for w, b in zip(written, back):
        _same_on_log(w, b)


def _tool(name):
    if shutil.which(name) is None:
        pytest.skip(f"{name} (can-utils) is not on PATH")


def test_every_kind_survives_log2long(kinds_log):
    _tool("log2long")
    path, written = kinds_log
    with open(path, "rb") as log:
        out = subprocess.run(["log2long"], stdin=log, capture_output=True, check=True, text=True).stdout
    lines = out.splitlines()
    assert len(lines) == len(written)
    for line, w in zip(lines, written):
        fields = line.split()
        kind = frame_kind(w)
        if kind == ERROR:
            assert "ERRORFRAME" in line
            continue
        # 29-bit ids print with 8 hex digits, 11-bit ones with 3
        assert fields[2] == (f"{w.arbitration_id:08X}" if w.is_extended_id else f"{w.arbitration_id:03X}")
        if kind == REMOTE:
            assert "remote request" in line and fields[3] == f"[{w.dlc}]"
        elif kind == FD:
            assert fields[3] == f"[{len(w.data):02d}]"            # log2long prints FD lengths with 2 digits
            assert "".join(fields[4:4 + len(w.data)]) == bytes(w.data).hex().upper()
        else:
            assert fields[3] == f"[{len(w.data)}]"
            assert "".join(fields[4:4 + len(w.data)]) == bytes(w.data).hex().upper()


def test_every_kind_survives_log2asc(kinds_log):
    _tool("log2asc")
    path, written = kinds_log
    out = subprocess.run(["log2asc", "-I", str(path), "can0"], capture_output=True, check=True,
                         text=True).stdout
    lines = [ln for ln in out.splitlines() if ln[:1] == " "]        # the frame lines
    assert len(lines) == len(written)
    for line, w in zip(lines, written):
        fields = line.split()
        kind = frame_kind(w)
        if kind == ERROR:
            assert fields[2] == "ErrorFrame"
            continue
        ident = f"{w.arbitration_id:X}" + ("x" if w.is_extended_id else "")
        if kind == FD:
            assert fields[1] == "CANFD" and fields[4] == ident
            brs, esi, _, length = fields[5:9]
            assert (int(brs), int(esi), int(length)) == (w.bitrate_switch, w.error_state_indicator, len(w.data))
        else:
            assert fields[2] == ident
            assert fields[4] == ("r" if kind == REMOTE else "d")
            assert int(fields[5]) == (w.dlc if kind == REMOTE else len(w.data))


# ---- the gateway and the ECU -----------------------------------------------------------

_PAPER = load_scenario("paper")


def _gateway() -> Gateway:
    return Gateway(N_VEHICLES, lambda i, fx, fy: None, codec=FrameCodec(), command_timeout_s=1.0)


def _fail_with(what: str, example, exc: BaseException):
    pytest.fail(f"{what} raised on {example!r}:\n{''.join(traceback.format_exception(exc))}")


@PROPERTY
@given(st.lists(messages(t_max_s=5.0), max_size=40))
def test_the_gateway_takes_any_frame(msgs):
    gw = _gateway()
    for m in msgs:
        try:
            gw.on_frame(m, m.timestamp)
        except Exception as exc:          # noqa: BLE001 - the failing example is the report
            _fail_with("Gateway.on_frame", m, exc)


@PROPERTY
@given(st.lists(messages(t_max_s=5.0), max_size=40))
def test_an_ecu_takes_any_frame_delivered_to_it(msgs):
    """Every message put in the ECU's receive queue as a bus driver would (error frames
    and malformed ones too: a real bus may report them), then the ECU drains it."""
    with Channel("ECU_1") as ch:
        ecu = Ecu.from_scenario(_PAPER, 1, ch.nodes["ECU_1"])
        for m in sorted(msgs, key=lambda m: m.timestamp):
            ch.nodes["ECU_1"].rx_queue.append(m)
            try:
                ecu.receive(m.timestamp, 0.0)
            except Exception as exc:      # noqa: BLE001
                _fail_with("Ecu.receive", m, exc)


# ---- 100,000 random frames through the whole receiving side ---------------------------

def _random_message(rng: random.Random, t_s: float) -> can.Message:
    """A mixture: mostly frames of the platoon's ids (valid payloads, wrong lengths,
    other formats), random ids and lengths, remote, error and malformed ones."""
    r = rng.random()
    fid = rng.choice(PLATOON_IDS) if r < 0.6 else rng.randrange(0, 0x800 if r < 0.8 else 2 ** 29)
    if rng.random() < 0.5:
        data = _platoon_payload(rng.randint(1, N_VEHICLES), rng.random() < 0.5, rng.randrange(16),
                                rng.uniform(-500, 500), rng.uniform(-500, 500))
    else:
        data = rng.randbytes(rng.choice(FD_LENGTHS) if rng.random() < 0.7 else rng.randrange(65))
    kind = rng.random()
    # mostly the format the id fits, sometimes the other (an 11-bit format for a 29-bit id: malformed)
    kw = dict(arbitration_id=fid, data=data, timestamp=t_s,
              is_extended_id=(fid > 0x7FF) != (rng.random() < 0.15))
    if kind < 0.05:
        kw.update(is_remote_frame=True, dlc=rng.randrange(17))
    elif kind < 0.08:
        kw.update(is_error_frame=True)
    elif kind < 0.35:
        kw.update(is_fd=True, bitrate_switch=rng.random() < 0.7, error_state_indicator=rng.random() < 0.1)
    elif kind < 0.40:
        kw.update(arbitration_id=rng.randrange(2 ** 32))
    if rng.random() < 0.05:
        kw["dlc"] = rng.randrange(70)
    return can.Message(check=False, **kw)


N_RANDOM_FRAMES = 100_000


@pytest.mark.slow
def test_a_hundred_thousand_random_frames_crash_nothing_and_add_up(tmp_path):
    rng = random.Random(20261215)
    step_s = 0.001
    per_step = 15         # more than a 1 Mbit/s bus carries in 1 ms of this mixture: queues fill too
    names = ["attacker1", "attacker2", "monitor"] + [f"ECU_{v}" for v in range(1, N_VEHICLES + 1)]
    errors: list[str] = []
    sent = Counter()
    injected = Counter()
    with Channel(*names, depth=32, bitrate_bps=1_000_000) as ch:
        ecus = [Ecu.from_scenario(_PAPER, v, ch.nodes[f"ECU_{v}"]) for v in range(1, N_VEHICLES + 1)]
        gw = _gateway()
        mon = Monitor(tmp_path / "bus.log", log_epoch_s=DEFAULT_LOG_EPOCH_S)
        monitor_node = ch.nodes["monitor"]
        stats = ch.sim.stats

        def guarded(what, fn, *args):
            try:
                fn(*args)
            except Exception as exc:   # noqa: BLE001 - counted, and the first ones reported
                errors.append(f"{what} on {args!r}:\n{''.join(traceback.format_exception(exc))}"
                              if len(errors) < 5 else what)

        k = 0
        while len(stats.delivered) < N_RANDOM_FRAMES and k < 100_000:
            t_s = k * step_s
            for _ in range(per_step):
                m = _random_message(rng, t_s)
                sent[expected_kind(m)] += 1
                guarded("SimBus.send", ch.nodes[rng.choice(("attacker1", "attacker2"))].send, m)
                if not goes_on_wire(m):
                    # a bus driver may still report such a frame: hand it on as such
                    injected[expected_kind(m)] += 1
                    guarded("Monitor.on_frame", mon.on_frame, m, t_s)
                    guarded("Gateway.on_frame", gw.on_frame, m, t_s)
                    ch.nodes["ECU_1"].rx_queue.append(m)
            k += 1
            guarded("SimChannel.advance", ch.sim.advance, k * step_s)
            for msg in drain(monitor_node):
                guarded("Monitor.on_frame", mon.on_frame, msg, k * step_s)
                guarded("Gateway.on_frame", gw.on_frame, msg, k * step_s)
            for v, ecu in enumerate(ecus):
                guarded("Ecu.receive", ecu.receive, k * step_s, 20.0 * v)
        delivered = len(stats.delivered)
        pending = len(ch.sim.pending())
        mon.stop()

    assert not errors, f"{len(errors)} exceptions; the first:\n" + "\n".join(errors[:5])
    assert delivered >= N_RANDOM_FRAMES
    n_sent = sum(sent.values())
    drops = sum(stats.drops.values())
    assert drops > 0                      # the queues overflowed too
    # every frame: rejected (cannot go on a wire), dropped at a full queue, or queued;
    # every queued one delivered or still pending
    assert sum(stats.rejected_by_kind.values()) + drops + sum(stats.sent_by_kind.values()) == n_sent
    assert stats.rejected_by_kind == {k: n for k, n in sent.items() if k in (ERROR, MALFORMED)}
    assert sum(stats.sent_by_kind.values()) == delivered + pending
    assert set(stats.sent_by_kind) == set(WIRE_KINDS)
    # the monitor saw every delivered frame and every injected one, each by its kind
    assert mon.kinds == Counter(tr.kind for tr in stats.delivered) + injected
    assert len(mon.frames) == delivered
    back = sum(1 for _ in can.LogReader(str(tmp_path / "bus.log")))
    assert back == delivered + injected[ERROR]


# ---- the whole run on a bus without timing of its own (python-can's virtual) -------------

@pytest.fixture(scope="module")
def short_paper():
    import dataclasses
    return dataclasses.replace(load_scenario("paper"), duration_s=0.2)


@settings(PROPERTY, max_examples=8)
@given(st.lists(messages(), min_size=1, max_size=25))
def test_any_frames_on_a_virtual_bus_never_end_or_spoil_a_run(short_paper, fmu_dir, msgs):
    """Arbitrary python-can messages sent by another node onto the run's virtual bus while
    it runs: the run completes and writes its summary, whatever they are (29-bit ids,
    remote and error frames, FD flags on short data, DLCs that fit no field); a message
    python-can's virtual bus itself refuses is the sender's problem, not the run's."""
    import threading

    from fmu_setm import api
    channel = f"prop-{uuid.uuid4().hex[:8]}"
    started = threading.Event()

    def intruder():
        bus = can.Bus(interface="virtual", channel=channel)
        started.set()
        try:
            for m in msgs * 4:
                try:
                    bus.send(m)
                except Exception:  # noqa: BLE001 - what the sender's own bus refuses never reaches the run
                    pass
                time.sleep(0.005)
        finally:
            bus.shutdown()
    with tempfile.TemporaryDirectory() as d:
        t = threading.Thread(target=intruder, daemon=True)
        t.start()
        started.wait(5)
        s = api.run(short_paper, Path(d), bus=f"virtual:{channel}", figures=False, fmu_dir=fmu_dir)
        t.join(10)
        assert (Path(d) / "summary.json").is_file()
        assert s["bus"]["frames"] >= 8 and s["constraints"]["violations"] == 0
