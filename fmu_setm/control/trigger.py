"""Event-triggering rules. Each answers one question per step: fire now?

e = z2(t_k) - z2(t) is the measurement error since the last event t_k; norms are over
both axes, so one event updates the whole (longitudinal, lateral) command.
"""

from __future__ import annotations

from dataclasses import dataclass

MODES = ("switched", "mixed", "fixed", "periodic")


@dataclass(frozen=True)
class TriggerConfig:
    mode: str = "switched"   # switched (the paper), mixed, fixed, periodic
    delta1: float = 0.01     # threshold while |z2| >= eps (transient)
    delta2: float = 0.5      # threshold while |z2| < eps (near steady state)
    eps: float = 0.05        # switching level on |z2| (z2 is dimensionless)
    mu: float = 0.005        # absolute term of the mixed rule (dimensionless, like z2)
    fixed_delta: float = 0.01  # the one threshold of the fixed rule
    period_s: float = 0.001  # period of the periodic rule


def switched_sigma(z2_norm2: float, delta1: float, delta2: float, eps: float) -> float:
    """The paper's switching parameter sigma(t), from |z2|^2 against eps^2."""
    return delta1 if z2_norm2 >= eps * eps else delta2


def switched_fires(e_norm2: float, z2_norm2: float, delta1: float, delta2: float, eps: float) -> bool:
    """The paper's rule exactly: fire when |e|^2 - sigma |z2|^2 >= 0."""
    return e_norm2 >= switched_sigma(z2_norm2, delta1, delta2, eps) * z2_norm2


def mixed_fires(e_norm2: float, z2_norm2: float, delta1: float, delta2: float, eps: float,
                mu: float) -> bool:
    """Switched relative threshold plus an absolute floor mu^2: the threshold no longer
    vanishes as z2 -> 0, which gives a positive minimum inter-event time."""
    return e_norm2 >= switched_sigma(z2_norm2, delta1, delta2, eps) * z2_norm2 + mu * mu


def fixed_fires(e_norm2: float, z2_norm2: float, delta: float) -> bool:
    return e_norm2 >= delta * z2_norm2


class Trigger:
    """Holds the configuration and the time of the last event; stateless otherwise."""

    def __init__(self, cfg: TriggerConfig):
        if cfg.mode not in MODES:
            raise ValueError(f"trigger.mode: unknown mode {cfg.mode!r}; use one of {', '.join(MODES)}")
        self.cfg = cfg
        self.mode = cfg.mode
        c = cfg
        # the rule is chosen once: fires() runs every step of every vehicle
        if c.mode == "switched":
            self.fires = lambda e2, z2, since: switched_fires(e2, z2, c.delta1, c.delta2, c.eps)
        elif c.mode == "mixed":
            self.fires = lambda e2, z2, since: mixed_fires(e2, z2, c.delta1, c.delta2, c.eps, c.mu)
        elif c.mode == "fixed":
            self.fires = lambda e2, z2, since: fixed_fires(e2, z2, c.fixed_delta)
        else:
            # periodic: the tolerance absorbs the float error of accumulated time
            self.fires = lambda e2, z2, since: since >= c.period_s - 1e-9

    def fires(self, e_norm2: float, z2_norm2: float, since_event_s: float) -> bool:
        """Replaced per instance by the configured rule (see __init__)."""
        raise NotImplementedError
