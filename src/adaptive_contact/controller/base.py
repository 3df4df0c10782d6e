"""The controller interface: what ``simulate`` (and a real control loop) needs from a controller."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Controller(Protocol):
    """A controller with explicit state and a pure step.

    ``init(theta_hat, n_hat, delta_F)`` makes the initial state from the initial estimates;
    ``step(state, meas, ref, dt)`` returns (u, new state, info) for one control period of dt
    seconds, from what a real robot gives (a :class:`~adaptive_contact.controller.Measurement`)
    and the references at its time; info holds at least ``s`` (the sliding vector, (n,)) and, for
    a supervised controller, ``status``. ``continuous`` says whether it also provides
    ``evaluate(state, meas, ref) -> (u, rates, info)`` for continuous time;
    ``stiffness_limit_at(rate_hz)`` is the contact stiffness (N/m) above which its sampled loop
    at that rate is known to be unstable, or None. ``gains``, ``mu``, ``model`` and ``radius``
    are what V and W of eqs (29), (30) read.
    """

    continuous: bool
    gains: Any
    mu: float
    model: Any
    radius: float

    def init(self, theta_hat, n_hat, delta_F: float = 0.0) -> Any: ...
    def step(self, state: Any, meas: Any, ref: Any, dt: float) -> tuple[np.ndarray, Any, dict]: ...
    def stiffness_limit_at(self, rate_hz: float) -> float | None: ...
