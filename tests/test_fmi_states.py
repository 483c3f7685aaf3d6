"""One FMI co-simulation state machine for both versions (models/fmi_states.py): the FMI
2.0 slave base (models/fmi_slave.py, GuardedSlave) and the FMI 3.0 one
(fmu_setm/fmi/fmi3/slave.py, Fmi3Slave) take every state check and transition from its
table, so a rule changed there changes both, and neither module keeps state constants of
its own. The plant FMU carries the table and runs with it where fmu_setm cannot be
imported.

The slaves are driven here through the methods their C shims call (_fmi2_*, _fmi3_*); the
misuse tables of the exported FMUs (tests/test_fmu_misuse.py, tests/test_fmi3_shim.py)
drive the same rules through the FMI functions."""

import ast
import math
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from fmu_setm.fmi import build
from fmu_setm.fmi.fmi3 import slave as fmi3_slave
from fmu_setm.fmi.fmi3.slave import Fmi3Error, Fmi3Slave, Variable
from fmu_setm.models import fmi_slave, fmi_states
from fmu_setm.models.fmi_slave import Fmi2Causality, GuardedSlave, Real
from fmu_setm.models.fmi_states import (EVENT, FMI2, FMI3, INITIALIZATION, INSTANTIATED, RULES, STEP, TERMINATED,
                                        V2, V3, Rule)

ROOT = Path(__file__).resolve().parents[1]
OK, ERROR = 0, 3
H_S = 0.01


class Two(GuardedSlave):
    """An FMI 2.0 slave with one input, one fixed parameter and one output."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.messages = []
        self.logger = lambda status, category, text: self.messages.append((status, text))
        self.add(Real, "u", 0.0, Fmi2Causality.input, "an input")
        self.add(Real, "k", 1.0, Fmi2Causality.parameter, "a parameter")
        self.add(Real, "y", 0.0, Fmi2Causality.output, "an output")

    def _step(self, t_s, h_s):
        self.y = self.k * self.u
        return True

    def errors(self):
        return [text for status, text in self.messages if status == ERROR]

    def to_stepping(self):
        assert self._fmi2_setup_experiment(None, 0.0, None) == OK
        assert self._fmi2_enter_initialization_mode() == OK
        assert self._fmi2_exit_initialization_mode() == OK


class Three(Fmi3Slave):
    """The same slave in FMI 3.0, with an input clock and a variable it clocks."""

    VARIABLES = (
        Variable("u", 0, "Float64", causality="input"),
        Variable("k", 1, "Float64", causality="parameter", variability="fixed", start=1.0),
        Variable("y", 2, "Float64", causality="output"),
        Variable("tick", 3, "Clock", causality="input"),
        Variable("data", 4, "Binary", causality="input", clocks=(3,)),
    )

    def to_stepping(self):
        self._fmi3_enter_initialization_mode(None, 0.0, None)
        self._fmi3_exit_initialization_mode()
        if self.event_mode_used:
            self._fmi3_enter_step_mode()


def test_both_slaves_stand_in_the_tables_states_after_every_transition():
    two, three, events = Two(), Three(), Three(event_mode_used=True)
    assert two._phase is three.mode is events.mode is INSTANTIATED
    assert two._fmi2_setup_experiment(None, 0.0, None) == OK
    assert two._phase is INSTANTIATED   # setupExperiment leads nowhere else
    assert two._fmi2_enter_initialization_mode() == OK
    three._fmi3_enter_initialization_mode(None, 0.0, None)
    events._fmi3_enter_initialization_mode(None, 0.0, None)
    assert two._phase is three.mode is events.mode is INITIALIZATION
    assert two._fmi2_exit_initialization_mode() == OK
    three._fmi3_exit_initialization_mode()
    events._fmi3_exit_initialization_mode()
    assert two._phase is three.mode is STEP
    assert events.mode is EVENT   # FMI 3.0 with eventModeUsed: initialisation ends in Event Mode
    events._fmi3_enter_step_mode()
    assert two._fmi2_do_step(0.0, H_S, True) == OK
    three._fmi3_do_step(0.0, H_S, True)
    events._fmi3_do_step(0.0, H_S, True)
    assert two._phase is three.mode is events.mode is STEP
    assert two._fmi2_terminate() == OK
    three._fmi3_terminate()
    assert two._phase is three.mode is TERMINATED
    status, fresh = two._fmi2_reset()
    three._fmi3_reset()
    assert status == OK and fresh._phase is three.mode is INSTANTIATED
    assert not two.errors()


def test_a_call_the_table_refuses_is_refused_by_both_slaves_in_the_tables_words():
    two, three = Two(), Three()
    assert two._fmi2_do_step(0.0, H_S, True) == ERROR
    with pytest.raises(Fmi3Error) as refused3:
        three._fmi3_do_step(0.0, H_S, True)
    assert str(refused3.value) == FMI3.refusal("doStep", INSTANTIATED) == \
        "fmi3DoStep is not allowed in Instantiated (only in Step Mode)"
    assert "not allowed in instantiated" in two.errors()[-1]
    two.to_stepping()
    three.to_stepping()
    assert two._fmi2_enter_initialization_mode() == ERROR
    with pytest.raises(Fmi3Error) as refused3:
        three._fmi3_enter_initialization_mode(None, 0.0, None)
    assert two.errors()[-1] == FMI2.refusal("enterInitializationMode", STEP) == (
        "enterInitializationMode refused: not allowed in stepping (FMI 2.0 allows it in instantiated)")
    assert str(refused3.value) == FMI3.refusal("enterInitializationMode", STEP)
    # each refused call left its slave where it was
    assert two._phase is three.mode is STEP
    assert two._fmi2_do_step(0.0, H_S, True) == OK
    three._fmi3_do_step(0.0, H_S, True)


def test_a_rule_changed_in_the_table_changes_both_slaves(monkeypatch):
    """Inputs settable only before the simulation steps, for both versions: both slaves
    now refuse an input while stepping, and each says where the table allows it."""
    before = (Two(), Three())
    for s in before:
        s.to_stepping()
    assert before[0]._fmi2_set_real([0], [2.0]) == OK
    before[1]._fmi3_set("Float64", [0], [2.0])
    early = (INSTANTIATED, INITIALIZATION)
    monkeypatch.setitem(RULES, "set", {V2: Rule(early), V3: Rule(early)})
    two, three = Two(), Three()
    assert two._fmi2_set_real([0], [2.0]) == OK     # still allowed where the new rule allows it
    three._fmi3_set("Float64", [0], [2.0])
    two.to_stepping()
    three.to_stepping()
    assert two._fmi2_set_real([0], [3.0]) == ERROR
    assert "may not be set in stepping" in two.errors()[-1]
    with pytest.raises(Fmi3Error, match="u cannot be set in Step Mode"):
        three._fmi3_set("Float64", [0], [3.0])
    assert two.u == three.values[0] == 2.0


def test_a_rule_the_fmi2_slave_had_of_its_own_is_now_the_tables(monkeypatch):
    """terminate from initialisation: refused by FMI 2.0's row (tests/test_fmu_misuse.py
    holds it), allowed by FMI 3.0's; give FMI 2.0 FMI 3.0's rule and the FMI 2.0 slave
    terminates from initialisation too."""
    two = Two()
    assert two._fmi2_setup_experiment(None, 0.0, None) == OK
    assert two._fmi2_enter_initialization_mode() == OK
    assert two._fmi2_terminate() == ERROR
    assert two.errors()[-1] == ("terminate refused: not allowed in initialisation mode "
                                "(FMI 2.0 allows it in stepping)")
    monkeypatch.setitem(RULES, "terminate", {**RULES["terminate"], V2: RULES["terminate"][V3]})
    assert two._fmi2_terminate() == OK
    assert two._phase is TERMINATED
    assert two._fmi2_do_step(0.0, H_S, True) == ERROR
    assert "the instance is terminated" in two.errors()[-1]


def test_the_fmi3_rules_of_clocks_and_event_mode_come_from_the_table(monkeypatch):
    three = Three()
    with pytest.raises(Fmi3Error, match="fmi3EnterEventMode is not allowed in Instantiated"):
        three._fmi3_enter_event_mode()
    three.to_stepping()
    with pytest.raises(Fmi3Error, match="fmi3EnterEventMode needs eventModeUsed=true"):
        three._fmi3_enter_event_mode()
    events = Three(event_mode_used=True)
    events.to_stepping()
    with pytest.raises(Fmi3Error, match="clock tick can only be set in Event Mode, not in Step Mode"):
        events._fmi3_set("Clock", [3], [True])
    with pytest.raises(Fmi3Error, match="clocked variable data can only be set in "
                                        "Instantiated or Initialization Mode or Event Mode, not in Step Mode"):
        events._fmi3_set("Binary", [4], [b"x"])
    events._fmi3_enter_event_mode()
    events._fmi3_set("Clock", [3], [True])
    events._fmi3_set("Binary", [4], [b"x"])
    # the table lets clocks be set in Step Mode too: the slave follows
    monkeypatch.setitem(RULES, "setClock", {V3: Rule((EVENT, STEP))})
    events._fmi3_enter_step_mode()
    events._fmi3_set("Clock", [3], [True])
    assert events.values[3] is True


def test_the_fmi2_slave_reads_and_sets_by_the_table():
    two = Two()
    status, values = two._fmi2_get_real([2])
    assert status == ERROR and math.isnan(values[0])
    assert "getReal refused: not allowed in instantiated" in two.errors()[-1]
    assert two._fmi2_set_real([1], [2.0]) == OK     # a parameter, before initialisation
    two.to_stepping()
    assert two._fmi2_get_real([1]) == (OK, [2.0])
    assert two._fmi2_set_real([1], [3.0]) == ERROR  # no parameter once stepping
    assert two._fmi2_set_real([0], [4.0]) == OK     # inputs until terminate
    assert two._fmi2_set_real([2], [5.0]) == ERROR  # outputs never
    assert two._fmi2_terminate() == OK
    assert two._fmi2_set_real([0], [6.0]) == ERROR
    assert "may not be set in terminated" in two.errors()[-1]
    assert two._fmi2_get_real([0]) == (OK, [4.0])   # still readable after terminate


def _defined_names_and_literals(path: Path):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names, literals = set(), set()
    for node in ast.walk(tree):
        targets = node.targets if isinstance(node, ast.Assign) else \
            [node.target] if isinstance(node, (ast.AnnAssign, ast.AugAssign)) else []
        for t in targets:
            for n in ast.walk(t):
                if isinstance(n, ast.Name):
                    names.add(n.id)
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            literals.add(node.value)
    return names, literals


@pytest.mark.parametrize("module", [fmi_slave, fmi3_slave], ids=["fmi2", "fmi3"])
def test_neither_slave_module_has_state_constants_of_its_own(module):
    names, literals = _defined_names_and_literals(Path(module.__file__))
    state_words = {s.name for s in fmi_states.State} | {"INITIALISING", "STEPPING", "CONFIGURATION"}
    assert not names & state_words, names & state_words
    # nor a state's name in either version's words (a rule of its own would need one)
    spoken = {FMI2.name(s) for s in FMI2.states} | {FMI3.name(s) for s in FMI3.states}
    assert not {w.lower() for w in literals} & {w.lower() for w in spoken}, literals & spoken
    # what state each holds is the table's
    assert getattr(module, "FMI2", None) in (None, FMI2) and getattr(module, "FMI3", None) in (None, FMI3)


def test_the_table_speaks_of_each_versions_states_only_and_reaches_them_all():
    for machine in (FMI2, FMI3):
        rows = {call: by_version[machine.version] for call, by_version in RULES.items()
                if machine.version in by_version}
        for call, rule in rows.items():
            named = set(rule.allowed) | {s for s in (rule.to, rule.to_with_events) if s is not None}
            assert named <= set(machine.states), (machine.version, call)
        reached, frontier = {machine.start}, [machine.start]
        while frontier:
            state = frontier.pop()
            for call in rows:
                for events in (False, True):
                    if machine.allows(call, state, events):
                        after = machine.after(call, state, events)
                        if after not in reached:
                            reached.add(after)
                            frontier.append(after)
        assert reached == set(machine.states), machine.version
    assert EVENT not in FMI2.states and EVENT in FMI3.states
    assert "setupExperiment" not in {c for c, r in RULES.items() if V3 in r}


def test_the_plant_fmu_carries_the_table_and_runs_where_fmu_setm_cannot_be_imported(fmu_dir, tmp_path):
    """The plant FMU's resources hold the table beside the slave base; fmpy runs the FMU
    in a process where `import fmu_setm` fails, and the rules there are the table's: a
    doStep before initialisation is refused in its words, a good run answers OK, and the
    state module the FMU ran on is its own copy."""
    fmu = fmu_dir / build.PLANT_FMU_NAME
    with zipfile.ZipFile(fmu) as z:
        carried = z.read(f"resources/{build.PLANT_STATES_MODULE}.py").decode("utf-8")
    assert carried == (ROOT / "models" / "fmi_states.py").read_text(encoding="utf-8")
    code = f"""
import sys
sys.modules["fmu_setm"] = None   # import fmu_setm raises ImportError
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave, fmi2True
path = {str(fmu)!r}
md = read_model_description(path)
fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path, unzipdir={str(tmp_path / "u")!r}),
                modelIdentifier=md.coSimulation.modelIdentifier, instanceName="alone")
fmu.instantiate(loggingOn=True)   # fmpy prints what the FMU logs: "[ERROR] text"
print("refused", fmu.dll.fmi2DoStep(fmu.component, 0.0, 0.001, fmi2True))
fmu.setupExperiment(startTime=0.0)
fmu.enterInitializationMode()
fmu.exitInitializationMode()
print("stepped", fmu.dll.fmi2DoStep(fmu.component, 0.0, 0.001, fmi2True))
fmu.terminate()
fmu.freeInstance()
states = sys.modules["{build.PLANT_STATES_MODULE}"]
print("table", states.__file__)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    lines = out.stdout.splitlines()
    assert "refused 3" in lines and "stepped 0" in lines, out.stdout
    refusal = "doStep at t=0.0 with h=0.001 refused: the instance is not (validly) initialised: " \
              "not allowed in instantiated"
    assert any(line.startswith("[ERROR] ") and refusal in line for line in lines), out.stdout
    table = [line.split(" ", 1)[1] for line in lines if line.startswith("table ")]
    assert table and Path(table[0]).resolve() == (tmp_path / "u" / "resources" /
                                                  f"{build.PLANT_STATES_MODULE}.py").resolve(), out.stdout
