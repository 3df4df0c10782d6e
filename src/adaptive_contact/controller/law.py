"""The adaptive force/position law, eqs (4)-(27) with the corrections of docs/errata.md, as array kernels.

This module is the single source of the controller's equations. The readable path
(:class:`adaptive_contact.controller.AdaptiveController`) calls these functions as plain numpy;
the compiled path (:mod:`adaptive_contact.fast`) inlines the very same functions through numba
(``register_jitable``; ``inline="always"`` inlines them in numba's IR, which the compiled loop
relies on for speed and which changes nothing in plain Python). The equations are written once,
in the ``*_into`` kernels, as loops over the (small) dimensions that write into caller-owned
arrays, so that the compiled loop allocates nothing per step; the functions without the suffix
are thin allocating wrappers with the original signatures.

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

# Damped least squares (a ``resolution`` with rho > 0) starts below this measure of the
# (weighted) Jacobian: the damping is rho^2 (1 - jm / DAMPING_FROM)^2, zero above it.
DAMPING_FROM = 0.05


@register_jitable(inline="always")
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


# Rows of the scratch array ``work`` that :func:`adaptive_law_into` uses; its last n + m rows
# are the m x m matrix J W J^T of the resolved rates and the LU scratch of the solves (the
# last n). Shape: :func:`law_work_shape`.
W_NHAT, W_NOVER, W_PDOT, W_VTAN, W_ACC, W_QRD, W_QRDD, W_NDOT, W_RHS = range(9)
W_LAM, W_LAMD, W_B = range(9, 12)
LAW_WORK_ROWS = 12


@register_jitable
def tail_rows(n, m):
    return n + m


@register_jitable
def law_work_shape(n, m):
    return LAW_WORK_ROWS + tail_rows(n, m), max(m, n)


@register_jitable
def square_resolution(n):
    """The ``resolution`` of a square J inverted as the paper does: unit weights, no null-space
    motion, no damping."""
    return np.ones(n), np.zeros(n), np.zeros(n), 0.0


@register_jitable(inline="always")
def dot(a, b):
    """a^T b of two vectors of the same length."""
    acc = 0.0
    for i in range(a.shape[0]):
        acc += a[i] * b[i]
    return acc


@register_jitable(inline="always")
def matvec_into(A, x, out):
    """out = A x (A (r, c), x (c,), out (r,)); out may not alias x."""
    for i in range(A.shape[0]):
        acc = 0.0
        for j in range(A.shape[1]):
            acc += A[i, j] * x[j]
        out[i] = acc


@register_jitable
def lu_solve_into(A, b, x, lu):
    """x = A^-1 b by Gaussian elimination with partial pivoting, in the scratch lu (n, n)."""
    n = A.shape[0]
    for i in range(n):
        x[i] = b[i]
        for j in range(n):
            lu[i, j] = A[i, j]
    for k in range(n):
        piv = k
        for i in range(k + 1, n):
            if abs(lu[i, k]) > abs(lu[piv, k]):
                piv = i
        if piv != k:
            for j in range(n):
                lu[k, j], lu[piv, j] = lu[piv, j], lu[k, j]
            x[k], x[piv] = x[piv], x[k]
        for i in range(k + 1, n):
            l_ik = lu[i, k] / lu[k, k]
            for j in range(k, n):
                lu[i, j] -= l_ik * lu[k, j]
            x[i] -= l_ik * x[k]
    for i in range(n - 1, -1, -1):
        acc = x[i]
        for j in range(i + 1, n):
            acc -= lu[i, j] * x[j]
        x[i] = acc / lu[i, i]


@register_jitable
def lu_determinant(A, lu):
    """det A by LU with partial pivoting in the scratch lu (n, n)."""
    n = A.shape[0]
    for i in range(n):
        for j in range(n):
            lu[i, j] = A[i, j]
    det = 1.0
    for k in range(n):
        piv = k
        for i in range(k + 1, n):
            if abs(lu[i, k]) > abs(lu[piv, k]):
                piv = i
        if lu[piv, k] == 0.0:
            return 0.0
        if piv != k:
            for j in range(n):
                lu[k, j], lu[piv, j] = lu[piv, j], lu[k, j]
            det = -det
        det *= lu[k, k]
        for i in range(k + 1, n):
            l_ik = lu[i, k] / lu[k, k]
            for j in range(k, n):
                lu[i, j] -= l_ik * lu[k, j]
    return det


@register_jitable(inline="always")
def determinant(A, lu):
    """det A of a square A: closed form for n <= 3, else :func:`lu_determinant` in lu (n, n)."""
    n = A.shape[0]
    if n == 1:
        return A[0, 0]
    if n == 2:
        return A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    if n == 3:
        return (
            A[0, 0] * (A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1])
            - A[0, 1] * (A[1, 0] * A[2, 2] - A[1, 2] * A[2, 0])
            + A[0, 2] * (A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0])
        )
    return lu_determinant(A, lu)


@register_jitable(inline="always")
def solve_into(A, b, x, lu):
    """x = A^-1 b for a square non-singular A: Cramer's rule for n <= 3, else
    :func:`lu_solve_into` in the scratch lu (n, n). x may not alias b."""
    n = A.shape[0]
    if n == 1:
        x[0] = b[0] / A[0, 0]
    elif n == 2:
        det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
        x[0] = (A[1, 1] * b[0] - A[0, 1] * b[1]) / det
        x[1] = (A[0, 0] * b[1] - A[1, 0] * b[0]) / det
    elif n == 3:
        c00 = A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]
        c01 = A[1, 2] * A[2, 0] - A[1, 0] * A[2, 2]
        c02 = A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]
        det = A[0, 0] * c00 + A[0, 1] * c01 + A[0, 2] * c02
        x[0] = (
            c00 * b[0]
            + (A[0, 2] * A[2, 1] - A[0, 1] * A[2, 2]) * b[1]
            + (A[0, 1] * A[1, 2] - A[0, 2] * A[1, 1]) * b[2]
        ) / det
        x[1] = (
            c01 * b[0]
            + (A[0, 0] * A[2, 2] - A[0, 2] * A[2, 0]) * b[1]
            + (A[0, 2] * A[1, 0] - A[0, 0] * A[1, 2]) * b[2]
        ) / det
        x[2] = (
            c02 * b[0]
            + (A[0, 1] * A[2, 0] - A[0, 0] * A[2, 1]) * b[1]
            + (A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]) * b[2]
        ) / det
    else:
        lu_solve_into(A, b, x, lu)


@register_jitable(inline="always")
def jacobian_measure_into(J, lu):
    """Normalised distance from singularity of a square J: |det J| / prod_i ||J[:, i]|| in [0, 1].
    lu: (n, n) scratch, used for n > 3."""
    n = J.shape[1]
    scale = 1.0
    for i in range(n):
        col = 0.0
        for k in range(J.shape[0]):
            col += J[k, i] * J[k, i]
        scale *= np.sqrt(col)
    if scale == 0.0:
        return 0.0
    return abs(determinant(J, lu)) / scale


@register_jitable
def jacobian_measure(J):
    """Normalised distance from singularity of a square J: |det J| / prod_i ||J[:, i]|| in [0, 1]."""
    n = J.shape[1]
    return jacobian_measure_into(J, np.empty((n, n)))


@register_jitable
def task_measure(J, w):
    """The law's measure of distance from singularity for J (m, n) with joint weights w:
    :func:`jacobian_measure` of a square J, else that of :func:`weighted_gram_into`."""
    m, n = J.shape
    if m == n:
        return jacobian_measure(J)
    return weighted_gram_into(J, w, np.empty((m, m)), np.empty((m, m)))


@register_jitable(inline="always")
def project_rate_into(n_hat_s, tau_n, n0, Gamma_n, epsilon):
    """:func:`project_rate` in place: tau_n becomes P(tau_n)."""
    a = dot(n0, n_hat_s)
    b = dot(n0, tau_n)
    if a <= epsilon and b < 0.0:
        n0Gn0 = 0.0
        for i in range(n0.shape[0]):
            n0Gn0 += n0[i] * (Gamma_n[i] * n0[i])
        c = b / n0Gn0
        for i in range(n0.shape[0]):
            tau_n[i] = tau_n[i] - (Gamma_n[i] * n0[i]) * c


@register_jitable
def project_rate(n_hat_s, tau_n, n0, Gamma_n, epsilon):
    """Projection operator P of eq (26) onto S = {n_hat : n0^T n_hat >= epsilon}, eq (27).

    On (or outside) the boundary, a rate pointing out of S loses its component along Gamma_n n0,
    which adds a non-positive term to dV/dt.
    """
    out = tau_n.copy()
    project_rate_into(n_hat_s, out, n0, Gamma_n, epsilon)
    return out


@register_jitable(inline="always")
def project_estimate_into(n_hat_s, n0, Gamma_n, epsilon):
    """:func:`project_estimate` in place."""
    a = dot(n0, n_hat_s)
    if a < epsilon:
        n0Gn0 = 0.0
        for i in range(n0.shape[0]):
            n0Gn0 += n0[i] * (Gamma_n[i] * n0[i])
        c = (epsilon - a) / n0Gn0
        for i in range(n0.shape[0]):
            n_hat_s[i] = n_hat_s[i] + (Gamma_n[i] * n0[i]) * c


@register_jitable
def project_estimate(n_hat_s, n0, Gamma_n, epsilon):
    """Sampled-data counterpart: return n_hat_s moved back onto S (in the Gamma_n^-1 metric)."""
    out = n_hat_s.copy()
    project_estimate_into(out, n0, Gamma_n, epsilon)
    return out


@register_jitable(inline="always")
def apply_Q_hat(n_hat, nn, v, out):
    """out = Q_hat v with Q_hat = I - n_hat n_hat^T / ||n_hat||^2, eq (7); nn = ||n_hat||^2."""
    c = dot(n_hat, v) / nn
    for i in range(v.shape[0]):
        out[i] = v[i] - n_hat[i] * c


@register_jitable
def weighted_gram_into(J, w, A, lu):
    """A = J diag(w) J^T (m x m) and its normalised measure sqrt(det A / prod_i A_ii) in [0, 1]
    (1 for orthogonal rows, 0 at a singularity); lu: (m, m) scratch, used for m > 3."""
    m, n = J.shape
    scale = 1.0
    for i in range(m):
        for k in range(i, m):
            acc = 0.0
            for j in range(n):
                acc += J[i, j] * w[j] * J[k, j]
            A[i, k] = acc
            A[k, i] = acc
        scale *= A[i, i]
    if scale <= 0.0:
        return 0.0
    det = determinant(A, lu)
    return np.sqrt(det / scale) if det > 0.0 else 0.0


@register_jitable
def damping_at(jm, rho):
    """The damped-least-squares term rho^2 (1 - jm / DAMPING_FROM)^2 below DAMPING_FROM, else 0."""
    if rho <= 0.0 or jm >= DAMPING_FROM:
        return 0.0
    c = 1.0 - jm / DAMPING_FROM
    return rho * rho * c * c


@register_jitable
def resolve_into(J, w, A, lu, base, v, lam, rhs, out):
    """out = base + W J^T A^-1 (v - J base), W = diag(w): the joint rate whose task rate is v
    (exactly, when A = J W J^T) and whose null-space part is that of ``base``. lam (m,) keeps
    A^-1 (v - J base); rhs (m,) is scratch."""
    matvec_into(J, base, rhs)
    for i in range(J.shape[0]):
        rhs[i] = v[i] - rhs[i]
    solve_into(A, rhs, lam, lu)
    for j in range(J.shape[1]):
        acc = 0.0
        for i in range(J.shape[0]):
            acc += J[i, j] * lam[i]
        out[j] = base[j] + w[j] * acc


@register_jitable
def adaptive_law(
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
    gains,
    D,
    Gamma,
    Gamma_n,
    adapt,
    resolution=None,
):
    """Control torque and estimate rates at one instant: the paper's law.

    Inputs: robot terms (M, C, g, p, J, Jdot) at the measured (q, qd); measured force magnitude
    f (N); references f_d, p_d and derivatives; estimates theta_hat = [theta0_hat, theta1_hat],
    n_hat_s (d,), delta_F (N s); n0 = n_hat_s(0) defining S; gains (see ``ALPHA``...);
    D (n, n); Gamma (2,); Gamma_n (d,); adapt = 1.0 to adapt, 0.0 to freeze the estimates;
    resolution = (w (n,), z (n,), z_dot (n,), rho) how joint rates are resolved from task rates
    (see :func:`adaptive_law_into`; default: J^-1 of a square J, :func:`square_resolution`).

    Returns (u, theta_hat_dot, n_hat_s_dot, delta_F_dot, s, p_r_dot, p_r_ddot, jac_measure).
    """
    return adaptive_law_blended(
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
        gains,
        D,
        Gamma,
        Gamma_n,
        adapt,
        1.0,
        0.0,
        resolution,
    )


@register_jitable
def adaptive_law_blended(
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
    gains,
    D,
    Gamma,
    Gamma_n,
    adapt,
    engage,
    v_approach,
    resolution=None,
):
    """The law of :func:`adaptive_law` with the normal channel blended for contact recovery.

    engage = 1 is the paper's law exactly. For engage < 1 the normal part of the reference
    velocity is engage * (law) + (1 - engage) * v_approach along n_hat/||n_hat|| (m/s), and
    the force terms of eq (22) scale by engage (engage is held constant over a step).
    Same returns as :func:`adaptive_law`; the arithmetic is :func:`adaptive_law_into`'s.
    """
    n, m, d = qd.shape[0], p.shape[0], n_hat_s.shape[0]
    if resolution is None:
        resolution = square_resolution(n)
    out = (np.empty(n), np.empty(2), np.empty(d), np.empty(n), np.empty(m), np.empty(m))
    work = np.empty(law_work_shape(n, m))
    delta_F_dot, jm = adaptive_law_into(
        out,
        work,
        (M, C, g, p, J, Jdot),
        qd,
        f,
        (fd, fd_dot, fd_ddot, pd, pd_dot, pd_ddot),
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
        v_approach,
        resolution,
    )
    u, theta_hat_dot, n_hat_s_dot, s, p_r_dot, p_r_ddot = out
    return u, theta_hat_dot, n_hat_s_dot, delta_F_dot, s, p_r_dot, p_r_ddot, jm


@register_jitable(inline="always")
def adaptive_law_into(
    out,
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
    v_approach,
    resolution,
):
    """The blended law written into caller-owned arrays: the one place its arithmetic lives.

    out = (u (n,), theta_hat_dot (2,), n_hat_s_dot (d,), s (n,), p_r_dot (m,), p_r_ddot (m,)) is
    written; terms = (M, C, g, p, J, Jdot) as ``robot.terms`` returns them; refs = (f_d,
    f_d', f_d'', p_d, p_d', p_d''); ``work`` is a scratch array of at least
    :func:`law_work_shape` (rows 0..LAW_WORK_ROWS-1 and the last n + m rows are touched).
    Returns (delta_F_dot, jac_measure). The other inputs as for :func:`adaptive_law_blended`.
    Allocation-free, so the compiled loop runs it without numba's reference counting.

    resolution = (w, z, z_dot, rho) says how the joint reference rates follow from the task's,
    eqs (19) and (21). A square J with rho = 0 is inverted as the paper does, and jac_measure is
    |det J| / prod ||J_i||. Otherwise (more joints than task coordinates, or rho > 0) with
    W = diag(w) and A = J W J^T + rho_eff^2 I:
        q_r' = z + W J^T A^-1 (p_r' - J z),
        q_r'' = b + W J^T A^-1 (p_r'' - Jdot q_r' - J b),  b = z' + W Jdot^T A^-1 (p_r' - J z),
    the weighted pseudo-inverse with the null-space rate z (a posture term; z' its time
    derivative), and q_r'' is then the exact time derivative of q_r' (docs/derivation.md).
    jac_measure is sqrt(det(J W J^T) / prod_i (J W J^T)_ii), and below DAMPING_FROM a rho > 0
    damps A by :func:`damping_at` (damped least squares; J q_r' = p_r' no longer holds there).
    """
    u, theta_hat_dot, n_hat_s_dot, s, p_r_dot, p_r_ddot = out
    M, C, g, p, J, Jdot = terms
    fd, fd_dot, fd_ddot, pd, pd_dot, pd_ddot = refs
    alpha, beta, gamma = gains[ALPHA], gains[BETA], gains[GAMMA]
    k_f, epsilon, mu, r = gains[K_F], gains[EPSILON], gains[MU], gains[RADIUS]
    kp = k_f + 1.0  # k'_f
    n, m, d = qd.shape[0], p.shape[0], n_hat_s.shape[0]
    n_hat, n_over, p_dot = work[W_NHAT, :m], work[W_NOVER, :m], work[W_PDOT, :m]
    v_tan, acc, rhs, n_dot = work[W_VTAN, :m], work[W_ACC, :m], work[W_RHS, :m], work[W_NDOT, :m]
    q_r_dot, q_r_ddot = work[W_QRD, :n], work[W_QRDD, :n]
    lu = work[work.shape[0] - n :, :n]

    for i in range(m):  # generalised normal estimate [n_hat_s; 0]
        n_hat[i] = n_hat_s[i] if i < d else 0.0
    nn = dot(n_hat, n_hat)
    for i in range(m):
        n_over[i] = n_hat[i] / nn  # n_hat / ||n_hat||^2

    h, h_dot, h_ddot = force_shape(fd, fd_dot, fd_ddot, mu)
    th0, th1 = theta_hat[0], theta_hat[1]
    matvec_into(J, qd, p_dot)  # eq (1)
    df = f - fd

    dx_hat = r - th1 + dot(n_hat, p)  # eq (6)
    dxd_hat = th0 * h  # eq (4)
    dxd_rate_hat = th0 * h_dot  # eq (5)
    ddx_hat = dx_hat - dxd_hat  # delta x_hat
    bracket = dxd_rate_hat - beta * ddx_hat - gamma * delta_F
    if engage < 1.0:
        bracket = engage * bracket + (1.0 - engage) * v_approach * np.sqrt(nn)
    for i in range(m):
        v_tan[i] = pd_dot[i] - alpha * (p[i] - pd[i])
    apply_Q_hat(n_hat, nn, v_tan, p_r_dot)
    for i in range(m):
        p_r_dot[i] += n_over[i] * bracket  # eq (8), docs/errata.md §1

    w_res, z_null, z_null_dot, rho = resolution
    square = n == m and rho == 0.0
    A = work[work.shape[0] - n - m : work.shape[0] - n, :m]
    lu_m = lu[:m, :m]
    lam, lam_dot, b_null = work[W_LAM, :m], work[W_LAMD, :m], work[W_B, :n]
    if square:
        jm = jacobian_measure_into(J, lu)
        singular = jm < SINGULARITY_TOL
    else:
        jm = weighted_gram_into(J, w_res, A, lu_m)
        rho2 = damping_at(jm, rho)
        for i in range(m):
            A[i, i] += rho2
        singular = rho2 == 0.0 and jm < SINGULARITY_TOL
    if singular:
        for i in range(n):
            q_r_dot[i] = 0.0
    elif square:
        solve_into(J, p_r_dot, q_r_dot, lu)  # eq (19)
    else:
        resolve_into(J, w_res, A, lu_m, z_null, p_r_dot, lam, rhs, q_r_dot)  # eq (19), W-weighted
    for i in range(n):
        s[i] = qd[i] - q_r_dot[i]  # eq (20)

    # Update laws (25), (26) with the projection of (27); s_p = p_dot - p_r_dot, eq (11).
    zeta0 = h_dot + beta * h
    theta_hat_dot[0] = -Gamma[0] * zeta0 * kp * df * adapt
    theta_hat_dot[1] = -Gamma[1] * beta * kp * df * adapt
    for i in range(d):
        sigma = f * (p_dot[i] - p_r_dot[i]) - kp * df * (p_dot[i] + beta * p[i])
        n_hat_s_dot[i] = -Gamma_n[i] * sigma  # tau_n
    project_rate_into(n_hat_s, n_hat_s_dot, n0, Gamma_n, epsilon)
    for i in range(d):
        n_hat_s_dot[i] *= adapt
    delta_F_dot = df * adapt

    # Reference acceleration, eq (10) with docs/errata.md §3-§6.
    for i in range(m):
        n_dot[i] = n_hat_s_dot[i] if i < d else 0.0
    nnd = dot(n_hat, n_dot)
    c2 = 2.0 * nnd / (nn * nn)
    nv, ndv = dot(n_hat, v_tan), dot(n_dot, v_tan)
    d_dxd_rate_hat = theta_hat_dot[0] * h_dot + th0 * h_ddot
    d_dx_hat = -theta_hat_dot[1] + dot(n_dot, p) + dot(n_hat, p_dot)
    d_dxd_hat = theta_hat_dot[0] * h + th0 * h_dot
    d_bracket = engage * (d_dxd_rate_hat - beta * (d_dx_hat - d_dxd_hat) - gamma * delta_F_dot)
    for i in range(m):
        acc[i] = pd_ddot[i] - alpha * (p_dot[i] - pd_dot[i])
    apply_Q_hat(n_hat, nn, acc, p_r_ddot)
    for i in range(m):
        dQ_v = c2 * n_hat[i] * nv - (n_dot[i] * nv + n_hat[i] * ndv) / nn  # (d/dt Q_hat) v_tan
        dn_over = n_dot[i] / nn - n_hat[i] * c2  # d/dt [n_hat / ||n_hat||^2]
        p_r_ddot[i] += dQ_v + dn_over * bracket + n_over[i] * d_bracket
    if singular:
        for i in range(n):
            q_r_ddot[i] = 0.0
    elif square:
        matvec_into(Jdot, q_r_dot, rhs)
        for i in range(m):
            rhs[i] = p_r_ddot[i] - rhs[i]
        solve_into(J, rhs, q_r_ddot, lu)  # eq (21)
    else:
        for j in range(n):  # b = z' + W Jdot^T lam
            acc_j = 0.0
            for i in range(m):
                acc_j += Jdot[i, j] * lam[i]
            b_null[j] = z_null_dot[j] + w_res[j] * acc_j
        matvec_into(Jdot, q_r_dot, acc)  # acc: Jdot q_r'
        for i in range(m):
            acc[i] = p_r_ddot[i] - acc[i]
        resolve_into(J, w_res, A, lu_m, b_null, acc, lam_dot, rhs, q_r_ddot)  # eq (21)

    # Control law, eq (22), with the Christoffel C (docs/errata.md §12).
    f_term = engage * (fd - k_f * df)
    for i in range(n):
        acc_i = g[i]
        for j in range(n):
            acc_i += M[i, j] * q_r_ddot[j] + C[i, j] * q_r_dot[j] - D[i, j] * s[j]
        for j in range(m):
            acc_i += J[j, i] * n_hat[j] * f_term
        u[i] = acc_i
    return delta_F_dot, jm


@register_jitable
def law_step_into(
    out, work, terms, qd, f, refs, estimates, n0, gains, D, Gamma, Gamma_n, adapt, resolution, dt, next_out
):
    """The plain law (engage = 1) and, for dt > 0, the Euler update of the estimates, in one
    call: the entry point the compiled controller step of :class:`AdaptiveController` calls.

    estimates = (theta_hat, n_hat_s, delta_F); next_out = (theta_next (2,), n_next (d,)), written
    when dt > 0. Returns (delta_F_dot, jac_measure, next delta_F)."""
    theta_hat, n_hat_s, delta_F = estimates
    dF_dot, jm = adaptive_law_into(
        out,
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
        1.0,
        0.0,
        resolution,
    )
    dF_next = delta_F
    if dt > 0.0:
        theta_next, n_next = next_out
        dF_next = euler_update_into(
            theta_hat,
            n_hat_s,
            delta_F,
            out[1],
            out[2],
            dF_dot,
            dt,
            n0,
            Gamma_n,
            gains[EPSILON],
            theta_next,
            n_next,
        )
    return dF_dot, jm, dF_next


@register_jitable(inline="always")
def euler_update_into(
    theta_hat,
    n_hat_s,
    delta_F,
    theta_hat_dot,
    n_hat_s_dot,
    delta_F_dot,
    dt,
    n0,
    Gamma_n,
    epsilon,
    theta_out,
    n_out,
):
    """Discretised update laws for the sampled-data loop: forward Euler, then back onto S, into
    theta_out (2,) and n_out (d,) (either may alias its input); returns the next delta_F."""
    for i in range(2):
        theta_out[i] = theta_hat[i] + dt * theta_hat_dot[i]
    for i in range(n_hat_s.shape[0]):
        n_out[i] = n_hat_s[i] + dt * n_hat_s_dot[i]
    project_estimate_into(n_out, n0, Gamma_n, epsilon)
    return delta_F + dt * delta_F_dot
