"""A master for any FMI 3.0 / FMI-LS-BUS CAN system: FMI 3.0 network FMUs (nodes, bus
simulations) and plants (FMI 3.0 or FMI 2.0 FMUs without a network terminal), wired by a
wiring file (fmu_setm.fmi.fmi3.wiring documents it) or the fmi3 folder of
`fmu-setm export --fmi 3` (its system.toml).

    load_system(path) -> LsBusSystem          a wiring file, a folder holding system.toml, or an .ssp
    simulate_lsbus_system(system_or_path, stop_time_s=None, *, log_path=None, progress=None) -> dict
    write_lsbus_ssp(system, path) -> Path      the system as an SSP 1.0 archive (.ssp)
    is_fmi3_ssp(path) -> bool                 an .ssp with an FMI 3.0 component

An SSP (SystemStructure.ssd, SSP 1.0, the FMUs under resources/) is read as a wiring
file: its components are the FMUs (parameter bindings their parameters), its connections
of Real, Integer and Boolean connectors the connections, its step the OSP annotation's
baseStepSize, its stop time the DefaultExperiment's. SSP 1.0 has no terminals and no
clocks: a network is written and read as Binary connections, A.<terminal>.Tx_Data to
B.<terminal>.Rx_Data (both ways on a wire with a bus simulation; every pair for directly
coupled nodes); the terminals joined that way are one network, each clock goes with its
Binary variable.

At the start time 0 the plants are initialised first (their parameters set); then each
network FMU, instantiated with eventModeUsed and earlyReturnAllowed, gets its parameters,
enters Initialization Mode, has its connected inputs set from the plants' outputs at 0,
and leaves it into Event Mode (a plant of FMI 3.0 runs without Event Mode).

The macro step h is the wiring file's step_s; per step [T, T1 = T + h]:

  1. the plants step T -> T1, their inputs set from the connected outputs at T;
  2. the network FMUs' inputs are set from the connected outputs (the plants' at T1, the
     network FMUs' at T);
  3. the deliveries announced in (T, T1), earliest first: a countdown Tx clock's next tick
     is its FMU's time plus its fmi3GetIntervalDecimal; the bus simulation is stepped a
     hair (1e-12 s) past the announced time, so no rounding leaves the frame on the wire,
     and in Event Mode its due Tx clocks are set and their Tx_Data read; each non-empty
     buffer goes to the node on that wire, stepped to the announced time (a DoStep, full
     return, off its grid) and handed it in Event Mode (Rx_Clock, Rx_Data,
     UpdateDiscreteStates); a node with a Tx clock active there sends there;
  4. every network FMU is stepped on to T1 (full return); those whose DoStep returned
     eventHandlingNeeded enter Event Mode, and a triggered output Tx clock that reads
     active (GetClock) has its Tx_Data read (GetBinary); the bus simulation at T1 first
     delivers what is due at T1 (within 1e-12 s), then takes each sender's buffer
     (Rx_Clock, Rx_Data), UpdateDiscreteStates, GetIntervalDecimal, Step Mode;
  5. the network FMUs' outputs are read: the plants' inputs of the next step.

At every instant the buffers move in this order: deliveries of the countdown clocks, then
the triggered Tx buffers of every FMU in Event Mode, then every Rx set (the buffers for one
terminal in one instant joined, back to back), UpdateDiscreteStates of each FMU in Event
Mode (again while it asks), and again for any Tx clock that ticks in answer (at most
MAX_ITERATIONS rounds), GetIntervalDecimal, Step Mode.

Directly coupled nodes (a network without a bus simulation): a node's Tx buffer goes, at
the instant it is read, to the Rx of every other node on the wire (stepped there if it
is behind), without its Configuration operations (they address a bus simulation); there
is no Confirm. After initialisation every network FMU is in Event Mode at the start
time: every node's Tx clock is read there (a node sends its Configuration there, as the
standard's reference node does). A node that returns early (earlyReturn,
lastSuccessfulTime < the target) is stepped on to the target; a Tx clock active at the
early return is read there (one warning: FMI-LS-BUS lets a triggered Tx clock tick only
at a full return) and its buffer goes out at the instant the master is handling.

The mime type of every terminal's Tx_Data and Rx_Data: wiring.check_mime (1.x runs, a
pre-release with a warning in LsBusSystem.warnings and the result's "warnings").

The result: {"t_s": (n+1,), "Component.variable": (n+1,) for every Float, Int and Boolean
output (no clocked one) of every FMU at each grid point, "frames": [(time_s, id, data)]
every Transmit that reached a receiver (a bus simulation's delivery at the time it
announced; a directly coupled one at its send time), "warnings": [str]}. log_path: those
frames also as a candump -l log (nodes.monitor.Monitor, log_epoch_s =
can_bus.log.DEFAULT_LOG_EPOCH_S), as the FMI 2.0 bus FMU writes bus.log; a run that fails
removes it. Bad input (unknown names, terminals that are not LS-BUS CAN, bit rates that
differ on one wire): InputError before any FMU is instantiated; an FMU that returns
fmi3Error or fmi3Fatal: SimulationError naming it, the call and the time.
"""

from __future__ import annotations

import math
import tempfile
import zipfile
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...errors import InputError, SimulationError
from .wiring import FmuInfo, MEMBERS, NETWORK_TERMINAL_KIND, Wiring, check_mime, load_wiring, read_fmu

__all__ = ["LsBusSystem", "load_system", "simulate_lsbus_system", "SYSTEM_FILE", "MAX_ITERATIONS"]

SYSTEM_FILE = "system.toml"
# rounds of Tx -> Rx at one instant before the master gives up on an FMU that keeps answering
MAX_ITERATIONS = 100
# an announced delivery this close to a grid point is taken at it [s]
_EPS_S = 1e-12
# a bus simulation is stepped this far past an announced delivery [s]
_PAST_S = 1e-12
# a DoStep shorter than this is no step [s]
_TINY_S = 1e-13
_NUMERIC3 = ("Float32", "Float64", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64",
             "Boolean")
_NUMERIC2 = ("Real", "Integer", "Boolean")
# the fixed parameters that must agree on one wire
_RATE_SUFFIX = "bitrate_bps"


@dataclass
class Endpoint:
    """One terminal of a network FMU in a network."""
    fmu: str
    terminal: str
    tx_data: int
    tx_clock: int
    rx_data: int
    rx_clock: int
    countdown: bool            # the Tx clock is an input clock whose ticks the FMU announces
    network: int
    peers: list = field(default_factory=list)   # the endpoints its Tx goes to
    to_bus: bool = False       # its peer is a bus simulation's terminal (Transmit recorded there)


@dataclass
class LsBusSystem:
    """A checked system: the wiring, what each FMU file holds, and its network endpoints."""
    wiring: Wiring
    infos: dict[str, FmuInfo]
    plants: list[str]
    network_fmus: list[str]
    endpoints: dict[str, list[Endpoint]]
    warnings: list[str] = field(default_factory=list)
    # the folder an .ssp was unpacked into, kept as long as the system
    keep: object = None

    @property
    def step_s(self) -> float:
        return self.wiring.step_s


def _names(items, n=12) -> str:
    items = list(items)
    return ", ".join(items[:n]) + (f" ... ({len(items)} in all)" if len(items) > n else "") if items else "none"


def load_system(path) -> LsBusSystem:
    """The system of a wiring file (or of DIR/system.toml for a folder DIR), every name in
    it checked against the FMUs (InputError naming it and what exists)."""
    path = Path(path)
    keep = None
    if path.suffix == ".ssp" and path.is_file():
        w, keep = _ssp_wiring(path)
    elif path.is_dir():
        if not (path / SYSTEM_FILE).is_file():
            raise InputError(str(path), f"a folder without {SYSTEM_FILE}: give a wiring file, or the fmi3 folder "
                                        "of fmu-setm export --fmi 3")
        path = path / SYSTEM_FILE
    elif not path.is_file():
        raise InputError(str(path), "no such wiring file")
    if keep is None:
        w = load_wiring(path)
    where = str(path)
    infos = {name: read_fmu(e.path) for name, e in w.fmus.items()}

    def fmu(name, what):
        if name not in infos:
            raise InputError(f"{where}: {what}", f"no FMU named {name!r}; the wiring file has {_names(infos)}")
        return infos[name]

    for name, e in w.fmus.items():
        info = infos[name]
        for p in e.parameters:
            v = info.variables.get(p)
            if v is None or v.causality not in ("parameter", "input"):
                params = [x.name for x in info.variables.values() if x.causality == "parameter"]
                raise InputError(f"{where}: fmus.{name}.parameters.{p}",
                                 f"{name} has no parameter {p!r}; its parameters: {_names(params)}")
    numeric = {"3.0": _NUMERIC3, "2.0": _NUMERIC2}
    driven = {}
    for n, c in enumerate(w.connections, start=1):
        what = f"connections[{n}]"
        a, b = fmu(c.from_fmu, what), fmu(c.to_fmu, what)
        for info, name, var, causality in ((a, c.from_fmu, c.from_var, "output"), (b, c.to_fmu, c.to_var, "input")):
            v = info.variables.get(var)
            kinds = numeric.get(info.fmi_version[:3], _NUMERIC3)
            if v is None or v.causality != causality:
                have = [x.name for x in info.variables.values() if x.causality == causality and x.type in kinds]
                raise InputError(f"{where}: {what}", f"{name} has no {causality} {var!r}; its {causality}s: "
                                                     f"{_names(have)}")
            if v.type not in kinds or v.clocks:
                raise InputError(f"{where}: {what}", f"{name}.{var} is a {'clocked ' if v.clocks else ''}{v.type}: "
                                                     "connections carry Float, Int and Boolean values; "
                                                     "terminals go in [[networks]]")
        if (c.to_fmu, c.to_var) in driven:
            raise InputError(f"{where}: {what}", f"{c.to_fmu}.{c.to_var} is already driven by "
                                                 f"{driven[(c.to_fmu, c.to_var)]}")
        driven[(c.to_fmu, c.to_var)] = f"{c.from_fmu}.{c.from_var}"

    endpoints: dict[str, list[Endpoint]] = {}
    used = {}
    pre = {}
    nets = []
    for n, net in enumerate(w.networks):
        what = f"networks[{n + 1}]"
        eps = []
        for name, term in net.terminals:
            info = fmu(name, what)
            if info.fmi_version[:1] != "3":
                raise InputError(f"{where}: {what}", f"{name} is an FMI {info.fmi_version} FMU: only FMI 3.0 FMUs "
                                                     "have network terminals")
            t = info.terminals.get(term)
            if t is None:
                raise InputError(f"{where}: {what}", f"{name} has no terminal {term!r}; its terminals: "
                                                     f"{_names(info.terminals)}")
            if t.kind != NETWORK_TERMINAL_KIND or set(MEMBERS) - set(t.members):
                raise InputError(f"{name}.{term}", f"not an FMI-LS-BUS network terminal (terminalKind {t.kind!r}, "
                                                   f"members {_names(t.members)}): it needs terminalKind "
                                                   f"{NETWORK_TERMINAL_KIND!r} with {', '.join(MEMBERS)}")
            if (name, term) in used:
                raise InputError(f"{where}: {what}", f"{name}.{term} is already on networks[{used[(name, term)]}]")
            used[(name, term)] = n + 1
            var = {}
            for member in MEMBERS:
                v = info.variables.get(t.members[member])
                if v is None:
                    raise InputError(f"{name}.{term}", f"member {member} names {t.members[member]!r}, which "
                                                       f"{name} does not declare")
                var[member] = v
            for member in ("Tx_Data", "Rx_Data"):
                if var[member].type != "Binary":
                    raise InputError(f"{name}.{var[member].name}", f"a {var[member].type}, not the Binary of an "
                                                                   "FMI-LS-BUS terminal")
                beta = check_mime(name, var[member].name, var[member].mime_type)
                if beta:
                    pre.setdefault(name, beta)
            tx = var["Tx_Clock"]
            if tx.type != "Clock":
                raise InputError(f"{name}.{tx.name}", f"a {tx.type}, not the Clock of an FMI-LS-BUS terminal")
            countdown = tx.causality == "input"
            if countdown and tx.interval_variability not in ("countdown", "changing", "tunable", "fixed",
                                                             "constant"):
                raise InputError(f"{name}.{tx.name}", f"an input Tx clock with intervalVariability "
                                                      f"{tx.interval_variability!r}: the master schedules input "
                                                      "Tx clocks by their interval (countdown)")
            eps.append(Endpoint(name, term, var["Tx_Data"].value_reference, tx.value_reference,
                                var["Rx_Data"].value_reference, var["Rx_Clock"].value_reference, countdown, n))
        buses = [e for e in eps if infos[e.fmu].is_bus_simulation]
        if buses and (len(buses) > 1 or len(eps) != 2):
            raise InputError(f"{where}: {what}", f"{_names(f'{e.fmu}.{e.terminal}' for e in eps)}: a wire with a "
                                                 "bus simulation joins one of its terminals and one node terminal")
        for e in eps:
            e.peers = [x for x in eps if x is not e]
            e.to_bus = bool(buses) and e not in buses
            endpoints.setdefault(e.fmu, []).append(e)
        nets.append(eps)
        _check_rates(w, infos, eps, where, what)
    network = [name for name in w.fmus if name in endpoints]
    plants = [name for name in w.fmus if name not in endpoints]
    warns = [f"{name}: the mime type of its terminal carries the pre-release version {v} of FMI-LS-BUS CAN; "
             "run as 1.x" for name, v in pre.items()]
    return LsBusSystem(w, infos, plants, network, endpoints, warns, keep)


_TX, _RX = ".Tx_Data", ".Rx_Data"


def is_fmi3_ssp(path) -> bool:
    """An .ssp with at least one FMI 3.0 FMU among its resources (the FMI-LS-BUS master's)."""
    import xml.etree.ElementTree as ET
    try:
        with zipfile.ZipFile(path) as z:
            for name in z.namelist():
                if name.startswith("resources/") and name.endswith(".fmu"):
                    with zipfile.ZipFile(z.open(name)) as fmu:
                        if ET.fromstring(fmu.read("modelDescription.xml")).get("fmiVersion", "").startswith("3"):
                            return True
    except (OSError, KeyError, zipfile.BadZipFile, ET.ParseError):
        return False
    return False


def _ssp_wiring(path: Path):
    """The wiring of an .ssp (the module docstring), its FMUs unpacked into a temporary
    folder (returned, to keep)."""
    from ..ssp import read_ssp
    from .wiring import Connection, FmuEntry, Network

    ssd = read_ssp(path)
    keep = tempfile.TemporaryDirectory(prefix="fmu_setm_ssp_")
    root = Path(keep.name)
    with zipfile.ZipFile(path) as z:
        for name in z.namelist():
            if name.startswith("resources/") and ".." not in name.split("/"):
                z.extract(name, root)
    fmus = {c.name: FmuEntry(c.name, root / "resources" / c.fmu, {n: v for n, _, v in c.parameters})
            for c in ssd.components}
    connections, groups = [], []
    for k in ssd.connections:
        a, b = k.start_connector, k.end_connector
        if a.endswith(_TX) and b.endswith(_RX):
            ends = {(k.start_element, a[:-len(_TX)]), (k.end_element, b[:-len(_RX)])}
            joined = [g for g in groups if g & ends]
            for g in joined:
                groups.remove(g)
                ends |= g
            groups.append(ends)
        else:
            connections.append(Connection(k.start_element, a, k.end_element, b))
    order = {name: i for i, name in enumerate(fmus)}
    networks = [Network(tuple(sorted(g, key=lambda e: (order.get(e[0], len(order)), e[1])))) for g in groups]
    return Wiring(ssd.step_s, fmus, connections, networks, ssd.stop_s, path), keep


_SSP_KIND = {"Float32": "Real", "Float64": "Real", "Real": "Real", "Boolean": "Boolean", "String": "String"}


def write_lsbus_ssp(system: LsBusSystem, path) -> Path:
    """The system as an .ssp (the module docstring's convention), its FMUs under resources/;
    load_system of it gives the same system."""
    from .. import ssp

    w = system.wiring
    kind = lambda v: _SSP_KIND.get(v.type, "Integer")  # noqa: E731
    files = {}
    comps = []
    for name, e in w.fmus.items():
        info = system.infos[name]
        files.setdefault(e.path.name, e.path)
        if files[e.path.name] != e.path:
            raise InputError(str(e.path), f"two FMU files named {e.path.name}: an .ssp holds one per name")
        params = [(p, kind(info.variables[p]), v) for p, v in e.parameters.items()]
        comps.append(ssp.Component(name, e.path.name, params, []))
    by_name = {c.name: c for c in comps}

    def connector(fmu, var, causality, k=None):
        entry = (var, causality, k or kind(system.infos[fmu].variables[var]))
        if entry not in by_name[fmu].connectors:
            by_name[fmu].connectors.append(entry)

    links = []
    for c in w.connections:
        connector(c.from_fmu, c.from_var, "output")
        connector(c.to_fmu, c.to_var, "input")
        links.append(ssp.Connection(c.from_fmu, c.from_var, c.to_fmu, c.to_var))
    for net in w.networks:
        for a, ta in net.terminals:
            for b, tb in net.terminals:
                if (a, ta) == (b, tb):
                    continue
                if system.infos[a].is_bus_simulation and system.infos[b].is_bus_simulation:
                    continue
                connector(a, f"{ta}{_TX}", "output", "Binary")
                connector(b, f"{tb}{_RX}", "input", "Binary")
                links.append(ssp.Connection(a, f"{ta}{_TX}", b, f"{tb}{_RX}"))
    structure = ssp.SystemStructure(Path(path).stem, comps, links, 0.0, float(w.stop_time_s or 1.0), w.step_s)
    with tempfile.TemporaryDirectory(prefix="fmu_setm_ssp_") as tmp:
        for fname, src in files.items():
            (Path(tmp) / fname).symlink_to(Path(src).resolve())
        return ssp.write_ssp(structure, Path(path), Path(tmp))


def _value_of(w: Wiring, infos, fmu: str, name: str):
    if name in w.fmus[fmu].parameters:
        return w.fmus[fmu].parameters[name]
    v = infos[fmu].variables[name]
    try:
        return int(float(v.start)) if v.start is not None else None
    except ValueError:
        return v.start


def _check_rates(w, infos, eps, where, what):
    """The fixed bit-rate parameters (names ending in bitrate_bps) of the FMUs on one wire
    must agree: a bus simulation timing frames at one rate for nodes configured at another
    is not one bus."""
    seen = {}
    for e in eps:
        for v in infos[e.fmu].variables.values():
            if v.causality == "parameter" and v.name.endswith(_RATE_SUFFIX):
                value = _value_of(w, infos, e.fmu, v.name)
                if v.name in seen and seen[v.name][1] != value:
                    other, was = seen[v.name]
                    raise InputError(f"{where}: {what}", f"{other}.{v.name} = {was} and {e.fmu}.{v.name} = {value} "
                                                         "on one wire: give them one rate (parameters = { "
                                                         f"{v.name} = ... }})")
                seen.setdefault(v.name, (e.fmu, value))


# ---- running ------------------------------------------------------------------------------

# an FMU's fmi3Warning messages kept for the result (the rest are counted)
FMU_WARNINGS_KEPT = 5


class _Unit:
    """One FMU instance of the run."""

    def __init__(self, name: str, info: FmuInfo, endpoints):
        self.name = name
        self.info = info
        self.endpoints = endpoints
        self.triggered = [e for e in endpoints if not e.countdown]
        self.countdown = [e for e in endpoints if e.countdown]
        self.next_s = {id(e): None for e in self.countdown}
        self.t = 0.0
        self.in_event = False
        self.event_pending = False    # its last DoStep asked for Event Mode at its time
        self.stalls = 0
        self.early = info.might_return_early
        self.errors: list[str] = []
        self.logged_warnings: list[str] = []   # the first FMU_WARNINGS_KEPT it logged
        self.n_logged_warnings = 0
        self.outputs: list[tuple[str, list[int], list[str]]] = []   # (type, vrs, names)
        self.values: dict[str, object] = {}
        self.last: list[list] = []    # the outputs' values as last read, per group of u.outputs


class _Run:
    def __init__(self, system: LsBusSystem, stop_s: float, monitor, progress):
        self.sys = system
        self.w = system.wiring
        self.stop_s = stop_s
        self.monitor = monitor
        self.progress = progress
        self.frames: list[tuple[float, int, bytes]] = []
        self.warnings = list(system.warnings)
        self.warned_early = set()
        self.late = []     # (endpoint, buffer) read at an early return, routed at the next instant
        self.units: dict[str, _Unit] = {}

    # ---- FMU calls, every failure named ----------------------------------------------------

    def _fail(self, u: _Unit, call: str, exc: Exception):
        from fmpy.fmi1 import FMICallException
        text = str(exc).rstrip(".") if isinstance(exc, FMICallException) else \
            f"{call} failed ({type(exc).__name__}: {exc})"
        why = f": {u.errors[-1]}" if u.errors else ""
        raise SimulationError(f"{u.name} at t = {u.t:g} s", f"{text}{why}") from None

    def call(self, u: _Unit, call: str, *args):
        try:
            return getattr(u.slave, call)(*args)
        except (InputError, SimulationError):
            raise
        except Exception as exc:  # noqa: BLE001 - fmpy's FMICallException, ctypes errors
            self._fail(u, call, exc)

    # ---- set up ----------------------------------------------------------------------------

    def _open(self, stack, tmp: Path):
        from fmpy import extract
        from fmpy.fmi3 import FMU3Slave

        from ..host import ExtractedFmu
        for name, entry in self.w.fmus.items():
            info = self.sys.infos[name]
            u = _Unit(name, info, self.sys.endpoints.get(name, []))
            self.units[name] = u
            if info.fmi_version == "2.0":
                try:
                    ext = ExtractedFmu.opened(stack, info.path, str(tmp / f"fmi2_{len(self.units)}"))
                except Exception as exc:  # noqa: BLE001 - an unreadable FMU is the user's file
                    if isinstance(exc, (InputError, SimulationError)):
                        raise
                    raise InputError(str(info.path), f"not a readable FMU ({exc})") from None
                inst = ext.instance(name)
                stack.callback(inst.close)
                u.fmi2 = inst
                u.version = 2
                kinds = {}
                for v in info.variables.values():
                    if v.causality == "output" and v.type in _NUMERIC2:
                        kinds.setdefault(v.type, []).append(v.name)
                u.outputs = [(kind, inst.reader(names, kind), names) for kind, names in kinds.items()]
                u.step = inst.stepper()
                continue
            u.version = 3
            unzipped = extract(str(info.path), str(tmp / f"fmi3_{len(self.units)}"))
            s = FMU3Slave(guid=info.token, unzipDirectory=unzipped, modelIdentifier=info.model_identifier,
                          instanceName=name)

            def log(env, status, category, message, u=u):
                text = message.decode(errors="replace") if isinstance(message, bytes) else str(message)
                if status >= 3:
                    u.errors.append(text)
                elif status == 1:
                    # fmi3Warning: what a foreign FMU says is wrong (a strict bus that stays
                    # silent says why) reaches the user, the first few of each FMU
                    u.n_logged_warnings += 1
                    if len(u.logged_warnings) < FMU_WARNINGS_KEPT:
                        u.logged_warnings.append(text)
            u.slave = s
            try:
                s.instantiate(eventModeUsed=bool(u.endpoints), earlyReturnAllowed=bool(u.endpoints), logMessage=log)
            except Exception as exc:  # noqa: BLE001
                self._fail(u, "fmi3InstantiateCoSimulation", exc)

            def close(s=s):
                try:
                    s.terminate()
                except Exception:   # noqa: BLE001 - freeing is what matters now
                    pass
                s.freeInstance()
            stack.callback(close)
            kinds = {}
            for v in info.variables.values():
                if v.causality == "output" and v.type in _NUMERIC3 and not v.clocks:
                    kinds.setdefault(v.type, []).append(v)
            u.outputs = [(kind, [v.value_reference for v in vs], [v.name for v in vs]) for kind, vs in kinds.items()]

    def _setter(self, u: _Unit, names: list[str]):
        """A function that sets u's variables `names` (one type) to the values it is given."""
        info = u.info
        kind = info.variables[names[0]].type
        if u.version == 2:
            write = u.fmi2.writer(names, kind)
            conv = float if kind == "Real" else bool if kind == "Boolean" else int
            return lambda values: write([conv(v) for v in values])
        vrs = [info.variables[n].value_reference for n in names]
        conv = float if kind.startswith("Float") else bool if kind == "Boolean" else int
        fn = f"set{kind}"
        return lambda values: self.call(u, fn, vrs, [conv(v) for v in values])

    def _set_parameters(self, u: _Unit):
        for name, value in self.w.fmus[u.name].parameters.items():
            v = u.info.variables[name]
            try:
                self._convert(v.type, value)
            except (TypeError, ValueError):
                raise InputError(f"{self.w.path}: fmus.{u.name}.parameters.{name}",
                                 f"{value!r} is not a {v.type}") from None
            if v.type in ("String",):
                self.call(u, "setString", [v.value_reference], [str(value)])
            else:
                self._setter(u, [name])([value])

    @staticmethod
    def _convert(kind, value):
        if kind.startswith("Float") or kind == "Real":
            if isinstance(value, bool):
                raise TypeError
            return float(value)
        if kind == "Boolean":
            if not isinstance(value, bool):
                raise TypeError
            return value
        if kind == "String":
            return str(value)
        if isinstance(value, bool) or not isinstance(value, int):
            raise TypeError
        return value

    def _wire_inputs(self):
        """Per destination FMU: setters per type, and the (source FMU, output) of each value."""
        groups: dict[str, dict[str, list]] = {}
        for c in self.w.connections:
            kind = self.sys.infos[c.to_fmu].variables[c.to_var].type
            groups.setdefault(c.to_fmu, {}).setdefault(kind, []).append(c)
        self.inputs = {}
        for name, by_kind in groups.items():
            u = self.units[name]
            self.inputs[name] = [(self._setter(u, [c.to_var for c in cs]), [(c.from_fmu, c.from_var) for c in cs])
                                 for cs in by_kind.values()]

    def set_inputs(self, u: _Unit, only_from=None):
        for setter, sources in self.inputs.get(u.name, ()):
            values = []
            for src, var in sources:
                vals = self.units[src].values
                if var not in vals:
                    break
                values.append(vals[var])
            else:
                setter(values)

    def read_outputs(self, u: _Unit):
        values = u.values
        last = u.last = []
        if u.version == 2:
            for _, read, names in u.outputs:
                got = read()
                last.append(got)
                values.update(zip(names, got))
            return
        for kind, vrs, names in u.outputs:
            got = self.call(u, f"get{kind}", vrs)
            last.append(got)
            values.update(zip(names, got))

    # ---- network FMUs --------------------------------------------------------------------------

    def advance(self, u: _Unit, target: float) -> bool:
        """u stepped to target (full return, early returns stepped on); its last
        eventHandlingNeeded."""
        event = False
        stalls = 0
        while target - u.t > _TINY_S:
            event, _, early, last = self.call(u, "doStep", u.t, target - u.t)
            if early and last < target - _TINY_S:
                stalls = stalls + 1 if last <= u.t else 0
                if stalls > MAX_ITERATIONS:
                    raise SimulationError(f"{u.name} at t = {u.t:g} s", "returns early again and again without "
                                                                          "advancing (fmi3DoStep)")
                u.t = max(u.t, float(last))
                if event:
                    self.call(u, "enterEventMode")
                    for e in u.triggered:
                        if self.call(u, "getClock", [e.tx_clock])[0]:
                            buf = bytes(self.call(u, "getBinary", [e.tx_data])[0] or b"")
                            self._warn_early(u, e)
                            if buf:
                                self.late.append((e, buf))
                    self._update(u)
                    self.call(u, "enterStepMode")
                continue
            u.t = target
        return bool(event)

    def step_early(self, u: _Unit, limit: float) -> bool:
        """One DoStep towards limit of an FMU that may return early. True when it did: the
        instant of its return handled there (its Tx clock read, one warning, its buffer on
        the wire at that instant); False at the full return (eventHandlingNeeded kept for
        the instant at limit)."""
        t0 = u.t
        event, _, early, last = self.call(u, "doStep", u.t, limit - u.t)
        if early and last < limit - _TINY_S:
            u.stalls = u.stalls + 1 if last <= t0 else 0
            if u.stalls > MAX_ITERATIONS:
                raise SimulationError(f"{u.name} at t = {u.t:g} s", "returns early again and again without "
                                                                      "advancing (fmi3DoStep)")
            u.t = max(t0, float(last))
            if event:
                self.instant(u.t, [u], early=u)
            return True
        u.t = limit
        u.event_pending = bool(event)
        return False

    def _warn_early(self, u: _Unit, e: Endpoint):
        if u.name not in self.warned_early:
            self.warned_early.add(u.name)
            self.warnings.append(f"{u.name}: its Tx clock {e.terminal}.Tx_Clock ticked at an early return "
                                 f"(t = {u.t:g} s), which FMI-LS-BUS forbids (a triggered Tx clock only at a "
                                 "full return); its buffer is taken there")

    def _update(self, u: _Unit):
        for _ in range(MAX_ITERATIONS):
            if not self.call(u, "updateDiscreteStates")[0]:
                return
        raise SimulationError(f"{u.name} at t = {u.t:g} s", f"fmi3UpdateDiscreteStates asks for another update "
                                                            f"after {MAX_ITERATIONS}")

    def next_delivery(self):
        best = None
        for u in self.net_units:
            for e in u.countdown:
                t = u.next_s[id(e)]
                if t is not None and (best is None or t < best):
                    best = t
        return best

    def instant(self, t: float, evented=(), *, in_event_mode=False, early=None):
        """Every buffer due at t moved (the module docstring's order); every FMU that took
        part left in Step Mode. evented: FMUs at t whose DoStep asked for Event Mode
        (in_event_mode: they are in it, as after initialisation; early: the one that
        returned early at t)."""
        touched: list[_Unit] = []
        inbox: dict[int, tuple] = {}

        def bring(u, past_s=None):
            if u.in_event:
                return
            target = t if past_s is None else max(past_s, u.t)
            if target - u.t > _TINY_S:
                self.advance(u, target)
            self.call(u, "enterEventMode")
            u.in_event = True
            touched.append(u)

        def route(e: Endpoint, buf: bytes):
            # to a bus simulation as it is; from one, recorded; between nodes, forwarded
            if e.to_bus:
                pass
            elif self.units[e.fmu].info.is_bus_simulation:
                self._record_delivery([buf], t)   # a bus simulation's own triggered Tx clock
            else:
                buf = self._direct(buf, t, e)
            if not buf:
                return
            for peer in e.peers:
                inbox.setdefault(id(peer), (peer, bytearray()))[1].extend(buf)

        def collect(units):
            for u in units:
                for e in u.triggered:
                    if self.call(u, "getClock", [e.tx_clock])[0]:
                        if u is early:
                            self._warn_early(u, e)
                        buf = bytes(self.call(u, "getBinary", [e.tx_data])[0] or b"")
                        if buf:
                            route(e, buf)

        evented = list(evented)
        for u in self.net_units:
            if u.event_pending and abs(u.t - t) <= _TINY_S and u not in evented:
                evented.append(u)
        for u in evented:
            u.event_pending = False
            if not in_event_mode:
                self.call(u, "enterEventMode")
            u.in_event = True
            touched.append(u)
        # the deliveries due at t, per FMU with countdown Tx clocks
        for u in self.net_units:
            due = [e for e in u.countdown if u.next_s[id(e)] is not None and u.next_s[id(e)] <= t + _EPS_S]
            if not due:
                continue
            announced = min(u.next_s[id(e)] for e in due)
            bring(u, announced + _PAST_S)
            for e in due:
                u.next_s[id(e)] = None
            self.call(u, "setClock", [e.tx_clock for e in due], [True] * len(due))
            bufs = [bytes(b or b"") for b in self.call(u, "getBinary", [e.tx_data for e in due])]
            self._record_delivery(bufs, announced)
            for e, buf in zip(due, bufs):
                if buf:
                    for peer in e.peers:
                        inbox.setdefault(id(peer), (peer, bytearray()))[1].extend(buf)
        late, self.late = self.late, []
        for e, buf in late:
            route(e, buf)
        collect(list(touched))
        updated = set()
        for _ in range(MAX_ITERATIONS):
            if not inbox:
                break
            items = list(inbox.values())
            inbox.clear()
            receivers = []
            for peer, _buf in items:
                u = self.units[peer.fmu]
                if not u.in_event:
                    bring(u)
                    collect([u])   # what it sends at its own return to t goes out before it receives
            for peer, buf in items:
                u = self.units[peer.fmu]
                receivers.append(u)
                self.call(u, "setClock", [peer.rx_clock], [True])
                self.call(u, "setBinary", [peer.rx_data], [bytes(buf)])
            receivers = list(dict.fromkeys(receivers))
            for u in receivers:
                self._update(u)
                updated.add(u.name)
            collect(receivers)   # a Tx clock that ticks in answer
        else:
            raise SimulationError(f"t = {t:g} s", f"the network FMUs kept answering each other for "
                                                  f"{MAX_ITERATIONS} rounds in one instant")
        for u in touched:
            if u.name not in updated:
                self._update(u)
            if u.countdown:
                self._intervals(u)
            self.call(u, "enterStepMode")
            u.in_event = False

    def _direct(self, buf: bytes, t: float, e: Endpoint) -> bytes:
        """A Tx buffer for the directly coupled nodes: without its Configuration operations
        (a bus simulation's); its Transmits recorded. A buffer that does not decode goes
        as it is (the receivers answer it)."""
        from ...can_bus import lsbus_can as ls
        decoded = ls.decode(buf)
        if decoded.errors:
            return buf
        ops = [op for op in decoded.operations
               if not isinstance(op, (ls.BaudRateConfiguration, ls.ArbitrationLostConfiguration))]
        if ops:
            self._log_frames([op for op in ops if isinstance(op, (ls.CanTransmit, ls.CanFdTransmit))], t)
        return ls.encode_all(ops) if ops else b""

    def _record_delivery(self, buffers: list[bytes], t_s: float):
        """The frames of one delivery of a bus simulation, from the buffers its terminals
        gave: every frame once, however many receivers got it (the sender's Confirm is not
        a frame); in the order they came."""
        from ...can_bus import lsbus_can as ls
        out, count = [], {}
        for buf in buffers:
            here = {}
            for op in ls.decode(buf).operations:
                if isinstance(op, (ls.CanTransmit, ls.CanFdTransmit)):
                    key = (type(op).__name__, op.id, bytes(op.data), bool(op.ide))
                    here[key] = here.get(key, 0) + 1
                    if here[key] > count.get(key, 0):
                        count[key] = here[key]
                        out.append(op)
        self._log_frames(out, t_s)

    def _log_frames(self, ops, t_s: float):
        import can
        from ...can_bus import lsbus_can as ls
        for op in ops:
            data = bytes(op.data)
            self.frames.append((t_s, int(op.id), data))
            if self.monitor is not None:
                fd = isinstance(op, ls.CanFdTransmit)
                msg = can.Message(arbitration_id=int(op.id), data=data, timestamp=t_s, is_extended_id=bool(op.ide),
                                  is_fd=fd, bitrate_switch=bool(getattr(op, "brs", False)))
                self.monitor.on_frame(msg, t_s)

    def _intervals(self, u: _Unit):
        from fmpy.fmi3 import fmi3Float64, fmi3IntervalQualifier, fmi3ValueReference

        from .slave import INTERVAL_CHANGED, INTERVAL_NOT_YET_KNOWN, INTERVAL_UNCHANGED
        n = len(u.countdown)
        values, qualifiers = (fmi3Float64 * n)(), (fmi3IntervalQualifier * n)()
        self.call(u, "getIntervalDecimal", (fmi3ValueReference * n)(*[e.tx_clock for e in u.countdown]),
                  values, qualifiers)
        for e, v, q in zip(u.countdown, values, qualifiers):
            if q == INTERVAL_CHANGED:
                u.next_s[id(e)] = u.t + v
            elif q == INTERVAL_NOT_YET_KNOWN:
                u.next_s[id(e)] = None
            elif q != INTERVAL_UNCHANGED:
                raise SimulationError(f"{u.name} at t = {u.t:g} s", f"fmi3GetIntervalDecimal: unknown qualifier {q}")

    # ---- the run -------------------------------------------------------------------------------

    def run(self, stack, tmp: Path) -> dict:
        w = self.w
        h = w.step_s
        n_steps = int(round(self.stop_s / h))
        self._open(stack, tmp)
        self._wire_inputs()
        plants = [self.units[n] for n in self.sys.plants]
        self.net_units = net = [self.units[n] for n in self.sys.network_fmus]
        # the plants first: their outputs at the start are the network FMUs' inputs there
        for u in plants:
            if u.version == 2:
                u.fmi2.start(dict(w.fmus[u.name].parameters), 0.0, self.stop_s)
            else:
                self._set_parameters(u)
                self.call(u, "enterInitializationMode", None, 0.0, self.stop_s)
                self.call(u, "exitInitializationMode")
            self.read_outputs(u)
        for u in net:
            self._set_parameters(u)
            self.call(u, "enterInitializationMode", None, 0.0, self.stop_s)
            self.set_inputs(u)
            self.call(u, "exitInitializationMode")
        # out of initialisation into Event Mode at the start: every node's Tx clock read there
        self.instant(0.0, net, in_event_mode=True)
        for u in net:
            self.read_outputs(u)
        # the recorded columns, one array for the run (a row of dicts would take gigabytes
        # over a long run of many outputs)
        columns = ["t_s"] + [f"{u.name}.{n}" for u in self.units.values() for _, _, names in u.outputs
                             for n in names]
        data = np.empty((n_steps + 1, len(columns)))
        self._row(data, 0, 0.0)
        order = [u for u in net if not u.countdown] + [u for u in net if u.countdown]
        early = [u for u in net if u.early and not u.countdown]
        for step in range(n_steps):
            T, T1 = step * h, (step + 1) * h
            for u in plants:   # 1.
                self.set_inputs(u)
                if u.version == 2:
                    u.t = T
                    u.step(T, h)
                else:
                    u.t = T
                    self.call(u, "doStep", T, h)
                u.t = T1
            for u in plants:
                self.read_outputs(u)
            for u in net:      # 2.
                self.set_inputs(u)
            while True:        # 3.
                t_next = self.next_delivery()
                last = t_next is None or t_next >= T1 - _EPS_S
                limit = T1 if last else t_next
                # a node that may return early gets there first: what it sends on the way
                # goes out at its own instant, before the bus moves past it
                if any(self.step_early(u, limit) for u in early if limit - u.t > _TINY_S):
                    continue
                if last:
                    break
                self.instant(t_next)
            evented = []       # 4.
            for u in order:
                if u.early:
                    while T1 - u.t > _TINY_S:
                        self.step_early(u, T1)
                elif self.advance(u, T1) and not u.countdown:
                    evented.append(u)
            self.instant(T1, evented)
            for u in net:      # 5.
                self.read_outputs(u)
            self._row(data, step + 1, T1)
            if self.progress is not None:
                self.progress(step + 1, n_steps)
        result = {key: data[:, j].copy() for j, key in enumerate(columns)}
        result["frames"] = self.frames
        result["warnings"] = self.warnings + self.fmu_warnings()
        return result

    def fmu_warnings(self) -> list[str]:
        """What the FMUs logged as fmi3Warning: the first FMU_WARNINGS_KEPT of each, and how
        many more."""
        out = []
        for u in self.units.values():
            out += [f"{u.name} logged: {' '.join(text.split())}" for text in u.logged_warnings]
            if u.n_logged_warnings > len(u.logged_warnings):
                out.append(f"{u.name} logged {u.n_logged_warnings - len(u.logged_warnings)} more warnings")
        return out

    def _row(self, data, k: int, t_s: float) -> None:
        row = data[k]
        row[0] = t_s
        j = 1
        for u in self.units.values():
            for got in u.last:
                row[j:j + len(got)] = got
                j += len(got)


def simulate_lsbus_system(system_or_path, stop_time_s: float | None = None, *, log_path=None,
                          progress=None) -> dict:
    """Run the system (an LsBusSystem, or a path for load_system) from 0 to stop_time_s
    (None: the wiring file's stop_time_s) at its step_s; the result as the module
    docstring says. progress(done, total): after every step."""
    from ...can_bus.log import DEFAULT_LOG_EPOCH_S
    from ...nodes.monitor import Monitor
    from ..fmi2.master import MAX_STEPS

    system = system_or_path if isinstance(system_or_path, LsBusSystem) else load_system(system_or_path)
    w = system.wiring
    stop = w.stop_time_s if stop_time_s is None else stop_time_s
    if stop is None:
        raise InputError("stop_time_s", f"the wiring file {w.path} gives no stop_time_s: give one")
    if isinstance(stop, bool) or not (isinstance(stop, (int, float)) and math.isfinite(stop) and stop > 0):
        raise InputError("stop_time_s", f"must be a number of seconds > 0 (got {stop!r})")
    steps = stop / w.step_s
    if not steps <= MAX_STEPS:
        raise InputError("stop_time_s", f"{stop:g} s at the system's step {w.step_s:g} s is {steps:.3g} steps; "
                                        f"at most {MAX_STEPS:.0e}")
    log = Path(log_path) if log_path is not None else None
    monitor = Monitor(str(log), keep=False, log_epoch_s=DEFAULT_LOG_EPOCH_S) if log is not None else None
    done = False
    try:
        with ExitStack() as stack:
            tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="fmu_setm_cosim_")))
            run = _Run(system, float(stop), monitor, progress)
            result = run.run(stack, tmp)
        done = True
    finally:
        if monitor is not None and monitor.logger is not None:
            monitor.logger.stop()
        if not done and log is not None:
            # a log that stops where the run failed looks like a whole run's
            log.unlink(missing_ok=True)
    return result
