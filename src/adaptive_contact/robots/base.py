"""The robot-model interface every plant and controller relies on."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


def effort_limit(robot) -> dict:
    """``{"effort_limit": [...]}`` for a robot whose model states its joints' effort limits (a
    URDF's), else empty: a run's meta carries it, and the figures draw it beside the torques."""
    limits = getattr(robot, "effort_limit", None)
    return {} if limits is None else {"effort_limit": [float(v) for v in limits]}


def fk_many(robot, Q) -> np.ndarray:
    """The rigid-tip coordinates p (T, m) at the joint positions Q (T, n): the robot's own
    vectorised ``fk_many`` where it has one, else one ``fk`` per row."""
    Q = np.asarray(Q, dtype=float)
    own = getattr(robot, "fk_many", None)
    if own is not None:
        return own(Q)
    return np.array([robot.fk(q) for q in Q], dtype=float).reshape(Q.shape[0], robot.task_dim)


@runtime_checkable
class RobotModel(Protocol):
    """An immutable rigid-body description. State (q, qd) travels as arguments.

    Dimensions: ``n_joints`` = n, ``task_dim`` = m (length of the rigid-tip coordinates p),
    ``position_dim`` = d (the first d entries of p are the tip position; the generalised normal
    is n = [n_s; 0] with n_s in R^d). Planar arm: m = d = 2. Cartesian robot: m = d = 3.
    A 6-D pose model has m = 6, d = 3.
    """

    n_joints: int
    task_dim: int
    position_dim: int

    def terms(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, ...]:
        """(M, C, g, p, J, Jdot) at (q, qd), see :mod:`adaptive_contact.robots.kernels`."""
        ...

    def mass_matrix(self, q: np.ndarray) -> np.ndarray: ...
    def coriolis(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray: ...
    def gravity(self, q: np.ndarray) -> np.ndarray: ...
    def fk(self, q: np.ndarray) -> np.ndarray: ...
    def jacobian(self, q: np.ndarray) -> np.ndarray: ...
    def jacobian_dot(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray: ...
    def jdot_qdot(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray: ...


class KernelRobot:
    """Shared methods of robots whose terms come from one kernel ``self._kernel(params, q, qd)``."""

    _kernel = None  # set by subclasses
    params: np.ndarray

    def terms(self, q, qd):
        q = np.asarray(q, dtype=float)
        qd = np.asarray(qd, dtype=float)
        return type(self)._kernel(self.params, q, qd)

    def mass_matrix(self, q):
        return self.terms(q, np.zeros(self.n_joints))[0]

    def coriolis(self, q, qd):
        return self.terms(q, qd)[1]

    def gravity(self, q):
        return self.terms(q, np.zeros(self.n_joints))[2]

    def fk(self, q):
        return self.terms(q, np.zeros(self.n_joints))[3]

    def jacobian(self, q):
        return self.terms(q, np.zeros(self.n_joints))[4]

    def jacobian_dot(self, q, qd):
        return self.terms(q, qd)[5]

    def jdot_qdot(self, q, qd):
        return self.jacobian_dot(q, qd) @ np.asarray(qd, dtype=float)

    def kinetic_energy(self, q, qd):
        qd = np.asarray(qd, dtype=float)
        return 0.5 * qd @ self.mass_matrix(q) @ qd
