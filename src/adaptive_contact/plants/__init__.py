"""Plants: the simulated robot in contact that the controller runs against."""

from .analytic import AnalyticPlant
from .base import Plant, PlantWrapper
from .sensors import Saturated, Sensed

__all__ = ["AnalyticPlant", "Plant", "PlantWrapper", "Saturated", "Sensed"]


def __getattr__(name):
    # The MuJoCo plant loads lazily: mujoco is an optional dependency.
    if name in ("MujocoPlant", "make_mujoco_plant"):
        from . import mujoco_plant

        return getattr(mujoco_plant, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
