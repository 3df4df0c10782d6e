"""Rigid-body terms of the analytic robots as plain array functions.

Each kernel is written once and serves two callers: the readable path calls it as ordinary
Python/numpy, and the compiled path (numba) inlines it into its closed loop
(``register_jitable``). Kernels take a flat parameter vector so that numba sees only arrays.

All quantities are SI, base frame. ``q``: (n,) joint positions, ``qd``: (n,) joint velocities.
Each kernel returns ``(M, C, g, p, J, Jdot)`` with
M (n, n) inertia, C (n, n) Christoffel-symbol Coriolis matrix (Mdot - 2C skew, docs/errata.md §12),
g (n,) gravity torque, p (m,) rigid-tip position, J (m, n) rigid-tip Jacobian, Jdot (m, n).
Each ``*_terms`` kernel is a thin allocating wrapper around its ``*_terms_into`` twin, which
writes the same arithmetic into caller-owned arrays: the compiled loop allocates nothing per step.
"""

import numpy as np
from numba.extending import register_jitable

# Parameter layout of the planar two-link arm.
PLANAR2_NPARAMS = 11  # l1, l2, m1, m2, lc1, lc2, I1, I2, g0, base_x, base_y


@register_jitable
def planar2_terms(params, q, qd):
    """Planar two-link arm with revolute joints in a vertical plane (gravity along -y)."""
    M, C, g, p, J, Jdot = (
        np.empty((2, 2)),
        np.empty((2, 2)),
        np.empty(2),
        np.empty(2),
        np.empty((2, 2)),
        np.empty((2, 2)),
    )
    planar2_terms_into(params, q, qd, M, C, g, p, J, Jdot)
    return M, C, g, p, J, Jdot


@register_jitable(inline="always")
def planar2_terms_cs(l1, l2, m1, m2, lc1, lc2, I1, I2, g0, base_x, base_y, c1, s1, c2, s2, qd1, qd2):
    """The arm's terms from the sines and cosines of the joint angles, as scalars: the one place
    the formulas live. Returns (M00, M01, M11, C00, C01, C10, g1, g2, px, py, J00, J01, J10,
    J11, Jd00, Jd01, Jd10, Jd11); M10 = M01 and C11 = 0. The per-run loop passes np.sin/np.cos,
    the vectorised batch loops vmath.sincos, a vectorisable polynomial."""
    c12, s12 = c1 * c2 - s1 * s2, s1 * c2 + c1 * s2  # cos, sin of q1 + q2 (angle sum)
    w12 = qd1 + qd2
    M00 = m1 * lc1 * lc1 + I1 + m2 * (l1 * l1 + lc2 * lc2 + 2.0 * l1 * lc2 * c2) + I2
    M01 = m2 * (lc2 * lc2 + l1 * lc2 * c2) + I2
    M11 = m2 * lc2 * lc2 + I2
    h = -m2 * l1 * lc2 * s2
    gc12 = m2 * lc2 * g0 * c12
    return (
        M00,
        M01,
        M11,
        h * qd2,
        h * w12,
        -h * qd1,
        (m1 * lc1 + m2 * l1) * g0 * c1 + gc12,
        gc12,
        base_x + l1 * c1 + l2 * c12,
        base_y + l1 * s1 + l2 * s12,
        -l1 * s1 - l2 * s12,
        -l2 * s12,
        l1 * c1 + l2 * c12,
        l2 * c12,
        -l1 * c1 * qd1 - l2 * c12 * w12,
        -l2 * c12 * w12,
        -l1 * s1 * qd1 - l2 * s12 * w12,
        -l2 * s12 * w12,
    )


@register_jitable(inline="always")
def planar2_terms_into(params, q, qd, M, C, g, p, J, Jdot):
    """:func:`planar2_terms` written into given arrays (the compiled loop's buffers, no allocation)."""
    (
        M[0, 0],
        M[0, 1],
        M[1, 1],
        C[0, 0],
        C[0, 1],
        C[1, 0],
        g[0],
        g[1],
        p[0],
        p[1],
        J[0, 0],
        J[0, 1],
        J[1, 0],
        J[1, 1],
        Jdot[0, 0],
        Jdot[0, 1],
        Jdot[1, 0],
        Jdot[1, 1],
    ) = planar2_terms_cs(
        params[0],
        params[1],
        params[2],
        params[3],
        params[4],
        params[5],
        params[6],
        params[7],
        params[8],
        params[9],
        params[10],
        np.cos(q[0]),
        np.sin(q[0]),
        np.cos(q[1]),
        np.sin(q[1]),
        qd[0],
        qd[1],
    )
    M[1, 0] = M[0, 1]
    C[1, 1] = 0.0


@register_jitable
def cartesian_terms(params, q, qd):
    """Cartesian (gantry) robot with n prismatic axes along the base axes.

    params = [m_1..m_n, g0, offset_1..offset_n]: the mass moved by each axis, gravity along -z
    (the last axis when n = 3, -y when n = 2), and the tip position at q = 0.
    """
    n = q.shape[0]
    M, C, g, p, J, Jdot = (
        np.empty((n, n)),
        np.empty((n, n)),
        np.empty(n),
        np.empty(n),
        np.empty((n, n)),
        np.empty((n, n)),
    )
    cartesian_terms_into(params, q, qd, M, C, g, p, J, Jdot)
    return M, C, g, p, J, Jdot


@register_jitable
def cartesian_terms_into(params, q, qd, M, C, g, p, J, Jdot):
    """:func:`cartesian_terms` written into given arrays (the compiled loop's buffers)."""
    n = q.shape[0]
    for i in range(n):
        g[i] = 0.0
        p[i] = params[n + 1 + i] + q[i]
        for j in range(n):
            M[i, j] = params[i] if i == j else 0.0
            C[i, j] = 0.0
            J[i, j] = 1.0 if i == j else 0.0
            Jdot[i, j] = 0.0
    g[n - 1] = params[n - 1] * params[n]
