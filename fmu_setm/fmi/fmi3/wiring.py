"""The wiring file of an FMI 3.0 / FMI-LS-BUS system, and what the master reads from each
FMU: its variables, its terminals (terminalsAndIcons/terminalsAndIcons.xml) and its LS-BUS
manifest (extra/org.fmi-standard.fmi-ls-bus/fmi-ls-manifest.xml).

The wiring file is TOML (read with tomllib)::

    step_s = 0.001          # the master's macro step [s] (required, > 0)
    stop_time_s = 2.0       # default stop time [s] (optional; the caller's stop time overrides)

    [fmus.ECU_1]                           # one table per FMU instance: the key is its name
    path = "ECU_1.fmu"                     # the FMU file, relative to the wiring file
    parameters = { vehicle = 1 }           # optional: start values set in Initialization Mode

    [fmus.CAN]
    path = "CAN.fmu"

    [[connections]]                        # one variable: an output to an input
    from = "AV1.x_m"                       # "Component.variable" (a variable name may hold dots)
    to = "ECU_1.x_m"

    [[networks]]                           # one wire: a bus simulation terminal and a node terminal,
    terminals = ["ECU_1.CAN", "CAN.Node1"] # or two or more node terminals coupled directly

Keys: step_s (required) and stop_time_s (optional) in seconds, > 0; the run covers
round(stop_time_s / step_s) macro steps. Any other top-level key, or a key other than
path and parameters in an [fmus.NAME] table, is refused.

[fmus.NAME]: NAME is the component's name (any TOML key without a dot: letters, digits,
"_", "-"; quoted, anything else but a dot); it names the columns of the result
("NAME.variable") and the FMU in every message. path: the FMU file (FMI 3.0 or FMI 2.0
Co-Simulation), relative to the wiring file; two components may share one file.
parameters: variable name -> value, a TOML integer for an Int / Integer variable, a float
(or integer) for a Float / Real, true / false for a Boolean, a string for a String;
causality parameter or input; set before Initialization Mode (FMI 3.0) or in it (FMI 2.0).

[[connections]]: from names an output, to an input, each "Component.variable" split at
the first dot (the variable keeps its own dots: CAN.BusNotifications); Float, Int and
Boolean variables, not clocked ones; an input is driven by one connection at most; an
unconnected input keeps its start value. The value crosses as a number, converted to the
input's type.

[[networks]]: terminals "Component.terminal", the names of terminalsAndIcons.xml. An FMU
named in a network is a network FMU; the others are plants. A bus simulation FMU is one
whose LS-BUS manifest says isBusSimulationFMU="true": a network with one of its terminals
holds exactly that one and one node terminal. A network without a bus simulation joins
two or more node terminals (the standard's direct communication, which it limits to two
FMUs). Each terminal is on one network at most, must be an FMI-LS-BUS network terminal
(terminalKind org.fmi-ls-bus.network-terminal with the members Tx_Data, Tx_Clock,
Rx_Data, Rx_Clock), and its Tx_Data and Rx_Data must carry the CAN mime type (check_mime).
Its Tx_Clock is a triggered output clock (read when the FMU asks for Event Mode) or an
input clock with an interval (a countdown clock, the bus simulation's: ticked when the
FMU announces). The FMUs on one network must agree on every fixed parameter whose name
ends in bitrate_bps (bitrate_bps, data_bitrate_bps: their start values, or the values the
wiring file gives).

Any name that is not there (an FMU, a variable, a parameter, a terminal), a terminal on
two networks, an input driven twice, a terminal that is not FMI-LS-BUS CAN, rates that
differ on one wire: InputError naming it and what exists.
"""

from __future__ import annotations

import json
import math
import re
import tomllib
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass, field
from email.message import Message
from pathlib import Path

from ...errors import InputError

__all__ = ["FmuEntry", "Connection", "Network", "Wiring", "Variable", "Terminal", "FmuInfo", "load_wiring",
           "dumps_wiring", "read_fmu", "check_mime", "NETWORK_TERMINAL_KIND", "MEMBERS", "CAN_MIME_TYPE"]

NETWORK_TERMINAL_KIND = "org.fmi-ls-bus.network-terminal"
MEMBERS = ("Tx_Data", "Tx_Clock", "Rx_Data", "Rx_Clock")
CAN_MIME_TYPE = "application/org.fmi-standard.fmi-ls-bus.can"
TERMINALS_PATH = "terminalsAndIcons/terminalsAndIcons.xml"
MANIFEST_PATH = "extra/org.fmi-standard.fmi-ls-bus/fmi-ls-manifest.xml"
_LS_NS = "http://fmi-standard.org/fmi-ls-manifest"
# semver.org's expression of a semantic version (the standard versions itself so)
_SEMVER = re.compile(r"^(?P<major>0|[1-9]\d*)\.(?P<minor>0|[1-9]\d*)\.(?P<patch>0|[1-9]\d*)"
                     r"(?:-(?P<pre>(?:0|[1-9]\d*|\d*[a-zA-Z-][0-9a-zA-Z-]*)"
                     r"(?:\.(?:0|[1-9]\d*|\d*[a-zA-Z-][0-9a-zA-Z-]*))*))?"
                     r"(?:\+(?P<build>[0-9a-zA-Z-]+(?:\.[0-9a-zA-Z-]+)*))?$")
_TOP_KEYS = {"step_s", "stop_time_s", "fmus", "connections", "networks"}


@dataclass
class FmuEntry:
    """One FMU instance of the system: its name, the FMU file, parameters to set."""
    name: str
    path: Path
    parameters: dict[str, object] = field(default_factory=dict)


@dataclass(frozen=True)
class Connection:
    """One variable: from_fmu.from_var (an output) drives to_fmu.to_var (an input)."""
    from_fmu: str
    from_var: str
    to_fmu: str
    to_var: str


@dataclass(frozen=True)
class Network:
    """One wire: terminals as (fmu, terminal) pairs."""
    terminals: tuple[tuple[str, str], ...]


@dataclass
class Wiring:
    step_s: float
    fmus: dict[str, FmuEntry]
    connections: list[Connection] = field(default_factory=list)
    networks: list[Network] = field(default_factory=list)
    stop_time_s: float | None = None
    path: Path | None = None


@dataclass(frozen=True)
class Variable:
    """A model variable as the master needs it (types as the FMU's version names them)."""
    name: str
    value_reference: int
    type: str
    causality: str
    variability: str
    start: str | None = None
    mime_type: str | None = None
    clocks: tuple[int, ...] = ()
    interval_variability: str | None = None


@dataclass(frozen=True)
class Terminal:
    name: str
    kind: str
    matching_rule: str
    members: dict[str, str]          # memberName -> variableName
    nested: tuple[Terminal, ...] = ()


@dataclass
class FmuInfo:
    """What the master reads from an FMU file before instantiating it."""
    path: Path
    fmi_version: str
    model_identifier: str
    token: str
    variables: dict[str, Variable]
    terminals: dict[str, Terminal]
    is_bus_simulation: bool
    might_return_early: bool = False
    has_event_mode: bool = False


def _split(ref: str, what: str, where: str) -> tuple[str, str]:
    if not isinstance(ref, str) or "." not in ref.strip(".") or ref.startswith("."):
        raise InputError(where, f"{what} {ref!r} must be \"Component.name\"")
    a, b = ref.split(".", 1)
    return a, b


def _number(value, key: str, *, optional=False) -> float | None:
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise InputError(key, f"must be a number of seconds > 0 (got {value!r})")
    return float(value)


def load_wiring(path) -> Wiring:
    """The wiring file at path, checked for its own shape (the FMUs themselves: load_system)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(str(path), f"cannot read the wiring file ({exc.strerror})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(str(path), f"not a TOML wiring file ({' '.join(str(exc).split())})") from None
    unknown = sorted(set(data) - _TOP_KEYS)
    if "fmus" not in data:
        raise InputError(str(path), f"not a wiring file: no [fmus.NAME] table (its keys: {', '.join(sorted(data))}); "
                                    "a scenario file runs with fmu-setm run, or export it with fmu-setm export")
    if unknown:
        raise InputError(f"{path}: {unknown[0]}", f"unknown key; the wiring file has {', '.join(sorted(_TOP_KEYS))}")
    step_s = _number(data.get("step_s"), f"{path}: step_s")
    stop_s = _number(data.get("stop_time_s"), f"{path}: stop_time_s", optional=True)
    fmus: dict[str, FmuEntry] = {}
    tables = data.get("fmus")
    if not isinstance(tables, dict) or not tables:
        raise InputError(f"{path}: fmus", "needs at least one [fmus.NAME] table with a path")
    for name, t in tables.items():
        where = f"{path}: fmus.{name}"
        if "." in name or not name:
            raise InputError(where, "a component's name holds no dot (connections and networks split "
                                    "\"Component.variable\" at the first one)")
        if not isinstance(t, dict) or not isinstance(t.get("path"), str):
            raise InputError(where, "needs path = \"FILE.fmu\" (relative to the wiring file)")
        extra = sorted(set(t) - {"path", "parameters"})
        if extra:
            raise InputError(f"{where}.{extra[0]}", "unknown key; an FMU table has path and parameters")
        params = t.get("parameters", {})
        if not isinstance(params, dict):
            raise InputError(f"{where}.parameters", "must be a table, e.g. { vehicle = 1 }")
        fmus[name] = FmuEntry(name, (path.parent / t["path"]), dict(params))
    connections = []
    for n, c in enumerate(data.get("connections", []), start=1):
        where = f"{path}: connections[{n}]"
        if not isinstance(c, dict) or set(c) != {"from", "to"}:
            raise InputError(where, "needs exactly from = \"Component.output\" and to = \"Component.input\"")
        a, va = _split(c["from"], "from", where)
        b, vb = _split(c["to"], "to", where)
        connections.append(Connection(a, va, b, vb))
    networks = []
    for n, w in enumerate(data.get("networks", []), start=1):
        where = f"{path}: networks[{n}]"
        terms = w.get("terminals") if isinstance(w, dict) else None
        if not isinstance(terms, list) or len(terms) < 2 or set(w) != {"terminals"}:
            raise InputError(where, "needs terminals = [\"Bus.Node1\", \"Node.CAN\"] (two or more)")
        networks.append(Network(tuple(_split(x, "terminal", where) for x in terms)))
    return Wiring(step_s, fmus, connections, networks, stop_s, path)


def _key(k) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", str(k)) else json.dumps(str(k))


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, (str, Path)):
        return json.dumps(str(v))   # a JSON string is a TOML basic string
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML for {v!r}")


def dumps_wiring(w: Wiring, header: str = "") -> str:
    """The wiring file's text (paths as given: relative ones stay relative). load_wiring
    of it gives w back."""
    lines = [f"# {line}" for line in header.splitlines()]
    lines.append(f"step_s = {_toml_value(float(w.step_s))}")
    if w.stop_time_s is not None:
        lines.append(f"stop_time_s = {_toml_value(float(w.stop_time_s))}")
    for e in w.fmus.values():
        lines += ["", f"[fmus.{_key(e.name)}]", f"path = {_toml_value(e.path)}"]
        if e.parameters:
            lines.append(f"parameters = {_toml_value(e.parameters)}")
    for c in w.connections:
        lines += ["", "[[connections]]", f"from = {_toml_value(f'{c.from_fmu}.{c.from_var}')}",
                  f"to = {_toml_value(f'{c.to_fmu}.{c.to_var}')}"]
    for n in w.networks:
        lines += ["", "[[networks]]", f"terminals = {_toml_value([f'{a}.{b}' for a, b in n.terminals])}"]
    return "\n".join(lines) + "\n"


# ---- the FMUs ------------------------------------------------------------------------------

def _terminal(el) -> Terminal:
    members = {m.get("memberName", ""): m.get("variableName", "") for m in el.findall("TerminalMemberVariable")}
    return Terminal(el.get("name", ""), el.get("terminalKind", ""), el.get("matchingRule", ""), members,
                    tuple(_terminal(t) for t in el.findall("Terminal")))


def read_fmu(path) -> FmuInfo:
    """The model description, terminals and LS manifest of the FMU file at path."""
    path = Path(path)
    if not path.is_file():
        raise InputError(str(path), "no such FMU file; check the path in the wiring file")
    try:
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
            md = ET.fromstring(z.read("modelDescription.xml"))
            terms = ET.fromstring(z.read(TERMINALS_PATH)) if TERMINALS_PATH in names else None
            manifest = ET.fromstring(z.read(MANIFEST_PATH)) if MANIFEST_PATH in names else None
    except (zipfile.BadZipFile, KeyError, ET.ParseError, OSError) as exc:
        raise InputError(str(path), f"not a readable FMU ({type(exc).__name__}: {exc})") from None
    version = md.get("fmiVersion", "")
    cs = md.find("CoSimulation")
    if cs is None:
        raise InputError(str(path), "not a Co-Simulation FMU (no <CoSimulation>)")
    variables = {}
    if version.startswith("3."):
        for v in md.find("ModelVariables") or []:
            start = v.get("start")
            if start is None and v.find("Start") is not None:
                start = v.find("Start").get("value")
            variables[v.get("name")] = Variable(
                v.get("name"), int(v.get("valueReference")), v.tag, v.get("causality", "local"),
                v.get("variability", "continuous" if v.tag.startswith("Float") else "discrete"), start,
                v.get("mimeType"), tuple(int(c) for c in (v.get("clocks") or "").split()),
                v.get("intervalVariability"))
        token = md.get("instantiationToken", "")
    elif version == "2.0":
        for v in md.find("ModelVariables") or []:
            typed = next(iter(v), None)
            variables[v.get("name")] = Variable(
                v.get("name"), int(v.get("valueReference")), typed.tag if typed is not None else "",
                v.get("causality", "local"), v.get("variability", "continuous"),
                typed.get("start") if typed is not None else None)
        token = md.get("guid", "")
    else:
        raise InputError(str(path), f"FMI {version or '?'}: the master runs FMI 3.0 and FMI 2.0 FMUs")
    terminals = {}
    if terms is not None:
        container = terms.find("Terminals")
        for t in (container if container is not None else []):
            terminals[t.get("name", "")] = _terminal(t)
    is_bus = manifest is not None and manifest.get("isBusSimulationFMU", "false").strip() == "true"
    return FmuInfo(path, version, cs.get("modelIdentifier", ""), token, variables, terminals, is_bus,
                   cs.get("mightReturnEarlyFromDoStep") == "true", cs.get("hasEventMode") == "true")


def check_mime(fmu: str, variable: str, mime: str | None) -> str | None:
    """The rule for a terminal's Binary variable: the CAN type of FMI-LS-BUS with a
    version parameter (parsed as a MIME parameter and a version, never compared as
    text); version 1.0.0 or any 1.x release runs (None); a 1.x pre-release such as
    1.0.0-beta.1 runs too and is returned, for the caller's one warning line; another
    major version, another bus type, no version: InputError."""
    msg = Message()
    msg["Content-Type"] = mime or ""
    kind = msg.get_content_type() if mime else None
    where = f"{fmu}.{variable}"
    if kind != CAN_MIME_TYPE:
        raise InputError(where, f"its mimeType is {mime!r}, not the FMI-LS-BUS CAN type "
                                f"'{CAN_MIME_TYPE}; version=\"1.0.0\"': only CAN terminals are connected")
    text = msg.get_param("version")
    version = _SEMVER.match(text) if isinstance(text, str) else None
    if version is None:
        raise InputError(where, f"its mimeType {mime!r} has no readable version parameter (a semantic "
                                "version); FMI-LS-BUS CAN 1.x is version=\"1.0.0\"")
    if int(version["major"]) != 1:
        raise InputError(where, f"FMI-LS-BUS CAN version {text} is not 1.x, the version this master runs: "
                                "give it a build of the FMU for FMI-LS-BUS 1.x")
    return text if version["pre"] else None
