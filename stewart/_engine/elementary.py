"""The elementary functions of the compiled engine: fused multiply-add, cube root, sign, root.

:func:`fma` rounds once (``llvm.fma`` at each call), so each path that calls it rounds alike; :func:`cbrt`
is a vectorizable cube root within 1 ulp; :func:`sign` and :func:`root` are the sign and the
signed power of the sliding-mode terms; :func:`constant` turns a literal argument back into a
compile-time constant. Every kernel uses ``error_model="numpy"`` (:data:`stewart._engine.sources._JIT`):
IEEE semantics for division, no Python exception checks in the loops.
"""
from __future__ import annotations

import math

import numba
from llvmlite import ir
from numba import types
from numba.extending import intrinsic, lower_builtin, overload, type_callable

from .sources import _JIT

__all__ = ["cbrt", "constant", "float_bits", "fma", "root", "sign", "sqrt"]


# --- compile-time constants -----------------------------------------------------------------------
def constant(x):
    """``x``, which must be an integer literal where it is compiled: as a constant the compiler can fold.

    An argument of literal type still arrives as a run-time value in a function that is not
    inlined; ``constant`` turns it back into a constant, so loops over ``lanes`` have a known
    trip count (unrolled for one lane, exact vectors for LANES).

    Parameters
    ----------
    x : int
        An integer literal (a compile-time constant of the caller).
    """
    return x


@overload(constant)
def _constant(x):
    if isinstance(x, types.IntegerLiteral):
        value = x.literal_value
        return lambda x: value
    raise numba.errors.TypingError(f"constant() needs an integer literal, got {x}")


# --- elementary functions ------------------------------------------------------------------------
@intrinsic
def _f2u(typingctx, x):
    def codegen(context, builder, sig, args):
        return builder.bitcast(args[0], ir.IntType(64))
    return types.uint64(types.float64), codegen


#: The bits of a float64 as a uint64, in compiled code.
float_bits = _f2u


@intrinsic
def _u2f(typingctx, x):
    def codegen(context, builder, sig, args):
        return builder.bitcast(args[0], ir.DoubleType())
    return types.float64(types.uint64), codegen


def fma(a, b, c):
    """a * b + c with one rounding (IEEE 754 fusedMultiplyAdd), in compiled code.

    Correctly rounded on every machine: one instruction where the CPU has FMA (x86-64 since
    Haswell and Zen; ``make bench`` runs on one), a call to libm's ``fma`` elsewhere. The closed
    loop fuses explicitly, in the order written, rather than letting the compiler contract
    (which would make the result depend on how each path was compiled).

    In compiled code a call is lowered to ``llvm.fma.f64`` where it stands (:func:`_lower_fma`):
    no function to inline. The loops call it hundreds of times, and an ``njit(inline="always")``
    wrapper cost Numba an inlining of its IR at every call: 10-15 % of a generic loop's cold compile,
    20 % of a one-lane loop's, 25-35 % of a fused one's (docs/performance.md). From Python it runs
    the same lowering, compiled.

    Parameters
    ----------
    a, b, c : float or int

    Examples
    --------
    >>> float(fma(0.1, 10.0, -1.0))  # a * b + c rounds 1.0000000000000000555 to 1.0 first
    5.551115123125783e-17
    """
    return _fma_called_from_python(a, b, c)


@type_callable(fma)
def _type_fma(context):
    def typer(a, b, c):  # a float64 of any three real numbers; anything else is not typed (a TypingError)
        if all(isinstance(t, (types.Float, types.Integer, types.Boolean)) for t in (a, b, c)):
            return types.float64
    return typer


@lower_builtin(fma, types.Any, types.Any, types.Any)
def _lower_fma(context, builder, sig, args):
    """``fma(a, b, c)`` where it is called: each argument converted to float64 as ``float()`` does, then
    ``llvm.fma.f64`` (one instruction where the CPU has FMA, else libm's ``fma``)."""
    a, b, c = (context.cast(builder, v, t, types.float64) for v, t in zip(args, sig.args))
    return builder.fma(a, b, c)


@numba.njit(**_JIT)
def _fma_called_from_python(a, b, c):
    """:func:`fma` for a caller in Python: the compiled lowering, so both round alike."""
    return fma(a, b, c)


def sqrt(x):
    """The correctly rounded square root of x (IEEE 754 squareRoot; NaN for x < 0), in compiled code.

    ``math.sqrt`` compiles to a call of libm's ``sqrt``, which may set ``errno``: a loop that calls it
    does not vectorize. This one is lowered to ``llvm.sqrt.f64`` where it is called (one instruction,
    the same correctly rounded result), so the mechanism's arithmetic vectorizes over the lanes.

    Parameters
    ----------
    x : float or int

    Examples
    --------
    >>> float(sqrt(2.0)) == 2.0 ** 0.5
    True
    """
    return _sqrt_called_from_python(x)


@type_callable(sqrt)
def _type_sqrt(context):
    def typer(x):
        if isinstance(x, (types.Float, types.Integer, types.Boolean)):
            return types.float64
    return typer


@lower_builtin(sqrt, types.Any)
def _lower_sqrt(context, builder, sig, args):
    """``sqrt(x)`` where it is called: x converted to float64 as ``float()`` does, then ``llvm.sqrt.f64``."""
    x = context.cast(builder, args[0], sig.args[0], types.float64)
    fn = builder.module.declare_intrinsic("llvm.sqrt", [x.type])
    return builder.call(fn, [x])


@numba.njit(**_JIT)
def _sqrt_called_from_python(x):
    """:func:`sqrt` for a caller in Python: the compiled lowering."""
    return sqrt(x)


_P0, _P1, _P2 = 1.87595182427177009643, -1.88497979543377169875, 1.621429720105354466140
_P3, _P4 = -0.758397934778766047437, 0.145996192886612446982


@numba.njit(inline="always", **_JIT)
def cbrt(x):
    """Cube root of x >= 0 (finite, normal or zero), within 1 ulp of libm's.

    Bruce Evans' algorithm of FreeBSD's msun ``s_cbrt.c``: a 5-bit estimate from the exponent
    bits, a degree-4 polynomial to 23 bits (evaluated with :func:`fma`), one Newton step to 53
    bits (error < 0.667 ulp; tests/engine/test_kernels.py checks it against libm).
    Unlike libm's ``cbrt`` it has no branches and no calls, so the ensemble kernel vectorizes it
    across runs; :func:`~stewart.simulation.simulate` uses it too, so both give the same numbers.

    Parameters
    ----------
    x : float
        A finite number >= 0.

    Examples
    --------
    >>> float(cbrt(27.0)), float(cbrt(0.0))
    (3.0, 0.0)
    """
    hx = _f2u(x) >> numba.uint64(32)
    # hx // 3 as a 64-bit multiply (hx < 2**32): vectorizes where integer division does not
    t = _u2f((((hx * numba.uint64(0xAAAAAAAB)) >> numba.uint64(33)) + numba.uint64(715094163)) << numba.uint64(32))
    r = (t * t) * (t / x)
    t = t * fma((r * r) * r, fma(r, _P4, _P3), fma(r, fma(r, _P2, _P1), _P0))
    t = _u2f((_f2u(t) + numba.uint64(0x80000000)) & numba.uint64(0xFFFFFFFFC0000000))
    s = t * t
    r = x / s
    r = (r - t) / ((t + t) + r)
    t = fma(t, r, t)
    return 0.0 if x == 0.0 else t


@numba.njit(inline="always", **_JIT)
def sign(e):
    """sign(e) with sign(0) = 0: the selection of Sgn the explicit schemes use.

    Parameters
    ----------
    e : float
    """
    return 1.0 if e > 0.0 else (-1.0 if e < 0.0 else 0.0)


@numba.njit(**_JIT)
def root(a, den):
    """a**(1/den) for a >= 0 through sqrt/cbrt where den allows it (pow is the slow path).

    Parameters
    ----------
    a : float
        A number >= 0.
    den : int
        The root's order.
    """
    if den == 2:
        return math.sqrt(a)
    if den == 3:
        return cbrt(a)
    if den == 4:
        return math.sqrt(math.sqrt(a))
    if den == 6:
        return cbrt(math.sqrt(a))
    return a ** (1.0 / den)


