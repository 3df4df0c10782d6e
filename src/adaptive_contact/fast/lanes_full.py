"""The vectorised loop for everything beyond the plain case: sensors, the supervisor, contact
events, timing jitter and any reference the compiled loops evaluate.

:mod:`.lanes` runs the plain case (the plain controller, exact measurements, a fixed surface)
in SIMD lanes. This module runs, in the same lanes and the same one-array layout (its rows
extend :mod:`.lanes`'s, its metrics and ring are read by the same :func:`.lanes.finish_block`),
the problems that have any of:

* a force sensor and encoders (``plants.sensors.sensor_reading``): bias, white noise, spikes,
  quantisation, a delay line, dropouts and NaN bursts, encoder quantisation and velocity noise;
* the supervised controller (``controller.safety``): measurement screening and hold, the force
  filter, the contact supervisor with its approach and re-engagement, safe torque on a fault,
  torque saturation with anti-windup, leakage, and its status codes;
* contact events (``contact.ContactModel.surface_at``): surface rotations, shifts and
  stiffness changes, at the sample and at every RK4 stage;
* timing jitter (each lane keeps its own clock) and references of every kind the compiled
  loops evaluate (Constant, Sinusoid, MinimumJerk, PiecewiseLinear and their Sum).

What a period needs besides the lane loop is done once per period in :func:`prepass`: the
counter-based random draws (``plants.sensors.normal_draw`` and ``uniform_draw``, the very
functions the per-run loop calls, so every draw is the same number whatever block a run is
in; they are arithmetic, splitmix64 and :mod:`adaptive_contact.vmath`'s log and cosine, so
each kind of draw is one vectorised loop over the lanes), and in small scalar loops each
lane's NaN bursts and period under jitter and the references (once per distinct lane time
when the block's lanes share them, else per lane; ``loop.reference_at``); the delay line's
read and write follow (their row depends on the period).
The lane loop itself holds only arithmetic and selects. The law is
``._planar.adaptive_law_planar_blended``, generated from ``law.adaptive_law_into`` with the
supervisor's adapt, engage and approach speed as inputs (the plain controller passes 1, 1, 0,
which leaves the plain law's operations unchanged).

The supervisor's screen (``safety.screen_into``), approach point (``safety.approach_speed``)
and output defences (``safety.supervise_output``) appear here as selects for n = 2, the surface
events as ``loop.surface_at_into`` for d = 2: ``tests/test_lanes_full.py`` pins every feature,
and blocks whose lanes all differ, to the per-run loop.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..controller import law
from ..controller import safety as sf
from ..plants import sensors as sn
from . import _cache  # noqa: F401  (the dependency-aware cache locators, before @njit)
from . import lanes as Ln
from . import layout as L
from ._planar import adaptive_law_planar_blended, euler_update_planar, lyapunov_planar
from .lanes import LANES, _finite, _set, _terms, accel_at, load_terms, sincos, store_terms
from .loop import force_law, potential, reference_at

N_ROT, N_SHIFT, N_STIFF = 2, 2, 4  # event slots per lane, by kind (events of a kind in order)
ROT_LEN, SHIFT_LEN, STIFF_LEN = 6, 3, 3


def _rows(names, start):
    return {name: start + i for i, name in enumerate(names)}, start + len(names)


# The rows after lanes.N_ROWS: parameters, then per-lane state and the period's inputs.
_NAMES = (
    # supervisor configuration (safety.C_*), its torque limit, theta_ref; the filter's a
    *[f"CFG{i}" for i in range(sf.N_CFG)],
    "SUPERVISED",
    "TAUC0",
    "TAUC1",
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
    # state: the lane's clock, its period, the supervisor's memory (safety.S_* and the last
    # valid joint state)
    "T",
    "H",
    *[f"SUP{i}" for i in range(sf.SUP_HEAD)],
    "QL1",
    "QL2",
    "QDL1",
    "QDL2",
    # the period's draws (noise, spike, dropout, velocity noise), the reading before and after
    # the delay line, the references at the lane's time, the surface (n_s, p_s, k_s, theta0) at
    # the time of the last surface pass
    "DNF",
    "DSP",
    "DROP",
    "DV1",
    "DV2",
    "FNOW",
    "FDEL",
    *[f"REF{i}" for i in range(9)],
    "SNS0",
    "SNS1",
    "SPS0",
    "SPS1",
    "SK",
    "STHT",
    # the RK4 stages: the last stage's derivative, and the weighted sum of the derivatives
    "K0",
    "K1",
    "K2",
    "K3",
    "ACC0",
    "ACC1",
    "ACC2",
    "ACC3",
)
R, N_ROWS = _rows(_NAMES, Ln.N_ROWS)
F_CFG = R["CFG0"]
F_SUP = R["SUP0"]
F_ROT, F_SHIFT, F_STIFF, F_REF = R["ROT0_0"], R["SHIFT0_0"], R["STIFF0_0"], R["REF0"]
(F_SUPERVISED, F_TAUC0, F_TAUC1, F_THREF0, F_THREF1, F_FILTER_A) = (
    R[k] for k in ("SUPERVISED", "TAUC0", "TAUC1", "THREF0", "THREF1", "FILTER_A")
)
F_SENSED, F_BIAS, F_RES, F_ENCRES, F_JIT = R["SENSED"], R["BIAS"], R["RES"], R["ENCRES"], R["JIT"]
F_T, F_H, F_QL1, F_QL2, F_QDL1, F_QDL2 = R["T"], R["H"], R["QL1"], R["QL2"], R["QDL1"], R["QDL2"]
F_DNF, F_DSP, F_DROP, F_DV1, F_DV2, F_FNOW, F_FDEL = (
    R[k] for k in ("DNF", "DSP", "DROP", "DV1", "DV2", "FNOW", "FDEL")
)
F_SNS0, F_SNS1, F_SPS0, F_SPS1, F_SK, F_STHT = (R[k] for k in ("SNS0", "SNS1", "SPS0", "SPS1", "SK", "STHT"))
F_K0, F_ACC0 = R["K0"], R["ACC0"]
# The side arrays of a block (read by the scalar pre-pass only): per lane the sensor vector,
# seeds, jitter and NaN bursts in S (LANES, SIDE), the reference terms in FR and PR.
(S_SEED, S_JIT, S_JSEED, S_NB) = range(4)
S_SP = 4
S_BURSTS = S_SP + sn.N_SP  # then (first sample, count) pairs
INF = math.inf


def side_len(bursts: int) -> int:
    return S_BURSTS + 2 * max(bursts, 1)


@njit(inline="always", error_model="numpy")
def _surface(Z, b, t):
    """contact.ContactModel.surface_at and stiffness_at for d = 2 (loop.surface_at_into's order):
    the rotations in order, then the shifts, the normal renormalised when any applied; the last
    stiffness change at or before t. Returns (n0, n1, p0, p1, k_s, theta0 = k_s^(-1/mu))."""
    n0, n1 = Z[Ln.P_NS0 * LANES + b], Z[Ln.P_NS1 * LANES + b]
    p0, p1 = Z[Ln.P_PS0 * LANES + b], Z[Ln.P_PS1 * LANES + b]
    changed = False
    for e in range(N_ROT):
        o = (F_ROT + e * ROT_LEN) * LANES + b
        start, dur, rate = Z[o], Z[o + LANES], Z[o + 2 * LANES]
        on = t > start
        s, c = sincos(rate * (min(t, start + dur) - start))
        has_pivot, pv0, pv1 = Z[o + 3 * LANES] > 0.0, Z[o + 4 * LANES], Z[o + 5 * LANES]
        piv0 = pv0 if has_pivot else p0
        piv1 = pv1 if has_pivot else p1
        rn0 = 0.0 + c * n0 + -s * n1
        rn1 = 0.0 + s * n0 + c * n1
        rp0 = 0.0 + c * (p0 - piv0) + -s * (p1 - piv1)
        rp1 = 0.0 + s * (p0 - piv0) + c * (p1 - piv1)
        n0, n1 = (rn0, rn1) if on else (n0, n1)
        p0, p1 = (piv0 + rp0, piv1 + rp1) if on else (p0, p1)
        changed = changed | on
    for e in range(N_SHIFT):
        o = (F_SHIFT + e * SHIFT_LEN) * LANES + b
        start, dur, dist = Z[o], Z[o + LANES], Z[o + 2 * LANES]
        on = (start <= t) & (t < start + dur)
        p0, p1 = (p0 + dist * n0, p1 + dist * n1) if on else (p0, p1)
        changed = changed | on
    norm = np.sqrt(0.0 + n0 * n0 + n1 * n1)
    n0, n1 = (n0 / norm, n1 / norm) if changed else (n0, n1)
    k_s, tht0 = Z[Ln.P_K * LANES + b], Z[Ln.P_THT0 * LANES + b]
    for e in range(N_STIFF):
        o = (F_STIFF + e * STIFF_LEN) * LANES + b
        on = t >= Z[o]
        k_e, tht_e = Z[o + LANES], Z[o + 2 * LANES]
        k_s = k_e if on else k_s
        tht0 = tht_e if on else tht0
    return n0, n1, p0, p1, k_s, tht0


@njit(inline="always", error_model="numpy")
def _surface_into(Z, b, t):
    """Lane b's surface at t (:func:`_surface`) into the rows F_SNS0 ... F_STHT."""
    n0, n1, p0, p1, k_s, tht0 = _surface(Z, b, t)
    Z[F_SNS0 * LANES + b], Z[F_SNS1 * LANES + b] = n0, n1
    Z[F_SPS0 * LANES + b], Z[F_SPS1 * LANES + b] = p0, p1
    Z[F_SK * LANES + b], Z[F_STHT * LANES + b] = k_s, tht0


@njit(inline="always", error_model="numpy")
def _surface_rows(Z, b):
    """The surface the last pass left in lane b's rows: (n0, n1, p0, p1, k_s, theta0)."""
    return (
        Z[F_SNS0 * LANES + b],
        Z[F_SNS1 * LANES + b],
        Z[F_SPS0 * LANES + b],
        Z[F_SPS1 * LANES + b],
        Z[F_SK * LANES + b],
        Z[F_STHT * LANES + b],
    )


@njit(inline="always", error_model="numpy")
def _stage_time(Z, b, step, stage, substeps, r_t):
    """The time of RK4 stage ``stage`` of step ``step`` for lane b (loop.rk4_advance's; r_t:
    the loop's clock row, its period in the row after)."""
    t, h = Z[r_t * LANES + b], Z[(r_t + 1) * LANES + b]
    hs = h / substeps
    ti = t + step * hs
    return ti if stage == 0 else (ti + hs if stage == 3 else ti + 0.5 * hs)


@njit(inline="always", error_model="numpy")
def _quantise(v, step):
    return np.rint(v / step) * step if step > 0.0 else v  # np.round(x) is np.rint(x), half to even


@njit(inline="always", error_model="numpy")
def _nan_to_num(v):
    big = 1.7976931348623157e308
    return 0.0 if v != v else (big if v == np.inf else (-big if v == -np.inf else v))


@njit(inline="always", error_model="numpy")
def screen_force(Z, so, cf, init, f_meas, valid_q, dt, filter_a):
    """safety.screen_into (and supervisor_init_into at the first sample, ``init``) but for the
    joint state, as selects, for any n: the supervisor's memory (from Z[so], rows of LANES) and
    configuration (from Z[cf]) and the measured force; valid_q: whether the joint state is
    finite; filter_a: the force filter's coefficient. Returns (held, fault, approach, adapt,
    mem), mem the memory after the sample in MEM order (f_used is mem[0], engage
    mem[6]). MEM order: (ffilt, flast, invalid, valid, lost_t, mode, engage, fault, app_new,
    app_ref), safety's S_* rows but S_INIT."""
    f0 = f_meas if _finite(f_meas) else 0.0
    ffilt, flast = Z[so + sf.S_FFILT * LANES], Z[so + sf.S_FLAST * LANES]
    invalid, valid = Z[so + sf.S_INVALID * LANES], Z[so + sf.S_VALID * LANES]
    lost_t, mode = Z[so + sf.S_LOST_T * LANES], Z[so + sf.S_MODE * LANES]
    engage, fault = Z[so + sf.S_ENGAGE * LANES], Z[so + sf.S_FAULT * LANES]
    app_new, app_ref = Z[so + sf.S_APP_NEW * LANES], Z[so + sf.S_APP_REF * LANES]
    ffilt = f0 if init else ffilt
    flast = f0 if init else flast
    invalid = 0.0 if init else invalid
    valid = 0.0 if init else valid
    lost_t = 0.0 if init else lost_t
    mode = sf.MODE_CONTACT if init else mode
    engage = 1.0 if init else engage
    fault = 0.0 if init else fault
    app_new = 0.0 if init else app_new
    app_ref = 0.0 if init else app_ref

    valid_f = _finite(f_meas)
    held = not (valid_f & valid_q)
    f_raw = f_meas if valid_f else flast
    flast = f_meas if valid_f else flast
    invalid = invalid + 1.0 if held else 0.0
    valid = 0.0 if held else valid + 1.0
    clear = (fault > 0.0) & (valid >= Z[cf + sf.C_RECOVER * LANES])
    fault = 1.0 if invalid >= Z[cf + sf.C_MAX_INVALID * LANES] else (0.0 if clear else fault)
    fhz = Z[cf + sf.C_FILTER_HZ * LANES]
    filtered = ffilt + filter_a * (f_raw - ffilt)
    ffilt = filtered if (fhz > 0.0) & (not held) else (f_raw if fhz <= 0.0 else ffilt)
    f_sup = ffilt
    watch = Z[cf + sf.C_SUPERVISE * LANES] > 0.0
    lost_n = lost_t + dt if f_sup < Z[cf + sf.C_F_LOST * LANES] else 0.0
    to_app = (mode != sf.MODE_APPROACH) & (lost_n >= Z[cf + sf.C_T_LOST * LANES])
    to_blend = (not to_app) & (mode == sf.MODE_APPROACH) & (f_sup >= Z[cf + sf.C_F_CONTACT * LANES])
    mode_n = sf.MODE_APPROACH if to_app else (sf.MODE_BLEND if to_blend else mode)
    engage_n = 0.0 if to_app else engage
    app_new_n = 1.0 if to_app else app_new
    blending = mode_n == sf.MODE_BLEND
    t_blend = Z[cf + sf.C_T_BLEND * LANES]
    engage_n = min(1.0, engage_n + dt / t_blend) if blending else engage_n
    mode_n = sf.MODE_CONTACT if blending & (engage_n >= 1.0) else mode_n
    lost_t = lost_n if watch else lost_t
    mode = mode_n if watch else mode
    engage = engage_n if watch else engage
    app_new = app_new_n if watch else app_new
    is_fault = fault > 0.0
    approach = mode != sf.MODE_CONTACT
    adapt = 0.0 if (held | is_fault | approach) else 1.0
    mem = (ffilt, flast, invalid, valid, lost_t, mode, engage, fault, app_new, app_ref)
    return held, is_fault, approach, adapt, mem


@njit(inline="always", error_model="numpy")
def approach_point(Z, cf, depth, approach, mem, dt):
    """safety.approach_speed as selects: the approach speed at the tip's depth along n_hat,
    and the memory (MEM order) with the approach point advanced."""
    app_new, app_ref = mem[8], mem[9]
    v_app = Z[cf + sf.C_V_APPROACH * LANES]
    app_ref = depth if approach & (app_new > 0.0) else app_ref
    app_new = 0.0 if approach else app_new
    app_ref = app_ref + v_app * dt if approach else app_ref
    k_app = Z[cf + sf.C_K_APPROACH * LANES]
    v_app = v_app + k_app * (app_ref - depth) if approach else v_app
    return v_app, (*mem[:8], app_new, app_ref)


@njit(inline="always", error_model="numpy")
def store_supervisor(Z, so, mem, keep, nz):
    """The supervisor's memory (MEM order) into its rows where ``keep``, and its
    first sample marked done."""
    ffilt, flast, invalid, valid, lost_t, mode, engage, fault, app_new, app_ref = mem
    _set(Z, so + sf.S_FFILT * LANES, ffilt, keep, nz)
    _set(Z, so + sf.S_FLAST * LANES, flast, keep, nz)
    _set(Z, so + sf.S_INVALID * LANES, invalid, keep, nz)
    _set(Z, so + sf.S_VALID * LANES, valid, keep, nz)
    _set(Z, so + sf.S_LOST_T * LANES, lost_t, keep, nz)
    _set(Z, so + sf.S_MODE * LANES, mode, keep, nz)
    _set(Z, so + sf.S_ENGAGE * LANES, engage, keep, nz)
    _set(Z, so + sf.S_FAULT * LANES, fault, keep, nz)
    _set(Z, so + sf.S_INIT * LANES, 1.0, keep, nz)
    _set(Z, so + sf.S_APP_NEW * LANES, app_new, keep, nz)
    _set(Z, so + sf.S_APP_REF * LANES, app_ref, keep, nz)


@njit(inline="always", error_model="numpy")
def end_sample(Z, b, stop, record, t, duration, jm, nz):
    """How lane b's sample at t ends it: a stop (singular, with its Jacobian measure jm), or the
    last sample recorded; either way the lane is no longer alive."""
    _set(Z, Ln.Z_OUTCOME * LANES + b, float(L.OUT_SINGULAR), stop, nz)
    _set(Z, Ln.Z_JM * LANES + b, jm, stop, nz)
    _set(Z, Ln.Z_TSTOP * LANES + b, t, stop, nz)
    done = record & (t >= duration - 1e-9)
    _set(Z, Ln.Z_TSTOP * LANES + b, t, done, nz)
    _set(Z, Ln.Z_ALIVE * LANES + b, 0.0, stop | done, nz)


@njit(inline="always", error_model="numpy")
def _control(Z, b, dt, duration, cos1, delay, power):
    """The sample of lane b at its time: measure (sensors), screen and supervise, the law, the
    defences, the Euler update, the record folded into the metrics; the torque the plant gets
    and the terms and surface its first stage reuses. loop.closed_loop's arithmetic; every store
    a select on the lane being alive."""
    nz = Ln.keep_zero(dt)
    alive = Z[Ln.Z_ALIVE * LANES + b] > 0.0
    t = Z[F_T * LANES + b]
    q1, q2 = Z[Ln.Z_Q1 * LANES + b], Z[Ln.Z_Q2 * LANES + b]
    qd1, qd2 = Z[Ln.Z_QD1 * LANES + b], Z[Ln.Z_QD2 * LANES + b]
    th0, th1 = Z[Ln.Z_TH0 * LANES + b], Z[Ln.Z_TH1 * LANES + b]
    nh0, nh1, dF = Z[Ln.Z_NH0 * LANES + b], Z[Ln.Z_NH1 * LANES + b], Z[Ln.Z_DF * LANES + b]

    # The truth at the sample.
    T = _terms(Z, b, q1, q2, qd1, qd2)
    (M00, M01, M11, C00, C01, C10, g1, g2, px, py, J00, J01, J10, J11, Jd00, Jd01, Jd10, Jd11) = T
    ns0, ns1, ps0, ps1, k_s, tht0 = _surface_rows(Z, b)  # at t (the period's surface pass)
    dx_true = Z[Ln.P_RADIUS * LANES + b] - (0.0 + ns0 * (ps0 - px) + ns1 * (ps1 - py))
    mu_c = Z[Ln.P_MUC * LANES + b]
    mu_c = mu_c if power else 1.0
    f_true = force_law(k_s, dx_true, mu_c)

    # What the robot reports (plants.sensors.sensor_reading; the draws made by the pre-pass).
    f_s = f_true + Z[F_BIAS * LANES + b]
    f_s = f_s + Z[F_DNF * LANES + b]
    f_s = f_s + Z[F_DSP * LANES + b]
    f_s = _quantise(f_s, Z[F_RES * LANES + b])
    Z[F_FNOW * LANES + b] = f_s
    f_del = Z[F_FDEL * LANES + b]
    f_read = f_del if delay > 0 else f_s
    f_m = np.nan if Z[F_DROP * LANES + b] > 0.0 else f_read
    sensed = Z[F_SENSED * LANES + b] > 0.0
    f_meas = f_m if sensed else f_true
    enc = Z[F_ENCRES * LANES + b]
    qm1, qm2 = _quantise(q1, enc), _quantise(q2, enc)
    qdm1, qdm2 = qd1 + Z[F_DV1 * LANES + b], qd2 + Z[F_DV2 * LANES + b]

    # The supervisor (safety.supervisor_init_into, screen_into, approach_speed), n = 2.
    sup = Z[F_SUPERVISED * LANES + b] > 0.0
    so = F_SUP * LANES + b
    cf = F_CFG * LANES + b
    init = Z[so + sf.S_INIT * LANES] == 0.0
    # (every value loaded before it is selected: a load inside a branch keeps LLVM from
    # vectorising the lane loop)
    ql1, ql2 = Z[F_QL1 * LANES + b], Z[F_QL2 * LANES + b]
    qdl1, qdl2 = Z[F_QDL1 * LANES + b], Z[F_QDL2 * LANES + b]
    ql1 = _nan_to_num(qm1) if init else ql1
    ql2 = _nan_to_num(qm2) if init else ql2
    qdl1 = _nan_to_num(qdm1) if init else qdl1
    qdl2 = _nan_to_num(qdm2) if init else qdl2
    valid_q = _finite(qm1) & _finite(qm2) & _finite(qdm1) & _finite(qdm2)
    held, is_fault, approach, adapt, mem = screen_force(
        Z, so, cf, init, f_meas, valid_q, dt, Z[F_FILTER_A * LANES + b]
    )
    qu1, qu2 = (qm1, qm2) if valid_q else (ql1, ql2)
    qdu1, qdu2 = (qdm1, qdm2) if valid_q else (qdl1, qdl2)
    ql1, ql2, qdl1, qdl2 = qu1, qu2, qdu1, qdu2
    # the plain controller: the measurement as it is
    qu1, qu2, qdu1, qdu2 = (qu1, qu2, qdu1, qdu2) if sup else (qm1, qm2, qdm1, qdm2)
    f_use = mem[0] if sup else f_meas
    adapt = adapt if sup else 1.0
    engage = mem[6] if sup else 1.0

    # The controller's model at the joint state it uses (the same arm: the same function).
    Tc = _terms(Z, b, qu1, qu2, qdu1, qdu2)
    pxc, pyc = Tc[8], Tc[9]
    depth = (0.0 + nh0 * pxc + nh1 * pyc) / np.sqrt(0.0 + nh0 * nh0 + nh1 * nh1)
    v_app, mem = approach_point(Z, cf, depth, approach, mem, dt)
    v_app = v_app if sup else 0.0

    # References at the lane's time (the pre-pass's rows).
    ro = F_REF * LANES + b
    fd, fd_dot, fd_ddot = Z[ro], Z[ro + LANES], Z[ro + 2 * LANES]
    pd0, pd1 = Z[ro + 3 * LANES], Z[ro + 4 * LANES]
    pdd0, pdd1 = Z[ro + 5 * LANES], Z[ro + 6 * LANES]
    pddd0, pddd1 = Z[ro + 7 * LANES], Z[ro + 8 * LANES]

    mu = Z[Ln.P_MU * LANES + b]
    mu = mu if power else 1.0
    beta, gamma = Z[Ln.P_BETA * LANES + b], Z[Ln.P_GAMMA * LANES + b]
    k_f, eps = Z[Ln.P_KF * LANES + b], Z[Ln.P_EPS * LANES + b]
    D00, D01 = Z[Ln.P_D00 * LANES + b], Z[Ln.P_D01 * LANES + b]
    D10, D11 = Z[Ln.P_D10 * LANES + b], Z[Ln.P_D11 * LANES + b]
    G0, G1 = Z[Ln.P_G_0 * LANES + b], Z[Ln.P_G_1 * LANES + b]
    Gn0, Gn1 = Z[Ln.P_GN0 * LANES + b], Z[Ln.P_GN1 * LANES + b]
    n00, n01 = Z[Ln.P_N00 * LANES + b], Z[Ln.P_N01 * LANES + b]
    (u1, u2, thd0, thd1, nd0, nd1, dF_dot, s0, s1, _, _, _, _, jm) = adaptive_law_planar_blended(
        Tc,
        (qdu1, qdu2),
        f_use,
        (fd, fd_dot, fd_ddot, pd0, pd1, pdd0, pdd1, pddd0, pddd1),
        (th0, th1),
        (nh0, nh1),
        dF,
        (n00, n01),
        (Z[Ln.P_ALPHA * LANES + b], beta, gamma, k_f, eps, mu, Z[Ln.P_R * LANES + b]),
        (D00, D01, D10, D11),
        (G0, G1),
        (Gn0, Gn1),
        adapt,
        engage,
        v_app,
    )
    singular = jm < law.SINGULARITY_TOL

    # The defences on the law's output (safety.supervise_output), n = 2.
    status = (sf.APPROACH if engage == 0.0 else sf.REENGAGE) if approach else sf.ADAPTING
    bad = is_fault | singular | (not (_finite(u1) & _finite(u2)))
    g1c, g2c = Tc[6], Tc[7]
    safe1 = (g1c - D00 * qdu1) - D01 * qdu2
    safe2 = (g2c - D10 * qdu1) - D11 * qdu2
    safe_ok = _finite(safe1) & _finite(safe2)
    safe1, safe2 = (safe1, safe2) if safe_ok else (0.0, 0.0)
    u1s, u2s = (safe1, safe2) if bad else (u1, u2)
    thd0s, thd1s = (thd0 * 0.0, thd1 * 0.0) if bad else (thd0, thd1)
    nd0s, nd1s = (nd0 * 0.0, nd1 * 0.0) if bad else (nd0, nd1)
    dF_dots = 0.0 if bad else dF_dot
    status = sf.FAULT if bad else (sf.HOLD if held else status)
    tc0, tc1 = Z[F_TAUC0 * LANES + b], Z[F_TAUC1 * LANES + b]
    sat = (u1s > tc0) | (u1s < -tc0) | (u2s > tc1) | (u2s < -tc1)
    u1s = tc0 if u1s > tc0 else (-tc0 if u1s < -tc0 else u1s)
    u2s = tc1 if u2s > tc1 else (-tc1 if u2s < -tc1 else u2s)
    dF_dots = 0.0 if sat & (Z[cf + sf.C_ANTIWINDUP * LANES] > 0.0) else dF_dots
    status = sf.SATURATED if sat & (status == sf.ADAPTING) else status
    leak = Z[cf + sf.C_LEAK * LANES]
    leaking = (leak > 0.0) & (adapt > 0.0)
    thr0, thr1 = Z[F_THREF0 * LANES + b], Z[F_THREF1 * LANES + b]
    thd0s = thd0s - leak * (th0 - thr0) if leaking else thd0s
    thd1s = thd1s - leak * (th1 - thr1) if leaking else thd1s
    u1, u2 = (u1s, u2s) if sup else (u1, u2)
    thd0, thd1 = (thd0s, thd1s) if sup else (thd0, thd1)
    nd0, nd1 = (nd0s, nd1s) if sup else (nd0, nd1)
    dF_dot = dF_dots if sup else dF_dot
    code = status if sup else 0
    th0_n, th1_n, nh0_n, nh1_n, dF_n = euler_update_planar(
        (th0, th1), (nh0, nh1), dF, (thd0, thd1), (nd0, nd1), dF_dot, dt, (n00, n01), (Gn0, Gn1), eps
    )

    # The record (loop.fill_row: the truth at t, the estimates before the step) into the metrics.
    df = f_true - fd
    e_tan = -ns1 * (px - pd0) + ns0 * (py - pd1)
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
        (tht0, 0.0 + ns0 * ps0 + ns1 * ps1),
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
    cang = Ln.cos_angle(ab, aa, bb)

    stop = alive & singular & (not sup)  # the plain controller stops at a singular J
    record = alive & (not stop)
    u_abs, u_finite = max(abs(u1), abs(u2)), _finite(u1) & _finite(u2)
    finite = Ln.series_finite2(px, py, q1, q2, qd1, qd2, nh0, nh1, dF)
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
    _set(Z, Ln.Z_QS1 * LANES + b, qm1, stop, nz)
    _set(Z, Ln.Z_QS2 * LANES + b, qm2, stop, nz)
    end_sample(Z, b, stop, record, t, duration, jm, nz)
    _set(Z, Ln.Z_TH0 * LANES + b, th0_n, record, nz)
    _set(Z, Ln.Z_TH1 * LANES + b, th1_n, record, nz)
    _set(Z, Ln.Z_NH0 * LANES + b, nh0_n, record, nz)
    _set(Z, Ln.Z_NH1 * LANES + b, nh1_n, record, nz)
    _set(Z, Ln.Z_DF * LANES + b, dF_n, record, nz)
    # the supervisor's memory (written only for the supervised controller that recorded)
    keep = record & sup
    store_supervisor(Z, so, mem, keep, nz)
    _set(Z, F_QL1 * LANES + b, ql1, keep, nz)
    _set(Z, F_QL2 * LANES + b, ql2, keep, nz)
    _set(Z, F_QDL1 * LANES + b, qdl1, keep, nz)
    _set(Z, F_QDL2 * LANES + b, qdl2, keep, nz)
    # The torque the plant gets (plants.sensors.Saturated), the terms its first stage reuses
    # (and the surface, still in its rows).
    tau0, tau1 = Z[Ln.P_TAU0 * LANES + b], Z[Ln.P_TAU1 * LANES + b]
    Z[Ln.Z_UA1 * LANES + b] = tau0 if u1 > tau0 else (-tau0 if u1 < -tau0 else u1)
    Z[Ln.Z_UA2 * LANES + b] = tau1 if u2 > tau1 else (-tau1 if u2 < -tau1 else u2)
    store_terms(Z, b, T)


@njit(inline="always", error_model="numpy")
def _stage_point(Z, b, stage, hs):
    """Lane b's state at RK4 stage ``stage`` of a step over hs: x for the first, x + c k of the
    stage before for the others (loop.rk4_advance)."""
    x0, x1 = Z[Ln.Z_Q1 * LANES + b], Z[Ln.Z_Q2 * LANES + b]
    x2, x3 = Z[Ln.Z_QD1 * LANES + b], Z[Ln.Z_QD2 * LANES + b]
    ko = F_K0 * LANES + b
    kp0, kp1, kp2, kp3 = Z[ko], Z[ko + LANES], Z[ko + 2 * LANES], Z[ko + 3 * LANES]
    c = hs if stage == 3 else 0.5 * hs
    return (x0, x1, x2, x3) if stage == 0 else (x0 + c * kp0, x1 + c * kp1, x2 + c * kp2, x3 + c * kp3)


@njit(inline="always", error_model="numpy")
def _stage_terms(Z, b, stage, substeps):
    """The robot terms at lane b's stage point into the Z_TERMS rows, for :func:`_plant_stage`
    (every stage but the first of the first step, which takes the sample's). A loop of its own:
    with a flag choosing between these and the sample's terms inside the stage, LLVM computed
    both and blended them."""
    y0, y1, y2, y3 = _stage_point(Z, b, stage, Z[F_H * LANES + b] / substeps)
    store_terms(Z, b, _terms(Z, b, y0, y1, y2, y3))


@njit(inline="always", error_model="numpy")
def _plant_stage(Z, b, stage, final, substeps, k, dt, power):
    """One stage of one RK4 step of eq (3) over hs = h / substeps for lane b
    (loop.rk4_advance: the robot terms at the stage point from the Z_TERMS rows, the surface and
    stiffness at the stage's time, which the stage's surface pass left in the rows; the first
    stage of the first step reuses the sample's terms and surface). The stage derivative goes into the K
    rows for the next stage, and into the ACC rows in rk4_advance's order ((k1 + 2 k2) + 2 k3)
    + k4; after the fourth stage the state advances, and after the last step the lane's clock
    (loop.closed_loop's rule) and the divergence test. The stages are one loop over the lanes
    each, so that each kernel here is inlined once (numba copies what it inlines)."""
    nz = Ln.keep_zero(dt)
    go = Z[Ln.Z_ALIVE * LANES + b] > 0.0
    t, h = Z[F_T * LANES + b], Z[F_H * LANES + b]
    hs = h / substeps
    x0, x1 = Z[Ln.Z_Q1 * LANES + b], Z[Ln.Z_Q2 * LANES + b]
    x2, x3 = Z[Ln.Z_QD1 * LANES + b], Z[Ln.Z_QD2 * LANES + b]
    ua1, ua2 = Z[Ln.Z_UA1 * LANES + b], Z[Ln.Z_UA2 * LANES + b]
    ko = F_K0 * LANES + b
    y0, y1, y2, y3 = _stage_point(Z, b, stage, hs)
    T = load_terms(Z, b)
    sn0, sn1, sp0, sp1, sk, _ = _surface_rows(Z, b)  # at the stage's time (its surface pass)
    a0, a1 = accel_at(Z, b, T, y2, y3, ua1, ua2, sn0, sn1, sp0, sp1, sk, power)
    Z[ko], Z[ko + LANES], Z[ko + 2 * LANES], Z[ko + 3 * LANES] = y2, y3, a0, a1
    ao = F_ACC0 * LANES + b
    acc0, acc1, acc2, acc3 = Z[ao], Z[ao + LANES], Z[ao + 2 * LANES], Z[ao + 3 * LANES]
    w = 1.0 if stage == 0 or stage == 3 else 2.0
    acc0, acc1 = (y2, y3) if stage == 0 else (acc0 + w * y2, acc1 + w * y3)
    acc2, acc3 = (a0, a1) if stage == 0 else (acc2 + w * a0, acc3 + w * a1)
    Z[ao], Z[ao + LANES], Z[ao + 2 * LANES], Z[ao + 3 * LANES] = acc0, acc1, acc2, acc3
    # After the fourth stage the state advances; after the last step's, the clock (a clipped
    # last period ends at the duration, a jittered one where its draw puts it) and the
    # divergence test. Every store a select: a branch around a store keeps the loop scalar.
    adv = go & (stage == 3)
    w6 = hs / 6.0
    n0, n1, n2, n3 = x0 + w6 * acc0, x1 + w6 * acc1, x2 + w6 * acc2, x3 + w6 * acc3
    _set(Z, Ln.Z_Q1 * LANES + b, n0, adv, nz)
    _set(Z, Ln.Z_Q2 * LANES + b, n1, adv, nz)
    _set(Z, Ln.Z_QD1 * LANES + b, n2, adv, nz)
    _set(Z, Ln.Z_QD2 * LANES + b, n3, adv, nz)
    t_next = (k + 1) * dt if (Z[F_JIT * LANES + b] == 0.0) & (h == dt) else t + h
    _set(Z, F_T * LANES + b, t_next, adv & final, nz)
    vmax = Z[Ln.P_VMAX * LANES + b]
    ok = _finite(n0) & _finite(n1) & _finite(n2) & _finite(n3) & (abs(n2) < vmax) & (abs(n3) < vmax)
    diverged = adv & final & (not ok)
    _set(Z, Ln.Z_OUTCOME * LANES + b, float(L.OUT_DIVERGED), diverged, nz)
    _set(Z, Ln.Z_TSTOP * LANES + b, t_next, diverged, nz)
    _set(Z, Ln.Z_ALIVE * LANES + b, 0.0, diverged, nz)


# fastmath=False stated: numba compiles a callee that leaves it unset with its caller's flags, and
# the lane loop's fused multiply-adds would move h and the references off the per-run loop's
@njit(cache=True, nogil=True, error_model="numpy", _nrt=False, fastmath=False)
def prepass(Z, S, FR, PR, scr, k, dt, duration, shared, m, r_sensed, r_draws, r_t, r_h, r_ref):
    """Per lane, the period's inputs that are not arithmetic: the sensor draws of sample k
    (plants.sensors.sensor_reading's, :func:`_draws`), the NaN bursts, the period h
    (loop.closed_loop's jitter and clipping) and the references at the lane's time; when
    ``shared`` (the lanes' references are the same), once per distinct time (the lanes that are
    still running share theirs; a stopped lane's clock stays where it stopped). A function of
    its own, called once per period: compiled without the lane loop's fused multiply-adds, so
    that h and the references are the per-run loop's to the last bit. The rows are the loop's
    (m joints and position coordinates): r_sensed whether the lane has sensors, from r_draws the
    force noise, spike, dropout and m velocity-noise draws, r_t and r_h the clock and period,
    from r_ref the 3 + 3 m reference values (scr: see :func:`scratch_len`)."""
    if k == 0:
        stage_inputs(Z, S, scr, m, r_sensed)
    _draws(Z, scr, k, m, r_draws)
    d = 3 + 3 * m
    flag = d + N_STAGED * LANES
    if scr[flag + D_BURSTS] > 0.0:  # the NaN bursts (a lane's own number of them)
        for b in range(LANES):
            if Z[r_sensed * LANES + b] > 0.0:
                for j in range(int(S[b, S_NB])):
                    first, count = S[b, S_BURSTS + 2 * j], S[b, S_BURSTS + 2 * j + 1]
                    if first <= k < first + count:
                        Z[(r_draws + 2) * LANES + b] = 1.0
    if scr[flag + D_JIT] > 0.0:  # the period, clipped at the end (loop.closed_loop's)
        for b in range(LANES):
            t, jit = Z[r_t * LANES + b], scr[d + D_JIT * LANES + b]
            u = _uniform_draw(int(scr[d + D_JSEED * LANES + b]), k, sn.JITTER_STREAM)
            h = dt * (1.0 + jit * (2.0 * u - 1.0)) if jit != 0 else dt
            Z[r_h * LANES + b] = min(h, duration - t) if duration - t > 1e-9 else h
    else:
        for b in range(LANES):
            t = Z[r_t * LANES + b]
            Z[r_h * LANES + b] = min(dt, duration - t) if duration - t > 1e-9 else dt
    t0 = Z[r_t * LANES]
    one_time = shared
    for b in range(LANES):
        one_time &= Z[r_t * LANES + b] == t0
    if one_time:  # one evaluation for the block, copied to every lane
        reference_at(FR[0], t0, scr[0:1], scr[1:2], scr[2:3])
        reference_at(PR[0], t0, scr[3 : 3 + m], scr[3 + m : 3 + 2 * m], scr[3 + 2 * m : 3 + 3 * m])
        for i in range(3 + 3 * m):  # f_d, f_d', f_d'', p_d, p_d', p_d''
            v = scr[i]
            for b in range(LANES):
                Z[(r_ref + i) * LANES + b] = v
        return
    t_ref = np.nan
    for b in range(LANES):
        t = Z[r_t * LANES + b]
        if not shared or t != t_ref:
            reference_at(FR[b], t, scr[0:1], scr[1:2], scr[2:3])
            reference_at(PR[b], t, scr[3 : 3 + m], scr[3 + m : 3 + 2 * m], scr[3 + 2 * m : 3 + 3 * m])
            t_ref = t
        for i in range(3 + 3 * m):
            Z[(r_ref + i) * LANES + b] = scr[i]


# The scratch array scr: the references' 3 + 3 m values (reference_at's outputs), then the
# per-lane inputs of the pre-pass staged once per block (N_STAGED rows of LANES: the seed, then
# the force noise, spike probability, spike magnitude, dropout probability and velocity noise
# of the lanes with sensors, 0 for the others, the jitter and its seed), then whether some lane
# has each (N_STAGED entries; at D_BURSTS, NaN bursts).
(D_SEED, D_NOISE, D_SPIKE_P, D_SPIKE_MAG, D_DROP, D_VEL, D_JIT, D_JSEED) = range(8)
N_STAGED = 8
D_BURSTS = D_SEED
_D_SP = (-1, sn.SP_NOISE, sn.SP_SPIKE_P, sn.SP_SPIKE_MAG, sn.SP_DROPOUT, sn.SP_VEL_STD)


def scratch_len(m: int) -> int:
    """The length of a block's scratch array scr for m position coordinates."""
    return 3 + 3 * m + N_STAGED * (LANES + 1)


@njit(inline="always", error_model="numpy")
def stage_inputs(Z, S, scr, m, r_sensed):
    """The pre-pass's per-lane inputs into scr (see scratch_len), once per block: contiguous
    rows, so that the loops over the lanes that read them are vector instructions (S's rows are
    the lanes)."""
    o = 3 + 3 * m
    flag = o + N_STAGED * LANES
    for j in range(N_STAGED):
        scr[flag + j] = 0.0
    for b in range(LANES):
        sensed = Z[r_sensed * LANES + b] > 0.0
        scr[o + b] = S[b, S_SEED]
        for j in range(1, 6):
            v = S[b, S_SP + _D_SP[j]] if sensed else 0.0
            scr[o + j * LANES + b] = v
            if v > 0.0:
                scr[flag + j] = 1.0
        scr[o + D_JIT * LANES + b], scr[o + D_JSEED * LANES + b] = S[b, S_JIT], S[b, S_JSEED]
        if S[b, S_JIT] != 0:
            scr[flag + D_JIT] = 1.0
        if sensed and S[b, S_NB] > 0:
            scr[flag + D_BURSTS] = 1.0


# The sensor model's draws inlined into the pre-pass's lane loops, so that they vectorise (the
# per-run loop calls them as functions: inlined there too, they cost it compile time for nothing).
_normal_draw = njit(inline="always", error_model="numpy")(sn.normal_draw)
_uniform_draw = njit(inline="always", error_model="numpy")(sn.uniform_draw)


@njit(inline="always", error_model="numpy")
def _draws(Z, scr, k, m, r_draws):
    """The sensor draws of sample k into the draw rows (force noise, spike, dropout and the m
    velocity noises; 0 where a lane has no such effect), as plants.sensors.sensor_reading makes
    them, from the inputs :func:`stage_inputs` left. Each kind is one loop over the lanes, run
    where some lane has that effect: the draws are arithmetic (splitmix64 and vmath's log and
    cosine), so the loop is vector instructions, every lane drawing and a select keeping the
    lanes that use the draw."""
    d = 3 + 3 * m
    flag = d + N_STAGED * LANES
    o = r_draws * LANES
    if scr[flag + D_NOISE] > 0.0:
        for b in range(LANES):
            noise = scr[d + D_NOISE * LANES + b]
            dnf = noise * _normal_draw(int(scr[d + b]), k, sn.NORMAL_FORCE)
            Z[o + b] = dnf if noise > 0.0 else 0.0
    else:
        _zero_row(Z, o)
    if scr[flag + D_SPIKE_P] > 0.0:
        for b in range(LANES):
            seed, spike_p = int(scr[d + b]), scr[d + D_SPIKE_P * LANES + b]
            hit = (spike_p > 0.0) & (_uniform_draw(seed, k, sn.UNIFORM_SPIKE) < spike_p)
            sign = 1.0 if _uniform_draw(seed, k, sn.UNIFORM_SPIKE_SIGN) < 0.5 else -1.0
            Z[o + LANES + b] = scr[d + D_SPIKE_MAG * LANES + b] * sign if hit else 0.0
    else:
        _zero_row(Z, o + LANES)
    if scr[flag + D_DROP] > 0.0:
        for b in range(LANES):
            p_drop = scr[d + D_DROP * LANES + b]
            hit = (p_drop > 0.0) & (_uniform_draw(int(scr[d + b]), k, sn.UNIFORM_DROPOUT) < p_drop)
            Z[o + 2 * LANES + b] = 1.0 if hit else 0.0
    else:
        _zero_row(Z, o + 2 * LANES)
    for i in range(m):
        ov = (r_draws + 3 + i) * LANES
        if scr[flag + D_VEL] > 0.0:
            for b in range(LANES):
                vel = scr[d + D_VEL * LANES + b]
                dv = vel * _normal_draw(int(scr[d + b]), k, sn.NORMAL_VELOCITY + i)
                Z[ov + b] = dv if vel > 0.0 else 0.0
        else:
            _zero_row(Z, ov)


@njit(inline="always")
def _zero_row(Z, o):
    """Every lane's entry of the row at offset o to 0."""
    for b in range(LANES):
        Z[o + b] = 0.0


def full_period_loop(control, fixed_surface, surface_into, stage_terms, plant_stage, rows, power, name):
    """The period loop of a block beyond the plain case, for the lane functions of a loop:
    ``control(Z, b, dt, duration, cos1, delay, power)`` makes lane b's sample,
    ``fixed_surface(Z, b)`` writes its fixed surface into its surface rows and
    ``surface_into(Z, b, t)`` its surface at t, ``stage_terms(Z, b, stage, substeps)`` leaves
    the robot terms at a stage point, ``plant_stage(Z, b, stage, final, substeps, k, dt,
    power)`` makes one RK4 stage. rows = (the loop's N_ROWS, m, and its rows of the sensors'
    flag, the draws, the clock, the period, the references, the reading now and the delayed
    reading); power: whether some lane has mu != 1. Returns the compiled ``run(Z, S, FR, PR, scr,
    dt, duration, substeps, window, cos1, delay, shared, events)``, named ``name``, which a cached
    entry point inlines (see :func:`.lanes.period_loop` and :func:`.lanes.compile_loop`)."""
    n_rows, m, r_sensed, r_draws, r_t, r_h, r_ref, r_fnow, r_fdel = rows

    def run(Z, S, FR, PR, scr, dt, duration, substeps, window, cos1, delay, shared, events):
        # np.int64: a literal 0 would have numba compile the pre-pass twice, for k = 0 and for k
        k = np.int64(0)
        d0 = n_rows + window * L.RING_COLS
        dl = delay + 1
        for b in range(LANES):  # the fixed surface (what surface_into gives where no event applies)
            fixed_surface(Z, b)
        while True:
            prepass(Z, S, FR, PR, scr, k, dt, duration, shared, m, r_sensed, r_draws, r_t, r_h, r_ref)
            if events:
                for b in range(LANES):
                    surface_into(Z, b, Z[r_t * LANES + b])
            fresh = delay == 0 or k == 0  # the first reading until the line fills (sensor_reading)
            if not fresh:
                rd = (d0 + max(0, k - delay) % dl) * LANES
                for b in range(LANES):
                    Z[r_fdel * LANES + b] = Z[rd + b]
            later = 0 if fresh else 1
            for b in range(LANES):
                control(Z, b, dt, duration, cos1, later, power)
            ring0 = (n_rows + (k % window) * L.RING_COLS) * LANES
            for b in range(LANES):
                Ln._ring(Z, b, ring0, Ln.keep_zero(dt))
            if delay > 0:
                wr = (d0 + k % dl) * LANES
                for b in range(LANES):
                    Z[wr + b] = Z[r_fnow * LANES + b]
            alive = 0.0
            for b in range(LANES):
                alive += Z[Ln.Z_ALIVE * LANES + b]
            if alive == 0.0:
                break
            for step in range(substeps):
                final = step == substeps - 1
                for stage in range(4):
                    reuse = stage == 0 and step == 0
                    if events and not reuse:  # (the first stage's surface is the sample's)
                        for b in range(LANES):
                            surface_into(Z, b, _stage_time(Z, b, step, stage, substeps, r_t))
                    if not reuse:  # (the first stage's terms are the sample's)
                        for b in range(LANES):
                            stage_terms(Z, b, stage, substeps)
                    for b in range(LANES):
                        plant_stage(Z, b, stage, final, substeps, k, dt, power)
            k += 1
        return k + 1

    return Ln.compile_loop(run, name)


@njit(inline="always", error_model="numpy")
def _fixed_surface(Z, b):
    """The fixed surface into lane b's surface rows (what _surface gives where no event applies)."""
    Z[F_SNS0 * LANES + b], Z[F_SNS1 * LANES + b] = Z[Ln.P_NS0 * LANES + b], Z[Ln.P_NS1 * LANES + b]
    Z[F_SPS0 * LANES + b], Z[F_SPS1 * LANES + b] = Z[Ln.P_PS0 * LANES + b], Z[Ln.P_PS1 * LANES + b]
    Z[F_SK * LANES + b], Z[F_STHT * LANES + b] = Z[Ln.P_K * LANES + b], Z[Ln.P_THT0 * LANES + b]


# Advance a block of LANES runs to their ends (or stops). Z: the rows of N_ROWS, the metrics
# ring (window * RING_COLS rows), the delay line (delay + 1 rows); S, FR, PR the side arrays of
# blocks.full_arrays, scr (9,) scratch; events: some lane has contact events. The surface each
# lane meets is computed by a pass of its own, before the sample and before each RK4 stage;
# without events it is the fixed surface, written once. _run is the loop for mu = 1 (folded in:
# the lane loops hold no call), _run_pow the one for mu != 1. They return the periods run.
_LOOP = (
    _control,
    _fixed_surface,
    _surface_into,
    _stage_terms,
    _plant_stage,
    (N_ROWS, 2, F_SENSED, F_DNF, F_T, F_H, F_REF, F_FNOW, F_FDEL),
)
_run = full_period_loop(*_LOOP, False, "lanes_full_loop")
_run_pow = full_period_loop(*_LOOP, True, "lanes_full_loop_pow")


@njit(cache=True, nogil=True, error_model="numpy", _nrt=False, fastmath={"contract"})
def run_block(Z, S, FR, PR, scr, dt, duration, substeps, window, cos1, delay, shared, events):
    """:func:`_run` for blocks whose lanes all have mu = 1: the lane loops without a call."""
    return _run(Z, S, FR, PR, scr, dt, duration, substeps, window, cos1, delay, shared, events)


@njit(cache=True, nogil=True, error_model="numpy", _nrt=False, fastmath={"contract"})
def run_block_pow(Z, S, FR, PR, scr, dt, duration, substeps, window, cos1, delay, shared, events):
    """:func:`_run` for blocks with a force-law exponent mu != 1 (compiled on first use)."""
    return _run_pow(Z, S, FR, PR, scr, dt, duration, substeps, window, cos1, delay, shared, events)


def warm_up_block(fn, n_rows: int, m: int) -> None:
    """Load (or compile) the block loop ``fn`` of a module whose rows end at n_rows (m joints and
    position coordinates), by running it on a block of zeros over no time."""
    if not fn.signatures:
        Z = np.zeros((n_rows + L.RING_COLS + 1) * LANES)
        S = np.zeros((LANES, side_len(0)))
        FR, PR = np.zeros((LANES, 1, L.term_len(1))), np.zeros((LANES, 1, L.term_len(m)))
        fn(Z, S, FR, PR, np.zeros(scratch_len(m)), 1.0, 0.0, 1, 1, 0.0, 0, True, True)


def warm_up(plain: bool = True, power: bool = False) -> None:
    """Load (or compile) this loop's compiled functions before threads race for them: the
    mu = 1 loop (``plain``) and the mu != 1 loop (``power``)."""
    Ln.warm_up(plain=False, power=False)
    for fn, wanted in ((run_block, plain), (run_block_pow, power)):
        if wanted:
            warm_up_block(fn, N_ROWS, 2)
