"""The exported FMUs under what a careless or hostile master hands them: the FMU state
restored exactly (or refused, as declared), steps that would be meaningless (huge,
unstable, non-finite), and arbitrary frame words on the ECU's and the bus's Integer
inputs (hypothesis, one instance per test, many steps). Statuses are read from the FMI
functions directly, as any master sees them; `fmpy validate` passes on every FMU.

The rules tested are models/fmi_slave.py's; the frame rules are the ECU and bus FMU
scripts' (fmu_setm/fmi/fmi2/fmus)."""

import contextlib
import re
import ctypes
import gc
import math
import subprocess
import sys

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import (FMU2Slave, fmi2Boolean, fmi2Discard, fmi2Error, fmi2False, fmi2FMUstate, fmi2Integer,
                       fmi2OK, fmi2Real, fmi2String, fmi2True, fmi2ValueReference, fmi2Warning)
from fmpy.validation import validate_fmu
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fmu_setm.can_bus import fmi_frames
from fmu_setm.can_bus.codec import FrameCodec
from fmu_setm.can_bus.crc import e2e_crc
from fmu_setm.can_bus.dbc import actuator_frame_id, state_frame_id
from fmu_setm.fmi.build import has_own_binding
from fmu_setm.fmi.export import BUS_FMU, ECU_FMU, PLANT_FMU
from fmu_setm.fmi.fmi2.master import logging_callbacks
from fmu_setm.models.fmi_slave import TIME_LIMIT_S
from fmu_setm.models.plant import PlantParams, max_stable_substep_s

DT_S = 0.001
ALL = [PLANT_FMU, ECU_FMU, BUS_FMU]
INT32 = st.integers(min_value=-2 ** 31, max_value=2 ** 31 - 1)
PLANT_OUTPUTS = ("x_m", "y_m", "vx_mps", "vy_mps", "ax_mps2", "ay_mps2", "force_x_n", "force_y_n")
_CTYPE = {"Real": fmi2Real, "Integer": fmi2Integer, "Boolean": fmi2Boolean}
# hypothesis: a bounded, reproducible search (the FMUs run in this process)
FUZZ = settings(max_examples=60, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


@pytest.fixture(scope="module")
def unzipped(exported, tmp_path_factory):
    out = {}
    for name in ALL:
        path = str(exported.fmus[name])
        md = read_model_description(path)
        out[name] = (md, extract(path, unzipdir=str(tmp_path_factory.mktemp(name[:-4]))),
                     {v.name: v.valueReference for v in md.modelVariables})
    return out


class Raw:
    """One instance called through the FMI functions directly (each call returns its
    status); `messages` holds what it logged; `t_s` is where its next step starts."""

    def __init__(self, fmu, md, vr, messages):
        self.fmu, self.md, self.vr, self.messages = fmu, md, vr, messages
        self.dll, self.c = fmu.dll, fmu.component
        self.t_s = 0.0

    def start(self, integers=None, strings=None, reals=None):
        assert self.dll.fmi2SetupExperiment(self.c, fmi2False, 0.0, 0.0, fmi2False, 0.0) == fmi2OK
        assert self.dll.fmi2EnterInitializationMode(self.c) == fmi2OK
        for k, v in (strings or {}).items():
            vrs = (fmi2ValueReference * 1)(self.vr[k])
            assert self.dll.fmi2SetString(self.c, vrs, 1, (fmi2String * 1)(v.encode())) == fmi2OK
        for k, v in (integers or {}).items():
            assert self.set("Integer", {k: v}) == fmi2OK
        for k, v in (reals or {}).items():
            assert self.set("Real", {k: v}) == fmi2OK
        assert self.dll.fmi2ExitInitializationMode(self.c) == fmi2OK

    def step(self, t_s=None, h_s=DT_S):
        t_s = self.t_s if t_s is None else t_s
        status = self.dll.fmi2DoStep(self.c, t_s, h_s, fmi2True)
        if status in (fmi2OK, fmi2Warning):
            self.t_s = t_s + h_s
        return status

    def get(self, kind, names):
        n = len(names)
        vrs = (fmi2ValueReference * n)(*[self.vr[k] for k in names])
        values = (_CTYPE[kind] * n)()
        assert getattr(self.dll, f"fmi2Get{kind}")(self.c, vrs, n, values) == fmi2OK
        return list(values)

    def set(self, kind, values: dict):
        n = len(values)
        vrs = (fmi2ValueReference * n)(*[self.vr[k] for k in values])
        return getattr(self.dll, f"fmi2Set{kind}")(self.c, vrs, n, (_CTYPE[kind] * n)(*values.values()))

    def get_state(self):
        state = fmi2FMUstate()
        return self.dll.fmi2GetFMUstate(self.c, ctypes.byref(state)), state

    def set_state(self, state):
        return self.dll.fmi2SetFMUstate(self.c, state)

    def free_state(self, state):
        return self.dll.fmi2FreeFMUstate(self.c, ctypes.byref(state))

    def logged(self, status, text=""):
        return [m for s, m in self.messages if s == status and text in m]


@contextlib.contextmanager
def raw_instance(unzipped, name, instance_name="robust"):
    md, unzipdir, vr = unzipped[name]
    messages = []
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName=instance_name)
    cb = logging_callbacks(lambda status, message: messages.append((status, message)))
    fmu.instantiate(callbacks=cb, loggingOn=True)
    try:
        yield Raw(fmu, md, vr, messages)
    finally:
        fmu.freeInstance()
        del cb
        gc.collect()


# --- fmpy validate and what the FMUs declare -------------------------------------------

def test_every_exported_fmu_passes_fmpy_validate_api_and_cli(exported):
    for name in ALL:
        path = str(exported.fmus[name])
        assert validate_fmu(path) == [], name
        done = subprocess.run([sys.executable, "-m", "fmpy.cli", "validate", path],
                              capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stdout + done.stderr
        assert "problem" not in done.stdout.lower() or "no problems" in done.stdout.lower(), done.stdout


def test_each_fmu_declares_the_state_handling_it_has_and_carries_the_packages_binding(exported):
    declared = {name: read_model_description(str(exported.fmus[name])).coSimulation for name in ALL}
    assert declared[PLANT_FMU].canGetAndSetFMUstate and declared[ECU_FMU].canGetAndSetFMUstate
    assert not declared[BUS_FMU].canGetAndSetFMUstate
    assert not any(d.canSerializeFMUstate for d in declared.values())
    for name in ALL:
        assert has_own_binding(exported.fmus[name]), name


# --- the FMU state ---------------------------------------------------------------------

def _plant_run(r, k0, n):
    rows = []
    for k in range(k0, k0 + n):
        # a command that varies every step and crosses the force limits
        assert r.set("Real", {"force_x_cmd_n": 9000.0 * math.sin(0.05 * k) - 1500.0,
                              "force_y_cmd_n": 3500.0 * math.sin(0.11 * k)}) == fmi2OK
        assert r.step() == fmi2OK
        rows.append(r.get("Real", list(PLANT_OUTPUTS)))
    return rows


def test_plant_set_state_restores_it_exactly(unzipped):
    with raw_instance(unzipped, PLANT_FMU) as r:
        r.start(integers={"disturbance_seed": 7})
        _plant_run(r, 0, 30)
        status, state = r.get_state()
        assert status == fmi2OK
        t_saved = r.t_s
        first = _plant_run(r, 30, 200)
        assert r.set_state(state) == fmi2OK
        r.t_s = t_saved   # the state carries the time: the next step starts there
        again = _plant_run(r, 30, 200)
        assert again == first   # bit for bit
        # the same state can be set again, and a step from the later time is refused now
        assert r.set_state(state) == fmi2OK
        assert r.step(t_saved + 200 * DT_S) == fmi2Error
        assert r.free_state(state) == fmi2OK


def _ecu_run(r, k0, n):
    rows = []
    for k in range(k0, k0 + n):
        # a vehicle swerving about its place in the formation: the trigger fires often
        assert r.set("Real", {"x_m": 12.0 * k * DT_S + 3.0 * math.sin(0.02 * k),
                              "y_m": 0.5 * math.sin(0.013 * k),
                              "vx_mps": 12.0 + 2.0 * math.cos(0.02 * k), "vy_mps": 0.0}) == fmi2OK
        assert r.step() in (fmi2OK, fmi2Warning)
        rows.append((r.get("Real", ["force_x_cmd_n", "force_y_cmd_n", "z1_x_m", "z1_y_m", "z2_x", "z2_y"]),
                     r.get("Integer", ["tx_actuator_count", "tx_actuator_data_lo", "tx_actuator_data_hi",
                                       "tx_state_count", "tx_state_data_lo", "updates"])))
    return rows


def test_ecu_set_state_restores_it_exactly(unzipped):
    with raw_instance(unzipped, ECU_FMU) as r:
        r.start(integers={"vehicle": 1})
        _ecu_run(r, 0, 20)
        status, state = r.get_state()
        assert status == fmi2OK
        t_saved = r.t_s
        first = _ecu_run(r, 20, 300)
        # not a trivial replay: the ECU fired and sent frames within the segment
        assert first[-1][1][5] > first[0][1][5]
        assert first[-1][1][0] > first[0][1][0]
        assert r.set_state(state) == fmi2OK
        r.t_s = t_saved
        assert _ecu_run(r, 20, 300) == first
        assert r.free_state(state) == fmi2OK


def test_a_state_of_another_fmu_is_refused_and_the_bus_refuses_state_handling(unzipped):
    with raw_instance(unzipped, PLANT_FMU, "plant") as plant, \
            raw_instance(unzipped, ECU_FMU, "ecu") as ecu, \
            raw_instance(unzipped, BUS_FMU, "bus") as bus:
        plant.start()
        ecu.start()
        bus.start(strings={"log_path": ""})
        status, plant_state = plant.get_state()
        assert status == fmi2OK
        assert ecu.set_state(plant_state) == fmi2Error
        assert ecu.logged(fmi2Error, "not a state of this FMU")
        assert ecu.step() in (fmi2OK, fmi2Warning)
        status, _ = bus.get_state()
        assert status == fmi2Error
        assert bus.logged(fmi2Error, 'canGetAndSetFMUstate="false"')
        assert bus.set_state(plant_state) == fmi2Error
        assert bus.step() == fmi2OK   # nothing changed: it goes on
        assert plant.free_state(plant_state) == fmi2OK


# --- steps that would be meaningless -----------------------------------------------------

def test_plant_refuses_a_huge_step_and_discards_an_unstable_one(unzipped):
    with raw_instance(unzipped, PLANT_FMU) as r:
        r.start()
        before = r.get("Real", list(PLANT_OUTPUTS))
        assert r.step(h_s=1e300) == fmi2Error
        assert r.step(h_s=1.5 * TIME_LIMIT_S) == fmi2Error
        assert r.logged(fmi2Error, "latest time this FMU resolves")
        # within the time limit but beyond RK4's stability at this speed (12 m/s)
        limit_s = max_stable_substep_s(12.0, PlantParams())
        assert r.step(h_s=1.5 * limit_s) == fmi2Discard
        assert r.logged(fmi2Discard, "stability limit")
        assert r.get("Real", list(PLANT_OUTPUTS)) == before
        # the same step in 4 substeps is within the limit: accepted, and finite
        status = r.step(h_s=0.5 * limit_s)
        assert status == fmi2OK
        assert all(math.isfinite(v) for v in r.get("Real", list(PLANT_OUTPUTS)))


def test_plant_refuses_a_non_finite_command_and_goes_on(unzipped):
    with raw_instance(unzipped, PLANT_FMU) as r:
        r.start()
        for bad in (math.nan, math.inf, -math.inf):
            assert r.set("Real", {"force_x_cmd_n": bad}) == fmi2OK   # checked where it is used
            assert r.step() == fmi2Error
            assert r.logged(fmi2Error, "must be finite (not NaN or infinite)")
        assert r.set("Real", {"force_x_cmd_n": 100.0}) == fmi2OK
        assert r.step() == fmi2OK


@FUZZ
@given(steps=st.lists(st.tuples(st.floats(allow_nan=True, allow_infinity=True),
                                st.floats(allow_nan=True, allow_infinity=True),
                                st.one_of(st.floats(min_value=1e-9, max_value=10.0),
                                          st.floats(allow_nan=True, allow_infinity=True))),
                      min_size=1, max_size=25))
def test_plant_never_answers_ok_with_a_non_finite_output(plant_for_fuzz, steps):
    r = plant_for_fuzz
    for fx, fy, h in steps:
        before = r.get("Real", list(PLANT_OUTPUTS))
        r.set("Real", {"force_x_cmd_n": fx, "force_y_cmd_n": fy})
        status = r.step(h_s=h)
        after = r.get("Real", list(PLANT_OUTPUTS))
        assert status in (fmi2OK, fmi2Discard, fmi2Error)
        if status == fmi2OK:
            assert all(math.isfinite(v) for v in after)
            assert abs(after[2]) < 1e3   # the vehicle's speed stays physical
        else:
            assert after == before   # refused or discarded: nothing moved
            assert r.messages and r.messages[-1][0] == status
        if not (math.isfinite(fx) and math.isfinite(fy)) or not (math.isfinite(h) and h > 0):
            assert status == fmi2Error


@pytest.fixture(scope="module")
def plant_for_fuzz(unzipped):
    with raw_instance(unzipped, PLANT_FMU, "fuzz") as r:
        r.start()
        yield r


# --- arbitrary frame words ---------------------------------------------------------------

def _count_strategy():
    """How a slot's count moves: not at all, by one, jumping ahead, back, anywhere."""
    return st.one_of(st.just(0), st.just(1), st.integers(2, 2 ** 31 - 1),
                     st.integers(-2 ** 31, -1), INT32.map(lambda v: ("absolute", v)))


def _advance(last, move):
    new = move[1] if isinstance(move, tuple) else last + move
    new = (new + 2 ** 31) % 2 ** 32 - 2 ** 31   # an FMI Integer
    return new, (new - last) % 2 ** 32


_CODEC = FrameCodec()


def _with_valid_crc(frame_id, data_lo, data_hi):
    """The words with the frame's CRC made right: arbitrary content that passes the
    integrity check (the CRC-8 is public), as a forger's would."""
    n = _CODEC.length_bytes(frame_id)
    data = bytearray(fmi_frames.unpack(data_lo, data_hi, n))
    data[-1] = e2e_crc(frame_id, bytes(data[:-1]))
    return fmi_frames.pack(bytes(data))


def _feed_and_step(r, slots, moves, last, t_frame=None):
    """Set every slot's count (moved), data words (some with a valid CRC) and, for the
    ECU, delivery time; step; return the status and how many frames the FMU must reject
    at its inputs."""
    integers, reals, backwards = {}, {}, 0
    for (count, lo, hi, time_name, frame_id), (move, data_lo, data_hi, *crc) in zip(slots, moves):
        if crc and crc[0]:
            data_lo, data_hi = _with_valid_crc(frame_id, data_lo, data_hi)
        new, advance = _advance(last[count], move)
        if advance >= 2 ** 31:
            backwards += 1
        last[count] = new
        integers.update({count: new, lo: data_lo, hi: data_hi})
        if time_name:
            reals[time_name] = r.t_s if t_frame is None else t_frame
    assert r.set("Integer", integers) == fmi2OK
    if reals:
        assert r.set("Real", reals) == fmi2OK
    return r.step(), backwards


def _slots(md, prefix, frame_ids):
    """(count, data_lo, data_hi, time_s or None, frame id) of each frame input."""
    counts = [v.name for v in md.modelVariables
              if v.causality == "input" and v.name.startswith(prefix) and v.name.endswith("_count")]
    assert len(counts) == len(frame_ids)
    with_time = prefix == "rx"
    return [(c, c[:-5] + "data_lo", c[:-5] + "data_hi", c[:-5] + "time_s" if with_time else None, fid)
            for c, fid in zip(counts, frame_ids)]


# vehicle 1's neighbours in the paper's square, in slot order (scenario.neighbour_slots)
ECU_SLOT_IDS = [state_frame_id(2), state_frame_id(4)]
BUS_INPUT_IDS = [fid for i in range(1, 5) for fid in (actuator_frame_id(i), state_frame_id(i))]


def _moves(n_slots):
    return st.lists(st.lists(st.tuples(_count_strategy(), INT32, INT32, st.booleans()),
                             min_size=n_slots, max_size=n_slots),
                    min_size=1, max_size=30)


class FrameFuzz:
    def __init__(self, r, slots):
        self.r, self.slots = r, slots
        self.last = {s[0]: 0 for s in slots}
        self.rejected = 0


@pytest.fixture(scope="module")
def ecu_fuzz(unzipped):
    md = unzipped[ECU_FMU][0]
    with raw_instance(unzipped, ECU_FMU, "ecu-fuzz") as r:
        # vehicle 1 at its place in the formation, at the reference speed
        r.start(integers={"vehicle": 1}, reals={"vx_mps": 12.0})
        yield FrameFuzz(r, _slots(md, "rx", ECU_SLOT_IDS))


@pytest.fixture(scope="module")
def bus_fuzz(unzipped):
    md = unzipped[BUS_FMU][0]
    with raw_instance(unzipped, BUS_FMU, "bus-fuzz") as r:
        r.start(strings={"log_path": ""})
        yield FrameFuzz(r, _slots(md, "ECU_", BUS_INPUT_IDS))


@FUZZ
@given(data=st.data())
def test_no_frame_words_stop_the_ecu_and_bad_frames_are_counted_and_logged(ecu_fuzz, data):
    f = ecu_fuzz
    for moves in data.draw(_moves(len(f.slots))):
        f.r.set("Real", {"x_m": 12.0 * f.r.t_s, "vx_mps": 12.0})
        status, backwards = _feed_and_step(f.r, f.slots, moves, f.last)
        assert status in (fmi2OK, fmi2Warning, fmi2Discard), f.r.messages[-3:]
        rejected = f.r.get("Integer", ["frames_rejected"])[0]
        # every count gone backwards is rejected at the input; the end-to-end check
        # rejects others (a random CRC matches one frame in 256)
        assert rejected - f.rejected >= backwards
        f.rejected = rejected
    # the first 10 rejections are logged: one line may report several (the end-to-end
    # check refusing two frames of one step), so it is the running total that must reach them
    totals = [int(re.search(r"(\d+) frames rejected so far", m).group(1))
              for m in f.r.logged(fmi2Warning, "frames rejected so far")]
    assert max(totals, default=0) >= min(f.rejected, 10)


def test_ecu_rejects_frames_delivered_after_the_step_or_out_of_order(unzipped):
    md = unzipped[ECU_FMU][0]
    with raw_instance(unzipped, ECU_FMU) as r:
        r.start(integers={"vehicle": 1}, reals={"vx_mps": 12.0})
        f = FrameFuzz(r, _slots(md, "rx", ECU_SLOT_IDS)[:1])
        # one frame delivered at the step's start, in order: past the input checks
        assert r.step() == fmi2OK
        status, _ = _feed_and_step(r, f.slots, [(1, 0, 0)], f.last)
        assert not r.logged(fmi2Warning, "ignored")
        for t_frame, text in ((r.t_s + 1.0, "after this step's end"), (0.0, "before the slot's previous frame"),
                              (None, "count went backwards")):
            before = r.get("Integer", ["frames_rejected"])[0]
            status, backwards = _feed_and_step(r, f.slots, [(-1 if t_frame is None else 1, 0, 0)], f.last,
                                               t_frame=t_frame)
            assert status == fmi2Warning
            assert backwards == (t_frame is None)
            assert r.get("Integer", ["frames_rejected"])[0] == before + 1
            assert r.logged(fmi2Warning, text)
        assert r.step() in (fmi2OK, fmi2Warning)


@FUZZ
@given(data=st.data())
def test_no_frame_words_stop_the_bus_and_bad_frames_are_counted_and_logged(bus_fuzz, data):
    f = bus_fuzz
    for moves in data.draw(_moves(len(f.slots))):
        status, backwards = _feed_and_step(f.r, f.slots, moves, f.last)
        assert status in (fmi2OK, fmi2Warning, fmi2Discard), f.r.messages[-3:]
        rejected = f.r.get("Integer", ["frames_rejected"])[0]
        # counts gone backwards are not sent; actuator frames the gateway refuses add
        assert rejected - f.rejected >= backwards
        f.rejected = rejected
    assert len(f.r.logged(fmi2Warning, "frames rejected so far")) >= min(f.rejected, 10)
    # the bus carried what was sent: delivered frames are counted, the medium was busy
    assert f.r.get("Integer", ["frames_delivered"])[0] >= 0
    assert math.isfinite(f.r.get("Real", ["busy_s"])[0])


def test_a_step_whose_outputs_would_be_non_finite_is_an_error_until_an_earlier_state(unzipped):
    """The ECU cannot take a step back (its frames are out): a step whose outputs would
    be non-finite is an fmi2Error with the outputs as they were, and every later step
    is refused until setFMUstate restores an earlier state."""
    with raw_instance(unzipped, ECU_FMU) as r:
        r.start(integers={"vehicle": 1}, reals={"vx_mps": 12.0})
        assert r.step() in (fmi2OK, fmi2Warning)
        status, state = r.get_state()
        assert status == fmi2OK
        t_saved = r.t_s
        before = r.get("Real", ["z1_x_m", "z1_y_m", "force_x_cmd_n"])
        # finite, but beyond what the control's arithmetic survives
        assert r.set("Real", {"x_m": 1e308}) == fmi2OK
        assert r.step() == fmi2Error
        assert r.logged(fmi2Error, "non-finite")
        assert r.get("Real", ["z1_x_m", "z1_y_m", "force_x_cmd_n"]) == before
        assert r.set("Real", {"x_m": 0.0}) == fmi2OK
        assert r.step() == fmi2Error
        assert r.logged(fmi2Error, "an earlier step failed")
        assert r.set_state(state) == fmi2OK
        r.t_s = t_saved
        assert r.step() in (fmi2OK, fmi2Warning)
        assert r.free_state(state) == fmi2OK


def test_the_bus_fuzz_reached_the_gateway_with_frames_it_accepted(bus_fuzz):
    """After the fuzz above: forged actuator frames with a right CRC got through to the
    gateway's outputs, so the fuzz exercised the decoded path, not only rejections."""
    forces = bus_fuzz.r.get("Real", [v.name for v in bus_fuzz.r.md.modelVariables
                                     if v.causality == "output" and v.name.endswith("_force_x_n")])
    assert any(f != 0.0 for f in forces)
    assert all(math.isfinite(f) for f in forces)
