"""Headline metrics of a run, computed from the result object alone."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .controller.safety import FAULT, STATUS_NAMES
from .geometry import angle_between_deg
from .outcome import DEFAULT_CRITERIA, Criteria, with_outcome
from .result import SimulationResult

# The settling-time bands: relative force band, tangential band (m), normal band (deg).
FORCE_BAND = DEFAULT_CRITERIA.force_band
TANGENTIAL_BAND = DEFAULT_CRITERIA.tangential_m
NORMAL_BAND_DEG = DEFAULT_CRITERIA.normal_deg


def last_time_outside(t: np.ndarray, outside: np.ndarray) -> float:
    """The last time at which ``outside`` holds (0.0 when it never does)."""
    idx = np.flatnonzero(outside)
    return float(t[idx[-1]]) if idx.size else 0.0


# The settling times, each with what "settled" means (the bands of DEFAULT_CRITERIA).
SETTLING = {
    "force_settling_time_s": f"within {100 * FORCE_BAND:g} % of f_d",
    "tangential_settling_time_s": f"within {1e3 * TANGENTIAL_BAND:g} mm along the surface",
    "normal_settling_time_1deg_s": f"within {NORMAL_BAND_DEG:g} deg of n_s",
}


def settled_or_null(metrics: dict) -> dict:
    """Settling times that never happened set to None, with the reason in ``not_settled``
    (metric name -> one line; empty when every band was entered for good). A settling time is
    the last time outside the band: when that is the run's last sample, the error was still
    outside at the end, so the band was never entered for good; a run that stopped early has
    none. Shared by :func:`compute_metrics` and the compiled loops' metrics."""
    why = {}
    for key, band in SETTLING.items():
        if metrics.get("stop_reason"):
            why[key] = "the run stopped early"
        elif metrics[key] is not None and metrics[key] >= metrics["duration_s"] and metrics["samples"] > 1:
            why[key] = f"never {band} for good: outside the band at the last sample"
    for key in why:
        metrics[key] = None
    metrics["not_settled"] = why
    return metrics


def normal_angle_error_deg(result: SimulationResult) -> np.ndarray:
    """Angle between n_hat(t) and the true n_s(t), degrees."""
    return angle_between_deg(result.n_hat, result.n_s)


def compute_metrics(result: SimulationResult, criteria: Criteria | None = None) -> dict:
    """Metrics of one run, with its ``outcome`` and ``reason`` judged by
    :func:`adaptive_contact.outcome.judge` against ``criteria`` (default
    :data:`~adaptive_contact.outcome.DEFAULT_CRITERIA`). Settling times are the last time the
    error is outside its band: |f - f_d| >= 2 % of f_d(t) for the force, |e_tan| >= 1 mm along
    the surface, 1 deg for the normal estimate; None when the band was never entered for good,
    with the reason in ``not_settled`` (see :func:`settled_or_null`).
    A run that went non-finite yields NaN or infinite metrics, silently (no floating-point
    warnings)."""
    with np.errstate(all="ignore"):
        return _compute_metrics(result, criteria)


def _compute_metrics(result: SimulationResult, criteria: Criteria | None = None) -> dict:
    """The body of :func:`compute_metrics`."""
    criteria = criteria or DEFAULT_CRITERIA
    t = result.t
    df = result.f - result.f_d
    ang = normal_angle_error_deg(result)
    dV = np.diff(result.V)
    # V may not rise by more than round-off relative to its size (1e-9 max(1, max|V|)).
    tol = 1e-9 * max(1.0, float(np.max(np.abs(result.V)))) if result.V.size else 0.0
    finite_u = np.all(np.isfinite(result.u), axis=1)
    lost = np.flatnonzero(~(result.f > 0.0))  # a NaN force is no evidence of contact
    window = t >= t[-1] - criteria.force_window_s
    series = (
        result.f,
        result.p,
        result.q,
        result.qd,
        result.n_hat,
        result.e_tan,
        result.theta_hat,
        result.delta_F,
    )
    m = {
        "outcome": None,
        "reason": "",
        "stop_reason": result.stop_reason,
        "mode": result.mode,
        "rate_hz": result.rate_hz,
        "duration_s": float(t[-1]) if t.size else 0.0,
        "force_settling_time_s": last_time_outside(t, np.abs(df) >= FORCE_BAND * result.f_d),
        "tangential_settling_time_s": last_time_outside(t, np.abs(result.e_tan) >= TANGENTIAL_BAND),
        "normal_settling_time_1deg_s": last_time_outside(t, ang >= NORMAL_BAND_DEG),
        "final_normal_angle_error_deg": float(ang[-1]),
        "initial_normal_angle_error_deg": float(ang[0]),
        "max_force_overshoot_N": float(max(0.0, np.max(df))),
        "max_abs_force_error_after_0p5s_N": float(np.max(np.abs(df[t >= 0.5]), initial=0.0)),
        "final_abs_tangential_error_m": float(abs(result.e_tan[-1])),
        "rms_force_error_last_2s_N": float(np.sqrt(np.mean(df[t >= t[-1] - 2.0] ** 2))),
        "contact_lost": bool(lost.size),
        "contact_lost_at_s": float(t[lost[0]]) if lost.size else None,
        "min_force_N": float(np.min(result.f)),
        "V_initial": float(result.V[0]),
        "V_final": float(result.V[-1]),
        # None: the controller has no Lyapunov function (a baseline records V as NaN)
        "V_non_increasing": None if np.all(np.isnan(result.V)) else bool(np.all(dV <= tol)),
        "max_V_increase": float(max(0.0, np.max(dV, initial=0.0))),
        "max_abs_torque_Nm": float(np.max(np.abs(result.u[finite_u]), initial=0.0)),
        "non_finite_torques": int(np.sum(~finite_u)),
        "final_theta0_hat": float(result.theta_hat[-1, 0]),
        "final_theta1_hat": float(result.theta_hat[-1, 1]),
    }
    if result.W_int is not None and not np.all(np.isnan(result.V)):
        m["lyapunov_identity_max_error"] = float(np.max(np.abs(result.V - result.V[0] + result.W_int)))
    codes, counts = np.unique(np.nan_to_num(result.status, nan=-1.0).astype(int), return_counts=True)
    m["status_counts"] = {
        STATUS_NAMES.get(int(c), str(int(c))): int(n) for c, n in zip(codes, counts, strict=True)
    }
    m["fault_samples"] = int(np.sum(result.status == FAULT))
    theta0 = result.theta_hat[:, 0]
    mu = float(result.meta.get("mu", 1.0))
    k_hat = np.where(theta0 > 0, np.abs(theta0) ** (-mu), np.inf)
    m["max_estimated_stiffness"] = float(np.max(k_hat))
    m.update(stiffness_report(m["max_estimated_stiffness"], result.meta))
    if result.f_measured is not None:
        fm = result.f_measured
        m["non_finite_force_readings"] = int(np.sum(~np.isfinite(fm)))
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.abs(df[window]) / np.abs(result.f_d[window])
    ang_w, tan_w = ang[window], np.abs(result.e_tan[window])
    m.update(
        samples=int(t.size),
        finite_series=all(bool(np.all(np.isfinite(a))) for a in series),
        force_window_s=float(criteria.force_window_s),
        max_rel_force_error_window=float(np.max(rel)),
        # quantities that keep moving: their spread over the same window, not one instant
        normal_angle_error_window_max_deg=float(np.max(ang_w)),
        normal_angle_error_window_rms_deg=float(np.sqrt(np.mean(ang_w**2))),
        tangential_error_window_max_m=float(np.max(tan_w)),
        tangential_error_window_rms_m=float(np.sqrt(np.mean(tan_w**2))),
    )
    return with_outcome(settled_or_null(m), criteria)


def stiffness_report(max_estimated_stiffness: float, meta: dict) -> dict:
    """The sampled loop's stability limit for its rate (``meta["stiffness_limit"]``, N/m) against
    the controller's estimate and (known to the simulator only) the surface's true stiffness;
    empty when the run has no limit."""
    limit = meta.get("stiffness_limit")
    if limit is None:
        return {}
    frac = float(meta.get("stiffness_warn_fraction", 0.8))
    k_true = float(meta.get("true_stiffness_max", 0.0))
    return {
        "stiffness_limit": float(limit),
        "stiffness_margin": float(limit / max_estimated_stiffness),
        "stiffness_near_limit": bool(max_estimated_stiffness >= frac * limit),
        "true_stiffness_max": k_true,
        "true_stiffness_near_limit": bool(k_true >= frac * limit),
    }


# The paper's claims for its Section IV example (docs/errata.md, "Claims of Section IV").
PAPER_CLAIMS = [
    ("force error within 2 % of f_d after", "force_settling_time_s", 0.5, "s", "<="),
    ("along-surface error below 1 mm after", "tangential_settling_time_s", 4.0, "s", "<="),
    ("normal estimate within 1 deg of n_s after", "normal_settling_time_1deg_s", 4.0, "s", "<="),
    ("contact lost", "contact_lost", False, "", "=="),
    ("V never increases", "V_non_increasing", True, "", "=="),
]


def paper_comparison(metrics: dict) -> list[dict]:
    """Rows setting the measured metrics beside the paper's claims."""
    rows = []
    for text, key, claim, unit, op in PAPER_CLAIMS:
        value = metrics[key]  # None: a settling time that never happened, which fails the claim
        ok = value is not None and value <= claim if op == "<=" else value == claim
        rows.append({"claim": text, "paper": claim, "measured": value, "unit": unit, "holds": ok})
    return rows


#: Why a metric can be non-finite, written beside it in ``non_finite``.
NON_FINITE_MEANING = {
    "max_estimated_stiffness": "theta0_hat reached 0 or below, so the stiffness estimate "
    "theta0_hat^-mu is unbounded",
}


def json_safe(metrics: dict) -> dict:
    """``metrics`` as valid JSON: each NaN or infinite number becomes null, and ``non_finite``
    names those keys with the value they had ("nan", "inf", "-inf"), followed by what it means
    where :data:`NON_FINITE_MEANING` says ("inf: theta0_hat reached 0 ...")."""
    out, bad = {}, {}
    for key, value in metrics.items():
        if isinstance(value, float | np.floating) and not np.isfinite(value):
            meaning = NON_FINITE_MEANING.get(key)
            out[key] = None
            bad[key] = str(float(value)) + (f": {meaning}" if meaning else "")
        else:
            out[key] = value
    if bad:
        out["non_finite"] = bad
    return out


def write_metrics(metrics: dict, path: str | Path) -> Path:
    """``metrics`` as JSON (strict: non-finite numbers written as null, see :func:`json_safe`)."""
    from .outdir import write_text

    return write_text(path, json.dumps(json_safe(metrics), indent=2, default=float, allow_nan=False))
