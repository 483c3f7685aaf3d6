"""`export`: everything an external FMI master needs to run a scenario.

    DIR/FmuSetmVehiclePlant.fmu   one instance per vehicle (AV1..)
    DIR/FmuSetmEcu.fmu            one instance per vehicle (ECU_1..), parameter `vehicle`
    DIR/FmuSetmCanBus.fmu         one instance (CAN): arbitration, timing, gateway, log
    DIR/<scenario>.ssp            SystemStructure.ssd + the FMUs under resources/
    DIR/OspSystemStructure.xml    the same system for OSP libcosim, FMUs beside it
    DIR/<model>_in.csv, _ref.csv, _ref.opt   cross-check reference results per FMU

With fmi=3, beside that FMI 2.0 system (unchanged), an FMI 3.0 one with FMI-LS-BUS:

    DIR/fmi3/ECU_<n>.fmu                  per vehicle, the FMI 3.0 ECU FMU (lsbus.terminal), vehicle n
    DIR/fmi3/Gateway.fmu                  the actuator gateway FMU (lsbus.gateway)
    DIR/fmi3/CAN.fmu                      the bus simulation FMU (lsbus.bus): Node1..NodeN the
                                          ECUs, Node<N+1> the gateway
    DIR/fmi3/FmuSetmVehiclePlant.fmu      the FMI 2.0 plant FMU, copied (the plant stays FMI 2.0)
    DIR/fmi3/system.toml                  the wiring file of that system (fmi3.wiring), for
                                          fmi3.cosim / `fmu-setm cosim DIR/fmi3`
    DIR/fmi3/<scenario>.ssp               the same system as an SSP (fmi3.cosim.write_lsbus_ssp:
                                          its networks as Binary connections)

The system itself (components, connections) is fmi.system's; in the FMI 3.0 one the
gateway is an FMU of its own on the bus (fmi3_wiring).

A SecOC scenario with a [security].key_file: the ECU and bus FMUs carry a copy of the
key file in their resources (fmi.build.KEY_RESOURCE), read from there at run time, so
the system runs from any working directory without the original; those FMUs and the
.ssp hold keys and are written readable by their owner only (0600), as the key file is.
The keys themselves are never printed or logged.
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import ExportError, InputError
from ..nodes.security import protection_of
from ..scenario import parse_scenario, scenario_text
from .build import BUS_FMU_NAME as BUS_FMU
from .build import ECU_FMU_NAME as ECU_FMU
from .build import PLANT_FMU_NAME as PLANT_FMU
from .build import KEY_RESOURCE_MODE, build_bus_fmu, build_ecu_fmu, build_plant_fmu
from .crosscheck import CROSS_CHECK_S, write_system_cross_checks
from .ssp import SystemStructure, osp_xml, write_ssp
from .fmi3.build import known_fmpy_false_positive
from .system import system_structure

OSP_NAME = "OspSystemStructure.xml"
FMI3_DIR = "fmi3"
FMI3_BUS_NAME = "CAN"
FMI3_GATEWAY_NAME = "Gateway"
FMI3_SYSTEM_FILE = "system.toml"
FMI_VERSIONS = (2, 3)

def fmi3_ecu_name(vehicle: int) -> str:
    return f"ECU_{vehicle}"


@dataclass
class Export:
    out_dir: Path
    ssp: Path
    osp: Path
    fmus: dict[str, Path]
    cross_check: dict[str, dict[str, Path]] = field(default_factory=dict)
    system: SystemStructure | None = None
    # fmi=3: the FMI 3.0 system's FMUs under out_dir/fmi3 (ECUs, the bus, the plant)
    fmi3: list[Path] = field(default_factory=list)


def export(scenario="paper", out_dir="export", *, cross_check: bool = True, progress=None,
           fmi: int = 2) -> Export:
    """Write the FMUs, the .ssp, OspSystemStructure.xml and (unless cross_check is False)
    the cross-check reference results into out_dir; fmi=3: also the FMI 3.0 FMUs into
    out_dir/fmi3."""
    from fmpy.validation import validate_fmu

    if isinstance(fmi, bool) or fmi not in FMI_VERSIONS:
        raise InputError("fmi", f"must be one of {', '.join(map(str, FMI_VERSIONS))} (got {fmi!r})")
    text, source = scenario_text(scenario)
    sc = parse_scenario(text, source)
    keys = key_file_bytes(sc)
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError("out_dir", f"cannot create {out} ({exc.strerror}); choose a writable directory") from None
    # build into a scratch folder and move at the end: an interrupted export leaves no
    # set of files that looks complete
    with tempfile.TemporaryDirectory(prefix="fmu_setm_export_", dir=out) as tmp:
        tmp = Path(tmp)
        fmus = {PLANT_FMU: build_plant_fmu(tmp), ECU_FMU: build_ecu_fmu(tmp, text, keys),
                BUS_FMU: build_bus_fmu(tmp, text, keys)}
        for path in fmus.values():
            problems = validate_fmu(str(path))
            if problems:
                raise ExportError(path.name, "the built FMU does not validate: " + "; ".join(problems))
        system = system_structure(sc)
        ssp = write_ssp(system, tmp / f"{sc.name}.ssp", tmp)
        if keys is not None:
            ssp.chmod(KEY_RESOURCE_MODE)   # it holds the FMUs, and so the keys
        (tmp / OSP_NAME).write_text(osp_xml(system), encoding="utf-8")
        fmi3 = []
        if fmi == 3:
            fmi3 = _build_fmi3(sc, text, keys, fmus[PLANT_FMU], tmp / FMI3_DIR)
        refs = {}
        if cross_check:
            refs = write_system_cross_checks(sc, ssp, tmp, stop_s=min(CROSS_CHECK_S, sc.duration_s),
                                             progress=progress)
        for f in sorted(tmp.iterdir()):
            dest = out / f.name
            if dest.is_dir():
                shutil.rmtree(dest)
            f.replace(dest)
    return Export(out, out / ssp.name, out / OSP_NAME, {k: out / k for k in fmus},
                  {m: {kind: out / p.name for kind, p in paths.items()} for m, paths in refs.items()}, system,
                  [out / FMI3_DIR / p.name for p in fmi3])


def fmi3_wiring(sc, plant_fmu: str = PLANT_FMU):
    """The wiring (fmi3.wiring.Wiring, paths relative to the fmi3 folder) of the FMI 3.0
    system: fmi.system's connections, the gateway's in place of the FMI 2.0 bus FMU's
    (each plant's outputs into its AV<i>_* inputs, its forces into the plant), the ECUs on
    Node1..NodeN of the bus and the gateway on Node<N+1>; `distrusted` unconnected (no
    detector in this system)."""
    from ..nodes.sensors import SENSOR_NAMES
    from ..models.plant import OUTPUT_NAMES
    from ..scenario import neighbour_slots, plant_start_values
    from .fmi3.wiring import Connection, FmuEntry, Network, Wiring
    from .lsbus.bus import node_terminal
    from .lsbus.gateway import force_outputs, sense_input
    from .lsbus.terminal import TERMINAL
    from .system import RADAR, plant_component

    n = len(sc.vehicles)
    g = FMI3_GATEWAY_NAME
    fmus, connections, networks = {}, [], []
    for i in range(1, n + 1):
        fmus[plant_component(i, n)] = FmuEntry(plant_component(i, n), Path(plant_fmu),
                                               dict(plant_start_values(sc, i - 1)))
    for i in range(1, n + 1):
        ecu, plant = fmi3_ecu_name(i), plant_component(i, n)
        fmus[ecu] = FmuEntry(ecu, Path(f"{ecu}.fmu"), {"vehicle": i})
        connections += [Connection(plant, s, ecu, s) for s in (*SENSOR_NAMES, "sensors_valid")]
        for k, j in enumerate(neighbour_slots(sc, i - 1), start=1):
            connections += [Connection(plant_component(j + 1, n), q, ecu, f"radar{k}_{q}") for q in RADAR]
        networks.append(Network(((ecu, TERMINAL), (FMI3_BUS_NAME, node_terminal(i)))))
    fmus[g] = FmuEntry(g, Path(f"{g}.fmu"))
    fmus[FMI3_BUS_NAME] = FmuEntry(FMI3_BUS_NAME, Path(f"{FMI3_BUS_NAME}.fmu"))
    for i in range(1, n + 1):
        plant = plant_component(i, n)
        connections += [Connection(plant, s, g, sense_input(i, s)) for s in OUTPUT_NAMES]
        fx, fy = force_outputs(i)
        connections += [Connection(g, fx, plant, "force_x_cmd_n"), Connection(g, fy, plant, "force_y_cmd_n")]
    networks.append(Network(((g, TERMINAL), (FMI3_BUS_NAME, node_terminal(n + 1)))))
    return Wiring(float(sc.step_s), fmus, connections, networks, float(sc.duration_s))


def _build_fmi3(sc, text: str, keys: bytes | None, plant: Path, dest: Path) -> list[Path]:
    """The FMI 3.0 FMUs into dest: ECU_<n>.fmu per vehicle, Gateway.fmu, CAN.fmu, the
    plant (copied), the wiring file system.toml and the same system as <scenario>.ssp."""
    from fmpy.validation import validate_fmu

    from .fmi3.cosim import load_system, write_lsbus_ssp
    from .fmi3.wiring import dumps_wiring
    from .lsbus.bus import build_bus_fmu3
    from .lsbus.gateway import build_gateway_fmu3
    from .lsbus.terminal import build_ecu_fmu3

    dest.mkdir()
    n = len(sc.vehicles)
    built = [build_ecu_fmu3(dest, text, keys, model_name=fmi3_ecu_name(k), vehicle=k) for k in range(1, n + 1)]
    built.append(build_gateway_fmu3(dest, text, keys, model_name=FMI3_GATEWAY_NAME))
    # the FMI 2.0 bus FMU's rates: the nominal one, and the data phase of CAN FD frames;
    # a terminal per ECU and one for the gateway
    built.append(build_bus_fmu3(dest, n + 1, bitrate_bps=int(sc.bus.bitrate_bps),
                                data_bitrate_bps=int(sc.bus.data_bitrate_bps), model_name=FMI3_BUS_NAME))
    for path in built:
        problems = [p for p in validate_fmu(str(path)) if not known_fmpy_false_positive(p)]
        if problems:
            raise ExportError(f"{FMI3_DIR}/{path.name}", "the built FMU does not validate: " + "; ".join(problems))
    plant_copy = dest / plant.name
    shutil.copy2(plant, plant_copy)
    wiring = dest / FMI3_SYSTEM_FILE
    wiring.write_text(dumps_wiring(fmi3_wiring(sc, plant.name), header=(
        f"The FMI 3.0 / FMI-LS-BUS system of scenario {sc.name}: fmu-setm cosim on this file or its folder\n"
        "(the wiring file: fmu_setm.fmi.fmi3.wiring)")), encoding="utf-8")
    ssp = write_lsbus_ssp(load_system(wiring), dest / f"{sc.name}.ssp")
    if keys is not None:
        ssp.chmod(KEY_RESOURCE_MODE)   # it holds the FMUs, and so the keys
    return built + [plant_copy, wiring, ssp]


def key_file_bytes(sc) -> bytes | None:
    """The bytes of the scenario's SecOC key file, checked as the in-process run checks
    it (protection_of: a relative key_file from the working directory, every ECU's key);
    None when it has none (no SecOC, or keys derived from the seed)."""
    sec = sc.security
    if sec.mode != "secoc" or not str(sec.key_file):
        return None
    protection_of(sc)   # InputError naming the file and the rule, never a key
    try:
        return Path(sec.key_file).read_bytes()
    except OSError as exc:
        raise InputError("security.key_file", f"cannot read {sec.key_file} ({exc.strerror})") from None
