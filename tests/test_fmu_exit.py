"""Every process that ran the FMUs ends normally: 200 load/instantiate/step/free cycles of
each exported FMU in one process, under glibc's heap checks (MALLOC_CHECK_=3 aborts on
the first inconsistency it sees, MALLOC_PERTURB_ fills freed memory so a use after free
reads garbage), then a normal interpreter exit, in fmpy, in libcosim and in this
package's own FMU host (fmu_setm.fmi.host, what its masters step)."""

import os
import subprocess
import sys

import pytest

from fmu_setm.fmi.export import BUS_FMU, ECU_FMU, PLANT_FMU

CYCLES = 200

_COMMON = """
import gc, sys
paths = {name: sys.argv[i] for i, name in enumerate(("plant", "ecu", "bus"), start=1)}
CYCLES = int(sys.argv[4])
"""

_FMPY = _COMMON + """
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
for name, path in paths.items():
    md = read_model_description(path)
    unzipdir = extract(path)
    for k in range(CYCLES):
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
                        instanceName=f"{name}{k}")
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        fmu.doStep(0.0, 0.001)
        if k % 2:
            fmu.terminate()   # every other instance is freed without terminate
        fmu.freeInstance()
    gc.collect()
    print(name, "cycles", CYCLES, flush=True)
"""

_LIBCOSIM = _COMMON + """
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
log_output_level(CosimLogLevel.ERROR)
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimSlave import CosimLocalSlave
for name, path in paths.items():
    for k in range(CYCLES):
        ex = CosimExecution.from_step_size(step_size=1_000_000)   # 1 ms in ns
        slave = CosimLocalSlave(fmu_path=path, instance_name=f"{name}{k}")
        assert ex.add_local_slave(local_slave=slave) == 0
        assert ex.step(1)
        del ex, slave
    gc.collect()
    print(name, "cycles", CYCLES, flush=True)
"""

_HOST = _COMMON + """
from fmu_setm.fmi.host import ExtractedFmu
for name, path in paths.items():
    for k in range(CYCLES):
        with ExtractedFmu(path) as fmu:
            inst = fmu.instance(f"{name}{k}")
            try:
                inst.start({})
                inst.stepper()(0.0, 0.001)
            finally:
                inst.close()
    gc.collect()
    print(name, "cycles", CYCLES, flush=True)
"""

MASTERS = {"fmpy": _FMPY, "libcosim": _LIBCOSIM, "host": _HOST}


@pytest.mark.slow
@pytest.mark.parametrize("master", sorted(MASTERS))
def test_200_cycles_of_each_fmu_then_a_normal_exit_under_heap_checks(exported, tmp_path, master):
    if master == "libcosim":
        pytest.importorskip("libcosimpy", reason="OSP libcosim: pip install libcosimpy")
    paths = [str(exported.fmus[name]) for name in (PLANT_FMU, ECU_FMU, BUS_FMU)]
    env = dict(os.environ, MALLOC_CHECK_="3", MALLOC_PERTURB_="165")
    env.pop("FMU_SETM_BUS_LOG", None)
    proc = subprocess.run([sys.executable, "-c", MASTERS[master], *paths, str(CYCLES)], capture_output=True,
                          text=True, cwd=tmp_path, env=env, timeout=900)
    # a heap error aborts (SIGABRT: -6), a crash at the interpreter's teardown too; the
    # exit status is the interpreter's own, after its whole finalisation
    assert proc.returncode == 0, (proc.returncode, proc.stderr[-3000:])
    assert proc.stdout.split("\n")[:3] == [f"{n} cycles {CYCLES}" for n in ("plant", "ecu", "bus")], proc.stdout
    assert "corrupted" not in proc.stderr and "free()" not in proc.stderr, proc.stderr[-3000:]
