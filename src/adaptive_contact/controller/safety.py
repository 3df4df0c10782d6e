"""Defences for a real sampled loop: measurement screening, force filter, contact-loss
supervision with a bounded-speed approach and a spike-free re-engagement, torque saturation with
anti-windup of delta_F, optional leakage on theta_hat, and a fault state.

Like :mod:`.law`, the logic is written once as array kernels (``register_jitable``) shared by
the readable path (:class:`SupervisedController`) and the compiled batch path.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from numba.extending import register_jitable

from ..errors import ScenarioError
from . import law
from .adaptive import AdaptiveController, ControllerState

# Status codes recorded at every step (one per step; the highest-priority condition wins).
ADAPTING, HOLD, APPROACH, REENGAGE, SATURATED, FAULT = 0, 1, 2, 3, 4, 5
STATUS_NAMES = {ADAPTING: "adapting", HOLD: "hold_invalid", APPROACH: "approach",
                REENGAGE: "reengage", SATURATED: "saturated", FAULT: "fault"}  # fmt: skip

# Supervisor modes.
MODE_CONTACT, MODE_APPROACH, MODE_BLEND = 0.0, 1.0, 2.0

# Layout of the supervisor memory ``sup`` (then q_last (n), qd_last (n)).
(S_FFILT, S_FLAST, S_INVALID, S_VALID, S_LOST_T, S_MODE, S_ENGAGE, S_FAULT, S_INIT, S_APP_NEW,
 S_APP_REF) = range(11)  # fmt: skip
SUP_HEAD = 11

# Layout of the configuration vector ``cfg``.
(C_FILTER_HZ, C_MAX_INVALID, C_RECOVER, C_F_LOST, C_T_LOST, C_F_CONTACT, C_V_APPROACH,
 C_T_BLEND, C_ANTIWINDUP, C_LEAK, C_SUPERVISE, C_K_APPROACH) = range(12)  # fmt: skip
N_CFG = 12


@dataclass(frozen=True)
class SafetyConfig:
    """Each defence is optional. Units: Hz, N, s, m/s, 1/s.

    force_filter_hz: first-order low-pass cut-off on f (None: off).
    max_invalid: non-finite measurements in a row before a fault (the last valid value is held
    meanwhile); recover_samples: valid samples in a row that clear a fault.
    contact_lost_force / contact_lost_time: f below this force for this long means contact is
    lost: adaptation and delta_F freeze and the tip tracks a point moving along n_hat at
    approach_speed, with approach_gain (1/s) on the lag behind it (so a blocked tip presses
    harder the longer it is blocked).
    contact_force: f at or above this re-engages, blending the force law back in over
    blend_time (adaptation stays frozen until the blend ends).
    tau_max: (n,) or scalar torque limit (None: unlimited); anti_windup stops delta_F while
    saturated. leakage: sigma-modification rate pulling theta_hat back to theta_hat(0).
    stiffness_limit: the k_s above which the sampled loop at ``stiffness_limit_rate_hz`` is
    unstable (measured, see docs/robustness.md); a run reports when the controller's estimate
    1/theta0_hat^mu comes within ``stiffness_warn_fraction`` of the limit scaled to its rate
    (measured: the limit grows in proportion to the rate).
    """

    force_filter_hz: float | None = None
    max_invalid: int = 50
    recover_samples: int = 10
    supervise_contact: bool = True
    contact_lost_force: float = 0.5
    contact_lost_time: float = 0.01
    contact_force: float = 1.0
    approach_speed: float = 0.002
    approach_gain: float = 100.0
    blend_time: float = 0.05
    tau_max: float | tuple | None = None
    anti_windup: bool = True
    leakage: float = 0.0
    stiffness_limit: float | None = None
    stiffness_limit_rate_hz: float = 1000.0
    stiffness_warn_fraction: float = 0.8

    def __post_init__(self):
        checks = {"max_invalid": self.max_invalid >= 1, "recover_samples": self.recover_samples >= 1,
                  "contact_lost_force": self.contact_lost_force >= 0,
                  "contact_lost_time": self.contact_lost_time >= 0,
                  "contact_force": self.contact_force > self.contact_lost_force,
                  "approach_speed": self.approach_speed > 0, "blend_time": self.blend_time > 0,
                  "approach_gain": self.approach_gain > 0,
                  "leakage": self.leakage >= 0}  # fmt: skip
        for name, ok in checks.items():
            if not ok:
                raise ScenarioError(f"[safety] {name} is out of range, got {getattr(self, name)}"
                                    + (" (must exceed contact_lost_force)" if name == "contact_force"
                                       else ""))  # fmt: skip
        if self.force_filter_hz is not None and not self.force_filter_hz > 0:
            raise ScenarioError(f"[safety] force_filter_hz must be > 0, got {self.force_filter_hz}")

    def vector(self) -> np.ndarray:
        c = np.zeros(N_CFG)
        c[C_FILTER_HZ] = 0.0 if self.force_filter_hz is None else self.force_filter_hz
        c[C_MAX_INVALID] = self.max_invalid
        c[C_RECOVER] = self.recover_samples
        c[C_F_LOST] = self.contact_lost_force
        c[C_T_LOST] = self.contact_lost_time
        c[C_F_CONTACT] = self.contact_force
        c[C_V_APPROACH] = self.approach_speed
        c[C_T_BLEND] = self.blend_time
        c[C_ANTIWINDUP] = 1.0 if self.anti_windup else 0.0
        c[C_LEAK] = self.leakage
        c[C_SUPERVISE] = 1.0 if self.supervise_contact else 0.0
        c[C_K_APPROACH] = self.approach_gain
        return c

    def tau_limits(self, n: int) -> np.ndarray:
        if self.tau_max is None:
            return np.full(n, np.inf)
        t = np.broadcast_to(np.asarray(self.tau_max, dtype=float), (n,)).copy()
        if np.any(t <= 0):
            raise ScenarioError(f"[safety] tau_max must be > 0, got {t.tolist()}")
        return t


@register_jitable
def supervisor_init(q, qd, f):
    n = q.shape[0]
    sup = np.zeros(SUP_HEAD + 2 * n)
    sup[S_FFILT] = f
    sup[S_FLAST] = f
    sup[S_MODE] = MODE_CONTACT
    sup[S_ENGAGE] = 1.0
    sup[S_INIT] = 1.0
    sup[SUP_HEAD : SUP_HEAD + n] = q
    sup[SUP_HEAD + n :] = qd
    return sup


@register_jitable
def screen(sup, cfg, q, qd, f, dt):
    """Screen and filter one measurement; advance the contact supervisor.

    Returns (new sup, f_used, q_used, qd_used, adapt, engage, approach, fault, held).
    """
    n = q.shape[0]
    s = sup.copy()
    q_last = s[SUP_HEAD : SUP_HEAD + n]
    qd_last = s[SUP_HEAD + n :]
    valid_f = np.isfinite(f)
    valid_q = np.all(np.isfinite(q)) and np.all(np.isfinite(qd))
    held = not (valid_f and valid_q)
    q_use = q.copy() if valid_q else q_last.copy()
    qd_use = qd.copy() if valid_q else qd_last.copy()
    f_raw = f if valid_f else s[S_FLAST]
    if valid_q:
        s[SUP_HEAD : SUP_HEAD + n] = q
        s[SUP_HEAD + n :] = qd
    if valid_f:
        s[S_FLAST] = f
    if held:
        s[S_INVALID] += 1.0
        s[S_VALID] = 0.0
    else:
        s[S_INVALID] = 0.0
        s[S_VALID] += 1.0
    if s[S_INVALID] >= cfg[C_MAX_INVALID]:
        s[S_FAULT] = 1.0
    elif s[S_FAULT] > 0.0 and s[S_VALID] >= cfg[C_RECOVER]:
        s[S_FAULT] = 0.0

    # Force filter (first-order low-pass, exact discretisation of 1/(1 + s/wc)).
    if cfg[C_FILTER_HZ] > 0.0 and not held:
        a = 1.0 - np.exp(-2.0 * np.pi * cfg[C_FILTER_HZ] * dt)
        s[S_FFILT] += a * (f_raw - s[S_FFILT])
    elif cfg[C_FILTER_HZ] <= 0.0:
        s[S_FFILT] = f_raw
    f_use = s[S_FFILT]

    # Contact supervisor.
    if cfg[C_SUPERVISE] > 0.0:
        if f_use < cfg[C_F_LOST]:
            s[S_LOST_T] += dt
        else:
            s[S_LOST_T] = 0.0
        mode = s[S_MODE]
        if mode != MODE_APPROACH and s[S_LOST_T] >= cfg[C_T_LOST]:
            mode = MODE_APPROACH
            s[S_ENGAGE] = 0.0
            s[S_APP_NEW] = 1.0
        elif mode == MODE_APPROACH and f_use >= cfg[C_F_CONTACT]:
            mode = MODE_BLEND
        if mode == MODE_BLEND:
            s[S_ENGAGE] = min(1.0, s[S_ENGAGE] + dt / cfg[C_T_BLEND])
            if s[S_ENGAGE] >= 1.0:
                mode = MODE_CONTACT
        s[S_MODE] = mode
    fault = s[S_FAULT] > 0.0
    approach = s[S_MODE] != MODE_CONTACT
    adapt = 0.0 if (held or fault or approach) else 1.0
    return s, f_use, q_use, qd_use, adapt, s[S_ENGAGE], approach, fault, held


@register_jitable
def supervised_step(sup, M, C, g, p, J, Jdot, qd, f, fd, fd_dot, fd_ddot, pd, pd_dot, pd_ddot,
                    theta_hat, n_hat_s, delta_F, n0, theta_ref, gains, D, Gamma, Gamma_n,
                    cfg, tau_max, adapt, engage, approach, fault, held, dt):  # fmt: skip
    """One supervised sampled-data step after :func:`screen`: torque, next estimates, status.

    While contact is lost (engage < 1) the tip tracks a point that moves along n_hat at
    ``approach_speed`` from where contact was lost, so it advances at that speed in free space
    and presses harder the longer it is blocked, until the force re-engages the law; the force
    terms of eq (22) scale by engage. Returns (u, theta_hat, n_hat_s, delta_F, status, s, sup).
    """
    sup = sup.copy()
    v_app = cfg[C_V_APPROACH]
    d = n_hat_s.shape[0]
    depth = np.dot(n_hat_s, p[:d]) / np.sqrt(np.dot(n_hat_s, n_hat_s))
    if approach:
        if sup[S_APP_NEW] > 0.0:
            sup[S_APP_REF] = depth
            sup[S_APP_NEW] = 0.0
        sup[S_APP_REF] += v_app * dt
        v_app = v_app + cfg[C_K_APPROACH] * (sup[S_APP_REF] - depth)
    u, th_dot, n_dot, dF_dot, s, prd, prdd, jm = law.adaptive_law_blended(
        M, C, g, p, J, Jdot, qd, f, fd, fd_dot, fd_ddot, pd, pd_dot, pd_ddot,
        theta_hat, n_hat_s, delta_F, n0, gains, D, Gamma, Gamma_n, adapt, engage,
        v_app)  # fmt: skip
    status = ADAPTING
    if approach:
        status = APPROACH if engage == 0.0 else REENGAGE
    if fault or jm < law.SINGULARITY_TOL or not np.all(np.isfinite(u)):
        # Safe torque: gravity compensation and joint damping; estimates frozen.
        u = g - D @ qd
        if not np.all(np.isfinite(u)):
            u = np.zeros(qd.shape[0])
        th_dot = th_dot * 0.0
        n_dot = n_dot * 0.0
        dF_dot = 0.0
        status = FAULT
    elif held:
        status = HOLD
    saturated = False
    for i in range(u.shape[0]):
        if u[i] > tau_max[i]:
            u[i] = tau_max[i]
            saturated = True
        elif u[i] < -tau_max[i]:
            u[i] = -tau_max[i]
            saturated = True
    if saturated:
        if cfg[C_ANTIWINDUP] > 0.0:
            dF_dot = 0.0
        if status == ADAPTING:
            status = SATURATED
    if cfg[C_LEAK] > 0.0 and adapt > 0.0:
        th_dot = th_dot - cfg[C_LEAK] * (theta_hat - theta_ref)
    th, n_new, dF = law.euler_update(theta_hat, n_hat_s, delta_F, th_dot, n_dot, dF_dot, dt, n0,
                                     Gamma_n, gains[law.EPSILON])  # fmt: skip
    return u, th, n_new, dF, status, s, sup


@dataclass(frozen=True)
class SupervisedState:
    """Controller estimates plus the supervisor's memory (filtered force, last valid values,
    counters, mode) and theta_hat(0) for leakage."""

    inner: ControllerState
    sup: np.ndarray
    theta_ref: np.ndarray

    @property
    def theta_hat(self):
        return self.inner.theta_hat

    @property
    def n_hat(self):
        return self.inner.n_hat

    @property
    def delta_F(self):
        return self.inner.delta_F

    @property
    def n0(self):
        return self.inner.n0


@dataclass(frozen=True)
class SupervisedController:
    """``AdaptiveController`` wrapped with the defences of :class:`SafetyConfig`.

    Sampled-data only: ``step(state, meas, ref, dt)`` -> (u, state, info) with info["status"].
    """

    controller: AdaptiveController
    config: SafetyConfig = field(default_factory=SafetyConfig)

    @property
    def gains(self):
        return self.controller.gains

    @property
    def mu(self):
        return self.controller.mu

    @property
    def model(self):
        return self.controller.model

    @property
    def radius(self):
        return self.controller.radius

    def init(self, theta_hat, n_hat, delta_F: float = 0.0) -> SupervisedState:
        inner = self.controller.init(theta_hat, n_hat, delta_F)
        n = self.controller.model.n_joints
        sup = np.zeros(SUP_HEAD + 2 * n)  # S_INIT = 0: filled by the first measurement
        return SupervisedState(inner, sup, inner.theta_hat.copy())

    def stiffness_limit_at(self, rate_hz: float) -> float | None:
        c = self.config
        if c.stiffness_limit is None:
            return None
        return c.stiffness_limit * (rate_hz / c.stiffness_limit_rate_hz)

    def step(self, state: SupervisedState, meas, ref, dt: float):
        ctrl = self.controller
        cfg = self.config.vector()
        sup = state.sup
        if sup[S_INIT] == 0.0:
            f0 = meas.f if np.isfinite(meas.f) else 0.0
            sup = supervisor_init(np.nan_to_num(np.asarray(meas.q, float)),
                                  np.nan_to_num(np.asarray(meas.qd, float)), f0)  # fmt: skip
        sup, f_use, q_use, qd_use, adapt, engage, approach, fault, held = screen(
            sup, cfg, np.asarray(meas.q, float), np.asarray(meas.qd, float), float(meas.f), dt)
        M, C, g, p, J, Jdot = ctrl.model.terms(q_use, qd_use)
        gs = ctrl.gains
        inner = state.inner
        u, th, n_new, dF, status, s, sup = supervised_step(
            sup, M, C, g, p, J, Jdot, qd_use, f_use, ref.fd, ref.fd_dot, ref.fd_ddot, ref.pd,
            ref.pd_dot, ref.pd_ddot, inner.theta_hat, inner.n_hat, inner.delta_F, inner.n0,
            state.theta_ref, ctrl._gvec, gs.D, gs.Gamma, gs.Gamma_n, cfg,
            self.config.tau_limits(ctrl.model.n_joints), adapt, engage, approach, fault, held,
            dt)  # fmt: skip
        new_inner = replace(inner, theta_hat=th, n_hat=n_new, delta_F=float(dF))
        info = {"s": s, "p": p, "status": int(status), "f_used": f_use}
        return u, SupervisedState(new_inner, sup, state.theta_ref), info
