"""The FMI 2.0 slave base of the controller and bus FMUs (pythonfmu).

Nothing here may raise into pythonfmu: pythonfmu 0.7 answers a Python exception with
fmi2Fatal and releases the instance's Python objects without forgetting them, so the
next call on the instance, or freeInstance, releases them again and the host interpreter
crashes later, far from the cause. Misuse is therefore logged as an fmi2Error message
and refused (the value stays, the getter answers NaN / 0 / False / ""), and doStep, the
one call whose status a pythonfmu slave controls, answers fmi2Discard and does not
advance. The plant FMU has the same rules written out on its own, because it must run
without this package. Standard library and pythonfmu only: nothing of fmu_setm.
"""

from __future__ import annotations

import math
import sys

from pythonfmu import Boolean, Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status

_INF = math.inf
_REFUSED = {Real: math.nan, Integer: 0, Boolean: False, String: ""}
_CALL = {Real: "Real", Integer: "Integer", Boolean: "Boolean", String: "String"}


def forget_repeated_sys_path_entry(resources) -> None:
    """pythonfmu puts the resources folder at the front of sys.path on every
    instantiate; many instances (or instantiate/free cycles) of one FMU would grow
    sys.path without bound. Keep the first entry of it only."""
    if not resources:
        return
    resources = str(resources)
    if sys.path.count(resources) > 1:
        first = sys.path.index(resources)
        sys.path[:] = sys.path[:first + 1] + [p for p in sys.path[first + 1:] if p != resources]


class GuardedSlave(Fmi2Slave):
    """Variables by kind, with what FMI allows to be set when; a guarded doStep.

    Subclasses declare variables with `add`, check parameters in `_initialise()`
    (returning a list of problems), advance in `_step(t_s, h_s) -> bool`, and close
    files in `_finish()`.
    """

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        forget_repeated_sys_path_entry(self.resources)
        self._names = {Real: {}, Integer: {}, Boolean: {}, String: {}}
        self._parameters = {Real: {}, Integer: {}, Boolean: {}, String: {}}
        self._inputs = {Real: {}, Integer: {}, Boolean: {}, String: {}}
        self._settable = self._parameters_and_inputs()
        self._start_time_s = 0.0
        self._ready = False
        self._terminated = False

    def add(self, kind, name: str, start, causality, text: str, variability=None, initial=None) -> int:
        if variability is None:
            continuous = kind is Real and causality != Fmi2Causality.parameter
            variability = (Fmi2Variability.continuous if continuous else
                           Fmi2Variability.fixed if causality == Fmi2Causality.parameter else
                           Fmi2Variability.discrete)
        if initial is None and causality == Fmi2Causality.output:
            # fmpy validate wants outputs' initial values declared (pythonfmu issue #131)
            initial = Fmi2Initial.exact
        setattr(self, name, start)
        kwargs = {"start": start} if kind is String else {}
        var = kind(name, causality=causality, variability=variability, initial=initial,
                   description=text, **kwargs)
        self.register_variable(var, nested=False)
        vr = var.value_reference
        self._names[kind][vr] = name
        if causality == Fmi2Causality.parameter:
            self._parameters[kind][vr] = name
        elif causality == Fmi2Causality.input:
            self._inputs[kind][vr] = name
        if causality in (Fmi2Causality.parameter, Fmi2Causality.input):
            # settable from instantiation on: masters set parameters before
            # enterInitializationMode as well as in it
            self._settable[kind][vr] = name
        return vr

    def _parameters_and_inputs(self):
        return {k: {**self._parameters[k], **self._inputs[k]} for k in self._names}

    # --- FMI life cycle ----------------------------------------------------------------

    def setup_experiment(self, start_time, stop_time, tolerance):
        self._start_time_s = float(start_time)

    def enter_initialization_mode(self):
        self._settable = self._parameters_and_inputs()

    def exit_initialization_mode(self):
        try:
            problems = self._initialise()
        except Exception as err:  # a bug, but see the module docstring: it must not escape
            problems = [repr(err)]
        if problems:
            self.log("exitInitializationMode: " + "; ".join(problems)
                     + "; every doStep will be refused", Fmi2Status.error)
        self._ready = not problems
        self._settable = dict(self._inputs)

    def do_step(self, current_time, step_size):
        if not self._ready or self._terminated:
            why = ("the instance is terminated" if self._terminated else
                   "the instance is not (validly) initialised: call enterInitializationMode "
                   "and exitInitializationMode first")
        elif not 0.0 <= step_size < _INF:
            why = f"step_size must be finite and >= 0, got {step_size!r}"
        elif not -_INF < current_time < _INF:
            why = f"current_time must be finite, got {current_time!r}"
        else:
            try:
                return bool(self._step(float(current_time), float(step_size)))
            except Exception as err:
                self.log(f"doStep at t={current_time!r} failed: {err!r}", Fmi2Status.error)
                return False
        self.log(f"doStep at t={current_time!r} refused: {why}", Fmi2Status.error)
        return False

    def terminate(self):
        self._terminated = True
        try:
            self._finish()
        except Exception as err:
            self.log(f"terminate: {err!r}", Fmi2Status.error)

    def _initialise(self) -> list[str]:
        return []

    def _step(self, t_s: float, h_s: float) -> bool:
        return True

    def _finish(self) -> None:
        pass

    # --- variable access ---------------------------------------------------------------

    def _get(self, kind, vrs):
        names = self._names[kind]
        try:
            return [getattr(self, names[vr]) for vr in vrs]
        except KeyError:
            return [getattr(self, names[vr]) if vr in names
                    else self._refuse(f"get{_CALL[kind]}", vr, f"not a {_CALL[kind]} variable",
                                      _REFUSED[kind]) for vr in vrs]

    def _set(self, kind, vrs, values, convert):
        names = self._settable[kind]
        for vr, value in zip(vrs, values):
            name = names.get(vr)
            if name is None:
                why = (f"not a {_CALL[kind]} variable" if vr not in self._names[kind] else
                       "may not be set now: outputs never, parameters only before "
                       "exitInitializationMode")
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
