"""The XML files of FMI-LS-BUS that every FMI 3.0 FMU of the package carries, against their
schemas, with a validator that enforces `fixed` (xmlschema; lxml ignores `fixed` on
attributes, so a manifest with a description of its own passed it).

- extra/org.fmi-standard.fmi-ls-bus/fmi-ls-manifest.xml: FMI-LS-BUS 1.0.0's manifest schema
  (its `fmi3LayeredStandardBusManifest.xsd`) fixes `fmi-ls-name` to
  "org.fmi-standard.fmi-ls-bus" and `fmi-ls-description` to one sentence, requires
  `fmi-ls-version` and allows the Boolean `isBusSimulationFMU`. The standard's schema file is
  not shipped here; BUS_MANIFEST_XSD states those four rules, importing the FMI 3.0
  attribute declarations from the schema fmpy installs.
- terminalsAndIcons/terminalsAndIcons.xml: FMI 3.0's own fmi3TerminalsAndIcons.xsd, as fmpy
  installs it, and the layered standard's rules for its terminals (kinds, matching rules,
  the nested Configuration terminal).
"""

import shutil
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None,
                                reason="gcc is needed to compile the FMI 3.0 shim")

fmpy = pytest.importorskip("fmpy")
xmlschema = pytest.importorskip("xmlschema")

from fmu_setm.fmi.lsbus import bus as lsbus_bus, terminal  # noqa: E402
from fmu_setm.scenario import builtin_path  # noqa: E402

FMPY_SCHEMA = Path(fmpy.__file__).parent / "schema" / "fmi3"
LS_DESCRIPTION = ("Layered Standard for the simulation of bus communication on a Physical Signal "
                  "Abstraction or Network Abstraction based level.")
BUS_MANIFEST_XSD = f"""<?xml version="1.0" encoding="UTF-8"?>
<xs:schema xmlns:xs="http://www.w3.org/2001/XMLSchema" xmlns:fmi-ls="http://fmi-standard.org/fmi-ls-manifest"
           elementFormDefault="qualified" attributeFormDefault="qualified">
  <xs:import namespace="http://fmi-standard.org/fmi-ls-manifest"
             schemaLocation="{(FMPY_SCHEMA / 'fmi3LayeredStandardManifest.xsd').as_uri()}"/>
  <xs:element name="fmiLayeredStandardManifest">
    <xs:complexType>
      <xs:attribute ref="fmi-ls:fmi-ls-name" use="required" fixed="org.fmi-standard.fmi-ls-bus"/>
      <xs:attribute ref="fmi-ls:fmi-ls-version" use="required"/>
      <xs:attribute ref="fmi-ls:fmi-ls-description" use="required" fixed="{LS_DESCRIPTION}"/>
      <xs:attribute name="isBusSimulationFMU" type="xs:boolean" form="unqualified" default="false"/>
    </xs:complexType>
  </xs:element>
</xs:schema>
"""
NETWORK_KIND = "org.fmi-ls-bus.network-terminal"
CONFIGURATION_KIND = "org.fmi-ls-bus.network-terminal.configuration"


@pytest.fixture(scope="module")
def schemas(tmp_path_factory):
    xsd = tmp_path_factory.mktemp("xsd") / "busManifest.xsd"
    xsd.write_text(BUS_MANIFEST_XSD, encoding="utf-8")
    return (xmlschema.XMLSchema(str(xsd)),
            xmlschema.XMLSchema(str(FMPY_SCHEMA / "fmi3TerminalsAndIcons.xsd")))


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    """Every kind of FMI 3.0 FMU the package builds: the ECU (classic CAN and, with SecOC,
    CAN FD), the bus simulation, and the gateway where the package has one."""
    tmp = tmp_path_factory.mktemp("lsbus_fmus")
    paper = builtin_path("paper").read_text()
    secoc = builtin_path("fault-forge-cmd-secoc").read_text()
    built = {"ECU": terminal.build_ecu_fmu3(tmp / "a", paper),
             "ECU (SecOC)": terminal.build_ecu_fmu3(tmp / "b", secoc),
             "bus": lsbus_bus.build_bus_fmu3(tmp / "c", 3)}
    try:
        from fmu_setm.fmi.lsbus import gateway
    except ImportError:
        gateway = None
    if gateway is not None and hasattr(gateway, "build_gateway_fmu3"):
        built["gateway"] = gateway.build_gateway_fmu3(tmp / "d", paper)
    return built


def _read(path, member):
    with zipfile.ZipFile(path) as z:
        return z.read(member)


def test_manifest_schema_enforces_fixed_values(schemas, tmp_path):
    """The schema as written here rejects what lxml let through: a description of one's own,
    another layered standard's name, a missing version."""
    manifest, _ = schemas
    good = terminal.ls_manifest_xml()
    manifest.validate(good.decode())
    for old, new in ((LS_DESCRIPTION, "CAN network terminal of FMI-LS-BUS 1.0 (no bus simulation)"),
                     ("org.fmi-standard.fmi-ls-bus", "org.fmi-standard.fmi-ls-xcp")):
        assert old in good.decode()
        assert not manifest.is_valid(good.decode().replace(old, new)), new
    text = good.decode()
    without_version = ET.fromstring(text)
    del without_version.attrib[f"{{{terminal.LS_NS}}}fmi-ls-version"]
    assert not manifest.is_valid(ET.tostring(without_version, encoding="unicode"))


def test_every_fmu_manifest_validates(schemas, fmus):
    manifest, _ = schemas
    for name, path in fmus.items():
        text = _read(path, terminal.MANIFEST_PATH).decode("utf-8")
        errors = [str(e.reason) for e in manifest.iter_errors(text)]
        assert errors == [], f"{name}: {errors}"
        root = ET.fromstring(text)
        assert root.get(f"{{{terminal.LS_NS}}}fmi-ls-version") == "1.0.0", name
        assert root.get("isBusSimulationFMU") == ("true" if name == "bus" else "false"), name


def test_every_fmu_terminals_validate_and_follow_the_layered_standard(schemas, fmus):
    """FMI 3.0's schema, and the layered standard's rules: a network terminal per bus with the
    four members of kind signal, a nested Configuration terminal (its name, kind and rule as
    4____network_abstraction.adoc fixes them), no variable in two terminals, every member a
    variable of the model description."""
    _, terminals_xsd = schemas
    for name, path in fmus.items():
        text = _read(path, terminal.TERMINALS_PATH).decode("utf-8")
        errors = [str(e.reason) for e in terminals_xsd.iter_errors(text)]
        assert errors == [], f"{name}: {errors}"
        variables = {v.get("name") for v in ET.fromstring(_read(path, "modelDescription.xml")).iter()
                     if v.get("valueReference") is not None}
        seen = []
        networks = [t for t in ET.fromstring(text).iter("Terminal") if t.get("terminalKind") == NETWORK_KIND]
        assert networks, name
        for t in networks:
            assert t.get("matchingRule") == "org.fmi-ls-bus.transceiver", name
            members = {m.get("memberName"): m for m in t.findall("TerminalMemberVariable")}
            assert set(members) == {"Tx_Data", "Tx_Clock", "Rx_Data", "Rx_Clock"}, name
            assert {m.get("variableKind") for m in members.values()} == {"signal"}, name
            configs = t.findall("Terminal")
            assert [c.get("name") for c in configs] in ([], ["Configuration"]), name
            for c in configs:
                assert (c.get("terminalKind"), c.get("matchingRule")) == (CONFIGURATION_KIND, "bus"), name
                assert "BusNotifications" in {m.get("memberName") for m in c.findall("TerminalMemberVariable")}
            for m in t.iter("TerminalMemberVariable"):
                assert m.get("variableName") in variables, (name, m.get("variableName"))
                seen.append(m.get("variableName"))
        assert len(seen) == len(set(seen)), f"{name}: a variable in two terminals"
    # the bus simulation declares whether it notifies, on every node's terminal (4_4_1_can.adoc)
    bus_terminals = ET.fromstring(_read(fmus["bus"], terminal.TERMINALS_PATH))
    for t in (t for t in bus_terminals.iter("Terminal") if t.get("terminalKind") == NETWORK_KIND):
        assert [c.get("name") for c in t.findall("Terminal")] == ["Configuration"], t.get("name")
