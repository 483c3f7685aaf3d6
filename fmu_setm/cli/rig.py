"""fmu-setm rig [SCENARIO] --bus I:C [--sensor-bus I:C]: the plant side of a split run."""

from __future__ import annotations

import math
from pathlib import Path

from fmu_setm.errors import InputError
from fmu_setm.cli.run import report

EPILOG = """\
example (a split run: one ECU process per vehicle, then the rig, on the same buses):
  for n in 1 2 3 4; do
    fmu-setm ecu --vehicle $n --bus socketcan:vcan0 --sensor-bus socketcan:vcan1 &
  done
  fmu-setm rig --bus socketcan:vcan0 --sensor-bus socketcan:vcan1
paced to the wall clock (--realtime 1, the default): the paper's 50 s take about 50 s, plus the
ECUs' start-up
"""


def add_parser(sub):
    p = sub.add_parser("rig", help="HIL-style rig: plant FMUs, actuator gateway, sensors and clock on the bus",
                       epilog=EPILOG)
    p.add_argument("scenario", nargs="?", default="paper",
                   help="built-in name or TOML file, the same as every ECU's (default: paper)")
    p.add_argument("--bus", required=True, help="formation bus INTERFACE:CHANNEL, e.g. socketcan:vcan0")
    p.add_argument("--sensor-bus", help="rig's own bus for sensors and clock, e.g. socketcan:vcan1 (default: --bus)")
    p.add_argument("--realtime", type=float, default=1.0, metavar="SPEED", help="wall-clock pacing (default 1)")
    p.add_argument("--command-timeout", type=float, default=None, metavar="S",
                   help="an actuator without commands or heartbeat this long goes to its safe state "
                        "(controlled braking; default: the scenario's [bus].command_timeout_s)")
    p.add_argument("--start-timeout", type=float, default=300.0, metavar="S",
                   help="wait this long for every ECU to announce itself (default 300 s)")
    p.add_argument("--drop", action="append", default=[], metavar="ID:FROM:TO",
                   help="the gateway loses frame ID (hex) between FROM and TO s of simulation time; repeatable")
    p.add_argument("--ecu-reports", type=Path, metavar="DIR",
                   help="folder the ECUs write their reports to (fmu-setm ecu --report DIR/ecu_N.json): "
                        "their alarms, degraded neighbours and counts join summary.json")
    p.add_argument("--report-wait", type=float, default=30.0, metavar="S",
                   help="after the run, wait this long for the ECUs' reports (default 30 s)")
    p.add_argument("--out", type=Path, help="output folder (default: results/<scenario>/rig)")
    p.set_defaults(func=main)


def parse_drop(spec: str) -> tuple[int, float, float]:
    try:
        fid, lo, hi = spec.split(":")
        window = (int(fid, 16), float(lo), float(hi))
    except ValueError:
        raise InputError("--drop", f"{spec!r} is not ID:FROM:TO, e.g. 0x082:1.0:1.5") from None
    if not 0 <= window[0] <= 0x1FFFFFFF:
        raise InputError("--drop", f"{spec!r}: the id must be a CAN id, 0..0x1FFFFFFF")
    if not (math.isfinite(window[1]) and math.isfinite(window[2]) and window[1] <= window[2]):
        raise InputError("--drop", f"{spec!r}: FROM and TO must be numbers of seconds, FROM not after TO")
    return window


def _seconds(flag: str, value: float, *, zero: bool = False) -> float:
    if not math.isfinite(value) or value < 0 or (value == 0 and not zero):
        raise InputError(flag, f"must be a finite number of seconds {'>=' if zero else '>'} 0 (got {value})")
    return value


def main(args) -> int:
    if not (math.isfinite(args.realtime) and args.realtime > 0):
        # a rig is paced to the wall clock: the ECUs are processes that must keep up
        raise InputError("--realtime", f"must be a finite speed factor > 0 (got {args.realtime})")
    if args.command_timeout is not None:
        _seconds("--command-timeout", args.command_timeout)
    _seconds("--start-timeout", args.start_timeout, zero=True)
    _seconds("--report-wait", args.report_wait, zero=True)
    from fmu_setm import api
    s = api.rig(args.scenario, args.out, bus=args.bus, sensor_bus=args.sensor_bus, speed=args.realtime,
                command_timeout_s=args.command_timeout, start_timeout_s=args.start_timeout,
                drop=[parse_drop(d) for d in args.drop], ecu_reports=args.ecu_reports,
                report_wait_s=args.report_wait)
    print(report(s))
    return 0
