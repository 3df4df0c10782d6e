"""The vectorised batch loop (adaptive_contact.fast.lanes) against the per-run compiled loop and
the readable reference path.

The lanes loop writes the paper arm's controller out as scalars so that LLVM can run many runs
side by side in SIMD lanes; these tests pin that second copy to the per-run loop (which inlines
controller/law.py) metric by metric: 1e-9 relative, with an absolute floor at each quantity's
natural scale for the ones that sit near zero (an angle of 0.0005 deg comes out of arccos near 1,
which turns round-off into a relative 1e-6). Outcomes, stop times and settling times must be
equal. Short runs keep the per-run and reference paths cheap.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import adaptive_contact as ac
from adaptive_contact import trajectories as tr
from adaptive_contact.fast import blocks as fb
from adaptive_contact.fast import compile_setup, lanes, run_fast_batch
from adaptive_contact.fast import layout as L
from adaptive_contact.geometry import normal_from_angle
from adaptive_contact.robots import PlanarTwoLink

pytestmark = pytest.mark.usefixtures("compiled_loop")

# Absolute floors (quantity scale x 1e-9, or the arccos conditioning for angles).
FLOORS = {
    "_N": 1e-8,
    "_m": 1e-10,
    "_deg": 1e-6,
    "V_": 1e-9,
    "max_V_increase": 1e-9,
    "max_rel_force_error_window": 1e-9,
    "final_theta": 1e-15,
}
EXACT = (
    "outcome",
    "reason",
    "samples",
    "contact_lost",
    "contact_lost_at_s",
    "finite_series",
    "status_counts",
    "duration_s",
    "force_settling_time_s",
    "tangential_settling_time_s",
    "normal_settling_time_1deg_s",
    "non_finite_torques",
    "V_non_increasing",
)


def _floor(key: str) -> float:
    return max((v for k, v in FLOORS.items() if k in key), default=0.0)


def assert_same_metrics(got: dict, want: dict) -> None:
    assert set(got) == set(want)
    for key, w in want.items():
        g = got[key]
        if key in EXACT or not isinstance(w, float):
            assert g == w, f"{key}: {g!r} != {w!r}"
        elif math.isnan(w) or math.isinf(w):
            assert g == w or (math.isnan(g) and math.isnan(w)), f"{key}: {g!r} != {w!r}"
        else:
            assert abs(g - w) <= max(1e-9 * abs(w), _floor(key)), f"{key}: {g!r} != {w!r}"


def paper(overrides=None, duration=2.0):
    raw = {"simulation.mode": "sampled", "simulation.duration": duration, **(overrides or {})}
    return ac.build(ac.load_scenario("paper", raw))


def rows(setups, **kw):
    """Each run's metrics with its record's outcome and reason (a failed run has no metrics)."""
    return [{**r.metrics, "outcome": r.outcome, "reason": r.reason} for r in run_fast_batch(setups, **kw)]


def both(setups, **kw):
    return rows(setups, **kw), rows(setups, vectorize=False, **kw)


def test_block_equals_per_run_loop_on_a_campaign_like_batch():
    variants = [
        {"surface.angle_deg": a, "estimates.normal_angle_deg": a - 15.0 + e}
        for a in (80.0, 105.0, 130.0)
        for e in (-20.0, 0.0, 25.0)
    ]
    variants += [
        {"contact.stiffness": 3e3},
        {"contact.stiffness": 3e4},
        {"controller.alpha": 6.0},
        {"controller.Gamma_n": [5.0, 0.5]},
        {"actuators.tau_max": 6.0},
        {"estimates.stiffness": 2e4, "estimates.delta_F": 0.0},
    ]
    # mu != 1: a block of its own (the loop with pow); the last two with a wrong model exponent
    variants += [
        {
            "contact.exponent": 1.5,
            "controller.mu": 1.5,
            "contact.stiffness": k,
            "estimates.stiffness": 0.95 * k,
        }
        for k in (3e3, 1e4, 3e4, 1e5, 2e5, 3e5)
    ]
    variants += [{"contact.exponent": 1.5, "controller.mu": 1.0}, {"controller.mu": 1.5}]
    setups = [paper(v) for v in variants]
    probs = [compile_setup(s) for s in setups]
    blocks, rest = fb.plan(probs)
    assert rest == [] and sorted(i for b in blocks for i in b) == list(range(len(setups)))
    vec, per_run = both(setups)
    assert all(sum(m["status_counts"].values()) == m["samples"] == 2001 for m in vec)
    for got, want in zip(vec, per_run, strict=True):
        assert_same_metrics(got, want)
    saturated = vec[variants.index({"actuators.tau_max": 6.0})]
    assert saturated["max_abs_torque_Nm"] > 6.0  # the controller asks for more than the limit


def test_paper_run_equals_the_reference_path():
    setup = paper(duration=10.0)
    other = paper({"surface.angle_deg": 95.0}, duration=10.0)
    records = run_fast_batch([setup] * 8 + [other])  # one block: eight copies, one other, padding
    assert {r.engine for r in records} == {"lanes"}
    got = [r.metrics for r in records[:8]]
    want = ac.compute_metrics(setup.simulate())
    for m in got:
        for key in (
            "force_settling_time_s",
            "tangential_settling_time_s",
            "normal_settling_time_1deg_s",
            "contact_lost",
            "duration_s",
        ):
            assert m[key] == want[key]
        for key in (
            "rms_force_error_last_2s_N",
            "final_normal_angle_error_deg",
            "V_initial",
            "V_final",
            "max_abs_torque_Nm",
            "final_theta0_hat",
            "final_theta1_hat",
            "max_force_overshoot_N",
            "min_force_N",
        ):
            assert abs(m[key] - want[key]) <= max(1e-9 * abs(want[key]), _floor(key)), key
    # The other run and the padding lanes leave the copies alone, and the copies leave it alone.
    assert records[8].metrics == run_fast_batch([other])[0].metrics != got[0]


def test_a_block_of_odd_set_ups_equals_the_per_run_loop():
    """Every per-lane input in one block: per-joint torque limits, a non-symmetric D, Sums of
    Sinusoid and Constant references, a set S (n0) apart from n_hat(0), other masses and radius."""
    base = paper()
    R, g = base.references, base.controller.gains
    force2 = tr.Sum((tr.Sinusoid(9.0, 3.0, 1.0, np.pi / 2), tr.Sinusoid(0.0, 0.7, 7.0, 0.3)))
    pos2 = tr.Sum(
        (
            tr.Constant(np.array([0.3915, 0.2001])),
            tr.Sinusoid(0.0, np.array([0.02, 0.1]), 2.0, np.array([0.1, 0.0])),
        )
    )
    state0 = replace(base.initial.controller, n0=normal_from_angle(np.radians(100.0)))
    skew_D = replace(g, D=np.array([[7.5, 0.8], [-0.4, 0.9]]))
    setups = [
        paper({"actuators.tau_max": [9.0, 3.0]}),
        replace(base, controller=replace(base.controller, gains=skew_D)),
        replace(base, references=tr.References(force2, pos2)),
        replace(base, references=tr.References(tr.Sum((R.force, tr.Constant(0.5))), R.position)),
        replace(base, initial=replace(base.initial, controller=state0)),
        paper({"reference.force": {"type": "constant", "value": 6.0}, "fingertip.radius": 0.041}),
        paper({"robot.masses": [1.0, 0.5], "contact.stiffness": 3e4}),
        paper({"controller.alpha": 6.0, "actuators.tau_max": 8.0}),
    ]
    blocks, rest = fb.plan([compile_setup(s) for s in setups])
    assert blocks == [list(range(len(setups)))] and rest == []
    vec, per_run = both(setups)
    for got, want in zip(vec, per_run, strict=True):
        assert_same_metrics(got, want)


def test_a_run_that_fails_leaves_its_block_mates_alone():
    """f_d(1.8 s) = 0 exactly: the force-window metric divides by it and that run errors; the
    other runs of its block still get their metrics (the block falls back to the per-run loop)."""
    base = paper(duration=2.0003)
    zero = replace(
        base,
        references=tr.References(tr.Sinusoid(3.0, 3.0, 1.0, 1.5 * np.pi - 1.8), base.references.position),
    )
    vec, per_run = both([zero] + [base] * 7)
    assert vec[0]["outcome"] == per_run[0]["outcome"] == "failed"
    assert "ZeroDivisionError" in vec[0]["reason"]
    for got, want in zip(vec[1:], per_run[1:], strict=True):
        assert got["outcome"].completed
        assert_same_metrics(got, want)


def test_rates_substeps_and_odd_durations_make_their_own_blocks():
    power = {"simulation.plant_substeps": 2, "contact.exponent": 1.5, "controller.mu": 1.5}
    setups = [
        paper({"simulation.rate_hz": 500.0}),
        paper({"simulation.plant_substeps": 3}),
        paper(duration=1.0005),
        paper(power),
    ] * 8
    probs = [compile_setup(s) for s in setups]
    blocks, rest = fb.plan(probs)
    assert len(blocks) == 4 and rest == []
    assert all(len({fb.block_key(probs[i]) for i in b}) == 1 for b in blocks)
    vec, per_run = both(setups)
    for got, want in zip(vec, per_run, strict=True):
        assert_same_metrics(got, want)


def test_diverging_and_contact_losing_lanes_stop_as_the_per_run_loop_does():
    # k_s = 1e8 is far beyond the 1 kHz loop's stability limit (about 1e5 N/m). An unstable run
    # amplifies round-off, so two implementations agree on it only while it is still small: at
    # 1e8 it blows up fast enough that the stop is the same sample; its metrics are not compared.
    setups = [
        paper({"contact.stiffness": 1e8}, duration=1.0),
        paper({"surface.angle_deg": 75.0, "estimates.normal_angle_deg": 90.0}, duration=1.0),
        paper(duration=1.0),
    ] * 3
    vec, per_run = both(setups)
    assert vec[0]["outcome"] == "diverged" and vec[0]["duration_s"] < 1.0
    assert vec[1]["contact_lost"] and vec[1]["outcome"] == "contact_lost"
    assert vec[2]["outcome"].completed and vec[2]["stop_reason"] == ""
    for got, want in zip(vec, per_run, strict=True):
        if want["outcome"] == "diverged":
            assert (got["outcome"], got["reason"], got["duration_s"], got["samples"]) == (
                want["outcome"],
                want["reason"],
                want["duration_s"],
                want["samples"],
            )
        else:
            assert_same_metrics(got, want)


def test_a_singular_jacobian_stops_the_lane_with_the_per_run_loops_reason():
    base = paper(duration=1.0)
    stretched = replace(base, initial=replace(base.initial, q=np.array([0.7, 0.0])))
    setups = [stretched] * 4 + [base] * 4
    vec, per_run = both(setups)
    # Singular at t = 0: the run stops before its first sample, so it has no result (failed),
    # as on the reference path, with the singular pose as its reason.
    assert vec[0]["outcome"] == "failed" and "before its first sample: singular: " in vec[0]["reason"]
    assert "stretched or folded" in vec[0]["reason"]
    assert ac.run(stretched).reason == vec[0]["reason"]
    assert vec[4]["outcome"].completed
    for got, want in zip(vec, per_run, strict=True):
        assert_same_metrics(got, want)


def test_problems_outside_the_plain_lanes_are_told_why_and_equal_the_per_run_loop():
    setups = [
        ac.build(ac.load_scenario(name, {"simulation.duration": 0.5, "simulation.mode": "sampled"}))
        for name in ("noisy-sensor", "contact-break", "cartesian3d")
    ]
    short = paper(duration=0.5)
    model = replace(short.controller, model=PlanarTwoLink(masses=(0.9, 0.6)))
    outside = {
        "contact events": paper(
            {"surface.events": [{"type": "stiffness", "time": 0.2, "stiffness": 2e4}]}, duration=0.5
        ),
        "sensor models": paper({"sensors.force.noise_std": 0.1}, duration=0.5),
        "timing jitter": paper({"simulation.jitter": 0.1}, duration=0.5),
        "a controller model that differs": replace(short, controller=model),
        "Constant and Sinusoid": paper(
            {"reference.force": {"type": "min_jerk", "start": 4.0, "end": 9.0, "duration": 0.3}}, duration=0.5
        ),
        "reference terms at most": replace(
            short,
            references=tr.References(
                tr.Sum((short.references.force, tr.Constant(0.1), tr.Constant(0.2))),
                short.references.position,
            ),
        ),
        "exact to |x|": paper({"reference.force.omega": 1e5, "reference.force.amplitude": 0.0}, duration=1.5),
    }
    for what, setup in outside.items():
        reason = fb.plain_support(compile_setup(setup))
        assert reason is not None and what in reason, (what, reason)
    # beyond the plain loop, lanes_full runs all but the other model (lanes_cart the Cartesian robot)
    setups += list(outside.values())
    reasons = [fb.lane_support(compile_setup(s)) for s in setups]
    kept = {i for i, r in enumerate(reasons) if r is not None}
    assert kept == {setups.index(outside["a controller model that differs"])}, reasons
    assert all(reasons[i].startswith("the vectorised loop") for i in kept), reasons
    mixed = setups + [paper(duration=0.5)] * 8
    vec, per_run = both(mixed)
    for got, want in zip(vec, per_run, strict=True):
        assert_same_metrics(got, want)


def test_a_runs_result_does_not_depend_on_its_block_mates():
    """Lanes never mix: a run alone (padded block), among others, or in a second, partial block
    gives the same metrics bit for bit, so batching (or resuming) never changes a table."""
    target = paper({"surface.angle_deg": 95.0}, duration=1.0)
    others = [paper({"surface.angle_deg": a}, duration=1.0) for a in np.linspace(80.0, 130.0, lanes.LANES)]
    probs = [compile_setup(s) for s in [target] + others]
    blocks, rest = fb.plan(probs)
    assert [len(b) for b in blocks] == [lanes.LANES, 1] and rest == []
    alone = rows([target])[0]
    first = rows([target] + others)[0]
    last = rows(others + [target])[-1]
    assert alone == first == last
    # a block mate with two force terms makes the block evaluate two per channel: the target's
    # second term is a zero row, which changes nothing
    base = paper(duration=1.0)
    two = replace(
        base,
        references=tr.References(
            tr.Sum((base.references.force, tr.Sinusoid(0.0, 0.5, 5.0, 0.2))), base.references.position
        ),
    )
    assert [fb.reference_terms([compile_setup(s)]) for s in (target, two)] == [1, 2]
    assert rows([two, target])[1] == alone


def test_a_batch_planned_as_it_is_compiled_gives_the_rows_of_one_planned_at_once():
    """Blocks start as soon as they are full while the rest of the batch compiles (two threads
    compile LANES x 2 set-ups at a time): with two block keys interleaved, the blocks of the
    first part run before the rest is planned and the short ones after it, and every run's row
    is the one of the batch planned in one piece (one thread) bit for bit."""
    n = 2 * lanes.LANES + 6
    setups = [paper({"controller.alpha": 4.0 + 0.01 * i}, duration=0.2 if i % 2 else 0.3) for i in range(n)]
    probs = [compile_setup(s) for s in setups]
    planner = fb.Planner()
    early, rest = planner.add(list(enumerate(probs))[: 2 * lanes.LANES])
    late, rest2 = planner.add(list(enumerate(probs))[2 * lanes.LANES :])
    short = planner.close()
    assert rest == rest2 == [] and late == [] and planner.close() == []
    assert [len(b) for b in early] == [lanes.LANES, lanes.LANES] and [len(b) for b in short] == [3, 3]
    assert sorted(i for b in early + short for i in b) == list(range(n))
    for blk in early + short:
        assert len({fb.block_key(probs[i])[2] for i in blk}) == 1  # one duration: one key a block
    assert sorted(map(sorted, early + short)) == sorted(map(sorted, fb.plan(probs)[0]))
    streamed, whole = rows(setups, threads=2), rows(setups, threads=1)
    assert streamed == whole
    assert {r.engine for r in run_fast_batch(setups[:3], threads=2)} == {"lanes"}


@pytest.mark.parametrize("threads", [1, 2])
def test_a_block_loop_that_does_not_load_sends_its_runs_to_the_per_run_loop(monkeypatch, threads):
    """A vectorised loop that fails to load (a compiler error, say) costs its blocks' runs the
    vector speed, not their records: they run in the per-run loop, one thread or several."""

    class Broken:
        signatures: list = []

        def __call__(self, *args):
            raise RuntimeError("the block loop failed to compile")

    setups = [paper({"controller.alpha": 4.0 + 0.01 * i}, duration=0.2) for i in range(3)]
    want = rows(setups, vectorize=False)
    monkeypatch.setattr(lanes, "run_block", Broken())
    records = run_fast_batch(setups, threads=threads)
    assert [r.engine for r in records] == ["compiled"] * 3
    assert rows(setups, threads=threads) == want


def test_run_lanes_rejects_an_empty_or_oversized_block():
    with pytest.raises(ValueError, match="a block takes 1 to"):
        fb.run_lanes([])
    prob = compile_setup(paper(duration=0.01))
    with pytest.raises(ValueError, match="a block takes 1 to"):
        fb.run_lanes([prob] * (lanes.LANES + 1))


@settings(max_examples=300, deadline=None)
@given(st.floats(min_value=-lanes.SINCOS_MAX_ARG, max_value=lanes.SINCOS_MAX_ARG, allow_nan=False))
def test_sincos_matches_the_library_to_round_off(x):
    s, c = lanes.sincos(x)
    assert abs(s - math.sin(x)) <= 4e-16 and abs(c - math.cos(x)) <= 4e-16


def test_sincos_at_the_quadrant_boundaries():
    for k in range(-8, 9):
        for x in (k * math.pi / 2, np.nextafter(k * math.pi / 4, np.inf), k * math.pi / 4):
            s, c = lanes.sincos(x)
            assert abs(s - math.sin(x)) <= 4e-16 and abs(c - math.cos(x)) <= 4e-16


def test_a_conditional_store_keeps_the_old_value_bit_for_bit():
    """The lanes' selects (lanes._set, lanes._max) take a kept value through keep_zero; where the
    condition is false the old value stays, bits and all: -0.0, quiet NaN payloads, infinities
    and subnormals included, whatever finite value keep_zero is made from."""
    from numba import njit

    @njit(error_model="numpy")
    def store(A, v, cond, source, use_max):
        nz = lanes.keep_zero(source)
        for i in range(A.size):
            if use_max:
                lanes._max(A, i, v, cond, nz)
            else:
                lanes._set(A, i, v, cond, nz)

    nan_payload = np.frombuffer(np.uint64(0x7FF8_0000_DEAD_BEEF).tobytes(), dtype=np.float64)[0]
    old = np.array([-0.0, 0.0, np.nan, nan_payload, -np.inf, np.inf, 5e-324, -2.5e-310, 1.0, -7.0])
    for use_max in (False, True):
        for source in (1e-3, -3.0, 0.0, 1e300):
            A = old.copy()
            store(A, 99.0, False, source, use_max)
            assert A.tobytes() == old.tobytes(), (use_max, source)
        A = old.copy()
        store(A, 99.0, True, 1e-3, use_max)  # _set stores v; _max only where it is larger
        expected = np.where(99.0 > old, 99.0, old) if use_max else np.full_like(old, 99.0)
        assert A.tobytes() == expected.tobytes(), use_max


def test_settle_cosine_is_the_one_degree_threshold_of_the_angle():
    c = lanes.settle_cosine()
    assert lanes.angle_deg(c) >= 1.0 > lanes.angle_deg(np.nextafter(c, np.inf))


def test_lanes_campaign_engine_gives_the_compiled_engines_rows():
    from adaptive_contact.batch import Criteria, run_batch

    variants = [
        {
            "simulation.mode": "sampled",
            "simulation.duration": 6.0,
            "surface.angle_deg": a,
            "estimates.normal_angle_deg": a - 15.0 + e,
            "contact.stiffness": k,
        }
        for a in (75.0, 105.0)
        for e in (0.0, 30.0)
        for k in (9e3, 1e4, 1.1e4)
    ]
    variants.append({"simulation.duration": 0.3})  # continuous mode: no compiled loop runs it
    criteria = Criteria(force_window_s=0.5)
    fast = run_batch("paper", variants, engine="compiled", workers=1, criteria=criteria).rows
    vec = run_batch("paper", variants, engine="lanes", workers=1, criteria=criteria).rows
    auto = run_batch("paper", variants, engine="auto", workers=1, criteria=criteria).rows
    assert {r["outcome"] for r in vec} >= {"converged", "contact_lost"}
    # The continuous run: refused by the compiled engines, run on the reference path by auto.
    assert fast[-1]["outcome"] == vec[-1]["outcome"] == "failed" and "SampledData" in vec[-1]["reason"]
    assert auto[-1]["outcome"] != "failed" and auto[-1]["mode"] == "continuous"
    assert auto[:-1] == vec[:-1]
    for a, b in zip(fast[:-1], vec[:-1], strict=True):
        assert (a["run_id"], a["outcome"], a["reason"]) == (b["run_id"], b["outcome"], b["reason"])
        for key in ("force_settling_time_s", "contact_lost_at_s", "duration_s"):
            assert a[key] == b[key], key
        for key in (
            "final_normal_angle_error_deg",
            "max_rel_force_error_window",
            "rms_force_error_last_2s_N",
        ):
            if a[key] is None or b[key] is None:  # not computed for this row (e.g. contact lost)
                assert a[key] is b[key], key
            else:
                assert abs(a[key] - b[key]) <= max(1e-9 * abs(a[key]), _floor(key)), key


def test_a_lanes_campaign_with_trajectories_is_refused(tmp_path):
    from adaptive_contact import campaign

    path = tmp_path / "c.toml"
    path.write_text(
        'base = "paper"\ntrajectory_stride = 10\n[[grid]]\nfield = "contact.stiffness"\nvalues = [1e4]\n'
    )
    with pytest.raises(campaign.CampaignError, match="keeps no trajectories"):
        campaign.run_campaign(path, tmp_path / "out", workers=1, engine="lanes")
    assert not (tmp_path / "out").exists()


# --- The 3-axis Cartesian robot (fast/lanes_cart.py) ---------------------------------------------
def cartesian(overrides=None, duration=2.0):
    raw = {"simulation.mode": "sampled", "simulation.duration": duration, **(overrides or {})}
    return ac.build(ac.load_scenario("cartesian3d", raw))


def test_cartesian_blocks_equal_the_per_run_loop():
    """Every per-lane input of the Cartesian loop in one block (and mu != 1 in a block of its own):
    surfaces, stiffness, masses, offset, gains, D, Gamma_n, torque limits, references, estimates."""
    variants = [
        {},
        {"surface.normal": [0.0, 0.3, -1.0], "estimates.normal": [0.2, 0.0, -1.0]},
        {"contact.stiffness": 3e3, "estimates.stiffness": 2e3},
        {"robot.masses": [1.0, 2.5, 0.7], "robot.offset": [0.1, -0.05, 0.02]},
        {"controller.alpha": 6.0, "controller.D": [60.0, 140.0, 90.0]},
        {"controller.Gamma_n": [5.0, 1.0, 0.5], "controller.Gamma": [4e-5, 2e-2]},
        {"actuators.tau_max": [30.0, 5.0, 40.0]},
        {"reference.force": {"type": "constant", "value": 6.0}, "fingertip.radius": 0.045},
        {
            "reference.position": {
                "type": "sinusoid",
                "offset": [0.49, 0.21, 0.14],
                "amplitude": [0.05, 0.0, 0.01],
                "omega": 2.0,
                "phase_deg": [0.0, 30.0, 90.0],
            }
        },
        {"estimates.delta_F": 0.3, "estimates.theta1": 0.01, "controller.epsilon": 0.8},
    ]
    power = [
        {"contact.exponent": 1.5, "controller.mu": 1.5, "contact.stiffness": k, "estimates.stiffness": k}
        for k in (3e3, 1e4, 1e5)
    ]
    setups = [cartesian(v) for v in variants + power]
    probs = [compile_setup(s) for s in setups]
    blocks, rest = fb.plan(probs)
    assert rest == [] and sorted(map(len, blocks)) == [len(power), len(variants)]
    assert {fb.block_key(p)[0] for p in probs} == {"cart"}
    records = run_fast_batch(setups)
    assert {r.engine for r in records} == {"lanes"}
    vec, per_run = both(setups)
    assert all(m["samples"] == 2001 for m in vec)
    for got, want in zip(vec, per_run, strict=True):
        assert got["outcome"].completed
        assert_same_metrics(got, want)
    assert vec[6]["max_abs_torque_Nm"] > 5.0  # the y axis asks for more than its limit


def test_cartesian_lanes_that_diverge_or_lose_contact_stop_as_the_per_run_loop_does():
    # D = 3000 N s/m is far beyond what the 1 kHz loop damps: the run blows up within 15 ms; k_s =
    # 1e8 bounces the tip off the surface, V's k_s dx^2 / 2 amplifying round-off: the metrics of
    # these two are not compared (see the planar test). A wrong delta_F(0) loses the contact too.
    setups = [
        cartesian({"controller.D": [3000.0, 3000.0, 3000.0]}, duration=1.0),
        cartesian({"contact.stiffness": 1e8}, duration=1.0),
        cartesian({"estimates.delta_F": 3.0}, duration=1.0),
        cartesian(duration=1.0),
    ]
    vec, per_run = both(setups)
    assert vec[0]["outcome"] == "diverged" and vec[0]["duration_s"] < 0.1
    assert all(vec[i]["contact_lost"] and vec[i]["outcome"] == "contact_lost" for i in (1, 2))
    assert vec[3]["outcome"].completed
    keys = ("outcome", "reason", "duration_s", "samples", "contact_lost_at_s")
    for i, (got, want) in enumerate(zip(vec, per_run, strict=True)):
        if i < 2:
            assert [got[k] for k in keys] == [want[k] for k in keys]
        else:
            assert_same_metrics(got, want)


def test_every_period_loop_compiles_under_a_name_of_its_own():
    """Every period loop has a name of its own, and is inlined into its cached entry point:
    called, it would be compiled twice (on its own, and linked into the entry point's module),
    the compiling process running one copy and the processes that load the cache the other,
    with other round-off (docs/performance.md, "Compilation and the on-disk cache")."""
    from adaptive_contact.fast import lanes_full_cart

    loops = [
        lanes._run,
        lanes._run_pow,
        fb.lanes_cart._run,
        fb.lanes_cart._run_pow,
        fb.lanes_full._run,
        fb.lanes_full._run_pow,
        lanes_full_cart._run_pow,
    ]
    assert [f.targetoptions.get("inline") for f in loops] == ["always"] * len(loops)
    names = {(f.py_func.__module__, f.py_func.__qualname__) for f in loops}
    assert len(names) == len(loops)


def test_a_cartesian_robot_of_other_than_three_axes_is_told_why():
    cases = {
        "planar arm and the 3-axis Cartesian robot only": ac.build(
            ac.load_scenario(
                "paper",
                {
                    "simulation.mode": "sampled",
                    "simulation.duration": 0.5,
                    "robot": {"type": "cartesian", "masses": [1.0, 1.0], "offset": [0.3, 0.1]},
                },
            )
        ),
    }
    for what, setup in cases.items():
        reason = fb.lane_support(compile_setup(setup))
        assert reason is not None and what in reason, (what, reason)


@pytest.mark.parametrize("loop", ["plain", "cart", "full", "full_cart"])
def test_a_blocks_results_do_not_depend_on_what_its_ring_held(loop):
    """A block's metrics ring is not set before it runs (a lane writes a ring row before the
    metrics read it, and they read only the rows written): NaN, huge numbers or zeros there
    give the same results bit for bit, for a lane that stops before the ring wraps and for
    lanes that run on past it."""
    make = cartesian if loop in ("cart", "full_cart") else paper
    extra = {"sensors.force.noise_std": 0.2} if loop.startswith("full") else {}
    stops = {"controller.D": [3000.0] * 3} if make is cartesian else {"contact.stiffness": 1e8}  # diverge
    setups = [make({**extra, **stops}, duration=2.5), make(extra, duration=2.5)]
    probs = [compile_setup(s) for s in setups]
    blocks, rest = fb.plan(probs)
    assert blocks == [[0, 1]] and rest == [] and fb.block_key(probs[0])[0] == loop
    key = fb.block_key(probs[0])
    rows_before = {
        "plain": lanes.N_ROWS,
        "cart": fb.lanes_cart.N_ROWS,
        "full": fb.lanes_full.N_ROWS,
        "full_cart": fb.lanes_full_cart.N_ROWS,
    }[loop]
    ring = slice(rows_before * lanes.LANES, (rows_before + key[4] * 5) * lanes.LANES)
    results = []
    for fill in (0.0, np.nan, 1e300):
        arrays = fb.block_arrays(probs)
        Z = arrays[0] if loop.startswith("full") else arrays
        Z[ring] = fill
        ran = fb.run_lanes(probs, arrays)
        results.append([(m.tobytes(), i.tobytes()) for m, i in ran])
    assert results[0] == results[1] == results[2]
    samples = [int(info[L.I_SAMPLES]) for _, info in ran]
    assert samples[0] < key[4] < samples[1]  # one lane stopped before the ring wrapped, one after


def test_a_contact_theta_beyond_the_floats_range_is_inf_as_in_the_loops():
    """k_s^(-1/mu) overflows for a soft contact with a small exponent: the block holds inf (as
    numpy's and the compiled loops' pow give), not an error."""
    setup = paper(duration=0.01)
    soft = replace(setup.plant.contact, stiffness=1e-6, exponent=0.01)
    prob = compile_setup(replace(setup, plant=replace(setup.plant, contact=soft)))
    Z = fb.block_arrays([prob])
    assert Z[(lanes.P_RADIUS + 2) * lanes.LANES] == np.inf
