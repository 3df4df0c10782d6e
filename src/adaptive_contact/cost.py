"""What a run will cost before it starts, and the bounds past which it is refused.

A run's cost is its control periods, the plant steps they take (periods x ``plant_substeps``),
the samples it keeps and the memory they need. :func:`estimate` states it from the set-up
alone; :func:`check` refuses a run past the bounds below with one line that names the
scenario keys to change. The scenario schema bounds single keys with the same constants, so a
value no run could afford is refused when the file is read.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import ScenarioError

#: Bounds of single scenario keys ([simulation] and [sensors.force]).
MIN_RATE_HZ = 1.0
MAX_RATE_HZ = 1e6
MAX_DURATION_S = 1e5
MIN_OUTPUT_DT_S = 1e-6
MAX_SUBSTEPS = 10_000
MAX_DELAY_SAMPLES = 100_000

#: Bounds of a whole run: plant integration steps, and memory of the samples kept.
MAX_PLANT_STEPS = 10**9
MAX_MEMORY_BYTES = 4 * 2**30

#: The continuous-time solver's budget of right-hand-side evaluations per simulated second (the
#: paper's scenario needs about 7,000 with DOP853): past it the run stops as ``solver_failed``,
#: since an ODE that stiff is better run in sampled-data mode or with an implicit method.
MAX_SOLVER_EVALS_PER_S = 100_000
SOLVER_EVALS_START = 10_000  # and this many more for the solver's start

#: Peak memory per sample of the readable simulator's recorder (measured: about 1.6 kB for the
#: planar arm and 1.7 kB for the 3-axis Cartesian robot in sampled mode); the kept arrays then
#: take 8 bytes per column.
REFERENCE_BYTES_PER_SAMPLE = 2048

#: Above this many plant steps (or continuous-time samples) the command line shows a progress bar.
PROGRESS_FROM = 20_000


@dataclass(frozen=True)
class Cost:
    """The size of one run: ``periods`` control periods (sampled) or output samples
    (continuous), ``plant_steps`` integration steps of the plant, ``samples`` rows kept and
    ``memory_bytes`` their peak memory (0 when only metrics are kept)."""

    mode: str
    periods: int
    plant_steps: int
    samples: int
    memory_bytes: int

    def describe(self) -> str:
        """One line, e.g. '10,001 control periods, 10,001 samples kept (~20 MiB)'."""
        what = "control periods" if self.mode == "sampled" else "output samples"
        steps = f" ({self.plant_steps:,} plant steps)" if self.plant_steps != self.periods else ""
        kept = "metrics only"
        if self.samples:
            kept = f"{self.samples:,} samples kept (~{_size(self.memory_bytes)})"
        return f"{self.periods:,} {what}{steps}, {kept}"


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if n < 1024 or unit == "TiB":
            return f"{n:.3g} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return ""


def _grid_points(duration: float, step: float) -> int:
    """Samples on the grid 0, step, 2 step, ... up to ``duration``, and ``duration`` itself."""
    n = math.floor(duration / step + 1e-9)
    return n + 1 + (1 if n * step < duration - 1e-12 else 0)


def columns(n_joints: int, task_dim: int, position_dim: int) -> int:
    """Numbers per kept sample: those of a recorded row (:data:`adaptive_contact.fast.layout.COLUMNS`)
    and W_int."""
    from .fast.layout import COLUMNS

    size = {"n": n_joints, "m": task_dim, "d": position_dim}
    return sum(size.get(dim, dim) for _, (dim,) in COLUMNS) + 1


def of_plant(plant, mode, duration: float, record: bool = True) -> Cost:
    """The :class:`Cost` of running ``plant`` for ``duration`` s in ``mode``: its robot's
    dimensions and its (innermost) plant's sub-steps."""
    robot = plant.robot
    substeps = int(getattr(getattr(plant, "unwrapped", plant), "substeps", 1))
    cols = columns(robot.n_joints, robot.task_dim, robot.position_dim)
    return cost_of(mode, duration, cols, substeps, record)


def estimate(setup, mode=None, record: bool = True) -> Cost:
    """The :class:`Cost` of running ``setup`` in ``mode`` (default: its own). ``record``: the
    samples are kept (False: metrics only, the compiled engines' metrics-only records)."""
    return of_plant(setup.plant, mode or setup.mode, setup.duration, record)


def cost_of(mode, duration: float, cols: int, substeps: int = 1, record: bool = True) -> Cost:
    """The :class:`Cost` of ``duration`` s in ``mode`` with ``cols`` numbers per sample."""
    if not (math.isfinite(duration) and duration > 0):
        raise ScenarioError(f"[simulation] duration must be a finite number > 0 s, got {duration}")
    if mode.name == "sampled":
        rate = float(mode.rate_hz)
        if not (math.isfinite(rate) and MIN_RATE_HZ <= rate <= MAX_RATE_HZ):
            raise ScenarioError(
                f"[simulation] rate_hz must be in [{MIN_RATE_HZ:g}, {MAX_RATE_HZ:g}] Hz, got {rate}"
            )
        periods = _grid_points(duration, 1.0 / rate) if duration * rate < 1e15 else math.inf
        steps = periods * max(1, substeps)
    else:
        dt = float(mode.output_dt)
        if not (math.isfinite(dt) and dt >= MIN_OUTPUT_DT_S):
            raise ScenarioError(f"[simulation] output_dt must be >= {MIN_OUTPUT_DT_S:g} s, got {dt}")
        periods = steps = _grid_points(duration, dt) if duration / dt < 1e15 else math.inf
    samples = periods if record else 0
    memory = samples * (REFERENCE_BYTES_PER_SAMPLE + 8 * cols)
    if math.isinf(periods):
        return Cost(mode.name, 10**18, 10**18, 10**18 if record else 0, 10**18 if record else 0)
    return Cost(mode.name, int(periods), int(steps), int(samples), int(memory))


def check(cost: Cost) -> Cost:
    """``cost`` if within :data:`MAX_PLANT_STEPS` and :data:`MAX_MEMORY_BYTES`; else a
    ScenarioError naming the keys to change."""
    if cost.mode == "sampled" and cost.plant_steps > MAX_PLANT_STEPS:
        raise ScenarioError(
            f"[simulation] duration x rate_hz x plant_substeps = {cost.plant_steps:.3g} plant steps, "
            f"over the bound of {MAX_PLANT_STEPS:.0e}: shorten the duration or lower rate_hz or "
            "plant_substeps"
        )
    if cost.memory_bytes > MAX_MEMORY_BYTES:
        keys = "duration x rate_hz" if cost.mode == "sampled" else "duration / output_dt"
        lower = "lower rate_hz" if cost.mode == "sampled" else "raise output_dt"
        raise ScenarioError(
            f"[simulation] {keys} = {cost.samples:.3g} samples kept, ~{_size(cost.memory_bytes)}, "
            f"over the bound of {_size(MAX_MEMORY_BYTES)}: shorten the duration, {lower}, or keep "
            "metrics only (record=False, or a campaign with engine 'lanes')"
        )
    if cost.mode != "sampled" and cost.periods > MAX_PLANT_STEPS:
        raise ScenarioError(
            f"[simulation] duration / output_dt = {cost.periods:.3g} output samples, over the bound "
            f"of {MAX_PLANT_STEPS:.0e}: raise output_dt or shorten the duration"
        )
    return cost
