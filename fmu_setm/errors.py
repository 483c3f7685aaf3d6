"""The package's errors, one family: what the user can fix, and what failed while running.

The CLI prints any of them on one line and exits with the class's exit_code (--debug
shows the whole chain). Interrupted (a KeyboardInterrupt, not an error) is a run stopped
by SIGINT or SIGTERM between two steps (fmu_setm.signals): exit 130 / 143. Library code names its own parameters and scenario keys
(`bitrate_bps`, `trigger.delta1`), never a CLI flag: the CLI maps its flags itself.
"""


class SetmError(Exception):
    """Anything this package reports on purpose; exit status 1 unless a subclass says
    otherwise."""

    exit_code = 1

    def __init__(self, key: str, rule: str):
        super().__init__(f"{key}: {rule}")
        self.key = key
        self.rule = rule


class InputError(SetmError):
    """Bad input the user can fix: `key` names the scenario key, parameter or file, and
    `rule` what it must be. Exit status 2."""

    exit_code = 2


class SimulationError(SetmError):
    """A run that started and could not finish (an FMU refused a step, a bus failed, a
    state went non-finite). Exit status 1."""


class ExportError(SetmError):
    """Building or checking the FMUs and system files failed. Exit status 1."""


class Interrupted(KeyboardInterrupt):
    """The run was stopped by a signal (SIGINT, SIGTERM; fmu_setm.signals), acted on
    between two steps, never inside an FMU call. A KeyboardInterrupt, so code that cleans
    up on Ctrl-C does so on SIGTERM too. step / t_s: the last step whose stages all ran
    and its simulation time, when the stepper raised it (None elsewhere). Exit status
    128 + the signal's number: 130 for SIGINT, 143 for SIGTERM."""

    def __init__(self, signum: int, step: int | None = None, t_s: float | None = None):
        import signal as _signal
        try:
            self.name = _signal.Signals(signum).name
        except ValueError:
            self.name = f"signal {signum}"
        where = f" after step {step} (t = {t_s:.6f} s)" if step is not None and t_s is not None else ""
        super().__init__(f"{self.name}{where}")
        self.signum = int(signum)
        self.step = step
        self.t_s = t_s

    @property
    def exit_code(self) -> int:
        return 128 + self.signum
