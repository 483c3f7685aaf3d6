"""bus.log of a simulated bus is stamped with simulation time plus an epoch (default
1e9 s, `--log-epoch SECONDS|now`), recorded in summary.json, so that every can-utils
reader reads it right (log2asc took a first timestamp below 1 s for "no start yet": a
header per frame through the first second, the rest shifted) and simulation time stays
recoverable: a log line's time minus summary["bus"]["log_epoch_s"], to the microsecond."""

import dataclasses
import json
import math
import re
import subprocess
import sys
import time

import can
import pytest

from fmu_setm.can_bus import make_message
from fmu_setm.can_bus.log import DEFAULT_LOG_EPOCH_S, CandumpLogger
from fmu_setm import api
from fmu_setm.errors import InputError, SetmError
from fmu_setm.nodes.monitor import Monitor
from fmu_setm.scenario import builtin_path, load_scenario

from conftest import tool
from cli_text import messages

# long enough to cross 1 s of simulation time, where log2asc used to go wrong
DURATION_S = 2.0
US = 1_000_000
LOG_LINE = re.compile(r"^\((\d+)\.(\d{6})\) (\S+) ([0-9A-F]{3}|[0-9A-F]{8})#([0-9A-F]*)(?: [RT])?$")


def log_lines(path):
    """(stamp in whole microseconds, channel, id, data) of every line of a candump -l log,
    read as text (no float rounding)."""
    out = []
    for line in path.read_text().splitlines():
        m = LOG_LINE.match(line)
        assert m, line
        out.append((int(m[1]) * US + int(m[2]), m[3], int(m[4], 16), bytes.fromhex(m[5])))
    return out


@pytest.fixture(scope="module")
def short(tmp_path_factory, fmu_dir):
    """A 2 s paper run through the library with the default epoch: its summary, its
    folder, and the frames as the run kept them in memory (simulation time)."""
    out = tmp_path_factory.mktemp("epoch")
    sc = dataclasses.replace(load_scenario("paper-published"), duration_s=DURATION_S)
    kept = {}
    real = api.run_scenario

    def keeping(*args, **kwargs):
        kept["result"] = real(*args, **kwargs)
        return kept["result"]

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(api, "run_scenario", keeping)
        summary = api.run(sc, out, fmu_dir=fmu_dir, figures=False)
    frames = kept["result"].frames
    assert len(frames) == summary["bus"]["frames"] > 500
    assert frames[-1][0] > 1.0
    return summary, out, frames


# ---- the logger and the monitor -------------------------------------------------------


def test_logger_adds_the_offset_in_whole_microseconds(tmp_path):
    path = tmp_path / "o.log"
    times_s = [0.000196, 0.9999995, 1.5, 1.2, 2.000000499]
    with CandumpLogger(path, offset_s=DEFAULT_LOG_EPOCH_S) as logger:
        for t in times_s:
            logger(make_message(0x101, bytes(8), t))
    assert logger.clamped == 1                       # 1.2 after 1.5: clamped before the offset
    stamps = [line.split(" ")[0] for line in path.read_text().splitlines()]
    assert stamps == ["(1000000000.000196)", "(1000000001.000000)", "(1000000001.500000)",
                      "(1000000001.500000)", "(1000000002.000000)"]


def test_logger_without_offset_writes_the_timestamps_as_they_are(tmp_path):
    path = tmp_path / "z.log"
    with CandumpLogger(path) as logger:
        logger(make_message(0x101, bytes(8), 0.123))
    assert path.read_text().startswith("(0.123000) can0 101#")


@pytest.mark.parametrize("bad", [-1.0, math.nan, math.inf, -math.inf, 2.0 ** 32, True, "5"])
def test_logger_refuses_a_bad_offset(tmp_path, bad):
    with pytest.raises(ValueError, match="offset_s"):
        CandumpLogger(tmp_path / "x.log", offset_s=bad)
    assert not (tmp_path / "x.log").exists()


def test_monitor_moves_only_the_log_onto_the_epoch(tmp_path):
    mon = Monitor(tmp_path / "m.log", log_epoch_s=7.0)
    mon.on_frame(make_message(0x081, bytes(6), 0.25), 0.25)
    mon.stop()
    assert mon.frames == [(0.25, 0x081, bytes(6))]          # the metrics stay in simulation time
    assert [m.timestamp for m in can.LogReader(str(tmp_path / "m.log"))] == [7.25]
    with pytest.raises(ValueError, match="kernel"):
        Monitor(tmp_path / "k.log", bus_time_is_simulation=False, log_epoch_s=7.0)


# ---- a run's log, read back -------------------------------------------------------------


def test_summary_records_the_default_epoch(short):
    s, out, _ = short
    assert DEFAULT_LOG_EPOCH_S == 1_000_000_000.0
    on_disk = json.loads((out / "summary.json").read_text())
    assert s["bus"]["log_epoch_s"] == on_disk["bus"]["log_epoch_s"] == DEFAULT_LOG_EPOCH_S
    assert on_disk["bus"]["time_base"] == "simulation"


def test_log_minus_the_epoch_is_simulation_time_for_every_frame(short):
    s, out, frames = short
    epoch_us = round(s["bus"]["log_epoch_s"] * US)
    lines = log_lines(out / "bus.log")
    assert len(lines) == len(frames)
    for (stamp_us, channel, fid, data), (t_s, kept_id, kept_data) in zip(lines, frames):
        assert (stamp_us - epoch_us, channel, fid, data) == (round(t_s * US), "can0", kept_id, kept_data)
    # python-can's reader agrees, to its float's resolution near 1e9 s
    msgs = list(can.LogReader(str(out / "bus.log")))
    assert max(abs(m.timestamp - s["bus"]["log_epoch_s"] - t) for m, (t, _, _) in zip(msgs, frames)) < 1e-6


def test_log2asc_writes_one_header_and_simulation_times(short):
    """log2asc counts from the first frame: each frame's time there is its simulation
    time minus the first frame's."""
    _, out, frames = short
    log2asc = tool("log2asc")
    text = subprocess.run([log2asc, "-I", str(out / "bus.log"), "can0"], capture_output=True, text=True,
                          check=True, timeout=60).stdout
    lines = text.splitlines()
    assert [l for l in lines if l.startswith("date ")] == [lines[0]]
    assert "2001" in lines[0]                           # 1e9 s: 2001-09-09 (local time)
    assert lines[1:3] == ["base hex  timestamps absolute", "no internal events logged"]
    rows = [l.split() for l in lines[3:]]
    assert len(rows) == len(frames)
    t0_us = round(frames[0][0] * US)
    for row, (t_s, fid, data) in zip(rows, frames):
        sec, usec = row[0].split(".")
        assert int(sec) * US + int(usec) == round(t_s * US) - t0_us, row
        assert (row[1], int(row[2], 16), row[3], row[4], int(row[5])) == ("1", fid, "Rx", "d", len(data))
        assert bytes.fromhex("".join(row[6:6 + len(data)])) == data


def test_log2long_reads_every_frame(short):
    _, out, frames = short
    log2long = tool("log2long")
    with open(out / "bus.log") as fh:
        lines = subprocess.run([log2long], stdin=fh, capture_output=True, text=True, check=True,
                               timeout=60).stdout.splitlines()
    pattern = re.compile(r"^\((\d+\.\d{6})\)\s+can0\s+([0-9A-F]{3})\s+\[(\d)\]\s+((?:[0-9A-F]{2} )*[0-9A-F]{2})")
    logged = [line.split(" ")[0][1:-1] for line in (out / "bus.log").read_text().splitlines()]
    assert len(lines) == len(frames) == len(logged)
    for line, stamp, (_, fid, data) in zip(lines, logged, frames):
        m = pattern.match(line)
        assert m, line
        assert (m[1], int(m[2], 16), int(m[3]), bytes.fromhex(m[4].replace(" ", ""))) == (stamp, fid, len(data), data)


def test_busload_reads_the_log_like_the_run_counted_it(short):
    """Windows align to the first frame: the epoch changes nothing in the load."""
    s, out, _ = short
    from fmu_setm.can_bus.busload import busload
    r = busload(out / "bus.log", 500_000)
    assert (r["frames"], r["total_bits"]) == (s["bus"]["frames"], s["bus"]["total_bits"])


# ---- choosing the epoch -------------------------------------------------------------------


def short_toml(tmp_path, duration_s=0.3):
    f = tmp_path / "short.toml"
    f.write_text(builtin_path("paper-published").read_text().replace("duration_s = 50.0", f"duration_s = {duration_s}"))
    return f


def run_cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "fmu_setm", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout)


def test_cli_log_epoch_now_stamps_from_the_wall_clock_and_records_it(tmp_path):
    before = time.time()
    proc = run_cli("run", short_toml(tmp_path), "--out", tmp_path / "o", "--no-figures", "--log-epoch", "now")
    after = time.time()
    assert proc.returncode == 0, proc.stderr
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    epoch = s["bus"]["log_epoch_s"]
    assert before - 1e-6 <= epoch <= after
    assert epoch == round(epoch, 6)                     # whole microseconds
    lines = log_lines(tmp_path / "o" / "bus.log")
    assert len(lines) == s["bus"]["frames"] > 0
    assert all(0 < stamp - round(epoch * US) <= 0.3 * US for stamp, *_ in lines)


def test_library_takes_seconds_and_a_number_as_text(tmp_path, fmu_dir):
    sc = dataclasses.replace(load_scenario("paper-published"), duration_s=0.05)
    s = api.run(sc, tmp_path / "a", fmu_dir=fmu_dir, figures=False, log_epoch_s=0)
    assert s["bus"]["log_epoch_s"] == 0.0              # simulation time as it is
    first = log_lines(tmp_path / "a" / "bus.log")[0][0]
    s = api.run(sc, tmp_path / "b", fmu_dir=fmu_dir, figures=False, log_epoch_s="1234.5")
    assert s["bus"]["log_epoch_s"] == 1234.5
    assert log_lines(tmp_path / "b" / "bus.log")[0][0] == first + 1234_500_000


@pytest.mark.parametrize("bad", [-1, -0.5, math.nan, math.inf, 2.0 ** 32, "later", "", True])
def test_library_refuses_a_bad_epoch(tmp_path, bad):
    with pytest.raises(InputError) as err:
        api.run("paper-published", tmp_path, log_epoch_s=bad)
    assert err.value.key == "log_epoch_s"
    assert not any(tmp_path.iterdir())                  # refused before anything was written


def test_an_epoch_is_refused_on_a_real_bus(tmp_path):
    # a real bus's log carries the kernel's clock; refused before the bus is opened
    with pytest.raises(InputError, match="kernel's clock") as err:
        api.run("paper-published", tmp_path, bus="socketcan:vcan0", log_epoch_s=5.0)
    assert err.value.key == "log_epoch_s"


@pytest.mark.parametrize("value, rule", [("-1", "must be >= 0 s"), ("nan", "must be finite"),
                                         ("inf", "must be finite"), ("soon", "or 'now'"),
                                         ("1e12", "below 2**32 s")])
def test_cli_bad_epoch_exits_2_with_one_line(tmp_path, value, rule):
    proc = run_cli("run", "paper-published", "--out", tmp_path / "o", "--log-epoch", value, timeout=120)
    assert proc.returncode == 2
    lines = messages(proc.stderr)
    assert len(lines) == 1 and "--log-epoch" in lines[0] and rule in lines[0], proc.stderr
    assert not (tmp_path / "o").exists()


# ---- the exported system's bus FMU ----------------------------------------------------------


def test_bus_fmu_declares_the_epoch_and_the_ssd_sets_it(exported):
    from fmpy import read_model_description

    from fmu_setm.fmi.export import BUS_FMU
    from fmu_setm.fmi.ssp import read_ssp
    md = read_model_description(str(exported.fmus[BUS_FMU]))
    var = next(v for v in md.modelVariables if v.name == "log_epoch_s")
    assert (var.type, var.causality, float(var.start)) == ("Real", "parameter", DEFAULT_LOG_EPOCH_S)
    can_component = next(c for c in read_ssp(exported.ssp).components if c.name == "CAN")
    assert ("log_epoch_s", "Real", DEFAULT_LOG_EPOCH_S) in [(n, k, float(v) if k == "Real" else v)
                                                           for n, k, v in can_component.parameters]


@pytest.mark.parametrize("epoch_s", [None, 5.0])
def test_bus_fmu_log_equals_the_in_process_log(exported, tmp_path, fmu_dir, epoch_s):
    from fmu_setm.fmi.fmi2.master import simulate_system
    from fmu_setm.sim.run import run_scenario
    stop_s = 0.5
    params = {"CAN.log_path": str(tmp_path / "gs.log")}
    if epoch_s is not None:
        params["CAN.log_epoch_s"] = epoch_s
    simulate_system(exported.ssp, stop_time_s=stop_s, parameters=params)
    sc = dataclasses.replace(load_scenario("paper"), duration_s=stop_s)
    run_scenario(sc, tmp_path / "inproc", fmu_dir=fmu_dir, log_epoch_s=epoch_s)
    gs = (tmp_path / "gs.log").read_bytes()
    assert gs == (tmp_path / "inproc" / "bus.log").read_bytes()
    first = (DEFAULT_LOG_EPOCH_S if epoch_s is None else epoch_s)
    assert gs.startswith(b"(%d." % int(first))


def test_bus_fmu_refuses_a_negative_epoch(exported, tmp_path):
    from fmu_setm.fmi.fmi2.master import simulate_system
    with pytest.raises(SetmError, match="log_epoch_s must be >= 0 s"):
        simulate_system(exported.ssp, stop_time_s=0.01,
                        parameters={"CAN.log_path": str(tmp_path / "x.log"), "CAN.log_epoch_s": -1.0})
