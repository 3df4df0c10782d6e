"""Scenario files: loading, the objects built from them, and every validation message."""

from __future__ import annotations

import re

import numpy as np
import pytest

import adaptive_contact as ac
from adaptive_contact import ScenarioError
from adaptive_contact.scenarios import build, load_scenario, shipped_scenarios
from adaptive_contact.scenarios.loader import scenario_text
from adaptive_contact.simulation import ContinuousTime, SampledData

PAPER_ESTIMATES = {"stiffness": 9500.0, "theta1": 0.36, "delta_F": 0.45}


def error_of(name_or_path, overrides=None, *, build_it=True) -> str:
    """The ScenarioError message raised by loading (and building) a scenario."""
    with pytest.raises(ScenarioError) as exc:
        sc = load_scenario(name_or_path, overrides)
        if build_it:
            build(sc)
    assert isinstance(exc.value, ValueError)
    return str(exc.value)


def paper_file(tmp_path, edit=lambda text: text, name="my.toml"):
    """The shipped paper scenario written to tmp_path, after ``edit`` of its text."""
    path = tmp_path / name
    path.write_text(edit(scenario_text("paper")))
    return path


# --- shipped scenarios ------------------------------------------------------------------------


def test_shipped_scenarios_lists_paper_and_cartesian3d():
    names = shipped_scenarios()
    assert {"paper", "cartesian3d"} <= set(names)
    assert "Section IV" in names["paper"]
    assert all(isinstance(d, str) and d for d in names.values())


@pytest.mark.parametrize("name", sorted(shipped_scenarios()))
def test_each_shipped_scenario_builds(name):
    setup = build(load_scenario(name))
    assert setup.duration > 0
    p0 = setup.robot.fk(setup.initial.q)
    assert setup.contact.force(p0, 0.0) > 0  # in contact at t = 0
    n0 = setup.initial.controller.n0
    assert n0 @ setup.contact.surface.normal >= setup.controller.gains.epsilon  # n_s in S


def test_paper_scenario_builds_the_section_iv_set_up():
    s = build(load_scenario("paper"))
    g = s.controller.gains
    assert (g.alpha, g.beta, g.gamma, g.k_f, g.epsilon) == (12.0, 0.3, 0.6, 1.1, 0.5)
    np.testing.assert_array_equal(g.D, np.diag([7.5, 0.9]))
    np.testing.assert_array_equal(g.Gamma, [2e-5, 8e-3])
    np.testing.assert_array_equal(g.Gamma_n, [2.5, 0.25])
    assert s.controller.radius == 0.04
    assert s.contact.stiffness == 1e4
    np.testing.assert_allclose(s.initial.controller.theta_hat, [1 / 9500, 0.36], rtol=1e-15)
    np.testing.assert_allclose(s.initial.controller.n_hat, [1.0, 0.0], atol=1e-15)
    assert s.initial.controller.delta_F == 0.45
    assert isinstance(s.mode, ContinuousTime)
    ref = s.references.at(0.0)
    assert (ref.fd, ref.fd_dot) == pytest.approx((12.0, 0.0))
    np.testing.assert_allclose(ref.pd, [0.3915, 0.2001])
    np.testing.assert_allclose(ref.pd_dot, [0.0, 0.1])


def test_overrides_reach_the_built_objects():
    overrides = {
        "controller.alpha": 5.0,
        "controller.D.1": 2.0,
        "simulation.mode": "sampled",
        "simulation.rate_hz": 500.0,
    }
    s = build(load_scenario("paper", overrides))
    assert s.controller.gains.alpha == 5.0
    np.testing.assert_array_equal(s.controller.gains.D, np.diag([7.5, 2.0]))
    assert isinstance(s.mode, SampledData)
    assert s.mode.rate_hz == 500.0


def test_a_file_loads_like_the_shipped_scenario(tmp_path):
    assert load_scenario(paper_file(tmp_path)) == load_scenario("paper")
    assert load_scenario(str(paper_file(tmp_path))) == load_scenario("paper")


# --- messages from the schema (pydantic) ------------------------------------------------------


def test_unknown_key_suggests_the_right_one():
    msg = error_of("paper", {"controller.alpah": 12.0})
    assert "unknown key 'alpah' in [controller] (did you mean 'alpha'?)" in msg
    assert "allowed: alpha, beta, gamma" in msg
    assert msg.endswith("(scenario paper.toml)")


def test_unknown_key_in_a_file_names_the_file_and_the_missing_key(tmp_path):
    path = paper_file(tmp_path, lambda t: t.replace("alpha = 12.0", "alpah = 12.0"))
    msg = error_of(path)
    assert "unknown key 'alpah' in [controller] (did you mean 'alpha'?)" in msg
    assert "missing key 'alpha' in [controller]" in msg
    assert "(scenario my.toml)" in msg


def test_unknown_top_level_table():
    msg = error_of("paper", {"robott": {"type": "planar_2link"}})
    assert "unknown key 'robott' in top level (did you mean 'robot'?)" in msg


def test_wrong_type_string_for_a_number():
    msg = error_of("paper", {"controller.alpha": "twelve"})
    assert "[controller] alpha: input should be a valid number" in msg
    assert "got 'twelve'" in msg


def test_wrong_type_string_for_a_list():
    msg = error_of("paper", {"controller.D": "7.5, 0.9"})
    assert "[controller] D: input should be a valid list, got '7.5, 0.9'" in msg


def test_negative_gain_names_the_gain_and_the_bound():
    msg = error_of("paper", {"controller.alpha": -1.0})
    assert "[controller] alpha must be > 0" in msg
    assert "got -1.0" in msg


@pytest.mark.parametrize(
    ("key", "value", "expected"),
    [
        ("controller.beta", 0.0, "[controller] beta must be > 0.0, got 0.0"),
        ("controller.gamma", -0.6, "[controller] gamma must be >= 0.0, got -0.6"),
        ("controller.k_f", -1.1, "[controller] k_f must be >= 0.0, got -1.1"),
        ("controller.D.1", 0.0, "[controller] D[1] must be > 0.0, got 0.0"),
        ("controller.Gamma_n.0", -2.5, "[controller] Gamma_n[0] must be > 0.0, got -2.5"),
        ("controller.epsilon", 0.0, "[controller] epsilon must be > 0.0, got 0.0"),
        ("contact.stiffness", -1e4, "[contact] stiffness must be >= 1e-06, got -10000.0"),
        ("fingertip.radius", 0.0, "[fingertip] radius must be >= 1e-06, got 0.0"),
        ("simulation.duration", 0.0, "[simulation] duration must be >= 1e-06, got 0.0"),
        ("initial.force", -4.0, "[initial] force must be > 0.0, got -4.0"),
    ],
)
def test_bounds_name_the_field(key, value, expected):
    assert expected in error_of("paper", {key: value})


def test_list_length():
    msg = error_of("paper", {"controller.Gamma": [2e-5, 8e-3, 1.0]})
    assert "[controller] Gamma:" in msg
    assert "at most 2 items" in msg


def test_unknown_kind_of_trajectory_lists_the_kinds():
    msg = error_of("paper", {"reference.force.type": "spline"})
    assert "unknown type 'spline'" in msg
    assert "'constant', 'sinusoid', 'min_jerk', 'ramp', 'step', 'piecewise_linear', 'sum'" in msg


def test_unknown_kind_of_robot():
    msg = error_of("paper", {"robot.type": "scara"})
    assert "unknown type 'scara'" in msg
    assert "'planar_2link', 'cartesian'" in msg


def test_surface_needs_exactly_one_orientation():
    msg = error_of("paper", {"surface.normal": [1.0, 0.0]})
    assert "[surface]: give exactly one of angle_deg (planar) or normal" in msg


def test_estimates_need_exactly_one_normal():
    msg = error_of("paper", {"estimates.normal": [1.0, 0.0]})
    assert "[estimates]: give exactly one of normal_angle_deg or normal" in msg


def test_missing_key(tmp_path):
    path = paper_file(tmp_path, lambda t: t.replace("stiffness = 1.0e4", ""))
    assert "missing key 'stiffness' in [contact] (scenario my.toml)" in error_of(path)


def test_missing_table(tmp_path):
    path = paper_file(tmp_path, lambda t: re.sub(r"\[fingertip\]\nradius = [^\n]*\n", "", t))
    assert "missing key 'fingertip' in top level" in error_of(path)


def test_unknown_key_in_an_event():
    event = {"type": "shift", "start": 1.0, "duration": 0.5, "distance": 0.005, "distnce": 1.0}
    msg = error_of("paper", {"surface.events": [event]})
    assert "unknown key 'distnce' in [surface.events[0]] (did you mean 'distance'?)" in msg


def test_invalid_toml(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("[robot\ntype = 'planar_2link'\n")
    msg = error_of(path)
    assert msg.startswith("scenario broken.toml is not valid TOML:")
    assert "line 1" in msg


def test_unknown_shipped_name_suggests_one():
    msg = error_of("papr")
    assert "no shipped scenario named 'papr' (did you mean 'paper'?)" in msg
    assert "cartesian3d" in msg and "give a path to a .toml file" in msg


def test_missing_file(tmp_path):
    msg = error_of(tmp_path / "nowhere.toml")
    assert "scenario file" in msg and "nowhere.toml" in msg and "does not exist" in msg


# --- messages from the physical checks of build() ---------------------------------------------


def test_zero_initial_normal_estimate():
    msg = error_of("paper", {"estimates": {**PAPER_ESTIMATES, "normal": [0.0, 0.0]}})
    assert msg.startswith("[estimates] initial normal estimate must be a non-zero finite vector")
    assert "[0.0, 0.0]" in msg


def test_initial_estimate_outside_S():
    msg = error_of("paper", {"estimates": {**PAPER_ESTIMATES, "normal": [0.5, 0.0]}})
    assert "[estimates] initial normal estimate [0.5, 0.0] lies outside S" in msg
    assert "||n_hat(0)||^2 = 0.25 < epsilon = 0.5" in msg
    assert "lower epsilon or scale the estimate" in msg


def test_true_normal_outside_S():
    msg = error_of("paper", {"controller.epsilon": 0.99})
    assert "does not contain the true normal" in msg
    assert "n0^T n_s = 0.9659, 15.0 deg apart" in msg
    assert "lower [controller] epsilon" in msg


def test_true_normal_opposite_to_the_estimate():
    msg = error_of("paper", {"estimates": {**PAPER_ESTIMATES, "normal": [0.0, -1.0]}})
    assert "does not contain the true normal" in msg and "105.0 deg apart" in msg


def test_fingertip_not_in_contact_at_t0():
    msg = error_of("paper", {"initial": {"joint_angles_deg": [70.0, -90.0]}})
    assert "the fingertip is not in contact at t = 0" in msg
    assert "deformation -17.304 mm <= 0" in msg
    assert "move the initial pose or the surface" in msg


def test_contact_point_off_the_surface():
    msg = error_of("paper", {"initial.contact_point": [0.37, 0.17]})
    assert "[initial] contact_point [0.37, 0.17] is 8.184 mm off the surface" in msg


def test_unreachable_contact_point():
    msg = error_of("paper", {"initial.contact_point": [0.6, 0.5], "surface.point": [0.6, 0.5]})
    assert "is out of reach" in msg
    assert "the arm reaches 0.1000..0.5000 m" in msg


def test_initial_force_deeper_than_the_fingertip():
    msg = error_of("paper", {"initial.force": 1000.0})
    assert "needs a deformation of 100.00 mm, more than the fingertip radius 40.00 mm" in msg


def test_singular_initial_pose():
    q = np.radians([60.0, 0.0])
    tip = ac.robots.PlanarTwoLink().fk(q)
    msg = error_of("paper", {"initial": {"joint_angles_deg": [60.0, 0.0]}, "surface.point": tip.tolist()})
    assert "the initial pose q = [1.0472, 0.0] is singular" in msg


def test_force_reference_must_stay_positive():
    msg = error_of("paper", {"reference.force.offset": 2.0})  # 2 + 3 cos t
    assert "[reference.force] f_d(t) must stay > 0 N" in msg
    assert "min -1 N" in msg


def test_reference_dimension():
    msg = error_of("paper", {"reference.position.offset": [0.1, 0.2, 0.3]})
    assert "[reference.position] needs 2 components for this robot, got 3" in msg


def test_gain_vector_length_for_the_robot():
    assert "[controller] D needs 2 entries (diagonal), got 3" in error_of(
        "paper", {"controller.D": [1.0, 2.0, 3.0]}
    )
    assert "[controller] Gamma_n needs 2 entries, got 3" in error_of(
        "paper", {"controller.Gamma_n": [1.0, 2.0, 3.0]}
    )


def test_planar_angle_on_a_3d_robot():
    estimates = {"stiffness": 9500.0, "theta1": -0.02, "normal_angle_deg": 90.0}
    msg = error_of("cartesian3d", {"estimates": estimates})
    assert "[estimates] normal_angle_deg is for planar robots; give normal" in msg


def test_a_folder_named_like_a_shipped_scenario_does_not_shadow_it(tmp_path, monkeypatch):
    (tmp_path / "paper").mkdir()  # e.g. an output folder from `adaptive-contact run paper --out paper`
    (tmp_path / "paper_angles").mkdir()
    monkeypatch.chdir(tmp_path)
    assert load_scenario("paper").name == "paper"
    from adaptive_contact import campaign

    assert campaign.load_campaign("paper_angles").name == "paper_angles"
    with pytest.raises(ScenarioError, match="no shipped scenario named 'paperr' \\(did you mean 'paper'"):
        load_scenario("paperr")


def test_a_table_that_changes_its_type_replaces_the_parents(tmp_path):
    mj = tmp_path / "mj.toml"
    mj.write_text(
        'extends = "paper"\n[reference.force]\ntype = "min_jerk"\nstart = 4.0\nend = 9.0\nduration = 0.5\n'
    )
    force = load_scenario(mj).reference.force
    assert (force.type, force.start, force.end, force.duration) == ("min_jerk", 4.0, 9.0, 0.5)
    inline = tmp_path / "inline.toml"
    inline.write_text('extends = "paper"\n[reference]\nforce = {type = "constant", value = 7.0}\n')
    assert load_scenario(inline).reference.force.value == 7.0
    # The same type merges key by key, as before: only the offset changes.
    same = tmp_path / "same.toml"
    same.write_text('extends = "paper"\n[reference.force]\noffset = 8.0\n')
    paper_force = load_scenario("paper").reference.force
    got = load_scenario(same).reference.force
    assert got.offset == 8.0 and got.amplitude == paper_force.amplitude and got.type == paper_force.type


def test_an_error_in_an_inherited_key_names_the_file_that_set_it(tmp_path):
    (tmp_path / "bad.toml").write_text('extends = "paper"\n[controller]\nalpha = -1.0\n')
    (tmp_path / "child.toml").write_text('extends = "bad.toml"\n[controller]\nbeta = 0.5\n')
    with pytest.raises(ScenarioError) as err:
        load_scenario(tmp_path / "child.toml")
    want = "[controller] alpha must be > 0.0, got -1.0 (set in bad.toml) (scenario child.toml)"
    assert str(err.value) == want
    with pytest.raises(ScenarioError) as err:
        load_scenario(tmp_path / "bad.toml")
    assert "set in" not in str(err.value)  # its own key: no origin to name
    with pytest.raises(ScenarioError, match=r"got -2.0 \(set in an override\)"):
        load_scenario("paper", {"controller.alpha": -2.0})


def test_an_extends_cycle_and_a_file_that_is_not_utf8_fail_in_one_line(tmp_path):
    (tmp_path / "a.toml").write_text('extends = "b.toml"\n')
    (tmp_path / "b.toml").write_text('extends = "c.toml"\n')
    (tmp_path / "c.toml").write_text('extends = "a.toml"\n')
    with pytest.raises(ScenarioError) as err:
        load_scenario(tmp_path / "a.toml")
    assert (
        str(err.value)
        == "'extends' goes round in a circle: a.toml -> b.toml -> c.toml -> a.toml; break the cycle"
    )
    latin = tmp_path / "latin.toml"
    latin.write_bytes('extends = "paper"\n[controller]\nalpha = 11.0  # café\n'.encode("latin-1"))
    with pytest.raises(ScenarioError, match=r"latin.toml' is not UTF-8 text \(byte 50\); save it as UTF-8"):
        load_scenario(latin)
    from adaptive_contact import campaign

    (tmp_path / "camp.toml").write_bytes('base = "paper"  # é\n'.encode("latin-1"))
    with pytest.raises(ScenarioError, match="campaign file .* is not UTF-8 text"):
        campaign.load_campaign(tmp_path / "camp.toml")


@pytest.mark.parametrize(
    "duration, output_dt, n",
    [(1.2, 0.003, 401), (0.5, 0.3, 3), (0.3, 100.0, 2), (0.6, 0.001, 601)],
)
def test_the_continuous_output_grid_is_every_output_dt_and_the_end(duration, output_dt, n):
    """Whatever the solver's 0.5 s chunks: every k output_dt up to the duration, then the
    duration itself where it falls between two grid points."""
    grid = {"simulation.duration": duration, "simulation.output_dt": output_dt}
    setup = build(load_scenario("paper", grid))
    r = setup.simulate()
    k = np.arange(int(np.floor(duration / output_dt + 1e-9)) + 1) * output_dt
    want = k if abs(k[-1] - duration) < 1e-12 else np.append(k, duration)
    assert r.t.size == n and r.completed
    np.testing.assert_allclose(r.t, want, rtol=0, atol=1e-12)
    assert ac.compute_metrics(r)["duration_s"] == pytest.approx(duration)
