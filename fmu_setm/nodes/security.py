"""A scenario's [security] section as the nodes use it: the one Protection (can_bus.protection)
every ECU, the gateway and the attacker of a fault campaign get their senders and
receivers from, with the keys of can_bus.keys."""

from __future__ import annotations

from pathlib import Path

from can_bus.codec import FrameCodec
from can_bus.keys import scenario_keys
from can_bus.protection import Protection, make_protection

from ..errors import InputError


def protection_of(sc, codec: FrameCodec | None = None, base_dir: str | Path | None = None) -> Protection:
    """The scenario's protection. secoc: the keys from [security].key_file (relative to
    base_dir, else to the working directory) or, for "", derived from the seed."""
    sec = sc.security
    keys = None
    if sec.mode == "secoc":
        try:
            keys = scenario_keys(len(sc.vehicles), sec.key_file, sc.seed, base_dir)
        except ValueError as exc:
            raise InputError("security.key_file", f"{exc}; write one with: fmu-setm keys generate SCENARIO "
                                                  "--out FILE") from None
    return make_protection(sec.mode, codec=codec, keys=keys, max_delta=sec.max_delta,
                           freshness_timeout_s=sec.freshness_timeout_s, resync_window=sec.resync_window)
