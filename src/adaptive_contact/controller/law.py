"""The adaptive force/position law, eqs (4)-(27) with the ERRATA corrections, as array kernels.

This module is the single source of the controller's equations. The readable path
(:class:`adaptive_contact.controller.AdaptiveController`) calls these functions as plain numpy;
the compiled batch path inlines the very same functions through numba (``register_jitable``).

Symbols follow the paper; see docs/derivation.md for the mapping line by line.
Dimensions: n joints, m task coordinates (p in R^m), d position coordinates (n_s in R^d, d <= m).
"""

import numpy as np
from numba.extending import register_jitable

# Layout of the ``gains`` vector passed to the kernels.
ALPHA, BETA, GAMMA, K_F, EPSILON, MU, RADIUS = range(7)
N_GAINS = 7

# |det J| / prod ||J_i|| below this is treated as a singular Jacobian.
SINGULARITY_TOL = 1e-6


@register_jitable
def force_shape(fd, fd_dot, fd_ddot, mu):
    """h = f_d^(1/mu) and its derivatives (Remark 2). For mu = 1, h = f_d exactly.

    With theta_0 = k_s^(-1/mu), the desired deformation is dx_d = theta_0 h (eq 4) and its rate
    theta_0 h' (eq 5); the regressor is zeta = [h' + beta h, beta].
    """
    if mu == 1.0:
        return fd, fd_dot, fd_ddot
    a = 1.0 / mu
    h = fd**a
    h_dot = a * fd ** (a - 1.0) * fd_dot
    h_ddot = a * ((a - 1.0) * fd ** (a - 2.0) * fd_dot * fd_dot + fd ** (a - 1.0) * fd_ddot)
    return h, h_dot, h_ddot


@register_jitable
def jacobian_measure(J):
    """Normalised distance from singularity of a square J: |det J| / prod_i ||J[:, i]|| in [0, 1]."""
    n = J.shape[1]
    scale = 1.0
    for i in range(n):
        scale *= np.sqrt(np.sum(J[:, i] ** 2))
    if scale == 0.0:
        return 0.0
    return abs(np.linalg.det(J)) / scale


@register_jitable
def project_rate(n_hat_s, tau_n, n0, Gamma_n, epsilon):
    """Projection operator P of eq (26) onto S = {n_hat : n0^T n_hat >= epsilon}, eq (27).

    On (or outside) the boundary, a rate pointing out of S loses its component along Gamma_n n0,
    which adds a non-positive term to dV/dt.
    """
    a = np.dot(n0, n_hat_s)
    b = np.dot(n0, tau_n)
    if a <= epsilon and b < 0.0:
        Gn0 = Gamma_n * n0
        return tau_n - Gn0 * (b / np.dot(n0, Gn0))
    return tau_n


@register_jitable
def project_estimate(n_hat_s, n0, Gamma_n, epsilon):
    """Sampled-data counterpart: return n_hat_s moved back onto S (in the Gamma_n^-1 metric)."""
    a = np.dot(n0, n_hat_s)
    if a < epsilon:
        Gn0 = Gamma_n * n0
        return n_hat_s + Gn0 * ((epsilon - a) / np.dot(n0, Gn0))
    return n_hat_s


@register_jitable
def adaptive_law(M, C, g, p, J, Jdot, qd, f, fd, fd_dot, fd_ddot, pd, pd_dot, pd_ddot,
                 theta_hat, n_hat_s, delta_F, n0, gains, D, Gamma, Gamma_n, adapt):  # fmt: skip
    """Control torque and estimate rates at one instant: the paper's law.

    Inputs: robot terms (M, C, g, p, J, Jdot) at the measured (q, qd); measured force magnitude
    f (N); references f_d, p_d and derivatives; estimates theta_hat = [theta0_hat, theta1_hat],
    n_hat_s (d,), delta_F (N s); n0 = n_hat_s(0) defining S; gains (see ``ALPHA``...);
    D (n, n); Gamma (2,); Gamma_n (d,); adapt = 1.0 to adapt, 0.0 to freeze the estimates.

    Returns (u, theta_hat_dot, n_hat_s_dot, delta_F_dot, s, p_r_dot, p_r_ddot, jac_measure).
    """
    return adaptive_law_blended(M, C, g, p, J, Jdot, qd, f, fd, fd_dot, fd_ddot, pd, pd_dot,
                                pd_ddot, theta_hat, n_hat_s, delta_F, n0, gains, D, Gamma, Gamma_n,
                                adapt, 1.0, 0.0)  # fmt: skip


@register_jitable
def adaptive_law_blended(M, C, g, p, J, Jdot, qd, f, fd, fd_dot, fd_ddot, pd, pd_dot, pd_ddot,
                         theta_hat, n_hat_s, delta_F, n0, gains, D, Gamma, Gamma_n, adapt,
                         engage, v_approach):  # fmt: skip
    """The law of :func:`adaptive_law` with the normal channel blended for contact recovery.

    engage = 1 is the paper's law exactly. For engage < 1 the normal part of the reference
    velocity is engage * (law) + (1 - engage) * v_approach along n_hat/||n_hat|| (m/s), and
    the force terms of eq (22) scale by engage (engage is held constant over a step).
    """
    alpha, beta, gamma = gains[ALPHA], gains[BETA], gains[GAMMA]
    k_f, epsilon, mu, r = gains[K_F], gains[EPSILON], gains[MU], gains[RADIUS]
    kp = k_f + 1.0  # k'_f
    m = p.shape[0]
    d = n_hat_s.shape[0]

    n_hat = np.zeros(m)  # generalised normal estimate [n_hat_s; 0]
    n_hat[:d] = n_hat_s
    nn = np.dot(n_hat, n_hat)
    n_over = n_hat / nn  # n_hat / ||n_hat||^2
    Q_hat = np.eye(m) - np.outer(n_hat, n_hat) / nn  # eq (7)

    h, h_dot, h_ddot = force_shape(fd, fd_dot, fd_ddot, mu)
    th0, th1 = theta_hat[0], theta_hat[1]
    p_dot = J @ qd  # eq (1)
    dp = p - pd
    dp_dot = p_dot - pd_dot
    df = f - fd

    dx_hat = r - th1 + np.dot(n_hat, p)  # eq (6)
    dxd_hat = th0 * h  # eq (4)
    dxd_rate_hat = th0 * h_dot  # eq (5)
    ddx_hat = dx_hat - dxd_hat  # delta x_hat
    bracket = dxd_rate_hat - beta * ddx_hat - gamma * delta_F
    if engage < 1.0:
        bracket = engage * bracket + (1.0 - engage) * v_approach * np.sqrt(nn)
    v_tan = pd_dot - alpha * dp
    p_r_dot = Q_hat @ v_tan + n_over * bracket  # eq (8), ERRATA 1

    jm = jacobian_measure(J)
    if jm < SINGULARITY_TOL:
        q_r_dot = np.zeros(qd.shape[0])
    else:
        q_r_dot = np.linalg.solve(J, p_r_dot)  # eq (19)
    s = qd - q_r_dot  # eq (20)
    s_p = p_dot - p_r_dot  # eq (11)

    # Update laws (25), (26) with the projection of (27).
    zeta0 = h_dot + beta * h
    theta_hat_dot = np.empty(2)
    theta_hat_dot[0] = -Gamma[0] * zeta0 * kp * df * adapt
    theta_hat_dot[1] = -Gamma[1] * beta * kp * df * adapt
    sigma = f * s_p - kp * df * (p_dot + beta * p)
    tau_n = -Gamma_n * sigma[:d]
    n_hat_s_dot = project_rate(n_hat_s, tau_n, n0, Gamma_n, epsilon) * adapt
    delta_F_dot = df * adapt

    # Reference acceleration, eq (10) with ERRATA 3-6.
    n_dot = np.zeros(m)
    n_dot[:d] = n_hat_s_dot
    nnd = np.dot(n_hat, n_dot)
    dQ_hat = (2.0 * nnd / (nn * nn)) * np.outer(n_hat, n_hat) - (
        np.outer(n_dot, n_hat) + np.outer(n_hat, n_dot)
    ) / nn
    dn_over = n_dot / nn - n_hat * (2.0 * nnd / (nn * nn))
    d_dxd_rate_hat = theta_hat_dot[0] * h_dot + th0 * h_ddot
    d_dx_hat = -theta_hat_dot[1] + np.dot(n_dot, p) + np.dot(n_hat, p_dot)
    d_dxd_hat = theta_hat_dot[0] * h + th0 * h_dot
    p_r_ddot = (
        dQ_hat @ v_tan
        + Q_hat @ (pd_ddot - alpha * dp_dot)
        + dn_over * bracket
        + n_over * (engage * (d_dxd_rate_hat - beta * (d_dx_hat - d_dxd_hat) - gamma * delta_F_dot))
    )
    if jm < SINGULARITY_TOL:
        q_r_ddot = np.zeros(qd.shape[0])
    else:
        q_r_ddot = np.linalg.solve(J, p_r_ddot - Jdot @ q_r_dot)  # eq (21)

    # Control law, eq (22), with the Christoffel C (ERRATA 12).
    u = J.T @ n_hat * (engage * (fd - k_f * df)) - D @ s + M @ q_r_ddot + C @ q_r_dot + g
    return u, theta_hat_dot, n_hat_s_dot, delta_F_dot, s, p_r_dot, p_r_ddot, jm


@register_jitable
def euler_update(theta_hat, n_hat_s, delta_F, theta_hat_dot, n_hat_s_dot, delta_F_dot, dt,
                 n0, Gamma_n, epsilon):  # fmt: skip
    """Discretised update laws for the sampled-data loop: forward Euler, then back onto S."""
    th = theta_hat + dt * theta_hat_dot
    n_new = project_estimate(n_hat_s + dt * n_hat_s_dot, n0, Gamma_n, epsilon)
    return th, n_new, delta_F + dt * delta_F_dot
