"""simulate_ensemble against per-run simulate() + metrics.observer_report, divergence, executors."""
import numpy as np
import pytest

from stewart import _engine as kernels
from stewart import ensemble, metrics, model, simulation
from stewart.disturbances import SinusoidalWind, UniformNoise
from stewart.observers import ExtendedHighGainObserver

PAPER = model.paper_model()


def _reference(mdl, x0, wind, window, tol=1e-2, **kw):
    tr = simulation.simulate(mdl, x0=x0, wind=wind, **kw)
    return tr, metrics.observer_report(tr, tol, window)


@pytest.mark.parametrize("scheme, feedback, compensate", [("euler", "third", True), ("implicit", "third", True),
                                                          ("euler", "second", False)])
def test_every_run_equals_simulate_then_observer_report(scheme, feedback, compensate):
    T, dt, window = 6.0, 1e-3, (3.0, 6.0)
    x0 = ensemble.sample_ball(0.9, 5, seed=3)
    winds = ensemble.WindInV(v0=0.6, w0=0.6, seeds=np.arange(5) + 10)
    res = ensemble.simulate_ensemble(PAPER, x0, T=T, dt=dt, scheme=scheme, feedback=feedback, compensate=compensate,
                                     wind=winds, window=window)
    assert not res.diverged.any()
    for i in range(5):
        tr, rep = _reference(PAPER, x0[i], winds.wind(i), window, T=T, dt=dt, scheme=scheme, feedback=feedback,
                             compensate=compensate)
        np.testing.assert_allclose(res.x_final[i], tr.x[-1], rtol=0, atol=1e-9)
        for o, name in (("second", "second"), ("third", "third")):
            ct = rep[o].convergence_t
            got = getattr(res.metrics[name], "convergence_t")[i]
            both_nan = np.isnan(ct) & np.isnan(got)
            assert np.all(both_nan | (np.abs(np.nan_to_num(got) - np.nan_to_num(ct)) <= dt * (1 + 1e-9))), (ct, got)
            np.testing.assert_allclose(getattr(res.metrics[name], "identification")[i], rep[o].identification,
                                       rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(getattr(res.metrics[name], "identification_rms")[i], rep[o].identification_rms,
                                       rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(getattr(res.metrics[name], "max_velocity_error")[i], rep[o].max_velocity_error,
                                       rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(getattr(res.metrics[name], "max_position_error")[i], rep[o].max_position_error,
                                       rtol=1e-9, atol=1e-12)


@pytest.fixture(scope="module")
def derived():
    return model.derived_model()  # in the test that needs it, not at collection (SymPy, cold, in every worker)


@pytest.fixture(scope="module")
def derived_gains(derived):
    from stewart import control

    return control.optimize_gains(derived, "Q_tilde", seed=0, n_starts=1).K


def test_a_lane_is_bit_identical_to_a_single_run_and_blocks_are_padded(derived, derived_gains):
    n = kernels.LANES + 3  # two blocks, the second padded
    x0 = ensemble.sample_ball(0.5, n, seed=0)
    res = ensemble.simulate_ensemble(derived, x0, T=2.0, dt=1e-3, K=derived_gains, workers=2)
    for i in (0, kernels.LANES - 1, kernels.LANES, n - 1):
        tr = simulation.simulate(derived, T=2.0, dt=1e-3, x0=x0[i], K=derived_gains)
        np.testing.assert_array_equal(res.x_final[i], tr.x[-1])
    serial = ensemble.simulate_ensemble(derived, x0, T=2.0, dt=1e-3, K=derived_gains, workers=1)
    np.testing.assert_array_equal(serial.x_final, res.x_final)
    np.testing.assert_array_equal(serial.metrics["third"].identification, res.metrics["third"].identification)


@pytest.mark.parametrize("small_block", [0, ensemble.SMALL_BLOCK], ids=["lanes", "one-lane"])
def test_diverging_runs_are_flagged_with_their_time_and_do_not_stop_the_others(small_block, monkeypatch):
    monkeypatch.setattr(ensemble, "SMALL_BLOCK", small_block)  # both paths of a block of 4 runs
    x0 = np.zeros((4, 6))
    x0[0, 0] = 0.1
    x0[1, 1] = 1e5  # diverges (plant state beyond 1e6)
    x0[2, 1] = 3e5  # diverges sooner
    x0[3, 2] = 0.1
    res = ensemble.simulate_ensemble(PAPER, x0, T=3.0, dt=1e-3)
    assert res.diverged.tolist() == [False, True, True, False]
    for i in (1, 2):
        with pytest.raises(simulation.SimulationDiverged) as info:
            simulation.simulate(PAPER, T=3.0, dt=1e-3, x0=x0[i])
        assert res.t_diverged[i] == pytest.approx(info.value.t, abs=1e-12)
        assert res.diverged_state[i] == info.value.state
        assert np.all(np.isnan(res.x_final[i])) and np.all(np.isnan(res.metrics["third"].identification[i]))
    assert res.t_diverged[2] < res.t_diverged[1]
    for i in (0, 3):
        tr = simulation.simulate(PAPER, T=3.0, dt=1e-3, x0=x0[i])
        np.testing.assert_array_equal(res.x_final[i], tr.x[-1])
        assert np.isnan(res.t_diverged[i]) and res.diverged_state[i] == ""


def test_records_when_asked_equal_the_trajectory():
    x0 = ensemble.sample_ball(0.5, 3, seed=2)
    res = ensemble.simulate_ensemble(PAPER, x0, T=1.0, dt=1e-3, record_every=10)
    tr = simulation.simulate(PAPER, T=1.0, dt=1e-3, x0=x0[2], record_every=10)
    np.testing.assert_array_equal(res.records["t"], tr.t)
    for name in ("x", "g", "u", "w"):
        np.testing.assert_array_equal(res.records[name][2], getattr(tr, name), err_msg=name)
    for name, f in (("third", "xhat"), ("third", "z"), ("second", "xhat"), ("second", "z"), ("second", "zeq")):
        np.testing.assert_array_equal(res.records[f"{f}_{name}"][2], getattr(tr.estimates[name], f), err_msg=name + f)
        np.testing.assert_array_equal(getattr(res.estimates[name], f)[2], getattr(tr.estimates[name], f))
    assert ensemble.simulate_ensemble(PAPER, x0, T=1.0, dt=1e-3).records is None


def test_estimates_by_the_runs_names_equal_each_trajectorys():
    # res.estimates[name].xhat[i] is simulate(run i).estimates[name].xhat, an added observer under the
    # name the run gave it (its records are kept by kind, xhat_ehgo)
    x0 = ensemble.sample_ball(0.5, 3, seed=6)
    kw = dict(T=1.0, dt=1e-3, record_every=10, observers={"hg": ExtendedHighGainObserver(eps=0.1)}, feedback="hg")
    res = ensemble.simulate_ensemble(PAPER, x0, **kw)
    assert set(res.estimates) == {"second", "third", "hg"}
    for i in range(3):
        tr = simulation.simulate(PAPER, x0=x0[i], **kw)
        for name, est in tr.estimates.items():
            assert res.estimates[name].xhat.shape == (3, *est.xhat.shape) and est.xhat.shape[1:] == (6,)
            np.testing.assert_array_equal(res.estimates[name].xhat[i], est.xhat, err_msg=name)
            np.testing.assert_array_equal(res.estimates[name].z[i], est.z, err_msg=name)
    assert ensemble.simulate_ensemble(PAPER, x0, T=1.0, dt=1e-3).estimates == {}


def test_one_wind_for_all_and_sequences_of_winds():
    x0 = np.tile(simulation.X0_PAPER, (2, 1))
    w = SinusoidalWind.paper().scaled(0.5)
    a = ensemble.simulate_ensemble(PAPER, x0, T=1.0, dt=1e-3, wind=w)
    b = ensemble.simulate_ensemble(PAPER, x0, T=1.0, dt=1e-3, wind=[w, w])
    np.testing.assert_array_equal(a.x_final, b.x_final)
    np.testing.assert_array_equal(a.x_final[0], a.x_final[1])


@pytest.mark.parametrize("kw, error, match", [
    (dict(x0=np.zeros((3, 5))), ValueError, r"x0 must have shape \(n, 6\)"),
    (dict(x0=np.zeros((0, 6))), ValueError, "at least one run"),
    (dict(wind=[SinusoidalWind.paper()]), ValueError, "one SinusoidalWind per run"),
    (dict(wind="gusty"), TypeError, "wind must be None, a SinusoidalWind"),
    (dict(window=(0.0, 9.0)), ValueError, "window must lie in"),
    (dict(tol=0.0), ValueError, "tol must be a finite number > 0"),
    (dict(workers=0), ValueError, "workers must be an integer >= 1"),
    (dict(metrics="some"), ValueError, r"metrics must be one of \('all', 'margins', 'peak'\)"),
    (dict(dt="0.1"), TypeError, "dt must be a real number"),
])
def test_bad_input_is_refused_before_work(kw, error, match):
    args = dict(x0=np.zeros((2, 6)), T=2.0, dt=1e-3)
    args.update(kw)
    with pytest.raises(error, match=match):
        ensemble.simulate_ensemble(PAPER, **args)


def test_dask_cluster_runs_the_ensemble_in_chunks():
    distributed = pytest.importorskip("distributed")
    x0 = ensemble.sample_ball(0.5, kernels.LANES + 5, seed=4)
    local = ensemble.simulate_ensemble(PAPER, x0, T=1.0, dt=1e-3, workers=1)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl, \
            distributed.Client(cl) as client:
        remote = ensemble.simulate_ensemble(PAPER, x0, T=1.0, dt=1e-3, executor=client.get_executor(),
                                            chunk_runs=kernels.LANES)
    np.testing.assert_array_equal(local.x_final, remote.x_final)
    np.testing.assert_array_equal(local.metrics["third"].convergence_t, remote.metrics["third"].convergence_t)


def test_noise_tau_and_gains_are_the_same_settings_as_simulate():
    from stewart.disturbances import UniformNoise
    from stewart.observers import second_order_gains, third_order_gains

    T, dt, window = 3.0, 1e-3, (1.5, 3.0)
    x0 = ensemble.sample_ball(0.5, 3, seed=5)
    noises = [UniformNoise(1e-4, seed=20 + i) for i in range(3)]
    kw = dict(T=T, dt=dt, tau=0.02, gains_second=second_order_gains(2.0), gains_third=third_order_gains(3.0))
    res = ensemble.simulate_ensemble(PAPER, x0, window=window, noise=noises, **kw)
    for i in range(3):
        tr, rep = _reference(PAPER, x0[i], None, window, noise=noises[i], **kw)
        np.testing.assert_allclose(res.x_final[i], tr.x[-1], rtol=0, atol=1e-9)
        np.testing.assert_allclose(res.metrics["second"].identification[i], rep["second"].identification, rtol=1e-9)
        np.testing.assert_allclose(res.metrics["third"].max_velocity_error[i], rep["third"].max_velocity_error, rtol=1e-9)
    quiet = ensemble.simulate_ensemble(PAPER, x0, window=window, **kw)
    assert np.all(quiet.metrics["third"].max_velocity_error < res.metrics["third"].max_velocity_error)  # the noise reached every lane
    one = ensemble.simulate_ensemble(PAPER, x0, window=window, noise=noises[0], **kw)
    np.testing.assert_array_equal(one.x_final[0], res.x_final[0])
    with pytest.raises(TypeError, match="noise must be None, a UniformNoise or a sequence of N = 3 UniformNoise"):
        ensemble.simulate_ensemble(PAPER, x0, T=T, dt=dt, noise=np.zeros((3001, 3)))


def test_a_small_block_one_lane_at_a_time_equals_the_lanes_block_to_the_bit(monkeypatch):
    # a few runs go through the one-lane loop (SMALL_BLOCK), the rest through LANES lanes: the same
    # numbers, records, divergence times and NaNs after a divergence either way
    x0 = ensemble.sample_ball(0.5, 5, seed=4)
    x0[1, 1] = 9e5  # diverges (at tau = 2.6)
    kw = dict(T=3.0, dt=1e-3, record_every=7, wind=ensemble.WindInV(v0=0.6, w0=0.6, seeds=np.arange(5)),
              noise=[UniformNoise(1e-3, seed=i) for i in range(5)],
              observers={"hg": ExtendedHighGainObserver(eps=0.1)})
    monkeypatch.setattr(ensemble, "SMALL_BLOCK", 16)
    one = ensemble.simulate_ensemble(PAPER, x0, **kw)
    monkeypatch.setattr(ensemble, "SMALL_BLOCK", 0)
    lanes = ensemble.simulate_ensemble(PAPER, x0, **kw)
    assert one.diverged.tolist() == lanes.diverged.tolist() == [False, True, False, False, False]
    for f in ("x_final", "t_diverged", "peak"):
        np.testing.assert_array_equal(getattr(one, f), getattr(lanes, f), err_msg=f)
    for name in ("second", "third", "hg"):
        for f in ("convergence_t", "identification", "identification_rms", "max_velocity_error", "max_position_error"):
            np.testing.assert_array_equal(getattr(one.metrics[name], f), getattr(lanes.metrics[name], f),
                                          err_msg=f"{name}.{f}")
    assert {"xhat_ehgo", "z_ehgo"} <= set(lanes.records)
    for name in lanes.records:
        np.testing.assert_array_equal(one.records[name], lanes.records[name], err_msg=name)


@pytest.mark.parametrize("observers", [None, {"hg": ExtendedHighGainObserver(eps=0.1)}], ids=["paper", "ehgo"])
def test_one_metrics_shape_for_one_run_and_for_many(observers):
    # res.metrics[name].field[i] is observer_metrics(simulate(run i))[name].field, for every observer and field
    T, dt, window = 4.0, 1e-3, (2.0, 4.0)
    x0 = ensemble.sample_ball(0.5, 3, seed=5)
    res = ensemble.simulate_ensemble(PAPER, x0, T=T, dt=dt, window=window, observers=observers)
    assert set(res.metrics) == {"second", "third"} | set(observers or ())
    assert "ehgo" in kernels.OBSERVERS  # the loop's kind; the run's own name keys the metrics
    for i in range(3):
        one = metrics.observer_report(simulation.simulate(PAPER, T=T, dt=dt, x0=x0[i], observers=observers), 1e-2,
                                       window)
        assert set(one) == set(res.metrics)
        for name, m in one.items():
            for f in ("identification", "identification_rms", "max_velocity_error", "max_position_error"):
                np.testing.assert_allclose(getattr(res.metrics[name], f)[i], getattr(m, f), rtol=1e-9, atol=1e-12,
                                           err_msg=f"{name}.{f}")
            assert np.all(np.abs(res.metrics[name].convergence_t[i] - m.convergence_t) <= dt * (1 + 1e-9))
            assert getattr(m, "identification").shape == (3,) and res.metrics[name].identification.shape == (3, 3)


@pytest.mark.parametrize("mode", ["margins", "peak"])
@pytest.mark.parametrize("T, dt, small", [(3.0, 1e-3, 16), (3.0, 1e-3, 0), (10.0, 1e-4, 0)],
                         ids=["one lane", "generic lanes", "fused lanes"])
def test_a_searchs_runs_track_what_its_margin_reads_to_the_bit_and_nothing_else(T, dt, small, mode, monkeypatch):
    # a search's runs (metrics="margins", or "peak" for the stabilization and physical claims) skip what no
    # margin of theirs reads: every number it reads (peak, divergence, identification, final state) is the
    # full run's to the bit, on every loop that runs them (one lane, LANES lanes, the fused FUSED_LANES), and
    # what is not tracked is NaN, never stale zeros
    from stewart.falsify import margins

    x0 = ensemble.sample_ball(0.8, 20, seed=5)
    x0[3, 1] = 9e5  # diverges at once
    kw = dict(T=T, dt=dt, wind=ensemble.WindInV(v0=0.6, w0=0.6, seeds=np.arange(20)), window=(T / 4, T / 2),
              observers={"hg": ExtendedHighGainObserver(eps=0.1)})
    monkeypatch.setattr(ensemble, "SMALL_BLOCK", small)
    full = ensemble.simulate_ensemble(PAPER, x0, **kw)
    part = ensemble.simulate_ensemble(PAPER, x0, metrics=mode, **kw)
    assert full.diverged[3] and part.settings["metrics"] == mode and "metrics" not in full.settings
    for f in ("x_final", "peak", "diverged", "t_diverged", "diverged_state"):
        np.testing.assert_array_equal(getattr(full, f), getattr(part, f), err_msg=f)
    untracked = ("convergence_t", "identification_rms", "max_velocity_error", "max_position_error")
    for name in ("second", "third", "hg"):
        judged = mode == "margins" and name == "third"  # the identification claim judges observer (14)
        if judged:
            np.testing.assert_array_equal(full.metrics[name].identification, part.metrics[name].identification)
        assert np.isfinite(full.metrics[name].max_velocity_error[~full.diverged]).all()
        for f in untracked + (() if judged else ("identification",)):
            assert np.isnan(getattr(part.metrics[name], f)).all(), (name, f)
    for claim in ("stabilization", "identification") if mode == "margins" else ("stabilization",):
        np.testing.assert_array_equal(margins(full, T / 2, claim), margins(part, T / 2, claim))
