"""FMI-LS-BUS 1.0 with FMUs this package did not build (tests/lsbus_foreign.py: a C CAN node
and a strict C bus simulation written from the standard's text), run by a small importer
written here on fmpy's FMU3Slave.

The importer's order per event instant is the one that runs the standard's own demos
(set the bus's due countdown Tx clocks -> nodes GetClock/GetBinary(Tx) -> bus SetClock/
SetBinary(Rx) -> bus GetBinary(Tx) -> nodes SetClock/SetBinary(Rx) -> UpdateDiscreteStates
on all -> the bus's GetIntervalDecimal -> EnterStepMode); between instants every FMU steps
to the next grid point (STEP_S) or the bus's next announced tick, whichever comes first.

Delivery times are checked against a frame's bit time computed here (eof_bits: the bits
from SOF to the end of EOF, stuff bits over SOF..CRC), independently of the bus's C and
of fmu_setm.can_bus.timing, and the three are held to agree; where several frames meet,
against a one-wire reference written here too (reference_deliveries).

What runs: two C nodes on the strict C bus (silence until every node configured, exact
bit times at 100 kbit/s, Confirm, both arbitration-lost behaviours, any FMU order); C
nodes on the package's bus simulation (its timing at their configured rate); Format
Error, Status BUS_OFF and Wakeup on both buses; the package's ECUs on the strict bus
(alone, with a C node among them, at another rate than a C node, coupled directly to a C
node, under an importer of any order); the exported paper system under the package's
master with the strict bus in its bus's place; and that master hosting the C FMUs from a
wiring file."""

import random
import shutil
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

pytestmark = [pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is needed to build the test FMUs"),
              pytest.mark.xdist_group("lsbus_foreign")]

fmpy = pytest.importorskip("fmpy")
from fmpy.fmi3 import (FMU3Slave, fmi3Float64, fmi3IntervalChanged, fmi3IntervalNotYetKnown,  # noqa: E402
                       fmi3IntervalQualifier, fmi3IntervalUnchanged, fmi3ValueReference)
from fmpy.validation import validate_fmu  # noqa: E402

import lsbus_foreign as foreign  # noqa: E402
from fmu_setm.can_bus import lsbus_can as ls  # noqa: E402
from fmu_setm.can_bus.timing import frame_bits  # noqa: E402
from fmu_setm.fmi.fmi3.build import known_fmpy_false_positive  # noqa: E402

RATE_BPS = 100_000
STEP_S = 0.001
T_EPS_S = 1e-12
MAX_ROUNDS = 10


# ---- a frame's bit time, written out here ------------------------------------------------

def _bits(value, width):
    return [(value >> k) & 1 for k in range(width - 1, -1, -1)]


def eof_bits(frame_id, data, extended=False):
    """Bits of a classic data frame from SOF to the end of EOF (ISO 11898-1): SOF, the
    arbitration and control fields, data, CRC-15 (stuffed: a complementary bit after five
    equal bits, counting towards the next run), then CRC delimiter, ACK slot, ACK
    delimiter and 7 EOF bits."""
    if extended:
        head = [0] + _bits(frame_id >> 18, 11) + [1, 1] + _bits(frame_id & 0x3FFFF, 18) + [0, 0, 0]
    else:
        head = [0] + _bits(frame_id, 11) + [0, 0, 0]
    bits = head + _bits(len(data), 4) + [b for byte in data for b in _bits(byte, 8)]
    crc = 0
    for b in bits:
        feedback = ((crc >> 14) & 1) ^ b
        crc = (crc << 1) & 0x7FFF
        if feedback:
            crc ^= 0x4599
    bits += _bits(crc, 15)
    stuffed, run, last = 0, 0, None
    for b in bits:
        run = run + 1 if b == last else 1
        last = b
        if run == 5:
            stuffed += 1
            last, run = 1 - b, 1
    return len(bits) + stuffed + 3 + 7


def eof_s(frame_id, data, rate_bps=RATE_BPS):
    return eof_bits(frame_id, data) / rate_bps


def test_bit_time_written_here_agrees_with_the_package_timing():
    # frames with few and with many stuff bits; the package counts the 3-bit IFS in too
    for fid, data in [(0x123, bytes([0, 0x11, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77])), (0x000, b"\x00" * 8),
                      (0x7FF, b"\xff" * 8), (0x100, b""), (0x555, b"\xaa\x55")]:
        assert eof_bits(fid, data) == frame_bits(fid, data) - 3
    # 0 bytes of id 0: SOF + 11 zeros already forces stuff bits
    assert eof_bits(0, b"") > 44


# ---- the importer ---------------------------------------------------------------------------

class Log(list):
    def __call__(self, env, status, category, message):
        self.append((status, message.decode()))

    def text(self):
        return "\n".join(m for _, m in self)


_unzipped = {}


def unzip(path, folder):
    key = (str(path), str(folder))
    if key not in _unzipped:
        target = Path(folder) / f"{Path(path).stem}-unzipped"
        _unzipped[key] = (fmpy.extract(str(path), str(target)), fmpy.read_model_description(str(path)))
    return _unzipped[key]


class Instance:
    """One FMU instance: instantiated with Event Mode, parameters set, initialised (it is
    then in Event Mode at t = 0)."""

    def __init__(self, path, folder, name, **params):
        unzipped, md = unzip(path, folder)
        self.name = name
        self.vars = {v.name: v for v in md.modelVariables}
        self.vr = {n: v.valueReference for n, v in self.vars.items()}
        self.log = Log()
        self.slave = FMU3Slave(guid=md.guid, unzipDirectory=unzipped,
                               modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        self.slave.instantiate(eventModeUsed=True, logMessage=self.log)
        self.slave.enterInitializationMode(startTime=0.0)
        for key, value in params.items():
            self.set(key, value)
        self.slave.exitInitializationMode()

    def set(self, name, value):
        kind = self.vars[name].type
        setter = {"Float64": self.slave.setFloat64, "Int32": self.slave.setInt32,
                  "Boolean": self.slave.setBoolean, "String": self.slave.setString}[kind]
        setter([self.vr[name]], [value])

    def get(self, name):
        kind = self.vars[name].type
        getter = {"Float64": self.slave.getFloat64, "Int32": self.slave.getInt32,
                  "Boolean": self.slave.getBoolean, "String": self.slave.getString}[kind]
        return getter([self.vr[name]])[0]

    def close(self):
        self.slave.terminate()
        self.slave.freeInstance()


@dataclass
class Node:
    """A network FMU and the bus terminal it is wired to."""
    fmu: Instance
    port: int             # k of NodeK on the bus
    terminal: str = "CAN"
    sent: list = field(default_factory=list)        # (t_s, operations)
    received: list = field(default_factory=list)    # (t_s, operations)


class System:
    """The bus simulation and its nodes, stepped by the test. shuffle: a random.Random that
    reorders the FMUs within every phase of every instant (data flow stays: Tx before the
    bus, the bus before Rx)."""

    def __init__(self, bus: Instance, nodes: list[Node], step_s=STEP_S, shuffle=None, inputs=None):
        self.bus, self.nodes, self.step_s, self.rng = bus, nodes, step_s, shuffle
        # inputs(t1_s): at each grid point, before the steps to the next one t1_s, set the
        # inputs as of t1_s (what plants stepped first give their network FMUs)
        self.inputs = inputs
        self.t = 0.0
        self.k = 0
        self.announced = {n.port: None for n in nodes}
        # initialisation ended in Event Mode: the first instant is t = 0
        self._instant(due=[])

    def order(self, items):
        items = list(items)
        if self.rng is not None:
            self.rng.shuffle(items)
        return items

    def all_fmus(self):
        return ([self.bus] if self.bus is not None else []) + [n.fmu for n in self.nodes]

    def _instant(self, due):
        # a bus may announce a tick at this very instant (interval 0): served in the same
        # Event Mode, as super-dense time
        for _ in range(MAX_ROUNDS):
            self._round(due)
            due = [p for p, a in self.announced.items() if a is not None and abs(a - self.t) <= T_EPS_S]
            if not due:
                break
        else:
            raise AssertionError(f"t={self.t}: the bus keeps announcing ticks at this instant")
        for f in self.order(self.all_fmus()):
            f.slave.enterStepMode()

    def _round(self, due):
        bus, t = self.bus, self.t
        if due:
            bus.slave.setClock([bus.vr[f"Node{p}.Tx_Clock"] for p in due], [True] * len(due))
        sent = {}
        for node in self.order(self.nodes):
            f = node.fmu
            if f.slave.getClock([f.vr[f"{node.terminal}.Tx_Clock"]])[0]:
                data = f.slave.getBinary([f.vr[f"{node.terminal}.Tx_Data"]])[0] or b""
                if data:
                    sent[node.port] = data
                    node.sent.append((t, ls.decode(data).operations))
        if bus is None:
            got = self._direct(sent)
        else:
            for port in self.order(sent):
                bus.slave.setClock([bus.vr[f"Node{port}.Rx_Clock"]], [True])
                bus.slave.setBinary([bus.vr[f"Node{port}.Rx_Data"]], [sent[port]])
            got = {}
            for port in self.order(due):
                data = bus.slave.getBinary([bus.vr[f"Node{port}.Tx_Data"]])[0] or b""
                if data:
                    got[port] = data
        for node in self.order(self.nodes):
            if node.port in got:
                f = node.fmu
                f.slave.setClock([f.vr[f"{node.terminal}.Rx_Clock"]], [True])
                f.slave.setBinary([f.vr[f"{node.terminal}.Rx_Data"]], [got[node.port]])
                node.received.append((t, ls.decode(got[node.port]).operations))
        for f in self.order(self.all_fmus()):
            f.slave.updateDiscreteStates()
        if bus is None:
            return
        ports = list(self.announced)
        n = len(ports)
        intervals, qualifiers = (fmi3Float64 * n)(), (fmi3IntervalQualifier * n)()
        bus.slave.getIntervalDecimal((fmi3ValueReference * n)(*[bus.vr[f"Node{p}.Tx_Clock"] for p in ports]),
                                     intervals, qualifiers)
        for p, interval, q in zip(ports, intervals, qualifiers):
            if q == fmi3IntervalChanged:
                self.announced[p] = t + interval
            elif q == fmi3IntervalNotYetKnown:
                self.announced[p] = None
            else:
                assert q == fmi3IntervalUnchanged and self.announced[p] is not None

    def _direct(self, sent):
        """Nodes coupled directly (bus None): each buffer goes at once to every other node,
        without its Configuration operations (they address a bus simulation)."""
        got = {}
        for port, data in sent.items():
            ops = [op for op in ls.decode(data).operations
                   if not isinstance(op, (ls.BaudRateConfiguration, ls.ArbitrationLostConfiguration))]
            for node in self.nodes:
                if node.port != port and ops:
                    got[node.port] = got.get(node.port, b"") + ls.encode_all(ops)
        return got

    def run(self, stop_s):
        while True:
            grid = (self.k + 1) * self.step_s
            if self.inputs is not None and abs(self.t - self.k * self.step_s) <= T_EPS_S:
                self.inputs(grid)
            ticks = [a for a in self.announced.values() if a is not None]
            target = min([grid] + ticks)
            if target > stop_s + T_EPS_S:
                return
            events = []
            for f in self.order(self.all_fmus()):
                event, terminate, early, _ = f.slave.doStep(self.t, target - self.t)
                assert not terminate and not early, f"{f.name} returned early or asked to terminate"
                events.append(event)
            self.t = target
            if abs(target - grid) <= T_EPS_S:
                self.k += 1
            due = [p for p, a in self.announced.items() if a is not None and abs(a - target) <= T_EPS_S]
            if due or any(events):
                for f in self.order(self.all_fmus()):
                    f.slave.enterEventMode()
                self._instant(due)

    def close(self):
        for f in self.all_fmus():
            f.close()


# ---- the C node's log -----------------------------------------------------------------------

@dataclass(frozen=True)
class Line:
    direction: str     # rx / tx
    t_s: float
    op: str
    args: dict


def read_log(path):
    out = []
    for text in Path(path).read_text().splitlines():
        direction, t, op, *rest = text.split()
        out.append(Line(direction, float(t), op, dict(kv.split("=", 1) for kv in rest)))
    return out


def frames(lines, direction, op="transmit"):
    """(t_s, id, data bytes) of the log's frames."""
    return [(x.t_s, int(x.args["id"]), bytes.fromhex(x.args["data"])) for x in lines
            if x.direction == direction and x.op == op]


def ids(lines, op):
    return [(x.t_s, int(x.args["id"])) for x in lines if x.direction == "rx" and x.op == op]


# ---- fixtures ---------------------------------------------------------------------------------

@pytest.fixture(scope="session")
def fmus(tmp_path_factory):
    return foreign.ForeignFmus(tmp_path_factory.mktemp("lsbus_foreign"))


@pytest.fixture(scope="session")
def package_bus(tmp_path_factory):
    """The package's bus simulation FMU of n nodes, built once per n."""
    from fmu_setm.fmi.lsbus.bus import build_bus_fmu3

    folder, built = tmp_path_factory.mktemp("package_bus"), {}

    def get(n_nodes):
        if n_nodes not in built:
            built[n_nodes] = build_bus_fmu3(folder / str(n_nodes), n_nodes)
        return built[n_nodes]
    return get


@pytest.fixture
def make_system(fmus, package_bus, tmp_path):
    """C nodes on a bus: make_system([{params of node 1}, ...], bus="strict" (the C bus) or
    "package" (fmu_setm's), shuffle=rng). Every node logs to a file of its own."""
    made = []

    def make(node_params, bus="strict", shuffle=None):
        n = len(node_params)
        path = fmus.bus(n) if bus == "strict" else package_bus(n)
        bus_fmu = Instance(path, tmp_path, "bus")
        nodes = []
        for k, params in enumerate(node_params, start=1):
            params = {"log_path": str(tmp_path / f"node{k}-{len(made)}.log"), **params}
            nodes.append(Node(Instance(fmus.node(), tmp_path, f"node{k}", **params), port=k))
        system = System(bus_fmu, nodes, shuffle=shuffle)
        made.append(system)
        return system

    yield make
    for system in made:
        system.close()


@pytest.fixture
def c_system(make_system):
    """Two C nodes on the strict C bus."""
    return lambda node1=None, node2=None, shuffle=None: make_system([node1 or {}, node2 or {}], shuffle=shuffle)


def logs(system):
    return [read_log(n.fmu.get("log_path")) for n in system.nodes]


# ---- the FMUs themselves ------------------------------------------------------------------------

def test_both_foreign_fmus_validate_and_declare_ls_bus(fmus):
    node_problems = [p for p in validate_fmu(str(fmus.node()))
                     if not known_fmpy_false_positive(p, frozenset({"CAN.Tx_Clock"}))]
    assert node_problems == []
    assert validate_fmu(str(fmus.bus(2))) == []
    assert validate_fmu(str(fmus.bus(3))) == []
    from lxml import etree
    schema = etree.XMLSchema(etree.parse(str(Path(fmpy.__file__).parent / "schema" / "fmi3" /
                                             "fmi3TerminalsAndIcons.xsd")))
    for path, bus_sim, terminals in [(fmus.node(), "false", ["CAN"]),
                                     (fmus.bus(3), "true", ["Node1", "Node2", "Node3"])]:
        with zipfile.ZipFile(path) as z:
            tree = etree.fromstring(z.read(foreign.TERMINALS_PATH))
            manifest = ET.fromstring(z.read(foreign.MANIFEST_PATH))
            md = ET.fromstring(z.read("modelDescription.xml"))
        schema.assertValid(tree)
        found = tree.findall("Terminals/Terminal")
        assert [t.get("name") for t in found] == terminals
        for t in found:
            (config,) = t.findall("Terminal")
            assert (config.get("name"), config.get("terminalKind"), config.get("matchingRule")) == \
                ("Configuration", "org.fmi-ls-bus.network-terminal.configuration", "bus")
        ns = "{http://fmi-standard.org/fmi-ls-manifest}"
        assert manifest.get(f"{ns}fmi-ls-description") == foreign.LS_DESCRIPTION
        assert manifest.get("isBusSimulationFMU") == bus_sim
        assert md.find("CoSimulation").get("mightReturnEarlyFromDoStep") == "false"


def test_the_node_sends_its_configuration_then_its_frame_in_the_initial_event_mode(fmus, tmp_path):
    node = Instance(fmus.node(), tmp_path, "alone")
    s, vr = node.slave, node.vr
    assert s.getClock([vr["CAN.Tx_Clock"]]) == [True]
    assert s.getClock([vr["CAN.Tx_Clock"]]) == [False]   # an output clock reads active once
    data = s.getBinary([vr["CAN.Tx_Data"]])[0]
    # the golden bytes of a 100 kbit/s CAN_BAUDRATE Configuration, then the frame 0x123
    assert data.hex().upper().startswith("400000000D00000001A0860100")
    frame = bytes([0, 0x11, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77])
    # the package's codec reads the C packing the same
    assert ls.decode(data).operations == (ls.BaudRateConfiguration(ls.CONFIG_CAN_BAUDRATE, 100000),
                                          ls.CanTransmit(0x123, False, False, frame))
    s.updateDiscreteStates()
    s.enterStepMode()
    # off its period: a full return with nothing to send asks for no event
    for i in range(9):
        event, _, early, _ = s.doStep(i * STEP_S, STEP_S)
        assert not event and not early
    event, _, early, _ = s.doStep(9 * STEP_S, STEP_S)
    assert event and not early
    s.enterEventMode()
    assert s.getClock([vr["CAN.Tx_Clock"]]) == [True]
    second = ls.decode(s.getBinary([vr["CAN.Tx_Data"]])[0]).operations
    assert [(op.id, op.data[0]) for op in second] == [(0x123, 1)]
    node.close()


# ---- two C nodes on the strict C bus ----------------------------------------------------------

def test_strict_bus_is_silent_until_every_node_has_configured(c_system):
    system = c_system(node1={}, node2={"config_time_s": 0.025, "first_frame_s": -1.0})
    system.run(0.062)
    log1, log2 = logs(system)
    sent = frames(log1, "tx")
    assert [t for t, _, _ in sent] == pytest.approx([0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 0.06], abs=T_EPS_S)
    got = frames(log2, "rx")
    # the frames of 0, 10 and 20 ms met a bus that node 2 had not configured: dropped
    assert system.bus.get("frames_dropped") == 3
    assert "Not all nodes have configured a baud rate (Node2 has not)" in system.bus.log.text()
    assert [d for _, _, d in got] == [d for _, _, d in sent[3:]]
    for (t_rx, fid, data), (t_tx, _, _) in zip(got, sent[3:]):
        assert fid == 0x123
        assert t_rx == pytest.approx(t_tx + eof_s(fid, data), abs=T_EPS_S)
    # each delivered frame confirmed to its sender at its end of frame, nothing else
    assert ids(log1, "confirm") == pytest.approx([(t, 0x123) for t, _, _ in got], abs=T_EPS_S)
    assert system.bus.get("frames_delivered") == 4 and system.bus.get("baud_rate_bps") == RATE_BPS
    assert system.nodes[1].fmu.get("rx_count") == 4
    assert system.nodes[1].fmu.get("last_rx_time_s") == pytest.approx(got[-1][0], abs=T_EPS_S)


def test_a_node_that_never_configures_keeps_the_strict_bus_silent(c_system):
    system = c_system(node1={"frame_id": 0x321}, node2={"baud_rate_bps": 0, "frame_id": 0x100})
    system.run(0.045)
    log1, log2 = logs(system)
    assert len(frames(log1, "tx")) == len(frames(log2, "tx")) == 5
    assert frames(log1, "rx") == frames(log2, "rx") == []
    assert ids(log1, "confirm") == ids(log2, "confirm") == []
    assert system.bus.get("frames_delivered") == 0 and system.bus.get("frames_dropped") == 10
    assert system.bus.get("baud_rate_bps") == 0
    assert system.bus.log.text().count("Not all nodes have configured a baud rate (Node2 has not)") == 10


@pytest.mark.parametrize("bus", ["strict", "package"])
@pytest.mark.parametrize("behaviour", ["DISCARD_AND_NOTIFY", "BUFFER_AND_RETRANSMIT"])
def test_same_instant_sends_arbitration(make_system, behaviour, bus):
    code = {"BUFFER_AND_RETRANSMIT": 1, "DISCARD_AND_NOTIFY": 2}[behaviour]
    one = {"first_frame_s": 0.01, "frame_period_s": 0.0, "arbitration_lost_behavior": code}
    system = make_system([{**one, "frame_id": 0x100}, {**one, "frame_id": 0x200}], bus=bus)
    system.run(0.02)
    log1, log2 = logs(system)
    (t1, _, d1), = frames(log1, "tx")
    (t2, _, d2), = frames(log2, "tx")
    assert t1 == t2 == pytest.approx(0.01, abs=T_EPS_S)
    winner_eof = t1 + eof_s(0x100, d1)
    assert frames(log2, "rx") == [(pytest.approx(winner_eof, abs=T_EPS_S), 0x100, d1)]
    assert ids(log1, "confirm") == [(pytest.approx(winner_eof, abs=T_EPS_S), 0x100)]
    if behaviour == "DISCARD_AND_NOTIFY":
        (t_lost, lost), = ids(log2, "arbitration_lost")
        assert lost == 0x200 and t1 <= t_lost <= winner_eof
        assert frames(log1, "rx") == [] and ids(log2, "confirm") == []
        assert system.bus.get("frames_delivered") == 1
    else:
        # the loser goes on the wire 3 bits (interframe space) after the winner's end of frame
        loser_eof = winner_eof + 3 / RATE_BPS + eof_s(0x200, d2)
        assert frames(log1, "rx") == [(pytest.approx(loser_eof, abs=T_EPS_S), 0x200, d2)]
        assert ids(log2, "confirm") == [(pytest.approx(loser_eof, abs=T_EPS_S), 0x200)]
        assert ids(log2, "arbitration_lost") == []
        assert system.bus.get("frames_delivered") == 2


def _rx_lines(system):
    return [[(x.t_s, x.op, tuple(sorted(x.args.items()))) for x in log if x.direction == "rx"]
            for log in logs(system)]


def test_an_importer_may_step_and_serve_the_fmus_in_any_order(c_system):
    # both nodes send at the same instants: arbitration every period, the order in which
    # their buffers reach the bus must not matter
    params = {"frame_period_s": 0.005, "arbitration_lost_behavior": 1}
    runs = []
    for seed in (None, 1, 2, 3):
        system = c_system(node1={**params, "frame_id": 0x2A0}, node2={**params, "frame_id": 0x0A0},
                          shuffle=None if seed is None else random.Random(seed))
        system.run(0.034)
        runs.append(_rx_lines(system))
    assert all(r == runs[0] for r in runs[1:])
    log1, log2 = logs(system)
    # every period: 0x0A0 wins, 0x2A0 follows 3 bits after its end of frame
    sent1, sent2 = frames(log1, "tx"), frames(log2, "tx")
    assert len(sent1) == len(sent2) == 7
    for (t, _, d1), (_, _, d2), (t_a, id_a, _), (t_b, id_b, _) in zip(sent1, sent2, frames(log1, "rx"),
                                                                      frames(log2, "rx"), strict=True):
        assert (id_a, id_b) == (0x0A0, 0x2A0)
        assert t_a == pytest.approx(t + eof_s(0x0A0, d2), abs=T_EPS_S)
        assert t_b == pytest.approx(t_a + 3 / RATE_BPS + eof_s(0x2A0, d1), abs=T_EPS_S)


# ---- the C node on the package's bus simulation ------------------------------------------------

def test_c_nodes_on_the_package_bus_are_timed_at_their_configured_rate(make_system):
    # the package's bus runs at 500 kbit/s until the nodes configure 100 kbit/s
    system = make_system([{}, {"first_frame_s": -1.0}], bus="package")
    system.run(0.035)
    log1, log2 = logs(system)
    sent, got = frames(log1, "tx"), frames(log2, "rx")
    assert len(sent) == 4 and [d for _, _, d in got] == [d for _, _, d in sent]
    for (t_rx, fid, data), (t_tx, _, _) in zip(got, sent):
        assert t_rx == pytest.approx(t_tx + eof_s(fid, data, RATE_BPS), abs=T_EPS_S)
    assert ids(log1, "confirm") == pytest.approx([(t, 0x123) for t, _, _ in got], abs=T_EPS_S)
    assert system.bus.get("frames_delivered") == 4


# ---- Format Error, Status, Wakeup: on the strict C bus and on the package's -----------------

BUSES = ["strict", "package"]
# the corrupt operations of node 1 (kind 1) and node 2 (kind 2, its frame id 0x124), byte for
# byte as node.c writes them
CORRUPT = {1: bytes.fromhex("99000000" "0c000000" "efbeadde"),
           2: bytes.fromhex("10000000" "14000000" "24010000" "00" "00" "0600" "eeeeeeee")}


@pytest.mark.parametrize("bus", BUSES)
def test_a_corrupt_operation_is_answered_with_a_format_error(make_system, bus):
    at = {"corrupt_time_s": 0.005, "frame_period_s": 0.0}
    system = make_system([{**at, "corrupt_kind": 1}, {**at, "corrupt_kind": 2, "frame_id": 0x124}], bus=bus)
    system.run(0.012)
    for log, kind in zip(logs(system), (1, 2)):
        (answer,) = [x for x in log if x.direction == "rx" and x.op == "format_error"]
        assert bytes.fromhex(answer.args["data"]) == CORRUPT[kind]
        assert 0.005 <= answer.t_s <= 0.005 + 1e-5
    # the nodes' good frames of t = 0 went through all the same
    assert [n.fmu.get("rx_count") for n in system.nodes] == [1, 1]
    assert [n.fmu.get("format_errors") for n in system.nodes] == [1, 1]


@pytest.mark.parametrize("bus", BUSES)
@pytest.mark.parametrize("n_nodes", [2, 3])
def test_no_confirm_when_every_other_node_is_bus_off(make_system, bus, n_nodes):
    quiet = {"first_frame_s": -1.0}
    # node 2 reports BUS_OFF at 15 ms; with 3 nodes node 3 stays ERROR_ACTIVE
    params = [{}, {**quiet, "bus_off_time_s": 0.015}] + [quiet] * (n_nodes - 2)
    system = make_system(params, bus=bus)
    system.run(0.035)
    log1 = logs(system)[0]
    sent = frames(log1, "tx")
    assert len(sent) == 4
    confirmed = [t for t, _ in ids(log1, "confirm")]
    ends = [t + eof_s(fid, data) for t, fid, data in sent]
    expect = ends if n_nodes == 3 else ends[:2]
    assert confirmed == pytest.approx(expect, abs=T_EPS_S)
    if n_nodes == 3:
        assert system.nodes[2].fmu.get("rx_count") == 4


@pytest.mark.parametrize("bus", BUSES)
def test_a_wakeup_reaches_every_other_node(make_system, bus):
    quiet = {"first_frame_s": -1.0}
    system = make_system([{**quiet, "wakeup_time_s": 0.004}, quiet, quiet], bus=bus)
    system.run(0.01)
    assert [n.fmu.get("wakeups") for n in system.nodes] == [0, 1, 1]
    for log in logs(system)[1:]:
        (w,) = [x for x in log if x.direction == "rx" and x.op == "wakeup"]
        assert 0.004 <= w.t_s <= 0.004 + 1e-5


# ---- the package's ECUs on the strict C bus -------------------------------------------------

def reference_deliveries(sent, rate_bps):
    """What one CAN wire does with `sent` [(t_s, sender, id, data)]: per sender a FIFO; when
    the wire is free, the head of lowest id among those that have arrived goes (buffered
    losers contend again), ends its EOF eof_bits later, and the wire is free again 3 bits
    (the interframe space) after. Returns [(t_eof_s, sender, id, data)]."""
    queues = {}
    for t, sender, fid, data in sorted(sent, key=lambda e: e[0]):
        queues.setdefault(sender, []).append((t, fid, data))
    free_s, out = -1.0, []
    while any(queues.values()):
        heads = {s: q[0] for s, q in queues.items() if q}
        start = max(free_s, min(h[0] for h in heads.values()))
        _, sender = min((h[1], s) for s, h in heads.items() if h[0] <= start + T_EPS_S)
        _, fid, data = queues[sender].pop(0)
        end = start + eof_bits(fid, data) / rate_bps
        out.append((end, sender, fid, data))
        free_s = end + 3 / rate_bps
    return out


@pytest.fixture(scope="module")
def paper_ecu(tmp_path_factory):
    from fmu_setm.fmi.lsbus.terminal import build_ecu_fmu3
    from fmu_setm.scenario import parse_scenario, scenario_text

    text, source = scenario_text("paper-published")
    return build_ecu_fmu3(tmp_path_factory.mktemp("paper_ecu"), text), parse_scenario(text, source)


@pytest.fixture
def ecu_system(fmus, paper_ecu, tmp_path):
    """The paper scenario's ECUs on the strict C bus, their sensors moving at their initial
    velocities (no plant: the position each grid point is x0 + v0 t)."""
    from fmu_setm.scenario import initial_position, initial_velocity

    made = []

    def make(shuffle=None, c_node=None):
        """c_node: also a C node (these parameters) on the last terminal of the bus."""
        path, sc = paper_ecu
        n = len(sc.vehicles)
        start = [(initial_position(sc, i), initial_velocity(sc, i)) for i in range(n)]
        bus = Instance(fmus.bus(n + (c_node is not None)), tmp_path, "bus")
        nodes = []
        for v, ((x, y), (vx, vy)) in enumerate(start, start=1):
            ecu = Instance(path, tmp_path, f"ECU_{v}", vehicle=v, x_m=x, y_m=y, vx_mps=vx, vy_mps=vy)
            nodes.append(Node(ecu, port=v))
        if c_node is not None:
            params = {"log_path": str(tmp_path / f"c_node-{len(made)}.log"), **c_node}
            extra = Node(Instance(fmus.node(), tmp_path, "c_node", **params), port=n + 1)

        def inputs(t1_s):
            for node, ((x, y), (vx, vy)) in zip(nodes, start):
                node.fmu.slave.setFloat64([node.fmu.vr["x_m"], node.fmu.vr["y_m"]], [x + vx * t1_s, y + vy * t1_s])

        system = System(bus, nodes + ([extra] if c_node is not None else []), step_s=sc.step_s, shuffle=shuffle,
                        inputs=inputs)
        system.start = start
        made.append(system)
        return system

    yield make
    for system in made:
        system.close()


def _transmits(records):
    return [(t, op) for t, ops in records for op in ops if isinstance(op, ls.CanTransmit)]


def _ecu_outcome(system):
    return [(_approx_times(n.received), n.fmu.get("frames_received"), n.fmu.get("estimate1_x_m"),
             n.fmu.get("estimate1_time_s")) for n in system.nodes]


def _approx_times(records):
    return [(round(t, 12), ops) for t, ops in records]


def test_the_package_ecus_on_the_strict_c_bus(ecu_system):
    from fmu_setm.can_bus.dbc import POSX_SCALE_M, state_frame_id

    system = ecu_system()
    stop_s = 1.6
    system.run(stop_s)
    bus = system.bus
    # every ECU configured the scenario's 500 kbit/s: the strict bus talks
    assert bus.get("baud_rate_bps") == 500_000 and bus.get("frames_dropped") == 0
    sent = [(t, n.port, op.id, op.data) for n in system.nodes for t, op in _transmits(n.sent)]
    expected = [d for d in reference_deliveries(sent, 500_000) if d[0] <= stop_s]
    assert len(expected) >= 16
    for node in system.nodes:
        got = [(t, op.id, op.data) for t, op in _transmits(node.received)]
        want = [(t, fid, data) for t, sender, fid, data in expected if sender != node.port]
        assert got == [(pytest.approx(t, abs=T_EPS_S), fid, data) for t, fid, data in want]
        confirms = [(t, op.id) for t, ops in node.received for op in ops if isinstance(op, ls.Confirm)]
        assert confirms == [(pytest.approx(t, abs=T_EPS_S), fid) for t, s, fid, _ in expected if s == node.port]
        assert node.fmu.get("frames_received") == len(want)
    # ECU_2's estimate of vehicle 1: the state frame vehicle 1 sent at 1.5 s, read at its
    # delivery, where x1 = x0 + v0 1.5 s
    (x0, _), (vx0, _) = system.start[0]
    (t_eof, _, _, _), = [d for d in expected if d[1] == 1 and d[2] == state_frame_id(1) and 1.5 <= d[0] < 1.6]
    ecu2 = system.nodes[1].fmu
    assert ecu2.get("estimate1_x_m") == pytest.approx(x0 + vx0 * 1.5, abs=POSX_SCALE_M / 2)
    assert ecu2.get("estimate1_time_s") == pytest.approx(t_eof, abs=T_EPS_S)


def test_a_mixed_system_the_c_node_and_the_package_ecus_on_the_strict_bus(ecu_system):
    system = ecu_system(c_node={"baud_rate_bps": 500_000, "frame_period_s": 0.05})
    stop_s = 0.6
    system.run(stop_s)
    assert system.bus.get("baud_rate_bps") == 500_000 and system.bus.get("frames_dropped") == 0
    *ecus, c_node = system.nodes
    sent = [(t, n.port, op.id, op.data) for n in system.nodes for t, op in _transmits(n.sent)]
    expected = [d for d in reference_deliveries(sent, 500_000) if d[0] <= stop_s]
    from_c = [d for d in expected if d[1] == c_node.port]
    assert len(from_c) == 12
    # the C node hears every ECU frame at its end of frame; the ECUs take its frames too
    got = frames(read_log(c_node.fmu.get("log_path")), "rx")
    assert got == [(pytest.approx(t, abs=T_EPS_S), fid, data) for t, s, fid, data in expected if s != c_node.port]
    for ecu in ecus:
        want = [(t, fid, data) for t, s, fid, data in expected if s != ecu.port]
        assert [(t, op.id, op.data) for t, op in _transmits(ecu.received)] == \
            [(pytest.approx(t, abs=T_EPS_S), fid, data) for t, fid, data in want]
        assert ecu.fmu.get("frames_received") == len(want)
    assert c_node.fmu.get("confirms") == len(from_c)


def test_a_c_node_at_another_rate_than_the_ecus_keeps_the_strict_bus_silent(ecu_system):
    system = ecu_system(c_node={"baud_rate_bps": 100_000})
    system.run(0.01)
    assert system.bus.get("frames_delivered") == 0 and system.bus.get("frames_dropped") == 8 + 2
    assert "Nodes configured differing baud rates (500000 and 100000 bit/s)" in system.bus.log.text()
    assert all(n.fmu.get("frames_received") == 0 for n in system.nodes[:-1])


def test_a_c_node_coupled_directly_to_a_package_ecu(fmus, paper_ecu, tmp_path):
    from fmu_setm.scenario import initial_position, initial_velocity

    path, sc = paper_ecu
    (x, y), (vx, vy) = initial_position(sc, 1), initial_velocity(sc, 1)
    ecu = Node(Instance(path, tmp_path, "ECU_2", vehicle=2, x_m=x, y_m=y, vx_mps=vx, vy_mps=vy), port=1)
    c_node = Node(Instance(fmus.node(), tmp_path, "c_node", log_path=str(tmp_path / "direct.log"),
                           frame_period_s=0.05), port=2)
    system = System(None, [ecu, c_node], step_s=sc.step_s)
    try:
        system.run(0.59)
        log = read_log(tmp_path / "direct.log")
        # the ECU's frames reach the C node at the instant it sent them; no Confirm, no
        # Configuration on a direct wire
        sent = [(t, op.id, op.data) for t, op in _transmits(ecu.sent)]
        assert len(sent) > 2 and all(abs(t / sc.step_s - round(t / sc.step_s)) < 1e-6 for t, _, _ in sent)
        assert frames(log, "rx") == sent
        assert [x.op for x in log if x.direction == "rx"] == ["transmit"] * len(sent)
        assert c_node.fmu.get("confirms") == 0
        assert ecu.fmu.get("frames_received") == c_node.fmu.get("tx_count") == 12
        assert ecu.fmu.get("lsbus_decode_errors") == 0
    finally:
        system.close()


def test_the_package_ecus_on_the_strict_bus_under_an_importer_of_any_order(ecu_system):
    runs = []
    for seed in (None, 7):
        system = ecu_system(shuffle=None if seed is None else random.Random(seed))
        system.run(0.6)
        runs.append(_ecu_outcome(system))
    assert runs[0] == runs[1]
    assert all(frames_received == 9 for _, frames_received, _, _ in runs[0])


# ---- the exported paper system under the package's master, on the strict C bus -------------

EXPORT_STOP_S = 0.5


@pytest.fixture(scope="module")
def paper_runs(tmp_path_factory):
    """The paper scenario exported as an FMI 3.0 system, run by fmu_setm's master for
    EXPORT_STOP_S twice: on its own bus simulation FMU and with that FMU replaced by the
    strict C bus (the same terminals Node1..NodeN)."""
    from fmu_setm.fmi.export import export
    from fmu_setm.fmi.fmi3.cosim import simulate_lsbus_system
    from fmu_setm.fmi.fmi3.wiring import FmuEntry, dumps_wiring, load_wiring

    out = tmp_path_factory.mktemp("paper_fmi3")
    export("paper", out / "exp", fmi=3, cross_check=False)
    fmi3 = out / "exp" / "fmi3"
    wiring = load_wiring(fmi3 / "system.toml")
    (bus_name,) = {f for net in wiring.networks for f, terminal in net.terminals if terminal.startswith("Node")}
    n = sum(1 for net in wiring.networks for f, _ in net.terminals if f == bus_name)
    strict = foreign.build_bus_fmu(fmi3, n)
    wiring.fmus[bus_name] = FmuEntry(bus_name, Path(strict.name), {})
    (fmi3 / "strict.toml").write_text(dumps_wiring(wiring), encoding="utf-8")
    return dict(package=simulate_lsbus_system(fmi3 / "system.toml", EXPORT_STOP_S),
                strict=simulate_lsbus_system(fmi3 / "strict.toml", EXPORT_STOP_S), bus=bus_name,
                ecus=sorted(f for f in wiring.fmus if f.startswith("ECU_")))


def _sent_from_run(r, ecus):
    """[(t_s, ecu index, id, data)]: what each ECU sent, at the grid point where its
    frames_sent grew, matched in order with its frames among the deliveries (per node FIFO)."""
    from fmu_setm.can_bus.dbc import actuator_frame_id, state_frame_id

    sent = []
    for name in ecus:
        k = int(name.split("_")[1])
        mine = [(fid, data) for _, fid, data in r["frames"] if fid in (state_frame_id(k), actuator_frame_id(k))]
        counts = np.diff(np.concatenate([[0], r[f"{name}.frames_sent"]])).astype(int)
        times = [t for t, c in zip(r["t_s"], counts) for _ in range(c)]
        sent += [(t, k, fid, data) for t, (fid, data) in zip(times, mine)]
    return sent


def test_the_exported_system_on_the_strict_c_bus(paper_runs):
    from fmu_setm.can_bus.dbc import POSX_SCALE_M, state_frame_id

    strict, package, bus = paper_runs["strict"], paper_runs["package"], paper_runs["bus"]
    # every network FMU (the four ECUs and the gateway) configured 500 kbit/s: the strict bus talks
    assert strict[f"{bus}.baud_rate_bps"][-1] == 500_000 and strict[f"{bus}.frames_dropped"][-1] == 0
    assert strict["warnings"] == []
    frames = strict["frames"]
    assert len(frames) > 20
    # each frame at the end of frame a one-wire reference gives for what the ECUs sent when
    expected = [d for d in reference_deliveries(_sent_from_run(strict, paper_runs["ecus"]), 500_000)
                if d[0] <= EXPORT_STOP_S + T_EPS_S]
    assert [(pytest.approx(t, abs=1e-9), fid, data) for t, _, fid, data in expected] == frames
    # frame for frame what the package's own bus simulation delivers, the same trajectories
    assert [(pytest.approx(t, abs=1e-12), fid, data) for t, fid, data in package["frames"]] == frames
    for k in range(1, 5):
        assert np.array_equal(strict[f"AV{k}.x_m"], package[f"AV{k}.x_m"])
    # ECU_2's estimate of vehicle 1: AV1's position at the grid point its last state frame left
    t_last, _, data = [f for f in frames if f[1] == state_frame_id(1)][-1]
    h = strict["t_s"][1] - strict["t_s"][0]
    i_sent = int((t_last + T_EPS_S) // h)
    assert strict["ECU_2.estimate1_time_s"][-1] == pytest.approx(t_last, abs=1e-12)
    assert strict["ECU_2.estimate1_x_m"][-1] == pytest.approx(strict["AV1.x_m"][i_sent], abs=POSX_SCALE_M / 2)


def test_the_package_master_hosts_fmus_it_did_not_build(fmus, tmp_path):
    """Two C nodes and the strict C bus wired by a wiring file of fmu-setm cosim: the
    master's frames are the reference's for what the nodes sent, nothing before the
    second node's Configuration."""
    import json

    from fmu_setm.fmi.fmi3.cosim import simulate_lsbus_system

    folder = tmp_path / "system"
    folder.mkdir()
    shutil.copy(fmus.node(), folder / "node.fmu")
    shutil.copy(fmus.bus(2), folder / "wire.fmu")
    logs_ = {name: folder / f"{name}.log" for name in ("Left", "Right")}
    (folder / "wiring.toml").write_text(f"""
step_s = 0.001

[fmus.Left]
path = "node.fmu"
parameters = {{ frame_id = 256, log_path = {json.dumps(str(logs_["Left"]))} }}

[fmus.Right]
path = "node.fmu"

[fmus.Right.parameters]
frame_id = 512
config_time_s = 0.025
first_frame_s = 0.005
log_path = {json.dumps(str(logs_["Right"]))}

[fmus.Wire]
path = "wire.fmu"

[[networks]]
terminals = ["Left.CAN", "Wire.Node1"]

[[networks]]
terminals = ["Right.CAN", "Wire.Node2"]
""", encoding="utf-8")
    stop_s = 0.062
    r = simulate_lsbus_system(folder / "wiring.toml", stop_s)
    sent = [(t, port, fid, data) for port, name in ((1, "Left"), (2, "Right"))
            for t, fid, data in frames(read_log(logs_[name]), "tx")]
    assert len(sent) == 7 + 6
    # Right configures at 25 ms: the frames sent before that were dropped
    live = [s for s in sent if s[0] >= 0.025 - T_EPS_S]
    expected = [d for d in reference_deliveries(live, RATE_BPS) if d[0] <= stop_s]
    assert r["frames"] == [(pytest.approx(t, abs=1e-9), fid, data) for t, _, fid, data in expected]
    assert r["Wire.frames_dropped"][-1] == len(sent) - len(live) == 5
    assert r["Left.confirms"][-1] == sum(1 for d in expected if d[1] == 1)
    assert r["Right.rx_count"][-1] == sum(1 for d in expected if d[1] == 1)
    # why the strict bus dropped them reaches the user: the bus's own fmi3Warning lines
    silent = [w for w in r["warnings"] if w.startswith("Wire logged: ")]
    assert silent and all("Not all nodes have configured a baud rate (Node2 has not)" in w for w in silent)
    assert [w for w in r["warnings"] if not w.startswith("Wire logged")] == []


@pytest.mark.parametrize("status, name", [(3, "error"), (4, "fatal")])
def test_a_foreign_node_that_fails_ends_the_run_naming_it_and_the_call(fmus, tmp_path, capsys, status, name):
    """A C node answers fmi3Error or fmi3Fatal from its DoStep at 12 ms: fmu-setm cosim ends
    with exit 1 and one line naming the node, the call, the time and what the node logged,
    and leaves no log of the run that looks complete."""
    from fmu_setm import cli
    from cli_text import one_message

    folder = tmp_path / "system"
    folder.mkdir()
    shutil.copy(fmus.node(), folder / "node.fmu")
    shutil.copy(fmus.bus(2), folder / "wire.fmu")
    (folder / "wiring.toml").write_text(f"""
step_s = 0.001

[fmus.Steady]
path = "node.fmu"
parameters = {{ frame_id = 256 }}

[fmus.Quitter]
path = "node.fmu"
parameters = {{ frame_id = 512, fail_time_s = 0.0115, fail_status = {status} }}

[fmus.Wire]
path = "wire.fmu"

[[networks]]
terminals = ["Steady.CAN", "Wire.Node1"]

[[networks]]
terminals = ["Quitter.CAN", "Wire.Node2"]
""", encoding="utf-8")
    log = tmp_path / "run.log"
    code = cli.main(["cosim", str(folder / "wiring.toml"), "--stop-time", "0.05", "--log", str(log)])
    line = one_message(capsys.readouterr().err)
    assert code == 1, line
    # it fails on its first step past 11.5 ms: from a delivery at 11.14 ms to the grid's 12 ms
    assert line.startswith(f"fmu-setm: error: Quitter at t = 0.01114 s: fmi3DoStep failed with status {status} "
                           f"({name}): t=0.012: the node gives up"), line
    assert not log.exists()
