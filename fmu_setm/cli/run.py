"""fmu-setm run [SCENARIO]: the scenario end to end, the paper's table, files in --out."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from fmu_setm.errors import InputError
from fmu_setm.cli.table import alarm_lines, fmt, render, wrap

EPILOG = """\
examples:
  fmu-setm run                               # the paper's 50 s: about 20 s, then the figures
  fmu-setm run platoon16 --no-figures        # a built-in scenario, the tables only
  fmu-setm run my.toml --out results/mine    # your own (fmu-setm scenario show paper > my.toml)
  fmu-setm run --bus socketcan:vcan0 --realtime   # on a SocketCAN interface, paced to the clock
"""


def add_parser(sub):
    p = sub.add_parser("run", help="run a scenario (default: the paper's) and print its table", epilog=EPILOG)
    p.add_argument("scenario", nargs="?", default="paper",
                   help="built-in name (fmu-setm scenario list) or TOML file (default: paper)")
    p.add_argument("--out", type=Path, help="output folder (default: results/<scenario>)")
    p.add_argument("--bus", help="INTERFACE:CHANNEL, e.g. socketcan:vcan0 (default: python-can's "
                                 "configuration, else simbus: this package's in-process simulated CAN "
                                 "bus, with arbitration and each frame's exact time on the wire; "
                                 "python-can's virtual:NAME is another bus, without timing)")
    p.add_argument("--bitrate", type=int, metavar="BPS", help="bitrate of the simulated bus (default: the scenario's, 500000)")
    p.add_argument("--trace-every", type=float, metavar="S", help="trace.csv sample period in s (default 0.01)")
    p.add_argument("--trace-every-step", action="store_true", help="write every simulation step to trace.csv")
    p.add_argument("--realtime", type=float, nargs="?", const=1.0, metavar="SPEED",
                   help="pace the run to the wall clock, SPEED times real time (default 1); "
                        "without it the run goes as fast as it can")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--log-epoch", type=_log_epoch, metavar="SECONDS|now",
                   help="stamp bus.log with simulation time plus SECONDS (default 1000000000, "
                        "fixed so runs compare bit for bit; 'now': the wall clock at the start); "
                        "summary.json's bus.log_epoch_s records it; simulated buses only")
    p.set_defaults(func=main)


def main(args) -> int:
    from fmu_setm import api
    from fmu_setm.cli.progress import ProgressBar
    from fmu_setm.nodes.security import refuse_derived_keys_on
    from fmu_setm.sim.buses import parse_bus
    sc = api.scenario_with(args.scenario, args.bitrate)
    every = sc.step_s if args.trace_every_step else args.trace_every
    out = args.out or api.default_out_dir(sc)
    bus_spec = parse_bus(args.bus)   # a bad spec is the only line, not after the note below
    if bus_spec is not None:
        # before the bus is probed: keys anyone can derive are refused on a real one
        refuse_derived_keys_on(sc, bus_spec[0])
    api.check_realtime(args.realtime)
    if bus_spec is not None and bus_spec[0] not in ("simbus", "virtual"):
        probe_bus(sc, bus_spec)   # an interface that will not open: its line alone, not after the note
    if args.realtime is None and args.bus and not args.bus.startswith(("simbus:", "virtual:")):
        print(wrap(f"fmu-setm: note: running as fast as it can on {args.bus}; frames are stamped with the "
                   "kernel's clock, so their spacing is not the simulated timing (--realtime paces the run)"),
              file=sys.stderr)
    def table(summary):
        # the table as soon as the numbers are known, while the figures are drawn
        print(report(summary), flush=True)
        if not args.no_figures:
            workers = summary["figures_in_background"]
            print("\n" + wrap(f"writing the figures into {out}/ "
                               + (f"(in the background, {workers} processes, since the run ended) ..."
                                  if workers else "...")), flush=True)

    s = api.run(sc, out, bus=args.bus, trace_every_s=every, figures=not args.no_figures,
                progress=ProgressBar(f"run {sc.name}"), realtime=args.realtime, log_epoch_s=args.log_epoch,
                figures_progress=ProgressBar(f"figures {sc.name}", unit="fig"), on_summary=table)
    print("\n" + wrap(f"wrote {out}/: summary.json, {s['bus']['log']}, trace.csv"
                       + (f", {len(s['figures'])} figures" if s["figures"] else "")))
    return 0


def probe_bus(sc, bus_spec) -> None:
    """Open and close one node on the bus, so an interface that does not exist is its
    own one line (with how to create it) before anything else is printed."""
    from fmu_setm.sim.buses import bus_settings, open_node
    node = open_node(bus_settings(sc, bus_spec), "probe")
    node.shutdown()


def _log_epoch(text: str) -> float:
    # checked here, so a bad value is argparse's one line naming --log-epoch
    from fmu_setm import api
    try:
        return api._log_epoch_s(text)
    except InputError as exc:
        raise argparse.ArgumentTypeError(exc.rule) from None


def report(s: dict) -> str:
    """The run's tables and notes, every line within WIDTH columns (summary.json has
    every number): communication per vehicle, then motion per vehicle."""
    from fmu_setm.results.summary import PERIODIC_RATE_HZ
    base_s = s["baseline_period_s"]
    second = abs(base_s * PERIODIC_RATE_HZ - 1.0) > 1e-9   # a baseline other than 1 kHz
    comm_headers = ["vehicle", "updates", "frames", "reduction vs 1 kHz %"] \
        + ([f"vs {_period(base_s)} periodic %"] if second else []) + ["min IET ms", "mean IET ms"]
    motion_headers = ["vehicle", "settling s", "min spacing m", "vx margin lo/hi m/s",
                      "vy margin lo/hi m/s", "peak accel m/s2"]
    comm, motion = [], []
    frames_headers = ["vehicle", "states", "heartbeats", "drift states", "kbit on wire"]
    updates_headers = ["vehicle", "upd/s settled", "upd/s t>=3s", "back-to-back", "echo %", "chance %"]
    frames, updates = [], []
    for v in s["vehicles"]:
        frames.append([v["name"], v["state_broadcasts"], v.get("heartbeats"), v.get("drift_states"),
                       _kbit(v.get("bits_on_wire"))])
        updates.append([v["name"], v.get("updates_per_s_after_settling"), v.get("updates_per_s_after_3s"),
                        v.get("back_to_back"), _pct(v.get("echo_share")), _pct(v.get("echo_chance"))])
    for v in s["vehicles"]:
        comm.append([v["name"], v["control_updates"], v["frames_sent"], v["reduction_pct"]]
                    + ([v["reduction_vs_baseline_pct"]] if second else [])
                    + [_iet_ms(v["min_inter_event_s"]), _iet_ms(v["mean_inter_event_s"])])
        motion.append([v["name"], v["settling_time_s"], v["min_spacing_m"],
                       f"{fmt(v['vx_margin_low_mps'], 2)}/{fmt(v['vx_margin_high_mps'], 2)}",
                       f"{fmt(v['vy_margin_low_mps'], 2)}/{fmt(v['vy_margin_high_mps'], 2)}",
                       v["peak_accel_mps2"]])
    if second:
        which = (f"reduction: fewer control updates than a periodic controller. vs 1 kHz: at 1 kHz "
                 f"({s['periodic_updates']} updates), the paper's baseline; vs {_period(base_s)} periodic: "
                 f"at {_period(base_s)} ({s['baseline_updates']} updates), the slowest periodic rate that "
                 "settles on this bus ([trigger] baseline_period_s)")
    else:
        which = (f"reduction: fewer control updates than a 1 kHz periodic controller "
                 f"({s['periodic_updates']} updates); no slower periodic baseline recorded for this "
                 "scenario ([trigger] baseline_period_s; fmu-setm compare --find-baseline finds it)")
    f, c, b = s["formation"], s["constraints"], s["bus"]
    silence = s["trigger"].get("max_silence_s")
    counted = ("counted on the bus: states, the vehicle's state frames; heartbeats, those "
               + (f"{fmt(silence, 3)} s or more after the one before" if silence else "sent after a silence (none: "
                  "[trigger] max_silence_s = 0)")
               + "; drift states, the others; kbit on wire, its commands and states with stuff bits and "
               "interframe space; upd/s: control updates per second from the formation's settling on "
               "(settled) and from 3 s on; back-to-back: commands one step apart; echo: the share of its "
               "updates within 1 ms after a neighbour's state frame arrived, chance: the share of all "
               "steps in such a window")
    settled = f["settling_time_s"]
    if settled is None or settled == float("inf"):
        formed = f"formation: error never stays < {f['threshold_m']} m"
    else:
        formed = (f"formation: error < {f['threshold_m']} m from {fmt(settled)} s on "
                  f"(max after that {fmt(f['max_error_after_settling_m'])} m, RMS "
                  f"{fmt(f.get('rms_error_after_settling_m'))} m)")
    notes = [
        f"{formed}, final {fmt(f['final_error_m'], 4)} m",
        f"constraints: {c['violations']} violations; spacing {fmt(c['min_spacing_m'])}..{fmt(c['max_spacing_m'])} m "
        f"in {c['spacing_bounds_m']}; speeds vx in {c['speed_bounds_mps']['vx']}, vy in {c['speed_bounds_mps']['vy']}",
        f"bus: {b['frames']} frames on {b['interface']}:{b['channel']} ({b['time_base']} time), "
        f"gateway drops crc/counter {b['gateway']['drops_crc']}/{b['gateway']['drops_counter']}",
        f"bus load at {b['bitrate_bps'] / 1000:g} kbit/s{_rate_note(b)}: mean {b['load_pct_mean']:.2f} %, peak "
        f"carried {_carried(b, '10ms')} % (10 ms) / {_carried(b, '1s')} % (1 s){_offered(b)}; "
        + (f"latency min/mean/p99/max {_ms(b['latency_s'])} ms; queue drops {b['drops']}"
           if b["latency_s"] else "latency not modelled on this bus")]
    lines = [wrap(f"scenario {s['scenario']}: {s['duration_s']:g} s at {s['step_s'] * 1000:g} ms, "
                  f"trigger {s['trigger']['mode']}"), "", wrap(which), "",
             render(comm_headers, comm), "", render(frames_headers, frames), "", render(updates_headers, updates),
             "", wrap(counted), "", render(motion_headers, motion), ""] + [wrap(n) for n in notes]
    sec = s.get("security")
    if sec is not None and (sec["mode"] != "e2e" or sec["alarms"] or sec["faults"]["plan"] or sec["safe_states"]):
        # a run with a campaign, a protection other than the default, or something detected
        lines += ["", wrap(f"security: {sec['mode']}; rejected {sec['auth_failures']} as not authentic, "
                           f"{sec['replays']} as replays; safe states entered "
                           f"{sum(1 for c in sec['safe_states'] if c['entered'])}")]
        lines += [wrap("fault " + line) for line in sec["faults"]["plan"]]
        lines += alarm_lines(sec["alarms"])
        if sec.get("alarms_note") and (sec["alarms"] or sec["faults"]["plan"]):
            lines += [wrap(f"note ({sec['mode']}): {sec['alarms_note']}")]
    if sec is not None and sec.get("keys_note"):
        lines += [wrap(f"note: {sec['keys_note']}")]
    return "\n".join(lines)


def _carried(b: dict, window: str) -> str:
    return f"{b[f'carried_pct_peak_{window}']:.1f}"


def _offered(b: dict) -> str:
    """The offered peaks, where they exceed what the wire carried (frames stamped closer
    together than their own bus time, or a window's edge cutting a frame)."""
    peaks = [(w, b[f"load_pct_peak_{w}"]) for w in ("10ms", "1s")]
    high = [f"{v:.1f} % ({'10 ms' if w == '10ms' else '1 s'})" for w, v in peaks if v > 100.0]
    return f", offered {' / '.join(high)}" if high else ""


def _rate_note(b: dict) -> str:
    """What the bit rate means: simbus runs at it; on any other bus (python-can's virtual
    has none, vcan none, a real one's is the hardware's) it is the rate the load is
    computed at."""
    return "" if b.get("interface") == "simbus" else " (what these frames would take at it: this bus has no bit rate)"


def _iet_ms(seconds) -> str | None:
    """An inter-event time in ms, with the digits it needs: 0.798 (not 0.001 s), 0.208
    (not 0.000, which reads as Zeno), 312, 2000."""
    if seconds is None or seconds != seconds:
        return None
    if seconds == float("inf"):
        return "never"
    ms = 1000.0 * seconds
    return f"{ms:.0f}" if ms >= 100 else f"{ms:.1f}" if ms >= 10 else f"{ms:.3f}"


def _kbit(bits) -> str | None:
    return None if bits is None else f"{bits / 1000:.3f}"


def _pct(share) -> str | None:
    return None if share is None else f"{100 * share:.1f}"


def _period(period_s: float) -> str:
    return f"{1000 * period_s:g} ms"


def _ms(lat: dict) -> str:
    return "/".join(f"{1000 * lat[k]:.3f}" for k in ("min", "mean", "p99", "max"))
