"""Issue 24, item 1: the distribution installs no top-level package a user's own file can
shadow. A project folder with its own models.py and can_bus.py (a Django app has the
first) runs the library (which builds and steps the plant FMU) and the CLI from there, and its own modules stay
its own."""

import json
import subprocess
import sys
import textwrap

SHADOWS = {
    "models.py": 'SHADOW = "the project models"\n',
    "can_bus.py": 'SHADOW = "the project can_bus"\n',
}


def test_a_project_with_its_own_models_and_can_bus_modules_runs_the_library(tmp_path):
    for name, text in SHADOWS.items():
        (tmp_path / name).write_text(text)
    code = textwrap.dedent("""\
        import dataclasses, json, sys
        import models, can_bus                     # the project's own, first on sys.path
        import fmu_setm
        from fmu_setm.scenario import load_scenario
        sc = dataclasses.replace(load_scenario("paper"), duration_s=0.2)
        s = fmu_setm.run(sc, "out", figures=False)
        import fmu_setm.can_bus.dbc, fmu_setm.models.plant
        print(json.dumps({"models": models.SHADOW, "can_bus": can_bus.SHADOW,
                          "frames": s["bus"]["frames"],
                          "layers": [fmu_setm.can_bus.dbc.__name__, fmu_setm.models.plant.__name__]}))
    """)
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["models"] == "the project models" and out["can_bus"] == "the project can_bus"
    assert out["frames"] > 0 and out["layers"] == ["fmu_setm.can_bus.dbc", "fmu_setm.models.plant"]
    assert (tmp_path / "out" / "summary.json").is_file()
    # the command line from the same folder (python -m puts it first on sys.path)
    cli = subprocess.run([sys.executable, "-m", "fmu_setm", "scenario", "check", "paper"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert cli.returncode == 0, cli.stderr


def test_nothing_but_fmu_setm_is_installed_at_the_top(tmp_path):
    """What an installed fmu-setm puts on sys.path, asked from a folder that is not the checkout
    with python -I (no current folder, no PYTHONPATH on sys.path): in the checkout itself, the
    build's own fmu_setm.egg-info lists the source tree, not what was installed."""
    code = textwrap.dedent("""\
        import importlib.util, json
        from importlib import metadata
        dist = metadata.distribution("fmu-setm")
        print(json.dumps({
            "tops": (dist.read_text("top_level.txt") or "").split(),
            "files": [str(f) for f in dist.files or []],
            "models": importlib.util.find_spec("models") is not None,
            "can_bus": importlib.util.find_spec("can_bus") is not None,
            "inner": [importlib.util.find_spec(n) is not None
                      for n in ("fmu_setm", "fmu_setm.models", "fmu_setm.can_bus")],
        }))
    """)
    proc = subprocess.run([sys.executable, "-I", "-c", code], cwd=tmp_path, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["inner"] == [True, True, True]
    assert not out["models"] and not out["can_bus"], out
    if out["tops"]:
        assert out["tops"] == ["fmu_setm"], out["tops"]
    # an editable install lists its finder, a wheel the files: no models/ or can_bus/ at the top
    assert not any(f.startswith(("models/", "can_bus/")) for f in out["files"]), out["files"][:20]
