"""Comparison suites (adaptive_contact.compare): the suite runner's table equals single runs of
the same cells, a rerun resumes, bad suite files are one line, and the report's files."""

from __future__ import annotations

import json
import textwrap

import numpy as np
import pytest

pytest.importorskip("pyarrow")

from typer.testing import CliRunner  # noqa: E402

from adaptive_contact import SampledData, build, load_scenario, run  # noqa: E402
from adaptive_contact.cli import app  # noqa: E402
from adaptive_contact.compare import SuiteError, load_suite, run_cell, run_suite  # noqa: E402
from adaptive_contact.errors import ScenarioError  # noqa: E402

# the compiled loops, loaded (or compiled once, under the suite's lock) before this module's runs
pytestmark = pytest.mark.usefixtures("compiled_loop")

SMALL = """
    name = "small"
    description = "two scenarios x three controllers"
    duration = 1.0
    stride = 5
    [controllers.adaptive]
    type = "adaptive"
    [controllers.hybrid-oracle]
    label = "hybrid, true normal"
    type = "hybrid"
    assumed_normal = "true"
    gains = { k_p = 2000.0, k_d = 100.0 }
    [controllers.impedance]
    type = "impedance"
    [[scenarios]]
    name = "paper"
    scenario = "paper"
    [[scenarios]]
    name = "stiff"
    scenario = "paper"
    set = { "contact.stiffness" = 2e4, "estimates.stiffness" = 1.9e4 }
"""


def write_suite(tmp_path, text=SMALL, name="small.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def single_run(scenario_overrides, controller):
    over = {
        "simulation.mode": "sampled",
        "simulation.rate_hz": 1000.0,
        "simulation.duration": 1.0,
        **scenario_overrides,
        **{f"controller.{k}": v for k, v in controller.items()},
    }
    return run(build(load_scenario("paper", over)), SampledData(1000.0), engine="auto")


def test_the_suite_table_equals_single_runs_of_the_same_cells_and_a_rerun_resumes(tmp_path):
    path = write_suite(tmp_path)
    calls = []
    rows = run_suite(path, tmp_path / "out", workers=2, progress=lambda d, t: calls.append((d, t)))
    assert [(r["scenario"], r["controller"]) for r in rows] == [
        (s, c) for s in ("paper", "stiff") for c in ("adaptive", "hybrid-oracle", "impedance")
    ]
    assert calls[-1] == (6, 6)
    controllers = {
        "adaptive": {"type": "adaptive"},
        "hybrid-oracle": {"type": "hybrid", "assumed_normal": "true", "k_p": 2000.0, "k_d": 100.0},
        "impedance": {"type": "impedance"},
    }
    scenarios = {"paper": {}, "stiff": {"contact.stiffness": 2e4, "estimates.stiffness": 1.9e4}}
    for r in rows:
        alone = single_run(scenarios[r["scenario"]], controllers[r["controller"]])
        assert r["outcome"] == alone.outcome.value and r["engine"] == alone.engine
        for key in ("force_settling_time_s", "final_abs_tangential_error_m", "max_abs_torque_Nm", "samples"):
            assert r[key] == alone.metrics[key], (r["scenario"], r["controller"], key)
        res = alone.result
        window = res.t >= r["force_window_from_s"]
        rms = float(np.sqrt(np.mean((res.f - res.f_d)[window] ** 2)))
        assert r["force_rms_N"] == pytest.approx(rms, rel=1e-12)
        np.testing.assert_array_equal(r["series"]["f"], res.f[::5])
    # a second call computes nothing and returns the same rows
    again = []
    rows2 = run_suite(path, tmp_path / "out", workers=2, progress=lambda d, t: again.append((d, t)))
    assert again == [(6, 6)]
    assert [r["force_rms_N"] for r in rows2] == [r["force_rms_N"] for r in rows]


def test_a_folder_holding_another_suite_is_refused(tmp_path):
    run_suite(
        write_suite(tmp_path, SMALL.replace("duration = 1.0", "duration = 0.2")), tmp_path / "out", workers=1
    )
    other = write_suite(tmp_path, SMALL.replace("duration = 1.0", "duration = 0.3"), "other.toml")
    with pytest.raises(SuiteError, match="not in suite other.toml"):
        run_suite(other, tmp_path / "out", workers=1)


def test_a_mujoco_cell_runs_on_the_physics_engine_with_its_friction():
    suite = load_suite("standard")
    cell = next(c for c in suite.cells if c.scenario == "friction-mujoco" and c.controller == "adaptive")
    assert cell.plant == "mujoco" and cell.friction == 0.3
    short = type(cell)(
        **{**cell.__dict__, "raw": {**cell.raw, "simulation": {**cell.raw["simulation"], "duration": 0.2}}}
    )
    out = run_cell(short)  # the compiled controller step drives MuJoCo
    assert out["row"]["engine"] == "compiled" and out["row"]["plant"] == "mujoco"
    assert out["row"]["outcome"] in ("converged", "not_converged"), out["row"]["reason"]
    assert out["series"]["t"][-1] == pytest.approx(0.2, abs=0.01)


BAD = {
    "an unknown key": ("speed = 2\nSMALL", "unknown key 'speed' in the top level"),
    "an unknown scenario key": (
        "SMALL\nplnt = 'mujoco'",
        r"unknown key 'plnt' in \[\[scenarios\]\] #2 \(did you mean 'plant'",
    ),
    "no controllers": (
        'description = "x"\n[[scenarios]]\nname = "a"\nscenario = "paper"',
        "missing key 'controllers'",
    ),
    "an unknown scenario": ('SMALL\n[[scenarios]]\nname = "x"\nscenario = "papr"', "papr"),
    "a duplicate scenario name": ('SMALL\n[[scenarios]]\nname = "paper"\nscenario = "paper"', "used twice"),
    "friction without MuJoCo": (
        'SMALL\n[[scenarios]]\nname = "f"\nscenario = "paper"\nfriction = 0.3',
        "friction is a property of the MuJoCo plant",
    ),
    "a gain the controller does not have": (
        'SMALL\n[controllers.x]\ntype = "hybrid"\ngains = { k_q = 1.0 }',
        "k_q",
    ),
    "a gain of the wrong length": (
        'SMALL\n[controllers.x]\ntype = "hybrid"\ngains = { D = [1.0, 2.0, 3.0] }',
        "controller 'x' on scenario 'paper'",
    ),
    "'on' naming no scenario": (
        'SMALL\n[controllers.x]\ntype = "hybrid"\non.pappr = {}',
        "'on' names scenario",
    ),
    "an unknown controller type": ('SMALL\n[controllers.x]\ntype = "pid"', "controllers.x.type"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_a_bad_suite_file_is_one_line(tmp_path, case):
    text, match = BAD[case]
    path = write_suite(tmp_path, text.replace("SMALL", textwrap.dedent(SMALL)), "bad.toml")
    with pytest.raises(ScenarioError, match=match) as exc:
        load_suite(path)
    assert "\n" not in str(exc.value)
    res = CliRunner().invoke(app, ["compare", str(path), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and not (tmp_path / "o").exists()


def test_the_cli_writes_the_report_the_table_and_the_parquet(tmp_path):
    path = write_suite(tmp_path, SMALL.replace("duration = 1.0", "duration = 0.5"))
    res = CliRunner().invoke(app, ["compare", str(path), "--out", str(tmp_path / "o"), "--no-progress"])
    assert res.exit_code == 0, res.output
    import pandas as pd

    table = pd.read_parquet(tmp_path / "o" / "results.parquet")
    assert len(table) == 6 and set(table["controller"]) == {"adaptive", "hybrid-oracle", "impedance"}
    md = (tmp_path / "o" / "report.md").read_text()
    assert "| hybrid, true normal |" in md and "On paper," in md
    html = (tmp_path / "o" / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 4 and "http" not in html.split("<body>")[1]
    assert json.loads((tmp_path / "o" / "suite.json").read_text())["format"] == 1


def test_the_shipped_suite_has_every_case_of_the_standard_comparison():
    suite = load_suite("standard")
    names = [s.name for s in suite.scenarios]
    assert names == [
        "paper",
        "normal-30deg",
        "soft-1e3",
        "stiff-5e4",
        "hertz-1.5",
        "noisy-1kHz",
        "rotating",
        "friction-mujoco",
        "ur5-tilted-table",
    ]
    assert len(suite.cells) == len(names) * len(suite.controllers)
    kinds = {suite.spec.controllers[c].type for c in suite.controllers}
    assert kinds == {"adaptive", "frozen", "hybrid", "parallel", "impedance"}


def test_a_rerun_computes_only_the_missing_cells_and_clears_a_killed_write(tmp_path):
    path = write_suite(tmp_path, SMALL.replace("duration = 1.0", "duration = 0.2"))
    out = tmp_path / "out"
    rows = run_suite(path, out, workers=1)
    cells = out / "cells"
    first = rows[0]["cell_id"]
    (cells / f"{first}.json").rename(cells / f".{first}.4242.partial.json")  # a write a kill cut short
    calls = []
    again = run_suite(path, out, workers=1, progress=lambda d, t: calls.append((d, t)))
    assert calls == [(5, 6), (6, 6)]  # one cell computed, five read back
    assert not list(cells.glob(".*partial*"))
    assert [r["force_rms_N"] for r in again] == [r["force_rms_N"] for r in rows]


def test_two_controllers_that_set_the_same_gains_share_one_cell(tmp_path):
    text = (
        SMALL.replace("duration = 1.0", "duration = 0.2")
        + '\n[controllers.twin]\nlabel = "the twin"\ntype = "adaptive"\n'
    )
    path = write_suite(tmp_path, text)
    suite = load_suite(path)
    assert len(suite.cells) == 8 and len({c.cell_id for c in suite.cells}) == 6
    calls = []
    rows = run_suite(suite, tmp_path / "out", workers=1, progress=lambda d, t: calls.append((d, t)))
    assert calls[-1] == (6, 6)
    twin = [r for r in rows if r["controller"] == "twin"]
    assert [r["label"] for r in twin] == ["the twin", "the twin"]
    assert [r["force_rms_N"] for r in twin] == [
        r["force_rms_N"] for r in rows if r["controller"] == "adaptive"
    ]


@pytest.mark.parametrize(
    "text, match",
    [
        (
            'SMALL\n[[scenarios]]\nname = "r"\nscenario = "paper"\nset = { "simulation.rate_hz" = 500.0 }',
            "the suite's rate_hz",
        ),
        (
            'SMALL\n[[scenarios]]\nname = "r"\nscenario = "paper"\nset = { "controller.k_p" = 5.0 }',
            "a controller's table",
        ),
        (
            'SMALL\n[[scenarios]]\nname = "r"\nscenario = "paper"\nset = { "simulation.duration" = 3.0 }',
            "the suite's duration",
        ),
        ('SMALL\n[controllers.x]\ntype = "hybrid"\ngains = { assumed_normal = "true" }', "beside 'gains'"),
    ],
)
def test_keys_the_suite_sets_itself_are_refused_where_they_would_be_ignored(tmp_path, text, match):
    path = write_suite(tmp_path, text.replace("SMALL", textwrap.dedent(SMALL)), "bad.toml")
    with pytest.raises(ScenarioError, match=match):
        load_suite(path)


def fake(label, outcome="not_converged", **metrics):
    row = {"label": label, "controller": label, "outcome": outcome, "reason": "", "series": {}}
    row.update(metrics)
    return row


def test_the_best_cells_the_ranking_and_the_paragraph_read_the_numbers():
    from adaptive_contact.compare.report import best_rows, cell_text, paragraph, ranking

    base = dict(
        force_rms_N=1.0,
        along_rms_mm=1.0,
        force_settling_time_s=1.0,
        normal_settling_time_1deg_s=None,
        max_abs_torque_Nm=1.0,
        final_normal_angle_error_deg=15.0,
        contact_lost=False,
    )
    a = fake("A", **base)
    b = fake("B", **{**base, "force_rms_N": 0.5, "along_rms_mm": 0.5})
    c = fake(
        "C", "contact_lost", **{**base, "contact_lost": True, "contact_lost_at_s": 0.3, "force_rms_N": None}
    )
    d = fake("D", "diverged", **base)
    rows = [a, b, c, d]
    assert best_rows(rows, "force_rms_N") == {1}
    assert best_rows(rows, "max_abs_torque_Nm") == {0, 1}  # a tie: both marked
    assert best_rows(rows, "contact_lost_at_s") == {0, 1}
    assert cell_text(d, "force_rms_N", "no contact") == "diverged"
    assert cell_text(c, "force_rms_N", "no contact") == "no contact"
    order = [i for _, i in ranking(rows)]
    assert order[:2] == [1, 0] and set(order[2:]) == {2, 3}
    text = paragraph("s", rows)
    assert text.startswith("On s, B ranks best") and "D ranks worst: diverged." in text
    assert "Contact was also lost by C." in text
    # equal runs tie, and a single controller has no worst
    assert "A and B tie for best" in paragraph("s", [a, fake("B", **base)])
    assert "worst" not in paragraph("s", [a])
    assert "no controller kept contact" in paragraph("s", [c, d])
