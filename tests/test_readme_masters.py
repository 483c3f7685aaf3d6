"""The README's few lines for fmpy's SSP master and for libcosim run as written, on the
export `fmu-setm export paper --out export` makes, for 5 s instead of 10 s (the run
tests/docs_runs.py shares with the docs' numbers: "What agrees with what")."""

import re

import pytest

from docs_runs import GROUP, exported_masters

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group(GROUP)]


@pytest.fixture(scope="module")
def masters(tmp_path_factory):
    return exported_masters(tmp_path_factory)


def test_the_fmpy_snippet_prints_the_ecus_updates_and_a_position(masters):
    updates, x_m = masters["stdout"]["fmpy"].split()[-2:]
    assert int(float(updates)) > 0          # the ECU fired, at the start at least
    assert float(x_m) > 0                   # AV1 drove forward


def test_the_libcosim_snippet_prints_the_ecus_updates(masters):
    printed = masters["stdout"]["libcosim"].strip().splitlines()[-1]
    (updates,) = re.fullmatch(r"\[(\d+)\]", printed).groups()
    assert int(updates) > 0


def test_each_snippet_logs_where_it_says_and_nothing_into_the_working_directory(masters):
    # export/bus.log, as each snippet names it (else the bus writes no log)
    assert masters["frames"]["fmpy"] and masters["frames"]["libcosim"]
    assert not (masters["dir"] / "bus.log").exists()
