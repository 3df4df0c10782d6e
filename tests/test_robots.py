"""Rigid-body properties of the analytic robot models, checked against finite differences.

Every robot provides M(q), C(q, qd) (Christoffel form), g(q), fk(q), J(q), Jdot(q, qd); the checks
below hold for any correct model, over many random states.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from adaptive_contact import ScenarioError
from adaptive_contact.robots import CartesianRobot, PlanarTwoLink
from adaptive_contact.robots.base import fk_many

H = 1e-6  # central-difference step (rad or m); truncation ~1e-12, round-off ~1e-10


def planar_potential(robot: PlanarTwoLink, q) -> float:
    """Gravity potential of the two-link arm in a vertical plane (gravity along -y), J.

    Link 1's centre of mass is at height lc1 sin q1, link 2's at l1 sin q1 + lc2 sin(q1 + q2),
    measured from the base.
    """
    l1, l2, m1, m2, lc1, lc2, _, _, g0 = robot.params[:9]
    return g0 * (m1 * lc1 * np.sin(q[0]) + m2 * (l1 * np.sin(q[0]) + lc2 * np.sin(q[0] + q[1])))


def cartesian_potential(robot: CartesianRobot, q) -> float:
    """Gravity potential of the gantry: the last (vertical) axis carries masses[-1], J."""
    return robot.masses[-1] * robot.g0 * q[-1]


PLANAR = PlanarTwoLink()
PLANAR_OFF_BASE = PlanarTwoLink(link_lengths=(0.4, 0.25), masses=(1.2, 0.5), base=(0.1, -0.2))
CARTESIAN = CartesianRobot(masses=(2.0, 1.5, 1.0))
CARTESIAN_2D = CartesianRobot(masses=(2.0, 1.5), offset=(0.1, 0.3))

ROBOTS = {
    "planar": (PLANAR, planar_potential),
    "planar_off_base": (PLANAR_OFF_BASE, planar_potential),
    "cartesian3": (CARTESIAN, cartesian_potential),
    "cartesian2": (CARTESIAN_2D, cartesian_potential),
}


def random_states(robot, n=40, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        if isinstance(robot, PlanarTwoLink):
            q = rng.uniform(-np.pi, np.pi, 2)
        else:
            q = rng.uniform(-0.5, 0.5, robot.n_joints)
        yield q, rng.normal(0.0, 2.0, robot.n_joints)


def central(fun, x, direction, h=H):
    return (np.asarray(fun(x + h * direction)) - np.asarray(fun(x - h * direction))) / (2 * h)


@pytest.fixture(params=list(ROBOTS), ids=list(ROBOTS))
def robot_and_potential(request):
    return ROBOTS[request.param]


def test_mass_matrix_symmetric_positive_definite(robot_and_potential):
    robot, _ = robot_and_potential
    for q, _ in random_states(robot):
        M = robot.mass_matrix(q)
        assert M.shape == (robot.n_joints, robot.n_joints)
        np.testing.assert_allclose(M, M.T, rtol=0, atol=1e-14)
        assert np.min(np.linalg.eigvalsh(M)) > 1e-6


def planar_com_positions(robot: PlanarTwoLink, q) -> np.ndarray:
    """Centres of mass of the two links, (2, 2): rows are link 1, link 2 (m)."""
    l1, _, _, _, lc1, lc2 = robot.params[:6]
    base = np.asarray(robot.base)
    a1, a12 = np.array([np.cos(q[0]), np.sin(q[0])]), np.array([np.cos(q[0] + q[1]), np.sin(q[0] + q[1])])
    return np.array([base + lc1 * a1, base + l1 * a1 + lc2 * a12])


@pytest.mark.parametrize("robot", [PLANAR, PLANAR_OFF_BASE], ids=["paper", "off_base"])
def test_planar_mass_matrix_is_the_links_kinetic_energy(robot):
    """M = sum_i m_i Jc_i^T Jc_i + I_i w_i w_i^T, with Jc_i the (finite-difference) Jacobian of
    link i's centre of mass and w_1 = [1, 0], w_2 = [1, 1] its angular-velocity map."""
    _, _, m1, m2, _, _, I1, I2 = robot.params[:8]
    w1, w2 = np.array([1.0, 0.0]), np.array([1.0, 1.0])
    for q, _ in random_states(robot, n=10):
        Jc = [
            np.column_stack(
                [central(lambda x, i=i: planar_com_positions(robot, x)[i], q, e) for e in np.eye(2)]
            )
            for i in range(2)
        ]
        M = m1 * Jc[0].T @ Jc[0] + I1 * np.outer(w1, w1) + m2 * Jc[1].T @ Jc[1] + I2 * np.outer(w2, w2)
        np.testing.assert_allclose(robot.mass_matrix(q), M, atol=1e-9)


def test_cartesian_mass_matrix_is_the_moved_masses():
    np.testing.assert_array_equal(CARTESIAN.mass_matrix(np.zeros(3)), np.diag([2.0, 1.5, 1.0]))
    np.testing.assert_array_equal(CARTESIAN.gravity(np.zeros(3)), [0.0, 0.0, 9.81])


def test_mdot_minus_2c_is_skew_symmetric(robot_and_potential):
    robot, _ = robot_and_potential
    for q, qd in random_states(robot):
        Mdot = central(robot.mass_matrix, q, qd)  # d/dt M(q(t)) with q' = qd
        N = Mdot - 2.0 * robot.coriolis(q, qd)
        np.testing.assert_allclose(N + N.T, 0.0, atol=1e-7)


def test_coriolis_matches_lagrangian(robot_and_potential):
    """C qd = Mdot qd - (1/2) d/dq (qd^T M(q) qd): Euler-Lagrange, not only skew-symmetry."""
    robot, _ = robot_and_potential
    n = robot.n_joints
    for q, qd in random_states(robot):
        Mdot = central(robot.mass_matrix, q, qd)
        grad_T = np.array([central(lambda x, v=qd: v @ robot.mass_matrix(x) @ v, q, e) for e in np.eye(n)])
        np.testing.assert_allclose(robot.coriolis(q, qd) @ qd, Mdot @ qd - 0.5 * grad_T, atol=1e-7)


def test_gravity_is_gradient_of_potential(robot_and_potential):
    robot, potential = robot_and_potential
    n = robot.n_joints
    for q, _ in random_states(robot):
        grad = np.array([central(lambda x: potential(robot, x), q, e) for e in np.eye(n)])
        np.testing.assert_allclose(robot.gravity(q), grad, atol=1e-7)


def test_jacobian_matches_finite_difference_of_fk(robot_and_potential):
    robot, _ = robot_and_potential
    n = robot.n_joints
    for q, _ in random_states(robot):
        J_fd = np.column_stack([central(robot.fk, q, e) for e in np.eye(n)])
        J = robot.jacobian(q)
        assert J.shape == (robot.task_dim, n)
        np.testing.assert_allclose(J, J_fd, atol=1e-8)


def test_jacobian_dot_matches_finite_difference(robot_and_potential):
    robot, _ = robot_and_potential
    for q, qd in random_states(robot):
        Jdot_fd = central(robot.jacobian, q, qd)  # d/dt J(q(t)) with q' = qd
        np.testing.assert_allclose(robot.jacobian_dot(q, qd), Jdot_fd, atol=1e-7)
        # d/dt [J(q) qd] along qd, qd held fixed: the velocity-product acceleration Jdot qd
        np.testing.assert_allclose(
            robot.jacobian_dot(q, qd) @ qd, central(lambda x, v=qd: robot.jacobian(x) @ v, q, qd), atol=1e-7
        )


def test_jdot_qdot_consistent(robot_and_potential):
    """jdot_qdot = Jdot qd = d^2/dh^2 fk(q + h qd) at h = 0."""
    robot, _ = robot_and_potential
    h = 1e-4
    for q, qd in random_states(robot):
        jq = robot.jdot_qdot(q, qd)
        np.testing.assert_allclose(jq, robot.jacobian_dot(q, qd) @ qd, rtol=0, atol=1e-14)
        second = (robot.fk(q + h * qd) - 2 * robot.fk(q) + robot.fk(q - h * qd)) / h**2
        np.testing.assert_allclose(jq, second, atol=1e-5)


def test_terms_agree_with_single_accessors(robot_and_potential):
    robot, _ = robot_and_potential
    for q, qd in random_states(robot, n=5):
        M, C, g, p, J, Jdot = robot.terms(q, qd)
        np.testing.assert_array_equal(M, robot.mass_matrix(q))
        np.testing.assert_array_equal(C, robot.coriolis(q, qd))
        np.testing.assert_array_equal(g, robot.gravity(q))
        np.testing.assert_array_equal(p, robot.fk(q))
        np.testing.assert_array_equal(J, robot.jacobian(q))
        np.testing.assert_array_equal(Jdot, robot.jacobian_dot(q, qd))
        assert robot.kinetic_energy(q, qd) == pytest.approx(0.5 * qd @ M @ qd, rel=1e-14)


def test_fk_many_is_fk_row_by_row(robot_and_potential):
    """The vectorised forward kinematics (the compiled MuJoCo loop's result) equals fk per
    sample; a robot without its own falls back to fk per row."""
    robot, _ = robot_and_potential
    Q = np.array([q for q, _ in random_states(robot, n=25, seed=3)])
    rows = np.array([robot.fk(q) for q in Q])
    np.testing.assert_allclose(robot.fk_many(Q), rows, rtol=0, atol=1e-15)

    class RowByRow:  # fk only
        task_dim = robot.task_dim
        fk = robot.fk

    np.testing.assert_array_equal(fk_many(RowByRow(), Q), rows)
    assert fk_many(RowByRow(), Q[:0]).shape == (0, robot.task_dim)


@pytest.mark.parametrize("seed", [1, 2])
def test_unforced_undamped_arm_conserves_energy(robot_and_potential, seed):
    """tau = 0, no contact: M qdd + C qd + g = 0 keeps kinetic + potential energy constant."""
    robot, potential = robot_and_potential
    n = robot.n_joints
    q0, qd0 = next(random_states(robot, n=1, seed=seed))

    def rhs(t, x):
        q, qd = x[:n], x[n:]
        M, C, g, *_ = robot.terms(q, qd)
        return np.concatenate([qd, np.linalg.solve(M, -C @ qd - g)])

    sol = solve_ivp(
        rhs,
        (0.0, 2.0),
        np.concatenate([q0, qd0]),
        method="DOP853",
        rtol=1e-12,
        atol=1e-12,
        dense_output=False,
    )
    assert sol.success
    E = np.array([robot.kinetic_energy(x[:n], x[n:]) + potential(robot, x[:n]) for x in sol.y.T])
    swing = np.ptp([potential(robot, x[:n]) for x in sol.y.T])
    assert swing > 0.05  # the arm really moves through the gravity field
    np.testing.assert_allclose(E, E[0], rtol=0, atol=1e-8 * max(1.0, abs(E[0]), swing))


@pytest.mark.parametrize("robot", [PLANAR, PLANAR_OFF_BASE], ids=["paper", "off_base"])
def test_planar_inverse_kinematics_round_trip_both_branches(robot):
    rng = np.random.default_rng(3)
    l1, l2 = robot.params[:2]
    base = np.asarray(robot.base)
    for _ in range(50):
        q = np.array([rng.uniform(-np.pi, np.pi), rng.uniform(0.1, np.pi - 0.1) * rng.choice([-1, 1])])
        p = robot.fk(q)
        up, down = robot.inverse_kinematics(p, "up"), robot.inverse_kinematics(p, "down")
        np.testing.assert_allclose(robot.fk(up), p, atol=1e-12)
        np.testing.assert_allclose(robot.fk(down), p, atol=1e-12)
        assert up[1] <= 0 <= down[1]
        same = up if q[1] < 0 else down
        np.testing.assert_allclose(np.angle(np.exp(1j * (same - q))), 0.0, atol=1e-9)
        assert np.linalg.norm(p - base) <= l1 + l2


@pytest.mark.parametrize("distance", [0.6, 0.501, 0.099, 0.0])
def test_planar_inverse_kinematics_out_of_reach(distance):
    robot = PLANAR  # reaches 0.1 .. 0.5 m from the base
    with pytest.raises(ScenarioError, match="out of reach") as exc:
        robot.inverse_kinematics([distance * np.cos(0.7), distance * np.sin(0.7)])
    assert "0.1000..0.5000 m" in str(exc.value)


def test_planar_inverse_kinematics_rejects_unknown_branch():
    with pytest.raises(ScenarioError, match="elbow must be 'up'"):
        PLANAR.inverse_kinematics([0.3, 0.2], "sideways")


def test_cartesian_inverse_kinematics_round_trip():
    robot = CartesianRobot(masses=(2.0, 1.5, 1.0), offset=(0.1, -0.2, 0.3))
    p = np.array([0.5, 0.2, 0.1])
    q = robot.inverse_kinematics(p)
    np.testing.assert_allclose(robot.fk(q), p, atol=1e-15)
    np.testing.assert_array_equal(robot.jacobian(q), np.eye(3))


def test_paper_arm_terms_at_a_known_pose():
    """Hand-evaluated values at q = [0, pi/2], qd = [1, 0] for the paper's arm (l = 0.3, 0.2;
    m = 0.8, 0.6; uniform rods), and the rigid-body properties of all six terms at that pose.

    With h = -m2 l1 lc2 sin q2 = -0.018 kg m^2: C = [[h qd2, h (qd1 + qd2)], [-h qd1, 0]];
    the tip is at (l1, l2), J = [[-l2, -l2], [l1, 0]], and with qd2 = 0 the arm turns rigidly
    about the base, so Jdot qd = -qd1^2 p (centripetal).
    """
    q, qd = np.array([0.0, np.pi / 2]), np.array([1.0, 0.0])
    M, C, g, p, J, Jdot = PLANAR.terms(q, qd)
    m1, m2, l1, l2 = 0.8, 0.6, 0.3, 0.2
    I1, I2 = m1 * l1**2 / 12, m2 * l2**2 / 12
    h = -m2 * l1 * (l2 / 2)
    np.testing.assert_allclose(M[1, 1], m2 * (l2 / 2) ** 2 + I2)
    np.testing.assert_allclose(M[0, 1], m2 * (l2 / 2) ** 2 + I2)  # cos q2 = 0
    np.testing.assert_allclose(M[0, 0], m1 * (l1 / 2) ** 2 + I1 + m2 * (l1**2 + (l2 / 2) ** 2) + I2)
    np.testing.assert_allclose(g, [(m1 * l1 / 2 + m2 * l1) * 9.81, 0.0], atol=1e-12)
    np.testing.assert_allclose(p, [l1, l2], atol=1e-15)
    np.testing.assert_allclose(C, [[0.0, h], [-h, 0.0]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(J, [[-l2, -l2], [l1, 0.0]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(Jdot, [[-l1, 0.0], [-l2, -l2]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(Jdot @ qd, -p, rtol=0, atol=1e-15)

    # The same terms against their definitions, at this pose, for qd = [1, 0] (Mdot = 0 there)
    # and for a velocity that moves the elbow (Mdot != 0). Tolerances: central differences with
    # h = 1e-6 are exact to ~1e-10 here; the terms are O(0.01..1).
    np.testing.assert_allclose(M, M.T, rtol=0, atol=1e-15)
    assert np.min(np.linalg.eigvalsh(M)) > 1e-3  # smallest eigenvalue 7.2e-3 kg m^2
    J_fd = np.column_stack([central(PLANAR.fk, q, e) for e in np.eye(2)])
    np.testing.assert_allclose(J, J_fd, rtol=0, atol=1e-8)
    for v in (qd, np.array([0.7, -1.3])):
        _, C_v, _, _, _, Jdot_v = PLANAR.terms(q, v)
        Mdot = central(PLANAR.mass_matrix, q, v)  # d/dt M(q(t)) with q' = v
        N = Mdot - 2.0 * C_v
        np.testing.assert_allclose(N + N.T, 0.0, rtol=0, atol=1e-8)
        np.testing.assert_allclose(Jdot_v, central(PLANAR.jacobian, q, v), rtol=0, atol=1e-8)
        np.testing.assert_allclose(
            Jdot_v @ v, central(lambda x, w=v: PLANAR.jacobian(x) @ w, q, v), rtol=0, atol=1e-8
        )
    assert np.abs(central(PLANAR.mass_matrix, q, np.array([0.7, -1.3]))).max() > 1e-2  # Mdot != 0


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: PlanarTwoLink(link_lengths=(0.3, 0.0)), r"link_lengths must be > 0"),
        (lambda: PlanarTwoLink(masses=(-1.0, 0.6)), r"masses must be > 0"),
        (lambda: PlanarTwoLink(inertias=(-0.1, 0.0)), r"inertias must be >= 0"),
        (lambda: CartesianRobot(masses=(1.0,)), r"2 or 3 axes, got 1"),
        (lambda: CartesianRobot(masses=(1.0, 0.0)), r"masses must be > 0"),
        (lambda: CartesianRobot(masses=(1.0, 2.0), offset=(0.0, 0.0, 0.0)), r"offset needs 2 entries"),
    ],
)
def test_robot_constructor_validation(make, match):
    with pytest.raises(ScenarioError, match=match):
        make()
