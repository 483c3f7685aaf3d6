"""`fmu-setm sweep report DIR`: per grid point, over its seeds, the worst, median and best
of each headline number; heat maps (two swept keys) or line plots (one) as PNG.

Every headline number is better when lower (updates, settling time, violations, errors,
bus load, latency), so worst is the largest over the seeds and best the smallest; a run
that never settled counts as an infinite settling time (worst: "never"; the median is
infinite when half the seeds never settled). Only the rows of status "ok" enter the
numbers; `failed` counts the others.

Figures (report_figures): updates (the busiest vehicle's, as the table), settling time,
violations, the median
over seeds in each cell or on each line, the worst-to-best band around a line; a point
with a violation in any seed is marked (a red x on a line, a red frame around a cell;
a grey cell has no number: never settled). With more than two keys, one heat map
of the first two per value of the others (at most MAX_PANELS files per number); with
no key (seeds only), the numbers against the seed.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from statistics import median

from ..errors import InputError
from . import store

# (row column, label, unit) of the report
NUMBERS = (
    ("updates", "control updates, all vehicles", ""),
    ("updates_max", "control updates, busiest vehicle", ""),
    ("settling_time_s", "settling time", "s"),
    ("violations", "violating samples", ""),
    ("final_error_m", "final formation error", "m"),
    ("max_error_m", "largest error after settling", "m"),
    ("peak_accel_mps2", "peak acceleration", "m/s^2"),
    ("load_pct_mean", "mean bus load", "%"),
    ("latency_p99_s", "frame latency p99", "s"),
    ("rms_error_after_settling_m", "RMS error after settling", "m"),
    ("frames_sent", "frames sent (commands + states), all vehicles", ""),
    ("bits_on_wire", "bits on the wire, all vehicles", "bit"),
    ("heartbeats", "heartbeat states, all vehicles", ""),
    ("updates_per_s_after_settling", "control updates after settling, all vehicles", "1/s"),
    ("back_to_back", "commands one step apart, all vehicles", ""),
    ("echo_share", "events within 1 ms of a neighbour's state, mean", ""),
    ("wall_s", "wall time per run", "s"),
)
# updates of the busiest vehicle, as the terminal table shows them (updates w/m/b)
FIGURES = (("updates_max", "updates.png"), ("settling_time_s", "settling_time.png"), ("violations", "violations.png"))
REPORT_JSON = "report.json"
REPORT_CSV = "report.csv"
MAX_PANELS = 12


def load(out: Path) -> tuple[dict, list[dict]]:
    """(manifest, rows) of a sweep folder."""
    out = Path(out)
    manifest = store.read_manifest(out)
    if manifest is None:
        raise InputError(str(out), f"no sweep here (no {store.MANIFEST}); give the --out folder of a sweep")
    rows = list(store.read_rows(out).values())
    if not rows:
        raise InputError(str(out), "the sweep has no rows yet; run it first")
    return manifest, rows


def _stats(values: list[float]) -> dict:
    vals = [float(v) for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    if not vals:
        return {"worst": None, "median": None, "best": None}
    return {"worst": max(vals), "median": median(vals), "best": min(vals)}


def summarize(keys: list[str], rows: list[dict]) -> list[dict]:
    """One entry per grid point (the swept values), in the order the rows first name
    them: values, seeds (ok runs), failed, errors (distinct), violating (any run with a
    violation) and, per number, worst / median / best over the ok runs."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault(tuple(r.get(k) for k in keys), []).append(r)
    out = []
    for values, rs in groups.items():
        ok = [r for r in rs if r.get("status") == "ok"]
        entry = {"values": dict(zip(keys, values)), "seeds": sorted(r.get("seed") for r in ok),
                 "failed": len(rs) - len(ok),
                 "errors": sorted({r.get("error") for r in rs if r.get("status") != "ok" and r.get("error")}),
                 "violating": any((r.get("violations") or 0) > 0 for r in ok)}
        for col, _, _ in NUMBERS:
            entry[col] = _stats([r.get(col) for r in ok])
        out.append(entry)
    return out


def _sort_key(v):
    return (0, v, "") if isinstance(v, (int, float)) and not isinstance(v, bool) else (1, 0, str(v))


def _jsonable(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else (None if math.isnan(obj) else "inf" if obj > 0 else "-inf")
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    return obj


def write_report(out: Path, keys: list[str], points: list[dict]) -> list[Path]:
    """report.json (every number) and report.csv (one line per point)."""
    import csv
    out = Path(out)
    (out / REPORT_JSON).write_text(json.dumps(_jsonable({"keys": keys, "points": points}), indent=2) + "\n")
    with open(out / REPORT_CSV, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(keys + ["seeds", "failed", "violating"]
                   + [f"{col}_{s}" for col, _, _ in NUMBERS for s in ("worst", "median", "best")])
        for p in points:
            w.writerow([p["values"][k] for k in keys] + [len(p["seeds"]), p["failed"], p["violating"]]
                       + [p[col][s] for col, _, _ in NUMBERS for s in ("worst", "median", "best")])
    return [out / REPORT_JSON, out / REPORT_CSV]


def _finite(v):
    return v if v is not None and math.isfinite(v) else math.nan


def report_figures(out: Path, keys: list[str], points: list[dict], rows: list[dict]) -> list[Path]:
    """The PNG files: a line plot per number over one key, a heat map over two."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    written: list[Path] = []
    label = {col: (text, unit) for col, text, unit in NUMBERS}
    for col, name in FIGURES:
        text, unit = label[col]
        title = f"{text}{f' [{unit}]' if unit else ''}"
        if len(keys) == 0:
            ok = sorted((r for r in rows if r.get("status") == "ok"), key=lambda r: r["seed"])
            fig, ax = plt.subplots(figsize=(7, 4))
            xs = [r["seed"] for r in ok]
            ax.plot(xs, [_finite(r.get(col)) for r in ok], "o-", color="C0")
            bad = [r for r in ok if (r.get("violations") or 0) > 0]
            ax.plot([r["seed"] for r in bad], [_finite(r.get(col)) for r in bad], "x", color="red", ms=10,
                    mew=2, label="violation")
            ax.set_xlabel("seed")
            ax.set_ylabel(title)
            _never_note(ax, [r.get(col) for r in ok])
            written.append(_save(fig, out / name, plt))
        elif len(keys) == 1:
            written.append(_line(out / name, keys[0], points, col, title, plt))
        else:
            rest = keys[2:]
            combos = sorted({tuple(p["values"][k] for k in rest) for p in points},
                            key=lambda c: tuple(map(_sort_key, c)))
            for i, combo in enumerate(combos[:MAX_PANELS]):
                sel = [p for p in points if tuple(p["values"][k] for k in rest) == combo]
                suffix = "" if not rest else "_" + "_".join(f"{k}={v}" for k, v in zip(rest, combo))
                path = out / (name[:-4] + _safe(suffix) + ".png")
                sub = f"{title}" + (f"\n{', '.join(f'{k}={v}' for k, v in zip(rest, combo))}" if rest else "")
                written.append(_heat(path, keys[0], keys[1], sel, col, sub, plt))
    return written


def _safe(text: str) -> str:
    return "".join(c if c.isalnum() or c in "._=-" else "_" for c in text)


def _never_note(ax, values) -> None:
    never = sum(1 for v in values if v is not None and v == math.inf)
    if never:
        ax.text(0.99, 0.98, f"{never} never settled (not drawn)", ha="right", va="top",
                transform=ax.transAxes, fontsize=8)


def _save(fig, path: Path, plt) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _line(path: Path, key: str, points: list[dict], col: str, title: str, plt) -> Path:
    numeric = all(isinstance(p["values"][key], (int, float)) and not isinstance(p["values"][key], bool)
                  for p in points)
    # numbers in their order; anything else (strings, zipped values) in the grid's
    pts = sorted(points, key=lambda p: _sort_key(p["values"][key])) if numeric else list(points)
    xs_raw = [p["values"][key] for p in pts]
    xs = xs_raw if numeric else list(range(len(xs_raw)))
    med = [_finite(p[col]["median"]) for p in pts]
    lo = [_finite(p[col]["best"]) for p in pts]
    hi = [_finite(p[col]["worst"]) for p in pts]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.fill_between(xs, lo, hi, color="C0", alpha=0.2, label="best .. worst over seeds")
    ax.plot(xs, med, "o-", color="C0", label="median over seeds")
    bad = [i for i, p in enumerate(pts) if p["violating"]]
    if bad:
        ax.plot([xs[i] for i in bad], [hi[i] if math.isfinite(hi[i]) else med[i] for i in bad], "x",
                color="red", ms=10, mew=2, label="a seed violates a bound")
    if not numeric:
        ax.set_xticks(xs, [str(x) for x in xs_raw], rotation=30 if max(len(str(x)) for x in xs_raw) > 6 else 0,
                      ha="right" if max(len(str(x)) for x in xs_raw) > 6 else "center")
    ax.set_xlabel(key)
    ax.set_ylabel(title)
    ax.legend(fontsize=8)
    _never_note(ax, [p[col]["worst"] for p in pts])
    return _save(fig, path, plt)


def _heat(path: Path, kx: str, ky: str, points: list[dict], col: str, title: str, plt) -> Path:
    import matplotlib
    import numpy as np
    from matplotlib.patches import Rectangle
    xs = sorted({p["values"][kx] for p in points}, key=_sort_key)
    ys = sorted({p["values"][ky] for p in points}, key=_sort_key)
    grid = np.full((len(ys), len(xs)), np.nan)
    never = np.zeros_like(grid, dtype=bool)
    for p in points:
        i, j = ys.index(p["values"][ky]), xs.index(p["values"][kx])
        m = p[col]["median"]
        if m is not None and m == math.inf:
            never[i, j] = True
        grid[i, j] = _finite(m)
    fig, ax = plt.subplots(figsize=(2.0 + 0.9 * max(len(xs), 4), 1.6 + 0.6 * max(len(ys), 3)))
    # grey: no number (never settled, or no run that succeeded)
    cmap = matplotlib.colormaps["viridis"].with_extremes(bad="lightgrey")
    im = ax.imshow(np.ma.masked_invalid(grid), origin="lower", aspect="auto", cmap=cmap)
    fig.colorbar(im, ax=ax, label="median over seeds")
    finite = grid[np.isfinite(grid)]
    for i in range(len(ys)):
        for j in range(len(xs)):
            text = "never" if never[i, j] else ("" if np.isnan(grid[i, j]) else f"{grid[i, j]:.3g}")
            ax.text(j, i, text, ha="center", va="center", fontsize=7,
                    color="white" if finite.size and grid[i, j] < finite.mean() else "black")
    for p in points:
        if p["violating"]:
            i, j = ys.index(p["values"][ky]), xs.index(p["values"][kx])
            # a frame, so the number inside stays readable
            ax.add_patch(Rectangle((j - 0.46, i - 0.46), 0.92, 0.92, fill=False, edgecolor="red", linewidth=2.5))
    ax.set_xticks(range(len(xs)), [f"{x:g}" if isinstance(x, float) else str(x) for x in xs])
    ax.set_yticks(range(len(ys)), [f"{y:g}" if isinstance(y, float) else str(y) for y in ys])
    ax.set_xlabel(kx)
    ax.set_ylabel(ky)
    ax.set_title(title + ("\nred frame: a seed violates a bound" if any(p["violating"] for p in points) else ""),
                 fontsize=9)
    return _save(fig, path, plt)


def _axes(keys: list[str], zipped: list[list[str]], points: list[dict]) -> tuple[list[str], list[dict]]:
    """The figures' axes: a key crossed with the others is an axis of its own; keys
    zipped together (`--zip`) are one axis, its values their values joined by "/" in
    the order of the points (the grid's)."""
    groups = [g for g in zipped if len(g) > 1 and all(k in keys for k in g)]
    grouped = {k for g in groups for k in g}
    axes: list[tuple[str, list[str]]] = []
    for k in keys:
        g = next((g for g in groups if g[0] == k), None)
        if g is not None:
            axes.append((" / ".join(g), g))
        elif k not in grouped:
            axes.append((k, [k]))
    out = []
    for p in points:
        values = {name: (p["values"][ks[0]] if len(ks) == 1 else "/".join(value_text(p["values"][k]) for k in ks))
                  for name, ks in axes}
        out.append(dict(p, values=values))
    return [name for name, _ in axes], out


def report(out) -> dict:
    """Read a sweep folder, write report.json, report.csv and the PNGs; return
    {"keys", "points", "files", "rows"}."""
    out = Path(out)
    manifest, rows = load(out)
    keys = list(manifest.get("keys", []))
    points = summarize(keys, rows)
    points.sort(key=lambda p: tuple(_sort_key(p["values"][k]) for k in keys))
    files = write_report(out, keys, points)
    axes, axis_points = _axes(keys, manifest.get("zip") or [], points)
    files += report_figures(out, axes, axis_points, rows)
    return {"keys": keys, "points": points, "files": [str(f) for f in files], "rows": len(rows),
            "scenario": manifest.get("name")}


def table_rows(keys: list[str], points: list[dict]) -> tuple[list[str], list[list]]:
    """The terminal table: headers and rows (cells as numbers; the CLI formats them)."""
    short = [k.rsplit(".", 1)[-1] for k in keys]
    headers = [s if short.count(s) == 1 else k for s, k in zip(short, keys)] + \
        ["runs", "fail", "updates w/m/b", "settle s w/m", "viol w", "final m w", "p99 ms w"]
    out = []
    for p in points:
        u, s = p["updates_max"], p["settling_time_s"]
        lat = p["latency_p99_s"]["worst"]
        out.append([value_text(p["values"][k]) for k in keys] + [
            len(p["seeds"]), p["failed"],
            "/".join(_int(u[x]) for x in ("worst", "median", "best")),
            "/".join(_sec(s[x]) for x in ("worst", "median")),
            _int(p["violations"]["worst"]),
            p["final_error_m"]["worst"],
            None if lat is None else round(1000 * lat, 3)])
    return headers, out


def _int(v) -> str:
    return "-" if v is None else f"{v:.0f}" if float(v).is_integer() else f"{v:.1f}"


def _sec(v) -> str:
    return "-" if v is None else "never" if v == math.inf else f"{v:.2f}"


def value_text(v) -> str:
    """A swept value as the table shows it (2.0 -> 2, 0.7 -> 0.7)."""
    return f"{v:g}" if isinstance(v, float) else str(v)
