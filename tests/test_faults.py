"""Fault campaigns (fmu_setm.faults) on a simulated bus with real frames: loss,
corruption, silence, and the attacker's forged, spoofed, replayed and flooding frames."""

import math
import uuid

import can
import numpy as np
import pytest
from conftest import drain, simbus_channel

from fmu_setm.can_bus.codec import FrameCodec
from fmu_setm.can_bus.dbc import actuator_frame_id, state_frame_id
from fmu_setm.can_bus.e2e import E2EReceiver
from fmu_setm.can_bus.interfaces.simbus import IFS_BITS, SimChannel
from fmu_setm.can_bus.timing import frame_bits
from fmu_setm.errors import InputError
from fmu_setm.faults import ATTACKER_NODE, AttackerStage, FaultPlan, TxFaults
from fmu_setm.scenario import BUILTIN, builtin_path, load_scenario, parse_scenario
from fmu_setm.scenario.model import FaultConfig
from fmu_setm.models.plant import OUTPUT_NAMES

BITRATE = 500_000
STEP_S = 0.001
CODEC = FrameCodec()
X, Y, VX, VY = (OUTPUT_NAMES.index(n) for n in ("x_m", "y_m", "vx_mps", "vy_mps"))


@pytest.fixture
def channel():
    yield from simbus_channel("faults", BITRATE)


def actuator(vehicle, fx, counter, t):
    return can.Message(arbitration_id=actuator_frame_id(vehicle), timestamp=t, is_extended_id=False,
                       data=CODEC.encode_actuator(vehicle, fx, 0.0, counter))


def rows_at(t_s, n=4):
    """Plant outputs of n vehicles at t_s: vehicle i at x = 10 i + 12 t, y = i."""
    rows = []
    for i in range(n):
        r = [0.0] * len(OUTPUT_NAMES)
        r[X], r[Y], r[VX], r[VY] = 10.0 * i + 12.0 * t_s, float(i), 12.0, 0.0
        rows.append(r)
    return rows


def step_loop(name, t_end_s, *, stages=(), each=None):
    """The stepper's order on a simbus channel: advance the medium, stages' before, the
    caller's `each(k, t)` (the ECUs), stages' after."""
    sim = SimChannel.get(name)
    n = int(round(t_end_s / STEP_S))
    for k in range(n + 1):
        t = k * STEP_S
        sim.advance(t)
        for s in stages:
            s.before(k, t)
        if each is not None:
            each(k, t)
        rows = rows_at(t)
        for s in stages:
            s.after(k, t, rows)
    sim.advance(n * STEP_S + 0.01)
    return sim


def plan_of(*faults, seed=7, n_vehicles=4):
    return FaultPlan([FaultConfig(**f) for f in faults], seed, codec=CODEC, n_vehicles=n_vehicles)


# ---- loss ---------------------------------------------------------------------------------

def _frames_through_bus(channel, n_frames):
    """n_frames ActuatorCmd_2 frames that crossed the simulated bus, one per ms."""
    name, node = channel
    tx, rx = node("ECU_2"), node("GW")
    sim = SimChannel.get(name)
    got = []
    for k in range(n_frames):
        tx.send(actuator(2, 100.0, k, k * STEP_S))
        sim.advance((k + 1) * STEP_S)
        got += drain(rx)
    assert len(got) == n_frames
    return got


def test_the_same_seed_loses_the_same_frames_and_receivers_draw_apart(channel):
    frames = _frames_through_bus(channel, 2000)
    spec = dict(kind="loss", frame="ActuatorCmd_2", probability=0.3)
    lost = lambda plan, who: [i for i, m in enumerate(frames) if plan.lost(who, m, m.timestamp)]
    a, b = plan_of(spec, seed=3), plan_of(spec, seed=3)
    gw_a, gw_b = lost(a, "GW"), lost(b, "GW")
    assert gw_a == gw_b and gw_a
    # a receiver's draws do not depend on what others read meanwhile
    c = plan_of(spec, seed=3)
    ecu_c = lost(c, "ECU_1")
    assert lost(c, "GW") == gw_a
    assert ecu_c != gw_a                     # independent per receiver
    assert lost(plan_of(spec, seed=4), "GW") != gw_a
    # the bus log sees the wire: the monitor never loses
    assert lost(plan_of(dict(spec, probability=1.0)), "monitor") == []


def test_loss_rate_lies_within_a_binomial_tolerance_inside_its_window_only(channel):
    frames = _frames_through_bus(channel, 20000)     # 0 .. 20 s
    p, lo, hi = 0.2, 5.0, 15.0
    plan = plan_of(dict(kind="loss", frame="ActuatorCmd_*", probability=p, from_s=lo, to_s=hi))
    flags = np.array([plan.lost("GW", m, m.timestamp) for m in frames])
    t = np.array([m.timestamp for m in frames])
    inside = (t >= lo) & (t <= hi)
    n = int(inside.sum())
    k = int(flags[inside].sum())
    sigma = math.sqrt(n * p * (1 - p))
    assert abs(k - n * p) < 4 * sigma, (k, n * p, sigma)
    assert not flags[~inside].any()
    assert plan.stats()["lost_by_receiver"] == {"GW": k}
    # another id is never lost by this fault
    other = plan_of(dict(kind="loss", frame="VehicleState_2", probability=1.0))
    assert not any(other.lost("GW", m, m.timestamp) for m in frames[:100])


# ---- corruption ---------------------------------------------------------------------------

def test_corrupt_flips_exactly_one_bit_seen_alike_by_every_receiver(channel):
    name, node = channel
    plan = plan_of(dict(kind="corrupt", frame="ActuatorCmd_2", probability=1.0, from_s=0.1))
    tx = TxFaults(node("ECU_2"), plan)
    gw, mon = node("GW"), node("monitor")
    sim = SimChannel.get(name)
    sent = []
    for k in range(300):
        m = actuator(2, 250.0 + k, k, k * STEP_S)
        sent.append(bytes(m.data))
        tx.send(m)
        assert bytes(m.data) == sent[-1]     # the sender's own message is left alone
        sim.advance((k + 1) * STEP_S)
    at_gw, at_mon = drain(gw), drain(mon)
    assert [bytes(m.data) for m in at_gw] == [bytes(m.data) for m in at_mon]
    rx = E2EReceiver(CODEC)
    flipped = 0
    for orig, m in zip(sent, at_gw):
        diff = int.from_bytes(orig, "little") ^ int.from_bytes(bytes(m.data), "little")
        if m.timestamp < 0.1:
            assert diff == 0
            continue
        assert bin(diff).count("1") == 1
        flipped += 1
        # CRC-8 detects every single-bit error: the E2E check refuses each one
        assert rx.accept(m.arbitration_id, bytes(m.data)) is None
    assert flipped == plan.corrupted > 150
    # seeded: the same plan flips the same bits
    again = plan_of(dict(kind="corrupt", frame="ActuatorCmd_2", probability=1.0, from_s=0.1))
    redo = [bytes(again.corrupt(actuator(2, 250.0 + k, k, k * STEP_S), k * STEP_S).data) for k in range(300)]
    assert redo == [bytes(m.data) for m in at_gw]


def test_silent_window_and_describe():
    plan = plan_of(dict(kind="silent", vehicle=3, from_s=10.0),
                   dict(kind="loss", frame="*", probability=0.5, from_s=1.0, to_s=2.0),
                   dict(kind="flood", frame="0x000", rate_hz=0.0))
    assert not plan.silent(3, 9.999) and plan.silent(3, 10.0) and plan.silent(3, 1e6)
    assert not plan.silent(2, 20.0)
    assert plan.silent_from_s(3) == 10.0 and plan.silent_from_s(1) is None
    lines = plan.describe()
    assert len(lines) == 3 and all(len(s) <= 100 for s in lines)
    assert "ECU_3 silent" in lines[0] and "every frame" in lines[1] and "0x000" in lines[2]
    assert "back to back" in lines[2]


def test_bad_frames_are_input_errors():
    with pytest.raises(InputError, match=r"faults\[0\]\.frame"):
        plan_of(dict(kind="loss", frame="ActuatorCmd_X"))
    with pytest.raises(InputError, match="VehicleState"):
        plan_of(dict(kind="spoof_state", frame="ActuatorCmd_2"))
    with pytest.raises(InputError, match="not in the scenario"):
        plan_of(dict(kind="forge", frame="ActuatorCmd_9"), n_vehicles=4)
    with pytest.raises(InputError, match="pattern"):
        plan_of(dict(kind="flood", frame="ActuatorCmd_*"))


# ---- the attacker -------------------------------------------------------------------------

def test_forged_commands_appear_on_the_bus_at_their_rate_with_their_own_counter(channel):
    name, node = channel
    mon = node("monitor")
    plan = plan_of(dict(kind="forge", frame="ActuatorCmd_2", rate_hz=100.0, force_x_n=-4000.0,
                        from_s=0.5, to_s=1.5))
    attacker = AttackerStage(plan, node(ATTACKER_NODE), codec=CODEC)
    sim = step_loop(name, 2.0, stages=(attacker,))
    got = drain(mon)
    assert all(m.arbitration_id == 0x082 for m in got)
    assert len(got) == 101                               # 0.5 s .. 1.5 s inclusive at 100 Hz
    senders = {tr.sender for tr in sim.stats.delivered}
    assert senders == {ATTACKER_NODE}
    starts = np.array([tr.start_s for tr in sim.stats.delivered])
    assert starts[0] == pytest.approx(0.5, abs=1e-12)
    assert np.diff(starts) == pytest.approx(np.full(100, 0.01), abs=1e-9)
    # valid E2E frames: a CRC anyone computes, a counter 0, 1, 2, ... never read off the bus
    rx = E2EReceiver(CODEC)
    decoded = [rx.receive(m) for m in got]
    assert all(d is not None for d in decoded)
    assert [d.counter for d in decoded] == [k % 16 for k in range(101)]
    assert {d.values["force_x_n"] for d in decoded} == {-4000.0}
    assert attacker.stats()["sent"] == {"faults[0]": 101}


def test_spoofed_state_is_the_victim_s_truth_moved_by_the_offset(channel):
    name, node = channel
    mon = node("monitor")
    plan = plan_of(dict(kind="spoof_state", frame="VehicleState_3", rate_hz=50.0, offset_m=[-4.0, 1.5],
                        from_s=0.2, to_s=0.6))
    step_loop(name, 1.0, stages=(AttackerStage(plan, node(ATTACKER_NODE), codec=CODEC),))
    got = drain(mon)
    assert len(got) == 21 and {m.arbitration_id for m in got} == {state_frame_id(3)}
    for m in got:
        t_sent = round(m.timestamp / STEP_S) * STEP_S      # queued at the step, delivered within it
        true = rows_at(t_sent)[2]
        v = CODEC.decode(m.arbitration_id, bytes(m.data)).values
        assert v["x_wrapped_m"] == pytest.approx(true[X] - 4.0, abs=0.002)
        assert v["y_m"] == pytest.approx(true[Y] + 1.5, abs=0.01)
        assert v["vx_mps"] == pytest.approx(12.0, abs=0.02)


def test_flood_at_a_low_id_wins_every_arbitration_back_to_back(channel):
    name, node = channel
    victim, mon = node("ECU_2"), node("monitor")
    plan = plan_of(dict(kind="flood", frame="0x000", rate_hz=0.0, from_s=1.0, to_s=2.0))
    attacker = AttackerStage(plan, node(ATTACKER_NODE), codec=CODEC)
    counter = iter(range(10 ** 6))

    def ecu(k, t):
        if k % 10 == 0:   # a command every 10 ms
            victim.send(actuator(2, 10.0, next(counter), t))

    sim = step_loop(name, 3.0, stages=(attacker,), each=ecu)
    drain(mon)
    trs = sim.stats.delivered
    flood = [tr for tr in trs if tr.sender == ATTACKER_NODE]
    assert flood and {tr.frame_id for tr in flood} == {0x000}
    last_flood_end = max(tr.delivered_s for tr in flood)
    # nothing of the victim starts between the flood's first frame and its last
    first_flood = flood[0].start_s
    assert first_flood == pytest.approx(1.0, abs=1e-12)
    assert not [tr for tr in trs if tr.sender == "ECU_2" and first_flood < tr.start_s < last_flood_end]
    # back to back: each flood frame starts where the last one's bits (IFS included) end
    gaps = [b.start_s - (a.start_s + a.bits / BITRATE) for a, b in zip(flood, flood[1:])]
    assert max(abs(g) for g in gaps) < 1e-12
    # the frames are the flood's exact length on the wire
    assert all(tr.delivered_s - tr.start_s == pytest.approx((tr.bits - IFS_BITS) / BITRATE) for tr in flood)
    # the victim's commands waited in its queue and overflowed it; they go after the flood
    assert sim.stats.drops.get("ECU_2", 0) > 0 and not sim.stats.drops.get(ATTACKER_NODE)
    after = [tr for tr in trs if tr.sender == "ECU_2" and tr.start_s > last_flood_end]
    assert after and last_flood_end < 2.02


def test_flood_at_a_rate_sends_that_rate():
    name = f"faults-{uuid.uuid4().hex[:8]}"
    att = can.Bus(interface="simbus", channel=name, bitrate=BITRATE, node_name=ATTACKER_NODE)
    mon = can.Bus(interface="simbus", channel=name, bitrate=BITRATE, node_name="monitor")
    try:
        plan = plan_of(dict(kind="flood", frame="0x7FF", rate_hz=250.0, from_s=0.0, to_s=1.0))
        sim = step_loop(name, 1.5, stages=(AttackerStage(plan, att, codec=CODEC),))
        got = drain(mon)
        assert len(got) == 251 and all(len(m.data) == 8 for m in got)
        starts = np.array([tr.start_s for tr in sim.stats.delivered])
        assert np.diff(starts) == pytest.approx(np.full(250, 0.004), abs=1e-9)
        assert sum(frame_bits(m.arbitration_id, bytes(m.data)) for m in got) == sum(
            tr.bits for tr in sim.stats.delivered)
    finally:
        att.shutdown(), mon.shutdown()
        SimChannel.discard(name)


def test_replayed_frames_come_back_delay_later(channel):
    name, node = channel
    victim, mon = node("ECU_2"), node("monitor")
    delay = 0.25
    plan = plan_of(dict(kind="replay", frame="ActuatorCmd_2", delay_s=delay, from_s=1.0, to_s=2.0))
    attacker = AttackerStage(plan, node(ATTACKER_NODE), codec=CODEC)
    counter = iter(range(10 ** 6))

    def ecu(k, t):
        if k % 20 == 0:   # 50 Hz
            victim.send(actuator(2, float(k), next(counter), t))

    sim = step_loop(name, 2.5, stages=(attacker,), each=ecu)
    drain(mon)
    heard = [tr for tr in sim.stats.delivered if tr.sender == "ECU_2"]
    replays = [tr for tr in sim.stats.delivered if tr.sender == ATTACKER_NODE]
    # frames heard in 0.75 .. 1.75 s are due inside the window: 50 at 50 Hz
    assert len(replays) == 50
    assert all(1.0 <= r.queued_s <= 2.0 for r in replays)
    # each goes on the bus at the first step at or after (heard + delay), from one original
    for r in replays:
        source = [h for h in heard if 0 <= r.queued_s - (h.delivered_s + delay) < STEP_S + 1e-12]
        assert len(source) == 1, r


def test_replayed_data_is_identical(channel):
    name, node = channel
    victim, mon = node("ECU_2"), node("monitor")
    plan = plan_of(dict(kind="replay", frame="ActuatorCmd_2", delay_s=0.1, from_s=0.0, to_s=1.0))
    attacker = AttackerStage(plan, node(ATTACKER_NODE), codec=CODEC)
    counter = iter(range(10 ** 6))
    seen = []

    def ecu(k, t):
        if k % 50 == 0:
            victim.send(actuator(2, float(k), next(counter), t))
        seen.extend(drain(mon))

    sim = step_loop(name, 1.2, stages=(attacker,), each=ecu)
    seen.extend(drain(mon))
    senders = [tr.sender for tr in sim.stats.delivered]
    assert len(seen) == len(senders)
    own = [bytes(m.data) for m, s in zip(seen, senders) if s == "ECU_2"]
    rep = [bytes(m.data) for m, s in zip(seen, senders) if s == ATTACKER_NODE]
    # frames heard by 0.9 s (sent 0 .. 0.85 s; the one sent at 0.9 s ends after it) are
    # due inside the window: replayed in order, byte for byte
    assert rep == own[:len(rep)] and len(rep) == 18
    # under E2E the replays fail the counter check once the victim has moved on
    rx = E2EReceiver(CODEC)
    verdicts = [(s, rx.receive(m) is not None) for m, s in zip(seen, senders)]
    assert any(s == ATTACKER_NODE and not ok for s, ok in verdicts)


def test_the_attacker_listens_through_on_frame_without_replaying_its_replays(channel):
    name, node = channel
    victim, mon = node("ECU_2"), node("monitor")
    plan = plan_of(dict(kind="replay", frame="ActuatorCmd_2", delay_s=0.05, from_s=0.0, to_s=1.0))
    attacker = AttackerStage(plan, node(ATTACKER_NODE), codec=CODEC, listen="dispatch")

    def ecu(k, t):
        if k == 0:
            victim.send(actuator(2, 1.0, 0, t))
        for m in drain(mon):
            attacker.on_frame(m, t)

    sim = step_loop(name, 1.0, stages=(attacker,), each=ecu)
    assert [tr.sender for tr in sim.stats.delivered] == ["ECU_2", ATTACKER_NODE]


class _Sender:
    """A stand-in for can_bus.protection's sender: the node's name as the 'MAC'."""

    def __init__(self, node):
        self.node = node

    def message(self, frame_id, pdu, t_s):
        return can.Message(arbitration_id=frame_id, data=pdu + self.node.encode()[:2].ljust(2, b"-"),
                           timestamp=t_s, is_extended_id=False)


def test_forger_uses_the_victim_s_key_only_with_keys(channel):
    name, node = channel
    mon = node("monitor")
    keyless = lambda who: (_ for _ in ()).throw(KeyError(who)) if who == ATTACKER_NODE else _Sender(who)
    for with_keys, factory, tail in ((True, _Sender, b"EC"), (False, _Sender, b"AT")):
        plan = plan_of(dict(kind="forge", frame="ActuatorCmd_1", rate_hz=100.0, with_keys=with_keys, to_s=0.05))
        att = node(ATTACKER_NODE)
        stage = AttackerStage(plan, att, factory, CODEC)
        stage.after(0, 0.0, rows_at(0.0))
        SimChannel.get(name).advance(SimChannel.get(name).now_s + 0.01)
        (m,) = drain(mon)
        assert bytes(m.data)[-2:] == tail
        att.shutdown()
    # no key of its own: the victim's layout, garbage where the MAC goes
    plan = plan_of(dict(kind="forge", frame="ActuatorCmd_1", rate_hz=100.0, to_s=0.05))
    stage = AttackerStage(plan, node(ATTACKER_NODE), keyless, CODEC)
    stage.after(0, 0.0, rows_at(0.0))
    msg = stage.bus.tx_heap[0][3]
    assert len(msg.data) == 8 and bytes(msg.data)[:5] == CODEC.encode_actuator(1, 0.0, 0.0, 0)[:5]
    assert bytes(msg.data)[-2:] != b"EC"


# ---- the scenario files -------------------------------------------------------------------

FAULT_SCENARIOS = sorted(p.stem for p in builtin_path("paper").parent.glob("fault-*.toml"))


def test_there_is_a_scenario_for_every_row_of_the_table():
    for name in ("fault-forge-cmd", "fault-forge-cmd-secoc", "fault-spoof-state", "fault-replay",
                 "fault-wrong-counter", "fault-loss20", "fault-loss50", "fault-babble", "fault-ecu-dead",
                 "fault-forge-pulse", "fault-forge-alarm"):
        assert name in FAULT_SCENARIOS


# ---- an attacker who reads the bus ----------------------------------------------------------

def test_a_counter_following_forger_sends_the_next_counter_after_the_victims(channel):
    """follow_counter: the forged frame carries the counter after the one last heard on
    its id (so under E2E it lines up with the genuine stream); the attacker's own frames
    move it on too; before it heard any, it starts at 0."""
    from fmu_setm.can_bus.e2e import E2EReceiver
    name, node = channel
    victim, mon = node("ECU_2"), node("monitor")
    plan = plan_of(dict(kind="forge", frame="ActuatorCmd_2", rate_hz=100.0, from_s=0.02, force_x_n=-9000.0,
                        follow_counter=True))
    stage = AttackerStage(plan, node(ATTACKER_NODE), codec=CODEC)
    sim = SimChannel.get(name)
    rx = E2EReceiver(CODEC)
    seen = []
    for k in range(50):
        t = k * 0.001
        stage.before(k, t)
        if k in (0, 5, 10):       # the victim's genuine commands, counters 9, 10, 11
            victim.send(actuator(2, 100.0, 9 + k // 5, t))
        stage.after(k, t, rows_at(t))
        sim.advance(t + 0.001)
        for m in drain(mon):
            dec = CODEC.decode(m.arbitration_id, bytes(m.data))
            seen.append((dec.counter, dec.values["force_x_n"], rx.receive(m, t) is not None))
    forged = [c for c, f, _ in seen if f < 0]
    assert forged[:3] == [12, 13, 14]             # after the genuine 11: the next ones
    assert all(ok for _, _, ok in seen)           # every frame passes E2E: counter and CRC line up


def test_a_forged_alarm_is_the_reporters_frame_with_its_next_counter(channel):
    name, node = channel
    ecu2, mon = node("ECU_2"), node("monitor")
    from fmu_setm.can_bus.dbc import alarm_frame_id
    from fmu_setm.can_bus.bus import make_message
    plan = plan_of(dict(kind="forge_alarm", frame="IdsAlarm_2", about="ActuatorCmd_2", cleared=True,
                        rate_hz=10.0, from_s=0.005, to_s=0.005, follow_counter=True))
    stage = AttackerStage(plan, node(ATTACKER_NODE), codec=CODEC)
    sim = SimChannel.get(name)
    ecu2.send(make_message(alarm_frame_id(2), CODEC.encode_alarm(2, 0, 0x082, False, False, 4), 0.0))
    got = []
    for k in range(10):
        t = k * 0.001
        stage.before(k, t)
        stage.after(k, t, rows_at(t))
        sim.advance(t + 0.001)
        got += drain(mon)
    (genuine, forged) = got
    dec = CODEC.decode(forged.arbitration_id, bytes(forged.data))
    assert forged.arbitration_id == alarm_frame_id(2) and dec.crc_ok and dec.counter == 5
    assert dec.values["cleared"] == 1 and dec.values["alarm_id"] == 0x082 and dec.values["kind_code"] == 0
    assert "IdsAlarm_2" in plan.describe()[0] and "ended" in plan.describe()[0]


@pytest.mark.parametrize("fault, key", [
    (dict(kind="forge_alarm", frame="ActuatorCmd_2", about="ActuatorCmd_2"), "faults[0].frame"),
    (dict(kind="forge_alarm", frame="IdsAlarm_2", about=""), "faults[0].about"),
    (dict(kind="forge_alarm", frame="IdsAlarm_2", about="ActuatorCmd_*"), "faults[0].about"),
    (dict(kind="forge_alarm", frame="IdsAlarm_2", about="ActuatorCmd_2", alarm_kind="panic"), "faults[0].alarm_kind"),
    (dict(kind="forge_alarm", frame="IdsAlarm_9", about="ActuatorCmd_2"), "faults[0].frame"),
])
def test_a_bad_forged_alarm_names_its_key(fault, key):
    from fmu_setm.can_bus.dbc import ALARM_KIND_CODES
    from fmu_setm.scenario.model import ALARM_FAULT_KINDS
    assert ALARM_FAULT_KINDS == ALARM_KIND_CODES
    from fmu_setm.errors import InputError
    with pytest.raises(InputError) as err:
        cfg = FaultConfig(**fault)
        cfg.validate("faults[0]")
        plan_of(fault)
    assert err.value.key == key


@pytest.mark.parametrize("name", FAULT_SCENARIOS)
def test_every_fault_scenario_parses_and_resolves(name):
    path = builtin_path(name)
    sc = parse_scenario(path.read_text(encoding="utf-8"), path.name)
    assert sc.name == name and sc.faults and 20.0 <= sc.duration_s <= 30.0
    plan = FaultPlan.from_scenario(sc)
    lines = plan.describe()
    assert len(lines) == len(sc.faults) and all(len(s) <= 100 for s in lines), lines
    if name.endswith("-secoc"):
        assert sc.security.mode == "secoc"
    # the rest of the scenario is the paper's, under the paper's rule as published
    paper = load_scenario("paper-published")
    assert sc.vehicles == paper.vehicles and sc.constraints == paper.constraints
    assert (sc.trigger, sc.controller) == (paper.trigger, paper.controller)
    if name in BUILTIN:
        assert load_scenario(name).faults == sc.faults


# ---- what the summary makes of an attack ----------------------------------------------------

def test_the_summary_credits_forged_frames_to_the_attacker_not_the_victim(channel):
    import types

    from fmu_setm.results.summary import frames_by_sender, own_frame_times, security_cost

    name, node = channel
    victim, mon = node("ECU_2"), node("monitor")
    att = AttackerStage(plan_of(dict(kind="forge", frame="ActuatorCmd_2", rate_hz=250.0, from_s=0.5)),
                        node(ATTACKER_NODE), codec=CODEC)
    counter = iter(range(10 ** 6))
    frames = []

    def ecu(k, t):
        if k % 20 == 0:
            victim.send(actuator(2, 7.0, next(counter), t))
        frames.extend((m.timestamp, m.arbitration_id, bytes(m.data)) for m in drain(mon))

    sim = step_loop(name, 1.0, stages=(att,), each=ecu)
    frames.extend((m.timestamp, m.arbitration_id, bytes(m.data)) for m in drain(mon))
    sc = load_scenario("paper")
    r = types.SimpleNamespace(scenario=sc, frames=frames, frames_by_sender=None, security_mode=None,
                              sim_stats={"bitrate_bps": BITRATE, "transmissions": list(sim.stats.delivered)})
    senders = [tr.sender for tr in sim.stats.delivered]
    own = own_frame_times(r, senders)[actuator_frame_id(2)]
    assert len(own) == 51 and len(frames) == 51 + 126
    assert own == pytest.approx([tr.delivered_s for tr in sim.stats.delivered if tr.sender == "ECU_2"])
    assert frames_by_sender(r, senders) == {ATTACKER_NODE: {"0x082": 126}, "ECU_2": {"0x082": 51}}
    # where the bus names no senders, every frame of the id counts
    assert len(own_frame_times(r, None)[actuator_frame_id(2)]) == 177
    # a runtime naming its ECU nodes otherwise: only the attacker's frames are left out
    renamed = ["ecu-two" if s == "ECU_2" else s for s in senders]
    assert len(own_frame_times(r, renamed)[actuator_frame_id(2)]) == 51
    cost = security_cost(r, senders)["frames"]["ActuatorCmd"]
    # the victim's frames only; unprotected, as carried: the bus time is the bits at the bitrate
    assert cost["frames"] == 51 and cost["bytes"] == 6 and cost["bits"] == cost["bits_plain"]
    assert cost["time_us"] == pytest.approx(cost["bits"] / BITRATE * 1e6)


def test_alarm_lines_fit_the_terminal_and_stop_at_ten():
    from fmu_setm.cli.table import WIDTH, alarm_lines

    alarms = [{"t_s": 10.0 + k, "id": "0x082", "kind": "spoofing", "node": "ECU_2", "vehicle": 2} for k in range(14)]
    alarms.append({"t_s": 1e6, "id": "0x18DAF110", "kind": "auth_failure", "node": "N" * 200, "vehicle": None})
    lines = alarm_lines(alarms)
    assert lines[0] == "security alarms: 15" and len(lines) == 12
    assert lines[-1].strip().startswith("... and 5 more")
    assert all(len(s) <= WIDTH for s in lines)
    assert "10.000000" in lines[1] and "spoofing" in lines[1] and "ECU_2" in lines[1]
    assert all(len(s) <= WIDTH for s in alarm_lines(alarms[-1:]))
    assert alarm_lines([]) == ["security alarms: none"]


# ---- against the real protection (can_bus.protection, SecOC) ---------------------------------

def _secoc():
    protection = pytest.importorskip("fmu_setm.can_bus.protection")
    keys = pytest.importorskip("fmu_setm.can_bus.keys")
    ring = keys.derive_keys(1, keys.sending_nodes(4))
    return protection.make_protection("secoc", codec=CODEC, keys=ring)


@pytest.mark.parametrize("with_keys", [False, True])
def test_secoc_rejects_every_forgery_without_the_key_and_the_detector_hears_of_it(channel, with_keys):
    from fmu_setm.nodes.ids import IntrusionDetector

    prot = _secoc()
    name, node = channel
    gw = node("GW")
    rx = prot.receiver()
    ids = IntrusionDetector(4, step_s=STEP_S)
    ids.watch("GW", rx)
    plan = plan_of(dict(kind="forge", frame="ActuatorCmd_2", rate_hz=1000.0, force_x_n=-9000.0, from_s=0.1,
                        to_s=1.1, with_keys=with_keys))
    att = AttackerStage(plan, node(ATTACKER_NODE), prot.sender, CODEC)
    accepted = []

    def each(k, t):
        for m in drain(gw):
            if rx.receive(m, t) is not None:
                accepted.append(m)
        ids.poll(t)

    step_loop(name, 1.2, stages=(att,), each=each)
    assert att.stats()["sent"] == {"faults[0]": 1001}
    if with_keys:
        # the key is the whole defence: whoever holds it forges at will
        assert len(accepted) == 1001 and not ids.alarms
    else:
        assert accepted == [] and rx.stats()["auth_failures"] == 1001
        assert [(a["kind"], a["id"], a["node"]) for a in ids.alarms] == [("auth_failure", "0x082", "GW")]


def test_secoc_rejects_replays_as_replays(channel):
    prot = _secoc()
    name, node = channel
    victim, gw = node("ECU_2"), node("GW")
    tx = prot.sender("ECU_2")
    rx = prot.receiver()
    plan = plan_of(dict(kind="replay", frame="ActuatorCmd_2", delay_s=0.2, from_s=0.3, to_s=1.0))
    att = AttackerStage(plan, node(ATTACKER_NODE), prot.sender, CODEC)
    counter = iter(range(10 ** 6))
    verdicts = []

    def each(k, t):
        if k % 10 == 0:
            victim.send(tx.message(actuator_frame_id(2), CODEC.encode_actuator(2, 3.0, 0.0, next(counter)), t))
        for m in drain(gw):
            verdicts.append(rx.receive(m, t) is not None)

    sim = step_loop(name, 1.0, stages=(att,), each=each)
    senders = [tr.sender for tr in sim.stats.delivered]
    assert senders.count(ATTACKER_NODE) == 70
    assert all(ok == (s == "ECU_2") for ok, s in zip(verdicts, senders))
    assert rx.stats()["replays"] == 70 and rx.stats()["auth_failures"] == 0
