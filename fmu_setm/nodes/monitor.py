"""The bus monitor: every frame that crossed the bus, logged as the bus stamped it
(candump -l; simulation time moved onto an epoch) and kept as (t_s, frame_id, data) for
the metrics, in simulation time.

Any frame is taken and never raised on (can_bus.frames): every frame is counted by its
kind in `kinds` (classic, extended, fd, remote, error, malformed); a data or remote
frame (what crossed the bus and took bus time) is logged and kept; an error frame is
logged (candump logs what the controller reported) but not kept; a malformed message
(no controller could have carried it) is neither. A kept frame that is not a classic
11-bit data frame keeps its format too, for the load: `load_frames()`."""

from __future__ import annotations

import math

from fmu_setm.can_bus.busload import Frame
from fmu_setm.can_bus.frames import CLASSIC, ERROR, FD, MALFORMED, REMOTE, KindCounter, frame_kind
from fmu_setm.can_bus.log import CandumpLogger


def _dlc(msg) -> int | None:
    """A remote frame's DLC if it fits the 4-bit field, else None."""
    try:
        dlc = int(msg.dlc)
    except (TypeError, ValueError, OverflowError):
        return None
    return dlc if 0 <= dlc <= 15 else None


class Monitor:
    def __init__(self, log_path=None, *, keep: bool = True, bus_time_is_simulation: bool = True,
                 log_epoch_s: float = 0.0):
        """log_path: the candump log (None: no log); keep: also keep every frame for
        the metrics (the bus FMU does not, over an unbounded run). A simulated bus
        stamps frames with simulation time; a real bus with the kernel's clock, which
        must never meet simulation time: there a frame is kept at the simulation time
        it was read. log_epoch_s: added to every timestamp written to the log (a log
        of simulation time from 0 is misread by can-utils' log2asc; the runs pass
        can_bus.log.DEFAULT_LOG_EPOCH_S); only for simulation time, a real bus's
        kernel timestamps are logged as they are. The frames kept stay in simulation
        time."""
        if log_epoch_s and not bus_time_is_simulation:
            raise ValueError("log_epoch_s is for a log of simulation time; a real bus's frames "
                             "carry the kernel's clock")
        self.log_epoch_s = float(log_epoch_s)
        self.logger = CandumpLogger(log_path, offset_s=log_epoch_s) if log_path else None
        self.frames: list[tuple[float, int, bytes]] | None = [] if keep else None
        self.bus_time_is_simulation = bus_time_is_simulation
        # every frame seen, by kind: {kind: count}
        self.kinds = KindCounter()
        # index in frames -> the frame's format, for the frames that are not classic
        self._formats: dict[int, Frame] = {}

    def on_frame(self, msg, t_s: float) -> None:
        """A frame read at simulation time t_s."""
        kind = frame_kind(msg)
        if kind != MALFORMED:
            try:
                frame_id, data = int(msg.arbitration_id), bytes(msg.data or b"")
            except (TypeError, ValueError, OverflowError):
                kind = MALFORMED                # data that is no bytes
            if kind == REMOTE and _dlc(msg) is None:
                kind = MALFORMED                # a DLC no 4-bit field holds
        self.kinds.ignore(kind)
        if kind == MALFORMED:
            return
        if self.logger is not None:
            self.logger.on_message_received(msg)
        if self.frames is None or kind == ERROR:
            return
        stamp = msg.timestamp if self.bus_time_is_simulation else t_s
        try:
            stamp = float(stamp)
        except (TypeError, ValueError):
            stamp = math.nan
        if kind == CLASSIC:
            self.frames.append((stamp, frame_id, data))
            return
        remote, fd = kind == REMOTE, kind == FD
        if remote:
            data = b""     # a remote frame carries none, whatever the message holds
        frame = Frame(stamp, frame_id, data, bool(msg.is_extended_id), remote, fd,
                      fd and bool(msg.bitrate_switch), fd and bool(msg.error_state_indicator),
                      _dlc(msg) if remote else None)
        self._formats[len(self.frames)] = frame
        self.frames.append((stamp, frame_id, data))

    def load_frames(self) -> list[Frame]:
        """The frames kept, as can_bus.busload counts them (29-bit ids, FD frames and
        remote frames with their format), stamped as in `frames`."""
        if self.frames is None:
            return []
        formats = self._formats
        return [formats.get(i) or Frame(*f) for i, f in enumerate(self.frames)]

    @property
    def frames_written(self) -> int:
        return self.logger.frames_written if self.logger is not None else 0

    def stop(self) -> None:
        if self.logger is not None:
            self.logger.stop()
            self.logger = None


def dispatch(bus, t_s: float, *handlers) -> int:
    """Hand every frame already delivered to `bus`, read at simulation time t_s, to each
    handler (msg, t_s), without blocking; returns how many there were."""
    recv = bus.recv
    n = 0
    while True:
        msg = recv(0.0)
        if msg is None:
            return n
        n += 1
        for h in handlers:
            h(msg, t_s)
