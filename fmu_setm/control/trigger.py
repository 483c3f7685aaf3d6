"""Event-triggering rules. Each answers one question per step: fire now?

e = z2(t_k) - z2(t) is the measurement error since the last event t_k; norms are over
both axes, so one event updates the whole (longitudinal, lateral) command.
"""

from __future__ import annotations

import math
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


def approach_fires(headroom: float, best_since_event: float, floor: float = 0.02) -> bool:
    """The floor under every rule, near a bound (control.law.Errors.headroom: 1 outside
    the bound's zone, 0 at the bound less its margin, negative past it). Fire when the
    headroom has halved since the best it was after the last event (by at least `floor`
    of the zone, so the approach is never Zeno), when it crosses zero, and past zero
    every further 5 % of the zone: a held command can never carry the vehicle far into
    a bound, however little z2 changes on the way."""
    if headroom >= 1.0:
        return False
    if headroom > 0.0:
        return headroom < 0.5 * best_since_event and best_since_event - headroom >= floor
    return best_since_event > 0.0 or headroom <= best_since_event - 0.05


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

    def sigma(self, z2_norm2):
        """The relative threshold in use (NaN for the periodic rule); z2_norm2 a float or
        a numpy array."""
        import numpy as np
        c = self.cfg
        z = np.asarray(z2_norm2, dtype=float)
        if c.mode in ("switched", "mixed"):
            out = np.where(z >= c.eps * c.eps, c.delta1, c.delta2)
        elif c.mode == "fixed":
            out = np.full_like(z, c.fixed_delta)
        else:
            out = np.full_like(z, np.nan)
        return out if out.ndim else float(out)

    def threshold2(self, z2_norm2):
        """|e|^2 at which the rule fires now (NaN for the periodic rule)."""
        floor = self.cfg.mu ** 2 if self.cfg.mode == "mixed" else 0.0
        return self.sigma(z2_norm2) * z2_norm2 + floor
