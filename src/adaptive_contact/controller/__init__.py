"""The adaptive force/position controller (kernels in :mod:`.law`, object in :mod:`.adaptive`)."""

from .adaptive import AdaptiveController, ControllerState, Gains, Measurement, StateRates

__all__ = ["AdaptiveController", "ControllerState", "Gains", "Measurement", "StateRates"]
