"""The FMI 3.0 system of `fmu-setm export SCENARIO --fmi 3` (DIR/fmi3), run by the generic
LS-BUS master (fmi3.cosim) from its wiring file DIR/fmi3/system.toml: ECU_1..N.fmu (FMI
3.0, one FMI-LS-BUS CAN terminal each), Gateway.fmu (the actuator gateway, an FMI 3.0
network FMU), CAN.fmu (the LS-BUS bus simulation: Node1..NodeN the ECUs, Node<N+1> the
gateway) and FmuSetmVehiclePlant.fmu (the FMI 2.0 plant, one instance per vehicle).

The wiring is fmi.system's (fmi.export.fmi3_wiring): each ECU's sensors and sensors_valid
from its plant, its radar{k}_* inputs from the plant of its k-th neighbour slot,
`distrusted` left at 0 (no detector in this system); every plant's outputs into the
gateway, the gateway's accepted forces into the plants. The master's order per macro step
(plants first; the bus's deliveries with the receivers stepped to each; every network FMU
to T1, its Tx to the bus at T1) is fmi3.cosim's, and it keeps the FMI 2.0 system's times
frame for frame: the ECUs sample at the full return of a DoStep ending on their grid with
the plants' outputs at that grid point, the gateway takes the frames of (T, T1] at T1.
A frame delivered exactly on a grid point reaches the ECU and the gateway after that point
(the FMI 2.0 system takes it there); the exported scenarios have no such delivery.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

from ...errors import InputError

ECU_OUTPUTS = ("frames_sent", "frames_received")


def _scenario(ecu_fmu: Path):
    from ...scenario import parse_scenario
    from ..lsbus.terminal import SCENARIO_RESOURCE

    try:
        with zipfile.ZipFile(ecu_fmu) as z:
            text = z.read(f"resources/{SCENARIO_RESOURCE}").decode("utf-8")
    except KeyError:
        raise InputError(str(ecu_fmu), f"carries no resources/{SCENARIO_RESOURCE}: not an ECU FMU "
                                       "of fmu-setm export --fmi 3") from None
    except zipfile.BadZipFile:
        raise InputError(str(ecu_fmu), "not a readable FMU (not a zip file)") from None
    return parse_scenario(text, SCENARIO_RESOURCE)


def simulate_fmi3_system(fmi3_dir, stop_time_s: float | None = None, *, log_path=None, progress=None) -> dict:
    """Run the FMI 3.0 system in fmi3_dir (DIR/fmi3 of an export with fmi=3) from 0 to
    stop_time_s at the scenario's step. Returns {"t_s": (n+1,), "AV1.x_m": (n+1,) ... every
    plant output, "ECU_1.frames_sent", "ECU_1.frames_received" ..., "gateway.AV1_safe_state"
    ... (1 once the gateway holds that actuator in its safe state): (n+1,) arrays,
    "frames": [(time_s, id, data)] every frame the bus delivered, at the delivery time it
    announced}. log_path: those frames also as a candump -l log, stamped as the FMI 2.0 bus
    FMU stamps bus.log (nodes.monitor.Monitor, log_epoch_s = can_bus.log.DEFAULT_LOG_EPOCH_S).
    stop_time_s None: the scenario's duration. progress(done, total): after every step.
    The whole result of the generic master: fmi3.cosim.simulate_lsbus_system(DIR/system.toml)."""
    from ..export import FMI3_GATEWAY_NAME, fmi3_ecu_name
    from ..lsbus.gateway import safe_state_output
    from .cosim import SYSTEM_FILE, load_system, simulate_lsbus_system

    root = Path(fmi3_dir)
    if not root.is_dir():
        raise InputError(str(root), "no such folder: give DIR/fmi3 of fmu-setm export --fmi 3")
    ecu1 = root / f"{fmi3_ecu_name(1)}.fmu"
    for p in (ecu1, root / "CAN.fmu", root / "FmuSetmVehiclePlant.fmu"):
        if not p.is_file():
            raise InputError(str(p), "missing: the FMI 3.0 system needs ECU_<n>.fmu, CAN.fmu and "
                                     "FmuSetmVehiclePlant.fmu (fmu-setm export --fmi 3)")
    sc = _scenario(ecu1)
    on_the_bus = sorted({f.kind for f in sc.faults if f.kind != "silent"})
    if on_the_bus:
        # the FMI 2.0 bus FMU plays them; this system's bus FMU does not: a run without
        # them would look like one with them
        raise InputError("[[faults]]", f"kind {', '.join(on_the_bus)} acts on the bus, which the FMI 3.0 "
                                       "system does not model (only an ECU's own fault, kind silent): "
                                       "run the FMI 2.0 system (fmu-setm cosim DIR/<scenario>.ssp) or fmu-setm run")
    n_veh = len(sc.vehicles)
    for k in range(1, n_veh + 1):
        if not (root / f"{fmi3_ecu_name(k)}.fmu").is_file():
            raise InputError(str(root / f"{fmi3_ecu_name(k)}.fmu"),
                             f"missing: the scenario has {n_veh} vehicles, one ECU FMU each")
    if not (root / SYSTEM_FILE).is_file():
        raise InputError(str(root / SYSTEM_FILE), "missing: export the system again with fmu-setm export --fmi 3")
    system = load_system(root / SYSTEM_FILE)
    stop = sc.duration_s if stop_time_s is None else stop_time_s
    res = simulate_lsbus_system(system, stop, log_path=log_path, progress=progress)
    out = {"t_s": res["t_s"]}
    for name in system.plants:
        out.update((k, v) for k, v in res.items() if k.startswith(f"{name}."))
    for k in range(1, n_veh + 1):
        for name in ECU_OUTPUTS:
            out[f"{fmi3_ecu_name(k)}.{name}"] = res[f"{fmi3_ecu_name(k)}.{name}"]
    for i in range(1, n_veh + 1):
        out[f"gateway.{safe_state_output(i)}"] = res[f"{FMI3_GATEWAY_NAME}.{safe_state_output(i)}"]
    out["frames"] = res["frames"]
    return out
