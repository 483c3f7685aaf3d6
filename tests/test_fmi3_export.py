"""export(..., fmi=3) / `fmu-setm export --fmi 3`: the FMI 3.0 system (FMI-LS-BUS ECUs per
vehicle, the bus simulation FMU, the FMI 2.0 plant) in DIR/fmi3 beside the FMI 2.0 one, and
the ECU's BusNotifications (the nested Configuration terminal) against the bus FMU."""

import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile

import pytest

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None,
                                reason="gcc is needed to compile the FMI 3.0 shim")

fmpy = pytest.importorskip("fmpy")
from fmpy.fmi3 import FMU3Slave, fmi3Float64, fmi3IntervalQualifier, fmi3ValueReference  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

from fmu_setm.can_bus import lsbus_can as ls  # noqa: E402
from fmu_setm.fmi.lsbus import terminal as lsbus_fmu  # noqa: E402
from fmu_setm.fmi.fmi3.build import known_fmpy_false_positive  # noqa: E402
from fmu_setm.fmi.export import export  # noqa: E402
from fmu_setm.fmi.fmi3.slave import INTERVAL_CHANGED, INTERVAL_NOT_YET_KNOWN  # noqa: E402
from fmu_setm.scenario import load_scenario  # noqa: E402

from cli_text import one_message  # noqa: E402

N_VEHICLES = 4
# the FMUs (FMI 3.0 ones, then the FMI 2.0 plant), the wiring file of the system and its SSP
FMI3_FMUS = [f"fmi3/ECU_{k}.fmu" for k in range(1, N_VEHICLES + 1)] + ["fmi3/Gateway.fmu", "fmi3/CAN.fmu",
                                                                       "fmi3/FmuSetmVehiclePlant.fmu"]
FMI3 = FMI3_FMUS + ["fmi3/system.toml", "fmi3/paper.ssp"]


def files(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    plain = tmp_path_factory.mktemp("plain")
    both = tmp_path_factory.mktemp("fmi3")
    export("paper", plain)
    res = export("paper", both, fmi=3)
    return plain, both, res


def test_fmi3_beside_the_fmi2_system(exported):
    plain, both, res = exported
    assert files(both) == sorted(files(plain) + FMI3)
    assert [str(p.relative_to(both)) for p in res.fmi3] == FMI3
    # the FMI 2.0 system is as a plain export writes it; the plant is that very FMU
    assert (both / "fmi3" / "FmuSetmVehiclePlant.fmu").read_bytes() == (both / "FmuSetmVehiclePlant.fmu").read_bytes()
    assert sorted(res.fmus) == ["FmuSetmCanBus.fmu", "FmuSetmEcu.fmu", "FmuSetmVehiclePlant.fmu"]
    assert export.__kwdefaults__["fmi"] == 2   # the library's default stays the FMI 2.0 system only


def test_every_fmi3_fmu_validates(exported):
    _, both, _ = exported
    for name in FMI3_FMUS[:-1]:
        problems = [p for p in validate_fmu(str(both / name)) if not known_fmpy_false_positive(p)]
        assert problems == [], name
        assert fmpy.read_model_description(str(both / name)).fmiVersion == "3.0"
    assert fmpy.read_model_description(str(both / FMI3_FMUS[-1])).fmiVersion == "2.0"


def test_each_ecu_starts_as_its_vehicle_with_the_configuration_terminal(exported):
    _, both, _ = exported
    for k in range(1, N_VEHICLES + 1):
        md = fmpy.read_model_description(str(both / f"fmi3/ECU_{k}.fmu"))
        by_name = {v.name: v for v in md.modelVariables}
        assert int(by_name["vehicle"].start) == k
        assert md.coSimulation.modelIdentifier == f"ECU_{k}"
    notifications = by_name["CAN.BusNotifications"]
    assert (notifications.type, notifications.causality, notifications.variability) == \
        ("Boolean", "parameter", "fixed")
    assert notifications.start in (False, "false")
    assert by_name["frames_awaiting"].type == "Int32" and by_name["frames_awaiting"].causality == "output"
    with zipfile.ZipFile(both / "fmi3/ECU_3.fmu") as z:
        terminals = ET.fromstring(z.read(lsbus_fmu.TERMINALS_PATH))
    (can,) = terminals.find("Terminals")
    (config,) = can.findall("Terminal")
    assert (config.get("name"), config.get("terminalKind")) == \
        ("Configuration", "org.fmi-ls-bus.network-terminal.configuration")   # the standard's kind (D1)
    assert [(m.get("memberName"), m.get("variableName")) for m in config.findall("TerminalMemberVariable")] == \
        [("BusNotifications", "CAN.BusNotifications")]


def test_the_bus_fmu_has_a_terminal_per_vehicle_at_the_scenario_rates(exported):
    _, both, _ = exported
    sc = load_scenario("paper")
    md = fmpy.read_model_description(str(both / "fmi3/CAN.fmu"))
    by_name = {v.name: v for v in md.modelVariables}
    assert int(by_name["bitrate_bps"].start) == sc.bus.bitrate_bps
    assert int(by_name["data_bitrate_bps"].start) == sc.bus.data_bitrate_bps
    with zipfile.ZipFile(both / "fmi3/CAN.fmu") as z:
        terminals = ET.fromstring(z.read(lsbus_fmu.TERMINALS_PATH))
    # one per ECU, and the gateway's
    assert [t.get("name") for t in terminals.find("Terminals")] == [f"Node{k}" for k in range(1, N_VEHICLES + 2)]


# ---- BusNotifications: the ECU FMUs of the export on its bus FMU ----------------------------

def _slave(both, tmp, name, instance):
    path = both / "fmi3" / f"{name}.fmu"
    md = fmpy.read_model_description(str(path))
    unzipped = fmpy.extract(str(path), str(tmp / instance))
    s = FMU3Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName=instance)
    s.instantiate(eventModeUsed=True, logMessage=lambda *a: None)
    return s, {v.name: v.valueReference for v in md.modelVariables}


def _run(both, tmp, notifications, steps=8):
    """ECU_1..4 on Node1..4 of CAN.fmu (the master of tests/test_fmi3_bus.py). Returns per
    ECU [(t, frames_awaiting, confirms delivered at t)] after every event, and the ECUs'
    awaiting after each step."""
    from fmu_setm.scenario import initial_position, initial_velocity

    sc = load_scenario("paper")
    bus, bvr = _slave(both, tmp, "CAN", f"bus_{notifications}")
    bus.enterInitializationMode(startTime=0.0)
    bus.exitInitializationMode()
    ecus, evr = {}, None
    for k in range(1, N_VEHICLES + 1):
        e, evr = _slave(both, tmp, f"ECU_{k}", f"ecu{k}_{notifications}")
        e.enterInitializationMode(startTime=0.0)
        e.setBoolean([evr["CAN.BusNotifications"]], [notifications])   # vehicle: the FMU's own start
        e.exitInitializationMode()
        ecus[k] = e
    # every terminal's clock ticks when due, the gateway's (Node5, nothing on it here) too
    tx_clocks = [bvr[f"Node{k}.Tx_Clock"] for k in [*ecus, N_VEHICLES + 1]]
    n = len(tx_clocks)
    events = {k: [] for k in ecus}
    after_step = {k: [] for k in ecus}
    dt, t_end = sc.step_s, steps * sc.step_s
    t, next_comm, next_bus = 0.0, 0.0, None
    first = True
    while t < t_end - 1e-12:
        if not first:
            for e in ecus.values():
                e.enterEventMode()
            bus.enterEventMode()
        due = next_bus is not None and abs(next_bus - t) <= 1e-12
        if due:
            bus.setClock(tx_clocks, [True] * n)
        for k, e in ecus.items():
            if not first and e.getClock([evr["CAN.Tx_Clock"]])[0]:
                buffer = e.getBinary([evr["CAN.Tx_Data"]])[0]
                bus.setClock([bvr[f"Node{k}.Rx_Clock"]], [True])
                bus.setBinary([bvr[f"Node{k}.Rx_Data"]], [buffer])
        confirms = {k: 0 for k in ecus}
        if due:
            for k, e in ecus.items():
                buffer = bus.getBinary([bvr[f"Node{k}.Tx_Data"]])[0]
                if buffer:
                    confirms[k] = sum(isinstance(op, ls.Confirm) for op in ls.decode(buffer).operations)
                    e.setClock([evr["CAN.Rx_Clock"]], [True])
                    e.setBinary([evr["CAN.Rx_Data"]], [buffer])
        for e in ecus.values():
            e.updateDiscreteStates()
        bus.updateDiscreteStates()
        n_itv = (fmi3Float64 * n)(), (fmi3IntervalQualifier * n)()
        bus.getIntervalDecimal((fmi3ValueReference * n)(*tx_clocks), *n_itv)
        intervals, qualifiers = list(n_itv[0]), list(n_itv[1])
        if qualifiers[0] == INTERVAL_CHANGED:
            next_bus = t + intervals[0]
        elif qualifiers[0] == INTERVAL_NOT_YET_KNOWN:
            next_bus = None
        for k, e in ecus.items():
            events[k].append((t, e.getInt32([evr["frames_awaiting"]])[0], confirms[k]))
            e.enterStepMode()
        bus.enterStepMode()
        if first:
            for k, e in ecus.items():
                (x, y), (vx, vy) = initial_position(sc, k - 1), initial_velocity(sc, k - 1)
                e.setFloat64([evr[q] for q in ("x_m", "y_m", "vx_mps", "vy_mps")], [x, y, vx, vy])
            first = False
        if abs(t - next_comm) <= 1e-12:
            next_comm += dt
        t_next = min(next_comm, next_bus) if next_bus is not None else next_comm
        for k, e in ecus.items():
            e.doStep(t, t_next - t)
            after_step[k].append(e.getInt32([evr["frames_awaiting"]])[0])
        bus.doStep(t, t_next - t)
        t = t_next
    sent = {k: e.getInt32([evr["frames_sent"]])[0] for k, e in ecus.items()}
    for e in [*ecus.values(), bus]:
        e.terminate()
        e.freeInstance()
    return events, after_step, sent


def test_bus_notifications_confirm_clears_the_frames_awaiting(exported, tmp_path):
    _, both, _ = exported
    events, after_step, sent = _run(both, tmp_path, True)
    for k in events:
        assert sent[k] > 0
        assert max(after_step[k]) > 0, k      # a frame sent waits for the bus's answer
        confirmed = [(t, awaiting) for t, awaiting, confirms in events[k] if confirms]
        assert confirmed, f"no Confirm reached ECU_{k}"
        # every frame the ECU sent by then was answered: back to 0 when the Confirm arrives
        assert any(awaiting == 0 for _, awaiting in confirmed), (k, events[k])
        assert sum(c for _, _, c in events[k]) <= sent[k]


def test_without_bus_notifications_nothing_awaits(exported, tmp_path):
    _, both, _ = exported
    events, after_step, sent = _run(both, tmp_path, False)
    for k in events:
        assert sent[k] > 0
        assert [a for _, a, _ in events[k]] == [0] * len(events[k])
        assert after_step[k] == [0] * len(after_step[k])
        assert any(c for _, _, c in events[k])   # the bus confirms all the same; nothing waits for it


# ---- the CLI ----------------------------------------------------------------------------------

def cli(*args):
    return subprocess.run([sys.executable, "-m", "fmu_setm", *map(str, args)], capture_output=True,
                          text=True, timeout=300)


def test_cli_fmi3(tmp_path):
    out = tmp_path / "out"
    proc = cli("export", "paper", "--out", out, "--fmi", "3")
    assert proc.returncode == 0, proc.stderr
    for name in FMI3:
        assert (out / name).is_file(), name
        assert str(out / name) in proc.stdout
    # the ECUs, the gateway, the bus
    assert proc.stdout.count("(FMI 3.0, fmpy validate: no problems)") == N_VEHICLES + 2


@pytest.mark.parametrize("value", ["4", "x"])
def test_cli_bad_fmi_is_one_line_exit_2_and_writes_nothing(tmp_path, value):
    out = tmp_path / "out"
    proc = cli("export", "paper", "--out", out, "--fmi", value)
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    line = one_message(proc.stderr)
    assert "--fmi" in line and "2, 3" in line
    assert not out.exists()


def test_library_rejects_other_fmi_versions(tmp_path):
    from fmu_setm.errors import InputError

    with pytest.raises(InputError, match="fmi"):
        export("paper", tmp_path / "out", fmi=4)
    assert not (tmp_path / "out").exists()
