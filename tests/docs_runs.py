"""The runs that tests/test_snippets.py (the docs' code blocks, run as printed) and
tests/test_docs_numbers.py (the numbers the docs state about them) share: each is made
once per test process. Both modules carry the xdist_group GROUP, so with `--dist
loadgroup` one worker runs all of them and makes each run once."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GROUP = "docs-runs"
# docs/scenario.md and docs/library.md are generated (tests/test_reference.py keeps them current)
DOCS = ("README.md", "docs/method.md", "docs/stress.md", "docs/sweeps.md", "docs/scenario.md", "docs/library.md")

_MADE: dict = {}


def once(key, make):
    """make()'s result, made at the first call for key in this process."""
    if key not in _MADE:
        _MADE[key] = make()
    return _MADE[key]


def blocks(doc: str) -> list[tuple[int, str]]:
    """(line number, text) of every code block of doc (a path under the checkout): fenced
    blocks, and indented ones (four spaces, after a blank line), dedented."""
    lines = (ROOT / doc).read_text(encoding="utf-8").split("\n")
    out, i = [], 0
    while i < len(lines):
        if lines[i].startswith("```"):
            j = i + 1
            while not lines[j].startswith("```"):
                j += 1
            out.append((i + 1, "\n".join(lines[i + 1:j])))
            i = j + 1
        elif lines[i].startswith("    ") and lines[i].strip() and (i == 0 or not lines[i - 1].strip()):
            j = i
            while j < len(lines) and (lines[j].startswith("    ") or not lines[j].strip()):
                j += 1
            while not lines[j - 1].strip():
                j -= 1
            out.append((i + 1, "\n".join(line[4:] for line in lines[i:j])))
            i = j
        else:
            i += 1
    return out


def block(doc: str, start: str) -> str:
    """The one code block of doc that starts with start (where several do, the one whose
    first line is start's)."""
    found = [text for _, text in blocks(doc) if text.startswith(start)]
    if len(found) > 1:
        found = [text for text in found if text.split("\n", 1)[0] == start.split("\n", 1)[0]]
    assert len(found) == 1, (doc, start, len(found))
    return found[0]


def env() -> dict:
    """The environment a snippet runs in: the simulated bus (no CAN_* of the caller's),
    no bus log named by the environment, no terminal."""
    e = {k: v for k, v in os.environ.items() if not k.startswith("CAN_") and k != "FMU_SETM_BUS_LOG"}
    e["PYTHONUNBUFFERED"] = "1"
    return e


def shell(text: str, cwd: Path, timeout_s: float = 900) -> subprocess.CompletedProcess:
    """text run by bash in cwd (stops at the first failing command; a pipeline's status is
    its last command's, as on a terminal: `... | head` is fine)."""
    proc = subprocess.run(["bash", "-e", "-c", text], cwd=cwd, env=env(), capture_output=True, text=True,
                          timeout=timeout_s)
    assert proc.returncode == 0, f"{text}\n--- exit {proc.returncode}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


def python(code: str, cwd: Path, name: str = "snippet.py", timeout_s: float = 900) -> subprocess.CompletedProcess:
    """code written to cwd/name and run as a script (its own __main__, as a user runs it)."""
    (cwd / name).write_text(code + "\n", encoding="utf-8")
    proc = subprocess.run([sys.executable, name], cwd=cwd, env=env(), capture_output=True, text=True,
                          timeout=timeout_s)
    assert proc.returncode == 0, f"{code}\n--- exit {proc.returncode}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


def reduced(text: str, *replacements: tuple[str, str]) -> str:
    """text with each (old, new) replaced; each old must be there (a changed snippet fails
    here rather than run unreduced)."""
    for old, new in replacements:
        assert old in text, (old, text)
        text = text.replace(old, new)
    return text


def frames(log: Path) -> list[tuple]:
    import can
    return [(round(m.timestamp, 6), m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(log))]


# ---- the shared runs ---------------------------------------------------------------------------

def readme_run(tmp_path_factory) -> Path:
    """The README's first command, `fmu-setm run` (the package is installed already), in
    a folder of its own: that folder (results/paper/ in it)."""
    def make():
        d = tmp_path_factory.mktemp("readme-run")
        cmd = reduced(block("README.md", "python3 -m pip install . && fmu-setm run"),
                      ("python3 -m pip install . && ", ""))
        proc = shell(cmd, d)
        (d / "stdout.txt").write_text(proc.stdout)
        return d
    return once("readme_run", make)


MASTERS_STOP_S = 5.0


def exported_masters(tmp_path_factory) -> dict:
    """`fmu-setm export paper --out export` as the README prints it, then the exported
    system for MASTERS_STOP_S (the README's "What agrees with what") under this package's
    master in both orders (`fmu-setm cosim`), the README's fmpy and libcosim snippets
    (their 10 s cut to 5 s, 10_000 steps to 5_000) and in process: each bus log's frames,
    and what each command or snippet printed."""
    def make():
        import dataclasses
        from fmu_setm.scenario import load_scenario
        from fmu_setm.sim.run import run_scenario
        d = tmp_path_factory.mktemp("readme-export")
        shell(block("README.md", "fmu-setm export paper --out export"), d)
        log = d / "export" / "bus.log"
        out = {"dir": d, "frames": {}, "stdout": {}}
        for order in ("gauss-seidel", "jacobi"):
            proc = shell(f"fmu-setm cosim export/paper.ssp --stop-time {MASTERS_STOP_S:g} --order {order}", d)
            out["frames"][order], out["stdout"][order] = frames(log), proc.stdout
            log.unlink()
        stop = f"stop_time={MASTERS_STOP_S:.1f}"
        fmpy_code = reduced(block("README.md", "import os\nfrom fmpy.ssp"), ("stop_time=10.0", stop))
        out["stdout"]["fmpy"] = python(fmpy_code, d, "fmpy_snippet.py").stdout
        out["frames"]["fmpy"] = frames(log)
        log.unlink()
        steps = f"ex.step({int(MASTERS_STOP_S * 1000):_})"
        osp_code = reduced(block("README.md", "from libcosimpy.CosimLogging"), ("ex.step(10_000)", steps))
        out["stdout"]["libcosim"] = python(osp_code, d, "libcosim_snippet.py").stdout
        out["frames"]["libcosim"] = frames(log)
        report = log.with_suffix(".security.json")
        out["libcosim_report"] = report.is_file() and json.loads(report.read_text())
        log.unlink()
        sc = dataclasses.replace(load_scenario("paper"), duration_s=MASTERS_STOP_S)
        run_scenario(sc, d / "inproc")
        out["frames"]["inproc"] = frames(d / "inproc" / "bus.log")
        return out
    return once("exported_masters", make)


def published_run(tmp_path_factory):
    """`fmu-setm run paper-published` in process, figures off: (its summary, the run's
    record)."""
    def make():
        from fmu_setm.results.summary import summarize
        from fmu_setm.scenario import load_scenario
        from fmu_setm.sim.run import run_scenario
        r = run_scenario(load_scenario("paper-published"), tmp_path_factory.mktemp("published"))
        return summarize(r), r
    return once("published_run", make)


def groups(text: str, pattern: str) -> tuple[str, ...]:
    """The groups of the one match of pattern in text; a space in pattern matches any run
    of whitespace, so a rewrapped line still matches."""
    flexible = pattern.replace(" ", r"\s+")
    found = list(re.finditer(flexible, text))
    assert len(found) == 1, (pattern, [m.group(0) for m in found])
    return found[0].groups()


def number(text: str, pattern: str) -> str:
    """The first group of the one match of pattern in text (see groups)."""
    return groups(text, pattern)[0]
