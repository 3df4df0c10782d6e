"""Scenario files: TOML -> validated configuration -> the objects a run needs."""

from .build import Setup, build
from .loader import load_scenario, set_field, shipped_scenarios, validate
from .schema import Scenario

__all__ = ["Scenario", "Setup", "build", "load_scenario", "set_field", "shipped_scenarios", "validate"]
