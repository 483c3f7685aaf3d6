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


_C_IMPORTER = r"""
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include "fmi2Functions.h"
static void logger(fmi2ComponentEnvironment e, fmi2String n, fmi2Status s, fmi2String c, fmi2String m, ...) {
    (void)e; (void)n; (void)c; va_list va; va_start(va, m); printf("log %d: ", s); vprintf(m, va); printf("\n"); va_end(va);
}
int main(int argc, char **argv) {
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { printf("dlopen: %s\n", dlerror()); return 1; }
#define F(name) name##TYPE *name = (name##TYPE *)dlsym(lib, #name)
    F(fmi2Instantiate); F(fmi2SetupExperiment); F(fmi2EnterInitializationMode); F(fmi2ExitInitializationMode);
    F(fmi2DoStep); F(fmi2GetReal); F(fmi2Terminate); F(fmi2FreeInstance);
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2ValueReference vr[2] = {(fmi2ValueReference)atoi(argv[4]), (fmi2ValueReference)atoi(argv[5])};
    for (int cycle = 0; cycle < 3; cycle++) {
        fmi2Component c = fmi2Instantiate("c", fmi2CoSimulation, argv[2], argv[3], &cb, fmi2False, fmi2True);
        if (!c) return 2;
        int bad = fmi2SetupExperiment(c, fmi2False, 0, 0, fmi2False, 0) | fmi2EnterInitializationMode(c)
                  | fmi2ExitInitializationMode(c);
        for (int k = 0; k < 1000; k++) bad |= fmi2DoStep(c, k * 0.001, 0.001, fmi2True);
        fmi2Real v[2];
        bad |= fmi2GetReal(c, vr, 2, v);
        printf("cycle %d status %d values %.17g %.17g\n", cycle, bad, v[0], v[1]);
        printf("refused %d\n", fmi2DoStep(c, 1.0, -1.0, fmi2True));
        fmi2Terminate(c);
        fmi2FreeInstance(c);
    }
    return 0;
}
"""


def test_a_c_importer_without_python_runs_the_plant_fmu_and_exits_normally(exported, tmp_path):
    """A process with no Python interpreter (a C master): the plant FMU's binary starts
    one at the first fmi2Instantiate; three instances each step 1 s, answer as the same
    FMU does under fmpy here, refuse a bad step with fmi2Error, and the process exits 0."""
    import zipfile
    from fmpy import read_model_description, simulate_fmu
    from fmu_setm.fmi.build import BuildError, _c_compiler, fmi_headers_dir
    try:
        cc = _c_compiler()
    except BuildError:
        pytest.skip("no C compiler")
    path = exported.fmus[PLANT_FMU]
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    zipfile.ZipFile(path).extractall(tmp_path / "plant")
    (tmp_path / "importer.c").write_text(_C_IMPORTER)
    done = subprocess.run([*cc, f"-I{fmi_headers_dir('fmi2Functions.h')}", str(tmp_path / "importer.c"), "-o",
                           str(tmp_path / "importer"), "-ldl"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    env["MALLOC_CHECK_"] = "3"
    binary = tmp_path / "plant" / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    proc = subprocess.run([str(tmp_path / "importer"), str(binary), md.guid,
                           (tmp_path / "plant" / "resources").as_uri(), str(vr["x_m"]), str(vr["vx_mps"])],
                          capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = proc.stdout.splitlines()
    cycles = [line.split() for line in lines if line.startswith("cycle")]
    assert len(cycles) == 3 and all(c[3] == "0" for c in cycles), proc.stdout
    assert lines.count("refused 3") == 3, proc.stdout
    assert any("step_size" in line for line in lines if line.startswith("log 3")), proc.stdout
    ref = simulate_fmu(str(path), stop_time=1.0, step_size=0.001, output=["x_m", "vx_mps"])
    # (fmpy counts its time differently in the last bits: the disturbance sees other t)
    for c in cycles:
        assert (float(c[5]), float(c[6])) == pytest.approx((ref["x_m"][-1], ref["vx_mps"][-1]), rel=1e-9), c
    assert ref["vx_mps"][-1] != ref["vx_mps"][0]
