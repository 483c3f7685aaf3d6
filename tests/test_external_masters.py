"""The exported paper scenario, its first 5 s (settled by 3 s), under three FMI masters, against the in-process
master (fmu_setm.master) that never leaves this package.

- this package's master, Gauss-Seidel (ECUs, plants, bus in the SSD's order): the same
  step as the in-process master, so the same frames, bit for bit, and the same
  trajectories;
- OSP libcosim (libcosimpy, OspSystemStructure.xml and the .ssp) and this package's
  master in Jacobi order: every FMU takes its inputs from the outputs at the start of
  the step, so a frame reaches the bus one step after the ECU sent it and a neighbour
  or the plant one step after the bus delivered it. libcosim and our Jacobi order agree
  bit for bit on the bus log;
- fmpy's SSP master (fmpy.ssp.simulate_ssp): Jacobi too, but every connection starts at
  0.0 rather than at the values after initialisation, so at t = 0 the ECUs see
  sensors_valid false and wait one step.

The extra step per hop moves every event a little: positions stay within POSITION_TOL_M
of the in-process run over the 5 s, the frame counts within FRAME_TOL.
"""

import dataclasses
import os

import can
import numpy as np
import pytest

from fmu_setm.scenario import load_scenario
from fmu_setm.fmi.fmi2.master import simulate_system
from fmu_setm.sim.run import run_scenario
from fmu_setm.results.summary import summarize

# the module fixture `runs` takes over 30 s (six 5 s runs under four masters; 10 s runs
# took 74 s of the suite's time and check nothing more: the formation settles by 3 s)
pytestmark = pytest.mark.slow

STOP_S = 5.0
N = int(round(STOP_S / 0.001))
POSITION_TOL_M = 0.25
# measured on the paper run: over 10 s Jacobi and libcosim 1101 frames, in-process 1146
# (3.9 %); over 5 s 817 and 831 (1.7 %, the worst x 0.06 m); with the continuous adaptation and the heartbeat the run has fewer events than
# it had (1588), so the same one-step shifts are a larger share of them; under the default
# rule (dynamic, states on drift) 5 s carry 185 frames in process and 174 under fmpy (5.9 %)
FRAME_TOL = 0.1


def log_frames(path):
    return [(round(m.timestamp, 9), m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(path))]


def run_libcosim(config_path, names):
    """x_m, y_m of the plants at t_1 .. t_N through libcosim's time-series observer."""
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    log_output_level(CosimLogLevel.ERROR)
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimObserver import CosimObserver

    if str(config_path).endswith(".ssp"):
        ex = CosimExecution.from_ssp_file(str(config_path))
    else:
        ex = CosimExecution.from_osp_config_file(str(config_path))
    series = CosimObserver.create_time_series()
    ex.add_observer(series)
    last = CosimObserver.create_last_value()
    ex.add_observer(last)
    index = {n: ex.slave_index_from_instance_name(n) for n in names + ["CAN"]}
    refs = {n: {v.name.decode(): v.reference for v in ex.slave_variables(i)} for n, i in index.items()}
    for n in names:
        for var in ("x_m", "y_m"):
            series.start_time_series(index[n], refs[n][var], CosimVariableType.REAL)
    assert ex.step(N)
    out = {}
    for n in names:
        for var in ("x_m", "y_m"):
            _, steps, values = series.time_series_real_samples(index[n], refs[n][var], from_step=1, sample_count=N)
            assert list(steps[:2]) == [1, 2]
            out[f"{n}.{var}"] = np.array(values)
    out["CAN.frames_delivered"] = last.last_integer_values(index["CAN"], [refs["CAN"]["frames_delivered"]])[0]
    return out


@pytest.fixture(scope="module")
def runs(exported, tmp_path_factory):
    root = tmp_path_factory.mktemp("masters")
    sc = dataclasses.replace(load_scenario("paper"), duration_s=STOP_S)
    inproc = run_scenario(sc, root / "inproc")
    gs = simulate_system(exported.ssp, stop_time_s=STOP_S, parameters={"CAN.log_path": str(root / "gs.log")})
    jac = simulate_system(exported.ssp, stop_time_s=STOP_S, order="jacobi",
                          parameters={"CAN.log_path": str(root / "jacobi.log")})
    from fmpy.ssp.simulation import simulate_ssp

    from fmu_setm.fmi.ssp import fmpy_parameter_set
    cwd = os.getcwd()
    plants = [f"AV{i}" for i in range(1, 5)]
    env = os.environ.get("FMU_SETM_BUS_LOG")
    try:
        # none of them sets log_path: the bus FMU's log is the one the environment names
        # (it writes none otherwise); each in a working directory that must stay empty
        for name in ("fmpy", "osp", "sspcosim"):
            (root / name).mkdir()
            (root / f"{name}-cwd").mkdir()
        os.environ["FMU_SETM_BUS_LOG"] = str(root / "fmpy" / "bus.log")
        os.chdir(root / "fmpy-cwd")
        fmpy_res = simulate_ssp(str(exported.ssp), stop_time=STOP_S, step_size=0.001,
                                parameter_set=fmpy_parameter_set(exported.ssp))
        os.environ["FMU_SETM_BUS_LOG"] = str(root / "osp" / "bus.log")
        os.chdir(root / "osp-cwd")
        osp = run_libcosim(exported.osp, plants)
        os.environ["FMU_SETM_BUS_LOG"] = str(root / "sspcosim" / "bus.log")
        os.chdir(root / "sspcosim-cwd")
        ssp_lc = run_libcosim(exported.ssp, plants)
    finally:
        os.chdir(cwd)
        if env is None:
            os.environ.pop("FMU_SETM_BUS_LOG", None)
        else:
            os.environ["FMU_SETM_BUS_LOG"] = env
    assert not any(any((root / f"{name}-cwd").iterdir()) for name in ("fmpy", "osp", "sspcosim"))
    return {"sc": sc, "inproc": inproc, "gs": gs, "jacobi": jac, "fmpy": fmpy_res, "osp": osp, "ssp_lc": ssp_lc,
            "logs": {k: root / p for k, p in (("inproc", "inproc/bus.log"), ("gs", "gs.log"), ("jacobi", "jacobi.log"),
                                              ("fmpy", "fmpy/bus.log"), ("osp", "osp/bus.log"),
                                              ("ssp_lc", "sspcosim/bus.log"))}}


def test_gauss_seidel_reproduces_the_in_process_master_exactly(runs):
    ip, gs = runs["inproc"], runs["gs"]
    for i in range(4):
        for col, var in ((0, "x_m"), (1, "y_m"), (2, "vx_mps"), (3, "vy_mps")):
            assert np.array_equal(gs[f"AV{i + 1}.{var}"], ip.plant[:, i, col]), (i, var)
    frames = log_frames(runs["logs"]["gs"])
    assert frames == log_frames(runs["logs"]["inproc"])
    assert len(frames) == ip.bus_frames == int(gs["CAN.frames_delivered"][-1])
    # the ECUs' event counts: the in-process master also evaluates at the stop time itself,
    # the FMU masters stop at the last step's start
    events_before_end = ip.fired[:-1].sum(axis=0)
    assert [int(gs[f"ECU_{i}.updates"][-1]) for i in range(1, 5)] == list(events_before_end)


def test_libcosim_and_jacobi_order_agree_bit_for_bit_on_the_bus(runs):
    jac = log_frames(runs["logs"]["jacobi"])
    assert log_frames(runs["logs"]["osp"]) == jac
    assert log_frames(runs["logs"]["ssp_lc"]) == jac
    assert runs["osp"]["CAN.frames_delivered"] == len(jac)
    for key in runs["osp"]:
        if key.startswith("AV"):
            # libcosim counts time in integer nanoseconds: t differs in the last bits
            assert np.allclose(runs["osp"][key], runs["jacobi"][key][1:], rtol=0, atol=1e-9), key
            assert np.array_equal(runs["osp"][key], runs["ssp_lc"][key]), key


@pytest.mark.parametrize("master", ["jacobi", "osp", "fmpy"])
def test_jacobi_masters_stay_close_to_the_in_process_run(runs, master):
    ip, res = runs["inproc"], runs[master]
    offset = 0 if master == "jacobi" else 1   # external masters record after each step
    worst = 0.0
    for i in range(4):
        for col, var in ((0, "x_m"), (1, "y_m")):
            ours = ip.plant[offset:N + offset, i, col] if offset else ip.plant[:, i, col]
            theirs = np.asarray(res[f"AV{i + 1}.{var}"], dtype=float)[:len(ours)]
            worst = max(worst, float(np.abs(theirs - ours[:len(theirs)]).max()))
    assert worst < POSITION_TOL_M
    assert worst > 0.0   # the extra step per hop is real; an exact match would mean it is not modelled
    frames = len(log_frames(runs["logs"][master]))
    assert abs(frames - ip.bus_frames) <= FRAME_TOL * ip.bus_frames, (frames, ip.bus_frames)


def test_every_master_holds_the_formation(runs):
    """The formation settles within the paper's transient under every master: the
    in-process one (metrics), and the final formation error of each FMU run."""
    ip = runs["inproc"]
    s = summarize(ip)
    assert s["constraints"]["violations"] == 0
    assert s["formation"]["settling_time_s"] < 3.0
    sc = runs["sc"]
    offsets = np.array([v.offset_m for v in sc.vehicles])
    for master in ("gs", "jacobi", "fmpy", "osp"):
        res = runs[master]
        pos = np.array([[float(np.asarray(res[f"AV{i}.x_m"])[-1]), float(np.asarray(res[f"AV{i}.y_m"])[-1])]
                        for i in range(1, 5)])
        rel = (pos - offsets) - (pos - offsets).mean(axis=0)
        assert np.abs(rel).max() < 0.5, (master, rel)


def test_sixteen_vehicles_under_overload_match_the_in_process_run(tmp_path):
    """platoon16 starts with a burst that overloads the bus (peak 10 ms load > 100 %):
    queues empty back to back, so several frames of one id arrive within one step and
    the ECU FMU's one-frame mailbox overwrites all but the last (counted, and the E2E
    counter moves on). The exported system still reproduces the in-process run."""
    from fmu_setm.fmi.export import export
    from fmu_setm.fmi.system import plant_component

    e = export("platoon16", tmp_path / "export", cross_check=False)
    gs = simulate_system(e.ssp, stop_time_s=1.0, parameters={"CAN.log_path": str(tmp_path / "gs.log")})
    sc = dataclasses.replace(load_scenario("platoon16"), duration_s=1.0)
    ip = run_scenario(sc, tmp_path / "inproc")
    frames = log_frames(tmp_path / "gs.log")
    assert frames == log_frames(tmp_path / "inproc" / "bus.log")
    for i in range(16):
        assert np.array_equal(gs[f"{plant_component(i + 1, 16)}.x_m"], ip.plant[:, i, 0]), i
    # the case the mailbox handles did occur: one state id delivered twice in one step
    state_ids = {0x100 + i for i in range(1, 17)}
    per_step = {}
    for t, fid, _ in frames:
        if fid in state_ids:
            key = (fid, int(np.ceil(t / 0.001 - 1e-9)))
            per_step[key] = per_step.get(key, 0) + 1
    assert max(per_step.values()) >= 2
    # fmpy's SSP master runs it too (it hands a component every parameter whose name
    # starts with the component's: AV1 would also get AV10's)
    from fmpy.ssp.simulation import simulate_ssp

    from fmu_setm.fmi.ssp import fmpy_parameter_set
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        res = simulate_ssp(str(e.ssp), stop_time=0.05, step_size=0.001, parameter_set=fmpy_parameter_set(e.ssp))
    finally:
        os.chdir(cwd)
    x0 = [float(res[f"{plant_component(i, 16)}.x_m"][0]) for i in range(1, 17)]
    assert np.allclose(x0, ip.plant[1, :, 0], atol=1e-9)
