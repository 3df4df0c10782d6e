"""The vectorised loop for the 3-axis Cartesian robot beyond the plain case: :mod:`.lanes_full`
in 3-D.

What :mod:`.lanes_full` runs for the planar arm, this module runs for the 3-axis Cartesian robot
(``robots.CartesianRobot`` with three axes, the controller's model the plant's robot), in the
same SIMD lanes: the force sensor and encoders, the supervised controller, contact events (the
surface rotations about their axes, by Rodrigues' formula as ``loop.rotation_into`` builds it,
the shifts and the stiffness changes), timing jitter, every reference kind the compiled loops
evaluate, and any force-law exponent (one compiled loop, which calls pow, for every mu).

Its rows extend :mod:`.lanes_cart`'s (the robot's parameters and state, at the same rows), which
extend :mod:`.lanes`'s (the metrics, the stop and the ring, folded by :func:`.lanes.fold` and
finished by :func:`.lanes.finish_block`). The period loop is :func:`.lanes_full.full_period_loop`
with this module's lane functions, and its scalar pre-pass (the sensor draws, the jittered
period, the references) is :func:`.lanes_full.prepass`; the supervisor's force screen, approach
point and memory are :mod:`.lanes_full`'s n-free functions. The law is
``._cart3.adaptive_law_cart3_blended``, generated from ``law.adaptive_law_into`` like the
planar arm's. What is written here for n = 3 is the joint state's screen, the output defences
(safe torque, saturation, leakage) and the surface events in 3-D: ``tests/test_lanes_full.py``
pins every feature to the per-run loop.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..controller import law
from ..controller import safety as sf
from . import _cache  # noqa: F401  (the dependency-aware cache locators, before @njit)
from . import lanes as Ln
from . import lanes_cart as C
from . import layout as L
from ._cart3 import adaptive_law_cart3_blended, euler_update_cart3, lyapunov_cart3
from .lanes import LANES, _finite, _set, sincos
from .lanes_full import (
    N_ROT,
    N_SHIFT,
    N_STIFF,
    SHIFT_LEN,
    STIFF_LEN,
    _nan_to_num,
    _quantise,
    _rows,
    approach_point,
    end_sample,
    full_period_loop,
    screen_force,
    store_supervisor,
    warm_up_block,
)
from .loop import potential

ROT_LEN = 10  # start, duration, rate, has_pivot, the pivot (3), the unit axis (3)

_NAMES = (
    # supervisor configuration (safety.C_*), its torque limits, theta_ref; the filter's a
    *[f"CFG{i}" for i in range(sf.N_CFG)],
    "SUPERVISED",
    "TAUC0",
    "TAUC1",
    "TAUC2",
    "THREF0",
    "THREF1",
    "FILTER_A",
    # sensors
    "SENSED",
    "BIAS",
    "RES",
    "ENCRES",
    "JIT",
    # the surface's events
    *[f"ROT{e}_{j}" for e in range(N_ROT) for j in range(ROT_LEN)],
    *[f"SHIFT{e}_{j}" for e in range(N_SHIFT) for j in range(SHIFT_LEN)],
    *[f"STIFF{e}_{j}" for e in range(N_STIFF) for j in range(STIFF_LEN)],
    # state: the lane's clock and period, the supervisor's memory and the last valid joint state
    "T",
    "H",
    *[f"SUP{i}" for i in range(sf.SUP_HEAD)],
    "QL1",
    "QL2",
    "QL3",
    "QDL1",
    "QDL2",
    "QDL3",
    # the period's draws, the reading before and after the delay line, the references at the
    # lane's time (f_d, f_d', f_d'', p_d, p_d', p_d''), the surface at the last surface pass
    "DNF",
    "DSP",
    "DROP",
    "DV1",
    "DV2",
    "DV3",
    "FNOW",
    "FDEL",
    *[f"REF{i}" for i in range(12)],
    "SNS0",
    "SNS1",
    "SNS2",
    "SPS0",
    "SPS1",
    "SPS2",
    "SK",
    "STHT",
    # the RK4 stages: the last stage's derivative, and the weighted sum of the derivatives
    *[f"K{i}" for i in range(6)],
    *[f"ACC{i}" for i in range(6)],
)
R, N_ROWS = _rows(_NAMES, C.N_ROWS)
F_CFG, F_SUPERVISED, F_FILTER_A, F_SENSED = R["CFG0"], R["SUPERVISED"], R["FILTER_A"], R["SENSED"]
F_TAUC0, F_THREF0 = R["TAUC0"], R["THREF0"]
F_BIAS, F_RES, F_ENCRES, F_JIT = R["BIAS"], R["RES"], R["ENCRES"], R["JIT"]
F_ROT, F_SHIFT, F_STIFF = R["ROT0_0"], R["SHIFT0_0"], R["STIFF0_0"]
F_T, F_H, F_SUP, F_QL1, F_QDL1 = R["T"], R["H"], R["SUP0"], R["QL1"], R["QDL1"]
F_DNF, F_DV1, F_FNOW, F_FDEL, F_REF = R["DNF"], R["DV1"], R["FNOW"], R["FDEL"], R["REF0"]
F_SNS0, F_SPS0, F_SK, F_STHT = R["SNS0"], R["SPS0"], R["SK"], R["STHT"]
F_K0, F_ACC0 = R["K0"], R["ACC0"]
assert (F_H, F_DV1, F_QDL1, F_QL1) == (F_T + 1, F_DNF + 3, F_QL1 + 3, F_SUP + sf.SUP_HEAD)
__all__ = ["N_ROWS", "ROT_LEN", "run_block_pow", "warm_up"]


@njit(inline="always", error_model="numpy")
def _row(Z, r, b):
    return Z[r * LANES + b]


@njit(inline="always", error_model="numpy")
def _kk(a, c, w):
    """One entry of (1 - c) K K as loop.rotation_into sums it: row a of K, column c."""
    return 0.0 + (w * a[0]) * c[0] + (w * a[1]) * c[1] + (w * a[2]) * c[2]


@njit(inline="always", error_model="numpy")
def _rodrigues(kx, ky, kz, s, c):
    """loop.rotation_into for d = 3: R = I + s K + (1 - c) K K about the unit axis k, its entries
    row by row."""
    w = 1.0 - c
    K0, K1, K2 = (0.0, -kz, ky), (kz, 0.0, -kx), (-ky, kx, 0.0)
    c0, c1, c2 = (0.0, kz, -ky), (-kz, 0.0, kx), (ky, -kx, 0.0)  # the columns of K
    return (
        ((1.0 + s * K0[0]) + _kk(K0, c0, w)),
        ((0.0 + s * K0[1]) + _kk(K0, c1, w)),
        ((0.0 + s * K0[2]) + _kk(K0, c2, w)),
        ((0.0 + s * K1[0]) + _kk(K1, c0, w)),
        ((1.0 + s * K1[1]) + _kk(K1, c1, w)),
        ((0.0 + s * K1[2]) + _kk(K1, c2, w)),
        ((0.0 + s * K2[0]) + _kk(K2, c0, w)),
        ((0.0 + s * K2[1]) + _kk(K2, c1, w)),
        ((1.0 + s * K2[2]) + _kk(K2, c2, w)),
    )


@njit(inline="always", error_model="numpy")
def _surface(Z, b, t):
    """contact.ContactModel.surface_at and stiffness_at for d = 3 (loop.surface_at_into's order):
    the rotations in order, then the shifts, the normal renormalised when any applied; the last
    stiffness change at or before t. Returns (n_s, p_s, k_s, theta0 = k_s^(-1/mu)) as 8 values."""
    n0, n1, n2 = _row(Z, C.C_NS0, b), _row(Z, C.C_NS1, b), _row(Z, C.C_NS2, b)
    p0, p1, p2 = _row(Z, C.C_PS0, b), _row(Z, C.C_PS1, b), _row(Z, C.C_PS2, b)
    changed = False
    for e in range(N_ROT):
        o = (F_ROT + e * ROT_LEN) * LANES + b
        start, dur, rate = Z[o], Z[o + LANES], Z[o + 2 * LANES]
        on = t > start
        s, c = sincos(rate * (min(t, start + dur) - start))
        has_pivot = Z[o + 3 * LANES] > 0.0
        pv0, pv1, pv2 = Z[o + 4 * LANES], Z[o + 5 * LANES], Z[o + 6 * LANES]
        R00, R01, R02, R10, R11, R12, R20, R21, R22 = _rodrigues(
            Z[o + 7 * LANES], Z[o + 8 * LANES], Z[o + 9 * LANES], s, c
        )
        v0, v1, v2 = (pv0, pv1, pv2) if has_pivot else (p0, p1, p2)
        e0, e1, e2 = p0 - v0, p1 - v1, p2 - v2
        rn0 = 0.0 + R00 * n0 + R01 * n1 + R02 * n2
        rn1 = 0.0 + R10 * n0 + R11 * n1 + R12 * n2
        rn2 = 0.0 + R20 * n0 + R21 * n1 + R22 * n2
        rp0 = 0.0 + R00 * e0 + R01 * e1 + R02 * e2
        rp1 = 0.0 + R10 * e0 + R11 * e1 + R12 * e2
        rp2 = 0.0 + R20 * e0 + R21 * e1 + R22 * e2
        n0, n1, n2 = (rn0, rn1, rn2) if on else (n0, n1, n2)
        p0, p1, p2 = (v0 + rp0, v1 + rp1, v2 + rp2) if on else (p0, p1, p2)
        changed = changed | on
    for e in range(N_SHIFT):
        o = (F_SHIFT + e * SHIFT_LEN) * LANES + b
        start, dur, dist = Z[o], Z[o + LANES], Z[o + 2 * LANES]
        on = (start <= t) & (t < start + dur)
        p0, p1, p2 = (p0 + dist * n0, p1 + dist * n1, p2 + dist * n2) if on else (p0, p1, p2)
        changed = changed | on
    norm = np.sqrt(0.0 + n0 * n0 + n1 * n1 + n2 * n2)
    n0, n1, n2 = (n0 / norm, n1 / norm, n2 / norm) if changed else (n0, n1, n2)
    k_s, tht0 = _row(Z, C.C_K, b), _row(Z, C.C_THT0, b)
    for e in range(N_STIFF):
        o = (F_STIFF + e * STIFF_LEN) * LANES + b
        on = t >= Z[o]
        k_e, tht_e = Z[o + LANES], Z[o + 2 * LANES]
        k_s = k_e if on else k_s
        tht0 = tht_e if on else tht0
    return n0, n1, n2, p0, p1, p2, k_s, tht0


@njit(inline="always", error_model="numpy")
def _put_surface(Z, b, surface):
    n0, n1, n2, p0, p1, p2, k_s, tht0 = surface
    Z[F_SNS0 * LANES + b], Z[(F_SNS0 + 1) * LANES + b], Z[(F_SNS0 + 2) * LANES + b] = n0, n1, n2
    Z[F_SPS0 * LANES + b], Z[(F_SPS0 + 1) * LANES + b], Z[(F_SPS0 + 2) * LANES + b] = p0, p1, p2
    Z[F_SK * LANES + b], Z[F_STHT * LANES + b] = k_s, tht0


@njit(inline="always", error_model="numpy")
def _surface_into(Z, b, t):
    """Lane b's surface at t (:func:`_surface`) into its surface rows."""
    _put_surface(Z, b, _surface(Z, b, t))


@njit(inline="always", error_model="numpy")
def _fixed_surface(Z, b):
    """The fixed surface into lane b's surface rows (what _surface gives where no event applies)."""
    _put_surface(Z, b, (*C.fixed_surface(Z, b), _row(Z, C.C_THT0, b)))


@njit(inline="always", error_model="numpy")
def _surface_rows(Z, b):
    """The surface the last pass left in lane b's rows: (n_s, p_s, k_s, theta0) as 8 values."""
    return (
        _row(Z, F_SNS0, b),
        _row(Z, F_SNS0 + 1, b),
        _row(Z, F_SNS0 + 2, b),
        _row(Z, F_SPS0, b),
        _row(Z, F_SPS0 + 1, b),
        _row(Z, F_SPS0 + 2, b),
        _row(Z, F_SK, b),
        _row(Z, F_STHT, b),
    )


@njit(inline="always", error_model="numpy")
def _clip(u, tc):
    return tc if u > tc else (-tc if u < -tc else u)


@njit(inline="always", error_model="numpy")
def _control(Z, b, dt, duration, cos1, delay, power):
    """The sample of lane b at its time: measure (sensors), screen and supervise, the law, the
    defences, the Euler update, the record folded into the metrics; the torque the plant gets.
    loop.closed_loop's arithmetic for n = m = d = 3; every store a select on the lane being
    alive."""
    nz = Ln.keep_zero(dt)
    alive = Z[Ln.Z_ALIVE * LANES + b] > 0.0
    t = _row(Z, F_T, b)
    q1, q2, q3 = _row(Z, C.C_Q1, b), _row(Z, C.C_Q2, b), _row(Z, C.C_Q3, b)
    qd1, qd2, qd3 = _row(Z, C.C_QD1, b), _row(Z, C.C_QD2, b), _row(Z, C.C_QD3, b)
    th0, th1 = _row(Z, C.C_TH0, b), _row(Z, C.C_TH1, b)
    nh0, nh1, nh2, dF = _row(Z, C.C_NH0, b), _row(Z, C.C_NH1, b), _row(Z, C.C_NH2, b), _row(Z, C.C_DF, b)

    # The truth at the sample.
    px, py, pz = C._tip(Z, b, q1, q2, q3)
    ns0, ns1, ns2, ps0, ps1, ps2, k_s, tht0 = _surface_rows(Z, b)  # at t (the period's pass)
    dx_true, f_true = C.force_at(Z, b, px, py, pz, (ns0, ns1, ns2, ps0, ps1, ps2, k_s), power)
    mu_c = _row(Z, C.C_MUC, b) if power else 1.0

    # What the robot reports (plants.sensors.sensor_reading; the draws made by the pre-pass).
    f_s = f_true + _row(Z, F_BIAS, b)
    f_s = f_s + _row(Z, F_DNF, b)
    f_s = f_s + _row(Z, F_DNF + 1, b)
    f_s = _quantise(f_s, _row(Z, F_RES, b))
    Z[F_FNOW * LANES + b] = f_s
    f_del = _row(Z, F_FDEL, b)  # (loaded before it is selected, as every value here)
    f_read = f_del if delay > 0 else f_s
    f_m = np.nan if _row(Z, F_DNF + 2, b) > 0.0 else f_read
    sensed = _row(Z, F_SENSED, b) > 0.0
    f_meas = f_m if sensed else f_true
    enc = _row(Z, F_ENCRES, b)
    qm1, qm2, qm3 = _quantise(q1, enc), _quantise(q2, enc), _quantise(q3, enc)
    qdm1 = qd1 + _row(Z, F_DV1, b)
    qdm2 = qd2 + _row(Z, F_DV1 + 1, b)
    qdm3 = qd3 + _row(Z, F_DV1 + 2, b)

    # The supervisor (safety.supervisor_init_into, screen_into, approach_speed), n = 3.
    sup = _row(Z, F_SUPERVISED, b) > 0.0
    so = F_SUP * LANES + b
    cf = F_CFG * LANES + b
    init = Z[so + sf.S_INIT * LANES] == 0.0
    ql1, ql2, ql3 = _row(Z, F_QL1, b), _row(Z, F_QL1 + 1, b), _row(Z, F_QL1 + 2, b)
    qdl1, qdl2, qdl3 = _row(Z, F_QDL1, b), _row(Z, F_QDL1 + 1, b), _row(Z, F_QDL1 + 2, b)
    ql1, ql2, ql3 = (_nan_to_num(qm1), _nan_to_num(qm2), _nan_to_num(qm3)) if init else (ql1, ql2, ql3)
    qdl1, qdl2, qdl3 = (
        (_nan_to_num(qdm1), _nan_to_num(qdm2), _nan_to_num(qdm3)) if init else (qdl1, qdl2, qdl3)
    )
    valid_q = _finite(qm1) & _finite(qm2) & _finite(qm3) & _finite(qdm1) & _finite(qdm2) & _finite(qdm3)
    held, is_fault, approach, adapt, mem = screen_force(
        Z, so, cf, init, f_meas, valid_q, dt, _row(Z, F_FILTER_A, b)
    )
    qu1, qu2, qu3 = (qm1, qm2, qm3) if valid_q else (ql1, ql2, ql3)
    qdu1, qdu2, qdu3 = (qdm1, qdm2, qdm3) if valid_q else (qdl1, qdl2, qdl3)
    ql1, ql2, ql3, qdl1, qdl2, qdl3 = qu1, qu2, qu3, qdu1, qdu2, qdu3
    # the plain controller: the measurement as it is
    qu1, qu2, qu3 = (qu1, qu2, qu3) if sup else (qm1, qm2, qm3)
    qdu1, qdu2, qdu3 = (qdu1, qdu2, qdu3) if sup else (qdm1, qdm2, qdm3)
    f_use = mem[0] if sup else f_meas
    adapt = adapt if sup else 1.0
    engage = mem[6] if sup else 1.0

    # The controller's model at the joint state it uses (the same robot: the same terms).
    pxc, pyc, pzc = C._tip(Z, b, qu1, qu2, qu3)
    depth = (0.0 + nh0 * pxc + nh1 * pyc + nh2 * pzc) / np.sqrt(0.0 + nh0 * nh0 + nh1 * nh1 + nh2 * nh2)
    v_app, mem = approach_point(Z, cf, depth, approach, mem, dt)
    v_app = v_app if sup else 0.0

    ro = F_REF * LANES + b  # the references at the lane's time (the pre-pass's rows)
    fd, fd_dot, fd_ddot = Z[ro], Z[ro + LANES], Z[ro + 2 * LANES]
    pd = (Z[ro + 3 * LANES], Z[ro + 4 * LANES], Z[ro + 5 * LANES])
    pdd = (Z[ro + 6 * LANES], Z[ro + 7 * LANES], Z[ro + 8 * LANES])
    pddd = (Z[ro + 9 * LANES], Z[ro + 10 * LANES], Z[ro + 11 * LANES])

    mu = _row(Z, C.C_MU, b) if power else 1.0
    beta, gamma, k_f, eps = (
        _row(Z, C.C_BETA, b),
        _row(Z, C.C_GAMMA, b),
        _row(Z, C.C_KF, b),
        _row(Z, C.C_EPS, b),
    )
    D = (
        _row(Z, C.C_D00, b),
        _row(Z, C.C_D01, b),
        _row(Z, C.C_D02, b),
        _row(Z, C.C_D10, b),
        _row(Z, C.C_D11, b),
        _row(Z, C.C_D12, b),
        _row(Z, C.C_D20, b),
        _row(Z, C.C_D21, b),
        _row(Z, C.C_D22, b),
    )
    G = (_row(Z, C.C_G_0, b), _row(Z, C.C_G_1, b))
    Gn = (_row(Z, C.C_GN0, b), _row(Z, C.C_GN1, b), _row(Z, C.C_GN2, b))
    n0 = (_row(Z, C.C_N00, b), _row(Z, C.C_N01, b), _row(Z, C.C_N02, b))
    m123 = (_row(Z, C.C_M1, b), _row(Z, C.C_M2, b), _row(Z, C.C_M3, b))
    g3 = _row(Z, C.C_G3, b)
    (u1, u2, u3, thd0, thd1, nd0, nd1, nd2, dF_dot, s0, s1, s2, _, _, _, _, _, _, jm) = (
        adaptive_law_cart3_blended(
            (*m123, g3, pxc, pyc, pzc),
            (qdu1, qdu2, qdu3),
            f_use,
            (fd, fd_dot, fd_ddot, *pd, *pdd, *pddd),
            (th0, th1),
            (nh0, nh1, nh2),
            dF,
            n0,
            (_row(Z, C.C_ALPHA, b), beta, gamma, k_f, eps, mu, _row(Z, C.C_R, b)),
            D,
            G,
            Gn,
            adapt,
            engage,
            v_app,
        )
    )
    singular = jm < law.SINGULARITY_TOL  # (J = I: never)

    # The defences on the law's output (safety.supervise_output), n = 3: g = (0, 0, m3 g0).
    status = (sf.APPROACH if engage == 0.0 else sf.REENGAGE) if approach else sf.ADAPTING
    bad = is_fault | singular | (not (_finite(u1) & _finite(u2) & _finite(u3)))
    safe1 = ((0.0 - D[0] * qdu1) - D[1] * qdu2) - D[2] * qdu3
    safe2 = ((0.0 - D[3] * qdu1) - D[4] * qdu2) - D[5] * qdu3
    safe3 = ((g3 - D[6] * qdu1) - D[7] * qdu2) - D[8] * qdu3
    safe_ok = _finite(safe1) & _finite(safe2) & _finite(safe3)
    safe1, safe2, safe3 = (safe1, safe2, safe3) if safe_ok else (0.0, 0.0, 0.0)
    u1s, u2s, u3s = (safe1, safe2, safe3) if bad else (u1, u2, u3)
    thd0s, thd1s = (thd0 * 0.0, thd1 * 0.0) if bad else (thd0, thd1)
    nd0s, nd1s, nd2s = (nd0 * 0.0, nd1 * 0.0, nd2 * 0.0) if bad else (nd0, nd1, nd2)
    dF_dots = 0.0 if bad else dF_dot
    status = sf.FAULT if bad else (sf.HOLD if held else status)
    tc0, tc1, tc2 = _row(Z, F_TAUC0, b), _row(Z, F_TAUC0 + 1, b), _row(Z, F_TAUC0 + 2, b)
    sat = (u1s > tc0) | (u1s < -tc0) | (u2s > tc1) | (u2s < -tc1) | (u3s > tc2) | (u3s < -tc2)
    u1s, u2s, u3s = _clip(u1s, tc0), _clip(u2s, tc1), _clip(u3s, tc2)
    dF_dots = 0.0 if sat & (Z[cf + sf.C_ANTIWINDUP * LANES] > 0.0) else dF_dots
    status = sf.SATURATED if sat & (status == sf.ADAPTING) else status
    leak = Z[cf + sf.C_LEAK * LANES]
    leaking = (leak > 0.0) & (adapt > 0.0)
    thr0, thr1 = _row(Z, F_THREF0, b), _row(Z, F_THREF0 + 1, b)
    thd0s = thd0s - leak * (th0 - thr0) if leaking else thd0s
    thd1s = thd1s - leak * (th1 - thr1) if leaking else thd1s
    u1, u2, u3 = (u1s, u2s, u3s) if sup else (u1, u2, u3)
    thd0, thd1 = (thd0s, thd1s) if sup else (thd0, thd1)
    nd0, nd1, nd2 = (nd0s, nd1s, nd2s) if sup else (nd0, nd1, nd2)
    dF_dot = dF_dots if sup else dF_dot
    code = status if sup else 0
    th0_n, th1_n, nh0_n, nh1_n, nh2_n, dF_n = euler_update_cart3(
        (th0, th1), (nh0, nh1, nh2), dF, (thd0, thd1), (nd0, nd1, nd2), dF_dot, dt, n0, Gn, eps
    )

    # The record (loop.fill_row: the truth at t, the estimates before the step) into the metrics.
    df = f_true - fd
    e_tan = C.tangential_error((px, py, pz), pd, (ns0, ns1, ns2))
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
        (tht0, 0.0 + ns0 * ps0 + ns1 * ps1 + ns2 * ps2),
        (th0, th1),
        dF,
        dx_true - dx_d,
        df,
        i_pot,
        k_f + 1.0,
        beta,
        gamma,
    )
    cang, u_abs, u_finite, finite = C.row_checks(
        (nh0, nh1, nh2), (ns0, ns1, ns2), (u1, u2, u3), (px, py, pz), (q1, q2, q3), (qd1, qd2, qd3), dF
    )
    stop = alive & singular & (not sup)  # the plain controller stops at a singular J
    record = alive & (not stop)
    Ln.fold(
        Z,
        b,
        record,
        t,
        f_true,
        fd,
        df,
        e_tan,
        cang,
        V,
        u_abs,
        u_finite,
        (th0, th1),
        mu,
        f_meas,
        finite,
        cos1,
        code,
        L.N_STATUS,
        nz,
    )
    end_sample(Z, b, stop, record, t, duration, jm, nz)
    _set(Z, C.C_TH0 * LANES + b, th0_n, record, nz)
    _set(Z, C.C_TH1 * LANES + b, th1_n, record, nz)
    _set(Z, C.C_NH0 * LANES + b, nh0_n, record, nz)
    _set(Z, C.C_NH1 * LANES + b, nh1_n, record, nz)
    _set(Z, C.C_NH2 * LANES + b, nh2_n, record, nz)
    _set(Z, C.C_DF * LANES + b, dF_n, record, nz)
    # the supervisor's memory (written only for the supervised controller that recorded)
    keep = record & sup
    store_supervisor(Z, so, mem, keep, nz)
    _set(Z, F_QL1 * LANES + b, ql1, keep, nz)
    _set(Z, (F_QL1 + 1) * LANES + b, ql2, keep, nz)
    _set(Z, (F_QL1 + 2) * LANES + b, ql3, keep, nz)
    _set(Z, F_QDL1 * LANES + b, qdl1, keep, nz)
    _set(Z, (F_QDL1 + 1) * LANES + b, qdl2, keep, nz)
    _set(Z, (F_QDL1 + 2) * LANES + b, qdl3, keep, nz)
    # The torque the plant gets (plants.sensors.Saturated).
    Z[C.C_UA1 * LANES + b] = _clip(u1, _row(Z, C.C_TAU0, b))
    Z[C.C_UA2 * LANES + b] = _clip(u2, _row(Z, C.C_TAU1, b))
    Z[C.C_UA3 * LANES + b] = _clip(u3, _row(Z, C.C_TAU2, b))


@njit(inline="always", error_model="numpy")
def _no_terms(Z, b, stage, substeps):
    """Nothing: the Cartesian robot's terms are computed in each stage (see _plant_stage)."""


@njit(inline="always", error_model="numpy")
def _plant_stage(Z, b, stage, final, substeps, k, dt, power):
    """One stage of one RK4 step of eq (3) over hs = h / substeps for lane b, as
    :func:`.lanes_full._plant_stage` makes it for the planar arm: the stage point from the K
    rows, the surface its pass left in the rows, the derivative into the K and ACC rows, and
    after the fourth stage the state; after the last step the clock and the divergence test."""
    nz = Ln.keep_zero(dt)
    go = Z[Ln.Z_ALIVE * LANES + b] > 0.0
    t, h = _row(Z, F_T, b), _row(Z, F_H, b)
    hs = h / substeps
    x0, x1, x2 = _row(Z, C.C_Q1, b), _row(Z, C.C_Q2, b), _row(Z, C.C_Q3, b)
    x3, x4, x5 = _row(Z, C.C_QD1, b), _row(Z, C.C_QD2, b), _row(Z, C.C_QD3, b)
    ko = F_K0 * LANES + b
    c = hs if stage == 3 else 0.5 * hs
    first = stage == 0
    # (every value loaded before it is selected: a load inside a branch keeps the loop scalar)
    k0, k1, k2 = Z[ko], Z[ko + LANES], Z[ko + 2 * LANES]
    k3, k4, k5 = Z[ko + 3 * LANES], Z[ko + 4 * LANES], Z[ko + 5 * LANES]
    y0, y1, y2 = (x0, x1, x2) if first else (x0 + c * k0, x1 + c * k1, x2 + c * k2)
    y3, y4, y5 = (x3, x4, x5) if first else (x3 + c * k3, x4 + c * k4, x5 + c * k5)
    surface = _surface_rows(Z, b)  # at the stage's time (its surface pass)
    u1, u2, u3 = _row(Z, C.C_UA1, b), _row(Z, C.C_UA2, b), _row(Z, C.C_UA3, b)
    a0, a1, a2 = C.accel_at(Z, b, y0, y1, y2, y3, y4, y5, u1, u2, u3, surface[:7], power)
    Z[ko], Z[ko + LANES], Z[ko + 2 * LANES] = y3, y4, y5
    Z[ko + 3 * LANES], Z[ko + 4 * LANES], Z[ko + 5 * LANES] = a0, a1, a2
    ao = F_ACC0 * LANES + b
    w = 1.0 if stage == 0 or stage == 3 else 2.0
    c0, c1, c2 = Z[ao], Z[ao + LANES], Z[ao + 2 * LANES]
    c3, c4, c5 = Z[ao + 3 * LANES], Z[ao + 4 * LANES], Z[ao + 5 * LANES]
    s0, s1, s2 = (y3, y4, y5) if first else (c0 + w * y3, c1 + w * y4, c2 + w * y5)
    s3, s4, s5 = (a0, a1, a2) if first else (c3 + w * a0, c4 + w * a1, c5 + w * a2)
    Z[ao], Z[ao + LANES], Z[ao + 2 * LANES] = s0, s1, s2
    Z[ao + 3 * LANES], Z[ao + 4 * LANES], Z[ao + 5 * LANES] = s3, s4, s5
    # After the fourth stage the state advances; after the last step's, the clock and the
    # divergence test. Every store a select.
    adv = go & (stage == 3)
    w6 = hs / 6.0
    n0, n1, n2 = x0 + w6 * s0, x1 + w6 * s1, x2 + w6 * s2
    n3, n4, n5 = x3 + w6 * s3, x4 + w6 * s4, x5 + w6 * s5
    _set(Z, C.C_Q1 * LANES + b, n0, adv, nz)
    _set(Z, C.C_Q2 * LANES + b, n1, adv, nz)
    _set(Z, C.C_Q3 * LANES + b, n2, adv, nz)
    _set(Z, C.C_QD1 * LANES + b, n3, adv, nz)
    _set(Z, C.C_QD2 * LANES + b, n4, adv, nz)
    _set(Z, C.C_QD3 * LANES + b, n5, adv, nz)
    vmax = _row(Z, C.C_VMAX, b)
    ok = _finite(n0) & _finite(n1) & _finite(n2) & _finite(n3) & _finite(n4) & _finite(n5)
    ok = ok & (abs(n3) < vmax) & (abs(n4) < vmax) & (abs(n5) < vmax)
    t_next = (k + 1) * dt if (_row(Z, F_JIT, b) == 0.0) & (h == dt) else t + h
    _set(Z, F_T * LANES + b, t_next, adv & final, nz)
    diverged = adv & final & (not ok)
    _set(Z, Ln.Z_OUTCOME * LANES + b, float(L.OUT_DIVERGED), diverged, nz)
    _set(Z, Ln.Z_TSTOP * LANES + b, t_next, diverged, nz)
    _set(Z, Ln.Z_ALIVE * LANES + b, 0.0, diverged, nz)


# One compiled loop for every exponent: the one that calls pow. With mu = 1 its pow calls give
# the per-run loop's numbers (which calls pow with mu at run time too), at about 0.85 times the
# speed of a loop with mu = 1 folded in (see docs/performance.md); that second loop would cost
# a minute of compile time on a cold cache, for a case no shipped campaign has.
_run_pow = full_period_loop(
    _control,
    _fixed_surface,
    _surface_into,
    _no_terms,
    _plant_stage,
    (N_ROWS, 3, F_SENSED, F_DNF, F_T, F_H, F_REF, F_FNOW, F_FDEL),
    True,
    "lanes_full_cart_loop_pow",
)


@njit(cache=True, nogil=True, error_model="numpy", _nrt=False, fastmath={"contract"})
def run_block_pow(Z, S, FR, PR, scr, dt, duration, substeps, window, cos1, delay, shared, events):
    """The period loop (:func:`.lanes_full.full_period_loop`) for any force-law exponent mu.
    The arrays as :func:`.lanes_full.run_block`'s, scr (12,). Returns the periods run."""
    return _run_pow(Z, S, FR, PR, scr, dt, duration, substeps, window, cos1, delay, shared, events)


def warm_up(plain: bool = True, power: bool = False) -> None:
    """Load (or compile) this loop's compiled function before threads race for it (one for
    every exponent: ``plain`` and ``power`` are the other loops' flags, either loads it)."""
    Ln.warm_up(plain=False, power=False)
    if plain or power:
        warm_up_block(run_block_pow, N_ROWS, 3)
