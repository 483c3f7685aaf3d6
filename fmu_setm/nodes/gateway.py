"""The actuator gateway: the one place where frames on the bus become forces at a plant.

Every runtime (the in-process run, the split rig, the CAN bus FMU) hands it the frames
it reads; it accepts a vehicle's ActuatorCmd only when it passes the end-to-end check,
and holds the last accepted force at that vehicle's plant input until the next one
(the old command stays held when a frame is refused).

Two fault behaviours are decided here, once:
- drop windows: (frame_id, from_s, to_s) in simulation time in which the gateway loses
  that frame, as a faulty receiver would (it is still on the bus and in the log);
- the safe state: an actuator whose ECU falls silent for command_timeout_s (no
  accepted command and no state broadcast, its heartbeat) goes to zero force (the
  vehicle coasts), and comes back with the next accepted command. A calm ECU holds its
  command on purpose and says so with its heartbeat; a dead one says nothing. None
  disables it (the in-process run, whose ECUs cannot die).
"""

from __future__ import annotations

from collections.abc import Callable

from can_bus.codec import FrameCodec
from can_bus.dbc import actuator_frame_id, state_frame_id
from can_bus.e2e import E2EReceiver


class Gateway:
    def __init__(self, n_vehicles: int, apply: Callable[[int, float, float], None], *,
                 codec: FrameCodec | None = None, drop=(), command_timeout_s: float | None = None,
                 say: Callable[[str], None] | None = None, names=None):
        """apply(i, force_x_n, force_y_n) sets vehicle i's (0-based) plant input; say
        receives one line per safe-state change; names: the vehicles' names."""
        self.rx = E2EReceiver(codec)
        self.apply = apply
        self._index = {actuator_frame_id(i + 1): i for i in range(n_vehicles)}
        self._state_index = {state_frame_id(i + 1): i for i in range(n_vehicles)}
        # the ECUs' heartbeats, end-to-end checked on their own
        self.alive_rx = E2EReceiver(codec)
        self.drop = tuple(drop)
        self.command_timeout_s = command_timeout_s
        self.say = say
        self.names = list(names) if names is not None else [f"AV{i + 1}" for i in range(n_vehicles)]
        # when each ECU was last heard (an accepted command or state broadcast) [s]
        self.last_command_s = [0.0] * n_vehicles
        self.safe = [False] * n_vehicles
        self.dropped_on_request = 0
        # (t_s, vehicle index) of every accepted command: what reached an actuator
        self.applied: list[tuple[float, int]] = []

    def on_frame(self, msg, t_s: float) -> None:
        """A frame read from the bus at simulation time t_s."""
        i = self._index.get(msg.arbitration_id)
        if i is None:
            j = self._state_index.get(msg.arbitration_id)
            if j is not None and self.command_timeout_s is not None and self.alive_rx.receive(msg) is not None:
                self.last_command_s[j] = max(self.last_command_s[j], t_s)
            return
        if self.drop and any(fid == msg.arbitration_id and lo <= t_s <= hi for fid, lo, hi in self.drop):
            self.dropped_on_request += 1
            return
        dec = self.rx.receive(msg)
        if dec is None:
            return  # dropped and counted by the receiver; the old command stays held
        self.apply(i, dec.values["force_x_n"], dec.values["force_y_n"])
        self.last_command_s[i] = t_s
        self.applied.append((t_s, i))
        if self.safe[i]:
            self.safe[i] = False
            self._say(f"t={t_s:.3f} s: commands of {self.names[i]} are back")

    def check_timeouts(self, t_s: float) -> None:
        timeout = self.command_timeout_s
        if timeout is None:
            return
        for i, last in enumerate(self.last_command_s):
            if not self.safe[i] and t_s - last > timeout:
                self.safe[i] = True
                self.apply(i, 0.0, 0.0)
                self._say(f"t={t_s:.3f} s: no command from ECU_{i + 1} and no heartbeat for {timeout:g} s; "
                          f"{self.names[i]} actuator in safe state (zero force)")

    def _say(self, text: str) -> None:
        if self.say is not None:
            self.say(text)

    def stats(self) -> dict:
        out = self.rx.stats()
        if self.drop:
            out["dropped_on_request"] = self.dropped_on_request
        return out
