"""`fmu-setm compare --pareto`: what each rule's threshold buys, as a curve of frames
against error.

Each rule of RULE_THRESHOLDS runs at each of its thresholds (and every seed) as one
sweep on Dask, through the same grid, runner and store as `fmu-setm sweep` (one row per
run in runs.parquet / runs.csv, resumable, Ctrl-C keeps the rows back). Per rule and
threshold, over the seeds that ran: the mean of the frames the vehicles' own ECUs sent
(commands and states, all vehicles: summary.json's vehicles[i].frames_sent summed) and the
mean RMS formation error after settling (formation.rms_error_after_settling_m, over the
seeds that settled). pareto.csv has one line per (rule, threshold); pareto.png draws one
curve per rule, each point labelled with its threshold.

The grid's keys are `rule` and `threshold` (the value of the rule's key, RULE_THRESHOLDS);
every point is validated as a scenario before anything runs, so a threshold out of the
scenario's range ends with one line (InputError) and no folder.
"""

from __future__ import annotations

import csv
import math
from dataclasses import replace
from pathlib import Path

from ..errors import InputError
from .grid import Axis, Grid, build_grid, parse_values

# rule -> (the [trigger] key its threshold is, the thresholds run by default)
RULE_THRESHOLDS: dict[str, tuple[str, tuple[float, ...]]] = {
    "dynamic": ("trigger.accel_tol_mps2", (0.05, 0.1, 0.15, 0.2, 0.3)),
    "switched": ("trigger.delta2", (0.1, 0.3, 0.5, 0.7, 0.9)),
    "mixed": ("trigger.mu", (0.005, 0.01, 0.02, 0.03, 0.05)),
    "fixed": ("trigger.fixed_delta", (0.01, 0.05, 0.1, 0.3, 0.5)),
    "periodic": ("trigger.period_s", (0.05, 0.1, 0.2, 0.3, 0.5)),
}
KEYS = ["rule", "threshold"]
PARETO_CSV = "pareto.csv"
PARETO_PNG = "pareto.png"
CSV_COLUMNS = ("rule", "threshold_key", "threshold", "runs", "failed", "settled", "frames_sent",
               "rms_error_after_settling_m", "updates", "heartbeats", "bits_on_wire", "violations")


def check_rules(rules) -> list[str]:
    """The rules asked for, each once, all known; None: every rule."""
    if rules is None:
        return list(RULE_THRESHOLDS)
    names = [str(r).strip() for r in rules]
    if not names or any(not n for n in names):
        raise InputError("modes", f"name rules, comma-separated, of {', '.join(RULE_THRESHOLDS)}")
    for n in names:
        if n not in RULE_THRESHOLDS:
            raise InputError("modes", f"unknown rule {n!r} for --pareto; use some of {', '.join(RULE_THRESHOLDS)}")
    if len(set(names)) != len(names):
        raise InputError("modes", f"names a rule twice ({', '.join(names)})")
    return names


def parse_thresholds(words) -> dict[str, tuple[float, ...]]:
    """`RULE=V1,V2,...` or `RULE=START:STOP:STEP` (STOP included), each rule once: rule ->
    its thresholds (numbers, finite)."""
    out: dict[str, tuple[float, ...]] = {}
    for word in words or ():
        rule, eq, text = str(word).partition("=")
        rule = rule.strip()
        if not eq or not rule:
            raise InputError("thresholds", f"write RULE=V1,V2,... (got {word!r})")
        if rule not in RULE_THRESHOLDS:
            raise InputError("thresholds", f"unknown rule {rule!r}; use one of {', '.join(RULE_THRESHOLDS)}")
        if rule in out:
            raise InputError("thresholds", f"{rule} given twice; list all its thresholds in one RULE=V1,V2,...")
        key = RULE_THRESHOLDS[rule][0]
        try:
            values = parse_values(key, text)
        except InputError as exc:
            raise InputError("thresholds", f"{rule}: {exc.rule}") from None
        for v in values:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise InputError("thresholds", f"{rule}: thresholds are finite numbers ({key}; got {v!r})")
        out[rule] = tuple(float(v) for v in values)
    return out


def pareto_grid(scenario: str, rules=None, thresholds: dict | None = None, *, seeds=None,
                duration_s: float | None = None, bitrate_bps: int | None = None) -> Grid:
    """Every (rule, threshold, seed) as one grid, each point validated as a scenario:
    [trigger] mode = the rule and its key (RULE_THRESHOLDS) = the threshold. thresholds:
    rule -> values, for some of the rules (the others run their defaults); a rule of it
    that is not among `rules` is refused."""
    names = check_rules(rules)
    thresholds = dict(thresholds or {})
    extra = [r for r in thresholds if r not in names]
    if extra:
        raise InputError("thresholds", f"{', '.join(extra)} is not among the rules run ({', '.join(names)})")
    points = []
    grid = None
    for rule in names:
        key, default = RULE_THRESHOLDS[rule]
        values = thresholds.get(rule, default)
        if not values:
            raise InputError("thresholds", f"{rule}: no threshold")
        axes = [Axis("trigger.mode", (rule,)), Axis(key, tuple(values))]
        if bitrate_bps is not None:
            axes.append(Axis("bus.bitrate_bps", (int(bitrate_bps),)))
        g = build_grid(scenario, axes, seeds=seeds, duration_s=duration_s)
        grid = g if grid is None else grid
        for p in g.points:
            points.append(replace(p, index=len(points), values={"rule": rule, "threshold": p.values[key]}))
    ids = [p.point_id for p in points]
    if len(set(ids)) != len(ids):   # a guard: rules differ in mode, so points never coincide
        raise InputError("thresholds", "two points are the same scenario")
    return Grid(scenario=grid.scenario, name=grid.name, keys=list(KEYS), points=points, seeds=grid.seeds,
                duration_s=duration_s, zipped=[])


def _mean(values) -> float | None:
    vals = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return sum(vals) / len(vals) if vals else None


def pareto_points(grid: Grid, rows) -> list[dict]:
    """One entry per (rule, threshold) of the grid, in its order, from the rows of its
    points: runs and failed (seeds), settled (runs that settled), and the means over the
    runs (the RMS error over those that settled) of frames_sent, updates, heartbeats,
    bits_on_wire; violations: the most of any run."""
    by_id = {r["point_id"]: r for r in rows}
    groups: dict[tuple, list] = {}
    for p in grid.points:
        groups.setdefault((p.values["rule"], p.values["threshold"]), []).append(by_id.get(p.point_id))
    out = []
    for (rule, threshold), rs in groups.items():
        ok = [r for r in rs if r is not None and r.get("status") == "ok"]
        rms = [r.get("rms_error_after_settling_m") for r in ok]
        out.append({
            "rule": rule, "threshold_key": RULE_THRESHOLDS[rule][0], "threshold": threshold,
            "runs": len(ok), "failed": sum(1 for r in rs if r is not None and r.get("status") != "ok"),
            "settled": sum(1 for v in rms if v is not None),
            "frames_sent": _mean(r.get("frames_sent") for r in ok),
            "rms_error_after_settling_m": _mean(rms),
            "updates": _mean(r.get("updates") for r in ok),
            "heartbeats": _mean(r.get("heartbeats") for r in ok),
            "bits_on_wire": _mean(r.get("bits_on_wire") for r in ok),
            "violations": max((int(r.get("violations") or 0) for r in ok), default=None),
        })
    return out


def write_csv(path: Path, points: list[dict]) -> Path:
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(CSV_COLUMNS)
        for p in points:
            w.writerow(["" if p[c] is None else p[c] for c in CSV_COLUMNS])
    return path


def _label(v: float) -> str:
    return f"{v:g}"


def write_figure(path: Path, points: list[dict], title: str) -> Path:
    """pareto.png: RMS error after settling against frames sent, one curve per rule, each
    point labelled with its threshold; points that never settled are listed, not drawn."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5))
    rules = list(dict.fromkeys(p["rule"] for p in points))
    xs_all = []
    never = False
    top = ax.get_xaxis_transform()   # x in frames, y in the axes' height
    for n, rule in enumerate(rules):
        mine = sorted((p for p in points if p["rule"] == rule), key=lambda p: p["threshold"])
        key = RULE_THRESHOLDS[rule][0].split(".", 1)[1]
        drawn = [p for p in mine if p["frames_sent"] is not None and p["rms_error_after_settling_m"] is not None]
        if drawn:
            xs = [p["frames_sent"] for p in drawn]
            ys = [p["rms_error_after_settling_m"] for p in drawn]
            ax.plot(xs, ys, "o-", color=f"C{n}", label=f"{rule} ({key})")
            for p, x, y in zip(drawn, xs, ys):
                ax.annotate(_label(p["threshold"]), (x, y), textcoords="offset points", xytext=(4, 4),
                            fontsize=8, color=f"C{n}")
            xs_all += xs
        # ran but never settled: no error to draw; an x at the top, at its frames
        unsettled = [p for p in mine if p["frames_sent"] is not None and p["rms_error_after_settling_m"] is None]
        if unsettled:
            never = True
            xs = [p["frames_sent"] for p in unsettled]
            ax.plot(xs, [0.95] * len(xs), "x", color=f"C{n}", ms=8, mew=2, transform=top,
                    label=None if drawn else f"{rule} ({key})")
            for p, x in zip(unsettled, xs):
                ax.annotate(_label(p["threshold"]), (x, 0.95), xycoords=top, textcoords="offset points",
                            xytext=(4, -10), fontsize=8, color=f"C{n}")
            xs_all += xs
    if xs_all and min(xs_all) > 0 and max(xs_all) / min(xs_all) > 20:
        ax.set_xscale("log")
    if xs_all and not any(p["rms_error_after_settling_m"] is not None for p in points):
        ax.set_yticks([])
    ax.set_xlabel("frames sent, commands + states, all vehicles")
    ax.set_ylabel("RMS formation error after settling [m]")
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    if xs_all:
        ax.legend(fontsize=8, loc="center right")
    if never:
        ax.text(0.01, 0.99, "x at the top: never settled (no error after settling)", ha="left", va="top",
                transform=ax.transAxes, fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def pareto(grid: Grid, out_dir, **sweep_kw) -> dict:
    """Run the grid (fmu_setm.sweep.runner.sweep, with sweep_kw: workers, scheduler,
    progress, on_start, quiet, client) into out_dir, then write pareto.csv and pareto.png
    there. Returns scenario, duration_s, seeds, points (pareto_points), files and sweep
    (the SweepResult). A Ctrl-C raises the runner's SweepInterrupted, the rows back kept."""
    from .runner import sweep
    res = sweep(grid, out_dir, **sweep_kw)
    points = pareto_points(grid, res.rows)
    out = Path(res.out_dir)
    seeds = ", ".join(map(str, grid.seeds))
    span = f"{grid.duration_s:g} s" if grid.duration_s is not None else "the scenario's duration"
    title = f"{grid.name}: frames against error, {span}, seed{'s' * (len(grid.seeds) != 1)} {seeds}"
    files = [write_csv(out / PARETO_CSV, points), write_figure(out / PARETO_PNG, points, title)]
    return {"scenario": grid.name, "duration_s": grid.duration_s, "seeds": list(grid.seeds), "points": points,
            "files": [str(f) for f in files], "sweep": res}
