"""adaptive-contact: adaptive force/position control in compliant contact with unknown surfaces.

Quick start::

    import adaptive_contact as ac
    setup = ac.build(ac.load_scenario("paper"))
    result = setup.run()                      # or setup.run(ac.SampledData(1000))
    print(ac.compute_metrics(result)["force_settling_time_s"])
"""

from .controller import AdaptiveController, ControllerState, Gains, Measurement
from .errors import ScenarioError, SimulationError, SingularityError
from .metrics import compute_metrics
from .result import SimulationResult
from .scenarios import Scenario, Setup, build, load_scenario, shipped_scenarios
from .simulation import ContinuousTime, Initial, SampledData, simulate

__version__ = "0.1.0"

__all__ = [
    "AdaptiveController",
    "ControllerState",
    "ContinuousTime",
    "Gains",
    "Initial",
    "Measurement",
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
    "shipped_scenarios",
    "simulate",
]
