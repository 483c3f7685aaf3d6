"""The exported system: component names, connectors and connections of the plant, ECU and
bus FMUs of a scenario, as an SSP/OSP system structure.

Components are listed ECUs, plants, bus: a Gauss-Seidel master stepping them in that
order reproduces the in-process run step for step (fmi.fmi2.master), faults and security
included. Besides the frames (can_bus.fmi_frames; 16-byte slots under SecOC) the wiring
carries what the in-process run's pieces read of each other: every plant's outputs into
the bus (AVi_x_m ...: the actuator's own sensors for its safe state) and its
neighbours' ECUs (radar{k}_x_m ...: degraded mode), the bus's ECU_i_distrusted (its
intrusion alarms) and ECU_i_rx{k}_unheard (the campaign's losses at ECU i's receiver)
into ECU i, and ECU i's receiver alarms (replay, auth_failure: the frames it refused as
replayed or not authentic) into the bus, whose detector lists them as the in-process
run's does (rx_alarm_names).
"""

from __future__ import annotations

from fmu_setm.can_bus import fmi_frames
from fmu_setm.can_bus.dbc import actuator_name, state_name
from fmu_setm.can_bus.secoc import AUTH_FAILURE, REPLAY
from fmu_setm.can_bus.log import DEFAULT_LOG_EPOCH_S

from fmu_setm.models.plant import OUTPUT_NAMES

from ..nodes.sensors import SENSOR_NAMES
from ..scenario import Scenario, neighbour_slots, plant_start_values, slot_count
from .build import BUS_FMU_NAME as BUS_FMU
from .build import ECU_FMU_NAME as ECU_FMU
from .build import PLANT_FMU_NAME as PLANT_FMU
from .ssp import Component, Connection, SystemStructure

BUS_COMPONENT = "CAN"
SENSORS = SENSOR_NAMES
# what an ECU's radar/lidar measures of a neighbour (its FMU's radar{k}_* inputs)
RADAR = ("x_m", "y_m", "vx_mps", "vy_mps")


# a DoStep that starts this close to a grid point of the scenario's step starts on it [s]
GRID_TOLERANCE_S = 1e-9


def grid_step(t_s: float, start_s: float, step_s: float) -> tuple[int, float]:
    """(k, start_s + k step_s) for the grid point nearest t_s: the instant the ECU samples
    at, as the in-process run computes it, whatever the master's own rounding of time
    (libcosim keeps it as an integer of ticks)."""
    k = round((t_s - start_s) / step_s)
    return k, start_s + k * step_s


def frame_bytes(sc: Scenario) -> int:
    """The data bytes of every frame slot of the scenario's system (can_bus.fmi_frames):
    16 under SecOC (its secured frames are 16-byte CAN FD frames), else 8."""
    return fmi_frames.FD_FRAME_BYTES if sc.security.mode == "secoc" else fmi_frames.FRAME_BYTES


def slot_variables(slot: fmi_frames.Slot, what: str) -> list[tuple[str, str, str]]:
    """(name, FMI type, description) of every variable of a frame slot; what: whose
    frame ("ECU_1's last actuator frame")."""
    out = [(slot.count, "Integer", f"frames so far: {what}")]
    for k, name in enumerate(slot.words):
        out.append((name, "Integer", f"data bytes {4 * k}-{4 * k + 3} (little endian) of {what}"))
    if slot.format is not None:
        out.append((slot.format, "Integer", f"data length (bits 0-6), CAN FD (bit 8), bit rate switch (bit 9) of {what}"))
    if slot.time is not None:
        out.append((slot.time, "Real", f"delivery time [s] of {what}"))
    return out


# an ECU receiver's alarm kinds (can_bus.secoc's, the only receiver that raises any) as
# the Integer rx_alarm{m}_kind carries them: 1, 2; 0 is any other kind (the detector
# takes it as auth_failure, as it does in process)
RX_ALARM_KINDS = (REPLAY, AUTH_FAILURE)
RX_ALARM_COUNT = "rx_alarm_events"


def rx_alarm_slots(sc: Scenario) -> int:
    """The receiver alarms an ECU FMU can hand the bus per step: its receiver takes at
    most one frame per neighbour slot in a step, and raises at most one alarm per frame."""
    return slot_count(sc)


def rx_alarm_names(m: int) -> tuple[str, str, str]:
    """The ECU FMU's outputs of the m-th (1-based) receiver alarm of its step: frame id,
    kind (RX_ALARM_KINDS), time [s]."""
    return f"rx_alarm{m}_id", f"rx_alarm{m}_kind", f"rx_alarm{m}_time_s"


def rx_alarm_code(kind) -> int:
    """A receiver alarm's kind as rx_alarm{m}_kind carries it."""
    kind = str(kind)
    return RX_ALARM_KINDS.index(kind) + 1 if kind in RX_ALARM_KINDS else 0


def rx_alarm_slot_values(new, n_slots: int, t_s: float) -> list[tuple[int, int, float]]:
    """The n_slots receiver-alarm outputs (frame id, kind code, time [s]) for the alarms
    `new` (t_s_or_None, frame_id, kind) raised in the step ending at t_s: the first
    n_slots of them, zeros in the other slots. A receiver called without a time stamps
    None: raised at t_s."""
    values = [(int(fid), rx_alarm_code(kind), t_s if t is None else float(t)) for t, fid, kind in new[:n_slots]]
    return values + [(0, 0, 0.0)] * (n_slots - len(values))


def rx_alarm_kind(code: int) -> str:
    """The kind rx_alarm_code gave `code` ("other" for 0 and anything else)."""
    return RX_ALARM_KINDS[code - 1] if 1 <= code <= len(RX_ALARM_KINDS) else "other"


def bus_rx_alarm_input(i: int, name: str) -> str:
    """The bus FMU's input of ECU i's (1-based) receiver alarm output `name`."""
    return f"ECU_{i}_{name}"


def bus_sense_input(i: int, output: str) -> str:
    """The bus FMU's input of vehicle i's plant output (its actuator's safe state)."""
    return f"AV{i}_{output}"


def _number(i: int, n_vehicles: int) -> str:
    # zero-padded to the largest number: fmpy's SSP master gives a component every
    # parameter whose name starts with the component's name, so AV1 must not be a
    # prefix of AV10
    return f"{i:0{len(str(n_vehicles))}d}"


def plant_component(i: int, n_vehicles: int) -> str:
    """The SSP/OSP name of vehicle i's plant (1-based): AV1.. or AV01.. AV64."""
    return f"AV{_number(i, n_vehicles)}"


def ecu_component(i: int, n_vehicles: int) -> str:
    """The SSP/OSP name of vehicle i's ECU (1-based): ECU_1.. or ECU_01.. ECU_64."""
    return f"ECU_{_number(i, n_vehicles)}"


def system_structure(sc: Scenario, log_path: str = "") -> SystemStructure:
    """The exported system. log_path: the bus FMU's candump log as an SSD/OSP parameter;
    "" (the default) leaves it out: a master that applies the system's parameters then
    writes no log into its working directory (the bus FMU's default; `fmu-setm cosim`
    and the README's snippets name one)."""
    n = len(sc.vehicles)
    ecus, plants = [], []
    connections = []
    n_slots = slot_count(sc)
    nb = frame_bytes(sc)

    def slot_connectors(prefix, causality, with_time=False):
        return [(name, causality, kind) for name, kind, _ in
                slot_variables(fmi_frames.Slot(prefix, with_time, nb), "")]
    bus = Component(BUS_COMPONENT, BUS_FMU, parameters=[
        ("bitrate_bps", "Integer", int(sc.bus.bitrate_bps)),
        ("tx_queue_depth", "Integer", int(sc.bus.tx_queue_depth)),
        *([("log_path", "String", log_path)] if log_path else []),
        ("log_epoch_s", "Real", DEFAULT_LOG_EPOCH_S)])
    for i in range(1, n + 1):
        ecu, plant = ecu_component(i, n), plant_component(i, n)
        e = Component(ecu, ECU_FMU, parameters=[("vehicle", "Integer", i)])
        e.connectors += [(s, "input", "Real") for s in SENSORS] + [("sensors_valid", "input", "Boolean")]
        for k in range(1, n_slots + 1):
            e.connectors += slot_connectors(f"rx{k}", "input", with_time=True)
        for kind in ("actuator", "state"):
            e.connectors += slot_connectors(f"tx_{kind}", "output")
        e.connectors += [("updates", "output", "Integer"), ("force_x_cmd_n", "output", "Real"),
                         ("force_y_cmd_n", "output", "Real")]
        start = plant_start_values(sc, i - 1)
        p = Component(plant, PLANT_FMU, parameters=[
            (name, "Integer" if isinstance(v, int) else "Real", v) for name, v in start.items()])
        p.connectors += [("force_x_cmd_n", "input", "Real"), ("force_y_cmd_n", "input", "Real")]
        p.connectors += [(s, "output", "Real") for s in OUTPUT_NAMES] + [("sensors_valid", "output", "Boolean")]
        # the actuator's safe state (the gateway inside the bus) reads the vehicle's sensors
        bus.connectors += [(bus_sense_input(i, s), "input", "Real") for s in OUTPUT_NAMES]
        connections += [Connection(plant, s, BUS_COMPONENT, bus_sense_input(i, s)) for s in OUTPUT_NAMES]
        connections += [Connection(plant, s, ecu, s) for s in SENSORS + ("sensors_valid",)]
        for kind in ("actuator", "state"):
            src = fmi_frames.signal_names(f"tx_{kind}", data_bytes=nb)
            dst = fmi_frames.signal_names(f"ECU_{i}_{kind}", data_bytes=nb)
            bus.connectors += slot_connectors(f"ECU_{i}_{kind}", "input")
            connections += [Connection(ecu, a, BUS_COMPONENT, b) for a, b in zip(src, dst)]
        bus.connectors += slot_connectors(state_name(i), "output", with_time=True)
        force = (f"{actuator_name(i)}_force_x_n", f"{actuator_name(i)}_force_y_n")
        bus.connectors += [(nm, "output", "Real") for nm in force]
        bus.connectors += [(f"AV{i}_safe_state", "output", "Integer"), (f"ECU_{i}_distrusted", "output", "Integer")]
        e.connectors += [(f"radar{k}_{q}", "input", "Real") for k in range(1, n_slots + 1) for q in RADAR]
        e.connectors += [(f"rx{k}_unheard", "input", "Integer") for k in range(1, n_slots + 1)]
        e.connectors += [("distrusted", "input", "Integer"), ("alarms", "output", "Integer"),
                         ("silent", "output", "Integer"), ("degraded", "output", "Integer")]
        # its receiver's alarms, listed by the bus's detector with the bus's own
        relayed = [(RX_ALARM_COUNT, "Integer")]
        for m in range(1, rx_alarm_slots(sc) + 1):
            fid, kind, time = rx_alarm_names(m)
            relayed += [(fid, "Integer"), (kind, "Integer"), (time, "Real")]
        e.connectors += [(name, "output", kind) for name, kind in relayed]
        bus.connectors += [(bus_rx_alarm_input(i, name), "input", kind) for name, kind in relayed]
        connections += [Connection(ecu, name, BUS_COMPONENT, bus_rx_alarm_input(i, name)) for name, _ in relayed]
        connections += [Connection(BUS_COMPONENT, f"ECU_{i}_distrusted", ecu, "distrusted")]
        connections += [Connection(BUS_COMPONENT, force[0], plant, "force_x_cmd_n"),
                        Connection(BUS_COMPONENT, force[1], plant, "force_y_cmd_n")]
        ecus.append(e)
        plants.append(p)
    for i in range(1, n + 1):
        for k, j in enumerate(neighbour_slots(sc, i - 1), start=1):
            src = fmi_frames.signal_names(state_name(j + 1), with_time=True, data_bytes=nb)
            dst = fmi_frames.signal_names(f"rx{k}", with_time=True, data_bytes=nb)
            connections += [Connection(BUS_COMPONENT, a, ecu_component(i, n), b) for a, b in zip(src, dst)]
            # the campaign's losses at this ECU's receiver, drawn in the bus
            bus.connectors.append((f"ECU_{i}_rx{k}_unheard", "output", "Integer"))
            connections.append(Connection(BUS_COMPONENT, f"ECU_{i}_rx{k}_unheard", ecu_component(i, n),
                                          f"rx{k}_unheard"))
            # the neighbour seen by this vehicle's own radar/lidar (degraded mode)
            connections += [Connection(plant_component(j + 1, n), q, ecu_component(i, n), f"radar{k}_{q}")
                            for q in RADAR]
    bus.connectors += [("frames_delivered", "output", "Integer"), ("frames_dropped", "output", "Integer"),
                       ("busy_s", "output", "Real"), ("frames_rejected", "output", "Integer"),
                       ("alarms", "output", "Integer"), ("auth_failures", "output", "Integer")]
    return SystemStructure(sc.name, ecus + plants + [bus], connections, 0.0, sc.duration_s, sc.step_s)
