"""Sweep results do not depend on the executor or the worker count; the study helpers' bounds."""
import concurrent.futures as cf

import numpy as np
import pytest

from stewart import ensemble, studies
from stewart.sweep import grid, sweep


def _point(dt, scheme):
    r = studies.error_point(dt, scheme, T=4.0, window=(2.0, 4.0))
    return r.errors.identification_third, r.final_deviation


POINTS = grid(dt=[4e-4, 2e-4], scheme=["euler", "implicit"])


@pytest.fixture(scope="module")
def serial():
    return [_point(**p) for p in POINTS]


def test_process_pool_matches_serial(serial):
    assert sweep(_point, POINTS, progress=False, max_workers=2) == serial
    assert sweep(_point, POINTS, progress=False, max_workers=1) == serial


def test_thread_pool_and_dict_grid(serial):
    with cf.ThreadPoolExecutor(3) as ex:
        assert sweep(_point, {"dt": [4e-4, 2e-4], "scheme": ["euler", "implicit"]}, executor=ex,
                     progress=True) == serial


def test_dask_local_cluster_matches_serial(serial):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl, \
            distributed.Client(cl) as client:
        assert sweep(_point, POINTS, executor=client.get_executor(), progress=False) == serial


def test_grid_validation():
    with pytest.raises(ValueError, match="grid axis 'dt'"):
        grid(dt=1e-4)


def test_wind_in_V_respects_both_bounds():
    t = np.arange(0, 200, 1e-3)
    for seed in range(5):
        w = studies.wind_in_V(t, v0=0.6, w0=0.5, seed=seed)
        v = studies.wind_potential(t, v0=0.6, w0=0.5, seed=seed)
        assert np.abs(w).max() <= 0.5 + 1e-12
        assert np.abs(v).max() <= 0.6 + 1e-12
        # w is the derivative of v (central differences)
        np.testing.assert_allclose(np.gradient(v[:, 0], t)[1:-1], w[1:-1, 0], atol=1e-6)
        assert np.abs(w).max() > 0.05  # not trivially zero


def test_sample_ball_is_uniform_in_the_ball():
    x = ensemble.sample_ball(2.0, 40000, seed=1)
    r = np.linalg.norm(x, axis=1)
    assert r.max() <= 2.0
    # uniform in a 6-ball: P(|x| <= s mu) = s^6
    for s in (0.5, 0.8, 0.95):
        assert np.mean(r <= 2.0 * s) == pytest.approx(s**6, abs=0.01)


def test_uniform_noise_is_uniform_independent_and_chunk_consistent():
    from stewart.disturbances import UniformNoise

    eps = 1e-3
    n = UniformNoise(eps, seed=4).samples(200000)
    assert n.shape == (200000, 3) and np.abs(n).max() <= eps
    # uniform on [-eps, eps]: mean 0, variance eps^2 / 3, within 5 standard errors
    se_mean = eps / np.sqrt(3 * n.shape[0])
    assert np.all(np.abs(n.mean(axis=0)) < 5 * se_mean)
    np.testing.assert_allclose(n.var(axis=0), eps**2 / 3, rtol=0.02)
    # channels and consecutive steps uncorrelated
    c = np.corrcoef(np.column_stack([n, np.roll(n[:, 0], 1)]).T)
    assert np.abs(c[np.triu_indices(4, 1)]).max() < 0.01
    # the draw of step k does not depend on where the chunk starts; other seeds differ
    np.testing.assert_array_equal(UniformNoise(eps, seed=4).samples(1000, start=5000), n[5000:6000])
    assert not np.array_equal(UniformNoise(eps, seed=5).samples(10), n[:10])


def test_engine_draws_the_noise_it_documents():
    from stewart import model, simulation
    from stewart.disturbances import UniformNoise

    noise = UniformNoise(1e-4, seed=2)
    a = simulation.simulate(model.paper_model(), T=2.0, dt=1e-3, noise=noise)
    b = simulation.simulate(model.paper_model(), T=2.0, dt=1e-3, noise=noise.samples(2001))
    np.testing.assert_array_equal(a.estimates["third"].xhat, b.estimates["third"].xhat)
