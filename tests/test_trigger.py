import pytest

from fmu_setm.control.trigger import Trigger, TriggerConfig, mixed_fires, switched_fires, switched_sigma

D1, D2, EPS = 0.01, 0.5, 0.05


def test_sigma_switches_on_the_norm_of_z2():
    assert switched_sigma(EPS ** 2, D1, D2, EPS) == D1       # |z2| >= eps: transient
    assert switched_sigma(1.0, D1, D2, EPS) == D1
    assert switched_sigma(0.999 * EPS ** 2, D1, D2, EPS) == D2  # |z2| < eps: near steady state


def test_switched_rule_is_the_papers_inequality():
    z2n2 = 0.2 ** 2                  # large error: delta1 applies
    assert not switched_fires(0.999 * D1 * z2n2, z2n2, D1, D2, EPS)
    assert switched_fires(D1 * z2n2, z2n2, D1, D2, EPS)     # Psi >= 0 fires (inf of t with Psi>=0)
    z2n2 = 0.01 ** 2                 # small error: delta2 applies
    assert not switched_fires(0.999 * D2 * z2n2, z2n2, D1, D2, EPS)
    assert switched_fires(D2 * z2n2, z2n2, D1, D2, EPS)


def test_relative_rule_fires_on_any_change_once_z2_is_zero():
    """Why the paper's inter-event bound fails for |z2| < eps (docs/method.md, gap 7)."""
    assert switched_fires(1e-30, 0.0, D1, D2, EPS)


def test_mixed_rule_has_an_absolute_floor():
    mu = 0.005
    assert not mixed_fires(0.99 * mu ** 2, 0.0, D1, D2, EPS, mu)
    assert mixed_fires(mu ** 2, 0.0, D1, D2, EPS, mu)
    z2n2 = 0.2 ** 2
    assert not mixed_fires(D1 * z2n2 + 0.99 * mu ** 2, z2n2, D1, D2, EPS, mu)


def test_periodic_and_fixed_modes():
    per = Trigger(TriggerConfig(mode="periodic", period_s=0.01))
    assert not per.fires(1.0, 1.0, 0.009)
    assert per.fires(0.0, 1.0, 0.01)
    fixed = Trigger(TriggerConfig(mode="fixed", fixed_delta=0.2))
    assert not fixed.fires(0.19, 1.0, 0.0)
    assert fixed.fires(0.2, 1.0, 0.0)


def test_unknown_mode_is_refused():
    with pytest.raises(ValueError, match="trigger.mode"):
        Trigger(TriggerConfig(mode="sometimes"))


@pytest.mark.parametrize("mode", ["switched", "mixed"])
def test_the_trigger_decides_as_the_rule_functions_at_and_around_every_threshold(mode):
    """Trigger.fires, the rule chosen once per instance: the same decision as
    switched_fires / mixed_fires, on and next to both thresholds and on both sides of eps."""
    import random
    mu = 0.005
    t = Trigger(TriggerConfig(mode=mode, delta1=D1, delta2=D2, eps=EPS, mu=mu))
    rng = random.Random(7)
    decisions = set()
    for _ in range(20000):
        z2n2 = rng.choice((EPS * EPS, rng.uniform(0, 2) * EPS * EPS, rng.uniform(0, 1), 0.0))
        sigma = D1 if z2n2 >= EPS * EPS else D2
        base = sigma * z2n2 + (mu * mu if mode == "mixed" else 0.0)
        e2 = rng.choice((base, base * (1 + 1e-15), base * (1 - 1e-15), rng.uniform(0, 2) * base, 0.0))
        want = (switched_fires(e2, z2n2, D1, D2, EPS) if mode == "switched"
                else mixed_fires(e2, z2n2, D1, D2, EPS, mu))
        assert t.fires(e2, z2n2, 0.0) == want, (e2, z2n2)
        decisions.add(want)
    assert decisions == {True, False}
