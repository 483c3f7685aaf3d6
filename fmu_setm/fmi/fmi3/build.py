"""Build an FMI 3.0 Co-Simulation FMU from a Python slave module (a `Model` class
deriving from fmu_setm.fmi.fmi3.slave.Fmi3Slave).

The binary is this package's own C shim (shim/fmi3_shim.c), compiled by the builder both FMI
versions share (fmu_setm.fmi.build.compile_shim) against the FMI 3.0 headers fmpy ships and
the running Python's headers. The FMU therefore only
runs in a process that is this Python (same version, fmu_setm importable): the shim
borrows that interpreter, see shim/fmi3_shim.c.
"""

from __future__ import annotations

import importlib.util
import re
import sys
import tempfile
import uuid
import xml.etree.ElementTree as ET
from pathlib import Path

from ..build import BuildError, package_fmu
from ..build import compile_shim as _compile_shim
from .slave import Fmi3Slave, Variable, default_start

SHIM_SOURCE = Path(__file__).resolve().parent.parent / "shim" / "fmi3_shim.c"
PLATFORM = "x86_64-linux"
TOKEN_RESOURCE = "instantiation_token.txt"
MODEL_RESOURCE = "model.py"
LOG_CATEGORIES = ("logStatusError", "logStatusWarning", "logEvents")


# fmpy 0.3.x wants output Clocks among the InitialUnknowns; FMI 3.0 leaves them out
_INITIAL_UNKNOWNS = re.compile(r"ModelStructure/InitialUnknowns does not contain the expected set of "
                               r"variables\. Expected \{(.*)\} but was \{(.*)\}\.$")


def known_fmpy_false_positive(problem: str, output_clocks=frozenset({"CAN.Tx_Clock"})) -> bool:
    """The fmpy 0.3.x validation message about output clocks missing among the
    InitialUnknowns, when the only variables it misses are output_clocks."""
    m = _INITIAL_UNKNOWNS.match(problem)
    if not m:
        return False
    expected, was = ({s.strip() for s in g.split(",") if s.strip()} for g in m.groups())
    return bool(expected - was) and expected - was <= set(output_clocks) and was <= expected


def compile_shim(out_path: Path) -> None:
    """The FMI 3.0 shim compiled into out_path, by the builder both versions share."""
    _compile_shim(SHIM_SOURCE, "fmi3Functions.h", out_path)


def load_model_class(slave_module_path: Path) -> type[Fmi3Slave]:
    name = f"_fmu_setm_fmi3_build_{uuid.uuid4().hex}"
    spec = importlib.util.spec_from_file_location(name, slave_module_path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    finally:
        del sys.modules[name]
    cls = getattr(module, "Model", None)
    if not (isinstance(cls, type) and issubclass(cls, Fmi3Slave)):
        raise BuildError(f"{slave_module_path} defines no class Model(Fmi3Slave)")
    return cls


def _start_text(type_name: str, value) -> str:
    if type_name == "Boolean":
        return "true" if value else "false"
    if type_name in ("Float32", "Float64"):
        return repr(float(value))
    if type_name == "Binary":
        return bytes(value).hex()
    return str(int(value)) if type_name != "String" else str(value)


def _initial(v: Variable) -> str | None:
    if v.type == "Clock" or v.causality in ("independent", "input"):
        return v.initial
    if v.initial:
        return v.initial
    # The standard's defaults; written out so importers need not derive them.
    if v.causality == "output":
        return "exact" if v.variability == "constant" else "calculated"
    if v.causality == "parameter":
        return "exact"
    return None


def model_description(cls: type[Fmi3Slave], *, model_name: str, model_identifier: str,
                      instantiation_token: str) -> ET.Element:
    variables = sorted(cls.VARIABLES, key=lambda v: v.value_reference)
    by_vr = {v.value_reference: v for v in variables}
    if len(by_vr) != len(variables):
        raise BuildError("two variables share a value reference")
    for v in variables:
        for clock in v.clocks:
            if by_vr.get(clock) is None or by_vr[clock].type != "Clock":
                raise BuildError(f"{v.name}: clocks={clock} is not a Clock variable")

    root = ET.Element("fmiModelDescription", {
        "fmiVersion": "3.0", "modelName": model_name, "instantiationToken": instantiation_token,
        "generationTool": "fmu-setm fmi3 shim", "variableNamingConvention": "structured",
    })
    if cls.DESCRIPTION:
        root.set("description", cls.DESCRIPTION)
    ET.SubElement(root, "CoSimulation", {
        "modelIdentifier": model_identifier, "canHandleVariableCommunicationStepSize": "true",
        "hasEventMode": "true", "canGetAndSetFMUState": "false", "canSerializeFMUState": "false",
        "providesIntermediateUpdate": "false", "canReturnEarlyAfterIntermediateUpdate": "false",
        "mightReturnEarlyFromDoStep": "true" if cls.MIGHT_RETURN_EARLY else "false",
    })
    categories = ET.SubElement(root, "LogCategories")
    for name in LOG_CATEGORIES:
        ET.SubElement(categories, "Category", {"name": name})

    model_variables = ET.SubElement(root, "ModelVariables")
    for v in variables:
        attrs = {"name": v.name, "valueReference": str(v.value_reference),
                 "causality": v.causality, "variability": v.variability}
        if v.description:
            attrs["description"] = v.description
        initial = _initial(v)
        if initial:
            attrs["initial"] = initial
        if v.clocks:
            attrs["clocks"] = " ".join(str(c) for c in v.clocks)
        if v.type == "Clock":
            attrs["intervalVariability"] = v.interval_variability
        if v.type == "Binary":
            attrs["mimeType"] = v.mime_type
            if v.max_size is not None:
                attrs["maxSize"] = str(v.max_size)
        has_start = v.type != "Clock" and v.causality != "independent" and initial != "calculated"
        start = _start_text(v.type, v.start if v.start is not None else default_start(v.type))
        if has_start and v.type not in ("Binary", "String"):
            attrs["start"] = start
        element = ET.SubElement(model_variables, v.type, attrs)
        if has_start and v.type in ("Binary", "String"):
            # FMI 3.0 gives Binary and String start values as <Start value=.../> children.
            ET.SubElement(element, "Start", {"value": start})

    structure = ET.SubElement(root, "ModelStructure")
    for v in variables:
        if v.causality == "output":
            ET.SubElement(structure, "Output", {"valueReference": str(v.value_reference)})
    for v in variables:
        # Clocked outputs are not initial unknowns (FMI 3.0, section 2.4.8).
        if (v.causality == "output" and _initial(v) in ("approx", "calculated") and not v.clocks) \
                or v.causality == "calculatedParameter":
            ET.SubElement(structure, "InitialUnknown", {"valueReference": str(v.value_reference)})
    ET.indent(root)
    return root


def build_fmu3(slave_module_path, out_path, *, model_name: str,
               instantiation_token: str, extra_files: dict[str, bytes] | None = None) -> Path:
    """Writes out_path (an .fmu) whose model is the `Model` of slave_module_path.
    extra_files: more files for the zip, path inside it -> bytes (e.g. resources/...,
    terminalsAndIcons/..., extra/...); none may replace a file the builder writes."""
    extra_files = dict(extra_files or {})
    slave_module_path = Path(slave_module_path)
    out_path = Path(out_path)
    model_identifier = model_name if model_name.isidentifier() else \
        "".join(c if c.isalnum() else "_" for c in model_name)
    cls = load_model_class(slave_module_path)
    root = model_description(cls, model_name=model_name, model_identifier=model_identifier,
                             instantiation_token=instantiation_token)
    reserved = {"modelDescription.xml", f"resources/{MODEL_RESOURCE}", f"resources/{TOKEN_RESOURCE}"}
    for name in extra_files:
        if name in reserved or name.startswith("binaries/") or name.startswith("/") or ".." in name.split("/"):
            raise BuildError(f"extra_files: {name!r} is not a path the builder leaves free")
    with tempfile.TemporaryDirectory() as tmp:
        library = Path(tmp) / f"{model_identifier}.so"
        compile_shim(library)
        xml = ET.tostring(root, encoding="utf-8", xml_declaration=True)
        files = {f"resources/{MODEL_RESOURCE}": slave_module_path,
                 f"resources/{TOKEN_RESOURCE}": instantiation_token.encode("utf-8")}
        files.update(sorted(extra_files.items()))
        return package_fmu(out_path, xml, library, model_identifier, files, binaries=f"binaries/{PLATFORM}/")


def build_shaped_fmu3(out_path, slave_module: str, model_kwargs: dict, *, model_name: str, token_key: str,
                      extra_files: dict[str, bytes] | None = None, doc: str = "") -> Path:
    """build_fmu3 for a slave module whose variables depend on arguments: the FMU's
    model.py is a stub, `Model = model_class(**model_kwargs)` of slave_module (an
    importable module of this package), so the zip carries no copy of its code. The
    instantiation token is a name-based UUID of token_key (the same FMU, the same token)."""
    token = "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, token_key)) + "}"
    arguments = ", ".join(f"{name}={value!r}" for name, value in model_kwargs.items())
    with tempfile.TemporaryDirectory(prefix="fmu_setm_fmi3_") as tmp:
        stub = Path(tmp) / "model.py"
        stub.write_text(f'"""{doc or model_name}: {slave_module}."""\n'
                        f"from {slave_module} import model_class\n\n"
                        f"Model = model_class({arguments})\n", encoding="utf-8")
        return build_fmu3(stub, out_path, model_name=model_name, instantiation_token=token,
                          extra_files=extra_files)

