"""fmu-setm scenario show|list|check|reference|schema: scenarios as TOML, checked, and
their reference."""

from __future__ import annotations

from pathlib import Path

from fmu_setm.errors import InputError
from fmu_setm.cli.table import wrap

# the scenario modules load numpy and the control law: imported where a command runs, so
# `--help` loads neither
EPILOG = """\
examples:
  fmu-setm scenario list
  fmu-setm scenario show paper > my.toml     # a starting point for your own
  fmu-setm scenario check my.toml            # every rule of a run, without running it
  fmu-setm scenario reference > scenario.md  # every key, its unit, default and rule
  fmu-setm scenario schema > scenario.schema.json   # for an editor that checks TOML
"""


def add_parser(sub):
    p = sub.add_parser("scenario", help="show or list scenarios", epilog=EPILOG)
    ss = p.add_subparsers(dest="action", required=True)
    show = ss.add_parser("show", help="print a scenario's TOML with every key, defaults included (a "
                                      "starting point for your own)", epilog=EPILOG)
    show.add_argument("name", nargs="?", default="paper", help="built-in name or TOML file (default: paper)")
    show.add_argument("--as-written", action="store_true",
                      help="the file as written, with its comments, instead of every key")
    show.add_argument("--no-comments", action="store_true", help="no comment above each key")
    show.set_defaults(func=main_show)
    ls = ss.add_parser("list", help="list the built-in scenarios", epilog=EPILOG)
    ls.set_defaults(func=main_list)
    check = ss.add_parser("check", help="check a scenario file by every rule a run applies", epilog=EPILOG)
    check.add_argument("file", help="a TOML scenario file or a built-in name; no default")
    check.add_argument("--bus", help="INTERFACE:CHANNEL the run would use (default: the scenario's)")
    check.set_defaults(func=main_check)
    ref = ss.add_parser("reference", help="print the scenario reference (docs/scenario.md)", epilog=EPILOG)
    ref.add_argument("--write", metavar="DOCS", type=Path,
                     help="write every generated reference into the folder DOCS instead: scenario.md, "
                          "library.md, schemas/scenario.schema.json, schemas/summary.schema.json")
    ref.set_defaults(func=main_reference)
    schema = ss.add_parser("schema", help="print the JSON Schema of a scenario file (or of summary.json)",
                           epilog=EPILOG)
    schema.add_argument("--summary", action="store_true", help="the schema of a run's summary.json")
    schema.set_defaults(func=main_schema)


def main_show(args) -> int:
    from fmu_setm.scenario import BUILTIN, scenario_text
    from fmu_setm.scenario.load import unchecked_scenario
    from fmu_setm.scenario.reference import scenario_toml
    if args.name not in BUILTIN and not Path(args.name).is_file():
        raise InputError(args.name, f"no built-in scenario of that name and no such file; use a TOML file "
                                    f"or one of {', '.join(BUILTIN)}")
    if args.as_written:
        print(scenario_text(args.name)[0], end="")
        return 0
    text = scenario_toml(unchecked_scenario(args.name), comments=not args.no_comments)
    if not args.no_comments:
        text = (f"# {args.name} with every key, a default where the file gives none (docs/scenario.md;\n"
                f"# `fmu-setm scenario show --as-written {args.name}`: the file itself, with its notes)\n\n"
                + text)
    print(text, end="")
    return 0


def main_list(args) -> int:
    from fmu_setm.scenario import BUILTIN, load_scenario
    from fmu_setm.scenario.load import STRESS
    for name in BUILTIN:
        if name not in STRESS:
            print(wrap(f"{name}: {load_scenario(name).description}"))
    print("\n" + wrap("stress scenarios (`fmu-setm stress` runs them, the paper under each rule of compare, "
                      "and the big platoons):"))
    for name in STRESS:
        print(wrap(f"{name}: {load_scenario(name).description}"))
    return 0


def main_check(args) -> int:
    from fmu_setm import api   # every rule of a run: a plain name, a size that fits, the keys, the bus
    sc = api.check(args.file, bus=args.bus)
    print(f"{args.file}: ok ({len(sc.vehicles)} vehicles, {sc.duration_s:g} s at {sc.step_s:g} s)")
    return 0


def main_reference(args) -> int:
    from fmu_setm.scenario.reference import scenario_markdown
    if args.write is None:
        print(scenario_markdown(), end="")
        return 0
    from fmu_setm.reference import write_documents
    for path in write_documents(args.write):
        print(f"wrote {path}")
    return 0


def main_schema(args) -> int:
    from fmu_setm.scenario.reference import scenario_schema, schema_json
    if args.summary:
        from fmu_setm.reference import summary_schema
        print(schema_json(summary_schema()), end="")
    else:
        print(schema_json(scenario_schema()), end="")
    return 0
