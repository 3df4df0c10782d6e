"""The comparison report: results.parquet, report.md and a self-contained report.html (figures
embedded as PNG data, the table sortable in the page, no network needed to read it)."""

from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path

import numpy as np

from ..campaign.store import atomic_write_bytes
from ..outdir import write_text
from .run import METRICS, finite
from .suite import Suite

#: The metrics a scenario's ranking is taken over (the others are shown, not ranked).
RANKED = (
    "force_rms_N",
    "along_rms_mm",
    "force_settling_time_s",
    "normal_settling_time_1deg_s",
    "max_abs_torque_Nm",
    "final_normal_angle_error_deg",
)


#: Outcomes whose run reached its end (their numbers mean something, contact kept or not).
COMPLETED = ("converged", "not_converged", "contact_lost")


def usable(row: dict) -> bool:
    """A run whose numbers can be compared: it completed and kept contact."""
    return row["outcome"] in ("converged", "not_converged")


def value(row: dict, key: str):
    """The cell's number, or None (never settled, contact lost, not run)."""
    v = row.get(key)
    return float(v) if finite(v) else None


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= 1e-9 * max(abs(a), abs(b)) + 1e-15


def best_rows(rows: list[dict], key: str) -> set[int]:
    """Indices of the best rows of a metric among the usable runs: the smallest value (ties all
    marked); for the contact column every run that kept contact. A never-settled time is worse
    than any time."""
    if key == "contact_lost_at_s":
        return {i for i, r in enumerate(rows) if usable(r)}
    vals = [(value(r, key), i) for i, r in enumerate(rows) if usable(r)]
    vals = [(v, i) for v, i in vals if v is not None]
    if not vals:
        return set()
    lo = min(v for v, _ in vals)
    return {i for v, i in vals if _close(v, lo)}


def cell_text(row: dict, key: str, missing: str) -> str:
    if row["outcome"] not in COMPLETED:  # failed, invalid, diverged: no number means anything
        return row["outcome"]
    if key == "contact_lost_at_s":
        at = value(row, key)
        return missing if not row.get("contact_lost") else (f"{at:.3g}" if at is not None else "lost")
    v = value(row, key)
    return missing if v is None else f"{v:.3g}"


def sort_key(row: dict, key: str) -> float:
    """The value a header click sorts by, smaller is better: missing values after every number,
    runs that did not complete last; in the contact column, kept first, then the later losses."""
    if row["outcome"] not in COMPLETED:
        return 1e300
    if key == "contact_lost_at_s":
        at = value(row, key)
        return -1.0 if not row.get("contact_lost") else 1e6 - (at if at is not None else 0.0)
    v = value(row, key)
    return 1e299 if v is None else v


def ranking(rows: list[dict]) -> list[tuple[float, int]]:
    """(mean rank over :data:`RANKED`, row index), best first. Equal values share their mean
    rank; runs that did not keep contact rank after every usable run."""
    from scipy.stats import rankdata

    n = len(rows)
    ranks = np.zeros(n)
    for key in RANKED:
        keys = [(0 if usable(r) else 1, sort_key(r, key)) for r in rows]
        # equal within the tolerance of best_rows: the same key, so the same (mean) rank
        levels = sorted(set(keys))
        merged, rep = {}, None
        for k in levels:
            if rep is None or k[0] != rep[0] or not _close(k[1], rep[1]):
                rep = k
            merged[k] = rep
        ranks += rankdata([levels.index(merged[k]) for k in keys], method="average")
    ranks /= len(RANKED)
    return sorted((float(ranks[i]), i) for i in range(n))


def paragraph(scenario: str, rows: list[dict]) -> str:
    """Who did best and worst on a scenario, by the numbers."""
    if not rows:
        return f"{scenario} has no runs."
    done = [r for r in rows if usable(r)]
    if not done:
        return (
            f"On {scenario}, no controller kept contact to the end: "
            + "; ".join(
                f"{r['label']}: {r['outcome']}" + (f" ({r['reason']})" if r["reason"] else "") for r in rows
            )
            + "."
        )
    order = ranking(rows)
    top = [i for m, i in order if _close(m, order[0][0])]
    best = rows[top[0]]
    names = " and ".join(rows[i]["label"] for i in top)
    won = [h for key, h, _u, _s, _m in METRICS if key in RANKED and top[0] in best_rows(rows, key)]
    verb = "tie for best" if len(top) > 1 else "ranks best"
    text = f"On {scenario}, {names} {verb} by the mean rank over six metrics"
    if won and len(top) == 1:
        text += f" (best {', '.join(won)})"
    fr, al = value(best, "force_rms_N"), value(best, "along_rms_mm")
    if fr is not None and al is not None and len(top) == 1:
        text += f", with a force RMS error of {fr:.3g} N and an along-surface RMS error of {al:.3g} mm"
    text += "."
    bottom = [i for m, i in order if _close(m, order[-1][0])]
    if len(top) == len(rows) or set(bottom) & set(top):
        return text  # one controller, or all alike: no worst to name
    worst = rows[bottom[-1]]
    text += " "
    if worst["outcome"] not in COMPLETED:
        text += f"{worst['label']} ranks worst: {worst['outcome']}" + (
            f" ({worst['reason']})." if worst["reason"] else "."
        )
    elif worst.get("contact_lost"):
        at = value(worst, "contact_lost_at_s")
        when = f" at {at:.3g} s." if at is not None else "."
        text += f"{worst['label']} ranks worst: it lost contact{when}"
    else:
        fr, al = value(worst, "force_rms_N"), value(worst, "along_rms_mm")
        text += f"{worst['label']} ranks worst"
        if fr is not None and al is not None:
            text += f", with {fr:.3g} N and {al:.3g} mm"
        text += "."
    lost = [r["label"] for r in rows if r.get("contact_lost") and r is not worst]
    if lost:
        text += f" Contact was also lost by {', '.join(lost)}."
    failed = [
        f"{r['label']} ({r['outcome']})" for r in rows if r["outcome"] not in COMPLETED and r is not worst
    ]
    if failed:
        text += f" Did not complete: {', '.join(failed)}."
    return text


# -- figures -------------------------------------------------------------------------------


def _png(fig) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return buf.getvalue()


def overlay_figure(scenario: str, rows: list[dict]) -> bytes:
    """Force, along-surface error and normal error of every controller on one scenario."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    fig.subplots_adjust(left=0.1, right=0.98, top=0.86, bottom=0.07, hspace=0.12)  # no layout pass
    drawn_fd = False
    for i, r in enumerate(rows):
        s = r["series"]
        if "t" not in s:
            continue
        color = f"C{i % 10}"
        if not drawn_fd:
            axes[0].plot(s["t"], s["f_d"], "k--", lw=1, label="f_d")
            drawn_fd = True
        axes[0].plot(s["t"], s["f"], color=color, lw=1, label=r["label"])
        axes[1].plot(s["t"], s["e_tan_mm"], color=color, lw=1)
        axes[2].plot(s["t"], s["normal_err_deg"], color=color, lw=1)
    fd_max = max((float(np.max(r["series"]["f_d"])) for r in rows if "t" in r["series"]), default=1.0)
    axes[0].set_ylim(0.0, 2.0 * fd_max)  # a start-up spike would flatten the rest; it is clipped
    axes[0].set_ylabel("force f (N)")
    axes[1].set_ylabel("along-surface error (mm)")
    axes[2].set_ylabel("normal error (\N{DEGREE SIGN})")
    axes[2].set_xlabel("t (s)")
    fig.legend(
        *axes[0].get_legend_handles_labels(),
        fontsize=7,
        ncol=4,
        loc="upper center",
        bbox_to_anchor=(0.54, 0.955),
    )
    fig.suptitle(f"{scenario}: every controller (force axis clipped at 2 max f_d)", y=0.99)
    for ax in axes:
        ax.grid(alpha=0.3)
    return _png(fig)


def bars_figure(scenario: str, rows: list[dict]) -> bytes:
    """One small bar chart per metric, a bar per controller with its value; a run with no
    value is marked instead of drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [m for m in METRICS if m[0] != "contact_lost_at_s"]
    fig, axes = plt.subplots(2, 4, figsize=(11, 5))
    axes = axes.ravel()
    labels = [r["label"] for r in rows]
    y = np.arange(len(rows))
    for k, (ax, (key, head, unit, _s, missing)) in enumerate(zip(axes, keys, strict=False)):
        vals = [value(r, key) if usable(r) else None for r in rows]
        best = best_rows(rows, key)
        top = max([v for v in vals if v is not None] + [1e-300])
        for j, v in enumerate(vals):
            if v is None:
                why = missing if usable(rows[j]) else "lost/failed"
                ax.text(0, j, " " + why, va="center", fontsize=7, color="tab:red")
                continue
            ax.barh(j, v, color="tab:green" if j in best else "tab:gray")
            ax.text(v, j, f" {v:.3g}", va="center", fontsize=7)
        ax.set_xlim(0, top * 1.45)
        ax.set_xticks([])
        ax.set_yticks(y, labels if k % 4 == 0 else [""] * len(rows), fontsize=7)
        ax.invert_yaxis()
        ax.set_title(f"{head} ({unit})", fontsize=8)
    lost = [r["label"] for r in rows if not usable(r)]
    axes[-1].axis("off")
    axes[-1].text(
        0,
        0.5,
        "green: best of the column\n"
        + ("no run lost contact" if not lost else "lost contact or failed:\n" + "\n".join(lost)),
        fontsize=8,
        va="center",
    )
    fig.suptitle(f"{scenario}: the metrics side by side (shorter is better)")
    fig.subplots_adjust(left=0.17, right=0.98, top=0.88, bottom=0.03, wspace=0.1, hspace=0.3)
    return _png(fig)


# -- the files ---------------------------------------------------------------------------------


def by_scenario(suite: Suite, rows: list[dict]) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {s.name: [] for s in suite.scenarios}
    for r in rows:
        out[r["scenario"]].append(r)
    return out


def write_parquet(rows: list[dict], path: Path) -> None:
    import pandas as pd

    flat = [{k: v for k, v in r.items() if k != "series"} for r in rows]
    frame = pd.DataFrame(flat)
    buf = io.BytesIO()
    frame.to_parquet(buf, index=False)
    atomic_write_bytes(path, buf.getvalue())


def md(text: str) -> str:
    """Text from the suite file as Markdown shows it: no HTML, no table-splitting bars."""
    return html.escape(str(text), quote=False).replace("|", "\\|")


def markdown(suite: Suite, rows: list[dict]) -> str:
    groups = by_scenario(suite, rows)
    lines = [f"# Comparison: {md(suite.name)}", "", md(suite.spec.description), ""]
    lines += [
        f"Every cell runs in sampled data at {suite.spec.rate_hz:g} Hz. Bold: the best of the column "
        'among the runs that kept contact. "after settling": from the signal\'s settling time, or the last '
        "2 s when it never settles.",
        "",
    ]
    names = [s.name for s in suite.scenarios]
    for key, head, unit, _s, missing in METRICS:
        lines += [f"## {head} ({unit})", "", "| controller | " + " | ".join(names) + " |"]
        lines.append("|---|" + "---|" * len(names))
        for c in suite.controllers:
            cells = []
            for s in names:
                rs = groups[s]
                i = next(j for j, r in enumerate(rs) if r["controller"] == c)
                text = cell_text(rs[i], key, missing)
                cells.append(f"**{text}**" if i in best_rows(rs, key) else text)
            lines.append(f"| {md(suite.label_of(c))} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += ["## By scenario", ""]
    for s in suite.scenarios:
        lines += [f"### {s.name}", "", md(s.description), "", md(paragraph(s.name, groups[s.name])), ""]
    return "\n".join(lines) + "\n"


_CSS = """
body{font-family:system-ui,sans-serif;margin:1.5em auto;max-width:1200px;color:#222;padding:0 1em}
table{border-collapse:collapse;margin:.5em 0 1.5em;font-size:14px}
th,td{border:1px solid #ccc;padding:.25em .6em;text-align:right}
th{background:#f2f2f2;cursor:pointer;user-select:none}
th.sorted-asc::after{content:" \\25B2"} th.sorted-desc::after{content:" \\25BC"}
td:first-child,th:first-child{text-align:left}
td.best{background:#d7f2d7;font-weight:bold}
td.lost{color:#b00}
img{max-width:100%;display:block;margin:.5em 0}
section{border-top:1px solid #ddd;margin-top:1.5em}
.note{color:#555;font-size:13px}
"""

_JS = """
function sortTable(th){
  const table=th.closest('table'), col=[...th.parentNode.children].indexOf(th);
  const asc=!th.classList.contains('sorted-asc');
  table.querySelectorAll('th').forEach(h=>h.classList.remove('sorted-asc','sorted-desc'));
  th.classList.add(asc?'sorted-asc':'sorted-desc');
  const body=table.tBodies[0], rows=[...body.rows];
  rows.sort((a,b)=>{
    const x=a.cells[col].dataset.v, y=b.cells[col].dataset.v;
    const d=(col===0)?x.localeCompare(y):(parseFloat(x)-parseFloat(y));
    return asc?d:-d;});
  rows.forEach(r=>body.appendChild(r));
}
function showMetric(key){
  document.querySelectorAll('table.summary').forEach(t=>{t.hidden=(t.dataset.metric!==key);});
}
document.addEventListener('DOMContentLoaded',()=>{
  document.querySelectorAll('th').forEach(th=>th.addEventListener('click',()=>sortTable(th)));
  const sel=document.getElementById('metric');
  sel.addEventListener('change',()=>showMetric(sel.value));
  showMetric(sel.value);
});
"""


def _table(key_rows, cols, css_class, attrs="") -> str:
    """A sortable table: ``key_rows`` [(first cell, [(row, best) per column])]."""
    esc = html.escape
    head = "".join(f"<th>{esc(c)}</th>" for c in cols)
    body = []
    for name, cells in key_rows:
        tds = [f'<td data-v="{esc(name)}">{esc(name)}</td>']
        for row, best, k, miss in cells:
            cls = " ".join(
                x for x in ("best" if best else "", "lost" if row.get("contact_lost") else "") if x
            )
            title = esc(row["reason"] or row["outcome"])
            text = esc(cell_text(row, k, miss))
            tds.append(f'<td data-v="{sort_key(row, k):.12g}" class="{cls}" title="{title}">{text}</td>')
        body.append("<tr>" + "".join(tds) + "</tr>")
    rows = "".join(body)
    return f'<table class="{css_class}"{attrs}><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>'


def report_html(suite: Suite, rows: list[dict], figures: dict[str, dict[str, bytes]]) -> str:
    esc = html.escape
    groups = by_scenario(suite, rows)
    names = [s.name for s in suite.scenarios]
    options = "".join(f'<option value="{k}">{esc(h)} ({esc(u)})</option>' for k, h, u, _s, _m in METRICS)
    tables = []
    for key, _head, _unit, _s, missing in METRICS:
        key_rows = []
        for c in suite.controllers:
            cells = []
            for s in names:
                rs = groups[s]
                i = next(j for j, r in enumerate(rs) if r["controller"] == c)
                cells.append((rs[i], i in best_rows(rs, key), key, missing))
            key_rows.append((suite.label_of(c), cells))
        tables.append(
            _table(key_rows, ["controller", *names], "summary", f' data-metric="{key}" id="summary-{key}"')
        )
    sections = []
    for s in suite.scenarios:
        rs = groups[s.name]
        key_rows = [
            (r["label"], [(r, i in best_rows(rs, k), k, m) for k, _h, _u, _s, m in METRICS])
            for i, r in enumerate(rs)
        ]
        cols = ["controller", *[f"{h} ({u})" for _k, h, u, _s, _m in METRICS]]
        imgs = "".join(
            f'<img alt="{esc(s.name)} {kind}" src="data:image/png;base64,{base64.b64encode(png).decode()}">'
            for kind, png in figures[s.name].items()
        )
        plant = "analytic"
        if s.plant == "mujoco":
            plant = "MuJoCo" + (f", friction {s.friction:g}" if s.friction else "")
        sections.append(
            f'<section id="scenario-{esc(s.name)}"><h2>{esc(s.name)}</h2>'
            f'<p class="note">{esc(s.description)} (plant: {plant})</p>'
            f'<p class="paragraph">{esc(paragraph(s.name, rs))}</p>'
            + _table(key_rows, cols, "detail")
            + imgs
            + "</section>"
        )
    data = json.dumps(
        {
            "suite": suite.name,
            "controllers": suite.controllers,
            "labels": [suite.label_of(c) for c in suite.controllers],
            "scenarios": names,
        }
    ).replace("<", "\\u003c")  # no "</script>" inside the block; JSON reads \u003c as "<"
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>Comparison: {esc(suite.name)}</title>
<style>{_CSS}</style><script>{_JS}</script></head>
<body>
<h1>Comparison: {esc(suite.name)}</h1>
<p>{esc(suite.spec.description)}</p>
<p class="note">Every cell runs in sampled data at {suite.spec.rate_hz:g} Hz. Green: the best of the column
among the runs that kept contact; red: contact lost (hover a cell for the run's outcome).
"After settling": from the signal's settling time, or the last 2 s when it never settles.
Click a header to sort.</p>
<label for="metric">metric: </label><select id="metric">{options}</select>
{"".join(tables)}
{"".join(sections)}
<script type="application/json" id="suite-data">{data}</script>
</body></html>
"""


def write_report(suite: Suite, rows: list[dict], out: Path) -> dict[str, Path]:
    """results.parquet, report.md and report.html in ``out``."""
    out = Path(out)
    groups = by_scenario(suite, rows)
    figures = {s: {"overlay": overlay_figure(s, rs), "bars": bars_figure(s, rs)} for s, rs in groups.items()}
    paths = {"parquet": out / "results.parquet", "md": out / "report.md", "html": out / "report.html"}
    write_parquet(rows, paths["parquet"])
    write_text(paths["md"], markdown(suite, rows))
    write_text(paths["html"], report_html(suite, rows, figures))
    return paths
