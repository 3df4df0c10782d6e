"""Real-loop robustness: sensor and actuator faults, contact loss, saturation, divergence and bad
input. Each shipped robustness scenario's outcome is asserted here."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from adaptive_contact import ScenarioError
from adaptive_contact.controller.safety import APPROACH, FAULT, HOLD, SATURATED
from adaptive_contact.metrics import compute_metrics, normal_angle_error_deg
from adaptive_contact.scenarios import build, load_scenario

# the compiled loops, loaded (or compiled once, under the suite's lock) before this module's runs
pytestmark = pytest.mark.usefixtures("compiled_loop")

ROBUSTNESS = [
    "noisy-sensor",
    "contact-break",
    "stiffness-jump",
    "stiffness-rise",
    "rotating-surface",
    "nan-burst",
]

_CACHE: dict = {}


def run(name, overrides=None):
    key = (name, json.dumps(overrides, sort_keys=True))
    if key not in _CACHE:
        r = build(load_scenario(name, overrides)).simulate()
        _CACHE[key] = (r, compute_metrics(r))
    return _CACHE[key]


def rms_force_error(r, t0, t1=math.inf):
    sel = (r.t >= t0) & (r.t <= t1)
    return float(np.sqrt(np.mean((r.f[sel] - r.f_d[sel]) ** 2)))


@pytest.mark.parametrize("name", ROBUSTNESS)
def test_shipped_scenario_never_gives_a_non_finite_torque_and_recovers(name):
    r, m = run(name)
    assert r.completed, r.stop_reason
    assert m["non_finite_torques"] == 0
    assert np.all(np.isfinite(r.u))
    # The force error and the normal estimate converge again after every disturbance.
    assert rms_force_error(r, 8.0) < 0.15
    assert m["final_normal_angle_error_deg"] < 1.0


def test_contact_break_reestablishes_contact_with_bounded_overshoot():
    r, m = run("contact-break")
    sc = load_scenario("contact-break")
    ev = sc.surface.events[0]
    k_s = sc.contact.stiffness
    v_app = sc.safety.approach_speed
    before = r.f[np.searchsorted(r.t, ev.start) - 1]
    # Contact is lost during the break and the supervisor approaches.
    assert np.any(r.status == APPROACH)
    gone = (r.t > ev.start + 0.02) & (r.t < ev.start + ev.duration - 0.01)
    assert np.all(r.f[gone] == 0.0)
    # Bound: when the surface comes back it meets a tip that has advanced at most
    # v_app * duration; a spring loaded by a step reaches at most twice its static force.
    bound = 2.0 * k_s * (before / k_s + v_app * ev.duration)
    peak = float(np.max(r.f[r.t >= ev.start]))
    assert peak <= bound, (peak, bound)
    # Later re-contacts made by the approach itself carry no spike above the reference.
    later = r.t >= ev.start + ev.duration + 0.1
    assert np.max(r.f[later] - r.f_d[later]) < 0.5
    assert r.status[-1] == 0 and r.f[-1] > 0


def test_supervision_lowers_the_recontact_peak():
    r_on, _ = run("contact-break")
    r_off, _ = run("contact-break", {"safety.supervise_contact": False})
    t0 = 3.0
    assert np.max(r_on.f[r_on.t >= t0]) < 0.7 * np.max(r_off.f[r_off.t >= t0])


def test_nan_burst_holds_the_last_reading_without_a_fault():
    r, m = run("nan-burst")
    assert m["non_finite_force_readings"] == 20
    assert int(np.sum(r.status == HOLD)) == 20
    assert m["fault_samples"] == 0
    after = (r.t > 3.1) & (r.t < 4.0)
    assert np.max(np.abs(r.f[after] - r.f_d[after]) / r.f_d[after]) < 0.02


def test_a_long_nan_burst_declares_a_fault_then_recovers():
    ov = {"sensors.force.nan_bursts": [[3.0, 200]], "safety.max_invalid": 50, "simulation.duration": 6.0}
    r, m = run("nan-burst", ov)
    assert m["fault_samples"] == 200 - 50 + 1 + 9  # from the 50th NaN until 10 valid samples
    assert m["non_finite_torques"] == 0
    assert r.status[-1] == 0
    assert rms_force_error(r, 5.0) < 0.1


def test_noise_leaves_a_bounded_steady_state_error():
    r, m = run("noisy-sensor")
    # Measured: RMS force error over the last 2 s about 0.07 N with sigma = 0.2 N and a 30 Hz
    # filter; the normal estimate ends within 0.01 deg.
    assert 0.01 < m["rms_force_error_last_2s_N"] < 0.15
    r_nf, m_nf = run("noisy-sensor", {"safety.force_filter_hz": None, "simulation.duration": 4.0})
    assert m_nf["non_finite_torques"] == 0
    # The filter reduces the torque ripple the noise causes.
    ripple = lambda res: float(np.std(np.diff(res.u[res.t > 3.0], axis=0)))
    assert ripple(r) < ripple(r_nf)


def test_stiffness_jump_and_rise_reconverge():
    for name in ("stiffness-jump", "stiffness-rise"):
        r, m = run(name)
        assert rms_force_error(r, 6.0) < 0.1, name
        assert not np.any(r.status == FAULT)


def test_stiffness_limit_is_reported_near_the_sampled_loop_limit():
    _, m = run("stiffness-rise")
    assert 3e4 < m["stiffness_limit"] < 7e4  # the analysis at 1 kHz (docs/robustness.md)
    assert not m["true_stiffness_near_limit"]
    ov = {
        "surface.events": [{"type": "stiffness", "time": 1.0, "stiffness": 9.0e4}],
        "simulation.duration": 1.5,
    }
    _, m = run("stiffness-rise", ov)
    assert m["true_stiffness_near_limit"]
    _, m = run("stiffness-rise", {"estimates.stiffness": 9.0e4, "simulation.duration": 0.2})
    assert m["stiffness_near_limit"]


def test_rotating_surface_is_tracked():
    r, m = run("rotating-surface")
    ang = normal_angle_error_deg(r)
    during = (r.t >= 3.0) & (r.t <= 5.0)
    assert np.max(ang[during]) < 10.0  # 10 deg of rotation in all; the estimate follows
    assert ang[-1] < 0.5
    assert np.degrees(np.arccos(r.n_s[0] @ r.n_s[-1])) == pytest.approx(10.0, abs=1e-6)


def test_torque_saturation_with_anti_windup():
    ov = {
        "simulation.mode": "sampled",
        "simulation.duration": 2.0,
        "safety": {"tau_max": 4.0},
        "actuators": {"tau_max": 4.0},
    }
    r, m = run("paper", ov)
    assert np.max(np.abs(r.u)) <= 4.0 + 1e-12
    assert np.any(r.status == SATURATED)
    r_w, _ = run("paper", {**ov, "safety": {"tau_max": 4.0, "anti_windup": False}})
    assert np.ptp(r.delta_F) < np.ptp(r_w.delta_F)


def test_leakage_keeps_theta_near_its_initial_value():
    base = {"simulation.duration": 2.0}
    r0, _ = run("noisy-sensor", base)
    r1, _ = run("noisy-sensor", {**base, "safety.leakage": 2.0})
    drift = lambda res: float(np.max(np.abs(res.theta_hat[:, 1] - res.theta_hat[0, 1])))
    assert drift(r1) < drift(r0)


def test_dropouts_spikes_delay_quantisation_and_jitter_stay_finite():
    # One sample of delay: two samples bring this loop close to its stability limit at
    # k_s = 1e4 (measured: 0.23 N RMS force error alone, about 4 N with the other effects).
    ov = {
        "sensors": {
            "seed": 3,
            "force": {
                "noise_std": 0.1,
                "resolution": 0.05,
                "delay_samples": 1,
                "dropout_prob": 0.02,
                "spike_prob": 0.01,
                "spike_magnitude": 5.0,
            },
            "encoder": {"resolution": 1e-5, "velocity_noise_std": 1e-3},
        },
        "simulation.jitter": 0.2,
        "simulation.duration": 5.0,
        "safety.force_filter_hz": 30.0,
    }
    r, m = run("nan-burst", ov)
    assert r.completed, r.stop_reason
    assert m["non_finite_torques"] == 0
    assert m["non_finite_force_readings"] > 50
    assert m["final_normal_angle_error_deg"] < 1.0
    # Bounded, not small: with one sample of delay and 20 % jitter the force loop rings; measured
    # 0.5-0.9 N RMS depending on the noise realisation.
    assert rms_force_error(r, 4.0) < 2.0


def test_force_sensor_bias_offsets_the_true_force_by_the_bias():
    ov = {"sensors": {"force": {"bias": 0.2}}, "simulation.duration": 5.0}
    r, m = run("nan-burst", ov)
    sel = r.t >= 4.0
    # The loop drives the reading to f_d, so the true force sits one bias below it.
    assert float(np.mean(r.f[sel] - r.f_d[sel])) == pytest.approx(-0.2, abs=0.03)
    assert m["non_finite_torques"] == 0


def test_diverging_run_stops_with_reason_and_keeps_partial_results():
    r = build(
        load_scenario(
            "paper", {"controller.D": [7.5, 100.0], "simulation.mode": "sampled", "simulation.duration": 1.0}
        )
    ).simulate()
    assert r.outcome == "diverged" and not r.completed
    assert "faster than" in r.reason and "t = " in r.reason and r.reason == r.stop_reason
    assert 0 < r.t.size < 1001 and r.t[-1] < 1.0
    assert compute_metrics(r)["outcome"] == "diverged"


def test_cli_writes_partial_results_of_a_diverging_run(tmp_path):
    from typer.testing import CliRunner

    from adaptive_contact.cli import app

    scen = tmp_path / "bad.toml"
    scen.write_text(
        'extends = "paper"\n[controller]\nD = [7.5, 100.0]\n[simulation]\nmode = "sampled"\nduration = 0.5\n'
    )
    res = CliRunner().invoke(app, ["run", str(scen), "--out", str(tmp_path / "out"), "--no-figures"])
    assert res.exit_code == 1
    assert "diverged" in res.output
    assert (tmp_path / "out" / "timeseries.csv").exists()
    assert json.loads((tmp_path / "out" / "metrics.json").read_text())["outcome"] == "diverged"


@pytest.mark.parametrize("name", ["paper", "cartesian3d", *ROBUSTNESS])
def test_same_seed_same_trajectory(name):
    ov = {"simulation.mode": "sampled", "simulation.duration": 0.3}
    a = build(load_scenario(name, ov)).simulate()
    b = build(load_scenario(name, ov)).simulate()
    for field in ("f", "u", "n_hat", "theta_hat", "status"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))


def test_different_sensor_seed_changes_the_noise():
    ov = {"simulation.duration": 0.2}
    a = build(load_scenario("noisy-sensor", ov)).simulate()
    b = build(load_scenario("noisy-sensor", {**ov, "sensors.seed": 99})).simulate()
    assert not np.array_equal(a.f_measured, b.f_measured)


# Property-based: any admissible set-up either converges or says why, never with a traceback.
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    angle=st.floats(80.0, 130.0),
    err=st.floats(-55.0, 55.0),
    k_s=st.floats(2.0, 6.0).map(lambda e: 10.0**e),
    alpha=st.floats(2.0, 30.0),
    gamma=st.floats(0.0, 2.0),
)
def test_any_admissible_setup_converges_or_reports_why(angle, err, k_s, alpha, gamma):
    """The outcome is the one the series show, checked here from the series themselves, and any
    outcome but converged says why in one line."""
    from adaptive_contact import Outcome

    ov = {
        "surface.angle_deg": angle,
        "estimates.normal_angle_deg": angle - 15.0 + err,
        "contact.stiffness": k_s,
        "estimates.stiffness": 0.95 * k_s,
        "controller.alpha": alpha,
        "controller.gamma": gamma,
        "simulation.mode": "sampled",
        "simulation.duration": 0.4,
        "safety": {},
    }
    try:
        setup = build(load_scenario("paper", ov))
    except ScenarioError as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    rec = setup.run()
    r, m = rec.result, rec.metrics
    outcome, reason = rec.outcome, rec.reason
    assert (outcome, reason) == (m["outcome"], m["reason"]) == (r.outcome, r.reason)
    assert m["non_finite_torques"] == 0
    if not r.completed:
        assert outcome is Outcome.DIVERGED and reason == r.stop_reason
    elif np.any(r.f <= 0.0):
        t_lost = r.t[np.flatnonzero(r.f <= 0.0)[0]]
        assert outcome is Outcome.CONTACT_LOST and f"t = {t_lost:.4f} s" in reason
    else:
        window = r.t >= r.t[-1] - 1.0
        ok = (
            np.max(np.abs(r.f - r.f_d)[window] / r.f_d[window]) < 0.02
            and normal_angle_error_deg(r)[-1] < 1.0
            and abs(r.e_tan[-1]) < 1e-3
        )
        assert outcome is (Outcome.CONVERGED if ok else Outcome.NOT_CONVERGED)
        assert ok == (reason == "")
    assert "\n" not in reason
