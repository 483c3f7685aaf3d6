"""FMI 3.0 co-simulation slave of the FMI-LS-BUS CAN *bus simulation* FMU: N nodes, one
network terminal each (NodeK, see fmu_setm.fmi.lsbus.bus), the medium this package's
simulated bus (can_bus.interfaces.simbus: per-node FIFO TX queues, lowest id wins
arbitration, exact stuffed frame length by can_bus.timing, delivery at end of frame).

    Event Mode at t:  SetClock(NodeK.Rx_Clock) + SetBinary(NodeK.Rx_Data): every Transmit in
                      the buffer is queued at node K at t (malformed operations counted in
                      decode_errors, the good ones still queued).
                      Tx clocks the importer set active (at the announced time): the frames
                      whose end of frame is <= t are delivered; GetBinary(NodeK.Tx_Data) gives
                      node K a Confirm for each of its own frames and a CanTransmit /
                      CanFdTransmit for each frame of another node.
                      After UpdateDiscreteStates, fmi3GetIntervalDecimal(NodeK.Tx_Clock) is the
                      time from t to the next end of frame (fmi3IntervalChanged once per new
                      announcement, and again for a clock that ticked before it, then
                      fmi3IntervalUnchanged; fmi3IntervalNotYetKnown with nothing pending).
    DoStep(t, h):     only time moves; eventHandlingNeeded when an announced delivery falls
                      in (t, t + h].
"""

from __future__ import annotations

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


def int32(value: int) -> int:
    value %= _INT32_SPAN
    return value - _INT32_SPAN if value >= 1 << 31 else value


class BusFmi3(Fmi3Slave):
    """The CAN bus simulation. Subclassed by model_class."""

    DESCRIPTION = ("CAN bus simulation (FMI-LS-BUS 1.0): arbitration by identifier, exact frame "
                   "timing, Confirm to the sender and the frame to every other node")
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
        decoded = ls.decode(bytes(buffer))
        if decoded.errors:
            self._decode_errors += len(decoded.errors)
            self.log(f"t={t_s!r}: {len(decoded.errors)} fault(s) in {node_terminal(i + 1)}.Rx_Data "
                     f"({len(buffer)} bytes), its other operations are taken: "
                     + "; ".join(decoded.errors[:LOG_FIRST]), "logStatusWarning", 1)
        node = self._nodes[i]
        sim = self._sim
        before = sum(sim.stats.rejected_by_kind.values()) + sum(sim.stats.drops.values())
        for op in decoded.operations:
            if isinstance(op, ls.CanTransmit):
                msg = Message(timestamp=t_s, arbitration_id=op.id, is_extended_id=op.ide,
                              is_remote_frame=op.rtr, dlc=0 if op.rtr else len(op.data),
                              data=b"" if op.rtr else op.data, check=False)
            elif isinstance(op, ls.CanFdTransmit):
                msg = Message(timestamp=t_s, arbitration_id=op.id, is_extended_id=op.ide, is_fd=True,
                              bitrate_switch=op.brs, error_state_indicator=op.esi, data=op.data, check=False)
            elif isinstance(op, ls.CanXlTransmit):
                self._rejected += 1
                self.log(f"t={t_s!r}: CAN XL frame 0x{op.id:X} of {node_terminal(i + 1)} dropped: "
                         "this is a CAN / CAN FD bus", "logStatusWarning", 1)
                continue
            else:
                continue   # configuration, status, wakeup, ...: nothing this bus acts on
            node.send(msg)
        self._rejected += sum(sim.stats.rejected_by_kind.values()) + sum(sim.stats.drops.values()) - before

    def _settle(self):
        """At the current event time: queue the Rx buffers set so far, run the medium to now
        (to the end of the frame on the wire, if it ends within TIME_EPS_S), collect what
        was delivered into the nodes' outboxes."""
        if self._sim is None:
            return
        now = self.time_s
        for i in range(self.N_NODES):
            if self._rx_set[i]:
                self._rx_set[i] = False
                self._queue(i, self.values[self.rx_data_vr[i]], now)
        sim = self._sim
        target = max(now, sim.now_s)
        if sim.in_flight is not None:
            end = sim.in_flight[0].delivered_s
            if target < end <= target + TIME_EPS_S:
                target = end
        sim.advance(target)
        delivered = sim.stats.delivered
        names = {node.node_name: i for i, node in enumerate(self._nodes)}
        for tr in delivered[self._seen:]:
            sender = names.get(tr.sender)
            if tr.fd:
                frame = ls.CanFdTransmit(tr.frame_id, tr.extended, tr.brs, tr.esi, tr.data)
            else:
                frame = ls.CanTransmit(tr.frame_id, tr.extended, tr.remote, b"" if tr.remote else tr.data)
            for i in range(self.N_NODES):
                self._outbox[i].append(ls.Confirm(tr.frame_id) if i == sender else frame)
        self._seen = len(delivered)
        for node in self._nodes:
            node.rx_queue.clear()   # the outboxes carry the frames
        self._put("frames_delivered", int32(len(delivered)))
        self._put("decode_errors", int32(self._decode_errors))
        self._put("frames_rejected", int32(self._rejected))

    def next_delivery_s(self):
        """When the next frame reaches its end of frame (None: nothing pending)."""
        return None if self._sim is None else self._sim.next_delivery_s()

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
        self._settle()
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
