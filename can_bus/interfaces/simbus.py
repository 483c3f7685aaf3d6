"""`simbus`: a CAN bus simulated in simulation time, as a python-can interface.

python-can's `virtual` bus delivers every frame at once, with no bitrate and no
arbitration. Here every node has a transmit queue of configured depth; whenever the
medium is idle, the pending frame with the lowest identifier (of all nodes) wins; it
occupies the bus for its exact length (stuff bits included) at the configured bitrate;
every other node receives it at its end of frame, stamped with that instant.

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
import threading
import time
from collections import deque
from dataclasses import dataclass, field

from can import BusABC, Message

from ..timing import frame_bits

DEFAULT_BITRATE_BPS = 500_000
DEFAULT_TX_QUEUE_DEPTH = 32
# ACK delimiter to EOF end: receivers take a frame at the end of EOF; the 3-bit
# interframe space that frame_bits() counts still keeps the medium busy
IFS_BITS = 3
CLOCKS = ("sim", "wall")


@dataclass
class Transmission:
    frame_id: int
    queued_s: float
    start_s: float
    delivered_s: float
    bits: int
    sender: str


@dataclass
class ChannelStats:
    delivered: list[Transmission] = field(default_factory=list)
    drops: dict[str, int] = field(default_factory=dict)        # node name -> frames dropped
    drops_by_id: dict[int, int] = field(default_factory=dict)
    dropped_bits: int = 0                                      # what the dropped frames would have taken
    max_queue_depth: dict[str, int] = field(default_factory=dict)


class SimChannel:
    """The shared medium of one channel name."""

    _channels: dict[str, "SimChannel"] = {}
    _lock = threading.Lock()

    def __init__(self, name: str, bitrate_bps: int, clock: str = "sim"):
        if clock not in CLOCKS:
            raise ValueError(f"simbus: clock must be one of {', '.join(map(repr, CLOCKS))}, not {clock!r}")
        self.name = name
        self.bitrate_bps = bitrate_bps
        self.clock = clock
        self.nodes: list[SimBus] = []
        self.idle_at_s = 0.0
        self.now_s = 0.0
        self.in_flight: tuple[Transmission, Message] | None = None
        self.stats = ChannelStats()
        self._seq = itertools.count()
        # clock="wall": the medium's state is shared by the threads that send and receive
        self._cond = threading.Condition()
        self._t0 = time.monotonic()

    @classmethod
    def get(cls, name: str, bitrate_bps: int | None = None, clock: str | None = None) -> "SimChannel":
        with cls._lock:
            ch = cls._channels.get(name)
            if ch is None:
                ch = cls._channels[name] = SimChannel(name, bitrate_bps or DEFAULT_BITRATE_BPS, clock or "sim")
            else:
                if bitrate_bps is not None and bitrate_bps != ch.bitrate_bps:
                    raise ValueError(f"simbus channel {name!r} runs at {ch.bitrate_bps} bit/s, "
                                     f"not {bitrate_bps}: one bitrate per bus")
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

    def _next(self):
        """(start_s, entry, node) of the frame that wins the next arbitration, or None.

        The medium is free at idle_at_s; if a frame is waiting by then, arbitration
        happens at that instant among all waiting frames, else at the earliest queueing
        instant after it. Lowest identifier wins; same identifier, first queued."""
        if not any(n.tx_heap for n in self.nodes):
            return None
        start = self.idle_at_s
        if not any(n.tx_heap[0][2] <= start for n in self.nodes if n.tx_heap):
            # nothing at the head is ready: the bus idles until the first frame arrives
            start = max(start, min(e[2] for n in self.nodes for e in n.tx_heap))
        best = None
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
            if best is None or entry[:2] < best[0][:2]:
                best = (entry, node)
        return start, best[0], best[1]

    def advance(self, t_s: float) -> None:
        """Run the medium up to simulation time t_s: deliver the frame on the wire when
        its end of frame is <= t_s, then arbitrate and transmit every frame that can start
        before t_s; a frame still on the wire at t_s stays in flight."""
        if self.clock == "wall":
            raise ValueError(f"simbus channel {self.name!r} follows the wall clock: it advances by "
                             "itself on every send and recv")
        self._run_to(t_s)

    def _catch_up(self) -> None:
        """clock="wall", with _cond held: run the medium to the wall clock."""
        self._run_to(max(self.now_s, self.wall_s()))

    def _next_event_s(self) -> float | None:
        """When the medium next changes by itself: the end of the frame on the wire, else
        the start of the next transmission; None when nothing is pending."""
        if self.in_flight is not None:
            return self.in_flight[0].delivered_s
        nxt = self._next()
        return None if nxt is None else nxt[0]

    def _run_to(self, t_s: float) -> None:
        if t_s < self.now_s:
            raise ValueError(f"simbus time cannot go back ({t_s} < {self.now_s})")
        bit_s = 1.0 / self.bitrate_bps
        while True:
            if self.in_flight is not None:
                tr, msg = self.in_flight
                if tr.delivered_s > t_s:
                    break
                self._deliver(tr, msg)
                self.in_flight = None
            nxt = self._next()
            if nxt is None or nxt[0] >= t_s:
                break
            start, entry, node = nxt
            fid, _, queued_s, msg = entry
            if entry is node.tx_heap[0]:
                heapq.heappop(node.tx_heap)
            else:
                node.tx_heap.remove(entry)
                heapq.heapify(node.tx_heap)
            bits = frame_bits(fid, bytes(msg.data), extended=msg.is_extended_id, rtr=msg.is_remote_frame)
            tr = Transmission(fid, queued_s, start, start + (bits - IFS_BITS) * bit_s, bits, node.node_name)
            self.idle_at_s = start + bits * bit_s
            self.in_flight = (tr, msg)
        self.now_s = t_s

    def _deliver(self, tr: Transmission, msg: Message) -> None:
        self.stats.delivered.append(tr)
        for node in self.nodes:
            if node.node_name == tr.sender and not node.receive_own_messages:
                continue
            rx = copy.copy(msg)
            rx.timestamp = tr.delivered_s
            rx.channel = self.name
            rx.is_rx = node.node_name != tr.sender
            node.rx_queue.append(rx)

    def busy_s(self) -> float:
        return sum(tr.bits for tr in self.stats.delivered) / self.bitrate_bps


class SimBus(BusABC):
    """One node on a simulated channel."""

    _names = itertools.count(1)

    def __init__(self, channel="simbus", bitrate: int | None = None, receive_own_messages: bool = False,
                 tx_queue_depth: int = DEFAULT_TX_QUEUE_DEPTH, node_name: str | None = None,
                 clock: str | None = None, **kwargs):
        """clock: "sim" (simulation time, advanced by SimChannel.advance) or "wall" (the
        channel advances by itself to the wall clock); None takes the open channel's, or
        "sim" for a new one."""
        if tx_queue_depth < 1:
            raise ValueError("simbus: tx_queue_depth must be >= 1")
        self.sim = SimChannel.get(str(channel), int(bitrate) if bitrate else None, clock)
        self.channel_info = f"simbus {channel} @ {self.sim.bitrate_bps} bit/s"
        self.receive_own_messages = receive_own_messages
        self.tx_queue_depth = tx_queue_depth
        self.node_name = node_name or f"node{next(self._names)}"
        self.tx_heap: list = []
        self.rx_queue: deque[Message] = deque()
        self._seq = self.sim._seq
        self.sim.nodes.append(self)
        super().__init__(channel=channel, **kwargs)

    def send(self, msg: Message, timeout: float | None = None) -> None:
        """Queue msg at msg.timestamp (simulation time; on a wall-clock channel, at the
        channel's time). A full queue drops the frame and counts it: a controller whose
        transmit buffers are full cannot take it either."""
        if self.sim.clock == "wall":
            with self.sim._cond:
                self.sim._catch_up()
                self._queue(msg, self.sim.now_s)
                self.sim._cond.notify_all()
            return
        self._queue(msg, msg.timestamp)

    def _queue(self, msg: Message, at_s: float) -> None:
        stats = self.sim.stats
        if len(self.tx_heap) >= self.tx_queue_depth:
            stats.drops[self.node_name] = stats.drops.get(self.node_name, 0) + 1
            stats.drops_by_id[msg.arbitration_id] = stats.drops_by_id.get(msg.arbitration_id, 0) + 1
            stats.dropped_bits += frame_bits(msg.arbitration_id, bytes(msg.data), extended=msg.is_extended_id,
                                             rtr=msg.is_remote_frame)
            return
        queued = max(at_s, self.sim.now_s)
        heapq.heappush(self.tx_heap, (msg.arbitration_id, next(self._seq), queued, msg))
        depth = len(self.tx_heap)
        if depth > stats.max_queue_depth.get(self.node_name, 0):
            stats.max_queue_depth[self.node_name] = depth

    def _recv_internal(self, timeout):
        if self.sim.clock == "wall":
            return self._recv_wall(timeout), False
        if self.rx_queue:
            return self.rx_queue.popleft(), False
        return None, False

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
        super().shutdown()
