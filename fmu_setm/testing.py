"""pytest fixtures for HIL-style tests against a CAN bus (send frames through rig.bus,
lose frames at the rig's gateway with drop=[(frame_id, from_s, to_s)], assert on the
frames that come back and their deadlines with rig.expect) (a pytest plugin: installed
with the package, so loaded in every pytest run of an environment that has it).

    def test_commands_keep_coming(can_rig):
        rig = can_rig("my_scenario.toml", speed=0.1)
        msg = rig.expect(0x081, within_s=2.0)       # AV1's first actuator command
        rig.kill(3)                                 # ECU_3 dies
        summary = rig.wait()
        assert summary["constraints"]["violations"] == 0

The rig and every ECU run as their own processes (`fmu-setm rig`, `fmu-setm ecu`) on the
given buses; the test gets a bus of its own on the formation channel (`rig.bus`) to send
frames into the run or watch what comes back.

In a pytest run that never asks for `can_rig` the plugin does nothing but register the
fixture and its marker `vcan`: no options, no output, no hooks beyond pytest_configure,
and nothing heavy imported (python-can, cantools and the package's runtime load when a
test first uses the fixture).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

VCAN_MARKER = "vcan: needs SocketCAN channels vcan0 and vcan1 (a kernel with vcan; CI boots one)"


def pytest_configure(config):
    """Register the marker of the tests that use can_rig (once: a project may declare it
    in its own configuration as well)."""
    if not any(line.split(":")[0].strip() == "vcan" for line in config.getini("markers")):
        config.addinivalue_line("markers", VCAN_MARKER)


def socketcan_available(*channels: str) -> str | None:
    """None when every channel opens as a SocketCAN bus, else the reason it does not."""
    import can
    for ch in channels:
        try:
            bus = can.Bus(interface="socketcan", channel=ch)
        except Exception as exc:  # no AF_CAN, no such device, ...
            return (f"needs SocketCAN channel {ch} ({exc}); create it with: modprobe vcan && "
                    f"ip link add dev {ch} type vcan && ip link set up {ch}")
        bus.shutdown()
    return None


class Rig:
    def __init__(self, scenario: str, out: Path, bus: str, sensor_bus: str, speed: float,
                 vehicles: int, drop=(), env=None):
        # loaded here, not with the plugin: a test run that never uses can_rig loads none
        from fmu_setm.can_bus.bus import open_bus, parse_bus_spec
        from fmu_setm.can_bus.dbc import CLOCK_FRAME_ID

        self.out = out
        self.logs = {}
        cmd = [sys.executable, "-m", "fmu_setm"]
        self.ecus: dict[int, subprocess.Popen] = {}
        for v in range(1, vehicles + 1):
            self.logs[v] = open(out / f"ecu{v}.log", "w")
            self.ecus[v] = subprocess.Popen(cmd + ["ecu", scenario, "--vehicle", str(v), "--bus", bus,
                                                   "--sensor-bus", sensor_bus,
                                                   "--report", str(out / f"ecu{v}.json")],
                                            stdout=self.logs[v], stderr=subprocess.STDOUT, env=env)
        self.logs["rig"] = open(out / "rig.log", "w")
        self.rig = subprocess.Popen(cmd + ["rig", scenario, "--bus", bus, "--sensor-bus", sensor_bus,
                                           "--realtime", str(speed), "--out", str(out / "rig")]
                                    + [a for fid, lo, hi in drop for a in ("--drop", f"0x{fid:03X}:{lo}:{hi}")],
                                    stdout=self.logs["rig"], stderr=subprocess.STDOUT, env=env)
        interface, channel = parse_bus_spec(bus)
        self.bus = open_bus(interface, channel)
        s_interface, s_channel = parse_bus_spec(sensor_bus)
        self._clock = open_bus(s_interface, s_channel, can_filters=[
            {"can_id": CLOCK_FRAME_ID, "can_mask": 0x7FF, "extended": False}])
        from fmu_setm.scenario import load_scenario
        self.step_s = load_scenario(scenario).step_s

    def expect(self, frame_id: int, within_s: float):
        """The next frame with frame_id seen within within_s of wall time, else fail."""
        deadline = time.monotonic() + within_s
        while (left := deadline - time.monotonic()) > 0:
            msg = self.bus.recv(left)
            if msg is not None and msg.arbitration_id == frame_id:
                return msg
        pytest.fail(f"no frame 0x{frame_id:03X} within {within_s} s")

    def wait_until(self, t_s: float, within_s: float = 600.0) -> None:
        """Block until the rig's clock has passed simulation time t_s."""
        from fmu_setm.can_bus.codec import FrameCodec

        codec = FrameCodec()
        deadline = time.monotonic() + within_s
        while (left := deadline - time.monotonic()) > 0:
            msg = self._clock.recv(min(left, 1.0))
            if msg is None:
                continue
            dec = codec.decode(msg.arbitration_id, bytes(msg.data))
            if dec is not None and dec.crc_ok and dec.values["step"] * self.step_s >= t_s:
                return
        pytest.fail(f"the rig's clock did not reach {t_s} s within {within_s} s")

    def kill(self, vehicle: int) -> None:
        self.ecus[vehicle].send_signal(signal.SIGKILL)
        self.ecus[vehicle].wait(10)

    def wait(self, timeout_s: float = 600.0) -> dict:
        """Wait for the rig and the ECUs; the rig's summary."""
        self.rig.wait(timeout_s)
        for p in self.ecus.values():
            p.wait(60)
        return json.loads((self.out / "rig" / "summary.json").read_text())

    def log(self, who) -> str:
        self.logs[who].flush()
        return (self.out / (f"ecu{who}.log" if who != "rig" else "rig.log")).read_text()

    def report(self, vehicle: int) -> dict:
        return json.loads((self.out / f"ecu{vehicle}.json").read_text())

    def stop(self) -> None:
        for p in [self.rig, *self.ecus.values()]:
            if p.poll() is None:
                p.kill()
                p.wait(10)
        self.bus.shutdown()
        self._clock.shutdown()
        for f in self.logs.values():
            f.close()


@pytest.fixture
def can_rig(tmp_path):
    """Start a split run: can_rig(scenario, bus=..., sensor_bus=..., speed=..., vehicles=N)."""
    rigs = []

    def start(scenario: str, *, bus: str = "socketcan:vcan0", sensor_bus: str = "socketcan:vcan1",
              speed: float = 0.1, vehicles: int | None = None, drop=()) -> Rig:
        """drop: (frame_id, from_s, to_s) windows in which the rig's gateway loses that
        frame (simulation time)."""
        # a SocketCAN bus that cannot exist here (no CAN in the kernel, no such channel):
        # the test is skipped, saying why and how to make the bus, as the vcan marker's are
        from fmu_setm.can_bus.bus import parse_bus_spec
        try:
            specs = [parse_bus_spec(spec) for spec in (bus, sensor_bus)]
        except ValueError:
            specs = []   # a bad bus: the rig and ECU processes say what is wrong with it
        channels = [channel for interface, channel in specs if interface == "socketcan" and channel]
        if channels:
            why = socketcan_available(*channels)
            if why is not None:
                pytest.skip(why)
        from fmu_setm.scenario import load_scenario
        n = vehicles or len(load_scenario(scenario).vehicles)
        rig = Rig(str(scenario), tmp_path, bus, sensor_bus, speed, n, drop=drop)
        rigs.append(rig)
        return rig

    yield start
    for r in rigs:
        r.stop()
