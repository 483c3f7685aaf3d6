"""An attacker who reads the bus and knows the scenario, in process (ECUs, gateway,
attacker and intrusion detector on simbus): a forger that follows the victim's alive
counter and sends one frame every 2.1 s, and keyless frames on every vehicle's ids, under
e2e and secoc. The paper's scenario as published (fault-forge-cmd), formed by 4 s, the
attacks from then on; each campaign runs once and serves every test of it.

What must hold: under e2e the first forged command the gateway hears of sends the
victim's actuator to its safe state at once and for the rest of the run (no forged force
held, no second chance for the next pulse), 0 violating steps; under secoc nothing keyless
is taken, and nothing keyless makes a node distrust anyone or enter a safe state."""

import dataclasses
from pathlib import Path

import can
import pytest

from fmu_setm.can_bus.dbc import actuator_frame_id
from fmu_setm import api
from fmu_setm.scenario import load_scenario
from fmu_setm.scenario.model import FaultConfig

FROM_S = 4.0
PULSE_HZ = 1 / 2.1          # one forged frame every 2.1 s
DURATION_S = 11.0           # pulses at 4.0, 6.1, 8.2 and 10.3 s
N = 4


def campaign(mode, faults):
    sc = load_scenario("fault-forge-cmd-secoc" if mode == "secoc" else "fault-forge-cmd")
    return dataclasses.replace(sc, name=f"attack-{mode}", duration_s=DURATION_S, faults=list(faults))


def pulsed_forger():
    return [FaultConfig(kind="forge", frame="ActuatorCmd_2", from_s=FROM_S, rate_hz=PULSE_HZ, force_x_n=-9000.0,
                        follow_counter=True)]


def keyless_everywhere():
    """A frame every 0.4 s on each vehicle's command and state ids, counters followed:
    under e2e they carry a good CRC (anyone computes it), under secoc no valid MAC."""
    out = []
    for j in range(1, N + 1):
        out.append(FaultConfig(kind="forge", frame=f"ActuatorCmd_{j}", from_s=FROM_S, rate_hz=2.5,
                               follow_counter=True))
        out.append(FaultConfig(kind="spoof_state", frame=f"VehicleState_{j}", from_s=FROM_S, rate_hz=2.5,
                               follow_counter=True))
    return out


def missed_then_replayed():
    """The gateway (every receiver) misses ActuatorCmd_2 from 4 to 5 s; an attacker who
    recorded those frames sends each again 1 s later."""
    return [FaultConfig(kind="loss", frame="ActuatorCmd_2", from_s=FROM_S, to_s=FROM_S + 1.0, probability=1.0),
            FaultConfig(kind="replay", frame="ActuatorCmd_2", from_s=FROM_S + 1.0, to_s=FROM_S + 2.0, delay_s=1.0)]


def heavy_loss():
    """90 % of every frame lost at every receiver from 4 to 6 s."""
    return [FaultConfig(kind="loss", frame="*", from_s=FROM_S, to_s=FROM_S + 2.0, probability=0.9)]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = {}
    for name, mode, faults in (("pulse-e2e", "e2e", pulsed_forger()), ("pulse-secoc", "secoc", pulsed_forger()),
                               ("keyless-e2e", "e2e", keyless_everywhere()),
                               ("keyless-secoc", "secoc", keyless_everywhere()),
                               ("missed-secoc", "secoc", missed_then_replayed()),
                               ("loss90-secoc", "secoc", heavy_loss())):
        folder = tmp_path_factory.mktemp(name)
        out[name] = api.run(campaign(mode, faults), folder, figures=False)
        out[name]["folder"] = folder
    return out


def commands_before(s, vehicle, t_s):
    """ActuatorCmd_vehicle frames on the wire before t_s (bus.log): the ECU's own, when
    the attacker starts at t_s."""
    fid = actuator_frame_id(vehicle)
    epoch = s["bus"]["log_epoch_s"]
    return sum(1 for m in can.LogReader(str(s["folder"] / "bus.log"))
               if m.arbitration_id == fid and m.timestamp - epoch < t_s - 1e-9)


def forged_applied(s, vehicle):
    name = f"AV{vehicle}"
    return s["security"]["commands_applied"][name] - s["vehicles"][vehicle - 1]["control_updates"]


def test_the_pulsed_counter_aware_forger_gets_one_step_and_no_second_chance_under_e2e(runs):
    """Each forged frame carries the victim's next counter and a good CRC: the gateway
    takes the first (it cannot tell it from ECU_2's), ECU_2 sees its own id from someone
    else at once, and AV2's actuator is in its safe state from that instant for the rest
    of the run; the three later pulses reach no actuator. (Before: the forged -9000 N
    held for command_timeout_s after every pulse, 5,050 violating steps.)"""
    s = runs["pulse-e2e"]
    sec = s["security"]
    assert sec["faults"]["attacker_sent"]["faults[0]"] == 4
    [first, *later] = [a for a in sec["alarms"] if a["kind"] == "spoofing" and a["id"] == "0x082"]
    assert first["node"] == "ECU_2" and FROM_S <= first["t_s"] <= FROM_S + 2 * s["step_s"]
    av2 = [c for c in sec["safe_states"] if c["vehicle"] == "AV2"]
    assert [c["entered"] for c in av2] == [True] and av2[0]["t_s"] == first["t_s"]
    # what reached AV2: ECU_2's commands before the attack and at most the first forged one
    before = commands_before(s, 2, FROM_S)
    assert before > 0 and before <= sec["commands_applied"]["AV2"] <= before + 1
    assert s["bus"]["gateway"]["ignored_distrusted"] >= 3
    # the later pulses are alarms again (each episode held open twice as long as the one
    # before), but nothing was waiting to be taken back
    assert len(later) <= 3
    # nobody trusts AV2 again: its neighbours keep it out of the formation
    assert {(d["ecu"], d["neighbour"]) for d in sec["degraded"]} >= {("AV1", "AV2"), ("AV3", "AV2")}
    assert s["constraints"]["violations"] == 0
    assert sec["alarms_note"] and "only to distrust" in sec["alarms_note"]


def test_the_same_forger_without_the_key_changes_nothing_under_secoc(runs):
    s = runs["pulse-secoc"]
    sec = s["security"]
    assert sec["faults"]["attacker_sent"]["faults[0]"] == 4
    assert forged_applied(s, 2) == 0 and sec["safe_states"] == [] and sec["degraded"] == []
    assert {a["kind"] for a in sec["alarms"]} == {"auth_failure"}
    assert s["bus"]["gateway"]["auth_failures"] == 4
    assert s["constraints"]["violations"] == 0 and sec["alarms_note"] is None


def test_keyless_frames_on_every_id_are_a_denial_of_service_under_e2e_and_nothing_under_secoc(runs):
    """Item 5. e2e: a good-CRC frame on a vehicle's id is indistinguishable from a forged
    command, so every vehicle's actuator goes to its safe state and every neighbour is
    distrusted: the denial of service E2E cannot prevent, measured here (docs/method.md
    "Security"), with 0 violating steps. secoc: the same frames are authentication
    failures at every receiver, reported and refused; nobody distrusts anyone, no
    actuator leaves its ECU's commands, the formation holds as without the attacker."""
    e2e, secoc = runs["keyless-e2e"], runs["keyless-secoc"]
    for s in (e2e, secoc):
        assert sum(s["security"]["faults"]["attacker_sent"].values()) >= 8 * 17
        assert s["constraints"]["violations"] == 0
    entered = {c["vehicle"] for c in e2e["security"]["safe_states"] if c["entered"]}
    assert entered == {f"AV{j}" for j in range(1, N + 1)}
    assert len({(d["ecu"], d["neighbour"]) for d in e2e["security"]["degraded"]}) == 8
    sec = secoc["security"]
    assert sec["safe_states"] == [] and sec["degraded"] == []
    assert {a["kind"] for a in sec["alarms"]} <= {"auth_failure"}
    assert all(forged_applied(secoc, j) == 0 for j in range(1, N + 1))
    assert secoc["formation"]["final_error_m"] < 0.1
    # what the denial of service costs under e2e (the formation is given up for safety)
    assert e2e["formation"]["final_error_m"] > secoc["formation"]["final_error_m"]
    # the README's two final errors are these runs'
    readme = " ".join((Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8").split())
    assert f"final formation error {e2e['formation']['final_error_m']:.2f} m; under `secoc`" in readme
    assert f"(no distrust, no safe state, {secoc['formation']['final_error_m']:.2f} m)" in readme
    # and docs/method.md's table of the two, row by row
    method = (Path(__file__).resolve().parents[1] / "docs" / "method.md").read_text(encoding="utf-8")
    for mode, s in (("e2e", e2e), ("secoc", secoc)):
        safe = len({c["vehicle"] for c in s["security"]["safe_states"] if c["entered"]})
        pairs = len({(d["ecu"], d["neighbour"]) for d in s["security"]["degraded"]})
        row = (f"| {mode} | {f'all {N}' if safe == N else safe} | {'all 8' if pairs == 8 else pairs} | "
               f"{s['constraints']['violations']} | {s['formation']['final_error_m']:.2f} m |")
        assert f"\n  {row}\n" in method, row


def test_compare_security_replays_the_pulsed_forger_under_every_mode(tmp_path):
    """The built-in campaign fault-forge-pulse (the same forger from 10 s), cut to 15 s,
    through `compare --security`'s library call: none and e2e end with AV2 in its safe
    state and nothing forged held, secoc refuses all four pulses; 0 violating steps in
    every mode."""
    from fmu_setm.cli.compare import security_report
    sc = dataclasses.replace(load_scenario("fault-forge-pulse"), duration_s=15.0)
    res = api.compare_security(sc, tmp_path / "sec")
    rows = res["modes"]
    assert set(rows) == {"none", "e2e", "secoc"}
    for mode, r in rows.items():
        assert r["attacker_frames"] == 3 and r["violations"] == 0, (mode, r)
    assert rows["e2e"]["safe_states"] == rows["none"]["safe_states"] == 1
    assert rows["secoc"]["safe_states"] == 0 and rows["secoc"]["forged_applied"] == 0
    assert rows["secoc"]["alarms"] == {"auth_failure": rows["secoc"]["alarms"]["auth_failure"]}
    assert "every 2.1 s" in security_report(res) and "counter+1" in security_report(res)


def test_genuine_commands_the_gateway_missed_are_refused_when_replayed_a_second_later(runs):
    """Item 4: time-based freshness. Every replayed frame verifies (it is ECU_2's) but is
    older than the window: a replay, counted as stale, none applied."""
    s = runs["missed-secoc"]
    sec, gw = s["security"], s["bus"]["gateway"]
    replayed = sec["faults"]["attacker_sent"]["faults[1]"]
    assert replayed >= 5 and sec["faults"]["lost_by_receiver"]["GW"] == replayed
    assert gw["replays"] == gw["stale"] == replayed and gw["auth_failures"] == 0
    assert sec["commands_applied"]["AV2"] == s["vehicles"][1]["control_updates"] - replayed
    assert s["constraints"]["violations"] == 0


def test_ninety_percent_loss_costs_no_genuine_frame_its_freshness(runs):
    """No false rejection: with 90 % of every frame lost for 2 s, every frame a receiver
    does get is taken (no replay, no auth failure, no stale frame anywhere)."""
    s = runs["loss90-secoc"]
    sec = s["security"]
    assert sum(sec["faults"]["lost_by_receiver"].values()) > 1000
    assert sec["auth_failures"] == 0 and sec["replays"] == 0 and sec["alarms"] == []
    assert s["constraints"]["violations"] == 0
