"""FMI 2.0 co-simulation wrapper of one vehicle's ECU (fmu_setm.nodes.ecu.Ecu).

Sensors in (the plant's position and speed), the event-triggered frames out, and the
neighbours' state frames in, as Integer signals (can_bus.fmi_frames). The scenario the
FMU was exported for is in its resources; the parameter `vehicle` picks the vehicle.

Within doStep(t, h) the ECU samples its inputs as they are at t, takes the state frames
delivered by t, evaluates its trigger at t and, on an event, puts out the actuator
command and its state broadcast stamped t: the same step as the package's own master.
Needs the fmu-setm package importable in the interpreter that runs the FMU.
"""

from collections import deque

import can

from pythonfmu import Boolean, Fmi2Causality, Integer, Real
from pythonfmu.enums import Fmi2Status

from can_bus import fmi_frames
from can_bus.codec import FrameCodec
from can_bus.dbc import actuator_frame_id, state_frame_id
from fmu_setm.fmi.slave import ScenarioSlave
from fmu_setm.nodes.ecu import Ecu
from fmu_setm.nodes.sensors import SENSORS as _SENSORS
from fmu_setm.scenario import neighbour_slots, slot_count

_P, _IN, _OUT = Fmi2Causality.parameter, Fmi2Causality.input, Fmi2Causality.output
_DIAGNOSTICS = (("force_x_cmd_n", "longitudinal force of the last actuator frame (as decoded)"),
                ("force_y_cmd_n", "lateral force of the last actuator frame (as decoded)"),
                ("z1_x_m", "formation (consensus) error, longitudinal"),
                ("z1_y_m", "formation (consensus) error, lateral"),
                ("z2_x", "transformed speed error, longitudinal (dimensionless map)"),
                ("z2_y", "transformed speed error, lateral (dimensionless map)"))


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

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.author = "fmu-setm"
        self.description = ("Vehicle ECU: state-constrained formation control with a switched "
                            "event-triggered mechanism; frames as Integer signals")
        self._scenario = sc = self._scenario_from_resources()
        n_slots = slot_count(sc)
        self.add(Integer, "vehicle", 1, _P, f"which vehicle of the scenario (1..{len(sc.vehicles)})")
        for name, text in _SENSORS:
            self.add(Real, name, 0.0, _IN, text)
        self.add(Boolean, "sensors_valid", True, _IN,
                 "the plant's signal qualifier: while false the ECU does not run its control "
                 "(a master that passes 0 before it has read the plant's outputs)")
        self._slots = []
        for k in range(1, n_slots + 1):
            names = fmi_frames.signal_names(f"rx{k}", with_time=True)
            what = f"state frame of this vehicle's neighbour {k} (in ascending vehicle number)"
            self.add(Integer, names[0], 0, _IN, f"frames delivered so far: {what}")
            self.add(Integer, names[1], 0, _IN, f"data bytes 0-3 (little endian): {what}")
            self.add(Integer, names[2], 0, _IN, f"data bytes 4-7 (little endian): {what}")
            self.add(Real, names[3], 0.0, _IN, f"delivery time [s] of the last one: {what}")
            self._slots.append(names)
        self._tx = {}
        for kind, text in (("actuator", "actuator command frame"), ("state", "state broadcast frame")):
            names = fmi_frames.signal_names(f"tx_{kind}")
            self.add(Integer, names[0], 0, _OUT, f"{text}s sent so far")
            self.add(Integer, names[1], 0, _OUT, f"data bytes 0-3 (little endian) of the last {text}")
            self.add(Integer, names[2], 0, _OUT, f"data bytes 4-7 (little endian) of the last {text}")
            self._tx[kind] = names
        self.add(Integer, "updates", 0, _OUT, "control updates (events) so far")
        for name, text in _DIAGNOSTICS:
            self.add(Real, name, 0.0, _OUT, text)
        self._ecu = None

    def _initialise(self):
        sc = self._scenario
        if not 1 <= self.vehicle <= len(sc.vehicles):
            return [f"vehicle must be in 1..{len(sc.vehicles)}, got {self.vehicle}"]
        i = self.vehicle - 1
        self._codec = codec = FrameCodec()
        self._bus = _SlotBus()
        self._ecu = Ecu.from_scenario(sc, self.vehicle, self._bus, codec=codec, bus_time_is_simulation=True)
        self._slot_ids = [state_frame_id(j + 1) for j in neighbour_slots(sc, i)]
        self._last_count = [0] * len(self._slot_ids)
        self._act_id = actuator_frame_id(self.vehicle)
        self._kind_of = {self._act_id: "actuator", state_frame_id(self.vehicle): "state"}
        self._warned_invalid = False
        return []

    def _step(self, t_s, h_s):
        if not self.sensors_valid:
            if not self._warned_invalid:
                self.log(f"t={t_s!r}: sensors_valid is false: no control update until the plant's "
                         "outputs arrive", Fmi2Status.warning)
                self._warned_invalid = True
            return True
        ecu, bus = self._ecu, self._bus
        arrived = []
        for k, frame_id in enumerate(self._slot_ids):
            count_name, lo_name, hi_name, time_name = self._slots[k]
            count = getattr(self, count_name)
            if count != self._last_count[k]:
                # the input is a one-frame mailbox: the bus may have delivered more than
                # one frame of this id within the step (a queue emptying after overload)
                ecu.rx.superseded(frame_id, count - self._last_count[k] - 1)
                self._last_count[k] = count
                arrived.append(can.Message(arbitration_id=frame_id, is_extended_id=False,
                                           timestamp=getattr(self, time_name),
                                           data=fmi_frames.unpack(getattr(self, lo_name),
                                                                  getattr(self, hi_name),
                                                                  self._codec.length_bytes(frame_id))))
        # the bus delivered them in time order
        bus.rx.extend(sorted(arrived, key=lambda m: m.timestamp))
        ecu.receive(t_s, self.x_m)
        fired = ecu.step(t_s, self.x_m, self.y_m, self.vx_mps, self.vy_mps)
        for msg in bus.sent:
            count_name, lo_name, hi_name = self._tx[self._kind_of[msg.arbitration_id]]
            setattr(self, count_name, getattr(self, count_name) + 1)
            lo, hi = fmi_frames.pack(msg.data)
            setattr(self, lo_name, lo)
            setattr(self, hi_name, hi)
            if msg.arbitration_id == self._act_id:
                values = self._codec.decode(msg.arbitration_id, bytes(msg.data)).values
                self.force_x_cmd_n = values["force_x_n"]
                self.force_y_cmd_n = values["force_y_n"]
        bus.sent.clear()
        if fired:
            self.updates += 1
        e = ecu.last_errors
        self.z1_x_m, self.z1_y_m = e.z1
        self.z2_x, self.z2_y = e.z2
        return True
