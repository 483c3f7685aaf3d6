"""`export`: everything an external FMI master needs to run a scenario.

    DIR/FmuSetmVehiclePlant.fmu   one instance per vehicle (AV1..)
    DIR/FmuSetmEcu.fmu            one instance per vehicle (ECU_1..), parameter `vehicle`
    DIR/FmuSetmCanBus.fmu         one instance (CAN): arbitration, timing, gateway, log
    DIR/<scenario>.ssp            SystemStructure.ssd + the FMUs under resources/
    DIR/OspSystemStructure.xml    the same system for OSP libcosim, FMUs beside it
    DIR/<model>_in.csv, _ref.csv, _ref.opt   cross-check reference results per FMU

The system itself (components, connections) is fmi.system's.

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
from .system import system_structure

OSP_NAME = "OspSystemStructure.xml"


@dataclass
class Export:
    out_dir: Path
    ssp: Path
    osp: Path
    fmus: dict[str, Path]
    cross_check: dict[str, dict[str, Path]] = field(default_factory=dict)
    system: SystemStructure | None = None


def export(scenario="paper", out_dir="export", *, cross_check: bool = True, progress=None) -> Export:
    """Write the FMUs, the .ssp, OspSystemStructure.xml and (unless cross_check is False)
    the cross-check reference results into out_dir."""
    from fmpy.validation import validate_fmu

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
                  {m: {kind: out / p.name for kind, p in paths.items()} for m, paths in refs.items()}, system)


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
