"""The compiled closed loop (numba): the sampled-data loop of ``simulation._simulate_sampled``
with the analytic plant, sensors, actuators and defences, for one run or many in parallel.

The controller's equations are not written here: the loop inlines the kernels of
:mod:`..controller.law`, :mod:`..controller.safety`, :mod:`..robots.kernels`,
:mod:`..plants.sensors` (sensor model, random draws, timing jitter) and
:func:`..simulation.lyapunov_terms` (V, W), the very functions the readable path calls. What is
written here is the plumbing the readable path does with objects: the contact model and its
events, the reference trajectories, RK4, recording, the online metrics. Nothing in the period
loop allocates: every buffer is carved once per run from one scratch array.

Entry points (``cache=True``, on-disk cache, see :mod:`._cache`; ``nogil=True``, so runs go in
parallel on Python threads): :func:`run_one` (a run on the analytic plant, or with stride
``MUJOCO`` on a MuJoCo plant, through the compiled functions of :mod:`.mujoco_native`) and
:func:`controller_step` (one controller step, for a real loop driven from Python).
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit
from numba.extending import register_jitable

from ..controller import law
from ..controller import safety as sf
from ..plants.sensors import JITTER_STREAM, sensor_reading, uniform_draw
from ..robots.kernels import cartesian_terms_into, planar2_terms_into
from ..simulation import lyapunov_terms
from . import _cache  # noqa: F401  (installs the dependency-aware cache locators before @njit)
from . import _mjcalls as mjc
from . import layout as L

Work = namedtuple(
    "Work",
    (
        "M",
        "C",
        "g",
        "p",
        "J",
        "Jdot",  # controller model terms
        "Mt",
        "Ct",
        "gt",
        "pt",
        "Jt",
        "Jdt",  # true terms at the sample
        "Ms",
        "Cs",
        "gs",
        "ps",
        "Js",
        "Jds",  # RK4 stage terms
        "law",
        "u",
        "ua",
        "s",
        "th_dot",
        "n_dot",
        "q_use",
        "qd_use",
        "qm",
        "qdm",
        "fref",
        "pd",
        "pd_dot",
        "pd_ddot",
        "n_s",
        "p_s",
        "n_st",
        "p_st",
        "R",
        "tmp",
        "theta_true",
        "est",
        "x_st",
        "k",
        "rhs",
        "qdd",
        "row",
        "flags",
        "lu",
    ),
)
# k: (4, 2 n), the four RK4 stage derivatives
# flags: [jac_measure of the last plain step, 1 if (Mt...) hold the true terms at (qm, qdm)]
F_JM, F_TRUE_TERMS = 0, 1


@register_jitable
def terms_len(n, m):
    """Length of one set of robot terms (M, C, g, p, J, Jdot) in the scratch array."""
    return 2 * n * n + n + m + 2 * m * n


@register_jitable(inline="always")
def _term_views(scr, o, n, m):
    """(M, C, g, p, J, Jdot) as views of scr from offset o (:func:`L_TERMS` entries)."""
    nn, mn = n * n, m * n
    return (
        scr[o : o + nn].reshape((n, n)),
        scr[o + nn : o + 2 * nn].reshape((n, n)),
        scr[o + 2 * nn : o + 2 * nn + n],
        scr[o + 2 * nn + n : o + 2 * nn + n + m],
        scr[o + 2 * nn + n + m : o + 2 * nn + n + m + mn].reshape((m, n)),
        scr[o + 2 * nn + n + m + mn : o + 2 * nn + n + m + 2 * mn].reshape((m, n)),
    )


def carve(scr, n, m, d):
    """The scratch array cut into the named buffers of :data:`Work` (views, no copies); also
    returns the length used (:func:`scratch_len`). Registered twice: as a function for the entry
    points that run with numba's runtime, and inlined (:func:`carve_inline`) where the runtime
    is off (there a function may not return views); so is :func:`.layout.unpack`."""
    nn = n * n
    rows, cols = sf.step_work_shape(n, m)
    ncols = L.columns(n, m, d)[-1]
    M, C, g, p, J, Jdot = _term_views(scr, 0, n, m)  # the controller model's terms
    Mt, Ct, gt, pt, Jt, Jdt = _term_views(scr, terms_len(n, m), n, m)  # the true terms at the sample
    Ms, Cs, gs, ps, Js, Jds = _term_views(scr, 2 * terms_len(n, m), n, m)  # an RK4 stage's terms
    o = 3 * terms_len(n, m)
    law_w = scr[o : o + rows * cols].reshape((rows, cols))
    o += rows * cols
    u, ua, s = scr[o : o + n], scr[o + n : o + 2 * n], scr[o + 2 * n : o + 3 * n]
    o += 3 * n
    th_dot, n_dot = scr[o : o + 2], scr[o + 2 : o + 2 + d]
    o += 2 + d
    q_use, qd_use = scr[o : o + n], scr[o + n : o + 2 * n]
    qm, qdm = scr[o + 2 * n : o + 3 * n], scr[o + 3 * n : o + 4 * n]
    o += 4 * n
    fref = scr[o : o + 3]
    o += 3
    pd, pd_dot, pd_ddot = scr[o : o + m], scr[o + m : o + 2 * m], scr[o + 2 * m : o + 3 * m]
    o += 3 * m
    n_s, p_s = scr[o : o + d], scr[o + d : o + 2 * d]
    n_st, p_st = scr[o + 2 * d : o + 3 * d], scr[o + 3 * d : o + 4 * d]
    o += 4 * d
    R = scr[o : o + 9].reshape((3, 3))
    tmp = scr[o + 9 : o + 18]
    theta_true = scr[o + 18 : o + 20]
    o += 20
    n_est = L.state_layout(n, d)[3]  # the state up to the supervisor's memory
    est = scr[o : o + n_est]
    o += n_est
    x_st = scr[o : o + 2 * n]
    k = scr[o + 2 * n : o + 10 * n].reshape((4, 2 * n))
    o += 10 * n
    rhs, qdd = scr[o : o + n], scr[o + n : o + 2 * n]
    o += 2 * n
    row = scr[o : o + ncols]
    o += ncols
    flags = scr[o : o + 2]
    lu = scr[o + 2 : o + 2 + nn].reshape((n, n))
    o += 2 + nn
    return Work(
        M,
        C,
        g,
        p,
        J,
        Jdot,
        Mt,
        Ct,
        gt,
        pt,
        Jt,
        Jdt,
        Ms,
        Cs,
        gs,
        ps,
        Js,
        Jds,
        law_w,
        u,
        ua,
        s,
        th_dot,
        n_dot,
        q_use,
        qd_use,
        qm,
        qdm,
        fref,
        pd,
        pd_dot,
        pd_ddot,
        n_s,
        p_s,
        n_st,
        p_st,
        R,
        tmp,
        theta_true,
        est,
        x_st,
        k,
        rhs,
        qdd,
        row,
        flags,
        lu,
    ), o


unpack = L.unpack  # the problem vector's fields (generated from layout.PROBLEM)
unpack_inline = njit(inline="always")(L.unpack)
carve_inline = njit(inline="always")(carve)
carve = register_jitable(carve)


@register_jitable
def scratch_len(n, m, d):
    """Length of the scratch array :func:`carve` cuts (an upper bound is fine)."""
    fixed = 3 + 9 + 9 + 2 + 3 + 2
    rows, cols = sf.step_work_shape(n, m)
    vectors = 3 * (n + m) + 21 * n + 3 * m + 6 * d + fixed + L.columns(n, m, d)[-1]
    return (2 * n * n + 4 * m * n) * 3 + n * n + rows * cols + vectors


# --- The true environment: robot, contact, references ----------------------------------------
@njit(inline="always")
def robot_terms_into(kind, params, q, qd, M, C, g, p, J, Jdot):
    if kind == L.ROBOT_PLANAR2:
        planar2_terms_into(params, q, qd, M, C, g, p, J, Jdot)
    else:
        cartesian_terms_into(params, q, qd, M, C, g, p, J, Jdot)


@njit(inline="always")
def rotation_into(ev, angle, d, R):
    """R of contact._rotation: planar rotation by angle, or Rodrigues about the event's axis."""
    c, s = np.cos(angle), np.sin(angle)
    if d == 2:
        R[0, 0], R[0, 1], R[1, 0], R[1, 1] = c, -s, s, c
        return
    ax, ay, az = ev[L.E_AXIS], ev[L.E_AXIS + 1], ev[L.E_AXIS + 2]
    norm = np.sqrt(ax * ax + ay * ay + az * az)
    kx, ky, kz = ax / norm, ay / norm, az / norm
    K = ((0.0, -kz, ky), (kz, 0.0, -kx), (-ky, kx, 0.0))
    for i in range(3):
        for j in range(3):
            kk = 0.0
            for k in range(3):
                kk += ((1.0 - c) * K[i][k]) * K[k][j]
            R[i, j] = ((1.0 if i == j else 0.0) + s * K[i][j]) + kk


@njit(inline="always")
def surface_at_into(pb, t, n_out, p_out, R, tmp):
    """contact.ContactModel.surface_at: the true unit normal and surface point at time t.
    tmp: (9,) scratch (pivot, new point, new normal)."""
    d = pb.d
    for i in range(d):
        n_out[i] = pb.normal0[i]
        p_out[i] = pb.point0[i]
    changed = False
    for e in range(pb.events.shape[0]):
        ev = pb.events[e]
        if ev[L.E_KIND] == L.EV_ROTATION and t > ev[L.E_START]:
            angle = ev[L.E_VALUE] * (min(t, ev[L.E_START] + ev[L.E_DURATION]) - ev[L.E_START])
            rotation_into(ev, angle, d, R)
            for i in range(d):  # the pivot defaults to the (current) surface point
                tmp[i] = ev[L.E_PIVOT + i] if ev[L.E_HAS_PIVOT] > 0.0 else p_out[i]
            for i in range(d):  # n, p = R n, pivot + R (p - pivot)
                rn, rp = 0.0, 0.0
                for j in range(d):
                    rn += R[i, j] * n_out[j]
                    rp += R[i, j] * (p_out[j] - tmp[j])
                tmp[6 + i] = rn
                tmp[3 + i] = tmp[i] + rp
            for i in range(d):
                n_out[i] = tmp[6 + i]
                p_out[i] = tmp[3 + i]
            changed = True
    for e in range(pb.events.shape[0]):
        ev = pb.events[e]
        if ev[L.E_KIND] == L.EV_SHIFT and ev[L.E_START] <= t < ev[L.E_START] + ev[L.E_DURATION]:
            for i in range(d):
                p_out[i] = p_out[i] + ev[L.E_VALUE] * n_out[i]
            changed = True
    if changed:  # a new FlatSurface normalises its normal
        norm = np.sqrt(law.dot(n_out, n_out))
        for i in range(d):
            n_out[i] = n_out[i] / norm


@njit(inline="always")
def stiffness_at(pb, t):
    k = pb.k0
    for e in range(pb.events.shape[0]):
        if pb.events[e, L.E_KIND] == L.EV_STIFFNESS and t >= pb.events[e, L.E_START]:
            k = pb.events[e, L.E_VALUE]
    return k


@njit(inline="always")
def deformation(radius, p, n_s, p_s):
    """Eq (2): dx = r - n_s^T (p_s - p_t); n_s, p_s (d,)."""
    acc = 0.0
    for i in range(n_s.shape[0]):
        acc += n_s[i] * (p_s[i] - p[i])
    return radius - acc


@njit(inline="always")
def force_law(k_s, dx, mu):
    """contact.force_of_deformation; dx**1.0 is dx exactly, so mu = 1 skips the pow."""
    if dx <= 0:
        return 0.0
    return k_s * dx if mu == 1.0 else k_s * dx**mu


@njit(inline="always")
def potential(k_s, dx, mu):
    """contact.potential; x**2.0 is x * x exactly, so mu = 1 skips the pow."""
    dxp = max(dx, 0.0)
    return k_s * (dxp * dxp) / 2.0 if mu == 1.0 else k_s * dxp ** (mu + 1) / (mu + 1)


@njit(inline="always")
def reference_at(terms, t, y, yd, ydd):
    """trajectories.Constant / Sinusoid / MinimumJerk / Sum evaluated at t: the same formulas."""
    k = y.shape[0]
    for i in range(k):
        y[i], yd[i], ydd[i] = 0.0, 0.0, 0.0
    for r in range(terms.shape[0]):
        kind = terms[r, L.R_KIND]
        if kind == L.REF_CONSTANT:
            for i in range(k):
                y[i] += terms[r, L.R_A + i]
        elif kind == L.REF_SINUSOID:
            omega = terms[r, L.R_OMEGA]
            for i in range(k):
                a, off, ph = terms[r, L.R_A + k + i], terms[r, L.R_A + i], terms[r, L.R_A + 2 * k + i]
                if a == 0.0:  # off + 0 sin(...) is off exactly: skip the sin and cos
                    y[i] += off
                    continue
                arg = omega * t + ph
                s, c = np.sin(arg), np.cos(arg)
                y[i] += off + a * s
                yd[i] += a * omega * c
                ydd[i] += -a * omega**2.0 * s
        elif kind == L.REF_SEGMENT:  # trajectories.PiecewiseLinear between two knots
            t0, t1 = terms[r, L.R_T0], terms[r, L.R_T]
            if (t > t0 if terms[r, L.R_OMEGA] > 0.0 else t >= t0) and t < t1:
                for i in range(k):
                    slope = terms[r, L.R_A + k + i]
                    y[i] += terms[r, L.R_A + i] + slope * (t - t0)
                    yd[i] += slope
        elif kind == L.REF_HOLD:  # ... and the values it holds outside its knots
            if t <= terms[r, L.R_T0] or t >= terms[r, L.R_T]:
                off = L.R_A if t <= terms[r, L.R_T0] else L.R_A + k
                for i in range(k):
                    y[i] += terms[r, off + i]
        else:
            T, t0 = terms[r, L.R_T], terms[r, L.R_T0]
            s = min(max((t - t0) / T, 0.0), 1.0)
            inside = 1.0 if 0.0 < s < 1.0 else 0.0
            for i in range(k):
                start = terms[r, L.R_A + i]
                dd = terms[r, L.R_A + k + i] - start
                y[i] += start + dd * (10 * s**3.0 - 15 * s**4.0 + 6 * s**5.0)
                yd[i] += dd * (30 * s**2.0 - 60 * s**3.0 + 30 * s**4.0) / T * inside
                ydd[i] += dd * (60 * s - 180 * s**2.0 + 120 * s**3.0) / T**2.0 * inside


# --- The controller step ---------------------------------------------------------------------
@njit(inline="always")
def nan_to_num_into(a, out):
    big = 1.7976931348623157e308
    for i in range(a.shape[0]):
        v = a[i]
        out[i] = 0.0 if np.isnan(v) else (big if v == np.inf else (-big if v == -np.inf else v))


@njit(inline="always")
def _same(a, b):
    for i in range(a.shape[0]):
        if a[i] != b[i]:
            return False
    return True


@njit(inline="always")
def _controller_terms(pb, w, q, qd):
    """The controller model's terms at (q, qd) into (w.M...); copied from the true terms when the
    model is the plant's robot and (q, qd) are the true joint state (same inputs, same values)."""
    if w.flags[F_TRUE_TERMS] > 0.0 and pb.same_robot and _same(q, w.qm) and _same(qd, w.qdm):
        for i in range(pb.n):
            w.g[i] = w.gt[i]
            for j in range(pb.n):
                w.M[i, j] = w.Mt[i, j]
                w.C[i, j] = w.Ct[i, j]
        for i in range(pb.m):
            w.p[i] = w.pt[i]
            for j in range(pb.n):
                w.J[i, j] = w.Jt[i, j]
                w.Jdot[i, j] = w.Jdt[i, j]
    else:
        robot_terms_into(pb.crobot, pb.crobot_p, q, qd, w.M, w.C, w.g, w.p, w.J, w.Jdot)


@njit(inline="always")
def controller_update(pb, w, S, q, qd, f, t, u):
    """One sampled-data controller step at time t on the measurement (q, qd, f): the torque into
    u, the estimates in S advanced. Exactly ``AdaptiveController.step`` (plain) or
    ``SupervisedController.step`` (with defences). Returns the status code, or -1 when the plain
    controller meets a singular Jacobian (S untouched, the measure in w.flags[F_JM])."""
    d = pb.d
    i_th, i_nh, i_dF, i_sup, _ = L.state_layout(pb.n, d)
    theta, n_hat, sup = S[i_th : i_th + 2], S[i_nh : i_nh + d], S[i_sup:]
    fr = w.fref
    reference_at(pb.fref, t, fr[0:1], fr[1:2], fr[2:3])
    reference_at(pb.pref, t, w.pd, w.pd_dot, w.pd_ddot)
    f_use, adapt, engage, approach, fault, held = f, 1.0, 1.0, False, False, False
    if pb.supervised:
        if sup[sf.S_INIT] == 0.0:
            f0 = f if np.isfinite(f) else 0.0
            nan_to_num_into(q, w.q_use)
            nan_to_num_into(qd, w.qd_use)
            sf.supervisor_init_into(sup, w.q_use, w.qd_use, f0)
        f_use, adapt, engage, approach, fault, held = sf.screen_into(
            sup, pb.cfg, q, qd, f, pb.dt, w.q_use, w.qd_use
        )
    else:
        for i in range(pb.n):
            w.q_use[i] = q[i]
            w.qd_use[i] = qd[i]
    _controller_terms(pb, w, w.q_use, w.qd_use)
    # One law call for both controllers: sf.supervised_step_into is approach_speed, the law,
    # supervise_output and the Euler update; the plain step is the law and the update.
    v_app = sf.approach_speed(sup, pb.cfg, w.p, n_hat, approach, pb.dt) if pb.supervised else 0.0
    prd, prdd = w.law[sf.W_PRD, : pb.m], w.law[sf.W_PRDD, : pb.m]
    dF_dot, jm = law.adaptive_law_into(
        (u, w.th_dot, w.n_dot, w.s, prd, prdd),
        w.law,
        (w.M, w.C, w.g, w.p, w.J, w.Jdot),
        w.qd_use,
        f_use,
        (fr[0], fr[1], fr[2], w.pd, w.pd_dot, w.pd_ddot),
        theta,
        n_hat,
        S[i_dF],
        pb.n0,
        pb.gains,
        pb.damping,
        pb.Gamma,
        pb.Gamma_n,
        adapt,
        engage,
        v_app,
        # The compiled loop's robots are square and undamped (rho = 0): the law inverts J and
        # reads none of the resolution's arrays.
        (w.qd_use, w.qd_use, w.qd_use, 0.0),
    )
    w.flags[F_JM] = jm
    status = 0
    if pb.supervised:
        status, dF_dot = sf.supervise_output(
            u,
            w.th_dot,
            w.n_dot,
            dF_dot,
            jm,
            w.g,
            pb.damping,
            w.qd_use,
            theta,
            pb.theta_ref,
            pb.cfg,
            pb.tau_ctrl,
            (adapt, engage, approach, fault, held),
        )
    elif jm < law.SINGULARITY_TOL:
        return -1
    S[i_dF] = law.euler_update_into(
        theta,
        n_hat,
        S[i_dF],
        w.th_dot,
        w.n_dot,
        dF_dot,
        pb.dt,
        pb.n0,
        pb.Gamma_n,
        pb.gains[law.EPSILON],
        theta,
        n_hat,
    )
    return status


# --- The plant: eq (3) integrated by RK4 (plants.analytic.AnalyticPlant) ----------------------
@njit(inline="always")
def plant_accel(pb, w, stage, qd, u, t):
    """qdd of eq (3), M qdd = u - C qd - g - J^T n f, into w.qdd, from the terms in the true
    buffers (stage 0: at the sample, with the surface in w.n_s, w.p_s) or the stage buffers
    (stage 1, surface in w.n_st, w.p_st)."""
    n, d = pb.n, pb.d
    M, C, g, p, J = (w.Mt, w.Ct, w.gt, w.pt, w.Jt) if stage == 0 else (w.Ms, w.Cs, w.gs, w.ps, w.Js)
    n_s, p_s = (w.n_s, w.p_s) if stage == 0 else (w.n_st, w.p_st)
    f = force_law(stiffness_at(pb, t), deformation(pb.radius, p, n_s, p_s), pb.mu_c)
    for i in range(n):
        cq = 0.0
        for j in range(n):
            cq += C[i, j] * qd[j]
        jn = 0.0
        for j in range(d):
            jn += J[j, i] * n_s[j]
        w.rhs[i] = u[i] - cq - g[i] - jn * f
    law.solve_into(M, w.rhs, w.qdd, w.lu)


@njit(inline="always")
def plant_derivative(pb, w, x, u, t, out):
    """AnalyticPlant.derivative: out = [qd, qdd] at state x and time t."""
    n = pb.n
    q, qd = x[:n], x[n:]
    robot_terms_into(pb.robot, pb.robot_p, q, qd, w.Ms, w.Cs, w.gs, w.ps, w.Js, w.Jds)
    surface_at_into(pb, t, w.n_st, w.p_st, w.R, w.tmp)
    plant_accel(pb, w, 1, qd, u, t)
    for i in range(n):
        out[i] = qd[i]
        out[n + i] = w.qdd[i]


@njit(inline="always")
def rk4_advance(pb, w, x, u, t, h):
    """AnalyticPlant.advance: classic RK4 over h in ``substeps`` steps, u held. The first stage
    of the first step reuses the true terms and surface at the sample (the same inputs)."""
    n = pb.n
    n2 = 2 * n
    hs = h / pb.substeps
    k = w.k
    for step in range(pb.substeps):
        ti = t + step * hs
        for stage in range(4):
            if stage == 0 and step == 0:
                plant_accel(pb, w, 0, x[n:], u, t)
                for i in range(n):
                    k[0, i] = x[n + i]
                    k[0, n + i] = w.qdd[i]
                continue
            if stage == 0:
                for j in range(n2):
                    w.x_st[j] = x[j]
                ts = ti
            else:  # x + 0.5 h k1, x + 0.5 h k2, x + h k3
                c = hs if stage == 3 else 0.5 * hs
                for j in range(n2):
                    w.x_st[j] = x[j] + c * k[stage - 1, j]
                ts = ti + hs if stage == 3 else ti + 0.5 * hs
            plant_derivative(pb, w, w.x_st, u, ts, k[stage])
        for j in range(n2):
            x[j] = x[j] + (hs / 6.0) * (k[0, j] + 2.0 * k[1, j] + 2.0 * k[2, j] + k[3, j])


# --- One recorded sample: the row of simulation._record, and the online metrics --------------
@njit(inline="always")
def tangential_error(p, pd, n_s):
    """simulation._tangential_error: signed o^T dp (d = 2) or ||Q_s dp|| (d = 3)."""
    d = n_s.shape[0]
    if d == 2:
        return -n_s[1] * (p[0] - pd[0]) + n_s[0] * (p[1] - pd[1])
    ndp = 0.0
    for i in range(d):
        ndp += n_s[i] * (p[i] - pd[i])
    acc = 0.0
    for i in range(d):
        e = (p[i] - pd[i]) - n_s[i] * ndp
        acc += e * e
    return np.sqrt(acc)


@njit(inline="always")
def fill_row(pb, w, x, t, f_true, f_meas, k_s, status):
    """w.row = the recorded row at t (true state, pre-step estimates in w.est, V and W)."""
    n, m, d = pb.n, pb.m, pb.d
    (
        c_t,
        c_q,
        c_qd,
        c_p,
        c_f,
        c_fd,
        c_pd,
        c_etan,
        c_th,
        c_nh,
        c_dF,
        c_u,
        c_V,
        c_W,
        c_ns,
        c_theta,
        c_status,
        c_fmeas,
        _,
    ) = L.columns(n, m, d)
    r = w.row
    r[c_t] = t
    for i in range(n):
        r[c_q + i] = x[i]
        r[c_qd + i] = x[n + i]
        r[c_u + i] = w.u[i]
    for i in range(m):
        r[c_p + i] = w.pt[i]
        r[c_pd + i] = w.pd[i]
    r[c_f] = f_true
    r[c_fd] = w.fref[0]
    r[c_etan] = tangential_error(w.pt, w.pd, w.n_s)
    i_th, i_nh, i_dF, _, _ = L.state_layout(n, d)  # w.est: the state up to the supervisor's memory
    r[c_th], r[c_th + 1] = w.est[i_th], w.est[i_th + 1]
    for i in range(d):
        r[c_nh + i] = w.est[i_nh + i]
        r[c_ns + i] = w.n_s[i]
    r[c_dF] = w.est[i_dF]
    # V, W from the true parameters (simulation.lyapunov).
    g = pb.gains
    h, _, _ = law.force_shape(w.fref[0], w.fref[1], w.fref[2], g[law.MU])
    w.theta_true[0] = k_s ** (-1.0 / pb.mu_c)
    w.theta_true[1] = law.dot(w.n_s, w.p_s)
    dx = deformation(pb.radius, w.pt, w.n_s, w.p_s)
    dx_d = w.theta_true[0] * h
    i_pot = potential(k_s, dx, pb.mu_c) - potential(k_s, dx_d, pb.mu_c) - w.fref[0] * (dx - dx_d)
    V, W = lyapunov_terms(
        w.s,
        w.Mt,
        pb.damping,
        pb.Gamma,
        pb.Gamma_n,
        w.n_s,
        w.est[i_nh : i_nh + d],
        w.theta_true,
        w.est[i_th : i_th + 2],
        w.est[i_dF],
        dx - dx_d,
        force_law(k_s, dx, pb.mu_c) - w.fref[0],
        i_pot,
        g[law.K_F] + 1.0,
        g[law.BETA],
        g[law.GAMMA],
        True,
    )
    r[c_V] = V
    r[c_W] = W
    r[c_theta], r[c_theta + 1] = w.theta_true[0], w.theta_true[1]
    r[c_status] = status
    r[c_fmeas] = f_meas


@njit(inline="always")
def metrics_init(met):
    for i in range(met.shape[0]):
        met[i] = 0.0
    met[L.MT_MAX_DF] = -np.inf
    met[L.MT_MIN_F] = np.inf
    met[L.MT_MAX_DV] = -np.inf
    met[L.MT_MAX_KHAT] = -np.inf
    met[L.MT_FIRST_LOST_T] = np.nan


@njit(inline="always")
def metrics_update(pb, met, ring, r):
    """Fold one row into the metrics of compute_metrics (same formulas, same order)."""
    n, m, d = pb.n, pb.m, pb.d
    (
        c_t,
        c_q,
        c_qd,
        c_p,
        c_f,
        c_fd,
        c_pd,
        c_etan,
        c_th,
        c_nh,
        c_dF,
        c_u,
        c_V,
        c_W,
        c_ns,
        c_theta,
        c_status,
        c_fmeas,
        _,
    ) = L.columns(n, m, d)
    k = int(met[L.MT_SAMPLES])
    t, f, fd, e_tan, V = r[c_t], r[c_f], r[c_fd], r[c_etan], r[c_V]
    df = f - fd
    # angle between n_hat and n_s (geometry.angle_between_deg)
    ab, aa, bb = 0.0, 0.0, 0.0
    for i in range(d):
        a_i, b_i = r[c_nh + i], r[c_ns + i]
        ab += a_i * b_i
        aa += a_i * a_i
        bb += b_i * b_i
    ang = np.degrees(np.arccos(min(max(ab / (np.sqrt(aa) * np.sqrt(bb)), -1.0), 1.0)))
    if k == 0:
        met[L.MT_T_FIRST] = t
        met[L.MT_ANG_FIRST] = ang
        met[L.MT_V_FIRST] = V
    else:
        dV = V - met[L.MT_V_LAST]
        if np.isnan(dV):
            met[L.MT_DV_NAN] = 1.0
        elif dV > met[L.MT_MAX_DV]:
            met[L.MT_MAX_DV] = dV
    met[L.MT_V_LAST] = V
    if np.isnan(V):
        met[L.MT_V_NAN] = 1.0
    elif abs(V) > met[L.MT_MAX_ABS_V]:
        met[L.MT_MAX_ABS_V] = abs(V)
    met[L.MT_T_LAST] = t
    if abs(df) >= pb.force_band * fd:
        met[L.MT_FORCE_SETTLE] = t
    if abs(e_tan) >= pb.tangential_band:
        met[L.MT_TAN_SETTLE] = t
    if ang >= 1.0:
        met[L.MT_NORMAL_SETTLE] = t
    met[L.MT_ANG_LAST] = ang
    if df > met[L.MT_MAX_DF]:
        met[L.MT_MAX_DF] = df
    if t >= 0.5 and abs(df) > met[L.MT_MAX_ABS_DF_05]:
        met[L.MT_MAX_ABS_DF_05] = abs(df)
    met[L.MT_ETAN_LAST] = e_tan
    if not f > 0.0:  # a NaN force is no evidence of contact
        if met[L.MT_CONTACT_LOST] == 0.0:
            met[L.MT_FIRST_LOST_T] = t
        met[L.MT_CONTACT_LOST] = 1.0
    if f < met[L.MT_MIN_F]:
        met[L.MT_MIN_F] = f
    u = r[c_u : c_u + n]
    if sf.all_finite(u):
        for i in range(n):
            if abs(u[i]) > met[L.MT_MAX_ABS_U]:
                met[L.MT_MAX_ABS_U] = abs(u[i])
    else:
        met[L.MT_NONFINITE_U] += 1.0
    th0, mu = r[c_th], pb.gains[law.MU]
    if th0 > 0:  # numpy's power takes x ** -1.0 as 1 / x: so does this, for mu = 1
        k_hat = 1.0 / abs(th0) if mu == 1.0 else abs(th0) ** (-mu)
    else:
        k_hat = np.inf
    if k_hat > met[L.MT_MAX_KHAT]:
        met[L.MT_MAX_KHAT] = k_hat
    met[L.MT_TH0_LAST] = th0
    met[L.MT_TH1_LAST] = r[c_th + 1]
    if pb.wrapped and not np.isfinite(r[c_fmeas]):
        met[L.MT_NONFINITE_FMEAS] += 1.0
    if not (
        np.isfinite(f)
        and np.isfinite(e_tan)
        and sf.all_finite(r[c_p : c_p + m])
        and sf.all_finite(r[c_q : c_q + 2 * n])
        and sf.all_finite(r[c_nh : c_nh + d])
        and sf.all_finite(r[c_th : c_th + 2])
        and np.isfinite(r[c_dF])
    ):
        met[L.MT_NONFINITE_SERIES] += 1.0
    code = int(r[c_status])
    met[L.MT_STATUS + (code if 0 <= code < L.N_STATUS else L.N_STATUS)] += 1.0
    j = k % ring.shape[0]
    ring[j, 0], ring[j, 1], ring[j, 2], ring[j, 3], ring[j, 4] = t, df, fd, ang, e_tan
    met[L.MT_SAMPLES] = k + 1


@njit(inline="always")
def metrics_finish(met, ring, force_window):
    """The windowed metrics from the ring of the last samples: rms force error over the last
    2 s; over the last ``force_window`` s the largest |f - f_d| / |f_d|, and the largest and
    the RMS normal-angle error and |e_tan|."""
    k = int(met[L.MT_SAMPLES])
    rows = min(k, ring.shape[0])
    t_last = met[L.MT_T_LAST]
    ss, cnt, rel = 0.0, 0, -np.inf
    a_max, a_ss, e_max, e_ss, n_w = -np.inf, 0.0, -np.inf, 0.0, 0
    for j in range(rows):
        t, df, fd = ring[j, 0], ring[j, 1], ring[j, 2]
        if t >= t_last - L.RMS_WINDOW_S:
            ss += df * df
            cnt += 1
        if t >= t_last - force_window:
            v = abs(df) / abs(fd)
            if v > rel or np.isnan(v):
                rel = v
            ang, e = ring[j, 3], abs(ring[j, 4])
            a_max = ang if ang > a_max or np.isnan(ang) else a_max
            e_max = e if e > e_max or np.isnan(e) else e_max
            a_ss += ang * ang
            e_ss += e * e
            n_w += 1
    met[L.MT_RMS_LAST2] = np.sqrt(ss / cnt) if cnt > 0 else np.nan
    met[L.MT_MAX_REL_WINDOW] = rel
    met[L.MT_ANG_WIN_MAX] = a_max
    met[L.MT_ANG_WIN_RMS] = np.sqrt(a_ss / n_w) if n_w > 0 else np.nan
    met[L.MT_ETAN_WIN_MAX] = e_max
    met[L.MT_ETAN_WIN_RMS] = np.sqrt(e_ss / n_w) if n_w > 0 else np.nan
    met[L.MT_RING_ROWS] = rows


# --- The closed loop -------------------------------------------------------------------------
@register_jitable
def prepare(P):
    """One run's buffers (the only allocations of a run): (scr, S, x, delay_line, ring)."""
    pb = unpack(P)
    n, d = pb.n, pb.d
    scr = np.zeros(scratch_len(n, pb.m, d))
    S = np.empty(L.state_len(n, d))
    L.initial_state_into(pb, S)
    x = np.empty(2 * n)
    x[:n] = pb.q0
    x[n:] = pb.qd0
    return scr, S, x, np.zeros(pb.delay + 1), np.empty((max(pb.window, 1), L.RING_COLS))


# closed_loop's stride for one controller step (controller_step) instead of a run.
STEP_ONLY = -1
# closed_loop's stride for a run on a MuJoCo plant (mujoco_loop), which the vector mj describes
# (:mod:`._mjcalls`): mj[MJ_MEASURE] and mj[MJ_AFTER] are the addresses of two compiled
# functions (:mod:`.mujoco_native`; see :func:`._mjcalls.call_measure` and
# :func:`._mjcalls.call_after`), and the rest of mj is theirs.
MUJOCO = -2


@njit(cache=True, nogil=True, _nrt=False)
def closed_loop(pb, w, S, x, delay_line, ring, rec, stride, met, info, f_step, t_step, mj):
    """simulation._simulate_sampled for the unpacked problem pb with the buffers w: every
    ``stride``-th sample into a column of rec (ncols, rows), or with stride 0 nothing recorded
    and the metrics accumulated on the fly into met; how the run ended into info.

    With stride STEP_ONLY it makes one controller step instead, for :func:`controller_step`: the
    measurement is x = (q, qd) and the force f_step at t_step, the torque goes into w.u and the
    status into info[0]. With stride MUJOCO the plant is MuJoCo (the loop of
    :mod:`.mujoco_loop`): each sample a function at mj[MJ_MEASURE] makes MuJoCo's forward pass,
    reads the joint state into x and records it, with the state S, into column k of rec, and
    returns the force; the controller step runs as with STEP_ONLY; a function at mj[MJ_AFTER]
    records the torque, the force and the status and, but after the last column of rec, runs
    the period's physics steps and says whether the state stays finite and slow. The MuJoCo
    code is theirs, compiled apart: in this loop it is two calls in branches the other strides
    do not take. The controller step is written once in this function,
    so that numba compiles the law and the defences once for every entry point (they are most
    of the compile time).

    Compiled without numba's runtime (``_nrt=False``): nothing in here allocates or counts
    references, and the kernels are inlined (no calls in the period loop but MuJoCo's), which is what makes a
    period cost under a microsecond rather than ten. The caller makes pb and w (views need the
    runtime); numba's IR inliner is kept out of functions that run with it. Passing pb and w
    costs about a microsecond per call, which a run pays once and a controller step each time.
    """
    n, d = pb.n, pb.d
    n_est = L.state_layout(n, d)[3]  # the state up to the supervisor's memory
    metrics_init(met)
    for i in range(info.shape[0]):
        info[i] = 0.0
    dt, duration, jitter = pb.dt, pb.duration, pb.jitter
    outcome = L.OUT_OK
    step_only = stride == STEP_ONLY
    mujoco = stride == MUJOCO
    if mujoco and not mjc.mujoco_vector_fits(mj, n, S.shape[0], rec):
        raise ValueError("a MuJoCo run needs its MuJoCo vector mj, for its n, state and record")
    t, k, rows, samples = t_step if step_only else 0.0, 0, 0, 0
    while True:
        q, qd = x[:n], x[n:]
        f_in = f_step
        if mujoco:  # MuJoCo's reading, as a step from Python gets it
            f_in = mjc.call_measure(
                int(mj[mjc.MJ_MEASURE]), mj.ctypes.data, x.ctypes.data, S.ctypes.data, rec.ctypes.data, k
            )
        if step_only or mujoco:  # the measurement is given: no plant, nothing true to reuse
            f_true, f_meas, k_s = f_in, f_in, 0.0
            for i in range(n):
                w.qm[i] = q[i]
                w.qdm[i] = qd[i]
            w.flags[F_TRUE_TERMS] = 0.0
        else:
            # What the robot reports (plant.measure) and the truth (for the record).
            robot_terms_into(pb.robot, pb.robot_p, q, qd, w.Mt, w.Ct, w.gt, w.pt, w.Jt, w.Jdt)
            surface_at_into(pb, t, w.n_s, w.p_s, w.R, w.tmp)
            k_s = stiffness_at(pb, t)
            f_true = force_law(k_s, deformation(pb.radius, w.pt, w.n_s, w.p_s), pb.mu_c)
            if pb.sensed:
                f_meas = sensor_reading(
                    f_true, q, qd, k, pb.sensor_seed, pb.sp, pb.bursts, delay_line, w.qm, w.qdm
                )
                w.flags[F_TRUE_TERMS] = 1.0 if (_same(w.qm, q) and _same(w.qdm, qd)) else 0.0
            else:
                f_meas = f_true
                for i in range(n):
                    w.qm[i] = q[i]
                    w.qdm[i] = qd[i]
                w.flags[F_TRUE_TERMS] = 1.0
        for i in range(n_est):  # the estimates before the step, for the record
            w.est[i] = S[i]
        status = controller_update(pb, w, S, w.qm, w.qdm, f_meas, t, w.u)
        if step_only:
            info[0] = status
            return
        if status < 0:
            outcome = L.OUT_SINGULAR
            info[L.I_JM] = w.flags[F_JM]
            for i in range(n):
                info[L.I_Q + i] = w.qm[i]
            break
        samples += 1
        if mujoco:  # the record, and MuJoCo's steps but after the last column
            last = k == rec.shape[1] - 1
            ok = mjc.call_after(
                int(mj[mjc.MJ_AFTER]), mj.ctypes.data, w.u.ctypes.data, rec.ctypes.data, k, f_in, status, last
            )
            if last:
                break
            k += 1
            t = k * dt
            if not ok:
                outcome = L.OUT_DIVERGED
                break
            continue
        # with stride 0 the metrics on the fly and nothing recorded, else every stride-th row
        # recorded (the metrics then come from the result); fill_row is written once
        if stride == 0 or (k % stride == 0 and rows < rec.shape[1]):
            fill_row(pb, w, x, t, f_true, f_meas, k_s, status)
            if stride == 0:
                metrics_update(pb, met, ring, w.row)
            else:
                for j in range(w.row.shape[0]):  # column-major: each series is a contiguous row
                    rec[j, rows] = w.row[j]
                rows += 1
        if t >= duration - 1e-9:
            break
        h = (
            dt
            if jitter == 0
            else dt * (1.0 + jitter * (2.0 * uniform_draw(pb.jitter_seed, k, JITTER_STREAM) - 1.0))
        )
        h = min(h, duration - t) if duration - t > 1e-9 else h
        for i in range(n):  # plants.sensors.Saturated
            lim = pb.tau_act[i]
            w.ua[i] = lim if w.u[i] > lim else (-lim if w.u[i] < -lim else w.u[i])
        rk4_advance(pb, w, x, w.ua, t, h)
        k += 1
        t = k * dt if jitter == 0 and h == dt else t + h  # a clipped last period ends at the duration
        fast = False
        for i in range(n):
            if not abs(x[n + i]) < pb.divergence_speed:
                fast = True
        if not sf.all_finite(x) or fast:
            outcome = L.OUT_DIVERGED
            break
    if stride == 0:
        metrics_finish(met, ring, pb.force_window)
    info[L.I_OUTCOME] = outcome
    info[L.I_ROWS] = rows
    info[L.I_SAMPLES] = samples
    info[L.I_T_STOP] = t


@njit(cache=True, nogil=True)
def run_one(P, rec, stride, met, info, mj):
    """One run of the problem vector P (see :func:`closed_loop`; mj: empty except with stride
    MUJOCO)."""
    scr, S, x, delay_line, ring = prepare(P)
    pb = unpack(P)
    w, _ = carve(scr, pb.n, pb.m, pb.d)
    closed_loop(pb, w, S, x, delay_line, ring, rec, stride, met, info, 0.0, 0.0, mj)


@register_jitable
def step_len(n, m, d):
    """What :func:`controller_step` needs of its scratch beyond :func:`carve`'s buffers: the
    measured state, closed_loop's info, metrics and ring, a delay line."""
    return 2 * n + L.info_len(n) + L.N_METRICS + L.RING_COLS + 1


@njit(cache=True, nogil=True, _nrt=False)
def controller_step(P, S, scr, q, qd, f, t, u):
    """One controller step from Python: measurement (q, qd, f) at time t in, torque into u,
    estimates advanced in S. Returns the status (-1: singular Jacobian, plain controller).
    scr: :func:`scratch_size` zeros, kept between steps."""
    pb = unpack_inline(P)
    n = pb.n
    w, o = carve_inline(scr, n, pb.m, pb.d)
    x = scr[o : o + 2 * n]
    o += 2 * n
    info = scr[o : o + L.info_len(n)]
    o += L.info_len(n)
    met = scr[o : o + L.N_METRICS]
    o += L.N_METRICS
    ring = scr[o : o + L.RING_COLS].reshape((1, L.RING_COLS))
    delay_line = scr[o + L.RING_COLS : o + L.RING_COLS + 1]
    rec = scr[o:o].reshape((1, 0))
    for i in range(n):
        x[i] = q[i]
        x[n + i] = qd[i]
    # np.int64: a plain int, not the literal -1 (for which numba would compile a second copy)
    closed_loop(pb, w, S, x, delay_line, ring, rec, np.int64(STEP_ONLY), met, info, f, t, scr[o:o])
    for i in range(n):
        u[i] = w.u[i]
    return int(info[0])


@njit(cache=True, nogil=True)
def scratch_size(n, m, d):
    return scratch_len(n, m, d) + step_len(n, m, d)
