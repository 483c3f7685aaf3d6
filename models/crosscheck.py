"""Reference results in the FMI cross-check style for the plant FMU: <model>_in.csv (the
inputs), <model>_ref.csv (the outputs fmpy computed with them) and <model>_ref.opt (the
experiment), so another FMI tool can be compared against this one."""

from __future__ import annotations

from pathlib import Path

import numpy as np

OUTPUT_NAMES = ("x_m", "y_m", "vx_mps", "vy_mps", "ax_mps2", "ay_mps2", "force_x_n", "force_y_n")
INPUT_NAMES = ("force_x_cmd_n", "force_y_cmd_n")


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
    result = simulate_fmu(str(fmu_path), start_time=0.0, stop_time=stop_s, step_size=step_s,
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
