"""The classic force controllers beside the adaptive one (adaptive_contact.controller.baselines)."""

import numpy as np
import pytest

from adaptive_contact import SampledData, build, load_scenario, run
from adaptive_contact.controller.baselines import BaselineController, FrozenController
from adaptive_contact.errors import ScenarioError

# the compiled loops, loaded (or compiled once, under the suite's lock) before this module's runs
pytestmark = pytest.mark.usefixtures("compiled_loop")

SAMPLED = {"simulation.mode": "sampled", "simulation.duration": 3.0}


def setup_of(kind, normal="estimate", **extra):
    return build(
        load_scenario(
            "paper", {**SAMPLED, "controller.type": kind, "controller.assumed_normal": normal, **extra}
        )
    )


@pytest.mark.parametrize("kind", ["hybrid", "parallel", "impedance"])
def test_a_baseline_runs_on_the_reference_engine_and_has_no_lyapunov_function(kind):
    setup = setup_of(kind)
    assert isinstance(setup.controller, BaselineController)
    record = run(setup, SampledData(1000.0), engine="auto")
    assert record.engine == "reference" and record.outcome.completed, record.reason
    m = record.metrics
    assert m["V_non_increasing"] is None and np.all(np.isnan(record.result.V))
    assert not m["contact_lost"] and m["finite_series"]
    refused = run(setup, SampledData(1000.0), engine="compiled")
    assert refused.outcome == "failed" and "BaselineController" in refused.reason


def test_a_baseline_holds_the_normal_it_assumes():
    """The estimate variant keeps the paper's 15 deg error in n_hat; the oracle has the true
    normal; neither changes it."""
    for normal, angle in (("estimate", 15.0), ("true", 0.0)):
        res = setup_of("hybrid", normal).simulate(SampledData(1000.0))
        assert np.ptp(res.n_hat, axis=0).max() == 0.0
        ang = np.degrees(np.arccos(np.clip(np.sum(res.n_hat * res.n_s, axis=1), -1, 1)))
        assert ang[-1] == pytest.approx(angle, abs=1e-6)


def test_the_oracle_hybrid_controller_tracks_better_than_the_one_with_the_wrong_normal():
    """With the true normal the hybrid controller's along-surface error is smaller than with the
    15 deg wrong estimate, and the adaptive controller, which learns the normal, beats both."""
    e_tan = {}
    for kind, normal in (("hybrid", "true"), ("hybrid", "estimate"), ("adaptive", "estimate")):
        r = run(setup_of(kind, normal, **{"simulation.duration": 10.0}), SampledData(1000.0), engine="auto")
        e_tan[kind, normal] = r.metrics["final_abs_tangential_error_m"]
    assert e_tan["hybrid", "true"] < 0.6 * e_tan["hybrid", "estimate"]
    assert e_tan["adaptive", "estimate"] < 0.1 * e_tan["hybrid", "true"]


def test_frozen_is_the_adaptive_law_with_its_estimates_held():
    frozen = setup_of("frozen")
    assert isinstance(frozen.controller, FrozenController)
    res = frozen.simulate(SampledData(1000.0))
    assert np.ptp(res.theta_hat, axis=0).max() == 0.0 and np.ptp(res.n_hat, axis=0).max() == 0.0
    adaptive = setup_of("adaptive")
    state, meas = (
        adaptive.initial.controller,
        adaptive.plant.measure(adaptive.plant.reset(adaptive.initial.q, adaptive.initial.qd), 0.0),
    )
    ref = adaptive.references.at(0.0)
    u_frozen = frozen.controller.step(state, meas, ref, 1e-3)[0]
    u_held = adaptive.controller.step(state, meas, ref, 1e-3, adapt=False)[0]
    np.testing.assert_array_equal(u_frozen, u_held)


def test_a_baseline_runs_in_continuous_time():
    setup = build(load_scenario("paper", {"controller.type": "parallel", "simulation.duration": 1.0}))
    record = setup.run()
    assert record.outcome.completed and "lyapunov_identity_max_error" not in record.metrics


def test_an_unknown_controller_type_names_the_choices():
    with pytest.raises(ScenarioError, match="hybrid"):
        load_scenario("paper", {"controller.type": "pid"})


@pytest.mark.parametrize("kind", ["hybrid", "parallel", "impedance"])
@pytest.mark.parametrize("delta_deg", [0.0, 10.0, 20.0])
def test_with_a_normal_wrong_by_delta_a_baseline_leaks_fd_sin_delta_into_its_position_loop(kind, delta_deg):
    """At rest on a constant reference, with the assumed normal n_c wrong by delta, the contact
    force f n_s balances the command, which at rest is F = k_p S e_p + n_c u for the hybrid
    controller and F = k_p e_p + n_c u for the parallel and impedance ones (u: the force loop's
    output). The force integral brings f to f_d, and the share of the contact force in n_c's
    tangent plane, f_d sin delta, is held by the position loop: k_p |S e_p| = f_d sin delta
    (S = I - n_c n_c^T). With the true normal (delta = 0) the along-surface error vanishes."""
    f_d = 10.0
    setup = setup_of(
        kind,
        "estimate",
        **{
            "simulation.duration": 6.0,
            "estimates.normal_angle_deg": 105.0 - delta_deg,
            "reference.force": {"type": "constant", "value": f_d},
            "reference.position": {"type": "constant", "value": [0.3915, 0.2001]},
        },
    )
    res = setup.simulate(SampledData(1000.0))
    n_c, n_s = res.n_hat[-1], res.n_s[-1]
    assert np.degrees(np.arccos(min(1.0, n_c @ n_s))) == pytest.approx(delta_deg, abs=1e-6)
    S = np.eye(2) - np.outer(n_c, n_c)
    held = setup.controller.gains.k_p * np.linalg.norm(S @ (res.p_d[-1] - res.p[-1]))
    assert res.f[-1] == pytest.approx(f_d, rel=1e-9)
    assert held == pytest.approx(f_d * np.sin(np.radians(delta_deg)), rel=1e-6, abs=1e-9)
    if delta_deg == 0.0:
        assert abs(res.e_tan[-1]) < 1e-9
    else:
        assert abs(res.e_tan[-1]) > 1e-3  # a steady along-surface error


def test_a_scenario_that_extends_another_and_changes_the_controller_type_keeps_its_gains(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('extends = "paper"\n[controller]\ntype = "hybrid"\nk_p = 900.0\n')
    c = load_scenario(path).controller
    assert (c.type, c.k_p, c.alpha, c.D) == ("hybrid", 900.0, 12.0, [7.5, 0.9])


def test_the_oracle_hybrid_controller_with_the_shipped_gains_converges_on_the_paper_scenario():
    from adaptive_contact.compare import load_suite, run_cell

    cell = next(
        c for c in load_suite("standard").cells if (c.scenario, c.controller) == ("paper", "hybrid-oracle")
    )
    row = run_cell(cell)["row"]
    assert row["outcome"] == "converged", row["reason"]
    assert row["final_normal_angle_error_deg"] < 1e-9


def test_a_baseline_behind_the_supervisor_sees_the_filtered_force_and_is_saturated():
    """noisy-sensor's [safety] filter and a torque limit apply to a baseline as to the adaptive law."""
    setup = build(
        load_scenario(
            "noisy-sensor",
            {"simulation.duration": 1.0, "controller.type": "hybrid", "safety.tau_max": 3.0},
        )
    )
    record = run(setup, SampledData(1000.0), engine="auto")
    assert record.outcome.completed and record.metrics["V_non_increasing"] is None
    assert record.metrics["status_counts"].get("saturated", 0) > 0
    assert np.max(np.abs(record.result.u)) <= 3.0 + 1e-12


def test_the_frozen_law_behind_the_supervisor_holds_its_estimates():
    """noisy-sensor's [safety] wraps the frozen law: the adaptive law's supervised step with
    adaptation off, so theta_hat, n_hat and delta_F never move."""
    setup = build(load_scenario("noisy-sensor", {"simulation.duration": 0.5, "controller.type": "frozen"}))
    res = setup.simulate(SampledData(1000.0))
    assert np.ptp(res.theta_hat, axis=0).max() == 0.0 and np.ptp(res.n_hat, axis=0).max() == 0.0
    assert np.ptp(res.delta_F) == 0.0
