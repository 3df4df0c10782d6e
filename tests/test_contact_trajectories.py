"""The contact model of Section II (eq 2, f = k_s dx^mu) and the reference trajectories."""

from __future__ import annotations

import numpy as np
import pytest

import adaptive_contact as ac
from adaptive_contact import ScenarioError
from adaptive_contact import trajectories as traj
from adaptive_contact.contact import (
    ContactModel,
    FlatSurface,
    StiffnessChange,
    SurfaceRotation,
    SurfaceShift,
)
from adaptive_contact.geometry import normal_from_angle
from adaptive_contact.trajectories import Constant, MinimumJerk, References, Sinusoid, Sum

N_S = normal_from_angle(np.radians(105.0))  # the paper's inward normal
P_S = np.array([0.3615, 0.1701])
R = 0.04


def contact(mu=1.0, k=1.0e4, events=()):
    return ContactModel(FlatSurface(N_S, P_S), R, k, mu, tuple(events))


def tip_at_deformation(dx, surface_point=P_S, normal=N_S):
    """Rigid-tip position whose deformation by eq (2) is dx (tip r - dx above the surface)."""
    return surface_point - (R - dx) * normal


# --- contact --------------------------------------------------------------------------------


def test_surface_normal_is_normalised_and_offset_is_theta1():
    s = FlatSurface(3.0 * N_S, P_S)
    np.testing.assert_allclose(s.normal, N_S, atol=1e-15)
    assert s.offset == pytest.approx(N_S @ P_S, rel=1e-15)
    assert s.offset == pytest.approx(0.3932073058, abs=1e-9)  # theta_1 of docs/errata.md (set-up details)


def test_deformation_is_eq_2():
    c = contact()
    rng = np.random.default_rng(0)
    for _ in range(20):
        p_t = P_S + rng.normal(0.0, 0.05, 2)
        assert c.deformation(p_t) == pytest.approx(R - N_S @ (P_S - p_t), abs=1e-15)
    assert c.deformation(tip_at_deformation(0.0004)) == pytest.approx(0.0004, abs=1e-15)
    # moving the tip along the surface does not change the deformation
    o = np.array([-N_S[1], N_S[0]])
    assert c.deformation(tip_at_deformation(0.001) + 0.03 * o) == pytest.approx(0.001, abs=1e-15)


@pytest.mark.parametrize("mu", [1.0, 1.5])
def test_force_law(mu):
    k = 1.0e4
    c = contact(mu=mu, k=k)
    for dx in (1e-5, 4e-4, 1.2e-3, 0.01):
        expected = k * dx**mu
        assert c.force(tip_at_deformation(dx)) == pytest.approx(expected, rel=1e-10)
        assert c.force_of_deformation(dx) == pytest.approx(expected, rel=1e-14)
        assert c.deformation_for_force(expected) == pytest.approx(dx, rel=1e-12)
    np.testing.assert_allclose(c.theta(), [k ** (-1.0 / mu), N_S @ P_S], rtol=1e-14)


def test_linear_force_at_the_paper_initial_contact():
    """f(0) = 4 N with k_s = 1e4 N/m is a deformation of 0.4 mm."""
    c = contact()
    assert c.force(tip_at_deformation(4e-4)) == pytest.approx(4.0, rel=1e-9)


@pytest.mark.parametrize("mu", [1.0, 1.5])
@pytest.mark.parametrize("dx", [0.0, -1e-9, -1e-3, -0.1])
def test_zero_force_out_of_contact(mu, dx):
    c = contact(mu=mu)
    assert c.force_of_deformation(dx) == 0.0
    assert c.force(tip_at_deformation(dx)) == 0.0
    assert c.potential(dx) == 0.0


@pytest.mark.parametrize("mu", [1.0, 1.5])
def test_potential_derivative_is_the_force(mu):
    c = contact(mu=mu)
    h = 1e-8
    for dx in (-2e-3, 1e-5, 4e-4, 3e-3, 0.02):
        dP = (c.potential(dx + h) - c.potential(dx - h)) / (2 * h)
        assert dP == pytest.approx(c.force_of_deformation(dx), rel=1e-6, abs=1e-9)


def test_surface_shift_moves_the_surface_along_its_normal_during_the_event():
    c = contact(events=[SurfaceShift(start=1.0, duration=0.5, distance=0.005)])
    p_t = tip_at_deformation(1e-3)
    assert c.deformation(p_t, 0.99) == pytest.approx(1e-3, abs=1e-15)
    assert c.deformation(p_t, 1.2) == pytest.approx(1e-3 - 0.005, abs=1e-15)
    assert c.force(p_t, 1.2) == 0.0
    assert c.deformation(p_t, 1.5) == pytest.approx(1e-3, abs=1e-15)
    assert c.theta(1.2)[1] == pytest.approx(N_S @ P_S + 0.005, abs=1e-15)


def test_surface_rotation_turns_the_normal_and_stays_turned():
    rate = np.radians(5.0)
    c = contact(events=[SurfaceRotation(start=1.0, duration=2.0, rate=rate)])
    np.testing.assert_allclose(c.surface_at(0.5).normal, N_S, atol=1e-15)
    np.testing.assert_allclose(c.surface_at(2.0).normal, normal_from_angle(np.radians(110.0)), atol=1e-12)
    np.testing.assert_allclose(c.surface_at(9.0).normal, normal_from_angle(np.radians(115.0)), atol=1e-12)
    np.testing.assert_allclose(c.surface_at(9.0).point, P_S, atol=1e-15)  # pivot: its own point


def test_stiffness_change():
    c = contact(events=[StiffnessChange(time=5.0, stiffness=1.0e3)])
    assert c.stiffness_at(4.999) == 1.0e4
    assert c.stiffness_at(5.0) == 1.0e3
    assert c.force_of_deformation(1e-3, 6.0) == pytest.approx(1.0, rel=1e-14)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: FlatSurface([0.0, 0.0], [0.0, 0.0]), "surface normal must be a non-zero vector"),
        (lambda: FlatSurface([0.0, 1.0], [0.0, 0.0, 0.0]), "surface point has 3 components"),
        (lambda: ContactModel(FlatSurface(N_S, P_S), 0.0, 1e4), "fingertip radius must be > 0"),
        (lambda: ContactModel(FlatSurface(N_S, P_S), R, -1.0), "contact stiffness must be > 0"),
        (lambda: ContactModel(FlatSurface(N_S, P_S), R, 1e4, 0.0), "exponent mu must be > 0"),
    ],
)
def test_contact_validation(make, match):
    with pytest.raises(ScenarioError, match=match):
        make()


# --- trajectories ---------------------------------------------------------------------------

TRAJECTORIES = {
    "constant": Constant(2.5),
    "constant_vec": Constant(np.array([0.39, 0.2])),
    "sinusoid_paper_force": Sinusoid(9.0, 3.0, 1.0, np.pi / 2),
    "sinusoid_vec": Sinusoid(np.array([0.3915, 0.2001]), np.array([0.0, 0.1]), 1.3, np.array([0.2, -1.0])),
    "min_jerk": MinimumJerk(4.0, 9.0, duration=1.5, t0=0.25),
    "min_jerk_vec": MinimumJerk(np.array([0.0, 1.0]), np.array([0.2, -0.5]), duration=2.0),
    "sum": Sum((MinimumJerk(1.0, 3.0, duration=1.0), Sinusoid(0.0, 0.5, 2.0))),
    "sum_vec": Sum((Constant(np.array([0.1, 0.2])), Sinusoid(np.zeros(2), np.array([0.03, 0.01]), 1.0))),
}
# interior times (away from the min-jerk end points, where y'' has a kink)
TIMES = [0.1, 0.37, 0.9, 1.2, 1.61, 3.0]


@pytest.mark.parametrize("name", list(TRAJECTORIES))
def test_trajectory_derivatives_match_finite_differences(name):
    tr = TRAJECTORIES[name]
    h = 1e-6
    for t in TIMES:
        y, yd, ydd = tr.at(t)
        yp, ydp, _ = tr.at(t + h)
        ym, ydm, _ = tr.at(t - h)
        np.testing.assert_allclose(yd, (np.asarray(yp) - ym) / (2 * h), atol=1e-7)
        np.testing.assert_allclose(ydd, (np.asarray(ydp) - ydm) / (2 * h), atol=1e-6)
        assert np.shape(y) == np.shape(yd) == np.shape(ydd)


def test_sinusoid_is_the_paper_force_reference():
    fd = Sinusoid(9.0, 3.0, 1.0, np.pi / 2)
    for t in (0.0, 0.7, 2.0):
        y, yd, ydd = fd.at(t)
        assert y == pytest.approx(9 + 3 * np.cos(t), abs=1e-14)
        assert yd == pytest.approx(-3 * np.sin(t), abs=1e-14)
        assert ydd == pytest.approx(-3 * np.cos(t), abs=1e-14)


@pytest.mark.parametrize("vector", [False, True])
def test_minimum_jerk_end_points(vector):
    start, end = (np.array([0.1, -0.2]), np.array([0.4, 0.3])) if vector else (4.0, 9.0)
    tr = MinimumJerk(start, end, duration=1.5, t0=0.25)
    for t, value in ((0.25, start), (1.75, end), (0.0, start), (5.0, end)):
        y, yd, ydd = tr.at(t)
        np.testing.assert_allclose(y, value, atol=1e-15)
        np.testing.assert_allclose(yd, 0.0, atol=1e-15)
        np.testing.assert_allclose(ydd, 0.0, atol=1e-15)
    # velocity and acceleration also vanish when approaching the end points from inside
    for t in (0.25 + 1e-7, 1.75 - 1e-7):
        _, yd, ydd = tr.at(t)
        np.testing.assert_allclose(yd, 0.0, atol=1e-9)
        np.testing.assert_allclose(ydd, 0.0, atol=1e-4)
    y_mid, _, _ = tr.at(1.0)
    np.testing.assert_allclose(y_mid, (np.asarray(start) + end) / 2, atol=1e-14)  # symmetric


def test_minimum_jerk_rejects_non_positive_duration():
    with pytest.raises(ScenarioError, match="duration must be > 0 s, got 0"):
        MinimumJerk(0.0, 1.0, duration=0.0)


def test_references_evaluates_both():
    refs = References(
        Sinusoid(9.0, 3.0, 1.0, np.pi / 2), Sinusoid(np.array([0.3915, 0.2001]), np.array([0.0, 0.1]))
    )
    r = refs.at(0.5)
    assert r.fd == pytest.approx(9 + 3 * np.cos(0.5))
    np.testing.assert_allclose(r.pd, [0.3915, 0.2001 + 0.1 * np.sin(0.5)])
    np.testing.assert_allclose(r.pd_dot, [0.0, 0.1 * np.cos(0.5)])
    np.testing.assert_allclose(r.pd_ddot, [0.0, -0.1 * np.sin(0.5)])


def test_piecewise_linear_interpolates_holds_and_has_the_segment_slope():
    pw = traj.PiecewiseLinear((0.0, 1.0, 3.0), (4.0, 8.0, 6.0))
    assert pw.at(-1.0) == (4.0, 0.0, 0.0) and pw.at(5.0) == (6.0, 0.0, 0.0)
    assert pw.at(0.5) == (6.0, 4.0, 0.0) and pw.at(2.0) == (7.0, -1.0, 0.0)
    h = 1e-6
    for t in (0.3, 1.7, 2.9):  # inside a segment the rate is the finite difference of the value
        fd = (pw.at(t + h)[0] - pw.at(t - h)[0]) / (2 * h)
        assert pw.at(t)[1] == pytest.approx(fd, rel=1e-8)
    vec = traj.PiecewiseLinear((0.0, 2.0), (np.array([0.3, 0.1]), np.array([0.5, 0.1])))
    np.testing.assert_allclose(vec.at(1.0)[0], [0.4, 0.1])
    for bad, match in (
        (((0.0, 1.0, 1.0), (1.0, 2.0, 3.0)), "increase strictly"),
        (((0.0,), (1.0,)), "2 or more"),
        (((0.0, 1.0), (1.0,)), "2 times but 1 values"),
    ):
        with pytest.raises(ScenarioError, match=match):
            traj.PiecewiseLinear(*bad)


def test_ramp_step_piecewise_and_sum_references_from_a_scenario_file(tmp_path):
    path = tmp_path / "refs.toml"
    path.write_text(
        'extends = "paper"\n[reference.force]\ntype = "sum"\nterms = [\n'
        '  {type = "step", start = 12.0, end = 9.0, time = 0.5, rise_time = 0.2},\n'
        '  {type = "ramp", start = 0.0, end = 1.0, duration = 2.0, t0 = 1.0},\n'
        '  {type = "sinusoid", offset = 0.0, amplitude = 0.5, omega = 2.0},\n]\n'
        '[reference.position]\ntype = "piecewise_linear"\ntimes = [0.0, 5.0]\n'
        "values = [[0.3615, 0.1701], [0.33, 0.21]]\n"
    )
    setup = ac.build(ac.load_scenario(path))
    force = setup.references.force
    step = traj.MinimumJerk(12.0, 9.0, 0.2, 0.5)
    for t in (0.0, 0.55, 1.5, 4.0):
        ramp = min(max((t - 1.0) / 2.0, 0.0), 1.0)
        want = step.at(t)[0] + ramp + 0.5 * np.sin(2.0 * t)
        assert force.at(t)[0] == pytest.approx(want, abs=1e-12)
    np.testing.assert_allclose(setup.references.position.at(2.5)[0], [0.34575, 0.19005], atol=1e-12)
    with pytest.raises(ScenarioError, match=r"\[reference.force\] values must be numbers"):
        ac.build(
            ac.load_scenario(
                "paper",
                {
                    "reference.force": {
                        "type": "piecewise_linear",
                        "times": [0.0, 1.0],
                        "values": [[1.0], 2.0],
                    }
                },
            )
        )


_KINDS = [
    Constant(2.5),
    Constant(np.array([0.1, -0.2])),
    Sinusoid(9.0, 3.0, 1.0, np.pi / 2),
    Sinusoid(np.array([0.39, 0.2]), np.array([0.0, 0.1]), 2.0, np.array([0.0, 0.3])),
    MinimumJerk(1.0, 4.0, 2.0, 0.5),
    MinimumJerk(np.array([0.3, 0.1]), np.array([0.4, 0.25]), 1.5),
    traj.PiecewiseLinear((0.0, 1.0, 2.5), (1.0, 3.0, 2.0)),
    traj.PiecewiseLinear((0.5, 1.0, 4.0), ((0.3, 0.1), (0.35, 0.2), (0.3, 0.3))),
    Sum((MinimumJerk(0.0, 5.0, 1.0), Sinusoid(9.0, 1.0, 3.0))),
    traj.Stacked((Sinusoid(np.array([0.3, 0.1]), np.array([0.02, 0.0]), 1.0), Constant(0.25))),
]


@pytest.mark.parametrize("trajectory", _KINDS, ids=lambda x: type(x).__name__)
def test_values_over_many_times_are_the_values_at_each(trajectory):
    """trajectories.values, numpy over a whole time grid (times before, inside and after the
    knots and ramps), gives at(t)[0] at each time to round-off."""
    t = np.linspace(-0.5, 5.0, 1101)
    want = np.array([np.asarray(trajectory.at(float(ti))[0], dtype=float) for ti in t])
    got = traj.values(trajectory, t)
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-15)


def test_values_of_another_kind_of_trajectory_are_its_at_time_by_time():
    class Ramp:  # any object with at(t) -> (y, y', y'')
        def at(self, t):
            return 2.0 * t + 1.0, 2.0, 0.0

    np.testing.assert_array_equal(traj.values(Ramp(), [0.0, 0.5, 2.0]), [1.0, 2.0, 5.0])


def test_a_force_reference_that_touches_zero_is_refused_as_time_by_time():
    """The build's f_d > 0 check runs on the whole grid at once; at or near zero it is made time
    by time with at(t), so a reference whose minimum is exactly 0 N is refused as before."""
    with pytest.raises(ScenarioError, match=r"f_d\(t\) must stay > 0 N .* min 0 N"):
        ac.build(
            ac.load_scenario(
                "paper",
                {
                    "reference.force.offset": 3.0,
                    "reference.force.phase_deg": 0.0,
                    "simulation.duration": 3 * np.pi / 2,
                },
            )
        )
