"""A campaign's output directory: atomic Parquet parts, the manifest a resume must match, the
log of who computed what, and the combined tables."""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from .. import batch
from ..outdir import DirLock, replacing
from .expand import expand
from .spec import FORMAT, Campaign, CampaignError


def require_pyarrow():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise CampaignError("campaigns write Parquet: pip install 'adaptive-contact[campaign]'") from None
    return pa, pq


def atomic_write_bytes(path: Path, data: bytes) -> None:
    with replacing(path, sync=True) as tmp:
        tmp.write_bytes(data)


def atomic_write_table(table, path: Path) -> None:
    """Write to a temporary name, then rename: a reader sees the whole file or none of it."""
    _, pq = require_pyarrow()
    with replacing(path, sync=True) as tmp:
        pq.write_table(table, tmp)


class Lock(DirLock):
    """The lock a sweep holds on its output folder (see :class:`adaptive_contact.outdir.DirLock`)."""

    def __init__(self, out: Path):
        busy = CampaignError(f"another sweep is writing {out}; wait for it or use another --out")
        super().__init__(out, busy)


def manifest(campaign: Campaign, engine) -> dict:
    return {
        "format": FORMAT,
        "engine": batch.engine_name(engine),
        "criteria": asdict(campaign.criteria),
        "trajectory_stride": campaign.spec.trajectory_stride,
    }


def check_manifest(out: Path, manifest: dict) -> None:
    path = out / "manifest.json"
    if path.exists():
        old = json.loads(path.read_text())
        diff = [k for k in manifest if old.get(k) != manifest[k]]
        if diff:
            k = diff[0]
            raise CampaignError(
                f"{out} was computed with {k} = {old.get(k)!r}, this sweep has "
                f"{manifest[k]!r}; resume with the same settings, or use another --out"
            )
    else:
        atomic_write_bytes(path, json.dumps(manifest, indent=2).encode())


def clean_temporaries(*dirs: Path) -> None:
    for d in dirs:
        for p in d.glob(".*.tmp"):
            p.unlink(missing_ok=True)


def done_run_ids(out: str | Path) -> dict[str, str]:
    """run_id -> part file name of every run already saved under DIR/parts."""
    _, pq = require_pyarrow()
    done: dict[str, str] = {}
    for part in sorted((Path(out) / "parts").glob("part-*.parquet")):
        for rid in pq.read_table(part, columns=["run_id"]).column("run_id").to_pylist():
            if rid in done:
                raise CampaignError(
                    f"run {rid} is in both {done[rid]} and {part.name}; the parts under "
                    f"{part.parent} were not written by one sweep"
                )
            done[rid] = part.name
    return done


def part_name(variants: list[batch.Variant]) -> str:
    digest = hashlib.sha256(",".join(v.run_id for v in variants).encode()).hexdigest()[:12]
    return f"part-{min(v.index for v in variants):06d}-{digest}.parquet"


def trajectory_table(out: batch.BatchOutput, variants: list[batch.Variant]):
    pa, _ = require_pyarrow()
    cols: dict[str, list] = {}
    rids = []
    for v in variants:
        tr = (out.trajectories or {}).get(v.run_id)
        if tr is None:
            continue
        size = len(tr["t"])
        rids.extend([v.run_id] * size)
        for k in tr:
            cols.setdefault(k, [])
        for k, arr in cols.items():
            arr.extend(np.asarray(tr[k], dtype=float).tolist() if k in tr else [None] * size)
    return pa.table({"run_id": pa.array(rids, pa.string()), **{k: pa.array(v) for k, v in cols.items()}})


def json_default(v):
    if isinstance(v, np.generic):
        return v.item()
    return str(v)


def log_batch(out: Path, session: str, name: str, variants: list[batch.Variant], worker: str) -> None:
    line = json.dumps(
        {
            "session": session,
            "pid": os.getpid(),
            "worker": worker,
            "part": name,
            "time": time.time(),
            "run_ids": [v.run_id for v in variants],
        }
    )
    with open(out / "computed.jsonl", "a") as fh:
        fh.write(line + "\n")


def read_log(out: str | Path) -> list[dict]:
    """The entries of DIR/computed.jsonl (a line cut short by a kill is skipped)."""
    path = Path(out) / "computed.jsonl"
    entries = []
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                entries.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return entries


def combine(out: str | Path, campaign: Campaign, variants: list[batch.Variant] | None = None):
    """All parts -> DIR/results.parquet (and DIR/trajectories.parquet): one row per run, ordered
    as the campaign expands, columns run_id, index, parameters, outcome, reason, metrics."""
    pa, pq = require_pyarrow()
    out = Path(out)
    variants = expand(campaign) if variants is None else variants
    index = {v.run_id: v.index for v in variants}
    parts = sorted((out / "parts").glob("part-*.parquet"))
    tables = [pq.read_table(p) for p in parts]
    table = pa.concat_tables(tables, promote_options="permissive") if tables else batch.rows_to_table([])
    rids = table.column("run_id").to_pylist() if table.num_rows else []
    if len(set(rids)) != len(rids):
        raise CampaignError(f"duplicate runs under {out / 'parts'}")
    missing = set(index) - set(rids)
    if missing:
        raise CampaignError(f"{len(missing)} runs of the campaign are not under {out / 'parts'} yet")
    idx = pa.array([index[r] for r in rids], pa.int64())
    table = table.set_column(table.schema.get_field_index("index"), "index", idx).sort_by("index")
    table = table.select(batch.column_order(table.column_names, campaign.param_names))
    atomic_write_table(table, out / "results.parquet")
    if campaign.spec.trajectory_stride:
        tparts = [pq.read_table(p) for p in sorted((out / "trajectories").glob("part-*.parquet"))]
        if tparts:
            tt = pa.concat_tables(tparts, promote_options="permissive")
            order = pa.array([index[r] for r in tt.column("run_id").to_pylist()], pa.int64())
            tt = tt.append_column("index", order).sort_by([("index", "ascending"), ("t", "ascending")])
            atomic_write_table(tt.drop_columns(["index"]), out / "trajectories.parquet")
    return table


def read_results(out: str | Path):
    """DIR/results.parquet as a pyarrow Table."""
    _, pq = require_pyarrow()
    return pq.read_table(Path(out) / "results.parquet")
