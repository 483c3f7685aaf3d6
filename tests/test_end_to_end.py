"""A short scenario through every layer: FMUs, ECUs, bus, log, summary, trace, figures.
Counts are checked against the log as can-utils, cantools and python-can read it."""

import csv
import dataclasses
import json
import subprocess
import sys

import can
import pytest

from fmu_setm.can_bus.dbc import DBC_PATH, actuator_frame_id, state_frame_id
from fmu_setm.can_bus.timing import frame_bits
from fmu_setm import api
from fmu_setm.errors import InputError
from fmu_setm.results.plots import FIGURES

from conftest import tool


@pytest.fixture(scope="module")
def short_run(tmp_path_factory, fmu_dir):
    import fmu_setm.scenario as config
    sc = dataclasses.replace(config.load_scenario("paper"), duration_s=3.0)
    out = tmp_path_factory.mktemp("run")
    summary = api.run(sc, out, fmu_dir=fmu_dir)
    return sc, out, summary


def test_summary_has_the_documented_keys(short_run):
    _, out, s = short_run
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["bus"]["frames"] == s["bus"]["frames"]
    for v in on_disk["vehicles"]:
        for key in ("name", "control_updates", "frames_sent", "reduction_pct", "min_inter_event_s",
                    "mean_inter_event_s", "peak_accel_mps2"):
            assert key in v
    for key in ("frames", "log", "dbc", "interface", "channel"):
        assert key in on_disk["bus"]
    for key in ("violations", "min_spacing_m", "spacing_bounds_m", "speed_bounds_mps"):
        assert key in on_disk["constraints"]
    for key in ("settling_time_s", "max_error_after_settling_m", "final_error_m"):
        assert key in on_disk["formation"]
    assert on_disk["bus"]["log"] == "bus.log"
    assert on_disk["bus"]["interface"] == "simbus"      # the in-process default


def test_frame_counts_agree_with_the_log_read_by_python_can(short_run):
    sc, out, s = short_run
    msgs = list(can.LogReader(str(out / "bus.log")))
    epoch = s["bus"]["log_epoch_s"]
    assert epoch == 1_000_000_000.0                      # the fixed default
    assert len(msgs) == s["bus"]["frames"] == sum(v["frames_sent"] for v in s["vehicles"])
    for i, v in enumerate(s["vehicles"]):
        acts = [m for m in msgs if m.arbitration_id == actuator_frame_id(i + 1)]
        states = [m for m in msgs if m.arbitration_id == state_frame_id(i + 1)]
        assert v["control_updates"] == len(acts)
        assert v["frames_sent"] == len(acts) + len(states)
        assert 0 < v["control_updates"] < sc.n_steps          # event-triggered, not periodic
        gaps = [b.timestamp - a.timestamp for a, b in zip(acts, acts[1:])]
        # the log counts microseconds, near 1e9 s
        assert min(gaps) == pytest.approx(v["min_inter_event_s"], abs=1e-6)
    # stamped with simulation time at each frame's end plus the epoch: inside the run,
    # and no two frames overlap on the wire (each needs its exact length at 500 kbit/s)
    assert all(0.0 < m.timestamp - epoch <= sc.duration_s for m in msgs)
    for a, b in zip(msgs, msgs[1:]):
        assert b.timestamp - a.timestamp >= (frame_bits(b.arbitration_id, bytes(b.data)) - 3) / 500_000 - 1e-6


def test_log_is_read_by_can_utils(short_run):
    _, out, s = short_run
    log2long = tool("log2long")
    with open(out / "bus.log") as fh:
        lines = subprocess.run([log2long], stdin=fh, capture_output=True, text=True, check=True).stdout.splitlines()
    assert len(lines) == s["bus"]["frames"]
    assert all(" can0 " in line for line in lines)


def test_every_frame_decodes_with_the_dbc(short_run):
    _, out, s = short_run
    with open(out / "bus.log") as fh:
        proc = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC_PATH)],
                              stdin=fh, capture_output=True, text=True, check=True)
    lines = proc.stdout.splitlines()
    assert len(lines) == s["bus"]["frames"]
    assert all(("ActuatorCmd_" in l or "VehicleState_" in l) and "Unknown" not in l for l in lines)


def test_trace_and_figures(short_run):
    sc, out, s = short_run
    with open(out / "trace.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == s["trace"]["rows"] == int(sc.duration_s / 0.01) + 1
    assert float(rows[1]["t_s"]) == pytest.approx(0.01)
    events = sum(int(r[f"{v.name}_events"]) for r in rows for v in sc.vehicles)
    assert events == sum(v["control_updates"] for v in s["vehicles"])
    for name in FIGURES:
        assert (out / name).stat().st_size > 5000


def test_constraints_hold_through_the_transient(short_run):
    _, _, s = short_run
    assert s["constraints"]["violations"] == 0
    assert not s["constraints"]["nan"]


def test_periodic_rule_updates_every_step(tmp_path, fmu_dir):
    import fmu_setm.scenario as config
    sc = config.with_trigger_mode(dataclasses.replace(config.load_scenario("paper-published"), duration_s=0.1), "periodic")
    s = api.run(sc, tmp_path, fmu_dir=fmu_dir, figures=False, trace_every_s=0.001)
    # 8 frames of about 115 bits each ms offered to a 500 kbit/s bus: the bus carries
    # what it can (about 500 bits a ms), queues overflow and drop
    assert all(v["control_updates"] < 101 for v in s["vehicles"])
    assert s["bus"]["drops"] > 0
    assert s["trace"]["rows"] == 101


def test_cli_run_writes_a_complete_result(tmp_path):
    f = tmp_path / "short.toml"
    from fmu_setm.scenario import builtin_path
    f.write_text(builtin_path("paper").read_text().replace("duration_s = 50.0", "duration_s = 0.5"))
    proc = subprocess.run([sys.executable, "-m", "fmu_setm", "run", str(f), "--out", str(tmp_path / "o"),
                           "--no-figures"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "AV4" in proc.stdout and "reduction" in proc.stdout
    assert proc.stderr == ""          # no progress bar when stderr is not a terminal
    assert (tmp_path / "o" / "summary.json").is_file()


def test_busload_cli_reads_the_run_log_like_the_run_counted_it(short_run):
    _, out, s = short_run
    proc = subprocess.run([sys.executable, "-m", "fmu_setm", "busload", str(out / "bus.log"),
                           "--bitrate", "500000", "--json"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    r = json.loads(proc.stdout)
    assert r["frames"] == s["bus"]["frames"]
    assert r["total_bits"] == s["bus"]["total_bits"]        # exact stuffing, same frames
    # the same bits over the run's 3 s versus over the log's first-to-last frame span
    assert r["load_pct_mean"] * r["duration_s"] == pytest.approx(s["bus"]["load_pct_mean"] * s["duration_s"])


def test_realtime_paces_the_run_to_the_wall_clock(tmp_path, fmu_dir):
    """--realtime SPEED: simulated time never runs ahead of SPEED x the wall clock."""
    import time
    import fmu_setm.scenario as config
    sc = dataclasses.replace(config.load_scenario("paper"), duration_s=0.3)
    t0 = time.perf_counter()
    s = api.run(sc, tmp_path, fmu_dir=fmu_dir, figures=False, realtime=0.5)
    assert time.perf_counter() - t0 >= 0.3 / 0.5
    assert s["realtime_speed"] == 0.5
    with pytest.raises(InputError, match="realtime"):
        api.run(sc, tmp_path / "bad", fmu_dir=fmu_dir, figures=False, realtime=0.0)
