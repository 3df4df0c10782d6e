"""The vectorised loop for the 3-axis Cartesian robot: the plain case of :mod:`.lanes` in 3-D.

The same SIMD lanes over the batch and the same one-array layout as :mod:`.lanes`: this
module's rows extend those of :mod:`.lanes` (they start at :data:`.lanes.N_ROWS`), and it shares
that module's rows of the metrics, the stop and the ring, so that :func:`.lanes.fold` folds a
sample into the metrics and :func:`.lanes.finish_block` finishes them as for the planar arm.

Scope: the 3-axis Cartesian robot (``robots.CartesianRobot`` with three axes: M = diag(masses),
C = 0, g = (0, 0, m3 g0), J = I), the controller's model the plant's robot, a flat surface without
events, any force-law exponent mu, references made of Constant and Sinusoid terms (two per
signal at most), the plain :class:`AdaptiveController`, an actuator limit, no sensor models and
no timing jitter: what :func:`.blocks.plain_support` takes. J = I is never singular.

No equation of the controller is written here: the law, its Euler update and V are those of
``controller/law.py`` and ``simulation.lyapunov_terms`` as :mod:`._cart3` specialises them (the
robot's constant entries as constants), and the plant's M qdd = rhs is ``law.solve_into``'s
Cramer rule on the diagonal M, as :mod:`._cart3` traces it. ``tests/test_lanes.py`` pins this loop
to the per-run loop (the same outcome and stop, 1e-9 relative on the metrics).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..controller import law
from . import _cache  # noqa: F401  (the dependency-aware cache locators, before @njit)
from . import lanes as Ln
from . import layout as L
from ._cart3 import adaptive_law_cart3, euler_update_cart3, lyapunov_cart3, solve_cart3
from .lanes import LANES, N_REF_TERMS, TERM_LEN, _finite, _references, _set
from .loop import force_law, potential

# --- Rows after lanes.N_ROWS: the parameters, the references, the state ----------------------
(
    C_M1,
    C_M2,
    C_M3,
    C_G3,
    C_OX,
    C_OY,
    C_OZ,
    C_NS0,
    C_NS1,
    C_NS2,
    C_PS0,
    C_PS1,
    C_PS2,
    C_RADIUS,
    C_K,
    C_THT0,
    C_THT1,
    C_ALPHA,
    C_BETA,
    C_GAMMA,
    C_KF,
    C_EPS,
    C_R,
    C_D00,
    C_D01,
    C_D02,
    C_D10,
    C_D11,
    C_D12,
    C_D20,
    C_D21,
    C_D22,
    C_G_0,
    C_G_1,
    C_GN0,
    C_GN1,
    C_GN2,
    C_N00,
    C_N01,
    C_N02,
    C_TAU0,
    C_TAU1,
    C_TAU2,
    C_VMAX,
    C_MU,
    C_MUC,
) = range(Ln.N_ROWS, Ln.N_ROWS + 46)
# C_G3 = m3 g0 (the kernel's g[2]); C_THT0, C_THT1: contact.theta and n_s . p_s.
# References: channel 0 is f_d, 1 to 3 are p_d; N_REF_TERMS terms of TERM_LEN rows each, as in
# lanes (see lanes.T_SIN ...).
C_REF = C_MUC + 1
N_CHANNELS = 4
(C_Q1, C_Q2, C_Q3, C_QD1, C_QD2, C_QD3, C_TH0, C_TH1, C_NH0, C_NH1, C_NH2, C_DF, C_UA1, C_UA2, C_UA3) = range(
    C_REF + N_CHANNELS * N_REF_TERMS * TERM_LEN, C_REF + N_CHANNELS * N_REF_TERMS * TERM_LEN + 15
)
C_REFS = C_UA3 + 1  # the references at the sample: (y, y', y'') per channel
N_ROWS = C_REFS + 3 * N_CHANNELS  # then the ring: window * RING_COLS rows


@njit(inline="always", error_model="numpy")
def _row(Z, r, b):
    return Z[r * LANES + b]


@njit(inline="always", error_model="numpy")
def _tip(Z, b, q1, q2, q3):
    """robots.kernels.cartesian_terms_into's p = offset + q."""
    return _row(Z, C_OX, b) + q1, _row(Z, C_OY, b) + q2, _row(Z, C_OZ, b) + q3


@njit(inline="always", error_model="numpy")
def fixed_surface(Z, b):
    """Lane b's fixed surface (n_s, p_s, k_s) as 7 values."""
    ns0, ns1, ns2 = _row(Z, C_NS0, b), _row(Z, C_NS1, b), _row(Z, C_NS2, b)
    ps0, ps1, ps2 = _row(Z, C_PS0, b), _row(Z, C_PS1, b), _row(Z, C_PS2, b)
    return ns0, ns1, ns2, ps0, ps1, ps2, _row(Z, C_K, b)


@njit(inline="always", error_model="numpy")
def force_at(Z, b, px, py, pz, surface, power):
    """(dx, f) at the tip p: loop.deformation and loop.force_law on the surface (n_s, p_s, k_s) =
    (ns0, ns1, ns2, ps0, ps1, ps2, k_s)."""
    ns0, ns1, ns2, ps0, ps1, ps2, k_s = surface
    acc = 0.0 + ns0 * (ps0 - px)
    acc += ns1 * (ps1 - py)
    acc += ns2 * (ps2 - pz)
    dx = _row(Z, C_RADIUS, b) - acc
    return dx, force_law(k_s, dx, _row(Z, C_MUC, b) if power else 1.0)


@njit(inline="always", error_model="numpy")
def _accel(Z, b, q1, q2, q3, qd1, qd2, qd3, u1, u2, u3, power):
    """:func:`accel_at` on the lane's fixed surface."""
    return accel_at(Z, b, q1, q2, q3, qd1, qd2, qd3, u1, u2, u3, fixed_surface(Z, b), power)


@njit(inline="always", error_model="numpy")
def accel_at(Z, b, q1, q2, q3, qd1, qd2, qd3, u1, u2, u3, surface, power):
    """qdd of eq (3), M qdd = u - C qd - g - J^T n f (loop.plant_accel with the robot's terms:
    C = 0, g = (0, 0, m3 g0), J = I; the zeros multiplied as the per-run loop multiplies them),
    on the surface (n_s, p_s, k_s) = (ns0, ns1, ns2, ps0, ps1, ps2, k_s)."""
    ns0, ns1, ns2 = surface[0], surface[1], surface[2]
    px, py, pz = _tip(Z, b, q1, q2, q3)
    _, f = force_at(Z, b, px, py, pz, surface, power)
    cq = 0.0 + 0.0 * qd1 + 0.0 * qd2 + 0.0 * qd3  # (C qd)_i, the same sum for every i
    jn1 = 0.0 + 1.0 * ns0 + 0.0 * ns1 + 0.0 * ns2
    jn2 = 0.0 + 0.0 * ns0 + 1.0 * ns1 + 0.0 * ns2
    jn3 = 0.0 + 0.0 * ns0 + 0.0 * ns1 + 1.0 * ns2
    r1 = u1 - cq - 0.0 - jn1 * f
    r2 = u2 - cq - 0.0 - jn2 * f
    r3 = u3 - cq - _row(Z, C_G3, b) - jn3 * f
    return solve_cart3((_row(Z, C_M1, b), _row(Z, C_M2, b), _row(Z, C_M3, b)), (r1, r2, r3))


@njit(inline="always", error_model="numpy")
def tangential_error(p, pd, ns):
    """loop.tangential_error for d = 3: ||Q_s (p - p_d)||, Q_s = I - n_s n_s^T."""
    e0, e1, e2 = p[0] - pd[0], p[1] - pd[1], p[2] - pd[2]
    ndp = 0.0 + ns[0] * e0 + ns[1] * e1 + ns[2] * e2
    t0, t1, t2 = e0 - ns[0] * ndp, e1 - ns[1] * ndp, e2 - ns[2] * ndp
    return np.sqrt(0.0 + t0 * t0 + t1 * t1 + t2 * t2)


@njit(inline="always", error_model="numpy")
def row_checks(nh, ns, u, p, q, qd, dF):
    """What the metrics read of a recorded row (loop.fill_row, n = d = 3) besides its values:
    the cosine of the angle between n_hat and n_s, max |u|, whether u is finite, whether the
    series (p, q, qd, n_hat, delta_F) are."""
    ab = 0.0 + nh[0] * ns[0] + nh[1] * ns[1] + nh[2] * ns[2]
    aa = 0.0 + nh[0] * nh[0] + nh[1] * nh[1] + nh[2] * nh[2]
    bb = 0.0 + ns[0] * ns[0] + ns[1] * ns[1] + ns[2] * ns[2]
    u_abs = max(max(abs(u[0]), abs(u[1])), abs(u[2]))
    u_finite = _finite(u[0]) & _finite(u[1]) & _finite(u[2])
    finite = (
        Ln.series_finite2(p[0], p[1], q[0], q[1], qd[0], qd[1], nh[0], nh[1], dF)
        & _finite(p[2])
        & _finite(q[2])
        & _finite(qd[2])
        & _finite(nh[2])
    )
    return Ln.cos_angle(ab, aa, bb), u_abs, u_finite, finite


@njit(inline="always", error_model="numpy")
def _control(Z, b, t, dt, cos1, last, power):
    """The sample at time t of lane b: measure, control, fold the row into the metrics, leave
    the limited torque for :func:`_plant_step`. The arithmetic of loop.closed_loop for the
    problems this loop covers; a stopped lane (Z_ALIVE = 0) keeps its state."""
    nz = Ln.keep_zero(dt)
    alive = Z[Ln.Z_ALIVE * LANES + b] > 0.0
    q1, q2, q3 = _row(Z, C_Q1, b), _row(Z, C_Q2, b), _row(Z, C_Q3, b)
    qd1, qd2, qd3 = _row(Z, C_QD1, b), _row(Z, C_QD2, b), _row(Z, C_QD3, b)
    th0, th1 = _row(Z, C_TH0, b), _row(Z, C_TH1, b)
    nh0, nh1, nh2, dF = _row(Z, C_NH0, b), _row(Z, C_NH1, b), _row(Z, C_NH2, b), _row(Z, C_DF, b)

    # The truth at the sample (the controller's model is the same robot, the measurement exact).
    px, py, pz = _tip(Z, b, q1, q2, q3)
    dx_true, f = force_at(Z, b, px, py, pz, fixed_surface(Z, b), power)
    ns0, ns1, ns2 = _row(Z, C_NS0, b), _row(Z, C_NS1, b), _row(Z, C_NS2, b)
    k_s = _row(Z, C_K, b)
    mu_c = _row(Z, C_MUC, b) if power else 1.0

    fd, fd_dot, fd_ddot = _references(Z, b, C_REFS)  # (lanes.references_pass left them)
    pd0, pdd0, pddd0 = _references(Z, b, C_REFS + 3)
    pd1, pdd1, pddd1 = _references(Z, b, C_REFS + 6)
    pd2, pdd2, pddd2 = _references(Z, b, C_REFS + 9)

    mu = _row(Z, C_MU, b) if power else 1.0
    beta, gamma, k_f, eps = _row(Z, C_BETA, b), _row(Z, C_GAMMA, b), _row(Z, C_KF, b), _row(Z, C_EPS, b)
    D = (
        _row(Z, C_D00, b),
        _row(Z, C_D01, b),
        _row(Z, C_D02, b),
        _row(Z, C_D10, b),
        _row(Z, C_D11, b),
        _row(Z, C_D12, b),
        _row(Z, C_D20, b),
        _row(Z, C_D21, b),
        _row(Z, C_D22, b),
    )
    G = (_row(Z, C_G_0, b), _row(Z, C_G_1, b))
    Gn = (_row(Z, C_GN0, b), _row(Z, C_GN1, b), _row(Z, C_GN2, b))
    n0 = (_row(Z, C_N00, b), _row(Z, C_N01, b), _row(Z, C_N02, b))
    m123 = (_row(Z, C_M1, b), _row(Z, C_M2, b), _row(Z, C_M3, b))
    (u1, u2, u3, thd0, thd1, nd0, nd1, nd2, dF_dot, s0, s1, s2, _, _, _, _, _, _, _) = adaptive_law_cart3(
        (*m123, _row(Z, C_G3, b), px, py, pz),
        (qd1, qd2, qd3),
        f,
        (fd, fd_dot, fd_ddot, pd0, pd1, pd2, pdd0, pdd1, pdd2, pddd0, pddd1, pddd2),
        (th0, th1),
        (nh0, nh1, nh2),
        dF,
        n0,
        (_row(Z, C_ALPHA, b), beta, gamma, k_f, eps, mu, _row(Z, C_R, b)),
        D,
        G,
        Gn,
    )
    th0_n, th1_n, nh0_n, nh1_n, nh2_n, dF_n = euler_update_cart3(
        (th0, th1), (nh0, nh1, nh2), dF, (thd0, thd1), (nd0, nd1, nd2), dF_dot, dt, n0, Gn, eps
    )

    # The recorded row's V (loop.fill_row), e_tan (loop.tangential_error, d = 3), the metrics.
    df = f - fd
    e_tan = tangential_error((px, py, pz), (pd0, pd1, pd2), (ns0, ns1, ns2))
    tht0, tht1 = _row(Z, C_THT0, b), _row(Z, C_THT1, b)
    h, _, _ = law.force_shape(fd, fd_dot, fd_ddot, mu)
    dx_d = tht0 * h
    i_pot = potential(k_s, dx_true, mu_c) - potential(k_s, dx_d, mu_c) - fd * (dx_true - dx_d)
    V, _ = lyapunov_cart3(
        (s0, s1, s2),
        m123,
        D,
        G,
        Gn,
        (ns0, ns1, ns2),
        (nh0, nh1, nh2),
        (tht0, tht1),
        (th0, th1),
        dF,
        dx_true - dx_d,
        df,
        i_pot,
        k_f + 1.0,
        beta,
        gamma,
    )
    cang, u_abs, u_finite, finite = row_checks(
        (nh0, nh1, nh2), (ns0, ns1, ns2), (u1, u2, u3), (px, py, pz), (q1, q2, q3), (qd1, qd2, qd3), dF
    )
    record = alive  # J = I: the plain controller never stops at a singular Jacobian
    th = (th0, th1)
    Ln.fold(Z, b, record, t, f, fd, df, e_tan, cang, V, u_abs, u_finite, th, mu, f, finite, cos1, 0, 1, nz)
    _set(Z, Ln.Z_TSTOP * LANES + b, t, record & last, nz)
    _set(Z, C_TH0 * LANES + b, th0_n, record, nz)
    _set(Z, C_TH1 * LANES + b, th1_n, record, nz)
    _set(Z, C_NH0 * LANES + b, nh0_n, record, nz)
    _set(Z, C_NH1 * LANES + b, nh1_n, record, nz)
    _set(Z, C_NH2 * LANES + b, nh2_n, record, nz)
    _set(Z, C_DF * LANES + b, dF_n, record, nz)
    # The torque the plant gets (plants.sensors.Saturated).
    tau0, tau1, tau2 = _row(Z, C_TAU0, b), _row(Z, C_TAU1, b), _row(Z, C_TAU2, b)
    Z[C_UA1 * LANES + b] = tau0 if u1 > tau0 else (-tau0 if u1 < -tau0 else u1)
    Z[C_UA2 * LANES + b] = tau1 if u2 > tau1 else (-tau1 if u2 < -tau1 else u2)
    Z[C_UA3 * LANES + b] = tau2 if u3 > tau2 else (-tau2 if u3 < -tau2 else u3)


@njit(inline="always", error_model="numpy")
def _plant_step(Z, b, hs, final, t_next, power):
    """One RK4 step of eq (3) over hs for lane b, the torque held (AnalyticPlant.advance; its
    first stage recomputes the sample's terms, which cost nothing here). After the ``final``
    step, a non-finite or too fast joint state stops the lane as diverged."""
    nz = Ln.keep_zero(hs)
    go = Z[Ln.Z_ALIVE * LANES + b] > 0.0
    x0, x1, x2 = _row(Z, C_Q1, b), _row(Z, C_Q2, b), _row(Z, C_Q3, b)
    x3, x4, x5 = _row(Z, C_QD1, b), _row(Z, C_QD2, b), _row(Z, C_QD3, b)
    u1, u2, u3 = _row(Z, C_UA1, b), _row(Z, C_UA2, b), _row(Z, C_UA3, b)
    a0, a1, a2 = _accel(Z, b, x0, x1, x2, x3, x4, x5, u1, u2, u3, power)
    k10, k11, k12, k13, k14, k15 = x3, x4, x5, a0, a1, a2
    c = 0.5 * hs
    y0, y1, y2 = x0 + c * k10, x1 + c * k11, x2 + c * k12
    y3, y4, y5 = x3 + c * k13, x4 + c * k14, x5 + c * k15
    a0, a1, a2 = _accel(Z, b, y0, y1, y2, y3, y4, y5, u1, u2, u3, power)
    k20, k21, k22, k23, k24, k25 = y3, y4, y5, a0, a1, a2
    y0, y1, y2 = x0 + c * k20, x1 + c * k21, x2 + c * k22
    y3, y4, y5 = x3 + c * k23, x4 + c * k24, x5 + c * k25
    a0, a1, a2 = _accel(Z, b, y0, y1, y2, y3, y4, y5, u1, u2, u3, power)
    k30, k31, k32, k33, k34, k35 = y3, y4, y5, a0, a1, a2
    y0, y1, y2 = x0 + hs * k30, x1 + hs * k31, x2 + hs * k32
    y3, y4, y5 = x3 + hs * k33, x4 + hs * k34, x5 + hs * k35
    a0, a1, a2 = _accel(Z, b, y0, y1, y2, y3, y4, y5, u1, u2, u3, power)
    w6 = hs / 6.0
    x0 = x0 + w6 * (k10 + 2.0 * k20 + 2.0 * k30 + y3)
    x1 = x1 + w6 * (k11 + 2.0 * k21 + 2.0 * k31 + y4)
    x2 = x2 + w6 * (k12 + 2.0 * k22 + 2.0 * k32 + y5)
    x3 = x3 + w6 * (k13 + 2.0 * k23 + 2.0 * k33 + a0)
    x4 = x4 + w6 * (k14 + 2.0 * k24 + 2.0 * k34 + a1)
    x5 = x5 + w6 * (k15 + 2.0 * k25 + 2.0 * k35 + a2)
    _set(Z, C_Q1 * LANES + b, x0, go, nz)
    _set(Z, C_Q2 * LANES + b, x1, go, nz)
    _set(Z, C_Q3 * LANES + b, x2, go, nz)
    _set(Z, C_QD1 * LANES + b, x3, go, nz)
    _set(Z, C_QD2 * LANES + b, x4, go, nz)
    _set(Z, C_QD3 * LANES + b, x5, go, nz)
    vmax = _row(Z, C_VMAX, b)
    ok = _finite(x0) & _finite(x1) & _finite(x2) & _finite(x3) & _finite(x4) & _finite(x5)
    ok = ok & (abs(x3) < vmax) & (abs(x4) < vmax) & (abs(x5) < vmax)
    diverged = go & final & (not ok)
    _set(Z, Ln.Z_OUTCOME * LANES + b, float(L.OUT_DIVERGED), diverged, nz)
    _set(Z, Ln.Z_TSTOP * LANES + b, t_next, diverged, nz)
    _set(Z, Ln.Z_ALIVE * LANES + b, 0.0, diverged, nz)


# lanes' period loop on this module's lanes and rows (nterms: the most reference terms a channel
# of the block has). Returns the periods run.
@njit(inline="always")
def _no_terms(Z, b):
    """Nothing: the Cartesian robot's terms are recomputed in each stage (see _plant_step)."""


_LOOP = (_control, _plant_step, C_REF, C_REFS, N_CHANNELS, N_ROWS, _no_terms)
_run = Ln.period_loop(*_LOOP, False, "lanes_cart_loop")
_run_pow = Ln.period_loop(*_LOOP, True, "lanes_cart_loop_pow")


@njit(cache=True, nogil=True, error_model="numpy", _nrt=False, fastmath={"contract"})
def run_block(Z, dt, duration, substeps, window, cos1, nterms):
    """:func:`_run` for blocks whose lanes all have mu = 1 (the loop without a call)."""
    return _run(Z, dt, duration, substeps, window, cos1, nterms)


@njit(cache=True, nogil=True, error_model="numpy", _nrt=False, fastmath={"contract"})
def run_block_pow(Z, dt, duration, substeps, window, cos1, nterms):
    """:func:`_run` for blocks with a force-law exponent mu != 1 (compiled on first use)."""
    return _run_pow(Z, dt, duration, substeps, window, cos1, nterms)


def warm_up(plain: bool = True, power: bool = False) -> None:
    """Load (or compile) this module's block loops: mu = 1 (``plain``) and mu != 1 (``power``)."""
    Ln.warm_up(plain=False, power=False)  # the shared finish
    Z = np.zeros((N_ROWS + L.RING_COLS) * LANES)  # the parameters, state, metrics and a one-row ring
    for fn, wanted in ((run_block, plain), (run_block_pow, power)):
        if wanted and not fn.signatures:
            fn(Z, 1.0, 0.0, 1, 1, 0.0, N_REF_TERMS)
