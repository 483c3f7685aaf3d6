"""fmu-setm bench [SCENARIO]: wall time and real-time factor against the FMU floor."""

from __future__ import annotations

import argparse
import json
import math
import sys

from fmu_setm.errors import InputError
from fmu_setm.cli.argtypes import duration_s
from fmu_setm.cli.table import clip, render, wrap

# The library's defaults that the help names, written out: fmu_setm.sim.bench and
# fmu_setm.sweep.bench load numpy and fmpy, and `--help` loads neither (tests/test_cli_help.py
# holds them equal to SIZES_TEMPLATE, DEFAULT_SIZES_DURATION_S, DEFAULT_RUNS_PER_WORKER).
SIZES_TEMPLATE = "platoon64"
DEFAULT_SIZES_DURATION_S = 10.0
DEFAULT_RUNS_PER_WORKER = 4

# wall times measured on 2 cores
EPILOG = """\
examples:
  fmu-setm bench                             # the paper in full, on the floor, and a profile
  fmu-setm bench paper --profile-s 0 --exported   # also three masters' exported run: about 7 min
  fmu-setm bench --vehicles 4,16,64 --duration 3  # the cost per vehicle-step against the size
  fmu-setm bench paper --sweep --sweep-duration 5 # runs per minute, 1 worker and every core
"""


def add_parser(sub):
    p = sub.add_parser("bench", help="time the scenario against the plant FMUs alone", epilog=EPILOG)
    p.add_argument("scenario", nargs="?", default="paper",
                   help="built-in name (fmu-setm scenario list) or TOML file (default: paper)")
    p.add_argument("--repeat", type=int, default=1, help="runs of each, the best is kept (default 1)")
    p.add_argument("--profile-s", type=float, default=5.0, help="simulated seconds to profile (0: none)")
    p.add_argument("--exported", action="store_true",
                   help="also run the exported system (fmu-setm export) under this package's master, "
                        "fmpy's SSP master and libcosim, against the in-process run")
    p.add_argument("--vehicles", type=_sizes, metavar="N,N,...",
                   help=f"instead: the cost per vehicle-step of platoons of these sizes (even, e.g. 4,16,64; "
                        f"{SIZES_TEMPLATE} cut to N vehicles) and its ratio to the smallest")
    p.add_argument("--duration", type=duration_s, default=DEFAULT_SIZES_DURATION_S, metavar="S",
                   help=f"simulated seconds of each --vehicles run (default {DEFAULT_SIZES_DURATION_S:g})")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--sweep", action="store_true",
                   help="sweep throughput: runs per minute with 1 worker and with every core, the "
                        "per-task overhead against an in-process run (needs the [sweep] extra)")
    p.add_argument("--sweep-runs", type=int, default=DEFAULT_RUNS_PER_WORKER, metavar="N",
                   help=f"with --sweep: runs per worker (default {DEFAULT_RUNS_PER_WORKER})")
    p.add_argument("--sweep-duration", type=float, metavar="S",
                   help="with --sweep: simulate S seconds per run (default: the scenario's)")
    p.add_argument("--workers", type=int, metavar="N",
                   help="with --sweep: the larger cluster's workers (default: one per core)")
    p.set_defaults(func=main)


def main(args) -> int:
    if args.sweep:
        from fmu_setm.sweep import bench as sweep_bench
        return sweep_bench.main(args)
    if args.vehicles is not None:
        return _sizes_main(args)
    from fmu_setm import api
    from fmu_setm.sim.bench import bench
    sc = api.scenario_with(args.scenario)
    if not 1 <= args.repeat <= 1000:
        raise InputError("--repeat", f"must be in 1..1000 (got {args.repeat})")
    if not (math.isfinite(args.profile_s) and args.profile_s >= 0):
        raise InputError("--profile-s", f"must be a number of seconds >= 0, 0 for no profile (got {args.profile_s})")
    r = bench(sc, repeat=args.repeat, profile_s=args.profile_s,
              exported_from=args.scenario if args.exported else None, spec=args.scenario)
    if args.json:
        print(json.dumps(r, indent=2))
        return 0
    print(report(r))
    return 0


def report(r: dict) -> str:
    """bench's result, every line within 100 columns (--json has every number)."""
    lines = [wrap(f"scenario {r['scenario']}: {r['simulated_s']:g} s simulated, {r['steps']} steps, "
                  f"{r['vehicles']} vehicles"),
             f"  full co-simulation (FMUs + ECUs + bus): {r['wall_s']:8.2f} s wall, "
             f"{r['real_time_factor']:6.2f} x real time",
             f"  floor (plant FMUs through fmpy only):   {r['floor_wall_s']:8.2f} s wall, "
             f"{r['floor_real_time_factor']:6.2f} x real time",
             f"  ratio full / floor: {r['ratio_to_floor']:.2f}",
             wrap(f"per vehicle-step: full {r['us_per_vehicle_step']:.1f} us, floor "
                  f"{r['floor_us_per_vehicle_step']:.1f} us, the leanest non-firing ECU step (z1, z2, trigger "
                  f"test, nothing else) {r['lean_step_us']:.1f} us", indent="  "),
             wrap(f"{r['target_real_time_factor']:g} x real time allows {r['target_us_per_vehicle_step']:.1f} us "
                  f"per vehicle-step; the floor plus the leanest step alone give "
                  f"{r['floor_plus_lean_real_time_factor']:.1f} x", indent="  ")]
    if r["startup_s"] is not None:
        lines.append(f"  start-up (python to the first simulated step, plant FMU built): {r['startup_s']:.2f} s")
    if r["exported_wall_s"]:
        lines.append("  exported system (wall s, x real time, x the in-process run's wall time):")
    for master, wall in r["exported_wall_s"].items():
        lines.append(f"    {master + ':':<24} {wall:8.2f} s wall, {r['simulated_s'] / wall:6.2f} x real time, "
                     f"{r['exported_ratio_to_full'][master]:.2f} x")
    if r["profile_share_pct"]:
        lines.append("  where the time goes (share of profiled time):")
        lines += [clip(f"    {v:5.1f} %  {k}") for k, v in r["profile_share_pct"].items()]
        lines.append("  top functions:")
        lines += [clip(f"    {row['tottime_s']:7.3f} s  {row['calls']:>8}  {row['function']}")
                  for row in r["profile_top"]]
    return "\n".join(lines)


def _sizes(text: str) -> list[int]:
    try:
        sizes = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of vehicle counts: {text!r} (e.g. 4,16,64)") from None
    if not sizes:
        raise argparse.ArgumentTypeError("give at least one vehicle count (e.g. 4,16,64)")
    return sizes


def _sizes_main(args) -> int:
    if not 1 <= args.repeat <= 1000:
        raise InputError("--repeat", f"must be in 1..1000 (got {args.repeat})")
    from fmu_setm.sim.bench import bench_sizes
    note = None if args.json else (lambda n: print(f"  running {n} vehicles ...", file=sys.stderr, flush=True))
    r = bench_sizes(args.vehicles, duration_s=args.duration, repeat=args.repeat, progress=note)
    if args.json:
        print(json.dumps(r, indent=2))
        return 0
    rows = r["sizes"]
    print(wrap(f"{r['template']} cut to N vehicles, {r['simulated_s']:g} s simulated each; "
               f"cost per vehicle-step (wall time / (N x steps)):"))
    print(render(["N", "wall s", "x real time", "us/veh-step", f"ratio to N={rows[0]['vehicles']}",
                  "floor us/veh-step"],
                 [[x["vehicles"], f"{x['wall_s']:.2f}", f"{x['real_time_factor']:.2f}", f"{x['us_per_vehicle_step']:.1f}",
                   f"{x['ratio_to_smallest']:.2f}", f"{x['floor_us_per_vehicle_step']:.1f}"] for x in rows]))
    return 0
