"""Command-line interface. It parses, loads, calls and writes; the physics lives elsewhere."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from .errors import ScenarioError, SimulationError

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Adaptive force/position control in compliant contact with unknown "
                       "surfaces (Karayiannidis & Doulgeri).")  # fmt: skip
console = Console()
err_console = Console(stderr=True)


class Mode(StrEnum):
    continuous = "continuous"
    sampled = "sampled"


def _fail(msg: str, code: int = 2):
    err_console.print(f"[bold red]error:[/] {msg}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def _fmt(v):
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _print_metrics(metrics: dict):
    rows = metrics.get("paper_comparison")
    if rows:
        table = Table(title="Paper claims (Section IV) vs this run")
        for col in ("claim", "paper", "measured", "holds"):
            table.add_column(col)
        for r in rows:
            unit = f" {r['unit']}" if r["unit"] else ""
            table.add_row(r["claim"], _fmt(r["paper"]) + unit, _fmt(r["measured"]) + unit,
                          "[green]yes[/]" if r["holds"] else "[red]NO[/]")  # fmt: skip
        console.print(table)
    table = Table(title="Headline metrics")
    table.add_column("metric")
    table.add_column("value", justify="right")
    for key in ("outcome", "force_settling_time_s", "tangential_settling_time_s",
                "final_normal_angle_error_deg", "max_force_overshoot_N", "contact_lost",
                "V_non_increasing", "max_abs_torque_Nm", "non_finite_torques",
                "lyapunov_identity_max_error"):  # fmt: skip
        if key in metrics:
            table.add_row(key, _fmt(metrics[key]))
    console.print(table)


@app.command()
def run(
    scenario: Annotated[str, typer.Argument(help="shipped scenario name or path to a .toml")],
    out: Annotated[Path, typer.Option("--out", help="output directory")] = Path("results/run"),
    mode: Annotated[Mode | None, typer.Option(help="override the scenario's mode")] = None,
    rate: Annotated[float | None, typer.Option(help="controller rate (Hz), sampled mode")] = None,
    duration: Annotated[float | None, typer.Option(help="override duration (s)")] = None,
    figures: Annotated[bool, typer.Option(help="write the PNG figures")] = True,
):
    """Simulate a scenario and write timeseries.csv, metrics.json and figures to OUT."""
    from .report import write_run
    from .scenarios import build, load_scenario
    from .scenarios.loader import scenario_text

    overrides = {}
    if mode is not None:
        overrides["simulation.mode"] = mode.value
    if rate is not None:
        overrides["simulation.rate_hz"] = rate
        overrides.setdefault("simulation.mode", "sampled")
    if duration is not None:
        overrides["simulation.duration"] = duration
    try:
        sc = load_scenario(scenario, overrides)
        setup = build(sc)
    except ScenarioError as exc:
        _fail(str(exc))
    label = f"{setup.mode.name}" + (f" at {setup.mode.rate_hz:g} Hz" if setup.mode.name ==
                                    "sampled" else "")  # fmt: skip
    console.print(f"running [bold]{sc.name}[/] ({label}, {setup.duration:g} s) ...")
    try:
        result = setup.run()
    except SimulationError as exc:
        _fail(str(exc), 1)
    metrics = write_run(result, out, figures=figures, scenario_text=scenario_text(scenario))
    _print_metrics(metrics)
    console.print(f"wrote {out}/ (timeseries.csv, metrics.json{', figures' if figures else ''})")
    if result.outcome != "ok":
        _fail(f"run stopped early ({result.outcome}): {result.reason}", 1)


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


def main():
    app()


if __name__ == "__main__":
    main()
