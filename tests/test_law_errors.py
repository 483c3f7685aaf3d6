"""VehicleLaw.errors runs at every step of every vehicle, so it is written out (no
calls into constraint_map, constants from one tuple). Here it is held, bit for bit, to
the form that reads like the equations, over states that engage every branch: spacing
inside and past its bounds, coincident positions, the relative-speed clip, the speed
clamp, speeds past the map's edges, silent neighbours (weight 0)."""

import math
import random

import pytest

from fmu_setm.control import constraint_map as cm
from fmu_setm.control.law import Errors, _clip
from fmu_setm.scenario import load_scenario
from fmu_setm.scenario.derive import build_law


def errors_reference(self, p, v, neigh_p, p_ref, v_ref) -> Errors:
    """VehicleLaw.errors as the equations read, through constraint_map's functions."""
    g, b = self.gains, self.bounds
    px, py = p
    ox, oy = self.offset_m
    z1x = self.pinning * ((px - ox) - p_ref[0])
    z1y = self.pinning * ((py - oy) - p_ref[1])
    bx = by = 0.0
    kd = g.kd_per_s
    dlo, dhi = b.spacing_m
    spacing_margin = math.inf
    for (w, dox, doy, sd_star, inv_gd_star, dstar), q in zip(self._edges, neigh_p):
        rx, ry = px - q[0], py - q[1]
        z1x += w * (rx - dox)
        z1y += w * (ry - doy)
        d = math.hypot(rx, ry)
        spacing_margin = min(spacing_margin, d - dlo, dhi - d)
        if kd and d > 0.0:
            r = (cm.safe_unconstrained(d, dlo, dhi, 1e-3) - sd_star) * inv_gd_star
            if g.spacing_barrier == "near-bounds":
                # the excess over the tangent at d*, at the distance the map was taken at
                r -= cm.clamp_inside(d, dlo, dhi, 1e-3) - dstar
            bx += w * r * rx / d
            by += w * r * ry / d
    m = b.margin_mps
    dv = g.max_relative_speed_mps
    (xlo, xhi), (ylo, yhi) = b.vx_mps, b.vy_mps
    vx, vy = v
    if g.spacing_barrier == "in-clip":
        vsx = cm.clamp_inside(v_ref[0] + _clip(-g.k1_per_s * z1x - kd * bx, dv), xlo, xhi, m)
        vsy = cm.clamp_inside(v_ref[1] + _clip(-g.k1_per_s * z1y - kd * by, dv), ylo, yhi, m)
    else:
        vsx = cm.clamp_inside(v_ref[0] + (_clip(-g.k1_per_s * z1x, dv) - kd * bx), xlo, xhi, m)
        vsy = cm.clamp_inside(v_ref[1] + (_clip(-g.k1_per_s * z1y, dv) - kd * by), ylo, yhi, m)
    z2x = cm.extended_unconstrained(vx, xlo, xhi) - cm.to_unconstrained(vsx, xlo, xhi)
    z2y = cm.extended_unconstrained(vy, ylo, yhi) - cm.to_unconstrained(vsy, ylo, yhi)
    zone = self.safety.zone_share
    headroom = min((min(vx - xlo, xhi - vx) - m) / (zone * (xhi - xlo)),
                   (min(vy - ylo, yhi - vy) - m) / (zone * (yhi - ylo)),
                   (spacing_margin - self.safety.spacing_margin_m) / (zone * (dhi - dlo)), 1.0)
    return Errors((z1x, z1y), (vsx, vsy), (z2x, z2y), headroom)


@pytest.mark.parametrize("scenario,vehicle", [("paper", 0), ("paper", 1), ("paper", 3), ("paper-published", 1),
                                               ("platoon16", 9)])
def test_errors_is_the_equations_bit_for_bit(scenario, vehicle):
    law = build_law(load_scenario(scenario), vehicle)
    rng = random.Random(vehicle)
    (xlo, xhi), (ylo, yhi) = law.bounds.vx_mps, law.bounds.vy_mps
    branches = set()
    for k in range(5000):
        if k == 2500:
            law.set_neighbour_weight(law.neighbours[0].index, 0.0)   # a silent neighbour
        px, py = rng.uniform(-40, 40), rng.uniform(-5, 5)
        vx = rng.choice((rng.uniform(xlo - 1, xhi + 1), xlo, xhi, rng.uniform(xlo, xhi)))
        vy = rng.choice((rng.uniform(ylo - 0.5, yhi + 0.5), rng.uniform(ylo, yhi)))
        neigh = [(px, py) if rng.random() < 0.02 else (px + rng.uniform(-25, 25), py + rng.uniform(-4, 4))
                 for _ in law.neighbours]
        p_ref = (rng.uniform(-60, 60), rng.uniform(-3, 3))
        v_ref = (rng.uniform(xlo, xhi), rng.uniform(-0.2, 0.2))
        got = law.errors((px, py), (vx, vy), neigh, p_ref, v_ref)
        want = errors_reference(law, (px, py), (vx, vy), neigh, p_ref, v_ref)
        assert (got.z1, got.v_star, got.z2) == (want.z1, want.v_star, want.z2)
        assert got.headroom == want.headroom or (math.isnan(got.headroom) and math.isnan(want.headroom))
        branches.add((got.v_star[0] in (xlo + law.bounds.margin_mps, xhi - law.bounds.margin_mps),
                      vx < xlo or vx > xhi))
    assert len(branches) == 4   # clamped or not, speed inside or past its bounds
