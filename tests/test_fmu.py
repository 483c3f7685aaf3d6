"""The plant FMU: build, model description, and stepping against the physics directly."""

import contextlib
import gc
import math

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2Discard, fmi2Error
from fmpy.validation import validate_fmu

from fmu_setm.fmi.fmi2.master import logging_callbacks

from fmu_setm.fmi.build import PLANT_FMU_NAME, build_plant_fmu
from fmu_setm.models.plant import (
    Disturbance,
    PlantParams,
    acceleration_mps2,
    saturate_force,
    step_rk4,
)

MODEL_IDENTIFIER = "FmuSetmVehiclePlant"
REAL_PARAMETERS = ("mass_kg", "drag_area_m2", "air_density_kgpm3", "rolling_coeff",
                   "lateral_damping_nspm", "disturbance_n", "force_x_min_n", "force_x_max_n",
                   "force_y_max_n", "x0_m", "y0_m", "vx0_mps", "vy0_mps")
INTEGER_PARAMETERS = ("disturbance_seed", "substeps")
INPUTS = ("force_x_cmd_n", "force_y_cmd_n")
OUTPUTS = ("x_m", "y_m", "vx_mps", "vy_mps", "ax_mps2", "ay_mps2", "force_x_n", "force_y_n")
STATE_START_NAMES = ("x0_m", "y0_m", "vx0_mps", "vy0_mps")
DT_S = 1e-3


@pytest.fixture(scope="module")
def fmu_path(tmp_path_factory):
    return build_plant_fmu(tmp_path_factory.mktemp("fmu"))


@pytest.fixture(scope="module")
def md(fmu_path):
    return read_model_description(str(fmu_path))


@pytest.fixture(scope="module")
def unzip_dir(fmu_path, tmp_path_factory):
    return extract(str(fmu_path), unzipdir=str(tmp_path_factory.mktemp("unzipped")))


@pytest.fixture(scope="module")
def vr(md):
    return {v.name: v.valueReference for v in md.modelVariables}


def collecting_callbacks(messages):
    """FMI callbacks whose logger appends (status, message) to messages."""
    return logging_callbacks(lambda status, message: messages.append((status, message)))


@contextlib.contextmanager
def plant_instance(md, unzip_dir, vr, name, reals=None, integers=None, start_time_s=0.0,
                   messages=None):
    """An initialised instance with the given start values; freed on exit. With a
    messages list, logging is on and the FMU's log lands there."""
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip_dir, modelIdentifier=MODEL_IDENTIFIER,
                    instanceName=name)
    if messages is None:
        fmu.instantiate()
    else:
        fmu.instantiate(callbacks=collecting_callbacks(messages), loggingOn=True)
    try:
        fmu.setupExperiment(startTime=start_time_s)
        fmu.enterInitializationMode()
        if reals:
            fmu.setReal([vr[k] for k in reals], list(reals.values()))
        if integers:
            fmu.setInteger([vr[k] for k in integers], list(integers.values()))
        fmu.exitInitializationMode()
        yield fmu
        fmu.terminate()
    finally:
        fmu.freeInstance()


def split_start_values(params: PlantParams, state0, substeps=1):
    reals = {k: getattr(params, k) for k in REAL_PARAMETERS if k not in STATE_START_NAMES}
    reals.update(zip(STATE_START_NAMES, state0))
    integers = {"disturbance_seed": params.disturbance_seed, "substeps": substeps}
    return reals, integers


class DirectPlant:
    """What the FMU should compute, from models.plant called directly."""

    def __init__(self, params, state0, substeps=1):
        self.p = params
        self.dist = Disturbance(params.disturbance_n, params.disturbance_seed)
        self.state = tuple(state0)
        self.substeps = substeps

    def step(self, t_s, fx_cmd_n, fy_cmd_n, dt_s):
        self.state = step_rk4(t_s, self.state, fx_cmd_n, fy_cmd_n, dt_s, self.p, self.dist,
                              self.substeps)
        fx, fy = saturate_force(fx_cmd_n, fy_cmd_n, self.p)
        ax, ay = acceleration_mps2(self.state[2], self.state[3], fx, fy,
                                   self.dist.force_n(t_s + dt_s), self.p)
        return (*self.state, ax, ay, fx, fy)


def command_n(i, phase=0.0):
    """Varies every step and reaches past both longitudinal limits and the lateral one."""
    return (9000.0 * np.sin(0.004 * i + phase) - 1500.0,
            3500.0 * np.sin(0.011 * i + 2.0 * phase))


def test_fmu_is_written_under_its_name_and_validates(fmu_path):
    assert fmu_path.name == PLANT_FMU_NAME
    assert fmu_path.is_file()
    assert validate_fmu(str(fmu_path)) == []


def test_a_cached_plant_fmu_is_reused_only_when_built_from_these_sources(fmu_path, tmp_path, monkeypatch):
    """ensure_plant_fmu reuses a whole FMU of this version (no build: the file is the
    same object), and builds again one without the stamp or with another version's."""
    import shutil
    import zipfile

    from fmu_setm.fmi import build
    cache = tmp_path / "fmus"
    cache.mkdir()
    shutil.copyfile(fmu_path, cache / PLANT_FMU_NAME)
    first = (cache / PLANT_FMU_NAME).stat()
    assert build.ensure_plant_fmu(cache) == cache / PLANT_FMU_NAME
    assert (cache / PLANT_FMU_NAME).stat().st_ino == first.st_ino   # reused, not rebuilt
    stamp = zipfile.ZipFile(fmu_path).read(f"resources/{build.PLANT_SOURCE_RESOURCE}").decode().strip()
    assert stamp == build.plant_source_digest()
    # another version of the physics: the cached FMU is stale
    monkeypatch.setattr(build, "plant_source_digest", lambda: "0" * 64)
    builds = []
    real = build.build_plant_fmu
    monkeypatch.setattr(build, "build_plant_fmu", lambda out: builds.append(out) or real(out))
    build.ensure_plant_fmu(cache)
    assert len(builds) == 1
    assert zipfile.ZipFile(cache / PLANT_FMU_NAME).read(
        f"resources/{build.PLANT_SOURCE_RESOURCE}").decode().strip() == "0" * 64
    build.ensure_plant_fmu(cache)   # now of "this" version: reused
    assert len(builds) == 1


def test_model_description_lists_exactly_the_interface(md):
    assert md.coSimulation.modelIdentifier == MODEL_IDENTIFIER
    assert md.author == "fmu-setm"
    assert md.description
    assert md.coSimulation.canHandleVariableCommunicationStepSize
    experiment = md.defaultExperiment
    assert (float(experiment.startTime), float(experiment.stopTime),
            float(experiment.stepSize)) == (0.0, 50.0, 0.001)

    by_name = {v.name: v for v in md.modelVariables}
    assert sorted(by_name) == sorted(REAL_PARAMETERS + INTEGER_PARAMETERS + INPUTS + OUTPUTS
                                     + ("sensors_valid",))
    v = by_name["sensors_valid"]
    assert (v.causality, v.variability, v.initial, v.type, v.start) == ("output", "discrete", "exact",
                                                                        "Boolean", "true")
    for name in REAL_PARAMETERS + INTEGER_PARAMETERS:
        v = by_name[name]
        assert v.causality == "parameter"
        assert v.variability in ("fixed", "tunable")
        assert v.type == ("Integer" if name in INTEGER_PARAMETERS else "Real")
    for name in INPUTS:
        assert (by_name[name].causality, by_name[name].variability,
                by_name[name].type) == ("input", "continuous", "Real")
    for name in OUTPUTS:
        v = by_name[name]
        assert (v.causality, v.variability, v.initial, v.type) == ("output", "continuous",
                                                                   "exact", "Real")
    assert [u.variable.name for u in md.outputs] == list(OUTPUTS) + ["sensors_valid"]

    defaults = PlantParams()
    for name in REAL_PARAMETERS + ("disturbance_seed",):
        if name not in STATE_START_NAMES:
            assert float(by_name[name].start) == getattr(defaults, name), name
    starts = {name: float(by_name[name].start) for name in STATE_START_NAMES + INPUTS}
    assert starts == {"x0_m": 0.0, "y0_m": 0.0, "vx0_mps": 12.0, "vy0_mps": 0.0,
                      "force_x_cmd_n": 0.0, "force_y_cmd_n": 0.0}
    assert int(by_name["substeps"].start) == 1


def test_stepping_reproduces_step_rk4(md, unzip_dir, vr):
    params = PlantParams(mass_kg=1650.0, disturbance_n=220.0, disturbance_seed=12,
                         force_x_max_n=4800.0)
    state0 = (3.0, -0.5, 10.0, 0.25)
    substeps = 3
    reals, integers = split_start_values(params, state0, substeps)
    direct = DirectPlant(params, state0, substeps)
    ins = [vr[k] for k in INPUTS]
    outs = [vr[k] for k in OUTPUTS]
    start_time_s = 1.5
    with plant_instance(md, unzip_dir, vr, "plant", reals, integers, start_time_s) as fmu:
        # the outputs at the start already reflect the start values
        assert fmu.getReal(outs)[:4] == list(state0)
        worst = 0.0
        for i in range(2000):
            t = start_time_s + i * DT_S
            cmd = command_n(i)
            fmu.setReal(ins, list(cmd))
            fmu.doStep(t, DT_S)
            got = np.array(fmu.getReal(outs))
            worst = max(worst, np.max(np.abs(got - direct.step(t, *cmd, DT_S))))
        assert worst < 1e-12
        # the command did run into the limits
        assert got[6] != cmd[0] or got[7] != cmd[1]


def test_simulate_fmu_with_start_values_and_input(fmu_path):
    params = PlantParams(mass_kg=2000.0, disturbance_seed=4)
    state0 = (10.0, 0.0, 8.0, 0.1)
    reals, integers = split_start_values(params, state0)
    stop_s = 2.0
    # a ramp in x (fmpy interpolates linearly) and a step at t = 1 s in y (repeated time)
    signal = np.array([(0.0, 0.0, 200.0), (1.0, 2000.0, 200.0), (1.0, 2000.0, -500.0),
                       (stop_s, 4000.0, -500.0)],
                      dtype=[("time", float), ("force_x_cmd_n", float),
                             ("force_y_cmd_n", float)])
    result = simulate_fmu(str(fmu_path), start_time=0.0, stop_time=stop_s,
                          output_interval=DT_S, start_values={**reals, **integers},
                          input=signal, output=list(OUTPUTS))

    direct = DirectPlant(params, state0)
    n = round(stop_s / DT_S)
    for k in range(n):
        t = k * DT_S
        fx_cmd = float(np.interp(t, [0.0, stop_s], [0.0, 4000.0]))
        fy_cmd = 200.0 if t < 1.0 else -500.0
        expected = direct.step(t, fx_cmd, fy_cmd, (k + 1) * DT_S - t)
    assert result["time"][-1] == pytest.approx(stop_s)
    last = result[-1]
    # interpolation of the ramp may round differently from np.interp
    for name, value in zip(OUTPUTS, expected):
        assert last[name] == pytest.approx(value, rel=1e-9, abs=1e-9), name


def test_interleaved_instances_keep_independent_states(md, unzip_dir, vr):
    setups = [
        (PlantParams(mass_kg=1800.0, disturbance_seed=0), (0.0, 0.0, 12.0, 0.0)),
        (PlantParams(mass_kg=1200.0, disturbance_seed=1), (-8.0, 0.5, 11.0, 0.0)),
        (PlantParams(mass_kg=2500.0, disturbance_seed=2), (-16.0, -0.5, 13.0, 0.1)),
        (PlantParams(mass_kg=900.0, disturbance_seed=3, disturbance_n=50.0),
         (-24.0, 0.0, 0.0, 0.0)),
    ]
    ins = [vr[k] for k in INPUTS]
    outs = [vr[k] for k in OUTPUTS]
    with contextlib.ExitStack() as stack:
        fmus, directs = [], []
        for j, (params, state0) in enumerate(setups):
            reals, integers = split_start_values(params, state0)
            fmus.append(stack.enter_context(
                plant_instance(md, unzip_dir, vr, f"plant{j}", reals, integers)))
            directs.append(DirectPlant(params, state0))
        worst = 0.0
        for i in range(1000):
            t = i * DT_S
            for j, (fmu, direct) in enumerate(zip(fmus, directs)):
                cmd = command_n(i, phase=j)
                fmu.setReal(ins, list(cmd))
                fmu.doStep(t, DT_S)
                got = np.array(fmu.getReal(outs))
                worst = max(worst, np.max(np.abs(got - direct.step(t, *cmd, DT_S))))
        assert worst < 1e-12
        final_x = [fmu.getReal([vr["x_m"]])[0] for fmu in fmus]
        assert len(set(final_x)) == len(final_x)


def errors_mentioning(messages, text):
    return [m for status, m in messages if status == fmi2Error and text in m]


# Misuse is refused with fmi2Error and the instance keeps working. Each test collects
# garbage so that a reference released once too often by the binding would show here
# rather than at the end of the session.

def test_negative_step_size_is_an_fmi_error_not_a_crash(md, unzip_dir, vr):
    messages = []
    with plant_instance(md, unzip_dir, vr, "misused", messages=messages) as fmu:
        fmu.doStep(0.0, DT_S)
        before = fmu.getReal([vr[k] for k in OUTPUTS])
        with pytest.raises(FMICallException) as exc:
            fmu.doStep(DT_S, -DT_S)
        assert exc.value.status in (fmi2Discard, fmi2Error)
        assert errors_mentioning(messages, "step_size")
        # a refused step leaves the state alone, and the instance keeps working
        assert fmu.getReal([vr[k] for k in OUTPUTS]) == before
        fmu.doStep(DT_S, DT_S)
        assert fmu.getReal([vr["x_m"]])[0] > before[0]
    gc.collect()


def test_nan_command_is_refused(md, unzip_dir, vr):
    messages = []
    with plant_instance(md, unzip_dir, vr, "nan", messages=messages) as fmu:
        fmu.setReal([vr["force_x_cmd_n"]], [math.nan])
        with pytest.raises(FMICallException) as exc:
            fmu.doStep(0.0, DT_S)
        assert exc.value.status in (fmi2Discard, fmi2Error)
        assert errors_mentioning(messages, "NaN")
        assert fmu.getReal([vr["vx_mps"]]) == [12.0]
    gc.collect()


@pytest.mark.parametrize("name", ["x_m", "mass_kg"])
def test_setting_an_output_or_a_fixed_parameter_after_initialisation_is_refused(
        md, unzip_dir, vr, name):
    messages = []
    with plant_instance(md, unzip_dir, vr, "readonly", messages=messages) as fmu:
        before = fmu.getReal([vr[name]])
        with pytest.raises(FMICallException) as exc:
            fmu.setReal([vr[name]], [1.0])
        assert exc.value.status == fmi2Error
        assert fmu.getReal([vr[name]]) == before
        assert errors_mentioning(messages, f"({name}) refused")
        fmu.doStep(0.0, DT_S)
    gc.collect()


def test_wrong_type_access_is_refused(md, unzip_dir, vr):
    messages = []
    with plant_instance(md, unzip_dir, vr, "types", messages=messages) as fmu:
        for call in (lambda: fmu.getReal([vr["substeps"]]), lambda: fmu.getInteger([vr["x_m"]]),
                     lambda: fmu.setInteger([vr["mass_kg"]], [5])):
            with pytest.raises(FMICallException) as exc:
                call()
            assert exc.value.status == fmi2Error
        assert fmu.getReal([vr["mass_kg"]]) == [PlantParams().mass_kg]
        assert len(errors_mentioning(messages, "refused")) == 3
        fmu.doStep(0.0, DT_S)
    gc.collect()


def test_invalid_parameters_are_reported_and_no_step_is_taken(md, unzip_dir, vr):
    messages = []
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip_dir, modelIdentifier=MODEL_IDENTIFIER,
                    instanceName="bad")
    fmu.instantiate(callbacks=collecting_callbacks(messages), loggingOn=True)
    try:
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.setReal([vr["mass_kg"]], [-1.0])
        fmu.setInteger([vr["substeps"]], [0])
        with pytest.raises(FMICallException) as exc:
            fmu.exitInitializationMode()
        assert exc.value.status == fmi2Error
        assert errors_mentioning(messages, "mass_kg must be > 0")
        assert errors_mentioning(messages, "substeps must be >= 1")
        with pytest.raises(FMICallException) as exc:
            fmu.doStep(0.0, DT_S)
        assert exc.value.status in (fmi2Discard, fmi2Error)
    finally:
        fmu.freeInstance()
    gc.collect()
