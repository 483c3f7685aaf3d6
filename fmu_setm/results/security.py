"""One fault campaign under every security mode: the figures that tell none, e2e and
secoc apart, from each run's summary.json (fmu-setm compare --security)."""

from __future__ import annotations

from typing import TypedDict

from ..faults import ATTACKER_NODE

SECURITY_MODES = ("none", "e2e", "secoc")


class SecurityRow(TypedDict):
    mode: str
    keys_note: str | None           # secoc with keys derived from the seed: what they protect against
    attacker_frames: int            # frames the attacker put on the wire
    forged_applied: int             # commands applied beyond what the vehicles' own ECUs sent
    rejected: int                   # frames the receivers refused (CRC, counter, MAC, replay)
    alarms: dict[str, int]          # alarm kind -> episodes
    first_alarm_s: float | None
    safe_states: int                # actuators that entered their safe state
    violations: int                 # steps with a speed or spacing bound violated
    min_spacing_m: float
    load_pct: float                 # the protected frames' share of the bus
    load_pct_plain: float           # the same frames without protection


def security_row(mode: str, s: dict) -> SecurityRow:
    sec = s["security"]
    own = {v["name"]: v["control_updates"] for v in s["vehicles"]}
    applied = sec["commands_applied"]
    gw = s["bus"]["gateway"]
    kinds: dict[str, int] = {}
    for a in sec["alarms"]:
        kinds[a["kind"]] = kinds.get(a["kind"], 0) + 1
    return {
        "mode": mode,
        "keys_note": sec.get("keys_note"),
        "attacker_frames": int(sum(sec["frames_by_sender"].get(ATTACKER_NODE, {}).values())),
        "forged_applied": int(sum(max(applied.get(name, 0) - n, 0) for name, n in own.items())),
        "rejected": int(gw.get("drops_crc", 0) + gw.get("drops_counter", 0) + gw.get("auth_failures", 0)
                        + gw.get("replays", 0)),
        "alarms": kinds,
        "first_alarm_s": min((a["t_s"] for a in sec["alarms"]), default=None),
        "safe_states": sum(1 for c in sec["safe_states"] if c["entered"]),
        "violations": int(s["constraints"]["violations"]),
        "min_spacing_m": float(s["constraints"]["min_spacing_m"]),
        "load_pct": float(sec["cost"]["load_pct"]),
        "load_pct_plain": float(sec["cost"]["load_pct_plain"]),
    }
