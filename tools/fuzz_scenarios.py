"""Scenario-file fuzzer: no input may crash the simulator, hang it or make it lie (issue 11).

The shipped scenario files are mutated (value types, non-finite, huge and tiny numbers, vector
lengths, removed and unknown keys and sections, ``extends`` cycles, bytes that are not UTF-8,
truncation, bound-busting simulation keys) and each mutated file is loaded, validated and built
as it is, in a worker process with a timeout and a memory cap. Up to ``--runs-max`` of the
accepted ones are then simulated (capped at ``--duration`` s) and the run's outcome is checked
against its time series; ``--cli`` of them also go through ``adaptive-contact run``.

Classes: ``clean_error`` (the project's own error, one line), ``built`` (accepted, not run),
``ran`` (accepted, simulated, every check holds), ``traceback`` (any other exception, or a
message of several lines), ``hang`` (past the timeout), ``unbounded`` (MemoryError under the
cap, or accepted with more work than ``--work-limit`` samples), ``crash`` (the worker died) and
``contradiction`` (the outcome, metrics.json or run.json disagree with the run).

    .venv/bin/python tools/fuzz_scenarios.py --files 2200 --runs-max 400 --report fuzz.json
"""

from __future__ import annotations

import argparse
import copy
import datetime as dt
import json
import math
import multiprocessing as mp
import multiprocessing.connection as mpc
import os
import random
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
import traceback
import types
import typing
import warnings
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomli_w
from pydantic import BaseModel

import adaptive_contact as ac
from adaptive_contact.errors import ScenarioError, SimulationError, SingularityError
from adaptive_contact.outcome import DEFAULT_CRITERIA
from adaptive_contact.scenarios import loader, schema

PROJECT_ERRORS = (ScenarioError, SimulationError, SingularityError)
FAILURE_CLASSES = ("traceback", "hang", "unbounded", "crash", "contradiction")
CLASSES = ("clean_error", "built", "ran", *FAILURE_CLASSES)
MAIN = "case.toml"
SELF = b"@SELF@"
GiB = 1 << 30

NAN, INF = math.nan, math.inf
NON_FINITE = [NAN, INF, -INF]
HUGE = [1e300, -1e300, 1e12, 1.7976931348623157e308, 2**63 - 1, 10**30]
TINY = [1e-300, 5e-324, 0, 0.0, -0.0, -1.0, -1e-12]
WRONG_TYPES = ["text", "", True, False, [], [1.0, 2.0], {"x": 1.0}, {}, dt.datetime(2024, 1, 1, 12), "1e3"]
WILD = [0.0, -1.0, 1e300, -1e300, NAN, INF, -INF, 1e-300, 1e12]
SCALES = [1e-6, 1e-3, 0.1, 0.5, 2.0, 10.0, 1e3, 1e6, -1.0]
BAD_BYTES = [b"\xff", b"\xfe\xff", b"\xc3\x28", b"\x80", b"\xed\xa0\x80", b"\x00", "\u00e9".encode("latin-1")]

SAMPLED_ONLY = ("sensors", "safety", "actuators", "simulation.jitter")
BOUNDS: dict[str, list] = {
    "simulation.rate_hz": [1e12, 1e9, INF, 1e-300, 5e-324, 1e-3, 3.0, 7.0],
    "simulation.duration": [1e300, INF, 1e-300, 5e-324, 1e9, 1e-9],
    "simulation.output_dt": [1e-300, 5e-324, 1e-12, INF, 1e300, 0.7],
    "simulation.plant_substeps": [10**12, 2**63 - 1, 10**9, 10**30],
    "simulation.jitter": [0.999999999, 1 - 1e-16, 0.9],
    "simulation.rtol": [1e-300, 5e-324, 1e300, INF],
    "simulation.atol": [1e-300, 1e300, INF],
    "simulation.seed": [2**63 - 1, -(2**63), 10**30],
    "sensors.seed": [2**63 - 1, -(2**63), 10**30],
    "sensors.force.delay_samples": [10**12, 2**62, 10**9, 2**63 - 1],
    "sensors.force.nan_bursts": [[[0.0, 2**62]], [[1e300, 1]], [[0.0, 10**9]], [[INF, 1]]],
    "sensors.force.noise_std": [1e300, INF],
    "sensors.force.resolution": [1e-300, 5e-324, 1e300, INF],
    "safety.max_invalid": [2**63 - 1, 10**30],
    "safety.recover_samples": [2**63 - 1, 10**30],
    "safety.force_filter_hz": [1e300, INF, 1e-300],
    "safety.contact_lost_time": [1e300, INF],
    "safety.blend_time": [1e-300, INF],
    "safety.approach_speed": [1e300, INF],
    "safety.tau_max": [1e-300, INF],
    "safety.stiffness_limit_rate_hz": [1e-300, INF],
    "actuators.tau_max": [1e-300, INF, 1e300],
    "contact.stiffness": [1e300, INF, 1e-300],
    "contact.exponent": [1e300, 1e-300, INF, 50.0],
    "fingertip.radius": [1e300, INF, 1e-300],
    "controller.mu": [INF, 1e-300, 1e300],
    "controller.epsilon": [INF, 1e-300],
}

DICT_KINDS = {
    "type": 3,
    "nonfinite": 3,
    "huge": 3,
    "tiny": 3,
    "scale": 12,
    "vector": 3,
    "remove_key": 2,
    "remove_section": 1,
    "unknown_key": 2,
    "bounds": 7,
    "reference": 7,
    "events": 7,
    "deep": 1,
    "settled": 8,
}
EXTENDS_KINDS = (
    "self",
    "self-stem",
    "self-absolute",
    "pair",
    "triple",
    "missing",
    "non-string",
    "folder",
    "broken",
)
TEXT_KINDS = {"bytes": 2, "truncate": 2, "lines": 2, "extends": 3}
KINDS = (*DICT_KINDS, *TEXT_KINDS)


# --------------------------------------------------------------------------- bases and paths


@dataclass(frozen=True)
class Base:
    """A shipped scenario: its own text, its raw table and its table with ``extends`` followed."""

    name: str
    text: str
    raw: dict
    resolved: dict
    settled: dict


def warm_up() -> None:
    """Compile (or load from numba's cache) every jitted function a run uses, in this process,
    before any worker is forked: the workers then inherit compiled code and never compile or
    read the cache concurrently, which on a cold cache can fail inside numba."""
    for name in sorted(loader.shipped_scenarios()):
        for mode in ("sampled", "continuous"):
            try:
                sc = ac.load_scenario(name, {"simulation.duration": 0.01, "simulation.mode": mode})
                ac.build(sc).simulate()
            except Exception:  # a shipped set-up that has no such mode
                continue


def base_names() -> list[str]:
    """The shipped scenarios' names, sorted (load_bases' keys, without building anything)."""
    return sorted(loader.shipped_files(loader._SHIPPED))


def load_bases() -> dict[str, Base]:
    """The shipped scenarios, by name."""
    folder = loader._SHIPPED
    out = {}
    for name in loader.shipped_files(folder):
        text = (folder / f"{name}.toml").read_text()
        out[name] = Base(name, text, tomllib.loads(text), loader.resolve(name)[0], settled_overlay(name))
    return out


def settled_overlay(name: str) -> dict:
    """Keys that start a shipped scenario at rest on its references with exact estimates (constant
    f_d = the initial force, p_d = the contact point), so that a short run can converge."""
    try:
        sc = ac.load_scenario(name)
        setup = ac.build(sc)
    except Exception:
        return {}
    if sc.initial.contact_point is None:
        return {}
    theta1 = float(setup.contact.theta(0.0)[1])
    estimates = {"stiffness": sc.contact.stiffness, "theta1": theta1, "delta_F": 0.0}
    if sc.surface.angle_deg is not None:
        estimates["normal_angle_deg"] = sc.surface.angle_deg
    else:
        estimates["normal"] = setup.contact.surface.normal.tolist()
    return {
        "reference": {
            "force": {"type": "constant", "value": sc.initial.force},
            "position": {"type": "constant", "value": list(sc.initial.contact_point)},
        },
        "estimates": estimates,
    }


def _members(tp) -> list:
    origin = typing.get_origin(tp)
    if origin is typing.Annotated:
        return _members(typing.get_args(tp)[0])
    if origin in (typing.Union, types.UnionType):
        return [m for a in typing.get_args(tp) for m in _members(a)]
    return [tp]


def schema_paths() -> list[tuple[str, ...]]:
    """Every leaf field of the scenario schema as a key path (tagged unions: all members)."""
    out: list[tuple[str, ...]] = []

    def walk(model, prefix):
        for name, f in model.model_fields.items():
            subs = [m for m in _members(f.annotation) if isinstance(m, type) and issubclass(m, BaseModel)]
            if subs:
                for m in subs:
                    walk(m, (*prefix, name))
            elif (*prefix, name) not in out:
                out.append((*prefix, name))

    walk(schema.Scenario, ())
    return out


def leaf_paths(doc, prefix=()) -> list[tuple]:
    """Key paths to every value in ``doc``: tables, lists and their entries."""
    out = []
    items = doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(doc, list) else ()
    for key, value in items:
        path = (*prefix, key)
        out.append(path)
        if isinstance(value, dict | list):
            out.extend(leaf_paths(value, path))
    return out


def table_paths(doc, prefix=()) -> list[tuple]:
    """Key paths to every table in ``doc`` (the top level is ``()``)."""
    out = [prefix]
    items = doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(doc, list) else ()
    for key, value in items:
        if isinstance(value, dict | list):
            sub = table_paths(value, (*prefix, key))
            out.extend(sub if isinstance(value, dict) else sub[1:])
    return out


def get_at(doc, path, default=None):
    node = doc
    for key in path:
        try:
            node = node[key]
        except (KeyError, IndexError, TypeError):
            return default
    return node


def set_at(doc: dict, path: tuple, value) -> None:
    node = doc
    for key in path[:-1]:
        if isinstance(node, list):
            node = node[key]
        else:
            if not isinstance(node.get(key), dict | list):
                node[key] = {}
            node = node[key]
    last = path[-1]
    if isinstance(node, list):
        if last < len(node):
            node[last] = value
        else:
            node.append(value)
    else:
        node[last] = value


def del_at(doc: dict, path: tuple) -> None:
    parent = get_at(doc, path[:-1])
    if isinstance(parent, dict):
        parent.pop(path[-1], None)
    elif isinstance(parent, list) and path[-1] < len(parent):
        del parent[path[-1]]


def dotted(path) -> str:
    return ".".join(str(p) for p in path) or "<top level>"


def _clip(text: str, n: int) -> str:
    return text if len(text) <= n else text[: n - 3] + "..."


def _fmt(value) -> str:
    return _clip(repr(value), 60)


# --------------------------------------------------------------------------- cases


@dataclass
class Case:
    """One mutated scenario: its files (name -> bytes), the main file and how it was made."""

    ident: str
    base: str
    mutations: list[str] = field(default_factory=list)
    keys: list[str] = field(default_factory=list)
    files: dict[str, bytes] = field(default_factory=dict)
    overlay: dict | None = None
    tail: bytes = b""

    def write(self, root: Path) -> Path:
        """The case's files in a folder of their own under ``root``; the main file's path."""
        folder = Path(root) / self.ident
        shutil.rmtree(folder, ignore_errors=True)
        folder.mkdir(parents=True)
        for name, data in self.files.items():
            (folder / name).write_bytes(data.replace(SELF, str(folder / MAIN).encode()))
        return folder / MAIN

    def __repr__(self) -> str:
        return f"Case({self.ident!r}, base={self.base!r}, mutations={self.mutations!r})"

    def text(self) -> str:
        """The files as text, for a report (bytes that are not UTF-8 escaped)."""
        parts = []
        for name, data in self.files.items():
            head = f"# --- {name}\n" if len(self.files) > 1 else ""
            parts.append(head + data.decode("utf-8", errors="backslashreplace"))
        return "\n".join(parts)

    def snippet(self) -> str | None:
        """The case as ``extends`` of its shipped base plus the keys it sets, when it is that."""
        if self.overlay is None:
            return None
        return f"extends = {json.dumps(self.base)}\n" + dump_toml(self.overlay)


def dump_toml(doc: dict) -> str:
    return tomli_w.dumps(doc)


class Mutator:
    """Makes cases from the shipped scenarios with one ``random.Random``."""

    def __init__(self, bases: dict[str, Base], rng: random.Random):
        self.bases = bases
        self.rng = rng
        self.fields = schema_paths()

    def case(self, ident: str, base: str | None = None, kinds: list[str] | None = None) -> Case:
        rng = self.rng
        base = base or rng.choice(sorted(self.bases))
        if kinds is None:
            n = rng.choices([1, 2, 3], [7, 2, 1])[0]
            kinds = rng.choices(list(KINDS), [*DICT_KINDS.values(), *TEXT_KINDS.values()], k=n)
        b = self.bases[base]
        use_raw = "extends" in b.raw and rng.random() < 0.3
        doc = copy.deepcopy(b.raw if use_raw else b.resolved)
        case = Case(ident, base)
        overlay: dict | None = {}
        for kind in sorted((k for k in kinds if k in DICT_KINDS), key=lambda k: k != "settled"):
            touched = getattr(self, f"_{kind}")(doc, case)
            if touched is None:
                overlay = None
            elif overlay is not None:
                for path in touched:
                    part = _overlay_prefix(doc, path)
                    value = get_at(doc, part, _MISSING)
                    if value is _MISSING:
                        overlay = None
                        break
                    set_at(overlay, part, copy.deepcopy(value))
        try:
            data = dump_toml(doc).encode()
        except Exception as exc:  # a value the writer cannot write
            case.mutations.append(f"tomli_w could not write the table ({type(exc).__name__})")
            data = b.text.encode()
            overlay = None
        case.files = {MAIN: data + case.tail}
        for kind in [k for k in kinds if k in TEXT_KINDS]:
            getattr(self, f"_{kind}")(case)
            overlay = None
        if not case.mutations:
            case.mutations.append("none")
        case.overlay = overlay or None
        return case

    # value mutations: each returns the key paths it set, or None when it removed something

    def _pick_path(self, doc, numeric=False, lists=False) -> tuple:
        rng = self.rng
        existing = leaf_paths(doc)
        if numeric:
            existing = [p for p in existing if _is_number(get_at(doc, p))]
        if lists:
            existing = [p for p in existing if isinstance(get_at(doc, p), list)]
        if existing and (numeric or lists or rng.random() < 0.6):
            return rng.choice(existing)
        return rng.choice(self.fields)

    def _set(self, doc, case, path, value, kind) -> list[tuple]:
        old = get_at(doc, path, _MISSING)
        set_at(doc, path, value)
        was = "unset" if old is _MISSING else _fmt(old)
        case.mutations.append(f"{kind}: {dotted(path)} = {_fmt(value)} (was {was})")
        case.keys.append(dotted(path))
        return [path]

    def _type(self, doc, case):
        return self._set(doc, case, self._pick_path(doc), self.rng.choice(WRONG_TYPES), "type")

    def _nonfinite(self, doc, case):
        return self._set(doc, case, self._pick_path(doc), self.rng.choice(NON_FINITE), "nonfinite")

    def _huge(self, doc, case):
        return self._set(doc, case, self._pick_path(doc), self.rng.choice(HUGE), "huge")

    def _tiny(self, doc, case):
        return self._set(doc, case, self._pick_path(doc), self.rng.choice(TINY), "tiny")

    def _scale(self, doc, case):
        path = self._pick_path(doc, numeric=True)
        old = get_at(doc, path, 1.0)
        old = old if _is_number(old) else 1.0
        return self._set(doc, case, path, float(old) * self.rng.choice(SCALES), "scale")

    def _vector(self, doc, case):
        rng = self.rng
        path = self._pick_path(doc, lists=rng.random() < 0.7)
        old = get_at(doc, path)
        items = old if isinstance(old, list) and old else [old if isinstance(old, int | float) else 0.1]
        n = rng.choice([0, 1, 2, 3, 4])
        value = [copy.deepcopy(items[i % len(items)]) for i in range(n)]
        if rng.random() < 0.15:
            value = [value]
        return self._set(doc, case, path, value, "vector")

    def _remove_key(self, doc, case):
        paths = [p for p in leaf_paths(doc) if not isinstance(p[-1], int)]
        if not paths:
            return []
        path = self.rng.choice(paths)
        del_at(doc, path)
        case.mutations.append(f"remove_key: {dotted(path)}")
        case.keys.append(dotted(path))
        return None

    def _remove_section(self, doc, case):
        paths = [p for p in table_paths(doc) if p]
        if not paths:
            return []
        path = self.rng.choice(paths)
        del_at(doc, path)
        case.mutations.append(f"remove_section: [{dotted(path)}]")
        case.keys.append(dotted(path))
        return None

    def _unknown_key(self, doc, case):
        rng = self.rng
        table = rng.choice(table_paths(doc))
        node = get_at(doc, table)
        names = [k for k in node if isinstance(k, str)] if isinstance(node, dict) else []
        name = rng.choice(["extra", "version", "rate", "units", "notes"])
        if names and rng.random() < 0.6:
            near = rng.choice(names)
            near = rng.choice([near[:-1], near + near[-1], near.upper(), near.replace("_", "-")])
            name = near if near and near not in names else name
        while name in names:
            name += "_x"
        return self._set(doc, case, (*table, name), rng.choice([1.0, "x", True, [1.0]]), "unknown_key")

    def _bounds(self, doc, case):
        rng = self.rng
        key = rng.choice(sorted(BOUNDS))
        path = tuple(key.split("."))
        touched = self._set(doc, case, path, rng.choice(BOUNDS[key]), "bounds")
        if key.startswith(SAMPLED_ONLY) or key in ("simulation.rate_hz", "simulation.plant_substeps"):
            if rng.random() < 0.8:
                touched += self._set(doc, case, ("simulation", "mode"), "sampled", "mode")
        elif key in ("simulation.output_dt", "simulation.rtol", "simulation.atol") and rng.random() < 0.8:
            touched += self._set(doc, case, ("simulation", "mode"), "continuous", "mode")
        return touched

    def _reference(self, doc, case):
        rng = self.rng
        which = rng.choice(["force", "position"])
        dim = 0 if which == "force" else _position_dim(doc)
        if dim and rng.random() < 0.1:
            dim = rng.choice([1, 2, 3, 4])
        centre = get_at(doc, ("reference", "position", "offset"), [0.39, 0.2, 0.14][: max(dim, 1)])
        traj = random_trajectory(rng, dim, centre)
        return self._set(doc, case, ("reference", which), traj, "reference")

    def _events(self, doc, case):
        rng = self.rng
        events = [random_event(rng, _position_dim(doc)) for _ in range(rng.choice([1, 1, 2, 3]))]
        old = get_at(doc, ("surface", "events"), [])
        value = (list(old) if isinstance(old, list) and rng.random() < 0.5 else []) + events
        return self._set(doc, case, ("surface", "events"), value, "events")

    def _settled(self, doc, case):
        overlay = self.bases[case.base].settled
        if not overlay:
            return []
        for section, table in overlay.items():
            doc[section] = copy.deepcopy(table)
        case.mutations.append("settled: references constant at the initial state, estimates exact")
        return [(section,) for section in overlay]

    def _deep(self, doc, case):
        depth = self.rng.choice([40, 200, 1200])
        if isinstance(doc.get("reference"), dict):
            doc["reference"].pop("force", None)
        else:
            doc.pop("reference", None)
        inner = '{ type = "constant", value = 9.0 }'
        terms = '{ type = "sum", terms = [' * depth + inner + "] }" * depth
        case.tail += f'\n[reference.force]\ntype = "sum"\nterms = [{terms}]\n'.encode()
        case.mutations.append(f"deep: reference.force a sum of sums {depth} levels deep")
        case.keys.append("reference.force")
        return None

    # file mutations: bytes, truncation, lines, extends

    def _bytes(self, case):
        rng = self.rng
        data = case.files[MAIN]
        how = rng.choice(["insert", "insert", "latin-1", "bom", "utf-16", "empty", "cr"])
        if how == "insert":
            bad = rng.choice(BAD_BYTES)
            at = rng.randrange(len(data) + 1)
            data = data[:at] + bad + data[at:]
            what = f"inserted {bad!r} at byte {at}"
        elif how == "latin-1":
            text = data.decode("utf-8", "replace").replace('description = "', 'description = "caf\u00e9 ', 1)
            data = text.encode("latin-1", "replace")
            if b"\xe9" not in data:
                data = b'description = "caf\xe9"\n' + data
            what = "saved as latin-1 with an e-acute"
        elif how == "bom":
            data = b"\xef\xbb\xbf" + data
            what = "UTF-8 byte-order mark"
        elif how == "utf-16":
            data = data.decode("utf-8", "replace").encode("utf-16")
            what = "saved as UTF-16"
        elif how == "empty":
            data = rng.choice([b"", b"\n", b"   \n\t\n"])
            what = f"file replaced by {data!r}"
        else:
            data = data.replace(b"\n", b"\r", rng.randint(1, 3))
            what = "a bare CR for a newline"
        case.files[MAIN] = data
        case.mutations.append(f"bytes: {what}")

    def _truncate(self, case):
        data = case.files[MAIN]
        at = self.rng.randrange(len(data)) if data else 0
        case.files[MAIN] = data[:at]
        case.mutations.append(f"truncate: at byte {at} of {len(data)}")

    def _lines(self, case):
        rng = self.rng
        lines = case.files[MAIN].split(b"\n")
        i = rng.randrange(len(lines))
        how = rng.choice(["delete", "duplicate", "swap"])
        if how == "delete":
            del lines[i]
        elif how == "duplicate":
            lines.insert(i, lines[i])
        else:
            j = rng.randrange(len(lines))
            lines[i], lines[j] = lines[j], lines[i]
        case.files[MAIN] = b"\n".join(lines)
        case.mutations.append(f"lines: {how} line {i + 1}")

    def _extends(self, case):
        rng = self.rng
        body = re.sub(rb"(?m)^extends\s*=.*\n", b"", case.files[MAIN])
        how = rng.choice(EXTENDS_KINDS)
        line = {
            "self": '"case.toml"',
            "self-stem": '"case"',
            "self-absolute": '"@SELF@"',
            "pair": '"other.toml"',
            "triple": '"b.toml"',
            "missing": rng.choice(['"nope.toml"', '"no-such-scenario"', '""']),
            "non-string": rng.choice(["3", '["paper"]', "{ name = 'paper' }", "true", "nan"]),
            "folder": rng.choice(['"."', '".."', '"/"']),
            "broken": '"broken.toml"',
        }[how]
        case.files = {MAIN: f"extends = {line}\n".encode() + body}
        if how == "pair":
            case.files["other.toml"] = b'extends = "case.toml"\n' + body
        elif how == "triple":
            case.files["b.toml"] = b'extends = "c.toml"\n'
            case.files["c.toml"] = b'extends = "case.toml"\n'
        elif how == "broken":
            case.files["broken.toml"] = rng.choice([b"[robot\n", b'extends = "paper"\n\xff\n', b"x = \n"])
        shown = "its own absolute path" if how == "self-absolute" else line
        case.mutations.append(f"extends: {how} (extends = {shown})")
        case.keys.append("extends")


_MISSING = object()


def _overlay_prefix(doc, path: tuple) -> tuple:
    """The shortest prefix of ``path`` that an ``extends`` overlay can set as a whole: up to a
    list, or the table whose ``type`` it sets."""
    out = []
    for key in path:
        if isinstance(key, int):
            break
        out.append(key)
        if isinstance(get_at(doc, tuple(out)), list):
            break
    if out and out[-1] == "type" and len(out) > 1:
        out.pop()
    return tuple(out)


def _is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _position_dim(doc) -> int:
    robot = doc.get("robot") if isinstance(doc, dict) else None
    if isinstance(robot, dict) and robot.get("type") == "cartesian":
        masses = robot.get("masses", [0, 0, 0])
        return len(masses) if isinstance(masses, list) and len(masses) in (2, 3) else 3
    return 2


def _number(rng, lo, hi, wild=0.2):
    return rng.choice(WILD) if rng.random() < wild else round(rng.uniform(lo, hi), 4)


def random_trajectory(rng: random.Random, dim: int, centre, depth: int = 0) -> dict:
    """A reference table of a random type: scalar (dim 0, force) or dim-vector values near
    ``centre`` (position), now and then wild."""
    centre = centre if isinstance(centre, list) else [0.4, 0.2, 0.1]

    def value(spread=1.0):
        if dim == 0:
            return _number(rng, 4.0, 12.0)
        if rng.random() < 0.1:
            return _number(rng, -1.0, 1.0)
        return [
            (float(centre[i % len(centre)]) if isinstance(centre[i % len(centre)], int | float) else 0.3)
            + _number(rng, -0.02, 0.02, 0.05) * spread
            for i in range(dim)
        ]

    kinds = ["constant", "sinusoid", "min_jerk", "ramp", "step", "piecewise_linear"]
    kind = rng.choice(kinds + (["sum"] if depth < 2 else []))
    if kind == "constant":
        return {"type": kind, "value": value()}
    if kind == "sinusoid":
        if dim == 0:
            amp = rng.choice([0.0, 1.0, 3.0, _number(rng, -10.0, 10.0)])
        else:
            amp = [_number(rng, 0.0, 0.05, 0.05) for _ in range(dim)]
        return {
            "type": kind,
            "offset": value(),
            "amplitude": amp,
            "omega": _number(rng, 0.0, 20.0),
            "phase_deg": _number(rng, -180.0, 180.0),
        }
    if kind in ("min_jerk", "ramp"):
        return {
            "type": kind,
            "start": value(),
            "end": value(),
            "duration": _number(rng, 0.01, 0.5),
            "t0": _number(rng, 0.0, 0.2),
        }
    if kind == "step":
        return {
            "type": kind,
            "start": value(),
            "end": value(),
            "time": _number(rng, 0.0, 0.25),
            "rise_time": _number(rng, 0.001, 0.1),
        }
    if kind == "piecewise_linear":
        n = rng.choice([2, 3, 4])
        times = sorted(_number(rng, 0.0, 0.3) for _ in range(n))
        if rng.random() < 0.2:
            rng.shuffle(times)
        return {"type": kind, "times": times, "values": [value() for _ in range(rng.choice([n, n, n - 1]))]}
    terms = [random_trajectory(rng, dim, centre, depth + 1) for _ in range(rng.choice([1, 2, 3]))]
    return {"type": "sum", "terms": terms}


def random_event(rng: random.Random, dim: int) -> dict:
    """A surface event table of a random type, now and then with wild numbers."""
    kind = rng.choice(["shift", "rotation", "stiffness"])
    if kind == "shift":
        return {
            "type": kind,
            "start": _number(rng, 0.0, 0.25),
            "duration": _number(rng, 0.005, 0.3),
            "distance": _number(rng, -0.01, 0.01),
        }
    if kind == "stiffness":
        return {"type": kind, "time": _number(rng, 0.0, 0.25), "stiffness": _number(rng, 1e2, 1e5)}
    ev = {
        "type": kind,
        "start": _number(rng, 0.0, 0.25),
        "duration": _number(rng, 0.01, 0.5),
        "rate_deg_s": _number(rng, -60.0, 60.0),
    }
    if dim == 3 or rng.random() < 0.3:
        ev["axis"] = [_number(rng, -1.0, 1.0, 0.1) for _ in range(rng.choice([dim, dim, 3, 1, 0]))]
    if rng.random() < 0.3:
        ev["pivot"] = [_number(rng, 0.0, 0.5, 0.1) for _ in range(rng.choice([dim, dim, 1, 4]))]
    return ev


# --------------------------------------------------------------------------- checks


def _finite(a) -> bool:
    return bool(np.all(np.isfinite(np.asarray(a, dtype=float))))


def _angle_deg(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    with np.errstate(all="ignore"):
        c = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(max(-1.0, min(1.0, c)))) if math.isfinite(c) else NAN


def _tangential(p, p_d, n_s) -> float:
    d = n_s.size
    n = n_s / np.linalg.norm(n_s)
    dp = np.asarray(p[:d], float) - np.asarray(p_d[:d], float)
    if d == 2:
        return float(abs(-n[1] * dp[0] + n[0] * dp[1]))
    return float(np.linalg.norm(dp - n * (n @ dp)))


def contradictions(result, outcome: str, duration: float, criteria=DEFAULT_CRITERIA) -> list[tuple[str, str]]:
    """Where the outcome of a run disagrees with its time series: (check, detail) pairs. Written
    from the definitions in :mod:`adaptive_contact.outcome`, not from its code."""
    r = result
    out = []
    with np.errstate(all="ignore"):
        series = {"q": r.q, "qd": r.qd, "tau": r.u, "f": r.f, "theta_hat": r.theta_hat, "n_hat": r.n_hat}
        bad = [k for k, v in series.items() if not _finite(v)]
        if outcome in ("converged", "not_converged") and bad:
            out.append(("non_finite_but_judged", f"{', '.join(bad)} non-finite, outcome {outcome}"))
        if outcome in ("converged", "not_converged", "contact_lost") and not _finite(r.u):
            out.append(("non_finite_torque_completed", f"non-finite torque, outcome {outcome}"))
        if outcome == "diverged" and not r.stop_reason:
            more = {**series, "p": r.p, "e_tan": r.e_tan}
            if all(_finite(v) for v in more.values()):
                out.append(("diverged_but_finite", "every series finite and the run completed"))
        lost = ~(np.asarray(r.f, float) > 0)
        if lost.any() and outcome not in ("contact_lost", "diverged", "failed"):
            i = int(np.flatnonzero(lost)[0])
            out.append(
                (
                    "force_lost_not_reported",
                    f"f NaN or <= 0 at {int(lost.sum())} samples from t = {r.t[i]:.4g} s, outcome {outcome}",
                )
            )
        if outcome == "contact_lost" and not lost.any():
            out.append(("contact_lost_but_force_positive", f"min f = {float(np.min(r.f)):.4g} N"))
        t = np.asarray(r.t, float)
        if t.size and not r.stop_reason:
            step = np.diff(t)
            if not (_finite(t) and np.all(step > 0)):
                out.append(("time_axis_broken", "time stamps not finite and strictly increasing"))
            elif abs(t[-1] - duration) > 1e-9 * max(1.0, duration) + 1e-12:
                out.append(("time_axis_end", f"the series ends at t = {t[-1]:.6g} s, not {duration:.6g} s"))
        if outcome == "converged" and t.size:
            span = min(criteria.force_window_s, float(t[-1] - t[0]))
            win = t >= t[-1] - span
            err = np.abs(r.f[win] - r.f_d[win])
            band = criteria.force_band * np.abs(r.f_d[win])
            if not np.all(err < band):
                rel = float(np.nanmax(err / np.abs(r.f_d[win])))
                out.append(("converged_outside_force_band", f"max |f - f_d| / f_d = {rel:.3g} in the window"))
            ang = _angle_deg(r.n_hat[-1], r.n_s[-1])
            if not ang < criteria.normal_deg:
                out.append(("converged_normal_off", f"final normal error {ang:.3g} deg"))
            tan = _tangential(r.p[-1], r.p_d[-1], np.asarray(r.n_s[-1], float))
            if not tan < criteria.tangential_m:
                out.append(("converged_tangential_off", f"final tangential error {tan:.3g} m"))
    return out


def _strict_json(path: Path) -> str | None:
    """None when ``path`` is strict JSON, else why not."""

    def reject(token):
        raise ValueError(f"non-standard token {token}")

    try:
        json.loads(path.read_text(), parse_constant=reject)
    except (ValueError, OSError) as exc:
        return str(exc).splitlines()[0]
    return None


def _same(a, b) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


# --------------------------------------------------------------------------- examining one file


def _where(exc: BaseException) -> str:
    """The deepest frame of the exception inside the package (file:line function)."""
    frames = traceback.extract_tb(exc.__traceback__)
    inside = [f for f in frames if "adaptive_contact" in f.filename] or frames
    if not inside:
        return ""
    f = inside[-1]
    return f"{f.filename.split('adaptive_contact/')[-1]}:{f.lineno} {f.name}"


def error_verdict(stage: str, exc: BaseException) -> dict:
    """The class of an exception: ``clean_error`` for the project's own one-line errors."""
    msg = str(exc)
    lines = [ln for ln in msg.splitlines() if ln.strip()]
    if isinstance(exc, MemoryError):
        cls = "unbounded"
    elif isinstance(exc, RecursionError):
        cls = "traceback"
    elif isinstance(exc, PROJECT_ERRORS) and len(lines) == 1:
        cls = "clean_error"
    else:
        cls = "traceback"
    return {
        "class": cls,
        "stage": stage,
        "exc_type": type(exc).__name__,
        "message": (lines[0] if lines else "")[:400],
        "message_lines": len(lines),
        "where": "" if cls == "clean_error" else _where(exc),
    }


def _roundtrip(sc, text: str) -> str | None:
    """None when the resolved TOML of ``sc`` loads back as the same scenario, else why not."""
    try:
        again = loader.validate(tomllib.loads(text), "scenario.toml").model_dump()
    except Exception as exc:
        return f"does not load back: {type(exc).__name__}: {_clip(str(exc), 200)}"
    ours = sc.model_dump()
    diff = [k for k in ours if not _same(again.get(k), ours[k])]
    return f"loads back different in {', '.join(diff)}" if diff else None


#: Seconds of wall time the readable simulator may take per unit of work it states, several
#: times what it measures here (about 150 us a control period, 150 us a solver evaluation).
SECONDS_PER_PERIOD = 1e-3
SECONDS_PER_SOLVER_EVAL = 1e-3


def run_limit(verdict: dict, args) -> float:
    """How long a run may take before it counts as a hang: ``--timeout`` plus what its documented
    bounds allow (its control periods at the capped duration, or the continuous solver's
    evaluation budget, adaptive_contact.cost.MAX_SOLVER_EVALS_PER_S)."""
    from adaptive_contact import cost

    duration = min(float(verdict.get("duration", args.duration)), args.duration)
    if verdict.get("mode") == "sampled":
        periods = duration * float(verdict.get("rate_hz", 1e3)) * float(verdict.get("substeps", 1))
        return args.timeout + SECONDS_PER_PERIOD * periods
    evals = cost.MAX_SOLVER_EVALS_PER_S * duration + cost.SOLVER_EVALS_START
    return args.timeout + SECONDS_PER_SOLVER_EVAL * evals


def planned_samples(sc) -> float:
    """Samples (times plant sub-steps) the scenario asks to compute, from its values alone."""
    s = sc.simulation
    with np.errstate(all="ignore"):
        if s.mode == "sampled":
            return float(s.duration) * float(s.rate_hz) * float(s.plant_substeps)
        return float(s.duration) / float(s.output_dt)


def examine(path: str, cap: float, run: bool, work_limit: float = 1e9) -> dict:
    """Load, validate and build the file as it is; with ``run``, simulate a copy capped at
    ``cap`` s and check the run. A verdict dict with ``class``."""
    at = {"stage": "load"}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            verdict = _examine(path, cap, run, work_limit, at)
        except BaseException as exc:
            verdict = error_verdict(at["stage"], exc)
    verdict["warnings"] = sorted({f"{w.category.__name__}: {str(w.message)[:80]}" for w in caught})
    return verdict


def _examine(path, cap, run, work_limit, at: dict) -> dict:
    sc = ac.load_scenario(path)
    at["stage"] = "build"
    setup = ac.build(sc)
    at["stage"] = "scenario_toml"
    v = {
        "class": "built",
        "stage": "build",
        "mode": sc.simulation.mode,
        "duration": sc.simulation.duration,
        "rate_hz": sc.simulation.rate_hz,
        "substeps": sc.simulation.plant_substeps,
    }
    why = _roundtrip(sc, loader.scenario_toml(sc))
    if why:
        v.update({"class": "contradiction", "checks": [("scenario_toml_roundtrip", why)]})
        return v
    work = planned_samples(sc)
    if not work <= work_limit:
        v.update(
            {
                "class": "unbounded",
                "stage": "build",
                "exc_type": "",
                "message": f"accepted with {work:.3g} samples of work ({sc.simulation.mode})",
            }
        )
        return v
    if not run:
        return v
    v["capped"] = sc.simulation.duration > cap
    if v["capped"]:
        at["stage"] = "build_capped"
        sc = ac.load_scenario(path, {"simulation.duration": cap})
        setup = ac.build(sc)
    at["stage"] = "run"
    t0 = time.perf_counter()
    rec = ac.run(setup)
    v["run_s"] = round(time.perf_counter() - t0, 3)
    if rec.error is not None:
        err = error_verdict("run", rec.error)
        if err["class"] == "clean_error":
            v.update({"class": "ran", "stage": "run", "outcome": "failed", "reason": err["message"]})
        else:
            v.update(err)
        return v
    at["stage"] = "metrics"
    outcome, reason, result = str(rec.outcome), rec.reason, rec.result
    v.update({"outcome": outcome, "reason": reason[:300], "samples": int(result.t.size)})
    checks = contradictions(result, outcome, setup.duration)
    at["stage"] = "write"
    from adaptive_contact.report import write_run

    with tempfile.TemporaryDirectory(prefix="fuzz-run-") as folder:
        write_run(result, folder, figures=False, scenario_text=loader.scenario_toml(sc), metrics=rec.metrics)
        for name in ("metrics.json", "run.json"):
            why = _strict_json(Path(folder) / name)
            if why:
                checks.append((f"{name.replace('.', '_')}_not_strict", why))
    v["checks"] = checks
    v["class"] = "contradiction" if checks else "ran"
    v["stage"] = "run"
    return v


# --------------------------------------------------------------------------- isolation


def _child(conn, fn, args, mem_bytes):
    try:
        if mem_bytes:
            resource.setrlimit(resource.RLIMIT_AS, (mem_bytes, mem_bytes))
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, 1)
        os.dup2(null, 2)
        value = fn(*args)
    except BaseException as exc:
        value = error_verdict("worker", exc)
    try:
        conn.send(value)
    finally:
        conn.close()
        os._exit(0)


def run_isolated(calls: list, jobs: int = 1, timeout: float = 20.0, mem_bytes: int = 3 * GiB):
    """Each ``(fn, args)`` of ``calls`` in a forked process of its own (``jobs`` at a time)
    under an address-space cap; yields ``(index, value)``, the value a verdict dict (``hang``
    past ``timeout`` s, ``crash`` when the process died)."""
    ctx = mp.get_context("fork")
    pending = list(enumerate(calls))
    live: dict = {}
    while pending or live:
        while pending and len(live) < jobs:
            i, call = pending.pop(0)
            fn, args = call[0], call[1]
            limit = call[2] if len(call) > 2 else timeout
            recv, send = ctx.Pipe(duplex=False)
            proc = ctx.Process(target=_child, args=(send, fn, args, mem_bytes), daemon=True)
            proc.start()
            send.close()
            live[i] = (proc, recv, time.monotonic() + limit, time.monotonic())
        soonest = min(d for _, _, d, _ in live.values())
        waits = [r for _, r, _, _ in live.values()] + [p.sentinel for p, _, _, _ in live.values()]
        mpc.wait(waits, timeout=max(0.0, soonest - time.monotonic()))
        for i in list(live):
            proc, recv, deadline, started = live[i]
            value = None
            if recv.poll():
                try:
                    value = recv.recv()
                except (EOFError, OSError):
                    value = None
                proc.join(5)
                if value is None:
                    value = _died(proc)
            elif not proc.is_alive():
                value = _died(proc)
            elif time.monotonic() > deadline:
                proc.kill()
                proc.join(5)
                value = {
                    "class": "hang",
                    "stage": "",
                    "exc_type": "",
                    "message": f"past {deadline - started:.3g} s",
                }
            if value is not None:
                recv.close()
                value["elapsed_s"] = round(time.monotonic() - started, 3)
                del live[i]
                yield i, value


def _died(proc) -> dict:
    code = proc.exitcode
    why = f"signal {-code}" if code is not None and code < 0 else f"exit code {code}"
    return {"class": "crash", "stage": "", "exc_type": "", "message": f"worker died ({why})"}


def check_case(case: Case, root: Path, cap: float, run: bool = True, timeout: float = 20.0, **kw) -> dict:
    """The verdict on one case, examined in a worker process."""
    path = case.write(root)
    return next(run_isolated([(examine, (str(path), cap, run))], 1, timeout, **kw))[1]


def explain(case: Case, verdict: dict) -> str:
    """A failure, readable: class, exception or failed checks, the mutations and the file."""
    v = verdict
    head = f"{v['class']} at {v.get('stage') or '?'}"
    if v.get("exc_type") or v.get("message"):
        head += f": {v.get('exc_type', '')}: {v.get('message', '')} [{v.get('where', '')}]"
    checks = "".join(f"\n  check {c}: {d}" for c, d in v.get("checks", []))
    outcome = f"\n  outcome {v['outcome']}: {v.get('reason', '')}" if v.get("outcome") else ""
    muts = "".join(f"\n  {m}" for m in case.mutations)
    toml = "\n".join(_clip(ln, 200) for ln in (case.snippet() or case.text()).splitlines()[:150])
    return f"{head}{outcome}{checks}\nmutations (base {case.base}):{muts}\n---\n{toml}"


# --------------------------------------------------------------------------- the CLI


def _cli_command() -> list[str]:
    script = Path(sys.executable).parent / "adaptive-contact"
    return [str(script)] if script.is_file() else [sys.executable, "-m", "adaptive_contact.cli"]


def cli_check(path: Path, out: Path, cap: float | None, accepted: bool, timeout: float) -> dict:
    """``adaptive-contact run FILE --out OUT`` in a subprocess: exit code, tracebacks, one-line
    errors, strict metrics.json and run.json."""
    cmd = [*_cli_command(), "run", str(path), "--out", str(out)]
    if cap is not None:
        cmd += ["--duration", str(cap)]
    env = {**os.environ, "MPLBACKEND": "Agg", "COLUMNS": "200"}

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (3 * GiB, 3 * GiB))

    t0 = time.monotonic()
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env, preexec_fn=limit)
    except subprocess.TimeoutExpired:
        return {"cli_class": "hang", "cli_problems": [f"past {timeout:g} s"], "cmd": cmd[1:]}
    problems = []
    text = p.stdout + p.stderr
    if "Traceback" in text:
        problems.append("traceback in output: " + _last_line(text))
    if p.returncode not in (0, 1, 2):
        problems.append(f"exit code {p.returncode}")
    errors = [ln for ln in p.stderr.splitlines() if ln.strip()]
    if p.returncode == 2 and not (len(errors) == 1 and errors[0].startswith("error:")):
        problems.append(f"exit 2 with {len(errors)} stderr lines")
    if not accepted and p.returncode == 0:
        problems.append("exit 0 for a file refused in-process")
    if accepted and p.returncode == 2:
        problems.append("exit 2 for a file accepted in-process: " + (errors[0] if errors else ""))
    for name in ("metrics.json", "run.json"):
        if (out / name).is_file():
            why = _strict_json(out / name)
            if why:
                problems.append(f"{name} not strict JSON: {why}")
    return {
        "cli_class": "failure" if problems else "ok",
        "cli_problems": problems,
        "exit_code": p.returncode,
        "stderr_last": errors[-1][:300] if errors else "",
        "cli_s": round(time.monotonic() - t0, 2),
        "cmd": cmd[1:],
    }


def _last_line(text: str) -> str:
    lines = [ln for ln in text.splitlines() if ln.strip()]
    return lines[-1][:300] if lines else ""


# --------------------------------------------------------------------------- the campaign


def signature(v: dict) -> str:
    """What groups failures: class, stage, exception and where, or the failed checks."""
    cls = v["class"]
    if cls == "contradiction":
        return "contradiction: " + ", ".join(sorted({c for c, _ in v.get("checks", [])}))
    if cls == "hang":
        return f"hang: {', '.join(sorted(set(v.get('keys', [])))) or v.get('mutations', [''])[0]}"
    msg = re.sub(r"'[^']*'|\"[^\"]*\"", "'_'", v.get("message", ""))
    msg = re.sub(r"[-+]?\d[\d.]*(e[-+]?\d+)?", "#", msg)[:120]
    return f"{cls}: {v.get('stage', '')}: {v.get('exc_type', '')} {v.get('where', '')}: {msg}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--files", type=int, default=2000, help="mutated files to make and examine")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--runs-max", type=int, default=400, help="accepted files to simulate")
    ap.add_argument("--duration", type=float, default=0.3, help="cap on the simulated duration (s)")
    ap.add_argument("--timeout", type=float, default=20.0, help="per case (s)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes")
    ap.add_argument("--cli", type=int, default=30, help="cases also run through adaptive-contact run")
    ap.add_argument("--memory-gib", type=float, default=3.0, help="address-space cap of a worker")
    ap.add_argument("--work-limit", type=float, default=1e9, help="samples an accepted file may ask for")
    ap.add_argument("--report", type=Path, help="write the report JSON here")
    ap.add_argument("--workdir", type=Path, help="keep the mutated files here (default: a temporary folder)")
    args = ap.parse_args(argv)

    t_start = time.monotonic()
    warm_up()
    bases = load_bases()
    rng = random.Random(args.seed)
    mutator = Mutator(bases, rng)
    cases = [mutator.case(f"case{i:05d}") for i in range(args.files)]
    root = args.workdir or Path(tempfile.mkdtemp(prefix="fuzz-scenarios-"))
    mem = int(args.memory_gib * GiB)
    paths = [c.write(root) for c in cases]
    verdicts: list[dict] = [{} for _ in cases]

    def progress(label, done, total):
        if done % 50 == 0 or done == total:
            print(f"\r{label}: {done}/{total}", end="", file=sys.stderr, flush=True)

    calls = [(examine, (str(p), args.duration, False, args.work_limit)) for p in paths]
    for n, (i, v) in enumerate(run_isolated(calls, args.jobs, args.timeout, mem), 1):
        verdicts[i] = v
        progress("load and build", n, len(calls))
    print(file=sys.stderr)
    t_build = time.monotonic() - t_start

    accepted = [i for i, v in enumerate(verdicts) if v["class"] == "built"]
    chosen = random.Random(args.seed + 1).sample(accepted, min(args.runs_max, len(accepted)))
    calls = [
        (examine, (str(paths[i]), args.duration, True, args.work_limit), run_limit(verdicts[i], args))
        for i in chosen
    ]
    for n, (j, v) in enumerate(run_isolated(calls, args.jobs, args.timeout, mem), 1):
        verdicts[chosen[j]] = {**v, "ran_after_build": True}
        progress("run", n, len(calls))
    print(file=sys.stderr)
    t_run = time.monotonic() - t_start - t_build

    for c, v in zip(cases, verdicts, strict=True):
        v["mutations"], v["keys"], v["base"] = c.mutations, c.keys, c.base

    cli = _cli_phase(args, cases, paths, verdicts, chosen, root)
    groups = _groups(cases, verdicts)
    _reproduce(groups, cases, verdicts, root, args, mem)
    counts = Counter(v["class"] for v in verdicts)
    report = {
        "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        "elapsed_s": {
            "load_and_build": round(t_build, 1),
            "runs": round(t_run, 1),
            "total": round(time.monotonic() - t_start, 1),
        },
        "counts": {k: counts.get(k, 0) for k in CLASSES},
        "runs": len(chosen),
        "outcomes": dict(Counter(v.get("outcome") for v in verdicts if v.get("ran_after_build"))),
        "by_kind": _by_kind(verdicts),
        "groups": groups,
        "cli": cli,
        "failures": [
            {
                "ident": c.ident,
                **{k: v.get(k) for k in ("class", "stage", "exc_type", "message", "where", "outcome")},
                "checks": v.get("checks", []),
                "mutations": c.mutations,
                "signature": signature(v),
                "toml": c.text()[:20000],
            }
            for c, v in zip(cases, verdicts, strict=True)
            if v["class"] in FAILURE_CLASSES
        ],
    }
    _print_summary(report)
    if args.report:
        args.report.write_text(json.dumps(report, indent=1, default=str))
        print(f"wrote {args.report}")
    if args.workdir is None:
        shutil.rmtree(root, ignore_errors=True)
    return 1 if any(counts.get(k) for k in FAILURE_CLASSES) else 0


def _cli_phase(args, cases, paths, verdicts, chosen, root) -> dict:
    """A mix of cases through the CLI: failures first, then runs, then refusals."""
    if args.cli <= 0:
        return {}
    rng = random.Random(args.seed + 2)
    failing = [i for i, v in enumerate(verdicts) if v["class"] in ("traceback", "contradiction")]
    one_each = {signature(verdicts[i]): i for i in failing}
    pools = [
        list(one_each.values()),
        [i for i in chosen if verdicts[i]["class"] == "ran"],
        [i for i, v in enumerate(verdicts) if v["class"] == "clean_error"],
    ]
    for pool in pools:
        rng.shuffle(pool)
    quota = [int(0.4 * args.cli), int(0.3 * args.cli), args.cli]
    picks: list[int] = []
    for pool, n in zip(pools, quota, strict=True):
        picks += pool[: min(n, args.cli - len(picks))]
    spare = [i for pool in pools for i in pool if i not in picks]
    picks += spare[: args.cli - len(picks)]
    rows = []
    late = ("scenario_toml", "build_capped", "run", "metrics", "write")
    for n, i in enumerate(picks, 1):
        v = verdicts[i]
        accepted = v["class"] not in ("clean_error", "traceback", "crash") or v.get("stage") in late
        cap = args.duration if accepted else None
        res = cli_check(paths[i], root / f"{cases[i].ident}-out", cap, accepted, args.timeout + 60)
        rows.append({"ident": cases[i].ident, "class": v["class"], **res})
        print(f"\rcli: {n}/{len(picks)}", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    return {
        "cases": len(rows),
        "counts": dict(Counter(r["cli_class"] for r in rows)),
        "exit_codes": dict(Counter(str(r.get("exit_code")) for r in rows)),
        "failures": [r for r in rows if r["cli_class"] != "ok"],
    }


def _by_kind(verdicts) -> dict:
    """Classes of the cases each kind of mutation took part in."""
    out: dict[str, Counter] = {}
    for v in verdicts:
        for kind in {m.split(":")[0] for m in v["mutations"]}:
            out.setdefault(kind, Counter())[v["class"]] += 1
    return {k: dict(c) for k, c in sorted(out.items())}


def _groups(cases, verdicts) -> list[dict]:
    by: dict[str, list[int]] = {}
    for i, v in enumerate(verdicts):
        if v["class"] in FAILURE_CLASSES:
            by.setdefault(signature(v), []).append(i)
    out = []
    for sig, idx in sorted(by.items(), key=lambda kv: -len(kv[1])):
        best = min(idx, key=lambda i: (len(cases[i].mutations), len(cases[i].files[MAIN])))
        v = verdicts[best]
        out.append(
            {
                "signature": sig,
                "class": v["class"],
                "count": len(idx),
                "example": cases[best].ident,
                "mutations": cases[best].mutations,
                "message": v.get("message") or "; ".join(f"{c}: {d}" for c, d in v.get("checks", [])),
                "toml": cases[best].text()[:20000],
            }
        )
    return out


def _reproduce(groups, cases, verdicts, root, args, mem) -> None:
    """For each group, the ``extends`` snippet of its example when that reproduces it."""
    byid = {c.ident: (c, v) for c, v in zip(cases, verdicts, strict=True)}
    calls, owners = [], []
    for g in groups:
        case, v = byid[g["example"]]
        text = case.snippet()
        if text is None:
            continue
        small = Case(case.ident + "-snippet", case.base, case.mutations, case.keys, {MAIN: text.encode()})
        path = small.write(root)
        calls.append((examine, (str(path), args.duration, bool(v.get("ran_after_build")), args.work_limit)))
        owners.append((g, text, v))
    for j, res in run_isolated(calls, args.jobs, args.timeout, mem):
        g, text, v = owners[j]
        res = {**res, "keys": v.get("keys", []), "mutations": v.get("mutations", [])}
        if signature(res) == g["signature"]:
            g["snippet"] = text


def _print_summary(report: dict) -> None:
    print("\nclass            count")
    for k, n in report["counts"].items():
        print(f"{k:<16} {n:>5}")
    print(f"runs: {report['runs']}  outcomes: {report['outcomes']}")
    print(f"time: {report['elapsed_s']}")
    if report["cli"]:
        print(f"cli: {report['cli']['counts']}  exit codes: {report['cli']['exit_codes']}")
    print("\nfailure groups:")
    for g in report["groups"]:
        print(f"{g['count']:>5}  {g['signature'][:150]}")


if __name__ == "__main__":
    sys.exit(main())
