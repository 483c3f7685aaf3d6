"""The actuator gateway: the one place where frames on the bus become forces at a plant.

Every runtime (the in-process run, the split rig, the CAN bus FMU) hands it the frames
it reads; it accepts a vehicle's ActuatorCmd only when it passes the end-to-end check,
and holds the last accepted force at that vehicle's plant input until the next one
(the old command stays held when a frame is refused).

Two fault behaviours are decided here, once:
- drop windows: (frame_id, from_s, to_s) in simulation time in which the gateway loses
  that frame, as a faulty receiver would (it is still on the bus and in the log); an
  ActuatorCmd or a VehicleState (the heartbeat);
- the safe state: an actuator whose ECU falls silent for command_timeout_s (no
  accepted command and no state broadcast, its heartbeat) leaves the held command for a
  minimal-risk manoeuvre (control.safety.safe_stop_accel): controlled braking towards
  the lower speed bound, lateral speed to 0, clipped into the safety filter's window
  from the vehicle's own sensors (its plant's outputs and its formation neighbours'
  measured positions and velocities, `sense`), evaluated again at every
  check_timeouts while safe. Zero force would let the follower run into the coasting
  vehicle. It comes back with the next accepted command. A calm ECU holds its command
  on purpose and says so with its heartbeat; a dead one says nothing. Without `sense`
  (a gateway with no sensors, unit tests) the safe state is zero force; None as
  command_timeout_s disables it.

The safety filter at the actuator (filter_held): every step, for every vehicle with a
held command and not in its safe state, the held force is clipped into the safety
filter's window (control.safety.acceleration_window) computed from the vehicle's own
sensors: its position and speed, its neighbours' measured positions and speeds, and the
drift it observes (measured acceleration less what the applied force gives). A held
command therefore cannot carry a vehicle over a bound between two events, and the ECU
need not fire to keep one: its events carry the formation law. Far from every bound
(control.safety.window_may_bind) the held force passes untouched, so a run whose bounds
never bind is what it was without the filter.

An intrusion detector (nodes.ids) may distrust a vehicle's commands (distrust): from
then on they are ignored and the actuator is in its safe state at once, for the rest of
the run. The gateway cannot tell which of the commands it accepted was forged, nor
whether the next one will be: holding the last one for command_timeout_s, or taking the
stream back once the forger has paused, is what a pulsed forger needs. Only trust(), a
decision outside the run (a test, an operator), ends it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from fmu_setm.can_bus.codec import FrameCodec
from fmu_setm.can_bus.dbc import actuator_frame_id, state_frame_id
from fmu_setm.can_bus.protection import Protection, make_protection

from ..control.safety import (Limits, SafeStopConfig, SafetyConfig, acceleration_window, safe_stop_accel,
                              safe_stop_config, safe_stop_target_mps, window_may_bind)
from .sensors import AX, AY, FX, FY, VX, VY, X, Y


@dataclass(frozen=True)
class SafeStopPlan:
    """What vehicle i's actuator knows for its safe state: the bounds, its actuator's
    limits, the mass it was told, and which vehicles (0-based) its sensors watch."""
    bounds: object          # control.law.Bounds
    limits: Limits
    mass_kg: float
    neighbours: tuple[int, ...]
    safety: SafetyConfig = SafetyConfig()
    stop: SafeStopConfig = SafeStopConfig()


def safe_stop_plans(sc) -> list[SafeStopPlan]:
    """Every vehicle's SafeStopPlan as the scenario (scenario.build_law) configures it."""
    from ..scenario import build_law
    stop = safe_stop_config(sc.constraints.safe_stop_margin_m)
    plans = []
    for i in range(len(sc.vehicles)):
        law = build_law(sc, i)
        plans.append(SafeStopPlan(law.bounds, law.limits, law.mass_kg, tuple(n.index for n in law.neighbours),
                                  law.safety, stop))
    return plans


class Gateway:
    def __init__(self, n_vehicles: int, apply: Callable[[int, float, float], None], *,
                 codec: FrameCodec | None = None, drop=(), command_timeout_s: float | None = None,
                 say: Callable[[str], None] | None = None, names=None,
                 sense: Callable[[], Sequence[Sequence[float]]] | None = None,
                 plans: Sequence[SafeStopPlan] | None = None, protection: Protection | None = None,
                 filter_at_actuator: bool = False):
        """apply(i, force_x_n, force_y_n) sets vehicle i's (0-based) plant input; say
        receives one line per safe-state change; names: the vehicles' names. sense():
        the latest plant output rows of every vehicle (models.plant.OUTPUT_NAMES order,
        0-based), what each vehicle's own sensors measure of itself and its neighbours;
        plans: per vehicle what its safe state needs (safe_stop_plans). Both or neither.
        filter_at_actuator: run the safety filter on every held command (filter_held),
        where sense and plans are given."""
        if (sense is None) != (plans is None):
            raise ValueError("a safe state from sensors needs both sense and plans")
        # how frames are checked (can_bus.protection; default e2e)
        self.protection = protection if protection is not None else make_protection("e2e", codec=codec)
        self.rx = self.protection.receiver()
        self.apply = apply
        self._index = {actuator_frame_id(i + 1): i for i in range(n_vehicles)}
        # the gateway is up before any ECU sends: a command stream's first frame is
        # checked as every later one, not taken whatever its counter (can_bus.e2e)
        expect = getattr(self.rx, "expect_from_start", None)
        if expect is not None:
            expect(self._index)
        self._state_index = {state_frame_id(i + 1): i for i in range(n_vehicles)}
        # the ECUs' heartbeats, end-to-end checked on their own
        self.alive_rx = self.protection.receiver()
        self.drop = tuple(drop)
        self.command_timeout_s = command_timeout_s
        self.say = say
        self.names = list(names) if names is not None else [f"AV{i + 1}" for i in range(n_vehicles)]
        self.sense = sense
        self.plans = list(plans) if plans is not None else None
        if self.plans is not None and len(self.plans) != n_vehicles:
            raise ValueError(f"{len(self.plans)} safe-stop plans for {n_vehicles} vehicles")
        # when each ECU was last heard (an accepted command or state broadcast) [s]
        self.last_command_s = [0.0] * n_vehicles
        self.safe = [False] * n_vehicles
        # (t_s, vehicle index, True: entered / False: left) of every safe-state change
        self.transitions: list[tuple[float, int, bool]] = []
        # the safe state's last force per vehicle [N] (while safe)
        self.safe_force: list[tuple[float, float] | None] = [None] * n_vehicles
        self._n_safe = 0
        # nothing can time out before this simulation time [s]
        self._next_check_s = 0.0 if command_timeout_s is None else command_timeout_s
        self.dropped_on_request = 0
        # 1-based vehicles whose ActuatorCmd an intrusion detector says may be forged
        # (distrust): ignored, and their heartbeats no longer keep the actuator alive
        self.distrusted: dict[int, str] = {}
        self.ignored_distrusted = 0
        self.distrusts: list[tuple[float, int, str]] = []   # (t_s, vehicle, reason)
        self.trusts: list[tuple[float, int]] = []
        # (t_s, vehicle index) of every accepted command: what reached an actuator
        self.applied: list[tuple[float, int]] = []
        self.filter_at_actuator = filter_at_actuator and self.plans is not None
        # the last accepted force per vehicle [N], and what the filter puts at the plant
        self.held: list[tuple[float, float] | None] = [None] * n_vehicles
        self._out: list[tuple[float, float] | None] = [None] * n_vehicles
        # steps at which the actuator's filter changed a held command, per vehicle
        self.filtered_steps = [0] * n_vehicles

    @classmethod
    def from_scenario(cls, sc, apply: Callable[[int, float, float], None], *,
                      sense: Callable[[], Sequence[Sequence[float]]] | None, codec: FrameCodec | None = None,
                      drop=(), command_timeout_s: float | None = None,
                      say: Callable[[str], None] | None = None,
                      protection: Protection | None = None) -> "Gateway":
        """The gateway of every runtime: [bus].command_timeout_s unless given, the
        scenario's names and safe-stop plans, the vehicles' sensors from sense(), the
        scenario's protection unless given (nodes.security.protection_of)."""
        from .security import protection_of
        timeout = sc.bus.command_timeout_s if command_timeout_s is None else command_timeout_s
        codec = codec or FrameCodec()
        return cls(len(sc.vehicles), apply, codec=codec, drop=drop, command_timeout_s=timeout, say=say,
                   names=[v.name for v in sc.vehicles], sense=sense,
                   plans=safe_stop_plans(sc) if sense is not None else None,
                   protection=protection if protection is not None else protection_of(sc, codec),
                   filter_at_actuator=sc.constraints.at_actuator)

    def _dropped(self, frame_id: int, t_s: float) -> bool:
        if self.drop and any(fid == frame_id and lo <= t_s <= hi for fid, lo, hi in self.drop):
            self.dropped_on_request += 1
            return True
        return False

    def distrust(self, j: int, t_s: float, reason: str) -> None:
        """Ignore vehicle j's (1-based) ActuatorCmd from t_s (nodes.ids: spoofed on a bus
        without authentication) and put its actuator in the safe state now: any command
        it holds may be the forger's. j's heartbeats no longer count (they may come from
        a healthy ECU beside a forger); only trust() ends it."""
        if j in self.distrusted or not 1 <= j <= len(self.safe):
            return
        self.distrusted[j] = reason
        self.distrusts.append((t_s, j, reason))
        self._say(f"t={t_s:.3f} s: ActuatorCmd_{j} distrusted ({reason}); {self.names[j - 1]} commands ignored")
        i = j - 1
        self.held[i] = None
        if not self.safe[i]:
            self._enter_safe(i, t_s, f"its command stream is forged ({reason})")
            if self.plans is not None:
                self._hold_safe(self.sense(), only=i)

    def trust(self, j: int, t_s: float) -> None:
        """Take vehicle j's commands again from t_s: the next accepted one ends a safe state."""
        if self.distrusted.pop(j, None) is None:
            return
        self.trusts.append((t_s, j))
        self._say(f"t={t_s:.3f} s: ActuatorCmd_{j} trusted again")

    def on_frame(self, msg, t_s: float) -> None:
        """A frame read from the bus at simulation time t_s."""
        i = self._index.get(msg.arbitration_id)
        if i is None:
            j = self._state_index.get(msg.arbitration_id)
            if j is not None and self.command_timeout_s is not None and not self._dropped(msg.arbitration_id, t_s) \
                    and self.alive_rx.receive(msg, t_s) is not None and (j + 1) not in self.distrusted:
                self.last_command_s[j] = max(self.last_command_s[j], t_s)
            return
        if self._dropped(msg.arbitration_id, t_s):
            return
        dec = self.rx.receive(msg, t_s)
        if dec is None:
            return  # dropped and counted by the receiver; the old command stays held
        if self.distrusted and (i + 1) in self.distrusted:
            # checked all the same: the counter follows the stream for when it is trusted
            self.ignored_distrusted += 1
            return
        force = (dec.values["force_x_n"], dec.values["force_y_n"])
        self.held[i] = self._out[i] = force
        self.apply(i, *force)
        self.last_command_s[i] = t_s
        self.applied.append((t_s, i))
        if self.safe[i]:
            self.safe[i] = False
            self.safe_force[i] = None
            self._n_safe -= 1
            self.transitions.append((t_s, i, False))
            self._next_check_s = min(self._next_check_s, t_s + self.command_timeout_s)
            self._say(f"t={t_s:.3f} s: commands of {self.names[i]} are back")

    def check_timeouts(self, t_s: float) -> None:
        """Once per step: put the actuators whose ECU has been silent for longer than
        command_timeout_s in the safe state, give every actuator in it the safe state's
        force for this step from its sensors, and every other one its held command
        through the safety filter (filter_held)."""
        timeout = self.command_timeout_s
        if timeout is None:
            if self.filter_at_actuator:
                self.filter_held(self.sense())
            return
        if t_s >= self._next_check_s:
            deadline = float("inf")
            for i, last in enumerate(self.last_command_s):
                if self.safe[i]:
                    continue
                if t_s - last > timeout:
                    self._enter_safe(i, t_s, f"no command from ECU_{i + 1} and no heartbeat for {timeout:g} s")
                else:
                    deadline = min(deadline, last + timeout)
            # heard-from ECUs move their own deadline later only: the earliest one stands
            self._next_check_s = deadline
        if self.plans is not None and (self._n_safe or self.filter_at_actuator):
            rows = self.sense()
            if self._n_safe:
                self._hold_safe(rows)
            if self.filter_at_actuator:
                self.filter_held(rows)

    def _enter_safe(self, i: int, t_s: float, why: str) -> None:
        self.safe[i] = True
        self._n_safe += 1
        self.transitions.append((t_s, i, True))
        plan = self.plans[i] if self.plans is not None else None
        what = (f"braking to {safe_stop_target_mps(plan.bounds, plan.stop):g} m/s" if plan is not None
                else "zero force")
        self._say(f"t={t_s:.3f} s: {why}; {self.names[i]} actuator in safe state ({what})")
        if self.plans is None:
            self.apply(i, 0.0, 0.0)

    def filter_held(self, rows) -> None:
        """The safety filter at the actuator, for this step: every held command clipped
        into the window its vehicle's own sensors give (rows: every vehicle's plant
        outputs, models.plant.OUTPUT_NAMES order)."""
        for i, held in enumerate(self.held):
            if held is None or self.safe[i]:
                continue
            plan = self.plans[i]
            o = rows[i]
            m = plan.mass_kg
            # the drift the actuator observes: its acceleration less what the applied force gives
            f = (o[AX] - o[FX] / m, o[AY] - o[FY] / m)
            p, v = (o[X], o[Y]), (o[VX], o[VY])
            neigh = [rows[j] for j in plan.neighbours]
            neigh_p = [(q[X], q[Y]) for q in neigh]
            neigh_v = [(q[VX], q[VY]) for q in neigh]
            # the neighbours' accelerations as the sensors measure them: one ahead that
            # brakes leaves less of the reserve (acceleration_window's neigh_a)
            neigh_a = [(q[AX], q[AY]) for q in neigh]
            out = held
            if window_may_bind(p, v, neigh_p, neigh_v, plan.bounds, plan.limits, m, f, plan.safety, neigh_a):
                a = (held[0] / m + f[0], held[1] / m + f[1])
                (lo_x, hi_x), (lo_y, hi_y) = acceleration_window(p, v, neigh_p, neigh_v, plan.bounds, plan.limits, m,
                                                                 f, plan.safety, list(a), neigh_a)
                ax = min(max(a[0], lo_x), hi_x)
                ay = min(max(a[1], lo_y), hi_y)
                if ax != a[0] or ay != a[1]:
                    out = (m * (ax - f[0]), m * (ay - f[1]))
                    self.filtered_steps[i] += 1
            if out != self._out[i]:
                self._out[i] = out
                self.apply(i, *out)

    def _hold_safe(self, rows, only: int | None = None) -> None:
        for i, safe in enumerate(self.safe):
            if not safe or (only is not None and i != only):
                continue
            plan = self.plans[i]
            o = rows[i]
            neigh = [rows[j] for j in plan.neighbours]
            ax, ay = safe_stop_accel((o[X], o[Y]), (o[VX], o[VY]), [(q[X], q[Y]) for q in neigh],
                                     [(q[VX], q[VY]) for q in neigh], plan.bounds, plan.limits, plan.mass_kg,
                                     plan.safety, plan.stop, [(q[AX], q[AY]) for q in neigh])
            force = (plan.mass_kg * ax, plan.mass_kg * ay)
            self.safe_force[i] = force
            self.apply(i, *force)

    def _say(self, text: str) -> None:
        if self.say is not None:
            self.say(text)

    def stats(self) -> dict:
        out = self.rx.stats()
        if self.drop:
            out["dropped_on_request"] = self.dropped_on_request
        if self.distrusts:
            out["ignored_distrusted"] = self.ignored_distrusted
        return out
