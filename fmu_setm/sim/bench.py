"""Wall time of a scenario against its floor: the same plant FMUs stepped through fmpy
with no controller and no bus, measured in the same process, the same run."""

from __future__ import annotations

import cProfile
import dataclasses
import math
import pstats
import tempfile
import time
from pathlib import Path

from contextlib import ExitStack

from ..errors import InputError
from ..fmi.build import ensure_plant_fmu
from ..scenario import Scenario
from ..scenario.load import scenario_data, scenario_of, scenario_text
from ..scenario.model import MAX_VEHICLES
from .run import run_scenario
from .stepper import open_plants, run_steps

# where a profiled function's file lives -> what the time is spent on
CATEGORIES = (
    ("fmu_setm_", "plant FMU (Python inside the FMU)"),
    ("fmpy", "fmpy (FMI calls)"),
    ("fmu_setm/control/law", "controller law"),
    ("fmu_setm/control/constraint_map", "controller law"),
    ("fmu_setm/control/rbf", "controller law"),
    ("fmu_setm/control/trigger", "trigger"),
    ("fmu_setm/nodes", "ECU, gateway, monitor (frames in/out)"),
    ("models/reference", "reference profile"),
    ("can_bus", "frame codec and E2E"),
    ("cantools", "frame codec and E2E"),
    ("bitstruct", "frame codec and E2E"),
    ("/can/", "python-can bus"),
    ("queue.py", "python-can bus"),
    ("copy.py", "python-can bus"),
    ("threading.py", "python-can bus"),
    ("fmu_setm/sim", "master loop"),
    ("fmu_setm/fmi/host", "master loop"),
    ("numpy", "master loop"),
)


def floor_run(sc, fmu_path: Path) -> float:
    """Seconds to step every plant instance through the scenario with a constant
    command, reading the same outputs the in-process run reads: the same stepper with no
    stage, recording nothing."""
    with ExitStack() as stack:
        plants = open_plants(stack, sc, fmu_path)
        for p in plants:
            p.set_command(280.0, 0.0)  # about the resistance at 12 m/s: speeds stay sane
        t0 = time.perf_counter()
        run_steps(plants, sc.n_steps, sc.step_s, record=False)
        return time.perf_counter() - t0


def full_run(sc: Scenario, fmu_dir: Path) -> float:
    with tempfile.TemporaryDirectory(prefix="fmu_setm_bench_") as tmp:
        t0 = time.perf_counter()
        run_scenario(sc, Path(tmp), fmu_dir=fmu_dir)
        return time.perf_counter() - t0


def best_of(sc: Scenario, fmu_dir: Path, fmu_path: Path, repeat: int) -> tuple[float, float]:
    """(full run, floor) wall seconds, each the best of `repeat`, alternating."""
    floors, fulls = [], []
    for _ in range(repeat):
        floors.append(floor_run(sc, fmu_path))
        fulls.append(full_run(sc, fmu_dir))
    return min(fulls), min(floors)


def profile_run(sc: Scenario, fmu_dir: Path, duration_s: float) -> tuple[dict, list]:
    short = dataclasses.replace(sc, duration_s=min(duration_s, sc.duration_s))
    prof = cProfile.Profile()
    with tempfile.TemporaryDirectory(prefix="fmu_setm_prof_") as tmp:
        prof.enable()
        run_scenario(short, Path(tmp), fmu_dir=fmu_dir)
        prof.disable()
    stats = pstats.Stats(prof)
    by_cat: dict[str, float] = {}
    rows = []
    total = 0.0
    for (fname, line, func), (cc, nc, tt, ct, callers) in stats.stats.items():
        total += tt
        cat = next((c for key, c in CATEGORIES if key in fname.replace("\\", "/")), "other")
        by_cat[cat] = by_cat.get(cat, 0.0) + tt
        rows.append((tt, f"{Path(fname).name}:{line}({func})", nc))
    rows.sort(reverse=True)
    shares = {k: 100.0 * v / total for k, v in sorted(by_cat.items(), key=lambda kv: -kv[1])}
    return shares, rows[:12]


def exported_runs(spec, sc: Scenario) -> dict[str, float]:
    """Seconds to run the exported system (fmu-setm export) over the scenario under
    each master at hand: this package's (Gauss-Seidel, nothing recorded), fmpy's SSP
    master and, when libcosimpy is installed, OSP libcosim."""
    import os

    from ..fmi.export import export
    from ..fmi.fmi2.master import simulate_system
    from ..fmi.ssp import fmpy_parameter_set

    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="fmu_setm_bench_export_") as tmp:
        tmp = Path(tmp)
        e = export(spec, tmp / "export", cross_check=False)
        t0 = time.perf_counter()
        simulate_system(e.ssp, stop_time_s=sc.duration_s, record=[],
                        parameters={"CAN.log_path": str(tmp / "cosim.log")})
        out["fmu-setm cosim"] = time.perf_counter() - t0
        cwd = os.getcwd()
        os.chdir(tmp)   # fmpy's SSP master and libcosim leave the bus log in the working directory
        try:
            from fmpy.ssp.simulation import simulate_ssp
            t0 = time.perf_counter()
            simulate_ssp(str(e.ssp), stop_time=sc.duration_s, step_size=sc.step_s,
                         parameter_set=fmpy_parameter_set(e.ssp))
            out["fmpy simulate_ssp"] = time.perf_counter() - t0
            try:
                from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
            except ImportError:
                return out
            log_output_level(CosimLogLevel.ERROR)
            from libcosimpy.CosimExecution import CosimExecution
            t0 = time.perf_counter()
            ex = CosimExecution.from_osp_config_file(str(e.osp))
            ex.step(sc.n_steps)
            out["libcosim"] = time.perf_counter() - t0
            del ex
        finally:
            os.chdir(cwd)
    return out


def lean_step(law, delta1: float, delta2: float, eps: float):
    """The least a vehicle's step can compute when its ECU does not fire, written as one
    function of plain floats: z1 with its neighbours and the spacing term, the virtual
    velocity clipped and kept inside the speed bounds, z2 through the speed map, the
    switched rule's test. Nothing else (no frames, no estimates, no adaptation, no
    headroom, no record), so its cost is a lower bound on what any pure-Python ECU of
    this law pays per vehicle-step. For states inside the map's edges (where the map is
    the log) it returns law.errors' z2 (tests/test_cli_tools.py holds it to that):
    f(px, py, vx, vy, neigh_p, p_ref_x, v_ref_x, z2_event) -> (fires, z2x, z2y)."""
    g, b = law.gains, law.bounds
    pin, (ox, oy) = law.pinning, law.offset_m
    edges = tuple(law._edges)
    k1, kd, dv, m = g.k1_per_s, g.kd_per_s, g.max_relative_speed_mps, b.margin_mps
    (xlo, xhi), (ylo, yhi), (dlo, dhi) = b.vx_mps, b.vy_mps, b.spacing_m
    xin_lo, xin_hi, yin_lo, yin_hi = xlo + m, xhi - m, ylo + m, yhi - m
    d_in_lo, d_in_hi = dlo + 1e-3, dhi - 1e-3
    log, hypot = math.log, math.hypot
    eps2 = eps * eps

    def step(px, py, vx, vy, neigh_p, p_ref_x, v_ref_x, z2_event):
        z1x = pin * ((px - ox) - p_ref_x)
        z1y = pin * ((py - oy) - 0.0)
        bx = by = 0.0
        for (w, dox, doy, sd_star, inv_gd, _), q in zip(edges, neigh_p):
            rx, ry = px - q[0], py - q[1]
            z1x += w * (rx - dox)
            z1y += w * (ry - doy)
            d = dc = hypot(rx, ry)
            if dc < d_in_lo:
                dc = d_in_lo
            elif dc > d_in_hi:
                dc = d_in_hi
            r = (log((dc - dlo) / (dhi - dc)) - sd_star) * inv_gd
            bx += w * r * rx / d
            by += w * r * ry / d
        ux = -k1 * z1x - kd * bx
        uy = -k1 * z1y - kd * by
        ux = dv if ux > dv else -dv if ux < -dv else ux
        uy = dv if uy > dv else -dv if uy < -dv else uy
        vsx = v_ref_x + ux
        vsx = xin_lo if vsx < xin_lo else xin_hi if vsx > xin_hi else vsx
        vsy = 0.0 + uy
        vsy = yin_lo if vsy < yin_lo else yin_hi if vsy > yin_hi else vsy
        z2x = log((vx - xlo) / (xhi - vx)) - log((vsx - xlo) / (xhi - vsx))
        z2y = log((vy - ylo) / (yhi - vy)) - log((vsy - ylo) / (yhi - vsy))
        ex, ey = z2_event[0] - z2x, z2_event[1] - z2y
        z2n2 = z2x * z2x + z2y * z2y
        return ex * ex + ey * ey >= (delta1 if z2n2 >= eps2 else delta2) * z2n2, z2x, z2y

    return step


def lean_step_us(sc: Scenario, calls: int = 200_000) -> float:
    """Microseconds per call of lean_step for the scenario's second vehicle (two
    neighbours where the formation has them) at its start, z2 off its event value."""
    from ..scenario.derive import build_law
    i = 1 if len(sc.vehicles) > 1 else 0
    law = build_law(sc, i)
    t = sc.trigger
    step = lean_step(law, t.delta1, t.delta2, t.eps)
    v = sc.vehicles[i]
    px, py = v.offset_m
    neigh_p = [tuple(sc.vehicles[n.index].offset_m) for n in law.neighbours]
    vx = 0.5 * (law.bounds.vx_mps[0] + law.bounds.vx_mps[1])
    event = (0.01, -0.01)
    t0 = time.perf_counter()
    for _ in range(calls):
        step(px, py, vx, 0.0, neigh_p, 0.0, vx, event)
    return 1e6 * (time.perf_counter() - t0) / calls


# the target: the paper scenario at this many times real time
TARGET_REAL_TIME_FACTOR = 15.0


def bench(sc: Scenario, *, repeat: int = 1, profile_s: float = 5.0, exported_from=None, spec=None) -> dict:
    """exported_from: the scenario's spec (name or TOML path), to also time the exported
    system under external masters against the in-process run. spec: the scenario's name
    or TOML path, to time the start-up of a run of it in a fresh process (startup_s)."""
    with tempfile.TemporaryDirectory(prefix="fmu_setm_fmus_") as tmp:
        fmu_dir = Path(tmp)
        fmu_path = ensure_plant_fmu(fmu_dir)
        full, floor = best_of(sc, fmu_dir, fmu_path, repeat)
        shares, top = profile_run(sc, fmu_dir, profile_s) if profile_s > 0 else ({}, [])
        start = startup_s(spec, fmu_dir, Path(tmp) / "startup") if spec is not None else None
    lean_us = lean_step_us(sc)
    vehicle_steps = len(sc.vehicles) * sc.n_steps
    floor_us = 1e6 * floor / vehicle_steps
    exported = exported_runs(exported_from, sc) if exported_from is not None else {}
    return {
        "scenario": sc.name,
        "simulated_s": sc.duration_s,
        "steps": sc.n_steps,
        "vehicles": len(sc.vehicles),
        "wall_s": full,
        "real_time_factor": sc.duration_s / full,
        "floor_wall_s": floor,
        "floor_real_time_factor": sc.duration_s / floor,
        "ratio_to_floor": full / floor,
        "us_per_vehicle_step": 1e6 * full / vehicle_steps,
        "floor_us_per_vehicle_step": floor_us,
        "lean_step_us": lean_us,
        # the target's budget per vehicle-step, and the best factor the floor plus the
        # leanest non-firing step allow (nothing else of a run counted)
        "target_real_time_factor": TARGET_REAL_TIME_FACTOR,
        "target_us_per_vehicle_step": 1e6 * sc.step_s / (TARGET_REAL_TIME_FACTOR * len(sc.vehicles)),
        "floor_plus_lean_real_time_factor": 1e6 * sc.step_s / ((floor_us + lean_us) * len(sc.vehicles)),
        "profile_share_pct": shares,
        "profile_top": [{"tottime_s": tt, "function": f, "calls": nc} for tt, f, nc in top],
        "repeat": repeat,
        "startup_s": start,
        "exported_wall_s": exported,
        "exported_ratio_to_full": {k: v / full for k, v in exported.items()},
    }


# the platoon every size of `bench --vehicles` is cut from: two lanes, predecessor-leader
# following, every vehicle pinned, so each vehicle has the same neighbours and the same
# work at any N and the cost per vehicle-step shows what the bus and the loop add
SIZES_TEMPLATE = "platoon64"
DEFAULT_SIZES_DURATION_S = 10.0


def platoon_of(n: int, duration_s: float) -> Scenario:
    """SIZES_TEMPLATE with n vehicles (n / 2 per lane) over duration_s simulated seconds."""
    if not (n % 2 == 0 and 2 <= n <= MAX_VEHICLES):
        raise InputError("vehicles", f"{n} vehicles: need an even number from 2 to {MAX_VEHICLES} "
                                     "(two lanes of equal length)")
    data = scenario_data(*scenario_text(SIZES_TEMPLATE))
    data["name"] = f"platoon{n}-bench"
    data["duration_s"] = float(duration_s)
    data["layout"]["per_lane"] = n // 2
    return scenario_of(data)


def bench_sizes(sizes, *, duration_s: float = DEFAULT_SIZES_DURATION_S, repeat: int = 1, progress=None) -> dict:
    """Wall time per vehicle-step [us] of the full run and of the floor for each platoon
    size (platoon_of), and the full run's per vehicle-step cost over the smallest
    size's: 1.0 is linear scaling in the number of vehicles. progress(n) before each size."""
    sizes = sorted(set(int(n) for n in sizes))
    if not sizes:
        raise InputError("vehicles", "give at least one platoon size, e.g. 4,16,64")
    scenarios = [platoon_of(n, duration_s) for n in sizes]   # every size checked before any runs
    rows = []
    with tempfile.TemporaryDirectory(prefix="fmu_setm_fmus_") as tmp:
        fmu_dir = Path(tmp)
        fmu_path = ensure_plant_fmu(fmu_dir)
        # a first run pays for imports and caches that later ones do not: not timed
        full_run(platoon_of(sizes[0], min(duration_s, 0.2)), fmu_dir)
        for n, sc in zip(sizes, scenarios):
            if progress is not None:
                progress(n)
            full, floor = best_of(sc, fmu_dir, fmu_path, repeat)
            vehicle_steps = n * sc.n_steps
            rows.append({"vehicles": n, "steps": sc.n_steps, "wall_s": full, "floor_wall_s": floor,
                         "us_per_vehicle_step": 1e6 * full / vehicle_steps,
                         "floor_us_per_vehicle_step": 1e6 * floor / vehicle_steps})
    first = rows[0]["us_per_vehicle_step"]
    for r in rows:
        r["ratio_to_smallest"] = r["us_per_vehicle_step"] / first
        r["real_time_factor"] = duration_s / r["wall_s"]
    return {"template": SIZES_TEMPLATE, "simulated_s": duration_s, "repeat": repeat, "sizes": rows}


# the child of startup_s: the command line's path to the run, cut at its first step
_STARTUP_CHILD = """
import sys, time
from fmu_setm import cli, api
def first_step(k, n):
    print(repr(time.time()), flush=True)
    raise SystemExit(0)
api.run(sys.argv[1], sys.argv[2], figures=False, progress=first_step, fmu_dir=sys.argv[3])
"""


def startup_s(scenario: str, fmu_dir, out_dir, repeat: int = 3) -> float:
    """Wall seconds from starting `python` to the run's first simulated step, with the
    plant FMU already built in fmu_dir (best of `repeat`): the interpreter, the command
    line's imports, loading the scenario, extracting and instantiating the plants, the
    nodes and the bus. Measured in a fresh process each time: imports are what it costs."""
    import subprocess
    import sys
    best = float("inf")
    for _ in range(repeat):
        t0 = time.time()
        out = subprocess.run([sys.executable, "-c", _STARTUP_CHILD, str(scenario), str(out_dir), str(fmu_dir)],
                             capture_output=True, text=True, timeout=300)
        try:
            best = min(best, float(out.stdout.strip().splitlines()[-1]) - t0)
        except (ValueError, IndexError):
            raise RuntimeError(f"the start-up probe failed: {out.stderr.strip()[-500:]}") from None
    return best
