"""fmu-setm cosim SYSTEM.ssp | DIR/fmi3 | SYSTEM.toml: run a system with this package's master
(the FMI 2.0 system of an .ssp; an FMI 3.0 / FMI-LS-BUS system: the fmi3 folder of export
--fmi 3, or any wiring file of fmu_setm.fmi.fmi3.wiring, run by fmu_setm.fmi.fmi3.cosim)."""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from fmu_setm import signals
from fmu_setm.errors import InputError
from fmu_setm.cli.table import headed, wrap

# what the summary prints; everything else is not kept while running
_PRINTED = ("updates", "frames_delivered", "busy_s")

EPILOG = """\
examples:
  fmu-setm export paper --out export && fmu-setm cosim export/paper.ssp
  fmu-setm cosim export/paper.ssp --stop-time 5 --order jacobi   # as fmpy's SSP master steps
  fmu-setm export paper --out export --fmi 3 && fmu-setm cosim export/fmi3
  fmu-setm cosim my-system.toml --stop-time 0.5   # any FMI-LS-BUS system: its wiring file
"""


def add_parser(sub):
    p = sub.add_parser("cosim", help="run a system (.ssp, the fmi3 folder of --fmi 3, or an FMI-LS-BUS "
                                     "wiring file .toml) with this package's FMI master", epilog=EPILOG)
    p.add_argument("ssp", type=Path, help="the .ssp that `fmu-setm export` wrote, or its fmi3 folder "
                                          "(export --fmi 3: FMI 3.0 ECUs on the FMI-LS-BUS bus FMU), or "
                                          "the wiring file (.toml) of an FMI 3.0 / FMI-LS-BUS system")
    p.add_argument("--stop-time", type=float, metavar="S", help="stop time in s (default: the SSD's)")
    p.add_argument("--order", type=order, default=None, metavar="{gauss-seidel,jacobi}",
                   help="gauss-seidel (default): the in-process master's step; jacobi: as fmpy's SSP master "
                        "and libcosim (.ssp only)")
    p.add_argument("--log", type=Path, metavar="FILE",
                   help="the bus FMU's candump log (default: bus.log beside the system: DIR/bus.log for "
                        "DIR/x.ssp and DIR/x.toml, DIR/fmi3/bus.log for DIR/fmi3)")
    p.set_defaults(func=main)


def order(text: str) -> str:
    """One of fmi.fmi2.master.ORDERS (checked when given: the master's module loads numpy and
    fmpy, and `--help` loads neither)."""
    from fmu_setm.fmi.fmi2.master import ORDERS
    if text not in ORDERS:
        raise argparse.ArgumentTypeError(f"invalid choice: {text!r} (choose from "
                                         f"{', '.join(map(repr, ORDERS))})")
    return text


def check_log(log: Path) -> None:
    """Bad input before the run starts: the bus FMU would refuse to initialise on a log
    it cannot write (a SimulationError then, long after the user could have fixed it)."""
    folder = log.parent
    if log.is_dir():
        raise InputError("--log", f"cannot write {log}: it is a folder; give a file name")
    if not folder.is_dir():
        raise InputError("--log", f"cannot write {log}: no folder {folder}; create it or choose another")
    if log.exists() and not os.access(log, os.W_OK):
        raise InputError("--log", f"cannot write {log}: the file is not writable; choose another")
    if not log.exists() and not os.access(folder, os.W_OK | os.X_OK):
        raise InputError("--log", f"cannot write {log}: folder {folder} is not writable; choose another")


def _read(ssp: Path):
    from fmu_setm.fmi.ssp import read_ssp
    try:
        return read_ssp(ssp)
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - any file that is not what export writes
        raise InputError(str(ssp), f"not a readable SSP ({type(exc).__name__}: {' '.join(str(exc).split())}); "
                                   "give the .ssp that `fmu-setm export` wrote") from None


def main(args) -> int:
    if args.ssp.is_dir() or args.ssp.suffix == ".toml":
        return _fmi3_main(args)
    from fmu_setm.fmi.fmi3.cosim import is_fmi3_ssp
    if args.ssp.suffix == ".ssp" and args.ssp.is_file() and is_fmi3_ssp(args.ssp):
        return _fmi3_main(args)
    from fmu_setm.cli.progress import ProgressBar
    from fmu_setm.fmi.fmi2.master import MAX_STEPS, ORDERS, simulate_system
    args.order = args.order or ORDERS[0]
    if not args.ssp.is_file():
        raise InputError(str(args.ssp), "no such file; run `fmu-setm export --out DIR` first")
    if args.stop_time is not None and not (math.isfinite(args.stop_time) and args.stop_time > 0):
        raise InputError("--stop-time", f"must be a number of seconds > 0 (got {args.stop_time})")
    # the log beside the system, never in the working directory by default
    log = args.log if args.log is not None else args.ssp.with_name("bus.log")
    check_log(log)
    params = {"CAN.log_path": str(log)}
    system = _read(args.ssp)
    stop_s = system.stop_s if args.stop_time is None else args.stop_time
    steps = (stop_s - system.start_s) / system.step_s if system.step_s > 0 else math.inf
    if not steps <= MAX_STEPS:
        raise InputError("--stop-time", f"{stop_s:g} s at the system's step {system.step_s:g} s is {steps:.3g} "
                                        f"steps; at most {MAX_STEPS:.0e}")
    record = [f"{c.name}.{name}" for c in system.components
              for name, causality, _ in c.connectors if causality == "output" and name in _PRINTED]
    res = simulate_system(args.ssp, stop_time_s=args.stop_time, order=args.order, parameters=params,
                          record=record, progress=signals.checked(ProgressBar(f"cosim {args.order}"),
                                                   step_s=system.step_s, start_s=system.start_s))
    t_end = res.t_s[-1]
    updates = [int(res[f"{c.name}.updates"][-1]) for c in res.system.components if f"{c.name}.updates" in res.outputs]
    frames = int(res["CAN.frames_delivered"][-1]) if "CAN.frames_delivered" in res.outputs else 0
    busy = float(res["CAN.busy_s"][-1]) if "CAN.busy_s" in res.outputs else 0.0
    steps = int(round((t_end - res.system.start_s) / res.system.step_s))
    print(headed(f"{args.ssp}:", f"{steps} steps to t = {t_end:g} s ({args.order})"))
    print(wrap("control updates per ECU: " + ", ".join(str(u) for u in updates)))
    print(f"frames on the bus: {frames}; bus load {100 * busy / t_end:.2f} % mean")
    return 0


def _fmi3_main(args) -> int:
    """An FMI 3.0 system: the fmi3 folder of an export (its system.toml, with the
    export's own checks), or a wiring file; the frames through the LS-BUS bus FMU,
    bus.log as the FMI 2.0 bus FMU writes it."""
    from fmu_setm.cli.progress import ProgressBar
    from fmu_setm.fmi.fmi3.cosim import SYSTEM_FILE, load_system, simulate_lsbus_system
    from fmu_setm.fmi.fmi3.master import simulate_fmi3_system
    folder = args.ssp.is_dir()
    exported = folder and (args.ssp / "ECU_1.fmu").is_file()
    if folder and not exported and not (args.ssp / SYSTEM_FILE).is_file():
        if not (args.ssp / "CAN.fmu").is_file():
            raise InputError(str(args.ssp), "a folder, but not the fmi3 folder of `fmu-setm export --fmi 3` "
                                            f"(no ECU_1.fmu, no CAN.fmu, no {SYSTEM_FILE} in it): give "
                                            "DIR/<scenario>.ssp, DIR/fmi3 or a wiring file")
    if not folder and not args.ssp.is_file():
        raise InputError(str(args.ssp), "no such wiring file")
    # an .ssp of FMI 3.0 FMUs comes here too (fmi3.cosim reads it as a wiring file)
    if args.order is not None:
        raise InputError("--order", "the FMI 3.0 system has one order (the LS-BUS event order of "
                                    "fmi.fmi3.cosim); leave --order out, or give the .ssp")
    if args.stop_time is not None and not (math.isfinite(args.stop_time) and args.stop_time > 0):
        raise InputError("--stop-time", f"must be a number of seconds > 0 (got {args.stop_time})")
    log = args.log or (args.ssp / "bus.log" if folder else args.ssp.with_name("bus.log"))
    check_log(log)
    bar = signals.checked(ProgressBar("cosim fmi3"))
    if exported:
        system = None
        res = simulate_fmi3_system(args.ssp, args.stop_time, log_path=log, progress=bar)
    else:
        system = load_system(args.ssp)
        for line in system.warnings:
            print(wrap(f"fmu-setm: warning: {line}"), file=sys.stderr)
        res = simulate_lsbus_system(system, args.stop_time, log_path=log, progress=bar)
    for line in res.get("warnings", [])[len(system.warnings) if system else 0:]:
        print(wrap(f"fmu-setm: warning: {line}"), file=sys.stderr)
    t = res["t_s"]
    steps = len(t) - 1
    print(headed(f"{args.ssp}:", f"{steps} steps to t = {t[-1]:g} s (FMI 3.0, FMI-LS-BUS CAN)"))
    sent = [(k.split(".")[0], int(v[-1])) for k, v in res.items() if k.endswith(".frames_sent")]
    if sent:
        print(wrap("frames sent per node: " + ", ".join(f"{name} {n}" for name, n in sent)))
    safe = [k.split(".", 1)[1].removesuffix("_safe_state") for k, v in res.items()
            if k.endswith("_safe_state") and len(v) and v[-1]]
    print(wrap(f"frames on the bus: {len(res['frames'])}, logged in {log}"
               + (f"; actuators in their safe state: {', '.join(safe)}" if safe else "")))
    return 0
