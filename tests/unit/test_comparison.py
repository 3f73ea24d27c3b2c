"""stewart.comparison (notebook 08): the matching root, the bias formula, argument checks."""
import numpy as np
import pytest

from stewart import comparison

FAST = dict(T=4.0, dt=5e-4, window=(2.0, 4.0))


def test_the_bias_formula_on_a_polynomial_perturbation():
    # g = t^3: g' = 3 t^2, g'' = 6 t, so e3 = c1 g' + c2 g'' with c1 = 3 eps, c2 = (3 - 9) eps^2 for alpha = (3, 3, 1)
    t = np.linspace(0.0, 2.0, 2001)
    g = np.stack([t**3, 2 * t**3, np.zeros_like(t)], axis=1)
    eps = 0.1
    expected = 3 * eps * (3 * t**2) - 6 * eps**2 * (6 * t)
    got = comparison.perturbation_bias(t, g, eps)
    inner = slice(5, -5)  # np.gradient's one-sided ends
    np.testing.assert_allclose(got[inner, 0], expected[inner], atol=1e-5)
    np.testing.assert_allclose(got[inner, 1], 2 * expected[inner], atol=1e-5)
    assert np.all(got[:, 2] == 0)
    # another alpha: c1 = (a2 / a3) eps, c2 = (a1 / a3 - (a2 / a3)^2) eps^2
    a = (6.0, 11.0, 6.0)
    other = comparison.perturbation_bias(t, g, eps, alpha=a)
    c1, c2 = a[1] / a[2] * eps, (a[0] / a[2] - (a[1] / a[2]) ** 2) * eps**2
    np.testing.assert_allclose(other[inner, 0], c1 * 3 * t[inner] ** 2 + c2 * 6 * t[inner], atol=1e-5)


def test_the_matched_eps_gives_equal_convergence_times():
    m = comparison.match_eps(10.0, bracket=(0.01, 0.085), **FAST)
    assert 0.01 < m.eps < 0.085
    assert abs(m.t_hg - m.t_third) <= 10 * FAST["dt"]
    eps_tried = [e for e, _ in m.tried]
    assert len(eps_tried) == len(set(eps_tried))  # each eps run once
    p = comparison.pair_point(m.eps, L3=10.0, **FAST)  # an independent run at the root agrees
    assert p.convergence_third == pytest.approx(m.t_third) and p.convergence_hg == pytest.approx(m.t_hg)


def test_a_bracket_without_a_root_is_refused_with_its_times():
    with pytest.raises(ValueError, match=r"bracket \(0\.01, 0\.02\) does not enclose"):
        comparison.match_eps(10.0, bracket=(0.01, 0.02), **FAST)


@pytest.mark.parametrize("call, exc, match", [
    (lambda: comparison.pair_point(0.0), ValueError, "eps"),
    (lambda: comparison.pair_point(0.05, noise=-1.0), ValueError, "noise"),
    (lambda: comparison.pair_point(0.05, noise=1e-3, seeds=()), ValueError, "seeds"),
    (lambda: comparison.pair_point(0.05, window=(5.0, 20.0)), ValueError, "window"),
    (lambda: comparison.closed_loop_rows(0.05, transient=0.0), ValueError, "transient"),
    (lambda: comparison.ball_convergence(0.05, n=0), ValueError, "n"),
    (lambda: comparison.match_eps(10.0, bracket=(0.0, 0.05)), ValueError, "bracket"),
    (lambda: comparison.pair_point("0.05"), TypeError, "eps"),
])
def test_bad_arguments_name_the_parameter(call, exc, match):
    with pytest.raises(exc, match=match):
        call()


def test_the_ensemble_over_a_ball_keys_both_observers():
    b = comparison.ball_convergence(0.05, L3=10.0, mu=0.3, n=4, **FAST)
    assert len(b.t_third) == len(b.t_hg) == 4 and b.diverged == 0
    assert np.all(np.isfinite(b.t_third)) and np.all(np.isfinite(b.t_hg))
    np.testing.assert_allclose(b.ratio, np.array(b.t_hg) / np.array(b.t_third))
