"""FMI 2.0 co-simulation wrapper of the simulated CAN bus (can_bus.interfaces.simbus),
with the actuator gateway, the intrusion detector, the fault campaign's attacker and the
candump log of the package's own master.

Inputs: every ECU's actuator and state frames as Integer signals (can_bus.fmi_frames:
8-byte slots, or 16-byte slots with a format word when the scenario's [security] mode
is secoc, whose frames are 16-byte CAN FD frames with bit rate switch), and every
plant's outputs (AVi_x_m ... in models.plant.OUTPUT_NAMES order: what the actuator's
own sensors measure for its safe state). Within doStep(t, h) the frames whose count
changed are queued at t at their ECU's node (a [[faults]] corrupt entry flips their
bits there, once per frame), the attacker of the campaign (node ATTACKER) sends what is
due at t; the medium then runs to t + h: lowest identifier wins arbitration, each frame
takes its exact length at bitrate_bps (the data phase of an FD frame at
data_bitrate_bps), and is delivered at its end of frame. Every delivered frame reaches,
as in the in-process run (sim.run), the gateway (Gateway.from_scenario: the scenario's
protection, [[faults]] losses at "GW", command_timeout_s; state frames are the ECUs'
heartbeats), the log and the intrusion detector (nodes.ids: the rate monitor, each
ECU's own-id check, the gateway's receiver, and the ECUs' receivers: the alarms each ECU
FMU's receiver raised in its step, ECU_i_rx_alarm_events and ECU_i_rx_alarm{m}_*, read
in the in-process run's order, ECU_1 .. ECU_n, then the gateway); then the gateway's
check_timeouts at t + h gives every actuator whose ECU fell silent its safe state from
the sensor inputs.

Outputs at t + h: the last delivered state frame of each vehicle with its delivery time,
the force of each actuator (the last accepted command, or the safe state's), AVi_safe_state
(1 while in it), ECU_i_distrusted (the neighbours the DegradationPolicy tells ECU i to
distrust: bit j-1 for vehicle j), ECU_i_rx{k}_unheard (the campaign's losses at ECU i's
receiver, drawn here where every frame its node receives passes, as in-process), the
alarm count, the gateway's authentication failures and the bus statistics. Every
delivered frame is written to log_path (empty, the default: the file FMU_SETM_BUS_LOG
names, else none: an importer's working directory gets nothing it did not ask for) in
candump -l format, stamped with its delivery
time plus log_epoch_s (the in-process run's default, can_bus.log.DEFAULT_LOG_EPOCH_S:
the two logs are equal). At terminate the alarms, safe-state changes, receiver and
fault statistics go to report_path as JSON (default: beside the log,
<log stem>.security.json).

Needs the fmu-setm package importable in the interpreter that runs the FMU.

No frame input stops it. A count is read modulo 2**32: an advance of 1 .. 2**31 - 1 sends
the frame in the data words (the sender's earlier ones are gone: the input holds one
frame), anything else is a count that went backwards, and that frame is not sent; so is
one whose format word gives a length beyond its slot. Those, and the actuator frames the
gateway's check refuses, are counted in `frames_rejected` and logged as warnings (the
first ones, then every LOG_EVERY-th).
The bus cannot restore an FMU state (its candump log is written as it goes): it
declares canGetAndSetFMUstate="false" and refuses both calls.
"""

import json
import os
import uuid

# the log of an importer that cannot set a String parameter (fmpy's SSP master)
LOG_ENV = "FMU_SETM_BUS_LOG"
from pathlib import Path

import can
from fmu_setm.can_bus import fmi_frames
from fmu_setm.can_bus.bus import make_message
from fmu_setm.can_bus.codec import FrameCodec
from fmu_setm.can_bus.dbc import actuator_frame_id, actuator_name, state_frame_id, state_name
from fmu_setm.can_bus.interfaces.simbus import SimBus, SimChannel
from fmu_setm.can_bus.log import DEFAULT_LOG_EPOCH_S, log_epoch_problem
from fmu_setm.can_bus.timing import classic_bitrate_problem
from fmu_setm.faults import ATTACKER_NODE, GATEWAY_NODE, AttackerStage, FaultPlan
from fmu_setm.fmi.fmi2.slave import ScenarioSlave
from fmu_setm.fmi.system import (RX_ALARM_COUNT, bus_rx_alarm_input, frame_bytes, rx_alarm_kind, rx_alarm_names,
                                 rx_alarm_slots, slot_variables)
from fmu_setm.nodes.gateway import Gateway
from fmu_setm.nodes.ids import DegradationPolicy, detector_from_scenario
from fmu_setm.nodes.monitor import Monitor
from fmu_setm.nodes.security import protection_of
from fmu_setm.scenario import build_law, neighbour_slots
from fmu_setm.models.fmi_slave import COMMUNICATION_TOLERANCE_S, Fmi2Causality, Fmi2Status, Integer, Real, String, int32
from fmu_setm.models.plant import OUTPUT_NAMES

_P, _IN, _OUT = Fmi2Causality.parameter, Fmi2Causality.input, Fmi2Causality.output
# rejected frames logged one by one at first, then one line every LOG_EVERY
LOG_FIRST = 10
LOG_EVERY = 1000
_COUNT_SPAN = 1 << 32
_BACKWARDS = 1 << 31
# the receiver statistics (can_bus.e2e, can_bus.secoc) that count a refused frame
_REFUSED_KEYS = ("drops_crc", "drops_counter", "unknown", "auth_failures", "replays", "no_key")


class FmuSetmCanBus(ScenarioSlave):
    """Classic CAN at a fixed bitrate: arbitration, exact frame lengths with stuff bits,
    transmit queues, delivery at end of frame; the actuator gateway; a candump log."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.author = "fmu-setm"
        self.description = ("CAN bus simulation: arbitration and exact frame timing, actuator "
                            "gateway and candump log; frames as Integer signals")
        sc = self._scenario_from_resources()
        self._n = n = len(sc.vehicles)
        self.add(Integer, "bitrate_bps", int(sc.bus.bitrate_bps), _P, "bitrate [bit/s]")
        self.add(Integer, "tx_queue_depth", int(sc.bus.tx_queue_depth), _P,
                 "transmit queue depth of each node [frames]; a full queue drops")
        self.add(String, "log_path", "", _P,
                 "candump -l log of every delivered frame (a relative path: from the working directory); "
                 f"empty: the file the environment variable {LOG_ENV} names, else no log")
        self.add(Real, "log_epoch_s", DEFAULT_LOG_EPOCH_S, _P,
                 "added to every timestamp in the log [s]: simulation time t is logged as "
                 "log_epoch_s + t (>= 0; 0: simulation time as it is, which can-utils' "
                 "log2asc misreads)")
        # 8-byte slots, or 16 with format words for SecOC's CAN FD frames (can_bus.fmi_frames)
        nb = frame_bytes(sc)
        self.add(Integer, "data_bitrate_bps", int(sc.bus.data_bitrate_bps), _P,
                 "CAN FD data-phase bitrate [bit/s] of frames with bit rate switch (SecOC's)")
        self._inputs_of = []
        for i in range(1, n + 1):
            node = []
            for kind, frame_id in (("actuator", actuator_frame_id(i)), ("state", state_frame_id(i))):
                slot = fmi_frames.Slot(f"ECU_{i}_{kind}", data_bytes=nb)
                self._add_slot(slot, _IN, f"ECU_{i}'s last {kind} frame")
                node.append((frame_id, slot))
            self._inputs_of.append(node)
        self._state_out = {}
        self._force_out = []
        for i in range(1, n + 1):
            slot = fmi_frames.Slot(state_name(i), with_time=True, data_bytes=nb)
            self._add_slot(slot, _OUT, f"the last {state_name(i)} delivered")
            self._state_out[state_frame_id(i)] = slot
            fx, fy = f"{actuator_name(i)}_force_x_n", f"{actuator_name(i)}_force_y_n"
            self.add(Real, fx, 0.0, _OUT, f"gateway: longitudinal force of the last accepted {actuator_name(i)}")
            self.add(Real, fy, 0.0, _OUT, f"gateway: lateral force of the last accepted {actuator_name(i)}")
            self._force_out.append((fx, fy))
        for i in range(1, n + 1):
            # what the actuator's own sensors measure for its safe state (Gateway.from_scenario's
            # sense): the plant's outputs, models.plant.OUTPUT_NAMES
            for name in OUTPUT_NAMES:
                self.add(Real, sense_name(i, name), 0.0, _IN, f"vehicle {i}'s plant output {name} (its sensors)")
        for i in range(1, n + 1):
            self.add(Integer, safe_state_name(i), 0, _OUT,
                     f"1 while vehicle {i}'s actuator is in its safe state (no valid command for "
                     "command_timeout_s), else 0")
            self.add(Integer, distrusted_name(i), 0, _OUT,
                     f"the vehicles ECU_{i} should distrust (intrusion alarms): bit j-1 for vehicle j")
        # the [[faults]] losses at each ECU's receiver, drawn here where every frame each
        # ECU's node receives passes (the in-process RxFaults' draws, frame for frame)
        self._unheard = []
        for i in range(1, n + 1):
            slots = []
            for k, j in enumerate(neighbour_slots(sc, i - 1), start=1):
                name = unheard_name(i, k)
                self.add(Integer, name, 0, _OUT,
                         f"{state_name(j + 1)} frames delivered since the last one ECU_{i}'s receiver "
                         "heard (0: it heard the last; more: the campaign made it lose them)")
                slots.append((state_frame_id(j + 1), name))
            self._unheard.append(slots)
        # the alarms of each ECU's receiver (its FMU's rx_alarm outputs), for the detector
        self._rx_alarm_inputs = []
        for i in range(1, n + 1):
            count = bus_rx_alarm_input(i, RX_ALARM_COUNT)
            self.add(Integer, count, 0, _IN, f"ECU_{i}'s {RX_ALARM_COUNT}: frames its receiver refused with an "
                                             "alarm so far")
            slots = []
            for m in range(1, rx_alarm_slots(sc) + 1):
                names = tuple(bus_rx_alarm_input(i, name) for name in rx_alarm_names(m))
                for name, kind, what in zip(names, (Integer, Integer, Real), ("frame id", "kind", "time [s]")):
                    self.add(kind, name, 0.0 if kind is Real else 0, _IN,
                             f"ECU_{i}'s receiver alarm {m} of its step: {what}")
                slots.append(names)
            self._rx_alarm_inputs.append((count, slots))
        self.add(Integer, "frames_delivered", 0, _OUT, "frames delivered so far")
        self.add(Integer, "frames_dropped", 0, _OUT, "frames dropped at full transmit queues so far")
        self.add(Real, "busy_s", 0.0, _OUT, "time the medium was occupied so far [s]")
        self.add(Integer, "frames_rejected", 0, _OUT,
                 "input frames not sent (count gone backwards) and actuator frames the "
                 "gateway's end-to-end check refused, so far")
        self.add(Integer, "alarms", 0, _OUT,
                 "intrusion alarms raised so far by the bus's detector (nodes.ids): rate monitor, "
                 "the ECUs' own-id check, the ECUs' receivers (their rx_alarm inputs), the gateway's receiver")
        self.add(Integer, "auth_failures", 0, _OUT,
                 "actuator frames the gateway rejected as not authentic (SecOC MAC or freshness) so far")
        self.add(String, "report_path", "", _P,
                 "JSON written at terminate: alarms, safe states, security and fault statistics "
                 "(empty: beside log_path, as <log stem>.security.json; no log_path: none)")
        self._sc = sc
        self._channel = None
        self._monitor_log = None

    def _initialise(self):
        problems = []
        problem = classic_bitrate_problem(self.bitrate_bps)
        if problem:
            problems.append(f"bitrate_bps: {problem}")
        if self.tx_queue_depth < 1:
            problems.append(f"tx_queue_depth must be >= 1, got {self.tx_queue_depth}")
        problem = log_epoch_problem(self.log_epoch_s)
        if problem:
            problems.append(f"log_epoch_s {problem}")
        if problems:
            return problems
        if self._monitor_log is not None or self._channel is not None:   # a second initialisation
            self._finish()
        if not self.log_path and os.environ.get(LOG_ENV):
            # a master that cannot set Strings (fmpy's SSP master): the environment says
            self.log_path = os.environ[LOG_ENV]
            self.log(f"log_path from {LOG_ENV}: {os.path.abspath(self.log_path)}", Fmi2Status.ok)
        if not self.log_path:
            # nothing written where nobody asked for it (the importer's working directory)
            self.log(f"no candump log: set the parameter log_path to a file, or the environment variable "
                     f"{LOG_ENV} for a master that cannot set Strings", Fmi2Status.ok)
        if self.log_path:
            if not os.path.isabs(self.log_path):
                self.log(f"log_path {self.log_path!r} is relative: the candump log goes to "
                         f"{os.path.abspath(self.log_path)}", Fmi2Status.ok)
            try:
                self._monitor_log = Monitor(self.log_path, keep=False, log_epoch_s=self.log_epoch_s)
            except OSError as err:
                return [f"cannot write log_path {self.log_path!r}: {err.strerror}"]
        sc = self._sc
        self._codec = codec = FrameCodec()
        keyed, problem = self._with_bundled_keys(sc)
        if problem:
            return [problem]
        try:
            # its keys from the copy in the resources
            protection = protection_of(keyed, codec)
            plan = FaultPlan.from_scenario(sc, codec)
        except Exception as err:   # InputError: the scenario's keys or faults
            return [f"scenario: {err}"]
        self._report_path = self.report_path or (
            str(Path(self.log_path).with_suffix(".security.json")) if self.log_path else "")
        # a channel of this instance's own: instances in one process never cross-talk
        self._channel = f"fmu-{uuid.uuid4().hex}"
        cfg = {"channel": self._channel, "bitrate": self.bitrate_bps, "tx_queue_depth": self.tx_queue_depth,
               "data_bitrate": self.data_bitrate_bps}
        self._monitor = SimBus(node_name="monitor", **cfg)
        self._nodes = [SimBus(node_name=f"ECU_{i}", **cfg) for i in range(1, self._n + 1)]
        self._sim = SimChannel.get(self._channel)
        self._sim.advance(self._start_time_s)
        self._protection = protection
        self._plan = plan
        self._sense_names = [[sense_name(i, name) for name in OUTPUT_NAMES] for i in range(1, self._n + 1)]
        # the gateway of every runtime: command_timeout_s, the safe state from the
        # vehicles' sensors (the plants' outputs wired in), the scenario's protection
        self._gateway = Gateway.from_scenario(sc, self._apply_force, codec=codec, sense=self._sense,
                                              protection=protection, say=self._say)
        self._ids = ids = detector_from_scenario(sc, codec=codec, bus_time_is_simulation=True,
                                                 protection=protection)
        # the receivers in the in-process run's order: every ECU's, then the gateway's
        self._rx_relays = [_RelayedReceiver() for _ in range(self._n)]
        self._rx_alarms_seen = [0] * self._n
        for i, relay in enumerate(self._rx_relays, start=1):
            ids.watch(f"ECU_{i}", relay)
        ids.watch(GATEWAY_NODE, self._gateway.rx)
        # the ECUs are FMUs of their own: what the policy makes them distrust goes out as
        # one bit mask per ECU (distrusted_name), which its FMU applies
        self._ecu_views = [_EcuView(i, [nb.index + 1 for nb in build_law(sc, i - 1).neighbours])
                           for i in range(1, self._n + 1)]
        DegradationPolicy(self._ecu_views, self._gateway, authenticated=protection.mode == "secoc",
                          codec=codec).attach(ids)
        self._attacker = None
        if plan.has_attacker:
            self._attacker_node = SimBus(node_name=ATTACKER_NODE, **cfg)
            self._attacker = AttackerStage(plan, self._attacker_node, protection.sender, codec,
                                           bus_time_is_simulation=True, tx_queue_depth=self.tx_queue_depth)
        self._rows_before = None
        self._actuator_ids = frozenset(actuator_frame_id(i) for i in range(1, self._n + 1))
        self._heard = [{fid: 0 for fid, _ in slots} for slots in self._unheard]
        self._last_count = [[0, 0] for _ in range(self._n)]
        self._busy_bits = 0
        self.frames_delivered = self.frames_dropped = self.frames_rejected = 0
        self.alarms = self.auth_failures = 0
        self.busy_s = 0.0
        return []

    @staticmethod
    def _policy_phase(views, phase):
        for view in views:
            view.phase = phase

    def _grid_end(self, t_s, h_s):
        """The step's end as the in-process run has it, start + k * h (a master's t + h
        can lie an ulp above; a frame queued at the next t would then queue at the
        medium's later now, and its delivery time move by that ulp)."""
        t_end_s = t_s + h_s
        k = round((t_end_s - self._start_time_s) / h_s)
        grid_s = self._start_time_s + k * h_s
        if abs(grid_s - t_end_s) <= COMMUNICATION_TOLERANCE_S and grid_s > t_s and grid_s >= self._sim.now_s:
            return grid_s
        return t_end_s

    def _add_slot(self, slot, causality, what):
        for name, kind, text in slot_variables(slot, what):
            self.add(Real if kind == "Real" else Integer, name, 0.0 if kind == "Real" else 0, causality, text)

    def _sense(self):
        """Every vehicle's plant outputs as wired in (OUTPUT_NAMES order)."""
        return [[getattr(self, name) for name in names] for names in self._sense_names]

    def _step(self, t_s, h_s):
        plan, codec = self._plan, self._codec
        corrupt = plan.corrupt if plan.corrupts else None
        for i, (node, inputs, last) in enumerate(zip(self._nodes, self._inputs_of, self._last_count)):
            for k, (frame_id, slot) in enumerate(inputs):
                count_name = slot.count
                count = getattr(self, count_name)
                if count != last[k]:
                    advance = (count - last[k]) % _COUNT_SPAN
                    last[k] = count   # a restarted sender is heard from its next frame
                    if advance >= _BACKWARDS:
                        self._reject(t_s, f"frame 0x{frame_id:03X} (input {count_name}={count}) not sent: "
                                          "its count went backwards")
                        continue
                    try:
                        data, fd, brs = slot.read(self, codec.length_bytes(frame_id))
                    except ValueError as err:
                        self._reject(t_s, f"frame 0x{frame_id:03X} (input {count_name}={count}) not sent: {err}")
                        continue
                    msg = (can.Message(arbitration_id=frame_id, data=data, timestamp=t_s, is_extended_id=False,
                                       is_fd=True, bitrate_switch=brs) if fd else make_message(frame_id, data, t_s))
                    # corruption is on the wire: once per frame, in the order the in-process
                    # ECUs send (ECU 1's command, its state, ECU 2's ...), as TxFaults does
                    # the own-id check knows what ECU_i sent (as RxFaults.send in-process)
                    self._ids.own_sent(f"ECU_{i + 1}", msg, t_s)
                    node.send(corrupt(msg, t_s) if corrupt is not None else msg)
        t_end_s = self._grid_end(t_s, h_s)
        # the plants' outputs at t (what the attacker of the in-process run reads when it
        # spoofs a state): the inputs of the previous step, at its end
        rows_now = self._sense()
        if self._attacker is not None:
            self._attacker.after(0, t_s, self._rows_before if self._rows_before is not None else rows_now)
        self._rows_before = rows_now
        sim = self._sim
        sim.advance(t_end_s)
        if self._attacker is not None:
            self._attacker.before(0, t_end_s)
        gateway, ids = self._gateway, self._ids
        views = self._ecu_views
        self._policy_phase(views, "wire")
        lost = plan.lost if plan.loses else None
        index_of = {}   # (id, delivery time) -> its state slot's count
        while True:
            msg = self._monitor.recv(0.0)
            if msg is None:
                break
            # the in-process bus stage's order: gateway, monitor (log), detector; every
            # frame read at the step's end, when its force reaches the plant
            command = msg.arbitration_id in self._actuator_ids and not msg.is_extended_id
            refused = self._e2e_refused() if command else 0
            if lost is None or not lost(GATEWAY_NODE, msg, t_end_s):
                gateway.on_frame(msg, t_end_s)
            if command and self._e2e_refused() > refused:
                self._reject(msg.timestamp, f"actuator frame 0x{msg.arbitration_id:03X} refused by the "
                                            "gateway's check (CRC, counter, MAC, freshness or length)")
            if self._monitor_log is not None:
                self._monitor_log.on_frame(msg, msg.timestamp)
            ids.on_frame(msg, t_end_s)
            state = self._state_out.get(msg.arbitration_id)
            if state is not None and len(msg.data) <= state.data_bytes and (
                    state.format is not None or not msg.is_fd):
                # (a frame the slot cannot carry, e.g. an attacker's 64-byte FD frame at a
                # state id, stays on the bus and in the log; no ECU would take it either)
                index = int32(getattr(self, state.count) + 1)
                setattr(self, state.count, index)
                index_of[(msg.arbitration_id, msg.timestamp)] = index
                state.write(self, msg)
                setattr(self, state.time, msg.timestamp)
        gateway.check_timeouts(t_end_s)
        for i, node in enumerate(self._nodes, start=1):
            # the ECU nodes transmit here (their ECUs read the outputs); what the channel
            # hands them is only looked at for their own ids (a frame of ECU_i's that ECU_i
            # did not send: spoofing), then dropped, or it would pile up over a long run
            name = f"ECU_{i}"
            heard = self._heard[i - 1]
            self._policy_phase(views, i)
            while True:
                msg = node.recv(0.0)
                if msg is None:
                    break
                # RxFaults' order: the loss first, then the own-id check
                if lost is not None and lost(name, msg, msg.timestamp):
                    continue
                if ids.own_frame(name, msg, msg.timestamp):
                    continue
                index = index_of.get((msg.arbitration_id, msg.timestamp))
                if index is not None and msg.arbitration_id in heard:
                    heard[msg.arbitration_id] = index
            if lost is not None:
                for frame_id, out in self._unheard[i - 1]:
                    count = getattr(self, self._state_out[frame_id].count)
                    setattr(self, out, int32(count - heard[frame_id]))
        self._policy_phase(views, "poll")
        self._take_rx_alarms(t_s)
        ids.poll(t_end_s)
        delivered = sim.stats.delivered
        self._busy_bits += sum(tr.bits for tr in delivered)
        self.frames_delivered = int32(self.frames_delivered + len(delivered))
        # the record of every transmission would grow without bound over a long run;
        # the counters above are all this FMU puts out
        delivered.clear()
        self.frames_dropped = int32(sum(sim.stats.drops.values()))
        self.busy_s = self._busy_bits / sim.bitrate_bps
        self.alarms = int32(len(ids.alarms))
        self.auth_failures = int32(self._auth_failures())
        for i, safe in enumerate(gateway.safe, start=1):
            setattr(self, safe_state_name(i), 1 if safe else 0)
        for view in self._ecu_views:
            setattr(self, distrusted_name(view.vehicle), view.output())
        return True

    def _take_rx_alarms(self, t_s):
        """The alarms the ECUs' receivers raised in their step, from their rx_alarm
        inputs, to the relays the detector reads at its poll."""
        for i, ((count_name, slots), relay) in enumerate(zip(self._rx_alarm_inputs, self._rx_relays)):
            count = getattr(self, count_name)
            seen = self._rx_alarms_seen[i]
            if count == seen:
                continue
            advance = (count - seen) % _COUNT_SPAN
            self._rx_alarms_seen[i] = count
            if advance >= _BACKWARDS:
                self.log(f"t={t_s!r}: receiver alarms of ECU_{i + 1} (input {count_name}={count}) not taken: "
                         "its count went backwards", Fmi2Status.warning)
                continue
            if advance > len(slots):
                self.log(f"t={t_s!r}: ECU_{i + 1} raised {advance} receiver alarms in one step; its "
                         f"{len(slots)} alarm inputs carry the first {len(slots)}", Fmi2Status.warning)
            for fid, kind, time in slots[:advance]:
                relay.alarms.append((float(getattr(self, time)), int(getattr(self, fid)),
                                     rx_alarm_kind(int(getattr(self, kind)))))

    def _e2e_refused(self) -> int:
        stats = self._gateway.rx.stats()
        return sum(int(stats.get(k, 0) or 0) for k in _REFUSED_KEYS)

    def _auth_failures(self) -> int:
        stats = self._gateway.rx.stats()
        return int(stats.get("auth_failures", 0) or 0)

    def _say(self, text):
        self.log(text, Fmi2Status.ok)

    def _reject(self, t_s, what):
        before = self.frames_rejected
        self.frames_rejected = int32(before + 1)
        if before < LOG_FIRST or (before + 1) % LOG_EVERY == 0:
            self.log(f"t={t_s!r}: {what}; {before + 1} frames rejected so far (the first "
                     f"{LOG_FIRST} are logged, then one line every {LOG_EVERY})", Fmi2Status.warning)

    def _apply_force(self, i, fx_n, fy_n):
        fx, fy = self._force_out[i]
        setattr(self, fx, fx_n)
        setattr(self, fy, fy_n)

    def report(self) -> dict:
        """What the JSON beside the log holds (the in-process record's names)."""
        g = self._gateway
        out = {"security_mode": self._protection.mode,
               "alarms": list(self._ids.alarms),
               "detector": self._ids.stats(),
               "safe_states": [{"t_s": t, "vehicle": i + 1, "entered": bool(entered)}
                               for t, i, entered in g.transitions],
               "distrusts": [{"t_s": t, "vehicle": j, "reason": why} for t, j, why in g.distrusts],
               "protection_stats": {GATEWAY_NODE: g.rx.stats()},
               "gateway_stats": g.stats(),
               "fault_stats": self._plan.stats() | {"plan": self._plan.describe()}}
        if self._attacker is not None:
            out["fault_stats"]["attacker"] = self._attacker.stats()
        return out

    def _finish(self):
        if self._monitor_log is not None:
            self._monitor_log.stop()
            self._monitor_log = None
        if self._channel is not None:
            if self._report_path:
                try:
                    Path(self._report_path).write_text(json.dumps(self.report(), indent=1, default=str) + "\n",
                                                       encoding="utf-8")
                except OSError as err:
                    self.log(f"cannot write report_path {self._report_path!r}: {err.strerror}",
                             Fmi2Status.warning)
            nodes = [self._monitor, *self._nodes]
            if self._attacker is not None:
                nodes.append(self._attacker_node)
            for bus in nodes:
                bus.shutdown()
            SimChannel.discard(self._channel)
            self._channel = None


def sense_name(i: int, output: str) -> str:
    """The bus FMU's input of vehicle i's (1-based) plant output `output`."""
    return f"AV{i}_{output}"


def safe_state_name(i: int) -> str:
    return f"AV{i}_safe_state"


def distrusted_name(i: int) -> str:
    return f"ECU_{i}_distrusted"


def unheard_name(i: int, k: int) -> str:
    """The bus FMU's output of ECU i's slot k (1-based): frames it did not hear."""
    return f"ECU_{i}_rx{k}_unheard"


class _RelayedReceiver:
    """An ECU's receiver as the detector watches it inside the bus FMU: the alarms
    (t_s, frame_id, kind) its ECU FMU handed over, appended as they arrive."""

    __slots__ = ("alarms",)

    def __init__(self):
        self.alarms = []


class _EcuView:
    """An ECU as DegradationPolicy sees it, inside the bus FMU: what it is told to
    distrust becomes a bit mask its FMU reads at its next step.

    When: in the in-process run an alarm raised by the monitor's dispatch (flooding,
    before the ECUs step) reaches every ECU in that step; one raised by ECU m's own-id
    check reaches the ECUs after m in that step and those before it in the next; one
    raised in the detector's poll (after the ECUs) every ECU in the next. The ECU FMUs
    step first in the next step, so a change that reaches this ECU "in the next step"
    is held back one bus step (`phase`, set by the bus as it goes)."""

    def __init__(self, vehicle: int, neighbour_ids):
        self.vehicle = vehicle
        self.neighbour_ids = list(neighbour_ids)
        self.mask = 0
        self._later = []
        # "wire" (the monitor's dispatch), an ECU's number (its own-id check), "poll"
        self.phase = "wire"

    def _late(self) -> bool:
        phase = self.phase
        return phase == "poll" or (isinstance(phase, int) and self.vehicle < phase)

    def distrust(self, j: int, t_s: float, reason: str) -> None:
        self._change(j, True)

    def trust(self, j: int, t_s: float) -> None:
        self._change(j, False)

    def _change(self, j: int, distrust: bool) -> None:
        if self._late():
            self._later.append((j, distrust))
        else:
            self._apply(j, distrust)

    def _apply(self, j: int, distrust: bool) -> None:
        bit = 1 << (j - 1)
        self.mask = self.mask | bit if distrust else self.mask & ~bit

    def output(self) -> int:
        """The mask for this step's output; what was held back shows in the next one."""
        out = self.mask
        for j, distrust in self._later:
            self._apply(j, distrust)
        self._later.clear()
        return out
