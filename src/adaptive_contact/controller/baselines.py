"""The classic force controllers, behind the same controller protocol as the adaptive one.

Each sees what the adaptive controller sees: the joint state (q, qd) and the force magnitude f.
They assume a surface normal n_c (unit, d components): the initial estimate n_hat(0), or for the
oracle variant of the hybrid controller the true normal at t = 0. The Cartesian command F (N in
the task's position axes) maps to joint torques through the Jacobian's position rows, with
gravity compensation and joint damping:

    u = J_p^T F + g(q) - D qd.

With p_d the along-surface reference, e_p = p_d - p, e_f = f_d - f and its integral
E = int e_f dt (kept in the state's ``delta_F`` slot as -E, the same sign convention as the
adaptive law's delta_F = int (f - f_d)):

* ``hybrid`` (Raibert and Craig 1981): a selection of the two subspaces by n_c,
  F = S [k_p e_p + k_d (pd' - p')] + n_c [f_d + k_fp e_f + k_fi E] - k_dn n_c (n_c^T p'),
  S = I - n_c n_c^T.
* ``parallel`` (Chiaverini and Sciavicco 1993): no selection, the force loop's integral
  action dominates the position loop along the normal,
  F = k_p e_p + k_d (pd' - p') + n_c [f_d + k_fp e_f + k_fi E].
* ``impedance`` with force tracking (after Seraji and Colbaugh 1997): a spring-damper to a
  reference pushed into the surface along n_c by f_d / k_p and by the force error's integral,
  F = k_p (p_d + n_c (f_d / k_p + k_fi E / k_p) - p) + k_d (pd' - p').

``frozen`` is the adaptive law with its estimates held at their initial values.

None of them has the adaptive law's Lyapunov function: V and W are recorded as NaN.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import ScenarioError
from .adaptive import AdaptiveController, ControllerState, StateRates

KINDS = ("hybrid", "parallel", "impedance")


@dataclass(frozen=True)
class BaselineGains:
    """k_p (N/m) and k_d (N s/m) of the position loop, k_dn (N s/m) the hybrid controller's
    damping along the normal, k_fp (1) and k_fi (1/s) of the force loop, D (n, n) the joint
    damping."""

    k_p: float
    k_d: float
    k_fp: float
    k_fi: float
    D: np.ndarray
    k_dn: float = 0.0

    def __post_init__(self):
        for name in ("k_p", "k_d", "k_fp", "k_fi", "k_dn"):
            if not getattr(self, name) >= 0:
                raise ScenarioError(f"baseline gain {name} must be >= 0, got {getattr(self, name)}")
        if not self.k_p > 0:
            raise ScenarioError(f"baseline gain k_p must be > 0, got {self.k_p}")
        D = np.atleast_1d(np.asarray(self.D, dtype=float))
        object.__setattr__(self, "D", np.diag(D) if D.ndim == 1 else D)


@dataclass(frozen=True)
class BaselineController:
    """One of :data:`KINDS` on ``model`` with the assumed normal ``normal`` (d,)."""

    kind: str
    model: object
    gains: BaselineGains
    normal: np.ndarray
    radius: float
    mu: float = 1.0
    continuous = True
    has_lyapunov = False
    _n: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ScenarioError(f"unknown baseline controller {self.kind!r}; one of {', '.join(KINDS)}")
        n = np.asarray(self.normal, dtype=float)
        if n.shape != (self.model.position_dim,) or not np.linalg.norm(n) > 0:
            raise ScenarioError(
                f"the baseline's normal needs {self.model.position_dim} components, not all 0"
            )
        object.__setattr__(self, "_n", n / np.linalg.norm(n))
        if self.gains.D.shape != (self.model.n_joints,) * 2:
            raise ScenarioError(f"baseline joint damping D must be {self.model.n_joints} entries")

    def stiffness_limit_at(self, rate_hz: float) -> None:
        return None

    def init(self, theta_hat, n_hat, delta_F: float = 0.0) -> ControllerState:
        """The state: theta_hat as given (never changed), the assumed normal as n_hat, and the
        force-error integral in delta_F (starting at 0)."""
        th = np.asarray(theta_hat, dtype=float)
        return ControllerState(th.copy(), self._n.copy(), 0.0, self._n.copy())

    def evaluate(self, state: ControllerState, meas, ref, adapt=True):
        """Torque and state rates (only delta_F moves: f - f_d) at one instant."""
        model, g = self.model, self.gains
        M, C, grav, p, J, _ = model.terms(meas.q, meas.qd)
        d = model.position_dim
        qd = np.asarray(meas.qd, dtype=float)
        Jp, pp = J[:d], p[:d]
        v = Jp @ qd
        n = self._n
        e_p = ref.pd[:d] - pp
        e_v = ref.pd_dot[:d] - v
        e_f = ref.fd - meas.f
        E = -state.delta_F  # int (f_d - f) dt
        force = ref.fd + g.k_fp * e_f + g.k_fi * E
        if self.kind == "hybrid":
            S = np.eye(d) - np.outer(n, n)
            F = S @ (g.k_p * e_p + g.k_d * e_v) + n * force - g.k_dn * n * (n @ v)
        elif self.kind == "parallel":
            F = g.k_p * e_p + g.k_d * e_v + n * force
        else:  # impedance: the reference pushed into the surface along n
            F = g.k_p * (e_p + n * (ref.fd + g.k_fi * E) / g.k_p) + g.k_d * e_v
        u = Jp.T @ F + grav - g.D @ qd
        rates = StateRates(np.zeros(2), np.zeros(d), float(meas.f - ref.fd))
        info = {"s": np.full(model.n_joints, np.nan), "p": p, "jac_measure": np.nan, "g": grav}
        return u, rates, info

    def step(self, state: ControllerState, meas, ref, dt: float, adapt=True):
        u, rates, info = self.evaluate(state, meas, ref)
        return u, replace(state, delta_F=float(state.delta_F + dt * rates.delta_F)), info


@dataclass(frozen=True)
class FrozenController:
    """The adaptive law with adaptation switched off: the estimates stay at their initial values
    (Gamma = 0, Gamma_n = 0, and delta_F held at 0)."""

    adaptive: AdaptiveController
    continuous = True
    has_lyapunov = True

    @property
    def model(self):
        return self.adaptive.model

    @property
    def gains(self):
        return self.adaptive.gains

    @property
    def mu(self):
        return self.adaptive.mu

    @property
    def radius(self):
        return self.adaptive.radius

    def stiffness_limit_at(self, rate_hz: float) -> None:
        return None

    def init(self, theta_hat, n_hat, delta_F: float = 0.0) -> ControllerState:
        return self.adaptive.init(theta_hat, n_hat, delta_F)

    def evaluate(self, state, meas, ref, adapt=True):
        return self.adaptive.evaluate(state, meas, ref, adapt=False)

    def step(self, state, meas, ref, dt: float, adapt=True):
        return self.adaptive.step(state, meas, ref, dt, adapt=False)
