"""Bus load of a frame sequence or a bus log: bits, bus time, load per window, per id.

Conventions, chosen to read like can-utils' canbusload:

- A frame's bits are its bits on the wire, interframe space included (can_bus.timing),
  exact stuffing by default (canbusload -e); exact=False takes Davis et al.'s worst-case
  bound instead. That bound (135 bits for 8 bytes, 11-bit id) is an upper bound on
  every frame; canbusload's own default (no -e) is a cheaper estimate, 130 bits there.
- Load is bus time over elapsed log time: 100 * sum(frame bits / bit rate) / window.
  For a CAN FD frame with bit rate switch the data phase counts at the data rate.
- A frame's bits count in the window its timestamp falls in, whole, the way canbusload
  counts a frame in the interval it is received in. Windows are fixed, non-overlapping
  and aligned to the first frame (10 ms and 1 s); every window divides by its full
  length, the last one too. Timestamps count to the microsecond, candump's resolution.
- A timestamp is taken as the start of the frame. A receiver's log (candump, and the
  simulated bus's bus.log) stamps the end of frame instead, so a window boundary falls
  one frame time later than on the wire; the in-run statistics of the simulated bus
  pass the true start times. duration_s runs from the first frame's timestamp to the
  end of the frame that ends last (its timestamp plus its own bus time), so a single
  frame loads its own duration 100 %.
- That load is the offered one, and nothing is clamped at 100 %: a log whose frames
  could not fit the bus at this bit rate (a simulation that sends a burst at one
  instant), or a window that takes the whole of a frame straddling its edge, shows a
  load above 100 %. The carried load (carried_pct_peak_10ms, carried_pct_peak_1s) is what
  the wire can have carried: each frame starts at its timestamp or when the one before
  it ended, whichever is later, and its bus time counts in each window by the part of it
  that falls there; it never exceeds 100 %.
- Error frames in a log are skipped and counted: a log records that a controller saw
  an error, not how many bits the error flags took.
- Streamed: a log is read frame by frame and each window is kept only while a frame can
  still fall in it, so memory does not grow with the log's time span (two frames 1e7 s
  apart cost two windows, not 1e9) nor with its length. A frame stamped more than
  REORDER_TOLERANCE_S before the latest one seen (a log out of time order) counts in
  the totals and per id but in no window, and is counted (frames_out_of_order, with a
  warning). load_pct_per_1s lists the 1 s windows that hold a frame (their starts in
  load_pct_per_1s_start_s), at most MAX_LISTED_WINDOWS of them.
- A log cut off (a text log whose last line has no line end, an ASC log without its
  closing "end triggerblock", a BLF file shorter than its header says) is read as far as
  it is whole and reported in `warnings` (and `truncated`), never silently.
"""

from __future__ import annotations

import io
import math
import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import NamedTuple

import can

from . import timing

WINDOWS_S = {"10ms": 0.010, "1s": 1.0}
_US_PER_S = 1_000_000
# the largest |timestamp| a float still resolves to the microsecond: 2^53 us [s]
MAX_TIMESTAMP_S = 2.0 ** 53 / _US_PER_S
# how far a frame may be stamped before the latest one and still count in its window
REORDER_TOLERANCE_S = 1.0
# 1 s windows listed in the result (a bit over a day of traffic)
MAX_LISTED_WINDOWS = 100_000
_TEXT_SUFFIXES = (".log", ".asc", ".csv", ".trc")


class LogReadError(ValueError):
    """A file that python-can cannot read as a CAN log."""


class Frame(NamedTuple):
    """One frame as busload sees it; (t_s, frame_id, data, extended) is enough for a
    classic data frame. dlc only matters for a remote frame (it has no data field)."""

    t_s: float
    frame_id: int
    data: bytes
    extended: bool = False
    rtr: bool = False
    fd: bool = False
    brs: bool = False
    esi: bool = False
    dlc: int | None = None


def frame_from_message(msg: can.Message) -> Frame:
    return Frame(float(msg.timestamp or 0.0), msg.arbitration_id, bytes(msg.data or b""),
                 bool(msg.is_extended_id), bool(msg.is_remote_frame), bool(msg.is_fd),
                 bool(msg.bitrate_switch), bool(msg.error_state_indicator),
                 msg.dlc if msg.is_remote_frame else None)


class _Upto(io.RawIOBase):
    """The first `limit` bytes of a binary file: a text log without its cut-off last line."""

    def __init__(self, raw, limit: int):
        self._raw = raw
        self._left = limit

    def readable(self) -> bool:
        return True

    def readinto(self, buffer) -> int:
        n = min(len(buffer), self._left)
        if n <= 0:
            return 0
        data = self._raw.read(n)
        buffer[:len(data)] = data
        self._left -= len(data)
        return len(data)

    def close(self) -> None:
        self._raw.close()
        super().close()


def _last_bytes(path: Path, n: int = 4096) -> bytes:
    with path.open("rb") as f:
        f.seek(0, os.SEEK_END)
        size = f.tell()
        f.seek(max(size - n, 0))
        return f.read()


def _text_log_cut(path: Path) -> tuple[int | None, list[str]]:
    """(bytes to read, warnings) of a text log: up to its last line end when the last
    line has none (a log cut off while it was written), else all of it (None)."""
    size = path.stat().st_size
    if size == 0:
        return None, []
    tail = _last_bytes(path)
    warnings = []
    limit = None
    if not tail.endswith(b"\n"):
        cut = tail.rfind(b"\n")
        limit = size - len(tail) + cut + 1 if cut >= 0 else 0
        warnings.append(f"the last line has no line end ({size - limit} bytes): the log was cut off; "
                        "that line is left out")
    if path.suffix.lower() == ".asc":
        body = tail[:None if limit is None else limit - (size - len(tail))]
        lines = [line.strip().lower() for line in body.splitlines() if line.strip()]
        if not lines or lines[-1] != b"end triggerblock":
            warnings.append("no closing 'end triggerblock': the ASC log was cut off (or its writer never "
                            "finished it)")
    return limit, warnings


def _blf_problem(path: Path, reader) -> str | None:
    """What the BLF file header says against the file: a file shorter than its header
    says was cut off; a header with no size was never finished by its writer."""
    declared = getattr(reader, "file_size", None)
    if declared is None:
        return None
    actual = path.stat().st_size
    if declared == 0:
        return "the BLF header gives no file size: its writer never finished it; the log may be incomplete"
    if actual < declared:
        return (f"the file has {actual} bytes, its BLF header says {declared}: the log was cut off; "
                "read as far as it goes")
    return None


class LogReport:
    """What reading a log found besides its frames: warnings (a cut-off log)."""

    def __init__(self):
        self.warnings: list[str] = []
        self.truncated = False

    def warn(self, text: str, truncated: bool = True) -> None:
        self.warnings.append(text)
        self.truncated = self.truncated or truncated


def read_messages(path, report: LogReport | None = None) -> Iterator[can.Message]:
    """The messages of a log in any format python-can reads (by suffix: .log candump,
    .asc, .blf, .csv, .trc, ...), one at a time. Raises FileNotFoundError or
    LogReadError. A log cut off is read as far as it is whole; report (if given) gets
    what was left out (LogReport.warnings)."""
    path = Path(path)
    if path.is_dir():
        raise LogReadError("is a directory, not a log file")
    if not path.is_file():
        raise FileNotFoundError(2, "no such file", str(path))
    report = report if report is not None else LogReport()
    suffix = path.suffix.lower()
    # python-can's readers report a malformed file, line or record with whatever the
    # parsing hit (ValueError, IndexError, struct.error, BLFParseError,
    # UnicodeDecodeError, ...): here every one of them means "not a readable log".
    try:
        if suffix in _TEXT_SUFFIXES:
            limit, warnings = _text_log_cut(path)
            for w in warnings:
                report.warn(w)
            if limit is not None:
                text = io.TextIOWrapper(io.BufferedReader(_Upto(path.open("rb"), limit)), encoding="utf-8")
                reader = _reader_for(suffix)(text)
            else:
                reader = _reader_for(suffix)(str(path), encoding="utf-8")
        else:
            reader = can.LogReader(str(path))
    except OSError as exc:
        raise LogReadError(f"cannot open ({exc.strerror or exc})") from None
    except ValueError as exc:
        raise LogReadError(f"not a log format python-can reads ({exc})") from None
    except Exception as exc:
        raise LogReadError(f"not a readable CAN log ({type(exc).__name__}: {exc})") from None
    with reader:
        messages = iter(reader)
        while True:
            try:
                msg = next(messages)
            except StopIteration:
                break
            except Exception as exc:
                raise LogReadError(f"not a readable CAN log ({type(exc).__name__}: {exc})") from None
            yield msg
    if suffix == ".blf":
        problem = _blf_problem(path, reader)
        if problem:
            report.warn(problem)


def _reader_for(suffix: str):
    """python-can's reader class for a suffix (what can.LogReader picks)."""
    from can.io.player import MESSAGE_READERS, _update_reader_plugins
    _update_reader_plugins()
    try:
        return MESSAGE_READERS[suffix]
    except KeyError:
        raise ValueError(f"no reader for {suffix!r} files") from None


def id_key(frame_id: int, extended: bool) -> str:
    """The id as candump writes it: 3 hex digits for 11 bits, 8 for 29 bits."""
    return f"{frame_id:08X}" if extended else f"{frame_id:03X}"


def frame_cost(frame: Frame, bitrate_bps: float, fd_bitrate_bps: float | None = None,
               exact: bool = True) -> tuple[int, float]:
    """(bits on the wire, bus time in s) of one frame."""
    if frame.fd:
        if frame.brs and fd_bitrate_bps is None:
            raise ValueError("CAN FD frame with bit rate switch: give the data-phase bit rate (fd_bitrate_bps)")
        data_bitrate_bps = fd_bitrate_bps if frame.brs else None
        if exact:
            arbitration, data_phase, duration_s = timing.fd_frame_bits(
                frame.frame_id, frame.data, frame.extended, frame.brs, nominal_bitrate_bps=bitrate_bps,
                data_bitrate_bps=data_bitrate_bps, esi=frame.esi)
            return arbitration + data_phase, duration_s
        arbitration, data_phase = timing.fd_worst_case_bits(len(frame.data), frame.extended, frame.brs)
        return arbitration + data_phase, timing.fd_worst_case_duration_s(
            len(frame.data), frame.extended, frame.brs, nominal_bitrate_bps=bitrate_bps,
            data_bitrate_bps=data_bitrate_bps)
    if exact:
        bits = timing.frame_bits(frame.frame_id, frame.data, frame.extended, frame.rtr, frame.dlc)
    else:
        timing.check_frame(frame.frame_id, 0 if frame.rtr else len(frame.data), frame.extended)
        bits = timing.worst_case_bits(0 if frame.rtr else len(frame.data), frame.extended)
    return bits, bits / bitrate_bps


def _frames_of(source, report: LogReport) -> tuple[Iterator[Frame], list[int]]:
    skipped = [0]

    def from_log() -> Iterator[Frame]:
        for msg in read_messages(source, report):
            if msg.is_error_frame:
                skipped[0] += 1
                continue
            yield frame_from_message(msg)

    def from_items() -> Iterator[Frame]:
        for item in source:
            if isinstance(item, can.Message):
                if item.is_error_frame:
                    skipped[0] += 1
                    continue
                yield frame_from_message(item)
            elif isinstance(item, Frame):
                yield item
            else:
                yield Frame(*item)

    return (from_log() if isinstance(source, (str, os.PathLike)) else from_items()), skipped


def _check_rate(name: str, value) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number of bit/s (got {value!r})") from None
    if not (value > 0 and value != float("inf")):
        raise ValueError(f"{name} must be > 0 bit/s and finite (got {value:g})")
    return value


class _Windows:
    """Bus time per fixed window of window_us, aligned to t0_us, streamed: a window is
    open only while a frame can still fall in it (REORDER_TOLERANCE_S behind the latest
    frame), then closed into the running peak (and the listed series). Memory: the open
    windows, whatever the span of the log."""

    def __init__(self, t0_us: int, window_s: float, listed: int = 0):
        self.t0_us = t0_us
        self.window_us = round(window_s * _US_PER_S)
        self.lag = max(int(math.ceil(REORDER_TOLERANCE_S * _US_PER_S / self.window_us)), 1)
        self.open: dict[int, float] = {}
        self.newest = None          # the largest window index seen
        self.closed_below = None    # every window below this index is closed
        self.peak_busy_s, self.peak_k = -1.0, 0
        self.listed = listed
        self.series: list[tuple[int, float]] = []
        self.not_listed = 0

    def add(self, t_us: int, busy_s: float) -> bool:
        """False for a frame too far out of time order (its window is closed)."""
        k = (t_us - self.t0_us) // self.window_us
        if self.closed_below is not None and k < self.closed_below:
            return False
        self.open[k] = self.open.get(k, 0.0) + busy_s
        if self.newest is None or k > self.newest:
            self.newest = k
            below = k - self.lag
            if self.closed_below is None or below > self.closed_below:
                self._close(lambda j: j < below)
                self.closed_below = below
        return True

    def _close(self, which) -> None:
        for j in sorted(j for j in self.open if which(j)):
            busy = self.open.pop(j)
            if busy > self.peak_busy_s:
                self.peak_busy_s, self.peak_k = busy, j
            if len(self.series) < self.listed:
                self.series.append((j, busy))
            elif self.listed:
                self.not_listed += 1

    def add_span(self, start_us: float, end_us: float) -> None:
        """Bus time from start_us to end_us, split over the windows it falls in (the
        carried load; spans come in time order, so none falls in a closed window)."""
        k = int((start_us - self.t0_us) // self.window_us)
        while True:
            lo = self.t0_us + k * self.window_us
            part = min(end_us, lo + self.window_us) - max(start_us, lo)
            if part > 0:
                self.add(lo, part / _US_PER_S)
            if end_us <= lo + self.window_us:
                break
            k += 1

    def finish(self) -> None:
        self._close(lambda j: True)


def busload(frames: Iterable | str | os.PathLike, bitrate_bps: float, fd_bitrate_bps: float | None = None,
            exact: bool = True) -> dict:
    """Load statistics of frames: a log path (any python-can format) or an iterable of
    Frame, (t_s, frame_id, data, extended[, ...]) tuples or can.Message, streamed (see
    the module docstring).

    Returns frames, fd_frames, error_frames_skipped, total_bits, busy_s, duration_s,
    t_first_s, load_pct_mean, load_pct_peak_10ms (+ _start_s), load_pct_peak_1s
    (+ _start_s) (offered), carried_pct_peak_10ms and carried_pct_peak_1s (carried, at
    most 100 %), load_pct_per_1s and load_pct_per_1s_start_s (the 1 s windows from the
    first frame that hold a frame), by_id {candump id: frames, bits, load_pct_mean},
    frames_out_of_order, warnings and truncated (a log cut off), and the settings used.
    """
    bitrate_bps = _check_rate("bitrate_bps", bitrate_bps)
    if fd_bitrate_bps is not None:
        fd_bitrate_bps = _check_rate("fd_bitrate_bps", fd_bitrate_bps)
    report = LogReport()
    source, skipped = _frames_of(frames, report)

    windows: dict[str, _Windows] = {}
    carried: dict[str, _Windows] = {}
    wire_free_us = 0.0
    by_id: dict[tuple[bool, int], list] = {}
    n_frames = total_bits = fd_frames = late = 0
    busy_total_s = 0.0
    first_us = end_s = None
    for i, frame in enumerate(source):
        try:
            bits, duration_s = frame_cost(frame, bitrate_bps, fd_bitrate_bps, exact)
        except ValueError as exc:
            raise ValueError(f"frame {i + 1} (t={frame.t_s:.6f} s, id {id_key(frame.frame_id, frame.extended)}): "
                             f"{exc}") from None
        if not math.isfinite(frame.t_s) or abs(frame.t_s) > MAX_TIMESTAMP_S:
            raise ValueError(f"frame {i + 1} (id {id_key(frame.frame_id, frame.extended)}): timestamp "
                             f"{frame.t_s} is not a number of seconds within +-{MAX_TIMESTAMP_S:.0e} s (the "
                             "microsecond a log resolves needs a float that still tells microseconds apart)")
        t_us = round(frame.t_s * _US_PER_S)
        if not windows:
            windows = {name: _Windows(t_us, w, MAX_LISTED_WINDOWS if name == "1s" else 0)
                       for name, w in WINDOWS_S.items()}
            carried = {name: _Windows(t_us, w) for name, w in WINDOWS_S.items()}
            wire_free_us = float(t_us)
        in_window = [w.add(t_us, duration_s) for w in windows.values()]
        # the wire: this frame starts when it is stamped or when the one before ended
        start_us = max(float(t_us), wire_free_us)
        wire_free_us = start_us + duration_s * _US_PER_S
        for w in carried.values():
            w.add_span(start_us, wire_free_us)
        late += not all(in_window)
        n_frames += 1
        busy_total_s += duration_s
        total_bits += bits
        fd_frames += frame.fd
        first_us = t_us if first_us is None else min(first_us, t_us)
        end_s = frame.t_s + duration_s if end_s is None else max(end_s, frame.t_s + duration_s)
        entry = by_id.setdefault((frame.extended, frame.frame_id), [0, 0, 0.0])
        entry[0] += 1
        entry[1] += bits
        entry[2] += duration_s

    warnings = list(report.warnings)
    if late:
        warnings.append(f"{late} frame{'s' if late != 1 else ''} stamped more than {REORDER_TOLERANCE_S:g} s before "
                        "a frame read earlier (the log is out of time order): counted in the totals and per id, "
                        "in no window")
    result = {
        "frames": n_frames,
        "fd_frames": fd_frames,
        "error_frames_skipped": skipped[0],
        "bitrate_bps": bitrate_bps,
        "fd_bitrate_bps": fd_bitrate_bps,
        "stuffing": "exact" if exact else "worst-case",
        "total_bits": total_bits,
        "busy_s": float(busy_total_s),
        "frames_out_of_order": late,
        "warnings": warnings,
        "truncated": report.truncated,
    }
    if not n_frames:
        return result | {"duration_s": 0.0, "t_first_s": None, "load_pct_mean": 0.0,
                         "load_pct_peak_10ms": 0.0, "load_pct_peak_10ms_start_s": None,
                         "load_pct_peak_1s": 0.0, "load_pct_peak_1s_start_s": None,
                         "carried_pct_peak_10ms": 0.0, "carried_pct_peak_1s": 0.0,
                         "load_pct_per_1s": [], "load_pct_per_1s_start_s": [], "by_id": {}}

    t_first_s = first_us / _US_PER_S
    duration_s = end_s - t_first_s
    result |= {"duration_s": duration_s, "t_first_s": t_first_s,
               "load_pct_mean": 100.0 * busy_total_s / duration_s}
    for name, w in windows.items():
        w.finish()
        window_s = WINDOWS_S[name]
        t0_s = w.t0_us / _US_PER_S
        result[f"load_pct_peak_{name}"] = 100.0 * w.peak_busy_s / window_s
        result[f"load_pct_peak_{name}_start_s"] = t0_s + w.peak_k * window_s
        if name == "1s":
            result["load_pct_per_1s"] = [100.0 * b / window_s for _, b in w.series]
            result["load_pct_per_1s_start_s"] = [t0_s + k * window_s for k, _ in w.series]
            if w.not_listed:
                result["warnings"].append(f"{w.not_listed} more 1 s windows with frames are not listed "
                                          f"(at most {MAX_LISTED_WINDOWS})")
    for name, w in carried.items():
        w.finish()
        # the split shares add up a microsecond's rounding over 100 %: none is carried
        result[f"carried_pct_peak_{name}"] = min(100.0 * w.peak_busy_s / WINDOWS_S[name], 100.0)
    result["by_id"] = {id_key(fid, ext): {"frames": n, "bits": b, "load_pct_mean": 100.0 * s / duration_s}
                       for (ext, fid), (n, b, s) in sorted(by_id.items())}
    return result
