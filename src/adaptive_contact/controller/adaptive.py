"""Readable controller object: explicit state, pure step (``init`` / ``rates`` / ``step``)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import ScenarioError, SingularityError
from ..robots.base import RobotModel
from ..trajectories import Reference
from . import law

#: The time series' status code of a step at which damped least squares acted (the codes of
#: :data:`.safety.STATUS_NAMES`).
DAMPED = 6


_COMPILED_STEP = []


def compiled_law_step():
    """:func:`.law.law_step_into` compiled by numba (cached on disk; compiled on first use for
    each argument layout). Inlining the kernels makes numba's pedantic IR checks warn
    (NumbaIRAssumptionWarning, numba's own category); the result is pinned to the plain-Python
    law by the tests, so that category is silenced."""
    if not _COMPILED_STEP:
        import warnings

        from numba import njit
        from numba.core.errors import NumbaIRAssumptionWarning

        warnings.filterwarnings("ignore", category=NumbaIRAssumptionWarning)
        _COMPILED_STEP.append(njit(cache=True)(law.law_step_into))
    return _COMPILED_STEP[0]


def singular_reason(t: float, q, jm: float | None = None) -> str:
    """The one line of a run stopped at a singular Jacobian (every engine says it so)."""
    measure = "" if jm is None else f" (|det J|/prod||J_i|| = {jm:.2e} < {law.SINGULARITY_TOL})"
    return (
        f"rigid-tip Jacobian is singular at t = {t:.4f} s, q = {np.round(q, 4).tolist()}{measure}; "
        "keep the arm away from stretched or folded poses, or set [controller] damping > 0 for "
        "damped least squares"
    )


@dataclass(frozen=True)
class Measurement:
    """What a real robot gives the controller at time t: q, qd (rad, rad/s; m, m/s for
    prismatic joints) and the force-sensor magnitude f (N)."""

    t: float
    q: np.ndarray
    qd: np.ndarray
    f: float


@dataclass(frozen=True)
class Gains:
    """Gains of eqs (8), (22), (25), (26), (27). D is (n, n); Gamma (2,); Gamma_n (d,).

    For the joint rates of eqs (19), (21) (:func:`.law.adaptive_law_into`): ``damping`` rho (m)
    of damped least squares near a singularity (0: a singular Jacobian stops the run);
    ``weights`` w (n,, default 1) of the weighted pseudo-inverse of a redundant arm (a joint
    with a larger weight moves more); ``null_gain`` k0 (1/s) of its null-space posture rate
    z = -k0 (q - q_rest)."""

    alpha: float
    beta: float
    gamma: float
    k_f: float
    D: np.ndarray
    Gamma: np.ndarray
    Gamma_n: np.ndarray
    epsilon: float = 0.5
    damping: float = 0.0
    weights: np.ndarray | None = None
    null_gain: float = 1.0

    def __post_init__(self):
        for name in ("alpha", "beta"):
            if not getattr(self, name) > 0:
                raise ScenarioError(f"gain {name} must be > 0, got {getattr(self, name)}")
        for name in ("gamma", "k_f"):
            if not getattr(self, name) >= 0:
                raise ScenarioError(f"gain {name} must be >= 0, got {getattr(self, name)}")
        D = np.atleast_1d(np.asarray(self.D, dtype=float))
        D = np.diag(D) if D.ndim == 1 else D
        if D.shape[0] != D.shape[1] or np.any(np.linalg.eigvalsh(0.5 * (D + D.T)) <= 0):
            raise ScenarioError(f"gain D must be positive definite, got {D.tolist()}")
        object.__setattr__(self, "D", D)
        for name in ("Gamma", "Gamma_n"):
            v = np.atleast_1d(np.asarray(getattr(self, name), dtype=float))
            if np.any(v <= 0):
                raise ScenarioError(f"gain {name} entries must be > 0, got {v.tolist()}")
            object.__setattr__(self, name, v)
        if self.Gamma.size != 2:
            raise ScenarioError(f"gain Gamma needs 2 entries, got {self.Gamma.size}")
        if not 0 < self.epsilon:
            raise ScenarioError(f"epsilon must be > 0, got {self.epsilon}")
        if not (self.damping >= 0 and self.null_gain >= 0):
            raise ScenarioError(
                f"damping and null_gain must be >= 0, got {self.damping} and {self.null_gain}"
            )
        if self.weights is not None:
            w = np.atleast_1d(np.asarray(self.weights, dtype=float))
            if np.any(~(w > 0)):
                raise ScenarioError(f"joint weights must be > 0, got {w.tolist()}")
            object.__setattr__(self, "weights", w)


@dataclass(frozen=True)
class ControllerState:
    """Estimates carried from step to step: theta_hat = [theta0_hat, theta1_hat] (m/N^(1/mu), m),
    n_hat (d,) surface-normal estimate, delta_F (N s) force-error integral, and n0 = n_hat(0)
    which fixes the set S of eq (27)."""

    theta_hat: np.ndarray
    n_hat: np.ndarray
    delta_F: float
    n0: np.ndarray

    def as_vector(self) -> np.ndarray:
        return np.concatenate([self.theta_hat, self.n_hat, [self.delta_F]])

    def from_vector(self, x: np.ndarray) -> ControllerState:
        d = self.n_hat.size
        return replace(self, theta_hat=x[:2].copy(), n_hat=x[2 : 2 + d].copy(), delta_F=float(x[2 + d]))


@dataclass(frozen=True)
class StateRates:
    theta_hat: np.ndarray
    n_hat: np.ndarray
    delta_F: float

    def as_vector(self) -> np.ndarray:
        return np.concatenate([self.theta_hat, self.n_hat, [self.delta_F]])


@dataclass(frozen=True)
class AdaptiveController:
    """The adaptive force/position controller of Karayiannidis & Doulgeri, any task dimension.

    ``model`` is the controller's own model of the robot (eq 22 is model based); ``radius`` the
    fingertip radius r (m); ``mu`` the exponent of the assumed force law (Remark 2); ``rest``
    the posture (n,) a redundant arm's null-space motion returns to (None: no null-space motion).
    ``compiled``: run the law's kernels compiled by numba (the same source, :func:`compiled_law_step`)
    instead of as plain Python; the results agree to round-off.
    """

    model: RobotModel
    gains: Gains
    radius: float
    mu: float = 1.0
    rest: np.ndarray | None = None
    compiled: bool = False
    _gvec: np.ndarray = field(init=False, repr=False)
    _weights: np.ndarray = field(init=False, repr=False)
    _fixed_resolution: tuple = field(init=False, repr=False)
    _dims: tuple = field(init=False, repr=False)
    _null_motion: bool = field(init=False, repr=False)
    _work_shape: tuple = field(init=False, repr=False)
    continuous = True  # evaluate() gives the rates of continuous time

    def __post_init__(self):
        if self.gains.D.shape != (self.model.n_joints, self.model.n_joints):
            raise ScenarioError(
                f"gain D must be {self.model.n_joints}x{self.model.n_joints} for this robot, "
                f"got shape {self.gains.D.shape}"
            )
        if self.gains.Gamma_n.size != self.model.position_dim:
            raise ScenarioError(
                f"gain Gamma_n needs {self.model.position_dim} entries, got {self.gains.Gamma_n.size}"
            )
        n, m = self.model.n_joints, self.model.task_dim
        if n < m:
            raise ScenarioError(
                f"the arm has {n} driven joints for {m} task coordinates: it cannot serve this "
                "task; drive more joints or drop task axes"
            )
        w = self.gains.weights
        if w is not None and w.size != n:
            raise ScenarioError(f"joint weights need {n} entries, one per driven joint, got {w.size}")
        object.__setattr__(self, "_weights", np.ones(n) if w is None else w)
        object.__setattr__(self, "_dims", (n, m, self.model.position_dim))
        object.__setattr__(self, "_null_motion", n > m and self.rest is not None)
        object.__setattr__(self, "_work_shape", law.law_work_shape(n, m))
        zeros = np.zeros(n)
        object.__setattr__(
            self, "_fixed_resolution", (self._weights, zeros, zeros, float(self.gains.damping))
        )
        if self.rest is not None:
            rest = np.asarray(self.rest, dtype=float)
            if rest.shape != (n,) or not np.all(np.isfinite(rest)):
                raise ScenarioError(f"rest posture needs {n} finite joint values, got {rest.tolist()}")
            object.__setattr__(self, "rest", rest)
        g = self.gains
        gvec = np.zeros(law.N_GAINS)
        gvec[[law.ALPHA, law.BETA, law.GAMMA, law.K_F, law.EPSILON, law.MU, law.RADIUS]] = (
            g.alpha,
            g.beta,
            g.gamma,
            g.k_f,
            g.epsilon,
            self.mu,
            self.radius,
        )
        object.__setattr__(self, "_gvec", gvec)

    @property
    def redundant(self) -> bool:
        return self._dims[0] > self._dims[1]

    def resolution(self, q, qd) -> tuple:
        """(w, z, z_dot, rho) of :func:`.law.adaptive_law_into` at (q, qd): the null-space
        posture rate z = -k0 (q - rest) of a redundant arm (zero without ``rest`` or
        redundancy) and the damping rho."""
        if self._null_motion:
            k0 = self.gains.null_gain
            z = -k0 * (np.asarray(q, dtype=float) - self.rest)
            z_dot = -k0 * np.asarray(qd, dtype=float)
            return self._weights, z, z_dot, float(self.gains.damping)
        return self._fixed_resolution  # read-only to the law

    def stiffness_limit_at(self, rate_hz: float) -> None:
        """No stiffness limit is configured for the plain controller (see SupervisedController)."""
        return None

    def init(self, theta_hat, n_hat, delta_F: float = 0.0) -> ControllerState:
        """Initial state. ``n_hat`` is n_hat_s(0) and defines S; it must satisfy
        ||n_hat(0)||^2 >= epsilon (it must lie in S)."""
        n_hat = np.asarray(n_hat, dtype=float)
        theta_hat = np.asarray(theta_hat, dtype=float)
        if n_hat.shape != (self.model.position_dim,):
            raise ScenarioError(
                f"initial normal estimate needs {self.model.position_dim} components, got {n_hat.size}"
            )
        nn = float(n_hat @ n_hat)
        if nn == 0 or not np.isfinite(nn):
            raise ScenarioError(
                f"initial normal estimate must be a non-zero finite vector, got {n_hat.tolist()}"
            )
        if nn < self.gains.epsilon:
            raise ScenarioError(
                f"initial normal estimate {n_hat.tolist()} lies outside S: "
                f"||n_hat(0)||^2 = {nn:.4g} < epsilon = {self.gains.epsilon}; "
                "lower epsilon or scale the estimate"
            )
        if theta_hat.shape != (2,) or not theta_hat[0] > 0:
            raise ScenarioError(f"initial theta_hat must be [theta0 > 0, theta1], got {theta_hat.tolist()}")
        return ControllerState(theta_hat.copy(), n_hat.copy(), float(delta_F), n_hat.copy())

    def _law(self, state: ControllerState, meas: Measurement, ref: Reference, adapt: bool, dt: float):
        """:func:`.law.law_step_into` at this measurement (compiled when ``compiled``): the law's
        outputs, and the estimates after a step of dt (dt = 0: none)."""
        terms = self.model.terms(meas.q, meas.qd)
        n, m, d = self._dims
        out = (np.empty(n), np.empty(2), np.empty(d), np.empty(n), np.empty(m), np.empty(m))
        nxt = (np.empty(2), np.empty(d))
        g_ = self.gains
        fn = compiled_law_step() if self.compiled else law.law_step_into
        dF_dot, jm, dF_next = fn(
            out,
            np.empty(self._work_shape),
            terms,
            np.asarray(meas.qd, dtype=float),
            float(meas.f),
            (float(ref.fd), float(ref.fd_dot), float(ref.fd_ddot), ref.pd, ref.pd_dot, ref.pd_ddot),
            (state.theta_hat, state.n_hat, float(state.delta_F)),
            state.n0,
            self._gvec,
            g_.D,
            g_.Gamma,
            g_.Gamma_n,
            1.0 if adapt else 0.0,
            self.resolution(meas.q, meas.qd),
            float(dt),
            nxt,
        )
        if jm < law.SINGULARITY_TOL and self.gains.damping == 0:
            raise SingularityError(singular_reason(meas.t, meas.q, jm))
        u, th_dot, n_dot, s, pr_dot, pr_ddot = out
        info = {"s": s, "p_r_dot": pr_dot, "p_r_ddot": pr_ddot, "jac_measure": jm, "p": terms[3]}
        if law.damping_at(jm, self.gains.damping) > 0.0:  # damped least squares acted
            info["status"] = DAMPED
        return u, (th_dot, n_dot, dF_dot), info, (nxt[0], nxt[1], dF_next)

    def evaluate(self, state: ControllerState, meas: Measurement, ref: Reference, adapt=True):
        """Torque and estimate rates at one instant: (u, StateRates, info dict).

        info holds s (n,), p_r_dot, p_r_ddot (m,), and jac_measure, and status = DAMPED where
        damped least squares acted. Raises SingularityError at a singular Jacobian when the
        damping is 0.
        """
        u, rates, info, _ = self._law(state, meas, ref, adapt, 0.0)
        return u, StateRates(*rates), info

    def step(self, state: ControllerState, meas: Measurement, ref: Reference, dt: float, adapt=True):
        """One sampled-data step: (u, next state, info). The torque is held for dt seconds; the
        estimates advance by forward Euler and return onto S (:func:`.law.euler_update_into`)."""
        if not dt > 0:
            raise ScenarioError(f"the controller's step needs a period dt > 0, got {dt}")
        u, _, info, (th, n_new, dF) = self._law(state, meas, ref, adapt, dt)
        return u, ControllerState(th, n_new, float(dF), state.n0), info
