"""Every public argument of falsify and observers is checked before any work, naming the parameter.

Each case here ended, before these checks, in someone else's error (ZeroDivisionError, OverflowError,
SciPy's "map-like callable" RuntimeError) or in a value returned without complaint.
"""
import numpy as np
import pytest

from stewart import falsify
from stewart import observers as ob
from stewart.ensemble import simulate_ensemble
from stewart.model import paper_model
from stewart.simulation import simulate

PAPER = paper_model()


@pytest.mark.parametrize("eps", [1e-120, 1e300, 1e-9, 2e8])
def test_an_extended_high_gain_observer_outside_its_eps_range_is_refused_naming_eps(eps):
    with pytest.raises(ValueError, match=r"eps must be in \[1e-08, 1e\+08\]"):
        ob.ExtendedHighGainObserver(eps=eps)


@pytest.mark.parametrize("eps", ob.EPS_RANGE)
def test_at_the_ends_of_its_range_its_gains_are_finite_and_nonzero(eps):
    gains = np.array(ob.ExtendedHighGainObserver(eps=eps).gains)
    assert np.all(np.isfinite(gains)) and np.all(gains > 0)
    assert np.all(np.isfinite(ob.ExtendedHighGainObserver(eps=eps).implicit_matrix(1e-4)))


def test_a_search_whose_horizon_is_not_a_whole_number_of_steps_says_so_before_any_run(monkeypatch):
    calls = []
    monkeypatch.setattr(falsify.setup, "simulate_ensemble", lambda *a, **k: calls.append(1))
    for search in (falsify.worst_initial_condition, falsify.basin):
        args = (PAPER, 0.1) if search is falsify.worst_initial_condition else (PAPER, 0.1, 10)
        with pytest.raises(ValueError, match=r"T must be a whole number of steps dt: T/dt = 166\.667"):
            search(*args, T=0.5, dt=3e-3)
    with pytest.raises(ValueError, match="T must be a whole number of steps"):
        falsify.worst_wind(PAPER, 0.1, T=0.5, dt=3e-3)
    with pytest.raises(ValueError, match="T must be a whole number of steps"):
        falsify.failure_radius(PAPER, np.eye(6)[:1], T=0.5, dt=3e-3)
    assert calls == []


@pytest.mark.parametrize("progress", ["yes", 1, None])
def test_progress_must_be_a_bool(progress):
    with pytest.raises(TypeError, match="progress must be True or False"):
        falsify.worst_initial_condition(PAPER, 0.1, T=1.0, dt=1e-2, budget=120, progress=progress)
    with pytest.raises(TypeError, match="progress must be True or False"):
        falsify.worst_wind(PAPER, 0.1, T=1.0, dt=1e-2, budget=2000, progress=progress)


def test_ball_point_and_wind_in_V_check_their_arguments():
    u = np.ones(6)
    with pytest.raises(ValueError, match="mu must be a finite number > 0"):
        falsify.ball_point(u, mu=-1)
    with pytest.raises(ValueError, match="u must be finite"):
        falsify.ball_point(np.full(6, np.nan), 1.0)
    with pytest.raises(ValueError, match="u must have shape"):
        falsify.ball_point(np.nan, 1.0)
    with pytest.raises(ValueError, match=r"u must have shape \(\.\.\., 6\)"):
        falsify.ball_point(np.ones(5), 1.0)
    p = np.full(6, 0.5)
    with pytest.raises(ValueError, match="v0 must be a finite number > 0"):
        falsify.wind_in_V(p, v0=-1, w0=0.6, omega_max=2.0)
    with pytest.raises(ValueError, match="omega_max must be a finite number > 0"):
        falsify.wind_in_V(p, 0.6, 0.6, omega_max=float("nan"))
    with pytest.raises(ValueError, match=r"p must hold 6 M numbers in \[0, 1\]"):
        falsify.wind_in_V(np.full(6, 1.5), 0.6, 0.6, 2.0)
    with pytest.raises(ValueError, match=r"p must hold 6 M numbers"):
        falsify.wind_in_V(np.full(7, 0.5), 0.6, 0.6, 2.0)


def test_the_other_public_functions_of_falsify_check_their_arguments():
    res = simulate_ensemble(PAPER, np.zeros((1, 6)), T=1.0, dt=1e-2)
    with pytest.raises(TypeError, match="res must be an EnsembleResult"):
        falsify.margins(object(), 1.0)
    with pytest.raises(TypeError, match="wind must be None"):
        falsify.basin(PAPER, 0.1, 4, wind="paper", T=1.0, dt=1e-2)
    with pytest.raises(TypeError, match="search must be a Search"):
        falsify.perturbation_rate("paper")
    search = falsify.worst_initial_condition(PAPER, 0.1, T=1.0, dt=1e-2, budget=120)
    with pytest.raises(TypeError, match="nonlinear must be True or False"):
        falsify.recheck(search, nonlinear="no")
    with pytest.raises(ValueError, match=r"K_nonlinear must have shape \(3, 6\)"):
        falsify.recheck(search, K_nonlinear=np.zeros(3))
    b = falsify.basin(PAPER, 0.1, 4, T=1.0, dt=1e-2)
    with pytest.raises(ValueError, match="factor T must be a whole number of steps"):
        falsify.longer_horizon(b, factor=2.555)
    assert res.n == 1


def test_the_other_public_functions_of_observers_check_their_arguments():
    with pytest.raises(ValueError, match="a2 must be a finite number > 0"):
        ob.second_order_gains(1.0, a2=-1.5)
    with pytest.raises(ValueError, match="lambdas must be positive"):
        ob.third_order_gains(1.0, lambdas=(1.9, -1.5, 1.1))
    with pytest.raises(TypeError, match="order must be an integer"):
        ob.deadbeat_weights(2.5)
    with pytest.raises(ValueError, match="chain must be one of"):
        ob.deadbeat_weights(2, "taylor")
    with pytest.raises(ValueError, match="z must be finite"):
        ob.lowpass([0.0, np.inf], 1e-4)
    with pytest.raises(ValueError, match="L_max must be a finite number > 0"):
        ob.theorem1_min_L(0.5, L_max=-1.0)


@pytest.mark.parametrize("name", ["class", "lambda", "None"])
def test_a_keyword_is_not_an_observer_name(name):
    with pytest.raises(ValueError, match=f"not a Python keyword, got '{name}'"):
        simulate(PAPER, T=0.1, dt=1e-3, observers={name: ob.ExtendedHighGainObserver(eps=0.05)})
