"""export and cosim through the CLI: a short scenario end to end, and bad input."""

import re
import subprocess
import sys
import zipfile

import can
import pytest

from fmu_setm.scenario import builtin_path
from fmu_setm.fmi.ssp import read_ssp

from cli_text import assert_fits, messages, one_message


def cli(*args, cwd=None, timeout=300):
    return subprocess.run([sys.executable, "-m", "fmu_setm", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, cwd=cwd)


@pytest.fixture(scope="module")
def short_export(tmp_path_factory):
    d = tmp_path_factory.mktemp("short")
    toml = d / "short.toml"
    toml.write_text(builtin_path("paper").read_text().replace("duration_s = 50.0", "duration_s = 0.5")
                    .replace('name = "paper"', 'name = "short"'))
    proc = cli("export", toml, "--out", d / "out")
    assert proc.returncode == 0, proc.stderr
    return d, proc


def test_export_writes_the_system_and_says_what(short_export):
    d, proc = short_export
    out = d / "out"
    for name in ("short.ssp", "OspSystemStructure.xml", "FmuSetmVehiclePlant.fmu", "FmuSetmEcu.fmu",
                 "FmuSetmCanBus.fmu", "FmuSetmEcu_in.csv", "FmuSetmEcu_ref.csv", "FmuSetmEcu_ref.opt",
                 "FmuSetmCanBus_ref.csv", "FmuSetmVehiclePlant_ref.csv"):
        assert (out / name).is_file(), name
    # the count the command prints is the system's own: 4 plants, 4 ECUs, the bus
    from fmu_setm.fmi.system import system_structure
    from fmu_setm.scenario import load_scenario
    n_conn = len(system_structure(load_scenario(str(d / "short.toml"))).connections)
    assert n_conn > 84        # beside the frames: the plants' outputs for the safe state and the radars
    # the path and its note on one line, or the note below a long path
    assert re.search(rf"short\.ssp(  |\n  )\(SSP: 9 components, {n_conn} connections\)", proc.stdout), proc.stdout
    assert proc.stdout.count("(fmpy validate: no problems)") == 3
    assert_fits(proc.stdout, proc.stderr)
    # nothing half-written is left beside the results
    assert not [p for p in out.iterdir() if p.name.endswith(".partial") or p.name.startswith("fmu_setm_export_")]
    system = read_ssp(out / "short.ssp")
    assert system.stop_s == 0.5 and system.step_s == 0.001
    with zipfile.ZipFile(out / "short.ssp") as z:
        assert sorted(z.namelist()) == ["SystemStructure.ssd", "resources/FmuSetmCanBus.fmu",
                                        "resources/FmuSetmEcu.fmu", "resources/FmuSetmVehiclePlant.fmu"]


def test_cosim_runs_the_export_and_logs_the_bus(short_export):
    d, _ = short_export
    log = d / "cosim.log"
    proc = cli("cosim", d / "out" / "short.ssp", "--log", log)
    assert proc.returncode == 0, proc.stderr
    assert "500 steps to t = 0.5 s (gauss-seidel)" in proc.stdout
    frames = sum(1 for _ in can.LogReader(str(log)))
    assert f"frames on the bus: {frames};" in proc.stdout
    assert_fits(proc.stdout, proc.stderr)
    assert frames > 20      # the default rule: 42 frames in 0.5 s
    proc = cli("cosim", d / "out" / "short.ssp", "--stop-time", "0.1", "--order", "jacobi", cwd=d)
    assert proc.returncode == 0, proc.stderr
    # without --log: beside the system, nothing in the working directory (issue 24, item 8)
    assert (d / "out" / "bus.log").is_file() and (d / "out" / "bus.security.json").is_file()
    assert not (d / "bus.log").exists() and not (d / "bus.security.json").exists()


@pytest.mark.parametrize("args, text", [
    (("export", "nosuch", "--out", "{d}/x"), "no such scenario file"),
    (("export", "paper", "--out", "{d}/afile"), "is a file; give a folder"),
    (("cosim", "{d}/missing.ssp"), "no such file"),
    (("cosim", "{d}/afile"), "not a readable SSP"),
    (("cosim", "{d}/out/short.ssp", "--stop-time", "0"), "--stop-time"),
    (("cosim", "{d}/out/short.ssp", "--log", "{d}/no/such/dir/bus.log"), "--log: cannot write"),
])
def test_bad_input_is_one_line_and_exit_2(short_export, args, text):
    d, _ = short_export
    (d / "afile").write_text("not a zip")
    proc = cli(*(a.format(d=d) for a in args))
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert text in one_message(proc.stderr)


@pytest.mark.parametrize("damage", ["corrupt", "missing"])
def test_cosim_of_an_ssp_with_a_damaged_fmu_exits_2_naming_it(exported, tmp_path, damage):
    """An .ssp whose bus FMU is no zip, or lacks its ECU FMU: exit 2, one line naming the
    resource inside the SSP (it was exit 1, "internal error: BadZipFile / FileNotFoundError")."""
    bad = tmp_path / f"{damage}.ssp"
    victim = "resources/FmuSetmCanBus.fmu" if damage == "corrupt" else "resources/FmuSetmEcu.fmu"
    with zipfile.ZipFile(exported.ssp) as z, zipfile.ZipFile(bad, "w") as w:
        names = [i.filename for i in z.infolist()]
        assert victim in names
        for info in z.infolist():
            if info.filename == victim:
                if damage == "corrupt":
                    w.writestr(info, b"not a zip")
                continue
            w.writestr(info, z.read(info.filename))
    proc = subprocess.run([sys.executable, "-m", "fmu_setm", "cosim", str(bad), "--stop-time", "0.01"],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = messages(proc.stderr)
    assert len(lines) == 1 and f"{bad}: {victim}" in lines[0], lines
    assert ("not a readable FMU" if damage == "corrupt" else "missing") in lines[0]


def test_the_exported_system_writes_no_file_where_nobody_asked(short_export, tmp_path):
    """Issue 24, item 8: the library's master on the system, from a working directory of
    its own: no bus.log, no bus.security.json there (the bus FMU's log_path is empty and
    the SSD sets none); FMU_SETM_BUS_LOG, for masters that cannot set Strings, names one."""
    import os
    d, _ = short_export
    ssp = d / "out" / "short.ssp"
    code = ("import sys; from fmu_setm.fmi.fmi2.master import simulate_system; "
            "r = simulate_system(sys.argv[1], stop_time_s=0.05); print(int(r['CAN.frames_delivered'][-1]))")
    here = tmp_path / "cwd"
    here.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "FMU_SETM_BUS_LOG"}
    proc = subprocess.run([sys.executable, "-c", code, str(ssp)], cwd=here, env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert int(proc.stdout.split()[-1]) > 0 and list(here.iterdir()) == []
    log = tmp_path / "named" / "bus.log"
    log.parent.mkdir()
    proc = subprocess.run([sys.executable, "-c", code, str(ssp)], cwd=here, capture_output=True, text=True,
                          timeout=300, env=dict(env, FMU_SETM_BUS_LOG=str(log)))
    assert proc.returncode == 0, proc.stderr
    assert list(here.iterdir()) == []
    assert sum(1 for _ in can.LogReader(str(log))) == int(proc.stdout.split()[-1])
    assert log.with_suffix(".security.json").is_file()
