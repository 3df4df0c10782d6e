"""Arms from URDF through Pinocchio: the same robot interface as the analytic models."""

import numpy as np
import pytest

from adaptive_contact import SampledData
from adaptive_contact.errors import ScenarioError
from adaptive_contact.robots import PlanarTwoLink
from adaptive_contact.robots.urdf import UrdfRobot, example_robot_data_root, urdf_path
from adaptive_contact.scenarios import build, load_scenario

# the compiled law of the URDF arms (and the loops), loaded or compiled once under the suite's
# lock before this module's runs
pytestmark = pytest.mark.usefixtures("compiled_loop")

pytest.importorskip("pinocchio")

RNG = np.random.default_rng(12)


@pytest.fixture(autouse=True)
def _seeded_draws():
    """Each test's draws start from the same seed, whichever tests its xdist worker ran before."""
    RNG.bit_generator.state = np.random.default_rng(12).bit_generator.state


WRISTS = (("wrist_1_joint", -np.pi / 2), ("wrist_2_joint", -np.pi / 2))


def states(n, count=10, scale=2.5):
    for _ in range(count):
        yield RNG.uniform(-scale, scale, n), RNG.uniform(-scale, scale, n)


def test_the_planar_urdf_is_the_analytic_planar_arm():
    """M, C, g, p, J and Jdot of the project's planar URDF equal PlanarTwoLink's to 1e-10."""
    analytic = PlanarTwoLink()
    urdf = UrdfRobot("planar_2link", "tip", gravity_world=(0.0, -9.81, 0.0), axes=(0, 1))
    assert (urdf.n_joints, urdf.task_dim, urdf.position_dim) == (2, 2, 2)
    for q, qd in states(2, 25):
        for name, a, b in zip(
            ("M", "C", "g", "p", "J", "Jdot"), analytic.terms(q, qd), urdf.terms(q, qd), strict=True
        ):
            np.testing.assert_allclose(b, a, atol=1e-10, err_msg=name)
        np.testing.assert_allclose(urdf.jdot_qdot(q, qd), analytic.jdot_qdot(q, qd), atol=1e-10)


@pytest.fixture(scope="module")
def arms():
    example_robot_data_root()  # the robots extra is installed by make test
    return {
        "ur5": UrdfRobot("ur5", "tool0", tip_offset=(0.0, 0.0, 0.03)),
        "panda": UrdfRobot(
            "panda",
            "panda_hand",
            tip_offset=(0.0, 0.0, 0.1),
            joints=tuple(f"panda_joint{i}" for i in range(1, 8)),
        ),
        "arm3": UrdfRobot("arm3", "tool"),
    }


@pytest.mark.parametrize("name", ["ur5", "panda", "arm3"])
def test_mdot_minus_2c_is_skew_and_jdot_is_the_derivative_of_j(arms, name):
    """Mdot - 2C skew-symmetric (the property the proof uses), Jdot the time derivative of J
    along qd (central differences), and Jdot qd the tip's classical acceleration."""
    robot = arms[name]
    h = 1e-6
    for q, qd in states(robot.n_joints, 6, 1.5):
        M, C, g, p, J, Jdot = robot.terms(q, qd)
        np.testing.assert_allclose(M, M.T, atol=1e-12)
        assert np.all(np.linalg.eigvalsh(M) > 0)
        Mdot = (robot.mass_matrix(q + h * qd) - robot.mass_matrix(q - h * qd)) / (2 * h)
        S = Mdot - 2 * C
        assert np.max(np.abs(S + S.T)) < 1e-7 * max(1.0, np.max(np.abs(M)))
        J_fd = (robot.jacobian(q + h * qd) - robot.jacobian(q - h * qd)) / (2 * h)
        np.testing.assert_allclose(Jdot, J_fd, atol=1e-7)
        np.testing.assert_allclose(Jdot @ qd, robot.classical_acceleration(q, qd), atol=1e-10)
        tau = RNG.normal(size=robot.n_joints)
        np.testing.assert_allclose(
            robot.forward_dynamics(q, qd, tau), np.linalg.solve(M, tau - C @ qd - g), atol=1e-8
        )


def test_the_panda_fingers_are_locked_and_limits_come_from_the_urdf(arms):
    panda = arms["panda"]
    assert panda.n_joints == 7 and not any("finger" in j for j in panda.joint_names)
    assert np.all(panda.effort_limit > 0) and panda.effort_limit.size == 7


def test_inverse_kinematics_places_the_tip_within_the_limits(arms):
    robot = UrdfRobot(
        "ur5", "tool0", joints=("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint"), locked=WRISTS
    )
    q = robot.inverse_kinematics(np.array([0.4, 0.2, 0.15]))
    np.testing.assert_allclose(robot.fk(q), [0.4, 0.2, 0.15], atol=1e-9)
    with pytest.raises(ScenarioError, match="out of reach"):
        robot.inverse_kinematics(np.array([3.0, 0.0, 0.0]))


def test_a_3d_arm_keeps_the_lyapunov_identity_along_a_continuous_run(tmp_path):
    """The 3-joint arm (non-redundant, J square) under the paper's controller: V(t) - V(0) +
    int W dt = 0 to the integrator's tolerance, and the run converges."""
    f = tmp_path / "arm3.toml"
    f.write_text(
        'extends = "cartesian3d"\n[robot]\ntype = "urdf"\nurdf = "arm3"\ntip_frame = "tool"\n'
        "[controller]\nD = [12.0, 10.0, 8.0]\n"
    )
    record = build(load_scenario(f, {"simulation.duration": 3.0})).run()
    m = record.metrics
    assert m["lyapunov_identity_max_error"] < 1e-8
    assert m["V_non_increasing"] and record.outcome == "converged", record.reason


@pytest.mark.parametrize("mode", [None, SampledData(1000.0)], ids=["continuous", "1kHz"])
def test_the_ur5_on_the_tilted_table_converges(mode):
    record = build(load_scenario("ur5-tilted-table")).run(mode)
    assert record.outcome == "converged", record.reason
    m = record.metrics
    assert not m["contact_lost"] and m["final_normal_angle_error_deg"] < 1.0
    assert m["max_abs_torque_Nm"] < 150.0  # the UR5 URDF's effort limit of its three driven joints


def test_a_urdf_scenario_runs_on_the_reference_engine_when_asked_for_auto():
    setup = build(
        load_scenario("ur5-tilted-table", {"simulation.duration": 0.05, "simulation.mode": "sampled"})
    )
    from adaptive_contact import run

    record = run(setup, engine="auto")
    assert record.engine == "reference" and record.outcome.completed
    failed = run(setup, engine="compiled")
    assert failed.outcome == "failed" and "UrdfRobot" in failed.reason


@pytest.mark.parametrize(
    ("robot", "says"),
    [
        ({"urdf": "ur6"}, "did you mean 'ur5'"),
        ({"urdf": "ur5", "tip_frame": "tool1"}, "unknown tip_frame 'tool1' (did you mean 'tool0'?)"),
        ({"urdf": "ur5", "joints": ["elbow"]}, "unknown joint 'elbow' (did you mean 'elbow_joint'?)"),
        (
            {"urdf": "ur5", "orientation_rpy_deg": [180.0, 0.0, 0.0]},
            "the arm drives 3 joints but the task has 6 coordinates: it cannot serve this task",
        ),
    ],
)
def test_bad_urdf_input_is_one_line(robot, says):
    overrides = {f"robot.{k}": v for k, v in robot.items()}
    with pytest.raises(ScenarioError) as exc:
        build(load_scenario("ur5-tilted-table", overrides))
    assert says in str(exc.value) and "\n" not in str(exc.value)


def test_a_urdf_that_does_not_parse_says_so(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'></robot>")
    f = tmp_path / "s.toml"
    f.write_text('extends = "ur5-tilted-table"\n[robot]\nurdf = "bad.urdf"\n')  # relative to s.toml
    with pytest.raises(ScenarioError, match="does not parse") as exc:
        build(load_scenario(f))
    assert "\n" not in str(exc.value)
    assert urdf_path("arm3").is_file()


@pytest.mark.parametrize("name", ["ur5", "panda", "arm3"])
def test_the_mujoco_plant_of_a_urdf_arm_is_the_pinocchio_model(arms, name):
    """The MuJoCo model is written from the same URDF (through Pinocchio's model of it): its
    mass matrix, bias force C qd + g and fingertip position equal Pinocchio's to 1e-12
    (measured: about 1e-15 relative) at random states."""
    from adaptive_contact.contact import ContactModel, FlatSurface
    from adaptive_contact.plants.mujoco_plant import MujocoPlant

    robot = arms[name]
    contact = ContactModel(FlatSurface(np.array([0.0, 0.0, -1.0]), np.array([0.4, 0.1, 0.1])), 0.02, 1e4)
    plant = MujocoPlant(robot, contact)
    for q, qd in states(robot.n_joints, 8, 2.0):
        M, C, g, p, _, _ = robot.terms(q, qd)
        np.testing.assert_allclose(plant.mass_matrix(q), M, rtol=0, atol=1e-12 * np.max(np.abs(M)))
        bias = C @ qd + g
        np.testing.assert_allclose(
            plant.bias_force(q, qd), bias, rtol=0, atol=1e-12 * max(1.0, np.max(np.abs(bias)))
        )
        np.testing.assert_allclose(plant.tip_position(q), p, atol=1e-12)


def test_the_ur5_on_the_tilted_table_converges_on_mujoco():
    from adaptive_contact.metrics import compute_metrics
    from adaptive_contact.plants.mujoco_plant import simulate_on_mujoco

    result = simulate_on_mujoco(build(load_scenario("ur5-tilted-table", {"simulation.mode": "sampled"})))
    assert result.meta.get("plant") == "mujoco"
    m = compute_metrics(result)
    assert m["outcome"] == "converged", m["reason"]
    assert not m["contact_lost"] and m["max_abs_torque_Nm"] < 150.0


def test_the_ur5_tilts_campaign_runs_every_draw_on_the_reference_engine(tmp_path):
    """The shipped 64-run campaign (table tilts 0 to 40 deg about random axes x stiffness), each
    run cut to 50 ms: every draw builds (the tilted contact point stays on the surface, the
    normal inside S) and runs on the reference engine, which engine auto picks for URDF arms."""
    import pyarrow.parquet as pq

    from adaptive_contact import campaign

    camp = campaign.load_campaign("ur5_tilts", overrides={"simulation.duration": 0.05})
    summary = campaign.run_campaign(camp, tmp_path / "ut", workers=2, engine="auto")
    table = pq.read_table(tmp_path / "ut" / "results.parquet").to_pandas()
    assert summary["runs"] == len(table) == 64
    assert set(table["engine"]) == {"reference"}
    assert not set(table["outcome"]) & {"invalid", "failed", "diverged"}, table["reason"].tolist()
    normals = table[["surface.normal.0", "surface.normal.1"]].to_numpy()
    tilt = np.degrees(np.arctan(np.hypot(normals[:, 0], normals[:, 1])))
    assert tilt.max() <= 40.4 and tilt.min() < 10.0


def test_the_paper_run_on_the_planar_urdf_is_the_paper_run(tmp_path):
    """One controller for every robot: the paper's scenario with its arm given as the project's
    planar URDF (through Pinocchio) follows the analytic arm's run to round-off."""
    f = tmp_path / "paper_urdf.toml"
    f.write_text(
        'extends = "paper"\n[robot]\ntype = "urdf"\nurdf = "planar_2link"\ntip_frame = "tip"\n'
        'plane = "xy"\ngravity = [0.0, -9.81, 0.0]\n'
    )
    overrides = {"simulation.mode": "sampled", "simulation.duration": 1.0}
    paper = build(load_scenario("paper", overrides))
    analytic = paper.simulate()
    same_start = {**overrides, "initial": {"joints": paper.initial.q.tolist()}}  # the elbow-up branch
    urdf = build(load_scenario(f, same_start)).simulate()
    np.testing.assert_allclose(urdf.q, analytic.q, atol=1e-9)
    np.testing.assert_allclose(urdf.f, analytic.f, atol=1e-7)
    np.testing.assert_allclose(urdf.u, analytic.u, atol=1e-7)


def test_a_redundant_arm_holds_its_extra_joints_in_the_task(tmp_path):
    """All six UR5 joints driven for a 3-D position task: the three wrist joints join the task
    as posture rows (n = [n_s; 0] is zero on them), J is square, and along a continuous run
    dV/dt = -W holds to the integrator's tolerance while the wrists stay near their posture."""
    f = tmp_path / "ur5_6.toml"
    f.write_text(
        'extends = "ur5-tilted-table"\n[robot]\n'
        'joints = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", '
        '"wrist_2_joint", "wrist_3_joint"]\nlocked = {}\n'
        'posture = ["wrist_1_joint", "wrist_2_joint", "wrist_3_joint"]\n'
        "[controller]\nD = [80.0, 80.0, 40.0, 10.0, 10.0, 5.0]\n"
    )
    setup = build(load_scenario(f, {"simulation.duration": 1.0}))
    assert (setup.robot.n_joints, setup.robot.task_dim, setup.robot.position_dim) == (6, 6, 3)
    np.testing.assert_array_equal(setup.references.at(0.3).pd[3:], setup.initial.q[3:])
    record = setup.run()
    m = record.metrics
    assert record.outcome.completed and not m["contact_lost"]
    assert m["lyapunov_identity_max_error"] < 1e-8 and m["V_non_increasing"]
    assert np.max(np.abs(record.result.q[:, 3:] - setup.initial.q[3:])) < 0.05
    with pytest.raises(ScenarioError, match="posture joint 'wrist_4_joint' is not a driven joint"):
        build(load_scenario(f, {"robot.posture": ["wrist_4_joint"]}))


PANDA_ARM = tuple(f"panda_joint{i}" for i in range(1, 8))


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_a_pose_task_appends_true_orientation_coordinates(name):
    """A pose task (m = 6, d = 3): p = [tip; log(R_ref^T R)], whose Jacobian (central
    differences of fk) is J and whose time derivative along qd is Jdot, for the square UR5 and
    the redundant Panda; Jr^-1 is Pinocchio's Jlog3."""
    import pinocchio as pin

    from adaptive_contact.robots.urdf import right_jacobian_inverse

    tip = ("tool0", None) if name == "ur5" else ("panda_hand", PANDA_ARM)
    robot = UrdfRobot(name, tip[0], (0.0, 0.0, 0.05), tip[1], orientation=(3.0, 0.2, 0.4))
    assert (robot.task_dim, robot.position_dim) == (6, 3)
    n, h = robot.n_joints, 1e-6
    for q, qd in states(n, 5, 1.2):
        _, _, _, p, J, Jdot = robot.terms(q, qd)
        np.testing.assert_array_equal(p, robot.fk(q))
        J_fd = np.column_stack([(robot.fk(q + h * e) - robot.fk(q - h * e)) / (2 * h) for e in np.eye(n)])
        np.testing.assert_allclose(J, J_fd, atol=1e-7)
        Jdot_fd = (robot.jacobian(q + h * qd) - robot.jacobian(q - h * qd)) / (2 * h)
        np.testing.assert_allclose(Jdot, Jdot_fd, atol=1e-7)
    # log3 returns the rotation vector of norm <= pi: the comparison holds on that ball, where the
    # controller's log(R_ref^T R) lies
    axes = RNG.normal(size=(6, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    for phi in axes * np.array([1e-5, 0.3, 1.0, 2.0, 2.9, 3.1])[:, None]:
        np.testing.assert_allclose(right_jacobian_inverse(phi), pin.Jlog3(pin.exp3(phi)), atol=1e-12)


@pytest.mark.parametrize("rho", [0.0, 0.4])
def test_the_redundant_rates_are_a_weighted_pseudo_inverse_with_their_exact_derivative(rho):
    """law.resolve_into along J(t), z(t), v(t) linear in t: J qr' = v (without damping), and the
    second call with b = z' + W Jdot^T lam, v' - Jdot qr' gives d/dt qr' (central differences),
    damped or not."""
    from adaptive_contact.controller import law

    m, n = 3, 5
    J0, J1 = RNG.normal(size=(m, n)), RNG.normal(size=(m, n))
    z0, z1, v0, v1 = RNG.normal(size=n), RNG.normal(size=n), RNG.normal(size=m), RNG.normal(size=m)
    w = RNG.uniform(0.5, 2.0, n)

    def rates(t):
        J, A, lu = J0 + t * J1, np.empty((m, m)), np.empty((m, m))
        law.weighted_gram_into(J, w, A, lu)
        A += rho**2 * np.eye(m)
        lam, out = np.empty(m), np.empty(n)
        law.resolve_into(J, w, A, lu, z0 + t * z1, v0 + t * v1, lam, np.empty(m), out)
        return out, lam, J, A

    t, h = 0.3, 1e-6
    qr, lam, J, A = rates(t)
    if rho == 0.0:
        np.testing.assert_allclose(J @ qr, v0 + t * v1, atol=1e-12)
    b = z1 + w * (J1.T @ lam)
    qr_dot = np.empty(n)
    law.resolve_into(J, w, A, np.empty((m, m)), b, v1 - J1 @ qr, np.empty(m), np.empty(m), qr_dot)
    np.testing.assert_allclose(qr_dot, (rates(t + h)[0] - rates(t - h)[0]) / (2 * h), atol=1e-8)


def test_the_panda_pose_task_keeps_the_lyapunov_identity_while_redundant():
    """The Panda (7 joints) on its 6-D pose task, resolved by the weighted pseudo-inverse with a
    null-space return to the initial posture: along a continuous run V(t) - V(0) + int W dt = 0
    to the integrator's tolerance, V never rises, and the tool holds its orientation."""
    setup = build(load_scenario("panda-wipe", {"simulation.duration": 1.0}))
    assert (setup.robot.n_joints, setup.robot.task_dim) == (7, 6)
    record = setup.run()
    m = record.metrics
    assert record.outcome.completed and not m["contact_lost"], record.reason
    assert m["lyapunov_identity_max_error"] < 1e-8 and m["V_non_increasing"]
    assert np.degrees(np.max(np.abs(record.result.p[:, 3:]))) < 2.0
    assert set(np.unique(record.result.status)) == {0.0}


def test_the_panda_wipes_the_tilted_board_at_1khz():
    record = build(load_scenario("panda-wipe")).run(SampledData(1000.0))
    assert record.outcome == "converged", record.reason
    m = record.metrics
    assert not m["contact_lost"] and m["final_normal_angle_error_deg"] < 1.0
    tau = np.max(np.abs(record.result.u), axis=0)
    assert np.all(tau < record.result.meta["effort_limit"])  # 87 N m, and 12 N m at the wrist


def test_the_panda_wipes_the_tilted_board_on_mujoco():
    from adaptive_contact.metrics import compute_metrics
    from adaptive_contact.plants.mujoco_plant import simulate_on_mujoco

    result = simulate_on_mujoco(build(load_scenario("panda-wipe", {"simulation.mode": "sampled"})))
    m = compute_metrics(result)
    assert m["outcome"] == "converged", m["reason"]
    assert not m["contact_lost"] and np.all(np.max(np.abs(result.u), axis=0) < result.meta["effort_limit"])


def test_near_a_singularity_damped_least_squares_keeps_the_run_going(tmp_path):
    """The planar URDF arm sent along the surface past its reach: it stretches out. With the
    URDF default damping the run goes on to its end, the steps where damped least squares acted
    are marked damped_singular in the time series, and the torques stay finite and bounded;
    undamped, the same run blows up before its end."""
    f = tmp_path / "stretch.toml"
    f.write_text(
        'extends = "paper"\n[robot]\ntype = "urdf"\nurdf = "planar_2link"\ntip_frame = "tip"\n'
        'plane = "xy"\ngravity = [0.0, -9.81, 0.0]\n'
        '[reference.position]\ntype = "sinusoid"\noffset = [0.3915, 0.2001]\n'
        "amplitude = [0.0932, -0.3477]\nomega = 1.0\n"
        '[simulation]\nmode = "sampled"\nrate_hz = 1000.0\nduration = 6.0\n'
    )
    from adaptive_contact.controller.adaptive import DAMPED

    damped = build(load_scenario(f)).run()
    res = damped.result
    assert res.t[-1] == pytest.approx(6.0) and not res.stop_reason
    assert np.sum(res.status == DAMPED) > 100 and damped.metrics["status_counts"]["damped_singular"] > 100
    assert np.all(np.isfinite(res.u)) and np.max(np.abs(res.u)) < 100.0
    assert damped.outcome == "contact_lost"  # the surface is out of reach there
    undamped = build(load_scenario(f, {"controller.damping": 0.0})).run()
    assert undamped.outcome == "diverged" and undamped.result.t[-1] < 6.0


def test_the_compiled_law_of_a_urdf_arm_is_the_plain_python_law():
    """URDF arms run the law's kernels compiled by numba (AdaptiveController(compiled=True)):
    the same source as the plain-Python law, so the torque, the next estimates and the rates
    agree to round-off on the redundant pose task of panda-wipe."""
    import dataclasses
    import pickle

    setup = build(load_scenario("panda-wipe", {"simulation.mode": "sampled"}))
    compiled = setup.controller
    assert compiled.compiled
    plain = dataclasses.replace(pickle.loads(pickle.dumps(compiled)), compiled=False)  # as a worker gets it
    state = setup.initial.controller
    for q, qd in states(7, 4, 0.3):
        q = setup.initial.q + q
        meas = setup.plant.measure(setup.plant.reset(q, qd), 0.7)
        ref = setup.references.at(0.7)
        (u1, s1, i1), (u2, s2, i2) = (c.step(state, meas, ref, 1e-3) for c in (plain, compiled))
        np.testing.assert_allclose(u2, u1, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(s2.as_vector(), s1.as_vector(), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(i2["s"], i1["s"], rtol=1e-12, atol=1e-12)
        r1, r2 = (c.evaluate(state, meas, ref)[1].as_vector() for c in (plain, compiled))
        np.testing.assert_allclose(r2, r1, rtol=1e-11, atol=1e-13)


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_the_analytic_plant_of_a_urdf_arm_integrates_aba(arms, name):
    """The analytic plant advances a URDF arm with Pinocchio's aba; its state derivative is
    eq (3) solved with M, C, g, J from the robot's terms."""
    from adaptive_contact.contact import ContactModel, FlatSurface
    from adaptive_contact.plants import AnalyticPlant

    robot = arms[name]
    q0 = RNG.uniform(-1, 1, robot.n_joints)
    p0 = robot.tip_position(q0)
    contact = ContactModel(FlatSurface(np.array([0.0, 0.6, -0.8]), p0 + [0.0, 0.006, -0.008]), 0.02, 3e3)
    plant = AnalyticPlant(robot, contact)
    assert plant._aba
    for q, qd in states(robot.n_joints, 4, 1.0):
        u = RNG.normal(size=robot.n_joints)
        x = np.concatenate([q0 + 0.005 * q, qd])  # the fingertip stays pressed
        M, C, g, p, J, _ = robot.terms(x[: robot.n_joints], qd)
        f = contact.force(p, 0.0)
        qdd = np.linalg.solve(M, u - C @ qd - g - J[:3].T @ contact.surface.normal * f)
        np.testing.assert_allclose(plant.derivative(x, u, 0.0)[robot.n_joints :], qdd, rtol=1e-9, atol=1e-9)


def test_a_square_pose_task_keeps_the_lyapunov_identity(tmp_path):
    """The UR5 with all six joints driven and its tool held pointing down: a non-redundant pose
    task (n = m = 6, J inverted as the paper does). Along a continuous run dV/dt = -W holds to
    the integrator's tolerance and V never rises."""
    f = tmp_path / "ur5_pose.toml"
    f.write_text(
        'extends = "ur5-tilted-table"\n[robot]\n'
        'joints = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", '
        '"wrist_2_joint", "wrist_3_joint"]\nlocked = {}\norientation_rpy_deg = [180.0, 0.0, 0.0]\n'
        "[initial]\ncontact_point = [0.45, 0.15, 0.1]\nforce = 5.0\n"
        "ik_seed_deg = [0.0, -90.0, 90.0, -90.0, -90.0, 0.0]\n"
        "[controller]\nD = [80.0, 80.0, 40.0, 10.0, 10.0, 5.0]\n"
    )
    setup = build(load_scenario(f, {"simulation.duration": 1.0}))
    assert (setup.robot.n_joints, setup.robot.task_dim, setup.controller.redundant) == (6, 6, False)
    record = setup.run()
    m = record.metrics
    assert record.outcome.completed and not m["contact_lost"], record.reason
    assert m["lyapunov_identity_max_error"] < 1e-8 and m["V_non_increasing"]
