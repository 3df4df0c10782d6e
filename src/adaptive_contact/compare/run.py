"""Running a suite: every (scenario, controller) cell once, in parallel, each saved as it
finishes so that a second call into the same folder computes only what is missing."""

from __future__ import annotations

import json
import math
import os
import re
import socket
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..campaign.store import atomic_write_bytes
from ..errors import ScenarioError
from ..outdir import DirLock
from .suite import FORMAT, Cell, Suite, load_suite

#: The table's metrics: key, heading, unit, scale from the stored SI value, and how a missing
#: value reads.
METRICS = (
    ("force_rms_N", "force RMS error after settling", "N", 1.0, "no contact"),
    ("along_rms_mm", "along-surface RMS error after settling", "mm", 1.0, "no contact"),
    ("force_settling_time_s", "force settling time (2 %)", "s", 1.0, "never"),
    ("normal_settling_time_1deg_s", "normal settling time (1\N{DEGREE SIGN})", "s", 1.0, "never"),
    ("max_force_overshoot_N", "force overshoot", "N", 1.0, "none"),
    ("contact_lost_at_s", "contact lost at", "s", 1.0, "kept"),
    ("max_abs_torque_Nm", "peak torque", "N m", 1.0, "-"),
    ("final_normal_angle_error_deg", "final normal error", "\N{DEGREE SIGN}", 1.0, "-"),
)
#: Seconds at the end of a run that stand for "after settling" when the signal never settles.
TAIL_S = 2.0


class SuiteError(RuntimeError):
    """An output folder that holds another suite's results, or cells left uncomputed."""


def after_settling(t: np.ndarray, err: np.ndarray, settled_at) -> tuple[float, float]:
    """(RMS of ``err`` from ``settled_at``, where that window starts); a signal that never
    settles is measured over the last :data:`TAIL_S` seconds."""
    start = float(settled_at) if settled_at is not None else float(t[-1]) - TAIL_S
    start = min(max(start, float(t[0])), float(t[-1]))
    sel = t >= start
    return float(np.sqrt(np.mean(err[sel] ** 2))), start


def _run(setup, cell: Cell):
    """The cell's run record on its plant (MuJoCo with the cell's friction, or the set-up's own)."""
    from ..runner import RunRecord, run
    from ..simulation import SampledData

    plant = None
    if cell.plant == "mujoco":
        from ..plants.mujoco_plant import mujoco_plant_for

        try:
            plant = mujoco_plant_for(setup, friction=cell.friction)
        except Exception as exc:  # no MuJoCo, or a plant chain it cannot wrap
            return RunRecord.from_error(exc)
    return run(setup, SampledData(cell.rate_hz), engine="auto", record=True, plant=plant, threads=1)


def run_cell(cell: Cell) -> dict:
    """One cell: its row (the run's metrics and the table's) and its decimated time series.
    Never raises for the run itself: a cell that cannot be built or run is a row saying why."""
    from ..batch.rows import scalar_metrics
    from ..metrics import normal_angle_error_deg
    from ..outcome import Outcome
    from ..runner import RunRecord
    from ..scenarios import build, validate

    began = time.perf_counter()
    try:
        setup = build(validate(cell.raw, f"{cell.scenario} x {cell.controller}"))
    except Exception as exc:
        record = RunRecord.from_error(exc, outcome=Outcome.INVALID)
    else:
        record = _run(setup, cell)
    row = {
        "scenario": cell.scenario,
        "controller": cell.controller,
        "label": cell.label,
        "plant": cell.plant,
        "friction": cell.friction,
        "cell_id": cell.cell_id,
        "outcome": record.outcome.value,
        "reason": record.reason,
        "engine": record.engine,
    }
    m = record.metrics or {}
    row.update((k, v) for k, v in scalar_metrics(m).items() if k not in ("outcome", "reason"))
    series = {}
    res = record.result
    if res is not None and len(res.t) > 1:
        err_f = res.f - res.f_d
        settled = m.get("force_settling_time_s")
        row["force_rms_N"], row["force_window_from_s"] = after_settling(res.t, err_f, settled)
        e_tan = np.asarray(res.e_tan, dtype=float)
        rms, start = after_settling(res.t, e_tan, m.get("tangential_settling_time_s"))
        row["along_rms_mm"], row["along_window_from_s"] = rms * 1e3, start
        if m.get("contact_lost"):  # errors measured against a surface the tip has left say nothing
            row["force_rms_N"] = row["along_rms_mm"] = None
        k = cell.stride
        series = {
            "t": res.t[::k],
            "f": res.f[::k],
            "f_d": res.f_d[::k],
            "e_tan_mm": e_tan[::k] * 1e3,
            "normal_err_deg": normal_angle_error_deg(res)[::k],
        }
    row["cell_wall_s"] = time.perf_counter() - began  # build, run and metrics, in the worker
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    return {"row": row, "series": {k: np.asarray(v, dtype=float) for k, v in series.items()}}


CELL_FILE = re.compile(r"^[0-9a-f]{16}\.json$")


def _check_folder(out: Path, suite: Suite) -> None:
    """Refuse a folder of another format or holding cells this suite does not have; remove the
    temporary files a killed run left behind."""
    cells_dir = out / "cells"
    stamp = out / "suite.json"
    if stamp.is_file():
        try:
            old = json.loads(stamp.read_text()).get("format")
        except (OSError, ValueError, AttributeError):
            old = None
        if old != FORMAT:
            raise SuiteError(
                f"{out} holds cells of another format ({old!r}, this version writes {FORMAT}); "
                "use another --out, or delete the folder to start again"
            )
    for p in cells_dir.glob(".*.partial.*"):  # a write that never finished
        p.unlink(missing_ok=True)
    wanted = {c.cell_id for c in suite.cells}
    stray = sorted(p.stem for p in cells_dir.iterdir() if CELL_FILE.match(p.name) and p.stem not in wanted)
    if stray:
        raise SuiteError(
            f"{cells_dir} holds {len(stray)} cells that are not in suite {suite.label} (another "
            "suite, or this one with a controller or scenario removed or changed); use another --out, "
            f"or delete those cells ({', '.join(stray[:3])}{', ...' if len(stray) > 3 else ''}) to go on"
        )
    atomic_write_bytes(stamp, json.dumps({"format": FORMAT}, indent=2).encode())


def unique_cells(suite: Suite) -> int:
    """How many runs a suite needs: two controllers that set the same gains on a scenario share one."""
    return len({c.cell_id for c in suite.cells})


def lock(out: Path) -> DirLock:
    out.mkdir(parents=True, exist_ok=True)
    return DirLock(out, SuiteError(f"another compare is writing {out}; wait for it or use another --out"))


def run_suite(
    suite: Suite | str | Path,
    out: str | Path,
    *,
    workers: int | None = None,
    scheduler=None,
    progress: Callable[[int, int], None] | None = None,
) -> list[dict]:
    """Run (or resume) every cell of ``suite`` into ``out``/cells and return the rows in the
    suite's order (scenario by scenario, controllers in the suite's order); see
    :func:`adaptive_contact.compare.compare` for the report."""
    suite = suite if isinstance(suite, Suite) else load_suite(suite)
    out = Path(out)
    with lock(out):
        return run_locked(suite, out, workers, scheduler, progress)


def run_locked(suite: Suite, out: Path, workers, scheduler, progress) -> list[dict]:
    """:func:`run_suite` with ``out`` already locked by the caller."""
    from ..batch.executors import connected, executor

    with connected(scheduler) as client:
        cells_dir = out / "cells"
        cells_dir.mkdir(parents=True, exist_ok=True)
        _check_folder(out, suite)
        # two controllers that set the same gains on a scenario are one cell, computed once
        pending = list({c.cell_id: c for c in suite.cells if not _done(cells_dir, c)}.values())
        # the slow cells first (the physics engine, the URDF arms), so that no worker idles at the end
        pending.sort(key=lambda c: (c.plant != "mujoco", "urdf" not in json.dumps(c.raw["robot"])))
        total = unique_cells(suite)
        done = total - len(pending)
        if progress:
            progress(done, total)
        failures = []
        if pending:
            n = workers if scheduler is not None or workers is not None else None
            local = None if client is not None else min(n or _cores(), len(pending))
            with executor(local, client) as ex:
                futures = {ex.submit(run_cell, c): c for c in pending}
                for fut in ex.as_completed(futures):
                    cell = futures[fut]
                    try:
                        _save(cells_dir, cell, fut.result())
                    except Exception as exc:  # a lost worker: the others' cells are kept
                        failures.append((cell, exc))
                        continue
                    done += 1
                    if progress:
                        progress(done, total)
        if failures:
            cell, exc = failures[0]
            raise SuiteError(
                f"{len(failures)} cells were not computed ({cell.scenario} x {cell.controller}: "
                f"{type(exc).__name__}: {exc}); the finished cells are saved in {cells_dir}: "
                "run the same command again to compute the rest"
            )
    return [load_cell(cells_dir, c) for c in suite.cells]


def _cores() -> int:
    return os.cpu_count() or 1


def _done(cells_dir: Path, cell: Cell) -> bool:
    return (cells_dir / f"{cell.cell_id}.json").is_file() and (cells_dir / f"{cell.cell_id}.npz").is_file()


def _save(cells_dir: Path, cell: Cell, result: dict) -> None:
    import io

    buf = io.BytesIO()
    np.savez(buf, **result["series"])
    atomic_write_bytes(cells_dir / f"{cell.cell_id}.npz", buf.getvalue())
    # the row is the commit: once it exists (after the series), the cell is done
    text = json.dumps(result["row"], indent=1, default=_json_default, allow_nan=True)
    atomic_write_bytes(cells_dir / f"{cell.cell_id}.json", text.encode())


def _json_default(v):
    if isinstance(v, np.generic):
        return v.item()
    raise TypeError(f"cannot store a value of type {type(v).__name__}")


def load_cell(cells_dir: Path, cell: Cell) -> dict:
    """A saved cell: its row, with the series under ``"series"``."""
    row = json.loads((cells_dir / f"{cell.cell_id}.json").read_text())
    with np.load(cells_dir / f"{cell.cell_id}.npz") as z:
        row["series"] = {k: z[k] for k in z.files}
    # a cell two controllers share, or a label edited in the suite file: the run is the same
    row.update(scenario=cell.scenario, controller=cell.controller, label=cell.label)
    return row


def finite(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def check_workers(workers: int | None) -> None:
    if workers is not None and not 1 <= workers <= 1024:
        raise ScenarioError(f"workers must be 1 to 1024, got {workers}")
