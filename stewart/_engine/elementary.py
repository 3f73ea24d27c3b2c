"""The elementary functions of the compiled engine: fused multiply-add, cube root, sine and cosine, sign, root.

:func:`fma` rounds once (``llvm.fma`` at each call), so each path that calls it rounds alike; :func:`cbrt`
is a vectorizable cube root within 1 ulp; :func:`sincos` the sine and the cosine of an angle, vectorizable,
within 1 ulp; :func:`sign` and :func:`root` are the sign and the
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

__all__ = ["SINCOS_MAX", "cbrt", "constant", "float_bits", "fma", "root", "sign", "sincos", "sqrt"]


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


# pi/2 as fdlibm's pio2_1 + pio2_2 (33 bits each: q * piece is exact for |q| < 2**20) and the tail pio2_2t
_PIO2_1, _PIO2_2, _PIO2_2T = 1.57079632673412561417e+00, 6.07710050630396597660e-11, 2.02226624879595063154e-21
_INV_PIO2 = 6.36619772367581382433e-01
_ROUND = 6755399441055744.0  # 1.5 * 2**52: x + _ROUND - _ROUND rounds x to an integer (|x| < 2**51)
# the minimax polynomials of fdlibm's __kernel_sin and __kernel_cos on [-pi/4, pi/4]
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11
#: The largest |x| at which :func:`sincos` is held to 1 ulp (its reduction is exact below 2**20 pi/2).
SINCOS_MAX = 2.0 ** 19 * math.pi


@numba.njit(inline="always", **_JIT)
def sincos(x):
    """(sin x, cos x) within 1 ulp for |x| <= :data:`SINCOS_MAX`, without a branch or a call.

    fdlibm's algorithm (``s_sin.c``, ``k_sin.c``, ``k_cos.c``, as musl keeps it): x = q pi/2 + r with q
    the nearest integer and r in [-pi/4, pi/4] by a two-piece Cody-Waite reduction and its tail (exact
    products for |q| < 2**20; r + y to 118 bits), the kernels' minimax polynomials of r, then the
    quadrant q mod 4 by selections. libm's ``sin`` and ``cos`` are calls the compiler cannot vectorize;
    this one is arithmetic, so the mechanism's lanes take it a vector at a time
    (tests/engine/test_kernels.py checks it against the correctly rounded values). Every path of the
    nonlinear plant calls it, so a lane of an ensemble and a single run give the same numbers.
    Non-finite x gives NaN; beyond SINCOS_MAX the result is finite and inaccurate.

    Parameters
    ----------
    x : float
        An angle [rad].

    Returns
    -------
    (float, float)
        sin x, cos x.

    Examples
    --------
    >>> s, c = sincos(0.5)
    >>> abs(s - math.sin(0.5)) <= 1e-16, abs(c - math.cos(0.5)) <= 1e-16
    (True, True)
    """
    q = (x * _INV_PIO2 + _ROUND) - _ROUND
    # x - q pi/2 as r + y to 118 bits (musl's __rem_pio2, its second round always)
    t = x - q * _PIO2_1
    w = q * _PIO2_2
    r0 = t - w
    w = q * _PIO2_2T - ((t - r0) - w)
    r = r0 - w
    y = (r0 - r) - w
    z = r * r
    zz = z * z
    # __kernel_sin(r, y, 1): r + (r^3 (S1 + ...) - (y/2 r^2 ... - y)), musl's ordering
    ps = _S2 + z * (_S3 + z * _S4) + z * zz * (_S5 + z * _S6)
    v = z * r
    s = r - ((z * (0.5 * y - v * ps) - y) - v * _S1)
    # __kernel_cos(r, y)
    pc = z * (_C1 + z * (_C2 + z * _C3)) + zz * zz * (_C4 + z * (_C5 + z * _C6))
    hz = 0.5 * z
    w1 = 1.0 - hz
    c = w1 + (((1.0 - w1) - hz) + (z * pc - r * y))
    n = numba.int64(q) & 3
    sin_x = c if n & 1 else s
    cos_x = s if n & 1 else c
    sin_x = -sin_x if n & 2 else sin_x
    cos_x = -cos_x if (n + 1) & 2 else cos_x
    return sin_x, cos_x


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


