"""The adaptive backstepping law through the constraint map, for one vehicle.

Position layer:  z1 = sum_j a_ij [(p_i - p_j) - (pd_i - pd_j)] + b_i [(p_i - pd_i) - p_ref]
Virtual velocity (physical, not transformed; docs/method.md, gap 1):
                 v* = v_ref - K1 z1 - Kd sum_j a_ij r_ij n_ij,  kept inside the speed bounds
                 with r_ij = (s_d(d_ij) - s_d(d*_ij)) / Gamma_d(d*_ij) the transformed spacing
                 error (gap 4: the spacing map enters the law and repels at its bounds)
Velocity layer:  z2 = s_v(v) - s_v(v*)
Control:         u = m [ (-K2 z2 + alpha') / Gamma_v(v) - W^T phi(v) ]   (gap 2: / Gamma_v)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fmu_setm.control import constraint_map as cm
from fmu_setm.control.rbf import RbfConfig, RbfNetwork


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


@dataclass
class VehicleLaw:
    offset_m: tuple[float, float]          # pd_i
    neighbours: list[Neighbour]
    pinning: float                          # b_i: weight of the reference in z1
    mass_kg: float                          # nominal mass known to the controller (g^-1)
    gains: Gains = field(default_factory=Gains)
    bounds: Bounds = field(default_factory=Bounds)
    rbf: RbfConfig = field(default_factory=RbfConfig)

    def __post_init__(self):
        b = self.bounds
        self.net = RbfNetwork.on_box((b.vx_mps[0], b.vy_mps[0]), (b.vx_mps[1], b.vy_mps[1]), self.rbf)
        self.desired_spacing_m = [
            math.hypot(self.offset_m[0] - n.offset_m[0], self.offset_m[1] - n.offset_m[1])
            for n in self.neighbours]
        dlo, dhi = b.spacing_m
        # per neighbour, what errors() needs every step and never changes:
        # (a_ij, desired relative position, s_d(d*), 1 / Gamma_d(d*))
        self._edges = [
            (n.weight, self.offset_m[0] - n.offset_m[0], self.offset_m[1] - n.offset_m[1],
             cm.to_unconstrained(dstar, dlo, dhi), 1.0 / cm.gain(dstar, dlo, dhi))
            for n, dstar in zip(self.neighbours, self.desired_spacing_m)]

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
        g, b = self.gains, self.bounds
        px, py = p
        ox, oy = self.offset_m
        z1x = self.pinning * ((px - ox) - p_ref[0])
        z1y = self.pinning * ((py - oy) - p_ref[1])
        bx = by = 0.0
        kd = g.kd_per_s
        dlo, dhi = b.spacing_m
        for (w, dox, doy, sd_star, inv_gd_star), q in zip(self._edges, neigh_p):
            rx, ry = px - q[0], py - q[1]
            z1x += w * (rx - dox)
            z1y += w * (ry - doy)
            if kd:
                d = math.hypot(rx, ry)
                if d > 0.0:  # coincident positions (a bad sensor sample) have no direction
                    r = (cm.safe_unconstrained(d, dlo, dhi, 1e-3) - sd_star) * inv_gd_star
                    bx += w * r * rx / d
                    by += w * r * ry / d
        m = b.margin_mps
        dv = g.max_relative_speed_mps
        (xlo, xhi), (ylo, yhi) = b.vx_mps, b.vy_mps
        vsx = cm.clamp_inside(v_ref[0] + _clip(-g.k1_per_s * z1x - kd * bx, dv), xlo, xhi, m)
        vsy = cm.clamp_inside(v_ref[1] + _clip(-g.k1_per_s * z1y - kd * by, dv), ylo, yhi, m)
        z2x = cm.safe_unconstrained(v[0], xlo, xhi, 1e-6) - cm.to_unconstrained(vsx, xlo, xhi)
        z2y = cm.safe_unconstrained(v[1], ylo, yhi, 1e-6) - cm.to_unconstrained(vsy, ylo, yhi)
        return Errors((z1x, z1y), (vsx, vsy), (z2x, z2y))

    # ---- at events only ----------------------------------------------------------------
    def command(self, err: Errors, v, neigh_v, v_ref, a_ref, held_s: float) -> tuple[float, float]:
        """Force command (N) at an event. held_s: time since the previous event, over which
        the network adapts with the previous event's phi and z2, held."""
        g, b = self.gains, self.bounds
        # z1' from the latest data the vehicle has (gap 3): own velocity, neighbours'
        # velocities as last received, the reference's velocity
        dz1x = self.pinning * (v[0] - v_ref[0])
        dz1y = self.pinning * (v[1] - v_ref[1])
        for n, w in zip(self.neighbours, neigh_v):
            dz1x += n.weight * (v[0] - w[0])
            dz1y += n.weight * (v[1] - w[1])
        m = b.margin_mps
        out = []
        for axis, lohi, dz1 in ((0, b.vx_mps, dz1x), (1, b.vy_mps, dz1y)):
            vs = err.v_star[axis]
            lo, hi = lohi
            rel = vs - v_ref[axis]
            saturated = (vs <= lo + m + 1e-12 or vs >= hi - m - 1e-12
                         or abs(rel) >= g.max_relative_speed_mps - 1e-12)
            dvs = a_ref[axis] if saturated else a_ref[axis] - g.k1_per_s * dz1
            dalpha = cm.gain(vs, lo, hi) * dvs
            gv = cm.gain(cm.clamp_inside(v[axis], lo, hi, 1e-6), lo, hi)
            out.append((dalpha - g.k2_per_s * err.z2[axis]) / gv)
        phi = self.net.features(v)
        if held_s > 0.0 and self._last_phi is not None:
            self.net.adapt(self._last_phi, self._last_q, held_s)
        f_hat = self.net.output(phi)
        # Lyapunov-consistent regressor: z2' carries Gamma_v in front of f (docs, gap 2)
        gvx = cm.gain(cm.clamp_inside(v[0], *b.vx_mps, 1e-6), *b.vx_mps)
        gvy = cm.gain(cm.clamp_inside(v[1], *b.vy_mps, 1e-6), *b.vy_mps)
        self._last_phi = phi
        self._last_q = np.array([gvx * err.z2[0], gvy * err.z2[1]])
        return (self.mass_kg * (out[0] - f_hat[0]), self.mass_kg * (out[1] - f_hat[1]))

    _last_phi = None
    _last_q = None


def _clip(value: float, limit: float) -> float:
    if value > limit:
        return limit
    if value < -limit:
        return -limit
    return value
