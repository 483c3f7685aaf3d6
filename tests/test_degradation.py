"""Safe degradation (issue 11, item 3): the actuator's safe state when its ECU falls
silent, and the neighbours' degraded mode, piece by piece and in whole runs.

The faults are injected here in the simplest way that is still what a fault does on the
bus: a dead ECU sends and reads nothing from t_fault on; a starved bus (a babbling node
that lets no real frame through) means no ActuatorCmd or VehicleState reaches the
gateway or any ECU from t_fault on; a lossy receiver is the gateway's drop window. The
runs are the in-process run (sim.run) with its Gateway and Ecu classes swapped for
these thin subclasses, so every other part of the run is the one `fmu-setm run` uses.

Spacing bounds are checked as fmu_setm.results does it (violation_mask: every speed and
every formation edge's spacing, lower and upper bound, at every step)."""

import dataclasses
import math
import uuid

import can
import numpy as np
import pytest

from fmu_setm.can_bus.bus import make_message
from fmu_setm.can_bus.codec import FrameCodec
from fmu_setm.can_bus.dbc import actuator_frame_id, position_frame_id, state_frame_id, velocity_frame_id
from fmu_setm.can_bus.interfaces.simbus import SimChannel
from fmu_setm.control.law import Bounds
from fmu_setm.control.safety import (Limits, SafeStopConfig, SafetyConfig, acceleration_window, safe_stop_accel,
                                     safe_stop_target_mps)
from fmu_setm.nodes.ecu import Ecu
from fmu_setm.nodes.gateway import Gateway, safe_stop_plans
from fmu_setm.nodes.sensors import RowsSensing, SensorPublisher, SensorReader, sensor_filters
from fmu_setm.results.summary import edge_distances_m, violation_mask
from fmu_setm.scenario import load_scenario
from fmu_setm.sim import run as run_module
from fmu_setm.models.plant import OUTPUT_NAMES

LIMITS = Limits(-9000.0, 5400.0, 3000.0)
B = Bounds((3.0, 16.0), (-1.5, 1.5), (5.0, 20.0), 0.05)
STOP = SafeStopConfig()
CODEC = FrameCodec()
MASS_KG = 1750.0


# ---- the safe state's controller on its own ---------------------------------------------

def test_the_safe_state_brakes_comfortably_towards_the_lower_speed_bound_and_holds_the_lane():
    target = safe_stop_target_mps(B, STOP)
    assert B.vx_mps[0] + B.margin_mps < target < B.vx_mps[0] + 2.0
    # alone at 12 m/s: the comfortable deceleration, lateral speed driven to zero
    ax, ay = safe_stop_accel((0.0, 0.0), (12.0, 0.4), [], [], B, LIMITS, MASS_KG)
    assert ax == pytest.approx(-STOP.decel_mps2) and ay == pytest.approx(-STOP.lateral_gain_per_s * 0.4)
    assert -3.5 < ax < 0.0               # braking, within ISO 15622's comfort envelope
    # the closer to the target, the gentler; at the target nothing
    near = safe_stop_accel((0.0, 0.0), (target + 0.3, 0.0), [], [], B, LIMITS, MASS_KG)[0]
    assert -STOP.decel_mps2 < near < 0.0
    assert safe_stop_accel((0.0, 0.0), (target, 0.0), [], [], B, LIMITS, MASS_KG) == pytest.approx((0.0, 0.0))
    # below the target (never braked below it) it speeds up again, gently
    assert 0.0 < safe_stop_accel((0.0, 0.0), (target - 0.5, 0.0), [], [], B, LIMITS, MASS_KG)[0] <= STOP.decel_mps2


def test_the_safe_state_keeps_the_spacing_to_the_vehicle_ahead_and_behind():
    free = safe_stop_accel((0.0, 0.0), (12.0, 0.0), [], [], B, LIMITS, MASS_KG)[0]
    # the vehicle ahead 6 m away and 3 m/s slower: braking harder than the manoeuvre's own
    ahead = safe_stop_accel((0.0, 0.0), (12.0, 0.0), [(6.0, 0.0)], [(9.0, 0.0)], B, LIMITS, MASS_KG)[0]
    assert ahead < free - 1.0
    # ... and harder still when that vehicle is braking itself (its measured acceleration)
    braking = safe_stop_accel((0.0, 0.0), (12.0, 0.0), [(6.0, 0.0)], [(9.0, 0.0)], B, LIMITS, MASS_KG,
                              neigh_a=[(-2.0, 0.0)])[0]
    assert braking <= ahead
    # a follower 6 m behind closing at 3 m/s: the vehicle brakes less than it would alone
    # (it keeps the lower spacing bound to it), never more than its actuator gives
    behind = safe_stop_accel((0.0, 0.0), (12.0, 0.0), [(-6.0, 0.0)], [(15.0, 0.0)], B, LIMITS, MASS_KG)[0]
    assert free < behind <= LIMITS.force_x_max_n / MASS_KG


def test_a_measured_braking_neighbour_tightens_the_window_only_when_given():
    """neigh_a=None is today's filter exactly; a neighbour ahead measured braking asks
    for braking before the gap closes (the follower must match it)."""
    p, q = (0.0, 0.0), (6.1, 0.0)
    args = (p, (12.0, 0.0), [q], [(12.0, 0.0)], B, LIMITS, 1800.0, (0.0, 0.0), SafetyConfig(), [0.0, 0.0])
    assert acceleration_window(*args) == acceleration_window(*args, None) == acceleration_window(*args, [None])
    # same speeds, 1 m of gap: nothing to do for a neighbour holding its speed
    assert acceleration_window(*args)[0][1] == pytest.approx(3.0)
    # j braking at 2 m/s^2: no more speed-up than the gentle envelope leaves
    rate, gentle = SafetyConfig().spacing_rate_per_s, SafetyConfig().watched_decel_mps2
    c_max = math.sqrt(2.0 * gentle * (6.1 - 5.1))
    hi = acceleration_window(*args, [(-2.0, 0.0)])[0][1]
    assert hi == pytest.approx(rate * c_max - 2.0, abs=1e-6) and hi < 3.0
    # closing just below what that envelope allows: at least j's own braking, less the
    # rate at which the closing speed may still approach the envelope
    hi = acceleration_window(p, (12.0 + c_max - 0.1, 0.0), [q], [(12.0, 0.0)], B, LIMITS, 1800.0, (0.0, 0.0),
                             SafetyConfig(), [0.0, 0.0], [(-2.0, 0.0)])[0][1]
    assert hi == pytest.approx(-(2.0 - rate * 0.1), abs=1e-6)
    # a neighbour in the next lane (12 m beside) pulling away: followed along x before
    # the upper bound (its longitudinal room is sqrt(19.9^2 - 12^2) = 15.9 m)
    lo = acceleration_window(p, (8.0, 0.0), [(15.0, 12.0)], [(12.0, 0.0)], B, LIMITS, 1800.0, (0.0, 0.0),
                             SafetyConfig(), [0.0, 0.0], [(0.0, 0.0)])[0][0]
    assert lo > 0.0


# ---- the gateway's safe state ------------------------------------------------------------

def _rows(*vehicles):
    """Rows of plant outputs (OUTPUT_NAMES order) from (x, y, vx, vy) tuples."""
    out = []
    for x, y, vx, vy in vehicles:
        row = [0.0] * len(OUTPUT_NAMES)
        row[:4] = [x, y, vx, vy]
        out.append(row)
    return out


def test_the_gateway_safe_state_brakes_every_step_from_sensors_and_ends_with_a_command():
    sc = load_scenario("paper-published")
    plans = safe_stop_plans(sc)
    assert plans[2].neighbours == (1, 3) and plans[2].mass_kg == sc.vehicles[2].mass_kg
    forces, said = {}, []
    world = {"rows": _rows((12.0, 0.0, 12.0, 0.0), (24.0, 0.0, 12.0, 0.0), (24.0, 12.0, 12.0, 0.2),
                           (12.0, 12.0, 12.0, 0.0))}
    gw = Gateway.from_scenario(sc, lambda i, fx, fy: forces.__setitem__(i, (fx, fy)), codec=CODEC,
                               say=said.append, sense=lambda: world["rows"])
    assert gw.command_timeout_s == sc.bus.command_timeout_s == 1.0
    for v in range(1, 5):
        gw.on_frame(make_message(actuator_frame_id(v), CODEC.encode_actuator(v, 300.0, 0.0, 0), 0.0), 0.0)
    # ECUs 1, 2, 4 keep talking; ECU 3 is silent after t = 0
    for k in range(1, 12):
        t = 0.1 * k
        for v in (1, 2, 4):
            gw.on_frame(make_message(state_frame_id(v), CODEC.encode_state(v, 0.0, 0.0, 12.0, 0.0, k % 16), t), t)
        gw.check_timeouts(t + 0.001)
    assert gw.safe == [False, False, True, False]
    entered = [t for t, i, on in gw.transitions if on]
    assert entered == [pytest.approx(1.001)]          # the first check past 0 s + 1 s
    assert "AV3 actuator in safe state (braking to 4 m/s)" in said[-1]
    fx, fy = forces[2]
    mass = sc.vehicles[2].mass_kg
    # braking, not coasting: the manoeuvre's deceleration; the lateral drift driven out
    assert fx == pytest.approx(-STOP.decel_mps2 * mass) and fy < 0.0
    assert forces[0][0] == pytest.approx(300.0, abs=1)     # the others keep their commands
    # the next step with AV4 closing in fast from behind: evaluated again, it brakes less
    world["rows"][3][2] = 16.0
    world["rows"][3][0] = 18.5
    gw.check_timeouts(1.2)
    assert forces[2][0] > fx
    # the next accepted command ends the safe state
    gw.on_frame(make_message(actuator_frame_id(3), CODEC.encode_actuator(3, 123.0, 0.0, 1), 1.3), 1.3)
    assert not gw.safe[2] and forces[2][0] == pytest.approx(123.0, abs=1) and "are back" in said[-1]
    assert gw.transitions[-1] == (1.3, 2, False)
    gw.check_timeouts(1.35)
    assert forces[2][0] == pytest.approx(123.0, abs=1)       # no longer overridden


def test_a_heartbeat_lost_at_the_gateway_counts_as_silence():
    forces = {}
    gw = Gateway(1, lambda i, fx, fy: forces.__setitem__(i, fx), codec=CODEC, command_timeout_s=1.0,
                 drop=[(state_frame_id(1), 0.0, 10.0)])
    gw.on_frame(make_message(actuator_frame_id(1), CODEC.encode_actuator(1, 500.0, 0.0, 0), 0.0), 0.0)
    for k, t in enumerate((0.5, 1.0)):
        gw.on_frame(make_message(state_frame_id(1), CODEC.encode_state(1, 0.0, 0.0, 12.0, 0.0, k), t), t)
    gw.check_timeouts(1.01)
    assert gw.safe[0] and gw.dropped_on_request == 2


# ---- the ECU's degraded mode ---------------------------------------------------------------

@pytest.fixture
def simbus_pair():
    name = f"deg-{uuid.uuid4().hex[:6]}"
    ecu_bus = can.Bus(interface="simbus", channel=name, bitrate=500_000, node_name="ECU_2")
    peer = can.Bus(interface="simbus", channel=name, bitrate=500_000, node_name="peer")
    yield SimChannel.get(name), ecu_bus, peer
    ecu_bus.shutdown()
    peer.shutdown()
    SimChannel.discard(name)


def _drive(ecu, sim, peer, t0, t1, sensed=None, frames_of_3=True):
    """ECU_2 of the paper at its slot, 12 m/s, from t0 to t1 (1 ms steps); AV1 and AV3
    broadcast their true states every 100 ms (AV3 only if frames_of_3)."""
    sent = []
    for k in range(int(round(t0 * 1000)), int(round(t1 * 1000))):
        t = k * 0.001
        if k % 100 == 0:
            for v, (x0, y0) in ((1, (0.0, 0.0)), (3, (12.0, 12.0))):
                if v == 3 and not frames_of_3:
                    continue
                peer.send(make_message(state_frame_id(v), CODEC.encode_state(v, x0 + 12.0 * t, y0, 12.0, 0.0,
                                                                             (k // 100) % 16), t))
        sim.advance(t)
        ecu.receive(t, 12.0 + 12.0 * t)
        ecu.step(t, 12.0 + 12.0 * t, 0.0, 12.0, 0.0, sensed(t) if sensed else None)
    sim.advance(t1 - 1e-6)                 # what it sent by then (a frame takes < 0.5 ms)
    sent += [(m.arbitration_id, bytes(m.data)) for m in iter(lambda: peer.recv(0.0), None)]
    return sent


def test_sensing_is_not_read_while_every_neighbour_is_trusted(simbus_pair):
    """The nominal path is the event-triggered one: the same frames with or without
    sensing (here: sensing that lies by 3 m, which the ECU must not even look at)."""
    sc = load_scenario("paper-published")
    runs = []
    for lie in (None, lambda t: {1: (99.0, 99.0, 0.0, 0.0), 3: (99.0, 99.0, 0.0, 0.0)}):
        name = f"deg-{uuid.uuid4().hex[:6]}"
        ecu_bus = can.Bus(interface="simbus", channel=name, bitrate=500_000, node_name="ECU_2")
        peer = can.Bus(interface="simbus", channel=name, bitrate=500_000, node_name="peer")
        try:
            ecu = Ecu.from_scenario(sc, 2, ecu_bus)
            runs.append(_drive(ecu, SimChannel.get(name), peer, 0.0, 1.5, lie))
            assert ecu.degraded == set() and ecu.stats.degraded_steps == 0
        finally:
            ecu_bus.shutdown()
            peer.shutdown()
            SimChannel.discard(name)
    assert runs[0] == runs[1] and len(runs[0]) > 4


def test_a_distrusted_neighbour_leaves_the_formation_its_frames_are_ignored_and_sensors_watch_it(simbus_pair):
    sim, ecu_bus, peer = simbus_pair
    sc = load_scenario("paper-published")
    ecu = Ecu.from_scenario(sc, 2, ecu_bus)
    _drive(ecu, sim, peer, 0.0, 0.5)
    w3 = {n.index: n.weight for n in ecu.law.neighbours}[2]
    assert w3 == sc.formation.edge_weight
    ecu.distrust(3, 0.5, "spoofed VehicleState_3")
    assert ecu.degraded == {3} and {n.index: n.weight for n in ecu.law.neighbours}[2] == 0.0
    assert ecu.stats.distrusts == [(0.5, 3, "spoofed VehicleState_3")]
    before = ecu.estimates[3].t_s
    # AV3's frames keep coming (forged, as far as the ECU knows): never its estimate;
    # the ECU's radar sees AV3 only 5.5 m beside it, and its law uses that
    seen = lambda t: {3: (12.0 + 12.0 * t, 5.5, 12.0, 0.0)}
    _drive(ecu, sim, peer, 0.5, 1.2, seen)
    assert ecu.estimates[3].t_s == before
    assert ecu.stats.degraded_steps == 700 and ecu.stats.sensed_steps == 700
    # the headroom to the lower spacing bound from the sensed 5.5 m (its frames say 12 m,
    # far from every bound: headroom 1)
    cfg = ecu.law.safety
    zone = cfg.zone_share * (20.0 - 5.0)
    assert ecu.last_errors.headroom == pytest.approx((5.5 - 5.0 - cfg.spacing_margin_m) / zone, abs=1e-6)
    # trusted again: back in the formation with its next frame
    ecu.trust(3, 1.2)
    _drive(ecu, sim, peer, 1.2, 1.5)
    assert ecu.degraded == set() and ecu.estimates[3].t_s > before
    assert {n.index: n.weight for n in ecu.law.neighbours}[2] == sc.formation.edge_weight
    assert ecu.stats.trusts == [(1.2, 3)]


def test_a_silent_neighbour_is_watched_by_sensors_and_braked_for(simbus_pair):
    """AV3 stops talking and, seen by AV2's radar, brakes hard ahead of its slot: AV2
    (beside it) fires for its safety filter without any frame and slows down with it."""
    sim, ecu_bus, peer = simbus_pair
    sc = load_scenario("paper-published")
    ecu = Ecu.from_scenario(sc, 2, ecu_bus)
    _drive(ecu, sim, peer, 0.0, 0.5)
    events = ecu.stats.events
    # AV3 silent from 0.5 s; its radar sees it 10 m behind in the next lane, 6 m/s
    # slower: 15.6 m away, far from the 20 m bound, so z2 (AV3's weight is 0) and the
    # approach rule stay quiet, but the 5.9 m of longitudinal room left
    # (sqrt(19.9^2 - 12^2) - 10) cannot take 6 m/s of opening speed
    seen = lambda t: {3: (12.0 + 12.0 * t - 10.0, 12.0, 6.0, 0.0)}
    _drive(ecu, sim, peer, 0.5, 1.45, seen, frames_of_3=False)
    assert [j for _, j in ecu.stats.silences] == [3] and ecu.degraded == {3}
    assert ecu.last_errors.headroom == pytest.approx(1.0)
    _drive(ecu, sim, peer, 1.45, 1.6, seen, frames_of_3=False)
    assert ecu.stats.degraded_events >= 1 and ecu.stats.events > events
    # its command now brakes: it follows AV3 down rather than leave it behind
    assert ecu._held[0] < -1000.0


def test_the_sensor_reader_hands_over_the_neighbours_it_watches():
    from fmu_setm.can_bus.bus import open_bus
    channel = f"sens-{uuid.uuid4().hex[:6]}"
    tx, rx = open_bus("virtual", channel), open_bus("virtual", channel)
    try:
        pub = SensorPublisher(tx, CODEC)
        rows = _rows((1000.0, 0.0, 12.0, 0.0), (1012.0, 0.1, 11.0, 0.0), (1012.5, 12.0, 10.5, -0.2),
                     (1000.0, 12.0, 12.0, 0.0))
        pub.publish(3, 0.003, rows)
        reader = SensorReader(2, CODEC, 1012.0, neighbours=(1, 3))
        events = [e for e in (reader.on_frame(m) for m in iter(lambda: rx.recv(0.05), None)) if e is not None]
        assert [e[0] for e in events] == ["clock", "sample"]
        assert events[1][1].x_m == pytest.approx(1012.0, abs=1e-4)
        assert sorted(reader.sensed) == [1, 3]
        assert reader.sensed[3] == pytest.approx((1012.5, 12.0, 10.5, -0.2), abs=1e-4)
        assert reader.sensed[1][0] == pytest.approx(1000.0, abs=1e-4)
    finally:
        tx.shutdown()
        rx.shutdown()
    ids = {f["can_id"] for f in sensor_filters(2, (1, 3))}
    assert {position_frame_id(3), velocity_frame_id(1)} <= ids and position_frame_id(4) not in ids
    view = RowsSensing(rows)
    assert view.get(3) == (1012.5, 12.0, 10.5, -0.2) and view.get(5) is None


# ---- whole runs, in-process ----------------------------------------------------------------

def _faulty_run(sc, tmp_path, fmu_dir, monkeypatch, *, dead=None, starve_from=None, gateway_drop=()):
    """The in-process run with a fault: dead = (vehicle, t_s): that ECU sends and reads
    nothing from t_s on; starve_from: no ActuatorCmd or VehicleState reaches the
    gateway or any ECU from then on; gateway_drop: the gateway's drop windows. Returns
    (RunResult, the gateway)."""
    kept = {}
    frame_ids = {actuator_frame_id(v) for v in range(1, 65)} | {state_frame_id(v) for v in range(1, 65)}

    class FaultyGateway(Gateway):
        def __init__(self, *args, **kwargs):
            kwargs["drop"] = tuple(gateway_drop)
            super().__init__(*args, **kwargs)
            kept["gateway"] = self

        def on_frame(self, msg, t_s):
            if starve_from is not None and t_s >= starve_from and msg.arbitration_id in frame_ids:
                return
            super().on_frame(msg, t_s)

    class FaultyEcu(Ecu):
        def _dead(self, t_s):
            return dead is not None and self.vehicle == dead[0] and t_s >= dead[1]

        def receive(self, t_s, own_x_m):
            if self._dead(t_s):
                return
            if starve_from is not None and t_s >= starve_from:
                while self.bus.recv(0.0) is not None:
                    pass
                return
            super().receive(t_s, own_x_m)

        def step(self, t_s, *args, **kwargs):
            if self._dead(t_s):
                return False
            return super().step(t_s, *args, **kwargs)

    monkeypatch.setattr(run_module, "Gateway", FaultyGateway)
    monkeypatch.setattr(run_module, "Ecu", FaultyEcu)
    r = run_module.run_scenario(sc, tmp_path, fmu_dir=fmu_dir)
    return r, kept["gateway"]


def _last_frame_s(r, vehicle, before_s):
    """When the gateway last heard vehicle's ECU (a command or a state frame) before
    before_s: the step at which it read the frame the bus delivered (at its end of
    frame, the monitor's time) last."""
    ids = (actuator_frame_id(vehicle), state_frame_id(vehicle))
    delivered = max(t for t, fid, _ in r.frames if fid in ids and t < before_s)
    step = r.scenario.step_s
    return math.ceil(delivered / step - 1e-9) * step


def _at(r, t_s):
    return int(round(t_s / r.scenario.step_s))


def _check_dead_ecu(r, gw, t_fault, vehicle=3):
    sc = r.scenario
    i = vehicle - 1
    timeout, step = sc.bus.command_timeout_s, sc.step_s
    assert int(violation_mask(r).sum()) == 0
    entered = [(t, j) for t, j, on in gw.transitions if on]
    assert [j for _, j in entered] == [i] and not any(not on for _, _, on in gw.transitions)
    t_safe = entered[0][0]
    last = _last_frame_s(r, vehicle, t_fault + 1e-9)
    # the actuator goes safe within command_timeout_s (+ one step) of the last frame
    assert timeout < t_safe - last <= timeout + step + 1e-9
    fx, vx = r.signal("force_x_n"), r.signal("vx_mps")
    k = _at(r, t_safe)
    # braking, not coasting: the manoeuvre's deceleration at the plant, every step of
    # its first second (its follower is far enough behind not to push it yet)
    first = fx[k + 1:k + 1000, i]
    assert np.all(first < 0.0)
    assert np.allclose(first, -STOP.decel_mps2 * sc.vehicles[i].mass_kg, rtol=0.05)
    assert vx[k + 2000, i] < vx[k, i] - 1.5 * STOP.decel_mps2
    # its neighbours report it silent once, at the same deadline, and keep the bounds
    silent = sorted((v, j) for t, v, j in r.neighbour_silences)
    assert silent == [(2, 3), (4, 3)]
    for t, _, _ in r.neighbour_silences:
        assert t == pytest.approx(t_safe, abs=2 * step)
    edges, d = edge_distances_m(r)
    lo, hi = sc.constraints.spacing_m
    assert lo < d.min() and d.max() < hi
    # AV4 behind AV3 in its lane: never closer than the lower bound (no rear-end)
    assert d[:, edges.index((3, 4))].min() > lo
    return t_safe


def test_a_dead_ecu_brakes_its_vehicle_and_its_neighbours_keep_the_bounds(tmp_path, fmu_dir, monkeypatch):
    # the paper's formation settles by 2.4 s; ECU 3 dies at 3 s
    sc = dataclasses.replace(load_scenario("paper-published"), duration_s=9.0)
    r, gw = _faulty_run(sc, tmp_path, fmu_dir, monkeypatch, dead=(3, 3.0))
    _check_dead_ecu(r, gw, 3.0)


@pytest.mark.slow
def test_ecu_3_dead_from_10_s_of_the_paper_run(tmp_path, fmu_dir, monkeypatch):
    """The issue's case: in-process there was no safe state (371 N held) and a
    violation at 26.3 s; the split rig coasted AV3 into AV4's path."""
    sc = dataclasses.replace(load_scenario("paper-published"), duration_s=40.0)
    r, gw = _faulty_run(sc, tmp_path, fmu_dir, monkeypatch, dead=(3, 10.0))
    _check_dead_ecu(r, gw, 10.0)
    # the rest of the platoon slows down through the reference's deceleration (25..35 s)
    # with AV3 in its safe state throughout, never past a bound
    assert gw.safe[2]


def _check_starved(r, gw, t_fault):
    sc = r.scenario
    timeout, step = sc.bus.command_timeout_s, sc.step_s
    assert int(violation_mask(r).sum()) == 0
    entered = {j: t for t, j, on in gw.transitions if on}
    assert sorted(entered) == [0, 1, 2, 3] and all(gw.safe)
    for i, t in entered.items():
        last = _last_frame_s(r, i + 1, t_fault)
        assert timeout < t - last <= timeout + step + 1e-9
    vx = r.signal("vx_mps")
    target = safe_stop_target_mps(Bounds(tuple(sc.constraints.vx_mps), tuple(sc.constraints.vy_mps),
                                         tuple(sc.constraints.spacing_m), sc.constraints.margin_mps), STOP)
    # all brake together: at the end every vehicle is at the safe speed (less the offset
    # drag leaves a proportional speed loop), well above the lower bound
    assert np.all(np.abs(vx[-1] - target) < 0.3)
    assert np.all(vx[-1] > sc.constraints.vx_mps[0] + 0.5)
    # the formation's shape survives: the vehicles run the same manoeuvre, started up
    # to one heartbeat apart (the last frame each ECU got through) and from speeds a
    # little apart, so no spacing moves by more than that head start times the speed
    # lost, plus the speed difference over the time the manoeuvre takes (plus the
    # gusts' 0.5 m)
    spread_s = max(entered.values()) - min(entered.values())
    assert spread_s <= sc.trigger.max_silence_s + step
    _, d = edge_distances_m(r)
    k = _at(r, t_fault)
    lost = vx[k].max() - target
    moved = np.abs(d[-1] - d[k])
    assert np.all(moved <= spread_s * lost + np.ptp(vx[k]) * lost / STOP.decel_mps2 + 0.5), (moved, spread_s)


def test_a_starved_bus_brakes_every_vehicle_together(tmp_path, fmu_dir, monkeypatch):
    # from 12 m/s the safe speed is reached 8 s after the safe state (1 m/s^2)
    sc = dataclasses.replace(load_scenario("paper-published"), duration_s=14.0)
    r, gw = _faulty_run(sc, tmp_path, fmu_dir, monkeypatch, starve_from=3.0)
    _check_starved(r, gw, 3.0)


@pytest.mark.slow
def test_a_babbling_node_from_10_s_of_the_paper_run(tmp_path, fmu_dir, monkeypatch):
    sc = dataclasses.replace(load_scenario("paper-published"), duration_s=30.0)
    r, gw = _faulty_run(sc, tmp_path, fmu_dir, monkeypatch, starve_from=10.0)
    _check_starved(r, gw, 10.0)


def test_the_safe_state_is_braking_not_coasting_and_ends_when_commands_return(tmp_path, fmu_dir, monkeypatch):
    """The gateway loses AV3's commands and heartbeats from 3 to 6 s: its actuator
    brakes on its own sensors in between (never zero force), its ECU keeps running and
    commands again, and the first command the gateway takes ends the safe state."""
    lo_s, hi_s = 3.0, 6.0
    sc = dataclasses.replace(load_scenario("paper-published"), duration_s=12.0)
    r, gw = _faulty_run(sc, tmp_path, fmu_dir, monkeypatch,
                        gateway_drop=[(actuator_frame_id(3), lo_s, hi_s), (state_frame_id(3), lo_s, hi_s)])
    assert int(violation_mask(r).sum()) == 0
    assert [(j, on) for _, j, on in gw.transitions] == [(2, True), (2, False)]
    (t_on, _, _), (t_off, _, _) = gw.transitions
    last = _last_frame_s(r, 3, lo_s)
    assert sc.bus.command_timeout_s < t_on - last <= sc.bus.command_timeout_s + sc.step_s + 1e-9
    # back with the first command after the window the gateway takes: the first, or the
    # second if the end-to-end check refuses the first for the counter's jump
    after = [t for t, fid, _ in r.frames if fid == actuator_frame_id(3) and t > hi_s]
    assert len(after) >= 2 and after[0] <= t_off <= math.ceil(after[1] / sc.step_s) * sc.step_s + 1e-9
    applied = [t for t, i in gw.applied if i == 2]
    assert t_off in applied and not any(t_on <= t < t_off for t in applied)
    fx, vx = r.signal("force_x_n"), r.signal("vx_mps")
    k_on, k_off = _at(r, t_on), _at(r, t_off)
    safe_fx = fx[k_on + 1:k_off, 2]
    assert np.all(safe_fx < 0.0)           # braking at every step, not coasting at 0 N
    assert vx[k_off, 2] < vx[k_on, 2] - 1.0
    # afterwards the formation takes AV3 back: commands again, and back to its slot
    assert r.applied[k_off + 1:, 2].sum() > 5
    _, d = edge_distances_m(r)
    assert np.all(np.abs(d[-1] - d[_at(r, lo_s)]) < 1.0)


# ---- the split rig (threads on python-can's virtual bus, as tests/test_split.py) ------------

@pytest.mark.slow
def test_a_dead_ecu_in_the_split_rig_brakes_instead_of_coasting(tmp_path, fmu_dir, monkeypatch):
    """The issue's split-rig case (zero force at 10.7 s, then AV4 into the coasting
    AV3), on the HIL scenario cut short: ECU 3 dies at 2 s. The rig's actuator brakes
    from the plants' outputs; AV2's and AV4's ECU processes watch AV3 on the sensor bus.
    Wall-clock scheduling of the threads moves events: the checks hold for any."""
    import io
    import threading
    from pathlib import Path
    from fmu_setm import api
    from fmu_setm.sim import rig as rig_module
    sc = dataclasses.replace(load_scenario(str(Path(__file__).parent / "data" / "hil.toml")), duration_s=6.0)
    tag = uuid.uuid4().hex[:6]
    bus, sensors = f"virtual:fm-{tag}", f"virtual:sens-{tag}"
    logs = {v: io.StringIO() for v in range(1, 5)}
    results, kept = {}, {}
    run_rig = rig_module.run_rig

    def keep_result(*args, **kwargs):
        kept["result"] = run_rig(*args, **kwargs)
        return kept["result"]

    monkeypatch.setattr(rig_module, "run_rig", keep_result)

    def ecu(v):
        stop = (lambda t: t is not None and t >= 2.0) if v == 3 else None
        results[v] = api.ecu(sc, v, bus=bus, sensor_bus=sensors, log=logs[v], stop=stop)

    threads = [threading.Thread(target=ecu, args=(v,), daemon=True) for v in range(1, 5)]
    for t in threads:
        t.start()
    rig_log = io.StringIO()
    s = api.rig(sc, tmp_path, bus=bus, sensor_bus=sensors, speed=0.5, fmu_dir=fmu_dir, log=rig_log,
                command_timeout_s=sc.bus.command_timeout_s)
    for t in threads:
        t.join(60)
    assert not any(t.is_alive() for t in threads)
    assert s["constraints"]["violations"] == 0, rig_log.getvalue()
    safe = [line for line in rig_log.getvalue().splitlines() if "safe state" in line]
    assert len(safe) == 1 and "AV3 actuator in safe state (braking to 4 m/s)" in safe[0], rig_log.getvalue()
    t_safe = float(safe[0].split("t=")[1].split(" s")[0])
    assert "are back" not in rig_log.getvalue(), rig_log.getvalue()
    # ECU 3's last frame went out at most one heartbeat before it died
    timeout = sc.bus.command_timeout_s
    assert 2.0 + timeout - sc.trigger.max_silence_s - 0.01 < t_safe < 2.0 + timeout + 0.05
    for v in (2, 4):
        assert [x["neighbour"] for x in results[v]["silences"]] == [3], logs[v].getvalue()
        # from then on AV3 is watched on the sensor bus: every degraded step sees it
        deg = results[v]["degraded"]
        assert deg["steps"] > 1000 and deg["sensed_steps"] == deg["steps"]
    assert results[1]["degraded"]["steps"] == 0
    r = kept["result"]
    fx = r.signal("force_x_n")[:, 2]
    k = int(round(t_safe / sc.step_s))
    # braking from the safe state on, at the manoeuvre's deceleration, not coasting at
    # 0 N; here AV4, thread-scheduled, may still be accelerating towards its slot right
    # behind, and the safe state yields to it for a while (its lower spacing bound)
    first = fx[k + 1:k + 1000]
    assert np.count_nonzero(first < 0.0) > 0.5 * len(first) and not np.any(first == 0.0)
    assert np.median(fx[k + 1:k + 1000]) == pytest.approx(-STOP.decel_mps2 * sc.vehicles[2].mass_kg, rel=0.05)
    vx = r.signal("vx_mps")[:, 2]
    assert vx[k + 1500] < vx[k] - 1.0


def test_distrusted_commands_are_ignored_and_end_in_the_safe_state():
    """nodes.ids distrusts ActuatorCmd_j on a bus without authentication: the gateway
    ignores it, j's heartbeats (perhaps a healthy ECU beside the forger) no longer keep
    the actuator alive, and the safe state comes at once (the held command may be the
    forger's), not command_timeout_s later; only trust() ends it: the next command then."""
    forces, said = {}, []
    gw = Gateway(1, lambda i, fx, fy: forces.__setitem__(i, fx), codec=CODEC, command_timeout_s=1.0,
                 say=said.append)
    gw.on_frame(make_message(actuator_frame_id(1), CODEC.encode_actuator(1, 500.0, 0.0, 0), 0.0), 0.0)
    gw.distrust(1, 0.2, "spoofing of 0x081")
    for k in range(1, 11):
        t = 0.1 * k + 0.2
        gw.on_frame(make_message(actuator_frame_id(1), CODEC.encode_actuator(1, 5000.0, 0.0, k), t), t)
        gw.on_frame(make_message(state_frame_id(1), CODEC.encode_state(1, 0.0, 0.0, 12.0, 0.0, k), t), t)
        gw.check_timeouts(t)
    assert forces[0] == 0.0                # no sensors given: the safe state is 0 N here
    assert gw.safe[0] and gw.transitions == [(0.2, 0, True)]
    assert gw.stats()["ignored_distrusted"] == 10 and gw.applied == [(0.0, 0)]
    gw.trust(1, 1.3)
    gw.on_frame(make_message(actuator_frame_id(1), CODEC.encode_actuator(1, 700.0, 0.0, 11), 1.4), 1.4)
    assert not gw.safe[0] and forces[0] == pytest.approx(700.0, abs=1)
    assert "distrusted" in said[0] and "trusted again" in said[-2] and "are back" in said[-1]
