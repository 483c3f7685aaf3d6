"""The command line's help and its 100 columns (issue 24, items 9 and 10): every
subcommand's --help has an example and names each positional's default, `sweep report
--help` is report's own, --help and --version load none of the heavy libraries, and what
the subcommands print (tables, notes, errors of every class) fits 100 columns."""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from fmu_setm import api, cli
from fmu_setm.errors import ExportError, InputError, SimulationError
from fmu_setm.scenario import builtin_path

from cli_text import WIDTH, assert_fits, one_message

HEAVY = ("numpy", "can", "cantools", "fmpy", "scipy", "matplotlib")


def _parsers(parser: argparse.ArgumentParser, path=()):
    """(command words, parser) of every command and sub-action under parser."""
    for name, child in cli._subparsers(parser).items():
        yield (*path, name), child
        yield from _parsers(child, (*path, name))


COMMANDS = [words for words, _ in _parsers(cli.build_parser())]


def _help(words, monkeypatch, capsys, columns=200) -> str:
    # a wide terminal: the help still keeps to 100 columns
    monkeypatch.setenv("COLUMNS", str(columns))
    with pytest.raises(SystemExit) as stop:
        cli.main([*words, "--help"])
    assert stop.value.code == 0
    out = capsys.readouterr()
    assert out.err == ""
    return out.out


# ---- --help and --version load nothing heavy ------------------------------------------------------

_LOADED = """
import json, sys
from fmu_setm import cli
for argv in {argvs!r}:
    try:
        cli.main(argv)
    except SystemExit:
        pass
print(json.dumps(sorted(m for m in {heavy!r} if m in sys.modules)))
"""


def test_help_and_version_import_none_of_the_heavy_libraries():
    """One fresh interpreter asks every --help and --version in turn: none of them loads
    numpy, python-can, cantools, fmpy, scipy or matplotlib."""
    argvs = [["--help"], ["--version"]] + [[*words, "--help"] for words in COMMANDS]
    proc = subprocess.run([sys.executable, "-c", _LOADED.format(argvs=argvs, heavy=HEAVY)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout.strip().splitlines()[-1]) == []


def test_the_program_itself_answers_help_without_them():
    """`python -m fmu_setm` (the signal handlers installed at import): -X importtime
    lists every module the interpreter imported."""
    for argv in (["--version"], ["run", "--help"]):
        proc = subprocess.run([sys.executable, "-X", "importtime", "-m", "fmu_setm", *argv],
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr
        imported = {line.rsplit("|", 1)[-1].strip() for line in proc.stderr.splitlines()
                    if line.startswith("import time:")}
        assert "fmu_setm.cli" in imported
        assert not imported & set(HEAVY), sorted(imported & set(HEAVY))


# ---- every subcommand's help ------------------------------------------------------------------------

@pytest.mark.parametrize("words", COMMANDS, ids=" ".join)
def test_every_help_has_an_example_and_fits(words, monkeypatch, capsys):
    text = _help(words, monkeypatch, capsys)
    assert f"usage: fmu-setm {' '.join(words)}" in text
    assert "example" in text and "fmu-setm " in text.split("example", 1)[1], text
    assert_fits(text)
    assert max(map(len, text.splitlines())) <= WIDTH


@pytest.mark.parametrize("words", COMMANDS, ids=" ".join)
def test_every_positional_says_what_it_is_and_its_default(words):
    parser = dict(_parsers(cli.build_parser()))[words]
    for action in parser._positionals._group_actions:
        if isinstance(action, argparse._SubParsersAction):
            continue
        assert action.help, (words, action.dest)
        if action.nargs == "?":
            assert f"default: {action.default}" in action.help, (words, action.dest, action.help)
        else:
            assert "default" not in action.help or "no default" in action.help, (words, action.help)


def test_the_examples_run_commands_that_parse():
    """Each example line of each epilog is a command this parser takes (flags and values
    as typed), so the help never shows a flag that is gone."""
    parser = cli.build_parser()
    for words, sub in _parsers(parser):
        for line in (sub.epilog or "").splitlines():
            command = re.split(r"[#<>|]", line, maxsplit=1)[0].strip()
            if not command.startswith("fmu-setm ") or command.endswith("\\") or "&&" in command \
                    or "$" in command or command.endswith("&"):
                continue
            args = parser.parse_args(command.split()[1:])
            assert args.func is not None, command


def test_sweep_report_help_is_reports_own(monkeypatch, capsys):
    text = _help(["sweep", "report"], monkeypatch, capsys)
    assert "usage: fmu-setm sweep report" in text and "DIR" in text
    assert "--set" not in text and "--seeds" not in text
    sweep = _help(["sweep"], monkeypatch, capsys)
    assert "--set" in sweep and "fmu-setm sweep report" in sweep


def test_sweep_parses_a_scenario_and_report_a_folder():
    from fmu_setm.cli import sweep
    parser = cli.build_parser()
    args = parser.parse_args(["sweep", "paper", "--set", "trigger.delta2=0.1,0.3", "--dry-run"])
    assert args.func is sweep.main and args.scenario == "paper" and args.sets == ["trigger.delta2=0.1,0.3"]
    args = parser.parse_args(["sweep", "report", "sweeps/x"])
    assert args.func is sweep.main_report and args.folder == Path("sweeps/x")
    # --debug after the word, as after any command
    assert parser.parse_args(["sweep", "report", "sweeps/x", "--debug"]).debug is True


@pytest.mark.parametrize("argv, text", [
    (["sweep", "report"], "the following arguments are required: DIR"),
    (["sweep", "report", "d", "--set", "k=1"], "unrecognized arguments: --set k=1"),
])
def test_sweep_report_misuse_is_one_message(argv, text, capsys):
    with pytest.raises(SystemExit) as stop:
        cli.main(argv)
    assert stop.value.code == 2
    line = one_message(capsys.readouterr().err)
    assert line.startswith(("fmu-setm sweep report: error: ", "fmu-setm: error: ")) and text in line, line


def test_run_bus_help_tells_simbus_from_python_cans_virtual(monkeypatch, capsys):
    text = " ".join(_help(["run"], monkeypatch, capsys).split())
    assert "in-process virtual bus" not in text
    assert "simbus: this package's in-process simulated CAN bus" in text
    assert "virtual:NAME is another bus, without timing" in text


@pytest.mark.parametrize("words, said", [
    (("compare",), ("about 4 min", "about 8 min")),
    (("bench",), ("about 7 min",)),
    (("sweep",), ("300 runs: 45 to 60 min",)),
])
def test_long_commands_say_how_long_they_take(words, said, monkeypatch, capsys):
    text = _help(words, monkeypatch, capsys)
    for s in said:
        assert s in text, (words, s)


def test_the_values_the_help_names_are_the_librarys():
    """Written out in the CLI so --help loads no library module; held to the library here."""
    from fmu_setm import stress
    from fmu_setm.cli import bench, compare
    from fmu_setm.cli import stress as stress_cli
    from fmu_setm.results.baseline import CANDIDATE_PERIODS_S
    from fmu_setm.sim import bench as sim_bench
    from fmu_setm.sweep import bench as sweep_bench
    from fmu_setm.sweep.pareto import RULE_THRESHOLDS
    assert compare.RULES == tuple(api.COMPARE_MODES)
    assert compare.CANDIDATE_PERIODS_S == CANDIDATE_PERIODS_S
    assert compare.RULE_THRESHOLDS == RULE_THRESHOLDS
    assert bench.SIZES_TEMPLATE == sim_bench.SIZES_TEMPLATE
    assert bench.DEFAULT_SIZES_DURATION_S == sim_bench.DEFAULT_SIZES_DURATION_S
    assert bench.DEFAULT_RUNS_PER_WORKER == sweep_bench.DEFAULT_RUNS_PER_WORKER
    assert stress_cli.DEFAULT_OUT == stress.DEFAULT_OUT


# ---- errors: one message, wrapped at 100 columns ----------------------------------------------------

LONG_RULE = ("must be a number of seconds between the scenario's step and its duration, the bound the "
             "trigger rule keeps between two events, and a multiple of the step (got 0.00037)")


@pytest.mark.parametrize("error, code", [
    (InputError("trigger.max_silence_s", LONG_RULE), 2),
    (SimulationError("AV3 at t = 12.345 s", "fmi2DoStep refused: " + LONG_RULE), 1),
    (ExportError("FmuSetmVehiclePlant.fmu", "the built FMU does not validate: " + LONG_RULE), 1),
    (RuntimeError(LONG_RULE), 1),
])
def test_an_error_of_each_class_is_one_message_within_100_columns(error, code, monkeypatch, capsys, tmp_path):
    def fail(*args, **kwargs):
        raise error
    monkeypatch.setattr(api, "run", fail)
    assert cli.main(["run", "--out", str(tmp_path)]) == code
    err = capsys.readouterr().err
    assert len(err.splitlines()) > 1                 # long enough to wrap
    assert all(line.startswith("  ") for line in err.splitlines()[1:])
    assert one_message(err) == cli.error_line(error)  # the wrapping undone: the one line it was


def test_a_usage_error_is_one_message_within_100_columns(capsys):
    with pytest.raises(SystemExit) as stop:
        cli.main(["stress", "--only", "no-such-stress-scenario"])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) > 1
    line = one_message(err)
    assert line.startswith("fmu-setm stress: error: argument --only: invalid choice: 'no-such-stress-scenario'")
    assert "'stress-vx'" in line and "'platoon64'" in line


def test_an_input_error_naming_a_long_path_keeps_the_path_whole(tmp_path, capsys):
    missing = tmp_path / ("a-folder-with-a-long-name-" * 3) / "scenario.toml"
    assert cli.main(["run", str(missing)]) == 2
    err = capsys.readouterr().err
    line = one_message(err)
    assert str(missing) in line and str(missing) in err      # never cut inside
    assert "no such scenario file" in line


# ---- what the subcommands print, on real short input ------------------------------------------------

LONG_NAME = "a-scenario-whose-name-is-long-enough-to-push-every-line-that-names-it-past-100"


@pytest.fixture(scope="module")
def long_named(tmp_path_factory, fmu_dir):
    """The paper's scenario for 0.2 s under a long name; its folder holds the plant FMU."""
    d = tmp_path_factory.mktemp("long")
    f = d / "long.toml"
    f.write_text(builtin_path("paper").read_text().replace("duration_s = 50.0", "duration_s = 0.2")
                 .replace('name = "paper"', f'name = "{LONG_NAME}"'))
    return d, f


def _fmus_into(out: Path, fmu_dir: Path) -> None:
    from fmu_setm.fmi.build import PLANT_FMU_NAME
    (out / "fmus").mkdir(parents=True, exist_ok=True)
    shutil.copyfile(fmu_dir / PLANT_FMU_NAME, out / "fmus" / PLANT_FMU_NAME)


def _printed(argv, capsys, code=0) -> str:
    assert cli.main([str(a) for a in argv]) == code
    out = capsys.readouterr()
    assert_fits(out.out, out.err)
    return out.out + out.err


def test_run_and_compare_of_a_long_named_scenario_fit(long_named, fmu_dir, capsys):
    d, f = long_named
    _fmus_into(d / "run", fmu_dir)
    text = _printed(["run", f, "--out", d / "run", "--no-figures"], capsys)
    assert LONG_NAME in " ".join(text.split()) and "reduction vs 1 kHz %" in text
    _fmus_into(d / "compare", fmu_dir)
    text = _printed(["compare", f, "--out", d / "compare", "--modes", "switched,periodic"], capsys)
    assert f"scenario {LONG_NAME}" in text


def test_the_quick_subcommands_fit(long_named, tmp_path, capsys):
    d, f = long_named
    _printed(["scenario", "list"], capsys)
    _printed(["scenario", "check", f], capsys)
    _printed(["dbc"], capsys)
    _printed(["keys", "generate", f, "--out", tmp_path / "keys.json"], capsys)
    text = _printed(["sweep", f, "--set", "trigger.delta2=0.1:0.9:0.1", "--seeds", "1-3", "--dry-run",
                     "--out", tmp_path / "sweep"], capsys)
    assert "27 points; nothing run (--dry-run)" in text


def test_busload_of_a_run_log_fits(tmp_path, capsys):
    """A candump log with 11- and 29-bit ids, one of them remote, and a window above
    100 % offered (three frames stamped together), so the note prints too."""
    log = tmp_path / "bus.log"
    log.write_text("(1000000000.000100) can0 081#0102030405060708\n"
                   "(1000000000.000100) can0 101#0102030405060708\n"
                   "(1000000000.000100) can0 1FFFFFFF#R\n"
                   "(1000000000.400000) can0 082#01020304\n")
    text = _printed(["busload", log, "--bitrate", "10000"], capsys)
    assert "offered load" in text and "carried load" in text and "note:" in text
