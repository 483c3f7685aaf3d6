"""fmi.fmi3.master.simulate_fmi3_system: the FMI 3.0 system of `export(..., fmi=3)` (ECU_1..4 on
the LS-BUS bus FMU CAN.fmu, the FMI 2.0 plant, the actuator gateway in the master) against
the FMI 2.0 system of the same export run by fmi.fmi2.master (Gauss-Seidel).

Measured (`python3 /tmp/cmp3.py` style runs, bus.log lines compared as text, plants with
numpy): the paper scenario over its whole 50 s, 3968 frames, the two bus.log files the
same lines (id, data, time to the microsecond) and every plant output the same float
(max difference 0.0); also SecOC (16-byte CAN FD frames, the gateway checking the MACs
with the FMUs' keys; 1.5 s, 482 frames) and a dead ECU (fault-ecu-dead, AV3 silent from
0.6 s, its actuator in the gateway's safe state from 1.6 s; 3 s, 734 frames). The ECUs
never return early: each samples at the full return of the DoStep that ends on its
grid point, with the plants' outputs there (the master steps the plants first), and the
master steps it to every frame's delivery time in between, so it takes each frame at
its own delivery time, as the FMI 2.0 ECU sees it. Here: 2 s of the paper and the two
stresses.
"""

import shutil

import numpy as np
import pytest

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None,
                                reason="gcc is needed to compile the FMI 3.0 shim")

pytest.importorskip("fmpy")

from fmu_setm.can_bus.log import DEFAULT_LOG_EPOCH_S, read_log  # noqa: E402
from fmu_setm.can_bus.dbc import actuator_frame_id, state_frame_id  # noqa: E402
from fmu_setm.errors import InputError  # noqa: E402
from fmu_setm.fmi.export import export  # noqa: E402
from fmu_setm.fmi.fmi2.master import simulate_system  # noqa: E402
from fmu_setm.fmi.fmi3.master import simulate_fmi3_system  # noqa: E402
from fmu_setm.scenario import builtin_path, load_scenario  # noqa: E402

from cli_text import messages  # noqa: E402

STOP_S = 2.0
N = 4
PLANTS = [f"AV{i}" for i in range(1, N + 1)]


def _both(out, scenario, stop_s):
    res = export(scenario, out / "exp", fmi=3, cross_check=False)
    log2, log3 = out / "fmi2.log", out / "fmi3.log"
    r2 = simulate_system(res.ssp, stop_time_s=stop_s, parameters={"CAN.log_path": str(log2)})
    r3 = simulate_fmi3_system(out / "exp" / "fmi3", stop_s, log_path=log3)
    f2 = [(m.timestamp - DEFAULT_LOG_EPOCH_S, m.arbitration_id, bytes(m.data)) for m in read_log(log2)]
    return dict(out=out, fmi3=out / "exp" / "fmi3", r2=r2, r3=r3, f2=f2, log2=log2, log3=log3)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    return _both(tmp_path_factory.mktemp("fmi3_master"), "paper", STOP_S)


def _scenario_file(folder, builtin, duration_s, extra="", replace=()):
    text = builtin_path(builtin).read_text()
    old = next(line for line in text.splitlines() if line.startswith("duration_s = "))
    text = text.replace(old, f"duration_s = {duration_s}")
    for a, b in replace:
        assert a in text
        text = text.replace(a, b)
    path = folder / f"{builtin}-short.toml"
    path.write_text(text + extra)
    return path


STRESSES = {
    # SecOC: 16-byte CAN FD frames with BRS, the gateway checks each command's MAC
    "secoc": ("paper", 1.5, '\n[security]\nmode = "secoc"\nderived_keys = true\n', ()),
    # AV3's ECU dies at 0.6 s: its actuator times out (1 s) into the safe stop
    "dead ECU": ("fault-ecu-dead", 3.0, "", (("from_s = 10.0", "from_s = 0.6"),)),
}


@pytest.fixture(scope="module", params=list(STRESSES))
def stressed(request, tmp_path_factory):
    builtin, duration_s, extra, replace = STRESSES[request.param]
    out = tmp_path_factory.mktemp("fmi3_stress")
    return request.param, _both(out, str(_scenario_file(out, builtin, duration_s, extra, replace)), duration_s)


def test_result_has_every_plant_output_and_ecu_counter(runs):
    r2, r3 = runs["r2"], runs["r3"]
    assert np.allclose(r3["t_s"], r2.t_s)
    for p in PLANTS:
        for name in ("x_m", "y_m", "vx_mps", "vy_mps", "sensors_valid"):
            assert r3[f"{p}.{name}"].shape == r2.t_s.shape
    for k in range(1, N + 1):
        assert r3[f"ECU_{k}.frames_sent"][-1] > 0
        assert r3[f"ECU_{k}.frames_received"][-1] > 0


def test_the_log_is_the_frames_in_the_fmi2_bus_log_format(runs):
    f3 = runs["r3"]["frames"]
    logged = [(m.timestamp - DEFAULT_LOG_EPOCH_S, m.arbitration_id, bytes(m.data)) for m in read_log(runs["log3"])]
    assert [f[1:] for f in logged] == [f[1:] for f in f3]
    assert max(abs(a[0] - b[0]) for a, b in zip(logged, f3)) < 1e-6


def _same_system(r):
    """The FMI 3.0 run is the FMI 2.0 run: the bus.log files line for line (every frame,
    in order, at the same microsecond), every plant output the same float."""
    lines2 = r["log2"].read_text().splitlines()
    lines3 = r["log3"].read_text().splitlines()
    assert len(lines3) == len(lines2) > 50
    first = next((k for k, (a, b) in enumerate(zip(lines2, lines3)) if a != b), None)
    assert first is None, (first, lines2[first], lines3[first])
    r2, r3 = r["r2"], r["r3"]
    for p in PLANTS:
        for name in ("x_m", "y_m", "vx_mps", "vy_mps", "force_x_n", "force_y_n"):
            assert np.array_equal(r3[f"{p}.{name}"], r2[f"{p}.{name}"]), (p, name)


def test_frames_and_plants_are_the_fmi2_systems(runs):
    _same_system(runs)
    # and the frames' times are the bus's (< 1 us from the FMI 2.0 log's)
    f2, f3 = runs["f2"], runs["r3"]["frames"]
    assert max(abs(a[0] - b[0]) for a, b in zip(f2, f3)) < 1e-6


def test_stressed_systems_are_the_fmi2_systems(stressed):
    name, r = stressed
    _same_system(r)
    r2, r3 = r["r2"], r["r3"]
    if name == "secoc":
        assert any(len(data) == 16 for _, _, data in r3["frames"])   # secured PDUs, CAN FD
        assert r3["gateway.AV1_safe_state"].max() == 0
    else:
        # the dead ECU's actuator goes to its safe state 1 s after its last command,
        # in both systems at the same step, and the others' never
        safe = r3["gateway.AV3_safe_state"]
        assert safe[-1] == 1 and np.array_equal(safe, r2["CAN.AV3_safe_state"])
        t_on = r3["t_s"][np.argmax(safe > 0)]
        assert 1.55 <= t_on <= 1.65, t_on
        for k in (1, 2, 4):
            assert r3[f"gateway.AV{k}_safe_state"].max() == 0


def test_ecu_counters_are_the_frames_delivered(runs):
    r3 = runs["r3"]
    f3 = r3["frames"]
    for k in range(1, N + 1):
        own = sum(1 for _, i, _ in f3 if i in (actuator_frame_id(k), state_frame_id(k)))
        sent = int(r3[f"ECU_{k}.frames_sent"][-1])
        assert 0 <= sent - own <= 2, (k, sent, own)   # measured: equal
        assert int(r3[f"ECU_{k}.frames_received"][-1]) == len(f3) - own


def test_no_constraint_violation(runs):
    sc = load_scenario("paper")
    c, r3 = sc.constraints, runs["r3"]
    vx = np.stack([r3[f"{p}.vx_mps"] for p in PLANTS], axis=1)
    vy = np.stack([r3[f"{p}.vy_mps"] for p in PLANTS], axis=1)
    pos = np.stack([np.stack([r3[f"{p}.x_m"], r3[f"{p}.y_m"]], axis=1) for p in PLANTS], axis=1)
    assert np.isfinite(pos).all()
    assert ((vx > c.vx_mps[0]) & (vx < c.vx_mps[1])).all()
    assert ((vy > c.vy_mps[0]) & (vy < c.vy_mps[1])).all()
    for a, b in sc.formation.edges:
        d = np.linalg.norm(pos[:, a - 1] - pos[:, b - 1], axis=1)
        assert ((d > c.spacing_m[0]) & (d < c.spacing_m[1])).all(), (a, b)


@pytest.mark.parametrize("missing", ["ECU_3.fmu", "CAN.fmu", "FmuSetmVehiclePlant.fmu"])
def test_missing_fmu_is_an_input_error(runs, tmp_path, missing):
    copy = tmp_path / "fmi3"
    shutil.copytree(runs["fmi3"], copy)
    (copy / missing).unlink()
    with pytest.raises(InputError, match=missing.replace(".", r"\.")):
        simulate_fmi3_system(copy, 0.01)


def test_missing_folder_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="no such folder"):
        simulate_fmi3_system(tmp_path / "nowhere", 0.01)


@pytest.mark.parametrize("fmu,variable", [("ECU_2.fmu", "CAN.Rx_Data"), ("CAN.fmu", "Node3.Tx_Data")])
def test_a_terminal_of_another_mime_type_is_not_connected(runs, tmp_path, fmu, variable):
    """A Binary terminal variable that does not declare the LS-BUS CAN mime type (another
    bus, or raw bytes) is an input error naming the FMU and the variable, before any step."""
    import zipfile
    copy = tmp_path / "fmi3"
    shutil.copytree(runs["fmi3"], copy)
    src = copy / fmu
    with zipfile.ZipFile(src) as z:
        items = {i.filename: z.read(i.filename) for i in z.infolist()}
    md = items["modelDescription.xml"].decode()
    start = md.index(f'name="{variable}"')
    at = md.index("mimeType=", start)
    # the attribute's value runs to its closing quote (the value holds &quot; escapes, no quote)
    q1 = md.index('"', at)
    q2 = md.index('"', q1 + 1)
    items["modelDescription.xml"] = (md[:q1 + 1] + "application/octet-stream" + md[q2:]).encode()
    src.unlink()
    with zipfile.ZipFile(src, "w") as z:
        for name, data in items.items():
            z.writestr(name, data)
    with pytest.raises(InputError, match=f"{variable}.*application/octet-stream.*FMI-LS-BUS CAN"):
        simulate_fmi3_system(copy, 0.01)


def test_cosim_runs_the_fmi3_folder_and_writes_the_fmi2_bus_log(runs, tmp_path):
    import subprocess
    import sys
    log = tmp_path / "fmi3-bus.log"
    proc = subprocess.run([sys.executable, "-m", "fmu_setm", "cosim", str(runs["fmi3"]), "--stop-time", "0.3",
                           "--log", str(log)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "300 steps to t = 0.3 s (FMI 3.0, FMI-LS-BUS CAN)" in proc.stdout
    lines = log.read_text().splitlines()
    assert f"frames on the bus: {len(lines)}, logged in {log}" in " ".join(proc.stdout.split())   # it wraps
    # the first 0.3 s of the FMI 2.0 system's bus.log, line for line
    lines2 = [ln for ln in runs["log2"].read_text().splitlines()
              if float(ln[1:ln.index(")")]) - DEFAULT_LOG_EPOCH_S <= 0.3 + 1e-9]
    assert lines == lines2 and len(lines) > 20   # the default rule: 27 frames in 0.3 s
    # 1e300 s: bounded like run and the FMI 2.0 cosim (it ran for ever)
    for args, word in ((["--order", "jacobi"], "--order"), (["--stop-time", "nan"], "--stop-time"),
                       (["--stop-time", "1e300"], "steps; at most 1e+07"),
                       (["--log", str(tmp_path / "no" / "bus.log")], "--log")):
        bad = subprocess.run([sys.executable, "-m", "fmu_setm", "cosim", str(runs["fmi3"]), *args],
                             capture_output=True, text=True, timeout=120)
        assert bad.returncode == 2 and word in bad.stderr and "Traceback" not in bad.stderr, bad.stderr


def test_cosim_of_an_fmi3_folder_with_a_corrupt_fmu_exits_2_naming_it(runs, tmp_path):
    """CAN.fmu replaced by bytes that are no zip: exit 2 and one line naming it (it was
    exit 1, "initialisation failed: File is not a zip file")."""
    import shutil
    import subprocess
    import sys
    folder = tmp_path / "fmi3"
    shutil.copytree(runs["fmi3"], folder)
    (folder / "CAN.fmu").write_bytes(b"not a zip")
    proc = subprocess.run([sys.executable, "-m", "fmu_setm", "cosim", str(folder), "--stop-time", "0.01",
                           "--log", str(tmp_path / "x.log")], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = messages(proc.stderr)
    assert len(lines) == 1 and f"{folder / 'CAN.fmu'}: not a readable FMU" in lines[0], lines


def test_a_fault_campaign_on_the_bus_is_refused_not_run_without_it(tmp_path):
    """The FMI 3.0 bus FMU plays no loss, corruption or attack: a scenario with one is an
    input error naming the kind, before any step, not a run that looks like one with it."""
    toml = _scenario_file(tmp_path, "fault-loss20", 0.2)
    export(str(toml), tmp_path / "exp", fmi=3, cross_check=False)
    with pytest.raises(InputError, match=r"\[\[faults\]\].*kind loss acts on the bus.*fmu-setm cosim"):
        simulate_fmi3_system(tmp_path / "exp" / "fmi3", 0.01)
