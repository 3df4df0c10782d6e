"""adaptive-contact: adaptive force/position control in compliant contact with unknown surfaces.

Quick start::

    import adaptive_contact as ac
    setup = ac.build(ac.load_scenario("paper"))
    record = ac.run(setup)                    # or ac.run(setup, ac.SampledData(1000), engine="auto")
    print(record.outcome, record.metrics["force_settling_time_s"])
"""

from .controller import AdaptiveController, ControllerState, Gains, Measurement
from .errors import ScenarioError, SimulationError, SingularityError
from .metrics import compute_metrics
from .outcome import Criteria, Outcome
from .result import SimulationResult
from .runner import RunRecord, run
from .scenarios import Scenario, Setup, build, load_scenario, shipped_scenarios
from .simulation import ContinuousTime, Initial, SampledData, simulate

__version__ = "0.1.0"

__all__ = [
    "AdaptiveController",
    "ControllerState",
    "ContinuousTime",
    "Criteria",
    "Gains",
    "Initial",
    "Measurement",
    "Outcome",
    "RunRecord",
    "SampledData",
    "Scenario",
    "ScenarioError",
    "Setup",
    "SimulationError",
    "SimulationResult",
    "SingularityError",
    "build",
    "compute_metrics",
    "load_scenario",
    "run",
    "shipped_scenarios",
    "simulate",
]
