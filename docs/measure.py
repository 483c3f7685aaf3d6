"""Re-measure the tables of docs/method.md (and the README's and docs/sweeps.md's numbers
of the same kind) that take minutes of runs, and compare them with the text: each table
row read out of the page, each number measured again.

    python3 docs/measure.py seeds     # "Communication that pays": the default scenario, seeds 1 to 10
    python3 docs/measure.py stress    # the stress scenarios under the default rule
    python3 docs/measure.py compare   # Results: `fmu-setm compare paper-published`, every rule (and
                                      # the README's offered load of its 1 kHz baseline)
    python3 docs/measure.py gains     # the gain table: six gain sets over seeds 1, 3, 5
    python3 docs/measure.py topology  # "Platoons to 64": the topologies on 64 vehicles, 25 s
    python3 docs/measure.py counterexample   # the gain condition's counterexample, both rules
    python3 docs/measure.py memory    # docs/sweeps.md: a worker's growth per run, 30 runs
    python3 docs/measure.py safestop  # README: the safe stop's margin, every ECU dying at 1, 4, 24 s
    python3 docs/measure.py platoon64 # "Platoons to 64": fmu-setm run platoon64, its sentence
    python3 docs/measure.py platoon64-500k   # "Platoons to 64": platoon64 at 500 kbit/s, 10 s
    python3 docs/measure.py platoon16 # platoon16 at 500, 125 and 20 kbit/s, 10 s each
    python3 docs/measure.py k1-updates       # the gain condition: K1 sets the update count
    python3 docs/measure.py           # all twelve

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
    # one plant FMU for every run of a measurement, built beside them at the first
    r = run_scenario(scenario, out_dir, fmu_dir=out_dir.parent / "fmus")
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
    # the README's "What `fmu-setm run` prints": the paper's 1 kHz baseline, a state frame
    # per command (the default scenario sends its states on drift even then), is this row's
    readme = " ".join((METHOD.parent.parent / "README.md").read_text(encoding="utf-8").split())
    page = re.search(r"with a state frame per command offers [\d.]+ % of this bus", readme).group(0)
    if "periodic" in result["rules"]:
        load = result["rules"]["periodic"]["offered_load_pct"]
        out.append((page, f"with a state frame per command offers {load:.0f} % of this bus"))
    return out


def gains_rows(work: Path) -> list[tuple[str, str]]:
    """(the page's row, the measured row) per gain set of the gain table: the sweep its
    command makes (the zipped sets, seeds 1, 3, 5, 50 s), run point by point."""
    from fmu_setm.scenario import load_scenario
    text = METHOD.read_text(encoding="utf-8")
    start = text.index("**The gain table**")
    scenario, seeds = re.search(r"fmu-setm sweep (\S+) --set controller\.k1_per_s=[^\n]*\n[^\n]*\n\s*--zip --seeds ([\d,]+) "
                                r"--out sweeps/gains", text[start:]).groups()
    seeds = [int(s) for s in seeds.split(",")]
    out = []
    for page in re.findall(r"^\| [\d.]+ \| [\d.]+ \| [\d.]+ \| \d+ \(seed \d+\) \| .*\|$", text[start:], re.M):
        k1, k2, d2 = (float(c) for c in page.split("|")[1:4])
        runs = []
        for seed in seeds:
            base = load_scenario(scenario)
            sc = dataclasses.replace(base, seed=seed,
                                     controller=dataclasses.replace(base.controller, k1_per_s=k1, k2_per_s=k2),
                                     trigger=dataclasses.replace(base.trigger, delta2=d2))
            s, _ = _run(sc, work / f"k1-{k1:g}-k2-{k2:g}-d2-{d2:g}-seed{seed}")
            runs.append((seed, s))
        most, seed_most = max((max(v["control_updates"] for v in s["vehicles"]), seed) for seed, s in runs)
        settling = max(s["formation"]["settling_time_s"] for _, s in runs)
        accel = max(v["peak_accel_mps2"] for _, s in runs for v in s["vehicles"])
        violations = sum(s["constraints"]["violations"] for _, s in runs)
        cells = [c.strip() for c in page.split("|")[1:-1]]
        measured = (f"| {cells[0]} | {cells[1]} | {cells[2]} | {most} (seed {seed_most}) | "
                    f"{_cell(cells[4], settling)} | {_cell(cells[5], accel)} |"
                    f"{'' if violations == 0 else f' ({violations} violating steps)'}")
        out.append((page, measured))
    return out


def topology_rows(work: Path) -> list[tuple[str, str]]:
    """(the page's row, the measured row) per row of the table of topologies on
    platoon64's 64 vehicles, 25 s: settling, the formation error at 25 s and the most
    updates of a vehicle."""
    from fmu_setm.scenario import load_scenario
    from fmu_setm.scenario.model import FormationConfig, lanes_of
    text = METHOD.read_text(encoding="utf-8")
    start = text.index("| topology | pinned | settling s |")
    rows = re.findall(r"^\| ((?:predecessor-follower|ring|bidirectional)[^|]*) \| ([^|]+) \| (.*) \|$",
                      text[start:], re.M)
    base = load_scenario("platoon64")
    lanes = lanes_of([tuple(v.offset_m) for v in base.vehicles])
    pinned_of = {"all": "all", "lane leaders": "lane-leaders", "vehicle 1": [1],
                 "every 8th per lane": sorted(k for lane in lanes for k in lane[::8])}
    out = []
    for topology, pinned, cells in rows:
        name = topology.split(" (")[0]
        sc = dataclasses.replace(base, duration_s=25.0,
                                 formation=FormationConfig(topology=name, pinned=pinned_of[pinned.strip()]))
        s, _ = _run(sc, work / f"{name}-{pinned.strip().replace(' ', '-')}")
        page_cells = [c.strip() for c in cells.split("|")]
        f = s["formation"]
        measured = [_cell(page_cells[0], f["settling_time_s"]), _cell(page_cells[1], f["final_error_m"]),
                    str(max(v["control_updates"] for v in s["vehicles"]))]
        violations = s["constraints"]["violations"]
        out.append((f"| {topology} | {pinned.strip()} | {' | '.join(page_cells)} |",
                    f"| {topology} | {pinned.strip()} | {' | '.join(measured)} |"
                    f"{'' if violations == 0 else f' ({violations} violating steps)'}"))
    return out


def counterexample_rows(work: Path) -> list[tuple[str, str]]:
    """(the page's sentence, the measured one) of the gain condition's counterexample:
    the sweep `--out sweeps/gain-counterexample` (K1 = 20, K2 = 1.0, delta1 = 0.85,
    delta2 = 0.9, the switched rule and the fixed threshold 0.9) on paper-published."""
    from fmu_setm.scenario import load_scenario
    text = " ".join(METHOD.read_text(encoding="utf-8").split())
    page = re.search(r"meets it \(1\.0 > 0\.5 \+ 0\.45\) and never forms: .*? m off", text).group(0)
    base = load_scenario("paper-published")
    ctrl = dataclasses.replace(base.controller, k1_per_s=20.0, k2_per_s=1.0)
    got = {}
    for mode in ("switched", "fixed"):
        trig = dataclasses.replace(base.trigger, delta1=0.85, delta2=0.9, mode=mode, fixed_delta=0.9)
        got[mode], _ = _run(dataclasses.replace(base, controller=ctrl, trigger=trig), work / mode)
    sw, fx = got["switched"], got["fixed"]
    settles = sw["formation"]["settling_time_s"]
    updates = [v["control_updates"] for v in sw["vehicles"]]
    measured = (f"meets it (1.0 > 0.5 + 0.45) and never forms: "
                f"{'never settles' if settles in (None, float('inf')) else f'settles at {settles:.2f} s'}, "
                f"{sw['formation']['final_error_m']:.2f} m final error, {min(updates)} to {max(updates)} updates "
                f"per vehicle; the same gains with the fixed threshold 0.9 end {fx['formation']['final_error_m']:.2f} m off")
    # "not necessary": the paper scenario's gains edited to break the condition, 20 s runs
    page_nn = re.search(r"not necessary: K1 = 1, K2 = 0\.6 and 0\.3 break it and settle at [\d.]+ s and [\d.]+ s", text)
    paper = load_scenario("paper-published")       # the paper's method, its gains edited
    settle = []
    for k2 in (0.6, 0.3):
        sc = dataclasses.replace(paper, duration_s=20.0,
                                 controller=dataclasses.replace(paper.controller, k1_per_s=1.0, k2_per_s=k2))
        s, _ = _run(sc, work / f"k2-{k2:g}")
        settle.append(s["formation"]["settling_time_s"])
    measured_nn = (f"not necessary: K1 = 1, K2 = 0.6 and 0.3 break it and settle at {settle[0]:.2f} s and "
                   f"{settle[1]:.2f} s")
    return [(page, measured), (page_nn.group(0), measured_nn)]


def _rss_mb() -> float:
    """This process's resident set (Linux /proc), MB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS in /proc/self/status (Linux only)")


def memory_rows(work: Path) -> list[tuple[str, str]]:
    """(the page's sentence, the measured one) of docs/sweeps.md's growth of a worker per
    run: 30 runs of the paper scenario (0.5 s each: the growth does not depend on the
    duration) in this process, after one that builds and imports everything."""
    from fmu_setm.scenario import load_scenario
    text = " ".join((METHOD.parent / "sweeps.md").read_text(encoding="utf-8").split())
    page = re.search(r"A worker process grows by about [\d.]+ MB per run \(measured over (\d+) runs", text)
    n = int(page.group(1))
    sc = dataclasses.replace(load_scenario("paper"), duration_s=0.5)
    _run(sc, work / "warm-up")
    before = _rss_mb()
    for k in range(n):
        _run(sc, work / f"run{k}")
    per_run_mb = (_rss_mb() - before) / n
    # one sample of the resident set moves by a few MB from run to run (0.24 to 0.3 MB a
    # run measured over 30 runs of 0.5 s and of 2 s): "about" is within 0.1 MB
    stated_mb = float(re.search(r"about ([\d.]+) MB", page.group(0)).group(1))
    shown = stated_mb if abs(per_run_mb - stated_mb) <= 0.1 else per_run_mb
    return [(page.group(0), f"A worker process grows by about {shown:.1f} MB per run (measured over {n} runs")]


def safestop_rows(work: Path) -> list[tuple[str, str]]:
    """(the README's sentence, the measured one) of the safe stop's margin: every
    vehicle's ECU dying at 1, 4 and 24 s of fault-ecu-dead (run 10 s past the death), the
    smallest distance of a run to either spacing bound, over the twelve runs
    (tests/test_safe_stop.py holds each run inside the span)."""
    from fmu_setm.scenario import load_scenario
    from fmu_setm.scenario.model import FaultConfig
    readme = " ".join((METHOD.parent.parent / "README.md").read_text(encoding="utf-8").split())
    page = re.search(r"dying at 1, 4 or 24 s \([\d.]+ to [\d.]+ m kept to both bounds", readme).group(0)
    base = load_scenario("fault-ecu-dead")
    kept, violations = [], 0
    for v in range(1, len(base.vehicles) + 1):
        for t in (1.0, 4.0, 24.0):
            sc = dataclasses.replace(base, duration_s=t + 10.0,
                                     faults=[FaultConfig(kind="silent", vehicle=v, from_s=t)])
            s, _ = _run(sc, work / f"dead-{v}-{t:g}")
            lo, hi = sc.constraints.spacing_m
            c = s["constraints"]
            kept.append(min(c["min_spacing_m"] - lo, hi - c["max_spacing_m"]))
            violations += c["violations"]
    measured = (f"dying at 1, 4 or 24 s ({min(kept):.3f} to {max(kept):.3f} m kept to both bounds"
                f"{'' if violations == 0 else f' ({violations} violating steps)'}")
    return [(page, measured)]


def platoon64_rows(work: Path) -> list[tuple[str, str]]:
    """(the page's sentence, the measured one) of "Platoons to 64": `fmu-setm run platoon64`,
    its 50 s: settling, the error at the end, violations, the busiest vehicle's updates,
    the bus's mean load and its busiest 10 ms window (offered), drops."""
    from fmu_setm.scenario import load_scenario
    text = " ".join(METHOD.read_text(encoding="utf-8").split())
    page = re.search(r"`fmu-setm run platoon64`: settled at .*?, no drops", text).group(0)
    s, _ = _run(load_scenario("platoon64"), work / "platoon64")
    f, b = s["formation"], s["bus"]
    updates = max(v["control_updates"] for v in s["vehicles"])
    measured = (f"`fmu-setm run platoon64`: settled at {f['settling_time_s']:.2f} s, {f['final_error_m']:.3f} m at "
                f"50 s, {s['constraints']['violations']} violating steps, {updates} updates for the busiest "
                f"vehicle, bus load {b['load_pct_mean']:.0f} % mean and {b['load_pct_peak_10ms']:.0f} % offered in its "
                f"busiest 10 ms, {'no' if not b['drops'] else b['drops']} drops")
    return [(page, measured)]


def _with_bus(scenario, duration_s: float, bitrate_bps: int):
    """scenario for duration_s on a simbus at bitrate_bps."""
    return dataclasses.replace(scenario, duration_s=duration_s,
                               bus=dataclasses.replace(scenario.bus, bitrate_bps=bitrate_bps))


def _state_wait(s, digits: int) -> str:
    """The longest a carried VehicleState frame waited between its queue and the end of
    its transmission, s to digits decimals ("none carried" if the bus carried none)."""
    from fmu_setm.can_bus.dbc import state_frame_id
    ids = {f"0x{state_frame_id(k):03X}" for k in range(1, len(s["vehicles"]) + 1)}
    waits = [v["max"] for key, v in s["bus"]["latency_by_id"].items() if key in ids]
    return f"{max(waits):.{digits}f}" if waits else "none carried"


def platoon64_500k_rows(work: Path) -> list[tuple[str, str]]:
    """(the page's sentence, the measured one) of "Platoons to 64"'s 500 kbit/s: platoon64
    with its bus at 500 kbit/s for the duration the sentence states: the busiest second's
    carried load, drops, the longest wait of a state frame, the followers that reported
    their predecessor silent (bus.neighbour_silences), settling, violations."""
    from fmu_setm.scenario import load_scenario
    text = " ".join(METHOD.read_text(encoding="utf-8").split())
    page = re.search(r"At 500 kbit/s its start-up burst .*?hence 1 Mbit/s\.", text).group(0)
    duration_s = float(re.search(r"\(([\d.]+) s run, `python3 docs/measure\.py platoon64-500k`", page).group(1))
    s, _ = _run(_with_bus(load_scenario("platoon64"), duration_s, 500_000), work / "platoon64-500k")
    f, b = s["formation"], s["bus"]
    dead = len({x["vehicle"] for x in b["neighbour_silences"]})
    settling = "never settled" if f["settling_time_s"] == float("inf") else f"settled at {f['settling_time_s']:.2f} s"
    measured = (f"At 500 kbit/s its start-up burst fills the bus for a second ({duration_s:g} s run, "
                f"`python3 docs/measure.py platoon64-500k`, 2026-12-24): {b['carried_pct_peak_1s']:.0f} % carried "
                f"in its busiest second, {b['drops']} frames dropped, states up to {_state_wait(s, 2)} s late, "
                f"{dead} followers took their predecessor for dead (`bus.neighbour_silences`), {settling}, "
                f"{s['constraints']['violations']} violating steps; hence 1 Mbit/s.")
    return [(page, measured)]


def platoon16_rows(work: Path) -> list[tuple[str, str]]:
    """(the page's row, the measured row) per bit rate of the table of platoon16 for
    10 s: mean and offered load, the busiest 10 ms carried, the longest wait of a state
    frame, drops, commands carried (all vehicles), settling, violations; and the sentence
    under it on the states that never reach the bus at the slowest rate."""
    from fmu_setm.scenario import load_scenario
    text = METHOD.read_text(encoding="utf-8")
    start = text.index("| bit rate kbit/s | mean load % | offered load % |")
    rows = re.findall(r"^\| (\d+) \| (.*) \|$", text[start:text.index("### Platoons to 64")], re.M)
    base = load_scenario("platoon16")
    out, slowest = [], None
    for kbps, cells in rows:
        s, _ = _run(_with_bus(base, 10.0, 1000 * int(kbps)), work / f"{kbps}k")
        b, f = s["bus"], s["formation"]
        page_cells = [c.strip() for c in cells.split("|")]
        measured = [f"{b['load_pct_mean']:.0f}", f"{b['offered_load_pct']:.0f}", f"{b['carried_pct_peak_10ms']:.0f}",
                    _state_wait(s, 3), f"{b['drops']:,}",
                    f"{sum(v['control_updates'] for v in s['vehicles']):,}",
                    _cell(page_cells[6], f["settling_time_s"]), f"{s['constraints']['violations']:,}"]
        out.append((f"| {kbps} | {' | '.join(page_cells)} |", f"| {kbps} | {' | '.join(measured)} |"))
        slowest = (kbps, s)
    flat = " ".join(text[start:].split())
    page = re.search(r"at \d+ kbit/s the states of \d+ of the \d+ vehicles never reach the bus", flat).group(0)
    kbps, s = slowest
    silent = sum(v["state_broadcasts"] == 0 for v in s["vehicles"])
    out.append((page, f"at {kbps} kbit/s the states of {silent} of the {len(s['vehicles'])} vehicles "
                      f"never reach the bus"))
    return out


def k1_updates_rows(work: Path) -> list[tuple[str, str]]:
    """(the page's parenthesis, the measured one) of the gain condition's row: K1 sets the
    update count: paper-published for 20 s at K2 = 1 with K1 = 1 and 10, the updates of
    each vehicle."""
    from fmu_setm.scenario import load_scenario
    text = " ".join(METHOD.read_text(encoding="utf-8").split())
    page = re.search(r"which sets the update count \(K2 = 1, 20 s: .*?\)", text).group(0)
    base = load_scenario("paper-published")
    spans = []
    for k1 in (1.0, 10.0):
        sc = dataclasses.replace(base, duration_s=20.0,
                                 controller=dataclasses.replace(base.controller, k1_per_s=k1, k2_per_s=1.0))
        s, _ = _run(sc, work / f"k1-{k1:g}")
        updates = [v["control_updates"] for v in s["vehicles"]]
        spans.append(f"{min(updates)} to {max(updates)}")
    measured = (f"which sets the update count (K2 = 1, 20 s: {spans[0]} updates per vehicle at K1 = 1, "
                f"{spans[1]} at K1 = 10)")
    return [(page, measured)]


MEASURES = {"seeds": seeds_rows, "stress": stress_rows, "compare": compare_rows, "gains": gains_rows,
            "topology": topology_rows, "counterexample": counterexample_rows, "memory": memory_rows,
            "safestop": safestop_rows, "platoon64": platoon64_rows, "platoon64-500k": platoon64_500k_rows,
            "platoon16": platoon16_rows, "k1-updates": k1_updates_rows}


def main(argv: list[str]) -> int:
    which = argv or list(MEASURES)
    unknown = set(which) - set(MEASURES)
    if unknown:
        print(f"measure.py: error: {', '.join(sorted(unknown))}: use {', '.join(MEASURES)} or nothing (all)",
              file=sys.stderr)
        return 2
    drifted = 0
    with tempfile.TemporaryDirectory(prefix="fmu_setm_measure_") as tmp:
        for name in which:
            rows = MEASURES[name](Path(tmp) / name)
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
