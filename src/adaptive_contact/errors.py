"""Exceptions raised by adaptive-contact. Each subclasses a built-in so callers can catch broadly."""

import difflib


def did_you_mean(word: str, choices) -> str:
    """' (did you mean 'x'?)' for the choice closest to ``word``, or '' when none is close: the
    hint every unknown-name message ends with."""
    hint = difflib.get_close_matches(word, list(choices), n=1)
    return f" (did you mean {hint[0]!r}?)" if hint else ""


class ScenarioError(ValueError):
    """A scenario or campaign file, or a value in it, is invalid. The message says what to change."""


class SingularityError(ArithmeticError):
    """The rigid-tip Jacobian is (nearly) singular, so J^-1 of eqs (19)-(21) does not exist."""


class SimulationError(RuntimeError):
    """A simulation could not proceed (diverged, non-finite state, solver failure)."""
