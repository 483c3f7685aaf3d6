"""fmu-setm sweep: the grid and its validation, rows on a Dask cluster against in-process
runs of the same points, resume, a failing point, a worker that dies, Ctrl-C, the report.

The Dask tests skip, saying why, where dask.distributed or pyarrow is missing (the
optional extra `pip install ".[sweep]"`; the CI installs it). Scenarios are the paper's
cut to 1 s, so a run takes a fraction of a second."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from statistics import median

import pytest

import fmu_setm
from fmu_setm.errors import InputError
from fmu_setm.sweep.grid import build_grid, combos, parse_seeds, parse_set, parse_values, scenario_from_data
from fmu_setm.sweep.task import METRICS, run_point

from cli_text import assert_fits, messages, one_message

ROOT = Path(fmu_setm.__file__).resolve().parents[1]
DURATION_S = 1.0
ENV = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))


def run_cli(*args, timeout=300, **kw):
    return subprocess.run([sys.executable, "-m", "fmu_setm", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=ENV, **kw)


def one_line(err: str) -> str:
    """The one message on stderr, its wrapping at 100 columns undone."""
    return one_message(err)


# ---- the grid (no Dask needed) -------------------------------------------------------------------

def test_ranges_include_stop_in_decimal_steps():
    assert parse_values("trigger.delta2", "0.1:0.9:0.2") == (0.1, 0.3, 0.5, 0.7, 0.9)
    assert parse_values("k", "1:7:3") == (1, 4, 7)
    assert all(isinstance(v, int) for v in parse_values("k", "1:7:3"))
    assert parse_values("k", "0:1:0.3") == (0.0, 0.3, 0.6, 0.9)      # STOP not reached: not added
    assert parse_values("k", "3:1:-1") == (3, 2, 1)
    assert parse_values("k", "2,4.5,fixed,true") == (2, 4.5, "fixed", True)
    for bad in ("1:2:0", "1:2:-1", "1:2", "a:b:c", "1,,2"):
        with pytest.raises(InputError):
            parse_values("k", bad)
    assert parse_values("k", "1.5,1.5,1.0") == (1.5, 1.5, 1.0)   # a zipped group may repeat values


def test_seeds_and_set_words():
    assert parse_seeds("1-5,9") == [1, 2, 3, 4, 5, 9]
    assert parse_seeds("3,1") == [3, 1]
    for bad in ("5-1", "x", "1,1", "1-3,2"):
        with pytest.raises(InputError):
            parse_seeds(bad)
    assert parse_set("vehicles[2].mass_kg=1500,1600").key == "vehicles[2].mass_kg"
    for bad in ("noequals", "=1", "seed=1,2", "a..b=1", "a[x]=1"):
        with pytest.raises(InputError):
            parse_set(bad)


def test_axes_cross_and_zip():
    a, b, c = parse_set("x=1,2,3"), parse_set("y=10,20,30"), parse_set("z=5,6")
    crossed = combos([a, b, c])
    assert len(crossed) == 18 and len({tuple(p.values()) for p in crossed}) == 18
    zipped = combos([a, b, c], [["x", "y"]])
    assert [(p["x"], p["y"]) for p in zipped[::2]] == [(1, 10), (2, 20), (3, 30)]
    assert len(zipped) == 6
    with pytest.raises(InputError, match="as many values"):
        combos([a, c], [["*"]])
    with pytest.raises(InputError, match="not a --set key"):
        combos([a, b], [["x", "w"]])


def test_every_point_is_the_scenario_with_its_values():
    g = build_grid("paper", ["vehicles[2].mass_kg=1500,1600", "controller.k2_per_s=3:5:1",
                             "vehicles[1].initial_deviation_m[0]=-2.0"], seeds="1,7", duration_s=2.0)
    assert len(g.points) == 2 * 3 * 1 * 2
    ids = {p.point_id for p in g.points}
    assert len(ids) == len(g.points)
    for p in g.points:
        sc = scenario_from_data(p.data)
        assert sc.vehicles[2].mass_kg == p.values["vehicles[2].mass_kg"]
        assert sc.controller.k2_per_s == p.values["controller.k2_per_s"] and isinstance(p.values["controller.k2_per_s"], float)
        assert sc.vehicles[1].initial_deviation_m[0] == -2.0
        assert sc.seed == p.seed and sc.duration_s == 2.0
        assert sc.vehicles[0].mass_kg == 1800.0   # untouched keys keep the file's value
    with pytest.raises(InputError, match="are the same scenario"):
        build_grid("paper", ["controller.k2_per_s=4,4.0"])
    # zipped, values may repeat as long as the points differ
    zipped = build_grid("paper", ["controller.k1_per_s=1.5,1.5,1.0", "controller.k2_per_s=6,5,4"],
                        zip_groups=[["*"]])
    assert [tuple(p.values.values()) for p in zipped.points] == [(1.5, 6.0), (1.5, 5.0), (1.0, 4.0)]
    assert zipped.zipped == [["controller.k1_per_s", "controller.k2_per_s"]]
    # the same resolved scenario, the same key, whatever the command that made it
    again = build_grid("paper", ["controller.k2_per_s=3,4,5", "vehicles[2].mass_kg=1500,1600",
                                 "vehicles[1].initial_deviation_m[0]=-2"], seeds="7,1", duration_s=2.0)
    assert {p.point_id for p in again.points} == ids


@pytest.mark.parametrize("words, key", [
    (["--set", "trigger.delta2=0.3,0.005"], "trigger.delta1"),          # the second point breaks delta1 < delta2
    (["--set", "controller.k2_per_s=2,abc"], "controller.k2_per_s"),
    (["--set", "vehicles[7].mass_kg=1500"], "vehicles[7].mass_kg"),
    (["--set", "controller.rbf=1"], "controller.rbf"),
    (["--set", "controller.k2_per_s=1:2:0"], "controller.k2_per_s"),
    (["--seeds", "9-2"], "--seeds"),
    (["--set", "controller.k1_per_s=1,2", "--set", "controller.k2_per_s=1,2,3", "--zip"], "--zip"),
])
def test_a_bad_point_exits_2_with_one_line_before_anything_starts(tmp_path, words, key):
    out = tmp_path / "never"
    proc = run_cli("sweep", "paper", *words, "--duration", DURATION_S, "--out", out, timeout=120)
    assert proc.returncode == 2, proc.stderr
    line = one_line(proc.stderr)
    assert line.startswith(f"fmu-setm: error: {key}: "), line
    assert not out.exists()        # nothing started: not even the folder
    assert proc.stdout == ""


def test_dry_run_lists_the_points():
    proc = run_cli("sweep", "paper", "--set", "trigger.delta2=0.1:0.9:0.2", "--set", "controller.k2_per_s=2,4,6",
                   "--seeds", "1-2", "--duration", "30", "--dry-run", timeout=120)
    assert proc.returncode == 0, proc.stderr
    lines = [ln for ln in proc.stdout.splitlines() if ln.strip()]
    assert lines[-1].startswith("30 points")
    assert len(lines) == 31 and "trigger.delta2=0.9, controller.k2_per_s=6.0, seed=2" in lines[-2]


# ---- on Dask -----------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def dask_cluster():
    pytest.importorskip("distributed", reason="the sweep runs on dask.distributed: pip install \".[sweep]\"")
    pytest.importorskip("pyarrow", reason="the sweep's tables need pyarrow: pip install \".[sweep]\"")
    from distributed import Client, LocalCluster
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0")
    client = Client(cluster)
    yield cluster, client
    client.close()
    cluster.close()


def _workers(client) -> dict:
    """address -> pid of every worker process (a restarted one has a new of each)."""
    return client.run(os.getpid)


def _numbers(row: dict) -> dict:
    return {k: row[k] for k in METRICS + ("updates_per_vehicle", "status", "error")}


def _table(out: Path) -> tuple[list[dict], list[dict], list[dict]]:
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq
    from fmu_setm.sweep import store
    return (pq.read_table(out / "runs.parquet").to_pylist(), pacsv.read_csv(out / "runs.csv").to_pylist(),
            store.read_journal(out))


GRID = ["controller.k2_per_s=2,4"]
SEEDS = "1-3"


@pytest.fixture(scope="module")
def external_sweep(dask_cluster, tmp_path_factory):
    """`fmu-setm sweep ... --scheduler ADDRESS` on a cluster started here."""
    from types import SimpleNamespace
    from fmu_setm.sweep import store
    cluster, client = dask_cluster
    before = _workers(client)
    grid = build_grid("paper", GRID, seeds=SEEDS, duration_s=DURATION_S)
    out = tmp_path_factory.mktemp("sweep") / "k2"
    proc = run_cli("sweep", "paper", "--set", GRID[0], "--seeds", SEEDS, "--duration", DURATION_S,
                   "--scheduler", cluster.scheduler_address, "--keep", "summary", "--out", out)
    rows = list(store.read_rows(out).values())
    return grid, out, SimpleNamespace(proc=proc, rows=rows), before


def test_rows_are_the_numbers_of_in_process_runs(external_sweep, dask_cluster):
    grid, out, res, before = external_sweep
    _, client = dask_cluster
    assert res.proc.returncode == 0, res.proc.stderr
    assert "run now: 6 ok, 0 failed; done before: 0" in res.proc.stdout
    assert f"on {dask_cluster[0].scheduler_address}" in "\n".join(messages(res.proc.stderr))
    rows = {r["point_id"]: r for r in res.rows}
    assert set(rows) == {p.point_id for p in grid.points}
    from fmu_setm.sweep.runner import task_of
    from fmu_setm.sweep.task import remove_worker_fmu_dir
    for p in grid.points:
        row = rows[p.point_id]
        assert row["controller.k2_per_s"] == p.values["controller.k2_per_s"] and row["seed"] == p.seed
        try:
            here = run_point(task_of(p, None))
        finally:
            remove_worker_fmu_dir()   # now, not at the session's end
        assert here["worker"] == "in-process" and row["pid"] != os.getpid()
        assert _numbers(row) == _numbers(here), p.label()
        # --keep summary: the run's own summary.json, whose headline the row carries
        s = json.loads((out / "runs" / p.point_id / "summary.json").read_text())
        assert s["constraints"]["violations"] == row["violations"]
        assert [v["control_updates"] for v in s["vehicles"]] == row["updates_per_vehicle"]
    # the seeds matter (the disturbance), the gain matters: rows differ
    assert len({tuple(r["updates_per_vehicle"]) for r in rows.values()}) > 1
    # the tables say the same as the rows, in grid order
    parquet, csv, journal = _table(out)
    assert [r["point_id"] for r in parquet] == [p.point_id for p in grid.points]
    assert [r["point_id"] for r in csv] == [p.point_id for p in grid.points]
    assert [r["updates"] for r in csv] == [rows[p.point_id]["updates"] for p in grid.points]
    assert sorted(r["point_id"] for r in journal) == sorted(rows)
    assert all(_numbers(parquet[i]) == _numbers(rows[p.point_id]) for i, p in enumerate(grid.points))
    # both workers ran runs, and the same two processes are up after them: none restarted
    assert len({r["worker"] for r in rows.values()}) == 2
    assert {r["pid"] for r in rows.values()} == set(before.values())
    assert _workers(client) == before


def test_a_rerun_skips_the_points_done_and_runs_only_new_ones(external_sweep, dask_cluster):
    from fmu_setm.sweep.runner import sweep
    grid, out, res, _ = external_sweep
    cluster, _ = dask_cluster
    stamps = {r["point_id"]: r["finished_unix_s"] for r in res.rows}
    again = sweep(grid, out, scheduler=cluster.scheduler_address, keep="summary")
    assert (again.skipped, again.ok, again.failed) == (6, 0, 0)
    assert {r["point_id"]: r["finished_unix_s"] for r in again.rows} == stamps
    assert len(_table(out)[2]) == 6            # nothing appended to the journal
    wider = build_grid("paper", ["controller.k2_per_s=2,4,6"], seeds=SEEDS, duration_s=DURATION_S)
    t0 = time.time()
    more = sweep(wider, out, scheduler=cluster.scheduler_address, keep="summary")
    assert (more.skipped, more.ok) == (6, 3)
    new = [r for r in more.rows if r["finished_unix_s"] > t0]
    assert sorted(r["seed"] for r in new) == [1, 2, 3] and {r["controller.k2_per_s"] for r in new} == {6.0}
    assert len(_table(out)[0]) == 9
    # another base scenario in the same folder is refused, not mixed in
    with pytest.raises(InputError, match="another base scenario"):
        sweep(build_grid("paper", GRID, seeds=SEEDS, duration_s=0.5), out, scheduler=cluster.scheduler_address)


def test_a_failing_point_is_a_row_with_its_error(dask_cluster, tmp_path):
    from fmu_setm.sweep.runner import sweep
    cluster, _ = dask_cluster
    # valid as a scenario, fails when the run opens its bus (no such python-can interface)
    grid = build_grid("paper", ["bus.interface=simbus,nosuchbus"], duration_s=0.5)
    res = sweep(grid, tmp_path / "fail", scheduler=cluster.scheduler_address)
    assert (res.ok, res.failed) == (1, 1)
    by = {r["bus.interface"]: r for r in res.rows}
    assert by["simbus"]["status"] == "ok" and by["simbus"]["error"] is None and by["simbus"]["updates"] > 0
    assert by["nosuchbus"]["status"] == "failed" and "nosuchbus" in by["nosuchbus"]["error"]
    assert by["nosuchbus"]["updates"] is None
    parquet, csv, _ = _table(tmp_path / "fail")
    assert [r["status"] for r in parquet] == ["ok", "failed"] == [r["status"] for r in csv]


def test_the_default_local_cluster_gives_the_same_rows(external_sweep, tmp_path):
    grid, _, res, _ = external_sweep
    out = tmp_path / "local"
    proc = run_cli("sweep", "paper", "--set", GRID[0], "--seeds", SEEDS, "--duration", DURATION_S,
                   "--workers", 2, "--out", out)
    assert proc.returncode == 0, proc.stderr
    assert "6 ok, 0 failed" in proc.stdout and "a local cluster of 2 worker processes" in "\n".join(messages(proc.stderr))
    parquet, _, _ = _table(out)
    theirs = {r["point_id"]: r for r in res.rows}
    assert [r["point_id"] for r in parquet] == [p.point_id for p in grid.points]
    for r in parquet:
        assert _numbers(r) == _numbers(theirs[r["point_id"]])
    # a failed row makes the exit status 1; the table is complete anyway
    proc = run_cli("sweep", "paper", "--set", "bus.interface=simbus,nosuchbus", "--duration", 0.3,
                   "--workers", 1, "--out", tmp_path / "fails")
    assert proc.returncode == 1, proc.stderr
    assert "1 ok, 1 failed" in proc.stdout and "failed: bus.interface=nosuchbus, seed=1: bus.interface:" in proc.stdout


def _sigint_in_new_group():
    os.setsid()
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _ctrl_c_when(argv, env, ready, poll_s: float = 0.05) -> tuple[int, str]:
    """Start argv in a process group of its own, and Ctrl-C the whole group (as a terminal
    does: the worker processes too) once ready(process) is true; (exit status, stderr)."""
    p = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=_sigint_in_new_group)
    try:
        deadline = time.monotonic() + 120
        while p.poll() is None and time.monotonic() < deadline and not ready(p):
            time.sleep(poll_s)
        assert p.poll() is None, "the sweep ended before it could be interrupted"
        os.killpg(p.pid, signal.SIGINT)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    return p.returncode, err


def _worker_processes(p) -> list:
    """The worker processes under p (not multiprocessing's resource tracker or fork server)."""
    import psutil   # a dependency of dask.distributed
    out = []
    try:
        children = psutil.Process(p.pid).children(recursive=True)
    except psutil.Error:
        return out
    for c in children:
        try:
            line = " ".join(c.cmdline())
        except psutil.Error:       # it ended meanwhile (a short-lived helper)
            continue
        if "resource_tracker" not in line and "forkserver" not in line:
            out.append(c)
    return out


def test_ctrl_c_leaves_a_consistent_table_and_the_rerun_completes_it(tmp_path):
    pytest.importorskip("distributed", reason="the sweep runs on dask.distributed: pip install \".[sweep]\"")
    pytest.importorskip("pyarrow", reason="the sweep's tables need pyarrow: pip install \".[sweep]\"")
    out = tmp_path / "ctrlc"
    # a TMPDIR of its own: the sweep leaves nothing there (Dask's scratch space lives in the
    # sweep's folder while it runs and goes with the cluster), interrupted or not
    tmpdir = tmp_path / "tmpdir"
    tmpdir.mkdir()
    env = dict(ENV, TMPDIR=str(tmpdir))
    argv = [sys.executable, "-m", "fmu_setm", "sweep", "paper", "--set", "controller.k2_per_s=1:5:1",
            "--seeds", "1-4", "--duration", "1", "--workers", "2", "--out", str(out)]
    journal = out / "runs.jsonl"
    returncode, err = _ctrl_c_when(argv, env, lambda p: journal.is_file()
                                   and len(journal.read_text().splitlines()) >= 2)
    assert returncode == 130, err
    lines = messages(err)   # each message with its wrapping at 100 columns undone
    assert "Traceback" not in err and len(lines) == 2, err    # the start note, then one message
    assert_fits(err)
    assert lines[0].startswith("fmu-setm: sweep paper: 20 runs to do"), err
    assert lines[1].startswith("fmu-setm: interrupted;") and "rerun the same command" in lines[1], err
    parquet, csv, journal_rows = _table(out)
    ids = [r["point_id"] for r in parquet]
    assert 2 <= len(ids) < 20
    assert ids == [r["point_id"] for r in csv]
    assert sorted(ids) == sorted(r["point_id"] for r in journal_rows)     # no row half written, none lost
    assert all(r["status"] == "ok" and r["updates"] > 0 for r in parquet)  # the interrupt failed no run
    kept = {r["point_id"]: r["finished_unix_s"] for r in parquet}
    assert list(tmpdir.iterdir()) == [] and not (out / ".dask-scratch").exists()

    proc = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert list(tmpdir.iterdir()) == [] and not (out / ".dask-scratch").exists()
    assert f"done before: {len(kept)}" in proc.stdout
    parquet, csv, journal_rows = _table(out)
    assert len(parquet) == len(csv) == 20 == len(journal_rows)   # each point run once, over both calls
    assert all(r["finished_unix_s"] == kept[r["point_id"]] for r in parquet if r["point_id"] in kept)


# ---- a worker that dies --------------------------------------------------------------------------------

def _dying_task(task: dict) -> dict:
    """Kills its worker process: always for seed 2, once (a marker file) for seed 3."""
    marker = Path(task["marker_dir"]) / f"died-{task['seed']}"
    if task["seed"] == 2 or (task["seed"] == 3 and not marker.exists()):
        marker.touch()
        os.kill(os.getpid(), signal.SIGKILL)   # its plant FMU stays in the worker's local directory: Dask purges it
    return run_point(task)


@pytest.mark.slow
def test_a_worker_that_dies_loses_no_row(tmp_path):
    pytest.importorskip("distributed", reason="the sweep runs on dask.distributed: pip install \".[sweep]\"")
    pytest.importorskip("pyarrow", reason="the sweep's tables need pyarrow: pip install \".[sweep]\"")
    import cloudpickle
    import dask
    from fmu_setm.sweep import runner
    cloudpickle.register_pickle_by_value(sys.modules[__name__])   # the workers cannot import this test file
    grid = build_grid("paper", seeds="1-4", duration_s=0.5)
    real_task_of = runner.task_of
    with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
        client, cluster = runner.open_client(2, dashboard_address=":0")   # the sweep's own cluster
        try:
            runner.task_of = lambda p, out, keep="none": dict(real_task_of(p, out, keep), marker_dir=str(tmp_path))
            res = runner.sweep(grid, tmp_path / "dies", client=client, task=_dying_task)
        finally:
            runner.task_of = real_task_of
            client.close()
            cluster.close()
    by_seed = {r["seed"]: r for r in res.rows}
    assert sorted(by_seed) == [1, 2, 3, 4]
    assert by_seed[2]["status"] == "failed" and by_seed[2]["error"].startswith("KilledWorker")
    # seed 3 killed its first worker; the nanny restarted it and the run was done again
    assert all(by_seed[s]["status"] == "ok" for s in (1, 3, 4))
    assert (tmp_path / "died-3").exists()
    assert len(_table(tmp_path / "dies")[0]) == 4


# ---- the report ------------------------------------------------------------------------------------------

def test_report_table_and_line_plots(external_sweep):
    from fmu_setm.sweep import report as rep
    grid, out, res, _ = external_sweep
    proc = run_cli("sweep", "report", out, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert_fits(proc.stdout, proc.stderr)
    r = rep.report(out)
    rows = [x for x in _table(out)[0] if x["status"] == "ok"]   # the earlier tests' rows too
    values = sorted({x["controller.k2_per_s"] for x in rows})
    assert [p["values"]["controller.k2_per_s"] for p in r["points"]] == values
    for p in r["points"]:
        mine = [x for x in rows if x["controller.k2_per_s"] == p["values"]["controller.k2_per_s"]]
        ups = [x["updates_max"] for x in mine]
        assert p["updates_max"] == {"worst": max(ups), "median": median(ups), "best": min(ups)}
        assert p["seeds"] == sorted(x["seed"] for x in mine)
        assert p["violations"]["worst"] == max(x["violations"] for x in mine)
        st = [x["settling_time_s"] for x in mine]
        assert p["settling_time_s"]["worst"] == max(st)
        # the terminal's table has the point's busiest-vehicle updates worst/median/best
        cell = "/".join(f"{v:.0f}" if float(v).is_integer() else f"{v:.1f}"
                        for v in (max(ups), median(ups), min(ups)))
        assert any(cell in line and f"{p['values']['controller.k2_per_s']:g}" in line
                   for line in proc.stdout.splitlines())
    for name in ("updates.png", "settling_time.png", "violations.png", "report.json", "report.csv"):
        assert (out / name).is_file(), name
        assert name in proc.stdout
    for name in ("updates.png", "settling_time.png", "violations.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert max(len(line) for line in proc.stdout.split("\nwrote ")[0].splitlines()) <= 100


def test_the_figures_show_the_updates_the_table_shows():
    """The table's "updates w/m/b" is the busiest vehicle's; so is updates.png (it drew
    the sum over the vehicles)."""
    from fmu_setm.sweep.report import FIGURES, NUMBERS, table_rows
    assert dict((name, col) for col, name in FIGURES)["updates.png"] == "updates_max"
    assert dict((c, t) for c, t, _ in NUMBERS)["updates_max"] == "control updates, busiest vehicle"
    point = {"values": {"seed": 1}, "seeds": [1], "failed": 0,
             "updates_max": {"worst": 7.0, "median": 5.0, "best": 3.0}, "updates": {"worst": 99.0},
             "settling_time_s": {"worst": 1.0, "median": 1.0}, "violations": {"worst": 0},
             "final_error_m": {"worst": 0.01}, "latency_p99_s": {"worst": None}}
    _, rows = table_rows(["seed"], [point])
    assert "7/5/3" in rows[0]


def test_report_heat_maps_mark_violating_points(tmp_path):
    import matplotlib.image as mpimg
    from fmu_setm.sweep import report as rep
    from fmu_setm.sweep import store
    # a folder as a sweep leaves it: its manifest and journal, rows over two keys
    out = tmp_path / "two"
    out.mkdir()
    keys = ["controller.k1_per_s", "trigger.delta2"]
    store.write_manifest(out, {"format": 1, "scenario": "paper", "name": "paper", "keys": keys, "seeds": [1, 2, 3]})
    j = store.Journal(out)
    for k1 in (1.0, 2.0):
        for d2 in (0.3, 0.5, 0.7):
            for seed in (1, 2, 3):
                violating = k1 == 2.0 and d2 == 0.7 and seed == 2
                j.append({"point_id": f"{k1}-{d2}-{seed}", keys[0]: k1, keys[1]: d2, "seed": seed, "status": "ok",
                          "error": None, "updates": int(1000 * k1 + 100 * d2 + seed), "updates_max": seed,
                          "violations": 5 if violating else 0,
                          "settling_time_s": math.inf if (d2 == 0.3 and seed != 3) else 2.0 + seed / 10,
                          "final_error_m": 0.1, "latency_p99_s": 0.001, "wall_s": 1.0})
    j.append({"point_id": "x", keys[0]: 1.0, keys[1]: 0.3, "seed": 4, "status": "failed", "error": "bus: gone"})
    j.close()
    r = rep.report(out)
    cell = {tuple(p["values"].values()): p for p in r["points"]}
    assert len(cell) == 6
    assert cell[(2.0, 0.7)]["violating"] and sum(p["violating"] for p in r["points"]) == 1
    assert cell[(1.0, 0.3)]["failed"] == 1 and cell[(1.0, 0.3)]["errors"] == ["bus: gone"]
    assert cell[(1.0, 0.3)]["settling_time_s"] == {"worst": math.inf, "median": math.inf, "best": 2.3}
    assert cell[(1.0, 0.5)]["updates"]["median"] == 1052
    saved = json.loads((out / "report.json").read_text())
    assert saved["points"][0]["settling_time_s"]["worst"] == "inf"
    for name in ("updates.png", "settling_time.png", "violations.png"):
        img = mpimg.imread(out / name)
        assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
    proc = run_cli("sweep", "report", out, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "points with a violation in some seed (marked red in the figures): 1: controller.k1_per_s=2, " \
           "trigger.delta2=0.7" in " ".join(proc.stdout.split())


def test_report_draws_zipped_keys_as_one_axis(tmp_path):
    from fmu_setm.sweep import report as rep
    from fmu_setm.sweep import store
    out = tmp_path / "zipped"
    out.mkdir()
    keys = ["controller.k1_per_s", "controller.k2_per_s"]
    store.write_manifest(out, {"format": 1, "name": "paper", "keys": keys, "zip": [keys], "seeds": [1]})
    j = store.Journal(out)
    for k1, k2 in ((1.0, 4.0), (1.5, 6.0), (1.25, 5.0)):
        j.append({"point_id": f"{k1}-{k2}", keys[0]: k1, keys[1]: k2, "seed": 1, "status": "ok", "error": None,
                  "updates": int(1000 * k1), "violations": 0, "settling_time_s": 2.4})
    j.close()
    axes, pts = rep._axes(keys, [keys], rep.summarize(keys, store.read_journal(out)))
    assert axes == ["controller.k1_per_s / controller.k2_per_s"]
    assert [p["values"][axes[0]] for p in pts] == ["1/4", "1.5/6", "1.25/5"]
    r = rep.report(out)
    assert sorted(Path(f).name for f in r["files"] if f.endswith(".png")) == \
        ["settling_time.png", "updates.png", "violations.png"]     # one line plot each, not heat maps


def test_report_of_no_sweep_is_one_line(tmp_path):
    proc = run_cli("sweep", "report", tmp_path, timeout=120)
    assert proc.returncode == 2
    assert "no sweep here" in one_line(proc.stderr)


# ---- the benchmark ---------------------------------------------------------------------------------------

@pytest.mark.slow
def test_bench_sweep_measures_both_cluster_sizes():
    pytest.importorskip("distributed", reason="the sweep runs on dask.distributed: pip install \".[sweep]\"")
    from fmu_setm.sweep.bench import bench_sweep, format_bench
    r = bench_sweep("paper", duration_s=0.5, runs_per_worker=2, workers=2, in_process_runs=1)
    one, many = r["one_worker"], r["all_workers"]
    assert one["runs"] == 2 and many["runs"] == 4 and many["workers_used"] == 2
    assert one["runs_per_min"] == pytest.approx(60 * 2 / one["wall_s"])
    # wall times are this machine's figures, never asserted against each other (a loaded
    # machine turns any bound into a coin toss); their arithmetic is
    assert one["task_wall_s_median"] > 0 and r["in_process_wall_s"] > 0
    assert r["per_task_overhead_s"] == pytest.approx(one["wall_s"] / one["runs"] - r["in_process_wall_s"])
    assert r["efficiency"] == pytest.approx(many["runs_per_min"] / (2 * one["runs_per_min"]))
    text = format_bench(r)
    assert "efficiency at 2 workers" in text and max(map(len, text.splitlines())) <= 100
    assert "noise" in text        # an efficiency above 1.00 is a timing's spread, and it says so
    long = format_bench(dict(r, scenario="/a/folder/of/studies/" + "platoon-under-attack-" * 4 + "x.toml"))
    assert_fits(long)
    assert "/a/folder/of/studies/" + "platoon-under-attack-" * 4 + "x.toml" in long.splitlines()


def test_ctrl_c_while_the_cluster_starts_leaves_no_traceback_no_leak_warning_no_trace(tmp_path):
    """Issue 23, item 7: interrupted while its worker processes start (they had imported
    half of Dask, and printed KeyboardInterrupt tracebacks; the resource tracker warned
    of leaked semaphores): the workers ignore Ctrl-C, the sweep closes its cluster once
    it is up, one line, exit 130, nothing in TMPDIR or the sweep's folder but the table.
    Three times, the signal as soon as the worker processes exist."""
    pytest.importorskip("distributed", reason="the sweep runs on dask.distributed: pip install \".[sweep]\"")
    pytest.importorskip("pyarrow", reason="the sweep's tables need pyarrow: pip install \".[sweep]\"")
    for attempt in range(3):
        out = tmp_path / f"start{attempt}"
        tmpdir = tmp_path / f"tmpdir{attempt}"
        tmpdir.mkdir()
        argv = [sys.executable, "-m", "fmu_setm", "sweep", "paper", "--set", "controller.k2_per_s=1:5:1",
                "--duration", "1", "--workers", "2", "--out", str(out)]
        returncode, err = _ctrl_c_when(argv, dict(ENV, TMPDIR=str(tmpdir)), lambda p: len(_worker_processes(p)) >= 2,
                                       poll_s=0.005)
        assert returncode == 130, err
        assert "Traceback" not in err and "resource_tracker" not in err and "KeyboardInterrupt" not in err, err
        lines = messages(err)
        assert lines[-1].startswith("fmu-setm: interrupted;") and len(lines) <= 2, err
        assert list(tmpdir.iterdir()) == [] and not (out / ".dask-scratch").exists()


def test_read_runs_is_the_table_as_pandas(external_sweep):
    """fmu_setm.read_runs: runs.parquet as a DataFrame, row for row the sweep's rows."""
    pd = pytest.importorskip("pandas")
    grid, out, res, _ = external_sweep
    df = fmu_setm.read_runs(out)
    assert isinstance(df, pd.DataFrame)
    # the table as it is now (a rerun test may have added points to this folder)
    parquet, _, _ = _table(out)
    assert df["point_id"].tolist() == [r["point_id"] for r in parquet]
    assert set(p.point_id for p in grid.points) <= set(df["point_id"])
    for name in ("updates", "controller.k2_per_s", "seed", "violations"):
        assert df[name].tolist() == [r[name] for r in parquet], name
    assert [list(v) for v in df["updates_per_vehicle"]] == [r["updates_per_vehicle"] for r in parquet]
    rows = {r["point_id"]: r for r in res.rows}
    first = df.set_index("point_id").loc[grid.points[0].point_id]
    assert first["updates"] == rows[grid.points[0].point_id]["updates"]
