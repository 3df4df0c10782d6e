"""docs/scenarios.md is generated from the scenario schema and kept true: it is what
``scenario_reference()`` writes now, it documents every key of every model a scenario can hold
(with the default and the bounds the validator has), and every example in it is real TOML that
validates."""

from __future__ import annotations

import copy
import re
import tomllib
import types
import typing
from pathlib import Path

import annotated_types as at
import pytest
from pydantic import BaseModel

from adaptive_contact.scenarios import build, load_scenario, validate
from adaptive_contact.scenarios import reference as ref
from adaptive_contact.scenarios.loader import resolve
from adaptive_contact.scenarios.schema import Scenario

ROOT = Path(__file__).resolve().parent.parent
PAGE = ROOT / "docs" / "scenarios.md"
DATA = ROOT / "src" / "adaptive_contact" / "scenarios" / "data"
REGENERATE = (
    "docs/scenarios.md is out of date: run `.venv/bin/python -m adaptive_contact.scenarios.reference`"
)
BOUNDS = {at.Gt: ("gt", ">"), at.Ge: ("ge", "≥"), at.Lt: ("lt", "<"), at.Le: ("le", "≤")}


def models(tp=Scenario, found=None) -> dict[str, type[BaseModel]]:
    """Every model reachable from ``tp`` through the fields' annotations, union members and
    list or tuple items included (found independently of the JSON schema the page is made from)."""
    found = {} if found is None else found
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        if tp.__name__ not in found:
            found[tp.__name__] = tp
            for f in tp.model_fields.values():
                models(f.annotation, found)
        return found
    origin = typing.get_origin(tp)
    if origin is typing.Annotated:
        models(typing.get_args(tp)[0], found)
    elif origin in (typing.Union, types.UnionType, list, tuple):
        for arg in typing.get_args(tp):
            models(arg, found)
    return found


def tables(page: str) -> list[dict[str, list[str]]]:
    """Each key table of the page: key -> its row's cells (key, type, unit, default, allowed,
    description)."""
    out, current = [], None
    for line in page.splitlines():
        if line.startswith("| key |"):
            current = {}
            out.append(current)
        elif current is not None and line.startswith("| `"):
            cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
            current[cells[0].strip("`")] = cells
        elif not line.startswith("|"):
            current = None
    return out


def field_problems(page: str) -> list[str]:
    """What the page gets wrong or leaves out about the models' fields."""
    problems = []
    found = tables(page)
    for name, model in models().items():
        rows = next((t for t in found if set(t) == set(model.model_fields)), None)
        if rows is None:
            best = max(found, key=lambda t: len(set(t) & set(model.model_fields)), default={})
            missing = sorted(set(model.model_fields) - set(best))
            problems.append(f"{name}: no table lists exactly its keys (missing: {missing})")
            continue
        for key, f in model.model_fields.items():
            default = rows[key][3]
            if f.is_required() and default != "required":
                problems.append(f"{name}.{key}: required, the page says {default!r}")
            if not f.is_required() and default == "required":
                problems.append(f"{name}.{key}: has a default, the page says required")
            for item in f.metadata:
                if type(item) in BOUNDS:
                    attr, op = BOUNDS[type(item)]
                    bound = f"{op} {ref._num(getattr(item, attr))}"
                    if bound not in rows[key][4]:
                        problems.append(f"{name}.{key}: {bound} not in allowed {rows[key][4]!r}")
    return problems


def snippets(page: str) -> list[tuple[str, str]]:
    """(the prose line before it, text) of every TOML block of the page."""
    return re.findall(r"([^\n]*)\n\n```toml\n(.*?)```", page, re.S)


def overlay(base: dict, over: dict) -> dict:
    """``over`` on ``base`` as a scenario file's key by key merge, except that a table giving a
    ``type`` replaces the base's table (its keys are another type's)."""
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict) and "type" not in value:
            out[key] = overlay(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def example_problems(page: str, tmp_path: Path) -> list[str]:
    """Why an example of the page is not real: not TOML, not the named shipped file's own text,
    or not a valid scenario (whole, extending a scenario, or laid on the scenario its shipped file
    extends, the paper's for one written for the page)."""
    problems = []
    paper, _ = resolve("paper")
    for i, (label, text) in enumerate(snippets(page)):
        where = f"example {i + 1} ({label.strip()!r}): {text.splitlines()[0]!r}"
        try:
            raw = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            problems.append(f"{where}: not TOML: {exc}")
            continue
        shipped = re.search(r"\[`([\w-]+\.toml)`\]", label)
        if shipped and text not in (DATA / shipped.group(1)).read_text():
            problems.append(f"{where}: not the text of {shipped.group(1)}")
        try:
            if "extends" in raw:
                path = tmp_path / f"example{i}.toml"
                path.write_text(text)
                load_scenario(path)
            elif set(Scenario.model_json_schema()["required"]) <= set(raw):
                validate(raw)
            else:
                base = paper
                if shipped:  # laid on the scenario its file extends (cartesian3d: on itself)
                    source = tomllib.loads((DATA / shipped.group(1)).read_text())
                    base, _ = resolve(source.get("extends", shipped.group(1)[: -len(".toml")]))
                scenario = validate(overlay(base, raw))
                if not shipped:  # written for this page: it must make a run on the paper's set-up
                    build(scenario)
        except Exception as exc:
            problems.append(f"{where}: {exc}")
    return problems


def test_the_page_is_what_the_schema_generates():
    assert PAGE.read_text(encoding="utf-8") == ref.scenario_reference(), REGENERATE


def test_every_key_of_every_model_is_documented():
    found = models()
    assert {"PlanarRobot", "CartesianRobot", "ShiftEvent", "RotationEvent", "StiffnessEvent"} <= set(found)
    assert {"ConstantRef", "SinusoidRef", "MinJerkRef", "ForceSensorCfg", "EncoderCfg", "Safety"} <= set(
        found
    )
    page = PAGE.read_text(encoding="utf-8")
    assert field_problems(page) == []


def test_every_table_has_a_section_and_every_type_its_own():
    page = PAGE.read_text(encoding="utf-8")
    headings = re.findall(r"^##+ (.*)$", page, re.M)
    for sec in ref.sections():
        assert sec.title in headings
        if sec.variants and sec.same_as is None:
            assert [h for h in headings if h.startswith(f"{sec.title} `type = ")] == [
                f'{sec.title} `type = "{tag}"`' for tag in sec.variants
            ]


def test_every_example_is_real(tmp_path):
    page = PAGE.read_text(encoding="utf-8")
    found = snippets(page)
    assert len(found) >= 20
    assert example_problems(page, tmp_path) == []


def test_the_module_writes_the_page(tmp_path):
    out = tmp_path / "scenarios.md"
    ref.main([str(out)])
    assert out.read_text(encoding="utf-8") == ref.scenario_reference()


def test_the_checks_catch_a_stale_page(tmp_path):
    """A page with a row gone, a default changed, a bound lost, or a broken or invalid example
    fails the checks above."""
    page = ref.scenario_reference()
    assert field_problems(page) == [] and example_problems(page, tmp_path) == []
    row = next(line for line in page.splitlines() if line.startswith("| `velocity_noise_std` |"))
    epsilon = "| `epsilon` | float |  | `0.5` |"
    jitter = "| `jitter` | float |  | `0.0` | ≥ 0 and < 1 |"
    broken = {
        "row gone": page.replace(row + "\n", ""),
        "default": page.replace(epsilon, "| `epsilon` | float |  | required |"),
        "bound": page.replace(jitter, "| `jitter` | float |  | `0.0` | ≥ 0 |"),
    }
    for what, text in broken.items():
        assert text != page and text != PAGE.read_text(encoding="utf-8"), what
        assert field_problems(text), what
    bad = {
        "invalid value": page.replace("t0 = 0.5", "t0 = -0.5"),
        "not the shipped text": page.replace("radius = 0.04 ", "radius = 0.05 "),
        "not TOML": page.replace('type = "min_jerk"\nstart', 'type = "min_jerk"\nstart ='),
        "unknown key": page.replace("velocity_noise_std = 0.01", "velocity_noise = 0.01"),
        "not buildable": page.replace("tau_max = [20.0, 10.0]", "tau_max = [20.0, 10.0, 5.0]"),
    }
    for what, text in bad.items():
        assert text != page, what
        assert example_problems(text, tmp_path), what


def test_a_unit_the_docstring_no_longer_states_stops_the_generation(monkeypatch):
    monkeypatch.setitem(ref.DOCSTRING_UNITS, ("Contact", "exponent"), ("m", "words the docstring lacks"))
    with pytest.raises(ValueError, match="DOCSTRING_UNITS"):
        ref.scenario_reference()


def test_the_generator_tables_name_what_exists():
    """Every unit taken from a docstring names a field that exists, and every example written for
    the page is on it (none is left behind by a schema change)."""
    found = models()
    for model, key in ref.DOCSTRING_UNITS:
        assert model in found and key in found[model].model_fields, (model, key)
    page = PAGE.read_text(encoding="utf-8")
    for where, text in ref.EXTRA_EXAMPLES.items():
        assert f"```toml\n{text}```" in page, f"EXTRA_EXAMPLES{where} is not used: remove it"
