"""`fmu-setm export`: compliant FMUs, a system structure that wires them the way the
in-process master does, and cross-check reference results for each FMU."""

import zipfile
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.ssp.ssd import read_ssd
from fmpy.util import read_csv
from fmpy.validation import validate_fmu

from fmu_setm.scenario import load_scenario, neighbours_of
from fmu_setm.fmi.fmi2.master import simulate_system
from fmu_setm.fmi.export import BUS_FMU, CROSS_CHECK_S, ECU_FMU, PLANT_FMU
from fmu_setm.fmi.ssp import OSP_NS, read_ssp

FMUS = (PLANT_FMU, ECU_FMU, BUS_FMU)


def model(exported, name):
    return read_model_description(str(exported.fmus[name]))


def test_every_fmu_validates_with_no_problems(exported):
    for name in FMUS:
        assert validate_fmu(str(exported.fmus[name])) == [], name


def test_model_identifiers_and_script_modules_are_unique(exported):
    identifiers = [model(exported, n).coSimulation.modelIdentifier for n in FMUS]
    assert len(set(identifiers)) == 3
    # every FMU's script runs in the one interpreter, and the plant's imports its
    # physics and slave base from its resources by name: the scripts' names differ
    modules = []
    for name in FMUS:
        with zipfile.ZipFile(exported.fmus[name]) as z:
            info = dict(line.split("=", 1) for line in z.read("resources/fmu_setm_model.txt").decode().splitlines())
            modules.append(info["module"])
            scripts = [n for n in z.namelist() if n.startswith("resources/") and n.endswith(".py")]
            assert f"resources/{modules[-1]}.py" in scripts
    assert len(set(modules)) == 3, modules


def test_every_fmu_declares_the_scenarios_default_experiment(exported):
    sc = load_scenario("paper")
    for name in FMUS:
        exp = model(exported, name).defaultExperiment
        assert exp is not None, name
        assert (float(exp.startTime), float(exp.stopTime), float(exp.stepSize)) == (0.0, sc.duration_s, sc.step_s)


def test_ssd_is_read_by_fmpy_and_every_connection_joins_an_output_to_an_input_of_its_type(exported):
    ssd = read_ssd(str(exported.ssp))   # fmpy checks the SSD against the SSP 1.0 schema
    assert len(ssd.system.elements) == 9
    system = read_ssp(exported.ssp)
    mds = {c.name: model(exported, c.fmu) for c in system.components}
    variables = {name: {v.name: v for v in md.modelVariables} for name, md in mds.items()}
    for k in system.connections:
        src = variables[k.start_element][k.start_connector]
        dst = variables[k.end_element][k.end_connector]
        assert (src.causality, dst.causality) == ("output", "input"), k
        assert src.type == dst.type, k
    # every input of every component is driven, except the neighbour slots a vehicle
    # with fewer neighbours does not use (none in the paper's ring)
    driven = {(k.end_element, k.end_connector) for k in system.connections}
    for name, md in mds.items():
        for v in md.modelVariables:
            if v.causality == "input":
                assert (name, v.name) in driven, (name, v.name)
    # and no input is driven twice
    assert len(driven) == len(system.connections)


def test_neighbour_slots_carry_the_neighbours_state_frames(exported):
    sc = load_scenario("paper")
    system = read_ssp(exported.ssp)
    for i in range(4):
        slots = {k.end_connector: k.start_connector for k in system.connections
                 if k.end_element == f"ECU_{i + 1}" and k.end_connector.startswith("rx")}
        expected = sorted(j + 1 for j in neighbours_of(sc, i))
        assert [slots[f"rx{s}_count"] for s in (1, 2)] == [f"VehicleState_{j}_count" for j in expected]


def test_parameters_set_each_instance(exported):
    system = read_ssp(exported.ssp)
    vehicles = [dict((n, v) for n, _, v in system.component(f"ECU_{i}").parameters)["vehicle"] for i in (1, 2, 3, 4)]
    assert vehicles == [1, 2, 3, 4]
    seeds = {dict((n, v) for n, _, v in system.component(f"AV{i}").parameters)["disturbance_seed"] for i in (1, 2, 3, 4)}
    assert len(seeds) == 4


def test_osp_structure_is_the_same_system(exported):
    root = ET.parse(exported.osp).getroot()
    ns = {"o": OSP_NS}
    system = read_ssp(exported.ssp)
    sims = {s.get("name"): s.get("source") for s in root.findall("o:Simulators/o:Simulator", ns)}
    assert sims == {c.name: c.fmu for c in system.components}
    for source in sims.values():
        assert (exported.osp.parent / source).is_file()
    conns = {tuple((v.get("simulator"), v.get("name")) for v in vc.findall("o:Variable", ns))
             for vc in root.findall("o:Connections/o:VariableConnection", ns)}
    assert conns == {((k.start_element, k.start_connector), (k.end_element, k.end_connector))
                     for k in system.connections}
    assert float(root.find("o:BaseStepSize", ns).text) == 0.001


@pytest.mark.parametrize("name, component", [("FmuSetmEcu", "ECU_1"), ("FmuSetmCanBus", "CAN")])
def test_cross_check_reference_is_what_the_fmu_computes_inside_the_system(exported, tmp_path, name, component):
    """fmpy runs the FMU alone on <model>_in.csv and reproduces <model>_ref.csv; and
    _ref.csv is what the same FMU put out inside the whole system run by this package's
    master, so the file pins the FMU's behaviour in the system."""
    paths = exported.cross_check[name]
    opt = dict(line.split(", ") for line in paths["opt"].read_text().splitlines())
    assert float(opt["StopTime"]) == CROSS_CHECK_S and float(opt["StepSize"]) == 0.001
    inputs = read_csv(str(paths["in"]))
    ref = read_csv(str(paths["ref"]))
    md = model(exported, f"{name}.fmu")
    inputs_declared = {v.name for v in md.modelVariables if v.causality == "input"}
    assert set(inputs.dtype.names[1:]) == inputs_declared
    start = {"vehicle": 1} if component == "ECU_1" else {"log_path": ""}
    res = simulate_fmu(str(exported.fmus[f"{name}.fmu"]), start_time=0.0, stop_time=CROSS_CHECK_S,
                       step_size=0.001, output_interval=0.001, input=inputs,
                       output=list(ref.dtype.names[1:]), start_values=start)
    for col in ref.dtype.names[1:]:
        assert np.array_equal(res[col], ref[col]), col
    sysres = simulate_system(exported.ssp, stop_time_s=CROSS_CHECK_S,
                             parameters={"CAN.log_path": str(tmp_path / "bus.log")})
    for col in ref.dtype.names[1:]:
        assert np.allclose(ref[col], sysres[f"{component}.{col}"], rtol=0, atol=1e-9), col
    # the reference is not trivial: the ECU fired and the bus carried frames
    # (the default rule: ECU_1 fires 24 times, the bus carries 101 frames)
    if component == "ECU_1":
        assert ref["updates"][-1] > 10
    else:
        assert ref["frames_delivered"][-1] > 50


def test_plant_cross_check_of_the_export_is_reproduced_by_fmpy(exported):
    paths = exported.cross_check["FmuSetmVehiclePlant"]
    inputs = read_csv(str(paths["in"]))
    ref = read_csv(str(paths["ref"]))
    res = simulate_fmu(str(exported.fmus[PLANT_FMU]), start_time=0.0, stop_time=10.0, step_size=0.001,
                       output_interval=0.01, input=inputs, output=list(ref.dtype.names[1:]))
    for col in ref.dtype.names[1:]:
        assert np.allclose(res[col], ref[col], rtol=0, atol=1e-9), col
