"""One run specification (issue 16, item 4): the settings are RunSpec.build's keywords, defined once.

simulate, simulate_nonlinear and simulate_ensemble take them through ``simulation.run_settings``:
the same names with the same defaults in their signatures, the same descriptions in their
docstrings (``SETTING_DOCS``), the same refusal of an unknown keyword, and the same numbers for
the same settings.
"""
import inspect

import numpy as np
import pytest

from stewart import control, ensemble, metrics, model, simulation
from stewart.observers import ExtendedHighGainObserver, third_order_gains

PAPER = model.paper_model()
ENTRY_POINTS = [simulation.simulate, simulation.simulate_nonlinear, ensemble.simulate_ensemble]
#: What an ensemble takes per run instead of once for all runs.
PER_RUN = {"x0", "wind", "noise", "record_every"}


def _settings():
    """RunSpec.build's keyword-only parameters, the entry points' business (require_K) aside."""
    return {n: p.default for n, p in inspect.signature(simulation.RunSpec.build).parameters.items()
            if p.kind is p.KEYWORD_ONLY and n != "require_K"}


def test_the_settings_table_documents_exactly_the_settings():
    assert set(simulation.SETTING_DOCS) == set(_settings())
    for name, doc in simulation.SETTING_DOCS.items():
        assert doc.splitlines()[0].startswith(f"{name} : ")


@pytest.mark.parametrize("fn", ENTRY_POINTS, ids=lambda f: f.__name__)
def test_every_entry_point_takes_the_settings_with_their_defaults(fn):
    sig = inspect.signature(fn).parameters
    # what the entry point declares itself (the ensemble's per-run settings, simulate_nonlinear's plant and
    # params) is its own: its default and its entry are its own
    own = set(inspect.signature(fn.__wrapped__).parameters)
    for name, default in _settings().items():
        assert name in sig, f"{fn.__name__} does not take the run setting {name}"
        if name not in own:
            assert sig[name].kind is inspect.Parameter.KEYWORD_ONLY
            assert sig[name].default == default, (fn.__name__, name)
    doc = inspect.getdoc(fn)
    assert "%(run_settings)s" not in doc
    for name in set(_settings()) - own - ({"K"} if fn is simulation.simulate_nonlinear else set()):
        assert simulation.SETTING_DOCS[name].splitlines()[1].strip() in doc, (fn.__name__, name)
    assert set(PER_RUN) <= set(inspect.signature(ensemble.simulate_ensemble.__wrapped__).parameters)


@pytest.mark.parametrize("fn, args", [(simulation.simulate, (PAPER,)), (simulation.simulate_nonlinear, ()),
                                      (ensemble.simulate_ensemble, (PAPER, np.zeros((2, 6))))],
                         ids=["simulate", "simulate_nonlinear", "simulate_ensemble"])
def test_an_unknown_keyword_is_refused_naming_the_function_and_the_keyword(fn, args):
    calls = []
    with pytest.raises(TypeError, match=rf"{fn.__name__}\(\) got an unexpected keyword argument 'Tt'.*\bT, dt\b"):
        fn(*args, Tt=5.0, wind=lambda t: calls.append(t) or np.zeros((len(t), 2)))
    assert not calls  # before any work


def test_the_same_settings_give_one_run_and_the_ensemble_the_same_numbers():
    """Non-default values of every shared setting, passed as one dict to both entry points."""
    T, window = 3.0, (1.5, 3.0)
    settings = dict(T=T, dt=1e-3, L=1.5, compensate=False, scheme="implicit", K=1.1 * control.paper_gains(),
                    tau=0.04, feedback="hg", gains_second=(1.6, 1.2), gains_third=third_order_gains(2.0),
                    observers={"hg": ExtendedHighGainObserver(eps=0.05)}, memory_budget_bytes=10**9)
    x0 = ensemble.sample_ball(0.4, 2, seed=3)
    res = ensemble.simulate_ensemble(PAPER, x0, window=window, **settings)
    for i in range(2):
        tr = simulation.simulate(PAPER, x0=x0[i], **settings)
        assert tr.settings["tau"] == 0.04 and tr.settings["feedback"] == "hg" and tr.settings["scheme"] == "implicit"
        np.testing.assert_allclose(res.x_final[i], tr.x[-1], rtol=0, atol=1e-9)
        one = metrics.observer_report(tr, 1e-2, window)
        for name in ("second", "third", "hg"):
            np.testing.assert_allclose(res.metrics[name].identification[i], one[name].identification, rtol=1e-9)


def test_the_ensemble_honours_the_memory_budget_setting():
    x0 = np.zeros((1000, 6))
    with pytest.raises(ValueError, match=r"x0 holds N = 1000 runs.*memory budget of 0\.001 GB"):
        ensemble.simulate_ensemble(PAPER, x0, T=1.0, dt=1e-3, memory_budget_bytes=10**6)
    with pytest.raises(ValueError, match="memory_budget_bytes"):
        ensemble.simulate_ensemble(PAPER, x0, T=1.0, dt=1e-3, memory_budget_bytes=0)


def test_the_decorator_refuses_what_it_cannot_give_settings_to():
    def no_settings(model):
        """Parameters\n    ----------\n    %(run_settings)s\n    """

    with pytest.raises(TypeError, match=r"no_settings must take \*\*settings"):
        simulation.run_settings(no_settings)

    def no_placeholder(model, **settings):
        """Nothing to fill."""

    with pytest.raises(ValueError, match=r"exactly one '%\(run_settings\)s' line, found 0"):
        simulation.run_settings(no_placeholder)
