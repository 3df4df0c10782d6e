"""One outcome vocabulary and one entry point: every engine, the batch layer, campaigns and the
CLI judge a run the same way, from its physics."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from typer.testing import CliRunner

import adaptive_contact as ac
from adaptive_contact import batch
from adaptive_contact.cli import app
from adaptive_contact.outcome import OUTCOMES, judge

# The paper's arm on an 8e4 N/m surface (stiffness estimate 5 % low) at 1 kHz: the force loop
# rings up over seconds and the fingertip leaves the surface at t = 4.2 s. The loop is unstable,
# so it amplifies the last bits of the machine's math library: the instant moves by about 10 ms
# between machines (4.202 s with AVX-512, 4.214 s with AVX2), and the tests read it off the run.
STIFF = {
    "contact.stiffness": 8e4,
    "estimates.stiffness": 7.6e4,
    "simulation.mode": "sampled",
    "simulation.rate_hz": 1000.0,
    "simulation.duration": 5.5,
}
LOST_AT = re.compile(r"force reached 0 N at t = 4\.[12]\d{3} s")


@pytest.fixture(scope="module")
def stiff():
    return ac.build(ac.load_scenario("paper", STIFF))


def test_the_outcomes_and_their_messages():
    assert [str(o) for o in OUTCOMES] == [
        "converged",
        "not_converged",
        "contact_lost",
        "diverged",
        "invalid",
        "failed",
    ]
    assert all(o.message and "\n" not in o.message for o in OUTCOMES)
    assert [o for o in OUTCOMES if o.completed] == [
        ac.Outcome.CONVERGED,
        ac.Outcome.NOT_CONVERGED,
        ac.Outcome.CONTACT_LOST,
    ]


def test_a_run_that_loses_contact_says_so_on_the_reference_path(stiff):
    rec = ac.run(stiff)
    r = rec.result
    assert r.completed and r.t[-1] == pytest.approx(5.5)
    assert np.min(r.f) <= 0.0 and rec.metrics["rms_force_error_last_2s_N"] > 5.0
    t_lost = r.t[np.argmax(r.f <= 0.0)]
    assert (rec.outcome, rec.reason) == ("contact_lost", f"force reached 0 N at t = {t_lost:.4f} s")
    assert LOST_AT.fullmatch(rec.reason)
    assert (r.outcome, r.reason) == (rec.outcome, rec.reason)
    assert rec.metrics["outcome"] == "contact_lost" and rec.engine == "reference"
    # Outside every band at the end: no settling time is reported, each says why.
    for key in ("force_settling_time_s", "tangential_settling_time_s", "normal_settling_time_1deg_s"):
        assert rec.metrics[key] is None
        assert rec.metrics["not_settled"][key].startswith("never within")
    assert "2 % of f_d" in rec.metrics["not_settled"]["force_settling_time_s"]


def test_settling_times_that_happened_are_kept(paper_sampled):
    m = ac.compute_metrics(paper_sampled)
    assert m["not_settled"] == {}
    assert m["force_settling_time_s"] == pytest.approx(0.241, abs=1e-9)  # the sampled run at 1 kHz
    stopped = ac.compute_metrics(paper_sampled)
    stopped.update(stop_reason="diverged: x", force_settling_time_s=1.0)
    from adaptive_contact.metrics import settled_or_null

    assert settled_or_null(stopped)["force_settling_time_s"] is None
    assert stopped["not_settled"]["force_settling_time_s"] == "the run stopped early"


@pytest.mark.usefixtures("compiled_loop")
def test_a_run_that_loses_contact_says_so_on_every_engine(stiff):
    ref = ac.run(stiff)
    compiled = ac.run(stiff, engine="compiled")
    lanes, auto_metrics = ac.run([stiff, stiff], engine="lanes", record=False)
    auto = ac.run(stiff, engine="auto")
    assert [r.engine for r in (compiled, lanes, auto)] == ["compiled", "lanes", "compiled"]
    # The loop is unstable: round-off grows with the oscillation, so the engines part by a few
    # periods before the fingertip leaves (the reference at 4.202 s, the compiled loops 4.21 s).
    for rec in (compiled, lanes, auto_metrics, auto):
        assert rec.outcome == ref.outcome == "contact_lost", rec.engine
        assert rec.metrics["contact_lost_at_s"] == pytest.approx(4.202, abs=0.02), rec.engine
        assert rec.reason == f"force reached 0 N at t = {rec.metrics['contact_lost_at_s']:.4f} s"
    assert lanes.result is None and compiled.result is not None
    rows = batch.run_batch("paper", [STIFF], engine="lanes", workers=1).rows
    assert (rows[0]["outcome"], rows[0]["reason"]) == ("contact_lost", lanes.reason)


def test_the_cli_reports_the_lost_contact_and_exits_0(tmp_path):
    scen = tmp_path / "stiff.toml"
    scen.write_text(
        'extends = "paper"\n[contact]\nstiffness = 8e4\n[estimates]\nstiffness = 7.6e4\n'
        '[simulation]\nmode = "sampled"\nrate_hz = 1000.0\nduration = 5.5\n'
    )
    res = CliRunner().invoke(app, ["run", str(scen), "--out", str(tmp_path / "out"), "--no-figures"])
    assert res.exit_code == 0, res.output
    last = res.output.strip().splitlines()[-1]
    assert last.startswith("outcome: contact_lost: ") and LOST_AT.fullmatch(last.split(": ", 2)[2])
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert (metrics["outcome"], metrics["reason"]) == ("contact_lost", last.split(": ", 2)[2])


def test_a_converged_run_has_no_outcome_line(tmp_path):
    res = CliRunner().invoke(
        app, ["run", "paper", "--mode", "sampled", "--out", str(tmp_path / "o"), "--no-figures"]
    )
    assert res.exit_code == 0, res.output
    assert "outcome:" not in res.output
    assert json.loads((tmp_path / "o" / "metrics.json").read_text())["outcome"] == "converged"


def test_invalid_and_failed_runs_are_records_not_crashes(paper_setup):
    rows = batch.run_batch(
        "paper",
        [{"contact.stiffness": -1.0}, {"simulation.mode": "sampled", "simulation.duration": 0.01}],
        workers=1,
    ).rows
    assert rows[0]["outcome"] == "invalid"
    assert rows[0]["reason"].startswith("[contact] stiffness must be >= 1e-06")
    assert rows[1]["outcome"] in ("converged", "not_converged")

    def broken(setups):
        raise RuntimeError("no such engine")

    (row,) = batch.run_batch("paper", [{"controller.alpha": 11.0}], engine=broken, workers=1).rows
    assert (row["outcome"], row["reason"]) == ("failed", "RuntimeError: no such engine")


def test_judge_orders_its_checks():
    base = {
        "stop_reason": "",
        "finite_series": True,
        "non_finite_torques": 0,
        "contact_lost": False,
        "max_rel_force_error_window": 0.001,
        "final_normal_angle_error_deg": 0.1,
        "final_abs_tangential_error_m": 1e-4,
        "duration_s": 3.0,
    }
    assert judge(base)[:2] == ("converged", "")
    lost = {**base, "contact_lost": True, "contact_lost_at_s": 1.5, "min_force_N": 0.0}
    assert judge(lost)[:2] == ("contact_lost", "force reached 0 N at t = 1.5000 s")
    assert judge({**lost, "finite_series": False})[0] == "diverged"
    assert judge({**lost, "stop_reason": "singular: J"})[:2] == ("diverged", "singular: J")
    strict = ac.Criteria(force_band=1e-4, normal_deg=0.05, tangential_m=1e-5)
    outcome, reason, checks = judge(base, strict)
    assert outcome == "not_converged" and reason.count(";") == 2
    assert checks == {"ok_force": False, "ok_normal": False, "ok_tangential": False}
    with pytest.raises(ValueError, match="force_band must be a finite number > 0"):
        ac.Criteria(force_band=float("nan"))


def test_run_refuses_what_it_cannot_do(paper_setup):
    with pytest.raises(ValueError, match="unknown engine 'fast'; known: reference, compiled, lanes, auto"):
        ac.run(paper_setup, engine="fast")
    with pytest.raises(ValueError, match="keeps no trajectories; pass record=False"):
        ac.run(paper_setup, engine="lanes")
    with pytest.raises(TypeError, match="mode must be ContinuousTime.*got 'sampled'"):
        ac.run(paper_setup, "sampled")
    with pytest.raises(TypeError, match="criteria must be an adaptive_contact.Criteria"):
        ac.run(paper_setup, criteria={"force_band": 0.05})


def test_run_takes_another_plant_on_the_engines_that_cover_it():
    """A bare MuJoCo plant runs on the compiled controller step (auto and compiled); one under a
    wrapper only on the readable path: auto falls back to it, compiled says why not."""
    from adaptive_contact.plants.mujoco_plant import mujoco_plant_for

    setup = ac.build(ac.load_scenario("paper", {"simulation.mode": "sampled", "simulation.duration": 0.3}))
    plant = mujoco_plant_for(setup)
    rec = ac.run(setup, engine="auto", plant=plant)
    assert rec.engine == "compiled" and rec.result.completed and rec.result.t[-1] == pytest.approx(0.3)
    assert rec.outcome == rec.result.outcome and rec.outcome.completed
    assert not np.array_equal(rec.result.f, ac.run(setup).result.f)  # MuJoCo's contact, not the model's
    readable = ac.run(setup, engine="reference", plant=plant)
    np.testing.assert_allclose(rec.result.f, readable.result.f, rtol=1e-9, atol=1e-12)
    wrapped = ac.build(
        ac.load_scenario(
            "paper", {"simulation.mode": "sampled", "simulation.duration": 0.3, "actuators.tau_max": 50.0}
        )
    )
    saturated = mujoco_plant_for(wrapped)
    assert ac.run(wrapped, engine="auto", plant=saturated).engine == "reference"
    strict = ac.run(wrapped, engine="compiled", plant=saturated)
    assert strict.outcome == "failed" and "analytic plant" in strict.reason


def test_metrics_json_is_strict_json_with_the_non_finite_values_named(tmp_path):
    import math

    from adaptive_contact.metrics import write_metrics

    path = write_metrics(
        {"a": 1.0, "b": math.inf, "c": math.nan, "d": np.float64(-np.inf), "e": "x"}, tmp_path / "m.json"
    )
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text
    back = json.loads(text)
    assert back == {
        "a": 1.0,
        "b": None,
        "c": None,
        "d": None,
        "e": "x",
        "non_finite": {"b": "inf", "c": "nan", "d": "-inf"},
    }
