"""The closed loop vectorised across runs: SIMD lanes over the batch dimension.

:mod:`.loop` runs one scenario at a time, about 0.7 us per control period. Here a *block* of
:data:`LANES` runs of the same shape (same rate, duration and plant substeps) advances one
period at a time, the runs side by side: every quantity of one run is a scalar, every period
is one loop over the block's lanes, and that loop holds no call, only arithmetic and selects,
so LLVM compiles it to vector instructions (AVX-512 or AVX2 lanes). Two things make that
possible: sine and cosine are computed by :func:`sincos`, a polynomial (the library's sin and
cos are calls, which keep a loop scalar), and all state lives in one flat array indexed
``Z[row * LANES + lane]``, which LLVM can prove free of overlaps between rows. The entry points
let LLVM fuse a * b + c into one multiply-add (``fastmath={"contract"}``, nothing else of
fast-math): a fifth faster, and a difference to the per-run loop at the level of round-off.

Scope (the common campaign case): the planar two-link arm (plant and controller model the
same arm), a flat surface without events, any force-law exponent mu (mu = 1 is the fast case:
mu != 1 calls pow, which LLVM runs lane by lane), references made of Constant and Sinusoid terms
(two per signal at most), the plain :class:`AdaptiveController`, an actuator limit, no sensor
models, no timing jitter. :func:`lane_support` says why a problem is outside
it; the ``lanes`` engine of :func:`adaptive_contact.run` sends those runs to the per-run loop.

No equation of the controller is written here. The law, its Euler update and V are
``controller/law.py``'s ``adaptive_law_into`` and ``euler_update_into`` and
``simulation.lyapunov_terms`` as :mod:`._planar` specialises them to scalars (generated from
those kernels by :mod:`._specialise`: the same operations in the same order, each branch on data
a select; ``tests/test_layout.py`` checks the file is up to date and agrees with the kernels bit
for bit); the robot terms are the shared
:func:`~adaptive_contact.robots.kernels.planar2_terms_cs`; the metrics are those of
:func:`.loop.metrics_update`. ``tests/test_lanes.py`` pins this loop to the per-run loop and to
the readable path (1e-9 relative on the series' metrics, the same outcome and stop).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit

from ..controller import law
from ..robots.kernels import planar2_terms_cs
from ..vmath import SINCOS_MAX_ARG, sincos  # noqa: F401  (re-exported for the loops and blocks)
from . import _cache  # noqa: F401  (the dependency-aware cache locators, before @njit)
from . import layout as L
from ._planar import adaptive_law_planar, euler_update_planar, lyapunov_planar
from .loop import force_law, metrics_finish, potential

LANES = 32  # runs per block: a multiple of the vector width (8 doubles with AVX-512)

# sin and cos as vectorisable arithmetic: vmath.sincos (SINCOS_MAX_ARG bounds its argument).


# --- The block's one array Z[row * LANES + lane]: parameters, state, metrics, ring ------------
# One array, so that LLVM sees a single object whose rows it can prove apart (separate arrays
# would need run-time overlap checks, more than it will emit). The parameter rows first:
(
    P_L1,
    P_L2,
    P_M1,
    P_M2,
    P_LC1,
    P_LC2,
    P_I1,
    P_I2,
    P_G0,
    P_BX,
    P_BY,
    P_NS0,
    P_NS1,
    P_PS0,
    P_PS1,
    P_RADIUS,
    P_K,
    P_THT0,
    P_THT1,
    P_ALPHA,
    P_BETA,
    P_GAMMA,
    P_KF,
    P_EPS,
    P_R,
    P_D00,
    P_D01,
    P_D10,
    P_D11,
    P_G_0,
    P_G_1,
    P_GN0,
    P_GN1,
    P_N00,
    P_N01,
    P_TAU0,
    P_TAU1,
    P_FBAND,
    P_TBAND,
    P_VMAX,
    P_WRAPPED,
    P_MU,
    P_MUC,
) = range(43)
# P_MU: the controller's force-law exponent (gains[MU]), P_MUC: the contact's.
# Reference terms: channel 0 is f_d, 1 and 2 are p_d; two terms per channel; per term
# (sinusoid flag, offset, a, a omega, -a omega^2, omega, phase). A Constant is (0, value, 0...).
N_REF_TERMS = 2
TERM_LEN = 7
P_REF = 43
(T_SIN, T_OFF, T_A, T_AW, T_AW2, T_W, T_PH) = range(TERM_LEN)
N_PARAMS = P_REF + 3 * N_REF_TERMS * TERM_LEN

# --- Rows of the state, after the parameters in the same array --------------------------------
(
    Z_Q1,
    Z_Q2,
    Z_QD1,
    Z_QD2,
    Z_TH0,
    Z_TH1,
    Z_NH0,
    Z_NH1,
    Z_DF,
    Z_ALIVE,
    Z_OUTCOME,
    Z_TSTOP,
    Z_JM,
    Z_QS1,
    Z_QS2,
    Z_UA1,
    Z_UA2,
    Z_RT,
    Z_RDF,
    Z_RFD,
    Z_RANG,
    Z_RET,
    Z_REC,
) = range(N_PARAMS, N_PARAMS + 23)
# Z_RT ... Z_RET, Z_REC: the sample's (t, f - f_d, f_d, cos of the normal-angle error, e_tan) for
# the ring, and whether it counts.
Z_TERMS = N_PARAMS + 23  # the 14 robot terms at the sample (M00 ... J11), reused by the first RK4 stage
Z_REFS = Z_TERMS + 14  # the references at the sample: (y, y', y'') per channel, 3 channels
Z_MET = Z_REFS + 9  # then the metrics vector of layout.MT_* (angles as cosines until the end)
N_ROWS = Z_MET + L.N_METRICS  # then the ring: window * RING_COLS rows


@njit(inline="always", error_model="numpy")
def references_shared(Z, ref_row, channels):
    """Whether every lane's reference terms (``channels`` channels from row ref_row on) equal
    lane 0's, so that one evaluation serves the block (compared as values: a sum starts at
    +0.0, so a term of -0.0 and one of +0.0 give the same bits)."""
    for r in range(ref_row, ref_row + channels * N_REF_TERMS * TERM_LEN):
        v = Z[r * LANES]
        for b in range(1, LANES):
            if Z[r * LANES + b] != v:
                return False
    return True


@njit(inline="always", error_model="numpy")
def references_pass(Z, t, ref_row, out_row, channels, nterms, shared):
    """Every lane's references at t into rows out_row ...: (y, y', y'') per channel, the
    channels' terms from row ref_row on (N_REF_TERMS per channel, TERM_LEN rows each; see T_SIN
    ...). trajectories.Sum of Constant / Sinusoid terms, the sums in loop.reference_at's order,
    over the first ``nterms`` terms of each channel: the most any lane of the block has (a
    lane's further terms are zero rows, which add +0.0 to a sum that starts at +0.0: nothing).
    Where the lanes' references are the same (``shared``, :func:`references_shared`; the
    lanes share one clock), lane 0's are evaluated and copied to the others: the same
    operations, so the same bits. Every row offset is a constant of the compiled loop (an offset
    known only at run time makes LLVM check the rows for overlaps before it vectorises)."""
    lanes = 1 if shared else LANES
    if nterms == 1:
        for b in range(lanes):
            _channels_into(Z, b, t, ref_row, out_row, channels, False)
    else:
        for b in range(lanes):
            _channels_into(Z, b, t, ref_row, out_row, channels, True)
    if shared:
        for r in range(out_row * LANES, (out_row + 3 * channels) * LANES, LANES):
            v = Z[r]
            for b in range(1, LANES):
                Z[r + b] = v


@njit(inline="always", error_model="numpy")
def _channels_into(Z, b, t, ref_row, out_row, channels, two):
    """Lane b's (y, y', y'') of every channel at t (see references_pass): its first term, and
    its second where ``two``."""
    for ch in range(channels):
        o = (ref_row + ch * N_REF_TERMS * TERM_LEN) * LANES + b
        y, yd, ydd = _reference_term(Z, o, t)
        y, yd, ydd = 0.0 + y, 0.0 + yd, 0.0 + ydd
        if two:
            y2, yd2, ydd2 = _reference_term(Z, o + TERM_LEN * LANES, t)
            y, yd, ydd = y + y2, yd + yd2, ydd + ydd2
        out = (out_row + 3 * ch) * LANES + b
        Z[out], Z[out + LANES], Z[out + 2 * LANES] = y, yd, ydd


@njit(inline="always", error_model="numpy")
def _reference_term(Z, o, t):
    """(y, y', y'') of one lane's term at row offset o (see references_pass). Every load is
    made whatever the term's kind (a load under a select is a masked load)."""
    is_sin = Z[o + T_SIN * LANES] > 0.0
    s, c = sincos(Z[o + T_W * LANES] * t + Z[o + T_PH * LANES])
    off, a = Z[o + T_OFF * LANES], Z[o + T_A * LANES]
    aw, aw2 = Z[o + T_AW * LANES], Z[o + T_AW2 * LANES]
    return ((off + a * s) if is_sin else off), (aw * c if is_sin else 0.0), (aw2 * s if is_sin else 0.0)


@njit(inline="always", error_model="numpy")
def _references(Z, b, out_row):
    """Lane b's (y, y', y'') of the channel at out_row, as :func:`references_pass` left them."""
    o = out_row * LANES + b
    return Z[o], Z[o + LANES], Z[o + 2 * LANES]


@njit(inline="always", error_model="numpy")
def _terms(Z, b, q1, q2, qd1, qd2):
    s1, c1 = sincos(q1)
    s2, c2 = sincos(q2)
    return planar2_terms_cs(
        Z[P_L1 * LANES + b],
        Z[P_L2 * LANES + b],
        Z[P_M1 * LANES + b],
        Z[P_M2 * LANES + b],
        Z[P_LC1 * LANES + b],
        Z[P_LC2 * LANES + b],
        Z[P_I1 * LANES + b],
        Z[P_I2 * LANES + b],
        Z[P_G0 * LANES + b],
        Z[P_BX * LANES + b],
        Z[P_BY * LANES + b],
        c1,
        s1,
        c2,
        s2,
        qd1,
        qd2,
    )


@njit(inline="always", error_model="numpy")
def accel_at(Z, b, terms, qd1, qd2, u1, u2, ns0, ns1, ps0, ps1, k_s, power):
    """qdd of eq (3), M qdd = u - C qd - g - J^T n f (loop.plant_accel, n = 2), with the surface
    (ns, ps) and stiffness k_s given (the plain loop's fixed ones, or lanes_full's at the
    stage's time)."""
    (M00, M01, M11, C00, C01, C10, g1, g2, px, py, J00, J01, J10, J11) = terms[:14]
    dx = Z[P_RADIUS * LANES + b] - (0.0 + ns0 * (ps0 - px) + ns1 * (ps1 - py))
    mu_c = Z[P_MUC * LANES + b]
    f = force_law(k_s, dx, mu_c if power else 1.0)
    r0 = u1 - (0.0 + C00 * qd1 + C01 * qd2) - g1 - (0.0 + J00 * ns0 + J10 * ns1) * f
    r1 = u2 - (0.0 + C10 * qd1 + 0.0 * qd2) - g2 - (0.0 + J01 * ns0 + J11 * ns1) * f
    det = M00 * M11 - M01 * M01
    return (M11 * r0 - M01 * r1) / det, (M00 * r1 - M01 * r0) / det


@njit(inline="always", error_model="numpy")
def _accel(Z, b, terms, qd1, qd2, u1, u2, power):
    """:func:`accel_at` on the lane's fixed surface and stiffness."""
    ns0, ns1 = Z[P_NS0 * LANES + b], Z[P_NS1 * LANES + b]
    ps0, ps1, k_s = Z[P_PS0 * LANES + b], Z[P_PS1 * LANES + b], Z[P_K * LANES + b]
    return accel_at(Z, b, terms, qd1, qd2, u1, u2, ns0, ns1, ps0, ps1, k_s, power)


@njit(inline="always")
def store_terms(Z, b, T):
    """The 14 robot terms at the sample (M00 ... J11) into the Z_TERMS rows, for the first RK4
    stage to reuse (:func:`load_terms`)."""
    zt = Z_TERMS * LANES + b
    Z[zt], Z[zt + LANES], Z[zt + 2 * LANES], Z[zt + 3 * LANES] = T[0], T[1], T[2], T[3]
    Z[zt + 4 * LANES], Z[zt + 5 * LANES], Z[zt + 6 * LANES], Z[zt + 7 * LANES] = T[4], T[5], T[6], T[7]
    Z[zt + 8 * LANES], Z[zt + 9 * LANES], Z[zt + 10 * LANES], Z[zt + 11 * LANES] = T[8], T[9], T[10], T[11]
    Z[zt + 12 * LANES], Z[zt + 13 * LANES] = T[12], T[13]


@njit(inline="always")
def load_terms(Z, b):
    """The 14 terms :func:`store_terms` left, as a tuple."""
    zt = Z_TERMS * LANES + b
    return (
        Z[zt],
        Z[zt + LANES],
        Z[zt + 2 * LANES],
        Z[zt + 3 * LANES],
        Z[zt + 4 * LANES],
        Z[zt + 5 * LANES],
        Z[zt + 6 * LANES],
        Z[zt + 7 * LANES],
        Z[zt + 8 * LANES],
        Z[zt + 9 * LANES],
        Z[zt + 10 * LANES],
        Z[zt + 11 * LANES],
        Z[zt + 12 * LANES],
        Z[zt + 13 * LANES],
    )


@njit(inline="always", error_model="numpy")
def cos_angle(ab, aa, bb):
    """The cosine of the angle between a and b from a.b, a.a and b.b, clipped to [-1, 1] (the
    argument of loop.metrics_update's arccos)."""
    return min(max(ab / (np.sqrt(aa) * np.sqrt(bb)), -1.0), 1.0)


@njit(error_model="numpy")
def _finite(v):
    return (v - v) == 0.0


@njit(inline="always", error_model="numpy")
def _control(Z, b, t, dt, cos1, last, power):
    """The sample at time t of lane b: measure, control, fold the row into the metrics, leave
    the limited torque and the terms at the sample for :func:`_plant_step`. The arithmetic of
    loop.closed_loop for the problems of lane_support; a stopped lane (Z_ALIVE = 0) keeps its
    state (every store is a select)."""
    nz = keep_zero(dt)
    alive = Z[Z_ALIVE * LANES + b] > 0.0
    q1, q2 = Z[Z_Q1 * LANES + b], Z[Z_Q2 * LANES + b]
    qd1, qd2 = Z[Z_QD1 * LANES + b], Z[Z_QD2 * LANES + b]
    th0, th1 = Z[Z_TH0 * LANES + b], Z[Z_TH1 * LANES + b]
    nh0, nh1, dF = Z[Z_NH0 * LANES + b], Z[Z_NH1 * LANES + b], Z[Z_DF * LANES + b]

    # The truth at the sample (the controller's model is the same arm, the measurement exact).
    T = _terms(Z, b, q1, q2, qd1, qd2)
    (M00, M01, M11, C00, C01, C10, g1, g2, px, py, J00, J01, J10, J11, Jd00, Jd01, Jd10, Jd11) = T
    ns0, ns1 = Z[P_NS0 * LANES + b], Z[P_NS1 * LANES + b]
    ps0, ps1 = Z[P_PS0 * LANES + b], Z[P_PS1 * LANES + b]
    k_s = Z[P_K * LANES + b]
    dx_true = Z[P_RADIUS * LANES + b] - (0.0 + ns0 * (ps0 - px) + ns1 * (ps1 - py))
    mu_c = Z[P_MUC * LANES + b] if power else 1.0  # a constant 1 folds every pow away
    f = force_law(k_s, dx_true, mu_c)

    # References (references_pass left them).
    fd, fd_dot, fd_ddot = _references(Z, b, Z_REFS)
    pd0, pdd0, pddd0 = _references(Z, b, Z_REFS + 3)
    pd1, pdd1, pddd1 = _references(Z, b, Z_REFS + 6)

    # The adaptive law: law.adaptive_law_into and law.euler_update_into as ._planar specialises
    # them (adapt = engage = 1; the outputs of a singular step are never used: the lane stops).
    mu = Z[P_MU * LANES + b] if power else 1.0
    beta, gamma = Z[P_BETA * LANES + b], Z[P_GAMMA * LANES + b]
    k_f, eps = Z[P_KF * LANES + b], Z[P_EPS * LANES + b]
    D00, D01 = Z[P_D00 * LANES + b], Z[P_D01 * LANES + b]
    D10, D11 = Z[P_D10 * LANES + b], Z[P_D11 * LANES + b]
    G0, G1 = Z[P_G_0 * LANES + b], Z[P_G_1 * LANES + b]
    Gn0, Gn1 = Z[P_GN0 * LANES + b], Z[P_GN1 * LANES + b]
    n00, n01 = Z[P_N00 * LANES + b], Z[P_N01 * LANES + b]
    (u1, u2, thd0, thd1, nd0, nd1, dF_dot, s0, s1, _, _, _, _, jm) = adaptive_law_planar(
        T,
        (qd1, qd2),
        f,
        (fd, fd_dot, fd_ddot, pd0, pd1, pdd0, pdd1, pddd0, pddd1),
        (th0, th1),
        (nh0, nh1),
        dF,
        (n00, n01),
        (Z[P_ALPHA * LANES + b], beta, gamma, k_f, eps, mu, Z[P_R * LANES + b]),
        (D00, D01, D10, D11),
        (G0, G1),
        (Gn0, Gn1),
    )
    singular = jm < law.SINGULARITY_TOL
    th0_n, th1_n, nh0_n, nh1_n, dF_n = euler_update_planar(
        (th0, th1), (nh0, nh1), dF, (thd0, thd1), (nd0, nd1), dF_dot, dt, (n00, n01), (Gn0, Gn1), eps
    )

    # The recorded row's V (loop.fill_row; W enters no metric) and the metrics (loop.metrics_update).
    df = f - fd
    e_tan = -ns1 * (px - pd0) + ns0 * (py - pd1)
    tht0, tht1 = Z[P_THT0 * LANES + b], Z[P_THT1 * LANES + b]
    h, _, _ = law.force_shape(fd, fd_dot, fd_ddot, mu)
    dx_d = tht0 * h
    i_pot = potential(k_s, dx_true, mu_c) - potential(k_s, dx_d, mu_c) - fd * (dx_true - dx_d)
    V, _ = lyapunov_planar(
        (s0, s1),
        (M00, M01, M11),
        (D00, D01, D10, D11),
        (G0, G1),
        (Gn0, Gn1),
        (ns0, ns1),
        (nh0, nh1),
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
    ab = 0.0 + nh0 * ns0 + nh1 * ns1
    aa = 0.0 + nh0 * nh0 + nh1 * nh1
    bb = 0.0 + ns0 * ns0 + ns1 * ns1
    cang = cos_angle(ab, aa, bb)

    record = alive & (not singular)
    # the plain controller's status is 0; its measurement is the force itself
    u_abs, u_finite = max(abs(u1), abs(u2)), _finite(u1) & _finite(u2)
    finite = series_finite2(px, py, q1, q2, qd1, qd2, nh0, nh1, dF)
    th = (th0, th1)
    fold(Z, b, record, t, f, fd, df, e_tan, cang, V, u_abs, u_finite, th, mu, f, finite, cos1, 0, 1, nz)
    # A singular Jacobian stops the plain controller before the sample counts (loop.closed_loop).
    stop = alive & singular
    _set(Z, Z_OUTCOME * LANES + b, float(L.OUT_SINGULAR), stop, nz)
    _set(Z, Z_JM * LANES + b, jm, stop, nz)
    _set(Z, Z_QS1 * LANES + b, q1, stop, nz)
    _set(Z, Z_QS2 * LANES + b, q2, stop, nz)
    _set(Z, Z_TSTOP * LANES + b, t, stop, nz)
    _set(Z, Z_TSTOP * LANES + b, t, record & last, nz)
    _set(Z, Z_ALIVE * LANES + b, 0.0, stop, nz)
    _set(Z, Z_TH0 * LANES + b, th0_n, record, nz)  # (written out: a loop over a tuple is a switch,
    _set(Z, Z_TH1 * LANES + b, th1_n, record, nz)  # which keeps LLVM from vectorising the lane loop)
    _set(Z, Z_NH0 * LANES + b, nh0_n, record, nz)
    _set(Z, Z_NH1 * LANES + b, nh1_n, record, nz)
    _set(Z, Z_DF * LANES + b, dF_n, record, nz)
    # The torque the plant gets (plants.sensors.Saturated) and the terms its first stage reuses.
    tau0, tau1 = Z[P_TAU0 * LANES + b], Z[P_TAU1 * LANES + b]
    Z[Z_UA1 * LANES + b] = tau0 if u1 > tau0 else (-tau0 if u1 < -tau0 else u1)
    Z[Z_UA2 * LANES + b] = tau1 if u2 > tau1 else (-tau1 if u2 < -tau1 else u2)
    store_terms(Z, b, T)


@njit(inline="always", error_model="numpy")
def series_finite2(px, py, q1, q2, qd1, qd2, nh0, nh1, dF):
    """Whether the planar arm's recorded state is finite (for :func:`fold`)."""
    return (
        _finite(px)
        & _finite(py)
        & _finite(q1)
        & _finite(q2)
        & _finite(qd1)
        & _finite(qd2)
        & _finite(nh0)
        & _finite(nh1)
        & _finite(dF)
    )


@njit(inline="always", error_model="numpy")
def fold(
    Z,
    b,
    record,
    t,
    f,
    fd,
    df,
    e_tan,
    cang,
    V,
    u_abs,
    u_finite,
    th,
    mu,
    f_meas,
    state_finite,
    cos1,
    code,
    codes,
    nz,
):
    """Fold lane b's sample at t into its metrics rows where ``record`` (loop.metrics_update, the
    angle as its cosine cang against cos1), and leave the ring's row for :func:`_ring`. f: the
    true force, f_meas the reading, u_abs = max |u_i| and u_finite whether every u_i is finite
    (the loop's running max over the u_i of a finite u is the max of the two), th = theta_hat,
    state_finite whether the rest of the recorded state (p, q, qd, n_hat, delta_F) is finite,
    code: the status, codes: how many status codes to count (L.N_STATUS, or 1 where the status is
    always 0: the plain controller's), nz: see :func:`_set`. Every condition is computed with &
    and |, every old value loaded up front, every store unconditional: a branch around a load or
    store keeps LLVM from vectorising."""
    th0, th1 = th
    finite = state_finite & _finite(f) & _finite(e_tan) & _finite(th0) & _finite(th1)
    mz = Z_MET * LANES + b
    first = Z[mz + L.MT_SAMPLES * LANES] == 0.0
    dV = V - Z[mz + L.MT_V_LAST * LANES]
    _set(Z, mz + L.MT_T_FIRST * LANES, t, record & first, nz)
    _set(Z, mz + L.MT_ANG_FIRST * LANES, cang, record & first, nz)
    _set(Z, mz + L.MT_V_FIRST * LANES, V, record & first, nz)
    later = record & (not first)
    _set(Z, mz + L.MT_DV_NAN * LANES, 1.0, later & (dV != dV), nz)
    _max(Z, mz + L.MT_MAX_DV * LANES, dV, later, nz)
    _set(Z, mz + L.MT_V_LAST * LANES, V, record, nz)
    _set(Z, mz + L.MT_V_NAN * LANES, 1.0, record & (V != V), nz)
    _max(Z, mz + L.MT_MAX_ABS_V * LANES, abs(V), record, nz)
    _set(Z, mz + L.MT_T_LAST * LANES, t, record, nz)
    _set(Z, mz + L.MT_FORCE_SETTLE * LANES, t, record & (abs(df) >= Z[P_FBAND * LANES + b] * fd), nz)
    _set(Z, mz + L.MT_TAN_SETTLE * LANES, t, record & (abs(e_tan) >= Z[P_TBAND * LANES + b]), nz)
    _set(Z, mz + L.MT_NORMAL_SETTLE * LANES, t, record & (cang <= cos1), nz)
    _set(Z, mz + L.MT_ANG_LAST * LANES, cang, record, nz)
    _max(Z, mz + L.MT_MAX_DF * LANES, df, record, nz)
    _max(Z, mz + L.MT_MAX_ABS_DF_05 * LANES, abs(df), record & (t >= 0.5), nz)
    _set(Z, mz + L.MT_ETAN_LAST * LANES, e_tan, record, nz)
    lost = record & (not f > 0.0)  # a NaN force is no evidence of contact
    _set(Z, mz + L.MT_FIRST_LOST_T * LANES, t, lost & (Z[mz + L.MT_CONTACT_LOST * LANES] == 0.0), nz)
    _set(Z, mz + L.MT_CONTACT_LOST * LANES, 1.0, lost, nz)
    old = Z[mz + L.MT_MIN_F * LANES]
    Z[mz + L.MT_MIN_F * LANES] = f if record & (f < old) else old + nz
    _max(Z, mz + L.MT_MAX_ABS_U * LANES, u_abs, record & u_finite, nz)
    _add(Z, mz + L.MT_NONFINITE_U * LANES, record & (not u_finite))
    # numpy's power takes x ** -1.0 as 1 / x: so does loop.metrics_update, for mu = 1
    k_hat = (1.0 / abs(th0) if mu == 1.0 else abs(th0) ** (-mu)) if th0 > 0.0 else np.inf
    _max(Z, mz + L.MT_MAX_KHAT * LANES, k_hat, record, nz)
    _set(Z, mz + L.MT_TH0_LAST * LANES, th0, record, nz)
    _set(Z, mz + L.MT_TH1_LAST * LANES, th1, record, nz)
    _add(
        Z,
        mz + L.MT_NONFINITE_FMEAS * LANES,
        record & (Z[P_WRAPPED * LANES + b] > 0.0) & (not _finite(f_meas)),
    )
    _add(Z, mz + L.MT_NONFINITE_SERIES * LANES, record & (not finite))
    for c in range(codes):  # status_counts (a range loop: LLVM unrolls it)
        _add(Z, mz + (L.MT_STATUS + c) * LANES, record & (code == c))
    Z[Z_RT * LANES + b], Z[Z_RDF * LANES + b], Z[Z_RFD * LANES + b] = t, df, fd  # see _ring
    Z[Z_RANG * LANES + b], Z[Z_RET * LANES + b] = cang, e_tan
    Z[Z_REC * LANES + b] = 1.0 if record else 0.0
    _add(Z, mz + L.MT_SAMPLES * LANES, record)


@njit(inline="always", error_model="numpy")
def _plant_step(Z, b, hs, final, t_next, power):
    """One RK4 step of eq (3) over hs for lane b, the torque held (AnalyticPlant.advance); the
    first stage takes the terms at the step's start from the Z_TERMS rows (the sample's, which
    :func:`_control` left, or :func:`_state_terms`'). After the ``final`` step, a non-finite or
    too fast joint state stops the lane as diverged at t_next."""
    nz = keep_zero(hs)
    go = Z[Z_ALIVE * LANES + b] > 0.0
    x0, x1 = Z[Z_Q1 * LANES + b], Z[Z_Q2 * LANES + b]
    x2, x3 = Z[Z_QD1 * LANES + b], Z[Z_QD2 * LANES + b]
    ua1, ua2 = Z[Z_UA1 * LANES + b], Z[Z_UA2 * LANES + b]
    a0, a1 = _accel(Z, b, load_terms(Z, b), x2, x3, ua1, ua2, power)
    k10, k11, k12, k13 = x2, x3, a0, a1
    y0, y1, y2, y3 = x0 + 0.5 * hs * k10, x1 + 0.5 * hs * k11, x2 + 0.5 * hs * k12, x3 + 0.5 * hs * k13
    a0, a1 = _accel(Z, b, _terms(Z, b, y0, y1, y2, y3), y2, y3, ua1, ua2, power)
    k20, k21, k22, k23 = y2, y3, a0, a1
    y0, y1, y2, y3 = x0 + 0.5 * hs * k20, x1 + 0.5 * hs * k21, x2 + 0.5 * hs * k22, x3 + 0.5 * hs * k23
    a0, a1 = _accel(Z, b, _terms(Z, b, y0, y1, y2, y3), y2, y3, ua1, ua2, power)
    k30, k31, k32, k33 = y2, y3, a0, a1
    y0, y1, y2, y3 = x0 + hs * k30, x1 + hs * k31, x2 + hs * k32, x3 + hs * k33
    a0, a1 = _accel(Z, b, _terms(Z, b, y0, y1, y2, y3), y2, y3, ua1, ua2, power)
    w6 = hs / 6.0
    x0 = x0 + w6 * (k10 + 2.0 * k20 + 2.0 * k30 + y2)
    x1 = x1 + w6 * (k11 + 2.0 * k21 + 2.0 * k31 + y3)
    x2 = x2 + w6 * (k12 + 2.0 * k22 + 2.0 * k32 + a0)
    x3 = x3 + w6 * (k13 + 2.0 * k23 + 2.0 * k33 + a1)
    _set(Z, Z_Q1 * LANES + b, x0, go, nz)
    _set(Z, Z_Q2 * LANES + b, x1, go, nz)
    _set(Z, Z_QD1 * LANES + b, x2, go, nz)
    _set(Z, Z_QD2 * LANES + b, x3, go, nz)
    vmax = Z[P_VMAX * LANES + b]
    ok = _finite(x0) & _finite(x1) & _finite(x2) & _finite(x3) & (abs(x2) < vmax) & (abs(x3) < vmax)
    diverged = go & final & (not ok)
    _set(Z, Z_OUTCOME * LANES + b, float(L.OUT_DIVERGED), diverged, nz)
    _set(Z, Z_TSTOP * LANES + b, t_next, diverged, nz)
    _set(Z, Z_ALIVE * LANES + b, 0.0, diverged, nz)


@njit(inline="always", error_model="numpy")
def _state_terms(Z, b):
    """The terms at lane b's state into the Z_TERMS rows, for the first stage of a step after
    the first. (Computed in a loop of their own: with a flag choosing between these and the
    sample's terms inside the step, LLVM computed both and blended them.)"""
    q1, q2 = Z[Z_Q1 * LANES + b], Z[Z_Q2 * LANES + b]
    store_terms(Z, b, _terms(Z, b, q1, q2, Z[Z_QD1 * LANES + b], Z[Z_QD2 * LANES + b]))


@njit(inline="always")
def _ring(Z, b, ring0, nz):
    """The sample's (t, f - f_d, f_d, cos angle, e_tan) into its ring row at ring0 (a loop of its
    own: an offset known only at run time makes LLVM check overlaps, too many in the big loop)."""
    rec = Z[Z_REC * LANES + b] > 0.0
    i = np.uint64(ring0 + b)  # unsigned: no negative-index wraparound
    _set(Z, i, Z[Z_RT * LANES + b], rec, nz)
    _set(Z, i + np.uint64(LANES), Z[Z_RDF * LANES + b], rec, nz)
    _set(Z, i + np.uint64(2 * LANES), Z[Z_RFD * LANES + b], rec, nz)
    _set(Z, i + np.uint64(3 * LANES), Z[Z_RANG * LANES + b], rec, nz)
    _set(Z, i + np.uint64(4 * LANES), Z[Z_RET * LANES + b], rec, nz)


@njit(inline="always", error_model="numpy")
def keep_zero(x):
    """-0.0 for a finite x, as a value LLVM cannot fold: old + keep_zero(x) is old bit for bit
    (-0.0, quiet NaNs and their payloads included; x86 quiets a signalling NaN, which no
    arithmetic makes) but no longer the load itself. LLVM's x86 back end turns
    ``A[i] = v if cond else A[i]`` into a masked store, which costs this processor (AMD Zen 3)
    about four times what an add, a blend and a plain store cost; :func:`_set` and :func:`_max`
    take the old value through it."""
    return -(x - x)


@njit(error_model="numpy")
def _set(A, i, v, cond, nz):
    """A[i] = v where cond: the old value loaded first, the store a select (no branch). nz:
    :func:`keep_zero` of a finite value of the caller's, so that the store stays a plain one."""
    old = A[i]
    A[i] = v if cond else old + nz


@njit(error_model="numpy")
def _max(A, i, v, cond, nz):
    """A[i] = v where cond and v > A[i] (NaN never wins, as the loop's ``if v > A[i]``); nz as
    for :func:`_set`."""
    old = A[i]
    A[i] = v if cond & (v > old) else old + nz


@njit(error_model="numpy")
def _add(A, i, cond):
    """A[i] += 1 where cond (an add of 0.0 or 1.0, always stored: as a select the store
    becomes a masked store, which measured slower)."""
    A[i] = A[i] + (1.0 if cond else 0.0)


# How every period loop is compiled (see period_loop).
LOOP_OPTIONS = {"nogil": True, "error_model": "numpy", "_nrt": False, "fastmath": {"contract"}}


def compile_loop(run, name: str):
    """The period loop ``run`` (a closure of a loop factory) as a function numba inlines into
    the cached entry point that calls it (LOOP_OPTIONS, ``inline="always"``), named ``name``
    (unique among the loops). Inlined, the loop's machine code is the entry point's own, in the
    process that compiles it and in those that load it from the cache alike. Called instead, a
    loop was compiled twice: on its own, and linked into the entry point's module, where numba
    optimised it again; the compiling process ran the first copy (numba's JIT resolves the
    call to the first definition of a symbol), later processes the cached second one, and
    their round-off differed (up to 8.8e-12 relative in a metric of the ``lanes_full`` loop)."""
    run.__name__ = run.__qualname__ = name
    return njit(inline="always", **LOOP_OPTIONS)(run)


def period_loop(control, plant_step, ref_row, refs_row, channels, ring_row, store_state_terms, power, name):
    """The period loop of a plain block, for the lane functions of a loop: ``control(Z, b, t,
    dt, cos1, last, power)`` makes lane b's sample and leaves the terms at it for the first
    stage, ``store_state_terms(Z, b)`` leaves them at the state before a later step,
    ``plant_step(Z, b, hs, final, t_next, power)`` makes one RK4 step; the references' terms
    start at row ref_row (``channels`` channels), their values go to refs_row, the ring starts
    at ring_row; ``power``: whether some lane has a force-law exponent mu != 1 (the loops then
    call pow; without it mu = 1 is folded in and they hold no call). Returns the compiled
    ``run(Z, dt, duration, substeps, window, cos1, nterms)`` (numba takes the functions, rows
    and power as constants; :func:`compile_loop` names it ``name``), which a cached entry point
    inlines into its body (see :func:`compile_loop`)."""

    def run(Z, dt, duration, substeps, window, cos1, nterms):
        k = 0
        t = 0.0
        shared = references_shared(Z, ref_row, channels)
        while True:
            last = t >= duration - 1e-9
            h = min(dt, duration - t) if duration - t > 1e-9 else dt
            references_pass(Z, t, ref_row, refs_row, channels, nterms, shared)
            for b in range(LANES):
                control(Z, b, t, dt, cos1, last, power)
            ring0 = (ring_row + (k % window) * L.RING_COLS) * LANES
            for b in range(LANES):
                _ring(Z, b, ring0, keep_zero(dt))
            if last:
                break
            hs = h / substeps
            t_next = (k + 1) * dt if h == dt else t + h  # a clipped last period ends at the duration
            for step in range(substeps):
                if step > 0:  # the terms at the step's start, for its first stage
                    for b in range(LANES):
                        store_state_terms(Z, b)
                for b in range(LANES):
                    plant_step(Z, b, hs, step == substeps - 1, t_next, power)
            k += 1
            t = t_next
            if k % 64 == 0:  # every lane stopped early: nothing left to run
                alive = 0.0
                for b in range(LANES):
                    alive += Z[Z_ALIVE * LANES + b]
                if alive == 0.0:
                    break
        return k + 1

    return compile_loop(run, name)


# Advance a block of LANES runs from their initial state to the end (or their stop). Z:
# ((N_ROWS + window * RING_COLS) * LANES,), the rows of parameters, state and metrics, then the
# ring of the windowed metrics (blocks.block_arrays fills it); nterms: the most reference terms
# a channel of the block has. Returns the periods run.
_run = period_loop(_control, _plant_step, P_REF, Z_REFS, 3, N_ROWS, _state_terms, False, "lanes_loop")
_run_pow = period_loop(_control, _plant_step, P_REF, Z_REFS, 3, N_ROWS, _state_terms, True, "lanes_loop_pow")


@njit(cache=True, nogil=True, error_model="numpy", _nrt=False, fastmath={"contract"})
def run_block(Z, dt, duration, substeps, window, cos1, nterms):
    """:func:`_run` for blocks whose lanes all have mu = 1: the loop without a call."""
    return _run(Z, dt, duration, substeps, window, cos1, nterms)


@njit(cache=True, nogil=True, error_model="numpy", _nrt=False, fastmath={"contract"})
def run_block_pow(Z, dt, duration, substeps, window, cos1, nterms):
    """:func:`_run` for blocks with a force-law exponent mu != 1 (compiled on first use)."""
    return _run_pow(Z, dt, duration, substeps, window, cos1, nterms)


@njit(cache=True, nogil=True)
def finish_block(Z, ring_row, window, force_window, met, info):
    """Per lane: the metrics vector met (N_METRICS, LANES) with the angles in degrees and the
    windowed metrics, and the info vector info (info_len(2), LANES) of loop.closed_loop. The
    ring of the windowed metrics starts at row ``ring_row`` (N_ROWS here, lanes_full.N_ROWS).

    The ring is read row by row for every lane at once (a lane's column of it, read alone,
    strides through the whole ring), and the angle is taken (arccos) only of the rows in the
    force window, the only ones of which metrics_finish reads it."""
    rings = np.empty((LANES, window, L.RING_COLS))
    for j in range(window):
        for c in range(L.RING_COLS):
            o = (ring_row + j * L.RING_COLS + c) * LANES
            for b in range(LANES):
                rings[b, j, c] = Z[o + b]
    m = np.empty(L.N_METRICS)
    for b in range(LANES):
        for i in range(L.N_METRICS):
            m[i] = Z[(Z_MET + i) * LANES + b]
        for i in (L.MT_ANG_FIRST, L.MT_ANG_LAST):
            m[i] = np.degrees(np.arccos(m[i]))
        ring = rings[b]
        t_from = m[L.MT_T_LAST] - force_window  # metrics_finish's test of the force window
        for j in range(min(int(m[L.MT_SAMPLES]), window)):
            if ring[j, 0] >= t_from:
                ring[j, 3] = np.degrees(np.arccos(ring[j, 3]))  # the cosine as the loop's angle
        metrics_finish(m, ring, force_window)
        for i in range(L.N_METRICS):
            met[i, b] = m[i]
        info[L.I_OUTCOME, b] = Z[Z_OUTCOME * LANES + b]
        info[L.I_ROWS, b] = 0.0
        info[L.I_SAMPLES, b] = Z[(Z_MET + L.MT_SAMPLES) * LANES + b]
        info[L.I_T_STOP, b] = Z[Z_TSTOP * LANES + b]
        info[L.I_JM, b] = Z[Z_JM * LANES + b]
        info[L.I_Q, b] = Z[Z_QS1 * LANES + b]
        info[L.I_Q + 1, b] = Z[Z_QS2 * LANES + b]


@njit(cache=True)
def angle_deg(c):
    """degrees(arccos(c)) as loop.metrics_update computes it."""
    return np.degrees(np.arccos(c))


@functools.cache
def settle_cosine() -> float:
    """The largest cosine c with angle_deg(c) >= 1: ``angle >= 1 deg`` is ``c <= settle_cosine()``
    (arccos decreases), so the period loop never calls arccos. Computed once per process."""
    c = math.cos(math.radians(1.0))
    while angle_deg(c) < 1.0:
        c = np.nextafter(c, -np.inf)
    while angle_deg(np.nextafter(c, np.inf)) >= 1.0:
        c = np.nextafter(c, np.inf)
    return float(c)


def warm_up(plain: bool = True, power: bool = False) -> None:
    """Load (or compile) the block's compiled functions before threads race for them: the
    mu = 1 loop (``plain``) and the mu != 1 loop (``power``)."""
    settle_cosine()  # compiles angle_deg on the first call
    Z = np.zeros((N_ROWS + L.RING_COLS) * LANES)  # the parameters, state, metrics and a one-row ring
    for fn, wanted in ((run_block, plain), (run_block_pow, power)):
        if wanted and not fn.signatures:
            fn(Z, 1.0, 0.0, 1, 1, 0.0, N_REF_TERMS)
    if not finish_block.signatures:
        finish_block(Z, N_ROWS, 1, 1.0, np.empty((L.N_METRICS, LANES)), np.empty((L.info_len(2), LANES)))
