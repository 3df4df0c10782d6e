"""The paper's Section IV claims (docs/errata.md), reproduced by the shipped ``paper`` scenario,
and the agreement of the sampled-data loop with the continuous-time one."""

from __future__ import annotations

from dataclasses import fields, replace

import numpy as np
import pytest

import adaptive_contact as ac
from adaptive_contact.geometry import angle_between_deg, normal_from_angle
from adaptive_contact.metrics import compute_metrics, normal_angle_error_deg
from adaptive_contact.result import SERIES


@pytest.fixture(scope="module")
def paper_metrics(paper_continuous):
    return compute_metrics(paper_continuous)


def test_the_continuous_run_completes(paper_continuous):
    r = paper_continuous
    assert r.outcome == "converged", r.reason
    assert r.t[-1] == pytest.approx(10.0)
    assert r.t.size == 10001


# --- initial conditions of Section IV -------------------------------------------------------


def test_initial_joint_angles_are_60_and_minus_90_deg(paper_setup):
    np.testing.assert_allclose(np.degrees(paper_setup.initial.q), [60.0, -90.0], atol=0.05)
    np.testing.assert_array_equal(paper_setup.initial.qd, 0.0)


def test_initial_contact_point_and_force(paper_setup, paper_continuous):
    """p_c(0) = [0.3615, 0.1701] m and f(0) = 4 N: the contact point is the rigid tip moved
    r - dx along the inward normal onto the surface."""
    s = paper_setup
    n_s = normal_from_angle(np.radians(105.0))
    np.testing.assert_allclose(s.contact.surface.normal, n_s, atol=1e-15)
    p_t = s.robot.fk(s.initial.q)
    dx = s.contact.deformation(p_t)
    np.testing.assert_allclose(p_t + (s.contact.radius - dx) * n_s, [0.3615, 0.1701], atol=5e-5)
    assert paper_continuous.f[0] == pytest.approx(4.0, abs=1e-9)
    assert paper_continuous.f_d[0] == pytest.approx(12.0)  # an initial step of 8 N


def test_initial_tangential_error_is_21_mm(paper_continuous):
    assert abs(paper_continuous.e_tan[0]) == pytest.approx(0.021, abs=5e-4)


def test_initial_estimates(paper_continuous):
    r = paper_continuous
    assert 1.0 / r.theta_hat[0, 0] == pytest.approx(9500.0)  # 5 % below k_s
    assert r.theta_hat[0, 1] == pytest.approx(0.36)
    assert (r.theta[0, 1] - 0.36) / r.theta[0, 1] == pytest.approx(0.0845, abs=5e-4)  # "8 %"
    assert normal_angle_error_deg(r)[0] == pytest.approx(15.0, abs=1e-9)
    assert r.delta_F[0] == pytest.approx(0.45)


def test_initial_lyapunov_value(paper_continuous):
    """V(0) ~= 0.47 (docs/errata.md §16), far above the sufficient contact-maintenance bound
    (1/2) k'_f f_d dx_d: 0.015 with f_d(0) = 12 N, 0.0038 with the minimum f_d = 6 N."""
    r = paper_continuous
    assert r.V[0] == pytest.approx(0.47, abs=5e-3)
    kp = 1.1 + 1.0
    fd_dxd = r.f_d * r.f_d * r.theta[:, 0]  # f_d dx_d with dx_d = theta_0 f_d
    assert 0.5 * kp * fd_dxd[0] == pytest.approx(0.0151, abs=1e-4)
    assert 0.5 * kp * np.min(fd_dxd) == pytest.approx(0.00378, abs=1e-4)
    assert r.V[0] > 30 * 0.5 * kp * fd_dxd[0]


# --- claims on the response ----------------------------------------------------------------


def test_force_error_within_2_percent_after_half_a_second(paper_continuous, paper_metrics):
    r = paper_continuous
    late = r.t >= 0.5
    assert np.max(np.abs(r.f - r.f_d)[late] / r.f_d[late]) < 0.02
    assert paper_metrics["force_settling_time_s"] <= 0.5
    assert paper_metrics["max_abs_force_error_after_0p5s_N"] < 0.02 * 6.0  # f_d >= 6 N


def test_along_surface_error_below_1_mm_after_4_s(paper_continuous, paper_metrics):
    r = paper_continuous
    assert np.max(np.abs(r.e_tan[r.t >= 4.0])) < 1e-3
    assert paper_metrics["tangential_settling_time_s"] <= 4.0


def test_normal_estimate_within_1_deg_after_4_s(paper_continuous, paper_metrics):
    r = paper_continuous
    assert np.max(normal_angle_error_deg(r)[r.t >= 4.0]) < 1.0
    assert paper_metrics["normal_settling_time_1deg_s"] <= 4.0
    assert paper_metrics["final_normal_angle_error_deg"] < 0.1  # n_hat -> n_s


def test_contact_is_never_lost(paper_continuous, paper_metrics):
    assert np.all(paper_continuous.f > 0.0)
    assert paper_metrics["contact_lost"] is False
    assert paper_metrics["min_force_N"] > 0.0


def test_lyapunov_metrics(paper_metrics):
    assert paper_metrics["V_non_increasing"] is True
    assert paper_metrics["lyapunov_identity_max_error"] < 1e-8
    assert paper_metrics["V_initial"] == pytest.approx(0.47, abs=5e-3)


def test_torques_stay_small(paper_continuous, paper_metrics):
    """Fig. 9: small inputs despite the initial errors. Measured max |u| = 11.2 N m (at t = 0)."""
    assert np.all(np.isfinite(paper_continuous.u))
    assert paper_metrics["max_abs_torque_Nm"] < 15.0


def test_theta_hat_need_not_converge(paper_continuous):
    """Section IV: the control target is met although theta_hat does not reach theta."""
    r = paper_continuous
    assert abs(r.theta_hat[-1, 0] - r.theta[-1, 0]) / r.theta[-1, 0] > 0.2


# --- sampled-data loop against the continuous-time loop -------------------------------------

# Max |sampled - continuous| at the common 1 ms samples, measured over the 10 s run and over
# t >= 0.5 s; the tolerances are about 4x these. The largest differences sit in the first 50 ms,
# where the 8 N force step and the 21 mm error are taken up.
#   quantity   measured (all t)   tol      measured (t >= 0.5 s)   tol
#   f          0.083 N            0.3      1.2e-4 N                5e-4
#   e_tan      2.2e-4 m           1e-3     1.5e-5 m                6e-5
#   n_hat      1.4e-3             5e-3     8.4e-4                  3e-3
#   u          0.20 N m           0.8      9.7e-4 N m              4e-3
AGREEMENT = {
    "f": (0.3, 5e-4),
    "e_tan": (1e-3, 6e-5),
    "n_hat": (5e-3, 3e-3),
    "u": (0.8, 4e-3),
}


@pytest.mark.parametrize("name", list(AGREEMENT))
def test_sampled_1khz_agrees_with_continuous(paper_continuous, paper_sampled, name):
    c, s = paper_continuous, paper_sampled
    assert s.outcome == "converged", s.reason
    np.testing.assert_allclose(s.t, c.t, atol=1e-12)
    diff = np.abs(getattr(s, name) - getattr(c, name))
    if diff.ndim > 1:
        diff = diff.max(axis=1)
    tol_all, tol_late = AGREEMENT[name]
    assert diff.max() < tol_all
    assert diff[c.t >= 0.5].max() < tol_late


def test_sampled_run_meets_the_claims_too(paper_sampled):
    m = compute_metrics(paper_sampled)
    assert m["force_settling_time_s"] <= 0.5
    assert m["tangential_settling_time_s"] <= 4.0
    assert m["normal_settling_time_1deg_s"] <= 4.0
    assert m["contact_lost"] is False


# --- the 3-D shipped scenario ---------------------------------------------------------------


@pytest.fixture(scope="module")
def cartesian_sampled():
    setup = ac.build(ac.load_scenario("cartesian3d"))
    return setup.simulate(ac.SampledData(1000.0))


def test_cartesian3d_converges(cartesian_sampled):
    """Measured at 1 kHz: force settles (2 %) at 0.18 s, e_tan (1 mm) at 0.34 s, n_hat within
    1 deg at 0.68 s and 5e-4 deg at 10 s; min force 4 N."""
    r = cartesian_sampled
    assert r.outcome == "converged", r.reason
    assert r.position_dim == 3
    m = compute_metrics(r)
    assert m["initial_normal_angle_error_deg"] == pytest.approx(16.25, abs=0.01)
    assert m["force_settling_time_s"] <= 1.0
    late = r.t >= 1.0
    assert np.max(np.abs(r.f - r.f_d)[late] / r.f_d[late]) < 0.02
    assert m["tangential_settling_time_s"] <= 2.0
    assert m["final_normal_angle_error_deg"] < 1.0
    assert np.max(angle_between_deg(r.n_hat, r.n_s)[r.t >= 5.0]) < 0.1
    assert np.all(r.f > 0.0)
    assert m["contact_lost"] is False


# --- determinism ----------------------------------------------------------------------------


def _arrays(result):
    return {name: getattr(result, name) for name in SERIES}


def test_sampled_paper_run_is_deterministic(paper_setup, paper_sampled):
    short = replace(paper_setup, duration=1.0)
    a = short.simulate(ac.SampledData(1000.0))
    b = short.simulate(ac.SampledData(1000.0))
    assert a.t.size == 1001
    for name, arr in _arrays(a).items():
        np.testing.assert_array_equal(arr, getattr(b, name), err_msg=name)
        # and identical to the first second of the 10 s run
        np.testing.assert_array_equal(arr, getattr(paper_sampled, name)[:1001], err_msg=name)


def test_result_fields_cover_the_series():
    names = {f.name for f in fields(ac.SimulationResult)}
    assert set(SERIES) <= names
