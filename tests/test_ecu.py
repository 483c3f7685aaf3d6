"""The ECU on a real python-can bus: what it sends, what it accepts, what it drops."""


import pytest

from fmu_setm.can_bus.bus import make_message
from fmu_setm.can_bus.codec import FrameCodec
from fmu_setm.can_bus.e2e import E2EReceiver, TxCounter
from fmu_setm.can_bus.dbc import actuator_frame_id, state_frame_id
from fmu_setm.scenario import load_scenario
from fmu_setm.nodes.ecu import Ecu, NeighbourEstimate
from fmu_setm.scenario import build_laws, trigger_config
from fmu_setm.control.trigger import Trigger
from fmu_setm.models.reference import paper_profile


def make_ecu(bus, vehicle=2):
    sc = load_scenario("paper")
    law = build_laws(sc)[vehicle - 1]
    init = {j: NeighbourEstimate(0.0, sc.vehicles[j - 1].offset_m[0], sc.vehicles[j - 1].offset_m[1], 12.0, 0.0)
            for j in (n.index + 1 for n in law.neighbours)}
    return Ecu(vehicle, law, Trigger(trigger_config(sc)), bus, init, FrameCodec(), paper_profile())


def test_first_step_fires_and_sends_command_and_state(bus_pair):
    ecu_bus, peer = bus_pair
    ecu = make_ecu(ecu_bus)
    assert ecu.step(0.25, 9.5, 0.8, 12.8, 0.0)
    msgs = [peer.recv(0.1), peer.recv(0.1)]
    assert [m.arbitration_id for m in msgs] == [actuator_frame_id(2), state_frame_id(2)]
    assert all(m.timestamp == 0.25 for m in msgs)   # simulation time, not the wall clock
    rx = E2EReceiver()
    state = rx.receive(msgs[1])
    assert state.values["vx_mps"] == pytest.approx(12.8, abs=0.01)
    assert state.values["x_wrapped_m"] == pytest.approx(9.5, abs=0.001)
    assert rx.receive(msgs[0]).kind == "actuator"
    assert ecu.stats.frames_sent == 2 and ecu.stats.events == 1


def test_neighbour_state_frame_updates_the_estimate_quantised(bus_pair):
    ecu_bus, peer = bus_pair
    ecu = make_ecu(ecu_bus)
    codec, tx = FrameCodec(), TxCounter()
    fid = state_frame_id(3)
    peer.send(make_message(fid, codec.encode_state(3, 24.0123, 12.3456, 12.345, 0.1234, tx.next(fid)), 0.5))
    ecu.receive(0.501, 9.5)
    est = ecu.estimates[3]
    assert est.t_s == 0.5
    assert est.x_m == pytest.approx(24.0123, abs=0.001) and est.x_m != 24.0123   # 2 mm steps
    assert est.vx_mps == pytest.approx(12.34, abs=0.011)
    # between frames the neighbour is extrapolated at its last speed
    assert est.position_at(1.5)[0] == pytest.approx(est.x_m + est.vx_mps * 1.0)


def test_corrupted_and_repeated_frames_are_dropped_counted_and_survived(bus_pair):
    ecu_bus, peer = bus_pair
    ecu = make_ecu(ecu_bus)
    codec, tx = FrameCodec(), TxCounter()
    fid = state_frame_id(1)
    good = codec.encode_state(1, 30.0, 0.0, 12.0, 0.0, tx.next(fid))
    peer.send(make_message(fid, good, 0.1))
    bad = bytearray(codec.encode_state(1, 99.0, 0.0, 12.0, 0.0, tx.next(fid)))
    bad[0] ^= 0x04
    peer.send(make_message(fid, bytes(bad), 0.2))
    peer.send(make_message(fid, good, 0.3))            # a replay: counter did not advance
    ecu.receive(0.31, 9.5)
    assert ecu.estimates[1].x_m == pytest.approx(30.0, abs=0.002)
    assert ecu.estimates[1].t_s == 0.1
    assert ecu.rx.drops_crc == 1 and ecu.rx.drops_counter == 1
    peer.send(make_message(fid, codec.encode_state(1, 31.0, 0.0, 12.0, 0.0, tx.next(fid)), 0.4))
    ecu.receive(0.41, 9.5)
    assert ecu.estimates[1].x_m == pytest.approx(31.0, abs=0.002)   # stream recovered
    assert ecu.step(0.41, 9.5, 0.8, 12.8, 0.0)                       # and the ECU runs on


def test_silent_neighbour_is_reported_once(bus_pair):
    ecu_bus, _ = bus_pair
    ecu = make_ecu(ecu_bus)
    ecu.state_timeout_s = 0.5
    ecu.step(0.4, 9.5, 0.8, 12.8, 0.0)
    assert ecu.stats.silences == []
    ecu.step(0.6, 9.5, 0.8, 12.8, 0.0)
    ecu.step(0.7, 9.5, 0.8, 12.8, 0.0)
    assert sorted(j for _, j in ecu.stats.silences) == [1, 3]
