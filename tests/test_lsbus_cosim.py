"""fmi.fmi3.cosim, the master for any FMI-LS-BUS system, and its wiring file (fmi.fmi3.wiring):
the export's FMI 3.0 system through its system.toml is the FMI 2.0 system frame for frame;
the same FMUs under other names and on other bus terminals run the same frames; two ECUs
coupled directly (no bus simulation) hear each other; the mime rule (a 1.x pre-release runs
with one warning, another major version or bus type is refused); bad input exits 2 with one
line, a foreign FMU's fmi3Error ends the run naming it and the call, its log removed.

Measured (paper, 0.5 s): the two candump logs the same 30-odd lines, every plant output the
same float; the renamed system the same frames; directly coupled ECU_1 and ECU_2 (their
plants only, no gateway) exchange 2 + 2 state frames in 1 s, ECU_2's estimate of vehicle 1
within 0.74 mm of AV1.x_m at the frame's time stamp (the frame's resolution is 1 mm)."""

import re
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None,
                                reason="gcc is needed to compile the FMI 3.0 shim")

pytest.importorskip("fmpy")

from fmu_setm import cli  # noqa: E402
from fmu_setm.can_bus.dbc import state_frame_id  # noqa: E402
from fmu_setm.errors import InputError  # noqa: E402
from fmu_setm.fmi.export import export  # noqa: E402
from fmu_setm.fmi.fmi2.master import simulate_system  # noqa: E402
from fmu_setm.fmi.fmi3.cosim import load_system, simulate_lsbus_system  # noqa: E402
from fmu_setm.fmi.fmi3.wiring import (Connection, FmuEntry, Network, check_mime, dumps_wiring,  # noqa: E402
                                      load_wiring)
from fmu_setm.scenario import load_scenario, neighbour_slots  # noqa: E402

from cli_text import messages, one_message  # noqa: E402

STOP_S = 0.5
PLANTS = [f"AV{i}" for i in range(1, 5)]
CAN_MIME = 'application/org.fmi-standard.fmi-ls-bus.can; version="{}"'


@pytest.fixture(scope="module")
def exp(tmp_path_factory):
    out = tmp_path_factory.mktemp("lsbus_cosim")
    res = export("paper", out / "exp", fmi=3, cross_check=False)
    return dict(out=out, ssp=res.ssp, fmi3=out / "exp" / "fmi3")


@pytest.fixture(scope="module")
def runs(exp):
    out = exp["out"]
    r2 = simulate_system(exp["ssp"], stop_time_s=STOP_S, parameters={"CAN.log_path": str(out / "fmi2.log")})
    r3 = simulate_lsbus_system(exp["fmi3"] / "system.toml", STOP_S, log_path=out / "fmi3.log")
    return dict(r2=r2, r3=r3, log2=out / "fmi2.log", log3=out / "fmi3.log")


def _write(folder: Path, wiring, name="system.toml") -> Path:
    path = folder / name
    path.write_text(dumps_wiring(wiring), encoding="utf-8")
    return path


def test_the_export_through_its_wiring_file_is_the_fmi2_system(runs):
    lines2 = runs["log2"].read_text().splitlines()
    lines3 = runs["log3"].read_text().splitlines()
    assert len(lines3) == len(lines2) > 20
    assert lines3 == lines2
    r2, r3 = runs["r2"], runs["r3"]
    assert np.allclose(r3["t_s"], r2.t_s)
    for p in PLANTS:
        for name in ("x_m", "y_m", "vx_mps", "vy_mps", "force_x_n", "force_y_n"):
            assert np.array_equal(r3[f"{p}.{name}"], r2[f"{p}.{name}"]), (p, name)
    # the gateway FMU's accepted forces are those of the gateway inside the FMI 2.0 bus FMU
    for k in range(1, 5):
        for axis in ("x", "y"):
            name = f"ActuatorCmd_{k}_force_{axis}_n"
            assert np.array_equal(r3[f"Gateway.{name}"], r2[f"CAN.{name}"]), name
    assert np.abs(r3["Gateway.ActuatorCmd_2_force_x_n"]).max() > 0
    # every output of every FMU is recorded, the ECUs' diagnostics too
    assert r3["ECU_2.frames_received"][-1] > 0 and "Gateway.AV4_safe_state" in r3 and "CAN.frames_delivered" in r3
    assert len(r3["frames"]) == len(lines3) and r3["warnings"] == []


def test_wiring_file_round_trips(exp):
    w = load_wiring(exp["fmi3"] / "system.toml")
    assert load_wiring(_write(exp["out"], w, "again.toml")).fmus.keys() == w.fmus.keys()
    again = load_wiring(exp["out"] / "again.toml")
    assert (again.step_s, again.stop_time_s, again.connections, again.networks) == \
        (w.step_s, w.stop_time_s, w.connections, w.networks)
    assert again.fmus["AV2"].parameters == w.fmus["AV2"].parameters


def test_any_names_and_any_bus_terminals(exp, runs, tmp_path):
    """Every FMU and component renamed, the ECUs on other terminals of the bus: the same
    frames at the same times, the same plant trajectories."""
    src = load_wiring(exp["fmi3"] / "system.toml")
    names = {"CAN": "Medium", "Gateway": "Actuators", **{f"ECU_{k}": f"Controller{chr(64 + k)}" for k in range(1, 5)},
             **{f"AV{k}": f"Car{k}" for k in range(1, 5)}}
    folder = tmp_path / "renamed"
    folder.mkdir()
    fmus = {}
    for name, e in src.fmus.items():
        new = names[name]
        target = folder / (f"{new}.fmu" if e.path.name != "FmuSetmVehiclePlant.fmu" else "plant.fmu")
        if not target.exists():
            shutil.copy(exp["fmi3"] / e.path, target)
        fmus[new] = FmuEntry(new, Path(target.name), e.parameters)
    connections = [Connection(names[c.from_fmu], c.from_var, names[c.to_fmu], c.to_var) for c in src.connections]
    shuffle = {"Node1": "Node3", "Node3": "Node5", "Node5": "Node1"}   # ECU_1 -> 3, ECU_3 -> 5, gateway -> 1
    networks = [Network(tuple((names[f], shuffle.get(t, t) if f == "CAN" else t) for f, t in n.terminals))
                for n in src.networks]
    w = type(src)(src.step_s, fmus, connections, networks, src.stop_time_s)
    r = simulate_lsbus_system(_write(folder, w), STOP_S)
    assert r["frames"] == runs["r3"]["frames"]
    assert np.array_equal(r["Car3.x_m"], runs["r3"]["AV3.x_m"])
    assert np.array_equal(r["ControllerB.frames_sent"], runs["r3"]["ECU_2.frames_sent"])


@pytest.fixture(scope="module")
def direct(exp):
    """ECU_1 and ECU_2 coupled directly (their terminals on one wire, no bus simulation),
    with their plants; no gateway (the plants get no force)."""
    w = load_wiring(exp["fmi3"] / "system.toml")
    keep = {"AV1", "AV2", "ECU_1", "ECU_2"}
    w.fmus = {k: v for k, v in w.fmus.items() if k in keep}
    w.connections = [c for c in w.connections if c.from_fmu in keep and c.to_fmu in keep]
    w.networks = [Network((("ECU_1", "CAN"), ("ECU_2", "CAN")))]
    return simulate_lsbus_system(_write(exp["fmi3"], w, "direct.toml"), 1.0)


def test_two_ecus_coupled_directly_exchange_state_frames(direct):
    r = direct
    ids = [fid for _, fid, _ in r["frames"]]
    assert ids.count(state_frame_id(1)) >= 2 and ids.count(state_frame_id(2)) >= 2
    assert "CAN.frames_delivered" not in r
    sc = load_scenario("paper")
    k = neighbour_slots(sc, 1).index(0) + 1       # ECU_2's slot of vehicle 1
    t_est, x_est = r[f"ECU_2.estimate{k}_time_s"], r[f"ECU_2.estimate{k}_x_m"]
    sent = [t for t, fid, _ in r["frames"] if fid == state_frame_id(1)]
    assert t_est[-1] == pytest.approx(sent[-1], abs=1e-9)   # its last estimate is the last frame's
    for t in sorted(set(t_est[t_est > 0])):
        first = int(np.argmax(t_est == t))
        assert r["t_s"][first] > t            # it reads the frame at its next sample
        at = int(round(t / sc.step_s))
        assert abs(x_est[first] - r["AV1.x_m"][at]) < 1e-3   # the frame's 1 mm resolution
    # every frame ECU_1 sent reached ECU_2 (no Confirm: no bus simulation)
    assert r["ECU_2.frames_received"][-1] == r["ECU_1.frames_sent"][-1] > 0


# ---- the mime type ------------------------------------------------------------------------

@pytest.mark.parametrize("mime,beta", [
    (CAN_MIME.format("1.0.0"), None),
    ("application/org.fmi-standard.fmi-ls-bus.can;version=1.0.0", None),
    (CAN_MIME.format("1.2.0"), None),
    (CAN_MIME.format("1.0.0-beta.1"), "1.0.0-beta.1"),
    (CAN_MIME.format("1.1.0-rc.2+build.5"), "1.1.0-rc.2+build.5"),
    (CAN_MIME.format("1.0.1+build.5"), None),
])
def test_mime_versions_that_run(mime, beta):
    assert check_mime("X", "CAN.Tx_Data", mime) == beta


@pytest.mark.parametrize("mime,why", [
    (CAN_MIME.format("2.0.0"), "not 1.x"),
    (CAN_MIME.format("0.9.0"), "not 1.x"),
    (CAN_MIME.format("1.0"), "no readable version"),
    ('application/org.fmi-standard.fmi-ls-bus.lin; version="1.0.0"', "not the FMI-LS-BUS CAN type"),
    ("application/org.fmi-standard.fmi-ls-bus.can", "no readable version"),
    (CAN_MIME.format("one"), "no readable version"),
    ("application/octet-stream", "not the FMI-LS-BUS CAN type"),
])
def test_mime_versions_refused(mime, why):
    with pytest.raises(InputError, match=why):
        check_mime("X", "CAN.Tx_Data", mime)


def _patched(src: Path, dest: Path, member: str, edit) -> Path:
    with zipfile.ZipFile(src) as z:
        items = {i.filename: z.read(i.filename) for i in z.infolist()}
    items[member] = edit(items[member].decode()).encode()
    with zipfile.ZipFile(dest, "w") as z:
        for name, data in items.items():
            z.writestr(name, data)
    return dest


def _system_copy(exp, tmp_path) -> Path:
    folder = tmp_path / "fmi3"
    shutil.copytree(exp["fmi3"], folder, ignore=shutil.ignore_patterns("*.log", "direct.toml"))
    return folder


def _mime(version):
    return lambda md: md.replace("version=&quot;1.0.0&quot;", f"version=&quot;{version}&quot;")


def _cosim(capsys, *args):
    code = cli.main(["cosim", *map(str, args)])
    return code, capsys.readouterr()


def test_a_beta_mime_version_runs_with_one_warning(exp, tmp_path, capsys):
    folder = _system_copy(exp, tmp_path)
    ecu = folder / "ECU_2.fmu"
    _patched(exp["fmi3"] / "ECU_2.fmu", ecu, "modelDescription.xml", _mime("1.0.0-beta.1"))
    assert 'version="1.0.0-beta.1"' in check_text(ecu)
    code, cap = _cosim(capsys, folder / "system.toml", "--stop-time", "0.05", "--log", tmp_path / "b.log")
    assert code == 0, cap.err
    warned = messages(cap.err)
    assert len(warned) == 1 and warned[0].startswith("fmu-setm: warning: ECU_2: ") and "1.0.0-beta.1" in warned[0]
    assert "50 steps to t = 0.05 s" in cap.out


def check_text(fmu):
    import xml.etree.ElementTree as ET
    with zipfile.ZipFile(fmu) as z:
        md = ET.fromstring(z.read("modelDescription.xml"))
    return " ".join(v.get("mimeType") for v in md.iter("Binary"))


# ---- bad input: exit 2, one line -----------------------------------------------------------

def _edited_wiring(exp, tmp_path, edit) -> Path:
    folder = _system_copy(exp, tmp_path)
    path = folder / "system.toml"
    text = path.read_text()
    path.write_text(edit(text))
    return path


@pytest.mark.parametrize("edit,expected", [
    (lambda t: t.replace('from = "AV1.x_m"', 'from = "Nobody.x_m"', 1),
     r"no FMU named 'Nobody'; the wiring file has AV1, AV2, AV3, AV4, ECU_1"),
    (lambda t: t.replace('from = "AV1.x_m"', 'from = "AV1.altitude_m"', 1),
     r"AV1 has no output 'altitude_m'; its outputs: .*x_m"),
    (lambda t: t.replace('to = "ECU_1.x_m"', 'to = "ECU_1.x_mm"', 1),
     r"ECU_1 has no input 'x_mm'; its inputs: .*x_m"),
    (lambda t: t.replace('"ECU_3.CAN"', '"ECU_3.LIN"'), r"ECU_3 has no terminal 'LIN'; its terminals: CAN"),
    (lambda t: t.replace('[fmus.Gateway]\npath = "Gateway.fmu"',
                         '[fmus.Gateway]\npath = "Gateway.fmu"\nparameters = { bitrate_bps = 250000 }'),
     r"networks\[5\]: Gateway.bitrate_bps = 250000 and CAN.bitrate_bps = 500000 on one wire"),
    (lambda t: t.replace('parameters = { vehicle = 2 }', 'parameters = { vehicel = 2 }'),
     r"ECU_2 has no parameter 'vehicel'; its parameters: .*vehicle"),
    (lambda t: t.replace('step_s = 0.001', 'step_s = -1'), r"step_s: must be a number of seconds > 0"),
    (lambda t: t.replace('"Gateway.CAN", "CAN.Node5"', '"ECU_1.CAN", "CAN.Node5"'),
     r"networks\[5\]: ECU_1.CAN is already on networks\[1\]"),
    (lambda t: t.replace('[fmus.CAN]', '[fmus.CAN2]\npath = "CAN.fmu"\n\n[fmus.CAN]').replace(
        '"Gateway.CAN", "CAN.Node5"', '"CAN2.Node1", "CAN.Node5"'),
     r"CAN2.Node1, CAN.Node5: a wire with a bus simulation joins one of its terminals and one node terminal"),
    (lambda t: t.replace('to = "ECU_2.y_m"', 'to = "ECU_2.x_m"', 1), r"ECU_2.x_m is already driven by AV2.x_m"),
])
def test_bad_wiring_is_one_line_exit_2(exp, tmp_path, capsys, edit, expected):
    path = _edited_wiring(exp, tmp_path, edit)
    assert path.read_text() != (exp["fmi3"] / "system.toml").read_text()
    code, cap = _cosim(capsys, path, "--stop-time", "0.01", "--log", tmp_path / "x.log")
    assert code == 2, cap.err
    line = one_message(cap.err)
    assert line.startswith("fmu-setm: error: ") and re.search(expected, line), line
    assert not (tmp_path / "x.log").exists()


def test_a_terminal_that_is_not_lsbus_is_one_line_exit_2(exp, tmp_path, capsys):
    """A foreign FMU whose terminal is of another kind (not an FMI-LS-BUS network terminal)."""
    folder = _system_copy(exp, tmp_path)
    from fmu_setm.fmi.fmi3.wiring import TERMINALS_PATH
    _patched(exp["fmi3"] / "ECU_3.fmu", folder / "ECU_3.fmu", TERMINALS_PATH,
             lambda x: x.replace('terminalKind="org.fmi-ls-bus.network-terminal"',
                                 'terminalKind="org.example.ethernet-port"', 1))
    code, cap = _cosim(capsys, folder / "system.toml", "--stop-time", "0.01")
    assert code == 2, cap.err
    line = one_message(cap.err)
    assert "ECU_3.CAN: not an FMI-LS-BUS network terminal (terminalKind 'org.example.ethernet-port'" in line, line


def test_another_major_mime_version_is_refused(exp, tmp_path, capsys):
    folder = _system_copy(exp, tmp_path)
    _patched(exp["fmi3"] / "CAN.fmu", folder / "CAN.fmu", "modelDescription.xml", _mime("2.0.0"))
    code, cap = _cosim(capsys, folder / "system.toml", "--stop-time", "0.01")
    assert code == 2, cap.err
    assert "CAN.Node1.Tx_Data: FMI-LS-BUS CAN version 2.0.0 is not 1.x" in one_message(cap.err)


_BROKEN = '''
from fmu_setm.fmi.fmi3.slave import Fmi3Error, Fmi3Slave, Variable


class Model(Fmi3Slave):
    VARIABLES = (Variable("time", 0, "Float64", causality="independent"),
                 Variable("y", 1, "Float64", causality="output", variability="discrete"))

    def do_step(self, t, h):
        if t + h > 0.0205:
            raise Fmi3Error("the model gave up")
        self.values[1] = t + h
        return False, False, False, t + h
'''


def test_a_foreign_fmu_returning_fmi3_error_ends_the_run_naming_it_and_the_call(exp, tmp_path, capsys):
    """A plant FMU of another origin fails at 0.021 s: exit 1, one line with its name, the
    call and the time; the candump log written up to then is removed."""
    from fmu_setm.fmi.fmi3.build import build_fmu3
    folder = _system_copy(exp, tmp_path)
    (tmp_path / "broken.py").write_text(_BROKEN)
    build_fmu3(tmp_path / "broken.py", folder / "Broken.fmu", model_name="Broken",
               instantiation_token="{9a3b1c52-0000-4000-8000-000000000001}")
    w = load_wiring(folder / "system.toml")
    w.fmus["Quitter"] = FmuEntry("Quitter", Path("Broken.fmu"))
    path = _write(folder, w, "broken.toml")
    log = tmp_path / "broken.log"
    code, cap = _cosim(capsys, path, "--stop-time", "0.1", "--log", log)
    assert code == 1, cap.err
    line = one_message(cap.err)
    assert line.startswith("fmu-setm: error: Quitter at t = 0.02 s: fmi3DoStep failed with status 3 (error)"), line
    assert "the model gave up" in line
    assert not log.exists()
    # the same system without it runs, and writes its log
    code, cap = _cosim(capsys, folder / "system.toml", "--stop-time", "0.03", "--log", log)
    assert code == 0 and log.exists()


def test_load_system_sorts_plants_from_network_fmus(exp):
    s = load_system(exp["fmi3"])
    assert s.plants == PLANTS
    assert s.network_fmus == ["ECU_1", "ECU_2", "ECU_3", "ECU_4", "Gateway", "CAN"]
    (bus_side,) = [e for e in s.endpoints["CAN"] if e.terminal == "Node5"]
    assert [p.fmu for p in bus_side.peers] == ["Gateway"] and bus_side.countdown
    assert all(not e.countdown and e.to_bus for e in s.endpoints["ECU_1"])


# ---- a node that returns early -------------------------------------------------------------

_EARLY = '''
from fmu_setm.can_bus import lsbus_can as ls
from fmu_setm.fmi.fmi3.slave import Fmi3Slave, Variable
from fmu_setm.fmi.lsbus.terminal import terminal_variables

PERIOD_S, OFFSET_S = 0.01, 0.0004


class Model(Fmi3Slave):
    """Sends frame 0x123 (its count) at m PERIOD_S + OFFSET_S, returning early there."""
    VARIABLES = ((Variable("time", 0, "Float64", causality="independent"),) + terminal_variables(1)
                 + (Variable("sent", 5, "Int32", causality="output"),))
    MIGHT_RETURN_EARLY = True

    def exit_initialization_mode(self):
        self.m = 0
        self.values[3] = ls.encode(ls.BaudRateConfiguration(ls.CONFIG_CAN_BAUDRATE, 500000))
        self.activate_clock(4)

    def do_step(self, t, h):
        due = self.m * PERIOD_S + OFFSET_S
        if t < due < t + h - 1e-12 and self.early_return_allowed:
            self.values[3] = ls.encode(ls.CanTransmit(0x123, False, False, self.m.to_bytes(2, "little")))
            self.activate_clock(4)
            self.m += 1
            self.values[5] = self.m
            return True, False, True, due
        return False, False, False, t + h

    def enter_step_mode(self):
        self.values[3] = b""
'''


def test_a_node_returning_early_sends_at_its_early_instant_with_one_warning(exp, tmp_path):
    """A foreign node that returns early to send (FMI-LS-BUS forbids it): its frames go on
    the bus at the early instant (0.4 ms after each 10 ms), the bus delivers each at its
    end of frame at 500 kbit/s, the gateway takes all ten, one warning says so."""
    from fmu_setm.can_bus.timing import frame_duration_s
    from fmu_setm.fmi.fmi3.build import build_fmu3
    from fmu_setm.fmi.lsbus.bus import build_bus_fmu3
    from fmu_setm.fmi.lsbus.terminal import MANIFEST_PATH, TERMINALS_PATH, ls_manifest_xml, terminals_and_icons_xml

    (tmp_path / "early.py").write_text(_EARLY)
    build_fmu3(tmp_path / "early.py", tmp_path / "Early.fmu", model_name="Early",
               instantiation_token="{9a3b1c52-0000-4000-8000-000000000002}",
               extra_files={TERMINALS_PATH: terminals_and_icons_xml(), MANIFEST_PATH: ls_manifest_xml()})
    build_bus_fmu3(tmp_path, 2, model_name="Wire")
    shutil.copy(exp["fmi3"] / "Gateway.fmu", tmp_path / "Gateway.fmu")
    (tmp_path / "early.toml").write_text(
        'step_s = 0.001\nstop_time_s = 0.1\n'
        '[fmus.Early]\npath = "Early.fmu"\n[fmus.Wire]\npath = "Wire.fmu"\n[fmus.Gateway]\npath = "Gateway.fmu"\n'
        '[[networks]]\nterminals = ["Early.CAN", "Wire.Node1"]\n'
        '[[networks]]\nterminals = ["Wire.Node2", "Gateway.CAN"]\n')
    r = simulate_lsbus_system(tmp_path / "early.toml")
    times = [t for t, fid, _ in r["frames"] if fid == 0x123]
    assert [int.from_bytes(d, "little") for _, fid, d in r["frames"] if fid == 0x123] == list(range(10))
    for m, t in enumerate(times):
        # delivered at its end of frame: its bits less the 3-bit interframe space
        eof_s = frame_duration_s(0x123, m.to_bytes(2, "little"), bitrate_bps=500_000) - 3 / 500_000
        assert t == pytest.approx(m * 0.01 + 0.0004 + eof_s, abs=1e-9), m
    assert r["Gateway.frames_received"][-1] == 10
    (warned,) = r["warnings"]
    assert warned.startswith("Early: its Tx clock CAN.Tx_Clock ticked at an early return (t = 0.0004 s)")


# ---- the SSP -------------------------------------------------------------------------------

def test_the_exports_ssp_is_its_system(exp, runs):
    """DIR/fmi3/paper.ssp (networks as Binary connections): the same system, the same
    frames; the FMI 2.0 system's .ssp stays the FMI 2.0 master's."""
    from fmu_setm.fmi.fmi3.cosim import is_fmi3_ssp
    ssp = exp["fmi3"] / "paper.ssp"
    assert is_fmi3_ssp(ssp) and not is_fmi3_ssp(exp["ssp"])
    s, w = load_system(ssp), load_wiring(exp["fmi3"] / "system.toml")
    assert (s.wiring.networks, s.wiring.connections, s.wiring.step_s) == (w.networks, w.connections, w.step_s)
    assert {k: e.parameters for k, e in s.wiring.fmus.items()} == {k: e.parameters for k, e in w.fmus.items()}
    r = simulate_lsbus_system(s, STOP_S)
    assert r["frames"] == runs["r3"]["frames"] and np.array_equal(r["AV2.y_m"], runs["r3"]["AV2.y_m"])


def test_a_directly_coupled_system_as_ssp(exp, tmp_path):
    """Three nodes on one wire, no bus simulation: every pair's Binary connections in the
    .ssp, one network again when read back."""
    from fmu_setm.fmi.fmi3.cosim import write_lsbus_ssp
    w = load_wiring(exp["fmi3"] / "system.toml")
    w.fmus = {k: v for k, v in w.fmus.items() if k in ("AV1", "ECU_1", "ECU_2", "ECU_3")}
    w.connections = [c for c in w.connections if c.from_fmu == "AV1" and c.to_fmu == "ECU_1"]
    w.networks = [Network((("ECU_1", "CAN"), ("ECU_2", "CAN"), ("ECU_3", "CAN")))]
    system = load_system(_write(exp["fmi3"], w, "three.toml"))
    ssp = write_lsbus_ssp(system, tmp_path / "three.ssp")
    with zipfile.ZipFile(ssp) as z:
        ssd = z.read("SystemStructure.ssd").decode()
    assert ssd.count('endConnector="CAN.Rx_Data"') == 6      # 3 x 2 directions
    again = load_system(ssp)
    assert again.wiring.networks == system.wiring.networks and again.wiring.connections == system.wiring.connections
    assert again.network_fmus == ["ECU_1", "ECU_2", "ECU_3"] and again.plants == ["AV1"]
