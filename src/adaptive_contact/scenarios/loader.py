"""Reading scenario files: TOML -> validated :class:`Scenario`, with errors a person can act on."""

from __future__ import annotations

import copy
import difflib
import tomllib
import types
import typing
from importlib import resources
from pathlib import Path

from pydantic import BaseModel, ValidationError

from ..errors import ScenarioError, did_you_mean
from .schema import Scenario

_SHIPPED = resources.files("adaptive_contact.scenarios") / "data"


def shipped_files(folder) -> dict[str, str]:
    """Names of the TOML files shipped in ``folder`` (a package resource) and their
    ``description`` lines."""
    out = {}
    for entry in sorted(folder.iterdir(), key=lambda e: e.name):
        if entry.name.endswith(".toml"):
            out[entry.name[:-5]] = tomllib.loads(entry.read_text()).get("description", "")
    return out


def read_named(name_or_path: str | Path, kind: str, folder) -> tuple[str, str, Path | None]:
    """(text, label, the file's folder or None when shipped) of a shipped ``kind`` ("scenario",
    "campaign") by name, or of a file by path; a ScenarioError saying what exists otherwise."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.is_file():  # a folder is never taken for a scenario
        if not p.is_file():
            raise ScenarioError(f"{kind} file {str(p)!r} does not exist")
        try:
            return p.read_text(encoding="utf-8"), p.name, p.resolve().parent
        except UnicodeDecodeError as exc:
            raise ScenarioError(
                f"{kind} file {str(p)!r} is not UTF-8 text (byte {exc.start}); save it as UTF-8 TOML"
            ) from None
    names = shipped_files(folder)
    if str(name_or_path) not in names:
        extra = did_you_mean(str(name_or_path), names)
        raise ScenarioError(
            f"no shipped {kind} named {str(name_or_path)!r}{extra}; shipped: "
            f"{', '.join(names)}; or give a path to a .toml file"
        )
    return (folder / f"{name_or_path}.toml").read_text(), f"{name_or_path}.toml", None


def scenario_ref(name: str, here: Path | None):
    """What a file's reference to a scenario names: a path (relative to ``here``, the referring
    file's folder) when it ends in .toml or is a file there, else a shipped name."""
    ref = Path(name)
    candidate = ref if ref.is_absolute() or here is None else here / ref
    return candidate if (name.endswith(".toml") or candidate.is_file()) else name


def shipped_scenarios() -> dict[str, str]:
    """Names of the scenarios shipped with the package and their one-line descriptions."""
    return shipped_files(_SHIPPED)


def scenario_toml(scenario: Scenario) -> str:
    """The fully resolved scenario as TOML: every section and key with the value the run uses
    (``extends`` followed, overrides applied, defaults filled in). Loading it gives the same
    scenario, so it reproduces a run on its own."""
    import tomli_w

    head = f"# scenario {scenario.name!r}, fully resolved: every value the run uses\n"
    return head + tomli_w.dumps(scenario.model_dump(mode="json", exclude_none=True))


def scenario_text(name_or_path: str | Path) -> str:
    """The TOML text of a shipped scenario or a scenario file."""
    p = Path(name_or_path)
    return p.read_text() if p.is_file() else (_SHIPPED / f"{name_or_path}.toml").read_text()


def resolve(name_or_path: str | Path) -> tuple[dict, str]:
    """Raw TOML dict and a label for messages, from a shipped name or a file path."""
    raw, label, _ = resolve_with_origins(name_or_path)
    return raw, label


#: Tables and arrays nest at most this deep in a scenario or campaign file.
MAX_NESTING = 32


def _depth(node, level: int = 0) -> int:
    if level > MAX_NESTING:
        return level
    if isinstance(node, dict):
        return max((_depth(v, level + 1) for v in node.values()), default=level + 1)
    if isinstance(node, list):
        return max((_depth(v, level + 1) for v in node), default=level + 1)
    return level


def _bracket_depth(text: str) -> int:
    """The deepest nesting of [ and { in ``text``, outside strings and comments: what the TOML
    parser will recurse into (it is checked before parsing, since the parser's recursion can
    fail in ways that are no RecursionError)."""
    depth = best = i = 0
    quote = ""
    while i < len(text):
        c = text[i]
        if quote:
            if c == "\\" and quote[0] == '"':
                i += 2
                continue
            if text.startswith(quote, i):
                i += len(quote)
                quote = ""
                continue
        elif c == "#":
            end = text.find("\n", i)
            i = len(text) if end < 0 else end
            continue
        elif c in "\"'":
            quote = c * 3 if text.startswith(c * 3, i) else c
            i += len(quote)
            continue
        elif c in "[{":
            depth += 1
            best = max(best, depth)
        elif c in "]}":
            depth -= 1
        i += 1
    return best


def parse_toml(text: str, what: str) -> dict:
    """The TOML document ``text`` (``what`` names it in errors), nested at most
    :data:`MAX_NESTING` deep, or a ScenarioError in one line."""
    too_deep = ScenarioError(f"{what} nests tables or arrays too deeply (at most {MAX_NESTING})")
    if _bracket_depth(text) > MAX_NESTING:
        raise too_deep
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{what} is not valid TOML: {exc}") from None
    except (RecursionError, SystemError):
        raise too_deep from None
    if _depth(raw) > MAX_NESTING:
        raise too_deep
    return raw


def resolve_with_origins(name_or_path: str | Path, _chain: tuple = ()) -> tuple[dict, str, dict]:
    """:func:`resolve`, plus where each key came from: key path (a tuple of table keys) -> the
    label of the file that set it, through the ``extends`` chain."""
    p = Path(name_or_path)
    here = str(p.resolve()) if p.is_file() else str(name_or_path)
    if here in _chain:
        names = [Path(c).name for c in (*_chain, here)]
        raise ScenarioError(f"'extends' goes round in a circle: {' -> '.join(names)}; break the cycle")
    _chain = (*_chain, here)
    text, label, _ = read_named(name_or_path, "scenario", _SHIPPED)
    raw = parse_toml(text, f"scenario {label}")
    robot = raw.get("robot")
    if p.is_file() and isinstance(robot, dict) and isinstance(robot.get("urdf"), str):
        urdf = Path(robot["urdf"])
        if urdf.suffix == ".urdf" and not urdf.is_absolute():
            robot["urdf"] = str(p.parent / urdf)  # a relative URDF path is relative to this file
    base = raw.pop("extends", None)
    if base is not None:
        if not isinstance(base, str):
            raise ScenarioError(f"'extends' must name a scenario, got {base!r} (scenario {label})")
        if base == Path(label).stem:
            raise ScenarioError(f"scenario {label} extends itself")
        if p.is_file() and base.endswith(".toml") and not Path(base).is_absolute():
            base = str(p.parent / base)  # a relative path is relative to this file
        parent, _, origins = resolve_with_origins(base, _chain)
        own = {"name": Path(label).stem, **raw}
        return deep_merge(parent, own), label, _merge_origins(origins, parent, own, label)
    return raw, label, _merge_origins({}, {}, raw, label)


#: Tables whose ``type`` does not change their keys: every controller shares one [controller].
SHARED_TYPE_TABLES = ("controller",)


def _replaces(old, new, key=None) -> bool:
    """A table whose ``type`` changes replaces the parent's table instead of merging into it."""
    if key in SHARED_TYPE_TABLES or not (isinstance(old, dict) and isinstance(new, dict)):
        return False
    return new.get("type", old.get("type")) != old.get("type")


def deep_merge(base: dict, over: dict) -> dict:
    """``over`` laid on ``base``: tables merge key by key, other values (lists too) replace, and
    a table that changes its ``type`` (e.g. a reference from sinusoid to min_jerk) replaces the
    parent's table whole, since the old type's keys mean nothing to the new one; [controller]
    merges whatever its type, since every controller reads the same table."""
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict) and not _replaces(out[key], value, key):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _merge_origins(origins: dict, base: dict, over: dict, label: str, prefix: tuple = ()) -> dict:
    """The origins of ``deep_merge(base, over)``: ``over``'s keys from ``label``, the others as
    in ``origins``; a value that replaces a table takes none of its keys' origins along."""
    out = dict(origins)
    for key, value in over.items():
        path, old = (*prefix, key), base.get(key)
        merged = isinstance(value, dict) and isinstance(old, dict) and not _replaces(old, value, key)
        if not merged:
            out = {k: v for k, v in out.items() if k[: len(path)] != path}
        out[path] = label
        if isinstance(value, dict):
            out = _merge_origins(out, old if merged else {}, value, label, path)
    return out


_ATOMS = (str, int, float, bool, type(None))


def _tree_copy(x):
    """A copy of a scenario's raw tree: every dict and list copied, numbers and strings shared,
    anything else deep-copied (copy.deepcopy of the whole tree, with its memo of every object,
    took a third of a variant's build)."""
    kind = type(x)
    if kind is dict:
        return {k: _tree_copy(v) for k, v in x.items()}
    if kind is list:
        return [_tree_copy(v) for v in x]
    if kind in _ATOMS:
        return x
    return copy.deepcopy(x)


def set_field(raw: dict, dotted: str, value) -> dict:
    """Copy of ``raw`` with the field at ``dotted`` (e.g. "controller.alpha", "controller.D.0")
    set to ``value``."""
    out = _tree_copy(raw)
    _set_in(out, dotted, value)
    return out


def set_fields(raw: dict, fields: dict) -> dict:
    """Copy of ``raw`` with every dotted field of ``fields`` set in order, as :func:`set_field`
    one after the other sets them, with one copy of ``raw`` (each value copied as it is set, so
    that a later field inside it does not write into the caller's object). The KeyError,
    IndexError, ValueError or TypeError of a field that cannot be set carries its key as
    ``exc.field``."""
    out = _tree_copy(raw)
    for key, value in fields.items():
        try:
            _set_in(out, key, _tree_copy(value))
        except (KeyError, IndexError, ValueError, TypeError) as exc:
            exc.field = key
            raise
    return out


def _set_in(node, dotted: str, value) -> None:
    parts = dotted.split(".")
    for part in parts[:-1]:
        node = node[int(part)] if isinstance(node, list) else node.setdefault(part, {})
    last = parts[-1]
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value


def load_scenario(name_or_path: str | Path, overrides: dict | None = None) -> Scenario:
    """Load and validate a scenario by shipped name ("paper") or path; ``overrides`` maps dotted
    field names to values applied before validation."""
    raw, label, origins = resolve_with_origins(name_or_path)
    raw = set_fields(raw, overrides or {})
    for key in overrides or {}:
        origins[tuple(p for p in key.split(".") if not p.isdigit())] = "an override"
    return validate(raw, label, origins)


def validate(raw: dict, label: str = "<dict>", origins: dict | None = None) -> Scenario:
    """The validated Scenario of ``raw``; a ScenarioError naming each problem, and for a key a
    parent file set (``origins`` of :func:`resolve_with_origins`), that file."""
    try:
        return Scenario.model_validate(raw)
    except ValidationError as exc:
        errors = _relevant(exc.errors(), raw)
        lines = [_describe(err) + _inherited(err["loc"], origins or {}, label) for err in errors]
        msg = "; ".join(dict.fromkeys(lines))
        raise ScenarioError(f"{msg} (scenario {label})") from None


def _inherited(loc: tuple, origins: dict, label: str) -> str:
    """' (set in paper.toml)' when the key at ``loc`` came from another file than ``label``."""
    path: list[str] = []
    model: typing.Any = Scenario
    for part in (str(p) for p in loc):
        nxt = _child(model, part)
        if part.isdigit():
            break
        if nxt is not _TAG:
            path.append(part)
            model = nxt
    for n in range(len(path), 0, -1):
        origin = origins.get(tuple(path[:n]))
        if origin is not None:
            return "" if origin == label else f" (set in {origin})"
    return ""


def _is_branch(part) -> bool:
    """A pydantic location part naming a member of an untagged union ('constrained-float',
    'list[constrained-float]'), not a key or an index."""
    return isinstance(part, str) and not part.isidentifier() and not part.isdigit()


def _relevant(errors: list, raw) -> list:
    """The errors of an untagged union (a number or a list) on the branch the input took: a
    number that is too big is not also 'not a valid list'."""
    out = []
    for err in errors:
        loc = list(err["loc"])
        keep = True
        for i, part in enumerate(loc):
            if _is_branch(part):
                value = _lookup(raw, [p for p in loc[:i] if not _is_branch(p)])
                listy = part.startswith(("list[", "tuple["))
                keep = isinstance(value, list | tuple) == listy
                break
        if keep:
            out.append({**err, "loc": tuple(p for p in loc if not _is_branch(p))})
    return out or errors


def _lookup(node, path):
    """The value at a pydantic location in the raw tree (union tags, which are no keys, skipped)."""
    for part in path:
        if isinstance(node, dict):
            if part in node:
                node = node[part]
        elif isinstance(node, list) and str(part).isdigit() and int(part) < len(node):
            node = node[int(part)]
        else:
            return None
    return node


def _where(loc: tuple) -> tuple[str, str]:
    """'[section.sub]' and the key name, from a pydantic location (union tags dropped)."""
    parts = [str(p) for p in loc]
    cleaned = []
    model: typing.Any = Scenario
    for p in parts:
        nxt = _child(model, p)
        if nxt is _TAG:
            continue
        if p.isdigit() and cleaned:
            cleaned[-1] += f"[{p}]"  # list entry: "D[1]", not a key named "1"
        else:
            cleaned.append(p)
        model = nxt
    key = cleaned[-1] if cleaned else ""
    section = ".".join(cleaned[:-1])
    return (f"[{section}]" if section else "top level"), key


_TAG = object()


def _members(tp):
    origin = typing.get_origin(tp)
    if origin is typing.Annotated:
        return _members(typing.get_args(tp)[0])
    if origin in (typing.Union, types.UnionType):
        out = []
        for a in typing.get_args(tp):
            out.extend(_members(a))
        return out
    return [tp]


def _child(model, part):
    """Type found one step down ``part`` from ``model``; _TAG for a union's tag; None if unknown."""
    if model is None:
        return None
    for m in _members(model):
        if isinstance(m, type) and issubclass(m, BaseModel):
            if part in m.model_fields:
                return m.model_fields[part].annotation
            tag = m.model_fields.get("type")
            if tag is not None and part in typing.get_args(tag.annotation):
                return _TAG
        origin = typing.get_origin(m)
        if origin in (list, tuple) and part.isdigit():
            args = typing.get_args(m)
            return args[0] if args else None
    # a union member chosen by tag: descend into the member whose tag matches
    return None


def _model_at(loc: tuple):
    model: typing.Any = Scenario
    tag = None
    for p in [str(x) for x in loc]:
        nxt = _child(model, p)
        if nxt is _TAG:
            tag = p
            continue
        model = nxt
    members = [m for m in _members(model) if isinstance(m, type) and issubclass(m, BaseModel)]
    if tag is not None:
        tagged = [m for m in members if tag in typing.get_args(m.model_fields["type"].annotation)]
        members = tagged or members
    return members[0] if members else None


def _describe(err: dict) -> str:
    loc = tuple(err["loc"])
    where, key = _where(loc)
    kind = err["type"]
    given = err.get("input")
    ctx = err.get("ctx") or {}
    if kind == "extra_forbidden":
        parent = _model_at(loc[:-1])
        names = list(parent.model_fields) if parent else []
        did = did_you_mean(key, names)
        allowed = f"; allowed: {', '.join(names)}" if names else ""
        return f"unknown key {key!r} in {where}{did}{allowed}"
    if kind == "missing":
        return f"missing key {key!r} in {where}"
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        op = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<", "less_than_equal": "<="}[
            kind
        ]
        bound = next(iter(ctx.values()), "?")
        return f"{where} {key} must be {op} {bound}, got {given!r}"
    if kind == "finite_number":
        return f"{where} {key} must be a finite number, got {given!r}"
    if kind == "union_tag_invalid":
        return f"{where} {key}: unknown type {ctx.get('tag')!r}; expected one of {ctx.get('expected_tags')}"
    if kind == "union_tag_not_found":
        return f"{where} {key}: missing 'type' (one of the allowed kinds)"
    if kind == "value_error":
        section = f"[{key}]" if where == "top level" else f"{where[:-1]}.{key}]"
        return f"{section if key else where}: {err['msg'].removeprefix('Value error, ')}"
    if kind.endswith("_type") or kind.endswith("_parsing"):
        return f"{where} {key}: {err['msg'].lower()}, got {given!r}"
    return f"{where} {key}: {err['msg']}, got {given!r}"


def check_field(dotted: str, where: str) -> None:
    """ScenarioError unless ``dotted`` names a field of the scenario schema."""
    model: typing.Any = Scenario
    done: list[str] = []
    for part in dotted.split("."):
        nxt = _child(model, part) if part else None
        if nxt is None or nxt is _TAG:
            names = [
                n
                for m in _members(model)
                if isinstance(m, type) and hasattr(m, "model_fields")
                for n in m.model_fields
            ]
            names = list(dict.fromkeys(names))
            parent = f"[{'.'.join(done)}]" if done else "the top level"
            if not names:
                raise ScenarioError(
                    f"unknown field {dotted!r} in {where}: {parent} has no sub-field "
                    f"{part!r} (it is a value, or a list that takes an index)"
                )
            hint = difflib.get_close_matches(part, names, n=1)
            did = f" (did you mean {'.'.join([*done, hint[0]])!r}?)" if hint else ""
            raise ScenarioError(
                f"unknown field {dotted!r} in {where}: no key {part!r} in {parent}{did}; "
                f"allowed: {', '.join(names)}"
            )
        done.append(part)
        model = nxt
