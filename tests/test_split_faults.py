"""Fault campaigns and [security] in the HIL-style split (sim.rig, sim.ecu_process), on
the host: rig and ECUs as threads on python-can's virtual bus (wall-clock timestamps,
like a real bus; no kernel CAN needed), as tests/test_split.py runs them.

The threads share the wall clock, so which simulation step reads a frame is not
reproducible; the tests assert what holds for every schedule: counts taken on the bus
itself (a tap opened before any node), the rig's reads checked against an independent
SecOC receiver, and times bounded by the fault's own start, the heartbeat and the
timeouts. The ECUs' reports come back to the rig (run_rig's ecu_reports), so the
summary's security section holds their alarms and degraded neighbours too."""

import collections
import dataclasses
import io
import math
import threading
import uuid
from pathlib import Path

import can
import pytest

import numpy as np

from fmu_setm.can_bus.dbc import actuator_frame_id, alarm_frame_id, state_frame_id
from fmu_setm import api
from fmu_setm.nodes.security import protection_of
from fmu_setm.scenario import load_scenario, neighbours_of
from fmu_setm.scenario.model import FaultConfig

HIL = str(Path(__file__).parent / "data" / "hil.toml")
VEHICLES = range(1, 5)


@dataclasses.dataclass
class Split:
    sc: object
    summary: dict
    result: object                 # the rig's RunResult
    ecus: dict                     # vehicle -> what api.ecu returned
    logs: dict                     # vehicle -> the ECU's log
    rig_log: str
    on_bus: dict                   # frame id -> [can.Message, ...] every frame sent, in order


def scenario(duration_s: float, faults, mode: str = "e2e"):
    sc = load_scenario(HIL)
    return dataclasses.replace(sc, name=f"hil-{mode}", duration_s=duration_s, faults=list(faults),
                               security=dataclasses.replace(sc.security, mode=mode, derived_keys=mode == "secoc"))


def split_run(tmp_path, fmu_dir, monkeypatch, sc, via_api: bool = True, reports: bool = True) -> Split:
    """The split on virtual buses, the ECUs as threads. via_api: through api.rig (its
    summary); else run_rig itself, the summary's security section from its RunResult
    (results.summary.security_summary) and the violations from violation_mask: the
    whole summary of a SecOC run on a bus other than simbus cannot be made yet
    (bus_statistics counts its 16-byte FD frames as classic ones and refuses them).
    reports: hand the ECUs' reports to the rig (else it knows only what it heard);
    "folder": as `fmu-setm rig --ecu-reports DIR` does, the ECUs writing DIR/ecu_N.json."""
    from fmu_setm.results.summary import security_summary, violation_mask
    from fmu_setm.sim import rig as rig_module
    from fmu_setm.sim.buses import bus_settings
    tag = uuid.uuid4().hex[:6]
    bus, sensors = f"virtual:fm-{tag}", f"virtual:sens-{tag}"
    # the bus's own record: a virtual bus hands every frame to every other node on the
    # channel, this one read only after every node has stopped
    tap = can.Bus(interface="virtual", channel=f"fm-{tag}")
    logs = {v: io.StringIO() for v in VEHICLES}
    results = {}

    folder = tmp_path / "reports"
    folder.mkdir()

    def ecu(v):
        report = folder / f"ecu_{v}.json" if reports == "folder" else None
        results[v] = api.ecu(sc, v, bus=bus, sensor_bus=sensors, log=logs[v], report=report)

    threads = [threading.Thread(target=ecu, args=(v,), daemon=True) for v in VEHICLES]

    with_ecu_reports = reports is True

    def reports_of_ecus():
        # called by the rig once its clock has stopped: the ECUs end on its stop frame
        for t in threads:
            t.join(60)
        return dict(results)

    run_rig, kept = rig_module.run_rig, {}

    def with_reports(*args, **kwargs):
        if with_ecu_reports:
            kwargs.setdefault("ecu_reports", reports_of_ecus)
        kept["result"] = run_rig(*args, **kwargs)
        return kept["result"]

    monkeypatch.setattr(rig_module, "run_rig", with_reports)
    try:
        for t in threads:
            t.start()
        rig_log = io.StringIO()
        if via_api:
            s = api.rig(sc, tmp_path, bus=bus, sensor_bus=sensors, speed=0.5, fmu_dir=fmu_dir, log=rig_log,
                        command_timeout_s=sc.bus.command_timeout_s,
                        ecu_reports=folder if reports == "folder" else None)
        else:
            r = rig_module.run_rig(sc, tmp_path, bus=bus_settings(sc, ("virtual", f"fm-{tag}")),
                                   sensor_bus=bus_settings(sc, ("virtual", f"sens-{tag}")), speed=0.5,
                                   fmu_dir=fmu_dir, log=rig_log, command_timeout_s=sc.bus.command_timeout_s)
            s = {"security": security_summary(r), "bus": {"gateway": r.gateway_stats},
                 "constraints": {"violations": int(violation_mask(r).sum())}}
        for t in threads:
            t.join(60)
        assert not any(t.is_alive() for t in threads), "an ECU thread did not end"
        on_bus = collections.defaultdict(list)
        while (msg := tap.recv(0.0)) is not None:
            on_bus[msg.arbitration_id].append(msg)
    finally:
        tap.shutdown()
    return Split(sc, s, kept["result"], results, {k: v.getvalue() for k, v in logs.items()},
                 rig_log.getvalue(), dict(on_bus))


def test_a_silent_ecu_sends_its_vehicle_to_the_safe_state_at_the_rig(tmp_path, fmu_dir, monkeypatch):
    """The campaign's silent fault (no process killed): ECU 3 stops reading and sending
    at 2.0 s of the rig's clock and follows it to the end; its last frame is at most one
    heartbeat older, so the rig's gateway puts AV3 in its safe state one command timeout
    after that, and AV2 and AV4 (its ring neighbours) drop it one state timeout after."""
    from_s = 2.0
    sc = scenario(4.0, [FaultConfig(kind="silent", vehicle=3, from_s=from_s)])
    # the ECUs' reports through a folder, as fmu-setm ecu --report / rig --ecu-reports
    run = split_run(tmp_path, fmu_dir, monkeypatch, sc, reports="folder")
    s, r3 = run.summary, run.ecus[3]
    heartbeat_s, timeout_s = sc.trigger.max_silence_s, sc.bus.command_timeout_s
    for v in VEHICLES:
        assert run.ecus[v]["ended"] == "rig clock said the run is over", run.logs[v]
    # silent from the first step at or after from_s (every step's sensors reach it)
    assert from_s <= r3["silent_from_s"] <= from_s + 2 * sc.step_s, run.logs[3]
    # and nothing sent after: what it counted is exactly what the bus carried
    on_bus_3 = len(run.on_bus.get(actuator_frame_id(3), [])) + len(run.on_bus.get(state_frame_id(3), []))
    assert r3["frames_sent"] == on_bus_3
    assert r3["events"] == len(run.on_bus.get(actuator_frame_id(3), []))
    sec = s["security"]
    assert [(c["vehicle"], c["entered"]) for c in sec["safe_states"]] == [("AV3", True)], run.rig_log
    [entered] = sec["safe_states"]
    assert from_s - heartbeat_s + timeout_s <= entered["t_s"] <= sc.duration_s
    assert "no command from ECU_3" in run.rig_log and "are back" not in run.rig_log
    state_timeout_s = sc.bus.state_timeout_s
    for v in (2, 4):
        [silence] = run.ecus[v]["silences"]
        assert silence["neighbour"] == 3 and silence["t_s"] >= from_s - heartbeat_s + state_timeout_s, run.logs[v]
    assert run.ecus[1]["silences"] == [] and run.ecus[3]["silences"] == []
    # the ECUs' reports reached the rig's summary
    assert {(d["ecu"], d["neighbour"], d["why"]) for d in sec["degraded"]} == \
        {("AV2", "AV3", "silent"), ("AV4", "AV3", "silent")}
    assert sec["alarms"] == []
    assert s["constraints"]["violations"] == 0


def test_forged_commands_under_secoc_never_reach_the_actuator(tmp_path, fmu_dir, monkeypatch):
    """The rig's attacker forges ActuatorCmd_2 at 1 kHz from 1.5 s (full braking, its own
    counter, no key): every forgery is a CAN FD frame on the wire, every one the rig's
    gateway read is an authentication failure (checked against an independent SecOC
    receiver on the bus's own record), only ECU_2's commands are applied, ECU_2's own
    process and the gateway raise auth_failure alarms (no MAC: nothing against AV2, so
    no spoofing and nobody distrusted), no safe state and no violated bound."""
    from_s = 1.5
    sc = scenario(3.0, [FaultConfig(kind="forge", frame="ActuatorCmd_2", from_s=from_s, rate_hz=1000.0,
                                    force_x_n=-9000.0, force_y_n=0.0, with_keys=False)], mode="secoc")
    run = split_run(tmp_path, fmu_dir, monkeypatch, sc, via_api=False)
    s, r, sec = run.summary, run.result, run.summary["security"]
    fid = actuator_frame_id(2)
    assert sec["mode"] == "secoc"
    wire = run.on_bus[fid]
    assert all(m.is_fd and len(m.data) == 16 for m in wire)
    # an independent receiver of the scenario's keys: what on the wire is ECU_2's
    check = protection_of(sc).receiver()
    # (read without a time: by the freshness counter alone, in the order sent)
    forged = collections.Counter(bytes(m.data) for m in wire if check.receive(m) is None)
    genuine = len(wire) - sum(forged.values())
    assert genuine == run.ecus[2]["events"]
    sent = sec["faults"]["attacker_sent"]["faults[0]"]
    assert sum(forged.values()) == sent == sec["frames_by_sender"]["ATTACKER"]["0x082"]
    assert sent >= (sc.duration_s - from_s) / sc.step_s
    # the gateway refused every forgery it read (the last read, at t_end, is the log's)
    t_end = r.t_s[-1]
    read = [(t, bytes(d)) for t, i, d in r.frames if i == fid]
    n_forged_before_end = sum(1 for t, d in read if d in forged and t < t_end - sc.step_s / 2)
    n_forged = sum(1 for t, d in read if d in forged)
    gw = s["bus"]["gateway"]
    assert n_forged_before_end <= gw["auth_failures"] <= n_forged
    # nothing but ECU_2's own commands reached AV2's actuator
    assert sec["commands_applied"]["AV2"] <= gw["accepted"]
    n_genuine = sum(1 for t, d in read if d not in forged)
    assert sec["commands_applied"]["AV2"] <= n_genuine <= run.ecus[2]["events"]
    # the alarms: ECU_2 sees its own id from someone else, without its MAC; the gateway
    # bad MACs; no spoofing, no distrust
    assert not any(a["kind"] == "spoofing" for a in sec["alarms"])
    assert all(run.ecus[v]["distrusts"] == [] for v in VEHICLES)
    spoofs = [a for a in run.ecus[2]["alarms"] if a["kind"] == "auth_failure"]
    assert [(a["id"], a["node"], a["vehicle"]) for a in spoofs] == [("0x082", "ECU_2", 2)], run.logs[2]
    # at the simulation time ECU_2 read it: its own clock, a few steps either side of
    # the rig's when the threads run late
    assert abs(spoofs[0]["t_s"] - from_s) < 0.25
    assert spoofs[0] in sec["alarms"]
    auth = [a for a in sec["alarms"] if a["kind"] == "auth_failure" and a["node"] == "GW"]
    assert [a["id"] for a in auth] == ["0x082"] and auth[0]["t_s"] >= from_s
    # ECU_1 and ECU_3 never read ActuatorCmd_2 (their kernel filters), nor does ECU_4
    assert all(run.ecus[v]["alarms"] == [] for v in (1, 3, 4)), {v: run.ecus[v]["alarms"] for v in (1, 3, 4)}
    assert sec["safe_states"] == []
    assert s["constraints"]["violations"] == 0


def binomial_band(n: int, p: float, sigmas: float = 5.0) -> tuple[float, float]:
    half = sigmas * math.sqrt(n * p * (1.0 - p))
    return n * p - half, n * p + half


def test_twenty_percent_loss_at_every_receiver_keeps_the_bounds(tmp_path, fmu_dir, monkeypatch):
    """Every frame lost with p = 0.2 at the gateway and at every ECU process (each its
    own seeded draw): each receiver loses about a fifth of what it reads, the gateway
    takes the newest valid command after a loss, no bound is violated."""
    p = 0.2
    sc = scenario(3.0, [FaultConfig(kind="loss", frame="*", probability=p)])
    run = split_run(tmp_path, fmu_dir, monkeypatch, sc)
    s, r = run.summary, run.result
    lost = s["security"]["faults"]["lost_by_receiver"]
    # the gateway reads every formation frame once per step until the last, log-only read
    t_end = r.t_s[-1]
    n_gw_lo = sum(1 for t, _, _ in r.frames if 0.0 < t < t_end - sc.step_s / 2)
    n_gw_hi = len(r.frames)
    lo, _ = binomial_band(n_gw_lo, p)
    _, hi = binomial_band(n_gw_hi, p)
    assert lo <= lost["GW"] <= hi, (lost, n_gw_lo, n_gw_hi)
    for v in VEHICLES:
        # an ECU reads every state frame of its neighbours (the start-up ones with its
        # first step) but the last few, sent after it stopped at the rig's stop frame
        sent = sum(len(run.on_bus[state_frame_id(j + 1)]) for j in neighbours_of(sc, v - 1))
        lo, _ = binomial_band(sent - 10, p)
        _, hi = binomial_band(sent, p)
        assert lo <= lost[f"ECU_{v}"] <= hi, (v, lost, sent)
        assert run.ecus[v]["fault_stats"]["lost_by_receiver"] == {f"ECU_{v}": lost[f"ECU_{v}"]}
    gw = s["bus"]["gateway"]
    assert gw["ok_some_lost"] > 0 and gw["lost"] >= gw["ok_some_lost"]
    assert s["constraints"]["violations"] == 0


def test_a_flooding_node_is_flagged_by_the_rig_and_the_bounds_hold(tmp_path, fmu_dir, monkeypatch):
    """The rig's attacker floods id 0x000 at 6 kHz from 1.0 s (three times [security].max_rate_hz): the rig's rate monitor
    raises one flooding alarm within its window of the first flood frame, every flood
    frame is on the bus, and no bound is violated. (A virtual bus has no arbitration:
    here the flood cannot starve the ECUs; the starving babbler is the in-process and
    exported-FMU test, tests/test_fault_campaigns.py and tests/test_fmu_faults.py.)"""
    from_s = 1.0
    sc = scenario(2.5, [FaultConfig(kind="flood", frame="0x000", from_s=from_s, rate_hz=6000.0)])
    run = split_run(tmp_path, fmu_dir, monkeypatch, sc)
    s = run.summary
    flood = run.on_bus.get(0x000, [])
    assert len(flood) >= 3000                     # 6 kHz for 1.5 s, less what the wall clock skipped
    alarms = [a for a in s["security"]["alarms"] if a["kind"] == "flooding"]
    assert [a["id"] for a in alarms] == ["0x000"], run.rig_log
    assert from_s <= alarms[0]["t_s"] <= from_s + 0.2
    assert s["constraints"]["violations"] == 0


def alarm_frames(run, vehicle: int):
    """The alarm frames (nodes.alarms) vehicle's node put on the bus (0: the rig's), decoded:
    [(kind, about id, cleared), ...] in order."""
    from fmu_setm.can_bus.codec import FrameCodec
    from fmu_setm.can_bus.dbc import ALARM_KIND_CODES, alarm_frame_id
    codec = FrameCodec()
    out = []
    for m in run.on_bus.get(alarm_frame_id(vehicle), []):
        # the inner E2E frame (a SecOC frame's first bytes): every one on the wire is
        # well formed, an attacker's too (the CRC is public)
        dec = codec.decode(m.arbitration_id, bytes(m.data[:codec.length_bytes(m.arbitration_id)]))
        assert dec is not None and dec.crc_ok and dec.kind == "alarm", m
        v = dec.values
        out.append((ALARM_KIND_CODES[int(v["kind_code"])], int(v["alarm_id"]), bool(v["cleared"])))
    return out


def test_forged_commands_under_e2e_reach_the_rig_as_the_victims_alarm_frame(tmp_path, fmu_dir, monkeypatch):
    """Without authentication only ECU_2 can tell a forged ActuatorCmd_2 (public CRC, the
    attacker's own counter) from its own: it sends its spoofing alarm as an IdsAlarm_2
    frame, on which the rig's gateway ignores every ActuatorCmd_2 (AV2 goes to its safe
    state as the alarm is heard, for the rest of the run) and ECU_1 and ECU_3, its
    neighbours, distrust vehicle 2 and keep the spacing from their own sensors. The
    in-process run's reaction, over the bus; here without ECU reports: the rig's summary
    lists ECU_2's alarm as it heard it."""
    from_s = 1.5
    sc = scenario(3.5, [FaultConfig(kind="forge", frame="ActuatorCmd_2", from_s=from_s, rate_hz=1000.0,
                                    force_x_n=-2000.0, force_y_n=0.0, with_keys=False)])
    run = split_run(tmp_path, fmu_dir, monkeypatch, sc, reports=False)
    s, sec = run.summary, run.summary["security"]
    fid = actuator_frame_id(2)
    # ECU_2 raised it, and said so on the bus: one episode, about its own command id
    [spoof] = [a for a in run.ecus[2]["alarms"] if a["kind"] == "spoofing"]
    assert (spoof["id"], spoof["node"]) == ("0x082", "ECU_2") and abs(spoof["t_s"] - from_s) < 0.25
    assert alarm_frames(run, 2)[0] == ("spoofing", fid, False), run.logs[2]
    assert run.ecus[2]["alarm_frames"]["sent"] == len(alarm_frames(run, 2))
    # the rig heard it (no report was handed over) and its gateway distrusts vehicle 2
    [heard] = [a for a in sec["alarms"] if a["node"] == "ECU_2" and a["kind"] == "spoofing"]
    assert heard["id"] == "0x082" and heard["vehicle"] == 2 and heard["t_s"] >= from_s
    assert "ECU_2 reports a spoofing alarm on 0x082" in run.rig_log
    gw = s["bus"]["gateway"]
    assert gw["ignored_distrusted"] > 500, gw        # the forger's 1 kHz for the rest of the run
    av2 = [c for c in sec["safe_states"] if c["vehicle"] == "AV2"]
    assert [c["entered"] for c in av2] == [True] and av2[0]["t_s"] == pytest.approx(heard["t_s"], abs=0.002)
    # ECU_2's neighbours heard the frame and distrust it; the others have no reason to
    for v in (1, 3):
        assert [(a["node"], a["id"], a["kind"]) for a in run.ecus[v]["alarms_heard"]] == \
            [("ECU_2", "0x082", "spoofing")], run.logs[v]
        assert [d["neighbour"] for d in run.ecus[v]["distrusts"]] == [2], run.logs[v]
    assert run.ecus[4]["distrusts"] == []
    assert s["constraints"]["violations"] == 0


def test_spoofed_states_under_e2e_are_distrusted_by_the_neighbours_over_the_bus(tmp_path, fmu_dir, monkeypatch):
    """The attacker spoofs VehicleState_3 (its true state moved 3 m ahead) from 1.5 s: ECU_3
    drops the frames with its own id and sends an IdsAlarm_3; ECU_2 and ECU_4 hear it and
    stop using vehicle 3's frames; the gateway keeps obeying ECU_3 (only a command stream
    is the gateway's); no bound is violated."""
    from_s = 1.5
    sc = scenario(3.0, [FaultConfig(kind="spoof_state", frame="VehicleState_3", from_s=from_s, rate_hz=1000.0,
                                    offset_m=[3.0, 0.0])])
    run = split_run(tmp_path, fmu_dir, monkeypatch, sc)
    s, sec = run.summary, run.summary["security"]
    assert ("spoofing", state_frame_id(3), False) in alarm_frames(run, 3), run.logs[3]
    for v in (2, 4):
        assert ("ECU_3", "0x103", "spoofing") in [(a["node"], a["id"], a["kind"]) for a in run.ecus[v]["alarms_heard"]]
        [d] = [d for d in run.ecus[v]["distrusts"] if d["neighbour"] == 3]
        # at v's own clock, which may lag ECU_3's (and the rig's) by a few steps
        assert d["t_s"] >= from_s - 0.25 and "spoofing of 0x103" in d["why"], run.logs[v]
    assert {(d["ecu"], d["neighbour"]) for d in sec["degraded"]} >= {("AV2", "AV3"), ("AV4", "AV3")}
    assert sec["safe_states"] == [] and "distrusted" not in run.rig_log
    assert s["constraints"]["violations"] == 0


def test_a_flooded_state_id_is_distrusted_on_the_rigs_alarm_frame(tmp_path, fmu_dir, monkeypatch):
    """The attacker floods VehicleState_3's id with junk at 6 kHz from 1.0 s: only the rig
    reads every id, so the flooding alarm is its own, sent as a RigAlarm frame; ECU_2 and
    ECU_4 hear it and distrust vehicle 3, ECU_3 sees its own id from someone else."""
    from_s = 1.0
    sc = scenario(2.5, [FaultConfig(kind="flood", frame="VehicleState_3", from_s=from_s, rate_hz=6000.0)])
    run = split_run(tmp_path, fmu_dir, monkeypatch, sc)
    s, sec = run.summary, run.summary["security"]
    assert ("flooding", state_frame_id(3), False) in alarm_frames(run, 0), run.rig_log
    [flood] = [a for a in sec["alarms"] if a["kind"] == "flooding"]
    assert (flood["id"], flood["node"], flood["vehicle"]) == ("0x103", "rig", 3)
    for v in (2, 4):
        assert ("RIG", "0x103", "flooding") in [(a["node"], a["id"], a["kind"]) for a in run.ecus[v]["alarms_heard"]]
        assert 3 in [d["neighbour"] for d in run.ecus[v]["distrusts"]], run.logs[v]
    assert any(a["kind"] == "spoofing" and a["id"] == "0x103" for a in run.ecus[3]["alarms"])
    assert s["constraints"]["violations"] == 0


def test_a_pulsed_counter_aware_forger_and_a_forged_all_clear_get_nothing_under_e2e(tmp_path, fmu_dir,
                                                                                   monkeypatch):
    """Issue 23, rows 1 and 3, split: the attacker reads the bus. It forges ActuatorCmd_2
    with the next alive counter after ECU_2's (full braking), one frame every 1.1 s from
    1.5 s, and from 1.7 s IdsAlarm_2 frames saying the spoofing of ActuatorCmd_2 is over
    (Cleared = 1, the next counter after ECU_2's own alarm: they pass E2E). The rig's
    gateway puts AV2 in its safe state when ECU_2's alarm frame arrives and keeps it
    there; ECU_1 and ECU_3 hear the forged all-clear frames, count them and keep
    distrusting vehicle 2; no pulse after the first reaches AV2; no bound is broken.
    (Before: the gateway trusted ActuatorCmd_2 again 0.1 s after the forged clear.)"""
    from_s = 1.5
    sc = scenario(4.5, [
        FaultConfig(kind="forge", frame="ActuatorCmd_2", from_s=from_s, rate_hz=1 / 1.1, force_x_n=-9000.0,
                    follow_counter=True),
        FaultConfig(kind="forge_alarm", frame="IdsAlarm_2", about="ActuatorCmd_2", cleared=True, from_s=1.7,
                    rate_hz=2.0, follow_counter=True)])
    run = split_run(tmp_path, fmu_dir, monkeypatch, sc)
    s, sec = run.summary, run.summary["security"]
    assert sec["faults"]["attacker_sent"] == {"faults[0]": 3, "faults[1]": 6}
    # ECU_2 raised it on the first forged command and said so on the bus
    assert alarm_frames(run, 2)[0] == ("spoofing", actuator_frame_id(2), False), run.logs[2]
    clears = [a for a in alarm_frames(run, 2) if a[2]]
    assert len(clears) >= 6                 # the attacker's (ECU_2's own episode may end too)
    # the gateway: safe from ECU_2's alarm on, never back
    av2 = [c for c in sec["safe_states"] if c["vehicle"] == "AV2"]
    assert [c["entered"] for c in av2] == [True], sec["safe_states"]
    assert "trusted again" not in run.rig_log and "are back" not in run.rig_log
    # its neighbours heard the all-clears and counted them; they trust nobody again
    for v in (1, 3):
        assert [d["neighbour"] for d in run.ecus[v]["distrusts"]] == [2], run.logs[v]
        assert run.ecus[v]["trusts"] == []
        assert run.ecus[v]["alarm_frames"]["cleared"] >= 1
    # what reached AV2: at most the first forgery (before ECU_2's alarm arrived), no later pulse
    from fmu_setm.can_bus.codec import FrameCodec
    codec, r, fid = FrameCodec(), run.result, actuator_frame_id(2)
    forged_steps = {int(round(t / sc.step_s)) for t, i, d in r.frames if i == fid
                    and codec.decode(fid, bytes(d)).values["force_x_n"] == -9000.0}
    applied_steps = set(np.nonzero(r.applied[:, 1])[0].tolist())
    assert len(forged_steps) >= 2 and len(forged_steps & applied_steps) <= 1
    assert s["bus"]["gateway"]["ignored_distrusted"] >= 2          # the later pulses
    assert s["constraints"]["violations"] == 0


def test_keyless_alarms_and_commands_under_secoc_make_nobody_distrust_anyone(tmp_path, fmu_dir, monkeypatch):
    """Issue 23, rows 1 and 4, split, secoc: keyless RigAlarm frames (flooding of each
    state id), keyless IdsAlarm_3 (spoofing of VehicleState_3) and keyless ActuatorCmd_2
    pulses. The rig's alarm is signed with the rig's key now: every forged alarm fails
    its MAC at every ECU (ignored, counted), ECU_2's own-id check sees an auth failure,
    not a spoofing; nobody distrusts anyone, no actuator leaves its ECU's commands, no
    bound broken. (Before: the unauthenticated RigAlarm made every ECU distrust both
    neighbours.)"""
    faults = [FaultConfig(kind="forge_alarm", frame="RigAlarm", about=f"VehicleState_{j}", alarm_kind="flooding",
                          from_s=1.5, rate_hz=2.5) for j in range(1, 5)]
    faults += [FaultConfig(kind="forge_alarm", frame="IdsAlarm_3", about="VehicleState_3", from_s=1.5, rate_hz=2.5),
               FaultConfig(kind="forge", frame="ActuatorCmd_2", from_s=1.5, rate_hz=1 / 1.1, force_x_n=-9000.0,
                           follow_counter=True)]
    sc = scenario(3.5, faults, mode="secoc")
    run = split_run(tmp_path, fmu_dir, monkeypatch, sc, via_api=False)
    sec = run.summary["security"]
    assert sum(sec["faults"]["attacker_sent"].values()) >= 5 * 5 + 2
    assert all(m.is_fd and len(m.data) == 16 for m in run.on_bus[alarm_frame_id(0)])   # RigAlarm: secured
    for v in VEHICLES:
        assert run.ecus[v]["distrusts"] == [], run.logs[v]
        # what they heard is genuine: the rig's and the ECUs' reports of the keyless frames
        # they refused (auth failures), none of the forged floodings and spoofings
        assert {a["kind"] for a in run.ecus[v]["alarms_heard"]} <= {"auth_failure"}, run.logs[v]
    assert all(run.ecus[v]["alarm_frames"]["ignored"] >= 4 for v in VEHICLES)
    assert not any(a["kind"] == "spoofing" for a in sec["alarms"])
    assert any(a["kind"] == "auth_failure" and a["node"] == "ECU_2" for a in run.ecus[2]["alarms"])
    assert sec["safe_states"] == []
    assert run.summary["constraints"]["violations"] == 0
