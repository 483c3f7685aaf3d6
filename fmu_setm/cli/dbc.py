"""fmu-setm dbc [--secoc]: the path of the installed CAN database, for tools that decode
the bus (`python3 -m cantools decode "$(fmu-setm dbc)" < results/paper/bus.log`): a
pip install has no checkout to point them at."""

from __future__ import annotations

EPILOG = """\
example:
  fmu-setm dbc                   # the classic frames of security modes none and e2e
  fmu-setm dbc --secoc           # the CAN FD frames of [security] mode = "secoc"
  python3 -m cantools decode "$(fmu-setm dbc)" < results/paper/bus.log | head
"""


def add_parser(sub):
    p = sub.add_parser("dbc", help="print the path of the installed CAN database (DBC) the frames follow",
                       epilog=EPILOG)
    p.add_argument("--secoc", action="store_true",
                   help="the database of [security] mode = \"secoc\" (CAN FD frames with a MAC)")
    p.set_defaults(func=main)


def main(args) -> int:
    # the paths only: can_bus.dbc would load cantools, which --help must not
    from importlib.resources import files
    name = "fmu_setm_secoc.dbc" if args.secoc else "fmu_setm.dbc"
    print(files("fmu_setm.can_bus") / name)
    return 0
