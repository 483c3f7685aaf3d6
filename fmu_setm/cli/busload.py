"""fmu-setm busload FILE --bitrate BPS: bus load of any CAN log python-can reads."""

from __future__ import annotations

import json
import math
import os
import sys

from fmu_setm.errors import InputError
from fmu_setm.cli.table import render, wrap

EPILOG = """\
examples:
  fmu-setm busload results/paper/bus.log --bitrate 500000   # a run's log, in a second
  candump -l vcan0; fmu-setm busload candump-*.log --bitrate 500000 --worst-case
  fmu-setm busload trace.blf --bitrate 500000 --fd-bitrate 2000000 --json
"""


def add_parser(sub):
    p = sub.add_parser("busload", help="bus load of a CAN log (candump .log, .asc, .blf, .csv, .trc): "
                                       "bits, load per window, per id", epilog=EPILOG)
    p.add_argument("file", help="the log; its format is chosen by suffix, as python-can does")
    p.add_argument("--bitrate", required=True, metavar="BPS", help="(nominal) bit rate in bit/s, e.g. 500000")
    p.add_argument("--fd-bitrate", metavar="BPS", help="CAN FD data-phase bit rate in bit/s "
                                                       "(needed when the log has FD frames with bit rate switch)")
    p.add_argument("--worst-case", action="store_true",
                   help="worst-case stuffing (Davis et al. 2007 bound) instead of each frame's exact stuff bits")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    p.set_defaults(func=main)


def _bitrate(option: str, text: str | None) -> float | None:
    if text is None:
        return None
    try:
        value = float(text)
    except ValueError:
        raise InputError(option, f"must be a number of bit/s (got {text!r})") from None
    if not (value > 0 and math.isfinite(value)):
        raise InputError(option, f"must be > 0 bit/s (got {text})")
    return value


def main(args) -> int:
    bitrate_bps = _bitrate("--bitrate", args.bitrate)
    fd_bitrate_bps = _bitrate("--fd-bitrate", args.fd_bitrate)
    from fmu_setm.can_bus.busload import LogReadError, busload
    try:
        res = busload(args.file, bitrate_bps, fd_bitrate_bps, exact=not args.worst_case)
    except FileNotFoundError:
        raise InputError(args.file, "no such file") from None
    except LogReadError as exc:
        raise InputError(args.file, str(exc)) from None
    except ValueError as exc:
        # a frame the timing model rejects, e.g. FD with bit rate switch and no --fd-bitrate
        raise InputError(args.file, str(exc)) from None
    if res["warnings"]:
        # a log cut off, frames out of order: one line, and the result still printed
        print(wrap(f"fmu-setm: warning: {args.file}: {'; '.join(res['warnings'])}"), file=sys.stderr)
    try:
        print(json.dumps(res, indent=2) if args.json else report(args.file, res), flush=True)
    except BrokenPipeError:
        # `| head` closed the pipe: the reader has what it wanted; say nothing more
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0


def _rate(bps: float) -> str:
    return f"{bps:.0f}" if bps == int(bps) else f"{bps:g}"


def report(name: str, res: dict) -> str:
    fd = f", {res['fd_frames']} CAN FD" if res["fd_frames"] else ""
    n_err = res["error_frames_skipped"]
    skipped = f", {n_err} error frame{'s' if n_err != 1 else ''} skipped" if n_err else ""
    rates = f"{_rate(res['bitrate_bps'])} bit/s" + (f" (data phase {_rate(res['fd_bitrate_bps'])} bit/s)"
                                                   if res["fd_bitrate_bps"] else "")
    # one fact per line, each within 100 columns (--json has every number)
    lines = [wrap(f"{name}: {res['frames']} frames{fd}{skipped} at {rates}, {res['stuffing']} stuffing")]
    if not res["frames"]:
        return "\n".join(lines)
    t0 = res["t_first_s"]
    lines += [f"total bits {res['total_bits']} (interframe space included), busy {res['busy_s']:.6f} s "
              f"of {res['duration_s']:.6f} s",
              f"times below from the first frame (stamped {t0:.6f})",
              "offered load (each frame in the window its timestamp falls in, as canbusload counts):",
              f"  mean {res['load_pct_mean']:.2f} %, peak 10 ms {res['load_pct_peak_10ms']:.2f} % "
              f"(window from {res['load_pct_peak_10ms_start_s'] - t0:.3f} s),",
              f"  peak 1 s {res['load_pct_peak_1s']:.2f} % (window from {res['load_pct_peak_1s_start_s'] - t0:.3f} s)",
              "carried load (each frame on the wire after the one before, split at window edges; at most 100 %):",
              f"  peak 10 ms {res['carried_pct_peak_10ms']:.2f} %, peak 1 s {res['carried_pct_peak_1s']:.2f} %",
              ""]
    rows = [[f"{start_s - t0:.3f}", load] for start_s, load in zip(res["load_pct_per_1s_start_s"],
                                                                   res["load_pct_per_1s"])]
    lines += ["offered load per 1 s window (those with frames)", render(["from s", "load %"], rows), ""]
    rows = [[key, v["frames"], v["bits"], v["load_pct_mean"]] for key, v in res["by_id"].items()]
    lines += ["per id", render(["id", "frames", "bits", "load %"], rows)]
    if res["load_pct_peak_10ms"] > 100:
        lines += ["", wrap("note: an offered window above 100 % holds more frames than the bus can carry at "
                           "this bit rate (timestamps closer than the frames' own bus time, or a frame cut by "
                           "the window's edge)")]
    return "\n".join(lines)
