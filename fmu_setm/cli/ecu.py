"""fmu-setm ecu [SCENARIO] --vehicle N --bus I:C [--sensor-bus I:C]: one vehicle's ECU."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from fmu_setm.errors import InputError
from fmu_setm.cli.table import wrap

EPILOG = """\
example (one ECU of a split run; fmu-setm rig --help shows the whole run):
  fmu-setm ecu --vehicle 2 --bus socketcan:vcan0 --sensor-bus socketcan:vcan1 \\
      --report reports/ecu_2.json
it runs until the rig ends the run (the paper's 50 s: about 50 s, paced by the rig)
"""


def check_writable(path: Path, flag: str) -> None:
    """A file the command writes at its end: bad input before it starts, not after."""
    if path.is_dir():
        raise InputError(flag, f"cannot write {path}: it is a folder; give a file name")
    if not path.parent.is_dir():
        raise InputError(flag, f"cannot write {path}: no folder {path.parent}; create it or choose another")


def add_parser(sub):
    p = sub.add_parser("ecu", help="one vehicle's controller ECU as its own process (split run)", epilog=EPILOG)
    p.add_argument("scenario", nargs="?", default="paper",
                   help="built-in name or TOML file, the rig's (default: paper)")
    p.add_argument("--vehicle", type=int, required=True, help="1-based vehicle number")
    p.add_argument("--bus", required=True, help="formation bus INTERFACE:CHANNEL")
    p.add_argument("--sensor-bus", help="the rig's sensor bus (default: --bus)")
    p.add_argument("--report", type=Path, help="write this ECU's counts as JSON here at the end")
    p.set_defaults(func=main)


def main(args) -> int:
    if args.report is not None:
        check_writable(args.report, "--report")
    from fmu_setm import api
    from fmu_setm.nodes.security import keys_note
    note = keys_note(api.scenario_with(args.scenario))
    if note:
        print(wrap(f"fmu-setm: note: {note}"), file=sys.stderr)
    r = api.ecu(args.scenario, args.vehicle, bus=args.bus, sensor_bus=args.sensor_bus, report=args.report)
    print(json.dumps({k: r[k] for k in ("vehicle", "events", "frames_sent", "ended")}))
    return 0
