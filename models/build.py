"""Build the FMUs from the scripts in models/fmu: the plant (with the physics of
models/plant.py bundled), and, for one scenario, the ECU and the CAN bus."""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

PLANT_FMU_NAME = "FmuSetmVehiclePlant.fmu"
PLANT_SCRIPT_NAME = "fmu_setm_vehicle_plant.py"
# The script imports the physics under this name; it must not collide with a module of
# any other FMU loaded into the same interpreter.
PLANT_PHYSICS_MODULE = "fmu_setm_plant_physics"
ECU_FMU_NAME = "FmuSetmEcu.fmu"
ECU_SCRIPT_NAME = "fmu_setm_ecu.py"
BUS_FMU_NAME = "FmuSetmCanBus.fmu"
BUS_SCRIPT_NAME = "fmu_setm_can_bus.py"
# the file both read their scenario from, in their resources
SCENARIO_RESOURCE = "fmu_setm_scenario.toml"

_MODELS_DIR = Path(__file__).resolve().parent


def build_plant_fmu(out_dir) -> Path:
    """Write PLANT_FMU_NAME into out_dir (created if missing) and return its path.

    The FMU carries its own copy of the physics, so it needs neither numpy nor this
    package at run time.
    """
    from pythonfmu.builder import FmuBuilder

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    dest = out_dir / PLANT_FMU_NAME
    script_stem = Path(PLANT_SCRIPT_NAME).stem
    with tempfile.TemporaryDirectory(prefix="fmu_setm_build_") as tmp:
        project = Path(tmp)
        script = project / PLANT_SCRIPT_NAME
        physics = project / f"{PLANT_PHYSICS_MODULE}.py"
        shutil.copyfile(_MODELS_DIR / "fmu" / PLANT_SCRIPT_NAME, script)
        shutil.copyfile(_MODELS_DIR / "plant.py", physics)
        saved_path = list(sys.path)
        # The builder imports the script (and through it the physics) into this
        # interpreter and leaves its folder on sys.path: a stale copy from an earlier
        # build would otherwise be used for the model description.
        _forget_modules(script_stem)
        try:
            built = FmuBuilder.build_FMU(script, dest=dest, project_files=[physics])
        finally:
            sys.path[:] = saved_path
            _forget_modules(script_stem)
    return Path(built)


def build_ecu_fmu(out_dir, scenario_toml: str) -> Path:
    """The ECU FMU for the scenario whose TOML text is given (parameter `vehicle`
    picks the vehicle); it imports this package at run time."""
    return _build_scenario_fmu(out_dir, ECU_SCRIPT_NAME, ECU_FMU_NAME, scenario_toml)


def build_bus_fmu(out_dir, scenario_toml: str) -> Path:
    """The CAN bus FMU for the scenario whose TOML text is given (its vehicles, bitrate
    and queue depth); it imports this package at run time."""
    return _build_scenario_fmu(out_dir, BUS_SCRIPT_NAME, BUS_FMU_NAME, scenario_toml)


def _build_scenario_fmu(out_dir, script_name: str, fmu_name: str, scenario_toml: str) -> Path:
    from pythonfmu.builder import FmuBuilder

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    script_stem = Path(script_name).stem
    with tempfile.TemporaryDirectory(prefix="fmu_setm_build_") as tmp:
        project = Path(tmp)
        script = project / script_name
        scenario = project / SCENARIO_RESOURCE
        shutil.copyfile(_MODELS_DIR / "fmu" / script_name, script)
        scenario.write_text(scenario_toml, encoding="utf-8")
        saved_path = list(sys.path)
        _forget_modules(script_stem)
        try:
            built = FmuBuilder.build_FMU(script, dest=out_dir / fmu_name, project_files=[scenario])
        finally:
            sys.path[:] = saved_path
            _forget_modules(script_stem)
    return Path(built)


def _forget_modules(script_stem: str) -> None:
    for name in (script_stem, PLANT_PHYSICS_MODULE):
        sys.modules.pop(name, None)


if __name__ == "__main__":
    print(build_plant_fmu(sys.argv[1] if len(sys.argv) > 1 else "."))
