"""From a campaign to its runs: the grid's Cartesian product crossed with the seeded random
draws, each run a :class:`~adaptive_contact.batch.Variant` with a stable id."""

from __future__ import annotations

import itertools
from collections import Counter

import numpy as np

from .. import batch
from ..errors import ScenarioError
from ..scenarios import loader
from .spec import Axis, Campaign, get_field, is_number, normalise


def axis_values(campaign: Campaign) -> tuple[list[list], int | None]:
    """The values of each axis (grid points; random draws) and the number of random samples."""
    spec = campaign.spec
    values = [normalise(a.points()) for a in spec.grid]
    n = spec.random[0].n if spec.random else None
    for i, a in enumerate(spec.random):
        rng = np.random.default_rng(np.random.SeedSequence(spec.seed, spawn_key=(i,)))
        values.append(normalise(a.draw(rng)))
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
        base_fixed = loader.set_fields(base_fixed, campaign.fixed)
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
            raw = loader.set_fields(base_fixed, plain) if plain else base_fixed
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
    if not is_number(ref):
        raise ScenarioError(
            f"{axis.field!r} is relative to {axis.relative_to!r} = {ref!r}, not a number (campaign {label})"
        )
    return ref + value if axis.op == "add" else ref * value
