"""Intrusion detection (fmu_setm.nodes.ids) on a simulated bus with real frames: a node's
own ids, the per-id rate monitor, the receivers' alarms, one alarm per episode."""

import types
import uuid

import can
import pytest
from conftest import drain, simbus_channel

from fmu_setm.can_bus.codec import FrameCodec
from fmu_setm.can_bus.dbc import actuator_frame_id, state_frame_id
from fmu_setm.can_bus.interfaces.simbus import SimChannel
from fmu_setm.faults import ATTACKER_NODE, AttackerStage, FaultPlan
from fmu_setm.nodes.ids import DegradationPolicy, IntrusionDetector, detector_from_scenario, own_ids
from fmu_setm.scenario import load_scenario
from fmu_setm.scenario.model import FaultConfig
from fmu_setm.models.plant import OUTPUT_NAMES

BITRATE = 500_000
STEP_S = 0.001
CODEC = FrameCodec()


@pytest.fixture
def channel():
    yield from simbus_channel("ids", BITRATE)


def rows(n=4):
    r = [0.0] * len(OUTPUT_NAMES)
    return [list(r) for _ in range(n)]


def attacker(node, *faults, seed=1):
    plan = FaultPlan([FaultConfig(**f) for f in faults], seed, codec=CODEC, n_vehicles=4)
    return AttackerStage(plan, node(ATTACKER_NODE), codec=CODEC)


def run(name, t_end_s, stages, each):
    sim = SimChannel.get(name)
    for k in range(int(round(t_end_s / STEP_S)) + 1):
        t = k * STEP_S
        sim.advance(t)
        for s in stages:
            s.before(k, t)
        each(k, t)
        for s in stages:
            s.after(k, t, rows())
    return sim


class Ecu2:
    """A node that sends ActuatorCmd_2 and VehicleState_2 every `every` steps and watches
    its own ids on its receive path, as the ECUs do."""

    def __init__(self, node, ids, every=10, **kw):
        self.bus = node("ECU_2", **kw)
        self.ids = ids
        self.every = every
        self.counter = 0
        self.flagged = []

    def __call__(self, k, t):
        for msg in drain(self.bus):
            if self.ids.own_frame("ECU_2", msg, t, echoes=self.bus.receive_own_messages):
                self.flagged.append(msg)
        if k % self.every == 0:
            c, self.counter = self.counter, self.counter + 1
            self.bus.send(can.Message(arbitration_id=actuator_frame_id(2), timestamp=t, is_extended_id=False,
                                      data=CODEC.encode_actuator(2, 5.0, 0.0, c)))
            self.bus.send(can.Message(arbitration_id=state_frame_id(2), timestamp=t, is_extended_id=False,
                                      data=CODEC.encode_state(2, 12.0 + t, 0.0, 12.0, 0.0, c)))


def test_own_ids():
    assert own_ids("ECU_3", 4) == {0x083, 0x103, 0x004}          # command, state, alarm frame
    assert {0x7F0, 0x184, 0x001} <= own_ids("RIG", 4)
    assert own_ids("GW", 4) == frozenset() and own_ids("monitor", 4) == frozenset()


@pytest.mark.parametrize("echo", [False, True])
def test_spoofing_alarm_at_the_first_forged_frame_and_none_for_own_frames(channel, echo):
    name, node = channel
    ids = IntrusionDetector(4, step_s=STEP_S)
    ecu = Ecu2(node, ids, receive_own_messages=echo)
    att = attacker(node, dict(kind="forge", frame="ActuatorCmd_2", rate_hz=100.0, from_s=0.5, to_s=1.5))
    sim = run(name, 2.0, (att,), ecu)
    forged = [tr for tr in sim.stats.delivered if tr.sender == ATTACKER_NODE]
    assert len(forged) == 101
    (alarm,) = ids.alarms
    assert alarm == {"t_s": forged[0].delivered_s, "id": "0x082", "kind": "spoofing", "node": "ECU_2",
                     "vehicle": 2}
    # every forged frame was flagged for the caller to drop, and none of ECU_2's own
    assert len(ecu.flagged) == 101 and ids.events["spoofing"] == 101
    assert sim.stats.delivered[0].sender == "ECU_2"


def test_one_alarm_per_episode_and_a_new_one_after_it_ends(channel):
    name, node = channel
    cleared = []
    ids = IntrusionDetector(4, step_s=STEP_S, clear_after_s=0.5, on_clear=lambda a, t: cleared.append((a, t)))
    ecu = Ecu2(node, ids)
    att = attacker(node, dict(kind="spoof_state", frame="VehicleState_2", rate_hz=200.0, from_s=0.2, to_s=1.0),
                   dict(kind="spoof_state", frame="VehicleState_2", rate_hz=200.0, from_s=2.0, to_s=2.5))

    def each(k, t):
        ecu(k, t)
        ids.poll(t)

    sim = run(name, 4.0, (att,), each)
    forged = [tr for tr in sim.stats.delivered if tr.sender == ATTACKER_NODE]
    assert len(forged) == 161 + 101
    assert [(a["kind"], a["id"]) for a in ids.alarms] == [("spoofing", "0x102")] * 2
    first, second = ids.alarms
    assert first["t_s"] == forged[0].delivered_s
    assert second["t_s"] == min(tr.delivered_s for tr in forged if tr.start_s >= 2.0)
    # the first episode ended once 0.5 s passed without a forged frame; the second, the
    # same attacker back, only after twice that (a pulsed forger keeps it open longer)
    assert [a is first for a, _ in cleared] == [True, False]
    last_of_first = max(tr.delivered_s for tr in forged if tr.start_s < 2.0)
    last_of_second = max(tr.delivered_s for tr in forged)
    assert 0.5 < cleared[0][1] - last_of_first <= 0.5 + STEP_S
    assert 1.0 < cleared[1][1] - last_of_second <= 1.0 + STEP_S
    assert not ids.open_episodes()


def test_flooding_alarm_within_the_window_and_none_for_traffic_at_one_frame_per_step(channel):
    name, node = channel
    depth = 32
    ids = IntrusionDetector(4, step_s=STEP_S, max_rate_hz=2000.0, window_s=0.1, burst_frames=depth)
    # the same frames through a detector that allows no backlog
    strict = IntrusionDetector(4, step_s=STEP_S, max_rate_hz=2000.0, window_s=0.1, burst_frames=1)
    mon = node("monitor")
    ecu = Ecu2(node, ids, every=1, tx_queue_depth=depth)   # the periodic rule at 1 kHz: one frame per id per step
    att = attacker(node, dict(kind="flood", frame="0x000", rate_hz=0.0, from_s=1.0, to_s=2.0))

    def each(k, t):
        ecu(k, t)
        for m in drain(mon):
            ids.on_frame(m, t)
            strict.on_frame(m, t)

    sim = run(name, 3.0, (att,), each)
    # after the flood, ECU_2's queued backlog goes out back to back: a burst of its
    # transmit queue, not a flood
    assert {a["id"] for a in strict.alarms} > {"0x000"}
    (alarm,) = ids.alarms
    assert alarm["kind"] == "flooding" and alarm["id"] == "0x000" and alarm["vehicle"] is None
    assert alarm["node"] == "monitor"
    # flagged within the window of the first flood frame: 0x000 beyond max_rate_hz
    first = min(tr.start_s for tr in sim.stats.delivered if tr.sender == ATTACKER_NODE)
    assert 0.0 < alarm["t_s"] - first <= 0.1
    assert ids.events["flooding"] > 1000 and ids.rate_hz(0x000) > 2000.0


def test_an_event_triggered_id_may_go_once_per_step_and_no_faster(channel):
    name, node_500k = channel
    node = lambda who, **kw: node_500k(who, bitrate=1_000_000, **kw)   # room for 2 frames per step and more
    ids = IntrusionDetector(4, step_s=STEP_S, max_rate_hz=5000.0, window_s=0.05)
    mon = node("monitor")
    ecu = Ecu2(node, ids, every=1)
    # a babbler at VehicleState_3 twice per step: under max_rate_hz, over its expected rate
    att = attacker(node, dict(kind="flood", frame="VehicleState_3", rate_hz=2000.0, from_s=0.5))
    unknown = attacker(node, dict(kind="flood", frame="0x555", rate_hz=1500.0, from_s=0.5))

    def each(k, t):
        ecu(k, t)
        for m in drain(mon):
            ids.on_frame(m, t)

    run(name, 1.0, (att, unknown), each)
    assert [(a["id"], a["kind"], a["vehicle"]) for a in ids.alarms] == [("0x103", "flooding", 3)]
    assert 0.5 < ids.alarms[0]["t_s"] <= 0.55
    # the id outside the DBC ran at 1.5 kHz, below max_rate_hz: no alarm
    assert ids.rate_hz(0x555) == pytest.approx(1500.0, rel=0.05)


def test_receivers_alarms_become_one_alarm_per_id_and_kind():
    gw = types.SimpleNamespace(alarms=[])
    ecu3 = types.SimpleNamespace(alarms=[])
    seen = []
    ids = IntrusionDetector(4, step_s=STEP_S, on_alarm=seen.append)
    ids.watch("GW", gw)
    ids.watch("ECU_3", ecu3)
    for k in range(100):
        t = 1.0 + k * 0.01
        gw.alarms.append((t, 0x082, "auth_failure"))
        if k % 2:
            gw.alarms.append((t, 0x082, "replay"))
        if k == 50:
            ecu3.alarms.append((t, 0x104, "replay"))
        ids.poll(t)
    assert [(a["node"], a["id"], a["kind"], a["vehicle"]) for a in ids.alarms] == [
        ("GW", "0x082", "auth_failure", 2), ("GW", "0x082", "replay", 2), ("ECU_3", "0x104", "replay", 4)]
    assert seen == ids.alarms
    assert ids.events["auth_failure"] == 100 and ids.events["replay"] == 51
    assert ids.alarms[0]["t_s"] == 1.0 and ids.alarms[2]["t_s"] == pytest.approx(1.5)


class FakeEcu:
    def __init__(self, vehicle, neighbours):
        self.vehicle = vehicle
        self.neighbour_ids = neighbours
        self.log = []

    def distrust(self, j, t_s, reason):
        self.log.append(("distrust", j, t_s, reason))

    def trust(self, j, t_s):
        self.log.append(("trust", j, t_s))


@pytest.mark.parametrize("authenticated", [False, True])
def test_the_policy_distrusts_the_vehicle_concerned_for_the_rest_of_the_run(authenticated):
    """The episodes end (the forger paused); nobody trusts vehicle 2 again: the gateway
    cannot know which command was forged, the neighbours not when the next will come."""
    # the paper's ring: 1-2, 2-3, 3-4, 4-1
    ecus = [FakeEcu(1, [2, 4]), FakeEcu(2, [1, 3]), FakeEcu(3, [2, 4]), FakeEcu(4, [3, 1])]
    gw = FakeEcu(0, [])
    policy = DegradationPolicy(ecus, gw, authenticated=authenticated)
    ids = policy.attach(IntrusionDetector(4, step_s=STEP_S, clear_after_s=0.5))
    spoofed_cmd = can.Message(arbitration_id=0x082, data=CODEC.encode_actuator(2, 0, 0, 0), timestamp=1.0,
                              is_extended_id=False)
    spoofed_state = can.Message(arbitration_id=0x102, data=bytes(8), timestamp=1.2, is_extended_id=False)
    assert ids.own_frame("ECU_2", spoofed_cmd, 1.0) and ids.own_frame("ECU_2", spoofed_state, 1.2)
    ids.poll(1.6)          # the first episode has ended, the second not yet
    ids.poll(1.8)
    assert not ids.open_episodes() and policy.cleared == 2
    assert [e.log for e in ecus] == [
        [("distrust", 2, 1.0, "spoofing of 0x082")], [], [("distrust", 2, 1.0, "spoofing of 0x082")], []]
    if authenticated:
        assert gw.log == []
    else:
        assert gw.log == [("distrust", 2, 1.0, "spoofing of 0x082")]
    # replays and bad MACs were rejected by their receiver: reported, nobody distrusted
    receiver = types.SimpleNamespace(alarms=[(2.0, 0x104, "replay"), (2.0, 0x084, "auth_failure")])
    ids.watch("GW", receiver)
    ids.poll(2.0)
    assert len(ids.alarms) == 4 and all(len(e.log) == 1 for e in ecus if e.log)


def test_detector_from_scenario_uses_the_security_section():
    sc = load_scenario("paper")
    ids = detector_from_scenario(sc)
    assert ids.max_rate_hz == sc.security.max_rate_hz
    assert ids.expected_rate_hz[actuator_frame_id(4)] == pytest.approx(1.0 / sc.step_s)


def test_alarm_frames_carry_an_episode_to_a_listener_that_acts_on_it():
    """nodes.alarms: a detector's episode goes out as two frames (start, end) and a
    listener on another node raises the same alarm, which its policy acts on; the end is
    heard and counted but trusts nobody again (it is what a forger would send); a frame
    with a bad CRC, an undecodable kind and the listener's own alarm id are not taken;
    a repeated start is one episode."""
    import can
    from fmu_setm.can_bus.codec import FrameCodec
    from fmu_setm.can_bus.protection import make_protection
    from fmu_setm.nodes.alarms import AlarmListener, AlarmSender

    class Wire:
        def __init__(self):
            self.sent = []

        def send(self, msg, timeout=None):
            self.sent.append(msg)

    class Neighbour:
        vehicle, neighbour_ids = 3, [2, 4]

        def __init__(self):
            self.calls = []

        def distrust(self, j, t_s, reason):
            self.calls.append(("distrust", j, t_s, reason))

        def trust(self, j, t_s):
            self.calls.append(("trust", j, t_s))

    codec, prot = FrameCodec(), make_protection("e2e")
    wire = Wire()
    tx = AlarmSender(wire, prot.sender("ECU_2"), codec, 2)
    alarm = {"t_s": 1.5, "id": "0x102", "kind": "spoofing", "node": "ECU_2", "vehicle": 2}
    tx.raised(alarm)
    tx.raised(alarm)                                        # the same episode, sent again
    tx.cleared(alarm, 2.75)
    assert [m.arbitration_id for m in wire.sent] == [0x003] * 3 and tx.sent == 3
    ecu3 = Neighbour()
    policy = DegradationPolicy([ecu3], None, codec=codec)
    det = IntrusionDetector(4, step_s=STEP_S)
    rx = AlarmListener(prot.receiver(), codec, "ECU_3", vehicle_of=det.vehicle_of, own_vehicle=3,
                       on_alarm=policy.on_alarm, on_clear=policy.on_clear)
    bad = can.Message(arbitration_id=0x003, data=bytes(wire.sent[0].data[:-1]) + b"\x00", is_extended_id=False)
    own = can.Message(arbitration_id=0x004, data=codec.encode_alarm(3, 0, 0x103, False, False, 0),
                      is_extended_id=False)
    for t, msg in ((1.6, bad), (1.6, own), (1.7, wire.sent[0]), (1.8, wire.sent[1]), (2.8, wire.sent[2])):
        rx.on_frame(msg, t)
    assert [(a["node"], a["id"], a["kind"], a["vehicle"], a["t_s"]) for a in rx.alarms] == \
        [("ECU_2", "0x102", "spoofing", 2, 1.7)]
    assert ecu3.calls == [("distrust", 2, 1.7, "spoofing of 0x102")]
    assert rx.stats() == {"heard": 1, "cleared": 1, "ignored": 1}


def test_an_alarm_the_bus_refuses_is_counted_not_raised():
    import can
    from fmu_setm.can_bus.codec import FrameCodec
    from fmu_setm.can_bus.protection import make_protection
    from fmu_setm.nodes.alarms import AlarmSender

    class Full:
        def send(self, msg, timeout=None):
            raise can.CanOperationError("transmit buffer full")

    tx = AlarmSender(Full(), make_protection("e2e").sender("RIG"), FrameCodec(), 0)
    tx.raised({"t_s": 1.0, "id": "0x000", "kind": "flooding", "node": "rig", "vehicle": None})
    assert (tx.sent, tx.refused) == (0, 1)


def test_an_id_text_reads_back_as_its_id():
    from fmu_setm.nodes.ids import id_of_text, id_text
    for fid, ext in ((0x000, False), (0x082, False), (0x7FF, False), (0x7FF, True), (0x18DAF110, True)):
        assert id_of_text(id_text(fid, ext)) == (fid, ext)


# ---- what a frame on a node's own id proves ------------------------------------------------

def _own_check_frames(mode):
    """ECU_2's genuine command and state (sent through the detector's own_sent), a copy of
    each sent again, a bit-flipped copy, a remote frame on its id, a keyless forgery
    with a good E2E CRC, and (secoc) a forgery signed with ECU_2's key."""
    from fmu_setm.can_bus.keys import derive_keys, sending_nodes
    from fmu_setm.can_bus.protection import make_protection
    keys = derive_keys(3, sending_nodes(4))
    prot = make_protection(mode, codec=CODEC, keys=keys if mode == "secoc" else None)
    from fmu_setm.nodes.ids import OwnFrameCheck
    tx = prot.sender("ECU_2")
    fid = actuator_frame_id(2)
    genuine = tx.message(fid, CODEC.encode_actuator(2, 100.0, 0.0, 0), 1.0)
    flipped = can.Message(arbitration_id=fid, data=bytearray(genuine.data), timestamp=1.01, is_fd=genuine.is_fd,
                          bitrate_switch=genuine.bitrate_switch, is_extended_id=False)
    flipped.data[1] ^= 0x10
    remote = can.Message(arbitration_id=fid, is_remote_frame=True, dlc=6, timestamp=1.02, is_extended_id=False)
    keyless = make_protection("e2e", codec=CODEC).sender("ATTACKER").message(
        fid, CODEC.encode_actuator(2, -9000.0, 0.0, 1), 1.03)
    copy = can.Message(arbitration_id=fid, data=bytes(genuine.data), timestamp=1.04, is_fd=genuine.is_fd,
                       bitrate_switch=genuine.bitrate_switch, is_extended_id=False)
    frames = {"copy": copy, "flipped": flipped, "remote": remote, "keyless": keyless}
    if mode == "secoc":
        thief = make_protection("secoc", codec=CODEC, keys=keys).sender("ECU_2")
        thief.skip(fid, 1 << 12)
        frames["with_key"] = thief.message(fid, CODEC.encode_actuator(2, -9000.0, 0.0, 2), 1.05)
    out = {}
    for name, msg in frames.items():
        # each on a detector of its own (one episode per id and kind would hide the next)
        det = IntrusionDetector(4, step_s=STEP_S, codec=CODEC)
        det.own_check = OwnFrameCheck(prot)
        det.own_sent("ECU_2", genuine, 1.0)
        assert det.own_frame("ECU_2", msg, msg.timestamp)      # dropped, whatever it is
        assert len(det.alarms) <= 1
        out[name] = det.alarms[0]["kind"] if det.alarms else (
            "ignored" if det.events["ignored_on_own_id"] == 1 else "nothing")
    return out


def test_under_secoc_only_a_key_holder_on_my_id_is_spoofing():
    """Item 5: a keyless frame (bad MAC), a bit-flipped copy and a copy of my own frame
    sent again are refused by every receiver: an auth failure or a replay, reported, not a
    spoofing that would make my neighbours distrust me; a remote frame carries nothing;
    only a frame with a valid MAC and fresh freshness (someone holds my key) is spoofing."""
    kinds = _own_check_frames("secoc")
    assert kinds == {"copy": "replay", "flipped": "auth_failure", "remote": "ignored",
                     "keyless": "auth_failure", "with_key": "spoofing"}


def test_under_e2e_a_bit_flipped_copy_or_a_remote_frame_is_not_spoofing_a_good_crc_is():
    """Under e2e anyone computes the CRC: a forgery or a copy with a good one is spoofing
    (the receivers may take it); a bit-flipped copy fails the CRC every receiver checks
    (an auth failure), a remote frame carries nothing (ignored)."""
    kinds = _own_check_frames("e2e")
    assert kinds["flipped"] == "auth_failure" and kinds["remote"] == "ignored"
    assert kinds["keyless"] == "spoofing" and kinds["copy"] == "spoofing"


def test_a_policy_given_auth_failures_and_replays_on_an_own_id_distrusts_nobody():
    ecus = [FakeEcu(1, [2, 4]), FakeEcu(3, [2, 4])]
    gw = FakeEcu(0, [])
    policy = DegradationPolicy(ecus, gw, authenticated=False)
    for kind in ("auth_failure", "replay"):
        policy.on_alarm({"t_s": 1.0, "id": "0x082", "kind": kind, "node": "ECU_2", "vehicle": 2})
    assert all(e.log == [] for e in ecus) and gw.log == []
