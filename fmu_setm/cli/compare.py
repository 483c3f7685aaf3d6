"""fmu-setm compare [SCENARIO]: every triggering rule on the same scenario, side by side;
--find-baseline: the cheapest periodic rate that runs on the bus."""

from __future__ import annotations

from pathlib import Path

from fmu_setm import api
from fmu_setm.cli.progress import ProgressBar
from fmu_setm.cli.table import fmt, render, wrap
from fmu_setm.errors import InputError
from fmu_setm.results.baseline import CANDIDATE_PERIODS_S


def add_parser(sub):
    p = sub.add_parser("compare", help="periodic, fixed-threshold, switched and mixed rules side by side")
    p.add_argument("scenario", nargs="?", default="paper")
    p.add_argument("--out", type=Path, help="output folder (default: results/<scenario>/compare, "
                                            "with --find-baseline results/<scenario>/baseline)")
    p.add_argument("--bitrate", type=int, metavar="BPS", help="bitrate of the simulated bus (default: the scenario's)")
    p.add_argument("--modes", help=f"comma-separated subset of {','.join(api.COMPARE_MODES)}")
    p.add_argument("--security", action="store_true",
                   help="instead: the scenario's fault campaign ([[faults]]) under security modes none, e2e and "
                        "secoc side by side (with --modes: a subset of them)")
    p.add_argument("--find-baseline", action="store_true",
                   help="instead: the periodic rule at " + ", ".join(f"{1000 * q:g}" for q in CANDIDATE_PERIODS_S)
                        + " ms; the longest period that settles, breaks no bound and fits the bus (offered "
                          "load <= 100 %%) is the scenario's [trigger] baseline_period_s")
    p.set_defaults(func=main)


def main(args) -> int:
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


# three tables, so each fits 100 columns at 64 vehicles and 50 s (compare.json has every number)
TRAFFIC_HEADERS = ["rule", "updates", "per vehicle", "frames", "drops"]
BUS_HEADERS = ["rule", "offered load %", "load %", "peak 10ms %", "latency p99/max ms"]
CONTROL_HEADERS = ["rule", "int. error m*s", "settling s", "final error m", "max error m",
                   "peak accel m/s2", "violations"]
LEGEND = ("per vehicle: control updates of each vehicle (more than 4 vehicles: fewest..most); drops: "
          "frames lost at a full transmit queue; offered load: what the rule asks of the bus (carried, "
          "dropped and still queued), load: what it carried; max error: the formation's largest error "
          "after settling")


def report(res: dict) -> str:
    rules = res["rules"]
    traffic = [[name, r["updates"], _per_vehicle(r["updates_per_vehicle"]), r["frames"], r["drops"]]
               for name, r in rules.items()]
    bus = [[name, r["offered_load_pct"], r["load_pct_mean"], r["load_pct_peak_10ms"], _lat(r["latency_s"])]
           for name, r in rules.items()]
    control = [[name, r["integrated_error_m_s"], r["settling_time_s"], r["final_error_m"], r["max_error_m"],
                r["peak_accel_mps2"], r["violations"]] for name, r in rules.items()]
    out = [wrap(f"scenario {res['scenario']}"), "", render(TRAFFIC_HEADERS, traffic), "",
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


def _per_vehicle(updates: list[int]) -> str:
    if len(updates) <= 4:
        return "/".join(map(str, updates))
    return f"{min(updates)}..{max(updates)}" if updates else "-"


def _lat(lat) -> str:
    return "-" if not lat else f"{1000 * lat['p99']:.2f}/{1000 * lat['max']:.2f}"
