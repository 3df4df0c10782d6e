"""Figures of a campaign, read from its results table: histograms of the metrics by outcome, and
for a two-parameter grid a heat map of the success rate (with each cell's commonest outcome) and
one of a chosen metric's median.

Axes carry units (:func:`unit_of`: from the field's name suffix, ``_deg``, ``_s``, ``_hz``, ...,
or from :data:`FIELD_UNITS`), tick values three significant digits (:func:`tick_text`), and
:func:`write_plots` titles every figure with the campaign, its base scenario, plant and rate."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.figure import Figure

from ..batch import canonical
from ..outcome import Outcome
from .summary import uncell

OUTCOME_COLOURS = {
    Outcome.CONVERGED: "#2ca02c",
    Outcome.NOT_CONVERGED: "#ff7f0e",
    Outcome.CONTACT_LOST: "#9467bd",
    Outcome.DIVERGED: "#d62728",
    Outcome.INVALID: "#7f7f7f",
    Outcome.FAILED: "#8c564b",
}
# Units of scenario fields whose names do not end in their unit (docs/conventions.md).
FIELD_UNITS = {
    "contact.stiffness": "N/m^μ",
    "estimates.stiffness": "N/m^μ",
    "contact.exponent": "",
    "fingertip.radius": "m",
    "initial.force": "N",
    "initial.contact_point": "m",
    "surface.point": "m",
    "estimates.theta1": "m",
    "estimates.delta_F": "N·s",
    "controller.alpha": "1/s",
    "controller.beta": "1/s",
    "controller.gamma": "m/(N·s²)",
    "controller.k_f": "",
    "controller.epsilon": "",
    "controller.mu": "",
    "simulation.duration": "s",
    "robot.masses": "kg",
    "robot.link_lengths": "m",
    "robot.gravity": "m/s²",
    "reference.force.offset": "N",
    "reference.force.amplitude": "N",
    "reference.force.omega": "rad/s",
    "reference.position.offset": "m",
    "reference.position.amplitude": "m",
    "reference.position.omega": "rad/s",
}
# Units named by a field's or a metric's last "_" part, longest first.
SUFFIX_UNITS = (
    ("_deg_s", "deg/s"),
    ("_deg", "deg"),
    ("_hz", "Hz"),
    ("_Nm", "N·m"),
    ("_mm", "mm"),
    ("_N", "N"),
    ("_J", "J"),
    ("_m", "m"),
    ("_s", "s"),
)
OUTCOME_CODES = {
    Outcome.CONVERGED: "C",
    Outcome.NOT_CONVERGED: "N",
    Outcome.CONTACT_LOST: "L",
    Outcome.DIVERGED: "D",
    Outcome.INVALID: "I",
    Outcome.FAILED: "F",
}


def unit_of(name: str) -> str | None:
    """The unit of a scenario field or metric name: "N/m^μ" for "contact.stiffness", "deg" for
    "surface.angle_deg", "s" for "force_settling_time_s", "" for a dimensionless one, None when
    the name does not say."""
    if name in FIELD_UNITS:
        return FIELD_UNITS[name]
    for suffix, unit in SUFFIX_UNITS:
        if name.endswith(suffix):
            return unit
    return None


def axis_label(name: str, campaign=None) -> str:
    """``name`` with its unit: "contact.stiffness (N/m^μ)". A grid axis relative to another field
    (``relative_to``) takes the field's unit for ``op = "add"`` and is a ratio for "multiply"."""
    unit = unit_of(name)
    if campaign is not None:
        for a in campaign.spec.grid:
            if a.column == name:
                if a.relative_to is not None and a.op == "multiply":
                    return f"{name} (× {a.relative_to})"
                if unit is None:
                    unit = unit_of(a.field)
    if unit is None:
        return name
    return f"{name} ({unit})" if unit else f"{name} (–)"


def tick_text(v) -> str:
    """A parameter value as a tick label, three significant digits: 14736.1 -> "1.47e4"."""
    if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
        return str(v)
    text = f"{float(v):.3g}"
    if "e" in text:
        mant, exp = text.split("e")
        text = f"{mant}e{int(exp)}"
    return text


def campaign_title(campaign) -> str:
    """One line naming the campaign: "stiffness_mu · base paper · analytic plant · sampled 1000 Hz"."""
    fixed = campaign.fixed
    sim = campaign.base_raw.get("simulation", {}) if isinstance(campaign.base_raw, dict) else {}
    swept = set(campaign.param_names)
    mode = fixed.get("simulation.mode", sim.get("mode", "continuous"))
    if "simulation.mode" in swept:
        rate = "mode swept"
    elif mode == "sampled":
        rate = (
            "sampled, rate swept"
            if "simulation.rate_hz" in swept
            else f"sampled {float(fixed.get('simulation.rate_hz', sim.get('rate_hz', 1000.0))):g} Hz"
        )
    else:
        rate = "continuous time"
    base = Path(str(campaign.base_label)).stem or str(campaign.spec.base)
    return f"{campaign.name} · base {base} · analytic plant · {rate}"


def write_plots(table, campaign, out: str | Path) -> list[Path]:
    """Write histograms.png and, where the grid has two swept axes (or ``[plots] heatmap``
    names two), heatmap_success.png and heatmap_<metric>.png into ``out``."""
    out = Path(out)
    cols = table.to_pydict()
    spec = campaign.spec.plots
    title = campaign_title(campaign)
    written = []
    path = out / "histograms.png"
    histograms(cols, spec.histograms, title=title).savefig(path, dpi=110)
    written.append(path)
    axes = heatmap_axes(campaign)
    if axes is not None:
        grid = campaign.grid_points()
        x, y = axes
        labels = {"xlabel": axis_label(x, campaign), "ylabel": axis_label(y, campaign), "title": title}
        fig = heatmap_success(cols, x, grid[x], y, grid[y], **labels)
        path = out / "heatmap_success.png"
        fig.savefig(path, dpi=110)
        written.append(path)
        if spec.heatmap_metric in cols:
            fig = heatmap_metric(cols, x, grid[x], y, grid[y], spec.heatmap_metric, **labels)
            path = out / f"heatmap_{spec.heatmap_metric}.png"
            fig.savefig(path, dpi=110)
            written.append(path)
    return written


def heatmap_axes(campaign) -> tuple[str, str] | None:
    if campaign.spec.plots.heatmap is not None:
        return tuple(campaign.spec.plots.heatmap)
    swept = [name for name, pts in campaign.grid_points().items() if len(pts) > 1]
    return (swept[0], swept[1]) if len(swept) == 2 else None


def histograms(cols: dict, metrics: list[str], title: str = "") -> Figure:
    """One panel per metric: stacked histograms of the finite values, one colour per outcome."""
    metrics = [m for m in metrics if m in cols]
    n = max(1, len(metrics))
    ncol = min(3, n)
    nrow = int(np.ceil(n / ncol))
    fig = Figure(figsize=(4.2 * ncol, 3.0 * nrow), constrained_layout=True)
    axs = fig.subplots(nrow, ncol, squeeze=False).ravel()
    outcome = cols.get("outcome", [])
    for ax, m in zip(axs, metrics, strict=False):
        data, labels, colours = [], [], []
        for s, c in OUTCOME_COLOURS.items():
            a = np.asarray(
                [v for v, st in zip(cols[m], outcome, strict=True) if st == s and v is not None], dtype=float
            )
            a = a[np.isfinite(a)]
            if a.size:
                data.append(a)
                labels.append(f"{s} ({a.size})")
                colours.append(c)
        if data:
            ax.hist(data, bins=20, stacked=True, color=colours, label=labels)
            ax.legend(fontsize=7)
        else:
            ax.text(0.5, 0.5, "no finite values", ha="center", va="center", transform=ax.transAxes)
        ax.set_title(m, fontsize=9)
        ax.set_xlabel(axis_label(m), fontsize=8)
        ax.set_ylabel("runs")
        ax.grid(True, alpha=0.3)
    for ax in axs[len(metrics) :]:
        ax.set_visible(False)
    if not metrics:
        axs[0].set_visible(True)
        axs[0].text(0.5, 0.5, "no metrics (no run completed)", ha="center", va="center")
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def _cells(cols: dict, x: str, xs: list, y: str, ys: list):
    """For each (j, i) cell of the y-by-x grid, the row indices that fall in it."""
    kx = {canonical(v): i for i, v in enumerate(xs)}
    ky = {canonical(v): j for j, v in enumerate(ys)}
    cells: dict[tuple[int, int], list[int]] = {}
    for r, (vx, vy) in enumerate(zip(cols[x], cols[y], strict=True)):
        i, j = kx.get(canonical(uncell(vx))), ky.get(canonical(uncell(vy)))
        if i is not None and j is not None:
            cells.setdefault((j, i), []).append(r)
    return cells


def _frame(fig: Figure, ax, x, xs, y, ys, image, label, cmap=None, clim=None, xlabel=None, ylabel=None):
    im = ax.imshow(
        np.ma.masked_invalid(image), origin="lower", aspect="auto", interpolation="nearest", cmap=cmap
    )
    if clim is not None:
        im.set_clim(*clim)
    ax.set_xticks(range(len(xs)), [tick_text(v) for v in xs], rotation=45 if len(xs) > 8 else 0, fontsize=7)
    ax.set_yticks(range(len(ys)), [tick_text(v) for v in ys], fontsize=7)
    ax.set_xlabel(xlabel or axis_label(x))
    ax.set_ylabel(ylabel or axis_label(y))
    fig.colorbar(im, ax=ax, label=label)
    return im


def heatmap_success(
    cols: dict, x: str, xs: list, y: str, ys: list, xlabel=None, ylabel=None, title: str = ""
) -> Figure:
    """Fraction of converged runs per cell, annotated with the commonest outcome (C converged,
    N not converged, L contact lost, D diverged, I invalid, F failed)."""
    img = np.full((len(ys), len(xs)), np.nan)
    text = {}
    for (j, i), rows in _cells(cols, x, xs, y, ys).items():
        st = [cols["outcome"][r] for r in rows]
        valid = [s for s in st if s != "invalid"]
        if valid:  # a cell of invalid runs only stays blank (grey)
            img[j, i] = sum(s == "converged" for s in valid) / len(valid)
        text[(j, i)] = OUTCOME_CODES.get(Counter(st).most_common(1)[0][0], "?")
    fig = Figure(figsize=_size(xs, ys), constrained_layout=True)
    ax = fig.subplots()
    cmap = matplotlib.colormaps["RdYlGn"].with_extremes(bad="#d9d9d9")
    _frame(
        fig,
        ax,
        x,
        xs,
        y,
        ys,
        img,
        "converged / valid runs",
        cmap=cmap,
        clim=(0, 1),
        xlabel=xlabel,
        ylabel=ylabel,
    )
    for (j, i), t in text.items():
        ax.text(i, j, t, ha="center", va="center", fontsize=7)
    ax.set_title(
        "commonest outcome: C converged, N not converged, L contact lost,\n"
        "D diverged, F failed, I invalid (grey)",
        fontsize=8,
    )
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def _size(xs, ys):
    return (max(6.0, 3.2 + 0.45 * len(xs)), max(4.0, 2.2 + 0.3 * len(ys)))


def heatmap_metric(
    cols: dict, x: str, xs: list, y: str, ys: list, metric: str, xlabel=None, ylabel=None, title: str = ""
) -> Figure:
    """Median of ``metric`` per cell over the runs that have a finite value."""
    img = np.full((len(ys), len(xs)), np.nan)
    for (j, i), rows in _cells(cols, x, xs, y, ys).items():
        a = np.asarray([cols[metric][r] for r in rows if cols[metric][r] is not None], dtype=float)
        a = a[np.isfinite(a)]
        if a.size:
            img[j, i] = float(np.median(a))
    fig = Figure(figsize=_size(xs, ys), constrained_layout=True)
    ax = fig.subplots()
    cmap = matplotlib.colormaps["viridis"].with_extremes(bad="#d9d9d9")
    _frame(fig, ax, x, xs, y, ys, img, axis_label(metric), cmap=cmap, xlabel=xlabel, ylabel=ylabel)
    ax.set_title(f"median {metric} (blank: no completed run)", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig
