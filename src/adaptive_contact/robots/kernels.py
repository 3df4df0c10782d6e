"""Rigid-body terms of the analytic robots as plain array functions.

Each kernel is written once and serves two callers: the readable path calls it as ordinary
Python/numpy, and the compiled path (numba) inlines it into its closed loop
(``register_jitable``). Kernels take a flat parameter vector so that numba sees only arrays.

All quantities are SI, base frame. ``q``: (n,) joint positions, ``qd``: (n,) joint velocities.
Each kernel returns ``(M, C, g, p, J, Jdot)`` with
M (n, n) inertia, C (n, n) Christoffel-symbol Coriolis matrix (Mdot - 2C skew, ERRATA 12),
g (n,) gravity torque, p (m,) rigid-tip position, J (m, n) rigid-tip Jacobian, Jdot (m, n).
"""

import numpy as np
from numba.extending import register_jitable

# Parameter layout of the planar two-link arm.
PLANAR2_NPARAMS = 11  # l1, l2, m1, m2, lc1, lc2, I1, I2, g0, base_x, base_y


@register_jitable
def planar2_terms(params, q, qd):
    """Planar two-link arm with revolute joints in a vertical plane (gravity along -y)."""
    l1, l2, m1, m2 = params[0], params[1], params[2], params[3]
    lc1, lc2, I1, I2, g0 = params[4], params[5], params[6], params[7], params[8]
    c1, s1 = np.cos(q[0]), np.sin(q[0])
    c2, s2 = np.cos(q[1]), np.sin(q[1])
    c12, s12 = np.cos(q[0] + q[1]), np.sin(q[0] + q[1])
    w12 = qd[0] + qd[1]

    M = np.empty((2, 2))
    M[0, 0] = m1 * lc1 * lc1 + I1 + m2 * (l1 * l1 + lc2 * lc2 + 2.0 * l1 * lc2 * c2) + I2
    M[0, 1] = m2 * (lc2 * lc2 + l1 * lc2 * c2) + I2
    M[1, 0] = M[0, 1]
    M[1, 1] = m2 * lc2 * lc2 + I2

    h = -m2 * l1 * lc2 * s2
    C = np.empty((2, 2))
    C[0, 0] = h * qd[1]
    C[0, 1] = h * w12
    C[1, 0] = -h * qd[0]
    C[1, 1] = 0.0

    g = np.empty(2)
    g[0] = (m1 * lc1 + m2 * l1) * g0 * c1 + m2 * lc2 * g0 * c12
    g[1] = m2 * lc2 * g0 * c12

    p = np.empty(2)
    p[0] = params[9] + l1 * c1 + l2 * c12
    p[1] = params[10] + l1 * s1 + l2 * s12

    J = np.empty((2, 2))
    J[0, 0] = -l1 * s1 - l2 * s12
    J[0, 1] = -l2 * s12
    J[1, 0] = l1 * c1 + l2 * c12
    J[1, 1] = l2 * c12

    Jdot = np.empty((2, 2))
    Jdot[0, 0] = -l1 * c1 * qd[0] - l2 * c12 * w12
    Jdot[0, 1] = -l2 * c12 * w12
    Jdot[1, 0] = -l1 * s1 * qd[0] - l2 * s12 * w12
    Jdot[1, 1] = -l2 * s12 * w12
    return M, C, g, p, J, Jdot


@register_jitable
def cartesian_terms(params, q, qd):
    """Cartesian (gantry) robot with n prismatic axes along the base axes.

    params = [m_1..m_n, g0, offset_1..offset_n]: the mass moved by each axis, gravity along -z
    (the last axis when n = 3, -y when n = 2), and the tip position at q = 0.
    """
    n = q.shape[0]
    M = np.zeros((n, n))
    for i in range(n):
        M[i, i] = params[i]
    C = np.zeros((n, n))
    g = np.zeros(n)
    g[n - 1] = params[n - 1] * params[n]
    p = np.empty(n)
    for i in range(n):
        p[i] = params[n + 1 + i] + q[i]
    J = np.eye(n)
    Jdot = np.zeros((n, n))
    return M, C, g, p, J, Jdot
