import math

import numpy as np
import pytest

from fmu_setm.control.rbf import RbfConfig, RbfNetwork
from fmu_setm.models.plant import PlantParams, resistance_n

LO, HI = (3.0, -1.5), (16.0, 1.5)


def resistance_accel(v):
    p = PlantParams()
    rx, ry = resistance_n(v[0], v[1], p)
    return np.array([-rx / p.mass_kg, -ry / p.mass_kg])


def test_features_are_gaussians_peaking_at_their_centres():
    net = RbfNetwork.on_box(LO, HI, RbfConfig())
    assert net.centres.shape == (35, 2)
    for k in (0, 17, 34):
        phi = net.features(net.centres[k])
        assert phi[k] == pytest.approx(1.0)
        assert phi.argmax() == k


def test_the_leakage_law_learns_the_resistance_of_the_plant():
    """Driving the law with the approximation error as q (a gradient flow) makes the
    network approximate the plant's real drift f(v) over the speed box."""
    net = RbfNetwork.on_box(LO, HI, RbfConfig(gamma=50.0, sigma_leak_per_s=1e-4, max_drift_mps2=math.inf))
    rng = np.random.default_rng(3)
    for _ in range(20000):
        v = rng.uniform(LO, HI)
        phi = net.features(v)
        err = resistance_accel(v) - net.output(phi)
        net.adapt(phi, err, 0.002)
    test = rng.uniform((4.0, -1.0), (15.0, 1.0), size=(200, 2))
    errs = [np.abs(resistance_accel(v) - net.output(net.features(v))).max() for v in test]
    scale = np.abs([resistance_accel(v) for v in test]).max()
    # 35 Gaussians without a bias term: about 10 % of the drift's range is the
    # resolution limit of this grid; an untrained network is off by 100 %
    assert max(errs) < 0.12 * scale
    assert np.mean(errs) < 0.05 * scale


def test_exact_held_integration_matches_fine_euler_steps():
    net_a = RbfNetwork.on_box(LO, HI, RbfConfig(gamma=3.0, sigma_leak_per_s=0.7, max_drift_mps2=math.inf))
    net_b = RbfNetwork.on_box(LO, HI, RbfConfig(gamma=3.0, sigma_leak_per_s=0.7, max_drift_mps2=math.inf))
    net_a.weights[:] = net_b.weights[:] = np.random.default_rng(1).normal(size=net_a.weights.shape)
    phi = net_a.features((10.0, 0.2))
    q = np.array([0.3, -0.1])
    net_a.adapt(phi, q, 0.8)
    h = 1e-5
    for _ in range(int(0.8 / h)):
        net_b.weights += h * (net_b.gamma * np.outer(phi, q) - net_b.sigma * net_b.weights)
    assert np.allclose(net_a.weights, net_b.weights, atol=1e-4)


def test_leakage_bounds_the_weights_under_a_persistent_error():
    net = RbfNetwork.on_box(LO, HI, RbfConfig(gamma=2.0, sigma_leak_per_s=0.5, max_drift_mps2=math.inf))
    phi = net.features((9.5, 0.0))
    q = np.array([1.0, 1.0])
    for _ in range(1000):
        net.adapt(phi, q, 0.1)
    bound = net.gamma / net.sigma * np.abs(phi).max() * 1.0
    assert np.abs(net.weights).max() <= bound + 1e-9
    assert np.allclose(net.weights, net.gamma / net.sigma * np.outer(phi, q), atol=1e-9)


def test_leakage_must_be_positive():
    with pytest.raises(ValueError, match="sigma_leak_per_s"):
        RbfNetwork.on_box(LO, HI, RbfConfig(sigma_leak_per_s=0.0))


def test_the_weight_ball_bounds_the_estimate_whatever_the_signal():
    """Projection: however large and persistent the learning signal (a state pressed
    against a speed bound), |W^T phi| stays within max_drift_mps2 everywhere."""
    net = RbfNetwork.on_box(LO, HI, RbfConfig(gamma=50.0, sigma_leak_per_s=0.05, max_drift_mps2=0.5))
    rng = np.random.default_rng(7)
    for _ in range(2000):
        v = rng.uniform(LO, HI)
        net.adapt(net.features(v), rng.choice([-1.0, 1.0], size=2) * 1e9, 0.01)
        assert net.norm <= net.radius * (1 + 1e-12)
    for v in rng.uniform(LO, HI, size=(500, 2)):
        assert np.abs(net.output(net.features(v))).max() <= 0.5 + 1e-9
    assert net.largest_norm == pytest.approx(net.radius)
    # without the ball the same signal takes the weights far beyond it
    free = RbfNetwork.on_box(LO, HI, RbfConfig(gamma=50.0, sigma_leak_per_s=0.05, max_drift_mps2=math.inf))
    free.adapt(free.features((9.5, 0.0)), (1e9, 1e9), 0.01)
    assert free.weight_norm() > 1e6 * net.radius


def test_the_normalised_signal_stays_in_the_unit_interval():
    from fmu_setm.control.rbf import normalised_signal
    for r in (-1e300, -5.0, -1e-9, 0.0, 1e-9, 3.0, 1e300):
        q = normalised_signal(r)
        assert -1.0 <= q <= 1.0 and (q > 0) == (r > 0)   # 1e300 / (1 + 1e300) rounds to 1
    assert normalised_signal(1.0) == 0.5
