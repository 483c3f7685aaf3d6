"""The co-simulation state machine of the package's FMUs, FMI 2.0 and FMI 3.0 in one table:
the states, the calls each state allows and the state each call leads to.

The FMI 2.0 slaves (models/fmi_slave.py, GuardedSlave) and the FMI 3.0 slaves
(fmu_setm/fmi/fmi3/slave.py, Fmi3Slave) ask `FMI2` and `FMI3` before every call whose
answer depends on the state, and take their next state from them; neither keeps rules of
its own, so a rule changed here changes both. A call is a version-neutral name
("doStep", "terminate"); each version words a refusal as its slaves always have.

Where the standards differ the table has a row per version:

- FMI 2.0 sets the experiment up in a call of its own (setupExperiment, before
  enterInitializationMode); FMI 3.0 passes the times to enterInitializationMode.
- FMI 3.0 has Event Mode: with eventModeUsed, exitInitializationMode leads there (and
  only then may enterEventMode be called, from Step Mode); updateDiscreteStates and
  evaluateDiscreteStates are allowed in it, enterStepMode leaves it.
- terminate: these FMI 2.0 slaves end only a simulation that has stepped (from
  Initialization Mode it is refused, as the misuse tests hold); FMI 3.0 allows it from
  Initialization, Step and Event Mode.
- values: an FMI 2.0 get is refused before enterInitializationMode; the FMI 3.0 slaves
  answer a get in every state. Inputs may be set until terminate, fixed parameters until
  exitInitializationMode (every FMI 2.0 parameter of these FMUs is fixed); FMI 3.0 clocks
  only in Event Mode, clocked variables in Event Mode and before it.

Not in the table: Configuration and Reconfiguration Mode (the FMI 3.0 shim refuses
their calls itself: these FMUs have no structural parameters), Intermediate Update Mode
(no callbacks), Model Exchange (Co-Simulation only), and FMI 2.0's error state: a call
refused here leaves the instance in the state it was in.

Standard library only, nothing of fmu_setm: the plant FMU carries a copy of this file in
its resources beside its copy of models/fmi_slave.py, so that it runs without this
package.
"""

from __future__ import annotations

import enum
from typing import NamedTuple


class State(enum.Enum):
    """A co-simulation state; its value (what str() and an f-string give) is FMI 3.0's
    name for it. FMI 2.0's slaves name it in their own words (FMI2.name)."""

    INSTANTIATED = "Instantiated"
    INITIALIZATION = "Initialization Mode"
    EVENT = "Event Mode"
    STEP = "Step Mode"
    TERMINATED = "Terminated"

    def __str__(self) -> str:
        return self.value

    def __format__(self, spec: str) -> str:
        return format(self.value, spec)


INSTANTIATED, INITIALIZATION, EVENT, STEP, TERMINATED = State

V2, V3 = "2.0", "3.0"


class Rule(NamedTuple):
    """Where a call is allowed and where it leads."""

    allowed: tuple[State, ...]
    # the state after the call succeeded; None: the state stays
    to: State | None = None
    # FMI 3.0 with eventModeUsed: where the call leads instead of `to`
    to_with_events: State | None = None
    # allowed only when the importer instantiated with eventModeUsed
    needs_events: bool = False


_EVERY2 = (INSTANTIATED, INITIALIZATION, STEP, TERMINATED)
_EVERY3 = (INSTANTIATED, INITIALIZATION, EVENT, STEP, TERMINATED)

# call -> {FMI version: its rule}; a version without a row has no such call
RULES: dict[str, dict[str, Rule]] = {
    "setupExperiment": {V2: Rule((INSTANTIATED,))},
    "enterInitializationMode": {V2: Rule((INSTANTIATED,), INITIALIZATION),
                                V3: Rule((INSTANTIATED,), INITIALIZATION)},
    "exitInitializationMode": {V2: Rule((INITIALIZATION,), STEP),
                               V3: Rule((INITIALIZATION,), STEP, to_with_events=EVENT)},
    "enterEventMode": {V3: Rule((STEP,), EVENT, needs_events=True)},
    "updateDiscreteStates": {V3: Rule((EVENT,))},
    "evaluateDiscreteStates": {V3: Rule((EVENT,))},
    "enterStepMode": {V3: Rule((EVENT,), STEP)},
    "doStep": {V2: Rule((STEP,)), V3: Rule((STEP,))},
    "terminate": {V2: Rule((STEP,), TERMINATED),
                  V3: Rule((INITIALIZATION, STEP, EVENT), TERMINATED)},
    "reset": {V2: Rule(_EVERY2, INSTANTIATED), V3: Rule(_EVERY3, INSTANTIATED)},
    # reading any variable
    "get": {V2: Rule((INITIALIZATION, STEP, TERMINATED)), V3: Rule(_EVERY3)},
    # setting any variable that may be set at all (an input, a parameter)
    "set": {V2: Rule((INSTANTIATED, INITIALIZATION, STEP)),
            V3: Rule((INSTANTIATED, INITIALIZATION, EVENT, STEP))},
    # and, besides, a fixed parameter
    "setFixed": {V2: Rule((INSTANTIATED, INITIALIZATION)), V3: Rule((INSTANTIATED, INITIALIZATION))},
    # and, besides, a clock
    "setClock": {V3: Rule((EVENT,))},
    # and, besides, a variable clocked by a clock
    "setClocked": {V3: Rule((INSTANTIATED, INITIALIZATION, EVENT))},
}


class Machine:
    """The table's rules as one FMI version has them. Reads RULES at every question, so
    a rule changed there holds from the next call on."""

    def __init__(self, version: str, names: dict[State, str], call_prefix: str, refused: str):
        self.version = version
        self.states = tuple(names)
        self.start = INSTANTIATED
        self._names = names
        self._prefix = call_prefix
        # the version's words for a call refused in a state: {call}, {state}, {allowed}
        self._refused = refused

    def rule(self, call: str) -> Rule:
        try:
            return RULES[call][self.version]
        except KeyError:
            raise ValueError(f"FMI {self.version} has no call {call!r} in the state table") from None

    def allows(self, call: str, state: State, event_mode_used: bool = False) -> bool:
        rule = self.rule(call)
        return state in rule.allowed and (event_mode_used or not rule.needs_events)

    def after(self, call: str, state: State, event_mode_used: bool = False) -> State:
        """The state after call, made in state, succeeded."""
        rule = self.rule(call)
        to = rule.to_with_events if event_mode_used and rule.to_with_events is not None else rule.to
        return state if to is None else to

    def refusal(self, call: str, state: State, event_mode_used: bool = False, shown: str = "") -> str:
        """Why call is not allowed in state, in the version's words ('' when it is);
        shown: the name the message gives the call (the call's own by default)."""
        rule = self.rule(call)
        if state not in rule.allowed:
            return self._refused.format(call=shown or self.call_name(call), state=self.name(state),
                                        allowed=" or ".join(self.name(s) for s in rule.allowed))
        if rule.needs_events and not event_mode_used:
            return f"{shown or self.call_name(call)} needs eventModeUsed=true at instantiation"
        return ""

    def began(self, state: State) -> bool:
        """Whether an instance in state has begun a simulation that terminate ends:
        neither at the start nor where terminate leads."""
        return state is not self.start and state is not self.rule("terminate").to

    def name(self, state: State) -> str:
        return self._names[state]

    def call_name(self, call: str) -> str:
        return f"{self._prefix}{call[0].upper()}{call[1:]}" if self._prefix else call


FMI2 = Machine(V2, {INSTANTIATED: "instantiated", INITIALIZATION: "initialisation mode", STEP: "stepping",
                    TERMINATED: "terminated"},
               "", "{call} refused: not allowed in {state} (FMI 2.0 allows it in {allowed})")
FMI3 = Machine(V3, {s: s.value for s in _EVERY3},
               "fmi3", "{call} is not allowed in {state} (only in {allowed})")
