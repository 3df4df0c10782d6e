"""The compiled fast path (adaptive_contact.fast) against the readable reference path.

The oracle is cross-implementation agreement: the same scenario run by ``Setup.simulate`` (the
readable sampled-data loop) and by ``run_fast`` (the numba loop that inlines the same controller
kernels) must agree to 1e-9 relative on f, n_hat, theta_hat, u and V -- on the paper's 10-s run,
on seeded noisy runs, with every defence triggered, with jitter, torque saturation, contact
events and the 3-D Cartesian robot. Short durations keep the reference path cheap.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import adaptive_contact as ac
from adaptive_contact import trajectories as traj
from adaptive_contact.controller import law
from adaptive_contact.controller.safety import APPROACH, FAULT, HOLD, REENGAGE, SATURATED
from adaptive_contact.fast import (
    FastController,
    FastUnsupported,
    _cache,
    compile_setup,
    run_fast,
    run_fast_batch,
)
from adaptive_contact.metrics import compute_metrics
from adaptive_contact.plants.sensors import normal_draw, uniform_draw

TOL = 1e-9


pytestmark = pytest.mark.usefixtures("compiled_loop")


SERIES = ("f", "n_hat", "theta_hat", "u", "V", "W", "q", "qd", "e_tan", "delta_F")


def rel_err(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / max(float(np.max(np.abs(a))), 1e-300))


def assert_agree(ref: ac.SimulationResult, fast: ac.SimulationResult, tol: float = TOL):
    assert fast.stop_reason == ref.stop_reason
    assert fast.outcome == ref.outcome, (fast.outcome, fast.reason, ref.reason)
    assert fast.t.shape == ref.t.shape
    np.testing.assert_allclose(fast.t, ref.t, rtol=0, atol=1e-12)
    for name in SERIES:
        err = rel_err(getattr(ref, name), getattr(fast, name))
        assert err <= tol, f"{name}: relative difference {err:.3g} > {tol:g}"
    np.testing.assert_array_equal(fast.status, ref.status)
    np.testing.assert_allclose(fast.n_s, ref.n_s, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast.theta, ref.theta, rtol=1e-12)
    assert (fast.f_measured is None) == (ref.f_measured is None)
    if ref.f_measured is not None:
        np.testing.assert_array_equal(np.isnan(fast.f_measured), np.isnan(ref.f_measured))
        ok = np.isfinite(ref.f_measured)
        assert rel_err(ref.f_measured[ok], fast.f_measured[ok]) <= tol
    assert fast.meta == ref.meta


def both(name: str, overrides: dict | None = None):
    setup = ac.build(ac.load_scenario(name, {"simulation.mode": "sampled", **(overrides or {})}))
    return setup, setup.simulate(), run_fast(setup)


def test_paper_10s_sampled_run_agrees(paper_setup, paper_sampled):
    fast = run_fast(paper_setup, ac.SampledData(1000.0))
    assert_agree(paper_sampled, fast)
    assert fast.t.size == 10001 and abs(fast.f[-1] - 6.4831) < 1e-3


def test_noisy_seeded_run_agrees():
    setup, ref, fast = both("noisy-sensor", {"simulation.duration": 1.5})
    assert_agree(ref, fast)
    assert np.std(ref.f_measured - ref.f) > 0.1  # the noise is there, and the same


def test_every_sensor_effect_with_jitter_agrees():
    sensors = {
        "seed": 3,
        "force": {
            "noise_std": 0.1,
            "bias": 0.05,
            "resolution": 0.05,
            "delay_samples": 2,
            "dropout_prob": 0.02,
            "spike_prob": 0.02,
            "spike_magnitude": 3.0,
        },
        "encoder": {"resolution": 1e-4, "velocity_noise_std": 0.01},
    }
    setup, ref, fast = both(
        "noisy-sensor",
        {"sensors": sensors, "simulation.jitter": 0.2, "simulation.seed": 5, "simulation.duration": 1.0},
    )
    assert_agree(ref, fast)
    assert np.isnan(ref.f_measured).sum() > 5  # dropouts happened
    assert np.ptp(np.diff(ref.t)) > 1e-4  # the period jittered


def test_nan_burst_hold_and_fault_agree():
    ov = {"sensors.force.nan_bursts": [[0.3, 20], [0.8, 80]], "simulation.duration": 1.5}
    setup, ref, fast = both("nan-burst", ov)
    assert_agree(ref, fast)
    assert np.sum(ref.status == HOLD) > 0 and np.sum(ref.status == FAULT) > 0


def test_contact_break_supervisor_agrees():
    ev = [{"type": "shift", "start": 0.4, "duration": 0.5, "distance": 0.005}]
    setup, ref, fast = both("contact-break", {"surface.events": ev, "simulation.duration": 2.0})
    assert_agree(ref, fast)
    assert np.sum(ref.status == APPROACH) > 0 and np.sum(ref.status == REENGAGE) > 0
    assert ref.f.min() == 0.0  # contact was lost


def test_torque_saturation_agrees():
    ov = {
        "actuators": {"tau_max": [9.0, 2.2]},
        "safety": {"tau_max": [9.5, 2.4], "leakage": 0.5},
        "simulation.duration": 1.0,
    }
    setup, ref, fast = both("paper", ov)
    assert_agree(ref, fast)
    assert np.sum(ref.status == SATURATED) > 0


def test_surface_events_substeps_and_mu_agree():
    events = [
        {"type": "rotation", "start": 0.2, "duration": 0.5, "rate_deg_s": 5.0},
        {"type": "shift", "start": 0.6, "duration": 0.2, "distance": 0.0005},
        {"type": "stiffness", "time": 0.5, "stiffness": 2.0e4},
    ]
    ov = {
        "surface.events": events,
        "simulation.plant_substeps": 2,
        "contact.exponent": 1.5,
        "estimates.stiffness": 9.5e3,
        "simulation.duration": 1.0,
        "safety": {},
    }
    setup, ref, fast = both("paper", ov)
    assert_agree(ref, fast)
    assert len(set(map(tuple, np.round(ref.n_s, 9)))) > 10  # the surface turned


def test_cartesian3d_sampled_agrees():
    setup, ref, fast = both("cartesian3d", {"simulation.duration": 1.0})
    assert_agree(ref, fast)


def test_minimum_jerk_and_sum_references_agree():
    setup = ac.build(ac.load_scenario("paper", {"simulation.mode": "sampled", "simulation.duration": 0.6}))
    ramp = traj.MinimumJerk(np.array([0.3915, 0.2001]), np.array([0.40, 0.25]), 0.4, 0.1)
    wave = traj.Sinusoid(np.zeros(2), np.array([0.0, 0.01]), 2.0, np.array([0.0, 0.3]))
    pos = traj.Sum((ramp, wave))
    force = traj.Sum((traj.Constant(8.0), traj.MinimumJerk(0.0, 2.0, 0.3, 0.2)))
    setup = replace(setup, references=traj.References(force, pos))
    assert_agree(setup.simulate(), run_fast(setup))


def test_jitter_changes_only_with_its_seed():
    base = {"simulation.mode": "sampled", "simulation.jitter": 0.3, "simulation.duration": 0.3}
    a = run_fast(ac.build(ac.load_scenario("paper", {**base, "simulation.seed": 1})))
    b = run_fast(ac.build(ac.load_scenario("paper", {**base, "simulation.seed": 1})))
    c = run_fast(ac.build(ac.load_scenario("paper", {**base, "simulation.seed": 2})))
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.f, b.f)
    assert not np.array_equal(a.t, c.t)


def test_same_seed_same_result_different_seed_different_noise():
    def run(seed):
        return run_fast(
            ac.build(ac.load_scenario("noisy-sensor", {"sensors.seed": seed, "simulation.duration": 0.3}))
        )

    a, b, c = run(7), run(7), run(8)
    for name in ("f", "f_measured", "u", "V", "n_hat"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.f_measured, c.f_measured)


def _short(name, **ov):
    return ac.build(ac.load_scenario(name, {"simulation.mode": "sampled", "simulation.duration": 0.5, **ov}))


def test_batch_results_equal_single_runs():
    setups = [_short("paper"), _short("noisy-sensor"), _short("cartesian3d"), _short("contact-break")]
    records = run_fast_batch(setups, record=True, threads=2)
    for setup, rec in zip(setups, records, strict=True):
        single = run_fast(setup)
        assert rec.engine == "compiled" and rec.metrics == compute_metrics(single)
        for name in ("t", "f", "u", "V", "W", "q", "n_hat", "theta_hat", "status"):
            np.testing.assert_array_equal(getattr(rec.result, name), getattr(single, name))
    decimated = run_fast(setups[0], record=10)
    np.testing.assert_array_equal(decimated.f, records[0].result.f[::10])


def test_batch_metrics_equal_compute_metrics_of_the_run():
    setups = [
        _short("paper"),
        _short("noisy-sensor"),
        _short("nan-burst", **{"sensors.force.nan_bursts": [[0.1, 60]]}),
    ]
    # the per-run loop's online metrics (tests/test_lanes.py pins the vectorised loop's to these)
    records = run_fast_batch(setups, threads=2, vectorize=False)
    assert {r.engine for r in records} == {"compiled"} and all(r.result is None for r in records)
    for setup, row in zip(setups, (r.metrics for r in records), strict=True):
        expected = compute_metrics(run_fast(setup))
        assert set(row) == set(expected)
        for key, value in expected.items():
            if isinstance(value, float):
                assert row[key] == pytest.approx(value, rel=1e-12, abs=1e-15, nan_ok=True), key
            else:
                assert row[key] == value, key
        assert row["samples"] == 501


def test_one_bad_setup_does_not_stop_the_batch():
    good = _short("paper")
    continuous = ac.build(ac.load_scenario("paper", {"simulation.duration": 0.01}))
    records = run_fast_batch([good, continuous, good])
    assert records[0].metrics == records[2].metrics and records[0].outcome.completed
    assert records[1].outcome == "failed" and "SampledData" in records[1].reason
    assert isinstance(records[1].error, FastUnsupported) and records[1].metrics == {}
    (rec,) = run_fast_batch([continuous], record=True)
    assert rec.outcome == "failed" and isinstance(rec.error, FastUnsupported) and rec.result is None


def test_unsupported_setups_say_why_and_the_engine_falls_back():
    continuous = ac.build(ac.load_scenario("paper", {"simulation.duration": 0.005}))
    with pytest.raises(FastUnsupported, match="sampled-data mode only.*SampledData"):
        compile_setup(continuous)
    plant = replace(_short("paper"), plant=object())
    with pytest.raises(FastUnsupported, match="analytic plant"):
        compile_setup(plant)
    out = ac.run([continuous, _short("paper")], engine="auto")
    assert [r.engine for r in out] == ["reference", "compiled"]
    assert out[0].result.mode == "continuous" and out[1].result.mode == "sampled"
    strict = ac.run([continuous, _short("paper")], engine="compiled")
    assert [r.outcome for r in strict] == ["failed", out[1].outcome]


def test_diverging_run_stops_like_the_reference():
    ov = {
        "controller.k_f": 60.0,
        "contact.stiffness": 4e5,
        "estimates.stiffness": 4e5,
        "simulation.duration": 1.0,
    }
    setup, ref, fast = both("paper", ov)
    assert ref.outcome == "diverged"
    assert fast.outcome == ref.outcome and fast.reason == ref.reason
    assert fast.t.size == ref.t.size


def test_warm_up_takes_its_parts_by_name_and_refuses_unknown_ones():
    """The step's former part name still loads it (it shares run_one's compiled loop)."""
    from adaptive_contact.fast import WARM_UP_PARTS, warm_up

    assert "controller_step" not in WARM_UP_PARTS
    warm_up(("controller_step",))  # cached by the fixture: loads, compiles nothing
    with pytest.raises(ValueError, match=r"unknown warm-up parts \['lane'\]; known: run_one, lanes"):
        warm_up(("lane",))


def test_fast_controller_steps_like_the_readable_controller():
    for name in ("paper", "nan-burst"):
        setup = _short(name)
        ctrl, state = FastController(setup), setup.initial.controller
        rng = np.random.default_rng(0)
        x = setup.plant.reset(setup.initial.q, setup.initial.qd)
        for k in range(30):
            t = k * setup.mode.dt
            q, qd = x[:2] + 1e-4 * rng.standard_normal(2), x[2:] + 1e-3 * rng.standard_normal(2)
            f = float("nan") if k in (5, 6) else 4.0 + rng.standard_normal()
            meas = ac.Measurement(t, q, qd, f)
            u_ref, state, info = setup.controller.step(state, meas, setup.references.at(t), setup.mode.dt)
            u = ctrl.step(q, qd, f, t)
            np.testing.assert_allclose(u, u_ref, rtol=1e-12, atol=1e-12)
            assert ctrl.status == info.get("status", 0)
            np.testing.assert_allclose(ctrl.state[:2], state.theta_hat, rtol=1e-12)
            np.testing.assert_allclose(ctrl.state[2:4], state.n_hat, rtol=1e-12)
        ctrl.reset()
        np.testing.assert_array_equal(ctrl.state[:2], setup.initial.controller.theta_hat)


def test_fast_controller_raises_on_a_singular_jacobian():
    setup = _short("paper")
    with pytest.raises(ac.SingularityError, match="singular"):
        FastController(setup).step(np.array([0.3, 0.0]), np.zeros(2), 4.0, 0.0)


def test_counter_based_draws_are_uniform_normal_and_independent():
    u = np.array([uniform_draw(11, k, 2) for k in range(20000)])
    z = np.array([normal_draw(11, k, 0) for k in range(20000)])
    assert u.min() > 0.0 and u.max() < 1.0
    assert abs(u.mean() - 0.5) < 0.01 and abs(u.var() - 1 / 12) < 0.003
    assert abs(z.mean()) < 0.03 and abs(z.std() - 1.0) < 0.03
    v = np.array([uniform_draw(11, k, 3) for k in range(20000)])
    assert abs(np.corrcoef(u, v)[0, 1]) < 0.03  # streams are independent
    assert uniform_draw(-5, 2**40, 7) == uniform_draw(-5, 2**40, 7)


def test_sensed_plant_restarts_its_draws_at_reset():
    setup = ac.build(ac.load_scenario("noisy-sensor"))
    x = setup.plant.reset(setup.initial.q, setup.initial.qd)
    first = [setup.plant.measure(x, k * 1e-3).f for k in range(5)]
    x = setup.plant.reset(setup.initial.q, setup.initial.qd)
    assert [setup.plant.measure(x, k * 1e-3).f for k in range(5)] == first
    assert len(set(first)) == 5


@pytest.mark.parametrize("n", [4, 5])
def test_lu_path_of_the_law_kernels_matches_numpy(n):
    rng = np.random.default_rng(n)
    A = rng.standard_normal((n, n)) + n * np.eye(n)
    b = rng.standard_normal(n)
    x = np.empty(n)
    law.solve_into(A, b, x, np.empty((n, n)))
    np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=1e-12)
    assert law.determinant(A, np.empty((n, n))) == pytest.approx(np.linalg.det(A), rel=1e-12)
    cols = np.prod(np.linalg.norm(A, axis=0))
    assert law.jacobian_measure(A) == pytest.approx(abs(np.linalg.det(A)) / cols, rel=1e-12)


@pytest.mark.parametrize("loop_file", ["loop.py", "lanes.py"])
def test_cache_tracks_every_module_the_loop_inlines(loop_file):
    """Each project module a compiled loop imports must be in the cache's stamp, else an edit
    there would leave a stale compiled loop in the cache."""
    src = Path(_cache.__file__).with_name(loop_file)
    pkg = src.parent.parent
    imported = {f"fast/{loop_file}"}
    for node in ast.walk(ast.parse(src.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = src.parent if node.level == 1 else pkg
            mod = (node.module or "").replace(".", "/")
            names = [a.name for a in node.names] if not mod else [mod]
            for name in names:
                path = base / f"{name}.py"
                if path.is_file():
                    imported.add(str(path.relative_to(pkg)))
    assert imported - {"fast/_cache.py"} <= set(_cache.DEPENDENCIES)


def test_a_second_process_loads_the_compiled_loop_from_the_cache():
    from adaptive_contact.fast import loop

    run_fast(_short("paper"))  # compiled (or loaded) here, so the cache is written
    cache_dir = Path(loop.run_one.stats.cache_path)
    assert list(cache_dir.glob("loop.run_one-*.nbi")) and list(cache_dir.glob("loop.run_one-*.nbc"))
    code = (
        "import adaptive_contact as ac\nfrom adaptive_contact.fast import run_fast, loop\n"
        "run_fast(ac.build(ac.load_scenario('paper', {'simulation.mode': 'sampled', "
        "'simulation.duration': 0.01})))\n"
        "st = loop.run_one.stats\n"
        "print(sum(st.cache_hits.values()), sum(st.cache_misses.values()))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    hits, misses = map(int, out.stdout.split())
    assert hits == 1 and misses == 0


def test_compiled_campaign_engine_matches_the_reference_engine():
    from adaptive_contact.batch import run_batch

    variants = [
        {"simulation.mode": "sampled", "simulation.duration": 0.5, "contact.stiffness": k}
        for k in (8e3, 1.2e4)
    ]
    ref = run_batch("paper", variants, engine="reference", workers=1).rows
    fast = run_batch("paper", variants, engine="compiled", workers=1).rows
    for a, b in zip(ref, fast, strict=True):
        assert a["outcome"] == b["outcome"] and a["reason"] == b["reason"]
        assert a["force_settling_time_s"] == pytest.approx(b["force_settling_time_s"], abs=1e-9)
        assert a["final_normal_angle_error_deg"] == pytest.approx(
            b["final_normal_angle_error_deg"], rel=1e-7, abs=1e-9
        )


@pytest.mark.parametrize("dims", [(2, 2, 2), (3, 3, 3), (4, 4, 3)])
def test_scratch_buffers_are_disjoint_and_fit(dims):
    from adaptive_contact.fast import loop

    scr = np.arange(2000.0)
    work, used = loop.carve(scr, *dims)
    cover = np.zeros(scr.size, int)
    for buf in work:
        cover[buf.ravel().astype(int)] += 1
    assert cover.max() == 1 and cover.sum() == used <= loop.scratch_len(*dims)
