"""End-to-end protection of received frames: the sender's rolling alive counter and the
receiver's check of CRC and counter (AUTOSAR E2E profile 1/2 style)."""

from __future__ import annotations

from .codec import COUNTER_MODULO, Decoded, FrameCodec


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
