"""The simulated bus inside the co-simulation: the periodic baseline against the
response-time analysis, and a 16-vehicle platoon where lowest priority suffers first."""

import dataclasses

import pytest

from fmu_setm import api
from fmu_setm.scenario import load_scenario, with_trigger_mode


@pytest.fixture(scope="module")
def periodic(tmp_path_factory, fmu_dir):
    sc = with_trigger_mode(dataclasses.replace(load_scenario("paper-published"), duration_s=0.5), "periodic")
    return api.run(sc, tmp_path_factory.mktemp("periodic"), fmu_dir=fmu_dir, figures=False)


def test_periodic_baseline_overloads_a_500k_bus(periodic):
    b = periodic["bus"]
    # 4 x (6-byte command + 8-byte state) each ms: ~880 bits a ms against 500 available
    assert b["offered_load_pct"] > 150
    assert 99.0 < b["load_pct_mean"] <= 100.0 + 1e-9
    assert b["drops"] > 0 and b["pending_at_end"] > 0
    # the bus never carries more than it can: frames on the wire back to back
    assert b["load_pct_peak_1s"] <= 100.0 + 1e-6


def test_simulated_latencies_never_exceed_the_response_time_analysis(periodic):
    rta = periodic["bus"]["rta"]
    applies = {k: v for k, v in rta.items() if v["analysis_applies"]}
    # the four commands fit (utilisation of them and above < 1), the states do not
    assert sorted(applies) == ["0x081", "0x082", "0x083", "0x084"]
    for key, v in applies.items():
        assert v["simulated_max_s"] is not None
        assert v["simulated_max_s"] <= v["bound_s"], key
    # the bound is tight for the lowest of them: the simulation comes within a frame
    assert rta["0x084"]["bound_s"] - rta["0x084"]["simulated_max_s"] < 0.0003


def test_state_broadcasts_starve_lowest_priority_first(periodic):
    v = periodic["vehicles"]
    states = [x["state_broadcasts"] for x in v]
    assert states[0] > 0 and states[1:] == sorted(states[1:], reverse=True)
    assert states[-1] < states[0]


def test_sixteen_vehicles_at_125k_saturate_and_low_priority_suffers(tmp_path, fmu_dir):
    sc = dataclasses.replace(load_scenario("platoon16"), duration_s=1.0)
    s = api.run(sc, tmp_path, fmu_dir=fmu_dir, figures=False, bitrate_bps=125_000)
    b = s["bus"]
    assert b["load_pct_peak_10ms"] > 95
    assert b["offered_load_pct"] > 100 and b["drops"] > 0
    lat = b["latency_by_id"]
    # commands outrank every state: the last command still waits less than the first state
    assert lat["0x090"]["max"] > lat["0x081"]["max"]
    assert lat["0x101"]["mean"] > lat["0x081"]["mean"]

    def delivered_share(ids):
        n = sum(lat[f"0x{i:03X}"]["n"] for i in ids if f"0x{i:03X}" in lat)
        dropped = sum(b["drops_by_id"].get(f"0x{i:03X}", 0) for i in ids)
        return n / (n + dropped)

    # the lowest-priority states lose most: a queue that never wins overflows
    assert delivered_share(range(0x109, 0x111)) < delivered_share(range(0x101, 0x109)) < \
        delivered_share(range(0x081, 0x091))
