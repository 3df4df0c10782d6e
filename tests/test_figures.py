"""Figures that say what they show: titles naming the run, units on the axes, signed angles on
linear axes, the fault figure only where there were faults, campaign heat maps with units and
short tick values, and the animation's estimate and force arrow."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pytest

from adaptive_contact import plots
from adaptive_contact.animation import animation_title, estimate_offset, estimated_surface, force_arrow
from adaptive_contact.campaign.plots import axis_label, campaign_title, heatmap_metric, tick_text, unit_of
from adaptive_contact.scenarios import build, load_scenario
from adaptive_contact.simulation import SampledData


def _run(name, overrides=None, rate=1000.0):
    setup = build(load_scenario(name, {"simulation.duration": 0.3, **(overrides or {})}))
    return setup, setup.simulate(SampledData(rate) if rate else None)


@pytest.fixture(scope="module")
def paper():
    return _run("paper")


@pytest.fixture(scope="module")
def cartesian():
    return _run("cartesian3d")


@pytest.fixture(scope="module")
def contact_break():
    ev = [{"type": "shift", "start": 0.1, "duration": 0.2, "distance": 0.005}]
    return _run("contact-break", {"surface.events": ev, "simulation.duration": 0.5})


@pytest.fixture(scope="module")
def mujoco_run(paper):
    mujoco_plant = pytest.importorskip("adaptive_contact.plants.mujoco_plant")
    setup, _ = paper
    return mujoco_plant.simulate_on_mujoco(setup, SampledData(1000.0), 0.2)


def _titles(r):
    figs = plots.figures(r)
    try:
        return {name: fig.get_suptitle() for name, fig in figs.items()}
    finally:
        for fig in figs.values():
            plt.close(fig)


# -- run titles ------------------------------------------------------------------------------------


def test_every_figure_of_a_sampled_run_names_scenario_plant_and_rate(paper):
    _, r = paper
    titles = _titles(r)
    assert set(titles) == set(plots.figure_names(r)) and "fig9_control_input.png" in titles
    for name, title in titles.items():
        assert title == "paper · analytic plant · sampled 1000 Hz", name


def test_a_continuous_run_says_so():
    _, r = _run("paper", {"simulation.duration": 0.05}, rate=None)
    assert r.mode == "continuous"
    assert plots.run_title(r) == "paper · analytic plant · continuous time"
    fig = plots.fig_lyapunov(r)
    try:
        assert fig.get_suptitle() == plots.run_title(r)
    finally:
        plt.close(fig)


def test_every_figure_of_a_mujoco_run_names_the_plant_and_rate(mujoco_run):
    titles = _titles(mujoco_run)
    assert titles
    for name, title in titles.items():
        assert "MuJoCo plant" in title and "sampled 1000 Hz" in title, name


def test_friction_is_in_the_title_where_the_result_records_it(paper, mujoco_run):
    from dataclasses import replace

    from adaptive_contact.animation import overlay_figure

    _, ra = paper
    rm = replace(mujoco_run, meta={**mujoco_run.meta, "friction": 0.3})
    assert plots.run_title(rm) == "paper · MuJoCo plant · sampled 1000 Hz · friction μ = 0.3"
    assert "friction" not in plots.run_title(ra)
    fig = overlay_figure(ra, rm)
    try:
        title = fig.get_suptitle()
        assert "analytic plant (frictionless) vs MuJoCo plant (friction μ = 0.3)" in title
        assert "sampled 1000 Hz" in title
        assert all(ax.get_yscale() == "linear" for ax in fig.axes)  # no log axis on signed errors
    finally:
        plt.close(fig)
    assert mujoco_run.meta["friction"] == 0.0  # simulate_on_mujoco records it
    fig = overlay_figure(ra, mujoco_run)
    try:
        assert "MuJoCo plant (frictionless)" in fig.get_suptitle()
    finally:
        plt.close(fig)
    unknown = replace(mujoco_run, meta={k: v for k, v in mujoco_run.meta.items() if k != "friction"})
    fig = overlay_figure(ra, unknown)
    try:
        assert "MuJoCo plant (friction not recorded)" in fig.get_suptitle()
    finally:
        plt.close(fig)


def test_the_animation_heading_names_the_run(paper):
    _, r = paper
    assert animation_title(r) == plots.run_title(r)
    assert animation_title(r, mujoco=True) == plots.run_title(r) + " · drawn by MuJoCo"
    assert animation_title(r, "mine") == "mine"


# -- units and axes --------------------------------------------------------------------------------


def _ylabels(fig):
    return [ax.get_ylabel() for ax in fig.axes]


def test_lyapunov_axes_are_in_joules(paper):
    _, r = paper
    for make in (plots.fig_lyapunov, plots.fig_overview):
        fig = make(r)
        try:
            assert any(lab == "V (J)" for lab in _ylabels(fig)), _ylabels(fig)
        finally:
            plt.close(fig)


def test_torque_axis_in_newton_metres_for_the_arm_and_newtons_for_the_cartesian_robot(paper, cartesian):
    for (_, r), unit in ((paper, "N·m"), (cartesian, "N")):
        fig = plots.fig_torque(r)
        try:
            assert fig.axes[0].get_ylabel() == f"u ({unit})"
        finally:
            plt.close(fig)
    _, r = paper
    assert plots.torque_unit(r) == "N·m"
    r.meta["robot"] = "cartesian"  # the result's own word wins over the kinematics
    try:
        assert plots.torque_unit(r) == "N"
    finally:
        del r.meta["robot"]


def test_normal_angle_error_is_signed_on_a_linear_axis(paper):
    _, r = paper
    err = plots.signed_normal_angle_deg(r)
    assert err[0] == pytest.approx(-15.0, abs=1e-9)  # n_hat(0) at 90 deg, n_s at 105 deg
    np.testing.assert_allclose(np.abs(err), plots.normal_angle_error_deg(r), atol=1e-9)
    fig = plots.fig_normal_angle(r)
    try:
        ax = fig.axes[0]
        assert ax.get_yscale() == "linear"
        assert np.min(ax.lines[0].get_ydata()) < 0
    finally:
        plt.close(fig)


# -- the fault figure ------------------------------------------------------------------------------


def test_fault_figure_only_for_runs_with_faults(paper, contact_break, tmp_path):
    _, r = paper
    assert not plots.has_faults(r)
    names = [p.name for p in plots.save_figures(r, tmp_path / "paper")]
    assert "fault_injection.png" not in names and not (tmp_path / "paper" / "fault_injection.png").exists()
    assert "fig5_force.png" in names
    _, rb = contact_break
    assert np.any(rb.status != 0)
    assert plots.has_faults(rb)
    names = [p.name for p in plots.save_figures(rb, tmp_path / "break")]
    assert (
        "fault_injection.png" in names and (tmp_path / "break" / "fault_injection.png").stat().st_size > 5000
    )


# -- campaign figures ------------------------------------------------------------------------------


def test_heat_map_ticks_have_three_significant_digits():
    assert tick_text(14736.1) == "1.47e4"
    assert tick_text(1000.0) == "1e3"
    assert tick_text(105.0) == "105"
    assert tick_text(0.95) == "0.95"
    assert tick_text(1.5e-5) == "1.5e-5"
    assert tick_text("up") == "up"


def test_heat_map_axes_carry_units():
    assert unit_of("contact.stiffness") == "N/m^μ"
    assert unit_of("surface.angle_deg") == "deg"
    assert unit_of("force_settling_time_s") == "s"
    assert unit_of("max_abs_torque_Nm") == "N·m"
    assert axis_label("contact.exponent") == "contact.exponent (–)"
    assert axis_label("normal_error_deg") == "normal_error_deg (deg)"
    xs, ys = [1000.0, 14736.1], [75.0, 90.0]
    cols = {
        "contact.stiffness": [1000.0, 14736.1, 1000.0, 14736.1],
        "surface.angle_deg": [75.0, 75.0, 90.0, 90.0],
        "force_settling_time_s": [0.1, 0.2, 0.3, 0.4],
    }
    fig = heatmap_metric(cols, "contact.stiffness", xs, "surface.angle_deg", ys, "force_settling_time_s")
    ax = fig.axes[0]
    assert ax.get_xlabel() == "contact.stiffness (N/m^μ)"
    assert ax.get_ylabel() == "surface.angle_deg (deg)"
    assert [t.get_text() for t in ax.get_xticklabels()] == ["1e3", "1.47e4"]
    assert fig.axes[1].get_ylabel() == "force_settling_time_s (s)"  # the colour bar


def test_campaign_figures_name_the_campaign_plant_and_rate():
    from adaptive_contact.campaign import load_campaign

    camp = load_campaign("stiffness_mu")
    assert campaign_title(camp) == "stiffness_mu · base paper · analytic plant · sampled 1000 Hz"
    assert axis_label("stiffness_estimate_ratio", camp) == "stiffness_estimate_ratio (× contact.stiffness)"


# -- the animation's geometry ------------------------------------------------------------------


def test_estimated_surface_is_the_controllers_with_a_unit_normal(paper):
    _, r = paper
    k = r.t.size - 1
    # A non-unit n_hat: the drawn normal is normalised, and the surface lies where the controller's
    # deformation estimate r - theta1_hat + n_hat^T p (eq 6) puts it, at theta1_hat - n_hat^T p.
    r2 = r.__class__(**{**r.__dict__, "n_hat": 1.3 * r.n_hat})
    n, x = estimated_surface(r2, k)
    assert np.linalg.norm(n) == pytest.approx(1.0)
    np.testing.assert_allclose(n, r.n_hat[k] / np.linalg.norm(r.n_hat[k]), atol=1e-12)
    p = r2.p[k]
    assert n @ (x - p) == pytest.approx(r2.theta_hat[k, 1] - r2.n_hat[k] @ p)
    np.testing.assert_allclose(x - p, (n @ (x - p)) * n, atol=1e-12)  # the point nearest the tip
    # A unit n_hat: the plane n_hat^T x = theta1_hat.
    unit = r.n_hat / np.linalg.norm(r.n_hat, axis=1, keepdims=True)
    n3, x3 = estimated_surface(r.__class__(**{**r.__dict__, "n_hat": unit}), k)
    assert unit[k] @ x3 == pytest.approx(r.theta_hat[k, 1], abs=1e-12)
    # The heading's offset: from the true surface n_s^T x = theta_1, along n_s.
    x1 = estimated_surface(r, k)[1]
    assert estimate_offset(r, k) == pytest.approx(r.n_s[k] @ x1 - r.theta[k, 1], abs=1e-12)
    assert estimate_offset(r, k) != pytest.approx(0.0, abs=1e-4)  # theta1_hat is not identified


def test_force_arrow_ends_at_the_contact_point_outside_the_fingertip(paper):
    from adaptive_contact.animation import FORCE_SCALE, fingertip_radius

    _, r = paper
    radius = fingertip_radius(r)
    k = r.t.size // 2
    tail, head = force_arrow(r, k, radius)
    p, ns = r.p[k], r.n_s[k]
    np.testing.assert_allclose(head, p + radius * ns, atol=1e-12)  # the contact point
    assert np.linalg.norm(tail - p) == pytest.approx(radius + FORCE_SCALE * r.f[k])  # outside the tip
    assert ns @ (tail - head) > 0  # drawn from inside the material, pointing out of the surface
