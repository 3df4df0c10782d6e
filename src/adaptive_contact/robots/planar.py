"""Planar two-link arm of the paper's Section IV."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import ScenarioError
from .base import KernelRobot
from .kernels import planar2_terms, planar2_terms_cs


@dataclass(frozen=True, eq=False)
class PlanarTwoLink(KernelRobot):
    """Two revolute joints in a vertical plane; gravity along -y of the base frame.

    Defaults are the paper's: l = (0.3, 0.2) m, m = (0.8, 0.6) kg, uniform rods
    (centre of mass at mid-link, I_i = m_i l_i^2 / 12 about it), g0 = 9.81 m/s^2.
    Joint angles: q1 from the base x axis, q2 relative to link 1 (rad).
    """

    link_lengths: tuple[float, float] = (0.3, 0.2)
    masses: tuple[float, float] = (0.8, 0.6)
    com_distances: tuple[float, float] | None = None
    inertias: tuple[float, float] | None = None
    g0: float = 9.81
    base: tuple[float, float] = (0.0, 0.0)
    params: np.ndarray = field(init=False, repr=False)

    n_joints = 2
    task_dim = 2
    position_dim = 2
    _kernel = staticmethod(planar2_terms)

    def __post_init__(self):
        l1, l2 = (float(v) for v in self.link_lengths)
        m1, m2 = (float(v) for v in self.masses)
        lc = self.com_distances or (l1 / 2, l2 / 2)
        inertia = self.inertias or (m1 * l1**2 / 12, m2 * l2**2 / 12)
        for name, vals in (("link_lengths", (l1, l2)), ("masses", (m1, m2))):
            if min(vals) <= 0:
                raise ScenarioError(f"robot {name} must be > 0, got {list(vals)}")
        if min(inertia) < 0:
            raise ScenarioError(f"robot inertias must be >= 0, got {list(inertia)}")
        p = np.array([l1, l2, m1, m2, lc[0], lc[1], inertia[0], inertia[1], self.g0, *self.base])
        p.setflags(write=False)
        object.__setattr__(self, "params", p)

    def fk_many(self, Q) -> np.ndarray:
        """The rigid-tip positions (T, 2) at the joint positions Q (T, 2), the kernel's
        arithmetic on whole columns."""
        Q = np.asarray(Q, dtype=float)
        zero = np.zeros(Q.shape[0])
        cs = (np.cos(Q[:, 0]), np.sin(Q[:, 0]), np.cos(Q[:, 1]), np.sin(Q[:, 1]))
        terms = planar2_terms_cs(*self.params, *cs, zero, zero)
        return np.stack(terms[8:10], axis=1)

    def inverse_kinematics(self, p_t, elbow: str = "up") -> np.ndarray:
        """Joint angles placing the rigid tip at ``p_t`` (m). ``elbow='up'`` gives q2 <= 0.

        Raises ScenarioError when the point is out of reach.
        """
        l1, l2 = self.params[0], self.params[1]
        x, y = np.asarray(p_t, dtype=float) - np.asarray(self.base)
        r2 = x * x + y * y
        c2 = (r2 - l1 * l1 - l2 * l2) / (2 * l1 * l2)
        if abs(c2) > 1.0:
            reach = (abs(l1 - l2), l1 + l2)
            raise ScenarioError(
                f"rigid-tip point {np.round(p_t, 5).tolist()} is out of reach: its distance "
                f"from the base is {np.sqrt(r2):.4f} m, the arm reaches "
                f"{reach[0]:.4f}..{reach[1]:.4f} m; move the contact point or the surface"
            )
        if elbow not in ("up", "down"):
            raise ScenarioError(f"elbow must be 'up' (q2 <= 0) or 'down' (q2 >= 0), got {elbow!r}")
        s2 = np.sqrt(max(0.0, 1.0 - c2 * c2)) * (-1.0 if elbow == "up" else 1.0)
        q2 = np.arctan2(s2, c2)
        q1 = np.arctan2(y, x) - np.arctan2(l2 * s2, l1 + l2 * c2)
        return np.array([q1, q2])
