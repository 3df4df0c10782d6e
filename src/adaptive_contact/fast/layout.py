"""Layouts of the flat arrays the compiled loop reads and writes.

A run is one float64 *problem vector*: a header of :data:`N_HEADER` entries (dimensions, flags,
scalars, and the offsets ``H_*`` of the variable-length sections that follow it). The loop keeps
the controller estimates in a *state vector*, records one *row* per recorded sample, accumulates
the *metrics vector* of :func:`adaptive_contact.compute_metrics` on the fly, and reports how the
run ended in an *info vector*. Integers (counts, kinds, seeds) are stored as exact floats.
"""

from __future__ import annotations

from numba.extending import register_jitable

from ..controller.safety import SUP_HEAD

# --- Problem vector header -------------------------------------------------------------------
(
    H_N,
    H_M,
    H_D,
    H_ROBOT,
    H_ROBOT_P,
    H_ROBOT_NP,
    H_CROBOT,
    H_CROBOT_P,
    H_CROBOT_NP,
    H_SAME_ROBOT,
    H_NORMAL,
    H_POINT,
    H_RADIUS,
    H_K0,
    H_MU_C,
    H_EVENTS,
    H_N_EVENTS,
    H_FREF,
    H_N_FREF,
    H_PREF,
    H_N_PREF,
    H_GAINS,
    H_DMAT,
    H_GAMMA,
    H_GAMMA_N,
    H_SUPERVISED,
    H_CFG,
    H_TAU_CTRL,
    H_THETA_REF,
    H_SUP0,
    H_SENSED,
    H_SP,
    H_BURSTS,
    H_N_BURSTS,
    H_SENSOR_SEED,
    H_DELAY,
    H_TAU_ACT,
    H_WRAPPED,
    H_Q0,
    H_QD0,
    H_THETA0,
    H_NHAT0,
    H_DF0,
    H_N0,
    H_DT,
    H_JITTER,
    H_JITTER_SEED,
    H_DURATION,
    H_SUBSTEPS,
    H_MAX_SAMPLES,
    H_WINDOW,
    H_FORCE_WINDOW,
    H_FORCE_BAND,
    H_TANGENTIAL_BAND,
    H_DIVERGENCE_SPEED,
) = range(55)
N_HEADER = 55

# Robot kinds (the kernels of robots/kernels.py).
ROBOT_PLANAR2, ROBOT_CARTESIAN = 0, 1

# Contact events: one row of EV_LEN entries each.
EV_SHIFT, EV_ROTATION, EV_STIFFNESS = 0, 1, 2
(E_KIND, E_START, E_DURATION, E_VALUE, E_HAS_PIVOT) = range(5)
E_PIVOT = 5  # 3 entries (d used)
E_AXIS = 8  # 3 entries (3-D rotations)
EV_LEN = 11

# Reference terms (a trajectory is the sum of its terms): kind, omega, duration, t0, then
# three k-vectors A, B, C (constant: A = value; sinusoid: A = offset, B = amplitude, C = phase;
# minimum jerk: A = start, B = end).
REF_CONSTANT, REF_SINUSOID, REF_MINJERK = 0, 1, 2
R_KIND, R_OMEGA, R_T, R_T0, R_A = 0, 1, 2, 3, 4


@register_jitable
def term_len(k):
    """Length of one reference term of dimension k."""
    return R_A + 3 * k


# --- State vector: theta_hat (2), n_hat (d), delta_F, then the supervisor memory ------------
ST_THETA, ST_NHAT = 0, 2


@register_jitable
def state_len(n, d):
    return 3 + d + SUP_HEAD + 2 * n


# --- Record columns --------------------------------------------------------------------------
@register_jitable
def columns(n, m, d):
    """Column offsets of a record row: (t, q, qd, p, f, f_d, p_d, e_tan, theta_hat, n_hat,
    delta_F, u, V, W, n_s, theta, status, f_measured, ncols)."""
    c_t = 0
    c_q = 1
    c_qd = c_q + n
    c_p = c_qd + n
    c_f = c_p + m
    c_fd = c_f + 1
    c_pd = c_fd + 1
    c_etan = c_pd + m
    c_th = c_etan + 1
    c_nh = c_th + 2
    c_dF = c_nh + d
    c_u = c_dF + 1
    c_V = c_u + n
    c_W = c_V + 1
    c_ns = c_W + 1
    c_theta = c_ns + d
    c_status = c_theta + 2
    c_fmeas = c_status + 1
    return (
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
        c_fmeas + 1,
    )


# --- Metrics vector (see adaptive_contact.metrics.compute_metrics) ---------------------------
(
    MT_SAMPLES,
    MT_T_FIRST,
    MT_T_LAST,
    MT_FORCE_SETTLE,
    MT_TAN_SETTLE,
    MT_NORMAL_SETTLE,
    MT_ANG_FIRST,
    MT_ANG_LAST,
    MT_MAX_DF,
    MT_MAX_ABS_DF_05,
    MT_ETAN_LAST,
    MT_CONTACT_LOST,
    MT_MIN_F,
    MT_FIRST_LOST_T,
    MT_V_FIRST,
    MT_V_LAST,
    MT_MAX_DV,
    MT_DV_NAN,
    MT_MAX_ABS_V,
    MT_V_NAN,
    MT_MAX_ABS_U,
    MT_NONFINITE_U,
    MT_TH0_LAST,
    MT_TH1_LAST,
    MT_MAX_KHAT,
    MT_NONFINITE_FMEAS,
    MT_NONFINITE_SERIES,
    MT_RMS_LAST2,
    MT_MAX_REL_WINDOW,
    MT_RING_ROWS,
    MT_STATUS,
) = range(31)
N_STATUS = 6  # status codes 0..5 of controller.safety; MT_STATUS + 6 counts any other code
N_METRICS = MT_STATUS + N_STATUS + 1
# The ring buffer keeps (t, f - f_d, f_d) of the last samples for the windowed metrics.
RING_COLS = 3
RMS_WINDOW_S = 2.0  # compute_metrics' rms_force_error_last_2s_N

# --- Info vector: how the run ended ----------------------------------------------------------
OUT_OK, OUT_SINGULAR, OUT_DIVERGED = 0, 1, 2
I_OUTCOME, I_ROWS, I_SAMPLES, I_T_STOP, I_JM = range(5)
I_Q = 5  # the measured q at a singular stop (n entries)


@register_jitable
def info_len(n):
    return I_Q + n
