"""The safety filter: constraint priority over the formation.

The backstepping law proposes an acceleration per axis; the filter gives the window of
accelerations that keeps every speed and spacing bound, from what the controller knows
of its plant (mass, force limits, the network's drift estimate), and the command is the
proposal clipped into it. With one input per axis the filter is a clip: no QP.

Speed, per axis, a control barrier function h = (hi - eta) - v:
    a <= lambda_v ((hi - eta) - v),   a >= -lambda_v (v - (lo + eta))
so the vehicle may approach a speed bound only ever more slowly, and is pushed back
when past it.

Spacing to each neighbour j (estimated position and velocity), d = |p_i - p_j|,
n = (p_i - p_j) / d, closing speed c = -n.(v_i - v_j): the braking-distance form. With
gap g = d - (d_min + margin) and a_s a share of what i's actuator can give along n,
the closing speed is kept below c_max = sqrt(2 a_s g):
    n.a_i >= lambda_s (c - c_max) + lambda_s^2 max(0, -g)
and once it is above (the share cannot stop it in time), n.a_i >= c^2 / (2 g), the
deceleration that does, which the actuator clip turns into all it has
and the same toward the upper spacing bound with the roles of opening and closing
swapped. Each vehicle filters its own command and counts on nothing from its
neighbour, so two filtering vehicles have twice the margin.

The spacing window is applied inside the speed window (the speed is measured, a
spacing rests on a neighbour's estimate), and the result is clipped to what the
actuator can give. The ECU leaves out neighbours it has not heard from for
[bus].state_timeout_s: their estimates are guesses.

Degraded mode (nodes.ecu): a neighbour that is silent or distrusted is watched by own
sensors, its acceleration measured (neigh_a). Lanes are held, so for it the spacing
bounds become bounds on the longitudinal separation at the present lateral offset, kept
in the same braking-distance form but with a gentle relative deceleration
(watched_decel_mps2) and the neighbour's own acceleration matched on top: a vehicle that
follows a braking neighbour early and gently leaves the vehicles behind it, which know
nothing of that braking, inside their own reserve.

The actuator's safe state (safe_stop_accel, nodes.gateway): with no command from its
ECU, controlled braking towards the lower speed bound, lateral speed to 0, through the
same window from the vehicle's own sensors.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Limits:
    """The plant's actuator limits as the controller knows them [N]."""
    force_x_min_n: float
    force_x_max_n: float
    force_y_max_n: float


@dataclass(frozen=True)
class SafetyConfig:
    speed_rate_per_s: float = 2.0     # lambda_v
    spacing_rate_per_s: float = 2.0   # lambda_s
    braking_share: float = 0.8        # a_s: this share of the actuator's acceleration along n
    spacing_margin_m: float = 0.1     # kept inside the spacing bounds
    # the zone near a bound in which the trigger also fires on approach (share of the
    # bound's interval; control.law.Errors.headroom, control.trigger.approach_fires)
    zone_share: float = 0.1
    # a neighbour watched by own sensors (its acceleration measured; nodes.ecu degraded
    # mode): the relative deceleration the gap is managed with [m/s^2], at most the
    # share above. Gentle and early instead of late and hard: the braking-distance
    # form with all of a_s lets the gap close until a_s is needed, and a vehicle that
    # then brakes that hard is what the one behind it, which knows nothing of its
    # acceleration, cannot follow
    watched_decel_mps2: float = 1.0


def capability_mps2(limits: Limits, mass_kg: float, axis: int, sign: float) -> float:
    """The acceleration the actuator can give along +axis (sign > 0) or -axis [m/s^2]."""
    if axis == 0:
        return (limits.force_x_max_n if sign > 0 else -limits.force_x_min_n) / mass_kg
    return limits.force_y_max_n / mass_kg


def acceleration_window(p, v, neigh_p, neigh_v, bounds, limits: Limits, mass_kg: float, f_hat,
                        cfg: SafetyConfig, proposed, neigh_a=None) -> list[tuple[float, float]]:
    """[(lo, hi)] per axis: the accelerations [m/s^2] that keep the bounds. proposed: the
    law's accelerations, used for the other axis of a diagonal neighbour. neigh_a: per
    neighbour its measured acceleration (ax, ay) or None (a neighbour watched by own
    sensors, nodes.ecu degraded mode; None for all: every neighbour taken as holding its
    speed, as its frames tell no acceleration). A neighbour accelerating towards a bound
    (one ahead braking, one behind falling back) leaves i that much less of its share
    to stop the gap closing, and i must match it on top."""
    lam = cfg.speed_rate_per_s
    m = bounds.margin_mps
    speed = []
    for axis, (lo, hi) in enumerate((bounds.vx_mps, bounds.vy_mps)):
        speed.append((-lam * (v[axis] - (lo + m)), lam * ((hi - m) - v[axis])))
    spacing = [[-math.inf, math.inf], [-math.inf, math.inf]]
    dlo, dhi = bounds.spacing_m
    ls = cfg.spacing_rate_per_s
    for idx, (q, w) in enumerate(zip(neigh_p, neigh_v)):
        rx, ry = p[0] - q[0], p[1] - q[1]
        aj = neigh_a[idx] if neigh_a is not None else None
        if aj is not None:
            _watched(spacing[0], rx, ry, v[0] - w[0], aj[0], dlo, dhi, limits, mass_kg, cfg)
            continue
        d = math.hypot(rx, ry)
        if d == 0.0:
            continue  # coincident estimates have no direction
        n = (rx / d, ry / d)
        closing = -(n[0] * (v[0] - w[0]) + n[1] * (v[1] - w[1]))
        k = 0 if abs(n[0]) >= abs(n[1]) else 1
        other = 1 - k
        # opening: i accelerates along +n (away from j)
        a_open = cfg.braking_share * capability_mps2(limits, mass_kg, k, n[k]) * abs(n[k])
        gap = d - (dlo + cfg.spacing_margin_m)
        need = _needed(closing, gap, a_open, ls)                        # n.a_i >= need
        _along(spacing[k], n, k, other, need, proposed, lower=True)
        # closing: toward the upper bound, i accelerates along -n
        a_close = cfg.braking_share * capability_mps2(limits, mass_kg, k, -n[k]) * abs(n[k])
        gap_u = (dhi - cfg.spacing_margin_m) - d
        need_u = _needed(-closing, gap_u, a_close, ls)                  # -n.a_i >= need_u
        _along(spacing[k], n, k, other, -need_u, proposed, lower=False)
    out = []
    for axis in (0, 1):
        # the spacing window, inside the speed window: the speed is the vehicle's own,
        # measured; a spacing rests on a neighbour's estimate
        v_lo, v_hi = speed[axis]
        s_lo, s_hi = spacing[axis]
        if s_lo > s_hi:
            # squeezed between two neighbours: hold the middle
            s_lo = s_hi = 0.5 * (s_lo + s_hi)
        lo_a = min(max(s_lo, v_lo), v_hi)
        hi_a = max(min(s_hi, v_hi), v_lo)
        a_min, a_max = actuator_window(limits, mass_kg, f_hat)[axis]
        out.append((min(max(lo_a, a_min), a_max), max(min(hi_a, a_max), a_min)))
    return out


def window_may_bind(p, v, neigh_p, neigh_v, bounds, limits: Limits, mass_kg: float, f_hat,
                    cfg: SafetyConfig, neigh_a=None) -> bool:
    """False when acceleration_window cannot narrow any acceleration the actuator can
    give (every bound far, for that actuator): the gateway's filter runs every step, and
    most steps of a run are far from every bound. Conservative: True whenever unsure.
    neigh_a: the neighbours' measured accelerations, as acceleration_window takes them
    (their lanes-held form manages a gap with watched_decel_mps2, and a neighbour's own
    acceleration on top)."""
    lam = cfg.speed_rate_per_s
    m = bounds.margin_mps
    reach = []
    for axis, (lo, hi) in enumerate((bounds.vx_mps, bounds.vy_mps)):
        a_max = max(capability_mps2(limits, mass_kg, axis, 1.0), capability_mps2(limits, mass_kg, axis, -1.0)) \
            + abs(f_hat[axis])
        if lam * ((hi - m) - v[axis]) < a_max or lam * (v[axis] - (lo + m)) < a_max:
            return True
        reach.append(a_max)
    a_any = math.hypot(reach[0], reach[1])   # |n.a| for any direction n
    # the share along n is taken on n's larger component, at least 1/sqrt(2) of it
    a_share = cfg.braking_share * math.sqrt(0.5) * min(
        capability_mps2(limits, mass_kg, 0, 1.0), capability_mps2(limits, mass_kg, 0, -1.0),
        capability_mps2(limits, mass_kg, 1, 1.0))
    if neigh_a is not None:
        a_share = min(a_share, cfg.watched_decel_mps2)
        a_share -= max((math.hypot(*a) for a in neigh_a if a is not None), default=0.0)
        if a_share <= 0.0:
            return True
    dlo, dhi = bounds.spacing_m
    ls, sm = cfg.spacing_rate_per_s, cfg.spacing_margin_m
    for q, w in zip(neigh_p, neigh_v):
        rx, ry = p[0] - q[0], p[1] - q[1]
        d = math.hypot(rx, ry)
        if d == 0.0:
            return True
        closing = -(rx * (v[0] - w[0]) + ry * (v[1] - w[1])) / d
        for c, gap in ((closing, d - (dlo + sm)), (-closing, (dhi - sm) - d)):
            if gap <= 0.0:
                return True
            # _needed's demand, with the smallest share the window could use along any n
            c_max = math.sqrt(2.0 * a_share * gap)
            if c > c_max or ls * (c - c_max) > -a_any:
                return True
    return False


def actuator_window(limits: Limits, mass_kg: float, f_hat) -> list[tuple[float, float]]:
    """[(lo, hi)] per axis: the accelerations [m/s^2] the actuator can give, with the
    drift the network estimates."""
    return [(-capability_mps2(limits, mass_kg, axis, -1.0) + f_hat[axis],
             capability_mps2(limits, mass_kg, axis, 1.0) + f_hat[axis]) for axis in (0, 1)]


def _watched(window: list, rx: float, ry: float, rvx: float, ajx: float, dlo: float, dhi: float,
             limits: Limits, mass_kg: float, cfg: SafetyConfig) -> None:
    """Narrow the longitudinal window for a neighbour j watched by own sensors, its
    acceleration measured (rx, ry: p_i - p_j; rvx: v_i - v_j along x; ajx: j's
    longitudinal acceleration). Vehicles hold their lanes, so with the lateral offset
    ry as it is the spacing bounds are bounds on the longitudinal separation
    e = |rx|: e <= sqrt(d_max^2 - ry^2), and e >= sqrt(d_min^2 - ry^2) when the lanes
    are closer than d_min, each kept like a gap in the braking-distance form with
    watched_decel_mps2 relative to j (gentle and early, never more than the share of
    i's actuator that j's own acceleration leaves), and j's acceleration matched on
    top. Along x the braking is three times the steering: a diagonal neighbour moving
    away is followed, not steered towards."""
    s = 1.0 if rx >= 0.0 else -1.0          # i ahead of (or level with) j: +1
    e = s * rx
    de = s * rvx                             # > 0: the separation grows
    dj = -s * ajx                            # j's part of e'': > 0 grows it
    ls = cfg.spacing_rate_per_s
    share = cfg.braking_share
    margin = cfg.spacing_margin_m
    # the upper bound: e'' = s a_i + dj <= -(need_u), i braking towards j along -s
    room_u = math.sqrt(max((dhi - margin) ** 2 - ry * ry, 0.0))
    a_back = share * capability_mps2(limits, mass_kg, 0, -s)
    away = max(dj, 0.0)
    need_u = _needed(de, room_u - e, min(cfg.watched_decel_mps2, max(a_back - away, 0.1 * a_back)), ls) + away
    _bound_x(window, s, -need_u, upper=True)
    # the lower bound: only where the lanes alone do not keep it
    lo_d = dlo + margin
    if abs(ry) < lo_d:
        room_l = math.sqrt(lo_d * lo_d - ry * ry)
        a_fwd = share * capability_mps2(limits, mass_kg, 0, s)
        toward = max(-dj, 0.0)
        need = _needed(-de, e - room_l, min(cfg.watched_decel_mps2, max(a_fwd - toward, 0.1 * a_fwd)), ls) + toward
        _bound_x(window, s, need, upper=False)


def _bound_x(window: list, s: float, bound: float, upper: bool) -> None:
    """s a <= bound (upper) or s a >= bound on the longitudinal window."""
    if (s > 0) == upper:
        window[1] = min(window[1], s * bound)
    else:
        window[0] = max(window[0], s * bound)


def _needed(closing_mps: float, gap_m: float, a_share_mps2: float, rate_per_s: float) -> float:
    """The acceleration away from the bound [m/s^2] a gap of gap_m closing at
    closing_mps asks for: none while the closing speed is below what a_share_mps2 can
    stop within the gap (less, the further below), the deceleration that stops it
    within the gap once it is not (the actuator clip then gives what it can), and a push
    back once past the bound."""
    c_max = math.sqrt(2.0 * a_share_mps2 * max(gap_m, 0.0))
    need = rate_per_s * (closing_mps - c_max) + rate_per_s * rate_per_s * max(0.0, -gap_m)
    if closing_mps > c_max:
        need = max(need, closing_mps * closing_mps / (2.0 * max(gap_m, 1e-3)))
    return need


def _along(window: list, n, k: int, other: int, need: float, proposed, lower: bool) -> None:
    """Narrow axis k's window with n.a >= need (lower) or n.a <= need, taking the other
    axis at its proposed acceleration."""
    bound = (need - n[other] * proposed[other]) / n[k]
    # dividing by a negative n[k] turns >= into <=
    if (n[k] > 0) == lower:
        window[0] = max(window[0], bound)
    else:
        window[1] = min(window[1], bound)


@dataclass(frozen=True)
class SafeStopConfig:
    """The actuator's safe state (nodes.gateway): a minimal-risk manoeuvre that brakes
    the vehicle, comfortably, towards the lower speed bound and holds its lane."""
    # deceleration of the manoeuvre [m/s^2]: well inside ISO 15622's -3.5 m/s^2 comfort
    # limit, and within the reserve the safety filter keeps (1 - braking_share of the
    # actuator, about 1 m/s^2 for these masses), so even a neighbour that takes the
    # vehicle for one holding its speed (its frames tell no acceleration) stays clear
    decel_mps2: float = 1.0
    # the target: this far above the lower longitudinal speed bound (at least the
    # bounds' own margin), so the neighbours behind keep braking authority inside their
    # speed window (lambda_v (v - lo - eta)) when they slow to it [m/s]
    speed_margin_mps: float = 1.0
    speed_gain_per_s: float = 1.0     # how fast the speed settles on the target
    lateral_gain_per_s: float = 2.0   # lateral speed driven to 0: stay in the lane
    # aimed at inside the spacing bounds (at least the filter's own spacing_margin_m) [m]:
    # more than the ECUs keep, so where a healthy neighbour presses on the bound it is
    # this vehicle, which filters every step from exact sensing, that holds it, with
    # room for the neighbour's event-triggered overshoot; a scenario's is
    # [constraints] safe_stop_margin_m + SAFE_STOP_ALLOWANCE_M (safe_stop_config)
    spacing_margin_m: float = 1.1


# the safe stop aims this much beyond the margin it must keep [m]: its neighbours'
# commands are event-triggered, so they press into a braking vehicle's window by a few
# centimetres before their own filter sees it (measured on fault-ecu-dead with each
# vehicle's ECU dying at 1, 4 and 24 s: 0.950 to 1.000 m kept for a 1.0 m aim; with the
# allowance 1.049 to 1.100 m; tests/test_safe_stop.py)
SAFE_STOP_ALLOWANCE_M = 0.1


def safe_stop_config(margin_m: float) -> SafeStopConfig:
    """The safe stop that keeps at least margin_m inside each spacing bound
    ([constraints] safe_stop_margin_m)."""
    return SafeStopConfig(spacing_margin_m=margin_m + SAFE_STOP_ALLOWANCE_M)


def safe_stop_target_mps(bounds, stop: SafeStopConfig) -> float:
    """The longitudinal speed the safe state brakes towards [m/s]."""
    return bounds.vx_mps[0] + max(stop.speed_margin_mps, bounds.margin_mps)


def safe_stop_accel(p, v, neigh_p, neigh_v, bounds, limits: Limits, mass_kg: float,
                    cfg: SafetyConfig = SafetyConfig(), stop: SafeStopConfig = SafeStopConfig(),
                    neigh_a=None) -> tuple[float, float]:
    """(ax, ay) [m/s^2] of the safe state, from the vehicle's own sensors only: its
    position p and velocity v, and the measured positions and velocities of its
    formation neighbours (radar/lidar), and their accelerations if measured (neigh_a,
    as acceleration_window takes them).

    The manoeuvre's proposal (brake at most decel_mps2 towards safe_stop_target_mps,
    lateral speed to 0) is clipped into the same acceleration_window as the ECU's
    command, so the spacing bounds win over the manoeuvre, both ways: the vehicle ahead
    slower or braking harder makes it brake harder; a follower closing in faster than
    its own filter brakes makes it brake less, or move on (not to be run into); a
    neighbour pulling away to the upper bound is followed. Measured in the paper's
    scenario with ECU 3 dead at 10 s (tests/test_degradation.py): braking everywhere
    gave 0 violations only in this form; taking the window from above only (never
    speeding up for a bound) left its event-triggered neighbours to catch the whole
    deceleration, and the pinned leader, which knows nothing of it, ran into the
    vehicle ahead (4.7 m). The actuator has no drift estimate: the window is the
    actuator's own, f_hat = 0 (drag and rolling resistance only add braking; the
    braking share covers the gusts)."""
    if stop.spacing_margin_m > cfg.spacing_margin_m:
        cfg = dataclasses.replace(cfg, spacing_margin_m=stop.spacing_margin_m)
    target = safe_stop_target_mps(bounds, stop)
    ax = -stop.speed_gain_per_s * (v[0] - target)
    ax = min(max(ax, -stop.decel_mps2), stop.decel_mps2)
    ay = -stop.lateral_gain_per_s * v[1]
    ay = min(max(ay, -stop.decel_mps2), stop.decel_mps2)
    proposed = [ax, ay]
    (lo_x, hi_x), (lo_y, hi_y) = acceleration_window(p, v, neigh_p, neigh_v, bounds, limits, mass_kg, (0.0, 0.0),
                                                     cfg, proposed, neigh_a)
    return min(max(ax, lo_x), hi_x), min(max(ay, lo_y), hi_y)
