"""What a scenario means for the runtime: the laws, triggers, start values and start-up
estimates every runtime (in-process, split rig and ECUs, FMUs, bench) builds from it.

Pure functions of the scenario; each runtime calls these and nothing else to turn a
scenario into objects, so they cannot differ between runtimes.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from fmu_setm.models.reference import SpeedProfile

if TYPE_CHECKING:
    from ..control.law import VehicleLaw
    from ..control.trigger import TriggerConfig
    from .model import Scenario


def initial_position(sc: Scenario, i: int) -> tuple[float, float]:
    """Vehicle i's (0-based) position at t = 0 [m]."""
    v = sc.vehicles[i]
    return v.offset_m[0] + v.initial_deviation_m[0], v.offset_m[1] + v.initial_deviation_m[1]


def initial_velocity(sc: Scenario, i: int) -> tuple[float, float]:
    """Vehicle i's (0-based) velocity at t = 0 [m/s]."""
    v = sc.vehicles[i]
    return sc.reference.speeds_mps[0] + v.initial_speed_deviation_mps[0], v.initial_speed_deviation_mps[1]


def neighbours_of(sc: Scenario, i: int) -> list[int]:
    """0-based indices of the vehicles 0-based vehicle i listens to, in edge order: both
    ends of an undirected edge listen to each other; a directed edge [a, b] (formation
    directed = true, as topology = "predecessor-follower" makes them) lets only a listen
    to b."""
    out = []
    directed = bool(sc.formation.directed)
    for a, b in sc.formation.edges:
        if a - 1 == i:
            out.append(b - 1)
        elif b - 1 == i and not directed:
            out.append(a - 1)
    return out


def neighbour_slots(sc: Scenario, i: int) -> list[int]:
    """0-based neighbours of 0-based vehicle i in slot order (ascending): slot k + 1 of
    its ECU FMU carries the state frames of the k-th of them."""
    return sorted(neighbours_of(sc, i))


def slot_count(sc: Scenario) -> int:
    """Neighbour slots of the ECU FMU: the most neighbours any vehicle has."""
    return max(len(neighbours_of(sc, i)) for i in range(len(sc.vehicles)))


def reference_profile(sc: Scenario) -> SpeedProfile:
    """The scenario's reference speed profile, integrated exactly for its position."""
    return SpeedProfile(tuple(sc.reference.times_s), tuple(sc.reference.speeds_mps))


def build_law(sc: Scenario, i: int) -> VehicleLaw:
    """Vehicle i's (0-based) control law, as its ECU runs it."""
    from ..control.law import Bounds, Gains, Neighbour, VehicleLaw
    from ..control.rbf import RbfConfig
    from ..control.safety import Limits
    c, k, p = sc.constraints, sc.controller, sc.plant
    bounds = Bounds(tuple(c.vx_mps), tuple(c.vy_mps), tuple(c.spacing_m), c.margin_mps)
    gains = Gains(k.k1_per_s, k.k2_per_s, k.kd_per_s, k.max_relative_speed_mps, k.spacing_barrier)
    r = k.rbf
    rbf = RbfConfig(r.nodes_x, r.nodes_y, r.width_scale, r.gamma, r.sigma_leak_per_s, r.max_drift_mps2,
                    r.adapt_period_s, r.signal)
    pinned = {q - 1 for q in sc.formation.pinned}
    nb = [Neighbour(j, sc.formation.edge_weight, tuple(sc.vehicles[j].offset_m)) for j in neighbours_of(sc, i)]
    v = sc.vehicles[i]
    # the controller knows its actuator's limits (and the mass it was told)
    limits = Limits(p.force_x_min_n, p.force_x_max_n, p.force_y_max_n)
    return VehicleLaw(tuple(v.offset_m), nb, sc.formation.pinning_weight if i in pinned else 0.0,
                      v.mass_kg, gains, bounds, rbf, limits)


def build_laws(sc: Scenario) -> list[VehicleLaw]:
    return [build_law(sc, i) for i in range(len(sc.vehicles))]


def trigger_config(sc: Scenario) -> TriggerConfig:
    from ..control.trigger import TriggerConfig
    t = sc.trigger
    return TriggerConfig(t.mode, t.delta1, t.delta2, t.eps, t.mu, t.fixed_delta, t.period_s,
                         accel_tol_mps2=t.accel_tol_mps2, dyn_sigma=t.dyn_sigma, dyn_lambda_per_s=t.dyn_lambda_per_s,
                         dyn_theta=t.dyn_theta, min_inter_event_s=t.min_inter_event_s)


def plant_start_values(sc: Scenario, i: int) -> dict:
    """The plant FMU's parameters for vehicle i (0-based), by the names of
    models.plant.PARAMETER_NAMES. The plant's mass is the vehicle's plant_mass_kg when
    given (a plant heavier or lighter than the controller's nominal mass_kg), else mass_kg."""
    p, v = sc.plant, sc.vehicles[i]
    x0, y0 = initial_position(sc, i)
    vx0, vy0 = initial_velocity(sc, i)
    values = {"mass_kg": float(v.plant_mass), "disturbance_seed": int(sc.seed + i),
              "x0_m": float(x0), "y0_m": float(y0), "vx0_mps": float(vx0), "vy0_mps": float(vy0),
              "substeps": int(p.substeps)}
    from fmu_setm.models.plant import PARAMETER_NAMES
    # every other plant parameter is a [plant] key of the same name
    return {name: values[name] if name in values else float(getattr(p, name)) for name in PARAMETER_NAMES}
