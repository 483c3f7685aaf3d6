"""Build the FMUs with pythonfmu: the plant from models/fmu (with the physics of
models/plant.py bundled), and, for one scenario, the ECU and the CAN bus from
fmu_setm/fmi/fmus.

Each FMU's Linux binary is then wrapped in the FMI status shim (shim/fmi2_status_shim.c,
compiled here with the system's C compiler): pythonfmu 0.7 answers fmi2OK for every call
but doStep whatever the Python slave decides, and the shim turns a call during which the
slave logged an error into an fmi2Error (see the C file). Without a C compiler the FMU is
built without it, and a warning says what is lost: misuse is then logged but answered
fmi2OK. `has_status_shim(path)` tells which an FMU got.
"""

from __future__ import annotations

import functools
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import warnings
import zipfile
from pathlib import Path

from fmu_setm import models

PLANT_FMU_NAME = "FmuSetmVehiclePlant.fmu"
PLANT_SCRIPT_NAME = "fmu_setm_vehicle_plant.py"
# The script imports the physics under this name; it must not collide with a module of
# any other FMU loaded into the same interpreter.
PLANT_PHYSICS_MODULE = "fmu_setm_plant_physics"
# and its slave base (models/fmi_slave.py) under this one
PLANT_SLAVE_MODULE = "fmu_setm_plant_slave"
ECU_FMU_NAME = "FmuSetmEcu.fmu"
ECU_SCRIPT_NAME = "fmu_setm_ecu.py"
BUS_FMU_NAME = "FmuSetmCanBus.fmu"
BUS_SCRIPT_NAME = "fmu_setm_can_bus.py"
# the file both read their scenario from, in their resources
SCENARIO_RESOURCE = "fmu_setm_scenario.toml"
# the copy of the scenario's [security].key_file both carry in their resources (SecOC
# with a key file): the exported system runs from any working directory
KEY_RESOURCE = "fmu_setm_keys.json"
# the mode of that copy in the build folder, and so in the FMU's zip (can_bus.keys)
KEY_RESOURCE_MODE = 0o600


def with_bundled_keys(sc, key_path) -> tuple[object, str | None]:
    """(sc, problem): sc with [security].key_file at key_path, the copy of the scenario's
    key file an FMU carries (KEY_RESOURCE), so the keys never depend on the importer's
    working directory; a problem line when the scenario names a key file and key_path is
    no file. A scenario without a key file (keys derived from its seed, or no SecOC) is as
    it is."""
    import dataclasses
    sec = sc.security
    if sec.mode != "secoc" or not str(sec.key_file):
        return sc, None
    key_path = Path(key_path)
    if not key_path.is_file():
        return sc, (f"scenario: security.key_file: the FMU carries no key file in its resources "
                    f"({KEY_RESOURCE}); export the scenario again with its key file in place")
    try:
        # a master's unzip (zipfile, fmpy) drops the mode the FMU's zip records for it
        os.chmod(key_path, KEY_RESOURCE_MODE)
    except OSError:
        pass   # a read-only extraction: its folder's own permissions are what protects it
    return dataclasses.replace(sc, security=dataclasses.replace(sec, key_file=str(key_path))), None

_MODELS_DIR = Path(models.__file__).resolve().parent
_SCRIPTS_DIR = Path(__file__).resolve().parent / "fmus"
_SHIM_SOURCE = Path(__file__).resolve().parent / "shim" / "fmi2_status_shim.c"
# pythonfmu's binary beside the shim, which loads it under this suffix
INNER_BINARY_SUFFIX = ".pythonfmu.so"
_LINUX_BINARIES = "binaries/linux64/"
# what each FMU declares it can do with its state (models/fmi_slave.py, models/fmu/):
# the plant and the ECU restore a state exactly; the bus cannot (its candump log is
# written as it goes), and says so
_STATE_OPTIONS = {PLANT_FMU_NAME: True, ECU_FMU_NAME: True, BUS_FMU_NAME: False}


# what the plant FMU was built from (plant_source_digest), in its resources: a cached
# FMU built by another version of this package is built again
PLANT_SOURCE_RESOURCE = "fmu_setm_plant_source.sha256"


@functools.lru_cache(maxsize=1)
def plant_source_digest() -> str:
    """SHA-256 of everything the plant FMU is built from: its script, the physics, the
    slave base, the status shim's C source and pythonfmu's version."""
    import hashlib
    from importlib.metadata import version

    h = hashlib.sha256()
    for path in (_MODELS_DIR / "fmu" / PLANT_SCRIPT_NAME, _MODELS_DIR / "plant.py",
                 _MODELS_DIR / "fmi_slave.py", _SHIM_SOURCE):
        h.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    h.update(version("pythonfmu").encode())
    return h.hexdigest()


def build_plant_fmu(out_dir) -> Path:
    """Write PLANT_FMU_NAME into out_dir (created if missing) and return its path.

    The FMU carries its own copy of the physics and of its slave base, so it needs
    neither numpy nor this package at run time.
    """
    physics = (_MODELS_DIR / "plant.py").read_text(encoding="utf-8")
    slave = (_MODELS_DIR / "fmi_slave.py").read_text(encoding="utf-8")
    return _build_fmu(out_dir, _MODELS_DIR / "fmu" / PLANT_SCRIPT_NAME, PLANT_FMU_NAME,
                      {f"{PLANT_PHYSICS_MODULE}.py": physics, f"{PLANT_SLAVE_MODULE}.py": slave,
                       PLANT_SOURCE_RESOURCE: plant_source_digest() + "\n"})


def ensure_plant_fmu(fmu_dir) -> Path:
    """The plant FMU in fmu_dir, built there first if it is missing or incomplete.

    Built beside and moved into place in one rename: processes sharing fmu_dir (the
    workers of a sweep, an interrupted build) see no FMU or a whole one, never a zip
    still being written."""
    path = Path(fmu_dir) / PLANT_FMU_NAME
    if _complete(path, plant_source_digest()):
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".fmu_setm_build_", dir=path.parent) as tmp:
        os.replace(build_plant_fmu(tmp), path)
    return path


def _complete(fmu_path: Path, digest: str) -> bool:
    """Whether fmu_path is a whole plant FMU (a zip with its model description and
    binaries) built from the sources whose digest is given."""
    try:
        with zipfile.ZipFile(fmu_path) as z:
            names = z.namelist()
            built_from = z.read(f"resources/{PLANT_SOURCE_RESOURCE}").decode("ascii", "replace").strip()
    except (OSError, KeyError, zipfile.BadZipFile):
        return False
    return (built_from == digest and "modelDescription.xml" in names
            and any(n.startswith("binaries/") and not n.endswith("/") for n in names))


def build_ecu_fmu(out_dir, scenario_toml: str, key_file: bytes | None = None) -> Path:
    """The ECU FMU for the scenario whose TOML text is given (parameter `vehicle`
    picks the vehicle); it imports this package at run time. key_file: the bytes of
    the scenario's SecOC key file, carried in its resources as KEY_RESOURCE (every
    vehicle's ECU signs with its own key and verifies its neighbours')."""
    return _build_fmu(out_dir, _SCRIPTS_DIR / ECU_SCRIPT_NAME, ECU_FMU_NAME, {SCENARIO_RESOURCE: scenario_toml},
                      _key_resource(key_file))


def build_bus_fmu(out_dir, scenario_toml: str, key_file: bytes | None = None) -> Path:
    """The CAN bus FMU for the scenario whose TOML text is given (its vehicles, bitrate
    and queue depth); it imports this package at run time. key_file: as for the ECU
    (the gateway verifies every ActuatorCmd; a campaign's attacker with_keys signs)."""
    return _build_fmu(out_dir, _SCRIPTS_DIR / BUS_SCRIPT_NAME, BUS_FMU_NAME, {SCENARIO_RESOURCE: scenario_toml},
                      _key_resource(key_file))


def _key_resource(key_file: bytes | None) -> dict[str, bytes]:
    return {} if key_file is None else {KEY_RESOURCE: bytes(key_file)}


def carries_keys(fmu_path) -> bool:
    """Whether the FMU carries a key file in its resources (KEY_RESOURCE)."""
    with zipfile.ZipFile(fmu_path) as z:
        return f"resources/{KEY_RESOURCE}" in z.namelist()


def _build_fmu(out_dir, script_path: Path, fmu_name: str, resources: dict[str, str],
               secrets: dict[str, bytes] | None = None) -> Path:
    """Build the pythonfmu script at script_path into out_dir/<fmu_name>, with the given
    files (name -> text) in its resources, and the secrets (name -> bytes) readable by
    their owner only: created with KEY_RESOURCE_MODE, so the zip records that mode, and
    the FMU file itself gets it too (it holds them)."""
    FmuBuilder = _installed_builder()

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
        for name, data in (secrets or {}).items():
            files.append(project / name)
            _write_private(files[-1], data)
        saved_path = list(sys.path)
        # The builder imports the script (and through it the physics) into this
        # interpreter and leaves its folder on sys.path: a stale copy from an earlier
        # build would otherwise be used for the model description.
        _forget_modules(script_stem)
        try:
            built = FmuBuilder.build_FMU(script, dest=out_dir / fmu_name, project_files=files,
                                         canGetAndSetFMUstate=_STATE_OPTIONS[fmu_name],
                                         canSerializeFMUstate=False)
        finally:
            sys.path[:] = saved_path
            _forget_modules(script_stem)
        _wrap_in_status_shim(Path(built), project)
    if secrets:
        os.chmod(built, KEY_RESOURCE_MODE)
    return Path(built)


def _write_private(path: Path, data: bytes) -> None:
    """data to a new file that is never readable by others, not even for a moment."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, KEY_RESOURCE_MODE)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _installed_builder():
    """pythonfmu's FmuBuilder from the installed package. A process that ran a pythonfmu
    FMU in-process has that FMU's resources folder on sys.path, with the copy of
    pythonfmu every FMU bundles (no FMI binaries in it); a child it spawns (a Dask
    worker) inherits that path and would import the copy first, building FMUs without
    a binary. Such folders are left out of sys.path before the import."""
    for _ in range(len(sys.path) + 1):
        import pythonfmu.builder
        home = Path(pythonfmu.builder.__file__).resolve().parent
        if (home / "resources" / "binaries").is_dir():
            return pythonfmu.builder.FmuBuilder
        bundled = str(home.parent)
        sys.path[:] = [p for p in sys.path if str(Path(p or ".").resolve()) != bundled]
        _forget_bundled_pythonfmu()
    raise RuntimeError("pythonfmu is installed without its FMI binaries (pythonfmu/resources/binaries): "
                       "reinstall it (pip install --force-reinstall pythonfmu)")


_MODULE = type(sys)


def _forget_bundled_pythonfmu() -> None:
    """Drop the bundled pythonfmu from sys.modules, and every module built on it (the
    FMU scripts' slave base and their slaves, imported when such an FMU ran here): kept,
    they would subclass the bundled Fmi2Slave, in which the installed builder finds no
    slave class."""
    gone = {name: m for name, m in sys.modules.items() if name == "pythonfmu" or name.startswith("pythonfmu.")}
    old = set()   # ids of the modules going and of what they define

    def defined_in(name, m):
        old.add(id(m))
        old.update(id(v) for v in vars(m).values() if getattr(v, "__module__", None) == name)

    for name, m in gone.items():
        defined_in(name, m)
    changed = True
    while changed:
        changed = False
        for name, m in list(sys.modules.items()):
            if name in gone or m is None or name == "__main__":
                continue
            # a package is not built on its submodule: only what it defines or imports
            # by name counts (a gone submodule is taken off its package below)
            values = [v for v in getattr(m, "__dict__", {}).values() if not isinstance(v, _MODULE)]
            if any(id(v) in old or (isinstance(v, type) and any(id(b) in old for b in v.__mro__))
                   for v in values):
                gone[name] = m
                defined_in(name, m)
                changed = True
    for name, m in gone.items():
        del sys.modules[name]
        parent, _, child = name.rpartition(".")
        if parent in sys.modules and getattr(sys.modules[parent], child, None) is m:
            delattr(sys.modules[parent], child)


def has_status_shim(fmu_path) -> bool:
    """Whether the FMU's Linux binary is the status shim (see the module docstring)."""
    with zipfile.ZipFile(fmu_path) as z:
        return any(n.startswith(_LINUX_BINARIES) and n.endswith(INNER_BINARY_SUFFIX)
                   for n in z.namelist())


def _c_compiler() -> list[str] | None:
    cc = os.environ.get("CC")
    if cc:
        return shlex.split(cc)
    for name in ("cc", "gcc", "clang"):
        path = shutil.which(name)
        if path:
            return [path]
    return None


def _fmi2_headers() -> Path | None:
    """The FMI 2.0 headers that fmpy ships (the standard's own files)."""
    import fmpy
    folder = Path(fmpy.__file__).resolve().parent / "c-code"
    return folder if (folder / "fmi2Functions.h").is_file() else None


def _model_guid(fmu_path: Path) -> str | None:
    """The guid of the FMU's modelDescription.xml, when it is one a C string literal holds
    as it is (pythonfmu's: a UUID in braces), else None."""
    import re
    import xml.etree.ElementTree as ET
    with zipfile.ZipFile(fmu_path) as z:
        guid = ET.fromstring(z.read("modelDescription.xml")).get("guid")
    return guid if guid and re.fullmatch(r"[A-Za-z0-9{}\-]{1,100}", guid) else None


def _wrap_in_status_shim(fmu_path: Path, work: Path) -> None:
    if not sys.platform.startswith("linux"):
        return   # the shim is built for the platform it is compiled on only
    with zipfile.ZipFile(fmu_path) as z:
        names = z.namelist()
    binary = next((n for n in names if n.startswith(_LINUX_BINARIES) and n.endswith(".so")
                   and not n.endswith(INNER_BINARY_SUFFIX)), None)
    cc, headers = _c_compiler(), _fmi2_headers()
    if binary is None or cc is None or headers is None or not _SHIM_SOURCE.is_file():
        missing = ("a Linux binary in the FMU" if binary is None else
                   "a C compiler (cc, gcc, clang or $CC)" if cc is None else
                   "fmpy's FMI 2.0 headers" if headers is None else f"{_SHIM_SOURCE} (package data)")
        warnings.warn(f"{fmu_path.name}: built without the FMI status shim (no {missing}): "
                      "misuse is logged as an error but answered fmi2OK", RuntimeWarning, stacklevel=3)
        return
    shim = work / "fmi2_status_shim.so"
    cmd = [*cc, "-shared", "-fPIC", "-O2", "-fvisibility=hidden", "-I", str(headers),
           "-o", str(shim), str(_SHIM_SOURCE), "-ldl"]
    guid = _model_guid(fmu_path)
    if guid is not None:
        # the shim refuses an instantiation with any other GUID (pythonfmu takes any)
        cmd[1:1] = [f'-DFMU_SETM_GUID="{guid}"']
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        warnings.warn(f"{fmu_path.name}: built without the FMI status shim: the C compiler said: "
                      f"{done.stderr.strip()[:500]}", RuntimeWarning, stacklevel=3)
        return
    inner = binary[:-len(".so")] + INNER_BINARY_SUFFIX
    rewritten = fmu_path.with_name(fmu_path.name + ".tmp")
    try:
        with zipfile.ZipFile(fmu_path) as src, \
                zipfile.ZipFile(rewritten, "w", compression=zipfile.ZIP_DEFLATED) as dst:
            for info in src.infolist():
                data = src.read(info)
                if info.filename == binary:
                    dst.writestr(inner, data)
                    dst.write(shim, arcname=binary)
                else:
                    dst.writestr(info, data)
        os.replace(rewritten, fmu_path)
    finally:
        rewritten.unlink(missing_ok=True)


def _forget_modules(script_stem: str) -> None:
    for name in (script_stem, PLANT_PHYSICS_MODULE, PLANT_SLAVE_MODULE):
        sys.modules.pop(name, None)


if __name__ == "__main__":
    print(build_plant_fmu(sys.argv[1] if len(sys.argv) > 1 else "."))
