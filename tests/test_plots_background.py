"""The figures drawn in the background (results.figure_job.start_figures): the same files as drawn in
this process, a figure that fails raises in wait(), a drawing process that dies is an
error and not a hang, and `fmu-setm run` says where the figures are drawn."""

import os
import signal
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_plots import synthetic_record  # noqa: E402

from fmu_setm.results import plots  # noqa: E402
from fmu_setm.results.figure_job import FIGURE_NAMES, start_figures  # noqa: E402
from fmu_setm.results.plots import FIGURES, write_figures  # noqa: E402

from cli_text import joined  # noqa: E402

pytestmark = pytest.mark.skipif("fork" not in __import__("multiprocessing").get_all_start_methods(),
                                reason="background figures need fork")


@pytest.fixture(scope="module")
def record():
    return synthetic_record("paper", 6.0, True)


def test_background_figures_are_the_files_drawn_in_process(record, tmp_path):
    serial, background = tmp_path / "serial", tmp_path / "background"
    serial.mkdir()
    background.mkdir()
    assert write_figures(record, serial) == list(FIGURES)
    seen = []
    job = start_figures(record, background, workers=2)
    assert job is not None and job.workers == 2
    names = job.wait(progress=lambda done, total: seen.append((done, total)))
    assert names == list(FIGURES)
    # progress counts figures, not drawing jobs (one job writes two files), up to all
    assert seen[-1] == (len(FIGURES), len(FIGURES))
    assert [d for d, _ in seen] == sorted(d for d, _ in seen)
    for name in FIGURES:
        assert (background / name).read_bytes() == (serial / name).read_bytes(), name


def test_the_job_knows_every_figure_and_drawing_job_of_plots():
    # figure_job imports no matplotlib, so it keeps its own list of them
    assert FIGURE_NAMES == tuple(FIGURES)
    from fmu_setm.results.figure_job import COST_ORDER
    assert sorted(COST_ORDER) == sorted(plots._DRAWERS)


def test_one_core_draws_in_this_process(record, tmp_path):
    assert start_figures(record, tmp_path, workers=1) is None


def test_a_figure_that_fails_raises_its_error_in_wait(record, tmp_path, monkeypatch):
    def broken(ctx, save):
        raise ValueError("fig5 cannot be drawn: no weights")

    monkeypatch.setitem(plots._DRAWERS, "fig5", broken)
    job = start_figures(record, tmp_path, workers=2)
    with pytest.raises(ValueError, match="fig5 cannot be drawn"):
        job.wait()
    job.close()


def test_a_drawing_process_that_dies_is_an_error_not_a_hang(record, tmp_path, monkeypatch):
    def dies(ctx, save):
        os.kill(os.getpid(), signal.SIGKILL)   # as the kernel's OOM killer leaves it: no exception, no result

    monkeypatch.setitem(plots._DRAWERS, "fig3", dies)
    job = start_figures(record, tmp_path, workers=2)
    with pytest.raises(RuntimeError, match="died.*incomplete.*--no-figures"):
        job.wait()
    job.close()


def test_run_prints_the_table_then_says_the_figures_are_drawn_in_the_background(tmp_path, capsys):
    from fmu_setm import cli
    from fmu_setm.scenario import builtin_path
    scenario = tmp_path / "short.toml"
    scenario.write_text(builtin_path("paper").read_text().replace("duration_s = 50.0", "duration_s = 2.0"))
    out = tmp_path / "out"
    assert cli.main(["run", str(scenario), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    table_at = text.index("formation:")
    # the line wraps at 100 columns where the folder's path is long
    line = next(x for x in joined(text) if x.startswith("writing the figures into"))
    workers = min(len(os.sched_getaffinity(0)), 7)
    if workers >= 2:
        assert f"in the background, {workers} processes" in line
    assert text.index("writing the figures into") > table_at
    assert sorted(p.name for p in out.glob("*.png")) == sorted(FIGURES)
    summary = (out / "summary.json").read_text()
    assert "figures_in_background" not in summary and "fig6_constraint_margins.png" in summary


def _run_until_the_figures_start(tmp_path):
    """`fmu-setm run` of a 3 s scenario, stopped reading at its line about the figures:
    (process, the pids of the processes drawing them, the output folder)."""
    import subprocess
    import time

    from fmu_setm.scenario import builtin_path
    scenario = tmp_path / "short.toml"
    scenario.write_text(builtin_path("paper").read_text().replace("duration_s = 50.0", "duration_s = 3.0"))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "fmu_setm", "run", str(scenario), "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for line in proc.stdout:
        if line.startswith("writing the figures"):
            break
    deadline = time.monotonic() + 10.0
    kids = []
    while not kids and time.monotonic() < deadline:
        kids = open(f"/proc/{proc.pid}/task/{proc.pid}/children").read().split()
    return proc, [int(k) for k in kids], out


def _gone(pids, timeout_s=10.0) -> bool:
    import time
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not any(os.path.exists(f"/proc/{pid}") and "State:\tZ" not in open(f"/proc/{pid}/status").read()
                   for pid in pids):
            return True
        time.sleep(0.05)
    return False


@pytest.mark.skipif(not sys.platform.startswith("linux") or len(os.sched_getaffinity(0)) < 2,
                    reason="background figures on a Linux machine with 2 cores or more")
def test_sigterm_while_figures_are_drawn_stops_the_drawing_processes_too(tmp_path):
    import signal
    proc, kids, out = _run_until_the_figures_start(tmp_path)
    assert len(kids) >= 2
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)   # ends: no worker holds stdout open
    assert proc.returncode == 143
    assert "incomplete (no summary.json)" in err
    assert _gone(kids)
    assert not (out / "summary.json").exists()


@pytest.mark.skipif(not sys.platform.startswith("linux") or len(os.sched_getaffinity(0)) < 2,
                    reason="background figures on a Linux machine with 2 cores or more")
def test_a_killed_run_leaves_no_drawing_process_behind(tmp_path):
    import signal
    proc, kids, out = _run_until_the_figures_start(tmp_path)
    assert len(kids) >= 2
    proc.send_signal(signal.SIGKILL)   # nothing of the parent runs: the kernel tells the workers
    proc.communicate(timeout=30)
    assert _gone(kids)
    assert not (out / "summary.json").exists()
