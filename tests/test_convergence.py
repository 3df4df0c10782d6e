"""The sampled-data loop against the continuous-time run, and the projection onto S in every loop.

1. Convergence order. The sampled-data loop holds the torque over each control period T (zero-order
   hold) and steps the adaptive laws by forward Euler; the analytic plant is integrated by RK4
   (fourth order). Its deviation from the continuous-time run (DOP853, rtol 1e-9) is therefore
   first order in T. Measured on the paper's scenario over its first second, at every sample time
   of each rate, 250 Hz .. 4 kHz (the maxima are in the contact transient: f at t = 12..36 ms,
   q at 45 ms, n_hat at 0.27 s):

   ======  ===============  ================  ================  ====================
   rate    max |df| (N)     max |dq| (rad)    max |dn_hat|      local order f, q, n
   ======  ===============  ================  ================  ====================
   250     0.4045           1.962e-3          5.633e-3
   500     0.1723           9.658e-4          2.788e-3          1.23, 1.02, 1.01
   1000    0.0831           4.791e-4          1.388e-3          1.05, 1.01, 1.01
   2000    0.0407           2.385e-4          6.925e-4          1.03, 1.01, 1.00
   4000    0.0201           1.190e-4          3.459e-4          1.02, 1.00, 1.00
   ======  ===============  ================  ================  ====================

   Fitted log-log slopes: 1.074 (force), 1.010 (joint positions), 1.006 (normal estimate).

2. Projection (eqs (26)-(27)), in two cases where the update law drives n_hat onto the boundary of
   S = {n0^T n >= epsilon}: n_hat(0) on the boundary with the update pointing out of S, and n_hat(0)
   inside S with an Euler step crossing the boundary. Both projections (of the rate on the
   boundary, and of the Euler step back onto S) act in the readable controller, the per-run
   compiled loop (fast/loop.py, through controller/law.py) and the vectorised lanes loop
   (fast/lanes.py, through the generated fast/_planar.py), and the three agree.
"""

from __future__ import annotations

import numpy as np
import pytest

import adaptive_contact as ac
from adaptive_contact.fast import run_fast

# --- 1. convergence order of the sampled-data loop ----------------------------------------------
RATES = (250.0, 500.0, 1000.0, 2000.0, 4000.0)
OUTPUT_DT = 1.0 / 4000.0  # the continuous run's output grid contains every sampled grid
DURATION = 1.0  # s: the deviations peak in the first 0.1 s; 1 s keeps the runs near 4 s


@pytest.fixture(scope="module")
def deviations():
    """{series: [max |sampled - continuous| over the rate's own sample times, per rate]}."""
    setup = ac.build(ac.load_scenario("paper", {"simulation.duration": DURATION}))
    cont = setup.simulate(ac.ContinuousTime(output_dt=OUTPUT_DT))
    assert cont.completed, cont.stop_reason
    out: dict[str, list[float]] = {"f": [], "q": [], "n_hat": []}
    for rate in RATES:
        samp = setup.simulate(ac.SampledData(rate))
        assert samp.completed, samp.stop_reason
        idx = np.rint(samp.t / OUTPUT_DT).astype(int)
        np.testing.assert_allclose(cont.t[idx], samp.t, rtol=0, atol=1e-12)  # common times
        assert samp.t.size == round(DURATION * rate) + 1
        for key in out:
            out[key].append(float(np.max(np.abs(getattr(samp, key) - getattr(cont, key)[idx]))))
    return {k: np.array(v) for k, v in out.items()}


def order(errors) -> float:
    """Least-squares slope of log(error) against log(T)."""
    return float(np.polyfit(np.log(1.0 / np.array(RATES)), np.log(errors), 1)[0])


@pytest.mark.parametrize("key", ["f", "q", "n_hat"])
def test_sampled_data_deviation_is_first_order_in_the_period(deviations, key):
    """max |x_s(t_k) - x_c(t_k)| falls as O(T) from 250 Hz to 4 kHz: ZOH torque and Euler-stepped
    adaptation are first order (measured slopes 1.07, 1.01, 1.01 for f, q, n_hat)."""
    err = deviations[key]
    assert np.all(np.diff(err) < 0), err  # every halving of T reduces the deviation
    slope = order(err)
    assert 0.8 <= slope <= 1.2, (slope, err)
    local = np.diff(np.log(err)) / np.diff(np.log(1.0 / np.array(RATES)))
    assert np.all((local > 0.8) & (local < 1.3)), local  # first order at every step, not on average


def test_sampled_data_deviation_is_small_at_4khz(deviations):
    """The deviations are errors, not different runs: at 4 kHz the force is within 0.03 N of the
    continuous run (f_d = 9 + 3 cos t is 10.6..12 N here) and the joints within 2e-4 rad
    (measured 0.020 N, 1.2e-4 rad)."""
    assert deviations["f"][-1] < 0.03
    assert deviations["q"][-1] < 2e-4


# --- 2. the projection onto S, in the readable path and both compiled loops ---------------------
BOUNDARY_DURATION = 0.5  # s: both cases are on the boundary until t = 0.15..0.2 s, then inside S
BOUNDARY_CASES = {
    # n_hat(0) = n0 = [0.9, 0] and epsilon = n0^T n0: n_hat(0) on the boundary of S and the update
    # pointing out of it from t = 0 (the true normal has n0^T n_s = 0.869 >= 0.81: it is in S).
    # Exercises the rate projection (law.project_rate_into) on the boundary.
    "starts_on_boundary": {
        "estimates.normal_angle_deg": None,
        "estimates.normal": [0.9, 0.0],
        "controller.epsilon": 0.9 * 0.9,
    },
    # The paper's n_hat(0) = [1, 0] with S = {n_x >= 0.95} (n_s has n_x = sin 105 deg = 0.966): the
    # estimate starts inside S and an Euler step crosses the boundary at t = 9 ms. Exercises the
    # projection of the step back onto S (law.project_estimate_into), then the rate projection.
    "reaches_boundary": {"controller.epsilon": 0.95},
}


def boundary_setup(case: str, epsilon: float | None = None):
    """The case's set-up; ``epsilon`` replaces its epsilon (a larger S) when given."""
    overrides = {"simulation.duration": BOUNDARY_DURATION, **BOUNDARY_CASES[case]}
    if epsilon is not None:
        overrides["controller.epsilon"] = epsilon
    return ac.build(ac.load_scenario("paper", overrides))


def margin(setup, result) -> np.ndarray:
    """n0^T n_hat(t_k) - epsilon: >= 0 in S, 0 on its boundary."""
    return result.n_hat @ setup.initial.controller.n0 - setup.controller.gains.epsilon


@pytest.fixture(scope="module", params=list(BOUNDARY_CASES))
def boundary(request):
    """(case, set-up, readable run at 1 kHz)."""
    setup = boundary_setup(request.param)
    return request.param, setup, setup.simulate(ac.SampledData(1000.0))


@pytest.fixture(scope="module")
def boundary_compiled(boundary, compiled_loop):
    """The same case in the per-run compiled loop (fast/loop.py)."""
    return run_fast(boundary[1], ac.SampledData(1000.0))


@pytest.mark.parametrize("case", list(BOUNDARY_CASES))
def test_unprojected_update_leaves_s(case):
    """The same run with S made larger (epsilon 0.5): the estimate goes where the case's S does not
    allow (measured min n0^T n_hat 0.703 vs epsilon 0.81, 0.844 vs 0.95), so the projection has
    work to do."""
    setup = boundary_setup(case, epsilon=0.5)
    r = setup.simulate(ac.SampledData(1000.0))
    assert r.completed, r.stop_reason
    assert np.min(r.n_hat @ setup.initial.controller.n0) < BOUNDARY_CASES[case]["controller.epsilon"] - 0.05


@pytest.mark.parametrize("which", ["readable", "compiled"])
def test_projection_keeps_n_hat_in_s_on_its_boundary(request, boundary, which):
    """n_hat stays in S at every sample and slides along its boundary (n0^T n_hat = epsilon to
    1e-12) while the update points outward (measured: 153 samples from t = 0, 188 from t = 9 ms),
    then leaves it for the inside of S."""
    case, setup, r = boundary
    if which == "compiled":
        r = request.getfixturevalue("boundary_compiled")
    assert r.completed, r.stop_reason
    a = margin(setup, r)
    assert np.all(a >= -1e-12), a.min()
    on = np.abs(a) <= 1e-12
    assert on.sum() >= 100, on.sum()
    assert on[0] == (case == "starts_on_boundary")  # on it from the start, or reached from inside
    first = int(np.argmax(on))
    assert on[first : first + on.sum()].all()  # one stretch, not scattered hits
    assert not on[-100:].any()  # and then back inside S
    assert np.ptp(r.n_hat[on, 1]) > 1e-2  # it moved along the boundary, it was not stuck


def test_projection_agrees_between_readable_compiled_and_lanes(boundary, boundary_compiled):
    """The three loops project alike: same n_hat series (readable vs per-run compiled loop) and the
    same final normal-angle error (all three; the lanes loop gives metrics only); and that error is
    not the unprojected run's (measured 8.55 vs 8.22 deg, 8.73 vs 8.41 deg), so the lanes loop's
    projection acted too."""
    case, setup, readable = boundary
    np.testing.assert_allclose(boundary_compiled.n_hat, readable.n_hat, rtol=0, atol=1e-9)
    ref = ac.compute_metrics(readable)["final_normal_angle_error_deg"]
    fast = ac.compute_metrics(boundary_compiled)["final_normal_angle_error_deg"]
    assert fast == pytest.approx(ref, rel=1e-9)
    records = ac.run([setup] * 2, ac.SampledData(1000.0), engine="lanes", record=False)
    assert [rec.engine for rec in records] == ["lanes", "lanes"]  # not the per-run fallback
    for rec in records:
        assert rec.metrics["final_normal_angle_error_deg"] == pytest.approx(ref, rel=1e-9)
    loose = ac.run(boundary_setup(case, epsilon=0.5), ac.SampledData(1000.0), engine="lanes", record=False)
    assert loose.engine == "lanes"
    assert abs(loose.metrics["final_normal_angle_error_deg"] - ref) > 0.01 * ref
