"""The library's flat API; the CLI is a thin shell over these functions."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import time
from pathlib import Path

from fmu_setm.can_bus.log import log_epoch_problem
from fmu_setm.can_bus.timing import classic_bitrate_problem

from . import signals
from .errors import InputError
from .fmi.build import ensure_plant_fmu, require_plant_fmu
from .results.baseline import CANDIDATE_PERIODS_S, BaselineSearch, baseline_search, candidate
from .faults import FaultPlan
from .results.compare import Comparison, comparison, headline
from .results.security import SECURITY_MODES, security_row
from .results.summary import summarize
from .results.trace import write_trace
from .scenario import Scenario, load_scenario, with_trigger_mode
from .nodes.security import protection_of, refuse_derived_keys_on
from .sim.buses import bus_key, bus_settings, check_opens, parse_bus
from .sim.run import log_epoch_of, run_scenario

SUMMARY = "summary.json"

# every step of a run is recorded in memory (plant outputs and ECU signals, about 150
# bytes per vehicle and step): a bound keeps a typo (duration_s = 1e300, step_s = 1e-9)
# from filling the memory or running for ever. The paper is 2e5 vehicle-steps,
# platoon64 for 50 s 3.2e6.
MAX_VEHICLE_STEPS = 10_000_000
# every ECU evaluates its whole RBF network at every step (the paper: 7 x 5 nodes)
MAX_RBF_NODES = 10_000
# a scenario's name names its output folder (results/<name>) and its files (<name>.ssp)
_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+-]{0,99}")


def scenario_with(spec, bitrate_bps: int | None = None) -> Scenario:
    """The scenario of a name, a TOML path or a Scenario; a Scenario edited in code is
    checked by the same rules as a file, before anything runs."""
    if isinstance(spec, Scenario):
        spec.validate()
        sc = spec
    else:
        sc = load_scenario(spec)
    check_runnable(sc)
    if bitrate_bps is not None:
        problem = classic_bitrate_problem(bitrate_bps)
        if problem:
            raise InputError("bitrate_bps", problem)
        sc = dataclasses.replace(sc, bus=dataclasses.replace(sc.bus, bitrate_bps=int(bitrate_bps)))
    return sc


def check_runnable(sc: Scenario) -> None:
    """What a valid scenario must also be to run here: a name that is a plain file name
    (it names the output folder and files, and must never lead out of them), a size that
    fits the memory (MAX_VEHICLE_STEPS), at least one edge (the spacing bounds and the
    formation error are measured on edges: a lone vehicle is refused, not run into an
    empty metric) and an RBF network of at most MAX_RBF_NODES nodes."""
    check_name(sc.name)
    steps = sc.duration_s / sc.step_s
    vehicle_steps = steps * max(len(sc.vehicles), 1)
    if not vehicle_steps <= MAX_VEHICLE_STEPS:
        raise InputError("duration_s", f"{sc.duration_s:g} s at step_s {sc.step_s:g} s is {steps:.3g} steps x "
                                       f"{len(sc.vehicles)} vehicles; at most {MAX_VEHICLE_STEPS:.0e} vehicle-steps "
                                       "(every step is kept in memory): shorten the run or lengthen the step")
    edges = sc.formation.validate([(v.offset_m[0], v.offset_m[1]) for v in sc.vehicles])
    if not edges:
        # the spacing bounds and the formation error are measured on the edges
        raise InputError("formation.edges", f"no two of the {len(sc.vehicles)} vehicles talk to each other; a "
                                            "run needs at least two vehicles and one edge between them")
    rbf = sc.controller.rbf
    if rbf.nodes_x * rbf.nodes_y > MAX_RBF_NODES:
        raise InputError("controller.rbf.nodes_x", f"nodes_x x nodes_y = {rbf.nodes_x * rbf.nodes_y} nodes; at most "
                                                   f"{MAX_RBF_NODES} (every ECU evaluates them all at every step)")


def check_name(name: str, key: str = "name") -> None:
    """A scenario (or case) name must be one plain path component: letters, digits and
    `_ . + -`, not starting with a dot or dash, at most 100 characters."""
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise InputError(key, f"{name!r} is not a plain name (letters, digits, _ . + -, not starting with "
                              ". or -, at most 100 characters): it names the output folder and files, and "
                              "must not lead out of them")


@dataclasses.dataclass(frozen=True)
class Preflight:
    """What preflight() found: the run's bus, its protection and its fault plan."""
    bus_spec: tuple[str, str] | None
    bus: dict                     # open_bus's keyword arguments
    protection: object            # can_bus.protection.Protection
    plan: FaultPlan


def preflight(sc: Scenario, bus: str | None = None, log_epoch_s: float | None = None) -> Preflight:
    """Every check of a run beyond the scenario's own rules (scenario_with), in the order
    run() makes them, before it writes anything: the bus spec, keys derived from the
    seed refused on a real bus, the log epoch on that bus, the protection (SecOC: the key
    file read and checked), the fault campaign resolved against the DBC, and whether a
    bus other than an in-process one opens. `fmu-setm scenario check` makes the same."""
    bus_spec = parse_bus(bus)
    key = bus_key(sc, bus_spec)
    bus_cfg = bus_settings(sc, bus_spec, key)
    refuse_derived_keys_on(sc, bus_cfg["interface"])
    log_epoch_of(bus_cfg, log_epoch_s)
    protection = protection_of(sc)
    plan = FaultPlan.from_scenario(sc)
    check_opens(bus_cfg, key)
    return Preflight(bus_spec, bus_cfg, protection, plan)


def check(scenario="paper", *, bus: str | None = None, bitrate_bps: int | None = None) -> Scenario:
    """Every check run() makes of this scenario (and bus), without running it: the
    scenario's rules, what it must be to run here (check_runnable), then preflight().
    Returns the scenario; InputError names the first problem."""
    sc = scenario_with(scenario, bitrate_bps)
    preflight(sc, bus)
    return sc


def default_out_dir(sc: Scenario) -> Path:
    check_name(sc.name)
    return Path("results") / sc.name


def run(scenario="paper", out_dir=None, *, bus: str | None = None, trace_every_s: float | None = None,
        figures: bool = True, fmu_dir=None, progress=None, bitrate_bps: int | None = None,
        realtime: float | None = None, log_epoch_s: float | str | None = None,
        figures_progress=None, on_summary=None) -> dict:
    """Run a scenario end to end; write summary.json, bus.log, trace.csv and the figures
    into out_dir (default results/<scenario>); return the summary. bitrate_bps overrides
    the scenario's [bus].bitrate_bps (the simulated bus). log_epoch_s: on a simulated
    bus, bus.log is stamped with simulation time plus this many seconds (None: the fixed
    can_bus.log.DEFAULT_LOG_EPOCH_S, 1e9 s, so runs compare bit for bit; "now": the wall
    clock at the start, to the microsecond; a number: >= 0, finite; a number's text,
    as the command line gives it, works too); summary["bus"]["log_epoch_s"] records it.
    progress(done, total) follows the simulation steps, figures_progress(done, total)
    the figures (called after each one). on_summary(summary): called once the summary is
    known, while the figures are drawn in other processes (summary["figures_in_background"]:
    how many; 0 when they are drawn after it, in this one); summary.json is written after
    the figures, with their list."""
    epoch_s = _log_epoch_s(log_epoch_s)
    sc = scenario_with(scenario, bitrate_bps)
    out = Path(out_dir) if out_dir is not None else default_out_dir(sc)
    every_s = sc.trace_every_s if trace_every_s is None else trace_every_s
    if not (every_s > 0 and math.isfinite(every_s)):
        raise InputError("trace_every_s", f"must be > 0 s and finite (got {every_s})")
    check_realtime(realtime)
    # a sample period longer than the run samples t = 0 and nothing else
    every = max(min(int(round(every_s / sc.step_s)), sc.n_steps + 1), 1)
    # every input checked before the output folder is touched (a previous result stays)
    pre = preflight(sc, bus, epoch_s)
    require_plant_fmu(Path(fmu_dir) if fmu_dir else out / "fmus")   # a compiler, if it must be built
    _prepare(out)
    fmu_dir = _plant_fmu_dir(fmu_dir, out)
    result = run_scenario(sc, out, fmu_dir=fmu_dir, bus_spec=pre.bus_spec, progress=progress, realtime=realtime,
                          log_epoch_s=epoch_s, protection=pre.protection, plan=pre.plan)
    job = None
    try:
        summary = summarize(result)
        summary["realtime_speed"] = realtime
        summary["trace"] = {"file": "trace.csv", "every_s": every * sc.step_s,
                            "rows": write_trace(result, out / "trace.csv", every)}
        if figures:
            # the figures are drawn by other processes while the summary is shown (None:
            # one core, drawn after it, in this one). Started after the summary is made,
            # and matplotlib imported in the workers only: the table comes as soon as
            # without figures
            from .results.figure_job import start_figures
            job = start_figures(result, out)
        summary["figures_in_background"] = job.workers if job is not None else 0
        if on_summary is not None:
            on_summary(summary)
        if job is not None:
            summary["figures"] = job.wait(progress=figures_progress)
        elif figures:
            from .results.plots import write_figures
            summary["figures"] = write_figures(result, out, progress=figures_progress)
        else:
            summary["figures"] = []
    finally:
        if job is not None:
            job.close()
    del summary["figures_in_background"]
    _write_summary(out, summary)
    return summary


# the wall-clock pacing's speed factor: 1e-6 paces a 1 ms step to 1000 s of wall time
REALTIME_RANGE = (1e-6, 1e6)


def check_realtime(speed: float | None, key: str = "realtime speed") -> None:
    """A speed factor for the wall-clock pacing (None: not paced)."""
    if speed is None:
        return
    lo, hi = REALTIME_RANGE
    if not (isinstance(speed, (int, float)) and lo <= speed <= hi):
        raise InputError(key, f"must be a speed factor in {lo:g}..{hi:g} x real time (got {speed})")


def _plant_fmu_dir(fmu_dir, out: Path) -> Path:
    """The folder of the plant FMU, built there first if missing. A signal is only noted
    while it builds (fmu_setm.signals): a build cut short would leave a broken FMU that
    every later run in that folder would load."""
    folder = Path(fmu_dir) if fmu_dir else out / "fmus"
    with signals.deferred():
        ensure_plant_fmu(folder)
    signals.check()
    return folder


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

# rule -> the [trigger] it runs: mode, plus "use": fixed_delta taken from that key, and
# "period_from": period_s taken from that key (periodic-baseline: the periodic rule at the
# scenario's baseline_period_s, the cheapest periodic controller that runs on its bus)
COMPARE_MODES = {
    "periodic": dict(mode="periodic"),
    "periodic-baseline": dict(mode="periodic", period_from="baseline_period_s"),
    "fixed-delta1": dict(mode="fixed", use="delta1"),
    "fixed-delta2": dict(mode="fixed", use="delta2"),
    "switched": dict(mode="switched"),
    "mixed": dict(mode="mixed"),
    "dynamic": dict(mode="dynamic"),
}


def compare_variant(sc: Scenario, rule: str) -> Scenario:
    """The scenario under one rule of COMPARE_MODES."""
    spec = dict(COMPARE_MODES[rule])
    use = spec.pop("use", None)
    if use:
        spec["fixed_delta"] = getattr(sc.trigger, use)
    period_from = spec.pop("period_from", None)
    if period_from:
        spec["period_s"] = getattr(sc.trigger, period_from)
    return with_trigger_mode(sc, spec.pop("mode"), **spec)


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
        variant = compare_variant(sc, m)
        progress = progress_factory(m) if progress_factory else None
        s = run(variant, out / m, figures=False, fmu_dir=fmu_dir, progress=progress)
        rows[m] = headline(s)
    result = comparison(sc.name, rows)
    _write_json(out / "compare.json", result)
    return result


def compare_security(scenario="fault-forge-cmd", out_dir=None, *, modes=SECURITY_MODES, fmu_dir=None,
                     progress_factory=None) -> dict:
    """Run one fault campaign (its [[faults]]) under each security mode (none, e2e,
    secoc); one row per mode (results.security.security_row): what got through, what
    was rejected and detected, the safe states, the violations, the bus load."""
    sc = scenario_with(scenario)
    out = Path(out_dir) if out_dir is not None else default_out_dir(sc) / "security"
    names = list(modes)
    for m in names:
        if m not in SECURITY_MODES:
            raise InputError("modes", f"unknown security mode {m!r}; use some of {', '.join(SECURITY_MODES)}")
    if not names:
        raise InputError("modes", f"name at least one of {', '.join(SECURITY_MODES)}")
    _prepare(out)
    fmu_dir = Path(fmu_dir) if fmu_dir else out / "fmus"
    rows = {}
    for m in names:
        # secoc for a campaign without a key file: keys derived from its seed (the row's
        # summary says so), as the built-in *-secoc campaigns ask for
        sec = dataclasses.replace(sc.security, mode=m,
                                  derived_keys=m == "secoc" and not str(sc.security.key_file))
        variant = dataclasses.replace(sc, security=sec)
        progress = progress_factory(m) if progress_factory else None
        rows[m] = security_row(m, run(variant, out / m, figures=False, fmu_dir=fmu_dir, progress=progress))
    result = {"scenario": sc.name, "faults": FaultPlan.from_scenario(sc).describe(), "modes": rows}
    _write_json(out / "security.json", result)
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
        fmu_dir=None, command_timeout_s: float | None = None, start_delay_s: float = 0.2,
        start_timeout_s: float = 300.0, drop=(), log=None, ecu_reports=None, report_wait_s: float = 30.0) -> dict:
    """The plant side of a split run (see fmu_setm.sim.rig); writes summary.json and bus.log
    like run() and returns the summary. ecu_reports: a folder the ECUs write their
    reports to (ecu(..., report=FOLDER/ecu_N.json)): after the run the rig waits up to
    report_wait_s for them and their alarms, degraded neighbours and counts join the
    summary; without it the summary has the ECUs' alarms as their alarm frames said."""
    from .sim.rig import reports_from_folder, run_rig
    sc = scenario_with(scenario)
    check_realtime(speed)
    out = Path(out_dir) if out_dir is not None else default_out_dir(sc) / "rig"
    bus_cfg, sensor_cfg = _split_buses(sc, bus, sensor_bus)
    refuse_derived_keys_on(sc, bus_cfg["interface"])
    check_opens(bus_cfg, "bus")
    if sensor_cfg is not bus_cfg:
        check_opens(sensor_cfg, "sensor_bus")
    if ecu_reports is not None and not Path(ecu_reports).is_dir():
        raise InputError("ecu_reports", f"no folder {ecu_reports}; create it and have every ECU "
                                         f"write its report to {Path(ecu_reports) / 'ecu_N.json'}")
    if not (math.isfinite(report_wait_s) and report_wait_s >= 0):
        raise InputError("report_wait_s", f"must be a finite number of seconds >= 0 (got {report_wait_s})")
    _prepare(out)
    kw = {"log": log} if log is not None else {}
    if ecu_reports is not None:
        kw["ecu_reports"] = reports_from_folder(Path(ecu_reports), len(sc.vehicles), wait_s=report_wait_s,
                                                **({"log": log} if log is not None else {}))
    result = run_rig(sc, out, bus=bus_cfg, sensor_bus=sensor_cfg, speed=speed,
                     fmu_dir=_plant_fmu_dir(fmu_dir, out),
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
    refuse_derived_keys_on(sc, bus_cfg["interface"])
    kw = {"log": log} if log is not None else {}
    result = run_ecu(sc, vehicle, bus=bus_cfg, sensor_bus=sensor_cfg, stop=stop, **kw)
    if report is not None:
        _write_json(Path(report), result)
    return result
