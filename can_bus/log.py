"""Bus logs in python-can's formats, chosen by file suffix (.log candump, .asc, .blf,
.csv, .trc), and a candump -l writer that can-utils and `cantools decode` read."""

from __future__ import annotations

import copy
import math
import numbers
from collections.abc import Iterator
from pathlib import Path

import can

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
    it had to (`clamped`).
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
        self._last_timestamp_s: float | None = None

    def on_message_received(self, msg: can.Message) -> None:
        timestamp_s = msg.timestamp
        if timestamp_s is None:
            timestamp_s = self._last_timestamp_s or 0.0
        elif self._last_timestamp_s is not None and timestamp_s < self._last_timestamp_s:
            timestamp_s = self._last_timestamp_s
            self.clamped += 1
        written_s = timestamp_s
        if self._offset_us:
            written_s = (round(timestamp_s * _US_PER_S) + self._offset_us) / _US_PER_S
        if msg.channel != self.channel or written_s != msg.timestamp:
            # Never alter the caller's message: other listeners may hold it.
            msg = copy.copy(msg)
            msg.channel = self.channel
            msg.timestamp = written_s
        self._writer.on_message_received(msg)
        self._last_timestamp_s = timestamp_s
        self.frames_written += 1

    def stop(self) -> None:
        self._writer.stop()

    def __enter__(self) -> CandumpLogger:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
