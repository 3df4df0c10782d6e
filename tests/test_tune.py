"""Gain tuning by CMA-ES over a distribution of scenario fields (adaptive_contact.tune)."""

import json

import pytest
from typer.testing import CliRunner

from adaptive_contact import load_scenario
from adaptive_contact import tune as tn
from adaptive_contact.cli import app
from adaptive_contact.errors import ScenarioError

# the compiled loops, loaded (or compiled once, under the suite's lock) before this module's runs
pytestmark = pytest.mark.usefixtures("compiled_loop")


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("contact.stiffness", "write field=lo..hi"),
        ("contact.stiffness=3..1", "finite lo < hi"),
        ("contact.stiffness=0..1e4:log", "lo > 0"),
        ("contact.stifness=1..2", "did you mean"),
    ],
)
def test_a_bad_range_says_what_is_wrong(text, says):
    with pytest.raises(ScenarioError, match=says):
        tn.Tuning(load_scenario("paper"), [tn.parse_over(text)])


def test_tuning_lowers_the_worst_case_and_resumes(tmp_path):
    """One generation over two stiffness draws: the tuned gains score no worse than the
    scenario's (the start is a candidate too), the search is reproducible from its seed, and a
    second call with a larger budget goes on from the saved state."""
    sc = load_scenario("paper", {"simulation.mode": "sampled", "simulation.duration": 3.0})
    overs = [tn.parse_over("contact.stiffness=5e3..2e4:log")]
    tuning = tn.Tuning(sc, overs, 1000.0, draws=2, seed=3)
    first = tn.tune(tuning, tmp_path / "a", budget=10)
    assert first["evaluations"] == 10 and first["score_after"] <= first["score_before"]
    ks = [d["draw"]["contact.stiffness"] for d in first["before"]]
    assert 5e3 <= min(ks) < max(ks) <= 2e4
    assert len({d["cost"] for d in first["before"]}) == 2  # each draw ran at its own stiffness
    again = tn.tune(tn.Tuning(sc, overs, 1000.0, draws=2, seed=3), tmp_path / "b", budget=10)
    assert again["gains_after"] == first["gains_after"]
    more = tn.tune(tuning, tmp_path / "a", budget=20)
    assert more["evaluations"] == 20
    assert (tmp_path / "a" / "history.csv").read_text().count("\n") == 21
    tuned = load_scenario(tmp_path / "a" / "tuned.toml")
    assert tuned.controller.alpha == pytest.approx(more["gains_after"]["alpha"])
    with pytest.raises(ScenarioError, match="holds a different tuning"):
        tn.tune(tn.Tuning(sc, overs, 1000.0, draws=2, seed=4), tmp_path / "a", budget=20)


def test_tune_cli_writes_its_files(tmp_path):
    out = tmp_path / "t"
    args = ["tune", "paper", "--over", "contact.stiffness=5e3..2e4:log", "--budget", "10", "--draws", "2"]
    result = CliRunner().invoke(app, [*args, "--out", str(out)])
    assert result.exit_code == 0, result.output
    for name in ("tuned.toml", "history.csv", "summary.json", "before_after.png", "margins.png"):
        assert (out / name).stat().st_size > 0, name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["score_after"] <= summary["score_before"]
    bad = CliRunner().invoke(app, ["tune", "paper", "--over", "contact.stiffness=2..1", "--out", str(out)])
    assert bad.exit_code == 2 and "lo < hi" in bad.output


def test_a_baseline_is_tuned_by_the_same_procedure(tmp_path):
    """The hybrid controller's own gains (k_p, k_d, k_dn, k_fp, k_fi, D) are the search vector,
    and its tuned scenario sets them."""
    sc = load_scenario(
        "paper",
        {"simulation.mode": "sampled", "simulation.duration": 1.0, "controller.type": "hybrid"},
    )
    tuning = tn.Tuning(sc, [tn.parse_over("contact.stiffness=5e3..2e4:log")], 1000.0, draws=1, seed=1)
    assert tuning.names == tn.GAINS["hybrid"] and tuning.x0.size == 7
    summary = tn.tune(tuning, tmp_path / "h", budget=9)
    assert set(summary["gains_after"]) == set(tn.GAINS["hybrid"])
    assert summary["score_after"] <= summary["score_before"]
    tuned = load_scenario(tmp_path / "h" / "tuned.toml")
    assert tuned.controller.type == "hybrid" and tuned.controller.k_p == pytest.approx(
        summary["gains_after"]["k_p"]
    )


def test_each_joint_is_held_to_its_own_torque_limit():
    """With [actuators] tau_max = [12, 3] N m the paper's run (peaks about 11.2 and 2.8 N m)
    stays within every joint's limit, and draws no torque penalty; with [10, 3] joint 1 is past
    its limit and does."""
    overs = [tn.parse_over("contact.stiffness=9.9e3..1e4")]
    for tau, penalised in (([12.0, 3.0], False), ([10.0, 3.0], True)):
        sc = load_scenario(
            "paper",
            {"simulation.mode": "sampled", "simulation.duration": 3.0, "actuators": {"tau_max": tau}},
        )
        tuning = tn.Tuning(sc, overs, 1000.0, draws=1)
        _, (detail,) = tuning.evaluate(tuning.x0)
        assert ("torque past the limit" in detail["why"]) == penalised, detail


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--rho-max", "nan"], "rho_max bounds |z| of the contact mode"),
        (["--budget", "-1"], "budget must be 1 to"),
        (["--draws", "100000000"], "draws must be 1 to"),
    ],
)
def test_a_bad_search_setting_is_one_line_and_writes_nothing(tmp_path, args, says):
    out = tmp_path / "t"
    result = CliRunner().invoke(
        app, ["tune", "paper", "--over", "contact.stiffness=1e4..2e4", *args, "--out", str(out)]
    )
    assert result.exit_code == 2 and says in result.output and not out.exists()
