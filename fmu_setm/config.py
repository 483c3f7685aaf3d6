"""Scenario configuration: plain dataclasses, loaded from TOML with the standard library.

Every key is checked: an unknown key, a wrong type or a value outside its rule raises
SetmError naming the key and the rule, before anything is simulated.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from models.reference import SpeedProfile

from .errors import SetmError
from .trigger import MODES


@dataclass
class ReferenceConfig:
    """Piecewise-linear reference speed of the formation (the pinned vehicles see it)."""
    times_s: list[float] = field(default_factory=lambda: [0.0, 25.0, 35.0])
    speeds_mps: list[float] = field(default_factory=lambda: [12.0, 12.0, 6.0])


@dataclass
class FormationConfig:
    edges: list[list[int]] = field(default_factory=lambda: [[1, 2], [2, 3], [3, 4], [4, 1]])
    edge_weight: float = 1.0           # a_ij of every edge
    pinned: list[int] = field(default_factory=lambda: [1])   # 1-based vehicles that see the reference
    pinning_weight: float = 1.0        # b_i


@dataclass
class ConstraintsConfig:
    vx_mps: list[float] = field(default_factory=lambda: [3.0, 16.0])
    vy_mps: list[float] = field(default_factory=lambda: [-1.5, 1.5])
    spacing_m: list[float] = field(default_factory=lambda: [5.0, 20.0])
    margin_mps: float = 0.05


@dataclass
class RbfSection:
    nodes_x: int = 7
    nodes_y: int = 5
    width_scale: float = 1.0
    gamma: float = 2.0
    sigma_leak_per_s: float = 0.05


@dataclass
class ControllerConfig:
    k1_per_s: float = 1.0
    k2_per_s: float = 4.0
    kd_per_s: float = 0.3
    max_relative_speed_mps: float = 0.8
    rbf: RbfSection = field(default_factory=RbfSection)


@dataclass
class TriggerSection:
    mode: str = "switched"
    delta1: float = 0.01
    delta2: float = 0.5
    eps: float = 0.05
    mu: float = 0.005
    fixed_delta: float = 0.01
    period_s: float = 0.001
    max_silence_s: float = 0.0   # heartbeat: fire at the latest after this long (0: never)


@dataclass
class PlantSection:
    """Defaults for every vehicle's plant; a vehicle may override mass_kg."""
    drag_area_m2: float = 0.7
    air_density_kgpm3: float = 1.225
    rolling_coeff: float = 0.012
    lateral_damping_nspm: float = 400.0
    disturbance_n: float = 150.0
    force_x_min_n: float = -9000.0
    force_x_max_n: float = 5400.0
    force_y_max_n: float = 3000.0
    substeps: int = 1


@dataclass
class BusSection:
    interface: str = ""     # empty: python-can's configuration, else the simulated 'simbus'
    channel: str = ""
    bitrate_bps: int = 500_000     # simbus: the bitrate of the simulated bus
    tx_queue_depth: int = 32       # simbus: frames each node can hold waiting for the bus
    state_timeout_s: float = 1.0   # a neighbour silent this long is reported


@dataclass
class VehicleConfig:
    name: str = ""
    mass_kg: float = 1800.0
    offset_m: list[float] = field(default_factory=lambda: [0.0, 0.0])
    initial_deviation_m: list[float] = field(default_factory=lambda: [0.0, 0.0])
    initial_speed_deviation_mps: list[float] = field(default_factory=lambda: [0.0, 0.0])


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


# ---- loading ------------------------------------------------------------------------

BUILTIN = ("paper", "platoon16")


def builtin_path(name: str):
    return resources.files("fmu_setm") / "scenarios" / f"{name}.toml"


def load_scenario(spec: str | Path) -> Scenario:
    """A built-in name ('paper') or a path to a TOML file."""
    return parse_scenario(*scenario_text(spec))


def scenario_text(spec: str | Path) -> tuple[str, str]:
    """(TOML text, source name) of a built-in name or a TOML file."""
    spec_str = str(spec)
    if spec_str in BUILTIN:
        return builtin_path(spec_str).read_text(encoding="utf-8"), spec_str
    path = Path(spec_str)
    if not path.is_file():
        raise SetmError(spec_str, f"no such scenario file; give a TOML file or one of: {', '.join(BUILTIN)}")
    return path.read_text(encoding="utf-8"), path.name


def parse_scenario(text: str, source: str = "scenario") -> Scenario:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SetmError(source, f"invalid TOML ({exc}); fix the syntax") from None
    sc = _build(Scenario, data, "")
    validate(sc)
    return sc


def _build(cls, data, prefix: str):
    if not isinstance(data, dict):
        raise SetmError(prefix.rstrip(".") or "scenario", "must be a table")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for key in data:
        if key not in names:
            raise SetmError(prefix + key, f"unknown key; known keys here: {', '.join(sorted(names))}")
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name in data:
            kwargs[f.name] = _coerce(hints[f.name], data[f.name], prefix + f.name)
    return cls(**kwargs)


def _coerce(tp, value, key: str):
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, key + ".")
    if origin is list:
        (item,) = typing.get_args(tp)
        if not isinstance(value, list):
            raise SetmError(key, "must be an array")
        if dataclasses.is_dataclass(item):
            return [_build(item, v, f"{key}[{i}].") for i, v in enumerate(value)]
        return [_coerce(item, v, f"{key}[{i}]") for i, v in enumerate(value)]
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SetmError(key, "must be a number")
        if not math.isfinite(value):
            raise SetmError(key, "must be finite")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise SetmError(key, "must be an integer")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise SetmError(key, "must be a string")
        return value
    raise TypeError(f"unsupported config type {tp}")  # a programming error, not input


def _pair(key: str, v: list[float]) -> tuple[float, float]:
    if len(v) != 2:
        raise SetmError(key, "must have exactly two entries")
    return v[0], v[1]


def _bounds(key: str, v: list[float]) -> tuple[float, float]:
    lo, hi = _pair(key, v)
    if lo >= hi:
        raise SetmError(key, f"lower bound {lo} must be below upper bound {hi}")
    return lo, hi


def _positive(key: str, v: float):
    if not v > 0:
        raise SetmError(key, f"must be > 0 (got {v})")


def validate(sc: Scenario) -> None:
    """Rules the dataclass types cannot express; each names its key."""
    _positive("duration_s", sc.duration_s)
    _positive("step_s", sc.step_s)
    if sc.step_s > sc.duration_s:
        raise SetmError("step_s", "must not exceed duration_s")
    _positive("trace_every_s", sc.trace_every_s)
    r = sc.reference
    if len(r.times_s) != len(r.speeds_mps) or not r.times_s:
        raise SetmError("reference.speeds_mps", "needs one speed per entry of reference.times_s")
    if any(b <= a for a, b in zip(r.times_s, r.times_s[1:])):
        raise SetmError("reference.times_s", "must be strictly increasing")
    c = sc.constraints
    vx = _bounds("constraints.vx_mps", c.vx_mps)
    vy = _bounds("constraints.vy_mps", c.vy_mps)
    sp = _bounds("constraints.spacing_m", c.spacing_m)
    if sp[0] <= 0:
        raise SetmError("constraints.spacing_m", "lower bound must be > 0 m")
    _positive("constraints.margin_mps", c.margin_mps)
    for i, v in enumerate(r.speeds_mps):
        if not vx[0] + c.margin_mps < v < vx[1] - c.margin_mps:
            raise SetmError(f"reference.speeds_mps[{i}]",
                            f"{v} m/s must lie inside constraints.vx_mps {vx} by margin_mps")
    k = sc.controller
    for name in ("k1_per_s", "k2_per_s"):
        _positive(f"controller.{name}", getattr(k, name))
    _positive("controller.max_relative_speed_mps", k.max_relative_speed_mps)
    if k.kd_per_s < 0:
        raise SetmError("controller.kd_per_s", "must be >= 0")
    for name in ("nodes_x", "nodes_y"):
        if getattr(k.rbf, name) < 1:
            raise SetmError(f"controller.rbf.{name}", "must be >= 1")
    _positive("controller.rbf.width_scale", k.rbf.width_scale)
    if k.rbf.gamma < 0:
        raise SetmError("controller.rbf.gamma", "must be >= 0")
    _positive("controller.rbf.sigma_leak_per_s", k.rbf.sigma_leak_per_s)
    t = sc.trigger
    if t.mode not in MODES:
        raise SetmError("trigger.mode", f"unknown mode {t.mode!r}; use one of {', '.join(MODES)}")
    if not 0 < t.delta1 < t.delta2 < 1:
        raise SetmError("trigger.delta1", f"need 0 < delta1 < delta2 < 1 (got delta1={t.delta1}, delta2={t.delta2})")
    _positive("trigger.eps", t.eps)
    if t.mu < 0:
        raise SetmError("trigger.mu", "must be >= 0")
    if not 0 < t.fixed_delta < 1:
        raise SetmError("trigger.fixed_delta", "need 0 < fixed_delta < 1")
    _positive("trigger.period_s", t.period_s)
    if t.max_silence_s < 0:
        raise SetmError("trigger.max_silence_s", "must be >= 0 (0 disables the heartbeat)")
    p = sc.plant
    for name in ("drag_area_m2", "air_density_kgpm3", "rolling_coeff", "lateral_damping_nspm", "disturbance_n"):
        if getattr(p, name) < 0:
            raise SetmError(f"plant.{name}", "must be >= 0")
    if not p.force_x_min_n < 0 < p.force_x_max_n:
        raise SetmError("plant.force_x_min_n", "need force_x_min_n < 0 < force_x_max_n")
    _positive("plant.force_y_max_n", p.force_y_max_n)
    if p.substeps < 1:
        raise SetmError("plant.substeps", "must be >= 1")
    _positive("bus.state_timeout_s", sc.bus.state_timeout_s)
    if sc.bus.bitrate_bps <= 0 or sc.bus.bitrate_bps > 1_000_000:
        raise SetmError("bus.bitrate_bps", "classic CAN runs at 1 .. 1,000,000 bit/s")
    if sc.bus.tx_queue_depth < 1:
        raise SetmError("bus.tx_queue_depth", "must be >= 1")
    n = len(sc.vehicles)
    if n < 1:
        raise SetmError("vehicles", "needs at least one [[vehicles]] entry")
    if n > 16:
        raise SetmError("vehicles", "at most 16 vehicles (the DBC defines frames for 16)")
    names = set()
    for i, v in enumerate(sc.vehicles):
        key = f"vehicles[{i}]"
        _positive(f"{key}.mass_kg", v.mass_kg)
        _pair(f"{key}.offset_m", v.offset_m)
        _pair(f"{key}.initial_deviation_m", v.initial_deviation_m)
        _pair(f"{key}.initial_speed_deviation_mps", v.initial_speed_deviation_mps)
        if not v.name:
            v.name = f"AV{i + 1}"
        if v.name in names:
            raise SetmError(f"{key}.name", f"duplicate vehicle name {v.name!r}")
        names.add(v.name)
        v0 = initial_velocity(sc, i)
        if not vx[0] < v0[0] < vx[1]:
            raise SetmError(f"{key}.initial_speed_deviation_mps",
                            f"initial longitudinal speed {v0[0]:g} m/s lies outside constraints.vx_mps {vx}")
        if not vy[0] < v0[1] < vy[1]:
            raise SetmError(f"{key}.initial_speed_deviation_mps",
                            f"initial lateral speed {v0[1]:g} m/s lies outside constraints.vy_mps {vy}")
    f = sc.formation
    seen = set()
    for e, edge in enumerate(f.edges):
        if len(edge) != 2 or not all(1 <= j <= n for j in edge) or edge[0] == edge[1]:
            raise SetmError(f"formation.edges[{e}]", f"must be a pair of distinct vehicle numbers in 1..{n}")
        seen.add(tuple(sorted(edge)))
    if len(seen) != len(f.edges):
        raise SetmError("formation.edges", "lists an edge twice")
    _positive("formation.edge_weight", f.edge_weight)
    _positive("formation.pinning_weight", f.pinning_weight)
    if not f.pinned or not all(1 <= j <= n for j in f.pinned):
        raise SetmError("formation.pinned", f"needs at least one vehicle number in 1..{n}")
    if not _connected(n, seen):
        raise SetmError("formation.edges", "the graph must be connected (the paper's Assumption 1)")
    for a, b in sorted(seen):
        pa, pb = initial_position(sc, a - 1), initial_position(sc, b - 1)
        d = math.hypot(pa[0] - pb[0], pa[1] - pb[1])
        if not sp[0] < d < sp[1]:
            raise SetmError(f"vehicles[{b - 1}].initial_deviation_m",
                            f"initial spacing {d:.2f} m between {sc.vehicles[a-1].name} and "
                            f"{sc.vehicles[b-1].name} lies outside constraints.spacing_m {sp}")
        da = math.hypot(sc.vehicles[a-1].offset_m[0] - sc.vehicles[b-1].offset_m[0],
                        sc.vehicles[a-1].offset_m[1] - sc.vehicles[b-1].offset_m[1])
        if not sp[0] < da < sp[1]:
            raise SetmError("formation.edges", f"desired spacing {da:.2f} m of edge {a}-{b} lies outside constraints.spacing_m {sp}")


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


def initial_position(sc: Scenario, i: int) -> tuple[float, float]:
    v = sc.vehicles[i]
    return v.offset_m[0] + v.initial_deviation_m[0], v.offset_m[1] + v.initial_deviation_m[1]


def initial_velocity(sc: Scenario, i: int) -> tuple[float, float]:
    v = sc.vehicles[i]
    return sc.reference.speeds_mps[0] + v.initial_speed_deviation_mps[0], v.initial_speed_deviation_mps[1]


def neighbours_of(sc: Scenario, i: int) -> list[int]:
    """0-based neighbour indices of 0-based vehicle i, in edge order."""
    out = []
    for a, b in sc.formation.edges:
        if a - 1 == i:
            out.append(b - 1)
        elif b - 1 == i:
            out.append(a - 1)
    return out


def reference_profile(sc: Scenario) -> SpeedProfile:
    """The scenario's reference speed profile, integrated exactly for its position."""
    return SpeedProfile(tuple(sc.reference.times_s), tuple(sc.reference.speeds_mps))


def neighbour_slots(sc: Scenario, i: int) -> list[int]:
    """0-based neighbours of 0-based vehicle i in slot order (ascending): slot k + 1 of
    its ECU FMU carries the state frames of the k-th of them."""
    return sorted(neighbours_of(sc, i))


def slot_count(sc: Scenario) -> int:
    """Neighbour slots of the ECU FMU: the most neighbours any vehicle has."""
    return max(len(neighbours_of(sc, i)) for i in range(len(sc.vehicles)))


def with_trigger_mode(sc: Scenario, mode: str, **overrides) -> Scenario:
    return dataclasses.replace(sc, trigger=dataclasses.replace(sc.trigger, mode=mode, **overrides))
