"""What a bus engineer counts of each vehicle: from the frames that crossed the bus (the
monitor's record, RunResult.frames) and, for the instants the ECUs fired, the run's
firing record (RunResult.fired); never from counters inside the ECUs.

Per vehicle (summary.json's vehicles[i], VehicleSummary):

  heartbeats        state frames that came at least max_silence_s - step_s / 2 after the
                    vehicle's previous state frame (the run's start, t = 0, for the first:
                    the start-up exchange). An ECU sends a heartbeat only after
                    max_silence_s without a state frame, and the frames are stamped when
                    they are delivered, so half a step of slack absorbs the queueing; a
                    drift state that happens to come as late counts as a heartbeat (the
                    bus cannot tell them apart). max_silence_s = 0: none.
  drift_states      the other state frames: state_broadcasts - heartbeats ([trigger] states =
                    "on-drift": those the drifting prediction sent; "with-events": those that
                    went out with a command)
  bits_on_wire      the exact length on the wire of the vehicle's own frames (commands and
                    states), summed: stuff bits and the 3-bit interframe space included,
                    as bus_statistics counts the load (on simbus each transmission's own
                    bits, its format as carried; elsewhere can_bus.timing's frame_bits, or
                    fd_frame_bits with both phases for a frame longer than 8 bytes)
  updates_per_s_after_settling
                    control updates (actuator frames) stamped at or after the formation's
                    settling time, over the time from then to the end [1/s]; None when the
                    formation never settles (or settles at the very end)
  updates_per_s_after_3s
                    the same from t = 3 s on; None for a run of 3 s or less
  back_to_back      pairs of consecutive commands one step apart: events on consecutive
                    steps of the firing record; where there is none (the split rig),
                    consecutive actuator frames less than 1.5 steps apart (send times)
  echo_share        the share of the vehicle's events (firing record; else its actuator
                    frames' send times on the step grid) that lie within ECHO_WINDOW_S
                    (1 ms) after a neighbour's state frame arrived (its stamp in the
                    monitor's record; neighbours: scenario.neighbours_of); None without events
  echo_chance       the share of all the run's steps that lie in such a window: what
                    echo_share would be if the events ignored the arrivals
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from fmu_setm.can_bus.busload import frame_cost
from fmu_setm.can_bus.dbc import actuator_frame_id, ecu_node, state_frame_id
from fmu_setm.can_bus.timing import fd_frame_bits, frame_bits

from ..faults import ATTACKER_NODE
from ..scenario import neighbours_of

# a step lies in the window of an arrival at a when 0 <= t_k - a <= ECHO_WINDOW_S: on the
# 1 ms grid the first step after the arrival (and the arrival's own step when the frame
# is stamped on the grid, as on a bus that delivers at once)
ECHO_WINDOW_S = 0.001
# the time after which updates_per_s_after_3s counts [s]
LATE_FROM_S = 3.0
# tolerance on the step grid [s]: stamps are sums of steps, not exact multiples
_GRID_TOL_S = 1e-9


def frame_formats(r) -> list | None:
    """Each frame's format as the monitor read it (can_bus.busload.Frame: extended, rtr,
    fd ...), aligned with r.frames; None where the run did not record them."""
    formats = getattr(r, "frame_formats", None)
    return formats if formats is not None and len(formats) == len(r.frames) else None


def data_frame_flags(r) -> list[bool]:
    """Per frame of r.frames: an 11-bit data frame, what a vehicle's command or state can
    be; a 29-bit or a remote frame is nobody's, even on a vehicle's id (all True where
    the formats were not recorded)."""
    formats = frame_formats(r)
    if formats is None:
        return [True] * len(r.frames)
    return [not (f.extended or f.rtr) for f in formats]


def own_frame_indices(r, senders: Sequence[str] | None) -> dict[int, list[int]]:
    """id -> the indices in r.frames of the ActuatorCmd_n and VehicleState_n frames that
    vehicle n's own ECU sent (see summary.own_frame_times); every data frame of the id
    where the bus names no senders."""
    data = data_frame_flags(r)
    if senders is None:
        out: dict[int, list[int]] = {}
        for k, (_, fid, _) in enumerate(r.frames):
            if data[k]:
                out.setdefault(fid, []).append(k)
        return out
    owner = {}
    for i in range(len(r.scenario.vehicles)):
        owner[actuator_frame_id(i + 1)] = owner[state_frame_id(i + 1)] = ecu_node(i + 1)
    present = set(senders)
    out = {}
    for k, ((_, fid, _), sender) in enumerate(zip(r.frames, senders)):
        own = owner.get(fid)
        if own is not None and data[k] and (sender == own or (own not in present and sender != ATTACKER_NODE)):
            out.setdefault(fid, []).append(k)
    return out


def _transmissions(r):
    sim = r.sim_stats
    if sim and len(sim["transmissions"]) == len(r.frames):
        return sim["transmissions"]
    return None


def wire_bits(r) -> list[int]:
    """The bits on the wire of every frame of r.frames, stuff bits and interframe space
    included: on simbus each transmission's own; elsewhere a frame of at most 8 bytes is
    a classic frame (can_bus.timing.frame_bits), a longer one CAN FD with bit rate
    switch (fd_frame_bits, arbitration and data phase), as bus_statistics takes them."""
    trs = _transmissions(r)
    if trs is not None:
        return [int(tr.bits) for tr in trs]
    sc = r.scenario
    formats = frame_formats(r)
    if formats is not None:
        # each frame in its own format (a 29-bit id or a remote frame a real bus carried)
        return [int(frame_cost(f, sc.bus.bitrate_bps, sc.bus.data_bitrate_bps)[0]) for f in formats]
    out = []
    for _, fid, data in r.frames:
        if len(data) > 8:
            arb, phase, _ = fd_frame_bits(fid, data, nominal_bitrate_bps=sc.bus.bitrate_bps,
                                          data_bitrate_bps=sc.bus.data_bitrate_bps)
            out.append(int(arb + phase))
        else:
            out.append(int(frame_bits(fid, data)))
    return out


def send_times(r) -> np.ndarray:
    """When each frame of r.frames was sent: on simbus its transmission's queueing time
    (the ECU's step), elsewhere its stamp (a bus that delivers at once stamps the send)."""
    trs = _transmissions(r)
    if trs is not None:
        return np.array([tr.queued_s for tr in trs], dtype=float)
    return np.array([t for t, _, _ in r.frames], dtype=float)


def heartbeat_mask(state_times_s, max_silence_s: float, step_s: float, start_s: float = 0.0) -> np.ndarray:
    """True for each state frame (times in order) that came at least max_silence_s -
    step_s / 2 after the one before it (start_s before the first); all False when
    max_silence_s is 0 (no heartbeat)."""
    t = np.asarray(state_times_s, dtype=float)
    if not max_silence_s or len(t) == 0:
        return np.zeros(len(t), dtype=bool)
    prev = np.concatenate(([start_s], t[:-1]))
    return (t - prev) >= max_silence_s - step_s / 2.0


def back_to_back(step_s: float, fired=None, act_send_times_s=None) -> int:
    """Pairs of consecutive commands one step apart: from a vehicle's firing record
    (fired, one entry per step, nonzero where it fired) when given, else from its
    actuator frames' send times (gaps < 1.5 steps)."""
    if fired is not None:
        f = np.asarray(fired) != 0
        return int(np.count_nonzero(f[1:] & f[:-1]))
    t = np.sort(np.asarray(act_send_times_s if act_send_times_s is not None else [], dtype=float))
    return int(np.count_nonzero(np.diff(t) < 1.5 * step_s))


def arrival_window(t_s, arrivals_s, window_s: float = ECHO_WINDOW_S) -> np.ndarray:
    """(len(t_s),) bool: True at each sample t_k with 0 <= t_k - a <= window_s for some
    arrival a (non-finite stamps ignored)."""
    t = np.asarray(t_s, dtype=float)
    a = np.asarray(arrivals_s, dtype=float)
    a = a[np.isfinite(a)]
    if len(a) == 0 or len(t) == 0:
        return np.zeros(len(t), dtype=bool)
    lo = np.searchsorted(t, a - _GRID_TOL_S, side="left")
    hi = np.searchsorted(t, a + window_s + _GRID_TOL_S, side="right")
    diff = np.zeros(len(t) + 1, dtype=np.int64)
    np.add.at(diff, lo, 1)
    np.add.at(diff, hi, -1)
    return np.cumsum(diff[:-1]) > 0


def echo(event_steps, window) -> tuple[float | None, float]:
    """(echo_share, echo_chance): the share of the events (step indices) inside the
    window mask, and the share of all steps inside it."""
    w = np.asarray(window, dtype=bool)
    chance = float(w.mean()) if len(w) else 0.0
    ev = np.asarray(event_steps, dtype=np.int64)
    ev = ev[(ev >= 0) & (ev < len(w))]
    if len(ev) == 0:
        return None, chance
    return float(w[ev].mean()), chance


def rate_after(times_s, from_s: float, duration_s: float) -> float | None:
    """Frames stamped at or after from_s per second of the rest of the run; None when
    from_s is not finite or leaves no time."""
    if from_s is None or not math.isfinite(from_s) or not duration_s - from_s > 0:
        return None
    t = np.asarray(times_s, dtype=float)
    return float(np.count_nonzero(t >= from_s - _GRID_TOL_S)) / (duration_s - from_s)


def vehicle_bus_metrics(r, senders: Sequence[str] | None, settling_s: float) -> list[dict]:
    """The numbers of the module docstring, one dict per vehicle, in the scenario's
    order. settling_s: the formation's settling time (inf: never settled)."""
    sc = r.scenario
    step = sc.step_s
    idx = own_frame_indices(r, senders)
    bits = wire_bits(r)
    sent = send_times(r)
    stamps = np.array([t for t, _, _ in r.frames], dtype=float)
    # every frame of a state id as it arrived, whoever sent it: what a receiver saw
    arrivals: dict[int, list[float]] = {}
    state_ids = {state_frame_id(j + 1) for j in range(len(sc.vehicles))}
    for t, fid, _ in r.frames:
        if fid in state_ids:
            arrivals.setdefault(fid, []).append(t)
    t_s = np.asarray(r.t_s, dtype=float)
    out = []
    for i in range(len(sc.vehicles)):
        act = idx.get(actuator_frame_id(i + 1), [])
        state = idx.get(state_frame_id(i + 1), [])
        act_t = stamps[act] if act else np.array([])
        state_t = np.sort(stamps[state]) if state else np.array([])
        beats = int(heartbeat_mask(state_t, sc.trigger.max_silence_s, step).sum())
        fired = r.fired[:, i] if r.fired is not None else None
        if fired is not None:
            events = np.nonzero(fired)[0]
        else:
            events = np.unique(np.rint((sent[act] if act else np.array([])) / step).astype(np.int64))
        near = [a for j in neighbours_of(sc, i) for a in arrivals.get(state_frame_id(j + 1), [])]
        share, chance = echo(events, arrival_window(t_s, np.sort(np.array(near, dtype=float))))
        out.append({
            "heartbeats": beats,
            "drift_states": int(len(state) - beats),
            "bits_on_wire": int(sum(bits[k] for k in act) + sum(bits[k] for k in state)),
            "updates_per_s_after_settling": rate_after(act_t, settling_s, sc.duration_s),
            "updates_per_s_after_3s": rate_after(act_t, LATE_FROM_S, sc.duration_s),
            "back_to_back": back_to_back(step, fired=fired, act_send_times_s=sent[act] if act else None),
            "echo_share": share,
            "echo_chance": chance,
        })
    return out
