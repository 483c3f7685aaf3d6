"""The paper's figures 1 to 3 as PNG files, and three that show the method: the trigger
at work (fig. 4), the RBF weights (fig. 5), the margin to every constraint (fig. 6).

Every vehicle gets its own colour, line style and marker (colours do not repeat up to 20
vehicles, a continuous map beyond), legends sit outside the axes, and long series are
drawn downsampled with the minimum and maximum of every bin kept (downsample_minmax), so
a one-sample spike stays visible and the figures of a 50 s run at 1 ms take no longer
than those of a short one.

Signals the ECU may record per vehicle, drawn where present and skipped (with a note in
the panel) where not: e_norm (|e| = |z2(t_k) - z2(t)|), threshold (the |e| at which the
trigger fires now), sigma (the switched rule's sigma(t)), w_norm (Frobenius norm of the
ECU's RBF weights).
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import matplotlib

matplotlib.use("Agg")  # files only: no display needed, in CI or over ssh
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.cm import ScalarMappable
from matplotlib.colors import ListedColormap, LogNorm, Normalize
from matplotlib.lines import Line2D
from matplotlib.ticker import FuncFormatter, NullLocator

from fmu_setm.can_bus.dbc import actuator_frame_id

from .record import RunResult
from .summary import edge_distances_m, frame_times

FIGURES = {
    "fig1a_longitudinal_tracking.png": "Longitudinal tracking",
    "fig1b_lateral_tracking.png": "Lateral tracking",
    "fig1c_distances.png": "Inter-vehicle distances",
    "fig2a_longitudinal_speed.png": "Longitudinal speed",
    "fig2b_lateral_speed.png": "Lateral speed",
    "fig3_inter_event_intervals.png": "Inter-event intervals",
    "fig4_trigger_z2_threshold.png": "Event trigger",
    "fig5_weight_norms.png": "RBF weight norms",
    "fig6_constraint_margins.png": "Constraint margins",
}

MAX_POINTS = 4000         # drawn points per curve at most (min and max of each bin kept)
MAX_TICKS = 2500          # event ticks per row at most (closer ones merge at this width)
DETAIL_VEHICLES = 6       # fig. 4: one panel per vehicle up to this many, else a heat map and a subset
DPI = 110
PNG_COMPRESSION = 3       # zlib level: the default 6 encodes slower for files about 8 % smaller

LINESTYLES = ("-", "--", "-.", ":")
MARKERS = ("o", "s", "^", "v", "D", "P", "X", "*")
BOUND = dict(color="red", ls="--", lw=1.1)


# ---- drawing helpers -----------------------------------------------------------------------

def downsample_minmax(t, y, max_points: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """At most about max_points samples of (t, y) for drawing: the samples split into
    max_points // 2 bins of consecutive samples, and of each bin the samples where y is
    smallest and largest are kept, in time order (the first and last sample always), so
    spikes and the envelope survive. A bin with no finite value keeps one NaN, which
    breaks the line there. Series no longer than max_points come back as they are."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    idx = minmax_index(y, max_points)
    return (t, y) if idx is None else (t[idx], y[idx])


def minmax_index(y, max_points: int = MAX_POINTS) -> np.ndarray | None:
    """The sample indices downsample_minmax keeps (None: all of them)."""
    y = np.asarray(y, dtype=float)
    n = len(y)
    if n <= max_points:
        return None
    nbins = max(1, max_points // 2)
    size = -(-n // nbins)               # ceil: every bin full but the last
    nbins = -(-n // size)
    pad = nbins * size - n
    finite = np.isfinite(y)
    lo = np.concatenate([np.where(finite, y, np.inf), np.full(pad, np.inf)]).reshape(nbins, size)
    hi = np.concatenate([np.where(finite, y, -np.inf), np.full(pad, -np.inf)]).reshape(nbins, size)
    base = np.arange(nbins) * size
    imin = np.minimum(base + lo.argmin(axis=1), n - 1)   # an all-NaN bin gives its first sample: a NaN
    imax = np.minimum(base + hi.argmax(axis=1), n - 1)
    return np.unique(np.concatenate([[0], imin, imax, [n - 1]]))


def vehicle_colours(n: int) -> list:
    """n colours that do not repeat: tab10 up to 10, tab20 up to 20 (its dark shades
    first, then its light ones), beyond that a continuous perceptual map."""
    if n <= 10:
        cmap = plt.get_cmap("tab10")
        return [cmap(i) for i in range(n)]
    if n <= 20:
        cmap = plt.get_cmap("tab20")
        return [cmap(2 * i) for i in range(10)] + [cmap(2 * i + 1) for i in range(n - 10)]
    cmap = plt.get_cmap("turbo")
    return [cmap(x) for x in np.linspace(0.05, 0.88, n)]   # short of the red of the bounds


def curve_styles(n: int) -> list[dict]:
    """Line properties for n curves: colour, line style and marker each distinct from the
    neighbours', markers a few per curve and staggered, thinner and translucent as n grows."""
    colours = vehicle_colours(n)
    lw = 1.5 if n <= 4 else 1.1 if n <= 10 else 0.8
    alpha = 1.0 if n <= 4 else 0.85 if n <= 10 else 0.75
    step = 0.18   # markers every 18 % of the axes diagonal, start staggered by curve
    return [dict(color=colours[i], ls=LINESTYLES[i % len(LINESTYLES)], marker=MARKERS[i % len(MARKERS)],
                 markersize=4 if n <= 10 else 3, markevery=(step * (i + 0.5) / n, step), lw=lw, alpha=alpha)
            for i in range(n)]


def _plot(ax, t, y, **style):
    ts, ys = downsample_minmax(t, y)
    return ax.plot(ts, ys, **style)[0]


def _thin(times, max_ticks: int = MAX_TICKS) -> np.ndarray:
    """Event times for drawing: at most max_ticks, one per occupied bin of width
    span / max_ticks where there are more."""
    times = np.asarray(times, dtype=float)
    if len(times) > max_ticks:
        lo, hi = times.min(), times.max()
        width = (hi - lo) / max_ticks or 1.0
        times = lo + (np.unique(np.floor((times - lo) / width)) + 0.5) * width
    return times


def _event_ticks(ax, times, y0=0.0, y1=0.07, **style):
    """Events as short vertical ticks at the bottom of ax (y in axes fraction); ticks
    closer than the width can show are merged."""
    times = _thin(times)
    if len(times) == 0:
        return None
    style = {"color": "black", "lw": 0.6, **style}
    return ax.vlines(times, y0, y1, transform=ax.get_xaxis_transform(), **style)


def _legend(fig, handles):
    """A figure legend to the right of the axes (never over the data or the bounds)."""
    ncol = 1 if len(handles) <= 20 else 2
    if ncol == 2:   # room for the second column: the axes keep their width
        w, h = fig.get_size_inches()
        fig.set_size_inches(w + 1.6, h)
    fig.legend(handles=handles, loc="outside right upper", fontsize="small", ncol=ncol, frameon=False)


def _note(ax, text):
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", fontsize="small",
            color="0.35", wrap=True)


def _vehicle_signal(r: RunResult, name: str) -> np.ndarray | None:
    """(n+1, N) of per-vehicle signal `name` (a NaN column for a vehicle that does not
    record it), or None where no vehicle records a finite value of it."""
    cols, found = [], False
    nan = None
    for v in r.scenario.vehicles:
        key = f"{v.name}.{name}"
        if key in r:
            col = np.asarray(r[key], dtype=float)
            found = found or bool(np.isfinite(col).any())
        else:
            if nan is None:
                nan = np.full(len(r.t_s), np.nan)
            col = nan
        cols.append(col)
    return np.stack(cols, axis=1) if found else None


def _log_y(ax, **kw):
    """A log y axis with major ticks only (minor ticks on a log axis cost most of the
    drawing time of a figure of small multiples)."""
    ax.set_yscale("log", **kw)
    ax.yaxis.set_minor_locator(NullLocator())


def _log_if_decades(ax, values, decades=2.0) -> bool:
    """Log y scale when the positive finite values span more than `decades`."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v) & (v > 0)]
    if len(v) and v.max() / v.min() > 10 ** decades and len(v) == np.isfinite(np.asarray(values, float)).sum():
        _log_y(ax)
        return True
    return False


def _grid(n: int) -> tuple[int, int]:
    """Rows and columns of small multiples for n panels."""
    if n <= 6:
        return n, 1
    cols = 2 if n <= 8 else 4
    return -(-n // cols), cols


def _edge_distances(r: RunResult) -> tuple[list[tuple[int, int]], np.ndarray]:
    """summary.edge_distances_m, and no columns for a formation without edges."""
    if not r.scenario.formation.edges:
        return [], np.empty((len(r.t_s), 0))
    return edge_distances_m(r)


def _event_times(r: RunResult, times: dict, i: int) -> np.ndarray:
    """Vehicle i's (0-based) control updates: its actuator frames on the bus."""
    return times.get(actuator_frame_id(i + 1), np.array([]))


# ---- the figures ---------------------------------------------------------------------------

def write_figures(r: RunResult, out_dir: Path, progress=None) -> list[str]:
    """Every figure of FIGURES into out_dir, in this process; returns the names written,
    in that order. progress(done, total), if given, is called after each figure.
    (results.figure_job draws them in worker processes instead.)"""
    out_dir = Path(out_dir)
    ctx = _context(r)
    written = []

    def save(fig, name):
        _save(fig, out_dir / name)
        written.append(name)
        if progress is not None:
            progress(len(written), len(FIGURES))

    for which in _DRAW_ORDER:
        _DRAWERS[which](ctx, save)
    return written


def _context(r: RunResult) -> SimpleNamespace:
    n = len(r.scenario.vehicles)
    return SimpleNamespace(r=r, styles=curve_styles(n), times=frame_times(r),
                           # room for a one-column legend of every vehicle
                           height=max(4.0, 0.2 * (n + 3) + 0.8))


def _save(fig, path: Path) -> None:
    fig.savefig(path, dpi=DPI, pil_kwargs={"compress_level": PNG_COMPRESSION})
    plt.close(fig)


def _fig1_tracking(r, styles, height, save):
    """Each vehicle's error from its slot, so followers that sit on their slot lines
    (which hid one another in the paper's plot of positions) all show; below, the same
    after the transient with the y axis zoomed to the steady-state errors."""
    sc, t = r.scenario, r.t_s
    p_ref = r.reference.position_m
    off = np.array([v.offset_m for v in sc.vehicles], dtype=float)
    for name, err, ylabel, what in (
            ("fig1a_longitudinal_tracking.png", r.signal("x_m") - p_ref[:, None] - off[:, 0],
             "x − (x_ref + offset_x)  (m)", "error from slot, x − (x_ref + offset_x)"),
            ("fig1b_lateral_tracking.png", r.signal("y_m") - off[:, 1],
             "y − offset_y  (m)", "error from slot, y − offset_y")):
        fig, (ax, zoom) = plt.subplots(2, 1, figsize=(7.5, height + 2.2), height_ratios=[3, 2],
                                       layout="constrained")
        k0 = _after_transient(t, err)
        handles = []
        for i, v in enumerate(sc.vehicles):
            handles.append(_plot(ax, t, err[:, i], label=v.name, **styles[i]))
            _plot(zoom, t[k0:], err[k0:, i], **styles[i])
        for a in (ax, zoom):
            a.axhline(0.0, color="black", lw=0.8)
            a.grid(alpha=0.3)
        ax.set(ylabel=ylabel, title=f"{FIGURES[name]}: {what}")
        zoom.set(xlabel="time (s)", ylabel="(m)")
        zoom.set_title(f"after the transient (t ≥ {t[k0]:.3g} s), y zoomed", fontsize="small", loc="left")
        handles.append(Line2D([], [], color="black", lw=0.8, label="on the slot"))
        _legend(fig, handles)
        save(fig, name)


def _after_transient(t, err, threshold_m: float = 0.5) -> int:
    """The first sample after which every vehicle's |err| stays below threshold_m (at
    least a tenth and at most four fifths into the run)."""
    bad = ~(np.abs(err) < threshold_m).all(axis=1)
    above = np.nonzero(bad)[0]
    k = above[-1] + 1 if len(above) else 0
    n = len(t)
    return int(min(max(k, n // 10), (4 * n) // 5))


def _fig1c_distances(r, height, save):
    sc, t, c = r.scenario, r.t_s, r.scenario.constraints
    names = [v.name for v in sc.vehicles]
    edges, d = _edge_distances(r)
    fig, ax = plt.subplots(figsize=(7.5, max(height, 0.2 * (len(edges) + 2) + 0.8)), layout="constrained")
    handles = [_plot(ax, t, d[:, k], label=f"{names[a - 1]}-{names[b - 1]}", **s)
               for k, ((a, b), s) in enumerate(zip(edges, curve_styles(len(edges))))]
    for bound in c.spacing_m:
        ax.axhline(bound, **BOUND)
    handles.append(Line2D([], [], label="bounds", **BOUND))
    ax.set(xlabel="time (s)", ylabel="distance (m)",
           title=f"{FIGURES['fig1c_distances.png']} (communicating neighbours)")
    ax.grid(alpha=0.3)
    _legend(fig, handles)
    save(fig, "fig1c_distances.png")


def _fig2_speeds(r, styles, height, save):
    sc, t, c = r.scenario, r.t_s, r.scenario.constraints
    v_ref = r.reference.speed_mps
    for name, signal, bounds, refv, axis in (
            ("fig2a_longitudinal_speed.png", "vx_mps", c.vx_mps, v_ref, "vx"),
            ("fig2b_lateral_speed.png", "vy_mps", c.vy_mps, np.zeros_like(t), "vy")):
        fig, ax = plt.subplots(figsize=(7.5, height), layout="constrained")
        speed = r.signal(signal)
        handles = [_plot(ax, t, speed[:, i], label=v.name, **styles[i]) for i, v in enumerate(sc.vehicles)]
        handles.append(_plot(ax, t, refv, color="black", ls=":", lw=1.2, label="reference"))
        for bound in bounds:
            ax.axhline(bound, **BOUND)
        handles.append(Line2D([], [], label="bounds", **BOUND))
        ax.set(xlabel="time (s)", ylabel=f"{axis} (m/s)", title=FIGURES[name])
        ax.grid(alpha=0.3)
        _legend(fig, handles)
        save(fig, name)


def _fig3_intervals(r, times, save):
    """Intervals between a vehicle's control updates against the time they end, on a
    log axis: the 1 ms intervals of a burst show as well as the 1 s ones."""
    sc = r.scenario
    n = len(sc.vehicles)
    rows, cols = _grid(n)
    w, h = (7.5 if cols == 1 else 3.0 * cols + 0.9), 1.45 * rows + 1.0
    fig, axes = plt.subplots(rows, cols, figsize=(w, h), sharex=True, sharey=True, squeeze=False)
    # fixed margins: no layout engine, which would cost more than the drawing of 16 panels
    _margins(fig, left=0.95, right=0.15, top=0.55, bottom=0.5, hspace=0.4, wspace=0.1)
    colours = vehicle_colours(n)
    for k in range(rows * cols):
        ax = axes.flat[k]
        if k >= n:
            ax.set_visible(False)
            above = axes.flat[k - cols]
            above.xaxis.set_tick_params(labelbottom=True)
            above.set_xlabel("time (s)")
            continue
        v = sc.vehicles[k]
        ev = _event_times(r, times, k)
        _log_y(ax)
        ax.yaxis.set_major_formatter(FuncFormatter(_duration_label))
        if len(ev) > 1:
            ts, dt = downsample_minmax(ev[1:], np.diff(ev))
            ax.plot(ts, dt, ls="none", marker=".", ms=3, color=colours[k])
            stats = f"{len(ev)} updates, shortest {_duration_label(np.diff(ev).min())}"
        else:
            stats = f"{len(ev)} update(s)"
        ax.set_title(stats, loc="right", fontsize="x-small")
        ax.set_title(v.name, loc="left", fontsize="small")
        ax.axhline(sc.step_s, color="0.4", ls=":", lw=1)
        ax.grid(alpha=0.3, which="major")
        ax.tick_params(labelsize="x-small")
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.suptitle(f"{FIGURES['fig3_inter_event_intervals.png']} (actuator frames on the bus; "
                 f"dotted: the {_duration_label(sc.step_s)} step)", fontsize="medium")
    fig.supylabel("interval between updates (log)", fontsize="small")
    save(fig, "fig3_inter_event_intervals.png")


def _duration_label(v, _pos=None) -> str:
    """A duration in seconds as a tick label: 1 ms, 10 ms, 0.1 s."""
    if v < 0.1:
        return f"{v * 1e3:.3g} ms"
    return f"{v:.3g} s"


def _margins(fig, left, right, top, bottom, hspace, wspace):
    """subplots_adjust with the margins in inches."""
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=left / w, right=1 - right / w, top=1 - top / h, bottom=bottom / h,
                        hspace=hspace, wspace=wspace)


def _detail_subset(r, times, z2n, k=4) -> list[tuple[int, str]]:
    """Up to k vehicles worth a close look: the leader, the most and the fewest updates,
    the largest |z2| after the first tenth of the run; the rest evenly spaced."""
    sc = r.scenario
    n = len(sc.vehicles)
    counts = np.array([len(_event_times(r, times, i)) for i in range(n)])
    picks: dict[int, str] = {sc.formation.pinned[0] - 1: "leader"}
    picks.setdefault(int(counts.argmax()), "most updates")
    picks.setdefault(int(counts.argmin()), "fewest updates")
    late = z2n[len(z2n) // 10:]
    if np.isfinite(late).any():
        peak = np.where(np.isfinite(late), late, -np.inf).max(axis=0)
        picks.setdefault(int(peak.argmax()), "largest late |z2|")
    for i in np.linspace(0, n - 1, k).astype(int):
        if len(picks) >= k:
            break
        picks.setdefault(int(i), "")
    return sorted(list(picks.items())[:k])


def _fig4_trigger(r, times, save):
    """Per vehicle |z2|, the trigger error |e| and the threshold it fires at, sigma(t) on
    the right axis, and the updates as ticks; beyond DETAIL_VEHICLES vehicles a heat map
    of |z2| of all of them, ticks per row, and panels for a few."""
    sc, t = r.scenario, r.t_s
    n = len(sc.vehicles)
    name = "fig4_trigger_z2_threshold.png"
    z2n = np.hypot(r.signal("z2_x"), r.signal("z2_y"))
    have_z2 = bool(np.isfinite(z2n).any())
    e = _vehicle_signal(r, "e_norm")
    thr = _vehicle_signal(r, "threshold")
    sigma = _vehicle_signal(r, "sigma")
    missing = [s for s, a in (("e_norm", e), ("threshold", thr), ("sigma", sigma)) if a is None]
    tr = sc.trigger
    eps = tr.eps if tr.mode in ("switched", "mixed") else None

    if n <= DETAIL_VEHICLES:
        detail = [(i, "") for i in range(n)]
        fig, axes = plt.subplots(n, 1, figsize=(8.5, 1.7 * n + 1.3), sharex=True, squeeze=False,
                                 layout="constrained")
        panels = list(axes[:, 0])
        heat_ax = None
    else:
        detail = _detail_subset(r, times, z2n)
        fig = plt.figure(figsize=(8.5, 0.18 * n + 1.7 * len(detail) + 2.0), layout="constrained")
        gs = fig.add_gridspec(1 + len(detail), 1, height_ratios=[max(2.0, 0.12 * n)] + [1.0] * len(detail))
        heat_ax = fig.add_subplot(gs[0])
        panels = [fig.add_subplot(gs[1 + j], sharex=heat_ax) for j in range(len(detail))]

    # one y range for every panel, set by |z2| and the threshold: |e| restarts from 0 at
    # every update, its zeros clip to the bottom
    vals = [a[:, [i for i, _ in detail]] for a in ((z2n, thr) if thr is not None else (z2n, e)) if a is not None]
    pos = np.concatenate([v[np.isfinite(v) & (v > 0)] for v in vals]) if vals else np.array([])
    if len(pos):
        top = pos.max() * 2
        bottom = max(np.percentile(pos, 0.5) / 3, top * 1e-6)
    else:
        top, bottom = 1.0, 1e-3

    if heat_ax is not None:
        _heat_map(heat_ax, r, times, z2n, fig)

    # sigma as the threshold's colour; on a right axis where there is no threshold
    sigma_norm = _sigma_norm(sigma) if sigma is not None and thr is not None else None
    sigma_axis = False
    for ax, (i, why) in zip(panels, detail):
        v = sc.vehicles[i]
        _log_y(ax, nonpositive="clip")
        ax.yaxis.set_major_formatter(FuncFormatter(_plain_label))
        ax.set_ylim(bottom, top)
        if e is not None and np.isfinite(e[:, i]).any():
            _plot(ax, t, e[:, i], color="0.5", lw=0.6, alpha=0.6, zorder=1)
        if thr is not None and np.isfinite(thr[:, i]).any():
            if sigma_norm is not None and np.isfinite(sigma[:, i]).any():
                _coloured_line(ax, t, thr[:, i], sigma[:, i], sigma_norm)
            else:
                _plot(ax, t, thr[:, i], color="black", lw=0.9, ls="--", zorder=2)
        if have_z2 and np.isfinite(z2n[:, i]).any():
            _plot(ax, t, z2n[:, i], color="tab:blue", lw=1.1, zorder=3)
        if eps is not None:
            ax.axhline(eps, color="tab:green", ls=":", lw=1)
        _event_ticks(ax, _event_times(r, times, i), color="tab:red", lw=0.5)
        if sigma is not None and sigma_norm is None and np.isfinite(sigma[:, i]).any():
            ax2 = ax.twinx()
            ts, ss = downsample_minmax(t, sigma[:, i])
            ax2.plot(ts, ss, color="tab:purple", lw=0.8, alpha=0.7, drawstyle="steps-post")
            _log_if_decades(ax2, sigma[:, i], decades=1.0)
            ax2.set_ylabel("sigma", fontsize="small", color="tab:purple")
            ax2.tick_params(axis="y", labelsize="x-small", colors="tab:purple")
            sigma_axis = True
        ax.set_ylabel(v.name + (f"\n({why})" if why else ""), fontsize="small")
        ax.tick_params(labelsize="x-small")
        ax.grid(alpha=0.3, which="major")
        if not have_z2:
            _note(ax, "z2 not recorded in this run (the ECU runs in another process)")
    panels[-1].set_xlabel("time (s)")
    if sigma_norm is not None:
        cb = fig.colorbar(ScalarMappable(sigma_norm, SIGMA_CMAP), ax=panels, pad=0.01, shrink=0.6, aspect=30)
        cb.set_label("sigma(t): the threshold's colour", fontsize="small")
        values = np.unique(sigma[np.isfinite(sigma)])
        if len(values) <= 6:
            cb.set_ticks(values, labels=[f"{x:g}" for x in values])
        cb.ax.yaxis.set_minor_locator(NullLocator())
        cb.ax.tick_params(labelsize="x-small")

    # the dynamic rule's error is the held command's acceleration error (m/s^2), not z2's
    dynamic = sc.trigger.mode == "dynamic"
    handles = [Line2D([], [], color="tab:blue", lw=1.1, label="|z2| (norm of both axes, no unit)")] if have_z2 else []
    if e is not None:
        handles.append(Line2D([], [], color="0.5", lw=0.8,
                              label="|e| = |zeta(t_k) − zeta(t)| [m/s^2]"
                              if dynamic else "|e| = |z2(t_k) − z2(t)|"))
    if thr is not None:
        coloured = sigma_norm is not None
        handles.append(Line2D([], [], color=SIGMA_CMAP(0.5) if coloured else "black", lw=1.1,
                              ls="-" if coloured else "--",
                              label=("threshold [m/s^2], eta included" if dynamic
                                     else "threshold: fires when |e| reaches it")
                              + (" (colour: sigma)" if coloured else "")))
    if sigma_axis:
        handles.append(Line2D([], [], color="tab:purple", lw=0.8, label="sigma(t) (right axis)"))
    if eps is not None:
        handles.append(Line2D([], [], color="tab:green", ls=":", lw=1,
                              label=f"|z2| = eps = {eps:g}: sigma switches"))
    handles.append(Line2D([], [], color="tab:red", lw=0, marker="|", markersize=8, label="update (actuator frame)"))
    title = f"{FIGURES[name]} ({tr.mode} rule)"
    if missing:
        title += f"; not recorded: {', '.join(missing)}"
    fig.suptitle(title, fontsize="medium")
    fig.legend(handles=handles, loc="outside lower center", ncol=2 if dynamic else 3, fontsize="small", frameon=False)
    save(fig, name)


# plasma without its pale yellow end, which would vanish on white
SIGMA_CMAP = ListedColormap(matplotlib.colormaps["plasma"](np.linspace(0.0, 0.82, 256)), name="sigma")


def _sigma_norm(sigma):
    """The colour scale of sigma: log where its values span more than a decade."""
    v = sigma[np.isfinite(sigma)]
    lo, hi = float(v.min()), float(v.max())
    if hi <= lo:
        lo, hi = lo - 0.5 * abs(lo or 1.0), hi + 0.5 * abs(hi or 1.0)
    if lo > 0 and hi / lo > 10:
        return LogNorm(lo, hi)
    return Normalize(lo, hi)


def _coloured_line(ax, t, y, c, norm, levels: int = 8):
    """y over t coloured by c (each segment by c at its start), downsampled on y. At most
    `levels` colours (c's own values where it has that few, else bins of the colour
    scale), one line each with the other segments masked: a handful of lines draw much
    quicker than a collection of thousands of segments."""
    idx = minmax_index(y)
    if idx is not None:
        t, y, c = t[idx], y[idx], c[idx]
    finite = np.isfinite(c)
    values = np.unique(c[finite])
    if len(values) > levels:
        u = np.clip(np.asarray(norm(c), dtype=float), 0.0, 1.0)
        k = np.minimum((u * levels).astype(int), levels - 1)
        centres = norm.inverse((np.arange(levels) + 0.5) / levels)
    else:
        k = np.searchsorted(values, c)
        centres = values
    k = np.where(finite, k, -1)
    for j, value in enumerate(centres):
        seg = k == j
        if not seg.any():
            continue
        draw = seg.copy()
        draw[1:] |= seg[:-1]            # a segment ends on the next sample
        ax.plot(t, np.where(draw, y, np.nan), color=SIGMA_CMAP(norm(value)), lw=1.1, zorder=2)


def _plain_label(v, _pos=None) -> str:
    """A log axis tick as a plain number (0.001, 0.1, 10): quicker to read and to draw than 10^n."""
    return f"{v:g}"


def _heat_map(ax, r, times, z2n, fig):
    """|z2| of every vehicle over time on a log colour scale (the largest value of each
    column, so peaks stay), the updates as ticks on each row."""
    sc, t = r.scenario, r.t_s
    n = len(sc.vehicles)
    cols = min(len(t), 1500)
    size = -(-len(t) // cols)
    cols = -(-len(t) // size)
    pad = cols * size - len(t)
    z = np.where(np.isfinite(z2n), z2n, -np.inf)
    z = np.concatenate([z, np.full((pad, n), -np.inf)]).reshape(cols, size, n).max(axis=1).T
    z[~np.isfinite(z)] = np.nan
    pos = z[np.isfinite(z) & (z > 0)]
    extent = (t[0], t[-1], n + 0.5, 0.5)
    if len(pos):
        norm = LogNorm(vmin=max(pos.min(), pos.max() * 1e-4), vmax=pos.max())
        im = ax.imshow(np.clip(z, norm.vmin, None), aspect="auto", interpolation="nearest", extent=extent,
                       norm=norm, cmap="viridis")
        fig.colorbar(im, ax=ax, label="|z2| (max per column)", pad=0.01)
    else:
        ax.set_xlim(t[0], t[-1])
        ax.set_ylim(n + 0.5, 0.5)
        _note(ax, "z2 not recorded in this run (the ECU runs in another process)")
    for i in range(n):
        ev = _thin(_event_times(r, times, i))
        if len(ev):
            ax.vlines(ev, i + 1.05, i + 1.45, color="white", lw=0.5)
    ax.set_yticks(range(1, n + 1), [v.name for v in sc.vehicles], fontsize="x-small")
    ax.set_title("all vehicles: |z2| (colour) and updates (white ticks)", fontsize="small")
    ax.tick_params(labelsize="x-small")


def _fig5_weights(r, styles, height, save):
    sc, t = r.scenario, r.t_s
    name = "fig5_weight_norms.png"
    w = _vehicle_signal(r, "w_norm")
    fig, ax = plt.subplots(figsize=(7.5, height), layout="constrained")
    ax.set(xlabel="time (s)", ylabel="‖W‖_F (Frobenius norm)",
           title=f"{FIGURES[name]}: each ECU's RBF network weights")
    ax.grid(alpha=0.3)
    if w is None:
        ax.set_xlim(t[0], t[-1])
        _note(ax, "w_norm not recorded in this run")
    else:
        handles = [_plot(ax, t, w[:, i], label=v.name, **styles[i])
                   for i, v in enumerate(sc.vehicles) if np.isfinite(w[:, i]).any()]
        if _log_if_decades(ax, w):
            ax.set_ylabel("‖W‖_F (Frobenius norm, log)")
        _legend(fig, handles)
    save(fig, name)


def _fig6_margins(r, styles, height, save):
    """Per vehicle the margin to each bound: below zero is a violation."""
    sc, t, c = r.scenario, r.t_s, r.scenario.constraints
    n = len(sc.vehicles)
    vx, vy = r.signal("vx_mps"), r.signal("vy_mps")
    edges, d = _edge_distances(r)
    d_lo = np.full((len(t), n), np.nan)
    d_hi = np.full((len(t), n), np.nan)
    for i in range(n):
        inc = [k for k, (a, b) in enumerate(edges) if i + 1 in (a, b)]
        if inc:
            d_lo[:, i] = d[:, inc].min(axis=1) - c.spacing_m[0]
            d_hi[:, i] = c.spacing_m[1] - d[:, inc].max(axis=1)
    rows = (("vx", "m/s", vx - c.vx_mps[0], c.vx_mps[1] - vx, "vx − vx_min", "vx_max − vx"),
            ("vy", "m/s", vy - c.vy_mps[0], c.vy_mps[1] - vy, "vy − vy_min", "vy_max − vy"),
            ("spacing", "m", d_lo, d_hi, "d − d_min (nearest neighbour)", "d_max − d (farthest neighbour)"))
    fig, axes = plt.subplots(3, 2, figsize=(10, max(height, 6.8)), sharex=True, squeeze=False,
                             layout="constrained")
    handles = None
    for row, (what, unit, lo, hi, lo_label, hi_label) in enumerate(rows):
        for col, (m, label) in enumerate(((lo, lo_label), (hi, hi_label))):
            ax = axes[row, col]
            hs = [_plot(ax, t, m[:, i], label=v.name, **styles[i]) for i, v in enumerate(sc.vehicles)]
            handles = handles or hs
            ax.axhline(0.0, color="red", lw=1.2)
            finite = np.isfinite(m)
            if finite.any():
                k, i = np.unravel_index(np.where(finite, m, np.inf).argmin(), m.shape)
                ax.plot(t[k], m[k, i], marker="o", ms=7, mfc="none", mec="red", mew=1.2, ls="none")
                ax.set_title(f"smallest {m[k, i]:.3g} {unit} ({sc.vehicles[i].name} at {t[k]:.2f} s)",
                             loc="right", fontsize="x-small")
                top = np.nanmax(m)
                ax.set_ylim(min(np.nanmin(m), 0.0) - 0.08 * max(top, 1e-9), top * 1.15 if top > 0 else 1.0)
            ax.axhspan(ax.get_ylim()[0], 0.0, color="red", alpha=0.07, lw=0)
            ax.set_ylabel(f"{label} ({unit})", fontsize="small")
            ax.tick_params(labelsize="x-small")
            ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.suptitle(f"{FIGURES['fig6_constraint_margins.png']}: distance to each bound per vehicle "
                 "(below the red zero line: violated)", fontsize="medium")
    _legend(fig, list(handles))
    save(fig, "fig6_constraint_margins.png")


# each drawer writes one or two of FIGURES; _DRAW_ORDER is FIGURES' order
_DRAWERS = {
    "fig1": lambda c, save: _fig1_tracking(c.r, c.styles, c.height, save),
    "fig1c": lambda c, save: _fig1c_distances(c.r, c.height, save),
    "fig2": lambda c, save: _fig2_speeds(c.r, c.styles, c.height, save),
    "fig3": lambda c, save: _fig3_intervals(c.r, c.times, save),
    "fig4": lambda c, save: _fig4_trigger(c.r, c.times, save),
    "fig5": lambda c, save: _fig5_weights(c.r, c.styles, c.height, save),
    "fig6": lambda c, save: _fig6_margins(c.r, c.styles, c.height, save),
}
_DRAW_ORDER = ("fig1", "fig1c", "fig2", "fig3", "fig4", "fig5", "fig6")
