"""Gaussian RBF network with leakage, learning the unknown drift f(x) per axis.

The network runs in the ECU only at trigger instants (that is what event-triggered
control saves), so the leakage law  W' = gamma * phi * q^T - sigma * W  is integrated
exactly over each inter-event interval with phi and q held, instead of by Euler steps
that the ECU would never execute.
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
    sigma_leak_per_s: float = 0.05  # leakage: keeps the weights bounded under disturbance


def grid_centres(lo: tuple[float, float], hi: tuple[float, float], nx: int, ny: int) -> np.ndarray:
    cx = np.linspace(lo[0], hi[0], nx)
    cy = np.linspace(lo[1], hi[1], ny)
    return np.array([(a, b) for a in cx for b in cy], dtype=float)


class RbfNetwork:
    """f_hat(x) = W^T phi(x), x = (vx, vy) in m/s, f_hat in m/s^2 per axis."""

    def __init__(self, centres: np.ndarray, widths: np.ndarray, gamma: float, sigma_leak_per_s: float):
        if sigma_leak_per_s <= 0.0:
            raise ValueError("rbf: sigma_leak_per_s must be > 0 (leakage bounds the weights)")
        self.centres = np.asarray(centres, dtype=float)
        self.inv_two_w2 = 1.0 / (2.0 * np.asarray(widths, dtype=float) ** 2)
        self.gamma = gamma
        self.sigma = sigma_leak_per_s
        self.weights = np.zeros((len(self.centres), 2))

    @classmethod
    def on_box(cls, lo, hi, cfg: RbfConfig) -> "RbfNetwork":
        centres = grid_centres(lo, hi, cfg.nodes_x, cfg.nodes_y)
        spacing = np.array([(hi[0] - lo[0]) / max(cfg.nodes_x - 1, 1),
                            (hi[1] - lo[1]) / max(cfg.nodes_y - 1, 1)])
        return cls(centres, cfg.width_scale * spacing, cfg.gamma, cfg.sigma_leak_per_s)

    def features(self, x) -> np.ndarray:
        d = self.centres - np.asarray(x, dtype=float)
        return np.exp(-(d * d) @ self.inv_two_w2)

    def output(self, phi: np.ndarray) -> np.ndarray:
        return phi @ self.weights

    def adapt(self, phi: np.ndarray, q, dt_s: float) -> None:
        """Exact solution of W' = gamma*phi*q^T - sigma*W over dt_s with phi, q held."""
        decay = math.exp(-self.sigma * dt_s)
        target = (self.gamma / self.sigma) * np.outer(phi, np.asarray(q, dtype=float))
        self.weights = target + (self.weights - target) * decay
