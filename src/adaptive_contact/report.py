"""Writing a run's files: timeseries.csv, metrics.json, run.json and the figures."""

from __future__ import annotations

from pathlib import Path

from .metrics import compute_metrics, paper_comparison, write_metrics
from .result import SimulationResult


def write_run(
    result: SimulationResult,
    outdir: str | Path,
    figures: bool = True,
    scenario_text: str | None = None,
    metrics: dict | None = None,
) -> dict:
    """Write the run's files into ``outdir`` and return its metrics (``metrics`` if given, the
    run's :func:`compute_metrics` already computed, e.g. a RunRecord's).

    Files: timeseries.csv, metrics.json, run.json (mode, outcome), scenario.toml (if given),
    and the PNG figures of :mod:`adaptive_contact.plots`.
    """
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    result.to_csv(outdir / "timeseries.csv")
    metrics = compute_metrics(result) if metrics is None else dict(metrics)
    if result.meta.get("scenario") == "paper":
        metrics["paper_comparison"] = paper_comparison(metrics)
    write_metrics(metrics, outdir / "metrics.json")
    result.write_meta(outdir / "run.json")
    if scenario_text is not None:
        (outdir / "scenario.toml").write_text(scenario_text)
    if figures:
        from .plots import save_figures

        save_figures(result, outdir)
    return metrics
