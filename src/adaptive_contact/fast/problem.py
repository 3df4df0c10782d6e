"""From a built :class:`~adaptive_contact.scenarios.Setup` to the flat problem vector of
:mod:`.layout` that the compiled loop reads.

Supported: the analytic plant (:class:`~adaptive_contact.plants.AnalyticPlant`) of the planar
two-link arm or the Cartesian robot, wrapped in any of :class:`~adaptive_contact.plants.sensors.Sensed`
(once) and :class:`~adaptive_contact.plants.sensors.Saturated`; the contact events of
:mod:`adaptive_contact.contact`; references built from Constant, Sinusoid, MinimumJerk and Sum;
the plain :class:`~adaptive_contact.controller.AdaptiveController` or the
:class:`~adaptive_contact.controller.safety.SupervisedController`; sampled-data mode with any
rate, jitter and plant substeps. Anything else raises :class:`FastUnsupported`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from .. import contact as contact_mod
from .. import metrics
from .. import trajectories as traj
from ..controller import AdaptiveController
from ..controller.safety import N_CFG, SUP_HEAD, SupervisedController, SupervisedState
from ..plants import AnalyticPlant
from ..plants.sensors import N_SP, Saturated, Sensed, burst_samples, sensor_vector
from ..robots import CartesianRobot, PlanarTwoLink
from ..simulation import DIVERGENCE_SPEED, SampledData
from . import layout as L
from .packing import pack_rows


class FastUnsupported(TypeError):
    """The set-up uses something the compiled loop does not implement (the reference path
    ``Setup.simulate`` still runs it)."""


@dataclass(frozen=True, eq=False)
class FastProblem:
    """One run as the compiled loop sees it.

    vector: the problem vector (:data:`.layout.PROBLEM`, made by :func:`.packing.pack_rows`);
    n, m, d: joints, task and position dimensions; max_samples: an upper bound on the recorded
    samples; sensed: a force reading is recorded (``f_measured``, present when the plant has
    sensor or actuator wrappers); meta: the SimulationResult's meta (scenario name, mu,
    stiffness-limit context); rate_hz, duration.
    """

    vector: np.ndarray
    n: int
    m: int
    d: int
    max_samples: int
    sensed: bool
    supervised: bool
    rate_hz: float
    duration: float
    meta: dict = field(default_factory=dict)

    @classmethod
    def _of(cls, vector, n, m, d, max_samples, sensed, supervised, rate_hz, duration, meta) -> FastProblem:
        """The problem of these fields, as the constructor makes it, without its frozen
        assignments (a batch makes one per run)."""
        prob = object.__new__(cls)
        prob.__dict__.update(
            vector=vector,
            n=n,
            m=m,
            d=d,
            max_samples=max_samples,
            sensed=sensed,
            supervised=supervised,
            rate_hz=rate_hz,
            duration=duration,
            meta=meta,
        )
        return prob

    @functools.cached_property
    def unpacked(self):
        """The problem vector's fields (:func:`.layout.unpack`), unpacked once."""
        return L.unpack(self.vector)

    @property
    def ncols(self) -> int:
        return L.columns(self.n, self.m, self.d)[-1]


def _robot(robot) -> tuple[int, np.ndarray]:
    if isinstance(robot, PlanarTwoLink):
        return L.ROBOT_PLANAR2, np.asarray(robot.params, dtype=float)
    if isinstance(robot, CartesianRobot):
        return L.ROBOT_CARTESIAN, np.asarray(robot.params, dtype=float)
    raise FastUnsupported(
        f"the fast path supports PlanarTwoLink and CartesianRobot, got {type(robot).__name__}"
    )


@functools.lru_cache(maxsize=32)
def _constant(shape, value: float) -> np.ndarray:
    """A read-only array of one value: the fields most runs share are one object (which the
    packer converts once for all of them)."""
    out = np.full(shape, value)
    out.flags.writeable = False
    return out


_ZERO_CFG, _ZERO_SP, _NO_BURSTS, _NO_EVENTS = (
    _constant(s, 0.0) for s in (N_CFG, N_SP, (0, 2), (0, L.EV_LEN))
)
# _terms writes a Constant's and a Sinusoid's term as a literal row in the R_* order
assert (L.R_KIND, L.R_OMEGA, L.R_T, L.R_T0, L.R_A) == (0, 1, 2, 3, 4)


_NUMBERS = (float, int)
_WRAPPERS = (Sensed, Saturated)
_CONSTANT, _SINUSOID = float(L.REF_CONSTANT), float(L.REF_SINUSOID)
_F64 = np.dtype(np.float64)
# the types whose float() _vec takes for a scalar coefficient without converting an array
_SCALARS = frozenset((float, int, np.float64))


def _shape(a) -> tuple:
    return a.shape if type(a) is np.ndarray else np.shape(a)


def _vec(v, k: int) -> list:
    """A reference coefficient as k floats."""
    if type(v) is float:
        return [v] * k
    if type(v) is np.ndarray and v.dtype is _F64 and v.shape == (k,):
        return v.tolist()
    if isinstance(v, _NUMBERS):
        return [float(v)] * k
    a = np.asarray(v, dtype=float)
    if a.ndim == 0:
        return [float(a)] * k
    return a.tolist() if a.shape == (k,) else np.broadcast_to(a, (k,)).tolist()


def _terms(trajectory, k: int, what: str) -> list[list]:
    """The trajectory as a list of reference terms of dimension k, each a list of floats (a Sum
    flattens)."""
    kind = type(trajectory)
    if kind is traj.Constant or (kind is not traj.Sinusoid and isinstance(trajectory, traj.Constant)):
        return [[_CONSTANT, 0.0, 0.0, 0.0] + _vec(trajectory.value, k) + [0.0] * (2 * k)]
    if kind is traj.Sinusoid or isinstance(trajectory, traj.Sinusoid):
        o, a, p = trajectory.offset, trajectory.amplitude, trajectory.phase
        if k == 1 and type(o) in _SCALARS and type(a) in _SCALARS and type(p) in _SCALARS:
            return [[_SINUSOID, float(trajectory.omega), 0.0, 0.0, float(o), float(a), float(p)]]
        return [[_SINUSOID, float(trajectory.omega), 0.0, 0.0] + _vec(o, k) + _vec(a, k) + _vec(p, k)]
    if isinstance(trajectory, traj.Sum):
        return [row for part in trajectory.parts for row in _terms(part, k, what)]
    a, b = slice(L.R_A, L.R_A + k), slice(L.R_A + k, L.R_A + 2 * k)
    row = [0.0] * L.term_len(k)
    if isinstance(trajectory, traj.MinimumJerk):
        row[L.R_KIND], row[L.R_T] = float(L.REF_MINJERK), float(trajectory.duration)
        row[L.R_T0] = float(trajectory.t0)
        row[a], row[b] = _vec(trajectory.start, k), _vec(trajectory.end, k)
    elif isinstance(trajectory, traj.PiecewiseLinear):
        # trajectories.PiecewiseLinear.at: the same slopes, computed the same way
        knots = np.asarray(trajectory.times, dtype=float)
        vals = np.asarray(trajectory.values, dtype=float).reshape(knots.size, -1)
        if vals.shape[1] not in (1, k):
            raise FastUnsupported(f"{what}: piecewise-linear values of {vals.shape[1]} entries, need {k}")
        vals = np.broadcast_to(vals, (knots.size, k))
        rows = []
        for i in range(knots.size - 1):
            seg = np.zeros(L.term_len(k))
            seg[L.R_KIND], seg[L.R_T0], seg[L.R_T] = L.REF_SEGMENT, knots[i], knots[i + 1]
            seg[L.R_OMEGA] = 1.0 if i == 0 else 0.0
            seg[a], seg[b] = vals[i], (vals[i + 1] - vals[i]) / (knots[i + 1] - knots[i])
            rows.append(seg.tolist())
        hold = np.zeros(L.term_len(k))
        hold[L.R_KIND], hold[L.R_T0], hold[L.R_T] = L.REF_HOLD, knots[0], knots[-1]
        hold[a], hold[b] = vals[0], vals[-1]
        return [*rows, hold.tolist()]
    else:
        raise FastUnsupported(
            f"{what}: the fast path evaluates Constant, Sinusoid, MinimumJerk, PiecewiseLinear "
            f"and Sum references, got {type(trajectory).__name__}"
        )
    return [row]


def _events(contact: contact_mod.ContactModel) -> np.ndarray:
    if not contact.events:
        return _NO_EVENTS
    rows = []
    for ev in contact.events:
        row = np.zeros(L.EV_LEN)
        if isinstance(ev, contact_mod.SurfaceShift):
            row[[L.E_KIND, L.E_START, L.E_DURATION, L.E_VALUE]] = (
                L.EV_SHIFT,
                ev.start,
                ev.duration,
                ev.distance,
            )
        elif isinstance(ev, contact_mod.SurfaceRotation):
            row[[L.E_KIND, L.E_START, L.E_DURATION, L.E_VALUE]] = (
                L.EV_ROTATION,
                ev.start,
                ev.duration,
                ev.rate,
            )
            if ev.pivot is not None:
                pv = np.asarray(ev.pivot, dtype=float)
                row[L.E_HAS_PIVOT] = 1.0
                row[L.E_PIVOT : L.E_PIVOT + pv.size] = pv
            if ev.axis is not None:
                row[L.E_AXIS : L.E_AXIS + 3] = np.asarray(ev.axis, dtype=float)
        elif isinstance(ev, contact_mod.StiffnessChange):
            row[[L.E_KIND, L.E_START, L.E_VALUE]] = (L.EV_STIFFNESS, ev.time, ev.stiffness)
        else:
            raise FastUnsupported(f"unknown contact event {type(ev).__name__}")
        rows.append(row)
    return np.array(rows, dtype=float).reshape(-1, L.EV_LEN)


def _seed(seed, what: str) -> float:
    s = int(seed)
    if abs(s) >= 2**53:
        raise FastUnsupported(f"{what} {s} does not fit the fast path's float encoding (|seed| < 2^53)")
    return float(s)


def sample_bound(duration: float, dt: float, jitter: float) -> int:
    """An upper bound on the samples of a sampled run (the loop stops at t >= duration - 1e-9)."""
    return int(math.ceil(duration / (dt * (1.0 - jitter)))) + 2


def compile_setup(setup, mode=None, force_window_s: float = 1.0) -> FastProblem:
    """The problem vector of ``setup`` run in ``mode`` (default: the setup's own mode, which must
    be :class:`~adaptive_contact.SampledData`). ``force_window_s`` is the window of the
    ``max_rel_force_error_window`` metric (batch.Criteria's force_window_s)."""
    row, info = _problem_row(setup, mode, force_window_s)
    return FastProblem._of(pack_rows([row])[0], *info)


def compile_setups(setups, mode=None, force_window_s: float = 1.0) -> list:
    """:func:`compile_setup` of every set-up, in order, packed together (one numpy operation
    per field of the problem vector, not per run and field). Each entry is the FastProblem, or
    the exception compile_setup raises for that set-up: one bad set-up does not stop the rest."""
    setups = list(setups)
    out: list = [None] * len(setups)
    rows, at = [], []
    for i, setup in enumerate(setups):
        try:
            rows.append(_problem_row(setup, mode, force_window_s))
            at.append(i)
        except Exception as exc:  # this set-up's failure only
            out[i] = exc
    try:
        vectors = pack_rows([row for row, _ in rows])
    except Exception:  # some row's values are bad: pack them one by one to tell which
        vectors = []
        for row, _ in rows:
            try:
                vectors.append(pack_rows([row])[0])
            except Exception as exc:
                vectors.append(exc)
    for i, (_, info), vec in zip(at, rows, vectors, strict=True):
        out[i] = vec if isinstance(vec, Exception) else FastProblem._of(vec, *info)
    return out


def _problem_row(setup, mode, force_window_s: float) -> tuple:
    """The problem row (:func:`.packing.problem_row`) of the set-up, and the rest of its
    FastProblem's fields."""
    mode = setup.mode if mode is None else mode
    if not isinstance(mode, SampledData):
        raise FastUnsupported(
            f"the fast path runs sampled-data mode only, got {type(mode).__name__}; "
            "pass mode=SampledData(rate_hz)"
        )
    plant, sensor, sat = setup.plant, None, None
    wrapped = False
    while isinstance(plant, _WRAPPERS):
        wrapped = True
        if isinstance(plant, Sensed):
            if sensor is not None:
                raise FastUnsupported("the fast path supports one Sensed wrapper")
            sensor = plant
        else:
            lim = np.broadcast_to(np.asarray(plant.tau_max, dtype=float), (plant.n_joints,))
            sat = lim.copy() if sat is None else np.minimum(sat, lim)
        plant = plant.plant
    if not isinstance(plant, AnalyticPlant):
        raise FastUnsupported(f"the fast path integrates the analytic plant, got {type(plant).__name__}")
    ctrl = setup.controller
    supervised = isinstance(ctrl, SupervisedController)
    base = ctrl.controller if supervised else ctrl
    if not isinstance(base, AdaptiveController):
        raise FastUnsupported(f"the fast path runs AdaptiveController, got {type(base).__name__}")
    arm, contact, model = plant.robot, plant.contact, base.model
    robot, robot_p = _robot(arm)
    crobot, crobot_p = (robot, robot_p) if model is arm else _robot(model)
    n, m, d = arm.n_joints, arm.task_dim, arm.position_dim
    if (model.n_joints, model.task_dim, model.position_dim) != (n, m, d):
        raise FastUnsupported("the controller's robot model and the plant's robot differ in dimensions")
    if contact.dim != d:
        raise FastUnsupported(f"the surface is {contact.dim}-D but the robot's positions are {d}-D")
    same_robot = robot == crobot and (model is arm or np.array_equal(robot_p, crobot_p))

    state = setup.initial.controller
    inner = state.inner if isinstance(state, SupervisedState) else state
    if supervised:
        cfg, tau_ctrl = ctrl.config.vector(), ctrl.config.tau_limits(n)
        theta_ref, sup0 = state.theta_ref, state.sup
    else:
        cfg, tau_ctrl = _ZERO_CFG, _constant(n, math.inf)
        theta_ref, sup0 = inner.theta_hat, _constant(SUP_HEAD + 2 * n, 0.0)
    sensed = sensor is not None
    if sensed:
        sp, bursts = sensor_vector(sensor.force, sensor.encoder), burst_samples(sensor.force, sensor.period)
        sensor_seed, delay = _seed(sensor.seed, "sensor seed"), sensor.force.delay_samples
    else:
        sp, bursts, sensor_seed, delay = _ZERO_SP, _NO_BURSTS, 0, 0

    q0, qd0 = setup.initial.q, setup.initial.qd
    if _shape(q0) != (n,) or _shape(qd0) != (n,):
        raise FastUnsupported(f"initial q, qd need {n} entries each")
    dt, jitter, duration = mode.dt, mode.jitter, float(setup.duration)
    max_samples = sample_bound(duration, dt, jitter)
    window_s = max(L.RMS_WINDOW_S, float(force_window_s))
    surface = contact.surface
    normal0, point0 = surface.normal, surface.point
    radius, k0, mu_c = contact.radius, contact.stiffness, contact.exponent
    events = _events(contact)
    fref = _terms(setup.references.force, 1, "[reference.force]")
    pref = _terms(setup.references.position, m, "[reference.position]")
    g = base.gains
    gains, damping, Gamma, Gamma_n = base._gvec, g.D, g.Gamma, g.Gamma_n
    tau_act = _constant(n, math.inf) if sat is None else sat
    theta0, nhat0, dF0, n0 = inner.theta_hat, inner.n_hat, inner.delta_F, inner.n0
    jitter_seed = _seed(mode.seed, "jitter seed")
    # (after the checks of the references and seeds: an overflow here is not a FastUnsupported)
    window = min(max_samples, int(math.floor(window_s / (dt * (1.0 - jitter)))) + 3)
    substeps = plant.substeps
    force_window = force_window_s
    # Constants of other modules travel as data, so that editing those modules (metrics.py,
    # say) does not invalidate the compiled loop.
    force_band, tangential_band = metrics.FORCE_BAND, metrics.TANGENTIAL_BAND
    divergence_speed = DIVERGENCE_SPEED
    # The row, as packing.problem_row(**fields) makes it: each local is named as its field, in
    # PROBLEM's order (tests/test_layout.py holds this tuple to that order). A call by keyword
    # of 49 fields costs about 4 us a run, this tuple nothing.
    row = (
        n, m, d, robot, robot_p, crobot, crobot_p, same_robot, normal0, point0, radius, k0, mu_c,
        events, fref, pref, gains, damping, Gamma, Gamma_n, supervised, cfg, tau_ctrl, theta_ref,
        sup0, sensed, sp, bursts, sensor_seed, delay, tau_act, wrapped, q0, qd0, theta0, nhat0,
        dF0, n0, dt, jitter, jitter_seed, duration, substeps, max_samples, window, force_window,
        force_band, tangential_band, divergence_speed,
    )  # fmt: skip

    meta = {"scenario": setup.scenario.name, "mu": base.mu, "robot": setup.scenario.robot.type}
    limit_at = getattr(ctrl, "stiffness_limit_at", None)
    limit = None if limit_at is None else limit_at(mode.rate_hz)
    if limit is not None:  # as simulation._simulate_sampled
        ks = [contact.stiffness] + [getattr(e, "stiffness", 0.0) for e in contact.events]
        meta.update(
            stiffness_limit=limit,
            true_stiffness_max=max(ks),
            stiffness_warn_fraction=ctrl.config.stiffness_warn_fraction,
        )
    return row, (n, m, d, max_samples, wrapped, supervised, mode.rate_hz, duration, meta)
