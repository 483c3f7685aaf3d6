"""fmu-setm build-fmus --out DIR: the FMUs a scenario uses, with cross-check reference
results (_in.csv, _ref.csv, _ref.opt) for other FMI tools."""

from __future__ import annotations

from pathlib import Path

from fmu_setm.errors import ExportError, InputError
from fmu_setm.cli.table import path_note, wrap

EPILOG = """\
example:
  fmu-setm build-fmus paper --out fmus       # the plant FMU and its 10 s cross-check reference
(the whole system for an FMI master: fmu-setm export)
"""


def add_parser(sub):
    p = sub.add_parser("build-fmus", help="write the scenario's plant FMU(s) into --out", epilog=EPILOG)
    p.add_argument("scenario", nargs="?", default="paper",
                   help="built-in name or TOML file (default: paper); it names how many plant instances run")
    p.add_argument("--out", type=Path, required=True, help="directory to write into (created if missing)")
    p.set_defaults(func=main)


def main(args) -> int:
    from fmpy.validation import validate_fmu

    from fmu_setm.fmi.build import build_plant_fmu
    from fmu_setm.fmi.crosscheck import write_cross_check
    from fmu_setm.scenario import load_scenario
    sc = load_scenario(args.scenario)
    if args.out.exists() and not args.out.is_dir():
        raise InputError("--out", f"{args.out} is a file; give a folder")
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError("--out", f"cannot create {args.out} ({exc.strerror})") from None
    path = build_plant_fmu(args.out)
    problems = validate_fmu(str(path))
    if problems:
        raise ExportError(str(path), "the built FMU does not validate: " + "; ".join(problems))
    refs = write_cross_check(path, args.out)
    print(path_note(path, f"{len(sc.vehicles)} instances in scenario {sc.name}; fmpy validate: no problems"))
    print(wrap("cross-check reference: " + ", ".join(p.name for p in refs.values())))
    return 0
