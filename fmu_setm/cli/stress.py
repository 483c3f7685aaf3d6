"""fmu-setm stress: every stress scenario, one row each: violations, the smallest margin
to each bound, settling, final error, updates, weight norm. Exit 1 if any violates."""

from __future__ import annotations

import argparse
import math
import textwrap
from pathlib import Path

from fmu_setm.cli.argtypes import duration_s
from fmu_setm.cli.table import fmt, render, wrap

DEFAULT_OUT = Path("results") / "stress"   # fmu_setm.stress.DEFAULT_OUT (tests/test_cli_help.py)
EPILOG = """\
examples:
  fmu-setm stress                            # all of them, one row each
  fmu-setm stress --only stress-vx stress-cutin --duration 10
names: the stress scenarios of fmu-setm scenario list, the paper under each rule of fmu-setm
compare (periodic, switched, ...), platoon32 and platoon64
"""

WIDTH = 100   # the table, the legend and the notes fit this many columns
HEADERS = ["scenario", "viol", "vx lo", "vx hi", "vy lo", "vy hi", "sp lo", "sp hi",
           "settle", "final", "upd", "|W|", "wall s"]
LEGEND = ("viol: samples with a bound broken; vx/vy lo/hi: smallest speed margin to each bound\n"
          "m/s, sp lo/hi: to each spacing bound m (< 0: broken); settle: formation error < 0.5 m\n"
          "from s on; final: error m; upd: most control updates of a vehicle; |W|: largest\n"
          "weight norm (- where the run does not report it); wall s: time the run took")


def add_parser(sub):
    p = sub.add_parser("stress", help="run the stress scenarios (one bound made to bind in each), one row each",
                       epilog=EPILOG)
    p.add_argument("--only", nargs="+", action="extend", metavar="NAME", type=stress_name,
                   help="run only these (the names below)")
    p.add_argument("--out", type=Path, help=f"output folder (default: {DEFAULT_OUT})")
    p.add_argument("--duration", type=duration_s, metavar="S", help="run every scenario for S seconds "
                   "(default: each its own)")
    p.set_defaults(func=main)


def stress_name(text: str) -> str:
    """One of fmu_setm.stress.names() (checked when given: that module loads the whole
    simulation, and `--help` loads none of it)."""
    from fmu_setm import stress
    names = stress.names()
    if text not in names:
        raise argparse.ArgumentTypeError(f"invalid choice: {text!r} (choose from {', '.join(map(repr, names))})")
    return text


def main(args) -> int:
    from fmu_setm import stress
    from fmu_setm.cli.progress import ProgressBar
    res = stress.stress(args.only, args.out, duration_s=args.duration,
                        progress_factory=lambda name: ProgressBar(f"stress {name}"))
    print(report(res))
    out = args.out or stress.DEFAULT_OUT
    print("\n" + wrap(f"wrote {out}/: {stress.STRESS_JSON}, a folder per scenario (summary.json, "
                      "bus.log, trace.csv)", WIDTH))
    return 1 if res["violating"] else 0


def report(res: dict) -> str:
    rows = [[r["name"], r["violations"],
             *(_num(r[k]) for k in ("vx_margin_low_mps", "vx_margin_high_mps", "vy_margin_low_mps",
                                    "vy_margin_high_mps", "spacing_margin_low_m", "spacing_margin_high_m")),
             _settle(r["settling_time_s"]), _num(r["final_error_m"]), r["max_updates_per_vehicle"],
             _num(r["max_weight_norm"]), f"{r['wall_s']:.0f}"] for r in res["rows"]]
    out = [render(HEADERS, rows), "", LEGEND]
    for s in res["skipped"]:
        out.append(textwrap.fill(f"skipped {s['name']}: {s['reason']}", WIDTH, break_on_hyphens=False))
    n, bad = len(res["rows"]), res["violating"]
    out.append(textwrap.fill(f"{len(bad)} of {n} scenarios broke a bound" + (f": {', '.join(bad)}" if bad else ""),
                             WIDTH, break_on_hyphens=False))
    return "\n".join(out)


def _num(v) -> str:
    """Two decimals, fewer as the number grows: five characters up to +-9999 (the table
    stays within 100 columns)."""
    if v is None or not math.isfinite(v):
        return fmt(v)
    a = abs(v)
    return f"{v:.2f}" if a < 9.995 else f"{v:.1f}" if a < 99.95 else f"{v:.0f}"


def _settle(t) -> str:
    if t is None or t == math.inf:
        return "never"
    return f"{t:.1f}"
