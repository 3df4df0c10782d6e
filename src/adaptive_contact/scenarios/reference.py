"""The scenario-file reference, ``docs/scenarios.md``, generated from the validator's own schema.

Every table, key, type, default and allowed range comes from ``Scenario.model_json_schema()``;
units from the field names' suffixes, from a field's ``unit`` (``json_schema_extra``) or
description, and from the models' docstrings; examples are the shipped scenarios' own TOML.
``python -m adaptive_contact.scenarios.reference`` rewrites the page;
``tests/test_scenario_reference.py`` fails while the page and the schema differ.
"""

from __future__ import annotations

import re
import sys
import tomllib
import unicodedata
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from .. import cost
from . import schema
from .loader import shipped_scenarios
from .schema import Scenario

PAGE = Path(__file__).resolve().parents[3] / "docs" / "scenarios.md"
DATA_LINK = "../src/adaptive_contact/scenarios/data"  # the shipped files, relative to docs/
SCHEMA_LINK = "../src/adaptive_contact/scenarios/schema.py"
_DATA = resources.files("adaptive_contact.scenarios") / "data"

# Unit suffixes of field names, longest first.
SUFFIX_UNITS = [
    ("_deg_s", "deg/s"),
    ("_deg", "deg"),
    ("_hz", "Hz"),
    ("_samples", "samples"),
    ("_s", "s"),
    ("_m", "m"),
    ("_N", "N"),
]
# Units a model's docstring states for a field: (model, field) -> (unit, the docstring's words).
# The words must stay in the docstring, or the page cannot be generated (so a unit cannot go
# stale silently).
DOCSTRING_UNITS = {
    ("Contact", "stiffness"): ("N/m^exponent", "f = stiffness * dx^exponent (N, m)"),
    ("InitialState", "joints"): ("SI: rad or m", "``joints`` (SI)"),
    ("InitialState", "force"): ("N", "initial ``force`` (N)"),
    ("Estimates", "theta1"): ("m", "``theta1`` (m)"),
    ("Estimates", "delta_F"): ("N s", "``delta_F`` (N s)"),
    ("ForceSensorCfg", "noise_std"): ("N", "Force-sensor model (N)"),
    ("ForceSensorCfg", "bias"): ("N", "Force-sensor model (N)"),
    ("ForceSensorCfg", "resolution"): ("N", "Force-sensor model (N)"),
    ("ForceSensorCfg", "spike_magnitude"): ("N", "Force-sensor model (N)"),
    ("ForceSensorCfg", "nan_bursts"): ("[s, samples]", "[[t_start_s, n_samples], ...]"),
    ("Actuators", "tau_max"): ("N m or N", "(N m or N)"),
    ("RampRef", "duration"): ("s", "over [t0, t0 + duration] s"),
    ("RampRef", "t0"): ("s", "over [t0, t0 + duration] s"),
    ("StepRef", "time"): ("s", "at ``time`` s"),
    ("StepRef", "rise_time"): ("s", "over ``rise_time`` s"),
    ("PiecewiseLinearRef", "times"): ("s", "``times`` in s"),
}
# Further reading for a section, by its path.
_MODELS = (
    "[Sensor and actuator models](robustness.md#sensor-and-actuator-models-adaptive_contactplantssensors)"
)
_DEFENCES = "[Defences](robustness.md#defences-adaptive_contactcontrollersafety-scenario-table-safety)"
SEE_ALSO = {("sensors",): _MODELS, ("actuators",): _MODELS, ("safety",): _DEFENCES}
# Examples for what no shipped scenario shows: (section path, type or None) -> TOML that is valid
# on top of paper.toml (tests/test_scenario_reference.py checks it).
EXTRA_EXAMPLES = {
    (("reference", "force"), "constant"): '[reference.force]\ntype = "constant"\nvalue = 9.0\n',
    (("reference", "force"), "ramp"): (
        '[reference.force]\ntype = "ramp"\nstart = 4.0\nend = 9.0\nduration = 2.0\nt0 = 0.5\n'
    ),
    (("reference", "force"), "step"): (
        '[reference.force]\ntype = "step"\nstart = 4.0\nend = 9.0\ntime = 1.0\nrise_time = 0.05\n'
    ),
    (("reference", "force"), "piecewise_linear"): (
        '[reference.force]\ntype = "piecewise_linear"\ntimes = [0.0, 1.0, 5.0]\nvalues = [4.0, 9.0, 9.0]\n'
    ),
    (("reference", "force"), "sum"): (
        '[reference.force]\ntype = "sum"\nterms = [\n'
        '    { type = "step", start = 4.0, end = 9.0, time = 1.0, rise_time = 0.05 },\n'
        '    { type = "sinusoid", offset = 0.0, amplitude = 1.0, omega = 2.0 },\n]\n'
    ),
    (("sensors", "encoder"), None): (
        '[simulation]\nmode = "sampled"\n\n[sensors.encoder]\nresolution = 1e-4\nvelocity_noise_std = 0.01\n'
    ),
    (("actuators",), None): '[simulation]\nmode = "sampled"\n\n[actuators]\ntau_max = [20.0, 10.0]\n',
}
HEADER = re.compile(r"^\s*\[\[?\s*([^\]]+?)\s*\]\]?\s*(?:#.*)?$")


@dataclass
class Section:
    """One table of a scenario file: its path, and its model or (for a table chosen by
    ``type``) its variants, tag -> model name."""

    path: tuple[str, ...]
    model: str | None = None
    variants: dict[str, str] = field(default_factory=dict)
    is_list: bool = False
    required: bool = True
    same_as: Section | None = None  # a union already described under another path
    parent_tag: str | None = None  # the type of the parent table that has this table

    @property
    def title(self) -> str:
        if not self.path:
            return "Top-level keys"
        name = ".".join(self.path)
        return f"`[[{name}]]`" if self.is_list else f"`[{name}]`"


def _ref(node: dict) -> str | None:
    return node["$ref"].rsplit("/", 1)[-1] if "$ref" in node else None


def _table_of(node: dict) -> tuple[str | None, dict[str, str], bool, bool] | None:
    """(model, variants, is_list, required-when-present) when ``node`` (a property's JSON
    schema) is a table or an array of tables chosen by type; None for a plain value."""
    optional = any(o.get("type") == "null" for o in node.get("anyOf", []))
    if "anyOf" in node:
        refs = [o for o in node["anyOf"] if o.get("type") != "null"]
        if len(refs) == 1 and (_ref(refs[0]) or "discriminator" in refs[0]):
            node = refs[0]
    if _ref(node):
        return _ref(node), {}, False, not optional
    if "discriminator" in node:
        mapping = {tag: ref.rsplit("/", 1)[-1] for tag, ref in node["discriminator"]["mapping"].items()}
        return None, _in_schema_order(node, mapping), False, not optional
    items = node.get("items", {}) if node.get("type") == "array" else {}
    if _ref(items):
        return _ref(items), {}, True, True
    if "discriminator" in items:
        mapping = {tag: ref.rsplit("/", 1)[-1] for tag, ref in items["discriminator"]["mapping"].items()}
        return None, _in_schema_order(items, mapping), True, True
    return None


def _in_schema_order(node: dict, mapping: dict[str, str]) -> dict[str, str]:
    order = [_ref(o) for o in node.get("oneOf", [])]
    return dict(sorted(mapping.items(), key=lambda kv: order.index(kv[1]) if kv[1] in order else len(order)))


def sections(json_schema: dict | None = None) -> list[Section]:
    """Every table of a scenario file, in the schema's order (a table, then the tables in it)."""
    js = json_schema or Scenario.model_json_schema()
    defs = js["$defs"]
    out: list[Section] = []
    seen_unions: dict[tuple, Section] = {}

    def walk(props: dict, required: set, path: tuple[str, ...], owner: str):
        for key, node in props.items():
            kind = _table_of(node)
            if kind is None:
                continue
            model, variants, is_list, present = kind
            sec = Section(path + (key,), model, variants, is_list, present and key in required)
            sec.parent_tag = defs[owner]["properties"].get("type", {}).get("const")
            if variants:
                sig = tuple(variants.items())
                sec.same_as = seen_unions.get(sig)
                seen_unions.setdefault(sig, sec)
            out.append(sec)
            if sec.same_as is not None:
                continue  # described where it first appears (and a reference may hold references)
            for name in [model] if model else variants.values():
                walk(defs[name]["properties"], set(defs[name].get("required", [])), sec.path, name)

    out.append(Section((), "Scenario"))
    defs = {**defs, "Scenario": js}
    walk(js["properties"], set(js.get("required", [])), (), "Scenario")
    return out


# ---------------------------------------------------------------- types, ranges, defaults, units


def _num(x) -> str:
    return str(int(x)) if isinstance(x, float) and x.is_integer() and abs(x) < 1e15 else repr(x)


def _bounds(node: dict) -> str:
    parts = []
    for key, op in (("exclusiveMinimum", ">"), ("minimum", "≥"), ("exclusiveMaximum", "<"), ("maximum", "≤")):
        if key in node:
            parts.append(f"{op} {_num(node[key])}")
    return " and ".join(parts)


def _length(node: dict) -> str:
    lo, hi = node.get("minItems"), node.get("maxItems")
    if lo is not None and lo == hi:
        return f"{lo} entries"
    if lo is not None and hi is not None:
        return f"{lo} to {hi} entries"
    if lo is not None:
        return f"at least {lo} entries"
    if hi is not None:
        return f"at most {hi} entries"
    return ""


SCALARS = {"number": "float", "integer": "integer", "string": "string", "boolean": "boolean"}


def type_and_allowed(node: dict, defs: dict) -> tuple[str, str]:
    """A property's TOML type and allowed values, in words, from its JSON schema."""
    if "anyOf" in node:
        parts = [type_and_allowed(o, defs) for o in node["anyOf"] if o.get("type") != "null"]
        allowed = list(dict.fromkeys(a for _, a in parts if a))
        return " or ".join(t for t, _ in parts), "; ".join(allowed)
    if "const" in node:
        return SCALARS.get(node.get("type"), "value"), f'`"{node["const"]}"`'
    if "enum" in node:
        return SCALARS.get(node.get("type"), "value"), "one of " + ", ".join(f'`"{v}"`' for v in node["enum"])
    if node.get("type") == "array":
        if "prefixItems" in node:
            items = [type_and_allowed(i, defs) for i in node["prefixItems"]]
            kinds = "[" + ", ".join(t for t, _ in items) + "]"
            limits = [a for _, a in items]
            if len(set(limits)) == 1:
                return kinds, limits[0]
            return kinds, "[" + ", ".join(a or "any" for a in limits) + "]"
        inner, allowed = type_and_allowed(node.get("items", {}), defs)
        inner = f"({inner})" if " or " in inner else inner
        length = _length(node)
        return f"array of {inner}", "; ".join(p for p in (allowed, length) if p)
    if node.get("type") in SCALARS:
        return SCALARS[node["type"]], _bounds(node)
    if _ref(node) or "discriminator" in node:
        return "table", ""
    return "value", ""


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, float | int):
        return _num(v) if isinstance(v, float) and not v.is_integer() else repr(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"no TOML form for {v!r}")


def unit(model: str, key: str, node: dict, doc: str) -> str:
    """The unit the schema states for ``key`` of ``model``: a ``unit`` in its JSON schema, the
    model docstring's words, or the field name's suffix; '' when it states none."""
    if node.get("unit"):
        return str(node["unit"])
    if (model, key) in DOCSTRING_UNITS:
        text, words = DOCSTRING_UNITS[(model, key)]
        if words not in doc:
            raise ValueError(
                f"the docstring of {model} no longer says {words!r}: update DOCSTRING_UNITS in {__name__}"
            )
        return text
    for suffix, text in SUFFIX_UNITS:
        if key.endswith(suffix):
            return text
    return ""


# --------------------------------------------------------------------- examples from shipped files


def example_sources() -> list[str]:
    """The shipped scenarios examples are taken from: paper, cartesian3d, then the rest by name."""
    names = list(shipped_scenarios())
    first = [n for n in ("paper", "cartesian3d") if n in names]
    return first + [n for n in names if n not in first]


def blocks(text: str) -> list[tuple[tuple[str, ...], str]]:
    """(header path, verbatim text) of each table of a TOML file; the lines before the first
    header are the block with the empty path."""
    out: list[tuple[tuple[str, ...], list[str]]] = [((), [])]
    for line in text.splitlines():
        m = HEADER.match(line)
        if m:
            out.append((tuple(p.strip() for p in m.group(1).split(".")), [line]))
        else:
            out[-1][1].append(line)
    result = []
    for path, lines in out:
        while lines and not lines[-1].strip():
            lines.pop()
        if lines:
            result.append((path, "\n".join(lines) + "\n"))
    return result


def _get(tree, path: tuple[str, ...]):
    for part in path:
        if not isinstance(tree, dict) or part not in tree:
            return None
        tree = tree[part]
    return tree


def _shown_keys(sec: Section, tag: str | None, value, own_tables: set[str]) -> set[str]:
    """The keys of section ``sec`` (variant ``tag``) that a block's ``value`` at its path sets,
    without the keys that are sections of their own."""
    if sec.is_list:
        if not isinstance(value, list):
            return set()
        return {k for entry in value if isinstance(entry, dict) and entry.get("type") == tag for k in entry}
    if not isinstance(value, dict) or (tag is not None and value.get("type") != tag):
        return set()
    return set(value) - own_tables


def examples(sec: Section, tag: str | None, own_tables: set[str]) -> list[tuple[str | None, str]]:
    """(shipped scenario or None, TOML) examples of a section or one of its variants: each block of
    a shipped file that sets a key of it no earlier example set; EXTRA_EXAMPLES when none does."""
    out, shown = [], set()
    for name in example_sources():
        for path, text in blocks((_DATA / f"{name}.toml").read_text()):
            if path != sec.path[: len(path)] or (not sec.path and path):
                continue
            keys = _shown_keys(sec, tag, _get(tomllib.loads(text), sec.path), own_tables)
            if keys - shown:
                out.append((name, text))
                shown |= keys
    if not out and (sec.path, tag) in EXTRA_EXAMPLES:
        out.append((None, EXTRA_EXAMPLES[(sec.path, tag)]))
    return out


# ------------------------------------------------------------------------------------- the page


def slug(heading: str) -> str:
    """GitHub's anchor for a heading (the rules tests/test_docs.py checks links against)."""
    text = re.sub(r"<[^>]+>", "", heading).replace("`", "").strip().lower()
    kept = (
        c for c in text if c in " -" or unicodedata.category(c)[0] in "LMN" or unicodedata.category(c) == "Pc"
    )
    return "".join(kept).replace(" ", "-")


def _prose(doc: str | None) -> str:
    """A docstring as one Markdown paragraph (reST ``code`` -> Markdown `code`)."""
    return " ".join((doc or "").split()).replace("``", "`")


def _variant_title(sec: Section, tag: str) -> str:
    return f'{sec.title} `type = "{tag}"`'


def _table(model: str, defs: dict, sec_by_path: dict, path: tuple[str, ...], tag: str | None) -> list[str]:
    d = defs[model]
    doc = d.get("description", "")
    required = set(d.get("required", []))
    rows = ["| key | type | unit | default | allowed | description |", "|---|---|---|---|---|---|"]
    for key, node in d["properties"].items():
        kind, allowed = type_and_allowed(node, defs)
        description = _prose(node.get("description"))
        sub = sec_by_path.get(path + (key,))
        if sub is not None:
            kind = f"[{'array of tables' if sub.is_list else 'table'}](#{slug(sub.title)})"
            allowed = ""
            default = "required" if key in required else "optional"
        elif key in required:
            default = "required"
        else:
            default = "not set" if node.get("default") is None else f"`{toml_value(node['default'])}`"
        if key == "type" and tag is not None:
            description = description or "selects this type"
        rows.append(
            f"| `{key}` | {kind} | {unit(model, key, node, doc)} | {default} | {allowed} | {description} |"
        )
    return rows


def _example_lines(found: list[tuple[str | None, str]]) -> list[str]:
    lines = []
    for name, text in found:
        if name is None:
            lines.append("Example (not from a shipped file; valid on top of `paper.toml`):")
        else:
            lines.append(f"From [`{name}.toml`]({DATA_LINK}/{name}.toml):")
        lines += ["", "```toml", text.rstrip("\n"), "```", ""]
    return lines


def _model_part(sec, model, tag, defs, sec_by_path) -> list[str]:
    lines = []
    if defs[model].get("description"):
        lines += [_prose(defs[model]["description"]), ""]
    lines += _table(model, defs, sec_by_path, sec.path, tag)
    lines.append("")
    own = {p[-1] for p in sec_by_path if len(p) == len(sec.path) + 1 and p[:-1] == sec.path}
    found = examples(sec, tag, own)
    if not found and set(defs[model]["properties"]) - own:
        raise ValueError(
            f"no example for {sec.title}{f' type {tag!r}' if tag else ''}: no shipped scenario "
            f"sets its keys; add one to EXTRA_EXAMPLES in {__name__}"
        )
    return lines + _example_lines(found)


INTRO = """\
# Scenario files

*This page is generated from the validator's own schema,
[`scenarios/schema.py`]({schema}), by
`python -m adaptive_contact.scenarios.reference`: rerun that after a change to the schema (do not
edit this page by hand; `tests/test_scenario_reference.py` fails while the two differ).*

A scenario is one TOML file: a few top-level keys (`name`, `description`), then one table per
part of the set-up (`[robot]`, `[surface]`, `[contact]`, ...). A key whose default is *required*
must be given; any key the schema does not know is an error (the message names the nearest known
key). A table inside a table may be written with its own header (`[sensors.force]`) or as
dotted keys in its parent (`force.noise_std = 0.2` under `[sensors]`); an array of tables
(`[[surface.events]]`) may also be written inline, `events = [{{ type = "shift", ... }}]`.
Where a table is chosen by `type` (the robot, the references, the surface events), each type has
its own keys, listed under it.

The schema's convention for units: *{units}* The **unit** column shows a unit only where the
schema states it (a field name's suffix such as `_deg` or `_hz`, or the model's description);
it stays empty elsewhere. **allowed** is what the validator enforces for that key alone. The
validator's checks across the keys of one table (exactly one of two keys) are stated in the
text above that table; the checks that need the robot's dimension (vector lengths, entries per
joint, a reachable initial contact point) are made when the scenario is built.

Every number is a TOML integer or float: a string such as `"9.81"` or `"nan"`, a boolean, `nan`
and `inf` are refused, and so is a float where a count (`plant_substeps`, `delay_samples`,
`seed`) is asked for. Where a position is asked for, a number stands for the same value on every
axis.

## Limits of a run

Before a run starts its cost is stated (`adaptive-contact run` prints it: control periods,
plant steps, samples kept, memory) and a run past these bounds is refused with one line naming
the keys to change ([`cost.py`](../src/adaptive_contact/cost.py)):

| bound | value |
|---|---|
| plant steps, `duration` × `rate_hz` × `plant_substeps` (sampled) | {max_steps:.0e} |
| output samples, `duration` / `output_dt` (continuous) | {max_steps:.0e} |
| memory of the samples kept | {max_gib:g} GiB (about {per_sample:,} bytes a sample) |

Runs that keep metrics only (`record=False`, or a campaign on the compiled engines) keep no
samples, so only the first bound applies to them. `adaptive-contact run` shows a progress bar
with the time left for runs of more than {progress_from:,} plant steps.

## Extending a scenario

A file may begin with `extends = "name"`, naming a shipped scenario, or a path to another file
(a relative path ending in `.toml` is taken relative to the extending file), and then give
only what differs: tables merge key by key, and any other value, an array included, replaces
the parent's. The result's `name` is the file's name unless it sets one. The shipped fault
scenarios are written this way; [`contact-break.toml`]({data}/contact-break.toml) in full:

```toml
{contact_break}```

A table that changes its `type` (a `[reference.force]` switched from `sinusoid` to `min_jerk`,
say) replaces the parent's table whole instead of merging into it, since the old type's keys
mean nothing to the new one; `[controller]` merges whatever its `type`, since every controller
reads the same table; an error in a key the file inherited names the file that set it.
A run can also change single keys without a file:
`load_scenario("paper", {{"contact.stiffness": 2e4}})`, with the dotted names of this page.

The shipped scenarios, by name:

{shipped}
"""


def _units_convention() -> str:
    """The schema module docstring's paragraph on units."""
    found = [p for p in (schema.__doc__ or "").split("\n\n") if p.strip().startswith("Units")]
    if not found:
        raise ValueError(
            "the docstring of scenarios/schema.py no longer states its units (a 'Units ...' paragraph)"
        )
    return _prose(found[0])


def scenario_reference() -> str:
    """The Markdown text of docs/scenarios.md, from the schema (deterministic)."""
    js = Scenario.model_json_schema()
    defs = {**js["$defs"], "Scenario": {k: v for k, v in js.items() if k != "$defs"}}
    secs = sections(js)
    sec_by_path = {s.path: s for s in secs}

    shipped = "\n".join(
        f"- [`{name}`]({DATA_LINK}/{name}.toml): {desc}" for name, desc in shipped_scenarios().items()
    )
    intro = INTRO.format(
        schema=SCHEMA_LINK,
        data=DATA_LINK,
        units=_units_convention(),
        contact_break=(_DATA / "contact-break.toml").read_text(),
        shipped=shipped,
        max_steps=cost.MAX_PLANT_STEPS,
        max_gib=cost.MAX_MEMORY_BYTES / 2**30,
        per_sample=cost.REFERENCE_BYTES_PER_SAMPLE,
        progress_from=cost.PROGRESS_FROM,
    )
    lines = intro.splitlines() + ["", "## Contents", ""]
    headings = ["Scenario files", "Limits of a run", "Extending a scenario", "Contents"]
    toc, body = [], []
    for sec in secs:
        toc.append(f"- [{sec.title}](#{slug(sec.title)})")
        headings.append(sec.title)
        body += [f"## {sec.title}", ""]
        if sec.path:
            where = "at the top level" if len(sec.path) == 1 else f"in `[{'.'.join(sec.path[:-1])}]`"
            if sec.parent_tag:
                where += f' with `type = "{sec.parent_tag}"`'
            need = "required" if sec.required else "optional"
            what = "An array of tables" if sec.is_list else "A table"
            body += [f"{what} {where}, {need}."]
            if sec.path in SEE_ALSO:
                body[-1] += f" What the keys do: {SEE_ALSO[sec.path]}."
            body.append("")
        if sec.model:
            body += _model_part(sec, sec.model, None, defs, sec_by_path)
            continue
        if sec.same_as is not None:
            links = ", ".join(f"[`{tag}`](#{slug(_variant_title(sec.same_as, tag))})" for tag in sec.variants)
            body += [f"The same types as {sec.same_as.title}, chosen by `type`: {links}.", ""]
            own = set()
            for tag in sec.variants:
                body += _example_lines(examples(sec, tag, own))
            continue
        tags = ", ".join(f"`{tag}`" for tag in sec.variants)
        body += [f"One of {len(sec.variants)} types, chosen by `type`: {tags}.", ""]
        for tag, model in sec.variants.items():
            title = _variant_title(sec, tag)
            toc.append(f"  - [{title}](#{slug(title)})")
            headings.append(title)
            body += [f"### {title}", ""]
            body += _model_part(sec, model, tag, defs, sec_by_path)
    slugs = [slug(h) for h in headings]
    if len(set(slugs)) != len(slugs):
        raise ValueError(f"two headings share an anchor: {sorted(s for s in slugs if slugs.count(s) > 1)}")
    text = "\n".join(lines + toc + [""] + body).rstrip("\n") + "\n"
    return re.sub(r"\n{3,}", "\n\n", text)


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    out = Path(argv[0]) if argv else PAGE
    out.write_text(scenario_reference(), encoding="utf-8")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
