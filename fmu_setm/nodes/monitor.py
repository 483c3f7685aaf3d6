"""The bus monitor: every frame that crossed the bus, logged as the bus stamped it
(candump -l; simulation time moved onto an epoch) and kept as (t_s, frame_id, data) for
the metrics, in simulation time."""

from __future__ import annotations

from can_bus.log import CandumpLogger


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

    def on_frame(self, msg, t_s: float) -> None:
        """A frame read at simulation time t_s."""
        if self.logger is not None:
            self.logger.on_message_received(msg)
        if self.frames is not None:
            stamp = msg.timestamp if self.bus_time_is_simulation else t_s
            self.frames.append((stamp, msg.arbitration_id, bytes(msg.data)))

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
