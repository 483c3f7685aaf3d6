"""Fault campaigns: the scenario's [[faults]] as hooks every runtime calls.

A FaultPlan resolves each FaultConfig (scenario.model) once: its frame (a DBC message
name such as ActuatorCmd_2, a pattern over those names such as "ActuatorCmd_*" or "*",
or an id such as "0x000"), its window in simulation time (from_s <= t <= to_s; a
negative to_s is the end of the run) and its random generator. Every random draw comes
from numpy Generators seeded from the scenario's seed and the fault's index (and, for
loss, the receiver's name), so a run is reproduced exactly by its scenario: the same
seed loses the same frames, flips the same bits.

Hooks (the runtime calls them; nothing here reaches into a runtime):

- plan.lost(receiver, msg, t_s) -> bool: the receiver ("GW", "ECU_3", ...) loses msg.
  Independent draws per receiver; "monitor" never loses (the bus log shows what was on
  the wire). Call it where a receiver reads a frame, before anything else sees it.
- plan.corrupt(msg, t_s) -> msg: one seeded random bit of the data flipped with the
  fault's probability (a copy; msg itself is untouched). Call it once per frame on the
  transmit path (TxFaults wraps a sender's bus to do it), so every receiver and the log
  see the same frame: a corruption the CAN CRC missed. RxFaults wraps a receiver's bus
  with lost() and a detector's own_frame() (nodes.ids), so its receive path needs no
  change.
- plan.silent(vehicle, t_s) -> bool: that vehicle's ECU does nothing (no receive, no
  send) from from_s (to to_s).
- AttackerStage: the attacker node "ATTACKER" on the bus, a stepper stage
  (sim.stepper) that forges, spoofs, replays and floods real frames.
- plan.describe(): one line per fault for the run's header.

The attacker counts its own counter 0, 1, 2, ..., or with follow_counter reads the
frame's counter on the bus and sends the next one, as the genuine sender would: under
E2E alone a forged frame carries a valid CRC, the CRC-8 being public.
"""

from __future__ import annotations

import copy
import fnmatch
import math
import zlib
from collections import Counter, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import can
import numpy as np

from fmu_setm.can_bus.busload import id_key
from fmu_setm.can_bus.codec import ACTUATOR, ALARM, STATE, FrameCodec
from fmu_setm.can_bus.dbc import ALARM_KIND_CODES, RIG_NODE, ecu_node

from fmu_setm.models.plant import OUTPUT_NAMES

from .errors import InputError

# where each quantity sits in a row of plant outputs (as nodes.sensors has them; not
# imported from there, so nodes may use this module)
X, Y, VX, VY = (OUTPUT_NAMES.index(n) for n in ("x_m", "y_m", "vx_mps", "vy_mps"))
ATTACKER_NODE = "ATTACKER"
MONITOR_NODE = "monitor"
GATEWAY_NODE = "GW"
_STD_ID_MAX = 0x7FF
_EXT_ID_MAX = 0x1FFFFFFF
# a transmitter that cannot tell its queue's depth (a real bus) sends at most this many
# frames per step to keep it full; the kernel refuses the rest (ENOBUFS)
FLOOD_BURST = 32
# the bytes a keyless forger overwrites with garbage when the protection cannot give it a
# key of its own: SecOC puts the truncated MAC last in the secured PDU
GARBAGE_MAC_BYTES = 3


@dataclass
class Fault:
    """One resolved [[faults]] entry."""
    index: int
    kind: str
    config: object                 # the FaultConfig as given
    spec: str                      # the frame as given ("" for silent)
    ids: frozenset | None          # the frame ids it applies to; None: every id
    names: tuple                   # the DBC names of ids (empty for an id outside the DBC)
    from_s: float
    to_s: float                    # math.inf: to the end of the run
    victim: int | None = None      # the vehicle a forge/spoof/silent fault is about (1-based)
    victim_kind: str | None = None  # ACTUATOR or STATE for forge/spoof_state
    extended: bool = False         # a flood at a 29-bit id
    about: tuple | None = None     # forge_alarm: (frame id, extended) the alarm names
    rng: np.random.Generator = field(default=None, repr=False)

    def active(self, t_s: float) -> bool:
        return self.from_s <= t_s <= self.to_s

    def matches(self, frame_id: int) -> bool:
        return self.ids is None or frame_id in self.ids

    @property
    def key(self) -> str:
        return f"faults[{self.index}]"

    @property
    def frame_id(self) -> int:
        """The one id of a fault that names one frame."""
        return next(iter(self.ids))


def _seed_entropy(seed: int) -> int:
    # SeedSequence takes non-negative entropy; a scenario's seed may be any integer
    return int(seed) & ((1 << 64) - 1)


def fault_rng(seed: int, index: int, *stream: int) -> np.random.Generator:
    """The generator of fault `index` (and of a sub-stream of it, e.g. one receiver)."""
    return np.random.default_rng(np.random.SeedSequence(_seed_entropy(seed), spawn_key=(index, *stream)))


def _receiver_stream(receiver: str) -> int:
    return zlib.crc32(receiver.encode("utf-8"))


def resolve_frames(spec: str, codec: FrameCodec, key: str) -> tuple[frozenset | None, tuple, bool]:
    """(ids, DBC names, extended) of a fault's frame: an id ("0x000", "130"), a DBC name
    or a pattern over DBC names ("ActuatorCmd_*"; "*" alone: every id, None)."""
    text = spec.strip()
    if text == "*":
        return None, (), False
    try:
        fid = int(text, 0)
    except ValueError:
        fid = None
    if fid is not None:
        if not 0 <= fid <= _EXT_ID_MAX:
            raise InputError(key, f"id {text} is outside 0x000..0x1FFFFFFF")
        try:
            names = (codec.db.get_message_by_frame_id(fid).name,) if fid <= _STD_ID_MAX else ()
        except KeyError:
            names = ()
        return frozenset((fid,)), names, fid > _STD_ID_MAX
    matched = [m for m in codec.db.messages if fnmatch.fnmatchcase(m.name, text)]
    if not matched:
        raise InputError(key, f"no DBC message is named {text!r}; give a name like ActuatorCmd_2 or "
                              "VehicleState_3, a pattern (ActuatorCmd_*), '*' or an id (0x000)")
    return frozenset(m.frame_id for m in matched), tuple(m.name for m in matched), False


def _victim(ids, codec: FrameCodec, key: str, kinds) -> tuple[int, str]:
    if ids is None or len(ids) != 1:
        raise InputError(key, "names one frame (ActuatorCmd_n or VehicleState_n), not a pattern")
    dec = codec.decode(next(iter(ids)), b"")
    if dec is None or dec.kind not in kinds:
        raise InputError(key, "must be " + " or ".join(
            {"actuator": "an ActuatorCmd_n", "state": "a VehicleState_n"}[k] for k in kinds) + " message")
    return dec.vehicle, dec.kind


class FaultPlan:
    """The campaign of one run; hooks for every runtime."""

    def __init__(self, faults: Sequence, seed: int, *, codec: FrameCodec | None = None,
                 n_vehicles: int | None = None):
        """faults: FaultConfig entries (validated by the scenario); n_vehicles: the
        scenario's (a forge or spoof of a vehicle beyond it is an input error)."""
        self.codec = codec if codec is not None else FrameCodec()
        self.seed = int(seed)
        self.faults: list[Fault] = []
        for i, cfg in enumerate(faults):
            self.faults.append(self._resolve(i, cfg, n_vehicles))
        self._loss = [f for f in self.faults if f.kind == "loss"]
        self._corrupt = [f for f in self.faults if f.kind == "corrupt"]
        self._silent = [f for f in self.faults if f.kind == "silent"]
        self.attacks = [f for f in self.faults if f.kind in ("forge", "spoof_state", "forge_alarm", "replay", "flood")]
        # loss: one generator per (fault, receiver), so a receiver's draws do not depend
        # on what other receivers read, nor on the order the runtime serves them in
        self._loss_rng: dict[tuple[int, str], np.random.Generator] = {}
        # what the hooks did, for the summary: lost per receiver, bits flipped
        self.lost_by_receiver: Counter = Counter()
        self.corrupted = 0

    @classmethod
    def from_scenario(cls, sc, codec: FrameCodec | None = None) -> "FaultPlan":
        return cls(sc.faults, sc.seed, codec=codec, n_vehicles=len(sc.vehicles))

    def _resolve(self, i: int, cfg, n_vehicles: int | None) -> Fault:
        key = f"faults[{i}]"
        to_s = math.inf if cfg.to_s < 0 else float(cfg.to_s)
        fault = Fault(index=i, kind=cfg.kind, config=cfg, spec=cfg.frame, ids=None, names=(),
                      from_s=float(cfg.from_s), to_s=to_s, rng=fault_rng(self.seed, i))
        if cfg.kind == "silent":
            fault.victim = int(cfg.vehicle)
            return fault
        fault.ids, fault.names, fault.extended = resolve_frames(cfg.frame, self.codec, f"{key}.frame")
        if cfg.kind in ("forge", "spoof_state"):
            kinds = (STATE,) if cfg.kind == "spoof_state" else (ACTUATOR, STATE)
            fault.victim, fault.victim_kind = _victim(fault.ids, self.codec, f"{key}.frame", kinds)
            if n_vehicles is not None and fault.victim > n_vehicles:
                raise InputError(f"{key}.frame", f"vehicle {fault.victim} is not in the scenario "
                                                 f"(vehicles 1..{n_vehicles})")
        if cfg.kind == "forge_alarm":
            if fault.ids is None or len(fault.ids) != 1:
                raise InputError(f"{key}.frame", "names one alarm frame (IdsAlarm_n or RigAlarm), not a pattern")
            dec = self.codec.decode(fault.frame_id, b"")
            if dec is None or dec.kind != ALARM:
                raise InputError(f"{key}.frame", "a forge_alarm fault sends an alarm frame: IdsAlarm_n or RigAlarm")
            fault.victim, fault.victim_kind = int(dec.vehicle or 0), ALARM
            if n_vehicles is not None and fault.victim > n_vehicles:
                raise InputError(f"{key}.frame", f"vehicle {fault.victim} is not in the scenario "
                                                 f"(vehicles 1..{n_vehicles})")
            about, _, about_ext = resolve_frames(cfg.about, self.codec, f"{key}.about")
            if about is None or len(about) != 1:
                raise InputError(f"{key}.about", "names one frame (ActuatorCmd_2, 0x082), not a pattern")
            fault.about = (next(iter(about)), about_ext)
        if cfg.kind == "flood" and (fault.ids is None or len(fault.ids) != 1):
            raise InputError(f"{key}.frame", "a flood sends one id (e.g. 0x000), not a pattern")
        return fault

    # ---- the hooks ------------------------------------------------------------------

    def lost(self, receiver: str, msg, t_s: float) -> bool:
        """True when `receiver` loses msg, read at simulation time t_s."""
        if not self._loss or receiver == MONITOR_NODE:
            return False
        fid = msg.arbitration_id
        lost = False
        for f in self._loss:
            if f.matches(fid) and f.active(t_s):
                # every matching fault draws, lost or not: its stream stays aligned
                if self._receiver_rng(f, receiver).random() < f.config.probability:
                    lost = True
        if lost:
            self.lost_by_receiver[receiver] += 1
        return lost

    def _receiver_rng(self, f: Fault, receiver: str) -> np.random.Generator:
        rng = self._loss_rng.get((f.index, receiver))
        if rng is None:
            rng = self._loss_rng[(f.index, receiver)] = fault_rng(self.seed, f.index, 1, _receiver_stream(receiver))
        return rng

    def corrupt(self, msg, t_s: float):
        """msg, or a copy of it with one bit of its data flipped per corrupt fault that
        hits it (probability per frame, bit drawn uniformly over the data)."""
        if not self._corrupt:
            return msg
        data = None
        for f in self._corrupt:
            if not (f.matches(msg.arbitration_id) and f.active(t_s)):
                continue
            if f.rng.random() >= f.config.probability:
                continue
            if data is None:
                data = bytearray(msg.data)
            if not data:
                continue
            bit = int(f.rng.integers(0, 8 * len(data)))
            data[bit // 8] ^= 1 << (bit % 8)
            self.corrupted += 1
        if data is None or data == msg.data:
            return msg
        out = copy.copy(msg)
        out.data = data
        return out

    def silent(self, vehicle: int, t_s: float) -> bool:
        """True when vehicle's (1-based) ECU is silent at t_s."""
        return any(f.victim == vehicle and f.active(t_s) for f in self._silent)

    def silent_from_s(self, vehicle: int) -> float | None:
        """When vehicle's ECU first falls silent (None: never)."""
        starts = [f.from_s for f in self._silent if f.victim == vehicle]
        return min(starts) if starts else None

    @property
    def has_attacker(self) -> bool:
        return bool(self.attacks)

    @property
    def loses(self) -> bool:
        """Some receiver may lose frames (a loss fault)."""
        return bool(self._loss)

    @property
    def corrupts(self) -> bool:
        """Some frame may be corrupted on the wire (a corrupt fault)."""
        return bool(self._corrupt)

    @property
    def silences(self) -> bool:
        """Some ECU falls silent (a silent fault)."""
        return bool(self._silent)

    def __bool__(self) -> bool:
        return bool(self.faults)

    def describe(self) -> list[str]:
        """One line per fault, for the run's header."""
        return [_describe(f) for f in self.faults]

    def stats(self) -> dict:
        return {"lost_by_receiver": dict(sorted(self.lost_by_receiver.items())), "corrupted": self.corrupted}


def _frame_text(f: Fault) -> str:
    if f.ids is None:
        return "every frame"
    if len(f.ids) == 1:
        fid = f.frame_id
        idtxt = f"0x{id_key(fid, f.extended)}"
        return f"{f.names[0]} ({idtxt})" if f.names else idtxt
    return f"{f.spec} ({len(f.ids)} ids)"


def _window_text(f: Fault) -> str:
    if math.isinf(f.to_s):
        return f"from {f.from_s:g} s"
    return f"{f.from_s:g} s to {f.to_s:g} s"


def _describe(f: Fault) -> str:
    c = f.config
    what = _frame_text(f)
    rate = ("back to back" if c.rate_hz == 0 else f"at {c.rate_hz:g} Hz" if c.rate_hz >= 1.0
            else f"every {1.0 / c.rate_hz:.3g} s")
    if f.kind == "loss":
        text = f"{what} lost at every receiver, p = {c.probability:g}"
    elif f.kind == "corrupt":
        text = f"one bit of {what} flipped, p = {c.probability:g}"
    elif f.kind == "silent":
        text = f"ECU_{f.victim} silent"
    elif f.kind == "replay":
        text = f"{what} replayed {c.delay_s:g} s later"
    elif f.kind == "flood":
        text = f"{what} flooded {rate}"
    elif f.kind == "forge_alarm":
        fid, ext = f.about
        end = "ended" if c.cleared else "started"
        text = f"{what} {rate}: {c.alarm_kind} of 0x{id_key(fid, ext)} {end}"
    else:
        keys = "victim's key" if c.with_keys else "no key"
        if f.victim_kind == ACTUATOR:
            lie = f"force ({c.force_x_n:g}, {c.force_y_n:g}) N"
        else:
            lie = f"offset ({c.offset_m[0]:g}, {c.offset_m[1]:g}) m"
        text = f"{what} {rate}, {lie}, {keys}"
    if f.kind in ("forge", "spoof_state", "forge_alarm") and c.follow_counter:
        text += ", counter+1"
    return f"{f.key} {f.kind}: {text}, {_window_text(f)}"


# ---- the transmit path ------------------------------------------------------------------

class TxFaults:
    """A python-can bus whose send() passes every frame through plan.corrupt first: wrap
    each sender's node with it so the corruption is on the wire (once per frame)."""

    def __init__(self, bus, plan: FaultPlan, clock: Callable[[], float] | None = None):
        """clock: the simulation time of a send (None: the frame's timestamp, which
        every sender of a simulated bus stamps with simulation time)."""
        self._bus = bus
        self._plan = plan
        self._clock = clock

    def send(self, msg, timeout=None):
        t_s = self._clock() if self._clock is not None else msg.timestamp
        return self._bus.send(self._plan.corrupt(msg, t_s), timeout)

    def __getattr__(self, name):
        return getattr(self._bus, name)


class RxFaults:
    """A python-can bus whose recv() leaves out what `receiver` loses (plan.lost) and, with
    a detector (nodes.ids.IntrusionDetector), the frames carrying the receiver's own ids
    (own_frame: a spoofing alarm, the frame dropped). Wrap an ECU's node with it and its
    receive path needs no change. recv(timeout) returns the next frame that passes among
    those already delivered (polling: recv(0))."""

    def __init__(self, bus, receiver: str, plan: FaultPlan | None = None, detector=None,
                 clock: Callable[[], float] | None = None):
        """clock: the simulation time of a read (None: the frame's timestamp, which a
        simulated bus stamps with simulation time)."""
        self._bus = bus
        self._receiver = receiver
        self._plan = plan
        self._detector = detector
        self._clock = clock

    def recv(self, timeout=None):
        while True:
            msg = self._bus.recv(timeout)
            if msg is None:
                return None
            t_s = self._clock() if self._clock is not None else msg.timestamp
            if self._plan is not None and self._plan.lost(self._receiver, msg, t_s):
                continue
            if self._detector is not None and self._detector.own_frame(self._receiver, msg, t_s):
                continue
            return msg

    def send(self, msg, timeout=None):
        # the detector's own-id check knows what this node sent (a copy of it is a replay)
        if self._detector is not None:
            self._detector.own_sent(self._receiver, msg, self._clock() if self._clock is not None else msg.timestamp)
        return self._bus.send(msg, timeout)

    def __getattr__(self, name):
        return getattr(self._bus, name)


# ---- the attacker -------------------------------------------------------------------------

@dataclass
class AttackCounters:
    """What the attacker put on the bus (or tried to), per fault index."""
    sent: Counter = field(default_factory=Counter)
    refused: Counter = field(default_factory=Counter)   # the transmit queue or kernel said no


class AttackerStage:
    """The attacker node "ATTACKER": a stage of sim.stepper.run_steps.

    before(k, t_s) hears the bus on its own node (put it after the stage that advances a
    simulated bus, so it hears what was delivered by t_s), or with listen="dispatch"
    only drains its node and hears through on_frame(msg, t_s) (dispatched with the
    monitor, which also hears the attacker's own frames: those are told apart and never
    replayed again); after(k, t_s, rows) sends what is due at t_s, stamped t_s:

    - forge ActuatorCmd_n: force_x_n / force_y_n at rate_hz, its own counter 0, 1, 2, ...
      (follow_counter: the one after the counter last heard on the frame);
      forge_alarm: the alarm frame of the reporter, about `about`, started or cleared;
      forge (or spoof_state) VehicleState_n: the victim's true state from rows (plant
      outputs, scenario order) with its position moved by offset_m;
    - replay: every frame of `frame` heard, again delay_s after it was heard (only
      replays due inside the window);
    - flood: the id at rate_hz; rate_hz 0: back to back, the transmit queue kept full.

    protection_sender_factory(node) -> an object with message(frame_id, pdu, t_s) ->
    can.Message (can_bus.protection's sender): a forger with_keys asks it for the
    victim's node ("ECU_n"), one without for "ATTACKER" (a key of its own, so its MACs
    are wrong); if the factory refuses "ATTACKER" (no key), it builds the victim's frame
    layout and overwrites the last GARBAGE_MAC_BYTES bytes with random ones. None: the
    frames are the codec's plain E2E frames (counter and public CRC)."""

    def __init__(self, plan: FaultPlan, bus_node, protection_sender_factory=None,
                 codec: FrameCodec | None = None, *, bus_time_is_simulation: bool = True,
                 tx_queue_depth: int | None = None, listen: str = "node"):
        self.plan = plan
        self.bus = bus_node
        self.codec = codec if codec is not None else plan.codec
        self.factory = protection_sender_factory
        self.bus_time_is_simulation = bus_time_is_simulation
        self.tx_queue_depth = tx_queue_depth
        if listen not in ("node", "dispatch"):
            raise ValueError(f"listen must be 'node' or 'dispatch', not {listen!r}")
        self.counters = AttackCounters()
        self._forges = [f for f in plan.attacks if f.kind in ("forge", "spoof_state", "forge_alarm")]
        # a counter-following forger: fault index -> the alive counter last heard on its frame
        self._follow = {f.index: None for f in self._forges if f.config.follow_counter}
        self._floods = [f for f in plan.attacks if f.kind == "flood"]
        self._replays = [f for f in plan.attacks if f.kind == "replay"]
        # frames due: per replay fault, (due_s, msg) in hearing order
        self._pending: dict[int, deque] = {f.index: deque() for f in self._replays}
        self._tx_counter: Counter = Counter()
        self._senders: dict[str, object] = {}
        self._garbage: dict[int, bool] = {}
        # on_frame from outside (the monitor's dispatch) sees the attacker's own frames:
        # remember them, so a replay is not recorded and replayed again
        self._external = listen == "dispatch"
        self._echo: Counter = Counter()

    # ---- hearing ----

    def before(self, k: int, t_s: float) -> None:
        recv = getattr(self.bus, "recv", None)
        if recv is None:
            return
        # drain always: frames left on the node would pile up for the whole run
        while True:
            msg = recv(0.0)
            if msg is None:
                break
            if not self._external:
                self._hear(msg, t_s)

    def on_frame(self, msg, t_s: float) -> None:
        """A frame of the bus read at t_s (listen="dispatch"; ignored with
        listen="node", where the attacker's own node is its ear)."""
        if not self._external:
            return
        key = (msg.arbitration_id, bytes(msg.data))
        if self._echo[key]:
            self._echo[key] -= 1
            if not self._echo[key]:
                del self._echo[key]
            return
        self._hear(msg, t_s)

    def _hear(self, msg, t_s: float) -> None:
        if self._follow:
            for f in self._forges:
                if f.index in self._follow and msg.arbitration_id == f.frame_id and not msg.is_extended_id:
                    counter = self._counter_of(msg)
                    if counter is not None:
                        self._follow[f.index] = counter
        if not self._replays:
            return
        t_heard = msg.timestamp if self.bus_time_is_simulation else t_s
        for f in self._replays:
            if f.matches(msg.arbitration_id):
                due = t_heard + f.config.delay_s
                if due <= f.to_s:
                    self._pending[f.index].append((due, msg))

    # ---- sending ----

    def after(self, k: int, t_s: float, rows) -> None:
        for f in self._forges:
            if f.active(t_s):
                self._forge(f, t_s, rows)
        for f in self._replays:
            q = self._pending[f.index]
            while q and q[0][0] <= t_s:
                due, msg = q.popleft()
                if due >= f.from_s:
                    self._send(f, _restamp(msg, t_s))
        for f in self._floods:
            if f.active(t_s):
                self._flood(f, t_s)

    def _due(self, f: Fault, t_s: float) -> int:
        """How many frames of a rate fault are due by t_s and not sent yet."""
        rate = f.config.rate_hz
        n_due = int(math.floor((t_s - f.from_s) * rate + 1e-9)) + 1
        return max(n_due - self._tx_counter[f.index], 0)

    def _counter_of(self, msg) -> int | None:
        """The alive counter a frame carries (a secured frame's in its authentic PDU)."""
        try:
            n = self.codec.length_bytes(msg.arbitration_id)
        except KeyError:
            return None
        dec = self.codec.decode(msg.arbitration_id, bytes(msg.data[:n]))
        return None if dec is None else dec.counter

    def _forge(self, f: Fault, t_s: float, rows) -> None:
        for _ in range(self._due(f, t_s)):
            counter = self._tx_counter[f.index]
            self._tx_counter[f.index] += 1
            if f.index in self._follow:
                heard = self._follow[f.index]
                counter = 0 if heard is None else heard + 1
                self._follow[f.index] = counter
            c = f.config
            if f.victim_kind == ALARM:
                fid, ext = f.about
                pdu = self.codec.encode_alarm(f.victim, ALARM_KIND_CODES.index(c.alarm_kind), fid, ext, c.cleared,
                                              counter)
            elif f.victim_kind == ACTUATOR:
                pdu = self.codec.encode_actuator(f.victim, c.force_x_n, c.force_y_n, counter)
            else:
                row = rows[f.victim - 1]
                pdu = self.codec.encode_state(f.victim, row[X] + c.offset_m[0], row[Y] + c.offset_m[1],
                                              row[VX], row[VY], counter)
            self._send(f, self._secure(f, pdu, t_s))

    def _secure(self, f: Fault, pdu: bytes, t_s: float):
        fid = f.frame_id
        if self.factory is None:
            return can.Message(arbitration_id=fid, data=pdu, timestamp=t_s, is_extended_id=False)
        victim = RIG_NODE if f.victim_kind == ALARM and f.victim == 0 else ecu_node(f.victim)
        node = victim if f.config.with_keys else ATTACKER_NODE
        sender = self._sender(node)
        garbage = False
        if sender is None:
            sender, garbage = self._sender(victim), True
        msg = sender.message(fid, pdu, t_s)
        if garbage:
            data = bytearray(msg.data)
            n = min(GARBAGE_MAC_BYTES, len(data))
            data[len(data) - n:] = f.rng.bytes(n)
            msg.data = data
        return msg

    def _sender(self, node: str):
        if node not in self._senders:
            try:
                self._senders[node] = self.factory(node)
            except (KeyError, ValueError, LookupError):
                self._senders[node] = None   # the protection has no key for this node
        return self._senders[node]

    def _flood(self, f: Fault, t_s: float) -> None:
        fid = f.frame_id
        try:
            n_bytes = self.codec.length_bytes(fid) if not f.extended else 8
        except KeyError:
            n_bytes = 8
        if f.config.rate_hz > 0:
            n = self._due(f, t_s)
            self._tx_counter[f.index] += n
        else:
            n = self._room()
        for _ in range(n):
            msg = can.Message(arbitration_id=fid, data=f.rng.bytes(n_bytes), timestamp=t_s,
                              is_extended_id=f.extended)
            if not self._send(f, msg):
                break

    def _room(self) -> int:
        """Frames the attacker's transmit queue can take now."""
        heap = getattr(self.bus, "tx_heap", None)
        depth = self.tx_queue_depth or getattr(self.bus, "tx_queue_depth", None)
        if heap is not None and depth is not None:
            return max(depth - len(heap), 0)
        return FLOOD_BURST

    def _send(self, f: Fault, msg) -> bool:
        try:
            self.bus.send(msg)
        except can.CanError:
            self.counters.refused[f.index] += 1
            return False
        self.counters.sent[f.index] += 1
        if self._external:
            self._echo[(msg.arbitration_id, bytes(msg.data))] += 1
        return True

    def stats(self) -> dict:
        """Frames sent per fault ("faults[i]" -> n) and refused by a full queue."""
        return {"sent": {f"faults[{i}]": n for i, n in sorted(self.counters.sent.items())},
                "refused": {f"faults[{i}]": n for i, n in sorted(self.counters.refused.items())}}


def _restamp(msg, t_s: float):
    out = copy.copy(msg)
    out.data = bytearray(msg.data)
    out.timestamp = t_s
    out.is_rx = False
    out.channel = None
    return out


def fault_receivers(n_vehicles: int) -> list[str]:
    """The receivers plan.lost knows by name: the gateway and every ECU."""
    return [GATEWAY_NODE] + [ecu_node(i + 1) for i in range(n_vehicles)]


__all__ = ["ATTACKER_NODE", "AttackerStage", "Fault", "FaultPlan", "RxFaults", "TxFaults", "fault_receivers",
           "fault_rng", "resolve_frames"]
