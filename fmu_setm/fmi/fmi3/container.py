"""An FMU container of the FMI 3.0 system of `fmu-setm export SCENARIO --fmi 3` built with
fmu_manipulation_toolbox (PyPI, 2.0): the ECUs ECU_1..N.fmu and the LS-BUS bus simulation
CAN.fmu of DIR/fmi3 in one FMI 3.0 Co-Simulation FMU that FMPy runs as a plain CS FMU.

The toolbox links the terminals by kind and rule (org.fmi-ls-bus.transceiver: the bus's
Node{k} with ECU_k's CAN) and schedules the bus's countdown Tx clocks itself. By default
the plant (FmuSetmVehiclePlant.fmu, FMI 2.0) is left out: the ECUs' sensor and radar inputs
keep their start values (every vehicle at rest at the origin), so the ECUs only exercise
the bus. With plants=True the container also embeds one plant instance per vehicle (AV1.fmu
.. AVN.fmu, the FMI 2.0 FMU in the FMI 3.0 container), wired as fmi.system wires them
(sensors, radar of the neighbour slots, the scenario's plant parameters), except the
actuation: the actuator gateway (Gateway.fmu, on the bus's last terminal Node<N+1>) is in the
container, linked to the bus, but the container hands it no Rx_Data (the defect below), so
each plant takes its ECU's own last actuator command (force_x_cmd_n / force_y_cmd_n, the
frame it sent, as decoded), not what crossed the bus: no end-to-end or SecOC check, no
command timeout, no bus delay.
See the README ("FMI 3.0 and FMI-LS-BUS") for what the container shows and its Rx defect
(the nodes never receive Rx_Data).
"""

from __future__ import annotations

import logging
import re
import shutil
import tempfile
from pathlib import Path

from ...errors import InputError

BUS_FMU = "CAN.fmu"
GATEWAY_FMU = "Gateway.fmu"
#: the container's outputs of each ECU_k.fmu, named "ECU_k.<output>"
ECU_OUTPUTS = ("frames_sent", "frames_received", "frames_awaiting", "last_rx_time_s", "updates")
#: the container's outputs of the bus, named "CAN.<output>"
BUS_OUTPUTS = ("frames_delivered", "frames_rejected", "decode_errors")
PLANT_FMU = "FmuSetmVehiclePlant.fmu"
#: the container's outputs of each plant instance AVk.fmu (plants=True), named "AVk.<output>"
PLANT_OUTPUTS = ("x_m", "y_m", "vx_mps", "vy_mps")
_SENSORS = ("x_m", "y_m", "vx_mps", "vy_mps")


def ecu_names(fmi3_dir: str | Path) -> list[str]:
    """ECU_1.fmu..ECU_N.fmu of an export's fmi3 folder, in vehicle order."""
    names = [p.name for p in Path(fmi3_dir).glob("ECU_*.fmu") if re.fullmatch(r"ECU_\d+\.fmu", p.name)]
    return sorted(names, key=lambda n: int(n[4:-4]))


def build_container(fmi3_dir: str | Path, out_fmu: str | Path, *, step_size_s: float = 0.001,
                    bus_notifications: bool = True, plants: bool = False, fmi_version: int = 3) -> Path:
    """Build out_fmu, an FMU container (fmu_manipulation_toolbox's Assembly API) of the
    ECUs and the bus FMU of fmi3_dir (an export's DIR/fmi3), and return its path.

    Links: the bus's terminal Node{k} to ECU_k's terminal CAN (rule
    org.fmi-ls-bus.transceiver: Tx_Data/Tx_Clock to Rx_Data/Rx_Clock both ways; the
    bus's countdown Tx_Clock scheduled by the container). No automatic links, inputs or
    outputs: the outputs are ECU_OUTPUTS of each ECU as "ECU_k.<name>" and BUS_OUTPUTS
    of the bus as "CAN.<name>". bus_notifications sets every ECU's structural parameter
    CAN.BusNotifications (the bus then answers each Transmit with a Confirm, and an
    ECU's frames_awaiting counts the frames not yet confirmed). step_size_s is the
    container's internal step (the scenario's step_s, 0.001 s for paper). plants: also
    embed FmuSetmVehiclePlant.fmu once per vehicle (see the module docstring for the
    wiring and what it leaves out), with outputs PLANT_OUTPUTS as "AVk.<name>"; the
    scenario is the one ECU_1.fmu carries.

    Raises InputError when fmu_manipulation_toolbox is missing, the folder has no
    CAN.fmu or no ECU, or the toolbox refuses the assembly.
    """
    try:
        from fmu_manipulation_toolbox.assembly import AssemblyNode, AssemblyError
        from fmu_manipulation_toolbox.container import FMUContainerError
    except ImportError as e:   # pragma: no cover - optional dependency
        raise InputError("fmu_manipulation_toolbox", f"is needed to build a container ({e})") from e

    fmi3_dir, out_fmu = Path(fmi3_dir), Path(out_fmu)
    ecus = ecu_names(fmi3_dir)
    if not (fmi3_dir / BUS_FMU).is_file() or not ecus:
        raise InputError(str(fmi3_dir), f"must hold {BUS_FMU} and ECU_1.fmu.. (an export's fmi3 folder)")

    node = AssemblyNode(out_fmu.name, step_size=step_size_s, auto_link=False, auto_input=False,
                        auto_output=False, auto_parameter=False, auto_local=False)
    node.add_fmu(BUS_FMU)
    for k, ecu in enumerate(ecus, start=1):
        node.add_fmu(ecu)
        # the bus's terminal first: ECU's CAN has a Configuration sub-terminal the bus's
        # Node{k} lacks, and the toolbox looks the sub-terminals of the first one up in the other
        node.add_link(BUS_FMU, f"Node{k}", ecu, "CAN")
        node.add_start_value(ecu, "CAN.BusNotifications", "true" if bus_notifications else "false")
        for name in ECU_OUTPUTS:
            node.add_output(ecu, name, f"{ecu[:-4]}.{name}")
    # the gateway's terminal (a bus terminal left unlinked has a countdown clock nobody
    # ticks); its own first: it has no Configuration sub-terminal, the bus's has one
    gateway = (fmi3_dir / GATEWAY_FMU).is_file()
    if gateway:
        node.add_fmu(GATEWAY_FMU)
        node.add_link(GATEWAY_FMU, "CAN", BUS_FMU, f"Node{len(ecus) + 1}")
    for name in BUS_OUTPUTS:
        node.add_output(BUS_FMU, name, f"CAN.{name}")
    if plants:
        _add_plants(node, fmi3_dir, ecus)

    # the toolbox builds in (and writes to) one directory holding the FMUs: a copy
    with tempfile.TemporaryDirectory(prefix="fmu_setm_container_") as tmp:
        tmp = Path(tmp)
        for name in [BUS_FMU, *ecus] + ([GATEWAY_FMU] if gateway else []) + ([PLANT_FMU] if plants else []):
            shutil.copy2(fmi3_dir / name, tmp / name)
        toolbox_log = logging.getLogger("fmu_manipulation_toolbox")
        level = toolbox_log.level
        toolbox_log.setLevel(max(level, logging.WARNING))
        try:
            node.make_fmu(tmp, fmi_version=fmi_version)
        except (AssemblyError, FMUContainerError) as e:
            raise InputError(str(fmi3_dir), f"fmu_manipulation_toolbox refused the container: "
                                            f"{getattr(e, 'reason', e)}") from e
        finally:
            toolbox_log.setLevel(level)
        built = tmp / out_fmu.name
        if not built.is_file():
            raise InputError(str(fmi3_dir), "fmu_manipulation_toolbox built no container "
                                            "(see its log messages)")
        out_fmu.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(built, out_fmu)
    return out_fmu


def _add_plants(node, fmi3_dir: Path, ecus: list[str]) -> None:
    """AV1.fmu..AVN.fmu, instances of the plant, wired to the ECUs (see the module docstring)."""
    import zipfile

    from ...scenario import parse_scenario
    from ...scenario.derive import neighbour_slots, plant_start_values
    from ..lsbus.terminal import SCENARIO_RESOURCE

    if not (fmi3_dir / PLANT_FMU).is_file():
        raise InputError(str(fmi3_dir), f"must hold {PLANT_FMU} for plants=True")
    with zipfile.ZipFile(fmi3_dir / ecus[0]) as z:
        sc = parse_scenario(z.read(f"resources/{SCENARIO_RESOURCE}").decode(), f"{ecus[0]}/{SCENARIO_RESOURCE}")
    if len(sc.vehicles) != len(ecus):
        raise InputError(str(fmi3_dir), f"has {len(ecus)} ECUs for {len(sc.vehicles)} vehicles")
    for i, ecu in enumerate(ecus, start=1):
        plant = f"AV{i}.fmu"
        node.add_fmu(plant, PLANT_FMU)
        for name, value in plant_start_values(sc, i - 1).items():
            node.add_start_value(plant, name, str(value))
        for name in (*_SENSORS, "sensors_valid"):
            node.add_link(plant, name, ecu, name)
        for name in ("force_x_cmd_n", "force_y_cmd_n"):
            node.add_link(ecu, name, plant, name)
        for name in PLANT_OUTPUTS:
            node.add_output(plant, name, f"AV{i}.{name}")
    for i, ecu in enumerate(ecus, start=1):
        for k, j in enumerate(neighbour_slots(sc, i - 1), start=1):
            for name in _SENSORS:
                node.add_link(f"AV{j + 1}.fmu", name, ecu, f"radar{k}_{name}")
