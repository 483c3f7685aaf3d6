"""FMI 2.0 co-simulation wrapper of the vehicle plant (models/plant.py).

The physics module is bundled in the FMU's resources under a name no other FMU uses:
every pythonfmu FMU shares the host's interpreter and sys.modules.
"""

import math
import sys

from pythonfmu import Boolean, Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status

import fmu_setm_plant_physics as physics

# the interface is declared once, beside the physics
_PLANT_REAL_PARAMETERS = physics.REAL_PARAMETERS
_INITIAL_STATE_PARAMETERS = physics.INITIAL_STATE_PARAMETERS
_INTEGER_PARAMETERS = physics.INTEGER_PARAMETERS
_INPUTS = physics.INPUTS
_OUTPUTS = physics.OUTPUTS
_VALIDITY_OUTPUT = physics.VALIDITY_OUTPUT

_INF = math.inf
_NOT_SETTABLE = ("may not be set now: outputs never, parameters only before "
                 "exitInitializationMode")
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


def _forget_repeated_sys_path_entry(resources):
    """pythonfmu puts the resources folder at the front of sys.path on every
    instantiate: keep its first entry only, so many instances do not grow sys.path."""
    if resources and sys.path.count(str(resources)) > 1:
        first = sys.path.index(str(resources))
        sys.path[:] = sys.path[:first + 1] + [p for p in sys.path[first + 1:] if p != str(resources)]


class FmuSetmVehiclePlant(Fmi2Slave):
    """2-D point-mass vehicle with drag, rolling resistance, lateral damping, a seeded
    bounded disturbance and actuator force limits."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        _forget_repeated_sys_path_entry(self.resources)
        self.author = "fmu-setm"
        self.description = ("Vehicle plant: 2-D point mass with resistance, bounded "
                            "disturbance and force limits, RK4 over each step")
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=50.0,
                                                    step_size=0.001)

        for name, start, _ in (_PLANT_REAL_PARAMETERS + _INITIAL_STATE_PARAMETERS
                               + _INTEGER_PARAMETERS + _INPUTS):
            setattr(self, name, start)
        self._start_time_s = 0.0

        parameter_names = {}
        for name, _, text in _PLANT_REAL_PARAMETERS + _INITIAL_STATE_PARAMETERS:
            vr = self._register(Real, name, text, Fmi2Causality.parameter,
                                Fmi2Variability.fixed)
            parameter_names[vr] = name
        integer_names = {}
        for name, _, text in _INTEGER_PARAMETERS:
            vr = self._register(Integer, name, text, Fmi2Causality.parameter,
                                Fmi2Variability.fixed)
            integer_names[vr] = name
        input_names = {}
        for name, _, text in _INPUTS:
            vr = self._register(Real, name, text, Fmi2Causality.input,
                                Fmi2Variability.continuous)
            input_names[vr] = name
        output_names = {}
        for name, text in _OUTPUTS:
            vr = self._register(Real, name, text, Fmi2Causality.output,
                                Fmi2Variability.continuous, Fmi2Initial.exact)
            output_names[vr] = name

        self.sensors_valid = True
        vr = self._register(Boolean, _VALIDITY_OUTPUT[0], _VALIDITY_OUTPUT[1], Fmi2Causality.output,
                            Fmi2Variability.discrete, Fmi2Initial.exact)
        self._boolean_names = {vr: _VALIDITY_OUTPUT[0]}

        self._real_names = {**parameter_names, **input_names, **output_names}
        self._input_names = input_names
        self._integer_names = integer_names
        self._settable_reals_initialising = {**parameter_names, **input_names}
        self._settable_integers_initialising = integer_names
        self._settable_reals = self._settable_reals_initialising
        self._settable_integers = self._settable_integers_initialising

        # the start values written into the model description come from here
        self._initialise()
        self._ready = False  # until exitInitializationMode accepts the parameters

    def _register(self, kind, name, text, causality, variability, initial=None):
        var = kind(name, causality=causality, variability=variability, initial=initial,
                   description=text)
        self.register_variable(var)
        return var.value_reference

    # --- FMI life cycle ---------------------------------------------------------------
    #
    # Nothing here may raise: pythonfmu 0.7 answers a Python exception with fmi2Fatal and
    # releases the instance's Python objects without forgetting them, so the next call
    # on the instance, or freeInstance, releases them again and the host interpreter
    # segfaults later, far from the cause. Misuse is logged as an error instead, and
    # doStep, the one call whose status a pythonfmu slave controls, refuses to advance.

    def setup_experiment(self, start_time, stop_time, tolerance):
        self._start_time_s = float(start_time)

    def enter_initialization_mode(self):
        self._settable_reals = self._settable_reals_initialising
        self._settable_integers = self._settable_integers_initialising

    def exit_initialization_mode(self):
        try:
            problems = self._initialise()
        except Exception as err:  # a bug, but see above: it must not escape
            problems = [repr(err)]
        if problems:
            self.log("exitInitializationMode: " + "; ".join(problems)
                     + "; every doStep will be refused", Fmi2Status.error)
        self._ready = not problems
        self._settable_reals = self._input_names
        self._settable_integers = {}

    def do_step(self, current_time, step_size):
        fx_cmd = self.force_x_cmd_n
        fy_cmd = self.force_y_cmd_n
        # NaN fails every comparison; an infinite command is fine, it saturates
        if (not (self._ready and 0.0 <= step_size < _INF and -_INF < current_time < _INF)
                or fx_cmd != fx_cmd or fy_cmd != fy_cmd):
            self._log_refused_step(current_time, step_size, fx_cmd, fy_cmd)
            return False
        try:
            params = self._params
            dist = self._dist
            if fx_cmd != self._last_fx_cmd or fy_cmd != self._last_fy_cmd:
                # the bus holds a command over several plant steps
                self.force_x_n, self.force_y_n = self._saturate_force(fx_cmd, fy_cmd, params)
                self._last_fx_cmd = fx_cmd
                self._last_fy_cmd = fy_cmd
            x, y, vx, vy = self._state = self._step_rk4(
                current_time, self._state, fx_cmd, fy_cmd, step_size, params, dist,
                self._substeps)
            self.x_m = x
            self.y_m = y
            self.vx_mps = vx
            self.vy_mps = vy
            self.ax_mps2, self.ay_mps2 = self._acceleration_mps2(
                vx, vy, self.force_x_n, self.force_y_n,
                dist.force_n(current_time + step_size), params)
        except Exception as err:
            self.log(f"doStep at t={current_time!r} failed: {err!r}", Fmi2Status.error)
            return False
        return True

    def _log_refused_step(self, current_time, step_size, fx_cmd, fy_cmd):
        if not self._ready:
            why = "the instance is not (validly) initialised"
        elif not 0.0 <= step_size < _INF:
            why = f"step_size must be finite and >= 0, got {step_size!r}"
        elif not -_INF < current_time < _INF:
            why = f"current_time must be finite, got {current_time!r}"
        else:
            why = f"command is NaN: force_x_cmd_n={fx_cmd!r}, force_y_cmd_n={fy_cmd!r}"
        self.log(f"doStep at t={current_time!r} refused: {why}", Fmi2Status.error)

    # --- variable access --------------------------------------------------------------
    #
    # pythonfmu's generic accessors look up and type-check every variable on every call
    # and raise on misuse (see above); these use one dict lookup on the fast path and
    # refuse, with a logged error, what FMI forbids: a wrong type, setting an output,
    # setting a fixed parameter once initialised.

    def get_real(self, vrs):
        names = self._real_names
        try:
            return [getattr(self, names[vr]) for vr in vrs]
        except KeyError:
            return [getattr(self, names[vr]) if vr in names
                    else self._refuse("getReal", vr, "not a Real", math.nan) for vr in vrs]

    def get_integer(self, vrs):
        names = self._integer_names
        return [getattr(self, names[vr]) if vr in names
                else self._refuse("getInteger", vr, "not an Integer", 0) for vr in vrs]

    def get_boolean(self, vrs):
        names = self._boolean_names
        return [getattr(self, names[vr]) if vr in names
                else self._refuse("getBoolean", vr, "not a Boolean", False) for vr in vrs]

    def get_string(self, vrs):
        return [self._refuse("getString", vr, "not a String", "") for vr in vrs]

    def set_real(self, vrs, values):
        names = self._settable_reals
        for vr, value in zip(vrs, values):
            if vr in names:
                setattr(self, names[vr], value)
            else:
                self._refuse("setReal", vr, _NOT_SETTABLE)

    def set_integer(self, vrs, values):
        names = self._settable_integers
        for vr, value in zip(vrs, values):
            if vr in names:
                setattr(self, names[vr], int(value))
            else:
                self._refuse("setInteger", vr, _NOT_SETTABLE)

    def set_boolean(self, vrs, values):
        for vr in vrs:
            self._refuse("setBoolean", vr, _NOT_SETTABLE if vr in self._boolean_names else "not a Boolean")

    def set_string(self, vrs, values):
        for vr in vrs:
            self._refuse("setString", vr, "not a String")

    def _refuse(self, call, vr, why, result=None):
        var = self.vars.get(vr)
        name = f" ({var.name})" if var is not None else ""
        self.log(f"{call}: valueReference {vr}{name} refused: {why}", Fmi2Status.error)
        return result

    # --- internals --------------------------------------------------------------------

    def _initialise(self):
        """(Re)build the physics objects from the parameters and set the state and the
        outputs at the start time: start values set by the master take effect here.
        Returns what is wrong with the parameters; nothing is changed then."""
        problems = []
        for name, _, _ in _PLANT_REAL_PARAMETERS + _INITIAL_STATE_PARAMETERS:
            if not math.isfinite(getattr(self, name)):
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
        if self.substeps < 1:
            problems.append(f"substeps must be >= 1, got {self.substeps!r}")
        if problems:
            return problems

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
        return problems
