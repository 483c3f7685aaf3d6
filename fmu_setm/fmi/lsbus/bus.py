"""FMI-LS-BUS 1.0 pieces of the FMI 3.0 CAN *bus simulation* FMU (fmus/fmu_setm_bus3.py)
and its build on fmi3.build.

    bus_terminal_variables(k, first_vr)  NodeK.Rx_Data, NodeK.Rx_Clock, NodeK.Tx_Data, NodeK.Tx_Clock
    variables(n_nodes)                   every variable of the bus FMU, value references from 0
    terminals_and_icons_xml(n_nodes)     terminalsAndIcons/terminalsAndIcons.xml (Node1 .. NodeN, each
                                         with its nested Configuration terminal)
    ls_manifest_xml()                    the LS manifest with isBusSimulationFMU="true"
    build_bus_fmu3(out_dir, n_nodes=3, bitrate_bps=500000, data_bitrate_bps=2000000)

One network terminal per node, seen from the bus: NodeK.Rx_Data (input Binary, what node K
transmits, with the triggered input clock NodeK.Rx_Clock) and NodeK.Tx_Data (output
Binary, what node K receives: Confirm of its own frames, the frames of the others) with
NodeK.Tx_Clock, an input clock of intervalVariability="countdown": the bus announces
when it next ticks through fmi3GetIntervalDecimal (fmi3IntervalChanged once per new
announcement, fmi3IntervalUnchanged after, fmi3IntervalNotYetKnown with nothing on the
bus); the importer sets it active at that time and reads NodeK.Tx_Data.

Each NodeK terminal holds the nested Configuration terminal of FMI-LS-BUS (name
Configuration, terminalKind terminal.CONFIG_TERMINAL_KIND, matchingRule bus) with the
member BusNotifications, the variable NodeK.BusNotifications: Boolean, causality output,
variability constant, true (the bus always sends Confirm and, to the nodes that configure
DISCARD_AND_NOTIFY, Arbitration Lost; a bus simulation whose notifications cannot be
switched off declares them so). One variable per terminal: the standard allows no
variable in two terminals. What the bus does with each operation: the table in
fmi/fmi3/fmus/fmu_setm_bus3.py.
"""

from __future__ import annotations

import hashlib
import xml.etree.ElementTree as ET
from pathlib import Path

from ...can_bus import lsbus_can
from ...can_bus.interfaces.simbus import DEFAULT_BITRATE_BPS, DEFAULT_DATA_BITRATE_BPS

from ..fmi3.slave import Variable
from . import terminal as lsbus_fmu
from .terminal import (BUS_NOTIFICATIONS, CONFIG_MATCHING_RULE, CONFIG_TERMINAL, CONFIG_TERMINAL_KIND, MANIFEST_PATH,
                       TERMINALS_PATH, member_name, network_terminal_element, xml_bytes)

__all__ = ["BUS3_MODEL_NAME", "BUS3_FMU_NAME", "DEFAULT_N_NODES", "node_terminal", "bus_terminal_variables",
           "variables", "terminals_and_icons_xml", "ls_manifest_xml", "build_bus_fmu3"]

BUS3_MODEL_NAME = "FmuSetmBus3"
BUS3_FMU_NAME = f"{BUS3_MODEL_NAME}.fmu"
DEFAULT_N_NODES = 3
_SLAVE_MODULE = "fmu_setm.fmi.fmi3.fmus.fmu_setm_bus3"


def node_terminal(k: int) -> str:
    """The terminal of node k (1..N): Node1, Node2, ..."""
    return f"Node{k}"


def bus_terminal_variables(k: int, first_vr: int) -> tuple[Variable, ...]:
    """Node k's four variables, value references first_vr .. first_vr + 3:
    Rx_Data, Rx_Clock, Tx_Data, Tx_Clock."""
    rx_data, rx_clock, tx_data, tx_clock = range(first_vr, first_vr + 4)
    name = lambda m: member_name(m, node_terminal(k))  # noqa: E731
    return (
        Variable(name("Rx_Data"), rx_data, "Binary", causality="input", clocks=(rx_clock,), start=b"",
                 mime_type=lsbus_can.MIME_TYPE,
                 description=f"LS-BUS operations node {k} transmits (set with Rx_Clock, in Event Mode)"),
        Variable(name("Rx_Clock"), rx_clock, "Clock", causality="input", interval_variability="triggered",
                 description=f"ticks when the importer hands over node {k}'s Rx_Data"),
        Variable(name("Tx_Data"), tx_data, "Binary", causality="output", clocks=(tx_clock,),
                 mime_type=lsbus_can.MIME_TYPE,
                 description=f"LS-BUS operations for node {k}: Confirm of its frames, the others' frames"),
        Variable(name("Tx_Clock"), tx_clock, "Clock", causality="input", interval_variability="countdown",
                 description=f"countdown clock: the bus announces (fmi3GetIntervalDecimal) when node {k} "
                             "next receives; set it active then and read Tx_Data"),
    )


def variables(n_nodes: int, bitrate_bps: int = DEFAULT_BITRATE_BPS,
              data_bitrate_bps: int = DEFAULT_DATA_BITRATE_BPS) -> tuple[Variable, ...]:
    if n_nodes < 1:
        raise ValueError(f"a bus needs at least one node, not {n_nodes}")
    out: list[Variable] = [Variable("time", 0, "Float64", causality="independent",
                                    description="simulation time [s]")]
    for k in range(1, n_nodes + 1):
        out.extend(bus_terminal_variables(k, len(out)))

    def add(name, type_name, causality, **kw):
        out.append(Variable(name, len(out), type_name, causality=causality, **kw))

    add("bitrate_bps", "Int32", "parameter", variability="fixed", start=int(bitrate_bps),
        description="nominal (arbitration) bit rate [bit/s]")
    add("data_bitrate_bps", "Int32", "parameter", variability="fixed", start=int(data_bitrate_bps),
        description="CAN FD data-phase bit rate (frames with bit rate switch) [bit/s]")
    add("frames_delivered", "Int32", "output", description="frames that crossed the bus so far")
    add("decode_errors", "Int32", "output",
        description="faults in Rx buffers so far (malformed operations: dropped, never fatal)")
    add("frames_rejected", "Int32", "output",
        description="Transmit operations not put on the wire (cannot go on a wire, CAN XL, queue full, "
                    "their node BUS_OFF)")
    add("arbitration_lost", "Int32", "output",
        description="frames dropped as they lost arbitration (their node configured DISCARD_AND_NOTIFY)")
    for k in range(1, n_nodes + 1):
        add(member_name(BUS_NOTIFICATIONS, node_terminal(k)), "Boolean", "output", variability="constant",
            start=True, description=f"this bus simulation sends node {k} bus notifications (Confirm, "
                                    "Arbitration Lost): always")
    return tuple(out)


def terminals_and_icons_xml(n_nodes: int) -> bytes:
    root = ET.Element("fmiTerminalsAndIcons", {"fmiVersion": "3.0"})
    terminals = ET.SubElement(root, "Terminals")
    for k in range(1, n_nodes + 1):
        t = network_terminal_element(terminals, node_terminal(k))
        c = ET.SubElement(t, "Terminal", {"name": CONFIG_TERMINAL, "terminalKind": CONFIG_TERMINAL_KIND,
                                          "matchingRule": CONFIG_MATCHING_RULE})
        ET.SubElement(c, "TerminalMemberVariable", {
            "variableName": member_name(BUS_NOTIFICATIONS, node_terminal(k)), "memberName": BUS_NOTIFICATIONS,
            "variableKind": "signal"})
    return xml_bytes(root)


def ls_manifest_xml() -> bytes:
    """The LS-BUS manifest of a bus simulation FMU (the schema's fixed texts)."""
    return lsbus_fmu.ls_manifest_xml(bus_simulation=True)


def build_bus_fmu3(out_dir, n_nodes: int = DEFAULT_N_NODES, *, bitrate_bps: int = DEFAULT_BITRATE_BPS,
                   data_bitrate_bps: int = DEFAULT_DATA_BITRATE_BPS, model_name: str = BUS3_MODEL_NAME) -> Path:
    """Write out_dir/<model_name>.fmu: the FMI 3.0 CAN bus simulation FMU of n_nodes nodes
    (bitrate_bps, data_bitrate_bps: the start values of its fixed parameters). It runs only
    in this Python with this package importable (fmi3.build)."""
    from ..fmi3.build import build_shaped_fmu3

    n_nodes = int(n_nodes)
    variables(n_nodes, bitrate_bps, data_bitrate_bps)   # checks n_nodes
    digest = hashlib.sha256(f"{n_nodes}:{bitrate_bps}:{data_bitrate_bps}".encode()).hexdigest()
    extra = {TERMINALS_PATH: terminals_and_icons_xml(n_nodes), MANIFEST_PATH: ls_manifest_xml()}
    return build_shaped_fmu3(Path(out_dir) / f"{model_name}.fmu", _SLAVE_MODULE,
                             {"n_nodes": n_nodes, "bitrate_bps": int(bitrate_bps),
                              "data_bitrate_bps": int(data_bitrate_bps)},
                             model_name=model_name, token_key=f"fmu-setm-bus3:{digest}", extra_files=extra,
                             doc="The FMI 3.0 CAN bus simulation FMU's model")
