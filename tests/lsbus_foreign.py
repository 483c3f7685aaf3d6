"""FMUs of FMI-LS-BUS 1.0 that this package did not build, for the tests: a small CAN node
and a strict CAN bus simulation, written in C from the standard's text (tests/lsbus_c/:
node.c, bus.c over the shared frame fmu_core.c and the operation packing lsbus_ops.h).

    ForeignFmus(folder).node()          the CAN node FMU (path), built once per folder
    ForeignFmus(folder).bus(n_nodes)    the strict bus simulation FMU of n_nodes terminals

This module writes each FMU's modelDescription.xml, terminalsAndIcons/terminalsAndIcons.xml
and extra/org.fmi-standard.fmi-ls-bus/fmi-ls-manifest.xml itself and compiles the C with
gcc against the FMI 3.0 headers fmpy ships; nothing here comes from fmu_setm, so the
package's FMUs meet FMUs it has no hand in. NODE_VR and bus_vr() are the value references
the C uses (a mismatch fails every test that runs them)."""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass
from pathlib import Path

C_DIR = Path(__file__).resolve().parent / "lsbus_c"
PLATFORM = "x86_64-linux"
MIME_TYPE = 'application/org.fmi-standard.fmi-ls-bus.can; version="1.0.0"'
TERMINALS_PATH = "terminalsAndIcons/terminalsAndIcons.xml"
MANIFEST_PATH = "extra/org.fmi-standard.fmi-ls-bus/fmi-ls-manifest.xml"
LS_NS = "http://fmi-standard.org/fmi-ls-manifest"
# fixed by the standard's schema (fmi3LayeredStandardBusManifest.xsd)
LS_DESCRIPTION = ("Layered Standard for the simulation of bus communication on a Physical Signal "
                  "Abstraction or Network Abstraction based level.")
NODE_MODEL = "LsBusTestCanNode"
NODE_TOKEN = "{fmu-setm-test-lsbus-can-node}"
BUS_MODEL = "LsBusTestStrictCanBus"
BUS_TOKEN = "{fmu-setm-test-lsbus-strict-can-bus}"
STEP_S = 0.001


@dataclass(frozen=True)
class Var:
    name: str
    vr: int
    type: str                 # Float64, Int32, Boolean, String, Binary, Clock
    causality: str
    variability: str = "discrete"
    start: object = None
    clocks: int | None = None
    interval: str | None = None   # a Clock's intervalVariability
    initial: str | None = None
    description: str = ""


def _terminal_vars(terminal: str, first_vr: int, tx_clock: str, notifications: Var) -> list[Var]:
    """Rx_Data, Rx_Clock, Tx_Data, Tx_Clock of `terminal` at first_vr.., and its
    BusNotifications. tx_clock: "output" (a triggered output clock, a node's) or
    "countdown" (an input clock the FMU announces, a bus simulation's)."""
    rx_data, rx_clock, tx_data, tx_clk = range(first_vr, first_vr + 4)
    return [
        Var(f"{terminal}.Rx_Data", rx_data, "Binary", "input", start=b"", clocks=rx_clock),
        Var(f"{terminal}.Rx_Clock", rx_clock, "Clock", "input", interval="triggered"),
        Var(f"{terminal}.Tx_Data", tx_data, "Binary", "output", clocks=tx_clk),
        Var(f"{terminal}.Tx_Clock", tx_clk, "Clock", "output" if tx_clock == "output" else "input",
            interval="triggered" if tx_clock == "output" else "countdown"),
        notifications,
    ]


def _node_vars() -> list[Var]:
    out = [Var("time", 0, "Float64", "independent", "continuous")]
    out += _terminal_vars("CAN", 1, "output", Var("CAN.BusNotifications", 5, "Boolean", "parameter", "fixed",
                                                   start=False, description="wait for bus notifications"))
    params = [
        ("baud_rate_bps", "Int32", 100000, "CAN baud rate it configures [bit/s]; 0: none"),
        ("arbitration_lost_behavior", "Int32", 0, "configured: 1 BUFFER_AND_RETRANSMIT, 2 DISCARD_AND_NOTIFY, 0 none"),
        ("config_time_s", "Float64", 0.0, "when it sends its Configuration [s]"),
        ("frame_id", "Int32", 0x123, "id of its frame"),
        ("frame_extended", "Boolean", False, "29-bit id"),
        ("frame_length", "Int32", 8, "data bytes of its frame, 0..8"),
        ("frame_period_s", "Float64", 0.01, "period of its frame [s]; <= 0: one frame"),
        ("first_frame_s", "Float64", 0.0, "its first frame [s]; < 0: none"),
        ("max_frames", "Int32", 0, "frames at most; 0: no limit"),
        ("bus_off_time_s", "Float64", -1.0, "when it reports Status BUS_OFF [s]; < 0: never"),
        ("wakeup_time_s", "Float64", -1.0, "when it sends a Wakeup [s]; < 0: never"),
        ("corrupt_time_s", "Float64", -1.0, "when it sends a corrupt operation [s]; < 0: never"),
        ("corrupt_kind", "Int32", 1, "1: unknown opCode; 2: Transmit whose data length exceeds its length"),
        ("log_path", "String", "", "file of every operation received and sent, with its time"),
        ("fail_time_s", "Float64", -1.0, "a DoStep past it fails [s]; < 0: never"),
        ("fail_status", "Int32", 3, "what that DoStep returns: 3 fmi3Error, 4 fmi3Fatal"),
    ]
    out += [Var(n, 10 + i, t, "parameter", "fixed", start=s, description=d) for i, (n, t, s, d) in enumerate(params)]
    outputs = [
        ("tx_count", "Int32", 0, "frames sent"),
        ("rx_count", "Int32", 0, "frames received"),
        ("last_rx_time_s", "Float64", -1.0, "when the last frame arrived [s]"),
        ("last_rx_id", "Int32", -1, "id of the last frame received"),
        ("confirms", "Int32", 0, "Confirm operations received"),
        ("arbitration_lost", "Int32", 0, "Arbitration Lost operations received"),
        ("format_errors", "Int32", 0, "Format Error operations received"),
        ("bus_errors", "Int32", 0, "Bus Error operations received"),
        ("wakeups", "Int32", 0, "Wakeup operations received"),
        ("corrupt_rx", "Int32", 0, "corrupt operations received"),
        ("last_confirm_time_s", "Float64", -1.0, "when the last Confirm arrived [s]"),
    ]
    out += [Var(n, 30 + i, t, "output", start=s, initial="exact", description=d)
            for i, (n, t, s, d) in enumerate(outputs)]
    return out


NODE_VARS = _node_vars()
NODE_VR = {v.name: v.vr for v in NODE_VARS}


def bus_vars(n_nodes: int) -> list[Var]:
    out = [Var("time", 0, "Float64", "independent", "continuous")]
    for k in range(1, n_nodes + 1):
        first = 1 + 5 * (k - 1)
        out += _terminal_vars(f"Node{k}", first, "countdown",
                              Var(f"Node{k}.BusNotifications", first + 4, "Boolean", "output", "constant",
                                  start=True, description="this bus sends Confirm and Arbitration Lost"))
    first = 1 + 5 * n_nodes
    outputs = [("frames_delivered", "frames that crossed the bus"),
               ("frames_dropped", "frames dropped (silent bus, BUS_OFF sender, CAN FD / XL, full queue)"),
               ("arbitration_lost_sent", "Arbitration Lost operations sent"),
               ("format_errors_sent", "Format Error operations sent"),
               ("wakeups_sent", "Wakeups distributed"),
               ("baud_rate_bps", "the rate every node configured [bit/s]; 0 while silent")]
    out += [Var(n, first + i, "Int32", "output", start=0, initial="exact", description=d)
            for i, (n, d) in enumerate(outputs)]
    return out


def bus_vr(n_nodes: int) -> dict[str, int]:
    return {v.name: v.vr for v in bus_vars(n_nodes)}


def _start_text(v: Var) -> str:
    if v.type == "Boolean":
        return "true" if v.start else "false"
    if v.type == "Binary":
        return bytes(v.start).hex()
    return str(v.start) if v.type != "Float64" else repr(float(v.start))


def model_description(model: str, token: str, variables: list[Var], description: str) -> bytes:
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": "3.0", "modelName": model, "instantiationToken": token, "description": description,
        "generationTool": "fmu-setm tests (lsbus_foreign)", "variableNamingConvention": "structured"})
    ET.SubElement(root, "CoSimulation", {
        "modelIdentifier": model, "canHandleVariableCommunicationStepSize": "true", "hasEventMode": "true",
        "mightReturnEarlyFromDoStep": "false", "canReturnEarlyAfterIntermediateUpdate": "false",
        "providesIntermediateUpdate": "false", "canGetAndSetFMUState": "false", "canSerializeFMUState": "false"})
    categories = ET.SubElement(root, "LogCategories")
    for name in ("logStatusError", "logStatusWarning", "logEvents"):
        ET.SubElement(categories, "Category", {"name": name})
    ET.SubElement(root, "DefaultExperiment", {"startTime": "0", "stepSize": repr(STEP_S)})
    model_vars = ET.SubElement(root, "ModelVariables")
    for v in variables:
        attrs = {"name": v.name, "valueReference": str(v.vr), "causality": v.causality,
                 "variability": v.variability}
        if v.description:
            attrs["description"] = v.description
        if v.initial:
            attrs["initial"] = v.initial
        if v.clocks is not None:
            attrs["clocks"] = str(v.clocks)
        if v.type == "Clock":
            attrs["intervalVariability"] = v.interval
        if v.type == "Binary":
            attrs["mimeType"] = MIME_TYPE
        start = v.start is not None and v.type != "Clock"
        if start and v.type not in ("Binary", "String"):
            attrs["start"] = _start_text(v)
        e = ET.SubElement(model_vars, v.type, attrs)
        if start and v.type in ("Binary", "String"):
            ET.SubElement(e, "Start", {"value": _start_text(v)})
    structure = ET.SubElement(root, "ModelStructure")
    for v in variables:
        if v.causality == "output":
            ET.SubElement(structure, "Output", {"valueReference": str(v.vr)})
    ET.indent(root)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True)


def terminals_xml(terminals: list[str]) -> bytes:
    """One network terminal per name, each with its nested Configuration terminal."""
    root = ET.Element("fmiTerminalsAndIcons", {"fmiVersion": "3.0"})
    parent = ET.SubElement(root, "Terminals")
    for name in terminals:
        t = ET.SubElement(parent, "Terminal", {"name": name, "terminalKind": "org.fmi-ls-bus.network-terminal",
                                               "matchingRule": "org.fmi-ls-bus.transceiver"})
        for member in ("Tx_Data", "Tx_Clock", "Rx_Data", "Rx_Clock"):
            ET.SubElement(t, "TerminalMemberVariable", {"variableName": f"{name}.{member}", "memberName": member,
                                                        "variableKind": "signal"})
        config = ET.SubElement(t, "Terminal", {
            "name": "Configuration", "terminalKind": "org.fmi-ls-bus.network-terminal.configuration",
            "matchingRule": "bus"})
        ET.SubElement(config, "TerminalMemberVariable", {"variableName": f"{name}.BusNotifications",
                                                         "memberName": "BusNotifications", "variableKind": "signal"})
    ET.indent(root)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True)


def manifest_xml(bus_simulation: bool) -> bytes:
    ET.register_namespace("fmi-ls", LS_NS)
    root = ET.Element("fmiLayeredStandardManifest", {
        f"{{{LS_NS}}}fmi-ls-name": "org.fmi-standard.fmi-ls-bus", f"{{{LS_NS}}}fmi-ls-version": "1.0.0",
        f"{{{LS_NS}}}fmi-ls-description": LS_DESCRIPTION,
        "isBusSimulationFMU": "true" if bus_simulation else "false"})
    return ET.tostring(root, encoding="utf-8", xml_declaration=True)


def fmi3_headers() -> Path:
    import fmpy

    return Path(fmpy.__file__).resolve().parent / "c-code"


def compile_library(source: str, out: Path, defines: dict[str, int] | None = None) -> None:
    gcc = shutil.which("gcc")
    if gcc is None:
        raise RuntimeError("gcc is needed to build the test FMUs")
    cmd = [gcc, "-std=c99", "-D_POSIX_C_SOURCE=200809L", "-O1", "-Wall", "-Wextra", "-shared",
           "-fPIC", "-fvisibility=hidden", f"-I{fmi3_headers()}", f"-I{C_DIR}"]
    cmd += [f"-D{k}={v}" for k, v in (defines or {}).items()]
    cmd += ["-o", str(out), str(C_DIR / source), str(C_DIR / "fmu_core.c"), "-lm"]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{done.stderr}")


def package(out: Path, model: str, source: str, files: dict[str, bytes], defines=None) -> Path:
    """out (.fmu): files plus binaries/x86_64-linux/<model>.so compiled from source.
    Written beside and renamed over, so a half-written FMU is never seen."""
    with tempfile.TemporaryDirectory() as tmp:
        library = Path(tmp) / f"{model}.so"
        compile_library(source, library, defines)
        part = out.with_suffix(".part")
        with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as z:
            for name, data in files.items():
                z.writestr(name, data)
            z.write(library, f"binaries/{PLATFORM}/{model}.so")
        os.replace(part, out)
    return out


def build_node_fmu(folder) -> Path:
    folder = Path(folder)
    return package(folder / f"{NODE_MODEL}.fmu", NODE_MODEL, "node.c", {
        "modelDescription.xml": model_description(
            NODE_MODEL, NODE_TOKEN, NODE_VARS,
            "FMI-LS-BUS 1.0 CAN node for tests: configures its baud rate, sends one frame periodically"),
        TERMINALS_PATH: terminals_xml(["CAN"]),
        MANIFEST_PATH: manifest_xml(False),
    })


def build_bus_fmu(folder, n_nodes: int = 2) -> Path:
    if n_nodes < 1:
        raise ValueError(f"a bus needs at least one node, not {n_nodes}")
    folder = Path(folder)
    model = f"{BUS_MODEL}{n_nodes}"
    return package(folder / f"{model}.fmu", model, "bus.c", {
        "modelDescription.xml": model_description(
            model, BUS_TOKEN, bus_vars(n_nodes),
            f"Strict FMI-LS-BUS 1.0 CAN bus simulation for tests, {n_nodes} nodes"),
        TERMINALS_PATH: terminals_xml([f"Node{k}" for k in range(1, n_nodes + 1)]),
        MANIFEST_PATH: manifest_xml(True),
    }, defines={"N_NODES": n_nodes})


class ForeignFmus:
    """The foreign FMUs built into folder, each once (a session-scoped fixture holds one)."""

    def __init__(self, folder):
        self.folder = Path(folder)
        self._built: dict[tuple, Path] = {}

    def node(self) -> Path:
        if ("node",) not in self._built:
            self._built[("node",)] = build_node_fmu(self.folder)
        return self._built[("node",)]

    def bus(self, n_nodes: int = 2) -> Path:
        key = ("bus", int(n_nodes))
        if key not in self._built:
            self._built[key] = build_bus_fmu(self.folder, int(n_nodes))
        return self._built[key]
