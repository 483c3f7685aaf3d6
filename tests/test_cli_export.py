"""export and cosim through the CLI: a short scenario end to end, and bad input."""

import subprocess
import sys
import zipfile

import can
import pytest

from fmu_setm.scenario import builtin_path
from fmu_setm.fmi.ssp import read_ssp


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
    assert f"short.ssp  (SSP: 9 components, {n_conn} connections)" in proc.stdout
    assert proc.stdout.count("(fmpy validate: no problems)") == 3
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
    assert frames > 20      # the default rule: 42 frames in 0.5 s
    proc = cli("cosim", d / "out" / "short.ssp", "--stop-time", "0.1", "--order", "jacobi", cwd=d)
    assert proc.returncode == 0, proc.stderr
    assert (d / "bus.log").is_file()   # the bus FMU's default log_path, in the working directory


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
    assert text in proc.stderr
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr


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
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and f"{bad}: {victim}" in lines[0], lines
    assert ("not a readable FMU" if damage == "corrupt" else "missing") in lines[0]
