"""The MuJoCo loop of :mod:`.mujoco_loop` as compiled code: the compiled closed loop
(:func:`.loop.closed_loop`, entry :func:`.loop.run_one`, stride ``MUJOCO``) calls two compiled
functions of this module each period (:func:`_measure` and :func:`_after`, numba ``cfunc``
functions reached through their addresses), which call MuJoCo's C functions through theirs, with the GIL
released for the whole run.

The loop computes what the Python loop computes, in its order (the forward pass, the force
reading ``mj_contactForce``, the controller step, one ``mj_step`` per physics step of the
period), on the same mjModel and mjData (their addresses: ``MjModel._address``), so the two give
the same series bit for bit (tests/test_mujoco.py). With the Euler integrator it computes the
period's position and velocity stages once for the reading and the first physics step
(``mj_step1``, ``mj_forwardSkip``, ``mj_step2``) rather than twice (``mj_forward``, then
``mj_step``). The controller step is the one :class:`~adaptive_contact.fast.FastController`
calls, written once in the closed loop, which is compiled once for the per-run loop, the step
and this loop: the problem is unpacked once a run, not once a step. The MuJoCo code stays out
of the closed loop's machine code (two calls in it, in branches the per-run loop does not take),
and an edit here leaves the per-run loop's cache valid.

MuJoCo's functions come from the library the ``mujoco`` package ships and has loaded
(``ctypes`` opens the same file, which the dynamic loader does not load twice). Where it is not
found, :func:`vector` returns None and the Python loop runs. A MuJoCo warning prints as it
does on the Python path. A fatal MuJoCo error (``mju_error``, which the bindings turn into a
Python exception) has no Python frame to go to here: MuJoCo prints it and ends the process.
The one such error a step can raise is an arena overflow, so :func:`covers` takes models with
one contact pair and an arena of at least :data:`MIN_ARENA` bytes (the generated arms have
13 MB and use under 2 kB); others run the Python loop, where the overflow is an exception.
"""

from __future__ import annotations

import ctypes
import functools
from pathlib import Path

import numpy as np
from llvmlite import ir
from numba import carray, cfunc, types
from numba.extending import intrinsic

from ._mjcalls import (
    MJ_AFTER,
    MJ_BUF,
    MJ_CONTACT_FORCE,
    MJ_DATA,
    MJ_FORWARD,
    MJ_LEN,
    MJ_MEASURE,
    MJ_MODEL,
    MJ_N,
    MJ_NS,
    MJ_QFRC,
    MJ_QPOS,
    MJ_QVEL,
    MJ_SKIP,
    MJ_SPLIT,
    MJ_STEP,
    MJ_STEP1,
    MJ_STEP2,
    MJ_STEPS,
    MJ_TOP,
    MJ_TOTAL,
    mujoco_rows,
)

# How the loop ended.
COMPLETED, SINGULAR, DIVERGED = 0, 1, 2

# mjtStage's mjSTAGE_VEL: mj_forwardSkip from it skips the position and velocity stages.
_STAGE_VEL = 2
# mjMAXVAL (mjtype.h): the largest |qpos|, |qvel| mj_checkPos and mj_checkVel let pass.
_MAXVAL = 1e10

_VOIDP = ir.IntType(8).as_pointer()
_F64P = ir.DoubleType().as_pointer()


@intrinsic
def _call_md(typingctx, fn, m, d):
    """``void fn(const mjModel* m, mjData* d)`` at address fn (mj_forward, mj_step, mj_step1,
    mj_step2)."""
    sig = types.void(types.int64, types.int64, types.int64)

    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.VoidType(), [_VOIDP, _VOIDP])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(f, [builder.inttoptr(args[1], _VOIDP), builder.inttoptr(args[2], _VOIDP)])
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _call_skip(typingctx, fn, m, d, skipstage, skipsensor):
    """``void mj_forwardSkip(const mjModel* m, mjData* d, int skipstage, int skipsensor)`` at
    address fn."""
    sig = types.void(types.int64, types.int64, types.int64, types.int64, types.int64)

    def codegen(context, builder, signature, args):
        i32 = ir.IntType(32)
        fnty = ir.FunctionType(ir.VoidType(), [_VOIDP, _VOIDP, i32, i32])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        m_, d_ = (builder.inttoptr(args[k], _VOIDP) for k in (1, 2))
        builder.call(f, [m_, d_, builder.trunc(args[3], i32), builder.trunc(args[4], i32)])
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _call_contact_force(typingctx, fn, m, d, i, out):
    """``void mj_contactForce(const mjModel* m, const mjData* d, int id, mjtNum out[6])`` at
    address fn (out: the address of 6 doubles)."""
    sig = types.void(types.int64, types.int64, types.int64, types.int64, types.int64)

    def codegen(context, builder, signature, args):
        i32 = ir.IntType(32)
        fnty = ir.FunctionType(ir.VoidType(), [_VOIDP, _VOIDP, i32, _VOIDP])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        m_, d_, out_ = (builder.inttoptr(args[k], _VOIDP) for k in (1, 2, 4))
        builder.call(f, [m_, d_, builder.trunc(args[3], i32), out_])
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _doubles(typingctx, at):
    """The address ``at`` as a pointer to doubles (for numba.carray)."""
    sig = types.CPointer(types.float64)(types.int64)

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], _F64P)

    return sig, codegen


_ADDR = types.int64


@cfunc(types.float64(_ADDR, _ADDR, _ADDR, _ADDR, types.int64), cache=True)
def _measure(mj_at, x_at, S_at, rec_at, k):
    """The forward pass at mjData's state under the torque held (mj_forward, or mj_step1 and
    mj_forwardSkip from the acceleration stage), x = (q, qd) read from mjData, x and the state S
    into column k of the record; returns the normal force of contact 0 (mj_contactForce; 0
    without contact)."""
    mj = carray(_doubles(mj_at), (MJ_LEN,))
    n, ns, total = int(mj[MJ_N]), int(mj[MJ_NS]), int(mj[MJ_TOTAL])
    r_q, r_qd, _, _, _, r_state, nrows = mujoco_rows(n, ns)
    x, S = carray(_doubles(x_at), (2 * n,)), carray(_doubles(S_at), (ns,))
    rec = carray(_doubles(rec_at), (nrows, total))
    m, d = int(mj[MJ_MODEL]), int(mj[MJ_DATA])
    if mj[MJ_SPLIT] > 0.0:
        _call_md(int(mj[MJ_STEP1]), m, d)
        _call_skip(int(mj[MJ_SKIP]), m, d, _STAGE_VEL, 0)
    else:
        _call_md(int(mj[MJ_FORWARD]), m, d)
    qpos, qvel = carray(_doubles(int(mj[MJ_QPOS])), (n,)), carray(_doubles(int(mj[MJ_QVEL])), (n,))
    for i in range(n):
        x[i] = qpos[i]
        x[n + i] = qvel[i]
        rec[r_q + i, k] = qpos[i]
        rec[r_qd + i, k] = qvel[i]
    for i in range(ns):
        rec[r_state + i, k] = S[i]
    _call_contact_force(int(mj[MJ_CONTACT_FORCE]), m, d, 0, int(mj[MJ_BUF]))
    return abs(carray(_doubles(int(mj[MJ_BUF])), (6,))[0])


@cfunc(types.int64(_ADDR, _ADDR, _ADDR, types.int64, types.float64, types.int64, types.int64), cache=True)
def _after(mj_at, u_at, rec_at, k, f, status, last):
    """The torque u, the force f and the status into column k of the record; then, unless
    ``last``, qfrc_applied = u and the period's physics steps (mj_step2 first where the reading
    ran mj_step1). Returns 1 where the state after them is finite with every |qd_i| below the
    divergence speed and u finite (and at the last column), else 0."""
    mj = carray(_doubles(mj_at), (MJ_LEN,))
    n, ns, total = int(mj[MJ_N]), int(mj[MJ_NS]), int(mj[MJ_TOTAL])
    _, _, r_u, r_f, r_status, _, nrows = mujoco_rows(n, ns)
    u, rec = carray(_doubles(u_at), (n,)), carray(_doubles(rec_at), (nrows, total))
    for i in range(n):
        rec[r_u + i, k] = u[i]
    rec[r_f, k] = f
    rec[r_status, k] = status
    if last:
        return 1
    m, d = int(mj[MJ_MODEL]), int(mj[MJ_DATA])
    qpos, qvel = carray(_doubles(int(mj[MJ_QPOS])), (n,)), carray(_doubles(int(mj[MJ_QVEL])), (n,))
    qfrc = carray(_doubles(int(mj[MJ_QFRC])), (n,))
    for i in range(n):
        qfrc[i] = u[i]
    step = int(mj[MJ_STEP])
    _call_md(int(mj[MJ_STEP2]) if mj[MJ_SPLIT] > 0.0 else step, m, d)
    for _ in range(int(mj[MJ_STEPS]) - 1):
        _call_md(step, m, d)
    top = mj[MJ_TOP]
    ok = True
    for i in range(n):
        ok = ok and -top < qvel[i] < top and np.isfinite(qpos[i]) and np.isfinite(u[i])
    return 1 if ok else 0


# The smallest arena (bytes) covers() accepts: a thousand times what the generated arms use.
MIN_ARENA = 1 << 21


def covers(plant) -> bool:
    """Whether the compiled loop runs this MujocoPlant: the fingertip-surface pair its only
    source of contacts (contact 0 is that pair, which mj_contactForce reads) and an arena of at
    least MIN_ARENA bytes."""
    from .mujoco_loop import _contact_zero_only

    return _contact_zero_only(plant) and plant.model.narena >= MIN_ARENA


def _library() -> Path | None:
    """The MuJoCo shared library inside the ``mujoco`` package, None if there is none."""
    import mujoco

    here = Path(mujoco.__file__).parent
    found = (
        sorted(here.glob("libmujoco.so*"))
        + sorted(here.glob("libmujoco*.dylib"))
        + sorted(here.glob("mujoco.dll"))
    )
    return found[0] if found else None


# The MuJoCo functions the compiled loop calls, in the order of MJ_FORWARD ... MJ_STEP2.
_NAMES = ("mj_forward", "mj_step", "mj_contactForce", "mj_step1", "mj_forwardSkip", "mj_step2")


@functools.lru_cache(maxsize=1)
def _mujoco_functions() -> tuple[int, ...] | None:
    """The addresses of :data:`_NAMES` in the library of :func:`_library`, None where it is not
    found or is another version than the bindings'."""
    path = _library()
    if path is None:
        return None
    import mujoco

    try:
        lib = ctypes.CDLL(str(path))
        lib.mj_versionString.restype = ctypes.c_char_p
        if lib.mj_versionString().decode() != mujoco.mj_versionString():
            return None  # another MuJoCo than the bindings': its structs may differ
        return tuple(ctypes.cast(getattr(lib, name), ctypes.c_void_p).value for name in _NAMES)
    except (OSError, AttributeError):
        return None


def vector(plant, qpos, qvel, qfrc, buf, steps: int, top: float, ns: int, total: int):
    """The MuJoCo vector of the compiled loop (:data:`MJ_LEN` doubles, see :data:`MJ_FORWARD`):
    the addresses of :func:`_measure` and :func:`_after`, of MuJoCo's functions, of the plant's
    mjModel and mjData, of the views qpos, qvel and qfrc of mjData's joint buffers (contiguous)
    and of ``buf`` (6 doubles, kept alive by the caller); ``steps`` physics steps a period,
    whether a period splits its forward pass (the Euler integrator), the divergence speed
    ``top``, n (qpos's size), the state's length ns and the record's ``total`` columns. None
    where MuJoCo's library is not found (the caller then runs its Python loop)."""
    import mujoco

    fns = _mujoco_functions()
    if fns is None:
        return None
    for a in (qpos, qvel, qfrc, buf):
        if not (a.flags.c_contiguous and a.dtype == np.float64):
            raise ValueError("the compiled MuJoCo loop reads and writes contiguous float64 buffers")
    assert (MJ_MEASURE, MJ_AFTER, MJ_FORWARD) == (0, 1, 2)
    addresses = (
        _measure.address,
        _after.address,
        *fns,
        plant.model._address,
        plant.data._address,
        qpos.ctypes.data,
        qvel.ctypes.data,
        qfrc.ctypes.data,
        buf.ctypes.data,
    )
    if any(a <= 0 or a >= 2**53 for a in addresses):  # a double holds an address below 2**53 exactly
        return None
    # mj_step1 checks the state (mj_checkPos, mj_checkVel) before the reading, mj_forward does
    # not: a state beyond MuJoCo's bound (mjMAXVAL) at the start, which MuJoCo resets, runs the
    # unsplit calls (later states stay below the loop's divergence speed)
    start_ok = bool(np.all(np.abs(plant.data.qpos) < _MAXVAL) and np.all(np.abs(plant.data.qvel) < _MAXVAL))
    split = plant.model.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER and start_ok
    mj = np.array([*addresses, steps, 1.0 if split else 0.0, top, qpos.size, ns, total], dtype=np.float64)
    assert mj.size == MJ_LEN
    return mj
