"""End-to-end protection of received frames: the sender's rolling alive counter and the
receiver's check of CRC and counter, with AUTOSAR E2E semantics (profile 1/2 style).

E2E protects against random faults (corruption, loss, repetition, delay), not against a
sender that means it: the CRC-8 is public. What it does guarantee here is that a frame
it rejects changes nothing: the counter reference moves only with an accepted frame, so
frames with a wrong counter cannot push the genuine stream out of step.
"""

from __future__ import annotations

from .codec import COUNTER_MODULO, Decoded, FrameCodec
from .frames import CLASSIC, KindCounter, frame_kind

# Status of one received frame (AUTOSAR E2E_P01/P02 check status names, lower case).
OK = "ok"                          # counter advanced by 1 (or the first frame of an id)
OK_SOME_LOST = "ok_some_lost"      # advanced by 2..max_delta: accepted, delta - 1 lost
REPEATED = "repeated"              # the same counter as the last accepted frame
WRONG_SEQUENCE = "wrong_sequence"  # advanced by more than max_delta (or went back)
ERROR = "error"                    # wrong CRC, or wrong length for the id
UNKNOWN = "unknown"                # an id not in the database, or not a classic data frame
ACCEPTED_STATUSES = frozenset((OK, OK_SOME_LOST))

MAX_DELTA_LIMIT = COUNTER_MODULO - 2   # 14: a delta of 15 is a step back by one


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

    Each frame is classified (check() returns the status): OK, OK_SOME_LOST (its counter
    moved by 2..max_delta from the last accepted one: the newest valid frame is taken,
    the frames in between are counted lost), REPEATED, WRONG_SEQUENCE, ERROR (CRC or
    length). Only OK and OK_SOME_LOST frames are accepted, and only they move the
    counter reference; the first frame of an id is always accepted.

    Recovering when the sender really jumped (a restart, a long loss):

    - resynchronisation: after a WRONG_SEQUENCE, `sync_frames` consecutive good-CRC
      frames of the id whose counters continue each other (each +1 on the one before;
      the WRONG_SEQUENCE frame is the first of them, the others may read as REPEATED or
      WRONG_SEQUENCE against the reference) are taken as the sender's new stream: the
      last of them is accepted (status OK) and becomes the reference (counted in
      resyncs). Any other good-CRC frame of the id, an accepted one too, breaks the
      chain: a genuine stream that keeps arriving is not given up for frames
      interleaved one by one with it. (A sender of sync_frames frames in a row with
      continuing counters is followed, a forger too: E2E is against faults; SecOC,
      can_bus.secoc, is against forgers.)
    - freshness timeout (freshness_timeout_s > 0, with receive times t_s given): an id
      with no accepted frame for longer than the timeout is stale (stale()); its next
      good-CRC frame starts afresh like a first frame (counted in timeouts). A 4-bit
      counter cannot see a loss of 16 frames (the counter is back where it was); the
      timeout can.

    Without t_s (receive(msg) with one argument) no time-based check is made.

    Counts (stats()): accepted, drops_crc (ERROR), drops_counter (REPEATED +
    WRONG_SEQUENCE), lost (frames implied missing by accepted counter gaps),
    unknown (ids not in the database, and every frame that is not a classic data frame
    with an 11-bit id, the latter also by kind in by_kind), superseded (frames
    overwritten in a one-frame mailbox before they were read), ok_some_lost, repeated,
    wrong_sequence, resyncs, timeouts.

    Never raises on a bad frame: a corrupted bus must not stop the simulation.
    """

    def __init__(self, codec: FrameCodec | None = None, max_delta: int = 2, *,
                 sync_frames: int = 2, freshness_timeout_s: float = 0.0):
        if not 1 <= max_delta <= MAX_DELTA_LIMIT:
            raise ValueError(f"max_delta must be in 1..{MAX_DELTA_LIMIT}, got {max_delta}")
        if not 1 <= sync_frames <= COUNTER_MODULO:
            raise ValueError(f"sync_frames must be in 1..{COUNTER_MODULO}, got {sync_frames}")
        if not freshness_timeout_s >= 0.0:
            raise ValueError(f"freshness_timeout_s must be >= 0 (0 disables it), got {freshness_timeout_s}")
        self.codec = codec if codec is not None else FrameCodec()
        self.max_delta = max_delta
        self.sync_frames = sync_frames
        self.freshness_timeout_s = float(freshness_timeout_s)
        self._last_counter: dict[int, int] = {}
        self._last_accept_s: dict[int, float] = {}
        # frame id -> (counter of the last frame of the chain, frames in the chain)
        self._chain: dict[int, tuple[int, int]] = {}
        self.last_status: str | None = None
        self.accepted = 0
        self.drops_crc = 0
        self.drops_counter = 0
        self.lost = 0
        self.unknown = 0
        self.superseded_frames = 0
        self.ok_some_lost = 0
        self.repeated = 0
        self.wrong_sequence = 0
        self.resyncs = 0
        self.timeouts = 0
        self.by_kind = KindCounter()

    def expect_from_start(self, frame_ids) -> None:
        """These ids' senders start with counter 0 while this receiver listens (a gateway
        that is up before any ECU sends): their first frame gets the check every later
        one gets, against the counter before 0, instead of being taken whatever its
        counter (a random frame with a good CRC would be; the CRC-8 matches one in 256).
        A first frame with another counter is a WRONG_SEQUENCE, and the stream is
        followed once sync_frames frames continue it, as after any loss."""
        for fid in frame_ids:
            self._last_counter.setdefault(int(fid), COUNTER_MODULO - 1)

    # -- the check ---------------------------------------------------------------------

    def check(self, frame_id: int, data: bytes, t_s: float | None = None) -> tuple[str, Decoded | None]:
        """(status, the decoded frame if accepted else None); counted."""
        decoded = self.codec.decode(frame_id, bytes(data))
        if decoded is None:
            self.unknown += 1
            return self._status(UNKNOWN), None
        if not decoded.crc_ok:
            # The counter of a frame that fails the CRC cannot be trusted: keep state.
            self.drops_crc += 1
            return self._status(ERROR), None
        counter = decoded.counter
        last = self._last_counter.get(frame_id)
        if last is not None and t_s is not None and self.stale(frame_id, t_s):
            # too long without an accepted frame: whatever the counter says, the
            # reference is no longer worth comparing against
            self.timeouts += 1
            last = None
        if last is None:
            return self._accept(frame_id, counter, t_s, decoded, OK)
        delta = (counter - last) % COUNTER_MODULO
        if delta == 1:
            return self._accept(frame_id, counter, t_s, decoded, OK)
        if 2 <= delta <= self.max_delta:
            self.lost += delta - 1
            self.ok_some_lost += 1
            return self._accept(frame_id, counter, t_s, decoded, OK_SOME_LOST)
        chain = self._chain.get(frame_id)
        if chain is not None and (counter - chain[0]) % COUNTER_MODULO == 1:
            # continues the frames refused since a WRONG_SEQUENCE (this one may even
            # repeat the reference's counter: after a loss of 15 the sender's next two
            # frames read as "one back" and "repeated")
            length = chain[1] + 1
            if length >= self.sync_frames:
                # the sender's stream has moved on: follow it
                self.resyncs += 1
                return self._accept(frame_id, counter, t_s, decoded, OK)
        elif delta == 0:
            self._chain.pop(frame_id, None)
            self.drops_counter += 1
            self.repeated += 1
            return self._status(REPEATED), None
        else:
            length = 1
        if self.sync_frames <= 1:
            self.resyncs += 1
            return self._accept(frame_id, counter, t_s, decoded, OK)
        self._chain[frame_id] = (counter, length)
        self.drops_counter += 1
        if delta == 0:
            self.repeated += 1
            return self._status(REPEATED), None
        self.wrong_sequence += 1
        return self._status(WRONG_SEQUENCE), None

    def _accept(self, frame_id, counter, t_s, decoded, status):
        self._last_counter[frame_id] = counter
        self._chain.pop(frame_id, None)
        if t_s is not None:
            self._last_accept_s[frame_id] = float(t_s)
        self.accepted += 1
        return self._status(status), decoded

    def _status(self, status: str) -> str:
        self.last_status = status
        return status

    def accept(self, frame_id: int, data: bytes, t_s: float | None = None) -> Decoded | None:
        """The decoded frame if it passes the checks, else None (and counted)."""
        return self.check(frame_id, data, t_s)[1]

    def receive(self, msg, t_s: float | None = None) -> Decoded | None:
        """accept() for a can.Message read at t_s (simulation time, optional). Anything
        but a classic data frame with an 11-bit id is counted by kind and ignored."""
        kind = frame_kind(msg)
        if kind != CLASSIC:
            self.by_kind.ignore(kind)
            self.unknown += 1
            self._status(UNKNOWN)
            return None
        return self.accept(msg.arbitration_id, msg.data, t_s)

    # -- time and mailboxes ------------------------------------------------------------

    def stale(self, frame_id: int, t_s: float) -> bool:
        """True when freshness_timeout_s > 0 and frame_id, once accepted, has had no
        accepted frame for longer than the timeout at t_s. An id never accepted (or
        accepted only without a time) is not stale: there is nothing to age."""
        if self.freshness_timeout_s <= 0.0:
            return False
        last = self._last_accept_s.get(frame_id)
        return last is not None and t_s - last > self.freshness_timeout_s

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

    def stats(self) -> dict:
        return {
            "accepted": self.accepted,
            "drops_crc": self.drops_crc,
            "drops_counter": self.drops_counter,
            "lost": self.lost,
            "unknown": self.unknown,
            "superseded": self.superseded_frames,
            "ok_some_lost": self.ok_some_lost,
            "repeated": self.repeated,
            "wrong_sequence": self.wrong_sequence,
            "resyncs": self.resyncs,
            "timeouts": self.timeouts,
            "by_kind": dict(self.by_kind),
        }
