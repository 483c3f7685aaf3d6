"""The plant FMU's cross-check reference: fmpy, fed _in.csv, reproduces _ref.csv, and
_ref.csv agrees with the physics integrated directly (models/plant.py), step by step."""

import math

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.util import read_csv

from fmu_setm.fmi.crosscheck import OUTPUT_NAMES, write_cross_check
from fmu_setm.models.plant import Disturbance, PlantParams, step_rk4


@pytest.fixture(scope="module")
def refs(fmu_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("xc")
    return write_cross_check(fmu_dir / "FmuSetmVehiclePlant.fmu", out), fmu_dir / "FmuSetmVehiclePlant.fmu"


def test_reference_files_follow_the_cross_check_layout(refs):
    paths, _ = refs
    opt = dict(line.split(", ") for line in paths["opt"].read_text().splitlines())
    assert float(opt["StartTime"]) == 0.0 and float(opt["StopTime"]) == 10.0 and float(opt["StepSize"]) == 0.001
    ref = read_csv(str(paths["ref"]))
    assert ref.dtype.names == ("time", *OUTPUT_NAMES)
    assert ref["time"][0] == 0.0 and ref["time"][-1] == pytest.approx(10.0)
    assert read_csv(str(paths["in"])).dtype.names == ("time", "force_x_cmd_n", "force_y_cmd_n")


def test_fmpy_fed_the_inputs_reproduces_the_reference(refs):
    paths, fmu = refs
    inputs = read_csv(str(paths["in"]))
    ref = read_csv(str(paths["ref"]))
    res = simulate_fmu(str(fmu), start_time=0.0, stop_time=10.0, step_size=0.001, output_interval=0.01,
                       input=inputs, output=list(OUTPUT_NAMES))
    for name in OUTPUT_NAMES:
        assert np.allclose(res[name], ref[name], rtol=0, atol=1e-9), name


def test_reference_matches_the_physics_integrated_directly(refs):
    paths, _ = refs
    inputs = read_csv(str(paths["in"]))
    ref = read_csv(str(paths["ref"]))
    p = PlantParams()
    dist = Disturbance(p.disturbance_n, p.disturbance_seed)
    # the command during [k, k+1) s is the value the input file holds on that interval
    levels = {int(t): (fx, fy) for t, fx, fy in zip(inputs["time"][::2], inputs["force_x_cmd_n"][::2],
                                                   inputs["force_y_cmd_n"][::2])}
    state = (0.0, 0.0, 12.0, 0.0)
    direct = {0: state}
    for k in range(10000):
        t = k * 0.001
        fx, fy = levels[int(math.floor(t + 1e-9))]
        state = step_rk4(t, state, fx, fy, 0.001, p, dist)
        if (k + 1) % 10 == 0:
            direct[(k + 1) // 10] = state
    worst = 0.0
    for row, t in enumerate(ref["time"]):
        x, y, vx, vy = direct[int(round(t * 100))]
        worst = max(worst, abs(ref["x_m"][row] - x), abs(ref["vx_mps"][row] - vx), abs(ref["vy_mps"][row] - vy))
    assert worst < 1e-9
