"""The library's flat API; the CLI is a thin shell over these functions."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from pathlib import Path

from can_bus.log import log_epoch_problem
from can_bus.timing import classic_bitrate_problem

from .errors import InputError
from .results.baseline import CANDIDATE_PERIODS_S, BaselineSearch, baseline_search, candidate
from .results.compare import Comparison, comparison, headline
from .results.summary import summarize
from .results.trace import write_trace
from .scenario import Scenario, load_scenario
from .sim.buses import bus_settings, parse_bus
from .sim.run import run_scenario

SUMMARY = "summary.json"


def scenario_with(spec, bitrate_bps: int | None = None) -> Scenario:
    """The scenario of a name, a TOML path or a Scenario; a Scenario edited in code is
    checked by the same rules as a file, before anything runs."""
    if isinstance(spec, Scenario):
        spec.validate()
        sc = spec
    else:
        sc = load_scenario(spec)
    if bitrate_bps is not None:
        problem = classic_bitrate_problem(bitrate_bps)
        if problem:
            raise InputError("bitrate_bps", problem)
        sc = dataclasses.replace(sc, bus=dataclasses.replace(sc.bus, bitrate_bps=int(bitrate_bps)))
    return sc


def default_out_dir(sc: Scenario) -> Path:
    return Path("results") / sc.name


def run(scenario="paper", out_dir=None, *, bus: str | None = None, trace_every_s: float | None = None,
        figures: bool = True, fmu_dir=None, progress=None, bitrate_bps: int | None = None,
        realtime: float | None = None, log_epoch_s: float | str | None = None,
        figures_progress=None) -> dict:
    """Run a scenario end to end; write summary.json, bus.log, trace.csv and the figures
    into out_dir (default results/<scenario>); return the summary. bitrate_bps overrides
    the scenario's [bus].bitrate_bps (the simulated bus). log_epoch_s: on a simulated
    bus, bus.log is stamped with simulation time plus this many seconds (None: the fixed
    can_bus.log.DEFAULT_LOG_EPOCH_S, 1e9 s, so runs compare bit for bit; "now": the wall
    clock at the start, to the microsecond; a number: >= 0, finite; a number's text,
    as the command line gives it, works too); summary["bus"]["log_epoch_s"] records it.
    progress(done, total) follows the simulation steps, figures_progress(done, total)
    the figures (called after each one)."""
    epoch_s = _log_epoch_s(log_epoch_s)
    sc = scenario_with(scenario, bitrate_bps)
    out = Path(out_dir) if out_dir is not None else default_out_dir(sc)
    every_s = sc.trace_every_s if trace_every_s is None else trace_every_s
    if not every_s > 0:
        raise InputError("trace_every_s", f"must be > 0 s (got {every_s})")
    every = max(int(round(every_s / sc.step_s)), 1)
    bus_spec = parse_bus(bus)
    _prepare(out)
    result = run_scenario(sc, out, fmu_dir=Path(fmu_dir) if fmu_dir else None, bus_spec=bus_spec,
                          progress=progress, realtime=realtime, log_epoch_s=epoch_s)
    summary = summarize(result)
    summary["realtime_speed"] = realtime
    summary["trace"] = {"file": "trace.csv", "every_s": every * sc.step_s,
                        "rows": write_trace(result, out / "trace.csv", every)}
    if figures:
        from .results.plots import write_figures  # matplotlib only when there is something to draw
        summary["figures"] = write_figures(result, out, progress=figures_progress)
    else:
        summary["figures"] = []
    _write_summary(out, summary)
    return summary


def _log_epoch_s(value) -> float | None:
    """run()'s log_epoch_s as seconds (None stays None: the default epoch)."""
    if value is None:
        return None
    if isinstance(value, str):
        text = value.strip()
        if text.lower() == "now":
            return round(time.time(), 6)
        try:
            value = float(text)
        except ValueError:
            raise InputError("log_epoch_s", f"must be a number of seconds >= 0 or 'now', got {value!r}") from None
    problem = log_epoch_problem(value)
    if problem:
        raise InputError("log_epoch_s", problem)
    return round(float(value), 6)


def _prepare(out: Path) -> None:
    """A summary.json present means a complete result: remove an old one before
    anything of the new run is written."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError("out_dir", f"cannot create {out} ({exc.strerror}); choose a writable folder") from None
    if not os.access(out, os.W_OK):
        raise InputError("out_dir", f"{out} is not writable; choose a writable folder")
    (out / SUMMARY).unlink(missing_ok=True)


def _write_summary(out: Path, summary: dict) -> None:
    tmp = out / (SUMMARY + ".part")
    tmp.write_text(json.dumps(_jsonable(summary), indent=2) + "\n")
    tmp.replace(out / SUMMARY)


def _jsonable(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    return obj


# ---- compare --------------------------------------------------------------------------

COMPARE_MODES = {
    "periodic": dict(mode="periodic"),
    "fixed-delta1": dict(mode="fixed", use="delta1"),
    "fixed-delta2": dict(mode="fixed", use="delta2"),
    "switched": dict(mode="switched"),
    "mixed": dict(mode="mixed"),
}


def compare(scenario="paper", out_dir=None, *, modes=None, fmu_dir=None, progress_factory=None,
            bitrate_bps: int | None = None) -> Comparison:
    """Run the same scenario under each triggering rule; one summary per rule plus the
    paper's claim checked on the numbers."""
    sc = scenario_with(scenario, bitrate_bps)
    out = Path(out_dir) if out_dir is not None else default_out_dir(sc) / "compare"
    names = list(modes or COMPARE_MODES)
    for m in names:
        if m not in COMPARE_MODES:
            raise InputError("modes", f"unknown rule {m!r}; use some of {', '.join(COMPARE_MODES)}")
    _prepare(out)
    fmu_dir = Path(fmu_dir) if fmu_dir else out / "fmus"
    rows = {}
    for m in names:
        spec = dict(COMPARE_MODES[m])
        use = spec.pop("use", None)
        if use:
            spec["fixed_delta"] = getattr(sc.trigger, use)
        variant = dataclasses.replace(sc, trigger=dataclasses.replace(sc.trigger, **spec))
        progress = progress_factory(m) if progress_factory else None
        s = run(variant, out / m, figures=False, fmu_dir=fmu_dir, progress=progress)
        rows[m] = headline(s)
    result = comparison(sc.name, rows)
    _write_json(out / "compare.json", result)
    return result


def find_baseline(scenario="paper", out_dir=None, *, periods=CANDIDATE_PERIODS_S, fmu_dir=None,
                  progress_factory=None, bitrate_bps: int | None = None) -> BaselineSearch:
    """The cheapest periodic baseline on the scenario's bus: the periodic rule
    ([trigger] mode = "periodic") at each period of `periods` [s]; the longest one whose
    run settles, breaks no bound and offers the bus at most 100 % is baseline_period_s
    (None if none does). Writes baseline.json and a folder per period into out_dir
    (default results/<scenario>/baseline); progress_factory(period_s) gives each run's
    progress callable."""
    sc = scenario_with(scenario, bitrate_bps)
    out = Path(out_dir) if out_dir is not None else default_out_dir(sc) / "baseline"
    periods = sorted({float(p) for p in periods})
    if not periods or not all(math.isfinite(p) and p > 0 for p in periods):
        raise InputError("periods", f"need periods > 0 s (got {periods})")
    _prepare(out)
    fmu_dir = Path(fmu_dir) if fmu_dir else out / "fmus"
    rows = []
    for p in periods:
        variant = dataclasses.replace(sc, trigger=dataclasses.replace(sc.trigger, mode="periodic", period_s=p))
        progress = progress_factory(p) if progress_factory else None
        s = run(variant, out / f"periodic-{1000 * p:g}ms", figures=False, fmu_dir=fmu_dir, progress=progress)
        h = headline(s)
        rows.append(candidate(p, h))
    result = baseline_search(sc.name, sc.duration_s, h["bitrate_bps"], rows)
    _write_json(out / "baseline.json", result)
    return result


def _write_json(path: Path, data) -> None:
    tmp = path.with_suffix(path.suffix + ".part")
    tmp.write_text(json.dumps(_jsonable(data), indent=2) + "\n")
    tmp.replace(path)


# ---- the HIL-style split ------------------------------------------------------------------

def _split_buses(sc: Scenario, bus: str, sensor_bus: str | None) -> tuple[dict, dict]:
    """The formation bus and the rig's sensor bus (the formation bus when none is given)."""
    bus_cfg = bus_settings(sc, parse_bus(bus))
    if not sensor_bus:
        return bus_cfg, bus_cfg
    return bus_cfg, bus_settings(sc, parse_bus(sensor_bus, "sensor_bus"), "sensor_bus")


def rig(scenario="paper", out_dir=None, *, bus: str, sensor_bus: str | None = None, speed: float = 1.0,
        fmu_dir=None, command_timeout_s: float = 1.0, start_delay_s: float = 0.2,
        start_timeout_s: float = 300.0, drop=(), log=None) -> dict:
    """The plant side of a split run (see fmu_setm.sim.rig); writes summary.json and bus.log
    like run() and returns the summary."""
    from .sim.rig import run_rig
    sc = scenario_with(scenario)
    out = Path(out_dir) if out_dir is not None else default_out_dir(sc) / "rig"
    bus_cfg, sensor_cfg = _split_buses(sc, bus, sensor_bus)
    _prepare(out)
    kw = {"log": log} if log is not None else {}
    result = run_rig(sc, out, bus=bus_cfg, sensor_bus=sensor_cfg, speed=speed,
                     fmu_dir=Path(fmu_dir) if fmu_dir else None,
                     command_timeout_s=command_timeout_s, start_delay_s=start_delay_s,
                     start_timeout_s=start_timeout_s, drop=tuple(drop), **kw)
    summary = summarize(result)
    summary["realtime_speed"] = speed
    summary["split"] = {"sensor_bus": f"{sensor_cfg['interface']}:{sensor_cfg['channel']}"}
    _write_summary(out, summary)
    return summary


def ecu(scenario="paper", vehicle: int = 1, *, bus: str, sensor_bus: str | None = None, report=None,
        log=None, stop=None) -> dict:
    """One vehicle's ECU of a split run, until the rig ends the run."""
    from .sim.ecu_process import run_ecu
    sc = scenario_with(scenario)
    bus_cfg, sensor_cfg = _split_buses(sc, bus, sensor_bus)
    kw = {"log": log} if log is not None else {}
    result = run_ecu(sc, vehicle, bus=bus_cfg, sensor_bus=sensor_cfg, stop=stop, **kw)
    if report is not None:
        _write_json(Path(report), result)
    return result
