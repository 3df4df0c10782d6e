"""No input crashes a run, hangs it or makes it lie: each fault the scenario fuzzer found, pinned."""

import dataclasses
import json
import resource
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from adaptive_contact import SampledData, cost, run, simulate
from adaptive_contact.cli import app
from adaptive_contact.errors import ScenarioError
from adaptive_contact.metrics import compute_metrics, json_safe
from adaptive_contact.outcome import Outcome
from adaptive_contact.outdir import replacing
from adaptive_contact.plots import save_figures
from adaptive_contact.scenarios import build, load_scenario


def one_line_error(name, overrides) -> str:
    with pytest.raises(ScenarioError) as exc:
        build(load_scenario(name, overrides))
    msg = str(exc.value)
    assert "\n" not in msg
    return msg


# --------------------------------------------------------------- item 2: values checked at build


@pytest.mark.parametrize(
    ("name", "overrides", "says"),
    [
        ("paper", {"robot.gravity": "nan"}, "[robot] gravity"),
        ("paper", {"robot.gravity": float("nan")}, "[robot] gravity must be a finite number"),
        ("paper", {"estimates.delta_F": float("nan")}, "[estimates] delta_F must be a finite number"),
        ("paper", {"contact.stiffness": float("inf")}, "[contact] stiffness must be a finite number"),
        ("paper", {"reference.position.omega": 1e300}, "[reference.position] omega must be <= 100000"),
        ("paper", {"reference.force.offset": 1e308}, "[reference.force] offset must be <= 1000000"),
        ("paper", {"reference.position.offset": [0.3, "x"]}, "[reference.position] offset[1]"),
        ("paper", {"controller.alpha": True}, "[controller] alpha"),
        ("paper", {"simulation.plant_substeps": 2.0}, "[simulation] plant_substeps"),
        (
            "cartesian3d",
            {
                "surface.events": [
                    {"type": "rotation", "start": 0.1, "duration": 0.1, "rate_deg_s": 5.0, "axis": [1.0, 0.0]}
                ]
            },
            "[surface.events] a rotation's axis needs 3 components",
        ),
        (
            "cartesian3d",
            {
                "surface.events": [
                    {"type": "rotation", "start": 0.1, "duration": 0.1, "rate_deg_s": 5.0, "axis": [0.0] * 3}
                ]
            },
            "[surface.events] a rotation's axis must be a non-zero vector",
        ),
        ("cartesian3d", {"surface.normal": [0.0, 0.0, 0.0]}, "[surface] normal must be a non-zero vector"),
        ("cartesian3d", {"surface.normal": [0.0, 1.0]}, "[surface] normal needs 3 components"),
    ],
)
def test_a_bad_value_is_one_line_naming_its_key(name, overrides, says):
    assert says in one_line_error(name, overrides)


def test_a_reference_nested_too_deeply_is_one_line(tmp_path):
    """A sum of sums 200 levels deep used to overflow the stack in the TOML parser."""
    term = '{ type = "constant", value = 9.0 }'
    for _ in range(200):
        term = f'{{ type = "sum", terms = [{term}] }}'
    f = tmp_path / "deep.toml"
    f.write_text(f'extends = "paper"\n[reference]\nforce = {term}\n')
    with pytest.raises(ScenarioError, match="nests tables or arrays too deeply") as exc:
        load_scenario(f)
    assert "\n" not in str(exc.value)


def test_a_number_for_a_position_stands_for_every_axis():
    """``[reference.position] offset = 0.3`` used to build and then fail with an IndexError in
    the law: it is the position [0.3, 0.3], and the run has finite torques."""
    setup = build(load_scenario("paper", {"reference.position.offset": 0.3, "simulation.duration": 0.05}))
    np.testing.assert_array_equal(setup.references.position.at(0.0)[0], [0.3, 0.3])
    result = setup.simulate(SampledData(1000.0))
    assert np.all(np.isfinite(result.u))


# ------------------------------------------------------------- item 4: bounded work, stated cost


@pytest.mark.parametrize(
    ("overrides", "says"),
    [
        ({"simulation.rate_hz": float("inf")}, "[simulation] rate_hz must be a finite number"),
        ({"simulation.rate_hz": 1e300}, "[simulation] rate_hz must be <= 1000000"),
        ({"simulation.duration": 1e6}, "[simulation] duration must be <= 100000"),
        ({"simulation.output_dt": float("inf")}, "[simulation] output_dt must be a finite number"),
        ({"simulation.output_dt": 1e-9}, "[simulation] output_dt must be >= 1e-06"),
        ({"simulation.plant_substeps": 10**9}, "[simulation] plant_substeps must be <= 10000"),
        ({"simulation.rate_hz": 5e-324}, "[simulation] rate_hz must be >= 1"),
        (
            {"reference.force": {"type": "step", "start": 1.0, "end": 6.0, "time": 0.1, "rise_time": 1e-300}},
            "[reference.force] rise_time must be >= 1e-06",
        ),
        ({"sensors.force.delay_samples": 10**12}, "[sensors.force] delay_samples must be <= 100000"),
        (
            {"simulation.mode": "sampled", "simulation.rate_hz": 1e6, "simulation.duration": 1e5},
            "over the bound of 1e+09",
        ),
    ],
)
def test_work_past_the_bounds_is_refused_before_it_starts(overrides, says):
    assert says in one_line_error("noisy-sensor" if "sensors" in str(overrides) else "paper", overrides)


@pytest.mark.parametrize("rate", [float("inf"), float("nan"), 5e-324, 0.0, -1.0])
def test_a_sampled_mode_needs_a_finite_rate_with_a_finite_period(rate):
    """From Python as from a scenario file: an infinite rate (dt = 0, a loop that never
    advances) or one whose period overflows (dt = inf) is refused, saying what to give."""
    with pytest.raises(ValueError, match="rate_hz must be a finite number > 0 whose period"):
        SampledData(rate)
    assert SampledData(1e6).dt == 1e-6


def test_a_run_states_its_cost_and_refuses_past_the_memory_bound():
    setup = build(load_scenario("paper", {"simulation.mode": "sampled", "simulation.duration": 10.0}))
    c = cost.estimate(setup)
    assert (c.periods, c.samples) == (10_001, 10_001)
    assert "10,001 control periods, 10,001 samples kept" in c.describe()
    long = build(load_scenario("paper", {"simulation.mode": "sampled", "simulation.duration": 5e4}))
    assert cost.estimate(long, record=False).memory_bytes == 0
    with pytest.raises(ScenarioError, match=r"samples kept, ~\d+ GiB, over the bound of 4 GiB"):
        cost.check(cost.estimate(long))
    record = run(long)  # refused as a record, nothing simulated
    assert record.outcome is Outcome.INVALID and "over the bound" in record.reason
    with pytest.raises(ScenarioError, match="over the bound"):  # the plain simulator too
        simulate(setup.plant, setup.controller, setup.references, setup.initial, 5e4, SampledData(1000.0))


def test_the_continuous_solver_has_a_budget_and_keeps_what_it_computed(monkeypatch):
    """A stiff ODE makes solve_ivp take ever smaller steps: past its evaluation budget the run
    stops as diverged with a reason, keeping the samples computed (here the budget is lowered
    so that the paper's own run meets it)."""
    monkeypatch.setattr(cost, "MAX_SOLVER_EVALS_PER_S", 1000)
    monkeypatch.setattr(cost, "SOLVER_EVALS_START", 1000)
    record = run(build(load_scenario("paper", {"simulation.duration": 2.0})))
    assert record.outcome is Outcome.DIVERGED and "evaluations per simulated second" in record.reason
    assert 1 <= record.result.t.size < 2001 and record.result.t[0] == 0.0


def test_the_progress_callback_sees_the_run_advance():
    setup = build(load_scenario("paper", {"simulation.duration": 0.4}))
    seen = []
    setup.simulate(SampledData(1000.0), progress=seen.append)
    assert len(seen) >= 100 and seen == sorted(seen) and seen[0] == 0.0 and seen[-1] > 0.39


# ----------------------------------------------------------------- item 5: no lies after a failure


def poisoned(result, value, start):
    """``result`` with every float series from sample ``start`` on set to ``value`` (what a run
    whose state went non-finite looks like), as if it had completed."""
    changes = {}
    for f in dataclasses.fields(result):
        a = getattr(result, f.name)
        if isinstance(a, np.ndarray) and a.dtype.kind == "f" and f.name != "t":
            b = a.copy()
            b[start:] = value
            changes[f.name] = b
    return dataclasses.replace(result, stop_reason="", **changes)


@pytest.fixture(scope="module")
def sensed_run():
    return build(load_scenario("noisy-sensor", {"simulation.duration": 0.3})).simulate()


@pytest.mark.parametrize("value", [np.nan, np.inf, 1e300])
def test_a_non_finite_run_is_diverged_and_still_writes_its_figures(sensed_run, value, tmp_path):
    bad = poisoned(sensed_run, value, 100)
    m = compute_metrics(bad)
    assert m["outcome"] == "diverged"
    json.dumps(json_safe(m), allow_nan=False)
    assert len(save_figures(bad, tmp_path)) >= 8


def test_nan_estimates_alone_are_not_a_converged_run(sensed_run):
    only_theta = dataclasses.replace(sensed_run, theta_hat=np.full_like(sensed_run.theta_hat, np.nan))
    assert compute_metrics(only_theta)["outcome"] == "diverged"


def test_a_nan_force_is_no_evidence_of_contact(sensed_run):
    f = sensed_run.f.copy()
    f[50:] = np.nan
    m = compute_metrics(dataclasses.replace(sensed_run, f=f))
    assert m["contact_lost"] is True and m["outcome"] == "diverged"


def test_an_unbounded_stiffness_estimate_is_null_with_its_reason(sensed_run):
    th = sensed_run.theta_hat.copy()
    th[10:, 0] = -1e-3
    safe = json_safe(compute_metrics(dataclasses.replace(sensed_run, theta_hat=th)))
    assert safe["max_estimated_stiffness"] is None
    assert safe["non_finite"]["max_estimated_stiffness"].startswith("inf: theta0_hat reached 0")


# --------------------------------------------------------- item 6: writes that fail leave no trace


def test_a_failed_write_leaves_no_file_under_the_final_name(tmp_path):
    target = tmp_path / "metrics.json"
    target.write_text("old")
    with pytest.raises(RuntimeError), replacing(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("disk full")
    assert target.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json"]


def _limit_file_size(nbytes):
    def apply():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, nbytes))

    return apply


def test_a_full_disk_is_one_line_and_keeps_what_was_written(tmp_path):
    """A real write failure (the OS refuses writes past a file-size limit, as a full disk does):
    one line, exit 1, the small files complete, no half-written time series."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "adaptive_contact.cli", "run", "paper", "--mode", "sampled"]
    proc = subprocess.run(
        [*cmd, "--duration", "1", "--out", str(out), "--no-figures"],
        preexec_fn=_limit_file_size(100_000),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout
    err = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(err) == 1 and "cannot write" in err[0] and "timeseries.csv" in err[0], err
    names = sorted(p.name for p in out.iterdir())
    assert names == [".lock", "metrics.json", "run.json", "scenario.toml"], names
    json.loads((out / "metrics.json").read_text())


# -------------------------------------------------------------------- the CLI never prints a trace


@pytest.fixture
def files(tmp_path):
    cycle = tmp_path / "a.toml"
    cycle.write_text('extends = "b.toml"\n')
    (tmp_path / "b.toml").write_text('extends = "a.toml"\n')
    latin = tmp_path / "latin1.toml"
    latin.write_bytes('name = "caf\xe9"\n'.encode("latin-1"))
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    return {"cycle": cycle, "latin": latin, "file": a_file, "tmp": tmp_path}


@pytest.mark.parametrize(
    ("args", "code"),
    [
        (["run", "{cycle}"], 2),
        (["run", "{latin}"], 2),
        (["run", "paper", "--rate", "1e9"], 2),
        (["run", "paper", "--rate", "inf"], 2),
        (["run", "paper", "--duration", "1e6"], 2),
        (["run", "paper", "--duration", "-1"], 2),
        (["run", "paper", "--mode", "sampled", "--duration", "5e4"], 2),
        (["run", "paper", "--out", "{file}"], 2),
        (["show", "{cycle}"], 2),
        (["animate", "paper", "--rate", "1e300", "--out", "{tmp}/a.gif"], 2),
        (["sweep", "paper_angles", "--out", "{tmp}/sw", "--scheduler", "nonsense"], 1),
        (["sweep", "paper_angles", "--out", "{tmp}/sw", "--scheduler", "tcp://:8786"], 1),
    ],
)
def test_no_listed_fault_prints_a_traceback(files, args, code):
    argv = [a.format(**files) for a in args]
    if argv[0] == "run" and "--out" not in argv:
        argv += ["--out", str(files["tmp"] / "out")]
    res = CliRunner().invoke(app, argv)
    assert res.exit_code == code, res.output
    assert isinstance(res.exception, SystemExit) and "Traceback" not in res.output, res.output
    lines = [line for line in res.output.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, res.output
    if "sw" in " ".join(argv):
        assert not Path(files["tmp"] / "sw").exists()
