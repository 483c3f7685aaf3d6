"""FMI 3.0 co-simulation slave of the actuator gateway (fmu_setm.nodes.gateway.Gateway)
with one FMI-LS-BUS CAN terminal (`CAN`), for the shim of fmu_setm.fmi.fmi3.slave /
fmi3.build. Its variables: fmu_setm.fmi.lsbus.gateway.

    Event Mode after initialisation: CAN.Tx_Clock active, CAN.Tx_Data its Configuration
                  (the bus's rates from bitrate_bps, data_bitrate_bps).
    Event Mode:   SetClock(CAN.Rx_Clock) then SetBinary(CAN.Rx_Data): the frames
                  (CanTransmit, CanFdTransmit) are buffered at UpdateDiscreteStates;
                  every other operation (a Confirm, a bus notification) is not for it.
    DoStep(t, h): at a full return on a grid point of the scenario's step it has not
                  reached yet, T = k step_s: the buffered frames, in the order they came,
                  go to the gateway stamped T (Gateway.on_frame(msg, T)), then
                  Gateway.check_timeouts(T), with its AV<i>_* inputs as they were set
                  before the DoStep as the vehicles' sensors; the accepted forces and
                  safe states are its outputs from then. A DoStep ending off the grid
                  only advances. It never returns early.

This is the gateway the FMI 2.0 bus FMU hosts and the former FMI 3.0 master hosted itself:
the frames of (T - step_s, T] taken at T.
"""

from __future__ import annotations

from pathlib import Path

from can import Message

from fmu_setm.can_bus import lsbus_can as ls
from fmu_setm.fmi.build import KEY_RESOURCE, SCENARIO_RESOURCE, with_bundled_keys
from fmu_setm.fmi.fmi3.slave import EVENT, Fmi3Error, Fmi3Slave
from fmu_setm.fmi.lsbus.gateway import force_outputs, safe_state_output, sense_input, variables
from fmu_setm.fmi.lsbus.terminal import member_name, terminal_value_references
from fmu_setm.fmi.system import GRID_TOLERANCE_S, grid_step

_INT32_SPAN = 1 << 32


def int32(value: int) -> int:
    value %= _INT32_SPAN
    return value - _INT32_SPAN if value >= 1 << 31 else value


class GatewayFmi3(Fmi3Slave):
    """The actuator gateway behind an LS-BUS CAN terminal. Subclassed by model_class."""

    DESCRIPTION = ("Actuator gateway: the vehicles' actuator commands from CAN (end-to-end or SecOC "
                   "check), command timeout and safe stop; one FMI-LS-BUS terminal")
    N_VEHICLES = 0

    def __init__(self, **kwargs):
        from fmu_setm.models.plant import OUTPUT_NAMES
        from fmu_setm.scenario import parse_scenario

        super().__init__(**kwargs)
        self.vr = {v.name: v.value_reference for v in self.VARIABLES}
        self.rx_data_vr, self.rx_clock_vr, self.tx_data_vr, self.tx_clock_vr = terminal_value_references(self.vr)
        text = (Path(self.resource_dir) / SCENARIO_RESOURCE).read_text(encoding="utf-8")
        self.scenario = sc = parse_scenario(text, SCENARIO_RESOURCE)
        if len(sc.vehicles) != self.N_VEHICLES:
            raise Fmi3Error(f"the scenario in the resources has {len(sc.vehicles)} vehicles, the model "
                            f"declares {self.N_VEHICLES}: the FMU was not built from it")
        self.step_s = float(sc.step_s)
        self._sense_vrs = [[self.vr[sense_input(i, name)] for name in OUTPUT_NAMES]
                           for i in range(1, self.N_VEHICLES + 1)]
        self.gateway = None
        self._clear()

    def _clear(self):
        self.pending: list[Message] = []
        self._rx_set = False
        self._tx_buffer = b""
        self._tx_taken = False
        self.start_time_s = 0.0
        self.taken_k = 0
        self.received = 0
        self.forces = [(0.0, 0.0)] * self.N_VEHICLES

    # ---- hooks -------------------------------------------------------------------------

    def enter_initialization_mode(self, tolerance, start_time_s, stop_time_s):
        self.start_time_s = float(start_time_s)

    def exit_initialization_mode(self):
        from fmu_setm.can_bus.codec import FrameCodec
        from fmu_setm.nodes.gateway import Gateway
        from fmu_setm.nodes.security import protection_of

        sc, problem = with_bundled_keys(self.scenario, Path(self.resource_dir) / KEY_RESOURCE)
        if problem:
            raise Fmi3Error(problem)
        codec = FrameCodec()
        try:
            self.gateway = Gateway.from_scenario(sc, self._apply, codec=codec, sense=self._sense,
                                                 protection=protection_of(sc, codec), say=self._say)
        except Exception as err:
            raise Fmi3Error(f"scenario: {err}") from None
        bitrate = int(self.values[self.vr["bitrate_bps"]])
        data_bitrate = int(self.values[self.vr["data_bitrate_bps"]])
        if bitrate <= 0 or data_bitrate <= 0:
            raise Fmi3Error(f"bitrate_bps and data_bitrate_bps must be > 0, got {bitrate}, {data_bitrate}")
        config = [ls.BaudRateConfiguration(ls.CONFIG_CAN_BAUDRATE, bitrate)]
        if sc.security.mode == "secoc":   # SecOC's PDUs are CAN FD frames (can_bus.secoc)
            config.append(ls.BaudRateConfiguration(ls.CONFIG_CANFD_BAUDRATE, data_bitrate))
        self._tx_buffer = ls.encode_all(config)
        self.taken_k = 0   # the start is grid point 0: frames delivered after it are taken at the next one
        self.activate_clock(self.tx_clock_vr)

    def do_step(self, current_time_s, step_size_s):
        if self.gateway is None:
            raise Fmi3Error("fmi3DoStep: the gateway is not initialised (fmi3ExitInitializationMode first)")
        end = current_time_s + step_size_s
        k, on_grid = grid_step(end, self.start_time_s, self.step_s)
        if k > self.taken_k and abs(end - on_grid) <= GRID_TOLERANCE_S:
            self.taken_k = k
            g = self.gateway
            for msg in self.pending:
                g.on_frame(msg, on_grid)
            self.pending.clear()
            g.check_timeouts(on_grid)
            for i in range(1, self.N_VEHICLES + 1):
                fx, fy = force_outputs(i)
                self.values[self.vr[fx]], self.values[self.vr[fy]] = (float(f) for f in self.forces[i - 1])
                self.values[self.vr[safe_state_output(i)]] = 1 if g.safe[i - 1] else 0
        return False, False, False, end

    def update_discrete_states(self):
        if self.values[self.rx_clock_vr] and self._rx_set:
            self._take(bytes(self.values[self.rx_data_vr]))
        self.values[self.rx_data_vr] = b""
        self._rx_set = False
        return super().update_discrete_states()

    def enter_step_mode(self):
        self.values[self.tx_data_vr] = b""
        self._tx_taken = False

    def _fmi3_reset(self):
        self.gateway = None
        self._clear()
        super()._fmi3_reset()

    # ---- the gateway's callbacks ---------------------------------------------------------

    def _apply(self, i, fx_n, fy_n):
        self.forces[i] = (float(fx_n), float(fy_n))

    def _sense(self):
        values = self.values
        return [[float(values[vr]) for vr in row] for row in self._sense_vrs]

    def _say(self, text):
        self.log(text, "logEvents")

    def _take(self, buffer: bytes):
        decoded = ls.decode(buffer)
        if decoded.errors:
            self.log(f"t={self.time_s!r}: {len(decoded.errors)} fault(s) in CAN.Rx_Data, its other operations "
                     "are taken: " + "; ".join(decoded.errors[:10]), "logStatusWarning", 1)
        for op in decoded.operations:
            if isinstance(op, ls.CanTransmit):
                msg = Message(arbitration_id=op.id, data=b"" if op.rtr else op.data, timestamp=self.time_s,
                              is_extended_id=bool(op.ide), is_remote_frame=bool(op.rtr), check=False)
            elif isinstance(op, ls.CanFdTransmit):
                msg = Message(arbitration_id=op.id, data=op.data, timestamp=self.time_s,
                              is_extended_id=bool(op.ide), is_fd=True, bitrate_switch=bool(op.brs), check=False)
            else:
                continue   # Confirm, notifications, configuration: nothing the gateway acts on
            self.pending.append(msg)
            self.received += 1
        self.values[self.vr["frames_received"]] = int32(self.received)

    # ---- the shim's entry points, for the terminal's rules ---------------------------------

    def _fmi3_get(self, type_name, vrs):
        if self.tx_data_vr in vrs and type_name == "Binary":
            if self.mode != EVENT:
                raise Fmi3Error(f"{member_name('Tx_Data')} can only be read in {EVENT} (after "
                                f"{member_name('Tx_Clock')} ticked), not in {self.mode}")
            if not self._tx_taken:
                self.values[self.tx_data_vr] = self._tx_buffer
                self._tx_buffer = b""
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


def model_class(n_vehicles: int, bitrate_bps: int, data_bitrate_bps: int) -> type[GatewayFmi3]:
    """The Model class of a gateway FMU for a scenario of n_vehicles vehicles."""
    return type("Model", (GatewayFmi3,), {"VARIABLES": variables(n_vehicles, bitrate_bps, data_bitrate_bps),
                                          "N_VEHICLES": n_vehicles, "__module__": __name__})
