"""Safe degradation, fault campaigns and SecOC through the exported FMI 2.0 system (the
plant, ECU and bus FMUs stepped by this package's master, fmi.master), against the
in-process run of the same scenario: the same candump log byte for byte, the same
intrusion alarms, the same safe-state transitions; the bounds checked against the
plant FMUs' outputs."""

import dataclasses
import json

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from can_bus import fmi_frames
from fmu_setm import api
from fmu_setm.fmi.export import export
from fmu_setm.fmi.master import simulate_system
from fmu_setm.fmi.system import BUS_COMPONENT
from fmu_setm.scenario import load_scenario, scenario_text


class _Vars:
    pass


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=16), st.booleans())
def test_a_16_byte_slot_carries_every_frame_it_can_hold(data, brs):
    fd = len(data) > 8 or brs
    msg = can.Message(arbitration_id=0x101, data=data, is_fd=fd, bitrate_switch=brs and fd)
    slot, obj = fmi_frames.Slot("rx1", with_time=True, data_bytes=16), _Vars()
    slot.write(obj, msg)
    # FMI Integers are signed 32-bit
    assert all(-2**31 <= getattr(obj, w) < 2**31 for w in slot.words)
    assert slot.read(obj, classic_length=8) == (bytes(data), fd, brs and fd)


def test_a_slot_refuses_a_format_beyond_it():
    slot, obj = fmi_frames.Slot("rx1", data_bytes=16), _Vars()
    slot.write(obj, can.Message(arbitration_id=1, data=bytes(16), is_fd=True))
    setattr(obj, slot.format, fmi_frames.frame_format(64, is_fd=True))
    with pytest.raises(ValueError):
        slot.read(obj, 8)
    setattr(obj, slot.format, fmi_frames.frame_format(12, is_fd=False))   # no classic frame has 12
    with pytest.raises(ValueError):
        slot.read(obj, 8)


def test_the_classic_layout_keeps_its_variable_names():
    assert fmi_frames.signal_names("tx_state") == ("tx_state_count", "tx_state_data_lo", "tx_state_data_hi")
    assert fmi_frames.signal_names("rx1", True, 16) == (
        "rx1_count", "rx1_data_lo", "rx1_data_hi", "rx1_data_w2", "rx1_data_w3", "rx1_format", "rx1_time_s")


def _secoc_paper(tmp_path, duration_s):
    text, _ = scenario_text("paper")
    assert "[security]" not in text
    text = text.replace('name = "paper"', 'name = "paper-secoc"', 1)
    text = text.replace("[reference]", '[security]\nmode = "secoc"\n\n[reference]', 1)
    text = text.replace("duration_s = ", f"duration_s = {duration_s!r}  # was ", 1)
    path = tmp_path / "paper-secoc.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _exported_run(scenario, tmp_path):
    """The exported system run over the scenario's duration: (result, bus.log lines,
    the bus FMU's JSON report)."""
    ex = export(scenario, tmp_path / "export", cross_check=False)
    log = tmp_path / "fmu" / "bus.log"
    log.parent.mkdir()
    result = simulate_system(ex.ssp, parameters={f"{BUS_COMPONENT}.log_path": str(log)})
    report = json.loads(log.with_suffix(".security.json").read_text(encoding="utf-8"))
    return result, log.read_text().splitlines(), report


def _in_process(sc, tmp_path):
    s = api.run(sc, tmp_path / "inproc", figures=False)
    return s, (tmp_path / "inproc" / "bus.log").read_text().splitlines()


def _violations(result, sc) -> tuple[int, float]:
    """Samples with a speed or spacing bound broken, from the plant FMUs' outputs; and
    the smallest spacing between communicating neighbours [m]."""
    c = sc.constraints
    x, y, vx, vy = (result.signal(q) for q in ("x_m", "y_m", "vx_mps", "vy_mps"))
    d = np.stack([np.hypot(x[:, a - 1] - x[:, b - 1], y[:, a - 1] - y[:, b - 1]) for a, b in sc.formation.edges],
                 axis=1)
    ok = ((vx > c.vx_mps[0]) & (vx < c.vx_mps[1]) & (vy > c.vy_mps[0]) & (vy < c.vy_mps[1])).all(axis=1)
    ok &= ((d > c.spacing_m[0]) & (d < c.spacing_m[1])).all(axis=1)
    ok &= np.isfinite(x).all(axis=1) & np.isfinite(vx).all(axis=1)
    return int((~ok).sum()), float(d.min())


@pytest.mark.slow
def test_secoc_paper_exported_gives_the_in_process_log(tmp_path):
    """Under SecOC every ActuatorCmd and VehicleState is a 16-byte CAN FD frame with bit
    rate switch: through the 16-byte slots the exported system puts the same frames, at
    the same times, on the bus as the in-process run."""
    path = _secoc_paper(tmp_path, 4.0)
    result, fmu_log, report = _exported_run(path, tmp_path)
    sc = load_scenario(str(path))
    _, log = _in_process(sc, tmp_path)
    fd = [line for line in fmu_log if "##" in line]
    assert len(fd) > 500 and all(line.split()[2].split("##")[1][0] == "1" for line in fd)   # BRS flag
    assert fmu_log == log
    assert report["security_mode"] == "secoc" and report["alarms"] == []
    assert report["protection_stats"]["GW"]["auth_failures"] == 0
    assert _violations(result, sc)[0] == 0


def _same_campaign(name, tmp_path):
    sc = load_scenario(name)
    result, fmu_log, report = _exported_run(name, tmp_path)
    s, log = _in_process(sc, tmp_path)
    names = [v.name for v in sc.vehicles]
    safe = [{"t_s": e["t_s"], "vehicle": names[e["vehicle"] - 1], "entered": e["entered"]}
            for e in report["safe_states"]]
    return sc, result, fmu_log, report, s, log, safe


@pytest.mark.slow
def test_a_dead_ecu_s_actuator_brakes_in_the_exported_system(tmp_path):
    """fault-ecu-dead: ECU 3's FMU falls silent at 10 s. The bus FMU's gateway hears no
    command and no heartbeat for command_timeout_s and brakes AV3 from its own sensors
    (the plant outputs wired into the bus): a braking force, not zero and not the held
    command; then what the spacing to the vehicles around it allows; the spacing holds;
    everything as in process."""
    sc, result, fmu_log, report, s, log, safe = _same_campaign("fault-ecu-dead", tmp_path)
    t = result.t_s
    flag = result[f"{BUS_COMPONENT}.AV3_safe_state"]
    assert not flag[t <= 10.0].any()
    k = int(np.argmax(flag > 0))
    assert flag[k:].all()                                     # it never hears ECU 3 again
    # its last frame, before 10 s, was heard; command_timeout_s after it the actuator knows
    assert 10.0 < t[k] <= 10.0 + sc.bus.command_timeout_s + sc.step_s
    assert result["ECU_3.silent"][t >= 10.0 + sc.step_s].all()
    force = result[f"{BUS_COMPONENT}.ActuatorCmd_3_force_x_n"]
    held = force[k - 1]
    first_s = (t >= t[k]) & (t < t[k] + sc.bus.command_timeout_s)   # its first second in it
    braking = force[k + 1:][first_s[k + 1:]]
    # controlled braking first (the held command was traction), then as much as the
    # spacing to the vehicles around it allows: never zero-force coasting, never the held command
    assert held > 0 and (braking < 0).all()
    assert (result["AV3.force_x_n"][k + 2:][first_s[k + 2:]] < 0).all()
    assert result["AV3.vx_mps"][first_s].min() < result["AV3.vx_mps"][k] - 0.5
    assert not np.isclose(force[k + 1:], 0.0).all() and not np.isclose(force[k + 1:], held).all()
    for other in (1, 2, 4):
        assert not result[f"{BUS_COMPONENT}.AV{other}_safe_state"].any()
    violations, min_spacing_m = _violations(result, sc)
    assert violations == 0 and min_spacing_m > sc.constraints.spacing_m[0]
    assert s["constraints"]["violations"] == 0
    assert safe == s["security"]["safe_states"] and [e["vehicle"] for e in safe] == ["AV3"]
    assert fmu_log == log


@pytest.mark.slow
def test_forged_commands_under_secoc_in_the_exported_system(tmp_path):
    """fault-forge-cmd-secoc: the attacker on the bus FMU's medium sends 15,000 forged
    ActuatorCmd_2 from 10 s; the gateway refuses every one (auth_failure), ECU_2's own-id
    check raises spoofing at the first; no safe state, no violation; the alarms, the
    refusals and the log are the in-process run's."""
    sc, result, fmu_log, report, s, log, safe = _same_campaign("fault-forge-cmd-secoc", tmp_path)
    assert report["alarms"] == s["security"]["alarms"]
    kinds = sorted((a["kind"], a["node"]) for a in report["alarms"])
    assert kinds == [("auth_failure", "GW"), ("spoofing", "ECU_2")]
    refused = int(result[f"{BUS_COMPONENT}.auth_failures"][-1])
    assert refused >= 10_000 and refused == s["bus"]["gateway"]["auth_failures"]
    assert report["fault_stats"]["attacker"]["sent"]["faults[0]"] >= refused
    assert result[f"{BUS_COMPONENT}.alarms"][-1] == len(report["alarms"])
    assert safe == [] == s["security"]["safe_states"]
    assert _violations(result, sc)[0] == 0 == s["constraints"]["violations"]
    assert fmu_log == log


@pytest.mark.slow
@pytest.mark.parametrize("name", ["fault-forge-cmd", "fault-spoof-state", "fault-babble", "fault-loss20"])
def test_attacks_in_the_exported_system_are_the_in_process_runs(name, tmp_path):
    """Forged commands under E2E alone (the gateway distrusts ActuatorCmd_2: AV2 brakes
    in its safe state), spoofed states (the bus's alarms reach the ECU FMUs, which
    distrust the neighbour: ECU_n_distrusted), a babbling node at 0x000 (every actuator
    starved into its safe state), 20 % random loss at every receiver (drawn in the bus
    FMU, frame for frame as in process): the same alarms, safe states and log as in
    process, and no bound broken."""
    sc, result, fmu_log, report, s, log, safe = _same_campaign(name, tmp_path)
    assert report["alarms"] == s["security"]["alarms"]
    assert bool(report["alarms"]) == (name != "fault-loss20")
    assert safe == s["security"]["safe_states"]
    assert _violations(result, sc)[0] == 0 == s["constraints"]["violations"]
    assert fmu_log == log
    if name == "fault-spoof-state":
        # each spoofed vehicle's neighbours were told to distrust it, and kept their
        # spacing to it from their own radar meanwhile
        told = {(i, j) for i in range(1, 5) for j in range(1, 5)
                if (result[f"{BUS_COMPONENT}.ECU_{i}_distrusted"].astype(int) >> (j - 1) & 1).any()}
        spoofed = {a["vehicle"] for a in report["alarms"] if a["kind"] == "spoofing"}
        assert {j for _, j in told} == spoofed
        assert all((result[f"ECU_{i}.degraded"].astype(int) >> (j - 1) & 1).any() for i, j in told)
