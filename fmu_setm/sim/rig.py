"""The rig of a hardware-in-the-loop-style split: plant FMUs, the actuator gateway, the
sensors and the simulation clock, sharing nothing with the ECUs but CAN buses.

The rig is the time master, on the one stepper (sim.stepper). Every step it applies the
actuator commands that have arrived on the formation bus (the gateway, with its safe
state after command_timeout_s), logs every formation frame (the monitor), then sends a
RigClock frame and every vehicle's sensor frames on the sensor channel (its own channel,
so the formation bus holds only the event-triggered traffic), paced to the wall clock.
Each ECU is its own process (sim.ecu_process).
"""

from __future__ import annotations

import sys
import time
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from can_bus.codec import FrameCodec
from can_bus.dbc import state_frame_id

from ..fmi.build import ensure_plant_fmu
from ..nodes.gateway import Gateway
from ..nodes.monitor import Monitor, dispatch
from ..nodes.sensors import SensorPublisher
from ..results.record import RunResult
from .buses import open_node
from .pacing import wall_clock_pacer
from .run import applied_steps, events_array
from .stepper import open_plants, outputs_array, run_steps


def _say(log, text: str) -> None:
    print(text, file=log, flush=True)


class RigStage:
    def __init__(self, formation, gateway: Gateway, monitor: Monitor, publisher: SensorPublisher):
        self.formation = formation
        self.gateway = gateway
        self.monitor = monitor
        self.publisher = publisher
        self._handlers = (monitor.on_frame, gateway.on_frame)

    def before(self, k: int, t_s: float) -> None:
        dispatch(self.formation, t_s, *self._handlers)
        self.gateway.check_timeouts(t_s)

    def after(self, k: int, t_s: float, rows) -> None:
        self.publisher.publish(k, t_s, rows)


def wait_for_ecus(formation, monitor: Monitor, n_vehicles: int, timeout_s: float) -> set[int]:
    """The start-up exchange: the clock starts when every ECU has announced itself with a
    state frame (or after timeout_s). Returns the 0-based vehicles heard."""
    heard: set[int] = set()
    state_ids = {state_frame_id(i + 1): i for i in range(n_vehicles)}
    deadline = time.monotonic() + timeout_s
    while len(heard) < n_vehicles and time.monotonic() < deadline:
        msg = formation.recv(0.2)
        if msg is None:
            continue
        monitor.on_frame(msg, 0.0)
        if msg.arbitration_id in state_ids:
            heard.add(state_ids[msg.arbitration_id])
    return heard


def run_rig(sc, out_dir: Path, *, bus: dict, sensor_bus: dict, speed: float,
            fmu_dir: Path | None = None, command_timeout_s: float = 1.0, start_delay_s: float = 0.2,
            start_timeout_s: float = 300.0, drop=(), log=sys.stderr) -> RunResult:
    """Run the plants; return what the in-process run returns (z1/z2 are the ECUs' and
    unknown here: NaN; which steps the ECUs fired at too: None). drop: (frame_id, from_s,
    to_s) windows in which the gateway loses that frame, to test what the ECUs and the
    plant do without it."""
    out_dir.mkdir(parents=True, exist_ok=True)
    fmu_path = ensure_plant_fmu(fmu_dir or out_dir / "fmus")
    n, dt, n_veh = sc.n_steps, sc.step_s, len(sc.vehicles)
    pace = wall_clock_pacer(speed)
    say = lambda text: _say(log, "rig: " + text)
    with ExitStack() as stack:
        plants = open_plants(stack, sc, fmu_path)
        codec = FrameCodec()
        formation = open_node(bus, "rig")
        stack.callback(formation.shutdown)
        sensors = open_node(sensor_bus, "rig-sensors", "sensor_bus")
        stack.callback(sensors.shutdown)
        monitor = Monitor(out_dir / "bus.log", bus_time_is_simulation=False)
        stack.callback(monitor.stop)
        gateway = Gateway(n_veh, lambda i, fx, fy: plants[i].set_command(fx, fy), codec=codec, drop=drop,
                          command_timeout_s=command_timeout_s, say=say, names=[v.name for v in sc.vehicles])
        publisher = SensorPublisher(sensors, codec)
        say(f"{n_veh} plants, {n} steps of {dt * 1000:g} ms at {speed:g} x real time; "
            f"formation bus {bus['interface']}:{bus['channel']}, sensors on "
            f"{sensor_bus['interface']}:{sensor_bus['channel']}")
        heard = wait_for_ecus(formation, monitor, n_veh, start_timeout_s)
        missing = [sc.vehicles[i].name for i in range(n_veh) if i not in heard]
        say("every ECU is up, clock starts" if not missing else
            f"no ECU for {', '.join(missing)} after {start_timeout_s:g} s; starting without")
        time.sleep(start_delay_s)
        pace = wall_clock_pacer(speed)
        rows = run_steps(plants, n, dt, (RigStage(formation, gateway, monitor, publisher),), pace=pace)
        publisher.stop(n, n * dt)
        time.sleep(0.1)
        dispatch(formation, n * dt, monitor.on_frame)
        frames_written = monitor.frames_written
        monitor.stop()
        nan = np.full((n + 1, n_veh, 2), np.nan)
        say(f"done, {frames_written} frames on the formation bus"
            + (f", {gateway.dropped_on_request} lost at the gateway on request" if drop else ""))
        return RunResult(scenario=sc, t_s=np.arange(n + 1) * dt, plant=outputs_array(rows, n_veh), z1=nan, z2=nan,
                         v_star=nan, fired=None, applied=events_array(applied_steps(gateway, dt), n, n_veh),
                         frames=monitor.frames, bus_frames=frames_written,
                         receiver_stats=[{} for _ in range(n_veh)], gateway_stats=gateway.stats(),
                         bus_config=bus, log_path=out_dir / "bus.log", fmu_path=fmu_path)
