"""The scenario file's reference (docs/scenario.md), its JSON Schema
(docs/schemas/scenario.schema.json) and a scenario as TOML with every key: all made from
the dataclasses of scenario.model and what key() says of each field, so none of them can
leave a key out or give another default than the loader's."""

from __future__ import annotations

import dataclasses
import json
import math
import re
import textwrap
import types
import typing
from dataclasses import dataclass

from .model import PAPER_EDGES, Scenario

WIDTH = 100
SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"


@dataclass(frozen=True)
class Key:
    """One key of a table: its field and what key() says of it."""
    table: str            # "" (top level), "trigger", "controller.rbf", "vehicles", ...
    name: str
    type: object          # the annotation, resolved
    default: object       # what a file without the key gets (None: unset)
    unit: str
    meaning: str
    limits: str
    choices: tuple
    length: int | None

    @property
    def path(self) -> str:
        return f"{self.table}.{self.name}" if self.table else self.name


@dataclass(frozen=True)
class Table:
    """One TOML table of a scenario file (or the top level, path "")."""
    path: str
    cls: type
    array: bool           # an array of tables: [[vehicles]], [[faults]]
    optional: bool        # absent unless given: [layout]
    meaning: str
    keys: tuple[Key, ...]

    @property
    def header(self) -> str:
        if not self.path:
            return "top level"
        return f"[[{self.path}]]" if self.array else f"[{self.path}]"


def _section_class(tp):
    """(dataclass, array, optional) of a field that is a table, else None."""
    optional = False
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        arms = [a for a in typing.get_args(tp) if a is not type(None)]
        optional = len(arms) < len(typing.get_args(tp))
        if len(arms) != 1:
            return None
        tp = arms[0]
    if dataclasses.is_dataclass(tp):
        return tp, False, optional
    if typing.get_origin(tp) is list and dataclasses.is_dataclass(typing.get_args(tp)[0]):
        return typing.get_args(tp)[0], True, optional
    return None


def _default(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        return f.default
    return f.default_factory()


def tables(cls=Scenario, path: str = "", array: bool = False, optional: bool = False,
           meaning: str = "") -> list[Table]:
    """Every table of a scenario file, in the order of the dataclass fields: a table's
    own keys first, then its sub-tables."""
    hints = typing.get_type_hints(cls)
    keys, subs = [], []
    for f in dataclasses.fields(cls):
        section = _section_class(hints[f.name])
        sub_path = f"{path}.{f.name}" if path else f.name
        if section is not None:
            sub_cls, sub_array, sub_optional = section
            subs += tables(sub_cls, sub_path, sub_array, sub_optional, f.metadata.get("meaning", ""))
            continue
        m = f.metadata
        keys.append(Key(path, f.name, hints[f.name], _default(f), m.get("unit", ""), m.get("meaning", ""),
                        m.get("limits", ""), tuple(m.get("choices", ())), m.get("length")))
    return [Table(path, cls, array, optional, meaning, tuple(keys))] + subs


def undocumented(cls=Scenario) -> list[str]:
    """The fields of cls and of every dataclass under it without a unit or a meaning, or
    with limits that are no interval: what key() must be given."""
    out = []
    for t in tables(cls):
        for f in dataclasses.fields(t.cls):
            m = f.metadata
            where = f"{t.cls.__name__}.{f.name}"
            if not m.get("unit") or not str(m.get("meaning", "")).strip():
                out.append(where)
            elif m.get("limits") and parse_limits(m["limits"]) is None:
                out.append(f"{where} (limits {m['limits']!r})")
    return out


# ---- limits -----------------------------------------------------------------------------------

_INTERVAL = re.compile(r"^([\[(])\s*([^,\s]+)\s*,\s*([^,\s]+)\s*([\])])$")


def _number(text: str):
    value = float(text)
    return int(value) if value.is_integer() and re.fullmatch(r"-?\d+", text) else value


def parse_limits(limits: str) -> dict | None:
    """The JSON Schema bounds of an interval "(0, inf)", "[1, 14]", "[0.001, 2.048)"; {}
    for none, None for text that is no interval."""
    if not limits:
        return {}
    m = _INTERVAL.match(limits)
    if not m:
        return None
    lo_bracket, lo, hi, hi_bracket = m.groups()
    try:
        lo_v, hi_v = _number(lo), _number(hi)
    except ValueError:
        return None
    out = {}
    if not math.isinf(lo_v):
        out["minimum" if lo_bracket == "[" else "exclusiveMinimum"] = lo_v
    if not math.isinf(hi_v):
        out["maximum" if hi_bracket == "]" else "exclusiveMaximum"] = hi_v
    return out


def limits_text(limits: str) -> str:
    """An interval as a reader says it: "> 0", ">= 0", "< 0", or the interval itself."""
    bounds = parse_limits(limits) or {}
    lo = [(k, v) for k, v in bounds.items() if "inimum" in k]
    hi = [(k, v) for k, v in bounds.items() if "aximum" in k]
    if lo and not hi:
        return (">= " if lo[0][0] == "minimum" else "> ") + f"{lo[0][1]:g}"
    if hi and not lo:
        return ("<= " if hi[0][0] == "maximum" else "< ") + f"{hi[0][1]:g}"
    return limits


def _within(key: Key, value) -> bool:
    """Whether a value satisfies the key's own choices and limits (not its type)."""
    if isinstance(value, list):
        return all(_within(key, v) for v in value)
    if isinstance(value, str):
        return not key.choices or value in key.choices
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        b = parse_limits(key.limits) or {}
        return (value >= b.get("minimum", -math.inf) and value > b.get("exclusiveMinimum", -math.inf)
                and value <= b.get("maximum", math.inf) and value < b.get("exclusiveMaximum", math.inf))
    return True


def required(key: Key) -> bool:
    """A key whose default the loader refuses must be given ([[faults]] kind, [layout]
    per_lane)."""
    return key.default is not None and not _within(key, key.default)


# ---- the JSON Schema ---------------------------------------------------------------------------

def _type_schema(tp, key: Key, depth: int = 0) -> dict:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        # X | None: TOML has no null, a key present is an X
        arms = [_type_schema(a, key, depth) for a in typing.get_args(tp) if a is not type(None)]
        return arms[0] if len(arms) == 1 else {"anyOf": arms}
    if origin is list:
        (item,) = typing.get_args(tp)
        out = {"type": "array", "items": _type_schema(item, key, depth + 1)}
        if key.length is not None and typing.get_origin(item) is not list:
            out |= {"minItems": key.length, "maxItems": key.length}
        return out
    if tp is bool:
        return {"type": "boolean"}
    if tp is str:
        return {"type": "string", "enum": list(key.choices)} if key.choices else {"type": "string"}
    if tp in (int, float):
        return {"type": "integer" if tp is int else "number"} | parse_limits(key.limits)
    raise TypeError(f"{key.path}: no schema for {tp}")   # a programming error


def _description(key: Key) -> str:
    unit = f" [{key.unit}]" if key.unit != "-" else ""
    return key.meaning + unit


def _json_default(value):
    return [list(v) if isinstance(v, tuple) else v for v in value] if isinstance(value, (list, tuple)) else value


def _parent(path: str) -> str:
    return path.rsplit(".", 1)[0] if "." in path else ""


def _table_schema(t: Table, every: list[Table]) -> dict:
    props = {}
    for k in t.keys:
        s = {"description": _description(k)} | _type_schema(k.type, k)
        if k.default is not None and not required(k):
            s["default"] = _json_default(k.default)
        props[k.name] = s
    for c in every:
        if not c.path or _parent(c.path) != t.path:
            continue
        sub = {"description": c.meaning} | _table_schema(c, every)
        props[c.path.rsplit(".", 1)[-1]] = {"description": c.meaning, "type": "array", "items": sub} \
            if c.array else sub
    out = {"type": "object", "properties": props, "additionalProperties": False}
    need = [k.name for k in t.keys if required(k)]
    if need:
        out["required"] = need
    return out


def scenario_schema() -> dict:
    """The JSON Schema (draft 2020-12) of a scenario's TOML file: every table and key,
    its type, limits, choices and default; unknown keys are refused, as the loader does.
    The rules that join keys (delta1 < delta2, edges against the vehicles) are the
    loader's alone: `fmu-setm scenario check` applies them."""
    every = tables()
    return {"$schema": SCHEMA_DIALECT, "title": "fmu-setm scenario",
            "description": "A scenario file of fmu-setm (TOML). Every key may be left out: it then has "
                           "its default. docs/scenario.md describes every key.",
            **_table_schema(every[0], every)}


def schema_json(schema: dict) -> str:
    return json.dumps(schema, indent=2) + "\n"


# ---- docs/scenario.md --------------------------------------------------------------------------

def type_text(tp, length: int | None = None) -> str:
    """A key's type as the TOML file gives it: "number", "array of 2 numbers", ..."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(type_text(a, length) for a in typing.get_args(tp) if a is not type(None))
    if origin is list:
        (item,) = typing.get_args(tp)
        inner = type_text(item, length)
        n = f"{length} " if length is not None and typing.get_origin(item) is not list else ""
        return f"array of {n}{_plural(inner)}"
    return {bool: "boolean", str: "string", int: "integer", float: "number"}[tp]


def _plural(text: str) -> str:
    if text.startswith("array of "):
        return "arrays of " + text[len("array of "):]
    return text + "s"


def toml_value(value) -> str:
    """A value as TOML writes it (the types a scenario has)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        if math.isnan(value):
            return "nan"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)   # a JSON string is a TOML basic string
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML for {value!r}")


def _default_text(k: Key) -> str:
    if required(k):
        return "none, required"
    if k.default is None:
        return "unset"
    return f"`{toml_value(k.default)}`"


def _range_text(k: Key) -> str:
    parts = []
    if k.choices:
        parts.append("one of " + ", ".join(f"`{json.dumps(c)}`" for c in k.choices))
    if k.limits:
        parts.append(("each " if _is_array(k.type) else "") + limits_text(k.limits))
    return "; ".join(parts)


def _is_array(tp) -> bool:
    """Whether a key's value is (or may be) an array: its limits hold for each number."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return any(_is_array(a) for a in typing.get_args(tp))
    return typing.get_origin(tp) is list


def _wrap(text: str, first: str = "", rest: str = "") -> list[str]:
    return textwrap.wrap(text, WIDTH, initial_indent=first, subsequent_indent=rest,
                         break_on_hyphens=False, break_long_words=False)


def _doc_paragraphs(cls) -> list[str]:
    doc = cls.__doc__ or ""
    if doc.startswith(cls.__name__ + "("):    # the one dataclass writes when there is none
        return []
    return [" ".join(p.split()) for p in textwrap.dedent(doc).strip().split("\n\n") if p.strip()]


PREAMBLE = f"""\
# Scenario reference

A scenario is a TOML file (or a built-in name: `fmu-setm scenario list`). Every key may
be left out and then has the default below; a key the reference does not list is refused,
and so is a value of the wrong type or outside its range. `fmu-setm scenario check FILE`
applies every rule a run does, `fmu-setm scenario show paper` prints the paper's scenario
with every key, and docs/schemas/scenario.schema.json is this reference as a JSON Schema
(draft 2020-12) for editors that check TOML against one: `fmu-setm scenario schema >
scenario.schema.json` writes it, and Taplo (the TOML language server of Even Better TOML)
completes and checks a file whose first line is `#:schema ./scenario.schema.json`. The
rules that join keys (delta1 below delta2, the edges against the vehicles) are the
loader's alone.

This file is generated from the dataclasses of fmu_setm/scenario/model.py
(`fmu-setm scenario reference --write docs`); edit those, not this.

## Defaults a new file gets

The defaults are the paper's method as published (`paper-published`), not the choices of
the `paper` scenario, and some of them are seldom what a scenario of its own wants:

- `[trigger] baseline_period_s = 0.001`: the second reduction a run reports is against a
  periodic controller at 1 kHz, the same as the first. Give the period of the cheapest
  periodic controller that runs on your bus (`fmu-setm compare FILE --find-baseline`
  finds it; the paper's is 0.2 s).
- `[[vehicles]] initial_deviation_m = [0.0, 0.0]` and `initial_speed_deviation_mps =
  [0.0, 0.0]` (and `[layout] deviation_m`, `speed_deviation_mps`): every vehicle starts
  exactly on its slot at the reference speed, so the formation has nothing to correct.
  The paper's followers start 2 to 3 m off their slots.
- `[formation] edges` unset with `topology = "edges"`: the paper's square
  {[list(e) for e in PAPER_EDGES]}, which needs four vehicles; give edges or a topology.
- `[trigger] mode = "switched"`, `states = "with-events"`, `[controller.rbf] gamma = 2.0`,
  `signal = "mapped"`, `[constraints] at_actuator = false`: the published method;
  `paper` runs the dynamic rule, state frames on drift, the velocity learning signal and
  the filter at the actuator.
- `[security] mode = "e2e"`: counter and CRC only, no authentication; `secoc` needs a
  `key_file` (`fmu-setm keys generate FILE --out keys.json`).

Units: s seconds, m metres, m/s, m/s^2, kg, N, Hz, bit/s; "-" is a number without a unit
(or a string or boolean). Ranges are intervals: `[a, b]` includes both ends, `(a, b)`
neither; "each" applies to every number of an array.
"""


def scenario_markdown() -> str:
    """docs/scenario.md: every table and key with its type, unit, default, range and
    meaning."""
    lines = PREAMBLE.rstrip("\n").split("\n")
    for t in tables():
        lines += ["", f"## {'Top-level keys' if not t.path else t.header}", ""]
        # the class's docstring where it has one (what validate() leaves is the code's)
        paragraphs = [p for p in _doc_paragraphs(t.cls) if "validate()" not in p]
        intro = "" if paragraphs or not t.meaning else t.meaning[:1].upper() + t.meaning[1:] + "."
        if t.array:
            intro += " An array of tables: one [[" + t.path + "]] per entry, each with these keys."
        if t.optional:
            intro += " Absent unless given."
        paragraphs = ([intro.strip()] if intro.strip() else []) + paragraphs
        for p in paragraphs:
            lines += _wrap(p) + [""]
        for k in t.keys:
            facts = [type_text(k.type, k.length)]
            if k.unit != "-":
                facts.append(k.unit)
            r = _range_text(k)
            if r:
                facts.append(r)
            head = f"- `{k.name}` = {_default_text(k)} ({', '.join(facts)}):"
            lines += _wrap(f"{head} {k.meaning}", rest="  ")
    return "\n".join(lines).rstrip("\n") + "\n"


# ---- a scenario as TOML ------------------------------------------------------------------------

def _comment(k: Key) -> list[str]:
    facts = [f for f in ((k.unit if k.unit != "-" else ""), _range_text(k).replace("`", "")) if f]
    return _wrap(k.meaning + (f" [{'; '.join(facts)}]" if facts else ""), "# ", "# ")


def _value_at(sc, path: str):
    obj = sc
    for part in path.split(".") if path else ():
        obj = getattr(obj, part)
    return obj


def scenario_toml(sc: Scenario, comments: bool = True) -> str:
    """The scenario as a TOML file with every key of every table, defaults included
    (unset keys as a comment), each key after a comment of its meaning, unit and range
    (comments=True; in [[vehicles]] and [[faults]] for the first entry only). A
    scenario with a [layout] gives the layout, not the vehicles it expands into.
    parse_scenario of the text is the scenario again."""
    lines = []
    for t in tables():
        objs = _value_at(sc, t.path)
        if t.path == "vehicles" and sc.layout is not None:
            continue
        if objs is None:
            continue
        for n, obj in enumerate(objs if t.array else [objs]):
            if t.path:
                lines += ["", f"[[{t.path}]]" if t.array else f"[{t.path}]"]
            for k in t.keys:
                if comments and n == 0:
                    lines += _comment(k)
                value = getattr(obj, k.name)
                lines.append(f"# {k.name}: unset" if value is None else f"{k.name} = {toml_value(value)}")
    return "\n".join(lines).lstrip("\n") + "\n"
