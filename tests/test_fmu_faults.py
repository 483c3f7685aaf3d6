"""Safe degradation, fault campaigns and SecOC through the exported FMI 2.0 system (the
plant, ECU and bus FMUs stepped by this package's master, fmi.fmi2.master), against the
in-process run of the same scenario: the same candump log byte for byte, the same
intrusion alarms, the same safe-state transitions; the bounds checked against the
plant FMUs' outputs."""

import dataclasses
import json
import math
import os
import re
import stat
import subprocess
import sys
import zipfile

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fmu_setm.can_bus import fmi_frames
from fmu_setm.can_bus.keys import load_keys, sending_nodes
from fmu_setm import api
from fmu_setm.errors import SimulationError
from fmu_setm.fmi.build import KEY_RESOURCE, carries_keys
from fmu_setm.fmi.export import BUS_FMU, ECU_FMU, PLANT_FMU, export
from fmu_setm.fmi.host import ExtractedFmu
from fmu_setm.fmi.fmi2.master import simulate_system
from fmu_setm.fmi.system import BUS_COMPONENT
from fmu_setm.scenario import load_scenario, scenario_text

from cli_text import one_message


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
    text, _ = scenario_text("paper-published")   # the paper's rule: traffic enough for 500 FD frames
    assert "[security]" not in text
    text = text.replace('name = "paper-published"', 'name = "paper-secoc"', 1)
    text = text.replace("[reference]", '[security]\nmode = "secoc"\nderived_keys = true\n\n[reference]', 1)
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


# the built-in campaigns below attack from 10 s: 4 s of it hold their first alarms, the
# safe states they lead to (one command timeout) and a second in them; the in-process
# tests (tests/test_fault_campaigns.py) run them whole
CAMPAIGN_CUT_S = 14.0


def _same_campaign(name, tmp_path, duration_s=CAMPAIGN_CUT_S):
    path = _scenario_file(tmp_path, name, duration_s)
    sc = load_scenario(str(path))
    result, fmu_log, report = _exported_run(str(path), tmp_path)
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
    """fault-forge-cmd-secoc: the attacker on the bus FMU's medium sends forged
    ActuatorCmd_2 at 1 kHz from 10 s; the gateway refuses every one (auth_failure),
    as does ECU_2's own-id check, at the first (no MAC: not a spoofing of AV2, nobody
    distrusts it); no safe state, no violation; the
    alarms, the refusals and the log are the in-process run's (whose whole 15 s of
    forgeries, >= 10,000, tests/test_fault_campaigns.py counts)."""
    sc, result, fmu_log, report, s, log, safe = _same_campaign("fault-forge-cmd-secoc", tmp_path)
    assert report["alarms"] == s["security"]["alarms"]
    kinds = sorted((a["kind"], a["node"]) for a in report["alarms"])
    assert kinds == [("auth_failure", "ECU_2")]
    refused = int(result[f"{BUS_COMPONENT}.auth_failures"][-1])
    assert refused >= 0.95 * (sc.duration_s - 10.0) * 1000 and refused == s["bus"]["gateway"]["auth_failures"]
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


# ---- every other campaign through the exported system -----------------------------------

def _scenario_file(folder, name, duration_s, edits=()):
    """The built-in campaign `name` as a TOML file in folder, cut to duration_s (the
    attack and what it leads to, no more), with the (old, new) text edits."""
    text, _ = scenario_text(name)
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new, 1)
    text, n = re.subn(r"^duration_s = .*$", f"duration_s = {duration_s!r}  # shortened", text, count=1,
                      flags=re.M)
    assert n == 1
    path = folder / f"{name}.toml"
    path.write_text(text, encoding="utf-8")
    return path


# campaign -> (the built-in it is, its duration [s], text edits, the (kind, node) of its
# alarms, the vehicles whose actuators enter their safe state); each duration is the
# shortest that covers the attack's first alarms and the safe states it leads to
_REPLAY_STATE = [('name = "fault-replay-secoc"', 'name = "replay-state-secoc"'),
                 ('frame = "ActuatorCmd_2"', 'frame = "VehicleState_2"')]
CAMPAIGNS = {
    # ActuatorCmd_2 replayed from 5.4 s: ECU_2's own-id check; under E2E alone the
    # gateway distrusts the id and AV2 brakes in its safe state from 6.0 s
    "fault-replay": ("fault-replay", 7.0, (), {("spoofing", "ECU_2")}, {"AV2"}),
    # a forged ActuatorCmd_3 from 0 s: AV3's safe state at 1.0 s
    "fault-wrong-counter": ("fault-wrong-counter", 2.0, (), {("spoofing", "ECU_3")}, {"AV3"}),
    # half of the frames lost at every receiver: no alarm, the first safe states at 6.4 s
    # and 6.9 s (AV3, AV1) and their ends
    "fault-loss50": ("fault-loss50", 7.5, (), set(), {"AV1", "AV3"}),
    # forged VehicleState_1 and _2 from 10 s, no key: the ECUs' own-id checks see frames
    # that do not authenticate (auth_failure, not spoofing: nobody is distrusted); the
    # receivers' refusals of the same ids join those episodes
    "fault-spoof-state-secoc": ("fault-spoof-state-secoc", 10.5, (),
                                {("auth_failure", "ECU_1"), ("auth_failure", "ECU_2")}, set()),
    # ECU_2's own commands sent again: its own-id check knows them (a replay), the
    # gateway's receiver refuses them too (the same episode)
    "fault-replay-secoc": ("fault-replay-secoc", 6.0, (), {("replay", "ECU_2")}, set()),
    # the forged commands do not authenticate: ECU_3's own-id check and the gateway
    "fault-wrong-counter-secoc": ("fault-wrong-counter-secoc", 2.0, (), {("auth_failure", "ECU_3")}, set()),
    # fault-replay-secoc at VehicleState_2: ECU_2's own-id check first, the receivers'
    # replay alarms in its episode
    "replay-state-secoc": ("fault-replay-secoc", 6.0, _REPLAY_STATE, {("replay", "ECU_2")}, set()),
}
_SHORT = {"fault-wrong-counter", "fault-wrong-counter-secoc"}
# campaigns whose forged states share a bus step with genuine ones while nobody distrusts
# the victim (SecOC refuses them): the FMI 2.0 bus's one-frame slot differs from here on
_MAILBOX = {"fault-spoof-state-secoc"}


@dataclasses.dataclass
class Campaign:
    name: str
    sc: object
    result: object          # the exported system's SystemResult
    fmu_log: list           # its bus.log lines
    report: dict            # the bus FMU's JSON report
    summary: dict           # the in-process run's summary.json
    log: list               # the in-process bus.log lines
    safe: list              # the report's safe states with vehicle names, as summary.json has them

    @property
    def secured(self) -> bool:
        return self.sc.security.mode == "secoc"


def _campaign_params():
    out = []
    for name in CAMPAIGNS:
        # one group per campaign: with --dist loadgroup its system is run by one worker
        marks = [pytest.mark.xdist_group(name=f"fmu-{name}")]
        if name not in _SHORT:
            marks.append(pytest.mark.slow)
        out.append(pytest.param(name, marks=marks, id=name))
    return out


@pytest.fixture(scope="module", params=_campaign_params())
def campaign(request, tmp_path_factory):
    """One campaign, exported and run through the FMUs and run in process, shared by
    the assertions below."""
    name = request.param
    base, duration_s, edits, _, _ = CAMPAIGNS[name]
    folder = tmp_path_factory.mktemp(name)
    path = _scenario_file(folder, base, duration_s, edits)
    sc = load_scenario(str(path))
    result, fmu_log, report = _exported_run(path, folder)
    s, log = _in_process(sc, folder)
    names = [v.name for v in sc.vehicles]
    safe = [{"t_s": e["t_s"], "vehicle": names[e["vehicle"] - 1], "entered": e["entered"]}
            for e in report["safe_states"]]
    return Campaign(name, sc, result, fmu_log, report, s, log, safe)


def _first_shared_mailbox(lines, sc):
    """The number of log lines up to the end of the first bus step in which two frames
    of one VehicleState id were delivered (None: no such step). The FMI 2.0 bus hands
    each ECU FMU one frame per state id and step (its slot): of two, the ECUs see the
    later only, where the in-process ECUs read both."""
    from fmu_setm.can_bus.dbc import state_frame_id
    from fmu_setm.can_bus.log import DEFAULT_LOG_EPOCH_S
    states = {state_frame_id(v) for v in range(1, len(sc.vehicles) + 1)}
    seen, shared_step = set(), None
    for n, line in enumerate(lines):
        t = float(line.split(")")[0][1:]) - DEFAULT_LOG_EPOCH_S
        fid = int(line.split()[2].split("#")[0], 16)
        step = math.ceil(t / sc.step_s - 1e-6)
        if shared_step is not None and step > shared_step:
            return n
        if fid in states:
            if (fid, step) in seen and shared_step is None:
                shared_step = step
            seen.add((fid, step))
    return len(lines) if shared_step is not None else None


def test_a_campaign_in_the_exported_system_puts_the_in_process_frames_on_the_bus(campaign):
    assert len(campaign.fmu_log) > 1000 * campaign.sc.duration_s / 10
    shared = _first_shared_mailbox(campaign.log, campaign.sc)
    if campaign.name in _MAILBOX:
        # a forged state and its victim's genuine one in one step: the ECU FMUs see the
        # forgery only (docs/method.md "Known issues"); the same frames until then
        assert shared is not None and shared < len(campaign.log)
        assert campaign.fmu_log[:shared] == campaign.log[:shared]
    else:
        assert campaign.fmu_log == campaign.log
    if campaign.secured:
        # every ActuatorCmd and VehicleState a 16-byte CAN FD frame with bit rate switch
        assert any("##1" in line for line in campaign.fmu_log)


def test_a_campaign_in_the_exported_system_raises_the_in_process_alarms(campaign):
    """The bus FMU's report lists the alarms of the in-process run, in its order, with
    the nodes that raised them: the rate monitor, the own-id checks and the gateway's
    receiver inside the bus, and the receivers inside the ECU FMUs."""
    report, s = campaign.report, campaign.summary
    assert report["alarms"] == s["security"]["alarms"]
    assert {(a["kind"], a["node"]) for a in report["alarms"]} == CAMPAIGNS[campaign.name][3]
    assert campaign.result[f"{BUS_COMPONENT}.alarms"][-1] == len(report["alarms"])


def test_every_frame_a_receiver_refused_with_an_alarm_is_counted_as_in_process(campaign):
    """The ECUs' receivers inside their FMUs and the gateway's inside the bus refused
    as many frames as replayed or not authentic as the in-process run's receivers; an
    ECU whose receiver raised an alarm counts it in its own `alarms` output too."""
    r, sec = campaign.result, campaign.summary["security"]
    n = len(campaign.sc.vehicles)
    by_ecu = {f"ECU_{i}": int(r[f"ECU_{i}.rx_alarm_events"][-1]) for i in range(1, n + 1)}
    gw = campaign.report["protection_stats"]["GW"]
    refused = sum(by_ecu.values()) + int(gw.get("auth_failures", 0) or 0) + int(gw.get("replays", 0) or 0)
    assert refused == sec["auth_failures"] + sec["replays"]
    from fmu_setm.nodes.ids import own_ids
    for a in campaign.report["alarms"]:
        own = int(a["id"], 16) in own_ids(a["node"], n)   # raised by the node's own-id check, in the bus
        if a["kind"] in ("replay", "auth_failure") and a["node"] != "GW" and not own:
            assert by_ecu[a["node"]] > 0 and r[f"{a['node']}.alarms"][-1] > 0
    if not campaign.secured:
        assert refused == 0   # E2E raises no receiver alarm


def test_a_campaign_in_the_exported_system_enters_the_in_process_safe_states(campaign):
    assert campaign.safe == campaign.summary["security"]["safe_states"]
    assert {e["vehicle"] for e in campaign.safe if e["entered"]} == CAMPAIGNS[campaign.name][4]


def test_a_campaign_in_the_exported_system_keeps_the_in_process_bounds(campaign):
    """As many samples with a bound broken (from the plant FMUs' outputs) as in process;
    none under SecOC, none with half the frames lost."""
    violations, _ = _violations(campaign.result, campaign.sc)
    assert violations == campaign.summary["constraints"]["violations"]
    if campaign.secured or campaign.name == "fault-loss50":
        assert violations == 0


# ---- a key file carried in the FMUs' resources ------------------------------------------

def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "fmu_setm", *map(str, args)], capture_output=True, text=True,
                          timeout=600, cwd=cwd)


# the tests that share `keyed`: one worker runs them all (pytest-xdist --dist loadgroup)
_KEYED = pytest.mark.xdist_group(name="fmu-keyed")


@pytest.fixture(scope="module")
def keyed(tmp_path_factory):
    """A SecOC campaign with a generated key file (relative to the working directory,
    as the in-process run reads it), exported and run in process; then the key file is
    deleted and the exported system run from another working directory."""
    d = tmp_path_factory.mktemp("keyed")
    (d / "secret").mkdir()
    out = {"gen": _cli("keys", "generate", "fault-wrong-counter-secoc", "--out", "secret/keys.json", cwd=d)}
    assert out["gen"].returncode == 0, out["gen"].stderr
    ring = load_keys(d / "secret" / "keys.json", sending_nodes(4))
    _scenario_file(d, "fault-wrong-counter-secoc", 1.0,
                   [("[security]\n", '[security]\nkey_file = "secret/keys.json"\n'), ("derived_keys = true\n", "")])
    out["export"] = _cli("export", "fault-wrong-counter-secoc.toml", "--out", "out", "--no-cross-check", cwd=d)
    assert out["export"].returncode == 0, out["export"].stderr
    out["run"] = _cli("run", "fault-wrong-counter-secoc.toml", "--out", "inproc", "--no-figures", cwd=d)
    assert out["run"].returncode == 0, out["run"].stderr
    (d / "secret" / "keys.json").unlink()
    (d / "elsewhere").mkdir()
    out["cosim"] = _cli("cosim", d / "out" / "fault-wrong-counter-secoc.ssp", "--log", "bus.log", cwd=d / "elsewhere")
    return d, ring, out


@_KEYED
def test_the_exported_system_runs_without_its_key_file_from_any_folder(keyed):
    """The ECU and bus FMUs verify and sign with the copy of the key file in their
    resources: with the original deleted and another working directory the system puts
    the in-process run's frames on the bus and raises its alarms."""
    d, _, out = keyed
    assert out["cosim"].returncode == 0, out["cosim"].stderr
    fmu_log = (d / "elsewhere" / "bus.log").read_text()
    assert fmu_log == (d / "inproc" / "bus.log").read_text()
    assert "##1" in fmu_log
    report = json.loads((d / "elsewhere" / "bus.security.json").read_text())
    summary = json.loads((d / "inproc" / "summary.json").read_text())
    assert report["alarms"] == summary["security"]["alarms"]
    assert {(a["kind"], a["node"]) for a in report["alarms"]} == {("auth_failure", "ECU_3")}
    assert report["protection_stats"]["GW"]["auth_failures"] > 100


@_KEYED
def test_only_the_fmus_that_need_keys_carry_them_readable_by_their_owner_only(keyed):
    d, ring, _ = keyed
    out = d / "out"
    assert carries_keys(out / ECU_FMU) and carries_keys(out / BUS_FMU) and not carries_keys(out / PLANT_FMU)
    for name in (ECU_FMU, BUS_FMU, "fault-wrong-counter-secoc.ssp"):
        assert stat.S_IMODE((out / name).stat().st_mode) == 0o600, name
    for name in (ECU_FMU, BUS_FMU):
        with zipfile.ZipFile(out / name) as z:
            info = z.getinfo(f"resources/{KEY_RESOURCE}")
            assert stat.S_IMODE(info.external_attr >> 16) == 0o600
            assert json.loads(z.read(info))["keys"] == {node: key.hex() for node, key in ring.items()}
        with ExtractedFmu(out / name) as fmu:
            # unzipped as the zip records it
            key = os.path.join(fmu.unzipdir, "resources", KEY_RESOURCE)
            assert stat.S_IMODE(os.stat(key).st_mode) == 0o600


def _key_texts(ring):
    for key in ring.values():
        yield key.hex()
        yield key.hex().upper()


@_KEYED
def test_no_key_appears_in_what_the_runs_print_log_or_write(keyed):
    d, ring, out = keyed
    texts = [p.stdout + p.stderr for p in out.values()]
    blobs = [p.read_bytes() for folder in (d / "inproc", d / "elsewhere") for p in folder.iterdir() if p.is_file()]
    blobs.append((d / "out" / "OspSystemStructure.xml").read_bytes())
    with zipfile.ZipFile(d / "out" / "fault-wrong-counter-secoc.ssp") as z:
        blobs.append(z.read("SystemStructure.ssd"))
    for name in (ECU_FMU, BUS_FMU):
        with zipfile.ZipFile(d / "out" / name) as z:
            # everything in the FMU but the key file itself: model description, scenario, scripts
            blobs += [z.read(n) for n in z.namelist() if n != f"resources/{KEY_RESOURCE}"]
    assert len(blobs) > 10 and any(b"auth_failure" in b for b in blobs)
    for secret in _key_texts(ring):
        assert all(secret not in text for text in texts)
        assert all(secret.encode() not in blob for blob in blobs)
    for key in ring.values():
        assert all(key not in blob for blob in blobs)


@_KEYED
def test_an_fmu_without_its_key_file_refuses_to_initialise_in_one_line(keyed):
    """An FMU whose resources lost the key file does not fall back on the working
    directory: it refuses initialisation, saying what is missing and no key."""
    d, ring, _ = keyed
    for name, start in ((ECU_FMU, {"vehicle": 1}), (BUS_FMU, {"log_path": ""})):
        with ExtractedFmu(d / "out" / name) as fmu:
            os.remove(os.path.join(fmu.unzipdir, "resources", KEY_RESOURCE))
            inst = fmu.instance("probe")
            try:
                with pytest.raises(SimulationError, match="carries no key file") as info:
                    inst.start(start, 0.0, 1.0)
            finally:
                inst.close()
        assert len(str(info.value).splitlines()) == 1
        assert all(secret not in str(info.value) for secret in _key_texts(ring))


def test_export_refuses_a_missing_key_file_in_one_line(tmp_path):
    _scenario_file(tmp_path, "fault-replay-secoc", 1.0, [("[security]\n", '[security]\nkey_file = "nokeys.json"\n'),
                                                          ("derived_keys = true\n", "")])
    proc = _cli("export", "fault-replay-secoc.toml", "--out", "out", cwd=tmp_path)
    assert proc.returncode == 2
    line = one_message(proc.stderr)
    assert "security.key_file" in line and "nokeys.json" in line
    assert not (tmp_path / "out" / ECU_FMU).exists()
