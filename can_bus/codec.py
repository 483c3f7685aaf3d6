"""Frame encoding and decoding through the DBC, with end-to-end protection.

Receivers see exactly what a real bus would carry: values quantised to the signal
scales, clamped to the signal ranges, x wrapped modulo the PosX range.
"""

from __future__ import annotations

import functools
import math
import re
from dataclasses import dataclass, field

import cantools

from .crc import e2e_crc
from .dbc import (POSX_RANGE_M, POSX_SCALE_M, SENSOR_POS_SCALE_M, SENSOR_POSX_RANGE_M, build_database,
                  build_secoc_database)

ACTUATOR = "actuator"
STATE = "state"
POSITION = "position"
VELOCITY = "velocity"
CLOCK = "clock"
ALARM = "alarm"
COUNTER_MODULO = 16   # the 4-bit alive counter of every frame

_NAME_RE = re.compile(r"^(ActuatorCmd|VehicleState|PlantPosition|PlantVelocity|IdsAlarm)_(\d+)$"
                      r"|^(RigClock|RigAlarm)$")
_KIND_BY_PREFIX = {"ActuatorCmd": ACTUATOR, "VehicleState": STATE, "PlantPosition": POSITION,
                   "PlantVelocity": VELOCITY, "RigClock": CLOCK, "IdsAlarm": ALARM, "RigAlarm": ALARM}
# Decoded value keys by signal name: SI units in the key, as everywhere else in the project.
_ACTUATOR_KEYS = (("ForceX", "force_x_n"), ("ForceY", "force_y_n"))
_STATE_KEYS = (("PosX", "x_wrapped_m"), ("PosY", "y_m"), ("VelX", "vx_mps"), ("VelY", "vy_mps"))
_CLOCK_KEYS = (("Step", "step"), ("Running", "running"))
# an alarm's Kind is the code of can_bus.dbc.ALARM_KIND_CODES
_ALARM_KEYS = (("Kind", "kind_code"), ("Cleared", "cleared"), ("Extended", "extended"), ("AlarmId", "alarm_id"))
_KEYS = {ACTUATOR: _ACTUATOR_KEYS, STATE: _STATE_KEYS, CLOCK: _CLOCK_KEYS, ALARM: _ALARM_KEYS,
         POSITION: (("PosX", "x_wrapped_m"), ("PosY", "y_m")), VELOCITY: (("VelX", "vx_mps"), ("VelY", "vy_mps"))}


@functools.lru_cache(maxsize=1)
def load_database() -> cantools.database.Database:
    """The frames of the committed DBC (DBC_PATH, the file external tools decode with),
    built from the definitions that file is the text of (can_bus.dbc; the tests hold
    the file to dbc_text() byte for byte and the two databases to the same bytes for
    every frame): parsing the file's 322 messages took most of a run's start-up."""
    return build_database()


@functools.lru_cache(maxsize=1)
def load_secoc_database() -> cantools.database.Database:
    """The frames of the committed DBC of security mode secoc (SECOC_DBC_PATH: the
    secured CAN FD layout of can_bus.dbc), built as load_database() is. Frames are still
    encoded and decoded through FrameCodec on load_database(); this one describes the
    secured frames around them."""
    return build_secoc_database()


def unwrap_x(x_wrapped_m: float, reference_x_m: float, range_m: float = POSX_RANGE_M) -> float:
    """The position congruent to x_wrapped_m (mod the PosX range) nearest reference_x_m.

    Exact while the sender is within half the range (about 1048 m) of the reference,
    which a receiver's own position always is in a platoon.
    """
    turns = round((reference_x_m - x_wrapped_m) / range_m)
    return x_wrapped_m + turns * range_m


def wrap_x(x_m: float) -> float:
    """x modulo the PosX range, snapped so it always rounds to a 20-bit raw value."""
    x_wrapped_m = x_m % POSX_RANGE_M
    # The top half step of the range rounds to the raw value 2**20, which is 0 modulo the
    # range: send 0 rather than overflow the signal.
    if x_wrapped_m >= POSX_RANGE_M - POSX_SCALE_M / 2:
        return 0.0
    return x_wrapped_m


@dataclass(frozen=True)
class Decoded:
    """One received frame. values holds SI physical values; it is empty (and counter is
    None) when the frame length does not match the database, which also fails crc_ok."""

    kind: str
    vehicle: int
    values: dict = field(hash=False)
    counter: int | None
    crc_ok: bool


@dataclass(frozen=True)
class _FrameSpec:
    kind: str
    vehicle: int
    frame_id: int
    length_bytes: int
    message: object
    limits: dict
    keys: tuple


def _finite(name: str, value) -> float:
    value = float(value)
    if math.isnan(value):
        # A NaN has no nearest representable value; sending anything would hide the fault.
        raise ValueError(f"{name} is NaN")
    return value


class FrameCodec:
    """Encodes and decodes the platoon's frames with cantools."""

    def __init__(self, db: cantools.database.Database | None = None):
        self.db = db if db is not None else load_database()
        self._by_id: dict[int, _FrameSpec] = {}
        self._by_kind_vehicle: dict[tuple[str, int], _FrameSpec] = {}
        for message in self.db.messages:
            match = _NAME_RE.match(message.name)
            if match is None:
                continue
            kind = _KIND_BY_PREFIX[match.group(1) or match.group(3)]
            vehicle = int(match.group(2)) if match.group(2) else 0
            crc = message.get_signal_by_name("CRC")
            if crc.length != 8 or crc.start != 8 * (message.length - 1):
                raise ValueError(f"{message.name}: CRC must be the last byte")
            spec = _FrameSpec(
                kind=kind,
                vehicle=vehicle,
                frame_id=message.frame_id,
                length_bytes=message.length,
                message=message,
                limits={s.name: (s.minimum, s.maximum) for s in message.signals},
                keys=_KEYS[kind],
            )
            self._by_id[message.frame_id] = spec
            self._by_kind_vehicle[(kind, vehicle)] = spec

    def frame_id(self, kind: str, vehicle: int) -> int:
        return self._spec(kind, vehicle).frame_id

    def length_bytes(self, frame_id: int) -> int:
        """The data length of frame_id in the database (KeyError for an unknown id)."""
        return self._by_id[frame_id].length_bytes

    @property
    def frame_ids(self) -> tuple[int, ...]:
        return tuple(sorted(self._by_id))

    def _spec(self, kind: str, vehicle: int) -> _FrameSpec:
        try:
            return self._by_kind_vehicle[(kind, vehicle)]
        except KeyError:
            raise ValueError(f"no {kind} frame for vehicle {vehicle} in the database") from None

    def _encode(self, spec: _FrameSpec, signals: dict) -> bytes:
        # Values are already clamped to range, so strict=False only skips cantools'
        # per-call range checks.
        data = bytearray(spec.message.encode(signals, scaling=True, strict=False))
        data[-1] = e2e_crc(spec.frame_id, data[:-1])
        return bytes(data)

    def encode_actuator(self, vehicle: int, force_x_n: float, force_y_n: float,
                        counter: int) -> bytes:
        spec = self._spec(ACTUATOR, vehicle)
        lim = spec.limits
        fx_lo, fx_hi = lim["ForceX"]
        fy_lo, fy_hi = lim["ForceY"]
        return self._encode(spec, {
            "ForceX": min(max(_finite("force_x_n", force_x_n), fx_lo), fx_hi),
            "ForceY": min(max(_finite("force_y_n", force_y_n), fy_lo), fy_hi),
            "Counter": counter % COUNTER_MODULO,
            "CRC": 0,
        })

    def encode_clock(self, step: int, running: bool, counter: int) -> bytes:
        spec = self._spec(CLOCK, 0)
        return self._encode(spec, {"Step": int(step) & 0xFFFFFFFF, "Running": int(bool(running)),
                                   "Counter": counter % COUNTER_MODULO, "CRC": 0})

    def encode_alarm(self, vehicle: int, kind_code: int, alarm_id: int, extended: bool, cleared: bool,
                     counter: int) -> bytes:
        """The alarm frame of ECU_vehicle (vehicle 0: the rig's) about frame alarm_id."""
        spec = self._spec(ALARM, vehicle)
        lo, hi = spec.limits["Kind"]
        if not lo <= kind_code <= hi:
            raise ValueError(f"alarm kind code {kind_code} outside {lo}..{hi}")
        limit = (1 << 29) if extended else (1 << 11)
        if not 0 <= alarm_id < limit:
            raise ValueError(f"alarm id 0x{alarm_id:X} is not a {'29' if extended else '11'}-bit id")
        return self._encode(spec, {"Kind": int(kind_code), "Cleared": int(bool(cleared)),
                                   "Extended": int(bool(extended)), "AlarmId": int(alarm_id),
                                   "Counter": counter % COUNTER_MODULO, "CRC": 0})

    def encode_position(self, vehicle: int, x_m: float, y_m: float, counter: int) -> bytes:
        """The rig's position sensor frame: x wrapped modulo its 32-bit range."""
        spec = self._spec(POSITION, vehicle)
        y_lo, y_hi = spec.limits["PosY"]
        x_wrapped = _finite("x_m", x_m) % SENSOR_POSX_RANGE_M
        if x_wrapped >= SENSOR_POSX_RANGE_M - SENSOR_POS_SCALE_M / 2:
            x_wrapped = 0.0
        return self._encode(spec, {"PosX": x_wrapped, "PosY": min(max(_finite("y_m", y_m), y_lo), y_hi),
                                   "Counter": counter % COUNTER_MODULO, "CRC": 0})

    def encode_velocity(self, vehicle: int, vx_mps: float, vy_mps: float, counter: int) -> bytes:
        spec = self._spec(VELOCITY, vehicle)
        (x_lo, x_hi), (y_lo, y_hi) = spec.limits["VelX"], spec.limits["VelY"]
        return self._encode(spec, {"VelX": min(max(_finite("vx_mps", vx_mps), x_lo), x_hi),
                                   "VelY": min(max(_finite("vy_mps", vy_mps), y_lo), y_hi),
                                   "Counter": counter % COUNTER_MODULO, "CRC": 0})

    def encode_state(self, vehicle: int, x_m: float, y_m: float, vx_mps: float,
                     vy_mps: float, counter: int) -> bytes:
        spec = self._spec(STATE, vehicle)
        lim = spec.limits
        x_m = _finite("x_m", x_m)
        if math.isinf(x_m):
            raise ValueError("x_m is infinite")
        y_lo, y_hi = lim["PosY"]
        vx_lo, vx_hi = lim["VelX"]
        vy_lo, vy_hi = lim["VelY"]
        return self._encode(spec, {
            "PosX": wrap_x(x_m),
            "PosY": min(max(_finite("y_m", y_m), y_lo), y_hi),
            "VelX": min(max(_finite("vx_mps", vx_mps), vx_lo), vx_hi),
            "VelY": min(max(_finite("vy_mps", vy_mps), vy_lo), vy_hi),
            "Counter": counter % COUNTER_MODULO,
            "CRC": 0,
        })

    def decode(self, frame_id: int, data: bytes) -> Decoded | None:
        """Decode one frame; None for an id not in the database. Never raises on a
        known id: a frame of the wrong length comes back with crc_ok False."""
        spec = self._by_id.get(frame_id)
        if spec is None:
            return None
        if len(data) != spec.length_bytes:
            return Decoded(spec.kind, spec.vehicle, {}, None, False)
        crc_ok = data[-1] == e2e_crc(frame_id, data[:-1])
        signals = spec.message.decode(data, decode_choices=False, scaling=True)
        values = {key: float(signals[name]) for name, key in spec.keys}
        return Decoded(spec.kind, spec.vehicle, values, int(signals["Counter"]), crc_ok)
