"""On a real SocketCAN bus (vcan0, vcan1): a run captured by candump, the split run
(rig plus four ECU processes) and an ECU killed midway. Skipped, with the reason, where
the kernel has no vcan; CI boots a guest kernel that has it (.ci/vcan-tests)."""

import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from can_bus.dbc import DBC_PATH
from fmu_setm.scenario import load_scenario
from fmu_setm.testing import socketcan_available

HIL = Path(__file__).parent / "data" / "hil.toml"
README = Path(__file__).resolve().parents[1] / "README.md"
pytestmark = [pytest.mark.vcan,
              pytest.mark.skipif(socketcan_available("vcan0", "vcan1") is not None,
                                 reason=str(socketcan_available("vcan0", "vcan1")))]


def fmu_setm(*args, timeout=900):
    return subprocess.run([sys.executable, "-m", "fmu_setm", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout)


@pytest.fixture(scope="module")
def in_process(tmp_path_factory):
    """The same scenario in one process on the simulated bus: the reference counts."""
    from fmu_setm import api
    return api.run(str(HIL), tmp_path_factory.mktemp("ref"), figures=False)


def test_run_on_vcan0_is_what_candump_captures(tmp_path):
    candump = shutil.which("candump")
    assert candump, "can-utils must be installed where vcan tests run"
    cap = subprocess.Popen([candump, "-l", "vcan0"], cwd=tmp_path, stdout=subprocess.DEVNULL,
                           stderr=subprocess.PIPE)
    time.sleep(1.0)
    proc = fmu_setm("run", HIL, "--bus", "socketcan:vcan0", "--out", tmp_path / "out", "--no-figures")
    time.sleep(1.0)
    cap.send_signal(signal.SIGINT)
    cap.wait(10)
    assert proc.returncode == 0, proc.stderr
    assert "as fast as it can" in proc.stderr
    import json
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["bus"]["interface"] == "socketcan" and s["bus"]["time_base"] == "kernel"
    logs = list(tmp_path.glob("candump-*.log"))
    assert len(logs) == 1
    captured = list(can.LogReader(str(logs[0])))
    ours = list(can.LogReader(str(tmp_path / "out" / "bus.log")))
    assert len(captured) == s["bus"]["frames"] == len(ours) == sum(v["frames_sent"] for v in s["vehicles"])
    assert [(m.arbitration_id, bytes(m.data)) for m in captured] == [(m.arbitration_id, bytes(m.data)) for m in ours]
    with open(logs[0]) as fh:
        dec = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC_PATH)],
                             stdin=fh, capture_output=True, text=True, check=True).stdout.splitlines()
    assert len(dec) == len(captured) and all("ActuatorCmd_" in l or "VehicleState_" in l for l in dec)
    assert s["constraints"]["violations"] == 0


def test_split_run_matches_the_in_process_run(can_rig, in_process):
    rig = can_rig(str(HIL), speed=0.1)
    first = rig.expect(0x081, within_s=300.0)         # AV1's first command reaches the bus
    assert first.dlc == 6
    s = rig.wait()
    assert s["constraints"]["violations"] == 0, rig.log("rig")
    assert s["formation"]["final_error_m"] < 0.5
    for v, ref in zip(s["vehicles"], in_process["vehicles"]):
        # wall-clock scheduling: an ECU reads its sensors when the OS runs it, a command
        # reaches the plant a step or more later than in the lock-step run
        assert abs(v["control_updates"] - ref["control_updates"]) <= 0.5 * ref["control_updates"] + 20, \
            (v["name"], v["control_updates"], ref["control_updates"])
    for n in range(1, 5):
        rep = rig.report(n)
        assert rep["ended"] == "rig clock said the run is over"
        assert rep["events"] == s["vehicles"][n - 1]["control_updates"]


def readme_example(after: str) -> str:
    """The first indented code block after the README paragraph that starts with `after`,
    dedented, on its own line numbers in README.md (a failure points at the README)."""
    text = README.read_text(encoding="utf-8")
    start = text.index(after)
    block = re.search(r"\n\n((?:    .*\n|\n)+)", text[start:])
    first_line = text.count("\n", 0, start + block.start(1)) + 1
    return "\n" * (first_line - 1) + "\n".join(line[4:] for line in block.group(1).splitlines())


def test_killing_one_ecu_is_noticed_and_survived(can_rig, tmp_path, monkeypatch):
    """The README's can_rig example as written, on the scenario file it names (hil.toml's
    content as my_scenario.toml in the working directory): ECU_3 killed at 2 s and no
    constraint violated. Then what the neighbours and the rig said about it."""
    code = readme_example("For your own HIL-style tests")
    assert 'can_rig("my_scenario.toml"' in code and "rig.wait_until(2.0)" in code and "rig.kill(3)" in code
    (tmp_path / "my_scenario.toml").write_text(HIL.read_text())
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
