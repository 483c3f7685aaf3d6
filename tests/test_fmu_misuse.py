"""Misuse of each exported FMU gives FMI errors, never a crash and never fmi2OK: the FMI
2.0 co-simulation state machine (instantiated -> setupExperiment ->
enterInitializationMode -> exitInitializationMode -> doStep ... -> terminate), bad step
arguments, setting what may not be set, unknown value references, bad parameters, the
FMU state. The statuses are read from the FMI functions themselves (fmpy's low-level
function pointers), so the test sees what any master sees.

What "stays usable" means here (models/fmi_slave.py): a refused call changes nothing; an
instance that is not terminated goes on to a good step; a terminated one refuses every
step. Each test collects garbage at the end so that a reference the binding released
once too often (its answer to a Python exception, say) would crash here."""

import contextlib
import ctypes
import gc
import math

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2Boolean, fmi2Discard, fmi2Error, fmi2FMUstate, fmi2Integer, fmi2OK,
                       fmi2Real, fmi2String, fmi2True, fmi2False, fmi2ValueReference, fmi2Warning)

from fmu_setm.fmi.build import has_own_binding
from fmu_setm.fmi.export import BUS_FMU, ECU_FMU, PLANT_FMU
from fmu_setm.fmi.fmi2.master import logging_callbacks

DT_S = 0.001
UNKNOWN_VR = 987654
ALL = [PLANT_FMU, ECU_FMU, BUS_FMU]
# per FMU: an output and what it starts as; a fixed parameter, its type and a value
OUTPUT = {PLANT_FMU: ("vx_mps", 12.0), ECU_FMU: ("force_x_cmd_n", 0.0), BUS_FMU: ("busy_s", 0.0)}
PARAMETER = {PLANT_FMU: ("mass_kg", "Real", 1500.0), ECU_FMU: ("vehicle", "Integer", 2),
             BUS_FMU: ("bitrate_bps", "Integer", 250_000)}
# an Integer variable of each
INTEGER = {PLANT_FMU: "substeps", ECU_FMU: "vehicle", BUS_FMU: "tx_queue_depth"}
# an input of each (the bus has Integer inputs only)
INPUT = {PLANT_FMU: ("force_x_cmd_n", "Real", 100.0), ECU_FMU: ("x_m", "Real", 1.0),
         BUS_FMU: ("ECU_1_state_count", "Integer", 1)}
_CTYPE = {"Real": fmi2Real, "Integer": fmi2Integer, "Boolean": fmi2Boolean}


@pytest.fixture(scope="module")
def unzipped(exported, tmp_path_factory):
    out = {}
    for name in ALL:
        path = str(exported.fmus[name])
        assert has_own_binding(path), "the FMU is not one of this package's FMI 2.0 builds"
        md = read_model_description(path)
        out[name] = (md, extract(path, unzipdir=str(tmp_path_factory.mktemp(name[:-4]))),
                     {v.name: v.valueReference for v in md.modelVariables})
    return out


class Raw:
    """An instance called through the FMI functions directly: every call returns its
    status (fmpy's wrappers raise instead); `messages` holds what the FMU logged."""

    def __init__(self, fmu: FMU2Slave, vr: dict, messages: list):
        self.fmu, self.vr, self.messages = fmu, vr, messages
        self.dll, self.c = fmu.dll, fmu.component
        self.t_s = 0.0   # where the next good step starts

    def setup(self, start_s=0.0, stop_s=None):
        return self.dll.fmi2SetupExperiment(self.c, fmi2False, 0.0, start_s,
                                            fmi2False if stop_s is None else fmi2True,
                                            0.0 if stop_s is None else stop_s)

    def enter(self):
        return self.dll.fmi2EnterInitializationMode(self.c)

    def exit(self):
        return self.dll.fmi2ExitInitializationMode(self.c)

    def terminate(self):
        return self.dll.fmi2Terminate(self.c)

    def step(self, t_s=None, h_s=DT_S):
        t_s = self.t_s if t_s is None else t_s
        status = self.dll.fmi2DoStep(self.c, t_s, h_s, fmi2True)
        if status == fmi2OK:
            self.t_s = t_s + h_s
        return status

    def _vrs(self, names):
        vrs = [self.vr[n] if isinstance(n, str) else n for n in names]
        return (fmi2ValueReference * len(vrs))(*vrs), len(vrs)

    def get(self, kind, *names):
        vrs, n = self._vrs(names)
        values = (_CTYPE[kind] * n)()
        status = getattr(self.dll, f"fmi2Get{kind}")(self.c, vrs, n, values)
        return status, list(values)

    def set(self, kind, name, value):
        vrs, n = self._vrs([name])
        return getattr(self.dll, f"fmi2Set{kind}")(self.c, vrs, n, (_CTYPE[kind] * 1)(value))

    def set_string(self, name, value):
        vrs, n = self._vrs([name])
        return self.dll.fmi2SetString(self.c, vrs, n, (fmi2String * 1)(value.encode()))

    def get_state(self):
        state = fmi2FMUstate()
        return self.dll.fmi2GetFMUstate(self.c, ctypes.byref(state)), state

    def set_state(self, state):
        return self.dll.fmi2SetFMUstate(self.c, state)

    def free_state(self, state):
        return self.dll.fmi2FreeFMUstate(self.c, ctypes.byref(state))

    def to_stepping(self):
        assert self.setup() == fmi2OK
        assert self.enter() == fmi2OK
        assert self.exit() == fmi2OK

    def errors(self, text=""):
        return [m for status, m in self.messages if status == fmi2Error and text in m]


@contextlib.contextmanager
def raw_instance(unzipped, name, logging_on=True):
    md, unzipdir, vr = unzipped[name]
    messages = []
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="misuse")
    cb = logging_callbacks(lambda status, message: messages.append((status, message)))
    fmu.instantiate(callbacks=cb, loggingOn=logging_on)
    raw = Raw(fmu, vr, messages)
    try:
        if name == BUS_FMU:
            assert raw.set_string("log_path", "") == fmi2OK
        yield raw
    finally:
        fmu.freeInstance()
        del cb
        gc.collect()


# --- the table: the state to reach, the call that violates FMI, what the log says, and
# what the instance is afterwards ("usable": it goes on to a good step; "refused": it
# refuses every step, as a terminated instance must) ------------------------------------

def _instantiated(r):
    pass


def _experiment(r):
    assert r.setup() == fmi2OK


def _initialising(r):
    assert r.setup() == fmi2OK
    assert r.enter() == fmi2OK


def _stepping(r):
    r.to_stepping()
    assert r.step() == fmi2OK


def _terminated(r):
    _stepping(r)
    assert r.terminate() == fmi2OK


def _set_parameter(r, name):
    p, kind, value = PARAMETER[name]
    return r.set(kind, p, value)


def _set_input(r, name):
    p, kind, value = INPUT[name]
    return r.set(kind, p, value)


VIOLATIONS = [
    # (id, state, violating call (raw, fmu name) -> status, logged text, afterwards)
    ("doStep before setupExperiment", _instantiated, lambda r, n: r.step(0.0), "not (validly) initialised", "usable"),
    ("doStep after setupExperiment only", _experiment, lambda r, n: r.step(0.0), "not (validly) initialised", "usable"),
    ("doStep in initialisation mode", _initialising, lambda r, n: r.step(0.0), "not (validly) initialised", "usable"),
    ("doStep after terminate", _terminated, lambda r, n: r.step(), "terminated", "refused"),
    ("doStep skipping ahead", _stepping, lambda r, n: r.step(r.t_s + 0.5), "must start where the last one ended", "usable"),
    ("doStep repeating a step", _stepping, lambda r, n: r.step(r.t_s - DT_S), "must start where the last one ended", "usable"),
    ("doStep h = 0", _stepping, lambda r, n: r.step(h_s=0.0), "step_size", "usable"),
    ("doStep h < 0", _stepping, lambda r, n: r.step(h_s=-DT_S), "step_size", "usable"),
    ("doStep h = NaN", _stepping, lambda r, n: r.step(h_s=math.nan), "step_size", "usable"),
    ("doStep h = inf", _stepping, lambda r, n: r.step(h_s=math.inf), "step_size", "usable"),
    ("doStep h = 1e300", _stepping, lambda r, n: r.step(h_s=1e300), "latest time this FMU resolves", "usable"),
    ("doStep t = NaN", _stepping, lambda r, n: r.step(math.nan), "current_time", "usable"),
    ("setupExperiment twice late", _initialising, lambda r, n: r.setup(), "setupExperiment refused", "usable"),
    ("setupExperiment while stepping", _stepping, lambda r, n: r.setup(), "setupExperiment refused", "usable"),
    ("setupExperiment stop before start", _instantiated, lambda r, n: r.setup(1.0, 0.5), "stopTime", "usable"),
    ("setupExperiment start NaN", _instantiated, lambda r, n: r.setup(math.nan), "startTime", "usable"),
    ("enterInitializationMode before setupExperiment", _instantiated, lambda r, n: r.enter(), "setupExperiment first", "usable"),
    ("enterInitializationMode twice", _initialising, lambda r, n: r.enter(), "enterInitializationMode refused", "usable"),
    ("enterInitializationMode while stepping", _stepping, lambda r, n: r.enter(), "enterInitializationMode refused", "usable"),
    ("exitInitializationMode without enter", _experiment, lambda r, n: r.exit(), "exitInitializationMode refused", "usable"),
    ("exitInitializationMode twice", _stepping, lambda r, n: r.exit(), "exitInitializationMode refused", "usable"),
    ("terminate before initialisation", _experiment, lambda r, n: r.terminate(), "terminate refused", "usable"),
    ("terminate in initialisation mode", _initialising, lambda r, n: r.terminate(), "terminate refused", "usable"),
    ("terminate twice", _terminated, lambda r, n: r.terminate(), "terminate refused", "refused"),
    ("set a parameter while stepping", _stepping, lambda r, n: _set_parameter(r, n), "may not be set in stepping", "usable"),
    ("set a parameter after terminate", _terminated, lambda r, n: _set_parameter(r, n), "may not be set in terminated", "refused"),
    ("set an input after terminate", _terminated, lambda r, n: _set_input(r, n), "may not be set in terminated", "refused"),
    ("set an output", _stepping, lambda r, n: r.set("Real", OUTPUT[n][0], 123.0), "may not be set", "usable"),
    ("getReal before initialisation", _instantiated, lambda r, n: r.get("Real", OUTPUT[n][0])[0], "getReal refused", "usable"),
    ("getInteger before initialisation", _experiment, lambda r, n: r.get("Integer", INTEGER[n])[0], "getInteger refused", "usable"),
    ("getReal of an Integer variable", _stepping, lambda r, n: r.get("Real", "frames_rejected" if n != PLANT_FMU else "substeps")[0], "not a Real variable", "usable"),
    ("setInteger of a Real variable", _initialising, lambda r, n: r.set("Integer", OUTPUT[n][0], 1), "not an Integer variable", "usable"),
    ("getReal of an unknown value reference", _stepping, lambda r, n: r.get("Real", UNKNOWN_VR)[0], f"valueReference {UNKNOWN_VR} refused", "usable"),
    ("setReal of an unknown value reference", _initialising, lambda r, n: r.set("Real", UNKNOWN_VR, 1.0), f"valueReference {UNKNOWN_VR} refused", "usable"),
    ("serialize the FMU state", _stepping, lambda r, n: r.dll.fmi2SerializedFMUstateSize(r.c, None, ctypes.byref(ctypes.c_size_t())), "does not serialise its state", "usable"),
    ("cancelStep (not supported)", _stepping, lambda r, n: r.dll.fmi2CancelStep(r.c), "fmi2CancelStep", "usable"),
]


@pytest.mark.parametrize("name", ALL)
@pytest.mark.parametrize("case", VIOLATIONS, ids=[v[0] for v in VIOLATIONS])
def test_every_call_order_violation_is_an_fmi_error(unzipped, name, case):
    _, reach, violate, text, afterwards = case
    with raw_instance(unzipped, name) as r:
        reach(r)
        before = len(r.messages)
        assert violate(r, name) == fmi2Error
        logged = [m for status, m in r.messages[before:] if status == fmi2Error]
        assert logged and any(text in m for m in logged), (text, r.messages[before:])
        # the refused call changed nothing: the instance goes on as it would have
        if afterwards == "usable":
            phase = {_instantiated: 0, _experiment: 1, _initialising: 2}.get(reach, 3)
            if phase < 1:
                assert r.setup() == fmi2OK
            if phase < 2:
                assert r.enter() == fmi2OK
            if phase < 3:
                assert r.exit() == fmi2OK
            assert r.step() == fmi2OK
            assert r.step() == fmi2OK
        else:
            assert r.step() == fmi2Error
            assert r.step(h_s=1.0) == fmi2Error


def test_the_table_holds_at_least_the_fifteen_violations_of_the_issue():
    assert len(VIOLATIONS) >= 15
    assert len({v[0] for v in VIOLATIONS}) == len(VIOLATIONS)


@pytest.mark.parametrize("name", ALL)
def test_with_logging_off_the_status_still_says_error_and_a_refused_call_changes_nothing(unzipped, name):
    out, start = OUTPUT[name]
    p, kind, value = PARAMETER[name]
    with raw_instance(unzipped, name, logging_on=False) as r:
        r.to_stepping()
        status, before = r.get(kind, p)
        assert status == fmi2OK
        assert r.set(kind, p, value) == fmi2Error
        assert r.set("Real", out, 123.0) == fmi2Error
        assert r.get(kind, p) == (fmi2OK, before)
        assert r.get("Real", out) == (fmi2OK, [start])
        # logging off: the FMU says nothing, until the master asks
        assert r.messages == []
        assert r.dll.fmi2SetDebugLogging(r.c, fmi2True, 0, None) == fmi2OK
        assert r.set(kind, p, value) == fmi2Error
        assert len(r.errors("refused")) == 1
        assert r.step() == fmi2OK


@pytest.mark.parametrize("name", ALL)
def test_a_good_run_answers_ok_throughout(unzipped, name):
    with raw_instance(unzipped, name) as r:
        r.to_stepping()
        for _ in range(20):
            assert r.step() in (fmi2OK, fmi2Warning)
        assert r.terminate() == fmi2OK
        assert not r.errors()


@pytest.mark.parametrize("name", ALL)
def test_reset_returns_to_instantiated_and_the_state_machine_starts_again(unzipped, name):
    with raw_instance(unzipped, name) as r:
        r.to_stepping()
        assert r.step() == fmi2OK
        assert r.dll.fmi2Reset(r.c) == fmi2OK
        if name == BUS_FMU:
            assert r.set_string("log_path", "") == fmi2OK
        r.t_s = 0.0
        assert r.step() == fmi2Error
        assert r.errors("not (validly) initialised")
        r.to_stepping()
        assert r.step() == fmi2OK


@pytest.mark.parametrize("name, integers, text", [
    (ECU_FMU, {"vehicle": 0}, "vehicle must be in 1..4"),
    (ECU_FMU, {"vehicle": 5}, "vehicle must be in 1..4"),
    (BUS_FMU, {"bitrate_bps": 5_000_000}, "bitrate_bps: classic CAN runs at 10,000 .. 1,000,000 bit/s"),
    (BUS_FMU, {"tx_queue_depth": 0}, "tx_queue_depth must be >= 1"),
    (PLANT_FMU, {"substeps": 0}, "substeps must be >= 1"),
    (PLANT_FMU, {"substeps": 2 ** 31 - 1}, "substeps must be >= 1 and <= 1000"),
])
def test_bad_parameters_make_exit_initialisation_an_error_until_corrected(unzipped, name, integers, text):
    with raw_instance(unzipped, name) as r:
        assert r.setup() == fmi2OK
        assert r.enter() == fmi2OK
        good = {}
        for k, v in integers.items():
            good[k] = r.get("Integer", k)[1][0]
            assert r.set("Integer", k, v) == fmi2OK
        assert r.exit() == fmi2Error
        assert r.errors(text)
        # still in initialisation mode: no step, and the parameters may be corrected
        assert r.step() == fmi2Error
        for k, v in good.items():
            assert r.set("Integer", k, v) == fmi2OK
        assert r.exit() == fmi2OK
        assert r.step() == fmi2OK


def test_plant_refuses_non_finite_parameters(unzipped):
    with raw_instance(unzipped, PLANT_FMU) as r:
        assert r.setup() == fmi2OK
        assert r.enter() == fmi2OK
        assert r.set("Real", "mass_kg", math.inf) == fmi2OK   # checked where it is used
        assert r.exit() == fmi2Error
        assert r.errors("mass_kg must be finite")


def test_unwritable_log_path_is_an_error(unzipped, tmp_path):
    with raw_instance(unzipped, BUS_FMU) as r:
        assert r.setup() == fmi2OK
        assert r.enter() == fmi2OK
        assert r.set_string("log_path", str(tmp_path / "no" / "such" / "dir" / "bus.log")) == fmi2OK
        assert r.exit() == fmi2Error
        assert r.errors("cannot write log_path")
        assert r.step() == fmi2Error


def test_host_reports_a_refused_initialisation_with_the_fmus_reason(exported):
    from fmu_setm.errors import SimulationError
    from fmu_setm.fmi.host import ExtractedFmu
    with ExtractedFmu(exported.fmus[ECU_FMU]) as fmu:
        inst = fmu.instance("ECU_9")
        try:
            with pytest.raises(SimulationError, match="vehicle must be in 1..4"):
                inst.start({"vehicle": 9})
        finally:
            inst.close()
    gc.collect()


@pytest.mark.parametrize("name", ALL)
def test_a_wrong_guid_is_refused_at_instantiation_with_a_message(unzipped, name):
    """fmi2Instantiate with a GUID that is not the model description's: no instance
    (NULL, which fmpy raises on) and one error line naming both GUIDs; the right GUID
    still instantiates."""
    md, unzipdir, _ = unzipped[name]
    messages = []
    cb = logging_callbacks(lambda status, message: messages.append((status, message)))
    wrong = "{00000000-0000-0000-0000-000000000000}"
    fmu = FMU2Slave(guid=wrong, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="wrong-guid")
    with pytest.raises(Exception, match="instantiate"):
        fmu.instantiate(callbacks=cb, loggingOn=True)
    said = [m for status, m in messages if status == fmi2Error]
    assert len(said) == 1 and wrong in said[0] and md.guid in said[0], messages
    right = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="right-guid")
    right.instantiate(callbacks=cb, loggingOn=True)
    right.freeInstance()
    del cb
    gc.collect()


def _run_bus_briefly(unzipped, name):
    md, unzipdir, vr = unzipped[BUS_FMU]
    messages = []
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName=name)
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
    return [m for _, m in messages]


def test_bus_fmu_writes_no_log_where_nobody_asked_and_says_how_to_get_one(unzipped, tmp_path, monkeypatch):
    """A master that cannot set Strings leaves log_path at its default, empty: nothing is
    written into its working directory, and the FMU's log says how to get the candump log
    (issue 24, item 8). With FMU_SETM_BUS_LOG (relative here) the log goes there, and the
    FMU's log says where."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("FMU_SETM_BUS_LOG", raising=False)
    said = _run_bus_briefly(unzipped, "no-log")
    assert any("no candump log" in m and "FMU_SETM_BUS_LOG" in m for m in said), said
    assert list(tmp_path.iterdir()) == []
    monkeypatch.setenv("FMU_SETM_BUS_LOG", "named/bus.log")
    (tmp_path / "named").mkdir()
    said = _run_bus_briefly(unzipped, "env-log")
    assert any(str(tmp_path / "named" / "bus.log") in m for m in said), said
    assert (tmp_path / "named" / "bus.log").is_file()


def test_fmpy_wrappers_raise_on_the_refused_calls(unzipped):
    """What a master using fmpy's FMU2Slave sees: an FMICallException with fmi2Error."""
    md, unzipdir, vr = unzipped[PLANT_FMU]
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="wrapped")
    fmu.instantiate()
    try:
        with pytest.raises(FMICallException) as exc:
            fmu.doStep(0.0, DT_S)
        assert exc.value.status == fmi2Error
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        with pytest.raises(FMICallException) as exc:
            fmu.setReal([vr["mass_kg"]], [1.0])
        assert exc.value.status == fmi2Error
        fmu.doStep(0.0, DT_S)
        fmu.terminate()
    finally:
        fmu.freeInstance()
        gc.collect()
