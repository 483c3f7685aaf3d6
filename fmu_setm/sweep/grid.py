"""A sweep's points: `--set KEY=...` axes, seeds, zipped groups, each point a scenario
validated before anything runs.

A key is a dotted path into the scenario's TOML as the scenario's own errors name it:
`controller.k2_per_s`, `trigger.delta2`, `duration_s`, `vehicles[2].mass_kg` (0-based,
like `vehicles[2]` in an error line: the third [[vehicles]] entry, AV3),
`vehicles[1].initial_deviation_m[0]` (one entry of an array). Only scalars are swept:
a number, a string, true/false.

Values: `V1,V2,...` (each read as an integer, a number, true/false or a string, quotes
optional) or `START:STOP:STEP`, STOP included when the steps reach it (decimal
arithmetic: `0.1:0.9:0.2` is 0.1, 0.3, 0.5, 0.7, 0.9 exactly). Several axes are crossed;
a zipped group pairs its axes value by value (equal lengths). Seeds (`--seeds 1-20`,
`1,3,5`, `1-5,9`) are crossed with every point and set the scenario's top-level `seed`.

A point is keyed by a hash of its resolved scenario (every field after validation), so
the same run is found again whatever the command that made it (resume).
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
import re
from dataclasses import dataclass, field
from decimal import Decimal, InvalidOperation

from ..errors import InputError
from ..scenario import Scenario, scenario_text
from ..scenario.load import _build, scenario_data

# bump when the hashed form of a scenario changes meaning (old rows are then run again)
POINT_HASH_VERSION = 1
MAX_POINTS = 1_000_000   # a typo such as 0:1000:0.0001 stops here, not in memory

_SEGMENT = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)$")
_INT = re.compile(r"^[+-]?\d+$")


@dataclass(frozen=True)
class Axis:
    """One swept key and its values, in the order given."""
    key: str
    values: tuple


@dataclass(frozen=True)
class Point:
    """One run of the sweep: the swept values (key -> value as the scenario holds it,
    after coercion: 2 for a float key is 2.0), the seed, the scenario's TOML data with
    them applied (plain dicts and lists: what a worker rebuilds the scenario from) and
    the hash of the resolved scenario."""
    index: int
    values: dict
    seed: int
    data: dict
    point_id: str

    def label(self) -> str:
        return ", ".join([f"{k}={v}" for k, v in self.values.items()] + [f"seed={self.seed}"])


@dataclass
class Grid:
    scenario: str                 # the spec given: a built-in name or a TOML path
    name: str                     # the scenario's name
    keys: list[str]
    points: list[Point] = field(default_factory=list)
    seeds: list[int] = field(default_factory=list)
    duration_s: float | None = None
    zipped: list[list[str]] = field(default_factory=list)   # the groups of keys that move together


# ---- parsing the command line's words --------------------------------------------------------

def parse_key(key: str) -> list[tuple[str, list[int]]]:
    """`vehicles[2].mass_kg` -> [("vehicles", [2]), ("mass_kg", [])]."""
    parts = key.split(".")
    out = []
    for part in parts:
        m = _SEGMENT.match(part)
        if not m:
            raise InputError(key, "not a scenario key; write a dotted path such as controller.k2_per_s or "
                                  "vehicles[2].mass_kg")
        out.append((m.group(1), [int(i) for i in re.findall(r"\d+", m.group(2))]))
    return out


def _scalar(text: str):
    t = text.strip()
    if len(t) >= 2 and t[0] == t[-1] and t[0] in "'\"":
        return t[1:-1]
    if t in ("true", "false"):
        return t == "true"
    if _INT.match(t):
        return int(t)
    try:
        v = float(t)
    except ValueError:
        return t
    return v


def _decimal(key: str, text: str) -> Decimal:
    try:
        d = Decimal(text.strip())
    except InvalidOperation:
        raise InputError(key, f"range START:STOP:STEP needs numbers (got {text!r})") from None
    if not d.is_finite():
        raise InputError(key, f"range bounds must be finite (got {text!r})")
    return d


def parse_values(key: str, text: str) -> tuple:
    """The values of `KEY=...`: a list `V1,V2` or a range `START:STOP:STEP`."""
    if not text.strip():
        raise InputError(key, "needs values: KEY=V1,V2,... or KEY=START:STOP:STEP")
    if ":" in text and "," not in text and not text.strip()[0] in "'\"":
        parts = text.split(":")
        if len(parts) != 3:
            raise InputError(key, f"a range is START:STOP:STEP (got {text!r})")
        start, stop, step = (_decimal(key, p) for p in parts)
        if step == 0 or (stop - start) * step < 0:
            raise InputError(key, f"step {step} never gets from {start} to {stop}")
        n = int((stop - start) / step) + 1
        if n > MAX_POINTS:
            raise InputError(key, f"range {text} has {n} values; at most {MAX_POINTS}")
        ints = all(_INT.match(p.strip()) for p in parts)
        return tuple(int(start + i * step) if ints else float(start + i * step) for i in range(n))
    items = text.split(",")
    if any(not s.strip() for s in items):
        raise InputError(key, f"empty value in {text!r}")
    # a value given twice is allowed here (a zipped group repeats values); two points
    # that are the same scenario are refused when the grid is built
    return tuple(_scalar(s) for s in items)


def parse_set(text: str) -> Axis:
    """`KEY=V1,V2` or `KEY=START:STOP:STEP` as an Axis."""
    key, eq, values = text.partition("=")
    key = key.strip()
    if not eq or not key:
        raise InputError("set", f"write KEY=V1,V2,... or KEY=START:STOP:STEP (got {text!r})")
    parse_key(key)
    if key == "seed":
        raise InputError("seed", "sweep seeds with --seeds, not --set")
    return Axis(key, parse_values(key, values))


def parse_seeds(text: str) -> list[int]:
    """`1-20`, `1,3,5`, `1-5,9`: the seeds, in the order given, each once."""
    seeds: list[int] = []
    for part in text.split(","):
        p = part.strip()
        m = re.fullmatch(r"(\d+)\s*-\s*(\d+)", p)
        if m:
            a, b = int(m.group(1)), int(m.group(2))
            if b < a:
                raise InputError("seeds", f"range {p} runs backwards; write LOW-HIGH")
            if b - a >= MAX_POINTS:
                raise InputError("seeds", f"range {p} has {b - a + 1} seeds; at most {MAX_POINTS}")
            seeds.extend(range(a, b + 1))
        elif _INT.match(p):
            seeds.append(int(p))
        else:
            raise InputError("seeds", f"write a range or a list of integers, e.g. 1-20 or 1,3,5 (got {p!r})")
    if len(set(seeds)) != len(seeds):
        raise InputError("seeds", f"lists a seed twice ({text})")
    return seeds


# ---- the grid ----------------------------------------------------------------------------------

def combos(axes: list[Axis], zip_groups: list[list[str]] | None = None) -> list[dict]:
    """Every combination of the axes: crossed, except that the axes of one zipped group
    move together. zip_groups: lists of keys; [["*"]] zips every axis."""
    by_key = {a.key: a for a in axes}
    groups: list[list[str]] = []
    seen: set[str] = set()
    for g in zip_groups or []:
        keys = list(by_key) if g == ["*"] else g
        for k in keys:
            if k not in by_key:
                raise InputError("zip", f"{k} is not a --set key (keys: {', '.join(by_key) or 'none'})")
            if k in seen:
                raise InputError("zip", f"{k} is in two zipped groups")
            seen.add(k)
        if len(keys) < 2:
            continue
        lengths = {k: len(by_key[k].values) for k in keys}
        if len(set(lengths.values())) != 1:
            listed = ", ".join(f"{k} has {n}" for k, n in lengths.items())
            raise InputError("zip", f"zipped keys need as many values each ({listed})")
        groups.append(keys)
    grouped = {k for g in groups for k in g}
    # the order of --set, a zipped group where its first key stands
    units: list[list[str]] = []
    for a in axes:
        g = next((g for g in groups if g[0] == a.key), None)
        if g is not None:
            units.append(g)
        elif a.key not in grouped:
            units.append([a.key])
    choices = [[{k: by_key[k].values[i] for k in unit} for i in range(len(by_key[unit[0]].values))]
               for unit in units]
    total = 1
    for c in choices:
        total *= len(c)
    if total > MAX_POINTS:
        raise InputError("set", f"the grid has {total} points; at most {MAX_POINTS}")
    out = []
    for pick in itertools.product(*choices):
        point: dict = {}
        for part in pick:
            point.update(part)
        out.append({a.key: point[a.key] for a in axes})
    return out


def set_in(data: dict, key: str, value) -> None:
    """Put `value` at the dotted `key` of the TOML data (tables made as needed)."""
    node = data
    segments = parse_key(key)
    for n, (name, indices) in enumerate(segments):
        last = n == len(segments) - 1
        if not isinstance(node, dict):
            raise InputError(key, "not a scenario key: the path goes through a value")
        if indices:
            if name not in node:
                what = "[layout] draws the vehicles; sweep layout.* keys" if name == "vehicles" and "layout" in data \
                    else "the scenario does not give it"
                raise InputError(key, f"no array {name} to index ({what})")
            node = node[name]
            for j, i in enumerate(indices):
                if not isinstance(node, list):
                    raise InputError(key, f"{name} is not an array")
                if i >= len(node):
                    raise InputError(key, f"index {i} out of range: {name} has {len(node)} entries (0-based)")
                if last and j == len(indices) - 1:
                    if isinstance(node[i], (dict, list)):
                        raise InputError(key, "not a scalar (a table or an array); sweep one of its keys")
                    node[i] = value
                    return
                node = node[i]
        elif last:
            if isinstance(node.get(name), (dict, list)):
                raise InputError(key, "not a scalar (a table or an array); sweep one of its keys or entries")
            node[name] = value
        else:
            node = node.setdefault(name, {})


def get_in(sc, key: str):
    """The value at the dotted key of a built Scenario (after coercion)."""
    obj = sc
    for name, indices in parse_key(key):
        obj = getattr(obj, name)
        for i in indices:
            obj = obj[i]
    return obj


def scenario_from_data(data: dict) -> Scenario:
    """A Scenario from TOML data, checked by the same rules as a file."""
    sc = _build(Scenario, data, "")
    sc.validate()
    return sc


def point_hash(sc: Scenario) -> str:
    """16 hex digits of SHA-256 over the resolved scenario."""
    blob = json.dumps({"v": POINT_HASH_VERSION, "scenario": dataclasses.asdict(sc)}, sort_keys=True,
                      default=repr, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def base_data(spec: str) -> tuple[dict, str]:
    """The TOML data of a scenario (a built-in name or a file) and its source name."""
    text, source = scenario_text(spec)
    return scenario_data(text, source), source


def build_grid(scenario: str, sets: list[str] | list[Axis] = (), *, seeds: list[int] | str | None = None,
               zip_groups: list[list[str]] | None = None, duration_s: float | None = None) -> Grid:
    """Every point of the sweep, each validated as a scenario; the first bad one raises
    InputError naming its key, the rule and the point."""
    axes = [parse_set(s) if isinstance(s, str) else s for s in sets]
    keys = [a.key for a in axes]
    if len(set(keys)) != len(keys):
        dup = next(k for k in keys if keys.count(k) > 1)
        raise InputError(dup, "given twice with --set; list every value in one --set")
    if duration_s is not None and "duration_s" in keys:
        raise InputError("duration_s", "give it with --set or with --duration, not both")
    if isinstance(seeds, str):
        seeds = parse_seeds(seeds)
    data0, _source = base_data(scenario)
    if duration_s is not None:
        data0["duration_s"] = duration_s
    base_seed = data0.get("seed", Scenario.seed)
    seed_list = list(seeds) if seeds else [base_seed]
    grid = Grid(scenario=str(scenario), name=str(data0.get("name", Scenario.name)), keys=keys,
                seeds=seed_list, duration_s=duration_s)
    seen: dict[str, Point] = {}
    all_values = combos(axes, zip_groups)
    grid.zipped = [g for g in (list(keys) if z == ["*"] else list(z) for z in (zip_groups or [])) if len(g) > 1]
    for values in all_values:
        for seed in seed_list:
            data = copy.deepcopy(data0)
            for k, v in values.items():
                set_in(data, k, v)
            data["seed"] = seed
            where = ", ".join([f"{k}={v}" for k, v in values.items()] + [f"seed={seed}"])
            try:
                sc = scenario_from_data(copy.deepcopy(data))
            except InputError as exc:
                raise InputError(exc.key, f"{exc.rule} (at point {where})") from None
            resolved = {k: get_in(sc, k) for k in keys}
            pid = point_hash(sc)
            if pid in seen:
                raise InputError(keys[0] if keys else "seeds",
                                 f"points {seen[pid].label()} and {where} are the same scenario")
            p = Point(index=len(grid.points), values=resolved, seed=seed, data=data, point_id=pid)
            seen[pid] = p
            grid.points.append(p)
    return grid
