"""fmu-setm scenario show|list: the built-in scenarios as TOML."""

from __future__ import annotations

from fmu_setm.scenario import BUILTIN, builtin_path, load_scenario
from fmu_setm.scenario.load import STRESS
from fmu_setm.errors import InputError


def add_parser(sub):
    p = sub.add_parser("scenario", help="show or list scenarios")
    ss = p.add_subparsers(dest="action", required=True)
    show = ss.add_parser("show", help="print a built-in scenario's TOML (a starting point for your own)")
    show.add_argument("name", nargs="?", default="paper")
    show.set_defaults(func=main_show)
    ls = ss.add_parser("list", help="list the built-in scenarios")
    ls.set_defaults(func=main_list)
    check = ss.add_parser("check", help="validate a scenario file")
    check.add_argument("file")
    check.set_defaults(func=main_check)


def main_show(args) -> int:
    if args.name not in BUILTIN:
        raise InputError(args.name, f"no built-in scenario of that name; use one of {', '.join(BUILTIN)}")
    print(builtin_path(args.name).read_text(encoding="utf-8"), end="")
    return 0


def main_list(args) -> int:
    for name in BUILTIN:
        if name not in STRESS:
            print(f"{name}: {load_scenario(name).description}")
    print("\nstress scenarios (`fmu-setm stress` runs them, the paper under each rule of compare, "
          "and the big platoons):")
    for name in STRESS:
        print(f"{name}: {load_scenario(name).description}")
    return 0


def main_check(args) -> int:
    from fmu_setm import api   # the rules of a run too: a plain name, a size that fits
    sc = api.scenario_with(args.file)
    print(f"{args.file}: ok ({len(sc.vehicles)} vehicles, {sc.duration_s:g} s at {sc.step_s:g} s)")
    return 0
