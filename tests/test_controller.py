"""The adaptive law (controller/law.py through AdaptiveController) against the paper's design
identities: projection onto S, the analytic reference acceleration, and dV/dt = -W.

V and W below are written out from eqs (8), (29), (30) with docs/errata.md §1, independently of
``simulation.lyapunov``; the closed loop is eq (3) with the true contact model.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import adaptive_contact as ac
from adaptive_contact import ScenarioError, SingularityError
from adaptive_contact.controller import AdaptiveController, ControllerState, Gains, Measurement, law
from adaptive_contact.robots import PlanarTwoLink

# ------------------------------------------------------------------------------------------
# Projection operator, eqs (26)-(27) and docs/errata.md "The projection operator (26)-(27)"
# ------------------------------------------------------------------------------------------

coord = st.floats(-2.0, 2.0, allow_nan=False, allow_infinity=False)
rate = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)
gain = st.floats(0.01, 10.0, allow_nan=False, allow_infinity=False)


@st.composite
def projection_case(draw):
    """n0 (defines S), Gamma_n, epsilon in (0, ||n0||^2], a point w and a rate tau, d = 2 or 3."""
    d = draw(st.sampled_from([2, 3]))
    n0 = np.array(draw(st.lists(coord, min_size=d, max_size=d)))
    if np.linalg.norm(n0) < 0.2:
        n0 = n0 + 0.5
    Gn = np.array(draw(st.lists(gain, min_size=d, max_size=d)))
    eps = draw(st.floats(0.05, 1.0)) * float(n0 @ n0)
    w = np.array(draw(st.lists(coord, min_size=d, max_size=d)))
    tau = np.array(draw(st.lists(rate, min_size=d, max_size=d)))
    return n0, Gn, eps, w, tau


def onto_boundary(w, n0, eps):
    """w moved along n0 onto the plane n0^T n = eps, the boundary of S, to within 1e-13 of eps
    and on its outer side (the operator tests n0^T n_hat <= eps without tolerance)."""
    target = eps - 1e-13 * (eps + np.linalg.norm(n0) * np.linalg.norm(w))
    return w + (target - n0 @ w) / (n0 @ n0) * n0


@settings(max_examples=200, deadline=None)
@given(projection_case())
def test_project_rate_never_points_out_of_S_on_the_boundary(case):
    n0, Gn, eps, w, tau = case
    n_hat = onto_boundary(w, n0, eps)
    r = law.project_rate(n_hat, tau, n0, Gn, eps)
    scale = np.linalg.norm(n0) * np.linalg.norm(tau) + 1.0
    assert n0 @ r >= -1e-12 * scale
    if n0 @ tau >= 0:
        np.testing.assert_array_equal(r, tau)  # pointing inwards: left alone
    else:
        assert abs(n0 @ r) <= 1e-12 * scale  # outward part removed: tangent to the boundary
        # the correction is along Gamma_n n0 (the Gamma_n^-1-metric projection)
        corr = r - tau
        np.testing.assert_allclose(
            np.cross(corr, Gn * n0) if n0.size == 3 else corr[0] * Gn[1] * n0[1] - corr[1] * Gn[0] * n0[0],
            0.0,
            atol=1e-9 * scale * (1 + np.max(Gn)),
        )


@settings(max_examples=200, deadline=None)
@given(projection_case())
def test_project_rate_is_identity_inside_S(case):
    n0, Gn, eps, w, tau = case
    n_hat = onto_boundary(w, n0, eps) + 0.1 * n0  # strictly inside
    np.testing.assert_array_equal(law.project_rate(n_hat, tau, n0, Gn, eps), tau)


@settings(max_examples=200, deadline=None)
@given(projection_case(), st.floats(0.0, 3.0))
def test_project_rate_only_lowers_dV_dt(case, beyond):
    """For any true n_s in S and n_hat on the boundary, the projection adds
    -(n_s - n_hat)^T Gamma_n^-1 (P(tau) - tau) <= 0 to dV/dt (docs/errata.md)."""
    n0, Gn, eps, w, tau = case
    n_hat = onto_boundary(w, n0, eps)
    n_s = onto_boundary(-w, n0, eps) + beyond * n0  # n0^T n_s >= eps
    r = law.project_rate(n_hat, tau, n0, Gn, eps)
    extra = -(n_s - n_hat) @ ((r - tau) / Gn)
    assert extra <= 1e-9 * (1 + np.linalg.norm(tau)) * (1 + np.linalg.norm(w)) ** 2


@settings(max_examples=200, deadline=None)
@given(projection_case(), st.floats(-3.0, 3.0))
def test_project_estimate_lands_on_S(case, shift):
    n0, Gn, eps, w, _ = case
    n_hat = onto_boundary(w, n0, eps) + shift * n0
    out = law.project_estimate(n_hat, n0, Gn, eps)
    tol = 1e-12 * (1 + np.linalg.norm(n_hat)) * (1 + np.linalg.norm(n0)) ** 2
    assert n0 @ out >= eps - tol
    if n0 @ n_hat > eps + tol:
        np.testing.assert_array_equal(out, n_hat)  # inside S: unchanged
    elif n0 @ n_hat < eps - tol:
        assert n0 @ out == pytest.approx(eps, abs=tol)  # nearest boundary point
        corr = out - n_hat
        np.testing.assert_allclose(corr, (corr @ n0) / (Gn * n0 @ n0) * Gn * n0, atol=1e-9)
    else:  # on the boundary to rounding
        np.testing.assert_allclose(out, n_hat, rtol=0, atol=tol)
    np.testing.assert_allclose(law.project_estimate(out, n0, Gn, eps), out, atol=tol)  # idempotent


@pytest.mark.parametrize("mu", [1.0, 1.5, 0.7])
def test_force_shape_derivatives(mu):
    """h = f_d^(1/mu) (Remark 2) and its first two time derivatives, by finite differences of
    f_d = 9 + 3 cos(1.3 t)."""
    fd = lambda t: (9 + 3 * np.cos(1.3 * t), -3.9 * np.sin(1.3 * t), -5.07 * np.cos(1.3 * t))
    H = 1e-6
    for t in (0.2, 1.0, 2.7):
        h, h_dot, h_ddot = law.force_shape(*fd(t), mu)
        hp, hdp, _ = law.force_shape(*fd(t + H), mu)
        hm, hdm, _ = law.force_shape(*fd(t - H), mu)
        assert h == pytest.approx(fd(t)[0] ** (1 / mu), rel=1e-14)
        assert h_dot == pytest.approx((hp - hm) / (2 * H), rel=1e-7, abs=1e-9)
        assert h_ddot == pytest.approx((hdp - hdm) / (2 * H), rel=1e-6, abs=1e-8)


# ------------------------------------------------------------------------------------------
# dV/dt = -W from first principles at random closed-loop states
# ------------------------------------------------------------------------------------------


def gains_vector(ctrl: AdaptiveController) -> np.ndarray:
    g = ctrl.gains
    v = np.zeros(law.N_GAINS)
    v[law.ALPHA], v[law.BETA], v[law.GAMMA], v[law.K_F] = g.alpha, g.beta, g.gamma, g.k_f
    v[law.EPSILON], v[law.MU], v[law.RADIUS] = g.epsilon, ctrl.mu, ctrl.radius
    return v


def split(setup, z):
    """z = [q, qd, theta_hat, n_hat, delta_F]."""
    n, d = setup.robot.n_joints, setup.robot.position_dim
    return z[:n], z[n : 2 * n], z[2 * n : 2 * n + 2], z[2 * n + 2 : 2 * n + 2 + d], z[2 * n + 2 + d]


def true_force(setup, p):
    c = setup.contact
    n_s, p_s = c.surface.normal, c.surface.point
    dx = c.radius - n_s @ (p_s - p[: n_s.size])  # eq (2)
    return dx, c.stiffness * max(dx, 0.0) ** c.exponent


def lyapunov_V_W(setup, z, t):
    """V of eq (29) and W of eq (30) with the true parameters; also p_r_dot (eq 8) and sigma,
    the bracket of eq (26). I(dx) = P(dx) - P(dx_d) - f_d (dx - dx_d), P' = f."""
    robot, c, ctrl = setup.robot, setup.contact, setup.controller
    g = ctrl.gains
    kp = g.k_f + 1.0
    q, qd, th_hat, n_hat_s, dF = split(setup, z)
    M, p, J = robot.mass_matrix(q), robot.fk(q), robot.jacobian(q)
    m, d = p.size, n_hat_s.size
    ref = setup.references.at(t)
    mu, ks, r = c.exponent, c.stiffness, c.radius
    n_s, p_s = c.surface.normal, c.surface.point
    theta = np.array([ks ** (-1.0 / mu), n_s @ p_s])
    h = ref.fd ** (1.0 / mu)  # Remark 2; h = f_d for mu = 1
    h_dot = ref.fd ** (1.0 / mu - 1.0) * ref.fd_dot / mu

    n_hat = np.zeros(m)
    n_hat[:d] = n_hat_s
    nn = n_hat @ n_hat
    Q_hat = np.eye(m) - np.outer(n_hat, n_hat) / nn
    dx_hat = r - th_hat[1] + n_hat @ p  # eq (6)
    p_r_dot = Q_hat @ (ref.pd_dot - g.alpha * (p - ref.pd)) + n_hat / nn * (
        th_hat[0] * h_dot - g.beta * (dx_hat - th_hat[0] * h) - g.gamma * dF
    )  # eq (8) with docs/errata.md §1
    s = qd - np.linalg.solve(J, p_r_dot)  # eq (20)

    dx, f = true_force(setup, p)
    dx_d = theta[0] * h
    P = lambda x: ks * max(x, 0.0) ** (mu + 1.0) / (mu + 1.0)
    I_pot = P(dx) - P(dx_d) - ref.fd * (dx - dx_d)
    V = (
        0.5 * s @ M @ s
        + kp * I_pot
        + 0.5 * kp * g.gamma * dF**2
        + 0.5 * np.sum((n_s - n_hat_s) ** 2 / g.Gamma_n)
        + 0.5 * np.sum((theta - th_hat) ** 2 / g.Gamma)
    )
    df = f - ref.fd
    W = g.beta * kp * (dx - dx_d) * df + s @ g.D @ s
    p_dot = J @ qd
    sigma = f * (p_dot - p_r_dot) - kp * df * (p_dot + g.beta * p)
    return V, W, p_r_dot, sigma[:d], kp * df * np.array([h_dot + g.beta * h, g.beta]), theta


def closed_loop_rate(setup, z, t, Gamma=None, Gamma_n=None):
    """z' of the full closed loop: the law of law.adaptive_law (optionally with other update
    gains) and the robot of eq (3), M qdd + C qd + g + J^T n_s f = u."""
    robot, ctrl = setup.robot, setup.controller
    g = ctrl.gains
    Gamma = g.Gamma if Gamma is None else Gamma
    Gamma_n = g.Gamma_n if Gamma_n is None else Gamma_n
    q, qd, th_hat, n_hat_s, dF = split(setup, z)
    M, C, grav, p, J, Jdot = robot.terms(q, qd)
    _, f = true_force(setup, p)
    ref = setup.references.at(t)
    u, th_dot, n_dot, dF_dot, *_ = law.adaptive_law(
        M,
        C,
        grav,
        p,
        J,
        Jdot,
        qd,
        f,
        ref.fd,
        ref.fd_dot,
        ref.fd_ddot,
        ref.pd,
        ref.pd_dot,
        ref.pd_ddot,
        th_hat,
        n_hat_s,
        dF,
        setup.initial.controller.n0,
        gains_vector(ctrl),
        g.D,
        Gamma,
        Gamma_n,
        1.0,
    )
    n = np.zeros(p.size)
    n[: n_hat_s.size] = setup.contact.surface.normal
    qdd = np.linalg.solve(M, u - C @ qd - grav - J.T @ n * f)
    return np.concatenate([qd, qdd, th_dot, n_dot, [dF_dot]])


def dV_dt(setup, z, t, z_dot, h=1e-5):
    """d/dt V along (z', 1): central differences of tiny Euler steps forwards and backwards,
    Richardson-extrapolated (error O(h^4))."""
    D = lambda k: (
        (lyapunov_V_W(setup, z + k * z_dot, t + k)[0] - lyapunov_V_W(setup, z - k * z_dot, t - k)[0])
        / (2 * k)
    )
    return (4.0 * D(h / 2) - D(h)) / 3.0


# |dV/dt + W| <= TOL_REL max(1, W); measured at most 1.2e-10 max(1, W) (Richardson, h = 1e-5)
TOL_REL = 1e-8


def random_state(setup, rng, on_boundary=False):
    """A closed-loop state near the scenario's initial pose, in contact, with random velocities
    and estimate errors; n_hat strictly inside S, or just on its boundary."""
    robot, c = setup.robot, setup.contact
    n, d = robot.n_joints, robot.position_dim
    n0, eps = setup.initial.controller.n0, setup.controller.gains.epsilon
    while True:
        q = setup.initial.q + rng.uniform(-0.02, 0.02, n)
        if 1e-5 < true_force(setup, robot.fk(q))[0] < 0.01:
            break
    qd = rng.normal(0.0, 0.3, n)
    theta_hat = c.theta() * [1 + rng.uniform(-0.3, 0.3), 1.0] + [0.0, rng.uniform(-0.03, 0.03)]
    while True:
        v = (n0 + rng.normal(0.0, 0.3, d)) * rng.uniform(0.7, 1.3)
        if on_boundary:
            v = v + (eps - 1e-12 - n0 @ v) / (n0 @ n0) * n0
            break
        if n0 @ v > eps + 0.05:
            break
    return np.concatenate([q, qd, theta_hat, v, [rng.uniform(-1.0, 1.0)]]), rng.uniform(0.0, 10.0)


SETUPS = {
    "paper": ("paper", {}),
    "cartesian3d": ("cartesian3d", {}),
    # Remark 2: f = k_s dx^1.5; the identity is exact for constant f_d (docs/errata.md §14)
    "paper_mu1.5_constant_fd": (
        "paper",
        {"contact.exponent": 1.5, "reference.force": {"type": "constant", "value": 9.0}},
    ),
}


@pytest.fixture(scope="module", params=list(SETUPS))
def any_setup(request):
    name, overrides = SETUPS[request.param]
    return ac.build(ac.load_scenario(name, overrides))


def test_dV_dt_equals_minus_W_at_random_states(any_setup):
    setup = any_setup
    rng = np.random.default_rng(11)
    for _ in range(8):
        z, t = random_state(setup, rng)
        V, W, p_r_dot, *_ = lyapunov_V_W(setup, z, t)
        q, qd, th_hat, n_hat, dF = split(setup, z)
        state = ControllerState(th_hat, n_hat, dF, setup.initial.controller.n0)
        _, f = true_force(setup, setup.robot.fk(q))
        _, rates, info = setup.controller.evaluate(state, Measurement(t, q, qd, f), setup.references.at(t))
        np.testing.assert_allclose(info["p_r_dot"], p_r_dot, rtol=1e-12, atol=1e-12)  # eq (8)
        z_dot = closed_loop_rate(setup, z, t)
        np.testing.assert_array_equal(z_dot[-1 - n_hat.size - 2 : -1 - n_hat.size], rates.theta_hat)
        assert W > 0
        assert dV_dt(setup, z, t, z_dot) + W == pytest.approx(0.0, abs=TOL_REL * max(1.0, W))


def test_update_law_signs_are_the_only_ones_giving_dV_dt_minus_W(any_setup):
    """Flipping the sign of theta's update (25) or of n_hat's update (26), consistently in the
    law, leaves exactly -2 k'_f df zeta^T theta_tilde, resp. -2 sigma^T n_tilde, in dV/dt + W."""
    setup = any_setup
    g = setup.controller.gains
    rng = np.random.default_rng(12)
    seen = {"theta": [], "n": []}
    for _ in range(8):
        z, t = random_state(setup, rng)
        V, W, _, sigma, kp_df_zeta, theta = lyapunov_V_W(setup, z, t)
        _, _, th_hat, n_hat, _ = split(setup, z)
        tol = TOL_REL * max(1.0, W)

        flipped = dV_dt(setup, z, t, closed_loop_rate(setup, z, t, Gamma=-g.Gamma)) + W
        assert flipped == pytest.approx(-2.0 * kp_df_zeta @ (theta - th_hat), abs=tol)
        seen["theta"].append(abs(flipped) / tol)

        flipped = dV_dt(setup, z, t, closed_loop_rate(setup, z, t, Gamma_n=-g.Gamma_n)) + W
        assert flipped == pytest.approx(-2.0 * sigma @ (setup.contact.surface.normal - n_hat), abs=tol)
        seen["n"].append(abs(flipped) / tol)
    # the flipped laws break the identity by far more than its tolerance
    assert np.median(seen["theta"]) > 1e3
    assert np.median(seen["n"]) > 1e3


def test_active_projection_gives_dV_dt_below_minus_W(any_setup):
    """On the boundary of S with an outward update, dV/dt + W = (n_tilde^T n0) b / (n0^T
    Gamma_n n0) <= 0, b = n0^T tau the outward rate the projection removes."""
    setup = any_setup
    g = setup.controller.gains
    n0 = setup.initial.controller.n0
    rng = np.random.default_rng(13)
    checked = 0
    while checked < 5:
        z, t = random_state(setup, rng, on_boundary=True)
        V, W, _, sigma, _, _ = lyapunov_V_W(setup, z, t)
        b = n0 @ (-g.Gamma_n * sigma)
        if b >= 0:
            continue  # projection inactive at this state
        _, _, _, n_hat, _ = split(setup, z)
        expected = (setup.contact.surface.normal - n_hat) @ n0 * b / (n0 @ (g.Gamma_n * n0))
        assert expected < 0
        got = dV_dt(setup, z, t, closed_loop_rate(setup, z, t)) + W
        assert got == pytest.approx(expected, abs=TOL_REL * max(1.0, W))
        checked += 1


# ------------------------------------------------------------------------------------------
# Along simulated runs: analytic p_r_ddot and dV/dt = -W
# ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def dense_start(paper_setup):
    """The first 0.3 s of the paper's continuous run (the fast transient) sampled every 0.1 ms."""
    s = paper_setup
    return ac.simulate(s.plant, s.controller, s.references, s.initial, 0.3, ac.ContinuousTime(output_dt=1e-4))


def controller_along(setup, result, idx):
    """info["p_r_dot"], info["p_r_ddot"] of the controller at the stored samples ``idx``."""
    n0 = setup.initial.controller.n0
    prd, prdd = [], []
    for k in idx:
        state = ControllerState(result.theta_hat[k], result.n_hat[k], float(result.delta_F[k]), n0)
        meas = Measurement(result.t[k], result.q[k], result.qd[k], float(result.f[k]))
        _, _, info = setup.controller.evaluate(state, meas, setup.references.at(result.t[k]))
        prd.append(info["p_r_dot"])
        prdd.append(info["p_r_ddot"])
    return np.array(prd), np.array(prdd)


def central_difference_check(setup, result, centres):
    """max |p_r_ddot(t_k) - (p_r_dot(t_k+1) - p_r_dot(t_k-1)) / (t_k+1 - t_k-1)| over ``centres``,
    and the largest |p_r_ddot| there."""
    prd_m, _ = controller_along(setup, result, centres - 1)
    prd_p, _ = controller_along(setup, result, centres + 1)
    _, prdd = controller_along(setup, result, centres)
    dt = (result.t[centres + 1] - result.t[centres - 1])[:, None]
    return np.max(np.abs((prd_p - prd_m) / dt - prdd)), np.max(np.abs(prdd))


def test_p_r_ddot_matches_finite_difference_in_the_transient(paper_setup, dense_start):
    assert dense_start.completed
    centres = np.arange(1, dense_start.t.size - 1)
    err, scale = central_difference_check(paper_setup, dense_start, centres)
    # measured: err 1.4e-4 m/s^2 (O(h^2), h = 0.1 ms) against |p_r_ddot| up to 3.8 m/s^2
    assert scale > 1.0
    assert err < 5e-4


def test_p_r_ddot_matches_finite_difference_along_the_paper_run(paper_setup, paper_continuous):
    t = paper_continuous.t
    centres = np.flatnonzero(t >= 0.2)[::10]
    centres = centres[centres < t.size - 1]
    err, scale = central_difference_check(paper_setup, paper_continuous, centres)
    # measured: err 1.3e-5 m/s^2 (h = 1 ms, largest near t = 0.2 s) against |p_r_ddot| <= 0.54
    assert scale > 0.1
    assert err < 5e-5


def test_V_never_increases_and_V_plus_integral_of_W_is_constant(paper_continuous):
    r = paper_continuous
    assert r.completed
    assert r.W_int is not None
    assert np.all(np.diff(r.V) <= 1e-10)  # measured: every step decreases V by > 7e-12
    assert np.all(r.W >= 0)
    # measured: max |V(t) - V(0) + int_0^t W| = 1e-11 (rtol 1e-9, atol 1e-12)
    assert np.max(np.abs(r.V - r.V[0] + r.W_int)) < 1e-8
    assert r.V[-1] < 0.2 * r.V[0]


def test_dV_dt_equals_minus_W_along_the_runs(paper_continuous, dense_start):
    for r, t_min, tol in ((dense_start, 0.0, 3e-3), (paper_continuous, 0.2, 1.5e-5)):
        dV = (r.V[2:] - r.V[:-2]) / (r.t[2:] - r.t[:-2])
        sel = r.t[1:-1] >= t_min
        err = np.abs(dV + r.W[1:-1])[sel]
        # measured: 7.0e-4 over the first 0.3 s at 0.1 ms (W up to 23), 3.2e-6 after 0.2 s at 1 ms
        assert err.max() < tol
        assert np.max(r.W[1:-1][sel]) > 100 * tol


def test_recorded_V_matches_eq_29(paper_setup, paper_continuous):
    """simulation.lyapunov's V and W at stored samples equal the independent eq (29)/(30)."""
    r = paper_continuous
    for k in (0, 37, 500, 4321, r.t.size - 1):
        z = np.concatenate([r.q[k], r.qd[k], r.theta_hat[k], r.n_hat[k], [r.delta_F[k]]])
        V, W, *_ = lyapunov_V_W(paper_setup, z, r.t[k])
        assert r.V[k] == pytest.approx(V, rel=1e-9, abs=1e-13)
        assert r.W[k] == pytest.approx(W, rel=1e-9, abs=1e-13)


# ------------------------------------------------------------------------------------------
# The controller object: state, step, singularities, validation
# ------------------------------------------------------------------------------------------


def test_step_is_euler_of_the_rates(paper_setup):
    s = paper_setup
    st0 = s.initial.controller
    meas = s.plant.measure(s.plant.reset(s.initial.q, s.initial.qd), 0.0)
    ref = s.references.at(0.0)
    u, rates, _ = s.controller.evaluate(st0, meas, ref)
    u2, st1, _ = s.controller.step(st0, meas, ref, 1e-3)
    np.testing.assert_array_equal(u, u2)
    np.testing.assert_allclose(st1.as_vector(), st0.as_vector() + 1e-3 * rates.as_vector(), rtol=1e-15)
    np.testing.assert_array_equal(st1.n0, st0.n0)
    np.testing.assert_array_equal(st0.as_vector(), s.initial.controller.as_vector())  # not mutated
    _, frozen, _ = s.controller.evaluate(st0, meas, ref, adapt=False)
    np.testing.assert_array_equal(frozen.as_vector(), 0.0)


def test_step_projects_the_estimate_back_onto_S(paper_setup):
    s = paper_setup
    n0, eps = s.initial.controller.n0, s.controller.gains.epsilon
    rng = np.random.default_rng(5)
    hits = 0
    for _ in range(40):
        z, t = random_state(s, rng)
        q, qd, th_hat, n_hat, dF = split(s, z)
        state = ControllerState(th_hat, n_hat, dF, n0)
        meas = Measurement(t, q, qd, true_force(s, s.robot.fk(q))[1])
        ref = s.references.at(t)
        _, rates, _ = s.controller.evaluate(state, meas, ref)
        outward = -(n0 @ rates.n_hat)
        dt = 2.0 * (n0 @ n_hat - eps) / outward if outward > 0 else 1e-3  # overshoot S twofold
        _, new, _ = s.controller.step(state, meas, ref, dt)
        assert n0 @ new.n_hat >= eps - 1e-12
        if n0 @ rates.n_hat < 0:  # the plain Euler step would have left S
            hits += 1
            assert n0 @ new.n_hat == pytest.approx(eps, abs=1e-12)
    assert hits > 5


@pytest.mark.parametrize("q2", [0.0, np.pi], ids=["stretched", "folded"])
def test_singular_pose_raises_singularity_error(paper_setup, q2):
    s = paper_setup
    meas = Measurement(0.25, np.array([0.7, q2]), np.zeros(2), 4.0)
    with pytest.raises(SingularityError, match=r"Jacobian is singular at t = 0\.2500 s") as exc:
        s.controller.evaluate(s.initial.controller, meas, s.references.at(0.25))
    msg = str(exc.value)
    assert "q = [0.7" in msg
    assert "stretched or folded" in msg
    assert isinstance(exc.value, ArithmeticError)


def test_simulation_stopped_by_a_singular_pose_says_why(paper_setup):
    s = paper_setup
    start = replace(s.initial, q=np.array([0.7, 0.0]))
    with pytest.raises(
        ac.SimulationError, match="before its first sample: singular: rigid-tip Jacobian is singular"
    ):
        ac.simulate(s.plant, s.controller, s.references, start, 0.01, ac.SampledData(1000.0))


def gains(**kw):
    base = dict(
        alpha=12.0,
        beta=0.3,
        gamma=0.6,
        k_f=1.1,
        D=[7.5, 0.9],
        Gamma=[2e-5, 8e-3],
        Gamma_n=[2.5, 0.25],
        epsilon=0.5,
    )
    return Gains(**{**base, **kw})


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"alpha": -1.0}, r"gain alpha must be > 0, got -1\.0"),
        ({"alpha": 0.0}, r"gain alpha must be > 0, got 0\.0"),
        ({"beta": 0.0}, r"gain beta must be > 0"),
        ({"alpha": float("nan")}, r"gain alpha must be > 0, got nan"),
        ({"gamma": -0.1}, r"gain gamma must be >= 0, got -0\.1"),
        ({"k_f": -1.0}, r"gain k_f must be >= 0"),
        ({"D": [7.5, -0.9]}, r"gain D must be positive definite"),
        ({"D": [[1.0, 2.0], [2.0, 1.0]]}, r"gain D must be positive definite"),
        ({"Gamma": [2e-5, 0.0]}, r"gain Gamma entries must be > 0"),
        ({"Gamma": [2e-5, 8e-3, 1.0]}, r"gain Gamma needs 2 entries, got 3"),
        ({"Gamma_n": [2.5, -0.25]}, r"gain Gamma_n entries must be > 0"),
        ({"epsilon": 0.0}, r"epsilon must be > 0, got 0\.0"),
    ],
)
def test_gains_validation(kw, match):
    with pytest.raises(ScenarioError, match=match):
        gains(**kw)


def test_gains_accept_zero_k_f_and_gamma_and_a_full_D():
    """Remark 1: the theorem holds with k_f = 0 and gamma = 0."""
    g = gains(k_f=0.0, gamma=0.0, D=[[2.0, 0.5], [0.5, 1.0]])
    np.testing.assert_array_equal(g.D, [[2.0, 0.5], [0.5, 1.0]])
    np.testing.assert_array_equal(gains().D, np.diag([7.5, 0.9]))


class _Underactuated:
    n_joints, task_dim, position_dim = 2, 3, 3


@pytest.mark.parametrize(
    ("model", "kw", "match"),
    [
        (PlanarTwoLink(), {"D": [1.0, 2.0, 3.0]}, r"gain D must be 2x2 for this robot, got shape \(3, 3\)"),
        (PlanarTwoLink(), {"Gamma_n": [1.0, 1.0, 1.0]}, r"gain Gamma_n needs 2 entries, got 3"),
        (
            _Underactuated(),
            {"D": [1.0, 2.0], "Gamma_n": [1.0, 1.0, 1.0]},
            r"2 driven joints for 3 task coordinates: it cannot serve this task",
        ),
    ],
)
def test_controller_validation(model, kw, match):
    with pytest.raises(ScenarioError, match=match):
        AdaptiveController(model, gains(**kw), radius=0.04)


@pytest.mark.parametrize(
    ("theta", "n_hat", "match"),
    [
        ([1e-4, 0.36], [1.0, 0.0, 0.0], r"needs 2 components, got 3"),
        ([1e-4, 0.36], [0.0, 0.0], r"must be a non-zero finite vector, got \[0\.0, 0\.0\]"),
        ([1e-4, 0.36], [np.nan, 1.0], r"must be a non-zero finite vector"),
        ([1e-4, 0.36], [0.5, 0.0], r"lies outside S: \|\|n_hat\(0\)\|\|\^2 = 0\.25 < epsilon = 0\.5"),
        ([0.0, 0.36], [1.0, 0.0], r"theta_hat must be \[theta0 > 0, theta1\]"),
        ([1e-4], [1.0, 0.0], r"theta_hat must be \[theta0 > 0, theta1\]"),
    ],
)
def test_controller_init_validation(theta, n_hat, match):
    ctrl = AdaptiveController(PlanarTwoLink(), gains(), radius=0.04)
    with pytest.raises(ScenarioError, match=match):
        ctrl.init(theta, n_hat)


def test_controller_init_keeps_n0():
    ctrl = AdaptiveController(PlanarTwoLink(), gains(), radius=0.04)
    st0 = ctrl.init([1 / 9500, 0.36], [1.0, 0.0], 0.45)
    np.testing.assert_array_equal(st0.n0, [1.0, 0.0])
    np.testing.assert_array_equal(st0.as_vector(), [1 / 9500, 0.36, 1.0, 0.0, 0.45])
    again = st0.from_vector(st0.as_vector() + 1.0)
    np.testing.assert_array_equal(again.n0, st0.n0)
    np.testing.assert_array_equal(again.n_hat, [2.0, 1.0])


def test_p_r_ddot_matches_finite_difference_for_a_nonlinear_law_and_varying_fd():
    """mu = 1.5 with f_d = 9 + 3 cos t: the Remark 2 terms h, h', h'' enter p_r_ddot."""
    setup = ac.build(ac.load_scenario("paper", {"contact.exponent": 1.5, "simulation.duration": 0.3}))
    assert setup.controller.mu == 1.5
    s = setup
    res = ac.simulate(s.plant, s.controller, s.references, s.initial, 0.3, ac.ContinuousTime(output_dt=1e-4))
    assert res.completed
    centres = np.arange(1, res.t.size - 1, 5)
    err, scale = central_difference_check(setup, res, centres)
    assert scale > 0.1
    assert err < 5e-4 * max(1.0, scale / 3.8)
