"""Communication that pays: the dynamic rule, state frames on drift, neighbours without
echoes, the safety filter at the actuator, the learning signal in velocity units, and the
default scenario's targets over seeds 1 to 10 and in every stress scenario
(docs/method.md "Communication that pays")."""

import dataclasses
import math

import numpy as np
import pytest

from fmu_setm.can_bus.bus import make_message
from fmu_setm.can_bus.codec import FrameCodec
from fmu_setm.can_bus.dbc import actuator_frame_id, state_frame_id
from fmu_setm.can_bus.e2e import TxCounter
from fmu_setm.control.trigger import (DynamicRule, Trigger, TriggerConfig, dynamic_eta_next, dynamic_fires,
                                      dynamic_slack)
from fmu_setm.nodes.ecu import Ecu, NeighbourEstimate
from fmu_setm.nodes.gateway import Gateway, safe_stop_plans
from fmu_setm.nodes.sensors import AX, AY, FX, FY, VX, VY, X, Y
from fmu_setm.scenario import load_scenario
from fmu_setm.models.plant import OUTPUT_NAMES


# ---- the dynamic rule ---------------------------------------------------------------------

def test_the_dynamic_rule_fires_only_when_eta_cannot_pay_for_the_error():
    tol2 = 0.15 ** 2
    assert dynamic_slack(0.0, 0.0, 0.05, tol2) == pytest.approx(tol2)
    assert not dynamic_fires(0.0, 0.0, 1.0)
    # eta = 0: the static rule (fires as soon as the error passes the tolerance)
    assert dynamic_fires(0.0, dynamic_slack(1.01 * tol2, 0.0, 0.05, tol2), 1.0)
    assert not dynamic_fires(0.0, dynamic_slack(0.99 * tol2, 0.0, 0.05, tol2), 1.0)
    # slack saved in eta lets the error pass the tolerance for a while (Girard)
    assert not dynamic_fires(0.01, dynamic_slack(1.2 * tol2, 0.0, 0.05, tol2), 1.0)
    # eta never goes below zero and decays at lambda
    assert dynamic_eta_next(0.001, -10.0, 1.0, 0.001) == 0.0
    assert dynamic_eta_next(1.0, 0.0, 2.0, 0.001) == pytest.approx(1.0 - 0.002)


def test_a_calm_period_lets_the_dynamic_rule_wait_longer_than_the_static_one():
    """The same ramp of the error after an event: the dynamic rule fires later than the
    static rule with the same tolerance (eta saved during the calm), never earlier."""
    cfg = TriggerConfig(mode="dynamic", accel_tol_mps2=0.1, dyn_sigma=0.0, dyn_lambda_per_s=1.0, dyn_theta=1.0)
    rule = DynamicRule(cfg)
    h = 0.001
    for _ in range(2000):           # 2 s with no error: eta fills towards tol^2 / lambda
        assert not rule.step(0.0, 0.0, h)[0]
    assert rule.eta > 0.5 * cfg.accel_tol_mps2 ** 2
    fired_at = None
    for k in range(1, 5000):
        e = 0.2 * k * h             # the error grows at 0.2 m/s^2 per s
        if rule.step(e * e, 0.0, h)[0]:
            fired_at = k * h
            break
    static_at = cfg.accel_tol_mps2 / 0.2
    assert fired_at is not None and fired_at > static_at * 1.1, (fired_at, static_at)


def test_the_dynamic_rule_decides_in_its_own_state_and_eta_moves_on_every_step():
    """The ECU holds an event within the minimum inter-event time (the ECU test below);
    the rule itself fires on a large error at once, and eta pays for it either way."""
    cfg = TriggerConfig(mode="dynamic", accel_tol_mps2=0.01)
    rule = DynamicRule(cfg)
    rule.eta = 1e-4
    assert rule.step(1.0, 0.0, 0.001)[0]
    assert rule.eta == 0.0                                # drawn down by the error, floored at 0
    assert Trigger(cfg).fires(1.0, 1.0, 1.0) is False    # decided in DynamicRule, never here


# ---- an ECU on a bus: state frames on drift, corrections faded in --------------------------

def _drain(bus):
    out = []
    while (m := bus.recv(0.0)) is not None:
        out.append(m)
    return out


def test_a_vehicle_moving_as_its_neighbours_predict_sends_only_heartbeats(bus_pair):
    """AV2 at constant velocity, exactly as its last state frame says: no drift state,
    one heartbeat every max_silence_s; then it accelerates, and a state goes out once
    the constant-velocity prediction is state_drift_m off, at 0.5 a t^2 = drift."""
    ecu_bus, peer = bus_pair
    sc = load_scenario("paper")
    ecu = Ecu.from_scenario(sc, 2, ecu_bus)
    assert ecu.states_on_drift and ecu.state_drift_m == 0.015
    x0, vx = 10.0, 12.0
    for k in range(0, 1501):                  # 1.5 s at constant speed
        t = k * 0.001
        ecu.step(t, x0 + vx * t, 0.0, vx, 0.0)
    states = [m for m in _drain(peer) if m.arbitration_id == state_frame_id(2)]
    assert ecu.stats.drift_states == 0
    assert len(states) == ecu.stats.heartbeats == 3                     # at 0.5, 1.0, 1.5 s
    a = 0.5                                   # from 1.5 s on: 0.5 m/s^2
    t_told = max(m.timestamp for m in states)
    for k in range(1501, 3000):
        t = k * 0.001
        h = t - 1.5
        ecu.step(t, x0 + vx * t + 0.5 * a * h * h, 0.0, vx + a * h, 0.0)
        if ecu.stats.drift_states:
            break
    # the prediction from the last frame drifts as 0.5 a (t - t_told)^2 (heartbeat at 1.5 s)
    expected = t_told + math.sqrt(2 * 0.015 / a)
    assert ecu.stats.drift_states == 1 and t == pytest.approx(expected, abs=0.01)


def test_a_received_frame_moves_the_estimate_continuously_and_does_not_make_the_receiver_fire(bus_pair):
    ecu_bus, peer = bus_pair
    sc = load_scenario("paper")
    ecu = Ecu.from_scenario(sc, 2, ecu_bus)
    old = ecu.estimates[3]
    codec, tx = FrameCodec(), TxCounter()
    t_frame = 0.3
    px, py = old.position_at(t_frame)
    # a frame 1.2 cm off the receiver's prediction (a drift state)
    peer.send(make_message(state_frame_id(3), codec.encode_state(3, px + 0.012, py, old.vx_mps, old.vy_mps,
                                                                  tx.next(state_frame_id(3))), t_frame))
    ecu.receive(t_frame, 10.0)
    new = ecu.estimates[3]
    assert new.blend is not None
    at = new.position_at(t_frame)
    assert at[0] == pytest.approx(px, abs=1e-9)           # continuous at the frame's time
    half = new.position_at(t_frame + 0.1)
    assert half[0] - (new.x_m + new.vx_mps * 0.1) == pytest.approx(-0.5 * (new.x_m - px), abs=1e-9)
    assert new.position_at(t_frame + 0.25)[0] == pytest.approx(new.x_m + new.vx_mps * 0.25)
    # a correction far larger than a drift is no drift: taken at once
    peer.send(make_message(state_frame_id(3), codec.encode_state(3, px + 2.0, py, old.vx_mps, old.vy_mps,
                                                                  tx.next(state_frame_id(3))), t_frame + 0.01))
    ecu.receive(t_frame + 0.01, 10.0)
    assert ecu.estimates[3].blend is None


def test_the_minimum_inter_event_time_holds_a_rule_that_wants_to_fire(bus_pair):
    ecu_bus, peer = bus_pair
    sc = load_scenario("paper")
    ecu = Ecu.from_scenario(sc, 2, ecu_bus)
    fired = []
    for k in range(0, 200):
        t = k * 0.001
        # a state that jumps every step: the rule wants to fire all the time
        if ecu.step(t, 9.5 + 12 * t, 0.8 * (-1) ** k, 12.0 + 0.5 * (-1) ** k, 0.3 * (-1) ** k):
            fired.append(k)
    gaps = np.diff(fired)
    assert len(fired) > 3 and gaps.min() >= 20, fired
    assert ecu.stats.deferred > 0


# ---- the safety filter at the actuator ------------------------------------------------------

def _rows(states, forces, accels):
    rows = []
    for (x, y, vx, vy), (fx, fy), (ax, ay) in zip(states, forces, accels):
        o = [0.0] * len(OUTPUT_NAMES)
        o[X], o[Y], o[VX], o[VY], o[FX], o[FY], o[AX], o[AY] = x, y, vx, vy, fx, fy, ax, ay
        rows.append(o)
    return rows


@pytest.mark.parametrize("bound", ["speed", "spacing"])
def test_the_actuator_keeps_a_bound_that_a_held_command_would_cross(bound):
    """One command, held for 3 s with no further frame: full traction near the upper
    speed bound, or towards a vehicle ahead that brakes. The plant is a point mass here
    (drag-free); the gateway clips the held force every step from the vehicle's sensors,
    and the bound holds, without a frame."""
    sc = load_scenario("paper")
    n = len(sc.vehicles)
    plans = safe_stop_plans(sc)
    masses = [v.mass_kg for v in sc.vehicles]
    # in the square AV1 drives behind AV2 in lane 1 (x: 0 and 12 m)
    states = [[0.0, 0.0, 12.0, 0.0], [12.0, 0.0, 12.0, 0.0], [12.0, 12.0, 12.0, 0.0], [0.0, 12.0, 12.0, 0.0]]
    if bound == "speed":
        states[0][2] = 15.0                            # AV1 at 15 m/s, bound 16
        held_force = 5000.0
    else:
        states[0][0], states[0][2] = 6.5, 13.0         # AV1 6.5 m behind AV2, closing at 1 m/s
        held_force = 3000.0
    forces = [[0.0, 0.0] for _ in range(n)]
    applied = {}

    def apply(i, fx, fy):
        applied[i] = (fx, fy)
        forces[i] = [fx, fy]

    accels = [[0.0, 0.0] for _ in range(n)]      # what the sensors measure, each step
    gw = Gateway(n, apply, sense=lambda: _rows(states, forces, accels), plans=plans, filter_at_actuator=True)
    codec, tx = FrameCodec(), TxCounter()
    fid = actuator_frame_id(1)
    gw.on_frame(make_message(fid, codec.encode_actuator(1, held_force, 0.0, tx.next(fid)), 0.0), 0.0)
    assert applied[0][0] == pytest.approx(held_force, abs=1.0)
    h = 0.001
    lead_decel = -2.0 if bound == "spacing" else 0.0
    min_gap, max_v = math.inf, 0.0
    for k in range(3000):
        gw.check_timeouts(k * h)
        for i, s in enumerate(states):
            ax = forces[i][0] / masses[i] + (lead_decel if (bound == "spacing" and i == 1) else 0.0)
            if bound == "spacing" and i == 1:
                ax = max(ax, -s[2] / h)   # AV2 brakes to a stop, never backwards
            s[2] += ax * h
            s[0] += s[2] * h
            accels[i] = [ax, 0.0]
        max_v = max(max_v, states[0][2])
        min_gap = min(min_gap, math.hypot(states[1][0] - states[0][0], states[1][1] - states[0][1]))
    assert max_v < sc.constraints.vx_mps[1]
    assert min_gap > sc.constraints.spacing_m[0]
    assert sum(gw.filtered_steps) > 100       # the filter, not luck, kept it
    assert gw.applied == [(0.0, 0)]           # one command: the bound was kept without a frame


def test_far_from_every_bound_the_actuator_passes_the_held_command_untouched():
    sc = load_scenario("paper")
    n = len(sc.vehicles)
    states = [[0.0, 0.0, 12.0, 0.0], [12.0, 0.0, 12.0, 0.0], [12.0, 12.0, 12.0, 0.0], [0.0, 12.0, 12.0, 0.0]]
    forces = [[0.0, 0.0] for _ in range(n)]
    calls = []
    gw = Gateway(n, lambda i, fx, fy: calls.append((i, fx, fy)),
                 sense=lambda: _rows(states, forces, [(0.0, 0.0)] * n), plans=safe_stop_plans(sc),
                 filter_at_actuator=True)
    codec, tx = FrameCodec(), TxCounter()
    fid = actuator_frame_id(2)
    gw.on_frame(make_message(fid, codec.encode_actuator(2, 300.0, -20.0, tx.next(fid)), 0.0), 0.0)
    for k in range(100):
        gw.check_timeouts(k * 0.001)
    assert len(calls) == 1 and gw.filtered_steps == [0] * n


# ---- the default scenario's targets, seeds 1 to 10 ------------------------------------------

SEEDS = range(1, 11)


@pytest.fixture(scope="module")
def seeded_runs(tmp_path_factory, fmu_dir):
    """`fmu-setm sweep paper --seeds 1-10`, as plain runs: (summary, fired) per seed."""
    from fmu_setm.results.summary import summarize
    from fmu_setm.sim.run import run_scenario
    out = []
    for seed in SEEDS:
        sc = dataclasses.replace(load_scenario("paper"), seed=seed)
        sc.validate()
        r = run_scenario(sc, tmp_path_factory.mktemp(f"seed{seed}"), fmu_dir=fmu_dir)
        out.append((summarize(r), r.fired.copy()))
    return out


@pytest.mark.slow
def test_the_default_rule_needs_fewer_updates_and_frames_than_the_200_ms_periodic_and_the_paper(seeded_runs):
    for s, _ in seeded_runs:
        periodic = s["baseline_updates"]                 # 250 at 200 ms
        assert periodic == 250
        for v in s["vehicles"]:
            assert v["control_updates"] <= 200, (s["trigger"], v["name"], v["control_updates"])
            assert v["control_updates"] < min(212, periodic)      # the paper's smallest count, 212
            assert v["frames_sent"] <= 400, (v["name"], v["frames_sent"])     # periodic: 500


@pytest.mark.slow
def test_the_default_rule_settles_as_fast_keeps_the_bounds_and_never_fires_back_to_back(seeded_runs):
    for s, fired in seeded_runs:
        f = s["formation"]
        assert f["settling_time_s"] <= 2.5, f
        assert f["final_error_m"] <= 0.03, f
        assert s["constraints"]["violations"] == 0
        for i in range(fired.shape[1]):
            steps = np.nonzero(fired[:, i])[0]
            assert np.diff(steps).min() >= 20         # min_inter_event_s = 0.02 s at 1 ms


STRESS = ("stress-vx", "stress-vy", "stress-cutin", "stress-catchup", "stress-mass")


@pytest.fixture(scope="module")
def stress_runs(tmp_path_factory, fmu_dir):
    """Every built-in stress scenario as it is written: the default rule, its filter at
    the actuator and its learning signal, one bound made to bind."""
    from fmu_setm.results.summary import summarize
    from fmu_setm.sim.run import run_scenario
    out = {}
    for name in STRESS:
        r = run_scenario(load_scenario(name), tmp_path_factory.mktemp(name), fmu_dir=fmu_dir)
        # the largest spread of any vehicle's lateral force after 10 s [N]
        fy_std_n = float(r.signal("force_y_n")[r.t_s >= 10.0].std(axis=0).max())
        out[name] = (summarize(r), r.fired.copy(), r.scenario, fy_std_n)
    return out


@pytest.mark.slow
def test_every_stress_scenario_keeps_its_bounds_under_the_default_rule(stress_runs):
    paper = load_scenario("paper")
    for name, (s, _, sc, _) in stress_runs.items():
        assert (sc.trigger.mode, sc.constraints.at_actuator, sc.controller.rbf) == \
            ("dynamic", True, paper.controller.rbf), name
        assert s["constraints"]["violations"] == 0, name


@pytest.mark.slow
@pytest.mark.parametrize("name", STRESS)
def test_a_binding_bound_costs_no_chatter(stress_runs, name):
    """After its first 3 s no vehicle fires more than 5 times a second on average, and
    none fires on consecutive steps; the bus's own count (summary.json) agrees."""
    s, fired, sc, _ = stress_runs[name]
    k3 = int(round(3.0 / sc.step_s))
    rate = fired[k3:].sum(axis=0) / (sc.duration_s - 3.0)
    assert rate.max() <= 5.0, (name, rate)
    for v, r in zip(s["vehicles"], rate):
        assert v["updates_per_s_after_3s"] == pytest.approx(r, abs=0.05), (name, v["name"])
        assert v["back_to_back"] == 0, (name, v["name"])


@pytest.mark.parametrize("at_actuator", [False, True])
def test_an_ecu_fires_on_approaching_a_bound_only_where_the_actuator_does_not_filter(bus_pair, at_actuator):
    """Any rule (here the periodic one at 100 s: it never fires by its period) gets the
    approach floor unless the safety filter runs at the actuator."""
    ecu_bus, _ = bus_pair
    sc = load_scenario("paper")
    sc = dataclasses.replace(sc, trigger=dataclasses.replace(sc.trigger, mode="periodic", period_s=100.0),
                             constraints=dataclasses.replace(sc.constraints, at_actuator=at_actuator))
    sc.validate()
    ecu = Ecu.from_scenario(sc, 1, ecu_bus)
    assert ecu.approach_floor is not at_actuator
    fired = []
    for k in range(0, 1001):            # AV1 from 12 to 15.9 m/s in 1 s: into the upper zone
        t = k * 0.001
        v = 12.0 + 3.9 * t
        fired.append(ecu.step(t, 12.0 * t + 1.95 * t * t, 0.0, v, 0.0))
    assert fired[0]                      # the first step always fires
    later = sum(fired[1:])
    assert (later > 0) is not at_actuator, later


# ---- the learning signal in velocity units -------------------------------------------------

@pytest.mark.parametrize("signal", ["mapped", "velocity"])
def test_the_weight_law_learns_from_the_signal_the_scenario_names(signal):
    """One adaptation step from zero weights, |vy| < 0.4 m/s (Gamma_v(0) = 5 s/m): the
    weights are (gamma / sigma)(1 - exp(-sigma dt)) phi q^T with q = n(Gamma_v z2) for the
    paper's signal, n(z2 / Gamma_v) for the velocity signal, n(r) = r / (1 + |r|)."""
    from fmu_setm.control.law import Bounds, VehicleLaw
    from fmu_setm.control.rbf import RbfConfig
    cfg = RbfConfig(gamma=2.0, sigma_leak_per_s=0.05, max_drift_mps2=math.inf, signal=signal)
    law = VehicleLaw((0.0, 0.0), [], 1.0, 1800.0, bounds=Bounds(vy_mps=(-0.4, 0.4)), rbf=cfg)
    v, z2, dt = (12.0, 0.0), (0.02, 0.05), 0.01
    law.adapt(v, z2, dt)
    gx = 1.0 / (12.0 - 3.0) + 1.0 / (16.0 - 12.0)
    gy = 1.0 / 0.4 + 1.0 / 0.4
    r = (gx * z2[0], gy * z2[1]) if signal == "mapped" else (z2[0] / gx, z2[1] / gy)
    q = np.array([x / (1.0 + abs(x)) for x in r])
    phi = law.net.features(v)
    expected = (2.0 / 0.05) * (1.0 - math.exp(-0.05 * dt)) * np.outer(phi, q)
    np.testing.assert_allclose(law.net.weights, expected, rtol=1e-12)


@pytest.mark.slow
def test_the_papers_learning_signal_makes_a_held_command_oscillate_at_a_tight_bound(stress_runs, tmp_path, fmu_dir):
    """stress-vy (|vy| < 0.4 m/s) with the paper's learning signal and gain: the weight
    law's loop gain grows with Gamma_v^2 (25 against 1.8 at the paper's 1.5 m/s), and the
    held command sustains a lateral oscillation that costs more than 5 updates per second;
    the velocity signal (stress_runs) keeps the same scenario below 5 and its lateral
    force at less than a third of the spread."""
    from fmu_setm.results.summary import summarize
    from fmu_setm.sim.run import run_scenario
    sc = load_scenario("stress-vy")
    rbf = dataclasses.replace(sc.controller.rbf, gamma=2.0, signal="mapped")
    sc = dataclasses.replace(sc, controller=dataclasses.replace(sc.controller, rbf=rbf))
    sc.validate()
    r = run_scenario(sc, tmp_path, fmu_dir=fmu_dir)
    s = summarize(r)
    assert s["constraints"]["violations"] == 0
    mapped_rate = max(v["updates_per_s_after_3s"] for v in s["vehicles"])
    late = r.t_s >= 10.0
    mapped_fy = r.signal("force_y_n")[late].std(axis=0).max()
    s_vel, _, _, velocity_fy = stress_runs["stress-vy"]
    velocity_rate = max(v["updates_per_s_after_3s"] for v in s_vel["vehicles"])
    assert mapped_rate > 5.0 > velocity_rate, (mapped_rate, velocity_rate)
    assert mapped_fy > 3.0 * velocity_fy, (mapped_fy, velocity_fy)   # N, the largest of any vehicle


# ---- the spacing map acts in the law ---------------------------------------------------------

def _cut_in_without_any_filter(tmp_path, fmu_dir, monkeypatch, barrier):
    """The issue's cut-in case: stress-cutin with AV2 1.2 m closer to AV1 (0.3 m above
    spacing_m[0] = 10.5 m) and closing at 2 m/s, its first 3 s, with the safety filter
    removed everywhere (no actuator limits known to the law, none at the actuator): the
    law alone."""
    import fmu_setm.nodes.ecu as ecu_mod
    from fmu_setm.results.summary import summarize
    from fmu_setm.scenario import builtin_path, parse_scenario
    from fmu_setm.sim.run import run_scenario
    build = ecu_mod.build_law

    def law_without_filter(sc, i):
        law = build(sc, i)
        law.limits = None
        return law
    monkeypatch.setattr(ecu_mod, "build_law", law_without_filter)
    text = builtin_path("stress-cutin").read_text()
    old = "initial_deviation_m = [-0.5, 0.3]\ninitial_speed_deviation_mps = [0.3, 0.0]"
    assert old in text
    sc = parse_scenario(text.replace(old, "initial_deviation_m = [-1.2, 0.0]\ninitial_speed_deviation_mps = [-2.0, 0.0]"))
    sc = dataclasses.replace(sc, duration_s=3.0,
                             constraints=dataclasses.replace(sc.constraints, at_actuator=False),
                             controller=dataclasses.replace(sc.controller, spacing_barrier=barrier))
    sc.validate()
    s = summarize(run_scenario(sc, tmp_path, fmu_dir=fmu_dir))
    return s["constraints"]


@pytest.mark.parametrize("barrier", ["in-clip", "near-bounds"])
def test_with_the_filter_off_the_law_alone_keeps_the_spacing_bound_only_where_its_barrier_acts(
        tmp_path, fmu_dir, monkeypatch, barrier):
    """Inside the catch-up clip the barrier is silenced by the formation error that
    saturates it (the published law breaks the bound, whatever kd_per_s); added after the
    clip, the spacing map keeps it (docs/method.md, "The spacing map acts")."""
    c = _cut_in_without_any_filter(tmp_path, fmu_dir, monkeypatch, barrier)
    lo = c["spacing_bounds_m"][0]
    if barrier == "in-clip":
        assert c["violations"] > 100 and c["min_spacing_m"] < lo - 0.05, c
    else:
        assert c["violations"] == 0 and c["min_spacing_m"] > lo, c
