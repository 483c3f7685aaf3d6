"""FMI 3.0 co-simulation slave of the FMI-LS-BUS CAN *bus simulation* FMU: N nodes, one
network terminal each (NodeK, see fmu_setm.fmi.lsbus.bus), the medium this package's
simulated bus (can_bus.interfaces.simbus: per-node FIFO TX queues, lowest id wins
arbitration, exact stuffed frame length by can_bus.timing, delivery at end of frame).

What the bus does with each operation a node K sends (in NodeK.Rx_Data, at the event
time t of its Rx_Clock):

    operation                      what the bus does
    CAN Transmit, CAN FD Transmit  queued at node K at t; on the wire when it wins
                                   arbitration, for its exact stuffed bit time at node K's
                                   rates; at its end of frame the others get the frame and
                                   K a Confirm (none if every other node is BUS_OFF; a
                                   BUS_OFF node gets no frame). Refused (frames_rejected)
                                   while K is BUS_OFF, or when it cannot go on a wire or
                                   K's queue is full
    CAN XL Transmit                refused (frames_rejected): a CAN / CAN FD bus
    Configuration CAN_BAUDRATE,    node K's frames from then on are timed at that nominal
      CAN_FD_BAUDRATE              (data-phase) rate; before K configures, the parameters
                                   bitrate_bps (data_bitrate_bps). Two nodes configuring
                                   different rates cannot share a wire: fmi3Error naming both
    Configuration CAN_XL_BAUDRATE  ignored (logged)
    Configuration                  BUFFER_AND_RETRANSMIT (the default): a frame of K that
      ARBITRATION_LOST_BEHAVIOR    loses arbitration stays queued and competes again;
                                   DISCARD_AND_NOTIFY: it is dropped (arbitration_lost) and
                                   K gets Arbitration Lost(id) at the time the arbitration
                                   was decided (the winner's start)
    Status                         ERROR_ACTIVE (the default); ERROR_PASSIVE: in arbitration
                                   every frame of an error-active node goes before K's;
                                   BUS_OFF: K's queued frames are dropped and its Transmits
                                   refused (frames_rejected), K is given no frames
    Wakeup                         every other node gets a Wakeup, at t
    a corrupt operation (a fault   K gets a Format Error at t whose data are that
      or an unknown opCode)        operation's bytes (for a tail no length frames, the
                                   rest of the buffer); counted in decode_errors; the
                                   buffer's other operations are taken
    Format Error                   logged (K could not read something the bus sent)
    Confirm, Arbitration Lost,     ignored: operations of a bus simulation, not of a node
      Bus Error

Every NodeK terminal carries the nested Configuration terminal with NodeK.BusNotifications
(output, constant, true): this bus always sends Confirm (and Arbitration Lost to the
nodes that ask for it).

    Event Mode at t:  SetClock(NodeK.Rx_Clock) + SetBinary(NodeK.Rx_Data): the operations
                      are taken as above.
                      Tx clocks the importer set active (at the announced time): the frames
                      whose end of frame is <= t are delivered; GetBinary(NodeK.Tx_Data)
                      gives node K, in time order, a Confirm for each of its own frames, a
                      CanTransmit / CanFdTransmit for each frame of another node and the
                      notifications due (Arbitration Lost, Format Error, Wakeup).
                      After UpdateDiscreteStates, fmi3GetIntervalDecimal(NodeK.Tx_Clock) is the
                      time from t to the next tick: the next end of frame, the next
                      arbitration that drops a frame, or 0 when a notification is due now
                      (fmi3IntervalChanged once per new announcement, and again for a clock
                      that ticked before it, then fmi3IntervalUnchanged;
                      fmi3IntervalNotYetKnown with nothing pending).
    DoStep(t, h):     only time moves; eventHandlingNeeded when an announced tick falls
                      in (t, t + h].
"""

from __future__ import annotations

import struct
import uuid

from can import Message

from fmu_setm.can_bus import lsbus_can as ls
from fmu_setm.can_bus.interfaces.simbus import SimBus, SimChannel
from fmu_setm.fmi.fmi3.slave import (EVENT, INTERVAL_CHANGED, INTERVAL_NOT_YET_KNOWN, INTERVAL_UNCHANGED,
                                     Fmi3Error, Fmi3Slave)
from fmu_setm.fmi.lsbus.bus import node_terminal, variables
from fmu_setm.fmi.lsbus.terminal import member_name

_INT32_SPAN = 1 << 32
TX_QUEUE_DEPTH = 256
# an importer's t_prev + interval may miss the end of frame by rounding: a Tx clock set
# this close before it still delivers the frame
TIME_EPS_S = 1e-9
LOG_FIRST = 10
# a Format Error's dataLength is a u16: a longer corrupt tail is cut to its first bytes
FORMAT_ERROR_MAX_BYTES = 0xFFFF
_HEADER = struct.Struct("<II")
_RATE_NAMES = {ls.CONFIG_CAN_BAUDRATE: "CAN_BAUDRATE", ls.CONFIG_CANFD_BAUDRATE: "CAN_FD_BAUDRATE"}


def int32(value: int) -> int:
    value %= _INT32_SPAN
    return value - _INT32_SPAN if value >= 1 << 31 else value


def corrupt_operations(buffer: bytes, decoded: ls.Decoded) -> list[bytes]:
    """The bytes of every operation of buffer that decode() could not take (a fault, an
    unknown opCode), in buffer order; where no usable length frames it, the rest of the
    buffer. decode() names each fault's operation by its offset ("offset N: ...")."""
    offsets = {int(text.split(":", 1)[0].split()[1]) for text in decoded.errors}
    offsets.update(offset for offset, _ in decoded.skipped)
    out = []
    for offset in sorted(offsets):
        left = len(buffer) - offset
        end = len(buffer)
        if left >= ls.HEADER_BYTES:
            _, length = _HEADER.unpack_from(buffer, offset)
            if ls.HEADER_BYTES <= length <= left:
                end = offset + length
        out.append(bytes(buffer[offset:end]))
    return out


class BusFmi3(Fmi3Slave):
    """The CAN bus simulation. Subclassed by model_class."""

    DESCRIPTION = ("CAN bus simulation (FMI-LS-BUS 1.0): arbitration by identifier, exact frame "
                   "timing at each node's configured rate, Confirm to the sender and the frame to every "
                   "other node; Arbitration Lost, Status, Wakeup and Format Error as the standard says")
    N_NODES = 0

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.vr = {v.name: v.value_reference for v in self.VARIABLES}
        n = self.N_NODES
        self.rx_data_vr = [self.vr[member_name("Rx_Data", node_terminal(k))] for k in range(1, n + 1)]
        self.rx_clock_vr = [self.vr[member_name("Rx_Clock", node_terminal(k))] for k in range(1, n + 1)]
        self.tx_data_vr = [self.vr[member_name("Tx_Data", node_terminal(k))] for k in range(1, n + 1)]
        self.tx_clock_vr = [self.vr[member_name("Tx_Clock", node_terminal(k))] for k in range(1, n + 1)]
        self._node_of_rx_data = {vr: i for i, vr in enumerate(self.rx_data_vr)}
        self._node_of_tx_data = {vr: i for i, vr in enumerate(self.tx_data_vr)}
        self._node_of_tx_clock = {vr: i for i, vr in enumerate(self.tx_clock_vr)}
        self._sim = None
        self._clear_state()

    def _clear_state(self):
        n = self.N_NODES
        self._nodes = []
        self._channel = None
        self._seen = 0
        self._outbox = [[] for _ in range(n)]
        self._rx_set = [False] * n
        self._tx_taken = [None] * n
        self._announced_s = None
        self._changed = set()
        self._decode_errors = 0
        self._rejected = 0
        self._lost_seen = 0
        # notifications of the Rx buffers of this settle: (node, operation)
        self._notes = []
        # notifications went into the outboxes since the Tx clocks last ticked: they are
        # due now (once: a terminal the importer never ticks keeps them, as it keeps frames)
        self._notify_now = False
        # what each node configured (None: not yet, the bus's parameters apply)
        self._rate = [None] * n
        self._fd_rate = [None] * n
        self._status = [ls.STATUS_ERROR_ACTIVE] * n

    # ---- helpers ---------------------------------------------------------------------

    def _put(self, name, value):
        self.values[self.vr[name]] = value

    def _open(self):
        self._close()
        bitrate = int(self.values[self.vr["bitrate_bps"]])
        data_bitrate = int(self.values[self.vr["data_bitrate_bps"]])
        if bitrate <= 0 or data_bitrate <= 0:
            raise Fmi3Error(f"bitrate_bps and data_bitrate_bps must be > 0, got {bitrate}, {data_bitrate}")
        self._channel = f"fmu_setm_bus3-{uuid.uuid4().hex}"
        try:
            self._nodes = [SimBus(channel=self._channel, bitrate=bitrate, data_bitrate=data_bitrate,
                                  node_name=node_terminal(k), tx_queue_depth=TX_QUEUE_DEPTH, clock="sim")
                           for k in range(1, self.N_NODES + 1)]
        except ValueError as err:
            raise Fmi3Error(f"bus: {err}") from None
        self._sim = SimChannel.get(self._channel)
        self._sim.advance(self.time_s)

    def _close(self):
        for node in self._nodes:
            node.shutdown()
        if self._channel is not None:
            SimChannel.discard(self._channel)
        self._sim = None
        self._clear_state()

    def _queue(self, i: int, buffer: bytes, t_s: float):
        buffer = bytes(buffer)
        decoded = ls.decode(buffer)
        name = node_terminal(i + 1)
        if decoded.errors or decoded.skipped:
            corrupt = corrupt_operations(buffer, decoded)
            self._decode_errors += len(corrupt)
            faults = list(decoded.errors) + [f"offset {o}: unknown opCode 0x{c:X}" for o, c in decoded.skipped]
            self.log(f"t={t_s!r}: {len(corrupt)} corrupt operation(s) in {name}.Rx_Data ({len(buffer)} bytes), "
                     "answered with Format Error, its other operations are taken: "
                     + "; ".join(faults[:LOG_FIRST]), "logStatusWarning", 1)
            self._notes.extend((i, ls.FormatError(b[:FORMAT_ERROR_MAX_BYTES])) for b in corrupt)
        node = self._nodes[i]
        sim = self._sim
        before = sum(sim.stats.rejected_by_kind.values()) + sum(sim.stats.drops.values())
        for op in decoded.operations:
            if isinstance(op, (ls.CanTransmit, ls.CanFdTransmit, ls.CanXlTransmit)) \
                    and self._status[i] == ls.STATUS_BUS_OFF:
                # a bus-off controller does not transmit (FMI-LS-BUS: it shall not send any)
                self._rejected += 1
                self.log(f"t={t_s!r}: frame 0x{op.id:X} of {name} refused: {name} is BUS_OFF",
                         "logStatusWarning", 1)
                continue
            if isinstance(op, ls.CanTransmit):
                msg = Message(timestamp=t_s, arbitration_id=op.id, is_extended_id=op.ide,
                              is_remote_frame=op.rtr, dlc=0 if op.rtr else len(op.data),
                              data=b"" if op.rtr else op.data, check=False)
            elif isinstance(op, ls.CanFdTransmit):
                msg = Message(timestamp=t_s, arbitration_id=op.id, is_extended_id=op.ide, is_fd=True,
                              bitrate_switch=op.brs, error_state_indicator=op.esi, data=op.data, check=False)
            elif isinstance(op, ls.CanXlTransmit):
                self._rejected += 1
                self.log(f"t={t_s!r}: CAN XL frame 0x{op.id:X} of {name} dropped: "
                         "this is a CAN / CAN FD bus", "logStatusWarning", 1)
                continue
            else:
                self._take(i, op, t_s)
                continue
            node.send(msg)
        self._rejected += sum(sim.stats.rejected_by_kind.values()) + sum(sim.stats.drops.values()) - before

    def _take(self, i: int, op, t_s: float):
        """An operation of node K other than a Transmit."""
        name = node_terminal(i + 1)
        node = self._nodes[i]
        if isinstance(op, ls.BaudRateConfiguration):
            kind = _RATE_NAMES.get(op.parameter_type)
            if kind is None:
                self.log(f"t={t_s!r}: {name} configured a CAN XL baud rate ({op.baud_rate_bps} bit/s), "
                         "ignored: this is a CAN / CAN FD bus", "logStatusWarning", 1)
                return
            rates = self._rate if op.parameter_type == ls.CONFIG_CAN_BAUDRATE else self._fd_rate
            for j, rate in enumerate(rates):
                if j != i and rate is not None and rate != op.baud_rate_bps:
                    raise Fmi3Error(f"{name} configured {kind} {op.baud_rate_bps} bit/s at t={t_s!r} s, "
                                    f"{node_terminal(j + 1)} {rate} bit/s: nodes on one bus share one rate; "
                                    "configure every node alike")
            rates[i] = op.baud_rate_bps
            node.set_rates(self._rate[i], self._fd_rate[i])
        elif isinstance(op, ls.ArbitrationLostConfiguration):
            node.discard_lost_arbitration = op.behavior == ls.ARBITRATION_LOST_DISCARD_AND_NOTIFY
        elif isinstance(op, ls.Status):
            self._status[i] = op.status
            node.error_passive = op.status == ls.STATUS_ERROR_PASSIVE
            if op.status == ls.STATUS_BUS_OFF and node.tx_heap:
                self._rejected += len(node.tx_heap)
                self.log(f"t={t_s!r}: {name} is BUS_OFF: its {len(node.tx_heap)} queued frame(s) dropped",
                         "logStatusWarning", 1)
                node.flush_tx_buffer()
        elif isinstance(op, ls.Wakeup):
            self._notes.extend((j, ls.Wakeup()) for j in range(self.N_NODES) if j != i)
        elif isinstance(op, ls.FormatError):
            self.log(f"t={t_s!r}: {name} sent a Format Error: it could not read {len(op.data)} bytes the bus "
                     f"sent it: {op.data[:32].hex()}", "logStatusWarning", 1)
        # Confirm, Arbitration Lost, Bus Error: a bus simulation's operations, nothing a node sends

    def _settle(self):
        """At the current event time: run the medium to now, queue the Rx buffers set so
        far (what a node says at t acts from t on), run it on to the end of the frame on
        the wire if that ends within TIME_EPS_S, collect what was delivered and the
        notifications into the nodes' outboxes. An arbitration that falls now (or within
        TIME_EPS_S) and drops a frame is held now, so that its loser hears of it at the
        tick announced for it: a frame handed over at that very instant after the Tx_Data
        were read or the states updated meets the next arbitration."""
        if self._sim is None:
            return
        now = self.time_s
        sim = self._sim
        sim.advance(max(now, sim.now_s))
        for i in range(self.N_NODES):
            if self._rx_set[i]:
                self._rx_set[i] = False
                self._queue(i, self.values[self.rx_data_vr[i]], now)
        target = sim.now_s
        if sim.in_flight is not None:
            end = sim.in_flight[0].delivered_s
            if target < end <= target + TIME_EPS_S:
                target = end
        start_due = False
        if sim.discarding:
            discard = sim.next_discard_s()
            if discard is not None and discard <= target + TIME_EPS_S:
                target, start_due = max(target, discard), True
        sim.advance(target, start_due)
        delivered, lost = sim.stats.delivered, sim.stats.arbitration_lost
        names = {node.node_name: i for i, node in enumerate(self._nodes)}
        happened = sorted([(tr.delivered_s, 0, k, tr) for k, tr in enumerate(delivered[self._seen:])]
                          + [(a.at_s, 1, k, a) for k, a in enumerate(lost[self._lost_seen:])],
                          key=lambda e: e[:3])
        off = {i for i, status in enumerate(self._status) if status == ls.STATUS_BUS_OFF}
        for _, is_loss, _, what in happened:
            sender = names.get(what.sender)
            if is_loss:
                self._outbox[sender].append(ls.ArbitrationLost(what.msg.arbitration_id))
                self._notify_now = True
                continue
            tr = what
            if tr.fd:
                frame = ls.CanFdTransmit(tr.frame_id, tr.extended, tr.brs, tr.esi, tr.data)
            else:
                frame = ls.CanTransmit(tr.frame_id, tr.extended, tr.remote, b"" if tr.remote else tr.data)
            others = [i for i in range(self.N_NODES) if i != sender]
            receivers = [i for i in others if i not in off]
            # FMI-LS-BUS: no confirmation when every other node is BUS_OFF
            if receivers or not others:
                self._outbox[sender].append(ls.Confirm(tr.frame_id))
            for i in receivers:
                self._outbox[i].append(frame)
        self._seen, self._lost_seen = len(delivered), len(lost)
        for i, op in self._notes:
            self._outbox[i].append(op)
            self._notify_now = True
        self._notes = []
        for node in self._nodes:
            node.rx_queue.clear()   # the outboxes carry the frames
        self._put("frames_delivered", int32(len(delivered)))
        self._put("decode_errors", int32(self._decode_errors))
        self._put("frames_rejected", int32(self._rejected))
        self._put("arbitration_lost", int32(len(lost)))

    def next_delivery_s(self):
        """When the Tx clocks next tick (None: nothing pending): now when notifications
        are due, else the next end of frame or the next arbitration that drops a frame,
        whichever comes first."""
        if self._sim is None:
            return None
        if self._notify_now:
            return self.time_s
        due = [t for t in (self._sim.next_delivery_s(), self._sim.next_discard_s()) if t is not None]
        return min(due) if due else None

    # ---- hooks -------------------------------------------------------------------------

    def exit_initialization_mode(self):
        self._open()

    def do_step(self, current_time_s, step_size_s):
        if self._sim is None:
            raise Fmi3Error("fmi3DoStep: the bus is not initialised (fmi3ExitInitializationMode first)")
        end = current_time_s + step_size_s
        due = self._announced_s is not None and self._announced_s <= end + TIME_EPS_S
        return due, False, False, end

    def update_discrete_states(self):
        if any(self.values[vr] for vr in self.tx_clock_vr):
            self._notify_now = False   # what was due went with this tick
        self._settle()
        for i, vr in enumerate(self.tx_clock_vr):
            if self.values[vr] and self._tx_taken[i] is None:
                # a tick whose Tx_Data the importer did not read: what it carried went with it
                self._tx_taken[i] = ls.encode_all(self._outbox[i])
                self._outbox[i] = []
        nxt = self.next_delivery_s()
        if nxt != self._announced_s:
            self._announced_s = nxt
            self._changed = set(range(self.N_NODES)) if nxt is not None else set()
        elif nxt is not None:
            # a Tx clock that ticked in this event used its interval up, even one set before
            # the frame was due (nothing delivered yet): its next interval is a new one
            self._changed |= {i for i, vr in enumerate(self.tx_clock_vr) if self.values[vr]}
        return super().update_discrete_states()

    def enter_step_mode(self):
        for i, vr in enumerate(self.tx_data_vr):
            self.values[vr] = b""
            self._tx_taken[i] = None

    def interval_decimal_s(self, vr):
        i = self._node_of_tx_clock.get(vr)
        if i is None or self._announced_s is None:
            return 0.0, INTERVAL_NOT_YET_KNOWN
        interval = max(self._announced_s - self.time_s, 0.0)
        if i in self._changed:
            self._changed.discard(i)
            return interval, INTERVAL_CHANGED
        return interval, INTERVAL_UNCHANGED

    def terminate(self):
        self._close()

    def _fmi3_reset(self):
        self._close()
        super()._fmi3_reset()

    def _fmi3_free_instance(self):
        self._close()
        super()._fmi3_free_instance()

    # ---- the shim's entry points, for the terminals' rules ---------------------------------

    def _fmi3_get(self, type_name, vrs):
        if type_name == "Binary" and self.mode == EVENT and self._sim is not None:
            wanted = [self._node_of_tx_data[vr] for vr in vrs if vr in self._node_of_tx_data]
            if wanted:
                self._settle()
            for i in wanted:
                if self._tx_taken[i] is None and self.values[self.tx_clock_vr[i]]:
                    self._tx_taken[i] = ls.encode_all(self._outbox[i])
                    self._outbox[i] = []
                self.values[self.tx_data_vr[i]] = self._tx_taken[i] or b""
        return super()._fmi3_get(type_name, vrs)

    def _fmi3_set(self, type_name, vrs, values):
        touched = [self._node_of_rx_data[vr] for vr in vrs if vr in self._node_of_rx_data] \
            if type_name == "Binary" else []
        for i in touched:
            if self.mode != EVENT or not self.values[self.rx_clock_vr[i]]:
                raise Fmi3Error(f"{member_name('Rx_Data', node_terminal(i + 1))} can only be set while its "
                                f"clock {member_name('Rx_Clock', node_terminal(i + 1))} is active (set the "
                                f"clock first, in {EVENT}); mode {self.mode}")
        super()._fmi3_set(type_name, vrs, values)
        for i in touched:
            self._rx_set[i] = True


def model_class(n_nodes: int, bitrate_bps: int | None = None, data_bitrate_bps: int | None = None) -> type[BusFmi3]:
    """The Model class of a bus FMU of n_nodes nodes."""
    kw = {}
    if bitrate_bps is not None:
        kw["bitrate_bps"] = bitrate_bps
    if data_bitrate_bps is not None:
        kw["data_bitrate_bps"] = data_bitrate_bps
    return type("Model", (BusFmi3,), {"VARIABLES": variables(n_nodes, **kw), "N_NODES": n_nodes,
                                      "__module__": __name__})
