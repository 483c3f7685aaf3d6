"""The exported system: component names, connectors and connections of the plant, ECU and
bus FMUs of a scenario, as an SSP/OSP system structure.

Components are listed ECUs, plants, bus: a Gauss-Seidel master stepping them in that
order reproduces the in-process run step for step (fmi.master).
"""

from __future__ import annotations

from can_bus import fmi_frames
from can_bus.dbc import actuator_name, state_name
from can_bus.log import DEFAULT_LOG_EPOCH_S

from ..nodes.sensors import SENSOR_NAMES
from ..scenario import Scenario, neighbour_slots, plant_start_values, slot_count
from .build import BUS_FMU_NAME as BUS_FMU
from .build import ECU_FMU_NAME as ECU_FMU
from .build import PLANT_FMU_NAME as PLANT_FMU
from .ssp import Component, Connection, SystemStructure

BUS_COMPONENT = "CAN"
SENSORS = SENSOR_NAMES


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


def system_structure(sc: Scenario, log_path: str = "bus.log") -> SystemStructure:
    n = len(sc.vehicles)
    ecus, plants = [], []
    connections = []
    n_slots = slot_count(sc)
    bus = Component(BUS_COMPONENT, BUS_FMU, parameters=[
        ("bitrate_bps", "Integer", int(sc.bus.bitrate_bps)),
        ("tx_queue_depth", "Integer", int(sc.bus.tx_queue_depth)),
        ("log_path", "String", log_path),
        ("log_epoch_s", "Real", DEFAULT_LOG_EPOCH_S)])
    for i in range(1, n + 1):
        ecu, plant = ecu_component(i, n), plant_component(i, n)
        e = Component(ecu, ECU_FMU, parameters=[("vehicle", "Integer", i)])
        e.connectors += [(s, "input", "Real") for s in SENSORS] + [("sensors_valid", "input", "Boolean")]
        for k in range(1, n_slots + 1):
            names = fmi_frames.signal_names(f"rx{k}", with_time=True)
            e.connectors += [(nm, "input", "Integer") for nm in names[:3]] + [(names[3], "input", "Real")]
        for kind in ("actuator", "state"):
            e.connectors += [(nm, "output", "Integer") for nm in fmi_frames.signal_names(f"tx_{kind}")]
        e.connectors += [("updates", "output", "Integer"), ("force_x_cmd_n", "output", "Real"),
                         ("force_y_cmd_n", "output", "Real")]
        start = plant_start_values(sc, i - 1)
        p = Component(plant, PLANT_FMU, parameters=[
            (name, "Integer" if isinstance(v, int) else "Real", v) for name, v in start.items()])
        p.connectors += [("force_x_cmd_n", "input", "Real"), ("force_y_cmd_n", "input", "Real")]
        p.connectors += [(s, "output", "Real") for s in SENSORS] + [("sensors_valid", "output", "Boolean")]
        connections += [Connection(plant, s, ecu, s) for s in SENSORS + ("sensors_valid",)]
        for kind in ("actuator", "state"):
            src = fmi_frames.signal_names(f"tx_{kind}")
            dst = fmi_frames.signal_names(f"ECU_{i}_{kind}")
            bus.connectors += [(nm, "input", "Integer") for nm in dst]
            connections += [Connection(ecu, a, BUS_COMPONENT, b) for a, b in zip(src, dst)]
        state = fmi_frames.signal_names(state_name(i), with_time=True)
        bus.connectors += [(nm, "output", "Integer") for nm in state[:3]] + [(state[3], "output", "Real")]
        force = (f"{actuator_name(i)}_force_x_n", f"{actuator_name(i)}_force_y_n")
        bus.connectors += [(nm, "output", "Real") for nm in force]
        connections += [Connection(BUS_COMPONENT, force[0], plant, "force_x_cmd_n"),
                        Connection(BUS_COMPONENT, force[1], plant, "force_y_cmd_n")]
        ecus.append(e)
        plants.append(p)
    for i in range(1, n + 1):
        for k, j in enumerate(neighbour_slots(sc, i - 1), start=1):
            src = fmi_frames.signal_names(state_name(j + 1), with_time=True)
            dst = fmi_frames.signal_names(f"rx{k}", with_time=True)
            connections += [Connection(BUS_COMPONENT, a, ecu_component(i, n), b) for a, b in zip(src, dst)]
    bus.connectors += [("frames_delivered", "output", "Integer"), ("frames_dropped", "output", "Integer"),
                       ("busy_s", "output", "Real")]
    return SystemStructure(sc.name, ecus + plants + [bus], connections, 0.0, sc.duration_s, sc.step_s)
