"""Batch runs: many scenario variants, one row of metrics per run, in parallel.

The pipeline, one module each:

* :mod:`.variants` -- a *variant* is a base scenario (its raw TOML dict) plus dotted-field
  overrides, with a stable run id;
* :mod:`.engines` -- what runs one batch of built set-ups (the engines of
  :func:`adaptive_contact.run`, or any callable), each entry a
  :class:`~adaptive_contact.runner.RunRecord`;
* :mod:`.rows` -- :func:`evaluate_batch` builds, runs and turns one batch into rows
  (parameters, outcome, reason, metrics);
* :mod:`.executors` -- where batches run: this process, local processes or a dask cluster.

:func:`run_batch` splits many variants into batches and spreads them over the executor;
:func:`iter_batches` does the same but yields each batch as it finishes. A row's ``outcome``
is an :class:`~adaptive_contact.outcome.Outcome`, judged by :func:`adaptive_contact.outcome.judge`.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence

from ..outcome import OUTCOMES, Criteria
from .engines import (
    ENGINES,
    Engine,
    MujocoEngine,
    as_record,
    default_chunk_size,
    engine_name,
    get_engine,
    keeps_trajectories,
    reference_engine,
)
from .executors import chunked, executor
from .rows import HEAD, TAIL, BatchOutput, column_order, evaluate_batch, row, rows_to_table, scalar_metrics
from .variants import Variant, build_variant, canonical, make_variants, variant_id

__all__ = [
    "ENGINES",
    "HEAD",
    "OUTCOMES",
    "TAIL",
    "BatchOutput",
    "Criteria",
    "Engine",
    "Variant",
    "as_record",
    "build_variant",
    "canonical",
    "chunked",
    "column_order",
    "default_chunk_size",
    "engine_name",
    "MujocoEngine",
    "evaluate_batch",
    "executor",
    "get_engine",
    "iter_batches",
    "keeps_trajectories",
    "make_variants",
    "reference_engine",
    "row",
    "rows_to_table",
    "run_batch",
    "scalar_metrics",
    "variant_id",
]


def iter_batches(
    base_raw: dict,
    batches: Sequence[Sequence[Variant]],
    *,
    engine: str | Engine = "reference",
    criteria: Criteria | None = None,
    label: str = "<base>",
    trajectory_stride: int | None = None,
    workers: int | None = None,
    scheduler=None,
) -> Iterator[tuple[list[Variant], BatchOutput | BaseException]]:
    """Evaluate ``batches`` in parallel; yield ``(batch, output)`` as each one finishes, where
    ``output`` is the exception if the batch itself failed (a lost worker, not a bad run)."""
    get_engine(engine)  # fail here, not in every worker
    with executor(workers, scheduler) as ex:
        futures = {}
        for b in batches:
            fut = ex.submit(evaluate_batch, base_raw, list(b), engine, criteria, label, trajectory_stride)
            futures[fut] = list(b)
        for fut in ex.as_completed(futures):
            try:
                out = fut.result()
            except Exception as exc:
                out = exc
            yield futures[fut], out


def run_batch(
    base: str | dict,
    variants: Sequence[Variant | dict],
    *,
    engine: str | Engine = "reference",
    criteria: Criteria | None = None,
    workers: int | None = None,
    scheduler=None,
    chunk_size: int | None = None,
    trajectory_stride: int | None = None,
) -> BatchOutput:
    """Run many variants of ``base`` (a shipped scenario name, a path, or a raw dict) and return
    one row per variant, ordered by ``index``; ``trajectory_stride=k`` also returns every k-th
    sample of each run. ``variants`` are :class:`Variant` or plain override dicts.

    Example: ``run_batch("paper", [{"simulation.mode": "sampled", "surface.angle_deg": a}
    for a in (95.0, 105.0)]).rows``.
    """
    from ..scenarios.loader import resolve

    base_raw, label = (base, "<dict>") if isinstance(base, dict) else resolve(base)
    if variants and not isinstance(variants[0], Variant):
        variants = make_variants(base_raw, variants)
    n_workers = (os.cpu_count() or 1) if workers is None else workers
    size = chunk_size or default_chunk_size(len(variants), n_workers, engine)
    rows: list[dict] = []
    traj: dict | None = {} if trajectory_stride else None
    for batch, out in iter_batches(
        base_raw,
        chunked(variants, size),
        engine=engine,
        criteria=criteria,
        label=label,
        trajectory_stride=trajectory_stride,
        workers=workers,
        scheduler=scheduler,
    ):
        if isinstance(out, BaseException):
            raise RuntimeError(f"a batch of {len(batch)} runs failed: {type(out).__name__}: {out}") from out
        rows.extend(out.rows)
        if traj is not None and out.trajectories:
            traj.update(out.trajectories)
    rows.sort(key=lambda r: r["index"])
    names = list(dict.fromkeys(k for v in variants for k in v.params))
    return BatchOutput(rows, traj, names)
