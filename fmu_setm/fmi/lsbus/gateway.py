"""The actuator gateway (nodes.gateway.Gateway) as an FMI 3.0 network FMU with one
FMI-LS-BUS CAN terminal (fmi3/fmus/fmu_setm_gateway3.py), and its build on fmi3.build.

    variables(n_vehicles, bitrate_bps, data_bitrate_bps)   every variable, value references from 0
    build_gateway_fmu3(out_dir, scenario_toml, key_file=None, model_name="Gateway")

Per vehicle i (1..N) of the scenario:
    inputs   AV<i>_<output> (Float64) for every plant output (models.plant.OUTPUT_NAMES):
             what the actuator's own sensors measure, for its safe stop and its filter
    outputs  ActuatorCmd_<i>_force_x_n, ActuatorCmd_<i>_force_y_n (Float64): the force of
             the last command the gateway accepted (0 N before the first), the plants'
             force_x_cmd_n / force_y_cmd_n; AV<i>_safe_state (Int32): 1 while that
             actuator is in its safe state
and frames_received (Int32), the CAN frames handed to it. Its fixed parameters
bitrate_bps and data_bitrate_bps (start values: the scenario's [bus] rates) are the rates it
configures on the bus: in the Event Mode after initialisation CAN.Tx_Clock is active and
CAN.Tx_Data holds its Configuration (CAN_BAUDRATE; with SecOC's CAN FD frames also
CAN_FD_BAUDRATE), as every node of FMI-LS-BUS CAN configures its rate. It never sends a frame.

The names are those of the FMI 2.0 bus FMU's gateway outputs, so a wiring file connects it
as fmi.system connects that one.
"""

from __future__ import annotations

from pathlib import Path

from ..build import SCENARIO_RESOURCE
from ..fmi3.slave import Variable
from .terminal import build_node_fmu3, terminal_variables

__all__ = ["GATEWAY3_MODEL_NAME", "variables", "sense_input", "force_outputs", "safe_state_output",
           "build_gateway_fmu3"]

GATEWAY3_MODEL_NAME = "Gateway"
_SLAVE_MODULE = "fmu_setm.fmi.fmi3.fmus.fmu_setm_gateway3"


def sense_input(i: int, output: str) -> str:
    """The gateway's input of vehicle i's plant output `output`."""
    return f"AV{i}_{output}"


def force_outputs(i: int) -> tuple[str, str]:
    """The gateway's outputs of vehicle i's accepted force (longitudinal, lateral)."""
    from ...can_bus.dbc import actuator_name
    return f"{actuator_name(i)}_force_x_n", f"{actuator_name(i)}_force_y_n"


def safe_state_output(i: int) -> str:
    return f"AV{i}_safe_state"


def variables(n_vehicles: int, bitrate_bps: int, data_bitrate_bps: int) -> tuple[Variable, ...]:
    from ...models.plant import OUTPUT_NAMES

    if n_vehicles < 1:
        raise ValueError(f"a gateway needs at least one vehicle, not {n_vehicles}")
    out: list[Variable] = [Variable("time", 0, "Float64", causality="independent",
                                    description="simulation time [s]")]
    out.extend(terminal_variables(len(out)))

    def add(name, type_name, causality, **kw):
        out.append(Variable(name, len(out), type_name, causality=causality, **kw))

    add("bitrate_bps", "Int32", "parameter", variability="fixed", start=int(bitrate_bps),
        description="the nominal CAN bit rate it configures on the bus [bit/s]")
    add("data_bitrate_bps", "Int32", "parameter", variability="fixed", start=int(data_bitrate_bps),
        description="the CAN FD data-phase bit rate it configures when the scenario uses CAN FD [bit/s]")
    for i in range(1, n_vehicles + 1):
        for name in OUTPUT_NAMES:
            add(sense_input(i, name), "Float64", "input", start=0.0,
                description=f"vehicle {i}'s plant output {name} (its actuator's sensors)")
    for i in range(1, n_vehicles + 1):
        fx, fy = force_outputs(i)
        add(fx, "Float64", "output", variability="discrete",
            description=f"longitudinal force of vehicle {i}'s last accepted command [N]")
        add(fy, "Float64", "output", variability="discrete",
            description=f"lateral force of vehicle {i}'s last accepted command [N]")
        add(safe_state_output(i), "Int32", "output",
            description=f"1 while vehicle {i}'s actuator is in its safe state (no valid command for "
                        "command_timeout_s), else 0")
    add("frames_received", "Int32", "output", description="CAN frames the terminal handed to the gateway so far")
    return tuple(out)


def build_gateway_fmu3(out_dir, scenario_toml: str, key_file: bytes | None = None, *,
                       model_name: str = GATEWAY3_MODEL_NAME) -> Path:
    """Write out_dir/<model_name>.fmu: the gateway FMU of the scenario whose TOML text is
    given, its rates the scenario's [bus] rates. key_file: the SecOC key file's bytes (its
    check of the actuator frames), carried as resources/KEY_RESOURCE (the FMU file is then
    0600). It runs only in this Python with this package importable (fmi3.build)."""
    from ...scenario import parse_scenario

    sc = parse_scenario(scenario_toml, SCENARIO_RESOURCE)
    n = len(sc.vehicles)
    bitrate, data_bitrate = int(sc.bus.bitrate_bps), int(sc.bus.data_bitrate_bps)
    return build_node_fmu3(Path(out_dir) / f"{model_name}.fmu", _SLAVE_MODULE, scenario_toml, key_file,
                           {"n_vehicles": n, "bitrate_bps": bitrate, "data_bitrate_bps": data_bitrate},
                           model_name=model_name, token_prefix="fmu-setm-gateway3", configuration=False,
                           doc="The FMI 3.0 actuator gateway FMU's model, shaped for its scenario")
