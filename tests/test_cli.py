"""The command-line interface: listing scenarios, running one, and failing cleanly."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from adaptive_contact.cli import app
from adaptive_contact.result import read_csv
from adaptive_contact.scenarios import load_scenario
from adaptive_contact.scenarios.loader import scenario_text

CSV_COLUMNS = ["t", "f", "f_d", "e_tan", "nhat_1", "nhat_2", "theta0_hat", "theta1_hat", "u_1", "u_2", "V"]
METRICS = [
    "force_settling_time_s",
    "tangential_settling_time_s",
    "final_normal_angle_error_deg",
    "max_force_overshoot_N",
    "contact_lost",
    "V_non_increasing",
    "max_abs_torque_Nm",
]
FIGURES = [
    "fig4_errors.png",
    "fig5_force.png",
    "fig6_tangent_position.png",
    "fig7_normal_estimate.png",
    "fig8_parameters.png",
    "fig9_control_input.png",
    "lyapunov.png",
    "normal_angle_error.png",
]


@pytest.fixture(scope="module")
def runner():
    return CliRunner()


@pytest.fixture(scope="module")
def paper_run(runner, tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "paper"
    result = runner.invoke(app, ["run", "paper", "--mode", "sampled", "--duration", "1", "--out", str(out)])
    return result, out


def test_scenarios_lists_paper(runner):
    result = runner.invoke(app, ["scenarios"])
    assert result.exit_code == 0, result.output
    assert "paper" in result.output
    assert "cartesian3d" in result.output


def test_run_succeeds(paper_run):
    result, out = paper_run
    assert result.exit_code == 0, result.output
    assert "running paper (analytic plant, sampled at 1000 Hz, 1 s)" in result.output
    assert f"wrote {out}" in result.output.replace("\n", "")


def test_run_writes_the_timeseries(paper_run):
    _, out = paper_run
    with (out / "timeseries.csv").open() as fh:
        header = next(csv.reader(fh))
    assert set(CSV_COLUMNS) <= set(header)
    cols = read_csv(out / "timeseries.csv")
    assert cols["t"].size == 1001
    assert cols["t"][0] == 0.0 and cols["t"][-1] == pytest.approx(1.0)
    assert cols["f"][0] == pytest.approx(4.0, abs=1e-6)
    assert cols["f_d"][0] == pytest.approx(12.0)
    assert abs(cols["e_tan"][0]) == pytest.approx(0.0212, abs=1e-4)
    np.testing.assert_allclose([cols["nhat_1"][0], cols["nhat_2"][0]], [1.0, 0.0], atol=1e-9)
    assert cols["V"][0] == pytest.approx(0.47, abs=5e-3)
    assert np.all(np.diff(cols["V"]) <= 1e-9)
    assert np.all(np.isfinite(np.column_stack([cols[c] for c in CSV_COLUMNS])))


def test_run_writes_the_metrics(paper_run):
    _, out = paper_run
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(METRICS) <= set(metrics)
    assert metrics["contact_lost"] is False
    assert metrics["V_non_increasing"] is True
    assert metrics["force_settling_time_s"] <= 0.5
    assert 0 < metrics["max_abs_torque_Nm"] < 15.0
    assert metrics["mode"] == "sampled"


def test_run_writes_the_figures(paper_run):
    _, out = paper_run
    for name in FIGURES:
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n", name
        assert len(data) > 5000, name


def test_run_saves_the_scenario_it_ran(paper_run):
    """scenario.toml is the resolved scenario, the command line's --mode and --duration applied."""
    _, out = paper_run
    text = (out / "scenario.toml").read_text()
    assert "extends" not in text and 'mode = "sampled"' in text
    want = load_scenario("paper", {"simulation.mode": "sampled", "simulation.duration": 1.0})
    assert load_scenario(out / "scenario.toml") == want
    assert want != load_scenario("paper")


def test_rerunning_the_written_scenario_reproduces_the_run_bit_for_bit(runner, tmp_path):
    scen = tmp_path / "mine.toml"
    scen.write_text('extends = "noisy-sensor"\n[simulation]\njitter = 0.1\n')
    first = tmp_path / "first"
    args = ["run", str(scen), "--rate", "500", "--duration", "0.4", "--no-figures", "--out", str(first)]
    assert runner.invoke(app, args).exit_code == 0
    again = tmp_path / "again"
    res = runner.invoke(app, ["run", str(first / "scenario.toml"), "--no-figures", "--out", str(again)])
    assert res.exit_code == 0, res.output
    assert (again / "timeseries.csv").read_bytes() == (first / "timeseries.csv").read_bytes()
    kept = load_scenario(first / "scenario.toml").simulation
    assert (kept.rate_hz, kept.duration, kept.jitter) == (500.0, 0.4, 0.1)  # options and file, both kept
    assert (again / "scenario.toml").read_text() == (first / "scenario.toml").read_text()


def test_run_json_records_the_provenance(paper_run):
    _, out = paper_run
    prov = json.loads((out / "run.json").read_text())["provenance"]
    assert prov["adaptive_contact"] == __import__("adaptive_contact").__version__
    assert prov["numpy"] == np.__version__ and prov["numba"] and prov["python"]
    assert prov["command"] == __import__("shlex").join(__import__("sys").argv)  # this process's command line
    assert prov["seeds"] == {"sensors.seed": None, "simulation.seed": 0}  # paper has no sensor model
    commit = prov["git_commit"]
    assert commit is None or len(commit.split("+")[0]) == 40


def test_show_prints_the_resolved_scenario(runner):
    res = runner.invoke(app, ["show", "noisy-sensor", "--rate", "250"])
    assert res.exit_code == 0, res.output
    import tomllib

    from adaptive_contact.scenarios import validate

    shown = validate(tomllib.loads(res.output), "shown")
    assert shown == load_scenario("noisy-sensor", {"simulation.mode": "sampled", "simulation.rate_hz": 250.0})
    assert shown.sensors.force.noise_std > 0  # the parent's sensor model came along
    bad = runner.invoke(app, ["show", "nosuch"])
    assert bad.exit_code == 2 and "no shipped scenario named 'nosuch'" in bad.output


def _assert_clean_failure(result, *fragments):
    assert result.exit_code != 0
    assert isinstance(result.exception, SystemExit)  # a handled exit, not a crash
    text = result.output
    assert "Traceback" not in text
    assert "error:" in text
    flat = " ".join(text.split())
    for fragment in fragments:
        assert fragment in flat, text


def test_malformed_scenario_file_fails_cleanly(runner, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[robot\ntype = 'planar_2link'\n")
    result = runner.invoke(app, ["run", str(bad), "--out", str(tmp_path / "out")])
    _assert_clean_failure(result, "scenario bad.toml is not valid TOML")
    assert "not valid TOML" in result.stderr
    assert not (tmp_path / "out").exists()


def test_invalid_value_in_scenario_file_fails_cleanly(runner, tmp_path):
    bad = tmp_path / "typo.toml"
    bad.write_text(scenario_text("paper").replace("alpha = 12.0", "alpah = 12.0"))
    result = runner.invoke(app, ["run", str(bad), "--out", str(tmp_path / "out")])
    _assert_clean_failure(result, "unknown key 'alpah' in", "(did you mean 'alpha'?)", "(scenario typo.toml)")


def test_unknown_scenario_name_fails_cleanly(runner, tmp_path):
    result = runner.invoke(app, ["run", "papr", "--out", str(tmp_path / "out")])
    _assert_clean_failure(result, "no shipped scenario named 'papr' (did you mean 'paper'?)")


def test_bad_override_fails_cleanly(runner, tmp_path):
    result = runner.invoke(app, ["run", "paper", "--duration", "-1", "--out", str(tmp_path / "out")])
    _assert_clean_failure(result, "duration must be >= 1e-06, got -1.0")


@pytest.mark.parametrize(
    ("args", "section"),
    [
        (["run", "paper", "--duration", "-1"], "[simulation] duration must be >= 1e-06"),
        (["run", "paper", "--rate", "-5"], "[simulation] rate_hz must be >= 1"),
    ],
)
def test_error_messages_keep_their_section_names(runner, tmp_path, args, section):
    result = runner.invoke(app, [*args, "--out", str(tmp_path / "out")])
    _assert_clean_failure(result, section)


def test_the_time_series_as_pandas_and_parquet(runner, tmp_path, paper_sampled):
    import pandas as pd

    df = paper_sampled.to_pandas()
    assert len(df) == paper_sampled.t.size and list(df.columns) == list(paper_sampled.columns())
    assert df["status"].dtype == np.int8 and df["f"].dtype == np.float64
    np.testing.assert_array_equal(df["f"].to_numpy(), paper_sampled.f)
    out = tmp_path / "pq"
    args = ["run", "paper", "--mode", "sampled", "--duration", "0.5", "--no-figures", "--format", "parquet"]
    res = runner.invoke(app, [*args, "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert not (out / "timeseries.csv").exists()
    back = pd.read_parquet(out / "timeseries.parquet")
    assert back["status"].dtype == np.int8 and back["t"].iloc[-1] == pytest.approx(0.5)
    # Parquet keeps every bit: the first 501 samples of the 10 s run are the same run's.
    np.testing.assert_array_equal(back["f"].to_numpy(), paper_sampled.f[:501])
    bad = runner.invoke(app, [*args[:-1], "xlsx", "--out", str(tmp_path / "x")])
    assert bad.exit_code == 2 and "xlsx" in bad.output


def test_animate_a_run_folder_as_it_ran(runner, tmp_path):
    run_dir = tmp_path / "run"
    args = ["run", "paper", "--rate", "250", "--duration", "0.3", "--no-figures", "--format", "parquet"]
    assert runner.invoke(app, [*args, "--out", str(run_dir)]).exit_code == 0
    from adaptive_contact.result import read_run

    back = read_run(run_dir)
    assert back.rate_hz == 250.0 and back.t.size == 76 and back.meta["scenario"] == "paper"
    gif = tmp_path / "a.gif"
    res = runner.invoke(app, ["animate", str(run_dir), "--out", str(gif), "--renderer", "matplotlib"])
    assert res.exit_code == 0, res.output
    assert "reading the run in" in res.output and gif.read_bytes()[:3] == b"GIF"
    res = runner.invoke(app, ["animate", str(run_dir), "--rate", "500", "--out", str(gif)])
    assert res.exit_code == 2 and "animated as it ran" in res.output
    (run_dir / "timeseries.parquet").unlink()  # a folder that lost its time series
    res = runner.invoke(app, ["animate", str(run_dir), "--out", str(gif)])
    assert res.exit_code == 1 and "holds no timeseries.csv or timeseries.parquet" in res.output
    assert "Traceback" not in res.output
    fresh = ["animate", "paper", "--rate", "250", "--duration", "0.2", "--renderer", "matplotlib"]
    res = runner.invoke(app, [*fresh, "--out", str(gif)])
    assert res.exit_code == 0, res.output


def test_an_out_that_cannot_be_used_fails_before_any_work(runner, tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    res = runner.invoke(app, ["run", "paper", "--out", str(afile)])
    assert res.exit_code == 2 and "is a file, not a folder; give a folder" in res.output
    assert "running" not in res.output and "Traceback" not in res.output
    res = runner.invoke(app, ["run", "paper", "--out", str(afile / "sub")])
    assert res.exit_code == 2 and "cannot be made" in res.output and "Traceback" not in res.output


def test_two_runs_never_write_one_folder_at_once(runner, tmp_path):
    from adaptive_contact.outdir import DirLock, OutputError

    out = tmp_path / "o"
    out.mkdir()
    args = ["run", "paper", "--mode", "sampled", "--duration", "0.1", "--out", str(out)]
    with DirLock(out, OutputError("held")):  # as another process writing it would hold it
        res = runner.invoke(app, args)
    assert res.exit_code == 1 and "another run is writing" in res.output
    assert not (out / "timeseries.csv").exists()
    res = runner.invoke(app, args)
    assert res.exit_code == 0 and (out / "timeseries.csv").exists()  # released: the next run goes ahead
