"""Batch engines: what runs one batch of built set-ups.

An engine is ``engine(setups, *, record, criteria) -> list`` with one entry per set-up, in
order. The named engines are those of :func:`adaptive_contact.run` (``reference``,
``compiled``, ``lanes``, ``auto``) and ``mujoco`` (:class:`MujocoEngine`: every run on the
MuJoCo plant, frictionless; ``MujocoEngine(friction=...)`` with Coulomb friction); any other
callable, or an import path
``"package.module:function"``, may be given. Its entries may be
:class:`~adaptive_contact.runner.RunRecord` objects, or (for engines written without them) a
:class:`~adaptive_contact.SimulationResult`, a metrics dict of
:func:`~adaptive_contact.compute_metrics`'s keys, or the exception that stopped the run:
:func:`as_record` turns each into a record judged by the one rule of
:func:`adaptive_contact.outcome.judge`. An engine must not raise for one bad run.
"""

from __future__ import annotations

import importlib
import inspect
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from ..errors import ScenarioError
from ..metrics import compute_metrics
from ..outcome import Criteria, with_outcome
from ..result import SimulationResult
from ..runner import RunRecord, run

Engine = Callable[..., Sequence]

# Set-ups per batch the compiled engines prefer (one batch = one Parquet part of a campaign):
# four blocks of the vectorised loop's 32 lanes, or 32 runs over the per-run loop's threads.
BATCH_SIZES = {"compiled": 32, "lanes": 4 * 32, "auto": 4 * 32}


def _named(name: str) -> Engine:
    def engine(setups, *, record: bool = False, criteria: Criteria | None = None):
        return run(list(setups), engine=name, record=record, criteria=criteria)

    engine.__name__ = engine.__qualname__ = f"{name}_engine"
    engine.engine_name = name
    engine.batch_size = BATCH_SIZES.get(name)
    engine.keeps_trajectories = name != "lanes"
    return engine


# Module attributes by their __qualname__, so that they pickle by reference to worker processes.
reference_engine = _named("reference")
compiled_engine = _named("compiled")
lanes_engine = _named("lanes")
auto_engine = _named("auto")


@dataclass(frozen=True)
class MujocoEngine:
    """Each set-up on a MuJoCo plant of its true robot and contact (Coulomb ``friction``, 0 by
    default; ``timestep`` s), its sensor and actuator wrappers kept: the compiled controller
    step where the MuJoCo loop covers it, else the readable loop (a row's engine column says
    which). The engine named "mujoco" is ``MujocoEngine()``; ``sweep --engine mujoco
    --friction MU`` makes another. Instances pickle to worker processes by value."""

    friction: float = 0.0
    timestep: float = 1e-4

    def __post_init__(self):
        if not (math.isfinite(self.friction) and self.friction >= 0.0):
            raise ScenarioError(f"the MuJoCo engine's friction must be a number >= 0, got {self.friction}")
        if not (math.isfinite(self.timestep) and self.timestep > 0.0):
            raise ScenarioError(f"the MuJoCo engine's timestep must be > 0 s, got {self.timestep}")

    @property
    def engine_name(self) -> str:
        defaults = MujocoEngine.__dataclass_fields__
        extra = [
            f"{k}={getattr(self, k):g}"
            for k in ("friction", "timestep")
            if getattr(self, k) != defaults[k].default
        ]
        return "mujoco" + (f"({', '.join(extra)})" if extra else "")

    def __call__(self, setups, *, record: bool = False, criteria: Criteria | None = None):
        from ..plants.mujoco_plant import mujoco_plant_for

        out = []
        for s in setups:
            try:
                plant = mujoco_plant_for(s, friction=self.friction, timestep=self.timestep)
            except Exception as exc:  # no MuJoCo, or a plant chain it cannot wrap
                out.append(RunRecord.from_error(exc, "mujoco"))
                continue
            out.append(run(s, engine="auto", record=record, criteria=criteria, plant=plant))
        return out


mujoco_engine = MujocoEngine()
ENGINES: dict[str, Engine] = {
    "reference": reference_engine,
    "compiled": compiled_engine,
    "lanes": lanes_engine,
    "auto": auto_engine,
    "mujoco": mujoco_engine,
}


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
    name = getattr(engine, "engine_name", None)
    if name:
        return name
    return f"{getattr(engine, '__module__', '?')}:{getattr(engine, '__qualname__', repr(engine))}"


def keeps_trajectories(engine: str | Engine) -> bool:
    return getattr(get_engine(engine), "keeps_trajectories", True) is not False


def default_chunk_size(n_runs: int, workers: int, engine: str | Engine = "reference") -> int:
    """About eight batches per worker (a smooth progress bar and little work lost to a kill),
    at most 16 runs; an engine with a ``batch_size`` attribute gets batches of that size."""
    preferred = getattr(get_engine(engine), "batch_size", None)
    if preferred:
        return int(preferred)
    return max(1, min(16, math.ceil(n_runs / (8 * max(1, workers)))))


def as_record(entry, criteria: Criteria | None = None, engine: str = "") -> RunRecord:
    """One engine entry as a RunRecord (see the module docstring)."""
    if isinstance(entry, RunRecord):
        return entry
    if isinstance(entry, BaseException):
        return RunRecord.from_error(entry, engine)
    try:
        if isinstance(entry, SimulationResult):  # metrics computed here, so an error is this entry's
            return RunRecord.from_metrics(compute_metrics(entry, criteria), entry, engine)
        if isinstance(entry, Mapping):
            return RunRecord.from_metrics(with_outcome(dict(entry), criteria), None, engine)
    except Exception as exc:  # e.g. a result that stopped before its first sample
        return RunRecord.from_error(exc, engine)
    return RunRecord.from_error(TypeError(f"engine returned a {type(entry).__name__}"), engine)


def run_engine(engine: Engine, setups: list, record: bool, criteria: Criteria | None) -> list[RunRecord]:
    """``engine`` on ``setups``: one RunRecord each. If the engine raises for the whole batch,
    each set-up is retried alone, so one bad run cannot take its neighbours down."""
    if not setups:
        return []
    name = engine_name(engine)
    kwargs = {k: v for k, v in (("record", record), ("criteria", criteria)) if _takes(engine, k)}
    try:
        out = list(engine(setups, **kwargs))
        if len(out) != len(setups):
            raise RuntimeError(f"engine returned {len(out)} results for {len(setups)} setups")
    except Exception as exc:
        if len(setups) == 1:
            return [RunRecord.from_error(exc, name)]
        return [rec for s in setups for rec in run_engine(engine, [s], record, criteria)]
    return [as_record(e, criteria, name) for e in out]


def _takes(fn, name: str) -> bool:
    try:
        params = inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return False
    return name in params or any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
