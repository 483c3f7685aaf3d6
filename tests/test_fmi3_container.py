"""fmu_manipulation_toolbox 2.0 (PyPI) as an external importer of the FMI 3.0 system:
fmi.fmi3.container.build_container puts ECU_1..4.fmu and the LS-BUS bus simulation CAN.fmu of
`export("paper", fmi=3)` into one FMI 3.0 CS FMU container, FMPy runs the container
(FMU3Slave, 1 s at the scenario's 0.001 s) and a spy on the FMUs' Python models (they run
in this interpreter: the shim borrows it) records what the container hands them.

Measured (paper-published, 1 s, plants left out so every sensor stays 0): the ECUs sent
4 + 95 + 4 + 95 = 198 frames (each samples at the full return of its last step, at 1 s,
too: 2 of them were sent then and end after the run); the container set all 198 Transmit
operations into the bus's Rx_Data, the bus delivered the other 196 (frames_delivered), put
a Confirm of each into its sender's NodeK.Tx_Data and the frame into the three others';
the container read them all. What works: ECU -> bus, the bus's arbitration and
timing, the countdown clocks (per node every delivery announced within the run ticked at
its instant: 197 of 197). With plants=True (the four FMI 2.0 plant instances in the container, 0.5 s):
the vehicles move, 174 frames sent, 172 delivered and confirmed (2 on the wire), again
none received.

What does not (fmu_manipulation_toolbox 2.0; others saw the same with the toolbox's own
demo bus and nodes, and in its reference log): the container ticks each ECU's
CAN.Rx_Clock but never sets CAN.Rx_Data, so every ECU takes an empty buffer:
frames_received stays 0, the Confirms never arrive (frames_awaiting == frames_sent with
CAN.BusNotifications true), last_rx_time_s moves on.
Once (at 0.002 s, a grid point of its own before the delivery announced for 0.00203 s)
the container ticks the Tx clocks early: nothing is due, Tx_Data is empty, and the bus
announces the rest of the interval again (fmi3IntervalChanged; the bus answered
"unchanged" there before, and the container then took the frames a step late). The
Rx test below asserts the defect as it is, so that it fails (and the README's section
must change) when the toolbox fixes it.
"""

import bisect
import collections
import shutil
import time
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None,
                                reason="gcc is needed to compile the FMI 3.0 shim")

fmpy = pytest.importorskip("fmpy")
pytest.importorskip("fmu_manipulation_toolbox")

from fmpy.fmi3 import FMU3Slave  # noqa: E402

from fmu_setm.can_bus import lsbus_can as ls  # noqa: E402
from fmu_setm.fmi.fmi3.container import BUS_FMU, build_container  # noqa: E402
from fmu_setm.fmi.export import export  # noqa: E402
from fmu_setm.fmi.fmi3.fmus.fmu_setm_bus3 import BusFmi3  # noqa: E402
from fmu_setm.fmi.fmi3.fmus.fmu_setm_ecu3 import EcuFmi3  # noqa: E402

# the README's section on the container states this file's counts
README = " ".join((Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8").split())

STOP_S = 1.0
PLANTS_STOP_S = 0.5
STEP_S = 0.001
ECUS = [f"ECU_{k}" for k in range(1, 5)]
# the bus FMU's value references: NodeK.Rx_Data, Rx_Clock, Tx_Data, Tx_Clock = 4k-3 .. 4k
BUS_RX_DATA = {4 * k - 3: k for k in range(1, 5)}
BUS_TX_DATA = {4 * k - 1: k for k in range(1, 5)}
BUS_TX_CLOCK = {4 * k: k for k in range(1, 5)}
INTERVAL_CHANGED = 2
TRANSMITS = (ls.CanTransmit, ls.CanFdTransmit)
COUNTERS = ("frames_sent", "frames_received", "frames_awaiting", "frames_delivered", "frames_rejected",
            "decode_errors")


def _spied(cls, name, calls):
    original = getattr(cls, name)

    def spy(self, *args):
        try:
            result = original(self, *args)
        except Exception as exc:   # noqa: BLE001 - recorded, then the FMU answers fmi3Error
            calls.append((self.instance_name.rsplit(".", 2)[-2], self.time_s, name, args, exc))
            raise
        calls.append((self.instance_name.rsplit(".", 2)[-2], self.time_s, name, args, result))
        return result
    return spy


def _analyse(calls):
    """What the container handed the FMUs, from the spy's calls."""
    a = dict(into_bus=collections.Counter(), into_bus_at=collections.defaultdict(list), out_of_bus=collections.defaultdict(collections.Counter),
             rx_clock_ticks=collections.Counter(), rx_data_sets=collections.Counter(),
             announced=collections.defaultdict(list), ticks=collections.defaultdict(list),
             empty_tx_reads=0, exceptions=[])
    for who, t, name, args, result in calls:
        if isinstance(result, Exception):
            a["exceptions"].append((who, t, name, result))
        elif who == "CAN":
            if name == "_fmi3_set" and args[0] == "Binary":
                for vr, buffer in zip(args[1], args[2]):
                    if vr in BUS_RX_DATA:
                        n = sum(isinstance(op, TRANSMITS) for op in ls.decode(buffer).operations)
                        a["into_bus"][BUS_RX_DATA[vr]] += n
                        a["into_bus_at"][BUS_RX_DATA[vr]] += [t] * n
            elif name == "_fmi3_get" and args[0] == "Binary":
                for vr, buffer in zip(args[1], result):
                    if vr in BUS_TX_DATA:
                        a["empty_tx_reads"] += not buffer
                        for op in ls.decode(buffer).operations:
                            a["out_of_bus"][BUS_TX_DATA[vr]][type(op).__name__] += 1
            elif name == "_fmi3_set" and args[0] == "Clock":
                for vr, on in zip(args[1], args[2]):
                    if vr in BUS_TX_CLOCK and on:
                        a["ticks"][BUS_TX_CLOCK[vr]].append(t)
            elif name == "_fmi3_get_interval_decimal":
                for vr, (interval_s, qualifier) in zip(args[0], result):
                    # the ECUs' terminals (the gateway's Node5 is none of them)
                    if qualifier == INTERVAL_CHANGED and vr in BUS_TX_CLOCK:
                        a["announced"][BUS_TX_CLOCK[vr]].append(t + interval_s)
        elif name == "_fmi3_set":
            # the ECU's CAN.Rx_Data is vr 1, its CAN.Rx_Clock vr 2
            if args[0] == "Clock" and 2 in args[1]:
                a["rx_clock_ticks"][who] += 1
            if args[0] == "Binary" and 1 in args[1]:
                a["rx_data_sets"][who] += 1
    return a


def _simulate(out, stop_s, plants=False):
    """Export paper, build its container, run it under FMPy with the spy on."""
    export("paper-published", out / "exp", fmi=3, cross_check=False)
    path = build_container(out / "exp" / "fmi3", out / "paper_container.fmu", step_size_s=STEP_S,
                           plants=plants)
    md = fmpy.read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    calls, log = [], []
    with pytest.MonkeyPatch.context() as mp:
        for cls in (EcuFmi3, BusFmi3):
            for name in ("_fmi3_get", "_fmi3_set", "_fmi3_get_interval_decimal"):
                mp.setattr(cls, name, _spied(cls, name, calls))
        s = FMU3Slave(guid=md.guid, unzipDirectory=fmpy.extract(str(path), str(out / "unzipped")),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="container")
        s.instantiate(loggingOn=False, logMessage=lambda env, status, category, message:
                      log.append((status, message.decode())))
        started = time.perf_counter()
        try:
            s.enterInitializationMode(startTime=0.0)
            s.exitInitializationMode()
            x0 = {n: s.getFloat64([r])[0] for n, r in vr.items() if n.startswith("AV") and n.endswith(".x_m")}
            for i in range(round(stop_s / STEP_S)):
                s.doStep(i * STEP_S, STEP_S)   # fmpy raises on any status but fmi3OK/Warning
            wall_s = time.perf_counter() - started
            ints = {n: s.getInt32([r])[0] for n, r in vr.items() if n.split(".")[-1] in COUNTERS}
            rx_time = {e: s.getFloat64([vr[f"{e}.last_rx_time_s"]])[0] for e in ECUS}
            x = {n: s.getFloat64([vr[n]])[0] for n in x0}
            s.terminate()
        finally:
            s.freeInstance()
    return dict(path=path, md=md, ints=ints, rx_time=rx_time, x0=x0, x=x, log=log, wall_s=wall_s,
                **_analyse(calls))


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return _simulate(tmp_path_factory.mktemp("fmi3_container"), STOP_S)


@pytest.fixture(scope="module")
def with_plants(tmp_path_factory):
    return _simulate(tmp_path_factory.mktemp("fmi3_container_plants"), PLANTS_STOP_S, plants=True)


def _sent(run):
    return {k: run["ints"][f"ECU_{k}.frames_sent"] for k in range(1, 5)}


def _on_the_wire(run):
    """Per node, the frames it sent at the stop time: the ECUs sample at the full return of
    the last step too, and those frames end after the run."""
    return {k: sum(abs(t - STOP_S) < 1e-9 for t in run["into_bus_at"][k]) for k in range(1, 5)}


def test_the_container_is_an_fmi3_cs_fmu_of_the_ecus_and_the_bus(run):
    md = run["md"]
    assert md.fmiVersion == "3.0" and md.coSimulation is not None
    names = zipfile.ZipFile(run["path"]).namelist()
    for fmu in ["CAN", *ECUS]:
        assert any(n.endswith(f"/binaries/x86_64-linux/{fmu}.so") for n in names), fmu
    assert BUS_FMU == "CAN.fmu"
    assert run["exceptions"] == []          # the FMUs refused no call of the container
    assert run["wall_s"] < 30


def test_every_frame_the_ecus_send_reaches_the_bus(run):
    sent = _sent(run)
    assert all(n > 0 for n in sent.values()), sent
    assert sum(sent.values()) >= 100
    assert f"every frame the ECUs send reaches the bus ({sum(sent.values())})" in README     # its count
    assert dict(run["into_bus"]) == sent                      # each Transmit, into its node's Rx_Data
    wire = sum(_on_the_wire(run).values())
    assert 0 < wire <= 4
    assert f"({wire} sent at the stop time" in README
    assert run["ints"]["CAN.frames_delivered"] == sum(sent.values()) - wire
    assert run["ints"]["CAN.frames_rejected"] == 0
    assert run["ints"]["CAN.decode_errors"] == 0


def test_the_bus_confirms_each_frame_to_its_sender_and_sends_it_to_the_others(run):
    wire = _on_the_wire(run)
    done = {k: n - wire[k] for k, n in _sent(run).items()}
    total = sum(done.values())
    for k in range(1, 5):
        ops = run["out_of_bus"][k]
        assert ops["Confirm"] == done[k], (k, ops)
        assert ops["CanTransmit"] == total - done[k], (k, ops)
        assert set(ops) <= {"Confirm", "CanTransmit"}, (k, ops)


def test_the_countdown_clocks_tick_at_the_announced_deliveries(run):
    for k in range(1, 5):
        # a delivery announced past the stop time (a frame sent at it) cannot tick
        ticks = sorted(run["ticks"][k])
        announced = [due for due in run["announced"][k] if due <= STOP_S + 1e-9]
        assert len(announced) >= 100
        on_time = sum(j < len(ticks) and abs(ticks[j] - due) < 1e-9
                      for due in announced for j in [bisect.bisect_left(ticks, due - 1e-9)])
        assert on_time == len(announced), (k, on_time, len(announced))
        assert f"({on_time} of {len(announced)} per node)" in README, (k, on_time)   # the README's count


def test_known_defect_the_ecus_never_receive_rx_data(run):
    """fmu_manipulation_toolbox 2.0: the container sets each node's Rx_Clock but not its
    Rx_Data (its own demo nodes show the same). If this test fails the toolbox now hands
    Rx_Data over: assert the reception instead and update the README section."""
    for e in ECUS:
        assert run["rx_clock_ticks"][e] >= 100, e                 # the clock ticks (194 measured)
        assert run["rx_data_sets"][e] == 0, e                      # the data never comes
        assert run["ints"][f"{e}.frames_received"] == 0, e
        # CAN.BusNotifications is true: no Confirm arrives, every frame stays awaited
        assert run["ints"][f"{e}.frames_awaiting"] == run["ints"][f"{e}.frames_sent"], e
        assert run["rx_time"][e] > 0.9 * STOP_S, e                 # empty buffers, at the ticks


def test_an_early_tick_is_announced_again_and_no_delivery_is_late(run):
    """The container's one tick before an announced delivery (at its grid point 0.002 s)
    finds nothing due (empty Tx_Data at every node); the bus announces the rest of the
    interval again, so the container has an interval and ticks the delivery on time:
    no complaint in its log, no delivery late."""
    assert 1 <= run["empty_tx_reads"] <= 2 * 4
    assert not [m for _, m in run["log"] if "has no previous interval" in m], run["log"]
    for k in range(1, 5):
        ticks = sorted(run["ticks"][k])
        late = [ticks[j] - due for due in run["announced"][k]
                if (j := bisect.bisect_left(ticks, due - 1e-9)) < len(ticks) and ticks[j] - due > 1e-9]
        assert late == [], (k, late)


def test_with_the_fmi2_plants_in_the_container_the_vehicles_move_and_rx_stays_empty(with_plants):
    """plants=True: the four FMI 2.0 plant instances in the FMI 3.0 container, each taking
    its ECU's own command (no gateway). Measured over 0.5 s: 42 + 44 + 46 + 42 frames sent,
    172 delivered (2 still on the wire), none received."""
    r = with_plants
    assert r["exceptions"] == []
    assert sorted(r["x0"]) == [f"AV{k}.x_m" for k in range(1, 5)]
    assert r["x0"]["AV2.x_m"] != r["x0"]["AV1.x_m"]                # the scenario's start values
    for name, x0 in r["x0"].items():
        assert r["x"][name] > x0 + 1.0, name                         # driven at ~12 m/s
    sent = _sent(r)
    assert all(n > 10 for n in sent.values()), sent
    assert dict(r["into_bus"]) == sent
    assert 0 <= sum(sent.values()) - r["ints"]["CAN.frames_delivered"] <= 8
    for e in ECUS:                                                  # the same Rx defect
        assert r["rx_data_sets"][e] == 0 and r["ints"][f"{e}.frames_received"] == 0, e
