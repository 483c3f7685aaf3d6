"""Scenario configuration: one plain dataclass per TOML table, each validating itself.

Defaults come from the runtime types they configure (control.law.Bounds, Gains,
control.rbf.RbfConfig, control.trigger.TriggerConfig, models.plant.PlantParams), so a
scenario section and the object built from it cannot drift apart. Every rule raises
InputError naming the key and the rule, before anything is simulated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from can_bus.timing import classic_bitrate_problem
from models.plant import PlantParams

from ..control.law import Bounds, Gains
from ..control.rbf import RbfConfig
from ..control.trigger import MODES, TriggerConfig
from ..errors import InputError
from .derive import initial_position, initial_velocity

# the DBC assigns 11-bit ids from 0x080 + n and 0x100 + n, 0x180 + n, 0x200 + n per vehicle
MAX_VEHICLES = 16

_PLANT = PlantParams()
_BOUNDS = Bounds()
_GAINS = Gains()
_RBF = RbfConfig()
_TRIGGER = TriggerConfig()


def _pair(key: str, v: list[float]) -> tuple[float, float]:
    if len(v) != 2:
        raise InputError(key, "must have exactly two entries")
    return v[0], v[1]


def _bounds(key: str, v: list[float]) -> tuple[float, float]:
    lo, hi = _pair(key, v)
    if lo >= hi:
        raise InputError(key, f"lower bound {lo} must be below upper bound {hi}")
    return lo, hi


def _positive(key: str, v: float):
    if not v > 0:
        raise InputError(key, f"must be > 0 (got {v})")


def _non_negative(key: str, v: float, why: str = ""):
    if v < 0:
        raise InputError(key, "must be >= 0" + (f" ({why})" if why else ""))


@dataclass
class ReferenceConfig:
    """Piecewise-linear reference speed of the formation (the pinned vehicles see it)."""
    times_s: list[float] = field(default_factory=lambda: [0.0, 25.0, 35.0])
    speeds_mps: list[float] = field(default_factory=lambda: [12.0, 12.0, 6.0])

    def validate(self) -> None:
        if len(self.times_s) != len(self.speeds_mps) or not self.times_s:
            raise InputError("reference.speeds_mps", "needs one speed per entry of reference.times_s")
        if any(b <= a for a, b in zip(self.times_s, self.times_s[1:])):
            raise InputError("reference.times_s", "must be strictly increasing")


@dataclass
class FormationConfig:
    edges: list[list[int]] = field(default_factory=lambda: [[1, 2], [2, 3], [3, 4], [4, 1]])
    edge_weight: float = 1.0           # a_ij of every edge
    pinned: list[int] = field(default_factory=lambda: [1])   # 1-based vehicles that see the reference
    pinning_weight: float = 1.0        # b_i

    def validate(self, n: int) -> set[tuple[int, int]]:
        """The edges as a set of sorted pairs, once they are valid for n vehicles."""
        seen = set()
        for e, edge in enumerate(self.edges):
            if len(edge) != 2 or not all(1 <= j <= n for j in edge) or edge[0] == edge[1]:
                raise InputError(f"formation.edges[{e}]", f"must be a pair of distinct vehicle numbers in 1..{n}")
            seen.add(tuple(sorted(edge)))
        if len(seen) != len(self.edges):
            raise InputError("formation.edges", "lists an edge twice")
        _positive("formation.edge_weight", self.edge_weight)
        _positive("formation.pinning_weight", self.pinning_weight)
        if not self.pinned or not all(1 <= j <= n for j in self.pinned):
            raise InputError("formation.pinned", f"needs at least one vehicle number in 1..{n}")
        if not _connected(n, seen):
            raise InputError("formation.edges", "the graph must be connected (the paper's Assumption 1)")
        return seen


@dataclass
class ConstraintsConfig:
    vx_mps: list[float] = field(default_factory=lambda: list(_BOUNDS.vx_mps))
    vy_mps: list[float] = field(default_factory=lambda: list(_BOUNDS.vy_mps))
    spacing_m: list[float] = field(default_factory=lambda: list(_BOUNDS.spacing_m))
    margin_mps: float = _BOUNDS.margin_mps

    def validate(self) -> None:
        _bounds("constraints.vx_mps", self.vx_mps)
        _bounds("constraints.vy_mps", self.vy_mps)
        sp = _bounds("constraints.spacing_m", self.spacing_m)
        if sp[0] <= 0:
            raise InputError("constraints.spacing_m", "lower bound must be > 0 m")
        _positive("constraints.margin_mps", self.margin_mps)


@dataclass
class RbfSection:
    nodes_x: int = _RBF.nodes_x
    nodes_y: int = _RBF.nodes_y
    width_scale: float = _RBF.width_scale
    gamma: float = _RBF.gamma
    sigma_leak_per_s: float = _RBF.sigma_leak_per_s

    def validate(self) -> None:
        for name in ("nodes_x", "nodes_y"):
            if getattr(self, name) < 1:
                raise InputError(f"controller.rbf.{name}", "must be >= 1")
        _positive("controller.rbf.width_scale", self.width_scale)
        _non_negative("controller.rbf.gamma", self.gamma)
        _positive("controller.rbf.sigma_leak_per_s", self.sigma_leak_per_s)


@dataclass
class ControllerConfig:
    k1_per_s: float = _GAINS.k1_per_s
    k2_per_s: float = _GAINS.k2_per_s
    kd_per_s: float = _GAINS.kd_per_s
    max_relative_speed_mps: float = _GAINS.max_relative_speed_mps
    rbf: RbfSection = field(default_factory=RbfSection)

    def validate(self) -> None:
        for name in ("k1_per_s", "k2_per_s"):
            _positive(f"controller.{name}", getattr(self, name))
        _positive("controller.max_relative_speed_mps", self.max_relative_speed_mps)
        _non_negative("controller.kd_per_s", self.kd_per_s)
        self.rbf.validate()


@dataclass
class TriggerSection:
    mode: str = _TRIGGER.mode
    delta1: float = _TRIGGER.delta1
    delta2: float = _TRIGGER.delta2
    eps: float = _TRIGGER.eps
    mu: float = _TRIGGER.mu
    fixed_delta: float = _TRIGGER.fixed_delta
    period_s: float = _TRIGGER.period_s
    max_silence_s: float = 0.0   # heartbeat: fire at the latest after this long (0: never)

    def validate(self) -> None:
        if self.mode not in MODES:
            raise InputError("trigger.mode", f"unknown mode {self.mode!r}; use one of {', '.join(MODES)}")
        if not 0 < self.delta1 < self.delta2 < 1:
            raise InputError("trigger.delta1", f"need 0 < delta1 < delta2 < 1 (got delta1={self.delta1}, "
                                               f"delta2={self.delta2})")
        _positive("trigger.eps", self.eps)
        _non_negative("trigger.mu", self.mu)
        if not 0 < self.fixed_delta < 1:
            raise InputError("trigger.fixed_delta", "need 0 < fixed_delta < 1")
        _positive("trigger.period_s", self.period_s)
        _non_negative("trigger.max_silence_s", self.max_silence_s, "0 disables the heartbeat")


@dataclass
class PlantSection:
    """Defaults for every vehicle's plant; a vehicle may override mass_kg."""
    drag_area_m2: float = _PLANT.drag_area_m2
    air_density_kgpm3: float = _PLANT.air_density_kgpm3
    rolling_coeff: float = _PLANT.rolling_coeff
    lateral_damping_nspm: float = _PLANT.lateral_damping_nspm
    disturbance_n: float = _PLANT.disturbance_n
    force_x_min_n: float = _PLANT.force_x_min_n
    force_x_max_n: float = _PLANT.force_x_max_n
    force_y_max_n: float = _PLANT.force_y_max_n
    # RK4 steps per communication step; a cap keeps a typo from hanging a run
    substeps: int = 1

    MAX_SUBSTEPS = 1000

    def validate(self) -> None:
        for name in ("drag_area_m2", "air_density_kgpm3", "rolling_coeff", "lateral_damping_nspm", "disturbance_n"):
            _non_negative(f"plant.{name}", getattr(self, name))
        if not self.force_x_min_n < 0 < self.force_x_max_n:
            raise InputError("plant.force_x_min_n", "need force_x_min_n < 0 < force_x_max_n")
        _positive("plant.force_y_max_n", self.force_y_max_n)
        if not 1 <= self.substeps <= self.MAX_SUBSTEPS:
            raise InputError("plant.substeps", f"must be in 1..{self.MAX_SUBSTEPS} (got {self.substeps})")


@dataclass
class BusSection:
    interface: str = ""     # empty: python-can's configuration, else the simulated 'simbus'
    channel: str = ""
    bitrate_bps: int = 500_000     # simbus: the bitrate of the simulated bus
    tx_queue_depth: int = 32       # simbus: frames each node can hold waiting for the bus
    state_timeout_s: float = 1.0   # a neighbour silent this long is reported and dropped

    def validate(self) -> None:
        _positive("bus.state_timeout_s", self.state_timeout_s)
        problem = classic_bitrate_problem(self.bitrate_bps)
        if problem:
            raise InputError("bus.bitrate_bps", problem)
        if self.tx_queue_depth < 1:
            raise InputError("bus.tx_queue_depth", "must be >= 1")


@dataclass
class VehicleConfig:
    name: str = ""
    mass_kg: float = _PLANT.mass_kg
    offset_m: list[float] = field(default_factory=lambda: [0.0, 0.0])
    initial_deviation_m: list[float] = field(default_factory=lambda: [0.0, 0.0])
    initial_speed_deviation_mps: list[float] = field(default_factory=lambda: [0.0, 0.0])

    def validate(self, key: str) -> None:
        _positive(f"{key}.mass_kg", self.mass_kg)
        _pair(f"{key}.offset_m", self.offset_m)
        _pair(f"{key}.initial_deviation_m", self.initial_deviation_m)
        _pair(f"{key}.initial_speed_deviation_mps", self.initial_speed_deviation_mps)


@dataclass
class Scenario:
    name: str = "scenario"
    description: str = ""
    duration_s: float = 50.0
    step_s: float = 0.001
    seed: int = 1
    trace_every_s: float = 0.01
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    formation: FormationConfig = field(default_factory=FormationConfig)
    constraints: ConstraintsConfig = field(default_factory=ConstraintsConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    trigger: TriggerSection = field(default_factory=TriggerSection)
    plant: PlantSection = field(default_factory=PlantSection)
    bus: BusSection = field(default_factory=BusSection)
    vehicles: list[VehicleConfig] = field(default_factory=list)

    @property
    def n_steps(self) -> int:
        return int(round(self.duration_s / self.step_s))

    def validate(self) -> None:
        """Every rule, in the order of the file; then the rules that join sections."""
        _positive("duration_s", self.duration_s)
        _positive("step_s", self.step_s)
        if self.step_s > self.duration_s:
            raise InputError("step_s", "must not exceed duration_s")
        _positive("trace_every_s", self.trace_every_s)
        self.reference.validate()
        self.constraints.validate()
        c = self.constraints
        vx, vy, sp = tuple(c.vx_mps), tuple(c.vy_mps), tuple(c.spacing_m)
        for i, v in enumerate(self.reference.speeds_mps):
            if not vx[0] + c.margin_mps < v < vx[1] - c.margin_mps:
                raise InputError(f"reference.speeds_mps[{i}]",
                                 f"{v} m/s must lie inside constraints.vx_mps {vx} by margin_mps")
        self.controller.validate()
        self.trigger.validate()
        self.plant.validate()
        self.bus.validate()
        n = len(self.vehicles)
        if n < 1:
            raise InputError("vehicles", "needs at least one [[vehicles]] entry")
        if n > MAX_VEHICLES:
            raise InputError("vehicles", f"at most {MAX_VEHICLES} vehicles (the DBC defines frames for "
                                         f"{MAX_VEHICLES})")
        names = set()
        for i, v in enumerate(self.vehicles):
            key = f"vehicles[{i}]"
            v.validate(key)
            if not v.name:
                v.name = f"AV{i + 1}"
            if v.name in names:
                raise InputError(f"{key}.name", f"duplicate vehicle name {v.name!r}")
            names.add(v.name)
            v0 = initial_velocity(self, i)
            if not vx[0] < v0[0] < vx[1]:
                raise InputError(f"{key}.initial_speed_deviation_mps",
                                 f"initial longitudinal speed {v0[0]:g} m/s lies outside constraints.vx_mps {vx}")
            if not vy[0] < v0[1] < vy[1]:
                raise InputError(f"{key}.initial_speed_deviation_mps",
                                 f"initial lateral speed {v0[1]:g} m/s lies outside constraints.vy_mps {vy}")
        for a, b in sorted(self.formation.validate(n)):
            pa, pb = initial_position(self, a - 1), initial_position(self, b - 1)
            d = math.hypot(pa[0] - pb[0], pa[1] - pb[1])
            va, vb = self.vehicles[a - 1], self.vehicles[b - 1]
            if not sp[0] < d < sp[1]:
                raise InputError(f"vehicles[{b - 1}].initial_deviation_m",
                                 f"initial spacing {d:.2f} m between {va.name} and {vb.name} lies outside "
                                 f"constraints.spacing_m {sp}")
            da = math.hypot(va.offset_m[0] - vb.offset_m[0], va.offset_m[1] - vb.offset_m[1])
            if not sp[0] < da < sp[1]:
                raise InputError("formation.edges", f"desired spacing {da:.2f} m of edge {a}-{b} lies outside "
                                                    f"constraints.spacing_m {sp}")


def _connected(n: int, edges) -> bool:
    adj = {i: set() for i in range(1, n + 1)}
    for a, b in edges:
        adj[a].add(b)
        adj[b].add(a)
    seen, todo = {1}, [1]
    while todo:
        for j in adj[todo.pop()] - seen:
            seen.add(j)
            todo.append(j)
    return len(seen) == n
