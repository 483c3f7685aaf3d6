"""fmu-setm command line: one module per subcommand; each only parses and prints.

Every error ends as one line on stderr, `fmu-setm: error: KEY: RULE`, and the exit
status of its class (fmu_setm.errors: 2 for bad input, 1 for a failed run or export, 1
for anything unexpected); Ctrl-C ends with 130. `--debug` prints the whole chain
instead. The library names its own parameters (`bitrate_bps`, `out_dir`); the line
names the flag of the subcommand typed (`--bitrate`, `--out`) when there is one.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import threading
import traceback

from fmu_setm import __version__
from fmu_setm.errors import SetmError
from fmu_setm.cli import bench, build_fmus, busload, compare, cosim, ecu, export, rig, run, scenario, stress

SUBCOMMANDS = (run, compare, bench, scenario, build_fmus, export, cosim, busload, rig, ecu, stress)

# the library's key -> the flag that sets it; used only when the subcommand typed has
# that flag (a scenario key such as `bus.bitrate_bps` stays as it is)
FLAG_OF_KEY = {
    "bitrate_bps": "--bitrate",
    "bus": "--bus",
    "sensor_bus": "--sensor-bus",
    "trace_every_s": "--trace-every",
    "out_dir": "--out",
    "realtime speed": "--realtime",
    "modes": "--modes",
    "vehicle": "--vehicle",
    "order": "--order",
    "stop time / step": "--stop-time",
}

INTERRUPTED = "fmu-setm: interrupted; results of this run are incomplete (no summary.json)"


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        # usage errors: one line and exit 2, like every other bad input
        self.exit(2, f"{self.prog}: error: {message}\n")


def _subparsers(parser: argparse.ArgumentParser) -> dict:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices
    return {}


def _add_debug(parser: argparse.ArgumentParser, top: bool) -> None:
    # accepted before and after the subcommand; a subcommand's parser leaves the value
    # alone unless the flag is given there (SUPPRESS), so `fmu-setm --debug run` holds
    parser.add_argument("--debug", action="store_true", default=False if top else argparse.SUPPRESS,
                        help="on an error, print the full chain (traceback) instead of one line")
    for child in _subparsers(parser).values():
        _add_debug(child, top=False)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="fmu-setm", description="Switched event-triggered formation control "
                     "of a vehicle platoon: plant FMUs, ECUs on a CAN bus.")
    parser.add_argument("--version", action="version", version=f"fmu-setm {__version__}")
    # not required: without a command main() prints the whole usage, not argparse's one line
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for mod in SUBCOMMANDS:
        mod.add_parser(sub)
    _add_debug(parser, top=True)
    return parser


def _flags(parser: argparse.ArgumentParser, args) -> set[str]:
    """The option strings of the subcommand (and sub-action) the user typed."""
    flags: set[str] = set()
    p = parser
    names = [getattr(args, "command", None), getattr(args, "action", None)]
    for name in names:
        p = _subparsers(p).get(name) if name else None
        if p is None:
            break
        for action in p._actions:
            flags.update(o for o in action.option_strings if o.startswith("--"))
    return flags


def flag_for(key: str, flags: set[str]) -> str:
    """The flag of the subcommand typed that sets the library's `key`, else the key."""
    flag = FLAG_OF_KEY.get(key)
    return flag if flag in flags else key


def _one_line(text: str) -> str:
    return " ".join(part.strip() for part in str(text).splitlines() if part.strip())


def error_line(exc: BaseException, flags: set[str] = frozenset()) -> str:
    if isinstance(exc, SetmError):
        return f"fmu-setm: error: {flag_for(exc.key, flags)}: {_one_line(exc.rule)}"
    what = _one_line(str(exc))
    return (f"fmu-setm: error: internal error: {type(exc).__name__}{': ' + what if what else ''}; "
            "rerun with --debug for the traceback")


@contextlib.contextmanager
def _noting_ctrl_c(pressed: list):
    """Ctrl-C raises KeyboardInterrupt as usual, and is noted in `pressed`: when it lands
    inside a plant FMU's Python code, the FMU's C++ wrapper (pythonfmu) turns it into a
    failed FMI call, and the run then ends with an FMU error instead; it is still an
    interruption (exit 130)."""
    if threading.current_thread() is not threading.main_thread() \
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield   # SIGINT ignored or handled by someone else: leave it so
        return

    def on_sigint(signum, frame):
        pressed.append(signum)
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, on_sigint)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "command", None) is None:
        # no command: the usage and every command, on stderr, exit 2 (a usage error, as
        # argparse ends every other one)
        parser.print_help(sys.stderr)
        return 2
    debug = getattr(args, "debug", False)
    pressed: list = []
    try:
        with _noting_ctrl_c(pressed):
            return args.func(args) or 0
    except KeyboardInterrupt:
        if debug:
            traceback.print_exc()
        print(INTERRUPTED, file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - every error ends as one line (or the chain with --debug)
        if debug:
            traceback.print_exc()
        if pressed:   # Ctrl-C that came back as an FMU error
            print(INTERRUPTED, file=sys.stderr)
            return 130
        if not debug:
            print(error_line(exc, _flags(parser, args)), file=sys.stderr)
        return exc.exit_code if isinstance(exc, SetmError) else 1


def entry() -> None:
    code = main()
    # Everything is written and closed by now. Skip the interpreter's teardown: the
    # plant FMU's C++ wrapper (pythonfmu) has been seen to corrupt the heap while the
    # process exits, which would turn a finished run into a crash (see docs/method.md).
    for stream in (sys.stdout, sys.stderr, sys.__stdout__, sys.__stderr__):
        if stream is not None:
            stream.flush()
    os._exit(code)
