"""Scenario configuration: one plain dataclass per TOML table, each validating itself.

Defaults come from the runtime types they configure (control.law.Bounds, Gains,
control.rbf.RbfConfig, control.trigger.TriggerConfig, models.plant.PlantParams), so a
scenario section and the object built from it cannot drift apart. Every rule raises
InputError naming the key and the rule, before anything is simulated.
"""

from __future__ import annotations

import math
import random
from dataclasses import MISSING, dataclass, field

from fmu_setm.can_bus.timing import CLASSIC_BITRATE_MAX_BPS, CLASSIC_BITRATE_MIN_BPS, classic_bitrate_problem
from fmu_setm.models.plant import PlantParams

from ..control.law import SPACING_BARRIERS, Bounds, Gains
from ..control.rbf import LEARNING_SIGNALS, RbfConfig
from ..control.trigger import MODES, STATE_POLICIES, TriggerConfig
from ..errors import InputError
from .derive import initial_position, initial_velocity
from .feasibility import check_feasible

# the DBC assigns 11-bit ids from 0x080 + n and 0x100 + n, 0x180 + n, 0x200 + n per vehicle
# (disjoint up to n = 127); can_bus.dbc.DBC_VEHICLES is the number it defines frames for
MAX_VEHICLES = 64
# the lateral position a state frame carries (can_bus.dbc, VehicleState_n.PosY) [m]
STATE_POSY_RANGE_M = (-10.0, 30.95)

TOPOLOGIES = ("edges", "ring", "predecessor-follower", "bidirectional")
LANE_COUPLINGS = ("none", "leaders", "beside")
PINNED_RULES = ("lane-leaders", "all")
# the paper's square: AV1-AV2-AV3-AV4-AV1, the edges when [formation] names none
PAPER_EDGES = ((1, 2), (2, 3), (3, 4), (4, 1))

_PLANT = PlantParams()
_BOUNDS = Bounds()
_GAINS = Gains()
_RBF = RbfConfig()
_TRIGGER = TriggerConfig()


def key(default=MISSING, unit: str = "-", meaning: str = "", *, limits: str = "", choices: tuple = (),
        length: int | None = None, factory=MISSING):
    """A scenario key: a dataclass field that carries what the reference says of it
    (scenario.reference writes docs/scenario.md and the JSON Schema from these, and
    tests/test_reference.py fails on a field without them). unit: "-" for none;
    meaning: one line; limits: the interval the value (or each number of a list) lies
    in, "(0, inf)", "[1, 14]", "[0.001, 2.048)"; choices: the strings it may be; length:
    the entries of each innermost list. The rules that join keys stay in validate()."""
    return field(default=default, default_factory=factory,
                 metadata={"unit": unit, "meaning": meaning, "limits": limits, "choices": tuple(choices),
                           "length": length})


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


# what a road vehicle's mass can be [kg]: below, the plant's accelerations under the
# force limits leave every float range the FMU checks (a mass of 1e-300 kg made the
# first doStep refuse with no reason given)
VEHICLE_MASS_RANGE_KG = (50.0, 1.0e5)
_MASS_LIMITS = f"[{VEHICLE_MASS_RANGE_KG[0]:g}, {VEHICLE_MASS_RANGE_KG[1]:g}]"


def _vehicle_mass(key: str, v: float):
    lo, hi = VEHICLE_MASS_RANGE_KG
    if not lo <= v <= hi:   # NaN fails too
        raise InputError(key, f"must be in {lo:g}..{hi:g} kg, a road vehicle's mass (got {v:g})")


def _non_negative(key: str, v: float, why: str = ""):
    if v < 0:
        raise InputError(key, "must be >= 0" + (f" ({why})" if why else ""))


@dataclass
class ReferenceConfig:
    """Piecewise-linear reference speed of the formation (the pinned vehicles see it)."""
    times_s: list[float] = key(factory=lambda: [0.0, 25.0, 35.0], unit="s", meaning=(
        "the breakpoints of the reference speed, strictly increasing; linear between them, "
        "held after the last"))
    speeds_mps: list[float] = key(factory=lambda: [12.0, 12.0, 6.0], unit="m/s", meaning=(
        "the reference speed at each of times_s, inside constraints.vx_mps by margin_mps"))

    def validate(self) -> None:
        if len(self.times_s) != len(self.speeds_mps) or not self.times_s:
            raise InputError("reference.speeds_mps", "needs one speed per entry of reference.times_s")
        if any(b <= a for a, b in zip(self.times_s, self.times_s[1:])):
            raise InputError("reference.times_s", "must be strictly increasing")


@dataclass
class FormationConfig:
    """Who listens to whom, and who sees the reference.

    topology: "edges" takes `edges` as written (default: the paper's ring of four);
    "ring" links 1-2-...-N-1 by vehicle number; "predecessor-follower" lets every vehicle
    listen to the one ahead of it in its lane (directed); "bidirectional" links each
    vehicle with the ones ahead and behind in its lane. A lane is the vehicles of one
    lateral offset, ordered by longitudinal offset (larger is ahead: the platoon drives
    towards +x); lanes are adjacent in the order of their lateral offsets. lane_coupling
    (lane topologies only) adds links between adjacent lanes: "leaders" between their
    front vehicles, "beside" between every two vehicles of the same rank.

    directed: an edge [i, j] means i listens to j (only i's law uses j); undirected, both
    do. Set by the topology; a key of topology = "edges" only.

    pinned: vehicle numbers that see the reference, or "lane-leaders" (the front vehicle
    of every lane) or "all". The first one is the leader the formation error is measured
    from.

    After validate(), edges, directed and pinned hold what the topology and the rule
    resolved to (validating again is a no-op), so every consumer reads plain lists.
    """
    topology: str = key("edges", meaning=(
        "who talks to whom: \"edges\" as listed in edges, or made from the vehicles' numbers "
        "(\"ring\") or lanes (\"predecessor-follower\", directed; \"bidirectional\")"),
        choices=TOPOLOGIES)
    edges: list[list[int]] | None = key(None, meaning=(
        "pairs [i, j] of 1-based vehicle numbers that talk; unset: the topology's (for "
        "\"edges\" the paper's square [[1, 2], [2, 3], [3, 4], [4, 1]]); topology = \"edges\" only"),
        limits="[1, inf)", length=2)
    directed: bool | None = key(None, meaning=(
        "true: an edge [i, j] means i listens to j, not j to i; unset: the topology's (for "
        "\"edges\" undirected); topology = \"edges\" only"))
    lane_coupling: str = key("none", meaning=(
        "lane topologies: links between adjacent lanes, between their front vehicles "
        "(\"leaders\") or every two vehicles of the same rank (\"beside\")"), choices=LANE_COUPLINGS)
    edge_weight: float = key(1.0, meaning="a_ij, the weight of every edge in the law", limits="(0, inf)")
    pinned: list[int] | str = key(factory=lambda: [1], meaning=(
        "the vehicles that see the reference: 1-based numbers, or \"lane-leaders\" or \"all\"; the "
        "first is the leader the formation error is measured from"), limits="[1, inf)", choices=PINNED_RULES)
    pinning_weight: float = key(1.0, meaning="b_i, the weight of the reference in a pinned vehicle's law",
                                limits="(0, inf)")

    def validate(self, offsets: list[tuple[float, float]]) -> set[tuple[int, int]]:
        """The edges as a set of sorted pairs (whatever the direction), once they are
        valid for the vehicles at these offsets (1-based vehicle k at offsets[k - 1])."""
        n = len(offsets)
        if self.topology not in TOPOLOGIES:
            raise InputError("formation.topology", f"unknown topology {self.topology!r}; use one of "
                                                   f"{', '.join(TOPOLOGIES)}")
        if self.lane_coupling not in LANE_COUPLINGS:
            raise InputError("formation.lane_coupling", f"unknown coupling {self.lane_coupling!r}; use one of "
                                                        f"{', '.join(LANE_COUPLINGS)}")
        if self.lane_coupling != "none" and self.topology not in ("predecessor-follower", "bidirectional"):
            raise InputError("formation.lane_coupling", "couples lanes of topology = \"predecessor-follower\" or "
                                                        f"\"bidirectional\" only (topology is {self.topology!r})")
        if self.topology == "edges":
            if self.edges is None:
                self.edges = [list(e) for e in PAPER_EDGES]
            if self.directed is None:
                self.directed = False
        else:
            generated, directed = topology_edges(self.topology, offsets, self.lane_coupling)
            if self.edges is not None and self.edges != generated:
                raise InputError("formation.edges", f"topology = {self.topology!r} makes the edges; give edges "
                                                    "only with topology = \"edges\"")
            if self.directed is not None and self.directed != directed:
                raise InputError("formation.directed", f"topology = {self.topology!r} is "
                                                       f"{'directed' if directed else 'undirected'}; give directed "
                                                       "only with topology = \"edges\"")
            self.edges, self.directed = generated, directed
        seen, pairs = set(), set()
        for e, edge in enumerate(self.edges):
            if len(edge) != 2 or not all(1 <= j <= n for j in edge) or edge[0] == edge[1]:
                raise InputError(f"formation.edges[{e}]", f"must be a pair of distinct vehicle numbers in 1..{n}")
            seen.add(tuple(edge) if self.directed else tuple(sorted(edge)))
            pairs.add(tuple(sorted(edge)))
        if len(seen) != len(self.edges):
            raise InputError("formation.edges", "lists an edge twice")
        _positive("formation.edge_weight", self.edge_weight)
        _positive("formation.pinning_weight", self.pinning_weight)
        self.pinned = self._pinned(offsets)
        unreached = _unreached(n, self.edges, self.directed, self.pinned)
        if unreached:
            listed = ", ".join(map(str, unreached[:8])) + (", ..." if len(unreached) > 8 else "")
            if self.directed:
                raise InputError("formation.pinned", f"vehicles {listed} hear no pinned vehicle: each needs a path "
                                                     "of edges [follower, predecessor] to one (pin more, e.g. "
                                                     "pinned = \"lane-leaders\", or couple the lanes)")
            raise InputError("formation.edges", f"the graph must be connected (the paper's Assumption 1): vehicles "
                                                f"{listed} are not connected to a pinned vehicle")
        return pairs

    def _pinned(self, offsets) -> list[int]:
        n = len(offsets)
        if isinstance(self.pinned, str):
            if self.pinned == "all":
                return list(range(1, n + 1))
            if self.pinned == "lane-leaders":
                return [lane[0] for lane in lanes_of(offsets)]
            raise InputError("formation.pinned", f"unknown rule {self.pinned!r}; give vehicle numbers or one of "
                                                 f"{', '.join(map(repr, PINNED_RULES))}")
        if not self.pinned or not all(1 <= j <= n for j in self.pinned):
            raise InputError("formation.pinned", f"needs at least one vehicle number in 1..{n}")
        if len(set(self.pinned)) != len(self.pinned):
            raise InputError("formation.pinned", "lists a vehicle twice")
        return list(self.pinned)


def lanes_of(offsets: list[tuple[float, float]]) -> list[list[int]]:
    """1-based vehicle numbers by lane: lanes in the order of their lateral offsets, each
    front (largest longitudinal offset) first; vehicles of one lateral offset share a
    lane."""
    by_y: dict[float, list[int]] = {}
    for k, (x, y) in enumerate(offsets, start=1):
        by_y.setdefault(round(y, 6), []).append(k)
    return [sorted(by_y[y], key=lambda k: (-offsets[k - 1][0], k)) for y in sorted(by_y)]


def topology_edges(topology: str, offsets: list[tuple[float, float]],
                   lane_coupling: str = "none") -> tuple[list[list[int]], bool]:
    """(edges, directed) of a named topology for vehicles at these offsets. Directed
    edges are [follower, predecessor]: the follower listens."""
    n = len(offsets)
    if topology == "ring":
        if n < 3:
            return [[1, 2]] if n == 2 else [], False
        return [[k, k + 1] for k in range(1, n)] + [[n, 1]], False
    directed = topology == "predecessor-follower"
    lanes = lanes_of(offsets)
    edges = []
    for lane in lanes:
        edges += [[b, a] for a, b in zip(lane, lane[1:])] if directed else [[a, b] for a, b in zip(lane, lane[1:])]
    for left, right in zip(lanes, lanes[1:]):
        ranks = {"none": 0, "leaders": 1, "beside": min(len(left), len(right))}[lane_coupling]
        for a, b in zip(left[:ranks], right[:ranks]):
            edges += [[a, b], [b, a]] if directed else [[a, b]]
    return edges, directed


def _unreached(n: int, edges, directed: bool, pinned) -> list[int]:
    """Vehicles with no path to a pinned one (directed: along [listener, source])."""
    heard_from: dict[int, set[int]] = {i: set() for i in range(1, n + 1)}
    for a, b in edges:
        heard_from[b].add(a)        # a listens to b: b's information reaches a
        if not directed:
            heard_from[a].add(b)
    seen, todo = set(pinned), list(pinned)
    while todo:
        for j in heard_from[todo.pop()] - seen:
            seen.add(j)
            todo.append(j)
    return [i for i in range(1, n + 1) if i not in seen]


@dataclass
class ConstraintsConfig:
    vx_mps: list[float] = key(factory=lambda: list(_BOUNDS.vx_mps), unit="m/s", meaning=(
        "[lower, upper] bound of every vehicle's longitudinal speed"), length=2)
    vy_mps: list[float] = key(factory=lambda: list(_BOUNDS.vy_mps), unit="m/s", meaning=(
        "[lower, upper] bound of every vehicle's lateral speed"), length=2)
    spacing_m: list[float] = key(factory=lambda: list(_BOUNDS.spacing_m), unit="m", meaning=(
        "[lower, upper] bound of the distance between the two vehicles of an edge"),
        limits="(0, inf)", length=2)
    margin_mps: float = key(_BOUNDS.margin_mps, "m/s", (
        "the paper's eta: the virtual velocity is kept this far inside the speed bounds"), limits="(0, inf)")
    # the safety filter also at the actuator, every step, from the vehicle's own sensors
    # (nodes.gateway.Gateway.filter_held): a held command cannot cross a bound between events
    at_actuator: bool = key(False, meaning=(
        "the safety filter also at the actuator, every step, on the vehicle's own sensors, so a "
        "held command cannot cross a bound between events"))
    # what a vehicle's safe stop (an ECU dead or its commands forged: nodes.gateway) keeps
    # between it and each spacing bound to its neighbours [m]
    safe_stop_margin_m: float = key(1.0, "m", (
        "what a vehicle's safe stop keeps between it and each spacing bound to its neighbours; "
        "below half the distance between the spacing bounds"), limits="[0, inf)")

    def validate(self) -> None:
        _bounds("constraints.vx_mps", self.vx_mps)
        _bounds("constraints.vy_mps", self.vy_mps)
        sp = _bounds("constraints.spacing_m", self.spacing_m)
        if sp[0] <= 0:
            raise InputError("constraints.spacing_m", "lower bound must be > 0 m")
        _positive("constraints.margin_mps", self.margin_mps)
        _non_negative("constraints.safe_stop_margin_m", self.safe_stop_margin_m)
        if not self.safe_stop_margin_m < (sp[1] - sp[0]) / 2:
            raise InputError("constraints.safe_stop_margin_m",
                             f"{self.safe_stop_margin_m:g} m leaves no room between the spacing bounds "
                             f"{sp[0]:g} and {sp[1]:g} m: keep it below half their distance")


@dataclass
class RbfSection:
    nodes_x: int = key(_RBF.nodes_x, meaning=(
        "Gaussian centres along the longitudinal speed (nodes_x x nodes_y at most 10000)"), limits="[1, inf)")
    nodes_y: int = key(_RBF.nodes_y, meaning="Gaussian centres along the lateral speed", limits="[1, inf)")
    width_scale: float = key(_RBF.width_scale, meaning=(
        "each Gaussian's width as a multiple of the spacing of the centres, per axis"), limits="(0, inf)")
    gamma: float = key(_RBF.gamma, meaning="the adaptation gain of the weight law (0: no learning)",
                       limits="[0, inf)")
    sigma_leak_per_s: float = key(_RBF.sigma_leak_per_s, "1/s", "the weights' leakage (sigma-modification)",
                                  limits="(0, inf)")
    max_drift_mps2: float = key(_RBF.max_drift_mps2, "m/s^2", (
        "the largest drift estimate |W^T phi| per axis (the weight ball)"), limits="(0, inf)")
    adapt_period_s: float = key(_RBF.adapt_period_s, "s", (
        "how often the ECU adapts the weights, with the data of that step"), limits="(0, inf)")
    signal: str = key(_RBF.signal, meaning=(
        "what the weight law learns from: \"mapped\" (the paper's Gamma_v z2) or \"velocity\" "
        "(z2 / Gamma_v, about v - v* in m/s)"), choices=LEARNING_SIGNALS)

    def validate(self) -> None:
        if self.signal not in LEARNING_SIGNALS:
            raise InputError("controller.rbf.signal", f"must be one of {', '.join(map(repr, LEARNING_SIGNALS))}")
        for name in ("nodes_x", "nodes_y"):
            if getattr(self, name) < 1:
                raise InputError(f"controller.rbf.{name}", "must be >= 1")
        _positive("controller.rbf.width_scale", self.width_scale)
        _non_negative("controller.rbf.gamma", self.gamma)
        _positive("controller.rbf.sigma_leak_per_s", self.sigma_leak_per_s)
        _positive("controller.rbf.max_drift_mps2", self.max_drift_mps2)
        _positive("controller.rbf.adapt_period_s", self.adapt_period_s)


@dataclass
class ControllerConfig:
    k1_per_s: float = key(_GAINS.k1_per_s, "1/s", "the backstepping gain on the formation error z1",
                          limits="(0, inf)")
    k2_per_s: float = key(_GAINS.k2_per_s, "1/s", "the backstepping gain on the velocity error z2",
                          limits="(0, inf)")
    kd_per_s: float = key(_GAINS.kd_per_s, "1/s", "the gain of the spacing barrier", limits="[0, inf)")
    max_relative_speed_mps: float = key(_GAINS.max_relative_speed_mps, "m/s", (
        "how much faster or slower than the reference a vehicle catches up or waits"), limits="(0, inf)")
    # the spacing barrier inside the catch-up clip (the published law, "in-clip") or its
    # part that grows near a bound, after the clip ("near-bounds")
    spacing_barrier: str = key(_GAINS.spacing_barrier, meaning=(
        "the spacing barrier inside the catch-up clip (\"in-clip\", the published law) or its part "
        "that grows near a bound, after the clip (\"near-bounds\")"), choices=SPACING_BARRIERS)
    rbf: RbfSection = key(factory=RbfSection, meaning="the RBF network that learns each vehicle's drift")

    def validate(self) -> None:
        for name in ("k1_per_s", "k2_per_s"):
            _positive(f"controller.{name}", getattr(self, name))
        _positive("controller.max_relative_speed_mps", self.max_relative_speed_mps)
        _non_negative("controller.kd_per_s", self.kd_per_s)
        if self.spacing_barrier not in SPACING_BARRIERS:
            raise InputError("controller.spacing_barrier",
                             f"must be one of {', '.join(map(repr, SPACING_BARRIERS))}")
        self.rbf.validate()


@dataclass
class TriggerSection:
    mode: str = key(_TRIGGER.mode, meaning=(
        "the rule that sends a command: switched (the paper's), dynamic (this package's), mixed, "
        "fixed, periodic"), choices=MODES)
    delta1: float = key(_TRIGGER.delta1, meaning=(
        "switched and mixed rules: the threshold while |z2| >= eps (transient); below delta2"),
        limits="(0, 1)")
    delta2: float = key(_TRIGGER.delta2, meaning="switched and mixed rules: the threshold while |z2| < eps",
                        limits="(0, 1)")
    eps: float = key(_TRIGGER.eps, meaning="the level of |z2| at which the switched rule switches",
                     limits="(0, inf)")
    mu: float = key(_TRIGGER.mu, meaning="the mixed rule's absolute term (dimensionless, like z2)",
                    limits="[0, inf)")
    fixed_delta: float = key(_TRIGGER.fixed_delta, meaning="the fixed rule's one threshold", limits="(0, 1)")
    period_s: float = key(_TRIGGER.period_s, "s", "the periodic rule's period; at least step_s",
                          limits="(0, inf)")
    # the dynamic rule (control.trigger.DynamicRule)
    accel_tol_mps2: float = key(_TRIGGER.accel_tol_mps2, "m/s^2", (
        "the dynamic rule: the absolute tolerance on the held command's acceleration error"),
        limits="(0, inf)")
    dyn_sigma: float = key(_TRIGGER.dyn_sigma, meaning=(
        "the dynamic rule: the tolerance's share of the commanded acceleration"), limits="[0, inf)")
    dyn_lambda_per_s: float = key(_TRIGGER.dyn_lambda_per_s, "1/s", "the dynamic rule: eta's decay rate",
                                  limits="(0, inf)")
    dyn_theta: float = key(_TRIGGER.dyn_theta, meaning="the dynamic rule: eta's weight against the static slack",
                           limits="(0, inf)")
    # no event-triggered rule fires again sooner than this after its event [s]; at least
    # two steps (so never on consecutive steps), or 0: no minimum (the paper as published)
    min_inter_event_s: float = key(_TRIGGER.min_inter_event_s, "s", (
        "no event-triggered rule fires again sooner after its event: 0 (no minimum, the paper as "
        "published) or at least 2 x step_s"), limits="[0, inf)")
    # state frames: "on-drift" (when the neighbours' constant-velocity prediction of the
    # vehicle is state_drift_m off, plus the heartbeat) or "with-events" (one with every
    # command, the paper's reading)
    states: str = key("with-events", meaning=(
        "when a vehicle sends its state: \"with-events\" (with every command, the paper's reading) "
        "or \"on-drift\" (when its neighbours' prediction of it is state_drift_m off)"),
        choices=STATE_POLICIES)
    state_drift_m: float = key(0.015, "m", (
        "on-drift: the error of the neighbours' constant-velocity prediction that sends a state"),
        limits="(0, inf)")
    # a received state's correction of the prediction is faded in over this time [s]
    # (0: at once), so a neighbour's frame does not by itself make the receiver fire
    estimate_blend_s: float = key(0.0, "s", (
        "a received state's correction of the prediction fades in over this time (0: at once); "
        "below bus.state_timeout_s"), limits="[0, inf)")
    # heartbeat: a state broadcast at the latest after this long without one (0: never);
    # below [bus].state_timeout_s, so a calm neighbour is not taken for a dead one
    max_silence_s: float = key(0.5, "s", (
        "the heartbeat: a state frame at the latest this long after the last (0: none); below "
        "bus.state_timeout_s and bus.command_timeout_s"), limits="[0, inf)")
    # the period of the cheapest periodic controller that runs on this bus (settles, no
    # violation, offered load <= 100 %; fmu-setm compare --find-baseline finds it): the
    # run's second reduction is against it. Default 1 ms: the 1 kHz periodic controller
    baseline_period_s: float = key(0.001, "s", (
        "the period of the cheapest periodic controller that runs on this bus, which the second "
        "reduction is against (fmu-setm compare --find-baseline finds it); the default, 1 ms, is "
        "the 1 kHz controller the first reduction is against already"), limits="(0, inf)")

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
        _positive("trigger.accel_tol_mps2", self.accel_tol_mps2)
        _non_negative("trigger.dyn_sigma", self.dyn_sigma)
        _positive("trigger.dyn_lambda_per_s", self.dyn_lambda_per_s)
        _positive("trigger.dyn_theta", self.dyn_theta)
        _non_negative("trigger.min_inter_event_s", self.min_inter_event_s, "0: no minimum")
        if self.states not in STATE_POLICIES:
            raise InputError("trigger.states", f"unknown policy {self.states!r}; use one of "
                                               f"{', '.join(map(repr, STATE_POLICIES))}")
        _positive("trigger.state_drift_m", self.state_drift_m)
        _non_negative("trigger.estimate_blend_s", self.estimate_blend_s, "0: a frame is taken at once")
        _non_negative("trigger.max_silence_s", self.max_silence_s, "0 disables the heartbeat")
        _positive("trigger.baseline_period_s", self.baseline_period_s)


@dataclass
class PlantSection:
    """Defaults for every vehicle's plant; a vehicle may override mass_kg."""
    drag_area_m2: float = key(_PLANT.drag_area_m2, "m^2", "drag coefficient times frontal area",
                              limits="[0, inf)")
    air_density_kgpm3: float = key(_PLANT.air_density_kgpm3, "kg/m^3", "air density", limits="[0, inf)")
    rolling_coeff: float = key(_PLANT.rolling_coeff, meaning="rolling resistance coefficient",
                               limits="[0, inf)")
    lateral_damping_nspm: float = key(_PLANT.lateral_damping_nspm, "N s/m", (
        "damping of the lateral motion (tyres and steering)"), limits="[0, inf)")
    disturbance_n: float = key(_PLANT.disturbance_n, "N", (
        "bound of the random gust force per axis (vehicle i's seeded by seed + i)"), limits="[0, inf)")
    force_x_min_n: float = key(_PLANT.force_x_min_n, "N", "the braking force limit", limits="(-inf, 0)")
    force_x_max_n: float = key(_PLANT.force_x_max_n, "N", "the traction force limit", limits="(0, inf)")
    force_y_max_n: float = key(_PLANT.force_y_max_n, "N", "the lateral force limit, either way",
                               limits="(0, inf)")
    # RK4 steps per communication step; a cap keeps a typo from hanging a run
    substeps: int = key(1, meaning="RK4 steps of the plant per communication step", limits="[1, 1000]")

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
    interface: str = key("", meaning=(
        "a python-can interface (simbus, virtual, socketcan, ...); \"\": python-can's configuration "
        "(CAN_INTERFACE, ~/.canrc), else the simulated simbus"))
    channel: str = key("", meaning=(
        "the interface's channel (vcan0); \"\": the configuration's, else a fresh in-process one"))
    bitrate_bps: int = key(500_000, "bit/s", "simbus: the bitrate of the simulated bus (classic CAN)",
                           limits=f"[{CLASSIC_BITRATE_MIN_BPS}, {CLASSIC_BITRATE_MAX_BPS}]")
    tx_queue_depth: int = key(32, "frames", (
        "simbus: frames each node can hold waiting for the bus; more are dropped"), limits="[1, inf)")
    state_timeout_s: float = key(1.0, "s", (
        "a neighbour silent this long is reported, and the ECU falls back on its own sensors"),
        limits="(0, inf)")
    # an actuator that hears no valid command and no heartbeat from its ECU this long goes
    # to its safe state (nodes.gateway), in every runtime; above trigger.max_silence_s
    command_timeout_s: float = key(1.0, "s", (
        "an actuator without a valid command or heartbeat from its ECU this long goes to its safe "
        "state; above trigger.max_silence_s"), limits="(0, inf)")
    # simbus: the data-phase bitrate of CAN FD frames (bit rate switch; security.mode secoc)
    data_bitrate_bps: int = key(2_000_000, "bit/s", (
        "simbus: the data-phase bitrate of CAN FD frames (security.mode secoc); at least bitrate_bps"),
        limits=f"[{CLASSIC_BITRATE_MIN_BPS}, 8000000]")

    def validate(self) -> None:
        _positive("bus.state_timeout_s", self.state_timeout_s)
        _positive("bus.command_timeout_s", self.command_timeout_s)
        if not self.bitrate_bps <= self.data_bitrate_bps <= 8_000_000:
            raise InputError("bus.data_bitrate_bps", f"must lie between bus.bitrate_bps ({self.bitrate_bps}) and "
                                                     f"8000000 bit/s (got {self.data_bitrate_bps})")
        problem = classic_bitrate_problem(self.bitrate_bps)
        if problem:
            raise InputError("bus.bitrate_bps", problem)
        if self.tx_queue_depth < 1:
            raise InputError("bus.tx_queue_depth", "must be >= 1")


SECURITY_MODES = ("none", "e2e", "secoc")
FRESHNESS_KINDS = ("time", "counter")
# the line every run with [security] derived_keys = true says (and summary.json keeps)
DERIVED_KEYS_NOTE = "keys derived from the scenario's seed: they protect against nobody who has the scenario"


@dataclass
class SecuritySection:
    """How frames on the formation bus are protected (can_bus.protection).

    none: no check at all; e2e: the 4-bit alive counter and CRC-8 (AUTOSAR E2E style,
    protects against random faults only, the default: the paper's numbers); secoc:
    AUTOSAR SecOC, an AES-128-CMAC over data id, payload and the full freshness value,
    the frame carrying a truncated freshness value and MAC (CAN FD frames, can_bus.dbc)."""
    mode: str = key("e2e", meaning=(
        "none: no check; e2e: 4-bit alive counter and CRC-8 (random faults only); secoc: "
        "AES-128-CMAC over data id, payload and freshness (CAN FD frames)"), choices=SECURITY_MODES)
    # the keys file `fmu-setm keys generate` writes (secoc; relative to the scenario
    # file's folder)
    key_file: str = key("", meaning=(
        "secoc: the keys file `fmu-setm keys generate` writes, relative to the scenario file's "
        "folder; \"\": none"))
    # secoc without a key file: keys derived from the scenario's seed, only when asked for
    # here (tests and reproducible studies: anyone with the scenario has them; every run
    # that uses them says so, and no ECU process or rig on a real bus takes them)
    derived_keys: bool = key(False, meaning=(
        "secoc without key_file: keys derived from the seed (anyone with the scenario has them; "
        "simulated buses only)"))
    # E2E: the largest counter step accepted as "OK, some lost" (1..14): after a loss the
    # newest valid frame is taken if its counter moved by at most this
    max_delta: int = key(2, "frames", (
        "e2e: the largest counter step taken as \"OK, some lost\" (the 4-bit counter wraps at 16)"),
        limits="[1, 14]")
    # the time after which a receiver stops trusting an id it has not heard: a 4-bit
    # counter cannot see a loss of 16 frames, a timeout can (seconds; 0 disables)
    freshness_timeout_s: float = key(0.0, "s", (
        "a receiver stops trusting an id it has not heard this long (0: never)"), limits="[0, inf)")
    # SecOC: how many freshness values past the last accepted one a receiver tries after
    # loss (the resynchronisation window; counter freshness)
    resync_window: int = key(16, "frames", (
        "secoc, counter freshness: how many values past the last accepted one a receiver tries"),
        limits="[1, 65536]")
    # SecOC: "time": time-based freshness values (the sender's time in 1 ms ticks), a
    # receiver takes a frame no older than freshness_window_s, so a genuine frame
    # recorded and sent later is a replay even if the receiver missed the original;
    # "counter": a 64-bit counter per frame id (a missed frame stays fresh until a newer
    # one is taken)
    freshness: str = key("time", meaning=(
        "secoc: \"time\" (the sender's clock in 1 ms ticks: a late genuine frame is a replay) or "
        "\"counter\" (a 64-bit counter per frame id)"), choices=FRESHNESS_KINDS)
    # SecOC, time-based: how old a frame may be when read [s] (and how far a sender's
    # clock may run ahead): above the bus's worst latency and the skew between the
    # nodes' clocks (a split run's ECUs follow the rig's clock frames: measured up to
    # 0.15 s apart), below 2.048 s
    freshness_window_s: float = key(0.5, "s", (
        "secoc, time freshness: how old a frame may be when read; above the bus's worst latency "
        "and the clocks' skew"), limits="[0.001, 2.048)")
    # intrusion detection: a node's id at more than this rate is flagged as flooding [Hz]
    max_rate_hz: float = key(2000.0, "Hz", "intrusion detection: a node's id above this rate is flooding",
                             limits="(0, inf)")

    def validate(self) -> None:
        if self.mode not in SECURITY_MODES:
            raise InputError("security.mode", f"unknown mode {self.mode!r}; use one of {', '.join(SECURITY_MODES)}")
        if not 1 <= self.max_delta <= 14:
            raise InputError("security.max_delta", f"must be in 1..14 (got {self.max_delta}): the 4-bit counter "
                                                   "wraps at 16")
        _non_negative("security.freshness_timeout_s", self.freshness_timeout_s, "0 disables it")
        if not 1 <= self.resync_window <= 1 << 16:
            raise InputError("security.resync_window", f"must be in 1..65536 (got {self.resync_window})")
        _positive("security.max_rate_hz", self.max_rate_hz)
        if self.freshness not in FRESHNESS_KINDS:
            raise InputError("security.freshness", f"unknown freshness {self.freshness!r}; use time or counter")
        if not 0.001 <= self.freshness_window_s < 2.048:
            raise InputError("security.freshness_window_s", f"must be in 0.001..2.048 s (got "
                                                            f"{self.freshness_window_s:g}): at least a tick, and "
                                                            "less than half the 4.096 s the frame's bits span")
        if self.mode == "secoc":
            if not str(self.key_file) and not self.derived_keys:
                raise InputError("security.key_file", "SecOC needs its keys: a key file (fmu-setm keys generate "
                                                      "SCENARIO --out keys.json, then key_file = \"keys.json\"), or "
                                                      f"derived_keys = true: {DERIVED_KEYS_NOTE}")
            if str(self.key_file) and self.derived_keys:
                raise InputError("security.derived_keys", "a key file or keys derived from the seed, not both; "
                                                          "drop one of key_file and derived_keys")


FAULT_KINDS = ("loss", "corrupt", "forge", "spoof_state", "forge_alarm", "replay", "flood", "silent")
# can_bus.dbc.ALARM_KIND_CODES, in its order (not imported: a scenario loads no CAN
# library; tests/test_faults.py holds the two together)
ALARM_FAULT_KINDS = ("spoofing", "flooding", "replay", "auth_failure")


@dataclass
class FaultConfig:
    """One entry of a [[faults]] campaign (fmu_setm.faults): what goes wrong, from when
    to when (simulation time), on which frame or vehicle.

    loss: frames of `frame` lost at every receiver with `probability`; corrupt: one bit
    of frames of `frame` flipped with `probability`; forge: an attacker node sends
    `frame` (an ActuatorCmd or VehicleState) at `rate_hz` with its own counter (and the
    victim's key if `with_keys`) commanding `force_x_n` or stating a position `offset_m`
    off the truth; spoof_state: forge of VehicleState frames; replay: an attacker records
    `frame` and sends it again `delay_s` later; flood: an attacker sends `frame` (any id,
    e.g. "0x000") back to back or at `rate_hz`; silent: vehicle `vehicle`'s ECU stops;
    forge_alarm: an attacker sends the alarm frame `frame` (IdsAlarm_n or RigAlarm) at
    `rate_hz`, saying `alarm_kind` about the frame `about` (a DBC name), an episode's
    start or, with `cleared`, its end. follow_counter (forge, spoof_state, forge_alarm):
    the attacker reads the frame's alive counter on the bus and sends the next one, as
    the genuine sender would (else it counts its own, 0, 1, 2, ...)."""
    kind: str = key("", meaning="what goes wrong (required)", choices=FAULT_KINDS)
    frame: str = key("", meaning=(
        "the frame: a DBC message name (ActuatorCmd_2) or an id (\"0x000\"); all kinds but silent"))
    vehicle: int = key(0, meaning="silent: the 1-based vehicle whose ECU stops")
    from_s: float = key(0.0, "s", "when it starts (simulation time)", limits="[0, inf)")
    to_s: float = key(-1.0, "s", "when it ends; < 0: at the end of the run")
    probability: float = key(1.0, meaning="loss, corrupt: the chance that a frame is hit", limits="[0, 1]")
    rate_hz: float = key(100.0, "Hz", (
        "forge, spoof_state, forge_alarm, flood: the attacker's rate (flood: 0 is back to back)"),
        limits="[0, inf)")
    with_keys: bool = key(False, meaning="forge, spoof_state: the attacker holds the victim's key")
    force_x_n: float = key(0.0, "N", "forge of an ActuatorCmd: the longitudinal force commanded")
    force_y_n: float = key(0.0, "N", "forge of an ActuatorCmd: the lateral force commanded")
    offset_m: list[float] = key(factory=lambda: [0.0, 0.0], unit="m", meaning=(
        "spoof_state: how far the stated position is off the truth [x, y]"), length=2)
    delay_s: float = key(0.5, "s", "replay: how old the replayed frames are", limits="(0, inf)")
    follow_counter: bool = key(False, meaning=(
        "forge, spoof_state, forge_alarm: send the counter after the one last on the bus"))
    about: str = key("", meaning="forge_alarm: the frame the forged alarm names (ActuatorCmd_2, 0x082)")
    alarm_kind: str = key("spoofing", meaning="forge_alarm: what the alarm says was seen",
                          choices=ALARM_FAULT_KINDS)
    cleared: bool = key(False, meaning="forge_alarm: an episode's end rather than its start")

    def validate(self, key: str) -> None:
        if self.kind not in FAULT_KINDS:
            raise InputError(f"{key}.kind", f"unknown fault {self.kind!r}; use one of {', '.join(FAULT_KINDS)}")
        _non_negative(f"{key}.from_s", self.from_s)
        if 0 <= self.to_s < self.from_s:
            raise InputError(f"{key}.to_s", f"ends ({self.to_s:g} s) before it starts ({self.from_s:g} s); "
                                            "a negative to_s means the end of the run")
        if not 0.0 <= self.probability <= 1.0:
            raise InputError(f"{key}.probability", f"must be in 0..1 (got {self.probability:g})")
        _non_negative(f"{key}.rate_hz", self.rate_hz)
        _positive(f"{key}.delay_s", self.delay_s)
        _pair(f"{key}.offset_m", self.offset_m)
        if self.kind == "silent":
            if self.vehicle < 1:
                raise InputError(f"{key}.vehicle", "a silent fault names the vehicle whose ECU stops (1-based)")
        elif not self.frame:
            raise InputError(f"{key}.frame", f"a {self.kind} fault names its frame: a DBC message name "
                                             "(ActuatorCmd_2) or an id (0x000)")
        if self.kind in ("forge", "spoof_state", "forge_alarm") and self.rate_hz <= 0:
            raise InputError(f"{key}.rate_hz", "a forging attacker sends at a rate > 0")
        if self.kind == "forge_alarm":
            if self.alarm_kind not in ALARM_FAULT_KINDS:
                raise InputError(f"{key}.alarm_kind", f"unknown alarm {self.alarm_kind!r}; use one of "
                                                      f"{', '.join(ALARM_FAULT_KINDS)}")
            if not self.about:
                raise InputError(f"{key}.about", "a forged alarm names the frame it is about: a DBC message name "
                                                 "(ActuatorCmd_2) or an id (0x082)")


@dataclass
class VehicleConfig:
    name: str = key("", meaning="the vehicle's name, unique; \"\": AV and its number")
    mass_kg: float = key(_PLANT.mass_kg, "kg", "the controller's nominal mass, and the plant's too by default",
                         limits=_MASS_LIMITS)
    plant_mass_kg: float = key(0.0, "kg", (
        "the plant's true mass, a model error the controller does not know of; 0: mass_kg"),
        limits=f"[0, {VEHICLE_MASS_RANGE_KG[1]:g}]")
    offset_m: list[float] = key(factory=lambda: [0.0, 0.0], unit="m", meaning=(
        "the vehicle's slot in the formation [x, y] (larger x is ahead); y inside -10..30.95"), length=2)
    initial_deviation_m: list[float] = key(factory=lambda: [0.0, 0.0], unit="m", meaning=(
        "where it starts, from its slot [x, y]; the default starts it exactly on its slot"), length=2)
    initial_speed_deviation_mps: list[float] = key(factory=lambda: [0.0, 0.0], unit="m/s", meaning=(
        "its start velocity minus the reference's [vx, vy]"), length=2)

    @property
    def plant_mass(self) -> float:
        """The mass the plant FMU simulates [kg]: plant_mass_kg when given, else mass_kg."""
        return self.plant_mass_kg if self.plant_mass_kg > 0 else self.mass_kg

    def validate(self, key: str) -> None:
        _vehicle_mass(f"{key}.mass_kg", self.mass_kg)
        _non_negative(f"{key}.plant_mass_kg", self.plant_mass_kg, "0 means the same as mass_kg")
        if self.plant_mass_kg > 0:
            _vehicle_mass(f"{key}.plant_mass_kg", self.plant_mass_kg)
        _pair(f"{key}.offset_m", self.offset_m)
        lo, hi = STATE_POSY_RANGE_M
        if not lo < self.offset_m[1] < hi:
            raise InputError(f"{key}.offset_m", f"lateral offset {self.offset_m[1]:g} m lies outside {lo:g}..{hi:g} m, "
                                                "the lateral positions a state frame carries")
        _pair(f"{key}.initial_deviation_m", self.initial_deviation_m)
        _pair(f"{key}.initial_speed_deviation_mps", self.initial_speed_deviation_mps)


@dataclass
class LayoutConfig:
    """A compact platoon: `lanes` lanes of `per_lane` vehicles that expand into
    [[vehicles]] at load time. Slots: longitudinal offset (per_lane - 1 - rank) x
    spacing_m (rank 0 in front), lateral offset lane x lane_spacing_m. Vehicles are
    numbered lane by lane, back and forth like the paper's square: lane 1 front to back,
    lane 2 back to front, ... (so topology = "ring" runs down one lane and up the next).
    Masses and initial deviations are drawn uniformly, seeded by the scenario's seed:
    mass_kg +- mass_spread_kg, the offset from the slot within +- deviation_m per axis,
    the longitudinal speed within +- speed_deviation_mps; vehicle 1 starts in its slot at
    the reference speed. Zero spreads (the default) give every vehicle the same."""
    lanes: int = key(1, meaning="lanes of vehicles side by side", limits="[1, inf)")
    per_lane: int = key(0, meaning=f"vehicles in each lane (required; lanes x per_lane at most {MAX_VEHICLES})",
                        limits=f"[1, {MAX_VEHICLES}]")
    spacing_m: float = key(12.0, "m", "the distance between two slots of a lane", limits="(0, inf)")
    lane_spacing_m: float = key(12.0, "m", "the distance between two lanes", limits="(0, inf)")
    mass_kg: float = key(_PLANT.mass_kg, "kg", "every vehicle's mass, give or take mass_spread_kg",
                         limits=_MASS_LIMITS)
    mass_spread_kg: float = key(0.0, "kg", "half-width of the masses' spread; below mass_kg", limits="[0, inf)")
    deviation_m: list[float] = key(factory=lambda: [0.0, 0.0], unit="m", meaning=(
        "half-width of each start's offset from its slot [x, y]; the default starts every vehicle "
        "exactly on its slot"), limits="[0, inf)", length=2)
    speed_deviation_mps: float = key(0.0, "m/s", "half-width of the start speeds' spread around the reference",
                                     limits="[0, inf)")

    def validate(self) -> None:
        if self.lanes < 1:
            raise InputError("layout.lanes", f"must be >= 1 (got {self.lanes})")
        if self.per_lane < 1:
            raise InputError("layout.per_lane", f"needs the number of vehicles in each lane, >= 1 (got {self.per_lane})")
        n = self.lanes * self.per_lane
        if n > MAX_VEHICLES:
            raise InputError("layout.per_lane", f"lanes x per_lane = {n} vehicles; at most {MAX_VEHICLES} (the DBC "
                                                f"defines frames for {MAX_VEHICLES})")
        _positive("layout.spacing_m", self.spacing_m)
        _positive("layout.lane_spacing_m", self.lane_spacing_m)
        lo, hi = STATE_POSY_RANGE_M
        width = (self.lanes - 1) * self.lane_spacing_m
        if width >= hi:
            raise InputError("layout.lane_spacing_m", f"the lanes span {width:g} m sideways; a state frame carries "
                                                      f"lateral positions in {lo:g}..{hi:g} m")
        _vehicle_mass("layout.mass_kg", self.mass_kg)
        if not 0 <= self.mass_spread_kg < self.mass_kg:
            raise InputError("layout.mass_spread_kg", f"must be >= 0 and below mass_kg (got {self.mass_spread_kg})")
        for axis, d in enumerate(_pair("layout.deviation_m", self.deviation_m)):
            _non_negative(f"layout.deviation_m[{axis}]", d, "a half-width")
        _non_negative("layout.speed_deviation_mps", self.speed_deviation_mps, "a half-width")

    def expand(self, seed: int) -> list[VehicleConfig]:
        """The [[vehicles]] this layout stands for (validate() first)."""
        rng = random.Random(seed)
        out: list[VehicleConfig] = []
        for lane in range(self.lanes):
            ranks = range(self.per_lane) if lane % 2 == 0 else reversed(range(self.per_lane))
            for rank in ranks:
                # four draws per vehicle whatever the spreads, so one spread does not
                # reshuffle the others
                m, dx, dy, dv = (rng.uniform(-1.0, 1.0) for _ in range(4))
                first = not out
                out.append(VehicleConfig(
                    name=f"AV{len(out) + 1}",
                    mass_kg=round(self.mass_kg + m * self.mass_spread_kg, 1),
                    offset_m=[(self.per_lane - 1 - rank) * self.spacing_m, lane * self.lane_spacing_m],
                    initial_deviation_m=[0.0, 0.0] if first else
                    [round(dx * self.deviation_m[0], 2), round(dy * self.deviation_m[1], 2)],
                    initial_speed_deviation_mps=[0.0 if first else round(dv * self.speed_deviation_mps, 2), 0.0]))
        return out


# the [layout] key a [[vehicles]] key of an expanded layout comes from
_LAYOUT_KEYS = {"initial_deviation_m": "layout.deviation_m", "initial_speed_deviation_mps": "layout.speed_deviation_mps",
                "mass_kg": "layout.mass_kg", "offset_m": "layout.spacing_m"}


@dataclass
class Scenario:
    name: str = key("scenario", meaning=(
        "names the output folder (results/<name>) and files: letters, digits, _ . + -"))
    description: str = key("", meaning="one line on what the scenario is")
    duration_s: float = key(50.0, "s", "how long the run lasts (simulation time)", limits="(0, inf)")
    step_s: float = key(0.001, "s", (
        "the communication step: every ECU and plant steps this often; at most duration_s"), limits="(0, inf)")
    seed: int = key(1, meaning="seeds every disturbance (vehicle i's with seed + i) and a [layout]'s draws")
    trace_every_s: float = key(0.01, "s", "trace.csv's sample period", limits="(0, inf)")
    reference: ReferenceConfig = key(factory=ReferenceConfig, meaning="the speed the formation follows")
    formation: FormationConfig = key(factory=FormationConfig, meaning="who listens to whom, who sees the reference")
    constraints: ConstraintsConfig = key(factory=ConstraintsConfig, meaning="the bounds every vehicle keeps")
    controller: ControllerConfig = key(factory=ControllerConfig, meaning="the control law's gains")
    trigger: TriggerSection = key(factory=TriggerSection, meaning="when a vehicle sends a command and its state")
    plant: PlantSection = key(factory=PlantSection, meaning="every vehicle's plant")
    bus: BusSection = key(factory=BusSection, meaning="the CAN bus")
    security: SecuritySection = key(factory=SecuritySection, meaning="how frames on the bus are protected")
    faults: list[FaultConfig] = key(factory=list, meaning="a fault and attack campaign, one table per fault")
    vehicles: list[VehicleConfig] = key(factory=list, meaning=(
        "the vehicles, one table each (or a [layout]); at least one, at most 64"))
    layout: LayoutConfig | None = key(None, meaning="a platoon of lanes that expands into [[vehicles]]")

    @property
    def n_steps(self) -> int:
        return int(round(self.duration_s / self.step_s))

    def validate(self) -> None:
        """Every rule, in the order of the file; then the rules that join sections. A rule
        broken by a vehicle a [layout] made names the layout's key it came from."""
        try:
            self._validate()
        except InputError as exc:
            if self.layout is None or not exc.key.startswith("vehicles["):
                raise
            key = _LAYOUT_KEYS.get(exc.key.rsplit(".", 1)[-1], "layout")
            raise InputError(key, f"{exc.rule} ({exc.key} as [layout] drew it)") from None

    def _validate(self) -> None:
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
        self.security.validate()
        miet = self.trigger.min_inter_event_s
        if 0 < miet < 2 * self.step_s - 1e-12:
            raise InputError("trigger.min_inter_event_s", f"{miet:g} s is below two steps ({2 * self.step_s:g} s): "
                             "an event could follow on the next step; give at least 2 x step_s, or 0 for none")
        if self.trigger.mode == "periodic" and self.trigger.period_s < self.step_s - 1e-12:
            raise InputError("trigger.period_s", f"{self.trigger.period_s:g} s is below the step "
                             f"({self.step_s:g} s): the periodic rule fires at most once a step")
        if self.trigger.estimate_blend_s >= self.bus.state_timeout_s:
            raise InputError("trigger.estimate_blend_s", f"must be below bus.state_timeout_s "
                             f"({self.bus.state_timeout_s:g} s): a correction faded in slower than a "
                             "neighbour may stay silent is no estimate")
        if 0 < self.trigger.max_silence_s and self.trigger.max_silence_s >= self.bus.state_timeout_s:
            raise InputError("trigger.max_silence_s", f"the heartbeat ({self.trigger.max_silence_s:g} s) must be "
                             f"shorter than bus.state_timeout_s ({self.bus.state_timeout_s:g} s), or a calm "
                             "vehicle is taken for a dead one; 0 disables it")
        if 0 < self.trigger.max_silence_s and self.trigger.max_silence_s >= self.bus.command_timeout_s:
            raise InputError("bus.command_timeout_s", f"must be longer than the heartbeat trigger.max_silence_s "
                             f"({self.trigger.max_silence_s:g} s), or a calm ECU's actuator goes to its safe state")
        if self.layout is not None:
            self.layout.validate()
            expanded = self.layout.expand(self.seed)
            # a second validate() finds the vehicles the first one expanded
            if self.vehicles and self.vehicles != expanded:
                raise InputError("layout", "[layout] and [[vehicles]] both give the vehicles; keep one of them")
            self.vehicles = expanded
        n = len(self.vehicles)
        if n < 1:
            raise InputError("vehicles", "needs at least one [[vehicles]] entry (or a [layout])")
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
        for a, b in sorted(self.formation.validate([(v.offset_m[0], v.offset_m[1]) for v in self.vehicles])):
            va, vb = self.vehicles[a - 1], self.vehicles[b - 1]
            # the slots first: a vehicle cannot start near a slot the bounds forbid
            da = math.hypot(va.offset_m[0] - vb.offset_m[0], va.offset_m[1] - vb.offset_m[1])
            if not sp[0] < da < sp[1]:
                raise InputError("formation.edges", f"desired spacing {da:.2f} m of edge {a}-{b} lies outside "
                                                    f"constraints.spacing_m {sp}")
            pa, pb = initial_position(self, a - 1), initial_position(self, b - 1)
            d = math.hypot(pa[0] - pb[0], pa[1] - pb[1])
            if not sp[0] < d < sp[1]:
                raise InputError(f"vehicles[{b - 1}].initial_deviation_m",
                                 f"initial spacing {d:.2f} m between {va.name} and {vb.name} lies outside "
                                 f"constraints.spacing_m {sp}")
        for i, f in enumerate(self.faults):
            f.validate(f"faults[{i}]")
            if f.kind == "silent" and f.vehicle > n:
                raise InputError(f"faults[{i}].vehicle", f"scenario has vehicles 1..{n} (got {f.vehicle})")
        check_feasible(self)

