"""Evidence beyond a search: the basin, the largest safe radius, slices and profiles of the margin, rechecks."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from .. import _validate as check
from .. import metrics
from ..control import optimize_gains
from ..ensemble import sample_ball
from ..model import LinearModel, derived_model
from ..records import Record
from ..simulation import SimulationDiverged, simulate, simulate_nonlinear, whole_steps
from .claims import CLAIMS, _check_model, _check_run, _check_wind, _claim_runs, margins
from .harness import Search, _population
from .searches import worst_initial_condition


@dataclass(frozen=True)
class Basin(Record):
    """Failing fraction of uniform samples of the ball (:func:`basin`).

    Attributes
    ----------
    n, n_failed : int
    fraction : float
    ci : (float, float)
        95 % Clopper-Pearson interval of the failing probability.
    failing_x0 : ndarray (k, 6)
        Up to 200 failing samples.
    settings : dict
    x0 : ndarray (n, 6)
        Every sample.
    margin : ndarray (n,)
        Every sample's margin.
    t_diverged : ndarray (n,)
        When each sample diverged (NaN: it did not).
    """

    n: int
    n_failed: int
    fraction: float
    ci: tuple
    failing_x0: np.ndarray = field(repr=False)
    settings: dict = field(default_factory=dict)
    x0: np.ndarray = field(default=None, repr=False)
    margin: np.ndarray = field(default=None, repr=False)
    t_diverged: np.ndarray = field(default=None, repr=False)

    def as_dict(self) -> dict:
        """Its numbers as plain values, what a results file holds (wall times aside: build/timings/).

        Returns
        -------
        dict
            Lists, numbers and strings only.
        """
        return {"n": self.n, "n_failed": self.n_failed, "fraction": self.fraction, "ci": list(self.ci),
                "settings": self.settings}


def basin(model: LinearModel, mu: float, n: int, *, wind=None, T: float = 35.0, dt: float = 1e-4,
          compensate: bool = True, claim: str = "stabilization", seed: int = 0, executor=None) -> Basin:
    """The fraction of x0 uniform in |x0| <= mu whose run fails ``claim`` (margin < 0), with its interval.

    Parameters
    ----------
    model : LinearModel
        The plant, observers' and controller's model.
    mu : float
        The ball's radius.
    n : int
        Samples (:func:`stewart.ensemble.sample_ball` with ``seed``).
    wind : None or SinusoidalWind
        Section VI's wind by default.
    T : float
        The claim's horizon; each run goes to 2T.
    dt : float
        The step.
    compensate : bool
        The compensated control u = u0 + u1 (True) or the nominal control u0 only.
    claim : {"stabilization", "identification"}
        The claim judged.
    seed : int
        Seed of the samples.
    executor : concurrent.futures.Executor, optional
        Runs the ensembles there (:func:`~stewart.ensemble.simulate_ensemble`).

    Returns
    -------
    Basin
        The failing fraction, its interval, every sample and its margin.
    """
    from scipy.stats import binomtest

    model, T, dt, compensate = _check_run(model, T, dt, compensate, wind)
    mu, n = check.positive("mu", mu), check.integer("n", n, minimum=1)
    claim, seed = check.choice("claim", claim, CLAIMS), check.integer("seed", seed, minimum=0)
    x0 = sample_ball(mu, n, seed=seed)
    res = _claim_runs(model, x0, wind, T, dt, compensate, executor=check.executor("executor", executor))
    m = margins(res, T, claim)
    fail = m < 0
    k = int(fail.sum())
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="exact")
    return Basin(n=n, n_failed=k, fraction=k / n, ci=(float(ci.low), float(ci.high)), failing_x0=x0[fail][:200],
                 settings=dict(mu=mu, T=T, dt=dt, compensate=compensate, claim=claim, seed=seed),
                 x0=x0, margin=m, t_diverged=res.t_diverged)


def longer_horizon(model: LinearModel, result: Basin, *, n: int = 200, factor: float = 3.0, wind=None,
                   executor=None) -> dict:
    """Whether 2T is long enough: the ``n`` surviving samples closest to failing, rerun to ``factor`` T.

    A run counted as stable at 2T that diverges later would be a failure the basin missed; the
    samples with the smallest positive margins are the ones that would.

    Parameters
    ----------
    model : LinearModel
        The plant, observers' and controller's model.
    result : Basin
        A stabilization basin (:func:`basin`).
    n : int
        Samples to rerun.
    factor : float
        The longer horizon, in units of T (> 2).
    wind : None or SinusoidalWind
        The basin's wind.
    executor : concurrent.futures.Executor, optional
        Runs the ensemble there.

    Returns
    -------
    dict
        ``rerun``, ``horizon``, ``newly_diverged`` (of the rerun), ``latest_divergence`` (of the
        basin's own failures, normalized time), ``diverged_after_T`` (how many of them failed
        after the claim's horizon T: the ones a run to T alone would have missed).
    """
    _check_model(model)
    if not isinstance(result, Basin) or result.margin is None:
        raise TypeError(f"result must be a Basin from falsify.basin, got {type(result).__name__}")
    n = check.integer("n", n, minimum=1)
    factor = check.in_range("factor", factor, 2.0, math.inf)
    _check_wind(wind)
    s = result.settings
    T = s["T"]
    whole_steps(factor * T, s["dt"], name="factor T")
    alive = np.flatnonzero(result.margin >= 0)
    pick = alive[np.argsort(result.margin[alive])[:n]]
    res = _claim_runs(model, result.x0[pick], wind, T, s["dt"], s["compensate"], horizon=factor,
                      executor=check.executor("executor", executor))
    td = result.t_diverged[np.isfinite(result.t_diverged)]
    return {"rerun": int(pick.size), "horizon": factor * T, "newly_diverged": int(res.diverged.sum()),
            "latest_divergence": float(td.max()) if td.size else math.nan,
            "diverged_after_T": int((td > T).sum())}


@dataclass(frozen=True)
class SafeRadius(Record):
    """The largest radius in which no failure was found, and the evidence (:func:`largest_safe_radius`).

    Attributes
    ----------
    mu : float
        No search and no sample found a failure in |x0| <= mu.
    runs : int
        Simulations spent at the final ``mu`` (search and samples).
    searches, samples : int
        Worst-case searches run and uniform samples drawn at the final ``mu``.
    margin : float
        The smallest margin found at ``mu`` (positive).
    rounds : list of dict
        Each radius tried: ``mu``, ``found`` (the failing |x0| found, or None), ``runs``.
    settings : dict
    """

    mu: float
    runs: int
    searches: int
    samples: int
    margin: float
    rounds: list
    settings: dict = field(default_factory=dict)


def largest_safe_radius(model: LinearModel, upper: float, *, wind=None, T: float = 35.0, dt: float = 1e-4,
                        compensate: bool = True, budget: int = 1200, n_samples: int = 2000, seed: int = 0,
                        shrink: float = 0.99, max_rounds: int = 6, executor=None) -> SafeRadius:
    """Shrink a radius until neither a worst-case search nor uniform samples find a failure in it.

    Starting at ``shrink * upper`` (``upper``: a failure radius), each round searches the ball
    (:func:`worst_initial_condition`) and samples it (:func:`basin`); a failure at |x0| = r sets the
    next radius to ``shrink * r``. An upper bound on the largest safe radius is any failing |x0|;
    what is returned is a radius with the evidence that nothing failed in it, not a proof.

    Parameters
    ----------
    model : LinearModel
        The plant, observers' and controller's model.
    upper : float
        A radius known to fail (e.g. the smallest failure radius).
    wind : None or SinusoidalWind
        Section VI's wind by default.
    T : float
        The claim's horizon; each run goes to 2T.
    dt : float
        The step.
    compensate : bool
        The compensated control u = u0 + u1 (True) or the nominal control u0 only.
    budget : int
        Simulations of each search.
    n_samples : int
        Uniform samples of each round.
    seed : int
        Seed of the first round's search and samples (round r uses seed + r).
    shrink : float
        In (0, 1).
    max_rounds : int
        Rounds before giving up.
    executor : concurrent.futures.Executor, optional
        Runs the ensembles there.

    Returns
    -------
    SafeRadius
        The radius and the evidence that nothing failed inside it.

    Raises
    ------
    RuntimeError
        Still failing after ``max_rounds``.
    """
    model, T, dt, compensate = _check_run(model, T, dt, compensate, wind)
    mu = check.positive("upper", upper) * check.in_range("shrink", shrink, 0.0, 1.0)
    budget, n_samples = check.integer("budget", budget, minimum=1), check.integer("n_samples", n_samples, minimum=1)
    seed, max_rounds = check.integer("seed", seed, minimum=0), check.integer("max_rounds", max_rounds, minimum=1)
    _population(budget, 6, 16)
    rounds = []
    for r in range(max_rounds):
        found = worst_initial_condition(model, mu, wind=wind, T=T, dt=dt, compensate=compensate, budget=budget,
                                        seed=seed + r, executor=executor)
        fail = float(np.linalg.norm(found.x0)) if found.counterexample else None
        spent = found.runs
        margin = found.margin
        if fail is None:
            b = basin(model, mu, n_samples, wind=wind, T=T, dt=dt, compensate=compensate, seed=seed + r,
                      executor=executor)
            spent += b.n
            margin = min(margin, float(b.margin.min()))
            if b.n_failed:
                fail = float(np.linalg.norm(b.x0[b.margin < 0], axis=1).min())
        rounds.append({"mu": mu, "found": fail, "runs": spent})
        if fail is None:
            return SafeRadius(mu=mu, runs=spent, searches=1, samples=n_samples, margin=margin, rounds=rounds,
                              settings=dict(T=T, dt=dt, compensate=compensate, budget=budget, seed=seed))
        mu = shrink * min(fail, mu)
    raise RuntimeError(f"largest_safe_radius: still failing after max_rounds = {max_rounds} rounds ({rounds})")


@dataclass(frozen=True)
class Slice(Record):
    """Margins on a plane of initial conditions x0 = a d1 + b d2 (:func:`margin_slice`).

    Attributes
    ----------
    a, b : ndarray (n,)
        The coordinates along ``d1`` and ``d2``.
    margin : ndarray (n, n)
        ``margin[i, j]`` at (a[j], b[i]) (:func:`margins`, ``kind="peak"``).
    d1, d2 : ndarray (6,)
        Orthonormal directions.
    settings : dict
        What the slice was run with.
    margin_final : ndarray (n, n)
        The same runs' final-state margin (``kind="final"``), for comparison.
    """

    a: np.ndarray
    b: np.ndarray
    margin: np.ndarray = field(repr=False)
    d1: np.ndarray
    d2: np.ndarray
    settings: dict = field(default_factory=dict)
    margin_final: np.ndarray = field(default=None, repr=False)


def margin_slice(model: LinearModel, d1, through, *, extent: float = 1.2, n: int = 25, wind=None, T: float = 35.0,
                 dt: float = 1e-4, compensate: bool = True, claim: str = "stabilization", executor=None) -> Slice:
    """The margin on the plane through the origin spanned by direction ``d1`` and the point ``through``.

    ``d2`` is ``through`` made orthogonal to ``d1`` (Gram-Schmidt), so the point lies on the plane,
    at (through . d1, through . d2). All n^2 runs are one ensemble.

    Parameters
    ----------
    model : LinearModel
        The plant, observers' and controller's model.
    d1 : array_like (6,)
        The first direction (e.g. the worst one found); normalized here.
    through : array_like (6,)
        A point the plane holds (e.g. the paper's x0), not parallel to ``d1``.
    extent : float
        The square [-extent, extent]^2 of (a, b).
    n : int
        Grid points per side (>= 2).
    wind : None or SinusoidalWind
        Section VI's wind by default.
    T : float
        The claim's horizon; each run goes to 2T.
    dt : float
        The step.
    compensate : bool
        The compensated control u = u0 + u1 (True) or the nominal control u0 only.
    claim : {"stabilization", "identification"}
        The claim judged.

    executor : concurrent.futures.Executor, optional
        Runs the ensemble there.

    Returns
    -------
    Slice
        Both margins of the n x n runs.
    """
    model, T, dt, compensate = _check_run(model, T, dt, compensate, wind)
    d1 = check.array("d1", d1, (6,))
    p = check.array("through", through, (6,))
    if np.linalg.norm(d1) == 0:
        raise ValueError("d1 must be a non-zero direction")
    d1 = d1 / np.linalg.norm(d1)
    d2 = p - (p @ d1) * d1
    if np.linalg.norm(d2) <= 1e-12 * max(np.linalg.norm(p), 1.0):
        raise ValueError("through must not be parallel to d1 (it spans no plane with it)")
    d2 /= np.linalg.norm(d2)
    extent, n = check.positive("extent", extent), check.integer("n", n, minimum=2)
    claim = check.choice("claim", claim, CLAIMS)
    executor = check.executor("executor", executor)
    a = b = np.linspace(-extent, extent, n)
    A, Bg = np.meshgrid(a, b)
    x0s = A.reshape(-1, 1) * d1 + Bg.reshape(-1, 1) * d2
    res = _claim_runs(model, x0s, wind, T, dt, compensate, executor=executor)
    return Slice(a=a, b=b, margin=margins(res, T, claim).reshape(n, n), d1=d1, d2=d2,
                 settings=dict(T=T, dt=dt, compensate=compensate, claim=claim, extent=extent, n=n),
                 margin_final=margins(res, T, claim, kind="final").reshape(n, n))


@dataclass(frozen=True)
class Profile(Record):
    """Both stabilization margins of the runs along one ray of initial conditions (:func:`margin_profile`).

    Attributes
    ----------
    radii : ndarray (n,)
        |x0| of each run.
    margin : ndarray (n,)
        The peak margin (:func:`margins`, ``kind="peak"``).
    margin_final : ndarray (n,)
        The final-state margin (``kind="final"``).
    direction : ndarray (6,)
        The ray's unit direction.
    settings : dict
        What the runs were run with.
    """

    radii: np.ndarray
    margin: np.ndarray
    margin_final: np.ndarray
    direction: np.ndarray
    settings: dict = field(default_factory=dict)


def margin_profile(model: LinearModel, direction, radii, *, wind=None, T: float = 35.0, dt: float = 1e-4,
                   compensate: bool = True, executor=None) -> Profile:
    """Both margins of the runs from r d for each radius r: how each descends toward failure along a ray.

    Parameters
    ----------
    model : LinearModel
        The plant, observers' and controller's model.
    direction : array_like (6,)
        Normalized here.
    radii : array_like (n,)
        Non-negative radii.
    wind : None or SinusoidalWind
        Section VI's wind by default.
    T : float
        The claim's horizon; each run goes to 2T.
    dt : float
        The step.
    compensate : bool
        The compensated control u = u0 + u1 (True) or the nominal control u0 only.
    executor : concurrent.futures.Executor, optional
        Runs the ensemble there.

    Returns
    -------
    Profile
        The margins of one ensemble of runs.
    """
    model, T, dt, compensate = _check_run(model, T, dt, compensate, wind)
    d = check.array("direction", direction, (6,))
    if not np.linalg.norm(d) > 0:
        raise ValueError("direction must be a non-zero vector")
    d = d / np.linalg.norm(d)
    r = check.array("radii", radii, (None,))
    if r.size == 0 or np.any(r < 0):
        raise ValueError(f"radii must be one or more radii >= 0, got {radii!r}")
    res = _claim_runs(model, r[:, None] * d, wind, T, dt, compensate, executor=check.executor("executor", executor))
    return Profile(radii=r, margin=margins(res, T), margin_final=margins(res, T, kind="final"), direction=d,
                   settings=dict(T=T, dt=dt, compensate=compensate))


def perturbation_rate(model: LinearModel, search: Search) -> dict:
    """The largest rates |dg_j/dtau| and |dw/dtau| along a search's worst run, to the claim's horizon T.

    The third-order observer (14) is designed for |dg_j/dtau| <= L; V of eq. (2) bounds w, not
    its rate: this measures what a counterexample's wind asks of the observer.

    Parameters
    ----------
    model : LinearModel
        The plant, observers' and controller's model.
    search : Search
        A search's result: its worst run is rerun.

    Returns
    -------
    dict
        ``gdot`` (3,) per channel and ``wdot`` (2,) per wind axis, finite differences over one step.
    """
    _check_model(model)
    if not isinstance(search, Search):
        raise TypeError(f"search must be a Search, got {type(search).__name__}")
    s = search.settings
    try:
        tr = simulate(model, T=s["T"], dt=s["dt"], x0=search.x0, wind=search.wind, compensate=s["compensate"])
    except SimulationDiverged as exc:
        raise ValueError(f"perturbation_rate: the run diverges before T = {s['T']:g} ({exc}); "
                         "its rates are not defined") from None
    return {"gdot": (np.abs(np.diff(tr.g, axis=0)).max(axis=0) / s["dt"]).tolist(),
            "wdot": (np.abs(np.diff(tr.w, axis=0)).max(axis=0) / s["dt"]).tolist()}


def recheck(model: LinearModel, search: Search, *, nonlinear: bool = True, K_nonlinear=None) -> dict:
    """Rerun a counterexample on its own, at dt/2, with the implicit scheme and on the nonlinear plant.

    A discretization artifact must not pass for a counterexample: each verdict says whether the
    failure (a negative margin) survives.

    Parameters
    ----------
    model : LinearModel
        The model the search ran on.
    search : Search
        A result of one of the searches.
    nonlinear : bool
        Also rerun on the nonlinear constrained plant of notebook 06
        (:func:`stewart.simulation.simulate_nonlinear`, observers and control on the derived model).
    K_nonlinear : array_like (3, 6), optional
        The nonlinear run's gains on the derived model's leg inputs; notebook 06's by default
        (:func:`stewart.control.optimize_gains` over Q-tilde, seed 0, 4 starts).

    Returns
    -------
    dict
        ``{"alone", "half_dt", "implicit"[, "nonlinear"]}`` -> ``{"margin", "fails", "diverged", "t_diverged"}``.
    """
    _check_model(model)
    if not isinstance(search, Search):
        raise TypeError(f"search must be a Search, got {type(search).__name__}")
    nonlinear = check.boolean("nonlinear", nonlinear)
    if K_nonlinear is not None:
        K_nonlinear = check.array("K_nonlinear", K_nonlinear, (3, 6))
    s = search.settings
    T, dt, compensate = s["T"], s["dt"], s["compensate"]
    out = {}
    for name, step, scheme in (("alone", dt, "euler"), ("half_dt", dt / 2, "euler"), ("implicit", dt, "implicit")):
        res = _claim_runs(model, search.x0[None, :], search.wind, T, step, compensate, scheme=scheme)
        out[name] = _verdict(res, T, search.claim)
    if nonlinear:
        out["nonlinear"] = _recheck_nonlinear(search, T, dt, compensate, K_nonlinear)
    return out


def _recheck_nonlinear(search, T, dt, compensate, K) -> dict:

    D = derived_model()
    K = optimize_gains(D, "Q_tilde", seed=0, n_starts=4).K if K is None else check.array("K_nonlinear", K, (3, 6))
    try:
        tr = simulate_nonlinear(D, T=2 * T, dt=dt, x0=search.x0, compensate=compensate, K=K, wind=search.wind,
                                record_every=10)
    except SimulationDiverged as exc:  # a divergence of unknown time counts as the earliest
        t = float(exc.t) if math.isfinite(exc.t) else 0.0
        run = SimpleNamespace(diverged=np.array([True]), t_diverged=np.array([t]), x_final=np.full((1, 6), np.nan),
                              peak=np.array([np.inf]),
                              metrics={"third": SimpleNamespace(identification=np.full((1, 3), np.nan))})
        return dict(_verdict(run, T, search.claim), t_diverged=float(exc.t))
    ident = metrics.observer_report(tr, 1e-2, (T / 2, T))["third"].identification
    peak = max(float(np.max(np.abs(tr.x))), *(float(np.max(np.abs(e.xhat))) for e in tr.estimates.values()))
    run = SimpleNamespace(diverged=np.array([False]), t_diverged=np.array([math.nan]), x_final=tr.x[-1][None],
                          peak=np.array([peak]), metrics={"third": SimpleNamespace(identification=np.asarray(ident)[None])})
    return _verdict(run, T, search.claim)


def _verdict(res, T, claim) -> dict:
    """One run's margin (:func:`margins`) and whether it fails, from an ensemble result or its likeness."""
    m = float(margins(res, T, claim)[0])
    return {"margin": m, "fails": m < 0, "diverged": bool(res.diverged[0]), "t_diverged": float(res.t_diverged[0])}
