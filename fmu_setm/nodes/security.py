"""A scenario's [security] section as the nodes use it: the one Protection (can_bus.protection)
every ECU, the gateway and the attacker of a fault campaign get their senders and
receivers from, with the keys of can_bus.keys."""

from __future__ import annotations

from pathlib import Path

from fmu_setm.can_bus.bus import SIMULATED_INTERFACES
from fmu_setm.can_bus.codec import FrameCodec
from fmu_setm.can_bus.keys import scenario_keys
from fmu_setm.can_bus.protection import Protection, make_protection

from ..errors import InputError


def keys_note(sc) -> str | None:
    """The line a run with keys derived from the seed says (summary.json keeps it), else None."""
    from ..scenario.model import DERIVED_KEYS_NOTE
    sec = sc.security
    return DERIVED_KEYS_NOTE if sec.mode == "secoc" and sec.derived_keys and not str(sec.key_file) else None


UNAUTHENTICATED_ALARMS_NOTE = ("alarm frames are not authenticated in this mode (anyone can compute their "
                               "CRC): a node acts on one only to distrust, and no frame, alarm or command, ends a "
                               "distrust or a forged vehicle's safe state within the run")


def alarms_note(sc) -> str | None:
    """What a run's alarms can be trusted for: the line a run without SecOC says, else None."""
    return None if sc.security.mode == "secoc" else UNAUTHENTICATED_ALARMS_NOTE


def refuse_derived_keys_on(sc, interface: str | None) -> None:
    """InputError when keys derived from the seed would secure a real bus (SocketCAN, a
    hardware interface): only a key file does there."""
    # a bus in this process (simbus, virtual): a key anyone can derive is no worse there
    # than the scenario file it comes from
    if keys_note(sc) is not None and interface not in SIMULATED_INTERFACES:
        raise InputError("security.derived_keys", f"keys derived from the scenario's seed are refused on a real bus "
                                                  f"({interface}): anyone with the scenario has them; give a key file "
                                                  "(fmu-setm keys generate SCENARIO --out keys.json, key_file = "
                                                  "\"keys.json\")")


def protection_of(sc, codec: FrameCodec | None = None, base_dir: str | Path | None = None) -> Protection:
    """The scenario's protection. secoc: the keys from [security].key_file (relative to
    base_dir, else to the working directory) or, for "", derived from the seed."""
    sec = sc.security
    keys = None
    if sec.mode == "secoc":
        if not str(sec.key_file) and not sec.derived_keys:
            raise InputError("security.key_file", "SecOC needs its keys: a key file (fmu-setm keys generate SCENARIO "
                                                  "--out FILE) or [security] derived_keys = true")
        try:
            keys = scenario_keys(len(sc.vehicles), sec.key_file, sc.seed, base_dir)
        except ValueError as exc:
            # the advice once: can_bus.keys gives it for a missing file already
            advice = "" if "fmu-setm keys generate" in str(exc) else \
                "; write one with: fmu-setm keys generate SCENARIO --out FILE"
            raise InputError("security.key_file", f"{exc}{advice}") from None
    return make_protection(sec.mode, codec=codec, keys=keys, max_delta=sec.max_delta,
                           freshness_timeout_s=sec.freshness_timeout_s, resync_window=sec.resync_window,
                           freshness=sec.freshness, freshness_window_s=sec.freshness_window_s)
