"""The ECU FMU as an FMI-LS-BUS 1.0 network node (fmu_setm/fmi/fmi3/fmus/fmu_setm_ecu3.py,
can_bus.interfaces.lsbus, fmu_setm.fmi.lsbus.terminal), driven through fmpy's FMU3Slave as
an importer would, each rule of the standard against its text (line numbers of
FMI-LS-BUS 1.0.0's docs/):

- the node configures the bus simulation before its first frame (4_4_1_can.adoc:657-665;
  "shall" for both rates in a CAN FD scenario), in the Event Mode after initialisation;
- a triggered Tx_Clock ticks only at a full return of fmi3DoStep
  (4____network_abstraction.adoc:262): the ECU never returns early, and an importer
  stepping coarser than the ECU still has it sample;
- a corrupt operation received is answered with a Format Error carrying its bytes
  (4____network_abstraction.adoc:135-136, 174);
- after an ArbitrationLost the node sends the frame again itself (4_4_1_can.adoc:733);
- notifications a node does not expect are ignored without a warning (:645-646), and
  Configuration, Status and Wakeup received too (:488, :554, :611);
- the nested Configuration terminal and the manifest say what the standard fixes
  (4____network_abstraction.adoc:334-336; fmi3LayeredStandardBusManifest.xsd).
"""

import shutil
import struct
import xml.etree.ElementTree as ET
import zipfile

import pytest

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None,
                                reason="gcc is needed to compile the FMI 3.0 shim")

pytest.importorskip("fmpy")
from fmpy.fmi3 import FMU3Slave  # noqa: E402

from fmu_setm.can_bus import lsbus_can as ls  # noqa: E402
from fmu_setm.can_bus.codec import FrameCodec  # noqa: E402
from fmu_setm.can_bus.dbc import actuator_frame_id, state_frame_id  # noqa: E402
from fmu_setm.fmi.lsbus import bus as lsbus_bus  # noqa: E402
from fmu_setm.fmi.lsbus import terminal  # noqa: E402
from fmu_setm.scenario import initial_position, initial_velocity, parse_scenario, scenario_text  # noqa: E402
from fmi3_support import Log, extracted  # noqa: E402

VEHICLE = 1
NEIGHBOUR = 2   # vehicle 1's first neighbour slot in the paper scenario
WARNING = 1     # fmi3Warning
# the standard's golden bytes (the reference node's): Configuration CAN_BAUDRATE 100 kbit/s
GOLDEN_BAUD_100K = bytes.fromhex("400000000D00000001A0860100")
# Configuration ARBITRATION_LOST_BEHAVIOR BUFFER_AND_RETRANSMIT: opCode 0x40, length 10, kind 4, 1
BUFFER_AND_RETRANSMIT = bytes.fromhex("400000000A0000000401")
# fmi3LayeredStandardBusManifest.xsd, the fixed values of fmi-ls-name and fmi-ls-description
FIXED_NAME = "org.fmi-standard.fmi-ls-bus"
FIXED_DESCRIPTION = ("Layered Standard for the simulation of bus communication on a Physical Signal "
                     "Abstraction or Network Abstraction based level.")
LS_NS = "{http://fmi-standard.org/fmi-ls-manifest}"

PAPER_BUS = "bitrate_bps = 500000    #"


def _scenario(tmp, name, replace, extra=""):
    text, _ = scenario_text("paper-published")
    assert PAPER_BUS in text
    text = text.replace(PAPER_BUS, replace) + extra
    path = terminal.build_ecu_fmu3(tmp / name, text)
    unzipped, md, vr = extracted(path, tmp / f"{name}-unzipped")
    return dict(path=path, unzipped=unzipped, md=md, vr=vr, sc=parse_scenario(text, name))


@pytest.fixture(scope="module")
def classic(tmp_path_factory):
    """Vehicle 1's ECU on a 100 kbit/s bus."""
    return _scenario(tmp_path_factory.mktemp("node"), "classic", "bitrate_bps = 100000    #")


@pytest.fixture(scope="module")
def fd(tmp_path_factory):
    """Vehicle 1's ECU under SecOC (CAN FD frames), 250 kbit/s nominal, 1 Mbit/s data phase."""
    return _scenario(tmp_path_factory.mktemp("node_fd"), "fd", "data_bitrate_bps = 1000000\nbitrate_bps = 250000 #",
                     '\n[security]\nmode = "secoc"\nderived_keys = true\n')


def initialised(fmu, *, bus_notifications=False, **instantiate):
    """(slave, log) in the Event Mode after initialisation at 0: vehicle 1's initial
    sensors (and BusNotifications) set in Initialization Mode."""
    vr, sc, md = fmu["vr"], fmu["sc"], fmu["md"]
    slave = FMU3Slave(guid=md.guid, unzipDirectory=fmu["unzipped"], modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="ECU_1")
    log = Log()
    slave.instantiate(eventModeUsed=True, loggingOn=True, logMessage=log, **instantiate)
    slave.enterInitializationMode(startTime=0.0)
    slave.setInt32([vr["vehicle"]], [VEHICLE])
    if bus_notifications:
        slave.setBoolean([vr["CAN.BusNotifications"]], [True])
    (x, y), (vx, vy) = initial_position(sc, VEHICLE - 1), initial_velocity(sc, VEHICLE - 1)
    slave.setFloat64([vr[n] for n in ("x_m", "y_m", "vx_mps", "vy_mps")], [x, y, vx, vy])
    slave.exitInitializationMode()
    return slave, log


def tx_here(slave, vr):
    """In Event Mode: the Tx buffer if the Tx clock is active, else None."""
    return slave.getBinary([vr["CAN.Tx_Data"]])[0] if slave.getClock([vr["CAN.Tx_Clock"]])[0] else None


def leave_event_mode(slave):
    slave.updateDiscreteStates()
    slave.enterStepMode()


def started(fmu, **kwargs):
    """(slave, log, first Tx buffer) in Step Mode at 0."""
    slave, log = initialised(fmu, **kwargs)
    first = tx_here(slave, fmu["vr"])
    leave_event_mode(slave)
    return slave, log, first


def step(slave, vr, t_s, h_s):
    """DoStep(t_s, h_s), asserting a full return; the Tx buffer it ticked (or None)."""
    event, terminate, early, last_s = slave.doStep(t_s, h_s)
    assert (terminate, early) == (False, False) and last_s == pytest.approx(t_s + h_s, abs=1e-15)
    slave.enterEventMode()
    buffer = tx_here(slave, vr)
    assert event == (buffer is not None)
    leave_event_mode(slave)
    return buffer


def rx(slave, vr, buffer):
    slave.enterEventMode()
    slave.setClock([vr["CAN.Rx_Clock"]], [True])
    slave.setBinary([vr["CAN.Rx_Data"]], [buffer])
    leave_event_mode(slave)


def neighbour_frame(x_m=9.75, counter=0) -> bytes:
    data = FrameCodec().encode_state(NEIGHBOUR, x_m, 0.8, 12.5, 0.0, counter)
    return ls.encode(ls.CanTransmit(state_frame_id(NEIGHBOUR), False, False, data))


def warnings(log):
    return [m for status, m in log if status >= WARNING]


# ---- D2: the node configures the bus simulation ---------------------------------------------

def test_the_first_buffer_opens_with_exactly_the_configuration(classic):
    slave, log = initialised(classic)
    vr = classic["vr"]
    clocks = [slave.getClock([vr["CAN.Tx_Clock"]])[0] for _ in range(2)]
    assert clocks == [True, False]          # active in the Event Mode after initialisation
    buffer = slave.getBinary([vr["CAN.Tx_Data"]])[0]
    # the reference node's bytes for 100 kbit/s, then the arbitration-lost behaviour
    assert buffer.startswith(GOLDEN_BAUD_100K + BUFFER_AND_RETRANSMIT)
    ops = ls.decode_strict(buffer)
    assert ops[:2] == (ls.BaudRateConfiguration(ls.CONFIG_CAN_BAUDRATE, 100_000),
                       ls.ArbitrationLostConfiguration(ls.ARBITRATION_LOST_BUFFER_AND_RETRANSMIT))
    # then the frames of the sample at 0, and no other Configuration
    assert all(isinstance(op, ls.CanTransmit) for op in ops[2:])
    assert {op.id for op in ops[2:]} == {actuator_frame_id(VEHICLE), state_frame_id(VEHICLE)}
    leave_event_mode(slave)
    # configured once: the next buffers carry frames only
    for k in range(1, 6):
        buffer = step(slave, vr, (k - 1) * classic["sc"].step_s, classic["sc"].step_s)
        if buffer is not None:
            assert all(isinstance(op, ls.CanTransmit) for op in ls.decode_strict(buffer))
    slave.freeInstance()


def test_a_can_fd_node_also_configures_its_data_phase_rate(fd):
    _, _, first = started(fd)
    ops = ls.decode_strict(first)
    assert ops[:3] == (ls.BaudRateConfiguration(ls.CONFIG_CAN_BAUDRATE, 250_000),
                       ls.BaudRateConfiguration(ls.CONFIG_CANFD_BAUDRATE, 1_000_000),
                       ls.ArbitrationLostConfiguration(ls.ARBITRATION_LOST_BUFFER_AND_RETRANSMIT))
    assert ops[3:] and all(isinstance(op, ls.CanFdTransmit) for op in ops[3:])


# ---- D4: Tx only at full returns ------------------------------------------------------------

# DoStep sizes [ECU steps], over and over: a whole step, 0.3 + 0.7, 0.5 + 0.5 (off the
# grid and back on it)
CYCLE = (1.0, 0.3, 0.7, 0.5, 0.5)
CYCLES = 50   # 150 ECU steps
# vehicle 1 of the paper with its initial sensors held sends again at 122 ms (measured)
SENDS_BY_S = 0.15


def test_with_early_return_allowed_every_do_step_returns_at_its_end(classic):
    """earlyReturnAllowed: no DoStep returns early (on the grid, off it, back on it), the Tx
    clock ticks only after a full return, and the frames are those of a run in whole
    steps: the same buffers at the same grid points."""
    md, vr, dt = classic["md"], classic["vr"], classic["sc"].step_s
    assert not md.coSimulation.mightReturnEarlyFromDoStep

    def run(sizes, **instantiate):
        slave, log, first = started(classic, **instantiate)
        t, sent = 0.0, [(0.0, first)]
        for h in sizes:
            event, terminate, early, last_s = slave.doStep(t, h * dt)
            assert not early and not terminate and last_s == pytest.approx(t + h * dt, abs=1e-15), (t, h)
            slave.enterEventMode()
            ticked = slave.getClock([vr["CAN.Tx_Clock"]])[0]
            assert ticked == event
            if ticked:
                sent.append((round(last_s / dt, 6), slave.getBinary([vr["CAN.Tx_Data"]])[0]))
            leave_event_mode(slave)
            t = last_s
        updates = slave.getInt32([vr["updates"]])[0]
        slave.freeInstance()
        return sent, updates

    split, updates = run(CYCLE * CYCLES, earlyReturnAllowed=True)
    assert len(split) >= 2, "the ECU never sent after its first sample"
    assert all(float(k).is_integer() for k, _ in split)   # only on its grid
    assert (split, updates) == run([1.0] * (3 * CYCLES))


def test_a_coarser_importer_step_still_samples_and_says_so_once(classic):
    """An importer stepping 2.5 ECU steps at a time: every DoStep that passes a grid point
    samples at its end (a frame delivered at one return is read at the next), and one
    warning names the step sizes."""
    vr, dt = classic["vr"], classic["sc"].step_s
    slave, log, _ = started(classic)
    h = 2.5 * dt
    t = 0.0
    for n in range(6):     # its returns at 2.5, 5, 7.5 ... ECU steps: off the grid and on it
        step(slave, vr, t, h)
        t += h
        if n:              # the sample at this return read the frame of the last one
            assert slave.getFloat64([vr["estimate1_time_s"]])[0] == pytest.approx(t - h, abs=1e-12), t
            assert slave.getFloat64([vr["estimate1_x_m"]])[0] == pytest.approx(9.0 + n, abs=0.05)
        rx(slave, vr, neighbour_frame(x_m=10.0 + n, counter=n))
    said = [m for m in warnings(log) if "passes grid points" in m]
    assert len(said) == 1, warnings(log)
    assert repr(h) in said[0] and repr(dt) in said[0]
    slave.freeInstance()


# ---- what a node answers ----------------------------------------------------------------------

UNKNOWN_OP = struct.pack("<II", 0x99, 12) + b"\xde\xad\xbe\xef"
# a CAN Transmit whose dataLength says 6 while its length leaves 4 data bytes
SHORT_TRANSMIT = struct.pack("<II", ls.OP_CAN_TRANSMIT, 20) + struct.pack("<IBBH", 0x123, 0, 0, 6) + b"\x01\x02\x03\x04"


def test_corrupt_operations_are_answered_with_format_errors_carrying_them(classic):
    vr, dt = classic["vr"], classic["sc"].step_s
    slave, log, _ = started(classic)
    good = neighbour_frame()
    rx(slave, vr, UNKNOWN_OP + good + SHORT_TRANSMIT)
    assert slave.getInt32([vr["frames_received"]]) == [1]         # the good one between is taken
    assert slave.getInt32([vr["lsbus_decode_errors"]]) == [1]
    assert slave.getInt32([vr["format_errors_sent"]]) == [2]
    # the next Tx buffer (the next return, off the grid: nothing else in it)
    buffer = step(slave, vr, 0.0, 0.4 * dt)
    assert buffer is not None
    assert ls.decode_strict(buffer) == (ls.FormatError(UNKNOWN_OP), ls.FormatError(SHORT_TRANSMIT))
    assert buffer[:4] == b"\x01\x00\x00\x00"                        # opCode 0x01
    # answered once: the following return has nothing more to send
    assert step(slave, vr, 0.4 * dt, 0.3 * dt) is None
    slave.freeInstance()


def test_a_frame_the_bus_discarded_is_sent_again(classic):
    """With BusNotifications, an ArbitrationLost (a bus that discards and notifies, though
    the node configured BUFFER_AND_RETRANSMIT) has the node transmit the frame again, the
    same bytes, at its next return; it awaits its Confirm."""
    vr, dt = classic["vr"], classic["sc"].step_s
    slave, log, first = started(classic, bus_notifications=True)
    frames = {op.id: op for op in ls.decode_strict(first) if isinstance(op, ls.CanTransmit)}
    lost = state_frame_id(VEHICLE)
    assert slave.getInt32([vr["frames_awaiting"]]) == [2]
    rx(slave, vr, ls.encode_all([ls.Confirm(actuator_frame_id(VEHICLE)), ls.ArbitrationLost(lost)]))
    buffer = step(slave, vr, 0.0, 0.4 * dt)
    assert buffer == ls.encode(frames[lost])
    assert slave.getInt32([vr["frames_retransmitted"]]) == [1]
    assert slave.getInt32([vr["frames_awaiting"]]) == [1]
    rx(slave, vr, ls.encode(ls.Confirm(lost)))
    assert slave.getInt32([vr["frames_awaiting"]]) == [0]
    assert warnings(log) == []
    slave.freeInstance()


def test_without_bus_notifications_notifications_and_bus_side_operations_are_ignored_silently(classic):
    vr, dt = classic["vr"], classic["sc"].step_s
    slave, log, first = started(classic)
    sent = [op.id for op in ls.decode_strict(first) if isinstance(op, ls.CanTransmit)]
    rx(slave, vr, ls.encode_all([ls.Confirm(sent[0]), ls.ArbitrationLost(sent[1]),
                                 ls.BusError(sent[1], ls.ERROR_CRC, ls.ERROR_FLAG_PRIMARY, True),
                                 ls.Status(ls.STATUS_BUS_OFF), ls.Wakeup(),
                                 ls.BaudRateConfiguration(ls.CONFIG_CAN_BAUDRATE, 125_000)]))
    assert step(slave, vr, 0.0, 0.4 * dt) is None    # nothing sent again, nothing answered
    assert slave.getInt32([vr["frames_retransmitted"]]) == [0]
    assert slave.getInt32([vr["format_errors_sent"]]) == [0]
    assert slave.getInt32([vr["lsbus_decode_errors"]]) == [0]
    assert warnings(log) == []
    # and the node still works on: a Status BUS_OFF from the bus does not silence it
    sends = step(slave, vr, 0.4 * dt, 0.6 * dt) is not None
    for k in range(1, round(SENDS_BY_S / dt)):
        sends += step(slave, vr, k * dt, dt) is not None
    assert sends >= 1
    slave.freeInstance()


# ---- D1, D6: fixed texts ------------------------------------------------------------------------

def test_the_configuration_terminal_is_the_standards(classic):
    with zipfile.ZipFile(classic["path"]) as z:
        root = ET.fromstring(z.read(terminal.TERMINALS_PATH))
    (can,) = root.find("Terminals")
    (config,) = can.findall("Terminal")
    assert (config.get("name"), config.get("terminalKind"), config.get("matchingRule")) == \
        ("Configuration", "org.fmi-ls-bus.network-terminal.configuration", "bus")
    (member,) = config.findall("TerminalMemberVariable")
    assert (member.get("memberName"), member.get("variableName")) == ("BusNotifications", "CAN.BusNotifications")


def test_the_manifests_carry_the_fixed_name_and_description(classic):
    with zipfile.ZipFile(classic["path"]) as z:
        ecu = ET.fromstring(z.read(terminal.MANIFEST_PATH))
    bus = ET.fromstring(lsbus_bus.ls_manifest_xml())
    for root, is_bus in ((ecu, "false"), (bus, "true"), (ET.fromstring(terminal.ls_manifest_xml()), "false")):
        assert root.get(f"{LS_NS}fmi-ls-name") == FIXED_NAME
        assert root.get(f"{LS_NS}fmi-ls-description") == FIXED_DESCRIPTION
        assert root.get(f"{LS_NS}fmi-ls-version") == "1.0.0"
        assert root.get("isBusSimulationFMU") == is_bus
    with pytest.raises(TypeError):
        terminal.ls_manifest_xml("an FMU's own words")   # there is no room for them
