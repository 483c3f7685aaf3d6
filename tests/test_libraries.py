"""What the package takes from libraries (crccheck's CRC, fmpy's SSD reader), why the
AUTOSAR E2E helpers of cantools do not fit our frames, python-can's configured channel,
and the packaging metadata."""

import dataclasses
import tomllib
import zipfile
from pathlib import Path

import can
import can.util
import pytest
from crccheck.crc import Crc8SaeJ1850

ROOT = Path(__file__).resolve().parent.parent


# ---- CRC: crccheck ---------------------------------------------------------------------

def test_crccheck_crc8_sae_j1850_has_the_parameters_of_sae_j1850():
    assert (Crc8SaeJ1850.width(), Crc8SaeJ1850.poly(), Crc8SaeJ1850.initvalue(),
            Crc8SaeJ1850.xor_output()) == (8, 0x1D, 0xFF, 0xFF)
    assert not Crc8SaeJ1850.reflect_input() and not Crc8SaeJ1850.reflect_output()
    assert Crc8SaeJ1850.calc(b"123456789") == 0x4B      # the catalogue's check value


def test_crc_module_computes_with_crccheck(monkeypatch):
    import fmu_setm.can_bus.crc as crc
    calls = []
    real = Crc8SaeJ1850.calc
    monkeypatch.setattr(crc.Crc8SaeJ1850, "calc", lambda data, *a, **k: calls.append(bytes(data)) or real(data))
    crc.e2e_crc(0x101, bytearray(b"\x01\x02"))
    crc.crc8_sae_j1850(b"abc")
    assert calls == [b"\x01\x01\x01\x02", b"abc"]


def test_committed_frames_are_unchanged():
    """Frames as the package wrote them before it took the CRC from crccheck."""
    from fmu_setm.can_bus.codec import FrameCodec
    codec = FrameCodec()
    assert codec.encode_state(1, 12.5, 0.0, 20.0, 0.0, 3).hex() == "6a18803ee2043824"
    frame = codec.encode_state(2, 100.0, 0.5, 19.0, -0.1, 7)
    assert codec.decode(codec.frame_id("state", 2), frame).crc_ok


def test_cantools_e2e_helpers_compute_another_crc_than_our_frames():
    """Why can_bus.e2e keeps its own check: profile 2 is CRC-8/AUTOSAR over bytes 1..
    and a one-byte data id, in byte 0; profile 5 a CRC-16. Ours is J1850 over the 16-bit
    id and the payload, in the last byte."""
    import cantools.autosar.end_to_end as e2e
    from crccheck.crc import Crc8Autosar
    from fmu_setm.can_bus.codec import FrameCodec
    assert Crc8Autosar.poly() != Crc8SaeJ1850.poly()
    codec = FrameCodec()
    agree2 = agree5 = 0
    for vehicle in range(1, 5):
        for counter in range(16):
            frame_id = codec.frame_id("state", vehicle)
            data = codec.encode_state(vehicle, 10.0 * vehicle, 0.1, 20.0, 0.0, counter)
            ours = data[-1]
            # profile 2 with our CRC moved to where it expects it, the id's low byte as data id
            moved = bytes([ours]) + data[:-1]
            agree2 += e2e.check_profile2_crc(moved, frame_id & 0xFF) is True
            agree5 += e2e.compute_profile5_crc(data, frame_id) == int.from_bytes(data[-2:], "little")
    assert agree2 < 8 and agree5 < 8     # chance agreement at most (1 in 256 per frame)


# ---- SSP: fmpy's read_ssd --------------------------------------------------------------

@pytest.fixture(scope="module")
def ssp(tmp_path_factory):
    from fmu_setm.fmi.export import export
    return export("paper", tmp_path_factory.mktemp("ssp"), cross_check=False).ssp


def test_read_ssp_reads_through_fmpy_and_adds_what_fmpy_leaves_out(ssp, monkeypatch):
    import fmpy.ssp.ssd
    from fmu_setm.fmi.ssp import read_ssp
    calls = []
    real = fmpy.ssp.ssd.read_ssd
    monkeypatch.setattr(fmpy.ssp.ssd, "read_ssd", lambda *a, **k: calls.append(a) or real(*a, **k))
    system = read_ssp(ssp)
    assert len(calls) == 1
    ssd = real(str(ssp))
    assert [c.name for c in system.components] == [c.name for c in ssd.system.elements]
    from fmu_setm.fmi.system import system_structure
    from fmu_setm.scenario import load_scenario
    assert len(system.connections) == len(ssd.system.connections) == \
        len(system_structure(load_scenario("paper")).connections)
    # fmpy keeps no connector type and no default experiment: those are read here
    assert {kind for c in system.components for _, _, kind in c.connectors} == {"Real", "Integer", "Boolean"}
    assert ssd.defaultExperiment is None
    assert (system.start_s, system.stop_s, system.step_s) == (0.0, 50.0, 0.001)
    can_params = {n: (k, v) for n, k, v in system.component("CAN").parameters}
    # the SSD names no log: a master that applies its parameters writes none into its
    # working directory (the bus FMU's default)
    assert "log_path" not in can_params
    assert can_params["bitrate_bps"] == ("Integer", 500000)


def test_read_ssp_reads_an_unzipped_ssd_the_same(ssp, tmp_path):
    from fmu_setm.fmi.ssp import SSD_NAME, read_ssp
    loose = tmp_path / SSD_NAME
    loose.write_bytes(zipfile.ZipFile(ssp).read(SSD_NAME))
    assert dataclasses.asdict(read_ssp(loose)) == dataclasses.asdict(read_ssp(ssp))


def test_read_ssp_refuses_an_ssd_outside_the_schema(ssp, tmp_path):
    from fmu_setm.errors import InputError
    from fmu_setm.fmi.ssp import SSD_NAME, read_ssp
    text = zipfile.ZipFile(ssp).read(SSD_NAME).decode().replace('kind="input"', 'kind="sideways"', 1)
    bad = tmp_path / SSD_NAME
    bad.write_text(text)
    with pytest.raises(InputError, match="not a valid SSP 1.0"):
        read_ssp(bad)


# ---- python-can's configured channel ---------------------------------------------------

@pytest.fixture
def no_can_config(monkeypatch, tmp_path):
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setattr(can, "rc", {})
    if can.util.load_file_config():
        pytest.skip("a system-wide python-can config file is present")
    return tmp_path


@pytest.fixture
def paper():
    from fmu_setm.scenario import load_scenario
    return load_scenario("paper")


def test_channel_from_the_environment_is_used(no_can_config, monkeypatch, paper):
    from fmu_setm.sim.buses import bus_settings
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "mychan")
    cfg = bus_settings(paper, None)
    assert (cfg["interface"], cfg["channel"]) == ("virtual", "mychan")


def test_channel_from_canrc_and_can_config_is_used(no_can_config, monkeypatch, paper):
    from fmu_setm.sim.buses import bus_settings
    (no_can_config / ".canrc").write_text("[default]\ninterface = simbus\nchannel = rc\n")
    cfg = bus_settings(paper, None)
    assert (cfg["interface"], cfg["channel"], cfg["bitrate"]) == ("simbus", "rc", paper.bus.bitrate_bps)
    (no_can_config / ".canrc").unlink()
    monkeypatch.setenv("CAN_CONFIG", '{"interface": "virtual", "channel": "from-json"}')
    assert bus_settings(paper, None)["channel"] == "from-json"


def test_a_channel_named_without_an_interface_is_used_on_simbus(no_can_config, monkeypatch, paper):
    from fmu_setm.sim.buses import bus_settings
    monkeypatch.setenv("CAN_CHANNEL", "mychan")
    cfg = bus_settings(paper, None)
    assert (cfg["interface"], cfg["channel"]) == ("simbus", "mychan")


def test_a_fresh_channel_only_when_nothing_names_one(no_can_config, monkeypatch, paper):
    from fmu_setm.sim.buses import bus_settings
    first, second = bus_settings(paper, None), bus_settings(paper, None)
    assert first["interface"] == "simbus"
    assert first["channel"].startswith("fmu-setm-") and first["channel"] != second["channel"]
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    cfg = bus_settings(paper, None)
    assert cfg["interface"] == "virtual" and cfg["channel"].startswith("fmu-setm-")
    # an explicit bus still wins over the environment
    monkeypatch.setenv("CAN_CHANNEL", "mychan")
    assert bus_settings(paper, ("virtual", "mine"))["channel"] == "mine"


# ---- packaging -------------------------------------------------------------------------

def test_license_file_matches_pyproject():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["license"] == {"text": "MIT"}
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License\n")
    assert "Copyright (c) 2026 fmu-setm developers" in text
    assert "THE SOFTWARE IS PROVIDED \"AS IS\", WITHOUT WARRANTY OF ANY KIND" in text


def test_crccheck_is_a_core_dependency():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    names = lambda reqs: {r.split(">")[0].split("=")[0].split("<")[0].strip() for r in reqs}  # noqa: E731
    assert "crccheck" in names(project["dependencies"])
    assert "crccheck" not in names(project["optional-dependencies"]["test"])
