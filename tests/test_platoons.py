"""Platoons up to 64 vehicles: the [formation] topologies, several pinned vehicles, the
compact [layout], the DBC for 64 vehicles, the 64-vehicle export, platoon16 settling
within 3 s and platoon64 within 20 s."""

import dataclasses
import subprocess
import sys

import pytest
from conftest import PLATOON64_GROUP

from fmu_setm.can_bus import FrameCodec, actuator_frame_id, build_database, state_frame_id
from fmu_setm.can_bus.dbc import DBC_VEHICLES, MAX_VEHICLES_LIMIT, position_frame_id, velocity_frame_id
from fmu_setm.errors import InputError
from fmu_setm.scenario import builtin_path, load_scenario, neighbour_slots, neighbours_of, parse_scenario
from fmu_setm.scenario.model import MAX_VEHICLES, lanes_of, topology_edges

from cli_text import messages

PLATOON64 = builtin_path("platoon64").read_text()
# everything of platoon64 but its [formation] and [layout]: the tests give their own
HEAD = PLATOON64[:PLATOON64.index("[formation]")] + PLATOON64[PLATOON64.index("[constraints]"):PLATOON64.index("[layout]")]


def scenario(formation: str = 'topology = "ring"', layout: str = "lanes = 2\nper_lane = 3\n", vehicles: str = ""):
    text = HEAD + "[formation]\n" + formation + "\n"
    if layout is not None:
        text += "[layout]\n" + layout + "\n"
    return parse_scenario(text + vehicles, "test.toml")


def bad(key: str, rule: str, **kw):
    with pytest.raises(InputError) as exc:
        scenario(**kw)
    assert key == exc.value.key, str(exc.value)
    assert rule in exc.value.rule, str(exc.value)
    assert "\n" not in str(exc.value)
    return exc.value


def listens(sc):
    """1-based: who each vehicle listens to."""
    return {i + 1: [j + 1 for j in neighbours_of(sc, i)] for i in range(len(sc.vehicles))}


# --- the layout -------------------------------------------------------------------------

def test_layout_numbers_lanes_back_and_forth_front_first():
    sc = scenario()
    offsets = [tuple(v.offset_m) for v in sc.vehicles]
    # lane 1 front to back, lane 2 back to front, like the paper's square
    assert offsets == [(24.0, 0.0), (12.0, 0.0), (0.0, 0.0), (0.0, 12.0), (12.0, 12.0), (24.0, 12.0)]
    assert [v.name for v in sc.vehicles] == [f"AV{k}" for k in range(1, 7)]
    assert lanes_of(offsets) == [[1, 2, 3], [6, 5, 4]]


def test_layout_draws_from_the_seed_within_its_spreads_and_vehicle_1_starts_in_its_slot():
    layout = ("lanes = 2\nper_lane = 16\nmass_kg = 1775.0\nmass_spread_kg = 75.0\n"
              "deviation_m = [2.0, 0.8]\nspeed_deviation_mps = 0.5\n")
    a, b = scenario(layout=layout), scenario(layout=layout)
    assert a.vehicles == b.vehicles                       # the same seed, the same platoon
    first = a.vehicles[0]
    assert first.initial_deviation_m == [0.0, 0.0] and first.initial_speed_deviation_mps == [0.0, 0.0]
    for v in a.vehicles:
        assert 1700.0 <= v.mass_kg <= 1850.0
        assert abs(v.initial_deviation_m[0]) <= 2.0 and abs(v.initial_deviation_m[1]) <= 0.8
        assert abs(v.initial_speed_deviation_mps[0]) <= 0.5 and v.initial_speed_deviation_mps[1] == 0.0
    assert len({v.mass_kg for v in a.vehicles}) > 16     # drawn, not all alike
    other = parse_scenario(HEAD.replace("seed = 1 ", "seed = 2 ") + '[formation]\ntopology = "ring"\n[layout]\n' + layout)
    assert [v.initial_deviation_m for v in other.vehicles] != [v.initial_deviation_m for v in a.vehicles]


def test_layout_without_spreads_puts_every_vehicle_in_its_slot():
    sc = scenario('topology = "predecessor-follower"', layout="lanes = 1\nper_lane = 4\nspacing_m = 10.0\nmass_kg = 1600.0\n")
    assert [v.offset_m for v in sc.vehicles] == [[30.0, 0.0], [20.0, 0.0], [10.0, 0.0], [0.0, 0.0]]
    assert all(v.mass_kg == 1600.0 and v.initial_deviation_m == [0.0, 0.0] for v in sc.vehicles)


def test_validating_again_changes_nothing():
    sc = load_scenario("platoon64")
    before = dataclasses.replace(sc, vehicles=list(sc.vehicles), formation=dataclasses.replace(sc.formation))
    sc.validate()
    assert sc == before


LAYOUT_ERRORS = {
    "lanes": ("lanes = 0\nper_lane = 3\n", "layout.lanes", "must be >= 1"),
    "per_lane missing": ("lanes = 2\n", "layout.per_lane", "number of vehicles in each lane"),
    "too many": ("lanes = 3\nper_lane = 22\n", "layout.per_lane", "66 vehicles; at most 64"),
    "spacing": ("per_lane = 3\nspacing_m = 0.0\n", "layout.spacing_m", "must be > 0"),
    "too wide": ("lanes = 4\nper_lane = 3\n", "layout.lane_spacing_m", "lanes span 36 m sideways"),
    "mass": ("per_lane = 3\nmass_kg = -1.0\n", "layout.mass_kg", "must be in 50..100000 kg"),
    "mass spread": ("per_lane = 3\nmass_spread_kg = 2000.0\n", "layout.mass_spread_kg", "below mass_kg"),
    "deviation pair": ("per_lane = 3\ndeviation_m = [1.0]\n", "layout.deviation_m", "exactly two entries"),
    "deviation sign": ("per_lane = 3\ndeviation_m = [-1.0, 0.0]\n", "layout.deviation_m[0]", "must be >= 0"),
    "speed deviation": ("per_lane = 3\nspeed_deviation_mps = -0.1\n", "layout.speed_deviation_mps", "must be >= 0"),
    "unknown key": ("per_lane = 3\nlane_count = 2\n", "layout.lane_count", "unknown key"),
    "wrong type": ('per_lane = "three"\n', "layout.per_lane", "must be an integer"),
}


@pytest.mark.parametrize("case", list(LAYOUT_ERRORS))
def test_bad_layout_names_key_and_rule(case):
    layout, key, rule = LAYOUT_ERRORS[case]
    bad(key, rule, layout=layout)


def test_a_rule_a_drawn_vehicle_breaks_names_the_layout_key():
    err = bad("layout.deviation_m", "initial spacing", layout="lanes = 2\nper_lane = 3\ndeviation_m = [4.0, 0.0]\n"
                                                             "spacing_m = 8.0\n")
    assert "as [layout] drew it" in err.rule


def test_layout_and_vehicles_together_is_an_error_naming_both():
    err = bad("layout", "[[vehicles]]", vehicles='[[vehicles]]\nname = "AV1"\n')
    assert "[layout]" in err.rule


def test_no_layout_and_no_vehicles_says_either_will_do():
    bad("vehicles", "[layout]", layout=None)


def test_bad_layout_on_the_command_line_is_one_line_exit_2(tmp_path):
    f = tmp_path / "big.toml"
    f.write_text(HEAD + '[formation]\ntopology = "ring"\n[layout]\nlanes = 3\nper_lane = 22\n')
    proc = subprocess.run([sys.executable, "-m", "fmu_setm", "scenario", "check", str(f)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = messages(proc.stderr)
    assert len(lines) == 1, proc.stderr
    assert lines[0].endswith("layout.per_lane: lanes x per_lane = 66 vehicles; at most 64 (the DBC defines frames for 64)")


# --- topologies -------------------------------------------------------------------------

def test_edges_default_to_the_papers_ring_of_four():
    sc = scenario("", layout="per_lane = 2\nlanes = 2\n")
    assert sc.formation.edges == [[1, 2], [2, 3], [3, 4], [4, 1]] and sc.formation.directed is False


def test_ring_on_a_2x3_layout_runs_down_one_lane_and_up_the_other():
    sc = scenario('topology = "ring"')
    assert sc.formation.edges == [[1, 2], [2, 3], [3, 4], [4, 5], [5, 6], [6, 1]]
    assert sc.formation.directed is False
    assert listens(sc)[1] == [2, 6] and listens(sc)[4] == [3, 5]


def test_predecessor_follower_on_a_2x3_layout():
    sc = scenario('topology = "predecessor-follower"\npinned = "lane-leaders"')
    # [follower, predecessor]: lane 1 is 1 <- 2 <- 3, lane 2 is 6 <- 5 <- 4
    assert sc.formation.edges == [[2, 1], [3, 2], [5, 6], [4, 5]]
    assert sc.formation.directed is True
    assert listens(sc) == {1: [], 2: [1], 3: [2], 4: [5], 5: [6], 6: []}
    assert sc.formation.pinned == [1, 6]
    assert [neighbour_slots(sc, i) for i in range(6)] == [[], [0], [1], [4], [5], []]


def test_predecessor_follower_with_the_lanes_coupled():
    leaders = scenario('topology = "predecessor-follower"\nlane_coupling = "leaders"')
    assert leaders.formation.edges == [[2, 1], [3, 2], [5, 6], [4, 5], [1, 6], [6, 1]]
    assert listens(leaders)[1] == [6] and listens(leaders)[6] == [1]
    beside = scenario('topology = "predecessor-follower"\nlane_coupling = "beside"')
    assert listens(beside) == {1: [6], 2: [1, 5], 3: [2, 4], 4: [5, 3], 5: [6, 2], 6: [1]}


def test_bidirectional_with_vehicles_beside_is_platoon16s_graph():
    sc = scenario('topology = "bidirectional"\nlane_coupling = "beside"')
    assert sc.formation.edges == [[1, 2], [2, 3], [6, 5], [5, 4], [1, 6], [2, 5], [3, 4]]
    assert listens(sc)[2] == [1, 3, 5]


def test_platoon16_is_two_laddered_lanes_with_every_vehicle_pinned_on_the_default_trigger():
    from fmu_setm.scenario.model import TriggerSection
    sc = load_scenario("platoon16")
    assert len(sc.vehicles) == 16 and sorted({v.offset_m[1] for v in sc.vehicles}) == [0.0, 12.0]
    f = sc.formation
    assert (f.topology, f.lane_coupling, f.directed) == ("bidirectional", "beside", False)
    assert f.pinned == list(range(1, 17))
    # each lane of eight a chain, each vehicle linked to the one beside it
    offsets = [tuple(v.offset_m) for v in sc.vehicles]
    pairs = {tuple(sorted(e)) for e in f.edges}
    lanes = lanes_of(offsets)
    assert [len(lane) for lane in lanes] == [8, 8]
    chains = {tuple(sorted(p)) for lane in lanes for p in zip(lane, lane[1:])}
    beside = {tuple(sorted(p)) for p in zip(*lanes)}
    assert pairs == chains | beside
    # no [trigger]: the package's default rule and keys
    assert sc.trigger == TriggerSection()


def test_lanes_follow_the_offsets_of_explicit_vehicles():
    # three vehicles in a row given out of order, one beside: the front one is AV2
    offsets = [(12.0, 0.0), (24.0, 0.0), (0.0, 0.0), (24.0, 12.0)]
    assert lanes_of(offsets) == [[2, 1, 3], [4]]
    assert topology_edges("predecessor-follower", offsets, "leaders") == ([[1, 2], [3, 1], [2, 4], [4, 2]], True)


def test_several_pinned_vehicles():
    assert scenario('topology = "predecessor-follower"\npinned = "all"').formation.pinned == [1, 2, 3, 4, 5, 6]
    assert scenario('topology = "ring"\npinned = [1, 4]').formation.pinned == [1, 4]
    # two lanes that do not talk to each other, each with a pinned vehicle
    sc = scenario('edges = [[1, 2], [2, 3], [4, 5], [5, 6]]\npinned = [1, 6]')
    assert sc.formation.pinned == [1, 6]


def test_pinned_vehicles_see_the_reference_in_their_law():
    from fmu_setm.scenario import build_law
    sc = scenario('topology = "predecessor-follower"\npinned = "lane-leaders"\npinning_weight = 2.0')
    assert [build_law(sc, i).pinning for i in range(6)] == [2.0, 0.0, 0.0, 0.0, 0.0, 2.0]


FORMATION_ERRORS = {
    "unknown topology": ('topology = "star"', "formation.topology", "unknown topology 'star'"),
    "edges with a topology": ('topology = "ring"\nedges = [[1, 2]]', "formation.edges", 'only with topology = "edges"'),
    "directed with a topology": ('topology = "predecessor-follower"\ndirected = false', "formation.directed",
                                 "is directed"),
    "coupling with a ring": ('topology = "ring"\nlane_coupling = "beside"', "formation.lane_coupling",
                             "couples lanes"),
    "unknown coupling": ('topology = "bidirectional"\nlane_coupling = "all"', "formation.lane_coupling",
                         "unknown coupling"),
    "uncoupled lanes, one pinned": ('topology = "predecessor-follower"', "formation.pinned",
                                    "vehicles 4, 5, 6 hear no pinned vehicle"),
    "directed chain pinned at its tail": ('edges = [[2, 1], [3, 2], [4, 3], [5, 4], [6, 5]]\ndirected = true\n'
                                          'pinned = [6]', "formation.pinned", "vehicles 1, 2, 3, 4, 5 hear no"),
    "disconnected": ('edges = [[1, 2], [2, 3], [4, 5], [5, 6]]', "formation.edges", "must be connected"),
    "unknown pinned rule": ('pinned = "leaders"', "formation.pinned", "unknown rule 'leaders'"),
    "pinned type": ("pinned = 1", "formation.pinned", "must be an array or a string"),
    "pinned twice": ("topology = \"ring\"\npinned = [1, 1]", "formation.pinned", "lists a vehicle twice"),
    "directed edge twice": ("edges = [[1, 2], [1, 2], [2, 3], [3, 4], [4, 5], [5, 6]]\ndirected = true\n"
                            "pinned = \"all\"", "formation.edges", "lists an edge twice"),
    "directed type": ('directed = "yes"', "formation.directed", "must be true or false"),
    # lane-major numbering would make AV3-AV4 of a ring 27 m long: the check says so
    "ring across lanes": ('topology = "ring"', "formation.edges", "desired spacing"),
}


@pytest.mark.parametrize("case", list(FORMATION_ERRORS))
def test_bad_formation_names_key_and_rule(case):
    formation, key, rule = FORMATION_ERRORS[case]
    layout = "lanes = 2\nper_lane = 3\n"
    vehicles = ""
    if case == "ring across lanes":
        layout = None
        vehicles = "".join(f"[[vehicles]]\noffset_m = [{x}, {y}]\n" for x, y in
                           ((24, 0), (12, 0), (0, 0), (24, 12), (12, 12), (0, 12)))
    bad(key, rule, formation=formation, layout=layout, vehicles=vehicles)


def test_both_directions_of_an_edge_are_two_directed_edges_and_one_undirected_twice():
    sc = scenario('edges = [[1, 2], [2, 1], [2, 3], [3, 4], [4, 5], [5, 6]]\ndirected = true\npinned = "all"')
    assert listens(sc)[1] == [2] and listens(sc)[2] == [1, 3] and listens(sc)[3] == [4]
    bad("formation.edges", "lists an edge twice",
        formation='edges = [[1, 2], [2, 1], [2, 3], [3, 4], [4, 5], [5, 6]]')


# --- 64 vehicles: scenarios, DBC ---------------------------------------------------------

def test_the_cap_is_what_the_dbc_defines():
    assert MAX_VEHICLES == DBC_VEHICLES == 64
    db = build_database(MAX_VEHICLES_LIMIT)
    ids = [m.frame_id for m in db.messages]
    assert len(ids) == len(set(ids)) == 5 * MAX_VEHICLES_LIMIT + 2   # disjoint up to n = 127


def test_platoon32_and_platoon64_load_and_are_listed():
    for name, n in (("platoon32", 32), ("platoon64", 64)):
        sc = load_scenario(name)
        assert len(sc.vehicles) == n and sc.name == name
        assert sc.formation.topology == "predecessor-follower" and sc.formation.pinned == list(range(1, n + 1))
        assert max(len(neighbours_of(sc, i)) for i in range(n)) == 1
        lateral = sorted({v.offset_m[1] for v in sc.vehicles})
        assert lateral == [0.0, 12.0]
    proc = subprocess.run([sys.executable, "-m", "fmu_setm", "scenario", "list"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    names = [line.split(":")[0] for line in proc.stdout.splitlines()]
    assert {"platoon32", "platoon64"} <= set(names)


def test_a_65th_vehicle_is_refused():
    vehicles = "".join(f"[[vehicles]]\noffset_m = [{12.0 * k}, 0.0]\n" for k in range(65))
    bad("vehicles", "at most 64 vehicles", formation='topology = "predecessor-follower"', layout=None,
        vehicles=vehicles)


def test_vehicle_64s_frames_encode_and_decode():
    codec = FrameCodec()
    n = 64
    assert (actuator_frame_id(n), state_frame_id(n), position_frame_id(n), velocity_frame_id(n)) == \
        (0x0C0, 0x140, 0x1C0, 0x240)
    d = codec.decode(actuator_frame_id(n), codec.encode_actuator(n, 1234.0, -56.0, 5))
    assert (d.kind, d.vehicle, d.counter, d.crc_ok) == ("actuator", 64, 5, True)
    assert d.values == {"force_x_n": 1234.0, "force_y_n": -56.0}
    d = codec.decode(state_frame_id(n), codec.encode_state(n, 401.234, 12.0, 11.5, -0.2, 9))
    assert (d.kind, d.vehicle, d.counter, d.crc_ok) == ("state", 64, 9, True)
    assert d.values["x_wrapped_m"] == pytest.approx(401.234, abs=0.001)
    assert d.values["y_m"] == pytest.approx(12.0, abs=0.005)
    assert d.values["vx_mps"] == pytest.approx(11.5, abs=0.01)
    d = codec.decode(position_frame_id(n), codec.encode_position(n, 401.2345, 12.0001, 3))
    assert (d.kind, d.vehicle, d.crc_ok) == ("position", 64, True)
    d = codec.decode(velocity_frame_id(n), codec.encode_velocity(n, 11.5, -0.2, 3))
    assert (d.kind, d.vehicle, d.crc_ok) == ("velocity", 64, True)
    with pytest.raises(ValueError, match="vehicle 65"):
        codec.encode_state(65, 0.0, 0.0, 12.0, 0.0, 0)


def test_the_dbc_lists_every_ecu_of_64_as_a_receiver_of_each_state():
    db = build_database()
    assert {f"ECU_{k}" for k in range(1, 65)} <= {node.name for node in db.nodes}
    state = db.get_message_by_frame_id(state_frame_id(64))
    assert set(state.signals[0].receivers) == {f"ECU_{k}" for k in range(1, 64)}


# --- the export and the run --------------------------------------------------------------

def test_a_64_vehicle_export_builds_wires_every_vehicle_and_runs_like_the_in_process_run(tmp_path):
    """The export validates its FMUs itself (fmpy validate); 0.1 s of the exported system
    under this package's master carries the in-process run's frames bit for bit."""
    import can
    import numpy as np

    from fmu_setm.fmi.export import export
    from fmu_setm.fmi.fmi2.master import simulate_system
    from fmu_setm.fmi.ssp import read_ssp
    from fmu_setm.sim.run import run_scenario

    e = export("platoon64", tmp_path / "export", cross_check=False)
    system = read_ssp(e.ssp)
    names = [c.name for c in system.components]
    assert names[:2] == ["ECU_01", "ECU_02"] and {"ECU_64", "AV01", "AV64", "CAN"} <= set(names)
    assert len(names) == 2 * 64 + 1
    sc = load_scenario("platoon64")
    # each ECU's one slot carries its predecessor's state; a lane leader listens to nobody
    into = {(k.end_element, k.end_connector): (k.start_element, k.start_connector) for k in system.connections}
    assert into[("ECU_02", "rx1_count")] == ("CAN", "VehicleState_1_count")
    assert ("ECU_01", "rx1_count") not in into and ("ECU_64", "rx1_count") not in into
    assert neighbour_slots(sc, 33) == [34]           # AV34 follows AV35 in lane 2
    assert into[("ECU_34", "rx1_count")] == ("CAN", "VehicleState_35_count")

    gs = simulate_system(e.ssp, stop_time_s=0.1, parameters={"CAN.log_path": str(tmp_path / "gs.log")},
                         record=["AV64.x_m", "ECU_64.updates"])
    ip = run_scenario(dataclasses.replace(sc, duration_s=0.1), tmp_path / "inproc")
    frames = [(round(m.timestamp, 9), m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(tmp_path / "gs.log"))]
    assert frames == [(round(m.timestamp, 9), m.arbitration_id, bytes(m.data))
                      for m in can.LogReader(str(tmp_path / "inproc" / "bus.log"))]
    # vehicle 64's commands are on the bus (its state, the lowest priority, waits out the
    # start-up burst: 64 vehicles fire at once)
    assert {fid for _, fid, _ in frames} >= {actuator_frame_id(64), state_frame_id(1)}
    assert np.array_equal(gs["AV64.x_m"], ip.plant[:, 63, 0])


@pytest.mark.slow
def test_platoon16_settles_within_3_s_without_a_violation(tmp_path, fmu_dir):
    """platoon16 whole (40 s, the deceleration too): with every vehicle pinned the
    formation no longer waits for the ladder's slowest mode."""
    from fmu_setm.results.summary import summarize
    from fmu_setm.sim.run import run_scenario
    sc = load_scenario("platoon16")
    s = summarize(run_scenario(sc, tmp_path, fmu_dir=fmu_dir))
    f = s["formation"]
    assert f["settling_time_s"] is not None and f["settling_time_s"] < 3.0
    assert f["max_error_after_settling_m"] < f["threshold_m"]
    assert f["final_error_m"] < f["threshold_m"]
    assert s["constraints"]["violations"] == 0
    assert all(v["control_updates"] > 0 for v in s["vehicles"])


@pytest.mark.slow
@pytest.mark.xdist_group(name=PLATOON64_GROUP)
def test_platoon64_settles_within_20_s(platoon64_stress):
    """platoon64 run for 25 s (the run the stress suite's platoon64 verdict checks too)."""
    import json
    out, res = platoon64_stress
    (row,) = res["rows"]
    assert row["duration_s"] == 25.0
    s = json.loads((out / row["summary"]).read_text())
    assert s["scenario"] == "platoon64" and s["duration_s"] == 25.0 and len(s["vehicles"]) == 64
    assert s["formation"]["settling_time_s"] is not None
    assert s["formation"]["settling_time_s"] < 20.0
    assert s["formation"]["max_error_after_settling_m"] < s["formation"]["threshold_m"]
    assert s["constraints"]["violations"] == 0
