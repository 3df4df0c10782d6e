"""Shared fixtures: the paper's Section IV set-up and its two reference runs.

The runs are session-scoped. Under pytest-xdist each worker is its own session, so the first
worker to need a run computes it and the others read the same result from the run's shared
temporary directory instead of integrating it again.
"""

from __future__ import annotations

import os
import pickle

import pytest

import adaptive_contact as ac

try:
    import fcntl
except ImportError:  # pragma: no cover - non-POSIX: every worker computes its own runs
    fcntl = None


def _shared(tmp_path_factory, name: str, compute):
    """``compute()``, done once per test run and shared between xdist workers."""
    if os.environ.get("PYTEST_XDIST_WORKER") is None or fcntl is None:
        return compute()
    root = tmp_path_factory.getbasetemp().parent  # common to all workers of this run
    path = root / f"{name}.pkl"
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            if path.is_file():
                return pickle.loads(path.read_bytes())
            value = compute()
            tmp = path.with_suffix(".tmp")
            tmp.write_bytes(pickle.dumps(value))
            tmp.replace(path)
            return value
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


@pytest.fixture(scope="session")
def paper_setup() -> ac.Setup:
    """The shipped ``paper`` scenario, built (planar arm, 105 deg line, k_s = 1e4 N/m)."""
    return ac.build(ac.load_scenario("paper"))


@pytest.fixture(scope="session")
def paper_continuous(paper_setup, tmp_path_factory) -> ac.SimulationResult:
    """The paper's 10 s run in the scenario's default continuous-time mode (DOP853, 1 ms output)."""
    return _shared(tmp_path_factory, "paper_continuous", paper_setup.simulate)


@pytest.fixture(scope="session")
def paper_sampled(paper_setup, tmp_path_factory) -> ac.SimulationResult:
    """The paper's 10 s run with the controller sampled at 1 kHz (ZOH torque, Euler updates)."""
    return _shared(tmp_path_factory, "paper_sampled", lambda: paper_setup.simulate(ac.SampledData(1000.0)))


def _compile_urdf_law():
    """The law URDF arms run compiled (AdaptiveController(compiled=True)), loaded or compiled by
    a two-period panda-wipe run: its argument layouts are those of a real arm's terms."""
    overrides = {"simulation.mode": "sampled", "simulation.duration": 0.002}
    ac.build(ac.load_scenario("panda-wipe", overrides)).run()


@pytest.fixture(scope="module")
def compiled_loop(tmp_path_factory):
    """Load the compiled loops, and the compiled law of the URDF arms, from numba's cache before
    a module's tests. When the cache is cold they compile (about seven minutes of one core in
    all): each part under its own lock, the xdist workers starting from opposite ends of the
    list, so that two workers compile different parts at once and then load the other's from
    the cache."""
    from adaptive_contact.fast import WARM_UP_PARTS, warm_up

    parts = [*WARM_UP_PARTS, "urdf_law"]  # run_one takes about as long as the next four together

    def load(part):
        if part == "urdf_law":
            _compile_urdf_law()
        else:
            warm_up((part,))

    if fcntl is None:
        for part in parts:
            load(part)
        return
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    if int(worker.lstrip("gw") or 0) % 2:
        parts.reverse()
    root = tmp_path_factory.getbasetemp().parent
    for part in parts:
        with open(root / f"fast-compile-{part}.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            try:
                load(part)
            finally:
                fcntl.flock(lock, fcntl.LOCK_UN)
