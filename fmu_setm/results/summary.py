"""Figures of merit of a run, computed from the plant outputs and from the frames that
crossed the bus (never from counters inside the controllers)."""

import math
from typing import NotRequired, TypedDict

import numpy as np

from can_bus.busload import busload
from can_bus.dbc import (ACTUATOR_LENGTH_BYTES, DBC_PATH, STATE_LENGTH_BYTES, actuator_frame_id,
                         state_frame_id)
from can_bus.rta import Message as RtaMessage
from can_bus.rta import analyse

from can_bus.bus import SIMULATED_INTERFACES

from ..scenario import Scenario
from .record import RunResult

SETTLING_THRESHOLD_M = 0.5
PERIODIC_RATE_HZ = 1000.0
# ISO 15622 (ACC) comfort envelope, for reporting only: the plant limits the force.
COMFORT_ACCEL_MPS2 = (-3.5, 2.0)


# ---- the shape of summary.json ------------------------------------------------------------
# (tests/test_results.py holds these against a real summary.json)

class E2EStats(TypedDict, total=False):
    """A receiver's end-to-end checks (can_bus.e2e.E2EReceiver.stats); empty where the
    receiver runs in another process (the split rig's ECUs)."""
    accepted: int
    drops_crc: int
    drops_counter: int
    lost: int
    unknown: int
    superseded: int
    dropped_on_request: int       # the gateway of a split run told to drop commands


class VehicleSummary(TypedDict):
    name: str
    control_updates: int          # actuator frames on the bus
    state_broadcasts: int         # state frames on the bus
    frames_sent: int
    reduction_pct: float          # fewer updates than the 1 kHz periodic baseline [%]
    # fewer updates than the periodic rule at [trigger] baseline_period_s, the cheapest
    # periodic controller that runs on this bus (fmu-setm compare --find-baseline) [%]
    reduction_vs_baseline_pct: float
    settling_time_s: float | None  # inf in memory, null in summary.json: never settled
    final_error_m: float
    min_spacing_m: float | None   # None without an edge
    vx_margin_low_mps: float
    vx_margin_high_mps: float
    vy_margin_low_mps: float
    vy_margin_high_mps: float
    min_inter_event_s: float | None
    mean_inter_event_s: float | None
    max_inter_event_s: float | None
    peak_accel_mps2: float
    peak_traction_mps2: float
    peak_braking_mps2: float
    neighbour_frames: E2EStats
    # the largest ||W||_F of the ECU's RBF weights; None where the ECU runs elsewhere
    max_weight_norm: float | None
    # events at which the safety filter changed the command; None where the ECU runs elsewhere
    safety_filter_events: int | None


class Spread(TypedDict):
    min: float
    mean: float
    p99: float
    max: float
    n: int


class NeighbourSilence(TypedDict):
    t_s: float
    vehicle: int
    neighbour: int


class RtaBound(TypedDict):
    bound_s: float | None         # None where the analysis finds no bound (overload)
    simulated_max_s: float | None
    utilisation_hep: float
    analysis_applies: bool


class BusStatistics(TypedDict):
    """What bus_statistics computes from the frames."""
    bitrate_bps: int
    load_pct_mean: float
    load_pct_peak_10ms: float
    load_pct_peak_1s: float
    total_bits: int
    latency_s: Spread | None      # None on a bus without timing
    latency_by_id: dict[str, Spread]
    drops: int
    drops_by_id: dict[str, int]
    pending_at_end: int
    max_queue_depth: dict[str, int]
    offered_load_pct: float


class BusSummary(BusStatistics):
    frames: int
    log: str | None
    dbc: str
    interface: str | None
    channel: str
    time_base: str                # "simulation" or "kernel"
    # bus.log's stamps are simulation time plus this [s] (a log line's time minus it is
    # the frame's simulation time, to the microsecond); None where time_base is
    # "kernel": there the log carries the kernel's clock as it is
    log_epoch_s: float | None
    frames_by_id: dict[str, int]
    gateway: E2EStats
    neighbour_silences: list[NeighbourSilence]
    rta: dict[str, RtaBound] | None   # the periodic rule on the simulated bus only


class SpeedBounds(TypedDict):
    vx: list[float]
    vy: list[float]


class ConstraintSummary(TypedDict):
    violations: int               # samples with any bound broken
    min_spacing_m: float | None
    max_spacing_m: float | None
    spacing_bounds_m: list[float]
    speed_bounds_mps: SpeedBounds
    nan: bool


class FormationSummary(TypedDict):
    settling_time_s: float | None  # inf in memory, null in summary.json: never settled
    threshold_m: float
    error_at_4s_m: float
    error_at_5s_m: float
    max_error_after_settling_m: float
    final_error_m: float
    integrated_error_m_s: float


class TriggerSettings(TypedDict):
    """The scenario's [trigger] table as run."""
    mode: str
    delta1: float
    delta2: float
    eps: float
    mu: float
    fixed_delta: float
    period_s: float
    max_silence_s: float
    baseline_period_s: float


class TraceInfo(TypedDict):
    file: str
    every_s: float
    rows: int


class SplitInfo(TypedDict):
    sensor_bus: str


class Summary(TypedDict):
    """summary.json. summarize() writes the required keys; fmu_setm.api.run adds
    realtime_speed, trace and figures, fmu_setm.api.rig realtime_speed and split.
    (This module does without `from __future__ import annotations`: Python 3.11's
    TypedDict sees NotRequired only in evaluated annotations.)"""
    scenario: str
    duration_s: float
    step_s: float
    trigger: TriggerSettings
    periodic_updates: int         # of the 1 kHz periodic baseline
    baseline_period_s: float      # [trigger] baseline_period_s: the cheapest periodic rate on this bus
    baseline_updates: int         # of the periodic rule at baseline_period_s
    vehicles: list[VehicleSummary]
    bus: BusSummary
    constraints: ConstraintSummary
    formation: FormationSummary
    comfort_accel_mps2: list[float]
    realtime_speed: NotRequired[float | None]
    trace: NotRequired[TraceInfo]
    figures: NotRequired[list[str]]
    split: NotRequired[SplitInfo]


# ---- figures of merit -----------------------------------------------------------------------


def periodic_updates(sc: Scenario) -> int:
    """Updates of the 1 kHz periodic baseline over the scenario (50,000 in the paper)."""
    return int(round(sc.duration_s * PERIODIC_RATE_HZ))


def baseline_updates(sc: Scenario) -> int:
    """Updates of the periodic rule at [trigger] baseline_period_s over the scenario
    (duration / period; at least 1)."""
    return max(int(round(sc.duration_s / sc.trigger.baseline_period_s)), 1)


def leader_index(sc: Scenario) -> int:
    return sc.formation.pinned[0] - 1


def formation_errors_m(r: RunResult) -> np.ndarray:
    """(n+1, N): each vehicle's distance from its slot relative to the leader; for the
    leader itself, its distance from its slot on the reference."""
    sc = r.scenario
    off = np.array([v.offset_m for v in sc.vehicles])
    p = r.signals("x_m", "y_m")
    lead = leader_index(sc)
    rel = (p - p[:, lead:lead + 1, :]) - (off - off[lead])
    err = np.linalg.norm(rel, axis=2)
    p_ref = r.reference.position_m
    err[:, lead] = np.hypot(p[:, lead, 0] - off[lead, 0] - p_ref, p[:, lead, 1] - off[lead, 1])
    return err


def settling_time_s(t_s: np.ndarray, err: np.ndarray, threshold_m: float = SETTLING_THRESHOLD_M) -> float:
    """The first time after which err stays below threshold_m to the end."""
    above = np.nonzero(~(err < threshold_m))[0]
    if len(above) == 0:
        return float(t_s[0])
    if above[-1] == len(t_s) - 1:
        return math.inf
    return float(t_s[above[-1] + 1])


def edge_distances_m(r: RunResult) -> tuple[list[tuple[int, int]], np.ndarray]:
    edges = [tuple(e) for e in r.scenario.formation.edges]
    p = r.signals("x_m", "y_m")
    d = np.stack([np.linalg.norm(p[:, a - 1] - p[:, b - 1], axis=1) for a, b in edges], axis=1)
    return edges, d


def violation_mask(r: RunResult) -> np.ndarray:
    """True at every sample where any speed or spacing bound is broken (or a NaN)."""
    c = r.scenario.constraints
    vx, vy = r.signal("vx_mps"), r.signal("vy_mps")
    inside = (vx > c.vx_mps[0]) & (vx < c.vx_mps[1]) & (vy > c.vy_mps[0]) & (vy < c.vy_mps[1])
    _, d = edge_distances_m(r)
    d_inside = (d > c.spacing_m[0]) & (d < c.spacing_m[1])
    finite = np.isfinite(r.plant).all(axis=(1, 2))
    return ~(inside.all(axis=1) & d_inside.all(axis=1) & finite)


def frame_times(r: RunResult) -> dict[int, np.ndarray]:
    by_id: dict[int, list[float]] = {}
    for t, fid, _ in r.frames:
        by_id.setdefault(fid, []).append(t)
    return {k: np.array(v) for k, v in by_id.items()}


def _spread(values) -> Spread | None:
    if len(values) == 0:
        return None
    v = np.asarray(values)
    return {"min": float(v.min()), "mean": float(v.mean()), "p99": float(np.percentile(v, 99)),
            "max": float(v.max()), "n": int(len(v))}


def bus_statistics(r: RunResult) -> BusStatistics:
    """Load, latency, drops. Load counts the exact bits of every frame on the bus (stuff
    bits and interframe space included) at the bus's bitrate; on a bus without timing
    (python-can's virtual) it is the load this traffic would put on a bus at
    [bus].bitrate_bps, and latency is not modelled."""
    sc = r.scenario
    sim = r.sim_stats
    bitrate = sim["bitrate_bps"] if sim else sc.bus.bitrate_bps
    frames = r.frames
    if sim:
        # candump stamps a frame when it is received: its end of frame; busload wants
        # the time it went on the wire
        tr_by_order = sim["transmissions"]
        if len(tr_by_order) != len(frames):
            raise RuntimeError(f"monitor saw {len(frames)} frames, the bus carried {len(tr_by_order)}")
        load = busload([(t.start_s, t.frame_id, d) for t, (_, _, d) in zip(tr_by_order, frames)], bitrate)
    else:
        load = busload([(t, fid, d) for t, fid, d in frames], bitrate)
    out = {
        "bitrate_bps": bitrate,
        "load_pct_mean": 100.0 * load["busy_s"] / sc.duration_s,
        "load_pct_peak_10ms": load["load_pct_peak_10ms"],
        "load_pct_peak_1s": load["load_pct_peak_1s"],
        "total_bits": load["total_bits"],
    }
    if not sim:
        return out | {"latency_s": None, "latency_by_id": {}, "drops": 0, "drops_by_id": {},
                      "pending_at_end": 0, "max_queue_depth": {}, "offered_load_pct": out["load_pct_mean"]}
    trs = sim["transmissions"]
    by_id: dict[int, list[float]] = {}
    for t in trs:
        by_id.setdefault(t.frame_id, []).append(t.delivered_s - t.queued_s)
    return out | {
        "latency_s": _spread([t.delivered_s - t.queued_s for t in trs]),
        "latency_by_id": {f"0x{fid:03X}": _spread(v) for fid, v in sorted(by_id.items())},
        "drops": int(sum(sim["drops"].values())),
        "drops_by_id": {f"0x{fid:03X}": n for fid, n in sorted(sim["drops_by_id"].items())},
        "pending_at_end": int(sim["pending_at_end"]),
        "max_queue_depth": sim["max_queue_depth"],
        # what the ECUs asked of the bus: carried, dropped at a full queue, or still queued
        "offered_load_pct": 100.0 * (load["total_bits"] + sim["dropped_bits"] + sim["pending_bits"])
        / bitrate / sc.duration_s,
    }


def periodic_rta(r: RunResult, latency_by_id: dict[str, Spread]) -> dict[str, RtaBound] | None:
    """For the periodic rule on the simulated bus: the worst-case response time of every
    message by Davis et al. (2007), beside the largest latency the simulation saw. Each
    vehicle's command and state are released together every period (no jitter: the
    master steps every ECU at the same instant, the critical instant of the analysis)."""
    sc = r.scenario
    if sc.trigger.mode != "periodic" or r.sim_stats is None:
        return None
    period = sc.trigger.period_s
    msgs = []
    for i in range(len(sc.vehicles)):
        msgs.append(RtaMessage(actuator_frame_id(i + 1), period, n_bytes=ACTUATOR_LENGTH_BYTES))
        msgs.append(RtaMessage(state_frame_id(i + 1), period, n_bytes=STATE_LENGTH_BYTES))
    analysis = analyse(msgs, r.sim_stats["bitrate_bps"])
    out = {}
    for fid, a in analysis.items():
        key = f"0x{fid:03X}"
        sim = latency_by_id.get(key)
        out[key] = {"bound_s": a.response_s, "simulated_max_s": sim["max"] if sim else None,
                    "utilisation_hep": a.utilisation, "analysis_applies": a.response_s is not None}
    return out


def summarize(r: RunResult) -> Summary:
    sc = r.scenario
    n_periodic = periodic_updates(sc)
    n_baseline = baseline_updates(sc)
    times = frame_times(r)
    err = formation_errors_m(r)
    edges, dist = edge_distances_m(r)
    c = sc.constraints
    vx_all, vy_all = r.signal("vx_mps"), r.signal("vy_mps")
    ax_all, ay_all = r.signal("ax_mps2"), r.signal("ay_mps2")
    w_norm = r.signal("w_norm") if "w_norm" in r.variables(r.components()[0]) else None
    vehicles: list[VehicleSummary] = []
    for i, v in enumerate(sc.vehicles):
        act = times.get(actuator_frame_id(i + 1), np.array([]))
        state = times.get(state_frame_id(i + 1), np.array([]))
        gaps = np.diff(act)
        my_edges = [k for k, (a, b) in enumerate(edges) if i + 1 in (a, b)]
        vx, vy = vx_all[:, i], vy_all[:, i]
        ax, ay = ax_all[:, i], ay_all[:, i]
        vehicles.append({
            "name": v.name,
            "control_updates": int(len(act)),
            "state_broadcasts": int(len(state)),
            "frames_sent": int(len(act) + len(state)),
            "reduction_pct": round(100.0 * (1.0 - len(act) / n_periodic), 2),
            "reduction_vs_baseline_pct": round(100.0 * (1.0 - len(act) / n_baseline), 2),
            "settling_time_s": settling_time_s(r.t_s, err[:, i]),
            "final_error_m": float(err[-1, i]),
            "min_spacing_m": float(dist[:, my_edges].min()) if my_edges else None,
            "vx_margin_low_mps": float((vx - c.vx_mps[0]).min()),
            "vx_margin_high_mps": float((c.vx_mps[1] - vx).min()),
            "vy_margin_low_mps": float((vy - c.vy_mps[0]).min()),
            "vy_margin_high_mps": float((c.vy_mps[1] - vy).min()),
            "min_inter_event_s": float(gaps.min()) if len(gaps) else None,
            "mean_inter_event_s": float(gaps.mean()) if len(gaps) else None,
            "max_inter_event_s": float(gaps.max()) if len(gaps) else None,
            "peak_accel_mps2": float(np.hypot(ax, ay).max()),
            "peak_traction_mps2": float(ax.max()),
            "peak_braking_mps2": float(ax.min()),
            "neighbour_frames": r.receiver_stats[i],
            "max_weight_norm": float(w_norm[:, i].max()) if w_norm is not None else None,
            "safety_filter_events": r.ecu_stats[i].safety_filter_events if r.ecu_stats else None,
        })
    formation_err = err[:, [k for k in range(len(sc.vehicles)) if k != leader_index(sc)]].max(axis=1) \
        if len(sc.vehicles) > 1 else err[:, 0]
    ts = settling_time_s(r.t_s, formation_err)
    after = formation_err[r.t_s >= ts] if math.isfinite(ts) else formation_err[-1:]
    viol = violation_mask(r)
    at = lambda t: float(formation_err[min(int(round(t / sc.step_s)), len(formation_err) - 1)])
    cfg = r.bus_config
    time_base = "simulation" if cfg.get("interface") in SIMULATED_INTERFACES else "kernel"
    bus_stats = bus_statistics(r)
    bus_stats["rta"] = periodic_rta(r, bus_stats["latency_by_id"])
    return {
        "scenario": sc.name,
        "duration_s": sc.duration_s,
        "step_s": sc.step_s,
        "trigger": dict(vars(sc.trigger)),
        "periodic_updates": n_periodic,
        "baseline_period_s": sc.trigger.baseline_period_s,
        "baseline_updates": n_baseline,
        "vehicles": vehicles,
        "bus": {
            "frames": int(r.bus_frames),
            "log": r.log_path.name if r.log_path else None,
            "dbc": str(DBC_PATH),
            "interface": cfg.get("interface"),
            "channel": str(cfg.get("channel")),
            "time_base": time_base,
            "log_epoch_s": cfg.get("log_epoch_s") if time_base == "simulation" else None,
            "frames_by_id": {f"0x{fid:03X}": int(len(t)) for fid, t in sorted(times.items())},
            "gateway": r.gateway_stats,
            "neighbour_silences": [{"t_s": t, "vehicle": a, "neighbour": b} for t, a, b in r.neighbour_silences],
        } | bus_stats,
        "constraints": {
            "violations": int(viol.sum()),
            "min_spacing_m": float(dist.min()) if dist.size else None,
            "max_spacing_m": float(dist.max()) if dist.size else None,
            "spacing_bounds_m": list(c.spacing_m),
            "speed_bounds_mps": {"vx": list(c.vx_mps), "vy": list(c.vy_mps)},
            "nan": bool(not np.isfinite(r.plant).all()),
        },
        "formation": {
            "settling_time_s": ts,
            "threshold_m": SETTLING_THRESHOLD_M,
            "error_at_4s_m": at(4.0),
            "error_at_5s_m": at(5.0),
            "max_error_after_settling_m": float(after.max()),
            "final_error_m": float(formation_err[-1]),
            "integrated_error_m_s": float(np.trapezoid(formation_err, r.t_s)),
        },
        "comfort_accel_mps2": list(COMFORT_ACCEL_MPS2),
    }
