"""The figures: every file written as a PNG for 4 and 16 vehicles, with and without the
ECU's trigger and weight signals (and for a split run's record, which has no z2), the new
signals drawn where they are recorded, legends outside the axes, colours that do not
repeat, and a downsampling for drawing that keeps every spike.

The records are synthetic (no simulation): a RunResult built directly, shaped like a run's.
"""

import dataclasses
import struct

import matplotlib.figure
import numpy as np
import pytest
from matplotlib.colors import to_rgba
from matplotlib.text import Text
from PIL import Image

from fmu_setm.can_bus.dbc import actuator_frame_id
from fmu_setm.results import plots
from fmu_setm.results.plots import (FIGURES, MAX_POINTS, curve_styles, downsample_minmax, vehicle_colours,
                                    write_figures)
from fmu_setm.results.record import RunResult
from fmu_setm.scenario import load_scenario, reference_profile
from fmu_setm.models.plant import OUTPUT_NAMES

ECU_SIGNALS = ("e_norm", "threshold", "sigma", "w_norm")


# RunResult.ecu_signals (name -> (n+1, N)) holds what the ECU stage records; where a
# RunResult has no such field yet, EcuSignalsRecord adds the signals the same way, read
# through the same mapping API ("AV1.e_norm" in r, r["AV1.sigma"])
HAS_ECU_SIGNALS = "ecu_signals" in {f.name for f in dataclasses.fields(RunResult)}


@dataclasses.dataclass
class EcuSignalsRecord(RunResult):
    """A RunResult with per-vehicle signals besides its own: name -> (n+1, N)."""

    extra: dict = dataclasses.field(default_factory=dict)

    def variables(self, component):
        base = super().variables(component)
        return tuple(dict.fromkeys(base + tuple(self.extra))) if base else base

    def signal(self, name):
        if name in self.extra:
            return self.extra[name]
        return super().signal(name)


def synthetic_record(scenario: str, duration_s: float, ecu_signals: bool, split: bool = False, seed: int = 1):
    """A run-shaped record: vehicles converging on their slots, z2 decaying with noise,
    bursts of events early (1 ms apart) and sparse ones later, actuator frames on the bus
    at every event; with ecu_signals also |e|, the threshold, sigma and |W| the way the
    switched rule makes them. split: the rig's record (no z2, no ECU events)."""
    rng = np.random.default_rng(seed)
    sc = dataclasses.replace(load_scenario(scenario), duration_s=duration_s)
    n = len(sc.vehicles)
    steps = int(round(duration_s / sc.step_s))
    t = np.arange(steps + 1) * sc.step_s
    ref = reference_profile(sc)
    p_ref = np.array([ref.position_m(x) for x in t])
    v_ref = np.array([ref.speed_mps(x) for x in t])
    off = np.array([v.offset_m for v in sc.vehicles], dtype=float)
    dev = rng.uniform(-2.0, 2.0, size=(n, 2))
    decay = np.exp(-t / (0.3 * duration_s))[:, None]
    plant = np.zeros((len(t), n, len(OUTPUT_NAMES)))
    col = {name: j for j, name in enumerate(OUTPUT_NAMES)}
    wobble = 0.02 * np.sin(2 * np.pi * t[:, None] / 3.0 + np.arange(n))
    plant[:, :, col["x_m"]] = p_ref[:, None] + off[:, 0] + dev[:, 0] * decay + wobble
    plant[:, :, col["y_m"]] = off[:, 1] + dev[:, 1] * decay + wobble
    plant[:, :, col["vx_mps"]] = v_ref[:, None] - dev[:, 0] * decay / (0.3 * duration_s)
    plant[:, :, col["vy_mps"]] = -dev[:, 1] * decay / (0.3 * duration_s)
    plant[:, :, col["ax_mps2"]] = rng.normal(0, 0.1, size=(len(t), n))
    z2 = np.stack([decay[:, 0] * (1 + 0.1 * i) for i in range(n)], axis=1)[:, :, None] * np.array([1.0, 0.5])
    z2 = z2 + rng.normal(0, 2e-3, size=z2.shape)
    z1 = dev[None, :, :] * decay[:, :, None]
    # events: bursts while |z2| is large (every step for a while), sparse later
    fired = rng.random((len(t), n)) < 0.002 + 0.5 * decay ** 4
    fired[0] = True
    frames = sorted((t[k] + 1e-4, actuator_frame_id(i + 1), bytes(8)) for k, i in zip(*np.nonzero(fired)))
    extra = {}
    if ecu_signals:
        held = np.empty_like(z2)
        for i in range(n):
            last = np.maximum.accumulate(np.where(fired[:, i], np.arange(len(t)), 0))
            held[:, i] = z2[last, i]
        zn = np.linalg.norm(z2, axis=2)
        tr = sc.trigger
        sigma = np.where(zn >= tr.eps, tr.delta1, tr.delta2)
        extra = {"e_norm": np.linalg.norm(held - z2, axis=2), "threshold": np.sqrt(sigma) * zn,
                 "sigma": sigma, "w_norm": 1e-3 + np.cumsum(zn, axis=0) * sc.step_s}
    nan = np.full_like(z2, np.nan)
    fields = dict(scenario=sc, t_s=t, plant=plant, z1=nan if split else z1, z2=nan if split else z2,
                  v_star=nan if split else plant[:, :, [col["vx_mps"], col["vy_mps"]]],
                  fired=None if split else fired.astype(float), applied=fired.astype(float), frames=frames,
                  bus_frames=len(frames))
    if HAS_ECU_SIGNALS:
        r = RunResult(**fields, ecu_signals=extra or None)
    else:
        r = EcuSignalsRecord(**fields, extra=extra)
    assert ("AV1.e_norm" in r) == ecu_signals and ("AV1.w_norm" in r) == ecu_signals
    return r


CASES = {
    "4 vehicles, ECU signals": ("paper", 10.0, True, False),
    "4 vehicles, no ECU signals": ("paper", 10.0, False, False),
    "16 vehicles, ECU signals": ("platoon16", 5.0, True, False),
    "16 vehicles, no ECU signals": ("platoon16", 5.0, False, False),
    "4 vehicles, split run (no z2)": ("paper", 10.0, False, True),
}


@pytest.fixture(scope="module", params=list(CASES))
def drawn(request, tmp_path_factory, monkeypatch_module):
    """write_figures on one case: the record, the folder, the list it returned, and per
    figure what was drawn (every text, the axes' y scales, whether a legend overlaps an axes)."""
    scenario, duration, ecu, split = CASES[request.param]
    r = synthetic_record(scenario, duration, ecu, split)
    out = tmp_path_factory.mktemp("figures")
    seen = {}
    savefig = matplotlib.figure.Figure.savefig

    def recording_savefig(fig, fname, *args, **kwargs):
        savefig(fig, fname, *args, **kwargs)   # draws: the extents below are the file's
        axes_boxes = [ax.get_window_extent() for ax in fig.axes if ax.get_visible()]
        legends = [lg.get_window_extent() for lg in fig.legends] + \
                  [ax.get_legend().get_window_extent() for ax in fig.axes if ax.get_legend()]
        seen[fname.name] = {
            "texts": [t.get_text() for t in fig.findobj(Text) if t.get_text()],
            "yscales": [ax.get_yscale() for ax in fig.axes],
            "legend_over_axes": any(lg.overlaps(box) for lg in legends for box in axes_boxes),
            "lines": sum(len(ax.get_lines()) for ax in fig.axes),
        }

    monkeypatch_module.setattr(matplotlib.figure.Figure, "savefig", recording_savefig)
    written = write_figures(r, out)
    monkeypatch_module.undo()
    return r, out, written, seen, (ecu, split)


@pytest.fixture(scope="module")
def monkeypatch_module():
    mp = pytest.MonkeyPatch()
    yield mp
    mp.undo()


def test_every_figure_is_written_as_a_png_of_plausible_size(drawn):
    _, out, written, _, _ = drawn
    assert written == list(FIGURES)
    assert sorted(p.name for p in out.iterdir()) == sorted(FIGURES)
    for name in FIGURES:
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR", name
        width, height = struct.unpack(">II", data[16:24])
        assert 500 <= width <= 2500 and 350 <= height <= 3000, (name, width, height)
        assert 10_000 < len(data) < 3_000_000, (name, len(data))
        with Image.open(out / name) as im:
            im.verify()   # the whole file decodes


def test_the_ecu_signals_are_drawn_where_recorded_and_named_where_not(drawn):
    r, _, _, seen, (ecu, split) = drawn
    fig4, fig5 = seen["fig4_trigger_z2_threshold.png"], seen["fig5_weight_norms.png"]
    texts4 = " | ".join(fig4["texts"])
    # the dynamic rule's error is in acceleration (m/s^2), the paper's rules' in z2
    e_label = "|e| = |zeta(t_k) − zeta(t)| [m/s^2]" if r.scenario.trigger.mode == "dynamic" else "|e| = |z2(t_k) − z2(t)|"
    if ecu:
        assert "not recorded" not in texts4
        assert e_label in texts4 and "threshold" in texts4
        assert "sigma(t): the threshold's colour" in texts4    # sigma colours the threshold
        assert "w_norm not recorded in this run" not in fig5["texts"]
        assert fig5["lines"] >= len(r.scenario.vehicles)
        assert "log" in fig5["yscales"]                      # |W| spans decades here
    else:
        assert "not recorded: e_norm, threshold, sigma" in texts4
        assert e_label not in texts4
        assert "w_norm not recorded in this run" in fig5["texts"]
        assert fig5["lines"] == 0
    assert ("z2 not recorded in this run (the ECU runs in another process)" in fig4["texts"]) == split
    assert "log" in fig4["yscales"]


def test_intervals_are_on_a_log_axis_and_tracking_shows_errors_from_the_slots(drawn):
    r, _, _, seen, _ = drawn
    fig3 = seen["fig3_inter_event_intervals.png"]
    assert set(fig3["yscales"]) == {"log"}
    assert any("shortest 1 ms" in t for t in fig3["texts"])    # the 1 ms bursts
    for name in ("fig1a_longitudinal_tracking.png", "fig1b_lateral_tracking.png"):
        texts = " | ".join(seen[name]["texts"])
        assert "error from slot" in texts and "after the transient" in texts
    # each margin panel: every vehicle, the zero line and the smallest margin's marker
    n = len(r.scenario.vehicles)
    assert seen["fig6_constraint_margins.png"]["lines"] == 6 * (n + 2)
    assert sum("smallest" in t for t in seen["fig6_constraint_margins.png"]["texts"]) == 6


def test_legends_sit_outside_every_axes(drawn):
    _, _, _, seen, _ = drawn
    for name, what in seen.items():
        assert not what["legend_over_axes"], name


def test_downsampling_keeps_the_min_and_max_of_a_spiky_series():
    rng = np.random.default_rng(3)
    n = 50_001
    t = np.arange(n) * 1e-3
    y = rng.normal(0, 0.01, n)
    # spikes at least a bin apart (50,001 samples in 2,000 bins: 26 a bin), at random offsets
    spikes = rng.choice(np.arange(1, n - 100, 100), 40, replace=False) + rng.integers(0, 60, 40)
    y[spikes[:20]] = rng.uniform(5, 10, 20)      # one-sample spikes up ...
    y[spikes[20:]] = -rng.uniform(5, 10, 20)     # ... and down
    ts, ys = downsample_minmax(t, y)
    assert len(ts) <= MAX_POINTS + 2 and len(ts) == len(ys)
    assert ys.max() == y.max() and ys.min() == y.min()
    assert set(y[spikes]) <= set(ys)             # every spike, not only the largest
    assert np.all(np.diff(ts) > 0)               # in time order, no sample twice
    assert (ts[0], ys[0], ts[-1], ys[-1]) == (t[0], y[0], t[-1], y[-1])
    assert set(zip(ts, ys)) <= set(zip(t, y))    # samples of the series, nothing invented
    # a stretch with no value breaks the line; a short series comes back as it is
    y[10_000:20_000] = np.nan
    ts, ys = downsample_minmax(t, y)
    assert np.isnan(ys).any() and np.nanmax(ys) == np.nanmax(y) and np.nanmin(ys) == np.nanmin(y)
    short_t, short_y = downsample_minmax(t[:100], y[:100])
    assert np.array_equal(short_t, t[:100]) and np.array_equal(short_y, y[:100])


@pytest.mark.parametrize("n", [4, 10, 16, 20, 30])
def test_vehicle_colours_and_styles_do_not_repeat(n):
    colours = vehicle_colours(n)
    assert len(set(colours)) == n
    styles = curve_styles(n)
    assert len({(s["color"], s["ls"], s["marker"]) for s in styles}) == n
    # neighbours differ in line style and marker too, not only in colour
    assert all(a["ls"] != b["ls"] and a["marker"] != b["marker"] for a, b in zip(styles, styles[1:]))
    assert all(to_rgba(s["color"]) != to_rgba(plots.BOUND["color"]) for s in styles)
