"""The FMI 3.0 CAN bus simulation FMU of FMI-LS-BUS (fmu_setm.fmi.lsbus.bus,
fmu_setm/fmi/fmi3/fmus/fmu_setm_bus3.py), 3 nodes, driven through fmpy's FMU3Slave: the test
plays the nodes and the importer (countdown Tx clocks read with fmi3GetIntervalDecimal).

Timing is can_bus.simbus's: a frame occupies the bus for can_bus.timing's duration (IFS
included) and reaches the receivers at its end of frame, IFS_BITS before that."""

import shutil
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
from fmu_setm.fmi.lsbus import bus as lsbus_bus_fmu, terminal as lsbus_fmu  # noqa: E402
from fmu_setm.fmi.fmi3.slave import INTERVAL_CHANGED, INTERVAL_NOT_YET_KNOWN, INTERVAL_UNCHANGED  # noqa: E402
from fmi3_support import Log, extracted  # noqa: E402

N = 3
BITRATE = 500_000
DATA_BITRATE = 2_000_000
NODES = range(1, N + 1)
# a tick announced at the event time itself (interval 0: a notification due now) is taken
# this far after it, as an importer must step by more than 0
HAIR_S = 1e-12


def d(fid, data, extended=False):
    """Bus time of a classic frame (can_bus.timing), IFS included."""
    return frame_duration_s(fid, data, extended, bitrate_bps=BITRATE)


def eof(duration_s):
    """From a frame's start to its end of frame, when the receivers take it."""
    return duration_s - IFS_BITS / BITRATE


@pytest.fixture(scope="module")
def fmu(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bus3")
    path = lsbus_bus_fmu.build_bus_fmu3(tmp, N)
    unzipped, md, vr = extracted(path, tmp / "unzipped")
    return path, unzipped, md, vr


def get_intervals(slave, vrs):
    n = len(vrs)
    intervals, qualifiers = (fmi3Float64 * n)(), (fmi3IntervalQualifier * n)()
    slave.getIntervalDecimal((fmi3ValueReference * n)(*vrs), intervals, qualifiers)
    return list(intervals), list(qualifiers)


class Importer:
    """The bus FMU alone; the test plays the nodes. Starts in Event Mode at t=0."""

    def __init__(self, fmu, name="bus"):
        path, unzipped, md, vr = fmu
        self.vr = vr
        self.log = Log()
        self.slave = s = FMU3Slave(guid=md.guid, unzipDirectory=unzipped,
                                   modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        s.instantiate(eventModeUsed=True, logMessage=self.log)
        s.enterInitializationMode(startTime=0.0)
        s.exitInitializationMode()
        # out of initialization into Event Mode (eventModeUsed), then Step Mode
        s.updateDiscreteStates()
        s.enterStepMode()
        self.t = 0.0
        self.next_s = None
        self.tx_clocks = [vr[f"Node{k}.Tx_Clock"] for k in NODES]

    def event(self, rx=None, tick=False):
        """One event at self.t (in Event Mode): the due Tx clocks, then node k's Rx buffers
        (rx: k -> ops or bytes), Tx_Data read; UpdateDiscreteStates, the announced
        intervals; back to Step Mode. Returns ({k: decoded Tx ops}, intervals, qualifiers)."""
        s, vr = self.slave, self.vr
        s.enterEventMode()
        if tick:
            s.setClock(self.tx_clocks, [True] * N)
        for k, ops in (rx or {}).items():
            buffer = ops if isinstance(ops, bytes) else ls.encode_all(ops)
            s.setClock([vr[f"Node{k}.Rx_Clock"]], [True])
            s.setBinary([vr[f"Node{k}.Rx_Data"]], [buffer])
        tx = {}
        if tick:
            for k in NODES:
                decoded = ls.decode(s.getBinary([vr[f"Node{k}.Tx_Data"]])[0])
                assert decoded.errors == ()
                tx[k] = decoded.operations
        s.updateDiscreteStates()
        intervals, qualifiers = get_intervals(s, self.tx_clocks)
        if qualifiers[0] == INTERVAL_CHANGED:
            self.next_s = self.t + intervals[0]
        elif qualifiers[0] == INTERVAL_NOT_YET_KNOWN:
            self.next_s = None
        # a second read in the same event: the announcement is not new any more
        again, q_again = get_intervals(s, self.tx_clocks)
        assert again == intervals
        assert q_again == [INTERVAL_NOT_YET_KNOWN if q == INTERVAL_NOT_YET_KNOWN else INTERVAL_UNCHANGED
                           for q in qualifiers]
        s.enterStepMode()
        return tx, intervals, qualifiers

    def step_to(self, t_s):
        event, terminate, early, last_s = self.slave.doStep(self.t, t_s - self.t)
        assert not terminate and not early
        self.t = t_s
        return event

    def tick(self, rx=None):
        """Step to the announced delivery (a hair on, if it is now) and run its event."""
        assert self.next_s is not None
        assert self.step_to(self.next_s if self.next_s > self.t else self.t + HAIR_S)   # the bus asks for it
        return self.event(rx, tick=True)

    def int32(self, name):
        return self.slave.getInt32([self.vr[name]])[0]

    def close(self):
        self.slave.terminate()
        self.slave.freeInstance()


def classic(fid, data):
    return ls.CanTransmit(fid, False, False, bytes(data))


def test_validates_and_carries_terminals_and_manifest(fmu):
    path, _, md, vr = fmu
    assert validate_fmu(str(path)) == []
    assert md.fmiVersion == "3.0"
    assert md.coSimulation.hasEventMode and md.coSimulation.canHandleVariableCommunicationStepSize
    by_name = {v.name: v for v in md.modelVariables}
    for k in NODES:
        assert (by_name[f"Node{k}.Rx_Data"].type, by_name[f"Node{k}.Rx_Data"].causality) == ("Binary", "input")
        assert (by_name[f"Node{k}.Tx_Data"].type, by_name[f"Node{k}.Tx_Data"].causality) == ("Binary", "output")
        assert (by_name[f"Node{k}.Rx_Clock"].type, by_name[f"Node{k}.Rx_Clock"].causality) == ("Clock", "input")
        assert (by_name[f"Node{k}.Tx_Clock"].type, by_name[f"Node{k}.Tx_Clock"].causality) == ("Clock", "input")
    for name in ("bitrate_bps", "data_bitrate_bps", "decode_errors", "frames_delivered", "frames_rejected"):
        assert name in by_name
    assert int(by_name["bitrate_bps"].start) == BITRATE and int(by_name["data_bitrate_bps"].start) == DATA_BITRATE
    with zipfile.ZipFile(path) as z:
        md_root = ET.fromstring(z.read("modelDescription.xml"))
        terminals = ET.fromstring(z.read(lsbus_fmu.TERMINALS_PATH))
        manifest = ET.fromstring(z.read(lsbus_fmu.MANIFEST_PATH))
    variables = {e.get("name"): e for e in md_root.find("ModelVariables")}
    for k in NODES:
        for member, clock in (("Rx_Data", "Rx_Clock"), ("Tx_Data", "Tx_Clock")):
            e = variables[f"Node{k}.{member}"]
            assert e.get("mimeType") == ls.MIME_TYPE
            assert e.get("clocks") == str(vr[f"Node{k}.{clock}"])
        assert variables[f"Node{k}.Rx_Clock"].get("intervalVariability") == "triggered"
        assert variables[f"Node{k}.Tx_Clock"].get("intervalVariability") == "countdown"
    assert terminals.tag == "fmiTerminalsAndIcons" and terminals.get("fmiVersion") == "3.0"
    found = terminals.find("Terminals").findall("Terminal")
    assert [t.get("name") for t in found] == [f"Node{k}" for k in NODES]
    for t in found:
        assert (t.get("terminalKind"), t.get("matchingRule")) == \
            ("org.fmi-ls-bus.network-terminal", "org.fmi-ls-bus.transceiver")
        members = {(m.get("memberName"), m.get("variableName"), m.get("variableKind"))
                   for m in t.findall("TerminalMemberVariable")}
        name = t.get("name")
        assert members == {(m, f"{name}.{m}", "signal") for m in ("Tx_Data", "Tx_Clock", "Rx_Data", "Rx_Clock")}
    ns = "{http://fmi-standard.org/fmi-ls-manifest}"
    assert manifest.tag == "fmiLayeredStandardManifest"
    assert manifest.get(f"{ns}fmi-ls-name") == "org.fmi-standard.fmi-ls-bus"
    assert manifest.get(f"{ns}fmi-ls-version") == "1.0.0"
    assert manifest.get("isBusSimulationFMU") == "true"


def test_one_frame_confirm_to_sender_frame_to_the_others(fmu):
    bus = Importer(fmu)
    _, intervals, qualifiers = bus.event()
    assert qualifiers == [INTERVAL_NOT_YET_KNOWN] * N   # nothing on the bus
    t0 = 0.001
    assert not bus.step_to(t0)
    data = bytes(range(1, 9))
    _, intervals, qualifiers = bus.event({1: [classic(0x101, data)]})
    assert qualifiers == [INTERVAL_CHANGED] * N
    for interval in intervals:
        assert interval == pytest.approx(eof(d(0x101, data)), abs=1e-12)
        assert interval == pytest.approx(d(0x101, data) - IFS_BITS / BITRATE, abs=1e-12)
    tx, _, qualifiers = bus.tick()
    assert bus.t == pytest.approx(t0 + eof(d(0x101, data)), abs=1e-12)
    assert tx[1] == (ls.Confirm(0x101),)
    assert tx[2] == tx[3] == (classic(0x101, data),)
    assert qualifiers == [INTERVAL_NOT_YET_KNOWN] * N   # the bus is idle again
    assert bus.int32("frames_delivered") == 1
    assert bus.int32("decode_errors") == 0
    bus.close()


def test_a_step_short_of_the_delivery_delivers_nothing(fmu):
    bus = Importer(fmu)
    data = b"\x55" * 8
    _, intervals, _ = bus.event({2: [classic(0x0F0, data)]})
    assert not bus.step_to(intervals[0] / 2)   # not due yet: no event asked for
    tx, _, qualifiers = bus.event()
    assert tx == {} and qualifiers == [INTERVAL_UNCHANGED] * N
    assert bus.int32("frames_delivered") == 0
    tx, _, _ = bus.tick()
    assert bus.t == pytest.approx(eof(d(0x0F0, data)), abs=1e-12)
    assert tx[2] == (ls.Confirm(0x0F0),) and tx[1] == tx[3] == (classic(0x0F0, data),)
    bus.close()


def test_arbitration_lowest_id_first_then_back_to_back(fmu):
    bus = Importer(fmu)
    t0 = 0.002
    bus.step_to(t0)
    a, b = bytes([0xAA] * 8), bytes([0x0F] * 4)
    _, intervals, qualifiers = bus.event({1: [classic(0x200, a)], 2: [classic(0x100, b)]})
    assert qualifiers == [INTERVAL_CHANGED] * N
    assert intervals[0] == pytest.approx(eof(d(0x100, b)), abs=1e-12)
    tx, intervals, qualifiers = bus.tick()
    assert bus.t == pytest.approx(t0 + eof(d(0x100, b)), abs=1e-12)
    assert tx[2] == (ls.Confirm(0x100),)
    assert tx[1] == tx[3] == (classic(0x100, b),)
    # the loser starts as the bus goes idle (after the winner's IFS)
    assert qualifiers == [INTERVAL_CHANGED] * N
    assert bus.next_s == pytest.approx(t0 + d(0x100, b) + eof(d(0x200, a)), abs=1e-12)
    tx, _, qualifiers = bus.tick()
    assert tx[1] == (ls.Confirm(0x200),)
    assert tx[2] == tx[3] == (classic(0x200, a),)
    assert qualifiers == [INTERVAL_NOT_YET_KNOWN] * N
    assert bus.int32("frames_delivered") == 2
    bus.close()


def test_a_frame_sent_while_the_bus_is_busy_waits(fmu):
    bus = Importer(fmu)
    t0 = 0.0005
    bus.step_to(t0)
    long_, short = bytes([0x33] * 8), b"\x01"
    bus.event({1: [classic(0x300, long_)]})
    t1 = t0 + eof(d(0x300, long_)) / 2
    assert not bus.step_to(t1)
    # a higher priority frame, but the wire is taken: no new announcement
    _, intervals, qualifiers = bus.event({3: [classic(0x050, short)]})
    assert qualifiers == [INTERVAL_UNCHANGED] * N
    assert t1 + intervals[0] == pytest.approx(t0 + eof(d(0x300, long_)), abs=1e-12)
    tx, _, qualifiers = bus.tick()
    assert tx[1] == (ls.Confirm(0x300),) and tx[2] == tx[3] == (classic(0x300, long_),)
    assert qualifiers == [INTERVAL_CHANGED] * N
    assert bus.next_s == pytest.approx(t0 + d(0x300, long_) + eof(d(0x050, short)), abs=1e-12)
    tx, _, _ = bus.tick()
    assert tx[3] == (ls.Confirm(0x050),) and tx[1] == tx[2] == (classic(0x050, short),)
    bus.close()


def test_per_node_fifo_and_several_frames_in_one_buffer(fmu):
    bus = Importer(fmu)
    frames = [classic(0x400 + i, bytes([i] * 2)) for i in range(3)]
    bus.event({2: frames})
    seen = []
    for i in range(3):
        tx, _, _ = bus.tick()
        start = sum(d(f.id, f.data) for f in frames[:i])   # back to back, in queue order
        assert bus.t == pytest.approx(start + eof(d(frames[i].id, frames[i].data)), abs=1e-12)
        assert tx[2] == (ls.Confirm(frames[i].id),)
        seen.append(tx[1])
    assert seen == [(f,) for f in frames]
    assert bus.next_s is None
    bus.close()


def test_malformed_rx_buffer_is_counted_good_operations_still_queued(fmu):
    bus = Importer(fmu)
    good = ls.encode(classic(0x101, b"\x01\x02\x03"))
    cut = ls.encode(classic(0x102, b"\x04" * 8))
    _, intervals, qualifiers = bus.event({1: good + cut[: len(cut) // 2], 2: b"\x10\x00"})
    assert bus.int32("decode_errors") == 2
    # the Format Errors are due now (tests/test_lsbus_bus.py), the frame at its end of frame
    assert qualifiers == [INTERVAL_CHANGED] * N and intervals == [0.0] * N
    tx, _, qualifiers = bus.tick()
    assert tx[1] == (ls.FormatError(cut[: len(cut) // 2]),) and tx[2] == (ls.FormatError(b"\x10\x00"),)
    assert tx[3] == ()
    tx, _, qualifiers = bus.tick()
    assert bus.t == pytest.approx(eof(d(0x101, b"\x01\x02\x03")), abs=1e-12)
    assert tx[1] == (ls.Confirm(0x101),) and tx[2] == tx[3] == (classic(0x101, b"\x01\x02\x03"),)
    assert qualifiers == [INTERVAL_NOT_YET_KNOWN] * N
    # a buffer of garbage only: counted and answered, nothing queued, the instance goes on
    bus.step_to(bus.t + 1e-3)
    _, _, qualifiers = bus.event({3: b"\xff" * 13})
    assert bus.int32("decode_errors") == 3
    tx, _, qualifiers = bus.tick()
    assert tx == {1: (), 2: (), 3: (ls.FormatError(b"\xff" * 13),)} and qualifiers == [INTERVAL_NOT_YET_KNOWN] * N
    # a frame this CAN / CAN FD bus cannot carry (CAN XL) is counted, not sent
    bus.step_to(bus.t + 1e-3)
    _, _, qualifiers = bus.event({2: [ls.CanXlTransmit(0x10, False, False, 0, 0, 0, b"\x01" * 20)]})
    assert bus.int32("frames_rejected") == 1 and qualifiers == [INTERVAL_NOT_YET_KNOWN] * N
    bus.close()


@pytest.mark.parametrize("brs", [True, False])
def test_can_fd_timing(fmu, brs):
    bus = Importer(fmu)
    data = bytes(range(12))
    op = ls.CanFdTransmit(0x123, False, brs, False, data)
    _, intervals, _ = bus.event({3: [op]})
    fd = fd_frame_bits(0x123, data, False, brs, nominal_bitrate_bps=BITRATE,
                       data_bitrate_bps=DATA_BITRATE if brs else None)
    assert intervals[0] == pytest.approx(eof(fd.duration_s), abs=1e-12)
    tx, _, _ = bus.tick()
    assert tx[3] == (ls.Confirm(0x123),) and tx[1] == tx[2] == (op,)
    bus.close()


def test_misuse_is_fmi3_error_and_the_instance_survives(fmu):
    bus = Importer(fmu)
    s, vr = bus.slave, bus.vr
    with pytest.raises(FMICallException):
        s.setBinary([vr["Node1.Rx_Data"]], [ls.encode(classic(0x1, b""))])   # its clock not set
    assert "Node1.Rx_Data can only be set while its clock Node1.Rx_Clock is active" in bus.log.text()
    _, intervals, qualifiers = bus.event({1: [classic(0x1, b"")]})
    assert qualifiers == [INTERVAL_CHANGED] * N
    tx, _, _ = bus.tick()
    assert tx[1] == (ls.Confirm(0x1),)
    bus.close()


def test_reset_then_run_again(fmu):
    bus = Importer(fmu)
    bus.event({1: [classic(0x7, b"\x01")]})
    bus.slave.reset()
    bus.slave.enterInitializationMode(startTime=0.0)
    bus.slave.exitInitializationMode()
    bus.slave.updateDiscreteStates()
    bus.slave.enterStepMode()
    bus.t, bus.next_s = 0.0, None
    _, _, qualifiers = bus.event()
    assert qualifiers == [INTERVAL_NOT_YET_KNOWN] * N   # the old frame is gone with the reset
    bus.event({2: [classic(0x8, b"\x02")]})
    tx, _, _ = bus.tick()
    assert tx[2] == (ls.Confirm(0x8),) and bus.int32("frames_delivered") == 1
    bus.close()


# ---- ECU FMU -> bus FMU -> ECU FMU ----------------------------------------------------------

@pytest.fixture(scope="module")
def ecu(tmp_path_factory):
    from fmu_setm.scenario import parse_scenario, scenario_text

    text, source = scenario_text("paper")
    tmp = tmp_path_factory.mktemp("ecu3_for_bus")
    path = lsbus_fmu.build_ecu_fmu3(tmp, text)
    unzipped, md, vr = extracted(path, tmp / "unzipped")
    return unzipped, md, vr, parse_scenario(text, source)


def ecu_started(ecu, vehicle):
    from fmu_setm.scenario import initial_position, initial_velocity

    unzipped, md, vr, sc = ecu
    slave = FMU3Slave(guid=md.guid, unzipDirectory=unzipped,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName=f"ECU_{vehicle}")
    slave.log = Log()
    slave.instantiate(eventModeUsed=True, logMessage=slave.log)
    slave.enterInitializationMode(startTime=0.0)
    slave.setInt32([vr["vehicle"]], [vehicle])
    slave.exitInitializationMode()
    slave.updateDiscreteStates()
    slave.enterStepMode()
    (x, y), (vx, vy) = initial_position(sc, vehicle - 1), initial_velocity(sc, vehicle - 1)
    slave.setFloat64([vr[n] for n in ("x_m", "y_m", "vx_mps", "vy_mps")], [x, y, vx, vy])
    return slave


def test_ecu_to_bus_to_ecu(fmu, ecu):
    """Two ECU FMUs (vehicles 1 and 2 of the paper scenario) on Node1 and Node2, a small
    master in the order that works with fmpy: due countdown clocks, nodes' Tx, bus Rx,
    bus Tx, nodes' Rx, UpdateDiscreteStates on all, the bus's next interval."""
    _, md, evr, sc = ecu
    bus = Importer(fmu)
    s, vr = bus.slave, bus.vr
    ecus = {1: ecu_started(ecu, 1), 2: ecu_started(ecu, 2)}
    dt, t_end = sc.step_s, 6 * sc.step_s
    t, next_comm, next_bus = 0.0, 0.0, None
    delivered_to_2, rx_events_2, announced = [], [], []
    while t < t_end - 1e-12:
        for e in ecus.values():
            e.enterEventMode()
        s.enterEventMode()
        due = next_bus is not None and abs(next_bus - t) <= 1e-12
        if due:
            s.setClock(bus.tx_clocks, [True] * N)
        for k, e in ecus.items():           # the nodes' Tx ...
            if e.getClock([evr["CAN.Tx_Clock"]])[0]:
                buffer = e.getBinary([evr["CAN.Tx_Data"]])[0]
                s.setClock([vr[f"Node{k}.Rx_Clock"]], [True])   # ... into the bus
                s.setBinary([vr[f"Node{k}.Rx_Data"]], [buffer])
        if due:
            for k, e in ecus.items():        # the bus's Tx into the nodes
                buffer = s.getBinary([vr[f"Node{k}.Tx_Data"]])[0]
                if buffer:
                    e.setClock([evr["CAN.Rx_Clock"]], [True])
                    e.setBinary([evr["CAN.Rx_Data"]], [buffer])
                    if k == 2:
                        rx_events_2.append(t)   # vehicle 1's frames, or the Confirm of its own
                    if k == 2 and any(isinstance(op, ls.CanTransmit) for op in ls.decode(buffer).operations):
                        delivered_to_2.append(t)
        for e in ecus.values():
            e.updateDiscreteStates()
        s.updateDiscreteStates()
        intervals, qualifiers = get_intervals(s, bus.tx_clocks)
        if qualifiers[0] == INTERVAL_CHANGED:
            next_bus = t + intervals[0]
            announced.append(next_bus)
        elif qualifiers[0] == INTERVAL_NOT_YET_KNOWN:
            next_bus = None
        for e in ecus.values():
            e.enterStepMode()
        s.enterStepMode()
        if abs(t - next_comm) <= 1e-12:
            next_comm += dt
        t_next = min(next_comm, next_bus) if next_bus is not None else next_comm
        for e in ecus.values():
            e.doStep(t, t_next - t)
        s.doStep(t, t_next - t)
        t = t_next
    assert delivered_to_2, "no frame of vehicle 1 reached vehicle 2"
    frames_received = ecus[2].getInt32([evr["frames_received"]])[0]
    last_rx = ecus[2].getFloat64([evr["last_rx_time_s"]])[0]
    assert frames_received > 0
    assert last_rx == pytest.approx(rx_events_2[-1], abs=1e-12)
    assert any(abs(last_rx - a) <= 1e-12 for a in announced)   # a delivery time the bus announced
    # the ECUs hand over what their first step sent at its end (t = dt); it arrives after its bits
    assert dt < delivered_to_2[0] < 2 * dt
    assert bus.int32("decode_errors") == 0 and bus.int32("frames_delivered") >= len(delivered_to_2)
    for e in ecus.values():
        assert e.getInt32([evr["lsbus_decode_errors"]]) == [0]
        e.terminate()
        e.freeInstance()
    bus.close()


def test_a_tx_clock_ticked_before_its_delivery_is_announced_again(fmu):
    """An importer that ticks the countdown Tx clocks early (at one of its own grid points,
    before the end of frame the bus announced, as fmu_manipulation_toolbox's container
    does once): nothing is delivered yet, and the clocks that ticked get the rest of the
    interval as a new one (fmi3IntervalChanged), not fmi3IntervalUnchanged, which would
    leave the importer with no interval to count down; the frame then goes at its time."""
    bus = Importer(fmu)
    bus.event()
    data = bytes(range(8))
    _, intervals, qualifiers = bus.event({2: [classic(0x0A0, data)]})
    assert qualifiers == [INTERVAL_CHANGED] * N
    due = bus.next_s
    early = 0.5 * due
    assert not bus.step_to(early)
    tx, intervals, qualifiers = bus.event(tick=True)
    assert tx == {k: () for k in NODES}                       # not at its end of frame yet
    assert qualifiers == [INTERVAL_CHANGED] * N               # announced again ...
    assert intervals == [pytest.approx(due - early, abs=1e-12)] * N   # ... for the rest of it
    assert bus.next_s == pytest.approx(due, abs=1e-12)
    tx, _, _ = bus.tick()
    assert list(tx[2]) == [ls.Confirm(0x0A0)] and list(tx[1]) == list(tx[3]) == [classic(0x0A0, data)]
    assert bus.int32("frames_delivered") == 1
    bus.close()
