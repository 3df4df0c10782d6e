"""The plant interface: what ``simulate`` needs from the simulated (or real) robot, and the base
that sensor and actuator models wrap a plant with."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from ..controller import Measurement


@runtime_checkable
class Plant(Protocol):
    """A robot in contact. Its state ``x`` is an opaque float vector owned by the caller.

    ``reset`` makes x from joint positions and velocities; ``measure`` returns what the robot's
    sensors report; ``truth`` the true joint state and contact force, which V, W and e_tan are
    computed from (the same as ``measure`` for an ideal plant); ``advance`` integrates dt
    seconds under a constant (zero-order-hold) torque; ``joint_state`` reads (q, qd) back from
    x. ``robot`` and ``contact`` are the true models. ``ideal`` says that ``measure`` is the
    truth and ``advance`` applies u as given: only such a plant runs in continuous time, where
    it also provides ``derivative(x, u, t)``.
    """

    n_joints: int
    robot: object
    contact: object
    ideal: bool

    def reset(self, q0: np.ndarray, qd0: np.ndarray) -> np.ndarray: ...
    def joint_state(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...
    def measure(self, x: np.ndarray, t: float) -> Measurement: ...
    def truth(self, x: np.ndarray, t: float) -> Measurement: ...
    def advance(self, x: np.ndarray, u: np.ndarray, t: float, dt: float) -> np.ndarray: ...


class PlantWrapper:
    """A plant around another (``self.plant``): forwards every part of :class:`Plant` to it, so
    a subclass overrides only what it changes (a sensor model ``measure``, an actuator model
    ``advance``). ``unwrapped`` is the innermost plant; a wrapped plant is not ``ideal``."""

    plant: Plant
    ideal = False

    @property
    def unwrapped(self) -> Plant:
        inner = self.plant
        while isinstance(inner, PlantWrapper):
            inner = inner.plant
        return inner

    @property
    def n_joints(self) -> int:
        return self.plant.n_joints

    @property
    def robot(self):
        return self.plant.robot

    @property
    def contact(self):
        return self.plant.contact

    def reset(self, q0, qd0):
        return self.plant.reset(q0, qd0)

    def joint_state(self, x):
        return self.plant.joint_state(x)

    def measure(self, x, t) -> Measurement:
        return self.plant.measure(x, t)

    def truth(self, x, t) -> Measurement:
        return self.plant.truth(x, t)

    def advance(self, x, u, t, dt):
        return self.plant.advance(x, u, t, dt)
