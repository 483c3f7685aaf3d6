"""fmu-setm run [SCENARIO]: the scenario end to end, the paper's table, files in --out."""

from __future__ import annotations

import sys
from pathlib import Path

from fmu_setm import api
from fmu_setm.sim.buses import parse_bus
from fmu_setm.cli.progress import ProgressBar
from fmu_setm.cli.table import fmt, render


def add_parser(sub):
    p = sub.add_parser("run", help="run a scenario (default: the paper's) and print its table")
    p.add_argument("scenario", nargs="?", default="paper", help="built-in name or TOML file (default: paper)")
    p.add_argument("--out", type=Path, help="output folder (default: results/<scenario>)")
    p.add_argument("--bus", help="INTERFACE:CHANNEL, e.g. socketcan:vcan0 (default: python-can's "
                                 "configuration, else an in-process virtual bus)")
    p.add_argument("--bitrate", type=int, metavar="BPS", help="bitrate of the simulated bus (default: the scenario's, 500000)")
    p.add_argument("--trace-every", type=float, metavar="S", help="trace.csv sample period in s (default 0.01)")
    p.add_argument("--trace-every-step", action="store_true", help="write every simulation step to trace.csv")
    p.add_argument("--realtime", type=float, nargs="?", const=1.0, metavar="SPEED",
                   help="pace the run to the wall clock, SPEED times real time (default 1); "
                        "without it the run goes as fast as it can")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.set_defaults(func=main)


def main(args) -> int:
    sc = api.scenario_with(args.scenario, args.bitrate)
    every = sc.step_s if args.trace_every_step else args.trace_every
    out = args.out or api.default_out_dir(sc)
    parse_bus(args.bus)   # a bad spec is the only line, not after the note below
    if args.realtime is None and args.bus and not args.bus.startswith(("simbus:", "virtual:")):
        print(f"fmu-setm: note: running as fast as it can on {args.bus}; frames are stamped with the "
              "kernel's clock, so their spacing is not the simulated timing (--realtime paces the run)",
              file=sys.stderr)
    s = api.run(sc, out, bus=args.bus, trace_every_s=every, figures=not args.no_figures,
                progress=ProgressBar(f"run {sc.name}"), realtime=args.realtime)
    print(report(s))
    print(f"\nwrote {out}/: summary.json, {s['bus']['log']}, trace.csv"
          + (f", {len(s['figures'])} figures" if s["figures"] else ""))
    return 0


def report(s: dict) -> str:
    headers = ["vehicle", "updates", "frames", "reduction %", "settling s", "min spacing m",
               "vx margin lo/hi m/s", "vy margin lo/hi m/s", "min IET s", "mean IET s", "peak accel m/s2"]
    rows = []
    for v in s["vehicles"]:
        rows.append([v["name"], v["control_updates"], v["frames_sent"], v["reduction_pct"],
                     v["settling_time_s"], v["min_spacing_m"],
                     f"{fmt(v['vx_margin_low_mps'], 2)}/{fmt(v['vx_margin_high_mps'], 2)}",
                     f"{fmt(v['vy_margin_low_mps'], 2)}/{fmt(v['vy_margin_high_mps'], 2)}",
                     v["min_inter_event_s"], v["mean_inter_event_s"], v["peak_accel_mps2"]])
    f, c, b = s["formation"], s["constraints"], s["bus"]
    lines = [f"scenario {s['scenario']}: {s['duration_s']:g} s at {s['step_s'] * 1000:g} ms, trigger "
             f"{s['trigger']['mode']}; reduction against a 1 kHz periodic controller "
             f"({s['periodic_updates']} updates)", "", render(headers, rows), "",
             f"formation: error < {f['threshold_m']} m from {fmt(f['settling_time_s'])} s on "
             f"(max after that {fmt(f['max_error_after_settling_m'])} m), final {fmt(f['final_error_m'], 4)} m",
             f"constraints: {c['violations']} violations; spacing {fmt(c['min_spacing_m'])}..{fmt(c['max_spacing_m'])} m "
             f"in {c['spacing_bounds_m']}; speeds vx in {c['speed_bounds_mps']['vx']}, vy in {c['speed_bounds_mps']['vy']}",
             f"bus: {b['frames']} frames on {b['interface']}:{b['channel']} ({b['time_base']} time), "
             f"gateway drops crc/counter {b['gateway']['drops_crc']}/{b['gateway']['drops_counter']}",
             f"bus load at {b['bitrate_bps'] / 1000:g} kbit/s: mean {b['load_pct_mean']:.2f} %, peak "
             f"{b['load_pct_peak_10ms']:.1f} % (10 ms) / {b['load_pct_peak_1s']:.1f} % (1 s); "
             + (f"latency min/mean/p99/max {_ms(b['latency_s'])} ms; queue drops {b['drops']}"
                if b["latency_s"] else "latency not modelled on this bus")]
    return "\n".join(lines)


def _ms(lat: dict) -> str:
    return "/".join(f"{1000 * lat[k]:.3f}" for k in ("min", "mean", "p99", "max"))
