"""Bad input: one line naming the key and the rule, exit status 2, never a traceback."""

import re
import subprocess
import sys

import pytest

from fmu_setm.scenario import builtin_path, load_scenario, parse_scenario
from fmu_setm.errors import SetmError

from cli_text import one_message

# paper: the paper's scenario with every [trigger] key of the dynamic rule written out
# and the learning signal named
PAPER = builtin_path("paper").read_text()


def edited(old: str, new: str, count: int = 1) -> str:
    assert old in PAPER, old
    return PAPER.replace(old, new, count)


BAD = {
    "invalid TOML": ("k1_per_s = 1.0", "k1_per_s = = 1.0", "paper.toml", "invalid TOML"),
    "unknown key": ("k1_per_s = 1.0", "k1_per_s = 1.0\nk3_per_s = 1.0", "controller.k3_per_s", "unknown key"),
    "negative mass": ("mass_kg = 1700.0", "mass_kg = -1700.0", "vehicles[1].mass_kg", "must be in 50..100000 kg"),
    # a mass no float range survives: the first doStep used to refuse with no reason
    "vanishing mass": ("mass_kg = 1700.0", "mass_kg = 1e-300", "vehicles[1].mass_kg", "a road vehicle's mass"),
    "NaN mass": ("mass_kg = 1700.0", "mass_kg = nan", "vehicles[1].mass_kg", "must be finite"),
    "TOML nested 3,000 deep": ("k1_per_s = 1.0", "k1_per_s = 1.0\nk9 = " + "[" * 3000 + "]" * 3000, "paper.toml",
                               "nested too deeply"),
    "delta1 >= delta2": ("delta1 = 0.01", "delta1 = 0.6", "trigger.delta1", "0 < delta1 < delta2 < 1"),
    "vmin >= vmax": ("vx_mps = [3.0, 16.0]", "vx_mps = [16.0, 3.0]", "constraints.vx_mps", "must be below"),
    "initial speed outside": ("initial_speed_deviation_mps = [0.8, 0.0]", "initial_speed_deviation_mps = [4.5, 0.0]",
                              "vehicles[1].initial_speed_deviation_mps", "outside constraints.vx_mps"),
    "initial spacing outside": ("initial_deviation_m = [-2.5, 0.8]", "initial_deviation_m = [-8.0, 0.8]",
                                "initial_deviation_m", "outside constraints.spacing_m"),
    "wrong type": ("duration_s = 50.0", 'duration_s = "long"', "duration_s", "must be a number"),
    "unknown trigger mode": ('mode = "dynamic"', 'mode = "sometimes"', "trigger.mode", "unknown mode"),
    # the rules' parameters out of range (the dynamic rule, the state frames, the gains)
    "negative gain": ("k2_per_s = 4.0", "k2_per_s = -4.0", "controller.k2_per_s", "must be > 0"),
    "minimum inter-event time below two steps": ("min_inter_event_s = 0.02", "min_inter_event_s = 0.0015",
                                                 "trigger.min_inter_event_s", "below two steps"),
    "negative minimum inter-event time": ("min_inter_event_s = 0.02", "min_inter_event_s = -0.02",
                                          "trigger.min_inter_event_s", "must be >= 0"),
    "prediction threshold of 0": ("state_drift_m = 0.015", "state_drift_m = 0.0", "trigger.state_drift_m",
                                  "must be > 0"),
    "negative tolerance": ("accel_tol_mps2 = 0.15", "accel_tol_mps2 = -0.15", "trigger.accel_tol_mps2",
                           "must be > 0"),
    "theta of 0": ("dyn_theta = 1.0", "dyn_theta = 0.0", "trigger.dyn_theta", "must be > 0"),
    "unknown state policy": ('states = "on-drift"', 'states = "sometimes"', "trigger.states", "unknown policy"),
    "blend slower than the timeout": ("estimate_blend_s = 0.2", "estimate_blend_s = 2.0",
                                      "trigger.estimate_blend_s", "below bus.state_timeout_s"),
    "reference crosses a speed bound": ("speeds_mps = [12.0, 12.0, 6.0]", "speeds_mps = [12.0, 12.0, 2.5]",
                                        "reference.speeds_mps[2]", "must lie inside constraints.vx_mps"),
    "heartbeat not below the timeout": ("period_s = 0.001", "period_s = 0.001\nmax_silence_s = 1.0",
                                        "trigger.max_silence_s", "shorter than bus.state_timeout_s"),
    "unknown spacing barrier": ('spacing_barrier = "near-bounds"', 'spacing_barrier = "soft"',
                                "controller.spacing_barrier", "must be one of"),
    # SecOC's keys: named, never silently derived from the seed
    "secoc without keys": ("[plant]", '[security]\nmode = "secoc"\n\n[plant]', "security.key_file",
                           "protect against nobody who has the scenario"),
    "secoc with both kinds of keys": ("[plant]", '[security]\nmode = "secoc"\nkey_file = "k.json"\n'
                                      'derived_keys = true\n\n[plant]', "security.derived_keys", "not both"),
    "unknown learning signal": ('signal = "velocity"', 'signal = "speed"', "controller.rbf.signal", "must be one of"),
    "negative adaptation gain": ("gamma = 0.4", "gamma = -0.4", "controller.rbf.gamma", "must be >= 0"),
    "substeps that would hang": ("substeps = 1", "substeps = 1000000000", "plant.substeps", "must be in 1..1000"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_scenario_names_key_and_rule(case):
    old, new, key, rule = BAD[case]
    with pytest.raises(SetmError) as exc:
        parse_scenario(edited(old, new), "paper.toml")
    assert key in exc.value.key
    assert rule in str(exc.value)


@pytest.mark.parametrize("case", list(BAD))
def test_cli_exits_2_with_one_line(case, tmp_path):
    old, new, key, rule = BAD[case]
    f = tmp_path / "paper.toml"
    f.write_text(edited(old, new))
    proc = subprocess.run([sys.executable, "-m", "fmu_setm", "run", str(f), "--out", str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    line = one_message(proc.stderr)   # its wrapping at 100 columns undone
    assert key in line and rule in line
    assert not (tmp_path / "out" / "summary.json").exists()


def test_missing_file_exits_2(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "fmu_setm", "run", str(tmp_path / "nope.toml")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert re.search(r"nope\.toml: no such scenario file", one_message(proc.stderr))


def test_bad_bus_spec_exits_2(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "fmu_setm", "run", "--bus", "vcan0", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "--bus" in proc.stderr and "INTERFACE:CHANNEL" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_paper_scenario_loads_and_says_what_it_chose():
    sc = load_scenario("paper")
    assert [v.mass_kg for v in sc.vehicles] == [1800.0, 1700.0, 1750.0, 1850.0]
    assert sc.n_steps == 50000
    # followers start 2 to 3 m off their slots and at most 1 m/s off the reference speed
    for v in sc.vehicles[1:]:
        dev = (v.initial_deviation_m[0] ** 2 + v.initial_deviation_m[1] ** 2) ** 0.5
        assert 2.0 <= dev <= 3.0
        assert max(abs(x) for x in v.initial_speed_deviation_mps) <= 1.0
    assert "initial positional deviations" in PAPER


def test_scenario_show_prints_the_builtin_toml():
    proc = subprocess.run([sys.executable, "-m", "fmu_setm", "scenario", "show", "paper"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0
    assert parse_scenario(proc.stdout) == load_scenario("paper")


def test_a_periodic_rule_faster_than_the_step_is_refused():
    text = edited('mode = "dynamic"', 'mode = "periodic"').replace(
        'period_s = 0.001    # only used by mode = "periodic"', "period_s = 0.0005")
    with pytest.raises(SetmError) as exc:
        parse_scenario(text, "paper.toml")
    assert exc.value.key == "trigger.period_s" and "below the step" in str(exc.value)
