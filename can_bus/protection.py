"""The one entry point for protected frames: what the ECUs, the gateway and the FMUs
send and how they check what they receive, by security mode.

    prot = make_protection("secoc", codec=codec, keys=ring)
    tx = prot.sender("ECU_1")
    bus.send(tx.message(frame_id, codec.encode_actuator(1, fx, fy, counter), t_s))
    rx = prot.receiver()
    decoded = rx.receive(msg, t_s)        # None: dropped, and counted in rx.stats()

Modes ([security] mode of a scenario):

- "none": no check at all; a frame is decoded even with a wrong CRC or counter (a
  frame of the wrong length for its id still cannot be decoded: None, counted in
  drops_crc). Classic frames, exactly as can_bus.bus.make_message makes them.
- "e2e": the 4-bit alive counter and CRC-8 (can_bus.e2e.E2EReceiver); classic frames.
  Protects against random faults only.
- "secoc": AUTOSAR SecOC (can_bus.secoc): ActuatorCmd_n and VehicleState_n as 16-byte
  CAN FD frames with bit-rate switch carrying the E2E frame, a truncated freshness
  value and a truncated AES-128-CMAC; keys per sending node (can_bus.keys). The rig's
  RigAlarm is secured with the rig's key; its sensor and clock frames stay classic and
  E2E-checked.

The inner PDU is the same in every mode (the codec's frame, alive counter and CRC
included), so the sender's code does not change with the mode.
"""

from __future__ import annotations

from typing import Mapping

import can

from .bus import make_message
from .codec import Decoded, FrameCodec
from .dbc import (GATEWAY_NODE, RIG_NODE, SECOC_FRAME_BYTES, SECOC_PDU_BYTES, actuator_frame_id,
                  state_frame_id)
from .e2e import E2EReceiver
from .frames import CLASSIC, KindCounter, frame_kind
from .timing import fd_frame_bits, frame_bits

NONE = "none"
E2E = "e2e"
SECOC = "secoc"
MODES = (NONE, E2E, SECOC)


class PlainSender:
    """Classic frames, the PDU as given (modes none and e2e)."""

    def __init__(self, node: str):
        self.node = node

    def __repr__(self) -> str:
        return f"PlainSender({self.node})"

    def message(self, frame_id: int, pdu: bytes, t_s: float) -> can.Message:
        return make_message(frame_id, bytes(pdu), t_s)


class NoCheckReceiver:
    """Mode none: decodes every frame of a known id, whatever its CRC and counter."""

    def __init__(self, codec: FrameCodec, freshness_timeout_s: float = 0.0):
        self.codec = codec
        self.freshness_timeout_s = float(freshness_timeout_s)
        self.alarms: list = []
        self._last_accept_s: dict[int, float] = {}
        self.accepted = 0
        self.drops_crc = 0
        self.unknown = 0
        self.superseded_frames = 0
        self.timeouts = 0
        self.by_kind = KindCounter()

    def accept(self, frame_id: int, data: bytes, t_s: float | None = None) -> Decoded | None:
        decoded = self.codec.decode(frame_id, bytes(data))
        if decoded is None:
            self.unknown += 1
            return None
        if decoded.counter is None:   # wrong length: nothing to decode
            self.drops_crc += 1
            return None
        if t_s is not None:
            if self.stale(frame_id, t_s):
                self.timeouts += 1
            self._last_accept_s[frame_id] = float(t_s)
        self.accepted += 1
        return decoded

    def receive(self, msg, t_s: float | None = None) -> Decoded | None:
        kind = frame_kind(msg)
        if kind != CLASSIC:
            self.by_kind.ignore(kind)
            self.unknown += 1
            return None
        return self.accept(msg.arbitration_id, msg.data, t_s)

    def stale(self, frame_id: int, t_s: float) -> bool:
        if self.freshness_timeout_s <= 0.0:
            return False
        last = self._last_accept_s.get(frame_id)
        return last is not None and t_s - last > self.freshness_timeout_s

    def superseded(self, frame_id: int, n: int) -> None:
        if n > 0:
            self.superseded_frames += n

    def stats(self) -> dict:
        return {"accepted": self.accepted, "drops_crc": self.drops_crc, "drops_counter": 0, "lost": 0,
                "unknown": self.unknown, "superseded": self.superseded_frames, "ok_some_lost": 0,
                "repeated": 0, "wrong_sequence": 0, "resyncs": 0, "timeouts": self.timeouts,
                "by_kind": dict(self.by_kind)}


class _E2EWithAlarms(E2EReceiver):
    """E2EReceiver with the (always empty) alarms list every receiver has: E2E cannot
    tell an attack from a fault."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.alarms: list = []


class Protection:
    """What make_protection returns: .sender(node) and .receiver() of one mode."""

    def __init__(self, mode: str, codec: FrameCodec, keys, max_delta: int, freshness_timeout_s: float,
                 resync_window: int, freshness: str = "time", freshness_window_s: float = 0.5):
        self.mode = mode
        self.codec = codec
        self._keys = keys
        self.max_delta = max_delta
        self.freshness_timeout_s = float(freshness_timeout_s)
        self.resync_window = resync_window
        self.freshness = freshness
        self.freshness_window_s = float(freshness_window_s)
        self._frames = None
        if mode == SECOC:
            from .secoc import SecuredFrames
            self._frames = SecuredFrames(codec)

    def __repr__(self) -> str:
        return f"Protection({self.mode})"

    @property
    def secured_ids(self) -> frozenset:
        """The ids sent as SecOC-secured frames (none outside mode secoc)."""
        return frozenset(self._frames.frame_ids) if self._frames is not None else frozenset()

    def sender(self, node: str):
        """The sender of node (e.g. "ECU_1"): .message(frame_id, pdu, t_s) -> can.Message.
        secoc: ValueError when the key ring has no key for node, except for the gateway
        (GW), which sends no secured frame (its sender is classic), and the rig (RIG)
        of a key ring made before the rig signed its alarm: classic too, so its alarm
        is refused by every receiver."""
        if self.mode != SECOC:
            return PlainSender(node)
        from .secoc import SecocSender
        if node not in self._keys:
            if node in (RIG_NODE, GATEWAY_NODE):
                return PlainSender(node)   # they send no secured frame: nothing to sign
            raise ValueError(f"no SecOC key for node {node}")
        return SecocSender(node, self._keys[node], self._frames, self.freshness)

    def receiver(self):
        """A fresh receiver (its own counters): .receive(msg, t_s=None),
        .accept(frame_id, data, t_s=None), .stale(frame_id, t_s),
        .superseded(frame_id, n), .stats(), .alarms."""
        if self.mode == NONE:
            return NoCheckReceiver(self.codec, self.freshness_timeout_s)
        if self.mode == E2E:
            return _E2EWithAlarms(self.codec, self.max_delta, freshness_timeout_s=self.freshness_timeout_s)
        from .secoc import SecocReceiver
        return SecocReceiver(self._keys, self.codec, frames=self._frames, resync_window=self.resync_window,
                             max_delta=self.max_delta, freshness_timeout_s=self.freshness_timeout_s,
                             freshness=self.freshness, window_s=self.freshness_window_s)


def make_protection(mode: str, *, codec: FrameCodec | None = None, keys: Mapping[str, bytes] | None = None,
                    max_delta: int = 2, freshness_timeout_s: float = 0.0, resync_window: int = 16,
                    freshness: str = "time", freshness_window_s: float = 0.5) -> Protection:
    """The protection of security mode `mode` (none | e2e | secoc). keys (secoc only,
    required there): node -> 16-byte key, a can_bus.keys.KeyRing. freshness (secoc):
    "time" (time-based freshness values, a receiver takes a frame no older than
    freshness_window_s) or "counter" (can_bus.secoc)."""
    if mode not in MODES:
        raise ValueError(f"unknown security mode {mode!r}; use one of {', '.join(MODES)}")
    if not 1 <= max_delta <= 14:
        raise ValueError(f"max_delta must be in 1..14, got {max_delta}")
    if not freshness_timeout_s >= 0.0:
        raise ValueError(f"freshness_timeout_s must be >= 0, got {freshness_timeout_s}")
    if not 1 <= resync_window <= 1 << 16:
        raise ValueError(f"resync_window must be in 1..65536, got {resync_window}")
    if mode == SECOC and not keys:
        raise ValueError("security mode secoc needs keys (can_bus.keys)")
    from .secoc import FRESHNESS_SCHEMES, MAX_FRESHNESS_WINDOW_S
    if freshness not in FRESHNESS_SCHEMES:
        raise ValueError(f"freshness must be 'time' or 'counter', got {freshness!r}")
    if not 0.0 < freshness_window_s < MAX_FRESHNESS_WINDOW_S:
        raise ValueError(f"freshness_window_s must be in (0, {MAX_FRESHNESS_WINDOW_S:g}) s, got {freshness_window_s}")
    return Protection(mode, codec if codec is not None else FrameCodec(), keys, max_delta,
                      freshness_timeout_s, resync_window, freshness, freshness_window_s)


def _typical_pdus(codec: FrameCodec, vehicle: int) -> dict[str, tuple[int, bytes]]:
    # a typical frame of each kind; the stuff bits depend on the content, so the
    # numbers are of these frames (the exact bits of any frame: can_bus.timing)
    return {
        "actuator": (actuator_frame_id(vehicle), codec.encode_actuator(vehicle, 850.0, -12.0, 5)),
        "state": (state_frame_id(vehicle), codec.encode_state(vehicle, 123.456, 3.5, 21.3, 0.02, 5)),
    }


def frame_bits_per_kind(mode: str, *, codec: FrameCodec | None = None, vehicle: int = 1,
                        nominal_bitrate_bps: float = 500_000, data_bitrate_bps: float = 2_000_000,
                        keys: Mapping[str, bytes] | None = None) -> dict:
    """Bits on the wire (exact stuffing, IFS included) of a typical ActuatorCmd and
    VehicleState frame in `mode`, and the bus time at the given bit rates:

        {"actuator": {"fd": bool, "data_bytes": n, "nominal_bits": a, "data_phase_bits": d,
                      "duration_s": t}, "state": {...}}

    Classic frames (none, e2e) have every bit at the nominal rate (data_phase_bits 0);
    secoc frames are CAN FD with bit-rate switch: nominal_bits at the nominal rate
    (arbitration and trailer), data_phase_bits at the data rate. secoc without keys
    uses a fixed all-zero test key: the MAC's bits change the stuffing only."""
    codec = codec if codec is not None else FrameCodec()
    out = {}
    if mode in (NONE, E2E):
        for kind, (fid, pdu) in _typical_pdus(codec, vehicle).items():
            bits = frame_bits(fid, pdu)
            out[kind] = {"fd": False, "data_bytes": len(pdu), "nominal_bits": bits, "data_phase_bits": 0,
                         "duration_s": bits / nominal_bitrate_bps}
        return out
    if mode != SECOC:
        raise ValueError(f"unknown security mode {mode!r}; use one of {', '.join(MODES)}")
    from .dbc import ecu_node
    node = ecu_node(vehicle)
    ring = keys if keys is not None else {node: bytes(16)}
    tx = make_protection(SECOC, codec=codec, keys=ring).sender(node)
    for kind, (fid, pdu) in _typical_pdus(codec, vehicle).items():
        data = tx.secure(fid, pdu)
        b = fd_frame_bits(fid, data, brs=True, nominal_bitrate_bps=nominal_bitrate_bps,
                          data_bitrate_bps=data_bitrate_bps)
        out[kind] = {"fd": True, "data_bytes": len(data), "nominal_bits": b.arbitration_bits,
                     "data_phase_bits": b.data_phase_bits, "duration_s": b.duration_s}
    return out


__all__ = ["MODES", "NONE", "E2E", "SECOC", "Protection", "make_protection", "frame_bits_per_kind",
           "PlainSender", "NoCheckReceiver", "SECOC_FRAME_BYTES", "SECOC_PDU_BYTES"]
