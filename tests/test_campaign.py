"""Campaigns and the batch API: file format and its errors, expansion, statuses, resume after
kill -9, determinism, the shipped campaigns."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyarrow")

from typer.testing import CliRunner  # noqa: E402

import adaptive_contact as ac  # noqa: E402
from adaptive_contact import batch, campaign  # noqa: E402
from adaptive_contact.cli import app  # noqa: E402
from adaptive_contact.errors import ScenarioError  # noqa: E402
from adaptive_contact.metrics import compute_metrics  # noqa: E402
from adaptive_contact.result import SimulationResult  # noqa: E402

SHORT = {"simulation.duration": 0.3}


def write(tmp_path: Path, text: str, name: str = "c.toml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def load_text(tmp_path: Path, text: str, **kw) -> campaign.Campaign:
    return campaign.load_campaign(write(tmp_path, text), **kw)


def assert_tables_equal(a, b):
    """Same columns in the same order, and every cell equal (NaN equals NaN)."""
    assert a.column_names == b.column_names
    assert a.num_rows == b.num_rows
    for name in a.column_names:
        for x, y in zip(a.column(name).to_pylist(), b.column(name).to_pylist(), strict=True):
            nan = isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y)
            assert x == y or nan, f"column {name}: {x!r} != {y!r}"


# -- file format and its errors --------------------------------------------------------------

GRID2 = """
    base = "paper"
    seed = 1
    [overrides]
    "simulation.duration" = 0.3
    [[grid]]
    field = "surface.angle_deg"
    values = [95.0, 105.0]
    [[grid]]
    field = "estimates.normal_angle_deg"
    relative_to = "surface.angle_deg"
    name = "normal_error_deg"
    values = [-10.0, 70.0]
"""


def test_grid_product_with_relative_field(tmp_path):
    camp = load_text(tmp_path, GRID2)
    vs = campaign.expand(camp)
    assert [v.params for v in vs] == [
        {"surface.angle_deg": a, "normal_error_deg": e} for a in (95.0, 105.0) for e in (-10.0, 70.0)
    ]
    for v in vs:  # the derived field is the surface angle plus the error
        p = v.params
        assert v.overrides["estimates.normal_angle_deg"] == p["surface.angle_deg"] + p["normal_error_deg"]
        assert v.overrides["simulation.mode"] == "sampled"  # the campaign default
        assert v.overrides["simulation.duration"] == 0.3
    assert len({v.run_id for v in vs}) == 4
    assert [v.index for v in vs] == [0, 1, 2, 3]


def test_ranges_linear_log_and_multiply(tmp_path):
    camp = load_text(
        tmp_path,
        """
        base = "paper"
        [[grid]]
        field = "contact.stiffness"
        start = 1e3
        stop = 1e5
        num = 3
        spacing = "log"
        [[grid]]
        field = "estimates.stiffness"
        relative_to = "contact.stiffness"
        op = "multiply"
        values = [0.5]
        [[grid]]
        field = "controller.alpha"
        start = 10
        stop = 12
        num = 3
    """,
    )
    vs = campaign.expand(camp)
    ks = sorted({v.params["contact.stiffness"] for v in vs})
    np.testing.assert_allclose(ks, [1e3, 1e4, 1e5], rtol=1e-12)
    assert sorted({v.params["controller.alpha"] for v in vs}) == [10.0, 11.0, 12.0]
    for v in vs:
        assert v.overrides["estimates.stiffness"] == 0.5 * v.overrides["contact.stiffness"]
    assert "estimates.stiffness/contact.stiffness" in camp.param_names  # the default column name


def test_random_draws_are_seeded_and_in_range(tmp_path):
    text = """
        base = "paper"
        seed = {seed}
        [[grid]]
        field = "surface.angle_deg"
        values = [100.0, 110.0]
        [[random]]
        field = "contact.stiffness"
        distribution = "loguniform"
        low = 5e3
        high = 2e4
        n = 4
        [[random]]
        field = "controller.alpha"
        distribution = "uniform"
        low = 10.0
        high = 14.0
        n = 4
        [[random]]
        field = "fingertip.radius"
        distribution = "normal"
        mean = 0.04
        std = 0.001
        n = 4
        [[random]]
        field = "elbow_choice"
        distribution = "choice"
        values = ["up", "down"]
        n = 4
    """
    with pytest.raises(ScenarioError, match="unknown field 'elbow_choice'"):
        load_text(tmp_path, text.format(seed=1))
    text = text.replace('"elbow_choice"', '"initial.elbow"')
    a = campaign.expand(load_text(tmp_path, text.format(seed=1)))
    b = campaign.expand(load_text(tmp_path, text.format(seed=1)))
    c = campaign.expand(load_text(tmp_path, text.format(seed=2)))
    assert [(v.run_id, v.params) for v in a] == [(v.run_id, v.params) for v in b]
    assert [v.params for v in a] != [v.params for v in c]
    assert len(a) == 8 and len({v.run_id for v in a}) == 8
    for v in a:
        assert 5e3 <= v.params["contact.stiffness"] <= 2e4
        assert 10.0 <= v.params["controller.alpha"] <= 14.0
        assert v.params["initial.elbow"] in ("up", "down")
    # the same n draws at every grid point
    first = [v.params["contact.stiffness"] for v in a[:4]]
    assert first == [v.params["contact.stiffness"] for v in a[4:]]


def test_unquoted_nested_overrides_are_fields(tmp_path):
    camp = load_text(
        tmp_path,
        """
        base = "paper"
        [overrides]
        simulation.duration = 2.0
        "reference.force" = {type = "constant", value = 5.0}
    """,
    )
    (v,) = campaign.expand(camp)
    assert v.overrides["simulation.duration"] == 2.0  # set, not the whole [simulation] replaced
    assert v.overrides["reference.force"] == {"type": "constant", "value": 5.0}
    setup = batch.build_variant(camp.base_raw, v.overrides)
    assert setup.scenario.simulation.rate_hz == 1000.0
    assert setup.scenario.reference.force.value == 5.0


@pytest.mark.parametrize(
    "text, message",
    [
        ('base = "paper"\nseeed = 1', r"unknown key 'seeed' in top level \(did you mean 'seed'\?\)"),
        (
            'base = "paper"\n[[grid]]\nfeild = "a"\nvalues = [1]',
            r"unknown key 'feild' in \[\[grid\]\] #1 \(did you mean 'field'\?\)",
        ),
        (
            'base = "paper"\n[[grid]]\nfield = "surface.angle_dg"\nvalues = [1.0]',
            r"unknown field 'surface.angle_dg' .*did you mean 'surface.angle_deg'",
        ),
        ('base = "paper"\n[overrides]\n"controler.alpha" = 1.0', r"did you mean 'controller'"),
        ('base = "paper"\n[[grid]]\nfield = "controller.alpha.x"\nvalues = [1.0]', r"has no sub-field 'x'"),
        (
            'base = "paper"\n[[grid]]\nfield = "controller.alpha"\nvalues = [1.0, 1.0]',
            r"duplicate values \[1.0",
        ),
        (
            'base = "paper"\n[[grid]]\nfield = "controller.alpha"\nvalues = [1.0]\nstart = 1.0',
            r"give either values = \[...\] or start, stop and num",
        ),
        (
            'base = "paper"\n[[grid]]\nfield = "controller.alpha"\nstart = 1.0\nnum = 3',
            r"a range needs all of start, stop and num",
        ),
        (
            'base = "paper"\n[[grid]]\nfield = "controller.alpha"\nstart = 0.0\nstop = 1.0\nnum = 3\n'
            'spacing = "log"',
            r"log spacing needs start and stop > 0",
        ),
        (
            'base = "paper"\n[[random]]\nfield = "controller.alpha"\ndistribution = "uniform"\nlow = 1.0\n'
            "mean = 2.0\nn = 3",
            r"\(uniform\) needs high and does not take mean; it takes low, high",
        ),
        (
            'base = "paper"\n[[random]]\nfield = "controller.alpha"\ndistribution = "gauss"\nn = 3',
            r"\[\[random\]\] #1 distribution: Input should be 'uniform', 'normal', 'loguniform' or 'choice'",
        ),
        (
            'base = "paper"\n[[random]]\nfield = "controller.alpha"\ndistribution = "loguniform"\nlow = 0.0\n'
            "high = 1.0\nn = 3",
            r"low must be > 0",
        ),
        (
            'base = "paper"\n[[random]]\nfield = "controller.alpha"\ndistribution = "uniform"\nlow = 1.0\n'
            'high = 2.0\nn = 3\n[[random]]\nfield = "controller.beta"\ndistribution = "uniform"\nlow = 0.1\n'
            "high = 0.2\nn = 4",
            r"need the same n, got \[3, 4\]",
        ),
        (
            'base = "paper"\n[overrides]\n"controller.alpha" = 1.0\n[[grid]]\nfield = "controller.alpha"\n'
            "values = [2.0]",
            r"'controller.alpha' is both fixed in \[overrides\] and swept by an axis",
        ),
        (
            'base = "paper"\n[[grid]]\nfield = "controller.alpha"\nname = "outcome"\nvalues = [2.0]',
            r"axis column name 'outcome' is reserved",
        ),
        ('base = "papr"', r"no shipped scenario named 'papr' \(did you mean 'paper'\?\).*base of campaign"),
        (
            'base = "cartesian3d"\n[[grid]]\nfield = "estimates.normal_angle_deg"\n'
            'relative_to = "surface.angle_deg"\nvalues = [1.0]',
            r"relative to 'surface.angle_deg', which has no value in the base scenario",
        ),
        (
            'base = "paper"\n[plots]\nheatmap = ["surface.angle", "x"]\n'
            '[[grid]]\nfield = "surface.angle_deg"\nvalues = [1.0]',
            r"heatmap column 'surface.angle' is not a \[\[grid\]\] axis \(did you mean "
            r"'surface.angle_deg'\?\)",
        ),
        ('base = "paper"\nseed = ', r"is not valid TOML"),
        (
            'base = "paper"\n[[grid]]\nfield = "initial.elbow"\nvalues = ["up", 1.0]',
            r"grid 'initial.elbow': values mix number and string; give one kind per axis",
        ),
    ],
)
def test_campaign_errors_say_what_to_change(tmp_path, text, message):
    with pytest.raises(ScenarioError, match=message):
        campaign.expand(load_text(tmp_path, text))


def test_unknown_shipped_campaign_suggests_a_name():
    with pytest.raises(
        ScenarioError,
        match=r"no shipped campaign named 'paper_angle' \(did you mean "
        r"'paper_angles'",
    ):
        campaign.load_campaign("paper_angle")


def test_base_path_is_relative_to_the_campaign_file(tmp_path):
    from adaptive_contact.scenarios.loader import scenario_text

    sub = tmp_path / "sub"
    sub.mkdir()
    (tmp_path / "mine.toml").write_text(scenario_text("paper").replace("alpha = 12.0", "alpha = 11.0"))
    camp = campaign.load_campaign(write(sub, 'base = "../mine.toml"'))
    assert camp.base_raw["controller"]["alpha"] == 11.0


# -- outcomes --------------------------------------------------------------------------------


def synthetic(t_end=3.0, f_scale=1.001, n_err_deg=0.1, e_tan=1e-4, stop="", f_floor=None):
    """A result whose force, normal estimate and tangential error are set by hand."""
    t = np.linspace(0.0, t_end, 301)
    T = t.size
    f_d = 9.0 + 3.0 * np.cos(t)
    f = f_d * f_scale
    if f_floor is not None:
        f[100] = f_floor
    phi = np.radians(105.0)
    n_s = np.tile([np.sin(phi), -np.cos(phi)], (T, 1))
    psi = phi + np.radians(n_err_deg)
    n_hat = np.tile([np.sin(psi), -np.cos(psi)], (T, 1))
    z2 = np.zeros((T, 2))
    return SimulationResult(
        t=t,
        q=z2,
        qd=z2,
        p=z2,
        f=f,
        f_d=f_d,
        p_d=z2,
        e_tan=np.full(T, e_tan),
        theta_hat=np.ones((T, 2)),
        n_hat=n_hat,
        delta_F=np.zeros(T),
        u=z2,
        V=np.zeros(T),
        W=np.zeros(T),
        n_s=n_s,
        theta=np.ones((T, 2)),
        status=np.zeros(T),
        mode="sampled",
        rate_hz=100.0,
        duration=t_end,
        stop_reason=stop,
    )


@pytest.mark.parametrize(
    "kw, status, reason",
    [
        ({}, "converged", ""),
        ({"f_scale": 1.03}, "not_converged", r"^force error 3 % >= 2 % over the last 1 s$"),
        ({"n_err_deg": 2.5}, "not_converged", r"^normal-angle error 2.5 deg >= 1 deg at the end$"),
        ({"e_tan": 2e-3}, "not_converged", r"^tangential error 2 mm >= 1 mm at the end$"),
        ({"f_scale": 0.9, "e_tan": -5e-3}, "not_converged", r"force error 10 % .*; tangential error 5 mm"),
        ({"f_floor": -0.5}, "contact_lost", r"force reached -0.5 N at t = 1.0000 s"),
        ({"stop": "diverged: went away"}, "diverged", r"^diverged: went away$"),
    ],
)
def test_outcome_criteria(kw, status, reason):
    res = synthetic(**kw)
    m = compute_metrics(res)
    assert (m["outcome"], m["reason"]) == (res.outcome, res.reason)
    assert m["outcome"] == status
    assert __import__("re").search(reason, m["reason"]), m["reason"]
    if status in ("converged", "not_converged"):
        assert m["ok_force"] == ("f_scale" not in kw)
    else:
        assert m["ok_force"] is None


def test_a_quantity_that_keeps_moving_is_reported_with_its_spread_over_the_window():
    """An estimate swinging through zero error at the last sample: the final value says 0 deg,
    the window's max and RMS say how far it swings."""
    res = synthetic(t_end=3.0)
    swing = np.radians(5.0 * np.sin(2 * np.pi * res.t / 0.5))  # zero at t = 3 s
    phi = np.radians(105.0) + swing
    res.n_hat[:] = np.column_stack([np.sin(phi), -np.cos(phi)])
    m = compute_metrics(res)
    assert m["final_normal_angle_error_deg"] == pytest.approx(0.0, abs=1e-6)
    assert m["normal_angle_error_window_max_deg"] == pytest.approx(5.0, rel=3e-3)  # samples miss the peak
    assert m["normal_angle_error_window_rms_deg"] == pytest.approx(5.0 / np.sqrt(2), rel=1e-2)
    assert m["tangential_error_window_max_m"] == pytest.approx(1e-4, rel=1e-12)
    assert m["tangential_error_window_rms_m"] == pytest.approx(1e-4, rel=1e-12)


def test_force_window_is_the_last_second_only():
    res = synthetic(t_end=3.0)
    res.f[: np.searchsorted(res.t, 1.9)] *= 1.5  # a large error before the last second
    assert compute_metrics(res)["outcome"] == "converged"
    res.f[np.searchsorted(res.t, 2.05)] *= 1.05  # inside it
    m = compute_metrics(res)
    assert m["outcome"] == "not_converged" and m["reason"].startswith("force error 5.1")
    assert m["max_rel_force_error_window"] == pytest.approx(0.05 * 1.001 + 0.001, rel=1e-9)
    # A longer window sees the earlier error.
    assert compute_metrics(res, ac.Criteria(force_window_s=2.0))["reason"].startswith("force error 50")


def test_the_paper_run_converges(paper_sampled):
    """The paper's claim (Section IV) as an outcome: the 10 s sampled run converges."""
    m = compute_metrics(paper_sampled)
    assert (m["outcome"], m["reason"]) == ("converged", "")


def test_a_bad_run_is_a_row_not_a_crash():
    def engine(setups):
        out = []
        for s in setups:
            if s.scenario.controller.alpha == 13.0:
                raise ValueError("this engine cannot do alpha = 13")  # breaks the whole batch
            out.append(s.simulate())
        return out

    fixed = {"simulation.mode": "sampled", "simulation.duration": 0.05}
    overrides = [{**fixed, "controller.alpha": a} for a in (12.0, 13.0)]
    overrides.append({**fixed, "contact.stiffness": -1.0})
    out = batch.run_batch("paper", overrides, engine=engine, workers=1, chunk_size=3)
    status = [(r["outcome"], r["reason"]) for r in out.rows]
    assert status[0][0] == "not_converged"  # retried alone after the batch failed
    assert status[1] == ("failed", "ValueError: this engine cannot do alpha = 13")
    assert status[2][0] == "invalid" and status[2][1].startswith("[contact] stiffness must be >= 1e-06")
    assert out.table().column_names[:5] == [
        "run_id",
        "index",
        "simulation.mode",
        "simulation.duration",
        "controller.alpha",
    ]


def test_a_metrics_only_engine_gives_the_same_rows():
    """An engine may return metrics dicts instead of results (a compiled engine that keeps no
    trajectories); given the criteria, its rows equal those classified from the results."""
    cases = [
        synthetic(),
        synthetic(f_scale=1.03),
        synthetic(n_err_deg=2.5),
        synthetic(f_floor=-0.5),
        synthetic(stop="diverged: went away"),
    ]

    def results_engine(setups):
        return cases[: len(setups)]

    def metrics_engine(setups, *, criteria):
        out = []
        judged = ("outcome", "reason", "ok_force", "ok_normal", "ok_tangential")
        for r in cases[: len(setups)]:
            # the metrics over the criteria's window, not judged: the batch layer judges them
            out.append({k: v for k, v in compute_metrics(r, criteria).items() if k not in judged})
        return out

    overrides = [{"controller.alpha": a} for a in (10.0, 11.0, 12.0, 13.0, 14.0)]
    criteria = ac.Criteria(force_window_s=0.5)
    a = batch.run_batch("paper", overrides, engine=results_engine, workers=1, chunk_size=5, criteria=criteria)
    b = batch.run_batch("paper", overrides, engine=metrics_engine, workers=1, chunk_size=5, criteria=criteria)
    assert [r["outcome"] for r in a.rows] == [
        "converged",
        "not_converged",
        "not_converged",
        "contact_lost",
        "diverged",
    ]
    for out, fn in ((a, results_engine), (b, metrics_engine)):
        assert {r["engine"] for r in out.rows} == {f"{fn.__module__}:{fn.__qualname__}"}

    def strip(rows):
        return [{k: v for k, v in r.items() if k != "engine"} for r in rows]

    assert strip(a.rows) == strip(b.rows)


@pytest.mark.usefixtures("compiled_loop")
def test_the_sweep_default_engine_is_auto_and_each_row_names_its_engine(tmp_path):
    path = write(
        tmp_path,
        """
        base = "paper"
        [overrides]
        "simulation.duration" = 0.05
        "sensors.force.noise_std" = 0.1
        [[grid]]
        field = "surface.events"
        values = [[], [
            {type = "rotation", start = 0.01, duration = 0.01, rate_deg_s = 1.0},
            {type = "rotation", start = 0.02, duration = 0.01, rate_deg_s = 1.0},
            {type = "rotation", start = 0.03, duration = 0.01, rate_deg_s = 1.0},
        ]]
        """,
    )
    res = CliRunner().invoke(app, ["sweep", str(path), "--out", str(tmp_path / "o"), "--workers", "1"])
    assert res.exit_code == 0, res.output
    assert json.loads((tmp_path / "o" / "manifest.json").read_text())["engine"] == "auto"
    cols = campaign.read_results(tmp_path / "o").to_pydict()
    # the vectorised loop takes two rotation events at most: the cell with three runs per run
    assert cols["engine"] == ["lanes", "compiled"]


def test_engine_names_and_import_paths():
    assert batch.get_engine("reference") is batch.reference_engine
    assert batch.get_engine("adaptive_contact.batch:reference_engine") is batch.reference_engine
    with pytest.raises(ScenarioError, match=r"unknown engine 'numbaa'; known: reference"):
        batch.get_engine("numbaa")
    with pytest.raises(ScenarioError, match=r"cannot be imported"):
        batch.get_engine("adaptive_contact.nothing:run")


def test_an_unknown_engine_leaves_no_output_folder(tmp_path):
    res = CliRunner().invoke(app, ["sweep", "paper_angles", "--engine", "nope", "--out", str(tmp_path / "o")])
    assert res.exit_code == 1
    assert "unknown engine 'nope'; known: reference, compiled, lanes, auto" in res.output
    assert "Traceback" not in res.output and not (tmp_path / "o").exists()


def test_trajectories_are_decimated(tmp_path):
    camp = load_text(
        tmp_path,
        """
        base = "paper"
        trajectory_stride = 100
        [overrides]
        "simulation.duration" = 0.3
        [[grid]]
        field = "surface.angle_deg"
        values = [100.0, 105.0]
    """,
    )
    campaign.run_campaign(camp, tmp_path / "out", workers=1)
    import pyarrow.parquet as pq

    tr = pq.read_table(tmp_path / "out" / "trajectories.parquet").to_pydict()
    ids = [v.run_id for v in campaign.expand(camp)]
    assert tr["run_id"] == [ids[0]] * 4 + [ids[1]] * 4  # samples 0, 100, 200, 300 of each
    np.testing.assert_allclose(tr["t"], [0.0, 0.1, 0.2, 0.3] * 2, atol=1e-12)
    assert {"f", "f_d", "e_tan", "nhat_1", "theta0_hat"} <= set(tr)


# -- running a campaign ----------------------------------------------------------------------


def test_run_campaign_writes_table_summary_and_plots(tmp_path):
    camp = load_text(tmp_path, GRID2)
    out = tmp_path / "out"
    summary = campaign.run_campaign(camp, out, workers=1)
    table = campaign.read_results(out)
    cols = table.to_pydict()
    assert cols["run_id"] == [v.run_id for v in campaign.expand(camp)]
    assert cols["outcome"] == ["not_converged", "invalid", "not_converged", "invalid"]  # 70 deg is outside S
    assert "does not contain the true normal" in cols["reason"][1]
    # The row's metrics are the run's own: the first variant built and run on its own.
    v0 = campaign.expand(camp)[0]
    alone = compute_metrics(batch.build_variant(camp.base_raw, v0.overrides).simulate())
    settle = cols["force_settling_time_s"]
    assert settle[1] is None and settle[0] == alone["force_settling_time_s"]
    assert cols["reason"][0] == alone["reason"] != ""
    assert table.column_names[:7] == [
        "run_id",
        "index",
        "surface.angle_deg",
        "normal_error_deg",
        "outcome",
        "reason",
        "engine",
    ]
    assert cols["engine"] == ["reference", "", "reference", ""]  # invalid runs never ran
    rest = table.column_names[7:]
    assert rest == sorted(rest)
    assert summary == json.loads((out / "summary.json").read_text())
    assert summary["counts"] == {
        "converged": 0,
        "not_converged": 2,
        "contact_lost": 0,
        "diverged": 0,
        "invalid": 2,
        "failed": 0,
    }
    assert summary["success_rate"] == 0.0
    p = summary["percentiles"]["force_settling_time_s"]
    done = [settle[0], settle[2]]
    assert p == {"n": 2, **{f"p{q}": pytest.approx(np.percentile(done, q), rel=1e-12) for q in (5, 50, 95)}}
    assert summary["by_parameter"]["normal_error_deg"][1] == {
        "value": 70.0,
        "runs": 2,
        "converged": 0,
        "success_rate": 0.0,
    }
    # The two invalid runs share one reason once its numbers are masked (#), and count together.
    ((invalid_reason, n_invalid),) = summary["reasons"]["invalid"].items()
    assert n_invalid == 2 and "does not contain the true normal" in invalid_reason and "#" in invalid_reason
    assert set(summary["plots"]) == {
        "histograms.png",
        "heatmap_success.png",
        "heatmap_final_normal_angle_error_deg.png",
    }
    for name in summary["plots"]:
        assert (out / name).read_bytes()[:4] == b"\x89PNG"


def test_rerun_of_a_finished_campaign_computes_nothing(tmp_path):
    camp = load_text(tmp_path, GRID2)
    out = tmp_path / "out"
    campaign.run_campaign(camp, out, workers=1)
    first = campaign.read_results(out)
    log = campaign.read_log(out)
    calls = []
    campaign.run_campaign(camp, out, workers=1, progress=lambda *a: calls.append(a))
    assert calls == [] and campaign.read_log(out) == log
    assert_tables_equal(campaign.read_results(out), first)


def test_same_seed_same_table(tmp_path):
    text = (
        GRID2.replace("values = [-10.0, 70.0]", "values = [5.0]")
        + """
    [[random]]
    field = "contact.stiffness"
    distribution = "loguniform"
    low = 5e3
    high = 2e4
    n = 2
    """
    )
    a = campaign.run_campaign(load_text(tmp_path, text), tmp_path / "a", workers=1)
    b = campaign.run_campaign(load_text(tmp_path, text), tmp_path / "b", workers=1, chunk_size=3)
    assert_tables_equal(campaign.read_results(tmp_path / "a"), campaign.read_results(tmp_path / "b"))
    assert a == b


def test_output_of_another_campaign_is_refused(tmp_path):
    invalid = 'base = "paper"\n[[grid]]\nfield = "contact.stiffness"\nvalues = [{}]'  # builds fail fast
    out = tmp_path / "out"
    campaign.run_campaign(load_text(tmp_path, invalid.format("-1.0, -2.0")), out, workers=1)
    with pytest.raises(campaign.CampaignError, match=r"holds 1 runs that are not in campaign c.toml"):
        campaign.run_campaign(load_text(tmp_path, invalid.format("-1.0, -3.0")), out, workers=1)
    match = r"computed with engine = 'reference', this sweep has 'adaptive_contact.batch:reference_engine'"
    with pytest.raises(campaign.CampaignError, match=match):
        campaign.run_campaign(
            load_text(tmp_path, invalid.format("-1.0, -2.0")),
            out,
            workers=1,
            engine="adaptive_contact.batch:reference_engine",
        )
    # a campaign grown by more values reuses what is done
    summary = campaign.run_campaign(load_text(tmp_path, invalid.format("-1.0, -2.0, -4.0")), out, workers=1)
    assert summary["counts"]["invalid"] == 3
    assert sum(len(e["run_ids"]) for e in campaign.read_log(out)) == 3


KILL_CAMPAIGN = """
    base = "paper"
    seed = 7
    [overrides]
    "simulation.duration" = 0.4
    [[grid]]
    field = "surface.angle_deg"
    start = 96.0
    stop = 114.0
    num = 10
    [[grid]]
    field = "estimates.normal_angle_deg"
    relative_to = "surface.angle_deg"
    values = [-12.0, 12.0]
"""


def _sweep(path: Path, out: Path):
    cmd = [
        sys.executable,
        "-m",
        "adaptive_contact.cli",
        "sweep",
        str(path),
        "--out",
        str(out),
        "--workers",
        "2",
        "--chunk-size",
        "1",
        "--engine",
        "reference",
        "--no-progress",
    ]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)


def _running_in_group(pgid: int) -> list[int]:
    """Processes of group ``pgid`` that are not zombies (Linux /proc; [] where there is none)."""
    alive = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            alive.append(int(stat.parent.name))
    return alive


def test_kill_9_then_resume(tmp_path):
    """kill -9 mid-campaign (its pool workers leave by themselves), run the same command again:
    every run once, nothing finished recomputed, no partial files, the uninterrupted table."""
    path = write(tmp_path, KILL_CAMPAIGN)
    out = tmp_path / "out"
    parts = out / "parts"
    proc = _sweep(path, out)
    try:
        deadline = time.monotonic() + 120
        while not list(parts.glob("part-*.parquet")):
            assert proc.poll() is None, proc.stdout.read().decode()
            assert time.monotonic() < deadline, "no part written in 120 s"
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        deadline = time.monotonic() + 20
        while _running_in_group(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _running_in_group(proc.pid), "pool workers outlived the killed sweep"
    finally:
        try:  # its worker processes too (they never write)
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    assert proc.returncode == -signal.SIGKILL
    before = {p.name: (p.stat().st_mtime_ns, p.stat().st_ino) for p in parts.glob("part-*.parquet")}
    n_total = 20
    done_before = campaign.done_run_ids(out)
    assert 0 < len(done_before) < n_total, "the kill came after the campaign had finished"
    assert not (out / "results.parquet").exists()
    (parts / ".part-000019-0123456789ab.parquet.99999.tmp").write_bytes(b"PAR1 cut short")

    proc = _sweep(path, out)
    log, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, log.decode()

    after = {p.name: (p.stat().st_mtime_ns, p.stat().st_ino) for p in parts.glob("part-*.parquet")}
    assert {k: after[k] for k in before} == before  # finished parts untouched
    assert not list(parts.glob(".*.tmp"))
    sessions: dict[str, list] = {}
    for entry in campaign.read_log(out):
        sessions.setdefault(entry["session"], []).extend(entry["run_ids"])
    second = sessions[campaign.read_log(out)[-1]["session"]]
    assert set(second).isdisjoint(done_before)  # nothing finished was recomputed
    assert len(second) == n_total - len(done_before)

    table = campaign.read_results(out)
    ids = table.column("run_id").to_pylist()
    camp = campaign.load_campaign(path)
    assert ids == [v.run_id for v in campaign.expand(camp)] and len(set(ids)) == n_total
    campaign.run_campaign(camp, tmp_path / "uninterrupted", workers=1)
    assert_tables_equal(table, campaign.read_results(tmp_path / "uninterrupted"))


def test_cli_sweep_dry_run_and_errors(tmp_path):
    runner = CliRunner()
    res = runner.invoke(app, ["sweep", "paper_angles", "--out", str(tmp_path), "--dry-run"])
    assert res.exit_code == 0
    assert "115 runs of paper.toml" in res.output
    bad = write(tmp_path, 'base = "paper"\n[[grid]]\nfield = "surface.angel_deg"\nvalues = [1.0]')
    res = runner.invoke(app, ["sweep", str(bad), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    assert "did you mean 'surface.angle_deg'" in res.output
    assert not (tmp_path / "o").exists()


# -- the shipped campaigns -------------------------------------------------------------------


def test_shipped_campaigns_are_listed():
    assert {"paper_angles", "stiffness_mu"} <= set(campaign.shipped_campaigns())


def test_paper_angles_every_variant_builds():
    """Surface angle x initial normal error up to 55 deg (inside the eps = 0.5 bound, 60 deg): each
    of the 115 variants builds, with the contact point on the rotated surface."""
    camp = campaign.load_campaign("paper_angles")
    vs = campaign.expand(camp)
    assert len(vs) == 5 * 23
    grid = camp.grid_points()
    assert grid["surface.angle_deg"] == [75.0, 90.0, 105.0, 120.0, 135.0]
    assert grid["normal_error_deg"] == [float(e) for e in range(-55, 56, 5)]
    for v in vs:
        setup = batch.build_variant(camp.base_raw, v.overrides)
        surf = setup.contact.surface
        pc = np.asarray(setup.scenario.initial.contact_point)
        assert abs(surf.normal @ (pc - surf.point)) < 1e-12
        n0 = setup.initial.controller.n_hat
        err = np.degrees(np.arccos(np.clip(n0 @ surf.normal, -1, 1)))
        assert err == pytest.approx(abs(v.params["normal_error_deg"]), abs=1e-9)
        assert n0 @ surf.normal >= setup.controller.gains.epsilon


def test_stiffness_mu_every_variant_builds():
    camp = campaign.load_campaign("stiffness_mu")
    vs = campaign.expand(camp)
    assert len(vs) == 9 * 2
    ks = camp.grid_points()["contact.stiffness"]
    np.testing.assert_allclose(ks, np.geomspace(1e3, 1e5, 9), rtol=1e-15)
    for v in vs:
        setup = batch.build_variant(camp.base_raw, v.overrides)
        sc = setup.scenario
        assert sc.estimates.stiffness == pytest.approx(0.95 * sc.contact.stiffness, rel=1e-15)
        assert setup.controller.mu == sc.contact.exponent  # the controller's mu follows the contact


@pytest.mark.parametrize("name, picks", [("paper_angles", (0, 57, 114)), ("stiffness_mu", (0, 9, 17))])
def test_shipped_campaign_variants_run(name, picks):
    """Three variants of each shipped campaign, shortened to 0.3 s, run to completion."""
    camp = campaign.load_campaign(name, overrides=SHORT)
    vs = [campaign.expand(camp)[i] for i in picks]
    out = batch.run_batch(camp.base_raw, vs, workers=1, criteria=camp.criteria)
    for row in out.rows:
        assert row["outcome"] in ("not_converged", "converged", "contact_lost"), row["reason"]
        assert row["stop_reason"] == "" and row["duration_s"] == pytest.approx(0.3)


def test_a_variants_overrides_are_set_in_order_on_one_copy_of_the_base():
    """build_variant sets every override on one copy of the base (loader.set_fields): a later
    field inside an earlier value changes the copy, not the caller's object, and the base is
    left as it was; a field that cannot be set is named."""
    import copy

    from adaptive_contact.batch import build_variant
    from adaptive_contact.errors import ScenarioError
    from adaptive_contact.scenarios.loader import resolve, set_field, set_fields

    base, _ = resolve("paper")
    before = copy.deepcopy(base)
    damping = [7.0, 1.0]
    overrides = {"controller.D": damping, "controller.D.0": 5.0, "simulation.mode": "sampled"}
    setup = build_variant(base, overrides)
    assert damping == [7.0, 1.0] and base == before
    assert list(np.diag(setup.controller.gains.D)) == [5.0, 1.0]
    one_by_one = base
    for key, value in overrides.items():
        one_by_one = set_field(one_by_one, key, value)
    assert set_fields(base, overrides) == one_by_one
    with pytest.raises(ScenarioError, match=r"cannot set field 'controller\.D\.7': IndexError"):
        build_variant(base, {"controller.D.7": 1.0})
