"""The nodes of the signal path on their own: gateway, monitor, sensors, the ECU's rule
for silent neighbours, and the stepper's order."""

import uuid

import can
import pytest

from fmu_setm.can_bus.bus import make_message, open_bus
from fmu_setm.can_bus.codec import FrameCodec
from fmu_setm.can_bus.dbc import actuator_frame_id, position_frame_id, state_frame_id, velocity_frame_id
from fmu_setm.can_bus.e2e import TxCounter
from fmu_setm.can_bus.interfaces.simbus import SimChannel
from fmu_setm.can_bus.log import read_log
from fmu_setm.can_bus.timing import frame_bits
from fmu_setm.nodes.ecu import Ecu
from fmu_setm.nodes.gateway import Gateway
from fmu_setm.nodes.monitor import Monitor, dispatch
from fmu_setm.nodes.sensors import Sample, SensorPublisher, SensorReader, sample
from fmu_setm.scenario import load_scenario, neighbours_of
from fmu_setm.sim.run import _sim_stats
from fmu_setm.sim.stepper import run_steps
from fmu_setm.models.plant import OUTPUT_NAMES

CODEC = FrameCodec()


def actuator(vehicle, fx, fy, counter, t=0.0):
    fid = actuator_frame_id(vehicle)
    return make_message(fid, CODEC.encode_actuator(vehicle, fx, fy, counter), t)


class Forces:
    def __init__(self, n):
        self.f = [(None, None)] * n

    def __call__(self, i, fx, fy):
        self.f[i] = (fx, fy)


def test_gateway_applies_checked_commands_and_holds_them():
    forces = Forces(2)
    gw = Gateway(2, forces, codec=CODEC)
    gw.on_frame(actuator(2, 1200.0, -50.0, 0), 0.1)
    assert forces.f[1] == (pytest.approx(1200.0, abs=1), pytest.approx(-50.0, abs=1))
    bad = actuator(2, -3000.0, 0.0, 1)
    bad.data = bytearray(bad.data)
    bad.data[-1] ^= 0xFF                        # wrong CRC: refused, the old command stays
    gw.on_frame(bad, 0.2)
    gw.on_frame(actuator(2, 500.0, 0.0, 0), 0.3)   # repeated counter: refused
    assert forces.f[1][0] == pytest.approx(1200.0, abs=1)
    assert forces.f[0] == (None, None)
    assert gw.stats()["drops_crc"] == 1 and gw.stats()["drops_counter"] == 1
    assert gw.applied == [(0.1, 1)]


def test_gateway_drop_window_and_safe_state():
    forces, said = Forces(1), []
    gw = Gateway(1, forces, codec=CODEC, drop=[(actuator_frame_id(1), 1.0, 2.0)], command_timeout_s=1.5,
                 say=said.append)
    gw.on_frame(actuator(1, 800.0, 0.0, 0), 0.5)
    gw.on_frame(actuator(1, 900.0, 0.0, 1), 1.5)     # inside the window: lost on request
    assert forces.f[0][0] == pytest.approx(800.0, abs=1) and gw.dropped_on_request == 1
    gw.check_timeouts(1.9)
    assert not gw.safe[0]
    gw.check_timeouts(2.01)                           # 1.51 s without a command
    assert gw.safe[0] and forces.f[0] == (0.0, 0.0) and "safe state" in said[-1]
    gw.on_frame(actuator(1, 700.0, 0.0, 2), 2.5)
    assert not gw.safe[0] and forces.f[0][0] == pytest.approx(700.0, abs=1) and "back" in said[-1]
    assert gw.stats()["dropped_on_request"] == 1


def test_gateway_ignores_what_is_not_an_actuator_frame():
    forces = Forces(1)
    gw = Gateway(1, forces, codec=CODEC)
    gw.on_frame(can.Message(arbitration_id=0x1ABCDEF, is_extended_id=True, data=bytes(8)), 0.0)
    gw.on_frame(make_message(state_frame_id(1), bytes(8), 0.0), 0.0)
    assert forces.f[0] == (None, None) and gw.applied == []


def test_monitor_logs_and_keeps_frames_in_simulation_time(tmp_path):
    channel = f"mon-{uuid.uuid4().hex[:6]}"
    a, b = open_bus("virtual", channel), open_bus("virtual", channel)
    try:
        sim_mon = Monitor(tmp_path / "sim.log")
        kernel_mon = Monitor(None, bus_time_is_simulation=False)
        a.send(actuator(1, 10.0, 0.0, 0, t=0.123))
        a.send(actuator(1, 20.0, 0.0, 1, t=0.124))
        assert dispatch(b, 7.5, sim_mon.on_frame, kernel_mon.on_frame) == 2
        assert [f[0] for f in sim_mon.frames] == [0.123, 0.124]
        assert [f[0] for f in kernel_mon.frames] == [7.5, 7.5]   # a real bus: the time it was read
        sim_mon.stop()
        assert [round(m.timestamp, 3) for m in read_log(tmp_path / "sim.log")] == [0.123, 0.124]
    finally:
        a.shutdown()
        b.shutdown()


def test_sensor_frames_round_trip_and_a_lost_position_skips_the_step():
    channel = f"sens-{uuid.uuid4().hex[:6]}"
    tx, rx = open_bus("virtual", channel), open_bus("virtual", channel)
    try:
        pub = SensorPublisher(tx, CODEC)
        row = [0.0] * len(OUTPUT_NAMES)
        rows = [list(row), list(row)]
        rows[1][:4] = [1234.5678, 0.25, 11.5, -0.3]
        pub.publish(7, 0.007, rows)
        reader = SensorReader(2, CODEC, x0_m=1230.0)
        events = [reader.on_frame(m) for m in iter(lambda: rx.recv(0.05), None)]
        events = [e for e in events if e is not None]
        assert events[0] == ("clock", 7)
        what, s = events[1]
        assert what == "sample" and len(events) == 2
        assert s.x_m == pytest.approx(1234.5678, abs=1e-4) and s.vx_mps == pytest.approx(11.5, abs=1e-4)
        # a velocity frame without its position is not a sample
        fid = velocity_frame_id(2)
        assert reader.on_frame(make_message(fid, CODEC.encode_velocity(2, 1.0, 0.0, 5), 0.0)) is None
        pub.stop(8, 0.008)
        assert reader.on_frame(rx.recv(0.05)) == ("stop", 8)
        assert position_frame_id(1) not in reader._mine
    finally:
        tx.shutdown()
        rx.shutdown()
    assert sample(rows[1]) == Sample(1234.5678, 0.25, 11.5, -0.3)


def test_a_silent_neighbour_is_dropped_from_the_law_and_comes_back():
    """The one rule of every runtime (in-process, split, ECU FMU)."""
    sc = load_scenario("paper")
    channel = f"ecu-{uuid.uuid4().hex[:6]}"
    ecu_bus, peer = open_bus("virtual", channel), open_bus("virtual", channel)
    try:
        ecu = Ecu.from_scenario(sc, 1, ecu_bus)
        nbs = [j + 1 for j in neighbours_of(sc, 0)]
        weight = {n.index + 1: n.weight for n in ecu.law.neighbours}
        assert all(w > 0 for w in weight.values())
        t = 0.0
        tx = TxCounter()
        heard = nbs[0]
        while t < sc.bus.state_timeout_s + 0.2:
            t += 0.05
            fid = state_frame_id(heard)
            peer.send(make_message(fid, CODEC.encode_state(heard, 10.0, 0.0, 12.0, 0.0, tx.next(fid)), t))
            ecu.receive(t, 0.0)
            ecu.step(t, 0.0, 0.0, 12.0, 0.0)
        silent = nbs[1]
        assert [j for _, j in ecu.stats.silences] == [silent]
        now = {n.index + 1: n.weight for n in ecu.law.neighbours}
        assert now[silent] == 0.0 and now[heard] == weight[heard]
        fid = state_frame_id(silent)
        peer.send(make_message(fid, CODEC.encode_state(silent, -10.0, 0.0, 12.0, 0.0, 0), t + 0.01))
        ecu.receive(t + 0.01, 0.0)
        back = {n.index + 1: n.weight for n in ecu.law.neighbours}
        assert back[silent] == weight[silent]
        assert [j for _, j in ecu.stats.returns] == [silent]
    finally:
        ecu_bus.shutdown()
        peer.shutdown()


class _Plant:
    def __init__(self, log):
        self.log, self.x = log, 0.0

    def outputs(self):
        self.log.append("sample")
        return [self.x]

    def step(self, t, h):
        self.log.append("step")
        self.x += h


class _Stage:
    def __init__(self, log, name):
        self.log, self.name = log, name

    def before(self, k, t):
        self.log.append(f"{self.name}.before")

    def after(self, k, t, rows):
        self.log.append(f"{self.name}.after")


def test_stepper_order_within_a_step():
    log = []
    paced = []
    rows = run_steps([_Plant(log)], 2, 0.5, (_Stage(log, "a"), _Stage(log, "b")), pace=paced.append)
    one = ["a.before", "b.before", "sample", "a.after", "b.after", "step"]
    assert log == one + one + one[:-1]       # no step after the last sample
    assert list(rows) == [0.0, 0.5, 1.0] and paced == [0.0, 0.5, 1.0]
    assert run_steps([_Plant([])], 2, 0.5, record=False) is None


def test_pending_bits_count_the_frame_still_on_the_wire():
    name = f"pend-{uuid.uuid4().hex[:6]}"
    try:
        bus = can.Bus(interface="simbus", channel=name, bitrate=125_000, node_name="n1")
        msgs = [actuator(1, 100.0 * k, 0.0, k) for k in range(3)]
        for m in msgs:
            bus.send(m)
        sim = SimChannel.get(name)
        bits = [frame_bits(m.arbitration_id, bytes(m.data)) for m in msgs]
        sim.advance(bits[0] / 125_000 * 1.5)        # the first delivered, the second on the wire
        stats = _sim_stats(sim)
        assert len(stats["transmissions"]) == 1
        assert stats["pending_at_end"] == 2
        assert stats["pending_bits"] == bits[1] + bits[2]
        bus.shutdown()
    finally:
        SimChannel.discard(name)
