"""The smooth constraint map s = ln((v - lo)/(hi - v)) and what goes with it.

It is a diffeomorphism from the open interval (lo, hi) onto the real line, so any finite
value of s is a state strictly inside its bounds. Plain floats: these run every step.
"""

from __future__ import annotations

import math


def to_unconstrained(v: float, lo: float, hi: float) -> float:
    """s(v); only defined strictly inside (lo, hi)."""
    return math.log((v - lo) / (hi - v))


def from_unconstrained(s: float, lo: float, hi: float) -> float:
    """The inverse map: lo + (hi - lo) * logistic(s), written to avoid overflow."""
    if s >= 0.0:
        e = math.exp(-s)
        return lo + (hi - lo) / (1.0 + e)
    e = math.exp(s)
    return lo + (hi - lo) * e / (1.0 + e)


def gain(v: float, lo: float, hi: float) -> float:
    """ds/dv = 1/(v - lo) + 1/(hi - v): grows without bound at either edge."""
    return 1.0 / (v - lo) + 1.0 / (hi - v)


def clamp_inside(v: float, lo: float, hi: float, margin: float) -> float:
    """The paper's projection onto [lo + margin, hi - margin] before the map is evaluated,
    so a measured value at (or beyond) a bound never makes the log undefined."""
    # branches, not min(max()): this runs several times per vehicle and step
    if v < lo + margin:
        return lo + margin
    if v > hi - margin:
        return hi - margin
    return v


def safe_unconstrained(v: float, lo: float, hi: float, margin: float) -> float:
    if v < lo + margin:
        v = lo + margin
    elif v > hi - margin:
        v = hi - margin
    return math.log((v - lo) / (hi - v))
