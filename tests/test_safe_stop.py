"""The safe stop keeps the margin the scenario names (issue 23, item 8): every vehicle's
ECU dying at 1, 4 and 24 s of the paper's scenario as published (fault-ecu-dead, run 10 s
past the death), in process. The dead vehicle's actuator brakes in its safe state from
its own sensors; its neighbours, live and event-triggered, brake behind it or pull away
in front. What must hold: at least [constraints] safe_stop_margin_m (1 m by default)
between every communicating pair and each spacing bound, the whole run; 0 violating
steps; the safe state entered within a command timeout and a heartbeat of the death.

The pairs: AV2 and AV3 lead their lanes (a dead one brakes in front of AV1 and AV4,
pressing the lower bound), AV1 and AV4 follow (a dead one falls back, pressing the upper
bound of its spacing to the vehicle ahead)."""

import dataclasses
import re
from pathlib import Path

import pytest

from fmu_setm import api
from fmu_setm.errors import InputError
from fmu_setm.scenario import load_scenario
from fmu_setm.scenario.model import FaultConfig

DEATHS_S = (1.0, 4.0, 24.0)
README = " ".join((Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8").split())
METHOD = " ".join((Path(__file__).resolve().parents[1] / "docs" / "method.md").read_text(encoding="utf-8").split())
AFTER_S = 10.0


def _params():
    # one xdist group per vehicle: its three runs in one worker, the four spread
    return [pytest.param(v, marks=pytest.mark.xdist_group(name=f"safe-stop-{v}"), id=f"AV{v}") for v in (1, 2, 3, 4)]


@pytest.fixture(scope="module", params=_params())
def deaths(request, tmp_path_factory):
    v = request.param
    base = load_scenario("fault-ecu-dead")
    out = {}
    for t in DEATHS_S:
        sc = dataclasses.replace(base, duration_s=t + AFTER_S, faults=[FaultConfig(kind="silent", vehicle=v, from_s=t)])
        out[t] = (sc, api.run(sc, tmp_path_factory.mktemp(f"dead-{v}-{t:g}"), figures=False))
    return v, out


def test_a_dead_ecus_safe_stop_keeps_the_named_margin_to_both_spacing_bounds(deaths):
    v, runs = deaths
    for t, (sc, s) in runs.items():
        c, lo, hi = s["constraints"], *sc.constraints.spacing_m
        margin = sc.constraints.safe_stop_margin_m
        assert margin == 1.0                       # the documented default
        assert c["violations"] == 0, (v, t)
        assert c["min_spacing_m"] - lo >= margin, (v, t, c["min_spacing_m"])
        assert hi - c["max_spacing_m"] >= margin, (v, t, c["max_spacing_m"])
        # the README's span ("1.049 to 1.100 m kept to both bounds") holds every run's
        # margin (its ends, over all twelve runs: `python3 docs/measure.py safestop`)
        kept_lo, kept_hi = map(float, re.search(r"dying at 1, 4 or 24 s \(([\d.]+) to ([\d.]+) m kept to both bounds",
                                                README).groups())
        assert f"dying at 1, 4 and 24 s, {kept_lo:.3f} to {kept_hi:.3f} m to both spacing bounds" in METHOD  # the same
        kept = round(min(c["min_spacing_m"] - lo, hi - c["max_spacing_m"]), 3)
        assert kept_lo <= kept <= kept_hi, (v, t, kept)


def test_the_dead_vehicle_is_in_its_safe_state_within_a_timeout_and_a_heartbeat(deaths):
    v, runs = deaths
    for t, (sc, s) in runs.items():
        entered = [x for x in s["security"]["safe_states"] if x["entered"]]
        assert [x["vehicle"] for x in entered] == [f"AV{v}"], (v, t)
        late = sc.bus.command_timeout_s + sc.trigger.max_silence_s + 2 * sc.step_s
        assert t < entered[0]["t_s"] <= t + late, (v, t, entered)
        # and it stays there: a dead ECU sends nothing that could end it
        assert all(x["entered"] for x in s["security"]["safe_states"])


@pytest.mark.parametrize("margin, why", [(-0.5, ">= 0"), (7.5, "half their distance")])
def test_a_margin_that_cannot_be_kept_is_refused_naming_the_key(margin, why):
    sc = load_scenario("fault-ecu-dead")
    bad = dataclasses.replace(sc.constraints, safe_stop_margin_m=margin)
    with pytest.raises(InputError) as err:
        bad.validate()
    assert err.value.key == "constraints.safe_stop_margin_m" and why.split()[0] in str(err.value)
