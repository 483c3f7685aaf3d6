"""Every code block of README.md and docs/method.md, stress.md, sweeps.md runs in a test
as printed, in a folder of its own, through a shell or as a Python script.

SNIPPETS says for each block (by its document and first line) how: run as printed;
reduced, where running it as printed would cost minutes (a sweep of 300 runs, a bench):
the replacements are listed beside it, each visible and each required to apply; on a
real bus (vcan0, vcan1), where the test that runs it in the guest kernel is named
(tests/test_vcan.py, .ci/vcan-tests); or not a command (an equation, a diagram, an
error line, a TOML fragment: each still checked against what it shows). A block that
is not in SNIPPETS fails test_every_block_is_classified, so a new snippet comes with
its test."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from docs_runs import DOCS, GROUP, ROOT, block, blocks, groups, python, readme_run, reduced, shell

VCAN_TESTS = ROOT / "tests" / "test_vcan.py"

# (document, the block's first line) -> (how, detail); how is one of
#   run       as printed (detail: the test that runs it)
#   reduced   with the replacements in detail
#   vcan      runs on a real bus: detail names the test of the guest kernel that runs it
#   skip      cannot run in a test: detail says why
#   text      not a command: detail says what is checked
SNIPPETS = {
    ("README.md", "python3 -m pip install . && fmu-setm run"):
        ("reduced", "without `python3 -m pip install . && `: the package under test is installed "
                    "already (docs_runs.readme_run)"),
    ("README.md", 'python3 -m pip install ".[test,sweep]" && python3 -m pytest'):
        ("skip", "the command that runs this test suite"),
    ("README.md", "log2long < results/paper/bus.log | head"):
        ("reduced", "each line on the README's own run; the canplayer line is "
                    "test_vcan.py::test_canplayer_replays_a_run_log_onto_vcan0_faithfully"),
    ("README.md", "sudo modprobe vcan"):
        ("vcan", ".ci/vcan-tests (as root in the guest kernel, vcan0 with mtu 72 for CAN FD)"),
    ("README.md", "candump -l vcan0"):
        ("vcan", "test_run_on_vcan0_is_what_candump_captures"),
    ("README.md", "fmu-setm ecu --vehicle 1 --bus socketcan:vcan0"):
        ("vcan", "test_split_run_under_secoc_matches_the_in_process_run_and_refuses_every_forgery"),
    ("README.md", "def test_the_platoon_survives_losing_ecu_3(can_rig):"):
        ("vcan", "test_killing_one_ecu_is_noticed_and_survived (and, where there is no vcan, "
                 "tests/test_pytest_plugin.py::test_the_readmes_example_skips_saying_why_where_the_bus_cannot_exist)"),
    ("README.md", "fmu-setm run fault-forge-cmd-secoc"):
        ("run", "test_fault_campaign_line_runs_as_printed"),
    ("README.md", "[security]"): ("text", "a scenario with it passes `fmu-setm scenario check`"),
    ("README.md", 'python3 -m pip install ".[sweep]"\nfmu-setm sweep paper'):
        ("reduced", "no pip line (installed); --seeds 1 --duration 0.2 instead of 1-20 and 30; the "
                    "--scheduler line with --dry-run (no cluster at scheduler.example)"),
    ("README.md", "fmu-setm export paper --out export"): ("run", "docs_runs.exported_masters"),
    ("README.md", "import os\nfrom fmpy.ssp"):
        ("reduced", "stop_time 5 s (docs_runs.exported_masters, tests/test_readme_masters.py)"),
    ("README.md", "from libcosimpy.CosimLogging"):
        ("reduced", "5_000 steps (docs_runs.exported_masters, tests/test_readme_masters.py)"),
    ("README.md", "fmu-setm export paper --out export --fmi 3"):
        ("reduced", "cosim with --stop-time 2 (the scenario's 50 s cost minutes)"),
    ("README.md", "ECU_n.fmu  CAN.Tx_Data"): ("text", "a diagram: the terminals and variables it names exist"),
    ("README.md", "import logging\nimport fmpy"): ("run", "test_fmi3_snippets"),
    ("README.md", "# direct.toml: two ECUs of the export"): ("run", "test_fmi3_snippets: written as direct.toml"),
    ("README.md", "fmu-setm cosim direct.toml"): ("run", "test_fmi3_snippets"),
    ("README.md", "import fmu_setm"):
        ("reduced", "run and compare on the scenario cut to 1 s (a Scenario, as its comment allows), "
                    "compare under the dynamic rule only, the system for 1 s"),
    ("README.md", "trace = fmu_setm.read_trace"):
        ("reduced", "after the library snippet, in its script (test_library_snippet)"),
    ("README.md", "import can\nfrom fmu_setm.can_bus.interfaces.simbus"):
        ("run", "tests/test_can_simbus.py::test_the_readme_simbus_snippet_runs_as_written"),
    ("README.md", "models/              physics only"): ("text", "every path it lists exists"),
    ("docs/method.md", "z1_i = sum_j a_ij"): ("text", "equations"),
    ("docs/method.md", "fmu-setm sweep paper-published --set controller.k1_per_s="):
        ("reduced", "--dry-run: every point built and validated, none run (18 runs of 50 s)"),
    ("docs/method.md", "fmu-setm sweep paper --seeds 1-20"): ("reduced", "--dry-run"),
    ("docs/method.md", 'fmu-setm sweep paper --set "vehicles[1]'): ("reduced", "--dry-run"),
    ("docs/method.md", 'fmu-setm sweep paper --set "vehicles[2]'): ("reduced", "--dry-run"),
    ("docs/method.md", "fmu-setm scenario show paper > paper-loss.toml"): ("reduced", "--dry-run"),
    ("docs/method.md", "fmu-setm sweep paper --set trigger.delta1="): ("reduced", "--dry-run"),
    ("docs/method.md", "fmu-setm bench paper-published --profile-s 5"):
        ("reduced", "--profile-s 0.2; --vehicles 4,16 --duration 0.05 --repeat 1"),
    ("docs/stress.md", "fmu-setm stress [--only NAME ...]"): ("text", "a synopsis: each flag is in --help"),
    ("docs/stress.md", "[[vehicles]]"): ("text", "TOML: the keys a vehicle table takes"),
    ("docs/stress.md", "fmu-setm: error: vehicles[3]"):
        ("text", "the error line `fmu-setm scenario check` prints for the case it describes"),
    ("docs/sweeps.md", 'python3 -m pip install ".[sweep]"'): ("skip", "installed already"),
    ("docs/sweeps.md", "fmu-setm sweep paper --set controller.k2_per_s=2,4,6"):
        ("reduced", "the README's block (its first two lines) runs it reduced; here --dry-run"),
    ("docs/sweeps.md", "fmu-setm sweep report sweeps/k2-delta2"):
        ("run", "test_readme_sweep_block (on the reduced sweep)"),
    ("docs/sweeps.md", "fmu-setm compare paper --pareto"):
        ("reduced", "--duration 0.2 --seeds 1 (first), --duration 0.2 (second)"),
    ("docs/sweeps.md", "fmu-setm bench paper --sweep ["): ("text", "a synopsis: each flag is in --help"),
    ("docs/sweeps.md", "from fmu_setm.sweep.grid import build_grid"):
        ("reduced", 'seeds="1" and duration_s=0.2 (5 seeds of 10 s), run as a script: the workers '
                    "import it again"),
    ("docs/library.md", "import fmu_setm\n\nsummary = fmu_setm.run("):
        ("reduced", "the scenario cut to 3 s (test_library_reference_snippet)"),
}
# docs/library.md's signatures: a generated listing, each the function's own
# (tests/test_reference.py holds the page to its generator)
SNIPPETS.update({("docs/library.md", f"{name}("): ("text", "a generated signature (tests/test_reference.py)")
                 for name in ("run", "compare", "compare_security", "find_baseline", "check", "rig", "ecu",
                              "load_scenario", "parse_scenario", "export_system", "simulate_system", "read_trace",
                              "read_runs")})


def _key(doc: str, text: str) -> tuple[str, str]:
    """The SNIPPETS key of a block: the longest entry of doc its text starts with."""
    keys = [k for k in SNIPPETS if k[0] == doc and text.startswith(k[1])]
    assert keys, f"{doc}: a code block SNIPPETS does not know; add how its test runs it:\n{text[:300]}"
    return max(keys, key=lambda k: len(k[1]))


def test_every_block_is_classified():
    seen = []
    for doc in DOCS:
        for _, text in blocks(doc):
            seen.append(_key(doc, text))
    # every entry names a block that is there (a removed snippet takes its entry along),
    # and no two blocks share one
    stale = set(SNIPPETS) - set(seen)
    assert not stale, stale
    assert len(seen) == len(set(seen)), [k for k in seen if seen.count(k) > 1]
    for how, detail in SNIPPETS.values():
        assert how in ("run", "reduced", "vcan", "skip", "text") and detail


@pytest.mark.parametrize("name", [d.split()[0] for how, d in SNIPPETS.values() if how == "vcan" and d.startswith("test_")])
def test_each_real_bus_snippet_has_its_guest_kernel_test(name):
    assert re.search(rf"^def {name}\(", VCAN_TESTS.read_text(), re.M), name


def test_each_test_named_as_running_a_snippet_is_there():
    for how, detail in SNIPPETS.values():
        for path, name in re.findall(r"(tests/\w+\.py)::(\w+)", detail):
            assert re.search(rf"^def {name}\(", (ROOT / path).read_text(), re.M), (path, name)


def test_the_vcan_set_up_is_the_guest_kernels():
    ci = (ROOT / ".ci" / "vcan-tests").read_text()
    for line in block("README.md", "sudo modprobe vcan").splitlines():
        for command in line.replace("sudo ", "").split(" && "):
            assert command in ci, command


# ---- the README's run and the tools on its log ---------------------------------------------------
# the tests of a shared run carry its group (tests/docs_runs.py): one worker makes it once


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return readme_run(tmp_path_factory)


@pytest.mark.slow
@pytest.mark.xdist_group(GROUP)
def test_the_readme_first_command_writes_what_it_says(run_dir):
    out = run_dir / "results" / "paper"
    for name in ("summary.json", "bus.log", "trace.csv", "fig1a_tracking.png", "fig5_weight_norms.png"):
        assert any(out.glob(name.replace("fig1a_tracking", "fig1a_*"))), name


@pytest.mark.slow
@pytest.mark.xdist_group(GROUP)
@pytest.mark.parametrize("tool", ["log2long", "log2asc", "cantools"])
def test_log_tools_read_the_runs_log_as_printed(run_dir, tool):
    lines = [l for l in block("README.md", "log2long < results/paper/bus.log").splitlines()
             if l.split()[0] == tool or (tool == "cantools" and "cantools" in l)]
    assert len(lines) == 1
    if tool != "cantools" and shutil.which(tool) is None:
        pytest.skip(f"{tool} is not on PATH (Debian package can-utils provides it)")
    out = shell(lines[0].split("#")[0], run_dir).stdout
    assert len(out.splitlines()) == 10, out
    if tool == "cantools":
        # decoded through the installed DBC that `fmu-setm dbc` names, not the checkout's
        assert "ActuatorCmd_" in out or "VehicleState_" in out, out
    elif tool == "log2long":
        assert out.count("can0") == 10, out


def test_fmu_setm_dbc_names_the_installed_databases_that_cantools_reads(tmp_path):
    import cantools
    from fmu_setm.can_bus.dbc import DBC_PATH, SECOC_DBC_PATH
    for args, secured in (([], False), (["--secoc"], True)):
        path = Path(subprocess.run([sys.executable, "-m", "fmu_setm", "dbc", *args], capture_output=True,
                                   text=True, check=True, cwd=tmp_path).stdout.strip())
        # the package's own copy, the one the codec's frames are the text of
        assert path.resolve() == (SECOC_DBC_PATH if secured else DBC_PATH).resolve()
        db = cantools.database.load_file(str(path))
        assert {"ActuatorCmd_1", "VehicleState_1"} <= {m.name for m in db.messages}
        assert any(m.is_fd for m in db.messages) == secured


# ---- fault campaigns ------------------------------------------------------------------------------

FAULT_LINES = [l for l in block("README.md", "fmu-setm run fault-forge-cmd-secoc").splitlines()]


@pytest.mark.slow
@pytest.mark.parametrize("line", FAULT_LINES, ids=[l.split("#")[0].split()[-1] for l in FAULT_LINES])
def test_fault_campaign_line_runs_as_printed(line, tmp_path):
    import json
    shell(line.split("#")[0], tmp_path)
    if "fault-forge-cmd-secoc" in line:
        # "15,001 forged ActuatorCmd_2 from 10 s: 0 accepted": every one refused by its MAC
        forged, start = re.search(r"# ([\d,]+) forged ActuatorCmd_2 from (\d+) s: 0 accepted", line).groups()
        s = json.loads((tmp_path / "results" / "fault-forge-cmd-secoc" / "summary.json").read_text())
        sec = s["security"]
        assert sec["faults"]["attacker_sent"]["faults[0]"] == int(forged.replace(",", ""))
        assert s["bus"]["gateway"]["auth_failures"] == sec["frames_by_sender"]["ATTACKER"]["0x082"]
        assert sec["commands_applied"]["AV2"] == s["vehicles"][1]["control_updates"]
        from fmu_setm.scenario import load_scenario
        assert float(start) == load_scenario("fault-forge-cmd-secoc").faults[0].from_s
        # the cost of SecOC the README states, measured on this campaign's own frames
        readme = (ROOT / "README.md").read_text(encoding="utf-8")
        command, state, command_plain, state_plain = map(float, groups(
            readme, r"a secured frame takes ([\d.]+) ms \(command\) and ([\d.]+) ms \(state\) on average "
                    r"against ([\d.]+) ms and ([\d.]+) ms for the classic one \(`fmu-setm run fault-forge-cmd-secoc`"))
        cost = sec["cost"]["frames"]
        assert round(cost["ActuatorCmd"]["time_us"] / 1000, 3) == command, cost
        assert round(cost["VehicleState"]["time_us"] / 1000, 3) == state, cost
        assert round(cost["ActuatorCmd"]["time_us_plain"] / 1000, 3) == command_plain, cost
        assert round(cost["VehicleState"]["time_us_plain"] / 1000, 3) == state_plain, cost


def test_the_faults_fragment_is_a_scenario_section(tmp_path):
    fragment = block("README.md", "[security]")
    tomllib.loads(fragment)
    # the key file its comment makes, then the paper scenario with the fragment
    shell(re.search(r"# (fmu-setm keys generate .*)$", fragment, re.M).group(1).replace("SCENARIO", "paper"),
          tmp_path)
    shell("fmu-setm scenario show paper > with-faults.toml", tmp_path)
    # the fragment's [security] in place of the scenario's own
    shown = (tmp_path / "with-faults.toml").read_text()
    shown = re.sub(r"^\[security\]\n(?:(?!\[).*\n)*", "", shown, flags=re.M)
    (tmp_path / "with-faults.toml").write_text(shown + "\n" + fragment + "\n")
    (tmp_path / "keys.json").chmod(0o600)
    shell("fmu-setm scenario check with-faults.toml", tmp_path)


# ---- sweeps ---------------------------------------------------------------------------------------

def _dry(text: str) -> str:
    """Each `fmu-setm sweep SCENARIO ...` command with --dry-run (continuation lines
    joined); `sweep report` lines left out."""
    cmds = text.replace("\\\n", " ").splitlines()
    return "\n".join(c + " --dry-run" if c.startswith("fmu-setm sweep ") and not c.startswith("fmu-setm sweep report")
                     else c for c in cmds if not c.startswith("fmu-setm sweep report"))


@pytest.mark.parametrize("doc, first", [k for k, (how, d) in SNIPPETS.items() if d.startswith("--dry-run")
                                        or d.endswith("here --dry-run")])
def test_sweep_commands_build_and_validate_every_point(doc, first, tmp_path):
    proc = shell(_dry(block(doc, first)), tmp_path)
    assert "points" in proc.stdout or "point" in proc.stdout, proc.stdout
    assert not (tmp_path / "sweeps").exists() or not any((tmp_path / "sweeps").rglob("runs.jsonl"))


@pytest.mark.slow
def test_readme_sweep_block(tmp_path):
    text = block("README.md", 'python3 -m pip install ".[sweep]"\nfmu-setm sweep paper')
    lines = text.replace("\\\n", " ").splitlines()
    assert lines[0] == 'python3 -m pip install ".[sweep]"'
    sweep_line = reduced(lines[1], ("--seeds 1-20 --duration 30", "--seeds 1 --duration 0.2"))
    cluster_line = lines[2] + " --dry-run"
    shell(sweep_line, tmp_path)
    shell(cluster_line, tmp_path)
    report = shell(lines[3], tmp_path)
    assert (tmp_path / "sweeps" / "k2-delta2" / "report.csv").is_file()
    assert "k2_per_s" in report.stdout
    # docs/sweeps.md's report line is this one
    assert block("docs/sweeps.md", "fmu-setm sweep report sweeps/k2-delta2") == lines[3]
    assert block("docs/sweeps.md", "fmu-setm sweep paper --set controller.k2_per_s=2,4,6").splitlines()[:2] \
        == text.splitlines()[1:3]


@pytest.mark.slow
def test_pareto_block_reduced(tmp_path):
    text = reduced(block("docs/sweeps.md", "fmu-setm compare paper --pareto"),
                   ("--duration 20 --seeds 1-3", "--duration 0.2 --seeds 1"),
                   ("--thresholds periodic=0.05,0.2 --duration 10", "--thresholds periodic=0.05,0.2 --duration 0.2"))
    shell(text, tmp_path)
    assert (tmp_path / "results" / "paper" / "pareto" / "pareto.csv").is_file()


@pytest.mark.slow
def test_sweep_from_python_runs_as_a_script(tmp_path):
    code = reduced(block("docs/sweeps.md", "from fmu_setm.sweep.grid import build_grid"),
                   ('seeds="1-5", duration_s=10.0', 'seeds="1", duration_s=0.2'))
    out = python(code, tmp_path).stdout
    ok, failed, skipped, updates = re.search(r"^(\d+) (\d+) (\d+) (\d+)$", out, re.M).groups()
    assert (ok, failed, skipped) == ("3", "0", "0"), out
    assert int(updates) > 0
    assert (tmp_path / "sweeps" / "k2" / "report.csv").is_file()


@pytest.mark.parametrize("doc, first", [k for k, (how, d) in SNIPPETS.items() if "synopsis" in d])
def test_synopsis_flags_are_the_commands(doc, first):
    text = block(doc, first)
    words = text.split()
    helped = subprocess.run([sys.executable, "-m", "fmu_setm", words[1], "--help"], capture_output=True,
                            text=True, check=True).stdout
    for flag in re.findall(r"--[a-z-]+", text):
        assert re.search(rf"{flag}\b", helped), (flag, words[1])


@pytest.mark.slow
def test_bench_block_reduced(tmp_path):
    text = reduced(block("docs/method.md", "fmu-setm bench paper-published --profile-s 5"),
                   ("--profile-s 5", "--profile-s 0.2"), ("--vehicles 4,16,64 --duration 3 --repeat 3",
                                                          "--vehicles 4,16 --duration 0.05 --repeat 1"))
    out = shell("\n".join(l.split("#")[0] for l in text.splitlines()), tmp_path).stdout
    assert "floor (plant FMUs through fmpy only)" in out, out
    assert re.search(r"^\s*16\s+\d", out, re.M), out          # the N = 16 row of --vehicles


# ---- the exported system --------------------------------------------------------------------------

@pytest.mark.slow
def test_fmi3_snippets(tmp_path):
    text = reduced(block("README.md", "fmu-setm export paper --out export --fmi 3"),
                   ("fmu-setm cosim export/fmi3 --log fmi3-bus.log", "fmu-setm cosim export/fmi3 --log fmi3-bus.log "
                                                                   "--stop-time 2"))
    shell("\n".join(l.split("#")[0] for l in text.splitlines()), tmp_path)
    assert (tmp_path / "fmi3-bus.log").stat().st_size > 0
    # the wiring file of two ECUs coupled directly, as printed, and its command
    (tmp_path / "direct.toml").write_text(block("README.md", "# direct.toml: two ECUs of the export") + "\n")
    out = shell(block("README.md", "fmu-setm cosim direct.toml").split("#")[0], tmp_path).stdout
    assert "500 steps to t = 0.5 s" in out and "frames sent per node: Leader" in out, out
    sent = [int(n) for n in re.findall(r"(?:Leader|Follower) (\d+)", out)]
    assert len(sent) == 2 and min(sent) > 0, out
    assert (tmp_path / "bus.log").read_text().count("\n") == sum(sent)     # every frame on the wire
    proc = python(block("README.md", "import logging\nimport fmpy"), tmp_path, "container.py")
    # only its own line: no "Input ... is not connected", no solver notes
    assert proc.stderr == "", proc.stderr
    sent, delivered = proc.stdout.split()
    assert int(sent) > 0 and int(float(delivered)) >= int(sent) - 4
    # the diagram's terminals and variables are the FMUs'
    import fmpy
    md = {n: {v.name for v in fmpy.read_model_description(str(tmp_path / "export" / "fmi3" / n)).modelVariables}
          for n in ("ECU_1.fmu", "CAN.fmu", "FmuSetmVehiclePlant.fmu")}
    for name in ("CAN.Tx_Data", "CAN.Tx_Clock", "CAN.Rx_Data", "CAN.Rx_Clock", "x_m", "vy_mps"):
        assert name in md["ECU_1.fmu"], name
    for name in ("Node1.Rx_Data", "Node1.Tx_Clock"):
        assert name in md["CAN.fmu"], name
    assert {"force_x_cmd_n", "force_y_cmd_n"} <= md["FmuSetmVehiclePlant.fmu"] or \
        any("force" in v for v in md["FmuSetmVehiclePlant.fmu"])


# ---- the library ----------------------------------------------------------------------------------

@pytest.mark.slow
def test_library_snippet(tmp_path):
    code = reduced(block("README.md", "import fmu_setm"),
                   ("import fmu_setm\n", "import dataclasses\nimport fmu_setm\n"
                                         'paper = dataclasses.replace(fmu_setm.load_scenario("paper"), duration_s=1.0)\n'),
                   ('fmu_setm.run("paper",', "fmu_setm.run(paper,"),
                   ('fmu_setm.compare("paper")', 'fmu_setm.compare(paper, modes=["dynamic"])'),
                   ("stop_time_s=10.0", "stop_time_s=1.0"))
    tables = block("README.md", "trace = fmu_setm.read_trace")
    python(code + "\n" + tables + "\nprint(summary['vehicles'][0]['control_updates'], len(result['AV1.x_m']))\n"
           "assert trace.xs('events', axis=1, level='variable').sum().tolist() == "
           "[v['control_updates'] for v in summary['vehicles']]\n"
           "assert len(steps) == len(result['AV1.x_m'])", tmp_path)
    assert (tmp_path / "results" / "paper" / "summary.json").is_file()
    assert (tmp_path / "export" / "paper.ssp").is_file()


@pytest.mark.slow
def test_library_reference_snippet(tmp_path):
    code = reduced(block("docs/library.md", "import fmu_setm\n\nsummary = fmu_setm.run("),
                   ("import fmu_setm\n", "import dataclasses\nimport fmu_setm\n"
                                         'paper = dataclasses.replace(fmu_setm.load_scenario("paper"), duration_s=3.0)\n'),
                   ('fmu_setm.run("paper",', "fmu_setm.run(paper,"))
    out = python(code, tmp_path).stdout.split()
    # the settling time it prints is its summary's (the formation settles within 3 s)
    import json
    s = json.loads((tmp_path / "results" / "paper" / "summary.json").read_text())
    assert 0 < s["formation"]["settling_time_s"] < 3.0 and out == [repr(s["formation"]["settling_time_s"])], out


def test_layout_lists_paths_that_exist():
    text = block("README.md", "models/              physics only")
    top = None
    for line in text.splitlines():
        name = line.split()[0] if line.strip() else ""
        if not line.startswith(" ") and name:
            top = name if name.endswith("/") else None
            if "/" in name and not name.endswith("/"):
                assert (ROOT / name).exists(), name
            elif top:
                assert (ROOT / top).is_dir(), top
        elif line.startswith("  ") and not line.startswith("   ") and top and name:
            assert (ROOT / top / name).exists(), top + name


def test_the_equations_are_the_laws_terms():
    text = block("docs/method.md", "z1_i = sum_j a_ij")
    for term in ("z1_i", "z2_i", "u_i", "W_i'", "fire when"):
        assert term in text


# ---- docs/stress.md ---------------------------------------------------------------------------------

def test_vehicle_fragment_keys_are_a_vehicle_tables():
    import dataclasses
    from fmu_setm.scenario.model import VehicleConfig
    table = tomllib.loads(block("docs/stress.md", "[[vehicles]]"))["vehicles"][0]
    fields = {f.name for f in dataclasses.fields(VehicleConfig)}
    assert set(table) <= fields, set(table) - fields
    assert table["plant_mass_kg"] == pytest.approx(1.2 * table["mass_kg"])   # "20 % heavier"


def test_the_feasibility_error_line_is_what_scenario_check_prints(tmp_path):
    """The case the line describes: stress-cutin with AV4 0.3 m above the lower spacing
    bound behind AV3, closing at 3 m/s."""
    line = block("docs/stress.md", "fmu-setm: error: vehicles[3]")
    shell("fmu-setm scenario show stress-cutin > cutin.toml", tmp_path)
    toml = (tmp_path / "cutin.toml").read_text()
    toml = reduced(toml, ("initial_deviation_m = [1.1, 0.0]", "initial_deviation_m = [1.6, 0.0]"),
                   ("initial_speed_deviation_mps = [2.5, 0.0]", "initial_speed_deviation_mps = [3.0, 0.0]"))
    (tmp_path / "cutin.toml").write_text(toml)
    proc = subprocess.run([sys.executable, "-m", "fmu_setm", "scenario", "check", "cutin.toml"], cwd=tmp_path,
                          capture_output=True, text=True)
    assert proc.returncode == 2
    # as printed, wrapped to the terminal's width or not
    assert proc.stderr.split() == line.split()
