"""Calls into MuJoCo's C library from compiled code: numba intrinsics that call a C function at
an address (``ctypes`` gives the addresses, :mod:`.mujoco_native`), and read or write doubles
at an address (mjData's ``qpos``, ``qvel``, ``qfrc_applied``).

The compiled closed loop (:func:`.loop.closed_loop`) runs MuJoCo through these when it drives a
MuJoCo plant; the addresses travel in a float64 vector (user-space addresses are below 2⁴⁷, so
a double holds them exactly).
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.extending import intrinsic

_VOIDP = ir.IntType(8).as_pointer()
_F64P = ir.DoubleType().as_pointer()


@intrinsic
def call_md(typingctx, fn, m, d):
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
def call_skip(typingctx, fn, m, d, skipstage, skipsensor):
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
def call_contact_force(typingctx, fn, m, d, i, out):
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
def load(typingctx, at, i):
    """The double at address ``at`` + 8 i."""
    sig = types.float64(types.int64, types.int64)

    def codegen(context, builder, signature, args):
        ptr = builder.gep(builder.inttoptr(args[0], _F64P), [args[1]])
        return builder.load(ptr)

    return sig, codegen


@intrinsic
def store(typingctx, at, i, v):
    """Write the double v at address ``at`` + 8 i."""
    sig = types.void(types.int64, types.int64, types.float64)

    def codegen(context, builder, signature, args):
        ptr = builder.gep(builder.inttoptr(args[0], _F64P), [args[1]])
        builder.store(args[2], ptr)
        return context.get_dummy_value()

    return sig, codegen
