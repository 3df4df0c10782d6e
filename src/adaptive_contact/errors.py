"""Exceptions raised by adaptive-contact. Each subclasses a built-in so callers can catch broadly."""


class ScenarioError(ValueError):
    """A scenario or campaign file, or a value in it, is invalid. The message says what to change."""


class SingularityError(ArithmeticError):
    """The rigid-tip Jacobian is (nearly) singular, so J^-1 of eqs (19)-(21) does not exist."""


class SimulationError(RuntimeError):
    """A simulation could not proceed (diverged, non-finite state, solver failure)."""
