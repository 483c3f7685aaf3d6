"""FMI-LS-BUS 1.0 pieces of an FMI 3.0 FMU with one CAN network terminal, and the build
of the FMI 3.0 ECU FMU (fmi3/fmus/fmu_setm_ecu3.py) on fmi3.build.

    terminal_variables(first_vr)   CAN.Rx_Data, CAN.Rx_Clock, CAN.Tx_Data, CAN.Tx_Clock
    terminals_and_icons_xml()      terminalsAndIcons/terminalsAndIcons.xml
    ls_manifest_xml()              extra/org.fmi-standard.fmi-ls-bus/fmi-ls-manifest.xml
    build_ecu_fmu3(out_dir, scenario_toml, key_file=None)

The Binary variables carry buffers of LS-BUS operations (can_bus.lsbus_can, MIME_TYPE);
the clocks are triggered (the Tx clock an output, ticked by the FMU after a step in
which it sent; the Rx clock an input, set by the importer at an event). With
BusNotifications false (the default) a frame counts as confirmed once the importer has
read it.

The ECU FMU also carries the optional nested Configuration terminal of FMI-LS-BUS
(terminalKind CONFIG_TERMINAL_KIND) with the structural parameter CAN.BusNotifications
(Boolean, fixed, start false): set true, every sent frame awaits the bus simulation's
Confirm / ArbitrationLost / BusError (can_bus.interfaces.lsbus, bus_notifications=True).
"""

from __future__ import annotations

import hashlib
import os
import xml.etree.ElementTree as ET
from pathlib import Path

from ...can_bus import lsbus_can

from ..build import KEY_RESOURCE, KEY_RESOURCE_MODE, SCENARIO_RESOURCE
from ..fmi3.slave import Variable

__all__ = ["TERMINAL", "TERMINAL_KIND", "MATCHING_RULE", "MEMBERS", "TERMINALS_PATH", "MANIFEST_PATH",
           "LS_NS", "LS_NAME", "LS_VERSION", "LS_DESCRIPTION", "ECU3_FMU_NAME", "ECU3_MODEL_NAME", "KEY_RESOURCE",
           "KEY_RESOURCE_MODE", "SCENARIO_RESOURCE", "CONFIG_TERMINAL", "CONFIG_TERMINAL_KIND",
           "CONFIG_MATCHING_RULE", "BUS_NOTIFICATIONS", "member_name", "build_node_fmu3", "terminal_value_references", "terminal_variables",
           "terminals_and_icons_xml", "ls_manifest_xml", "build_ecu_fmu3", "network_terminal_element",
           "xml_bytes"]

TERMINAL = "CAN"
TERMINAL_KIND = "org.fmi-ls-bus.network-terminal"
MATCHING_RULE = "org.fmi-ls-bus.transceiver"
# the terminal's members, in the order terminalsAndIcons.xml lists them
MEMBERS = ("Tx_Data", "Tx_Clock", "Rx_Data", "Rx_Clock")
TERMINALS_PATH = "terminalsAndIcons/terminalsAndIcons.xml"
# the optional Configuration terminal, nested in the network terminal
CONFIG_TERMINAL = "Configuration"
# 4____network_abstraction.adoc, "Configuration Terminal": name, kind and rule as fixed there
CONFIG_TERMINAL_KIND = "org.fmi-ls-bus.network-terminal.configuration"
CONFIG_MATCHING_RULE = "bus"
BUS_NOTIFICATIONS = "BusNotifications"
LS_NAME = "org.fmi-standard.fmi-ls-bus"
LS_VERSION = "1.0.0"
# fixed by the standard's schema (fmi3LayeredStandardBusManifest.xsd): any other text is invalid
LS_DESCRIPTION = ("Layered Standard for the simulation of bus communication on a Physical Signal "
                  "Abstraction or Network Abstraction based level.")
LS_NS = "http://fmi-standard.org/fmi-ls-manifest"
MANIFEST_PATH = f"extra/{LS_NAME}/fmi-ls-manifest.xml"
ECU3_MODEL_NAME = "FmuSetmEcu3"
ECU3_FMU_NAME = f"{ECU3_MODEL_NAME}.fmu"
_SLAVE_MODULE = "fmu_setm.fmi.fmi3.fmus.fmu_setm_ecu3"


def member_name(member: str, terminal: str = TERMINAL) -> str:
    """The model variable of a terminal member: CAN.Tx_Data, ..."""
    return f"{terminal}.{member}"


def terminal_variables(first_vr: int, terminal: str = TERMINAL) -> tuple[Variable, ...]:
    """The terminal's four variables, value references first_vr .. first_vr + 3:
    Rx_Data, Rx_Clock, Tx_Data, Tx_Clock."""
    rx_data, rx_clock, tx_data, tx_clock = range(first_vr, first_vr + 4)
    name = lambda m: member_name(m, terminal)  # noqa: E731
    return (
        Variable(name("Rx_Data"), rx_data, "Binary", causality="input", clocks=(rx_clock,), start=b"",
                 mime_type=lsbus_can.MIME_TYPE,
                 description="LS-BUS operations received (set with Rx_Clock, in Event Mode)"),
        Variable(name("Rx_Clock"), rx_clock, "Clock", causality="input", interval_variability="triggered",
                 description="ticks when the importer hands over Rx_Data"),
        Variable(name("Tx_Data"), tx_data, "Binary", causality="output", clocks=(tx_clock,),
                 mime_type=lsbus_can.MIME_TYPE,
                 description="LS-BUS operations to send (read after Tx_Clock ticked, in Event Mode)"),
        Variable(name("Tx_Clock"), tx_clock, "Clock", causality="output", interval_variability="triggered",
                 description="ticks after a step in which the ECU sent"),
    )


def xml_bytes(root: ET.Element) -> bytes:
    ET.indent(root)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True)


def network_terminal_element(parent: ET.Element, terminal: str) -> ET.Element:
    """A network terminal (Tx_Data, Tx_Clock, Rx_Data, Rx_Clock of `terminal`) under parent."""
    t = ET.SubElement(parent, "Terminal", {"name": terminal, "terminalKind": TERMINAL_KIND,
                                           "matchingRule": MATCHING_RULE})
    for member in MEMBERS:
        ET.SubElement(t, "TerminalMemberVariable", {"variableName": member_name(member, terminal),
                                                    "memberName": member, "variableKind": "signal"})
    return t


def terminals_and_icons_xml(terminal: str = TERMINAL, *, configuration: bool = False) -> bytes:
    """configuration: the network terminal also holds the nested Configuration terminal
    with its member BusNotifications (variable <terminal>.BusNotifications)."""
    root = ET.Element("fmiTerminalsAndIcons", {"fmiVersion": "3.0"})
    terminals = ET.SubElement(root, "Terminals")
    t = network_terminal_element(terminals, terminal)
    if configuration:
        c = ET.SubElement(t, "Terminal", {"name": CONFIG_TERMINAL, "terminalKind": CONFIG_TERMINAL_KIND,
                                          "matchingRule": CONFIG_MATCHING_RULE})
        ET.SubElement(c, "TerminalMemberVariable", {"variableName": member_name(BUS_NOTIFICATIONS, terminal),
                                                    "memberName": BUS_NOTIFICATIONS,
                                                    "variableKind": "signal"})
    return xml_bytes(root)


def ls_manifest_xml(*, bus_simulation: bool = False) -> bytes:
    """The LS-BUS manifest: fmi-ls-name and fmi-ls-description are the schema's fixed
    values (what an FMU is goes into its modelDescription, not here)."""
    ET.register_namespace("fmi-ls", LS_NS)
    root = ET.Element("fmiLayeredStandardManifest", {
        f"{{{LS_NS}}}fmi-ls-name": LS_NAME, f"{{{LS_NS}}}fmi-ls-version": LS_VERSION,
        f"{{{LS_NS}}}fmi-ls-description": LS_DESCRIPTION,
        "isBusSimulationFMU": "true" if bus_simulation else "false"})
    return xml_bytes(root)


def build_ecu_fmu3(out_dir, scenario_toml: str, key_file: bytes | None = None, *,
                   model_name: str = ECU3_MODEL_NAME, vehicle: int = 1) -> Path:
    """Write out_dir/<model_name>.fmu: the FMI 3.0 ECU FMU with one LS-BUS CAN terminal for
    the scenario whose TOML text is given (parameter `vehicle` picks the vehicle). It runs
    only in this Python with this package importable (fmi3.build). key_file: the SecOC key
    file's bytes, carried as resources/KEY_RESOURCE (the FMU file is then 0600).
    vehicle: the start value of the parameter `vehicle` (1..the scenario's vehicles)."""
    from ...scenario import parse_scenario, slot_count
    from ..system import rx_alarm_slots

    sc = parse_scenario(scenario_toml, SCENARIO_RESOURCE)
    n_slots, n_alarms = slot_count(sc), rx_alarm_slots(sc)
    if isinstance(vehicle, bool) or not isinstance(vehicle, int) or not 1 <= vehicle <= len(sc.vehicles):
        raise ValueError(f"vehicle must be in 1..{len(sc.vehicles)}, got {vehicle!r}")
    return build_node_fmu3(Path(out_dir) / f"{model_name}.fmu", _SLAVE_MODULE, scenario_toml, key_file,
                           {"n_slots": n_slots, "n_alarm_slots": n_alarms, "vehicle": vehicle},
                           model_name=model_name, token_prefix="fmu-setm-ecu3", configuration=True,
                           doc="The FMI 3.0 ECU FMU's model, shaped for its scenario")


def build_node_fmu3(path: Path, slave_module: str, scenario_toml: str, key_file: bytes | None, shape: dict, *,
                    model_name: str, token_prefix: str, configuration: bool, doc: str) -> Path:
    """A network FMU of the package (an ECU, the gateway) with one CAN terminal, its
    scenario (and SecOC key file, the FMU file then 0600) in its resources; shape: the
    arguments of its slave module's model_class; configuration: the terminal carries the
    nested Configuration terminal with BusNotifications."""
    from ..fmi3.build import build_shaped_fmu3

    digest = hashlib.sha256(scenario_toml.encode("utf-8")).hexdigest()
    extra = {TERMINALS_PATH: terminals_and_icons_xml(configuration=configuration), MANIFEST_PATH: ls_manifest_xml(),
             f"resources/{SCENARIO_RESOURCE}": scenario_toml.encode("utf-8")}
    if key_file is not None:
        extra[f"resources/{KEY_RESOURCE}"] = bytes(key_file)
    shape_key = ":".join(str(shape[k]) for k in sorted(shape))
    path = build_shaped_fmu3(path, slave_module, shape, model_name=model_name, extra_files=extra,
                             token_key=f"{token_prefix}:{digest}:{shape_key}", doc=doc)
    if key_file is not None:
        os.chmod(path, KEY_RESOURCE_MODE)
    return path


def terminal_value_references(vr: dict[str, int], terminal: str = TERMINAL) -> tuple[int, int, int, int]:
    """The value references of a terminal's Rx_Data, Rx_Clock, Tx_Data, Tx_Clock, from a
    name -> value reference map of the model's variables."""
    return tuple(vr[member_name(m, terminal)] for m in ("Rx_Data", "Rx_Clock", "Tx_Data", "Tx_Clock"))
