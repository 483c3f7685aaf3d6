"""The record of a run: every sampled signal and what crossed the bus.

One shape for every runtime: a SignalRecord holds the sample times t_s and signals
named "Component.variable" ("AV1.x_m", "AV1.z2_x", "CAN.frames_delivered"), each an
(n+1,) array at t_s; signal("x_m") stacks one variable of every component that has it
into an (n+1, N) array. RunResult (the in-process and the split runs) and
fmu_setm.fmi.fmi2.master.SystemResult (an exported system under this package's master) are
both SignalRecords.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import NamedTuple

import numpy as np

from fmu_setm.models.plant import OUTPUT_NAMES

from ..scenario import reference_profile


class SignalRecord(Mapping):
    """Sample times and named signals, read as a mapping "Component.variable" -> (n+1,)
    array. Subclasses say which components there are and which variables each has."""

    t_s: np.ndarray

    def components(self) -> tuple[str, ...]:
        """The components, in the order of signal()'s columns."""
        raise NotImplementedError

    def variables(self, component: str) -> tuple[str, ...]:
        """The variables recorded of component."""
        raise NotImplementedError

    def _column(self, component: str, variable: str) -> np.ndarray:
        """The (n+1,) samples of a recorded component.variable."""
        raise NotImplementedError

    def signal(self, name: str) -> np.ndarray:
        """(n+1, N): variable `name` of each of the N components that record it, in
        component order."""
        cols = [self._column(c, name) for c in self.components() if name in self.variables(c)]
        if not cols:
            raise KeyError(f"{name!r}: no component records this signal; "
                           f"signals are {', '.join(self._names()) or 'none'}")
        return np.stack(cols, axis=1)

    def signals(self, *names: str) -> np.ndarray:
        """(n+1, N, len(names)): signal(name) of each name, stacked on the last axis."""
        return np.stack([self.signal(n) for n in names], axis=-1)

    def _names(self) -> list[str]:
        return list(dict.fromkeys(v for c in self.components() for v in self.variables(c)))

    def __getitem__(self, key: str) -> np.ndarray:
        if isinstance(key, str):
            comp, dot, var = key.rpartition(".")
            if dot and comp in self.components() and var in self.variables(comp):
                return self._column(comp, var)
        comps = self.components()
        example = f"{comps[0]}.{self.variables(comps[0])[0]}" if comps and self.variables(comps[0]) else "AV1.x_m"
        raise KeyError(f"{key!r}: no such signal; keys are 'Component.variable' (e.g. {example!r}) "
                       f"with a component of {', '.join(comps) or 'none'}")

    def __iter__(self) -> Iterator[str]:
        return (f"{c}.{v}" for c in self.components() for v in self.variables(c))

    def to_pandas(self, layout: str = "wide"):
        """Every signal as a pandas DataFrame indexed by t_s [s]: columns (component,
        variable), or layout="long", one row per (t_s, component) (results.tables)."""
        from .tables import record_to_pandas
        return record_to_pandas(self, layout)

    def __len__(self) -> int:
        return sum(len(self.variables(c)) for c in self.components())


class ReferenceSamples(NamedTuple):
    """The scenario's reference profile at every sample time."""
    position_m: np.ndarray   # (n+1,) distance travelled on the reference [m]
    speed_mps: np.ndarray    # (n+1,) reference speed [m/s]


# the per-vehicle signals besides the plant outputs: name -> (RunResult field, axis)
_ERROR_SIGNALS = {
    "z1_x_m": ("z1", 0), "z1_y_m": ("z1", 1),       # the ECU FMU's output names
    "z2_x": ("z2", 0), "z2_y": ("z2", 1),
    "v_star_x_mps": ("v_star", 0), "v_star_y_mps": ("v_star", 1),
}
_EVENT_SIGNALS = ("fired", "applied")


@dataclass
class RunResult(SignalRecord):
    """A run of the in-process master or of the split rig. Signals per vehicle (the
    scenario's names, "AV1", ...): the plant outputs (models.plant.OUTPUT_NAMES), the
    ECU's errors z1_x_m, z1_y_m, z2_x, z2_y, v_star_x_mps, v_star_y_mps (NaN where the
    ECU runs elsewhere), and its events fired, applied (where recorded)."""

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
    # the same frames with their format (can_bus.busload.Frame: 29-bit ids, remote, FD),
    # as the monitor read them; None: every frame is an 11-bit data frame (or the bus,
    # simbus, keeps each transmission's format itself)
    frame_formats: list | None = None
    bus_frames: int = 0
    ecu_stats: list = field(default_factory=list)
    receiver_stats: list = field(default_factory=list)
    gateway_stats: dict = field(default_factory=dict)
    bus_config: dict = field(default_factory=dict)
    log_path: Path | None = None
    fmu_path: Path | None = None
    neighbour_silences: list = field(default_factory=list)   # (t_s, vehicle, neighbour)
    sim_stats: dict | None = None   # simbus only: transmissions, drops, queues
    # what the ECUs computed at every step besides z1, z2, v*: name -> (n+1, N), e.g.
    # e_norm, threshold, sigma (the trigger), w_norm (the RBF weights); None in the rig
    ecu_signals: dict | None = None
    # security (issue 11), all empty where a run has no protection, faults or detector,
    # so such a run summarises as before (results.summary.security_summary):
    # [security].mode as run (None: the scenario's)
    security_mode: str | None = None
    # fmu_setm.nodes.ids.IntrusionDetector.alarms: {t_s, id, kind, node, vehicle}
    alarms: list = field(default_factory=list)
    # receiver node ("GW", "ECU_2") -> its protection receiver's stats() (can_bus.protection)
    protection_stats: dict = field(default_factory=dict)
    # fmu_setm.faults: FaultPlan.stats() (lost_by_receiver, corrupted), plus "attacker":
    # AttackerStage.stats() (sent, refused) and "plan": FaultPlan.describe()
    fault_stats: dict = field(default_factory=dict)
    # sender node -> {id text: frames}, where the bus does not tell (a real bus: the rig
    # knows no senders); None: taken from sim_stats' transmissions (simbus)
    frames_by_sender: dict | None = None
    # nodes.gateway.Gateway.transitions: (t_s, vehicle index, entered) of every safe-state change
    safe_states: list = field(default_factory=list)
    # (t_s, vehicle, neighbour, why), 1-based: an ECU took a neighbour to its own sensors
    degraded: list = field(default_factory=list)

    OUTPUTS = OUTPUT_NAMES

    def components(self) -> tuple[str, ...]:
        return self._vehicles

    def variables(self, component: str) -> tuple[str, ...]:
        return self._variables if component in self._index else ()

    @cached_property
    def _vehicles(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.scenario.vehicles)

    @cached_property
    def _index(self) -> dict[str, int]:
        return {name: i for i, name in enumerate(self._vehicles)}

    @cached_property
    def _variables(self) -> tuple[str, ...]:
        events = tuple(n for n in _EVENT_SIGNALS if getattr(self, n) is not None)
        return OUTPUT_NAMES + tuple(_ERROR_SIGNALS) + events + tuple(self.ecu_signals or ())

    def signal(self, name: str) -> np.ndarray:
        """(n+1, N): signal `name` of every vehicle, in the scenario's order."""
        if name in OUTPUT_NAMES:
            return self.plant[:, :, OUTPUT_NAMES.index(name)]
        if name in _ERROR_SIGNALS:
            arr, axis = _ERROR_SIGNALS[name]
            return getattr(self, arr)[:, :, axis]
        if name in _EVENT_SIGNALS and getattr(self, name) is not None:
            return getattr(self, name)
        if self.ecu_signals and name in self.ecu_signals:
            return self.ecu_signals[name]
        raise KeyError(f"{name!r}: not a signal of this run; signals are {', '.join(self._variables)}")

    def _column(self, component: str, variable: str) -> np.ndarray:
        return self.signal(variable)[:, self._index[component]]

    @cached_property
    def reference(self) -> ReferenceSamples:
        """fmu_setm.scenario.reference_profile at every t_s, evaluated once."""
        ref = reference_profile(self.scenario)
        return ReferenceSamples(np.array([ref.position_m(t) for t in self.t_s], dtype=float),
                                np.array([ref.speed_mps(t) for t in self.t_s], dtype=float))
