"""The comparison of rules: a run's headline numbers picked from its summary, and the
paper's claim checked on them (compare.json).

No `from __future__ import annotations` here: Python 3.11's TypedDict sees NotRequired
only in evaluated annotations."""

import math
from collections.abc import Mapping
from typing import NotRequired, TypedDict

from .summary import RtaBound, Spread, Summary


class Headline(TypedDict):
    """The numbers of a run that a comparison puts side by side."""
    updates: int                  # control updates (actuator frames) of every vehicle
    updates_per_vehicle: list[int]
    frames: int                   # frames on the bus
    integrated_error_m_s: float
    settling_time_s: float | None  # the formation's; inf in memory, null in JSON: never settled
    final_error_m: float
    peak_accel_mps2: float        # the largest of any vehicle
    violations: int
    bitrate_bps: int
    offered_load_pct: float
    load_pct_mean: float
    load_pct_peak_10ms: float
    latency_s: Spread | None
    drops: int
    max_error_m: float            # the formation's largest error after settling
    rta: dict[str, RtaBound] | None
    # the formation's RMS error after settling; None (null): never settled
    rms_error_after_settling_m: float | None
    # what a bus engineer counts (results.bus_metrics), from the vehicles of the summary:
    # the total of all vehicles and the largest of any one (_max); the shares (echo_*)
    # are the mean over the vehicles that have one, and the largest
    frames_sent: int              # commands + states of every vehicle's own ECU
    frames_sent_max: int
    heartbeats: int
    heartbeats_max: int
    drift_states: int
    drift_states_max: int
    bits_on_wire: int             # of every vehicle's own frames (stuff bits, IFS)
    bits_on_wire_max: int
    updates_per_s_after_settling: float | None   # None: never settled
    updates_per_s_after_settling_max: float | None
    updates_per_s_after_3s: float | None         # None: a run of <= 3 s
    updates_per_s_after_3s_max: float | None
    back_to_back: int
    back_to_back_max: int
    echo_share: float | None      # mean over the vehicles; None: no vehicle fired
    echo_share_max: float | None
    echo_chance: float
    echo_chance_max: float


class Claim(TypedDict):
    """The paper's claim: checked is False unless the switched rule and both fixed
    rules were run."""
    checked: bool
    fewer_updates_than_delta1: NotRequired[bool]
    faster_transient_than_delta2: NotRequired[bool]
    holds: NotRequired[bool]


class Comparison(TypedDict):
    """compare.json."""
    scenario: str
    rules: dict[str, Headline]
    claim: Claim


def headline(summary: Summary) -> Headline:
    """The headline numbers of a run, from its summary."""
    vehicles, bus, formation = summary["vehicles"], summary["bus"], summary["formation"]
    return {
        "updates": sum(v["control_updates"] for v in vehicles),
        "updates_per_vehicle": [v["control_updates"] for v in vehicles],
        "frames": bus["frames"],
        "integrated_error_m_s": formation["integrated_error_m_s"],
        "settling_time_s": formation["settling_time_s"],
        "final_error_m": formation["final_error_m"],
        "peak_accel_mps2": max(v["peak_accel_mps2"] for v in vehicles),
        "violations": summary["constraints"]["violations"],
        "bitrate_bps": bus["bitrate_bps"],
        "offered_load_pct": bus["offered_load_pct"],
        "load_pct_mean": bus["load_pct_mean"],
        "load_pct_peak_10ms": bus["load_pct_peak_10ms"],
        "latency_s": bus["latency_s"],
        "drops": bus["drops"],
        "max_error_m": formation["max_error_after_settling_m"],
        "rta": bus["rta"],
        "rms_error_after_settling_m": formation.get("rms_error_after_settling_m"),
        **vehicle_totals(vehicles),
    }


# the per-vehicle counts a headline sums (a total and the largest of any vehicle)
SUMMED = ("frames_sent", "heartbeats", "drift_states", "bits_on_wire", "updates_per_s_after_settling",
          "updates_per_s_after_3s", "back_to_back")
# the per-vehicle shares it averages (the mean over the vehicles that have one, and the largest)
AVERAGED = ("echo_share", "echo_chance")


def vehicle_totals(vehicles) -> dict:
    """SUMMED: the total of every vehicle and the largest of any (None when some vehicle
    has None: a rate after a settling that never came); AVERAGED: the mean and the
    largest over the vehicles that have one (None when none has). A summary of an older
    release, without a number: None."""
    out = {}
    for key in SUMMED:
        vals = [v.get(key) for v in vehicles]
        ok = bool(vals) and all(x is not None for x in vals)
        out[key] = sum(vals) if ok else None
        out[key + "_max"] = max(vals) if ok else None
    for key in AVERAGED:
        vals = [v[key] for v in vehicles if v.get(key) is not None]
        out[key] = sum(vals) / len(vals) if vals else None
        out[key + "_max"] = max(vals) if vals else None
    return out


def paper_claim(rows: Mapping[str, Headline]) -> Claim:
    """The paper: the switched rule needs fewer updates than delta1 alone and has a
    faster transient than delta2 alone. Checked, not forced."""
    need = ("switched", "fixed-delta1", "fixed-delta2")
    if not all(k in rows for k in need):
        return {"checked": False}
    sw, d1, d2 = rows["switched"], rows["fixed-delta1"], rows["fixed-delta2"]
    fewer = sw["updates"] < d1["updates"]
    ts = lambda r: r["settling_time_s"] if r["settling_time_s"] is not None else math.inf
    faster = ts(sw) < ts(d2)
    return {"checked": True, "fewer_updates_than_delta1": fewer,
            "faster_transient_than_delta2": faster, "holds": fewer and faster}


def comparison(scenario: str, rows: Mapping[str, Headline]) -> Comparison:
    """compare.json of the rules run: their headlines and the claim checked on them."""
    return {"scenario": scenario, "rules": dict(rows), "claim": paper_claim(rows)}
