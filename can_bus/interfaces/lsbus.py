"""`lsbus`: the network side of one FMI-LS-BUS 1.0 CAN terminal, as a python-can bus.

An FMI 3.0 ECU FMU carries its CAN traffic in two Binary variables, each holding a
buffer of LS-BUS operations (can_bus.lsbus_can): Tx_Data, read by the importer after
the Tx clock ticks, and Rx_Data, set by the importer together with the Rx clock at an
event time. This bus sits between those buffers and an unchanged python-can user (the
ECU); it makes no FMI calls itself, the FMU shim calls it:

    at the start:     bus.configure(baud_rate_bps, ...)  (the node's Configuration)
    after a step:     if bus.tx_clock_due(): GetClock(Tx_Clock) -> true once,
                                             GetBinary(Tx_Data) -> bus.take_tx()
    at an Rx event:   bus.deliver(rx_data, t_s)          (in UpdateDiscreteStates)
    the ECU, as ever: bus.send(msg), bus.recv(0)

The model:

- Time. There is no wall clock anywhere. LS-BUS operations carry no timestamp: they
  happen at the time of the clock tick that moves their buffer. A received frame is
  stamped with the event time given to deliver() (simulation time, seconds); the
  timestamp of a message handed to send() is ignored, the frame goes out at the next
  Tx tick. Event times must be finite and may not go back (equal ones are fine: two
  Rx events at one instant of super-dense time).
- Nothing arrives between calls: the FMU is stepped and only deliver() fills the
  receive queue, so waiting in recv() could never bring a frame. recv() therefore never
  waits, whatever its timeout (None included, which in python-can would block forever
  and here would hang the ECU's step), and iterating over the bus drains the frames
  queued now and then stops instead of polling forever.
- Sending. send() checks the frame as an LS-BUS receiver would (lsbus_can.encode) and
  appends one CanTransmit (CanFdTransmit for msg.is_fd) to the pending Tx buffer; a
  frame LS-BUS cannot carry raises can.CanOperationError naming the field. A classic
  remote frame goes out without its DLC: LS-BUS 1.0 has no field for it.
- Configuration. The network FMUs configure the bus simulation (FMI-LS-BUS
  4_4_1_can.adoc, "Configuration of Bus Simulation"): configure() puts this node's
  Configuration operations (its baud rates; for a CAN FD terminal both the CAN and the
  CAN FD rate, which the standard makes "shall"; the arbitration-lost behaviour) into
  the pending Tx buffer, before any frame when called first.
- Notifications. Without bus_notifications (the LS-BUS BusNotifications parameter
  false) a frame counts as confirmed once the importer has taken it, and Confirm,
  ArbitrationLost and BusError received are ignored (counted only: the standard says a
  node that does not expect them "shall ignore them", no warning). With it, every sent
  frame awaits the bus simulation's verdict: Confirm clears the oldest awaiting frame of
  that id; ArbitrationLost means the bus discarded it (DISCARD_AND_NOTIFY, whatever this
  node configured), so the node transmits it again itself: it goes into the pending Tx
  buffer once more and keeps awaiting; a BusError with is_sender clears it as not
  delivered. These operations carry no IDE bit, so an 11-bit and a 29-bit frame of the
  same number are one id to them.
- Receiving. deliver() never raises on bus data. A corrupt operation (a decode fault,
  or an unknown opCode, lsbus_can.Decoded.skipped) is answered as the standard's
  Format Error asks (4____network_abstraction.adoc, "Format Error"): a FormatError
  operation carrying the corrupt operation's bytes goes into the pending Tx buffer.
  Configuration and Status received are ignored (they are the bus simulation's to
  consume), and so is Wakeup (this node has no sleep state to wake from). Frames this
  node cannot take (CAN FD on a classic bus, CAN XL, which python-can has no message
  for) are counted; every problem's text is kept (the last RECENT_PROBLEMS). Frames the
  acceptance filters (python-can's can_filters / set_filters) do not admit are dropped
  on arrival and counted, as a controller's filter would drop them.
"""

from __future__ import annotations

import math
import numbers
import re
from collections import deque

from can import BusABC, BusState, CanOperationError, CanProtocol, Message

from .. import lsbus_can as ls

__all__ = ["LsBusCanBus", "RECENT_PROBLEMS"]

# enough to see what went wrong in a bad step without letting a flood of malformed
# buffers grow the ECU's memory
RECENT_PROBLEMS = 20

# lsbus_can.decode names the operation of every fault by its byte offset
_FAULT_OFFSET = re.compile(r"offset (\d+):")
# a Format Error's dataLength is a u16
_FORMAT_ERROR_MAX_BYTES = 0xFFFF
_NOTIFICATIONS = (ls.Confirm, ls.ArbitrationLost, ls.BusError)


def _id_text(msg) -> str:
    # an error text must not fail on the id it complains about
    value = getattr(msg, "arbitration_id", None)
    return f"0x{value:X}" if isinstance(value, int) else repr(value)


def _count(table: dict, key) -> None:
    table[key] = table.get(key, 0) + 1


def _operation_bytes(buffer: bytes, offset: int) -> bytes:
    """The bytes of the operation at offset: as far as its length field frames it, or
    the rest of the buffer where that field is unusable (decoding stopped there)."""
    left = len(buffer) - offset
    if left >= ls.HEADER_BYTES:
        length = int.from_bytes(buffer[offset + 4:offset + 8], "little")
        if ls.HEADER_BYTES <= length <= left:
            return bytes(buffer[offset:offset + length])
    return bytes(buffer[offset:])


class LsBusCanBus(BusABC):
    """One LS-BUS CAN terminal. channel names it in channel_info and in the `channel` of
    the messages it receives; fd: the terminal is CAN FD capable (else FD frames are
    refused on send and dropped on receipt); bus_notifications: the bus simulation
    answers every Transmit with Confirm / ArbitrationLost / BusError."""

    def __init__(self, channel="lsbus", *, fd: bool = False, bus_notifications: bool = False,
                 can_filters=None, **kwargs):
        self.channel = channel
        self.fd = bool(fd)
        self.bus_notifications = bool(bus_notifications)
        self.channel_info = (f"lsbus {channel} ({'CAN FD' if self.fd else 'classic CAN'}, "
                             f"bus notifications {'on' if self.bus_notifications else 'off'})")
        self._can_protocol = CanProtocol.CAN_FD if self.fd else CanProtocol.CAN_20
        self._tx = bytearray()
        self._tx_frames = 0
        self._rx: deque[Message] = deque()
        # frames sent and not yet answered, oldest first (bus_notifications only)
        self._awaiting: deque[Message] = deque()
        self._last_t_s: float | None = None
        # this node's own configuration (configure()); None: not configured
        self.baud_rate_bps: int | None = None
        self.fd_baud_rate_bps: int | None = None
        self.xl_baud_rate_bps: int | None = None
        self.arbitration_lost_behavior: int | None = None
        self._sent = 0
        self._retransmitted = 0
        self._format_errors_sent = 0
        self._notifications_ignored = 0
        self._ignored_ops: dict[str, int] = {}
        self._delivered = 0
        self._buffers = 0
        self._dropped_by_filter = 0
        self._rejected = 0
        self._confirmed = 0
        self._not_delivered = 0
        self._unexpected_confirms = 0
        self._unmatched_notifications = 0
        self._arbitration_lost_by_id: dict[int, int] = {}
        self._bus_errors_by_id: dict[int, int] = {}
        self._bus_errors_by_code: dict[int, int] = {}
        self._decode_errors = 0
        self._skipped_ops = 0
        self._format_errors_received = 0
        self._wakeups = 0
        self._problems: deque[str] = deque(maxlen=RECENT_PROBLEMS)
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)

    # ------------------------------------------------------------------ python-can side

    @property
    def state(self) -> BusState:
        """ACTIVE: this node keeps no fault-confinement counters (Bus Errors are
        counted only), and a Status received is the bus simulation's to consume, which
        a node ignores."""
        return BusState.ACTIVE

    @state.setter
    def state(self, new_state: BusState) -> None:
        # a controller's state follows from the bus, not from its user
        raise NotImplementedError("lsbus: the bus state cannot be set")

    def _check_open(self) -> None:
        if self._is_shutdown:
            raise CanOperationError(f"lsbus {self.channel}: the bus is shut down")

    def send(self, msg: Message, timeout: float | None = None) -> None:
        """Append msg as one Transmit operation to the pending Tx buffer. Never blocks
        (timeout is ignored: the buffer has no limit, the importer takes it after the
        step). can.CanOperationError, naming the field, for a frame LS-BUS cannot carry
        or this bus may not send; nothing is appended then."""
        self._check_open()
        op = self._operation(msg)
        try:
            encoded = ls.encode(op)
        except ValueError as exc:
            raise CanOperationError(f"lsbus {self.channel}: cannot send {_id_text(msg)}: {exc}") from exc
        self._tx += encoded
        self._tx_frames += 1
        self._sent += 1
        if self.bus_notifications:
            # kept as sent, for a retransmission after ArbitrationLost
            self._awaiting.append((op.id, encoded))

    def configure(self, baud_rate_bps: int, *, fd_baud_rate_bps: int | None = None,
                  arbitration_lost_behavior: int | None = ls.ARBITRATION_LOST_BUFFER_AND_RETRANSMIT) -> None:
        """Append this node's Configuration operations to the pending Tx buffer, in the
        order CAN_BAUDRATE, CAN_FD_BAUDRATE (fd_baud_rate_bps; required on a CAN FD
        terminal, refused on a classic one), ARBITRATION_LOST_BEHAVIOR (lsbus_can
        ARBITRATION_LOST_*; None: left to the bus simulation's default). Rates in bit/s.
        ValueError naming the argument for what the operations cannot carry; nothing is
        appended then."""
        self._check_open()
        if self.fd and fd_baud_rate_bps is None:
            raise ValueError("fd_baud_rate_bps: a CAN FD terminal configures its CAN FD rate too "
                             "(FMI-LS-BUS: both rates shall be configured in a CAN FD scenario)")
        if not self.fd and fd_baud_rate_bps is not None:
            raise ValueError("fd_baud_rate_bps: this terminal is classic CAN (built without fd=True)")
        ops = [ls.BaudRateConfiguration(ls.CONFIG_CAN_BAUDRATE, baud_rate_bps)]
        if fd_baud_rate_bps is not None:
            ops.append(ls.BaudRateConfiguration(ls.CONFIG_CANFD_BAUDRATE, fd_baud_rate_bps))
        if arbitration_lost_behavior is not None:
            ops.append(ls.ArbitrationLostConfiguration(arbitration_lost_behavior))
        self._tx += ls.encode_all(ops)   # ValueError before anything is appended
        self.baud_rate_bps = baud_rate_bps
        self.fd_baud_rate_bps = fd_baud_rate_bps
        self.arbitration_lost_behavior = arbitration_lost_behavior

    def _operation(self, msg: Message):
        """The Transmit operation of msg; CanOperationError for what lsbus_can.encode does
        not check itself (it checks ids, lengths, flags and a remote frame's data)."""
        where = f"lsbus {self.channel}: cannot send"
        if not isinstance(msg, Message):
            raise CanOperationError(f"{where} a {type(msg).__name__}: msg must be a can.Message")
        if msg.is_error_frame:
            raise CanOperationError(f"{where}: is_error_frame is set, an error frame is no Transmit operation")
        try:
            data = bytes(msg.data if msg.data is not None else b"")
        except (TypeError, ValueError) as exc:
            raise CanOperationError(f"{where}: data must be bytes ({exc})") from exc
        # python-can's dlc is the data length (also for FD); one that disagrees would be
        # silently rewritten by the wire, the ECU is told instead
        if not msg.is_remote_frame and msg.dlc != len(data):
            raise CanOperationError(f"{where} {_id_text(msg)}: dlc {msg.dlc} disagrees "
                                    f"with its {len(data)} data bytes")
        ide = bool(msg.is_extended_id)
        if msg.is_fd:
            if not self.fd:
                raise CanOperationError(f"{where} {_id_text(msg)}: is_fd is set on a classic "
                                        "CAN bus (built without fd=True)")
            if msg.is_remote_frame:
                raise CanOperationError(f"{where} {_id_text(msg)}: is_remote_frame is set on a "
                                        "CAN FD frame, CAN FD has no remote frames")
            return ls.CanFdTransmit(msg.arbitration_id, ide, bool(msg.bitrate_switch),
                                    bool(msg.error_state_indicator), data)
        for flag in ("bitrate_switch", "error_state_indicator"):
            if getattr(msg, flag):
                raise CanOperationError(f"{where} {_id_text(msg)}: {flag} is set on a classic "
                                        "(is_fd False) frame")
        return ls.CanTransmit(msg.arbitration_id, ide, bool(msg.is_remote_frame), data)

    def _recv_internal(self, timeout):
        """(the oldest queued frame or None, True: filtered on arrival). Never waits,
        whatever timeout: the FMU is stepped and only deliver() fills the queue, which
        cannot happen while the ECU is inside this call."""
        self._check_open()
        if self._rx:
            return self._rx.popleft(), True
        return None, True

    def recv(self, timeout: float | None = None) -> Message | None:
        """The oldest frame delivered and not received yet, else None at once, whatever
        timeout (see _recv_internal; python-can's recv would spin until a wall-clock
        timeout passed, or for ever with None)."""
        return super().recv(0.0)

    def __iter__(self):
        """The frames queued now, oldest first; ends when the queue is empty (python-can's
        iterator polls for ever, which would never end a step)."""
        while True:
            msg = self.recv(0.0)
            if msg is None:
                return
            yield msg

    def _apply_filters(self, filters) -> None:
        """Applied on arrival, as a controller's acceptance filter: frames queued already
        that the new filters do not admit are dropped and counted, as if filtered then."""
        for f in filters or ():
            if not isinstance(f, dict) or not isinstance(f.get("can_id"), int) \
                    or not isinstance(f.get("can_mask"), int):
                raise ValueError(f"lsbus: a filter is a dict with int can_id and can_mask, got {f!r}")
        kept = deque(m for m in self._rx if self._matches_filters(m))
        self._dropped_by_filter += len(self._rx) - len(kept)
        self._rx = kept

    def _send_periodic_internal(self, *args, **kwargs):
        # python-can's periodic tasks are wall-clock threads; this bus has only event times
        raise CanOperationError("lsbus: periodic sending needs a wall clock; send from the ECU's step")

    def shutdown(self) -> None:
        """After it, send, recv and deliver raise can.CanOperationError; a Tx buffer still
        pending can be taken (those frames were accepted before)."""
        super().shutdown()

    # ------------------------------------------------------------------ FMU side

    def tx_clock_due(self) -> bool:
        """Whether a Tx buffer is pending (frames, Configuration, Format Error answers):
        the Tx clock ticks after this step."""
        return bool(self._tx)

    def take_tx(self) -> bytes:
        """The pending Tx buffer (Tx_Data), cleared; b"" with nothing pending."""
        buffer = bytes(self._tx)
        if not self.bus_notifications:
            self._confirmed += self._tx_frames
        self._tx.clear()
        self._tx_frames = 0
        return buffer

    def deliver(self, buffer: bytes, t_s: float) -> None:
        """An Rx buffer (Rx_Data) at event time t_s [s, simulation time]. Never raises on
        the buffer's contents; ValueError for a t_s that is not finite or before the last
        delivery's, TypeError for a buffer that is no bytes (caller bugs: nothing is
        taken then); can.CanOperationError after shutdown."""
        self._check_open()
        if not isinstance(buffer, (bytes, bytearray, memoryview)):
            raise TypeError(f"lsbus: buffer must be bytes, got {type(buffer).__name__}")
        if isinstance(t_s, bool) or not isinstance(t_s, numbers.Real) or not math.isfinite(t_s):
            raise ValueError(f"lsbus: event time t_s must be a finite number of seconds, got {t_s!r}")
        t_s = float(t_s)
        if self._last_t_s is not None and t_s < self._last_t_s:
            raise ValueError(f"lsbus: event time cannot go back ({t_s} s < {self._last_t_s} s, the last delivery)")
        self._last_t_s = t_s
        self._buffers += 1
        buffer = bytes(buffer)
        decoded = ls.decode(buffer)
        for op in decoded.operations:
            try:
                self._take(op, t_s)
            except (TypeError, ValueError, OverflowError) as exc:
                # decode() vouches for every field, so this is this module's slip; it is
                # no reason to crash the ECU
                self._problem(t_s, f"{type(op).__name__} not taken: {exc}")
                self._decode_errors += 1
        self._decode_errors += len(decoded.errors)
        self._skipped_ops += len(decoded.skipped)
        corrupt = []   # (offset or None, text), answered in buffer order
        for text in decoded.errors:
            match = _FAULT_OFFSET.match(text)
            corrupt.append((int(match.group(1)) if match else None, text))
        for offset, op_code in decoded.skipped:
            corrupt.append((offset, f"offset {offset}: unknown opCode 0x{op_code:X} skipped"))
        for offset, text in sorted(corrupt, key=lambda c: -1 if c[0] is None else c[0]):
            answered = offset is not None and self._answer_corrupt(buffer, offset)
            self._problem(t_s, text + ("; answered with a Format Error" if answered else ""))

    def _answer_corrupt(self, buffer: bytes, offset: int) -> bool:
        """A Format Error carrying the operation at offset into the pending Tx buffer
        (its first 65535 bytes: dataLength is a u16); whether one went."""
        if self._is_shutdown:
            return False
        data = _operation_bytes(buffer, offset)[:_FORMAT_ERROR_MAX_BYTES]
        self._tx += ls.encode(ls.FormatError(data))
        self._format_errors_sent += 1
        return True

    def _problem(self, t_s: float, text: str) -> None:
        self._problems.append(f"t={t_s!r} s: {text}")

    def _take(self, op, t_s: float) -> None:
        if isinstance(op, (ls.CanTransmit, ls.CanFdTransmit)):
            fd = isinstance(op, ls.CanFdTransmit)
            if fd and not self.fd:
                # a classic controller cannot read an FD frame
                self._rejected += 1
                self._problem(t_s, f"CAN FD frame 0x{op.id:X} dropped: the bus was built without fd=True")
                return
            msg = Message(timestamp=t_s, arbitration_id=op.id, is_extended_id=op.ide,
                          is_remote_frame=not fd and op.rtr, is_fd=fd,
                          bitrate_switch=fd and op.brs, error_state_indicator=fd and op.esi,
                          data=op.data, channel=self.channel, is_rx=True, check=True)
            if not self._matches_filters(msg):
                self._dropped_by_filter += 1
                return
            self._rx.append(msg)
            self._delivered += 1
        elif isinstance(op, ls.CanXlTransmit):
            self._rejected += 1
            self._problem(t_s, f"CAN XL frame 0x{op.id:X} dropped: python-can has no CAN XL message")
        elif isinstance(op, _NOTIFICATIONS) and not self.bus_notifications:
            # FMI-LS-BUS: a node not expecting notifications "shall ignore them", no warning
            self._notifications_ignored += 1
        elif isinstance(op, ls.Confirm):
            if self._settle(op.id):
                self._confirmed += 1
            else:
                self._unexpected_confirms += 1
        elif isinstance(op, ls.ArbitrationLost):
            _count(self._arbitration_lost_by_id, op.id)
            self._retransmit(op.id)
        elif isinstance(op, ls.BusError):
            _count(self._bus_errors_by_id, op.id)
            _count(self._bus_errors_by_code, op.error_code)
            if op.is_sender:
                self._not_sent(op.id)
        elif isinstance(op, ls.FormatError):
            # the peer could not read something this node sent
            self._format_errors_received += 1
            self._problem(t_s, f"the bus reported a Format Error ({len(op.data)} bytes of it)")
        elif isinstance(op, ls.Wakeup):
            # no sleep state here: a node without wake-up may ignore it
            self._wakeups += 1
        else:
            # Configuration, Status: the bus simulation consumes them, a node "shall ignore" them
            _count(self._ignored_ops, type(op).__name__)

    def _oldest(self, frame_id: int) -> int | None:
        """The index of the oldest frame of frame_id awaiting an answer, None: none."""
        return next((i for i, (fid, _) in enumerate(self._awaiting) if fid == frame_id), None)

    def _settle(self, frame_id: int) -> bool:
        """Remove the oldest frame of frame_id awaiting an answer; whether there was one."""
        i = self._oldest(frame_id)
        if i is None:
            return False
        del self._awaiting[i]
        return True

    def _retransmit(self, frame_id: int) -> None:
        """The bus discarded the oldest awaiting frame of frame_id: it goes into the pending
        Tx buffer again, as sent, and still awaits its answer."""
        i = self._oldest(frame_id)
        if i is None or self._is_shutdown:
            self._unmatched_notifications += 1
            return
        self._tx += self._awaiting[i][1]
        self._tx_frames += 1
        self._retransmitted += 1

    def _not_sent(self, frame_id: int) -> None:
        if self._settle(frame_id):
            self._not_delivered += 1
        else:
            self._unmatched_notifications += 1

    # ------------------------------------------------------------------ reporting

    def awaiting(self) -> dict[int, int]:
        """id -> frames of it awaiting an answer, ids in the order their oldest was sent."""
        out: dict[int, int] = {}
        for fid, _ in self._awaiting:
            _count(out, fid)
        return out

    def configuration(self) -> dict:
        """This node's configuration as configure() sent it (None: not set): rates
        [bit/s] and lsbus_can.ARBITRATION_LOST_* behaviour."""
        return {"baud_rate_bps": self.baud_rate_bps, "fd_baud_rate_bps": self.fd_baud_rate_bps,
                "xl_baud_rate_bps": self.xl_baud_rate_bps,
                "arbitration_lost_behavior": self.arbitration_lost_behavior}

    def stats(self) -> dict:
        """Counters since the bus was built (frames unless named otherwise); copies."""
        return {
            "frames_sent": self._sent,                    # send() calls taken
            "retransmitted": self._retransmitted,         # again after ArbitrationLost
            "tx_frames_pending": self._tx_frames,
            "buffers_delivered": self._buffers,
            "frames_delivered": self._delivered,          # queued for recv()
            "dropped_by_filter": self._dropped_by_filter,
            "frames_rejected": self._rejected,            # FD on a classic bus, CAN XL
            "confirmed": self._confirmed,
            "awaiting": len(self._awaiting),
            "awaiting_by_id": self.awaiting(),
            "not_delivered": self._not_delivered,         # sender BusError
            "unexpected_confirms": self._unexpected_confirms,
            "unmatched_notifications": self._unmatched_notifications,
            "notifications_ignored": self._notifications_ignored,   # bus_notifications off
            "arbitration_lost_by_id": dict(self._arbitration_lost_by_id),
            "bus_errors_by_id": dict(self._bus_errors_by_id),
            "bus_errors_by_code": dict(self._bus_errors_by_code),
            "decode_errors": self._decode_errors,
            "skipped_ops": self._skipped_ops,
            "format_errors_received": self._format_errors_received,
            "format_errors_sent": self._format_errors_sent,
            "wakeups": self._wakeups,
            "ignored_ops": dict(self._ignored_ops),      # Configuration, Status received
            "last_delivery_s": self._last_t_s,
            "configuration": self.configuration(),
            "recent_problems": tuple(self._problems),
        }
