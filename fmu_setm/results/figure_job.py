"""The figures of results.plots drawn by worker processes while the caller goes on (the
summary, the table on the terminal).

The workers are forked, so they find the run's record in this module and nothing of it
is pickled; each imports matplotlib itself, so the parent, which may never draw, does
not pay for that import before it shows its table. This module imports no matplotlib.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

# the drawing jobs (results.plots._DRAWERS), slowest first as measured on the paper
# scenario (fig. 4 about a third of the time): the two ends of the queue finish together
COST_ORDER = ("fig4", "fig6", "fig1", "fig3", "fig2", "fig5", "fig1c")
# the FIGURES of results.plots, in its order (the list wait() returns follows it)
FIGURE_NAMES = (
    "fig1a_longitudinal_tracking.png", "fig1b_lateral_tracking.png", "fig1c_distances.png",
    "fig2a_longitudinal_speed.png", "fig2b_lateral_speed.png", "fig3_inter_event_intervals.png",
    "fig4_trigger_z2_threshold.png", "fig5_weight_norms.png", "fig6_constraint_margins.png",
)

_PR_SET_PDEATHSIG = 1
# what a worker inherits at fork: set just before the pool forks, cleared after
_FORKED_RECORD = None
_PARENT_PID = None
_CONTEXT = None   # a worker's drawing context, made once per worker


class FigureJob:
    """`start_figures` begins, `wait()` returns what write_figures would, `close()` stops
    what has not finished. A figure that fails raises in wait(), with its error."""

    def __init__(self, r, out_dir: Path, workers: int):
        global _FORKED_RECORD, _PARENT_PID
        self.workers = workers
        self.out_dir = Path(out_dir)
        _FORKED_RECORD = r
        _PARENT_PID = os.getpid()
        self._pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork"),
                                         initializer=_worker_start)
        try:
            # (with fork, the executor starts every worker at the first submit)
            self._futures = [self._pool.submit(_draw, which, self.out_dir) for which in COST_ORDER]
        except BaseException:
            self.close()
            raise
        finally:
            _FORKED_RECORD = None

    def wait(self, progress=None) -> list[str]:
        """The names written, in FIGURES' order; progress(done, total) after each figure."""
        written = set()
        for future in as_completed(self._futures):
            try:
                names = future.result()
            except BrokenProcessPool:
                raise RuntimeError("a process drawing the figures died (killed, or out of memory); "
                                   "the figures are incomplete: run again, or with --no-figures") from None
            for name in names:   # progress counts figures, as write_figures' does
                written.add(name)
                if progress is not None:
                    progress(len(written), len(FIGURE_NAMES))
        self.close()
        return [name for name in FIGURE_NAMES if name in written]

    def close(self) -> None:
        """Stop the workers: at once if figures are still being drawn (an error, Ctrl-C),
        so no process goes on writing into the folder, or waits for work, after this one."""
        unfinished = any(not f.done() for f in self._futures)
        # (Python 3.11's executor has no public way to stop a task under way)
        workers = list(getattr(self._pool, "_processes", {}).values()) if unfinished else []
        self._pool.shutdown(wait=False, cancel_futures=True)
        for process in workers:
            process.terminate()
        for process in workers:
            process.join(5.0)


def start_figures(r, out_dir: Path, workers: int | None = None) -> FigureJob | None:
    """The figures of results.plots.write_figures for the record r, drawn into out_dir
    by `workers` processes in the background (default: one per usable core, at most one
    per drawing job); None where that cannot be (one core, no fork on this system, or a
    daemonic process): call write_figures then."""
    if workers is None:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
        workers = min(cores, len(COST_ORDER))
    if (workers < 2 or "fork" not in multiprocessing.get_all_start_methods()
            or multiprocessing.current_process().daemon):   # (a daemon, e.g. a pool's worker, may not fork)
        return None
    return FigureJob(r, out_dir, workers)


def _worker_start() -> None:
    global _CONTEXT
    # a worker dies of Ctrl-C like any program; the parent's handler (fmu_setm.signals)
    # would only note it, and the worker would draw on
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_DFL)
    # and of its parent's end, however it ends (SIGKILL included): an orphan would wait
    # for work for ever, holding the parent's stdout open (Linux: PR_SET_PDEATHSIG)
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        pass
    if os.getppid() != _PARENT_PID:   # the parent ended before the call above
        sys.exit(1)
    from . import plots   # matplotlib: here, in the worker
    _CONTEXT = plots._context(_FORKED_RECORD)


def _draw(which: str, out_dir: Path) -> list[str]:
    from . import plots
    names = []

    def save(fig, name):
        plots._save(fig, out_dir / name)
        names.append(name)

    plots._DRAWERS[which](_CONTEXT, save)
    return names
