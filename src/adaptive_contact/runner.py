"""One entry point for every engine: :func:`run` takes one built set-up or many and returns one
:class:`RunRecord` each, the same record whatever computed it.

Engines:

``"reference"``  the readable simulator (:func:`adaptive_contact.simulate`), any mode and plant;
``"compiled"``   the per-run compiled loop (:mod:`adaptive_contact.fast`; sampled-data mode of the
                 analytic plant), and the compiled controller step driving a bare MuJoCo plant
                 whose contact is constant with mu = 1 (:mod:`adaptive_contact.fast.mujoco_loop`;
                 V and W not computed there);
``"lanes"``      metrics only: the loop vectorised across runs where it covers the set-up, the
                 per-run compiled loop otherwise (``record=False``);
``"auto"``       per set-up, the fastest engine that runs it: ``lanes`` when no trajectory is
                 kept, else ``compiled``, and ``reference`` for what no compiled loop supports.

A set-up an explicitly named compiled engine cannot run is a ``failed`` record saying why (no
silent change of engine); ``auto`` falls back instead, and ``RunRecord.engine`` names the engine
that ran each record. One failed run never stops the others.
"""

from __future__ import annotations

from collections.abc import Sequence

from . import cost
from .errors import ScenarioError
from .metrics import compute_metrics
from .outcome import Criteria, Outcome
from .result import SimulationResult

ENGINE_NAMES = ("reference", "compiled", "lanes", "auto")


class RunRecord:
    """How one run ended and what it measured.

    outcome, reason: see :mod:`adaptive_contact.outcome`; metrics: the keys of
    :func:`~adaptive_contact.compute_metrics` (empty for ``invalid`` and ``failed``); result:
    the :class:`~adaptive_contact.SimulationResult` when trajectories were kept, else None;
    error: the exception of a ``failed`` or ``invalid`` run, else None; engine: what computed it.

    A record that keeps its result computes its metrics (and so its outcome) from it when they
    are first read, against the criteria it was run with; the compiled engines' metrics-only
    records carry the metrics computed on the fly.
    """

    __slots__ = ("result", "error", "engine", "criteria", "_metrics", "_outcome", "_reason")

    def __init__(
        self, result=None, error=None, engine="", criteria=None, metrics=None, outcome=None, reason=""
    ):
        self.result: SimulationResult | None = result
        self.error: BaseException | None = error
        self.engine: str = engine
        self.criteria: Criteria | None = criteria
        self._metrics: dict | None = metrics
        self._outcome: Outcome | None = None if outcome is None else Outcome(outcome)
        self._reason = reason

    @property
    def metrics(self) -> dict:
        if self._metrics is None:
            self._metrics = {} if self.result is None else compute_metrics(self.result, self.criteria)
        return self._metrics

    @property
    def outcome(self) -> Outcome:
        return self._outcome if self._outcome is not None else Outcome(self.metrics["outcome"])

    @property
    def reason(self) -> str:
        return self._reason if self._outcome is not None else self.metrics["reason"]

    @property
    def converged(self) -> bool:
        return self.outcome is Outcome.CONVERGED

    def __repr__(self) -> str:
        kept = "result" if self.result is not None else "metrics only"
        return f"RunRecord({self.outcome.value}, {self.reason!r}, engine={self.engine!r}, {kept})"

    @classmethod
    def from_result(cls, result: SimulationResult, engine: str = "", criteria=None) -> RunRecord:
        return cls(result, None, engine, criteria)

    @classmethod
    def from_metrics(cls, metrics: dict, result=None, engine: str = "") -> RunRecord:
        return cls(result, None, engine, None, metrics)

    @classmethod
    def from_error(cls, exc: BaseException, engine: str = "", outcome=Outcome.FAILED) -> RunRecord:
        from .errors import ScenarioError

        reason = str(exc) if isinstance(exc, ScenarioError) else f"{type(exc).__name__}: {exc}"
        return cls(None, exc, engine, None, {}, outcome, reason)

    def raise_error(self) -> RunRecord:
        """Re-raise the error of a failed run; otherwise return the record itself."""
        if self.error is not None:
            raise self.error
        return self


def run(
    setups,
    mode=None,
    engine: str = "reference",
    record: bool = True,
    criteria: Criteria | None = None,
    *,
    plant=None,
    threads: int | None = None,
    progress=None,
) -> RunRecord | list[RunRecord]:
    """Run one built :class:`~adaptive_contact.Setup` (returns a :class:`RunRecord`) or a
    sequence of them (returns a list, in order).

    mode: :class:`~adaptive_contact.ContinuousTime` or :class:`~adaptive_contact.SampledData`
    for every set-up (default: each set-up's own). engine: see the module docstring.
    record: keep each run's full :class:`SimulationResult` (False: metrics only, which the
    compiled engines compute on the fly). criteria: what counts as converged (default
    :data:`~adaptive_contact.outcome.DEFAULT_CRITERIA`). plant: a plant to run instead of each
    set-up's own (e.g. a MuJoCo plant: the readable loop, or the compiled controller step on
    the compiled engines where the MuJoCo loop covers it). threads: the compiled engines'
    threads (default: every core). progress: called with the simulated time now and then, by
    the reference engine (for a progress bar on a long run).

    A set-up whose run would pass the bounds of :mod:`adaptive_contact.cost` (plant steps, or
    memory for the samples kept) is an ``invalid`` record saying which keys to change; nothing
    is simulated for it.
    """
    from .simulation import ContinuousTime, SampledData

    if mode is not None and not isinstance(mode, ContinuousTime | SampledData):
        raise TypeError(f"mode must be ContinuousTime(...), SampledData(rate_hz) or None, got {mode!r}")
    if criteria is not None and not isinstance(criteria, Criteria):
        raise TypeError(f"criteria must be an adaptive_contact.Criteria or None, got {criteria!r}")
    if engine not in ENGINE_NAMES:
        raise ValueError(f"unknown engine {engine!r}; known: {', '.join(ENGINE_NAMES)}")
    if engine == "lanes" and record:
        raise ValueError(
            "the lanes engine computes metrics on the fly and keeps no trajectories; "
            "pass record=False, or use engine='compiled' or 'auto'"
        )
    single = not isinstance(setups, Sequence)
    batch = [setups] if single else list(setups)
    if plant is not None:
        from dataclasses import replace

        batch = [replace(s, plant=plant) for s in batch]
    records: list = [None] * len(batch)
    for i, setup in enumerate(batch):
        try:  # the reference engine keeps every sample, whatever ``record`` says
            cost.check(cost.estimate(setup, mode, record or engine == "reference"))
        except ScenarioError as exc:
            records[i] = RunRecord.from_error(exc, engine, Outcome.INVALID)
    todo = [i for i, r in enumerate(records) if r is None]
    done = _dispatch([batch[i] for i in todo], mode, engine, bool(record), criteria, threads, progress)
    for i, rec in zip(todo, done, strict=True):
        records[i] = rec
    return records[0] if single else records


def _dispatch(setups, mode, engine, record, criteria, threads, progress=None) -> list[RunRecord]:
    if not setups:
        return []
    if engine == "reference":
        return [_reference(s, mode, record, criteria, progress) for s in setups]
    from .fast import FastUnsupported, compiled_records

    vectorize = engine in ("lanes", "auto") and not record
    out = compiled_records(setups, mode, record, criteria, vectorize=vectorize, threads=threads)
    if engine == "auto":
        for i, rec in enumerate(out):
            if isinstance(rec.error, FastUnsupported):
                out[i] = _reference(setups[i], mode, record, criteria, progress)
    return out


def _reference(setup, mode, record: bool, criteria, progress=None) -> RunRecord:
    try:
        result = setup.simulate(mode, progress=progress)
        if record:
            return RunRecord.from_result(result, "reference", criteria)
        return RunRecord.from_metrics(compute_metrics(result, criteria), None, "reference")
    except Exception as exc:  # a run's failure is its record's, not the caller's
        return RunRecord.from_error(exc, "reference")
