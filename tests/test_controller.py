import math

import numpy as np
import pytest

from fmu_setm.control import constraint_map as cm
from fmu_setm.control.law import Bounds, Gains, Neighbour, VehicleLaw

OFF = {0: (0.0, 0.0), 1: (12.0, 0.0), 3: (0.0, 12.0)}


def leader(**gains):
    nb = [Neighbour(1, 1.0, OFF[1]), Neighbour(3, 1.0, OFF[3])]
    return VehicleLaw(OFF[0], nb, 1.0, 1800.0, Gains(**gains), Bounds())


def test_errors_vanish_in_formation_at_reference_speed():
    law = leader()
    e = law.errors((100.0, 0.0), (12.0, 0.0), [(112.0, 0.0), (100.0, 12.0)], (100.0, 0.0), (12.0, 0.0))
    assert e.z1 == pytest.approx((0.0, 0.0), abs=1e-12)
    assert e.v_star == pytest.approx((12.0, 0.0), abs=1e-12)
    assert e.z2 == pytest.approx((0.0, 0.0), abs=1e-12)


def test_virtual_velocity_is_the_reference_minus_k1_z1():
    law = leader(k1_per_s=1.5, kd_per_s=0.0, max_relative_speed_mps=5.0)
    # leader 0.4 m behind its slot on the reference, neighbours in place around the slot
    e = law.errors((99.6, 0.0), (12.0, 0.0), [(112.0, 0.0), (100.0, 12.0)], (100.0, 0.0), (12.0, 0.0))
    assert e.z1[0] == pytest.approx(-0.4 * 3)      # b + two neighbours each see -0.4
    assert e.v_star[0] == pytest.approx(12.0 + 1.5 * 1.2)
    assert e.z2[0] == pytest.approx(cm.to_unconstrained(12.0, 3, 16) - cm.to_unconstrained(13.8, 3, 16))


def test_virtual_velocity_never_leaves_the_bounds():
    law = leader(max_relative_speed_mps=100.0)
    for dx in (-500.0, 500.0):
        e = law.errors((100.0 + dx, 0.0), (12.0, 0.0), [(112.0, 0.0), (100.0, 12.0)], (100.0, 0.0), (12.0, 0.0))
        b = law.bounds
        assert b.vx_mps[0] < e.v_star[0] < b.vx_mps[1]
        assert math.isfinite(e.z2[0])


def test_spacing_barrier_pushes_apart_near_the_lower_bound():
    # a weak formation gain keeps v* off the speed bounds, so the barrier shows alone
    with_barrier = leader(k1_per_s=0.1, kd_per_s=0.5, max_relative_speed_mps=100.0)
    without = leader(k1_per_s=0.1, kd_per_s=0.0, max_relative_speed_mps=100.0)
    # neighbour 1 has closed in to 8 m (bounds 5..20 m): the leader must back off
    args = ((100.0, 0.0), (12.0, 0.0), [(108.0, 0.0), (100.0, 12.0)], (100.0, 0.0), (12.0, 0.0))
    slower = without.errors(*args).v_star[0] - with_barrier.errors(*args).v_star[0]
    assert slower > 0.0
    # the push grows without bound toward the spacing bound, until the speed bound
    # (the other constraint) is what limits it
    closer = ((100.0, 0.0), (12.0, 0.0), [(105.01, 0.0), (100.0, 12.0)], (100.0, 0.0), (12.0, 0.0))
    b = with_barrier.bounds
    assert with_barrier.errors(*closer).v_star[0] == pytest.approx(b.vx_mps[0] + b.margin_mps)
    assert without.errors(*closer).v_star[0] > 11.0


def test_command_divides_by_the_map_gain():
    """With the network at zero, Gamma_v(v) * u/m = -K2 z2 + alpha' (docs, gap 2)."""
    law = leader(k2_per_s=6.0, kd_per_s=0.0)
    v = (11.0, 0.2)
    e = law.errors((100.0, 0.0), v, [(112.0, 0.0), (100.0, 12.0)], (100.0, 0.0), (12.0, 0.0))
    # neighbours moving like the leader and no reference acceleration: alpha' from z1' only
    fx, fy = law.command(e, (100.0, 0.0), v, [(112.0, 0.0), (100.0, 12.0)], [v, v], (12.0, 0.0), (0.0, 0.0))
    b = law.bounds
    dz1x = 1.0 * (v[0] - 12.0)
    dalpha = cm.gain(e.v_star[0], *b.vx_mps) * (-law.gains.k1_per_s * dz1x)
    assert cm.gain(v[0], *b.vx_mps) * fx / 1800.0 == pytest.approx(-6.0 * e.z2[0] + dalpha)
    dz1y = v[1] * 1.0
    dalpha_y = cm.gain(e.v_star[1], *b.vy_mps) * (-law.gains.k1_per_s * dz1y)
    assert cm.gain(v[1], *b.vy_mps) * fy / 1800.0 == pytest.approx(-6.0 * e.z2[1] + dalpha_y)


def test_network_adapts_with_current_data_and_enters_the_command():
    law = leader()
    v = (12.0, 0.0)
    neigh = [(112.0, 0.0), (100.0, 12.0)]
    e = law.errors((99.0, 0.0), v, neigh, (100.0, 0.0), (12.0, 0.0))
    u0 = law.command(e, (99.0, 0.0), v, neigh, [v, v], (12.0, 0.0), (0.0, 0.0))
    assert np.all(law.net.weights == 0.0)
    law.adapt(v, e.z2, 0.01)
    assert np.any(law.net.weights != 0.0) and law.net.norm > 0.0
    u1 = law.command(e, (99.0, 0.0), v, neigh, [v, v], (12.0, 0.0), (0.0, 0.0))
    assert u1 != u0
