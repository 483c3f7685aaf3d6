"""Intrusion detection on the formation bus: spoofed ids, flooding, replays, bad MACs.

Three detectors, one list of alarms:

(a) spoofing: every node watches its own ids. On simbus, SocketCAN and python-can's
    virtual bus a node does not receive its own frames (unless receive_own_messages,
    and then python-can marks them is_rx False), so any frame with its own id that it
    receives was sent by someone else. The receive paths of the ECUs (and of any node
    that owns ids: the rig owns the sensor frames and the clock) call
    own_frame(node, msg, t_s) for every frame carrying one of their ids, and own_sent
    for every frame they send. What such a frame is depends on what it can prove
    (OwnFrameCheck, given the run's protection): a frame that passes the check every
    receiver makes (under secoc: a valid MAC and fresh, so only a key holder sent it;
    under e2e: a good CRC, which anyone can compute) is spoofing, raised at the first
    forged frame; one that fails it (a keyless forgery under secoc, a bit-flipped copy)
    is an auth_failure, and under secoc a genuine frame of the node's sent again a
    replay: the receivers refuse those, so they are reported, not acted on. A remote or
    error frame on an own id carries nothing to act on: dropped and counted
    (events["ignored_on_own_id"]). Without a protection (unit tests) every data frame is
    spoofing.
(b) flooding: a per-id rate monitor over a sliding window of window_s (on_frame, called
    with the monitor's dispatch: it sees every frame on the bus). An id is flagged when
    more than limit * window_s + burst_frames of its frames fall in the window (a
    sender's queued backlog goes out back to back once the bus frees: burst_frames is
    its transmit queue's depth, [bus].tx_queue_depth in detector_from_scenario), limit being the
    id's expected maximum rate (expected_rates: the event-triggered ActuatorCmd_n and
    VehicleState_n fire at most once per step, the rig's sensor frames and clock once per
    step) capped at [security].max_rate_hz; an id outside the table (an id not in the
    DBC, a 29-bit id) may go up to max_rate_hz.
(c) replay and auth_failure: read from the receivers' `alarms` lists ((t_s, frame_id,
    kind) as can_bus.protection's receivers keep them), watch(name, receiver) once,
    poll(t_s) every step.

An alarm is a dict {t_s, id, kind, node, vehicle} (id as summary.json writes ids,
"0x082"; node: who saw it; vehicle: whose frame it is, None for an id of no vehicle),
raised once per episode of (id, kind): an episode ends when its hold-off passes without
another event of it (checked on every event and in poll), and a new event after that
is a new alarm. The hold-off is clear_after_s for an id's first episode of a kind and
doubles with every new one (a pulsed attacker keeps its alarm open longer each time).
on_alarm(alarm) and on_clear(alarm, t_s) are called at both ends.

What a run does on an alarm (DegradationPolicy, choose once, here). Nothing ends a
distrust within the run: the end of an episode means only that the attacker paused,
and an alarm frame's end (nodes.alarms) is the frame an attacker would forge first.
- spoofing or flooding of VehicleState_j, or of ActuatorCmd_j: every ECU that has j as
  a neighbour distrusts j (Ecu.distrust: keeps the spacing from its own sensors and the
  last trusted data) for the rest of the run. A forged command moves j whatever its
  controller says, so j's broadcast no longer says where j is going.
- spoofed ActuatorCmd_j on a bus whose frames are not authenticated (security mode none
  or e2e): the gateway ignores ActuatorCmd_j and puts j's actuator in its safe state at
  once (Gateway.distrust), for the rest of the run: it cannot know which command it
  took was forged. With SecOC the gateway's check already rejects forged commands, and
  ignoring j's real ones would hand the attacker a denial of service.
- replay and auth_failure: reported only; the receiver that raised them has already
  rejected the frames, so the data in use is still authentic.
- flooding of an id of no vehicle (0x000): nobody to distrust; the starved vehicles'
  own timeouts (state_timeout_s, command_timeout_s) take over.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Callable

from fmu_setm.can_bus.codec import ACTUATOR, STATE, FrameCodec
from fmu_setm.can_bus.frames import CLASSIC, FD, frame_kind
from fmu_setm.can_bus.dbc import (ALARM_KIND_CODES, CLOCK_FRAME_ID, RIG_NODE, actuator_frame_id, alarm_frame_id,
                         position_frame_id, state_frame_id, velocity_frame_id)

ALARM_KINDS = ALARM_KIND_CODES
DEFAULT_WINDOW_S = 0.1
DEFAULT_CLEAR_AFTER_S = 1.0
DEFAULT_MAX_RATE_HZ = 2000.0

# a receiver's alarm kinds (can_bus.protection) as the detector's; any other kind is a
# frame the receiver rejected as not authentic
_RECEIVER_KINDS = {"replay": "replay", "repeated": "replay", "stale": "replay", "freshness": "replay",
                   "wrong_sequence": "replay", "auth_failure": "auth_failure", "mac": "auth_failure",
                   "auth": "auth_failure", "crc": "auth_failure"}


def id_text(frame_id: int, extended: bool = False) -> str:
    """An id as summary.json writes ids: 0x082; 0x18DAF110 for a 29-bit one."""
    return f"0x{frame_id:08X}" if extended else f"0x{frame_id:03X}"


def id_of_text(text: str) -> tuple[int, bool]:
    """(frame id, extended) of an id as id_text writes it: three hex digits for an 11-bit
    id, eight for a 29-bit one."""
    return int(text, 16), len(text) > 5


def own_ids(node: str, n_vehicles: int) -> frozenset:
    """The 11-bit ids `node` sends: ECU_n its ActuatorCmd_n, VehicleState_n and IdsAlarm_n,
    the rig the sensor frames, RigClock and RigAlarm; the gateway and the monitor none."""
    if node.startswith("ECU_"):
        try:
            n = int(node[4:])
        except ValueError:
            return frozenset()
        return frozenset((actuator_frame_id(n), state_frame_id(n), alarm_frame_id(n)))
    if node == RIG_NODE or node.lower() == "rig":
        ids = {CLOCK_FRAME_ID, alarm_frame_id(0)}
        for n in range(1, n_vehicles + 1):
            ids.update((position_frame_id(n), velocity_frame_id(n)))
        return frozenset(ids)
    return frozenset()


def expected_rates(n_vehicles: int, step_s: float) -> dict[int, float]:
    """id -> the largest rate the run's own nodes send it at [Hz]: one frame per step for
    every id of the platoon (event-triggered frames fire at most once per step; the
    rig's sensors and clock go once per step; an alarm frame goes once per episode end,
    at most once per step)."""
    per_step_hz = 1.0 / step_s
    out = {}
    for n in range(1, n_vehicles + 1):
        for fid in (actuator_frame_id(n), state_frame_id(n), position_frame_id(n), velocity_frame_id(n),
                    alarm_frame_id(n)):
            out[fid] = per_step_hz
    out[CLOCK_FRAME_ID] = out[alarm_frame_id(0)] = per_step_hz
    return out


class OwnFrameCheck:
    """What a frame carrying a node's own id, read by that node, is (module docstring,
    (a)): kind(node, msg, t_s) -> "spoofing", "auth_failure", "replay", or None (not a
    data frame: nothing to act on). sent(node, msg, t_s): the node's own frames, so that
    under secoc a copy of one is a replay, not a key holder's forgery."""

    def __init__(self, protection):
        self.mode = protection.mode
        self.codec = protection.codec
        self._protection = protection
        self._secured = protection.secured_ids
        # node -> a receiver of its own secured frames: the ones it sent move its
        # freshness, so a copy of any of them is not fresh
        self._verifiers: dict[str, object] = {}

    def _verifier(self, node: str):
        rx = self._verifiers.get(node)
        if rx is None:
            rx = self._verifiers[node] = self._protection.receiver()
        return rx

    def sent(self, node: str, msg, t_s: float) -> None:
        if msg.arbitration_id in self._secured and not msg.is_extended_id:
            rx = self._verifier(node)
            rx.receive(msg, t_s)
            rx.alarms.clear()

    def kind(self, node: str, msg, t_s: float) -> str | None:
        k = frame_kind(msg)
        if k not in (CLASSIC, FD):
            return None
        if self.mode == "none":
            return "spoofing"
        fid = msg.arbitration_id
        if fid in self._secured:
            rx = self._verifier(node)
            replays = rx.replays
            dec = rx.receive(msg, t_s)
            rx.alarms.clear()
            if dec is not None:
                return "spoofing"
            return "replay" if rx.replays > replays else "auth_failure"
        try:
            n = self.codec.length_bytes(fid)
        except KeyError:
            return "auth_failure"
        dec = self.codec.decode(fid, bytes(msg.data)) if k == CLASSIC and len(msg.data) == n else None
        return "spoofing" if dec is not None and dec.crc_ok else "auth_failure"


class IntrusionDetector:
    def __init__(self, n_vehicles: int, *, step_s: float = 0.001, max_rate_hz: float = DEFAULT_MAX_RATE_HZ,
                 window_s: float = DEFAULT_WINDOW_S, clear_after_s: float = DEFAULT_CLEAR_AFTER_S,
                 burst_frames: int = 1, expected_rate_hz: dict[int, float] | None = None, codec: FrameCodec | None = None,
                 name: str = "monitor", bus_time_is_simulation: bool = True,
                 on_alarm: Callable[[dict], None] | None = None,
                 on_clear: Callable[[dict, float], None] | None = None):
        """max_rate_hz: [security].max_rate_hz; expected_rate_hz: id -> maximum rate
        (None: expected_rates(n_vehicles, step_s)); window_s: the rate monitor's window;
        clear_after_s: an episode ends after this long without its event; name: the
        node the rate monitor runs on (the alarms' node). A simulated bus stamps frames
        with simulation time; on a real bus a frame counts at the time it is read."""
        if not (window_s > 0 and clear_after_s > 0 and max_rate_hz > 0):
            raise ValueError("window_s, clear_after_s and max_rate_hz must be > 0")
        self.n_vehicles = n_vehicles
        self.max_rate_hz = float(max_rate_hz)
        self.window_s = float(window_s)
        self.clear_after_s = float(clear_after_s)
        self.burst_frames = int(burst_frames)
        self.expected_rate_hz = dict(expected_rates(n_vehicles, step_s) if expected_rate_hz is None
                                     else expected_rate_hz)
        self.codec = codec if codec is not None else FrameCodec()
        self.name = name
        self.bus_time_is_simulation = bus_time_is_simulation
        self.on_alarm = on_alarm
        self.on_clear = on_clear
        self.alarms: list[dict] = []
        # frames that were evidence, by alarm kind (not alarms: one episode has many)
        self.events: Counter = Counter()
        self._open: dict[tuple, list] = {}        # (id key, kind) -> [alarm, last event t_s, hold-off s]
        self._episodes: Counter = Counter()       # (id key, kind) -> episodes so far
        self._seen: dict[tuple, deque] = {}       # id key -> times in the window
        self._limit: dict[tuple, float] = {}      # id key -> frames allowed in the window
        self._own: dict[str, frozenset] = {}
        self._vehicle: dict[int, int | None] = {}
        self._receivers: list[list] = []          # [name, receiver, alarms read]
        self.own_check: OwnFrameCheck | None = None

    # ---- (a) spoofing ----

    def own_frame(self, node: str, msg, t_s: float, echoes: bool = False) -> bool:
        """node received msg at t_s; True (and an alarm) when msg carries one of node's
        own ids and is not its own echo: the caller should then drop it. echoes: node's
        bus was opened with receive_own_messages, so a frame with is_rx False is its own
        echo. Otherwise is_rx says nothing: python-can's socketcan clears it for every
        frame sent from the same host, the attacker's on vcan included, and every node
        of the package opens its bus without receive_own_messages."""
        if msg.is_extended_id:
            return False
        fid = msg.arbitration_id
        ids = self._own.get(node)
        if ids is None:
            ids = self._own[node] = own_ids(node, self.n_vehicles)
        if echoes and getattr(msg, "is_rx", True) is False:
            return False
        if fid not in ids:
            return False
        t = self._time(msg, t_s)
        kind = "spoofing" if self.own_check is None else self.own_check.kind(node, msg, t)
        if kind is None:
            self.events["ignored_on_own_id"] += 1
        else:
            self._event((fid, False), kind, t, node)
        return True

    def own_sent(self, node: str, msg, t_s: float) -> None:
        """node sent msg at t_s (its own frames, for the own-id check)."""
        if self.own_check is not None:
            self.own_check.sent(node, msg, self._time(msg, t_s))

    # ---- (b) flooding ----

    def on_frame(self, msg, t_s: float) -> None:
        """Every frame on the bus (the monitor's dispatch)."""
        ext = bool(msg.is_extended_id)
        key = (msg.arbitration_id, ext)
        t = self._time(msg, t_s)
        seen = self._seen.get(key)
        if seen is None:
            seen = self._seen[key] = deque()
            rate = self.max_rate_hz if ext else min(self.max_rate_hz,
                                                    self.expected_rate_hz.get(key[0], self.max_rate_hz))
            self._limit[key] = rate * self.window_s + self.burst_frames
        seen.append(t)
        lo = t - self.window_s
        while seen and seen[0] <= lo:
            seen.popleft()
        if len(seen) > self._limit[key]:
            self._event(key, "flooding", t, self.name)
        elif self._open:
            self._close_stale(t)

    def rate_hz(self, frame_id: int, extended: bool = False) -> float:
        """The rate of an id over the last window, as last seen [Hz]."""
        return len(self._seen.get((frame_id, extended), ())) / self.window_s

    # ---- (c) receivers' alarms ----

    def watch(self, name: str, receiver) -> None:
        """Read receiver.alarms ((t_s, frame_id, kind), appended by the receiver) on
        every poll; name: the receiving node ("GW", "ECU_2")."""
        self._receivers.append([name, receiver, 0])

    def poll(self, t_s: float) -> None:
        """Take the receivers' new alarms and end the episodes that have gone quiet;
        call it once per step."""
        for entry in self._receivers:
            name, receiver, done = entry
            alarms = getattr(receiver, "alarms", None) or ()
            if len(alarms) > done:
                for t_alarm, fid, kind in alarms[done:]:
                    # a receiver called without a time stamps None: it was read by now
                    self._event((int(fid), False), _RECEIVER_KINDS.get(str(kind), "auth_failure"),
                                t_s if t_alarm is None else float(t_alarm), name)
                entry[2] = len(alarms)
        if self._open:
            self._close_stale(t_s)

    # ---- episodes ----

    def _time(self, msg, t_s: float) -> float:
        return float(msg.timestamp) if self.bus_time_is_simulation else t_s

    def _event(self, key: tuple, kind: str, t_s: float, node: str) -> None:
        self.events[kind] += 1
        if self._open:
            self._close_stale(t_s)
        ep = self._open.get((key, kind))
        if ep is not None:
            ep[1] = max(ep[1], t_s)
            return
        fid, ext = key
        alarm = {"t_s": t_s, "id": id_text(fid, ext), "kind": kind, "node": node,
                 "vehicle": None if ext else self.vehicle_of(fid)}
        self._episodes[(key, kind)] += 1
        self._open[(key, kind)] = [alarm, t_s, self.hold_off_s(self._episodes[(key, kind)])]
        self.alarms.append(alarm)
        if self.on_alarm is not None:
            self.on_alarm(alarm)

    def hold_off_s(self, episode: int) -> float:
        """How long the episode-th (1-based) episode of an id and kind stays open after
        its last event [s]: clear_after_s, doubled for every episode before it (capped
        at 2**20 times)."""
        return self.clear_after_s * 2.0 ** min(episode - 1, 20)

    def _close_stale(self, t_s: float) -> None:
        stale = [k for k, (_, last, hold) in self._open.items() if t_s - last > hold]
        for k in stale:
            alarm, _, _ = self._open.pop(k)
            if self.on_clear is not None:
                self.on_clear(alarm, t_s)

    def open_episodes(self) -> list[dict]:
        """The alarms whose episode has not ended."""
        return [a for a, _, _ in self._open.values()]

    def vehicle_of(self, frame_id: int) -> int | None:
        """The vehicle whose frame frame_id is (ActuatorCmd_n, VehicleState_n, the rig's
        sensor frames of n), None for any other id."""
        if frame_id not in self._vehicle:
            dec = self.codec.decode(frame_id, b"")
            self._vehicle[frame_id] = dec.vehicle if dec is not None and dec.vehicle else None
        return self._vehicle[frame_id]

    def stats(self) -> dict:
        """Alarms by kind and the frames that were evidence, by kind."""
        return {"alarms": dict(Counter(a["kind"] for a in self.alarms)), "events": dict(self.events)}


class DegradationPolicy:
    """What the run does on an alarm (the module docstring): on_alarm / on_clear for an
    IntrusionDetector. ecus: objects with .vehicle, .neighbour_ids and
    distrust(j, t_s, reason) / trust(j, t_s); gateway: None or one with
    distrust(j, t_s, reason) / trust(j, t_s) (its ActuatorCmd_j ignored meanwhile);
    authenticated: the frames carry a MAC (security mode secoc)."""

    def __init__(self, ecus=(), gateway=None, *, authenticated: bool = False, codec: FrameCodec | None = None):
        self.ecus = list(ecus)
        self.gateway = gateway
        self.authenticated = authenticated
        self.codec = codec if codec is not None else FrameCodec()
        # (who, j) distrusted: once, for the rest of the run
        self._distrusted: set[tuple[str, int]] = set()
        self.actions: list[tuple[float, str, str, int]] = []   # (t_s, who, "distrust", j)
        self.cleared = 0                                       # episodes that ended (nothing trusted again)

    def _targets(self, alarm: dict) -> list[tuple[object, str]]:
        j = alarm["vehicle"]
        if j is None or alarm["kind"] not in ("spoofing", "flooding"):
            return []
        fid = int(alarm["id"], 16)
        dec = self.codec.decode(fid, b"")
        if dec is None or dec.kind not in (ACTUATOR, STATE):
            return []
        out = [(e, f"ECU_{e.vehicle}") for e in self.ecus if e.vehicle != j and j in e.neighbour_ids]
        if (dec.kind == ACTUATOR and alarm["kind"] == "spoofing" and not self.authenticated
                and self.gateway is not None and hasattr(self.gateway, "distrust")):
            out.append((self.gateway, "GW"))
        return out

    def on_alarm(self, alarm: dict) -> None:
        j, t = alarm["vehicle"], alarm["t_s"]
        reason = f"{alarm['kind']} of {alarm['id']}"
        for who, name in self._targets(alarm):
            if (name, j) not in self._distrusted:
                self._distrusted.add((name, j))
                who.distrust(j, t, reason)
                self.actions.append((t, name, "distrust", j))

    def on_clear(self, alarm: dict, t_s: float) -> None:
        """An episode ended: nothing is trusted again (the module docstring); counted."""
        self.cleared += 1

    def attach(self, detector: IntrusionDetector) -> IntrusionDetector:
        detector.on_alarm, detector.on_clear = self.on_alarm, self.on_clear
        return detector


def detector_from_scenario(sc, *, codec: FrameCodec | None = None, name: str = "monitor",
                           bus_time_is_simulation: bool = True, protection=None, **kwargs) -> IntrusionDetector:
    """The detector a scenario configures: [security].max_rate_hz, one frame per step
    for the platoon's ids, a backlog of [bus].tx_queue_depth frames; protection: the
    run's (can_bus.protection), which the own-id check proves frames with."""
    kwargs.setdefault("burst_frames", sc.bus.tx_queue_depth)
    det = IntrusionDetector(len(sc.vehicles), step_s=sc.step_s, max_rate_hz=sc.security.max_rate_hz,
                            codec=codec, name=name, bus_time_is_simulation=bus_time_is_simulation, **kwargs)
    if protection is not None:
        det.own_check = OwnFrameCheck(protection)
    return det


__all__ = ["ALARM_KINDS", "DegradationPolicy", "IntrusionDetector", "OwnFrameCheck", "detector_from_scenario", "expected_rates",
           "id_of_text", "id_text", "own_ids"]
