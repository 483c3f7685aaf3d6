"""One vehicle's ECU as its own process in a split run (the rig is sim.rig).

It is a slave of the rig's steps rather than a loop of its own: it wakes on its sensor
frames, learns the time from the clock frame before them (nodes.sensors.SensorReader),
and runs the same Ecu as every other runtime (Ecu.from_scenario) on the formation bus.
It also reads its neighbours' sensor frames (its radar/lidar of them), which the Ecu
uses for a silent or distrusted neighbour (degraded mode).

Fault campaigns and [security] (fmu_setm.faults, nodes.ids), as far as one ECU can see:
- its formation node is wrapped in RxFaults: it loses what plan.lost("ECU_n", ...) says
  and raises a spoofing alarm for every frame with one of its own ids it did not send
  (its kernel filters admit its own ids besides its neighbours' states for that),
  both at the simulation time it last learned from the rig's clock; TxFaults corrupts
  what it sends when the campaign says so;
- plan.silent(vehicle, t): it neither reads nor sends (its formation node is drained,
  as a dead controller's full mailbox drops frames) but keeps following the rig's clock;
- its own intrusion detector: own-id spoofing and its receiver's alarms (replay,
  auth_failure of its neighbours' states), each sent on the formation bus as its
  IdsAlarm_n frame when the episode starts and when it ends (nodes.alarms). Spoofing of
  a neighbour's id is seen only by that neighbour (only the owner tells a forged frame
  from its own) and flooding only by a node that reads every id (the rig): it hears
  their alarm frames (its neighbours' IdsAlarm_j and the rig's RigAlarm) and its
  DegradationPolicy, which holds only itself, distrusts a spoofed or flooding
  neighbour as the in-process run's does;
- SecOC frames are CAN FD: on SocketCAN the node opens with fd=True (fd_kwargs).
Its report (run_ecu's dict) carries its alarms, the alarms it heard, protection stats,
losses and distrusts.
"""

from __future__ import annotations

import sys
import time

from fmu_setm.can_bus.codec import FrameCodec

from ..errors import InputError
from ..faults import FaultPlan, RxFaults, TxFaults
from ..nodes.alarms import AlarmListener, AlarmSender, connect
from ..nodes.ecu import Ecu, ecu_filters
from ..nodes.ids import DegradationPolicy, detector_from_scenario
from ..nodes.security import protection_of
from ..nodes.sensors import SensorReader, sensor_filters
from ..scenario import initial_position, initial_velocity, neighbours_of
from .buses import open_node


def _say(log, text: str) -> None:
    print(text, file=log, flush=True)


def fd_kwargs(cfg: dict, protection) -> dict:
    """The extra open_node arguments of a formation-bus node (the rig's and the ECUs'):
    SecOC frames are CAN FD, and a SocketCAN socket carries them only when opened with
    fd=True (the interface too needs an MTU of 72: `ip link set vcan0 mtu 72`). Other
    interfaces take FD frames as they are (python-can's virtual bus) or refuse them."""
    if protection.mode == "secoc" and cfg.get("interface") == "socketcan":
        return {"fd": True}
    return {}


class _Tap:
    """The formation node with a listener on every frame that passes (the alarm frames
    the Ecu's own receive path ignores), at the simulation time of clock()."""

    def __init__(self, bus, on_frame, clock):
        self._bus = bus
        self._on_frame = on_frame
        self._clock = clock

    def recv(self, timeout=None):
        msg = self._bus.recv(timeout)
        if msg is not None:
            self._on_frame(msg, self._clock())
        return msg

    def __getattr__(self, name):
        return getattr(self._bus, name)


class _NotOwnEcho:
    """The formation node as the spoofing check needs it: this node never receives its own
    frames (python-can's receive_own_messages is off), so every frame it reads was sent
    by another node, and is marked is_rx True. python-can's socketcan sets is_rx False
    for every frame created on this host (MSG_DONTROUTE), which on vcan is every frame,
    the attacker's too: nodes.ids.own_frame would take them all for echoes."""

    def __init__(self, bus):
        self._bus = bus

    def recv(self, timeout=None):
        msg = self._bus.recv(timeout)
        if msg is not None:
            msg.is_rx = True
        return msg

    def __getattr__(self, name):
        return getattr(self._bus, name)


def run_ecu(sc, vehicle: int, *, bus: dict, sensor_bus: dict, idle_timeout_s: float = 10.0,
            log=sys.stderr, stop=None) -> dict:
    """One vehicle's controller until the rig's clock says the run is over (or the rig
    falls silent for idle_timeout_s, or stop(t_s), asked at every frame with the latest
    simulation time or None before the clock runs, says so), then returns its counts."""
    n_veh = len(sc.vehicles)
    if not 1 <= vehicle <= n_veh:
        raise InputError("vehicle", f"scenario {sc.name} has vehicles 1..{n_veh} (got {vehicle})")
    i = vehicle - 1
    codec = FrameCodec()
    name = f"ECU_{vehicle}"
    protection = protection_of(sc, codec)
    plan = FaultPlan.from_scenario(sc, codec)
    # kernel-side filters: an ECU reads only its neighbours' states and alarms and the
    # rig's alarm, so a busy bus cannot overflow its socket with frames it would discard;
    # and its own ids, which only someone else can have sent (spoofing)
    raw = open_node(bus, name, can_filters=ecu_filters(sc, vehicle), **fd_kwargs(bus, protection))
    try:
        # its own sensors, and its radar/lidar of its neighbours (degraded mode, nodes.ecu)
        watched = [j + 1 for j in neighbours_of(sc, i)]
        sensors = open_node(sensor_bus, f"ECU_{vehicle}-sensors", "sensor_bus",
                            can_filters=sensor_filters(vehicle, watched))
    except BaseException:
        raw.shutdown()
        raise
    try:
        # the simulation time this ECU last learned from the rig's clock: when its hooks
        # and its detector say a frame was read (a real bus stamps the kernel's clock)
        now = [0.0]
        clock = lambda: now[0]
        ids = detector_from_scenario(sc, codec=codec, name=name, bus_time_is_simulation=False,
                                     protection=protection)
        formation = RxFaults(_NotOwnEcho(raw), name, plan, ids, clock=clock)
        # the other nodes' alarm frames (nodes.alarms), checked as every frame it reads
        policy = DegradationPolicy([], None, authenticated=protection.mode == "secoc", codec=codec)
        heard = AlarmListener(protection.receiver(), codec, name, vehicle_of=ids.vehicle_of,
                              own_vehicle=vehicle)
        formation = _Tap(formation, heard.on_frame, clock)
        if plan.corrupts:
            formation = TxFaults(formation, plan, clock=clock)
        ecu = Ecu.from_scenario(sc, vehicle, formation, codec=codec, bus_time_is_simulation=False,
                                protection=protection)
        policy.ecus.append(ecu)
        ids.watch(name, ecu.rx)
        alarm_tx = AlarmSender(formation, protection.sender(name), codec, vehicle)
        connect(ids, heard, alarm_tx, policy,
                said=lambda a: _say(log, f"{name}: t={a['t_s']:.3f} s: {a['kind']} alarm on {a['id']}"),
                heard=lambda a: _say(log, f"{name}: t={a['t_s']:.3f} s: heard {a['node']}'s {a['kind']} alarm "
                                          f"on {a['id']}"))
        silent = plan.silent if plan.silences else None
        went_silent = None
        x0, y0 = initial_position(sc, i)
        vx0, vy0 = initial_velocity(sc, i)
        reader = SensorReader(vehicle, codec, x0, watched)
        t = None
        reported = 0
        ended = "rig clock said the run is over"
        _say(log, f"ECU_{vehicle}: up, neighbours {ecu.neighbour_ids}")
        # the start-up exchange: announce the initial state (the rig starts the clock when
        # every ECU has), again every second until the clock runs
        hello_at, waited = 0.0, 0.0
        while True:
            if t is None and time.monotonic() >= hello_at:
                ecu.announce(0.0, x0, y0, vx0, vy0)
                hello_at = time.monotonic() + 1.0
            msg = sensors.recv(0.5 if t is None else idle_timeout_s)
            if msg is None:
                waited += 0.5 if t is None else idle_timeout_s
                if waited >= idle_timeout_s and (t is not None or waited >= 10 * idle_timeout_s):
                    ended = f"rig silent for {waited:g} s"
                    break
                continue
            waited = 0.0
            if stop is not None and stop(t):
                ended = "stopped from outside"
                break
            event = reader.on_frame(msg)
            if event is None:
                continue
            what, value = event
            if what == "stop":
                break
            if what == "clock":
                t = value * sc.step_s
                now[0] = t
                continue
            if t is None:
                continue  # sensors before any clock: wait for the next step
            if silent is not None and silent(vehicle, t):
                # a dead controller: its formation frames pile up unread (drained, as a
                # full mailbox drops them); it sends nothing
                if went_silent is None:
                    went_silent = t
                    _say(log, f"{name}: t={t:.3f} s: silent (fault campaign)")
                while raw.recv(0.0) is not None:
                    pass
                continue
            ecu.receive(t, value.x_m)
            ecu.step(t, value.x_m, value.y_m, value.vx_mps, value.vy_mps, reader.sensed)
            for when, j in ecu.stats.silences[reported:]:
                _say(log, f"ECU_{vehicle}: t={when:.3f} s: no state frame from vehicle {j} for "
                          f"{sc.bus.state_timeout_s:g} s; dropping it from the formation error")
            reported = len(ecu.stats.silences)
            ids.poll(t)
        result = {"vehicle": vehicle, "events": ecu.stats.events, "frames_sent": ecu.stats.frames_sent,
                  "silences": [{"t_s": a, "neighbour": b} for a, b in ecu.stats.silences],
                  # degraded mode: steps with a silent or distrusted neighbour, of those
                  # with one seen by its sensors, events fired for the safety window
                  "degraded": {"steps": ecu.stats.degraded_steps, "sensed_steps": ecu.stats.sensed_steps,
                               "events": ecu.stats.degraded_events},
                  "neighbour_frames": ecu.rx.stats(), "sensor_frames": reader.rx.stats(), "ended": ended,
                  "security_mode": protection.mode,
                  # the intrusion detector's alarms (nodes.ids: {t_s, id, kind, node, vehicle})
                  "alarms": [dict(a) for a in ids.alarms],
                  # the other nodes' alarm frames it heard (nodes.alarms), and its own sent
                  "alarms_heard": [dict(a) for a in heard.alarms],
                  "alarm_frames": {"sent": alarm_tx.sent, "refused": alarm_tx.refused} | heard.stats(),
                  "protection_stats": ecu.rx.stats(),
                  # what the campaign's hooks did here: this ECU's losses, bits it flipped
                  "fault_stats": plan.stats(),
                  "silent_from_s": went_silent,
                  "distrusts": [{"t_s": a, "neighbour": b, "why": c} for a, b, c in ecu.stats.distrusts],
                  # distrusts ended (none within a run since nodes.ids.DegradationPolicy trusts
                  # nobody again; kept so a report says so)
                  "trusts": [{"t_s": a, "neighbour": b} for a, b in ecu.stats.trusts]}
        _say(log, f"ECU_{vehicle}: stopped ({ended}); {ecu.stats.events} events")
        return result
    finally:
        raw.shutdown()
        sensors.shutdown()
