import math

import numpy as np
import pytest

from fmu_setm.control import constraint_map as cm

LO, HI = 3.0, 16.0


@pytest.mark.parametrize("v", np.linspace(LO + 1e-6, HI - 1e-6, 41))
def test_inverse_undoes_the_map(v):
    s = cm.to_unconstrained(v, LO, HI)
    assert cm.from_unconstrained(s, LO, HI) == pytest.approx(v, rel=1e-9, abs=1e-9)


def test_map_is_onto_the_real_line_and_inverse_stays_inside():
    for s in (-800.0, -50.0, -1.0, 0.0, 1.0, 50.0, 800.0):
        v = cm.from_unconstrained(s, LO, HI)
        assert LO <= v <= HI
        assert math.isfinite(v)
    assert cm.to_unconstrained((LO + HI) / 2, LO, HI) == pytest.approx(0.0)


def test_gain_is_the_derivative():
    for v in np.linspace(LO + 0.1, HI - 0.1, 25):
        h = 1e-6
        numeric = (cm.to_unconstrained(v + h, LO, HI) - cm.to_unconstrained(v - h, LO, HI)) / (2 * h)
        assert cm.gain(v, LO, HI) == pytest.approx(numeric, rel=1e-6)


def test_gain_grows_without_bound_at_the_edges():
    assert cm.gain(LO + 1e-6, LO, HI) > 1e5
    assert cm.gain(HI - 1e-6, LO, HI) > 1e5
    mid = cm.gain((LO + HI) / 2, LO, HI)
    assert mid == pytest.approx(4.0 / (HI - LO))


def test_clamp_keeps_the_log_defined_at_and_beyond_a_bound():
    for v in (LO - 5, LO, HI, HI + 5):
        s = cm.safe_unconstrained(v, LO, HI, 0.05)
        assert math.isfinite(s)
    assert cm.clamp_inside(HI + 1, LO, HI, 0.05) == HI - 0.05


def test_the_laws_precomputed_speed_map_is_bit_for_bit_extended_unconstrained():
    """VehicleLaw.errors evaluates the speed map from constants computed once
    (constraint_map.extension / extended_at): the same floats as the map's definition,
    s(v) inside, continued linearly with the slope at its ends, inside, at and past
    either bound."""
    import math
    import random
    from fmu_setm.control import constraint_map as cm
    rng = random.Random(5)
    for lo, hi in ((3.0, 16.0), (-1.5, 1.5), (0.0, 1e-3), (-40.0, 70.0)):
        ext = cm.extension(lo, hi)
        w = cm.edge_width(lo, hi)
        a, b = lo + w, hi - w
        for v in [lo, hi, lo + w, hi - w, lo - 5.0, hi + 5.0] + [rng.uniform(lo - (hi - lo), hi + (hi - lo))
                                                                 for _ in range(2000)]:
            if v < a:
                want = math.log(w / (hi - a)) + cm.gain(a, lo, hi) * (v - a)
            elif v > b:
                want = math.log((b - lo) / w) + cm.gain(b, lo, hi) * (v - b)
            else:
                want = math.log((v - lo) / (hi - v))
            assert cm.extended_at(v, ext) == want == cm.extended_unconstrained(v, lo, hi), (lo, hi, v)
