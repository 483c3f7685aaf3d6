"""One vehicle's ECU: sensors in, event-triggered frames out.

The ECU reads its own plant's outputs as sensors, learns about its neighbours only from
state frames it has received (extrapolated between frames, gap 6), and commands its
actuator only by frames. On each event it sends two frames: the actuator command and its
own state broadcast, so neighbours hear about it exactly when its control changes.

A neighbour whose last state frame is older than state_timeout_s is reported once and
dropped from the law (its weight a_ij set to 0: the remaining graph carries the
formation) until its next frame arrives, when its weight comes back. This is the one
rule for every runtime: in-process, split, and inside the ECU FMU.

Degraded mode: a neighbour that is silent, or distrusted (distrust(j, ...), called by
an intrusion detector for a spoofed or babbling vehicle, until trust(j, ...)), is
dropped from the formation term the same way, and where the law and the safety filter
need its position and velocity they come from this vehicle's own sensors of it (step's
`sensed`: a radar or lidar; in simulation the neighbour's true plant outputs). Without
a sensor reading the law keeps the last trusted estimate, extrapolated, and the safety
filter leaves the neighbour out once that estimate is older than state_timeout_s (a
guess is nothing to brake for). The frames of a distrusted neighbour are still checked
(the receiver keeps its counters) but never become its estimate. With no silent or
distrusted neighbour, sensing is not read: the nominal path is the event-triggered one.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import can

from fmu_setm.can_bus.codec import FrameCodec, unwrap_x
from fmu_setm.can_bus.e2e import TxCounter
from fmu_setm.can_bus.protection import Protection, make_protection
from fmu_setm.can_bus.dbc import actuator_frame_id, alarm_frame_id, state_frame_id

from ..control.law import Errors, VehicleLaw
from ..control.trigger import STATE_POLICIES, Trigger, approach_fires
from ..scenario import (build_law, initial_position, initial_velocity, neighbours_of, reference_profile,
                        trigger_config)


# a received correction larger than this many drift thresholds is taken at once, not
# faded in: the prediction was wrong, not drifting
BLEND_LIMIT_DRIFTS = 4.0
# degraded mode: the time constant of the tracked acceleration of a sensed neighbour [s]
TRACK_TAU_S = 0.05
# degraded mode: how far the held command's acceleration may lie outside the safety
# window before the ECU fires [m/s^2] (smaller: more frames while a bound binds)
DEGRADED_TOLERANCE_MPS2 = 0.2


@dataclass
class NeighbourEstimate:
    """The last state frame of a neighbour: (t_s, x_m, y_m, vx_mps, vy_mps), predicted
    at constant velocity. blend: (dx_m, dy_m, tau_s) the correction this frame made to
    the previous prediction, faded out linearly over tau_s from t_s (a frame moves the
    estimate continuously, so it does not by itself make the receiver fire)."""
    t_s: float
    x_m: float
    y_m: float
    vx_mps: float
    vy_mps: float
    blend: tuple[float, float, float] | None = None

    def position_at(self, t_s: float) -> tuple[float, float]:
        h = t_s - self.t_s
        x, y = self.x_m + self.vx_mps * h, self.y_m + self.vy_mps * h
        b = self.blend
        if b is not None and h < b[2]:
            w = 1.0 - h / b[2] if h > 0.0 else 1.0
            return x + w * b[0], y + w * b[1]
        return x, y


def initial_estimates(sc, i: int) -> dict[int, NeighbourEstimate]:
    """The start-up exchange: what vehicle i's (0-based) ECU knows of its neighbours at
    t = 0, keyed by their 1-based numbers."""
    out = {}
    for j in neighbours_of(sc, i):
        (xj, yj), (vxj, vyj) = initial_position(sc, j), initial_velocity(sc, j)
        out[j + 1] = NeighbourEstimate(0.0, xj, yj, vxj, vyj)
    return out


def ecu_filters(sc, vehicle: int) -> list[dict]:
    """python-can filters for what vehicle's (1-based) ECU reads on the control bus: its
    neighbours' states and alarms and the rig's alarm, and its own ids, which only
    someone else can have sent (a spoofing alarm, nodes.ids.own_frame). Everything else
    it would read and discard."""
    admitted = [fid for j in neighbours_of(sc, vehicle - 1) for fid in (state_frame_id(j + 1), alarm_frame_id(j + 1))]
    admitted += [alarm_frame_id(0), actuator_frame_id(vehicle), state_frame_id(vehicle), alarm_frame_id(vehicle)]
    return [{"can_id": fid, "can_mask": 0x7FF, "extended": False} for fid in admitted]


@dataclass
class EcuStats:
    events: int = 0
    frames_sent: int = 0
    state_broadcasts: int = 0
    safety_filter_events: int = 0   # events at which the safety filter changed the command
    silences: list[tuple[float, int]] = field(default_factory=list)  # (t_s, neighbour vehicle)
    returns: list[tuple[float, int]] = field(default_factory=list)   # (t_s, neighbour vehicle) heard again
    # (t_s, neighbour vehicle, reason) of every distrust(), (t_s, neighbour vehicle) of every trust()
    distrusts: list[tuple[float, int, str]] = field(default_factory=list)
    trusts: list[tuple[float, int]] = field(default_factory=list)
    degraded_steps: int = 0         # steps with a silent or distrusted neighbour
    sensed_steps: int = 0           # of those, steps with a neighbour taken from own sensors
    degraded_events: int = 0        # events fired because the held command left the safety window
    drift_states: int = 0           # state frames sent because neighbours' prediction drifted
    heartbeats: int = 0             # state frames sent because none went out for max_silence_s
    deferred: int = 0               # steps at which a rule fired within min_inter_event_s (held)


def apply_distrust_mask(ecu, mask: int, previous: int, t_s: float) -> int:
    """A bus's distrust bitmask on ecu (bit j-1: vehicle j; an exported ECU's input
    `distrusted`): the neighbours whose bit turned on since `previous` are distrusted
    (an intrusion alarm on the bus), those whose bit turned off trusted again. Returns
    mask, the next call's previous."""
    changed = mask ^ previous
    if changed:
        for j in ecu.neighbour_ids:
            bit = 1 << (j - 1)
            if changed & bit:
                if mask & bit:
                    ecu.distrust(j, t_s, "intrusion alarm on the bus")
                else:
                    ecu.trust(j, t_s)
    return mask


class Ecu:
    def __init__(self, vehicle: int, law: VehicleLaw, trigger: Trigger, bus: can.BusABC,
                 initial_neighbours: dict[int, NeighbourEstimate], codec: FrameCodec,
                 reference, state_timeout_s: float = 1.0, max_silence_s: float = 0.0,
                 bus_time_is_simulation: bool = True, protection: Protection | None = None,
                 states: str = "with-events", state_drift_m: float = 0.015, estimate_blend_s: float = 0.0,
                 approach_floor: bool = True):
        """vehicle: 1-based number (frame ids); initial_neighbours: what each neighbour's
        ECU knows at t = 0 (the formation's start-up exchange), keyed by 1-based number;
        protection: how frames are protected (can_bus.protection; default e2e).
        states: "with-events" (a state frame with every command, the paper's reading) or
        "on-drift" (a state frame when the constant-velocity prediction the neighbours
        make of this vehicle is state_drift_m off, plus the heartbeat);
        estimate_blend_s: a received state frame's correction of a neighbour's
        prediction is faded in over this time (0: at once); approach_floor: fire also as
        a bound is approached (control.trigger.approach_fires), which a held command needs
        unless the safety filter runs at the actuator ([constraints] at_actuator)."""
        self.vehicle = vehicle
        self.law = law
        self.trigger = trigger
        self.bus = bus
        self.codec = codec
        self.reference = reference
        self.protection = protection if protection is not None else make_protection("e2e", codec=codec)
        self.rx = self.protection.receiver()
        self._sender = self.protection.sender(f"ECU_{vehicle}")
        self.tx = TxCounter()
        self.neighbour_ids = [n.index + 1 for n in law.neighbours]
        self.estimates = dict(initial_neighbours)
        self.state_timeout_s = state_timeout_s
        # A simulated bus stamps frames with simulation time; a real bus with the
        # kernel's clock, which must never meet simulation time: there a frame counts as
        # sampled when this ECU reads it.
        self.bus_time_is_simulation = bus_time_is_simulation
        self.max_silence_s = max_silence_s
        if states not in STATE_POLICIES:
            raise ValueError(f"trigger.states: unknown policy {states!r}; use one of {', '.join(STATE_POLICIES)}")
        self.states_on_drift = states == "on-drift"
        self.state_drift_m = state_drift_m
        self.estimate_blend_s = estimate_blend_s
        # what the neighbours predict of this vehicle: its last state frame as they
        # decode it, (t_s, x_m, y_m, vx_mps, vy_mps)
        self._told: tuple[float, float, float, float, float] | None = None
        self.min_inter_event_s = trigger.cfg.min_inter_event_s if trigger.mode != "periodic" else 0.0
        self._rule = trigger.dynamic
        # the dynamic rule's accelerations at the last event [m/s^2]
        self._zeta_event = (0.0, 0.0)
        self._last_t_s: float | None = None
        self.approach_floor = approach_floor
        self._state_ids = {state_frame_id(j): j for j in self.neighbour_ids}
        self._act_id = actuator_frame_id(vehicle)
        self._state_id = state_frame_id(vehicle)
        self._silent: set[int] = set()
        self._distrusted: dict[int, str] = {}
        # silent or distrusted: out of the formation term, watched by own sensors
        self.degraded: set[int] = set()
        self._weight_of = {n.index + 1: n.weight for n in law.neighbours}
        self._next_silence_check_s = 0.0
        self.z2_event: tuple[float, float] | None = None
        self.t_event_s = 0.0
        self._state_sent_s = 0.0
        self._headroom_best = 1.0
        self._held: tuple[float, float] | None = None   # the force last commanded [N]
        # degraded mode: neighbour -> (t_s, sensed velocity, tracked acceleration)
        self._tracks: dict[int, tuple] = {}
        # degraded mode: the held command's acceleration may leave the safety window by
        # this much before the ECU fires for it [m/s^2]
        self.degraded_tolerance_mps2 = DEGRADED_TOLERANCE_MPS2
        self._adapt_period_s = law.rbf.adapt_period_s
        self._next_adapt_s = 0.0
        self.last_trigger = (0.0, 0.0)
        self.stats = EcuStats()
        self.last_errors: Errors | None = None

    @classmethod
    def from_scenario(cls, sc, vehicle: int, bus: can.BusABC, *, codec: FrameCodec | None = None,
                      bus_time_is_simulation: bool = True, protection: Protection | None = None,
                      reference=None) -> "Ecu":
        """Vehicle `vehicle`'s (1-based) ECU as the scenario configures it, on `bus`;
        protection: the run's (nodes.security.protection_of), else the scenario's;
        reference: the scenario's reference profile, shared by the ECUs of one process
        (default: one of its own)."""
        from .security import protection_of
        i = vehicle - 1
        codec = codec or FrameCodec()
        t = sc.trigger
        return cls(vehicle, build_law(sc, i), Trigger(trigger_config(sc)), bus, initial_estimates(sc, i),
                   codec, reference if reference is not None else reference_profile(sc), sc.bus.state_timeout_s,
                   t.max_silence_s, bus_time_is_simulation=bus_time_is_simulation,
                   protection=protection if protection is not None else protection_of(sc, codec),
                   states=t.states, state_drift_m=t.state_drift_m, estimate_blend_s=t.estimate_blend_s,
                   approach_floor=not sc.constraints.at_actuator)

    def receive(self, t_s: float, own_x_m: float) -> None:
        """Drain the bus of frames already delivered; keep neighbours' state frames."""
        recv = self.bus.recv
        while True:
            msg = recv(0.0)
            if msg is None:
                break
            j = self._state_ids.get(msg.arbitration_id)
            if j is None:
                continue  # not addressed to this ECU's control (another vehicle's frames)
            dec = self.rx.receive(msg, t_s)
            if dec is None or j in self._distrusted:
                continue  # refused; or from a neighbour whose frames may be forged
            v = dec.values
            t_frame = msg.timestamp if self.bus_time_is_simulation else t_s
            new = NeighbourEstimate(t_frame, unwrap_x(v["x_wrapped_m"], own_x_m), v["y_m"], v["vx_mps"], v["vy_mps"])
            tau = self.estimate_blend_s
            if tau > 0.0 and j not in self._silent:
                # fade the correction in: the old prediction at the frame's time, less the new
                ox, oy = self.estimates[j].position_at(t_frame)
                dx, dy = ox - new.x_m, oy - new.y_m
                # a correction larger than a few drift thresholds is no drift: take it at once
                if dx * dx + dy * dy <= (BLEND_LIMIT_DRIFTS * self.state_drift_m) ** 2:
                    new.blend = (dx, dy, tau)
            self.estimates[j] = new
            if j in self._silent:
                self._silent.discard(j)
                self._update_degraded(j)
                self.stats.returns.append((t_s, j))
            self._next_silence_check_s = min(self._next_silence_check_s, t_frame + self.state_timeout_s)

    def distrust(self, j: int, t_s: float, reason: str) -> None:
        """Stop trusting neighbour j's (1-based) frames from t_s (an intrusion detector
        saw it spoofed or babbling): it leaves the formation term, its estimate stays
        the last trusted one, and own sensors watch it."""
        if j not in self._weight_of or j in self._distrusted:
            return
        self._distrusted[j] = reason
        self.stats.distrusts.append((t_s, j, reason))
        self._update_degraded(j)

    def trust(self, j: int, t_s: float) -> None:
        """Trust neighbour j's frames again from t_s; it rejoins the formation term with
        its next state frame (at once if its last trusted one is still fresh)."""
        if self._distrusted.pop(j, None) is None:
            return
        self.stats.trusts.append((t_s, j))
        self._update_degraded(j)

    def _update_degraded(self, j: int) -> None:
        if j in self._silent or j in self._distrusted:
            self.degraded.add(j)
            self.law.set_neighbour_weight(j - 1, 0.0)
        else:
            self.degraded.discard(j)
            self.law.set_neighbour_weight(j - 1, self._weight_of[j])

    def step(self, t_s: float, x_m: float, y_m: float, vx_mps: float, vy_mps: float,
             sensed: Mapping[int, Sequence[float]] | None = None) -> bool:
        """Evaluate the trigger at t_s with own sensors; on an event send the frames.
        sensed: what own sensors measure of the neighbours, 1-based number -> (x_m,
        y_m, vx_mps, vy_mps) (anything with .get); read only for silent or distrusted
        neighbours. Returns True when the ECU fired (a new actuator command)."""
        law, est = self.law, self.estimates
        ref_p, ref_v, ref_a = self.reference.at(t_s)
        neigh_p = [e.position_at(t_s) for e in map(est.__getitem__, self.neighbour_ids)]
        watched = None
        if self.degraded:
            watched = self._watch(t_s, neigh_p, sensed)
        v = (vx_mps, vy_mps)
        v_ref = (ref_v, 0.0)
        err = law.errors((x_m, y_m), v, neigh_p, (ref_p, 0.0), v_ref)
        self.last_errors = err
        z2 = err.z2
        if t_s >= self._next_adapt_s:
            # the weight law with this step's data (control.rbf)
            law.adapt(v, z2, self._adapt_period_s)
            self._next_adapt_s += self._adapt_period_s
        since = t_s - self.t_event_s
        h = 0.0 if self._last_t_s is None else t_s - self._last_t_s
        self._last_t_s = t_s
        rule = self._rule
        if rule is not None:
            # the dynamic rule on the commanded acceleration [m/s^2] per axis: the
            # reference's and the law's feedback
            fx, fy = law.feedback_accel(v, z2)
            zeta = (ref_a + fx, fy)
            if self.z2_event is None:
                fire, e2, thr2 = True, 0.0, rule.tol2
            else:
                ex, ey = self._zeta_event[0] - zeta[0], self._zeta_event[1] - zeta[1]
                e2 = ex * ex + ey * ey
                fire, thr2 = rule.step(e2, zeta[0] * zeta[0] + zeta[1] * zeta[1], h)
            self.last_trigger = (e2, thr2)
        else:
            z2n2 = z2[0] * z2[0] + z2[1] * z2[1]
            if self.z2_event is None:
                fire = True
                e2 = 0.0
            else:
                ex, ey = self.z2_event[0] - z2[0], self.z2_event[1] - z2[1]
                e2 = ex * ex + ey * ey
                fire = self.trigger.fires(e2, z2n2, since)
            self.last_trigger = (e2, z2n2)
        if not fire and self.approach_floor and self.z2_event is not None:
            # a bound being approached: a rule alone may hold a command while its error
            # barely changes on the way to a bound (not needed where the actuator filters)
            fire = approach_fires(err.headroom, self._headroom_best)
        if fire and self.z2_event is not None and since < self.min_inter_event_s - 1e-9:
            # within the minimum inter-event time: held (the dynamic rule's eta moved on)
            fire = False
            self.stats.deferred += 1
        if err.headroom > self._headroom_best:
            self._headroom_best = err.headroom
        if t_s >= self._next_silence_check_s:
            self._check_silence(t_s)
        safe = None
        if watched is not None:
            safe = self._safety_view(neigh_p, watched)
            if not fire and self._held is not None:
                # degraded mode: a neighbour's data no longer moves z2 (its weight is 0),
                # so the safety filter itself is the trigger: fire once the held command
                # leaves the window the filter gives with this step's sensing
                fire = law.held_leaves_window(self._held, (x_m, y_m), v, *safe, self.degraded_tolerance_mps2)
                if fire:
                    self.stats.degraded_events += 1
        if not fire:
            self._maybe_send_state(t_s, x_m, y_m, vx_mps, vy_mps)
            return False
        neigh_v = [(est[j].vx_mps, est[j].vy_mps) for j in self.neighbour_ids]
        if safe is None:
            # the safety filter trusts only neighbours heard from within the timeout
            heard = [k for k, j in enumerate(self.neighbour_ids) if j not in self._silent]
            fx, fy = law.command(err, (x_m, y_m), v, neigh_p, neigh_v, v_ref, (ref_a, 0.0),
                                 [neigh_p[k] for k in heard], [neigh_v[k] for k in heard])
        else:
            fx, fy = law.command(err, (x_m, y_m), v, neigh_p, neigh_v, v_ref, (ref_a, 0.0), *safe)
        if not (math.isfinite(fx) and math.isfinite(fy)):
            raise FloatingPointError(f"vehicle {self.vehicle}: non-finite command at t={t_s:.3f} s")
        self._send(self._act_id, lambda c: self.codec.encode_actuator(self.vehicle, fx, fy, c), t_s)
        if self.states_on_drift:
            self._maybe_send_state(t_s, x_m, y_m, vx_mps, vy_mps)
        else:
            self._send_state(t_s, x_m, y_m, vx_mps, vy_mps)
        self._held = (fx, fy)
        if rule is not None:
            self._zeta_event = zeta
        self.z2_event = z2
        self.t_event_s = t_s
        self._headroom_best = err.headroom
        self.stats.events += 1
        self.stats.safety_filter_events = law.filter_engaged
        return True

    def _watch(self, t_s: float, neigh_p: list, sensed) -> dict[int, tuple]:
        """Degraded mode: put own sensor readings of the silent or distrusted neighbours
        into neigh_p (in place); returns j -> (velocity, acceleration or None) of every
        degraded neighbour the safety filter may use: sensed (the acceleration tracked
        from the sensed velocity), or a last trusted estimate still fresh (none)."""
        self.stats.degraded_steps += 1
        out = {}
        seen = False
        tracks = self._tracks
        for k, j in enumerate(self.neighbour_ids):
            if j not in self.degraded:
                continue
            got = sensed.get(j) if sensed is not None else None
            if got is not None:
                neigh_p[k] = (got[0], got[1])
                vj = (got[2], got[3])
                out[j] = (vj, self._track(tracks, j, t_s, vj))
                seen = True
            else:
                tracks.pop(j, None)
                if t_s - self.estimates[j].t_s <= self.state_timeout_s:
                    e = self.estimates[j]
                    out[j] = ((e.vx_mps, e.vy_mps), None)
        for j in [j for j in tracks if j not in self.degraded]:
            del tracks[j]
        if seen:
            self.stats.sensed_steps += 1
        return out

    @staticmethod
    def _track(tracks: dict, j: int, t_s: float, vj) -> tuple[float, float] | None:
        """Neighbour j's acceleration [m/s^2] from its sensed velocity, as a radar
        tracker has it: the velocity's difference quotient through a first-order low
        pass (TRACK_TAU_S); None at the first reading."""
        prev = tracks.get(j)
        if prev is None:
            tracks[j] = (t_s, vj, None)
            return None
        t0, v0, a0 = prev
        h = t_s - t0
        if h <= 0.0:
            return a0
        raw = ((vj[0] - v0[0]) / h, (vj[1] - v0[1]) / h)
        if a0 is None:
            a = raw
        else:
            g = h / (TRACK_TAU_S + h)
            a = (a0[0] + g * (raw[0] - a0[0]), a0[1] + g * (raw[1] - a0[1]))
        tracks[j] = (t_s, vj, a)
        return a

    def _safety_view(self, neigh_p: list, watched: dict) -> tuple[list, list, list]:
        """(positions, velocities, accelerations or None) of the neighbours the safety
        filter may use in degraded mode: every trusted one heard within the timeout
        (from its frames, no acceleration), every degraded one watched (_watch)."""
        ps, vs, accs = [], [], []
        est = self.estimates
        for k, j in enumerate(self.neighbour_ids):
            got = watched.get(j)
            if got is not None:
                ps.append(neigh_p[k])
                vs.append(got[0])
                accs.append(got[1])
            elif j not in self.degraded:
                ps.append(neigh_p[k])
                vs.append((est[j].vx_mps, est[j].vy_mps))
                accs.append(None)
        return ps, vs, accs

    def trigger_signals(self, e2, z2n2) -> tuple:
        """(|e|, the |e| at which the rule fires, sigma) from |e|^2 and |z2|^2 as
        last_trigger holds them (floats or arrays of them; NaN where the rule has no
        threshold: periodic)."""
        import numpy as np
        return np.sqrt(e2), np.sqrt(self.trigger.threshold2(z2n2)), self.trigger.sigma(z2n2)

    def _maybe_send_state(self, t_s: float, x_m: float, y_m: float, vx_mps: float, vy_mps: float) -> None:
        """A state frame when the neighbours' prediction of this vehicle has drifted
        (states = "on-drift"), or as the heartbeat: neighbours must tell a calm vehicle
        from a dead one."""
        if self.states_on_drift:
            told = self._told
            if told is None:
                # the start-up exchange: the neighbours start from this vehicle's state at t = 0
                self._told = (t_s, x_m, y_m, vx_mps, vy_mps)
                told = self._told
            h = t_s - told[0]
            dx = x_m - (told[1] + told[3] * h)
            dy = y_m - (told[2] + told[4] * h)
            if dx * dx + dy * dy >= self.state_drift_m * self.state_drift_m \
                    and t_s - self._state_sent_s >= self.min_inter_event_s - 1e-9:
                self._send_state(t_s, x_m, y_m, vx_mps, vy_mps)
                self.stats.drift_states += 1
                return
        if self.max_silence_s and t_s - self._state_sent_s >= self.max_silence_s:
            self._send_state(t_s, x_m, y_m, vx_mps, vy_mps)
            self.stats.heartbeats += 1

    def _send_state(self, t_s: float, x_m: float, y_m: float, vx_mps: float, vy_mps: float) -> None:
        payload = []

        def encode(c):
            payload.append(self.codec.encode_state(self.vehicle, x_m, y_m, vx_mps, vy_mps, c))
            return payload[0]
        self._send(self._state_id, encode, t_s)
        self._state_sent_s = t_s
        self.stats.state_broadcasts += 1
        if self.states_on_drift:
            # the neighbours predict from what the frame carries, quantised as they decode it
            v = self.codec.decode(self._state_id, payload[0]).values
            self._told = (t_s, unwrap_x(v["x_wrapped_m"], x_m), v["y_m"], v["vx_mps"], v["vy_mps"])

    def announce(self, t_s: float, x_m: float, y_m: float, vx_mps: float, vy_mps: float) -> None:
        """A state broadcast outside any event: the start-up exchange of a split run."""
        self._send_state(t_s, x_m, y_m, vx_mps, vy_mps)

    def _send(self, frame_id: int, encode, t_s: float) -> None:
        """Send the frame encode(counter) makes, with the next alive counter of its id."""
        self.bus.send(self._sender.message(frame_id, encode(self.tx.next(frame_id)), t_s))
        self.stats.frames_sent += 1

    def _check_silence(self, t_s: float) -> None:
        """Report each neighbour once when its last frame is older than the timeout;
        then sleep until the earliest deadline of those still heard from."""
        deadline = float("inf")
        for j in self.neighbour_ids:
            if j in self._silent:
                continue
            last = self.estimates[j].t_s
            if t_s - last > self.state_timeout_s:
                self._silent.add(j)
                self.stats.silences.append((t_s, j))
                self._update_degraded(j)
            else:
                deadline = min(deadline, last + self.state_timeout_s)
        self._next_silence_check_s = deadline
