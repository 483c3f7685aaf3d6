"""Re-measure the tables of docs/method.md that take minutes of runs, and compare them
with the text: each table row read out of the page, each number measured again.

    python3 docs/measure.py seeds     # "Communication that pays": the default scenario, seeds 1 to 10
    python3 docs/measure.py stress    # the stress scenarios under the default rule
    python3 docs/measure.py compare   # Results: `fmu-setm compare paper-published`, every rule
    python3 docs/measure.py           # all three

Prints each row as the page has it and as measured, and exits 1 if any differs (0 if
none does). The shorter runs' numbers are checked by the test suite
(tests/test_docs_numbers.py)."""

from __future__ import annotations

import dataclasses
import re
import sys
import tempfile
from pathlib import Path

METHOD = Path(__file__).resolve().parent / "method.md"


def _run(scenario, out_dir: Path):
    from fmu_setm.results.summary import summarize
    from fmu_setm.sim.run import run_scenario
    scenario.validate()
    r = run_scenario(scenario, out_dir)
    return summarize(r), r


def _updates(s) -> str:
    return " / ".join(str(v["control_updates"]) for v in s["vehicles"])


def seeds_rows(work: Path) -> list[tuple[str, str]]:
    """(the page's row, the measured row) per seed of the ten-seed table."""
    from fmu_setm.scenario import load_scenario
    text = METHOD.read_text(encoding="utf-8")
    rows = re.findall(r"^\| (\d+) \| (\d+(?: / \d+)+) \| .*\|$", text, re.M)
    out, runs = [], []
    for seed, _ in rows:
        sc = dataclasses.replace(load_scenario("paper"), seed=int(seed))
        s, r = _run(sc, work / f"seed{seed}")
        runs.append((s, r))
        f = s["formation"]
        measured = (f"| {seed} | {_updates(s)} | {max(v['frames_sent'] for v in s['vehicles'])} | "
                    f"{f['settling_time_s']:.3f} | {f['final_error_m']:.3f} | {f['rms_error_after_settling_m']:.3f} |")
        page = re.search(rf"^\| {seed} \| \d+(?: / \d+)+ \| .*\|$", text, re.M).group(0)
        out.append((page, measured))
    # the sentence under the table, over all seeds
    page = " ".join(re.search(r"Against the targets: .*?after 3 s\.", text, re.S).group(0).split())
    vehicles = [v for s, _ in runs for v in s["vehicles"]]
    updates = [v["control_updates"] for v in vehicles]
    periodic = runs[0][0]["baseline_updates"]
    fewer = [100 * (periodic - u) / periodic for u in updates]
    # the ECUs' own events (the gateway applies them a bus latency later, which varies)
    import numpy as np
    gaps_ms = [1000 * r.scenario.step_s * np.diff(np.nonzero(r.fired[:, i])[0]).min()
               for _, r in runs for i in range(r.fired.shape[1])]
    rates = [v["updates_per_s_after_3s"] for v in vehicles]
    violations = sum(s["constraints"]["violations"] for s, _ in runs)
    floor_ms = 1000 * runs[0][1].scenario.trigger.min_inter_event_s
    measured = (f"Against the targets: at most {max(updates)} updates per vehicle (the paper's smallest count "
                f"is 212, the 200 ms periodic controller's {periodic}: {min(fewer):.0f} to {max(fewer):.0f} % "
                f"fewer), at most {max(v['frames_sent'] for v in vehicles)} frames (the periodic one sends "
                f"{2 * periodic}), settling at most "
                f"{max(s['formation']['settling_time_s'] for s, _ in runs):.3f} s, final error at most "
                f"{max(s['formation']['final_error_m'] for s, _ in runs):.3f} m, {violations} violating steps, "
                f"no event within {floor_ms:.0f} ms of the last"
                f"{'' if min(gaps_ms) >= floor_ms - 1e-6 else ' (broken)'}, {min(rates):.1f} to "
                f"{max(rates):.1f} updates a second per vehicle after 3 s.")
    out.append((page, measured))
    return out


def stress_rows(work: Path) -> list[tuple[str, str]]:
    """(the page's row, the measured row) per stress scenario of the table under the
    default rule."""
    from fmu_setm.scenario import load_scenario
    text = METHOD.read_text(encoding="utf-8")
    out = []
    for page in re.findall(r"^\| stress-\w+ \| .*\|$", text, re.M):
        name = page.split("|")[1].strip()
        s, _ = _run(load_scenario(name), work / name)
        rate = max(v["updates_per_s_after_3s"] for v in s["vehicles"])    # the commands on the bus
        measured = (f"| {name} | {_updates(s)} | {rate:.2f} | {s['constraints']['violations']} | "
                    f"{s['formation']['settling_time_s']:.2f} |")
        out.append((page, measured))
    return out


COMPARE_ROWS = {"periodic (1 kHz)": "periodic", "fixed delta1": "fixed-delta1", "fixed delta2": "fixed-delta2",
                "switched (paper)": "switched", "mixed": "mixed"}
COMPARE_COLUMNS = ("updates", "settling_time_s", "final_error_m", "violations", "offered_load_pct", "drops")


def _cell(page: str, value: float) -> str:
    """value written as the page's cell is: its digits, thousands commas, `never`."""
    if value == float("inf"):
        return "never"
    digits = len(page.split(".")[1]) if "." in page else 0
    return f"{value:,.{digits}f}" if "," in page else f"{value:.{digits}f}"


def compare_rows(work: Path) -> list[tuple[str, str]]:
    """(the page's row, the measured row) per rule of `fmu-setm compare paper-published`'s
    table, each number to the page's digits."""
    from fmu_setm import api
    text = METHOD.read_text(encoding="utf-8")
    start = text.index("`fmu-setm compare paper-published` (same scenario")
    rows = re.findall(r"^\| ((?:periodic|fixed|switched|mixed)[^|]*) \| (.*) \|$", text[start:], re.M)[:len(COMPARE_ROWS)]
    modes = [next(m for label, m in COMPARE_ROWS.items() if name.startswith(label)) for name, _ in rows]
    result = api.compare("paper-published", work, modes=modes)
    out = []
    for (name, cells), mode in zip(rows, modes):
        got = result["rules"][mode]
        page_cells = [c.strip() for c in cells.split("|")]
        measured = [_cell(c, float(got[k])) for c, k in zip(page_cells, COMPARE_COLUMNS)]
        out.append((f"| {name} | {' | '.join(page_cells)} |", f"| {name} | {' | '.join(measured)} |"))
    return out


def main(argv: list[str]) -> int:
    which = argv or ["seeds", "stress", "compare"]
    unknown = set(which) - {"seeds", "stress", "compare"}
    if unknown:
        print(f"measure.py: error: {', '.join(sorted(unknown))}: use seeds, stress, compare or nothing (all)",
              file=sys.stderr)
        return 2
    drifted = 0
    with tempfile.TemporaryDirectory(prefix="fmu_setm_measure_") as tmp:
        for name in which:
            rows = {"seeds": seeds_rows, "stress": stress_rows, "compare": compare_rows}[name](Path(tmp) / name)
            for page, measured in rows:
                same = page == measured
                drifted += not same
                print(("  same " if same else "DRIFT ") + page)
                if not same:
                    print("   now " + measured)
    print(f"{drifted} row(s) drifted" if drifted else "every row as on the page")
    return 1 if drifted else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
