"""The plant interface: what ``simulate`` needs from the simulated (or real) robot."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from ..controller import Measurement


class Plant(Protocol):
    """A robot in contact. Its state ``x`` is an opaque float vector owned by the caller.

    ``reset`` makes x from joint positions and velocities; ``measure`` returns what the robot's
    sensors report; ``advance`` integrates dt seconds under a constant (zero-order-hold) torque.
    ``joint_state`` reads (q, qd) back from x. Plants that can be integrated by an ODE solver also
    provide ``derivative(x, u, t)``. ``robot`` and ``contact`` are the true models (for V, W).
    """

    n_joints: int

    def reset(self, q0: np.ndarray, qd0: np.ndarray) -> np.ndarray: ...
    def joint_state(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...
    def measure(self, x: np.ndarray, t: float) -> Measurement: ...
    def advance(self, x: np.ndarray, u: np.ndarray, t: float, dt: float) -> np.ndarray: ...
