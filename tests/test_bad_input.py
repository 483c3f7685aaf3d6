"""Bad input, every subcommand: each case ends with its exit status (2 unless the table
says otherwise), exactly one line on stderr and no traceback.

The table reproduces issue 11's 182 malformed inputs as far as they could be
enumerated: missing, extra and wrong-typed arguments, files that are missing, folders,
not UTF-8, binary or invalid TOML, every numeric scenario key with huge, negative, zero
and non-finite values, a valid 1-vehicle scenario, a SocketCAN interface the kernel does
not have, `substeps = 1e9`, names leading out of --out. Most cases run in this process
(fmu_setm.cli.main, what `fmu-setm` runs), a few through a process.

Documented exceptions: `fmu-setm` with no command prints the whole usage (exit 2,
several lines); a value a scenario accepts (e.g. a huge mass) is exit 0 for `scenario
check`; an --out path given with `..` is the user's own choice of folder and is used.
"""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

from fmu_setm import api, cli
from fmu_setm.errors import InputError
from fmu_setm.scenario import builtin_path, load_scenario

from cli_text import messages, one_message

ROOT = Path(__file__).resolve().parents[1]
PAPER = builtin_path("paper").read_text(encoding="utf-8")
SHORT_S = 0.05   # the runs that get past their checks: 50 steps


def set_key(text: str, section: str, key: str, value: str) -> str:
    """The TOML text with `key` of `[section]` ("" top level, "vehicles" the first
    [[vehicles]]) set to the TOML value `value`."""
    lines = text.splitlines()
    current = ""
    for i, line in enumerate(lines):
        head = re.match(r"^\[\[?([^\]]+)\]\]?\s*$", line)
        if head:
            current = head.group(1)
            continue
        if current == section and re.match(rf"^{re.escape(key)}\s*=", line):
            lines[i] = f"{key} = {value}"
            return "\n".join(lines) + "\n"
    raise KeyError(f"[{section}] {key}")


def short(text: str = PAPER, duration_s: float = SHORT_S, name: str = "short") -> str:
    return set_key(set_key(text, "", "duration_s", repr(duration_s)), "", "name", f'"{name}"')


def one_vehicle() -> str:
    """The paper's scenario with AV1 alone (no edges; pinned to the reference)."""
    head = PAPER.split("[[vehicles]]")[0]
    first = PAPER.split("[[vehicles]]")[1]
    text = head.replace("edges = [[1, 2], [2, 3], [3, 4], [4, 1]]", "edges = []") + "[[vehicles]]" + first
    return short(text, name="solo")


def numeric_keys() -> list[tuple[str, str, object]]:
    """(section, key, value) of every number and array of numbers the paper's TOML sets."""
    data = tomllib.loads(PAPER)
    found = []

    def walk(table, section):
        for key, value in table.items():
            if isinstance(value, dict):
                walk(value, f"{section}.{key}" if section else key)
            elif isinstance(value, list) and value and isinstance(value[0], dict):
                walk(value[0], key)   # the first [[vehicles]]
            elif isinstance(value, bool):
                continue
            elif isinstance(value, (int, float)) or (isinstance(value, list) and value
                                                     and all(isinstance(v, (int, float)) for v in value)):
                found.append((section, key, value))
    walk(data, "")
    return found


BAD_NUMBERS = ("1e300", "-1e300", "-1", "0", "nan", "inf", "-inf", "1e-300", '"12"', "true",
               "99999999999999999999")


def _numeric_cases():
    cases = []
    for section, key, value in numeric_keys():
        for bad in BAD_NUMBERS:
            if isinstance(value, list):
                if isinstance(value[0], list):
                    continue   # edges: pairs of vehicle numbers, below
                v = "[" + ", ".join([bad] + [repr(x) for x in value[1:]]) + "]"
            else:
                v = bad
            cases.append(pytest.param(section, key, v, id=f"{section or 'top'}.{key}={bad}"))
    return cases


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad_input")
    f = {"dir": d}

    def put(name, data):
        p = d / name
        (p.write_bytes if isinstance(data, bytes) else p.write_text)(data)
        f[name] = p
    put("short.toml", short())
    put("solo.toml", one_vehicle())
    put("latin1.toml", short().replace("Li, Wang, Wang", "Li, Wäng, Wang").encode("latin-1"))
    put("binary.toml", bytes(range(256)) * 4)
    put("nul.toml", b"name = \"a\x00b\"\n")
    put("invalid.toml", "name = \n[[[vehicles\n")
    put("empty.toml", "")
    put("unknown_key.toml", short().replace("seed = 1", "seed = 1\nspeed_of_light = 3e8"))
    put("escape.toml", set_key(short(), "", "name", '"../../x"'))
    put("abs_name.toml", set_key(short(), "", "name", '"/tmp/x"'))
    put("dot_name.toml", set_key(short(), "", "name", '".."'))
    put("empty_name.toml", set_key(short(), "", "name", '""'))
    put("long.toml", set_key(short(), "", "duration_s", "1e300"))
    put("tiny_step.toml", set_key(short(), "", "step_s", "1e-300"))
    put("substeps_float.toml", set_key(short(), "plant", "substeps", "1e9"))
    put("substeps_int.toml", set_key(short(), "plant", "substeps", "1000000000"))
    put("rbf_huge.toml", set_key(short(), "controller.rbf", "nodes_x", "1000000"))
    put("seed_huge.toml", set_key(short(), "", "seed", "9223372036854775807"))
    put("seed_negative.toml", set_key(short(), "", "seed", "-5"))
    put("edges_bad.toml", set_key(short(), "formation", "edges", "[[1, 9]]"))
    put("edges_self.toml", set_key(short(), "formation", "edges", "[[1, 1]]"))
    put("edges_typed.toml", set_key(short(), "formation", "edges", '[["a", "b"]]'))
    put("vehicles_table.toml", short().replace("[[vehicles]]", "[vehicles]", 1))
    put("layout_huge.toml", short().split("[[vehicles]]")[0] + "[layout]\nlanes = 1000000\nper_lane = 1000000\n")
    put("not_a_log.log", "this is not a candump line\n")
    put("binary.log", bytes(range(256)) * 8)
    # stamps no float resolves to the microsecond (the load's mean divided by zero)
    put("far_future.log", "(1e300) can0 081#00\n(1e300) can0 082#00\n")
    put("binary.blf", bytes(range(256)) * 8)
    put("binary.asc", bytes(range(256)) * 8)
    put("binary.csv", bytes(range(256)) * 8)
    put("binary.trc", bytes(range(256)) * 8)
    put("empty.log", "")
    put("log.xyz", "(0.0) can0 123#00\n")
    put("too_long_id.log", "(0.000000) can0 800#00\n")
    put("dlc.log", "(0.000000) can0 123#" + "00" * 9 + "\n")
    put("not.ssp", b"PK not a zip")
    zpath = d / "empty.ssp"
    with zipfile.ZipFile(zpath, "w") as z:
        z.writestr("readme.txt", "no SystemStructure.ssd here")
    f["empty.ssp"] = zpath
    (d / "folder").mkdir()
    f["folder"] = d / "folder"
    put("a_file", "x")
    return f


@pytest.fixture(autouse=True)
def no_hang():
    """A case that hangs fails (with every thread's stack) instead of blocking the suite."""
    import faulthandler
    faulthandler.dump_traceback_later(240, exit=True)
    yield
    faulthandler.cancel_dump_traceback_later()


def invoke(argv: list[str], capsys) -> tuple[int, str, str]:
    try:
        code = cli.main(argv)
    except SystemExit as exc:   # argparse
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


def assert_one_line(code, err, expected=(2,)):
    assert "Traceback" not in err, err
    assert "internal error" not in err, err   # an exception nobody meant: a traceback by another name
    assert code in expected, (code, err)
    if code != 0:
        line = one_message(err)   # its wrapping at 100 columns undone
        assert line.startswith("fmu-setm"), err
        return line
    return None


# (id, argv with {name} for the files of the fixture, allowed exit statuses, text the line holds)
CASES = [
    # top level
    ("unknown-command", ["frobnicate"], (2,), "invalid choice"),
    ("unknown-flag", ["run", "--frobnicate"], (2,), "unrecognized"),
    ("debug-typo", ["--debgu", "run"], (2,), "unrecognized"),
    # run: the scenario
    ("run-missing-file", ["run", "{dir}/nope.toml"], (2,), "no such scenario file"),
    ("run-folder", ["run", "{folder}"], (2,), "no such scenario file"),
    ("run-latin1", ["run", "{latin1.toml}"], (2,), "not UTF-8"),
    ("run-binary", ["run", "{binary.toml}"], (2,), ""),
    ("run-nul", ["run", "{nul.toml}"], (2,), ""),
    ("run-invalid-toml", ["run", "{invalid.toml}"], (2,), "invalid TOML"),
    ("run-empty", ["run", "{empty.toml}"], (2,), "vehicles"),
    ("run-unknown-key", ["run", "{unknown_key.toml}"], (2,), "speed_of_light"),
    ("run-two-scenarios", ["run", "{short.toml}", "{short.toml}"], (2,), "unrecognized"),
    ("run-name-escapes", ["run", "{escape.toml}", "--no-figures"], (2,), "not a plain name"),
    ("run-name-absolute", ["run", "{abs_name.toml}", "--no-figures"], (2,), "not a plain name"),
    ("run-name-dotdot", ["run", "{dot_name.toml}", "--no-figures"], (2,), "not a plain name"),
    ("run-name-empty", ["run", "{empty_name.toml}", "--no-figures"], (2,), "not a plain name"),
    ("run-name-escapes-with-out", ["run", "{escape.toml}", "--out", "{dir}/r", "--no-figures"], (2,), "name"),
    ("run-duration-1e300", ["run", "{long.toml}", "--out", "{dir}/r"], (2,), "vehicle-steps"),
    ("run-step-1e-300", ["run", "{tiny_step.toml}", "--out", "{dir}/r"], (2,), "step"),
    ("run-substeps-1e9", ["run", "{substeps_float.toml}", "--out", "{dir}/r"], (2,), "plant.substeps"),
    ("run-substeps-int", ["run", "{substeps_int.toml}", "--out", "{dir}/r"], (2,), "plant.substeps"),
    ("run-rbf-huge", ["run", "{rbf_huge.toml}", "--out", "{dir}/r"], (2,), "controller.rbf"),
    ("run-layout-huge", ["run", "{layout_huge.toml}", "--out", "{dir}/r"], (2,), "layout"),
    ("run-edges-bad", ["run", "{edges_bad.toml}", "--out", "{dir}/r"], (2,), "formation"),
    ("run-edges-self", ["run", "{edges_self.toml}", "--out", "{dir}/r"], (2,), "formation"),
    ("run-edges-typed", ["run", "{edges_typed.toml}", "--out", "{dir}/r"], (2,), "formation"),
    ("run-vehicles-table", ["run", "{vehicles_table.toml}", "--out", "{dir}/r"], (2,), "vehicles"),
    ("run-seed-huge", ["run", "{seed_huge.toml}", "--out", "{dir}/r", "--no-figures"], (0, 2), "seed"),
    ("run-seed-negative", ["run", "{seed_negative.toml}", "--out", "{dir}/r", "--no-figures"], (0, 2), "seed"),
    ("run-one-vehicle", ["run", "{solo.toml}", "--out", "{dir}/solo", "--no-figures"], (0, 2), ""),
    # run: the flags
    ("run-out-is-a-file", ["run", "{short.toml}", "--out", "{a_file}"], (2,), "--out"),
    ("run-out-under-a-file", ["run", "{short.toml}", "--out", "{a_file}/sub"], (2,), "--out"),
    ("run-out-proc", ["run", "{short.toml}", "--out", "/proc/fmu-setm"], (2,), "--out"),
    ("run-out-dotdot", ["run", "{short.toml}", "--out", "{dir}/x/../r", "--no-figures"], (0,), ""),
    ("run-bus-empty", ["run", "{short.toml}", "--bus", ""], (2,), "--bus"),
    ("run-bus-colon", ["run", "{short.toml}", "--bus", ":"], (2,), "--bus"),
    ("run-bus-no-channel", ["run", "{short.toml}", "--bus", "socketcan:"], (2,), "--bus"),
    ("run-bus-unknown", ["run", "{short.toml}", "--bus", "warpdrive:x"], (2,), "unknown interface"),
    ("run-bus-socketcan-missing", ["run", "{short.toml}", "--bus", "socketcan:fmusetm9", "--out", "{dir}/r"],
     (2,), "ip link add dev fmusetm9 type vcan"),
    ("run-bitrate-7", ["run", "{short.toml}", "--bitrate", "7"], (2,), "--bitrate"),
    ("run-bitrate-negative", ["run", "{short.toml}", "--bitrate", "-500000"], (2,), "--bitrate"),
    ("run-bitrate-text", ["run", "{short.toml}", "--bitrate", "fast"], (2,), "--bitrate"),
    ("run-bitrate-float", ["run", "{short.toml}", "--bitrate", "5e5"], (2,), "--bitrate"),
    ("run-bitrate-huge", ["run", "{short.toml}", "--bitrate", "99999999999999999999999"], (2,), "--bitrate"),
    ("run-trace-zero", ["run", "{short.toml}", "--trace-every", "0"], (2,), "--trace-every"),
    ("run-trace-negative", ["run", "{short.toml}", "--trace-every", "-1"], (2,), "--trace-every"),
    ("run-trace-nan", ["run", "{short.toml}", "--trace-every", "nan"], (2,), "--trace-every"),
    ("run-trace-inf", ["run", "{short.toml}", "--trace-every", "inf"], (2,), "--trace-every"),
    ("run-trace-tiny", ["run", "{short.toml}", "--trace-every", "1e-300", "--out", "{dir}/r", "--no-figures"],
     (0, 2), "--trace-every"),
    ("run-trace-text", ["run", "{short.toml}", "--trace-every", "often"], (2,), "--trace-every"),
    ("run-realtime-zero", ["run", "{short.toml}", "--realtime", "0"], (2,), "--realtime"),
    ("run-realtime-negative", ["run", "{short.toml}", "--realtime", "-2"], (2,), "--realtime"),
    ("run-realtime-nan", ["run", "{short.toml}", "--realtime", "nan"], (2,), "--realtime"),
    ("run-realtime-text", ["run", "{short.toml}", "--realtime", "fast"], (2,), "--realtime"),
    ("run-realtime-tiny", ["run", "{short.toml}", "--realtime", "1e-300"], (2,), "--realtime"),
    ("run-log-epoch-negative", ["run", "{short.toml}", "--log-epoch", "-1"], (2,), "--log-epoch"),
    ("run-log-epoch-nan", ["run", "{short.toml}", "--log-epoch", "nan"], (2,), "--log-epoch"),
    ("run-log-epoch-inf", ["run", "{short.toml}", "--log-epoch", "inf"], (2,), "--log-epoch"),
    ("run-log-epoch-huge", ["run", "{short.toml}", "--log-epoch", "1e300"], (2,), "--log-epoch"),
    ("run-log-epoch-text", ["run", "{short.toml}", "--log-epoch", "yesterday"], (2,), "--log-epoch"),
    ("run-missing-value", ["run", "{short.toml}", "--out"], (2,), "--out"),
    # compare
    ("compare-modes-unknown", ["compare", "{short.toml}", "--modes", "sometimes"], (2,), "--modes"),
    ("compare-modes-empty", ["compare", "{short.toml}", "--modes", ""], (2,), "--modes"),
    ("compare-modes-commas", ["compare", "{short.toml}", "--modes", ",,"], (2,), "--modes"),
    ("compare-modes-with-baseline", ["compare", "{short.toml}", "--find-baseline", "--modes", "periodic"], (2,),
     "--modes"),
    ("compare-bitrate", ["compare", "{short.toml}", "--bitrate", "0"], (2,), "--bitrate"),
    ("compare-missing", ["compare", "{dir}/nope.toml"], (2,), "no such scenario file"),
    ("compare-escape", ["compare", "{escape.toml}"], (2,), "not a plain name"),
    ("compare-out-file", ["compare", "{short.toml}", "--out", "{a_file}", "--modes", "switched"], (2,), "--out"),
    # bench
    ("bench-repeat-zero", ["bench", "{short.toml}", "--repeat", "0"], (2,), "--repeat"),
    ("bench-repeat-text", ["bench", "{short.toml}", "--repeat", "x"], (2,), "--repeat"),
    ("bench-profile-negative", ["bench", "{short.toml}", "--profile-s", "-1"], (2,), "--profile-s"),
    ("bench-profile-nan", ["bench", "{short.toml}", "--profile-s", "nan"], (2,), "--profile-s"),
    ("bench-profile-inf", ["bench", "{short.toml}", "--profile-s", "inf"], (2,), "--profile-s"),
    ("bench-missing", ["bench", "{dir}/nope.toml"], (2,), "no such scenario file"),
    ("bench-long", ["bench", "{long.toml}"], (2,), "vehicle-steps"),
    ("bench-latin1", ["bench", "{latin1.toml}"], (2,), "not UTF-8"),
    # scenario
    ("scenario-no-action", ["scenario"], (2,), ""),
    ("scenario-show-unknown", ["scenario", "show", "nope"], (2,), "no built-in scenario"),
    ("scenario-check-missing", ["scenario", "check", "{dir}/nope.toml"], (2,), "no such scenario file"),
    ("scenario-check-folder", ["scenario", "check", "{folder}"], (2,), "no such scenario file"),
    ("scenario-check-latin1", ["scenario", "check", "{latin1.toml}"], (2,), "not UTF-8"),
    ("scenario-check-binary", ["scenario", "check", "{binary.toml}"], (2,), ""),
    ("scenario-check-invalid", ["scenario", "check", "{invalid.toml}"], (2,), "invalid TOML"),
    ("scenario-check-escape", ["scenario", "check", "{escape.toml}"], (2,), "not a plain name"),
    ("scenario-check-long", ["scenario", "check", "{long.toml}"], (2,), "vehicle-steps"),
    ("scenario-check-substeps", ["scenario", "check", "{substeps_float.toml}"], (2,), "plant.substeps"),
    ("scenario-check-no-file", ["scenario", "check"], (2,), "file"),
    ("scenario-list-extra", ["scenario", "list", "extra"], (2,), "unrecognized"),
    # build-fmus, export
    ("build-fmus-no-out", ["build-fmus"], (2,), "--out"),
    ("build-fmus-out-file", ["build-fmus", "--out", "{a_file}"], (2,), "--out"),
    ("build-fmus-bad-scenario", ["build-fmus", "{invalid.toml}", "--out", "{dir}/b"], (2,), "invalid TOML"),
    ("export-no-out", ["export"], (2,), "--out"),
    ("export-out-file", ["export", "{short.toml}", "--out", "{a_file}"], (2,), "--out"),
    ("export-missing", ["export", "{dir}/nope.toml", "--out", "{dir}/e"], (2,), "no such scenario file"),
    ("export-escape", ["export", "{escape.toml}", "--out", "{dir}/e"], (2,), "not a plain name"),
    ("export-latin1", ["export", "{latin1.toml}", "--out", "{dir}/e"], (2,), "not UTF-8"),
    # cosim
    ("cosim-no-ssp", ["cosim"], (2,), "ssp"),
    ("cosim-missing", ["cosim", "{dir}/nope.ssp"], (2,), "no such file"),
    ("cosim-folder", ["cosim", "{folder}"], (2,), "not the fmi3 folder of `fmu-setm export --fmi 3`"),
    ("cosim-not-zip", ["cosim", "{not.ssp}"], (2,), "not a readable SSP"),
    ("cosim-no-ssd", ["cosim", "{empty.ssp}"], (2,), "not a readable SSP"),
    # a .toml is a wiring file (fmi.fmi3.wiring) to cosim; a scenario is none
    ("cosim-text-file", ["cosim", "{short.toml}"], (2,), "not a wiring file: no [fmus.NAME] table"),
    ("cosim-stop-negative", ["cosim", "{not.ssp}", "--stop-time", "-1"], (2,), "--stop-time"),
    ("cosim-stop-nan", ["cosim", "{not.ssp}", "--stop-time", "nan"], (2,), "--stop-time"),
    ("cosim-stop-inf", ["cosim", "{not.ssp}", "--stop-time", "inf"], (2,), "--stop-time"),
    ("cosim-stop-text", ["cosim", "{not.ssp}", "--stop-time", "soon"], (2,), "--stop-time"),
    ("cosim-order", ["cosim", "{not.ssp}", "--order", "random"], (2,), "--order"),
    ("cosim-log-folder", ["cosim", "{not.ssp}", "--log", "{folder}"], (2,), "--log"),
    ("cosim-log-nowhere", ["cosim", "{not.ssp}", "--log", "{dir}/no/such/bus.log"], (2,), "--log"),
    # busload
    ("busload-no-bitrate", ["busload", "{not_a_log.log}"], (2,), "--bitrate"),
    ("busload-missing", ["busload", "{dir}/nope.log", "--bitrate", "500000"], (2,), "no such file"),
    ("busload-folder", ["busload", "{folder}", "--bitrate", "500000"], (2,), "directory"),
    ("busload-not-a-log", ["busload", "{not_a_log.log}", "--bitrate", "500000"], (2,), "not a readable CAN log"),
    ("busload-binary-log", ["busload", "{binary.log}", "--bitrate", "500000"], (2,), ""),
    ("busload-far-future", ["busload", "{far_future.log}", "--bitrate", "500000"], (2,), "timestamp 1e+300"),
    ("busload-binary-blf", ["busload", "{binary.blf}", "--bitrate", "500000"], (2,), ""),
    ("busload-binary-asc", ["busload", "{binary.asc}", "--bitrate", "500000"], (2,), ""),
    ("busload-binary-csv", ["busload", "{binary.csv}", "--bitrate", "500000"], (2,), ""),
    ("busload-binary-trc", ["busload", "{binary.trc}", "--bitrate", "500000"], (2,), ""),
    ("busload-empty", ["busload", "{empty.log}", "--bitrate", "500000"], (0,), ""),
    ("busload-suffix", ["busload", "{log.xyz}", "--bitrate", "500000"], (2,), ""),
    ("busload-id-too-long", ["busload", "{too_long_id.log}", "--bitrate", "500000"], (0, 2), ""),
    ("busload-dlc-9", ["busload", "{dlc.log}", "--bitrate", "500000"], (0, 2), ""),
    ("busload-bitrate-zero", ["busload", "{empty.log}", "--bitrate", "0"], (2,), "--bitrate"),
    ("busload-bitrate-negative", ["busload", "{empty.log}", "--bitrate", "-1"], (2,), "--bitrate"),
    ("busload-bitrate-nan", ["busload", "{empty.log}", "--bitrate", "nan"], (2,), "--bitrate"),
    ("busload-bitrate-inf", ["busload", "{empty.log}", "--bitrate", "inf"], (2,), "--bitrate"),
    ("busload-bitrate-text", ["busload", "{empty.log}", "--bitrate", "fast"], (2,), "--bitrate"),
    ("busload-bitrate-tiny", ["busload", "{not_a_log.log}", "--bitrate", "1e-300"], (2,), ""),
    ("busload-fd-zero", ["busload", "{empty.log}", "--bitrate", "500000", "--fd-bitrate", "0"], (2,),
     "--fd-bitrate"),
    ("busload-fd-nan", ["busload", "{empty.log}", "--bitrate", "500000", "--fd-bitrate", "nan"], (2,),
     "--fd-bitrate"),
    # rig, ecu
    ("rig-no-bus", ["rig", "{short.toml}"], (2,), "--bus"),
    ("rig-bad-bus", ["rig", "{short.toml}", "--bus", "vcan0"], (2,), "--bus"),
    ("rig-bad-sensor-bus", ["rig", "{short.toml}", "--bus", "virtual:a", "--sensor-bus", "x"], (2,), "--sensor-bus"),
    ("rig-socketcan-missing", ["rig", "{short.toml}", "--bus", "socketcan:fmusetm9", "--out", "{dir}/rig"], (2,),
     "modprobe vcan"),
    ("rig-realtime-zero", ["rig", "{short.toml}", "--bus", "virtual:a", "--realtime", "0"], (2,), "--realtime"),
    ("rig-realtime-nan", ["rig", "{short.toml}", "--bus", "virtual:a", "--realtime", "nan"], (2,), "--realtime"),
    ("rig-realtime-inf", ["rig", "{short.toml}", "--bus", "virtual:a", "--realtime", "inf"], (2,), "--realtime"),
    ("rig-command-timeout", ["rig", "{short.toml}", "--bus", "virtual:a", "--command-timeout", "-1"], (2,),
     "--command-timeout"),
    ("rig-command-timeout-nan", ["rig", "{short.toml}", "--bus", "virtual:a", "--command-timeout", "nan"], (2,),
     "--command-timeout"),
    ("rig-ecu-reports-missing", ["rig", "{short.toml}", "--bus", "virtual:a", "--ecu-reports", "{dir}/nowhere"],
     (2,), "--ecu-reports"),
    ("rig-report-wait-nan", ["rig", "{short.toml}", "--bus", "virtual:a", "--report-wait", "nan"], (2,),
     "--report-wait"),
    ("rig-start-timeout", ["rig", "{short.toml}", "--bus", "virtual:a", "--start-timeout", "-1"], (2,),
     "--start-timeout"),
    ("rig-start-timeout-nan", ["rig", "{short.toml}", "--bus", "virtual:a", "--start-timeout", "nan"], (2,),
     "--start-timeout"),
    ("rig-drop-form", ["rig", "{short.toml}", "--bus", "virtual:a", "--drop", "0x082"], (2,), "--drop"),
    ("rig-drop-order", ["rig", "{short.toml}", "--bus", "virtual:a", "--drop", "0x082:2:1"], (2,), "--drop"),
    ("rig-drop-nan", ["rig", "{short.toml}", "--bus", "virtual:a", "--drop", "0x082:nan:1"], (2,), "--drop"),
    ("rig-drop-id", ["rig", "{short.toml}", "--bus", "virtual:a", "--drop", "zz:0:1"], (2,), "--drop"),
    ("rig-drop-id-range", ["rig", "{short.toml}", "--bus", "virtual:a", "--drop", "0x80000000:0:1"], (2,), "--drop"),
    ("rig-escape", ["rig", "{escape.toml}", "--bus", "virtual:a"], (2,), "not a plain name"),
    ("ecu-no-vehicle", ["ecu", "{short.toml}", "--bus", "virtual:a"], (2,), "--vehicle"),
    ("ecu-vehicle-zero", ["ecu", "{short.toml}", "--vehicle", "0", "--bus", "virtual:a"], (2,), "--vehicle"),
    ("ecu-vehicle-negative", ["ecu", "{short.toml}", "--vehicle", "-3", "--bus", "virtual:a"], (2,), "--vehicle"),
    ("ecu-vehicle-big", ["ecu", "{short.toml}", "--vehicle", "99", "--bus", "virtual:a"], (2,), "--vehicle"),
    ("ecu-vehicle-text", ["ecu", "{short.toml}", "--vehicle", "one", "--bus", "virtual:a"], (2,), "--vehicle"),
    ("ecu-no-bus", ["ecu", "{short.toml}", "--vehicle", "1"], (2,), "--bus"),
    ("ecu-bad-bus", ["ecu", "{short.toml}", "--vehicle", "1", "--bus", "::"], (2,), "--bus"),
    ("ecu-socketcan-missing", ["ecu", "{short.toml}", "--vehicle", "1", "--bus", "socketcan:fmusetm9"], (2,),
     "sudo ip link set up fmusetm9"),
    ("ecu-report-folder", ["ecu", "{short.toml}", "--vehicle", "1", "--bus", "virtual:a", "--report", "{folder}"],
     (2,), "--report"),
    ("ecu-report-nowhere", ["ecu", "{short.toml}", "--vehicle", "1", "--bus", "virtual:a", "--report",
                            "{dir}/no/such/r.json"], (2,), "--report"),
    # stress
    ("sweep-scheduler-garbage", ["sweep", "paper", "--duration", "0.01", "--scheduler", "garbage", "--out", "{dir}/sw"], (2,),
     "--scheduler"),
    ("stress-only-unknown", ["stress", "--only", "nope"], (2,), "--only"),
    ("stress-duration-negative", ["stress", "--duration", "-1"], (2,), "--duration"),
    ("stress-duration-nan", ["stress", "--duration", "nan"], (2,), "--duration"),
    ("stress-duration-inf", ["stress", "--duration", "inf"], (2,), "--duration"),
    ("stress-duration-huge", ["stress", "--only", "stress-vx", "--duration", "1e300", "--out", "{dir}/s"], (2,),
     "duration"),
    ("stress-out-file", ["stress", "--only", "stress-vx", "--duration", "0.01", "--out", "{a_file}"], (2,), "--out"),
]


def _fill(argv, files):
    out = []
    for a in argv:
        for k, v in files.items():
            a = a.replace("{" + k + "}", str(v))
        assert "{" not in a, a
        out.append(a)
    return out


@pytest.mark.parametrize("argv, codes, text", [pytest.param(a, c, t, id=i) for i, a, c, t in CASES])
def test_bad_input_is_one_line(files, capsys, argv, codes, text):
    code, _, err = invoke(_fill(argv, files), capsys)
    line = assert_one_line(code, err, codes)
    if line is not None and text:
        assert text in line, line


@pytest.mark.parametrize("section, key, value", _numeric_cases())
def test_every_numeric_key_checked(files, capsys, section, key, value):
    """`scenario check` on the short scenario with one key set to a bad number: refused
    with one line naming the key, or accepted (a value the rules allow)."""
    path = files["dir"] / f"num_{section}_{key}.toml".replace(".", "_").replace("_toml", ".toml")
    path.write_text(set_key(short(), section.split(".")[0] if section == "vehicles" else section, key, value))
    code, _, err = invoke(["scenario", "check", str(path)], capsys)
    line = assert_one_line(code, err, (0, 2))
    if line is not None:
        # the key, or the rule joining it to another key (an offset -> formation.edges)
        assert re.match(r"fmu-setm: error: [\w.\[\]]+: \S", line), line


def test_a_value_scenario_check_accepts_also_runs_or_refuses(files, capsys):
    """Every numeric key at its largest finite bad value that `scenario check` lets
    through: `run` (50 steps) ends with 0 or with one line, never a traceback."""
    accepted = []
    for section, key, value in numeric_keys():
        if isinstance(value, list):
            continue
        for bad in ("1e300", "-1e300", "99999999999999999999"):
            text = set_key(short(), section, key, bad)
            path = files["dir"] / "accepted.toml"
            path.write_text(text)
            code, _, err = invoke(["scenario", "check", str(path)], capsys)
            if code == 0:
                accepted.append((section, key, bad, text))
    for section, key, bad, text in accepted:
        path = files["dir"] / "accepted.toml"
        path.write_text(text)
        code, _, err = invoke(["run", str(path), "--out", str(files["dir"] / "acc"), "--no-figures"], capsys)
        # 1: a run that started and failed on purpose (SimulationError), one line too
        assert_one_line(code, err, (0, 1, 2)), (section, key, bad)


# ---- through a process: what a user types --------------------------------------------------

def run_cli(*args, timeout=120, env=None):
    env = dict(os.environ if env is None else env)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return subprocess.run([sys.executable, "-m", "fmu_setm", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=env)


def test_no_command_prints_the_usage(capsys):
    code, _, err = invoke([], capsys)
    assert code == 2 and "usage:" in err and "Traceback" not in err


def test_socketcan_without_can_says_how_to_create_it(files):
    """As in the README: `--bus socketcan:vcan0` where the kernel has no such interface."""
    if Path("/sys/class/net/vcan0").exists():
        pytest.skip("this machine has vcan0")
    proc = run_cli("run", files["short.toml"], "--bus", "socketcan:vcan0", "--out", files["dir"] / "vcan")
    line = assert_one_line(proc.returncode, proc.stderr)
    assert "--bus" in line
    assert "sudo modprobe vcan; sudo ip link add dev vcan0 type vcan; sudo ip link set up vcan0" in line, line


def test_non_utf8_and_substeps_through_a_process(files):
    for name, text in (("latin1.toml", "not UTF-8"), ("substeps_float.toml", "plant.substeps"),
                       ("binary.toml", ""), ("escape.toml", "not a plain name")):
        proc = run_cli("run", files[name], "--out", files["dir"] / "p", timeout=60)
        line = assert_one_line(proc.returncode, proc.stderr)
        assert text in line, line


def test_a_name_never_leads_out_of_the_output_folder(files, tmp_path, monkeypatch):
    """`name = "../../x"`: refused before anything is written, wherever the run starts."""
    monkeypatch.chdir(tmp_path)
    before = set(Path(tmp_path).parent.parent.iterdir())
    proc = run_cli("run", files["escape.toml"], "--no-figures", timeout=60)
    assert proc.returncode == 2 and "not a plain name" in one_message(proc.stderr)
    assert set(Path(tmp_path).parent.parent.iterdir()) == before
    assert not (tmp_path / "results").exists()
    with pytest.raises(InputError, match="not a plain name"):
        api.default_out_dir(load_scenario(files["escape.toml"]))


# ---- busload: streamed, bounded, and never silent about a cut-off log ----------------------

def _write_log(path: Path, messages) -> None:
    """A log in the format of path's suffix, written by python-can."""
    import can
    with can.Logger(str(path)) as writer:
        for m in messages:
            writer.on_message_received(m)


def _messages(n: int, t0_s: float = 1000.0, dt_s: float = 0.001):
    import can
    return [can.Message(timestamp=t0_s + i * dt_s, arbitration_id=0x100 + i % 8, data=bytes([i % 256] * 8),
                        is_extended_id=False, channel=0) for i in range(n)]


def test_busload_two_frames_1e7_s_apart_allocate_no_window_each():
    """18.6 GB were seen: one array entry per 10 ms window over the whole span. Streamed,
    the two frames cost two windows of each size."""
    import tracemalloc
    from fmu_setm.can_bus.busload import busload
    # 000#0000000000000000: 127 bits, 254 us at 500 kbit/s (tests/test_can_timing.py)
    frames = [(0.0, 0x000, bytes(8), False), (1e7, 0x000, bytes(8), False)]
    tracemalloc.start()
    try:
        r = busload(frames, 500_000)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 2_000_000, peak          # 1e9 windows of 8 bytes would be 8 GB
    assert r["frames"] == 2
    assert r["load_pct_per_1s_start_s"] == [0.0, 1e7]
    # each 1 s window holds one 127-bit frame: 254 us of bus time
    assert r["load_pct_per_1s"] == pytest.approx([0.0254, 0.0254])
    assert r["load_pct_peak_10ms"] == pytest.approx(2.54)
    assert r["duration_s"] == pytest.approx(1e7 + 254e-6)


def test_busload_memory_does_not_grow_with_the_log(tmp_path):
    """A long candump log read by python-can: the peak of what busload allocates stays
    the same for 20 000 frames as for 2 000 (nothing kept per frame)."""
    import tracemalloc
    from fmu_setm.can_bus.busload import busload
    peaks = []
    for n in (2_000, 20_000):
        path = tmp_path / f"long{n}.log"
        _write_log(path, _messages(n, dt_s=0.0005))
        tracemalloc.start()
        try:
            r = busload(path, 500_000)
            _, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        assert r["frames"] == n and not r["warnings"]
        peaks.append(peak)
    assert peaks[1] < 1.5 * peaks[0] + 200_000, peaks


def test_busload_counts_frames_out_of_time_order():
    from fmu_setm.can_bus.busload import busload
    frames = [(10.0, 0x000, bytes(8), False), (10.5, 0x000, bytes(8), False),
              (12.0, 0x000, bytes(8), False), (10.2, 0x000, bytes(8), False)]   # 1.8 s back: too late
    r = busload(frames, 500_000)
    assert r["frames"] == 4 and r["frames_out_of_order"] == 1
    assert r["total_bits"] == 4 * 127
    assert sum(r["load_pct_per_1s"]) == pytest.approx(3 * 0.0254)
    assert "out of time order" in r["warnings"][0]


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log", ".csv", ".trc"])
def test_a_truncated_log_is_a_counted_warning_or_an_error(tmp_path, suffix):
    """A real log written by python-can, cut at 60 % of its bytes: busload reads what is
    whole and says the log was cut off (warning, exit 0), or refuses it (exit 2); it never
    reports a part as the whole without a word."""
    from fmu_setm.can_bus.busload import busload
    n = 3000
    whole = tmp_path / f"whole{suffix}"
    _write_log(whole, _messages(n))
    full = busload(whole, 500_000)
    assert full["frames"] == n and not full["warnings"] and not full["truncated"]
    data = whole.read_bytes()
    at = int(0.6 * len(data))
    if suffix != ".blf":
        # inside a line: a text log cut exactly at a line end is a shorter log, whole
        # (a candump log has no trailer to tell)
        at = data.index(b"\n", at) + 5
    cut = tmp_path / f"cut{suffix}"
    cut.write_bytes(data[:at])
    proc = run_cli("busload", cut, "--bitrate", "500000", "--json", timeout=60)
    assert "Traceback" not in proc.stderr
    lines = messages(proc.stderr)
    assert len(lines) == 1, proc.stderr
    if proc.returncode == 0:
        import json
        r = json.loads(proc.stdout)
        assert r["truncated"] and r["warnings"], r
        assert 0 < r["frames"] < n
        assert lines[0].startswith(f"fmu-setm: warning: {cut}: ") and "cut off" in lines[0]
    else:
        assert proc.returncode == 2 and lines[0].startswith("fmu-setm: error: "), proc.stderr
