"""Evidence beyond a search: the basin, the largest safe radius, slices and profiles of the margin, rechecks.

Each takes a claim set-up (or a model and its keywords), as the searches do; :func:`longer_horizon`,
:func:`perturbation_rate` and :func:`recheck` take a result alone, since every result keeps its set-up.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from .. import _validate as check
from ..control import corrected_gains
from ..ensemble import sample_ball
from ..model import derived_model
from ..records import Record, optional, unsaved
from ..settings import whole_steps
from ..simulation import SimulationDiverged, simulate
from .claims import CLAIMS, margins
from .harness import Search, check_budget
from .searches import FailureRadius, setup_settings, worst_initial_condition
from .setup import ClaimSetup, claim_setup

__all__ = ["Basin", "basin", "LongerHorizon", "longer_horizon", "SafeRadius", "largest_safe_radius", "Slice",
           "margin_slice", "Profile", "margin_profile", "PerturbationRate", "perturbation_rate", "Verdict", "Recheck",
           "recheck"]


@dataclass(frozen=True)
class Basin(Record):
    """Failing fraction of uniform samples of the ball (:func:`basin`): sampling evidence, not a bound.

    Attributes
    ----------
    n, n_failed : int
    fraction : float
    ci : (float, float)
        95 % Clopper-Pearson interval of the failing probability.
    failing_x0 : ndarray (k, 6)
        Up to 200 failing samples (not saved).
    settings : dict
    x0 : ndarray (n, 6)
        Every sample (not saved).
    margin : ndarray (n,)
        Every sample's margin (not saved).
    t_diverged : ndarray (n,)
        When each sample diverged (NaN: it did not; not saved).
    setup : ClaimSetup
        The claim set-up it sampled (not saved).
    others : dict of str to Basin, optional
        The other claims judged on the same runs (``also``), by claim.
    limits : dict of str to int, optional
        With the physical claim: how many failing runs broke each limit first ("diverged": none before
        the run diverged).
    """

    n: int
    n_failed: int
    fraction: float
    ci: tuple
    failing_x0: np.ndarray = unsaved(repr=False)
    settings: dict = field(default_factory=dict)
    x0: np.ndarray = unsaved(default=None, repr=False)
    margin: np.ndarray = unsaved(default=None, repr=False)
    t_diverged: np.ndarray = unsaved(default=None, repr=False)
    setup: ClaimSetup | None = unsaved(default=None, repr=False, compare=False)
    others: dict = optional(default=None)
    limits: dict = optional(default=None)


@claim_setup
def basin(setup: ClaimSetup, mu: float, n: int, *, seed: int = 0, also=()) -> Basin:
    """The fraction of x0 uniform in |x0| <= mu whose run fails the claim (margin < 0), with its interval.

    Parameters
    ----------
    %(claim_setup)s
    mu : float
        The ball's radius.
    n : int
        Samples (:func:`stewart.ensemble.sample_ball` with ``seed``).
    seed : int
        Seed of the samples.
    also : sequence of str
        Other claims judged on the same runs (:attr:`Basin.others`), e.g. ``("physical",)`` beside the
        divergence test on the mechanism.

    Returns
    -------
    Basin
        The failing fraction, its interval, every sample and its margin.
    """
    mu, n = check.positive("mu", mu), check.integer("n", n, minimum=1)
    seed = check.integer("seed", seed, minimum=0)
    also = [check.choice("also", c, CLAIMS) for c in also]
    x0 = sample_ball(mu, n, seed=seed)
    res = setup.runs(x0)
    settings = dict(mu=mu, T=setup.T, dt=setup.dt, compensate=setup.compensate, seed=seed, **setup_settings(setup))
    others = {c: _basin_of(setup.replace(claim=c), x0, res, settings) for c in also}
    return dataclasses.replace(_basin_of(setup, x0, res, settings), others=others or None)


def _basin_of(setup: ClaimSetup, x0, res, settings) -> Basin:
    """The basin of the set-up's claim over the runs ``res`` from the samples ``x0``."""
    from scipy.stats import binomtest

    m = setup.score(res)
    fail = m < 0
    k, n = int(fail.sum()), len(m)
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="exact")
    limits = None
    if setup.claim == "physical":  # which limit each failing run broke first (a divergence before any: "diverged")
        first = [lim if lim else "diverged" for lim, f in zip(res.physical_limit, fail) if f]
        limits = {lim: first.count(lim) for lim in ("tilt", "vertex", "force", "diverged")}
    return Basin(n=n, n_failed=k, fraction=k / n, ci=(float(ci.low), float(ci.high)), failing_x0=x0[fail][:200],
                 settings=dict(settings, claim=setup.claim), x0=x0, margin=m, t_diverged=res.t_diverged, setup=setup,
                 limits=limits)


@dataclass(frozen=True)
class LongerHorizon(Record):
    """Whether 2T is long enough (:func:`longer_horizon`).

    Attributes
    ----------
    rerun : int
        Surviving samples rerun.
    horizon : float
        Their horizon (normalized time).
    newly_diverged : int
        How many of them diverge by then.
    latest_divergence : float
        The basin's own latest failure (normalized time; NaN: none).
    diverged_after_T : int
        How many of the basin's failures came after the claim's horizon T (a run to T alone misses them).
    """

    rerun: int
    horizon: float
    newly_diverged: int
    latest_divergence: float
    diverged_after_T: int


def longer_horizon(result: Basin, *, n: int = 200, factor: float = 3.0) -> LongerHorizon:
    """Whether 2T is long enough: the ``n`` surviving samples closest to failing, rerun to ``factor`` T.

    A run counted as stable at 2T that diverges later would be a failure the basin missed; the
    samples with the smallest positive margins are the ones that would. The reruns take the basin's
    own set-up (model, plant, gains, wind, executor).

    Parameters
    ----------
    result : Basin
        A stabilization basin (:func:`basin`).
    n : int
        Samples to rerun.
    factor : float
        The longer horizon, in units of T (> 2).

    Returns
    -------
    LongerHorizon
        How many of the reruns diverge, and when the basin's own failures did.
    """
    if not isinstance(result, Basin) or result.margin is None or result.setup is None:
        raise TypeError(f"result must be a Basin from falsify.basin (it keeps its set-up: longer_horizon needs "
                        f"nothing else), got {type(result).__name__}")
    n = check.integer("n", n, minimum=1)
    factor = check.in_range("factor", factor, 2.0, math.inf)
    setup = result.setup
    whole_steps(factor * setup.T, setup.dt, name="factor T")
    alive = np.flatnonzero(result.margin >= 0)
    pick = alive[np.argsort(result.margin[alive])[:n]]
    res = setup.runs(result.x0[pick], horizon=factor)
    td = result.t_diverged[np.isfinite(result.t_diverged)]
    return LongerHorizon(rerun=int(pick.size), horizon=factor * setup.T, newly_diverged=int(res.diverged.sum()),
                         latest_divergence=float(td.max()) if td.size else math.nan,
                         diverged_after_T=int((td > setup.T).sum()))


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
    setup : ClaimSetup
        The claim set-up it searched (not saved).
    """

    mu: float
    runs: int
    searches: int
    samples: int
    margin: float
    rounds: list
    settings: dict = field(default_factory=dict)
    setup: ClaimSetup | None = unsaved(default=None, repr=False, compare=False)


@claim_setup
def largest_safe_radius(setup: ClaimSetup, upper: float, *, budget: int = 1200, n_samples: int = 2000, seed: int = 0,
                        shrink: float = 0.99, max_rounds: int = 6) -> SafeRadius:
    """Shrink a radius until neither a worst-case search nor uniform samples find a failure in it.

    Starting at ``shrink * upper`` (``upper``: a failure radius), each round searches the ball
    (:func:`worst_initial_condition`) and samples it (:func:`basin`); a failure at |x0| = r sets the
    next radius to ``shrink * r``. An upper bound on the largest safe radius is any failing |x0|;
    what is returned is a radius with the evidence that nothing failed in it, not a proof.

    Parameters
    ----------
    %(claim_setup)s
    upper : float
        A radius known to fail (e.g. the smallest failure radius).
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

    Returns
    -------
    SafeRadius
        The radius and the evidence that nothing failed inside it.

    Raises
    ------
    RuntimeError
        Still failing after ``max_rounds``.
    """
    mu = check.positive("upper", upper) * check.in_range("shrink", shrink, 0.0, 1.0)
    budget, n_samples = check.integer("budget", budget, minimum=1), check.integer("n_samples", n_samples, minimum=1)
    seed, max_rounds = check.integer("seed", seed, minimum=0), check.integer("max_rounds", max_rounds, minimum=1)
    check_budget(budget, 6, 16)
    rounds = []
    for r in range(max_rounds):
        found = worst_initial_condition(setup, mu, budget=budget, seed=seed + r)
        fail = float(np.linalg.norm(found.x0)) if found.counterexample else None
        spent = found.runs
        margin = found.margin
        if fail is None:
            b = basin(setup, mu, n_samples, seed=seed + r)
            spent += b.n
            margin = min(margin, float(b.margin.min()))
            if b.n_failed:
                fail = float(np.linalg.norm(b.x0[b.margin < 0], axis=1).min())
        rounds.append({"mu": mu, "found": fail, "runs": spent})
        if fail is None:
            return SafeRadius(mu=mu, runs=spent, searches=1, samples=n_samples, margin=margin, rounds=rounds,
                              settings=dict(T=setup.T, dt=setup.dt, compensate=setup.compensate, budget=budget,
                                            seed=seed, **setup_settings(setup)), setup=setup)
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
    setup : ClaimSetup
        The claim set-up (not saved).
    """

    a: np.ndarray
    b: np.ndarray
    margin: np.ndarray = field(repr=False)
    d1: np.ndarray
    d2: np.ndarray
    settings: dict = field(default_factory=dict)
    margin_final: np.ndarray = field(default=None, repr=False)
    setup: ClaimSetup | None = unsaved(default=None, repr=False, compare=False)


@claim_setup
def margin_slice(setup: ClaimSetup, d1, through, *, extent: float = 1.2, n: int = 25) -> Slice:
    """The margin on the plane through the origin spanned by direction ``d1`` and the point ``through``.

    ``d2`` is ``through`` made orthogonal to ``d1`` (Gram-Schmidt), so the point lies on the plane,
    at (through . d1, through . d2). All n^2 runs are one ensemble.

    Parameters
    ----------
    %(claim_setup)s
    d1 : array_like (6,)
        The first direction (e.g. the worst one found); normalized here.
    through : array_like (6,)
        A point the plane holds (e.g. the paper's x0), not parallel to ``d1``.
    extent : float
        The square [-extent, extent]^2 of (a, b).
    n : int
        Grid points per side (>= 2).

    Returns
    -------
    Slice
        Both margins of the n x n runs.
    """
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
    a = b = np.linspace(-extent, extent, n)
    A, Bg = np.meshgrid(a, b)
    x0s = A.reshape(-1, 1) * d1 + Bg.reshape(-1, 1) * d2
    res = setup.runs(x0s)
    return Slice(a=a, b=b, margin=setup.score(res).reshape(n, n), d1=d1, d2=d2,
                 settings=dict(T=setup.T, dt=setup.dt, compensate=setup.compensate, claim=setup.claim, extent=extent,
                               n=n, **setup_settings(setup)),
                 margin_final=margins(res, setup.T, setup.claim, kind="final").reshape(n, n), setup=setup)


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
    setup : ClaimSetup
        The claim set-up (not saved).
    """

    radii: np.ndarray
    margin: np.ndarray
    margin_final: np.ndarray
    direction: np.ndarray
    settings: dict = field(default_factory=dict)
    setup: ClaimSetup | None = unsaved(default=None, repr=False, compare=False)


@claim_setup
def margin_profile(setup: ClaimSetup, direction, radii) -> Profile:
    """Both stabilization margins of the runs from r d for each radius r: how each descends toward failure along a ray.

    Parameters
    ----------
    %(claim_setup)s
    direction : array_like (6,)
        Normalized here.
    radii : array_like (n,)
        Non-negative radii.

    Returns
    -------
    Profile
        The margins of one ensemble of runs.
    """
    d = check.array("direction", direction, (6,))
    if not np.linalg.norm(d) > 0:
        raise ValueError("direction must be a non-zero vector")
    d = d / np.linalg.norm(d)
    r = check.array("radii", radii, (None,))
    if r.size == 0 or np.any(r < 0):
        raise ValueError(f"radii must be one or more radii >= 0, got {radii!r}")
    res = setup.runs(r[:, None] * d)
    return Profile(radii=r, margin=margins(res, setup.T), margin_final=margins(res, setup.T, kind="final"), direction=d,
                   settings=dict(T=setup.T, dt=setup.dt, compensate=setup.compensate, **setup_settings(setup)),
                   setup=setup)


@dataclass(frozen=True)
class PerturbationRate(Record):
    """The largest rates along a search's worst run (:func:`perturbation_rate`).

    Attributes
    ----------
    gdot : list of float
        max |dg_j/dtau| per channel j.
    wdot : list of float
        max |dw/dtau| per wind axis.
    """

    gdot: list
    wdot: list


def perturbation_rate(search: Search) -> PerturbationRate:
    """The largest rates |dg_j/dtau| and |dw/dtau| along a search's worst run, to the claim's horizon T.

    The third-order observer (14) is designed for |dg_j/dtau| <= L; V of eq. (2) bounds w, not
    its rate: this measures what a counterexample's wind asks of the observer. The run is the
    search's own set-up's, from its worst x0 under its wind.

    Parameters
    ----------
    search : Search
        A search's result: its worst run is rerun.

    Returns
    -------
    PerturbationRate
        Finite differences over one step.
    """
    if not isinstance(search, Search) or search.setup is None:
        raise TypeError(f"search must be a Search (it keeps its set-up), got {type(search).__name__}")
    s = search.setup
    try:
        tr = simulate(s.model, T=s.T, dt=s.dt, x0=search.x0, wind=search.wind, compensate=s.compensate, K=s.K,
                      plant=s.plant, params=s.params, limits=s.limits, allow_unstable=s.allow_unstable)
    except SimulationDiverged as exc:
        raise ValueError(f"perturbation_rate: the run diverges before T = {s.T:g} ({exc}); "
                         "its rates are not defined") from None
    return PerturbationRate(gdot=(np.abs(np.diff(tr.g, axis=0)).max(axis=0) / s.dt).tolist(),
                            wdot=(np.abs(np.diff(tr.w, axis=0)).max(axis=0) / s.dt).tolist())


@dataclass(frozen=True)
class Verdict(Record):
    """One rerun of a counterexample (:func:`recheck`).

    Attributes
    ----------
    margin : float
        Its margin of the claim.
    fails : bool
        Whether the failure survives (a negative margin).
    diverged : bool
    t_diverged : float
        When (normalized time; NaN: it did not).
    """

    margin: float
    fails: bool
    diverged: bool
    t_diverged: float


@dataclass(frozen=True)
class Recheck(Record):
    """A counterexample rerun on its own, at dt/2, with the implicit scheme and, from the linear plant, on the
    nonlinear one (:func:`recheck`).

    Attributes
    ----------
    alone, half_dt, implicit : Verdict
    nonlinear : Verdict or None
        On the mechanism (a counterexample of the linear plant; None otherwise).
    """

    alone: Verdict
    half_dt: Verdict
    implicit: Verdict
    nonlinear: Verdict | None = optional(default=None)

    def verdicts(self) -> dict:
        """The reruns by name, those that ran.

        Returns
        -------
        dict of str to Verdict
            In the order alone, half_dt, implicit, nonlinear.
        """
        return {k: v for k, v in (("alone", self.alone), ("half_dt", self.half_dt), ("implicit", self.implicit),
                                  ("nonlinear", self.nonlinear)) if v is not None}


def _verdict(setup: ClaimSetup, x0, wind, **run) -> Verdict:
    """The set-up's run from ``x0`` under ``wind`` (``run``: another dt or scheme), judged."""
    res = setup.runs(np.asarray(x0, dtype=float)[None], None if wind is None else [wind], **run)
    m = float(setup.score(res)[0])
    return Verdict(margin=m, fails=m < 0, diverged=bool(res.diverged[0]), t_diverged=float(res.t_diverged[0]))


def recheck(result, *, nonlinear: bool = True, K_nonlinear=None) -> Recheck:
    """Rerun a counterexample on its own, at dt/2, with the implicit scheme and on the nonlinear plant.

    A discretization artifact must not pass for a counterexample: each verdict says whether the
    failure (a negative margin) survives. The reruns take the result's own set-up (model, plant,
    gains, wind, claim).

    Parameters
    ----------
    result : Search or FailureRadius
        A result of one of the searches (a failure radius's failing run is at :attr:`FailureRadius.x0`).
    nonlinear : bool
        Also rerun a counterexample of the linear plant on the mechanism (``plant="nonlinear"``),
        observers and control on the derived model.
    K_nonlinear : array_like (3, 6), optional
        That run's gains on the derived model's leg inputs; the corrected design by default
        (:func:`stewart.control.corrected_gains`, notebook 06's).

    Returns
    -------
    Recheck
        One verdict per rerun.
    """
    if not isinstance(result, (Search, FailureRadius)) or result.setup is None:
        raise TypeError(f"result must be a Search or a FailureRadius of one of the searches (it keeps its set-up: "
                        f"recheck needs nothing else), got {type(result).__name__}")
    if isinstance(result, FailureRadius) and not result.checked:
        raise ValueError("no failure was found (radius inf) or its check did not run: nothing to recheck")
    nonlinear = check.boolean("nonlinear", nonlinear)
    K_nonlinear = None if K_nonlinear is None else check.array("K_nonlinear", K_nonlinear, (3, 6))
    s, x0, wind = result.setup, result.x0, result.wind
    out = dict(alone=_verdict(s, x0, wind), half_dt=_verdict(s, x0, wind, dt=s.dt / 2),
               implicit=_verdict(s, x0, wind, scheme="implicit"))
    if nonlinear and s.plant == "linear":
        D = derived_model(s.params)
        mechanism = ClaimSetup(D, plant="nonlinear", K=corrected_gains(s.params) if K_nonlinear is None else K_nonlinear,
                               T=s.T, dt=s.dt, compensate=s.compensate, claim=s.claim, executor=s.executor,
                               params=D.params)
        out["nonlinear"] = _verdict(mechanism, x0, wind)
    return Recheck(**out)
