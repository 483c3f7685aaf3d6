"""Scenario configuration: one plain dataclass per TOML table, each validating itself.

Defaults come from the runtime types they configure (control.law.Bounds, Gains,
control.rbf.RbfConfig, control.trigger.TriggerConfig, models.plant.PlantParams), so a
scenario section and the object built from it cannot drift apart. Every rule raises
InputError naming the key and the rule, before anything is simulated.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

from fmu_setm.can_bus.timing import classic_bitrate_problem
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
    times_s: list[float] = field(default_factory=lambda: [0.0, 25.0, 35.0])
    speeds_mps: list[float] = field(default_factory=lambda: [12.0, 12.0, 6.0])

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
    topology: str = "edges"
    edges: list[list[int]] | None = None   # None: the topology's (for "edges", PAPER_EDGES)
    directed: bool | None = None           # None: the topology's (for "edges", undirected)
    lane_coupling: str = "none"
    edge_weight: float = 1.0           # a_ij of every edge
    pinned: list[int] | str = field(default_factory=lambda: [1])   # 1-based vehicles that see the reference
    pinning_weight: float = 1.0        # b_i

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
    vx_mps: list[float] = field(default_factory=lambda: list(_BOUNDS.vx_mps))
    vy_mps: list[float] = field(default_factory=lambda: list(_BOUNDS.vy_mps))
    spacing_m: list[float] = field(default_factory=lambda: list(_BOUNDS.spacing_m))
    margin_mps: float = _BOUNDS.margin_mps
    # the safety filter also at the actuator, every step, from the vehicle's own sensors
    # (nodes.gateway.Gateway.filter_held): a held command cannot cross a bound between events
    at_actuator: bool = False
    # what a vehicle's safe stop (an ECU dead or its commands forged: nodes.gateway) keeps
    # between it and each spacing bound to its neighbours [m]
    safe_stop_margin_m: float = 1.0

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
    nodes_x: int = _RBF.nodes_x
    nodes_y: int = _RBF.nodes_y
    width_scale: float = _RBF.width_scale
    gamma: float = _RBF.gamma
    sigma_leak_per_s: float = _RBF.sigma_leak_per_s
    max_drift_mps2: float = _RBF.max_drift_mps2   # |W^T phi| never exceeds this (the weight ball)
    adapt_period_s: float = _RBF.adapt_period_s   # the ECU adapts this often, with current data
    signal: str = _RBF.signal   # the weight law's learning signal: "mapped" (the paper's) or "velocity"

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
    k1_per_s: float = _GAINS.k1_per_s
    k2_per_s: float = _GAINS.k2_per_s
    kd_per_s: float = _GAINS.kd_per_s
    max_relative_speed_mps: float = _GAINS.max_relative_speed_mps
    # the spacing barrier inside the catch-up clip (the published law, "in-clip") or its
    # part that grows near a bound, after the clip ("near-bounds")
    spacing_barrier: str = _GAINS.spacing_barrier
    rbf: RbfSection = field(default_factory=RbfSection)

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
    mode: str = _TRIGGER.mode
    delta1: float = _TRIGGER.delta1
    delta2: float = _TRIGGER.delta2
    eps: float = _TRIGGER.eps
    mu: float = _TRIGGER.mu
    fixed_delta: float = _TRIGGER.fixed_delta
    period_s: float = _TRIGGER.period_s
    # the dynamic rule (control.trigger.DynamicRule)
    accel_tol_mps2: float = _TRIGGER.accel_tol_mps2
    dyn_sigma: float = _TRIGGER.dyn_sigma
    dyn_lambda_per_s: float = _TRIGGER.dyn_lambda_per_s
    dyn_theta: float = _TRIGGER.dyn_theta
    # no event-triggered rule fires again sooner than this after its event [s]; at least
    # two steps (so never on consecutive steps), or 0: no minimum (the paper as published)
    min_inter_event_s: float = _TRIGGER.min_inter_event_s
    # state frames: "on-drift" (when the neighbours' constant-velocity prediction of the
    # vehicle is state_drift_m off, plus the heartbeat) or "with-events" (one with every
    # command, the paper's reading)
    states: str = "with-events"
    state_drift_m: float = 0.015
    # a received state's correction of the prediction is faded in over this time [s]
    # (0: at once), so a neighbour's frame does not by itself make the receiver fire
    estimate_blend_s: float = 0.0
    # heartbeat: a state broadcast at the latest after this long without one (0: never);
    # below [bus].state_timeout_s, so a calm neighbour is not taken for a dead one
    max_silence_s: float = 0.5
    # the period of the cheapest periodic controller that runs on this bus (settles, no
    # violation, offered load <= 100 %; fmu-setm compare --find-baseline finds it): the
    # run's second reduction is against it. Default 1 ms: the 1 kHz periodic controller
    baseline_period_s: float = 0.001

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
    # an actuator that hears no valid command and no heartbeat from its ECU this long goes
    # to its safe state (nodes.gateway), in every runtime; above trigger.max_silence_s
    command_timeout_s: float = 1.0
    # simbus: the data-phase bitrate of CAN FD frames (bit rate switch; security.mode secoc)
    data_bitrate_bps: int = 2_000_000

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
# the line every run with [security] derived_keys = true says (and summary.json keeps)
DERIVED_KEYS_NOTE = "keys derived from the scenario's seed: they protect against nobody who has the scenario"


@dataclass
class SecuritySection:
    """How frames on the formation bus are protected (can_bus.protection).

    none: no check at all; e2e: the 4-bit alive counter and CRC-8 (AUTOSAR E2E style,
    protects against random faults only, the default: the paper's numbers); secoc:
    AUTOSAR SecOC, an AES-128-CMAC over data id, payload and the full freshness value,
    the frame carrying a truncated freshness value and MAC (CAN FD frames, can_bus.dbc)."""
    mode: str = "e2e"
    # the keys file `fmu-setm keys generate` writes (secoc; relative to the scenario
    # file's folder)
    key_file: str = ""
    # secoc without a key file: keys derived from the scenario's seed, only when asked for
    # here (tests and reproducible studies: anyone with the scenario has them; every run
    # that uses them says so, and no ECU process or rig on a real bus takes them)
    derived_keys: bool = False
    # E2E: the largest counter step accepted as "OK, some lost" (1..14): after a loss the
    # newest valid frame is taken if its counter moved by at most this
    max_delta: int = 2
    # the time after which a receiver stops trusting an id it has not heard: a 4-bit
    # counter cannot see a loss of 16 frames, a timeout can (seconds; 0 disables)
    freshness_timeout_s: float = 0.0
    # SecOC: how many freshness values past the last accepted one a receiver tries after
    # loss (the resynchronisation window; counter freshness)
    resync_window: int = 16
    # SecOC: "time": time-based freshness values (the sender's time in 1 ms ticks), a
    # receiver takes a frame no older than freshness_window_s, so a genuine frame
    # recorded and sent later is a replay even if the receiver missed the original;
    # "counter": a 64-bit counter per frame id (a missed frame stays fresh until a newer
    # one is taken)
    freshness: str = "time"
    # SecOC, time-based: how old a frame may be when read [s] (and how far a sender's
    # clock may run ahead): above the bus's worst latency and the skew between the
    # nodes' clocks (a split run's ECUs follow the rig's clock frames: measured up to
    # 0.15 s apart), below 2.048 s
    freshness_window_s: float = 0.5
    # intrusion detection: a node's id at more than this rate is flagged as flooding [Hz]
    max_rate_hz: float = 2000.0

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
        if self.freshness not in ("time", "counter"):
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
    kind: str = ""
    frame: str = ""              # a DBC message name (ActuatorCmd_2) or an id ("0x000"); "" for silent
    vehicle: int = 0             # silent: the vehicle whose ECU stops (1-based)
    from_s: float = 0.0
    to_s: float = -1.0           # < 0: to the end of the run
    probability: float = 1.0     # loss, corrupt
    rate_hz: float = 100.0       # forge, spoof_state, flood (0: back to back, flood only)
    with_keys: bool = False      # forge, spoof_state: the attacker holds the victim's key
    force_x_n: float = 0.0       # forge of ActuatorCmd: the force commanded [N]
    force_y_n: float = 0.0
    offset_m: list[float] = field(default_factory=lambda: [0.0, 0.0])   # spoof_state: the lie about the position [m]
    delay_s: float = 0.5         # replay: how old the replayed frames are [s]
    follow_counter: bool = False  # forge, spoof_state, forge_alarm: the next counter after the one last on the bus
    about: str = ""              # forge_alarm: the frame the forged alarm names (ActuatorCmd_2)
    alarm_kind: str = "spoofing"  # forge_alarm: what it says was seen
    cleared: bool = False        # forge_alarm: an episode's end (1) rather than its start (0)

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
    name: str = ""
    mass_kg: float = _PLANT.mass_kg      # the controller's nominal mass, and the plant's unless:
    plant_mass_kg: float = 0.0           # > 0: the plant's true mass (a model error); 0: = mass_kg
    offset_m: list[float] = field(default_factory=lambda: [0.0, 0.0])
    initial_deviation_m: list[float] = field(default_factory=lambda: [0.0, 0.0])
    initial_speed_deviation_mps: list[float] = field(default_factory=lambda: [0.0, 0.0])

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
    lanes: int = 1
    per_lane: int = 0
    spacing_m: float = 12.0
    lane_spacing_m: float = 12.0
    mass_kg: float = _PLANT.mass_kg
    mass_spread_kg: float = 0.0
    deviation_m: list[float] = field(default_factory=lambda: [0.0, 0.0])
    speed_deviation_mps: float = 0.0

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
    security: SecuritySection = field(default_factory=SecuritySection)
    faults: list[FaultConfig] = field(default_factory=list)
    vehicles: list[VehicleConfig] = field(default_factory=list)
    layout: LayoutConfig | None = None    # expands into vehicles (validate)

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

