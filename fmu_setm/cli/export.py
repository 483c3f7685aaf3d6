"""fmu-setm export SCENARIO --out DIR: the FMUs, the .ssp, OspSystemStructure.xml and the
cross-check reference results an external FMI master needs."""

from __future__ import annotations

from pathlib import Path

from fmu_setm import api, signals
from fmu_setm.errors import InputError
from fmu_setm.fmi.export import export
from fmu_setm.cli.progress import ProgressBar


def add_parser(sub):
    p = sub.add_parser("export", help="write the scenario as FMUs + SSP + OSP system structure for any FMI master")
    p.add_argument("scenario", nargs="?", default="paper", help="a built-in name or a TOML file (default: paper)")
    p.add_argument("--out", type=Path, required=True, help="directory to write into (created if missing)")
    p.add_argument("--no-cross-check", action="store_true",
                   help="skip the cross-check reference results (<model>_in.csv, _ref.csv, _ref.opt)")
    p.set_defaults(func=main)


def main(args) -> int:
    # checked first (the name names the .ssp), and --out: export writes into a temp
    # folder and moves the files there at the end
    api.scenario_with(args.scenario)
    if args.out.exists() and not args.out.is_dir():
        raise InputError("--out", f"{args.out} is a file; give a folder")
    res = export(args.scenario, args.out, cross_check=not args.no_cross_check,
                 progress=signals.checked(ProgressBar("cross-check run")))
    n = len(res.system.components)
    print(f"{res.ssp}  (SSP: {n} components, {len(res.system.connections)} connections)")
    print(f"{res.osp}  (OSP libcosim, FMUs beside it)")
    for path in res.fmus.values():
        print(f"{path}  (fmpy validate: no problems)")
    for model, paths in res.cross_check.items():
        print(f"cross-check {model}: " + ", ".join(p.name for p in paths.values()))
    return 0
