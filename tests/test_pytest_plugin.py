"""The pytest11 plugin (fmu_setm.testing) in a project that never uses `can_rig`: it
registers the fixture and the `vcan` marker and does nothing else (no options, no
output, no heavy imports at collection). Each check runs pytest in a fresh process on a
throwaway test file, with the plugin and without it (`-p no:fmu_setm`)."""

import json
import os
import re
import subprocess
import sys
import textwrap

import pytest

PLAIN_TEST = textwrap.dedent("""\
    import json, os, sys

    def test_nothing():
        with open(os.environ["MODULES_OUT"], "w") as f:
            json.dump(sorted(sys.modules), f)
""")

MARKED_TEST = textwrap.dedent("""\
    import pytest

    @pytest.mark.vcan
    def test_marked():
        pass
""")


def pytest_run(cwd, *args, env=None):
    # a fresh pytest, not one of this run's workers: pytest-xdist marks its workers with
    # PYTEST_XDIST_* (other plugins read them, e.g. pytest-benchmark warns it is off)
    clean = {k: v for k, v in os.environ.items()
             if k not in ("PYTEST_ADDOPTS", "PYTEST_PLUGINS", "PYTEST_DISABLE_PLUGIN_AUTOLOAD",
                          "PYTEST_CURRENT_TEST") and not k.startswith("PYTEST_XDIST_")}
    clean.update(env or {})
    return subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", *args],
                          cwd=cwd, env=clean, capture_output=True, text=True, timeout=120)


@pytest.fixture
def project(tmp_path):
    (tmp_path / "pytest.ini").write_text("[pytest]\n")
    (tmp_path / "test_plain.py").write_text(PLAIN_TEST)
    return tmp_path


def _normalised(out: str) -> str:
    # durations, and the date-stamped defaults other plugins print in --help
    return re.sub(r"\d{8}_\d{6}", "DATE_TIME", re.sub(r"in [0-9.]+s", "in Ts", out))


def test_a_run_that_never_uses_can_rig_is_unchanged_but_for_the_plugin_itself(project):
    runs = {}
    for name, extra in (("with", ()), ("without", ("-p", "no:fmu_setm"))):
        out = project / f"modules_{name}.json"
        res = pytest_run(project, "-q", "test_plain.py", *extra, env={"MODULES_OUT": str(out)})
        assert res.returncode == 0, res.stdout + res.stderr
        runs[name] = (res, set(json.loads(out.read_text())))
    (with_res, with_mods), (without_res, without_mods) = runs["with"], runs["without"]
    assert "fmu_setm.testing" in with_mods and "fmu_setm.testing" not in without_mods
    # what loading the plugin added: the package's lazy __init__ and the plugin, nothing
    # of python-can, cantools, fmpy, numpy or the runtime
    assert with_mods - without_mods == {"fmu_setm", "fmu_setm.testing"}
    # no output of its own
    assert _normalised(with_res.stdout) == _normalised(without_res.stdout)
    assert with_res.stderr == without_res.stderr == ""


def test_the_plugin_adds_no_command_line_options(project):
    with_help = pytest_run(project, "--help")
    without_help = pytest_run(project, "--help", "-p", "no:fmu_setm")
    assert with_help.returncode == without_help.returncode == 0
    assert _normalised(with_help.stdout) == _normalised(without_help.stdout)


def test_the_plugin_defines_one_hook_and_registers_the_fixture_and_its_marker(project):
    import fmu_setm.testing
    hooks = sorted(name for name in vars(fmu_setm.testing) if name.startswith("pytest_"))
    assert hooks == ["pytest_configure"]
    fixtures = pytest_run(project, "--fixtures")
    assert fixtures.returncode == 0 and re.search(r"^can_rig\b", fixtures.stdout, re.M), fixtures.stdout
    markers = pytest_run(project, "--markers")
    assert markers.returncode == 0
    assert len(re.findall(r"^@pytest\.mark\.vcan:", markers.stdout, re.M)) == 1, markers.stdout
    # a project may use the marker under --strict-markers without declaring it
    (project / "test_marked.py").write_text(MARKED_TEST)
    strict = pytest_run(project, "-q", "--strict-markers", "test_marked.py")
    assert strict.returncode == 0, strict.stdout + strict.stderr


def test_a_project_declaring_the_marker_itself_sees_it_once(project):
    (project / "pytest.ini").write_text("[pytest]\nmarkers =\n    vcan: my own words\n")
    markers = pytest_run(project, "--markers")
    assert markers.returncode == 0
    assert re.findall(r"^@pytest\.mark\.vcan:.*$", markers.stdout, re.M) == ["@pytest.mark.vcan: my own words"]


def readme_example() -> str:
    """The README's can_rig example, as printed (the indented block after its paragraph)."""
    from pathlib import Path
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    start = text.index("For your own HIL-style tests")
    block = re.search(r"\n\n((?:    .*\n|\n)+)", text[start:])
    return "\n".join(line[4:] for line in block.group(1).splitlines()) + "\n"


def test_the_readmes_example_skips_saying_why_where_the_bus_cannot_exist(project):
    """Issue 24, item 3: on a machine without kernel CAN (this one, CI's host) the README's
    can_rig example is skipped with the reason and the commands that make the bus, not a
    40-line OSError from python-can."""
    from fmu_setm.testing import socketcan_available
    why = socketcan_available("vcan0", "vcan1")
    if why is None:
        pytest.skip("this machine has vcan0 and vcan1: the example would run (tests/test_vcan.py runs it)")
    code = readme_example()
    assert "can_rig(" in code
    (project / "test_example.py").write_text(code)
    res = pytest_run(project, "-q", "-rs", "test_example.py")
    assert res.returncode == 0, res.stdout + res.stderr
    assert "1 skipped" in res.stdout and "Traceback" not in res.stdout + res.stderr
    assert "SocketCAN channel vcan0" in res.stdout and "ip link add dev vcan0 type vcan" in res.stdout
    assert "OSError" not in res.stdout.replace(why, "")
