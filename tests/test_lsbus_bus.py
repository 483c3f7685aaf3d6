"""FMI-LS-BUS 1.0 conformance of the CAN bus simulation FMU (fmu_setm.fmi.lsbus.bus,
fmu_setm/fmi/fmi3/fmus/fmu_setm_bus3.py), 3 nodes, driven through fmpy's FMU3Slave; the
test plays the nodes and the importer. Each test holds one behaviour the standard asks of
a bus simulation (4_4_1_can.adoc of FMI-LS-BUS 1.0.0; 4____network_abstraction.adoc for
Format Error and the Configuration terminal):

    each node's Configuration: its frames timed at the rates it configured (the bus's
    parameters before it does); two nodes with different rates an fmi3Error
    ARBITRATION_LOST_BEHAVIOR DISCARD_AND_NOTIFY: the loser dropped, Arbitration Lost to it
    BusNotifications in a nested Configuration terminal of every node terminal
    a corrupt operation answered with a Format Error
    Status: BUS_OFF refused and given nothing, no Confirm when every other node is
    BUS_OFF, ERROR_ACTIVE preferred in arbitration over ERROR_PASSIVE
    Wakeup to every node but its initiator

Times come from can_bus.timing (stuffed frame bits); receivers take a frame at its end of
frame, IFS_BITS before the bus goes idle."""

import shutil
import struct
import xml.etree.ElementTree as ET
import zipfile

import pytest

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None,
                                reason="gcc is needed to compile the FMI 3.0 shim")

fmpy = pytest.importorskip("fmpy")
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.fmi3 import FMU3Slave, fmi3Float64, fmi3IntervalQualifier, fmi3ValueReference  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

from fmu_setm.can_bus import lsbus_can as ls  # noqa: E402
from fmu_setm.can_bus.interfaces.simbus import IFS_BITS  # noqa: E402
from fmu_setm.can_bus.timing import fd_frame_bits, frame_duration_s  # noqa: E402
from fmu_setm.fmi.fmi3.slave import INTERVAL_CHANGED, INTERVAL_NOT_YET_KNOWN  # noqa: E402
from fmu_setm.fmi.lsbus import bus as lsbus_bus, terminal  # noqa: E402
from fmi3_support import Log, extracted  # noqa: E402

N = 3
NODES = range(1, N + 1)
DEFAULT_BPS = 500_000
# an importer steps by more than 0: a tick announced for now is taken this much later
HAIR_S = 1e-12
# times summed over several events, each of them exact to rounding
TIME_TOL_S = 1e-11

DISCARD = ls.ArbitrationLostConfiguration(ls.ARBITRATION_LOST_DISCARD_AND_NOTIFY)


def bits_s(fid, data, bitrate_bps):
    """Bus time of a classic 11-bit data frame at bitrate_bps, IFS included."""
    return frame_duration_s(fid, data, bitrate_bps=bitrate_bps)


def eof_s(fid, data, bitrate_bps=DEFAULT_BPS):
    """From a classic frame's start to its end of frame, when the receivers take it."""
    return bits_s(fid, data, bitrate_bps) - IFS_BITS / bitrate_bps


def classic(fid, data=b""):
    return ls.CanTransmit(fid, False, False, bytes(data))


def status(value):
    return ls.Status(value)


@pytest.fixture(scope="module")
def fmu(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("lsbus_bus")
    path = lsbus_bus.build_bus_fmu3(tmp, N)
    unzipped, md, vr = extracted(path, tmp / "unzipped")
    return path, unzipped, md, vr


class Bus:
    """The bus FMU alone, from Event Mode at t = 0 to Step Mode; the test plays the nodes
    and the importer (countdown Tx clocks read with fmi3GetIntervalDecimal)."""

    def __init__(self, fmu):
        path, unzipped, md, vr = fmu
        self.vr = vr
        self.log = Log()
        self.slave = s = FMU3Slave(guid=md.guid, unzipDirectory=unzipped,
                                   modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bus")
        s.instantiate(eventModeUsed=True, logMessage=self.log)
        s.enterInitializationMode(startTime=0.0)
        s.exitInitializationMode()
        s.updateDiscreteStates()
        s.enterStepMode()
        self.t = 0.0
        self.next_s = None
        self.tx_clocks = [vr[f"Node{k}.Tx_Clock"] for k in NODES]

    def event(self, rx=None, tick=False, linked=NODES):
        """One event at self.t: the Tx clocks of the linked nodes (tick) and their Tx_Data
        read, then node k's Rx buffers (rx: k -> ops or bytes), UpdateDiscreteStates, the
        intervals announced. Returns ({k: Tx operations}, intervals, qualifiers)."""
        s, vr = self.slave, self.vr
        s.enterEventMode()
        tx = {}
        if tick:
            s.setClock([vr[f"Node{k}.Tx_Clock"] for k in linked], [True] * len(linked))
            for k in linked:
                decoded = ls.decode(s.getBinary([vr[f"Node{k}.Tx_Data"]])[0])
                assert decoded.errors == () and decoded.skipped == ()
                tx[k] = decoded.operations
        for k, ops in (rx or {}).items():
            s.setClock([vr[f"Node{k}.Rx_Clock"]], [True])
            s.setBinary([vr[f"Node{k}.Rx_Data"]], [ops if isinstance(ops, bytes) else ls.encode_all(ops)])
        s.updateDiscreteStates()
        n = len(self.tx_clocks)
        intervals, qualifiers = (fmi3Float64 * n)(), (fmi3IntervalQualifier * n)()
        s.getIntervalDecimal((fmi3ValueReference * n)(*self.tx_clocks), intervals, qualifiers)
        intervals, qualifiers = list(intervals), list(qualifiers)
        if qualifiers[0] == INTERVAL_CHANGED:
            self.next_s = self.t + intervals[0]
        elif qualifiers[0] == INTERVAL_NOT_YET_KNOWN:
            self.next_s = None
        s.enterStepMode()
        return tx, intervals, qualifiers

    def step_to(self, t_s):
        event, terminate, early, _ = self.slave.doStep(self.t, t_s - self.t)
        assert not terminate and not early
        self.t = t_s
        return event

    def tick(self, rx=None, linked=NODES):
        """Step to the announced tick (a hair on, if it is now) and run its event;
        returns {k: Tx operations}."""
        assert self.next_s is not None, "the bus announced nothing"
        assert self.step_to(self.next_s if self.next_s > self.t else self.t + HAIR_S)
        return self.event(rx, tick=True, linked=linked)[0]

    def int32(self, name):
        return self.slave.getInt32([self.vr[name]])[0]

    def close(self):
        self.slave.terminate()
        self.slave.freeInstance()


@pytest.fixture
def bus(fmu):
    b = Bus(fmu)
    yield b
    b.close()


# ---- Configuration terminal with BusNotifications (4_4_1_can.adoc:644-645) -----------------

def test_each_node_terminal_declares_bus_notifications(fmu, bus):
    path, _, md, _ = fmu
    assert validate_fmu(str(path)) == []
    by_name = {v.name: v for v in md.modelVariables}
    with zipfile.ZipFile(path) as z:
        terminals = ET.fromstring(z.read(terminal.TERMINALS_PATH)).find("Terminals").findall("Terminal")
    assert [t.get("name") for t in terminals] == [f"Node{k}" for k in NODES]
    names = []
    for k, t in zip(NODES, terminals):
        (config,) = t.findall("Terminal")
        assert (config.get("name"), config.get("terminalKind"), config.get("matchingRule")) == \
            ("Configuration", "org.fmi-ls-bus.network-terminal.configuration", "bus")
        (member,) = config.findall("TerminalMemberVariable")
        assert member.get("memberName") == "BusNotifications"
        name = member.get("variableName")
        names.append(name)
        v = by_name[name]
        # no switch: causality output, variability constant (calculatedParameter/fixed
        # is for a bus whose notifications a structural parameter turns off)
        assert (v.type, v.causality, v.variability, v.start) == ("Boolean", "output", "constant", "true")
        assert bus.slave.getBoolean([v.valueReference]) == [True]
    assert len(set(names)) == N   # one variable per terminal


# ---- baud rate handling (4_4_1_can.adoc:657-666) ---------------------------------------------

def test_frames_are_timed_at_the_rate_each_node_configured(bus):
    rate, fd_rate = 100_000, 1_000_000
    data = bytes(range(8))
    # nodes 1 and 2 configure at t = 0, as a node does in its first Event Mode
    bus.event({1: [ls.BaudRateConfiguration(ls.CONFIG_CAN_BAUDRATE, rate)],
               2: [ls.BaudRateConfiguration(ls.CONFIG_CAN_BAUDRATE, rate),
                   ls.BaudRateConfiguration(ls.CONFIG_CANFD_BAUDRATE, fd_rate)]})
    t0 = 0.001
    assert not bus.step_to(t0)
    _, intervals, qualifiers = bus.event({1: [classic(0x123, data)]})
    assert qualifiers == [INTERVAL_CHANGED] * N
    # its exact stuffed bits at 100 kbit/s, not at the bus's default 500 kbit/s
    assert intervals[0] == pytest.approx(eof_s(0x123, data, rate), abs=1e-12)
    assert intervals[0] > 4 * eof_s(0x123, data, DEFAULT_BPS)
    tx = bus.tick()
    assert bus.t == pytest.approx(t0 + eof_s(0x123, data, rate), abs=1e-12)
    assert tx[1] == (ls.Confirm(0x123),) and tx[2] == tx[3] == (classic(0x123, data),)
    # node 2's CAN FD frame with bit rate switch: arbitration at 100 kbit/s, data at 1 Mbit/s
    t1 = bus.t + 0.001
    bus.step_to(t1)
    fd_data = bytes(range(12))
    _, intervals, _ = bus.event({2: [ls.CanFdTransmit(0x0F0, False, True, False, fd_data)]})
    fd = fd_frame_bits(0x0F0, fd_data, False, True, nominal_bitrate_bps=rate, data_bitrate_bps=fd_rate)
    assert intervals[0] == pytest.approx(fd.duration_s - IFS_BITS / rate, abs=1e-12)
    bus.tick()
    # node 3 configured nothing: the bus's parameter bitrate_bps (500 kbit/s) times its frames
    t2 = bus.t + 0.001
    bus.step_to(t2)
    _, intervals, _ = bus.event({3: [classic(0x456, data)]})
    assert intervals[0] == pytest.approx(eof_s(0x456, data, DEFAULT_BPS), abs=1e-12)


def test_two_nodes_configuring_different_rates_is_an_fmi3_error(bus):
    bus.event({1: [ls.BaudRateConfiguration(ls.CONFIG_CAN_BAUDRATE, 100_000)]})
    s, vr = bus.slave, bus.vr
    s.enterEventMode()
    s.setClock([vr["Node2.Rx_Clock"]], [True])
    s.setBinary([vr["Node2.Rx_Data"]], [ls.encode(ls.BaudRateConfiguration(ls.CONFIG_CAN_BAUDRATE, 250_000))])
    with pytest.raises(FMICallException):
        s.updateDiscreteStates()
    text = bus.log.text()
    assert "Node2 configured CAN_BAUDRATE 250000 bit/s" in text and "Node1 100000 bit/s" in text


# ---- arbitration lost behaviour (4_4_1_can.adoc:478-483, 716-733) ----------------------------

@pytest.mark.parametrize("id1, id2", [(0x002, 0x001), (0x001, 0x001)])
def test_discard_and_notify_drops_the_loser_and_tells_its_sender(bus, id1, id2):
    """Node 1 sends id1, node 2 id2 at the same instant, both DISCARD_AND_NOTIFY; with
    one id node 1's frame is queued first and wins."""
    bus.event({1: [DISCARD], 2: [DISCARD]})
    t0 = 0.002
    bus.step_to(t0)
    a, b = b"\x0a" * 4, b"\x0b" * 2
    bus.event({1: [classic(id1, a)], 2: [classic(id2, b)]})
    winner, loser = (2, 1) if id2 < id1 else (1, 2)
    win_id, win_data, lose_id = (id2, b, id1) if winner == 2 else (id1, a, id2)
    # the arbitration is decided now, at the winner's start: its loser hears of it now
    assert bus.next_s == t0
    tx = bus.tick()
    assert tx[loser] == (ls.ArbitrationLost(lose_id),)
    assert tx[winner] == () and tx[3] == ()
    assert bus.int32("arbitration_lost") == 1
    tx = bus.tick()
    assert bus.t == pytest.approx(t0 + eof_s(win_id, win_data), abs=TIME_TOL_S)
    assert tx[winner] == (ls.Confirm(win_id),)
    assert tx[loser] == tx[3] == (classic(win_id, win_data),)
    assert bus.next_s is None   # the loser is gone, not retransmitted
    assert bus.int32("frames_delivered") == 1


def test_discard_and_notify_at_the_end_of_a_busy_frame(bus):
    """Frames queued while the wire is busy meet in arbitration as it goes idle (the end
    of the frame's IFS): node 1 (DISCARD_AND_NOTIFY) is told then, node 2's loser in
    BUFFER_AND_RETRANSMIT (the default) stays queued."""
    bus.event({1: [DISCARD]})
    long_ = b"\x33" * 8
    bus.event({3: [classic(0x300, long_)]})
    bus.step_to(eof_s(0x300, long_) / 2)
    bus.event({1: [classic(0x020, b"\x01")], 2: [classic(0x010, b"\x02"), classic(0x030, b"\x03")]})
    tx = bus.tick()
    assert tx[3] == (ls.Confirm(0x300),)
    idle_s = bits_s(0x300, long_, DEFAULT_BPS)
    assert bus.next_s == pytest.approx(idle_s, abs=TIME_TOL_S)   # the next arbitration drops a frame
    tx = bus.tick()
    assert tx == {1: (ls.ArbitrationLost(0x020),), 2: (), 3: ()}
    tx = bus.tick()
    assert bus.t == pytest.approx(idle_s + eof_s(0x010, b"\x02"), abs=TIME_TOL_S)
    assert tx[2] == (ls.Confirm(0x010),) and tx[1] == tx[3] == (classic(0x010, b"\x02"),)
    tx = bus.tick()   # node 2's 0x030 was never in an arbitration node 1 lost: it goes next
    assert tx[2] == (ls.Confirm(0x030),)
    assert bus.next_s is None and bus.int32("arbitration_lost") == 1


# ---- Format Error (4____network_abstraction.adoc:135-174) ------------------------------------

def test_corrupt_operations_are_answered_with_format_error(bus):
    good = ls.encode(classic(0x101, b"\x01\x02\x03"))
    unknown = struct.pack("<II", 0x99, 12) + b"\xaa\xbb\xcc\xdd"           # no such opCode
    short = struct.pack("<IIIBBH", ls.OP_CAN_TRANSMIT, 20, 0x102, 0, 0, 6) + b"\x04" * 4   # 6 bytes in 4
    bus.event({1: good + unknown + short + good})
    assert bus.int32("decode_errors") == 2
    assert bus.next_s == 0.0   # the answer is due now
    tx = bus.tick()
    assert tx == {1: (ls.FormatError(unknown), ls.FormatError(short)), 2: (), 3: ()}
    # the good operations were still taken: 0x101 twice
    for _ in range(2):
        tx = bus.tick()
        assert tx[1] == (ls.Confirm(0x101),) and tx[2] == tx[3] == (classic(0x101, b"\x01\x02\x03"),)
    # a tail no length can frame: its bytes to the end of the buffer
    tail = struct.pack("<II", ls.OP_CAN_TRANSMIT, 40) + b"\x01\x02"
    bus.step_to(bus.t + 1e-3)
    bus.event({2: good + tail})
    assert bus.int32("decode_errors") == 3
    tx = bus.tick()
    assert tx == {1: (), 2: (ls.FormatError(tail),), 3: ()}
    tx = bus.tick()
    assert tx[2] == (ls.Confirm(0x101),)


# ---- Status (4_4_1_can.adoc:520-560, 701, 735-737) -------------------------------------------

def test_a_bus_off_node_cannot_send_and_is_given_no_frames(bus):
    bus.event({3: [status(ls.STATUS_BUS_OFF)]})
    _, _, qualifiers = bus.event({3: [classic(0x050, b"\x05")]})
    assert bus.int32("frames_rejected") == 1 and qualifiers == [INTERVAL_NOT_YET_KNOWN] * N
    bus.event({1: [classic(0x060, b"\x06")]})
    tx = bus.tick()
    assert tx == {1: (ls.Confirm(0x060),), 2: (classic(0x060, b"\x06"),), 3: ()}
    # back to ERROR_ACTIVE: it sends and receives again
    bus.event({3: [status(ls.STATUS_ERROR_ACTIVE), classic(0x070, b"\x07")]})
    tx = bus.tick()
    assert tx == {1: (classic(0x070, b"\x07"),), 2: (classic(0x070, b"\x07"),), 3: (ls.Confirm(0x070),)}


def test_no_confirm_when_every_other_node_is_bus_off(bus):
    bus.event({2: [status(ls.STATUS_BUS_OFF)], 3: [status(ls.STATUS_BUS_OFF)]})
    bus.event({1: [classic(0x111, b"\x11")]})
    tx = bus.tick()
    assert tx == {1: (), 2: (), 3: ()}   # nobody acknowledged it
    assert bus.int32("frames_delivered") == 1   # it still took the wire
    bus.event({2: [status(ls.STATUS_ERROR_PASSIVE)], 1: [classic(0x112, b"\x12")]})
    tx = bus.tick()
    assert tx == {1: (ls.Confirm(0x112),), 2: (classic(0x112, b"\x12"),), 3: ()}


def test_going_bus_off_drops_the_queued_frames(bus):
    frames = [classic(0x200 + i, bytes([i] * 8)) for i in range(3)]
    bus.event({1: frames})
    bus.step_to(eof_s(0x200, frames[0].data) / 2)   # the first one on the wire
    bus.event({1: [status(ls.STATUS_BUS_OFF)]})
    assert bus.int32("frames_rejected") == 2
    tx = bus.tick()
    assert tx[2] == (classic(0x200, frames[0].data),)   # the frame on the wire goes on
    assert bus.next_s is None and bus.int32("frames_delivered") == 1


def test_error_active_nodes_are_preferred_in_arbitration(bus):
    bus.event({1: [status(ls.STATUS_ERROR_PASSIVE)]})
    bus.event({1: [classic(0x001, b"\x01")], 2: [classic(0x700, b"\x02")]})
    tx = bus.tick()
    assert tx[2] == (ls.Confirm(0x700),)   # the higher id of the error-active node first
    tx = bus.tick()
    assert tx[1] == (ls.Confirm(0x001),)
    bus.step_to(bus.t + 1e-3)
    bus.event({1: [status(ls.STATUS_ERROR_ACTIVE), classic(0x001, b"\x01")], 2: [classic(0x700, b"\x02")]})
    tx = bus.tick()
    assert tx[1] == (ls.Confirm(0x001),)   # both error active: the lower id wins again


# ---- Wakeup (4_4_1_can.adoc:610, 747) ------------------------------------------------------

def test_wakeup_reaches_every_node_but_its_initiator(bus):
    t0 = 0.003
    bus.step_to(t0)
    bus.event({2: [ls.Wakeup()]})
    assert bus.next_s == t0   # due now, announced as a delivery is
    tx = bus.tick()
    assert tx == {1: (ls.Wakeup(),), 2: (), 3: (ls.Wakeup(),)}
    assert bus.next_s is None


def test_a_terminal_never_ticked_does_not_hold_the_bus_at_one_instant(bus):
    """An importer that leaves Node3 unconnected never ticks its clock: the Wakeup due
    there is announced once, as every notification, not again and again at the same
    instant (an importer cannot step by 0)."""
    bus.event({2: [ls.Wakeup()]})
    tx = bus.tick(linked=(1, 2))
    assert tx == {1: (ls.Wakeup(),), 2: ()}
    assert bus.next_s is None
    bus.event({1: [classic(0x010, b"\x01")]})
    tx = bus.tick(linked=(1, 2))
    assert tx == {1: (ls.Confirm(0x010),), 2: (classic(0x010, b"\x01"),)} and bus.next_s is None
