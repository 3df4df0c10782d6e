"""A campaign's summary: success rate, counts per outcome, percentiles, failed criteria, the
success rate per grid value and the commonest reasons."""

from __future__ import annotations

import json
import re
from collections import Counter
from dataclasses import asdict

import numpy as np

from .. import batch
from ..outcome import OUTCOMES, Outcome
from .spec import HISTOGRAM_METRICS, Campaign

SUMMARY_METRICS = (
    *HISTOGRAM_METRICS,
    "max_rel_force_error_window",
    "normal_angle_error_window_max_deg",
    "tangential_error_window_max_m",
)


def _finite(values) -> np.ndarray:
    a = np.asarray([v for v in values if v is not None], dtype=float)
    return a[np.isfinite(a)]


def summarize(table, campaign: Campaign) -> dict:
    """Success rate, counts per outcome, p5/p50/p95 of the settling times and errors over the
    completed runs, the criteria that failed, and the success rate per grid value."""
    cols = table.to_pydict()
    status = cols.get("outcome", [])
    n = len(status)
    counts = Counter(status)
    valid = n - counts.get("invalid", 0)
    completed = [s is not None and Outcome(s).completed for s in status]
    pct = {}
    for m in SUMMARY_METRICS:
        a = _finite(v for v, ok in zip(cols.get(m, [None] * n), completed, strict=True) if ok)
        pct[m] = (
            {
                "p5": float(np.percentile(a, 5)),
                "p50": float(np.percentile(a, 50)),
                "p95": float(np.percentile(a, 95)),
                "n": int(a.size),
            }
            if a.size
            else {"n": 0}
        )
    failed = {}
    for crit in ("force", "normal", "tangential"):
        failed[crit] = sum(
            1
            for v, s in zip(cols.get(f"ok_{crit}", [None] * n), status, strict=True)
            if v is False and s == "not_converged"
        )
    by_param = {}
    for name, points in campaign.grid_points().items():
        if len(points) < 2:
            continue
        rows = []
        for p in points:
            key = batch.canonical(p)
            sel = [s for v, s in zip(cols[name], status, strict=True) if batch.canonical(uncell(v)) == key]
            conv = sum(s == "converged" for s in sel)
            rows.append(
                {
                    "value": p,
                    "runs": len(sel),
                    "converged": conv,
                    "success_rate": conv / len(sel) if sel else None,
                }
            )
        by_param[name] = rows
    reasons = {}
    for s in ("invalid", "failed", "diverged", "contact_lost"):
        r = Counter(_short(x) for x, st in zip(cols.get("reason", []), status, strict=True) if st == s)
        if r:
            reasons[s] = dict(r.most_common(5))
    return {
        "campaign": campaign.name,
        "description": campaign.spec.description,
        "base": campaign.base_label,
        "seed": campaign.spec.seed,
        "runs": n,
        "counts": {str(s): counts.get(s, 0) for s in OUTCOMES},
        "success_rate": counts.get("converged", 0) / n if n else None,
        "success_rate_valid": counts.get("converged", 0) / valid if valid else None,
        "criteria": asdict(campaign.criteria),
        "criteria_failed": failed,
        "percentiles": pct,
        "by_parameter": by_param,
        "reasons": reasons,
    }


def uncell(v):
    """A parameter cell back to its value (non-scalars are stored as JSON text)."""
    if isinstance(v, str) and v[:1] in "[{":
        try:
            return json.loads(v)
        except json.JSONDecodeError:
            return v
    return v


_NUMBER = re.compile(r"(?<![\w.])-?\d+(?:\.\d+)?(?:e[-+]?\d+)?")


def _short(reason: str) -> str:
    """A reason with its numbers replaced by #, so that like reasons count together."""
    head = _NUMBER.sub("#", reason.split(" (scenario ")[0])
    return head if len(head) <= 160 else head[:157] + "..."
