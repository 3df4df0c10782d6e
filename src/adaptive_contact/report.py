"""Writing a run's files: timeseries.csv, metrics.json, run.json and the figures."""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
from importlib import metadata
from pathlib import Path

from .metrics import compute_metrics, paper_comparison, write_metrics
from .outdir import write_text
from .result import SimulationResult


def write_run(
    result: SimulationResult,
    outdir: str | Path,
    figures: bool = True,
    scenario_text: str | None = None,
    metrics: dict | None = None,
    provenance: dict | None = None,
    series_format: str = "csv",
) -> dict:
    """Write the run's files into ``outdir`` and return its metrics (``metrics`` if given, the
    run's :func:`compute_metrics` already computed, e.g. a RunRecord's).

    Files: timeseries.csv (or timeseries.parquet, ``series_format``), metrics.json, run.json
    (mode, outcome and, if given, the ``provenance`` of :func:`provenance`), scenario.toml (if
    given), and the PNG figures of :mod:`adaptive_contact.plots`.
    """
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    if series_format not in ("csv", "parquet"):
        raise ValueError(f"series_format must be 'csv' or 'parquet', got {series_format!r}")
    # the small files first: a disk that fills up still leaves the metrics and the provenance
    metrics = compute_metrics(result) if metrics is None else dict(metrics)
    if result.meta.get("scenario") == "paper":
        metrics["paper_comparison"] = paper_comparison(metrics)
    write_metrics(metrics, outdir / "metrics.json")
    meta = result.summary() if provenance is None else {**result.summary(), "provenance": provenance}
    write_text(outdir / "run.json", json.dumps(meta, indent=2, default=str))
    if scenario_text is not None:
        write_text(outdir / "scenario.toml", scenario_text)
    if series_format == "parquet":
        result.to_parquet(outdir / "timeseries.parquet")
    else:
        result.to_csv(outdir / "timeseries.csv")
    if figures:
        from .plots import save_figures

        save_figures(result, outdir)
    return metrics


def _git_commit() -> str | None:
    """The commit of the checkout this package runs from (with "+dirty" for uncommitted
    changes), or None when it is not a git checkout."""
    here = Path(__file__).resolve().parent
    try:
        head = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5
        )
        if head.returncode != 0:
            return None
        dirty = subprocess.run(
            ["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def _version(package: str) -> str | None:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def provenance(scenario=None) -> dict:
    """What a run was made with: the package version and git commit, the versions of Python and
    the numerical libraries, the command line and (given the scenario) its seeds."""
    from . import __version__

    out = {
        "adaptive_contact": __version__,
        "git_commit": _git_commit(),
        "python": sys.version.split()[0],
        **{name: _version(name) for name in ("numpy", "scipy", "numba", "mujoco")},
        "command": shlex.join(sys.argv),
    }
    if scenario is not None:
        sensors = scenario.sensors  # None: no sensor model, no draws
        out["seeds"] = {
            "sensors.seed": None if sensors is None else sensors.seed,
            "simulation.seed": scenario.simulation.seed,
        }
    return out
