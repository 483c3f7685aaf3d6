"""A sweep's folder: the rows on disk, consistent at every moment.

  runs.jsonl     the journal: one JSON row per finished run, appended and flushed as the
                 run comes back (the truth a resumed sweep starts from; a line cut off
                 by a kill is ignored)
  runs.parquet   the table (pyarrow), one row per point, rewritten from the rows every
                 WRITE_EVERY_S (longer for a table slow to write) during a sweep and at
                 its end, Ctrl-C included:
  runs.csv       the same table as CSV; both written to a temporary file and renamed
                 over the old one, so a reader never sees half a table
  sweep.json     what the folder holds: scenario, swept keys, duration, seeds, points
  runs/<id>/     with --keep summary: each run's summary.json; --keep all: its output

A row is keyed by its point_id (the hash of the resolved scenario): the last row of a
point wins (a failed point run again with --retry-failed).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

from ..errors import InputError
from .task import INT_METRICS, METRICS

JOURNAL = "runs.jsonl"
PARQUET = "runs.parquet"
CSV = "runs.csv"
MANIFEST = "sweep.json"
RUNS_DIR = "runs"
WRITE_EVERY_S = 2.0
FORMAT = 1

HEAD = ("point_id",)
TAIL = ("seed", "status", "error") + METRICS + ("updates_per_vehicle", "wall_s", "worker", "host", "pid",
                                                 "started_unix_s", "finished_unix_s")
_INTS = {"seed", "pid", *INT_METRICS}
_STRS = {"point_id", "status", "error", "worker", "host"}


def _jsonable(v):
    if isinstance(v, float) and not math.isfinite(v):
        return {"float": repr(v)}   # inf (never settled) survives the JSON round trip
    return v


def _from_json(v):
    if isinstance(v, dict) and set(v) == {"float"}:
        return float(v["float"])
    return v


class Journal:
    """runs.jsonl, opened for appending."""

    def __init__(self, out: Path):
        self.path = out / JOURNAL
        self._f = open(self.path, "a", encoding="utf-8")

    def append(self, row: dict) -> None:
        self._f.write(json.dumps({k: _jsonable(v) for k, v in row.items()}, separators=(",", ":")) + "\n")
        self._f.flush()
        os.fsync(self._f.fileno())

    def close(self) -> None:
        self._f.close()


def read_journal(out: Path) -> list[dict]:
    path = Path(out) / JOURNAL
    if not path.is_file():
        return []
    rows = []
    with open(path, encoding="utf-8") as f:
        for line in f:
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue   # the line a kill cut off: that run is simply run again
            if isinstance(row, dict) and "point_id" in row:
                rows.append({k: _from_json(v) for k, v in row.items()})
    return rows


def read_rows(out: Path) -> dict[str, dict]:
    """point_id -> row: the journal, else (a folder copied without it) runs.parquet."""
    out = Path(out)
    rows = read_journal(out)
    if not rows and (out / PARQUET).is_file():
        try:
            import pyarrow.parquet as pq
        except ImportError:
            raise InputError(str(out), f"holds {PARQUET} and no {JOURNAL}: reading it needs pyarrow "
                                       '(pip install "fmu-setm[sweep]")') from None
        rows = pq.read_table(out / PARQUET).to_pylist()
    by_id: dict[str, dict] = {}
    for r in rows:
        by_id[r["point_id"]] = r
    return by_id


def _arrow_type(name: str, values: list):
    import pyarrow as pa
    if name == "updates_per_vehicle":
        return pa.list_(pa.int64())
    if name in _INTS:
        return pa.int64()
    if name in _STRS:
        return pa.string()
    seen = [v for v in values if v is not None]
    if seen and all(isinstance(v, bool) for v in seen):
        return pa.bool_()
    if seen and all(isinstance(v, int) and not isinstance(v, bool) for v in seen):
        return pa.int64()
    if seen and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in seen):
        return pa.float64()
    if seen:
        return pa.string()
    return pa.float64()


def columns(keys: list[str], rows: list[dict]) -> list[str]:
    cols = list(HEAD) + [k for k in keys if k not in HEAD + TAIL] + list(TAIL)
    extra = sorted({k for r in rows for k in r if not k.startswith("_")} - set(cols))
    return cols[:len(HEAD) + len(keys)] + extra + cols[len(HEAD) + len(keys):]


def to_table(keys: list[str], rows: list[dict]):
    import pyarrow as pa
    cols = columns(keys, rows)
    arrays, fields = [], []
    for c in cols:
        values = [r.get(c) for r in rows]
        t = _arrow_type(c, values)
        if t == pa.string():
            values = [None if v is None else str(v) for v in values]
        elif t == pa.float64():
            values = [None if v is None else float(v) for v in values]
        arrays.append(pa.array(values, type=t))
        fields.append(pa.field(c, t))
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields))


def _replace(path: Path, write) -> None:
    tmp = path.with_name(path.name + ".part")
    write(tmp)
    os.replace(tmp, path)


def write_tables(out: Path, keys: list[str], rows: list[dict]) -> None:
    """runs.parquet and runs.csv from the rows, each replaced in one rename."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq
    out = Path(out)
    table = to_table(keys, rows)
    _replace(out / PARQUET, lambda p: pq.write_table(table, p))
    # CSV has no lists: the per-vehicle updates as "212;301;306;678"
    i = table.schema.get_field_index("updates_per_vehicle")
    joined = pa.array([None if v is None else ";".join(map(str, v))
                       for v in table.column(i).to_pylist()], type=pa.string())
    flat = table.set_column(i, pa.field("updates_per_vehicle", pa.string()), joined)
    _replace(out / CSV, lambda p: pacsv.write_csv(flat, p))


def read_manifest(out: Path) -> dict | None:
    path = Path(out) / MANIFEST
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, OSError) as exc:
        raise InputError("out_dir", f"{path} is not a sweep manifest ({exc}); use another folder") from None


def write_manifest(out: Path, manifest: dict) -> None:
    path = Path(out) / MANIFEST
    _replace(path, lambda p: p.write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8"))


def prepare(out: Path) -> Path:
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError("out_dir", f"cannot create {out} ({exc.strerror}); choose a writable folder") from None
    if not os.access(out, os.W_OK):
        raise InputError("out_dir", f"{out} is not writable; choose a writable folder")
    return out


def read_runs(sweep_dir):
    """A sweep's runs.parquet (fmu-setm sweep, compare --pareto) as a pandas DataFrame: one
    row per run, the swept scenario keys as their columns ("trigger.delta2"), then the
    metrics of fmu_setm.sweep.task.METRICS. pandas is the optional extra [analysis]."""
    from ..results.tables import pandas_module
    pd = pandas_module()
    path = Path(sweep_dir) / PARQUET
    if not path.is_file():
        raise InputError("sweep_dir", f"{sweep_dir} holds no {PARQUET}; give a folder fmu-setm sweep "
                                      "wrote (its --out)")
    return pd.read_parquet(path)
