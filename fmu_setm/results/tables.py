"""A run's numbers as pandas tables: trace.csv and a run's record (a sweep's runs.parquet:
fmu_setm.sweep.store.read_runs).

pandas is optional (`pip install "fmu-setm[analysis]"`); nothing else in the package
imports it. Every table is indexed by simulation time `t_s` (a sweep's by nothing) and
comes in two layouts:

  wide   one row per sample time, columns (component, variable): df["AV1"]["x_m"],
         df.xs("x_m", axis=1, level="variable") for every vehicle
  long   one row per (t_s, component), a column per variable: what groupby and
         seaborn take (df.groupby("component")["u_x_n"].abs().max())

trace.csv's own column names join the vehicle and the quantity with "_" (AV1_x_m): only
letters, digits and "_", which numpy.genfromtxt(names=True) keeps as they are (it drops
".", so a dotted name would come out as AV1x_m).
"""

from __future__ import annotations

import csv
import re
from pathlib import Path

from ..errors import InputError

LAYOUTS = ("wide", "long")
# trace.csv's quantities, per vehicle, in this order (results.trace writes them)
TRACE_COLUMNS = ("x_m", "y_m", "vx_mps", "vy_mps", "ref_x_m", "ref_y_m", "ref_vx_mps",
                 "z1_x_m", "z1_y_m", "z2_x", "z2_y", "u_x_n", "u_y_n", "events")


def csv_name(text: str) -> str:
    """text with every character genfromtxt would drop or change made "_"."""
    return re.sub(r"[^0-9A-Za-z_]", "_", str(text))


def trace_prefixes(names) -> list[str]:
    """The column prefix of each vehicle in trace.csv, unique: its name made a CSV name
    (csv_name), its number appended where two names come out the same."""
    prefixes = [csv_name(n) for n in names]
    seen: dict[str, int] = {}
    for p in prefixes:
        seen[p] = seen.get(p, 0) + 1
    return [p if seen[p] == 1 else f"{p}_{i + 1}" for i, p in enumerate(prefixes)]


def pandas_module():
    """pandas, or an InputError that says how to install it."""
    try:
        import pandas
    except ImportError:
        raise InputError("pandas", "not installed; these tables need it: python3 -m pip install "
                                   "\"fmu-setm[analysis]\" (or pandas itself)") from None
    return pandas


def _layout(layout: str) -> str:
    if layout not in LAYOUTS:
        raise InputError("layout", f"{layout!r} is not one of {', '.join(LAYOUTS)}")
    return layout


def _shaped(pd, t_s, columns: dict, layout: str):
    """columns: (component, variable) -> samples at t_s."""
    import numpy as np
    t_s = np.asarray(t_s, dtype=float)
    if layout == "wide":
        wide = pd.DataFrame({k: np.asarray(v) for k, v in columns.items()}, index=pd.Index(t_s, name="t_s"))
        wide.columns = pd.MultiIndex.from_tuples(list(columns), names=["component", "variable"])
        return wide
    components = list(dict.fromkeys(c for c, _ in columns))
    variables = list(dict.fromkeys(v for _, v in columns))
    n, m = len(t_s), len(components)
    long = {"t_s": np.repeat(t_s, m), "component": np.tile(np.array(components, dtype=object), n)}
    for var in variables:
        # (n, m): sample k of component j at row k * m + j; NaN where j lacks the variable
        block = np.full((n, m), np.nan)
        for j, comp in enumerate(components):
            if (comp, var) in columns:
                block[:, j] = columns[(comp, var)]
        long[var] = block.ravel()
    return pd.DataFrame(long)


def read_trace(path, layout: str = "wide"):
    """trace.csv (fmu_setm.run's) as a DataFrame indexed by t_s [s]. Wide: columns
    (component, variable), the component the vehicle's column prefix (its name), the
    variables results.trace.COLUMNS; long: one row per (t_s, component)."""
    COLUMNS = TRACE_COLUMNS
    pd = pandas_module()
    layout = _layout(layout)
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            header = next(csv.reader(fh), [])
    except OSError as exc:
        raise InputError("path", f"cannot read {path} ({exc.strerror or exc}); give the trace.csv "
                                 "of a run (fmu-setm run writes it into its --out folder)") from None
    n = len(COLUMNS)
    if not header or header[0] != "t_s" or (len(header) - 1) % n:
        raise InputError("path", f"{path} is not a trace.csv: its header should be t_s and then "
                                 f"{n} columns per vehicle")
    columns = {}
    frame = pd.read_csv(path)
    for start in range(1, len(header), n):
        names = header[start:start + n]
        prefix = names[0][:-len(COLUMNS[0]) - 1]
        if names != [f"{prefix}_{c}" for c in COLUMNS]:
            raise InputError("path", f"{path}: columns {names[0]}..{names[-1]} are not one vehicle's "
                                     f"({', '.join(COLUMNS)})")
        for name, var in zip(names, COLUMNS):
            columns[(prefix, var)] = frame[name].to_numpy()
    return _shaped(pd, frame["t_s"].to_numpy(), columns, layout)


def record_to_pandas(record, layout: str = "wide"):
    """A SignalRecord (RunResult, SystemResult) as a DataFrame indexed by t_s [s]: every
    component.variable it records, columns (component, variable) or, long, one row per
    (t_s, component) (a variable another component lacks is NaN there)."""
    pd = pandas_module()
    layout = _layout(layout)
    columns = {(c, v): record[f"{c}.{v}"] for c in record.components() for v in record.variables(c)}
    return _shaped(pd, record.t_s, columns, layout)
