"""The in-process run: plant FMUs through fmpy, every ECU and the actuator gateway on one
python-can bus, every frame logged in candump format.

On the one stepper (sim.stepper), with two stages:
  - the bus: on simbus the medium runs to t_k and what it delivered by then reaches the
    gateway (commands at the plants' inputs for this step) and the monitor; on a bus
    that delivers at once (python-can's virtual, a real bus) the gateway and monitor
    read after the ECUs have sent, stamped t_k; then the gateway's safe state
    ([bus].command_timeout_s) for actuators whose ECU fell silent, from the plants'
    outputs at t_k (each vehicle's own sensors of itself and its neighbours);
  - the ECUs: each drains the state frames already on the bus (sent at t < t_k), then
    evaluates its trigger with its own sensors and, on an event, sends its actuator
    command and state broadcast stamped t_k (neighbours see them from t_{k+1}); a
    silent or distrusted neighbour it watches through its radar/lidar, the
    neighbour's plant outputs at t_k.
"""

from __future__ import annotations

import time
from array import array
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from fmu_setm.can_bus.codec import FrameCodec
from fmu_setm.can_bus.interfaces.simbus import SimChannel
from fmu_setm.can_bus.log import DEFAULT_LOG_EPOCH_S, log_epoch_problem
from fmu_setm.can_bus.dbc import GATEWAY_NODE

from ..errors import InputError, SimulationError
from ..fmi.build import ensure_plant_fmu
from ..nodes.ecu import Ecu, ecu_filters
from ..nodes.gateway import Gateway
from ..nodes.monitor import Monitor, dispatch
from ..faults import ATTACKER_NODE, AttackerStage, FaultPlan, RxFaults, TxFaults
from ..nodes.ids import DegradationPolicy, detector_from_scenario
from ..nodes.security import protection_of
from ..nodes.sensors import VX, VY, X, Y, RowsSensing
from ..results.record import RunResult
from ..scenario import reference_profile
from .buses import bus_settings, is_simulated, open_node
from .ecu_process import fd_kwargs
from .pacing import wall_clock_pacer
from .stepper import open_plants, outputs_array, run_steps


class BusStage:
    """The gateway, the monitor and the intrusion detector on the run's bus."""

    def __init__(self, cfg: dict, node, gateway: Gateway, monitor: Monitor, *, plan: FaultPlan | None = None,
                 detector=None):
        """plan: the fault campaign (the gateway loses what it makes it lose; the
        monitor sees the wire); detector: nodes.ids.IntrusionDetector, fed with every
        frame the monitor sees, and the gateway's own-id check."""
        self.node = node
        self.gateway = gateway
        self.monitor = monitor
        self.exclusive = is_simulated(cfg)
        self.sim = SimChannel.get(str(cfg["channel"])) if cfg["interface"] == "simbus" else None
        to_gateway = gateway.on_frame
        if plan is not None and plan.loses:
            def to_gateway(msg, t_s, _on=gateway.on_frame, _lost=plan.lost):
                if not _lost(GATEWAY_NODE, msg, t_s):
                    _on(msg, t_s)
        handlers = [to_gateway, monitor.on_frame]
        if detector is not None:
            handlers.append(detector.on_frame)
        self._handlers = tuple(handlers)
        # an in-process bus is ours alone: nothing arrives unless one of our nodes sent
        # it, so receivers poll only when something can be there
        self.pending = True
        self.fired_any = False

    def before(self, k: int, t_s: float) -> None:
        sim = self.sim
        if sim is None:
            return
        before = len(sim.stats.delivered)
        sim.advance(t_s)
        self.pending = len(sim.stats.delivered) != before
        if self.pending:
            dispatch(self.node, t_s, *self._handlers)
        # the safe state of actuators whose ECU went silent, for the step from t_k
        self.gateway.check_timeouts(t_s)

    def after(self, k: int, t_s: float, rows) -> None:
        if self.sim is None:
            # python-can's virtual bus (and a real one) deliver at once
            if self.fired_any or not self.exclusive:
                dispatch(self.node, t_s, *self._handlers)
            self.pending = self.fired_any
            self.fired_any = False
            self.gateway.check_timeouts(t_s)

    def finish(self, t_end_s: float) -> None:
        """The last frames of the last step reach their receivers too."""
        if self.sim is None:
            if not self.exclusive:
                time.sleep(0.05)  # a real bus: let the kernel deliver the last frames
            dispatch(self.node, t_end_s, *self._handlers)


class EcuStage:
    """Every ECU: read the bus, sample the sensors, fire or not."""

    # what is recorded of each ECU at every step, in this order
    SIGNALS = ("z1_x_m", "z1_y_m", "z2_x", "z2_y", "v_star_x_mps", "v_star_y_mps",
               "e_norm2", "z2_norm2", "w_norm")

    def __init__(self, ecus: list[Ecu], bus: BusStage, silent=None):
        """silent(vehicle, t_s): whether vehicle's (1-based) ECU is dead at t_s (a
        [[faults]] silent entry: it neither reads nor sends); None: never."""
        self.ecus = ecus
        self.bus = bus
        self.silent = silent
        # flat floats, SIGNALS per ECU per step (see run_steps on why)
        self.record = array("d")
        self.fired: list[tuple[int, int]] = []

    def after(self, k: int, t_s: float, rows) -> None:
        bus = self.bus
        poll = bus.pending or not bus.exclusive
        keep = self.record.extend
        # each ECU's radar/lidar of its neighbours: their plant outputs at t_k, read by
        # an ECU only for a silent or distrusted neighbour
        sensed = RowsSensing(rows)
        for i, ecu in enumerate(self.ecus):
            o = rows[i]
            if self.silent is not None and self.silent(ecu.vehicle, t_s):
                # a dead ECU: its controller's frames pile up unread (drained, as a
                # controller's full mailbox drops them); what it computed last stays
                while ecu.bus.recv(0.0) is not None:
                    pass
                self._keep(ecu)
                continue
            if poll:
                ecu.receive(t_s, o[X])
            if ecu.step(t_s, o[X], o[Y], o[VX], o[VY], sensed):
                self.fired.append((k, i))
                bus.fired_any = True
            e = ecu.last_errors
            keep(e.z1 + e.z2 + e.v_star + ecu.last_trigger + (ecu.law.net.norm,))

    def _keep(self, ecu: Ecu) -> None:
        e = ecu.last_errors
        self.record.extend(e.z1 + e.z2 + e.v_star + ecu.last_trigger + (ecu.law.net.norm,))

    def signals(self) -> dict[str, np.ndarray]:
        """name -> (n + 1, N) of every recorded signal, and the trigger's e_norm,
        threshold and sigma from the |e|^2 and |z2|^2 recorded."""
        arr = np.frombuffer(self.record, dtype=np.float64).reshape(-1, len(self.ecus), len(self.SIGNALS))
        out = {name: arr[:, :, j].copy() for j, name in enumerate(self.SIGNALS)}
        e2, z2n2 = out.pop("e_norm2"), out.pop("z2_norm2")
        cols = [ecu.trigger_signals(e2[:, i], z2n2[:, i]) for i, ecu in enumerate(self.ecus)]
        for j, name in enumerate(("e_norm", "threshold", "sigma")):
            out[name] = np.stack([c[j] for c in cols], axis=1)
        return out


def log_epoch_of(cfg: dict, log_epoch_s: float | None) -> float | None:
    """The epoch bus.log is stamped from on the bus of cfg (run_scenario's log_epoch_s):
    DEFAULT_LOG_EPOCH_S unless given on a simulated bus; None on a real one, whose log
    carries the kernel's clock (InputError if one was given, or for a bad one)."""
    if not is_simulated(cfg):
        if log_epoch_s is not None:
            raise InputError("log_epoch_s", f"only a simulated bus's log takes an epoch; on "
                                            f"{cfg['interface']}:{cfg.get('channel')} frames carry the kernel's clock")
        return None
    log_epoch_s = DEFAULT_LOG_EPOCH_S if log_epoch_s is None else float(log_epoch_s)
    problem = log_epoch_problem(log_epoch_s)
    if problem:
        raise InputError("log_epoch_s", problem)
    return log_epoch_s


def run_scenario(sc, out_dir: Path, *, fmu_dir: Path | None = None, bus_spec: tuple[str, str] | None = None,
                 progress=None, realtime: float | None = None, log_epoch_s: float | None = None,
                 protection=None, plan: FaultPlan | None = None) -> RunResult:
    """Run the scenario; write bus.log into out_dir; return every sampled signal.
    protection, plan: the scenario's (nodes.security.protection_of, FaultPlan), where the
    caller checked them already (None: made here).
    realtime: pace the run to the wall clock at this speed factor (None: as fast as it
    can). log_epoch_s: on a simulated bus, bus.log is stamped with simulation time plus
    this (None: DEFAULT_LOG_EPOCH_S); a real bus's log carries the kernel's clock, so
    there it must stay None. The result's bus_config records the epoch used
    (bus_config["log_epoch_s"], None on a real bus)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    fmu_path = ensure_plant_fmu(fmu_dir or out_dir / "fmus")
    n, dt, n_veh = sc.n_steps, sc.step_s, len(sc.vehicles)
    cfg = bus_settings(sc, bus_spec)
    simulated = is_simulated(cfg)
    log_epoch_s = log_epoch_of(cfg, log_epoch_s)
    log_path = out_dir / "bus.log"
    pace = wall_clock_pacer(realtime) if realtime is not None else None
    with ExitStack() as stack:
        if cfg["interface"] == "simbus":
            stack.callback(SimChannel.discard, str(cfg["channel"]))
        plants = open_plants(stack, sc, fmu_path)
        codec = FrameCodec()
        protection = protection if protection is not None else protection_of(sc, codec)
        plan = plan if plan is not None else FaultPlan.from_scenario(sc, codec)
        ids = detector_from_scenario(sc, codec=codec, bus_time_is_simulation=simulated, protection=protection)
        fd = fd_kwargs(cfg, protection)   # SecOC's CAN FD frames on a SocketCAN socket
        node = open_node(cfg, "monitor", **fd)
        stack.callback(node.shutdown)
        # the actuators' own sensors for their safe state: the plants' outputs now (read
        # only while an actuator is in it)
        readers = [p.outputs for p in plants]
        gateway = Gateway.from_scenario(sc, lambda i, fx, fy: plants[i].set_command(fx, fy), codec=codec,
                                        sense=lambda: [read() for read in readers], protection=protection)
        monitor = Monitor(log_path, bus_time_is_simulation=simulated, log_epoch_s=log_epoch_s or 0.0)
        stack.callback(monitor.stop)
        ecus = []
        # one profile for every ECU: each asks for the same instant in a step, and the
        # profile keeps its last answer
        reference = reference_profile(sc)
        for i in range(n_veh):
            name = f"ECU_{i + 1}"
            # the ECU reads only what is for it (nodes.ecu.ecu_filters; on simbus applied
            # where the channel delivers, so a platoon's frames are not copied to every
            # node), unless a campaign loses frames at receivers: each loss draws for every
            # frame a receiver is handed, and those draws are the campaign's recorded stream
            filters = None if plan.loses else ecu_filters(sc, i + 1)
            ecu_bus = open_node(cfg, name, can_filters=filters, **fd)
            stack.callback(ecu_bus.shutdown)
            # each ECU watches its own ids (a frame of its own it did not send: spoofing)
            # and loses what the campaign makes it lose; corruption is on the wire
            ecu_bus = RxFaults(ecu_bus, name, plan, ids)
            if plan.corrupts:
                ecu_bus = TxFaults(ecu_bus, plan)
            ecus.append(Ecu.from_scenario(sc, i + 1, ecu_bus, codec=codec, bus_time_is_simulation=simulated,
                                          protection=protection, reference=reference))
            ids.watch(name, ecus[-1].rx)
        ids.watch(GATEWAY_NODE, gateway.rx)
        DegradationPolicy(ecus, gateway, authenticated=protection.mode == "secoc", codec=codec).attach(ids)
        bus = BusStage(cfg, node, gateway, monitor, plan=plan, detector=ids)
        ecu_stage = EcuStage(ecus, bus, plan.silent if plan.silences else None)
        stages = [ecu_stage, bus]
        attacker = None
        if plan.has_attacker:
            attacker_node = open_node(cfg, ATTACKER_NODE, **fd)
            stack.callback(attacker_node.shutdown)
            attacker = AttackerStage(plan, attacker_node, protection.sender, codec,
                                     bus_time_is_simulation=simulated, tx_queue_depth=sc.bus.tx_queue_depth)
            stages.append(attacker)
        stages.append(_DetectorStage(ids))
        # the ECUs act on the samples before the bus stage reads what they sent
        rows = run_steps(plants, n, dt, stages, pace=pace, progress=progress)
        bus.finish(n * dt)
        plant = outputs_array(rows, n_veh)
        if not np.isfinite(plant).all():
            bad = int(np.nonzero(~np.isfinite(plant).all(axis=(1, 2)))[0][0])
            raise SimulationError("plant", f"non-finite plant output at t={bad * dt:.3f} s")
        recorded = ecu_stage.signals()
        errs = {name: np.stack([recorded[f"{name}_{a}"] for a in axes], axis=2)
                for name, axes in (("z1", ("x_m", "y_m")), ("z2", ("x", "y")), ("v_star", ("x_mps", "y_mps")))}
        sim_stats = _sim_stats(bus.sim) if bus.sim is not None else None
        frames_written = monitor.frames_written
        monitor.stop()
        if progress is not None:
            progress(n, n)
        return RunResult(
            scenario=sc, t_s=np.arange(n + 1) * dt, plant=plant, z1=errs["z1"], z2=errs["z2"],
            v_star=errs["v_star"], fired=events_array(ecu_stage.fired, n, n_veh),
            applied=events_array(applied_steps(gateway, dt), n, n_veh),
            frames=monitor.frames, frame_formats=monitor.load_frames(), bus_frames=frames_written,
            ecu_stats=[e.stats for e in ecus], receiver_stats=[e.rx.stats() for e in ecus],
            gateway_stats=gateway.stats(), bus_config=dict(cfg, log_epoch_s=log_epoch_s),
            log_path=log_path, fmu_path=fmu_path,
            neighbour_silences=[(t_s, e.vehicle, j) for e in ecus for (t_s, j) in e.stats.silences],
            sim_stats=sim_stats,
            ecu_signals={name: recorded[name] for name in ("e_norm", "threshold", "sigma", "w_norm")},
            security_mode=protection.mode, alarms=list(ids.alarms), safe_states=list(gateway.transitions),
            degraded=[(t, e.vehicle, j, "silent") for e in ecus for t, j in e.stats.silences]
            + [(t, e.vehicle, j, why) for e in ecus for t, j, why in e.stats.distrusts],
            protection_stats={GATEWAY_NODE: gateway.rx.stats()} | {f"ECU_{e.vehicle}": e.rx.stats() for e in ecus},
            fault_stats=plan.stats() | {"plan": plan.describe()}
            | ({"attacker": attacker.stats()} if attacker is not None else {}))


class _DetectorStage:
    """The intrusion detector's per-step work: the receivers' alarms, episodes ending."""

    def __init__(self, detector):
        self.detector = detector

    def after(self, k: int, t_s: float, rows) -> None:
        self.detector.poll(t_s)


def applied_steps(gateway: Gateway, step_s: float) -> list[tuple[int, int]]:
    return [(int(round(t_s / step_s)), i) for t_s, i in gateway.applied]


def events_array(events: list[tuple[int, int]], n_steps: int, n_vehicles: int) -> np.ndarray:
    """(n+1, N) int8: 1 at each (step, vehicle) listed."""
    out = np.zeros((n_steps + 1, n_vehicles), dtype=np.int8)
    for k, i in events:
        if 0 <= k <= n_steps:
            out[k, i] = 1
    return out


def _sim_stats(sim: SimChannel) -> dict:
    # the run ends at t_end: frames still queued or on the wire stay there
    return {
        "bitrate_bps": sim.bitrate_bps,
        "transmissions": list(sim.stats.delivered),
        "drops": dict(sim.stats.drops),
        "drops_by_id": dict(sim.stats.drops_by_id),
        "dropped_bits": sim.stats.dropped_bits,

        "dropped_s": sim.stats.dropped_s,
        "data_bitrate_bps": sim.data_bitrate_bps,
        "sent_by_kind": dict(sim.stats.sent_by_kind),
        "rejected_by_kind": dict(sim.stats.rejected_by_kind),
        # queued, and the frame on the wire (not delivered by t_end, so not carried)
        "pending_bits": sim.pending_bits(),
        "pending_s": sim.pending_s(),
        "max_queue_depth": dict(sim.stats.max_queue_depth),
        "pending_at_end": sum(len(nd.tx_heap) for nd in sim.nodes) + (sim.in_flight is not None),
    }
