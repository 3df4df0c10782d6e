"""Plants: the simulated robot in contact that the controller runs against."""

from .analytic import AnalyticPlant
from .base import Plant

__all__ = ["AnalyticPlant", "Plant"]
