"""Analytic plant: eq (3), M qdd + C qd + g + J^T n f = u, with the true contact model."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..contact import ContactModel
from ..controller import Measurement
from ..robots.base import RobotModel


@dataclass(frozen=True)
class AnalyticPlant:
    """The robot's rigid-body model pressed on the true surface. State x = [q, qd].

    ``substeps`` RK4 steps integrate each sampled-data period (default one per period).
    """

    robot: RobotModel
    contact: ContactModel
    substeps: int = 1
    ideal = True  # measure() is the truth, advance() applies u as given
    _aba: bool = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        fd = hasattr(self.robot, "forward_dynamics") and hasattr(self.robot, "tip_point_jacobian")
        object.__setattr__(self, "_aba", fd)

    @property
    def n_joints(self) -> int:
        return self.robot.n_joints

    def reset(self, q0, qd0):
        return np.concatenate([np.asarray(q0, float), np.asarray(qd0, float)])

    def joint_state(self, x):
        n = self.n_joints
        return x[:n], x[n : 2 * n]

    def measure(self, x, t):
        q, qd = self.joint_state(x)
        p = self.robot.fk(q)
        return Measurement(t, q.copy(), qd.copy(), self.contact.force(p, t))

    def truth(self, x, t):
        """The true joint state and contact force: what ``measure`` returns, for this plant."""
        return self.measure(x, t)

    def contact_wrench(self, q, t):
        """Generalised contact force J^T n f (n,) and f, at joint positions q."""
        M, C, g, p, J, _ = self.robot.terms(q, np.zeros_like(q))
        s = self.contact.surface_at(t)
        f = self.contact.force(p, t)
        n = np.zeros(p.size)
        n[: s.normal.size] = s.normal
        return J.T @ n * f, f

    def derivative(self, x, u, t):
        """x_dot = [qd, qdd] with qdd from eq (3); by the robot's own forward dynamics (a URDF
        arm's ``aba``) where it has them, else M^-1 (u - C qd - g - J^T n f)."""
        q, qd = self.joint_state(x)
        s = self.contact.surface_at(t)
        if self._aba:
            p, J = self.robot.tip_point_jacobian(q)
        else:
            M, C, g, p, J, _ = self.robot.terms(q, qd)
        d = s.normal.size
        dx = self.contact.radius - s.normal @ (s.point - p[:d])
        f = self.contact.force_of_deformation(dx, t)
        contact = J[:d].T @ s.normal * f  # J^T n f with n = [n_s; 0]
        if self._aba:
            qdd = self.robot.forward_dynamics(q, qd, u - contact)
        else:
            qdd = np.linalg.solve(M, u - C @ qd - g - contact)
        return np.concatenate([qd, qdd])

    def advance(self, x, u, t, dt):
        """Classic RK4 over dt with u held constant (zero-order hold)."""
        h = dt / self.substeps
        for i in range(self.substeps):
            ti = t + i * h
            k1 = self.derivative(x, u, ti)
            k2 = self.derivative(x + 0.5 * h * k1, u, ti + 0.5 * h)
            k3 = self.derivative(x + 0.5 * h * k2, u, ti + 0.5 * h)
            k4 = self.derivative(x + h * k3, u, ti + h)
            x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        return x
