"""The HIL-style split in one process: rig and ECUs as threads on python-can's virtual
bus (wall-clock timestamps, like a real bus), so it runs where the kernel has no CAN.
The same code runs as separate processes on vcan in tests/test_vcan.py.

The threads share the wall clock and the GIL, so when a frame reaches the rig is not
reproducible: which simulation step reads it, how many commands fall into a drop window,
whether an ECU's last frames arrive before the rig's last read. The tests assert what
holds for every such schedule: counts taken on the bus itself (a tap opened before any
node), the rig's log as a prefix of what was sent, the gateway's arithmetic for however
many frames it dropped."""

import collections
import dataclasses
import io
import threading
import uuid
from pathlib import Path

import can
import numpy as np
import pytest

from fmu_setm.can_bus.codec import COUNTER_MODULO, FrameCodec
from fmu_setm.can_bus.dbc import actuator_frame_id, state_frame_id
from fmu_setm.can_bus.e2e import E2EReceiver
from fmu_setm import api
from fmu_setm.nodes.gateway import Gateway

HIL = str(Path(__file__).parent / "data" / "hil.toml")
VEHICLES = range(1, 5)
NOT_ACCEPTED = ("drops_crc", "drops_counter", "lost", "unknown", "superseded")


@dataclasses.dataclass
class Split:
    summary: dict
    result: object                 # the rig's RunResult (frames as the rig read them)
    ecus: dict                     # vehicle -> what api.ecu returned
    logs: dict                     # vehicle -> the ECU's log
    rig_log: str
    on_bus: dict                   # frame id -> [data, ...] of every frame sent, in order


def split_run(tmp_path, fmu_dir, monkeypatch, kill=None, duration_s=None, drop=(), scenario=HIL) -> Split:
    from fmu_setm.scenario import load_scenario
    from fmu_setm.sim import rig as rig_module
    sc = load_scenario(scenario)
    if duration_s:
        sc = dataclasses.replace(sc, duration_s=duration_s)
    tag = uuid.uuid4().hex[:6]
    bus, sensors = f"virtual:fm-{tag}", f"virtual:sens-{tag}"
    # the bus's own record: a virtual bus hands every frame to every other node on the
    # channel, and this one is read only after every node has stopped
    tap = can.Bus(interface="virtual", channel=f"fm-{tag}")
    run_rig, kept = rig_module.run_rig, {}

    def keep_result(*args, **kwargs):
        kept["result"] = run_rig(*args, **kwargs)
        return kept["result"]

    monkeypatch.setattr(rig_module, "run_rig", keep_result)
    logs = {v: io.StringIO() for v in VEHICLES}
    results = {}
    dies = dict([kill]) if kill else {}

    def ecu(v):
        stop = (lambda t, at=dies[v]: t is not None and t >= at) if v in dies else None
        results[v] = api.ecu(sc, v, bus=bus, sensor_bus=sensors, log=logs[v], stop=stop)

    threads = [threading.Thread(target=ecu, args=(v,), daemon=True) for v in VEHICLES]
    try:
        for t in threads:
            t.start()
        rig_log = io.StringIO()
        s = api.rig(sc, tmp_path, bus=bus, sensor_bus=sensors, speed=0.5, fmu_dir=fmu_dir, log=rig_log,
                    command_timeout_s=1.0, drop=drop)
        for t in threads:
            t.join(60)
        assert not any(t.is_alive() for t in threads), "an ECU thread did not end"
        on_bus = collections.defaultdict(list)
        while (msg := tap.recv(0.0)) is not None:
            on_bus[msg.arbitration_id].append(bytes(msg.data))
    finally:
        tap.shutdown()
    return Split(s, kept["result"], results, {k: v.getvalue() for k, v in logs.items()},
                 rig_log.getvalue(), dict(on_bus))


def rig_read(result, frame_id, lo_s=-np.inf, hi_s=np.inf):
    """The data of every frame of frame_id the rig read at simulation times in [lo, hi]."""
    return [d for t, fid, d in result.frames if fid == frame_id and lo_s <= t <= hi_s]


def assert_rig_read_what_was_sent(run: Split):
    """Every command the rig read is one an ECU sent, in the order sent, none missing
    but those sent after the rig's last read (an ECU thread may finish its last steps
    after it)."""
    for v in VEHICLES:
        sent = run.on_bus.get(actuator_frame_id(v), [])
        read = rig_read(run.result, actuator_frame_id(v))
        assert read == sent[:len(read)], f"AV{v}: the rig read commands that were not sent, or out of order"
        assert len(read) > 0
        assert run.summary["vehicles"][v - 1]["control_updates"] == len(read)


def test_split_run_holds_the_formation_and_counts_agree(tmp_path, fmu_dir, monkeypatch):
    # in-process the formation settles at 2.43 s; wall-clock scheduling of the threads
    # moves events, so the run leaves a margin past it (a 2.5 s cut once ended at 0.76 m)
    run = split_run(tmp_path, fmu_dir, monkeypatch, duration_s=3.5)
    s = run.summary
    assert "every ECU is up" in run.rig_log
    assert s["constraints"]["violations"] == 0
    for v in VEHICLES:
        r = run.ecus[v]
        assert r["ended"] == "rig clock said the run is over", run.logs[v]
        # every event is one actuator frame and one state frame on the bus; every other
        # frame it sent is a state frame of the start-up exchange
        assert r["events"] == len(run.on_bus[actuator_frame_id(v)])
        assert r["frames_sent"] == len(run.on_bus[actuator_frame_id(v)]) + len(run.on_bus[state_frame_id(v)])
        assert r["events"] < len(run.on_bus[state_frame_id(v)])
        assert r["silences"] == []
    assert_rig_read_what_was_sent(run)
    # nothing lost or refused between the ECUs and the actuators
    gw = s["bus"]["gateway"]
    assert {k: gw[k] for k in NOT_ACCEPTED} == dict.fromkeys(NOT_ACCEPTED, 0)
    # the gateway took every command the rig read during the run; at the last step the
    # rig reads once more for the log only
    t_end = run.result.t_s[-1]
    read = [rig_read(run.result, actuator_frame_id(v)) for v in VEHICLES]
    read_before_end = [rig_read(run.result, actuator_frame_id(v), hi_s=t_end - s["step_s"] / 2) for v in VEHICLES]
    assert sum(map(len, read_before_end)) <= gw["accepted"] <= sum(map(len, read))
    assert s["formation"]["settling_time_s"] < 3.0
    assert s["formation"]["final_error_m"] < 0.5


def test_the_default_method_runs_split_as_in_process(tmp_path, fmu_dir, monkeypatch):
    """The default scenario (the dynamic rule, states on drift, the safety filter at the
    actuator) in the split rig and four ECU threads: the same bounds kept, the formation
    formed, every frame an ECU sent either its command of an event or a state frame, and
    fewer state frames than commands (the drift rule acts in the ECU processes)."""
    from fmu_setm.scenario import load_scenario
    sc = load_scenario("paper")
    assert (sc.trigger.mode, sc.trigger.states, sc.constraints.at_actuator) == ("dynamic", "on-drift", True)
    run = split_run(tmp_path, fmu_dir, monkeypatch, duration_s=3.5, scenario="paper")
    s = run.summary
    assert s["constraints"]["violations"] == 0
    assert s["formation"]["settling_time_s"] < 3.0
    for v in VEHICLES:
        r = run.ecus[v]
        commands, states = len(run.on_bus[actuator_frame_id(v)]), len(run.on_bus[state_frame_id(v)])
        assert r["events"] == commands and r["frames_sent"] == commands + states
        # the paper's rule sends a state with every command (and the start-up one): on
        # drift, events go without one (measured: 16 to 20 states, 22 to 27 commands)
        assert 0 < states < commands, (v, states, commands)
    assert_rig_read_what_was_sent(run)


def test_a_dead_ecu_is_reported_by_its_neighbours_and_the_rig(tmp_path, fmu_dir, monkeypatch):
    # ECU 3 dies midway, 2 s into the 4 s run, once the formation has settled
    run = split_run(tmp_path, fmu_dir, monkeypatch, kill=(3, 2.0))
    results, logs, rig_log = run.ecus, run.logs, run.rig_log
    assert results[3]["ended"] == "stopped from outside"
    for v in (1, 2, 4):
        assert results[v]["ended"] == "rig clock said the run is over", logs[v]
    for v in (2, 4):
        assert [x["neighbour"] for x in results[v]["silences"]] == [3], logs[v]
        assert "no state frame from vehicle 3" in logs[v]
    assert results[1]["silences"] == []           # not a neighbour of AV3 on the ring
    for v in VEHICLES:
        assert results[v]["events"] == len(run.on_bus[actuator_frame_id(v)])
    assert_rig_read_what_was_sent(run)
    safe = [line for line in rig_log.splitlines() if "safe state" in line]
    assert len(safe) == 1 and "no command from ECU_3" in safe[0] and "AV3 actuator" in safe[0], rig_log
    assert "are back" not in rig_log
    assert run.summary["constraints"]["violations"] == 0


def what_the_counter_sees(dropped: int, max_delta: int = E2EReceiver().max_delta) -> tuple[int, int]:
    """(lost, drops_counter) of an E2E receiver after `dropped` consecutive frames of a
    stream went missing, once the next frame arrives: the 4-bit counter jumps by
    dropped + 1 modulo 16, so a multiple of 16 is not seen at all."""
    jump = (dropped + 1) % COUNTER_MODULO
    if jump == 1:
        return 0, 0
    if 2 <= jump <= max_delta:
        return jump - 1, 0
    return 0, 1


@pytest.mark.parametrize("dropped", range(0, 3 * COUNTER_MODULO + 2))
def test_the_gateway_counts_what_a_drop_window_leaves_visible(dropped):
    """For every number of commands a drop window catches (the split run cannot choose
    it: thread scheduling decides which step reads each frame)."""
    codec, fid = FrameCodec(), actuator_frame_id(2)
    applied = []
    dt, lo = 0.001, 1.0
    hi = lo + (dropped - 0.5) * dt if dropped else lo - dt
    gw = Gateway(4, lambda i, fx, fy: applied.append((i, fx)), codec=codec, drop=[(fid, lo, hi)],
                 command_timeout_s=None)
    frames = [(k * dt, codec.encode_actuator(2, 100.0 + k, 0.0, k % COUNTER_MODULO))
              for k in range(896, 1000 + dropped + 50)]   # from counter 0: a stream the gateway heard start
    for t, data in frames:
        gw.on_frame(can.Message(arbitration_id=fid, data=data, is_extended_id=False), t)
    stats = gw.stats()
    lost, refused = what_the_counter_sees(dropped)
    assert stats["dropped_on_request"] == dropped
    assert (stats["lost"], stats["drops_counter"]) == (lost, refused)
    assert stats["accepted"] == len(frames) - dropped - refused == len(applied)
    assert all(not (lo <= t <= hi) for t, _ in gw.applied)
    assert [i for i, _ in applied] == [1] * len(applied)


def test_commands_lost_at_the_gateway_are_counted_and_survived(tmp_path, fmu_dir, monkeypatch):
    # AV2's commands never reach its actuator between 1.0 and 1.6 s: the old one stays
    # held (shorter than the command timeout, so no safe state); the E2E counter sees
    # the gap when the next command arrives, unless a multiple of 16 went missing
    lo, hi = 1.0, 1.6
    fid = actuator_frame_id(2)
    run = split_run(tmp_path, fmu_dir, monkeypatch, duration_s=2.5, drop=[(fid, lo, hi)])
    s, r = run.summary, run.result
    gw = s["bus"]["gateway"]
    dropped = gw["dropped_on_request"]
    assert dropped > 0
    # what was dropped: exactly the commands the rig read in the window
    assert dropped == len(rig_read(r, fid, lo, hi))
    # and none of it reached the actuator; every command after the window did (but one
    # refused for the counter gap); a calm ECU may send none before the run ends
    in_window = (r.t_s >= lo) & (r.t_s <= hi)
    assert r.applied[in_window, 1].sum() == 0
    lost, refused = what_the_counter_sees(dropped)
    after = len(rig_read(r, fid, hi + 1e-9, r.t_s[-1] - 1e-9))
    assert r.applied[(r.t_s > hi) & (r.t_s < r.t_s[-1]), 1].sum() >= after - refused
    # the other vehicles' commands were not touched (dropped counts AV2's alone, above):
    # what they sent in the window was applied (two in one rig step count as one step)
    for v in (1, 3, 4):
        read = len(rig_read(r, actuator_frame_id(v), lo, hi))
        assert min(read, 1) <= r.applied[in_window, v - 1].sum() <= read
    # the E2E counter saw as much of the gap as 4 bits can show, and nothing else was lost
    assert (gw["lost"], gw["drops_counter"]) == (lost, refused), (dropped, gw)
    assert gw["drops_crc"] == gw["unknown"] == gw["superseded"] == 0
    assert_rig_read_what_was_sent(run)
    assert f"{dropped} lost at the gateway on request" in run.rig_log
    assert "safe state" not in run.rig_log
    assert s["constraints"]["violations"] == 0


def test_rig_drop_option_is_parsed_and_checked():
    from fmu_setm.cli.rig import parse_drop
    from fmu_setm.errors import SetmError
    assert parse_drop("0x082:1.0:1.5") == (0x82, 1.0, 1.5)
    for bad in ("0x082:1.5", "zz:1:2", "0x082:2.0:1.0"):
        with pytest.raises(SetmError, match="--drop"):
            parse_drop(bad)
