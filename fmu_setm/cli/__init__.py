"""fmu-setm command line: one module per subcommand; each only parses and prints."""

from __future__ import annotations

import argparse
import os
import sys

from fmu_setm.errors import SetmError
from fmu_setm.cli import bench, build_fmus, busload, compare, cosim, ecu, export, rig, run, scenario

SUBCOMMANDS = (run, compare, bench, scenario, build_fmus, export, cosim, busload, rig, ecu)


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        # usage errors: one line and exit 2, like every other bad input
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="fmu-setm", description="Switched event-triggered formation control "
                     "of a vehicle platoon: plant FMUs, ECUs on a CAN bus.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for mod in SUBCOMMANDS:
        mod.add_parser(sub)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args) or 0
    except SetmError as exc:
        print(f"fmu-setm: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("fmu-setm: interrupted; results of this run are incomplete (no summary.json)", file=sys.stderr)
        return 130


def entry() -> None:
    code = main()
    # Everything is written and closed by now. Skip the interpreter's teardown: the
    # plant FMU's C++ wrapper (pythonfmu) has been seen to corrupt the heap while the
    # process exits, which would turn a finished run into a crash (see docs/method.md).
    for stream in (sys.stdout, sys.stderr, sys.__stdout__, sys.__stderr__):
        if stream is not None:
            stream.flush()
    os._exit(code)
