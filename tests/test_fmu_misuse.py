"""Misuse of each exported FMU gives FMI errors, never a crash: stepping before
initialisation, a negative step, setting an output, an unknown value reference, bad
parameters. Each test collects garbage at the end so that a double release inside the
C++ wrapper (what a Python exception in a pythonfmu FMU leads to) would crash here."""

import contextlib
import gc
import math

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2Discard, fmi2Error

from fmu_setm.fmi.master import logging_callbacks
from fmu_setm.fmi.export import BUS_FMU, ECU_FMU, PLANT_FMU

DT_S = 0.001
UNKNOWN_VR = 987654
# an output of each, and what it starts as
OUTPUT = {PLANT_FMU: ("vx_mps", 12.0), ECU_FMU: ("force_x_cmd_n", 0.0), BUS_FMU: ("busy_s", 0.0)}


@pytest.fixture(scope="module")
def unzipped(exported, tmp_path_factory):
    out = {}
    for name in (PLANT_FMU, ECU_FMU, BUS_FMU):
        path = str(exported.fmus[name])
        md = read_model_description(path)
        out[name] = (md, extract(path, unzipdir=str(tmp_path_factory.mktemp(name[:-4]))),
                     {v.name: v.valueReference for v in md.modelVariables})
    return out


@contextlib.contextmanager
def instance(unzipped, name, messages, initialise=True, integers=None):
    md, unzipdir, vr = unzipped[name]
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="misuse")
    cb = logging_callbacks(lambda status, message: messages.append((status, message)))
    fmu.instantiate(callbacks=cb, loggingOn=True)
    try:
        if name == BUS_FMU:
            fmu.setString([vr["log_path"]], [""])
        if initialise:
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
            for k, v in (integers or {}).items():
                fmu.setInteger([vr[k]], [v])
            fmu.exitInitializationMode()
        yield fmu, vr
    finally:
        fmu.freeInstance()
        del cb
        gc.collect()


def errors(messages, text):
    return [m for status, m in messages if status == fmi2Error and text in m]


ALL = [PLANT_FMU, ECU_FMU, BUS_FMU]


@pytest.mark.parametrize("name", ALL)
def test_stepping_before_initialisation_is_refused(unzipped, name):
    messages = []
    with instance(unzipped, name, messages, initialise=False) as (fmu, vr):
        with pytest.raises(FMICallException) as exc:
            fmu.doStep(0.0, DT_S)
        assert exc.value.status in (fmi2Discard, fmi2Error)
        assert errors(messages, "not (validly) initialised")
        # initialising afterwards still works
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        fmu.doStep(0.0, DT_S)


@pytest.mark.parametrize("name", ALL)
def test_negative_step_is_refused_and_the_instance_keeps_working(unzipped, name):
    messages = []
    with instance(unzipped, name, messages) as (fmu, vr):
        fmu.doStep(0.0, DT_S)
        with pytest.raises(FMICallException) as exc:
            fmu.doStep(DT_S, -DT_S)
        assert exc.value.status in (fmi2Discard, fmi2Error)
        assert errors(messages, "step_size must be finite and >= 0")
        fmu.doStep(DT_S, DT_S)


@pytest.mark.parametrize("name", ALL)
def test_setting_an_output_is_refused(unzipped, name):
    messages = []
    out, start = OUTPUT[name]
    with instance(unzipped, name, messages) as (fmu, vr):
        fmu.setReal([vr[out]], [123.0])
        assert fmu.getReal([vr[out]]) == [start]
        assert errors(messages, f"({out}) refused")
        fmu.doStep(0.0, DT_S)


@pytest.mark.parametrize("name", ALL)
def test_unknown_value_reference_is_refused(unzipped, name):
    messages = []
    with instance(unzipped, name, messages) as (fmu, vr):
        assert math.isnan(fmu.getReal([UNKNOWN_VR])[0])
        assert fmu.getInteger([UNKNOWN_VR]) == [0]
        fmu.setReal([UNKNOWN_VR], [1.0])
        fmu.setInteger([UNKNOWN_VR], [1])
        assert len(errors(messages, f"valueReference {UNKNOWN_VR} refused")) == 4
        fmu.doStep(0.0, DT_S)


@pytest.mark.parametrize("name, integers, text", [
    (ECU_FMU, {"vehicle": 0}, "vehicle must be in 1..4"),
    (ECU_FMU, {"vehicle": 5}, "vehicle must be in 1..4"),
    (BUS_FMU, {"bitrate_bps": 5_000_000}, "bitrate_bps: classic CAN runs at 10,000 .. 1,000,000 bit/s"),
    (BUS_FMU, {"tx_queue_depth": 0}, "tx_queue_depth must be >= 1"),
])
def test_bad_parameters_are_reported_and_no_step_is_taken(unzipped, name, integers, text):
    messages = []
    with instance(unzipped, name, messages, integers=integers) as (fmu, vr):
        assert errors(messages, text)
        with pytest.raises(FMICallException):
            fmu.doStep(0.0, DT_S)


def test_unwritable_log_path_is_reported(unzipped, tmp_path):
    messages = []
    with instance(unzipped, BUS_FMU, messages, initialise=False) as (fmu, vr):
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.setString([vr["log_path"]], [str(tmp_path / "no" / "such" / "dir" / "bus.log")])
        fmu.exitInitializationMode()
        assert errors(messages, "cannot write log_path")
        with pytest.raises(FMICallException):
            fmu.doStep(0.0, DT_S)


def test_bus_fmu_says_where_a_relative_log_goes(unzipped, tmp_path, monkeypatch):
    """A master that cannot set Strings leaves log_path at its default, relative to the
    working directory: the FMU's log says where the candump log goes."""
    monkeypatch.chdir(tmp_path)
    md, unzipdir, vr = unzipped[BUS_FMU]
    messages = []
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="relative-log")
    cb = logging_callbacks(lambda status, message: messages.append((status, message)))
    fmu.instantiate(callbacks=cb, loggingOn=True)
    try:
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        fmu.doStep(0.0, DT_S)
        fmu.terminate()
    finally:
        fmu.freeInstance()
        del cb
        gc.collect()
    said = [m for _, m in messages if "relative" in m]
    assert said and str(tmp_path / "bus.log") in said[0]
    assert (tmp_path / "bus.log").is_file()
