import dataclasses
import os
import shutil
import uuid
from pathlib import Path

import pytest

from fmu_setm.can_bus.bus import open_bus
from fmu_setm.scenario import load_scenario
from fmu_setm.fmi.build import build_plant_fmu, ensure_plant_fmu

# a folder with the plant FMU built already (.ci/vcan-tests builds it on the host: a build
# in the guest kernel costs half a minute of emulated CPU); rebuilt there if it is not
# whole or was built from other sources
PREBUILT_FMU_DIR = "FMU_SETM_TEST_FMU_DIR"


@pytest.fixture
def bus_pair():
    """Two nodes on a fresh python-can virtual channel: (the one under test, a peer)."""
    channel = f"test-{uuid.uuid4().hex[:8]}"
    a, b = open_bus("virtual", channel), open_bus("virtual", channel)
    yield a, b
    a.shutdown()
    b.shutdown()


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    prebuilt = os.environ.get(PREBUILT_FMU_DIR)
    if prebuilt:
        ensure_plant_fmu(prebuilt)
        return Path(prebuilt)
    d = tmp_path_factory.mktemp("fmus")
    build_plant_fmu(d)
    return d


@pytest.fixture(scope="session")
def exported(tmp_path_factory):
    """`fmu-setm export paper`: FMUs, .ssp, OspSystemStructure.xml, cross-check files."""
    from fmu_setm.fmi.export import export
    return export("paper", tmp_path_factory.mktemp("export"))


# platoon64 for 25 s (its 64 vehicles cost a minute or more): run once, through the stress
# suite as `fmu-setm stress --only platoon64 --duration 25` runs it, for the stress verdict
# (tests/test_stress.py: the case's first 20 s and 5 s more) and for the settling check
# (tests/test_platoons.py); both tests carry this group, so one pytest-xdist worker runs it
PLATOON64_GROUP = "platoon64-25s"
PLATOON64_DURATION_S = 25.0


@pytest.fixture(scope="session")
def platoon64_stress(tmp_path_factory, fmu_dir):
    """(out folder, stress.json's content) of the stress case platoon64 run for 25 s."""
    from fmu_setm import stress
    out = tmp_path_factory.mktemp("platoon64")
    return out, stress.stress(["platoon64"], out, duration_s=PLATOON64_DURATION_S, fmu_dir=fmu_dir)


@pytest.fixture
def short_paper():
    """The paper's scenario cut to its first 3 s: the transient, with every mechanism."""
    return dataclasses.replace(load_scenario("paper"), duration_s=3.0)


def tool(name):
    path = shutil.which(name)
    if path is None:
        pytest.skip(f"{name} is not on PATH (Debian package can-utils provides it)")
    return path


def _module_fixture_group(item) -> str | None:
    """The test's file when it uses a fixture of module (or class, package) scope, else
    None."""
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return None
    for name in info.names_closure:
        defs = info.name2fixturedefs.get(name)
        if defs and defs[-1].scope in ("module", "class", "package"):
            return item.nodeid.split("::")[0]
    return None


def pytest_collection_modifyitems(config, items):
    """In a parallel run (pytest-xdist, `-n`; this runs in each worker, alike in all):

    - the tests of a file that share a module-scoped fixture (a run of minutes, say)
      form one xdist_group, so that with `--dist loadgroup` one worker computes it, not
      every worker that gets one of them; a test that names its own group keeps it;
    - the tests marked slow go first: a long test picked up last would leave the other
      workers idle at the end."""
    if not hasattr(config, "workerinput"):
        return
    for item in items:
        if item.get_closest_marker("xdist_group") is None:
            group = _module_fixture_group(item)
            if group is not None:
                item.add_marker(pytest.mark.xdist_group(name=group))
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


def simbus_channel(prefix: str, bitrate_bps: int = 500_000, **defaults):
    """A fixture body: a fresh simbus channel, (name, node(node_name=None, bitrate=...,
    **kw)), defaults (e.g. clock="wall") given to every node; every node shut down and
    the channel discarded after the test."""
    import can
    from fmu_setm.can_bus.interfaces.simbus import SimChannel
    name = f"{prefix}-{uuid.uuid4().hex[:8]}"
    nodes = []

    def node(node_name=None, bitrate=bitrate_bps, **kw):
        b = can.Bus(interface="simbus", channel=name, bitrate=bitrate, node_name=node_name, **(defaults | kw))
        nodes.append(b)
        return b

    yield name, node
    for b in nodes:
        b.shutdown()
    SimChannel.discard(name)


def drain(bus) -> list:
    """Every frame already delivered to bus."""
    out = []
    while (m := bus.recv(0)) is not None:
        out.append(m)
    return out
