"""The stress suite: scenarios in which one constraint binds, each run with the package's
default gains, one row each of how close it came to each bound.

The cases: the built-in stress scenarios (fmu_setm.scenario.load.STRESS: the paper's
with one thing made to bind), the paper's scenario under every trigger rule of
`fmu-setm compare` (built from paper.toml as compare builds them), and the 32- and
64-vehicle platoons when they are built in (skipped with a note otherwise).

`stress()` runs them (figures off), writes one folder per case (summary.json, bus.log,
trace.csv) and stress.json with the rows into out_dir (default results/stress).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TypedDict

from . import api
from .errors import InputError
from .scenario import Scenario, load_scenario
from .scenario.load import BUILTIN, STRESS, builtin_path

DEFAULT_OUT = Path("results") / "stress"
STRESS_JSON = "stress.json"
# the paper's scenario under each rule: its transient and cruise, not the whole 50 s
RULE_DURATION_S = 25.0
# the big platoons: the first 20 s (64 vehicles cost ~64 times the paper per step)
PLATOON_DURATION_S = 20.0
BIG_PLATOONS = ("platoon32", "platoon64")


@dataclass(frozen=True)
class StressCase:
    name: str
    scenario: str                 # a built-in scenario
    rule: str | None = None       # a rule of api.COMPARE_MODES, applied as compare does
    duration_s: float | None = None   # None: the scenario's own


CASES: tuple[StressCase, ...] = (
    tuple(StressCase(n, n) for n in STRESS)
    + tuple(StressCase(m, "paper", rule=m, duration_s=RULE_DURATION_S) for m in api.COMPARE_MODES)
    + tuple(StressCase(n, n, duration_s=PLATOON_DURATION_S) for n in BIG_PLATOONS))


def names() -> list[str]:
    return [c.name for c in CASES]


class StressRow(TypedDict):
    name: str
    scenario: str
    rule: str                     # the trigger mode run
    vehicles: int
    duration_s: float
    violations: int               # samples with any bound broken (summary["constraints"])
    vx_margin_low_mps: float      # the smallest margin of any vehicle; < 0: violated
    vx_margin_high_mps: float
    vy_margin_low_mps: float
    vy_margin_high_mps: float
    spacing_margin_low_m: float | None    # min spacing - spacing_m[0]; None without an edge
    spacing_margin_high_m: float | None   # spacing_m[1] - max spacing
    settling_time_s: float | None  # the formation's; inf: never settled (null in JSON)
    final_error_m: float
    max_updates_per_vehicle: int
    mean_updates_per_vehicle: float
    max_weight_norm: float | None  # None while the summary does not report it
    wall_s: float
    summary: str                  # the case's summary.json, relative to out_dir


class Skipped(TypedDict):
    name: str
    reason: str


class StressResult(TypedDict):
    """stress.json."""
    duration_s: float | None      # the override, if any
    rows: list[StressRow]
    skipped: list[Skipped]
    violating: list[str]


def with_rule(sc: Scenario, rule: str) -> Scenario:
    """The scenario under one rule of api.COMPARE_MODES, as compare builds it."""
    return api.compare_variant(sc, rule)


def is_builtin(name: str) -> bool:
    """Listed in BUILTIN and its TOML file there (the big platoons are being added)."""
    return name in BUILTIN and builtin_path(name).is_file()


def case_scenario(case: StressCase, duration_s: float | None = None) -> Scenario | None:
    """The scenario a case runs; None when its scenario is not built in (yet)."""
    if not is_builtin(case.scenario):
        return None
    sc = load_scenario(case.scenario)
    if case.rule:
        sc = with_rule(sc, case.rule)
    d = duration_s if duration_s is not None else case.duration_s
    if d is not None:
        if not (isinstance(d, (int, float)) and math.isfinite(d) and d > 0):
            raise InputError("duration_s", f"must be a number > 0 s (got {d})")
        if sc.step_s > d:
            raise InputError("duration_s", f"must be at least one step ({sc.step_s:g} s) (got {d})")
        sc = dataclasses.replace(sc, duration_s=float(d))
    return sc


def _min(values):
    values = [v for v in values if v is not None]
    return min(values) if values else None


def row_of(name: str, summary: dict, wall_s: float = 0.0) -> StressRow:
    """One row of the table from a run's summary."""
    vs, c, f = summary["vehicles"], summary["constraints"], summary["formation"]
    lo, hi = c["spacing_bounds_m"]
    updates = [v["control_updates"] for v in vs]
    norms = [v.get("max_weight_norm") for v in vs]
    norms = [n for n in norms if n is not None]
    return {
        "name": name,
        "scenario": summary["scenario"],
        "rule": summary["trigger"]["mode"],
        "vehicles": len(vs),
        "duration_s": summary["duration_s"],
        "violations": int(c["violations"]),
        "vx_margin_low_mps": _min(v["vx_margin_low_mps"] for v in vs),
        "vx_margin_high_mps": _min(v["vx_margin_high_mps"] for v in vs),
        "vy_margin_low_mps": _min(v["vy_margin_low_mps"] for v in vs),
        "vy_margin_high_mps": _min(v["vy_margin_high_mps"] for v in vs),
        "spacing_margin_low_m": None if c["min_spacing_m"] is None else c["min_spacing_m"] - lo,
        "spacing_margin_high_m": None if c["max_spacing_m"] is None else hi - c["max_spacing_m"],
        "settling_time_s": f["settling_time_s"],
        "final_error_m": f["final_error_m"],
        "max_updates_per_vehicle": max(updates),
        "mean_updates_per_vehicle": sum(updates) / len(updates),
        "max_weight_norm": max(norms) if norms else None,
        "wall_s": wall_s,
        "summary": f"{name}/{api.SUMMARY}",
    }


def stress(only=None, out_dir=None, *, duration_s: float | None = None, fmu_dir=None,
           progress_factory=None) -> StressResult:
    """Run the stress cases (all, or those named in `only`), figures off; duration_s
    overrides every case's duration. Writes out_dir/<case>/summary.json (and bus.log,
    trace.csv) and out_dir/stress.json; returns what stress.json holds. A case whose
    scenario is not built in is skipped and listed in `skipped`."""
    known = names()
    wanted = list(dict.fromkeys(only)) if only else known
    for n in wanted:
        if n not in known:
            raise InputError("only", f"unknown stress scenario {n!r}; use some of {', '.join(known)}")
    cases = [c for c in CASES if c.name in wanted]
    # every scenario loads (and the duration is valid) before anything runs
    scenarios = {c.name: case_scenario(c, duration_s) for c in cases}
    out = Path(out_dir) if out_dir is not None else DEFAULT_OUT
    api._prepare(out)
    (out / STRESS_JSON).unlink(missing_ok=True)
    fmu_dir = Path(fmu_dir) if fmu_dir else out / "fmus"
    rows: list[StressRow] = []
    skipped: list[Skipped] = []
    for c in cases:
        sc = scenarios[c.name]
        if sc is None:
            skipped.append({"name": c.name, "reason": f"not a built-in scenario yet (no {c.scenario}.toml "
                                                      "in fmu_setm/scenario/builtin)"})
            continue
        progress = progress_factory(c.name) if progress_factory else None
        t0 = time.perf_counter()
        summary = api.run(sc, out / c.name, figures=False, fmu_dir=fmu_dir, progress=progress)
        rows.append(row_of(c.name, summary, time.perf_counter() - t0))
    result: StressResult = {"duration_s": duration_s, "rows": rows, "skipped": skipped,
                            "violating": [r["name"] for r in rows if r["violations"] > 0]}
    api._write_json(out / STRESS_JSON, result)
    return result
