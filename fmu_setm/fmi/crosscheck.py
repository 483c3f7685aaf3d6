"""Cross-check reference results (<model>_in.csv, _ref.csv, _ref.opt) of the exported
FMUs, for comparing another FMI tool against this one.

The plant's come from a command profile (command_profile). The ECU's and the
bus's inputs are taken from the exported system run by this package's master
(Gauss-Seidel, fmi.fmi2.master) over CROSS_CHECK_S: ECU_1's sensors and neighbour frames,
and the frames of every ECU as the bus took them; fmpy then runs each FMU alone on
those inputs and its outputs are the reference.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from fmu_setm.models.plant import INPUT_NAMES, OUTPUT_NAMES

from ..scenario import Scenario
from .host import ExtractedFmu
from .fmi2.master import simulate_system
from .system import BUS_COMPONENT, BUS_FMU, ECU_FMU, PLANT_FMU, ecu_component

# how long the ECU and bus reference results run: long enough for the start-up
# transient and hundreds of events, short enough to stay a small file
CROSS_CHECK_S = 2.0


def command_profile(stop_s: float) -> np.ndarray:
    """Piecewise-constant force commands, changing every second (a repeated time stamp
    marks each step, the way fmpy and the cross-check files encode a discontinuity):
    traction, braking past the actuator limit, lateral pulls both ways."""
    levels = [(300.0, 0.0), (2500.0, 400.0), (-2000.0, -400.0), (12000.0, 0.0), (-15000.0, 3500.0),
              (280.0, -3500.0), (0.0, 0.0), (1500.0, 200.0), (-500.0, -200.0), (280.0, 0.0)]
    rows = []
    n = int(np.ceil(stop_s))
    for k in range(n):
        fx, fy = levels[k % len(levels)]
        rows.append((float(k), fx, fy))
        rows.append((float(min(k + 1, stop_s)), fx, fy))
    dtype = [("time", np.float64)] + [(name, np.float64) for name in INPUT_NAMES]
    return np.array(rows, dtype=dtype)


def write_cross_check(fmu_path, out_dir, stop_s: float = 10.0, step_s: float = 0.001,
                      output_interval_s: float = 0.01) -> dict[str, Path]:
    from fmpy import read_model_description, simulate_fmu
    from fmpy.util import write_csv

    out_dir = Path(out_dir)
    model = read_model_description(str(fmu_path)).coSimulation.modelIdentifier
    inputs = command_profile(stop_s)
    # fmpy run on a folder this package unpacked: fmpy's own extraction would stay
    # behind when the run is interrupted
    with ExtractedFmu(fmu_path) as fmu:
        result = simulate_fmu(fmu.unzipdir, start_time=0.0, stop_time=stop_s, step_size=step_s,
                              output_interval=output_interval_s, input=inputs, output=list(OUTPUT_NAMES))
    paths = {"in": out_dir / f"{model}_in.csv", "ref": out_dir / f"{model}_ref.csv",
             "opt": out_dir / f"{model}_ref.opt"}
    write_csv(str(paths["in"]), inputs)
    write_csv(str(paths["ref"]), result)
    write_opt(paths["opt"], stop_s, step_s, output_interval_s)
    return paths


def write_opt(path, stop_s: float, step_s: float, output_interval_s: float) -> None:
    """<model>_ref.opt: the experiment the reference results were computed with."""
    Path(path).write_text(f"StartTime, 0.0\nStopTime, {stop_s}\nStepSize, {step_s}\nRelTol, 1e-06\n"
                          f"OutputInterval, {output_interval_s}\n")


def component_inputs(result, component: str, shift: int) -> np.ndarray:
    """The inputs a component saw at each step of a system run, as a structured array
    (time, inputs...): row k is the value used in the step from t_k. shift=0 for a
    component stepped before its sources in the step, 1 for one stepped after them."""
    conns = [k for k in result.system.connections if k.end_element == component]
    t = result.t_s[:-1]
    cols = [(k.end_connector, result[f"{k.start_element}.{k.start_connector}"][shift:len(t) + shift]) for k in conns]
    kinds = {name: kind for name, _, kind in result.system.component(component).connectors}
    # Booleans as 0/1: the cross-check CSV readers (fmpy.util.read_csv) parse numbers only
    numpy_type = {"Integer": np.int32, "Boolean": np.int32}
    dtype = [("time", np.float64)] + [(name, numpy_type.get(kinds[name], np.float64)) for name, _ in cols]
    arr = np.zeros(len(t), dtype=dtype)
    arr["time"] = t
    for name, values in cols:
        arr[name] = values
    return arr


def write_system_cross_checks(sc: Scenario, ssp: Path, out_dir: Path, *, stop_s: float = CROSS_CHECK_S,
                              progress=None) -> dict[str, dict[str, Path]]:
    from fmpy import simulate_fmu
    from fmpy.util import write_csv

    out_dir = Path(out_dir)
    refs = {"FmuSetmVehiclePlant": write_cross_check(out_dir / PLANT_FMU, out_dir)}
    with tempfile.TemporaryDirectory(prefix="fmu_setm_xcheck_") as tmp:
        result = simulate_system(ssp, stop_time_s=stop_s, progress=progress,
                                 parameters={f"{BUS_COMPONENT}.log_path": str(Path(tmp) / "bus.log")})
        ecu = ecu_component(1, len(sc.vehicles))
        jobs = [(ECU_FMU, ecu, 0, {"vehicle": 1}), (BUS_FMU, BUS_COMPONENT, 1, {"log_path": ""})]
        for fmu, component, shift, start in jobs:
            model = fmu[:-4]
            inputs = component_inputs(result, component, shift)
            outputs = [name for name, causality, _ in result.system.component(component).connectors
                       if causality == "output"]
            with ExtractedFmu(out_dir / fmu) as unpacked:
                ref = simulate_fmu(unpacked.unzipdir, start_time=0.0, stop_time=stop_s, step_size=sc.step_s,
                                   output_interval=sc.step_s, input=inputs, output=outputs, start_values=start)
            paths = {"in": out_dir / f"{model}_in.csv", "ref": out_dir / f"{model}_ref.csv",
                     "opt": out_dir / f"{model}_ref.opt"}
            write_csv(str(paths["in"]), inputs)
            write_csv(str(paths["ref"]), ref)
            write_opt(paths["opt"], stop_s, sc.step_s, sc.step_s)
            refs[model] = paths
    return refs
