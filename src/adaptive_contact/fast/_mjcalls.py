"""The two calls the compiled closed loop makes on a MuJoCo plant (:func:`.loop.closed_loop`,
stride ``MUJOCO``): numba intrinsics that call a compiled function at an address, with the
addresses of the loop's buffers. The functions themselves (:mod:`.mujoco_native`) are compiled
apart, so that the MuJoCo code is not part of the per-run loop's machine code, and editing it
leaves the per-run loop's cache valid.
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.extending import intrinsic, register_jitable

_I64 = ir.IntType(64)

# The entries of a MuJoCo run's vector mj (float64; an address below 2**53 is an exact double):
# the addresses of the two functions the closed loop calls (mujoco_native._measure and _after),
# of MuJoCo's mj_forward, mj_step, mj_contactForce, mj_step1, mj_forwardSkip, mj_step2, of the
# mjModel and mjData, of mjData's qpos, qvel and qfrc_applied at the arm's first joint, of 6
# doubles for the contact force; the physics steps of a period; 1.0 where a period computes its
# position and velocity stages once (mj_step1, mj_forwardSkip, mj_step2), else 0.0; the
# divergence speed; n; the state's length; the record's columns.
MJ_MEASURE, MJ_AFTER = 0, 1
MJ_FORWARD, MJ_STEP, MJ_CONTACT_FORCE, MJ_STEP1, MJ_SKIP, MJ_STEP2 = range(2, 8)
MJ_MODEL, MJ_DATA, MJ_QPOS, MJ_QVEL, MJ_QFRC, MJ_BUF = range(8, 14)
MJ_STEPS, MJ_SPLIT, MJ_TOP, MJ_N, MJ_NS, MJ_TOTAL, MJ_LEN = range(14, 21)


@register_jitable
def mujoco_rows(n, ns):
    """The rows of a MuJoCo run's record (one column a sample): q (n), qd (n), u (n), f, status,
    the state before the step (ns), then their number."""
    return 0, n, 2 * n, 3 * n, 3 * n + 1, 3 * n + 2, 3 * n + 2 + ns


@register_jitable
def mujoco_vector_fits(mj, n, ns, rec):
    """Whether mj is a MuJoCo vector (MJ_LEN entries) for a run of n joints, a state of ns
    entries and the record rec (mujoco_rows(n, ns) rows, as many columns as mj says, one or
    more): the functions it points to read and write by it."""
    if mj.shape[0] != MJ_LEN or rec.shape[1] == 0 or rec.shape[0] != mujoco_rows(n, ns)[-1]:
        return False
    return mj[MJ_N] == n and mj[MJ_NS] == ns and mj[MJ_TOTAL] == rec.shape[1]


@intrinsic
def call_measure(typingctx, fn, mj, x, S, rec, k):
    """``double fn(double* mj, double* x, double* S, double* rec, int64 k)`` at address fn (the
    buffers by their addresses): MuJoCo's reading at sample k, its force returned."""
    sig = types.float64(types.int64, types.intp, types.intp, types.intp, types.intp, types.int64)

    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.DoubleType(), [_I64] * 5)
        f = builder.inttoptr(args[0], fnty.as_pointer())
        return builder.call(f, list(args[1:]))

    return sig, codegen


@intrinsic
def call_after(typingctx, fn, mj, u, rec, k, f, status, last):
    """``int64 fn(double* mj, double* u, double* rec, int64 k, double f, int64 status, int64
    last)`` at address fn: the step's record at sample k and, unless ``last``, the period's
    physics steps; whether the state stays finite and slow."""
    sig = types.boolean(
        types.int64,
        types.intp,
        types.intp,
        types.intp,
        types.int64,
        types.float64,
        types.int64,
        types.boolean,
    )

    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(_I64, [_I64] * 4 + [ir.DoubleType(), _I64, _I64])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        out = builder.call(f, [*args[1:7], builder.zext(args[7], _I64)])
        return builder.icmp_unsigned("!=", out, ir.Constant(_I64, 0))

    return sig, codegen
