"""fmu-setm bench [SCENARIO]: wall time and real-time factor against the FMU floor."""

from __future__ import annotations

import argparse
import json
import math
import sys

from fmu_setm import api
from fmu_setm.errors import InputError
from fmu_setm.cli.argtypes import duration_s
from fmu_setm.cli.table import render
from fmu_setm.sim.bench import DEFAULT_SIZES_DURATION_S, SIZES_TEMPLATE, bench, bench_sizes
from fmu_setm.sweep import bench as sweep_bench


def add_parser(sub):
    p = sub.add_parser("bench", help="time the scenario against the plant FMUs alone")
    p.add_argument("scenario", nargs="?", default="paper")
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
    sweep_bench.add_arguments(p)
    p.set_defaults(func=main)


def main(args) -> int:
    if args.sweep:
        return sweep_bench.main(args)
    if args.vehicles is not None:
        return _sizes_main(args)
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
    print(f"scenario {r['scenario']}: {r['simulated_s']:g} s simulated, {r['steps']} steps, {r['vehicles']} vehicles")
    print(f"  full co-simulation (FMUs + ECUs + bus): {r['wall_s']:8.2f} s wall, {r['real_time_factor']:6.2f} x real time")
    print(f"  floor (plant FMUs through fmpy only):   {r['floor_wall_s']:8.2f} s wall, {r['floor_real_time_factor']:6.2f} x real time")
    print(f"  ratio full / floor: {r['ratio_to_floor']:.2f}")
    print(f"  per vehicle-step: full {r['us_per_vehicle_step']:.1f} us, floor {r['floor_us_per_vehicle_step']:.1f} us, "
          f"the leanest non-firing ECU step (z1, z2, trigger test, nothing else) {r['lean_step_us']:.1f} us")
    print(f"  {r['target_real_time_factor']:g} x real time allows {r['target_us_per_vehicle_step']:.1f} us per vehicle-step; "
          f"the floor plus the leanest step alone give {r['floor_plus_lean_real_time_factor']:.1f} x")
    if r["startup_s"] is not None:
        print(f"  start-up (python to the first simulated step, plant FMU built): {r['startup_s']:.2f} s")
    for master, wall in r["exported_wall_s"].items():
        print(f"  exported system, {master + ':':<22} {wall:8.2f} s wall, "
              f"{r['simulated_s'] / wall:6.2f} x real time, {r['exported_ratio_to_full'][master]:.2f} x the in-process run")
    if r["profile_share_pct"]:
        print("  where the time goes (share of profiled time):")
        for k, v in r["profile_share_pct"].items():
            print(f"    {v:5.1f} %  {k}")
        print("  top functions:")
        for row in r["profile_top"]:
            print(f"    {row['tottime_s']:7.3f} s  {row['calls']:>8}  {row['function']}")
    return 0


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
    note = None if args.json else (lambda n: print(f"  running {n} vehicles ...", file=sys.stderr, flush=True))
    r = bench_sizes(args.vehicles, duration_s=args.duration, repeat=args.repeat, progress=note)
    if args.json:
        print(json.dumps(r, indent=2))
        return 0
    rows = r["sizes"]
    print(f"{r['template']} cut to N vehicles, {r['simulated_s']:g} s simulated each; "
          f"cost per vehicle-step (wall time / (N x steps)):")
    print(render(["N", "wall s", "x real time", "us/veh-step", f"ratio to N={rows[0]['vehicles']}",
                  "floor us/veh-step"],
                 [[x["vehicles"], f"{x['wall_s']:.2f}", f"{x['real_time_factor']:.2f}", f"{x['us_per_vehicle_step']:.1f}",
                   f"{x['ratio_to_smallest']:.2f}", f"{x['floor_us_per_vehicle_step']:.1f}"] for x in rows]))
    return 0
