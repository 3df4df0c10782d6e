"""One batch of variants evaluated together, and its rows: parameters, outcome, reason, metrics."""

from __future__ import annotations

import json
import os
import socket
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..outcome import DEFAULT_CRITERIA, Criteria, Outcome
from ..runner import RunRecord
from .engines import Engine, get_engine, run_engine
from .variants import Variant, _jsonable, build_variant

# The first columns of every row, before the parameter columns.
HEAD = ("run_id", "index")
# Columns after the parameters (engine: what computed the run); the metric columns follow,
# sorted by name.
TAIL = ("outcome", "reason", "engine")


@dataclass
class BatchOutput:
    """Rows of a batch (one dict per variant, in the batch's order) and, where asked for, the
    decimated trajectories: run_id -> named columns (as ``SimulationResult.columns``)."""

    rows: list[dict]
    trajectories: dict[str, dict[str, np.ndarray]] | None = None
    param_names: list[str] = field(default_factory=list)
    worker: str = ""  # host:pid of the process that computed the batch

    def table(self):
        """The rows as a pyarrow Table (see :func:`rows_to_table`)."""
        return rows_to_table(self.rows, self.param_names)


def evaluate_batch(
    base_raw: dict,
    variants: Sequence[Variant],
    engine: str | Engine = "reference",
    criteria: Criteria | None = None,
    label: str = "<base>",
    trajectory_stride: int | None = None,
) -> BatchOutput:
    """Build every variant, run the buildable ones through ``engine`` in one call, and return one
    row per variant. Never raises for a run: a variant that cannot be built is ``invalid``, a
    run that raised ``failed`` (see :mod:`adaptive_contact.outcome`)."""
    fn = get_engine(engine)
    criteria = criteria or DEFAULT_CRITERIA
    records: list[RunRecord | None] = [None] * len(variants)
    setups, slots = [], []
    for i, v in enumerate(variants):
        try:
            setups.append(build_variant(base_raw, v.overrides, label))
            slots.append(i)
        except Exception as exc:
            records[i] = RunRecord.from_error(exc, outcome=Outcome.INVALID)
    done = run_engine(fn, setups, bool(trajectory_stride), criteria)
    for i, rec in zip(slots, done, strict=True):
        records[i] = rec
    trajectories = {} if trajectory_stride else None
    rows = []
    for v, rec in zip(variants, records, strict=True):
        rows.append(row(v, rec))
        if trajectories is not None and rec.result is not None:
            cols = rec.result.columns().items()
            trajectories[v.run_id] = {k: np.asarray(c)[::trajectory_stride] for k, c in cols}
    return BatchOutput(rows, trajectories, worker=f"{socket.gethostname()}:{os.getpid()}")


def scalar_metrics(metrics: dict) -> dict:
    """The metrics as table cells: numbers, bools and strings; nested values as JSON text."""
    out = {}
    for k, v in metrics.items():
        if isinstance(v, np.generic):
            v = v.item()
        if isinstance(v, Outcome):
            v = v.value
        if v is not None and not isinstance(v, bool | int | float | str):
            v = json.dumps(v, sort_keys=True, default=_jsonable)
        out[k] = v
    return out


def row(v: Variant, rec: RunRecord) -> dict:
    """The table row of one run: run_id, index, the parameters, outcome, reason, engine, the
    metrics."""
    out = {"run_id": v.run_id, "index": v.index}
    for k, value in v.params.items():
        if value is not None and not isinstance(value, bool | int | float | str):
            value = json.dumps(value, sort_keys=True, default=_jsonable)
        out[k] = value
    out["outcome"], out["reason"], out["engine"] = rec.outcome.value, rec.reason, rec.engine
    metrics = {k: c for k, c in scalar_metrics(rec.metrics).items() if k not in TAIL}
    clash = set(metrics) & set(out)
    if clash:
        raise ValueError(f"parameter column names {sorted(clash)} clash with metric names; rename them")
    out.update(metrics)
    return out


def rows_to_table(rows: Sequence[dict], param_names: Sequence[str] = ()):
    """A pyarrow Table of rows, columns: run_id, index, parameters, outcome, reason, then the
    metrics sorted by name (missing cells are null)."""
    import pyarrow as pa

    names: dict[str, None] = {}
    for r in rows:
        names.update(dict.fromkeys(r))
    order = column_order(list(names), param_names)
    return pa.table({k: pa.array([r.get(k) for r in rows]) for k in order})


def column_order(names: Sequence[str], param_names: Sequence[str] = ()) -> list[str]:
    params = [p for p in param_names if p in names]
    fixed = set(HEAD) | set(TAIL) | set(params)
    rest = sorted(n for n in names if n not in fixed)
    return [n for n in HEAD if n in names] + params + [n for n in TAIL if n in names] + rest
