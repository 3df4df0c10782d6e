"""Batch runs: many scenario variants, one row of metrics per run, in parallel.

A *variant* is a base scenario (its raw TOML dict) plus dotted-field overrides. One *batch* is a
list of variants evaluated together by :func:`evaluate_batch`: every variant is validated and
built, all the built :class:`~adaptive_contact.scenarios.Setup` objects go to the *engine* in one
call, and each result becomes a row (parameters, metrics, status, reason). :func:`run_batch`
splits many variants into batches and spreads them over local processes or a dask.distributed
cluster; :func:`iter_batches` does the same but yields each batch as it finishes.

The engine is the swappable part (see :data:`Engine`). ``"reference"`` runs each setup with the
readable simulator; a compiled engine takes the same list and may integrate all runs at once.

Statuses, in the order they are decided:

``invalid``        the variant fails validation or build (reason: the ScenarioError message);
``diverged``       the run stopped early, produced non-finite values, or raised;
``contact_lost``   the force reached 0 N at some sample;
``converged``      all :class:`Criteria` hold;
``not_converged``  completed, but the reason names the criteria that failed.
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import importlib
import inspect
import json
import math
import multiprocessing
import os
import socket
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import ScenarioError
from .fast import lanes_engine
from .metrics import compute_metrics, normal_angle_error_deg
from .result import SimulationResult
from .scenarios import Setup, build, set_field, validate

STATUSES = ("converged", "not_converged", "contact_lost", "diverged", "invalid")

# The first columns of every row, before the parameter columns.
HEAD = ("run_id", "index")
# Columns after the parameters; the metric columns follow, sorted by name.
TAIL = ("status", "reason")

# An engine runs a batch of built setups: one entry per setup, in order, either its
# SimulationResult, or a metrics dict (see classify_metrics) for an engine that keeps no
# trajectories, or the exception that stopped that run. It must not raise for one bad run.
# An engine with a ``criteria`` keyword parameter is called as engine(setups, criteria=...), so
# that it can compute max_rel_force_error_window over criteria.force_window_s.
Engine = Callable[[Sequence[Setup]], Sequence["SimulationResult | Mapping | BaseException"]]


def reference_engine(setups: Sequence[Setup]) -> list[SimulationResult | BaseException]:
    """The readable simulator, one setup after another (``Setup.run`` in its scenario's mode)."""
    out: list[SimulationResult | BaseException] = []
    for setup in setups:
        try:
            out.append(setup.run())
        except Exception as exc:  # a run's failure is its row's status, not the batch's
            out.append(exc)
    return out


def numba_engine(setups: Sequence[Setup]) -> list:
    """The compiled closed loop (:func:`adaptive_contact.fast.fast_engine`); set-ups it does not
    support fall back to the reference path."""
    from .fast import fast_engine

    return fast_engine(setups)


# "lanes": metrics computed on the fly by the vectorised compiled loop, no trajectories
# (adaptive_contact.fast.lanes_engine, which carries its batch_size and keeps_trajectories).
ENGINES: dict[str, Engine] = {"reference": reference_engine, "numba": numba_engine, "lanes": lanes_engine}


def get_engine(engine: str | Engine) -> Engine:
    """An engine from a name in :data:`ENGINES`, an import path ``"package.module:function"``, or
    the callable itself. Names and import paths resolve in each worker process, so an engine
    registered at run time in the parent only reaches workers by import path or as a callable."""
    if callable(engine):
        return engine
    if engine in ENGINES:
        return ENGINES[engine]
    if isinstance(engine, str) and ":" in engine:
        module, _, attr = engine.partition(":")
        try:
            fn = getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError) as exc:
            raise ScenarioError(f"engine {engine!r} cannot be imported: {exc}") from None
        if not callable(fn):
            raise ScenarioError(f"engine {engine!r} is not callable")
        return fn
    raise ScenarioError(
        f"unknown engine {engine!r}; known: {', '.join(ENGINES)}, "
        "or give an import path 'package.module:function'"
    )


def engine_name(engine: str | Engine) -> str:
    if isinstance(engine, str):
        return engine
    return f"{getattr(engine, '__module__', '?')}:{getattr(engine, '__qualname__', repr(engine))}"


@dataclass(frozen=True)
class Criteria:
    """When a completed run counts as converged: |f - f_d| < ``force_band`` f_d over the last
    ``force_window_s`` seconds (the whole run if shorter), and at the final sample the normal
    estimate within ``normal_deg`` degrees of n_s and |e_tan| < ``tangential_m`` metres."""

    force_band: float = 0.02
    force_window_s: float = 1.0
    normal_deg: float = 1.0
    tangential_m: float = 1e-3


@dataclass(frozen=True)
class Variant:
    """One run: ``overrides`` (dotted field -> value, applied to the base in order), the
    ``params`` written as its row's parameter columns, its position ``index`` and ``run_id``."""

    run_id: str
    overrides: dict
    params: dict = field(default_factory=dict)
    index: int = 0


def _canonical(obj) -> str:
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
    return hashlib.sha256(_canonical(key).encode()).hexdigest()[:16]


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
    raw = base_raw
    for key, value in overrides.items():
        try:
            raw = set_field(raw, key, value)
        except (KeyError, IndexError, ValueError, TypeError) as exc:
            raise ScenarioError(f"cannot set field {key!r}: {type(exc).__name__}: {exc}") from None
    return build(validate(raw, label))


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
    row per variant. Never raises for a run: failures are statuses. If the engine raises for the
    whole batch, each setup is retried alone so one bad run cannot take its neighbours down."""
    run = get_engine(engine)
    criteria = criteria or Criteria()
    rows: list[dict | None] = [None] * len(variants)
    setups, slots = [], []
    for i, v in enumerate(variants):
        try:
            setups.append(build_variant(base_raw, v.overrides, label))
            slots.append(i)
        except Exception as exc:
            reason = str(exc) if isinstance(exc, ScenarioError) else f"{type(exc).__name__}: {exc}"
            rows[i] = _row(v, "invalid", reason, {})
    kwargs = {"criteria": criteria} if _takes_criteria(run) else {}
    results = _run_engine(run, setups, kwargs)
    trajectories = {} if trajectory_stride else None
    for i, res in zip(slots, results, strict=True):
        v = variants[i]
        if isinstance(res, BaseException):
            rows[i] = _row(v, "diverged", f"{type(res).__name__}: {res}", {})
            continue
        try:
            if isinstance(res, Mapping):  # an engine that computed the metrics on the fly
                metrics = scalar_metrics(res)
                status, reason, extra = classify_metrics(metrics, criteria)
                rows[i] = _row(v, status, reason, {**metrics, **extra})
                continue
            metrics = scalar_metrics(compute_metrics(res))
            status, reason, extra = classify(res, metrics, criteria)
        except Exception as exc:  # e.g. an engine that stopped before its first sample
            rows[i] = _row(v, "diverged", f"{type(exc).__name__} in metrics: {exc}", {})
            continue
        rows[i] = _row(v, status, reason, {**metrics, **extra})
        if trajectories is not None:
            trajectories[v.run_id] = {k: np.asarray(c)[::trajectory_stride] for k, c in res.columns().items()}
    return BatchOutput(
        [r for r in rows if r is not None], trajectories, worker=f"{socket.gethostname()}:{os.getpid()}"
    )


def _takes_criteria(run) -> bool:
    try:
        return "criteria" in inspect.signature(run).parameters
    except (TypeError, ValueError):
        return False


def _run_engine(run: Engine, setups: list[Setup], kwargs: dict | None = None) -> list:
    kwargs = kwargs or {}
    if not setups:
        return []
    try:
        results = list(run(setups, **kwargs))
        if len(results) != len(setups):
            raise RuntimeError(f"engine returned {len(results)} results for {len(setups)} setups")
        return results
    except Exception as exc:
        if len(setups) == 1:
            return [exc]
        out = []
        for s in setups:
            out.extend(_run_engine(run, [s], kwargs))
        return out


def scalar_metrics(metrics: dict) -> dict:
    """The metrics as table cells: numbers, bools and strings; nested values as JSON text.
    ``reason`` becomes ``outcome_reason`` (the row's own ``reason`` is the status's)."""
    out = {}
    for k, v in metrics.items():
        if k == "reason":
            k = "outcome_reason"
        if isinstance(v, np.generic):
            v = v.item()
        if v is not None and not isinstance(v, bool | int | float | str):
            v = json.dumps(v, sort_keys=True, default=_jsonable)
        out[k] = v
    return out


def classify(result: SimulationResult, metrics: dict, criteria: Criteria | None = None):
    """(status, reason, extra columns) of a run from its SimulationResult; see the module
    docstring. ``metrics`` are its :func:`compute_metrics`."""
    criteria = criteria or Criteria()
    t = result.t
    series = (result.f, result.p, result.q, result.qd, result.n_hat, result.e_tan)
    finite = all(np.all(np.isfinite(s)) for s in series) and not metrics.get("non_finite_torques", 0)
    lost = np.flatnonzero(result.f <= 0.0)
    lost_at = float(t[lost[0]]) if lost.size else None
    lost_f = float(result.f[lost[0]]) if lost.size else None
    rel_max = ang_end = tan_end = None
    if t.size and finite:
        window = t >= t[-1] - criteria.force_window_s
        rel_max = float(np.max(np.abs(result.f - result.f_d)[window] / np.abs(result.f_d[window])))
        ang_end = float(normal_angle_error_deg(result)[-1])
        tan_end = float(abs(result.e_tan[-1]))
    span = min(criteria.force_window_s, float(t[-1] - t[0])) if t.size else criteria.force_window_s
    return _decide(
        result.outcome, result.reason, finite, lost_at, lost_f, rel_max, ang_end, tan_end, span, criteria
    )


def classify_metrics(metrics: dict, criteria: Criteria | None = None):
    """(status, reason, extra columns) from a metrics dict alone, for engines that compute metrics
    on the fly: the keys of :func:`compute_metrics` (``outcome``, ``reason``, ``contact_lost``,
    ``min_force_N``, ``non_finite_torques``, ``final_normal_angle_error_deg``,
    ``final_abs_tangential_error_m``, ``duration_s``) plus ``max_rel_force_error_window`` over the
    last ``criteria.force_window_s`` s, and optionally ``contact_lost_at_s``."""
    criteria = criteria or Criteria()
    m = metrics
    reason = m.get("outcome_reason", m.get("reason", ""))
    vals = [
        m.get("max_rel_force_error_window"),
        m.get("final_normal_angle_error_deg"),
        m.get("final_abs_tangential_error_m"),
    ]
    finite = not m.get("non_finite_torques", 0) and all(v is not None and math.isfinite(v) for v in vals)
    lost = bool(m.get("contact_lost"))
    span = min(criteria.force_window_s, float(m.get("duration_s", criteria.force_window_s)))
    return _decide(
        m.get("outcome", "ok"),
        reason,
        finite,
        m.get("contact_lost_at_s") if lost else None,
        m.get("min_force_N") if lost else None,
        *vals,
        span,
        criteria,
        lost=lost,
    )


def _decide(outcome, why, finite, lost_at, lost_f, rel_max, ang_end, tan_end, span, criteria, lost=None):
    extra: dict[str, Any] = {
        "contact_lost_at_s": lost_at,
        "max_rel_force_error_window": None,
        "ok_force": None,
        "ok_normal": None,
        "ok_tangential": None,
    }
    if outcome != "ok":
        return "diverged", f"{outcome}: {why}", extra
    if not finite:
        return "diverged", "non-finite values in the state, force or torque", extra
    if lost or lost_at is not None:
        when = f" at t = {lost_at:.4f} s" if lost_at is not None else ""
        force = f"{lost_f:.4g} N" if lost_f is not None else "0 N"
        return "contact_lost", f"force reached {force}{when}", extra
    ok_f = rel_max < criteria.force_band
    ok_n = ang_end < criteria.normal_deg
    ok_t = tan_end < criteria.tangential_m
    extra.update(
        max_rel_force_error_window=rel_max,
        ok_force=bool(ok_f),
        ok_normal=bool(ok_n),
        ok_tangential=bool(ok_t),
    )
    failed = []
    if not ok_f:
        failed.append(
            f"force error {100 * rel_max:.3g} % >= {100 * criteria.force_band:g} % over the last {span:g} s"
        )
    if not ok_n:
        failed.append(f"normal-angle error {ang_end:.3g} deg >= {criteria.normal_deg:g} deg at the end")
    if not ok_t:
        failed.append(
            f"tangential error {tan_end * 1e3:.3g} mm >= {criteria.tangential_m * 1e3:g} mm at the end"
        )
    if failed:
        return "not_converged", "; ".join(failed), extra
    return "converged", "", extra


def _row(v: Variant, status: str, reason: str, metrics: dict) -> dict:
    row = {"run_id": v.run_id, "index": v.index}
    for k, value in v.params.items():
        if value is not None and not isinstance(value, bool | int | float | str):
            value = json.dumps(value, sort_keys=True, default=_jsonable)
        row[k] = value
    row["status"], row["reason"] = status, reason
    clash = set(metrics) & set(row)
    if clash:
        raise ValueError(f"parameter column names {sorted(clash)} clash with metric names; rename them")
    row.update(metrics)
    return row


# -- executors ------------------------------------------------------------------------------


class _Serial:
    """In this process, one batch at a time, computed lazily as results are asked for."""

    def __init__(self):
        self._todo = []

    def submit(self, fn, *args):
        fut: cf.Future = cf.Future()
        self._todo.append((fut, fn, args))
        return fut

    def as_completed(self, futures):
        for fut, fn, args in self._todo:
            try:
                fut.set_result(fn(*args))
            except Exception as exc:
                fut.set_exception(exc)
            yield fut
        self._todo = []

    def close(self, cancel=False):
        self._todo = []


def _exit_with_parent(parent: int, period: float = 0.5) -> None:
    """Worker initializer: leave when the parent goes (a kill -9 of the sweep would otherwise
    leave its pool workers waiting for work forever)."""

    def watch():
        while os.getppid() == parent:
            time.sleep(period)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="exit-with-parent").start()


class _Processes:
    """Local worker processes (spawned: no fork of a threaded parent, same on every OS), each
    leaving on its own if the parent dies."""

    def __init__(self, workers: int):
        ctx = multiprocessing.get_context("spawn")
        self._pool = cf.ProcessPoolExecutor(
            workers, mp_context=ctx, initializer=_exit_with_parent, initargs=(os.getpid(),)
        )

    def submit(self, fn, *args):
        return self._pool.submit(fn, *args)

    def as_completed(self, futures):
        return cf.as_completed(futures)

    def close(self, cancel=False):
        self._pool.shutdown(wait=not cancel, cancel_futures=cancel)


class _Dask:
    """A dask.distributed scheduler (``tcp://HOST:PORT``) or an existing ``Client``."""

    def __init__(self, scheduler):
        try:
            import distributed
        except ImportError:
            raise ScenarioError(
                "--scheduler needs dask.distributed: pip install 'adaptive-contact[campaign]'"
            ) from None
        self._dist = distributed
        self._own = not isinstance(scheduler, distributed.Client)
        self._client = distributed.Client(scheduler) if self._own else scheduler

    def submit(self, fn, *args):
        return self._client.submit(fn, *args, pure=False)

    def as_completed(self, futures):
        return self._dist.as_completed(list(futures))

    def close(self, cancel=False):
        if self._own:
            self._client.close()


@contextmanager
def executor(workers: int | None = None, scheduler=None):
    """Where batches run: ``scheduler`` (a dask address or Client) if given, else ``workers``
    local processes (default: all cores), or this process when ``workers == 1``."""
    if scheduler is not None:
        ex = _Dask(scheduler)
    else:
        workers = (os.cpu_count() or 1) if workers is None else workers
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        ex = _Serial() if workers == 1 else _Processes(workers)
    cancel = True
    try:
        yield ex
        cancel = False
    finally:
        ex.close(cancel)


def chunked(variants: Sequence[Variant], size: int) -> list[list[Variant]]:
    if size < 1:
        raise ValueError(f"chunk size must be >= 1, got {size}")
    return [list(variants[i : i + size]) for i in range(0, len(variants), size)]


def default_chunk_size(n_runs: int, workers: int, engine: str | Engine = "reference") -> int:
    """About eight batches per worker (a smooth progress bar and little work lost to a kill),
    at most 16 runs; an engine with a ``batch_size`` attribute gets batches of that size."""
    preferred = getattr(get_engine(engine), "batch_size", None)
    if preferred:
        return int(preferred)
    return max(1, min(16, math.ceil(n_runs / (8 * max(1, workers)))))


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
    from .scenarios.loader import resolve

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


def rows_to_table(rows: Sequence[dict], param_names: Sequence[str] = ()):
    """A pyarrow Table of rows, columns: run_id, index, parameters, status, reason, then the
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
