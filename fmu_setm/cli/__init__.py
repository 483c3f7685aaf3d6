"""fmu-setm command line: one module per subcommand; each only parses and prints.

Every error ends as one message on stderr, `fmu-setm: error: KEY: RULE` (wrapped at 100
columns, the lines after the first indented), and the exit status of its class
(fmu_setm.errors: 2 for bad input, 1 for a failed run or export, 1 for anything
unexpected). SIGINT (Ctrl-C) and SIGTERM end every command with one line
and exit 130 / 143 (fmu_setm.signals: acted on between steps, never inside an FMU call;
a run stopped in the stepper also prints, on stdout, the last step it completed).
`--debug` prints the whole chain instead. The library names its own parameters
(`bitrate_bps`, `out_dir`); the line names the flag of the subcommand typed (`--bitrate`,
`--out`) when there is one.

The subcommand modules import only what their parsers need (argparse, this package's
errors and tables): numpy, python-can, cantools and fmpy load when a command runs, so
`--help` and `--version` answer at once.
"""

from __future__ import annotations

import os
import sys

from fmu_setm import signals


def _as_program() -> bool:
    """True when this import is the fmu-setm program starting (python -m fmu_setm, the
    console script), not a library or test importing the CLI."""
    main = sys.modules.get("__main__")
    spec = getattr(main, "__spec__", None)
    if spec is not None and spec.name in ("fmu_setm.__main__", "fmu_setm.cli.__main__"):
        return True
    return os.path.basename(getattr(main, "__file__", "") or "") in ("fmu-setm", "fmu-setm.exe")


if _as_program():
    # before the heavy imports below: a signal during them is noted, and main() acts on it
    signals.install()
    signals.hold()

import argparse  # noqa: E402  (after the handler, on purpose)
import contextlib  # noqa: E402
import shutil  # noqa: E402
import signal  # noqa: E402
import textwrap  # noqa: E402
import traceback  # noqa: E402

from fmu_setm import __version__  # noqa: E402
from fmu_setm.errors import SetmError  # noqa: E402
from fmu_setm.cli.table import wrap  # noqa: E402
from fmu_setm.cli import bench, build_fmus, busload, compare, cosim, ecu, export, rig, run, scenario, stress  # noqa: E402
from fmu_setm.cli import dbc, keys  # noqa: E402
from fmu_setm.cli import sweep  # noqa: E402

SUBCOMMANDS = (run, compare, bench, scenario, build_fmus, export, cosim, busload, rig, ecu, stress, keys)
SUBCOMMANDS += (sweep, dbc)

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
    "vehicles": "--vehicles",
    "order": "--order",
    "stop time / step": "--stop-time",
    "sweep_duration_s": "--sweep-duration",
    "sweep_runs": "--sweep-runs",
    "workers": "--workers",
    "set": "--set",
    "ecu_reports": "--ecu-reports",
    "report_wait_s": "--report-wait",
    "fmi": "--fmi",
}

INTERRUPTED = "fmu-setm: interrupted; results of this run are incomplete (no summary.json)"
TERMINATED = "fmu-setm: terminated (SIGTERM); results of this run are incomplete (no summary.json)"

# commands with FMU calls outside the stepper (fmpy's simulate_fmu in the cross-checks,
# the master for exported systems, fmpy's and libcosim's masters in bench --exported):
# there a signal is only noted, and acted on at the next check (cosim: every step) or when
# the command returns. Every other command is stopped at once outside the stepper's loop.
DEFERRED = {"cosim", "export", "build-fmus", "bench"}


HELP_WIDTH = 100


class _Formatter(argparse.RawDescriptionHelpFormatter):
    """argparse's help within 100 columns (the terminal's width when it is narrower);
    the epilog's examples as written."""

    def __init__(self, prog, indent_increment=2, max_help_position=24, width=None):
        if width is None:
            width = min(shutil.get_terminal_size().columns, HELP_WIDTH) - 2
        super().__init__(prog, indent_increment, max_help_position, width)


class _Parser(argparse.ArgumentParser):
    """Usage errors as one message; the epilog (the examples) as written; `words`: a first
    argument that is a command of its own (`sweep report DIR` beside `sweep SCENARIO`)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _Formatter)
        text = kwargs.get("description")
        if text and "\n" not in text:
            # the epilog is kept as written (the examples' lines), so a one-line
            # description is filled here
            kwargs["description"] = textwrap.fill(text, HELP_WIDTH - 2, break_on_hyphens=False,
                                                  break_long_words=False)
        super().__init__(*args, **kwargs)
        self.words: dict[str, argparse.ArgumentParser] = {}

    def add_word(self, word: str, **kwargs) -> argparse.ArgumentParser:
        kwargs.setdefault("prog", f"{self.prog} {word}")
        self.words[word] = parser = _Parser(**kwargs)
        return parser

    def parse_known_args(self, args=None, namespace=None):
        if args and args[0] in self.words:
            return self.words[args[0]].parse_known_args(args[1:], namespace)
        return super().parse_known_args(args, namespace)

    def error(self, message):
        # usage errors: one message and exit 2, like every other bad input
        self.exit(2, message_text(f"{self.prog}: error: {message}") + "\n")


def message_text(line: str) -> str:
    """One message as lines of at most 100 columns, the lines after the first indented
    (a word longer than that, a long path, stays whole)."""
    return wrap(line)


def _subparsers(parser: argparse.ArgumentParser) -> dict:
    """The commands under parser: its subparsers and its words."""
    words = dict(getattr(parser, "words", {}))
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return {**action.choices, **words}
    return words


def _add_debug(parser: argparse.ArgumentParser, top: bool) -> None:
    # accepted before and after the subcommand; a subcommand's parser leaves the value
    # alone unless the flag is given there (SUPPRESS), so `fmu-setm --debug run` holds
    parser.add_argument("--debug", action="store_true", default=False if top else argparse.SUPPRESS,
                        help="on an error, print the full chain (traceback) instead of one message")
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


def interrupted_line(signum: int) -> str:
    return TERMINATED if signum == signal.SIGTERM else INTERRUPTED


def _interrupted(exc: BaseException | None, debug: bool) -> int:
    signals.hold()   # from here every signal is only noted
    signum = getattr(exc, "signum", None) or signals.pending() or signal.SIGINT
    if debug and exc is not None:
        traceback.print_exc()
    step, t_s = getattr(exc, "step", None), getattr(exc, "t_s", None)
    if step is not None and t_s is not None:
        # what was simulated and logged: bus.log holds every frame delivered by t_s
        with contextlib.suppress(OSError, ValueError):
            print(f"fmu-setm: stopped after step {step} at t = {t_s:.6f} s (simulation time)", flush=True)
    if _is_terminal(sys.stderr):
        print(file=sys.stderr)   # end a progress bar's line first
    print(interrupted_line(signum), file=sys.stderr)
    return signals.exit_code(signum)


def _is_terminal(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, OSError, ValueError):
        return False


def main(argv=None, *, _exiting: bool = False) -> int:
    """The command line; returns the exit status. _exiting: the process ends right after
    (entry()), so signals stay noted-only on the way out."""
    with signals.handling():
        signals.release()   # what was noted during the imports is acted on from here
        try:
            return _main(argv)
        finally:
            signals.hold()
            signals.reset()
            if not _exiting:
                signals.release()


def _main(argv) -> int:
    debug = "--debug" in (sys.argv[1:] if argv is None else argv)
    try:
        signals.check()
        parser = build_parser()
        args = parser.parse_args(argv)
    except KeyboardInterrupt as exc:
        return _interrupted(exc, debug)
    if getattr(args, "command", None) is None:
        # no command: the usage and every command, on stderr, exit 2 (a usage error, as
        # argparse ends every other one)
        parser.print_help(sys.stderr)
        return 2
    debug = getattr(args, "debug", False)
    try:
        scope = signals.deferred() if args.command in DEFERRED else contextlib.nullcontext()
        with scope:
            code = args.func(args) or 0
        signals.check()   # noted in a deferred command after its last check
        return code
    except KeyboardInterrupt as exc:
        return _interrupted(exc, debug)
    except Exception as exc:  # noqa: BLE001 - every error ends as one line (or the chain with --debug)
        signals.hold()
        if signals.pending() is not None:
            # a signal that an FMU's wrapper or a library turned into an error of its own
            return _interrupted(None, debug) if not debug else _interrupted(exc, debug)
        if debug:
            traceback.print_exc()
        else:
            print(message_text(error_line(exc, _flags(parser, args))), file=sys.stderr)
        return exc.exit_code if isinstance(exc, SetmError) else 1


def entry() -> None:
    code = main(_exiting=True)
    signals.ignore()   # the interpreter's finalisation would put SIG_DFL back
    sys.exit(code)
