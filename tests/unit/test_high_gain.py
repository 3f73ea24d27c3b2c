"""The extended high-gain observer: its contract, and its numbers against closed forms and invariants.

The independent truths: the characteristic polynomial of its error dynamics; the steady error of
its perturbation estimate, e_3 -> (alpha_2 / alpha_3) eps g' for a slowly varying g (first order in
eps) and 0 for a constant one; superposition (with it feeding the control, the closed loop is
linear, so the noise's effect is linear in the noise's amplitude); and that adding it changes no
number of the paper's two observers. The pure-Python reference of tests/unit/test_simulation.py checks
its step equations to 1e-10.
"""
import math

import numpy as np
import pytest

from stewart import ensemble, metrics, model, simulation
from stewart.disturbances import SinusoidalWind, UniformNoise
from stewart.observers import ExtendedHighGainObserver

PAPER = model.paper_model()
CONSTANT_WIND = SinusoidalWind(offset=[0.3, -0.2], amplitude=[[0.0], [0.0]], omega=[[0.0], [0.0]],
                               phase=[[0.0], [0.0]])


@pytest.mark.parametrize("kw, exc, match", [
    (dict(eps=0.0), ValueError, r"eps must be in \[1e-08, 1e\+08\]"),
    (dict(eps=-0.1), ValueError, r"eps must be in \[1e-08, 1e\+08\]"),
    (dict(eps=math.nan), ValueError, "eps"),
    (dict(eps="0.1"), TypeError, "eps must be a real number"),
    (dict(eps=0.1, alpha=(1.0, 1.0, 2.0)), ValueError, "Hurwitz"),
    (dict(eps=0.1, alpha=(3.0, -3.0, 1.0)), ValueError, "Hurwitz"),
    (dict(eps=0.1, alpha=(3.0, 3.0)), ValueError, "alpha"),
])
def test_bad_arguments_name_the_parameter(kw, exc, match):
    with pytest.raises(exc, match=match):
        ExtendedHighGainObserver(**kw)


@pytest.mark.parametrize("eps, alpha", [(0.05, (3.0, 3.0, 1.0)), (0.2, (6.0, 11.0, 6.0)), (1.0, (2.0, 2.0, 1.0))])
def test_error_dynamics_have_the_characteristic_polynomial_of_the_gains(eps, alpha):
    obs = ExtendedHighGainObserver(eps=eps, alpha=alpha)
    a1, a2, a3 = alpha
    np.testing.assert_allclose(np.poly(obs.error_matrix()), [1.0, a1 / eps, a2 / eps**2, a3 / eps**3], rtol=1e-12)
    assert np.all(obs.poles().real < 0)
    if alpha == (6.0, 11.0, 6.0):  # (s + 1)(s + 2)(s + 3) in the time scale t / eps
        np.testing.assert_allclose(np.sort(obs.poles().real), [-3 / eps, -2 / eps, -1 / eps], rtol=1e-9)


def test_the_implicit_matrix_is_the_backward_euler_inverse():
    obs = ExtendedHighGainObserver(eps=0.02)
    dt = 1e-3
    M = obs.implicit_matrix(dt).reshape(3, 3)
    np.testing.assert_allclose((np.eye(3) - dt * obs.error_matrix()) @ M, np.eye(3), atol=1e-12)
    with pytest.raises(ValueError, match="dt"):
        obs.implicit_matrix(0.0)


def test_the_run_checks_its_observers_before_any_work():
    obs = ExtendedHighGainObserver(eps=0.05)
    with pytest.raises(TypeError, match="observers must be a dict"):
        simulation.simulate(PAPER, T=0.1, dt=1e-3, observers=[obs])
    with pytest.raises(TypeError, match=r"observers\['hg'\] must be one of"):
        simulation.simulate(PAPER, T=0.1, dt=1e-3, observers={"hg": 0.05})
    with pytest.raises(ValueError, match="'third' is one of the paper's observers"):
        simulation.simulate(PAPER, T=0.1, dt=1e-3, observers={"third": obs})
    with pytest.raises(ValueError, match="one observer of each kind"):
        simulation.simulate(PAPER, T=0.1, dt=1e-3, observers={"a": obs, "b": ExtendedHighGainObserver(0.1)})
    with pytest.raises(ValueError, match="feedback must be one of"):
        simulation.simulate(PAPER, T=0.1, dt=1e-3, feedback="hg")
    with pytest.raises(ValueError, match="feedback must be one of"):
        ensemble.simulate_ensemble(PAPER, np.zeros((2, 6)), T=0.1, dt=1e-3, feedback="hg")


def test_adding_it_changes_no_number_of_the_paper_observers():
    base = simulation.simulate(PAPER, T=5.0, dt=1e-4)
    more = simulation.simulate(PAPER, T=5.0, dt=1e-4, observers={"hg": ExtendedHighGainObserver(eps=0.05)})
    for f in ("x", "u", "g"):
        np.testing.assert_array_equal(getattr(base, f), getattr(more, f), err_msg=f)
    for name in ("second", "third"):  # the paper's observers' records, every field, unchanged by the added one
        for f in ("xhat", "z", "zeq"):
            a, b = getattr(base.estimates[name], f), getattr(more.estimates[name], f)
            assert (a is None) == (b is None) == (name == "third" and f == "zeq"), (name, f)
            if a is not None:
                np.testing.assert_array_equal(a, b, err_msg=f"{name}.{f}")
    assert set(base.estimates) == {"second", "third"} and set(more.estimates) == {"second", "third", "hg"}
    hg = more.estimates["hg"]
    assert hg.xhat.shape == (base.t.size, 6) and hg.z.shape == (base.t.size, 3)
    assert more.settings["observers"] == {"hg": {"kind": "ehgo", "eps": 0.05, "alpha": [3.0, 3.0, 1.0]}}
    assert not hasattr(more, "xhat_third")  # one shape: an observer's records only under estimates


def test_a_settling_perturbation_is_identified_with_error_3_eps_g_dot_and_then_exactly():
    # constant wind: g = Gw w + w Gwx x settles with the plant, g' -> 0, and the estimate follows with
    # e3 / g = s (s^2 + l1 s + l2) / p(s) = 3 eps s - 6 eps^2 s^2 + O(eps^3 s^3) (alpha = (3, 3, 1)), to zero
    eps = 0.05
    tr = simulation.simulate(PAPER, T=40.0, dt=1e-4, wind=CONSTANT_WIND, feedback="hg", record_every=100,
                             observers={"hg": ExtendedHighGainObserver(eps=eps)})
    err = np.abs(tr.estimates["hg"].z - tr.g)
    gdot = np.gradient(tr.g, tr.t, axis=0)
    gddot = np.gradient(gdot, tr.t, axis=0)
    closed_form = np.abs(3 * eps * gdot - 6 * eps**2 * gddot)
    for lo, hi in ((5.0, 10.0), (10.0, 20.0), (20.0, 30.0)):  # the largest error of each stretch
        w = (tr.t >= lo) & (tr.t <= hi)
        np.testing.assert_allclose(err[w].max(axis=0), closed_form[w].max(axis=0), rtol=0.05, err_msg=(lo, hi))
    assert err[-1].max() < 1e-6 < err[tr.t.searchsorted(1.0)].max()


def test_the_steady_identification_error_is_first_order_in_eps():
    # e3 / g = s (s^2 + l1 s + l2) / p(s) -> (alpha_2 / alpha_3) eps s: under Section VI's slow wind the
    # window's largest error halves with eps (slope 1 in log-log), against 3 eps max|g'| to within 10 %
    eps = np.array([0.04, 0.02, 0.01])
    window = (20.0, 30.0)
    errs, bounds = [], []
    for e in eps:
        tr = simulation.simulate(PAPER, T=30.0, dt=1e-4, observers={"hg": ExtendedHighGainObserver(eps=float(e))},
                                 record_every=10)
        m = metrics.observer_report(tr, 1e-2, window)["hg"]
        errs.append(m.identification)
        inw = (tr.t >= window[0]) & (tr.t <= window[1])
        gdot = np.gradient(tr.g[inw], tr.t[inw], axis=0)
        bounds.append(3.0 * e * np.abs(gdot).max(axis=0))
    errs, bounds = np.array(errs), np.array(bounds)
    for j in range(3):
        if bounds[0, j] < 1e-6:
            continue  # a channel the wind does not reach
        slope = np.polyfit(np.log(eps), np.log(errs[:, j]), 1)[0]
        assert 0.9 < slope < 1.1, (j, slope)
        np.testing.assert_allclose(errs[:, j], bounds[:, j], rtol=0.1)


def test_with_it_in_the_loop_the_noise_acts_by_superposition():
    # feedback from the linear observer, constant wind: the closed loop is linear, and uniform noise of
    # amplitude a is a times the same samples, so the deviation a run shows from the noiseless one
    # doubles exactly when a does
    kw = dict(T=3.0, dt=1e-4, wind=CONSTANT_WIND, feedback="hg", observers={"hg": ExtendedHighGainObserver(0.1)})
    runs = [simulation.simulate(PAPER, noise=None if a == 0 else UniformNoise(a, seed=7), **kw)
            for a in (0.0, 1e-4, 2e-4)]
    for f in ("x", "u"):
        d1, d2 = (getattr(r, f) - getattr(runs[0], f) for r in runs[1:])
        assert np.abs(d1).max() > 1e-7
        np.testing.assert_allclose(d2, 2.0 * d1, rtol=0, atol=1e-6 * np.abs(d1).max())
    d1, d2 = (r.estimates["hg"].z - runs[0].estimates["hg"].z for r in runs[1:])
    np.testing.assert_allclose(d2, 2.0 * d1, rtol=0, atol=1e-6 * np.abs(d1).max())


def test_implicit_and_explicit_agree_as_dt_shrinks():
    # backward and forward Euler of the same linear observer: their difference is O(dt)
    obs = {"hg": ExtendedHighGainObserver(eps=0.05)}
    diffs = []
    for dt in (1e-3, 5e-4, 2.5e-4):
        a, b = (simulation.simulate(PAPER, T=4.0, dt=dt, observers=obs, scheme=s, record_every=int(round(1e-2 / dt)))
                for s in ("euler", "implicit"))
        diffs.append(np.abs(a.estimates["hg"].xhat[:, 0::2] - b.estimates["hg"].xhat[:, 0::2]).max())
    assert diffs[0] > diffs[1] > diffs[2]
    rates = np.log2(np.array(diffs[:-1]) / np.array(diffs[1:]))
    assert np.all((rates > 0.7) & (rates < 1.4)), rates


def test_a_diverging_high_gain_observer_says_so():
    # explicit Euler of poles at -1/eps is unstable once dt/eps exceeds about 2.5 (alpha = (3, 3, 1))
    with pytest.raises(simulation.SimulationDiverged, match="extended high-gain observer state xhat_ehgo"):
        simulation.simulate(PAPER, T=2.0, dt=1e-2, observers={"hg": ExtendedHighGainObserver(eps=1e-3)})
