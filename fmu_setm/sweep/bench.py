"""`fmu-setm bench --sweep`: sweep throughput on this machine.

The same point (the scenario as it is, or cut to duration_s) is run
  - in-process, `runs` times after a warm-up: the wall time of one run [s];
  - on a LocalCluster of 1 worker process, `runs_per_worker` tasks, and on one of every
    core (`workers`), `runs_per_worker` tasks per worker; each cluster is started and
    warmed up first (one task per worker: imports, the plant FMU built), so the figure
    is the steady state a long sweep sees. Timed from the first submit to the last
    row back.
Reported: runs per minute with 1 worker and with N, the efficiency (throughput at N
over N times that at 1; 1.0 is linear scaling) and the per-task overhead: the wall time
per task with 1 worker less the in-process run's (what Dask and the worker process add
to each run).
"""

from __future__ import annotations

import os
import socket
import time
from statistics import median

from .. import signals
from ..errors import InputError
from .grid import build_grid
from .runner import close_client, default_workers, open_client, require_dask, task_of, workers_info
from .task import remove_worker_fmu_dir, run_point

DEFAULT_RUNS_PER_WORKER = 4


def _timed_in_process(task: dict, runs: int) -> list[float]:
    walls = []
    for _ in range(runs):
        signals.check()
        t0 = time.perf_counter()
        row = run_point(task)
        walls.append(time.perf_counter() - t0)
        if row["status"] != "ok":
            raise InputError("scenario", f"the benchmark's run fails: {row['error']}")
    return walls


def _timed_on_cluster(task: dict, n_workers: int, runs: int) -> dict:
    from distributed import wait

    from .worker import SweepWorkerPlugin
    client, cluster = open_client(n_workers, dashboard_address=":0", quiet=True)
    try:
        client.register_plugin(SweepWorkerPlugin((socket.gethostname(), os.getpid())))
        workers = list(workers_info(client))
        # warm-up: one task on each worker (imports, the plant FMU)
        warm = [client.submit(run_point, task, pure=False, workers=[w], allow_other_workers=False)
                for w in workers]
        client.gather(warm)
        signals.check()
        t0 = time.perf_counter()
        futures = [client.submit(run_point, task, pure=False) for _ in range(runs)]
        pending = set(futures)
        while pending:
            signals.check()
            try:
                done, pending = wait(list(pending), timeout=1.0, return_when="FIRST_COMPLETED")
            except TimeoutError:
                continue
            pending = set(pending)
        wall_s = time.perf_counter() - t0
        rows = client.gather(futures)
    finally:
        close_client(client, cluster)
    bad = [r for r in rows if r["status"] != "ok"]
    if bad:
        raise InputError("scenario", f"the benchmark's run fails on a worker: {bad[0]['error']}")
    return {"workers": n_workers, "runs": runs, "wall_s": wall_s, "runs_per_min": 60.0 * runs / wall_s,
            "task_wall_s_median": median(r["wall_s"] for r in rows),
            "workers_used": len({r["worker"] for r in rows})}


def bench_sweep(scenario="paper", *, duration_s: float | None = None,
                runs_per_worker: int = DEFAULT_RUNS_PER_WORKER, workers: int | None = None,
                in_process_runs: int = 3) -> dict:
    """Throughput of sweep runs with 1 worker and with `workers` (default: every core);
    see the module's docstring. Returns every number (seconds, runs per minute)."""
    if runs_per_worker < 1:
        raise InputError("runs_per_worker", f"must be >= 1 (got {runs_per_worker})")
    if in_process_runs < 1:
        raise InputError("in_process_runs", f"must be >= 1 (got {in_process_runs})")
    require_dask()
    n = default_workers() if workers is None else int(workers)
    if n < 1:
        raise InputError("workers", f"must be >= 1 (got {n})")
    grid = build_grid(str(scenario), duration_s=duration_s)
    point = grid.points[0]
    task = task_of(point, None)
    try:
        _timed_in_process(task, 1)   # warm-up: imports, the plant FMU
        in_process = median(_timed_in_process(task, in_process_runs))
    finally:
        remove_worker_fmu_dir()      # now, not at exit: the cluster's timing follows
    one = _timed_on_cluster(task, 1, runs_per_worker)
    many = _timed_on_cluster(task, n, runs_per_worker * n) if n > 1 else None
    per_task_1 = one["wall_s"] / one["runs"]
    result = {
        "scenario": grid.name, "simulated_s": float(point.data.get("duration_s", 0.0)),
        "cores": default_workers(), "in_process_wall_s": in_process,
        "in_process_runs_per_min": 60.0 / in_process,
        "one_worker": one, "all_workers": many,
        "per_task_overhead_s": per_task_1 - in_process,
        "per_task_overhead_pct": 100.0 * (per_task_1 - in_process) / in_process,
        "efficiency": (many["runs_per_min"] / (n * one["runs_per_min"])) if many else None,
    }
    return result


def format_bench(r: dict) -> str:
    """The benchmark as lines for the terminal (within 100 columns)."""
    one, many = r["one_worker"], r["all_workers"]
    head = f"sweep benchmark, scenario {r['scenario']}: {r['simulated_s']:g} s simulated per run, {r['cores']} cores"
    if len(head) > 100:   # a long scenario name (a file's path): alone on its line, whole
        head = (f"sweep benchmark, scenario\n{r['scenario']}\n"
                f"  {r['simulated_s']:g} s simulated per run, {r['cores']} cores")
    lines = [head,
             f"  in-process run:        {r['in_process_wall_s']:7.2f} s wall   "
             f"{r['in_process_runs_per_min']:7.1f} runs/min",
             f"  1 worker:              {one['wall_s'] / one['runs']:7.2f} s per run "
             f"{one['runs_per_min']:7.1f} runs/min ({one['runs']} runs)"]
    if many:
        lines.append(f"  {many['workers']} workers:{'':<{13 - len(str(many['workers']))}}"
                     f"{many['wall_s'] / many['runs']:7.2f} s per run {many['runs_per_min']:7.1f} runs/min "
                     f"({many['runs']} runs on {many['workers_used']} workers)")
        lines.append(f"  efficiency at {many['workers']} workers: {r['efficiency']:.2f} "
                     "(1.00: linear scaling; the aim is >= 0.85)")
        lines.append(f"    (one timing each, {one['runs']} and {many['runs']} runs: wall times on a shared machine")
        lines.append("    vary by 10 % or more, so above 1.00 is that noise, not superlinear scaling)")
    else:
        lines.append("  one core: no scaling to measure")
    lines.append(f"  per-task overhead (1 worker against in-process): {r['per_task_overhead_s'] * 1000:.0f} ms "
                 f"({r['per_task_overhead_pct']:.1f} % of a run)")
    lines.append(f"  (the run itself, timed on the worker: {one['task_wall_s_median']:.2f} s)")
    return "\n".join(lines)


# ---- for cli/bench.py: `fmu-setm bench [SCENARIO] --sweep` -------------------------------------------

def main(args) -> int:
    """`fmu-setm bench --sweep`: the table (or --json)."""
    import json
    d = args.sweep_duration
    if d is not None and not (d > 0 and d != float("inf")):
        raise InputError("sweep_duration_s", f"must be > 0 s (got {d})")
    if args.sweep_runs < 1:
        raise InputError("sweep_runs", f"must be >= 1 (got {args.sweep_runs})")
    if args.workers is not None and args.workers < 1:
        raise InputError("workers", f"must be >= 1 (got {args.workers})")
    r = bench_sweep(args.scenario, duration_s=d, runs_per_worker=args.sweep_runs, workers=args.workers)
    print(json.dumps(r, indent=2) if getattr(args, "json", False) else format_bench(r))
    return 0
