"""A hardware-in-the-loop-style split: the rig (plant FMUs, actuator gateway, sensors,
the simulation clock) and each vehicle's ECU as separate programs that share nothing but
CAN buses.

The rig is the time master. Every step it sends a RigClock frame and every vehicle's
PlantPosition and PlantVelocity frames on the sensor channel (its own channel, so the formation bus holds
only the event-triggered traffic), applies the actuator commands that have arrived on
the formation bus, logs every formation frame and steps the plants, paced to the wall
clock. An ECU wakes on its sensor frame, learns the time from the clock frame before it,
and runs the same Ecu as the in-process co-simulation. An actuator whose commands stop
for command_timeout_s is put in a safe state (zero force: the vehicle coasts), and the
rig says so; an ECU that stops hearing a neighbour reports it and drops that neighbour
from its formation error (the remaining graph carries the formation).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description

from can_bus.bus import make_message, open_bus
from can_bus.codec import CLOCK, POSITION, E2EReceiver, FrameCodec, TxCounter, unwrap_x
from can_bus.dbc import (CLOCK_FRAME_ID, SENSOR_POSX_RANGE_M, actuator_frame_id, position_frame_id,
                         state_frame_id, velocity_frame_id)
from can_bus.log import CandumpLogger

from .config import Scenario, initial_position, initial_velocity, neighbours_of, reference_profile
from .ecu import Ecu
from .errors import SetmError
from .master import (X, Y, VX, VY, PlantInstance, RunResult, build_laws, drain_monitor, ensure_fmu,
                     initial_estimates, plant_start_values, trigger_config, wall_clock_pacer)
from .trigger import Trigger


def _say(log, text: str) -> None:
    print(text, file=log, flush=True)


def run_rig(sc: Scenario, out_dir: Path, *, bus: dict, sensor_bus: dict, speed: float,
            fmu_dir: Path | None = None, command_timeout_s: float = 1.0, start_delay_s: float = 0.2,
            start_timeout_s: float = 300.0, drop=(), log=sys.stderr) -> RunResult:
    """Run the plants; return what the in-process master returns (z1/z2 are the ECUs'
    and unknown here: NaN). drop: (frame_id, from_s, to_s) windows in which the gateway
    loses that frame, as a faulty receiver would (the frame is still on the bus and in
    the log), to test what the ECUs and the plant do without it."""
    out_dir.mkdir(parents=True, exist_ok=True)
    fmu_path = ensure_fmu(fmu_dir or out_dir / "fmus")
    md = read_model_description(str(fmu_path))
    unzipdir = extract(str(fmu_path))
    codec, tx = FrameCodec(), TxCounter()
    n, dt, n_veh = sc.n_steps, sc.step_s, len(sc.vehicles)
    plants, buses = [], []
    try:
        plants = [PlantInstance(unzipdir, md, v.name, plant_start_values(sc, i)) for i, v in enumerate(sc.vehicles)]
        formation = open_bus(**bus)
        sensors = open_bus(**sensor_bus)
        buses += [formation, sensors]
        rx = E2EReceiver(codec)
        act_ids = {actuator_frame_id(i + 1): i for i in range(n_veh)}
        logger = CandumpLogger(out_dir / "bus.log")
        frames, plant_rows = [], []
        last_cmd_s = [0.0] * n_veh
        safe = [False] * n_veh
        dropped = 0
        events = np.zeros((n + 1, n_veh), dtype=np.int8)
        _say(log, f"rig: {n_veh} plants, {n} steps of {dt * 1000:g} ms at {speed:g} x real time; "
                  f"formation bus {bus['interface']}:{bus['channel']}, sensors on "
                  f"{sensor_bus['interface']}:{sensor_bus['channel']}")
        # the clock starts when every ECU has announced itself with a state frame (or
        # after start_timeout_s, and the rig says who is missing)
        heard: set[int] = set()
        state_ids = {state_frame_id(i + 1): i for i in range(n_veh)}
        deadline = time.monotonic() + start_timeout_s
        while len(heard) < n_veh and time.monotonic() < deadline:
            msg = formation.recv(0.2)
            if msg is None:
                continue
            logger.on_message_received(msg)
            frames.append((0.0, msg.arbitration_id, bytes(msg.data)))
            if msg.arbitration_id in state_ids:
                heard.add(state_ids[msg.arbitration_id])
        missing = [sc.vehicles[i].name for i in range(n_veh) if i not in heard]
        _say(log, "rig: every ECU is up, clock starts" if not missing else
                  f"rig: no ECU for {', '.join(missing)} after {start_timeout_s:g} s; starting without")
        time.sleep(start_delay_s)
        pace = wall_clock_pacer(speed)
        for k in range(n + 1):
            t = k * dt
            while (msg := formation.recv(0.0)) is not None:
                logger.on_message_received(msg)
                frames.append((t, msg.arbitration_id, bytes(msg.data)))
                i = act_ids.get(msg.arbitration_id)
                if i is None:
                    continue
                if any(fid == msg.arbitration_id and lo <= t <= hi for fid, lo, hi in drop):
                    dropped += 1
                    continue
                dec = rx.receive(msg)
                if dec is None:
                    continue
                plants[i].set_command(dec.values["force_x_n"], dec.values["force_y_n"])
                last_cmd_s[i] = t
                events[k, i] = 1
                if safe[i]:
                    safe[i] = False
                    _say(log, f"rig: t={t:.3f} s: commands of {sc.vehicles[i].name} are back")
            for i in range(n_veh):
                if not safe[i] and t - last_cmd_s[i] > command_timeout_s:
                    safe[i] = True
                    plants[i].set_command(0.0, 0.0)
                    _say(log, f"rig: t={t:.3f} s: no command from ECU_{i + 1} for {command_timeout_s:g} s; "
                              f"{sc.vehicles[i].name} actuator in safe state (zero force)")
            outs = [p.outputs() for p in plants]
            plant_rows.append(outs)
            sensors.send(make_message(CLOCK_FRAME_ID, codec.encode_clock(k, True, tx.next(CLOCK_FRAME_ID)), t))
            for i, o in enumerate(outs):
                fid = position_frame_id(i + 1)
                sensors.send(make_message(fid, codec.encode_position(i + 1, o[X], o[Y], tx.next(fid)), t))
                fid = velocity_frame_id(i + 1)
                sensors.send(make_message(fid, codec.encode_velocity(i + 1, o[VX], o[VY], tx.next(fid)), t))
            if k < n:
                pace(t)
                for p in plants:
                    p.step(t, dt)
        sensors.send(make_message(CLOCK_FRAME_ID, codec.encode_clock(n, False, tx.next(CLOCK_FRAME_ID)), n * dt))
        time.sleep(0.1)
        drain_monitor(formation, logger, frames, n * dt)
        logger.stop()
        plant_arr = np.array(plant_rows)
        nan = np.full((n + 1, n_veh, 2), np.nan)
        _say(log, f"rig: done, {logger.frames_written} frames on the formation bus"
                  + (f", {dropped} lost at the gateway on request" if drop else ""))
        gw = rx.stats() | {"dropped_on_request": dropped}
        return RunResult(scenario=sc, t_s=np.arange(n + 1) * dt, plant=plant_arr, z1=nan, z2=nan, v_star=nan,
                         events=events, frames=frames, bus_frames=logger.frames_written,
                         receiver_stats=[{} for _ in range(n_veh)], gateway_stats=gw, bus_config=bus,
                         log_path=out_dir / "bus.log", fmu_path=fmu_path)
    finally:
        for b in buses:
            b.shutdown()
        for p in plants:
            p.close()


def run_ecu(sc: Scenario, vehicle: int, *, bus: dict, sensor_bus: dict, idle_timeout_s: float = 10.0,
            log=sys.stderr, stop=None) -> dict:
    """One vehicle's controller until the rig's clock says the run is over (or the rig
    falls silent for idle_timeout_s, or stop(t_s), asked at every frame with the latest
    simulation time or None before the clock runs, says so), then returns its counts."""
    n_veh = len(sc.vehicles)
    if not 1 <= vehicle <= n_veh:
        raise SetmError("--vehicle", f"scenario {sc.name} has vehicles 1..{n_veh}")
    i = vehicle - 1
    codec = FrameCodec()
    law = build_laws(sc)[i]
    reference = reference_profile(sc)
    # kernel-side filters: an ECU reads only its neighbours' states, its own sensors and
    # the clock, so a busy bus cannot overflow its socket with frames it would discard
    neighbour_states = [{"can_id": state_frame_id(j + 1), "can_mask": 0x7FF, "extended": False}
                        for j in neighbours_of(sc, i)]
    formation = open_bus(**bus, can_filters=neighbour_states)
    sensors = open_bus(**sensor_bus, can_filters=[
        {"can_id": CLOCK_FRAME_ID, "can_mask": 0x7FF, "extended": False},
        {"can_id": position_frame_id(vehicle), "can_mask": 0x7FF, "extended": False},
        {"can_id": velocity_frame_id(vehicle), "can_mask": 0x7FF, "extended": False}])
    try:
        ecu = Ecu(vehicle, law, Trigger(trigger_config(sc)), formation, initial_estimates(sc, i), codec, reference,
                  sc.bus.state_timeout_s, sc.trigger.max_silence_s, bus_time_is_simulation=False)
        rx = E2EReceiver(codec)
        mine = (CLOCK_FRAME_ID, position_frame_id(vehicle), velocity_frame_id(vehicle))
        pos = None
        t = None
        own_x = initial_position(sc, i)[0]
        reported = 0
        ended = "rig clock said the run is over"
        _say(log, f"ECU_{vehicle}: up, neighbours {ecu.neighbour_ids}")
        # the start-up exchange: announce the initial state (the rig starts the clock when
        # every ECU has), again every second until the clock runs
        x0, y0 = initial_position(sc, i)
        vx0, vy0 = initial_velocity(sc, i)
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
            if msg.arbitration_id not in mine:
                continue
            dec = rx.receive(msg)
            if dec is None:
                continue
            if dec.kind == CLOCK:
                if not dec.values["running"]:
                    break
                t = dec.values["step"] * sc.step_s
                continue
            if t is None:
                continue  # sensors before any clock: wait for the next step
            if dec.kind == POSITION:
                pos = (unwrap_x(dec.values["x_wrapped_m"], own_x, SENSOR_POSX_RANGE_M), dec.values["y_m"])
                continue
            if pos is None:
                continue  # a velocity without this step's position (lost frame): skip the step
            own_x, own_y = pos
            pos = None
            ecu.receive(t, own_x)
            ecu.step(t, own_x, own_y, dec.values["vx_mps"], dec.values["vy_mps"])
            for when, j in ecu.stats.silences[reported:]:
                _say(log, f"ECU_{vehicle}: t={when:.3f} s: no state frame from vehicle {j} for "
                          f"{sc.bus.state_timeout_s:g} s; dropping it from the formation error")
                law.set_neighbour_weight(j - 1, 0.0)
            reported = len(ecu.stats.silences)
        result = {"vehicle": vehicle, "events": ecu.stats.events, "frames_sent": ecu.stats.frames_sent,
                  "silences": [{"t_s": a, "neighbour": b} for a, b in ecu.stats.silences],
                  "neighbour_frames": ecu.rx.stats(), "sensor_frames": rx.stats(), "ended": ended}
        _say(log, f"ECU_{vehicle}: stopped ({ended}); {ecu.stats.events} events")
        return result
    finally:
        formation.shutdown()
        sensors.shutdown()
