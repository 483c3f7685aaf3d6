"""The record of a run: every sampled signal and what crossed the bus."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from models.plant import OUTPUT_NAMES


@dataclass
class RunResult:
    scenario: object
    t_s: np.ndarray                 # (n+1,) sample times [s]
    plant: np.ndarray               # (n+1, N, len(OUTPUT_NAMES)) plant outputs
    z1: np.ndarray                  # (n+1, N, 2) formation error [m] (NaN where the ECU runs elsewhere)
    z2: np.ndarray                  # (n+1, N, 2) transformed speed error
    v_star: np.ndarray              # (n+1, N, 2) virtual velocity [m/s]
    # 1 where vehicle i's ECU fired at step k; None where the ECUs run in other processes
    fired: np.ndarray | None
    # 1 where the gateway applied a new command of vehicle i at step k (every runtime)
    applied: np.ndarray | None = None
    frames: list = field(default_factory=list)   # (t_s, frame_id, data) of every frame on the bus
    bus_frames: int = 0
    ecu_stats: list = field(default_factory=list)
    receiver_stats: list = field(default_factory=list)
    gateway_stats: dict = field(default_factory=dict)
    bus_config: dict = field(default_factory=dict)
    log_path: Path | None = None
    fmu_path: Path | None = None
    neighbour_silences: list = field(default_factory=list)   # (t_s, vehicle, neighbour)
    sim_stats: dict | None = None   # simbus only: transmissions, drops, queues

    OUTPUTS = OUTPUT_NAMES
