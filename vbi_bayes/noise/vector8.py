"""Explicit 8-wide float64 vector operations for the lane kernels (numba intrinsics).

Why: LLVM fully unrolls a loop over 8 lanes before its loop vectoriser sees it, and numba
leaves the SLP vectoriser off, so a kernel written as `for v in range(8)` loops runs scalar
(measured: the discrepancy's filter at 10 us per set and node, 3x the banded whitening of the
noise alone). These operations load, combine and store whole <8 x double> vectors of stack or
array buffers given as a pointer and an element offset. Plain multiplies and adds (no fused
rounding), so the results are those of the scalar code in the same order.
"""

from __future__ import annotations

import llvmlite.ir as ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

#: Lanes of every vector here.
WIDTH = 8
_VEC = ir.VectorType(ir.DoubleType(), WIDTH)
_P = types.CPointer(types.float64)
_I = types.int64
_F = types.float64


def _load(builder, ptr, off):
    return builder.load(builder.bitcast(builder.gep(ptr, [off]), _VEC.as_pointer()), align=8)


def _store(builder, value, ptr, off):
    builder.store(value, builder.bitcast(builder.gep(ptr, [off]), _VEC.as_pointer()), align=8)


def _splat(builder, a):
    v = builder.insert_element(ir.Constant(_VEC, ir.Undefined), a, ir.Constant(ir.IntType(32), 0))
    mask = ir.Constant(ir.VectorType(ir.IntType(32), WIDTH), [0] * WIDTH)
    return builder.shuffle_vector(v, ir.Constant(_VEC, ir.Undefined), mask)


@intrinsic
def vscale(typingctx, d, do, a, x, xo):  # numba intrinsic: typing context, then the arguments
    """d[do : do + 8] = a * x[xo : xo + 8]."""
    sig = types.void(_P, _I, _F, _P, _I)

    def codegen(context, builder, signature, args):
        d, do, a, x, xo = args
        _store(builder, builder.fmul(_splat(builder, a), _load(builder, x, xo)), d, do)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def vaxpy(typingctx, d, do, a, x, xo, y, yo):  # numba intrinsic
    """d[do : do + 8] = a * x[xo : xo + 8] + y[yo : yo + 8]."""
    sig = types.void(_P, _I, _F, _P, _I, _P, _I)

    def codegen(context, builder, signature, args):
        d, do, a, x, xo, y, yo = args
        ax = builder.fmul(_splat(builder, a), _load(builder, x, xo))
        _store(builder, builder.fadd(ax, _load(builder, y, yo)), d, do)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def vsub(typingctx, d, do, x, xo, y, yo):  # numba intrinsic
    """d[do : do + 8] = x[xo : xo + 8] - y[yo : yo + 8]."""
    sig = types.void(_P, _I, _P, _I, _P, _I)

    def codegen(context, builder, signature, args):
        d, do, x, xo, y, yo = args
        _store(builder, builder.fsub(_load(builder, x, xo), _load(builder, y, yo)), d, do)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def vsquare_acc(typingctx, d, do, x, xo, w):  # numba intrinsic
    """d[do : do + 8] += x[xo : xo + 8]^2 w (as (x x) w)."""
    sig = types.void(_P, _I, _P, _I, _F)

    def codegen(context, builder, signature, args):
        d, do, x, xo, w = args
        xv = _load(builder, x, xo)
        sq = builder.fmul(builder.fmul(xv, xv), _splat(builder, w))
        _store(builder, builder.fadd(_load(builder, d, do), sq), d, do)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def data_pointer(typingctx, arr):  # numba intrinsic
    """The pointer to a float64 array's first element (C-contiguous arrays only)."""
    if not (isinstance(arr, types.Array) and arr.dtype == types.float64 and arr.layout == "C"):
        return None

    def codegen(context, builder, signature, args):
        return cgutils.create_struct_proxy(signature.args[0])(context, builder, value=args[0]).data

    return _P(arr), codegen
