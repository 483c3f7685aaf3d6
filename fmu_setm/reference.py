"""The generated references in docs/: the scenario reference and schema
(fmu_setm.scenario.reference), the JSON Schema of summary.json (from the TypedDicts of
results.summary) and the library reference (from the public functions' signatures and
docstrings). tests/test_reference.py fails when a committed one differs from these."""

from __future__ import annotations

import dataclasses
import inspect
import re
import textwrap
import types
import typing
from pathlib import Path

from .scenario.reference import SCHEMA_DIALECT, WIDTH, scenario_markdown, scenario_schema, schema_json

# ---- summary.json's schema -------------------------------------------------------------------


def _is_typeddict(tp) -> bool:
    return isinstance(tp, type) and issubclass(tp, dict) and hasattr(tp, "__required_keys__")


def _json_type(tp, defs: dict) -> dict:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        arms = [_json_type(a, defs) for a in typing.get_args(tp) if a is not type(None)]
        # a float is "number or null" already (see below)
        nullable = type(None) in typing.get_args(tp) and not any(a.get("type") == ["number", "null"]
                                                                for a in arms)
        if len(arms) == 1:
            arm = arms[0]
            return {"anyOf": [arm, {"type": "null"}]} if nullable else arm
        return {"anyOf": arms + ([{"type": "null"}] if nullable else [])}
    if origin is list:
        return {"type": "array", "items": _json_type(typing.get_args(tp)[0], defs)}
    if origin is dict:
        return {"type": "object", "additionalProperties": _json_type(typing.get_args(tp)[1], defs)}
    if _is_typeddict(tp):
        name = tp.__name__
        if name not in defs:
            defs[name] = {}        # a placeholder while its own keys are made
            defs[name] = _typeddict_schema(tp, defs)
        return {"$ref": f"#/$defs/{name}"}
    if tp is bool:
        return {"type": "boolean"}
    if tp is int:
        return {"type": "integer"}
    if tp is float:
        # summary.json writes a float that is not finite (a settling time never reached)
        # as null
        return {"type": ["number", "null"]}
    if tp is str:
        return {"type": "string"}
    raise TypeError(f"no schema for {tp}")   # a programming error


def _typeddict_schema(td, defs: dict) -> dict:
    hints = typing.get_type_hints(td)
    props = {name: _json_type(tp, defs) for name, tp in hints.items()}
    out = {"type": "object"}
    doc = inspect.getdoc(td)
    if doc and not doc.startswith(td.__name__ + "("):
        out["description"] = " ".join(doc.split())
    out |= {"properties": props, "additionalProperties": False}
    need = sorted(td.__required_keys__, key=list(hints).index)
    if need:
        out["required"] = need
    return out


def summary_schema() -> dict:
    """The JSON Schema (draft 2020-12) of a run's summary.json, from the TypedDicts of
    results.summary (Summary and what it holds): every key that summarize() always
    writes is required, and no object has keys its TypedDict does not list, so a key
    renamed or removed on either side fails validation."""
    from .results.summary import Summary
    defs: dict = {}
    top = _typeddict_schema(Summary, defs)
    return {"$schema": SCHEMA_DIALECT, "title": "fmu-setm summary.json", **top,
            "$defs": dict(sorted(defs.items()))}


# ---- docs/library.md -----------------------------------------------------------------------------

# (module, name, what the reference calls it): the public API, in the order it is read
FUNCTIONS = (
    ("fmu_setm", "run", "fmu_setm.run"),
    ("fmu_setm", "compare", "fmu_setm.compare"),
    ("fmu_setm.api", "compare_security", "fmu_setm.api.compare_security"),
    ("fmu_setm.api", "find_baseline", "fmu_setm.api.find_baseline"),
    ("fmu_setm.api", "check", "fmu_setm.api.check"),
    ("fmu_setm.api", "rig", "fmu_setm.api.rig"),
    ("fmu_setm.api", "ecu", "fmu_setm.api.ecu"),
    ("fmu_setm", "load_scenario", "fmu_setm.load_scenario"),
    ("fmu_setm.scenario", "parse_scenario", "fmu_setm.scenario.parse_scenario"),
    ("fmu_setm", "export_system", "fmu_setm.export_system"),
    ("fmu_setm", "simulate_system", "fmu_setm.simulate_system"),
    ("fmu_setm", "read_trace", "fmu_setm.read_trace"),
    ("fmu_setm", "read_runs", "fmu_setm.read_runs"),
)

# what each parameter is, one line: the reference lists every parameter of every
# function with its line (tests/test_reference.py fails on one without, or on a line
# for a parameter that is gone)
_SCENARIO = "a built-in name, a TOML file's path or a Scenario (validated first)"
_FMU_DIR = "the folder of the plant FMU, built there if missing (default: out_dir/fmus)"
_FACTORY = "factory(rule) -> progress(done, total) for each run, or None"
PARAMETERS = {
    "fmu_setm.run": {
        "scenario": _SCENARIO,
        "out_dir": "the output folder (default results/<scenario name>); an old summary.json in it is "
                   "removed first",
        "bus": "\"INTERFACE:CHANNEL\" (socketcan:vcan0, simbus:x, virtual:x); default: the scenario's "
               "[bus], else python-can's configuration, else simbus",
        "trace_every_s": "trace.csv's sample period [s] (default: the scenario's trace_every_s)",
        "figures": "draw the PNG figures (in other processes where there are cores)",
        "fmu_dir": _FMU_DIR,
        "progress": "progress(done, total) after simulation steps, or None",
        "bitrate_bps": "the simulated bus's bitrate [bit/s] instead of [bus].bitrate_bps",
        "realtime": "pace the run to the wall clock at this many times real time (None: as fast as it "
                    "can)",
        "log_epoch_s": "bus.log's stamps are simulation time plus this [s]: a number >= 0, \"now\", "
                       "or None (1e9 s, so runs compare bit for bit); simulated buses only",
        "figures_progress": "progress(done, total) after each figure, or None",
        "on_summary": "on_summary(summary), called once the numbers are known, before the figures",
    },
    "fmu_setm.compare": {
        "scenario": _SCENARIO,
        "out_dir": "the output folder (default results/<scenario name>/compare): compare.json and a "
                   "folder per rule",
        "modes": "the rules to run, some of api.COMPARE_MODES (default: all of them)",
        "fmu_dir": _FMU_DIR,
        "progress_factory": _FACTORY,
        "bitrate_bps": "the simulated bus's bitrate [bit/s] instead of [bus].bitrate_bps",
    },
    "fmu_setm.api.compare_security": {
        "scenario": "a fault campaign: a scenario with [[faults]] (default: fault-forge-cmd)",
        "out_dir": "the output folder (default results/<scenario name>/security): security.json and a "
                   "folder per mode",
        "modes": "the [security] modes to run it under, some of none, e2e, secoc",
        "fmu_dir": _FMU_DIR,
        "progress_factory": "factory(mode) -> progress(done, total) for each run, or None",
    },
    "fmu_setm.api.find_baseline": {
        "scenario": _SCENARIO,
        "out_dir": "the output folder (default results/<scenario name>/baseline): baseline.json and a "
                   "folder per period",
        "periods": "the periods of the periodic rule to try [s]",
        "fmu_dir": _FMU_DIR,
        "progress_factory": "factory(period_s) -> progress(done, total) for each run, or None",
        "bitrate_bps": "the simulated bus's bitrate [bit/s] instead of [bus].bitrate_bps",
    },
    "fmu_setm.api.check": {
        "scenario": _SCENARIO,
        "bus": "the bus the run would use, as run()'s bus",
        "bitrate_bps": "the bitrate the run would use, as run()'s bitrate_bps",
    },
    "fmu_setm.api.rig": {
        "scenario": _SCENARIO,
        "out_dir": "the output folder (default results/<scenario name>/rig)",
        "bus": "the formation bus the ECUs are on, \"INTERFACE:CHANNEL\" (required)",
        "sensor_bus": "the bus of the clock and sensor frames (default: the formation bus)",
        "speed": "pace the run at this many times real time",
        "fmu_dir": _FMU_DIR,
        "command_timeout_s": "an actuator's safe state after this long without a command [s] (default: "
                             "[bus].command_timeout_s)",
        "start_delay_s": "the wait after every ECU is heard, before the clock starts [s]",
        "start_timeout_s": "how long to wait for the ECUs before starting without the missing ones [s]",
        "drop": "(frame_id, from_s, to_s) windows in which the gateway loses that frame",
        "log": "where the rig's progress lines go (a text stream; default sys.stderr)",
        "ecu_reports": "a folder the ECUs write their reports to (ecu_N.json), joined to the summary",
        "report_wait_s": "how long to wait for those reports after the run [s]",
    },
    "fmu_setm.api.ecu": {
        "scenario": _SCENARIO,
        "vehicle": "the 1-based vehicle whose ECU this is",
        "bus": "the formation bus, \"INTERFACE:CHANNEL\" (required)",
        "sensor_bus": "the bus of the rig's clock and sensor frames (default: the formation bus)",
        "report": "a JSON file to write the ECU's report to (its counts, alarms, degraded neighbours)",
        "log": "where the ECU's progress lines go (a text stream; default sys.stderr)",
        "stop": "stop(t_s) -> True ends the ECU early (asked at every frame), or None",
    },
    "fmu_setm.load_scenario": {
        "spec": "a built-in name (paper) or a TOML file's path",
    },
    "fmu_setm.scenario.parse_scenario": {
        "text": "a scenario's TOML text",
        "source": "the name an error gives the text (a file's name)",
    },
    "fmu_setm.export_system": {
        "scenario": "a built-in name or a TOML file's path",
        "out_dir": "the folder to write into",
        "cross_check": "also run the scenario and write the cross-check reference results",
        "progress": "progress(done, total) of the cross-check run, or None",
        "fmi": "2: FMI 2.0 FMUs; 3: the FMI 3.0 FMUs too, into out_dir/fmi3",
    },
    "fmu_setm.simulate_system": {
        "ssp_path": "the .ssp file (fmu_setm.export_system writes one)",
        "stop_time_s": "when to stop [s] (default: the SSD's default experiment)",
        "step_s": "the communication step [s] (default: the SSD's base step)",
        "order": "\"gauss-seidel\" (each component sees the outputs of those before it in this "
                 "step) or \"jacobi\" (all see the last step's)",
        "parameters": "{\"Component.name\": value} set on top of the SSD's parameter values",
        "record": "the \"Component.variable\" outputs to keep (default: all)",
        "progress": "progress(done, total) after communication steps, or None",
    },
    "fmu_setm.read_trace": {
        "path": "the path of a trace.csv (fmu_setm.run writes one into its output folder)",
        "layout": "\"wide\" (columns component, variable) or \"long\" (a row per time and component)",
    },
    "fmu_setm.read_runs": {
        "sweep_dir": "a sweep's output folder (its runs.parquet)",
    },
}
# the types those return: dataclasses (fields) and TypedDicts (keys)
RESULT_TYPES = (
    ("fmu_setm.results.summary", "Summary"),
    ("fmu_setm.results.compare", "Comparison"),
    ("fmu_setm.results.compare", "Headline"),
    ("fmu_setm.results.baseline", "BaselineSearch"),
    ("fmu_setm.fmi.export", "Export"),
    ("fmu_setm.fmi.fmi2.master", "SystemResult"),
)


def public_functions() -> list[tuple[str, object]]:
    """(the name the reference gives, the function) of every function in FUNCTIONS."""
    import importlib
    return [(label, getattr(importlib.import_module(module), name)) for module, name, label in FUNCTIONS]


def _wrap_paragraphs(text: str, indent: str = "") -> list[str]:
    out = []
    for p in textwrap.dedent(text).strip().split("\n\n"):
        out += textwrap.wrap(" ".join(p.split()), WIDTH, initial_indent=indent, subsequent_indent=indent,
                             break_on_hyphens=False, break_long_words=False) + [""]
    return out


def _annotation(p) -> str:
    a = p.annotation
    if a is inspect.Parameter.empty:
        return ""
    return a if isinstance(a, str) else inspect.formatannotation(a)


def _parameter_text(p: inspect.Parameter) -> str:
    ann = _annotation(p)
    text = p.name + (f": {ann}" if ann else "")
    if p.default is not inspect.Parameter.empty:
        text += (" = " if ann else "=") + repr(p.default)
    return text


def _signature_lines(label: str, sig: inspect.Signature) -> list[str]:
    """The call, one parameter a line when it does not fit on one."""
    marks, seen_kw = [], False
    for p in sig.parameters.values():
        if p.kind is p.KEYWORD_ONLY and not seen_kw:
            marks.append("*")
            seen_kw = True
        marks.append(_parameter_text(p))
    r = sig.return_annotation
    ret = "" if r is inspect.Signature.empty else f" -> {r if isinstance(r, str) else inspect.formatannotation(r)}"
    one = f"{label}({', '.join(marks)}){ret}"
    if len(one) <= WIDTH:
        return [one]
    return [f"{label}("] + [f"    {m}," for m in marks] + [f"){ret}"]


def _parameter_line(p: inspect.Parameter, meaning: str) -> list[str]:
    kind = "keyword only" if p.kind is p.KEYWORD_ONLY else "positional or keyword"
    ann = _annotation(p)
    default = "required" if p.default is inspect.Parameter.empty else f"default `{p.default!r}`"
    return textwrap.wrap(f"- `{p.name}` ({kind}{', ' + ann if ann else ''}; {default}): {meaning}", WIDTH,
                         subsequent_indent="  ", break_on_hyphens=False, break_long_words=False)


def undescribed_parameters() -> list[str]:
    """label.parameter of every parameter without a line in PARAMETERS, and of every
    line whose parameter is gone."""
    out = []
    for label, fn in public_functions():
        have = set(inspect.signature(fn).parameters)
        told = set(PARAMETERS.get(label, {}))
        out += [f"{label}.{p} (no line)" for p in sorted(have - told)]
        out += [f"{label}.{p} (no such parameter)" for p in sorted(told - have)]
    return out


def _fields_of(tp) -> list[tuple[str, str]]:
    hints = typing.get_type_hints(tp)
    if dataclasses.is_dataclass(tp):
        names = [f.name for f in dataclasses.fields(tp)]
    else:
        names = list(hints)
    def text(t):
        # the type as its module's reader writes it: VehicleSummary, not its dotted path
        return t.__name__ if isinstance(t, type) else re.sub(r"\b[a-z_][a-z_0-9]*\.(?=[A-Za-z_])", "", str(t))
    return [(n, text(hints[n])) for n in names]


LIBRARY_PREAMBLE = """\
# Library reference

The package's public API: what the command line calls, for a script or a notebook. Every
function checks its input as the command line does and raises fmu_setm.errors.InputError
(a ValueError: `exc.key` names the input, `exc.rule` the rule) before anything runs.

```python
import fmu_setm

summary = fmu_setm.run("paper", "results/paper", figures=False)
print(summary["formation"]["settling_time_s"])
```

A scenario is a `fmu_setm.Scenario` dataclass: one dataclass per TOML table
(docs/scenario.md lists every key, which is every field), built by `load_scenario` or in
code and passed to `run` and the others in place of a name. summary.json, which `run`
returns as a dict, is described key by key by docs/schemas/summary.schema.json.

This file is generated from the signatures and docstrings
(`fmu-setm scenario reference --write docs`); edit those, not this.
"""


def library_markdown() -> str:
    """docs/library.md: every public function with its signature, its docstring and
    every parameter (kind, type, default), then the result types' fields."""
    import importlib
    lines = LIBRARY_PREAMBLE.rstrip("\n").split("\n")
    lines += ["", "## Functions"]
    for label, fn in public_functions():
        sig = inspect.signature(fn)
        lines += ["", f"### {label}", "", "```python", *_signature_lines(label.rsplit(".", 1)[-1], sig), "```", ""]
        lines += _wrap_paragraphs(inspect.getdoc(fn) or "")
        lines += ["Parameters:", ""]
        for p in sig.parameters.values():
            lines += _parameter_line(p, PARAMETERS.get(label, {}).get(p.name, ""))
    lines += ["", "## Scenario", ""]
    lines += _wrap_paragraphs(
        "fmu_setm.Scenario and its tables are plain dataclasses of fmu_setm.scenario.model "
        "(ReferenceConfig, FormationConfig, ConstraintsConfig, ControllerConfig with RbfSection, "
        "TriggerSection, PlantSection, BusSection, SecuritySection, FaultConfig, VehicleConfig, "
        "LayoutConfig). Every field is a key of the file, with the same name and default: "
        "docs/scenario.md. Scenario.validate() applies every rule of the loader; "
        "dataclasses.replace(sc, trigger=dataclasses.replace(sc.trigger, mode=\"periodic\")) "
        "makes a variant, which run() validates again.")
    lines += ["## Result types", ""]
    for module, name in RESULT_TYPES:
        tp = getattr(importlib.import_module(module), name)
        kind = "dataclass" if dataclasses.is_dataclass(tp) else "TypedDict (a dict)"
        lines += [f"### {module}.{name}", "", f"A {kind}.", ""]
        doc = inspect.getdoc(tp)
        if doc and not doc.startswith(name + "("):
            lines += _wrap_paragraphs(doc)
        for field_name, text in _fields_of(tp):
            lines += textwrap.wrap(f"- `{field_name}`: {text}", WIDTH, subsequent_indent="  ",
                                   break_on_hyphens=False, break_long_words=False)
        lines += [""]
    return "\n".join(lines).rstrip("\n") + "\n"


# ---- all of them ---------------------------------------------------------------------------------

def documents() -> dict[str, str]:
    """Path under docs/ -> the text it must have."""
    return {"scenario.md": scenario_markdown(),
            "library.md": library_markdown(),
            "schemas/scenario.schema.json": schema_json(scenario_schema()),
            "schemas/summary.schema.json": schema_json(summary_schema())}


def write_documents(docs: str | Path) -> list[Path]:
    """Write documents() into the folder docs; the paths written."""
    out = []
    for rel, text in documents().items():
        path = Path(docs) / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
        out.append(path)
    return out
