"""The MuJoCo plant against the analytic models: inertia, the force-penetration curve, the paper's
run, friction, time-varying surfaces, and a 3-D robot.

Tolerances are the measured differences (docs/mujoco.md) with a margin of about 2x; the default
plant is MuJoCo's semi-implicit Euler at h = 0.1 ms against the analytic plant's RK4 at 1 ms, so
the differences are dominated by Euler's O(h) error (they halve with h).

Run ``python tests/test_mujoco.py`` for the side-by-side cost measurement (not a test).
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("adaptive_contact.plants.mujoco_plant")  # before mujoco: headless GL default

from adaptive_contact.contact import ContactModel, FlatSurface  # noqa: E402
from adaptive_contact.errors import ScenarioError  # noqa: E402
from adaptive_contact.geometry import angle_from_normal  # noqa: E402
from adaptive_contact.metrics import compute_metrics, normal_angle_error_deg  # noqa: E402
from adaptive_contact.outcome import Outcome  # noqa: E402
from adaptive_contact.plants.base import PlantWrapper  # noqa: E402
from adaptive_contact.plants.mujoco_plant import (  # noqa: E402
    IMPEDANCE,
    MujocoOptions,
    MujocoPlant,
    compare_results,
    mjcf,
    realised_stiffness,
    run_both,
    simulate_on_mujoco,
    solref_for,
)
from adaptive_contact.robots import CartesianRobot, PlanarTwoLink  # noqa: E402
from adaptive_contact.scenarios import build, load_scenario  # noqa: E402
from adaptive_contact.simulation import ContinuousTime, SampledData, simulate  # noqa: E402


@pytest.fixture(scope="module")
def paper():
    return build(load_scenario("paper"))


@pytest.fixture(scope="module")
def paper_runs(paper):
    """The paper's run, first 5 s, at 1 kHz on both plants (frictionless MuJoCo)."""
    ra, rm, report = run_both(paper, SampledData(1000.0), duration=5.0)
    return ra, rm, report


def _probe_configuration(setup, dx):
    """Joint positions putting the rigid tip dx (m) into the surface at the initial contact point."""
    s = setup.contact.surface
    p_c = np.asarray(setup.scenario.initial.contact_point, dtype=float)
    return setup.robot.inverse_kinematics(p_c - (setup.contact.radius - dx) * s.normal, "up")


# --- the generated model -----------------------------------------------------------------------
def test_mjcf_is_generated_from_the_models(paper):
    """Another arm, same surface: MuJoCo's fingertip and inertia follow the model, not a file."""
    robot = PlanarTwoLink((0.35, 0.25), (1.1, 0.7), base=(0.05, -0.02))
    plant = MujocoPlant(robot, paper.contact)
    rng = np.random.default_rng(0)
    for q in rng.uniform(-np.pi, np.pi, size=(5, 2)):
        np.testing.assert_allclose(plant.tip_position(q), robot.fk(q), atol=1e-14)
        np.testing.assert_allclose(plant.mass_matrix(q), robot.mass_matrix(q), atol=1e-14)
    assert 'size="0.040000000000000001"' in plant.xml  # the fingertip radius r of the contact


def test_mass_matrix_and_bias_match_the_planar_model(paper):
    plant = MujocoPlant.from_setup(paper)
    rng = np.random.default_rng(1)
    for q, qd in zip(rng.uniform(-np.pi, np.pi, (8, 2)), rng.normal(0, 2, (8, 2)), strict=True):
        M = plant.mass_matrix(q)
        np.testing.assert_allclose(M, paper.robot.mass_matrix(q), rtol=0, atol=1e-14)
        bias = paper.robot.coriolis(q, qd) @ qd + paper.robot.gravity(q)
        np.testing.assert_allclose(plant.bias_force(q, qd), bias, rtol=0, atol=1e-12)


@pytest.mark.parametrize("masses", [(2.0, 1.5, 1.0), (1.0, 2.5, 1.5), (1.2, 1.2, 0.8), (0.7, 1.3)])
def test_mass_matrix_and_gravity_match_the_cartesian_model(masses):
    """Any mass ordering: the chain is generated in decreasing mass (ties allowed)."""
    robot = CartesianRobot(masses)
    n = len(masses)
    normal = np.eye(n)[-1] * -1.0  # a floor below the tip
    contact = ContactModel(FlatSurface(normal, np.full(n, -0.5)), 0.04, 1e4)
    plant = MujocoPlant(robot, contact)
    q = np.linspace(0.1, 0.3, n)
    np.testing.assert_allclose(plant.mass_matrix(q), robot.mass_matrix(q), atol=1e-11)
    np.testing.assert_allclose(plant.bias_force(q, np.ones(n)), robot.gravity(q), atol=1e-10)
    np.testing.assert_allclose(plant.tip_position(q), robot.fk(q), atol=1e-14)


# --- the compliant contact ---------------------------------------------------------------------
def test_solref_mapping_round_trips():
    for k, a_hat, imp in ((1e4, 0.4667, 1e-4), (3e3, 2.0, 0.01), (2.5e5, 0.1, 0.5)):
        ref = solref_for(k, 12.0, a_hat, imp)
        assert realised_stiffness(ref[0], a_hat, imp) == pytest.approx(k, rel=1e-14)
        assert ref[1] == pytest.approx(-12.0 * (1 - imp) * a_hat)


def test_diag_approx_is_the_one_mujoco_uses(paper):
    plant = MujocoPlant.from_setup(paper)
    plant.static_force(_probe_configuration(paper, 1e-3))
    d = plant.data
    assert d.nefc == 1
    assert d.efc_diagA[0] == pytest.approx(plant.diag_approx, rel=1e-12)
    assert d.efc_KBIP[0, 2] == pytest.approx(IMPEDANCE)
    assert d.efc_R[0] == pytest.approx((1 - IMPEDANCE) / IMPEDANCE * plant.diag_approx, rel=1e-12)


@pytest.mark.parametrize("stiffness", [1e4, 3e3])
def test_force_penetration_curve_matches_ks(stiffness):
    """Quasi-static: tip placed dx into the surface, zero velocity, no gravity, no torque; one
    mj_forward each. MuJoCo realises 9993.4 N/m for 1e4 (0.066 % short: the unloaded reading is
    K dx R/(A + R), A the exact inverse inertia along the normal, 3.1 /kg here)."""
    setup = build(load_scenario("paper", {"contact.stiffness": stiffness, "estimates.stiffness": stiffness}))
    plant = MujocoPlant.from_setup(setup)
    dxs = np.linspace(2e-4, 3e-3, 8)
    forces = np.array([plant.static_force(_probe_configuration(setup, dx)) for dx in dxs])
    pen = np.array([setup.contact.deformation(setup.robot.fk(_probe_configuration(setup, dx))) for dx in dxs])
    np.testing.assert_allclose(pen, dxs, atol=1e-12)
    k_fit = float(forces @ dxs / (dxs @ dxs))  # least squares through the origin
    assert abs(k_fit / stiffness - 1) < 1e-3, k_fit
    # linear to 2e-6 of full scale (the factor R/(A + R) moves with the pose, A = A(q))
    assert np.max(np.abs(forces - k_fit * dxs)) < 1e-5 * stiffness * dxs.max()
    # out of contact: no force
    assert plant.static_force(_probe_configuration(setup, -1e-3)) == 0.0


def test_equilibrium_force_is_exact(paper):
    """Held in static equilibrium (gravity on, the torque that balances g and J^T n k_s dx), MuJoCo's
    constraint acceleration is zero and f = k_s dx to round-off: the solref mapping is exact there."""
    plant = MujocoPlant.from_setup(paper)
    for dx in (5e-4, 2e-3):
        q = _probe_configuration(paper, dx)
        f_target = paper.contact.stiffness * dx
        J = paper.robot.jacobian(q)
        u = paper.robot.gravity(q) + J.T @ paper.contact.surface.normal * f_target
        f = plant.static_force(q, gravity=True, u=u)
        assert f == pytest.approx(f_target, rel=1e-9)
        assert np.max(np.abs(plant.data.qacc)) < 1e-6


def test_nonlinear_force_law_by_secant_stiffness():
    setup = build(
        load_scenario(
            "paper", {"contact.exponent": 1.5, "contact.stiffness": 3e5, "estimates.stiffness": 2.8e5}
        )
    )
    plant = MujocoPlant.from_setup(setup)
    for dx in (4e-4, 1e-3, 2.5e-3):
        f = plant.static_force(_probe_configuration(setup, dx))
        assert f == pytest.approx(3e5 * dx**1.5, rel=1e-3)


# --- closed loop: the controller unchanged against MuJoCo ---------------------------------------
def test_paper_run_agrees_with_the_analytic_plant(paper_runs):
    """Measured (5 s, 1 kHz, frictionless, Euler h = 0.1 ms): max |df| 0.017 N (at t = 5 ms),
    RMS 0.8 mN, max |d e_tan| 21 um, normal angle 0.0018 deg, n_hat 8e-5."""
    ra, rm, report = paper_runs
    assert ra.completed and rm.completed, (ra.stop_reason, rm.stop_reason)
    assert rm.outcome == ra.outcome == Outcome.CONVERGED  # judged alike from the two series
    assert report["max_abs_force_diff_N"] < 0.04
    assert report["rms_force_diff_N"] < 2e-3
    assert report["max_abs_e_tan_diff_m"] < 5e-5
    assert report["max_normal_angle_diff_deg"] < 5e-3
    assert report["max_n_hat_diff"] < 2e-4
    m = compute_metrics(rm)
    assert not m["contact_lost"]
    assert m["force_settling_time_s"] <= 0.5
    assert m["tangential_settling_time_s"] <= 4.0
    assert m["normal_settling_time_1deg_s"] <= 4.0


def test_rk4_mujoco_agrees_to_integrator_round_off(paper):
    """MuJoCo's RK4 at 1 ms integrates the same ODE as the analytic RK4: e_tan agrees to 0.12 um."""
    ra = simulate(paper.plant, paper.controller, paper.references, paper.initial, 1.0, SampledData(1000.0))
    rm = simulate_on_mujoco(paper, SampledData(1000.0), 1.0, integrator="rk4", timestep=1e-3)
    rep = compare_results(ra, rm)
    assert rep["max_abs_e_tan_diff_m"] < 1e-6
    assert rep["max_normal_angle_diff_deg"] < 1e-3
    assert rep["max_abs_force_diff_N"] < 0.01  # the t = 0 reading: a_0 / (A + R) under gravity


def test_results_depend_only_on_the_state(paper):
    plant = MujocoPlant.from_setup(paper)
    x0 = plant.reset(paper.initial.q, paper.initial.qd)
    u = np.array([1.0, -0.5])
    a = plant.advance(x0, u, 0.0, 1e-3)
    plant.advance(a, -3 * u, 0.001, 1e-3)  # a different history in between
    b = plant.advance(x0, u, 0.0, 1e-3)
    np.testing.assert_array_equal(a, b)
    other = MujocoPlant.from_setup(paper)
    np.testing.assert_array_equal(other.advance(x0, u, 0.0, 1e-3), a)
    assert plant.measure(a, 0.001).f == other.measure(a, 0.001).f


class _Recording(PlantWrapper):
    """Plant wrapper recording MuJoCo's contact force (normal, t1, t2) at every measurement. It
    changes neither what is measured nor how the plant moves, so the plant stays ideal."""

    ideal = True

    def __init__(self, plant):
        self.plant, self.forces = plant, []

    def measure(self, x, t):
        m = self.plant.measure(x, t)
        self.forces.append(self.plant.contact_force())
        return m


def test_friction_keeps_contact_and_converges(paper):
    """mu = 0.3, paper's run (10 s). Measured: contact never lost (min f 3.998 N); |f_t| <= mu f_n
    and it slides; over the last period (2 pi s, the references') the normal estimate's slope
    angle is biased by +4.8 deg on average (range -8.3..+17.5 deg around 105 deg), the force error
    is 0.12 N RMS (max 0.48 N), the along-surface error 17 mm RMS. A 20 s run shows the loop has
    settled on a periodic orbit by then (period-to-period change 0.3 deg in the third period,
    5e-4 deg in the fourth)."""
    plant = _Recording(MujocoPlant.from_setup(paper, friction=0.3))
    r = simulate(plant, paper.controller, paper.references, paper.initial, 10.0, SampledData(1000.0))
    assert r.completed, r.stop_reason
    fc = np.array(plant.forces)
    assert np.all(np.linalg.norm(fc[:, 1:], axis=1) <= 0.3 * fc[:, 0] + 1e-9)  # Coulomb cone
    assert np.max(np.linalg.norm(fc[:, 1:], axis=1) / fc[:, 0]) > 0.29  # it does slide
    assert r.f.min() > 3.9  # contact kept
    last = r.t >= r.t[-1] - 2 * np.pi
    df = (r.f - r.f_d)[last]
    assert np.sqrt(np.mean(df**2)) < 0.3
    assert np.max(np.abs(df)) < 1.0
    phi_err = np.degrees([angle_from_normal(n) for n in r.n_hat[last]]) - 105.0
    assert 2.0 < phi_err.mean() < 14.0  # biased, towards a steeper line
    assert np.max(normal_angle_error_deg(r)[r.t > 1.0]) < 25.0
    assert np.sqrt(np.mean(r.e_tan[last] ** 2)) < 0.03  # friction holds the tip back: no 1 mm


@pytest.mark.parametrize(
    ("event", "max_df"),
    [
        ({"type": "stiffness", "time": 1.0, "stiffness": 3e3}, 0.04),
        ({"type": "shift", "start": 1.0, "duration": 0.5, "distance": 0.002}, 0.15),
        ({"type": "rotation", "start": 0.5, "duration": 1.0, "rate_deg_s": 5.0}, 0.04),
    ],
)
def test_time_varying_surface_runs_on_mujoco(event, max_df):
    """Robustness events (measured max |df|: 0.017, 0.071, 0.017 N over 2 s)."""
    setup = build(load_scenario("paper", {"surface.events": [event], "simulation.duration": 2.0}))
    ra, rm, report = run_both(setup, SampledData(1000.0))
    assert rm.completed, rm.stop_reason
    assert report["max_abs_force_diff_N"] < max_df
    assert report["max_abs_e_tan_diff_m"] < 5e-5
    np.testing.assert_array_equal(rm.n_s, ra.n_s)
    if event["type"] == "shift":  # the surface jumps 2 mm away: both plants lose contact, together
        lost_a, lost_m = ra.t[ra.f == 0.0], rm.t[rm.f == 0.0]
        assert lost_a.size > 0 and abs(lost_a[0] - lost_m[0]) <= 2e-3
    if event["type"] == "stiffness":
        plant = MujocoPlant.from_setup(setup)
        assert plant.stiffness_now(0.5) == 1e4 and plant.stiffness_now(1.5) == 3e3


def _robustness_scenarios():
    from adaptive_contact.scenarios import shipped_scenarios

    # the UR5 has its own MuJoCo test (tests/test_urdf.py)
    return sorted(set(shipped_scenarios()) - {"paper", "cartesian3d", "ur5-tilted-table"})


@pytest.mark.parametrize("name", _robustness_scenarios())
def test_shipped_robustness_scenario_runs_on_mujoco(name):
    """Each shipped robustness scenario (sensor faults, contact break, stiffness changes, rotation)
    on MuJoCo, with its sensor/actuator wrappers and defences, recovers as on the analytic plant
    (the bounds of tests/test_robustness.py)."""
    setup = build(load_scenario(name))
    r = simulate_on_mujoco(setup)
    assert r.meta.get("plant") == "mujoco"  # the MuJoCo plant ran it, not the analytic one
    assert r.completed, r.stop_reason
    assert r.t[-1] == pytest.approx(setup.duration, abs=1.5e-3)  # the whole scenario, not a prefix
    assert np.all(np.isfinite(r.u))
    late = r.t >= 8.0
    assert np.sqrt(np.mean((r.f[late] - r.f_d[late]) ** 2)) < 0.15
    assert normal_angle_error_deg(r)[-1] < 1.0


def test_cartesian_3d_runs_on_mujoco():
    """Measured over 3 s: max |df| 0.13 N (the first 50 ms of contact oscillation), RMS 0.016 N."""
    setup = build(load_scenario("cartesian3d", {"simulation.duration": 3.0}))
    ra, rm, report = run_both(setup, SampledData(1000.0))
    assert rm.completed, rm.stop_reason
    assert report["max_abs_force_diff_N"] < 0.3
    assert report["rms_force_diff_N"] < 0.04
    assert report["max_abs_e_tan_diff_m"] < 5e-5
    assert report["max_normal_angle_diff_deg"] < 0.07


# --- errors people can act on ---------------------------------------------------------------------
def test_bad_options_say_what_to_change():
    with pytest.raises(ScenarioError, match="impedance d must be in"):
        MujocoOptions(impedance=1.0)
    with pytest.raises(ScenarioError, match="integrator must be one of"):
        MujocoOptions(integrator="verlet")
    with pytest.raises(ScenarioError, match="friction coefficient must be >= 0"):
        MujocoOptions(friction=-0.1)
    with pytest.raises(ScenarioError, match="friction_rate \\* timestep"):
        MujocoOptions(friction=0.3, friction_rate=2e4)


def test_unsupported_robot_and_mode(paper):
    with pytest.raises(ScenarioError, match="supports PlanarTwoLink, CartesianRobot and UrdfRobot"):
        mjcf(object(), paper.contact)
    with pytest.raises(ScenarioError, match="sampled-data mode only"):
        simulate_on_mujoco(paper, ContinuousTime(), 0.1)


def benchmark(duration: float = 10.0) -> dict:
    """Wall-clock cost of the paper's run on MuJoCo relative to the analytic plant, measured back
    to back in one process (both sampled at 1 kHz). Not a test: timings belong in benchmarks."""
    setup = build(load_scenario("paper"))
    simulate(setup.plant, setup.controller, setup.references, setup.initial, 0.01, SampledData(1000.0))
    _, _, report = run_both(setup, SampledData(1000.0), duration=duration)
    keys = ("analytic_wall_s", "mujoco_wall_s", "analytic_cpu_s", "mujoco_cpu_s", "cost_ratio")
    return {k: round(report[k], 3) for k in keys}


if __name__ == "__main__":
    print(benchmark())


@pytest.mark.parametrize("friction", [0.0, 0.3])
def test_the_compiled_controller_on_mujoco_equals_the_readable_loop(friction):
    """run(..., plant=MuJoCo) on the compiled engine (the compiled controller step, one
    mj_forward and one mj_step per period) gives the readable loop's run sample for sample; V
    and W are left to the readable path."""
    from adaptive_contact import SampledData, run
    from adaptive_contact.plants.mujoco_plant import mujoco_plant_for

    setup = build(load_scenario("paper", {"simulation.mode": "sampled", "simulation.duration": 1.0}))
    mode = SampledData(1000.0)
    readable = run(setup, mode, engine="reference", plant=mujoco_plant_for(setup, friction=friction))
    fast = run(setup, mode, engine="compiled", plant=mujoco_plant_for(setup, friction=friction))
    assert fast.engine == "compiled" and fast.outcome == readable.outcome, fast.reason
    a, b = readable.result, fast.result
    assert a.t.shape == b.t.shape
    for name in ("q", "qd", "f", "u", "theta_hat", "n_hat", "delta_F", "p", "p_d", "f_d", "e_tan", "status"):
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=1e-9, atol=1e-12, err_msg=name)
    assert np.all(np.isnan(b.V)) and fast.metrics["V_non_increasing"] is None
    for key in ("force_settling_time_s", "final_normal_angle_error_deg", "max_abs_torque_Nm", "contact_lost"):
        assert fast.metrics[key] == pytest.approx(readable.metrics[key], rel=1e-9, abs=1e-12), key


def test_a_diverging_run_on_mujoco_stops_on_the_compiled_loop_as_on_the_readable_one(tmp_path, monkeypatch):
    """The compiled MuJoCo loop's divergence test (on Python floats) stops where the readable
    loop's does, with the same reason and samples."""
    from adaptive_contact import SampledData, run
    from adaptive_contact.plants.mujoco_plant import mujoco_plant_for

    monkeypatch.chdir(tmp_path)  # MuJoCo writes its instability warning to MUJOCO_LOG.TXT here

    ov = {"controller.D": [7.5, 100.0], "simulation.mode": "sampled", "simulation.duration": 1.0}
    setup = build(load_scenario("paper", ov))
    readable = run(setup, SampledData(1000.0), engine="reference", plant=mujoco_plant_for(setup))
    fast = run(setup, SampledData(1000.0), engine="compiled", plant=mujoco_plant_for(setup))
    assert readable.outcome == "diverged" and fast.engine == "compiled"
    assert (fast.outcome, fast.reason) == (readable.outcome, readable.reason)
    np.testing.assert_allclose(fast.result.q, readable.result.q, rtol=1e-9, atol=1e-12)


_SERIES = ("t", "q", "qd", "f", "u", "theta_hat", "n_hat", "delta_F", "status", "p", "e_tan")


def _mujoco_loops(overrides, friction=0.0, integrator="euler"):
    """The compiled MuJoCo loop (mujoco_native) and its Python twin on one set-up, each on a
    fresh plant."""
    from dataclasses import replace

    from adaptive_contact import SampledData
    from adaptive_contact.fast import mujoco_native
    from adaptive_contact.fast.mujoco_loop import simulate_mujoco
    from adaptive_contact.plants.mujoco_plant import mujoco_plant_for

    setup = build(load_scenario("paper", {"simulation.mode": "sampled", **overrides}))
    mode = SampledData(1000.0)
    assert mujoco_native._mujoco_functions() is not None  # MuJoCo's library found
    options = {"friction": friction, "integrator": integrator}
    assert mujoco_native.covers(mujoco_plant_for(setup, **options))  # so the first run is native
    return [
        simulate_mujoco(replace(setup, plant=mujoco_plant_for(setup, **options)), mode, native_loop=native)
        for native in (True, False)
    ]


@pytest.mark.parametrize(("friction", "integrator"), [(0.0, "euler"), (0.3, "euler"), (0.0, "rk4")])
def test_the_compiled_mujoco_loop_gives_the_python_loops_series_bit_for_bit(friction, integrator):
    """The compiled MuJoCo loop (the closed loop calling MuJoCo through its addresses, the GIL
    released) computes what the Python loop computes, in its order: the same series, bit for
    bit; with the Euler integrator through mj_step1, mj_forwardSkip and mj_step2 (one position
    and velocity stage a period for the reading and the first step), with RK4 through the Python
    loop's mj_forward and mj_step."""
    native, python = _mujoco_loops({"simulation.duration": 1.0}, friction, integrator)
    assert native.stop_reason == python.stop_reason == ""
    for name in _SERIES:
        a, b = getattr(native, name), getattr(python, name)
        assert a.shape == b.shape and a.tobytes() == b.tobytes(), name


def test_the_compiled_mujoco_loop_stops_a_diverging_run_where_the_python_loop_does(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its instability warning to MUJOCO_LOG.TXT here
    native, python = _mujoco_loops({"controller.D": [7.5, 100.0], "simulation.duration": 1.0})
    assert native.stop_reason.startswith("diverged") and native.stop_reason == python.stop_reason
    for name in _SERIES:
        a, b = getattr(native, name), getattr(python, name)
        assert a.shape == b.shape and a.tobytes() == b.tobytes(), name


def test_compiled_mujoco_runs_on_threads_give_each_runs_own_result():
    """Runs of the compiled MuJoCo loop on two threads at once (each on its own plant) give what
    they give one after the other."""
    from concurrent.futures import ThreadPoolExecutor

    from adaptive_contact import SampledData, run
    from adaptive_contact.fast import mujoco_native
    from adaptive_contact.plants.mujoco_plant import mujoco_plant_for

    setups = [
        build(
            load_scenario(
                "paper", {"simulation.mode": "sampled", "simulation.duration": 0.5, "surface.angle_deg": a}
            )
        )
        for a in (95.0, 105.0, 115.0, 100.0)
    ]

    def one(setup):
        plant = mujoco_plant_for(setup)
        assert mujoco_native.covers(plant)  # the compiled loop, not its Python twin
        rec = run(setup, SampledData(1000.0), engine="compiled", plant=plant)
        assert rec.engine == "compiled", rec.reason
        return rec.result.f.tobytes(), rec.result.q.tobytes()

    alone = [one(s) for s in setups]
    with ThreadPoolExecutor(2) as ex:
        assert list(ex.map(one, setups)) == alone
    assert len(set(alone)) == len(setups)


def test_an_exception_in_the_step_comes_out_of_the_compiled_mujoco_loop_as_out_of_the_python_loop():
    """The compiled MuJoCo loop runs the controller step inside the compiled closed loop: an
    initial normal estimate of zero divides by |n_hat|^2 = 0 in its first step, which raises
    ZeroDivisionError out of both loops (not a torque of garbage)."""
    import dataclasses

    from adaptive_contact import SampledData
    from adaptive_contact.fast.mujoco_loop import simulate_mujoco
    from adaptive_contact.plants.mujoco_plant import mujoco_plant_for

    setup = build(load_scenario("paper", {"simulation.mode": "sampled", "simulation.duration": 0.02}))
    ic = dataclasses.replace(setup.initial.controller, n_hat=np.zeros(2))
    setup = dataclasses.replace(setup, initial=dataclasses.replace(setup.initial, controller=ic))
    for native in (True, False):
        with pytest.raises(ZeroDivisionError):
            simulate_mujoco(
                dataclasses.replace(setup, plant=mujoco_plant_for(setup)),
                SampledData(1000.0),
                native_loop=native,
            )


def test_a_set_up_singular_at_its_start_stops_both_mujoco_loops_alike():
    """A hand-built set-up at a stretched pose (the scenario builder refuses one): the first
    sample is singular, and both loops say so with the same error."""
    import dataclasses

    from adaptive_contact import SampledData
    from adaptive_contact.errors import SimulationError
    from adaptive_contact.fast.mujoco_loop import simulate_mujoco
    from adaptive_contact.plants.mujoco_plant import mujoco_plant_for

    setup = build(load_scenario("paper", {"simulation.mode": "sampled", "simulation.duration": 0.02}))
    setup = dataclasses.replace(setup, initial=dataclasses.replace(setup.initial, q=np.array([0.4, 0.0])))
    errors = []
    for native in (True, False):
        with pytest.raises(SimulationError, match="before its first sample: singular") as err:
            simulate_mujoco(
                dataclasses.replace(setup, plant=mujoco_plant_for(setup)),
                SampledData(1000.0),
                native_loop=native,
            )
        errors.append(str(err.value))
    assert errors[0] == errors[1]


def test_what_the_compiled_mujoco_loop_does_not_cover_falls_back_to_the_readable_loop():
    from adaptive_contact import SampledData, run
    from adaptive_contact.fast import FastUnsupported
    from adaptive_contact.plants.mujoco_plant import mujoco_plant_for

    setup = build(load_scenario("rotating-surface", {"simulation.duration": 0.05}))
    plant = mujoco_plant_for(setup)
    refused = run(setup, SampledData(1000.0), engine="compiled", plant=plant)
    assert isinstance(refused.error, FastUnsupported) and "constant in time" in refused.reason
    assert run(setup, SampledData(1000.0), engine="auto", plant=plant).engine == "reference"


def test_a_batch_on_the_mujoco_engine_runs_each_variant_on_mujoco_in_worker_processes():
    """engine="mujoco" (also `sweep --engine mujoco`): every run on a MuJoCo plant, in parallel,
    each row equal to the single run on that plant."""
    from adaptive_contact import SampledData, batch, run
    from adaptive_contact.plants.mujoco_plant import mujoco_plant_for

    variants = [
        {"simulation.mode": "sampled", "simulation.duration": 0.3, "surface.angle_deg": a}
        for a in (100.0, 110.0)
    ]
    out = batch.run_batch("paper", variants, engine="mujoco", workers=2, chunk_size=1)
    assert [r["engine"] for r in out.rows] == ["compiled", "compiled"]
    for r, v in zip(out.rows, variants, strict=True):
        setup = build(load_scenario("paper", v))
        alone = run(setup, SampledData(1000.0), engine="reference", plant=mujoco_plant_for(setup))
        assert r["outcome"] == alone.outcome.value
        assert r["max_abs_torque_Nm"] == pytest.approx(alone.metrics["max_abs_torque_Nm"], rel=1e-9)


def test_the_mujoco_engine_takes_friction_to_its_workers(tmp_path):
    """MujocoEngine(friction=0.3) (`sweep --engine mujoco --friction 0.3`): each row equals the
    single run on a MuJoCo plant with that friction, and differs from the frictionless one."""
    from adaptive_contact import SampledData, batch, run
    from adaptive_contact.errors import ScenarioError
    from adaptive_contact.plants.mujoco_plant import mujoco_plant_for

    variants = [{"simulation.mode": "sampled", "simulation.duration": 0.4, "surface.angle_deg": 110.0}]
    engine = batch.MujocoEngine(friction=0.3)
    assert batch.engine_name(engine) == "mujoco(friction=0.3)"
    out = batch.run_batch("paper", variants, engine=engine, workers=2, chunk_size=1)
    setup = build(load_scenario("paper", variants[0]))
    rough = run(setup, SampledData(1000.0), engine="compiled", plant=mujoco_plant_for(setup, friction=0.3))
    smooth = run(setup, SampledData(1000.0), engine="compiled", plant=mujoco_plant_for(setup))
    row = out.rows[0]
    assert row["engine"] == "compiled"
    assert row["final_abs_tangential_error_m"] == rough.metrics["final_abs_tangential_error_m"]
    assert row["final_abs_tangential_error_m"] != smooth.metrics["final_abs_tangential_error_m"]
    with pytest.raises(ScenarioError, match="friction must be a number >= 0"):
        batch.MujocoEngine(friction=-1.0)
    from typer.testing import CliRunner

    from adaptive_contact.cli import app

    res = CliRunner().invoke(
        app, ["sweep", "paper_angles", "--out", str(tmp_path / "s"), "--friction", "0.3"]
    )
    assert res.exit_code == 2 and "needs --engine mujoco" in res.output


def test_island_discovery_is_off_and_changes_no_number():
    """The generated model disables MuJoCo's constraint islands (one arm, one contact: a single
    island, whose discovery costs about a twentieth of a step in contact): the paper's run gives
    the same series bit for bit with the islands on."""
    import mujoco

    from adaptive_contact import SampledData, run
    from adaptive_contact.plants.mujoco_plant import mujoco_plant_for

    setup = build(load_scenario("paper", {"simulation.mode": "sampled", "simulation.duration": 1.0}))
    island = mujoco.mjtDisableBit.mjDSBL_ISLAND.value
    series = []
    for on in (False, True):
        plant = mujoco_plant_for(setup)
        assert plant.model.opt.disableflags & island
        if on:
            plant.model.opt.disableflags &= ~island
        rec = run(setup, SampledData(1000.0), engine="compiled", plant=plant)
        assert rec.engine == "compiled" and rec.outcome.completed, rec.reason
        series.append((rec.result.f.tobytes(), rec.result.q.tobytes(), rec.result.u.tobytes()))
    assert series[0] == series[1]


def test_the_closed_loop_refuses_a_mujoco_run_without_its_mujoco_vector():
    """Stride MUJOCO with a vector that is not a MuJoCo vector for this run (empty, short, or
    made for another record) is an error, not a call through an address read out of bounds."""
    from adaptive_contact import SampledData
    from adaptive_contact.fast import _entry, compile_setup, loop, mujoco_native
    from adaptive_contact.fast import layout as L

    setup = build(load_scenario("paper", {"simulation.mode": "sampled", "simulation.duration": 0.01}))
    prob = compile_setup(setup, SampledData(1000.0))
    ns = L.initial_state(prob.vector).size
    nrows = mujoco_native.mujoco_rows(2, ns)[-1]
    fitting = np.zeros(mujoco_native.MJ_LEN)
    fitting[[mujoco_native.MJ_N, mujoco_native.MJ_NS, mujoco_native.MJ_TOTAL]] = 2, ns, 11
    other_total = fitting.copy()
    other_total[mujoco_native.MJ_TOTAL] = 12
    for mj, shape in (
        (np.zeros(0), (nrows, 11)),
        (np.zeros(5), (nrows, 11)),
        (other_total, (nrows, 11)),
        (fitting, (nrows + 1, 11)),
        (fitting, (nrows, 0)),
    ):
        with pytest.raises(ValueError, match="a MuJoCo run needs its MuJoCo vector"):
            _entry("run_one")(
                prob.vector, np.zeros(shape), loop.MUJOCO, np.empty(L.N_METRICS), np.zeros(L.info_len(2)), mj
            )


def test_a_start_beyond_mujocos_bound_gives_both_loops_the_same_series(tmp_path, monkeypatch):
    """A joint speed beyond MuJoCo's bound (mjMAXVAL, 1e10) at the start: mj_step1 would reset
    the state before the reading where mj_forward does not, so the compiled loop makes the
    Python loop's calls there, and the two give the same series."""
    import dataclasses

    from adaptive_contact import SampledData
    from adaptive_contact.fast.mujoco_loop import simulate_mujoco
    from adaptive_contact.plants.mujoco_plant import mujoco_plant_for

    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warning to MUJOCO_LOG.TXT here

    setup = build(load_scenario("paper", {"simulation.mode": "sampled", "simulation.duration": 0.02}))
    setup = dataclasses.replace(setup, initial=dataclasses.replace(setup.initial, qd=np.array([0.0, 2e10])))
    out = []
    for native in (True, False):
        try:
            res = simulate_mujoco(
                dataclasses.replace(setup, plant=mujoco_plant_for(setup)),
                SampledData(1000.0),
                native_loop=native,
            )
            out.append((res.stop_reason, *(getattr(res, k).tobytes() for k in ("t", "q", "qd", "f", "u"))))
        except Exception as exc:  # the same error from both
            out.append((type(exc).__name__, str(exc)))
    assert out[0] == out[1]
