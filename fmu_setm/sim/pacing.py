"""Pacing a run to the wall clock, so a capture on a real bus shows the true timing."""

from __future__ import annotations

import time

from ..errors import InputError


def wall_clock_pacer(speed: float):
    """pace(t_s) sleeps until the wall clock has caught up with simulation time t_s at
    `speed` times real time."""
    if not speed > 0:
        raise InputError("realtime speed", f"the speed factor must be > 0 (got {speed})")
    t0 = time.perf_counter()

    def pace(t_s: float) -> None:
        ahead = t0 + t_s / speed - time.perf_counter()
        if ahead > 0:
            time.sleep(ahead)

    return pace
