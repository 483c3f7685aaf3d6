"""Gaussian RBF network with leakage and a bounded weight ball, learning the unknown
drift f(x) per axis.

The weight law W' = gamma * phi(x) q^T - sigma * W is the paper's (continuous in time).
The ECU adapts with current data every adapt_period_s (it evaluates its errors every
step anyway: what event triggering saves is frames, not computation), integrating the
law exactly over each period with phi and q held. Two things keep W bounded whatever
the constraint margin, where leakage alone does not once the learning signal is
unbounded (docs/method.md, "Bounded adaptation"):
- the learning signal q is normalised, q = r / (1 + |r|) per axis with r = Gamma_v z2,
  so it stays in (-1, 1) however close a speed bound is;
- W is projected back onto the ball ||W||_F <= R after every update (Ioannou & Sun,
  Robust Adaptive Control, ch. 8), with R chosen so that |W^T phi| never exceeds
  max_drift_mps2, a bound on what the drift of a car can be.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RbfConfig:
    nodes_x: int = 7              # Gaussian centres along the longitudinal speed
    nodes_y: int = 5              # and along the lateral speed: 35 nodes
    width_scale: float = 1.0      # width = width_scale * centre spacing, per axis
    gamma: float = 2.0            # adaptation gain
    sigma_leak_per_s: float = 0.05  # leakage
    # the largest drift estimate |W^T phi| per axis [m/s^2]: drag and rolling resistance
    # of a car at 16 m/s are about 0.2 m/s^2, lateral tyre damping at 1.5 m/s about
    # 0.3 m/s^2; a bound near what a car can have keeps a wrong estimate from costing
    # more than that near a bound
    max_drift_mps2: float = 0.5
    adapt_period_s: float = 0.01  # how often the ECU adapts, with the data of that step
    # what the weight law learns from, per axis (control.law.learning_signal): "mapped",
    # the paper's Gamma_v z2; "velocity", z2 / Gamma_v ~ v - v* [m/s], whose loop gain
    # does not grow with the speed map's slope near a bound (docs/method.md)
    signal: str = "mapped"


LEARNING_SIGNALS = ("mapped", "velocity")


def grid_centres(lo: tuple[float, float], hi: tuple[float, float], nx: int, ny: int) -> np.ndarray:
    cx = np.linspace(lo[0], hi[0], nx)
    cy = np.linspace(lo[1], hi[1], ny)
    return np.array([(a, b) for a in cx for b in cy], dtype=float)


def normalised_signal(r: float) -> float:
    """r / (1 + |r|): the learning signal, in (-1, 1) for any r."""
    return r / (1.0 + abs(r))


class RbfNetwork:
    """f_hat(x) = W^T phi(x), x = (vx, vy) in m/s, f_hat in m/s^2 per axis."""

    def __init__(self, centres: np.ndarray, widths: np.ndarray, gamma: float, sigma_leak_per_s: float,
                 max_drift_mps2: float = math.inf):
        if sigma_leak_per_s <= 0.0:
            raise ValueError("rbf: sigma_leak_per_s must be > 0 (leakage bounds the weights)")
        self.centres = np.asarray(centres, dtype=float)
        self.inv_two_w2 = 1.0 / (2.0 * np.asarray(widths, dtype=float) ** 2)
        self.gamma = gamma
        self.sigma = sigma_leak_per_s
        self.weights = np.zeros((len(self.centres), 2))
        # |W^T phi| <= ||W||_F ||phi|| <= R * max ||phi||: the ball that keeps the
        # estimate within max_drift_mps2 wherever x is
        self.radius = max_drift_mps2 / self.max_feature_norm()
        self.norm = 0.0           # ||W||_F now
        self.largest_norm = 0.0   # and the largest it has been

    @classmethod
    def on_box(cls, lo, hi, cfg: RbfConfig) -> "RbfNetwork":
        centres = grid_centres(lo, hi, cfg.nodes_x, cfg.nodes_y)
        spacing = np.array([(hi[0] - lo[0]) / max(cfg.nodes_x - 1, 1),
                            (hi[1] - lo[1]) / max(cfg.nodes_y - 1, 1)])
        return cls(centres, cfg.width_scale * spacing, cfg.gamma, cfg.sigma_leak_per_s, cfg.max_drift_mps2)

    def features(self, x) -> np.ndarray:
        d = self.centres - np.asarray(x, dtype=float)
        return np.exp(-(d * d) @ self.inv_two_w2)

    def max_feature_norm(self) -> float:
        """The largest ||phi(x)|| over x (attained at a centre, where the Gaussians
        overlap most; checked at every centre)."""
        return float(max(np.linalg.norm(self.features(c)) for c in self.centres))

    def output(self, phi: np.ndarray) -> np.ndarray:
        return phi @ self.weights

    def adapt(self, phi: np.ndarray, q, dt_s: float) -> None:
        """Exact solution of W' = gamma*phi*q^T - sigma*W over dt_s with phi, q held,
        then the projection onto the weight ball."""
        decay = math.exp(-self.sigma * dt_s)
        target = (self.gamma / self.sigma) * np.outer(phi, np.asarray(q, dtype=float))
        w = target + (self.weights - target) * decay
        norm = float(np.sqrt(np.einsum("ij,ij->", w, w)))
        if norm > self.radius:
            w *= self.radius / norm
            norm = self.radius
        self.weights = w
        self.norm = norm
        if norm > self.largest_norm:
            self.largest_norm = norm

    def weight_norm(self) -> float:
        """||W||_F."""
        return float(np.sqrt(np.einsum("ij,ij->", self.weights, self.weights)))
