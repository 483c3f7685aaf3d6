"""The command line in a terminal: every table fits 100 columns, `fmu-setm` alone prints
its usage, `--version`, progress bars (tqdm) that draw their 100 % line once and stay
quiet off a terminal, progress while the figures are written."""

import dataclasses
import io
import re
import subprocess
import sys

import pytest

import fmu_setm
from fmu_setm import api, cli
from fmu_setm.cli import compare as compare_cli
from fmu_setm.cli import run as run_cli
from fmu_setm.cli.progress import ProgressBar
from fmu_setm.cli.table import WIDTH, widest
from fmu_setm.results.baseline import CANDIDATE_PERIODS_S, baseline_search, candidate
from fmu_setm.results.compare import comparison, headline
from fmu_setm.results.plots import FIGURES
from fmu_setm.scenario import builtin_path, load_scenario

from cli_text import assert_fits

SCENARIOS = ("paper", "platoon16")


def _short(name, duration_s=0.5, **trigger):
    sc = load_scenario(name)
    return dataclasses.replace(sc, duration_s=duration_s, trigger=dataclasses.replace(sc.trigger, **trigger))


@pytest.fixture(scope="module", params=SCENARIOS)
def summaries(request, tmp_path_factory, fmu_dir):
    """(switched, periodic) summaries of a short run of the scenario."""
    out = tmp_path_factory.mktemp(request.param)
    switched = api.run(_short(request.param), out / "switched", figures=False, fmu_dir=fmu_dir)
    periodic = api.run(_short(request.param, mode="periodic"), out / "periodic", figures=False, fmu_dir=fmu_dir)
    return switched, periodic


def _fits(text):
    assert widest(text) <= WIDTH, "\n".join(line for line in text.splitlines() if len(line) > WIDTH)


# ---- every table within 100 columns -----------------------------------------------------------

def test_run_table_fits_100_columns(summaries):
    for s in summaries:
        text = run_cli.report(s)
        _fits(text)
        assert all(v["name"] in text for v in s["vehicles"])


def test_run_table_says_which_reduction_is_which(summaries):
    s = summaries[0]
    text = run_cli.report(s)
    words = " ".join(text.split())   # the notes wrap
    assert "reduction vs 1 kHz %" in text
    base = s["baseline_period_s"]
    if base != 0.001:
        assert f"vs {1000 * base:g} ms periodic %" in text
        assert "the slowest periodic rate that settles on this bus" in words
    else:
        assert "no slower periodic baseline" in words
    for v in s["vehicles"]:
        expect = round(100.0 * (1.0 - v["control_updates"] / s["baseline_updates"]), 2)
        assert v["reduction_vs_baseline_pct"] == expect
    assert s["baseline_updates"] == max(round(s["duration_s"] / base), 1)


def test_run_table_prints_both_reductions_with_a_slower_baseline(summaries):
    s = dict(summaries[0])
    s["baseline_period_s"], s["baseline_updates"] = 0.02, 25
    s["vehicles"] = [dict(v, reduction_vs_baseline_pct=-123.45) for v in s["vehicles"]]
    text = run_cli.report(s)
    _fits(text)
    assert "reduction vs 1 kHz %" in text and "vs 20 ms periodic %" in text and "-123.450" in text
    assert "the slowest periodic rate that settles on this bus" in " ".join(text.split())


def test_compare_table_fits_100_columns(summaries):
    switched, periodic = summaries
    rows = {m: headline(periodic if m == "periodic" else switched) for m in api.COMPARE_MODES}
    text = compare_cli.report(comparison(switched["scenario"], rows))
    _fits(text)
    assert "periodic baseline at" in text and "paper's claim" in " ".join(text.split())


def test_compare_table_fits_with_the_full_paper_run_s_numbers():
    """The widest numbers of the 50 s paper run: 50,000 updates per vehicle at 1 kHz."""
    row = {"updates": 200000, "updates_per_vehicle": [50000] * 4, "frames": 199999, "integrated_error_m_s": 123.456,
           "settling_time_s": float("inf"), "final_error_m": 12.3456, "peak_accel_mps2": 12.345, "violations": 49999,
           "bitrate_bps": 500000, "offered_load_pct": 173.123, "load_pct_mean": 99.999, "load_pct_peak_10ms": 101.4,
           "latency_s": {"min": 0.0002, "mean": 0.03, "p99": 0.03705, "max": 1.23717, "n": 9}, "drops": 1999999,
           "max_error_m": 12.345, "rta": None}
    _fits(compare_cli.report(comparison("paper", {m: row for m in api.COMPARE_MODES})))


def test_find_baseline_table_fits_100_columns():
    rows = [candidate(p, {"updates": int(200 / p), "settling_time_s": 12.3 if p > 0.002 else float("inf"),
                          "violations": 0, "offered_load_pct": 0.173 / p})
            for p in CANDIDATE_PERIODS_S]
    res = baseline_search("paper", 50.0, 500000, rows)
    text = compare_cli.baseline_report(res)
    _fits(text)
    assert res["baseline_period_s"] == max(CANDIDATE_PERIODS_S)
    assert f"baseline_period_s = {max(CANDIDATE_PERIODS_S):g}" in text


# ---- usage and version ------------------------------------------------------------------------

def _cli(*args):
    return subprocess.run([sys.executable, "-m", "fmu_setm", *args], capture_output=True, text=True, timeout=120)


def test_no_arguments_prints_the_usage_and_exits_2():
    """A usage error (argparse's convention: exit 2): the whole usage, every command, on stderr."""
    proc = _cli()
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert proc.stderr.startswith("usage: fmu-setm")
    for command in ("run", "compare", "stress", "scenario", "export", "busload"):
        assert re.search(rf"^\s+{command}\s", proc.stderr, re.M), command
    assert cli.main([]) == 2


def test_version():
    proc = _cli("--version")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"fmu-setm {fmu_setm.__version__}"


# ---- progress bars ----------------------------------------------------------------------------

class FakeTty(io.StringIO):
    def isatty(self):
        return True


def _drawn(text):
    """The states a terminal showed: each carriage return or newline starts one."""
    return [part for part in re.split(r"[\r\n]", text) if part.strip()]


def test_progress_bar_draws_its_100_percent_line_once():
    stream = FakeTty()
    bar = ProgressBar("run paper", stream=stream)
    for k in range(0, 1001, 5):
        bar(k, 1000)
    bar(1000, 1000)       # a run reports its last step twice: the stepper and the end of the run
    bar(1000, 1000)
    text = stream.getvalue()
    assert text.count("100%") == 1, text
    assert text.endswith("\n") and text.count("\n") == 1
    assert all(len(line) <= WIDTH for line in _drawn(text))
    assert "run paper" in _drawn(text)[-1] and "1000/1000" in _drawn(text)[-1]


def test_progress_bar_is_quiet_off_a_terminal():
    stream = io.StringIO()
    bar = ProgressBar("run paper", stream=stream)
    for k in range(0, 11):
        bar(k, 10)
    assert stream.getvalue() == "" and not bar.enabled


def test_figure_progress_is_reported_after_each_figure(tmp_path, fmu_dir):
    calls = []
    stream = FakeTty()
    bar = ProgressBar("figures", stream=stream, unit="fig")

    def progress(done, total):
        calls.append((done, total))
        bar(done, total)

    s = api.run(_short("paper", 0.3), tmp_path, fmu_dir=fmu_dir, figures_progress=progress)
    assert len(calls) == len(s["figures"]) == len(FIGURES)
    assert calls == [(k, len(FIGURES)) for k in range(1, len(FIGURES) + 1)]
    assert stream.getvalue().count("100%") == 1


def test_the_summary_is_known_before_the_figures_and_written_after_them(tmp_path, fmu_dir):
    """api.run hands the summary to on_summary while the figures are being drawn (the
    command line prints its table there, not after seconds of drawing; the figures'
    progress is reported only after it) and writes summary.json only after the last
    figure, with their list: a summary.json on disk means a whole result."""
    seen = {}

    def on_summary(s):
        seen["figures_on_disk"] = sorted(p.name for p in tmp_path.glob("*.png"))
        seen["summary_on_disk"] = (tmp_path / "summary.json").exists()
        seen["vehicles"] = len(s["vehicles"])

    def progress(done, total):
        seen.setdefault("first_figure_after_summary", "vehicles" in seen)

    s = api.run(_short("paper", 0.3), tmp_path, fmu_dir=fmu_dir, on_summary=on_summary, figures_progress=progress)
    # drawn by other processes meanwhile: some may be on disk already, never summary.json
    assert set(seen["figures_on_disk"]) <= set(FIGURES)
    assert seen["summary_on_disk"] is False and seen["vehicles"] == 4
    assert seen["first_figure_after_summary"] is True
    assert len(s["figures"]) == len(FIGURES) and (tmp_path / "summary.json").exists()


def test_fmu_setm_run_prints_its_table_before_it_draws(tmp_path, fmu_dir):
    import shutil
    import subprocess
    import sys
    from fmu_setm.fmi.build import PLANT_FMU_NAME
    scenario = tmp_path / "short.toml"
    scenario.write_text(builtin_path("paper").read_text().replace("duration_s = 50.0", "duration_s = 0.3"))
    (tmp_path / "out" / "fmus").mkdir(parents=True)
    shutil.copyfile(fmu_dir / PLANT_FMU_NAME, tmp_path / "out" / "fmus" / PLANT_FMU_NAME)
    out = subprocess.run([sys.executable, "-m", "fmu_setm", "run", str(scenario), "--out", str(tmp_path / "out")],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    table = next(i for i, line in enumerate(lines) if line.startswith("vehicle"))
    drawing = next(i for i, line in enumerate(lines) if line.startswith("writing the figures"))
    wrote = next(i for i, line in enumerate(lines) if line.startswith("wrote "))
    # the folder's line wraps where the path is long
    assert table < drawing < wrote and "figures" in " ".join(lines[wrote:wrote + 2])
    assert_fits(out.stdout, out.stderr)
