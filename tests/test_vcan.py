"""On a real SocketCAN bus (vcan0, vcan1): a run captured by candump, a bus log replayed
by canplayer, the split run (rig plus four ECU processes) under SecOC with forged
commands, and an ECU killed midway. Skipped, with the reason, where the kernel has no
vcan; CI boots a guest kernel that has it (.ci/vcan-tests).

There every Python process runs on an emulated CPU: a set of ECU processes costs
minutes, so one split run serves every check of the split rig but the kill, and the
plant FMU is built once (the session's fmu_dir) and put where each run looks for it
before building its own (half a minute of emulated CPU per build)."""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from fmu_setm.can_bus.dbc import DBC_PATH, actuator_frame_id
from fmu_setm.fmi.build import PLANT_FMU_NAME
from fmu_setm.scenario import load_scenario
from fmu_setm.testing import socketcan_available

from cli_text import messages

HIL = Path(__file__).parent / "data" / "hil.toml"
README = Path(__file__).resolve().parents[1] / "README.md"
pytestmark = [pytest.mark.vcan,
              pytest.mark.skipif(socketcan_available("vcan0", "vcan1") is not None,
                                 reason=str(socketcan_available("vcan0", "vcan1")))]


def fmu_setm(*args, timeout=900):
    return subprocess.run([sys.executable, "-m", "fmu_setm", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout)


def with_plant_fmu(out: Path, fmu_dir: Path) -> Path:
    """out, with the session's plant FMU in out/fmus: a run or a rig writing to out uses
    the FMU it finds there (whole, fmu_setm.fmi.build.ensure_plant_fmu) and builds none."""
    (out / "fmus").mkdir(parents=True, exist_ok=True)
    shutil.copyfile(fmu_dir / PLANT_FMU_NAME, out / "fmus" / PLANT_FMU_NAME)
    return out


def test_run_on_vcan0_is_what_candump_captures(tmp_path, fmu_dir):
    candump = shutil.which("candump")
    assert candump, "can-utils must be installed where vcan tests run"
    # hil.toml cut to 2 s: every kind of frame and the transient, at half the emulated CPU
    scenario = tmp_path / "hil2.toml"
    scenario.write_text(HIL.read_text().replace("duration_s = 4.0", "duration_s = 2.0"))
    assert load_scenario(str(scenario)).duration_s == 2.0
    with_plant_fmu(tmp_path / "out", fmu_dir)
    cap = subprocess.Popen([candump, "-l", "vcan0"], cwd=tmp_path, stdout=subprocess.DEVNULL,
                           stderr=subprocess.PIPE)
    time.sleep(1.0)
    out = tmp_path / "out"
    # mid-run, frames no node of the platoon sends (issue 23, item 6): a 29-bit id, a
    # remote frame on ECU_2's own command id, an 11-bit id outside the DBC; sent once the
    # run's own frames are on the wire (its bus.log is written as a whole at the end)
    injected = [can.Message(arbitration_id=0x1FFFFFFF, data=b"\x01\x02", is_extended_id=True),
                can.Message(arbitration_id=actuator_frame_id(2), is_remote_frame=True, dlc=6, is_extended_id=False),
                can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False)]
    with can.Bus(interface="socketcan", channel="vcan0") as inject:
        proc = subprocess.Popen([sys.executable, "-m", "fmu_setm", "run", str(scenario), "--bus",
                                 "socketcan:vcan0", "--out", str(out), "--no-figures"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        seen, deadline = 0, time.monotonic() + 600
        while seen < 40:
            assert proc.poll() is None and time.monotonic() < deadline, "the run ended before the injection"
            seen += inject.recv(0.5) is not None
        for msg in injected:
            inject.send(msg)
        assert proc.poll() is None, "the run ended while the frames were injected"
        stdout, stderr = proc.communicate(timeout=900)
    time.sleep(1.0)
    cap.send_signal(signal.SIGINT)
    cap.wait(10)
    assert proc.returncode == 0, stderr
    assert "as fast as it can" in "\n".join(messages(stderr))
    s = json.loads((out / "summary.json").read_text())
    assert s["bus"]["interface"] == "socketcan" and s["bus"]["time_base"] == "kernel"
    logs = list(tmp_path.glob("candump-*.log"))
    assert len(logs) == 1
    captured = list(can.LogReader(str(logs[0])))
    ours = list(can.LogReader(str(out / "bus.log")))

    def key(m):
        return m.arbitration_id, m.is_extended_id, m.is_remote_frame, bytes(m.data) if not m.is_remote_frame else b""

    # every frame on the wire in the log, the three strangers too, and the run went on
    assert [key(m) for m in captured] == [key(m) for m in ours]
    assert all(key(m) in [key(o) for o in ours] for m in injected)
    own = sum(v["frames_sent"] for v in s["vehicles"])
    assert len(captured) == s["bus"]["frames"] == len(ours) == own + len(injected)
    assert s["bus"]["frames_by_id"]["0x1FFFFFFF"] == 1
    # a remote frame on ECU_2's id carries nothing: not a spoofing, nobody distrusted
    assert not [a for a in s["security"]["alarms"] if a["kind"] == "spoofing"]
    assert s["security"]["safe_states"] == [] and s["security"]["degraded"] == []
    with open(logs[0]) as fh:
        dec = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC_PATH)],
                             stdin=fh, capture_output=True, text=True, check=True).stdout.splitlines()
    assert sum(1 for line in dec if "ActuatorCmd_" in line or "VehicleState_" in line) == own
    assert s["constraints"]["violations"] == 0


def test_canplayer_replays_a_run_log_onto_vcan0_faithfully(tmp_path, fmu_dir):
    """A simulated run's bus.log (simulation time on the 1e9 s epoch) replayed with its
    own timing by canplayer (vcan0=can0), captured on vcan0 by python-can with the
    kernel's receive timestamps: every frame, in order, never ahead of the log's timing
    and spread over the log's span. The installed can-utils' canplayer has no -o; it
    keeps the log's timing by default (-t would drop it). The capture is a socket read
    by this process with a large receive buffer, not candump: candump in the emulated
    guest once lost the last frames of the capture."""
    import dataclasses
    import socket
    import threading

    from fmu_setm import api
    canplayer = shutil.which("canplayer")
    assert canplayer, "can-utils must be installed where vcan tests run"
    sc = dataclasses.replace(load_scenario(str(HIL)), duration_s=2.0)
    s = api.run(sc, tmp_path / "run", figures=False, fmu_dir=fmu_dir)
    assert s["bus"]["time_base"] == "simulation" and s["bus"]["log_epoch_s"] == 1e9
    logged = list(can.LogReader(str(tmp_path / "run" / "bus.log")))
    assert len(logged) == s["bus"]["frames"] > 500
    assert logged[0].timestamp >= 1e9
    captured = []
    done = threading.Event()
    with can.Bus(interface="socketcan", channel="vcan0") as rx:
        rx.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 23)

        def read():
            while not (done.is_set() and len(captured) >= len(logged)):
                msg = rx.recv(0.2)
                if msg is not None:
                    captured.append(msg)
                elif done.is_set():
                    return

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        time.sleep(0.5)
        launched_s = time.time()   # the kernel's clock, as the receive timestamps
        play = subprocess.run([canplayer, "-I", str(tmp_path / "run" / "bus.log"), "vcan0=can0"],
                              capture_output=True, text=True, timeout=300)
        deadline = time.monotonic() + 60.0
        while len(captured) < len(logged) and time.monotonic() < deadline:
            time.sleep(0.05)
        done.set()
        reader.join(5.0)
    assert play.returncode == 0, play.stderr
    assert [(m.channel, m.arbitration_id, bytes(m.data)) for m in captured] == \
        [("vcan0", m.arbitration_id, bytes(m.data)) for m in logged]
    # timing: canplayer sends a frame once its time since the first frame has come
    # (polling every 1 ms), and its first frame comes after it was launched; a guest
    # kernel without KVM may run late, never early. Measured from the launch: a first
    # frame that came late (a busy machine) does not make the others look early
    log_rel = [m.timestamp - logged[0].timestamp for m in logged]
    cap_rel = [m.timestamp - captured[0].timestamp for m in captured]
    late_s = [m.timestamp - (launched_s + l) for m, l in zip(captured, log_rel)]
    assert min(late_s) > -0.001, min(late_s)
    # and none later than a second behind the first one's pace
    behind_s = [c - l for c, l in zip(cap_rel, log_rel)]
    assert max(behind_s) < 1.0, max(behind_s)
    assert cap_rel[-1] >= log_rel[-1] - 0.005


def readme_example(after: str) -> str:
    """The first indented code block after the README paragraph that starts with `after`,
    dedented, on its own line numbers in README.md (a failure points at the README)."""
    text = README.read_text(encoding="utf-8")
    start = text.index(after)
    block = re.search(r"\n\n((?:    .*\n|\n)+)", text[start:])
    first_line = text.count("\n", 0, start + block.start(1)) + 1
    return "\n" * (first_line - 1) + "\n".join(line[4:] for line in block.group(1).splitlines())


def test_killing_one_ecu_is_noticed_and_survived(can_rig, tmp_path, monkeypatch, fmu_dir):
    """The README's can_rig example as written, on the scenario file it names (hil.toml's
    content as my_scenario.toml in the working directory): ECU_3 killed at 2 s and no
    constraint violated. Then what the neighbours and the rig said about it, and every
    command on the wire in E2E's layout (hil.toml's security: classic 6-byte frames)."""
    code = readme_example("For your own HIL-style tests")
    assert 'can_rig("my_scenario.toml"' in code and "rig.wait_until(2.0)" in code and "rig.kill(3)" in code
    (tmp_path / "my_scenario.toml").write_text(HIL.read_text())
    with_plant_fmu(tmp_path / "rig", fmu_dir)        # where can_rig's rig writes (--out)
    monkeypatch.chdir(tmp_path)
    rigs = []

    def can_rig_seen(*args, **kwargs):
        rigs.append(can_rig(*args, **kwargs))
        return rigs[-1]

    namespace = {}
    exec(compile(code, str(README), "exec"), namespace)
    [example] = [f for name, f in namespace.items() if name.startswith("test_") and callable(f)]
    example(can_rig_seen)                 # the README's own assertion: no violation
    [rig] = rigs
    s = rig.wait()                        # ended already: its summary again
    for n in (1, 2, 4):
        assert rig.ecus[n].returncode == 0, rig.log(n)
    assert rig.rig.returncode == 0, rig.log("rig")
    timeout = load_scenario(str(HIL)).bus.state_timeout_s
    heartbeat = load_scenario(str(HIL)).trigger.max_silence_s
    for n in (2, 4):                      # AV3's neighbours on the ring
        silences = [x for x in rig.report(n)["silences"] if x["neighbour"] == 3]
        assert len(silences) == 1, rig.log(n)
        # AV3 sent its last state at most one heartbeat before it died (at >= 2.0 s);
        # the neighbours notice one timeout after that last state, not before, and
        # late only by the kill's own wall-clock delay
        assert 2.0 - heartbeat + timeout - 0.01 <= silences[0]["t_s"] <= 2.0 + timeout + 1.0
        assert "no state frame from vehicle 3" in rig.log(n)
    assert "ECU_3" in rig.log("rig") and "safe state" in rig.log("rig")
    assert s["constraints"]["violations"] == 0
    commands = [m for m in can.LogReader(str(tmp_path / "rig" / "bus.log"))
                if m.arbitration_id in {actuator_frame_id(n) for n in range(1, 5)}]
    assert {m.arbitration_id for m in commands} == {actuator_frame_id(n) for n in range(1, 5)}
    assert all(not m.is_fd and m.dlc == 6 for m in commands)


SECOC_FORGE = """

[security]
mode = "secoc"
# written beside the scenario by forge_scenario: the seed-1 keys as a key file, so the
# host's reference and the guest's run share them (a real bus takes no derived keys)
key_file = "keys.json"

[[faults]]
kind = "forge"
frame = "ActuatorCmd_2"
from_s = 1.5
rate_hz = 1000.0
force_x_n = -9000.0     # full braking, if it got through
force_y_n = 0.0
with_keys = false
"""


def forge_scenario(folder: Path) -> Path:
    """hil.toml cut to 3 s (settled by 2.5 s, 1.5 s of forgeries) under SecOC with
    SECOC_FORGE's attacker, as folder/forge.toml."""
    text = HIL.read_text().replace("duration_s = 4.0", "duration_s = 3.0").replace(
        'name = "hil"', 'name = "hil-secoc-forge"')
    assert "duration_s = 3.0" in text and "hil-secoc-forge" in text
    assert "\n[security]" not in text and "[[faults]]" not in text
    path = folder / "forge.toml"
    path.write_text(text + SECOC_FORGE)
    from fmu_setm.can_bus.keys import derive_keys, sending_nodes, write_keys
    write_keys(derive_keys(1, sending_nodes(4)), folder / "keys.json", overwrite=True)
    return path


def reference_summary(folder: Path, fmu_dir: Path | None) -> dict:
    """The split run's scenario (forge_scenario) run in one process on the simulated bus:
    its summary, and the scenario's text it ran."""
    from fmu_setm import api
    path = forge_scenario(folder)
    api.run(str(path), folder / "out", figures=False, fmu_dir=fmu_dir)
    # as the file has it, so that a reference read back is the same as one just run
    return {"scenario": path.read_text(), "summary": json.loads((folder / "out" / "summary.json").read_text())}


@pytest.fixture(scope="module")
def in_process(tmp_path_factory, fmu_dir):
    """The reference counts: reference_summary(), or the one in the file that
    FMU_SETM_TEST_VCAN_REFERENCE names when it ran this very scenario. The simulated bus
    is deterministic, so CI computes it at the host's native speed (.ci/vcan-tests:
    `python tests/test_vcan.py reference FILE FMU_DIR`) instead of the guest's emulated
    CPU; any other text is run again here."""
    d = tmp_path_factory.mktemp("ref")
    given = os.environ.get("FMU_SETM_TEST_VCAN_REFERENCE")
    if given and Path(given).is_file():
        ref = json.loads(Path(given).read_text())
        if ref.get("scenario") == forge_scenario(d).read_text():
            return ref["summary"]
    return reference_summary(d, fmu_dir)["summary"]


def test_split_run_under_secoc_matches_the_in_process_run_and_refuses_every_forgery(tmp_path, fmu_dir,
                                                                                     in_process):
    """The split run (the rig in this process: run_rig, the same as `fmu-setm rig`, so
    its ECUs' reports join its result; four ECU processes) on vcan0 and vcan1, under
    SecOC (CAN FD: the sockets opened with fd=True, vcan0 at MTU 72) while the rig's
    attacker forges ActuatorCmd_2 at 1 kHz from 1.5 s.

    As the in-process run of the same scenario: no bound violated, the formation settled,
    each vehicle's own command count that of the in-process run within what wall-clock
    scheduling moves, and what each ECU counted what the rig read from it (AV2's, which
    the forgeries share an id with: at least what its gateway applied, at most what ECU_2
    sent). The attack: every ActuatorCmd on the wire is a 16-byte FD frame; the
    forgeries the rig logged are exactly those an independent SecOC receiver refuses and
    as many as the attacker sent; the gateway refused every one it read; only ECU_2's
    own commands reached AV2; ECU_2's process and the gateway raised auth_failure alarms
    (no MAC: no spoofing, nobody distrusted); no safe state."""
    import collections

    from fmu_setm.nodes.security import protection_of
    from fmu_setm.results.summary import security_summary, summarize, violation_mask
    from fmu_setm.sim.buses import bus_settings
    from fmu_setm.sim.rig import run_rig

    mtu = Path("/sys/class/net/vcan0/mtu").read_text().strip()
    assert mtu == "72", f"vcan0 has MTU {mtu}: CAN FD needs `ip link set vcan0 mtu 72` before `up`"
    path = forge_scenario(tmp_path)
    sc = load_scenario(str(path))
    from_s, fid = 1.5, actuator_frame_id(2)
    logs = {v: open(tmp_path / f"ecu{v}.log", "w") for v in range(1, 5)}
    procs = {v: subprocess.Popen([sys.executable, "-m", "fmu_setm", "ecu", str(path), "--vehicle", str(v),
                                  "--bus", "socketcan:vcan0", "--sensor-bus", "socketcan:vcan1",
                                  "--report", str(tmp_path / f"ecu{v}.json")],
                                 stdout=logs[v], stderr=subprocess.STDOUT) for v in range(1, 5)}

    def reports():
        for p in procs.values():
            p.wait(120)
        return {v: json.loads((tmp_path / f"ecu{v}.json").read_text()) for v in procs}

    rig_log = open(tmp_path / "rig.log", "w")
    try:
        r = run_rig(sc, tmp_path / "rig", bus=bus_settings(sc, ("socketcan", "vcan0")),
                    sensor_bus=bus_settings(sc, ("socketcan", "vcan1")), speed=0.1, log=rig_log,
                    fmu_dir=fmu_dir, command_timeout_s=sc.bus.command_timeout_s, ecu_reports=reports)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait(10)
        rig_log.close()
        for f in logs.values():
            f.close()
    ecu_log = {v: (tmp_path / f"ecu{v}.log").read_text() for v in procs}
    for v, p in procs.items():
        assert p.returncode == 0, ecu_log[v]
    rep = reports()
    rig_text = (tmp_path / "rig.log").read_text()
    assert "security secoc (CAN FD)" in rig_text and "every ECU is up" in rig_text, rig_text
    # the wire, as the rig's monitor logged it (candump format, FD flagged)
    logged = list(can.LogReader(str(tmp_path / "rig" / "bus.log")))
    commands = [m for m in logged if m.arbitration_id in {actuator_frame_id(n) for n in range(1, 5)}]
    assert {m.arbitration_id for m in commands} == {actuator_frame_id(n) for n in range(1, 5)}
    assert all(m.is_fd and len(m.data) == 16 for m in commands)
    wire = [m for m in logged if m.arbitration_id == fid]
    assert wire
    check = protection_of(sc).receiver()
    # (read without a time: by the freshness counter alone, in the order sent)
    forged = collections.Counter(bytes(m.data) for m in wire if check.receive(m) is None)
    sec = security_summary(r)
    sent = sec["faults"]["attacker_sent"]["faults[0]"]
    assert sent >= (sc.duration_s - from_s) / sc.step_s
    assert sum(forged.values()) == sent == sec["frames_by_sender"]["ATTACKER"]["0x082"]
    assert len(wire) - sent <= rep[2]["events"]          # the rest is ECU_2's own
    t_end = r.t_s[-1]
    read = [(t, bytes(d)) for t, i, d in r.frames if i == fid]
    n_before_end = sum(1 for t, d in read if d in forged and t < t_end - sc.step_s / 2)
    assert n_before_end <= r.gateway_stats["auth_failures"] <= sum(1 for _, d in read if d in forged)
    assert sec["commands_applied"]["AV2"] <= sum(1 for _, d in read if d not in forged) <= rep[2]["events"]
    # ECU_2's own-id check: frames on its id without its MAC prove nothing against AV2 (an
    # auth failure, not a spoofing: nobody distrusts it)
    assert not [a for a in rep[2]["alarms"] if a["kind"] == "spoofing"], ecu_log[2]
    spoofs = [a for a in rep[2]["alarms"] if a["kind"] == "auth_failure"]
    assert [(a["id"], a["node"]) for a in spoofs] == [("0x082", "ECU_2")], ecu_log[2]
    # stamped with ECU_2's own clock, late or early by its lag behind the rig's
    assert abs(spoofs[0]["t_s"] - from_s) < 0.5
    assert [a["id"] for a in sec["alarms"] if a["kind"] == "auth_failure" and a["node"] == "GW"] == ["0x082"]
    assert all(rep[v]["alarms"] == [] for v in (1, 3, 4))
    assert sec["safe_states"] == [], rig_text
    assert int(violation_mask(r).sum()) == 0
    # the split run against the in-process one
    s = summarize(r)
    assert s["constraints"]["violations"] == 0, rig_text
    assert s["formation"]["final_error_m"] < 0.5
    # a real bus names no sender: AV2's count holds every 0x082 the rig read, forgeries too
    assert s["vehicles"][1]["control_updates"] == len(read)
    own = [v["control_updates"] for v in s["vehicles"]]
    own[1] = sum(1 for _, d in read if d not in forged)
    for n, (v, ref) in enumerate(zip(s["vehicles"], in_process["vehicles"]), start=1):
        # wall-clock scheduling: an ECU reads its sensors when the OS runs it, a command
        # reaches the plant a step or more later than in the lock-step run
        assert abs(own[n - 1] - ref["control_updates"]) <= 0.5 * ref["control_updates"] + 20, \
            (v["name"], own[n - 1], ref["control_updates"])
        assert rep[n]["ended"] == "rig clock said the run is over", ecu_log[n]
        if n != 2:
            assert rep[n]["events"] == own[n - 1], (v["name"], rep[n]["events"], own[n - 1])


if __name__ == "__main__":
    # python tests/test_vcan.py reference FILE FMU_DIR: the in_process fixture's
    # reference, computed here for a guest to read (.ci/vcan-tests)
    import tempfile
    if len(sys.argv) != 4 or sys.argv[1] != "reference":
        sys.exit("usage: python tests/test_vcan.py reference FILE FMU_DIR")
    with tempfile.TemporaryDirectory() as tmp:
        ref = reference_summary(Path(tmp), Path(sys.argv[3]))
    Path(sys.argv[2]).write_text(json.dumps(ref))
