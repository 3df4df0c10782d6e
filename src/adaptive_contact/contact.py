"""Contact of a soft hemispherical fingertip with a rigid flat surface (paper Section II).

Deformation, eq. (2): dx = r - n_s^T (p_s - p_t), with n_s the unit inward normal.
Force magnitude: f = k_s dx^mu for dx > 0, else 0 (mu = 1 linear; any mu > 0, Remark 2).

A :class:`ContactModel` is the *true* environment the plant simulates. It may change in time
through :class:`SurfaceShift`, :class:`SurfaceRotation` and :class:`StiffnessChange` events;
the controller never sees it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import ScenarioError


def _rotation(axis: np.ndarray | None, angle: float, d: int) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    if d == 2:
        return np.array([[c, -s], [s, c]])
    k = np.asarray(axis, dtype=float)
    k = k / np.linalg.norm(k)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * K @ K


@dataclass(frozen=True)
class FlatSurface:
    """A plane (d = 3) or a line (d = 2): unit inward ``normal`` n_s and a ``point`` p_s on it."""

    normal: np.ndarray
    point: np.ndarray

    def __post_init__(self):
        n = np.asarray(self.normal, dtype=float)
        norm = np.linalg.norm(n)
        if not np.isfinite(norm) or norm == 0:
            raise ScenarioError(f"surface normal must be a non-zero vector, got {n.tolist()}")
        p = np.asarray(self.point, dtype=float)
        if p.shape != n.shape:
            raise ScenarioError(f"surface point has {p.size} components but the normal has {n.size}")
        object.__setattr__(self, "normal", n / norm)
        object.__setattr__(self, "point", p)

    @property
    def offset(self) -> float:
        """theta_1 = n_s^T p_s, the surface distance along its normal (m)."""
        return float(self.normal @ self.point)


@dataclass(frozen=True)
class SurfaceShift:
    """The surface moves ``distance`` m along its inward normal (away from the finger for
    distance > 0) during [start, start + duration), then returns."""

    start: float
    duration: float
    distance: float


@dataclass(frozen=True)
class SurfaceRotation:
    """The surface turns at ``rate`` rad/s about ``pivot`` (default: its point) during
    [start, start + duration), then stays turned. ``axis`` is needed for 3-D surfaces."""

    start: float
    duration: float
    rate: float
    pivot: np.ndarray | None = None
    axis: np.ndarray | None = None


@dataclass(frozen=True)
class StiffnessChange:
    """From ``time`` on, k_s takes the value ``stiffness`` (N/m^mu)."""

    time: float
    stiffness: float


@dataclass(frozen=True)
class ContactModel:
    """Fingertip radius r (m), surface, and force law f = k_s dx^mu, possibly time-varying."""

    surface: FlatSurface
    radius: float
    stiffness: float
    exponent: float = 1.0
    events: tuple = field(default=())

    def __post_init__(self):
        if not self.radius > 0:
            raise ScenarioError(f"fingertip radius must be > 0 m, got {self.radius}")
        if not self.stiffness > 0:
            raise ScenarioError(f"contact stiffness must be > 0, got {self.stiffness}")
        if not self.exponent > 0:
            raise ScenarioError(f"contact exponent mu must be > 0, got {self.exponent}")

    @property
    def dim(self) -> int:
        return self.surface.normal.size

    @property
    def time_varying(self) -> bool:
        return bool(self.events)

    def surface_at(self, t: float) -> FlatSurface:
        """The true surface at time t (s)."""
        n, p = self.surface.normal, self.surface.point
        for ev in self.events:
            if isinstance(ev, SurfaceRotation) and t > ev.start:
                angle = ev.rate * (min(t, ev.start + ev.duration) - ev.start)
                R = _rotation(ev.axis, angle, n.size)
                pivot = p if ev.pivot is None else np.asarray(ev.pivot, dtype=float)
                n, p = R @ n, pivot + R @ (p - pivot)
        for ev in self.events:
            if isinstance(ev, SurfaceShift) and ev.start <= t < ev.start + ev.duration:
                p = p + ev.distance * n
        if n is self.surface.normal and p is self.surface.point:
            return self.surface
        return FlatSurface(n, p)

    def stiffness_at(self, t: float) -> float:
        k = self.stiffness
        for ev in self.events:
            if isinstance(ev, StiffnessChange) and t >= ev.time:
                k = ev.stiffness
        return k

    def deformation(self, p_t, t: float = 0.0) -> float:
        """Eq. (2): dx = r - n_s^T (p_s - p_t), m. ``p_t``: (d,) rigid-tip position."""
        s = self.surface_at(t)
        return float(self.radius - s.normal @ (s.point - np.asarray(p_t)[: s.normal.size]))

    def force(self, p_t, t: float = 0.0) -> float:
        """Force magnitude f (N) at rigid-tip position p_t."""
        return self.force_of_deformation(self.deformation(p_t, t), t)

    def force_of_deformation(self, dx: float, t: float = 0.0) -> float:
        return self.stiffness_at(t) * dx**self.exponent if dx > 0 else 0.0

    def deformation_for_force(self, f: float, t: float = 0.0) -> float:
        """Inverse of the force law: dx giving force f > 0."""
        return (f / self.stiffness_at(t)) ** (1.0 / self.exponent)

    def potential(self, dx: float, t: float = 0.0) -> float:
        """P(dx) = integral_0^dx f, so that dP/d(dx) = f (J)."""
        mu = self.exponent
        return self.stiffness_at(t) * max(dx, 0.0) ** (mu + 1) / (mu + 1)

    def theta(self, t: float = 0.0) -> np.ndarray:
        """True parameters [theta_0, theta_1] = [k_s^(-1/mu), n_s^T p_s]."""
        return np.array([self.stiffness_at(t) ** (-1.0 / self.exponent), self.surface_at(t).offset])
