"""fmu-setm sweep SCENARIO --set KEY=... [--seeds ...]: a grid of full co-simulations on
Dask, one row per run in runs.parquet / runs.csv; `fmu-setm sweep report DIR` (a command
of its own, beside SCENARIO): per grid point over its seeds, worst / median / best, a
table and PNG figures.

Every point is validated before anything starts (one bad point: exit 2, one line). Exit
status 0 when every run of the grid succeeded, 1 when some are rows with an error (the
table is complete either way), 130 on Ctrl-C (the rows back so far kept; rerun the same
command to resume)."""

from __future__ import annotations

import os
import shutil
import signal
import sys
from pathlib import Path

from fmu_setm import signals
from fmu_setm.cli.argtypes import duration_s, workers
from fmu_setm.cli.progress import WIDTH, _is_terminal
from fmu_setm.cli.table import render, wrap
from fmu_setm.errors import InputError

# the library's keys -> this command's flags, for the one error line
FLAGS = {"seeds": "--seeds", "zip": "--zip", "workers": "--workers", "scheduler": "--scheduler",
         "keep": "--keep", "out_dir": "--out", "set": "--set", "sweep": "sweep"}
SHOWN_FAILURES = 5


# wall times measured on 2 cores
EPILOG = """\
examples:
  fmu-setm sweep paper --set controller.k2_per_s=2,4,6 --set trigger.delta2=0.1:0.9:0.2 \\
      --seeds 1-20 --duration 30 --out sweeps/k2-delta2   # 300 runs: 45 to 60 min
  fmu-setm sweep paper --set trigger.delta2=0.1,0.5 --duration 5 --dry-run   # list, run nothing
  fmu-setm sweep paper --set controller.k2_per_s=2,4,6 --scheduler tcp://scheduler.example:8786
  fmu-setm sweep report sweeps/k2-delta2     # the table and figures (fmu-setm sweep report -h)
"""
REPORT_EPILOG = """\
example:
  fmu-setm sweep report sweeps/k2-delta2     # seconds: it reads runs.parquet, runs nothing
"""


def add_parser(sub):
    p = sub.add_parser("sweep", help="run a grid of scenarios on Dask (seeds, gains, thresholds, ...); "
                                     "`sweep report DIR` tabulates and plots one",
                       description="Run a grid of scenario variants on Dask, one row per run in "
                                   "DIR/runs.parquet and runs.csv. `fmu-setm sweep report DIR`: worst, "
                                   "median and best over the seeds of each grid point, a table and PNGs.",
                       epilog=EPILOG, usage="%(prog)s SCENARIO --set KEY=VALUES ... [options]\n"
                                            "       %(prog)s report DIR")
    p.add_argument("scenario", help="built-in name (fmu-setm scenario list) or TOML file; no default")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUES",
                   help="a swept scenario key: KEY=V1,V2,... or KEY=START:STOP:STEP (STOP included); "
                        "dotted path as in the TOML, e.g. controller.k2_per_s, vehicles[2].mass_kg "
                        "(0-based); several --set make a grid")
    p.add_argument("--seeds", metavar="SEEDS", help="seeds crossed with every point: 1-20, 1,3,5 or 1-5,9 "
                                                    "(default: the scenario's seed)")
    p.add_argument("--zip", dest="zips", action="append", nargs="?", const="*", metavar="KEY,KEY",
                   help="pair these --set keys value by value instead of crossing them "
                        "(without KEYs: all of them)")
    p.add_argument("--duration", type=duration_s, metavar="S", help="simulate S seconds each (default: the "
                                                                   "scenario's duration_s)")
    p.add_argument("--out", type=Path, metavar="DIR", help="sweep folder (default: sweeps/<scenario>); rerunning the same "
                                            "command into it resumes")
    p.add_argument("--workers", type=workers, metavar="N", help="worker processes of the local cluster "
                                                                 "(default: one per core)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="use a running Dask cluster, e.g. "
                                                          "tcp://scheduler.example:8786 (its workers need "
                                                          "fmu-setm installed)")
    p.add_argument("--keep", choices=("none", "summary", "all"), default="none",
                   help="keep each run's summary.json, or its whole output, in DIR/runs/<id>/ (default none)")
    p.add_argument("--retry-failed", action="store_true", help="run the failed points of the folder again")
    p.add_argument("--dry-run", action="store_true", help="validate and list the points; run nothing")
    p.set_defaults(func=main)
    # `sweep report DIR` is a command of its own (its own --help), beside `sweep SCENARIO`
    r = p.add_word("report", description="Per grid point of a sweep over its seeds: worst, median and "
                                         "best of the busiest vehicle's control updates, the settling "
                                         "time, violating samples, the final formation error and the "
                                         "frame latency; a table and PNG figures in DIR.",
                   epilog=REPORT_EPILOG)
    r.add_argument("folder", type=Path, metavar="DIR", help="the sweep's folder (its --out; no default)")
    r.set_defaults(func=main_report, action="report")


def _flagged(exc: InputError) -> InputError:
    flag = FLAGS.get(exc.key)
    return InputError(flag, exc.rule) if flag else exc


def main(args) -> int:
    try:
        return _sweep(args)
    except InputError as exc:
        raise _flagged(exc) from None


def main_report(args) -> int:
    try:
        return _report(args)
    except InputError as exc:
        raise _flagged(exc) from None


def _zip_groups(zips) -> list[list[str]] | None:
    if not zips:
        return None
    groups = []
    for z in zips:
        groups.append(["*"] if z == "*" else [k.strip() for k in z.split(",") if k.strip()])
    return groups


def _sweep(args) -> int:
    from fmu_setm.sweep.grid import build_grid
    grid = build_grid(args.scenario, args.sets, seeds=args.seeds, zip_groups=_zip_groups(args.zips),
                      duration_s=args.duration)
    out = args.out or Path("sweeps") / grid.name
    if args.dry_run:
        for p in grid.points:
            print(wrap(f"{p.point_id}  {p.label()}"))
        print(f"\n{len(grid.points)} points; nothing run (--dry-run)")
        return 0
    from fmu_setm.sweep import runner
    res = on_dask(args, f"sweep {grid.name}", out, lambda **kw: runner.sweep(
        grid, out, workers=args.workers, scheduler=args.scheduler, keep=args.keep,
        retry_failed=args.retry_failed, **kw), kept="")
    if isinstance(res, int):
        return res
    print(summary_text(grid, res, out))
    failed = [r for r in res.rows if r.get("status") != "ok"
              and r["point_id"] in {p.point_id for p in grid.points}]
    return 1 if failed else 0


def on_dask(args, what: str, out: Path, run, kept: str):
    """The Dask side of `fmu-setm sweep` and `compare --pareto`: --workers against
    --scheduler, Dask's log quiet unless --debug, the progress bar, the start line, and
    Ctrl-C (the rows back kept). run(progress=, on_start=, quiet=) runs the grid and
    returns its result; on_dask returns it, or the exit status of an interrupted run.
    kept: what the interrupted line adds about the files still to come."""
    if args.workers is not None and args.scheduler:
        raise InputError("--workers", "sizes the local cluster; a cluster given by --scheduler has its own workers")
    quiet = not getattr(args, "debug", False)
    if quiet:
        # Dask's own log lines (a worker complaining while the cluster shuts down) stay out
        # of the way, the rows say what failed; set before Dask is first imported, so the
        # client's loggers and a remote cluster's client side follow it too (--debug: all)
        os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "critical")
    from fmu_setm.sweep import runner
    runner.require_dask()
    bar = _Bar()

    def on_start(res):
        where = args.scheduler or f"a local cluster of {res.workers} worker processes"
        todo = res.total - res.skipped
        # one message each on stderr, like every note and error of the CLI
        print(wrap(f"fmu-setm: {what}: {todo} runs to do ({res.skipped} of {res.total} done before) "
                   f"on {where}" + (f"; dashboard {res.dashboard}" if res.dashboard else "")), file=sys.stderr)

    try:
        res = run(progress=bar, on_start=on_start, quiet=quiet)
    except runner.SweepInterrupted as stop:
        bar.close()
        signum = signals.pending() or signal.SIGINT
        r = stop.result
        what = "interrupted" if signum == signal.SIGINT else "terminated"
        print(wrap(f"fmu-setm: {what}; {len(r.rows)} rows kept in {out}/runs.parquet and runs.csv "
                   f"({r.ok + r.failed} finished now, {r.lost} in flight or waiting cancelled); rerun the "
                   f"same command to resume{kept}"), file=sys.stderr)
        # said here, with what was kept: the CLI's own interrupted line would be a second one
        signals.reset()
        return signals.exit_code(signum)
    bar.close()
    return res


def summary_text(grid, res, out: Path) -> str:
    ids = {p.point_id for p in grid.points}
    mine = [r for r in res.rows if r["point_id"] in ids]
    failed = [r for r in mine if r.get("status") != "ok"]
    n_grid, n_seeds = len(grid.points) // max(len(grid.seeds), 1), len(grid.seeds)
    lines = [wrap(f"sweep {grid.name}: {res.total} points ({n_grid} grid point{'s' * (n_grid != 1)} x "
                  f"{n_seeds} seed{'s' * (n_seeds != 1)}); run now: {res.ok} ok, {res.failed} failed; "
                  f"done before: {res.skipped}; {res.wall_s:.1f} s wall")]
    if res.lost:
        lines.append(wrap(f"{res.lost} runs did not come back (cancelled); rerun the same command to run them"))
    for r in failed[:SHOWN_FAILURES]:
        where = ", ".join([f"{k}={r.get(k)}" for k in grid.keys] + [f"seed={r.get('seed')}"])
        lines.append(wrap(f"failed: {where}: {r.get('error')}"))
    if len(failed) > SHOWN_FAILURES:
        lines.append(f"... and {len(failed) - SHOWN_FAILURES} more failed rows (status, error in runs.csv)")
    lines.append(wrap(f"wrote {out}/: runs.parquet, runs.csv ({len(res.rows)} rows), sweep.json, runs.jsonl"))
    return "\n".join(lines)


def _report(args) -> int:
    from fmu_setm.sweep import report as rep
    r = rep.report(args.folder)
    headers, rows = rep.table_rows(r["keys"], r["points"])
    print(wrap(f"sweep {r['scenario']}: {r['rows']} runs, {len(r['points'])} grid points over "
               f"{', '.join(r['keys']) or 'seeds only'}; over the seeds of each point, w/m/b: worst/median/best "
               "of the busiest vehicle's control updates, the settling time (never: the formation error "
               "not below 0.5 m by the end), violating samples, the final formation error, the frame "
               "latency p99; runs: seeds that ran, fail: failed runs"))
    print()
    print(render(headers, rows))
    violating = [p for p in r["points"] if p["violating"]]
    if violating:
        print()
        listed = "; ".join(", ".join(f"{k}={rep.value_text(v)}" for k, v in p["values"].items()) or "all"
                           for p in violating[:8])
        print(wrap(f"points with a violation in some seed (marked red in the figures): {len(violating)}: {listed}"
                   + ("; ..." if len(violating) > 8 else "")))
    print("\n" + wrap(f"wrote {args.folder}/: " + ", ".join(Path(f).name for f in r["files"])))
    return 0


class _Bar:
    """done / failed / running and an ETA on stderr (tqdm), on a terminal only."""

    def __init__(self, stream=None):
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = _is_terminal(self.stream)
        self._bar = None

    def __call__(self, state: dict) -> None:
        if not self.enabled:
            return
        from tqdm import tqdm
        if self._bar is None:
            # the size given, not tqdm's own look-up: a terminal that reports 0 rows (a bare
            # pty) would hide the bar (as cli.progress.ProgressBar does)
            size = shutil.get_terminal_size((WIDTH, 24))
            self._bar = tqdm(total=state["todo"], desc="sweep", unit="run", file=self.stream,
                             ncols=min(size.columns, WIDTH), nrows=size.lines, leave=True)
        done = state["ok"] + state["failed"]
        if done > self._bar.n:
            self._bar.update(done - self._bar.n)
        self._bar.set_postfix_str(f"failed {state['failed']}, running {state['running']}", refresh=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
