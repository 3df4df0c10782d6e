"""Campaigns: a base scenario swept over grids and seeded random draws of any of its fields.

The pipeline, one module each: :mod:`.spec` (the campaign file), :mod:`.expand` (its runs),
:mod:`.store` (the output directory), :mod:`.run` (running and resuming), :mod:`.summary` and
:mod:`.plots` (what is read back from the results table).

A campaign file (TOML, see ``docs/campaigns.md``) names a ``base`` scenario, fixed
``[overrides]``, ``[[grid]]`` axes (combined as a Cartesian product) and ``[[random]]`` axes
(``n`` joint draws from a seeded generator, crossed with the grid). :func:`expand` turns it into
:class:`~adaptive_contact.batch.Variant` objects; :func:`run_campaign` runs them in batches and
writes each finished batch as its own Parquet part, so a campaign that is killed and started
again with the same command continues where it stopped. At the end the parts are combined into
``results.parquet`` with ``summary.json`` and the plots of :mod:`.plots`.

Output directory::

    parts/part-<first index>-<hash>.parquet   one per finished batch, written atomically
    trajectories/part-....parquet             decimated trajectories (trajectory_stride > 0)
    computed.jsonl                            which session computed which run_ids
    manifest.json                             engine, criteria, stride: a resume must match
    results.parquet, trajectories.parquet     the combined tables, one row per run
    summary.json, *.png                       success rate, percentiles, plots
"""

from __future__ import annotations

from .expand import axis_values, expand
from .plots import write_plots
from .run import ProgressFn, run_campaign
from .spec import (
    FORMAT,
    Axis,
    Campaign,
    CampaignError,
    CampaignSpec,
    CriteriaSpec,
    GridAxis,
    PlotsSpec,
    RandomAxis,
    campaign_from_dict,
    get_field,
    load_campaign,
    shipped_campaigns,
)
from .store import combine, done_run_ids, part_name, read_log, read_results
from .summary import SUMMARY_METRICS, summarize

__all__ = [
    "FORMAT",
    "SUMMARY_METRICS",
    "Axis",
    "Campaign",
    "CampaignError",
    "CampaignSpec",
    "CriteriaSpec",
    "GridAxis",
    "PlotsSpec",
    "ProgressFn",
    "RandomAxis",
    "axis_values",
    "campaign_from_dict",
    "combine",
    "done_run_ids",
    "expand",
    "get_field",
    "load_campaign",
    "part_name",
    "read_log",
    "read_results",
    "run_campaign",
    "shipped_campaigns",
    "summarize",
    "write_plots",
]
