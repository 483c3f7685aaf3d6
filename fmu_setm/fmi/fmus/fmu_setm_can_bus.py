"""FMI 2.0 co-simulation wrapper of the simulated CAN bus (can_bus.interfaces.simbus),
with the actuator gateway and the candump log of the package's own master.

Inputs: every ECU's actuator and state frames as Integer signals (can_bus.fmi_frames).
Within doStep(t, h) the frames whose count changed are queued at t at their ECU's node;
the medium then runs to t + h: lowest identifier wins arbitration, each frame takes its
exact length at bitrate_bps, and is delivered at its end of frame. Outputs at t + h: the
last delivered state frame of each vehicle with its delivery time, the force of the last
accepted actuator frame of each vehicle (end-to-end checked, held as the gateway of the
in-process master holds it), and the bus statistics. Every delivered frame is written to
log_path in candump -l format, stamped with its delivery time plus log_epoch_s (the
in-process run's default, can_bus.log.DEFAULT_LOG_EPOCH_S: the two logs are equal).

Needs the fmu-setm package importable in the interpreter that runs the FMU.
"""

import os
import uuid

from pythonfmu import Fmi2Causality, Integer, Real, String
from pythonfmu.enums import Fmi2Status

from can_bus import fmi_frames
from can_bus.bus import make_message
from can_bus.codec import FrameCodec
from can_bus.dbc import actuator_frame_id, actuator_name, state_frame_id, state_name
from can_bus.interfaces.simbus import SimBus, SimChannel
from can_bus.log import DEFAULT_LOG_EPOCH_S, log_epoch_problem
from can_bus.timing import classic_bitrate_problem
from fmu_setm.fmi.slave import ScenarioSlave
from fmu_setm.nodes.gateway import Gateway
from fmu_setm.nodes.monitor import Monitor

_P, _IN, _OUT = Fmi2Causality.parameter, Fmi2Causality.input, Fmi2Causality.output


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
        self.add(String, "log_path", "bus.log", _P,
                 "candump -l log of every delivered frame (relative to the working directory); "
                 "empty: no log")
        self.add(Real, "log_epoch_s", DEFAULT_LOG_EPOCH_S, _P,
                 "added to every timestamp in the log [s]: simulation time t is logged as "
                 "log_epoch_s + t (>= 0; 0: simulation time as it is, which can-utils' "
                 "log2asc misreads)")
        self._inputs_of = []
        for i in range(1, n + 1):
            node = []
            for kind, frame_id in (("actuator", actuator_frame_id(i)), ("state", state_frame_id(i))):
                names = fmi_frames.signal_names(f"ECU_{i}_{kind}")
                self.add(Integer, names[0], 0, _IN, f"{kind} frames ECU_{i} has sent so far")
                self.add(Integer, names[1], 0, _IN, f"data bytes 0-3 of ECU_{i}'s last {kind} frame")
                self.add(Integer, names[2], 0, _IN, f"data bytes 4-7 of ECU_{i}'s last {kind} frame")
                node.append((frame_id, names))
            self._inputs_of.append(node)
        self._state_out = {}
        self._force_out = []
        for i in range(1, n + 1):
            names = fmi_frames.signal_names(state_name(i), with_time=True)
            self.add(Integer, names[0], 0, _OUT, f"{state_name(i)} frames delivered so far")
            self.add(Integer, names[1], 0, _OUT, f"data bytes 0-3 of the last {state_name(i)}")
            self.add(Integer, names[2], 0, _OUT, f"data bytes 4-7 of the last {state_name(i)}")
            self.add(Real, names[3], 0.0, _OUT, f"delivery time [s] of the last {state_name(i)}")
            self._state_out[state_frame_id(i)] = names
            fx, fy = f"{actuator_name(i)}_force_x_n", f"{actuator_name(i)}_force_y_n"
            self.add(Real, fx, 0.0, _OUT, f"gateway: longitudinal force of the last accepted {actuator_name(i)}")
            self.add(Real, fy, 0.0, _OUT, f"gateway: lateral force of the last accepted {actuator_name(i)}")
            self._force_out.append((fx, fy))
        self.add(Integer, "frames_delivered", 0, _OUT, "frames delivered so far")
        self.add(Integer, "frames_dropped", 0, _OUT, "frames dropped at full transmit queues so far")
        self.add(Real, "busy_s", 0.0, _OUT, "time the medium was occupied so far [s]")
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
        if self._monitor_log is not None:   # a second initialisation
            self._finish()
        if self.log_path:
            if not os.path.isabs(self.log_path):
                # a master that cannot set Strings (fmpy's SSP master) leaves the default:
                # say where the log goes
                self.log(f"log_path {self.log_path!r} is relative: the candump log goes to "
                         f"{os.path.abspath(self.log_path)}", Fmi2Status.ok)
            try:
                self._monitor_log = Monitor(self.log_path, keep=False, log_epoch_s=self.log_epoch_s)
            except OSError as err:
                return [f"cannot write log_path {self.log_path!r}: {err.strerror}"]
        # a channel of this instance's own: instances in one process never cross-talk
        self._channel = f"fmu-{uuid.uuid4().hex}"
        cfg = {"channel": self._channel, "bitrate": self.bitrate_bps, "tx_queue_depth": self.tx_queue_depth}
        self._monitor = SimBus(node_name="monitor", **cfg)
        self._nodes = [SimBus(node_name=f"ECU_{i}", **cfg) for i in range(1, self._n + 1)]
        self._sim = SimChannel.get(self._channel)
        self._sim.advance(self._start_time_s)
        self._codec = codec = FrameCodec()
        self._gateway = Gateway(self._n, self._apply_force, codec=codec)
        self._last_count = [[0, 0] for _ in range(self._n)]
        self._busy_bits = 0
        self.frames_delivered = self.frames_dropped = 0
        self.busy_s = 0.0
        return []

    def _step(self, t_s, h_s):
        for node, inputs, last in zip(self._nodes, self._inputs_of, self._last_count):
            for k, (frame_id, (count_name, lo_name, hi_name)) in enumerate(inputs):
                count = getattr(self, count_name)
                if count != last[k]:
                    last[k] = count
                    data = fmi_frames.unpack(getattr(self, lo_name), getattr(self, hi_name),
                                             self._codec.length_bytes(frame_id))
                    node.send(make_message(frame_id, data, t_s))
        sim = self._sim
        sim.advance(t_s + h_s)
        for node in self._nodes:
            # the ECU nodes only transmit here (their ECUs read the outputs); what the
            # channel hands them would pile up over a long run
            node.rx_queue.clear()
        while True:
            msg = self._monitor.recv(0.0)
            if msg is None:
                break
            if self._monitor_log is not None:
                self._monitor_log.on_frame(msg, msg.timestamp)
            fid = msg.arbitration_id
            state = self._state_out.get(fid)
            if state is not None:
                count_name, lo_name, hi_name, time_name = state
                setattr(self, count_name, getattr(self, count_name) + 1)
                lo, hi = fmi_frames.pack(msg.data)
                setattr(self, lo_name, lo)
                setattr(self, hi_name, hi)
                setattr(self, time_name, msg.timestamp)
                continue
            self._gateway.on_frame(msg, msg.timestamp)
        delivered = sim.stats.delivered
        self._busy_bits += sum(tr.bits for tr in delivered)
        self.frames_delivered += len(delivered)
        # the record of every transmission would grow without bound over a long run;
        # the counters above are all this FMU puts out
        delivered.clear()
        self.frames_dropped = sum(sim.stats.drops.values())
        self.busy_s = self._busy_bits / sim.bitrate_bps
        return True

    def _apply_force(self, i, fx_n, fy_n):
        fx, fy = self._force_out[i]
        setattr(self, fx, fx_n)
        setattr(self, fy, fy_n)

    def _finish(self):
        if self._monitor_log is not None:
            self._monitor_log.stop()
            self._monitor_log = None
        if self._channel is not None:
            for bus in [self._monitor, *self._nodes]:
                bus.shutdown()
            SimChannel.discard(self._channel)
            self._channel = None
