"""The sampled loop's stability from its linearised one-period map (adaptive_contact.margins)."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from adaptive_contact import SampledData, build, load_scenario, margins, run
from adaptive_contact.cli import app

# the compiled loops, loaded (or compiled once, under the suite's lock) before this module's runs
pytestmark = pytest.mark.usefixtures("compiled_loop")

SAMPLED = {"simulation.mode": "sampled"}
# The paper's arm, gains and contact with constant references: an equilibrium, where the
# frozen-time analysis is the whole story.
CONSTANT = {
    **SAMPLED,
    "reference.force": {"type": "constant", "value": 9.0},
    "reference.position": {"type": "constant", "value": [0.3915, 0.2001]},
}


def test_modes_tell_neutral_estimates_from_the_contact_mode():
    """Eigenvalues at z = 1 are neutral; the fast mode's frequency and damping are those of
    the continuous-time pole it samples."""
    dt, wn, zeta = 1e-3, 2 * np.pi * 40.0, 0.2
    s = -zeta * wn + 1j * wn * np.sqrt(1 - zeta**2)
    z = np.exp(s * dt)
    A = np.zeros((6, 6))
    A[:4, :4] = np.diag([1.0, 1.0, 0.999, 0.5])
    A[4:, 4:] = [[z.real, -z.imag], [z.imag, z.real]]
    m = margins.modes_of(A, dt)
    assert m.neutral == 2 and m.rho == pytest.approx(0.999)
    assert m.contact_hz == pytest.approx(40.0 * np.sqrt(1 - zeta**2), rel=1e-9)
    assert m.contact_damping == pytest.approx(zeta, rel=1e-9)


def test_the_loop_broken_at_the_force_closes_to_the_one_period_map():
    """(A, B, C) of the loop broken at the force reading closes (f_meas = C z) to the
    Jacobian of the one-period map, with and without a sensor delay."""
    for delay in (0, 2):
        setup = build(load_scenario("paper", SAMPLED))
        loop = margins.Loop(setup, 1000.0, delay)
        ((t, *rest),) = margins.nominal_points(setup, 1000.0, [0.5])
        z, like = loop.point(t, *rest)
        A, B, C = loop.broken_at_force(z, t, like)
        J = loop.jacobian(z, t, like)
        np.testing.assert_allclose(A + B @ C, J, atol=1e-6 * np.max(np.abs(J)))
        assert z.size == 2 * 2 + 2 + 2 + 1 + delay


def test_the_map_is_the_simulators_step():
    """Iterated from the recorded state at t = 1 s, the map reproduces the sampled run's next
    recorded states (the same controller step and plant advance)."""
    setup = build(load_scenario("paper", {**SAMPLED, "simulation.duration": 1.1}))
    res = setup.simulate(SampledData(1000.0))
    loop = margins.Loop(setup, 1000.0)
    ((t, *rest),) = margins.nominal_points(setup, 1000.0, [1.0])
    z, like = loop.point(t, *rest)
    for k in range(1, 20):
        z, like = loop.step(z, t + (k - 1) * 1e-3, like)
        j = 1000 + k
        np.testing.assert_allclose(z[:2], res.q[j], atol=1e-12)
        np.testing.assert_allclose(z[4:6], res.theta_hat[j], rtol=1e-10)


@pytest.fixture(scope="module")
def constant_limit():
    return margins.stiffness_limit(load_scenario("paper", CONSTANT), 1000.0)


def test_the_predicted_limit_splits_converging_from_growing_runs(constant_limit):
    """At an equilibrium the prediction is sharp: 20-s runs at 0.9x the predicted limit
    converge with a shrinking force-error envelope, at 1.1x the envelope grows until contact
    is lost."""
    assert 5e4 < constant_limit < 1e5
    slopes = {}
    for factor in (0.9, 1.1):
        k = factor * constant_limit
        sc = load_scenario(
            "paper",
            {
                **CONSTANT,
                "simulation.duration": 20.0,
                "contact.stiffness": k,
                "estimates.stiffness": 0.95 * k,
            },
        )
        record = run(build(sc), SampledData(1000.0), engine="auto")
        t, e = record.result.t, np.abs(record.result.f - record.result.f_d)
        env = [np.max(e[(t >= a) & (t < a + 0.5)]) for a in np.arange(1.0, 2.5, 0.5)]
        slopes[factor] = np.polyfit(np.arange(len(env)), np.log(env), 1)[0]
        assert (record.outcome == "converged") == (factor < 1), record.reason
    assert slopes[0.9] < 0 < slopes[1.1]


def test_rate_and_delay_move_the_limit_as_sampling_does(constant_limit):
    """The limit grows with the rate (about in proportion) and falls with a force-sensor delay."""
    sc = load_scenario("paper", CONSTANT)
    at_2k = margins.stiffness_limit(sc, 2000.0, rtol=0.05)
    delayed = margins.stiffness_limit(sc, 1000.0, 1, rtol=0.05)
    assert 1.6 < at_2k / constant_limit < 2.4
    assert delayed < 0.7 * constant_limit


def test_margins_cli_prints_and_writes_the_analysis(tmp_path):
    out = tmp_path / "m.json"
    result = CliRunner().invoke(app, ["margins", "paper", "--rate", "1000", "--json", str(out)])
    assert result.exit_code == 0, result.output
    assert "stiffness limit" in result.output and "contact mode" in result.output
    d = json.loads(out.read_text())
    assert d["stable"] and d["rho"] < 1.0 and 3e4 < d["stiffness_limit"] < 7e4
    assert d["worst"]["contact_mode"]["frequency_hz"] > 10
    bad = CliRunner().invoke(app, ["margins", "paper", "--rate", "0.5"])
    assert bad.exit_code == 2 and "rate_hz" in bad.output


def test_the_supervisors_filter_is_part_of_the_loop():
    """noisy-sensor's 30 Hz force filter (in the supervisor) is a state of the map and lowers
    the limit: at 3e4 N/m and 1 kHz the filtered loop's contact mode is unstable, the paper's
    unfiltered one stable."""
    filtered = load_scenario("noisy-sensor")
    loop = margins.Loop(build(filtered), 1000.0)
    assert loop.supervised and loop.filtered and loop.delay == 0
    assert margins.radii_at_stiffness(filtered, 3e4, 1000.0)[1] > 1.0
    plain = load_scenario("paper", SAMPLED)
    assert margins.radii_at_stiffness(plain, 3e4, 1000.0)[1] < 1.0


@pytest.mark.parametrize("delay", ["-1", "100000000"])
def test_a_delay_outside_the_analysis_is_one_line(delay):
    result = CliRunner().invoke(app, ["margins", "paper", "--delay", delay])
    assert result.exit_code == 2 and "force-sensor delay must be 0 to 1000 samples" in result.output
