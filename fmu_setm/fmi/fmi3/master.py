"""A master for the FMI 3.0 system of `fmu-setm export SCENARIO --fmi 3` (DIR/fmi3):
ECU_1..N.fmu (FMI 3.0, one FMI-LS-BUS CAN terminal each), CAN.fmu (the LS-BUS bus
simulation, terminals Node1..NodeN, countdown Tx clocks) and FmuSetmVehiclePlant.fmu (the
FMI 2.0 plant, one instance per vehicle, hosted by fmi.host as the FMI 2.0 master does).

The wiring is fmi.system's: each ECU's sensors and sensors_valid come from its plant, its
radar{k}_* inputs from the plant of its k-th neighbour slot (scenario.neighbour_slots),
`distrusted` stays 0 (no detector in this system). The actuators are the package's
actuator gateway (nodes.gateway.Gateway, the scenario's command timeout and safe stop,
its end-to-end or SecOC check), a listener on the bus hosted by this master as the FMI 2.0
bus FMU hosts it: it takes every frame the bus delivers and sets the plants' forces.

The macro step h is the scenario's step_s. The ECUs never return early: each samples at
the full return of a DoStep that ends on its grid, with the inputs set before it, and
ticks its Tx clock there (FMI-LS-BUS, triggered Tx clocks). The cycle is the FMI 2.0
master's Gauss-Seidel step (ECUs, plants, bus) re-ordered plants first, and it keeps its
times, frame for frame:

    at 0: every FMU initialised; the ECUs' sensors and radar set in Initialization Mode
      from the plants' outputs at 0; each ECU samples as it leaves it, and in the Event
      Mode after it its Tx buffer (Configuration, then its first frames) is read and
      queued on the bus at 0 (bus Event Mode: Rx_Clock / Rx_Data of each sender,
      UpdateDiscreteStates, GetIntervalDecimal, Step Mode).
    per macro step [T, T1 = T + h]:
      1. the plants: the gateway's forces (the commands it accepted by T), DoStep(T, h);
      2. the ECUs' sensors and radar: the plants' outputs at T1;
      3. the bus to each delivery it announces in (T, T1) (a countdown clock; stepped
         1e-12 s past it, so no rounding leaves the frame on the wire; logged at the
         announced time): Event Mode, the due Tx clocks set, every node's Tx_Data read;
         each node with a buffer (the frame, or the sender's Confirm) is stepped to that
         instant (a full return off its grid) and takes it there: Event Mode, Rx_Clock /
         Rx_Data, UpdateDiscreteStates, Step Mode, so the ECU stamps each frame with its
         own delivery time, as the FMI 2.0 ECU sees it; a node whose return there ticks
         its Tx clock hands its buffer to the bus at that instant;
      4. every ECU on to T1 (it samples there); those whose Tx clock ticked are read in
         Event Mode; the bus at T1: first the deliveries announced at T1 (taken by the
         ECUs in that same Event Mode, after their sample), then the ECUs' buffers
         (Rx_Clock / Rx_Data), UpdateDiscreteStates, GetIntervalDecimal, Step Mode;
      5. the gateway takes the frames delivered in (T, T1] at T1, in delivery order, and
         checks its timeouts at T1, with the plants' outputs at T1 as the actuators' own
         sensors; its forces go to the plants in the next step.

Only the bus and the ECUs' Rx events are off the macro grid; the ECUs sample on it. A
frame delivered exactly on a grid point reaches the ECU after that point's sample (the
FMI 2.0 ECU reads it there); the exported scenarios have no such delivery.
"""

from __future__ import annotations

import math
import tempfile
import zipfile
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from ...errors import InputError, SimulationError
from ..host import ExtractedFmu, model_description
from ..fmi2.master import MAX_STEPS

ECU_OUTPUTS = ("frames_sent", "frames_received")
# an announced delivery this close to a grid point is taken at it
_EPS_S = 1e-12
# the bus is stepped this far past an announced end of frame (well under its TIME_EPS_S)
_PAST_S = 1e-12


def _fmi3(stack, path: Path, tmp: Path, instance: str):
    from fmpy import extract
    from fmpy.fmi3 import FMU3Slave

    md = model_description(path)
    if md.fmiVersion != "3.0":
        raise InputError(str(path), f"must be an FMI 3.0 FMU (it is FMI {md.fmiVersion})")
    check_can_terminals(path)
    unzipped = extract(str(path), str(tmp / instance))
    s = FMU3Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName=instance)
    s.instantiate(eventModeUsed=True, earlyReturnAllowed=False, logMessage=lambda *a: None)

    def close():
        try:
            s.terminate()
        except Exception:   # noqa: BLE001 - freeing is what matters now
            pass
        s.freeInstance()
    stack.callback(close)
    return s, {v.name: v.valueReference for v in md.modelVariables}


def check_can_terminals(path) -> None:
    """Every Binary variable of a terminal (Tx_Data, Rx_Data) must carry LS-BUS CAN
    operations (its mimeType, read from the model description, which fmpy does not
    keep): a terminal of another bus, or of no declared type, is not connected."""
    import xml.etree.ElementTree as ET

    from ...can_bus.lsbus_can import MIME_TYPE
    with zipfile.ZipFile(path) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    for v in root.iter("Binary"):
        name = v.get("name", "")
        if name.rsplit(".", 1)[-1] in ("Tx_Data", "Rx_Data"):
            mime = v.get("mimeType")
            if mime != MIME_TYPE:
                raise InputError(f"{path}: {name}", f"its mimeType is {mime!r}, not the FMI-LS-BUS CAN "
                                                    f"type {MIME_TYPE!r}: only CAN terminals are connected "
                                                    "here; export the system again with fmu-setm export --fmi 3")


def _scenario(ecu_fmu: Path):
    from ...scenario import parse_scenario
    from ..lsbus.terminal import SCENARIO_RESOURCE

    with zipfile.ZipFile(ecu_fmu) as z:
        try:
            text = z.read(f"resources/{SCENARIO_RESOURCE}").decode("utf-8")
        except KeyError:
            raise InputError(str(ecu_fmu), f"carries no resources/{SCENARIO_RESOURCE}: not an ECU FMU "
                                           "of fmu-setm export --fmi 3") from None
    return parse_scenario(text, SCENARIO_RESOURCE)


def _keyed_scenario(sc, ecu_fmu: Path, tmp: Path):
    """The scenario with its SecOC key file as the ECU FMUs carry it (the gateway checks
    the actuator frames with the same keys); the scenario itself otherwise."""
    from ..build import KEY_RESOURCE, with_bundled_keys
    path = tmp / "gateway_keys"
    with zipfile.ZipFile(ecu_fmu) as z:
        if f"resources/{KEY_RESOURCE}" in z.namelist():
            path.write_bytes(z.read(f"resources/{KEY_RESOURCE}"))
    keyed, problem = with_bundled_keys(sc, path)
    if problem:
        raise InputError(str(ecu_fmu), problem)
    return keyed


def _frames(buffers: list[bytes], t_s: float) -> list[tuple[float, int, bytes, object]]:
    """The frames of one delivery event, in delivery order, from the nodes' Tx buffers:
    every node gets each frame, as a Confirm if it sent it; the sender's Confirm is
    matched with the same frame at any other node."""
    from ...can_bus import lsbus_can as ls

    ops = [[op for op in ls.decode(b).operations
            if isinstance(op, (ls.Confirm, ls.CanTransmit, ls.CanFdTransmit))] for b in buffers]
    out = []
    for column in zip(*ops):
        frame = next((op for op in column if not isinstance(op, ls.Confirm)), None)
        if frame is not None:
            out.append((t_s, int(frame.id), bytes(frame.data), frame))
    return out


def simulate_fmi3_system(fmi3_dir, stop_time_s: float | None = None, *, log_path=None, progress=None) -> dict:
    """Run the FMI 3.0 system in fmi3_dir (DIR/fmi3 of an export with fmi=3) from 0 to
    stop_time_s at the scenario's step. Returns {"t_s": (n+1,), "AV1.x_m": (n+1,) ... every
    plant output, "ECU_1.frames_sent", "ECU_1.frames_received" ..., "gateway.AV1_safe_state"
    ... (1 once the gateway holds that actuator in its safe state): (n+1,) arrays,
    "frames": [(time_s, id, data)] every frame the bus delivered, at the delivery time it
    announced}. log_path: those frames also as a candump -l log, stamped as the FMI 2.0 bus
    FMU stamps bus.log (nodes.monitor.Monitor, log_epoch_s = can_bus.log.DEFAULT_LOG_EPOCH_S).
    stop_time_s None: the scenario's duration. progress(done, total): after every step."""
    import can
    from fmpy.fmi3 import fmi3Float64, fmi3IntervalQualifier, fmi3ValueReference

    from ...can_bus.log import DEFAULT_LOG_EPOCH_S
    from ...models.plant import OUTPUT_NAMES

    from ...can_bus.codec import FrameCodec

    from ...nodes.gateway import Gateway
    from ...nodes.monitor import Monitor
    from ...nodes.security import protection_of
    from ...nodes.sensors import SENSOR_NAMES
    from ...scenario import neighbour_slots, plant_start_values
    from ..export import fmi3_ecu_name
    from .slave import INTERVAL_CHANGED, INTERVAL_NOT_YET_KNOWN, INTERVAL_UNCHANGED
    from ..fmi2.fmus.fmu_setm_can_bus import safe_state_name
    from ..system import RADAR, plant_component

    root = Path(fmi3_dir)
    if not root.is_dir():
        raise InputError(str(root), "no such folder: give DIR/fmi3 of fmu-setm export --fmi 3")
    ecu1 = root / f"{fmi3_ecu_name(1)}.fmu"
    for p in (ecu1, root / "CAN.fmu", root / "FmuSetmVehiclePlant.fmu"):
        if not p.is_file():
            raise InputError(str(p), "missing: the FMI 3.0 system needs ECU_<n>.fmu, CAN.fmu and "
                                     "FmuSetmVehiclePlant.fmu (fmu-setm export --fmi 3)")
    sc = _scenario(ecu1)
    on_the_bus = sorted({f.kind for f in sc.faults if f.kind != "silent"})
    if on_the_bus:
        # the FMI 2.0 bus FMU plays them; this system's bus FMU does not: a run without
        # them would look like one with them
        raise InputError("[[faults]]", f"kind {', '.join(on_the_bus)} acts on the bus, which the FMI 3.0 "
                                       "system does not model (only an ECU's own fault, kind silent): "
                                       "run the FMI 2.0 system (fmu-setm cosim DIR/<scenario>.ssp) or fmu-setm run")
    n_veh = len(sc.vehicles)
    for k in range(1, n_veh + 1):
        if not (root / f"{fmi3_ecu_name(k)}.fmu").is_file():
            raise InputError(str(root / f"{fmi3_ecu_name(k)}.fmu"),
                             f"missing: the scenario has {n_veh} vehicles, one ECU FMU each")
    h = float(sc.step_s)
    stop = float(sc.duration_s if stop_time_s is None else stop_time_s)
    if not (stop > 0 and math.isfinite(stop)):
        raise InputError("stop_time_s", f"must be a number of seconds > 0 (got {stop_time_s!r})")
    steps = stop / h
    if not steps <= MAX_STEPS:
        raise InputError("stop_time_s", f"{stop:g} s at the scenario's step {h:g} s is {steps:.3g} steps; "
                                        f"at most {MAX_STEPS:.0e}")
    n_steps = int(round(steps))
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
        plant_values = read_plants()
        slots = [[j for j in neighbour_slots(sc, i)] for i in range(n_veh)]
        try:
            bus, bvr = _fmi3(stack, root / "CAN.fmu", tmp, "CAN")
            bus.enterInitializationMode(startTime=0.0, stopTime=stop)
            bus.exitInitializationMode()
            ecus = []
            evr = None
            for k in range(1, n_veh + 1):
                e, evr = _fmi3(stack, root / f"{fmi3_ecu_name(k)}.fmu", tmp, fmi3_ecu_name(k))
                ecus.append(e)
            sensor_vrs = [evr[s] for s in SENSOR_NAMES]
            radar_vrs = [[evr[f"radar{k}_{q}"] for q in RADAR] for k in range(1, len(slots[0]) + 1)]
            valid_vr = [evr["sensors_valid"]]

            def set_inputs(i, e):
                """ECU i's sensors and radar: the plants' outputs as they are now."""
                own = plant_values[i]
                e.setFloat64(sensor_vrs, [float(own[s]) for s in SENSOR_NAMES])
                e.setBoolean(valid_vr, [bool(own["sensors_valid"])])
                for k, j in enumerate(slots[i]):
                    e.setFloat64(radar_vrs[k], [float(plant_values[j][q]) for q in RADAR])

            first = []
            for i, e in enumerate(ecus):
                e.enterInitializationMode(startTime=0.0, stopTime=stop)
                set_inputs(i, e)
                e.exitInitializationMode()      # the first sample, into Event Mode at 0
                first.append(e.getBinary([evr["CAN.Tx_Data"]])[0] if e.getClock([evr["CAN.Tx_Clock"]])[0]
                             else None)
                e.updateDiscreteStates()
                e.enterStepMode()
        except Exception as err:   # fmpy's FMICallException and friends
            if isinstance(err, (InputError, SimulationError)):
                raise
            raise SimulationError("FMI 3.0 system", f"initialisation failed: {err}") from None
        tx_clock_vr, tx_data_vr = [evr["CAN.Tx_Clock"]], [evr["CAN.Tx_Data"]]
        rx_clock_vr, rx_data_vr = [evr["CAN.Rx_Clock"]], [evr["CAN.Rx_Data"]]
        count_vrs = [evr[name] for name in ECU_OUTPUTS]
        tx_clocks = [bvr[f"Node{k}.Tx_Clock"] for k in range(1, n_veh + 1)]
        tx_data = [bvr[f"Node{k}.Tx_Data"] for k in range(1, n_veh + 1)]
        itv_vrs = (fmi3ValueReference * n_veh)(*tx_clocks)

        frames: list[tuple[float, int, bytes]] = []
        state = {"next": None}
        # the actuators: the gateway's accepted commands, the plants' force inputs (0 N
        # until a command arrives, as the FMI 2.0 bus FMU's force outputs start)
        forces = [[0.0, 0.0] for _ in range(n_veh)]
        sensed: list = []

        def apply(i, fx_n, fy_n):
            forces[i] = [float(fx_n), float(fy_n)]

        codec = FrameCodec()
        keyed = _keyed_scenario(sc, ecu1, tmp)
        gateway = Gateway.from_scenario(keyed, apply, codec=codec, sense=lambda: sensed,
                                        protection=protection_of(keyed, codec))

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

        def deliver(t_s, messages):
            """The bus's delivery at t_s: every node's Tx buffer (in one call, so the bus
            settles once and every node gets the same frames); the frames logged and kept
            in `messages` for the gateway."""
            bus.setClock(tx_clocks, [True] * n_veh)
            buffers = [bytes(b or b"") for b in bus.getBinary(tx_data)]
            for time_s, fid, data, op in _frames(buffers, t_s):
                frames.append((time_s, fid, data))
                fd = type(op).__name__ == "CanFdTransmit"
                msg = can.Message(arbitration_id=fid, data=data, timestamp=time_s, is_extended_id=bool(op.ide),
                                  is_fd=fd, bitrate_switch=bool(getattr(op, "brs", False)))
                messages.append(msg)
                if monitor is not None:
                    monitor.on_frame(msg, time_s)
            return buffers

        def bus_takes(sent):
            """The bus (in Event Mode) takes the nodes' buffers, settles and announces."""
            for k, buffer in enumerate(sent, start=1):
                if buffer is not None:
                    bus.setClock([bvr[f"Node{k}.Rx_Clock"]], [True])
                    bus.setBinary([bvr[f"Node{k}.Rx_Data"]], [buffer])
            bus.updateDiscreteStates()
            intervals(t_bus)
            bus.enterStepMode()

        def step_ecu(idx, to_s):
            """ECU idx on to to_s (a full return); in Event Mode after it, its Tx buffer or
            None (it ticked no clock)."""
            e = ecus[idx]
            event = False
            if to_s > ecu_t[idx]:
                event = e.doStep(ecu_t[idx], to_s - ecu_t[idx])[0]
                ecu_t[idx] = to_s
            e.enterEventMode()
            if event and e.getClock(tx_clock_vr)[0]:
                return e.getBinary(tx_data_vr)[0]
            return None

        def rx(e, buffer):
            e.setClock(rx_clock_vr, [True])
            e.setBinary(rx_data_vr, [buffer])

        def record(rows, t_s):
            row = {"t_s": t_s}
            for p, values in zip(plants, plant_values):
                for name, v in values.items():
                    row[f"{p['name']}.{name}"] = v
            for k, e in enumerate(ecus, start=1):
                for name, v in zip(ECU_OUTPUTS, e.getInt32(count_vrs)):
                    row[f"{fmi3_ecu_name(k)}.{name}"] = v
            for i, safe in enumerate(gateway.safe, start=1):
                row[f"gateway.{safe_state_name(i)}"] = 1 if safe else 0
            rows.append(row)

        rows: list[dict] = []
        t_bus = 0.0
        ecu_t = [0.0] * n_veh
        delivered: list = []       # can.Message of the step, for the gateway at its end
        T = 0.0
        try:
            # the bus, in Event Mode at 0 after its initialisation, takes the first buffers
            bus_takes(first)
            for step in range(n_steps + 1):
                T = step * h
                record(rows, T)
                if step == n_steps:
                    break
                T1 = (step + 1) * h
                # 1.-2. the plants to T1, the ECUs' inputs from their outputs there
                for i, p in enumerate(plants):
                    p["force"](forces[i])
                    p["step"](T, h)
                plant_values = read_plants()
                for i, e in enumerate(ecus):
                    set_inputs(i, e)
                # 3. the deliveries in (T, T1), each at its own time
                while state["next"] is not None and state["next"] < T1 - _EPS_S:
                    announced = state["next"]
                    # a hair past the end of frame: the bus FMU delivers a frame whose end
                    # is <= its time, and t_bus + (announced - t_bus) can round below it
                    t_ev = max(announced + _PAST_S, t_bus)
                    if t_ev > t_bus:
                        bus.doStep(t_bus, t_ev - t_bus)
                        t_bus = t_ev
                    bus.enterEventMode()
                    sent = [None] * n_veh
                    for idx, buffer in enumerate(deliver(announced, delivered)):
                        if buffer:
                            e = ecus[idx]
                            sent[idx] = step_ecu(idx, announced)
                            rx(e, buffer)
                            e.updateDiscreteStates()
                            e.enterStepMode()
                    bus_takes(sent)
                # 4. every ECU to T1 (its sample), then the bus at T1
                sent = [step_ecu(idx, T1) for idx in range(n_veh)]
                if state["next"] is not None and state["next"] <= T1 + _EPS_S:
                    announced = state["next"]
                    t_ev = max(announced + _PAST_S, t_bus)
                    if t_ev > t_bus:
                        bus.doStep(t_bus, t_ev - t_bus)
                        t_bus = t_ev
                    bus.enterEventMode()
                    for idx, buffer in enumerate(deliver(announced, delivered)):
                        if buffer:
                            rx(ecus[idx], buffer)
                else:
                    if T1 > t_bus:
                        bus.doStep(t_bus, T1 - t_bus)
                        t_bus = T1
                    bus.enterEventMode()
                for e in ecus:
                    e.updateDiscreteStates()
                    e.enterStepMode()
                bus_takes(sent)
                # 5. the gateway at T1
                sensed[:] = [[float(v[name]) for name in OUTPUT_NAMES] for v in plant_values]
                for msg in delivered:
                    gateway.on_frame(msg, T1)
                delivered.clear()
                gateway.check_timeouts(T1)
                if progress is not None:
                    progress(step + 1, n_steps)
        except (InputError, SimulationError):
            raise
        except Exception as err:   # an FMU refused a call (fmpy's FMICallException)
            raise SimulationError(f"FMI 3.0 system at t = {T:g} s", str(err)) from None
    result = {key: np.array([r[key] for r in rows], dtype=float) for key in rows[0]}
    result["frames"] = frames
    return result
