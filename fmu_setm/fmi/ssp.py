"""System structures: the exported platoon as an SSP 1.0 system structure description
(SystemStructure.ssd inside a .ssp zip) and as an OSP OspSystemStructure.xml, and back.

Both carry the same components (FMU, parameter values), connections and experiment. Two
conventions of the readers decide details here: libcosim matches the namespace prefixes
ssd:/ssc:/ssv:/osp: literally and needs a connector type on every connector and the step
size in the OSP annotation of the default experiment; fmpy's simulate_ssp ignores the
ssd's parameter bindings (they go in as its parameter_set argument, see
fmpy_parameter_set) and cannot set String parameters.

Reading goes through fmpy's SSD reader (fmpy.ssp.ssd.read_ssd) for what it reads, with
the rest of the document read here (see read_ssp). Writing is ours: fmpy has no SSD or
OSP writer, and the two files must carry the libcosim conventions above.
"""

from __future__ import annotations

import io
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from xml.etree import ElementTree as ET

from fmu_setm.errors import InputError

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
}
OSP_NS = "http://opensimulationplatform.com/MSMI/OSPSystemStructure"
SSD_NAME = "SystemStructure.ssd"
KINDS = ("Real", "Integer", "Boolean", "String")


@dataclass
class Component:
    name: str
    fmu: str                                     # FMU file name; in the .ssp under resources/
    parameters: list[tuple[str, str, object]] = field(default_factory=list)   # (name, kind, value)
    connectors: list[tuple[str, str, str]] = field(default_factory=list)      # (name, "input"|"output", kind)


@dataclass(frozen=True)
class Connection:
    start_element: str
    start_connector: str
    end_element: str
    end_connector: str


@dataclass
class SystemStructure:
    name: str
    components: list[Component]
    connections: list[Connection]
    start_s: float
    stop_s: float
    step_s: float

    def component(self, name: str) -> Component:
        for c in self.components:
            if c.name == name:
                return c
        raise KeyError(name)


def _literal(kind: str, value) -> str:
    if kind == "Real":
        return repr(float(value))
    if kind == "Integer":
        return str(int(value))
    if kind == "Boolean":
        return "true" if value else "false"
    return str(value)


def ssd_xml(system: SystemStructure) -> str:
    for prefix, uri in NS.items():
        ET.register_namespace(prefix, uri)
    q = lambda prefix, tag: f"{{{NS[prefix]}}}{tag}"  # noqa: E731
    root = ET.Element(q("ssd", "SystemStructureDescription"), {"name": system.name, "version": "1.0"})
    sys_el = ET.SubElement(root, q("ssd", "System"), {"name": system.name})
    elements = ET.SubElement(sys_el, q("ssd", "Elements"))
    for c in system.components:
        comp = ET.SubElement(elements, q("ssd", "Component"), {
            "name": c.name, "type": "application/x-fmu-sharedlibrary", "source": f"resources/{c.fmu}"})
        conns = ET.SubElement(comp, q("ssd", "Connectors"))
        for name, causality, kind in c.connectors:
            el = ET.SubElement(conns, q("ssd", "Connector"), {"name": name, "kind": causality})
            ET.SubElement(el, q("ssc", kind))
        if c.parameters:
            binding = ET.SubElement(ET.SubElement(comp, q("ssd", "ParameterBindings")), q("ssd", "ParameterBinding"))
            pset = ET.SubElement(ET.SubElement(binding, q("ssd", "ParameterValues")), q("ssv", "ParameterSet"),
                                 {"version": "1.0", "name": "initialValues"})
            params = ET.SubElement(pset, q("ssv", "Parameters"))
            for name, kind, value in c.parameters:
                p = ET.SubElement(params, q("ssv", "Parameter"), {"name": name})
                ET.SubElement(p, q("ssv", kind), {"value": _literal(kind, value)})
    conns = ET.SubElement(sys_el, q("ssd", "Connections"))
    for k in system.connections:
        ET.SubElement(conns, q("ssd", "Connection"), {
            "startElement": k.start_element, "startConnector": k.start_connector,
            "endElement": k.end_element, "endConnector": k.end_connector})
    exp = ET.SubElement(root, q("ssd", "DefaultExperiment"),
                        {"startTime": repr(system.start_s), "stopTime": repr(system.stop_s)})
    ann = ET.SubElement(ET.SubElement(exp, q("ssd", "Annotations")), q("ssc", "Annotation"),
                        {"type": "com.opensimulationplatform"})
    ET.SubElement(ET.SubElement(ann, q("osp", "Algorithm")), q("osp", "FixedStepAlgorithm"),
                  {"baseStepSize": repr(system.step_s)})
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def osp_xml(system: SystemStructure) -> str:
    """OspSystemStructure.xml with the FMUs next to it."""
    ET.register_namespace("", OSP_NS)
    q = lambda tag: f"{{{OSP_NS}}}{tag}"  # noqa: E731
    root = ET.Element(q("OspSystemStructure"), {"version": "0.1"})
    ET.SubElement(root, q("StartTime")).text = repr(system.start_s)
    ET.SubElement(root, q("BaseStepSize")).text = repr(system.step_s)
    ET.SubElement(root, q("Algorithm")).text = "fixedStep"
    sims = ET.SubElement(root, q("Simulators"))
    for c in system.components:
        sim = ET.SubElement(sims, q("Simulator"), {"name": c.name, "source": c.fmu})
        if c.parameters:
            init = ET.SubElement(sim, q("InitialValues"))
            for name, kind, value in c.parameters:
                iv = ET.SubElement(init, q("InitialValue"), {"variable": name})
                ET.SubElement(iv, q(kind), {"value": _literal(kind, value)})
    conns = ET.SubElement(root, q("Connections"))
    for k in system.connections:
        vc = ET.SubElement(conns, q("VariableConnection"))
        ET.SubElement(vc, q("Variable"), {"simulator": k.start_element, "name": k.start_connector})
        ET.SubElement(vc, q("Variable"), {"simulator": k.end_element, "name": k.end_connector})
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def write_ssp(system: SystemStructure, path: Path, fmu_dir: Path) -> Path:
    """The .ssp archive: SystemStructure.ssd and the FMUs (taken from fmu_dir) under
    resources/. Written to a temporary name first: a failed export leaves no archive
    that looks complete."""
    path = Path(path)
    tmp = path.with_name(path.name + ".partial")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr(SSD_NAME, ssd_xml(system))
        for fmu in sorted({c.fmu for c in system.components}):
            z.write(Path(fmu_dir) / fmu, f"resources/{fmu}")
    tmp.replace(path)
    return path


def read_ssp(path) -> SystemStructure:
    """The system structure of a .ssp archive (or of an unzipped SystemStructure.ssd)
    written in the shape above: one system, FMU components, inline parameter values.

    fmpy's read_ssd reads it (checked against the SSP 1.0 schema): the components, their
    connectors, the parameter bindings and the connections. What fmpy's reader leaves
    out is read here from the same document: the type of each connector (ssc:Real,
    ssc:Integer, ...; fmpy keeps name and kind only), the DefaultExperiment (start and
    stop time) and the step size in its OSP annotation.
    """
    from fmpy.ssp.ssd import Component as FmpyComponent, read_ssd

    path = Path(path)
    try:
        if path.suffix == ".ssp":
            with zipfile.ZipFile(path) as z:
                text = z.read(SSD_NAME).decode("utf-8")
            archive = path
        else:
            text = path.read_text(encoding="utf-8")
            # fmpy reads an SSD only out of an archive: hand it one in memory
            archive = io.BytesIO()
            with zipfile.ZipFile(archive, "w") as z:
                z.writestr(SSD_NAME, text)
        root = ET.fromstring(text)
    except (OSError, KeyError, zipfile.BadZipFile, ET.ParseError) as exc:
        raise InputError(str(path), f"not a readable SSP ({exc}); give the .ssp that "
                                   "`fmu-setm export` wrote") from None
    if root.find("ssd:System", NS) is None:
        raise InputError(str(path), "the SSD has no ssd:System")
    try:
        ssd = read_ssd(archive)
    except Exception as exc:  # fmpy raises a bare Exception for a schema violation, lxml its own
        raise InputError(str(path), f"not a valid SSP 1.0 system structure ({exc})") from None
    types = {(comp.get("name"), conn.get("name")):
             next((k for k in KINDS if conn.find(f"ssc:{k}", NS) is not None), "Real")
             for comp in root.findall("ssd:System/ssd:Elements/ssd:Component", NS)
             for conn in comp.findall("ssd:Connectors/ssd:Connector", NS)}
    components = []
    for el in ssd.system.elements:
        if not isinstance(el, FmpyComponent):
            continue
        c = Component(el.name, (el.source or "").split("/")[-1])
        c.connectors = [(k.name, k.kind, types.get((el.name, k.name), "Real")) for k in el.connectors]
        c.parameters = [(p.name, p.type, _parse(p.type, p.value))
                        for binding in el.parameterBindings for pset in binding.parameterValues
                        for p in pset.parameters if p.type in KINDS]
        components.append(c)
    connections = [Connection(k.startElement, k.startConnector, k.endElement, k.endConnector)
                   for k in ssd.system.connections]
    exp = root.find("ssd:DefaultExperiment", NS)
    algo = root.find(".//osp:FixedStepAlgorithm", NS)
    start = float(exp.get("startTime", 0.0)) if exp is not None else 0.0
    stop = float(exp.get("stopTime", 1.0)) if exp is not None else 1.0
    step = float(algo.get("baseStepSize")) if algo is not None else (stop - start) / 100
    return SystemStructure(ssd.system.name or "", components, connections, start, stop, step)


def _parse(kind: str, text: str):
    if kind == "Real":
        return float(text)
    if kind == "Integer":
        return int(text)
    if kind == "Boolean":
        return text in ("true", "1")
    return text


def fmpy_parameter_set(path):
    """The ssd's parameter values as the parameter_set fmpy.ssp.simulate_ssp takes
    (fmpy reads the bindings but does not apply them). String parameters are left out:
    fmpy cannot set them; those components keep their defaults."""
    from fmpy.ssp.ssd import Parameter, ParameterSet

    system = read_ssp(path)
    pset = ParameterSet(name="initialValues")
    for c in system.components:
        for name, kind, value in c.parameters:
            if kind != "String":
                pset.parameters.append(Parameter(name=f"{c.name}.{name}", type=kind, value=_literal(kind, value)))
    return pset
