"""The vectorised loop beyond the plain case (adaptive_contact.fast.lanes_full) against the
per-run compiled loop: sensors, the supervisor, contact events, jitter, delay lines and every
reference kind, metric by metric (the tolerances of tests/test_lanes.py: 1e-9 relative with
floors; outcomes, sample counts, status counts and settling times equal)."""

from __future__ import annotations

import numpy as np
import pytest

import adaptive_contact as ac
from adaptive_contact.fast import blocks as fb
from adaptive_contact.fast import compile_setup, lanes, lanes_full, run_fast_batch
from test_lanes import assert_same_metrics, paper
from test_lanes import rows as _rows

pytestmark = pytest.mark.usefixtures("compiled_loop")

PLANAR = (
    "contact-break",
    "nan-burst",
    "noisy-sensor",
    "rotating-surface",
    "stiffness-jump",
    "stiffness-rise",
)


def rows(setups, **kw):
    return _rows(setups, **kw)


def both(setups):
    """(the lanes engine's rows, the per-run loop's), every covered set-up checked to have run in
    a block (a block that raised would have gone to the per-run loop)."""
    records = run_fast_batch(setups)
    covered = [fb.lane_support(compile_setup(s)) is None for s in setups]
    engines = [r.engine for r in records]
    assert all(e == "lanes" for e, c in zip(engines, covered, strict=True) if c), engines
    vec = [{**r.metrics, "outcome": r.outcome, "reason": r.reason} for r in records]
    return vec, _rows(setups, vectorize=False)


def _blocks(setups):
    probs = [compile_setup(s) for s in setups]
    return fb.plan(probs), probs


def test_every_shipped_planar_scenario_runs_in_the_lanes_and_equals_the_per_run_loop():
    setups = [ac.build(ac.load_scenario(n, {"simulation.mode": "sampled"})) for n in PLANAR]
    (blocks, rest), probs = _blocks(setups)
    assert rest == [] and all(fb.block_key(probs[b[0]])[0] == "full" for b in blocks)
    vec, per_run = both(setups)
    for name, got, want in zip(PLANAR, vec, per_run, strict=True):
        assert got["samples"] == 10001, name
        assert_same_metrics(got, want)
    counts = dict(zip(PLANAR, (m["status_counts"] for m in vec), strict=True))
    assert counts["contact-break"].get("approach", 0) > 0 and counts["contact-break"].get("reengage", 0) > 0
    assert counts["nan-burst"].get("hold_invalid", 0) == 20


FAULTS = [
    {"sensors.force.noise_std": 0.3, "sensors.seed": 4},
    {"sensors.force.bias": 0.4},
    {"sensors.force.spike_prob": 0.02, "sensors.force.spike_magnitude": 3.0, "sensors.seed": 2},
    {"sensors.force.resolution": 0.05},
    {"sensors.force.dropout_prob": 0.01, "sensors.seed": 9, "safety.max_invalid": 5},
    {
        "sensors.force.nan_bursts": [[0.3, 8], [1.1, 60]],
        "safety.max_invalid": 40,
        "safety.recover_samples": 5,
    },
    {"sensors.encoder.resolution": 1e-4},
    {"sensors.encoder.velocity_noise_std": 0.01, "sensors.seed": 5},
    {"safety.force_filter_hz": 20.0, "sensors.force.noise_std": 0.2},
    {"safety.tau_max": 4.0},
    {"safety.tau_max": 4.0, "safety.anti_windup": False},
    {"safety.leakage": 0.5, "estimates.stiffness": 2e4},
    {
        "surface.events": [{"type": "shift", "start": 0.6, "duration": 0.3, "distance": 0.004}],
        "safety.blend_time": 0.02,
    },
    {"surface.events": [{"type": "rotation", "start": 0.2, "duration": 1.0, "rate_deg_s": -8.0}]},
    {
        "surface.events": [
            {"type": "rotation", "start": 0.1, "duration": 0.5, "rate_deg_s": 6.0, "pivot": [0.5, 0.3]}
        ]
    },
    {
        "surface.events": [
            {"type": "stiffness", "time": 0.4, "stiffness": 3e3},
            {"type": "stiffness", "time": 1.2, "stiffness": 2e4},
        ]
    },
    {"actuators.tau_max": 5.0, "sensors.force.noise_std": 0.1},
    {"safety.supervise_contact": False, "sensors.force.noise_std": 0.1},
]


def test_a_block_whose_lanes_all_have_different_faults_equals_the_per_run_loop():
    base = {"safety.max_invalid": 50}
    setups = [paper({**base, **f}, duration=2.0) for f in FAULTS]
    setups.append(paper(duration=2.0))  # the plain case, in the same block
    setups[-1] = paper({"sensors.force.bias": 0.0}, duration=2.0)
    (blocks, rest), probs = _blocks(setups)
    assert rest == [] and len(blocks) == 1 and len(blocks[0]) == len(setups)
    vec, per_run = both(setups)
    for f, got, want in zip(FAULTS + [{}], vec, per_run, strict=True):
        assert got["outcome"] == want["outcome"], f
        assert_same_metrics(got, want)
    # the faults did what they say
    statuses = [m["status_counts"] for m in vec]
    assert statuses[FAULTS.index({"safety.tau_max": 4.0})].get("saturated", 0) > 0
    assert statuses[4].get("hold_invalid", 0) > 0
    # 68 NaN readings: held, then a fault after 40 in a row, cleared 5 valid readings later
    assert statuses[5]["hold_invalid"] == 8 + 39 and statuses[5]["fault"] == 60 - 39 + 4


@pytest.mark.parametrize("delay", [1, 4, 9])
def test_delay_lines_equal_the_per_run_loop(delay):
    # a soft contact (3e3 N/m), which keeps these delays inside the sampled loop's stability
    # limit: an unstable run amplifies round-off, and two implementations part ways
    soft = {"contact.stiffness": 3e3, "estimates.stiffness": 3e3, "sensors.force.delay_samples": delay}
    setups = [
        paper({**soft, "sensors.force.noise_std": s, "sensors.seed": i}, duration=1.5)
        for i, s in enumerate((0.0, 0.1, 0.4))
    ]
    (blocks, rest), _ = _blocks(setups)
    assert rest == [] and len(blocks) == 1
    vec, per_run = both(setups)
    for got, want in zip(vec, per_run, strict=True):
        assert_same_metrics(got, want)


def test_jittered_lanes_keep_their_own_clocks():
    setups = [
        paper({"simulation.jitter": j, "simulation.seed": s, "sensors.force.noise_std": 0.1}, duration=1.3)
        for j, s in ((0.05, 1), (0.2, 2), (0.4, 3), (0.4, 4))
    ]
    setups.append(paper({"simulation.jitter": 0.3, "simulation.duration": 0.9}, duration=0.9))
    # (a clock that the pre-pass's draws put an ulp off the per-run loop's within 0.12 s, had
    # the pre-pass taken the lane loop's fused multiply-adds)
    setups.append(
        paper({"simulation.jitter": 0.2, "simulation.seed": 3, "sensors.force.noise_std": 0.1}, 1.5)
    )
    (blocks, rest), _ = _blocks(setups)
    assert rest == []
    vec, per_run = both(setups)
    assert len({m["samples"] for m in vec}) > 2  # the clocks drift apart: different sample counts
    for got, want in zip(vec, per_run, strict=True):
        assert_same_metrics(got, want)


def test_minimum_jerk_and_piecewise_references_equal_the_per_run_loop_and_the_reference_path():
    refs = [
        {"reference.force": {"type": "min_jerk", "start": 4.0, "end": 9.0, "duration": 0.6, "t0": 0.2}},
        {
            "reference.force": {
                "type": "piecewise_linear",
                "times": [0.0, 0.5, 1.0, 1.4],
                "values": [4.0, 8.0, 8.0, 6.0],
            }
        },
        {
            "reference.position": {
                "type": "piecewise_linear",
                "times": [0.2, 0.9, 1.6],
                "values": [[0.54, 0.30], [0.56, 0.31], [0.55, 0.33]],
            }
        },
    ]
    setups = [paper({**r, "sensors.force.noise_std": 0.05}, duration=1.8) for r in refs]
    (blocks, rest), probs = _blocks(setups)
    assert rest == [] and len(blocks) == 3  # each its own references: a block each
    vec, per_run = both(setups)
    for got, want in zip(vec, per_run, strict=True):
        assert_same_metrics(got, want)
    # the per-run loop's piecewise reference is the readable one's, sample by sample
    setup = paper(refs[1], duration=1.8)
    fast = ac.run(setup, engine="compiled").result
    slow = ac.run(setup, engine="reference").result
    assert np.array_equal(fast.f_d, slow.f_d)
    assert np.max(np.abs(fast.f - slow.f)) < 1e-9


MU_FAULTS = [
    {"sensors.force.noise_std": 0.2, "sensors.seed": 3},
    {"sensors.force.delay_samples": 2, "safety.force_filter_hz": 25.0},
    {"safety.tau_max": 4.0, "sensors.force.bias": 0.3},
    {
        "surface.events": [
            {"type": "stiffness", "time": 0.3, "stiffness": 3e3},
            {"type": "stiffness", "time": 0.8, "stiffness": 2e4},
        ],
        "safety.blend_time": 0.02,
    },
    {"surface.events": [{"type": "rotation", "start": 0.2, "duration": 0.6, "rate_deg_s": -6.0}]},
    {"simulation.jitter": 0.1, "simulation.seed": 4, "sensors.force.noise_std": 0.05},
]


@pytest.mark.parametrize("mu", [1.5, 0.8])
def test_a_force_law_exponent_beyond_one_runs_in_the_lanes_with_every_fault(mu):
    """mu != 1 in the plant's contact and in the law, with sensors, the supervisor, events and
    jitter: one block of lanes_full's pow loop, equal to the per-run loop."""
    law_mu = {"contact.exponent": mu, "controller.mu": mu}
    setups = [paper({**law_mu, **f}, duration=1.2) for f in MU_FAULTS]
    setups.append(paper({**law_mu, "sensors.force.noise_std": 0.1, "sensors.seed": 7}, duration=1.2))
    (blocks, rest), probs = _blocks(setups)
    assert rest == [] and all(fb.block_key(probs[b[0]])[-1] is True for b in blocks)
    assert {fb.block_key(probs[b[0]])[0] for b in blocks} == {"full"}
    vec, per_run = both(setups)
    for f, got, want in zip(MU_FAULTS + [{}], vec, per_run, strict=True):
        assert got["outcome"] == want["outcome"], f
        assert got["samples"] == want["samples"] > 1000, f
        assert_same_metrics(got, want)
    # the exponent matters: the same set-up with mu = 1 ends elsewhere
    plain = rows([paper({"sensors.force.noise_std": 0.2, "sensors.seed": 3}, duration=1.2)])[0]
    assert abs(plain["V_initial"] - vec[0]["V_initial"]) > 1e-2 * plain["V_initial"]


def cart(overrides=None, duration=1.5):
    raw = {"simulation.mode": "sampled", "simulation.duration": duration, **(overrides or {})}
    return ac.build(ac.load_scenario("cartesian3d", raw))


CART_FAULTS = [
    {"sensors.force.noise_std": 0.3, "sensors.seed": 4},
    {"sensors.force.bias": 0.4, "sensors.force.resolution": 0.05},
    {"sensors.force.spike_prob": 0.02, "sensors.force.spike_magnitude": 3.0, "sensors.seed": 2},
    {"sensors.force.dropout_prob": 0.01, "sensors.seed": 9, "safety.max_invalid": 5},
    {
        "sensors.force.nan_bursts": [[0.3, 8], [0.9, 60]],
        "safety.max_invalid": 40,
        "safety.recover_samples": 5,
    },
    {"sensors.encoder.resolution": 1e-4, "sensors.encoder.velocity_noise_std": 0.01, "sensors.seed": 5},
    {"safety.force_filter_hz": 20.0, "sensors.force.noise_std": 0.2, "sensors.force.delay_samples": 3},
    {"safety.tau_max": 12.0},
    {"safety.tau_max": 12.0, "safety.anti_windup": False},
    {"safety.leakage": 0.5, "estimates.stiffness": 2e4},
    {"surface.events": [{"type": "shift", "start": 0.4, "duration": 0.3, "distance": 0.004}]},
    {
        "surface.events": [
            {"type": "rotation", "start": 0.2, "duration": 0.8, "rate_deg_s": -8.0, "axis": [1, 0.5, 0]}
        ]
    },
    {
        "surface.events": [
            {
                "type": "rotation",
                "start": 0.1,
                "duration": 0.5,
                "rate_deg_s": 6.0,
                "axis": [0, 1, 0.2],
                "pivot": [0.5, 0.2, 0.12],
            }
        ]
    },
    {
        "surface.events": [
            {"type": "stiffness", "time": 0.4, "stiffness": 3e3},
            {"type": "stiffness", "time": 0.9, "stiffness": 2e4},
        ]
    },
    {"actuators.tau_max": 14.0, "sensors.force.noise_std": 0.1},
    {"safety.supervise_contact": False, "sensors.force.noise_std": 0.1},
]


def test_the_cartesian_robot_beyond_the_plain_case_runs_in_the_lanes_and_equals_the_per_run_loop():
    """Every fault of the planar arm's block on the 3-axis Cartesian robot: one block of
    lanes_full_cart's loop, lane by lane equal to the per-run loop."""
    setups = [cart({"safety.max_invalid": 50, **f}) for f in CART_FAULTS]
    (blocks, rest), probs = _blocks(setups)
    assert rest == [] and blocks == [[i for i in range(len(setups)) if i != 6], [6]]  # (6: the delay line)
    assert fb.block_key(probs[0])[0] == "full_cart"
    vec, per_run = both(setups)
    for f, got, want in zip(CART_FAULTS, vec, per_run, strict=True):
        assert got["outcome"] == want["outcome"], f
        assert got["samples"] == want["samples"] == 1501, f
        assert_same_metrics(got, want)
    statuses = [m["status_counts"] for m in vec]
    assert statuses[CART_FAULTS.index({"safety.tau_max": 12.0})].get("saturated", 0) > 0
    assert statuses[4]["hold_invalid"] > 0 and statuses[4]["fault"] > 0


def test_the_cartesian_robot_with_jitter_references_and_mu_runs_in_the_lanes():
    setups = [
        cart({"simulation.jitter": 0.2, "simulation.seed": 3, "sensors.force.noise_std": 0.1}),
        cart(
            {
                "sensors.force.noise_std": 0.05,
                "reference.force": {"type": "min_jerk", "start": 4.0, "end": 9.0, "duration": 0.8},
                "reference.position": {
                    "type": "piecewise_linear",
                    "times": [0.2, 0.9],
                    "values": [[0.49, 0.21, 0.14], [0.51, 0.22, 0.14]],
                },
            }
        ),
        cart({"contact.exponent": 1.5, "controller.mu": 1.5, "sensors.force.noise_std": 0.1}),
        cart(
            {
                "contact.exponent": 1.5,
                "controller.mu": 1.5,
                "surface.events": [{"type": "stiffness", "time": 0.5, "stiffness": 2e4}],
                "safety.force_filter_hz": 30.0,
            }
        ),
    ]
    probs = [compile_setup(s) for s in setups]
    assert all(fb.lane_support(p) is None for p in probs)
    assert [fb.block_key(p)[0] for p in probs] == ["full_cart"] * 4
    assert {fb.block_key(p)[-1] for p in probs} == {True}  # (one loop, with pow, for every mu)
    vec, per_run = both(setups)
    for got, want in zip(vec, per_run, strict=True):
        assert got["outcome"] == want["outcome"]
        assert_same_metrics(got, want)


def test_what_stays_outside_the_lanes_is_told_why():
    cases = {
        "2 rotation events at most": paper(
            {
                "surface.events": [
                    {"type": "rotation", "start": s, "duration": 0.1, "rate_deg_s": 1.0}
                    for s in (0.1, 0.2, 0.3)
                ]
            },
            0.5,
        ),
    }
    for what, setup in cases.items():
        reason = fb.lane_support(compile_setup(setup))
        assert reason is not None and what in reason, (what, reason)
    vec, per_run = both(list(cases.values()))
    for got, want in zip(vec, per_run, strict=True):
        assert_same_metrics(got, want)


def test_a_sensed_runs_result_does_not_depend_on_its_block_mates():
    target = paper(
        {"sensors.force.noise_std": 0.2, "sensors.seed": 11, "safety.force_filter_hz": 30.0}, duration=1.0
    )
    others = [
        paper({"sensors.force.noise_std": 0.2, "sensors.seed": s}, duration=1.0) for s in range(lanes.LANES)
    ]
    alone = rows([target])[0]
    first = rows([target] + others)[0]
    last = rows(others + [target])[-1]
    assert alone == first == last
    # a block mate with contact events makes the block run its surface passes: the target's
    # surface, where no event applies, is the fixed one all the same
    rotating = paper(
        {
            "sensors.force.noise_std": 0.2,
            "surface.events": [{"type": "rotation", "start": 0.3, "duration": 0.4, "rate_deg_s": 5.0}],
        },
        duration=1.0,
    )
    blocks, rest = fb.plan([compile_setup(s) for s in (rotating, target)])
    assert blocks == [[0, 1]] and rest == []
    assert rows([rotating, target])[1] == alone


def test_the_block_layout_keeps_the_full_rows_before_the_rings():
    assert lanes_full.N_ROWS > lanes.N_ROWS
    Z, S, FR, PR, scr = fb.full_arrays([compile_setup(paper({"sensors.force.delay_samples": 2}, 0.2))])
    window = fb.block_key(compile_setup(paper(duration=0.2)))[4]
    assert Z.size == (lanes_full.N_ROWS + window * 5 + 3) * lanes.LANES


def test_a_lane_that_stops_leaves_its_block_mates_references_running():
    """Lanes without jitter share their references, evaluated once per period: a lane that
    stops early (here singular at t = 0) keeps its clock, and the others' references go on."""
    from dataclasses import replace

    over = {"sensors.force.noise_std": 0.1, "reference.force.omega": 3.0}
    base = paper(over, duration=1.0)
    # the plain controller (paper + noise has no [safety]) stops at a singular J
    stretched = replace(base, initial=replace(base.initial, q=np.array([0.7, 0.0])))
    setups = [stretched, base, base]
    _, per_run = both(setups[1:])
    vec_all = rows(setups)
    assert vec_all[0]["outcome"] == "failed"
    # (frozen references would be off by far more than round-off; a lane stopped at its first
    # sample does move its block mates by round-off, 1e-14 relative: see docs/performance.md)
    for got, want in zip(vec_all[1:], per_run, strict=True):
        assert_same_metrics(got, want)


def test_the_prepass_draws_are_the_sensor_models_numbers_bit_for_bit():
    """The draws, made lane by lane in vector instructions, are plants.sensors' (the readable
    path's and the per-run loop's): noise, spikes, dropouts and velocity noise, each lane its
    own seed, one lane without sensors."""
    from adaptive_contact.plants import sensors as sn

    lanes_of = [
        {"sensors.force.noise_std": 0.3, "sensors.seed": 4},
        {"sensors.force.spike_prob": 0.3, "sensors.force.spike_magnitude": 3.0, "sensors.seed": 2},
        {"sensors.force.dropout_prob": 0.4, "sensors.seed": 9},
        {"sensors.encoder.velocity_noise_std": 0.01, "sensors.force.noise_std": 0.1, "sensors.seed": 5},
        {"safety.tau_max": 4.0},
    ]
    probs = [compile_setup(paper(o, duration=0.1)) for o in lanes_of]
    Z, S, FR, PR, scr = fb.full_arrays(probs)
    F = lanes_full
    L = lanes.LANES
    hits = np.zeros(2)
    for k in range(12):
        F.prepass(Z, S, FR, PR, scr, k, 1e-3, 0.1, True, 2, F.F_SENSED, F.F_DNF, F.F_T, F.F_H, F.F_REF)
        draws = Z[F.F_DNF * L : (F.F_DNF + 5) * L].reshape(5, L)[:, : len(lanes_of)]
        noise = [0.3 * sn.normal_draw(4, k, 0), 0.0, 0.0, 0.1 * sn.normal_draw(5, k, 0), 0.0]
        assert draws[0].tolist() == noise
        spike = 3.0 * (1.0 if sn.uniform_draw(2, k, sn.UNIFORM_SPIKE_SIGN) < 0.5 else -1.0)
        spike = spike if sn.uniform_draw(2, k, sn.UNIFORM_SPIKE) < 0.3 else 0.0
        assert draws[1].tolist() == [0.0, spike, 0.0, 0.0, 0.0]
        dropped = 1.0 if sn.uniform_draw(9, k, sn.UNIFORM_DROPOUT) < 0.4 else 0.0
        assert draws[2].tolist() == [0.0, 0.0, dropped, 0.0, 0.0]
        velocity = [0.01 * sn.normal_draw(5, k, sn.NORMAL_VELOCITY + i) for i in range(2)]
        assert draws[3:, 3].tolist() == velocity and not draws[3:, [0, 1, 2, 4]].any()
        hits += [spike != 0.0, dropped]
    assert hits.min() > 0  # spikes and dropouts were drawn
