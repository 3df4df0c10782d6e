"""Campaign files: the validated form of a campaign TOML (base, overrides, grid and random
axes, criteria, plots) and the :class:`Campaign` built from it."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field, NonNegativeInt, PositiveFloat, PositiveInt, ValidationError, model_validator

from .. import batch
from ..errors import ScenarioError, did_you_mean
from ..outcome import DEFAULT_CRITERIA, Criteria
from ..scenarios import loader
from ..scenarios.schema import Strict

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
            keys = [batch.canonical(v) for v in self.values]
            dup = [v for v, k in zip(self.values, keys, strict=True) if keys.count(k) > 1]
            if dup:
                raise ValueError(f"grid {self.field!r}: duplicate values {dup[:4]}")
        if self.relative_to is not None and not all(is_number(v) for v in self.points()):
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
        if self.relative_to is not None and self.values is not None and not all(map(is_number, self.values)):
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
    """When a run counts as converged (see :class:`adaptive_contact.outcome.Criteria`)."""

    force_band: PositiveFloat = DEFAULT_CRITERIA.force_band
    force_window_s: PositiveFloat = DEFAULT_CRITERIA.force_window_s
    normal_deg: PositiveFloat = DEFAULT_CRITERIA.normal_deg
    tangential_m: PositiveFloat = DEFAULT_CRITERIA.tangential_m


# The metrics a campaign histograms by default (and summarises, with the force-window error).
HISTOGRAM_METRICS = (
    "force_settling_time_s",
    "tangential_settling_time_s",
    "normal_settling_time_1deg_s",
    "final_normal_angle_error_deg",
    "max_force_overshoot_N",
    "final_abs_tangential_error_m",
)


class PlotsSpec(Strict):
    """``heatmap``: the two grid columns of the heat maps (default: the two swept grid axes when
    there are exactly two); ``heatmap_metric``: the metric of the second heat map (its median
    per cell); ``histograms``: the metrics to histogram."""

    heatmap: Annotated[list[str], Field(min_length=2, max_length=2)] | None = None
    heatmap_metric: str = "final_normal_angle_error_deg"
    histograms: list[str] = list(HISTOGRAM_METRICS)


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
                    did = did_you_mean(h, names)
                    raise ValueError(
                        f"[plots] heatmap column {h!r} is not a [[grid]] axis{did}; "
                        f"grid axes: {', '.join(names) or 'none'}"
                    )
        return self

    @property
    def axes(self) -> list[Axis]:
        return [*self.grid, *self.random]


def is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _kind(v) -> str:
    if isinstance(v, bool):
        return "bool"
    if is_number(v):
        return "number"
    return "string" if isinstance(v, str) else "table or list"


def _one_kind(values: list, what: str) -> None:
    """One column holds one type: an axis may not mix numbers, strings, bools and tables."""
    kinds = sorted({_kind(v) for v in values})
    if len(kinds) > 1:
        raise ValueError(f"{what}: values mix {' and '.join(kinds)}; give one kind per axis")


def normalise(values: list) -> list:
    """One type per column: ints become floats when the axis mixes them."""
    nums = [v for v in values if is_number(v)]
    if nums and any(isinstance(v, float) for v in nums):
        return [float(v) if is_number(v) else v for v in values]
    return list(values)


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
    def criteria(self) -> Criteria:
        return Criteria(**self.spec.criteria.model_dump())

    def grid_points(self) -> dict[str, list]:
        """Each grid axis's column name and values, in order."""
        return {a.column: normalise(a.points()) for a in self.spec.grid}


def shipped_campaigns() -> dict[str, str]:
    """Names of the campaigns shipped with the package and their descriptions."""
    return loader.shipped_files(_SHIPPED)


def load_campaign(name_or_path: str | Path, overrides: dict | None = None) -> Campaign:
    """Load and validate a campaign by shipped name ("paper_angles") or path. ``overrides``
    (dotted field -> value) are added to the campaign's [overrides], e.g. a shorter duration."""
    text, label, here = loader.read_named(name_or_path, "campaign", _SHIPPED)
    raw = loader.parse_toml(text, f"campaign {label}")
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
    try:
        base_raw, base_label = loader.resolve(loader.scenario_ref(spec.base, here))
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
        loader.check_field(key, f"[overrides] of {where}")
    swept = {a.field for a in spec.axes}
    both = sorted(swept & set(fixed))
    if both:
        raise ScenarioError(
            f"{both[0]!r} is both fixed in [overrides] and swept by an axis; remove one ({where})"
        )
    for i, a in enumerate(spec.axes):
        kind = "grid" if i < len(spec.grid) else "random"
        loader.check_field(a.field, f"[[{kind}]] {a.column!r} of {where}")
        if a.relative_to is not None:
            loader.check_field(a.relative_to, f"relative_to of [[{kind}]] {a.column!r} of {where}")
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
        did = did_you_mean(key, names)
        return f"unknown key {key!r} in {where}{did}; allowed: {', '.join(names)}"
    if kind == "missing":
        return f"missing key {key!r} in {where}"
    msg = err["msg"].removeprefix("Value error, ")
    if kind == "value_error":
        return f"{where}: {msg}"
    return f"{where} {key}: {msg}, got {err.get('input')!r}"
