"""A campaign on a real dask.distributed cluster (two worker processes on loopback) gives the
same table as the local run, through the ``--scheduler`` option of ``adaptive-contact sweep``;
a scheduler address that is malformed or unreachable is one line, quickly, and leaves no folder."""

from __future__ import annotations

import math
import os
import socket
import textwrap
import time

import numpy as np
import pytest

pytest.importorskip("pyarrow")
distributed = pytest.importorskip("distributed")

from typer.testing import CliRunner  # noqa: E402

from adaptive_contact import campaign  # noqa: E402
from adaptive_contact.batch import executors  # noqa: E402
from adaptive_contact.cli import app  # noqa: E402
from adaptive_contact.errors import ScenarioError  # noqa: E402

CAMPAIGN = """
    base = "paper"
    seed = 11
    [overrides]
    "simulation.duration" = 0.3
    [[grid]]
    field = "surface.angle_deg"
    values = [100.0, 110.0]
    [[grid]]
    field = "estimates.normal_angle_deg"
    relative_to = "surface.angle_deg"
    values = [-10.0, 65.0]
    [[random]]
    field = "controller.alpha"
    distribution = "uniform"
    low = 10.0
    high = 14.0
    n = 2
"""


def assert_same_table(out_a, out_b, rows):
    """The two campaign tables have the same columns and every cell equal (NaN equals NaN)."""
    a, b = campaign.read_results(out_a), campaign.read_results(out_b)
    assert a.num_rows == rows and a.column_names == b.column_names
    for name in a.column_names:
        for x, y in zip(a.column(name).to_pylist(), b.column(name).to_pylist(), strict=True):
            assert x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y)), name
    return a


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as c:
        yield c


def test_dask_table_equals_local_table(tmp_path, cluster):
    path = tmp_path / "c.toml"
    path.write_text(textwrap.dedent(CAMPAIGN))
    args = [
        "sweep",
        str(path),
        "--out",
        str(tmp_path / "dask"),
        "--scheduler",
        cluster.scheduler_address,
        "--chunk-size",
        "2",
        "--engine",
        "reference",
        "--no-progress",
    ]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    local = campaign.run_campaign(campaign.load_campaign(path), tmp_path / "local", workers=1)

    a = assert_same_table(tmp_path / "dask", tmp_path / "local", rows=8)
    assert sorted(set(a.column("outcome").to_pylist())) == ["invalid", "not_converged"]
    assert campaign.read_results(tmp_path / "dask").column("run_id").to_pylist() == [
        v.run_id for v in campaign.expand(campaign.load_campaign(path))
    ]
    # the batches were computed by the cluster's worker processes, not by this one
    logs = campaign.read_log(tmp_path / "dask")
    assert sum(len(e["run_ids"]) for e in logs) == 8 and len(logs) == 4
    with distributed.Client(cluster.scheduler_address) as client:
        pids = set(client.run(os.getpid).values())
    assert {int(e["worker"].rsplit(":", 1)[1]) for e in logs} <= pids
    assert os.getpid() not in pids
    assert local["counts"] == {
        "converged": 0,
        "not_converged": 4,
        "contact_lost": 0,
        "diverged": 0,
        "invalid": 4,
        "failed": 0,
    }


@pytest.mark.usefixtures("compiled_loop")  # the cluster's workers then load it from the cache
def test_lanes_engine_on_the_cluster_equals_local_whatever_the_batching(tmp_path, cluster):
    """The vectorised engine on the cluster in batches of 3 and locally in one batch: the same
    table bit for bit (a run's lanes never mix with its block-mates')."""
    path = tmp_path / "c.toml"
    path.write_text(
        textwrap.dedent(CAMPAIGN.replace('"simulation.duration" = 0.3', '"simulation.duration" = 0.5'))
    )
    args = [
        "sweep",
        str(path),
        "--out",
        str(tmp_path / "dask"),
        "--scheduler",
        cluster.scheduler_address,
        "--chunk-size",
        "3",
        "--engine",
        "lanes",
        "--no-progress",
    ]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    campaign.run_campaign(campaign.load_campaign(path), tmp_path / "local", workers=1, engine="lanes")
    assert_same_table(tmp_path / "dask", tmp_path / "local", rows=8)
    assert len(campaign.read_log(tmp_path / "dask")) == 3


def free_port() -> int:
    """A loopback port nothing listens on."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def sweep(tmp_path, out, scheduler):
    path = tmp_path / "c.toml"
    path.write_text(textwrap.dedent(CAMPAIGN))
    args = ["sweep", str(path), "--out", str(out), "--scheduler", scheduler, "--no-progress"]
    start = time.monotonic()
    res = CliRunner().invoke(app, args)
    return res, time.monotonic() - start


def assert_one_line_error(res, *fragments):
    assert res.exit_code == 1 and isinstance(res.exception, SystemExit), res.output
    assert "Traceback" not in res.output
    errors = [line for line in res.output.splitlines() if "error:" in line]
    assert len(errors) == 1 and res.output.rstrip().endswith(errors[0]), res.output
    for fragment in fragments:
        assert fragment in errors[0], res.output


@pytest.mark.parametrize("existing", [False, True], ids=["fresh-out", "existing-out"])
def test_an_unreachable_scheduler_is_one_line_within_the_timeout_and_leaves_no_manifest(
    tmp_path, monkeypatch, existing
):
    monkeypatch.setenv("ADAPTIVE_CONTACT_SCHEDULER_TIMEOUT", "1")
    out = tmp_path / "out"
    if existing:  # a user's folder: kept as it was
        out.mkdir()
        (out / "notes.txt").write_text("mine")
    address = f"tcp://127.0.0.1:{free_port()}"
    res, took = sweep(tmp_path, out, address)
    assert_one_line_error(res, f"no dask scheduler answered at {address} within 1 s", "leave out --scheduler")
    assert took < 8, took
    if existing:
        assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    else:
        assert not out.exists()


@pytest.mark.parametrize(
    "address, why",
    [
        ("nonsense", "missing port number"),
        ("tcp://host:notaport", "is not a number"),
        ("tcp://:8786", "no host"),
        ("tcp://127.0.0.1:0", "not in 1-65535"),
        ("tcp://::1:8786", "brackets"),
        ("http://127.0.0.1:8786", "unknown scheme http://"),
    ],
)
def test_a_malformed_address_is_one_line_at_once(tmp_path, address, why):
    res, took = sweep(tmp_path, tmp_path / "out", address)
    assert_one_line_error(res, f"--scheduler {address!r} is not a dask scheduler address", why)
    assert took < 5, took
    assert not (tmp_path / "out").exists()


def test_a_port_that_accepts_and_never_answers_fails_within_the_timeout(monkeypatch):
    """A listening socket that is not a scheduler (dask's own handshake would wait forever)."""
    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen()
        address = f"tcp://127.0.0.1:{silent.getsockname()[1]}"
        start = time.monotonic()
        with pytest.raises(executors.SchedulerUnreachable, match="no dask scheduler answered") as err:
            executors.connect(address, timeout=1)
    assert time.monotonic() - start < 5
    assert isinstance(err.value, ScenarioError) and isinstance(err.value, ConnectionError)
    monkeypatch.setenv("ADAPTIVE_CONTACT_SCHEDULER_TIMEOUT", "soon")
    with pytest.raises(ScenarioError, match="ADAPTIVE_CONTACT_SCHEDULER_TIMEOUT must be seconds > 0"):
        executors.connect(address)


def test_a_client_passed_in_is_used_and_left_open(cluster):
    with distributed.Client(cluster.scheduler_address, set_as_default=False) as client:
        with executors.connected(client) as got:
            assert got is client
        with executors.executor(scheduler=client) as ex:
            fut = ex.submit(os.getpid)
            assert [f.result() for f in ex.as_completed([fut])] != [os.getpid()]
        assert client.status == "running"
        with executors.connected(cluster.scheduler_address) as own:
            assert own is not client and own.status == "running"
        assert own.status == "closed" and client.status == "running"


SUITE = """
    name = "on-dask"
    duration = 0.4
    [controllers.adaptive]
    type = "adaptive"
    [controllers.hybrid]
    type = "hybrid"
    [[scenarios]]
    name = "paper"
    scenario = "paper"
    [[scenarios]]
    name = "tilted"
    scenario = "paper"
    set = { "surface.angle_deg" = 100.0 }
"""


def test_a_comparison_suite_on_the_cluster_equals_the_local_one(tmp_path, cluster):
    """``compare --scheduler``: every cell computed on the cluster's workers, the same rows as
    in this process, and the report written."""
    from adaptive_contact.compare import load_suite, run_suite

    path = tmp_path / "s.toml"
    path.write_text(textwrap.dedent(SUITE))
    args = ["compare", str(path), "--out", str(tmp_path / "dask"), "--scheduler", cluster.scheduler_address]
    res = CliRunner().invoke(app, [*args, "--no-progress"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "dask" / "report.html").is_file()
    suite = load_suite(path)
    remote = run_suite(suite, tmp_path / "dask")  # everything saved: read back, nothing computed
    local = run_suite(suite, tmp_path / "local", workers=1)
    assert len(remote) == 4
    assert all(not r["worker"].endswith(f":{os.getpid()}") for r in remote)
    for a, b in zip(remote, local, strict=True):
        assert a["cell_id"] == b["cell_id"] and a["outcome"] == b["outcome"]
        for key in ("force_rms_N", "along_rms_mm", "max_abs_torque_Nm", "final_abs_tangential_error_m"):
            assert a[key] == b[key], key
        np.testing.assert_array_equal(a["series"]["f"], b["series"]["f"])
