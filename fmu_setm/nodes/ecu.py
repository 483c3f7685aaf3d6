"""One vehicle's ECU: sensors in, event-triggered frames out.

The ECU reads its own plant's outputs as sensors, learns about its neighbours only from
state frames it has received (extrapolated between frames, gap 6), and commands its
actuator only by frames. On each event it sends two frames: the actuator command and its
own state broadcast, so neighbours hear about it exactly when its control changes.

A neighbour whose last state frame is older than state_timeout_s is reported once and
dropped from the law (its weight a_ij set to 0: the remaining graph carries the
formation) until its next frame arrives, when its weight comes back. This is the one
rule for every runtime: in-process, split, and inside the ECU FMU.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import can

from can_bus.bus import make_message
from can_bus.codec import FrameCodec, unwrap_x
from can_bus.e2e import E2EReceiver, TxCounter
from can_bus.dbc import actuator_frame_id, state_frame_id

from ..control.law import Errors, VehicleLaw
from ..control.trigger import Trigger, approach_fires
from ..scenario import (build_law, initial_position, initial_velocity, neighbours_of, reference_profile,
                        trigger_config)


@dataclass
class NeighbourEstimate:
    """The last state frame of a neighbour: (t_s, x_m, y_m, vx_mps, vy_mps)."""
    t_s: float
    x_m: float
    y_m: float
    vx_mps: float
    vy_mps: float

    def position_at(self, t_s: float) -> tuple[float, float]:
        h = t_s - self.t_s
        return self.x_m + self.vx_mps * h, self.y_m + self.vy_mps * h


def initial_estimates(sc, i: int) -> dict[int, NeighbourEstimate]:
    """The start-up exchange: what vehicle i's (0-based) ECU knows of its neighbours at
    t = 0, keyed by their 1-based numbers."""
    out = {}
    for j in neighbours_of(sc, i):
        (xj, yj), (vxj, vyj) = initial_position(sc, j), initial_velocity(sc, j)
        out[j + 1] = NeighbourEstimate(0.0, xj, yj, vxj, vyj)
    return out


@dataclass
class EcuStats:
    events: int = 0
    frames_sent: int = 0
    state_broadcasts: int = 0
    safety_filter_events: int = 0   # events at which the safety filter changed the command
    silences: list[tuple[float, int]] = field(default_factory=list)  # (t_s, neighbour vehicle)
    returns: list[tuple[float, int]] = field(default_factory=list)   # (t_s, neighbour vehicle) heard again


class Ecu:
    def __init__(self, vehicle: int, law: VehicleLaw, trigger: Trigger, bus: can.BusABC,
                 initial_neighbours: dict[int, NeighbourEstimate], codec: FrameCodec,
                 reference, state_timeout_s: float = 1.0, max_silence_s: float = 0.0,
                 bus_time_is_simulation: bool = True):
        """vehicle: 1-based number (frame ids); initial_neighbours: what each neighbour's
        ECU knows at t = 0 (the formation's start-up exchange), keyed by 1-based number."""
        self.vehicle = vehicle
        self.law = law
        self.trigger = trigger
        self.bus = bus
        self.codec = codec
        self.reference = reference
        self.rx = E2EReceiver(codec)
        self.tx = TxCounter()
        self.neighbour_ids = [n.index + 1 for n in law.neighbours]
        self.estimates = dict(initial_neighbours)
        self.state_timeout_s = state_timeout_s
        # A simulated bus stamps frames with simulation time; a real bus with the
        # kernel's clock, which must never meet simulation time: there a frame counts as
        # sampled when this ECU reads it.
        self.bus_time_is_simulation = bus_time_is_simulation
        self.max_silence_s = max_silence_s
        self._state_ids = {state_frame_id(j): j for j in self.neighbour_ids}
        self._act_id = actuator_frame_id(vehicle)
        self._state_id = state_frame_id(vehicle)
        self._silent: set[int] = set()
        self._weight_of = {n.index + 1: n.weight for n in law.neighbours}
        self._next_silence_check_s = 0.0
        self.z2_event: tuple[float, float] | None = None
        self.t_event_s = 0.0
        self._state_sent_s = 0.0
        self._headroom_best = 1.0
        self._adapt_period_s = law.rbf.adapt_period_s
        self._next_adapt_s = 0.0
        self.last_trigger = (0.0, 0.0)
        self.stats = EcuStats()
        self.last_errors: Errors | None = None

    @classmethod
    def from_scenario(cls, sc, vehicle: int, bus: can.BusABC, *, codec: FrameCodec | None = None,
                      bus_time_is_simulation: bool = True) -> "Ecu":
        """Vehicle `vehicle`'s (1-based) ECU as the scenario configures it, on `bus`."""
        i = vehicle - 1
        return cls(vehicle, build_law(sc, i), Trigger(trigger_config(sc)), bus, initial_estimates(sc, i),
                   codec or FrameCodec(), reference_profile(sc), sc.bus.state_timeout_s,
                   sc.trigger.max_silence_s, bus_time_is_simulation=bus_time_is_simulation)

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
            dec = self.rx.receive(msg)
            if dec is None:
                continue
            v = dec.values
            t_frame = msg.timestamp if self.bus_time_is_simulation else t_s
            self.estimates[j] = NeighbourEstimate(t_frame, unwrap_x(v["x_wrapped_m"], own_x_m),
                                                  v["y_m"], v["vx_mps"], v["vy_mps"])
            if j in self._silent:
                self._silent.discard(j)
                self.law.set_neighbour_weight(j - 1, self._weight_of[j])
                self.stats.returns.append((t_s, j))
            self._next_silence_check_s = min(self._next_silence_check_s, t_frame + self.state_timeout_s)

    def step(self, t_s: float, x_m: float, y_m: float, vx_mps: float, vy_mps: float) -> bool:
        """Evaluate the trigger at t_s with own sensors; on an event send the frames.
        Returns True when the ECU fired (a new actuator command)."""
        law, est = self.law, self.estimates
        ref_p, ref_v, ref_a = self.reference.at(t_s)
        neigh_p = [e.position_at(t_s) for e in map(est.__getitem__, self.neighbour_ids)]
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
        z2n2 = z2[0] * z2[0] + z2[1] * z2[1]
        if self.z2_event is None:
            fire = True
            e2 = 0.0
        else:
            ex, ey = self.z2_event[0] - z2[0], self.z2_event[1] - z2[1]
            e2 = ex * ex + ey * ey
            # the rule, or a bound being approached: the relative rule alone may hold a
            # command while z2 barely changes on the way to a bound
            fire = (self.trigger.fires(e2, z2n2, since)
                    or approach_fires(err.headroom, self._headroom_best))
        self.last_trigger = (e2, z2n2)
        if err.headroom > self._headroom_best:
            self._headroom_best = err.headroom
        if t_s >= self._next_silence_check_s:
            self._check_silence(t_s)
        if not fire:
            if self.max_silence_s and t_s - self._state_sent_s >= self.max_silence_s:
                # the heartbeat: neighbours must tell a calm vehicle from a dead one
                self._send_state(t_s, x_m, y_m, vx_mps, vy_mps)
            return False
        neigh_v = [(est[j].vx_mps, est[j].vy_mps) for j in self.neighbour_ids]
        # the safety filter trusts only neighbours heard from within the timeout
        heard = [k for k, j in enumerate(self.neighbour_ids) if j not in self._silent]
        fx, fy = law.command(err, (x_m, y_m), v, neigh_p, neigh_v, v_ref, (ref_a, 0.0),
                             [neigh_p[k] for k in heard], [neigh_v[k] for k in heard])
        if not (math.isfinite(fx) and math.isfinite(fy)):
            raise FloatingPointError(f"vehicle {self.vehicle}: non-finite command at t={t_s:.3f} s")
        self._send(self._act_id, lambda c: self.codec.encode_actuator(self.vehicle, fx, fy, c), t_s)
        self._send_state(t_s, x_m, y_m, vx_mps, vy_mps)
        self.z2_event = z2
        self.t_event_s = t_s
        self._headroom_best = err.headroom
        self.stats.events += 1
        self.stats.safety_filter_events = law.filter_engaged
        return True

    def trigger_signals(self, e2, z2n2) -> tuple:
        """(|e|, the |e| at which the rule fires, sigma) from |e|^2 and |z2|^2 as
        last_trigger holds them (floats or arrays of them; NaN where the rule has no
        threshold: periodic)."""
        import numpy as np
        return np.sqrt(e2), np.sqrt(self.trigger.threshold2(z2n2)), self.trigger.sigma(z2n2)

    def _send_state(self, t_s: float, x_m: float, y_m: float, vx_mps: float, vy_mps: float) -> None:
        self._send(self._state_id, lambda c: self.codec.encode_state(self.vehicle, x_m, y_m, vx_mps, vy_mps, c), t_s)
        self._state_sent_s = t_s
        self.stats.state_broadcasts += 1

    def announce(self, t_s: float, x_m: float, y_m: float, vx_mps: float, vy_mps: float) -> None:
        """A state broadcast outside any event: the start-up exchange of a split run."""
        self._send_state(t_s, x_m, y_m, vx_mps, vy_mps)

    def _send(self, frame_id: int, encode, t_s: float) -> None:
        """Send the frame encode(counter) makes, with the next alive counter of its id."""
        self.bus.send(make_message(frame_id, encode(self.tx.next(frame_id)), t_s))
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
                self.law.set_neighbour_weight(j - 1, 0.0)
            else:
                deadline = min(deadline, last + self.state_timeout_s)
        self._next_silence_check_s = deadline
