"""Campaigns: a base scenario swept over grids and seeded random draws of any of its fields.

A campaign file (TOML, see ``docs/campaigns.md``) names a ``base`` scenario, fixed
``[overrides]``, ``[[grid]]`` axes (combined as a Cartesian product) and ``[[random]]`` axes
(``n`` joint draws from a seeded generator, crossed with the grid). :func:`expand` turns it into
:class:`~adaptive_contact.batch.Variant` objects; :func:`run_campaign` runs them in batches and
writes each finished batch as its own Parquet part, so a campaign that is killed and started
again with the same command continues where it stopped. At the end the parts are combined into
``results.parquet`` with ``summary.json`` and the plots of :mod:`adaptive_contact.campaign_plots`.

Output directory::

    parts/part-<first index>-<hash>.parquet   one per finished batch, written atomically
    trajectories/part-....parquet             decimated trajectories (trajectory_stride > 0)
    computed.jsonl                            which session computed which run_ids
    manifest.json                             engine, criteria, stride: a resume must match
    results.parquet, trajectories.parquet     the combined tables, one row per run
    summary.json, *.png                       success rate, percentiles, plots
"""

from __future__ import annotations

import difflib
import hashlib
import itertools
import json
import os
import re
import time
import tomllib
import uuid
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field, NonNegativeInt, PositiveFloat, PositiveInt, ValidationError, model_validator

from . import batch
from .errors import ScenarioError
from .scenarios import loader
from .scenarios.schema import Scenario, Strict

_SHIPPED = resources.files("adaptive_contact") / "campaigns"
FORMAT = 1


class CampaignError(RuntimeError):
    """An output directory that cannot be (re)used as asked, or a campaign left incomplete."""


# -- file format ----------------------------------------------------------------------------


class Axis(Strict):
    """One swept field. ``relative_to`` makes the value derived: field = (the value of
    ``relative_to`` in this run) + value, or * value with ``op = "multiply"``. ``name`` is the
    parameter's column (default: the field, or "field-relative_to" / "field/relative_to")."""

    field: str
    name: str | None = None
    relative_to: str | None = None
    op: Literal["add", "multiply"] = "add"

    @property
    def column(self) -> str:
        if self.name:
            return self.name
        if self.relative_to is None:
            return self.field
        return f"{self.field}{'-' if self.op == 'add' else '/'}{self.relative_to}"


class GridAxis(Axis):
    """``values = [...]``, or ``start``, ``stop``, ``num`` with ``spacing`` linear or log
    (geometric, both ends included)."""

    values: Annotated[list[Any], Field(min_length=1)] | None = None
    start: float | None = None
    stop: float | None = None
    num: PositiveInt | None = None
    spacing: Literal["linear", "log"] = "linear"

    @model_validator(mode="after")
    def _one_form(self):
        ranged = [self.start is not None, self.stop is not None, self.num is not None]
        if (self.values is not None) == any(ranged):
            raise ValueError(f"grid {self.field!r}: give either values = [...] or start, stop and num")
        if self.values is None and not all(ranged):
            raise ValueError(f"grid {self.field!r}: a range needs all of start, stop and num")
        if self.values is not None and self.spacing != "linear":
            raise ValueError(f"grid {self.field!r}: spacing applies to start/stop/num, not to values")
        if self.spacing == "log" and not (self.start > 0 and self.stop > 0):
            raise ValueError(
                f"grid {self.field!r}: log spacing needs start and stop > 0, got {self.start} and {self.stop}"
            )
        if self.values is not None:
            _one_kind(self.values, f"grid {self.field!r}")
            keys = [batch._canonical(v) for v in self.values]
            dup = [v for v, k in zip(self.values, keys, strict=True) if keys.count(k) > 1]
            if dup:
                raise ValueError(f"grid {self.field!r}: duplicate values {dup[:4]}")
        if self.relative_to is not None and not all(_is_number(v) for v in self.points()):
            raise ValueError(f"grid {self.field!r}: relative values must be numbers")
        return self

    def points(self) -> list:
        if self.values is not None:
            return list(self.values)
        fn = np.geomspace if self.spacing == "log" else np.linspace
        return [float(v) for v in fn(self.start, self.stop, self.num)]


_DIST_PARAMS = {
    "uniform": ("low", "high"),
    "loguniform": ("low", "high"),
    "normal": ("mean", "std"),
    "choice": ("values",),
}


class RandomAxis(Axis):
    """``distribution`` uniform / loguniform (``low``, ``high``), normal (``mean``, ``std``) or
    choice (``values``); ``n`` draws (every [[random]] axis of a campaign has the same n)."""

    distribution: Literal["uniform", "normal", "loguniform", "choice"]
    n: PositiveInt
    low: float | None = None
    high: float | None = None
    mean: float | None = None
    std: Annotated[float, Field(ge=0)] | None = None
    values: Annotated[list[Any], Field(min_length=1)] | None = None

    @model_validator(mode="after")
    def _params(self):
        need = _DIST_PARAMS[self.distribution]
        given = [k for k in ("low", "high", "mean", "std", "values") if getattr(self, k) is not None]
        missing = [k for k in need if k not in given]
        extra = [k for k in given if k not in need]
        what = f"random {self.field!r} ({self.distribution})"
        if missing or extra:
            parts = ([f"needs {', '.join(missing)}"] if missing else []) + (
                [f"does not take {', '.join(extra)}"] if extra else []
            )
            raise ValueError(f"{what} {' and '.join(parts)}; it takes {', '.join(need)}")
        if self.low is not None and not self.low < self.high:
            raise ValueError(f"{what}: low must be < high, got {self.low} and {self.high}")
        if self.distribution == "loguniform" and not self.low > 0:
            raise ValueError(f"{what}: low must be > 0, got {self.low}")
        if self.values is not None:
            _one_kind(self.values, what)
        if self.relative_to is not None and self.values is not None and not all(map(_is_number, self.values)):
            raise ValueError(f"{what}: relative values must be numbers")
        return self

    def draw(self, rng: np.random.Generator) -> list:
        if self.distribution == "uniform":
            return rng.uniform(self.low, self.high, self.n).tolist()
        if self.distribution == "loguniform":
            return np.exp(rng.uniform(np.log(self.low), np.log(self.high), self.n)).tolist()
        if self.distribution == "normal":
            return rng.normal(self.mean, self.std, self.n).tolist()
        return [self.values[i] for i in rng.integers(0, len(self.values), self.n)]


class CriteriaSpec(Strict):
    """When a run counts as converged (see :class:`adaptive_contact.batch.Criteria`)."""

    force_band: PositiveFloat = 0.02
    force_window_s: PositiveFloat = 1.0
    normal_deg: PositiveFloat = 1.0
    tangential_m: PositiveFloat = 1e-3


class PlotsSpec(Strict):
    """``heatmap``: the two grid columns of the heat maps (default: the two swept grid axes when
    there are exactly two); ``heatmap_metric``: the metric of the second heat map (its median
    per cell); ``histograms``: the metrics to histogram."""

    heatmap: Annotated[list[str], Field(min_length=2, max_length=2)] | None = None
    heatmap_metric: str = "final_normal_angle_error_deg"
    histograms: list[str] = [
        "force_settling_time_s",
        "tangential_settling_time_s",
        "normal_settling_time_1deg_s",
        "final_normal_angle_error_deg",
        "max_force_overshoot_N",
        "final_abs_tangential_error_m",
    ]


class CampaignSpec(Strict):
    name: str = ""
    description: str = ""
    base: str
    seed: int = 0
    overrides: dict[str, Any] = {}
    grid: list[GridAxis] = []
    random: list[RandomAxis] = []
    criteria: CriteriaSpec = CriteriaSpec()
    plots: PlotsSpec = PlotsSpec()
    trajectory_stride: NonNegativeInt = 0

    @model_validator(mode="after")
    def _axes(self):
        axes = self.axes
        for kind, key in (("field", lambda a: a.field), ("column name", lambda a: a.column)):
            seen = Counter(key(a) for a in axes)
            twice = [k for k, c in seen.items() if c > 1]
            if twice:
                raise ValueError(f"{kind} {twice[0]!r} is swept by more than one axis")
        reserved = set(batch.HEAD) | set(batch.TAIL)
        for a in axes:
            if a.column in reserved:
                raise ValueError(f"axis column name {a.column!r} is reserved; give another name")
        derived = {a.field for a in axes if a.relative_to is not None}
        for a in axes:
            if a.relative_to in derived:
                raise ValueError(
                    f"{a.field!r} is relative to {a.relative_to!r}, which is itself relative; "
                    "make it relative to a plain field"
                )
        ns = sorted({a.n for a in self.random})
        if len(ns) > 1:
            raise ValueError(f"all [[random]] axes are drawn together and need the same n, got {ns}")
        if self.plots.heatmap is not None:
            names = [a.column for a in self.grid]
            for h in self.plots.heatmap:
                if h not in names:
                    hint = difflib.get_close_matches(h, names, n=1)
                    did = f" (did you mean {hint[0]!r}?)" if hint else ""
                    raise ValueError(
                        f"[plots] heatmap column {h!r} is not a [[grid]] axis{did}; "
                        f"grid axes: {', '.join(names) or 'none'}"
                    )
        return self

    @property
    def axes(self) -> list[Axis]:
        return [*self.grid, *self.random]


def _is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _kind(v) -> str:
    if isinstance(v, bool):
        return "bool"
    if _is_number(v):
        return "number"
    return "string" if isinstance(v, str) else "table or list"


def _one_kind(values: list, what: str) -> None:
    """One column holds one type: an axis may not mix numbers, strings, bools and tables."""
    kinds = sorted({_kind(v) for v in values})
    if len(kinds) > 1:
        raise ValueError(f"{what}: values mix {' and '.join(kinds)}; give one kind per axis")


@dataclass(frozen=True)
class Campaign:
    """A validated campaign with its base scenario resolved. ``fixed`` holds the flattened
    overrides applied to every run (``simulation.mode = "sampled"`` unless set)."""

    spec: CampaignSpec
    label: str
    base_raw: dict
    base_label: str
    fixed: dict

    @property
    def name(self) -> str:
        return self.spec.name or Path(self.label).stem

    @property
    def param_names(self) -> list[str]:
        return [a.column for a in self.spec.axes]

    @property
    def criteria(self) -> batch.Criteria:
        return batch.Criteria(**self.spec.criteria.model_dump())

    def grid_points(self) -> dict[str, list]:
        """Each grid axis's column name and values, in order."""
        return {a.column: _normalise(a.points()) for a in self.spec.grid}


def shipped_campaigns() -> dict[str, str]:
    """Names of the campaigns shipped with the package and their descriptions."""
    out = {}
    for entry in sorted(_SHIPPED.iterdir(), key=lambda e: e.name):
        if entry.name.endswith(".toml"):
            out[entry.name[:-5]] = tomllib.loads(entry.read_text()).get("description", "")
    return out


def load_campaign(name_or_path: str | Path, overrides: dict | None = None) -> Campaign:
    """Load and validate a campaign by shipped name ("paper_angles") or path. ``overrides``
    (dotted field -> value) are added to the campaign's [overrides], e.g. a shorter duration."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise ScenarioError(f"campaign file {str(p)!r} does not exist")
        text, label, here = p.read_text(), p.name, p.resolve().parent
    else:
        names = shipped_campaigns()
        if str(name_or_path) not in names:
            hint = difflib.get_close_matches(str(name_or_path), names, n=1)
            did = f" (did you mean {hint[0]!r}?)" if hint else ""
            raise ScenarioError(
                f"no shipped campaign named {str(name_or_path)!r}{did}; shipped: "
                f"{', '.join(names)}; or give a path to a .toml file"
            )
        text, label, here = (_SHIPPED / f"{name_or_path}.toml").read_text(), f"{name_or_path}.toml", None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"campaign {label} is not valid TOML: {exc}") from None
    return campaign_from_dict(raw, label, here, overrides)


def campaign_from_dict(
    raw: dict, label: str = "<campaign>", here: Path | None = None, overrides: dict | None = None
) -> Campaign:
    """Validate a parsed campaign; ``here`` is the folder a relative ``base`` path starts from."""
    try:
        spec = CampaignSpec.model_validate(raw)
    except ValidationError as exc:
        msg = "; ".join(dict.fromkeys(_describe(e) for e in exc.errors()))
        raise ScenarioError(f"{msg} (campaign {label})") from None
    base = Path(spec.base)
    candidate = base if base.is_absolute() or here is None else here / base
    base_ref = candidate if (spec.base.endswith(".toml") or candidate.exists()) else spec.base
    try:
        base_raw, base_label = loader.resolve(base_ref)
    except ScenarioError as exc:
        raise ScenarioError(f"{exc} (base of campaign {label})") from None

    fixed = (
        {}
        if any(k == "simulation.mode" for k in _flatten(spec.overrides))
        else {"simulation.mode": "sampled"}
    )
    fixed.update(_flatten(spec.overrides))
    fixed.update(_flatten(overrides or {}))
    where = f"campaign {label}"
    for key in fixed:
        check_field(key, f"[overrides] of {where}")
    swept = {a.field for a in spec.axes}
    both = sorted(swept & set(fixed))
    if both:
        raise ScenarioError(
            f"{both[0]!r} is both fixed in [overrides] and swept by an axis; remove one ({where})"
        )
    for i, a in enumerate(spec.axes):
        kind = "grid" if i < len(spec.grid) else "random"
        check_field(a.field, f"[[{kind}]] {a.column!r} of {where}")
        if a.relative_to is not None:
            check_field(a.relative_to, f"relative_to of [[{kind}]] {a.column!r} of {where}")
    return Campaign(spec, label, base_raw, base_label, fixed)


def _flatten(overrides: dict, prefix: str = "") -> dict:
    """Dotted keys from [overrides]: a quoted key "a.b" is a full path whose value is set as is
    (a table replaces the whole table); unquoted nesting (a.b = 1, [overrides.a]) is walked."""
    out = {}
    for k, v in overrides.items():
        if "." not in k and isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def check_field(dotted: str, where: str) -> None:
    """ScenarioError unless ``dotted`` names a field of the scenario schema."""
    model: Any = Scenario
    done: list[str] = []
    for part in dotted.split("."):
        nxt = loader._child(model, part) if part else None
        if nxt is None or nxt is loader._TAG:
            names = [
                n
                for m in loader._members(model)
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


def get_field(raw: dict, dotted: str):
    """The value at ``dotted`` in a raw scenario dict (KeyError if absent)."""
    node: Any = raw
    for part in dotted.split("."):
        node = node[int(part)] if isinstance(node, list) else node[part]
    return node


_SECTIONS = {"grid": GridAxis, "random": RandomAxis, "criteria": CriteriaSpec, "plots": PlotsSpec}


def _describe(err: dict) -> str:
    loc = [str(p) for p in err["loc"]]
    model: Any = CampaignSpec
    where = "top level"
    if loc and loc[0] in _SECTIONS and len(loc) > 1:
        model = _SECTIONS[loc[0]]
        if loc[0] in ("grid", "random") and loc[1].isdigit():
            where = f"[[{loc[0]}]] #{int(loc[1]) + 1}"
            loc = loc[2:]
        else:
            where = f"[{loc[0]}]"
            loc = loc[1:]
    key = loc[0] if loc else ""
    kind = err["type"]
    if kind == "extra_forbidden":
        names = list(model.model_fields)
        hint = difflib.get_close_matches(key, names, n=1)
        did = f" (did you mean {hint[0]!r}?)" if hint else ""
        return f"unknown key {key!r} in {where}{did}; allowed: {', '.join(names)}"
    if kind == "missing":
        return f"missing key {key!r} in {where}"
    msg = err["msg"].removeprefix("Value error, ")
    if kind == "value_error":
        return f"{where}: {msg}"
    return f"{where} {key}: {msg}, got {err.get('input')!r}"


# -- expansion ------------------------------------------------------------------------------


def _normalise(values: list) -> list:
    """One type per column: ints become floats when the axis mixes them."""
    nums = [v for v in values if _is_number(v)]
    if nums and any(isinstance(v, float) for v in nums):
        return [float(v) if _is_number(v) else v for v in values]
    return list(values)


def axis_values(campaign: Campaign) -> tuple[list[list], int | None]:
    """The values of each axis (grid points; random draws) and the number of random samples."""
    spec = campaign.spec
    values = [_normalise(a.points()) for a in spec.grid]
    n = spec.random[0].n if spec.random else None
    for i, a in enumerate(spec.random):
        rng = np.random.default_rng(np.random.SeedSequence(spec.seed, spawn_key=(i,)))
        values.append(_normalise(a.draw(rng)))
    return values, n


def expand(campaign: Campaign) -> list[batch.Variant]:
    """Every run of the campaign: the grid's Cartesian product (first axis slowest), each
    point crossed with the n random samples (the same draws at every grid point)."""
    spec = campaign.spec
    values, n = axis_values(campaign)
    n_grid = len(spec.grid)
    grid_iter = itertools.product(*[range(len(v)) for v in values[:n_grid]])
    samples = range(n) if n is not None else [None]
    base_fixed = campaign.base_raw
    derived_axes = [a for a in spec.axes if a.relative_to is not None]
    if derived_axes:
        for key, value in campaign.fixed.items():
            base_fixed = loader.set_field(base_fixed, key, value)
    out = []
    for index, (gi, k) in enumerate(itertools.product(list(grid_iter), samples)):
        chosen = [values[j][gi[j]] for j in range(n_grid)]
        if k is not None:
            chosen += [values[j][k] for j in range(n_grid, len(values))]
        params = {a.column: v for a, v in zip(spec.axes, chosen, strict=True)}
        overrides = dict(campaign.fixed)
        plain = {a.field: v for a, v in zip(spec.axes, chosen, strict=True) if a.relative_to is None}
        overrides.update(plain)
        if derived_axes:
            raw = base_fixed
            for key, value in plain.items():
                raw = loader.set_field(raw, key, value)
            for a, v in zip(spec.axes, chosen, strict=True):
                if a.relative_to is not None:
                    overrides[a.field] = _derive(raw, a, v, campaign.label)
        out.append(batch.Variant(batch.variant_id(campaign.base_raw, overrides, k), overrides, params, index))
    ids = Counter(v.run_id for v in out)
    if len(ids) != len(out):  # guarded by the unique grid values; kept as a check
        raise ScenarioError(f"campaign {campaign.label} has {len(out) - len(ids)} repeated runs")
    return out


def _derive(raw: dict, axis: Axis, value, label: str):
    try:
        ref = get_field(raw, axis.relative_to)
    except (KeyError, IndexError, TypeError):
        raise ScenarioError(
            f"{axis.field!r} is relative to {axis.relative_to!r}, which has no value in "
            f"the base scenario (campaign {label})"
        ) from None
    if not _is_number(ref):
        raise ScenarioError(
            f"{axis.field!r} is relative to {axis.relative_to!r} = {ref!r}, not a number (campaign {label})"
        )
    return ref + value if axis.op == "add" else ref * value


# -- running, resuming ----------------------------------------------------------------------


def _pa():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise CampaignError("campaigns write Parquet: pip install 'adaptive-contact[campaign]'") from None
    return pa, pq


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _atomic_write_table(table, path: Path) -> None:
    """Write to a temporary name, then rename: a reader sees the whole file or none of it."""
    _, pq = _pa()
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as fh:
        pq.write_table(table, fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


class _Lock:
    """An exclusive lock on DIR/.lock held while a sweep writes DIR (released by the OS if the
    process dies, so a kill -9 never leaves a stale lock)."""

    def __init__(self, out: Path):
        self.path = out / ".lock"

    def __enter__(self):
        self.fh = open(self.path, "w")  # noqa: SIM115
        try:
            import fcntl

            fcntl.flock(self.fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except ImportError:  # no flock on this OS: no protection against two writers
            pass
        except BlockingIOError:
            self.fh.close()
            raise CampaignError(
                f"another sweep is writing {self.path.parent}; wait for it or use another --out"
            ) from None
        return self

    def __exit__(self, *exc):
        self.fh.close()


def _manifest(campaign: Campaign, engine) -> dict:
    return {
        "format": FORMAT,
        "engine": batch.engine_name(engine),
        "criteria": asdict(campaign.criteria),
        "trajectory_stride": campaign.spec.trajectory_stride,
    }


def _check_manifest(out: Path, manifest: dict) -> None:
    path = out / "manifest.json"
    if path.exists():
        old = json.loads(path.read_text())
        diff = [k for k in manifest if old.get(k) != manifest[k]]
        if diff:
            k = diff[0]
            raise CampaignError(
                f"{out} was computed with {k} = {old.get(k)!r}, this sweep has "
                f"{manifest[k]!r}; resume with the same settings, or use another --out"
            )
    else:
        _atomic_write_bytes(path, json.dumps(manifest, indent=2).encode())


def _clean_temporaries(*dirs: Path) -> None:
    for d in dirs:
        for p in d.glob(".*.tmp"):
            p.unlink(missing_ok=True)


def done_run_ids(out: str | Path) -> dict[str, str]:
    """run_id -> part file name of every run already saved under DIR/parts."""
    _, pq = _pa()
    done: dict[str, str] = {}
    for part in sorted((Path(out) / "parts").glob("part-*.parquet")):
        for rid in pq.read_table(part, columns=["run_id"]).column("run_id").to_pylist():
            if rid in done:
                raise CampaignError(
                    f"run {rid} is in both {done[rid]} and {part.name}; the parts under "
                    f"{part.parent} were not written by one sweep"
                )
            done[rid] = part.name
    return done


def part_name(variants: list[batch.Variant]) -> str:
    digest = hashlib.sha256(",".join(v.run_id for v in variants).encode()).hexdigest()[:12]
    return f"part-{min(v.index for v in variants):06d}-{digest}.parquet"


def _trajectory_table(out: batch.BatchOutput, variants: list[batch.Variant]):
    pa, _ = _pa()
    cols: dict[str, list] = {}
    rids = []
    for v in variants:
        tr = (out.trajectories or {}).get(v.run_id)
        if tr is None:
            continue
        size = len(tr["t"])
        rids.extend([v.run_id] * size)
        for k in tr:
            cols.setdefault(k, [])
        for k, arr in cols.items():
            arr.extend(np.asarray(tr[k], dtype=float).tolist() if k in tr else [None] * size)
    return pa.table({"run_id": pa.array(rids, pa.string()), **{k: pa.array(v) for k, v in cols.items()}})


ProgressFn = Callable[[int, int, dict], None]


def run_campaign(
    campaign: Campaign | str | Path,
    out: str | Path,
    *,
    workers: int | None = None,
    scheduler=None,
    engine: str | batch.Engine = "reference",
    chunk_size: int | None = None,
    progress: bool | ProgressFn = False,
) -> dict:
    """Run (or resume) a campaign into ``out`` and return its summary.

    Finished batches are saved as they arrive; runs already saved under ``out/parts`` are not
    computed again. ``workers`` local processes (default: every core; 1 = this process), or a
    dask.distributed ``scheduler`` ("tcp://HOST:PORT" or a Client). ``progress``: True for a
    rich progress bar with an ETA, or a function ``(done, total, counts)``.
    """
    _pa()  # fail before any work if pyarrow is missing
    camp = campaign if isinstance(campaign, Campaign) else load_campaign(campaign)
    if camp.spec.trajectory_stride and getattr(batch.get_engine(engine), "keeps_trajectories", True) is False:
        raise CampaignError(
            f"the engine {batch.engine_name(engine)!r} computes metrics on the fly "
            "and keeps no trajectories; set trajectory_stride = 0 or use --engine "
            "numba"
        )
    out = Path(out)
    parts_dir, traj_dir = out / "parts", out / "trajectories"
    parts_dir.mkdir(parents=True, exist_ok=True)
    stride = camp.spec.trajectory_stride or None
    if stride:
        traj_dir.mkdir(exist_ok=True)
    variants = expand(camp)
    wanted = {v.run_id for v in variants}
    with _Lock(out):
        _check_manifest(out, _manifest(camp, engine))
        _clean_temporaries(parts_dir, traj_dir)
        done = done_run_ids(out)
        stray = [r for r in done if r not in wanted]
        if stray:
            raise CampaignError(
                f"{parts_dir} holds {len(stray)} runs that are not in campaign {camp.label} "
                "(another or an edited campaign); use another --out, or delete the "
                "folder to start again"
            )
        if stride:  # trajectories of a batch whose results part never landed
            for p in traj_dir.glob("part-*.parquet"):
                if not (parts_dir / p.name).exists():
                    p.unlink()
        pending = [v for v in variants if v.run_id not in done]
        n_workers = (os.cpu_count() or 1) if workers is None else workers
        size = chunk_size or batch.default_chunk_size(len(variants), n_workers, engine)
        batches = batch.chunked(pending, size)
        local_workers = None if scheduler is not None else max(1, min(n_workers, len(batches)))
        session = uuid.uuid4().hex[:12]
        counts: Counter = Counter()
        failures: list[tuple[int, BaseException]] = []
        report = _progress(progress, len(variants), len(done))
        try:
            if batches:
                finished = batch.iter_batches(
                    camp.base_raw,
                    batches,
                    engine=engine,
                    criteria=camp.criteria,
                    label=camp.base_label,
                    trajectory_stride=stride,
                    workers=local_workers,
                    scheduler=scheduler,
                )
                for b, res in finished:
                    if isinstance(res, BaseException):
                        failures.append((len(b), res))
                        continue
                    name = part_name(b)
                    if stride:
                        _atomic_write_table(_trajectory_table(res, b), traj_dir / name)
                    # the results part is the commit: once it exists, these runs are done
                    _atomic_write_table(batch.rows_to_table(res.rows, camp.param_names), parts_dir / name)
                    _log(out, session, name, b, res.worker)
                    counts.update(r["status"] for r in res.rows)
                    report(len(b), counts)
        finally:
            report(None, counts)
        if failures:
            n_lost = sum(n for n, _ in failures)
            first = failures[0][1]
            raise CampaignError(
                f"{n_lost} runs in {len(failures)} batches were not computed "
                f"({type(first).__name__}: {first}); the finished runs are saved in "
                f"{parts_dir}: run the same command again to compute the rest"
            )
        table = combine(out, camp, variants)
        summary = summarize(table, camp)
        from .campaign_plots import write_plots

        summary["plots"] = [p.name for p in write_plots(table, camp, out)]
        text = json.dumps(summary, indent=2, default=_json_default)
        _atomic_write_bytes(out / "summary.json", text.encode())
        return summary


def _json_default(v):
    if isinstance(v, np.generic):
        return v.item()
    return str(v)


def _log(out: Path, session: str, name: str, variants: list[batch.Variant], worker: str) -> None:
    line = json.dumps(
        {
            "session": session,
            "pid": os.getpid(),
            "worker": worker,
            "part": name,
            "time": time.time(),
            "run_ids": [v.run_id for v in variants],
        }
    )
    with open(out / "computed.jsonl", "a") as fh:
        fh.write(line + "\n")


def read_log(out: str | Path) -> list[dict]:
    """The entries of DIR/computed.jsonl (a line cut short by a kill is skipped)."""
    path = Path(out) / "computed.jsonl"
    entries = []
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                entries.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return entries


def _progress(progress, total: int, done: int):
    """A function (n_new | None, counts): None closes the display."""
    if callable(progress):
        state = {"done": done}

        def call(n, counts):
            if n is not None:
                state["done"] += n
                progress(state["done"], total, dict(counts))

        return call
    if not progress:
        return lambda n, counts: None
    from rich import progress as rp
    from rich.console import Console

    bar = rp.Progress(
        rp.TextColumn("[bold]sweep"),
        rp.BarColumn(),
        rp.MofNCompleteColumn(),
        rp.TextColumn("{task.fields[c]}"),
        rp.TimeElapsedColumn(),
        rp.TextColumn("ETA"),
        rp.TimeRemainingColumn(),
        console=Console(stderr=True),
    )
    bar.start()
    task = bar.add_task("sweep", total=total, completed=done, c="" if not done else f"({done} saved before)")

    def update(n, counts):
        if n is None:
            bar.stop()
            return
        text = " ".join(f"{k}={counts[k]}" for k in batch.STATUSES if counts.get(k))
        bar.update(task, advance=n, c=text)

    return update


def combine(out: str | Path, campaign: Campaign, variants: list[batch.Variant] | None = None):
    """All parts -> DIR/results.parquet (and DIR/trajectories.parquet): one row per run, ordered
    as the campaign expands, columns run_id, index, parameters, status, reason, metrics."""
    pa, pq = _pa()
    out = Path(out)
    variants = expand(campaign) if variants is None else variants
    index = {v.run_id: v.index for v in variants}
    parts = sorted((out / "parts").glob("part-*.parquet"))
    tables = [pq.read_table(p) for p in parts]
    table = pa.concat_tables(tables, promote_options="permissive") if tables else batch.rows_to_table([])
    rids = table.column("run_id").to_pylist() if table.num_rows else []
    if len(set(rids)) != len(rids):
        raise CampaignError(f"duplicate runs under {out / 'parts'}")
    missing = set(index) - set(rids)
    if missing:
        raise CampaignError(f"{len(missing)} runs of the campaign are not under {out / 'parts'} yet")
    idx = pa.array([index[r] for r in rids], pa.int64())
    table = table.set_column(table.schema.get_field_index("index"), "index", idx).sort_by("index")
    table = table.select(batch.column_order(table.column_names, campaign.param_names))
    _atomic_write_table(table, out / "results.parquet")
    if campaign.spec.trajectory_stride:
        tparts = [pq.read_table(p) for p in sorted((out / "trajectories").glob("part-*.parquet"))]
        if tparts:
            tt = pa.concat_tables(tparts, promote_options="permissive")
            order = pa.array([index[r] for r in tt.column("run_id").to_pylist()], pa.int64())
            tt = tt.append_column("index", order).sort_by([("index", "ascending"), ("t", "ascending")])
            _atomic_write_table(tt.drop_columns(["index"]), out / "trajectories.parquet")
    return table


def read_results(out: str | Path):
    """DIR/results.parquet as a pyarrow Table."""
    _, pq = _pa()
    return pq.read_table(Path(out) / "results.parquet")


SUMMARY_METRICS = (
    "force_settling_time_s",
    "tangential_settling_time_s",
    "normal_settling_time_1deg_s",
    "final_normal_angle_error_deg",
    "max_force_overshoot_N",
    "final_abs_tangential_error_m",
    "max_rel_force_error_window",
)


def _finite(values) -> np.ndarray:
    a = np.asarray([v for v in values if v is not None], dtype=float)
    return a[np.isfinite(a)]


def summarize(table, campaign: Campaign) -> dict:
    """Success rate, counts per status, p5/p50/p95 of the settling times and errors over the
    completed runs, the criteria that failed, and the success rate per grid value."""
    cols = table.to_pydict()
    status = cols.get("status", [])
    n = len(status)
    counts = Counter(status)
    valid = n - counts.get("invalid", 0)
    completed = [s in ("converged", "not_converged", "contact_lost") for s in status]
    pct = {}
    for m in SUMMARY_METRICS:
        a = _finite(v for v, ok in zip(cols.get(m, [None] * n), completed, strict=True) if ok)
        pct[m] = (
            {
                "p5": float(np.percentile(a, 5)),
                "p50": float(np.percentile(a, 50)),
                "p95": float(np.percentile(a, 95)),
                "n": int(a.size),
            }
            if a.size
            else {"n": 0}
        )
    failed = {}
    for crit in ("force", "normal", "tangential"):
        failed[crit] = sum(
            1
            for v, s in zip(cols.get(f"ok_{crit}", [None] * n), status, strict=True)
            if v is False and s == "not_converged"
        )
    by_param = {}
    for name, points in campaign.grid_points().items():
        if len(points) < 2:
            continue
        rows = []
        for p in points:
            key = batch._canonical(p)
            sel = [s for v, s in zip(cols[name], status, strict=True) if batch._canonical(_uncell(v)) == key]
            conv = sum(s == "converged" for s in sel)
            rows.append(
                {
                    "value": p,
                    "runs": len(sel),
                    "converged": conv,
                    "success_rate": conv / len(sel) if sel else None,
                }
            )
        by_param[name] = rows
    reasons = {}
    for s in ("invalid", "diverged", "contact_lost"):
        r = Counter(_short(x) for x, st in zip(cols.get("reason", []), status, strict=True) if st == s)
        if r:
            reasons[s] = dict(r.most_common(5))
    return {
        "campaign": campaign.name,
        "description": campaign.spec.description,
        "base": campaign.base_label,
        "seed": campaign.spec.seed,
        "runs": n,
        "counts": {s: counts.get(s, 0) for s in batch.STATUSES},
        "success_rate": counts.get("converged", 0) / n if n else None,
        "success_rate_valid": counts.get("converged", 0) / valid if valid else None,
        "criteria": asdict(campaign.criteria),
        "criteria_failed": failed,
        "percentiles": pct,
        "by_parameter": by_param,
        "reasons": reasons,
    }


def _uncell(v):
    """A parameter cell back to its value (non-scalars are stored as JSON text)."""
    if isinstance(v, str) and v[:1] in "[{":
        try:
            return json.loads(v)
        except json.JSONDecodeError:
            return v
    return v


_NUMBER = re.compile(r"(?<![\w.])-?\d+(?:\.\d+)?(?:e[-+]?\d+)?")


def _short(reason: str) -> str:
    """A reason with its numbers replaced by #, so that like reasons count together."""
    head = _NUMBER.sub("#", reason.split(" (scenario ")[0])
    return head if len(head) <= 160 else head[:157] + "..."
