"""The adaptive force/position controller (kernels in :mod:`.law`, object in :mod:`.adaptive`,
the supervisor in :mod:`.safety`), behind the :class:`~.base.Controller` protocol."""

from .adaptive import AdaptiveController, ControllerState, Gains, Measurement, StateRates
from .base import Controller

__all__ = ["AdaptiveController", "Controller", "ControllerState", "Gains", "Measurement", "StateRates"]
