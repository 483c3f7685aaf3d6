"""The HIL-style split in one process: rig and ECUs as threads on python-can's virtual
bus (wall-clock timestamps, like a real bus), so it runs where the kernel has no CAN.
The same code runs as separate processes on vcan in tests/test_vcan.py."""

import io
import threading
import uuid
from pathlib import Path

import pytest

from fmu_setm import api

HIL = str(Path(__file__).parent / "data" / "hil.toml")


def split_run(tmp_path, fmu_dir, kill=None, duration_s=None, drop=()):
    import dataclasses
    from fmu_setm.scenario import load_scenario
    sc = load_scenario(HIL)
    if duration_s:
        sc = dataclasses.replace(sc, duration_s=duration_s)
    tag = uuid.uuid4().hex[:6]
    bus, sensors = f"virtual:fm-{tag}", f"virtual:sens-{tag}"
    logs = {v: io.StringIO() for v in range(1, 5)}
    results = {}
    dies = dict([kill]) if kill else {}

    def ecu(v):
        stop = (lambda t, at=dies[v]: t is not None and t >= at) if v in dies else None
        results[v] = api.ecu(sc, v, bus=bus, sensor_bus=sensors, log=logs[v], stop=stop)

    threads = [threading.Thread(target=ecu, args=(v,), daemon=True) for v in range(1, 5)]
    for t in threads:
        t.start()
    rig_log = io.StringIO()
    s = api.rig(sc, tmp_path, bus=bus, sensor_bus=sensors, speed=0.5, fmu_dir=fmu_dir, log=rig_log,
                command_timeout_s=1.0, drop=drop)
    for t in threads:
        t.join(60)
    return s, results, {k: v.getvalue() for k, v in logs.items()}, rig_log.getvalue()


def test_split_run_holds_the_formation_and_counts_agree(tmp_path, fmu_dir):
    # in-process the formation settles at 2.43 s; wall-clock scheduling of the threads
    # moves events, so the run leaves a margin past it (a 2.5 s cut once ended at 0.76 m)
    s, results, logs, rig_log = split_run(tmp_path, fmu_dir, duration_s=3.5)
    assert "every ECU is up" in rig_log
    assert s["constraints"]["violations"] == 0
    for v in range(1, 5):
        assert results[v]["ended"] == "rig clock said the run is over", logs[v]
        # every event is one actuator frame the rig saw on the bus
        assert results[v]["events"] == s["vehicles"][v - 1]["control_updates"]
        assert results[v]["silences"] == []
    assert s["formation"]["settling_time_s"] < 3.0
    assert s["formation"]["final_error_m"] < 0.5


def test_a_dead_ecu_is_reported_by_its_neighbours_and_the_rig(tmp_path, fmu_dir):
    # ECU 3 dies midway, 2 s into the 4 s run, once the formation has settled
    s, results, logs, rig_log = split_run(tmp_path, fmu_dir, kill=(3, 2.0))
    assert results[3]["ended"] == "stopped from outside"
    for v in (2, 4):
        assert [x["neighbour"] for x in results[v]["silences"]] == [3], logs[v]
        assert "no state frame from vehicle 3" in logs[v]
    assert results[1]["silences"] == []           # not a neighbour of AV3 on the ring
    assert "ECU_3" in rig_log and "safe state" in rig_log
    assert s["constraints"]["violations"] == 0


def test_commands_lost_at_the_gateway_are_counted_and_survived(tmp_path, fmu_dir):
    # AV2's commands never reach its actuator between 1.0 and 1.6 s: the old one stays
    # held (shorter than the command timeout, so no safe state), the E2E counter sees
    # the gap when the next command arrives
    s, results, logs, rig_log = split_run(tmp_path, fmu_dir, duration_s=2.5, drop=[(0x082, 1.0, 1.6)])
    gw = s["bus"]["gateway"]
    assert gw["dropped_on_request"] > 0
    assert gw["lost"] + gw["drops_counter"] > 0
    assert "lost at the gateway on request" in rig_log
    assert "safe state" not in rig_log
    assert s["constraints"]["violations"] == 0


def test_rig_drop_option_is_parsed_and_checked():
    from fmu_setm.cli.rig import parse_drop
    from fmu_setm.errors import SetmError
    assert parse_drop("0x082:1.0:1.5") == (0x82, 1.0, 1.5)
    for bad in ("0x082:1.5", "zz:1:2", "0x082:2.0:1.0"):
        with pytest.raises(SetmError, match="--drop"):
            parse_drop(bad)
