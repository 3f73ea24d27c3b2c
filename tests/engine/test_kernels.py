"""The closed loop's elementary functions against exact rational arithmetic."""
from fractions import Fraction

import numba
import numpy as np
import pytest

from stewart import _engine as kernels


@numba.njit(cache=False, error_model="numpy")  # as the kernels: IEEE division
def _fma_all(a, b, c):
    out = np.empty(a.size)
    for i in range(a.size):
        out[i] = kernels.fma(a[i], b[i], c[i])
    return out


@numba.njit(cache=False, error_model="numpy")  # as the kernels: IEEE division
def _cbrt_all(x):
    out = np.empty(x.size)
    for i in range(x.size):
        out[i] = kernels.cbrt(x[i])
    return out


def test_fma_rounds_once():
    rng = np.random.default_rng(0)
    a, b = rng.uniform(-2, 2, 2000), rng.uniform(-2, 2, 2000)
    # c near -a b, where a separate rounding of a b loses the most: cancellation
    c = -(a * b) * (1 + rng.uniform(-1e-8, 1e-8, 2000))
    got = _fma_all(a, b, c)
    exact = np.array([float(Fraction(x) * Fraction(y) + Fraction(z)) for x, y, z in zip(a, b, c)])
    np.testing.assert_array_equal(got, exact)  # float(Fraction) rounds correctly: the one rounding
    assert np.any(got != a * b + c)  # and it is not the unfused product-then-sum


def test_fma_examples_and_special_values():
    assert kernels.fma(0.1, 10.0, -1.0) == float(Fraction(0.1) * 10 - 1) == 2.0**-54
    assert np.isnan(kernels.fma(np.inf, 0.0, 1.0))
    assert kernels.fma(2.0, 3.0, 4.0) == 10.0


@numba.njit(cache=False, error_model="numpy")
def _fma_of_ints(i, j, flag):
    return kernels.fma(i, j, flag)


def test_fma_converts_its_arguments_as_float_does_and_refuses_a_non_number():
    # the lowering converts each argument to float64 where it is called (elementary._lower_fma)
    big = 2**53 + 1  # float() rounds it to 2**53: converted first, then one rounding of the fused result
    assert _fma_of_ints(big, 3, True) == float(Fraction(float(big)) * 3 + 1)
    assert _fma_of_ints(-7, 5, False) == kernels.fma(-7, 5, False) == -35.0
    with pytest.raises(numba.core.errors.TypingError):
        _fma_of_ints(1.0, 2.0, (1.0, 2.0))


def _ulp(y):
    return Fraction(np.spacing(y))


@pytest.mark.parametrize("lo, hi", [(1e-300, 1e-290), (1e-20, 1e-10), (1e-6, 1.0), (0.5, 8.0), (1e3, 1e12),
                                    (1e290, 1e300)])
def test_cbrt_is_within_two_thirds_of_an_ulp(lo, hi):
    rng = np.random.default_rng(1)
    x = np.exp(rng.uniform(np.log(lo), np.log(hi), 400))
    y = _cbrt_all(x)
    for xi, yi in zip(x, y):
        u = Fraction(2, 3) * _ulp(yi)  # the true root lies within 0.667 ulp of yi (Evans' bound)
        assert (Fraction(yi) - u) ** 3 <= Fraction(xi) <= (Fraction(yi) + u) ** 3, (xi, yi)
        # and within one ulp of the correctly rounded root, decided exactly (not against np.cbrt: glibc's
        # is not correctly rounded, up to 3 ulp from it on x86_64, and NumPy takes SVML's only on AVX-512)
        assert abs(yi - _correctly_rounded_cbrt(xi, yi)) <= np.spacing(yi), (xi, yi)


def _correctly_rounded_cbrt(x, y):
    """The double nearest the real cube root of x > 0, found from a neighbour y by comparing the cubes of
    the midpoints between doubles with x in exact rationals (ties do not occur: a midpoint's cube is
    not a double)."""
    X = Fraction(x)
    while (Fraction(y) + Fraction(np.nextafter(y, np.inf))) ** 3 / 8 < X:
        y = np.nextafter(y, np.inf)
    while (Fraction(y) + Fraction(np.nextafter(y, 0.0))) ** 3 / 8 > X:
        y = np.nextafter(y, 0.0)
    return y


def test_cbrt_of_exact_cubes_and_zero():
    k = np.arange(1.0, 2000.0)
    np.testing.assert_array_equal(_cbrt_all(k**3), k)
    assert _cbrt_all(np.array([0.0]))[0] == 0.0


@numba.njit(cache=False, error_model="numpy")
def _sincos_all(x):
    s, c = np.empty(x.size), np.empty(x.size)
    for i in range(x.size):
        s[i], c[i] = kernels.sincos(x[i])
    return s, c


@pytest.mark.parametrize("lo, hi", [(-np.pi / 4, np.pi / 4), (-4.0, 4.0), (-100.0, 100.0),
                                    (-kernels.SINCOS_MAX, kernels.SINCOS_MAX)])
def test_sincos_is_within_one_ulp_of_the_correctly_rounded_values(lo, hi):
    mpmath = pytest.importorskip("mpmath")
    rng = np.random.default_rng(1)
    x = np.r_[rng.uniform(lo, hi, 1500), np.pi / 2 * np.arange(-8, 9) * (hi / 100 if hi > 100 else 1)]
    s, c = _sincos_all(x)
    with mpmath.workprec(200):  # the true values, to 200 bits: an independent truth, not libm's
        for xi, si, ci in zip(x, s, c):
            for got, true in ((si, mpmath.sin(mpmath.mpf(xi))), (ci, mpmath.cos(mpmath.mpf(xi)))):
                assert abs(mpmath.mpf(got) - true) < np.spacing(abs(float(true))) or abs(true) < 2.0**-60, (xi, got)


def test_sincos_special_values_and_the_quadrants():
    s, c = _sincos_all(np.array([0.0, -0.0, np.inf, -np.inf, np.nan]))
    assert s[0] == 0.0 and c[0] == 1.0 and np.signbit(s[1]) and c[1] == 1.0
    assert np.all(np.isnan(s[2:])) and np.all(np.isnan(c[2:]))
    # each quadrant's selection: sin and cos of k pi/2 + 0.3 against the identities of the shift
    k = np.arange(-6, 7)
    s, c = _sincos_all(k * (np.pi / 2) + 0.3)
    s0, c0 = np.sin(0.3), np.cos(0.3)
    want_s = np.select([k % 4 == 0, k % 4 == 1, k % 4 == 2], [s0, c0, -s0], -c0)
    want_c = np.select([k % 4 == 0, k % 4 == 1, k % 4 == 2], [c0, -s0, -c0], s0)
    np.testing.assert_allclose(s, want_s, atol=4e-16)
    np.testing.assert_allclose(c, want_c, atol=4e-16)
