"""Command-line interface. It parses, loads, calls and writes; the physics lives elsewhere."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from . import cost
from .errors import ScenarioError, SimulationError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Adaptive force/position control in compliant contact with unknown "
    "surfaces (Karayiannidis & Doulgeri).",
)
console = Console()
err_console = Console(stderr=True)


class Mode(StrEnum):
    continuous = "continuous"
    sampled = "sampled"


class SeriesFormat(StrEnum):
    csv = "csv"
    parquet = "parquet"


class PlantKind(StrEnum):
    analytic = "analytic"
    mujoco = "mujoco"


class RendererKind(StrEnum):
    auto = "auto"
    matplotlib = "matplotlib"
    mujoco = "mujoco"


def _plant_overrides(plant: PlantKind, mode, friction: float, overrides: dict) -> None:
    """The MuJoCo plant runs in sampled data only; friction needs it."""
    if plant is PlantKind.mujoco:
        if mode is Mode.continuous:
            _fail("the MuJoCo plant runs in sampled-data mode only; drop --mode continuous")
        overrides["simulation.mode"] = "sampled"
    elif friction != 0.0:
        _fail("--friction is a property of the MuJoCo plant; add --plant mujoco")


def _run_overrides(mode, rate, duration) -> dict:
    """The scenario fields that --mode, --rate and --duration set."""
    overrides = {}
    if mode is not None:
        overrides["simulation.mode"] = mode.value
    if rate is not None:
        overrides["simulation.rate_hz"] = rate
        overrides.setdefault("simulation.mode", "sampled")
    if duration is not None:
        overrides["simulation.duration"] = duration
    return overrides


def _fail(msg: str, code: int = 2):
    err_console.print(f"[bold red]error:[/] {escape(msg)}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def _write_failed(exc: OSError, where) -> None:
    """One line for a write that the system refused (a full disk, a folder gone read-only)."""
    what = exc.filename or where
    _fail(
        f"cannot write {what}: {exc.strerror or exc}; free some space or give another --out "
        "(files already written are complete; none is left half-written)",
        1,
    )


def _fmt(v):
    if v is None:
        return "never"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _outcome_cell(outcome) -> str:
    """An outcome for a rich table: green when converged, red otherwise."""
    colour = "green" if outcome == "converged" else "red"
    return f"[{colour}]{escape(str(outcome))}[/]"


def _print_metrics(metrics: dict):
    rows = metrics.get("paper_comparison")
    if rows:
        table = Table(title="Paper claims (Section IV) vs this run")
        for col in ("claim", "paper", "measured", "holds"):
            table.add_column(col)
        for r in rows:
            unit = f" {r['unit']}" if r["unit"] else ""
            table.add_row(
                r["claim"],
                _fmt(r["paper"]) + unit,
                _fmt(r["measured"]) + unit,
                "[green]yes[/]" if r["holds"] else "[red]NO[/]",
            )
        console.print(table)
    table = Table(title="Headline metrics")
    table.add_column("metric")
    table.add_column("value", justify="right")
    table.add_row("outcome", _outcome_cell(metrics["outcome"]))
    for key in (
        "force_settling_time_s",
        "tangential_settling_time_s",
        "final_normal_angle_error_deg",
        "max_force_overshoot_N",
        "contact_lost",
        "V_non_increasing",
        "max_abs_torque_Nm",
        "non_finite_torques",
        "fault_samples",
        "rms_force_error_last_2s_N",
        "lyapunov_identity_max_error",
        "stiffness_margin",
    ):
        if key in metrics:
            value = metrics[key]
            # a settling time that never came is "never"; a baseline has no V at all
            table.add_row(
                key, "no V (baseline)" if key == "V_non_increasing" and value is None else _fmt(value)
            )
    counts = metrics.get("status_counts", {})
    if set(counts) - {"adapting"}:
        table.add_row("status_counts", ", ".join(f"{k}: {v}" for k, v in counts.items()))
    console.print(table)
    damped = counts.get("damped_singular", 0)
    if damped:
        err_console.print(
            f"[bold yellow]warning:[/] the arm came near a singularity: damped least squares acted "
            f"at {damped} samples (status damped_singular in the time series), where the "
            "reference is followed only approximately and dV/dt = -W does not hold; move the "
            "task away from stretched or folded poses",
            highlight=False,
            soft_wrap=True,
        )
    if metrics.get("stiffness_near_limit") or metrics.get("true_stiffness_near_limit"):
        which = "the estimated" if metrics.get("stiffness_near_limit") else "the surface's true"
        k = metrics[
            "max_estimated_stiffness" if metrics.get("stiffness_near_limit") else "true_stiffness_max"
        ]
        err_console.print(
            f"[bold yellow]warning:[/] {which} contact stiffness {k:.3g} N/m is near the sampled "
            f"loop's stability limit {metrics['stiffness_limit']:.3g} N/m at {metrics['rate_hz']:g} Hz; "
            "raise the rate or lower the force gains",
            highlight=False,
            soft_wrap=True,
        )


@app.command()
def run(
    scenario: Annotated[str, typer.Argument(help="shipped scenario name or path to a .toml")],
    out: Annotated[Path, typer.Option("--out", help="output directory")] = Path("results/run"),
    mode: Annotated[Mode | None, typer.Option(help="override the scenario's mode")] = None,
    rate: Annotated[float | None, typer.Option(help="controller rate (Hz), sampled mode")] = None,
    duration: Annotated[float | None, typer.Option(help="override duration (s)")] = None,
    figures: Annotated[bool, typer.Option(help="write the PNG figures")] = True,
    plant: Annotated[
        PlantKind,
        typer.Option(
            help="the analytic model, or MuJoCo as the real robot (sampled data; also runs the "
            "analytic plant and writes analytic_vs_mujoco.png/.json)"
        ),
    ] = PlantKind.analytic,
    friction: Annotated[
        float, typer.Option(help="fingertip-surface friction coefficient (MuJoCo plant)")
    ] = 0.0,
    series_format: Annotated[
        SeriesFormat,
        typer.Option("--format", help="the time series as timeseries.csv or timeseries.parquet (typed)"),
    ] = SeriesFormat.csv,
):
    """Simulate a scenario and write timeseries.csv (or .parquet), metrics.json and figures to OUT."""
    from .outdir import DirLock, OutputError, prepare
    from .scenarios import build, load_scenario

    overrides = _run_overrides(mode, rate, duration)
    _plant_overrides(plant, mode, friction, overrides)
    try:
        sc = load_scenario(scenario, overrides)
        setup = build(sc)
        run_cost = cost.check(cost.estimate(setup))
        out = prepare(out)  # before any work: a file, or a folder that cannot be written, stops here
    except (ScenarioError, OutputError) as exc:
        _fail(str(exc))
    busy = OutputError(f"another run is writing {out}; wait for it or use another --out")
    try:
        with DirLock(out, busy):
            _run_into(setup, sc, out, plant, friction, figures, series_format, run_cost)
    except OutputError as exc:  # the folder is another run's right now
        _fail(str(exc), 1)
    except OSError as exc:
        _write_failed(exc, out)


def _progress_bar():
    """A rich progress bar over simulated time (s), with the time left."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    return Progress(
        TextColumn("simulating"),
        BarColumn(),
        TextColumn("{task.completed:.3g}/{task.total:g} s"),
        TimeElapsedColumn(),
        TextColumn("left"),
        TimeRemainingColumn(),
        console=console,
        transient=True,
    )


def _run_into(setup, sc, out, plant, friction, figures, series_format, run_cost):
    """The simulation of ``run`` and its files, written into the prepared, locked ``out``."""
    from contextlib import nullcontext

    from .report import provenance, write_run
    from .scenarios.loader import scenario_toml

    label = f"{plant.value} plant, {setup.mode.name}" + (
        f" at {setup.mode.rate_hz:g} Hz" if setup.mode.name == "sampled" else ""
    )
    console.print(f"running [bold]{escape(sc.name)}[/] ({label}, {setup.duration:g} s) ...")
    console.print(f"cost: {run_cost.describe()}", highlight=False)
    long_run = run_cost.plant_steps > cost.PROGRESS_FROM
    bar = _progress_bar() if long_run else nullcontext()
    comparison = computed = None
    if plant is PlantKind.mujoco:
        from .plants.mujoco_plant import run_both

        try:
            analytic, result, comparison = run_both(setup, setup.mode, friction=friction)
        except (SimulationError, ScenarioError) as exc:
            _fail(str(exc), 1)
    else:
        from .runner import run as run_setup

        with bar:
            tick = None
            if long_run:
                task = bar.add_task("run", total=setup.duration)
                tick = lambda t: bar.update(task, completed=t)  # noqa: E731
            record = run_setup(setup, progress=tick)
        if record.result is None:  # the run raised: its record says why
            _fail(record.reason, 1)
        result, computed = record.result, record.metrics
    metrics = write_run(
        result,
        out,
        figures=figures,
        scenario_text=scenario_toml(sc),
        metrics=computed,
        provenance=provenance(sc),
        series_format=series_format.value,
    )
    if comparison is not None:
        import json

        from .animation import overlay_figure
        from .outdir import write_text

        overlay_figure(analytic, result, out / "analytic_vs_mujoco.png")
        write_text(out / "analytic_vs_mujoco.json", json.dumps(comparison, indent=2))
        console.print(
            f"MuJoCo vs analytic: max |df| = {comparison['max_abs_force_diff_N']:.3g} N, "
            f"max |de_tan| = {1e3 * comparison['max_abs_e_tan_diff_m']:.3g} mm, "
            f"normal angle {comparison['max_normal_angle_diff_deg']:.3g} deg; "
            f"cost {comparison['cost_ratio']:.2f}x the analytic plant (CPU)"
        )
    _print_metrics(metrics)
    console.print(
        f"wrote {out}/ (timeseries.{series_format.value}, metrics.json{', figures' if figures else ''})"
    )
    if not result.completed:
        _fail(f"run stopped early ({metrics['outcome']}): {metrics['reason']}", 1)
    if metrics["outcome"] != "converged":
        err_console.print(
            f"[bold yellow]outcome:[/] {escape(str(metrics['outcome']))}: {escape(metrics['reason'])}",
            highlight=False,
            soft_wrap=True,
        )


@app.command()
def show(
    scenario: Annotated[str, typer.Argument(help="shipped scenario name or path to a .toml")],
    mode: Annotated[Mode | None, typer.Option(help="override the scenario's mode")] = None,
    rate: Annotated[float | None, typer.Option(help="controller rate (Hz), sampled mode")] = None,
    duration: Annotated[float | None, typer.Option(help="override duration (s)")] = None,
):
    """Print the fully resolved scenario as TOML (extends followed, options and defaults applied):
    a file that reproduces the run on its own."""
    from .scenarios import load_scenario
    from .scenarios.loader import scenario_toml

    try:
        sc = load_scenario(scenario, _run_overrides(mode, rate, duration))
    except ScenarioError as exc:
        _fail(str(exc))
    typer.echo(scenario_toml(sc), nl=False)


@app.command()
def margins(
    scenario: Annotated[str, typer.Argument(help="shipped scenario name or path to a .toml")],
    rate: Annotated[float | None, typer.Option(help="controller rate (Hz); default the scenario's")] = None,
    delay: Annotated[
        int | None, typer.Option(help="force-sensor delay (samples); default the scenario's")
    ] = None,
    json_out: Annotated[Path | None, typer.Option("--json", help="write the analysis as JSON here")] = None,
    figure: Annotated[
        Path | None, typer.Option(help="write the stability region over rate x k_s and delay (PNG)")
    ] = None,
):
    """The sampled loop's stability from its linearised one-period map: spectral radius, contact
    mode, force-loop margins, the stiffness limit at this rate and delay, and (--figure) the
    stability region."""
    import json

    import numpy as np
    from rich.progress import Progress

    from . import margins as mg
    from .outdir import write_text
    from .scenarios import build, load_scenario

    try:
        sc = load_scenario(scenario, _run_overrides(Mode.sampled, rate, None))
        setup = build(sc)
        rate_hz = float(sc.simulation.rate_hz)
        analysis = mg.analyse(setup, rate_hz, delay)
        with console.status("bisecting the stiffness limit ..."):
            limit = mg.stiffness_limit(sc, rate_hz, delay)
    except (ScenarioError, SimulationError) as exc:
        _fail(str(exc))
    w = analysis.worst
    table = Table(title=f"{sc.name}: sampled loop at {rate_hz:g} Hz, delay {analysis.delay} samples")
    table.add_column("figure")
    table.add_column("value", justify="right")
    table.add_row("spectral radius rho (worst frozen time)", f"{analysis.rho:.6f} at t = {w.t:g} s")
    table.add_row("rho < 1 at every frozen time", "yes" if analysis.stable else "no")
    table.add_row("contact mode |z| < 1 at every frozen time", "yes" if analysis.contact_abs_z < 1 else "no")
    table.add_row("neutral modes (z = 1, unexcited estimates)", str(w.neutral))
    table.add_row(
        "contact mode",
        f"|z| = {abs(w.contact_z):.5f}, {w.contact_hz:.1f} Hz, damping {w.contact_damping:.3f}",
    )
    gm, pm = analysis.gain_margin, analysis.phase_margin_deg
    # indicative: the loop broken at the force reading has open-loop poles on |z| = 1
    table.add_row("force-loop gain margin (indicative)", "none" if gm is None else f"{gm:.3g}x")
    table.add_row("force-loop phase margin (indicative)", "none" if pm is None else f"{pm:.1f} deg")
    table.add_row("continuous-time loop: max Re(eig)", f"{float(np.max(analysis.continuous.real)):.3g} 1/s")
    table.add_row("stiffness k_s of the scenario", f"{sc.contact.stiffness:.4g} N/m")
    table.add_row(
        "stiffness limit (contact mode crosses |z| = 1)",
        "none found in 10..1e9 N/m" if limit is None else f"{limit:.4g} N/m",
    )
    console.print(table)
    out = {
        "scenario": sc.name,
        **analysis.as_dict(),
        "stiffness": sc.contact.stiffness,
        "stiffness_limit": limit,
    }
    if figure is not None:
        n_k, n_rates, delays = 11, 7, tuple(range(5))
        with Progress(console=err_console, transient=True) as bar:
            task = bar.add_task("stability region", total=n_k * n_rates + len(delays))
            reg = mg.region(sc, rate_hz, limit, n_k, n_rates, delays, delay, lambda: bar.advance(task))
        mg.region_figure(figure, sc, rate_hz, reg, limit)
        reg.pop("grid")
        out["region"] = reg
        console.print(f"wrote {figure}")
    if json_out is not None:
        try:
            write_text(json_out, json.dumps(out, indent=2, default=float))
        except OSError as exc:
            _write_failed(exc, json_out)
        console.print(f"wrote {json_out}")


@app.command()
def tune(
    scenario: Annotated[str, typer.Argument(help="shipped scenario name or path to a .toml")],
    over: Annotated[
        list[str] | None,
        typer.Option(help="a field's range, field=lo..hi[:log]; repeat for several (none: the scenario)"),
    ] = None,
    out: Annotated[Path, typer.Option("--out", help="output directory (resumed when it exists)")] = Path(
        "results/tune"
    ),
    rate: Annotated[float | None, typer.Option(help="controller rate (Hz); default the scenario's")] = None,
    budget: Annotated[int, typer.Option(help="candidate gain sets to evaluate")] = 60,
    draws: Annotated[int, typer.Option(help="draws of the --over distribution per candidate")] = 8,
    seed: Annotated[int, typer.Option(help="seed of the draws and of CMA-ES")] = 0,
    score: Annotated[
        str, typer.Option(help="worst (the worst draw) or tail (mean of the worst quarter)")
    ] = "worst",
    rho_max: Annotated[
        float, typer.Option(help="largest |z| per period of the contact mode allowed at any draw")
    ] = 0.98,
):
    """Tune the gains by CMA-ES, robust over a distribution of scenario fields: writes tuned.toml
    (extends the scenario), history.csv, summary.json, before_after.png and margins.png."""
    from rich.progress import Progress

    from . import margins as mg
    from . import tune as tn
    from .scenarios import load_scenario

    try:
        overs = [tn.parse_over(o) for o in over or []]
        sc = load_scenario(scenario, _run_overrides(Mode.sampled, rate, None))
        source = str(Path(scenario).resolve()) if Path(scenario).suffix == ".toml" else scenario
        tuning = tn.Tuning(sc, overs, rate, draws, seed, score, rho_max, source)
        with Progress(console=err_console, transient=True) as bar:
            task = bar.add_task("tuning", total=budget)
            summary = tn.tune(
                tuning, out, budget, progress=lambda done, total: bar.update(task, completed=done)
            )
        tuned = load_scenario(out / "tuned.toml")
        rate_hz = tuning.rate_hz
        limit = mg.stiffness_limit(tuned, rate_hz)
        reg = mg.region(tuned, rate_hz, None, n_k=7, n_rates=5)  # around the scenario's k_s
        mg.region_figure(out / "margins.png", tuned, rate_hz, reg, limit)
    except ScenarioError as exc:
        _fail(str(exc))
    except OSError as exc:
        _write_failed(exc, out)
    table = Table(
        title=f"{sc.name}: tuned over {', '.join(over or ['nothing'])} ({summary['evaluations']} candidates)"
    )
    table.add_column("gain")
    table.add_column("before", justify="right")
    table.add_column("after", justify="right")
    for k, v in summary["gains_before"].items():
        fmt = (lambda a: ", ".join(f"{b:.4g}" for b in a)) if isinstance(v, list) else (lambda a: f"{a:.4g}")
        table.add_row(k, fmt(v), fmt(summary["gains_after"][k]))
    table.add_row(f"score ({score})", f"{summary['score_before']:.4g}", f"{summary['score_after']:.4g}")
    console.print(table)
    console.print(f"wrote {out}/ (tuned.toml, history.csv, summary.json, before_after.png, margins.png)")


@app.command()
def scenarios():
    """List the shipped scenarios."""
    from .scenarios import shipped_scenarios

    table = Table(title="Shipped scenarios")
    table.add_column("name")
    table.add_column("description")
    for name, desc in shipped_scenarios().items():
        table.add_row(name, desc)
    console.print(table)


@app.command()
def sweep(
    campaign: Annotated[str, typer.Argument(help="shipped campaign name or path to a campaign .toml")],
    out: Annotated[Path, typer.Option("--out", help="output directory; a rerun resumes it")],
    workers: Annotated[int | None, typer.Option(help="local processes (default: all cores)")] = None,
    scheduler: Annotated[str | None, typer.Option(help="dask.distributed scheduler tcp://HOST:PORT")] = None,
    engine: Annotated[
        str,
        typer.Option(
            help="'auto' (the fastest engine that runs each set-up, recorded per run in the table's "
            "engine column), 'reference', 'compiled', 'lanes' (compiled, vectorised across runs, "
            "metrics only), 'mujoco' (every run on the MuJoCo plant; see --friction) or "
            "package.module:function"
        ),
    ] = "auto",
    friction: Annotated[
        float | None,
        typer.Option(help="Coulomb friction of the MuJoCo contact (--engine mujoco only; default 0)"),
    ] = None,
    chunk_size: Annotated[int | None, typer.Option(help="runs per batch (one Parquet part each)")] = None,
    progress: Annotated[bool, typer.Option(help="show a progress bar with an ETA")] = True,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="count the runs, run nothing")] = False,
):
    """Run a campaign: OUT/results.parquet (one row per run), summary.json and plots."""
    from .campaign import CampaignError, expand, load_campaign, run_campaign

    try:
        camp = load_campaign(campaign)
        n_runs = len(expand(camp))
    except ScenarioError as exc:
        _fail(str(exc))
    if friction is not None:
        if engine != "mujoco":
            _fail(f"--friction sets the MuJoCo contact's friction: it needs --engine mujoco, not {engine}")
        from .batch import MujocoEngine

        try:
            engine = MujocoEngine(friction=friction)
        except ScenarioError as exc:
            _fail(str(exc))
    params = ", ".join(camp.param_names) or "none"
    console.print(f"campaign [bold]{camp.name}[/]: {n_runs} runs of {camp.base_label} over {params}")
    if dry_run:
        return
    try:
        summary = run_campaign(
            camp,
            out,
            workers=workers,
            scheduler=scheduler,
            engine=engine,
            chunk_size=chunk_size,
            progress=progress,
        )
    except (ScenarioError, CampaignError) as exc:
        _fail(str(exc), 1)
    except OSError as exc:
        _write_failed(exc, out)
    table = Table(title=f"{camp.name}: {summary['runs']} runs")
    table.add_column("outcome")
    table.add_column("runs", justify="right")
    for outcome, count in summary["counts"].items():
        table.add_row(_outcome_cell(outcome), str(count))
    console.print(table)
    console.print(
        f"success rate {summary['success_rate']:.1%}; wrote {out}/ (results.parquet, summary.json, "
        f"{', '.join(summary['plots'])})"
    )


@app.command()
def compare(
    suite: Annotated[str, typer.Argument(help="shipped suite name (standard) or path to a suite .toml")],
    out: Annotated[Path, typer.Option("--out", help="output directory; a rerun resumes it")],
    workers: Annotated[int | None, typer.Option(help="local processes (default: all cores)")] = None,
    scheduler: Annotated[str | None, typer.Option(help="dask.distributed scheduler tcp://HOST:PORT")] = None,
    progress: Annotated[bool, typer.Option(help="show a progress bar with an ETA")] = True,
):
    """Run every controller of a suite on every scenario: OUT/report.html (self-contained),
    report.md and results.parquet (one row per scenario and controller)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from . import compare as cmp
    from .outdir import OutputError, prepare

    try:
        cmp.run.check_workers(workers)
        s = cmp.load_suite(suite)
        prepare(out)  # a file, or a folder that cannot be written, stops here
    except (ScenarioError, OutputError) as exc:
        _fail(str(exc))
    total = cmp.unique_cells(s)
    console.print(
        f"suite [bold]{escape(s.name)}[/]: {len(s.controllers)} controllers x {len(s.scenarios)} scenarios "
        f"= {len(s.cells)} cells ({total} runs) at {s.spec.rate_hz:g} Hz"
    )
    columns = (TextColumn("[bold]compare"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    try:
        with Progress(*columns, console=err_console, transient=True, disable=not progress) as bar:
            task = bar.add_task("compare", total=total)
            rows, paths = cmp.compare(
                s,
                out,
                workers=workers,
                scheduler=scheduler,
                progress=lambda d, _t: bar.update(task, completed=d),
            )
    except (ScenarioError, cmp.SuiteError) as exc:
        _fail(str(exc), 1)
    except OSError as exc:
        _write_failed(exc, out)
    title = f"{escape(s.name)}: force RMS error after settling (N) / along-surface RMS error (mm)"
    table = Table(title=title)
    table.add_column("scenario")
    for c in s.controllers:
        table.add_column(escape(c), justify="right")
    for sc in s.scenarios:
        cells = []
        for c in s.controllers:
            r = next(r for r in rows if r["scenario"] == sc.name and r["controller"] == c)
            if r["outcome"] in ("failed", "invalid", "diverged") or r.get("contact_lost"):
                cells.append(_outcome_cell(r["outcome"]))
            else:
                cells.append(f"{r['force_rms_N']:.2g} / {r['along_rms_mm']:.2g}")
        table.add_row(escape(sc.name), *cells)
    console.print(table)
    console.print(f"wrote {escape(str(paths['html']))}, {paths['md'].name}, {paths['parquet'].name}")


@app.command()
def animate(
    scenario: Annotated[
        str,
        typer.Argument(help="shipped scenario name, path to a .toml, or a run folder (animates that run)"),
    ],
    out: Annotated[Path, typer.Option("--out", help="output file, .gif or .mp4")] = Path(
        "results/animation.gif"
    ),
    plant: Annotated[PlantKind, typer.Option(help="which plant to simulate")] = PlantKind.analytic,
    friction: Annotated[float, typer.Option(help="friction coefficient (MuJoCo plant)")] = 0.0,
    renderer: Annotated[
        RendererKind,
        typer.Option(help="auto: MuJoCo offscreen if an OpenGL context can be had, else matplotlib"),
    ] = RendererKind.auto,
    fps: Annotated[float, typer.Option(help="video frames per second")] = 20.0,
    speed: Annotated[float, typer.Option(help="simulated seconds per video second")] = 1.0,
    duration: Annotated[float | None, typer.Option(help="override duration (s)")] = None,
    mode: Annotated[Mode | None, typer.Option(help="override the scenario's mode")] = None,
    rate: Annotated[float | None, typer.Option(help="controller rate (Hz), sampled mode")] = None,
):
    """Simulate a scenario, or read a run folder written by `run`, and write an animation of the
    motion to OUT (.gif, or .mp4)."""
    from .animation import RendererUnavailable, VideoWriterUnavailable
    from .animation import animate as write_animation
    from .result import read_run
    from .scenarios import build, load_scenario

    if out.suffix.lower() not in (".gif", ".mp4"):
        _fail(f"--out must end in .gif or .mp4, got {out.name!r}")
    folder = Path(scenario)
    ran = folder.is_dir() and (folder / "scenario.toml").is_file()
    if ran and (mode, rate, duration, friction) != (None, None, None, 0.0):
        _fail("a run folder is animated as it ran: drop --mode, --rate, --duration and --friction")
    overrides = {} if ran else _run_overrides(mode, rate, duration)
    if not ran:
        _plant_overrides(plant, mode, friction, overrides)
    from .outdir import OutputError, prepare

    try:
        setup = build(load_scenario(folder / "scenario.toml" if ran else scenario, overrides))
        if not ran:
            cost.check(cost.estimate(setup))
        prepare(out.parent, "--out's folder")
    except (ScenarioError, OutputError) as exc:
        _fail(str(exc))
    if ran:
        console.print(f"reading the run in [bold]{escape(str(folder))}[/] ...")
    else:
        console.print(f"running [bold]{escape(setup.scenario.name)}[/] ({plant.value} plant) ...")
    try:
        if ran:
            try:
                result = read_run(folder)
            except (OSError, KeyError, ValueError) as exc:  # a run folder that is incomplete
                _fail(f"cannot read the run in {folder}: {exc}", 1)
        elif plant is PlantKind.mujoco:
            from .plants.mujoco_plant import simulate_on_mujoco

            result = simulate_on_mujoco(setup, friction=friction)
        else:
            result = setup.simulate()
        write_animation(
            result,
            setup.robot,
            out,
            fps=fps,
            speed=speed,
            renderer=renderer.value,
            radius=setup.contact.radius,
        )
    except (SimulationError, RendererUnavailable, VideoWriterUnavailable, ValueError) as exc:
        _fail(str(exc), 1)
    except OSError as exc:
        _write_failed(exc, out)
    console.print(f"wrote {out}")


@app.command()
def bench(
    json_path: Annotated[Path | None, typer.Option("--json", help="write the figures as JSON here")] = None,
    batch_runs: Annotated[int, typer.Option(help="10-s paper runs in the batch benchmark")] = 256,
    cold: Annotated[
        bool,
        typer.Option(
            help="also time a first run with an empty numba cache (compiles everything, about a minute)"
        ),
    ] = True,
):
    """Benchmark the compiled fast path against the reference path (side by side, one process)."""
    from .bench import TARGETS, run_benchmarks, write_benchmarks

    console.print("benchmarking the fast path against the reference path ...")
    results = run_benchmarks(batch_runs=batch_runs, cold=cold)
    table = Table(title="Fast path (side by side with the reference path)")
    for col in ("figure", "measured", "target", "met"):
        table.add_column(col)
    for key, (op, target) in TARGETS.items():
        met = {True: "[green]yes[/]", False: "[red]no[/]", None: "not measured"}[results["targets_met"][key]]
        table.add_row(key, _fmt(results[key]), f"{op} {target:g}", met)
    console.print(table)
    r = results
    console.print(
        f"reference {r['reference_run_s']:.3g} s vs fast {r['fast_run_s'] * 1e3:.3g} ms per paper "
        f"run; {r['batch_threads']} threads, {r['cpu_count']} cores, numba {r['numba_version']}, "
        f"load average {r['load_average_before'][0]:.2f}; cold first result "
        f"{_fmt(r['cold_first_result_s'])} s"
    )
    console.print(
        f"batch: vectorised loop {r['batch_periods_per_s']:.3g} periods/s, per-run loop "
        f"{r['batch_periods_per_s_per_run_loop']:.3g} "
        f"({r['lanes_vs_per_run_batch_speedup']:.1f}x)"
    )
    if json_path is not None:
        try:
            write_benchmarks(results, json_path)
        except OSError as exc:
            _write_failed(exc, json_path)
        console.print(f"wrote {json_path}")


def main():
    app()


if __name__ == "__main__":
    main()
