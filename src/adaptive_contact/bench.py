"""Benchmarks of the fast path against the readable reference path, measured side by side in
one process (``adaptive-contact bench --json results/bench.json``, ``make bench``).

Figures (keys of :func:`run_benchmarks`):

* ``fast_vs_reference_speedup`` -- the paper's 10-s run at 1 kHz in sampled-data mode:
  ``adaptive_contact.run(setup, SampledData())`` (engine ``reference``, best of two) over
  :func:`~adaptive_contact.fast.run_fast` (engine ``compiled``, best of five), both returning
  the full SimulationResult and its metrics.
* ``batch_periods_per_s`` -- closed-loop control periods per second of
  ``adaptive_contact.run(setups, engine="lanes", record=False)`` over every core (metrics on
  the fly, no trajectories; best of three batches): the paper arm at 1 kHz, the plant
  integrated as SampledData does (one RK4 step per period), in the vectorised loop
  (:mod:`adaptive_contact.fast.lanes`); ``batch_periods_per_s_per_run_loop`` is the same batch
  on the ``compiled`` engine (the per-run loop), timed beside it.
* ``controller_step_us`` -- one :meth:`~adaptive_contact.fast.FastController.step` called from
  Python, as inside a real 1 kHz loop (timeit over many calls; the reference controller's
  ``step`` is timed beside it).
* ``urdf_controller_step_us`` -- one ``step`` of the scenario's controller on the UR5 of
  ``ur5-tilted-table`` (its M, C, g, p, J, Jdot from Pinocchio, the law compiled as URDF arms
  run it; ``urdf_terms_us`` is the Pinocchio terms alone; best of seven timings), and
  ``urdf_run_s`` that scenario's 10-s run at 1 kHz on the analytic plant (reference engine,
  Pinocchio's ``aba``). None where Pinocchio or the UR5 model is not installed.
* ``mujoco_run_vs_bare`` -- the paper's 10-s run at 1 kHz on the MuJoCo plant with the compiled
  controller step (``run(..., engine="compiled", plant=MujocoPlant)``, the full
  SimulationResult, best of three) over bare ``mj_step`` of the same model over the same
  simulated time in one call (best of three), in this process; ``mujoco_run_s``,
  ``mujoco_bare_s``, ``mujoco_readable_run_s`` (the readable loop on the same plant, best of
  two) and ``mujoco_replay_s`` (the run's torques replayed open loop, one ``mj_step`` call per
  period: MuJoCo's own share of the closed loop) beside it; ``mujoco_engine_s`` the same replay
  making every MuJoCo call the run makes, its force reading's forward pass included (with the
  Euler integrator ``mj_step1``, ``mj_forwardSkip``, ``mj_step2`` and ``mj_step(m, d, nstep -
  1)``), from Python, and ``mujoco_run_vs_engine`` the run over it (what the compiled loop adds
  to its MuJoCo calls, the controller step, the readings and the record, against the bindings'
  cost of four calls a period); ``mujoco_batch_runs_per_s`` the
  runs per second of 64 such runs (surface angles 95-115 deg) through ``run_batch(...,
  engine="mujoco")`` over every core's worker process, process start-up included. None where
  MuJoCo is not installed.
* ``batch_periods_per_s_sensed`` -- the same batch measure on the ``noisy-sensor`` set-up with a
  one-sample force delay (noise, the 30 Hz filter, the delay ring and the supervisor; best of
  two), ``batch_sensed_engines`` the engines that ran it.
* ``pack_fraction`` -- the Python-side preparation of that batch (``compile_setups`` of its
  runs, ``blocks.plan``, ``blocks.block_arrays`` of every block; ``pack_s``, best of six, two
  timed after each of the three batches) over the whole batch's time.
* ``lanes_coverage`` -- the fraction of the shipped scenarios (in sampled data) and of the
  shipped campaigns' cells that the vectorised loop runs (``lanes_coverage_without_urdf`` the
  same without the URDF arms, ``lanes_refusals`` why the others are not, with counts).
* ``warm_first_result_s`` -- a fresh ``python -c`` process with the cache warm, from its launch
  to its first finished paper run on the fast path (best of three; the interpreter's teardown
  after the result is not counted); ``cold_first_result_s`` the same with an empty cache (numba
  compiles the loop; optional).

Timings depend on what else the machine runs: the load average is recorded with them.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
import time
import timeit
from pathlib import Path

TARGETS = {
    "fast_vs_reference_speedup": (">=", 300.0),
    "batch_periods_per_s": (">=", 30e6),
    "controller_step_us": ("<=", 5.0),
    "warm_first_result_s": ("<=", 1.0),
    "urdf_controller_step_us": ("<=", 15.0),
    "urdf_run_s": ("<=", 2.0),
    "mujoco_run_vs_bare": ("<=", 1.5),
    "batch_periods_per_s_sensed": (">=", 15e6),
    "lanes_coverage": (">=", 1.0),
    "pack_fraction": ("<=", 0.05),
}


def _mujoco_figures() -> dict:
    """The MuJoCo figures of the module docstring (None each without MuJoCo)."""
    keys = (
        "mujoco_run_vs_bare",
        "mujoco_run_s",
        "mujoco_bare_s",
        "mujoco_readable_run_s",
        "mujoco_replay_s",
        "mujoco_engine_s",
        "mujoco_run_vs_engine",
        "mujoco_batch_runs_per_s",
    )
    try:
        import mujoco

        from .plants.mujoco_plant import mujoco_plant_for
    except ImportError:
        return dict.fromkeys(keys)
    import numpy as np

    from .runner import run
    from .simulation import SampledData

    setup, mode = _paper(), SampledData(1000.0)
    run(setup, mode, engine="compiled", plant=mujoco_plant_for(setup))  # loads the compiled step

    def timed(fn, repeat):
        out = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            fn()
            out.append(time.perf_counter() - t0)
        return min(out)

    def fast():
        rec = run(setup, mode, engine="compiled", plant=mujoco_plant_for(setup))
        assert rec.engine == "compiled" and rec.outcome.completed, rec.reason

    fast_s = timed(fast, 3)
    readable_s = timed(lambda: run(setup, mode, engine="reference", plant=mujoco_plant_for(setup)), 2)
    plant = mujoco_plant_for(setup)
    m, d = plant.model, plant.data
    m.opt.timestep = plant.options.timestep
    steps = int(round(setup.duration / plant.options.timestep))

    def bare():
        plant._load(plant.reset(setup.initial.q, setup.initial.qd), 0.0 * setup.initial.q)
        mujoco.mj_step(m, d, steps)

    bare_s = timed(bare, 3)
    # the run's own torques replayed open loop, one mj_step(nstep) call per period: MuJoCo's
    # share of the closed loop (the contact is made all along, as in the run)
    u = run(setup, mode, engine="compiled", plant=plant, record=True).result.u
    per = int(round(mode.dt / plant.options.timestep))

    def replay(forward: bool):  # with forward, the loop's own MuJoCo calls (its reading too)
        plant._load(plant.reset(setup.initial.q, setup.initial.qd), 0.0 * setup.initial.q)
        m.opt.timestep = mode.dt / per
        split = m.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
        for row in u[:-1]:
            if forward and split:  # the compiled loop's calls: one position stage a period
                mujoco.mj_step1(m, d)
                mujoco.mj_forwardSkip(m, d, mujoco.mjtStage.mjSTAGE_VEL, 0)
                d.qfrc_applied[plant._vadr] = row
                mujoco.mj_step2(m, d)
                if per > 1:
                    mujoco.mj_step(m, d, per - 1)
                continue
            if forward:
                mujoco.mj_forward(m, d)
            d.qfrc_applied[plant._vadr] = row
            mujoco.mj_step(m, d, per)

    replay_s = timed(lambda: replay(False), 3)
    engine_s = timed(lambda: replay(True), 3)
    # 64 MuJoCo runs of the paper (surface angle 95..115 deg) over every core's worker process
    from .batch import run_batch

    variants = [{"simulation.mode": "sampled", "surface.angle_deg": a} for a in np.linspace(95.0, 115.0, 64)]
    t0 = time.perf_counter()
    rows = run_batch("paper", variants, engine="mujoco").rows
    batch_s = time.perf_counter() - t0
    assert all(r["engine"] == "compiled" for r in rows), {r["engine"] for r in rows}
    values = (
        fast_s / bare_s,
        fast_s,
        bare_s,
        readable_s,
        replay_s,
        engine_s,
        fast_s / engine_s,
        len(rows) / batch_s,
    )
    return dict(zip(keys, values, strict=True))


def lanes_coverage() -> dict:
    """Which shipped scenarios and campaign cells the vectorised loop runs: ``lanes_coverage``
    (the fraction), ``lanes_cells`` (how many were asked) and ``lanes_refusals`` (why not, with
    counts). A cell the compiled loops cannot run at all counts as not covered, with its reason."""
    from collections import Counter

    from .batch import build_variant
    from .campaign import expand, load_campaign, shipped_campaigns
    from .fast import compile_setup
    from .fast.blocks import lane_support
    from .scenarios import build, load_scenario, shipped_scenarios
    from .simulation import SampledData

    setups = []
    for name in shipped_scenarios():
        setups.append(lambda name=name: build(load_scenario(name, {"simulation.mode": "sampled"})))
    for name in shipped_campaigns():
        camp = load_campaign(name)
        for v in expand(camp):
            setups.append(lambda v=v, camp=camp: build_variant(camp.base_raw, {**camp.fixed, **v.overrides}))
    why: Counter = Counter()
    covered = urdf = 0
    for make in setups:
        try:
            setup = make()
            reason = lane_support(
                compile_setup(setup, setup.mode if isinstance(setup.mode, SampledData) else None)
            )
        except Exception as exc:  # not compiled at all (a URDF arm, a reference it lacks), or not built
            reason = str(exc).split(":")[0] if len(str(exc)) > 80 else str(exc)
        if reason is None:
            covered += 1
        else:
            why[reason] += 1
            urdf += "UrdfRobot" in reason
    return {
        "lanes_coverage": covered / len(setups),
        "lanes_coverage_without_urdf": covered / max(1, len(setups) - urdf),
        "lanes_cells": len(setups),
        "lanes_refusals": dict(why),
    }


def _urdf_figures() -> dict:
    """The URDF figures of the module docstring (None each when the arm cannot be built)."""
    from .errors import ScenarioError
    from .scenarios import build, load_scenario
    from .simulation import SampledData

    try:
        setup = build(load_scenario("ur5-tilted-table", {"simulation.mode": "sampled"}))
    except ScenarioError:
        return {"urdf_controller_step_us": None, "urdf_terms_us": None, "urdf_run_s": None}
    mode = SampledData(1000.0)
    x = setup.plant.reset(setup.initial.q, setup.initial.qd)
    meas = setup.plant.measure(x, 0.0)
    ref = setup.references.at(0.5)
    state0 = setup.initial.controller
    n = 2000
    step = min(timeit.repeat(lambda: setup.controller.step(state0, meas, ref, mode.dt), number=n, repeat=7))
    terms = min(timeit.repeat(lambda: setup.robot.terms(meas.q, meas.qd), number=n, repeat=7))
    runs = []
    for _ in range(2):
        t0 = time.perf_counter()
        setup.simulate(mode)
        runs.append(time.perf_counter() - t0)
    return {
        "urdf_controller_step_us": step / n * 1e6,
        "urdf_terms_us": terms / n * 1e6,
        "urdf_run_s": min(runs),
    }


_FIRST_RUN = (
    "import adaptive_contact as ac\n"
    "from adaptive_contact.fast import run_fast\n"
    "r = run_fast(ac.build(ac.load_scenario('paper')), ac.SampledData(1000.0))\n"
    "import time\n"
    "print(repr(time.time()))\n"  # the first result is in; interpreter teardown does not count
    "assert r.completed\n"
)


def _paper():
    from .scenarios import build, load_scenario

    return build(load_scenario("paper", {"simulation.mode": "sampled", "simulation.rate_hz": 1000.0}))


def _first_result_s(cache_dir: str | None = None) -> float:
    """Wall time from launching a fresh interpreter to the end of its first paper run (the
    child stamps the wall clock when its result is in; its teardown is not counted)."""
    env = dict(os.environ)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    t0 = time.time()
    out = subprocess.run(
        [sys.executable, "-c", _FIRST_RUN], check=True, env=env, capture_output=True, text=True
    )
    return float(out.stdout.strip().splitlines()[-1]) - t0


def run_benchmarks(
    batch_runs: int = 256, repeats: int = 5, cold: bool = True, reference_repeats: int = 2
) -> dict:
    """Measure the four figures side by side (see the module docstring) plus their context.
    Each timing is the best of its repeats (``repeats`` fast runs, ``reference_repeats``
    reference runs, three batches), which damps what other jobs on the machine do to it."""
    import numba
    import numpy as np

    from .fast import FastController, default_threads, run_fast
    from .runner import run
    from .simulation import SampledData

    load_before = os.getloadavg()
    setup = _paper()
    mode = SampledData(1000.0)
    t0 = time.perf_counter()
    run_fast(setup, mode)  # load the compiled loop (compiles it on the very first call)
    first_call_s = time.perf_counter() - t0

    reference_times = []
    for _ in range(reference_repeats):
        t0 = time.perf_counter()
        ref = run(setup, mode).result
        reference_times.append(time.perf_counter() - t0)
    reference_s = min(reference_times)
    fast_times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fast = run_fast(setup, mode)
        fast_times.append(time.perf_counter() - t0)
    fast_s = min(fast_times)
    agreement = float(np.max(np.abs(fast.f - ref.f)) / np.max(np.abs(ref.f)))

    setups = [setup] * batch_runs
    threads = default_threads()

    def batch(which, n, n_threads):
        return [r.metrics for r in run(setups[:n], mode, engine=which, record=False, threads=n_threads)]

    # the batch's Python-side preparation alone: compile_setups, plan, pack every block
    from .fast import blocks as fast_blocks
    from .fast import compile_setups

    def pack():
        t0 = time.perf_counter()
        probs = compile_setups(setups, mode)
        blocks, _rest = fast_blocks.plan(probs)
        for blk in blocks:
            fast_blocks.block_arrays([probs[i] for i in blk])
        return time.perf_counter() - t0

    batch("lanes", min(2, batch_runs), threads)
    batch_times, pack_times = [], []
    for _ in range(3):  # each batch timed beside a packing of it: the two see the same machine
        t0 = time.perf_counter()
        rows = batch("lanes", batch_runs, threads)
        batch_times.append(time.perf_counter() - t0)
        pack_times += [pack(), pack()]
    batch_s, pack_s = min(batch_times), min(pack_times)
    periods = sum(int(r["samples"]) for r in rows)
    t0 = time.perf_counter()
    rows1 = batch("lanes", max(1, batch_runs // threads), 1)
    one_thread_s = time.perf_counter() - t0
    periods1 = sum(int(r["samples"]) for r in rows1)
    per_run_times = []
    for _ in range(2):
        t0 = time.perf_counter()
        rows_pr = batch("compiled", min(batch_runs, 64), threads)
        per_run_times.append(time.perf_counter() - t0)
    per_run_rate = sum(int(r["samples"]) for r in rows_pr) / min(per_run_times)
    lanes_agreement = max(
        abs(rows[0][k] - rows_pr[0][k]) / abs(rows_pr[0][k])
        for k in (
            "rms_force_error_last_2s_N",
            "V_final",
            "max_abs_torque_Nm",
            "final_theta0_hat",
            "final_theta1_hat",
        )
    )

    # the noisy-sensor set-up with a one-sample delay: noise, filter, delay ring and supervisor
    from .scenarios import build, load_scenario

    sensed = build(
        load_scenario("noisy-sensor", {"simulation.mode": "sampled", "sensors.force.delay_samples": 1})
    )
    run([sensed] * 2, mode, engine="lanes", record=False, threads=threads)
    sensed_times, sensed_rows = [], []
    for _ in range(2):
        t0 = time.perf_counter()
        sensed_rows = run([sensed] * batch_runs, mode, engine="lanes", record=False, threads=threads)
        sensed_times.append(time.perf_counter() - t0)
    sensed_rate = sum(int(r.metrics["samples"]) for r in sensed_rows) / min(sensed_times)
    sensed_engine = sorted({r.engine for r in sensed_rows})

    ctrl = FastController(setup, mode)
    x = setup.plant.reset(setup.initial.q, setup.initial.qd)
    meas = setup.plant.measure(x, 0.0)
    q, qd, f = np.asarray(meas.q, float), np.asarray(meas.qd, float), float(meas.f)
    n_calls = 100_000
    step_us = min(timeit.repeat(lambda: ctrl.step(q, qd, f, 0.5), number=n_calls, repeat=5)) / n_calls * 1e6
    ref_ref = setup.references.at(0.5)
    state0 = setup.initial.controller
    n_ref = 2000
    ref_step_us = (
        min(
            timeit.repeat(
                lambda: setup.controller.step(state0, meas, ref_ref, mode.dt), number=n_ref, repeat=3
            )
        )
        / n_ref
        * 1e6
    )

    urdf = _urdf_figures()
    mj = _mujoco_figures()
    warm = min(_first_result_s() for _ in range(3))
    cold_s = None
    if cold:
        with tempfile.TemporaryDirectory() as tmp:
            cold_s = _first_result_s(tmp)

    out = {
        "fast_vs_reference_speedup": reference_s / fast_s,
        "batch_periods_per_s": periods / batch_s,
        "controller_step_us": step_us,
        "warm_first_result_s": warm,
        "cold_first_result_s": cold_s,
        **urdf,
        **mj,
        "batch_periods_per_s_sensed": sensed_rate,
        "pack_fraction": pack_s / batch_s,
        "pack_s": pack_s,
        "batch_sensed_engines": sensed_engine,
        **lanes_coverage(),
        "reference_run_s": reference_s,
        "fast_run_s": fast_s,
        "reference_runs_s": reference_times,
        "fast_us_per_period": fast_s / fast.t.size * 1e6,
        "reference_us_per_period": reference_s / ref.t.size * 1e6,
        "periods_per_run": int(fast.t.size),
        "fast_vs_reference_max_rel_error_f": agreement,
        "batch_runs": batch_runs,
        "batch_periods": periods,
        "batch_s": batch_s,
        "batch_threads": threads,
        "batch_periods_per_s_1thread": periods1 / one_thread_s,
        "batch_periods_per_s_per_run_loop": per_run_rate,
        "lanes_vs_per_run_batch_speedup": (periods / batch_s) / per_run_rate,
        "lanes_vs_per_run_max_rel_diff": lanes_agreement,
        "reference_controller_step_us": ref_step_us,
        "first_call_in_process_s": first_call_s,
        "cpu_count": os.cpu_count(),
        "numba_version": numba.__version__,
        "numba_threads": numba.get_num_threads(),
        "python": platform.python_version(),
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "load_average_before": list(load_before),
        "load_average_after": list(os.getloadavg()),
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "targets": {k: f"{op} {v:g}" for k, (op, v) in TARGETS.items()},
    }
    out["targets_met"] = {
        k: None if out[k] is None else bool(out[k] >= v if op == ">=" else out[k] <= v)
        for k, (op, v) in TARGETS.items()
    }
    return out


def write_benchmarks(results: dict, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    from .outdir import write_text

    return write_text(path, json.dumps(results, indent=2))
