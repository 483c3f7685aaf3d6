"""fmu-setm compare [SCENARIO]: every triggering rule on the same scenario, side by side;
--find-baseline: the cheapest periodic rate that runs on the bus; --pareto: each rule over
its thresholds on Dask (as fmu-setm sweep), frames sent against the RMS error after settling
(pareto.png, pareto.csv)."""

from __future__ import annotations

from pathlib import Path

from fmu_setm.cli.argtypes import duration_s, workers
from fmu_setm.cli.table import fmt, render, wrap
from fmu_setm.errors import InputError

# The library's values that the help names, written out: the modules that hold them load
# numpy and python-can, and `--help` loads neither (tests/test_cli_help.py holds them
# equal to api.COMPARE_MODES, results.baseline.CANDIDATE_PERIODS_S, sweep.pareto.RULE_THRESHOLDS).
RULES = ("periodic", "periodic-baseline", "fixed-delta1", "fixed-delta2", "switched", "mixed", "dynamic")
CANDIDATE_PERIODS_S = (0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5)
RULE_THRESHOLDS = {
    "dynamic": ("trigger.accel_tol_mps2", (0.05, 0.1, 0.15, 0.2, 0.3)),
    "switched": ("trigger.delta2", (0.1, 0.3, 0.5, 0.7, 0.9)),
    "mixed": ("trigger.mu", (0.005, 0.01, 0.02, 0.03, 0.05)),
    "fixed": ("trigger.fixed_delta", (0.01, 0.05, 0.1, 0.3, 0.5)),
    "periodic": ("trigger.period_s", (0.05, 0.1, 0.2, 0.3, 0.5)),
}

# wall times measured on 2 cores
EPILOG = """\
examples:
  fmu-setm compare                           # the seven rules on the paper's 50 s: about 4 min
  fmu-setm compare --modes switched,periodic --out results/two
  fmu-setm compare --find-baseline           # nine periodic rates: about 8 min
  fmu-setm compare fault-spoof-state --security   # a fault campaign under none, e2e and secoc
  fmu-setm compare --pareto --duration 20 --seeds 1-3   # on Dask: 25 thresholds x 3 seeds
"""


def add_parser(sub):
    p = sub.add_parser("compare", help="periodic (1 kHz and the baseline period), fixed-threshold, switched, "
                                       "mixed and dynamic rules side by side; --pareto: frames against error "
                                       "over each rule's thresholds", epilog=EPILOG)
    p.add_argument("scenario", nargs="?", default="paper",
                   help="built-in name (fmu-setm scenario list) or TOML file (default: paper)")
    p.add_argument("--out", type=Path, help="output folder (default: results/<scenario>/compare, "
                                            "with --find-baseline results/<scenario>/baseline)")
    p.add_argument("--bitrate", type=int, metavar="BPS", help="bitrate of the simulated bus (default: the scenario's)")
    p.add_argument("--modes", help=f"comma-separated subset of {','.join(RULES)}")
    p.add_argument("--security", action="store_true",
                   help="instead: the scenario's fault campaign ([[faults]]) under security modes none, e2e and "
                        "secoc side by side (with --modes: a subset of them)")
    p.add_argument("--find-baseline", action="store_true",
                   help="instead: the periodic rule at " + ", ".join(f"{1000 * q:g}" for q in CANDIDATE_PERIODS_S)
                        + " ms; the longest period that settles, breaks no bound and fits the bus (offered "
                          "load <= 100 %%) is the scenario's [trigger] baseline_period_s")
    p.add_argument("--pareto", action="store_true",
                   help="instead: each rule at each of its thresholds (dynamic accel_tol_mps2, switched "
                        "delta2, mixed mu, fixed fixed_delta, periodic period_s), run on Dask as `fmu-setm "
                        "sweep` runs a grid; pareto.png draws the frames sent against the RMS error after "
                        "settling, one curve per rule, and pareto.csv lists them (with --modes: a subset "
                        f"of {','.join(RULE_THRESHOLDS)}); default folder results/<scenario>/pareto")
    p.add_argument("--thresholds", action="append", default=[], metavar="RULE=V1,V2,...",
                   help="with --pareto: the thresholds of one rule (repeatable; the others: "
                        + "; ".join(f"{r} {','.join(f'{v:g}' for v in vs)}" for r, (_, vs) in RULE_THRESHOLDS.items())
                        + ")")
    p.add_argument("--duration", type=duration_s, metavar="S",
                   help="with --pareto: simulate S seconds each (default: the scenario's duration_s)")
    p.add_argument("--seeds", metavar="SEEDS", help="with --pareto: seeds crossed with every point, 1-20, 1,3,5 "
                                                    "or 1-5,9 (default: the scenario's seed)")
    p.add_argument("--workers", type=workers, metavar="N",
                   help="with --pareto: worker processes of the local Dask cluster (default: one per core)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="with --pareto: a running Dask cluster to use")
    p.set_defaults(func=main)


# --pareto's own flags, refused without it
PARETO_FLAGS = (("thresholds", "--thresholds"), ("duration", "--duration"), ("seeds", "--seeds"),
                ("workers", "--workers"), ("scheduler", "--scheduler"))
# the library's keys -> this command's flags, for the one error line of --pareto
_PARETO_KEYS = {"thresholds": "--thresholds", "seeds": "--seeds", "workers": "--workers",
                "scheduler": "--scheduler", "out_dir": "--out", "modes": "--modes", "zip": "--thresholds"}


def main(args) -> int:
    if args.pareto:
        try:
            return pareto_main(args)
        except InputError as exc:
            flag = _PARETO_KEYS.get(exc.key)
            raise (InputError(flag, exc.rule) if flag else exc) from None
    from fmu_setm import api
    from fmu_setm.cli.progress import ProgressBar
    for attr, flag in PARETO_FLAGS:
        if getattr(args, attr, None) not in (None, []):
            raise InputError(flag, "belongs to --pareto")
    sc = api.scenario_with(args.scenario, args.bitrate)
    if args.find_baseline:
        if args.modes is not None:
            raise InputError("modes", "--find-baseline runs the periodic rule only; leave out --modes")
        res = api.find_baseline(sc, args.out,
                                progress_factory=lambda p: ProgressBar(f"periodic {1000 * p:g} ms"))
        print(baseline_report(res))
        return 0
    modes = [m.strip() for m in args.modes.split(",")] if args.modes is not None else None
    if args.security:
        res = api.compare_security(sc, args.out, modes=modes or api.SECURITY_MODES,
                                   progress_factory=lambda m: ProgressBar(f"security {m}"))
        print(security_report(res))
        return 0
    res = api.compare(sc, args.out, modes=modes, progress_factory=lambda m: ProgressBar(f"compare {m}"))
    print(report(res))
    return 0


def pareto_main(args) -> int:
    """compare --pareto: the grid validated (exit 2, one line, before anything runs),
    run on Dask like `fmu-setm sweep`, pareto.csv and pareto.png written."""
    from fmu_setm import api
    from fmu_setm.cli.sweep import on_dask
    from fmu_setm.sweep import pareto as par
    if args.security or args.find_baseline:
        raise InputError("--pareto", "runs the trigger rules; leave out --security and --find-baseline")
    rules = [m.strip() for m in args.modes.split(",")] if args.modes is not None else None
    grid = par.pareto_grid(args.scenario, rules, par.parse_thresholds(args.thresholds), seeds=args.seeds,
                           duration_s=args.duration, bitrate_bps=args.bitrate)
    api.check_name(grid.name)
    out = args.out or Path("results") / grid.name / "pareto"
    res = on_dask(args, f"compare --pareto {grid.name}", out,
                  lambda **kw: par.pareto(grid, out, workers=args.workers, scheduler=args.scheduler, **kw),
                  kept=" (pareto.csv and pareto.png are written when every run is back)")
    if isinstance(res, int):
        return res
    print(pareto_report(res, out))
    sw = res["sweep"]
    ids = {p.point_id for p in grid.points}
    return 1 if any(r.get("status") != "ok" for r in sw.rows if r["point_id"] in ids) else 0


PARETO_HEADERS = ["rule", "threshold", "runs", "failed", "settled", "frames sent", "rms error m", "updates",
                  "heartbeats"]


def pareto_report(res: dict, out: Path) -> str:
    """The points of compare --pareto, one row each (means over the seeds)."""
    rows = [[p["rule"], f"{p['threshold']:g}", p["runs"], p["failed"], p["settled"], _one(p["frames_sent"]),
             p["rms_error_after_settling_m"], _one(p["updates"]), _one(p["heartbeats"])] for p in res["points"]]
    keys = "; ".join(dict.fromkeys(f"{p['rule']} {p['threshold_key']}" for p in res["points"]))
    sw = res["sweep"]
    span = f"{res['duration_s']:g} s" if res["duration_s"] is not None else "the scenario's duration"
    lines = [wrap(f"scenario {res['scenario']}: each rule at each threshold, {span}, seeds "
                  f"{', '.join(map(str, res['seeds']))}; run now: {sw.ok} ok, {sw.failed} failed; done before: "
                  f"{sw.skipped}; {sw.wall_s:.1f} s wall"), "", render(PARETO_HEADERS, rows), "",
             wrap(f"threshold: {keys}; frames sent: the commands and states of every vehicle's own ECU; rms "
                  "error: the formation's RMS error after settling (over the runs that settled); both, updates "
                  "and heartbeats the mean over the seeds; settled: runs whose formation settled"),
             wrap(f"wrote {out}/: pareto.png, pareto.csv, runs.parquet, runs.csv, sweep.json, runs.jsonl")]
    return "\n".join(lines)


def _one(v) -> str | None:
    return None if v is None else f"{v:.1f}"


# five tables, so each fits 100 columns at 64 vehicles and 50 s (compare.json has every number)
TRAFFIC_HEADERS = ["rule", "updates", "per vehicle", "frames", "drops"]
STATES_HEADERS = ["rule", "frames sent", "heartbeats", "drift states", "kbit on wire", "back-to-back"]
UPDATES_HEADERS = ["rule", "upd/s settled", "upd/s t>=3s", "echo %", "chance %", "peak accel m/s2"]
BUS_HEADERS = ["rule", "offered load %", "load %", "peak 10ms %", "latency p99/max ms"]
CONTROL_HEADERS = ["rule", "int. error m*s", "settling s", "final error m", "max error m", "rms error m",
                   "violations"]
LEGEND = ("per vehicle: control updates of each vehicle (more than 4 vehicles: fewest..most); drops: "
          "frames lost at a full transmit queue; frames sent .. upd/s: all vehicles / the busiest one: "
          "frames sent, the commands and states of the vehicles' own ECUs; heartbeats, state frames "
          "[trigger] max_silence_s after the one before; drift states, the other states; kbit on wire, "
          "their bits with stuff bits and interframe space; back-to-back, commands one step apart; "
          "upd/s, control updates per second from the formation's settling on (settled) and from 3 s on; "
          "echo %: mean over the vehicles / the largest, the share of updates within 1 ms after a "
          "neighbour's state frame arrived, chance %: the share of all steps in such a window; offered "
          "load: what the rule asks of the bus (carried, dropped and still queued), load: what it carried; "
          "max and rms error: the formation's largest and RMS error after settling")


def report(res: dict) -> str:
    rules = res["rules"]
    traffic = [[name, r["updates"], _per_vehicle(r["updates_per_vehicle"]), r["frames"], r["drops"]]
               for name, r in rules.items()]
    states = [[name, _pair(r, "frames_sent"), _pair(r, "heartbeats"), _pair(r, "drift_states"),
               _pair(r, "bits_on_wire", lambda b: f"{b / 1000:.1f}"), _pair(r, "back_to_back")]
              for name, r in rules.items()]
    updates = [[name, _pair(r, "updates_per_s_after_settling", _rate), _pair(r, "updates_per_s_after_3s", _rate),
                _pair(r, "echo_share", _pct), _pair(r, "echo_chance", _pct), r["peak_accel_mps2"]]
               for name, r in rules.items()]
    bus = [[name, r["offered_load_pct"], r["load_pct_mean"], r["load_pct_peak_10ms"], _lat(r["latency_s"])]
           for name, r in rules.items()]
    control = [[name, r["integrated_error_m_s"], r["settling_time_s"], r["final_error_m"], r["max_error_m"],
                r.get("rms_error_after_settling_m"), r["violations"]] for name, r in rules.items()]
    out = [wrap(f"scenario {res['scenario']}"), "", render(TRAFFIC_HEADERS, traffic), "",
           render(STATES_HEADERS, states), "", render(UPDATES_HEADERS, updates), "",
           render(BUS_HEADERS, bus), "", render(CONTROL_HEADERS, control), "", wrap(LEGEND)]
    per = rules.get("periodic")
    if per and per.get("rta"):
        out += ["", wrap(f"periodic baseline at {per['bitrate_bps'] / 1000:g} kbit/s: worst-case response time "
                         "(Davis et al. 2007) beside the largest latency simulated"),
                render(["message", "U of it and above", "bound ms", "simulated max ms"],
                       [[k, v["utilisation_hep"], None if v["bound_s"] is None else 1000 * v["bound_s"],
                         None if v["simulated_max_s"] is None else 1000 * v["simulated_max_s"]]
                        for k, v in per["rta"].items()]),
                wrap("(no bound: the analysis does not apply, the message and those above it need >= 100 % "
                     "of the bus; no simulated max: none got through)")]
    c = res["claim"]
    if c.get("checked"):
        out.append("")
        out.append(wrap("paper's claim: switched needs fewer updates than delta1 alone "
                        f"({rules['switched']['updates']} vs {rules['fixed-delta1']['updates']}: "
                        f"{'holds' if c['fewer_updates_than_delta1'] else 'does not hold'}) and settles faster "
                        f"than delta2 alone ({fmt(rules['switched']['settling_time_s'])} s vs "
                        f"{fmt(rules['fixed-delta2']['settling_time_s'])} s: "
                        f"{'holds' if c['faster_transient_than_delta2'] else 'does not hold'})"))
    return "\n".join(out)


SECURITY_HEADERS = ["mode", "attack", "forged", "rejected", "alarms", "1st alarm s",
                    "safe", "violations", "min gap m", "load %", "plain %"]
SECURITY_LEGEND = ("attack: frames the attacker put on the wire; forged: commands the actuators "
                   "applied beyond what their own ECUs sent; rejected: frames the gateway refused (CRC, counter, "
                   "MAC, replay); alarms: episodes by kind (s spoofing, f flooding, r replay, a auth failure); "
                   "safe: actuators that went to their safe state; load: the protected frames' share of the "
                   "bus, plain: the same frames without protection")
_ALARM_LETTER = {"spoofing": "s", "flooding": "f", "replay": "r", "auth_failure": "a"}


def security_report(res: dict) -> str:
    """api.compare_security: one row per security mode."""
    rows = [[m, r["attacker_frames"], r["forged_applied"], r["rejected"],
             " ".join(f"{_ALARM_LETTER.get(k, k)}{n}" for k, n in sorted(r["alarms"].items())) or "-",
             r["first_alarm_s"], r["safe_states"], r["violations"], r["min_spacing_m"], r["load_pct"],
             r["load_pct_plain"]] for m, r in res["modes"].items()]
    out = [wrap(f"scenario {res['scenario']}: " + ("; ".join(res["faults"]) or "no [[faults]]")), "",
           render(SECURITY_HEADERS, rows), "", wrap(SECURITY_LEGEND)]
    notes = {r.get("keys_note") for r in res["modes"].values()} - {None}
    out += [""] + [wrap(f"note (secoc): {n}") for n in sorted(notes)] if notes else []
    return "\n".join(out)


def baseline_report(res: dict) -> str:
    """The candidates of api.find_baseline, one row each, and the baseline found."""
    rows = [[f"{1000 * c['period_s']:g}", c["updates"], c["settling_time_s"], c["violations"],
             c["offered_load_pct"], "yes" if c["runs"] else "no"] for c in res["candidates"]]
    out = [wrap(f"scenario {res['scenario']}: the periodic rule for {res['duration_s']:g} s at each period on "
                f"the bus at {res['bitrate_bps'] / 1000:g} kbit/s"),
           render(["period ms", "updates", "settling s", "violations", "offered load %", "runs on the bus"], rows),
           "", wrap(f"runs on the bus: the formation settles, no bound is broken and the rule offers the bus "
                    f"at most {res['max_offered_load_pct']:g} % (carried, dropped and still queued)")]
    p = res["baseline_period_s"]
    if p is None:
        out.append(wrap("baseline: none of these periods runs on the bus; the 1 kHz baseline stays "
                        "([trigger] baseline_period_s = 0.001)"))
    else:
        out.append(wrap(f"baseline: {1000 * p:g} ms, the slowest periodic rate that settles on this bus; "
                        f"record it as [trigger] baseline_period_s = {p:g}"))
    return "\n".join(out)


def _pair(row: dict, key: str, show=str) -> str:
    """A headline's total (or mean) and its largest per vehicle, "total/max"; "-" for a
    number it does not have (never settled, a run of 3 s or less, an older compare.json)."""
    cell = lambda v: "-" if v is None else show(v)
    return f"{cell(row.get(key))}/{cell(row.get(key + '_max'))}"


def _rate(v: float) -> str:
    return f"{v:.1f}"


def _pct(share: float) -> str:
    return f"{100 * share:.1f}"


def _per_vehicle(updates: list[int]) -> str:
    if len(updates) <= 4:
        return "/".join(map(str, updates))
    return f"{min(updates)}..{max(updates)}" if updates else "-"


def _lat(lat) -> str:
    return "-" if not lat else f"{1000 * lat['p99']:.2f}/{1000 * lat['max']:.2f}"
