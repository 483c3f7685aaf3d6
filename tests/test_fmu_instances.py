"""Many instances of the exported FMUs in one process: they keep independent states,
sys.path does not grow with instances, and memory stays flat over a long run.

The package's FMI 2.0 binding runs every instance inside this interpreter: each
instance's script module is in sys.modules under a name of its own until freeInstance,
and the resources folder is on sys.path only while the script is imported."""

import gc
import os
import sys

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.util import read_csv

from fmu_setm.fmi.fmi2.master import simulate_system
from fmu_setm.fmi.export import BUS_FMU, ECU_FMU, PLANT_FMU

DT_S = 0.001


def rss_mib():
    """Resident set size now (not the peak), from /proc."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


class Driven:
    """One FMU instance stepped by hand with the columns of a cross-check _in.csv."""

    def __init__(self, exported, fmu, name, integers=None, strings=None, unzipdir=None):
        path = str(exported.fmus[fmu])
        self.md = read_model_description(path)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.types = {v.name: v.type for v in self.md.modelVariables}
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=unzipdir or extract(path),
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate()
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        for k, v in (strings or {}).items():
            self.fmu.setString([self.vr[k]], [v])
        for k, v in (integers or {}).items():
            self.fmu.setInteger([self.vr[k]], [v])
        self.fmu.exitInitializationMode()

    def step(self, t_s, row):
        for name in row.dtype.names[1:]:
            if self.types[name] == "Real":
                self.fmu.setReal([self.vr[name]], [float(row[name])])
            elif self.types[name] == "Boolean":
                self.fmu.setBoolean([self.vr[name]], [bool(row[name])])
            else:
                self.fmu.setInteger([self.vr[name]], [int(row[name])])
        self.fmu.doStep(t_s, DT_S)

    def real(self, name):
        return self.fmu.getReal([self.vr[name]])[0]

    def integer(self, name):
        return self.fmu.getInteger([self.vr[name]])[0]

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


def test_ecu_instances_keep_independent_states(exported):
    """Two ECU instances fed the same inputs, stepped interleaved with a third fed
    other sensors, end exactly where the cross-check reference says; the third not."""
    inputs = read_csv(str(exported.cross_check["FmuSetmEcu"]["in"]))
    ref = read_csv(str(exported.cross_check["FmuSetmEcu"]["ref"]))
    a, b, c = (Driven(exported, ECU_FMU, n, integers={"vehicle": 1}) for n in ("a", "b", "c"))
    try:
        shifted = inputs.copy()
        shifted["x_m"] += 0.3
        for k, t in enumerate(inputs["time"]):
            a.step(t, inputs[k])
            c.step(t, shifted[k])
            b.step(t, inputs[k])
        for name in ("updates", "tx_state_count", "tx_actuator_data_lo"):
            assert a.integer(name) == b.integer(name) == int(ref[name][-1]), name
        assert a.real("force_x_cmd_n") == b.real("force_x_cmd_n") == ref["force_x_cmd_n"][-1]
        assert c.integer("updates") != a.integer("updates") or c.real("force_x_cmd_n") != a.real("force_x_cmd_n")
    finally:
        for x in (a, b, c):
            x.close()


def test_bus_instances_never_cross_talk(exported, tmp_path):
    inputs = read_csv(str(exported.cross_check["FmuSetmCanBus"]["in"]))
    ref = read_csv(str(exported.cross_check["FmuSetmCanBus"]["ref"]))
    busy = Driven(exported, BUS_FMU, "busy", strings={"log_path": str(tmp_path / "busy.log")})
    quiet = Driven(exported, BUS_FMU, "quiet", strings={"log_path": str(tmp_path / "quiet.log")})
    try:
        idle = inputs[:1].copy()
        for name in idle.dtype.names[1:]:
            idle[name] = 0
        for k, t in enumerate(inputs["time"]):
            busy.step(t, inputs[k])
            quiet.step(t, idle[0])
        assert busy.integer("frames_delivered") == int(ref["frames_delivered"][-1]) > 50
        assert quiet.integer("frames_delivered") == 0
    finally:
        busy.close()
        quiet.close()
    assert (tmp_path / "quiet.log").read_text() == ""
    assert len((tmp_path / "busy.log").read_text().splitlines()) == int(ref["frames_delivered"][-1])


@pytest.mark.parametrize("fmu", [PLANT_FMU, ECU_FMU, BUS_FMU])
def test_instantiate_free_cycles_do_not_grow_sys_path(exported, tmp_path, fmu):
    unzipdir = extract(str(exported.fmus[fmu]), unzipdir=str(tmp_path / "u"))
    kwargs = {"integers": {"vehicle": 2}} if fmu == ECU_FMU else {"strings": {"log_path": ""}} if fmu == BUS_FMU else {}
    first = Driven(exported, fmu, "first", unzipdir=unzipdir, **kwargs)
    first.close()
    path_len = len(sys.path)
    gc.collect()
    rss0 = rss_mib()
    cycles = 40
    live = [Driven(exported, fmu, f"i{k}", unzipdir=unzipdir, **kwargs) for k in range(cycles // 2)]
    assert len(sys.path) == path_len     # 20 instances alive at once
    for x in live:
        x.close()
    for k in range(cycles // 2):
        Driven(exported, fmu, f"j{k}", unzipdir=unzipdir, **kwargs).close()
    gc.collect()
    assert len(sys.path) == path_len
    assert os.path.join(unzipdir, "resources") not in sys.path
    assert not [m for m in sys.modules if m.startswith("_fmu_setm_fmi2_instance_")]
    per_cycle_kib = (rss_mib() - rss0) * 1024 / cycles
    print(f"\n{fmu}: {cycles} instantiate/free cycles, sys.path {path_len} entries before and after, "
          f"resident memory {per_cycle_kib:+.0f} KiB per cycle")
    # the allocator keeps some of every instance (measured: a few KiB); a growth of the
    # FMU's own state per instance would be far larger
    assert per_cycle_kib < 512


def test_long_run_keeps_memory_and_sys_path_flat(exported, tmp_path):
    """The whole exported system (9 instances) for 30 s of simulation, nothing
    recorded: resident memory after the first 5 s against the end."""
    marks = {}

    def at(k, n):
        if k in (5000, n):
            gc.collect()
            marks[k] = (rss_mib(), len(sys.path))

    res = simulate_system(exported.ssp, stop_time_s=30.0, record=["CAN.frames_delivered"],
                          parameters={"CAN.log_path": str(tmp_path / "bus.log")}, progress=at)
    (rss5, path5), (rss30, path30) = marks[5000], marks[30000]
    frames = int(res["CAN.frames_delivered"][-1])
    growth_b_per_step = (rss30 - rss5) * 2**20 / 25000
    print(f"\n30 s system run: resident {rss5:.1f} MiB at 5 s, {rss30:.1f} MiB at 30 s "
          f"({growth_b_per_step:.0f} B per step; {frames} frames); sys.path {path5} -> {path30}")
    assert path30 == path5
    # what remains is the frame-length cache (can_bus.timing, bounded at 65536 frames)
    # and the one recorded column (8 B + a float object per step)
    assert growth_b_per_step < 200
    assert frames > 500      # the default rule: 721 frames in 30 s


def test_a_child_that_inherits_an_fmu_resources_folder_still_builds_whole_fmus(tmp_path):
    """A process whose sys.path starts with an FMU's resources folder (a child spawned
    by a master that put it there) still builds whole plant FMUs, the package's binary
    in them."""
    import subprocess
    import zipfile
    from fmu_setm.fmi.build import build_ecu_fmu
    from fmu_setm.scenario import scenario_text
    ecu = build_ecu_fmu(tmp_path / "ecu", scenario_text("paper-published")[0])
    zipfile.ZipFile(ecu).extractall(tmp_path / "x")
    resources = tmp_path / "x" / "resources"
    assert (resources / "fmu_setm_ecu.py").is_file()
    code = (f"import sys; sys.path.insert(0, {str(resources)!r}); import zipfile\n"
            "from fmu_setm.fmi.build import build_plant_fmu\n"
            f"p = build_plant_fmu({str(tmp_path / 'plant')!r})\n"
            "print(sorted(n for n in zipfile.ZipFile(p).namelist() if n.startswith('binaries/linux64/')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "binaries/linux64/FmuSetmVehiclePlant.so" in out.stdout, out.stdout + out.stderr


def test_a_process_that_ran_an_ecu_fmu_first_still_exports(exported, tmp_path):
    """An ECU FMU run in a process first (a notebook that simulates an exported FMU with
    fmpy, then exports again): the later export in that process still finds the slave
    classes and builds whole FMUs, and the process ends normally."""
    import subprocess
    import zipfile
    ecu = exported.out_dir / ECU_FMU
    code = ("import sys\n"
            "from fmpy import simulate_fmu\n"
            f"r = simulate_fmu({str(ecu)!r}, stop_time=0.01, step_size=0.001, start_values={{'vehicle': 1}})\n"
            "print('first:', len(r))\n"
            "from fmu_setm.fmi.export import export\n"
            f"e = export('paper', {str(tmp_path / 'again')!r}, cross_check=False)\n"
            "print('exported:', sorted(p.name for p in e.fmus.values()))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600,
                         cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    first = next(line for line in out.stdout.splitlines() if line.startswith("first:"))
    assert int(first.split()[1]) >= 10, out.stdout
    for fmu in (BUS_FMU, ECU_FMU, PLANT_FMU):
        names = zipfile.ZipFile(tmp_path / "again" / fmu).namelist()
        assert any(n.startswith("binaries/linux64/") and n.endswith(".so") for n in names), (fmu, names)
