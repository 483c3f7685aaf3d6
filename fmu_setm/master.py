"""Fixed-step co-simulation master: plant FMUs through fmpy, ECUs and an actuator
gateway on a python-can bus, every frame logged in candump format.

Order within one step at t_k (Gauss-Seidel on the bus, as in a real car):
  1. sensors: each plant FMU's outputs at t_k;
  2. every ECU drains the frames already on the bus (sent at t < t_k), then evaluates
     its trigger and, on an event, sends its actuator command and state broadcast
     stamped t_k (neighbours see them from t_{k+1});
  3. the gateway moves actuator frames into the plant FMUs' inputs (held until the
     next frame), the monitor logs every frame;
  4. every FMU steps from t_k to t_{k+1}.
"""

from __future__ import annotations

import shutil
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2Real, fmi2True, fmi2ValueReference, fmi2Warning

from can_bus.bus import interface_configured, open_bus, resolve_bus_config
from can_bus.interfaces.simbus import SimChannel
from can_bus.timing import frame_bits
from can_bus.codec import E2EReceiver, FrameCodec
from can_bus.dbc import actuator_frame_id
from can_bus.log import CandumpLogger
from models.build import PLANT_FMU_NAME, build_plant_fmu

from .config import Scenario, initial_position, initial_velocity, neighbours_of, reference_profile
from .controller import Bounds, Gains, Neighbour, VehicleLaw
from .ecu import Ecu, NeighbourEstimate
from .errors import SetmError
from .rbf import RbfConfig
from .trigger import Trigger, TriggerConfig

OUTPUTS = ("x_m", "y_m", "vx_mps", "vy_mps", "ax_mps2", "ay_mps2", "force_x_n", "force_y_n")
X, Y, VX, VY, AX, AY, FX, FY = range(len(OUTPUTS))


class PlantInstance:
    """One instance of the plant FMU, stepped through fmpy's FMU2Slave."""

    def __init__(self, unzipdir: str, md, name: str, start_values: dict):
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate()
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        reals = {k: v for k, v in start_values.items() if isinstance(v, float)}
        ints = {k: v for k, v in start_values.items() if isinstance(v, int)}
        if reals:
            self.fmu.setReal([self.vr[k] for k in reals], list(reals.values()))
        if ints:
            self.fmu.setInteger([self.vr[k] for k in ints], list(ints.values()))
        self.fmu.exitInitializationMode()
        self.in_vr = [self.vr["force_x_cmd_n"], self.vr["force_y_cmd_n"]]
        self.out_vr = [self.vr[k] for k in OUTPUTS]
        # The hot path calls the FMI functions that fmpy loaded (argtypes set by fmpy)
        # with value-reference and value buffers built once: fmpy's getReal/doStep
        # rebuild them and go through a logging wrapper on every call.
        self._component = self.fmu.component
        self._get_real = self.fmu.dll.fmi2GetReal
        self._do_step = self.fmu.dll.fmi2DoStep
        self._out_vr = (fmi2ValueReference * len(self.out_vr))(*self.out_vr)
        self._out_val = (fmi2Real * len(self.out_vr))()
        self._n_out = len(self.out_vr)

    def outputs(self) -> list[float]:
        status = self._get_real(self._component, self._out_vr, self._n_out, self._out_val)
        if status > fmi2Warning:
            raise FMICallException(function="fmi2GetReal", status=status)
        return self._out_val[:]

    def set_command(self, fx_n: float, fy_n: float) -> None:
        self.fmu.setReal(self.in_vr, [fx_n, fy_n])

    def step(self, t_s: float, dt_s: float) -> None:
        status = self._do_step(self._component, t_s, dt_s, fmi2True)
        if status > fmi2Warning:
            raise FMICallException(function="fmi2DoStep", status=status)

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()


@dataclass
class RunResult:
    scenario: Scenario
    t_s: np.ndarray                 # (n+1,) sample times
    plant: np.ndarray               # (n+1, N, len(OUTPUTS)) plant outputs
    z1: np.ndarray                  # (n+1, N, 2)
    z2: np.ndarray                  # (n+1, N, 2)
    v_star: np.ndarray              # (n+1, N, 2)
    events: np.ndarray              # (n+1, N) 1 where the ECU fired at that step
    frames: list = field(default_factory=list)   # (t_s, frame_id, data) of every frame on the bus
    bus_frames: int = 0
    ecu_stats: list = field(default_factory=list)
    receiver_stats: list = field(default_factory=list)
    gateway_stats: dict = field(default_factory=dict)
    bus_config: dict = field(default_factory=dict)
    log_path: Path | None = None
    fmu_path: Path | None = None
    neighbour_silences: list = field(default_factory=list)
    sim_stats: dict | None = None   # simbus only: transmissions, drops, queues


def build_laws(sc: Scenario) -> list[VehicleLaw]:
    c, k = sc.constraints, sc.controller
    bounds = Bounds(tuple(c.vx_mps), tuple(c.vy_mps), tuple(c.spacing_m), c.margin_mps)
    gains = Gains(k.k1_per_s, k.k2_per_s, k.kd_per_s, k.max_relative_speed_mps)
    rbf = RbfConfig(k.rbf.nodes_x, k.rbf.nodes_y, k.rbf.width_scale, k.rbf.gamma, k.rbf.sigma_leak_per_s)
    pinned = {p - 1 for p in sc.formation.pinned}
    laws = []
    for i, v in enumerate(sc.vehicles):
        nb = [Neighbour(j, sc.formation.edge_weight, tuple(sc.vehicles[j].offset_m)) for j in neighbours_of(sc, i)]
        laws.append(VehicleLaw(tuple(v.offset_m), nb, sc.formation.pinning_weight if i in pinned else 0.0,
                               v.mass_kg, gains, bounds, rbf))
    return laws


def initial_estimates(sc: Scenario, i: int) -> dict[int, NeighbourEstimate]:
    """The start-up exchange: what vehicle i's ECU knows of its neighbours at t = 0,
    keyed by their 1-based numbers."""
    out = {}
    for j in neighbours_of(sc, i):
        (xj, yj), (vxj, vyj) = initial_position(sc, j), initial_velocity(sc, j)
        out[j + 1] = NeighbourEstimate(0.0, xj, yj, vxj, vyj)
    return out


def trigger_config(sc: Scenario) -> TriggerConfig:
    t = sc.trigger
    return TriggerConfig(t.mode, t.delta1, t.delta2, t.eps, t.mu, t.fixed_delta, t.period_s)


def plant_start_values(sc: Scenario, i: int) -> dict:
    p, v = sc.plant, sc.vehicles[i]
    x0, y0 = initial_position(sc, i)
    vx0, vy0 = initial_velocity(sc, i)
    return {
        "mass_kg": float(v.mass_kg), "drag_area_m2": p.drag_area_m2,
        "air_density_kgpm3": p.air_density_kgpm3, "rolling_coeff": p.rolling_coeff,
        "lateral_damping_nspm": p.lateral_damping_nspm, "disturbance_n": p.disturbance_n,
        "disturbance_seed": int(sc.seed + i), "force_x_min_n": p.force_x_min_n,
        "force_x_max_n": p.force_x_max_n, "force_y_max_n": p.force_y_max_n,
        "x0_m": float(x0), "y0_m": float(y0), "vx0_mps": float(vx0), "vy0_mps": float(vy0),
        "substeps": int(p.substeps),
    }


IN_PROCESS = ("simbus", "virtual")


def bus_settings(sc: Scenario, bus_spec: tuple[str, str] | None) -> dict:
    """Where the frames go: --bus wins, then the scenario's [bus], then python-can's own
    configuration (CAN_INTERFACE, ~/.canrc, ...), else the in-process simulated bus
    `simbus` at [bus].bitrate_bps. An in-process bus without a channel name gets one of
    its own, so runs in one process never cross-talk."""
    interface, channel = (bus_spec if bus_spec else (sc.bus.interface or None, sc.bus.channel or None))
    try:
        if interface is None and not interface_configured():
            interface = "simbus"
        cfg = resolve_bus_config(interface, channel)
    except Exception as exc:  # python-can raises several types for a bad configuration
        raise SetmError("bus", f"cannot resolve the CAN bus configuration ({exc}); "
                               "check --bus, [bus] or CAN_INTERFACE/CAN_CHANNEL") from None
    if cfg["interface"] in IN_PROCESS and channel is None:
        cfg["channel"] = f"fmu-setm-{uuid.uuid4().hex[:8]}"
    if cfg["interface"] == "simbus":
        cfg["bitrate"] = sc.bus.bitrate_bps
        cfg["tx_queue_depth"] = sc.bus.tx_queue_depth
    return cfg


def ensure_fmu(fmu_dir: Path) -> Path:
    path = fmu_dir / PLANT_FMU_NAME
    if not path.is_file():
        fmu_dir.mkdir(parents=True, exist_ok=True)
        path = build_plant_fmu(fmu_dir)
    return path


def wall_clock_pacer(speed: float):
    """pace(t_s) sleeps until the wall clock has caught up with simulation time t_s at
    `speed` times real time, so a capture on a real bus shows the true timing."""
    if not speed > 0:
        raise SetmError("--realtime", f"the speed factor must be > 0 (got {speed})")
    t0 = time.perf_counter()

    def pace(t_s: float) -> None:
        ahead = t0 + t_s / speed - time.perf_counter()
        if ahead > 0:
            time.sleep(ahead)

    return pace


def run_scenario(sc: Scenario, out_dir: Path, *, fmu_dir: Path | None = None,
                 bus_spec: tuple[str, str] | None = None, progress=None,
                 realtime: float | None = None) -> RunResult:
    """Run the scenario; write bus.log into out_dir; return every sampled signal.
    realtime: pace the run to the wall clock at this speed factor (None: as fast as it
    can)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    fmu_path = ensure_fmu(fmu_dir or out_dir / "fmus")
    md = read_model_description(str(fmu_path))
    unzipdir = extract(str(fmu_path))
    n_veh = len(sc.vehicles)
    n = sc.n_steps
    dt = sc.step_s
    reference = reference_profile(sc)
    laws = build_laws(sc)
    codec = FrameCodec()
    cfg = bus_settings(sc, bus_spec)
    buses, plants = [], []
    log_path = out_dir / "bus.log"
    try:
        plants = [PlantInstance(unzipdir, md, v.name, plant_start_values(sc, i))
                  for i, v in enumerate(sc.vehicles)]
        named = (lambda name: {"node_name": name}) if cfg["interface"] == "simbus" else (lambda name: {})
        monitor = open_bus(**cfg, **named("monitor"))
        gateway = open_bus(**cfg, **named("GW"))
        buses += [monitor, gateway]
        sim = SimChannel.get(str(cfg["channel"])) if cfg["interface"] == "simbus" else None
        ecus = []
        for i, law in enumerate(laws):
            bus = open_bus(**cfg, **named(f"ECU_{i + 1}"))
            buses.append(bus)
            ecus.append(Ecu(i + 1, law, Trigger(trigger_config(sc)), bus, initial_estimates(sc, i), codec, reference,
                            sc.bus.state_timeout_s, sc.trigger.max_silence_s,
                            bus_time_is_simulation=cfg["interface"] in IN_PROCESS))
        gw_rx = E2EReceiver(codec)
        act_ids = {actuator_frame_id(i + 1): i for i in range(n_veh)}
        logger = CandumpLogger(log_path)
        t_arr = np.arange(n + 1) * dt
        # plain lists in the loop, arrays at the end: an append costs a tenth of a
        # numpy element assignment, and this loop runs n x N times
        plant_rows, err_rows, fired_at = [], [], []
        frames = []
        # an in-process bus is ours alone: nothing arrives unless one of our nodes sent
        # it, so receivers poll only when something can be there
        exclusive = cfg["interface"] in IN_PROCESS
        pending = True
        progress_every = max(n // 200, 1)
        pace = wall_clock_pacer(realtime) if realtime is not None else None
        for k in range(n + 1):
            t = k * dt
            if sim is not None:
                before = len(sim.stats.delivered)
                sim.advance(t)
                pending = len(sim.stats.delivered) != before
                if pending:
                    # commands delivered by t are at the plant's input for this step
                    _drain_gateway(gateway, gw_rx, act_ids, plants)
                    drain_monitor(monitor, logger, frames)
            outs = [p.outputs() for p in plants]
            errs = []
            fired_any = False
            for i, ecu in enumerate(ecus):
                o = outs[i]
                if pending or not exclusive:
                    ecu.receive(t, o[X])
                if ecu.step(t, o[X], o[Y], o[VX], o[VY]):
                    fired_at.append((k, i))
                    fired_any = True
                e = ecu.last_errors
                errs.append((e.z1, e.z2, e.v_star))
            plant_rows.append(outs)
            err_rows.append(errs)
            if sim is None:
                # python-can's virtual bus (and a real one) deliver at once
                if fired_any or not exclusive:
                    _drain_gateway(gateway, gw_rx, act_ids, plants)
                    drain_monitor(monitor, logger, frames, None if exclusive else t)
                pending = fired_any
            if pace is not None:
                pace(t)
            if k < n:
                for p in plants:
                    p.step(t, dt)
            if progress is not None and k % progress_every == 0:
                progress(k, n)
        plant_arr = np.array(plant_rows)
        if not np.isfinite(plant_arr).all():
            bad = int(np.nonzero(~np.isfinite(plant_arr).all(axis=(1, 2)))[0][0])
            raise FloatingPointError(f"non-finite plant output at t={bad * dt:.3f} s")
        errs_arr = np.array(err_rows)           # (n+1, N, 3, 2)
        events = np.zeros((n + 1, n_veh), dtype=np.int8)
        for k, i in fired_at:
            events[k, i] = 1
        if sim is None:
            # the last frames of the last step reach their receivers too
            if not exclusive:
                time.sleep(0.05)  # a real bus: let the kernel deliver the last frames
            _drain_gateway(gateway, gw_rx, act_ids, plants)
            drain_monitor(monitor, logger, frames, None if exclusive else n * dt)
            sim_stats = None
        else:
            # the run ends at t_end: frames still queued or on the wire stay there
            sim_stats = {
                "bitrate_bps": sim.bitrate_bps,
                "transmissions": list(sim.stats.delivered),
                "drops": dict(sim.stats.drops),
                "drops_by_id": dict(sim.stats.drops_by_id),
                "dropped_bits": sim.stats.dropped_bits,
                "pending_bits": sum(frame_bits(e[0], bytes(e[3].data)) for nd in sim.nodes for e in nd.tx_heap),
                "max_queue_depth": dict(sim.stats.max_queue_depth),
                "pending_at_end": sum(len(nd.tx_heap) for nd in sim.nodes) + (sim.in_flight is not None),
            }
        logger.stop()
        if progress is not None:
            progress(n, n)
        return RunResult(
            scenario=sc, t_s=t_arr, plant=plant_arr, z1=errs_arr[:, :, 0], z2=errs_arr[:, :, 1],
            v_star=errs_arr[:, :, 2], events=events, frames=frames, bus_frames=logger.frames_written,
            ecu_stats=[e.stats for e in ecus], receiver_stats=[e.rx.stats() for e in ecus],
            gateway_stats=gw_rx.stats(), bus_config=cfg, log_path=log_path, fmu_path=fmu_path,
            neighbour_silences=[(t_s, e.vehicle, j) for e in ecus for (t_s, j) in e.stats.silences],
            sim_stats=sim_stats)
    finally:
        for b in buses:
            b.shutdown()
        if cfg["interface"] == "simbus":
            SimChannel.discard(str(cfg["channel"]))
        for p in plants:
            p.close()
        shutil.rmtree(unzipdir, ignore_errors=True)


def _drain_gateway(bus, rx: E2EReceiver, act_ids: dict, plants: list) -> None:
    while True:
        msg = bus.recv(0.0)
        if msg is None:
            return
        i = act_ids.get(msg.arbitration_id)
        if i is None:
            continue
        dec = rx.receive(msg)
        if dec is None:
            continue  # dropped and counted by the receiver; the old command stays held
        # the FMU input holds the value until the next accepted frame
        plants[i].set_command(dec.values["force_x_n"], dec.values["force_y_n"])


def drain_monitor(bus, logger: CandumpLogger, frames: list, t_s: float | None = None) -> None:
    """Log every frame as the bus stamped it; keep (time, id, data) for the metrics in
    simulation time: the frame's own stamp on a simulated bus, else t_s, the simulation
    time at which the monitor read it (a real bus stamps with the kernel's clock)."""
    while True:
        msg = bus.recv(0.0)
        if msg is None:
            return
        logger.on_message_received(msg)
        frames.append((msg.timestamp if t_s is None else t_s, msg.arbitration_id, bytes(msg.data)))
