"""Issue 11: a scenario file either fails with the project's own one-line error, or builds and
runs (capped at 0.08 s) with finite torques and an outcome its time series bears out.

A property test over mutated shipped scenarios, and the smallest files the fuzzer
(tools/fuzz_scenarios.py, whose mutations and checks both use) found breaking that rule."""

from __future__ import annotations

import functools
import importlib.util
import random
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

# the compiled loops, loaded (or compiled once, under the suite's lock) before this module's runs
pytestmark = pytest.mark.usefixtures("compiled_loop")


def _load_tool():
    path = Path(__file__).resolve().parents[1] / "tools" / "fuzz_scenarios.py"
    spec = importlib.util.spec_from_file_location("fuzz_scenarios", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


fz = _load_tool()


def examined(case, root: Path) -> dict:
    """The fuzzer's verdict on ``case``, examined in this process (the runs are bounded by the
    project's own limits; the full fuzzer isolates each case in a forked worker)."""
    root.mkdir(parents=True, exist_ok=True)
    return fz.examine(str(case.write(root)), CAP_S, True)


# the scenario names at collection; the bases themselves (building some computes a stiffness
# limit, which runs the compiled loop) when a test first needs them, after the fixture has
# loaded the loops
BASE_NAMES = fz.base_names()


@functools.cache
def bases() -> dict:
    return fz.load_bases()


CAP_S = 0.08
TIMEOUT_S = 10.0
GOOD = ("clean_error", "ran")


@settings(
    max_examples=100,
    deadline=None,
    derandomize=True,
    database=None,
    phases=[Phase.explicit, Phase.generate],
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(
    base=st.sampled_from(BASE_NAMES),
    settled=st.booleans(),
    kinds=st.lists(st.sampled_from(fz.KINDS), min_size=1, max_size=2),
    seed=st.integers(0, 2**32 - 1),
)
def test_a_mutated_scenario_fails_cleanly_or_runs_truthfully(base, settled, kinds, seed, tmp_path_factory):
    """``settled`` first starts the scenario at rest with exact estimates, so that short runs
    converge and the converged checks are exercised too."""
    kinds = ["settled", *kinds] if settled else kinds
    case = fz.Mutator(bases(), random.Random(seed)).case("case", base, kinds)
    verdict = examined(case, tmp_path_factory.getbasetemp() / "fuzz")
    assert verdict["class"] in GOOD, fz.explain(case, verdict)


def _nested_sums(depth: int) -> str:
    terms = '{ type = "sum", terms = [' * depth + '{ type = "constant", value = 9.0 }' + "] }" * depth
    return f'extends = "paper"\n[reference.force]\ntype = "sum"\nterms = [{terms}]\n'


FOUND = {
    "nested-sums": _nested_sums(200),
    "step-rise-time-tiny": 'extends = "paper"\n[reference.force]\ntype = "step"\nstart = 9.0\nend = 6.0\n'
    "time = 0.05\nrise_time = 1e-300\n",
    "omega-huge": 'extends = "paper"\n[reference.position]\nomega = 1e300\n',
    "link-length-huge": 'extends = "paper"\n[robot]\nlink_lengths = [0.3, 1e300]\n',
    "delay-samples-huge": 'extends = "noisy-sensor"\n[sensors.force]\ndelay_samples = 1000000000\n',
    "rate-hz-tiny": 'extends = "nan-burst"\n[simulation]\nrate_hz = 5e-324\n',
    "period-not-dividing-duration": 'extends = "paper"\n[simulation]\nmode = "sampled"\nduration = 0.0105\n',
    "mu-inf": 'extends = "stiffness-jump"\n[controller]\nmu = inf\n',
    "delta-f-nan": 'extends = "paper"\n[estimates]\ndelta_F = nan\n',
    "duration-huge": 'extends = "paper"\n[simulation]\nduration = 1e300\n',
    "output-dt-tiny": 'extends = "paper"\n[simulation]\noutput_dt = 5e-324\n',
    "rotation-axis-short": 'extends = "cartesian3d"\n[simulation]\nmode = "sampled"\n[[surface.events]]\n'
    'type = "rotation"\nstart = 0.01\nduration = 0.2\nrate_deg_s = 10.0\naxis = [1.0]\n',
    "ramp-scalar-to-vector": 'extends = "cartesian3d"\n[reference.position]\ntype = "ramp"\nstart = 0.1\n'
    "end = [0.5, 0.2, 0.14]\nduration = 0.2\n",
    "ramp-force-inf": 'extends = "cartesian3d"\n[reference.force]\ntype = "ramp"\nstart = inf\nend = 8.4\n'
    "duration = 0.29\nt0 = 0.01\n",
    "position-offset-nan": 'extends = "paper"\n[reference.position]\noffset = nan\n',
    "stiff-continuous": 'extends = "cartesian3d"\n[controller]\nalpha = 12000000.0\n',
}


@pytest.mark.parametrize("name", sorted(FOUND))
def test_a_file_the_fuzzer_found_fails_cleanly_or_runs_truthfully(name, tmp_path):
    case = fz.Case(name, "paper", [f"found: {name}"], files={fz.MAIN: FOUND[name].encode()})
    verdict = examined(case, tmp_path)
    assert verdict["class"] in GOOD, fz.explain(case, verdict)
