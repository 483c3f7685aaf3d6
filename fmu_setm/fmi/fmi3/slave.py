"""The Python side of an FMI 3.0 Co-Simulation FMU: the class the C shim (shim/fmi3_shim.c) drives.

A slave module (copied into the FMU as resources/model.py) defines `Model`, a subclass
of `Fmi3Slave` that declares its variables in VARIABLES and overrides the hooks
(`do_step`, `enter_event_mode`, `update_discrete_states`, `enter_step_mode`, ...).

The shim calls only the `_fmi3_*` methods: they ask the state table the FMI 2.0 slaves
share (fmu_setm.models.fmi_states, FMI3) before every call that depends on the mode and
take the next mode from it, so a hook never runs in a mode the table forbids, and misuse
is an `Fmi3Error` whose text the shim logs before it returns fmi3Error. Any other
exception is reported the same way: nothing a model raises crashes the importer.
"""

from __future__ import annotations

import dataclasses
import math

# EVENT for the models' own rules (their terminals' data move in Event Mode only)
from fmu_setm.models.fmi_states import EVENT, FMI3  # noqa: F401

# The FMI 3.0 types the shim converts; Clock is a type of its own (fmi3Get/SetClock).
NUMERIC_TYPES = (
    "Float32", "Float64", "Int8", "UInt8", "Int16", "UInt16",
    "Int32", "UInt32", "Int64", "UInt64", "Boolean",
)
TYPES = NUMERIC_TYPES + ("String", "Binary", "Clock")

# Interval qualifiers of fmi3GetInterval*, as in fmi3FunctionTypes.h.
INTERVAL_NOT_YET_KNOWN, INTERVAL_UNCHANGED, INTERVAL_CHANGED = 0, 1, 2

# how far a doStep's currentCommunicationPoint may lie from the FMU's own time [s]
TIME_TOLERANCE_S = 1e-9

class Fmi3Error(Exception):
    """A call the standard does not allow now (wrong mode, unknown value reference, ...)."""


@dataclasses.dataclass(frozen=True)
class Variable:
    """One scalar model variable, as it goes into modelDescription.xml."""

    name: str
    value_reference: int
    type: str
    causality: str = "local"
    # None: continuous for Float32/64, discrete for every other type.
    variability: str | None = None
    start: object = None
    initial: str | None = None
    description: str = ""
    # Binary: the value references of the clocks this variable is clocked by.
    clocks: tuple[int, ...] = ()
    mime_type: str = "application/octet-stream"
    max_size: int | None = None
    # Clock: FMI 3.0 intervalVariability (triggered clocks have no interval).
    interval_variability: str = "triggered"

    def __post_init__(self):
        if self.type not in TYPES:
            raise ValueError(f"variable {self.name!r}: unknown type {self.type!r}")
        is_float = self.type in ("Float32", "Float64")
        if self.variability is None:
            object.__setattr__(self, "variability", "continuous" if is_float else "discrete")
        elif self.variability == "continuous" and not is_float:
            raise ValueError(f"variable {self.name!r}: a {self.type} cannot be continuous")


def default_start(type_name: str) -> object:
    if type_name in ("Float32", "Float64"):
        return 0.0
    if type_name in ("Boolean", "Clock"):
        return False
    if type_name == "String":
        return ""
    if type_name == "Binary":
        return b""
    return 0


class Fmi3Slave:
    """Base class of a Python FMI 3.0 CS model; values live in `self.values[vr]`."""

    VARIABLES: tuple[Variable, ...] = ()
    DESCRIPTION = ""
    # mightReturnEarlyFromDoStep: do_step may return before t + h when the importer
    # allowed it (earlyReturnAllowed)
    MIGHT_RETURN_EARLY = False

    def __init__(self, *, instance_name="", resource_dir="", logging_on=False,
                 event_mode_used=False, early_return_allowed=False):
        self.instance_name = instance_name
        self.resource_dir = resource_dir
        self.logging_on = logging_on
        self.event_mode_used = event_mode_used
        self.early_return_allowed = early_return_allowed
        # Set by the shim: logger(status, category, message) reaches the importer's log.
        self.logger = None
        self.variables = {v.value_reference: v for v in self.VARIABLES}
        if len(self.variables) != len(self.VARIABLES):
            raise ValueError("two variables share a value reference")
        self.mode = FMI3.start
        self._reset_values()

    def _reset_values(self):
        self.time_s = 0.0
        self.values = {vr: (v.start if v.start is not None else default_start(v.type))
                       for vr, v in self.variables.items()}

    # ---- hooks a model overrides -------------------------------------------------

    def enter_initialization_mode(self, tolerance, start_time_s, stop_time_s):
        pass

    def exit_initialization_mode(self):
        pass

    def do_step(self, current_time_s, step_size_s):
        """Returns (event_handling_needed, terminate_simulation, early_return,
        last_successful_time_s)."""
        return False, False, False, current_time_s + step_size_s

    def enter_event_mode(self):
        pass

    def update_discrete_states(self):
        """Returns (discrete_states_need_update, terminate_simulation, nominals_changed,
        values_changed, next_event_time_defined, next_event_time_s)."""
        return False, False, False, False, False, 0.0

    def enter_step_mode(self):
        pass

    def terminate(self):
        pass

    def interval_decimal_s(self, vr):
        """(interval_s, qualifier) of a clock; triggered clocks have none yet."""
        return 0.0, INTERVAL_NOT_YET_KNOWN

    def log(self, message, category="logEvents", status=0):
        if self.logger is not None and (self.logging_on or status >= 3):
            self.logger(status, category, message)

    # ---- helpers for models --------------------------------------------------------

    def activate_clock(self, vr):
        """Ticks an output clock; the next DoStep reports eventHandlingNeeded."""
        self._variable(vr, "Clock")
        self.values[vr] = True

    # ---- what the shim calls ----------------------------------------------------------

    def _require(self, call):
        """Fmi3Error when the state table does not allow call (its version-neutral name,
        "doStep") in the current mode."""
        why = FMI3.refusal(call, self.mode, self.event_mode_used)
        if why:
            raise Fmi3Error(why)

    def _advance(self, call):
        """Into the mode the state table says call leads to."""
        self.mode = FMI3.after(call, self.mode, self.event_mode_used)

    def _variable(self, vr, type_name):
        v = self.variables.get(vr)
        if v is None:
            raise Fmi3Error(f"unknown value reference {vr}")
        if v.type != type_name:
            raise Fmi3Error(f"value reference {vr} ({v.name}) is a {v.type}, not a {type_name}")
        return v

    def _fmi3_set_debug_logging(self, logging_on, categories):
        self.logging_on = bool(logging_on)

    def _fmi3_enter_initialization_mode(self, tolerance, start_time_s, stop_time_s):
        self._require("enterInitializationMode")
        self.time_s = start_time_s
        self.enter_initialization_mode(tolerance, start_time_s, stop_time_s)
        self._advance("enterInitializationMode")

    def _fmi3_exit_initialization_mode(self):
        self._require("exitInitializationMode")
        self.exit_initialization_mode()
        # FMI 3.0 CS: with eventModeUsed the importer leaves initialization into Event Mode
        self._advance("exitInitializationMode")

    def _fmi3_enter_event_mode(self):
        self._require("enterEventMode")
        self.enter_event_mode()
        self._advance("enterEventMode")

    def _fmi3_update_discrete_states(self):
        self._require("updateDiscreteStates")
        flags = tuple(self.update_discrete_states())
        # The clocks of this super-dense instant are handled: input clocks fall back.
        for vr, v in self.variables.items():
            if v.type == "Clock" and v.causality == "input":
                self.values[vr] = False
        return bool(flags[0]), bool(flags[1]), bool(flags[2]), bool(flags[3]), \
            bool(flags[4]), float(flags[5])

    def _fmi3_evaluate_discrete_states(self):
        self._require("evaluateDiscreteStates")

    def _fmi3_enter_step_mode(self):
        self._require("enterStepMode")
        self.enter_step_mode()
        self._advance("enterStepMode")

    def _fmi3_do_step(self, current_time_s, step_size_s, no_set_fmu_state_prior):
        self._require("doStep")
        if not (math.isfinite(step_size_s) and step_size_s > 0.0):   # NaN and inf fail here too
            raise Fmi3Error(f"fmi3DoStep: communicationStepSize {step_size_s!r} must be a finite number of "
                            "seconds > 0")
        if not (math.isfinite(current_time_s) and abs(current_time_s - self.time_s) <= TIME_TOLERANCE_S):
            # back in time or a jump ahead: the FMU is at self.time_s (the start, or where
            # its last doStep ended), and it cannot go anywhere else by a doStep
            raise Fmi3Error(f"fmi3DoStep: currentCommunicationPoint {current_time_s!r} s is not this FMU's "
                            f"time {self.time_s!r} s (where its last doStep ended); step on from there")
        event, terminate, early, last_s = self.do_step(current_time_s, step_size_s)
        self.time_s = float(last_s)
        # A ticked output clock must be fetched in Event Mode, so the importer is told.
        ticked = any(v.type == "Clock" and v.causality == "output" and self.values[vr]
                     for vr, v in self.variables.items())
        return bool(event) or (ticked and self.event_mode_used), bool(terminate), \
            bool(early), float(last_s)

    def _fmi3_terminate(self):
        self._require("terminate")
        self.terminate()
        self._advance("terminate")

    def _fmi3_reset(self):
        self._require("reset")
        self._reset_values()
        self._advance("reset")

    def _fmi3_get(self, type_name, vrs):
        self._require("get")
        out = []
        for vr in vrs:
            v = self._variable(vr, type_name)
            value = self.values[vr]
            if type_name == "Clock" and v.causality == "output":
                # An output clock reads true once per tick (FMI 3.0, fmi3GetClock).
                self.values[vr] = False
            out.append(value)
        return out

    def _fmi3_set(self, type_name, vrs, values):
        for vr, value in zip(vrs, values):
            v = self._variable(vr, type_name)
            self._check_settable(v)
            self.values[vr] = value

    def _check_settable(self, v):
        if v.causality in ("output", "independent", "calculatedParameter", "local") or \
                v.variability == "constant":
            raise Fmi3Error(f"{v.name} (causality {v.causality}) cannot be set")
        if not FMI3.allows("set", self.mode):
            raise Fmi3Error(f"{v.name} cannot be set in {self.mode}")
        if v.variability == "fixed" and not FMI3.allows("setFixed", self.mode):
            raise Fmi3Error(f"fixed parameter {v.name} cannot be set in {self.mode}")
        if v.type == "Clock" and not FMI3.allows("setClock", self.mode):
            raise Fmi3Error(f"clock {v.name} can only be set in {self._modes('setClock')}, "
                            f"not in {self.mode}")
        if v.clocks and not FMI3.allows("setClocked", self.mode):
            raise Fmi3Error(f"clocked variable {v.name} can only be set in {self._modes('setClocked')}, "
                            f"not in {self.mode}")

    @staticmethod
    def _modes(call):
        return " or ".join(FMI3.name(m) for m in FMI3.rule(call).allowed)

    def _fmi3_get_interval_decimal(self, vrs):
        out = []
        for vr in vrs:
            self._variable(vr, "Clock")
            interval_s, qualifier = self.interval_decimal_s(vr)
            out.append((float(interval_s), int(qualifier)))
        return out

    def _fmi3_get_interval_fraction(self, vrs):
        for vr in vrs:
            self._variable(vr, "Clock")
        # Triggered clocks have no interval; only its qualifier is meaningful.
        return [(0, 1, INTERVAL_NOT_YET_KNOWN) for _ in vrs]

    def _fmi3_get_shift_decimal(self, vrs):
        for vr in vrs:
            self._variable(vr, "Clock")
        return [0.0 for _ in vrs]

    def _fmi3_get_shift_fraction(self, vrs):
        for vr in vrs:
            self._variable(vr, "Clock")
        return [(0, 1) for _ in vrs]

    def _fmi3_set_interval(self, function, vrs):
        for vr in vrs:
            v = self._variable(vr, "Clock")
            raise Fmi3Error(f"{function}: clock {v.name} has intervalVariability="
                            f"{v.interval_variability!r}, its interval cannot be set")

    def _fmi3_get_output_derivatives(self, vrs, orders):
        raise Fmi3Error("fmi3GetOutputDerivatives: no output derivatives "
                        "(maxOutputDerivativeOrder=0)")

    def _fmi3_free_instance(self):
        pass
