"""A master for the FMI 3.0 system of `fmu-setm export SCENARIO --fmi 3` (DIR/fmi3):
ECU_1..N.fmu (FMI 3.0, one FMI-LS-BUS CAN terminal each), CAN.fmu (the LS-BUS bus
simulation, terminals Node1..NodeN, countdown Tx clocks) and FmuSetmVehiclePlant.fmu (the
FMI 2.0 plant, one instance per vehicle, hosted by fmi.host as the FMI 2.0 master does).

The wiring is fmi.system's, except for the actuator: the FMI 3.0 system has no actuator
gateway (in the FMI 2.0 system the bus FMU decodes the command frames into the plants'
forces), so each plant takes the force_x_cmd_n / force_y_cmd_n outputs of its own ECU
directly (the force of the last actuator frame it sent, as decoded). The ECU's sensors
and sensors_valid come from its plant, its radar{k}_* inputs from the plant of its k-th
neighbour slot (scenario.neighbour_slots), `distrusted` stays 0 (no detector in the bus).

The macro step is the scenario's step_s; the cycle reproduces the FMI 2.0 master's
Gauss-Seidel order (ECUs, plants, bus) step for step:

    at T (ECUs and plants at T, the bus at T - h):
      1. ECUs: Event Mode at T; Tx_Clock / Tx_Data: the frames of their DoStep(T - h, h),
         which ran the ECU at T - h (an ECU FMU evaluates its step at its start).
      2. Bus (at T - h, Event Mode): Rx_Clock / Rx_Data: those frames queue at T - h, as
         the FMI 2.0 bus queues the frames the ECUs sent at the start of its step;
         UpdateDiscreteStates, GetIntervalDecimal(Tx clocks), Step Mode.
      3. Bus: steps T - h -> T, to each delivery it announces (a countdown clock; the
         FMUs can handle variable communication step sizes; 1e-12 s past it, so no
         rounding leaves the frame on the wire, logged at the announced time): there Event
         Mode, the due Tx clocks set, every node's Tx_Data read (the frames delivered,
         logged at that time), UpdateDiscreteStates, GetIntervalDecimal, Step Mode. A
         delivery at T itself is taken at T (the bus stays in Event Mode for step 2).
      4. ECUs (still in Event Mode at T): Rx_Clock / Rx_Data: every frame delivered in
         (T - h, T]; UpdateDiscreteStates; Step Mode. The ECU stamps them with T
         (its receive time; the FMI 2.0 ECU sees each frame's own delivery time).
      5. ECUs: inputs from the plants' outputs at T; DoStep(T, h).
         Plants: forces = the ECU's force outputs from before this DoStep (computed at
         T - h: the FMI 2.0 plant at T takes the command delivered by T); DoStep(T, h).

Only the bus has events off the macro grid; ECUs and plants step at the grid.
"""

from __future__ import annotations

import tempfile
import zipfile
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from ..errors import InputError, SimulationError
from .host import ExtractedFmu

ECU_OUTPUTS = ("frames_sent", "frames_received")
# an announced delivery this close to a grid point is taken at it
_EPS_S = 1e-12
# the bus is stepped this far past an announced end of frame (well under its TIME_EPS_S)
_PAST_S = 1e-12


def _fmi3(stack, path: Path, tmp: Path, instance: str):
    from fmpy import extract, read_model_description
    from fmpy.fmi3 import FMU3Slave

    md = read_model_description(str(path))
    if md.fmiVersion != "3.0":
        raise InputError(str(path), f"must be an FMI 3.0 FMU (it is FMI {md.fmiVersion})")
    unzipped = extract(str(path), str(tmp / instance))
    s = FMU3Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName=instance)
    s.instantiate(eventModeUsed=True, logMessage=lambda *a: None)

    def close():
        try:
            s.terminate()
        except Exception:   # noqa: BLE001 - freeing is what matters now
            pass
        s.freeInstance()
    stack.callback(close)
    return s, {v.name: v.valueReference for v in md.modelVariables}


def _scenario(ecu_fmu: Path):
    from ..scenario import parse_scenario
    from .lsbus_fmu import SCENARIO_RESOURCE

    with zipfile.ZipFile(ecu_fmu) as z:
        try:
            text = z.read(f"resources/{SCENARIO_RESOURCE}").decode("utf-8")
        except KeyError:
            raise InputError(str(ecu_fmu), f"carries no resources/{SCENARIO_RESOURCE}: not an ECU FMU "
                                           "of fmu-setm export --fmi 3") from None
    return parse_scenario(text, SCENARIO_RESOURCE)


def _frames(buffers: list[bytes], t_s: float) -> list[tuple[float, int, bytes, object]]:
    """The frames of one delivery event, in delivery order, from the nodes' Tx buffers:
    every node gets each frame, as a Confirm if it sent it; the sender's Confirm is
    matched with the same frame at any other node."""
    from can_bus import lsbus_can as ls

    ops = [[op for op in ls.decode(b).operations
            if isinstance(op, (ls.Confirm, ls.CanTransmit, ls.CanFdTransmit))] for b in buffers]
    out = []
    for column in zip(*ops):
        frame = next((op for op in column if not isinstance(op, ls.Confirm)), None)
        if frame is not None:
            out.append((t_s, int(frame.id), bytes(frame.data), frame))
    return out


def simulate_fmi3_system(fmi3_dir, stop_time_s: float, *, log_path=None) -> dict:
    """Run the FMI 3.0 system in fmi3_dir (DIR/fmi3 of an export with fmi=3) from 0 to
    stop_time_s at the scenario's step. Returns {"t_s": (n+1,), "AV1.x_m": (n+1,) ... every
    plant output, "ECU_1.frames_sent", "ECU_1.frames_received" ...: (n+1,) arrays,
    "frames": [(time_s, id, data)] every frame the bus delivered, at the delivery time it
    announced}. log_path: those frames also as a candump -l log, stamped as the FMI 2.0 bus
    FMU stamps bus.log (nodes.monitor.Monitor, log_epoch_s = can_bus.log.DEFAULT_LOG_EPOCH_S)."""
    import can
    from fmpy.fmi3 import fmi3Float64, fmi3IntervalQualifier, fmi3ValueReference

    from can_bus.log import DEFAULT_LOG_EPOCH_S
    from models.plant import OUTPUT_NAMES

    from ..nodes.monitor import Monitor
    from ..nodes.sensors import SENSOR_NAMES
    from ..scenario import neighbour_slots, plant_start_values
    from .export import fmi3_ecu_name
    from .fmi3_slave import INTERVAL_CHANGED, INTERVAL_NOT_YET_KNOWN, INTERVAL_UNCHANGED
    from .system import RADAR, plant_component

    root = Path(fmi3_dir)
    if not root.is_dir():
        raise InputError(str(root), "no such folder: give DIR/fmi3 of fmu-setm export --fmi 3")
    ecu1 = root / f"{fmi3_ecu_name(1)}.fmu"
    for p in (ecu1, root / "CAN.fmu", root / "FmuSetmVehiclePlant.fmu"):
        if not p.is_file():
            raise InputError(str(p), "missing: the FMI 3.0 system needs ECU_<n>.fmu, CAN.fmu and "
                                     "FmuSetmVehiclePlant.fmu (fmu-setm export --fmi 3)")
    sc = _scenario(ecu1)
    n_veh = len(sc.vehicles)
    for k in range(1, n_veh + 1):
        if not (root / f"{fmi3_ecu_name(k)}.fmu").is_file():
            raise InputError(str(root / f"{fmi3_ecu_name(k)}.fmu"),
                             f"missing: the scenario has {n_veh} vehicles, one ECU FMU each")
    h = float(sc.step_s)
    stop = float(stop_time_s)
    if not stop > 0:
        raise InputError("stop_time_s", f"must be > 0 (got {stop_time_s!r})")
    n_steps = int(round(stop / h))
    monitor = Monitor(str(log_path), keep=False, log_epoch_s=DEFAULT_LOG_EPOCH_S) if log_path else None

    with ExitStack() as stack:
        tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="fmu_setm_fmi3_")))
        if monitor is not None and monitor.logger is not None:
            stack.callback(monitor.logger.stop)
        # ---- the plants (FMI 2.0, fmi.host) --------------------------------------------
        plant_fmu = ExtractedFmu.opened(stack, root / "FmuSetmVehiclePlant.fmu", str(tmp / "plant"))
        kinds = {}
        for v in plant_fmu.md.modelVariables:
            if v.causality == "output" and v.type in ("Real", "Integer", "Boolean"):
                kinds.setdefault(v.type, []).append(v.name)
        plants = []
        for i in range(1, n_veh + 1):
            inst = plant_fmu.instance(plant_component(i, n_veh))
            stack.callback(inst.close)
            inst.start(plant_start_values(sc, i - 1), 0.0, stop)
            plants.append({"inst": inst, "readers": [(inst.reader(names, kind), names) for kind, names in kinds.items()],
                           "force": inst.writer(["force_x_cmd_n", "force_y_cmd_n"], "Real"),
                           "step": inst.stepper(), "name": plant_component(i, n_veh)})

        def read_plants():
            out = []
            for p in plants:
                values = {}
                for read, names in p["readers"]:
                    values.update(zip(names, read()))
                out.append(values)
            return out

        # ---- the bus and the ECUs (FMI 3.0, fmpy) ----------------------------------------
        try:
            bus, bvr = _fmi3(stack, root / "CAN.fmu", tmp, "CAN")
            bus.enterInitializationMode(startTime=0.0, stopTime=stop)
            bus.exitInitializationMode()
            ecus = []
            for k in range(1, n_veh + 1):
                e, evr = _fmi3(stack, root / f"{fmi3_ecu_name(k)}.fmu", tmp, fmi3_ecu_name(k))
                e.enterInitializationMode(startTime=0.0, stopTime=stop)
                e.exitInitializationMode()
                ecus.append(e)
        except Exception as err:   # fmpy's FMICallException and friends
            if isinstance(err, (InputError, SimulationError)):
                raise
            raise SimulationError("FMI 3.0 system", f"initialisation failed: {err}") from None
        slots = [[j for j in neighbour_slots(sc, i)] for i in range(n_veh)]
        sensor_vrs = [evr[s] for s in SENSOR_NAMES]
        radar_vrs = [[evr[f"radar{k}_{q}"] for q in RADAR] for k in range(1, len(slots[0]) + 1)]
        force_vrs = [evr["force_x_cmd_n"], evr["force_y_cmd_n"]]
        count_vrs = [evr[name] for name in ECU_OUTPUTS]
        tx_clocks = [bvr[f"Node{k}.Tx_Clock"] for k in range(1, n_veh + 1)]
        tx_data = [bvr[f"Node{k}.Tx_Data"] for k in range(1, n_veh + 1)]
        itv_vrs = (fmi3ValueReference * n_veh)(*tx_clocks)

        frames: list[tuple[float, int, bytes]] = []
        state = {"next": None}

        def intervals(t_s):
            values, qualifiers = (fmi3Float64 * n_veh)(), (fmi3IntervalQualifier * n_veh)()
            bus.getIntervalDecimal(itv_vrs, values, qualifiers)
            q = qualifiers[0]
            if q == INTERVAL_CHANGED:
                state["next"] = t_s + values[0]
            elif q == INTERVAL_NOT_YET_KNOWN:
                state["next"] = None
            elif q != INTERVAL_UNCHANGED:
                raise SimulationError(f"CAN at t = {t_s:g} s", f"unexpected interval qualifier {q}")

        def deliver(t_s, held):
            bus.setClock(tx_clocks, [True] * n_veh)
            # in one call: the bus settles once, so every node gets the same frames
            buffers = [bytes(b or b"") for b in bus.getBinary(tx_data)]
            for idx, b in enumerate(buffers):
                held[idx].append(b)
            for time_s, fid, data, op in _frames(buffers, t_s):
                frames.append((time_s, fid, data))
                if monitor is not None:
                    fd = type(op).__name__ == "CanFdTransmit"
                    monitor.on_frame(can.Message(arbitration_id=fid, data=data, timestamp=time_s,
                                                 is_extended_id=bool(op.ide), is_fd=fd,
                                                 bitrate_switch=bool(getattr(op, "brs", False))), time_s)

        def record(rows, t_s, plant_values):
            row = {"t_s": t_s}
            for p, values in zip(plants, plant_values):
                for name, v in values.items():
                    row[f"{p['name']}.{name}"] = v
            for k, e in enumerate(ecus, start=1):
                for name, v in zip(ECU_OUTPUTS, e.getInt32(count_vrs)):
                    row[f"{fmi3_ecu_name(k)}.{name}"] = v
            rows.append(row)

        rows: list[dict] = []
        held = [[] for _ in range(n_veh)]
        bus_in_event = True        # after initialisation, in Event Mode at 0
        t_bus = 0.0
        try:
            for step in range(n_steps + 1):
                T = step * h
                if step > 0:
                    # 1. the ECUs' frames of their step at T - h
                    sent = []
                    for e in ecus:
                        e.enterEventMode()
                        sent.append(e.getBinary([evr["CAN.Tx_Data"]])[0]
                                    if e.getClock([evr["CAN.Tx_Clock"]])[0] else None)
                    # 2. the bus, at T - h (its own time line: t_bus), queues them
                    if not bus_in_event:
                        bus.enterEventMode()
                    for k, buffer in enumerate(sent, start=1):
                        if buffer is not None:
                            bus.setClock([bvr[f"Node{k}.Rx_Clock"]], [True])
                            bus.setBinary([bvr[f"Node{k}.Rx_Data"]], [buffer])
                    bus.updateDiscreteStates()
                    intervals(t_bus)
                    bus.enterStepMode()
                    # 3. the bus to T, event by event
                    bus_in_event = False
                    while state["next"] is not None and state["next"] <= T + _EPS_S:
                        announced = state["next"]
                        # a hair past the end of frame: the bus FMU delivers a frame whose end
                        # is <= its time, and t_bus + (announced - t_bus) can round below it
                        t_ev = max(announced + _PAST_S, t_bus)
                        if t_ev > t_bus:
                            bus.doStep(t_bus, t_ev - t_bus)
                            t_bus = t_ev
                        bus.enterEventMode()
                        deliver(announced, held)
                        if announced >= T - _EPS_S:
                            bus_in_event = True   # step 2 of the next instant goes on from here
                            break
                        bus.updateDiscreteStates()
                        intervals(t_bus)
                        bus.enterStepMode()
                    if not bus_in_event and T > t_bus:
                        bus.doStep(t_bus, T - t_bus)
                        t_bus = T
                # 4. the ECUs take the frames delivered in (T - h, T]
                for idx, e in enumerate(ecus):
                    buffer = b"".join(held[idx])
                    held[idx] = []
                    if buffer:
                        e.setClock([evr["CAN.Rx_Clock"]], [True])
                        e.setBinary([evr["CAN.Rx_Data"]], [buffer])
                    e.updateDiscreteStates()
                    e.enterStepMode()
                if step == 0:
                    bus.updateDiscreteStates()
                    intervals(0.0)
                plant_values = read_plants()
                record(rows, T, plant_values)
                if step == n_steps:
                    break
                # 5. ECUs at T with the plants' outputs at T; plants with the commands of T - h
                forces = []
                for i, e in enumerate(ecus):
                    own = plant_values[i]
                    forces.append(e.getFloat64(force_vrs))
                    e.setFloat64(sensor_vrs, [float(own[s]) for s in SENSOR_NAMES])
                    e.setBoolean([evr["sensors_valid"]], [bool(own["sensors_valid"])])
                    for k, j in enumerate(slots[i]):
                        e.setFloat64(radar_vrs[k], [float(plant_values[j][q]) for q in RADAR])
                    e.doStep(T, h)
                for p, f in zip(plants, forces):
                    p["force"](list(f))
                    p["step"](T, h)
        except (InputError, SimulationError):
            raise
        except Exception as err:   # an FMU refused a call (fmpy's FMICallException)
            raise SimulationError(f"FMI 3.0 system at t = {T:g} s", str(err)) from None
    result = {key: np.array([r[key] for r in rows], dtype=float) for key in rows[0]}
    result["frames"] = frames
    return result
