"""Running (or resuming) a campaign: pending runs in batches, each saved as it finishes."""

from __future__ import annotations

import json
import os
import uuid
from collections import Counter
from collections.abc import Callable
from pathlib import Path

from .. import batch
from ..batch.executors import connected
from ..outcome import OUTCOMES
from .expand import expand
from .plots import write_plots
from .spec import Campaign, CampaignError, load_campaign
from .store import (
    Lock,
    atomic_write_bytes,
    atomic_write_table,
    check_manifest,
    clean_temporaries,
    combine,
    done_run_ids,
    json_default,
    log_batch,
    manifest,
    part_name,
    require_pyarrow,
    trajectory_table,
)
from .summary import summarize

ProgressFn = Callable[[int, int, dict], None]


def run_campaign(
    campaign: Campaign | str | Path,
    out: str | Path,
    *,
    workers: int | None = None,
    scheduler=None,
    engine: str | batch.Engine = "reference",
    chunk_size: int | None = None,
    progress: bool | ProgressFn = False,
) -> dict:
    """Run (or resume) a campaign into ``out`` and return its summary.

    Finished batches are saved as they arrive; runs already saved under ``out/parts`` are not
    computed again. ``workers`` local processes (default: every core; 1 = this process), or a
    dask.distributed ``scheduler`` ("tcp://HOST:PORT" or a Client), reached before ``out`` is
    made (see :func:`adaptive_contact.batch.executors.connect`). ``progress``: True for a rich
    progress bar with an ETA, or a function ``(done, total, counts)``.
    """
    require_pyarrow()  # fail before any work if pyarrow is missing
    batch.get_engine(engine)  # an unknown engine is refused before the output folder is made
    camp = campaign if isinstance(campaign, Campaign) else load_campaign(campaign)
    if camp.spec.trajectory_stride and not batch.keeps_trajectories(engine):
        raise CampaignError(
            f"the engine {batch.engine_name(engine)!r} computes metrics on the fly "
            "and keeps no trajectories; set trajectory_stride = 0 or use --engine compiled"
        )
    with connected(scheduler) as client:  # an address that is wrong or unreachable leaves no folder
        return _sweep(camp, Path(out), workers, client, engine, chunk_size, progress)


def _sweep(camp: Campaign, out: Path, workers, scheduler, engine, chunk_size, progress) -> dict:
    """The rest of :func:`run_campaign`, once the campaign is checked and the scheduler reached."""
    parts_dir, traj_dir = out / "parts", out / "trajectories"
    parts_dir.mkdir(parents=True, exist_ok=True)
    stride = camp.spec.trajectory_stride or None
    if stride:
        traj_dir.mkdir(exist_ok=True)
    variants = expand(camp)
    wanted = {v.run_id for v in variants}
    with Lock(out):
        check_manifest(out, manifest(camp, engine))
        clean_temporaries(parts_dir, traj_dir)
        done = done_run_ids(out)
        stray = [r for r in done if r not in wanted]
        if stray:
            raise CampaignError(
                f"{parts_dir} holds {len(stray)} runs that are not in campaign {camp.label} "
                "(another or an edited campaign); use another --out, or delete the "
                "folder to start again"
            )
        if stride:  # trajectories of a batch whose results part never landed
            for p in traj_dir.glob("part-*.parquet"):
                if not (parts_dir / p.name).exists():
                    p.unlink()
        pending = [v for v in variants if v.run_id not in done]
        n_workers = (os.cpu_count() or 1) if workers is None else workers
        size = chunk_size or batch.default_chunk_size(len(variants), n_workers, engine)
        batches = batch.chunked(pending, size)
        local_workers = None if scheduler is not None else max(1, min(n_workers, len(batches)))
        session = uuid.uuid4().hex[:12]
        counts: Counter = Counter()
        failures: list[tuple[int, BaseException]] = []
        report = _progress(progress, len(variants), len(done))
        try:
            if batches:
                finished = batch.iter_batches(
                    camp.base_raw,
                    batches,
                    engine=engine,
                    criteria=camp.criteria,
                    label=camp.base_label,
                    trajectory_stride=stride,
                    workers=local_workers,
                    scheduler=scheduler,
                )
                for b, res in finished:
                    if isinstance(res, BaseException):
                        failures.append((len(b), res))
                        continue
                    name = part_name(b)
                    if stride:
                        atomic_write_table(trajectory_table(res, b), traj_dir / name)
                    # the results part is the commit: once it exists, these runs are done
                    atomic_write_table(batch.rows_to_table(res.rows, camp.param_names), parts_dir / name)
                    log_batch(out, session, name, b, res.worker)
                    counts.update(r["outcome"] for r in res.rows)
                    report(len(b), counts)
        finally:
            report(None, counts)
        if failures:
            n_lost = sum(n for n, _ in failures)
            first = failures[0][1]
            raise CampaignError(
                f"{n_lost} runs in {len(failures)} batches were not computed "
                f"({type(first).__name__}: {first}); the finished runs are saved in "
                f"{parts_dir}: run the same command again to compute the rest"
            )
        table = combine(out, camp, variants)
        summary = summarize(table, camp)
        summary["plots"] = [p.name for p in write_plots(table, camp, out)]
        text = json.dumps(summary, indent=2, default=json_default)
        atomic_write_bytes(out / "summary.json", text.encode())
        return summary


def _progress(progress, total: int, done: int):
    """A function (n_new | None, counts): None closes the display."""
    if callable(progress):
        state = {"done": done}

        def call(n, counts):
            if n is not None:
                state["done"] += n
                progress(state["done"], total, dict(counts))

        return call
    if not progress:
        return lambda n, counts: None
    from rich import progress as rp
    from rich.console import Console

    bar = rp.Progress(
        rp.TextColumn("[bold]sweep"),
        rp.BarColumn(),
        rp.MofNCompleteColumn(),
        rp.TextColumn("{task.fields[c]}"),
        rp.TimeElapsedColumn(),
        rp.TextColumn("ETA"),
        rp.TimeRemainingColumn(),
        console=Console(stderr=True),
    )
    bar.start()
    task = bar.add_task("sweep", total=total, completed=done, c="" if not done else f"({done} saved before)")

    def update(n, counts):
        if n is None:
            bar.stop()
            return
        text = " ".join(f"{k}={counts[k]}" for k in OUTCOMES if counts.get(k))
        bar.update(task, advance=n, c=text)

    return update
