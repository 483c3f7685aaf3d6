"""One vehicle's ECU as its own process in a split run (the rig is sim.rig).

It is a slave of the rig's steps rather than a loop of its own: it wakes on its sensor
frames, learns the time from the clock frame before them (nodes.sensors.SensorReader),
and runs the same Ecu as every other runtime (Ecu.from_scenario) on the formation bus.
"""

from __future__ import annotations

import sys
import time

from can_bus.codec import FrameCodec
from can_bus.dbc import state_frame_id

from ..errors import InputError
from ..nodes.ecu import Ecu
from ..nodes.sensors import SensorReader, sensor_filters
from ..scenario import initial_position, initial_velocity, neighbours_of
from .buses import open_node


def _say(log, text: str) -> None:
    print(text, file=log, flush=True)


def run_ecu(sc, vehicle: int, *, bus: dict, sensor_bus: dict, idle_timeout_s: float = 10.0,
            log=sys.stderr, stop=None) -> dict:
    """One vehicle's controller until the rig's clock says the run is over (or the rig
    falls silent for idle_timeout_s, or stop(t_s), asked at every frame with the latest
    simulation time or None before the clock runs, says so), then returns its counts."""
    n_veh = len(sc.vehicles)
    if not 1 <= vehicle <= n_veh:
        raise InputError("vehicle", f"scenario {sc.name} has vehicles 1..{n_veh} (got {vehicle})")
    i = vehicle - 1
    codec = FrameCodec()
    # kernel-side filters: an ECU reads only its neighbours' states, its own sensors and
    # the clock, so a busy bus cannot overflow its socket with frames it would discard
    neighbour_states = [{"can_id": state_frame_id(j + 1), "can_mask": 0x7FF, "extended": False}
                        for j in neighbours_of(sc, i)]
    formation = open_node(bus, f"ECU_{vehicle}", can_filters=neighbour_states)
    try:
        sensors = open_node(sensor_bus, f"ECU_{vehicle}-sensors", "sensor_bus", can_filters=sensor_filters(vehicle))
    except BaseException:
        formation.shutdown()
        raise
    try:
        ecu = Ecu.from_scenario(sc, vehicle, formation, codec=codec, bus_time_is_simulation=False)
        x0, y0 = initial_position(sc, i)
        vx0, vy0 = initial_velocity(sc, i)
        reader = SensorReader(vehicle, codec, x0)
        t = None
        reported = 0
        ended = "rig clock said the run is over"
        _say(log, f"ECU_{vehicle}: up, neighbours {ecu.neighbour_ids}")
        # the start-up exchange: announce the initial state (the rig starts the clock when
        # every ECU has), again every second until the clock runs
        hello_at, waited = 0.0, 0.0
        while True:
            if t is None and time.monotonic() >= hello_at:
                ecu.announce(0.0, x0, y0, vx0, vy0)
                hello_at = time.monotonic() + 1.0
            msg = sensors.recv(0.5 if t is None else idle_timeout_s)
            if msg is None:
                waited += 0.5 if t is None else idle_timeout_s
                if waited >= idle_timeout_s and (t is not None or waited >= 10 * idle_timeout_s):
                    ended = f"rig silent for {waited:g} s"
                    break
                continue
            waited = 0.0
            if stop is not None and stop(t):
                ended = "stopped from outside"
                break
            event = reader.on_frame(msg)
            if event is None:
                continue
            what, value = event
            if what == "stop":
                break
            if what == "clock":
                t = value * sc.step_s
                continue
            if t is None:
                continue  # sensors before any clock: wait for the next step
            ecu.receive(t, value.x_m)
            ecu.step(t, value.x_m, value.y_m, value.vx_mps, value.vy_mps)
            for when, j in ecu.stats.silences[reported:]:
                _say(log, f"ECU_{vehicle}: t={when:.3f} s: no state frame from vehicle {j} for "
                          f"{sc.bus.state_timeout_s:g} s; dropping it from the formation error")
            reported = len(ecu.stats.silences)
        result = {"vehicle": vehicle, "events": ecu.stats.events, "frames_sent": ecu.stats.frames_sent,
                  "silences": [{"t_s": a, "neighbour": b} for a, b in ecu.stats.silences],
                  "neighbour_frames": ecu.rx.stats(), "sensor_frames": reader.rx.stats(), "ended": ended}
        _say(log, f"ECU_{vehicle}: stopped ({ended}); {ecu.stats.events} events")
        return result
    finally:
        formation.shutdown()
        sensors.shutdown()
