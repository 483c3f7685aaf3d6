"""fmu-setm compare [SCENARIO]: every triggering rule on the same scenario, one table."""

from __future__ import annotations

from pathlib import Path

from fmu_setm import api
from fmu_setm.cli.progress import ProgressBar
from fmu_setm.cli.table import fmt, render


def add_parser(sub):
    p = sub.add_parser("compare", help="periodic, fixed-threshold, switched and mixed rules side by side")
    p.add_argument("scenario", nargs="?", default="paper")
    p.add_argument("--out", type=Path, help="output folder (default: results/<scenario>/compare)")
    p.add_argument("--bitrate", type=int, metavar="BPS", help="bitrate of the simulated bus (default: the scenario's)")
    p.add_argument("--modes", help=f"comma-separated subset of {','.join(api.COMPARE_MODES)}")
    p.set_defaults(func=main)


def main(args) -> int:
    sc = api.scenario_with(args.scenario, args.bitrate)
    modes = [m.strip() for m in args.modes.split(",")] if args.modes else None
    res = api.compare(sc, args.out, modes=modes, progress_factory=lambda m: ProgressBar(f"compare {m}"))
    print(report(res))
    return 0


def report(res: dict) -> str:
    headers = ["rule", "updates", "per vehicle", "frames", "int. error m*s", "settling s",
               "final error m", "peak accel m/s2", "violations", "offered load %", "load %",
               "peak 10ms %", "latency p99/max ms", "drops"]
    rows = [[name, r["updates"], "/".join(map(str, r["updates_per_vehicle"])), r["frames"],
             r["integrated_error_m_s"], r["settling_time_s"], r["final_error_m"], r["peak_accel_mps2"],
             r["violations"], r["offered_load_pct"], r["load_pct_mean"], r["load_pct_peak_10ms"],
             _lat(r["latency_s"]), r["drops"]] for name, r in res["rules"].items()]
    out = [f"scenario {res['scenario']}", render(headers, rows)]
    per = res["rules"].get("periodic")
    if per and per.get("rta"):
        out += ["", f"periodic baseline at {per['bitrate_bps'] / 1000:g} kbit/s: worst-case response time "
                    "(Davis et al. 2007) beside the largest latency simulated",
                render(["message", "U of it and above", "bound ms", "simulated max ms"],
                       [[k, v["utilisation_hep"], None if v["bound_s"] is None else 1000 * v["bound_s"],
                         None if v["simulated_max_s"] is None else 1000 * v["simulated_max_s"]]
                        for k, v in per["rta"].items()]),
                "(no bound: the analysis does not apply, the message and those above it need >= 100 % "
                "of the bus; no simulated max: none got through)"]
    c = res["claim"]
    if c.get("checked"):
        rules = res["rules"]
        out.append("")
        out.append("paper's claim: switched needs fewer updates than delta1 alone "
                   f"({rules['switched']['updates']} vs {rules['fixed-delta1']['updates']}: "
                   f"{'holds' if c['fewer_updates_than_delta1'] else 'does not hold'}) and settles faster "
                   f"than delta2 alone ({fmt(rules['switched']['settling_time_s'])} s vs "
                   f"{fmt(rules['fixed-delta2']['settling_time_s'])} s: "
                   f"{'holds' if c['faster_transient_than_delta2'] else 'does not hold'})")
    return "\n".join(out)


def _lat(lat) -> str:
    return "-" if not lat else f"{1000 * lat['p99']:.2f}/{1000 * lat['max']:.2f}"
