"""The rig of a hardware-in-the-loop-style split: plant FMUs, the actuator gateway, the
sensors and the simulation clock, sharing nothing with the ECUs but CAN buses.

The rig is the time master, on the one stepper (sim.stepper). Every step it applies the
actuator commands that have arrived on the formation bus (the gateway, with its safe
state after command_timeout_s), logs every formation frame (the monitor), then sends a
RigClock frame and every vehicle's sensor frames on the sensor channel (its own channel,
so the formation bus holds only the event-triggered traffic), paced to the wall clock.
Each ECU is its own process (sim.ecu_process).

Fault campaigns ([[faults]], fmu_setm.faults) and the [security] section run here as
in the in-process run (sim.run), split by who can do what:
- the rig's gateway checks frames with the scenario's protection (nodes.security) and
  loses what plan.lost("GW", ...) says, at the simulation time it reads them;
- the attacker ("ATTACKER", faults.AttackerStage) is a node of the rig on the formation
  bus, a stage after the rig's own: it hears the bus on its own node and sends at the
  rig's simulation time (forged states from the plants' true outputs);
- the rig's intrusion detector (nodes.ids) sees every formation frame the monitor reads
  (flooding, at the simulation time read) and the gateway's receiver alarms (replay,
  auth_failure), and sends each episode's start and end as a RigAlarm frame
  (nodes.alarms), on which the ECUs distrust a flooding neighbour. Spoofing is seen only
  by the owner of the id (an ECU process, sim.ecu_process), which sends it as its
  IdsAlarm_n frame: the rig hears it and its DegradationPolicy acts on the gateway as
  the in-process run's does (under e2e ActuatorCmd_n is ignored, so the actuator goes
  to its safe state rather than obey a forger; under secoc the gateway's own check
  refuses forgeries). The heard alarms join the rig's own in the result;
- silent ECUs and receiver losses at the ECUs are the ECU processes' own.
After the run, ecu_reports() (when given) returns what the ECU processes reported
(sim.ecu_process.run_ecu's dicts): their alarms (which then stand for the alarm frames
heard from them: the ECU's own clock stamps them), protection stats, losses and degraded
neighbours join the result.
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from fmu_setm.can_bus.codec import FrameCodec
from fmu_setm.can_bus.dbc import GATEWAY_NODE, RIG_NODE, actuator_frame_id, ecu_node, state_frame_id

from ..faults import ATTACKER_NODE, AttackerStage, FaultPlan
from ..fmi.build import ensure_plant_fmu
from ..nodes.alarms import AlarmListener, AlarmSender, connect
from ..nodes.gateway import Gateway
from ..nodes.ids import DegradationPolicy, detector_from_scenario
from ..nodes.monitor import Monitor, dispatch
from ..nodes.security import protection_of
from ..nodes.sensors import SensorPublisher
from ..results.record import RunResult
from .buses import open_node
from .ecu_process import fd_kwargs
from .pacing import wall_clock_pacer
from .run import applied_steps, events_array
from .stepper import open_plants, outputs_array, run_steps


def _say(log, text: str) -> None:
    print(text, file=log, flush=True)


class _SendLog:
    """A bus whose send() also counts what went out, (id, data) -> frames: the attacker's
    node, so the rig can tell its frames from the ECUs' in the log."""

    def __init__(self, bus):
        self._bus = bus
        self.sent: Counter = Counter()

    def send(self, msg, timeout=None):
        out = self._bus.send(msg, timeout)
        self.sent[(msg.arbitration_id, bytes(msg.data))] += 1
        return out

    def __getattr__(self, name):
        return getattr(self._bus, name)


class RigStage:
    def __init__(self, formation, gateway: Gateway, monitor: Monitor, publisher: SensorPublisher, *,
                 plan: FaultPlan | None = None, detector=None, alarms: AlarmListener | None = None):
        """plan: the fault campaign (the gateway loses what it says); detector:
        nodes.ids.IntrusionDetector, fed with every frame the monitor reads; alarms: the
        listener of the ECUs' alarm frames (it loses what the gateway loses: one node)."""
        self.formation = formation
        self.gateway = gateway
        self.monitor = monitor
        self.publisher = publisher
        if alarms is None:
            to_gateway = gateway.on_frame
        else:
            def to_gateway(msg, t_s, _on=gateway.on_frame, _alarm=alarms.on_frame):
                _on(msg, t_s)
                _alarm(msg, t_s)
        if plan is not None and plan.loses:
            def to_gateway(msg, t_s, _on=to_gateway, _lost=plan.lost):
                if not _lost(GATEWAY_NODE, msg, t_s):
                    _on(msg, t_s)
        handlers = [monitor.on_frame, to_gateway]
        if detector is not None:
            handlers.append(detector.on_frame)
        self._handlers = tuple(handlers)

    def before(self, k: int, t_s: float) -> None:
        dispatch(self.formation, t_s, *self._handlers)
        self.gateway.check_timeouts(t_s)

    def after(self, k: int, t_s: float, rows) -> None:
        self.publisher.publish(k, t_s, rows)


class _DetectorStage:
    """The detector's per-step work: the gateway's receiver alarms, episodes ending."""

    def __init__(self, detector):
        self.detector = detector

    def after(self, k: int, t_s: float, rows) -> None:
        self.detector.poll(t_s)


def wait_for_ecus(formation, monitor: Monitor, n_vehicles: int, timeout_s: float) -> set[int]:
    """The start-up exchange: the clock starts when every ECU has announced itself with a
    state frame (or after timeout_s). Returns the 0-based vehicles heard."""
    heard: set[int] = set()
    state_ids = {state_frame_id(i + 1): i for i in range(n_vehicles)}
    deadline = time.monotonic() + timeout_s
    while len(heard) < n_vehicles and time.monotonic() < deadline:
        msg = formation.recv(0.2)
        if msg is None:
            continue
        monitor.on_frame(msg, 0.0)
        if msg.arbitration_id in state_ids:
            heard.add(state_ids[msg.arbitration_id])
    return heard


def frames_by_sender(frames, attacker_sent: Counter, n_vehicles: int) -> dict[str, dict[str, int]]:
    """sender -> {id text: frames} of the frames the monitor kept: a frame the attacker
    sent (the same id and data; its counter, freshness and MAC make a genuine frame with
    the same bytes practically impossible under secoc, and under e2e its forces differ)
    is the attacker's, an ActuatorCmd_n or VehicleState_n otherwise ECU_n's, any other id
    "unknown" (a real bus names no senders; the rig knows its attacker's frames only)."""
    owner = {}
    for n in range(1, n_vehicles + 1):
        owner[actuator_frame_id(n)] = owner[state_frame_id(n)] = ecu_node(n)
    left = Counter(attacker_sent)
    out: dict[str, Counter] = {}
    for _, fid, data in frames:
        key = (fid, bytes(data))
        if left[key] > 0:
            left[key] -= 1
            who = ATTACKER_NODE
        else:
            who = owner.get(fid, "unknown")
        out.setdefault(who, Counter())[fid] += 1
    return {who: {f"0x{fid:03X}": n for fid, n in sorted(c.items())} for who, c in sorted(out.items())}


def merge_ecu_reports(reports, n_vehicles: int) -> dict:
    """What the ECU processes reported, as the RunResult holds it: alarms, protection
    stats per "ECU_n", receiver stats per vehicle, losses per receiver, degraded
    neighbours (t_s, vehicle, neighbour, why). reports: vehicle (1-based) -> the dict
    sim.ecu_process.run_ecu returned, or None for an ECU that reported nothing."""
    out = {"alarms": [], "protection_stats": {}, "receiver_stats": [{} for _ in range(n_vehicles)],
           "lost_by_receiver": Counter(), "degraded": [], "reported": []}
    for v, rep in sorted((reports or {}).items()):
        if not rep or not 1 <= int(v) <= n_vehicles:
            continue
        v = int(v)
        out["reported"].append(v)
        out["alarms"].extend(rep.get("alarms", []))
        if rep.get("protection_stats") is not None:
            out["protection_stats"][ecu_node(v)] = rep["protection_stats"]
        out["receiver_stats"][v - 1] = rep.get("neighbour_frames") or {}
        out["lost_by_receiver"].update((rep.get("fault_stats") or {}).get("lost_by_receiver", {}))
        out["degraded"] += [(s["t_s"], v, s["neighbour"], "silent") for s in rep.get("silences", [])]
        out["degraded"] += [(d["t_s"], v, d["neighbour"], d["why"]) for d in rep.get("distrusts", [])]
    return out


def report_file(folder: Path, vehicle: int) -> Path:
    """Where ECU `vehicle` writes its report for a rig that reads a folder of them
    (fmu-setm ecu --report FOLDER/ecu_N.json)."""
    return Path(folder) / f"ecu_{vehicle}.json"


def reports_from_folder(folder: Path, n_vehicles: int, *, wait_s: float, log=sys.stderr):
    """An ecu_reports callable for run_rig: waits up to wait_s (wall clock) for every
    vehicle's report_file written since this call (an older file is a previous run's),
    then returns {vehicle: its dict, or None when absent or unreadable}."""
    import json
    since = time.time()

    def fresh(v: int) -> bool:
        path = report_file(folder, v)
        try:
            return path.stat().st_mtime >= since - 1.0
        except OSError:
            return False

    def read() -> dict:
        deadline = time.monotonic() + wait_s
        while not all(fresh(v) for v in range(1, n_vehicles + 1)) and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(0.2)      # a report seen is being written: let its writer finish
        out = {}
        for v in range(1, n_vehicles + 1):
            path = report_file(folder, v)
            if not fresh(v):
                _say(log, f"rig: no report of ECU_{v} in {folder} after {wait_s:g} s (expected {path.name})")
                out[v] = None
                continue
            try:
                out[v] = json.loads(path.read_text(encoding="utf-8"))
            except (OSError, UnicodeDecodeError, ValueError) as exc:
                _say(log, f"rig: the report {path} cannot be read ({exc}); left out")
                out[v] = None
        return out

    return read


def run_rig(sc, out_dir: Path, *, bus: dict, sensor_bus: dict, speed: float,
            fmu_dir: Path | None = None, command_timeout_s: float = 1.0, start_delay_s: float = 0.2,
            start_timeout_s: float = 300.0, drop=(), log=sys.stderr, ecu_reports=None) -> RunResult:
    """Run the plants; return what the in-process run returns (z1/z2 are the ECUs' and
    unknown here: NaN; which steps the ECUs fired at too: None). drop: (frame_id, from_s,
    to_s) windows in which the gateway loses that frame, to test what the ECUs and the
    plant do without it. The scenario's [security] and [[faults]] run as the module
    docstring says. ecu_reports: None, or a callable called once the clock has stopped
    that returns {vehicle (1-based): what its ECU process reported, or None} (it may
    wait for them); their alarms, stats and degraded neighbours join the result."""
    out_dir.mkdir(parents=True, exist_ok=True)
    fmu_path = ensure_plant_fmu(fmu_dir or out_dir / "fmus")
    n, dt, n_veh = sc.n_steps, sc.step_s, len(sc.vehicles)
    pace = wall_clock_pacer(speed)
    say = lambda text: _say(log, "rig: " + text)
    with ExitStack() as stack:
        plants = open_plants(stack, sc, fmu_path)
        codec = FrameCodec()
        protection = protection_of(sc, codec)
        plan = FaultPlan.from_scenario(sc, codec)
        fd = fd_kwargs(bus, protection)
        formation = open_node(bus, "rig", **fd)
        stack.callback(formation.shutdown)
        sensors = open_node(sensor_bus, "rig-sensors", "sensor_bus")
        stack.callback(sensors.shutdown)
        monitor = Monitor(out_dir / "bus.log", bus_time_is_simulation=False)
        stack.callback(monitor.stop)
        # the actuators' own sensors for their safe state: the plants' outputs now (the
        # rig reads them only while an actuator is in it)
        readers = [p.outputs for p in plants]
        gateway = Gateway.from_scenario(sc, lambda i, fx, fy: plants[i].set_command(fx, fy), codec=codec,
                                        drop=drop, command_timeout_s=command_timeout_s, say=say,
                                        sense=lambda: [read() for read in readers], protection=protection)
        # frames are counted at the simulation time the rig reads them (a real bus's
        # stamps are the kernel's clock)
        ids = detector_from_scenario(sc, codec=codec, name="rig", bus_time_is_simulation=False,
                                     protection=protection)
        ids.watch(GATEWAY_NODE, gateway.rx)
        policy = DegradationPolicy((), gateway, authenticated=protection.mode == "secoc", codec=codec)
        # its own alarms go out as RigAlarm frames; the ECUs' come in as IdsAlarm_n
        alarm_tx = AlarmSender(formation, protection.sender(RIG_NODE), codec, 0)
        alarm_rx = AlarmListener(protection.receiver(), codec, RIG_NODE, vehicle_of=ids.vehicle_of, own_vehicle=0)
        connect(ids, alarm_rx, alarm_tx, policy,
                said=lambda a: say(f"t={a['t_s']:.3f} s: {a['kind']} alarm on {a['id']} at {a['node']}"),
                heard=lambda a: say(f"t={a['t_s']:.3f} s: {a['node']} reports a {a['kind']} alarm on {a['id']}"))
        publisher = SensorPublisher(sensors, codec)
        stages = [RigStage(formation, gateway, monitor, publisher, plan=plan, detector=ids, alarms=alarm_rx)]
        attacker = attacker_node = None
        if plan.has_attacker:
            attacker_node = _SendLog(open_node(bus, ATTACKER_NODE, **fd))
            stack.callback(attacker_node.shutdown)
            # its own node is its ear (replays): it hears what the bus delivered by the
            # time its stage runs, after the rig's has read the bus for this step
            attacker = AttackerStage(plan, attacker_node, protection.sender, codec, bus_time_is_simulation=False,
                                     tx_queue_depth=sc.bus.tx_queue_depth, listen="node")
            stages.append(attacker)
        stages.append(_DetectorStage(ids))
        say(f"{n_veh} plants, {n} steps of {dt * 1000:g} ms at {speed:g} x real time; "
            f"formation bus {bus['interface']}:{bus['channel']}, sensors on "
            f"{sensor_bus['interface']}:{sensor_bus['channel']}; security {protection.mode}"
            + (" (CAN FD)" if fd else ""))
        for line in plan.describe():
            say(line)
        heard = wait_for_ecus(formation, monitor, n_veh, start_timeout_s)
        missing = [sc.vehicles[i].name for i in range(n_veh) if i not in heard]
        say("every ECU is up, clock starts" if not missing else
            f"no ECU for {', '.join(missing)} after {start_timeout_s:g} s; starting without")
        time.sleep(start_delay_s)
        pace = wall_clock_pacer(speed)
        rows = run_steps(plants, n, dt, stages, pace=pace)
        publisher.stop(n, n * dt)
        time.sleep(0.1)
        dispatch(formation, n * dt, monitor.on_frame)
        ids.poll(n * dt)
        frames_written = monitor.frames_written
        monitor.stop()
        reports = merge_ecu_reports(ecu_reports() if ecu_reports is not None else None, n_veh)
        # an ECU that reported: its alarms as its own clock stamped them; else as heard
        reported = {ecu_node(v) for v in reports["reported"]}
        from_ecus = reports["alarms"] + [a for a in alarm_rx.alarms if a["node"] not in reported]
        nan = np.full((n + 1, n_veh, 2), np.nan)
        say(f"done, {frames_written} frames on the formation bus"
            + (f", {gateway.dropped_on_request} lost at the gateway on request" if drop else "")
            + (f", {len(ids.alarms)} alarms at the rig" if ids.alarms else ""))
        fault_stats = plan.stats() | {"plan": plan.describe()}
        fault_stats["lost_by_receiver"] = dict(sorted((Counter(fault_stats["lost_by_receiver"])
                                                       + reports["lost_by_receiver"]).items()))
        if attacker is not None:
            fault_stats["attacker"] = attacker.stats()
        return RunResult(scenario=sc, t_s=np.arange(n + 1) * dt, plant=outputs_array(rows, n_veh), z1=nan, z2=nan,
                         v_star=nan, fired=None, applied=events_array(applied_steps(gateway, dt), n, n_veh),
                         frames=monitor.frames, frame_formats=monitor.load_frames(), bus_frames=frames_written,
                         receiver_stats=reports["receiver_stats"], gateway_stats=gateway.stats(),
                         bus_config=bus, log_path=out_dir / "bus.log", fmu_path=fmu_path,
                         neighbour_silences=[(t, v, j) for t, v, j, why in reports["degraded"] if why == "silent"],
                         security_mode=protection.mode,
                         alarms=sorted(ids.alarms + from_ecus, key=lambda a: a["t_s"]),
                         protection_stats={GATEWAY_NODE: gateway.rx.stats()} | reports["protection_stats"],
                         fault_stats=fault_stats,
                         frames_by_sender=(frames_by_sender(monitor.frames, attacker_node.sent, n_veh)
                                           if attacker_node is not None else None),
                         safe_states=list(gateway.transitions),
                         degraded=sorted(reports["degraded"]))
