"""The references are whole and current: every scenario key documented where it is
defined, docs/ as the generator makes it, every built-in scenario valid under the
scenario schema and a wrong file refused by schema and loader alike, real summaries
valid under the summary schema (and a changed one not), every keyword argument of the
public API in docs/library.md, `scenario show` loading back to the same scenario, and
`scenario check` refusing what `run` refuses."""

from __future__ import annotations

import copy
import dataclasses
import inspect
import json
import re
import tomllib
import typing
from pathlib import Path

import jsonschema
import pytest

from fmu_setm import api, cli
from fmu_setm.errors import InputError
from fmu_setm.reference import (FUNCTIONS, PARAMETERS, RESULT_TYPES, documents, library_markdown, public_functions,
                                undescribed_parameters)
from fmu_setm.scenario import load_scenario, parse_scenario
from fmu_setm.scenario import model
from fmu_setm.scenario.load import BUILTIN, FAULTS, STRESS, builtin_path, scenario_of
from fmu_setm.scenario.reference import scenario_schema, tables, undocumented

from cli_text import one_message

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
WIDTH = 100


def _dataclasses_under(cls, seen=None) -> list[type]:
    """cls and every dataclass its fields hold (directly, in a list, or optional)."""
    seen = [] if seen is None else seen
    if cls in seen:
        return seen
    seen.append(cls)
    for tp in typing.get_type_hints(cls).values():
        for arm in (typing.get_args(tp) or (tp,)):
            for inner in (typing.get_args(arm) or (arm,)):
                if dataclasses.is_dataclass(inner):
                    _dataclasses_under(inner, seen)
    return seen


# ---- every key documented where it is defined -----------------------------------------------

def test_every_field_of_every_scenario_dataclass_has_a_unit_and_a_meaning():
    classes = _dataclasses_under(model.Scenario)
    # the walk is independent of the generator's: both find the same tables
    assert {t.cls for t in tables()} == set(classes)
    assert len(classes) == 13
    missing = [f"{c.__name__}.{f.name}" for c in classes for f in dataclasses.fields(c)
               if not f.metadata.get("unit") or not f.metadata.get("meaning", "").strip()]
    assert missing == []
    assert undocumented() == []


def test_a_field_added_without_its_reference_is_found():
    @dataclasses.dataclass
    class Section:
        documented: float = model.key(1.0, "s", "a key with its reference", limits="(0, inf)")
        bare: float = 2.0
        bad_limits: int = model.key(3, meaning="limits that are no interval", limits="over 0")

    assert undocumented(Section) == ["Section.bare", "Section.bad_limits (limits 'over 0')"]


def test_every_documented_range_holds_the_default_or_the_key_is_required():
    """A default outside its own range would be documented wrong; only the keys a file
    must give ([[faults]] kind, [layout] per_lane) have a default the loader refuses."""
    from fmu_setm.scenario.reference import required
    needed = sorted(k.path for t in tables() for k in t.keys if required(k))
    assert needed == ["faults.kind", "layout.per_lane"]


# ---- docs/ is what the generator makes --------------------------------------------------------

@pytest.mark.parametrize("rel", sorted(documents()))
def test_the_committed_reference_is_current(rel):
    text = documents()[rel]
    committed = (DOCS / rel).read_text(encoding="utf-8")
    assert committed == text, f"docs/{rel} is out of date: run `fmu-setm scenario reference --write docs`"
    if rel.endswith(".md"):
        assert max(len(line) for line in text.splitlines()) <= WIDTH


def test_the_scenario_reference_gives_every_key_with_the_loaders_default():
    text = (DOCS / "scenario.md").read_text(encoding="utf-8")
    sections = re.split(r"\n## ", text)
    by_header = {s.split("\n", 1)[0]: s for s in sections}
    defaults = model.Scenario()
    for t in tables():
        header = "Top-level keys" if not t.path else t.header
        assert header in by_header, header
        section = by_header[header]
        instance = defaults
        for part in t.path.split(".") if t.path else ():
            instance = getattr(instance, part)
        if t.array or t.optional:       # [[vehicles]], [[faults]], [layout]: a fresh entry's defaults
            instance = t.cls()
        for f in dataclasses.fields(t.cls):
            if dataclasses.is_dataclass(f.type) or f.name not in {k.name for k in t.keys}:
                continue
            line = re.search(rf"^- `{f.name}` = (.*)$", section, re.M)
            assert line, f"{t.header} {f.name}"
            value = getattr(instance, f.name)
            if f.name == "kind" or (t.path == "layout" and f.name == "per_lane"):
                assert line.group(1).startswith("none, required")
            elif value is None:
                assert line.group(1).startswith("unset")
            else:
                # the TOML of a scenario's values reads as JSON too (numbers, strings, booleans, arrays)
                shown = json.loads(re.match(r"`([^`]*)`", line.group(1)).group(1))
                assert shown == value, f"{t.header} {f.name}"
    # what a from-scratch file trips over is said plainly
    assert "`[trigger] baseline_period_s = 0.001`" in text
    assert "exactly on its slot" in text


# ---- the scenario schema ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def validator():
    schema = json.loads((DOCS / "schemas" / "scenario.schema.json").read_text(encoding="utf-8"))
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def test_the_schema_defaults_are_the_dataclass_defaults():
    schema = scenario_schema()
    sc = model.Scenario()
    props = schema["properties"]
    assert props["duration_s"]["default"] == sc.duration_s
    assert props["trigger"]["properties"]["baseline_period_s"]["default"] == sc.trigger.baseline_period_s == 0.001
    assert props["bus"]["properties"]["command_timeout_s"]["default"] == sc.bus.command_timeout_s
    assert props["controller"]["properties"]["rbf"]["properties"]["adapt_period_s"]["default"] \
        == sc.controller.rbf.adapt_period_s
    assert props["security"]["properties"]["max_delta"] | {"description": ""} == {
        "description": "", "type": "integer", "minimum": 1, "maximum": 14, "default": 2}
    assert props["faults"]["items"]["required"] == ["kind"]
    assert "edges" not in props["formation"]["properties"]["edges"].get("default", {})


def test_every_builtin_scenario_validates_against_the_schema(validator):
    assert set(STRESS) <= set(BUILTIN) and set(FAULTS) <= set(BUILTIN)
    for name in BUILTIN:
        data = tomllib.loads(builtin_path(name).read_text(encoding="utf-8"))
        errors = [e.message for e in validator.iter_errors(data)]
        assert errors == [], name


def _paper_data():
    return tomllib.loads(builtin_path("paper").read_text(encoding="utf-8"))


def _layout_data():
    return tomllib.loads(builtin_path("platoon64").read_text(encoding="utf-8"))


# (what is wrong, the edit, the key the loader names)
WRONG = [
    ("unknown key", lambda d: d["trigger"].update(mod="dynamic"), "trigger.mod"),
    ("unknown table", lambda d: d.update(triggers={}), "triggers"),
    ("wrong type", lambda d: d.update(duration_s="50"), "duration_s"),
    ("integer as float", lambda d: d["plant"].update(substeps=1.5), "plant.substeps"),
    ("boolean as number", lambda d: d["constraints"].update(margin_mps=True), "constraints.margin_mps"),
    ("out of range", lambda d: d.update(security={"max_delta": 15}), "security.max_delta"),
    ("zero period", lambda d: d["controller"]["rbf"].update(adapt_period_s=0.0), "controller.rbf.adapt_period_s"),
    ("unknown choice", lambda d: d["trigger"].update(mode="sometimes"), "trigger.mode"),
    ("unknown security mode", lambda d: d.update(security={"mode": "tls"}), "security.mode"),
    ("pair of three", lambda d: d["vehicles"][1].update(offset_m=[12.0, 0.0, 1.0]), "vehicles[1].offset_m"),
    ("mass of a toy", lambda d: d["vehicles"][0].update(mass_kg=1.0), "vehicles[0].mass_kg"),
    ("fault without kind", lambda d: d.update(faults=[{"frame": "ActuatorCmd_2"}]), "faults[0].kind"),
    ("probability above 1", lambda d: d.update(faults=[{"kind": "loss", "frame": "*", "probability": 1.5}]),
     "faults[0].probability"),
    ("bitrate of no CAN", lambda d: d["bus"].update(bitrate_bps=7), "bus.bitrate_bps"),
]


@pytest.mark.parametrize("what,edit,key", WRONG, ids=[w[0] for w in WRONG])
def test_a_wrong_file_is_refused_by_the_schema_and_the_loader(validator, what, edit, key):
    data = _paper_data()
    assert not list(validator.iter_errors(data))
    edit(data)
    assert list(validator.iter_errors(data)), what
    with pytest.raises(InputError) as exc:
        scenario_of(copy.deepcopy(data))
    assert exc.value.key == key


def test_a_layout_without_per_lane_is_refused_by_both(validator):
    data = _layout_data()
    del data["layout"]["per_lane"]
    assert list(validator.iter_errors(data))
    with pytest.raises(InputError) as exc:
        scenario_of(data)
    assert exc.value.key == "layout.per_lane"


# ---- summary.json's schema -----------------------------------------------------------------------

@pytest.fixture(scope="module")
def summaries(tmp_path_factory, fmu_dir):
    """summary.json of the paper's first 0.3 s and of a SecOC forging campaign whose
    attacker starts at 0.1 s (alarms, rejections, the attacker's counts)."""
    out = tmp_path_factory.mktemp("summaries")
    paper = dataclasses.replace(load_scenario("paper"), duration_s=0.3)
    camp = load_scenario("fault-forge-cmd-secoc")
    camp = dataclasses.replace(camp, duration_s=0.6,
                               faults=[dataclasses.replace(f, from_s=0.1) for f in camp.faults])
    found = {}
    for name, sc in (("paper", paper), ("campaign", camp)):
        api.run(sc, out / name, figures=False, fmu_dir=fmu_dir)
        found[name] = json.loads((out / name / "summary.json").read_text())
    found["split"] = _split_summary(paper, out / "split", fmu_dir)
    return found


def _split_summary(sc, out: Path, fmu_dir) -> dict:
    """summary.json of the split rig, its ECUs threads on python-can's virtual buses (as
    tests/test_split.py runs it)."""
    import io
    import threading
    import uuid
    tag = uuid.uuid4().hex[:6]
    bus, sensors = f"virtual:ref-{tag}", f"virtual:refs-{tag}"
    threads = [threading.Thread(target=api.ecu, args=(sc, v), kwargs=dict(bus=bus, sensor_bus=sensors,
                                                                          log=io.StringIO()), daemon=True)
               for v in range(1, len(sc.vehicles) + 1)]
    for t in threads:
        t.start()
    api.rig(sc, out, bus=bus, sensor_bus=sensors, speed=0.5, fmu_dir=fmu_dir, log=io.StringIO())
    for t in threads:
        t.join(60)
    assert not any(t.is_alive() for t in threads), "an ECU thread did not end"
    return json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def summary_validator():
    schema = json.loads((DOCS / "schemas" / "summary.schema.json").read_text(encoding="utf-8"))
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def test_real_summaries_validate(summaries, summary_validator):
    camp = summaries["campaign"]
    # the campaign is one: the schema sees alarms and rejections, not empty lists only
    assert camp["security"]["mode"] == "secoc" and camp["security"]["alarms"]
    assert camp["security"]["auth_failures"] > 0
    # the rig's summary has its own optional keys, and none of run's
    assert "split" in summaries["split"] and "trace" not in summaries["split"]
    for name, s in summaries.items():
        assert [e.message for e in summary_validator.iter_errors(s)] == [], name


def _errors(validator, s) -> list[str]:
    return [e.message for e in validator.iter_errors(s)]


def test_a_removed_or_renamed_key_fails_the_summary_schema(summaries, summary_validator):
    s = summaries["paper"]

    removed = copy.deepcopy(s)
    del removed["bus"]["frames"]
    assert any("'frames' is a required property" in m for m in _errors(summary_validator, removed))

    renamed = copy.deepcopy(s)
    renamed["vehicles"][0]["updates"] = renamed["vehicles"][0].pop("control_updates")
    msgs = _errors(summary_validator, renamed)
    assert any("'control_updates' is a required property" in m for m in msgs)
    assert any("'updates' was unexpected" in m for m in msgs)

    added = copy.deepcopy(s)
    added["security"]["alarm_count"] = 0
    assert _errors(summary_validator, added)

    typed = copy.deepcopy(s)
    typed["constraints"]["violations"] = "0"
    assert _errors(summary_validator, typed)

    alarm = copy.deepcopy(summaries["campaign"])
    del alarm["security"]["alarms"][0]["kind"]
    assert _errors(summary_validator, alarm)


def test_the_optional_summary_keys_are_the_ones_run_and_rig_add(summary_validator):
    schema = summary_validator.schema
    assert set(schema["properties"]) - set(schema["required"]) == {"realtime_speed", "trace", "figures", "split"}
    assert schema["$defs"]["SplitInfo"]["required"] == ["sensor_bus"]


# ---- the library reference -----------------------------------------------------------------------

def _section(text: str, label: str) -> str:
    start = text.index(f"\n### {label}\n")
    end = text.find("\n### ", start + 1)
    return text[start:end if end >= 0 else None]


def test_every_keyword_argument_of_the_public_api_is_in_the_library_reference():
    text = (DOCS / "library.md").read_text(encoding="utf-8")
    import fmu_setm
    listed = {fn for _, fn in public_functions()}
    # every function fmu_setm exports is listed (the Scenario class has docs/scenario.md)
    for name in fmu_setm.__all__:
        obj = getattr(fmu_setm, name)
        if inspect.isfunction(obj):
            assert obj in listed, name
    for label, fn in public_functions():
        section = _section(text, label)
        for p in inspect.signature(fn).parameters.values():
            assert f"- `{p.name}` (" in section, f"{label}: {p.name}"
            # with its line of meaning (the first words: the line wraps)
            first = " ".join(PARAMETERS[label][p.name].split()[:3])
            assert first in " ".join(section.split()), f"{label}: {p.name}"
    assert len(FUNCTIONS) == len(listed)
    assert undescribed_parameters() == []


def test_a_parameter_without_its_line_is_found(monkeypatch):
    monkeypatch.setitem(PARAMETERS, "fmu_setm.run", {k: v for k, v in PARAMETERS["fmu_setm.run"].items()
                                                     if k != "realtime"} | {"speed": "gone"})
    assert undescribed_parameters() == ["fmu_setm.run.realtime (no line)", "fmu_setm.run.speed (no such parameter)"]


def test_the_result_types_fields_are_in_the_library_reference():
    import importlib
    text = (DOCS / "library.md").read_text(encoding="utf-8")
    for module, name in RESULT_TYPES:
        tp = getattr(importlib.import_module(module), name)
        section = _section(text, f"{module}.{name}")
        for field in typing.get_type_hints(tp):
            if dataclasses.is_dataclass(tp) and field not in {f.name for f in dataclasses.fields(tp)}:
                continue
            assert f"- `{field}`:" in section, f"{name}.{field}"
    assert library_markdown() == text


# ---- scenario show ---------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["paper", "platoon64", "fault-forge-alarm", "fault-spoof-state-secoc"])
def test_show_prints_every_section_and_loads_back_to_the_same_scenario(name, capsys):
    assert cli.main(["scenario", "show", name]) == 0
    text = capsys.readouterr().out
    assert parse_scenario(text) == load_scenario(name)
    headers = set(re.findall(r"^\[+([a-z.]+)\]+$", text, re.M))
    expected = {"reference", "formation", "constraints", "controller", "controller.rbf", "trigger", "plant",
                "bus", "security"}
    assert expected <= headers
    sc = load_scenario(name)
    assert ("layout" in headers) == (sc.layout is not None)
    assert ("faults" in headers) == bool(sc.faults)
    # the keys a built-in file leaves out, with their defaults
    for line in ("command_timeout_s = 1.0", "data_bitrate_bps = 2000000", "max_rate_hz = 2000.0",
                 "adapt_period_s = 0.01", "safe_stop_margin_m = 1.0"):
        assert f"\n{line}\n" in text, line
    # every key of every table it prints, a value or said to be unset
    for t in tables():
        if t.path and not re.search(rf"^\[+{re.escape(t.path)}\]+$", text, re.M):
            continue
        for k in t.keys:
            assert re.search(rf"^({k.name} = |# {k.name}: unset$)", text, re.M), k.path
    # the comments within the width (a value is the file's own: platoon64's description is longer)
    assert max(len(line) for line in text.splitlines() if line.startswith("#")) <= WIDTH


def test_show_without_comments_and_as_written(capsys):
    assert cli.main(["scenario", "show", "paper", "--no-comments"]) == 0
    bare = capsys.readouterr().out
    assert "#" not in bare.replace("# directed: unset", "")
    assert parse_scenario(bare) == load_scenario("paper")
    assert cli.main(["scenario", "show", "paper", "--as-written"]) == 0
    assert capsys.readouterr().out == builtin_path("paper").read_text(encoding="utf-8")


# ---- scenario check applies run's checks -------------------------------------------------------------

def _secoc_file(folder: Path, key_file: str) -> Path:
    text = builtin_path("paper").read_text(encoding="utf-8").replace(
        'name = "paper"', 'name = "secoc"') + f'\n[security]\nmode = "secoc"\nkey_file = "{key_file}"\n'
    path = folder / "secoc.toml"
    path.write_text(text)
    return path


def test_check_refuses_a_missing_key_file_as_run_does(tmp_path, capsys):
    toml = _secoc_file(tmp_path, "missing.json")
    assert cli.main(["scenario", "check", str(toml)]) == 2
    err = one_message(capsys.readouterr().err)   # its wrapping at 100 columns undone
    assert "security.key_file" in err and "missing.json not found" in err
    assert err.count("keys generate") == 1       # the advice once
    with pytest.raises(InputError) as exc:
        api.run(toml, tmp_path / "out", figures=False)
    assert exc.value.key == "security.key_file" and str(exc.value).count("keys generate") == 1
    assert not (tmp_path / "out").exists()


def test_check_passes_a_key_file_run_takes(tmp_path, capsys):
    assert cli.main(["keys", "generate", "paper", "--out", str(tmp_path / "keys.json")]) == 0
    capsys.readouterr()
    toml = _secoc_file(tmp_path, "keys.json")
    assert cli.main(["scenario", "check", str(toml)]) == 0
    assert capsys.readouterr().out.startswith(f"{toml}: ok (4 vehicles")


def test_check_resolves_the_fault_plan_and_the_bus_as_run_does(tmp_path, capsys):
    text = builtin_path("paper").read_text(encoding="utf-8")
    bad_frame = tmp_path / "frame.toml"
    bad_frame.write_text(text + '\n[[faults]]\nkind = "loss"\nframe = "NoSuchFrame_9"\n')
    # valid as a file: the frame is resolved against the DBC only by what a run builds
    assert load_scenario(bad_frame).faults[0].frame == "NoSuchFrame_9"
    assert cli.main(["scenario", "check", str(bad_frame)]) == 2
    assert "faults[0].frame" in capsys.readouterr().err
    with pytest.raises(InputError) as exc:
        api.preflight(load_scenario(bad_frame))
    assert exc.value.key == "faults[0].frame"
    assert cli.main(["scenario", "check", "paper", "--bus", "nocolon"]) == 2
    assert "--bus" in capsys.readouterr().err
    # a real bus the scenario names, which does not exist here: check says so, as run does
    real = tmp_path / "real.toml"
    real.write_text(text.replace('interface = ""', 'interface = "socketcan"').replace(
        'channel = ""', 'channel = "nosuchcan0"'))
    assert cli.main(["scenario", "check", str(real)]) == 2
    err = one_message(capsys.readouterr().err)   # its wrapping at 100 columns undone
    assert "bus.interface: cannot open socketcan:nosuchcan0" in err
    with pytest.raises(InputError) as exc:
        api.run(real, tmp_path / "real-out", figures=False)
    assert exc.value.key == "bus.interface" and not (tmp_path / "real-out").exists()
    derived = tmp_path / "derived.toml"
    derived.write_text(text + '\n[security]\nmode = "secoc"\nderived_keys = true\n')
    assert cli.main(["scenario", "check", str(derived), "--bus", "virtual:x"]) == 0
    capsys.readouterr()


def test_the_cli_prints_the_committed_reference_and_schemas(capsys):
    assert cli.main(["scenario", "reference"]) == 0
    assert capsys.readouterr().out == (DOCS / "scenario.md").read_text(encoding="utf-8")
    assert cli.main(["scenario", "schema"]) == 0
    assert capsys.readouterr().out == (DOCS / "schemas" / "scenario.schema.json").read_text(encoding="utf-8")
    assert cli.main(["scenario", "schema", "--summary"]) == 0
    assert capsys.readouterr().out == (DOCS / "schemas" / "summary.schema.json").read_text(encoding="utf-8")


def test_reference_write_makes_every_document(tmp_path, capsys):
    assert cli.main(["scenario", "reference", "--write", str(tmp_path)]) == 0
    assert capsys.readouterr().out.count("wrote ") == len(documents())
    for rel, text in documents().items():
        assert (tmp_path / rel).read_text(encoding="utf-8") == text
