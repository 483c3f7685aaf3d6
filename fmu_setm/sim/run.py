"""The in-process run: plant FMUs through fmpy, every ECU and the actuator gateway on one
python-can bus, every frame logged in candump format.

On the one stepper (sim.stepper), with two stages:
  - the bus: on simbus the medium runs to t_k and what it delivered by then reaches the
    gateway (commands at the plants' inputs for this step) and the monitor; on a bus
    that delivers at once (python-can's virtual, a real bus) the gateway and monitor
    read after the ECUs have sent, stamped t_k;
  - the ECUs: each drains the state frames already on the bus (sent at t < t_k), then
    evaluates its trigger with its own sensors and, on an event, sends its actuator
    command and state broadcast stamped t_k (neighbours see them from t_{k+1}).
"""

from __future__ import annotations

import time
from array import array
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from can_bus.codec import FrameCodec
from can_bus.interfaces.simbus import SimChannel
from can_bus.log import DEFAULT_LOG_EPOCH_S, log_epoch_problem
from can_bus.timing import frame_bits

from ..errors import InputError, SimulationError
from ..fmi.build import ensure_plant_fmu
from ..nodes.ecu import Ecu
from ..nodes.gateway import Gateway
from ..nodes.monitor import Monitor, dispatch
from ..nodes.sensors import VX, VY, X, Y
from ..results.record import RunResult
from .buses import bus_settings, is_simulated, open_node
from .pacing import wall_clock_pacer
from .stepper import open_plants, outputs_array, run_steps


class BusStage:
    """The gateway and the monitor on the run's bus."""

    def __init__(self, cfg: dict, node, gateway: Gateway, monitor: Monitor):
        self.node = node
        self.gateway = gateway
        self.monitor = monitor
        self.exclusive = is_simulated(cfg)
        self.sim = SimChannel.get(str(cfg["channel"])) if cfg["interface"] == "simbus" else None
        self._handlers = (gateway.on_frame, monitor.on_frame)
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

    def after(self, k: int, t_s: float, rows) -> None:
        if self.sim is None:
            # python-can's virtual bus (and a real one) deliver at once
            if self.fired_any or not self.exclusive:
                dispatch(self.node, t_s, *self._handlers)
            self.pending = self.fired_any
            self.fired_any = False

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

    def __init__(self, ecus: list[Ecu], bus: BusStage):
        self.ecus = ecus
        self.bus = bus
        # flat floats, SIGNALS per ECU per step (see run_steps on why)
        self.record = array("d")
        self.fired: list[tuple[int, int]] = []

    def after(self, k: int, t_s: float, rows) -> None:
        bus = self.bus
        poll = bus.pending or not bus.exclusive
        keep = self.record.extend
        for i, ecu in enumerate(self.ecus):
            o = rows[i]
            if poll:
                ecu.receive(t_s, o[X])
            if ecu.step(t_s, o[X], o[Y], o[VX], o[VY]):
                self.fired.append((k, i))
                bus.fired_any = True
            e = ecu.last_errors
            keep(e.z1)
            keep(e.z2)
            keep(e.v_star)
            keep(ecu.last_trigger)
            keep((ecu.law.net.norm,))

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


def run_scenario(sc, out_dir: Path, *, fmu_dir: Path | None = None, bus_spec: tuple[str, str] | None = None,
                 progress=None, realtime: float | None = None, log_epoch_s: float | None = None) -> RunResult:
    """Run the scenario; write bus.log into out_dir; return every sampled signal.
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
    if not simulated and log_epoch_s is not None:
        raise InputError("log_epoch_s", f"only a simulated bus's log takes an epoch; on "
                                        f"{cfg['interface']}:{cfg.get('channel')} frames carry the kernel's clock")
    if simulated:
        log_epoch_s = DEFAULT_LOG_EPOCH_S if log_epoch_s is None else float(log_epoch_s)
        problem = log_epoch_problem(log_epoch_s)
        if problem:
            raise InputError("log_epoch_s", problem)
    log_path = out_dir / "bus.log"
    pace = wall_clock_pacer(realtime) if realtime is not None else None
    with ExitStack() as stack:
        if cfg["interface"] == "simbus":
            stack.callback(SimChannel.discard, str(cfg["channel"]))
        plants = open_plants(stack, sc, fmu_path)
        codec = FrameCodec()
        node = open_node(cfg, "monitor")
        stack.callback(node.shutdown)
        gateway = Gateway(n_veh, lambda i, fx, fy: plants[i].set_command(fx, fy), codec=codec,
                          names=[v.name for v in sc.vehicles])
        monitor = Monitor(log_path, bus_time_is_simulation=simulated, log_epoch_s=log_epoch_s or 0.0)
        stack.callback(monitor.stop)
        ecus = []
        for i in range(n_veh):
            ecu_bus = open_node(cfg, f"ECU_{i + 1}")
            stack.callback(ecu_bus.shutdown)
            ecus.append(Ecu.from_scenario(sc, i + 1, ecu_bus, codec=codec, bus_time_is_simulation=simulated))
        bus = BusStage(cfg, node, gateway, monitor)
        ecu_stage = EcuStage(ecus, bus)
        # the ECUs act on the samples before the bus stage reads what they sent
        rows = run_steps(plants, n, dt, (ecu_stage, bus), pace=pace, progress=progress)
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
            frames=monitor.frames, bus_frames=frames_written,
            ecu_stats=[e.stats for e in ecus], receiver_stats=[e.rx.stats() for e in ecus],
            gateway_stats=gateway.stats(), bus_config=dict(cfg, log_epoch_s=log_epoch_s),
            log_path=log_path, fmu_path=fmu_path,
            neighbour_silences=[(t_s, e.vehicle, j) for e in ecus for (t_s, j) in e.stats.silences],
            sim_stats=sim_stats,
            ecu_signals={name: recorded[name] for name in ("e_norm", "threshold", "sigma", "w_norm")})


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

        # queued, and the frame on the wire (not delivered by t_end, so not carried)
        "pending_bits": sum(frame_bits(e[0], bytes(e[3].data)) for nd in sim.nodes for e in nd.tx_heap)
        + (sim.in_flight[0].bits if sim.in_flight is not None else 0),
        "max_queue_depth": dict(sim.stats.max_queue_depth),
        "pending_at_end": sum(len(nd.tx_heap) for nd in sim.nodes) + (sim.in_flight is not None),
    }
