"""Figures of merit of a run, computed from the plant outputs and from the frames that
crossed the bus (never from counters inside the controllers)."""

import math
from typing import NotRequired, TypedDict

import numpy as np

from fmu_setm.can_bus.busload import Frame, busload, id_key
from fmu_setm.can_bus.dbc import (ACTUATOR_LENGTH_BYTES, DBC_PATH, STATE_LENGTH_BYTES, actuator_frame_id,
                         state_frame_id)
from fmu_setm.can_bus.rta import Message as RtaMessage
from fmu_setm.can_bus.rta import analyse

from fmu_setm.can_bus.bus import SIMULATED_INTERFACES
from fmu_setm.can_bus.interfaces.simbus import IFS_BITS
from fmu_setm.can_bus.timing import fd_frame_bits, frame_bits

from ..faults import ATTACKER_NODE, FaultPlan
from ..nodes.security import alarms_note, keys_note
from ..scenario import Scenario
from .bus_metrics import data_frame_flags, frame_formats, own_frame_indices, vehicle_bus_metrics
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
    # AUTOSAR E2E's classification (can_bus.e2e) and the receivers of can_bus.protection
    ok_some_lost: int
    repeated: int
    wrong_sequence: int
    resyncs: int
    timeouts: int
    by_kind: dict[str, int]       # frames ignored by kind (can_bus.frames: fd, extended, ...)
    auth_failures: int            # secoc: bad MAC
    replays: int                  # secoc: stale freshness
    stale: int                    # secoc, time-based freshness: of the replays, genuine frames older than the window
    no_key: int                   # secoc: a sender without a key
    ignored_distrusted: int       # the gateway: commands of a vehicle an alarm made it distrust


class VehicleSummary(TypedDict):
    name: str
    control_updates: int          # actuator frames on the bus
    state_broadcasts: int         # state frames on the bus
    frames_sent: int
    # what a bus engineer counts of the frames (fmu_setm.results.bus_metrics says how)
    heartbeats: int               # state frames >= max_silence_s after the previous one
    drift_states: int             # the other state frames: state_broadcasts - heartbeats
    bits_on_wire: int             # own frames' exact bits (stuff bits, IFS included)
    updates_per_s_after_settling: float | None   # from the formation's settling on; None: never
    updates_per_s_after_3s: float | None         # from t = 3 s on; None: a run of <= 3 s
    back_to_back: int             # pairs of commands one step apart
    echo_share: float | None      # events within 1 ms after a neighbour's state arrived; None: no event
    echo_chance: float            # steps within 1 ms after a neighbour's state arrived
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
    # offered: every frame's bus time in the window its timestamp falls in, as can-utils'
    # canbusload counts it (above 100 % when frames come faster than the wire carries)
    load_pct_peak_10ms: float
    load_pct_peak_1s: float
    # carried: each frame on the wire from its timestamp or the end of the one before,
    # split over the windows it spans; at most 100 % (can_bus.busload)
    carried_pct_peak_10ms: float
    carried_pct_peak_1s: float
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
    # RMS of the same error over t >= settling_time_s; None (null): never settled
    rms_error_after_settling_m: float | None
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
    accel_tol_mps2: float         # the dynamic rule
    dyn_sigma: float
    dyn_lambda_per_s: float
    dyn_theta: float
    min_inter_event_s: float
    states: str                   # "on-drift" | "with-events"
    state_drift_m: float
    estimate_blend_s: float
    max_silence_s: float
    baseline_period_s: float


class TraceInfo(TypedDict):
    file: str
    every_s: float
    rows: int


class SplitInfo(TypedDict):
    sensor_bus: str


class Alarm(TypedDict):
    """One intrusion alarm (fmu_setm.nodes.ids): once per episode of (id, kind)."""
    t_s: float
    id: str                       # "0x082"
    kind: str                     # spoofing | flooding | replay | auth_failure
    node: str                     # who saw it: "ECU_2", "GW", "monitor"
    vehicle: int | None           # whose frame it is; None for an id of no vehicle


class FrameCost(TypedDict):
    """One kind of formation frame as carried, against the same frame unprotected."""
    frames: int                   # of this kind on the bus (the attacker's left out)
    bytes: float | None           # mean data length as carried [bytes]
    bits: float | None            # mean bits on the wire (stuff bits, IFS; FD: both phases)
    bits_plain: float | None      # the classic E2E frame of the DBC length, same leading bytes
    time_us: float | None         # mean bus time per frame [us]
    time_us_plain: float | None


class SecurityCost(TypedDict):
    bitrate_bps: int
    data_bitrate_bps: int         # CAN FD data phase (secoc)
    frames: dict[str, FrameCost]  # "ActuatorCmd", "VehicleState"
    load_pct: float               # the formation frames' share of the bus over the run [%]
    load_pct_plain: float         # the same frames unprotected [%]


class FaultsSummary(TypedDict):
    plan: list[str]               # fmu_setm.faults.FaultPlan.describe()
    lost_by_receiver: dict[str, int]
    corrupted: int
    attacker_sent: dict[str, int]     # "faults[i]" -> frames the attacker put on the bus
    attacker_refused: dict[str, int]  # ... that its full queue refused


class SafeStateChange(TypedDict):
    t_s: float
    vehicle: str
    entered: bool         # True: into the safe state; False: commands are back


class DegradedNeighbour(TypedDict):
    t_s: float
    ecu: str              # the ECU that stopped trusting a neighbour's frames
    neighbour: str
    why: str              # "silent" (no state frame for [bus].state_timeout_s) or an alarm


class SecuritySummary(TypedDict):
    """How the frames were protected, what was detected, what was rejected, what it
    cost. In a run without faults, protection or detector: the mode, no alarms, the E2E
    rejections, frames per sender."""
    mode: str                     # [security].mode: none | e2e | secoc
    # secoc with [security] derived_keys: the line saying what such keys protect against;
    # else None
    keys_note: str | None
    # none and e2e: alarm frames carry no MAC, so they only ever make a node distrust
    # (nodes.security.UNAUTHENTICATED_ALARMS_NOTE); secoc: None
    alarms_note: str | None
    alarms: list[Alarm]
    auth_failures: int            # frames the receivers rejected as not authentic (bad MAC)
    replays: int                  # frames rejected as replayed (stale freshness)
    # frames the receivers (gateway, ECUs) rejected, by why: crc, counter, auth_failure,
    # replay, no_key (only kinds that happened)
    rejected_by_kind: dict[str, int]
    # sender node -> {id: frames}: what each node put on the bus (on simbus; {} where the
    # bus does not say, a real bus)
    frames_by_sender: dict[str, dict[str, int]]
    # vehicle -> commands the gateway accepted and applied (forged ones included, if any
    # got through: compare with that ECU's control_updates)
    commands_applied: dict[str, int]
    # every change of an actuator's safe state (nodes.gateway): entered without a valid
    # command for [bus].command_timeout_s, left with the next accepted one
    safe_states: list[SafeStateChange]
    # neighbours the ECUs dropped to their own sensors (silent or distrusted), with when
    degraded: list[DegradedNeighbour]
    faults: FaultsSummary
    cost: SecurityCost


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
    security: SecuritySummary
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
    """11-bit id -> the times of its data frames: a 29-bit frame or a remote frame is
    nobody's command or state, even on a vehicle's id (frames_by_id lists them)."""
    data = data_frame_flags(r)
    by_id: dict[int, list[float]] = {}
    for k, (t, fid, _) in enumerate(r.frames):
        if data[k]:
            by_id.setdefault(fid, []).append(t)
    return {k: np.array(v) for k, v in by_id.items()}


def frames_by_id(r: RunResult) -> dict[str, int]:
    """Every frame on the bus by id as candump writes it (0x082, 0x1FFFFFFF for a 29-bit
    one), a remote frame under its id and " remote"."""
    formats = frame_formats(r)
    out: dict[tuple, int] = {}
    for k, (_, fid, _) in enumerate(r.frames):
        f = formats[k] if formats is not None else None
        key = (bool(f and f.extended), fid, bool(f and f.rtr))
        out[key] = out.get(key, 0) + 1
    return {f"0x{id_key(fid, ext)}" + (" remote" if rtr else ""): n for (ext, fid, rtr), n in sorted(out.items())}


def _senders(r: RunResult) -> list[str] | None:
    """The sender of each frame of r.frames, where the bus says (simbus), else None."""
    sim = r.sim_stats
    if not sim or len(sim["transmissions"]) != len(r.frames):
        return None
    return [tr.sender for tr in sim["transmissions"]]


def own_frame_times(r: RunResult, senders: list[str] | None) -> dict[int, np.ndarray]:
    """id -> the times of the ActuatorCmd_n and VehicleState_n frames vehicle n's own
    ECU sent. On a bus that names senders a frame with the id from anyone else (an
    attacker) is not the vehicle's (a runtime that names its ECU nodes otherwise: only
    the attacker's frames are left out); elsewhere every frame of the id counts (the bus
    cannot tell)."""
    if senders is None:
        return frame_times(r)
    return {fid: np.array([r.frames[k][0] for k in ks]) for fid, ks in own_frame_indices(r, senders).items()}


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
        # each transmission knows its own format (29-bit, remote, FD with its data phase)
        load = busload([t.frame() for t in tr_by_order], bitrate, fd_bitrate_bps=sim.get("data_bitrate_bps"))
    else:
        # each frame in the format the monitor read (29-bit, remote, FD); without them a
        # frame longer than 8 bytes is CAN FD (the secured layout), with bit rate switch
        formats = frame_formats(r)
        load = busload(formats or [Frame(t, fid, d, fd=len(d) > 8, brs=len(d) > 8) for t, fid, d in frames], bitrate,
                       fd_bitrate_bps=sc.bus.data_bitrate_bps)
    out = {
        "bitrate_bps": bitrate,
        "load_pct_mean": 100.0 * load["busy_s"] / sc.duration_s,
        "load_pct_peak_10ms": load["load_pct_peak_10ms"],
        "load_pct_peak_1s": load["load_pct_peak_1s"],
        "carried_pct_peak_10ms": load["carried_pct_peak_10ms"],
        "carried_pct_peak_1s": load["carried_pct_peak_1s"],
        "total_bits": load["total_bits"],
    }
    if not sim:
        return out | {"latency_s": None, "latency_by_id": {}, "drops": 0, "drops_by_id": {},
                      "pending_at_end": 0, "max_queue_depth": {}, "offered_load_pct": out["load_pct_mean"]}
    trs = sim["transmissions"]
    by_id: dict[str, list[float]] = {}
    for t in trs:
        # an 11-bit and a 29-bit frame of the same number are different ids
        by_id.setdefault("0x" + id_key(t.frame_id, t.extended), []).append(t.delivered_s - t.queued_s)
    return out | {
        "latency_s": _spread([t.delivered_s - t.queued_s for t in trs]),
        "latency_by_id": {key: _spread(v) for key, v in sorted(by_id.items())},
        "drops": int(sum(sim["drops"].values())),
        "drops_by_id": {(fid if isinstance(fid, str) else f"0x{fid:03X}"): n
                        for fid, n in sorted(sim["drops_by_id"].items(), key=lambda kv: str(kv[0]))},
        "pending_at_end": int(sim["pending_at_end"]),
        "max_queue_depth": sim["max_queue_depth"],
        # what the ECUs asked of the bus: carried, dropped at a full queue, or still queued
        # in bus time, not bits: an FD frame's data phase runs at the data bitrate
        "offered_load_pct": 100.0 * (load["busy_s"] + sim["dropped_s"] + sim["pending_s"]) / sc.duration_s,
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
    senders = _senders(r)
    # what each vehicle's own ECU sent: forged frames with its ids are not its updates
    own_times = own_frame_times(r, senders)
    formation_err = err[:, [k for k in range(len(sc.vehicles)) if k != leader_index(sc)]].max(axis=1) \
        if len(sc.vehicles) > 1 else err[:, 0]
    ts = settling_time_s(r.t_s, formation_err)
    counted = vehicle_bus_metrics(r, senders, ts)
    vehicles: list[VehicleSummary] = []
    for i, v in enumerate(sc.vehicles):
        act = own_times.get(actuator_frame_id(i + 1), np.array([]))
        state = own_times.get(state_frame_id(i + 1), np.array([]))
        gaps = np.diff(act)
        my_edges = [k for k, (a, b) in enumerate(edges) if i + 1 in (a, b)]
        vx, vy = vx_all[:, i], vy_all[:, i]
        ax, ay = ax_all[:, i], ay_all[:, i]
        vehicles.append({
            "name": v.name,
            "control_updates": int(len(act)),
            "state_broadcasts": int(len(state)),
            "frames_sent": int(len(act) + len(state)),
            **counted[i],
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
    after = formation_err[r.t_s >= ts] if math.isfinite(ts) else formation_err[-1:]
    rms_after = float(np.sqrt(np.mean(np.square(after)))) if math.isfinite(ts) and len(after) else None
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
            "frames_by_id": frames_by_id(r),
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
            "rms_error_after_settling_m": rms_after,
            "final_error_m": float(formation_err[-1]),
            "integrated_error_m_s": float(np.trapezoid(formation_err, r.t_s)),
        },
        "comfort_accel_mps2": list(COMFORT_ACCEL_MPS2),
        "security": security_summary(r, senders),
    }


# ---- security -------------------------------------------------------------------------------

# rejection kinds of summary.json's security.rejected_by_kind: receiver stats key -> kind
_REJECTIONS = (("drops_crc", "crc"), ("drops_counter", "counter"), ("auth_failures", "auth_failure"),
               ("replays", "replay"), ("no_key", "no_key"))


def _receiver_stats(r: RunResult) -> list[dict]:
    """Every receiver's stats: the protection receivers where the run names them, else
    the gateway's and the ECUs' (the same stats, E2E or protection)."""
    if r.protection_stats:
        return [st for st in r.protection_stats.values() if isinstance(st, dict)]
    return [st for st in [r.gateway_stats, *r.receiver_stats] if isinstance(st, dict)]


def _sum_stat(stats: list[dict], key: str) -> int:
    return int(sum(int(st.get(key, 0) or 0) for st in stats))


def _rejected_by_kind(stats: list[dict]) -> dict[str, int]:
    out = {kind: _sum_stat(stats, key) for key, kind in _REJECTIONS}
    return {kind: n for kind, n in out.items() if n}


def frames_by_sender(r: RunResult, senders: list[str] | None) -> dict[str, dict[str, int]]:
    if r.frames_by_sender is not None:
        return {str(k): dict(v) for k, v in r.frames_by_sender.items()}
    if senders is None:
        return {}
    out: dict[str, dict[int, int]] = {}
    for (_, fid, _), s in zip(r.frames, senders):
        per = out.setdefault(s, {})
        per[fid] = per.get(fid, 0) + 1
    return {s: {f"0x{fid:03X}": n for fid, n in sorted(per.items())} for s, per in sorted(out.items())}


def security_cost(r: RunResult, senders: list[str] | None) -> SecurityCost:
    """Bits and bus time of every ActuatorCmd and VehicleState frame as carried, against
    the classic E2E frame of the DBC length with the same leading bytes (the secured PDU
    of SecOC begins with the authentic one; where the layout differs it is an estimate).
    On simbus the bus time is the transmission's own; elsewhere a frame longer than 8
    bytes, or any frame under secoc, counts as CAN FD with bit rate switch."""
    sc = r.scenario
    sim = r.sim_stats
    bitrate = sim["bitrate_bps"] if sim else sc.bus.bitrate_bps
    data_bitrate = sc.bus.data_bitrate_bps
    fd = (r.security_mode or sc.security.mode) == "secoc"
    n_veh = len(sc.vehicles)
    kinds = {actuator_frame_id(i + 1): ("ActuatorCmd", ACTUATOR_LENGTH_BYTES) for i in range(n_veh)}
    kinds |= {state_frame_id(i + 1): ("VehicleState", STATE_LENGTH_BYTES) for i in range(n_veh)}
    acc = {name: [0, 0, 0, 0, 0.0, 0.0] for name in ("ActuatorCmd", "VehicleState")}   # n, bytes, bits, plain, s, plain s
    trs = sim["transmissions"] if sim and len(sim["transmissions"]) == len(r.frames) else None
    for k, (_, fid, data) in enumerate(r.frames):
        kind = kinds.get(fid)
        if kind is None or (senders is not None and senders[k] == ATTACKER_NODE):
            continue
        name, plain_len = kind
        if trs is not None:
            tr = trs[k]
            bits, time_s = tr.bits, tr.delivered_s - tr.start_s + IFS_BITS / bitrate
        elif fd or len(data) > 8:
            arb, phase, time_s = fd_frame_bits(fid, data, nominal_bitrate_bps=bitrate, data_bitrate_bps=data_bitrate)
            bits = arb + phase
        else:
            bits = frame_bits(fid, data)
            time_s = bits / bitrate
        plain_bits = frame_bits(fid, bytes(data[:plain_len]))
        a = acc[name]
        a[0] += 1
        a[1] += len(data)
        a[2] += bits
        a[3] += plain_bits
        a[4] += time_s
        a[5] += plain_bits / bitrate
    frames: dict[str, FrameCost] = {}
    for name, (n, nbytes, bits, plain, t, tp) in acc.items():
        mean = (lambda x: x / n) if n else (lambda x: None)
        frames[name] = {"frames": n, "bytes": mean(nbytes), "bits": mean(bits), "bits_plain": mean(plain),
                        "time_us": None if not n else 1e6 * t / n, "time_us_plain": None if not n else 1e6 * tp / n}
    duration = sc.duration_s
    return {"bitrate_bps": int(bitrate), "data_bitrate_bps": int(data_bitrate), "frames": frames,
            "load_pct": 100.0 * sum(a[4] for a in acc.values()) / duration,
            "load_pct_plain": 100.0 * sum(a[5] for a in acc.values()) / duration}


def security_summary(r: RunResult, senders: list[str] | None = None) -> SecuritySummary:
    sc = r.scenario
    fs = r.fault_stats or {}
    plan = fs.get("plan")
    if plan is None:
        plan = FaultPlan.from_scenario(sc).describe() if sc.faults else []
    attacker = fs.get("attacker") or {}
    applied = r.applied.sum(axis=0) if r.applied is not None else None
    rx = _receiver_stats(r)
    return {
        "mode": r.security_mode or sc.security.mode,
        "keys_note": keys_note(sc),
        "alarms_note": alarms_note(sc),
        "alarms": [{"t_s": float(a["t_s"]), "id": str(a["id"]), "kind": str(a["kind"]), "node": str(a["node"]),
                    "vehicle": None if a.get("vehicle") is None else int(a["vehicle"])} for a in r.alarms],
        "auth_failures": _sum_stat(rx, "auth_failures"),
        "replays": _sum_stat(rx, "replays"),
        "rejected_by_kind": _rejected_by_kind(rx),
        "frames_by_sender": frames_by_sender(r, senders),
        "commands_applied": {v.name: int(applied[i]) for i, v in enumerate(sc.vehicles)} if applied is not None else {},
        "faults": {"plan": list(plan), "lost_by_receiver": dict(fs.get("lost_by_receiver", {})),
                   "corrupted": int(fs.get("corrupted", 0)),
                   "attacker_sent": dict(attacker.get("sent", {})),
                   "attacker_refused": dict(attacker.get("refused", {}))},
        "cost": security_cost(r, senders),
        "safe_states": [{"t_s": float(t), "vehicle": sc.vehicles[i].name, "entered": bool(entered)}
                        for t, i, entered in r.safe_states],
        "degraded": sorted(({"t_s": float(t), "ecu": sc.vehicles[v - 1].name, "neighbour": sc.vehicles[j - 1].name,
                             "why": why} for t, v, j, why in r.degraded), key=lambda d: d["t_s"]),
    }
