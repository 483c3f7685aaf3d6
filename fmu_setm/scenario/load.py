"""Loading scenarios: the built-in ones by name, any other from a TOML file, with every
key checked against the dataclasses of scenario.model."""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from importlib import resources
from pathlib import Path

from ..errors import InputError
from .model import Scenario

BUILTIN = ("paper", "paper-published", "platoon16", "platoon32", "platoon64")
# the stress scenarios: the paper's with one thing made to bind (fmu-setm stress runs
# them, with the paper under each trigger rule and the big platoons)
STRESS = ("stress-vx", "stress-vy", "stress-cutin", "stress-catchup", "stress-mass")
BUILTIN += STRESS
# the fault campaigns: each row of the faults-and-attacks table as a [[faults]] list on
# the paper's scenario (fmu-setm compare --security runs one under every mode)
FAULTS = ("fault-forge-cmd", "fault-forge-cmd-secoc", "fault-spoof-state", "fault-spoof-state-secoc",
          "fault-replay", "fault-replay-secoc", "fault-wrong-counter", "fault-wrong-counter-secoc",
          "fault-loss20", "fault-loss50", "fault-babble", "fault-ecu-dead", "fault-forge-pulse", "fault-forge-alarm")
BUILTIN += FAULTS


def builtin_path(name: str):
    return resources.files("fmu_setm.scenario") / "builtin" / f"{name}.toml"


def load_scenario(spec: str | Path) -> Scenario:
    """A built-in name ('paper') or a path to a TOML file. A relative [security].key_file
    of a file is made absolute against the file's folder, so the keys are found whatever
    the working directory (a built-in's stays relative to the working directory)."""
    sc = parse_scenario(*scenario_text(spec))
    key_file = sc.security.key_file
    if key_file and str(spec) not in BUILTIN and not Path(key_file).is_absolute():
        folder = Path(spec).resolve().parent
        sc = dataclasses.replace(sc, security=dataclasses.replace(sc.security, key_file=str(folder / key_file)))
    return sc


def unchecked_scenario(spec: str | Path) -> Scenario:
    """The Scenario of a built-in name or a TOML file as written, every key's type
    checked and every key left out at its default, but not validated: a [layout] not
    yet expanded, edges, directed and pinned as given (fmu-setm scenario show prints it)."""
    return _build(Scenario, scenario_data(*scenario_text(spec)), "")


def scenario_text(spec: str | Path) -> tuple[str, str]:
    """(TOML text, source name) of a built-in name or a TOML file."""
    spec_str = str(spec)
    if spec_str in BUILTIN:
        return builtin_path(spec_str).read_text(encoding="utf-8"), spec_str
    path = Path(spec_str)
    if not path.is_file():
        raise InputError(spec_str, f"no such scenario file; give a TOML file or one of: {', '.join(BUILTIN)}")
    try:
        return path.read_text(encoding="utf-8"), path.name
    except UnicodeDecodeError as exc:
        raise InputError(spec_str, f"not UTF-8 text ({exc.reason} at byte {exc.start}); "
                                   "save the scenario as UTF-8 TOML") from None
    except OSError as exc:
        raise InputError(spec_str, f"cannot read it ({exc.strerror})") from None


def parse_scenario(text: str, source: str = "scenario") -> Scenario:
    """The Scenario of a scenario's TOML text, every key checked and every rule
    applied, as load_scenario does for a file (InputError names the key and the rule;
    source names the text in a syntax error)."""
    return scenario_of(scenario_data(text, source))


def scenario_data(text: str, source: str = "scenario") -> dict:
    """The tables of a scenario's TOML text, unchecked (scenario_of checks them)."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(source, f"invalid TOML ({exc}); fix the syntax") from None
    except RecursionError:
        # tomllib parses nested arrays and inline tables recursively: a scenario has
        # no value nested deeper than a list of pairs
        raise InputError(source, "invalid TOML: arrays or inline tables nested too deeply for any scenario key; "
                                 "fix the nesting") from None


def scenario_of(data: dict) -> Scenario:
    """The Scenario of a scenario's tables (as TOML gives them), every key checked."""
    sc = _build(Scenario, data, "")
    sc.validate()
    return sc


def _build(cls, data, prefix: str):
    if not isinstance(data, dict):
        raise InputError(prefix.rstrip(".") or "scenario", "must be a table")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for key in data:
        if key not in names:
            raise InputError(prefix + key, f"unknown key; known keys here: {', '.join(sorted(names))}")
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name in data:
            kwargs[f.name] = _coerce(hints[f.name], data[f.name], prefix + f.name)
    return cls(**kwargs)


_KINDS = {bool: "true or false", int: "an integer", float: "a number", str: "a string", list: "an array"}


def _coerce(tp, value, key: str):
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        # X | None: TOML has no null, a key present is an X; X | Y: the one that fits
        arms = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(arms) == 1:
            return _coerce(arms[0], value, key)
        for arm in arms:
            if isinstance(value, typing.get_origin(arm) or arm) and not (isinstance(value, bool) and arm is not bool):
                return _coerce(arm, value, key)
        raise InputError(key, "must be " + " or ".join(_KINDS[typing.get_origin(a) or a] for a in arms))
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, key + ".")
    if origin is list:
        (item,) = typing.get_args(tp)
        if not isinstance(value, list):
            raise InputError(key, "must be an array")
        if dataclasses.is_dataclass(item):
            return [_build(item, v, f"{key}[{i}].") for i, v in enumerate(value)]
        return [_coerce(item, v, f"{key}[{i}]") for i, v in enumerate(value)]
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(key, "must be a number")
        if not math.isfinite(value):
            raise InputError(key, "must be finite")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(key, "must be an integer")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise InputError(key, "must be a string")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise InputError(key, "must be true or false")
        return value
    raise TypeError(f"unsupported config type {tp}")  # a programming error, not input


def with_trigger_mode(sc: Scenario, mode: str, **overrides) -> Scenario:
    return dataclasses.replace(sc, trigger=dataclasses.replace(sc.trigger, mode=mode, **overrides))
