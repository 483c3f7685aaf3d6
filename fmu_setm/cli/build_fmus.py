"""fmu-setm build-fmus --out DIR: the FMUs a scenario uses, with cross-check reference
results (_in.csv, _ref.csv, _ref.opt) for other FMI tools."""

from __future__ import annotations

from pathlib import Path

from fmpy.validation import validate_fmu

from fmu_setm.fmi.build import build_plant_fmu
from fmu_setm.fmi.crosscheck import write_cross_check

from fmu_setm.scenario import load_scenario
from fmu_setm.errors import ExportError, InputError


def add_parser(sub):
    p = sub.add_parser("build-fmus", help="write the scenario's plant FMU(s) into --out")
    p.add_argument("scenario", nargs="?", default="paper")
    p.add_argument("--out", type=Path, required=True)
    p.set_defaults(func=main)


def main(args) -> int:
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
    print(f"{path} ({len(sc.vehicles)} instances in scenario {sc.name}; fmpy validate: no problems)")
    print("cross-check reference: " + ", ".join(p.name for p in refs.values()))
    return 0
