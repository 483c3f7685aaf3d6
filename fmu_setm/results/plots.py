"""The paper's figures 1 to 3 as PNG files."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display needed, in CI or over ssh
import matplotlib.pyplot as plt
import numpy as np

from can_bus.dbc import actuator_frame_id

from .record import RunResult
from .summary import edge_distances_m, frame_times

FIGURES = {
    "fig1a_longitudinal_tracking.png": "Longitudinal tracking",
    "fig1b_lateral_tracking.png": "Lateral tracking",
    "fig1c_distances.png": "Inter-vehicle distances",
    "fig2a_longitudinal_speed.png": "Longitudinal speed",
    "fig2b_lateral_speed.png": "Lateral speed",
    "fig3_inter_event_intervals.png": "Inter-event intervals",
}


def write_figures(r: RunResult, out_dir: Path) -> list[str]:
    sc = r.scenario
    t = r.t_s
    p_ref, v_ref = r.reference
    x, y = r.signal("x_m"), r.signal("y_m")
    names = [v.name for v in sc.vehicles]
    c = sc.constraints
    written = []

    def save(fig, name):
        fig.tight_layout()
        fig.savefig(out_dir / name, dpi=110)
        plt.close(fig)
        written.append(name)

    fig, ax = plt.subplots(figsize=(7, 4))
    for i, v in enumerate(sc.vehicles):
        line, = ax.plot(t, x[:, i] - p_ref, label=v.name)
        ax.axhline(v.offset_m[0], color=line.get_color(), ls="--", lw=0.8)
    ax.set(xlabel="time (s)", ylabel="x - reference position (m)", title=FIGURES["fig1a_longitudinal_tracking.png"])
    ax.legend()
    save(fig, "fig1a_longitudinal_tracking.png")

    fig, ax = plt.subplots(figsize=(7, 4))
    for i, v in enumerate(sc.vehicles):
        line, = ax.plot(t, y[:, i], label=v.name)
        ax.axhline(v.offset_m[1], color=line.get_color(), ls="--", lw=0.8)
    ax.set(xlabel="time (s)", ylabel="y (m)", title=FIGURES["fig1b_lateral_tracking.png"])
    ax.legend()
    save(fig, "fig1b_lateral_tracking.png")

    fig, ax = plt.subplots(figsize=(7, 4))
    edges, d = edge_distances_m(r)
    for k, (a, b) in enumerate(edges):
        ax.plot(t, d[:, k], label=f"{names[a - 1]}-{names[b - 1]}")
    for bound in c.spacing_m:
        ax.axhline(bound, color="red", ls="--", lw=1)
    ax.set(xlabel="time (s)", ylabel="distance (m)", title=FIGURES["fig1c_distances.png"])
    ax.legend()
    save(fig, "fig1c_distances.png")

    for name, signal, bounds, refv in (("fig2a_longitudinal_speed.png", "vx_mps", c.vx_mps, v_ref),
                                       ("fig2b_lateral_speed.png", "vy_mps", c.vy_mps, np.zeros_like(t))):
        fig, ax = plt.subplots(figsize=(7, 4))
        speed = r.signal(signal)
        for i, v in enumerate(sc.vehicles):
            ax.plot(t, speed[:, i], label=v.name)
        ax.plot(t, refv, color="black", ls=":", lw=1, label="reference")
        for bound in bounds:
            ax.axhline(bound, color="red", ls="--", lw=1)
        ax.set(xlabel="time (s)", ylabel="speed (m/s)", title=FIGURES[name])
        ax.legend()
        save(fig, name)

    fig, axes = plt.subplots(len(names), 1, figsize=(7, 1.6 * len(names) + 1), sharex=True, squeeze=False)
    times = frame_times(r)
    for i, v in enumerate(sc.vehicles):
        ax = axes[i, 0]
        ev = times.get(actuator_frame_id(i + 1), np.array([]))
        if len(ev) > 1:
            ax.stem(ev[1:], np.diff(ev), markerfmt=".", basefmt=" ")
        ax.set_ylabel(f"{v.name} (s)")
    axes[-1, 0].set_xlabel("time (s)")
    axes[0, 0].set_title(FIGURES["fig3_inter_event_intervals.png"] + " (actuator frames on the bus)")
    save(fig, "fig3_inter_event_intervals.png")
    return written
