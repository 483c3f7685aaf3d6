"""The package's errors, one family: what the user can fix, and what failed while running.

The CLI prints any of them on one line and exits with the class's exit_code (--debug
shows the whole chain). Library code names its own parameters and scenario keys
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
