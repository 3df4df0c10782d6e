"""Variants: a base scenario plus dotted-field overrides, each one run with a stable id."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..errors import ScenarioError
from ..scenarios import Setup, build, validate
from ..scenarios.loader import set_fields


@dataclass(frozen=True)
class Variant:
    """One run: ``overrides`` (dotted field -> value, applied to the base in order), the
    ``params`` written as its row's parameter columns, its position ``index`` and ``run_id``."""

    run_id: str
    overrides: dict
    params: dict = field(default_factory=dict)
    index: int = 0


def canonical(obj) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=True, default=_jsonable)


def _jsonable(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"cannot hash a value of type {type(v).__name__}")


def variant_id(base_raw: dict, overrides: dict, sample: int | None = None) -> str:
    """A stable id of a run from what determines it: the base scenario's content, the overrides
    (order-independent) and, for random draws, the sample number. 16 hex digits of SHA-256."""
    key = {"base": base_raw, "overrides": overrides, "sample": sample}
    return hashlib.sha256(canonical(key).encode()).hexdigest()[:16]


def make_variants(
    base_raw: dict, overrides: Sequence[dict], params: Sequence[dict] | None = None
) -> list[Variant]:
    """Variants from a list of override dicts; the parameter columns default to the overrides."""
    params = overrides if params is None else params
    if len(params) != len(overrides):
        raise ValueError(f"{len(overrides)} override sets but {len(params)} parameter sets")
    out = [
        Variant(variant_id(base_raw, dict(o)), dict(o), dict(p), i)
        for i, (o, p) in enumerate(zip(overrides, params, strict=True))
    ]
    seen: dict[str, int] = {}
    for v in out:
        if v.run_id in seen:
            raise ValueError(
                f"variants {seen[v.run_id]} and {v.index} are the same run (overrides {v.overrides})"
            )
        seen[v.run_id] = v.index
    return out


def build_variant(base_raw: dict, overrides: dict, label: str = "<base>") -> Setup:
    """Validate and build one variant; ScenarioError if it cannot be built."""
    try:
        raw = set_fields(base_raw, overrides)
    except (KeyError, IndexError, ValueError, TypeError) as exc:
        what = f"field {exc.field!r}" if hasattr(exc, "field") else "the overrides"
        raise ScenarioError(f"cannot set {what}: {type(exc).__name__}: {exc}") from None
    return build(validate(raw, label))
