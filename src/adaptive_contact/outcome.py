"""How a run ended: one vocabulary for every engine, every run, batch and campaign.

:class:`Outcome` names the ending, judged from the physics of the run by :func:`judge` against
:class:`Criteria` (the bands and the settle window, defined here and nowhere else). A run's
metrics (:func:`adaptive_contact.compute_metrics`, or the compiled loops' metrics computed on
the fly) carry ``outcome`` and ``reason``; :class:`~adaptive_contact.runner.RunRecord` carries
them for every engine.

The decision, in order:

``invalid``        the scenario fails validation or build (reason: the ScenarioError message);
``failed``         an exception stopped the run (reason: the exception);
``diverged``       the simulation stopped early (non-finite or too fast joint state, singular
                   Jacobian, solver failure) or produced non-finite values;
``contact_lost``   the true contact force reached 0 N at some sample;
``converged``      every criterion of :class:`Criteria` holds;
``not_converged``  completed, but the reason names the criteria that failed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any


class Outcome(StrEnum):
    """How a run ended. Members compare equal to their string values (table cells, JSON)."""

    CONVERGED = "converged"
    NOT_CONVERGED = "not_converged"
    CONTACT_LOST = "contact_lost"
    DIVERGED = "diverged"
    INVALID = "invalid"
    FAILED = "failed"

    @property
    def message(self) -> str:
        """One line saying what the outcome means."""
        return _MESSAGES[self]

    @property
    def completed(self) -> bool:
        """The simulation ran to its end (converged or not, contact kept or lost)."""
        return self in (Outcome.CONVERGED, Outcome.NOT_CONVERGED, Outcome.CONTACT_LOST)


_MESSAGES = {
    Outcome.CONVERGED: "force, normal estimate and along-surface position all within their bands",
    Outcome.NOT_CONVERGED: "ran to the end but at least one criterion failed",
    Outcome.CONTACT_LOST: "the contact force reached 0 N: the fingertip left the surface",
    Outcome.DIVERGED: "the simulation stopped early or produced non-finite values",
    Outcome.INVALID: "the scenario is invalid and was not run",
    Outcome.FAILED: "an exception stopped the run",
}

#: Outcomes in the order tables and progress bars list them.
OUTCOMES: tuple[Outcome, ...] = tuple(Outcome)


@dataclass(frozen=True)
class Criteria:
    """When a completed run counts as converged, and the bands of the settling-time metrics.

    Converged: |f - f_d| < ``force_band`` f_d over the last ``force_window_s`` seconds (the whole
    run if shorter), and at the final sample the normal estimate within ``normal_deg`` degrees
    of n_s and |e_tan| < ``tangential_m`` metres. The settling times of
    :func:`~adaptive_contact.compute_metrics` use the bands of :data:`DEFAULT_CRITERIA`.
    """

    force_band: float = 0.02
    force_window_s: float = 1.0
    normal_deg: float = 1.0
    tangential_m: float = 1e-3

    def __post_init__(self):
        for name in ("force_band", "force_window_s", "normal_deg", "tangential_m"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"criteria {name} must be a finite number > 0, got {value!r}")


DEFAULT_CRITERIA = Criteria()


def _finite(v) -> bool:
    return v is not None and math.isfinite(v)


def judge(metrics: dict, criteria: Criteria | None = None) -> tuple[Outcome, str, dict[str, Any]]:
    """(outcome, reason, checks) of a run from its metrics alone.

    Reads the keys ``stop_reason`` (empty when the run reached its duration), ``finite_series``,
    ``non_finite_torques``, ``contact_lost``, ``contact_lost_at_s``, ``min_force_N``,
    ``max_rel_force_error_window``, ``final_normal_angle_error_deg``,
    ``final_abs_tangential_error_m`` and ``duration_s``, which both :func:`compute_metrics` and
    the compiled loops provide. ``checks`` are the table columns ok_force, ok_normal,
    ok_tangential (None unless the run completed with finite values and kept contact).
    """
    c = criteria or DEFAULT_CRITERIA
    m = metrics
    checks: dict[str, Any] = {"ok_force": None, "ok_normal": None, "ok_tangential": None}
    stop = m.get("stop_reason", "")
    if stop:
        return Outcome.DIVERGED, stop, checks
    if not m.get("finite_series", True) or m.get("non_finite_torques", 0):
        return Outcome.DIVERGED, "non-finite values in the state, force or torque", checks
    if m.get("contact_lost"):
        at = m.get("contact_lost_at_s")
        when = f" at t = {at:.4f} s" if at is not None else ""
        f_min = m.get("min_force_N")
        force = f"{f_min:.4g} N" if f_min is not None else "0 N"
        return Outcome.CONTACT_LOST, f"force reached {force}{when}", checks
    rel_max = m.get("max_rel_force_error_window")
    ang_end = m.get("final_normal_angle_error_deg")
    tan_end = m.get("final_abs_tangential_error_m")
    if not (_finite(ang_end) and _finite(tan_end)):
        return Outcome.DIVERGED, "non-finite values in the state, force or torque", checks
    span = min(c.force_window_s, float(m.get("duration_s", c.force_window_s)))
    ok_f = rel_max is not None and rel_max < c.force_band
    ok_n = ang_end < c.normal_deg
    ok_t = tan_end < c.tangential_m
    checks.update(ok_force=bool(ok_f), ok_normal=bool(ok_n), ok_tangential=bool(ok_t))
    failed = []
    if not ok_f:
        rel = math.nan if rel_max is None else rel_max
        failed.append(f"force error {100 * rel:.3g} % >= {100 * c.force_band:g} % over the last {span:g} s")
    if not ok_n:
        failed.append(f"normal-angle error {ang_end:.3g} deg >= {c.normal_deg:g} deg at the end")
    if not ok_t:
        failed.append(f"tangential error {tan_end * 1e3:.3g} mm >= {c.tangential_m * 1e3:g} mm at the end")
    if failed:
        return Outcome.NOT_CONVERGED, "; ".join(failed), checks
    return Outcome.CONVERGED, "", checks


def with_outcome(metrics: dict, criteria: Criteria | None = None) -> dict:
    """``metrics`` with ``outcome`` (an :class:`Outcome`), ``reason`` and the checks of
    :func:`judge` filled in: the last step of every engine's metrics."""
    outcome, reason, checks = judge(metrics, criteria)
    metrics["outcome"] = outcome
    metrics["reason"] = reason
    metrics.update(checks)
    return metrics
