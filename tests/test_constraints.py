"""Constraints that hold when they bind, piece by piece: the map past its bounds, the
safety filter, the approach floor of the trigger, the heartbeat."""

import math
import uuid

import can
import numpy as np
import pytest

from fmu_setm.can_bus.bus import open_bus
from fmu_setm.can_bus.dbc import actuator_frame_id, state_frame_id
from fmu_setm.can_bus.interfaces.simbus import SimChannel
from fmu_setm.control import constraint_map as cm
from fmu_setm.control.law import Bounds, Gains, Neighbour, VehicleLaw
from fmu_setm.control.safety import Limits, SafetyConfig, acceleration_window
from fmu_setm.control.trigger import approach_fires
from fmu_setm.nodes.ecu import Ecu
from fmu_setm.nodes.gateway import Gateway
from fmu_setm.scenario import load_scenario

LIMITS = Limits(-9000.0, 5400.0, 3000.0)
B = Bounds((3.0, 16.0), (-1.5, 1.5), (5.0, 20.0), 0.05)


def test_the_map_continues_past_its_bounds_finite_and_increasing():
    lo, hi = 3.0, 16.0
    vs = np.linspace(-20.0, 40.0, 6001)
    s = [cm.extended_unconstrained(v, lo, hi) for v in vs]
    assert all(math.isfinite(x) for x in s)
    assert all(b > a for a, b in zip(s, s[1:]))
    for v in (3.5, 9.5, 15.9):
        assert cm.extended_unconstrained(v, lo, hi) == cm.to_unconstrained(v, lo, hi)
    w = cm.edge_width(lo, hi)
    for edge in (lo + w, hi - w):        # continuous where the extension takes over
        assert cm.extended_unconstrained(edge - 1e-12, lo, hi) == pytest.approx(
            cm.extended_unconstrained(edge + 1e-12, lo, hi), abs=1e-6)


def law(neighbours=(), limits=LIMITS, **gains):
    return VehicleLaw((0.0, 0.0), list(neighbours), 1.0, 1800.0, Gains(**gains), B, limits=limits)


def test_a_state_past_its_bound_has_a_finite_error_that_grows_and_restores():
    lw = law()
    z = [lw.errors((0.0, 0.0), (vx, 0.0), [], (0.0, 0.0), (12.0, 0.0)).z2[0] for vx in (15.9, 16.0, 16.5, 17.0)]
    assert all(math.isfinite(x) for x in z) and z == sorted(z) and len(set(z)) == 4
    # past the bound the command brakes, and harder the further out
    forces = []
    for vx in (16.0, 16.5, 17.0):
        e = lw.errors((0.0, 0.0), (vx, 0.0), [], (0.0, 0.0), (12.0, 0.0))
        forces.append(lw.command(e, (0.0, 0.0), (vx, 0.0), [], [], (12.0, 0.0), (0.0, 0.0))[0])
    assert all(f < 0 for f in forces)
    assert lw.errors((0.0, 0.0), (17.0, 0.0), [], (0.0, 0.0), (12.0, 0.0)).headroom < 0


def test_the_speed_filter_lets_a_bound_be_approached_only_ever_more_slowly():
    for v, expect_max in ((15.0, 2.0 * (15.95 - 15.0)), (15.9, 2.0 * 0.05), (16.2, 2.0 * (15.95 - 16.2))):
        (_, hi_x), _ = acceleration_window((0.0, 0.0), (v, 0.0), [], [], B, LIMITS, 1800.0, (0.0, 0.0),
                                           SafetyConfig(), [10.0, 0.0])
        assert hi_x == pytest.approx(expect_max)
    # far from every bound the window is the actuator's own
    (lo_x, hi_x), (lo_y, hi_y) = acceleration_window((0.0, 0.0), (9.0, 0.0), [], [], B, LIMITS, 1800.0,
                                                     (0.0, 0.0), SafetyConfig(), [0.0, 0.0])
    assert (lo_x, hi_x) == pytest.approx((-5.0, 3.0)) and (lo_y, hi_y) == pytest.approx((-5 / 3, 5 / 3))


def test_the_spacing_filter_brakes_a_vehicle_closing_on_its_bound():
    # i 0.5 m above the lower spacing bound (and its 0.1 m margin) behind j
    p, q = (0.0, 0.0), (5.6, 0.0)
    window = lambda v_j: acceleration_window(p, (12.0, 0.0), [q], [(v_j, 0.0)], B, LIMITS, 1800.0, (0.0, 0.0),
                                             SafetyConfig(), [2.0, 0.0])[0]
    # closing at 3 m/s: 80 % of the braking stops 2 m/s within the gap, so all of it
    assert window(9.0)[1] == pytest.approx(-5.0)
    # closing at 2 m/s, just what 80 % of the braking stops there: no more speed-up
    assert window(10.0)[1] == pytest.approx(0.0, abs=1e-9)
    # closing at 1 m/s: some speed-up allowed, less than the actuator could give
    assert 0.0 < window(11.0)[1] < 3.0
    # the same closing speed with room to spare asks nothing
    (lo_x, hi_x), _ = acceleration_window(p, (12.0, 0.0), [(12.0, 0.0)], [(10.0, 0.0)], B, LIMITS, 1800.0,
                                          (0.0, 0.0), SafetyConfig(), [2.0, 0.0])
    assert hi_x == pytest.approx(3.0)
    # opening toward the upper bound (20 m), j pulling away at 3 m/s: i must follow
    (lo_x, hi_x), _ = acceleration_window(p, (9.0, 0.0), [(19.5, 0.0)], [(12.0, 0.0)], B, LIMITS, 1800.0,
                                          (0.0, 0.0), SafetyConfig(), [0.0, 0.0])
    assert lo_x > 2.0


def test_the_filter_wins_over_the_formation_and_the_comfort_limit():
    """A vehicle far behind its slot wants to catch up at 3 m/s; 0.3 m above the lower
    spacing bound behind its neighbour, the filter brakes instead."""
    nb = [Neighbour(1, 1.0, (12.0, 0.0))]
    lw = law(nb, max_relative_speed_mps=3.0)
    p, q = (-30.0, 0.0), (-24.6, 0.0)          # 5.4 m behind j, closing at 2.5 m/s
    e = lw.errors(p, (12.0, 0.0), [q], (0.0, 0.0), (12.0, 0.0))
    assert e.v_star[0] > 12.0                    # the formation term says: faster
    fx, _ = lw.command(e, p, (12.0, 0.0), [q], [(9.5, 0.0)], (12.0, 0.0), (0.0, 0.0))
    assert fx == pytest.approx(-9000.0) and lw.filter_engaged == 1     # all the brakes
    # the same law without the plant's limits (no filter) accelerates
    free = law(nb, limits=None, max_relative_speed_mps=3.0)
    e = free.errors(p, (12.0, 0.0), [q], (0.0, 0.0), (12.0, 0.0))
    assert free.command(e, p, (12.0, 0.0), [q], [(9.5, 0.0)], (12.0, 0.0), (0.0, 0.0))[0] > 0


def test_the_approach_floor_fires_as_the_headroom_halves_and_past_the_bound():
    assert not approach_fires(1.0, 1.0)
    assert not approach_fires(0.6, 1.0) and approach_fires(0.49, 1.0)
    assert not approach_fires(0.009, 0.02)        # the floor: no Zeno close to zero
    assert approach_fires(-0.001, 0.01)            # crossing the bound
    assert not approach_fires(-0.03, -0.0) and approach_fires(-0.06, 0.0)


@pytest.fixture
def simbus_pair():
    name = f"cons-{uuid.uuid4().hex[:6]}"
    ecu_bus = can.Bus(interface="simbus", channel=name, bitrate=500_000, node_name="ECU_1")
    peer = can.Bus(interface="simbus", channel=name, bitrate=500_000, node_name="peer")
    yield SimChannel.get(name), ecu_bus, peer
    ecu_bus.shutdown()
    peer.shutdown()
    SimChannel.discard(name)


def test_a_calm_ecu_broadcasts_its_state_every_heartbeat_and_sends_no_command(simbus_pair):
    sim, ecu_bus, peer = simbus_pair
    sc = load_scenario("paper")
    ecu = Ecu.from_scenario(sc, 1, ecu_bus)
    assert ecu.max_silence_s == 0.5 < sc.bus.state_timeout_s
    x, v = 0.0, 12.0
    t = 0.0
    for k in range(2001):                        # 2 s standing still in its slot
        t = k * 0.001
        sim.advance(t)
        ecu.step(t, x + v * t, 0.0, v, 0.0)
    sim.advance(t + 0.01)
    got = [m for m in iter(lambda: peer.recv(0.0), None)]
    states = [m.timestamp for m in got if m.arbitration_id == state_frame_id(1)]
    commands = [m for m in got if m.arbitration_id == actuator_frame_id(1)]
    assert len(commands) == ecu.stats.events
    assert max(np.diff(states)) <= 0.5 + 0.002
    assert ecu.stats.state_broadcasts > ecu.stats.events


def test_the_gateway_takes_a_heartbeat_as_a_live_ecu():
    from fmu_setm.can_bus.bus import make_message
    from fmu_setm.can_bus.codec import FrameCodec
    codec = FrameCodec()
    forces = {}
    gw = Gateway(1, lambda i, fx, fy: forces.__setitem__(i, fx), codec=codec, command_timeout_s=1.0)
    gw.on_frame(make_message(actuator_frame_id(1), codec.encode_actuator(1, 500.0, 0.0, 0), 0.0), 0.0)
    for k, t in enumerate((0.5, 1.0, 1.5, 2.0)):
        gw.on_frame(make_message(state_frame_id(1), codec.encode_state(1, 0.0, 0.0, 12.0, 0.0, k), t), t)
        gw.check_timeouts(t + 0.1)
    assert not gw.safe[0] and forces[0] == pytest.approx(500.0, abs=1)
    gw.check_timeouts(3.2)                       # silent since 2.0 s
    assert gw.safe[0] and forces[0] == 0.0
