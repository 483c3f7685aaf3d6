"""fmu-setm keys generate SCENARIO --out FILE: the SecOC key file of a scenario, one
random AES-128 key per sending node (ECU_1..ECU_n), readable by its owner only (0600).

The keys themselves are never printed; what is printed is the file and the nodes.
"""

from __future__ import annotations

from pathlib import Path

from fmu_setm.errors import InputError
from fmu_setm.cli.table import wrap

EPILOG = """\
example:
  fmu-setm keys generate fault-forge-cmd-secoc --out keys.json
then in the scenario: [security] mode = "secoc", key_file = "keys.json"
"""


def add_parser(sub):
    p = sub.add_parser("keys", help="SecOC keys: generate a key file for a scenario", epilog=EPILOG)
    ss = p.add_subparsers(dest="action", required=True)
    gen = ss.add_parser("generate", help="write a key file (mode 0600) with a random AES-128 key per ECU; "
                                         "point [security] key_file at it", epilog=EPILOG)
    gen.add_argument("scenario", help="a built-in scenario name or a TOML file (its vehicles name the ECUs)")
    gen.add_argument("--out", required=True, metavar="FILE", help="the key file to write, e.g. keys.json")
    gen.add_argument("--force", action="store_true", help="overwrite FILE if it exists")
    gen.set_defaults(func=main_generate)


def main_generate(args) -> int:
    from fmu_setm.can_bus.keys import generate_keys, sending_nodes, write_keys
    from fmu_setm.scenario import load_scenario
    sc = load_scenario(args.scenario)
    out = Path(args.out)
    if out.is_dir():
        raise InputError("out_dir", f"{out} is a folder; give the key file's name, e.g. {out / 'keys.json'}")
    if not out.parent.is_dir():
        raise InputError("out_dir", f"folder {out.parent} does not exist")
    if out.exists() and not args.force:
        raise InputError("out_dir", f"{out} exists; not overwriting a key file (--force to replace it)")
    nodes = sending_nodes(len(sc.vehicles))
    try:
        write_keys(generate_keys(nodes), out, overwrite=args.force)
    except ValueError as exc:
        raise InputError("out_dir", str(exc)) from None
    except OSError as exc:
        raise InputError("out_dir", f"cannot write {out} ({exc.strerror})") from None
    print(wrap(f"wrote {out}: {len(nodes)} AES-128 keys ({nodes[0]}..{nodes[-1]}), mode 0600; "
               f"set [security] mode = \"secoc\" and key_file = \"{out.resolve()}\" (a relative key_file is "
               "read from the scenario file's folder)"))
    return 0
