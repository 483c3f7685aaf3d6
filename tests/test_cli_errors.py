"""The CLI's error family: one line, the flag the user can fix, the class's exit status;
--debug for the chain; Ctrl-C 130; no temp folder left behind on any path."""

import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import fmu_setm
from fmu_setm import api, cli
from fmu_setm.errors import ExportError, InputError, SimulationError

from cli_text import messages, one_message

PACKAGE = Path(fmu_setm.__file__).parent


def run_cli(*args, env=None, timeout=300, **kw):
    return subprocess.run([sys.executable, "-m", "fmu_setm", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, env=env, **kw)


def one_line(err: str) -> str:
    """The one message on stderr, its wrapping at 100 columns undone."""
    return one_message(err)


@pytest.fixture(scope="module")
def paper_toml():
    """`fmu-setm scenario show paper`: the starting point of a user's own scenario."""
    proc = run_cli("scenario", "show", "paper", timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "\nduration_s = 50.0\n" in proc.stdout
    return proc.stdout


def scenario_file(folder: Path, text: str, duration_s: float, name: str = "short") -> Path:
    f = folder / f"{name}.toml"
    f.write_text(text.replace("\nduration_s = 50.0\n", f"\nduration_s = {duration_s}\n")
                 .replace('name = "paper"', f'name = "{name}"'))
    return f


# ---- in process, through fmu_setm.cli.main ---------------------------------------------

def test_input_error_names_the_flag_and_exits_2(paper_toml, tmp_path, capsys):
    toml = scenario_file(tmp_path, paper_toml, 0.3)
    assert cli.main(["compare", str(toml), "--out", str(tmp_path / "c"), "--modes", "sometimes"]) == 2
    assert one_line(capsys.readouterr().err).startswith("fmu-setm: error: --modes: unknown rule 'sometimes'")
    assert cli.main(["run", str(toml), "--bitrate", "7", "--out", str(tmp_path / "r")]) == 2
    assert one_line(capsys.readouterr().err).startswith("fmu-setm: error: --bitrate: ")
    assert cli.main(["run", str(toml), "--trace-every", "0", "--out", str(tmp_path / "r")]) == 2
    assert one_line(capsys.readouterr().err).startswith("fmu-setm: error: --trace-every: must be > 0 s")
    assert cli.main(["ecu", str(toml), "--vehicle", "9", "--bus", "virtual:x"]) == 2
    assert one_line(capsys.readouterr().err).startswith("fmu-setm: error: --vehicle: ")
    assert cli.main(["rig", str(toml), "--bus", "virtual:x", "--sensor-bus", "vcan1"]) == 2
    assert one_line(capsys.readouterr().err).startswith("fmu-setm: error: --sensor-bus: bad bus spec")


def test_a_scenario_key_stays_a_scenario_key(paper_toml, tmp_path, capsys):
    toml = scenario_file(tmp_path, paper_toml.replace("bitrate_bps = 500000", "bitrate_bps = 7"), 0.3)
    assert "bitrate_bps = 7" in toml.read_text()
    assert cli.main(["scenario", "check", str(toml)]) == 2
    line = one_line(capsys.readouterr().err)
    assert line.startswith("fmu-setm: error: bus.bitrate_bps: ") and "--bitrate" not in line
    # a key maps to a flag only where the subcommand typed has that flag
    assert cli.flag_for("out_dir", {"--out"}) == "--out"
    assert cli.flag_for("bus", {"--out", "--order"}) == "bus"


def test_every_flag_of_the_table_is_a_flag_of_some_subcommand():
    parser = cli.build_parser()
    flags = set()
    for sub in cli._subparsers(parser).values():
        for action in sub._actions:
            flags.update(action.option_strings)
    assert set(cli.FLAG_OF_KEY.values()) <= flags


@pytest.mark.parametrize("error, code, line", [
    (SimulationError("plant", "non-finite plant output at t=0.100 s"), 1,
     "fmu-setm: error: plant: non-finite plant output at t=0.100 s"),
    (InputError("out_dir", "results is not writable; choose a writable folder"), 2,
     "fmu-setm: error: --out: results is not writable; choose a writable folder"),
    (RuntimeError("something\nbroke"), 1,
     "fmu-setm: error: internal error: RuntimeError: something broke; rerun with --debug for the traceback"),
    (ZeroDivisionError(), 1,
     "fmu-setm: error: internal error: ZeroDivisionError; rerun with --debug for the traceback"),
])
def test_the_family_in_process(monkeypatch, capsys, tmp_path, error, code, line):
    def fail(*args, **kwargs):
        raise error
    monkeypatch.setattr(api, "run", fail)
    assert cli.main(["run", "--out", str(tmp_path)]) == code
    err = capsys.readouterr().err
    assert one_line(err) == line
    # --debug, before or after the subcommand: the chain instead of the line
    for argv in (["--debug", "run", "--out", str(tmp_path)], ["run", "--out", str(tmp_path), "--debug"]):
        assert cli.main(argv) == code
        err = capsys.readouterr().err
        assert "Traceback (most recent call last)" in err and "in fail" in err


def test_export_error_exits_1(monkeypatch, capsys, tmp_path):
    def fail(*args, **kwargs):
        raise ExportError("FmuSetmEcu.fmu", "the built FMU does not validate: no binaries")
    import fmu_setm.fmi.export
    monkeypatch.setattr(fmu_setm.fmi.export, "export", fail)   # what `fmu-setm export` calls
    assert cli.main(["export", "paper", "--out", str(tmp_path)]) == 1
    assert one_line(capsys.readouterr().err) == \
        "fmu-setm: error: FmuSetmEcu.fmu: the built FMU does not validate: no binaries"


def test_ctrl_c_is_130_and_one_line(monkeypatch, capsys, tmp_path):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt
    monkeypatch.setattr(api, "run", interrupted)
    assert cli.main(["run", "--out", str(tmp_path)]) == 130
    assert one_line(capsys.readouterr().err) == cli.INTERRUPTED


def test_ctrl_c_that_an_fmu_turned_into_an_error_is_still_130(monkeypatch, capsys, tmp_path):
    """The FMI binding runs the plant FMU's Python code under C: a Ctrl-C that lands
    there comes back as a refused FMI call."""
    def refused_by_the_fmu(*args, **kwargs):
        try:
            signal.raise_signal(signal.SIGINT)
            time.sleep(5)
        except KeyboardInterrupt:
            raise SimulationError("AV1 at t = 2.878 s", "fmi2DoStep refused: no message") from None
        raise AssertionError("no KeyboardInterrupt")
    monkeypatch.setattr(api, "run", refused_by_the_fmu)
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        assert cli.main(["run", "--out", str(tmp_path)]) == 130
    finally:
        signal.signal(signal.SIGINT, before)
    assert one_line(capsys.readouterr().err) == cli.INTERRUPTED
    assert signal.getsignal(signal.SIGINT) is before


def test_a_log_the_bus_fmu_could_not_write_is_input_before_the_run(tmp_path, capsys):
    ssp = tmp_path / "x.ssp"
    ssp.write_bytes(b"")   # the check comes before the .ssp is read
    assert cli.main(["cosim", str(ssp), "--log", str(tmp_path)]) == 2
    assert one_line(capsys.readouterr().err).startswith(f"fmu-setm: error: --log: cannot write {tmp_path}: it is a folder")
    assert cli.main(["cosim", str(ssp), "--log", str(tmp_path / "no" / "bus.log")]) == 2
    assert one_line(capsys.readouterr().err).startswith("fmu-setm: error: --log: cannot write ")


def test_an_fmu_refusing_during_cosim_is_a_simulation_error(paper_toml, tmp_path, monkeypatch, capsys):
    from fmu_setm.fmi.export import export
    e = export(str(scenario_file(tmp_path, paper_toml, 0.05)), tmp_path / "out", cross_check=False)
    # past the CLI's own check, the bus FMU refuses to initialise on a log it cannot write
    monkeypatch.setattr(cli.cosim, "check_log", lambda log: None)
    assert cli.main(["cosim", str(e.ssp), "--log", str(tmp_path / "no" / "bus.log")]) == 1
    line = one_line(capsys.readouterr().err)
    assert line.startswith("fmu-setm: error: CAN") and "cannot write log_path" in line, line


def test_library_errors_never_carry_a_cli_flag():
    flagged = re.compile(r"""Error\(\s*f?["']--""")
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if PACKAGE / "cli" in path.parents:
            continue
        for n, text in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if flagged.search(text):
                found.append(f"{path.relative_to(PACKAGE.parent)}:{n}: {text.strip()}")
    assert not found, "\n".join(found)


# ---- through a process: python3 -m fmu_setm ---------------------------------------------

def test_input_error_through_a_process(tmp_path):
    proc = run_cli("run", "--bitrate", "7", "--out", tmp_path, timeout=60)
    assert proc.returncode == 2
    assert one_line(proc.stderr).startswith("fmu-setm: error: --bitrate: ")
    proc = run_cli("run", "--bus", "vcan0", "--out", tmp_path, timeout=60)
    assert proc.returncode == 2
    assert one_line(proc.stderr).startswith("fmu-setm: error: --bus: ")
    for argv in (("--debug", "run", "--bitrate", "7"), ("run", "--bitrate", "7", "--debug")):
        proc = run_cli(*argv, "--out", tmp_path, timeout=60)
        assert proc.returncode == 2
        assert "Traceback (most recent call last)" in proc.stderr and "InputError: bitrate_bps" in proc.stderr


_PATCHED = textwrap.dedent("""
    import sys
    import fmu_setm.api
    import fmu_setm.fmi.export
    from fmu_setm.errors import ExportError, SimulationError

    def fail(*args, **kwargs):
        raise {error}

    fmu_setm.api.run = fmu_setm.fmi.export.export = fail
    sys.argv = ["fmu-setm", *sys.argv[1:]]
    from fmu_setm.cli import entry
    entry()
""")


@pytest.mark.parametrize("error, argv, code, text", [
    ('SimulationError("plant", "non-finite plant output at t=0.100 s")', ["run"], 1,
     "fmu-setm: error: plant: non-finite plant output at t=0.100 s"),
    ('ExportError("FmuSetmEcu.fmu", "does not validate")', ["export", "--out", "{tmp}"], 1,
     "fmu-setm: error: FmuSetmEcu.fmu: does not validate"),
    ('RuntimeError("boom")', ["run"], 1,
     "fmu-setm: error: internal error: RuntimeError: boom; rerun with --debug for the traceback"),
])
def test_the_family_through_a_process(tmp_path, error, argv, code, text):
    argv = [a.format(tmp=tmp_path) for a in argv]
    script = _PATCHED.format(error=error)
    proc = subprocess.run([sys.executable, "-c", script, *argv], capture_output=True, text=True, timeout=60)
    assert proc.returncode == code, proc.stderr
    assert one_line(proc.stderr) == text
    proc = subprocess.run([sys.executable, "-c", script, "--debug", *argv], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == code
    assert "Traceback (most recent call last)" in proc.stderr and error.split("(")[0] in proc.stderr


# ---- nothing left in the temp folder ------------------------------------------------------

def _left_in(tmp: Path) -> list[str]:
    return sorted(p.name for p in tmp.iterdir() if p.name.startswith(("fmu_setm", "tmp")))


def _sigint_default():
    # a shell's background job starts with SIGINT ignored, and Python keeps it so: the
    # child gets the default, so Python installs its KeyboardInterrupt handler
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_no_temp_folder_is_left_on_any_path(paper_toml, tmp_path):
    tmp = tmp_path / "TMPDIR"
    tmp.mkdir()
    env = dict(os.environ, TMPDIR=str(tmp))

    # a normal end
    short = scenario_file(tmp_path, paper_toml, 0.5)
    proc = run_cli("run", short, "--out", tmp_path / "short", "--no-figures", env=env)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "short" / "summary.json").is_file()
    assert _left_in(tmp) == []

    # Ctrl-C in the middle of a long run
    long = scenario_file(tmp_path, paper_toml, 30.0, name="long")
    out = tmp_path / "long"
    p = subprocess.Popen([sys.executable, "-m", "fmu_setm", "run", str(long), "--out", str(out), "--no-figures"],
                         env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=_sigint_default)
    try:
        time.sleep(1.5)
        deadline = time.monotonic() + 60
        while not (out / "bus.log").exists() and p.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)   # a loaded machine: the run must have started stepping
        assert p.poll() is None, "the 30 s run ended before it could be interrupted"
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130, err
    assert one_line(err) == cli.INTERRUPTED
    assert not (out / "summary.json").exists()
    assert _left_in(tmp) == []

    # bench: the floor and the full run, each with its own scratch folders
    bench = scenario_file(tmp_path, paper_toml, 0.3, name="bench")
    proc = run_cli("bench", bench, "--profile-s", "0", env=env)
    assert proc.returncode == 0, proc.stderr
    assert "ratio full / floor" in proc.stdout
    assert _left_in(tmp) == []


def test_a_bus_that_cannot_open_costs_the_previous_result_nothing_and_makes_no_folder(tmp_path):
    """Issue 24, item 4: the README's SocketCAN variant on a kernel without CAN. Every
    input is checked before the output folder is touched: the previous run's
    summary.json stays as it was, a new folder is not made (no fmus/ in it), and the
    error names what chose the bus (CAN_INTERFACE, not a --bus that was never given)."""
    from fmu_setm.testing import socketcan_available
    if socketcan_available("vcan0") is None:
        pytest.skip("this machine has vcan0: the bus opens")
    prev = tmp_path / "prev"
    prev.mkdir()
    (prev / "summary.json").write_text('{"a": "complete earlier result"}\n')
    env = dict(os.environ, CAN_INTERFACE="socketcan", CAN_CHANNEL="vcan0")
    for out in (prev, tmp_path / "new"):
        proc = run_cli("run", "--out", out, "--no-figures", env=env)
        assert proc.returncode == 2, proc.stderr
        [line] = messages(proc.stderr)
        assert line.startswith("fmu-setm: error: CAN_INTERFACE: cannot open socketcan:vcan0") and "--bus" not in line
        assert "unset CAN_INTERFACE" in line
    assert (prev / "summary.json").read_text() == '{"a": "complete earlier result"}\n'
    assert sorted(p.name for p in prev.iterdir()) == ["summary.json"]
    assert not (tmp_path / "new").exists()
    proc = run_cli("rig", "--bus", "socketcan:vcan0", "--out", tmp_path / "rig")
    assert proc.returncode == 2 and "--bus: cannot open socketcan:vcan0" in one_message(proc.stderr), proc.stderr
    assert not (tmp_path / "rig").exists()


def test_a_machine_without_a_c_compiler_is_told_before_anything_is_written(tmp_path):
    """The FMUs' binary is compiled at first use (the package's own shim): without cc, gcc,
    clang or $CC a run ends with one message naming the fix, exit 1, and no output folder."""
    import os
    import shutil
    from fmu_setm.scenario import builtin_path
    bin_dir = os.path.dirname(sys.executable)
    if any(shutil.which(c, path=bin_dir) for c in ("cc", "gcc", "clang")):
        pytest.skip(f"{bin_dir} holds a C compiler: no PATH here hides it")
    toml = tmp_path / "short.toml"
    toml.write_text(builtin_path("paper").read_text().replace("duration_s = 50.0", "duration_s = 0.2"))
    env = {k: v for k, v in os.environ.items() if k != "CC"}
    env["PATH"] = bin_dir
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "fmu_setm", "run", str(toml), "--out", str(out), "--no-figures"],
                          capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 1, proc.stderr
    message = one_line(proc.stderr)
    assert message.startswith("fmu-setm: error: FMU build: a C compiler") and "apt-get install gcc" in message
    assert "internal error" not in message and "Traceback" not in proc.stderr
    assert not out.exists()
