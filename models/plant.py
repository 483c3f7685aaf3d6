"""Vehicle plant physics: a 2-D point mass with drag, rolling resistance, lateral
damping, a seeded bounded disturbance and an actuator force limit.

This module is copied verbatim into the plant FMU's resources, so it imports nothing
but the standard library: the FMU must run in any FMI master, with or without this
package (or numpy) installed.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

GRAVITY_MPS2 = 9.81
# Rolling resistance changes sign with the speed; tanh keeps the force smooth so the
# integrator never sees a discontinuity at standstill.
ROLLING_SMOOTHING_MPS = 0.1
# Classic RK4 is stable for lambda * h in [-2.785, 0] on a real negative eigenvalue
# lambda; the bound below keeps 10 % of it for the speed changing within the step.
RK4_STABLE_LAMBDA_H = 2.5


@dataclass(frozen=True)
class PlantParams:
    mass_kg: float = 1800.0
    drag_area_m2: float = 0.7            # Cd * A
    air_density_kgpm3: float = 1.225
    rolling_coeff: float = 0.012
    lateral_damping_nspm: float = 400.0  # tyre/steering damping of the lateral motion
    disturbance_n: float = 150.0         # bound of |w| per axis
    disturbance_seed: int = 0
    force_x_min_n: float = -9000.0       # braking limit
    force_x_max_n: float = 5400.0        # traction limit
    force_y_max_n: float = 3000.0        # symmetric lateral limit


# ---- the plant FMU's interface: the one list every runtime and the export read ----------
# (name, start, description); REAL_PARAMETERS are exactly PlantParams' Real fields
_D = PlantParams()
REAL_PARAMETERS = (
    ("mass_kg", _D.mass_kg, "vehicle mass"),
    ("drag_area_m2", _D.drag_area_m2, "drag coefficient times frontal area"),
    ("air_density_kgpm3", _D.air_density_kgpm3, "air density"),
    ("rolling_coeff", _D.rolling_coeff, "rolling resistance coefficient"),
    ("lateral_damping_nspm", _D.lateral_damping_nspm, "lateral damping"),
    ("disturbance_n", _D.disturbance_n, "bound of the disturbance force per axis"),
    ("force_x_min_n", _D.force_x_min_n, "braking force limit (negative)"),
    ("force_x_max_n", _D.force_x_max_n, "traction force limit"),
    ("force_y_max_n", _D.force_y_max_n, "symmetric lateral force limit"),
)
INITIAL_STATE_PARAMETERS = (
    ("x0_m", 0.0, "initial longitudinal position"),
    ("y0_m", 0.0, "initial lateral position"),
    ("vx0_mps", 12.0, "initial longitudinal speed"),
    ("vy0_mps", 0.0, "initial lateral speed"),
)
INTEGER_PARAMETERS = (
    ("disturbance_seed", _D.disturbance_seed, "seed of the disturbance tones"),
    ("substeps", 1, "RK4 steps per communication step"),
)
INPUTS = (
    ("force_x_cmd_n", 0.0, "commanded longitudinal force, held over the step"),
    ("force_y_cmd_n", 0.0, "commanded lateral force, held over the step"),
)
OUTPUTS = (
    ("x_m", "longitudinal position"),
    ("y_m", "lateral position"),
    ("vx_mps", "longitudinal speed"),
    ("vy_mps", "lateral speed"),
    ("ax_mps2", "longitudinal acceleration at the end of the step"),
    ("ay_mps2", "lateral acceleration at the end of the step"),
    ("force_x_n", "applied longitudinal force after saturation"),
    ("force_y_n", "applied lateral force after saturation"),
)
# A signal qualifier: true from initialisation on. A master that passes 0 / false before
# it has read an output (fmpy's SSP master does) tells a consumer that the position and
# speed outputs do not hold the plant's state yet.
VALIDITY_OUTPUT = ("sensors_valid", "true once the outputs hold the plant's state")

INPUT_NAMES = tuple(name for name, _, _ in INPUTS)
OUTPUT_NAMES = tuple(name for name, _ in OUTPUTS)
PARAMETER_NAMES = tuple(name for name, _, _ in REAL_PARAMETERS + INITIAL_STATE_PARAMETERS + INTEGER_PARAMETERS)


class Disturbance:
    """Bounded gusts: per axis a sum of three sinusoids with seeded frequencies and
    phases. |w| <= disturbance_n per axis at all times (amplitudes sum to the bound)."""

    N_TONES = 3

    def __init__(self, bound_n: float, seed: int):
        rng = random.Random(seed)
        self.bound_n = bound_n
        self.tones = []  # (axis, amplitude_n, omega_radps, phase_rad)
        for axis in (0, 1):
            weights = [rng.uniform(0.5, 1.0) for _ in range(self.N_TONES)]
            total = sum(weights)
            for w in weights:
                freq_hz = rng.uniform(0.05, 0.5)
                self.tones.append((axis, bound_n * w / total, 2.0 * math.pi * freq_hz,
                                   rng.uniform(0.0, 2.0 * math.pi)))
        # force_n's unrolled sum: axis 0's tones, then axis 1's, each in drawing order
        self._by_axis = tuple(t for t in self.tones if t[0] == 0) + tuple(t for t in self.tones if t[0] == 1)

    def force_n(self, t_s: float) -> tuple[float, float]:
        # the sum over self.tones in their order, per axis, unrolled (it runs several
        # times per step): the same operations, so the same bits
        (_, a0, o0, p0), (_, a1, o1, p1), (_, a2, o2, p2), (_, a3, o3, p3), (_, a4, o4, p4), (_, a5, o5, p5) = \
            self._by_axis
        sin = math.sin
        wx = 0.0 + a0 * sin(o0 * t_s + p0)
        wx += a1 * sin(o1 * t_s + p1)
        wx += a2 * sin(o2 * t_s + p2)
        wy = 0.0 + a3 * sin(o3 * t_s + p3)
        wy += a4 * sin(o4 * t_s + p4)
        wy += a5 * sin(o5 * t_s + p5)
        return wx, wy


def saturate_force(fx_cmd_n: float, fy_cmd_n: float, p: PlantParams) -> tuple[float, float]:
    """The actuator limit lives in the plant: the controller may ask for anything."""
    fx = min(max(fx_cmd_n, p.force_x_min_n), p.force_x_max_n)
    fy = min(max(fy_cmd_n, -p.force_y_max_n), p.force_y_max_n)
    return fx, fy


def resistance_n(vx_mps: float, vy_mps: float, p: PlantParams) -> tuple[float, float]:
    """Resisting forces (negative of the paper's unknown m*f(x)) per axis, in N."""
    drag = 0.5 * p.air_density_kgpm3 * p.drag_area_m2 * vx_mps * abs(vx_mps)
    rolling = p.mass_kg * GRAVITY_MPS2 * p.rolling_coeff * math.tanh(vx_mps / ROLLING_SMOOTHING_MPS)
    return drag + rolling, p.lateral_damping_nspm * vy_mps


def acceleration_mps2(vx: float, vy: float, fx_n: float, fy_n: float,
                      w: tuple[float, float], p: PlantParams) -> tuple[float, float]:
    """v' = (F_actuator - F_resist + w) / m, with F_actuator already saturated."""
    rx, ry = resistance_n(vx, vy, p)
    return (fx_n - rx + w[0]) / p.mass_kg, (fy_n - ry + w[1]) / p.mass_kg


def max_stable_substep_s(vx_mps: float, p: PlantParams) -> float:
    """The longest RK4 step [s] that is stable at longitudinal speed vx_mps: the speed
    equations are decoupled with eigenvalues -d(resistance)/dv / m, largest in magnitude
    at standstill, where the smoothed rolling resistance is steepest."""
    lam_x_per_s = (p.air_density_kgpm3 * p.drag_area_m2 * abs(vx_mps)
                   + p.mass_kg * GRAVITY_MPS2 * p.rolling_coeff / ROLLING_SMOOTHING_MPS) / p.mass_kg
    lam_per_s = max(lam_x_per_s, p.lateral_damping_nspm / p.mass_kg)
    return RK4_STABLE_LAMBDA_H / lam_per_s if lam_per_s > 0.0 else math.inf


def step_rk4(t_s: float, state: tuple[float, float, float, float], fx_cmd_n: float,
             fy_cmd_n: float, dt_s: float, p: PlantParams, dist: Disturbance,
             substeps: int = 1) -> tuple[float, float, float, float]:
    """Advance (x_m, y_m, vx_mps, vy_mps) over dt_s with the command held (zero-order
    hold, as the bus delivers it), classic RK4 in `substeps` equal parts.

    The four stages are acceleration_mps2 written out, with the products of parameters
    it evaluates first taken out of the loop: Python evaluates a * b * c * v as
    ((a * b) * c) * v, so (a * b) * c computed once is the same number, and the result
    is bit for bit that of calling acceleration_mps2 (tests/test_plant.py holds the two
    to it); a call per stage cost more than the arithmetic."""
    fx, fy = saturate_force(fx_cmd_n, fy_cmd_n, p)
    x, y, vx, vy = state
    h = dt_s / substeps
    t = t_s
    m = p.mass_kg
    k_drag = 0.5 * p.air_density_kgpm3 * p.drag_area_m2       # drag = k_drag * v * |v|
    k_roll = p.mass_kg * GRAVITY_MPS2 * p.rolling_coeff        # rolling = k_roll * tanh(v / s)
    damp = p.lateral_damping_nspm
    tanh = math.tanh
    s_roll = ROLLING_SMOOTHING_MPS
    half_h = 0.5 * h
    sixth_h = h / 6.0
    force_n = dist.force_n
    w0x, w0y = force_n(t)
    for _ in range(substeps):
        # the disturbance depends on time only: three evaluations serve the four stages
        whx, why = force_n(t + 0.5 * h)
        w1x, w1y = force_n(t + h)
        a1x = (fx - (k_drag * vx * abs(vx) + k_roll * tanh(vx / s_roll)) + w0x) / m
        a1y = (fy - damp * vy + w0y) / m
        v2x, v2y = vx + half_h * a1x, vy + half_h * a1y
        a2x = (fx - (k_drag * v2x * abs(v2x) + k_roll * tanh(v2x / s_roll)) + whx) / m
        a2y = (fy - damp * v2y + why) / m
        v3x, v3y = vx + half_h * a2x, vy + half_h * a2y
        a3x = (fx - (k_drag * v3x * abs(v3x) + k_roll * tanh(v3x / s_roll)) + whx) / m
        a3y = (fy - damp * v3y + why) / m
        v4x, v4y = vx + h * a3x, vy + h * a3y
        a4x = (fx - (k_drag * v4x * abs(v4x) + k_roll * tanh(v4x / s_roll)) + w1x) / m
        a4y = (fy - damp * v4y + w1y) / m
        x += sixth_h * (vx + 2.0 * v2x + 2.0 * v3x + v4x)
        y += sixth_h * (vy + 2.0 * v2y + 2.0 * v3y + v4y)
        vx += sixth_h * (a1x + 2.0 * a2x + 2.0 * a3x + a4x)
        vy += sixth_h * (a1y + 2.0 * a2y + 2.0 * a3y + a4y)
        t += h
        w0x, w0y = w1x, w1y
    return x, y, vx, vy
