"""Event-triggering rules. Each answers one question per step: fire now?

The paper's rules (switched, and the fixed and mixed variants kept for comparison) watch
e = z2(t_k) - z2(t), the measurement error since the last event t_k, against |z2|; norms
are over both axes, so one event updates the whole (longitudinal, lateral) command.

The dynamic rule (DynamicRule, docs/method.md "Communication that pays") watches what a
held command costs the vehicle instead: per axis the change since t_k of the
acceleration the law would command, K2 z2 / Gamma_v(v) plus the reference's
acceleration [m/s^2], against a relative share of that acceleration plus an absolute
tolerance, with Girard's internal variable eta (IEEE TAC 60(7), 2015, in its Euler
form for the sampled loop) that lets the error borrow from the slack it left before.
In acceleration units both axes weigh what they do to the vehicle: the lateral speed
map is 3.7 times steeper than the longitudinal one at cruise, and on z2 it made the
lateral gusts fire 73 % of the events.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

MODES = ("dynamic", "switched", "mixed", "fixed", "periodic")
# how an ECU's state frames go out (nodes.ecu.Ecu states=, [trigger] states)
STATE_POLICIES = ("on-drift", "with-events")


@dataclass(frozen=True)
class TriggerConfig:
    mode: str = "switched"   # switched (the paper), dynamic (this package's), mixed, fixed, periodic
    delta1: float = 0.01     # threshold while |z2| >= eps (transient)
    delta2: float = 0.5      # threshold while |z2| < eps (near steady state)
    eps: float = 0.05        # switching level on |z2| (z2 is dimensionless)
    mu: float = 0.005        # absolute term of the mixed rule (dimensionless, like z2)
    fixed_delta: float = 0.01  # the one threshold of the fixed rule
    period_s: float = 0.001  # period of the periodic rule
    # the dynamic rule (DynamicRule): absolute tolerance on the held command's
    # acceleration error [m/s^2], relative share of the commanded acceleration, eta's
    # decay rate [1/s] and its weight theta
    accel_tol_mps2: float = 0.15
    dyn_sigma: float = 0.05
    dyn_lambda_per_s: float = 1.0
    dyn_theta: float = 1.0
    # no event-triggered rule fires again within this time of its last event [s]; 0: no
    # minimum (the paper's rule as published). The periodic rule has its period
    min_inter_event_s: float = 0.0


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


def dynamic_slack(e_norm2: float, zeta_norm2: float, sigma: float, tol2: float) -> float:
    """The static slack of the dynamic rule, sigma |zeta|^2 + tol^2 - |e|^2 [(m/s^2)^2]:
    positive while the held command is within its tolerance."""
    return sigma * zeta_norm2 + tol2 - e_norm2


def dynamic_eta_next(eta: float, slack: float, lambda_per_s: float, step_s: float) -> float:
    """eta after one step of eta' = -lambda eta + slack (Euler), never below 0."""
    nxt = eta + step_s * (slack - lambda_per_s * eta)
    return nxt if nxt > 0.0 else 0.0


def dynamic_fires(eta: float, slack: float, theta: float) -> bool:
    """Girard's rule: fire when eta + theta * slack < 0."""
    return eta + theta * slack < 0.0


class DynamicRule:
    """The dynamic rule's state: eta, carried across events (Girard: it is not reset)."""

    __slots__ = ("sigma", "tol2", "lam", "theta", "eta")

    def __init__(self, cfg: TriggerConfig):
        self.sigma = cfg.dyn_sigma
        self.tol2 = cfg.accel_tol_mps2 * cfg.accel_tol_mps2
        self.lam = cfg.dyn_lambda_per_s
        self.theta = cfg.dyn_theta
        self.eta = 0.0

    def step(self, e_norm2: float, zeta_norm2: float, step_s: float) -> tuple[bool, float]:
        """One step: (fire now, the |e|^2 at which it would fire now). eta moves on
        whether or not the event is then held (the ECU's minimum inter-event time)."""
        slack = dynamic_slack(e_norm2, zeta_norm2, self.sigma, self.tol2)
        fire = dynamic_fires(self.eta, slack, self.theta)
        # the error at which eta + theta slack = 0: what fig4 draws as the threshold
        threshold2 = self.sigma * zeta_norm2 + self.tol2 + self.eta / self.theta
        self.eta = dynamic_eta_next(self.eta, slack, self.lam, step_s)
        return fire, threshold2


class Trigger:
    """Holds the configuration and the time of the last event; stateless otherwise (the
    dynamic rule's eta lives in DynamicRule)."""

    def __init__(self, cfg: TriggerConfig):
        if cfg.mode not in MODES:
            raise ValueError(f"trigger.mode: unknown mode {cfg.mode!r}; use one of {', '.join(MODES)}")
        self.cfg = cfg
        self.mode = cfg.mode
        c = cfg
        # the rule is chosen once: fires() runs every step of every vehicle
        self.dynamic = DynamicRule(c) if c.mode == "dynamic" else None
        if c.mode == "dynamic":
            # the dynamic rule decides in DynamicRule.step (it needs eta); never here
            self.fires = lambda e2, z2, since: False
        elif c.mode == "switched":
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
        if c.mode == "dynamic":
            out = np.full_like(z, c.dyn_sigma)
        elif c.mode in ("switched", "mixed"):
            out = np.where(z >= c.eps * c.eps, c.delta1, c.delta2)
        elif c.mode == "fixed":
            out = np.full_like(z, c.fixed_delta)
        else:
            out = np.full_like(z, np.nan)
        return out if out.ndim else float(out)

    def threshold2(self, z2_norm2):
        """|e|^2 at which the rule fires now (NaN for the periodic rule). For the dynamic
        rule the ECU records that threshold itself (DynamicRule.step) in place of
        |z2|^2, so it comes back as it is."""
        if self.cfg.mode == "dynamic":
            return z2_norm2
        floor = self.cfg.mu ** 2 if self.cfg.mode == "mixed" else 0.0
        return self.sigma(z2_norm2) * z2_norm2 + floor
