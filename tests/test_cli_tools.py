"""build-fmus, compare and bench through the CLI, on a short cut of the paper scenario."""

import json
import subprocess
import sys

import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from fmu_setm import api
from fmu_setm.scenario import builtin_path

from cli_text import assert_fits


@pytest.fixture
def short_toml(tmp_path):
    f = tmp_path / "short.toml"
    # the paper's rule as published: one command and one state frame per event
    f.write_text(builtin_path("paper-published").read_text().replace("duration_s = 50.0", "duration_s = 0.3")
                 .replace('name = "paper-published"', 'name = "short"'))
    return f


def cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "fmu_setm", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout)


def test_build_fmus_writes_a_valid_plant_fmu(tmp_path):
    proc = cli("build-fmus", "--out", tmp_path / "fmus")
    assert proc.returncode == 0, proc.stderr
    assert_fits(proc.stdout, proc.stderr)
    fmu = tmp_path / "fmus" / "FmuSetmVehiclePlant.fmu"
    assert validate_fmu(str(fmu)) == []
    md = read_model_description(str(fmu))
    assert md.coSimulation is not None and md.fmiVersion == "2.0"


def test_compare_runs_every_rule_and_checks_the_claim(short_toml, tmp_path, fmu_dir):
    res = api.compare(str(short_toml), tmp_path, fmu_dir=fmu_dir)
    assert list(res["rules"]) == list(api.COMPARE_MODES)
    per = res["rules"]["periodic"]
    # 1 kHz x 4 vehicles x 2 frames of ~110 bits offer ~176 % of a 500 kbit/s bus; the
    # actuator commands (ids 0x081..) win every arbitration against the state
    # broadcasts (0x101..), so each vehicle's 301 commands get through but the one
    # still on the wire at the end, while the broadcasts starve and overflow
    assert per["updates_per_vehicle"] == [300] * 4
    assert per["offered_load_pct"] > 150 and per["load_pct_mean"] <= 100.0 + 1e-9
    assert per["drops"] > 0
    assert per["frames"] < 2 * 4 * 301
    for name, row in res["rules"].items():
        assert row["violations"] == 0, name
        if name != "periodic":
            assert row["drops"] == 0
            # one command and one state per event; the last event's may be still queued
            assert 2 * row["updates"] - row["frames"] in range(0, 5)
    assert res["rules"]["switched"]["updates"] < per["updates"]
    assert set(res["claim"]) >= {"fewer_updates_than_delta1", "faster_transient_than_delta2", "holds"}
    assert json.loads((tmp_path / "compare.json").read_text())["rules"]["mixed"]["updates"] == \
        res["rules"]["mixed"]["updates"]


def test_compare_cli_prints_one_table(short_toml, tmp_path):
    proc = cli("compare", short_toml, "--out", tmp_path, "--modes", "periodic,switched")
    assert proc.returncode == 0, proc.stderr
    assert "periodic" in proc.stdout and "switched" in proc.stdout and "mixed" not in proc.stdout
    bad = cli("compare", short_toml, "--out", tmp_path, "--modes", "sometimes")
    assert bad.returncode == 2 and "--modes" in bad.stderr and "Traceback" not in bad.stderr


def test_bench_reports_wall_time_floor_and_ratio(short_toml):
    proc = cli("bench", short_toml, "--json", "--profile-s", "0.1")
    assert proc.returncode == 0, proc.stderr
    r = json.loads(proc.stdout)
    assert r["steps"] == 300
    assert r["wall_s"] > 0 and r["floor_wall_s"] > 0
    assert r["ratio_to_floor"] == pytest.approx(r["wall_s"] / r["floor_wall_s"])
    assert r["real_time_factor"] == pytest.approx(0.3 / r["wall_s"])
    assert sum(r["profile_share_pct"].values()) == pytest.approx(100.0)
    assert any("plant FMU" in k for k in r["profile_share_pct"])
    # a fresh interpreter to the first step: more than starting Python, less than a run
    assert 0.05 < r["startup_s"] < 60.0
    # per vehicle-step, and the target's budget: 1 ms / 15 / 4 vehicles
    assert r["us_per_vehicle_step"] == pytest.approx(1e6 * r["wall_s"] / (4 * 300))
    assert r["floor_us_per_vehicle_step"] == pytest.approx(1e6 * r["floor_wall_s"] / (4 * 300))
    assert r["target_us_per_vehicle_step"] == pytest.approx(1000.0 / 15 / 4)
    assert r["lean_step_us"] > 0
    assert r["floor_plus_lean_real_time_factor"] == pytest.approx(
        1000.0 / ((r["floor_us_per_vehicle_step"] + r["lean_step_us"]) * 4))
    text = cli("bench", short_toml, "--profile-s", "0.1")
    assert "the leanest non-firing ECU step" in text.stdout and "15 x real time allows 16.7 us" in text.stdout
    assert "top functions:" in text.stdout
    assert_fits(text.stdout, text.stderr)


@pytest.mark.parametrize("vehicle", [0, 1, 3])
def test_the_lean_step_computes_the_z2_and_the_decision_of_the_law(vehicle):
    """The bench's lower bound is honest only if it computes what the ECU needs: z2 as
    law.errors gives it, and the switched rule's decision, over states inside the speed
    map's edges (spacing near and past its bounds, the clip and the clamp engaged)."""
    import random

    from fmu_setm.control.trigger import switched_fires
    from fmu_setm.scenario import load_scenario
    from fmu_setm.scenario.derive import build_law
    from fmu_setm.sim.bench import lean_step
    sc = load_scenario("paper-published")   # the lean step is the published law's
    law = build_law(sc, vehicle)
    t = sc.trigger
    step = lean_step(law, t.delta1, t.delta2, t.eps)
    rng = random.Random(vehicle)
    (xlo, xhi), (ylo, yhi) = law.bounds.vx_mps, law.bounds.vy_mps
    fired = set()
    for _ in range(2000):
        px, py = rng.uniform(-40, 40), rng.uniform(-5, 5)
        vx, vy = rng.uniform(xlo + 0.1, xhi - 0.1), rng.uniform(ylo + 0.1, yhi - 0.1)
        # neighbours from 4 m (inside the spacing bound) to 22 m (outside) away
        neigh = [(px + rng.uniform(-22, 22), py + rng.uniform(-4, 4)) for _ in law.neighbours]
        p_ref, v_ref = rng.uniform(-40, 40), rng.uniform(xlo, xhi)
        err = law.errors((px, py), (vx, vy), neigh, (p_ref, 0.0), (v_ref, 0.0))
        # the z2 of the last event: near this one (holds) or far from it (fires)
        scale = rng.choice((1e-4, 1e-2, 1.0)) * max(abs(err.z2[0]) + abs(err.z2[1]), 1e-3)
        event = (err.z2[0] + rng.uniform(-scale, scale), err.z2[1] + rng.uniform(-scale, scale))
        fires, z2x, z2y = step(px, py, vx, vy, neigh, p_ref, v_ref, event)
        assert (z2x, z2y) == pytest.approx(err.z2, rel=1e-12, abs=1e-12)
        e2 = (event[0] - err.z2[0]) ** 2 + (event[1] - err.z2[1]) ** 2
        z2n2 = err.z2[0] ** 2 + err.z2[1] ** 2
        if abs(e2 - z2n2 * t.delta1) > 1e-9 and abs(e2 - z2n2 * t.delta2) > 1e-9:
            assert fires == switched_fires(e2, z2n2, t.delta1, t.delta2, t.eps)
        fired.add(fires)
    assert fired == {True, False}


def test_bench_vehicles_prints_the_cost_per_vehicle_step_of_each_size():
    proc = cli("bench", "--vehicles", "4,2", "--duration", "0.05", "--json")
    assert proc.returncode == 0, proc.stderr
    r = json.loads(proc.stdout)
    assert [x["vehicles"] for x in r["sizes"]] == [2, 4]          # smallest first
    for x in r["sizes"]:
        assert x["steps"] == 50
        assert x["us_per_vehicle_step"] == pytest.approx(1e6 * x["wall_s"] / (x["vehicles"] * 50))
        assert x["floor_us_per_vehicle_step"] == pytest.approx(1e6 * x["floor_wall_s"] / (x["vehicles"] * 50))
        assert x["ratio_to_smallest"] == pytest.approx(x["us_per_vehicle_step"] / r["sizes"][0]["us_per_vehicle_step"])
    text = cli("bench", "--vehicles", "2", "--duration", "0.02")
    assert text.returncode == 0 and "ratio to N=2" in text.stdout, text.stderr
    for bad, word in (("3", "even"), ("66", "64"), ("4,x", "not a list")):
        out = cli("bench", "--vehicles", bad, "--duration", "0.02")
        assert out.returncode == 2 and "--vehicles" in out.stderr and word in out.stderr, out.stderr
        assert "Traceback" not in out.stderr


def test_bench_times_the_exported_system_under_each_master(short_toml):
    proc = cli("bench", short_toml, "--json", "--profile-s", "0", "--exported")
    assert proc.returncode == 0, proc.stderr
    r = json.loads(proc.stdout)
    assert set(r["exported_wall_s"]) == {"fmu-setm cosim", "fmpy simulate_ssp", "libcosim"}
    for master, wall in r["exported_wall_s"].items():
        assert wall > 0
        assert r["exported_ratio_to_full"][master] == pytest.approx(wall / r["wall_s"])
    text = cli("bench", short_toml, "--profile-s", "0", "--exported")
    assert text.returncode == 0, text.stderr
    assert "exported system (wall s, x real time, x the in-process run's wall time):" in text.stdout
    rows = [line for line in text.stdout.splitlines() if line.strip().split(":")[0] in r["exported_wall_s"]]
    assert len(rows) == 3 and all(line.startswith("    ") and "s wall" in line for line in rows), rows
    assert_fits(text.stdout, text.stderr)
