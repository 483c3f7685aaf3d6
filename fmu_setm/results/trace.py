"""trace.csv: one row per sample time, columns per vehicle ('AV1_x_m', ...; the names
results.tables gives, which numpy.genfromtxt keeps; results.tables.read_trace reads it
into pandas)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from .record import RunResult
from .tables import TRACE_COLUMNS as COLUMNS, trace_prefixes


def write_trace(r: RunResult, path: Path, every_steps: int) -> int:
    """Write every `every_steps`-th sample (1: every step); `events` counts the ECU's
    events since the previous row (where the ECUs run in other processes: the commands
    the gateway applied). Returns the number of rows."""
    sc = r.scenario
    idx = np.arange(0, len(r.t_s), every_steps)
    events = r.signal("fired" if r.fired is not None else "applied")
    cum = np.cumsum(events, axis=0)
    ev = np.diff(np.concatenate([np.zeros((1, cum.shape[1])), cum[idx]]), axis=0)
    p_ref = r.reference.position_m[idx]
    v_ref = r.reference.speed_mps[idx]
    x, y, vx, vy, z1x, z1y, z2x, z2y, ux, uy = (
        r.signal(name)[idx] for name in ("x_m", "y_m", "vx_mps", "vy_mps", "z1_x_m", "z1_y_m",
                                         "z2_x", "z2_y", "force_x_n", "force_y_n"))
    header = ["t_s"] + [f"{p}_{c}" for p in trace_prefixes(v.name for v in sc.vehicles) for c in COLUMNS]
    tmp = path.with_suffix(".csv.part")
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for row, k in enumerate(idx):
            out = [f"{r.t_s[k]:.6f}"]
            for i, v in enumerate(sc.vehicles):
                out += [f"{x[row, i]:.6f}", f"{y[row, i]:.6f}", f"{vx[row, i]:.6f}", f"{vy[row, i]:.6f}",
                        f"{p_ref[row] + v.offset_m[0]:.6f}", f"{v.offset_m[1]:.6f}", f"{v_ref[row]:.6f}",
                        f"{z1x[row, i]:.6g}", f"{z1y[row, i]:.6g}", f"{z2x[row, i]:.6g}",
                        f"{z2y[row, i]:.6g}", f"{ux[row, i]:.3f}", f"{uy[row, i]:.3f}", int(ev[row, i])]
            w.writerow(out)
    tmp.replace(path)  # a reader never sees a half-written trace under the final name
    return len(idx)
