"""Cross-check reference results (<model>_in.csv, _ref.csv, _ref.opt) of the exported
FMUs, for comparing another FMI tool against this one.

The plant's come from a command profile (models/crosscheck.py). The ECU's and the
bus's inputs are taken from the exported system run by this package's master
(Gauss-Seidel, fmu_setm.cosim) over CROSS_CHECK_S: ECU_1's sensors and neighbour frames,
and the frames of every ECU as the bus took them; fmpy then runs each FMU alone on
those inputs and its outputs are the reference.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from models.crosscheck import write_cross_check, write_opt

from .config import Scenario
from .cosim import simulate_system
from .export import BUS_COMPONENT, BUS_FMU, CROSS_CHECK_S, ECU_FMU, PLANT_FMU, ecu_component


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
            ref = simulate_fmu(str(out_dir / fmu), start_time=0.0, stop_time=stop_s, step_size=sc.step_s,
                               output_interval=sc.step_s, input=inputs, output=outputs, start_values=start)
            paths = {"in": out_dir / f"{model}_in.csv", "ref": out_dir / f"{model}_ref.csv",
                     "opt": out_dir / f"{model}_ref.opt"}
            write_csv(str(paths["in"]), inputs)
            write_csv(str(paths["ref"]), ref)
            write_opt(paths["opt"], stop_s, sc.step_s, sc.step_s)
            refs[model] = paths
    return refs
