"""fmu-setm: switched event-triggered, state-constrained formation control of a vehicle
platoon, co-simulated with plant FMUs and ECUs on a CAN bus.

The path a signal travels is the package's structure:

    scenario/   the TOML file's dataclasses, loading, and what a scenario derives
    control/    constraint map, RBF network, backstepping law, triggers (no bus, no FMI)
    nodes/      sensors, ECU, actuator gateway, bus monitor
    sim/        the one fixed-step stepper: in-process run, split rig and ECU, bench
    fmi/        FMU host and builder, the ECU and bus FMUs, SSP/OSP export, a master
    results/    the run record, summary, comparison, trace and figures
    cli/        parse, call the library, print

Names load on first use, so `import fmu_setm.control.law` loads neither fmpy nor
python-can nor cantools.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .api import compare, run
    from .fmi.export import export as export_system
    from .fmi.fmi2.master import simulate_system
    from .results.tables import read_trace
    from .sweep.store import read_runs
    from .scenario import Scenario, load_scenario

_EXPORTS = {
    "compare": ("api", "compare"),
    "run": ("api", "run"),
    "Scenario": ("scenario", "Scenario"),
    "load_scenario": ("scenario", "load_scenario"),
    "simulate_system": ("fmi.fmi2.master", "simulate_system"),
    "export_system": ("fmi.export", "export"),
    "read_trace": ("results.tables", "read_trace"),
    "read_runs": ("sweep.store", "read_runs"),
}

__all__ = sorted(_EXPORTS)
__version__ = "0.1.0"


def _checkout_subpackages() -> None:
    # fmu_setm.can_bus and fmu_setm.models live in can_bus/ and models/ beside this
    # folder; an install maps them (pyproject.toml's package-dir), a checkout on
    # PYTHONPATH finds them through this package's path
    from pathlib import Path
    root = Path(__file__).resolve().parent.parent
    if (root / "pyproject.toml").is_file() and (root / "can_bus" / "__init__.py").is_file() \
            and (root / "models" / "__init__.py").is_file() and str(root) not in __path__:
        __path__.append(str(root))


_checkout_subpackages()


def __getattr__(name: str):
    target = _EXPORTS.get(name)
    if target is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{target[0]}", __name__), target[1])
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
