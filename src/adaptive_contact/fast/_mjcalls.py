"""The two calls the compiled closed loop makes on a MuJoCo plant (:func:`.loop.closed_loop`,
stride ``MUJOCO``): numba intrinsics that call a compiled function at an address, with the
addresses of the loop's buffers. The functions themselves (:mod:`.mujoco_native`) are compiled
apart, so that the MuJoCo code is not part of the per-run loop's machine code, and editing it
leaves the per-run loop's cache valid.
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.extending import intrinsic

_I64 = ir.IntType(64)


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
