"""Build the FMI 2.0 FMUs: the plant from models/fmu (with the physics of models/plant.py,
its slave base models/fmi_slave.py and the state table models/fmi_states.py bundled),
and, for one scenario, the ECU and the CAN bus from fmu_setm/fmi/fmi2/fmus.

Each FMU's binary is the package's own FMI 2.0 shim (shim/fmi2_shim.c), compiled here with
the system's C compiler against the FMI 2.0 headers fmpy ships and the running Python's
headers; its Python side is models/fmi_slave.py's Fmi2Slave. The model description is
written here from the slave's declared variables. The FMU runs in a process that is this
Python (or, started by the shim, in one that has none).
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import os
import shlex
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import uuid
import xml.etree.ElementTree as ET
import zipfile
from datetime import datetime, timezone
from enum import Enum
from pathlib import Path

from fmu_setm import models
from fmu_setm.models.fmi_slave import BUNDLED_STATES_MODULE
from fmu_setm.errors import ExportError

PLANT_FMU_NAME = "FmuSetmVehiclePlant.fmu"
PLANT_SCRIPT_NAME = "fmu_setm_vehicle_plant.py"
# The script imports the physics under this name; it must not collide with a module of
# any other FMU loaded into the same interpreter.
PLANT_PHYSICS_MODULE = "fmu_setm_plant_physics"
# and its slave base (models/fmi_slave.py) under this one
PLANT_SLAVE_MODULE = "fmu_setm_plant_slave"
# and the state table (models/fmi_states.py) under the name the slave base imports it by
PLANT_STATES_MODULE = BUNDLED_STATES_MODULE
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
_SCRIPTS_DIR = Path(__file__).resolve().parent / "fmi2" / "fmus"
_SHIM_SOURCE = Path(__file__).resolve().parent / "shim" / "fmi2_shim.c"
# what the FMI 2.0 and FMI 3.0 shims share, included by both
SHIM_CORE = _SHIM_SOURCE.with_name("fmi_shim_core.h")
_LINUX_BINARIES = "binaries/linux64/"
# what the shim's loader reads at fmi2Instantiate: the slave's module and class, the GUID
MODEL_RESOURCE = "fmu_setm_model.txt"
GENERATION_TOOL = "fmu-setm fmi2 shim"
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
    slave base, the state table, the shim's C source, this builder and the Python it is
    compiled for."""
    h = hashlib.sha256()
    for path in (_MODELS_DIR / "fmu" / PLANT_SCRIPT_NAME, _MODELS_DIR / "plant.py",
                 _MODELS_DIR / "fmi_slave.py", _MODELS_DIR / "fmi_states.py", _SHIM_SOURCE, SHIM_CORE,
                 Path(__file__).resolve()):
        h.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    h.update(sys.version.encode() + b"\0" + sys.executable.encode())
    return h.hexdigest()


def build_plant_fmu(out_dir) -> Path:
    """Write PLANT_FMU_NAME into out_dir (created if missing) and return its path.

    The FMU carries its own copy of the physics, of its slave base and of the state
    table, so it needs neither numpy nor this package at run time.
    """
    physics = (_MODELS_DIR / "plant.py").read_text(encoding="utf-8")
    slave = (_MODELS_DIR / "fmi_slave.py").read_text(encoding="utf-8")
    states = (_MODELS_DIR / "fmi_states.py").read_text(encoding="utf-8")
    return _build_fmu(out_dir, _MODELS_DIR / "fmu" / PLANT_SCRIPT_NAME, PLANT_FMU_NAME,
                      {f"{PLANT_PHYSICS_MODULE}.py": physics, f"{PLANT_SLAVE_MODULE}.py": slave,
                       f"{PLANT_STATES_MODULE}.py": states,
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
    """Build the slave script at script_path into out_dir/<fmu_name>, with the given
    files (name -> text) in its resources, and the secrets (name -> bytes) readable by
    their owner only: created with KEY_RESOURCE_MODE, so the zip records that mode, and
    the FMU file itself gets it too (it holds them)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    dest = out_dir / fmu_name
    with tempfile.TemporaryDirectory(prefix="fmu_setm_build_") as tmp:
        project = Path(tmp) / "resources"
        project.mkdir()
        shutil.copyfile(script_path, project / script_path.name)
        for name, text in resources.items():
            (project / name).write_text(text, encoding="utf-8")
        for name, data in (secrets or {}).items():
            _write_private(project / name, data)
        slave = _describing_instance(project / script_path.name)
        model_identifier = slave.modelName
        guid = "{" + str(uuid.uuid4()) + "}"
        (project / MODEL_RESOURCE).write_text(
            f"module={script_path.stem}\nclass={type(slave).__name__}\nguid={guid}\n", encoding="utf-8")
        xml = fmi2_model_description(slave, guid=guid, model_identifier=model_identifier,
                                     can_get_and_set_state=_STATE_OPTIONS[fmu_name])
        binary = Path(tmp) / f"{model_identifier}.so"
        compile_shim(_SHIM_SOURCE, "fmi2Functions.h", binary)
        files = {f"resources/{f.relative_to(project).as_posix()}": f for f in sorted(project.rglob("*"))
                 if f.is_file() and f.parent.name != "__pycache__"}
        package_fmu(dest, xml, binary, model_identifier, files)
    if secrets:
        os.chmod(dest, KEY_RESOURCE_MODE)
    return dest


def package_fmu(dest: Path, model_description: bytes, library: Path, model_identifier: str,
                files: dict, binaries: str = _LINUX_BINARIES) -> Path:
    """The FMU zip of either FMI version at dest: its model description, the compiled shim
    as <binaries><model_identifier>.so (binaries: the version's platform folder, FMI 2.0's
    binaries/linux64/, FMI 3.0's binaries/x86_64-linux/), and files (path inside the zip ->
    bytes, or a Path whose file is copied with its mode). Written beside dest and renamed
    over it, so a reader sees no FMU or a whole one."""
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    partial = dest.with_name(dest.name + ".part")
    try:
        with zipfile.ZipFile(partial, "w", compression=zipfile.ZIP_DEFLATED) as z:
            z.writestr("modelDescription.xml", model_description)
            z.write(library, f"{binaries}{model_identifier}.so")
            for name, data in files.items():
                if isinstance(data, Path):
                    z.write(data, name)
                else:
                    z.writestr(name, bytes(data))
        os.replace(partial, dest)
    finally:
        partial.unlink(missing_ok=True)
    return dest


def _write_private(path: Path, data: bytes) -> None:
    """data to a new file that is never readable by others, not even for a moment."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, KEY_RESOURCE_MODE)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


class BuildError(ExportError):
    """An FMU cannot be built here (no C compiler, no FMI headers, the compiler failed, a
    script without a slave class). One message, exit status 1 (errors.ExportError)."""

    def __init__(self, rule: str, key: str = "FMU build"):
        super().__init__(key, rule)


def require_plant_fmu(fmu_dir) -> None:
    """BuildError, before anything is written, when the plant FMU in fmu_dir would have to
    be built and this machine cannot build it (no C compiler)."""
    if not _complete(Path(fmu_dir) / PLANT_FMU_NAME, plant_source_digest()):
        _c_compiler()


def _describing_instance(script: Path):
    """An instance of the slave class the script defines, made as the shim's loader
    makes one (resources: the script's folder, on sys.path while it is imported), for
    its model description. The script's modules are forgotten afterwards: a copy from
    an earlier build must not stand in for this one's."""
    name = f"_fmu_setm_build_{uuid.uuid4().hex}"
    folder = str(script.parent)
    _forget_modules(script.stem)
    sys.path.insert(0, folder)
    try:
        spec = importlib.util.spec_from_file_location(name, script)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
        classes = [v for v in vars(module).values()
                   if isinstance(v, type) and v.__module__ == name and hasattr(v, "_fmi2_do_step")]
        if len(classes) != 1:
            raise BuildError(f"{script.name} must define exactly one FMI 2.0 slave class (an Fmi2Slave), "
                             f"found {len(classes)}")
        return classes[0](instance_name="model description", resources=folder, visible=False, logging_on=False)
    finally:
        sys.modules.pop(name, None)
        if folder in sys.path:
            sys.path.remove(folder)
        _forget_modules(script.stem)


def _xml_value(value) -> str:
    if isinstance(value, Enum):
        return value.name
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def _start_text(var, value) -> str:
    if var.TYPE == "Real":
        # 16 significant digits: the start value read back is the double it was
        return f"{float(value):.16g}"
    if var.TYPE == "Boolean":
        return "true" if value else "false"
    return str(int(value)) if var.TYPE == "Integer" else str(value)


def fmi2_model_description(slave, *, guid: str, model_identifier: str, can_get_and_set_state: bool) -> bytes:
    """modelDescription.xml of an FMI 2.0 co-simulation FMU for the slave instance: its
    variables in value-reference order, each start value as the instance holds it."""
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": "2.0", "modelName": slave.modelName, "guid": guid,
        "generationTool": GENERATION_TOOL,
        "generationDateAndTime": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "variableNamingConvention": "structured"})
    for attr in ("description", "author", "license", "version", "copyright"):
        value = getattr(slave, attr, None)
        if value is not None:
            root.set(attr, str(value))
    ET.SubElement(root, "CoSimulation", {
        "modelIdentifier": model_identifier, "needsExecutionTool": "true",
        "canHandleVariableCommunicationStepSize": "true", "canInterpolateInputs": "false",
        "canBeInstantiatedOnlyOncePerProcess": "false", "canNotUseMemoryManagementFunctions": "true",
        "canGetAndSetFMUstate": _xml_value(bool(can_get_and_set_state)), "canSerializeFMUstate": "false"})
    categories = ET.SubElement(root, "LogCategories")
    for name, text in slave.log_categories.items():
        ET.SubElement(categories, "Category", {"name": name, "description": text})
    experiment = slave.default_experiment
    if experiment is not None:
        attrs = {key: str(value) for key, value in (
            ("startTime", experiment.start_time), ("stopTime", experiment.stop_time),
            ("stepSize", experiment.step_size), ("tolerance", experiment.tolerance)) if value is not None}
        ET.SubElement(root, "DefaultExperiment", attrs)
    variables = ET.SubElement(root, "ModelVariables")
    ordered = [slave.vars[vr] for vr in sorted(slave.vars)]
    for var in ordered:
        attrs = {"name": var.name, "valueReference": str(var.value_reference)}
        for key in ("description", "causality", "variability", "initial"):
            value = getattr(var, key)
            if value is not None:
                attrs[key] = _xml_value(value)
        element = ET.SubElement(variables, "ScalarVariable", attrs)
        typed = {}
        if var.requires_start():
            typed["start"] = _start_text(var, getattr(slave, var.name))
        ET.SubElement(element, var.TYPE, typed)
    structure = ET.SubElement(root, "ModelStructure")
    outputs = [i for i, var in enumerate(ordered, start=1) if var.causality is not None
               and var.causality.name == "output"]
    if outputs:
        node = ET.SubElement(structure, "Outputs")
        for index in outputs:
            ET.SubElement(node, "Unknown", {"index": str(index)})
    ET.indent(root, space="\t")
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def _c_compiler() -> list[str]:
    cc = os.environ.get("CC")
    if cc:
        return shlex.split(cc)
    for name in ("cc", "gcc", "clang"):
        path = shutil.which(name)
        if path:
            return [path]
    raise BuildError("a C compiler (cc, gcc, clang or $CC) is needed to build the FMUs' binary and none was "
                     "found: install one (Debian: apt-get install gcc)")


def fmi_headers_dir(header: str) -> Path:
    """The folder of the FMI headers fmpy ships (the standards' own files) holding header."""
    import fmpy
    folder = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (folder / header).is_file():
        raise BuildError(f"the FMI header {header} is not in {folder} (fmpy's c-code folder): reinstall fmpy")
    return folder


def _python_link_flags() -> list[str]:
    # A shared libpython is linked (with its rpath), so the binary loads in a process
    # without Python too. A static Python exports the C API from its own executable:
    # the symbols are left undefined and resolve at dlopen time from the host process.
    if not sysconfig.get_config_var("Py_ENABLE_SHARED"):
        return []
    libdir = sysconfig.get_config_var("LIBDIR")
    version = sysconfig.get_config_var("LDVERSION") or sysconfig.get_python_version()
    return [f"-L{libdir}", f"-lpython{version}", f"-Wl,-rpath,{libdir}"]


def _compile_command(source: Path, header: str, out_path: Path) -> list[str]:
    return [*_c_compiler(), "-shared", "-fPIC", "-O2", "-Wall", "-fvisibility=hidden",
            f"-I{sysconfig.get_paths()['include']}", f"-I{fmi_headers_dir(header)}", f"-I{source.parent}",
            str(source), "-o", str(out_path), *_python_link_flags(), "-ldl"]


def compile_shim(source: Path, header: str, out_path: Path) -> None:
    """Compile the shim at source (an FMI binding, C) into the shared library out_path.
    One compilation per source, compiler and Python in a process: later builds copy it."""
    cmd = _compile_command(Path(source), header, Path(out_path))
    out = str(out_path)
    key = hashlib.sha256("\0".join("-" if c == out else c for c in cmd).encode() + Path(source).read_bytes()
                         + SHIM_CORE.read_bytes()).hexdigest()
    library = _compiled.get(key)
    if library is None:
        # compiled in a folder of its own, kept in memory and the folder removed at once: a
        # process that ends without its exit handlers (a sweep's worker, a forked child)
        # leaves nothing behind
        with tempfile.TemporaryDirectory(prefix="fmu_setm_shim_") as folder:
            built = Path(folder) / Path(source).with_suffix(".so").name
            cmd[cmd.index(out)] = str(built)
            done = subprocess.run(cmd, capture_output=True, text=True)
            if done.returncode != 0:
                raise BuildError(f"the C compiler failed on {Path(source).name}: {done.stderr.strip()[:2000]}")
            library = _compiled[key] = built.read_bytes()
    Path(out_path).write_bytes(library)
    os.chmod(out_path, 0o755)


# compiled shims of this process: their compile command's digest -> the library's bytes
_compiled: dict[str, bytes] = {}


def has_own_binding(fmu_path) -> bool:
    """Whether the FMU is one of this package's FMI 2.0 builds: its Linux binary is the
    package's shim, whose loader file is in its resources."""
    with zipfile.ZipFile(fmu_path) as z:
        names = z.namelist()
    return f"resources/{MODEL_RESOURCE}" in names and any(
        n.startswith(_LINUX_BINARIES) and n.endswith(".so") for n in names)


def _forget_modules(script_stem: str) -> None:
    for name in (script_stem, PLANT_PHYSICS_MODULE, PLANT_SLAVE_MODULE, PLANT_STATES_MODULE):
        sys.modules.pop(name, None)


if __name__ == "__main__":
    print(build_plant_fmu(sys.argv[1] if len(sys.argv) > 1 else "."))
