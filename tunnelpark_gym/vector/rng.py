"""``np.random.Generator`` draws from compiled code, bit for bit as numpy draws them.

numba's own ``Generator`` support unboxes the generator through ctypes on every call, which
costs more than a whole scene's draws. Here the bit generator is driven through its own C
functions instead (``bit_generator.ctypes``: ``next_double``, ``next_uint32``), called from
compiled code by address with the generator's state pointer (:func:`handle` gives the three
addresses), and each draw is numpy's algorithm on top of them: ``random`` is ``next_double``,
``uniform(lo, hi)`` is ``lo + (hi - lo) * next_double`` (numpy's ``random_uniform``),
``integers(lo, hi)`` is numpy's int64 path for ranges below 2**32 (Lemire's bounded
``next_uint32``, ``buffered_bounded_lemire_uint32``); arrays are drawn element by element in
order. The generator is left exactly where numpy would leave it. For numpy's own bit generators
only (:data:`NUMPY_BIT_GENERATORS`), whose instances of a class share the same C functions.
"""

from __future__ import annotations

import ctypes

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

__all__ = [
    "NUMPY_BIT_GENERATORS", "handle", "random", "uniform", "uniform_n", "random_n", "integers",
]  # fmt: skip

NUMPY_BIT_GENERATORS = (
    np.random.PCG64, np.random.PCG64DXSM, np.random.MT19937, np.random.Philox, np.random.SFC64,
)  # fmt: skip
_FNS: dict[type, tuple[int, int]] = {}  # bit generator class -> (next_double, next_uint32)


@intrinsic
def _next_double(typingctx, fn, state):
    """``double fn(void *state)``: a bit generator's ``next_double`` by its address."""

    def codegen(context, builder, sig, args):
        ptr = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.DoubleType(), [ptr])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        return builder.call(f, [builder.inttoptr(args[1], ptr)])

    return types.float64(types.intp, types.intp), codegen


@intrinsic
def _next_uint32(typingctx, fn, state):
    """``uint32_t fn(void *state)``: a bit generator's ``next_uint32`` by its address."""

    def codegen(context, builder, sig, args):
        ptr = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.IntType(32), [ptr])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        return builder.call(f, [builder.inttoptr(args[1], ptr)])

    return types.uint32(types.intp, types.intp), codegen


_jit = numba.njit(cache=True)


@_jit
def random(r):
    """``rng.random()``; ``r`` = (next_double, next_uint32, state) addresses."""
    return _next_double(r[0], r[2])


@_jit
def uniform(r, lo, hi):
    """``rng.uniform(lo, hi)`` (numpy: ``low + (high - low) * next_double``)."""
    rng = hi - lo
    return lo + rng * _next_double(r[0], r[2])


@_jit
def uniform_n(r, lo, hi, n):
    """``rng.uniform(lo, hi, n)``."""
    out = np.empty(n)
    rng = hi - lo
    for i in range(n):
        out[i] = lo + rng * _next_double(r[0], r[2])
    return out


@_jit
def random_n(r, n):
    """``rng.random(n)``."""
    out = np.empty(n)
    for i in range(n):
        out[i] = _next_double(r[0], r[2])
    return out


@_jit
def integers(r, lo, hi):
    """``rng.integers(lo, hi)`` for ``0 < hi - lo < 2**32 - 1`` (numpy's int64 path: Lemire's
    bounded 32-bit draw, ``random_bounded_uint64_fill`` / ``buffered_bounded_lemire_uint32``)."""
    rng = np.uint64(hi - lo - 1)
    if rng == np.uint64(0):
        return lo
    rng_excl = rng + np.uint64(1)
    m = np.uint64(_next_uint32(r[1], r[2])) * rng_excl
    leftover = m & np.uint64(0xFFFFFFFF)
    if leftover < rng_excl:
        threshold = (np.uint64(0xFFFFFFFF) - rng) % rng_excl
        while leftover < threshold:
            m = np.uint64(_next_uint32(r[1], r[2])) * rng_excl
            leftover = m & np.uint64(0xFFFFFFFF)
    return lo + np.int64(m >> np.uint64(32))


def handle(rng) -> tuple[int, int, int]:
    """(next_double, next_uint32, state) addresses of ``rng``'s bit generator. numpy's own bit
    generators point every instance of a class at the same C functions."""
    bg = rng.bit_generator
    iface = bg.ctypes
    fns = _FNS.get(type(bg))
    if fns is None:
        fns = _FNS[type(bg)] = (
            ctypes.cast(iface.next_double, ctypes.c_void_p).value,
            ctypes.cast(iface.next_uint32, ctypes.c_void_p).value,
        )
    return fns[0], fns[1], iface.state_address
