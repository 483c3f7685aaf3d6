"""The numbers README.md and docs/method.md state about a run, read out of the text and
compared with a run made here: a number changed in the docs or by a change of the run
fails. The runs are the README's own (tests/docs_runs.py, shared with
tests/test_snippets.py): `fmu-setm run`, the exported system for 5 s under each master,
and the paper's method as published (`fmu-setm run paper-published`).

Numbers of longer measurements (the ten-seed table, the stress table, the sweeps) are
asserted where those runs are made (tests/test_communication.py) or carry the command
that measures them (docs/measure.py)."""

from __future__ import annotations

import json
import re

import pytest

from docs_runs import GROUP, MASTERS_STOP_S, ROOT, exported_masters, groups, number, published_run, readme_run

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group(GROUP)]

README = (ROOT / "README.md").read_text(encoding="utf-8")
METHOD = (ROOT / "docs" / "method.md").read_text(encoding="utf-8")


def section(text: str, heading: str) -> str:
    """From the heading line to the next heading of any level."""
    start = text.index(f"\n{heading}\n")
    nxt = re.search(r"\n#+ ", text[start + len(heading) + 2:])
    return text[start:start + len(heading) + 2 + (nxt.start() if nxt else len(text))]


def ints(s: str) -> list[int]:
    return [int(x.replace(",", "")) for x in re.findall(r"\d[\d,]*", s)]


def slashed(pattern_before: str, text: str) -> list[int]:
    """The `a / b / c / d` list right after pattern_before."""
    return ints(number(text, pattern_before + r"\s*(\d+(?:\s*/\s*\d+)+)"))


def span(values, digits: int) -> tuple[float, float]:
    return round(min(values), digits), round(max(values), digits)


@pytest.fixture(scope="module")
def paper(tmp_path_factory):
    """summary.json of the README's `fmu-setm run` (the default scenario)."""
    d = readme_run(tmp_path_factory)
    return json.loads((d / "results" / "paper" / "summary.json").read_text())


@pytest.fixture(scope="module")
def published(tmp_path_factory):
    return published_run(tmp_path_factory)


@pytest.fixture(scope="module")
def masters(tmp_path_factory):
    return exported_masters(tmp_path_factory)


# ---- the default scenario, `fmu-setm run` -------------------------------------------------------

def test_readme_counts_of_the_default_run(paper):
    v = paper["vehicles"]
    assert slashed("Measured:", README) == [x["control_updates"] for x in v]
    assert int(number(README, r"at most (\d+) frames per vehicle, settled")) == max(x["frames_sent"] for x in v)
    assert float(number(README, r"settled at ([\d.]+) s\.")) == round(paper["formation"]["settling_time_s"], 2)


def test_method_results_table_of_the_default_run(paper):
    results = section(METHOD, "## Results")
    rows = re.findall(r"\n\| (AV\d) \| (\d+) \| (\d+) \| ([\d.]+) \| ([\d.]+) \| \d+ \|", results)
    assert [(n, int(u), int(f), float(a), float(b)) for n, u, f, a, b in rows] == \
        [(x["name"], x["control_updates"], x["frames_sent"], x["reduction_pct"], x["reduction_vs_baseline_pct"])
         for x in paper["vehicles"]]


def test_method_results_text_of_the_default_run(paper):
    results = section(METHOD, "## Results")
    v, f, bus = paper["vehicles"], paper["formation"], paper["bus"]
    assert float(number(results, r"Formation error below 0\.5 m from ([\d.]+) s on, [\d.]+ m at 50 s;")) == \
        round(f["settling_time_s"], 3)
    assert float(number(results, r"from [\d.]+ s on, ([\d.]+) m at 50 s; no constraint")) == \
        round(f["final_error_m"], 3)
    assert paper["constraints"]["violations"] == 0
    assert int(number(results, r"shortest inter-event time (\d+) ms")) == \
        round(1000 * min(x["min_inter_event_s"] for x in v))
    assert tuple(map(float, groups(results, r"mean ([\d.]+) to ([\d.]+) s\);"))) == \
        span([x["mean_inter_event_s"] for x in v], 2)
    per_s = groups(results, r"; ([\d.]+) to ([\d.]+) updates a second per vehicle after 3 s")
    assert tuple(map(float, per_s)) == span([x["updates_per_s_after_3s"] for x in v], 1)
    assert tuple(ints(number(results, r"(\d+ to \d+) state frames per vehicle, \d+ to \d+"))) == \
        span([x["state_broadcasts"] for x in v], 0)
    assert tuple(ints(number(results, r"(\d+ to \d+)\s+of them heartbeats"))) == span([x["heartbeats"] for x in v], 0)
    mean, peak = groups(results, r"bus load ([\d.]+) % mean, ([\d.]+) % peak over 10 ms\.")
    assert (float(mean), float(peak)) == (round(bus["load_pct_mean"], 2), round(bus["load_pct_peak_10ms"], 1))
    assert all(not x["back_to_back"] for x in v)                  # "no back-to-back firing"


def test_first_row_of_the_ten_seed_table_is_the_default_run(paper):
    """The default scenario's seed is 1: the table's first row is this run."""
    from fmu_setm.scenario import load_scenario
    assert load_scenario("paper").seed == 1
    row = number(section(METHOD, "## Communication that pays"), r"\n\| 1 \| ([^\n]*) \|\n").split(" | ")
    v, f = paper["vehicles"], paper["formation"]
    assert ints(row[0]) == [x["control_updates"] for x in v]
    assert int(row[1]) == max(x["frames_sent"] for x in v)
    assert [float(c) for c in row[2:5]] == [round(f["settling_time_s"], 3), round(f["final_error_m"], 3),
                                            round(f["rms_error_after_settling_m"], 3)]


def test_claims_of_the_default_rule(paper):
    claims = section(METHOD, "### The paper's claims, checked")
    v = paper["vehicles"]
    lo_u, hi_u, lo_p, hi_p, lo_k, hi_k, lo_f, hi_f = groups(
        claims, r"The default's rule: (\d+) to (\d+) updates per vehicle \((\d+) to (\d+) % fewer than the 200 ms "
                r"periodic, ([\d.]+) to ([\d.]+) % fewer than 1 kHz\), (\d+) to (\d+) frames")
    assert (int(lo_u), int(hi_u)) == span([x["control_updates"] for x in v], 0)
    assert (int(lo_p), int(hi_p)) == span([x["reduction_vs_baseline_pct"] for x in v], 0)
    assert (float(lo_k), float(hi_k)) == span([x["reduction_pct"] for x in v], 2)
    assert (int(lo_f), int(hi_f)) == span([x["frames_sent"] for x in v], 0)


# ---- the paper's method as published ------------------------------------------------------------

def test_counts_of_the_published_method(published):
    s, _ = published
    v = s["vehicles"]
    updates = [x["control_updates"] for x in v]
    assert slashed(r"`fmu-setm run paper-published` runs the paper's method as published \(", README) == updates
    pays = section(METHOD, "## Communication that pays")
    assert slashed("it sends", pays) == updates
    assert slashed(r"updates and", pays) == [x["frames_sent"] for x in v]
    rows = re.findall(r"\n\| (AV\d) \| (\d+) \| ([\d.]+) \| \d+ \|", section(METHOD, "## Results"))
    assert [(n, int(u), float(r)) for n, u, r in rows] == [(x["name"], x["control_updates"], x["reduction_pct"])
                                                            for x in v]


def test_results_text_of_the_published_method(published, tmp_path_factory):
    s, r = published
    v, f, bus = s["vehicles"], s["formation"], s["bus"]
    results = section(METHOD, "## Results")
    text = results[results.index("`fmu-setm run paper-published`"):]
    assert float(number(text, r"Formation error below 0\.5 m from ([\d.]+) s on and through")) == \
        round(f["settling_time_s"], 2)
    assert float(number(text, r"deceleration, ([\d.]+) m at\s+50 s;")) == round(f["final_error_m"], 3)
    assert tuple(ints(number(text, r"(\d+ to \d+) state frames per vehicle"))) == \
        span([x["state_broadcasts"] for x in v], 0)
    assert bus["neighbour_silences"] == []
    mean, peak = groups(text, r"bus load ([\d.]+) % mean,\s+(\d+) % peak over 10 ms")
    assert (float(mean), float(peak)) == (round(bus["load_pct_mean"], 2), round(bus["load_pct_peak_10ms"]))
    # where the peaks are: busload's windows run from the first frame, as summary.json's
    from fmu_setm.can_bus.busload import busload
    load = busload(r.log_path, bitrate_bps=bus["bitrate_bps"])
    epoch = bus["log_epoch_s"]
    assert float(number(text, r"the window from t = ([\d.]+) s;")) == \
        round(load["load_pct_peak_10ms_start_s"] - epoch, 2)
    one_s = float(number(text, r"over 1 s the peak, ([\d.]+) %, is the first"))
    assert one_s == round(bus["load_pct_peak_1s"], 1)
    assert load["load_pct_peak_1s_start_s"] - epoch < 0.01       # "the first second"
    lat = bus["latency_s"]
    p99, mx = groups(text, r"latency p99 ([\d.]+) ms, max ([\d.]+) ms")
    assert (float(p99), float(mx)) == (round(1000 * lat["p99"], 2), round(1000 * lat["max"], 2))
    w = r.signal("w_norm")
    largest = float(number(text, r"largest weight norm\s+([\d.]+) for every vehicle"))
    assert [round(x["max_weight_norm"], 2) for x in v] == [largest] * len(v)
    assert float(number(text, r"reached at ([\d.]+) s")) == pytest.approx(float(r.t_s[w.argmax(axis=0)].max()),
                                                                          abs=0.005)
    lo, hi = map(float, groups(text, r"from 2 s on between ([\d.]+) and ([\d.]+)"))
    after = w[r.t_s >= 2.0]
    assert (lo, hi) == (round(float(after.min()), 2), round(float(after.max()), 2))
    assert number(text, r"\(`safety_filter_events` (\d+):") == "0"
    assert all(x["safety_filter_events"] == 0 for x in v)


def test_share_and_rate_of_the_published_events_after_3_s(published):
    s, r = published
    pays = section(METHOD, "## Communication that pays")
    lo, hi = map(int, groups(pays, r"(\d+) to (\d+) % of\s+the events after 3 s"))
    k3 = int(round(3.0 / r.scenario.step_s))
    share = 100 * r.fired[k3:].sum(axis=0) / r.fired.sum(axis=0)
    assert (lo, hi) == span(share, 0)
    rate_lo, rate_hi = map(float, groups(pays, r"mm/s, ([\d.]+) to ([\d.]+) a second"))
    assert (rate_lo, rate_hi) == span([x["updates_per_s_after_3s"] for x in s["vehicles"]], 1)
    claims = section(METHOD, "### The paper's claims, checked")
    lo_k, hi_k = map(float, groups(claims, r"against 1 kHz: ([\d.]+) to ([\d.]+) %"))
    assert (lo_k, hi_k) == span([x["reduction_pct"] for x in s["vehicles"]], 2)


# ---- the exported system under each master ------------------------------------------------------

def test_what_agrees_with_what(masters):
    agrees = README[README.index("What agrees with what"):README.index("## FMI 3.0 and FMI-LS-BUS")]
    assert float(number(agrees, r"the default scenario for (\d+) s\)")) == MASTERS_STOP_S
    fr = masters["frames"]
    assert fr["gauss-seidel"] == fr["inproc"]
    assert int(number(agrees, r"in `bus.log` \((\d+)\), bit for bit")) == len(fr["inproc"])
    # the libcosim snippet, run as printed, ends its process normally: its bus log is whole
    assert fr["libcosim"] == fr["jacobi"]
    assert masters["libcosim_report"], "the bus FMU's report beside its log, written at the end"
    assert int(number(agrees, r"bit for bit on the bus log \((\d+) frames\)")) == len(fr["jacobi"])
    fmpy_n, inproc_n = map(int, groups(agrees, r"\(fmpy:\s+(\d+) against (\d+):"))
    assert (fmpy_n, inproc_n) == (len(fr["fmpy"]), len(fr["inproc"]))
    assert abs(len(fr["fmpy"]) - len(fr["inproc"])) <= 0.1 * len(fr["inproc"])    # "within 10 %"
    # docs/method.md says the same of Jacobi stepping
    jac_n, ip_n = map(int, groups(METHOD, r"scenario for 5 s: (\d+) frames against (\d+), positions"))
    assert (jac_n, ip_n) == (len(fr["jacobi"]), len(fr["inproc"]))
    # `fmu-setm cosim` prints the count it logged
    for order in ("gauss-seidel", "jacobi"):
        assert f"frames on the bus: {len(fr[order])};" in masters["stdout"][order]


def test_the_fmi3_systems_log_has_the_published_runs_frames(published):
    """The FMI 3.0 system's bus.log over paper-published's 50 s is the FMI 2.0 system's
    line for line (measured once; tests/test_fmi3_master.py holds the equality on short
    runs), and the FMI 2.0 system's is the in-process run's: the README's count is that
    run's."""
    s, _ = published
    fmi3 = README[README.index("## FMI 3.0 and FMI-LS-BUS"):]
    assert int(number(fmi3, r"bus\.log files are the same (\d+) lines")) == s["bus"]["frames"]
