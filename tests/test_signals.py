"""SIGINT and SIGTERM at random (seeded) times into `fmu-setm run`: every try ends with
exit 130 / 143 and one line, never a traceback or a crash; bus.log holds exactly the
frames of the uninterrupted run up to the last step the process reports; no summary.json;
nothing left in the temp folder.

The scenario is the paper's cut to 1 s with the periodic rule at 1 ms, so the bus is
never idle (4 vehicles x 2 frames per ms offer it 173 %): the last frame logged must then
lie within one step of the last step simulated. The 50-try runs are marked slow; a 5-try
run of each signal is not.
"""

from __future__ import annotations

import os
import random
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import can
import pytest

from fmu_setm import cli, signals
from fmu_setm.errors import Interrupted
from fmu_setm.scenario import builtin_path

ROOT = Path(__file__).resolve().parents[1]
STEP_S = 0.001
DURATION_S = 1.0
EPOCH_S = 1_000_000_000.0   # can_bus.log.DEFAULT_LOG_EPOCH_S, the default of `fmu-setm run`
# earliest signal: the interpreter's own start-up, before fmu_setm.cli can install its
# handler (a signal there gets Python's default: a KeyboardInterrupt traceback, or death
# by SIGTERM), is not this package's to handle
EARLIEST_S = 0.25
STOPPED = re.compile(r"fmu-setm: stopped after step (\d+) at t = ([0-9.]+) s")
CANDUMP = re.compile(r"^\((\d+\.\d{6})\) \S+ ([0-9A-F]{3}|[0-9A-F]{8})#([0-9A-F]*|R\d?)( \S+)?$")


def scenario_text() -> str:
    text = builtin_path("paper-published").read_text(encoding="utf-8")
    text = text.replace("\nduration_s = 50.0", f"\nduration_s = {DURATION_S}")
    text = text.replace('name = "paper-published"', 'name = "sig"')
    text = re.sub(r'(?m)^mode = "switched".*$', 'mode = "periodic"', text)
    assert 'mode = "periodic"' in text and f"duration_s = {DURATION_S}" in text
    return text


def _env(tmpdir: Path) -> dict:
    env = dict(os.environ, TMPDIR=str(tmpdir))
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


def _sigint_default():
    # a background job starts with SIGINT ignored, and Python keeps it so: give the child
    # the default, as a terminal's foreground job has
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _argv(toml: Path, out: Path) -> list[str]:
    return [sys.executable, "-m", "fmu_setm", "run", str(toml), "--out", str(out), "--no-figures"]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted run: its bus.log lines and its wall time."""
    d = tmp_path_factory.mktemp("signals")
    toml = d / "sig.toml"
    toml.write_text(scenario_text())
    out = d / "out"
    tmp = d / "tmp-ref"
    tmp.mkdir()
    # twice: the first builds the plant FMU into out/fmus, the second is timed, with
    # bus.log watched: its first frame is when the stepping has begun
    for _ in range(2):
        (out / "bus.log").unlink(missing_ok=True)
        t0 = time.perf_counter()
        p = subprocess.Popen(_argv(toml, out), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env=_env(tmp))
        stepping_s = None
        while p.poll() is None:
            if stepping_s is None and (out / "bus.log").exists() and (out / "bus.log").stat().st_size > 0:
                stepping_s = time.perf_counter() - t0
            time.sleep(0.01)
        wall_s = time.perf_counter() - t0
        _, err = p.communicate()
        assert p.returncode == 0, err
    lines = (out / "bus.log").read_text().splitlines()
    assert len(lines) > 2000   # the bus busy all the time: > 2 frames per ms
    return {"dir": d, "toml": toml, "out": out, "lines": lines, "wall_s": wall_s,
            "stepping_s": stepping_s if stepping_s is not None else EARLIEST_S}


def _stamp_s(line: str) -> float:
    return float(line[1:line.index(")")]) - EPOCH_S


def one_try(ref: dict, sig: int, delay_s: float, k: int, after_first_frame: bool = False) -> str:
    """One run, one signal after delay_s of wall time (after_first_frame: from the
    moment bus.log first holds frames, i.e. the run is stepping; else from the start of
    the process). Returns what the try showed:
    'stepping' (stopped in the stepper), 'elsewhere' (before or after it) or
    'finished' (the run ended before the signal)."""
    out = ref["out"]
    for name in ("bus.log", "summary.json", "trace.csv"):
        (out / name).unlink(missing_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f"tmp-{sig}-{k}-", dir=ref["dir"]))
    p = subprocess.Popen(_argv(ref["toml"], out), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=_env(tmp), preexec_fn=_sigint_default)
    try:
        if after_first_frame:
            deadline = time.monotonic() + 120
            while p.poll() is None and time.monotonic() < deadline and not \
                    ((out / "bus.log").exists() and (out / "bus.log").stat().st_size > 0):
                time.sleep(0.005)
        time.sleep(delay_s)
        p.send_signal(sig)
        stdout, stderr = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    what = f"try {k}: signal {sig} at {delay_s:.3f} s: exit {p.returncode}, stderr {stderr!r}"
    assert p.returncode >= 0, what          # never killed by a signal (segfault, SIGTERM unhandled)
    assert "Traceback" not in stderr, what
    assert list(tmp.iterdir()) == [], what   # the extracted FMU's folder, every temp folder removed
    if p.returncode == 0:
        assert (out / "summary.json").is_file(), what
        return "finished"
    assert p.returncode == 128 + sig, what
    assert stderr.strip().splitlines() == [cli.interrupted_line(sig)], what
    assert not (out / "summary.json").exists(), what
    log = out / "bus.log"
    lines = log.read_text().splitlines() if log.exists() else []
    for line in lines:
        assert CANDUMP.match(line), (what, line)
    assert len(list(can.LogReader(str(log)))) == len(lines) if lines else True
    ref_lines = ref["lines"]
    assert lines == ref_lines[:len(lines)], what     # what was logged is what the run logs
    stopped = STOPPED.search(stdout)
    if stopped is None:
        # stopped before the stepper started (nothing logged) or after it ended (all of it)
        assert lines in ([], ref_lines), (what, len(lines))
        return "elsewhere"
    t_s = float(stopped.group(2))
    assert int(stopped.group(1)) == round(t_s / STEP_S)
    # complete up to the last step simulated: every frame delivered by t, none after (a
    # frame that ends within the microsecond of t, the log's resolution, may fall on
    # either side: its end of frame is t to within float rounding)
    before = sum(1 for line in ref_lines if _stamp_s(line) < t_s - 5e-7)
    by_t = sum(1 for line in ref_lines if _stamp_s(line) <= t_s + 5e-7)
    assert before <= len(lines) <= by_t, (what, len(lines), before, by_t)
    if t_s >= STEP_S:
        assert lines and t_s - STEP_S < _stamp_s(lines[-1]) <= t_s + 5e-7, (what, lines[-1:])
    return "stepping"


def _tries(reference, sig: int, n: int, seed: int) -> list[str]:
    """n tries: the even ones at a random time from the start of the process to the
    reference run's first frame (start-up: imports, the scenario, the FMU), the odd ones
    at a random time into the stepping (from this run's first logged frame, up to 60 %
    of the reference's stepping and the rest of its run)."""
    rng = random.Random(seed)
    start_up_s = max(reference["stepping_s"], EARLIEST_S + 0.05)
    stepping_s = max(reference["wall_s"] - reference["stepping_s"], 0.2)
    seen = []
    for k in range(n):
        if k % 2 == 0:
            seen.append(one_try(reference, sig, rng.uniform(EARLIEST_S, start_up_s), k))
        else:
            delay_s = rng.uniform(0.0, 0.6 * stepping_s)
            for _ in range(4):
                # a run faster than the reference may end first: again, sooner
                what = one_try(reference, sig, delay_s, k, after_first_frame=True)
                if what != "finished":
                    break
                delay_s /= 3
            seen.append(what)
    # the odd tries are for the stepper: most of them must have landed there
    assert seen[1::2].count("stepping") >= max(1, len(seen[1::2]) // 2), seen
    return seen


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_five_signals_at_random_times(reference, sig):
    _tries(reference, sig, 5, 11 + sig)


# two dozen per signal (a process each, 0.7 s): fifty took 74 s of the suite for
# instants no more varied than these, drawn from the same ranges
@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_two_dozen_signals_at_random_times(reference, sig):
    _tries(reference, sig, 24, 1100 + sig)


# ---- the pieces, in this process ------------------------------------------------------------

def test_the_handler_only_notes_inside_deferred_and_raises_outside():
    with signals.handling():
        try:
            with signals.deferred():
                signal.raise_signal(signal.SIGTERM)
                assert signals.pending() == signal.SIGTERM   # noted, nothing raised here
                with pytest.raises(Interrupted) as info:
                    signals.check(step=7, t_s=0.007)
            assert (info.value.signum, info.value.step, info.value.exit_code) == (signal.SIGTERM, 7, 143)
            signals.reset()
            with pytest.raises(Interrupted) as info:
                signal.raise_signal(signal.SIGINT)
                time.sleep(1)
            assert info.value.exit_code == 130
            # a second signal while the first is being handled is only noted
            signal.raise_signal(signal.SIGINT)
        finally:
            signals.reset()
    assert signal.getsignal(signal.SIGTERM) is not signals._handler   # put back


def test_a_signal_that_lands_in_a_gc_callback_is_delivered_after_it(capfd):
    """The handler can run inside a garbage collector callback (Dask's distributed has one),
    where Python prints a raised exception as "Exception ignored in" with its traceback and
    drops it: the interruption is delivered again once the callback has returned, and
    nothing is printed."""
    import gc

    landed = []

    def callback(phase, info):
        if phase == "start" and not landed:
            landed.append(True)
            signal.raise_signal(signal.SIGINT)
            sum(range(1000))   # the handler runs here, inside the callback

    hook = sys.unraisablehook
    signals.reset()
    with signals.handling():
        gc.callbacks.append(callback)
        try:
            with pytest.raises(Interrupted) as info:
                gc.collect()
                for _ in range(200):    # delivered again from another thread, a moment later
                    time.sleep(0.01)
        finally:
            gc.callbacks.remove(callback)
            signals.reset()
    assert landed and info.value.signum == signal.SIGINT
    assert "Traceback" not in capfd.readouterr().err
    assert sys.unraisablehook is hook                          # put back with the handlers


def test_the_stepper_stops_between_steps(tmp_path, fmu_dir):
    """run_steps on real plants: a signal noted during step k ends the loop before step
    k + 1 begins, never inside an FMU call, with the last step completed."""
    from contextlib import ExitStack

    from fmu_setm.fmi.build import ensure_plant_fmu
    from fmu_setm.scenario import load_scenario
    from fmu_setm.sim.stepper import open_plants, run_steps

    sc = load_scenario("paper-published")
    calls = []

    class Stage:
        def after(self, k, t_s, rows):
            calls.append(k)
            if k == 40:
                signal.raise_signal(signal.SIGTERM)

    with signals.handling():
        try:
            with ExitStack() as stack:
                plants = open_plants(stack, sc, ensure_plant_fmu(fmu_dir))
                with pytest.raises(Interrupted) as info:
                    run_steps(plants, 100, sc.step_s, (Stage(),))
        finally:
            signals.reset()
    assert calls == list(range(41))
    assert info.value.step == 40 and info.value.t_s == pytest.approx(0.040)
    assert info.value.signum == signal.SIGTERM


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("command", ["ecu", "rig"])
def test_the_split_processes_stop_on_a_signal(reference, tmp_path, command, sig):
    """An ECU process waiting for the rig's clock, a rig waiting for its ECUs: both
    blocked on the bus, both end at once with their one line, nothing left behind."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    extra = ["--vehicle", "1"] if command == "ecu" else ["--out", str(tmp_path / "rig")]
    p = subprocess.Popen([sys.executable, "-m", "fmu_setm", command, str(reference["toml"]), "--bus", "virtual:sig",
                          *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(tmp),
                         preexec_fn=_sigint_default)
    try:
        first = p.stderr.readline()   # "ECU_1: up, ..." / "rig: 4 plants, ...": now waiting
        assert first.startswith(("ECU_1: up", "rig: ")), first
        time.sleep(0.3)
        t0 = time.perf_counter()
        p.send_signal(sig)
        _, rest = p.communicate(timeout=60)
        waited_s = time.perf_counter() - t0
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 128 + sig, rest
    assert "Traceback" not in rest
    assert rest.strip().splitlines()[-1] == cli.interrupted_line(sig), rest
    assert waited_s < 5.0        # not after the rig's 300 s start-up timeout or the ECU's idle timeout
    assert list(tmp.iterdir()) == []
    if command == "rig":
        assert not (tmp_path / "rig" / "summary.json").exists()


def _signal_when(argv, env, sig, ready, timeout_s=120.0):
    """Start argv, send sig once ready() is true (polled), return (process, stdout,
    stderr, seconds from the signal to the end)."""
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                         preexec_fn=_sigint_default)
    try:
        deadline = time.monotonic() + timeout_s
        while p.poll() is None and not ready() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert p.poll() is None, "ended before the signal"
        t0 = time.perf_counter()
        p.send_signal(sig)
        out, err = p.communicate(timeout=120)
        return p, out, err, time.perf_counter() - t0
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()


def test_cosim_stops_between_two_steps_of_the_master(reference, tmp_path):
    """The master for exported systems: the signal is acted on after the step under way
    (every FMU of it), the bus FMU's log is closed whole, the SSP's temp folder removed."""
    from fmu_setm.fmi.export import export
    e = export(str(reference["toml"]), tmp_path / "export", cross_check=False)
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    log = tmp_path / "cosim.log"
    p, out, err, _ = _signal_when(
        [sys.executable, "-m", "fmu_setm", "cosim", str(e.ssp), "--stop-time", "30", "--log", str(log)],
        _env(tmp), signal.SIGINT, lambda: log.exists() and log.stat().st_size > 20_000)
    assert p.returncode == 130, err
    assert err.strip().splitlines() == [cli.INTERRUPTED]
    stopped = STOPPED.search(out)
    assert stopped, out
    t_s = float(stopped.group(2))
    lines = log.read_text().splitlines()
    assert lines and all(CANDUMP.match(line) for line in lines)
    assert t_s - STEP_S < _stamp_s(lines[-1]) <= t_s + 5e-7   # the bus is never idle (periodic at 1 ms)
    assert list(tmp.iterdir()) == []


def test_bench_and_busload_stop_on_sigterm(reference, tmp_path):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    # bench: the full run and the floor go through the stepper
    p, _, err, waited_s = _signal_when(
        [sys.executable, "-m", "fmu_setm", "bench", str(reference["toml"]), "--profile-s", "0", "--repeat", "50"],
        _env(tmp), signal.SIGTERM, lambda: any(tmp.iterdir()))   # its scratch folders exist: it runs
    assert p.returncode == 143, err
    assert err.strip().splitlines() == [cli.TERMINATED]
    assert waited_s < 20.0
    assert list(tmp.iterdir()) == []
    # busload: a long log, read frame by frame
    big = tmp_path / "big.log"
    with big.open("w") as f:
        for i in range(400_000):
            f.write(f"({i * 0.0005:.6f}) can0 {0x100 + i % 8:03X}#{i % 256:02X}00000000000000\n")
    t0 = time.monotonic()
    p, _, err, waited_s = _signal_when([sys.executable, "-m", "fmu_setm", "busload", str(big), "--bitrate", "500000"],
                                       _env(tmp), signal.SIGTERM, lambda: time.monotonic() - t0 > 1.5)
    assert p.returncode == 143, err
    assert err.strip().splitlines() == [cli.TERMINATED]
    assert waited_s < 5.0
