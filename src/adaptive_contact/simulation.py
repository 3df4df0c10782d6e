"""Closed-loop simulation: plant and controller together, continuous or sampled time.

``simulate(plant, controller, references, initial, duration, mode)`` returns a
:class:`~adaptive_contact.result.SimulationResult`. Independent choices are independent
arguments: the plant, the controller, the references, the integration mode.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba.extending import register_jitable

from . import cost
from .contact import ContactModel
from .controller import AdaptiveController, ControllerState, Measurement
from .controller.law import force_shape
from .errors import SimulationError, SingularityError
from .plants.sensors import JITTER_STREAM, uniform_draw
from .result import SimulationResult
from .trajectories import Reference, References


@dataclass(frozen=True)
class ContinuousTime:
    """Plant, controller and adaptive laws integrated together by ``scipy.integrate.solve_ivp``.

    Defaults: DOP853 (8th-order Runge-Kutta), rtol = 1e-9, atol = 1e-12, output every 1 ms.
    The integral of W is integrated as an extra ODE state so that V(t) - V(0) + int W dt can be
    checked to the solver's tolerance. The run is integrated in ``chunk`` s segments so that a
    failure keeps every finished segment.
    """

    rtol: float = 1e-9
    atol: float = 1e-12
    method: str = "DOP853"
    output_dt: float = 1e-3
    max_step: float = np.inf
    chunk: float = 0.5
    name = "continuous"


@dataclass(frozen=True)
class SampledData:
    """The controller at a fixed ``rate_hz`` with zero-order-hold torque and Euler-discretised
    adaptive laws; the plant integrated between samples by its own ``advance`` (RK4 for the
    analytic plant). One row is recorded per control period. ``jitter`` makes each actual
    period dt (1 + jitter U(-1, 1)) while the controller assumes dt; the k-th period's U is the
    counter-based draw ``uniform_draw(seed, k, JITTER_STREAM)`` of :mod:`.plants.sensors`, which
    the compiled loop (:mod:`adaptive_contact.fast`) draws too."""

    rate_hz: float = 1000.0
    jitter: float = 0.0
    seed: int = 0
    name = "sampled"

    def __post_init__(self):
        # a finite rate whose period is finite too: rate_hz = inf would make dt = 0 (a loop that
        # never advances), a subnormal rate dt = inf
        if not (self.rate_hz > 0 and np.isfinite(self.rate_hz) and np.isfinite(1.0 / self.rate_hz)):
            raise ValueError(
                f"rate_hz must be a finite number > 0 whose period 1/rate_hz is finite "
                f"(a control rate in Hz, such as 1000), got {self.rate_hz}"
            )
        if not 0 <= self.jitter < 1:
            raise ValueError(f"jitter must be in [0, 1) of the period, got {self.jitter}")

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class Initial:
    """Initial joint state (q0, qd0) and controller state."""

    q: np.ndarray
    qd: np.ndarray
    controller: ControllerState


# Joint speeds above this (rad/s or m/s) mean the loop has gone unstable.
DIVERGENCE_SPEED = 1e3


def lyapunov(
    plant,
    controller: AdaptiveController,
    state: ControllerState,
    meas: Measurement,
    ref: Reference,
    s: np.ndarray,
    p: np.ndarray,
    with_V: bool = True,
):
    """V of eq (29) and W of eq (30) from the true parameters (the plant's robot and contact).

    I(dx) = P(dx) - P(dx_d) - f_d (dx - dx_d) with P' = f, which is (1/2) k_s dx^2 for mu = 1.
    With ``with_V=False`` only W is computed (V is returned as NaN). The arithmetic is
    :func:`lyapunov_terms`, shared with the compiled path.
    """
    if not getattr(controller, "has_lyapunov", True):  # a baseline: no V of eq (29)
        return float("nan"), float("nan")
    contact: ContactModel = plant.contact
    g = controller.gains
    kp = g.k_f + 1.0
    t = meas.t
    surf = contact.surface_at(t)
    theta = contact.theta(t)
    h, _, _ = force_shape(ref.fd, ref.fd_dot, ref.fd_ddot, controller.mu)
    dx = contact.radius - surf.normal @ (surf.point - p[: surf.normal.size])
    dx_d = theta[0] * h
    f_true = contact.force_of_deformation(dx, t)
    if not with_V:
        V, W = lyapunov_terms(
            s,
            s,
            g.D,
            g.Gamma,
            g.Gamma_n,
            surf.normal,
            state.n_hat,
            theta,
            state.theta_hat,
            0.0,
            dx - dx_d,
            f_true - ref.fd,
            0.0,
            kp,
            g.beta,
            g.gamma,
            False,
        )
        return float(V), float(W)
    M = plant.robot.mass_matrix(meas.q)
    I_pot = contact.potential(dx, t) - contact.potential(dx_d, t) - ref.fd * (dx - dx_d)
    V, W = lyapunov_terms(
        s,
        M,
        g.D,
        g.Gamma,
        g.Gamma_n,
        surf.normal,
        state.n_hat,
        theta,
        state.theta_hat,
        state.delta_F,
        dx - dx_d,
        f_true - ref.fd,
        I_pot,
        kp,
        g.beta,
        g.gamma,
        True,
    )
    return float(V), float(W)


@register_jitable(inline="always")
def quadratic_form(x, A):
    """x^T A x, summed as (x^T A) x."""
    acc = 0.0
    for j in range(x.shape[0]):
        xa = 0.0
        for i in range(x.shape[0]):
            xa += x[i] * A[i, j]
        acc += xa * x[j]
    return acc


@register_jitable(inline="always")
def lyapunov_terms(
    s,
    M,
    D,
    Gamma,
    Gamma_n,
    n_s,
    n_hat,
    theta,
    theta_hat,
    delta_F,
    delta_x,
    df,
    I_pot,
    kp,
    beta,
    gamma,
    with_V,
):
    """(V, W) of eqs (29), (30) from their ingredients: s (n,), the true M (n, n), the gains
    D, Gamma (2,), Gamma_n (d,), kp = k_f + 1, the true n_s (d,) and theta (2,), the estimates,
    delta_x = dx - dx_d, df = f - f_d and I_pot = I(dx). M is not read when ``with_V`` is False
    (V is then NaN)."""
    W = beta * kp * delta_x * df + quadratic_form(s, D)
    if not with_V:
        return np.nan, W
    n_term = 0.0
    for i in range(n_s.shape[0]):
        e = n_s[i] - n_hat[i]
        n_term += e * e / Gamma_n[i]
    th_term = 0.0
    for i in range(2):
        e = theta[i] - theta_hat[i]
        th_term += e * e / Gamma[i]
    V = (
        0.5 * quadratic_form(s, M)
        + kp * I_pot
        + 0.5 * kp * gamma * delta_F * delta_F
        + 0.5 * n_term
        + 0.5 * th_term
    )
    return V, W


def _tangential_error(p, pd, n_s):
    dp = p[: n_s.size] - pd[: n_s.size]
    if n_s.size == 2:
        return float(-n_s[1] * dp[0] + n_s[0] * dp[1])  # o^T dp, o = n_s turned +90 deg
    return float(np.linalg.norm(dp - n_s * (n_s @ dp)))


class _Recorder:
    def __init__(self):
        self.rows: dict[str, list] = {}

    def add(self, **kw):
        for k, v in kw.items():
            self.rows.setdefault(k, []).append(v)

    def result(self, **extra) -> SimulationResult:
        r = {k: np.asarray(v, dtype=float) for k, v in self.rows.items()}
        if not r:
            raise SimulationError("the simulation stopped before its first sample: " + extra["stop_reason"])
        return SimulationResult(
            t=r["t"],
            q=r["q"],
            qd=r["qd"],
            p=r["p"],
            f=r["f"],
            f_d=r["f_d"],
            p_d=r["p_d"],
            e_tan=r["e_tan"],
            theta_hat=r["theta_hat"],
            n_hat=r["n_hat"],
            delta_F=r["delta_F"],
            u=r["u"],
            V=r["V"],
            W=r["W"],
            n_s=r["n_s"],
            theta=r["theta"],
            status=r.get("status", np.zeros_like(r["t"])),
            W_int=r.get("W_int"),
            f_measured=r.get("f_measured"),
            **extra,
        )


def _record(rec, plant, controller, state, meas, ref, u, info, status=0, **extra):
    """One row. ``meas`` holds the true joint state and force; s is the controller's."""
    s = info["s"]
    p = plant.robot.fk(meas.q)
    V, W = lyapunov(plant, controller, state, meas, ref, s, p)
    surf = plant.contact.surface_at(meas.t)
    rec.add(
        t=meas.t,
        q=meas.q,
        qd=meas.qd,
        p=p,
        f=meas.f,
        f_d=ref.fd,
        p_d=ref.pd,
        e_tan=_tangential_error(p, ref.pd, surf.normal),
        theta_hat=state.theta_hat,
        n_hat=state.n_hat,
        delta_F=state.delta_F,
        u=u,
        V=V,
        W=W,
        n_s=surf.normal,
        theta=plant.contact.theta(meas.t),
        status=status,
        **extra,
    )


def simulate(
    plant,
    controller: AdaptiveController,
    references: References,
    initial: Initial,
    duration: float,
    mode=None,
    meta: dict | None = None,
    progress=None,
) -> SimulationResult:
    """Run plant and controller together for ``duration`` seconds.

    ``mode`` is :class:`ContinuousTime` (default) or :class:`SampledData`. A run that diverges,
    meets a singular Jacobian or fails in the solver stops early: the result keeps every sample
    computed so far, with ``stop_reason`` saying why. A run past the bounds of
    :mod:`adaptive_contact.cost` is refused before it starts (ScenarioError). ``progress``, if
    given, is called with the simulated time now and then (about 200 times a run).
    """
    mode = ContinuousTime() if mode is None else mode
    if not (isinstance(duration, int | float) and np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be a finite number > 0 s, got {duration}")
    if not isinstance(mode, ContinuousTime | SampledData):
        raise TypeError(f"mode must be ContinuousTime or SampledData, got {type(mode).__name__}")
    cost.check(cost.of_plant(plant, mode, duration))
    report = progress or (lambda t: None)
    if isinstance(mode, SampledData):
        return _simulate_sampled(plant, controller, references, initial, duration, mode, meta or {}, report)
    if not (controller.continuous and plant.ideal):
        raise TypeError(
            "sensor models and supervised controllers run in sampled-data mode only; use SampledData(rate_hz)"
        )
    return _simulate_continuous(plant, controller, references, initial, duration, mode, meta or {}, report)


def _simulate_sampled(plant, controller, references, initial, duration, mode, meta, report):
    dt = mode.dt
    x = plant.reset(initial.q, initial.qd)
    state = initial.controller
    rec = _Recorder()
    stop = ""
    sensed = not plant.ideal
    limit = controller.stiffness_limit_at(mode.rate_hz)
    if limit is not None:
        ks = [plant.contact.stiffness] + [getattr(e, "stiffness", 0.0) for e in plant.contact.events]
        meta = {
            **meta,
            "stiffness_limit": limit,
            "true_stiffness_max": max(ks),
            "stiffness_warn_fraction": controller.config.stiffness_warn_fraction,
        }
    t, k = 0.0, 0
    every = max(1, int(duration * mode.rate_hz) // 200)
    while True:
        if k % every == 0:
            report(t)
        meas = plant.measure(x, t)
        truth = plant.truth(x, t) if sensed else meas
        ref = references.at(t)
        try:
            u, new_state, info = controller.step(state, meas, ref, dt)
        except SingularityError as exc:
            stop = f"singular: {exc}"
            break
        extra = {"f_measured": meas.f} if sensed else {}
        _record(rec, plant, controller, state, truth, ref, u, info, status=info.get("status", 0), **extra)
        if t >= duration - 1e-9:
            break
        h = (
            dt
            if mode.jitter == 0
            else dt * (1.0 + mode.jitter * (2.0 * uniform_draw(mode.seed, k, JITTER_STREAM) - 1.0))
        )
        h = min(h, duration - t) if duration - t > 1e-9 else h
        state = new_state
        x = plant.advance(x, u, t, h)
        k += 1
        t = k * dt if mode.jitter == 0 and h == dt else t + h  # a clipped last period ends at the duration
        q, qd = plant.joint_state(x)
        if not (np.all(np.isfinite(x)) and np.max(np.abs(qd)) < DIVERGENCE_SPEED):
            stop = (
                f"diverged: joint state became non-finite or faster than {DIVERGENCE_SPEED:g} "
                f"at t = {t:.4f} s"
            )
            break
    return rec.result(mode="sampled", rate_hz=mode.rate_hz, duration=duration, stop_reason=stop, meta=meta)


class _OverBudget(Exception):
    """The continuous-time solver used up its evaluation budget (cost.MAX_SOLVER_EVALS_PER_S)."""

    def __init__(self, t: float):
        super().__init__(t)
        self.t = t


def _simulate_continuous(plant, controller, references, initial, duration, mode, meta, report):
    from scipy.integrate import solve_ivp  # here, not at import: the sampled paths never need scipy

    n = plant.n_joints
    d = initial.controller.n_hat.size
    template = initial.controller
    c_sl = slice(2 * n, 2 * n + 3 + d)

    def unpack(t, z):
        x = z[: 2 * n]
        state = template.from_vector(z[c_sl])
        return x, state, plant.measure(x, t)

    def evaluate(t, z):
        x, state, meas = unpack(t, z)
        ref = references.at(t)
        u, rates, info = controller.evaluate(state, meas, ref)
        return x, state, meas, ref, u, rates, info

    has_lyapunov = getattr(controller, "has_lyapunov", True)
    budget = cost.MAX_SOLVER_EVALS_PER_S * duration + cost.SOLVER_EVALS_START
    evals = [0]

    def rhs(t, z):
        evals[0] += 1
        if evals[0] > budget:
            raise _OverBudget(t)
        x, state, meas, ref, u, rates, info = evaluate(t, z)
        _, W = lyapunov(plant, controller, state, meas, ref, info["s"], info["p"], False)
        if not has_lyapunov:
            W = 0.0  # nothing to integrate; the recorded V and W stay NaN
        return np.concatenate([plant.derivative(x, u, t), rates.as_vector(), [W]])

    z = np.concatenate([plant.reset(initial.q, initial.qd), template.as_vector(), [0.0]])
    # The output grid: every output_dt from 0 up to the duration, and the duration itself when it
    # falls between two grid points; each chunk records the grid points it reaches, by index.
    n_out = int(np.floor(duration / mode.output_dt + 1e-9))
    t_out = np.linspace(0.0, n_out * mode.output_dt, n_out + 1)
    if t_out[-1] < duration - 1e-12:
        t_out = np.append(t_out, duration)
    rec = _Recorder()
    stop = ""
    t0 = 0.0
    x, state, meas, ref, u, rates, info = evaluate(0.0, z)  # the initial state, whatever follows
    _record(rec, plant, controller, state, meas, ref, u, info, W_int=0.0)
    done = 1
    while done < t_out.size:
        report(t0)
        t1 = min(t0 + mode.chunk, t_out[-1])
        sel = t_out[done : int(np.searchsorted(t_out, t1 + 1e-12, side="right"))]
        try:
            sol = solve_ivp(
                rhs,
                (t0, t1),
                z,
                method=mode.method,
                rtol=mode.rtol,
                atol=mode.atol,
                max_step=mode.max_step,
                dense_output=True,
            )
        except SingularityError as exc:
            stop = f"singular: {exc}"
            break
        except _OverBudget as exc:
            stop = (
                f"solver_failed: solve_ivp needed more than {cost.MAX_SOLVER_EVALS_PER_S:,} evaluations "
                f"per simulated second near t = {exc.t:.4f} s (the ODE is stiff here); run it in "
                'sampled-data mode, or with method = "Radau"'
            )
            break
        if sol.status != 0:
            stop = f"solver_failed: solve_ivp: {sol.message} near t = {sol.t[-1]:.4f} s"
            break
        for tk in sel:
            zk = sol.sol(tk)
            x, state, meas, ref, u, rates, info = evaluate(tk, zk)
            _record(rec, plant, controller, state, meas, ref, u, info, W_int=zk[-1])
        done += sel.size
        z = sol.y[:, -1]
        t0 = t1
        if not (np.all(np.isfinite(z)) and np.max(np.abs(z[n : 2 * n])) < DIVERGENCE_SPEED):
            stop = f"diverged: state non-finite or too fast at t = {t1:.4f} s"
            break
        if t1 >= t_out[-1]:
            break
    return rec.result(mode="continuous", rate_hz=None, duration=duration, stop_reason=stop, meta=meta)
