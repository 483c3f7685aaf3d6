"""Build the FMUs with pythonfmu: the plant from models/fmu (with the physics of
models/plant.py bundled), and, for one scenario, the ECU and the CAN bus from
fmu_setm/fmi/fmus."""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

import models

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

_MODELS_DIR = Path(models.__file__).resolve().parent
_SCRIPTS_DIR = Path(__file__).resolve().parent / "fmus"


def build_plant_fmu(out_dir) -> Path:
    """Write PLANT_FMU_NAME into out_dir (created if missing) and return its path.

    The FMU carries its own copy of the physics, so it needs neither numpy nor this
    package at run time.
    """
    physics = (_MODELS_DIR / "plant.py").read_text(encoding="utf-8")
    return _build_fmu(out_dir, _MODELS_DIR / "fmu" / PLANT_SCRIPT_NAME, PLANT_FMU_NAME,
                      {f"{PLANT_PHYSICS_MODULE}.py": physics})


def ensure_plant_fmu(fmu_dir) -> Path:
    """The plant FMU in fmu_dir, built there first if it is missing."""
    path = Path(fmu_dir) / PLANT_FMU_NAME
    if not path.is_file():
        path = build_plant_fmu(fmu_dir)
    return path


def build_ecu_fmu(out_dir, scenario_toml: str) -> Path:
    """The ECU FMU for the scenario whose TOML text is given (parameter `vehicle`
    picks the vehicle); it imports this package at run time."""
    return _build_fmu(out_dir, _SCRIPTS_DIR / ECU_SCRIPT_NAME, ECU_FMU_NAME, {SCENARIO_RESOURCE: scenario_toml})


def build_bus_fmu(out_dir, scenario_toml: str) -> Path:
    """The CAN bus FMU for the scenario whose TOML text is given (its vehicles, bitrate
    and queue depth); it imports this package at run time."""
    return _build_fmu(out_dir, _SCRIPTS_DIR / BUS_SCRIPT_NAME, BUS_FMU_NAME, {SCENARIO_RESOURCE: scenario_toml})


def _build_fmu(out_dir, script_path: Path, fmu_name: str, resources: dict[str, str]) -> Path:
    """Build the pythonfmu script at script_path into out_dir/<fmu_name>, with the given
    files (name -> text) in its resources."""
    from pythonfmu.builder import FmuBuilder

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    script_name = script_path.name
    script_stem = script_path.stem
    with tempfile.TemporaryDirectory(prefix="fmu_setm_build_") as tmp:
        project = Path(tmp)
        script = project / script_name
        shutil.copyfile(script_path, script)
        files = []
        for name, text in resources.items():
            files.append(project / name)
            files[-1].write_text(text, encoding="utf-8")
        saved_path = list(sys.path)
        # The builder imports the script (and through it the physics) into this
        # interpreter and leaves its folder on sys.path: a stale copy from an earlier
        # build would otherwise be used for the model description.
        _forget_modules(script_stem)
        try:
            built = FmuBuilder.build_FMU(script, dest=out_dir / fmu_name, project_files=files)
        finally:
            sys.path[:] = saved_path
            _forget_modules(script_stem)
    return Path(built)


def _forget_modules(script_stem: str) -> None:
    for name in (script_stem, PLANT_PHYSICS_MODULE):
        sys.modules.pop(name, None)


if __name__ == "__main__":
    print(build_plant_fmu(sys.argv[1] if len(sys.argv) > 1 else "."))
