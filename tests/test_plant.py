"""Plant physics against an independent numpy/scipy statement of the same ODE."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fmu_setm.models.plant import (
    Disturbance,
    PlantParams,
    acceleration_mps2,
    resistance_n,
    saturate_force,
    step_rk4,
)

# The ODE as specified, restated here so that a slip in models/plant.py cannot hide
# behind a shared constant.
G_MPS2 = 9.81
ROLLING_SMOOTHING_MPS = 0.1


def tone_table(dist):
    """Per-axis (amplitude_n, omega_radps, phase_rad) arrays of the disturbance."""
    tones = np.array([tone for tone in dist.tones], dtype=float)
    return [tones[tones[:, 0] == axis, 1:] for axis in (0, 1)]


def disturbance_np(t_s, table):
    return tuple(float(np.sum(amp * np.sin(omega * t_s + phase)))
                 for amp, omega, phase in (axis.T for axis in table))


def make_rhs(fx_cmd_n, fy_cmd_n, p, table):
    """The ODE with the command held; scalar maths inside, as the solver calls it often."""
    fx = float(np.clip(fx_cmd_n, p.force_x_min_n, p.force_x_max_n))
    fy = float(np.clip(fy_cmd_n, -p.force_y_max_n, p.force_y_max_n))
    (amp_x, om_x, ph_x), (amp_y, om_y, ph_y) = (axis.T for axis in table)
    m = p.mass_kg
    half_rho_cda = 0.5 * p.air_density_kgpm3 * p.drag_area_m2
    rolling_n = m * G_MPS2 * p.rolling_coeff

    def rhs(t_s, s):
        vx, vy = s[2], s[3]
        wx = amp_x @ np.sin(om_x * t_s + ph_x)
        wy = amp_y @ np.sin(om_y * t_s + ph_y)
        resist_x = half_rho_cda * vx * abs(vx) + rolling_n * math.tanh(vx / ROLLING_SMOOTHING_MPS)
        return [vx, vy, (fx - resist_x + wx) / m, (fy - p.lateral_damping_nspm * vy + wy) / m]

    return rhs


SEGMENT_S = 0.5
DURATION_S = 20.0
STATE0 = (0.0, 0.3, 12.0, -0.2)


@pytest.fixture(scope="module")
def piecewise_reference():
    """Commands changing every SEGMENT_S and the solve_ivp state at each change."""
    p = PlantParams(disturbance_seed=7)
    dist = Disturbance(p.disturbance_n, p.disturbance_seed)
    table = tone_table(dist)
    n_segments = round(DURATION_S / SEGMENT_S)
    rng = np.random.default_rng(3)
    # wider than the actuator limits, so some segments run saturated
    fx_cmds = rng.uniform(-11000.0, 7000.0, n_segments)
    fy_cmds = rng.uniform(-4000.0, 4000.0, n_segments)
    assert np.any(fx_cmds > p.force_x_max_n) and np.any(fx_cmds < p.force_x_min_n)
    assert np.any(np.abs(fy_cmds) > p.force_y_max_n)
    states = []
    ref = np.array(STATE0)
    for k in range(n_segments):
        t0_s = k * SEGMENT_S
        # restart at every command change: the right-hand side jumps there
        sol = solve_ivp(make_rhs(fx_cmds[k], fy_cmds[k], p, table), (t0_s, t0_s + SEGMENT_S),
                        ref, method="DOP853", rtol=1e-9, atol=1e-12, max_step=0.02)
        assert sol.success
        ref = sol.y[:, -1]
        states.append(ref)
    return p, dist, fx_cmds, fy_cmds, np.array(states)


@pytest.mark.parametrize("dt_s, substeps", [(1e-3, 1), (1e-2, 10)])
def test_rk4_matches_solve_ivp_with_piecewise_constant_command(piecewise_reference, dt_s,
                                                               substeps):
    p, dist, fx_cmds, fy_cmds, ref_states = piecewise_reference
    steps_per_segment = round(SEGMENT_S / dt_s)
    state = STATE0
    rk4_states = []
    for k, (fx_cmd, fy_cmd) in enumerate(zip(fx_cmds, fy_cmds)):
        t0_s = k * SEGMENT_S
        for i in range(steps_per_segment):
            state = step_rk4(t0_s + i * dt_s, state, fx_cmd, fy_cmd, dt_s, p, dist, substeps)
        rk4_states.append(state)
    err = np.abs(np.array(rk4_states) - ref_states)
    assert np.max(err[:, :2]) < 1e-6
    assert np.max(err[:, 2:]) < 1e-7
    # the run reverses, so the signs of drag and rolling resistance are exercised too
    assert ref_states[:, 2].min() < 0.0 < ref_states[:, 2].max()


def _disturbance_samples(bound_n, seed, t_s):
    dist = Disturbance(bound_n, seed)
    return np.array([dist.force_n(t) for t in t_s])


def test_disturbance_is_bounded_per_axis_on_a_fine_grid():
    t_s = np.arange(0.0, 60.0, 0.002)
    for seed, bound_n in [(0, 150.0), (1, 150.0), (42, 20.0)]:
        w = _disturbance_samples(bound_n, seed, t_s)
        assert np.all(np.abs(w) <= bound_n * (1.0 + 1e-12))
        # a bound nobody comes near would not be a disturbance worth the name
        assert np.all(np.max(np.abs(w), axis=0) > 0.3 * bound_n)


def test_disturbance_amplitudes_sum_to_the_bound():
    # this is what makes the bound hold at every instant, not just on a grid
    dist = Disturbance(150.0, 5)
    for axis in tone_table(dist):
        assert np.sum(axis[:, 0]) == pytest.approx(150.0, rel=1e-12)
        assert np.all(axis[:, 0] > 0.0)


def test_disturbance_matches_its_tone_table():
    dist = Disturbance(150.0, 9)
    table = tone_table(dist)
    for t in (0.0, 0.37, 12.5, 49.999):
        assert dist.force_n(t) == pytest.approx(disturbance_np(t, table), abs=1e-12)


def test_disturbance_is_reproducible_per_seed_and_differs_between_seeds():
    t_s = np.linspace(0.0, 50.0, 2001)
    a = _disturbance_samples(150.0, 3, t_s)
    b = _disturbance_samples(150.0, 3, t_s)
    c = _disturbance_samples(150.0, 4, t_s)
    assert np.array_equal(a, b)
    for axis in (0, 1):
        assert np.max(np.abs(a[:, axis] - c[:, axis])) > 10.0


def test_zero_bound_gives_no_disturbance():
    w = _disturbance_samples(0.0, 11, np.linspace(0.0, 10.0, 101))
    assert np.all(w == 0.0)


def test_saturation_clamps_to_the_limits():
    p = PlantParams()
    assert saturate_force(100.0, -50.0, p) == (100.0, -50.0)
    assert saturate_force(p.force_x_max_n, p.force_y_max_n, p) == (p.force_x_max_n,
                                                                  p.force_y_max_n)
    assert saturate_force(1e6, 1e6, p) == (p.force_x_max_n, p.force_y_max_n)
    assert saturate_force(-1e6, -1e6, p) == (p.force_x_min_n, -p.force_y_max_n)
    assert saturate_force(math.inf, -math.inf, p) == (p.force_x_max_n, -p.force_y_max_n)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_huge_command_gives_exactly_the_limit_acceleration(sign):
    p = PlantParams()
    dist = Disturbance(p.disturbance_n, p.disturbance_seed)
    fx_lim = p.force_x_max_n if sign > 0 else p.force_x_min_n
    fy_lim = sign * p.force_y_max_n
    vx, vy, t = 12.0, 0.4, 3.2
    w = dist.force_n(t)
    fx, fy = saturate_force(sign * 1e12, sign * 1e12, p)
    ax, ay = acceleration_mps2(vx, vy, fx, fy, w, p)
    assert (ax, ay) == acceleration_mps2(vx, vy, fx_lim, fy_lim, w, p)
    drag = 0.5 * p.air_density_kgpm3 * p.drag_area_m2 * vx * abs(vx)
    rolling = p.mass_kg * G_MPS2 * p.rolling_coeff * math.tanh(vx / ROLLING_SMOOTHING_MPS)
    assert ax == pytest.approx((fx_lim - drag - rolling + w[0]) / p.mass_kg, rel=1e-12)
    assert ay == pytest.approx((fy_lim - p.lateral_damping_nspm * vy + w[1]) / p.mass_kg,
                               rel=1e-12)
    state = (0.0, 0.0, vx, vy)
    assert (step_rk4(t, state, sign * 1e12, sign * 1e12, 0.01, p, dist)
            == step_rk4(t, state, fx_lim, fy_lim, 0.01, p, dist))


def test_command_equal_to_resistance_holds_the_speed():
    p = PlantParams(disturbance_n=0.0)
    dist = Disturbance(p.disturbance_n, p.disturbance_seed)
    v_mps = 12.0
    drag = 0.5 * p.air_density_kgpm3 * p.drag_area_m2 * v_mps ** 2
    assert drag == pytest.approx(0.5 * 1.225 * 0.7 * 144.0, rel=1e-12)  # 61.74 N
    rolling = p.mass_kg * G_MPS2 * p.rolling_coeff * math.tanh(v_mps / ROLLING_SMOOTHING_MPS)
    assert resistance_n(v_mps, 0.0, p) == pytest.approx((drag + rolling, 0.0), rel=1e-12)

    dt_s, n = 0.01, 1000
    state = (5.0, 1.0, v_mps, 0.0)
    for i in range(n):
        state = step_rk4(i * dt_s, state, drag + rolling, 0.0, dt_s, p, dist)
    x, y, vx, vy = state
    assert vx == pytest.approx(v_mps, abs=1e-10)
    assert vy == 0.0
    assert x == pytest.approx(5.0 + v_mps * n * dt_s, abs=1e-8)
    assert y == 1.0


def _step_rk4_by_calls(t_s, state, fx_cmd_n, fy_cmd_n, dt_s, p, dist, substeps=1):
    """step_rk4 as the stage equations read: acceleration_mps2 at each stage."""
    from fmu_setm.models.plant import acceleration_mps2, saturate_force
    fx, fy = saturate_force(fx_cmd_n, fy_cmd_n, p)
    x, y, vx, vy = state
    h = dt_s / substeps
    t = t_s
    w0 = _force_by_loop(dist, t)
    for _ in range(substeps):
        wh = _force_by_loop(dist, t + 0.5 * h)
        w1 = _force_by_loop(dist, t + h)
        a1x, a1y = acceleration_mps2(vx, vy, fx, fy, w0, p)
        v2x, v2y = vx + 0.5 * h * a1x, vy + 0.5 * h * a1y
        a2x, a2y = acceleration_mps2(v2x, v2y, fx, fy, wh, p)
        v3x, v3y = vx + 0.5 * h * a2x, vy + 0.5 * h * a2y
        a3x, a3y = acceleration_mps2(v3x, v3y, fx, fy, wh, p)
        v4x, v4y = vx + h * a3x, vy + h * a3y
        a4x, a4y = acceleration_mps2(v4x, v4y, fx, fy, w1, p)
        x += h / 6.0 * (vx + 2.0 * v2x + 2.0 * v3x + v4x)
        y += h / 6.0 * (vy + 2.0 * v2y + 2.0 * v3y + v4y)
        vx += h / 6.0 * (a1x + 2.0 * a2x + 2.0 * a3x + a4x)
        vy += h / 6.0 * (a1y + 2.0 * a2y + 2.0 * a3y + a4y)
        t += h
        w0 = w1
    return x, y, vx, vy


def _force_by_loop(dist, t_s):
    """Disturbance.force_n as its definition reads: the sum over the tones in order."""
    import math
    wx = wy = 0.0
    for axis, amp, omega, phase in dist.tones:
        value = amp * math.sin(omega * t_s + phase)
        if axis == 0:
            wx += value
        else:
            wy += value
    return wx, wy


def test_the_written_out_rk4_and_disturbance_are_bit_for_bit_the_stage_equations():
    """step_rk4 writes acceleration_mps2 out and Disturbance.force_n unrolls its sum
    (speed); both must give exactly the same floats as the equations called stage by
    stage, over random parameters, states (standstill, reversing, fast), commands past
    the limits and substeps: the recorded bus log depends on every bit."""
    import dataclasses
    import random
    from fmu_setm.models.plant import Disturbance, PlantParams, step_rk4
    rng = random.Random(20261218)
    for trial in range(400):
        p = dataclasses.replace(PlantParams(), mass_kg=rng.uniform(800, 3000), drag_area_m2=rng.uniform(0, 1.5),
                                rolling_coeff=rng.uniform(0, 0.03), lateral_damping_nspm=rng.uniform(0, 900),
                                disturbance_n=rng.uniform(0, 400))
        dist = Disturbance(p.disturbance_n, rng.randrange(1 << 30))
        t = rng.choice([0.0, rng.uniform(0, 1000), 25.0 + 1e-3 * rng.randrange(1000)])
        state = (rng.uniform(-50, 500), rng.uniform(-5, 5),
                 rng.choice([0.0, rng.uniform(-3, 3), rng.uniform(0, 40)]), rng.uniform(-2, 2))
        fx, fy = rng.uniform(-12000, 8000), rng.uniform(-4000, 4000)
        h = rng.choice([0.001, 0.01, rng.uniform(1e-4, 0.05)])
        substeps = rng.choice([1, 1, 2, 5])
        assert dist.force_n(t) == _force_by_loop(dist, t)
        assert step_rk4(t, state, fx, fy, h, p, dist, substeps) == \
            _step_rk4_by_calls(t, state, fx, fy, h, p, dist, substeps), trial
