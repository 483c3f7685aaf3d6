"""What a bus engineer counts of each vehicle (fmu_setm.results.bus_metrics): heartbeats
and drift states, bits on the wire, update rates after settling, back-to-back commands,
echoes of a neighbour's state frame; in summary.json, the run and compare tables, the
sweep rows, and `fmu-setm compare --pareto`.

Each number is held against a count made here without the module: a frame's bits from a
bit-level CAN frame written out below, heartbeats and echoes on hand-made frame lists,
back-to-back on a hand-made firing record, and on a short run of the paper (4 s) the
ECUs' own counters and the frames of the record."""

import csv
import dataclasses
import math
import os
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest

import fmu_setm
from fmu_setm.can_bus.dbc import actuator_frame_id, state_frame_id
from fmu_setm import api
from fmu_setm.cli import compare as compare_cli
from fmu_setm.cli import run as run_cli
from fmu_setm.cli.table import WIDTH, widest
from fmu_setm.results import bus_metrics as bm
from fmu_setm.results.compare import Headline, comparison, headline
from fmu_setm.results.summary import formation_errors_m, leader_index, summarize
from fmu_setm.scenario import load_scenario, neighbours_of
from fmu_setm.sim.run import run_scenario
from fmu_setm.sweep.task import METRICS, headline_row

from cli_text import one_message

ROOT = Path(fmu_setm.__file__).resolve().parents[1]
ENV = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
# a headline as compare.json held it before these numbers
OLD_HEADLINE = ("updates", "updates_per_vehicle", "frames", "integrated_error_m_s", "settling_time_s",
                "final_error_m", "peak_accel_mps2", "violations", "bitrate_bps", "offered_load_pct",
                "load_pct_mean", "load_pct_peak_10ms", "latency_s", "drops", "max_error_m", "rta")
NEW_KEYS = ("heartbeats", "drift_states", "bits_on_wire", "updates_per_s_after_settling",
            "updates_per_s_after_3s", "back_to_back", "echo_share", "echo_chance")


# ---- a classic CAN frame, bit by bit (independent of can_bus.timing) ------------------------

def _crc15(bits):
    crc = 0
    for b in bits:
        nxt = b ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= 0x4599
    return [(crc >> (14 - k)) & 1 for k in range(15)]


def _bits(value, n):
    return [(value >> (n - 1 - k)) & 1 for k in range(n)]


def classic_bits_on_wire(frame_id: int, data: bytes) -> int:
    """An 11-bit data frame's bits: SOF .. CRC stuffed (a stuff bit after five equal
    bits, counting towards the next run), then CRC delimiter, ACK slot and delimiter,
    EOF and the 3-bit interframe space."""
    head = [0] + _bits(frame_id, 11) + [0, 0, 0] + _bits(len(data), 4)
    region = head + [b for byte in data for b in _bits(byte, 8)]
    region += _crc15(region)
    stuffed, run, last = 0, 0, None
    for b in region:
        run = run + 1 if b == last else 1
        last = b
        if run == 5:
            stuffed += 1
            last, run = 1 - b, 1   # the stuff bit starts a run of its own value
    return len(region) + stuffed + 1 + 1 + 1 + 7 + 3


def test_the_bit_level_frame_agrees_with_can_bus_timing():
    # 8 bytes, 11-bit id: 111 bits unstuffed, at most 135 (Davis et al.'s bound); zeros stuff
    assert 111 < classic_bits_on_wire(0x000, bytes(8)) <= 135
    from fmu_setm.can_bus.timing import frame_bits
    rng = np.random.default_rng(7)
    for _ in range(200):
        fid = int(rng.integers(0, 0x800))
        data = bytes(rng.integers(0, 256, int(rng.integers(0, 9))).tolist())
        assert frame_bits(fid, data) == classic_bits_on_wire(fid, data), (hex(fid), data.hex())


# ---- the counts on hand-made inputs -------------------------------------------------------------

def test_heartbeats_on_a_hand_made_frame_list():
    # gaps 0.1, 0.5003, 0.0997, 0.5, 0.4999, 0.4994, 0.5006 (half a step of slack: >= 0.4995)
    t = [0.1, 0.6003, 0.7, 1.2, 1.6999, 2.1993, 2.6999]
    assert bm.heartbeat_mask(t, 0.5, 0.001).tolist() == [False, True, False, True, True, False, True]
    # the first frame counts from the start (the start-up exchange at t = 0)
    assert bm.heartbeat_mask([0.5002, 0.6], 0.5, 0.001).tolist() == [True, False]
    # no heartbeat configured: none, whatever the gaps
    assert not bm.heartbeat_mask([1.0, 3.0, 9.0], 0.0, 0.001).any()
    assert bm.heartbeat_mask([], 0.5, 0.001).tolist() == []


def test_back_to_back_on_a_hand_made_firing_record_and_on_frame_times():
    fired = np.array([1, 1, 0, 1, 1, 1, 0, 0, 1, 0, 1], dtype=np.int8)
    assert bm.back_to_back(0.001, fired=fired) == 3          # (0,1), (3,4), (4,5)
    assert bm.back_to_back(0.001, fired=np.zeros(5, np.int8)) == 0
    assert bm.back_to_back(0.001, fired=np.ones(5, np.int8)) == 4
    # no firing record: actuator frames less than 1.5 steps apart
    assert bm.back_to_back(0.001, act_send_times_s=[0.0, 0.001, 0.0035, 0.0045, 0.1]) == 2
    assert bm.back_to_back(0.001, act_send_times_s=[]) == 0


def test_echo_is_one_when_every_event_follows_an_arrival():
    t = np.arange(1001) * 0.001
    arrivals = [0.0103, 0.2502, 0.5007]   # delivered between steps: the next step is inside 1 ms
    window = bm.arrival_window(t, arrivals)
    assert np.nonzero(window)[0].tolist() == [11, 251, 501]
    assert bm.echo([11, 251, 501], window) == (1.0, 3 / 1001)
    assert bm.echo([12, 300], window) == (0.0, 3 / 1001)
    assert bm.echo([], window) == (None, 3 / 1001)
    # a frame stamped on the grid (a bus that delivers at once): its step and the next
    assert np.nonzero(bm.arrival_window(t, [0.3]))[0].tolist() == [300, 301]
    assert not bm.arrival_window(t, [float("nan")]).any()


def test_rates_after_a_time():
    times = [0.5, 1.0, 2.0, 3.0, 3.5, 3.999]
    assert bm.rate_after(times, 3.0, 4.0) == 3.0
    assert bm.rate_after(times, 1.0, 4.0) == pytest.approx(5 / 3)
    assert bm.rate_after(times, math.inf, 4.0) is None      # never settled
    assert bm.rate_after(times, 3.0, 3.0) is None           # no time left


def _fake_run(sc, frames, fired):
    n = int(round(sc.duration_s / sc.step_s))
    return types.SimpleNamespace(scenario=sc, t_s=np.arange(n + 1) * sc.step_s, frames=frames, fired=fired,
                                 sim_stats=None)


def test_every_number_of_a_vehicle_on_a_hand_made_run():
    """AV1 of the paper (neighbours AV2 and AV4), 4 s, on a bus that names no senders."""
    sc = dataclasses.replace(load_scenario("paper"), duration_s=4.0)
    sc = dataclasses.replace(sc, trigger=dataclasses.replace(sc.trigger, max_silence_s=0.5))
    assert sorted(neighbours_of(sc, 0)) == [1, 3]
    a1, s1, s2, s3, s4 = (actuator_frame_id(1), state_frame_id(1), state_frame_id(2), state_frame_id(3),
                          state_frame_id(4))
    data = bytes([0x12, 0x34, 0x00, 0x00, 0xFF, 0x07, 0x80, 0x01])
    events = [11, 301, 521, 1001, 1500, 1501, 2001]
    frames = [(k * 0.001 + 0.0002, a1, data) for k in events]
    states = [0.5002, 0.7, 1.2, 1.5, 1.9994]          # heartbeats: 0.5002 (from t = 0) and 1.2
    frames += [(t, s1, data[:7]) for t in states]
    # neighbours' states arrive just before events 11, 521, 1001, 2001; AV3 (no neighbour) before 301
    frames += [(0.0103, s2, data), (0.5203, s2, data), (1.0007, s2, data), (2.0004, s4, data), (0.3002, s3, data)]
    frames.sort(key=lambda f: f[0])
    fired = np.zeros((4001, 4), dtype=np.int8)
    fired[events, 0] = 1
    got = bm.vehicle_bus_metrics(_fake_run(sc, frames, fired), None, settling_s=1.0)[0]
    bits = len(events) * classic_bits_on_wire(a1, data) + len(states) * classic_bits_on_wire(s1, data[:7])
    assert got == {
        "heartbeats": 2, "drift_states": 3, "bits_on_wire": bits,
        "updates_per_s_after_settling": 4 / 3.0,           # 1001, 1500, 1501, 2001 after 1 s
        "updates_per_s_after_3s": 0.0,
        "back_to_back": 1,                                  # 1500, 1501
        "echo_share": 4 / 7, "echo_chance": 4 / 4001,
    }
    # only the events that follow a neighbour's arrival: every one an echo
    fired[:, 0] = 0
    fired[[11, 521, 1001, 2001], 0] = 1
    assert bm.vehicle_bus_metrics(_fake_run(sc, frames, fired), None, 1.0)[0]["echo_share"] == 1.0
    # without a firing record (the split rig): events and back-to-back from the actuator frames
    got = bm.vehicle_bus_metrics(_fake_run(sc, frames, None), None, 1.0)[0]
    assert got["back_to_back"] == 1 and got["echo_share"] == 4 / 7
    # no heartbeat configured: every state a drift state
    quiet = dataclasses.replace(sc, trigger=dataclasses.replace(sc.trigger, max_silence_s=0.0))
    got = bm.vehicle_bus_metrics(_fake_run(quiet, frames, fired), None, math.inf)[0]
    assert (got["heartbeats"], got["drift_states"], got["updates_per_s_after_settling"]) == (0, 5, None)


# ---- a short run of the paper ----------------------------------------------------------------------

DURATION_S = 4.0


@pytest.fixture(scope="module")
def run4(tmp_path_factory, fmu_dir):
    """(record, summary) of the paper's first 4 s on the simulated bus."""
    sc = dataclasses.replace(load_scenario("paper"), duration_s=DURATION_S)
    r = run_scenario(sc, tmp_path_factory.mktemp("run4"), fmu_dir=fmu_dir)
    return r, summarize(r)


def test_a_run_s_counts_agree_with_its_frames_and_its_ecus(run4):
    r, s = run4
    sc = r.scenario
    assert r.sim_stats is not None   # simbus: each frame's bits as carried
    total = 0
    for i, v in enumerate(s["vehicles"]):
        assert set(NEW_KEYS) <= set(v)
        act = [(t, d) for t, fid, d in r.frames if fid == actuator_frame_id(i + 1)]
        state = [(t, d) for t, fid, d in r.frames if fid == state_frame_id(i + 1)]
        assert v["control_updates"] == len(act) and v["state_broadcasts"] == len(state)
        # the ECU's own counters (no faults: every frame it sent crossed the bus)
        ecu = r.ecu_stats[i]
        assert (v["heartbeats"], v["drift_states"]) == (ecu.heartbeats, ecu.state_broadcasts - ecu.heartbeats)
        assert v["heartbeats"] + v["drift_states"] == v["state_broadcasts"]
        bits = sum(classic_bits_on_wire(actuator_frame_id(i + 1), d) for _, d in act) + \
            sum(classic_bits_on_wire(state_frame_id(i + 1), d) for _, d in state)
        assert v["bits_on_wire"] == bits
        total += bits
        assert v["updates_per_s_after_3s"] == pytest.approx(sum(t >= 3.0 for t, _ in act) / (DURATION_S - 3.0))
        ts = s["formation"]["settling_time_s"]
        assert math.isfinite(ts)
        assert v["updates_per_s_after_settling"] == pytest.approx(sum(t >= ts for t, _ in act) / (DURATION_S - ts))
        f = r.fired[:, i]
        assert v["back_to_back"] == sum(1 for k in range(1, len(f)) if f[k] and f[k - 1])
        assert 0.0 <= v["echo_share"] <= 1.0 and 0.0 < v["echo_chance"] < 0.1
    if set(s["bus"]["frames_by_id"]) == {f"0x{fid(i + 1):03X}" for i in range(len(sc.vehicles))
                                         for fid in (actuator_frame_id, state_frame_id)}:
        assert total == s["bus"]["total_bits"]   # only the vehicles' frames on the bus


def test_the_echo_window_of_a_run_counted_by_hand(run4):
    r, s = run4
    sc = r.scenario
    step = sc.step_s
    for i, v in enumerate(s["vehicles"]):
        ids = {state_frame_id(j + 1) for j in neighbours_of(sc, i)}
        arrivals = [t for t, fid, _ in r.frames if fid in ids]
        inside = set()
        for a in arrivals:
            for k in range(int(a / step) - 1, int(a / step) + 3):
                if 0 <= k < len(r.t_s) and -1e-9 <= k * step - a <= 0.001 + 1e-9:
                    inside.add(k)
        events = np.nonzero(r.fired[:, i])[0]
        assert v["echo_chance"] == pytest.approx(len(inside) / len(r.t_s))
        assert v["echo_share"] == pytest.approx(sum(int(k) in inside for k in events) / len(events))


def test_rms_error_after_settling(run4):
    r, s = run4
    f = s["formation"]
    err = formation_errors_m(r)
    lead = leader_index(r.scenario)
    series = np.delete(err, lead, axis=1).max(axis=1)
    after = series[r.t_s >= f["settling_time_s"]]
    assert f["rms_error_after_settling_m"] == pytest.approx(float(np.sqrt(np.mean(after ** 2))))
    assert 0 < f["rms_error_after_settling_m"] <= f["max_error_after_settling_m"]


def test_never_settled_leaves_the_rates_and_the_rms_none(tmp_path, fmu_dir):
    sc = dataclasses.replace(load_scenario("paper"), duration_s=0.3)   # settles at about 2.4 s
    r = run_scenario(sc, tmp_path, fmu_dir=fmu_dir)
    s = summarize(r)
    assert s["formation"]["settling_time_s"] == math.inf
    assert s["formation"]["rms_error_after_settling_m"] is None
    for v in s["vehicles"]:
        assert v["updates_per_s_after_settling"] is None and v["updates_per_s_after_3s"] is None
    h = headline(s)
    assert h["updates_per_s_after_settling"] is None and h["rms_error_after_settling_m"] is None


def test_headline_and_sweep_row_carry_the_totals_and_maxima(run4):
    _, s = run4
    h = headline(s)
    assert set(h) == set(Headline.__annotations__)
    vs = s["vehicles"]
    for key in ("heartbeats", "drift_states", "bits_on_wire", "back_to_back", "frames_sent",
                "updates_per_s_after_settling", "updates_per_s_after_3s"):
        assert h[key] == pytest.approx(sum(v[key] for v in vs)), key
        assert h[key + "_max"] == max(v[key] for v in vs), key
    for key in ("echo_share", "echo_chance"):
        assert h[key] == pytest.approx(sum(v[key] for v in vs) / len(vs)), key
        assert h[key + "_max"] == max(v[key] for v in vs), key
    assert h["frames_sent"] == sum(v["control_updates"] + v["state_broadcasts"] for v in vs)
    assert h["rms_error_after_settling_m"] == s["formation"]["rms_error_after_settling_m"]
    row = headline_row(s)
    assert set(METRICS) <= set(row)
    for key in ("heartbeats", "bits_on_wire", "frames_sent", "echo_share", "rms_error_after_settling_m",
                "back_to_back_max", "updates_per_s_after_3s"):
        assert row[key] == h[key], key
    assert isinstance(row["bits_on_wire"], int) and isinstance(row["echo_share"], float)


# ---- the tables -----------------------------------------------------------------------------------

def _fits(text):
    assert widest(text) <= WIDTH, "\n".join(line for line in text.splitlines() if len(line) > WIDTH)


def test_the_run_table_shows_the_counts_within_100_columns(run4):
    _, s = run4
    text = run_cli.report(s)
    _fits(text)
    for header in ("heartbeats", "drift states", "kbit on wire", "upd/s settled", "upd/s t>=3s", "back-to-back",
                   "echo %", "chance %"):
        assert header in text
    v = s["vehicles"][0]
    assert f"{v['bits_on_wire'] / 1000:.3f}" in text and f"{100 * v['echo_chance']:.1f}" in text
    assert "RMS" in text


def test_inter_event_times_read_in_ms_with_their_digits_and_never_reads_as_never(run4):
    """Issue 24, item 5: 0.798 ms printed as 0.001 s and 0.208 ms as 0.000 s read as Zeno;
    "error < 0.5 m from never s on"."""
    import copy
    _, s = run4
    s = copy.deepcopy(s)
    s["vehicles"][0]["min_inter_event_s"] = 0.000798
    s["vehicles"][1]["min_inter_event_s"] = 0.000208
    s["vehicles"][2]["mean_inter_event_s"] = 0.3125
    s["formation"]["settling_time_s"] = None
    text = run_cli.report(s)
    _fits(text)
    assert "min IET ms" in text and "mean IET ms" in text
    rows = {}
    for line in text.splitlines():          # the first table: communication per vehicle
        if line.strip().startswith("AV"):
            rows.setdefault(line.split()[0], line.split())
    assert "0.798" in rows["AV1"] and "0.208" in rows["AV2"] and "312" in rows["AV3"]
    assert "from never" not in text and "error never stays < " in text


def test_the_compare_table_fits_with_the_widest_numbers(run4):
    _, s = run4
    rows = {m: headline(s) for m in api.COMPARE_MODES}
    _fits(compare_cli.report(comparison("paper", rows)))
    # the 50 s paper run at 1 kHz: 50,000 updates per vehicle, every one back to back
    wide = dict(headline(s), updates=200000, updates_per_vehicle=[50000] * 4, frames=250000, drops=1999999,
                frames_sent=250000, frames_sent_max=62500, heartbeats=400, heartbeats_max=100,
                drift_states=50000, drift_states_max=12500, bits_on_wire=27_500_000, bits_on_wire_max=6_875_000,
                updates_per_s_after_settling=4000.0, updates_per_s_after_settling_max=1000.0,
                updates_per_s_after_3s=4000.0, updates_per_s_after_3s_max=1000.0, back_to_back=199996,
                back_to_back_max=49999, echo_share=1.0, echo_share_max=1.0, echo_chance=1.0,
                echo_chance_max=1.0, integrated_error_m_s=123.456, final_error_m=12.3456, max_error_m=123.456,
                rms_error_after_settling_m=123.456, violations=49999, peak_accel_mps2=12.345,
                settling_time_s=float("inf"))
    text = compare_cli.report(comparison("paper", {m: wide for m in api.COMPARE_MODES}))
    _fits(text)
    assert "periodic-baseline" in text and "dynamic" in text and "27500.0/6875.0" in text
    # an older compare.json, without the new numbers: dashes, not an error
    old = {k: v for k, v in headline(s).items() if k in OLD_HEADLINE}
    _fits(compare_cli.report(comparison("paper", {"switched": old})))


# ---- compare: the new rules -----------------------------------------------------------------------

def test_compare_runs_the_dynamic_rule_and_the_periodic_baseline(tmp_path, fmu_dir):
    sc = load_scenario("paper")
    assert api.compare_variant(sc, "periodic-baseline").trigger.mode == "periodic"
    assert api.compare_variant(sc, "periodic-baseline").trigger.period_s == sc.trigger.baseline_period_s
    assert api.compare_variant(sc, "dynamic").trigger.mode == "dynamic"
    assert api.compare_variant(sc, "fixed-delta2").trigger.fixed_delta == sc.trigger.delta2
    short = dataclasses.replace(sc, duration_s=0.5)
    res = api.compare(short, tmp_path, modes=["periodic-baseline", "dynamic"], fmu_dir=fmu_dir)
    assert list(res["rules"]) == ["periodic-baseline", "dynamic"]
    base = res["rules"]["periodic-baseline"]
    # 0.2 s period over 0.5 s: t = 0, 0.2, 0.4 s per vehicle
    assert base["updates_per_vehicle"] == [3] * len(sc.vehicles)
    assert res["rules"]["dynamic"]["frames_sent"] > 0
    import json
    saved = json.loads((tmp_path / "periodic-baseline" / "summary.json").read_text())
    assert saved["trigger"]["mode"] == "periodic" and saved["trigger"]["period_s"] == sc.trigger.baseline_period_s


# ---- compare --pareto ---------------------------------------------------------------------------------

def _cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "fmu_setm", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=ENV)


def _one_line(err: str) -> str:
    """The one message on stderr, its wrapping at 100 columns undone."""
    return one_message(err)


def test_compare_pareto_writes_the_curve_and_its_table(tmp_path):
    pytest.importorskip("distributed", reason="--pareto runs on dask.distributed: pip install \".[sweep]\"")
    pytest.importorskip("pyarrow", reason="--pareto's tables need pyarrow: pip install \".[sweep]\"")
    out = tmp_path / "pareto"
    proc = _cli("compare", "paper", "--pareto", "--modes", "dynamic,periodic", "--thresholds", "dynamic=0.1,0.2",
                "--thresholds", "periodic=0.1,0.2", "--duration", 1, "--workers", 2, "--out", out)
    assert proc.returncode == 0, proc.stderr
    _fits(proc.stdout)
    with open(out / "pareto.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [(r["rule"], r["threshold_key"], float(r["threshold"])) for r in rows] == [
        ("dynamic", "trigger.accel_tol_mps2", 0.1), ("dynamic", "trigger.accel_tol_mps2", 0.2),
        ("periodic", "trigger.period_s", 0.1), ("periodic", "trigger.period_s", 0.2)]
    assert all(r["runs"] == "1" and r["failed"] == "0" for r in rows)
    # one run per point, so the means are that run's numbers (runs.csv, the sweep's table)
    with open(out / "runs.csv", newline="") as f:
        runs = {(r["rule"], float(r["threshold"])): r for r in csv.DictReader(f)}
    assert len(runs) == 4
    for r in rows:
        run = runs[(r["rule"], float(r["threshold"]))]
        assert float(r["frames_sent"]) == float(run["frames_sent"]) > 0
        if run["rms_error_after_settling_m"] == "":      # never settled in 1 s: no error after settling
            assert r["rms_error_after_settling_m"] == "" and r["settled"] == "0"
        else:
            assert float(r["rms_error_after_settling_m"]) == pytest.approx(float(run["rms_error_after_settling_m"]))
    # the periodic rule sends one command per period and vehicle: 1 s / 0.1 s + the one at t = 0
    assert float(runs[("periodic", 0.1)]["updates"]) == 4 * 10
    assert (out / "pareto.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "pareto.png" in proc.stdout and "pareto.csv" in proc.stdout


@pytest.mark.parametrize("words, key", [
    (["--modes", "dynamic,nosuch"], "--modes"),
    (["--thresholds", "fixed=1.5"], "trigger.fixed_delta"),
    (["--thresholds", "periodic=0.0005"], "trigger.period_s"),
    (["--thresholds", "dynamic=0,0.1"], "trigger.accel_tol_mps2"),
    (["--thresholds", "switched=0.1,abc"], "--thresholds"),
    (["--modes", "dynamic", "--thresholds", "periodic=0.1"], "--thresholds"),
])
def test_bad_pareto_input_exits_2_with_one_line(tmp_path, words, key):
    out = tmp_path / "bad"
    proc = _cli("compare", "paper", "--pareto", *words, "--duration", 1, "--out", out, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert _one_line(proc.stderr).startswith(f"fmu-setm: error: {key}: ")
    assert proc.stdout == "" and not out.exists()


def test_pareto_flags_without_pareto_exit_2_with_one_line():
    proc = _cli("compare", "paper", "--duration", 1, timeout=120)
    assert proc.returncode == 2
    assert _one_line(proc.stderr) == "fmu-setm: error: --duration: belongs to --pareto"


def test_a_29_bit_and_a_remote_frame_on_a_real_bus_are_counted_in_their_own_format(tmp_path, fmu_dir):
    """On python-can's virtual bus (what a real bus looks like to the package: no
    transmissions of its own) a node sends 29-bit frames and remote frames mid-run: the
    run writes its summary, the bus counts them under their own ids, and its total bits
    are busload's for every frame in the format it had (not an 11-bit data frame)."""
    import threading
    import uuid

    import can

    from fmu_setm.can_bus.busload import Frame, frame_cost
    channel = f"ext-{uuid.uuid4().hex[:6]}"
    sc = dataclasses.replace(load_scenario("paper"), duration_s=1.0)
    stop = threading.Event()

    def intruder():
        bus = can.Bus(interface="virtual", channel=channel)
        try:
            while not stop.is_set():
                bus.send(can.Message(arbitration_id=0x1FFFFFFF, is_extended_id=True, data=b"\x01\x02"))
                bus.send(can.Message(arbitration_id=0x123, is_remote_frame=True, dlc=4))
                stop.wait(0.002)
        finally:
            bus.shutdown()
    t = threading.Thread(target=intruder, daemon=True)
    t.start()
    try:
        s = api.run(sc, tmp_path, bus=f"virtual:{channel}", figures=False, fmu_dir=fmu_dir)
    finally:
        stop.set()
        t.join(5)
    assert (tmp_path / "summary.json").is_file()
    by_id = s["bus"]["frames_by_id"]
    # each in its own format: the remote frame under its id and "remote" (nobody's command)
    # (python-can makes a message 29-bit unless told: 0x123 here is a 29-bit id)
    assert by_id.get("0x1FFFFFFF", 0) > 0 and by_id.get("0x00000123 remote", 0) > 0 and "0x123" not in by_id, by_id
    # every frame of the log in its own format, costed as busload costs it
    import can as _can
    frames = [Frame(float(m.timestamp), m.arbitration_id, bytes(m.data), bool(m.is_extended_id),
                    bool(m.is_remote_frame), bool(m.is_fd), bool(m.bitrate_switch), bool(m.error_state_indicator),
                    m.dlc if m.is_remote_frame else None)
              for m in _can.LogReader(str(tmp_path / "bus.log"))]
    assert len(frames) == s["bus"]["frames"]
    expected = sum(frame_cost(f, sc.bus.bitrate_bps, sc.bus.data_bitrate_bps)[0] for f in frames)
    assert s["bus"]["total_bits"] == expected
