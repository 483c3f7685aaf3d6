"""fmu-setm export SCENARIO --out DIR: the FMUs, the .ssp, OspSystemStructure.xml and the
cross-check reference results an external FMI master needs; --fmi 3: also the FMI 3.0
system (FMI-LS-BUS ECUs and bus simulation, the plant) in DIR/fmi3."""

from __future__ import annotations

import argparse
from pathlib import Path

from fmu_setm import signals
from fmu_setm.errors import InputError
from fmu_setm.cli.table import path_note, wrap

EPILOG = """\
examples:
  fmu-setm export paper --out export         # FMUs, paper.ssp, OspSystemStructure.xml, references
  fmu-setm export paper --out export --fmi 3 # also the FMI 3.0 system in export/fmi3
  fmu-setm export my.toml --out x --no-cross-check   # the system only, no 2 s reference runs
then: fmu-setm cosim export/paper.ssp (or fmpy, libcosim; see the README)
"""


def add_parser(sub):
    p = sub.add_parser("export", help="write the scenario as FMUs + SSP + OSP system structure for any FMI master",
                       epilog=EPILOG)
    p.add_argument("scenario", nargs="?", default="paper", help="a built-in name or a TOML file (default: paper)")
    p.add_argument("--out", type=Path, required=True, help="directory to write into (created if missing)")
    p.add_argument("--no-cross-check", action="store_true",
                   help="skip the cross-check reference results (<model>_in.csv, _ref.csv, _ref.opt)")
    p.add_argument("--fmi", type=fmi_version, default=2, metavar="{2,3}",
                   help="2 (default): the FMI 2.0 system; 3: also the FMI 3.0 one (FMI-LS-BUS) in DIR/fmi3")
    p.set_defaults(func=main)


def fmi_version(text: str) -> int:
    from fmu_setm.fmi.export import FMI_VERSIONS
    allowed = ", ".join(map(str, FMI_VERSIONS))
    try:
        value = int(text)
    except ValueError:
        value = None
    if value not in FMI_VERSIONS:
        raise argparse.ArgumentTypeError(f"must be one of {allowed} (got {text!r})")
    return value


def main(args) -> int:
    # checked first (the name names the .ssp), and --out: export writes into a temp
    # folder and moves the files there at the end
    from fmu_setm import api
    from fmu_setm.cli.progress import ProgressBar
    from fmu_setm.fmi.build import PLANT_FMU_NAME as PLANT_FMU
    from fmu_setm.fmi.export import export
    api.scenario_with(args.scenario)
    if args.out.exists() and not args.out.is_dir():
        raise InputError("--out", f"{args.out} is a file; give a folder")
    res = export(args.scenario, args.out, cross_check=not args.no_cross_check,
                 progress=signals.checked(ProgressBar("cross-check run")), fmi=args.fmi)
    n = len(res.system.components)
    print(path_note(res.ssp, f"SSP: {n} components, {len(res.system.connections)} connections"))
    print(path_note(res.osp, "OSP libcosim, FMUs beside it"))
    for path in res.fmus.values():
        print(path_note(path, "fmpy validate: no problems"))
    for path in res.fmi3:
        what = ("FMI 2.0 plant of the FMI 3.0 system" if path.name == PLANT_FMU
                else "the FMI 3.0 system's wiring file: fmu-setm cosim it" if path.suffix == ".toml"
                else "the FMI 3.0 system as an SSP (networks as Binary connections)" if path.suffix == ".ssp"
                else "FMI 3.0, fmpy validate: no problems")
        print(path_note(path, what))
    for model, paths in res.cross_check.items():
        print(wrap(f"cross-check {model}: " + ", ".join(p.name for p in paths.values())))
    return 0
