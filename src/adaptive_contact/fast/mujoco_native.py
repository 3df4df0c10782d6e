"""The MuJoCo loop of :mod:`.mujoco_loop` as compiled code: MuJoCo's C functions and the
compiled controller step called through their addresses, the GIL released for the whole run.

The loop computes what the Python loop computes, in its order (the forward pass, the force
reading ``mj_contactForce``, the controller step, one ``mj_step`` per physics step of the
period), on the same mjModel and mjData (their addresses: ``MjModel._address``), so the two give
the same series bit for bit (tests/test_mujoco.py). With the Euler integrator it computes the
period's position and velocity stages once for the reading and the first physics step
(``mj_step1``, ``mj_forwardSkip``, ``mj_step2``) rather than twice (``mj_forward``, then
``mj_step``). The controller step is the one
:class:`~adaptive_contact.fast.FastController` calls, reached through the address of its native
entry point (``fndesc.llvm_func_name``) and called with numba's own calling convention, so that
an exception it raises comes out of :func:`run_periods` as it comes out of the step's
dispatcher: one machine code for both paths, and this module's loop compiles in seconds,
without a second copy of the closed loop.

MuJoCo's functions come from the library the ``mujoco`` package ships and has loaded
(``ctypes`` opens the same file, which the dynamic loader does not load twice). Where it is not
found, :func:`functions` returns None and the Python loop runs. A MuJoCo warning prints as it
does on the Python path. A fatal MuJoCo error (``mju_error``, which the bindings turn into a
Python exception) has no Python frame to go to here: MuJoCo prints it and ends the process.
The one such error a step can raise is an arena overflow, so :func:`covers` takes models with
one contact pair and an arena of at least :data:`MIN_ARENA` bytes (the generated arms have
13 MB and use under 2 kB); others run the Python loop, where the overflow is an exception.
"""

from __future__ import annotations

import ctypes
import functools
import math
from pathlib import Path

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

# How the loop ended (the second value run_periods returns).
COMPLETED, SINGULAR, DIVERGED = 0, 1, 2

# mjtStage's mjSTAGE_VEL: mj_forwardSkip from it skips the position and velocity stages.
STAGE_VEL = 2

_VOIDP = ir.IntType(8).as_pointer()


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
def _call_step(typingctx, fn, P, S, scr, q, qd, f, t, u):
    """The compiled controller step (``loop.controller_step``) at address fn, its native entry
    point, called as numba calls a compiled function: an exception the step raises (a division
    by zero, say) returns from the caller with it, and reaches Python when run_periods returns,
    as it does from the step's dispatcher."""
    sig = types.int64(fn, P, S, scr, q, qd, f, t, u)

    def codegen(context, builder, signature, args):
        argtys = signature.args[1:]
        fnty = context.call_conv.get_function_type(types.int64, argtys)
        callee = builder.inttoptr(args[0], fnty.as_pointer())
        status, out = context.call_conv.call_function(builder, callee, types.int64, argtys, args[1:])
        with cgutils.if_unlikely(builder, status.is_error):
            context.call_conv.return_status_propagate(builder, status)
        return out

    return sig, codegen


@njit(cache=True, nogil=True, error_model="numpy")
def run_periods(
    fns, m, d, steps, split, qpos, qvel, qfrc, buf, P, S, scr, dt, top, Q, QD, U, F, status, states
):
    """Periods 0, 1, ... of a run until its end or its stop: at each, the forward pass (the
    torque held), the joint state (qpos, qvel: views of mjData's arrays) into Q[k] and QD[k], the
    force from mj_contactForce of contact 0 into buf, the estimates S into states[k], the
    controller step (torque into U[k]), then qfrc (mjData's qfrc_applied) = U[k] and ``steps``
    physics steps. fns: the addresses of :func:`functions`; m, d: mjModel's and mjData's.

    With split (an integrator whose ``mj_step`` is ``mj_step1`` then ``mj_step2``: Euler), the
    period's position and velocity stages are computed once: ``mj_step1``, then
    ``mj_forwardSkip`` from the acceleration stage for the reading, and after the controller
    step ``mj_step2`` (the acceleration stage again, under the new torque, and the first
    physics step) and ``steps - 1`` ``mj_step`` calls. Those are the computations of
    ``mj_forward`` and ``steps`` ``mj_step`` calls (the Python loop's), on the same data, so the
    two give the same numbers; without split, the loop makes those calls.
    Returns (T, how): T samples recorded, how COMPLETED, SINGULAR (at sample T, not recorded) or
    DIVERGED (after the step from sample T - 1)."""
    forward, step, contact_force, control = fns[0], fns[1], fns[2], fns[3]
    step1, forward_skip, step2 = fns[4], fns[5], fns[6]
    n = qpos.size
    total = Q.shape[0]
    out = buf.ctypes.data
    for k in range(total):
        t = k * dt
        if split:
            _call_md(step1, m, d)
            _call_skip(forward_skip, m, d, STAGE_VEL, 0)
        else:
            _call_md(forward, m, d)
        for i in range(n):
            Q[k, i] = qpos[i]
            QD[k, i] = qvel[i]
        _call_contact_force(contact_force, m, d, 0, out)
        f = abs(buf[0])
        states[k, :] = S
        code = _call_step(control, P, S, scr, Q[k], QD[k], f, t, U[k])
        if code < 0:
            return k, SINGULAR
        F[k], status[k] = f, code
        if k == total - 1:
            return total, COMPLETED
        for i in range(n):
            qfrc[i] = U[k, i]
        if split:
            _call_md(step2, m, d)
        else:
            _call_md(step, m, d)
        for _ in range(steps - 1):
            _call_md(step, m, d)
        ok = True
        for i in range(n):
            ok = ok and -top < qvel[i] < top and math.isfinite(qpos[i]) and math.isfinite(U[k, i])
        if not ok:
            return k + 1, DIVERGED
    return total, COMPLETED


# The smallest arena (bytes) covers() accepts: a thousand times what the generated arms use.
MIN_ARENA = 1 << 21


def covers(plant) -> bool:
    """Whether run_periods runs this MujocoPlant: the fingertip-surface pair its only source of
    contacts (contact 0 is that pair, which mj_contactForce reads) and an arena of at least
    MIN_ARENA bytes."""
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


# The MuJoCo functions run_periods calls, in the order of its fns (the step's address after
# the first three).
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


# The step's signature as run_periods calls it: (P, S, scr, q, qd, f, t, u).
_ARRAY = types.Array(types.float64, 1, "C")
STEP_SIGNATURE = (_ARRAY, _ARRAY, _ARRAY, _ARRAY, _ARRAY, types.float64, types.float64, _ARRAY)


def step_address(step) -> int | None:
    """The address of the native entry point of the compiled controller step ``step`` (a
    dispatcher, loaded) for :data:`STEP_SIGNATURE`, None if it has no such overload."""
    cres = step.overloads.get(STEP_SIGNATURE)
    if cres is None or cres.signature.return_type != types.int64:
        return None
    return cres.library.get_pointer_to_function(cres.fndesc.llvm_func_name) or None


def functions(step) -> np.ndarray | None:
    """The addresses run_periods takes (int64), for the controller step ``step``; None where
    MuJoCo's library is not found (the caller then runs its Python loop)."""
    mj, at = _mujoco_functions(), step_address(step)
    if mj is None or at is None:
        return None
    return np.array([*mj[:3], at, *mj[3:]], dtype=np.int64)
