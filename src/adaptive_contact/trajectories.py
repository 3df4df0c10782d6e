"""Reference trajectories: value, first and second time derivative at t.

A trajectory's ``at(t)`` returns ``(y, y_dot, y_ddot)``; y is a float for a force reference
f_d(t) (N) and an (m,) array for a position reference p_d(t) (m). All are immutable.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ScenarioError


def _arr(v):
    a = np.asarray(v, dtype=float)
    return a if a.ndim else float(a)


@dataclass(frozen=True)
class Constant:
    value: float | np.ndarray

    def at(self, t: float):
        v = _arr(self.value)
        z = v * 0.0
        return v, z, z


@dataclass(frozen=True)
class Sinusoid:
    """y = offset + amplitude * sin(omega t + phase); omega in rad/s, phase in rad.

    The paper's f_d = 9 + 3 cos t is Sinusoid(9, 3, 1, pi/2).
    """

    offset: float | np.ndarray
    amplitude: float | np.ndarray
    omega: float = 1.0
    phase: float | np.ndarray = 0.0

    def at(self, t: float):
        a = _arr(self.amplitude)
        arg = self.omega * t + _arr(self.phase)
        s, c = np.sin(arg), np.cos(arg)
        return _arr(self.offset) + a * s, a * self.omega * c, -a * self.omega**2 * s


@dataclass(frozen=True)
class MinimumJerk:
    """Smooth transition from ``start`` to ``end`` over [t0, t0 + duration]:
    y = start + (end - start)(10 s^3 - 15 s^4 + 6 s^5), s = (t - t0)/duration, held outside."""

    start: float | np.ndarray
    end: float | np.ndarray
    duration: float
    t0: float = 0.0

    def __post_init__(self):
        if not self.duration > 0:
            raise ScenarioError(f"minimum-jerk duration must be > 0 s, got {self.duration}")

    def at(self, t: float):
        T = self.duration
        s = min(max((t - self.t0) / T, 0.0), 1.0)
        d = _arr(self.end) - _arr(self.start)
        inside = 0.0 < s < 1.0
        y = _arr(self.start) + d * (10 * s**3 - 15 * s**4 + 6 * s**5)
        yd = d * (30 * s**2 - 60 * s**3 + 30 * s**4) / T * inside
        ydd = d * (60 * s - 180 * s**2 + 120 * s**3) / T**2 * inside
        return y, yd, ydd


@dataclass(frozen=True)
class PiecewiseLinear:
    """Straight lines through the knots (``times`` (K,) s, strictly increasing; ``values`` K
    values or (K, m) vectors), held at the first and last value outside them. The rate is the
    segment's slope (it jumps at the knots) and the second derivative is zero: a reference the
    controller's feed-forward sees as a sequence of constant rates."""

    times: tuple
    values: tuple

    def __post_init__(self):
        t = np.asarray(self.times, dtype=float)
        if t.ndim != 1 or t.size < 2 or not np.all(np.isfinite(t)):
            raise ScenarioError(f"piecewise-linear times must be 2 or more finite numbers, got {self.times}")
        if not np.all(np.diff(t) >= 1e-6):
            raise ScenarioError(
                f"piecewise-linear times must increase strictly, by 1e-6 s at least, got {list(t)}"
            )
        if len(self.values) != t.size:
            raise ScenarioError(f"piecewise-linear reference: {t.size} times but {len(self.values)} values")

    def at(self, t: float):
        knots = np.asarray(self.times, dtype=float)
        vals = np.asarray(self.values, dtype=float)
        zero = vals[0] * 0.0
        if t <= knots[0] or t >= knots[-1]:
            y = vals[0] if t <= knots[0] else vals[-1]
            return _arr(y), _arr(zero), _arr(zero)
        i = int(np.searchsorted(knots, t, side="right")) - 1
        slope = (vals[i + 1] - vals[i]) / (knots[i + 1] - knots[i])
        return _arr(vals[i] + slope * (t - knots[i])), _arr(slope), _arr(zero)


@dataclass(frozen=True)
class Sum:
    """Sum of trajectories, e.g. a minimum-jerk ramp plus a sinusoid."""

    parts: tuple

    def at(self, t: float):
        vals = [p.at(t) for p in self.parts]
        return tuple(sum(v[i] for v in vals) for i in range(3))


@dataclass(frozen=True)
class Stacked:
    """Trajectories one after the other in one vector: e.g. a 3-D position and the posture of
    a redundant arm's extra joints."""

    parts: tuple

    def at(self, t: float):
        vals = [p.at(t) for p in self.parts]
        return tuple(np.concatenate([np.atleast_1d(v[i]) for v in vals]) for i in range(3))


def values(trajectory, t) -> np.ndarray:
    """y of ``trajectory`` at every time of the 1-D array t, as one array (T,) or (T, m): numpy
    over all the times at once for the kinds of this module (within round-off of ``at(t)[0]``
    at each: the same formulas, evaluated on arrays), ``at`` time by time for any other object
    with an ``at`` method."""
    t = np.asarray(t, dtype=float)
    kind = type(trajectory)
    if kind is Constant:
        v = _arr(trajectory.value)
        return np.broadcast_to(v, t.shape + np.shape(v)).astype(float)
    if kind is Sinusoid:
        parts = (trajectory.offset, trajectory.amplitude, trajectory.phase)
        o, a, p = (np.asarray(x, dtype=float) for x in parts)
        tt = t[:, None] if max(o.ndim, a.ndim, p.ndim) else t
        return o + a * np.sin(trajectory.omega * tt + p)
    if kind is MinimumJerk:
        start, end = np.asarray(trajectory.start, dtype=float), np.asarray(trajectory.end, dtype=float)
        s = np.clip((t - trajectory.t0) / trajectory.duration, 0.0, 1.0)
        if max(start.ndim, end.ndim):
            s = s[:, None]
        return start + (end - start) * (10 * s**3 - 15 * s**4 + 6 * s**5)
    if kind is PiecewiseLinear:
        knots, vals = np.asarray(trajectory.times, dtype=float), np.asarray(trajectory.values, dtype=float)
        if vals.ndim == 1:
            return np.interp(t, knots, vals)
        return np.stack([np.interp(t, knots, vals[:, j]) for j in range(vals.shape[1])], axis=1)
    if kind is Sum:
        return sum(values(p, t) for p in trajectory.parts)
    if kind is Stacked:
        parts = [values(p, t) for p in trajectory.parts]
        return np.concatenate([x.reshape(t.size, -1) for x in parts], axis=1)
    return np.array([trajectory.at(float(ti))[0] for ti in t], dtype=float)


@dataclass(frozen=True)
class References:
    """Desired force magnitude f_d(t) and rigid-tip position p_d(t) together."""

    force: object
    position: object

    def at(self, t: float) -> Reference:
        fd, fd_dot, fd_ddot = self.force.at(t)
        pd, pd_dot, pd_ddot = self.position.at(t)
        return Reference(
            float(fd),
            float(fd_dot),
            float(fd_ddot),
            np.atleast_1d(pd).astype(float),
            np.atleast_1d(pd_dot).astype(float),
            np.atleast_1d(pd_ddot).astype(float),
        )


@dataclass(frozen=True)
class Reference:
    """References evaluated at one time: f_d, f_d', f_d'' (N, N/s, N/s^2); p_d, p_d', p_d''."""

    fd: float
    fd_dot: float
    fd_ddot: float
    pd: np.ndarray
    pd_dot: np.ndarray
    pd_ddot: np.ndarray
