"""FMI 2.0 co-simulation wrapper of one vehicle's ECU (fmu_setm.nodes.ecu.Ecu).

Sensors in (the plant's position and speed), the event-triggered frames out, and the
neighbours' state frames in, as Integer signals (can_bus.fmi_frames). The scenario the
FMU was exported for is in its resources; the parameter `vehicle` picks the vehicle.

Within doStep(t, h) the ECU samples its inputs as they are at t, takes the state frames
delivered by t, evaluates its trigger at t and, on an event, puts out the actuator
command and its state broadcast stamped t: the same step as the package's own master.
Needs the fmu-setm package importable in the interpreter that runs the FMU.

Faults and security as in the in-process run: the scenario's protection (e2e, or
secoc with 16-byte slots carrying CAN FD frames, can_bus.fmi_frames); a [[faults]]
silent entry makes it do nothing (no frame read, none sent; `silent` is 1); the bus
FMU draws the losses at its receiver (rx{k}_unheard > 0: the frame in slot k was lost)
and says which neighbours to distrust (`distrusted`, bit j-1 for vehicle j; its
intrusion alarms); a silent or distrusted neighbour is watched through the radar
inputs radar{k}_x_m, _y_m, _vx_mps, _vy_mps (the neighbour's plant outputs:
degraded mode, `degraded`); `alarms` counts its receiver's replay and auth_failure
alarms (episodes, as its own detector sees them), and rx_alarm_events with
rx_alarm{m}_id, _kind, _time_s hand each alarm its receiver raised to the bus, whose
detector lists them with the node name ECU_n, as the in-process run's one detector does
(the step's alarms in positions 1.., at most one per neighbour slot: one frame per slot
per step, one alarm per frame).

No frame input stops it. A slot's count is read modulo 2**32: an advance of 1 .. 2**31 - 1
is that many frames (all but the last superseded in the one-frame mailbox), anything else
is a count that went backwards; such a frame, one delivered after t + h or before the slot's
previous frame, and one the end-to-end check refuses (CRC, counter, length) are ignored,
counted in `frames_rejected` and logged as warnings (the first ones, then every
LOG_EVERY-th). The FMU state (getFMUstate / setFMUstate) is restored exactly.
"""

import math
from collections import deque

import can

from fmu_setm.can_bus import fmi_frames
from fmu_setm.can_bus.codec import FrameCodec
from fmu_setm.can_bus.dbc import actuator_frame_id, state_frame_id
from fmu_setm.faults import FaultPlan
from fmu_setm.fmi.fmi2.slave import ScenarioSlave
from fmu_setm.fmi.system import (GRID_TOLERANCE_S, RX_ALARM_COUNT, frame_bytes, grid_step, rx_alarm_names,
                                 rx_alarm_slot_values, rx_alarm_slots, slot_variables)
from fmu_setm.models.fmi_slave import (COMMUNICATION_TOLERANCE_S, Boolean, Fmi2Causality, Fmi2Status, Integer,
                                       Real, int32)
from fmu_setm.nodes.ecu import Ecu, apply_distrust_mask
from fmu_setm.nodes.ids import detector_from_scenario
from fmu_setm.nodes.sensors import SENSORS as _SENSORS
from fmu_setm.scenario import neighbour_slots, slot_count

_P, _IN, _OUT = Fmi2Causality.parameter, Fmi2Causality.input, Fmi2Causality.output
_DIAGNOSTICS = (("force_x_cmd_n", "longitudinal force of the last actuator frame (as decoded)"),
                ("force_y_cmd_n", "lateral force of the last actuator frame (as decoded)"),
                ("z1_x_m", "formation (consensus) error, longitudinal"),
                ("z1_y_m", "formation (consensus) error, lateral"),
                ("z2_x", "transformed speed error, longitudinal (dimensionless map)"),
                ("z2_y", "transformed speed error, lateral (dimensionless map)"))
# rejected frames logged one by one at first, then one line every LOG_EVERY
LOG_FIRST = 10
LOG_EVERY = 1000
# what the ECU's radar/lidar measures of each neighbour (its degraded mode): the
# neighbour's plant outputs of these names
RADAR = ("x_m", "y_m", "vx_mps", "vy_mps")
# the receiver statistics (can_bus.e2e, can_bus.secoc) that count a refused frame
_REFUSED_KEYS = ("drops_crc", "drops_counter", "unknown", "auth_failures", "replays", "no_key")
_COUNT_SPAN = 1 << 32
_BACKWARDS = 1 << 31


class _SlotBus:
    """What the ECU sees of the bus inside the FMU: the frames handed in this step, and
    a record of the frames it sends."""

    def __init__(self):
        self.rx = deque()
        self.sent = []

    def recv(self, timeout=None):
        return self.rx.popleft() if self.rx else None

    def send(self, msg, timeout=None):
        self.sent.append(msg)


class FmuSetmEcu(ScenarioSlave):
    """One vehicle's ECU of the platoon: RBF-adaptive backstepping through the
    constraint map, switched event-triggered updates, frames as Integer signals."""

    CAN_GET_AND_SET_STATE = True
    # immutable, and shared with the ECU's objects: kept by reference in a state
    STATE_SHARED = frozenset({"_scenario", "_codec", "_slots", "_tx", "_radar", "_slot_vehicles"})

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.author = "fmu-setm"
        self.description = ("Vehicle ECU: state-constrained formation control with a switched "
                            "event-triggered mechanism; frames as Integer signals")
        self._scenario = sc = self._scenario_from_resources()
        n_slots = slot_count(sc)
        # 8-byte slots, or 16 with format words for SecOC's CAN FD frames (can_bus.fmi_frames)
        nb = frame_bytes(sc)
        self.add(Integer, "vehicle", 1, _P, f"which vehicle of the scenario (1..{len(sc.vehicles)})")
        for name, text in _SENSORS:
            self.add(Real, name, 0.0, _IN, text)
        self.add(Boolean, "sensors_valid", True, _IN,
                 "the plant's signal qualifier: while false the ECU does not run its control "
                 "(a master that passes 0 before it has read the plant's outputs)")
        self._slots = []
        for k in range(1, n_slots + 1):
            slot = fmi_frames.Slot(f"rx{k}", with_time=True, data_bytes=nb)
            self._add_slot(slot, _IN, f"the state frames of this vehicle's neighbour {k} (in ascending "
                                      "vehicle number)")
            self._slots.append(slot)
        self._radar = []
        for k in range(1, n_slots + 1):
            names = tuple(radar_name(k, q) for q in RADAR)
            for name, q in zip(names, RADAR):
                self.add(Real, name, 0.0, _IN, f"radar/lidar: {q} of this vehicle's neighbour {k} (read only "
                                               "while it is silent or distrusted)")
            self._radar.append(names)
        for k in range(1, n_slots + 1):
            self.add(Integer, unheard_name(k), 0, _IN,
                     f"frames of slot {k} delivered since the last one this ECU's receiver heard (the bus "
                     "draws the [[faults]] losses; 0: it heard the one in the slot)")
        self.add(Integer, "distrusted", 0, _IN,
                 "neighbours to distrust (the bus's intrusion alarms): bit j-1 for vehicle j")
        self._tx = {}
        for kind, text in (("actuator", "actuator command frame"), ("state", "state broadcast frame")):
            slot = fmi_frames.Slot(f"tx_{kind}", data_bytes=nb)
            self._add_slot(slot, _OUT, f"its {text}s")
            self._tx[kind] = slot
        self.add(Integer, "updates", 0, _OUT, "control updates (events) so far")
        self.add(Integer, "frames_rejected", 0, _OUT,
                 "state frames ignored so far: count gone backwards, delivery time after the "
                 "step or before the slot's previous frame, or refused by the end-to-end check")
        for name, text in _DIAGNOSTICS:
            self.add(Real, name, 0.0, _OUT, text)
        self.add(Integer, "alarms", 0, _OUT, "intrusion alarms (replay, auth_failure) its receiver raised so far")
        self.add(Integer, RX_ALARM_COUNT, 0, _OUT,
                 "frames its receiver refused with an alarm so far (replayed, not authentic): the bus's "
                 "detector takes this step's from rx_alarm{m}_*")
        self._rx_alarm_outputs = [rx_alarm_names(m) for m in range(1, rx_alarm_slots(sc) + 1)]
        for m, (fid, kind, time) in enumerate(self._rx_alarm_outputs, start=1):
            self.add(Integer, fid, 0, _OUT, f"frame id of the {_ordinal(m)} receiver alarm of the step")
            self.add(Integer, kind, 0, _OUT, f"kind of the {_ordinal(m)} receiver alarm of the step: 1 replay, "
                                             "2 auth_failure, 0 other")
            self.add(Real, time, 0.0, _OUT, f"time [s] of the {_ordinal(m)} receiver alarm of the step")
        self.add(Integer, "silent", 0, _OUT, "1 while a [[faults]] silent entry has this ECU dead, else 0")
        self.add(Integer, "degraded", 0, _OUT,
                 "neighbours it keeps the spacing to from its own sensors now (silent or distrusted): "
                 "bit j-1 for vehicle j")
        self._ecu = None

    def _initialise(self):
        sc = self._scenario
        if not 1 <= self.vehicle <= len(sc.vehicles):
            return [f"vehicle must be in 1..{len(sc.vehicles)}, got {self.vehicle}"]
        i = self.vehicle - 1
        self._codec = codec = FrameCodec()
        self._bus = _SlotBus()
        keyed, problem = self._with_bundled_keys(sc)
        if problem:
            return [problem]
        try:
            # the scenario's protection (Ecu.from_scenario's default: its keys from the
            # copy in the resources) and fault campaign
            self._ecu = Ecu.from_scenario(keyed, self.vehicle, self._bus, codec=codec, bus_time_is_simulation=True)
            self._plan = FaultPlan.from_scenario(sc, codec)
        except Exception as err:   # InputError: the scenario's keys or faults
            return [f"scenario: {err}"]
        self._step_s = sc.step_s
        self._name = f"ECU_{self.vehicle}"
        self._ids = detector_from_scenario(sc, codec=codec, name=self._name, bus_time_is_simulation=True)
        self._ids.watch(self._name, self._ecu.rx)
        self._distrusted = 0
        self.alarms = 0
        setattr(self, RX_ALARM_COUNT, 0)
        self._rx_alarms_relayed = 0
        self.silent = 0
        self._slot_vehicles = [j + 1 for j in neighbour_slots(sc, i)]
        self._slot_ids = [state_frame_id(j + 1) for j in neighbour_slots(sc, i)]
        self._last_count = [0] * len(self._slot_ids)
        self._last_time_s = [-math.inf] * len(self._slot_ids)
        self._e2e_rejected = 0
        self.frames_rejected = 0
        self._act_id = actuator_frame_id(self.vehicle)
        self._kind_of = {self._act_id: "actuator", state_frame_id(self.vehicle): "state"}
        self._warned_invalid = False
        return []

    def _step(self, t_s, h_s):
        # the ECU samples at t = k step_s, as in-process: masters that keep time as an
        # integer of ticks (libcosim) hand over k * step_s rounded differently, and the
        # rules that compare times (the drift prediction, the minimum inter-event time)
        # must see the same instants under every master
        _, on_grid = grid_step(t_s, self._start_time_s, self._step_s)
        if abs(t_s - on_grid) <= GRID_TOLERANCE_S:
            t_s = on_grid
        if not self.sensors_valid:
            if not self._warned_invalid:
                self.log(f"t={t_s!r}: sensors_valid is false: no control update until the plant's "
                         "outputs arrive", Fmi2Status.warning)
                self._warned_invalid = True
            return True
        ecu, bus, plan = self._ecu, self._bus, self._plan
        self._apply_distrust(t_s)
        if plan.silences and plan.silent(self.vehicle, t_s):
            # a dead ECU: nothing read (the frames handed in are gone, as a full mailbox
            # drops them), nothing sent; what it computed last stays
            self.silent = 1
            for k in range(len(self._slot_ids)):
                self._last_count[k] = getattr(self, self._slots[k].count)
            return True
        self.silent = 0
        arrived = []
        # a master that steps the bus before the ECU hands over frames of [t, t + h]
        t_end_s = t_s + h_s + COMMUNICATION_TOLERANCE_S
        for k, frame_id in enumerate(self._slot_ids):
            slot = self._slots[k]
            count_name, time_name = slot.count, slot.time
            count = getattr(self, count_name)
            if count == self._last_count[k]:
                continue
            advance = (count - self._last_count[k]) % _COUNT_SPAN
            self._last_count[k] = count   # a restarted sender is heard from its next frame
            time_s = getattr(self, time_name)
            why = ("its count went backwards" if advance >= _BACKWARDS else
                   f"it was delivered at {time_s!r} s, after this step's end" if time_s > t_end_s else
                   f"it was delivered at {time_s!r} s, before the slot's previous frame"
                   if time_s < self._last_time_s[k] else "")
            if not why:
                try:
                    data, fd, brs = slot.read(self, self._codec.length_bytes(frame_id))
                except ValueError as err:
                    why = str(err)
            if why:
                self._reject(t_s, f"state frame 0x{frame_id:03X} (input {count_name}={count}) ignored: {why}")
                continue
            self._last_time_s[k] = time_s
            unheard = int(getattr(self, unheard_name(k + 1)))
            if unheard:
                # the campaign made this receiver lose the frame in the slot (with fewer
                # than the advance it heard an earlier one of this step, whose data the
                # one-frame slot no longer holds): as lost, a receiver never sees it
                continue
            # the input is a one-frame mailbox: the bus may have delivered more than
            # one frame of this id within the step (a queue emptying after overload)
            ecu.rx.superseded(frame_id, advance - 1)
            arrived.append(can.Message(arbitration_id=frame_id, is_extended_id=False, timestamp=time_s,
                                       data=data, is_fd=fd, bitrate_switch=brs))
        # the bus delivered them in time order
        bus.rx.extend(sorted(arrived, key=lambda m: m.timestamp))
        refused = self._e2e_refused()
        ecu.receive(t_s, self.x_m)
        refused = self._e2e_refused() - refused
        if refused:
            self._reject(t_s, f"{refused} state frame(s) refused by the end-to-end check (CRC, counter "
                              "or length)", refused)
        fired = ecu.step(t_s, self.x_m, self.y_m, self.vx_mps, self.vy_mps, _Radar(self))
        for msg in bus.sent:
            slot = self._tx[self._kind_of[msg.arbitration_id]]
            setattr(self, slot.count, int32(getattr(self, slot.count) + 1))
            slot.write(self, msg)
            if msg.arbitration_id == self._act_id:
                # the authentic PDU leads a secured frame (can_bus.secoc)
                n = self._codec.length_bytes(msg.arbitration_id)
                values = self._codec.decode(msg.arbitration_id, bytes(msg.data[:n])).values
                self.force_x_cmd_n = values["force_x_n"]
                self.force_y_cmd_n = values["force_y_n"]
        bus.sent.clear()
        if fired:
            self.updates = int32(self.updates + 1)
        e = ecu.last_errors
        self.z1_x_m, self.z1_y_m = e.z1
        self.z2_x, self.z2_y = e.z2
        self._relay_rx_alarms(t_s)
        self._ids.poll(t_s)
        self.alarms = int32(len(self._ids.alarms))
        mask = 0
        for j in ecu.degraded:
            mask |= 1 << (j - 1)
        self.degraded = int32(mask)
        return True

    def _relay_rx_alarms(self, t_s):
        """This step's receiver alarms to the rx_alarm outputs, for the bus's detector."""
        alarms = self._ecu.rx.alarms
        done = self._rx_alarms_relayed
        if len(alarms) == done:
            return
        new = alarms[done:]
        self._rx_alarms_relayed = len(alarms)
        setattr(self, RX_ALARM_COUNT, int32(getattr(self, RX_ALARM_COUNT) + len(new)))
        outputs = self._rx_alarm_outputs
        if len(new) > len(outputs):
            self.log(f"t={t_s!r}: {len(new)} receiver alarms in one step, {len(outputs)} outputs: the bus "
                     f"lists the first {len(outputs)}", Fmi2Status.warning)
        for names, values in zip(outputs, rx_alarm_slot_values(new, len(outputs), t_s)):
            for name, value in zip(names, values):
                setattr(self, name, int32(value) if isinstance(value, int) else value)

    def _apply_distrust(self, t_s):
        """The bus's intrusion alarms: distrust (trust again) the neighbours it names."""
        self._distrusted = apply_distrust_mask(self._ecu, int(self.distrusted) & 0xFFFFFFFFFFFFFFFF,
                                               self._distrusted, t_s)

    def _add_slot(self, slot, causality, what):
        for name, kind, text in slot_variables(slot, what):
            self.add(Real if kind == "Real" else Integer, name, 0.0 if kind == "Real" else 0, causality, text)

    def _e2e_refused(self) -> int:
        stats = self._ecu.rx.stats()
        return sum(int(stats.get(k, 0) or 0) for k in _REFUSED_KEYS)

    def _reject(self, t_s, what, n=1):
        before = self.frames_rejected
        self.frames_rejected = int32(before + n)
        if before < LOG_FIRST or before // LOG_EVERY != (before + n) // LOG_EVERY:
            self.log(f"t={t_s!r}: {what}; {before + n} frames rejected so far (the first "
                     f"{LOG_FIRST} are logged, then one line every {LOG_EVERY})", Fmi2Status.warning)


def _ordinal(m: int) -> str:
    return {1: "1st", 2: "2nd", 3: "3rd"}.get(m, f"{m}th")


def radar_name(k: int, quantity: str) -> str:
    """The ECU FMU's input of its radar/lidar's `quantity` of neighbour slot k (1-based)."""
    return f"radar{k}_{quantity}"


def unheard_name(k: int) -> str:
    """The ECU FMU's input: frames of slot k its receiver did not hear (the bus's losses)."""
    return f"rx{k}_unheard"


class _Radar:
    """nodes.ecu's `sensed` inside the FMU: neighbour j's (1-based) (x_m, y_m, vx_mps,
    vy_mps) from the radar inputs of its slot."""

    __slots__ = ("fmu",)

    def __init__(self, fmu):
        self.fmu = fmu

    def get(self, j, default=None):
        fmu = self.fmu
        try:
            k = fmu._slot_vehicles.index(j)
        except ValueError:
            return default
        return tuple(getattr(fmu, name) for name in fmu._radar[k])
