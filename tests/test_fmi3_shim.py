"""The FMI 3.0 CS binding (fmu_setm.fmi (fmi3.slave, fmi3.build, shim/fmi3_shim.c)): a Python class built into an FMU whose binary
is the package's own C shim, driven through fmpy's FMU3Slave as any importer would."""

import shutil
import textwrap

import pytest

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None,
                                reason="gcc is needed to compile the FMI 3.0 shim")

fmpy = pytest.importorskip("fmpy")
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402
from fmpy.fmi3 import FMU3Model, FMU3Slave  # noqa: E402
from fmi3_support import Log  # noqa: E402

# An echo: y follows u; bytes received on rx (clock rx_clock, set in Event Mode) are sent
# back on tx (clock tx_clock) by the next DoStep, which then asks for event handling.
ECHO = textwrap.dedent('''
    from fmu_setm.fmi.fmi3.slave import Fmi3Slave, Variable

    class Model(Fmi3Slave):
        DESCRIPTION = "echo for the FMI 3.0 shim test"
        VARIABLES = (
            Variable("time", 0, "Float64", causality="independent"),
            Variable("u", 1, "Float64", causality="input", start=0.0),
            Variable("y", 2, "Float64", causality="output"),
            Variable("rx_clock", 3, "Clock", causality="input"),
            Variable("rx", 4, "Binary", causality="input", clocks=(3,), start=b""),
            Variable("tx_clock", 5, "Clock", causality="output"),
            Variable("tx", 6, "Binary", causality="output", clocks=(5,)),
            Variable("fail", 7, "Boolean", causality="input", start=False),
            Variable("count", 8, "Int32", causality="output", variability="discrete"),
        )

        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.pending = None

        def update_discrete_states(self):
            if self.values[3]:
                self.pending = self.values[4]
            return super().update_discrete_states()

        def do_step(self, current_time_s, step_size_s):
            if self.values[7]:
                raise RuntimeError("boom on purpose")
            self.values[2] = self.values[1]
            self.values[8] += 1
            if self.pending:
                self.values[6] = self.pending
                self.activate_clock(5)
                self.pending = None
            return False, False, False, current_time_s + step_size_s
''')

T, U, Y, RX_CLOCK, RX, TX_CLOCK, TX, FAIL, COUNT = range(9)


@pytest.fixture(scope="module")
def fmu(tmp_path_factory):
    from fmu_setm.fmi.fmi3.build import build_fmu3

    tmp = tmp_path_factory.mktemp("fmi3")
    slave = tmp / "echo.py"
    slave.write_text(ECHO)
    path = build_fmu3(slave, tmp / "Echo.fmu", model_name="Echo",
                      instantiation_token="{6f1c2a3e-0c7d-4e55-9a51-fmusetm00001}")
    unzipped = fmpy.extract(str(path), str(tmp / "unzipped"))
    return path, unzipped


def make(fmu, name="echo", event_mode_used=True):
    path, unzipped = fmu
    md = fmpy.read_model_description(str(path))
    slave = FMU3Slave(guid=md.guid, unzipDirectory=unzipped,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    log = Log()
    slave.instantiate(eventModeUsed=event_mode_used, logMessage=log)
    return slave, log


def initialized(fmu, name="echo"):
    slave, log = make(fmu, name)
    slave.enterInitializationMode(startTime=0.0)
    slave.exitInitializationMode()
    slave.updateDiscreteStates()
    slave.enterStepMode()
    return slave, log


# fmpy 0.3.x wants output Clocks among the InitialUnknowns; FMI 3.0 leaves them out (a
# clock has no value to initialise, and later fmpy versions agree), so does the builder.
FMPY_03_CLOCK_FALSE_POSITIVE = (
    "ModelStructure/InitialUnknowns does not contain the expected set of variables."
    " Expected {count, tx_clock, y} but was {count, y}.")


def test_validates_with_binary_and_clocks(fmu):
    path, _ = fmu
    assert [p for p in validate_fmu(str(path)) if p != FMPY_03_CLOCK_FALSE_POSITIVE] == []
    md = fmpy.read_model_description(str(path))
    types = {v.name: v.type for v in md.modelVariables}
    assert types["rx"] == "Binary" and types["tx_clock"] == "Clock"
    assert md.coSimulation.hasEventMode


def test_step_values(fmu):
    slave, _ = initialized(fmu)
    slave.setFloat64([U], [2.5])
    event, terminate, early, last_s = slave.doStep(0.0, 0.1)
    assert (event, terminate, early) == (False, False, False)
    assert last_s == pytest.approx(0.1)
    assert slave.getFloat64([Y]) == [2.5]
    assert slave.getInt32([COUNT]) == [1]
    slave.terminate()
    slave.freeInstance()


def test_binary_and_clock_round_trip(fmu):
    slave, _ = initialized(fmu)
    frame = bytes(range(8)) + b"\x00\xff"
    slave.enterEventMode()
    slave.setClock([RX_CLOCK], [True])
    slave.setBinary([RX], [frame])
    slave.updateDiscreteStates()
    slave.enterStepMode()
    event, *_ = slave.doStep(0.0, 0.1)
    assert event is True
    slave.enterEventMode()
    assert slave.getClock([TX_CLOCK]) == [True]
    assert slave.getClock([TX_CLOCK]) == [False]  # an output clock ticks once
    assert slave.getBinary([TX]) == [frame]
    slave.updateDiscreteStates()
    slave.enterStepMode()
    event, *_ = slave.doStep(0.1, 0.1)
    assert event is False
    slave.freeInstance()


def test_misuse_is_fmi3_error_with_a_message(fmu):
    slave, log = make(fmu)
    with pytest.raises(FMICallException):
        slave.doStep(0.0, 0.1)
    assert "fmi3DoStep is not allowed in Instantiated" in log.text()
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    slave.enterStepMode()
    with pytest.raises(FMICallException):
        slave.setFloat64([Y], [1.0])  # an output
    assert "y (causality output) cannot be set" in log.text()
    with pytest.raises(FMICallException):
        slave.setBinary([RX], [b"x"])  # clocked: Event Mode only
    assert "clocked variable rx" in log.text()
    with pytest.raises(FMICallException):
        slave.getFloat64([99])
    assert "unknown value reference 99" in log.text()
    with pytest.raises(FMICallException):
        slave.getFMUState()
    assert "not supported" in log.text()
    slave.freeInstance()


def test_python_exception_is_fmi3_error(fmu):
    slave, log = initialized(fmu)
    slave.setBoolean([FAIL], [True])
    with pytest.raises(FMICallException):
        slave.doStep(0.0, 0.1)
    assert "fmi3DoStep: RuntimeError: boom on purpose" in log.text()
    slave.setBoolean([FAIL], [False])  # the instance survives
    slave.doStep(0.0, 0.1)
    slave.freeInstance()


def test_wrong_token_fails_instantiation(fmu):
    path, unzipped = fmu
    md = fmpy.read_model_description(str(path))
    slave = FMU3Slave(guid="{not-this-fmu}", unzipDirectory=unzipped,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="x")
    log = Log()
    with pytest.raises(Exception, match="Failed to instantiate"):
        slave.instantiate(logMessage=log)
    assert "instantiationToken" in log.text()


def test_two_instances_keep_separate_state(fmu):
    a, _ = initialized(fmu, "a")
    b, _ = initialized(fmu, "b")
    a.setFloat64([U], [1.0])
    b.setFloat64([U], [-7.0])
    a.doStep(0.0, 0.1)
    a.doStep(0.1, 0.1)
    b.doStep(0.0, 0.1)
    assert a.getFloat64([Y]) == [1.0] and b.getFloat64([Y]) == [-7.0]
    assert a.getInt32([COUNT]) == [2] and b.getInt32([COUNT]) == [1]
    a.freeInstance()
    assert b.getInt32([COUNT]) == [1]
    b.freeInstance()


def test_reset_restores_start_values(fmu):
    slave, _ = initialized(fmu)
    slave.setFloat64([U], [3.0])
    slave.doStep(0.0, 0.1)
    slave.reset()
    assert slave.getFloat64([U]) == [0.0] and slave.getInt32([COUNT]) == [0]
    slave.enterInitializationMode()  # allowed again: reset went back to Instantiated
    slave.freeInstance()


def test_model_exchange_is_refused_with_a_message(fmu):
    path, unzipped = fmu
    md = fmpy.read_model_description(str(path))
    model = FMU3Model(guid=md.guid, unzipDirectory=unzipped,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="me")
    log = Log()
    with pytest.raises(Exception, match="Failed to instantiate"):
        model.instantiate(logMessage=log)
    assert "Co-Simulation only" in log.text()


def test_set_binary_with_wrong_arguments_is_fmi3_error_not_a_crash(fmu):
    """fmi3SetBinary called as a careless C importer might: NULL sizes or values, a
    count that does not match, a size no buffer has. Each is fmi3Error with a log line,
    nothing is read from the pointers, and the instance goes on."""
    import ctypes

    from fmpy.fmi3 import fmi3Binary, fmi3ValueReference
    slave, log = initialized(fmu)
    slave.enterEventMode()
    slave.setClock([RX_CLOCK], [True])
    f = slave.dll.fmi3SetBinary
    vrs = (fmi3ValueReference * 1)(RX)
    data = b"\x01\x02\x03"
    values = (fmi3Binary * 1)(ctypes.cast(ctypes.c_char_p(data), fmi3Binary))
    sizes = (ctypes.c_size_t * 1)(len(data))
    huge = (ctypes.c_size_t * 1)(1 << 40)
    for args, text in (((vrs, 1, None, values, 1), "must not be NULL"),
                       ((vrs, 1, sizes, None, 1), "must not be NULL"),
                       ((vrs, 1, sizes, values, 2), "nValues != nValueReferences"),
                       ((vrs, 1, huge, values, 1), "is over the")):
        assert f(slave.component, *args) == 3, text   # fmi3Error
        assert text in log.text(), text
    assert f(slave.component, vrs, 1, sizes, values, 1) == 0   # and a right call works after
    slave.updateDiscreteStates()
    slave.enterStepMode()
    event, *_ = slave.doStep(0.0, 0.1)
    assert event
    slave.enterEventMode()
    assert slave.getClock([TX_CLOCK]) == [True] and slave.getBinary([TX]) == [data]
    slave.freeInstance()
