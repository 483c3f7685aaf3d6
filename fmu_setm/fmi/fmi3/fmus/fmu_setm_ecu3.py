"""FMI 3.0 co-simulation slave of one vehicle's ECU (fmu_setm.nodes.ecu.Ecu) with one
FMI-LS-BUS CAN terminal (`CAN`), for the shim of fmu_setm.fmi.fmi3.slave / fmi3.build.

The non-bus side is the FMI 2.0 ECU FMU's (fmus/fmu_setm_ecu.py), Float64 for Real and
Int32 for Integer: sensors in (x_m, y_m, vx_mps, vy_mps, sensors_valid), the radar inputs
of each neighbour slot, `distrusted`; the command and diagnostics out. The ECU logic is
the same Ecu object, unchanged; only its bus differs: an LsBusCanBus
(can_bus.interfaces.lsbus) instead of the Integer-word frame slots.

The ECU is a periodic task of the scenario's step (step_s) and never returns early
(mightReturnEarlyFromDoStep="false"): FMI-LS-BUS lets a triggered Tx_Clock tick only at
a DoStep's full return (4____network_abstraction.adoc, "Triggered Tx Clocks").

    ExitInitializationMode: the first sample, at the start time, with the inputs as
                  set in Initialization Mode. Its Tx buffer opens with the node's
                  Configuration (CAN_BAUDRATE = [bus] bitrate_bps; on the CAN FD
                  terminal of SecOC also CAN_FD_BAUDRATE = [bus] data_bitrate_bps;
                  ARBITRATION_LOST_BEHAVIOR = BUFFER_AND_RETRANSMIT), then the frames of
                  that sample: CAN.Tx_Clock is active in the Event Mode that follows.
    DoStep(t, h): ends at t + h (full return). Ending on a grid point k step_s it has
                  not sampled, the ECU samples there: it reads the frames delivered so
                  far (recv), evaluates its trigger with the inputs set before this
                  DoStep, and sends (send -> Tx buffer). A DoStep that passes grid points
                  without ending on one, or passes more than one (an importer stepping
                  coarser than step_s), samples once, at its end, and a warning says so
                  (once). Otherwise it only advances. Whenever a Tx buffer is pending at
                  the return (frames, or Format Error answers, or a frame sent again),
                  CAN.Tx_Clock ticks and DoStep returns eventHandlingNeeded.
    Event Mode:   GetClock(CAN.Tx_Clock) true once, GetBinary(CAN.Tx_Data) the buffer
                  (taken from the bus at the first read of the event; a buffer not
                  read in its Event Mode stays pending and ticks again at the next
                  return); SetClock(CAN.Rx_Clock) then SetBinary(CAN.Rx_Data): the
                  buffer is delivered at UpdateDiscreteStates, stamped with the FMU's
                  current time (the event time), and read by the ECU at its next sample.

With CAN.BusNotifications false (its start value; the nested Configuration terminal's
structural parameter) a frame counts as confirmed once taken, and notifications
received are ignored without a word, as the standard asks. Set true in Initialization
Mode, every frame sent awaits the bus simulation's Confirm or sender BusError, which
clears it; after an ArbitrationLost (a bus that discards and notifies, whatever the ECU
configured) the ECU sends the frame again itself (`frames_retransmitted`);
`frames_awaiting` counts those still waiting.
A malformed Rx buffer never fails a call: its faults are counted in
`lsbus_decode_errors` (and logged with logging on), and every corrupt operation (a
fault, or an unknown opCode) is answered with a Format Error carrying its bytes in the
next Tx buffer (`format_errors_sent`). Configuration, Status and Wakeup received are
ignored (a node consumes none of them). Reading CAN.Tx_Data outside Event Mode, and
setting CAN.Rx_Data while CAN.Rx_Clock is not active, are fmi3Error.

The variables depend on the scenario's shape (neighbour slots, receiver alarm outputs):
`model_class(n_slots, n_alarm_slots)` makes the Model class; the FMU's model.py
(written by fmu_setm.fmi.lsbus.terminal.build_ecu_fmu3) calls it. The scenario itself is
read at instantiation from the resources, as the FMI 2.0 ECU reads it.
"""

from __future__ import annotations

import math
from pathlib import Path

from fmu_setm.can_bus import lsbus_can
from fmu_setm.can_bus.codec import FrameCodec
from fmu_setm.can_bus.dbc import actuator_frame_id, state_frame_id
from fmu_setm.can_bus.interfaces.lsbus import LsBusCanBus
from fmu_setm.fmi.fmi3.slave import EVENT, Fmi3Error, Fmi3Slave, Variable
from fmu_setm.fmi.build import with_bundled_keys
from fmu_setm.fmi.lsbus.terminal import (BUS_NOTIFICATIONS, KEY_RESOURCE, SCENARIO_RESOURCE, TERMINAL, member_name,
                                         terminal_value_references, terminal_variables)
from fmu_setm.fmi.system import (GRID_TOLERANCE_S, RX_ALARM_COUNT, grid_step, rx_alarm_names, rx_alarm_slot_values,
                                 rx_alarm_slots)

# the 32-bit integer outputs wrap as the FMI 2.0 ECU's do
_INT32_SPAN = 1 << 32

SENSORS = (("x_m", "longitudinal position sensor"), ("y_m", "lateral position sensor"),
           ("vx_mps", "longitudinal speed sensor"), ("vy_mps", "lateral speed sensor"))
RADAR = ("x_m", "y_m", "vx_mps", "vy_mps")
DIAGNOSTICS = (("force_x_cmd_n", "longitudinal force of the last actuator frame (as decoded)"),
               ("force_y_cmd_n", "lateral force of the last actuator frame (as decoded)"),
               ("z1_x_m", "formation (consensus) error, longitudinal"),
               ("z1_y_m", "formation (consensus) error, lateral"),
               ("z2_x", "transformed speed error, longitudinal (dimensionless map)"),
               ("z2_y", "transformed speed error, lateral (dimensionless map)"))
# the receiver statistics (can_bus.e2e, can_bus.secoc) that count a refused frame
REFUSED_KEYS = ("drops_crc", "drops_counter", "unknown", "auth_failures", "replays", "no_key")
LOG_FIRST = 10


def int32(value: int) -> int:
    value %= _INT32_SPAN
    return value - _INT32_SPAN if value >= 1 << 31 else value


def radar_name(k: int, quantity: str) -> str:
    return f"radar{k}_{quantity}"


def variables(n_slots: int, n_alarm_slots: int, vehicle: int = 1) -> tuple[Variable, ...]:
    """The ECU FMU's variables, value references in declaration order from 0."""
    out: list[Variable] = []

    def add(name, type_name, causality="local", **kw):
        out.append(Variable(name, len(out), type_name, causality=causality, **kw))

    add("time", "Float64", "independent", description="simulation time [s]")
    for v in terminal_variables(len(out)):
        out.append(v)
    add("vehicle", "Int32", "parameter", variability="fixed", start=int(vehicle),
        description="which vehicle of the scenario (1..)")
    add(member_name(BUS_NOTIFICATIONS), "Boolean", "parameter", variability="fixed", start=False,
        description="FMI-LS-BUS Configuration terminal: the bus simulation answers every Transmit "
                    "(Confirm / ArbitrationLost / BusError)")
    for name, text in SENSORS:
        add(name, "Float64", "input", start=0.0, description=text)
    add("sensors_valid", "Boolean", "input", start=True,
        description="the plant's signal qualifier: while false the ECU does not run its control")
    for k in range(1, n_slots + 1):
        for q in RADAR:
            add(radar_name(k, q), "Float64", "input", start=0.0,
                description=f"radar/lidar: {q} of neighbour {k} (read only while it is silent or distrusted)")
    add("distrusted", "Int32", "input", start=0,
        description="neighbours to distrust (intrusion alarms): bit j-1 for vehicle j")
    discrete = {"variability": "discrete"}
    add("updates", "Int32", "output", description="control updates (events) so far")
    add("frames_rejected", "Int32", "output",
        description="state frames refused by the end-to-end check so far (CRC, counter, length)")
    for name, text in DIAGNOSTICS:
        add(name, "Float64", "output", description=text, **discrete)
    add("alarms", "Int32", "output", description="intrusion alarms (replay, auth_failure) its receiver raised so far")
    add(RX_ALARM_COUNT, "Int32", "output", description="frames its receiver refused with an alarm so far")
    for m in range(1, n_alarm_slots + 1):
        fid, kind, time = rx_alarm_names(m)
        add(fid, "Int32", "output", description=f"frame id of receiver alarm {m} of the step")
        add(kind, "Int32", "output", description=f"kind of receiver alarm {m} of the step: 1 replay, 2 auth_failure")
        add(time, "Float64", "output", description=f"time [s] of receiver alarm {m} of the step", **discrete)
    add("silent", "Int32", "output", description="1 while a [[faults]] silent entry has this ECU dead, else 0")
    add("degraded", "Int32", "output", description="neighbours kept at distance by own sensors: bit j-1 for vehicle j")
    # LS-BUS diagnostics (new with this FMU)
    add("frames_sent", "Int32", "output", description="CAN frames the ECU sent (Transmit operations) so far")
    add("frames_received", "Int32", "output",
        description="CAN frames the terminal delivered to the ECU so far (Transmit operations received)")
    add("lsbus_decode_errors", "Int32", "output",
        description="faults in received Rx buffers so far (malformed operations: dropped, never fatal)")
    add("format_errors_sent", "Int32", "output",
        description="Format Error operations sent so far: one per corrupt operation received "
                    "(a fault or an unknown opCode)")
    add("frames_retransmitted", "Int32", "output",
        description="frames sent again after the bus reported ArbitrationLost (CAN.BusNotifications only)")
    add("frames_awaiting", "Int32", "output",
        description="frames sent and not yet answered by the bus (0 unless CAN.BusNotifications)")
    add("last_rx_time_s", "Float64", "output", start=-1.0, initial="exact",
        description="event time [s] of the last Rx buffer delivered (-1: none yet)", **discrete)
    for k in range(1, n_slots + 1):
        add(f"estimate{k}_x_m", "Float64", "output",
            description=f"the ECU's last accepted position of neighbour {k}, longitudinal", **discrete)
        add(f"estimate{k}_time_s", "Float64", "output",
            description=f"time stamp [s] of the ECU's last accepted state frame of neighbour {k}", **discrete)
    return tuple(out)


class EcuFmi3(Fmi3Slave):
    """One vehicle's ECU with an FMI-LS-BUS CAN terminal. Subclassed by model_class."""

    # a triggered Tx_Clock may tick only at a full return (FMI-LS-BUS)
    MIGHT_RETURN_EARLY = False

    DESCRIPTION = ("Vehicle ECU: state-constrained formation control with a switched event-triggered "
                   "mechanism; CAN through one FMI-LS-BUS terminal")
    N_SLOTS = 0
    N_ALARM_SLOTS = 0

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.vr = {v.name: v.value_reference for v in self.VARIABLES}
        self.rx_data_vr, self.rx_clock_vr, self.tx_data_vr, self.tx_clock_vr = terminal_value_references(self.vr)
        from fmu_setm.scenario import parse_scenario, slot_count
        text = (Path(self.resource_dir) / SCENARIO_RESOURCE).read_text(encoding="utf-8")
        self.scenario = sc = parse_scenario(text, SCENARIO_RESOURCE)
        if slot_count(sc) != self.N_SLOTS or rx_alarm_slots(sc) != self.N_ALARM_SLOTS:
            raise Fmi3Error(f"the scenario in the resources has {slot_count(sc)} neighbour slots, "
                            f"the model declares {self.N_SLOTS}: the FMU was not built from it")
        self.ecu = None
        self.bus = None
        self._rx_set = False
        self._tx_taken = False
        self.step_s = float(sc.step_s)
        self.start_time_s = 0.0
        self.sampled_k = -1
        self.warned_coarse = False

    # ---- helpers ---------------------------------------------------------------------

    def _get(self, name):
        return self.values[self.vr[name]]

    def _put(self, name, value):
        self.values[self.vr[name]] = value

    def _keyed_scenario(self, sc):
        sc, problem = with_bundled_keys(sc, Path(self.resource_dir) / KEY_RESOURCE)
        if problem:
            raise Fmi3Error(problem)
        return sc

    # ---- hooks -------------------------------------------------------------------------

    def enter_initialization_mode(self, tolerance, start_time_s, stop_time_s):
        self.start_time_s = float(start_time_s)
        self.sampled_k = -1
        self.warned_coarse = False

    def exit_initialization_mode(self):
        from fmu_setm.faults import FaultPlan
        from fmu_setm.nodes.ecu import Ecu
        from fmu_setm.nodes.ids import detector_from_scenario
        from fmu_setm.scenario import neighbour_slots

        sc = self.scenario
        vehicle = int(self._get("vehicle"))
        if not 1 <= vehicle <= len(sc.vehicles):
            raise Fmi3Error(f"vehicle must be in 1..{len(sc.vehicles)}, got {vehicle}")
        self.vehicle = vehicle
        self.codec = codec = FrameCodec()
        # SecOC's frames are 16-byte CAN FD frames (can_bus.secoc): the terminal must carry them
        fd = sc.security.mode == "secoc"
        self.bus = bus = _EcuBus(TERMINAL, fd=fd,
                                 bus_notifications=bool(self._get(member_name(BUS_NOTIFICATIONS))))
        # the nodes configure the bus simulation, before their first frame; the medium
        # keeps a frame that lost arbitration and sends it when it can (as simbus does)
        bus.configure(int(sc.bus.bitrate_bps), fd_baud_rate_bps=int(sc.bus.data_bitrate_bps) if fd else None,
                      arbitration_lost_behavior=lsbus_can.ARBITRATION_LOST_BUFFER_AND_RETRANSMIT)
        keyed = self._keyed_scenario(sc)
        try:
            self.ecu = Ecu.from_scenario(keyed, vehicle, bus, codec=codec, bus_time_is_simulation=True)
            self.plan = FaultPlan.from_scenario(sc, codec)
        except Exception as err:
            raise Fmi3Error(f"scenario: {err}") from None
        self.name = f"ECU_{vehicle}"
        self.ids = detector_from_scenario(sc, codec=codec, name=self.name, bus_time_is_simulation=True)
        self.ids.watch(self.name, self.ecu.rx)
        self.distrusted_mask = 0
        self.rx_alarms_relayed = 0
        self.slot_vehicles = [j + 1 for j in neighbour_slots(sc, vehicle - 1)]
        self.act_id = actuator_frame_id(vehicle)
        self.state_id = state_frame_id(vehicle)
        self.warned_invalid = False
        self._outputs_from_ecu(with_errors=False)
        # the first sample, at the start, with the inputs of Initialization Mode; its
        # buffer (Configuration first) goes in the Event Mode that follows
        self.sampled_k = 0
        self._ecu_step(self.start_time_s)
        self._tx_outputs()

    def do_step(self, current_time_s, step_size_s):
        if self.bus is None:
            raise Fmi3Error("fmi3DoStep: the ECU is not initialised (fmi3ExitInitializationMode first)")
        end_s = current_time_s + step_size_s
        k, on_grid = grid_step(end_s, self.start_time_s, self.step_s)
        if abs(end_s - on_grid) <= GRID_TOLERANCE_S:
            # at the grid point as the in-process run computes it (fmu_setm.fmi.system.grid_step)
            t_sample = on_grid
        else:
            k = math.floor((end_s - self.start_time_s) / self.step_s)
            t_sample = end_s
        if k > self.sampled_k:
            if (k > self.sampled_k + 1 or t_sample != on_grid) and not self.warned_coarse:
                self.warned_coarse = True
                self.log(f"DoStep({current_time_s!r} s, {step_size_s!r} s) passes grid points of the "
                         f"ECU's step {self.step_s!r} s without stopping on each: it samples once, at "
                         f"{t_sample!r} s; an importer step of at most {self.step_s!r} s that ends on "
                         "the grid samples every step (said once)", "logStatusWarning", 1)
            self.sampled_k = k
            self._ecu_step(t_sample)
        self._tx_outputs()
        return False, False, False, end_s

    def _tx_outputs(self):
        """After a sample or at a return: the Tx clock ticks for a pending buffer."""
        if self.bus.tx_clock_due():
            self.activate_clock(self.tx_clock_vr)
        stats = self.bus.stats()
        self._put("frames_sent", int32(stats["frames_sent"]))
        self._put("frames_awaiting", int32(stats["awaiting"]))
        self._put("frames_retransmitted", int32(stats["retransmitted"]))

    def update_discrete_states(self):
        if self.values[self.rx_clock_vr]:
            buffer = self.values[self.rx_data_vr] if self._rx_set else b""
            self._deliver(bytes(buffer))
        self.values[self.rx_data_vr] = b""
        self._rx_set = False
        return super().update_discrete_states()

    def enter_step_mode(self):
        self.values[self.tx_data_vr] = b""
        # a tick not read in its Event Mode is over; the buffer stays pending and ticks
        # again at the next return
        self.values[self.tx_clock_vr] = False
        self._tx_taken = False

    def terminate(self):
        self._close_bus()

    def _close_bus(self):
        # python-can warns about a bus never shut down; a Tx buffer left is dropped
        if self.bus is not None:
            self.bus.shutdown()
        self.bus = None
        self.ecu = None

    def _fmi3_reset(self):
        self._close_bus()
        self._rx_set = False
        self._tx_taken = False
        super()._fmi3_reset()

    def _fmi3_free_instance(self):
        self._close_bus()
        super()._fmi3_free_instance()

    # ---- the shim's entry points, for the terminal's rules ---------------------------------

    def _fmi3_get(self, type_name, vrs):
        if self.tx_data_vr in vrs and type_name == "Binary":
            if self.mode != EVENT:
                raise Fmi3Error(f"{member_name('Tx_Data')} can only be read in {EVENT} (after "
                                f"{member_name('Tx_Clock')} ticked), not in {self.mode}")
            if not self._tx_taken and self.bus is not None:
                self.values[self.tx_data_vr] = self.bus.take_tx()
                self._tx_taken = True
        return super()._fmi3_get(type_name, vrs)

    def _fmi3_set(self, type_name, vrs, values):
        if self.rx_data_vr in vrs and type_name == "Binary":
            if self.mode != EVENT or not self.values[self.rx_clock_vr]:
                raise Fmi3Error(f"{member_name('Rx_Data')} can only be set while its clock "
                                f"{member_name('Rx_Clock')} is active (set the clock first, in {EVENT}); "
                                f"mode {self.mode}")
        super()._fmi3_set(type_name, vrs, values)
        if self.rx_data_vr in vrs and type_name == "Binary":
            self._rx_set = True

    # ---- the ECU ---------------------------------------------------------------------------

    def _deliver(self, buffer: bytes):
        bus = self.bus
        if bus is None:
            self.log("an Rx buffer before initialization is done: ignored", "logStatusWarning", 1)
            return
        before = bus.stats()
        bus.deliver(buffer, self.time_s)
        stats = bus.stats()
        self._put("frames_received", int32(stats["frames_delivered"]))
        self._put("lsbus_decode_errors", int32(stats["decode_errors"]))
        self._put("format_errors_sent", int32(stats["format_errors_sent"]))
        self._put("frames_awaiting", int32(stats["awaiting"]))
        self._put("frames_retransmitted", int32(stats["retransmitted"]))
        self._put("last_rx_time_s", float(self.time_s))
        new = stats["decode_errors"] - before["decode_errors"]
        skipped = stats["skipped_ops"] - before["skipped_ops"]
        if new or skipped:
            problems = stats["recent_problems"][-min(new + skipped, LOG_FIRST):]
            self.log(f"t={self.time_s!r}: {new} fault(s) and {skipped} unknown operation(s) in the Rx "
                     f"buffer ({len(buffer)} bytes), its other operations are taken: " + "; ".join(problems),
                     "logStatusWarning", 1)

    def _refused(self) -> int:
        stats = self.ecu.rx.stats()
        return sum(int(stats.get(k, 0) or 0) for k in REFUSED_KEYS)

    def _ecu_step(self, t_s):
        if not self._get("sensors_valid"):
            if not self.warned_invalid:
                self.log(f"t={t_s!r}: sensors_valid is false: no control update until the plant's outputs "
                         "arrive", "logStatusWarning", 1)
                self.warned_invalid = True
            return
        ecu, bus, plan = self.ecu, self.bus, self.plan
        self._apply_distrust(t_s)
        if plan.silences and plan.silent(self.vehicle, t_s):
            # a dead ECU: the frames delivered are gone, nothing is sent
            self._put("silent", 1)
            while bus.recv(0.0) is not None:
                pass
            return
        self._put("silent", 0)
        x, y, vx, vy = (float(self._get(n)) for n, _ in SENSORS)
        refused = self._refused()
        ecu.receive(t_s, x)
        refused = self._refused() - refused
        if refused:
            total = int(self._get("frames_rejected")) + refused
            self._put("frames_rejected", int32(total))
            if total - refused < LOG_FIRST:
                self.log(f"t={t_s!r}: {refused} state frame(s) refused by the end-to-end check; {total} so far",
                         "logStatusWarning", 1)
        fired = ecu.step(t_s, x, y, vx, vy, _Radar(self))
        for msg in bus.sent:
            if msg.arbitration_id == self.act_id:
                n = self.codec.length_bytes(msg.arbitration_id)
                values = self.codec.decode(msg.arbitration_id, bytes(msg.data[:n])).values
                self._put("force_x_cmd_n", values["force_x_n"])
                self._put("force_y_cmd_n", values["force_y_n"])
        bus.sent.clear()
        if fired:
            self._put("updates", int32(self._get("updates") + 1))
        self._outputs_from_ecu(with_errors=True)
        self._relay_rx_alarms(t_s)
        self.ids.poll(t_s)
        self._put("alarms", int32(len(self.ids.alarms)))

    def _outputs_from_ecu(self, *, with_errors):
        ecu = self.ecu
        if with_errors and ecu.last_errors is not None:
            e = ecu.last_errors
            self._put("z1_x_m", float(e.z1[0]))
            self._put("z1_y_m", float(e.z1[1]))
            self._put("z2_x", float(e.z2[0]))
            self._put("z2_y", float(e.z2[1]))
        mask = 0
        for j in ecu.degraded:
            mask |= 1 << (j - 1)
        self._put("degraded", int32(mask))
        for k, j in enumerate(self.slot_vehicles, start=1):
            est = ecu.estimates[j]
            self._put(f"estimate{k}_x_m", float(est.x_m))
            self._put(f"estimate{k}_time_s", float(est.t_s))

    def _relay_rx_alarms(self, t_s):
        alarms = self.ecu.rx.alarms
        done = self.rx_alarms_relayed
        if len(alarms) == done:
            return
        new = alarms[done:]
        self.rx_alarms_relayed = len(alarms)
        self._put(RX_ALARM_COUNT, int32(self._get(RX_ALARM_COUNT) + len(new)))
        n_out = self.N_ALARM_SLOTS
        if len(new) > n_out:
            self.log(f"t={t_s!r}: {len(new)} receiver alarms in one step, {n_out} outputs: the first "
                     f"{n_out} are put out", "logStatusWarning", 1)
        for m, values in enumerate(rx_alarm_slot_values(new, n_out, t_s), start=1):
            for name, value in zip(rx_alarm_names(m), values):
                self._put(name, int32(value) if isinstance(value, int) else value)

    def _apply_distrust(self, t_s):
        from fmu_setm.nodes.ecu import apply_distrust_mask
        self.distrusted_mask = apply_distrust_mask(self.ecu, int(self._get("distrusted")) & 0xFFFFFFFF,
                                                   self.distrusted_mask, t_s)


class _EcuBus(LsBusCanBus):
    """The terminal's bus, keeping the frames of the step for the command diagnostics."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.sent = []

    def send(self, msg, timeout=None):
        super().send(msg, timeout)
        self.sent.append(msg)


class _Radar:
    """nodes.ecu's `sensed`: neighbour j's (x_m, y_m, vx_mps, vy_mps) from its slot's radar inputs."""

    __slots__ = ("fmu",)

    def __init__(self, fmu):
        self.fmu = fmu

    def get(self, j, default=None):
        fmu = self.fmu
        try:
            k = fmu.slot_vehicles.index(j) + 1
        except ValueError:
            return default
        return tuple(float(fmu._get(radar_name(k, q))) for q in RADAR)


def model_class(n_slots: int, n_alarm_slots: int, vehicle: int = 1) -> type[EcuFmi3]:
    """The Model class of an ECU FMU for a scenario of this shape (vehicle: the start
    value of the parameter `vehicle`)."""
    return type("Model", (EcuFmi3,), {"VARIABLES": variables(n_slots, n_alarm_slots, vehicle),
                                      "N_SLOTS": n_slots, "N_ALARM_SLOTS": n_alarm_slots,
                                      "__module__": __name__})
