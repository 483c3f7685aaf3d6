"""The cheapest periodic baseline: the longest period at which the periodic rule runs on
the scenario's bus, settles and keeps every bound (fmu-setm compare --find-baseline;
the paper scenario records it as [trigger] baseline_period_s).

A reduction against a 1 kHz periodic controller compares with a controller that may not
fit the bus at all (on the paper's 500 kbit/s bus it offers 173 % of the bus, drops
frames and never settles); the reduction against this baseline is the one against a
periodic design that does run on the same bus."""

import math
from collections.abc import Iterable
from typing import TypedDict

from .compare import Headline

# the periods tried, shortest first [s]: 1-2-5 steps from the 1 kHz controller; 500 ms
# is past the paper's edge (it runs at 200 ms, at 500 ms it never settles), so the
# baseline found there is the bus's and the rule's, not the end of this list
CANDIDATE_PERIODS_S = (0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5)
# the most the periodic rule may ask of the bus: carried, dropped and still queued [%]
MAX_OFFERED_LOAD_PCT = 100.0


class Candidate(TypedDict):
    """The periodic rule at one period."""
    period_s: float
    updates: int                  # control updates of every vehicle
    settling_time_s: float | None  # the formation's; inf in memory, null in JSON: never settled
    violations: int
    offered_load_pct: float
    runs: bool                    # settles, no violation, offered load <= MAX_OFFERED_LOAD_PCT


class BaselineSearch(TypedDict):
    """baseline.json."""
    scenario: str
    duration_s: float
    bitrate_bps: int
    max_offered_load_pct: float
    candidates: list[Candidate]   # in the order tried (shortest period first)
    baseline_period_s: float | None   # the longest period that runs; None: none does


def runs_on_the_bus(settling_time_s: float | None, violations: int, offered_load_pct: float) -> bool:
    """The rule of the baseline: the formation settles, no bound is broken, and the
    traffic fits the bus."""
    settled = settling_time_s is not None and math.isfinite(settling_time_s)
    return settled and violations == 0 and offered_load_pct <= MAX_OFFERED_LOAD_PCT


def candidate(period_s: float, h: Headline) -> Candidate:
    """One period's row, from the headline of its run."""
    return {"period_s": period_s, "updates": h["updates"], "settling_time_s": h["settling_time_s"],
            "violations": h["violations"], "offered_load_pct": h["offered_load_pct"],
            "runs": runs_on_the_bus(h["settling_time_s"], h["violations"], h["offered_load_pct"])}


def baseline_search(scenario: str, duration_s: float, bitrate_bps: int,
                    candidates: Iterable[Candidate]) -> BaselineSearch:
    """The search's result: every candidate and the longest period that runs."""
    rows = list(candidates)
    ok = [c["period_s"] for c in rows if c["runs"]]
    return {"scenario": scenario, "duration_s": duration_s, "bitrate_bps": bitrate_bps,
            "max_offered_load_pct": MAX_OFFERED_LOAD_PCT, "candidates": rows,
            "baseline_period_s": max(ok) if ok else None}
