"""One sweep task: one scenario run on a worker, returned as one row.

run_point() is what a Dask worker executes (and what a test calls in-process): it
rebuilds the scenario from the point's TOML data, runs it with the library's api.run
(the numbers of `fmu-setm run`, figures off) in a folder of its own, and returns the
row: the swept values, the seed, every headline number of summary.json, the wall time
and the worker. Whatever goes wrong in the run becomes the row's `error`, never an
exception out of the task: one failed point is one row, not the end of the sweep.

A worker process runs many scenarios, one after the other, and builds the plant FMU
once (a folder of its own, removed when the worker closes). SweepWorkerPlugin makes
each worker process fit for that: SIGINT ignored (a Ctrl-C on the terminal reaches the
whole process group; the client alone decides what to cancel) and, in a worker process
of its own, the interpreter's teardown skipped at exit (fmu_setm.sweep.worker).
"""

from __future__ import annotations

import atexit
import os
import shutil
import socket
import tempfile
import threading
import time
from pathlib import Path

from ..errors import SetmError

# headline numbers in every row, in this order (units in the names; counts are counts)
METRICS = ("updates", "updates_max", "updates_min", "frames", "violations", "settling_time_s",
           "final_error_m", "max_error_m", "integrated_error_m_s", "peak_accel_mps2",
           "offered_load_pct", "load_pct_mean", "load_pct_peak_10ms", "latency_p99_s", "latency_max_s",
           "drops", "bitrate_bps",
           # what a bus engineer counts (results.bus_metrics): all vehicles, and the largest
           # of any one (_max); echo_share and echo_chance: the mean over the vehicles
           "rms_error_after_settling_m", "frames_sent", "frames_sent_max", "heartbeats", "heartbeats_max",
           "drift_states", "drift_states_max", "bits_on_wire", "bits_on_wire_max",
           "updates_per_s_after_settling", "updates_per_s_after_settling_max", "updates_per_s_after_3s",
           "updates_per_s_after_3s_max", "back_to_back", "back_to_back_max", "echo_share", "echo_share_max",
           "echo_chance", "echo_chance_max")
# the integer columns among METRICS (the rest are floats, None where a run has none)
INT_METRICS = ("updates", "updates_max", "updates_min", "frames", "violations", "drops", "bitrate_bps",
               "frames_sent", "frames_sent_max", "heartbeats", "heartbeats_max", "drift_states",
               "drift_states_max", "bits_on_wire", "bits_on_wire_max", "back_to_back", "back_to_back_max")
KEEP = ("none", "summary", "all")

_FMU_LOCK = threading.Lock()
_FMU_DIR: Path | None = None


def worker_fmu_dir() -> Path:
    """This process's folder of the plant FMU (built there by the first run): on a Dask
    worker inside its local directory, which Dask removes when the worker closes and
    purges when a dead worker left it; elsewhere a temporary folder, removed at exit
    (or earlier by remove_worker_fmu_dir())."""
    global _FMU_DIR
    with _FMU_LOCK:
        if _FMU_DIR is None:
            local = _worker_local_directory()
            if local is not None:
                _FMU_DIR = Path(local) / "fmu-setm-fmus"
                _FMU_DIR.mkdir(parents=True, exist_ok=True)
            else:
                _FMU_DIR = Path(tempfile.mkdtemp(prefix="fmu_setm_sweep_fmu_"))
                atexit.register(remove_worker_fmu_dir)
        return _FMU_DIR


def _worker_local_directory() -> str | None:
    try:
        from distributed import get_worker
        return get_worker().local_directory
    except (ImportError, ValueError, AttributeError):
        return None


def remove_worker_fmu_dir() -> None:
    global _FMU_DIR
    with _FMU_LOCK:
        if _FMU_DIR is not None:
            shutil.rmtree(_FMU_DIR, ignore_errors=True)
            _FMU_DIR = None


def headline_row(summary: dict) -> dict:
    """The row's numbers from a run's summary (fmu_setm.results.compare.headline, plus
    the per-vehicle spread and the latency's p99)."""
    from ..results.compare import headline
    h = headline(summary)
    per = [int(u) for u in h["updates_per_vehicle"]]
    lat = h["latency_s"] or {}
    settling = h["settling_time_s"]
    return {
        "updates": int(h["updates"]), "updates_max": max(per), "updates_min": min(per),
        "updates_per_vehicle": per, "frames": int(h["frames"]), "violations": int(h["violations"]),
        # never settled: inf in memory (summary.json writes null), inf in the tables too
        "settling_time_s": float("inf") if settling is None else float(settling),
        "final_error_m": float(h["final_error_m"]), "max_error_m": float(h["max_error_m"]),
        "integrated_error_m_s": float(h["integrated_error_m_s"]),
        "peak_accel_mps2": float(h["peak_accel_mps2"]), "offered_load_pct": float(h["offered_load_pct"]),
        "load_pct_mean": float(h["load_pct_mean"]), "load_pct_peak_10ms": float(h["load_pct_peak_10ms"]),
        "latency_p99_s": float(lat["p99"]) if lat else None, "latency_max_s": float(lat["max"]) if lat else None,
        "drops": int(h["drops"]), "bitrate_bps": int(h["bitrate_bps"]),
        **{m: _number(h.get(m), m in INT_METRICS) for m in METRICS[METRICS.index("rms_error_after_settling_m"):]},
    }


def _number(v, integer: bool):
    """A headline number as the row holds it: int or float, None where there is none."""
    if v is None:
        return None
    return int(v) if integer else float(v)


def empty_row(task: dict) -> dict:
    """A row with every column, the numbers None (a run that failed has none)."""
    return {"point_id": task["point_id"], **task["values"], "seed": task["seed"], "status": None, "error": None,
            **{m: None for m in METRICS}, "updates_per_vehicle": None, "wall_s": None, "started_unix_s": None,
            "finished_unix_s": None, "worker": None, "host": None, "pid": None}


def _one_line(exc: BaseException) -> str:
    if isinstance(exc, SetmError):
        text = f"{exc.key}: {exc.rule}"
    else:
        text = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    return " ".join(part.strip() for part in text.splitlines() if part.strip())


def _where() -> dict:
    try:
        from distributed import get_worker
        address = get_worker().address
    except (ImportError, ValueError):
        address = "in-process"
    return {"worker": address, "host": socket.gethostname(), "pid": os.getpid()}


def run_point(task: dict) -> dict:
    """Run one point; the row (never raises for a failed run).

    task: point_id, values (key -> value), seed, data (the scenario's TOML data),
    keep ("none" | "summary" | "all"), run_dir (where keep="all" puts the whole output;
    a path the worker can write), trace_every_s (None: the scenario's, keep="all" only)."""
    from .. import api
    from .grid import scenario_from_data

    started = time.time()
    t0 = time.perf_counter()
    keep = task.get("keep", "none")
    row = empty_row(task)
    row.update(status="ok", error=None)
    scratch = None
    try:
        sc = scenario_from_data(task["data"])
        if keep == "all":
            out = Path(task["run_dir"])
            every_s = task.get("trace_every_s")
        else:
            scratch = Path(tempfile.mkdtemp(prefix="fmu_setm_sweep_run_"))
            out = scratch
            every_s = sc.duration_s   # no trace wanted: two rows, the cheapest api.run writes
        summary = api.run(sc, out, figures=False, fmu_dir=worker_fmu_dir(), trace_every_s=every_s)
        row.update(headline_row(summary))
        if keep == "summary":
            row["_summary"] = api._jsonable(summary)
    except Exception as exc:  # noqa: BLE001 - a failed run is a row with its error
        row["status"] = "failed"
        row["error"] = _one_line(exc)
    finally:
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)
    row["wall_s"] = time.perf_counter() - t0
    row["started_unix_s"] = started
    row["finished_unix_s"] = time.time()
    row.update(_where())
    return row
