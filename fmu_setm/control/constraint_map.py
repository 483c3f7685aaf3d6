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


def edge_width(lo: float, hi: float) -> float:
    """How far inside a bound the map hands over to its linear extension: a thousandth
    of the interval, well inside any margin a scenario keeps."""
    return 1e-3 * (hi - lo)


def extended_unconstrained(v: float, lo: float, hi: float) -> float:
    """s(v) inside [lo + w, hi - w] (w = edge_width), continued beyond with the slope it
    has there: finite and strictly increasing for every v, so a state at or past a bound
    still has an error that grows as it moves further out (the trigger sees it and the
    law pushes back), where a clamp would freeze it."""
    return extended_at(v, extension(lo, hi))


def extension(lo: float, hi: float) -> tuple:
    """What extended_unconstrained evaluates of the bounds alone, to be computed once
    where it runs every step: (lo, hi, a, b, s(a), Gamma(a), s(b), Gamma(b)), with a, b
    the ends of the map's smooth part."""
    w = edge_width(lo, hi)
    a, b = lo + w, hi - w
    return (lo, hi, a, b, math.log(w / (hi - a)), gain(a, lo, hi), math.log((b - lo) / w), gain(b, lo, hi))


def extended_at(v: float, ext: tuple) -> float:
    """extended_unconstrained(v, lo, hi) from ext = extension(lo, hi)."""
    lo, hi, a, b, s_a, g_a, s_b, g_b = ext
    if v < a:
        return s_a + g_a * (v - a)
    if v > b:
        return s_b + g_b * (v - b)
    return math.log((v - lo) / (hi - v))
