"""Issue 24, item 11: a run's numbers as pandas tables (fmu_setm.read_trace,
SignalRecord.to_pandas) and trace.csv column names numpy.genfromtxt keeps as they are.
The numbers are checked against the run's own summary and record, not against pandas."""

import dataclasses
import sys

import numpy as np
import pytest

import fmu_setm
from fmu_setm.errors import InputError
from fmu_setm.results.tables import csv_name, trace_prefixes
from fmu_setm.results.trace import COLUMNS
from fmu_setm.scenario import load_scenario

pd = pytest.importorskip("pandas")


@pytest.fixture(scope="module")
def named_run(tmp_path_factory, fmu_dir):
    """The paper's scenario for 0.3 s with vehicle names a CSV reader would mangle."""
    sc = load_scenario("paper")
    names = ["lead car", "AV-2", "AV.3", "AV_3"]   # "AV.3" and "AV_3" make the same CSV name
    vehicles = [dataclasses.replace(v, name=n) for v, n in zip(sc.vehicles, names)]
    sc = dataclasses.replace(sc, duration_s=0.3, vehicles=vehicles)
    out = tmp_path_factory.mktemp("tables") / "run"
    s = fmu_setm.run(sc, out, figures=False, fmu_dir=fmu_dir)
    return sc, out, s


def test_prefixes_are_csv_names_and_unique():
    assert csv_name("lead car") == "lead_car" and csv_name("AV.3") == "AV_3" and csv_name("AV1") == "AV1"
    assert trace_prefixes(["lead car", "AV-2", "AV.3", "AV_3"]) == ["lead_car", "AV_2", "AV_3_3", "AV_3_4"]
    assert trace_prefixes(["AV1", "AV2"]) == ["AV1", "AV2"]


def test_genfromtxt_keeps_every_trace_column_name(named_run):
    _, out, _ = named_run
    header = (out / "trace.csv").read_text().splitlines()[0].split(",")
    data = np.genfromtxt(out / "trace.csv", delimiter=",", names=True)
    assert list(data.dtype.names) == header
    assert header[:3] == ["t_s", "lead_car_x_m", "lead_car_y_m"] and "AV_3_4_events" in header


def test_read_trace_wide_and_long_hold_the_runs_numbers(named_run):
    sc, out, s = named_run
    wide = fmu_setm.read_trace(out / "trace.csv")
    assert wide.index.name == "t_s" and len(wide) == s["trace"]["rows"]
    assert list(wide.columns.names) == ["component", "variable"]
    assert list(dict.fromkeys(wide.columns.get_level_values(0))) == ["lead_car", "AV_2", "AV_3_3", "AV_3_4"]
    assert list(wide["AV_2"].columns) == list(COLUMNS)
    raw = np.genfromtxt(out / "trace.csv", delimiter=",", names=True)
    assert np.array_equal(wide["lead_car"]["x_m"].to_numpy(), raw["lead_car_x_m"])
    # the events column sums to the control updates the summary counts from the bus
    events = wide.xs("events", axis=1, level="variable").sum()
    assert events.tolist() == [v["control_updates"] for v in s["vehicles"]]
    long = fmu_setm.read_trace(out / "trace.csv", layout="long")
    assert len(long) == 4 * len(wide) and list(long.columns[:2]) == ["t_s", "component"]
    by = long.groupby("component", sort=False)["events"].sum()
    assert by.to_dict() == dict(zip(["lead_car", "AV_2", "AV_3_3", "AV_3_4"], events.tolist()))
    first = long.iloc[:4]
    assert (first["t_s"] == 0.0).all() and first["x_m"].tolist() == wide.iloc[0].xs("x_m", level="variable").tolist()


def test_a_records_table_is_its_signals(fmu_dir, tmp_path):
    from fmu_setm.sim.run import run_scenario
    sc = dataclasses.replace(load_scenario("paper"), duration_s=0.05)
    r = run_scenario(sc, tmp_path, fmu_dir=fmu_dir)
    wide = r.to_pandas()
    assert len(wide) == len(r.t_s) and np.array_equal(wide.index.to_numpy(), r.t_s)
    assert set(wide.columns) == {tuple(k.split(".", 1)) for k in r}
    assert np.array_equal(wide[("AV3", "vx_mps")].to_numpy(), r["AV3.vx_mps"])
    long = r.to_pandas("long")
    assert len(long) == len(r.t_s) * len(sc.vehicles)
    av2 = long[long["component"] == "AV2"]
    assert np.array_equal(av2["z2_x"].to_numpy(), r["AV2.z2_x"], equal_nan=True)


def test_wrong_input_is_one_clear_error(tmp_path, monkeypatch, named_run):
    with pytest.raises(InputError, match="cannot read .*trace.csv of a run"):
        fmu_setm.read_trace(tmp_path / "none.csv")
    other = tmp_path / "other.csv"
    other.write_text("a,b\n1,2\n")
    with pytest.raises(InputError, match="not a trace.csv"):
        fmu_setm.read_trace(other)
    with pytest.raises(InputError, match="'tall' is not one of wide, long"):
        fmu_setm.read_trace(named_run[1] / "trace.csv", layout="tall")
    with pytest.raises(InputError, match="holds no runs.parquet"):
        fmu_setm.read_runs(tmp_path)
    monkeypatch.setitem(sys.modules, "pandas", None)
    with pytest.raises(InputError, match=r'pandas: not installed.*fmu-setm\[analysis\]'):
        fmu_setm.read_trace(named_run[1] / "trace.csv")
