"""Controllers side by side: a suite of scenarios x controllers run once each, and the report a
person reads (``adaptive-contact compare SUITE --out DIR``).

* :mod:`.suite` -- the suite file (TOML) and its cells;
* :mod:`.run` -- running the cells in parallel (local processes or a dask scheduler), each
  saved as it finishes, so that a second call resumes;
* :mod:`.report` -- results.parquet, report.md and the self-contained report.html.
"""

from __future__ import annotations

from pathlib import Path

from .report import write_report
from .run import METRICS, SuiteError, lock, run_cell, run_locked, run_suite, unique_cells
from .suite import Cell, Suite, load_suite, shipped_suites, suite_from_dict

__all__ = [
    "METRICS",
    "Cell",
    "Suite",
    "SuiteError",
    "compare",
    "load_suite",
    "run_cell",
    "run_suite",
    "shipped_suites",
    "suite_from_dict",
    "unique_cells",
    "write_report",
]


def compare(suite, out, *, workers=None, scheduler=None, progress=None) -> tuple[list[dict], dict[str, Path]]:
    """Run (or resume) ``suite`` (a :class:`Suite`, a shipped name or a path) into ``out`` and
    write the report there: (rows, {"parquet", "md", "html"} paths)."""
    suite = suite if isinstance(suite, Suite) else load_suite(suite)
    out = Path(out)
    with lock(out):  # the cells and the report of one suite, not another's
        rows = run_locked(suite, out, workers, scheduler, progress)
        return rows, write_report(suite, rows, out)
