"""The FMI 3.0 ECU FMU with one FMI-LS-BUS CAN terminal (fmu_setm.fmi.lsbus.terminal,
fmu_setm/fmi/fmi3/fmus/fmu_setm_ecu3.py): built for vehicle 1 of the paper scenario and
driven through fmpy's FMU3Slave as an importer would. The ECU samples as it leaves
Initialization Mode and at the full return of each DoStep that ends on its grid
(tests/test_lsbus_node.py: the node side of FMI-LS-BUS in detail)."""

import shutil
import xml.etree.ElementTree as ET
import zipfile

import pytest

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None,
                                reason="gcc is needed to compile the FMI 3.0 shim")

fmpy = pytest.importorskip("fmpy")
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.fmi3 import FMU3Slave  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

from fmu_setm.can_bus import lsbus_can  # noqa: E402
from fmu_setm.can_bus.codec import FrameCodec  # noqa: E402
from fmu_setm.can_bus.dbc import actuator_frame_id, state_frame_id  # noqa: E402
from fmu_setm.fmi.lsbus import terminal as lsbus_fmu  # noqa: E402
from fmu_setm.fmi.fmi3.build import known_fmpy_false_positive  # noqa: E402
from fmu_setm.scenario import initial_position, initial_velocity, parse_scenario, scenario_text  # noqa: E402
from fmi3_support import Log, extracted  # noqa: E402

VEHICLE = 1
NEIGHBOUR = 2   # vehicle 1's first neighbour slot in the paper scenario


@pytest.fixture(scope="module")
def scenario():
    # the paper's rule as published: a state frame with every command, so the terminal
    # carries both frames of an event
    text, source = scenario_text("paper-published")
    return text, parse_scenario(text, source)


@pytest.fixture(scope="module")
def fmu(tmp_path_factory, scenario):
    text, _ = scenario
    tmp = tmp_path_factory.mktemp("ecu3")
    path = lsbus_fmu.build_ecu_fmu3(tmp, text)
    unzipped, md, vr = extracted(path, tmp / "unzipped")
    return path, unzipped, md, vr


def initialised(fmu, scenario, name="ECU_1", **instantiate):
    """An instance in the Event Mode after initialisation at t=0 (vehicle 1's initial
    sensors set in Initialization Mode: its first sample is there)."""
    path, unzipped, md, vr = fmu
    _, sc = scenario
    slave = FMU3Slave(guid=md.guid, unzipDirectory=unzipped,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    log = Log()
    slave.instantiate(eventModeUsed=True, logMessage=log, **instantiate)
    slave.enterInitializationMode(startTime=0.0)
    slave.setInt32([vr["vehicle"]], [VEHICLE])
    (x, y), (vx, vy) = initial_position(sc, VEHICLE - 1), initial_velocity(sc, VEHICLE - 1)
    slave.setFloat64([vr[n] for n in ("x_m", "y_m", "vx_mps", "vy_mps")], [x, y, vx, vy])
    slave.exitInitializationMode()
    return slave, log, vr


def started(fmu, scenario, name="ECU_1", **instantiate):
    """An instance in Step Mode at t=0, its first Tx buffer taken in the initial Event
    Mode (kept as log.first_tx)."""
    slave, log, vr = initialised(fmu, scenario, name, **instantiate)
    log.first_clocks, log.first_tx = in_event_mode_take_tx(slave, vr)
    return slave, log, vr


def in_event_mode_take_tx(slave, vr):
    """In Event Mode: (clock reads, Tx buffer); then back to Step Mode."""
    clocks = [slave.getClock([vr["CAN.Tx_Clock"]])[0] for _ in range(2)]
    buffer = slave.getBinary([vr["CAN.Tx_Data"]])[0] if clocks[0] else b""
    slave.updateDiscreteStates()
    slave.enterStepMode()
    return clocks, buffer


def take_tx(slave, vr):
    """Event Mode after a step that asked for it: (clock reads, Tx buffer); back to Step Mode."""
    slave.enterEventMode()
    return in_event_mode_take_tx(slave, vr)


def frames_of(buffer):
    """The Transmit operations of a Tx buffer (its Configuration left out)."""
    decoded = lsbus_can.decode(buffer)
    assert decoded.errors == () and decoded.skipped == ()
    return [op for op in decoded.operations
            if not isinstance(op, (lsbus_can.BaudRateConfiguration, lsbus_can.ArbitrationLostConfiguration))]


def rx_event(slave, vr, buffer):
    slave.enterEventMode()
    slave.setClock([vr["CAN.Rx_Clock"]], [True])
    slave.setBinary([vr["CAN.Rx_Data"]], [buffer])
    slave.updateDiscreteStates()
    slave.enterStepMode()


def neighbour_frame(x_m=9.75, counter=0) -> bytes:
    data = FrameCodec().encode_state(NEIGHBOUR, x_m, 0.8, 12.5, 0.0, counter)
    return lsbus_can.encode(lsbus_can.CanTransmit(state_frame_id(NEIGHBOUR), False, False, data))


def test_validates_and_carries_terminal_and_manifest(fmu):
    path, _, md, vr = fmu
    assert [p for p in validate_fmu(str(path)) if not known_fmpy_false_positive(p)] == []
    assert md.coSimulation.hasEventMode and md.coSimulation.canHandleVariableCommunicationStepSize
    by_name = {v.name: v for v in md.modelVariables}
    assert by_name["CAN.Rx_Data"].type == "Binary" and by_name["CAN.Rx_Data"].causality == "input"
    assert by_name["CAN.Tx_Data"].type == "Binary" and by_name["CAN.Tx_Data"].causality == "output"
    assert by_name["CAN.Rx_Clock"].type == "Clock" and by_name["CAN.Rx_Clock"].causality == "input"
    assert by_name["CAN.Tx_Clock"].type == "Clock" and by_name["CAN.Tx_Clock"].causality == "output"
    for name in ("x_m", "y_m", "vx_mps", "vy_mps", "force_x_cmd_n", "lsbus_decode_errors"):
        assert name in by_name
    with zipfile.ZipFile(path) as z:
        md_root = ET.fromstring(z.read("modelDescription.xml"))
        terminals = ET.fromstring(z.read(lsbus_fmu.TERMINALS_PATH))
        manifest = ET.fromstring(z.read(lsbus_fmu.MANIFEST_PATH))
    variables = {e.get("name"): e for e in md_root.find("ModelVariables")}
    for member, clock in (("Rx_Data", "Rx_Clock"), ("Tx_Data", "Tx_Clock")):
        e = variables[f"CAN.{member}"]
        assert e.get("mimeType") == lsbus_can.MIME_TYPE
        assert e.get("clocks") == str(vr[f"CAN.{clock}"])
    assert variables["CAN.Rx_Data"].find("Start").get("value") == ""
    for clock in ("CAN.Rx_Clock", "CAN.Tx_Clock"):
        assert variables[clock].get("intervalVariability") == "triggered"
    assert terminals.tag == "fmiTerminalsAndIcons" and terminals.get("fmiVersion") == "3.0"
    (terminal,) = terminals.find("Terminals")
    assert (terminal.get("name"), terminal.get("terminalKind"), terminal.get("matchingRule")) == \
        ("CAN", "org.fmi-ls-bus.network-terminal", "org.fmi-ls-bus.transceiver")
    members = {(m.get("memberName"), m.get("variableName"), m.get("variableKind"))
               for m in terminal.findall("TerminalMemberVariable")}
    assert members == {(m, f"CAN.{m}", "signal") for m in ("Tx_Data", "Tx_Clock", "Rx_Data", "Rx_Clock")}
    ns = "{http://fmi-standard.org/fmi-ls-manifest}"
    assert manifest.tag == "fmiLayeredStandardManifest"
    assert manifest.get(f"{ns}fmi-ls-name") == "org.fmi-standard.fmi-ls-bus"
    assert manifest.get(f"{ns}fmi-ls-version") == "1.0.0"
    assert manifest.get(f"{ns}fmi-ls-description") == lsbus_fmu.LS_DESCRIPTION
    assert manifest.get("isBusSimulationFMU") == "false"


def test_tx_in_the_initial_event_mode(fmu, scenario):
    """The first sample is at t=0, with the sensors set in Initialization Mode: its frames
    (after the Configuration) are read in the Event Mode that follows initialisation."""
    slave, log, vr = started(fmu, scenario)
    _, sc = scenario
    assert log.first_clocks == [True, False]   # an output clock ticks once
    ops = frames_of(log.first_tx)
    assert ops and all(isinstance(op, lsbus_can.CanTransmit) for op in ops)
    assert {op.id for op in ops} == {actuator_frame_id(VEHICLE), state_frame_id(VEHICLE)}
    codec = FrameCodec()
    values = {}
    for op in ops:
        d = codec.decode(op.id, op.data)
        assert d is not None and d.crc_ok
        values[op.id] = d.values
    state = values[state_frame_id(VEHICLE)]
    (x0, y0), (vx0, _) = initial_position(sc, 0), initial_velocity(sc, 0)
    assert state["vx_mps"] == pytest.approx(vx0, abs=0.05)
    assert state["y_m"] == pytest.approx(y0, abs=0.05)
    act = values[actuator_frame_id(VEHICLE)]
    assert slave.getFloat64([vr["force_x_cmd_n"]])[0] == pytest.approx(act["force_x_n"])
    assert slave.getInt32([vr["frames_sent"]]) == [len(ops)]
    assert slave.getInt32([vr["updates"]]) == [1]
    # nothing pending now: the Tx clock stays quiet until the ECU sends again
    event, *_ = slave.doStep(0.0, 0.5 * sc.step_s)   # off the grid: no sample
    if not event:
        slave.enterEventMode()
        assert slave.getClock([vr["CAN.Tx_Clock"]]) == [False]
        slave.updateDiscreteStates()
        slave.enterStepMode()
    slave.terminate()
    slave.freeInstance()


def test_rx_reaches_the_ecu_stamped_with_the_event_time(fmu, scenario):
    slave, log, vr = started(fmu, scenario)
    _, sc = scenario
    dt, k = sc.step_s, 5
    for n in range(k):
        event, *_ = slave.doStep(n * dt, dt)
        if event:
            take_tx(slave, vr)
    t_event = k * dt
    rx_event(slave, vr, neighbour_frame(x_m=9.75))
    assert slave.getInt32([vr["frames_received"]]) == [1]
    assert slave.getFloat64([vr["last_rx_time_s"]]) == [pytest.approx(t_event, abs=1e-12)]
    slave.doStep(t_event, dt)   # the ECU reads it in its next step
    assert slave.getFloat64([vr["estimate1_time_s"]])[0] == pytest.approx(t_event, abs=1e-12)
    assert slave.getFloat64([vr["estimate1_x_m"]])[0] == pytest.approx(9.75, abs=0.05)
    assert slave.getInt32([vr["frames_rejected"]]) == [0]
    assert slave.getInt32([vr["lsbus_decode_errors"]]) == [0]
    slave.freeInstance()


def test_malformed_rx_buffer_is_counted_not_fatal(fmu, scenario):
    slave, log, vr = started(fmu, scenario)
    _, sc = scenario
    dt = sc.step_s
    event, *_ = slave.doStep(0.0, dt)
    if event:
        take_tx(slave, vr)
    good = neighbour_frame(counter=0)
    rx_event(slave, vr, good + good[: len(good) // 2])   # the second operation cut in the middle
    assert slave.getInt32([vr["lsbus_decode_errors"]]) == [1]
    assert slave.getInt32([vr["frames_received"]]) == [1]   # the whole one before it is taken
    event, terminate, early, last_s = slave.doStep(dt, dt)
    assert not terminate and last_s == pytest.approx(2 * dt)
    assert slave.getFloat64([vr["estimate1_time_s"]])[0] == pytest.approx(dt, abs=1e-12)
    if event:
        take_tx(slave, vr)
    rx_event(slave, vr, good[:5])   # not even a header
    assert slave.getInt32([vr["lsbus_decode_errors"]]) == [2]
    slave.doStep(2 * dt, dt)
    slave.freeInstance()


def test_misuse_is_fmi3_error_and_the_instance_survives(fmu, scenario):
    slave, log, vr = initialised(fmu, scenario)
    _, sc = scenario
    dt = sc.step_s
    slave.updateDiscreteStates()   # the initial Event Mode left without reading Tx_Data
    slave.enterStepMode()
    with pytest.raises(FMICallException):
        slave.getBinary([vr["CAN.Tx_Data"]])   # Step Mode
    assert "CAN.Tx_Data can only be read in Event Mode" in log.text()
    event, *_ = slave.doStep(0.0, 0.5 * dt)
    assert event                   # the buffer not read ticks again at the next return
    slave.enterEventMode()
    with pytest.raises(FMICallException):
        slave.setBinary([vr["CAN.Rx_Data"]], [neighbour_frame()])   # its clock not set
    assert "CAN.Rx_Data can only be set while its clock CAN.Rx_Clock is active" in log.text()
    # the instance still works: the Tx buffer of the first sample is still there
    assert slave.getClock([vr["CAN.Tx_Clock"]]) == [True]
    ops = frames_of(slave.getBinary([vr["CAN.Tx_Data"]])[0])
    assert {op.id for op in ops} == {actuator_frame_id(VEHICLE), state_frame_id(VEHICLE)}
    slave.setClock([vr["CAN.Rx_Clock"]], [True])
    slave.setBinary([vr["CAN.Rx_Data"]], [neighbour_frame()])
    slave.updateDiscreteStates()
    slave.enterStepMode()
    slave.doStep(0.5 * dt, 0.5 * dt)   # the sample at dt reads the frame of 0.5 dt
    assert slave.getFloat64([vr["estimate1_time_s"]])[0] == pytest.approx(0.5 * dt, abs=1e-12)
    slave.freeInstance()


def test_a_step_of_no_length_or_back_in_time_is_an_error_with_a_message(fmu, scenario):
    """fmi3DoStep with h = NaN, inf, 0 or < 0, or from a time other than where the last
    one ended (back in time, or ahead): fmi3Error and a log line saying why; the
    instance steps on from its own time afterwards (NaN and inf used to answer OK)."""
    import math
    slave, log, vr = started(fmu, scenario)
    _, sc = scenario
    dt = sc.step_s
    slave.doStep(0.0, dt)
    slave.enterEventMode()
    slave.updateDiscreteStates()
    slave.enterStepMode()
    slave.doStep(dt, dt)
    for h in (math.nan, math.inf, 0.0, -dt):
        with pytest.raises(FMICallException):
            slave.doStep(2 * dt, h)
    assert "communicationStepSize nan must be a finite number of seconds > 0" in log.text()
    assert "communicationStepSize inf must be a finite number of seconds > 0" in log.text()
    for t in (0.0, dt, 5 * dt, math.nan):
        with pytest.raises(FMICallException):
            slave.doStep(t, dt)
    assert f"currentCommunicationPoint 0.0 s is not this FMU's time {2 * dt!r} s" in log.text()
    slave.doStep(2 * dt, dt)     # on from its own time: still works
    slave.freeInstance()


def test_reset_then_run_again(fmu, scenario):
    slave, log, vr = started(fmu, scenario)
    _, sc = scenario
    dt = sc.step_s
    slave.doStep(0.0, dt)
    slave.reset()
    assert slave.getInt32([vr["frames_sent"]]) == [0]
    slave.enterInitializationMode(startTime=0.0)
    slave.setFloat64([vr["vx_mps"]], [12.0])
    slave.exitInitializationMode()
    clocks, buffer = in_event_mode_take_tx(slave, vr)
    assert clocks == [True, False] and len(frames_of(buffer)) == 2
    slave.terminate()
    slave.freeInstance()


def test_under_secoc_the_terminal_carries_can_fd_frames(tmp_path, scenario):
    """SecOC's frames are 16-byte CAN FD frames: the ECU's terminal sends them as CAN FD
    Transmit operations (a classic terminal would refuse them), with bit rate switch."""
    text, _ = scenario
    assert "\n[security]" not in text
    secoc = text + '\n[security]\nmode = "secoc"\nderived_keys = true    # keys derived from the seed (tests only)\n'
    path = lsbus_fmu.build_ecu_fmu3(tmp_path, secoc)
    unzipped, md, vr = extracted(path, tmp_path / "unzipped")
    slave, log, vr = started((path, unzipped, md, vr), (secoc, parse_scenario(secoc, "secoc")))
    assert log.first_clocks == [True, False], log.text()
    ops = frames_of(log.first_tx)
    assert {op.id for op in ops} == {actuator_frame_id(VEHICLE), state_frame_id(VEHICLE)}
    assert all(isinstance(op, lsbus_can.CanFdTransmit) and len(op.data) == 16 for op in ops), ops
    slave.terminate()
    slave.freeInstance()


def test_the_ecu_samples_on_its_grid_and_takes_frames_between_at_their_times(fmu, scenario):
    """Even with earlyReturnAllowed, every DoStep returns at its end; the importer steps
    the ECU to a frame's delivery time, delivers it there, and the ECU reads it at the
    sample of the DoStep that ends on the next grid point, stamped with its delivery time;
    a DoStep that ends off the grid only advances."""
    path, unzipped, md, vr = fmu
    _, sc = scenario
    dt = sc.step_s
    assert not md.coSimulation.mightReturnEarlyFromDoStep
    slave, log, vr = started(fmu, scenario, "ECU_early", earlyReturnAllowed=True)
    assert log.first_clocks[0] and len(frames_of(log.first_tx)) == 2   # sampled at 0
    # on from 0 (already sampled) to a delivery 0.37 dt later: no second sample
    event, _, early, last_s = slave.doStep(0.0, 0.37 * dt)
    assert (event, early, last_s) == (False, False, pytest.approx(0.37 * dt))
    assert slave.getInt32([vr["updates"]]) == [1] and slave.getInt32([vr["frames_sent"]]) == [2]
    rx_event(slave, vr, neighbour_frame(x_m=9.75))
    assert slave.getFloat64([vr["last_rx_time_s"]]) == [pytest.approx(0.37 * dt, abs=1e-15)]
    assert slave.getFloat64([vr["estimate1_time_s"]])[0] == 0.0   # not read before the next sample
    event, _, early, last_s = slave.doStep(0.37 * dt, 0.63 * dt)   # to the grid point dt: its sample
    assert (early, last_s) == (False, pytest.approx(dt))
    assert slave.getFloat64([vr["estimate1_time_s"]])[0] == pytest.approx(0.37 * dt, abs=1e-15)
    if event:
        take_tx(slave, vr)
    updates = slave.getInt32([vr["updates"]])
    event, _, early, last_s = slave.doStep(dt, 0.5 * dt)            # off the grid: advances
    assert (event, early, last_s) == (False, False, pytest.approx(1.5 * dt))
    assert slave.getInt32([vr["updates"]]) == updates
    slave.freeInstance()


def test_binary_inputs_of_the_wrong_kind_are_fmi3_errors(fmu, scenario):
    """Misuse of the terminal's Binary variables through fmpy: setting an output
    (Tx_Data), a Binary to a non-Binary variable's reference, and Rx_Data outside Event
    Mode are fmi3Error with a log line; a buffer of another bus (not LS-BUS CAN
    operations) is counted as malformed and never fatal."""
    slave, log, vr = started(fmu, scenario)
    _, sc = scenario
    dt = sc.step_s
    slave.doStep(0.0, dt)
    for call, why in ((lambda: slave.setBinary([vr["CAN.Tx_Data"]], [b"\x10"]), "output"),
                      (lambda: slave.setBinary([vr["x_m"]], [b"\x00" * 8]), "not a Binary"),
                      (lambda: slave.setBinary([vr["CAN.Rx_Data"]], [neighbour_frame()]), "Rx_Data can only be set")):
        with pytest.raises(FMICallException):
            call()
        assert why in log.text(), why
    slave.enterEventMode()
    slave.setClock([vr["CAN.Rx_Clock"]], [True])
    # an LS-BUS Ethernet-like opcode, and a length that claims more than the buffer holds
    foreign = (0x0100).to_bytes(4, "little") + (12).to_bytes(4, "little") + b"\xaa" * 4
    oversize = (0x10).to_bytes(4, "little") + (4096).to_bytes(4, "little") + b"\x00" * 8
    slave.setBinary([vr["CAN.Rx_Data"]], [foreign + oversize])
    slave.updateDiscreteStates()
    slave.enterStepMode()
    assert slave.getInt32([vr["lsbus_decode_errors"]])[0] >= 1
    assert slave.getInt32([vr["frames_received"]]) == [0]
    event, terminate, *_ = slave.doStep(dt, dt)
    assert not terminate
    slave.freeInstance()
