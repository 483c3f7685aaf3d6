"""The adaptive backstepping law through the constraint map, for one vehicle.

Position layer:  z1 = sum_j a_ij [(p_i - p_j) - (pd_i - pd_j)] + b_i [(p_i - pd_i) - p_ref]
Virtual velocity (physical, not transformed; docs/method.md, gap 1):
                 v* = v_ref + clip(-K1 z1 - Kd sum_j a_ij r_ij n_ij),  kept inside the speed bounds
                 with r_ij = (s_d(d_ij) - s_d(d*_ij)) / Gamma_d(d*_ij) the transformed spacing
                 error (gap 4: the spacing map enters the law and repels at its bounds);
                 spacing_barrier = "near-bounds": v* = v_ref + clip(-K1 z1) - Kd sum_j a_ij e_ij n_ij
                 with e_ij = r_ij - (d_ij - d*_ij), the map's excess over its tangent at d*:
                 nothing near d*, where z1 already acts, and unclipped near a bound
Velocity layer:  z2 = s_v(v) - s_v(v*)
Control:         u = m [ (-K2 z2 + alpha') / Gamma_v(v) - W^T phi(v) ]   (gap 2: / Gamma_v)

Constraint priority: the acceleration (-K2 z2 + alpha') / Gamma_v is passed through a
safety filter before it becomes a force (control.safety): when a speed or spacing bound
is near, keeping it wins over the formation term and over max_relative_speed_mps.
The speed map is continued linearly past its bounds (constraint_map.extended_unconstrained),
so a state at or beyond a bound still has a finite, restoring error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


from . import constraint_map as cm
from .rbf import RbfConfig, RbfNetwork, normalised_signal
from .safety import Limits, SafetyConfig, acceleration_window, actuator_window


@dataclass(frozen=True)
class Bounds:
    vx_mps: tuple[float, float] = (3.0, 16.0)
    vy_mps: tuple[float, float] = (-1.5, 1.5)
    spacing_m: tuple[float, float] = (5.0, 20.0)
    margin_mps: float = 0.05   # the paper's eta: virtual velocity kept this far inside


@dataclass(frozen=True)
class Gains:
    k1_per_s: float = 1.0
    k2_per_s: float = 4.0
    kd_per_s: float = 0.3
    # how far the virtual velocity may depart from the reference: a vehicle catching up
    # (or waiting) does so at a bounded relative speed instead of at the speed bound
    max_relative_speed_mps: float = 0.8
    # "in-clip" (the published law): the spacing barrier inside that clip, where a
    # formation error that saturates it silences the barrier; "near-bounds": the map's
    # excess over its tangent at the desired spacing, added after the clip, so the
    # spacing map acts however far the formation is off (docs/method.md)
    spacing_barrier: str = "in-clip"


SPACING_BARRIERS = ("in-clip", "near-bounds")


@dataclass(frozen=True)
class Neighbour:
    index: int               # 0-based vehicle index
    weight: float            # a_ij
    offset_m: tuple[float, float]   # pd_j


@dataclass(slots=True)
class Errors:
    z1: tuple[float, float]
    v_star: tuple[float, float]
    z2: tuple[float, float]
    # the headroom to the nearest bound (speed or spacing) as a share of that bound's
    # zone: 1 (or more) outside every zone, 0 on the bound less its margin, negative past
    headroom: float = 1.0


@dataclass
class VehicleLaw:
    offset_m: tuple[float, float]          # pd_i
    neighbours: list[Neighbour]
    pinning: float                          # b_i: weight of the reference in z1
    mass_kg: float                          # nominal mass known to the controller (g^-1)
    gains: Gains = field(default_factory=Gains)
    bounds: Bounds = field(default_factory=Bounds)
    rbf: RbfConfig = field(default_factory=RbfConfig)
    # what the controller knows of its plant's actuator: the safety filter needs it
    limits: Limits | None = None
    safety: SafetyConfig = field(default_factory=SafetyConfig)

    def __post_init__(self):
        b = self.bounds
        self.net = RbfNetwork.on_box((b.vx_mps[0], b.vy_mps[0]), (b.vx_mps[1], b.vy_mps[1]), self.rbf)
        self.desired_spacing_m = [
            math.hypot(self.offset_m[0] - n.offset_m[0], self.offset_m[1] - n.offset_m[1])
            for n in self.neighbours]
        dlo, dhi = b.spacing_m
        # per neighbour, what errors() needs every step and never changes:
        # (a_ij, desired relative position, s_d(d*), 1 / Gamma_d(d*), d*)
        self._edges = [
            (n.weight, self.offset_m[0] - n.offset_m[0], self.offset_m[1] - n.offset_m[1],
             cm.to_unconstrained(dstar, dlo, dhi), 1.0 / cm.gain(dstar, dlo, dhi), dstar)
            for n, dstar in zip(self.neighbours, self.desired_spacing_m)]
        # per speed axis, the speed map's constants, computed once (errors runs every step)
        self._speed_map = tuple(cm.extension(lo, hi) for lo, hi in (b.vx_mps, b.vy_mps))
        self._zone_v = tuple(self.safety.zone_share * (hi - lo) for lo, hi in (b.vx_mps, b.vy_mps))
        self._zone_d = self.safety.zone_share * (dhi - dlo)
        g, m = self.gains, b.margin_mps
        (xlo, xhi), (ylo, yhi) = b.vx_mps, b.vy_mps
        self._errors_constants = (
            self.pinning, self.offset_m[0], self.offset_m[1], g.kd_per_s, g.k1_per_s,
            g.max_relative_speed_mps, dlo, dhi, dlo + 1e-3, dhi - 1e-3, m, xlo, xhi, ylo, yhi,
            xlo + m, xhi - m, ylo + m, yhi - m, self._speed_map[0], self._speed_map[1],
            self._zone_v[0], self._zone_v[1], self.safety.spacing_margin_m, self._zone_d,
            g.spacing_barrier == "in-clip")
        self.filter_engaged = 0   # events at which the safety filter changed the command
        self.last_f_hat = (0.0, 0.0)   # the drift estimate of the last command [m/s^2]

    def set_neighbour_weight(self, index: int, weight: float) -> None:
        """Change a_ij of neighbour `index` (0-based vehicle index); 0 drops it from the
        formation error, the spacing term and z1' (a neighbour that went silent)."""
        for k, n in enumerate(self.neighbours):
            if n.index == index:
                self.neighbours[k] = Neighbour(n.index, weight, n.offset_m)
                self._edges[k] = (weight,) + self._edges[k][1:]

    # ---- every step: cheap, plain floats ---------------------------------------------
    def errors(self, p, v, neigh_p, p_ref, v_ref) -> Errors:
        """p, v: own position/velocity; neigh_p: neighbour positions (estimates) in the
        order of self.neighbours; p_ref, v_ref: reference (x, y) position and velocity."""
        # this runs at every step of every vehicle: constraint_map's clamp_inside,
        # safe_unconstrained and extended_at and _clip are written out here, the same
        # operations in the same order (tests/test_law_errors.py holds the two forms
        # to the same bits), and the constants come from one tuple
        (pin, ox, oy, kd, k1, dv, dlo, dhi, d_in_lo, d_in_hi, m, xlo, xhi, ylo, yhi,
         xs_lo, xs_hi, ys_lo, ys_hi, mx, my, zx, zy, s_margin, zone_d, in_clip) = self._errors_constants
        px, py = p
        z1x = pin * ((px - ox) - p_ref[0])
        z1y = pin * ((py - oy) - p_ref[1])
        bx = by = 0.0
        spacing_margin = math.inf
        hypot, log = math.hypot, math.log
        for (w, dox, doy, sd_star, inv_gd_star, dstar), q in zip(self._edges, neigh_p):
            rx, ry = px - q[0], py - q[1]
            z1x += w * (rx - dox)
            z1y += w * (ry - doy)
            d = hypot(rx, ry)
            if d - dlo < spacing_margin:
                spacing_margin = d - dlo
            if dhi - d < spacing_margin:
                spacing_margin = dhi - d
            if kd and d > 0.0:  # coincident positions (a bad sensor sample) have no direction
                dc = d_in_lo if d < d_in_lo else d_in_hi if d > d_in_hi else d
                r = (log((dc - dlo) / (dhi - dc)) - sd_star) * inv_gd_star
                if not in_clip:
                    r -= dc - dstar
                bx += w * r * rx / d
                by += w * r * ry / d
        vx, vy = v
        if in_clip:
            ux = -k1 * z1x - kd * bx
            ux = dv if ux > dv else -dv if ux < -dv else ux
            uy = -k1 * z1y - kd * by
            uy = dv if uy > dv else -dv if uy < -dv else uy
        else:
            ux = -k1 * z1x
            ux = (dv if ux > dv else -dv if ux < -dv else ux) - kd * bx
            uy = -k1 * z1y
            uy = (dv if uy > dv else -dv if uy < -dv else uy) - kd * by
        vsx = v_ref[0] + ux
        vsx = xs_lo if vsx < xs_lo else xs_hi if vsx > xs_hi else vsx
        vsy = v_ref[1] + uy
        vsy = ys_lo if vsy < ys_lo else ys_hi if vsy > ys_hi else vsy
        # the speed map continued linearly past its edges a, b (constraint_map.extended_at)
        lo, hi, a, b, s_a, g_a, s_b, g_b = mx
        sx = s_a + g_a * (vx - a) if vx < a else s_b + g_b * (vx - b) if vx > b else log((vx - lo) / (hi - vx))
        lo, hi, a, b, s_a, g_a, s_b, g_b = my
        sy = s_a + g_a * (vy - a) if vy < a else s_b + g_b * (vy - b) if vy > b else log((vy - lo) / (hi - vy))
        z2x = sx - log((vsx - xlo) / (xhi - vsx))
        z2y = sy - log((vsy - ylo) / (yhi - vsy))
        hx = (min(vx - xlo, xhi - vx) - m) / zx
        hy = (min(vy - ylo, yhi - vy) - m) / zy
        hd = (spacing_margin - s_margin) / zone_d
        headroom = min(hx, hy, hd, 1.0)
        return Errors((z1x, z1y), (vsx, vsy), (z2x, z2y), headroom)

    # ---- adaptation: with current data, every adapt_period_s ---------------------------
    def adapt(self, v, z2, dt_s: float) -> None:
        """The weight law over dt_s with this step's phi(v) and learning signal."""
        b = self.bounds
        gx, gy = self._gain_v(v[0], *b.vx_mps), self._gain_v(v[1], *b.vy_mps)
        if self.rbf.signal == "velocity":
            qx, qy = normalised_signal(z2[0] / gx), normalised_signal(z2[1] / gy)
        else:
            qx, qy = normalised_signal(gx * z2[0]), normalised_signal(gy * z2[1])
        self.net.adapt(self.net.features(v), (qx, qy), dt_s)

    @staticmethod
    def _gain_v(v: float, lo: float, hi: float) -> float:
        """Gamma_v at v, held at the edge of the map past it: finite for any v."""
        return cm.gain(cm.clamp_inside(v, lo, hi, cm.edge_width(lo, hi)), lo, hi)

    def feedback_accel(self, v, z2) -> tuple[float, float]:
        """-K2 z2 / Gamma_v(v) per axis [m/s^2]: the feedback part of the acceleration a
        command carries (command's (alpha' - K2 z2) / Gamma_v(v) without alpha'), what
        the dynamic rule (control.trigger.DynamicRule) watches change."""
        b, k2 = self.bounds, self.gains.k2_per_s
        return (-k2 * z2[0] / self._gain_v(v[0], *b.vx_mps), -k2 * z2[1] / self._gain_v(v[1], *b.vy_mps))

    # ---- at events only ----------------------------------------------------------------
    def command(self, err: Errors, p, v, neigh_p, neigh_v, v_ref, a_ref, safe_p=None, safe_v=None,
                safe_a=None) -> tuple[float, float]:
        """Force command (N) at an event: the backstepping acceleration, through the
        safety filter, less the drift the network estimates, times the mass. safe_p,
        safe_v: the neighbours the safety filter may trust (default: all); safe_a: their
        measured accelerations, each (ax, ay) or None (acceleration_window's neigh_a)."""
        g, b = self.gains, self.bounds
        # z1' from the latest data the vehicle has (gap 3): own velocity, neighbours'
        # velocities as last received, the reference's velocity
        dz1x = self.pinning * (v[0] - v_ref[0])
        dz1y = self.pinning * (v[1] - v_ref[1])
        for n, w in zip(self.neighbours, neigh_v):
            dz1x += n.weight * (v[0] - w[0])
            dz1y += n.weight * (v[1] - w[1])
        m = b.margin_mps
        accel = []
        for axis, lohi, dz1 in ((0, b.vx_mps, dz1x), (1, b.vy_mps, dz1y)):
            vs = err.v_star[axis]
            lo, hi = lohi
            # the clipped part of v*: all of it, or the formation term alone
            rel = vs - v_ref[axis] if g.spacing_barrier == "in-clip" else g.k1_per_s * err.z1[axis]
            saturated = (vs <= lo + m + 1e-12 or vs >= hi - m - 1e-12
                         or abs(rel) >= g.max_relative_speed_mps - 1e-12)
            dvs = a_ref[axis] if saturated else a_ref[axis] - g.k1_per_s * dz1
            dalpha = cm.gain(vs, lo, hi) * dvs
            accel.append((dalpha - g.k2_per_s * err.z2[axis]) / self._gain_v(v[axis], lo, hi))
        f_hat = self.net.output(self.net.features(v))
        self.last_f_hat = (float(f_hat[0]), float(f_hat[1]))
        if self.limits is not None:
            window = acceleration_window(p, v, neigh_p if safe_p is None else safe_p,
                                         neigh_v if safe_v is None else safe_v, b, self.limits, self.mass_kg,
                                         (float(f_hat[0]), float(f_hat[1])), self.safety, accel, safe_a)
            filtered = [min(max(a, lo_a), hi_a) for a, (lo_a, hi_a) in zip(accel, window)]
            f = (float(f_hat[0]), float(f_hat[1]))
            saturated = [min(max(a, lo_a), hi_a) for a, (lo_a, hi_a) in
                         zip(accel, actuator_window(self.limits, self.mass_kg, f))]
            if filtered != saturated:
                self.filter_engaged += 1   # a bound, not only the actuator's limit, decided
            accel = filtered
        return (self.mass_kg * (accel[0] - f_hat[0]), self.mass_kg * (accel[1] - f_hat[1]))


    def held_leaves_window(self, force, p, v, safe_p, safe_v, safe_a, tolerance_mps2: float) -> bool:
        """Whether the acceleration a held force (N) gives now lies outside the safety
        filter's window, from this step's data, by more than tolerance_mps2 (the ECU's
        degraded mode fires on it). False without the plant's limits (no filter)."""
        if self.limits is None:
            return False
        # the drift as the last command estimated it: it changes slowly, and a network
        # evaluation every step would cost more than the rest of the step
        f = self.last_f_hat
        a = [force[0] / self.mass_kg + f[0], force[1] / self.mass_kg + f[1]]
        window = acceleration_window(p, v, safe_p, safe_v, self.bounds, self.limits, self.mass_kg, f, self.safety,
                                     a, safe_a)
        return any(x < lo - tolerance_mps2 or x > hi + tolerance_mps2 for x, (lo, hi) in zip(a, window))


def _clip(value: float, limit: float) -> float:
    if value > limit:
        return limit
    if value < -limit:
        return -limit
    return value
