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
"""

from __future__ import annotations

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


def capability_mps2(limits: Limits, mass_kg: float, axis: int, sign: float) -> float:
    """The acceleration the actuator can give along +axis (sign > 0) or -axis [m/s^2]."""
    if axis == 0:
        return (limits.force_x_max_n if sign > 0 else -limits.force_x_min_n) / mass_kg
    return limits.force_y_max_n / mass_kg


def acceleration_window(p, v, neigh_p, neigh_v, bounds, limits: Limits, mass_kg: float, f_hat,
                        cfg: SafetyConfig, proposed) -> list[tuple[float, float]]:
    """[(lo, hi)] per axis: the accelerations [m/s^2] that keep the bounds. proposed: the
    law's accelerations, used for the other axis of a diagonal neighbour."""
    lam = cfg.speed_rate_per_s
    m = bounds.margin_mps
    speed = []
    for axis, (lo, hi) in enumerate((bounds.vx_mps, bounds.vy_mps)):
        speed.append((-lam * (v[axis] - (lo + m)), lam * ((hi - m) - v[axis])))
    spacing = [[-math.inf, math.inf], [-math.inf, math.inf]]
    dlo, dhi = bounds.spacing_m
    ls = cfg.spacing_rate_per_s
    for q, w in zip(neigh_p, neigh_v):
        rx, ry = p[0] - q[0], p[1] - q[1]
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


def actuator_window(limits: Limits, mass_kg: float, f_hat) -> list[tuple[float, float]]:
    """[(lo, hi)] per axis: the accelerations [m/s^2] the actuator can give, with the
    drift the network estimates."""
    return [(-capability_mps2(limits, mass_kg, axis, -1.0) + f_hat[axis],
             capability_mps2(limits, mass_kg, axis, 1.0) + f_hat[axis]) for axis in (0, 1)]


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
