"""The FMI 2.0 slave base of the package's FMUs: the plant, the ECU and the bus.

Two layers. `Fmi2Slave` is what the package's FMI 2.0 binary (fmu_setm/fmi/shim/fmi2_shim.c)
drives: the variables a slave declares, its log, and the `_fmi2_*` methods the shim calls,
each answering the call's FMI status (the worst status the slave logged during the call,
at most fmi2Error). A Python exception the shim answers with fmi2Error and a log line;
the instance stays usable. `GuardedSlave` on top of it holds the rules, the same in the
three FMUs:

- The FMI 2.0 co-simulation state machine: instantiated -> setupExperiment ->
  enterInitializationMode -> exitInitializationMode -> doStep ... -> terminate, as the
  state table of models/fmi_states.py (FMI2, shared with the FMI 3.0 slaves) has it,
  consulted for every call that depends on the state. A call in a state where the table
  does not allow it is an fmi2Error and changes nothing: doStep before
  exitInitializationMode or after terminate, setupExperiment or enterInitializationMode
  twice or late (enterInitializationMode also waits for setupExperiment),
  exitInitializationMode outside initialisation, terminate before initialisation or
  twice, any get before enterInitializationMode, any set after terminate. Parameters
  may be set until exitInitializationMode, inputs until terminate, outputs never; a
  value of the wrong type or an unknown value reference is an fmi2Error. Values are
  checked where they are used: parameters (finite, in range) by
  exitInitializationMode, which stays in initialisation mode when it refuses them (the
  master may correct them and call it again); Real inputs (finite: not NaN, not
  infinite) by every doStep.
- doStep(t, h) is an fmi2Error and changes nothing unless t and h are finite, h > 0,
  t + h <= TIME_LIMIT_S (below it the time still resolves COMMUNICATION_TOLERANCE_S) and
  t is where the last step ended, within COMMUNICATION_TOLERANCE_S (the start time
  before the first step; a co-simulation step must start where the last one ended).
- A step whose outputs would come out non-finite (or, in the plant, one beyond the
  integration's stability limit) answers fmi2Discard (the plant: its state stays at t,
  and a shorter step may be tried) or, where the step cannot be taken
  back (the ECU and the bus: their frames are out), fmi2Error with the outputs as they
  were before it; such an instance refuses every further step, until setFMUstate
  restores an earlier state or fmi2Reset.
- Every refused call leaves the instance as it was and usable: FMI 2.0 lets a master
  stop after an fmi2Error, these FMUs do not require it.
- getFMUstate / setFMUstate: an FMU with CAN_GET_AND_SET_STATE keeps a deep copy of its
  whole Python state (the state machine, the time, the physics or the controller, every
  variable) and restores it exactly; one without declares canGetAndSetFMUstate="false"
  and answers both with fmi2Error (setFMUstate changes nothing).
- fmi2Reset gives a new slave object, as fmi2Instantiate made it.

Standard library only: nothing of fmu_setm. The plant FMU carries a copy of this file and
one of models/fmi_states.py in its resources (under the names fmu_setm.fmi.build gives
them), so that it runs without this package.
"""

from __future__ import annotations

import copy
import enum
import importlib
import math

# the name of the state table's copy beside this file's copy in the plant FMU's
# resources (fmu_setm.fmi.build bundles it under this name)
BUNDLED_STATES_MODULE = "fmu_setm_plant_states"

if __package__:
    from . import fmi_states as _states
else:   # the plant FMU's copy, a top-level module: the table's copy is beside it
    _states = importlib.import_module(BUNDLED_STATES_MODULE)
FMI2 = _states.FMI2


class Fmi2Status(enum.IntEnum):
    ok = 0
    warning = 1
    discard = 2
    error = 3
    fatal = 4


class Fmi2Causality(enum.Enum):
    parameter = 0
    calculatedParameter = 1
    input = 2
    output = 3
    local = 4


class Fmi2Initial(enum.Enum):
    exact = 0
    approx = 1
    calculated = 2


class Fmi2Variability(enum.Enum):
    constant = 0
    fixed = 1
    tunable = 2
    discrete = 3
    continuous = 4


class ScalarVariable:
    """One scalar variable of the model description; value_reference is given by
    Fmi2Slave.register_variable, the value lives in the slave's attribute `name`."""

    TYPE = ""

    def __init__(self, name: str, causality=None, variability=None, initial=None, description=None,
                 start=None):
        self.name = name
        self.causality = causality
        self.variability = variability
        self.initial = initial
        self.description = description
        self.start = start
        self.value_reference = None

    def requires_start(self) -> bool:
        """FMI 2.0: a start value for initial exact or approx, inputs, parameters, constants."""
        return (self.initial in (Fmi2Initial.exact, Fmi2Initial.approx)
                or self.causality in (Fmi2Causality.input, Fmi2Causality.parameter)
                or self.variability == Fmi2Variability.constant)


class Real(ScalarVariable):
    TYPE = "Real"


class Integer(ScalarVariable):
    TYPE = "Integer"


class Boolean(ScalarVariable):
    TYPE = "Boolean"


class String(ScalarVariable):
    TYPE = "String"


class DefaultExperiment:
    """The model description's DefaultExperiment [s]; None leaves an attribute out."""

    def __init__(self, start_time=None, stop_time=None, step_size=None, tolerance=None):
        self.start_time = start_time
        self.stop_time = stop_time
        self.step_size = step_size
        self.tolerance = tolerance


_OK, _DISCARD, _ERROR = int(Fmi2Status.ok), int(Fmi2Status.discard), int(Fmi2Status.error)
# fmi2StatusKind (fmi2FunctionTypes.h)
_DO_STEP_STATUS, _PENDING_STATUS, _LAST_SUCCESSFUL_TIME, _TERMINATED = 0, 1, 2, 3


class Fmi2Slave:
    """An FMI 2.0 co-simulation slave as the package's binary drives it.

    Subclasses declare variables with register_variable (the value reference is the
    order of declaration), set author, description and default_experiment for the model
    description, and override the hooks: setup_experiment, enter_initialization_mode,
    exit_initialization_mode, do_step (-> bool: False is at least fmi2Discard),
    terminate, get_*/set_* (lists of values by value reference), _get_fmu_state and
    _set_fmu_state (a state object or None when refused), last_successful_time_s. A hook
    decides its call's status by what it logs (log(text, status)); an exception is
    fmi2Error.
    """

    log_categories = {
        "logStatusWarning": "Log messages with fmi2Warning status.",
        "logStatusDiscard": "Log messages with fmi2Discard status.",
        "logStatusError": "Log messages with fmi2Error status.",
        "logStatusFatal": "Log messages with fmi2Fatal status.",
        "logAll": "Log all messages.",
    }

    def __init__(self, instance_name="", resources=None, visible=False, logging_on=False, **_ignored):
        self.vars = {}
        self.instance_name = instance_name
        self.resources = resources
        self.visible = bool(visible)
        self._fmi2_kwargs = {"instance_name": instance_name, "resources": resources, "visible": visible,
                             "logging_on": logging_on}
        # set by the binary: logger(status, category, message) into the importer's log
        self.logger = None
        self._worst = _OK
        self.author = None
        self.license = None
        self.version = None
        self.copyright = None
        self.modelName = type(self).__name__
        self.description = None
        self.default_experiment = None

    def register_variable(self, var: ScalarVariable, nested: bool = False) -> None:
        var.value_reference = len(self.vars)
        self.vars[var.value_reference] = var

    def log(self, msg: str, status=Fmi2Status.ok, category=None) -> None:
        """A message for the importer's log; its status is the least status of the call."""
        status = int(status)
        if status > self._worst:
            self._worst = status
        if category is None:
            category = f"logStatus{Fmi2Status(status).name.capitalize()}"
            if category not in self.log_categories:
                category = "logAll"
        if self.logger is not None:
            self.logger(status, category, str(msg))

    # --- hooks -------------------------------------------------------------------------

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        pass

    def enter_initialization_mode(self):
        pass

    def exit_initialization_mode(self):
        pass

    def do_step(self, current_time, step_size) -> bool:
        return True

    def terminate(self):
        pass

    def free(self):
        """The importer frees the instance (or fmi2Reset replaces it)."""

    def last_successful_time_s(self) -> float:
        return math.nan

    def _get_fmu_state(self):
        self.log("getFMUstate refused: this FMU cannot restore its state "
                 "(canGetAndSetFMUstate=\"false\")", Fmi2Status.error)
        return None

    def _set_fmu_state(self, state):
        self.log("setFMUstate refused: this FMU cannot restore its state "
                 "(canGetAndSetFMUstate=\"false\"); nothing changed", Fmi2Status.error)

    # --- what the binary calls: each answers its status --------------------------------

    def _settle(self) -> int:
        worst, self._worst = self._worst, _OK
        return worst if worst < _ERROR else _ERROR

    def _fmi2_set_debug_logging(self, logging_on, categories):
        self._worst = _OK
        return _OK

    def _fmi2_setup_experiment(self, tolerance, start_time, stop_time):
        self._worst = _OK
        self.setup_experiment(start_time, stop_time, tolerance)
        return self._settle()

    def _fmi2_enter_initialization_mode(self):
        self._worst = _OK
        self.enter_initialization_mode()
        return self._settle()

    def _fmi2_exit_initialization_mode(self):
        self._worst = _OK
        self.exit_initialization_mode()
        return self._settle()

    def _fmi2_terminate(self):
        self._worst = _OK
        self.terminate()
        return self._settle()

    def _fmi2_reset(self):
        """(status, the slave from now on): a new one, as fmi2Instantiate made it."""
        self._worst = _OK
        fresh = type(self)(**self._fmi2_kwargs)
        return self._settle(), fresh

    def _fmi2_do_step(self, current_time, step_size, no_set_fmu_state_prior):
        self._worst = _OK
        taken = self.do_step(current_time, step_size)
        worst, self._worst = self._worst, _OK
        if not taken and worst < _DISCARD:
            worst = _DISCARD
        return worst if worst < _ERROR else _ERROR

    def _fmi2_get_real(self, vrs):
        self._worst = _OK
        values = self.get_real(vrs)
        return self._settle(), values

    def _fmi2_get_integer(self, vrs):
        self._worst = _OK
        values = self.get_integer(vrs)
        return self._settle(), values

    def _fmi2_get_boolean(self, vrs):
        self._worst = _OK
        values = self.get_boolean(vrs)
        return self._settle(), values

    def _fmi2_get_string(self, vrs):
        self._worst = _OK
        values = self.get_string(vrs)
        return self._settle(), values

    def _fmi2_set_real(self, vrs, values):
        self._worst = _OK
        self.set_real(vrs, values)
        return self._settle()

    def _fmi2_set_integer(self, vrs, values):
        self._worst = _OK
        self.set_integer(vrs, values)
        return self._settle()

    def _fmi2_set_boolean(self, vrs, values):
        self._worst = _OK
        self.set_boolean(vrs, values)
        return self._settle()

    def _fmi2_set_string(self, vrs, values):
        self._worst = _OK
        self.set_string(vrs, values)
        return self._settle()

    def _fmi2_get_fmu_state(self):
        self._worst = _OK
        state = self._get_fmu_state()
        status = self._settle()
        return (status if state is not None else _ERROR), state

    def _fmi2_set_fmu_state(self, state):
        self._worst = _OK
        self._set_fmu_state(state)
        return self._settle()

    def _fmi2_get_status(self, function, type_name, kind):
        """(status, value) of fmi2Get<type>Status(kind): the one pair FMI 2.0 defines for
        each type, of an FMU whose doStep never answers fmi2Pending."""
        self._worst = _OK
        if type_name == "real" and kind == _LAST_SUCCESSFUL_TIME:
            return _OK, float(self.last_successful_time_s())
        if type_name == "boolean" and kind == _TERMINATED:
            return _OK, False   # these FMUs never ask the master to end the simulation
        why = ("doStep never answers fmi2Pending" if kind in (_DO_STEP_STATUS, _PENDING_STATUS) else
               "FMI 2.0 defines no such status for this function")
        self.log(f"{function}({kind}) refused: {why}", Fmi2Status.error)
        return _ERROR, None

    def _fmi2_free_instance(self):
        self.free()
        return _OK


# How far a step's currentCommunicationPoint may be from where the last step ended [s];
# masters that count t = k * h and those that add h agree to a few units in the last place
COMMUNICATION_TOLERANCE_S = 1e-9
# The latest simulation time a step may reach [s]: up to 2**20 s (12 days) the time's
# resolution (one unit in the last place, <= 2.3e-10 s) stays below a quarter of the
# tolerance, and every step of at least the tolerance advances the time
TIME_LIMIT_S = float(2 ** 20)

_isfinite = math.isfinite
_REFUSED = {Real: math.nan, Integer: 0, Boolean: False, String: ""}
_CALL = {Real: "Real", Integer: "Integer", Boolean: "Boolean", String: "String"}
_A = {Real: "a Real", Integer: "an Integer", Boolean: "a Boolean", String: "a String"}
_INT32 = 1 << 32

# what the binding and the class set up once and a state never carries: kept by
# reference through getFMUstate / setFMUstate (logger is the binary's, _worst the status
# of the call under way)
_SHARED = frozenset({"vars", "logger", "_worst", "_fmi2_kwargs", "instance_name", "resources", "visible",
                     "author", "license", "version", "copyright", "modelName", "description",
                     "default_experiment", "_names", "_parameters", "_inputs", "_real_outputs",
                     "_real_inputs"})


def int32(value: int) -> int:
    """value wrapped into a signed 32-bit FMI Integer (a running count wraps, as the
    frame inputs' counts are read, modulo 2**32)."""
    value = int(value) % _INT32
    return value - _INT32 if value >= 1 << 31 else value


class FmuState:
    """What getFMUstate hands the master: a deep copy of the instance's own state."""

    __slots__ = ("owner_class", "values")

    def __init__(self, owner_class, values):
        self.owner_class = owner_class
        self.values = values


class GuardedSlave(Fmi2Slave):
    """Variables by kind with what FMI allows to be set when, the FMI state machine, a
    guarded doStep and the FMU state (see the module docstring).

    Subclasses declare variables with `add`, check parameters in `_initialise()`
    (returning a list of problems), advance in `_step(t_s, h_s) -> bool` (False: the step
    was not taken, fmi2Discard, the subclass has logged why), and close files in
    `_finish()`. CHECKS_OWN_OUTPUTS spares the generic check of the Real outputs after
    each step (and the copy of them before it) where `_step` checks them itself and
    never raises. CAN_GET_AND_SET_STATE must match the FMU's canGetAndSetFMUstate;
    STATE_SHARED names further attributes kept by reference in a state (immutable
    objects, and anything shared with them: the scenario, a frame codec).
    """

    CAN_GET_AND_SET_STATE = False
    STATE_SHARED: frozenset = frozenset()
    # True: _step itself never leaves a non-finite output (it checks before it commits)
    CHECKS_OWN_OUTPUTS = False

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._names = {Real: {}, Integer: {}, Boolean: {}, String: {}}
        self._parameters = {Real: {}, Integer: {}, Boolean: {}, String: {}}
        self._inputs = {Real: {}, Integer: {}, Boolean: {}, String: {}}
        self._real_outputs = []
        self._real_inputs = []
        self._experiment_set = False
        self._start_time_s = 0.0
        self._time_s = 0.0
        self._failed = ""
        self._enter(FMI2.start)

    def add(self, kind, name: str, start, causality, text: str, variability=None, initial=None) -> int:
        if variability is None:
            continuous = kind is Real and causality != Fmi2Causality.parameter
            variability = (Fmi2Variability.continuous if continuous else
                           Fmi2Variability.fixed if causality == Fmi2Causality.parameter else
                           Fmi2Variability.discrete)
        if initial is None and causality == Fmi2Causality.output:
            # fmpy validate wants outputs' initial values declared
            initial = Fmi2Initial.exact
        setattr(self, name, start)
        var = kind(name, causality=causality, variability=variability, initial=initial,
                   description=text)
        self.register_variable(var, nested=False)
        vr = var.value_reference
        self._names[kind][vr] = name
        if causality == Fmi2Causality.parameter:
            self._parameters[kind][vr] = name
        elif causality == Fmi2Causality.input:
            self._inputs[kind][vr] = name
        elif causality == Fmi2Causality.output and kind is Real:
            self._real_outputs.append(name)
        if causality == Fmi2Causality.input and kind is Real:
            self._real_inputs.append(name)
        if self._may_set(causality, self._phase):
            # masters set parameters before enterInitializationMode as well as in it
            self._settable[kind][vr] = name
        return vr

    # --- FMI life cycle: the state table's (models/fmi_states.py) ------------------------

    @staticmethod
    def _may_set(causality, state) -> bool:
        """Whether a variable of this causality may be set in state: any (an input) by
        the table's "set", a parameter by its "setFixed" too; outputs never."""
        if causality not in (Fmi2Causality.parameter, Fmi2Causality.input):
            return False
        return FMI2.allows("set", state) and (causality != Fmi2Causality.parameter
                                              or FMI2.allows("setFixed", state))

    def _enter(self, state) -> None:
        """Into state: what may be read, set and stepped there, looked up once here so
        that the calls of every step (doStep, the gets and sets) need no table."""
        self._phase = state
        self._readable = FMI2.allows("get", state)
        parameters = self._may_set(Fmi2Causality.parameter, state)
        inputs = self._may_set(Fmi2Causality.input, state)
        self._settable = {k: {**(self._parameters[k] if parameters else {}),
                              **(self._inputs[k] if inputs else {})} for k in self._names}
        # a step that failed stops the stepping until setFMUstate or fmi2Reset (_fail)
        self._can_step = FMI2.allows("doStep", state) and not self._failed

    def _out_of_order(self, call: str) -> bool:
        """Log and return True when the table does not allow `call` in the current state."""
        why = FMI2.refusal(call, self._phase)
        if why:
            self.log(why, Fmi2Status.error)
        return bool(why)

    def _fmi2_reset(self):
        """The new slave in the state the table says fmi2Reset leads to."""
        self._worst = _OK
        if self._out_of_order("reset"):
            return self._settle(), self
        status, fresh = super()._fmi2_reset()
        fresh._enter(FMI2.after("reset", self._phase))
        return status, fresh

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        if self._out_of_order("setupExperiment"):
            return
        if not -TIME_LIMIT_S <= start_time <= TIME_LIMIT_S:   # NaN fails too
            self.log(f"setupExperiment refused: startTime must be finite and within "
                     f"+-{TIME_LIMIT_S:g} s, got {start_time!r}", Fmi2Status.error)
            return
        if stop_time is not None and not stop_time >= start_time:
            self.log(f"setupExperiment refused: stopTime {stop_time!r} is before startTime "
                     f"{start_time!r}", Fmi2Status.error)
            return
        self._start_time_s = self._time_s = float(start_time)
        self._experiment_set = True
        self._enter(FMI2.after("setupExperiment", self._phase))

    def enter_initialization_mode(self):
        if self._out_of_order("enterInitializationMode"):
            return
        if not self._experiment_set:
            self.log("enterInitializationMode refused: call setupExperiment first", Fmi2Status.error)
            return
        self._enter(FMI2.after("enterInitializationMode", self._phase))

    def exit_initialization_mode(self):
        if self._out_of_order("exitInitializationMode"):
            return
        try:
            problems = self._initialise()
        except Exception as err:  # a bug, but see the module docstring: it must not escape
            problems = [repr(err)]
        if problems:
            self.log("exitInitializationMode refused: " + "; ".join(problems)
                     + "; still in initialisation mode: correct the parameters and call "
                     "it again", Fmi2Status.error)
            return
        self._time_s = self._start_time_s
        self._failed = ""
        self._enter(FMI2.after("exitInitializationMode", self._phase))

    def do_step(self, current_time, step_size):
        t_s, h_s = current_time, step_size
        # every check of _step_refused (NaN fails each comparison); the reasons are spelled
        # out only for a refused step
        d = t_s - self._time_s
        if (self._can_step and h_s > 0.0 and t_s + h_s <= TIME_LIMIT_S and t_s + h_s > t_s
                and -COMMUNICATION_TOLERANCE_S <= d <= COMMUNICATION_TOLERANCE_S):
            for name in self._real_inputs:
                if not _isfinite(getattr(self, name)):
                    break
            else:
                if self.CHECKS_OWN_OUTPUTS:
                    return self._checked_step(t_s, h_s)
                return self._guarded_step(t_s, h_s)
        self.log(f"doStep at t={current_time!r} with h={step_size!r} refused: "
                 f"{self._step_refused(t_s, h_s)}", Fmi2Status.error)
        return False

    def _checked_step(self, t_s, h_s):
        try:
            taken = self._step(t_s, h_s)
        except Exception as err:
            self._fail(t_s, (), f"failed: {err!r}")
            return False
        if taken:
            self._time_s = t_s + h_s
        return taken

    def _guarded_step(self, t_s, h_s):
        before = [getattr(self, name) for name in self._real_outputs]
        try:
            taken = bool(self._step(t_s, h_s))
        except Exception as err:
            self._fail(t_s, before, f"failed: {err!r}")
            return False
        if not taken:
            return False
        bad = [name for name in self._real_outputs if not _isfinite(getattr(self, name))]
        if bad:
            self._fail(t_s, before, "its outputs came out non-finite: " + ", ".join(
                f"{name}={getattr(self, name)!r}" for name in bad))
            return False
        self._time_s = t_s + h_s
        return True

    def _step_refused(self, t, h) -> str:
        if not FMI2.allows("doStep", self._phase):
            return ("the instance is terminated" if self._phase is _states.TERMINATED else
                    "the instance is not (validly) initialised") + (
                f": not allowed in {FMI2.name(self._phase)}, doStep follows a successful "
                "exitInitializationMode and precedes terminate")
        if self._failed:
            return (f"an earlier step failed ({self._failed}); setFMUstate to an earlier state "
                    "or fmi2Reset first")
        if not math.isfinite(t):
            return f"current_time (currentCommunicationPoint) must be finite, got {t!r}"
        if not (h > 0.0 and math.isfinite(h)):
            return f"step_size (communicationStepSize) must be finite and > 0, got {h!r}"
        if not t + h <= TIME_LIMIT_S:
            return f"the step would end after {TIME_LIMIT_S:g} s, the latest time this FMU resolves"
        if not t + h > t:
            return "communicationStepSize is below the time's resolution at this time"
        if abs(t - self._time_s) > COMMUNICATION_TOLERANCE_S:
            return (f"the step must start where the last one ended, t={self._time_s!r} "
                    f"(within {COMMUNICATION_TOLERANCE_S:g} s)")
        for name in self._real_inputs:
            value = getattr(self, name)
            if not math.isfinite(value):
                return f"input {name} is {value!r}: a Real input must be finite (not NaN or infinite)"
        return "no reason found (a bug)"

    def _fail(self, t_s, before, why):
        for name, value in zip(self._real_outputs, before):
            setattr(self, name, value)
        self._failed = f"doStep at t={t_s!r}: {why}"
        self._can_step = False
        self.log(self._failed + "; the outputs are those before it and every further step "
                 "is refused", Fmi2Status.error)

    def terminate(self):
        if self._out_of_order("terminate"):
            return
        self._enter(FMI2.after("terminate", self._phase))
        try:
            self._finish()
        except Exception as err:
            self.log(f"terminate: {err!r}", Fmi2Status.error)

    def free(self):
        # freed without terminate (libcosim, a master that stops early): what _finish
        # writes (the bus's log, its report) is written all the same
        if FMI2.began(self._phase):
            self._enter(FMI2.after("terminate", self._phase))
            try:
                self._finish()
            except Exception as err:
                self.log(f"freeInstance: {err!r}", Fmi2Status.error)

    def last_successful_time_s(self) -> float:
        """Where the last step taken ended (the start time before the first)."""
        return self._time_s

    def _initialise(self) -> list[str]:
        return []

    def _step(self, t_s: float, h_s: float) -> bool:
        return True

    def _finish(self) -> None:
        pass

    # --- FMU state ---------------------------------------------------------------------

    def _state_memo(self) -> dict:
        shared = _SHARED | self.STATE_SHARED
        return {id(v): v for k, v in self.__dict__.items() if k in shared}

    def _get_fmu_state(self):
        if not self.CAN_GET_AND_SET_STATE:
            self.log("getFMUstate refused: this FMU cannot restore its state "
                     "(canGetAndSetFMUstate=\"false\")", Fmi2Status.error)
            return None
        shared = _SHARED | self.STATE_SHARED
        try:
            values = copy.deepcopy({k: v for k, v in self.__dict__.items() if k not in shared},
                                   self._state_memo())
        except Exception as err:
            self.log(f"getFMUstate failed: {err!r}", Fmi2Status.error)
            return None
        return FmuState(type(self), values)

    def _set_fmu_state(self, state):
        if not self.CAN_GET_AND_SET_STATE:
            self.log("setFMUstate refused: this FMU cannot restore its state "
                     "(canGetAndSetFMUstate=\"false\"); nothing changed", Fmi2Status.error)
            return
        if not isinstance(state, FmuState) or state.owner_class is not type(self):
            self.log("setFMUstate refused: not a state of this FMU; nothing changed", Fmi2Status.error)
            return
        shared = _SHARED | self.STATE_SHARED
        try:
            # copied again, so that one state can be set any number of times
            values = copy.deepcopy(state.values, self._state_memo())
        except Exception as err:
            self.log(f"setFMUstate failed: {err!r}; nothing changed", Fmi2Status.error)
            return
        for k in [k for k in self.__dict__ if k not in shared and k not in values]:
            del self.__dict__[k]
        self.__dict__.update(values)

    # --- variable access ---------------------------------------------------------------

    def _get(self, kind, vrs):
        if not self._readable:
            self.log(FMI2.refusal("get", self._phase, shown=f"get{_CALL[kind]}"), Fmi2Status.error)
            return [_REFUSED[kind]] * len(vrs)
        names = self._names[kind]
        try:
            return [getattr(self, names[vr]) for vr in vrs]
        except KeyError:
            return [getattr(self, names[vr]) if vr in names
                    else self._refuse(f"get{_CALL[kind]}", vr, f"not {_A[kind]} variable",
                                      _REFUSED[kind]) for vr in vrs]

    def _set(self, kind, vrs, values, convert):
        names = self._settable[kind]
        for vr, value in zip(vrs, values):
            name = names.get(vr)
            if name is None:
                why = (f"not {_A[kind]} variable" if vr not in self._names[kind] else
                       f"may not be set in {FMI2.name(self._phase)}: outputs never, parameters only before "
                       "exitInitializationMode, inputs until terminate")
                self._refuse(f"set{_CALL[kind]}", vr, why)
            else:
                setattr(self, name, convert(value))

    def get_real(self, vrs):
        return self._get(Real, vrs)

    def get_integer(self, vrs):
        return self._get(Integer, vrs)

    def get_boolean(self, vrs):
        return self._get(Boolean, vrs)

    def get_string(self, vrs):
        return self._get(String, vrs)

    def set_real(self, vrs, values):
        self._set(Real, vrs, values, float)

    def set_integer(self, vrs, values):
        self._set(Integer, vrs, values, int)

    def set_boolean(self, vrs, values):
        self._set(Boolean, vrs, values, bool)

    def set_string(self, vrs, values):
        self._set(String, vrs, values, str)

    def _refuse(self, call, vr, why, result=None):
        var = self.vars.get(vr)
        name = f" ({var.name})" if var is not None else ""
        self.log(f"{call}: valueReference {vr}{name} refused: {why}", Fmi2Status.error)
        return result
