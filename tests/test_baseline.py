"""The cheapest periodic baseline: the rule that picks it, the search through the command
line, the scenario key that records it, and (slow) that the paper's recorded baseline is
right."""

import dataclasses
import json
import math
import subprocess
import sys

import pytest

from fmu_setm import api
from fmu_setm.errors import InputError
from fmu_setm.results.baseline import (CANDIDATE_PERIODS_S, MAX_OFFERED_LOAD_PCT, BaselineSearch,
                                       baseline_search, candidate, runs_on_the_bus)
from fmu_setm.scenario import builtin_path, load_scenario
from fmu_setm.scenario.load import parse_scenario

INF = float("inf")


def _row(settling, violations, offered):
    return {"updates": 1, "settling_time_s": settling, "violations": violations, "offered_load_pct": offered}


def test_the_rule_settles_keeps_the_bounds_and_fits_the_bus():
    assert runs_on_the_bus(10.0, 0, MAX_OFFERED_LOAD_PCT)
    assert not runs_on_the_bus(INF, 0, 50.0)
    assert not runs_on_the_bus(None, 0, 50.0)      # never settled, as compare.json holds it
    assert not runs_on_the_bus(10.0, 1, 50.0)
    assert not runs_on_the_bus(10.0, 0, 100.01)


def test_the_longest_period_that_runs_is_the_baseline():
    rows = [candidate(0.001, _row(INF, 0, 173.0)), candidate(0.01, _row(8.0, 0, 17.0)),
            candidate(0.02, _row(9.0, 0, 9.0)), candidate(0.05, _row(INF, 0, 3.0)),
            candidate(0.1, _row(12.0, 3, 2.0))]
    res = baseline_search("paper-published", 50.0, 500000, rows)
    assert res["baseline_period_s"] == 0.02
    assert [c["runs"] for c in res["candidates"]] == [False, True, True, False, False]
    assert set(res) == set(BaselineSearch.__annotations__)
    assert baseline_search("paper-published", 50.0, 500000, rows[:1])["baseline_period_s"] is None


def test_baseline_period_is_a_trigger_key_checked_at_load():
    text = builtin_path("paper-published").read_text()
    assert "baseline_period_s" in text and "fmu-setm compare --find-baseline" in text
    assert load_scenario("platoon16").trigger.baseline_period_s == 0.001   # default: 1 kHz
    for bad in ("0.0", "-0.02"):
        edited = text.replace("\nbaseline_period_s = ", f"\nbaseline_period_s = {bad}  # ", 1)
        with pytest.raises(InputError) as exc:
            parse_scenario(edited)
        assert exc.value.key == "trigger.baseline_period_s"


def test_the_paper_records_a_candidate_slower_than_1_khz():
    p = load_scenario("paper-published").trigger.baseline_period_s
    assert p in CANDIDATE_PERIODS_S and p > 0.001


def test_find_baseline_through_the_command_line(tmp_path):
    short = tmp_path / "short.toml"
    short.write_text(builtin_path("paper-published").read_text().replace("duration_s = 50.0", "duration_s = 0.3")
                     .replace('name = "paper-published"', 'name = "short"'))
    proc = subprocess.run([sys.executable, "-m", "fmu_setm", "compare", str(short), "--find-baseline",
                           "--out", str(tmp_path / "b")], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""          # no progress bar off a terminal
    res = json.loads((tmp_path / "b" / "baseline.json").read_text())
    assert [c["period_s"] for c in res["candidates"]] == list(CANDIDATE_PERIODS_S)
    for c in res["candidates"]:
        assert f"\n{1000 * c['period_s']:>9g}  " in proc.stdout
        settled = c["settling_time_s"] is not None
        assert c["runs"] == (settled and c["violations"] == 0 and c["offered_load_pct"] <= 100.0)
    # at 1 kHz the four vehicles ask more of the 500 kbit/s bus than it has
    assert res["candidates"][0]["offered_load_pct"] > 100.0 and not res["candidates"][0]["runs"]
    assert max(map(len, proc.stdout.splitlines())) <= 100
    assert "baseline:" in proc.stdout


def test_find_baseline_refuses_modes_and_bad_periods(tmp_path):
    from fmu_setm import cli
    assert cli.main(["compare", "paper-published", "--find-baseline", "--modes", "periodic",
                     "--out", str(tmp_path / "x")]) == 2
    with pytest.raises(InputError, match="periods"):
        api.find_baseline("paper-published", tmp_path / "y", periods=(0.0, 0.01))


def _periodic(sc, period_s, out, fmu_dir):
    variant = dataclasses.replace(sc, trigger=dataclasses.replace(sc.trigger, mode="periodic", period_s=period_s))
    s = api.run(variant, out, figures=False, fmu_dir=fmu_dir)
    return (s["formation"]["settling_time_s"], s["constraints"]["violations"], s["bus"]["offered_load_pct"])


@pytest.mark.slow
def test_the_paper_s_recorded_baseline_is_the_slowest_periodic_rate_that_runs(tmp_path, fmu_dir):
    """The periodic rule at [trigger] baseline_period_s settles with no violation within the
    bus; at the next longer candidate it does not settle, or breaks a bound."""
    sc = load_scenario("paper-published")
    p = sc.trigger.baseline_period_s
    settling, violations, offered = _periodic(sc, p, tmp_path / "at", fmu_dir)
    assert math.isfinite(settling) and violations == 0 and offered <= 100.0, (settling, violations, offered)
    longer = [q for q in CANDIDATE_PERIODS_S if q > p]
    if longer:
        settling, violations, offered = _periodic(sc, longer[0], tmp_path / "next", fmu_dir)
        assert not runs_on_the_bus(settling, violations, offered), (longer[0], settling, violations, offered)
