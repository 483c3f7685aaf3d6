"""The results room: one record shape for every runtime, the summary's declared shape,
the headline numbers of a comparison."""

import dataclasses
import json
import types
import typing

import numpy as np
import pytest

from fmu_setm import api
from fmu_setm.fmi.fmi2.master import SystemResult
from fmu_setm.results.compare import Claim, Comparison, Headline, comparison, headline, paper_claim
from fmu_setm.results.record import RunResult, SignalRecord
from fmu_setm.results.summary import Summary, summarize
from fmu_setm.scenario import load_scenario, reference_profile
from fmu_setm.sim.run import run_scenario
from fmu_setm.models.plant import OUTPUT_NAMES


@pytest.fixture(scope="module")
def record(tmp_path_factory, fmu_dir):
    sc = dataclasses.replace(load_scenario("paper"), duration_s=0.2)
    return run_scenario(sc, tmp_path_factory.mktemp("record"), fmu_dir=fmu_dir)


@pytest.fixture(scope="module")
def short_summary(tmp_path_factory, fmu_dir):
    """api.run on the paper's first 0.5 s: the summary returned and summary.json."""
    sc = dataclasses.replace(load_scenario("paper"), duration_s=0.5)
    out = tmp_path_factory.mktemp("short")
    s = api.run(sc, out, figures=False, fmu_dir=fmu_dir)
    return s, json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def periodic_summary(tmp_path_factory, fmu_dir):
    """The periodic rule on the simulated bus: the summary with response-time bounds."""
    sc = load_scenario("paper")
    sc = dataclasses.replace(sc, duration_s=0.2, trigger=dataclasses.replace(sc.trigger, mode="periodic"))
    out = tmp_path_factory.mktemp("periodic")
    api.run(sc, out, figures=False, fmu_dir=fmu_dir)
    return json.loads((out / "summary.json").read_text())


# ---- the record ---------------------------------------------------------------------------

def test_record_reads_signals_by_name(record):
    r = record
    n1, n = len(r.t_s), len(r.scenario.vehicles)
    assert isinstance(r, SignalRecord)
    for i, v in enumerate(r.scenario.vehicles):
        for j, name in enumerate(OUTPUT_NAMES):
            assert np.array_equal(r[f"{v.name}.{name}"], r.plant[:, i, j])
        assert np.array_equal(r[f"{v.name}.z1_x_m"], r.z1[:, i, 0])
        assert np.array_equal(r[f"{v.name}.z1_y_m"], r.z1[:, i, 1])
        assert np.array_equal(r[f"{v.name}.z2_x"], r.z2[:, i, 0])
        assert np.array_equal(r[f"{v.name}.z2_y"], r.z2[:, i, 1])
        assert np.array_equal(r[f"{v.name}.v_star_y_mps"], r.v_star[:, i, 1])
        assert np.array_equal(r[f"{v.name}.fired"], r.fired[:, i])
        assert np.array_equal(r[f"{v.name}.applied"], r.applied[:, i])
    assert r["AV1.x_m"].shape == r["AV1.z2_x"].shape == (n1,)
    vx = r.signal("vx_mps")
    assert vx.shape == (n1, n) and np.array_equal(vx, r.plant[:, :, OUTPUT_NAMES.index("vx_mps")])
    assert r.signals("x_m", "y_m").shape == (n1, n, 2)
    assert np.array_equal(r.signals("x_m", "y_m")[:, :, 1], r.signal("y_m"))
    # a mapping: every key reads, and only those
    keys = list(r)
    assert len(keys) == len(r) == n * len(r.variables("AV1"))
    assert "AV1.x_m" in r and "AV1.x" not in r and f"AV{n}.z2_y" in r
    assert all(r[k].shape == (n1,) for k in keys)


def test_unknown_keys_and_signals_raise_a_key_error_naming_them(record):
    for key in ("AV9.x_m", "AV1.nope", "x_m", "AV1"):
        with pytest.raises(KeyError, match=key.replace(".", r"\.")):
            record[key]
    with pytest.raises(KeyError, match="nope_mps"):
        record.signal("nope_mps")
    assert record.get("AV9.x_m") is None


def test_reference_samples_are_the_reference_profile_at_every_sample(record):
    ref = reference_profile(record.scenario)
    samples = record.reference
    assert samples is record.reference   # computed once
    assert samples.position_m.shape == samples.speed_mps.shape == record.t_s.shape
    assert samples.position_m.tolist() == [ref.position_m(t) for t in record.t_s]
    assert samples.speed_mps.tolist() == [ref.speed_mps(t) for t in record.t_s]
    # the breakpoints of the paper's profile are not in the first 0.2 s: check a deceleration too
    late = dataclasses.replace(record, t_s=np.array([0.0, 24.0, 30.0, 36.0]))
    assert late.reference.speed_mps.tolist() == [ref.speed_mps(t) for t in (0.0, 24.0, 30.0, 36.0)]
    assert late.reference.position_m.tolist() == [ref.position_m(t) for t in (0.0, 24.0, 30.0, 36.0)]


def test_a_split_run_record_has_no_ecu_events_but_the_gateway_s(record):
    """The rig's record: no ECU in the process (fired None, errors NaN)."""
    nan = np.full_like(record.z1, np.nan)
    rig = RunResult(scenario=record.scenario, t_s=record.t_s, plant=record.plant, z1=nan, z2=nan,
                    v_star=nan, fired=None, applied=record.applied, frames=record.frames,
                    bus_frames=record.bus_frames, receiver_stats=[{} for _ in record.scenario.vehicles],
                    gateway_stats=record.gateway_stats, bus_config=record.bus_config,
                    log_path=record.log_path, fmu_path=record.fmu_path)
    assert "AV1.fired" not in rig and "AV1.applied" in rig
    with pytest.raises(KeyError, match="fired"):
        rig.signal("fired")
    assert np.isnan(rig["AV2.z2_x"]).all()
    s = summarize(rig)
    assert s["vehicles"][0]["neighbour_frames"] == {}
    assert s["bus"]["frames"] == record.bus_frames


def test_the_system_master_s_result_is_the_same_shape():
    t = np.arange(4) * 0.1
    outputs = {"ECU_1.updates": np.array([0, 1, 1, 2.0]), "AV1.x_m": t * 10, "AV1.vx_mps": t + 1,
               "ECU_2.updates": np.array([0, 0, 1, 1.0]), "AV2.x_m": t * 10 - 8, "AV2.vx_mps": t + 2,
               "CAN.frames_delivered": np.array([0, 2, 4, 6.0])}
    system = types.SimpleNamespace(components=[types.SimpleNamespace(name=n)
                                               for n in ("ECU_1", "ECU_2", "AV1", "AV2", "CAN")])
    res = SystemResult(t, outputs, system)
    assert isinstance(res, SignalRecord)
    assert res["AV1.x_m"] is outputs["AV1.x_m"]
    assert list(res) == list(outputs) and len(res) == len(outputs)
    assert res.components() == ("ECU_1", "ECU_2", "AV1", "AV2", "CAN")
    assert np.array_equal(res.signal("x_m"), np.stack([t * 10, t * 10 - 8], axis=1))
    assert np.array_equal(res.signal("updates")[:, 1], outputs["ECU_2.updates"])
    assert res.signals("x_m", "vx_mps").shape == (4, 2, 2)
    assert "CAN.frames_delivered" in res and "CAN.busy_s" not in res
    with pytest.raises(KeyError, match=r"AV3\.x_m"):
        res["AV3.x_m"]
    with pytest.raises(KeyError, match="z2_x"):
        res.signal("z2_x")


# ---- the summary's declared shape ---------------------------------------------------------

def _check(tp, value, path):
    """value (a summary, or part of one, as JSON holds it) has exactly the keys tp
    declares, all the way down."""
    if value is None:
        assert type(None) in typing.get_args(tp), f"{path}: None, declared {tp}"
        return
    if typing.is_typeddict(tp):
        assert isinstance(value, dict), path
        required, optional = tp.__required_keys__, tp.__optional_keys__
        assert required <= set(value), f"{path}: missing {sorted(required - set(value))}"
        assert set(value) <= required | optional, f"{path}: undeclared {sorted(set(value) - required - optional)}"
        hints = typing.get_type_hints(tp)
        for k, v in value.items():
            _check(hints[k], v, f"{path}.{k}")
        return
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in args if a is not type(None)]
        assert len(inner) == 1, f"{path}: declare one type besides None ({tp})"
        _check(inner[0], value, path)
    elif origin is list:
        assert isinstance(value, list), path
        for k, v in enumerate(value):
            _check(args[0], v, f"{path}[{k}]")
    elif origin is dict:
        assert isinstance(value, dict), path
        for k, v in value.items():
            _check(args[1], v, f"{path}[{k!r}]")


def test_summary_json_has_the_declared_shape(short_summary, periodic_summary):
    returned, on_disk = short_summary
    _check(Summary, on_disk, "summary")
    _check(Summary, json.loads(json.dumps(api._jsonable(returned))), "summary")
    # the parts a short run leaves None or empty have their shape in the periodic run
    assert periodic_summary["bus"]["rta"] and periodic_summary["bus"]["latency_s"]
    assert periodic_summary["bus"]["latency_by_id"]
    _check(Summary, periodic_summary, "summary")


# ---- compare ------------------------------------------------------------------------------

def test_headline_picks_a_run_s_numbers_from_its_summary(short_summary):
    s, on_disk = short_summary
    h = headline(s)
    assert set(h) == set(Headline.__annotations__)
    assert h["updates_per_vehicle"] == [v["control_updates"] for v in s["vehicles"]]
    assert h["updates"] == sum(h["updates_per_vehicle"]) > 0
    assert h["frames"] == s["bus"]["frames"] > 0
    assert h["peak_accel_mps2"] == max(v["peak_accel_mps2"] for v in s["vehicles"])
    assert h["max_error_m"] == s["formation"]["max_error_after_settling_m"]
    assert h["settling_time_s"] == s["formation"]["settling_time_s"]
    assert h["violations"] == s["constraints"]["violations"]
    for key in ("bitrate_bps", "offered_load_pct", "load_pct_mean", "load_pct_peak_10ms", "latency_s",
                "drops", "rta"):
        assert h[key] == s["bus"][key], key
    # the same from summary.json as from the summary in memory
    assert headline(on_disk) == json.loads(json.dumps(api._jsonable(h)))
    _check(Headline, headline(on_disk), "headline")


def test_paper_claim_and_the_comparison():
    def row(updates, settling):
        return {"updates": updates, "settling_time_s": settling}
    assert paper_claim({"switched": row(1, 1.0)}) == {"checked": False}
    rows = {"switched": row(10, 1.0), "fixed-delta1": row(20, 0.9), "fixed-delta2": row(5, 2.0)}
    assert paper_claim(rows) == {"checked": True, "fewer_updates_than_delta1": True,
                                 "faster_transient_than_delta2": True, "holds": True}
    # never settled: inf in memory, null in compare.json
    for never in (float("inf"), None):
        rows["switched"] = row(10, never)
        assert paper_claim(rows)["faster_transient_than_delta2"] is False
    c = comparison("paper", rows)
    assert c == {"scenario": "paper", "rules": rows, "claim": paper_claim(rows)}
    assert set(c) == set(Comparison.__annotations__)
    assert set(paper_claim(rows)) == Claim.__required_keys__ | Claim.__optional_keys__
