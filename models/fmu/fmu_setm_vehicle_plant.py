"""FMI 2.0 co-simulation wrapper of the vehicle plant (models/plant.py).

The physics module, the slave base (models/fmi_slave.py: the guarded doStep, the FMU
state) and the state table it consults (models/fmi_states.py) are bundled in the FMU's
resources under names no other FMU uses: every FMU of this package shares the host's
interpreter and sys.modules.

A step is computed into locals and committed only when every output is finite: a step
that would give a non-finite output, or one longer than the integration's stability
limit (models.plant.max_stable_substep_s times substeps, where RK4 would return finite
nonsense), answers fmi2Discard and leaves the state at t, so a master may retry with a
shorter step.
"""

import math

import fmu_setm_plant_physics as physics
from fmu_setm_plant_slave import Boolean, DefaultExperiment, Fmi2Causality, Fmi2Status, GuardedSlave, Integer, Real

# the interface is declared once, beside the physics
_PLANT_REAL_PARAMETERS = physics.REAL_PARAMETERS
_INITIAL_STATE_PARAMETERS = physics.INITIAL_STATE_PARAMETERS
_INTEGER_PARAMETERS = physics.INTEGER_PARAMETERS
_INPUTS = physics.INPUTS
_OUTPUTS = physics.OUTPUTS
_VALIDITY_OUTPUT = physics.VALIDITY_OUTPUT
# the scenario's bound ([plant].substeps): a step must end in bounded time
MAX_SUBSTEPS = 1000
_FAST_SPEED_MPS = 1000.0

_P, _IN, _OUT = Fmi2Causality.parameter, Fmi2Causality.input, Fmi2Causality.output
_isfinite = math.isfinite
_base_force_n = physics.Disturbance.force_n


class _LastValueDisturbance(physics.Disturbance):
    """The disturbance at the end of a step is needed again for the output acceleration
    and, when the master's time adds up exactly, at the start of the next step:
    remembering the last evaluation halves the sine evaluations per step."""

    def __init__(self, bound_n, seed):
        super().__init__(bound_n, seed)
        self._last_t_s = math.nan  # never equal, so the first call evaluates
        self._last_w = (0.0, 0.0)

    def force_n(self, t_s):
        if t_s == self._last_t_s:
            return self._last_w
        w = _base_force_n(self, t_s)
        self._last_t_s = t_s
        self._last_w = w
        return w


class FmuSetmVehiclePlant(GuardedSlave):
    """2-D point-mass vehicle with drag, rolling resistance, lateral damping, a seeded
    bounded disturbance and actuator force limits."""

    CAN_GET_AND_SET_STATE = True
    CHECKS_OWN_OUTPUTS = True

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.author = "fmu-setm"
        self.description = ("Vehicle plant: 2-D point mass with resistance, bounded "
                            "disturbance and force limits, RK4 over each step")
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=50.0,
                                                    step_size=0.001)
        for name, start, text in _PLANT_REAL_PARAMETERS + _INITIAL_STATE_PARAMETERS:
            self.add(Real, name, start, _P, text)
        for name, start, text in _INTEGER_PARAMETERS:
            self.add(Integer, name, start, _P, text)
        for name, start, text in _INPUTS:
            self.add(Real, name, start, _IN, text)
        for name, text in _OUTPUTS:
            self.add(Real, name, 0.0, _OUT, text)
        self.add(Boolean, _VALIDITY_OUTPUT[0], True, _OUT, _VALIDITY_OUTPUT[1])
        # the start values written into the model description come from here
        self._physics_at_start()

    # --- the guarded slave's hooks ------------------------------------------------------

    def _initialise(self):
        """Check the parameters, then (re)build the physics objects and set the state and
        the outputs at the start time: start values set by the master take effect here.
        Returns what is wrong with the parameters; nothing is changed then."""
        problems = []
        for name, _, _ in _PLANT_REAL_PARAMETERS + _INITIAL_STATE_PARAMETERS:
            if not _isfinite(getattr(self, name)):
                problems.append(f"{name} must be finite, got {getattr(self, name)!r}")
        if problems:
            return problems
        if not self.mass_kg > 0.0:
            problems.append(f"mass_kg must be > 0, got {self.mass_kg!r}")
        for name in ("drag_area_m2", "air_density_kgpm3", "rolling_coeff",
                     "lateral_damping_nspm", "disturbance_n", "force_y_max_n"):
            if getattr(self, name) < 0.0:
                problems.append(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if self.force_x_min_n > self.force_x_max_n:
            problems.append(f"force_x_min_n ({self.force_x_min_n!r}) exceeds "
                            f"force_x_max_n ({self.force_x_max_n!r})")
        if not 1 <= self.substeps <= MAX_SUBSTEPS:
            problems.append(f"substeps must be >= 1 and <= {MAX_SUBSTEPS}, got {self.substeps!r}")
        if problems:
            return problems
        for name, _, _ in _INPUTS:
            if not _isfinite(getattr(self, name)):
                return [f"input {name} must be finite (not NaN or infinite), got {getattr(self, name)!r}"]
        self._physics_at_start()
        return []

    def _physics_at_start(self):
        for name, _, _ in _PLANT_REAL_PARAMETERS + _INITIAL_STATE_PARAMETERS:
            setattr(self, name, float(getattr(self, name)))
        self._params = physics.PlantParams(
            disturbance_seed=self.disturbance_seed,
            **{name: getattr(self, name) for name, _, _ in _PLANT_REAL_PARAMETERS})
        self._dist = _LastValueDisturbance(self._params.disturbance_n,
                                           self._params.disturbance_seed)
        self._substeps = self.substeps
        # module attribute lookups taken off the per-step path
        self._step_rk4 = physics.step_rk4
        self._saturate_force = physics.saturate_force
        self._acceleration_mps2 = physics.acceleration_mps2
        self._max_stable_substep_s = physics.max_stable_substep_s
        # steps up to this are stable at any speed up to _FAST_SPEED_MPS: only a longer
        # step, or a faster vehicle, pays for the check at the current speed
        self._stable_below_s = physics.max_stable_substep_s(_FAST_SPEED_MPS, self._params) * self._substeps

        self._state = (self.x0_m, self.y0_m, self.vx0_mps, self.vy0_mps)
        self.x_m, self.y_m, self.vx_mps, self.vy_mps = self._state
        fx_cmd = float(self.force_x_cmd_n)
        fy_cmd = float(self.force_y_cmd_n)
        self.force_x_n, self.force_y_n = physics.saturate_force(fx_cmd, fy_cmd, self._params)
        self._last_fx_cmd = fx_cmd
        self._last_fy_cmd = fy_cmd
        self.ax_mps2, self.ay_mps2 = physics.acceleration_mps2(
            self.vx_mps, self.vy_mps, self.force_x_n, self.force_y_n,
            self._dist.force_n(self._start_time_s), self._params)

    def _step(self, t_s, h_s):
        # the command is finite here: the base refuses a step with a non-finite input
        fx_cmd = self.force_x_cmd_n
        fy_cmd = self.force_y_cmd_n
        params = self._params
        dist = self._dist
        if h_s > self._stable_below_s or not -_FAST_SPEED_MPS <= self._state[2] <= _FAST_SPEED_MPS:
            limit_s = self._max_stable_substep_s(self._state[2], params) * self._substeps
            if h_s > limit_s:
                self.log(f"doStep at t={t_s!r} with h={h_s!r} discarded: beyond the stability "
                         f"limit of the integration at this speed, {limit_s:.6g} s with substeps="
                         f"{self._substeps}; it stays at t: take a shorter step or more substeps",
                         Fmi2Status.discard)
                return False
        if fx_cmd != self._last_fx_cmd or fy_cmd != self._last_fy_cmd:
            # the bus holds a command over several plant steps
            force_x_n, force_y_n = self._saturate_force(fx_cmd, fy_cmd, params)
        else:
            force_x_n, force_y_n = self.force_x_n, self.force_y_n
        try:
            state = x, y, vx, vy = self._step_rk4(t_s, self._state, fx_cmd, fy_cmd, h_s, params, dist,
                                                  self._substeps)
            ax, ay = self._acceleration_mps2(vx, vy, force_x_n, force_y_n, dist.force_n(t_s + h_s), params)
            finite = (_isfinite(x) and _isfinite(y) and _isfinite(vx) and _isfinite(vy)
                      and _isfinite(ax) and _isfinite(ay))
            error = None
        except (ArithmeticError, ValueError) as err:   # an overflow inside the math module
            finite = False
            error = err
        if not finite:
            what = repr(error) if error is not None else f"x={x!r}, vx={vx!r}, ax={ax!r}"
            self.log(f"doStep at t={t_s!r} with h={h_s!r} discarded: the state would become "
                     f"non-finite ({what}); it stays at t, a shorter step may be tried",
                     Fmi2Status.discard)
            return False
        self._state = state
        self.x_m = x
        self.y_m = y
        self.vx_mps = vx
        self.vy_mps = vy
        self.ax_mps2 = ax
        self.ay_mps2 = ay
        self.force_x_n = force_x_n
        self.force_y_n = force_y_n
        self._last_fx_cmd = fx_cmd
        self._last_fy_cmd = fy_cmd
        return True
