"""fmi.master3.simulate_fmi3_system: the FMI 3.0 system of `export(..., fmi=3)` (ECU_1..4 on
the LS-BUS bus FMU CAN.fmu, the FMI 2.0 plant) against the FMI 2.0 system of the same
export run by fmi.master (Gauss-Seidel), paper scenario, 2 s.

Measured (paper, 2 s, step 1 ms; 2001 samples each):
- frames delivered: FMI 2.0 598 (0x081..0x084: 105, 72, 63, 59; 0x101..0x104 the same),
  FMI 3.0 614 (111, 73, 64, 59; the same for 0x101..): the same ids, at most +6 per id
  (+2.7 % in all);
- the first 320 frames are identical (id, data, delivery time to < 1e-6 s: the same
  candump lines); the first frame of every id at the same time (< 1e-6 s); from
  t = 0.745 s the ECUs' event triggers part (the FMI 3.0 ECU stamps a frame with its
  receive time, the macro step's end, the FMI 2.0 ECU sees its delivery time), and then
  the matched n-th frames of an id lie -87 ms .. +81 ms apart;
- the plants identical (< 1e-9) up to t = 0.746 s (AV1 departs at 0.747 s, one step
  after the first differing frame; AV2 at 1.055 s, AV4 at 1.750 s, AV3 at 1.842 s); over
  the 2 s at most 0.044 m in x, 0.0017 m in y, 0.121 m/s in vx, 0.0128 m/s in vy (all AV1
  but vy, AV3), forces up to 5106 N apart for a while (a command applied at another step);
- every ECU's frames_sent is the count of its frames delivered (222, 146, 128, 118),
  frames_received the count of the others' (392, 468, 486, 496);
- no speed or spacing bound broken.
"""

import shutil
from collections import Counter

import numpy as np
import pytest

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None,
                                reason="gcc is needed to compile the FMI 3.0 shim")

pytest.importorskip("fmpy")

from can_bus.log import DEFAULT_LOG_EPOCH_S, read_log  # noqa: E402
from can_bus.dbc import actuator_frame_id, state_frame_id  # noqa: E402
from fmu_setm.errors import InputError  # noqa: E402
from fmu_setm.fmi.export import export  # noqa: E402
from fmu_setm.fmi.master import simulate_system  # noqa: E402
from fmu_setm.fmi.master3 import simulate_fmi3_system  # noqa: E402
from fmu_setm.scenario import load_scenario  # noqa: E402

STOP_S = 2.0
N = 4
PLANTS = [f"AV{i}" for i in range(1, N + 1)]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("fmi3_master")
    res = export("paper", out / "exp", fmi=3)
    log2, log3 = out / "fmi2.log", out / "fmi3.log"
    r2 = simulate_system(res.ssp, stop_time_s=STOP_S, parameters={"CAN.log_path": str(log2)})
    r3 = simulate_fmi3_system(out / "exp" / "fmi3", STOP_S, log_path=log3)
    f2 = [(m.timestamp - DEFAULT_LOG_EPOCH_S, m.arbitration_id, bytes(m.data)) for m in read_log(log2)]
    return dict(out=out, fmi3=out / "exp" / "fmi3", r2=r2, r3=r3, f2=f2, log2=log2, log3=log3)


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
    # the same stamping as the FMI 2.0 bus FMU's bus.log: the same lines (measured: the first 320)
    lines2 = runs["log2"].read_text().splitlines()
    lines3 = runs["log3"].read_text().splitlines()
    assert lines3[:300] == lines2[:300]


def test_frames_match_the_fmi2_system(runs):
    f2, f3 = runs["f2"], runs["r3"]["frames"]
    c2, c3 = Counter(f[1] for f in f2), Counter(f[1] for f in f3)
    assert set(c3) == set(c2)
    for fid, n2 in c2.items():   # measured: at most +6 (0x081: 111 vs 105)
        assert abs(c3[fid] - n2) <= max(3, 0.1 * n2), (hex(fid), n2, c3[fid])
    assert abs(len(f3) - len(f2)) <= 0.05 * len(f2)   # measured 614 vs 598
    h = load_scenario("paper").step_s
    for fid in c2:   # measured: the same time (< 1e-6 s)
        first2 = min(t for t, i, _ in f2 if i == fid)
        first3 = min(t for t, i, _ in f3 if i == fid)
        assert abs(first3 - first2) < h, hex(fid)
        assert abs(first3 - first2) < 1e-6, hex(fid)
    # measured: the first 320 frames identical, then the triggers part (t = 0.745 s)
    for a, b in zip(f2[:300], f3[:300]):
        assert a[1:] == b[1:] and abs(a[0] - b[0]) < 1e-6, (a, b)


def test_ecu_counters_are_the_frames_delivered(runs):
    r3 = runs["r3"]
    f3 = r3["frames"]
    for k in range(1, N + 1):
        own = sum(1 for _, i, _ in f3 if i in (actuator_frame_id(k), state_frame_id(k)))
        sent = int(r3[f"ECU_{k}.frames_sent"][-1])
        assert 0 <= sent - own <= 2, (k, sent, own)   # measured: equal
        assert int(r3[f"ECU_{k}.frames_received"][-1]) == len(f3) - own


def test_plants_match_the_fmi2_system(runs):
    r2, r3 = runs["r2"], runs["r3"]
    early = r2.t_s <= 0.74
    for p in PLANTS:
        for name, tol in (("x_m", 0.2), ("y_m", 0.02), ("vx_mps", 0.5), ("vy_mps", 0.05)):
            d = np.abs(r3[f"{p}.{name}"] - r2[f"{p}.{name}"])
            assert d[early].max() < 1e-9, (p, name)   # measured: identical up to 0.746 s
            assert d.max() < tol, (p, name, d.max())  # measured: 0.044, 0.0017, 0.121, 0.0128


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
