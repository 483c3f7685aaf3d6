"""Can the plant's force limits keep a scenario's initial state inside its bounds?

Run by Scenario.validate after every other rule, so a scenario that starts, say, closing
on a spacing bound faster than the brakes can stop it ends at load time (InputError,
exit status 2, one line with the needed and the available deceleration) instead of in
a run that silently violates.

Per edge of the formation, from the initial positions p and velocities v of its two
vehicles a and b (n the unit vector from a to b, d the distance):

    d' = n . (v_b - v_a)                  the rate at which the distance changes
    needed = d'^2 / (2 (d - d_min))       closing (d' < 0): stop before spacing_m[0]
    needed = d'^2 / (2 (d_max - d))       opening (d' > 0): stop before spacing_m[1]

and the relative acceleration along n the force limits give: each vehicle pushed at
its limit along the line, away from the other when closing (toward it when opening):
the front vehicle accelerating at force_x_max_n / m and the rear one braking at
-force_x_min_n / m on a longitudinal edge, force_y_max_n / m each on a lateral one,
the box of forces projected on n in between. m is the plant's mass (plant_mass_kg,
else mass_kg). The plant's resistance (drag, rolling, lateral damping) and the
disturbance count as zero, and so does the turning of n, which only ever helps.

Speeds need nothing more than the rule Scenario.validate already has (each initial
speed strictly inside its bounds): the force acts on the speed directly, so a speed
inside its bounds can be held there.

The check is necessary, not sufficient: each edge on its own, with both vehicles free
to spend their whole force on it.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from ..errors import InputError
from .derive import initial_position, initial_velocity

if TYPE_CHECKING:
    from .model import Scenario


def push_mps2(sc: Scenario, i: int, ux: float, uy: float) -> float:
    """The largest acceleration vehicle i's (0-based) force limits give along the unit
    vector (ux, uy) [m/s^2]."""
    p = sc.plant
    fx = ux * (p.force_x_max_n if ux > 0 else p.force_x_min_n)
    return (fx + abs(uy) * p.force_y_max_n) / sc.vehicles[i].plant_mass


def edge_demand(sc: Scenario, a: int, b: int) -> dict | None:
    """For the edge between 0-based vehicles a and b: what stopping the initial change of
    its distance before the spacing bound it heads for takes, and what the force limits
    give; None when the distance does not change at t = 0."""
    pa, pb = initial_position(sc, a), initial_position(sc, b)
    va, vb = initial_velocity(sc, a), initial_velocity(sc, b)
    d = math.hypot(pb[0] - pa[0], pb[1] - pa[1])
    nx, ny = (pb[0] - pa[0]) / d, (pb[1] - pa[1]) / d
    rate = nx * (vb[0] - va[0]) + ny * (vb[1] - va[1])
    if rate == 0.0:
        return None
    lo, hi = sc.constraints.spacing_m
    closing = rate < 0
    room = d - lo if closing else hi - d
    # closing: b pushed along n, a against it; opening: the other way round
    s = 1.0 if closing else -1.0
    available = push_mps2(sc, b, s * nx, s * ny) + push_mps2(sc, a, -s * nx, -s * ny)
    # the vehicle whose own speed deviation drives the change most (the reference speed
    # is common to both and cancels): each one's share of the rate, in the sense it goes
    da, db = sc.vehicles[a].initial_speed_deviation_mps, sc.vehicles[b].initial_speed_deviation_mps
    sense = -1.0 if closing else 1.0
    share_a = sense * -(nx * da[0] + ny * da[1])
    share_b = sense * (nx * db[0] + ny * db[1])
    mover, other = (a, b) if share_a > share_b else (b, a)
    return {"closing": closing, "rate_mps": abs(rate), "room_m": room,
            "needed_mps2": rate * rate / (2.0 * room), "available_mps2": available,
            "mover": mover, "other": other}


def check_feasible(sc: Scenario) -> None:
    """InputError naming the vehicle whose initial speed drives an edge to a spacing
    bound faster than the force limits can stop it; nothing when every edge can."""
    for a, b in sc.formation.edges:
        e = edge_demand(sc, a - 1, b - 1)
        if e is None or e["needed_mps2"] <= e["available_mps2"]:
            continue
        what, where = ("closing on", "above spacing_m[0]") if e["closing"] else ("opening from", "below spacing_m[1]")
        raise InputError(
            f"vehicles[{e['mover']}].initial_speed_deviation_mps",
            f"{what} {sc.vehicles[e['other']].name} at {e['rate_mps']:.2f} m/s, {e['room_m']:.2f} m {where}: "
            f"needs {e['needed_mps2']:.2f} m/s^2 of relative deceleration, the force limits give "
            f"{e['available_mps2']:.2f} m/s^2")
