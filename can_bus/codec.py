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
from .dbc import DBC_PATH, POSX_RANGE_M, POSX_SCALE_M, SENSOR_POS_SCALE_M, SENSOR_POSX_RANGE_M

ACTUATOR = "actuator"
STATE = "state"
POSITION = "position"
VELOCITY = "velocity"
CLOCK = "clock"
COUNTER_MODULO = 16

_NAME_RE = re.compile(r"^(ActuatorCmd|VehicleState|PlantPosition|PlantVelocity)_(\d+)$|^(RigClock)$")
_KIND_BY_PREFIX = {"ActuatorCmd": ACTUATOR, "VehicleState": STATE, "PlantPosition": POSITION,
                   "PlantVelocity": VELOCITY, "RigClock": CLOCK}
# Decoded value keys by signal name: SI units in the key, as everywhere else in the project.
_ACTUATOR_KEYS = (("ForceX", "force_x_n"), ("ForceY", "force_y_n"))
_STATE_KEYS = (("PosX", "x_wrapped_m"), ("PosY", "y_m"), ("VelX", "vx_mps"), ("VelY", "vy_mps"))
_CLOCK_KEYS = (("Step", "step"), ("Running", "running"))
_KEYS = {ACTUATOR: _ACTUATOR_KEYS, STATE: _STATE_KEYS, CLOCK: _CLOCK_KEYS,
         POSITION: (("PosX", "x_wrapped_m"), ("PosY", "y_m")), VELOCITY: (("VelX", "vx_mps"), ("VelY", "vy_mps"))}


@functools.lru_cache(maxsize=1)
def load_database() -> cantools.database.Database:
    """The committed DBC, the same file external tools decode with."""
    return cantools.database.load_file(str(DBC_PATH))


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


class TxCounter:
    """Rolling 4-bit alive counter, one per frame id, starting at 0."""

    def __init__(self):
        self._next: dict[int, int] = {}

    def next(self, frame_id: int) -> int:
        counter = self._next.get(frame_id, 0)
        self._next[frame_id] = (counter + 1) % COUNTER_MODULO
        return counter


class E2EReceiver:
    """End-to-end check of received frames, per frame id (AUTOSAR E2E profile 1/2 style).

    A frame is accepted when its CRC is right and its counter advanced by 1..max_delta
    from the last accepted one (the first frame of an id is always accepted). Counts:

    - accepted
    - drops_crc: integrity failures (wrong CRC, or wrong length for the id)
    - drops_counter: repeated counter or a jump beyond max_delta; the receiver then
      takes the received counter as its new reference so the stream recovers
    - lost: frames implied missing by accepted counter gaps (delta - 1 each)
    - unknown: ids not in the database, extended, remote or error frames
    - superseded: frames overwritten in a one-frame mailbox before they were read

    Never raises on a bad frame: a corrupted bus must not stop the simulation.
    """

    def __init__(self, codec: FrameCodec | None = None, max_delta: int = 2):
        if not 1 <= max_delta < COUNTER_MODULO:
            raise ValueError(f"max_delta must be in 1..{COUNTER_MODULO - 1}, got {max_delta}")
        self.codec = codec if codec is not None else FrameCodec()
        self.max_delta = max_delta
        self._last_counter: dict[int, int] = {}
        self.accepted = 0
        self.drops_crc = 0
        self.drops_counter = 0
        self.lost = 0
        self.unknown = 0
        self.superseded_frames = 0

    def accept(self, frame_id: int, data: bytes) -> Decoded | None:
        """The decoded frame if it passes the checks, else None (and counted)."""
        decoded = self.codec.decode(frame_id, data)
        if decoded is None:
            self.unknown += 1
            return None
        if not decoded.crc_ok:
            # The counter of a frame that fails the CRC cannot be trusted: keep state.
            self.drops_crc += 1
            return None
        last = self._last_counter.get(frame_id)
        self._last_counter[frame_id] = decoded.counter
        if last is not None:
            delta = (decoded.counter - last) % COUNTER_MODULO
            if delta == 0 or delta > self.max_delta:
                self.drops_counter += 1
                return None
            self.lost += delta - 1
        self.accepted += 1
        return decoded

    def superseded(self, frame_id: int, n: int) -> None:
        """n frames of frame_id were overwritten in a one-frame receive mailbox before
        the next one was read: the bus delivered them within one read interval (an FMU
        input holds one frame per id). They are counted, and the counter reference moves
        on by n, so the frame read next is judged against the stream the bus carried
        rather than refused for the gap."""
        if n <= 0:
            return
        self.superseded_frames += n
        last = self._last_counter.get(frame_id)
        if last is not None:
            self._last_counter[frame_id] = (last + n) % COUNTER_MODULO

    def receive(self, msg) -> Decoded | None:
        """accept() for a can.Message."""
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            self.unknown += 1
            return None
        return self.accept(msg.arbitration_id, msg.data)

    def stats(self) -> dict[str, int]:
        return {
            "accepted": self.accepted,
            "drops_crc": self.drops_crc,
            "drops_counter": self.drops_counter,
            "lost": self.lost,
            "unknown": self.unknown,
            "superseded": self.superseded_frames,
        }
