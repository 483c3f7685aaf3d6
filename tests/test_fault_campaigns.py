"""Each row of the faults-and-attacks table as a built-in [[faults]] scenario, run end to
end in process (ECUs, gateway, attacker and intrusion detector on simbus): what the
constraint, the bus log and summary.json show. The spacing bounds bind here: a dead
ECU's actuator brakes beside live neighbours, a babbling node starves every ECU.

The bounds are checked against the plant outputs (summary constraints), the frames
against the bus log the monitor wrote (what was on the wire, attacker included)."""

import dataclasses
from pathlib import Path

import can
import pytest

from fmu_setm.can_bus.dbc import actuator_frame_id, state_frame_id
from fmu_setm import api
from fmu_setm.scenario import load_scenario


def run(name, tmp_path, **changes):
    sc = load_scenario(name)
    if changes:
        sc = dataclasses.replace(sc, **changes)
    return api.run(sc, tmp_path / name, figures=False)


def logged(tmp_path, name):
    return list(can.LogReader(str(tmp_path / name / "bus.log")))


def alarms_of(s, kind, frame_id=None):
    return [a for a in s["security"]["alarms"]
            if a["kind"] == kind and (frame_id is None or int(a["id"], 16) == frame_id)]


@pytest.mark.slow
def test_forged_commands_under_secoc_are_all_refused_and_alarmed_at_once(tmp_path):
    """>= 10,000 forged ActuatorCmd_2 (own counter, no key) from 10 s: none reaches the
    plant, every one is an authentication failure at the gateway, ECU_2's own-id check
    raises an auth_failure alarm at the first (not spoofing: without the key they prove
    nothing against AV2), and no bound is violated."""
    s = run("fault-forge-cmd-secoc", tmp_path)
    sec = s["security"]
    fid = actuator_frame_id(2)
    forged = [m for m in logged(tmp_path, "fault-forge-cmd-secoc")
              if m.arbitration_id == fid and m.timestamp - s["bus"]["log_epoch_s"] >= 10.0]
    own = s["vehicles"][1]["control_updates"]
    assert sec["mode"] == "secoc"
    assert sec["faults"]["attacker_sent"]["faults[0]"] >= 10_000
    # the forgeries are on the wire (CAN FD, secured layout) and all refused by the gateway
    assert all(m.is_fd and len(m.data) == 16 for m in forged)
    # what crossed the bus from the attacker (the last one sent may still be on the wire at the end)
    on_wire = sec["frames_by_sender"]["ATTACKER"]["0x082"]
    assert on_wire >= 10_000 and len(forged) >= on_wire
    assert s["bus"]["gateway"]["auth_failures"] == on_wire
    assert sec["commands_applied"]["AV2"] == own   # only ECU_2's own commands reached AV2
    assert alarms_of(s, "spoofing") == []
    [auth] = alarms_of(s, "auth_failure", fid)
    assert auth["node"] == "ECU_2" and 10.0 <= auth["t_s"] <= 10.0 + 2 * s["step_s"]
    assert s["constraints"]["violations"] == 0
    assert sec["safe_states"] == [] and sec["degraded"] == []   # authentication kept AV2 in control


def test_forged_commands_under_e2e_send_the_victim_to_its_safe_state(tmp_path):
    """Without authentication the public CRC lets forgeries through; the spoofing alarm
    makes the gateway ignore every ActuatorCmd_2 and AV2's actuator brakes in its safe
    state at once (the held command may be the forger's) for the rest of the run, its
    neighbours watch it by their own sensors."""
    s = run("fault-forge-cmd", tmp_path, duration_s=14.0)
    sec = s["security"]
    fid = actuator_frame_id(2)
    [spoof] = alarms_of(s, "spoofing", fid)
    assert 10.0 <= spoof["t_s"] <= 10.0 + 2 * s["step_s"]
    assert s["bus"]["gateway"]["ignored_distrusted"] > 3000
    av2 = [c for c in sec["safe_states"] if c["vehicle"] == "AV2"]
    assert [c["entered"] for c in av2] == [True] and av2[0]["t_s"] == spoof["t_s"]
    assert {(d["ecu"], d["neighbour"]) for d in sec["degraded"]} >= {("AV1", "AV2"), ("AV3", "AV2")}
    assert s["constraints"]["violations"] == 0
    # alarms, safe states, degraded neighbours and the gateway's distrust: all declared
    import json
    from test_results import _check
    from fmu_setm.results.summary import Summary
    _check(Summary, json.loads((tmp_path / "fault-forge-cmd" / "summary.json").read_text()), "summary")


def test_a_dead_ecu_brakes_its_vehicle_and_the_platoon_keeps_its_bounds(tmp_path):
    """ECU 3 silent from 10 s: AV3's actuator enters the safe state one command timeout
    after its last frame (not zero force: braking), AV2 and AV4 drop it to their
    sensors when its state frames stop, and no spacing bound is violated."""
    s = run("fault-ecu-dead", tmp_path, duration_s=20.0)
    sc = load_scenario("fault-ecu-dead")
    sec = s["security"]
    frames = logged(tmp_path, "fault-ecu-dead")
    epoch = s["bus"]["log_epoch_s"]
    last = max(m.timestamp - epoch for m in frames
               if m.arbitration_id in (actuator_frame_id(3), state_frame_id(3)))
    assert 10.0 - sc.trigger.max_silence_s <= last < 10.0
    [entered] = [c for c in sec["safe_states"] if c["vehicle"] == "AV3"]
    assert entered["entered"]
    assert last + sc.bus.command_timeout_s <= entered["t_s"] <= last + sc.bus.command_timeout_s + 2 * sc.step_s
    # the instant the README states is this run's
    readme = " ".join((Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8").split())
    assert f"(AV3 safe at {entered['t_s']:.3f} s, one timeout after its last heartbeat)" in readme
    assert {(d["ecu"], d["why"]) for d in sec["degraded"] if d["neighbour"] == "AV3"} == \
        {("AV2", "silent"), ("AV4", "silent")}
    assert s["constraints"]["violations"] == 0 and s["constraints"]["min_spacing_m"] > sc.constraints.spacing_m[0]


@pytest.mark.slow
def test_a_babbling_node_is_flagged_and_every_actuator_brakes_safely(tmp_path):
    """Id 0x000 back to back from 10 s: it wins every arbitration, no ECU frame gets
    through, a flooding alarm within the detector's window, every actuator enters its
    safe state and the platoon brakes together without violating a bound."""
    s = run("fault-babble", tmp_path)
    sec = s["security"]
    epoch = s["bus"]["log_epoch_s"]
    ours = {actuator_frame_id(i) for i in range(1, 5)} | {state_frame_id(i) for i in range(1, 5)}
    late = [m for m in logged(tmp_path, "fault-babble")
            if m.arbitration_id in ours and m.timestamp - epoch > 10.1]
    assert late == []
    [flood] = alarms_of(s, "flooding", 0x000)
    assert 10.0 <= flood["t_s"] <= 10.2
    assert {c["vehicle"] for c in sec["safe_states"] if c["entered"]} == {"AV1", "AV2", "AV3", "AV4"}
    assert s["constraints"]["violations"] == 0


@pytest.mark.parametrize("name", ["fault-loss20", "fault-loss50"])
def test_random_loss_keeps_the_bounds_and_takes_the_newest_command(tmp_path, name):
    """20 % / 50 % loss at every receiver: no violation; after a loss the newest valid
    command is taken (OK, some lost) rather than thrown away."""
    s = run(name, tmp_path, duration_s=15.0)
    gw = s["bus"]["gateway"]
    lost = s["security"]["faults"]["lost_by_receiver"]
    assert lost["GW"] > 0 and all(lost[f"ECU_{i}"] > 0 for i in range(1, 5))
    assert gw["ok_some_lost"] > 0 and gw["lost"] >= gw["ok_some_lost"]
    assert s["constraints"]["violations"] == 0


@pytest.mark.slow
def test_replays_under_secoc_are_refused_and_flagged(tmp_path):
    s = run("fault-replay-secoc", tmp_path)
    sec = s["security"]
    sent = sec["frames_by_sender"]["ATTACKER"]["0x082"]
    assert sent > 100
    assert s["bus"]["gateway"]["replays"] == sent == sec["replays"] - sum(
        v["neighbour_frames"].get("replays", 0) for v in s["vehicles"])
    assert alarms_of(s, "replay", actuator_frame_id(2))
    assert sec["commands_applied"]["AV2"] == s["vehicles"][1]["control_updates"]
    assert s["constraints"]["violations"] == 0


@pytest.mark.slow
def test_spoofed_states_under_secoc_never_become_an_estimate(tmp_path):
    """Two attackers without the keys lie about AV1's and AV2's positions: every lie fails
    authentication at the ECUs, its victim's own-id check too (an auth failure on its id,
    not a spoofing: nobody distrusts AV1 or AV2), no bound violated."""
    s = run("fault-spoof-state-secoc", tmp_path)
    sec = s["security"]
    sent = sum(sec["frames_by_sender"]["ATTACKER"].values())
    assert alarms_of(s, "spoofing") == [] and sec["degraded"] == [] and sec["safe_states"] == []
    assert {(int(a["id"], 16), a["node"]) for a in alarms_of(s, "auth_failure")} == {
        (state_frame_id(1), "ECU_1"), (state_frame_id(2), "ECU_2")}
    # each forged state reaches every ECU but its victim, which drops it as its own id
    assert sec["auth_failures"] >= 2 * sent
    assert s["constraints"]["violations"] == 0


def test_wrong_counter_frames_cost_the_genuine_stream_nothing_under_secoc(tmp_path):
    """Frames of ActuatorCmd_3 with wrong counters from t = 0: all refused, and every
    genuine command of ECU_3 still applied (the freshness never moved on a reject)."""
    s = run("fault-wrong-counter-secoc", tmp_path, duration_s=8.0)
    sec = s["security"]
    assert s["bus"]["gateway"]["auth_failures"] == sec["frames_by_sender"]["ATTACKER"]["0x083"] > 1000
    assert sec["commands_applied"]["AV3"] == s["vehicles"][2]["control_updates"]
    assert s["constraints"]["violations"] == 0


def test_the_paper_scenario_has_no_alarm_and_no_safe_state(tmp_path):
    """Nominal: the detector and the safe state stay quiet (no false alarm over a full
    paper run's transient, the heartbeat keeps calm ECUs alive)."""
    s = run("paper", tmp_path, duration_s=20.0)
    sec = s["security"]
    assert sec["mode"] == "e2e" and sec["alarms"] == [] and sec["safe_states"] == [] and sec["degraded"] == []


def test_compare_security_puts_the_three_modes_side_by_side(tmp_path):
    """One campaign under none, e2e and secoc: only secoc rejects every forgery by its
    MAC and keeps AV2 out of its safe state; the table fits 100 columns and its rows
    are the runs' own summaries."""
    from fmu_setm.cli.compare import security_report
    from fmu_setm.cli.table import widest
    sc = dataclasses.replace(load_scenario("fault-forge-cmd"), duration_s=12.0)
    res = api.compare_security(sc, tmp_path / "sec")
    rows = res["modes"]
    assert list(rows) == ["none", "e2e", "secoc"]
    for mode, r in rows.items():
        import json
        s = json.loads((tmp_path / "sec" / mode / "summary.json").read_text())
        assert s["security"]["mode"] == mode
        assert r["attacker_frames"] == s["security"]["frames_by_sender"]["ATTACKER"]["0x082"] > 1500
        assert r["violations"] == s["constraints"]["violations"] == 0
    assert rows["secoc"]["rejected"] == rows["secoc"]["attacker_frames"]
    assert rows["none"]["rejected"] == 0                 # nothing is checked
    assert rows["secoc"]["safe_states"] == 0 and rows["e2e"]["safe_states"] == rows["none"]["safe_states"] == 1
    # CAN FD at a 2 Mbit/s data phase: the secured frames take less bus time than classic ones
    assert rows["secoc"]["load_pct"] < rows["secoc"]["load_pct_plain"]
    text = security_report(res)
    assert widest(text) <= 100 and text.count("\n secoc") + text.count("\nsecoc") == 1


def test_29_bit_frames_on_the_bus_are_carried_logged_and_ignored(tmp_path):
    """The table's row "one 29-bit frame on the bus ends the run": a [[faults]] flood at
    the 29-bit id 0x1ABCDEF0 (100 Hz from 1 s). The run completes, the frames are on the
    wire with the extended format and in bus.log with 8 hex digits, no receiver took
    them for one of its own, and no bound is violated (the frames do take bus time: the
    ECUs' frames wait behind them, so their events are not those of a run without)."""
    import tomllib
    from fmu_setm.scenario import parse_scenario, scenario_text
    text, _ = scenario_text("paper")
    data = tomllib.loads(text)
    sc = parse_scenario(text.replace("duration_s = 50.0", "duration_s = 3.0")
                        + '\n[[faults]]\nkind = "flood"\nframe = "0x1ABCDEF0"\nfrom_s = 1.0\nrate_hz = 100.0\n')
    assert data["duration_s"] == 50.0 and sc.duration_s == 3.0
    s = api.run(sc, tmp_path / "x29", figures=False)
    ext = [m for m in logged(tmp_path, "x29") if m.is_extended_id]
    assert len(ext) >= 190 and {m.arbitration_id for m in ext} == {0x1ABCDEF0}
    assert "1ABCDEF0#" in (tmp_path / "x29" / "bus.log").read_text()
    # counted and timed as 29-bit frames (67 + 8n bits before stuffing, not 47 + 8n)
    assert s["bus"]["frames_by_id"]["0x1ABCDEF0"] == len(ext) and "0x1ABCDEF0" in s["bus"]["latency_by_id"]
    # no receiver took them for one of its own: the ECUs and the gateway refused nothing
    assert s["bus"]["gateway"]["drops_crc"] == s["bus"]["gateway"]["drops_counter"] == 0
    assert s["constraints"]["violations"] == 0
