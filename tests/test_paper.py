"""The paper's scenario, 50 s at 1 ms, checked against what the issue asks of it."""

import can
import pytest

from fmu_setm import api

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def compared(tmp_path_factory, fmu_dir):
    """`fmu-setm compare` of the switched rule against each fixed threshold, 50 s each."""
    out = tmp_path_factory.mktemp("compare")
    return out, api.compare("paper-published", out, modes=["fixed-delta1", "fixed-delta2", "switched"], fmu_dir=fmu_dir)


@pytest.fixture(scope="module")
def paper(compared):
    """The paper's run: the comparison's switched one, the paper's own rule (compare runs
    the scenario as it is under it, figures off), not a fourth 50 s run."""
    import json
    from fmu_setm.scenario import load_scenario
    assert load_scenario("paper-published").trigger.mode == api.COMPARE_MODES["switched"]["mode"]
    out = compared[0] / "switched"
    s = json.loads((out / api.SUMMARY).read_text())
    assert s["scenario"] == "paper-published" and s["duration_s"] == 50.0 and s["trigger"]["mode"] == "switched"
    return out, s


def test_every_vehicle_updates_at_most_600_times(paper):
    _, s = paper
    for v in s["vehicles"]:
        assert v["control_updates"] <= 600, v
        assert v["reduction_pct"] >= 98.6
        assert v["min_inter_event_s"] > 0


def test_no_constraint_violation_and_no_nan(paper):
    _, s = paper
    c = s["constraints"]
    assert c["violations"] == 0 and not c["nan"]
    lo, hi = c["spacing_bounds_m"]
    assert lo < c["min_spacing_m"] and c["max_spacing_m"] < hi
    for v in s["vehicles"]:
        assert min(v["vx_margin_low_mps"], v["vx_margin_high_mps"], v["vy_margin_low_mps"],
                   v["vy_margin_high_mps"]) > 0


def test_formation_settles_within_2_5_s_and_stays(paper):
    _, s = paper
    f = s["formation"]
    assert f["settling_time_s"] <= 2.5
    assert f["max_error_after_settling_m"] < 0.5       # through the deceleration at 25..35 s
    assert f["final_error_m"] < 0.1


def test_log_holds_every_counted_frame(paper):
    out, s = paper
    n = sum(1 for _ in can.LogReader(str(out / "bus.log")))
    assert n == s["bus"]["frames"] == sum(v["frames_sent"] for v in s["vehicles"])


def test_the_bus_log_is_the_recorded_one(paper):
    """Speed-ups change no result: the paper scenario's bus.log (every frame, its time and
    bytes) hashes to the value recorded in tests/data/paper_bus_log.sha256. Update that
    file only in a commit that says which behaviour changed and why."""
    import hashlib
    from pathlib import Path
    out, _ = paper
    recorded = (Path(__file__).parent / "data" / "paper_bus_log.sha256").read_text().split()[0]
    assert hashlib.sha256((out / "bus.log").read_bytes()).hexdigest() == recorded


def test_no_neighbour_is_taken_for_dead_and_the_weights_stay_in_their_ball(paper):
    _, s = paper
    assert s["bus"]["neighbour_silences"] == []
    for v in s["vehicles"]:
        assert 0.0 < v["max_weight_norm"] <= 0.5 / 1.0      # R = max_drift / max ||phi|| < 0.5
        assert v["state_broadcasts"] >= 50 / 0.5 - 1        # the heartbeat, at least every 0.5 s


def test_switched_beats_each_fixed_threshold(compared):
    _, c = compared
    assert c["claim"]["holds"], c["claim"]
    assert all(r["violations"] == 0 for r in c["rules"].values())
