"""Margins and worst-case searches (stewart.falsify) against independent truths.

The margins are checked against their definitions on hand-made results, the maps into the ball and
into V against the bounds they promise (evaluated on a dense grid, v in closed form), the searches
against single ``simulate()`` runs of what they report. The runs are short (T = 5, so 2T = 10) and
coarse (dt = 1e-3): what is tested is the machinery, not the paper's horizon (notebook 09).
"""
import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest

from stewart import falsify
from stewart.disturbances import SinusoidalWind
from stewart._engine import BLOWUP
from stewart.model import paper_model
from stewart.simulation import SimulationDiverged, simulate

T, DT = 5.0, 1e-3
#: A wind many times Section VI's: the compensated loop diverges from a moderate alpha deviation.
STRONG = SinusoidalWind.paper().scaled(8.0)
#: Three times Section VI's: the runs' failure depends on x0 (along e1 from 0.84), late in 2T.
MILD = SinusoidalWind.paper().scaled(3.0)


def _res(diverged, t_div, x_final, ident, peak=None):
    peak = np.max(np.abs(np.nan_to_num(np.array(x_final, float), nan=np.inf)), axis=1) if peak is None else peak
    return SimpleNamespace(diverged=np.array(diverged), t_diverged=np.array(t_div, float),
                           x_final=np.array(x_final, float), peak=np.array(peak, float),
                           metrics={"third": SimpleNamespace(identification=np.array(ident, float))})


def test_margins_follow_their_definitions_and_meet_at_zero_on_the_boundary():
    res = _res([False, False, True, True], [np.nan, np.nan, 2 * T, 0.5 * T],
               [[1e-3] + [0] * 5, [0, BLOWUP, 0, 0, 0, 0], [np.nan] * 6, [np.nan] * 6],
               [[1e-4, 1e-5, 1e-6], [5e-2, 0, 0], [np.nan] * 3, [np.nan] * 3], peak=[2.0, BLOWUP, np.inf, np.inf])
    stab = falsify.margins(res, T, "stabilization")  # the peak over the run
    assert stab[0] == pytest.approx(math.log10(BLOWUP / 2.0))
    assert stab[1] == pytest.approx(0.0) and stab[2] == pytest.approx(0.0)  # both sides of the boundary meet
    assert stab[3] == pytest.approx(-0.75)  # diverged at T/2 of 2T: -(1 - 0.25)
    final = falsify.margins(res, T, "stabilization", kind="final")  # the final state's size
    assert final[0] == pytest.approx(math.log10(BLOWUP / 1e-3)) and final[1] == pytest.approx(0.0)
    assert final[2:] == pytest.approx(stab[2:])
    ident = falsify.margins(res, T, "identification")
    assert ident[0] == pytest.approx(2.0) and ident[1] == pytest.approx(math.log10(1e-2 / 5e-2))
    assert ident[3] < ident[2] < falsify.DIVERGED_ID + 1e-12 < ident[1]


def test_ball_point_keeps_the_inside_and_projects_the_outside_onto_the_sphere():
    rng = np.random.default_rng(1)
    u = rng.uniform(-1, 1, size=(2000, 6))
    x = falsify.ball_point(u, 0.7)
    r = np.linalg.norm(u, axis=1)
    assert np.all(np.linalg.norm(x, axis=1) <= 0.7 + 1e-12)
    assert np.allclose(x[r <= 1], 0.7 * u[r <= 1])
    assert np.allclose(np.linalg.norm(x[r > 1], axis=1), 0.7)


@pytest.mark.parametrize("seed", range(5))
def test_a_wind_from_any_parameters_lies_in_V(seed):
    rng = np.random.default_rng(seed)
    v0, w0, M = 0.6, 0.6, 4
    w = falsify.wind_in_V(rng.uniform(0, 1, 6 * M), v0, w0, omega_max=20.0)
    t = np.linspace(0, 60, 200001)
    wt = w(t)
    # v in closed form: w = sum A sin(Om t + ph) with A = c Om, ph = phi + pi/2, so v = sum c sin(Om t + phi)
    c = np.where(w.omega > 0, w.amplitude / np.where(w.omega > 0, w.omega, 1), 0.0)
    vt = np.sum(c[None] * np.sin(w.omega[None] * t[:, None, None] + w.phase[None] - np.pi / 2), axis=2)
    assert np.all(w.offset == 0)  # a constant part would make v grow without bound
    assert np.abs(vt).max() <= v0 + 1e-12 and np.abs(wt).max() <= w0 + 1e-12
    assert np.allclose(np.gradient(vt, t, axis=0)[100:-100], wt[100:-100], atol=1e-4)  # w = dv/dt


def test_V_bounds_w_but_not_its_rate():
    # one mode at frequency Om, with the largest amplitude V allows: |v| = w0/Om <= v0, |w| = w0, |dw/dt| = w0 Om
    for Om in (1.0, 10.0, 100.0):
        p = np.zeros(6)
        p[0] = p[3] = 1.0  # a = 1 on both axes
        p[1] = p[4] = Om / 100.0  # omega_max 100
        w = falsify.wind_in_V(p, 0.6, 0.6, omega_max=100.0)
        t = np.linspace(0, 2 * np.pi / Om, 20001)
        rate = np.abs(np.gradient(w(t)[:, 0], t)).max()
        assert rate == pytest.approx(0.6 * Om, rel=1e-3)


def _diverges_single(r, d, wind=STRONG, model=None, K=None):
    try:
        simulate(paper_model() if model is None else model, T=2 * T, dt=DT, x0=r * d, wind=wind, K=K, record_every=1000)
    except SimulationDiverged:
        return True
    return False


def test_failure_radius_agrees_with_a_bisection_by_single_simulate_runs():
    dirs = np.array([[1.0, 0, 0, 0, 0, 0], [0, 0, 0, 0, 1.0, 0]])
    r = falsify.failure_radius(paper_model(), dirs, wind=STRONG, T=T, dt=DT, r_max=1.5, rtol=1e-4)
    assert np.isfinite(r[0]), r
    lo, hi = 0.0, 1.5
    assert _diverges_single(hi, dirs[0]) and not _diverges_single(1e-3, dirs[0])
    while hi - lo > 1e-5:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if _diverges_single(mid, dirs[0]) else (mid, hi)
    assert abs(r[0] - hi) <= 1e-4 * hi + 1e-5
    if np.isinf(r[1]):
        assert not _diverges_single(1.5, dirs[1])


def test_structure_directions_go_round_each_channel_plane_of_A():
    d = falsify.structure_directions(paper_model())
    assert d.shape == (36, 6) and np.allclose(np.linalg.norm(d, axis=1), 1.0)
    support = [frozenset(np.flatnonzero(np.abs(row) > 1e-12) // 2) for row in d]
    assert all(len(s) == 1 for s in support)  # each in one (position, rate) plane: (x1, x2), (x3, x4), (x5, x6)
    for c in range(3):
        plane = d[12 * c:12 * (c + 1), 2 * c:2 * c + 2]
        angles = np.sort(np.mod(np.arctan2(plane[:, 1], plane[:, 0]), 2 * np.pi))
        assert np.allclose(np.diff(angles), np.pi / 6)  # evenly round the circle
    axes = np.vstack([np.eye(6), -np.eye(6)])
    assert all(np.min(np.linalg.norm(d - a, axis=1)) < 1e-12 for a in axes)
    # a block of one state or of three gets its axes, both signs
    A = np.zeros((6, 6))
    A[0, 1] = A[1, 2] = 1.0
    A[4, 5] = 2.0
    m = dataclasses.replace(paper_model(), A=A)
    d = falsify.structure_directions(m, n_angles=4)
    assert d.shape == (6 + 2 + 4, 6)
    assert np.array_equal(d[:6], np.vstack([np.eye(6)[:3], -np.eye(6)[:3]]))
    with pytest.raises(ValueError, match="n_angles must be a multiple of 4"):
        falsify.structure_directions(paper_model(), n_angles=6)


def test_the_first_population_holds_the_structure_and_fails_where_a_bisection_says_it_does():
    """r(d) along the structure's directions, by bisection, against the search's first population."""
    m, mu = paper_model(), 0.95
    r = falsify.failure_radius(m, falsify.structure_directions(m), wind=MILD, T=T, dt=DT, r_max=1.5, rtol=1e-3)
    assert np.isfinite(r).any() and np.nanmin(r) < mu * (1 - 1e-3)
    s = falsify.worst_initial_condition(m, mu, wind=MILD, T=T, dt=DT, budget=64, popsize=16, seed=0,
                                        stop_at_counterexample=True)
    # counted run by run: the first of the 36 structure directions whose failure radius is below mu
    assert not np.any(np.abs(r / mu - 1) < 2e-3)  # no direction too near mu for the bisection to tell
    assert s.runs_to_counterexample == 1 + int(np.flatnonzero(r < mu)[0]) <= 36
    assert s.counterexample and np.linalg.norm(s.x0) == pytest.approx(mu)
    assert falsify.failure_radius(m, s.x0[None] / mu, wind=MILD, T=T, dt=DT, r_max=1.5, rtol=1e-3)[0] <= mu * 1.001


def test_the_first_counterexample_is_counted_run_by_run_in_the_order_drawn():
    from stewart.falsify.harness import Budget

    b = Budget(100, False, "count")
    res = SimpleNamespace(diverged=np.zeros(4, bool), t_diverged=np.full(4, np.nan))
    b.take(np.array([3.0, 2.0, 1.0, 0.5]), np.zeros((4, 6)), res)
    assert b.first is None
    b.take(np.array([1.0, 2.0, -1.0, -3.0]), np.zeros((4, 6)), res)  # the 7th run is the first to fail
    assert b.first == 7 and b.runs == 8
    b.take(np.array([-5.0] * 4), np.zeros((4, 6)), res)
    assert b.first == 7


def test_worst_initial_condition_returns_a_counterexample_that_diverges_on_its_own_and_at_half_dt():
    s = falsify.worst_initial_condition(paper_model(), 1.2, wind=STRONG, T=T, dt=DT, budget=48, popsize=4, seed=3,
                                        seeds=np.empty((0, 6)))
    assert 24 + 4 <= s.runs <= 48 and len(s.history) == 1 + (s.runs - 24) // 4 and np.all(np.diff(s.history) <= 0)
    assert np.linalg.norm(s.x0) <= 1.2 + 1e-12
    assert s.counterexample and s.diverged and 0 < s.runs_to_counterexample <= 48
    for dt in (DT, DT / 2):
        with pytest.raises(SimulationDiverged):
            simulate(paper_model(), T=2 * T, dt=dt, x0=s.x0, wind=STRONG, record_every=1000)
    again = falsify.recheck(s, nonlinear=False)  # the search keeps its set-up: its model and wind
    assert again.alone.margin == pytest.approx(s.margin) and again.alone.fails
    assert set(again.verdicts()) == {"alone", "half_dt", "implicit"} and again.nonlinear is None


def test_worst_wind_finds_its_wind_in_V_and_the_margin_is_that_of_a_rerun():
    from stewart.ensemble import simulate_ensemble

    s = falsify.worst_wind(paper_model(), 0.0, v0=0.6, w0=0.6, n_modes=1, claim="identification", T=T, dt=DT,
                           budget=80, popsize=2, seed=0)
    assert s.wind is not None and np.all(s.wind.offset == 0) and np.all(s.x0 == 0)
    res = simulate_ensemble(paper_model(), s.x0[None], T=2 * T, dt=DT, wind=s.wind, window=(T / 2, T))
    assert falsify.margins(res, T, "identification")[0] == pytest.approx(s.margin)


def test_bad_arguments_are_refused_by_name_before_any_work():
    m = paper_model()
    with pytest.raises(ValueError, match=r"budget must allow the first population and one generation, at least 64 "
                                         r"runs \(48 in the first population"):
        falsify.worst_initial_condition(m, 0.5, budget=60)
    with pytest.raises(ValueError, match="seeds must have shape"):
        falsify.worst_initial_condition(m, 0.5, seeds=np.ones((3, 5)))
    with pytest.raises(ValueError, match="mu must be a finite number > 0"):
        falsify.worst_initial_condition(m, -1.0)
    with pytest.raises(ValueError, match="claim must be one of"):
        falsify.worst_initial_condition(m, 0.5, claim="stability")
    with pytest.raises(TypeError, match="model must be a LinearModel"):
        falsify.failure_radius("paper", [[1, 0, 0, 0, 0, 0]])
    with pytest.raises(ValueError, match="non-zero direction"):
        falsify.failure_radius(m, np.zeros((1, 6)))
    with pytest.raises(ValueError, match=r"rtol must be in \(0, 1\)"):
        falsify.failure_radius(m, [[1, 0, 0, 0, 0, 0]], rtol=0)
    with pytest.raises(ValueError, match="budget must allow"):
        falsify.worst_wind(m, 0.5, budget=10)


def test_longer_horizon_reruns_the_survivors_closest_to_failing_and_counts_late_divergences():
    from stewart.ensemble import simulate_ensemble

    wind = SinusoidalWind.paper().scaled(4.0)  # some runs fail by 2T, some of the survivors by 4T
    b = falsify.basin(paper_model(), 1.0, 40, wind=wind, T=T, dt=DT, seed=1)
    assert b.x0.shape == (40, 6) and b.margin.shape == (40,) and b.n_failed == int((b.margin < 0).sum())
    h = falsify.longer_horizon(b, n=5, factor=4.0)  # the basin's own set-up, its wind among it
    alive = np.flatnonzero(b.margin >= 0)
    pick = alive[np.argsort(b.margin[alive])[:5]]
    direct = simulate_ensemble(paper_model(), b.x0[pick], T=4 * T, dt=DT, wind=wind).diverged
    assert 0 < b.n_failed < 35 and 0 < direct.sum()
    assert h.rerun == 5 and h.horizon == 4 * T and h.newly_diverged == int(direct.sum())
    td = b.t_diverged[b.margin < 0]
    if td.size:
        assert h.latest_divergence == pytest.approx(td.max()) and h.diverged_after_T == int((td > T).sum())
    with pytest.raises(ValueError, match="factor"):
        falsify.longer_horizon(b, factor=1.5)
    with pytest.raises(TypeError, match="result must be a Basin"):
        falsify.longer_horizon(object())


def test_largest_safe_radius_stays_below_a_known_failure_radius():
    e1 = np.eye(6)[0]
    r1 = falsify.failure_radius(paper_model(), e1[None], wind=STRONG, T=T, dt=DT, rtol=1e-3)[0]
    assert np.isfinite(r1)
    safe = falsify.largest_safe_radius(paper_model(), 1.05 * r1, wind=STRONG, T=T, dt=DT, budget=120,
                                       n_samples=20, seed=0, shrink=0.9, max_rounds=12)
    # the search is seeded with the channels' planes, +x1 among them: at 0.9 * 1.05 r1 < r1 it still finds
    # directions that fail (channel 1's plane at 150 degrees fails nearer the origin than +x1 does)
    assert safe.rounds[0]["found"] is not None and len(safe.rounds) >= 2
    assert safe.mu <= r1 and safe.margin >= 0 and safe.rounds[-1]["found"] is None
    assert not _diverges_single(safe.mu, e1)
    structure = falsify.structure_directions(paper_model())
    r = falsify.failure_radius(paper_model(), structure, wind=STRONG, T=T, dt=DT, rtol=1e-3)
    assert np.nanmin(r) < r1 and safe.mu < np.nanmin(r)  # below the bisected radius of every direction it was seeded with


def test_a_margin_slice_holds_its_point_and_its_sign_change_brackets_the_failure_radius():
    e1, e2 = np.eye(6)[0], np.eye(6)[4]
    sl = falsify.margin_slice(paper_model(), 2.0 * e1, 0.3 * e1 + 0.5 * e2, extent=1.5, n=7, wind=STRONG, T=T, dt=DT)
    assert np.allclose(sl.d1, e1) and np.allclose(sl.d2, e2) and sl.margin.shape == (7, 7)
    r1 = falsify.failure_radius(paper_model(), e1[None], wind=STRONG, T=T, dt=DT, r_max=1.5, rtol=1e-4)[0]
    row = sl.margin[3]  # b = 0: the d1 axis itself
    a = sl.a
    inside = (a >= 0) & (a < r1)
    assert np.all(row[inside] >= 0) and np.all(row[(a >= 0) & (a > r1)] < 0)
    with pytest.raises(ValueError, match="parallel"):
        falsify.margin_slice(paper_model(), e1, 2 * e1, n=2, T=T, dt=DT)


def test_perturbation_rate_of_a_single_sine_is_its_amplitude_times_its_frequency():
    wind = SinusoidalWind(offset=np.zeros(2), amplitude=[[0.0], [0.3]], omega=[[1.0], [2.5]], phase=[[0.0], [0.0]])
    s = falsify.Search(claim="identification", x0=np.zeros(6), margin=1.0, diverged=False, t_diverged=math.nan,
                       runs=1, history=[1.0], runs_to_counterexample=None, seconds=0.0, wind=wind,
                       settings=dict(T=T, dt=DT, compensate=True),
                       setup=falsify.ClaimSetup(paper_model(), T=T, dt=DT, claim="identification"))
    rate = falsify.perturbation_rate(s)
    assert rate.wdot[0] == 0.0 and rate.wdot[1] == pytest.approx(0.3 * 2.5, rel=1e-3)
    # from x0 = 0 the state stays small: dg2/dtau is the w_y term's, Gw[3, 1] dw_y/dtau, to a few per cent
    assert rate.gdot[1] == pytest.approx(abs(paper_model().Gw[3, 1]) * 0.75, rel=0.05)


def test_a_search_cut_short_keeps_its_best_so_far(monkeypatch):
    real, calls = falsify.setup.simulate_ensemble, []

    def ctrl_c_on_the_third_population(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(*args, **kwargs)
    monkeypatch.setattr(falsify.setup, "simulate_ensemble", ctrl_c_on_the_third_population)
    s = falsify.worst_initial_condition(paper_model(), 1.2, wind=STRONG, T=T, dt=DT, budget=96, popsize=2, seed=3)
    assert s.interrupted and s.runs == 48 + 2 and len(s.history) == 2  # the first population (36 + 12), one generation
    assert s.margin == min(s.history) and np.linalg.norm(s.x0) <= 1.2 + 1e-12
    monkeypatch.setattr(falsify.setup, "simulate_ensemble", lambda *a, **k: (_ for _ in ()).throw(KeyboardInterrupt))
    with pytest.raises(KeyboardInterrupt, match="before its first population"):
        falsify.worst_initial_condition(paper_model(), 1.2, wind=STRONG, T=T, dt=DT, budget=96, popsize=2)


# --- the smallest failure radius ----------------------------------------------------------------------------
def test_the_peak_margin_descends_along_a_ray_to_zero_at_the_failure_radius_and_meets_the_failing_side():
    from stewart.ensemble import simulate_ensemble

    wind = MILD  # along e1 its runs fail late, near 2T: the boundary is the horizon's
    e1 = np.eye(6)[0]
    r1 = falsify.failure_radius(paper_model(), e1[None], wind=wind, T=T, dt=DT, rtol=1e-5, r_max=3.0)[0]
    radii = r1 * np.r_[np.linspace(0.3, 0.98, 12), 1 - 1e-3, 1 + 1e-3]
    res = simulate_ensemble(paper_model(), radii[:, None] * e1, T=2 * T, dt=DT, wind=wind, window=(T / 2, T))
    m = falsify.margins(res, T)
    assert not res.diverged[:-1].any() and res.diverged[-1]
    assert np.all(np.diff(m[:-1]) < 0)  # the survivors, ordered by how near they came to the bound
    assert 0 < m[-2] < 0.01 and -0.01 < m[-1] < 0  # both sides of the boundary meet at 0


def test_smallest_failure_radius_is_confirmed_by_single_runs_and_beats_a_dense_scan_of_a_plane():
    m = paper_model()
    found = falsify.smallest_failure_radius(m, wind=MILD, T=T, dt=DT, budget=1500, seed=1, r_max=2.0)
    d, r = found.direction, found.radius
    assert np.linalg.norm(d) == pytest.approx(1.0) and found.runs >= 1000 and found.history
    assert _diverges_single(r * (1 + falsify.CHECK_RTOL), d, MILD)
    assert not _diverges_single(r * (1 - falsify.CHECK_RTOL), d, MILD)
    assert found.checked["above"] < 0 <= found.checked["below"] and found.bracket[1] == r
    # an independent answer on the (x1, x2) plane: the failure radius every 2 degrees, the least of them
    th = np.linspace(0, 2 * np.pi, 180, endpoint=False)
    plane = np.zeros((180, 6))
    plane[:, 0], plane[:, 1] = np.cos(th), np.sin(th)
    scan = falsify.failure_radius(m, plane, wind=MILD, T=T, dt=DT, r_max=2.0, rtol=1e-4)
    assert np.isfinite(scan.min()) and r <= scan.min() * (1 + 1e-3)  # the search, over all 6 axes, finds no worse
    assert [h[1] for h in found.history] == sorted((h[1] for h in found.history), reverse=True)


def test_a_wind_searched_in_V_is_in_V_and_fails_on_its_own():
    m = paper_model()
    # V four times the paper's bounds: at T = 5 its winds break the loop from a small radius
    found = falsify.smallest_failure_radius(m, wind="V", T=T, dt=DT, budget=600, seed=0, n_modes=2, r_max=2.0,
                                            v0=2.4, w0=2.4)
    w = found.wind
    assert isinstance(w, SinusoidalWind) and np.all(w.offset == 0) and w.amplitude.shape == (2, 2)
    t = np.linspace(0, 2 * T, 20001)
    assert np.abs(w(t)).max() <= 2.4 + 1e-12
    assert np.isfinite(found.radius) and found.checked["above"] < 0 <= found.checked["below"]
    assert _diverges_single(found.radius * (1 + falsify.CHECK_RTOL), found.direction, w)
    assert not _diverges_single(found.radius * (1 - falsify.CHECK_RTOL), found.direction, w)
    with pytest.raises(ValueError, match="wind must be None, a SinusoidalWind or 'V'"):
        falsify.smallest_failure_radius(m, wind="W", T=T, dt=DT)


def _settling(t_second, t_third, diverged, t_div, peak, metrics="all"):
    """A hand-made ensemble result with each run's convergence times (N, 3) per observer."""
    res = _res(diverged, t_div, [[0.0] * 6] * len(diverged), [[0.0] * 3] * len(diverged), peak=peak)
    res.metrics = {"second": SimpleNamespace(convergence_t=np.array(t_second, float)),
                   "third": SimpleNamespace(convergence_t=np.array(t_third, float))}
    res.settings = {"metrics": metrics}
    return res


def test_the_settle_margin_is_the_peak_scaled_by_the_time_left_after_the_last_observer_settles():
    B = math.log10(BLOWUP)
    res = _settling([[1.0, 2.0, 0.5], [1.0, 1.0, 1.0], [np.nan, 1.0, 1.0], [np.nan] * 3],
                    [[3.0, 0.5, 0.5], [9.0, 1.0, 1.0], [1.0, 1.0, 1.0], [np.nan] * 3],
                    [False, False, False, True], [np.nan, np.nan, np.nan, 0.25 * 2 * T], [2.0, 10.0, 2.0, np.inf])
    m = falsify.margins(res, T, "stabilization", kind="settle")
    assert m[0] == pytest.approx((1 - 3.0 / (2 * T)) * math.log10(BLOWUP / 2.0) / B)  # the latest of six times: 3
    assert m[1] == pytest.approx((1 - 9.0 / (2 * T)) * math.log10(BLOWUP / 10.0) / B)
    assert m[2] == pytest.approx(np.nextafter(0.0, 1.0))  # one observer never settled: the least survivor's margin
    assert m[3] == pytest.approx(-0.75)  # a diverged run's margin is the peak kind's
    assert np.all(m[:3] > 0) and 0 < m[1] < m[0] <= 1  # later settling, larger peak: nearer to failing
    with pytest.raises(ValueError, match="metrics='all'"):
        falsify.margins(_settling([[1.0] * 3], [[1.0] * 3], [False], [np.nan], [1.0], metrics="peak"), T, kind="settle")


def test_the_settle_margin_of_a_real_run_reads_the_convergence_times_of_simulate():
    from stewart.control import corrected_gains
    from stewart.metrics import observer_report
    from stewart.model import derived_model
    D, K = derived_model(), corrected_gains()
    setup = falsify.ClaimSetup(D, K=K, T=T, dt=DT, margin="settle")
    x0 = np.array([0.2, 0.0, 0.15, 0.0, 0.1, 0.0])
    res = setup.runs(x0[None])
    assert "metrics" not in res.settings  # the runs track every metric (their settings name only a subset)
    tr = simulate(D, T=2 * T, dt=DT, x0=x0, K=K, wind=setup.wind, compensate=setup.compensate, record_every=1)
    rep = observer_report(tr, 1e-2, (T / 2, T))  # simulate_ensemble's default tolerance
    t_s = max(float(np.nanmax(np.where(np.isnan(rep[o].convergence_t), 2 * T, rep[o].convergence_t)))
              for o in ("second", "third"))
    assert 0 < t_s < 2 * T
    peak = float(res.peak[0])
    want = (1 - t_s / (2 * T)) * min(1.0, math.log10(BLOWUP / peak) / math.log10(BLOWUP))  # a peak below 1: 1
    assert setup.score(res)[0] == pytest.approx(want, abs=DT / (2 * T) + 1e-12)


def test_the_settle_margin_is_refused_where_it_reads_nothing():
    with pytest.raises(ValueError, match="margin 'settle' ranks the runs of the stabilization claim"):
        falsify.ClaimSetup(paper_model(), claim="identification", margin="settle")
    with pytest.raises(ValueError, match="margin"):
        falsify.ClaimSetup(paper_model(), margin="final")
    traj = simulate(paper_model(), T=1.0, dt=DT, x0=np.zeros(6), record_every=1)
    with pytest.raises(ValueError, match="kind 'settle' reads an ensemble"):
        falsify.margins(traj, T, kind="settle")


def test_the_planes_where_both_wind_axes_drive_one_equation_are_read_off_the_model():
    from stewart.model import derived_model
    from stewart.falsify.searches import _two_axis_planes
    assert _two_axis_planes(paper_model()) == []  # eq. (31): each wind axis drives its own channel
    # the derived alpha'' = -5.196 (w_x x1 + w_y x3) and beta'' = 2.309 (w_x x3 - w_y x1): both in (x1, x3)
    assert _two_axis_planes(derived_model()) == [(0, 2)]


def test_a_wind_searched_on_the_derived_model_has_a_frequency_per_axis_and_fails_on_its_own():
    from stewart.control import corrected_gains
    from stewart.model import derived_model
    D, K = derived_model(), corrected_gains()
    setup = falsify.ClaimSetup(D, K=K, T=T, dt=DT, margin="settle")
    found = falsify.smallest_failure_radius(setup, wind="V", budget=600, seed=0, n_modes=1, r_max=2.0, v0=2.4, w0=2.4)
    w = found.wind
    assert isinstance(w, SinusoidalWind) and np.abs(w(np.linspace(0, 2 * T, 20001))).max() <= 2.4 + 1e-12
    assert found.settings["margin"] == "settle" and found.checked["above"] < 0 <= found.checked["below"]
    r, d = found.radius, found.direction
    assert _diverges_single(r * (1 + falsify.CHECK_RTOL), d, w, D, K)
    assert not _diverges_single(r * (1 - falsify.CHECK_RTOL), d, w, D, K)


def test_a_knife_edge_is_passed_over_for_the_best_confirmed_failure_radius():
    from stewart.falsify.searches import _RadiusSearch

    class Island(_RadiusSearch):
        """Every ray fails on [0.5, 0.5004] (thinner than the check's 1e-3) and from 0.7 on."""

        def margins(self, space, Z, radii, record=True):
            r = np.asarray(radii, float)
            return np.where(((r >= 0.5) & (r <= 0.5004)) | (r >= 0.7), -1.0, 1.0)

    def search():
        return Island(falsify.ClaimSetup(paper_model(), T=T, dt=DT), False, budget=100, seed=0, progress=False,
                      r_max=1.5, rtol=1e-4, popsize=16, v0=0.6, w0=0.6, n_modes=1, omega_max=20.0, extra=None)

    s = search()
    d = np.eye(6)
    s.found = [("directions", d[0], (0.69, 0.71)), ("directions", d[1], (0.499, 0.501))]  # in the order found
    bracket, checked, edges = s.final_bracket()
    assert bracket[1] == pytest.approx(0.7, rel=1e-4) and checked["above"] < 0 <= checked["below"]
    assert edges == pytest.approx((0.5,), rel=1e-4) and np.array_equal(s.z, d[0])
    s = search()
    s.found = [("directions", d[1], (0.499, 0.501))]  # nothing confirmed: the best, as it stands
    bracket, checked, edges = s.final_bracket()
    assert bracket[1] == pytest.approx(0.5, rel=1e-4) and checked["above"] > 0 and edges is None
