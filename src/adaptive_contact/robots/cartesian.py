"""Cartesian robot: prismatic axes along the base axes, constant M and J = I."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import ScenarioError
from .base import KernelRobot
from .kernels import cartesian_terms


@dataclass(frozen=True, eq=False)
class CartesianRobot(KernelRobot):
    """n prismatic axes (n = 2 or 3); ``masses[i]`` is the mass moved by axis i (kg).

    Gravity g0 acts along -z (n = 3) or -y (n = 2). The tip is at ``offset + q``.
    """

    masses: tuple[float, ...] = (2.0, 1.5, 1.0)
    g0: float = 9.81
    offset: tuple[float, ...] | None = None
    params: np.ndarray = field(init=False, repr=False)
    _kernel = staticmethod(cartesian_terms)

    def __post_init__(self):
        masses = [float(v) for v in self.masses]
        if len(masses) not in (2, 3):
            raise ScenarioError(f"a Cartesian robot has 2 or 3 axes, got {len(masses)} masses")
        if min(masses) <= 0:
            raise ScenarioError(f"robot masses must be > 0, got {masses}")
        offset = [0.0] * len(masses) if self.offset is None else [float(v) for v in self.offset]
        if len(offset) != len(masses):
            raise ScenarioError(f"robot offset needs {len(masses)} entries, got {len(offset)}")
        p = np.array([*masses, self.g0, *offset])
        p.setflags(write=False)
        object.__setattr__(self, "params", p)

    @property
    def n_joints(self) -> int:
        return len(self.masses)

    task_dim = n_joints
    position_dim = n_joints

    def fk_many(self, Q) -> np.ndarray:
        """The tip positions (T, n) at the joint positions Q (T, n): offset + q per row."""
        return np.asarray(Q, dtype=float) + self.params[len(self.masses) + 1 :]

    def inverse_kinematics(self, p_t, elbow: str | None = None) -> np.ndarray:
        return np.asarray(p_t, dtype=float) - self.params[len(self.masses) + 1 :]
