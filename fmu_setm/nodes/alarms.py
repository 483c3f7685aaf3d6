"""Intrusion alarms as frames: how the nodes of a split run tell each other what only one
of them can see.

In one process (the in-process run, the exported bus FMU) the intrusion detector
(nodes.ids) and the DegradationPolicy share the nodes, and an alarm is a call. In a split
run every ECU is its own process: only ECU_n can tell a forged ActuatorCmd_n or
VehicleState_n from its own, and only the rig reads every id (flooding). There an alarm
travels as a frame: IdsAlarm_n from ECU_n, RigAlarm from the rig (can_bus.dbc), once when
its episode starts and once when it ends, protected as the node's other frames are (under
secoc SecOC-secured with the sender's key, ECU_n's or the rig's; under e2e a classic E2E
frame anyone can forge). Whoever hears one acts on it with its own
DegradationPolicy, as if its own detector had raised it, and lists it among its alarms.

An episode's end is heard and counted, never acted on: no frame from the network ends a
distrust or a safe state (nodes.ids, DegradationPolicy), since "it is over" is the
frame an attacker who reads the bus would forge first (the next counter after the
reporter's own alarm passes E2E). A forged start can at most make a node distrust a
vehicle (degraded mode; under a bus without authentication the gateway's safe state for
it): the fail-safe direction, the denial of service that E2E cannot prevent.
"""

from __future__ import annotations

from collections.abc import Callable

import can

from fmu_setm.can_bus.codec import ALARM, FrameCodec
from fmu_setm.can_bus.dbc import ALARM_KIND_CODES, RIG_NODE, alarm_frame_id, ecu_node

from .ids import id_of_text, id_text


def reporter_node(vehicle: int) -> str:
    """Who sends the alarm frame of `vehicle` (0: the rig)."""
    return RIG_NODE if vehicle == 0 else ecu_node(vehicle)


class AlarmSender:
    """Sends a node's alarms: raised(alarm) at the start of an episode, cleared(alarm, t_s)
    at its end (nodes.ids.IntrusionDetector's on_alarm / on_clear). A frame the bus
    refuses (a full transmit queue on a flooded bus) is counted, not retried: the
    receivers' own timeouts cover a node that cannot be heard."""

    def __init__(self, bus, sender, codec: FrameCodec, vehicle: int):
        """sender: the node's can_bus.protection sender (.message(frame_id, pdu, t_s));
        vehicle: the ECU's vehicle, 0 for the rig."""
        self.bus = bus
        self.sender = sender
        self.codec = codec
        self.vehicle = vehicle
        self.frame_id = alarm_frame_id(vehicle)
        self._counter = 0
        self.sent = 0
        self.refused = 0

    def raised(self, alarm: dict) -> None:
        self._send(alarm, alarm["t_s"], cleared=False)

    def cleared(self, alarm: dict, t_s: float) -> None:
        self._send(alarm, t_s, cleared=True)

    def _send(self, alarm: dict, t_s: float, cleared: bool) -> None:
        fid, extended = id_of_text(alarm["id"])
        pdu = self.codec.encode_alarm(self.vehicle, ALARM_KIND_CODES.index(alarm["kind"]), fid, extended, cleared,
                                      self._counter)
        self._counter += 1
        try:
            self.bus.send(self.sender.message(self.frame_id, pdu, t_s))
        except (can.CanError, OSError):
            self.refused += 1
            return
        self.sent += 1


class AlarmListener:
    """Hears the other nodes' alarm frames: on_frame(msg, t_s) for every frame read (others
    are ignored), checked with the node's own receiver of the scenario's protection; a
    raised alarm calls on_alarm(alarm), its end on_clear(alarm, t_s) (which the
    DegradationPolicy only counts), the alarm being the
    dict nodes.ids raises ({t_s, id, kind, node, vehicle}: node the reporter, t_s when it
    was heard) with "heard_by" added."""

    def __init__(self, receiver, codec: FrameCodec, node: str, *, vehicle_of: Callable[[int], int | None],
                 on_alarm: Callable[[dict], None] | None = None,
                 on_clear: Callable[[dict, float], None] | None = None, own_vehicle: int | None = None):
        """receiver: a can_bus.protection receiver (its counters are this listener's);
        node: who listens ("RIG", "ECU_2"); vehicle_of(frame_id): the vehicle whose frame
        an id is (nodes.ids.IntrusionDetector.vehicle_of); own_vehicle: the listener's own
        alarm frame, never taken as another's (0: the rig's; None: none)."""
        self.rx = receiver
        self.node = node
        self.vehicle_of = vehicle_of
        self.on_alarm = on_alarm
        self.on_clear = on_clear
        own = None if own_vehicle is None else alarm_frame_id(own_vehicle)
        self._ids = frozenset(fid for fid in codec.frame_ids if fid != own and codec.decode(fid, b"").kind == ALARM)
        self.alarms: list[dict] = []          # raised alarms heard, in order
        self.clears: list[tuple[float, dict]] = []
        self._open: dict[tuple, dict] = {}    # (reporter, id text, kind) -> the raised alarm
        self.ignored = 0                      # alarm frames refused by the receiver or undecodable

    def on_frame(self, msg, t_s: float) -> None:
        if msg.arbitration_id not in self._ids or msg.is_extended_id:
            return
        dec = self.rx.receive(msg, t_s)
        if dec is None or dec.kind != ALARM:
            self.ignored += 1
            return
        v = dec.values
        code = int(v["kind_code"])
        if not 0 <= code < len(ALARM_KIND_CODES):
            self.ignored += 1
            return
        extended, fid = bool(v["extended"]), int(v["alarm_id"])
        key = (reporter_node(dec.vehicle), id_text(fid, extended), ALARM_KIND_CODES[code])
        if v["cleared"]:
            alarm = self._open.pop(key, None)
            if alarm is not None:
                self.clears.append((t_s, alarm))
                if self.on_clear is not None:
                    self.on_clear(alarm, t_s)
            return
        if key in self._open:
            return     # the same episode, heard again (a repeated frame)
        alarm = {"t_s": float(t_s), "id": key[1], "kind": key[2], "node": key[0],
                 "vehicle": None if extended else self.vehicle_of(fid), "heard_by": self.node}
        self._open[key] = alarm
        self.alarms.append(alarm)
        if self.on_alarm is not None:
            self.on_alarm(alarm)

    def stats(self) -> dict:
        return {"heard": len(self.alarms), "cleared": len(self.clears), "ignored": self.ignored}


def connect(detector, listener: AlarmListener, sender: AlarmSender, policy, *,
            said: Callable[[dict], None], heard: Callable[[dict], None]) -> None:
    """One node's alarms, both ways: its detector's episodes go out through sender and to
    its policy (nodes.ids.DegradationPolicy), the ones listener hears go to its policy;
    said(alarm) / heard(alarm) log each as it starts."""

    def own_raised(alarm):
        said(alarm)
        sender.raised(alarm)
        policy.on_alarm(alarm)

    def own_cleared(alarm, t_s):
        sender.cleared(alarm, t_s)
        policy.on_clear(alarm, t_s)

    def other_raised(alarm):
        heard(alarm)
        policy.on_alarm(alarm)

    detector.on_alarm, detector.on_clear = own_raised, own_cleared
    listener.on_alarm, listener.on_clear = other_raised, policy.on_clear


__all__ = ["AlarmListener", "AlarmSender", "connect", "reporter_node"]
