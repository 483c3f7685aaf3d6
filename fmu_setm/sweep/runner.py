"""The sweep on Dask: every point not yet done, one task each, rows streamed to disk.

By default a dask.distributed.LocalCluster of `workers` single-threaded worker processes
(one per core); with `scheduler` an existing cluster, the same code path (its workers
need this package installed, the same version; with keep="all" the output folder must
be one they can write, e.g. a shared file system). Each task is fmu_setm.sweep.task.
run_point on one point; rows come back as they finish, go to the journal at once and to
runs.parquet / runs.csv (fmu_setm.sweep.store).

Resume: a point whose row is in the folder already (ok, or failed unless retry_failed)
is not run again, so a killed sweep loses only the runs in flight. A failed run is a
row with its error; a run whose worker died (Dask reschedules it, and gives up after
distributed.scheduler.allowed-failures deaths: KilledWorker) is a failed row too. Ctrl-C
takes the rows already back, cancels the rest, writes the tables and raises
SweepInterrupted (a KeyboardInterrupt).
"""

from __future__ import annotations

import logging
import os
import shutil
import signal
import socket
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from .. import signals
from ..errors import InputError
from . import store
from .grid import Grid
from .task import KEEP, empty_row, run_point

INSTALL_HINT = 'pip install "fmu-setm[sweep]" (dask[distributed] and pyarrow)'
PROGRESS_EVERY_S = 1.0


@dataclass
class SweepResult:
    out_dir: Path
    total: int                 # points in the grid
    skipped: int = 0           # done before this call (resume)
    ok: int = 0                # run now, and succeeded
    failed: int = 0            # run now, and failed (rows with their error)
    lost: int = 0              # submitted and never came back (cancelled, interrupted)
    interrupted: bool = False
    wall_s: float = 0.0        # this call, cluster start included
    workers: int = 0
    dashboard: str | None = None
    rows: list[dict] = field(default_factory=list)   # the table: every row of the folder


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C during a sweep, after the tables were written; .result says what is kept."""

    def __init__(self, result: SweepResult):
        super().__init__("sweep interrupted")
        self.result = result


def require_dask() -> None:
    """InputError (one line) when the optional dependencies are missing."""
    missing = []
    for mod in ("distributed", "pyarrow"):
        try:
            __import__(mod)
        except ImportError:
            missing.append(mod)
    if missing:
        raise InputError("sweep", f"needs {' and '.join(missing)}: {INSTALL_HINT}")


def default_workers() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:   # not on Linux
        return os.cpu_count() or 1


def manifest_of(grid: Grid) -> dict:
    return {"format": store.FORMAT, "scenario": grid.scenario, "name": grid.name, "keys": grid.keys,
            "zip": grid.zipped, "seeds": grid.seeds, "duration_s": grid.duration_s, "points": len(grid.points)}


def _check_folder(out: Path, grid: Grid, done: dict[str, dict]) -> None:
    """The folder holds nothing, or a sweep of the same keys on the same base scenario
    (new values and seeds extend it)."""
    old = store.read_manifest(out)
    if old is None:
        if any(out.iterdir()) and not (out / store.JOURNAL).exists():
            raise InputError("out_dir", f"{out} is not empty and holds no sweep; choose a new folder")
        return
    if old.get("name") != grid.name or list(old.get("keys", [])) != grid.keys:
        raise InputError("out_dir", f"{out} holds a sweep of {old.get('name')} over "
                                    f"{', '.join(old.get('keys', [])) or 'seeds only'}; this one is of {grid.name} "
                                    f"over {', '.join(grid.keys) or 'seeds only'}: use another --out")
    by_values = {(tuple(r.get(k) for k in grid.keys), r.get("seed")): r["point_id"] for r in done.values()}
    for p in grid.points:
        pid = by_values.get((tuple(p.values[k] for k in grid.keys), p.seed))
        if pid is not None and pid != p.point_id:
            raise InputError("out_dir", f"{out} ran {p.label()} with another base scenario (changed file or "
                                        "--duration); use another --out")


def _order(grid: Grid, rows: dict[str, dict]) -> list[dict]:
    """The rows in grid order, rows of points outside this grid after them."""
    ids = [p.point_id for p in grid.points if p.point_id in rows]
    rest = [pid for pid in rows if pid not in set(ids)]
    return [rows[pid] for pid in ids + rest]


def task_of(grid_point, out: Path | None, keep: str = "none") -> dict:
    """What a worker gets for one point (run_point's argument); out: the sweep folder
    (where keep="all" puts the run's output; None: nowhere, keep "none" or "summary")."""
    if keep == "all" and out is None:
        raise InputError("keep", "keep=\"all\" needs the sweep's folder")
    run_dir = str((Path(out) / store.RUNS_DIR / grid_point.point_id).resolve()) if out is not None else None
    return {"point_id": grid_point.point_id, "values": dict(grid_point.values), "seed": grid_point.seed,
            "data": grid_point.data, "keep": keep, "run_dir": run_dir, "trace_every_s": None}


def _error_row(task: dict, error: str) -> dict:
    row = empty_row(task)
    row.update(status="failed", error=error, finished_unix_s=time.time())
    return row


def _failure(exc: BaseException) -> str:
    name = type(exc).__name__
    if name == "KilledWorker":
        return ("KilledWorker: the worker process running it died each time it was tried "
                "(distributed.scheduler.allowed-failures); a crash or the worker's memory limit")
    text = " ".join(str(exc).split())
    return f"{name}: {text}" if text else name


# a local cluster's scratch space, inside the sweep's folder while it runs
SCRATCH_DIR = ".dask-scratch"


def open_client(workers: int | None = None, scheduler: str | None = None, *, dashboard_address=":8787",
                quiet: bool = False, **cluster_kwargs):
    """(client, cluster or None): a Client of the running cluster at `scheduler`, else of
    a new LocalCluster of `workers` single-threaded worker processes. quiet: the local
    cluster logs nothing below CRITICAL (Dask's own shutdown noise; the rows say what
    failed), else WARNING and up."""
    from distributed import Client, LocalCluster
    if scheduler:
        try:
            return Client(scheduler, timeout="30s"), None
        except (OSError, TimeoutError, ValueError) as exc:   # ValueError: no address Dask can parse
            raise InputError("scheduler", f"no Dask scheduler answers at {scheduler} ({exc}); give its "
                                          "address, e.g. tcp://host:8786") from None
    n = default_workers() if workers is None else int(workers)
    if n < 1:
        raise InputError("workers", f"must be >= 1 (got {n})")
    if not has_bokeh():
        # the dashboard would be a page asking for bokeh: any free port, and not printed
        dashboard_address = ":0"
    import dask
    # worker-saturation 1.0: a worker holds only the run it is running, the rest wait on
    # the scheduler; a worker that dies is then blamed for that run alone (Dask counts a
    # death against every task the worker held, and fails a task after allowed-failures)
    config = {"distributed.scheduler.worker-saturation": 1.0}
    if cluster_kwargs.get("local_directory"):
        # Dask's own temporary files (dask-scratch-space) there too, not in TMPDIR
        config["temporary-directory"] = cluster_kwargs["local_directory"]
    config["distributed.worker.multiprocessing-method"] = "forkserver"
    _start_forkserver_deaf()
    with dask.config.set(config):
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=dashboard_address,
                               silence_logs=logging.CRITICAL if quiet else logging.WARNING, **cluster_kwargs)
    return Client(cluster), cluster


def _start_forkserver_deaf() -> None:
    """Start multiprocessing's fork server (the local cluster's worker processes fork
    from it) with SIGINT ignored: its children keep it ignored, so Ctrl-C on the
    terminal's process group reaches only this process, which closes the cluster.
    Measured before: a worker interrupted while it imported printed a traceback, one
    interrupted holding a semaphore made the resource tracker warn of leaks (6 of 12
    interrupts in the first 2 s of a sweep). SIGINT is ignored here only while the
    server starts (milliseconds: a Ctrl-C exactly then is lost); where there is no fork
    server (not POSIX), it is running already, or this is not the main thread, nothing
    is changed."""
    import multiprocessing
    from multiprocessing import forkserver
    if "forkserver" not in multiprocessing.get_all_start_methods() \
            or threading.current_thread() is not threading.main_thread():
        return
    import multiprocessing.process
    import tempfile
    config = getattr(multiprocessing.process.current_process(), "_config", None)
    if config is not None and "tempdir" not in config:
        # the server listens on a socket in multiprocessing's temporary folder, and a
        # socket's path is at most 107 bytes: under a long TMPDIR (a test's own) it could
        # not bind; /tmp then. _stop_forkserver removes the folder either way
        base = tempfile.gettempdir()
        if len(base) > 60 and os.path.isdir("/tmp"):
            base = "/tmp"
        config["tempdir"] = tempfile.mkdtemp(prefix="pymp-", dir=base)
    handler = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        forkserver.ensure_running()
    finally:
        signal.signal(signal.SIGINT, handler)


def _stop_forkserver() -> None:
    """Stop the fork server and remove the folder multiprocessing made for its socket in
    TMPDIR (pymp-*): a sweep leaves nothing there, whatever the process does next.
    multiprocessing has no public call for either:
    the ones its own tests use, guarded, so a Python without them only leaves the folder."""
    import multiprocessing.process
    from multiprocessing import forkserver
    try:
        forkserver._forkserver._stop()
    except (AttributeError, OSError, ChildProcessError):
        pass
    config = getattr(multiprocessing.process.current_process(), "_config", {})
    tmp = config.pop("tempdir", None)
    if tmp:
        shutil.rmtree(tmp, ignore_errors=True)


def workers_info(client) -> dict:
    """address -> the scheduler's record of every worker (some Dask versions list only the
    first five unless asked for all; older ones know no such argument)."""
    try:
        info = client.scheduler_info(n_workers=-1)
    except TypeError:
        info = client.scheduler_info()
    return dict(info.get("workers", {}))


def has_bokeh() -> bool:
    try:
        import bokeh  # noqa: F401 - the Dask dashboard is drawn with it
    except ImportError:
        return False
    return True


def dashboard_of(client, local: bool = False) -> str | None:
    """The dashboard's address, if it serves one (a local cluster needs bokeh here)."""
    if local and not has_bokeh():
        return None
    try:
        if "dashboard" not in client.scheduler_info().get("services", {}):
            return None
        return client.dashboard_link
    except Exception:  # noqa: BLE001 - no dashboard is no dashboard
        return None


def sweep(grid: Grid, out_dir, *, workers: int | None = None, scheduler: str | None = None,
          keep: str = "none", retry_failed: bool = False, progress=None, on_start=None, client=None,
          task=run_point, quiet: bool = False) -> SweepResult:
    """Run every point of the grid not yet in out_dir; the table of every row.

    workers: LocalCluster worker processes (default: one per core); scheduler: the
    address of a running cluster instead; client: a distributed.Client to use as it is
    (neither started nor closed here). keep: "none", "summary" (each run's summary.json in
    runs/<point_id>/), "all" (each run's output there). progress(state) is called with
    total, skipped, ok, failed, running; on_start(result) once the workers are up
    (result.workers, result.dashboard). task: the function run per point (a test's).
    quiet: the local cluster's log below CRITICAL stays silent."""
    if keep not in KEEP:
        raise InputError("keep", f"must be one of {', '.join(KEEP)} (got {keep!r})")
    t0 = time.perf_counter()
    require_dask()
    created = not Path(out_dir).exists()
    out = store.prepare(out_dir)
    rows = store.read_rows(out)
    _check_folder(out, grid, rows)
    res = SweepResult(out_dir=out, total=len(grid.points))

    def finish() -> SweepResult:
        res.rows = _order(grid, rows)
        store.write_manifest(out, manifest_of(grid))
        store.write_tables(out, grid.keys, res.rows)
        res.wall_s = time.perf_counter() - t0
        return res

    todo = []
    for p in grid.points:
        old = rows.get(p.point_id)
        if old is not None and (old.get("status") == "ok" or not retry_failed):
            res.skipped += 1
        else:
            todo.append(p)
    if not todo:
        return finish()

    from distributed import wait

    own = client is None
    cluster = None
    # a local cluster's workers keep their scratch space (dask-scratch-space) in the
    # sweep's folder, not in TMPDIR, and it goes when the cluster does
    scratch = out / SCRATCH_DIR if own and not scheduler else None
    if own:
        try:
            kwargs = {"local_directory": str(scratch)} if scratch is not None else {}
            # a Ctrl-C while the cluster starts is noted and acted on once it is up (the
            # loop below), so that the cluster is closed, not left half made
            with signals.deferred():
                client, cluster = open_client(workers, scheduler, quiet=quiet, **kwargs)
        except BaseException:
            _stop_forkserver()
            if scratch is not None:
                shutil.rmtree(scratch, ignore_errors=True)
            if created and not any(out.iterdir()):
                out.rmdir()   # nothing ran: leave no trace of this call
            raise
    store.write_manifest(out, manifest_of(grid))
    journal = store.Journal(out)
    token = uuid.uuid4().hex[:8]
    pending: dict = {}
    try:
        from .worker import SweepWorkerPlugin
        client.register_plugin(SweepWorkerPlugin((socket.gethostname(), os.getpid())))
        info = workers_info(client)
        res.workers = len(info)
        threads = sum(int(w.get("nthreads", 1)) for w in info.values()) or 1
        res.dashboard = dashboard_of(client, local=cluster is not None)
        if on_start is not None:
            on_start(res)
        tasks = {}
        for p in todo:
            t = task_of(p, out, keep)
            key = f"fmu-setm-run-{p.point_id}-{token}"
            tasks[key] = t
            fut = client.submit(task, t, key=key, pure=False)
            pending[fut] = t
        last_write = last_progress = time.monotonic()
        write_every_s = store.WRITE_EVERY_S
        running = 0

        def take(fut) -> None:
            if fut.status in ("pending", "lost"):
                # done when wait() returned, then its result went with a worker that died:
                # the scheduler runs it again; it stays pending until that ends
                return
            t = pending.pop(fut)
            if fut.status == "finished":
                row = fut.result()
            elif fut.status == "error":
                row = _error_row(t, _failure(fut.exception()))
            else:   # cancelled: not run, not a row (a rerun does it)
                res.lost += 1
                return
            summary = row.pop("_summary", None)
            if summary is not None:
                _write_summary(out / store.RUNS_DIR / t["point_id"], summary)
            journal.append(row)
            rows[t["point_id"]] = row
            if row.get("status") == "ok":
                res.ok += 1
            else:
                res.failed += 1

        def report() -> None:
            if progress is not None:
                progress({"total": res.total, "skipped": res.skipped, "ok": res.ok, "failed": res.failed,
                          "running": running, "todo": len(todo)})

        report()
        try:
            while pending:
                signals.check()   # a signal only noted (inside signals.deferred()) acts here
                try:
                    done, _ = wait(list(pending), timeout=PROGRESS_EVERY_S, return_when="FIRST_COMPLETED")
                except TimeoutError:   # nothing finished in this second
                    done = set()
                for fut in done:
                    take(fut)
                now = time.monotonic()
                if now - last_progress >= PROGRESS_EVERY_S or done:
                    if now - last_progress >= PROGRESS_EVERY_S:
                        running = _running(client, tasks)
                        last_progress = now
                    # what the scheduler assigned, at most what can execute at once
                    running = min(running, len(pending), threads)
                    report()
                if now - last_write >= write_every_s:
                    store.write_tables(out, grid.keys, _order(grid, rows))
                    last_write = time.monotonic()
                    # a big table takes long to write: write it less often, at most 5 % of the time
                    write_every_s = max(store.WRITE_EVERY_S, 20.0 * (last_write - now))
        except KeyboardInterrupt:
            res.interrupted = True
            # what is back already is kept; the rest is cancelled
            for fut in [f for f in pending if f.status in ("finished", "error")]:
                take(fut)
            res.lost += len(pending)
            # the journal is the truth: a row the interrupt caught between the journal and
            # the table goes into the table too
            rows.update(store.read_rows(out))
            finish()
            _cancel(client, list(pending))
            raise SweepInterrupted(res) from None
        return finish()
    finally:
        journal.close()
        if own:
            try:
                close_client(client, cluster)
            finally:
                if scratch is not None:
                    shutil.rmtree(scratch, ignore_errors=True)


def _running(client, tasks: dict) -> int:
    try:
        processing = client.processing()
    except Exception:  # noqa: BLE001 - a progress figure only
        return 0
    return sum(1 for keys in processing.values() for k in keys if k in tasks)


def _cancel(client, futures) -> None:
    try:
        client.cancel(futures, force=True)
    except Exception:  # noqa: BLE001 - the cluster goes away next anyway
        pass


def close_client(client, cluster) -> None:
    """Close what open_client opened: the client, a local cluster and its fork server."""
    try:
        client.close(timeout=10)
    finally:
        if cluster is not None:
            try:
                cluster.close(timeout=30)
            finally:
                _stop_forkserver()


def _write_summary(folder: Path, summary: dict) -> None:
    import json
    folder.mkdir(parents=True, exist_ok=True)
    tmp = folder / "summary.json.part"
    tmp.write_text(json.dumps(summary, indent=2) + "\n")
    tmp.replace(folder / "summary.json")
