"""CAN layer of the platoon: DBC, end-to-end protected frames, python-can bus and logs."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .bus import make_message, open_bus, parse_bus_spec, resolve_bus_config
    from .codec import ACTUATOR, STATE, Decoded, FrameCodec, load_database, unwrap_x, wrap_x
    from .e2e import E2EReceiver, TxCounter
    from .crc import crc8_sae_j1850, e2e_crc
    from .dbc import DBC_PATH, POSX_RANGE_M, actuator_frame_id, build_database, state_frame_id
    from .log import CandumpLogger, open_log, read_log

# Names load on first use: importing the package eagerly would import can_bus.dbc before
# `python -m can_bus.dbc` runs it, which runpy warns about.
_EXPORTS = {
    "build_database": "dbc",
    "DBC_PATH": "dbc",
    "POSX_RANGE_M": "dbc",
    "actuator_frame_id": "dbc",
    "state_frame_id": "dbc",
    "crc8_sae_j1850": "crc",
    "e2e_crc": "crc",
    "ACTUATOR": "codec",
    "STATE": "codec",
    "Decoded": "codec",
    "E2EReceiver": "e2e",
    "FrameCodec": "codec",
    "TxCounter": "e2e",
    "load_database": "codec",
    "unwrap_x": "codec",
    "wrap_x": "codec",
    "make_message": "bus",
    "open_bus": "bus",
    "parse_bus_spec": "bus",
    "resolve_bus_config": "bus",
    "CandumpLogger": "log",
    "open_log": "log",
    "read_log": "log",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
