"""Bus logs in python-can's formats, chosen by file suffix (.log candump, .asc, .blf,
.csv, .trc), and a candump -l writer that can-utils and `cantools decode` read."""

from __future__ import annotations

import copy
import io
import math
import numbers
from collections.abc import Iterator
from pathlib import Path

import can

from .frames import ERROR, MALFORMED, REMOTE, KindCounter, frame_kind

# An interface-style name: canplayer maps it (`vcan0=can0`) and candump tools expect one.
DEFAULT_LOG_CHANNEL = "can0"

# The epoch a log of simulated time is stamped from: a frame at simulation time t is
# written at DEFAULT_LOG_EPOCH_S + t (2001-09-09T01:46:40Z + t). can-utils' log2asc takes
# a first timestamp below 1 s for "no start time yet" (a header per frame, then the rest
# shifted); a fixed epoch keeps every reader right and the log deterministic, and
# simulation time reads off the last nine digits of the seconds.
DEFAULT_LOG_EPOCH_S = 1_000_000_000.0
# a microsecond stays representable in a float stamp below 2**32 s (the year 2106)
MAX_LOG_EPOCH_S = float(2 ** 32)
_US_PER_S = 1_000_000
# an error frame carries 8 bytes of error class detail (linux/can/error.h)
_CAN_ERR_DLC = 8
_CLASSIC_MAX_DLC = 8


def _remote_dlc_ok(msg) -> bool:
    """A remote frame's DLC fits the 4-bit field (9..15 request 8 bytes)."""
    try:
        return 0 <= int(msg.dlc) <= 15
    except (TypeError, ValueError, OverflowError):
        return False


def log_epoch_problem(epoch_s) -> str | None:
    """What is wrong with an epoch (a log offset) in seconds, or None: a real number,
    finite, >= 0 and below MAX_LOG_EPOCH_S."""
    if isinstance(epoch_s, bool) or not isinstance(epoch_s, numbers.Real):
        return f"must be a number of seconds, got {epoch_s!r}"
    if not math.isfinite(epoch_s):
        return f"must be finite, got {epoch_s!r}"
    if epoch_s < 0:
        return f"must be >= 0 s, got {epoch_s!r}"
    if epoch_s >= MAX_LOG_EPOCH_S:
        return f"must be below 2**32 s (4294967296, the year 2106), got {epoch_s!r}"
    return None


def open_log(path) -> can.io.generic.MessageWriter:
    """A python-can writer for path, picked by its suffix (can.Logger)."""
    return can.Logger(str(path))


def read_log(path) -> Iterator[can.Message]:
    """The messages of a log in any python-can format, picked by suffix (can.LogReader)."""
    with can.LogReader(str(path)) as reader:
        yield from reader


class CandumpLogger(can.Listener):
    """candump -l lines (python-can's CanutilsLogWriter), stamped with each message's
    own timestamp plus offset_s, under one channel name.

    offset_s (>= 0, finite; 0 by default: the timestamps as they are) moves a log of
    simulated time onto an epoch (DEFAULT_LOG_EPOCH_S). With an offset the stamp
    written is the message's timestamp to the microsecond (candump's resolution) plus
    the offset to the microsecond, added as whole microseconds: the log minus the
    offset gives back each timestamp to the microsecond exactly, not to the float
    rounding of a sum near 1e9.

    CanutilsLogWriter clamps a timestamp only against the first message's, so a later
    step back in time would still be written, and log readers assume a log in time
    order. This logger clamps against the last timestamp written and counts how often
    it had to (`clamped`). A stamp candump could not write (None, not a finite number,
    or outside 0 .. 2**32 s once offset) is replaced by the last one written and counted
    in `restamped`.

    Every kind of frame is written the way candump -l writes it, and never raised on:
    29-bit ids with 8 hex digits, CAN FD as `id##<flags>data` (BRS 1, ESI 2), an error
    frame with the error flag in its id (python-can's CanutilsLogWriter writes
    CAN_ERR_FLAG | CAN_ERR_BUSERROR, the one error id its reader reads back as an error
    frame) and candump's 8 data bytes (CAN_ERR_DLC), a remote frame as `id#R` and,
    unlike CanutilsLogWriter, the DLC it requests (`id#R4`, as can-utils' lib.c writes
    it: the DLC goes on the wire, a log without it loses bits). A message no controller
    could have carried (can_bus.frames: malformed) has no candump line: it is skipped
    and counted in `skipped` by kind.
    """

    def __init__(self, path, channel: str = DEFAULT_LOG_CHANNEL, append: bool = False,
                 offset_s: float = 0.0):
        if not channel or any(ch.isspace() for ch in channel):
            raise ValueError(f"channel must be one word, got {channel!r}")
        problem = log_epoch_problem(offset_s)
        if problem:
            raise ValueError(f"offset_s {problem}")
        self.path = Path(path)
        self.channel = channel
        self.offset_s = float(offset_s)
        self._offset_us = round(self.offset_s * _US_PER_S)
        self._writer = can.CanutilsLogWriter(str(path), channel=channel, append=append)
        self.frames_written = 0
        self.clamped = 0
        self.restamped = 0
        self.skipped = KindCounter()
        self._last_timestamp_s: float | None = None

    def _timestamp_s(self, msg) -> float | None:
        """msg's stamp if candump can write it (with the offset), else None."""
        timestamp_s = msg.timestamp
        if isinstance(timestamp_s, bool) or not isinstance(timestamp_s, numbers.Real):
            return None
        timestamp_s = float(timestamp_s)
        if not math.isfinite(timestamp_s):
            return None
        written_s = timestamp_s + self.offset_s
        return timestamp_s if 0.0 <= written_s < MAX_LOG_EPOCH_S else None

    def on_message_received(self, msg: can.Message) -> None:
        kind = frame_kind(msg)
        if kind == MALFORMED or (kind == REMOTE and not _remote_dlc_ok(msg)):
            self.skipped.ignore(MALFORMED)
            return
        timestamp_s = self._timestamp_s(msg)
        if timestamp_s is None:
            timestamp_s = self._last_timestamp_s or 0.0
            self.restamped += 1
        elif self._last_timestamp_s is not None and timestamp_s < self._last_timestamp_s:
            timestamp_s = self._last_timestamp_s
            self.clamped += 1
        written_s = timestamp_s
        if self._offset_us:
            written_s = (round(timestamp_s * _US_PER_S) + self._offset_us) / _US_PER_S
        # Never alter the caller's message: other listeners may hold it.
        out = copy.copy(msg)
        out.channel = self.channel
        out.timestamp = written_s
        try:
            if kind == ERROR:
                out.data = bytearray(bytes(msg.data or b"")[:_CAN_ERR_DLC].ljust(_CAN_ERR_DLC, b"\0"))
            elif kind != REMOTE:
                out.data = bytearray(msg.data)
            out.arbitration_id = int(msg.arbitration_id)
        except (TypeError, ValueError, OverflowError):
            self.skipped.ignore(MALFORMED)     # data that is no bytes
            return
        if kind == REMOTE:
            self._write_remote(out)
        else:
            self._writer.on_message_received(out)
        self._last_timestamp_s = timestamp_s
        self.frames_written += 1

    def _write_remote(self, msg: can.Message) -> None:
        """CanutilsLogWriter's line for a remote frame, with the DLC candump writes."""
        # candump writes the length SocketCAN holds, at most 8 (9..15 mean 8 bytes)
        dlc = min(int(msg.dlc), _CLASSIC_MAX_DLC)
        writer = self._writer
        file, line = writer.file, io.StringIO()
        writer.file = line
        try:
            writer.on_message_received(msg)
        finally:
            writer.file = file
        text = line.getvalue()
        if dlc:
            # the last "#R" of the line follows the id (a channel name may hold one too):
            # candump appends the DLC there
            head, sep, tail = text.rpartition("#R")
            text = f"{head}{sep}{dlc:X}{tail}"
        file.write(text)

    def stop(self) -> None:
        self._writer.stop()

    def __enter__(self) -> CandumpLogger:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
