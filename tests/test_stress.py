"""The stress suite (fmu-setm stress), its built-in scenarios, plant_mass_kg, and the
load-time feasibility check (a scenario that starts closing on a bound faster than the
force limits can stop ends with exit 2 and the numbers)."""

import json
import subprocess
import sys

import pytest
from conftest import PLATOON64_GROUP

from fmu_setm import api, stress
from fmu_setm.cli import main
from fmu_setm.errors import InputError
from fmu_setm.scenario import builtin_path, build_law, load_scenario, parse_scenario, plant_start_values
from fmu_setm.scenario.feasibility import edge_demand
from fmu_setm.scenario.load import STRESS

from cli_text import assert_fits, joined, one_message

CUTIN = builtin_path("stress-cutin").read_text()
PAPER = builtin_path("paper").read_text()


def fmu_setm_cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "fmu_setm", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout)


def edited(text: str, *pairs) -> str:
    for old, new in pairs:
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    return text


# ---- the built-in stress scenarios ------------------------------------------------------------


def test_scenario_list_shows_the_stress_scenarios_with_their_description():
    proc = fmu_setm_cli("scenario", "list", timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert_fits(proc.stdout)
    lines = joined(proc.stdout)   # an entry longer than 100 columns wraps
    head = lines.index(next(line for line in lines if line.startswith("stress scenarios (")))
    assert lines[0].startswith("paper: ")
    assert not any(line.startswith("stress-") for line in lines[:head])
    for name in STRESS:
        assert f"{name}: {load_scenario(name).description}" in lines[head + 1:]


# what each one changes against the paper's scenario: the one thing made to bind
BINDS = {
    "stress-vx": lambda sc: sc.constraints.vx_mps == [3.0, 12.5] and sc.reference.speeds_mps[0] == 12.0,
    "stress-vy": lambda sc: sc.constraints.vy_mps == [-0.4, 0.4]
    and all(abs(v.initial_deviation_m[1]) >= 2.5 for v in sc.vehicles[1:]),
    "stress-cutin": lambda sc: sc.constraints.spacing_m == [10.5, 14.5],
    "stress-catchup": lambda sc: sc.controller.max_relative_speed_mps == 3.0,
    "stress-mass": lambda sc: all(v.plant_mass_kg in (pytest.approx(1.2 * v.mass_kg), pytest.approx(0.8 * v.mass_kg))
                                  for v in sc.vehicles),
}


@pytest.mark.parametrize("name", STRESS)
def test_each_stress_scenario_loads_and_binds_one_thing_with_the_default_gains(name):
    sc = load_scenario(name)
    paper = load_scenario("paper")
    assert sc.name == name and sc.description
    assert 20.0 <= sc.duration_s <= 30.0
    assert BINDS[name](sc)
    # the default scenario's gains (only the catch-up case changes its catch-up speed)
    default = paper.controller
    k = sc.controller
    assert (k.k1_per_s, k.k2_per_s, k.kd_per_s, k.rbf) == (default.k1_per_s, default.k2_per_s,
                                                             default.kd_per_s, default.rbf)
    if name != "stress-catchup":
        assert k.max_relative_speed_mps == default.max_relative_speed_mps
    assert sc.constraints.at_actuator is paper.constraints.at_actuator is True
    # everything not made to bind is the paper's (but the periodic baseline the paper
    # records, measured on its own 50 s run)
    import dataclasses
    trigger = dataclasses.replace(paper.trigger, baseline_period_s=sc.trigger.baseline_period_s)
    assert (sc.step_s, sc.seed, sc.formation, sc.plant, sc.bus, sc.trigger) == \
        (paper.step_s, paper.seed, paper.formation, paper.plant, paper.bus, trigger)
    assert [v.mass_kg for v in sc.vehicles] == [v.mass_kg for v in paper.vehicles]


def test_every_stress_case_is_built_from_a_builtin_scenario():
    assert stress.names()[:len(STRESS)] == list(STRESS)
    assert set(api.COMPARE_MODES) <= set(stress.names())
    assert {"platoon32", "platoon64"} <= set(stress.names())
    case = next(c for c in stress.CASES if c.name == "fixed-delta2")
    sc = stress.case_scenario(case)
    paper = load_scenario("paper")
    assert (sc.trigger.mode, sc.trigger.fixed_delta) == ("fixed", paper.trigger.delta2)
    assert sc.duration_s == stress.RULE_DURATION_S
    assert stress.case_scenario(case, duration_s=0.5).duration_s == 0.5
    with pytest.raises(InputError, match="duration_s"):
        stress.case_scenario(case, duration_s=0.0)


def test_plant_mass_goes_to_the_plant_and_the_nominal_mass_to_the_controller():
    sc = load_scenario("stress-mass")
    for i, v in enumerate(sc.vehicles):
        assert plant_start_values(sc, i)["mass_kg"] == v.plant_mass_kg != v.mass_kg
        assert build_law(sc, i).mass_kg == v.mass_kg
    paper = load_scenario("paper")   # without the key, the plant's mass is mass_kg
    assert [plant_start_values(paper, i)["mass_kg"] for i in range(4)] == [v.mass_kg for v in paper.vehicles]
    with pytest.raises(InputError) as exc:
        parse_scenario(edited(PAPER, ("mass_kg = 1700.0\n", "mass_kg = 1700.0\nplant_mass_kg = -1.0\n")))
    assert exc.value.key == "vehicles[1].plant_mass_kg"


# ---- feasibility at load time -------------------------------------------------------------------

INFEASIBLE = {
    # AV4 0.3 m above the lower spacing bound behind AV3, closing at 3 m/s
    "closing": (CUTIN, [("initial_deviation_m = [1.1, 0.0]", "initial_deviation_m = [1.6, 0.0]"),
                        ("initial_speed_deviation_mps = [2.5, 0.0]", "initial_speed_deviation_mps = [3.0, 0.0]")],
                "vehicles[3].initial_speed_deviation_mps",
                "closing on AV3 at 3.00 m/s, 0.30 m above spacing_m[0]: needs 15.00 m/s^2 of relative "
                "deceleration, the force limits give 7.95 m/s^2"),
    # AV2 0.3 m below the upper spacing bound ahead of AV1, pulling away at 3 m/s
    "opening": (CUTIN, [("initial_deviation_m = [-0.5, 0.3]\ninitial_speed_deviation_mps = [0.3, 0.0]",
                         "initial_deviation_m = [2.2, 0.0]\ninitial_speed_deviation_mps = [3.0, 0.0]")],
                "vehicles[1].initial_speed_deviation_mps",
                "opening from AV1 at 3.00 m/s, 0.30 m below spacing_m[1]: needs 15.00 m/s^2 of relative "
                "deceleration, the force limits give 8.29 m/s^2"),
    # AV4 0.25 m above the lower bound beside AV1, moving toward it sideways at 1.4 m/s:
    # only the lateral force limits (3000 N each) can stop it
    "lateral": (PAPER, [("initial_deviation_m = [-2.2, 1.6]          # 2.72 m off its slot\n"
                         "initial_speed_deviation_mps = [0.6, 0.0]",
                         "initial_deviation_m = [0.0, -6.75]\ninitial_speed_deviation_mps = [0.6, -1.4]")],
                "vehicles[3].initial_speed_deviation_mps",
                "closing on AV1 at 1.40 m/s, 0.25 m above spacing_m[0]: needs 3.92 m/s^2 of relative "
                "deceleration, the force limits give 3.29 m/s^2"),
}


@pytest.mark.parametrize("case", list(INFEASIBLE))
def test_an_infeasible_start_fails_to_load_with_the_numbers(case, tmp_path):
    base, edits, key, rule = INFEASIBLE[case]
    f = tmp_path / "infeasible.toml"
    f.write_text(edited(base, *edits))
    with pytest.raises(InputError) as exc:
        load_scenario(f)
    assert exc.value.exit_code == 2
    assert (exc.value.key, exc.value.rule) == (key, rule)


@pytest.mark.parametrize("case", ["closing", "lateral"])
def test_scenario_check_exits_2_with_one_line_of_numbers(case, tmp_path):
    base, edits, key, rule = INFEASIBLE[case]
    f = tmp_path / "infeasible.toml"
    f.write_text(edited(base, *edits))
    proc = fmu_setm_cli("scenario", "check", f, timeout=120)
    assert proc.returncode == 2
    assert one_message(proc.stderr) == f"fmu-setm: error: {key}: {rule}"   # its wrapping undone


def test_the_cut_in_is_feasible_and_binds():
    sc = load_scenario("stress-cutin")
    e = edge_demand(sc, 2, 3)   # AV3-AV4
    assert e["closing"] and e["mover"] == 3
    assert e["room_m"] == pytest.approx(0.8) and e["rate_mps"] == pytest.approx(2.5)
    assert e["needed_mps2"] == pytest.approx(2.5 ** 2 / 1.6)
    assert e["available_mps2"] == pytest.approx(9000 / 1850 + 5400 / 1750)
    proc = fmu_setm_cli("scenario", "check", builtin_path("stress-cutin"), timeout=120)
    assert proc.returncode == 0, proc.stderr


# ---- fmu-setm stress --------------------------------------------------------------------------


def test_stress_cli_on_one_short_scenario_prints_its_table_and_writes_stress_json(tmp_path):
    out = tmp_path / "stress"
    proc = fmu_setm_cli("stress", "--only", "stress-cutin", "--duration", "0.5", "--out", out)
    data = json.loads((out / "stress.json").read_text())
    (row,) = data["rows"]
    assert row["name"] == "stress-cutin" and row["duration_s"] == 0.5 and row["vehicles"] == 4
    assert proc.returncode == (1 if row["violations"] else 0), proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].split()[:3] == ["scenario", "viol", "vx"]
    assert_fits(proc.stdout, proc.stderr)
    assert any(line.split()[:1] == ["stress-cutin"] for line in lines)
    assert max(len(line) for line in lines if not line.startswith("wrote ")) <= 100   # but the path
    summary = json.loads((out / row["summary"]).read_text())
    assert summary["scenario"] == "stress-cutin" and summary["figures"] == []
    assert row["spacing_margin_low_m"] == pytest.approx(summary["constraints"]["min_spacing_m"] - 10.5)


def fake_summary(violations: int, weight_norm=None) -> dict:
    vehicle = {"control_updates": 100, "vx_margin_low_mps": 1.0, "vx_margin_high_mps": -0.25,
               "vy_margin_low_mps": 0.5, "vy_margin_high_mps": 0.5}
    if weight_norm is not None:
        vehicle["max_weight_norm"] = weight_norm
    return {"scenario": "x", "duration_s": 1.0, "trigger": {"mode": "switched"},
            "vehicles": [vehicle, dict(vehicle, control_updates=300)],
            "constraints": {"violations": violations, "min_spacing_m": 4.0, "max_spacing_m": 21.0,
                            "spacing_bounds_m": [5.0, 20.0]},
            "formation": {"settling_time_s": float("inf"), "final_error_m": 12.345}}


@pytest.mark.parametrize("violations, status", [(7, 1), (0, 0)])
def test_stress_exits_1_when_a_row_violates(violations, status, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(api, "run", lambda sc, out, **kw: fake_summary(violations))
    assert main(["stress", "--only", "stress-vx", "stress-mass", "--out", str(tmp_path)]) == status
    text = capsys.readouterr().out
    row = next(line for line in text.splitlines() if line.split()[:1] == ["stress-vx"])
    # viol, margins vx lo/hi vy lo/hi sp lo/hi, never settled, final, most updates, no |W| yet
    assert row.split()[1:12] == [str(violations), "1.00", "-0.25", "0.50", "0.50", "-1.00", "-1.00",
                                 "never", "12.3", "300", "-"]
    assert (f"2 of 2 scenarios broke a bound: stress-vx, stress-mass" if violations
            else "0 of 2 scenarios broke a bound") in text
    data = json.loads((tmp_path / "stress.json").read_text())
    assert data["violating"] == (["stress-vx", "stress-mass"] if violations else [])
    assert data["rows"][0]["settling_time_s"] is None and data["rows"][0]["mean_updates_per_vehicle"] == 200


def test_stress_reports_the_weight_norm_and_skips_what_is_not_built_in(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(api, "run", lambda sc, out, **kw: fake_summary(0, weight_norm=2.5))
    monkeypatch.setattr(stress, "CASES", stress.CASES + (stress.StressCase("platoon99", "platoon99"),))
    assert main(["stress", "--only", "switched", "platoon99", "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert next(line for line in text.splitlines() if line.split()[:1] == ["switched"]).split()[11] == "2.50"
    assert "skipped platoon99: not a built-in scenario yet" in text
    data = json.loads((tmp_path / "stress.json").read_text())
    assert [r["name"] for r in data["rows"]] == ["switched"]
    assert data["skipped"][0]["name"] == "platoon99"


def test_stress_table_fits_100_columns_at_its_widest():
    from fmu_setm.cli.stress import report
    wide = {"name": "stress-catchup", "violations": 25000, "vx_margin_low_mps": -1234.5,
            "vx_margin_high_mps": -99.99, "vy_margin_low_mps": -9.999, "vy_margin_high_mps": 9999.0,
            "spacing_margin_low_m": -1e3, "spacing_margin_high_m": -123.456, "settling_time_s": 29.99,
            "final_error_m": 1234.5, "max_updates_per_vehicle": 25000, "max_weight_norm": 9999.0,
            "wall_s": 12345.0}
    text = report({"rows": [wide] * 3, "skipped": [{"name": "platoon64", "reason": "x " * 80}],
                   "violating": stress.names()})
    assert max(map(len, text.splitlines())) <= 100


def test_stress_rejects_unknown_names_and_bad_durations(tmp_path):
    proc = fmu_setm_cli("stress", "--only", "nope", "--out", tmp_path, timeout=120)
    assert proc.returncode == 2 and "invalid choice: 'nope'" in one_message(proc.stderr)
    proc = fmu_setm_cli("stress", "--duration", "0", "--out", tmp_path, timeout=120)
    assert proc.returncode == 2 and "--duration" in proc.stderr
    with pytest.raises(InputError, match="unknown stress scenario"):
        stress.stress(["nope"], tmp_path)
    assert not (tmp_path / "stress.json").exists()


# ---- the verdicts: every stress scenario within its bounds ----------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.xdist_group(name=PLATOON64_GROUP))
                                  if n == "platoon64" else n for n in stress.names()])
def test_stress_scenario_keeps_its_bounds(name, tmp_path, fmu_dir, request):
    if not stress.is_builtin(next(c for c in stress.CASES if c.name == name).scenario):
        pytest.skip(f"{name} is not a built-in scenario yet")
    if name == "platoon64":
        # the case's 20 s and 5 s more, in the run test_platoons' settling check reads too
        # (a run's first 20 s do not depend on how long it goes on)
        (row,) = request.getfixturevalue("platoon64_stress")[1]["rows"]
        assert row["duration_s"] >= stress.PLATOON_DURATION_S
    else:
        (row,) = stress.stress([name], tmp_path, fmu_dir=fmu_dir)["rows"]
    assert row["violations"] == 0, row
