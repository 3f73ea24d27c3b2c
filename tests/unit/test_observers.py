"""Observers and differentiator against truths that do not come from the code."""
import math

import numpy as np
import pytest

from stewart import _engine as kernels
from stewart import observers as ob


def _poly_case(order, dt):
    t = np.arange(0, 20, dt)
    P = np.polynomial.Polynomial([1.0, 2.0, 0.5, 0.1][: order + 1])
    return t, P(t), [P.deriv(i)(t) for i in range(order + 1)]


def _sine_case(order, dt):
    t = np.arange(0, 25, dt)
    ders = [np.sin(t), np.cos(t), -np.sin(t), -np.cos(t)]
    return t, np.sin(t), ders[: order + 1]


@pytest.mark.parametrize("order", [1, 2, 3])
@pytest.mark.parametrize("case", [_poly_case, _sine_case], ids=["polynomial", "sine"])
def test_exact_after_convergence_within_levant_bound(order, case):
    # |y^(order+1)| <= 1 = L; after convergence |z_i - y^(i)| <= C L dt^(order+1-i)
    dt = 1e-3
    t, y, ders = case(order, dt)
    d = ob.differentiate(y, dt, order=order, L=1.0, scheme="taylor")
    m = t > 12
    for i in range(order + 1):
        err = np.max(np.abs(d[m, i] - ders[i][m]))
        assert err <= 30 * dt ** (order + 1 - i), (i, err)


@pytest.mark.parametrize("order", [1, 2, 3])
def test_accuracy_order_in_dt(order):
    # Levant 2003: derivative i accurate to O(L dt^(n+1-i)); fitted slope over a dt sweep
    dts = np.array([4e-3, 2e-3, 1e-3, 5e-4])
    errs = []
    for dt in dts:
        t, y, ders = _sine_case(order, dt)
        d = ob.differentiate(y, dt, order=order, L=1.0, scheme="taylor")
        m = t > 15
        errs.append([np.max(np.abs(d[m, i] - ders[i][m])) for i in range(order + 1)])
    errs = np.array(errs)
    for i in range(order + 1):
        slope = np.polyfit(np.log(dts), np.log(errs[:, i]), 1)[0]
        assert abs(slope - (order + 1 - i)) < 0.35, (i, slope)


def test_explicit_euler_intermediate_derivatives_are_first_order():
    # the usual explicit Euler keeps the last derivative O(dt) but loses Levant's order on the
    # intermediate ones (a dt/2 y'' bias of the integrator chain): documented, and the Taylor
    # scheme is never less accurate
    dts = np.array([2e-3, 1e-3, 5e-4])
    e_euler, e_taylor = [], []
    for dt in dts:
        t, y, ders = _sine_case(2, dt)
        m = t > 15
        for store, scheme in ((e_euler, "euler"), (e_taylor, "taylor")):
            d = ob.differentiate(y, dt, order=2, scheme=scheme)
            store.append([np.max(np.abs(d[m, i] - ders[i][m])) for i in range(3)])
    e_euler, e_taylor = np.array(e_euler), np.array(e_taylor)
    slope_v = np.polyfit(np.log(dts), np.log(e_euler[:, 1]), 1)[0]
    assert abs(slope_v - 1.0) < 0.2
    np.testing.assert_allclose(e_euler[:, 1], dts / 2, rtol=0.1)  # the half-step bias dt/2 |y''|
    assert np.all(e_taylor[:, :2] <= 1.2 * e_euler[:, :2])
    assert np.all(e_taylor[:, 2] <= 1.5 * e_euler[:, 2])


def test_nonrecursive_gains_equivalence():
    # n = 1: the super-twisting gains are unchanged; n = 2: k = (l2, l1 sqrt(l2), l0)
    np.testing.assert_allclose(ob.nonrecursive_gains((1.5, 1.1), L=4.0), [1.5 * 2.0, 1.1 * 4.0])
    np.testing.assert_allclose(ob.nonrecursive_gains((2.0, 1.5, 1.1), L=8.0),
                               [2.0 * 2.0, 1.5 * math.sqrt(2.0) * 4.0, 1.1 * 8.0])
    np.testing.assert_allclose(ob.third_order_gains(1.0), [1.9, 1.5 * math.sqrt(1.9), 1.1])
    np.testing.assert_allclose(ob.second_order_gains(9.0), [1.5 * 3.0, 1.1 * 9.0])


def test_recursive_form_matches_error_driven_form():
    # Levant's recursive differentiator, written out here independently, converges to the same
    # estimates as the error-driven form (they are the same differential inclusion)
    dt = 5e-4
    t = np.arange(0, 15, dt)
    y = np.sin(t)
    l2, l1, l0 = 2.0, 1.5, 1.1
    z = np.array([0.0, 0.0, 0.0])
    rec = np.empty((t.size, 3))
    for k in range(t.size):
        rec[k] = z
        v0 = -l2 * abs(z[0] - y[k]) ** (2 / 3) * np.sign(z[0] - y[k]) + z[1]
        v1 = -l1 * abs(z[1] - v0) ** 0.5 * np.sign(z[1] - v0) + z[2]
        v2 = -l0 * np.sign(z[2] - v1)
        z = z + dt * np.array([v0, v1, v2])
    d = ob.differentiate(y, dt, order=2, lambdas=(l2, l1, l0))
    m = t > 10
    assert np.max(np.abs(rec[m, 1] - d[m, 1])) < 5 * dt
    assert np.max(np.abs(rec[m, 2] - d[m, 2])) < 20 * dt


def test_lowpass_gain_and_lag_against_transfer_function():
    dt, tau = 1e-4, 1e-2
    for omega in (10.0, 100.0, 300.0):
        t = np.arange(0, 2.0 + 40 * 2 * np.pi / omega, dt)
        out = ob.lowpass(np.sin(omega * t), dt, tau)
        m = t > t[-1] - 10 * 2 * np.pi / omega
        # least-squares fit out = A sin + B cos on the steady part
        M = np.stack([np.sin(omega * t[m]), np.cos(omega * t[m])], axis=1)
        (a, b), *_ = np.linalg.lstsq(M, out[m], rcond=None)
        gain, phase = math.hypot(a, b), math.atan2(b, a)
        # exact discrete transfer function of the Euler filter, sample before update
        z = np.exp(1j * omega * dt)
        H = (dt / tau) / (z - 1 + dt / tau)
        assert gain == pytest.approx(abs(H), rel=1e-4)
        assert phase == pytest.approx(np.angle(H), abs=1e-4)
        # and the continuous 1/(tau s + 1) to O(omega dt)
        Hc = 1 / (1 + 1j * omega * tau)
        assert gain == pytest.approx(abs(Hc), rel=2 * omega * dt + 1e-3)
        assert abs(phase - np.angle(Hc)) < 2 * omega * dt


def test_lowpass_passes_constants_and_default_tau():
    out = ob.lowpass(np.ones(20000), 1e-4)  # tau = sqrt(dt) = 1e-2: e-folding in 100 steps
    assert out[0] == 0.0
    assert out[100] == pytest.approx(1 - (1 - 1e-2) ** 100)
    assert out[-1] == pytest.approx(1.0, abs=1e-12)


def test_theorem1_closed_forms():
    r = ob.theorem1(alpha_root=1.5, alpha_sign=1.1, f_plus=0.0, p=0.1)
    q = 1.1 / 0.9
    assert r.cited_root_bound == pytest.approx(math.sqrt(2 / 1.1) * 1.1 * q)
    assert r.cited_holds is (1.5 > math.sqrt(2 / 1.1) * 1.1 * q)
    # max_f_plus is where the cited p -> 0 condition is tight
    f = r.max_f_plus
    assert 0 < f < 0.02
    assert 1.5 == pytest.approx(math.sqrt(2 / (1.1 - f)) * (1.1 + f), rel=1e-9)
    # a sign gain below f+ can never satisfy it
    bad = ob.theorem1(10.0, 0.5, 0.6)
    assert not bad.cited_holds and math.isinf(bad.cited_root_bound)
    # printed (10): alpha_2 > f+ and alpha_1 > sqrt(2/alpha_2 (alpha_2 + f+) q)
    pr = ob.theorem1(1.5, 1.1, 0.2, p=0.1)
    assert pr.printed_holds is (1.5 > 0.2 and 1.1 > math.sqrt(2 / 1.5 * 1.7 * q))


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(y=np.ones(10), dt=0.0), "dt must be"),
        (dict(y=np.ones(10), dt=1e-3, order=0), "order must be"),
        (dict(y=np.ones(10), dt=1e-3, order=6), "order must be"),
        (dict(y=np.ones(10), dt=1e-3, L=-1), "L must be"),
        (dict(y=np.ones(10), dt=1e-3, scheme="rk4"), "scheme must be"),
        (dict(y=np.ones(10), dt=1e-3, lambdas=(1.0, 1.0)), "lambdas must have"),
        (dict(y=np.array([1.0, np.nan]), dt=1e-3), "y must be finite"),
    ],
)
def test_differentiate_input_checks(kw, match):
    with pytest.raises(ValueError, match=match):
        ob.differentiate(**kw)


def test_lowpass_and_theorem1_input_checks():
    with pytest.raises(ValueError, match="tau must be"):
        ob.lowpass(np.ones(5), 1e-2, tau=1e-3)
    with pytest.raises(ValueError, match="p must be"):
        ob.theorem1(1.5, 1.1, 0.1, p=1.0)
    with pytest.raises(ValueError, match="f_plus must be"):
        ob.theorem1(1.5, 1.1, -0.1)


@pytest.mark.parametrize("order", [1, 2])
def test_implicit_exact_on_polynomials_after_convergence(order):
    dt = 1e-3
    t, y, ders = _poly_case(order, dt)
    d = ob.differentiate(y, dt, order=order, scheme="implicit")
    m = t > 10
    for i in range(order + 1):
        # exact up to round-off amplified by 1/dt^i on |y| ~ 100
        assert np.max(np.abs(d[m, i] - ders[i][m])) < 1e-14 * 300 / dt**i, i


@pytest.mark.parametrize("order", [1, 2, 3])
def test_implicit_does_not_chatter_on_constant_input(order):
    y = np.full(20000, 0.7)
    y[:1000] = 1.0  # a step at t = 1, then constant: both schemes must converge from a transient
    d = ob.differentiate(y, 1e-3, order=order, scheme="implicit", L=5.0)
    late = d[8000:]
    assert np.max(np.abs(late[:, 0] - 0.7)) < 1e-14
    # no chattering: after convergence the estimates move, and sit off zero, only by round-off
    # amplified by 1/dt^i (explicit Euler's top estimate chatters at ~ k_n L dt = 5.5e-3 here)
    for i in range(1, order + 1):
        assert np.max(np.abs(np.diff(late[:, i]))) < 1e-14 / 1e-3**i
        assert np.max(np.abs(late[:, i])) < 1e-14 / 1e-3**i
    e = ob.differentiate(y, 1e-3, order=order, scheme="euler", L=5.0)
    assert np.max(np.abs(e[8000:, order])) > 1e-3


def test_implicit_solve_closed_form_super_twisting():
    c = np.array([0.2, 1e-3])
    for r in (-3.0, -2e-3, 5e-4, 0.7):
        e, sig = kernels.implicit_solve(r, c)
        assert e + c[0] * np.sign(e) * abs(e) ** 0.5 + c[1] * sig == pytest.approx(r, abs=1e-15 * max(1, abs(r)))


def test_implicit_solve_residual_and_branches():
    c = np.array([0.3, 0.02, 1e-3])
    for r in (-2.0, -1e-4, 0.0, 5e-4, 0.9, 40.0):
        e, sig = kernels.implicit_solve(r, c)
        lhs = e + c[0] * np.sign(e) * abs(e) ** (2 / 3) + c[1] * np.sign(e) * abs(e) ** (1 / 3) + c[2] * sig
        assert lhs == pytest.approx(r, abs=1e-14 * max(1, abs(r)))
        assert -1 <= sig <= 1
        assert (e == 0) == (abs(r) <= c[2])


def test_deadbeat_weights_make_the_sliding_map_nilpotent():
    import math as m

    for n in range(1, 6):
        for chain in ("exact", "euler"):
            W = ob.deadbeat_weights(n, chain)
            Phi = (np.array([[1 / m.factorial(j - i) if j >= i else 0 for j in range(n + 1)] for i in range(n + 1)])
                   if chain == "exact" else np.eye(n + 1) + np.diag(np.ones(n), 1))
            v = W[:, n] / W[0, n]
            M = (np.eye(n + 1) - np.outer(v, np.eye(n + 1)[0])) @ Phi
            assert np.max(np.abs(np.linalg.matrix_power(M, n + 1))) < 1e-9
    np.testing.assert_allclose(ob.deadbeat_weights(2, "exact")[:, 2], [1, 1.5, 1])
    np.testing.assert_allclose(ob.deadbeat_weights(3, "euler")[:, 3], [1, 3, 3, 1])
