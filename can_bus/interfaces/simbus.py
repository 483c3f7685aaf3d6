"""`simbus`: a CAN bus simulated in simulation time, as a python-can interface.

python-can's `virtual` bus delivers every frame at once, with no bitrate and no
arbitration. Here every node has a transmit queue of configured depth; whenever the
medium is idle, the pending frame with the lowest identifier (of all nodes) wins; it
occupies the bus for its exact length (stuff bits included) at the configured bitrate;
every other node receives it at its end of frame, stamped with that instant.

Any python-can message a node sends is taken, never raised on (can_bus.frames.frame_kind
names its kind): classic and 29-bit data frames, remote frames, CAN FD frames of every
FD length (timed by can_bus.timing.fd_frame_bits: the arbitration phase at the channel's
bitrate and, with bitrate_switch, the data phase at its data bitrate, one per channel
like the bitrate). Arbitration compares the arbitration fields bit by bit, as the wire
does: an 11-bit frame beats a 29-bit one with the same first 11 bits, a data frame the
remote frame of its id. What no controller can put on a wire (an error frame, a
malformed message: id out of range, a classic frame of more than 8 bytes, an FD length
outside the FD set, a remote FD frame, a DLC outside 4 bits) is not transmitted and is
counted by kind (ChannelStats.rejected_by_kind); what a node's queue took is counted by
kind too (sent_by_kind). A data frame carries its data, and its DLC on the wire is what
that data gives (a message's dlc field that disagrees with its data is not sent): the
receivers get the DLC the wire carried.

A node's controller may be set apart from the channel's defaults (all off unless set, so
a channel whose nodes set nothing runs as described above), for a bus simulation that
applies what its nodes configure (FMI-LS-BUS, fmi.fmi3.fmus.fmu_setm_bus3):

- `SimBus.set_rates(bitrate, data_bitrate)`: the frames this node queues from then on are
  timed at its own rates instead of the channel's;
- `SimBus.discard_lost_arbitration = True`: a frame of this node that loses an
  arbitration is dropped, not kept queued, and recorded in ChannelStats.arbitration_lost
  (LostArbitration: when the arbitration was decided, i.e. the winner's start, and the
  frame);
- `SimBus.error_passive = True`: in arbitration every frame of an error-active node
  goes before this node's (its suspend transmission time, as FMI-LS-BUS simplifies it).

A channel has one of two clocks, chosen by the node that opens it (`clock=`; a node that
joins an open channel may leave it out, or must name the same one):

- `clock="sim"` (the default): simulation time. Time only moves when the owner of the
  simulation calls `SimChannel.get(channel).advance(t_s)` (`fmu-setm run` does, every
  step): frames are never delivered ahead of the simulation clock, and waiting in
  `recv` cannot bring one (it returns a frame delivered by now, else None once its
  timeout has passed: use `recv(0)`). A frame is queued at `msg.timestamp` (simulation
  time), or at the channel's time if that is later.

      bus = can.Bus(interface="simbus", channel="platoon", bitrate=500_000)
      bus.send(msg)                      # msg.timestamp = simulation time of queueing
      SimChannel.get("platoon").advance(t_s)

- `clock="wall"`: the channel follows the wall clock by itself, for code that just sends
  and receives (threads too, e.g. a `can.Notifier`). Its time is the seconds since the
  channel opened (`time.monotonic()`); every `send` and `recv` first advances the medium
  to that time, a frame is queued at that time (`msg.timestamp` is ignored), and `recv`
  waits, up to its timeout, until a frame has been delivered. Timestamps of received
  frames are the channel's time at their end of frame. `advance` is refused there.

      tx = can.Bus(interface="simbus", channel="desk", clock="wall")
      rx = can.Bus(interface="simbus", channel="desk")      # joins the wall-clock channel
      tx.send(msg)
      rx.recv(1.0)                       # the frame, once its bits have crossed the bus
"""

from __future__ import annotations

import copy
import heapq
import itertools
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import NamedTuple

from can import BusABC, Message

from ..busload import Frame
from ..frames import CLASSIC, EXTENDED, FD, MALFORMED, REMOTE, frame_kind
from ..timing import fd_frame_bits, frame_bits

DEFAULT_BITRATE_BPS = 500_000
# CAN FD's usual data-phase rate (the scenario's [bus].data_bitrate_bps default too)
DEFAULT_DATA_BITRATE_BPS = 2_000_000
DEFAULT_TX_QUEUE_DEPTH = 32
# ACK delimiter to EOF end: receivers take a frame at the end of EOF; the 3-bit
# interframe space that frame_bits() counts still keeps the medium busy
IFS_BITS = 3
CLOCKS = ("sim", "wall")


@dataclass
class Transmission:
    """One frame that crossed the bus. bits: all its bits, IFS included (for an FD frame
    with bit rate switch, data_phase_bits of them at the data bitrate); wire_s: the time
    it kept the medium busy, IFS included (what bus load sums)."""

    frame_id: int
    queued_s: float
    start_s: float
    delivered_s: float
    bits: int
    sender: str
    kind: str = CLASSIC
    wire_s: float = 0.0
    data_phase_bits: int = 0
    extended: bool = False
    remote: bool = False
    fd: bool = False
    brs: bool = False
    esi: bool = False
    dlc: int = 0
    data: bytes = b""

    def frame(self) -> Frame:
        """This frame as can_bus.busload counts it, stamped with its start on the wire."""
        return Frame(self.start_s, self.frame_id, self.data, self.extended, self.remote, self.fd,
                     self.brs, self.esi, self.dlc if self.remote else None)


class LostArbitration(NamedTuple):
    """A frame dropped because it lost arbitration (its node has discard_lost_arbitration):
    at_s, when the arbitration was decided (the winner's start); sender, its node's name."""

    at_s: float
    sender: str
    msg: Message


class Wire(NamedTuple):
    """How a frame goes on a channel's wire: its kind, its bits (IFS included; of them
    data_phase_bits at the data bitrate), the bus time they take (wire_s) and the time
    from its start to its end of frame, when receivers take it (to_eof_s)."""

    kind: str
    bits: int
    data_phase_bits: int
    wire_s: float
    to_eof_s: float


@dataclass
class ChannelStats:
    delivered: list[Transmission] = field(default_factory=list)
    drops: dict[str, int] = field(default_factory=dict)        # node name -> frames dropped
    drops_by_id: dict[int, int] = field(default_factory=dict)
    dropped_bits: int = 0                                      # what the dropped frames would have taken
    dropped_s: float = 0.0                                     # ... and their bus time [s]
    max_queue_depth: dict[str, int] = field(default_factory=dict)
    # frames a node's queue took, by kind (classic, extended, remote, fd)
    sent_by_kind: dict[str, int] = field(default_factory=dict)
    # frames refused because they cannot go on a wire, by kind (error, malformed)
    rejected_by_kind: dict[str, int] = field(default_factory=dict)
    # frames of discard_lost_arbitration nodes dropped as they lost arbitration, in order
    arbitration_lost: list[LostArbitration] = field(default_factory=list)


_WIRE_KINDS = (CLASSIC, EXTENDED, REMOTE, FD)


def arbitration_key(frame_id: int, extended: bool, remote: bool) -> int | float:
    """A number that orders frames as bitwise arbitration does, lowest first.

    Arbitration compares SOF .. RTR (RRS for FD) bit by bit, dominant (0) winning: the
    base id (the first 11 bits), then for an 11-bit frame RTR and IDE = 0, for a 29-bit
    one SRR = 1, IDE = 1, the 18 extended id bits and RTR. The key is the base id plus a
    fraction that encodes the rest in that order; an 11-bit data frame's key is its id,
    as an int."""
    if not extended:
        return frame_id + 0.25 if remote else frame_id
    base, ext = frame_id >> 18, frame_id & 0x3FFFF
    # 2 * ext + remote < 2**19, so the fraction in [0.5, 1) is exact in a float
    return base + 0.5 + (2 * ext + int(remote)) / 2 ** 20


def wire(msg: Message, bitrate_bps: float, data_bitrate_bps: float) -> tuple[Wire, Message | None]:
    """(how msg goes on the wire, the frame as it goes) at these rates; a message that
    cannot go on a wire gives its kind (error or malformed), zero bits and None. Never
    raises."""
    kind = frame_kind(msg)
    if kind not in _WIRE_KINDS:
        return Wire(kind, 0, 0, 0.0, 0.0), None
    try:
        fid = int(msg.arbitration_id)
        extended = bool(msg.is_extended_id)
        data_bits = 0
        if kind == REMOTE:
            data, dlc = b"", int(msg.dlc)
            nominal = frame_bits(fid, b"", extended, rtr=True, dlc=dlc)
        else:
            data = bytes(msg.data)
            dlc = len(data)
            if kind == FD:
                brs = bool(msg.bitrate_switch)
                nominal, data_bits, _ = fd_frame_bits(
                    fid, data, extended, brs, nominal_bitrate_bps=bitrate_bps,
                    data_bitrate_bps=data_bitrate_bps if brs else None, esi=bool(msg.error_state_indicator))
            else:
                nominal = frame_bits(fid, data, extended)
    except (TypeError, ValueError, OverflowError, AttributeError):
        # e.g. a remote frame whose DLC does not fit 4 bits, data that is no bytes
        return Wire(MALFORMED, 0, 0, 0.0, 0.0), None
    bit_s = 1.0 / bitrate_bps
    data_phase_s = data_bits * (1.0 / data_bitrate_bps) if data_bits else 0.0
    # the interframe space is at the nominal rate: an FD frame switches back in its CRC
    # delimiter
    tx = copy.copy(msg)
    tx.arbitration_id = fid
    tx.data = bytearray(data)
    tx.dlc = dlc
    return Wire(kind, nominal + data_bits, data_bits, nominal * bit_s + data_phase_s,
                (nominal - IFS_BITS) * bit_s + data_phase_s), tx


def _check_rate(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or value <= 0 or value != int(value):
        raise ValueError(f"simbus: {name} must be a whole number of bit/s > 0, not {value!r}")
    return int(value)


class SimChannel:
    """The shared medium of one channel name."""

    _channels: dict[str, "SimChannel"] = {}
    _lock = threading.Lock()

    def __init__(self, name: str, bitrate_bps: int, clock: str = "sim",
                 data_bitrate_bps: int = DEFAULT_DATA_BITRATE_BPS):
        """bitrate_bps: the nominal (arbitration) rate; data_bitrate_bps: the data phase
        of a CAN FD frame with bit rate switch."""
        if clock not in CLOCKS:
            raise ValueError(f"simbus: clock must be one of {', '.join(map(repr, CLOCKS))}, not {clock!r}")
        self.name = name
        self.bitrate_bps = _check_rate("bitrate", bitrate_bps)
        self.data_bitrate_bps = _check_rate("data_bitrate", data_bitrate_bps)
        self.clock = clock
        self.nodes: list[SimBus] = []
        self.idle_at_s = 0.0
        self.now_s = 0.0
        self.in_flight: tuple[Transmission, Message] | None = None
        self.stats = ChannelStats()
        self._seq = itertools.count()
        # the nodes set apart from the defaults (SimBus.discard_lost_arbitration,
        # SimBus.error_passive): with none, arbitration takes its shortest path
        self.discarding: set[SimBus] = set()
        self.passive: set[SimBus] = set()
        # clock="wall": the medium's state is shared by the threads that send and receive
        self._cond = threading.Condition()
        self._t0 = time.monotonic()

    @classmethod
    def get(cls, name: str, bitrate_bps: int | None = None, clock: str | None = None,
            data_bitrate_bps: int | None = None) -> "SimChannel":
        with cls._lock:
            ch = cls._channels.get(name)
            if ch is None:
                ch = cls._channels[name] = SimChannel(name, bitrate_bps or DEFAULT_BITRATE_BPS, clock or "sim",
                                                      data_bitrate_bps or DEFAULT_DATA_BITRATE_BPS)
            else:
                if bitrate_bps is not None and bitrate_bps != ch.bitrate_bps:
                    raise ValueError(f"simbus channel {name!r} runs at {ch.bitrate_bps} bit/s, "
                                     f"not {bitrate_bps}: one bitrate per bus")
                if data_bitrate_bps is not None and data_bitrate_bps != ch.data_bitrate_bps:
                    raise ValueError(f"simbus channel {name!r} runs its FD data phase at "
                                     f"{ch.data_bitrate_bps} bit/s, not {data_bitrate_bps}: one data bitrate per bus")
                if clock is not None and clock != ch.clock:
                    raise ValueError(f"simbus channel {name!r} follows the {ch.clock!r} clock, "
                                     f"not {clock!r}: one clock per bus")
            return ch

    def wall_s(self) -> float:
        """clock="wall": the channel's time, seconds since it opened."""
        return time.monotonic() - self._t0

    @classmethod
    def discard(cls, name: str) -> None:
        with cls._lock:
            cls._channels.pop(name, None)

    def _start_s(self) -> float | None:
        """When the next arbitration happens (None: nothing queued). The medium is free
        at idle_at_s; if a frame is waiting by then, arbitration happens at that instant
        among all waiting frames, else at the earliest queueing instant after it."""
        if not any(n.tx_heap for n in self.nodes):
            return None
        start = self.idle_at_s
        if not any(n.tx_heap[0][2] <= start for n in self.nodes if n.tx_heap):
            # nothing at the head is ready: the bus idles until the first frame arrives
            start = max(start, min(e[2] for n in self.nodes for e in n.tx_heap))
        return start

    @staticmethod
    def _contender(node: "SimBus", start: float):
        """The frame node puts into an arbitration at start (None: none ready)."""
        heap = node.tx_heap
        if not heap:
            return None
        entry = heap[0]
        if entry[2] > start:
            # the node's best identifier is not queued yet: its best ready one competes
            ready = [e for e in heap if e[2] <= start]
            if not ready:
                return None
            entry = min(ready)
        return entry

    def _next(self):
        """(start_s, entry, node) of the frame that wins the next arbitration, or None.

        Lowest identifier wins; same identifier, first queued; with error-passive nodes,
        an error-active node's frame before any of theirs."""
        start = self._start_s()
        if start is None:
            return None
        passive = self.passive
        best = best_key = None
        for node in self.nodes:
            heap = node.tx_heap
            if not heap:
                continue
            entry = heap[0]
            if entry[2] > start:
                # the node's best identifier is not queued yet: its best ready one competes
                ready = [e for e in heap if e[2] <= start]
                if not ready:
                    continue
                entry = min(ready)
            key = (node in passive, entry[:2]) if passive else entry[:2]
            if best is None or key < best_key:
                best, best_key = (entry, node), key
        return start, best[0], best[1]

    def _losers(self, start: float, winner: "SimBus") -> list:
        """(entry, node) of the discard_lost_arbitration nodes whose frame competes with
        the winner's at start and loses."""
        out = []
        for node in self.discarding:
            if node is not winner:
                entry = self._contender(node, start)
                if entry is not None:
                    out.append((entry, node))
        return out

    def next_discard_s(self) -> float | None:
        """When the next arbitration drops a frame of a discard_lost_arbitration node if
        nothing else is queued first (None: the next one drops none, or nothing is queued)."""
        if not self.discarding:
            return None
        nxt = self._next()
        if nxt is None:
            return None
        start, _, winner = nxt
        return start if self._losers(start, winner) else None

    def advance(self, t_s: float, start_due: bool = False) -> None:
        """Run the medium up to simulation time t_s: deliver the frame on the wire when
        its end of frame is <= t_s, then arbitrate and transmit every frame that can start
        before t_s; a frame still on the wire at t_s stays in flight. start_due: also
        hold the arbitration that falls at t_s itself (for a caller that has queued every
        frame of that instant: a frame queued at t_s after it no longer competes there)."""
        if self.clock == "wall":
            raise ValueError(f"simbus channel {self.name!r} follows the wall clock: it advances by "
                             "itself on every send and recv")
        self._run_to(t_s, start_due)

    def _catch_up(self) -> None:
        """clock="wall", with _cond held: run the medium to the wall clock."""
        self._run_to(max(self.now_s, self.wall_s()))

    def next_delivery_s(self) -> float | None:
        """When the next frame reaches its end of frame if nothing else is queued first
        (the frame on the wire, else the next arbitration's winner): a bus simulation
        FMU announces it as its countdown clocks' next tick. None: nothing pending."""
        if self.in_flight is not None:
            return self.in_flight[0].delivered_s
        nxt = self._next()
        if nxt is None:
            return None
        start, entry, _ = nxt
        return start + entry[4].to_eof_s

    def _next_event_s(self) -> float | None:
        """When the medium next changes by itself: the end of the frame on the wire, else
        the start of the next transmission; None when nothing is pending."""
        if self.in_flight is not None:
            return self.in_flight[0].delivered_s
        nxt = self._next()
        return None if nxt is None else nxt[0]

    def _run_to(self, t_s: float, start_due: bool = False) -> None:
        if t_s < self.now_s:
            raise ValueError(f"simbus time cannot go back ({t_s} < {self.now_s})")
        while True:
            if self.in_flight is not None:
                tr, msg = self.in_flight
                if tr.delivered_s > t_s:
                    break
                self._deliver(tr, msg)
                self.in_flight = None
            nxt = self._next()
            if nxt is None or nxt[0] > t_s or (nxt[0] == t_s and not start_due):
                break
            start, entry, node = nxt
            _, _, queued_s, msg, w = entry
            node._unqueue(entry)
            if self.discarding:
                for lost, loser in sorted(self._losers(start, node), key=lambda p: p[0][:2]):
                    loser._unqueue(lost)
                    self.stats.arbitration_lost.append(LostArbitration(start, loser.node_name, lost[3]))
            # what the wire takes was settled when the frame was queued: nothing here
            # can raise on a frame
            remote = w.kind == REMOTE
            tr = Transmission(msg.arbitration_id, queued_s, start, start + w.to_eof_s, w.bits, node.node_name,
                              w.kind, w.wire_s, w.data_phase_bits, bool(msg.is_extended_id), remote,
                              w.kind == FD, w.kind == FD and bool(msg.bitrate_switch),
                              w.kind == FD and bool(msg.error_state_indicator), msg.dlc,
                              b"" if remote else bytes(msg.data))
            self.idle_at_s = start + w.wire_s
            self.in_flight = (tr, msg)
        self.now_s = t_s

    def _deliver(self, tr: Transmission, msg: Message) -> None:
        self.stats.delivered.append(tr)
        for node in self.nodes:
            if node.node_name == tr.sender and not node.receive_own_messages:
                continue
            if node._accepts is not None and not node._accepts(msg):
                continue   # its acceptance filter: never copied into its queue
            rx = copy.copy(msg)
            rx.timestamp = tr.delivered_s
            rx.channel = self.name
            rx.is_rx = node.node_name != tr.sender
            node.rx_queue.append(rx)

    def busy_s(self) -> float:
        """Bus time of every frame delivered so far, IFS included [s]."""
        return sum(tr.wire_s for tr in self.stats.delivered)

    def pending(self) -> list[tuple[Message, Wire]]:
        """Every frame not delivered yet: queued at a node, or on the wire now."""
        out = [(e[3], e[4]) for nd in self.nodes for e in nd.tx_heap]
        if self.in_flight is not None:
            tr, msg = self.in_flight
            out.append((msg, Wire(tr.kind, tr.bits, tr.data_phase_bits, tr.wire_s, tr.delivered_s - tr.start_s)))
        return out

    def pending_bits(self) -> int:
        """Bits of the frames not delivered yet (queued or on the wire), IFS included;
        for an FD frame with bit rate switch some are at the data bitrate: pending_s
        is the bus time they ask for."""
        return sum(w.bits for _, w in self.pending())

    def pending_s(self) -> float:
        """Bus time the frames not delivered yet would take, IFS included [s]."""
        return sum(w.wire_s for _, w in self.pending())


class SimBus(BusABC):
    """One node on a simulated channel."""

    _names = itertools.count(1)

    def __init__(self, channel="simbus", bitrate: int | None = None, receive_own_messages: bool = False,
                 tx_queue_depth: int = DEFAULT_TX_QUEUE_DEPTH, node_name: str | None = None,
                 clock: str | None = None, data_bitrate: int | None = None, **kwargs):
        """clock: "sim" (simulation time, advanced by SimChannel.advance) or "wall" (the
        channel advances by itself to the wall clock); None takes the open channel's, or
        "sim" for a new one. bitrate, data_bitrate [bit/s]: the nominal rate and the CAN
        FD data-phase rate (python-can's names); None takes the open channel's, or
        500 kbit/s and 2 Mbit/s for a new one."""
        if tx_queue_depth < 1:
            raise ValueError("simbus: tx_queue_depth must be >= 1")
        self.sim = SimChannel.get(str(channel), int(bitrate) if bitrate else None, clock,
                                  int(data_bitrate) if data_bitrate else None)
        self.channel_info = (f"simbus {channel} @ {self.sim.bitrate_bps} bit/s, "
                             f"FD data phase {self.sim.data_bitrate_bps} bit/s")
        self.receive_own_messages = receive_own_messages
        self.tx_queue_depth = tx_queue_depth
        self.node_name = node_name or f"node{next(self._names)}"
        self.tx_heap: list = []
        self.rx_queue: deque[Message] = deque()
        self._seq = self.sim._seq
        # set_rates: this node's own rates [bit/s] (None: the channel's)
        self._bitrate_bps = None
        self._data_bitrate_bps = None
        # the node's acceptance filter (set_filters / can_filters), applied where the
        # channel delivers, as a CAN controller's: None admits every frame
        self._accepts = None
        self.sim.nodes.append(self)
        super().__init__(channel=channel, **kwargs)

    @property
    def discard_lost_arbitration(self) -> bool:
        """True: a frame of this node that loses arbitration is dropped and recorded in
        ChannelStats.arbitration_lost; False (the default): it stays queued and competes
        again as soon as the bus is idle."""
        return self in self.sim.discarding

    @discard_lost_arbitration.setter
    def discard_lost_arbitration(self, on: bool) -> None:
        (self.sim.discarding.add if on else self.sim.discarding.discard)(self)

    @property
    def error_passive(self) -> bool:
        """True: this node's controller is error passive, and in arbitration every frame
        of an error-active node goes first; False (the default): error active."""
        return self in self.sim.passive

    @error_passive.setter
    def error_passive(self, on: bool) -> None:
        (self.sim.passive.add if on else self.sim.passive.discard)(self)

    def set_rates(self, bitrate: int | None = None, data_bitrate: int | None = None) -> None:
        """Time the frames this node queues from now on at its own nominal rate and CAN FD
        data-phase rate [bit/s] (None: the channel's). Frames already queued keep the
        timing they were queued with."""
        self._bitrate_bps = None if bitrate is None else _check_rate("bitrate", bitrate)
        self._data_bitrate_bps = None if data_bitrate is None else _check_rate("data_bitrate", data_bitrate)

    def _unqueue(self, entry) -> None:
        if entry is self.tx_heap[0]:
            heapq.heappop(self.tx_heap)
        else:
            self.tx_heap.remove(entry)
            heapq.heapify(self.tx_heap)

    def flush_tx_buffer(self) -> None:
        """Drop every frame this node has queued and not started on the wire (python-can's
        call; e.g. a controller going bus-off). The frame on the wire, if it is this
        node's, goes on."""
        self.tx_heap.clear()

    def _apply_filters(self, filters) -> None:
        """python-can's filters (set_filters, can_filters), applied at delivery: a frame
        none admits is not copied into this node's queue (on a channel of many nodes,
        most frames are not for most of them); frames already queued that they do not
        admit are dropped, as if they had been filtered on arrival."""
        if not filters:
            self._accepts = None
            return
        if all(f.get("extended") is False and f["can_mask"] == 0x7FF for f in filters):
            ids = frozenset(f["can_id"] & 0x7FF for f in filters)
            self._accepts = lambda msg: not msg.is_extended_id and msg.arbitration_id in ids
        else:
            self._accepts = self._matches_filters   # python-can's own rule
        self.rx_queue = deque(m for m in self.rx_queue if self._accepts(m))

    def send(self, msg: Message, timeout: float | None = None) -> None:
        """Queue msg at msg.timestamp (simulation time; on a wall-clock channel, at the
        channel's time). A full queue drops the frame and counts it: a controller whose
        transmit buffers are full cannot take it either. A message that cannot go on a
        wire is counted by its kind and not sent; the queue keeps a copy of the frame,
        as a controller's transmit buffer does, so the caller may reuse msg."""
        if self.sim.clock == "wall":
            with self.sim._cond:
                self.sim._catch_up()
                self._queue(msg, self.sim.now_s)
                self.sim._cond.notify_all()
            return
        self._queue(msg, msg.timestamp)

    def _queue(self, msg: Message, at_s) -> None:
        sim = self.sim
        stats = sim.stats
        w, tx = wire(msg, self._bitrate_bps or sim.bitrate_bps, self._data_bitrate_bps or sim.data_bitrate_bps)
        if tx is None:
            # a controller refuses what it cannot put on the wire
            stats.rejected_by_kind[w.kind] = stats.rejected_by_kind.get(w.kind, 0) + 1
            return
        if len(self.tx_heap) >= self.tx_queue_depth:
            stats.drops[self.node_name] = stats.drops.get(self.node_name, 0) + 1
            stats.drops_by_id[tx.arbitration_id] = stats.drops_by_id.get(tx.arbitration_id, 0) + 1
            stats.dropped_bits += w.bits
            stats.dropped_s += w.wire_s
            return
        stats.sent_by_kind[w.kind] = stats.sent_by_kind.get(w.kind, 0) + 1
        # a stamp that is no finite time (None, NaN, inf) queues the frame now
        try:
            at_s = float(at_s)
        except (TypeError, ValueError):
            at_s = sim.now_s
        queued = at_s if math.isfinite(at_s) and at_s > sim.now_s else sim.now_s
        key = arbitration_key(tx.arbitration_id, bool(tx.is_extended_id), w.kind == REMOTE)
        heapq.heappush(self.tx_heap, (key, next(self._seq), queued, tx, w))
        depth = len(self.tx_heap)
        if depth > stats.max_queue_depth.get(self.node_name, 0):
            stats.max_queue_depth[self.node_name] = depth

    def _recv_internal(self, timeout):
        # True: filtered already, at delivery (_apply_filters)
        if self.sim.clock == "wall":
            return self._recv_wall(timeout), True
        if self.rx_queue:
            return self.rx_queue.popleft(), True
        return None, True

    def _recv_wall(self, timeout):
        """Advance the medium to the wall clock until a frame is delivered to this node or
        timeout (None: forever) has passed; sleep between the medium's events."""
        sim = self.sim
        deadline = None if timeout is None else time.monotonic() + timeout
        with sim._cond:
            while True:
                sim._catch_up()
                if self.rx_queue:
                    return self.rx_queue.popleft()
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return None
                event = sim._next_event_s()
                if event is not None:
                    until_event = max(event - sim.wall_s(), 0.0) + 1e-6
                    left = until_event if left is None else min(left, until_event)
                # a send from another thread wakes us: its frame may come first
                sim._cond.wait(left)

    def shutdown(self) -> None:
        if self in self.sim.nodes:
            self.sim.nodes.remove(self)
        self.sim.discarding.discard(self)
        self.sim.passive.discard(self)
        super().shutdown()
