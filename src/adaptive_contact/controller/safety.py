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
from .adaptive import DAMPED, AdaptiveController, ControllerState

# Status codes recorded at every step (one per step; the highest-priority condition wins).
ADAPTING, HOLD, APPROACH, REENGAGE, SATURATED, FAULT = 0, 1, 2, 3, 4, 5
STATUS_NAMES = {
    ADAPTING: "adapting",
    HOLD: "hold_invalid",
    APPROACH: "approach",
    REENGAGE: "reengage",
    SATURATED: "saturated",
    FAULT: "fault",
    DAMPED: "damped_singular",
}

# Supervisor modes.
MODE_CONTACT, MODE_APPROACH, MODE_BLEND = 0.0, 1.0, 2.0

# Layout of the supervisor memory ``sup`` (then q_last (n), qd_last (n)).
(S_FFILT, S_FLAST, S_INVALID, S_VALID, S_LOST_T, S_MODE, S_ENGAGE, S_FAULT, S_INIT, S_APP_NEW, S_APP_REF) = (
    range(11)
)
SUP_HEAD = 11

# Layout of the configuration vector ``cfg``.
(
    C_FILTER_HZ,
    C_MAX_INVALID,
    C_RECOVER,
    C_F_LOST,
    C_T_LOST,
    C_F_CONTACT,
    C_V_APPROACH,
    C_T_BLEND,
    C_ANTIWINDUP,
    C_LEAK,
    C_SUPERVISE,
    C_K_APPROACH,
) = range(12)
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
        checks = {
            "max_invalid": self.max_invalid >= 1,
            "recover_samples": self.recover_samples >= 1,
            "contact_lost_force": self.contact_lost_force >= 0,
            "contact_lost_time": self.contact_lost_time >= 0,
            "contact_force": self.contact_force > self.contact_lost_force,
            "approach_speed": self.approach_speed > 0,
            "blend_time": self.blend_time > 0,
            "approach_gain": self.approach_gain > 0,
            "leakage": self.leakage >= 0,
        }
        for name, ok in checks.items():
            if not ok:
                raise ScenarioError(
                    f"[safety] {name} is out of range, got {getattr(self, name)}"
                    + (" (must exceed contact_lost_force)" if name == "contact_force" else "")
                )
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


# Rows of the supervised step's work array (:func:`step_work_shape`): the law's rows, these,
# then the law's scratch matrices (its last n + m rows).
W_TH_DOT, W_N_DOT, W_PRD, W_PRDD = range(law.LAW_WORK_ROWS, law.LAW_WORK_ROWS + 4)
STEP_WORK_ROWS = law.LAW_WORK_ROWS + 4


@register_jitable
def step_work_shape(n, m):
    return STEP_WORK_ROWS + law.tail_rows(n, m), max(m, n, 2)


@register_jitable(inline="always")
def all_finite(a):
    for i in range(a.shape[0]):
        if not np.isfinite(a[i]):
            return False
    return True


@register_jitable(inline="always")
def supervisor_init_into(sup, q, qd, f):
    """Supervisor memory at the first measurement, written into sup (SUP_HEAD + 2 n,)."""
    n = q.shape[0]
    for i in range(sup.shape[0]):
        sup[i] = 0.0
    sup[S_FFILT] = f
    sup[S_FLAST] = f
    sup[S_MODE] = MODE_CONTACT
    sup[S_ENGAGE] = 1.0
    sup[S_INIT] = 1.0
    for i in range(n):
        sup[SUP_HEAD + i] = q[i]
        sup[SUP_HEAD + n + i] = qd[i]


@register_jitable
def supervisor_init(q, qd, f):
    sup = np.zeros(SUP_HEAD + 2 * q.shape[0])
    supervisor_init_into(sup, q, qd, f)
    return sup


@register_jitable
def screen(sup, cfg, q, qd, f, dt):
    """Screen and filter one measurement; advance the contact supervisor.

    Returns (new sup, f_used, q_used, qd_used, adapt, engage, approach, fault, held).
    """
    n = q.shape[0]
    s = sup.copy()
    q_use, qd_use = np.empty(n), np.empty(n)
    f_use, adapt, engage, approach, fault, held = screen_into(s, cfg, q, qd, f, dt, q_use, qd_use)
    return s, f_use, q_use, qd_use, adapt, engage, approach, fault, held


@register_jitable(inline="always")
def screen_into(s, cfg, q, qd, f, dt, q_use, qd_use):
    """:func:`screen` in place: advances the memory ``s`` and writes q_use, qd_use (n,).

    Returns (f_used, adapt, engage, approach, fault, held).
    """
    n = q.shape[0]
    valid_f = np.isfinite(f)
    valid_q = all_finite(q) and all_finite(qd)
    held = not (valid_f and valid_q)
    for i in range(n):  # the last valid joint state is held meanwhile
        q_use[i] = q[i] if valid_q else s[SUP_HEAD + i]
        qd_use[i] = qd[i] if valid_q else s[SUP_HEAD + n + i]
    f_raw = f if valid_f else s[S_FLAST]
    if valid_q:
        for i in range(n):
            s[SUP_HEAD + i] = q[i]
            s[SUP_HEAD + n + i] = qd[i]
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
    return f_use, adapt, s[S_ENGAGE], approach, fault, held


@register_jitable
def supervised_step(
    sup,
    M,
    C,
    g,
    p,
    J,
    Jdot,
    qd,
    f,
    fd,
    fd_dot,
    fd_ddot,
    pd,
    pd_dot,
    pd_ddot,
    theta_hat,
    n_hat_s,
    delta_F,
    n0,
    theta_ref,
    gains,
    D,
    Gamma,
    Gamma_n,
    cfg,
    tau_max,
    adapt,
    engage,
    approach,
    fault,
    held,
    dt,
    resolution=None,
):
    """One supervised sampled-data step after :func:`screen`: torque, next estimates, status.

    While contact is lost (engage < 1) the tip tracks a point that moves along n_hat at
    ``approach_speed`` from where contact was lost, so it advances at that speed in free space
    and presses harder the longer it is blocked, until the force re-engages the law; the force
    terms of eq (22) scale by engage. Returns (u, theta_hat, n_hat_s, delta_F, status, s, sup).
    ``resolution`` as for :func:`.law.adaptive_law_into` (default: the square J^-1).
    The arithmetic is :func:`supervised_step_into`'s.
    """
    sup = sup.copy()
    n, m, d = qd.shape[0], p.shape[0], n_hat_s.shape[0]
    if resolution is None:
        resolution = law.square_resolution(n)
    out = (np.empty(n), np.empty(2), np.empty(d), np.empty(n))
    work = np.empty(step_work_shape(n, m))
    dF, status = supervised_step_into(
        out,
        work,
        sup,
        (M, C, g, p, J, Jdot),
        qd,
        f,
        (fd, fd_dot, fd_ddot, pd, pd_dot, pd_ddot),
        theta_hat,
        n_hat_s,
        delta_F,
        n0,
        theta_ref,
        gains,
        D,
        Gamma,
        Gamma_n,
        cfg,
        tau_max,
        (adapt, engage, approach, fault, held),
        dt,
        resolution,
    )
    u, th, n_new, s = out
    return u, th, n_new, dF, status, s, sup


@register_jitable(inline="always")
def approach_speed(sup, cfg, p, n_hat_s, approach, dt):
    """Normal speed (m/s) that the blended law (engage < 1) approaches with: the tip tracks a
    point moving along n_hat at ``approach_speed`` from where contact was lost, with
    ``approach_gain`` on its lag behind it. Advances that point in ``sup``."""
    v_app = cfg[C_V_APPROACH]
    d = n_hat_s.shape[0]
    depth = law.dot(n_hat_s, p[:d]) / np.sqrt(law.dot(n_hat_s, n_hat_s))
    if approach:
        if sup[S_APP_NEW] > 0.0:
            sup[S_APP_REF] = depth
            sup[S_APP_NEW] = 0.0
        sup[S_APP_REF] += v_app * dt
        v_app = v_app + cfg[C_K_APPROACH] * (sup[S_APP_REF] - depth)
    return v_app


@register_jitable(inline="always")
def supervise_output(u, th_dot, n_dot, dF_dot, jm, g, D, qd, theta_hat, theta_ref, cfg, tau_max, screened):
    """The defences applied to the law's output, in place: safe torque on a fault, a singular
    Jacobian or a non-finite torque (estimates frozen); saturation of u with anti-windup of
    delta_F; leakage of theta_hat. screened = (adapt, engage, approach, fault, held) from
    :func:`screen`. Returns (status, delta_F_dot)."""
    adapt, engage, approach, fault, held = screened
    n, d = u.shape[0], n_dot.shape[0]
    status = ADAPTING
    if approach:
        status = APPROACH if engage == 0.0 else REENGAGE
    if fault or jm < law.SINGULARITY_TOL or not all_finite(u):
        # Safe torque: gravity compensation and joint damping; estimates frozen.
        for i in range(n):
            acc = g[i]
            for j in range(n):
                acc -= D[i, j] * qd[j]
            u[i] = acc
        if not all_finite(u):
            for i in range(n):
                u[i] = 0.0
        for i in range(2):  # NaN rates stay NaN, as th_dot * 0.0 would
            th_dot[i] *= 0.0
        for i in range(d):
            n_dot[i] *= 0.0
        dF_dot = 0.0
        status = FAULT
    elif held:
        status = HOLD
    saturated = False
    for i in range(n):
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
        for i in range(2):
            th_dot[i] = th_dot[i] - cfg[C_LEAK] * (theta_hat[i] - theta_ref[i])
    return status, dF_dot


@register_jitable(inline="always")
def supervised_step_into(
    out,
    work,
    sup,
    terms,
    qd,
    f,
    refs,
    theta_hat,
    n_hat_s,
    delta_F,
    n0,
    theta_ref,
    gains,
    D,
    Gamma,
    Gamma_n,
    cfg,
    tau_max,
    screened,
    dt,
    resolution,
):
    """:func:`supervised_step` into caller-owned arrays: out = (u (n,), theta_out (2,),
    n_out (d,), s (n,)) is written (theta_out, n_out may alias theta_hat, n_hat_s); ``sup``
    advances in place; ``work`` is a scratch array of :func:`step_work_shape`; terms and refs
    as for :func:`.law.adaptive_law_into`; screened = (adapt, engage, approach, fault, held).
    Returns (next delta_F, status). Allocation-free. It is :func:`approach_speed`, the law,
    :func:`supervise_output` and the Euler update, in that order."""
    u, theta_out, n_out, s = out
    m, d = terms[3].shape[0], n_hat_s.shape[0]
    adapt, engage, approach = screened[0], screened[1], screened[2]
    th_dot, n_dot = work[W_TH_DOT, :2], work[W_N_DOT, :d]
    prd, prdd = work[W_PRD, :m], work[W_PRDD, :m]
    v_app = approach_speed(sup, cfg, terms[3], n_hat_s, approach, dt)
    dF_dot, jm = law.adaptive_law_into(
        (u, th_dot, n_dot, s, prd, prdd),
        work,
        terms,
        qd,
        f,
        refs,
        theta_hat,
        n_hat_s,
        delta_F,
        n0,
        gains,
        D,
        Gamma,
        Gamma_n,
        adapt,
        engage,
        v_app,
        resolution,
    )
    damped = law.damping_at(jm, resolution[3]) > 0.0
    # Damped least squares keeps J W J^T + rho^2 I invertible: a small measure is no fault then.
    jm_fault = 1.0 if resolution[3] > 0.0 else jm
    status, dF_dot = supervise_output(
        u, th_dot, n_dot, dF_dot, jm_fault, terms[2], D, qd, theta_hat, theta_ref, cfg, tau_max, screened
    )
    if damped and status == ADAPTING:
        status = DAMPED
    dF = law.euler_update_into(
        theta_hat,
        n_hat_s,
        delta_F,
        th_dot,
        n_dot,
        dF_dot,
        dt,
        n0,
        Gamma_n,
        gains[law.EPSILON],
        theta_out,
        n_out,
    )
    return dF, status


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


def _screened(sup, cfg, meas, dt):
    """:func:`screen` of one measurement, the supervisor's memory filled by the first one."""
    if sup[S_INIT] == 0.0:
        f0 = meas.f if np.isfinite(meas.f) else 0.0
        sup = supervisor_init(
            np.nan_to_num(np.asarray(meas.q, float)), np.nan_to_num(np.asarray(meas.qd, float)), f0
        )
    return screen(sup, cfg, np.asarray(meas.q, float), np.asarray(meas.qd, float), float(meas.f), dt)


@dataclass(frozen=True)
class SupervisedController:
    """``AdaptiveController`` wrapped with the defences of :class:`SafetyConfig`.

    Sampled-data only: ``step(state, meas, ref, dt)`` -> (u, state, info) with info["status"].
    """

    controller: AdaptiveController
    config: SafetyConfig = field(default_factory=SafetyConfig)
    continuous = False  # sampled-data only

    @property
    def has_lyapunov(self) -> bool:
        return getattr(self.controller, "has_lyapunov", True)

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
        frozen = getattr(ctrl, "adaptive", None)  # the frozen law: the adaptive one, adaptation off
        if frozen is not None:
            ctrl = frozen
        elif not isinstance(ctrl, AdaptiveController):
            return self._baseline_step(state, meas, ref, dt)
        cfg = self.config.vector()
        sup, f_use, q_use, qd_use, adapt, engage, approach, fault, held = _screened(state.sup, cfg, meas, dt)
        if frozen is not None:
            adapt = 0.0
        M, C, g, p, J, Jdot = ctrl.model.terms(q_use, qd_use)
        gs = ctrl.gains
        inner = state.inner
        u, th, n_new, dF, status, s, sup = supervised_step(
            sup,
            M,
            C,
            g,
            p,
            J,
            Jdot,
            qd_use,
            f_use,
            ref.fd,
            ref.fd_dot,
            ref.fd_ddot,
            ref.pd,
            ref.pd_dot,
            ref.pd_ddot,
            inner.theta_hat,
            inner.n_hat,
            inner.delta_F,
            inner.n0,
            state.theta_ref,
            ctrl._gvec,
            gs.D,
            gs.Gamma,
            gs.Gamma_n,
            cfg,
            self.config.tau_limits(ctrl.model.n_joints),
            adapt,
            engage,
            approach,
            fault,
            held,
            dt,
            ctrl.resolution(q_use, qd_use),
        )
        new_inner = replace(inner, theta_hat=th, n_hat=n_new, delta_F=float(dF))
        info = {"s": s, "p": p, "status": int(status), "f_used": f_use}
        return u, SupervisedState(new_inner, sup, state.theta_ref), info

    def _baseline_step(self, state: SupervisedState, meas, ref, dt: float):
        """A baseline behind the same screen: it sees the filtered, fault-screened measurement,
        its torque goes through the same defences (safe torque on a fault, saturation with
        anti-windup of its force integral), and the contact-loss approach is left to its own
        force loop."""
        ctrl, cfg = self.controller, self.config.vector()
        sup, f_use, q_use, qd_use, adapt, engage, approach, fault, held = _screened(state.sup, cfg, meas, dt)
        used = replace(meas, q=q_use, qd=qd_use, f=f_use)
        u, rates, info = ctrl.evaluate(state.inner, used, ref)
        u = np.array(u, dtype=float)
        status, dF_dot = supervise_output(
            u,
            np.zeros(2),
            np.zeros(ctrl.model.position_dim),
            float(rates.delta_F),
            1.0,
            info["g"],  # the gravity the baseline's step computed at the screened joint state
            ctrl.gains.D,
            qd_use,
            state.inner.theta_hat,
            state.theta_ref,
            cfg,
            self.config.tau_limits(ctrl.model.n_joints),
            (adapt, engage, approach, fault, held),
        )
        inner = replace(state.inner, delta_F=float(state.inner.delta_F + dt * dF_dot))
        info = {**info, "status": int(status), "f_used": f_use}
        return u, SupervisedState(inner, sup, state.theta_ref), info
