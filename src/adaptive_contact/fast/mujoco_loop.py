"""The MuJoCo plant driven by the compiled controller step: per control period one forward
pass for the reading and ``nstep`` physics steps, the readings written into preallocated arrays.

The periods run in compiled code (:mod:`.mujoco_native`: the compiled closed loop, which holds
the controller step, calls MuJoCo's C functions through their addresses, the GIL released), or,
where that loop does not run
(a force reader other than contact 0, no MuJoCo library found), in :func:`_python_periods`,
which computes the same through the bindings (``mj_forward``, one ``mj_step`` call of nstep
steps); the two give the same series bit for bit.
Either computes what the readable path (:func:`adaptive_contact.simulate` with a
:class:`~adaptive_contact.plants.mujoco_plant.MujocoPlant`) computes, in the same order, so the
two agree sample for sample; the readable path stays the reference. Covered: a
bare MuJoCo plant (no sensor or actuator wrapper) whose contact is constant in time with a
linear force law, under any controller :class:`~adaptive_contact.fast.FastController` compiles,
in sampled data without jitter. V and W are not computed on this path (NaN); the readable path
computes them.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ..controller.adaptive import SingularityError, singular_reason
from ..result import SimulationResult
from ..simulation import DIVERGENCE_SPEED, SampledData
from .problem import FastUnsupported


def supports(setup, mode) -> None:
    """None when this loop runs ``setup`` on its (MuJoCo) plant, else FastUnsupported saying why."""
    from ..plants.mujoco_plant import MujocoPlant

    plant = setup.plant
    if not isinstance(plant, MujocoPlant):
        raise FastUnsupported(f"the MuJoCo loop runs a bare MujocoPlant, got {type(plant).__name__}")
    if plant.contact.time_varying or plant.contact.exponent != 1.0:
        raise FastUnsupported("the MuJoCo loop needs a contact constant in time with mu = 1")
    mode = mode if mode is not None else setup.mode
    if not isinstance(mode, SampledData) or mode.jitter:
        raise FastUnsupported("the MuJoCo loop runs sampled data without jitter")
    if not all(isinstance(_as_slice(a), slice) for a in (plant._qadr, plant._vadr)):
        raise FastUnsupported("the MuJoCo loop needs the arm's joints contiguous in qpos and qvel")


def _as_slice(index: np.ndarray):
    """A contiguous index array as a slice (a view, no gather), else the array itself."""
    if index.size and np.all(np.diff(index) == 1):
        return slice(int(index[0]), int(index[-1]) + 1)
    return index


def _references(refs, t: np.ndarray):
    """f_d (T,) and p_d (T, m) at the sample times: evaluated on the whole time vector
    (trajectories.values) where that agrees with their scalar evaluation at the first, middle
    and last sample, else sample by sample."""
    from ..trajectories import values

    T = t.size
    m = np.atleast_1d(refs.position.at(0.0)[0]).size
    try:
        f_d = np.broadcast_to(values(refs.force, t), (T,)).copy()
        p_d = np.broadcast_to(values(refs.position, t), (T, m)).copy()
        for i in {0, T // 2, T - 1}:
            r = refs.at(float(t[i]))
            if not (f_d[i] == r.fd and np.array_equal(p_d[i], r.pd)):
                raise ValueError("the vector evaluation differs")
        return f_d, p_d
    except (ValueError, TypeError, IndexError):
        at = [refs.at(float(ti)) for ti in t]
        return np.array([r.fd for r in at]), np.array([r.pd for r in at], dtype=float)


def _contact_zero_only(plant) -> bool:
    """Whether the fingertip-surface pair is the model's only source of contacts (every geom's
    contype and conaffinity 0, one pair): contact 0 is then that pair."""
    m = plant.model
    return m.npair == 1 and not np.any(m.geom_contype) and not np.any(m.geom_conaffinity)


def _normal_force(plant):
    """A reader of MuJoCo's normal contact force magnitude (N) after a forward pass: one
    mj_contactForce call for contact 0 where :func:`_contact_zero_only`, otherwise
    ``plant.normal_force``."""
    import mujoco

    if not _contact_zero_only(plant):
        return plant.normal_force
    m, d = plant.model, plant.data
    buf = np.zeros(6)
    contact_force = mujoco.mj_contactForce

    def force() -> float:  # (mj_contactForce gives zeros without contact 0 or its constraint rows)
        contact_force(m, d, 0, buf)
        return abs(float(buf[0]))

    return force


def _python_periods(plant, steps, views, force, ctrl, dt, top, series):
    """The periods of :func:`_compiled_periods` in Python (MuJoCo through its bindings, the step
    through its dispatcher): the same computations in the same order (``mj_forward``, then one
    ``mj_step`` call of ``steps`` steps, where the compiled loop splits them at MuJoCo's
    ``mj_step1``/``mj_step2``), and the same (T, how). Runs where the compiled loop cannot
    (another force reader, no MuJoCo library)."""
    import mujoco

    from .mujoco_native import COMPLETED, DIVERGED, SINGULAR

    m, d = plant.model, plant.data
    qpos, qvel, qfrc = views
    Q, QD, U, F, status, states = series
    step, P, scr, state = ctrl._step, ctrl._P, ctrl._scr, ctrl.state
    forward, mj_step = mujoco.mj_forward, mujoco.mj_step
    total = Q.shape[0]
    for k in range(total):
        t = k * dt
        d.time = t
        forward(m, d)  # the contact force under the torque being applied, as measure() reads it
        q, qd, u = Q[k], QD[k], U[k]
        q[:] = qpos
        qd[:] = qvel
        f = force()
        states[k] = state
        code = step(P, state, scr, q, qd, f, t, u)
        if code < 0:
            return k, SINGULAR
        F[k], status[k] = f, code
        if k == total - 1:
            break
        qfrc[:] = u
        mj_step(m, d, steps)
        # every |qd_i| < speed and every q_i and u_i finite (the readable loop tests its state
        # (q, qd, u)), on Python floats: small lists cost less than numpy's reductions
        if not (
            all(-top < v < top for v in qvel.tolist())
            and all(map(math.isfinite, qpos.tolist()))
            and all(map(math.isfinite, u.tolist()))
        ):
            return k + 1, DIVERGED
    return total, COMPLETED


def _compiled_periods(ctrl, mj, series):
    """The periods of :func:`_python_periods` in the compiled closed loop (``loop.run_one`` with
    stride ``MUJOCO``, MuJoCo described by mj: :func:`.mujoco_native.vector`), into the same
    series: (T, how)."""
    from . import _entry, loop
    from . import layout as L
    from . import mujoco_native as native

    Q, QD, U, F, status, states = series
    n, ns = Q.shape[1], states.shape[1]
    r_q, r_qd, r_u, r_f, r_status, r_state, nrows = native.mujoco_rows(n, ns)
    rec = np.zeros((nrows, Q.shape[0]))
    info = np.zeros(L.info_len(n))
    _entry("run_one")(ctrl._P, rec, loop.MUJOCO, np.empty(L.N_METRICS), info, mj)
    T = int(info[L.I_SAMPLES])
    outcome = int(info[L.I_OUTCOME])
    how = {L.OUT_OK: native.COMPLETED, L.OUT_SINGULAR: native.SINGULAR, L.OUT_DIVERGED: native.DIVERGED}[
        outcome
    ]
    seen = T + 1 if how == native.SINGULAR else T  # the singular sample's q, qd and state too
    Q[:seen] = rec[r_q:r_qd, :seen].T
    QD[:seen] = rec[r_qd:r_u, :seen].T
    states[:seen] = rec[r_state:nrows, :seen].T
    U[:T] = rec[r_u:r_f, :T].T
    F[:T] = rec[r_f, :T]
    status[:T] = rec[r_status, :T]
    return T, how


def simulate_mujoco(
    setup, mode=None, duration: float | None = None, native_loop: bool = True
) -> SimulationResult:
    """Run ``setup`` (its plant a :class:`MujocoPlant`) with the compiled controller step: in
    the compiled loop of :mod:`.mujoco_native` where it runs (``native_loop``), else in
    :func:`_python_periods`; the two give the same series bit for bit."""
    from ..plants.analytic import AnalyticPlant
    from ..robots.base import effort_limit, fk_many
    from . import FastController
    from . import mujoco_native as native

    mode = mode if mode is not None else setup.mode
    supports(setup, mode)
    plant = setup.plant
    duration = setup.duration if duration is None else float(duration)
    # the controller's problem: the same set-up on the analytic plant (the step never reads it)
    ctrl = FastController(replace(setup, plant=AnalyticPlant(setup.robot, setup.contact, 1)), mode)
    n, dt = plant.n_joints, mode.dt
    total = int(np.floor(duration / dt + 1e-9)) + 1
    m, d = plant.model, plant.data
    steps = max(1, int(round(dt / plant.options.timestep)))
    m.opt.timestep = dt / steps
    plant._load(plant.reset(setup.initial.q, setup.initial.qd), np.zeros(n))
    plant._set_environment(0.0, None)
    # views of mjData's joint buffers (allocated once with the data; supports() checked that
    # the arm's joints are contiguous, so these are views, not copies)
    qadr, vadr = _as_slice(plant._qadr), _as_slice(plant._vadr)
    qpos, qvel, qfrc = d.qpos[qadr], d.qvel[vadr], d.qfrc_applied[vadr]
    Q, QD, U = np.empty((total, n)), np.empty((total, n)), np.empty((total, n))
    F, status = np.empty(total), np.empty(total)
    states = np.empty((total, ctrl.state.size))
    series = (Q, QD, U, F, status, states)
    buf = np.zeros(6)
    mj = None
    if native_loop and native.covers(plant):
        mj = native.vector(plant, qpos, qvel, qfrc, buf, steps, DIVERGENCE_SPEED, states.shape[1], total)
    if mj is not None:  # the compiled loop, the GIL released
        T, how = _compiled_periods(ctrl, mj, series)
        # mjData's clock where the Python loop leaves it (that loop sets it at every sample; the
        # compiled one leaves it to mj_step, and nothing this loop covers reads it): the last
        # sample's time, the singular sample's, or mj_step's after the step that diverged
        d.time = T * dt if how == native.SINGULAR else (T - 1) * dt
        if how == native.DIVERGED:
            for _ in range(steps):
                d.time += m.opt.timestep
    else:
        T, how = _python_periods(
            plant, steps, (qpos, qvel, qfrc), _normal_force(plant), ctrl, dt, DIVERGENCE_SPEED, series
        )
    stop = ""
    if how == native.SINGULAR:
        stop = f"singular: {SingularityError(singular_reason(T * dt, Q[T]))}"
    elif how == native.DIVERGED:
        stop = (
            f"diverged: joint state became non-finite or faster than {DIVERGENCE_SPEED:g} "
            f"at t = {T * dt:.4f} s"
        )
    if T == 0:
        from ..errors import SimulationError

        raise SimulationError("the simulation stopped before its first sample: " + stop)
    t = np.arange(T) * dt
    robot, contact, refs = setup.robot, plant.contact, setup.references
    p = fk_many(robot, Q[:T])
    f_d, p_d = _references(refs, t)
    surf = contact.surface_at(0.0)
    n_s = np.asarray(surf.normal, dtype=float)
    dim = n_s.size
    dp = p[:, :dim] - p_d[:, :dim]
    if dim == 2:
        e_tan = -n_s[1] * dp[:, 0] + n_s[0] * dp[:, 1]
    else:
        e_tan = np.linalg.norm(dp - np.outer(dp @ n_s, n_s), axis=1)
    nan = np.full(T, np.nan)
    meta = {
        "scenario": setup.scenario.name,
        "plant": "mujoco",
        "robot": setup.scenario.robot.type,
        "friction": float(plant.options.friction),
        "V": "not computed on the compiled MuJoCo loop; the readable path computes it",
        **effort_limit(robot),
    }
    return SimulationResult(
        t=t,
        q=Q[:T],
        qd=QD[:T],
        p=p,
        f=F[:T],
        f_d=f_d,
        p_d=p_d,
        e_tan=e_tan,
        theta_hat=states[:T, :2],
        n_hat=states[:T, 2 : 2 + dim],
        delta_F=states[:T, 2 + dim],
        u=U[:T],
        V=nan,
        W=nan.copy(),
        n_s=np.tile(n_s, (T, 1)),
        theta=np.tile(np.asarray(contact.theta(0.0), dtype=float), (T, 1)),
        status=status[:T],
        mode="sampled",
        rate_hz=mode.rate_hz,
        duration=duration,
        stop_reason=stop,
        meta=meta,
    )
