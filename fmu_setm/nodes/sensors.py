"""The sensors: what each vehicle's ECU measures of its own plant, and of its formation
neighbours (a radar or lidar sees them; in simulation it reads their true plant outputs),
which the ECU's degraded mode and the actuator's safe state use (nodes.ecu,
nodes.gateway).

In-process and in the FMUs, a sample is read straight from the plant's outputs
(models.plant.OUTPUT_NAMES; the neighbours through RowsSensing). In a split run the rig
puts them on its own sensor bus each step (a RigClock frame, then every vehicle's
PlantPosition and PlantVelocity), and each ECU process turns its own frames back into a
sample and its neighbours' into SensorReader.sensed (SensorReader).
"""

from __future__ import annotations

from dataclasses import dataclass

from fmu_setm.can_bus.bus import make_message
from fmu_setm.can_bus.codec import CLOCK, POSITION, FrameCodec, unwrap_x
from fmu_setm.can_bus.dbc import CLOCK_FRAME_ID, SENSOR_POSX_RANGE_M, position_frame_id, velocity_frame_id
from fmu_setm.can_bus.e2e import E2EReceiver, TxCounter
from fmu_setm.models.plant import OUTPUT_NAMES

# what an ECU measures of its own plant: (plant output, what the sensor is)
SENSORS = (("x_m", "longitudinal position sensor"), ("y_m", "lateral position sensor"),
           ("vx_mps", "longitudinal speed sensor"), ("vy_mps", "lateral speed sensor"))
SENSOR_NAMES = tuple(name for name, _ in SENSORS)
# where each quantity sits in a row of plant outputs
X, Y, VX, VY = (OUTPUT_NAMES.index(n) for n in SENSOR_NAMES)
AX, AY, FX, FY = (OUTPUT_NAMES.index(n) for n in ("ax_mps2", "ay_mps2", "force_x_n", "force_y_n"))


@dataclass(frozen=True, slots=True)
class Sample:
    """One sensor sample: position [m] and velocity [m/s]."""
    x_m: float
    y_m: float
    vx_mps: float
    vy_mps: float


def sample(outputs) -> Sample:
    """The sample in a row of plant outputs."""
    return Sample(outputs[X], outputs[Y], outputs[VX], outputs[VY])


class RowsSensing:
    """What own sensors measure of the other vehicles, from one step's rows of plant
    outputs (0-based, OUTPUT_NAMES order): get(j) is vehicle j's (1-based) (x_m, y_m,
    vx_mps, vy_mps). The in-process run makes one per step and every ECU reads only its
    neighbours from it, and only when it needs them (nodes.ecu, degraded mode)."""

    __slots__ = ("rows",)

    def __init__(self, rows):
        self.rows = rows

    def get(self, j: int, default=None):
        if not 1 <= j <= len(self.rows):
            return default
        o = self.rows[j - 1]
        return (o[X], o[Y], o[VX], o[VY])


def sensor_filters(vehicle: int, neighbours=()) -> list[dict]:
    """python-can filters for what vehicle's ECU reads on the sensor bus: the clock, its
    own sensors and those of its neighbours (1-based; its radar/lidar of them)
    (kernel-side on SocketCAN, so a busy bus cannot fill the socket)."""
    ids = [CLOCK_FRAME_ID, position_frame_id(vehicle), velocity_frame_id(vehicle)]
    for j in neighbours:
        ids += [position_frame_id(j), velocity_frame_id(j)]
    return [{"can_id": fid, "can_mask": 0x7FF, "extended": False} for fid in ids]


class SensorPublisher:
    """The rig's side: every step a clock frame, then each vehicle's sensor frames."""

    def __init__(self, bus, codec: FrameCodec):
        self.bus = bus
        self.codec = codec
        self.tx = TxCounter()

    def _send(self, frame_id: int, data: bytes, t_s: float) -> None:
        self.bus.send(make_message(frame_id, data, t_s))

    def publish(self, k: int, t_s: float, rows) -> None:
        c, tx = self.codec, self.tx
        self._send(CLOCK_FRAME_ID, c.encode_clock(k, True, tx.next(CLOCK_FRAME_ID)), t_s)
        for i, o in enumerate(rows):
            fid = position_frame_id(i + 1)
            self._send(fid, c.encode_position(i + 1, o[X], o[Y], tx.next(fid)), t_s)
            fid = velocity_frame_id(i + 1)
            self._send(fid, c.encode_velocity(i + 1, o[VX], o[VY], tx.next(fid)), t_s)

    def stop(self, n_steps: int, t_s: float) -> None:
        """The clock frame that tells every ECU the run is over."""
        self._send(CLOCK_FRAME_ID, self.codec.encode_clock(n_steps, False, self.tx.next(CLOCK_FRAME_ID)), t_s)


class SensorReader:
    """An ECU process's side: feed it the frames of the sensor bus; it says what they
    mean. on_frame returns ("clock", step) or ("stop", step) for clock frames, ("sample",
    Sample) when a step's position and velocity are both in, else None (a frame of
    another vehicle, a failed E2E check, a velocity without this step's position, a
    neighbour's frame).

    neighbours (1-based): the vehicles its radar/lidar watches; each one's latest
    complete position and velocity pair is in sensed[j] = (x_m, y_m, vx_mps, vy_mps)
    (x unwrapped next to this vehicle's own). The rig sends the vehicles in order, so at
    this vehicle's sample a neighbour numbered above it is one step old."""

    def __init__(self, vehicle: int, codec: FrameCodec, x0_m: float, neighbours=()):
        self.codec = codec
        self.rx = E2EReceiver(codec)
        self._own = (position_frame_id(vehicle), velocity_frame_id(vehicle))
        self._of = {CLOCK_FRAME_ID: 0, self._own[0]: vehicle, self._own[1]: vehicle}
        for j in neighbours:
            self._of[position_frame_id(j)] = j
            self._of[velocity_frame_id(j)] = j
        self._mine = tuple(self._of)   # the ids it reads
        self._vehicle = vehicle
        self._pos: dict[int, tuple[float, float]] = {}
        self._own_x_m = x0_m
        self.sensed: dict[int, tuple[float, float, float, float]] = {}

    def on_frame(self, msg):
        j = self._of.get(msg.arbitration_id)
        if j is None:
            return None
        dec = self.rx.receive(msg)
        if dec is None:
            return None
        v = dec.values
        if dec.kind == CLOCK:
            return ("clock" if v["running"] else "stop", int(v["step"]))
        if dec.kind == POSITION:
            self._pos[j] = (unwrap_x(v["x_wrapped_m"], self._own_x_m, SENSOR_POSX_RANGE_M), v["y_m"])
            return None
        pos = self._pos.pop(j, None)
        if pos is None:
            return None
        x, y = pos
        if j != self._vehicle:
            self.sensed[j] = (x, y, v["vx_mps"], v["vy_mps"])
            return None
        self._own_x_m = x
        return ("sample", Sample(x, y, v["vx_mps"], v["vy_mps"]))
