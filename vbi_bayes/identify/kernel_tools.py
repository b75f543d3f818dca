"""Compile-time building blocks of the fast solver's kernels (numba).

The lane width and buffer bounds, a stack buffer that aliases nothing, an explicit FMA, and
the compile options every kernel uses.
"""

from __future__ import annotations

import llvmlite.ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

# Parameter sets processed side by side in the compiled loops (a group). A compile-time constant,
# so that the innermost loops over a group's sets have a fixed trip count and LLVM turns them into
# whole SIMD vectors; 16 measured best on this machine (8 and 32: about 10 % and 20 % slower). A
# batch is padded to whole groups, so batches of fewer than 16 sets cost as much as 16.
LANES = 16
# Bound on the number of modes (2 n_elements), for the stack buffers of the filter state.
MAX_MODES = 64
_STATE_SIZE = MAX_MODES * LANES
# Bound on the terms of an axle's load given as a sum of signals (`moving_load.LoadTerms`).
MAX_LOAD_TERMS = 16


@intrinsic
def stack_f64(typingctx, n):  # numba intrinsic: typing context and literal size
    """Pointer to n float64 on the stack of the calling compiled function (n a literal int).

    Why: LLVM knows that a non-escaping stack buffer aliases no argument array, so loops over
    the lanes that read heap arrays and update such buffers vectorise without runtime overlap
    checks (numba gives no `restrict` for arrays, and its SLP vectoriser is off by default).
    """
    if not isinstance(n, types.IntegerLiteral):
        return None
    size = n.literal_value

    def codegen(context, builder, sig, args):
        return cgutils.alloca_once(builder, context.get_value_type(types.float64), size=size)

    return types.CPointer(types.float64)(n), codegen


@intrinsic
def _fma(typingctx, a, b, c):  # numba intrinsic: typing context and three float64
    """a * b + c with one rounding (llvm.fma), in every compilation context.

    Why explicit: with fastmath "contract" LLVM fused multiply-adds wherever its optimisation
    context allowed, so a kernel compiled together with freshly compiled callees (inlined)
    rounded differently from one calling the same callees loaded from numba's cache, and
    results of cold and warm runs differed in the last bits (issue 8.2). No kernel allows
    contraction now; the hot loops ask for their FMAs here, which keeps their speed.
    """
    if not all(isinstance(x, types.Float) for x in (a, b, c)):
        return None
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        f64 = context.get_value_type(types.float64)
        fnty = llvmlite.ir.FunctionType(f64, [f64, f64, f64])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.fma.f64")
        x, y, z = (context.cast(builder, v, t, types.float64)
                   for v, t in zip(args, signature.args, strict=True))  # fmt: skip
        return builder.call(fn, [x, y, z])

    return sig, codegen


# No fastmath: results must not depend on how LLVM inlines (see _fma).
_JIT = dict(cache=True, error_model="numpy", nogil=True)
