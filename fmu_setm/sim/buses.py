"""Which bus a run uses, and the bus nodes of a run.

An explicit bus_spec wins, then the scenario's [bus], then python-can's own configuration
(CAN_INTERFACE, ~/.canrc, ...), else the in-process simulated bus `simbus` at
[bus].bitrate_bps.
"""

from __future__ import annotations

import uuid

import can
import can.util

from fmu_setm.can_bus.bus import SIMULATED_INTERFACES, interface_configured, open_bus, parse_bus_spec, resolve_bus_config

from ..errors import InputError

# buses that live in this process: nothing arrives on them unless one of our nodes sent
# it, and their frames carry simulation time
IN_PROCESS = SIMULATED_INTERFACES


def parse_bus(spec: str | None, key: str = "bus") -> tuple[str, str] | None:
    """'socketcan:vcan0' -> ('socketcan', 'vcan0'); None stays None."""
    if spec is None:
        return None
    try:
        return parse_bus_spec(spec)
    except ValueError as exc:
        raise InputError(key, str(exc)) from None


def bus_settings(sc, bus_spec: tuple[str, str] | None, key: str = "bus") -> dict:
    """The keyword arguments of open_bus for this run. A channel named anywhere is the
    channel used: in bus_spec, in the scenario's [bus].channel, or in python-can's own
    configuration (CAN_CHANNEL, CAN_CONFIG, ~/.canrc, can.rc). Only an in-process bus
    (simbus, virtual) that nothing names a channel for gets a fresh one of its own
    (fmu-setm-xxxxxxxx), so runs in one process never cross-talk. key: which bus the
    caller means, for the error."""
    interface, channel = (bus_spec if bus_spec else (sc.bus.interface or None, sc.bus.channel or None))
    try:
        if interface is None and not interface_configured():
            interface = "simbus"
        cfg = resolve_bus_config(interface, channel)
    except Exception as exc:  # python-can raises several types for a bad configuration
        raise InputError(key, f"cannot resolve the CAN bus configuration ({exc}); "
                                "check the bus given, [bus] or CAN_INTERFACE/CAN_CHANNEL") from None
    if cfg["interface"] in IN_PROCESS and channel is None and not _channel_configured(cfg["interface"]):
        cfg["channel"] = f"fmu-setm-{uuid.uuid4().hex[:8]}"
    if cfg["interface"] == "simbus":
        cfg["bitrate"] = sc.bus.bitrate_bps
        cfg["tx_queue_depth"] = sc.bus.tx_queue_depth
        cfg["data_bitrate"] = sc.bus.data_bitrate_bps   # CAN FD's data phase (secured frames)
    return cfg


def _channel_configured(interface: str) -> bool:
    """True when python-can's configuration names a channel (resolve_bus_config's own
    fallback channel for a virtual bus does not count)."""
    return can.util.load_config(config={"interface": interface}).get("channel") is not None


def is_simulated(cfg: dict) -> bool:
    """True for a bus whose frames carry simulation time."""
    return cfg["interface"] in IN_PROCESS


def open_node(cfg: dict, name: str, key: str = "bus", **kwargs):
    """One node on the bus of cfg; on simbus it carries `name` (its transmit queue).
    key: which bus the caller means, for the error."""
    extra = {"node_name": name} if cfg["interface"] == "simbus" else {}
    try:
        return open_bus(**cfg, **extra, **kwargs)
    except (OSError, ImportError, ValueError, can.CanError) as exc:   # no such interface or channel
        raise InputError(key, open_problem(cfg, exc, key)) from None
    except Exception as exc:  # noqa: BLE001 - a python-can backend raises what it likes
        raise InputError(key, open_problem(cfg, exc, key)) from None


def open_problem(cfg: dict, exc: BaseException, key: str = "bus") -> str:
    """Why a bus would not open, and what to do about it, on one line (key: where the bus
    was chosen, bus_key)."""
    interface, channel = cfg["interface"], cfg.get("channel")
    what = " ".join(str(exc).split()) or type(exc).__name__
    where = f"{interface}:{channel}"
    simulated = {"CAN_INTERFACE": "unset CAN_INTERFACE (python-can's configuration chose this bus)",
                 "bus.interface": "set [bus] interface = \"simbus\""}.get(key, "leave out the bus")
    if interface == "socketcan":
        name = str(channel) if channel else "vcan0"
        return (f"cannot open {where} ({what}); where the kernel has no such interface, create it as a "
                f"virtual CAN interface (Linux, as root): sudo modprobe vcan; sudo ip link add dev {name} type vcan; "
                f"sudo ip link set up {name}; or run on the simulated bus ({simulated})")
    return f"cannot open {where} ({what}); check the interface and channel, or run on the simulated bus ({simulated})"


def bus_key(sc, bus_spec: tuple[str, str] | None, key: str = "bus") -> str:
    """Which input chose the bus, for an error about it: key (the caller's parameter,
    --bus on the command line) when it was given, the scenario's [bus].interface, else
    python-can's own configuration (CAN_INTERFACE, CAN_CONFIG, ~/.canrc)."""
    if bus_spec:
        return key
    if sc.bus.interface:
        return "bus.interface"
    return "CAN_INTERFACE"


def check_opens(cfg: dict, key: str = "bus") -> None:
    """InputError (naming key) unless a bus other than an in-process one opens: checked
    before a run touches its output folder, so a bus that cannot exist here costs the
    previous result nothing. In-process buses always open."""
    if is_simulated(cfg):
        return
    node = open_node(cfg, "probe", key)
    node.shutdown()

