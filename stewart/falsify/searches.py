"""The worst-case searches: over the ball, over the ball and V jointly, and for the smallest failure radius."""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from .. import _validate as check
from ..disturbances import SinusoidalWind
from ..model import LinearModel
from ..records import Record
from .claims import (CLAIMS, _axis_points, _check_run, _check_seeds, _claim_runs, _fails, _searched_wind,
                     ball_point, margins, structure_directions)
from .harness import Search, _Budget, _cma, _first_population, _minimize, _population, _starts


def worst_initial_condition(model: LinearModel, mu: float, *, wind=None, T: float = 35.0, dt: float = 1e-4,
                            compensate: bool = True, budget: int = 4000, seed: int = 0,
                            claim: str = "stabilization", popsize: int = 16, progress: bool = False,
                            executor=None, stop_at_counterexample: bool = False, seeds=None) -> Search:
    """The x0 in |x0| <= mu with the smallest margin of ``claim`` (a counterexample when negative).

    The search runs over u in [-1.5, 1.5]^6, x0 = :func:`ball_point` (u, mu) (inside the unit ball as
    it is, outside projected onto the sphere, where a growing instability's worst cases lie). Its
    first population holds the ``seeds`` on the sphere (by default the plant's own structure,
    :func:`structure_directions`: each channel's plane all round), then at least twelve uniform
    draws; CMA-ES
    (``cma``: covariance-matrix adaptation, a population per generation, so one
    :func:`~stewart.ensemble.simulate_ensemble` each) then starts from its best points in turn. The
    margin (:func:`margins`, ``kind="peak"``) orders the surviving runs by how near they came to
    the divergence bound, so it has a slope toward the thin failing cones of the ball; CMA-ES, a
    local search that adapts its step and its metric to that slope, descends it where differential
    evolution over the plateau of the final-state margin sampled the cones no better than chance.

    Parameters
    ----------
    model : LinearModel
        The plant, observers' and controller's model.
    mu : float
        Radius of the ball of initial conditions.
    wind : None or SinusoidalWind
        Section VI's wind by default.
    T : float
        The claim's horizon; each run goes to 2T.
    dt : float
        The step.
    compensate : bool
        The compensated control u = u0 + u1 (True) or the nominal control u0 only.
    budget : int
        Simulations to spend (at least the first population and one generation).
    seed : int
        Seed of the first population and of CMA-ES.
    claim : {"stabilization", "identification"}
        The claim searched.
    popsize : int
        Runs of each CMA-ES generation.
    progress : bool
        A tqdm bar (Ctrl-C stops the search and keeps the best so far).
    executor : concurrent.futures.Executor, optional
        Runs each population's ensemble there (:func:`~stewart.ensemble.simulate_ensemble`).
    stop_at_counterexample : bool
        End at the first negative margin (a falsification's question) instead of minimizing on.
    seeds : array_like (k, 6), optional
        Directions of the first population, put on the sphere |x0| = mu. None: the 36 of
        :func:`structure_directions` (model). Any other (k, 6) array is used as given, for example a
        basin's failing samples. An empty (0, 6) array means uniform draws only. ``make bench`` runs
        that case as the race's ablation.

    Returns
    -------
    Search
        The worst run found.

    Notes
    -----
    The structure pays: in the paper's model the channel plane (x1, x2) at 150 degrees (and 330)
    fails from r = 0.609. In the race of ``make bench`` the first population therefore holds a
    counterexample at every mu >= 0.61. Below r(150 degrees), CMA-ES descends from that point to the
    thinner cone around the smallest failure radius.
    """
    model, T, dt, compensate = _check_run(model, T, dt, compensate, wind)
    mu = check.positive("mu", mu)
    known = structure_directions(model) if seeds is None else _check_seeds(seeds)
    budget, seed = check.integer("budget", budget, minimum=1), check.integer("seed", seed, minimum=0)
    claim, popsize = check.choice("claim", claim, CLAIMS), check.integer("popsize", popsize, minimum=2)
    progress = check.boolean("progress", progress)
    stop = check.boolean("stop_at_counterexample", stop_at_counterexample)
    executor = check.executor("executor", executor)
    _population(budget, 6, popsize, len(known))
    counter = _Budget(budget, progress, f"worst x0 ({claim})")

    def objective(U):
        x0s = ball_point(U, mu)
        res = _claim_runs(model, x0s, wind, T, dt, compensate, executor=executor)
        m = margins(res, T, claim)
        counter.take(m, x0s, res)
        return m

    settings = dict(mu=mu, T=T, dt=dt, compensate=compensate, budget=budget, seed=seed, popsize=popsize,
                    wind="Section VI" if wind is None else "given",
                    seeds="structure" if seeds is None else f"{len(known)} given")
    found = _minimize(objective, known, [(-1.5, 1.5)] * 6, budget, seed, popsize, counter, claim, settings,
                      stop_below=0.0 if stop else None, n_known=len(known))
    return dataclasses.replace(found, wind=wind)  # a rerun needs the wind it failed under


def worst_wind(model: LinearModel, mu: float, *, v0: float = 0.6, w0: float = 0.6, n_modes: int = 4,
               claim: str = "stabilization", T: float = 35.0, dt: float = 2e-4, budget: int = 4000, seed: int = 0,
               omega_max: float = 20.0, compensate: bool = True, popsize: int = 16, progress: bool = False,
               x0_guess=None, n_seeds: int = 40, executor=None, stop_at_counterexample: bool = False) -> Search:
    """The x0 in |x0| <= mu and the wind in V with the smallest margin of ``claim``, searched jointly.

    The search runs over (u, p) in [-1.5, 1.5]^6 x [0, 1]^(6 n_modes): x0 = :func:`ball_point` (u, mu)
    and the wind :func:`wind_in_V` (p), which lies in V whatever p is. Its first population holds
    the system's own structure: ``n_seeds`` single-sine winds of full amplitude on both axes,
    their frequencies spread over (0, omega_max] (the parametric term w_x x1 of g1 resonates at
    some of them), with x0 on the sphere along ``x0_guess`` (or the state axes in turn); the rest
    is uniform. CMA-ES then starts from its best points in turn (as :func:`worst_initial_condition`).
    Random multi-mode winds spread their amplitude over the modes and rarely come near a resonance.

    Parameters
    ----------
    model : LinearModel
        The plant, observers' and controller's model.
    mu : float
        Radius of the ball of initial conditions; 0 searches the wind alone from x0 = 0.
    v0, w0 : float
        The bounds of V (eq. (2)): |v_i| <= v0, |w_i| <= w0.
    n_modes : int
        Sinusoids per wind axis.
    claim : {"stabilization", "identification"}
        The claim searched.
    T : float
        The claim's horizon; each run goes to 2T.
    dt : float
        The step.
    budget : int
        Simulations to spend (at least the first population and one generation).
    seed : int
        Seed of the first population and of CMA-ES.
    omega_max : float
        Largest angular frequency of a mode (V itself sets none).
    compensate : bool
        The compensated control u = u0 + u1 (True) or the nominal control u0 only.
    popsize : int
        Runs of each CMA-ES generation.
    progress : bool
        A tqdm bar (Ctrl-C stops the search and keeps the best so far).
    x0_guess : array_like (6,), optional
        A direction of initial conditions for the seeded points (e.g. the worst one found by
        :func:`worst_initial_condition`).
    n_seeds : int
        Seeded points of the first population (at most its size; 0: uniform only).
    executor : concurrent.futures.Executor, optional
        Runs each population's ensemble there.
    stop_at_counterexample : bool
        End at the first negative margin instead of minimizing on.

    Returns
    -------
    Search
        With ``.wind``, a :class:`SinusoidalWind` in V.
    """
    model, T, dt, compensate = _check_run(model, T, dt, compensate)
    mu = check.nonnegative("mu", mu)
    v0, w0 = check.positive("v0", v0), check.positive("w0", w0)
    n_modes, omega_max = check.integer("n_modes", n_modes, minimum=1), check.positive("omega_max", omega_max)
    claim = check.choice("claim", claim, CLAIMS)
    budget, seed = check.integer("budget", budget, minimum=1), check.integer("seed", seed, minimum=0)
    popsize = check.integer("popsize", popsize, minimum=2)
    n_seeds = check.integer("n_seeds", n_seeds, minimum=0)
    progress = check.boolean("progress", progress)
    stop = check.boolean("stop_at_counterexample", stop_at_counterexample)
    executor = check.executor("executor", executor)
    guess = None if x0_guess is None else check.array("x0_guess", x0_guess, (6,))
    if guess is not None and not np.linalg.norm(guess) > 0:
        raise ValueError("x0_guess must be a non-zero direction")
    dim = 6 + 6 * n_modes
    first, _ = _population(budget, dim, popsize)
    known = _wind_seeds(min(n_seeds, first), n_modes, guess) if n_seeds else None
    counter = _Budget(budget, progress, f"worst wind in V ({claim})")

    def objective(P):
        x0s = ball_point(P[:, :6], mu) if mu > 0 else np.zeros((len(P), 6))
        winds = [_searched_wind(p[6:], v0, w0, omega_max) for p in P]
        res = _claim_runs(model, x0s, winds, T, dt, compensate, executor=executor)
        m = margins(res, T, claim)
        counter.take(m, x0s, res, winds)
        return m

    settings = dict(mu=mu, v0=v0, w0=w0, n_modes=n_modes, omega_max=omega_max, T=T, dt=dt, compensate=compensate,
                    budget=budget, seed=seed, popsize=popsize)
    bounds = [(-1.5, 1.5)] * 6 + [(0.0, 1.0)] * (6 * n_modes)
    return _minimize(objective, known, bounds, budget, seed, popsize, counter, claim, settings,
                     stop_below=0.0 if stop else None)


def _wind_seeds(n: int, n_modes: int, guess, rng=None, omega_max: float = 20.0) -> np.ndarray:
    """Search points (u, q) of single-sine winds of full amplitude, their frequencies spread on a log scale.

    In q's layout (axis, (a, Omega, phi), mode), scaled to [0, 1] as :func:`_searched_wind` reads it: a = 1 for
    the first mode and 0 for the others (0.5), frequencies OMEGA_MIN (omega_max / OMEGA_MIN)^(k / n) for
    k = 1..n, the same phase on both axes (0, or uniform with ``rng``); u is ``guess`` on the unit sphere or
    each axis in turn.
    """
    u = np.tile(_axis_points(), (n // 12 + 1, 1))[:n] if guess is None else np.tile(guess / np.linalg.norm(guess), (n, 1))
    q = np.full((n, 2, 3, n_modes), 0.5)
    q[:, :, 0, 0] = 1.0
    q[:, :, 1, 0] = (np.arange(1, n + 1) / n)[:, None]
    q[:, :, 2, :] = 0.0
    if rng is not None:
        q[:, :, 2, 0] = rng.uniform(size=(n, 1))
    return np.hstack([u, q.reshape(n, -1)])


def _bisect(fails, d, lo, hi, rtol: float):
    """Narrow each bracket [lo_i, hi_i] along direction d_i, hi_i failing and lo_i not, to a relative width ``rtol``.

    ``fails(x0s, index)`` tells which of the runs from ``x0s`` (the directions ``index`` at their
    midpoints) fail; every direction still too wide is one run of each call. Returns (lo, hi).
    """
    lo, hi = np.array(lo, dtype=float), np.array(hi, dtype=float)
    todo = np.flatnonzero(hi - lo > rtol * hi)
    while todo.size:
        mid = 0.5 * (lo[todo] + hi[todo])
        bad = fails(mid[:, None] * d[todo], todo)
        hi[todo] = np.where(bad, mid, hi[todo])
        lo[todo] = np.where(bad, lo[todo], mid)
        todo = todo[hi[todo] - lo[todo] > rtol * hi[todo]]
    return lo, hi


def failure_radius(model: LinearModel, directions, *, wind=None, T: float = 35.0, dt: float = 1e-4,
                   compensate: bool = True, r_max: float = 1.5, rtol: float = 1e-4, scan: int = 16,
                   executor=None) -> np.ndarray:
    """Along each unit direction, the smallest radius whose run diverges by 2T (``inf``: none up to r_max).

    A scan of ``scan`` radii up to ``r_max`` finds the first diverging one (divergence need not be
    monotone along a ray: the scan guards against bisecting over a stable island), then bisection
    narrows [previous, first] to a relative width ``rtol``, every direction of the batch in one
    ensemble call per step.

    Parameters
    ----------
    model : LinearModel
        The plant, observers' and controller's model.
    directions : array_like (M, 6)
        Normalized here.
    wind : None or SinusoidalWind
        Section VI's wind by default.
    T : float
        The claim's horizon; each run goes to 2T.
    dt : float
        The step.
    compensate : bool
        The compensated control u = u0 + u1 (True) or the nominal control u0 only.
    r_max : float
        The largest radius scanned.
    rtol : float
        Relative width of the final bracket; its upper end is returned.
    scan : int
        Radii of the first scan.
    executor : concurrent.futures.Executor, optional
        Runs each ensemble there.

    Returns
    -------
    ndarray (M,)
        The upper end of each final bracket (a radius whose run diverges), ``inf`` where none did.
    """
    model, T, dt, compensate = _check_run(model, T, dt, compensate, wind)
    d = check.array("directions", directions, (None, 6))
    norms = np.linalg.norm(d, axis=1)
    if d.shape[0] == 0 or np.any(norms == 0):
        raise ValueError("directions must hold at least one non-zero direction")
    d = d / norms[:, None]
    r_max, rtol = check.positive("r_max", r_max), check.in_range("rtol", rtol, 0.0, 1.0)
    scan = check.integer("scan", scan, minimum=1)
    executor = check.executor("executor", executor)
    M = d.shape[0]
    grid = r_max * np.arange(1, scan + 1) / scan
    # the whole scan is one ensemble: a call of few lanes costs nearly what a call of many does
    div = _fails(model, (grid[:, None, None] * d[None]).reshape(-1, 6), wind, T, dt, compensate,
                 executor=executor).reshape(scan, M)
    first = np.where(div.any(axis=0), div.argmax(axis=0), -1)
    out = np.full(M, np.inf)
    todo = np.flatnonzero(first >= 0)
    if todo.size:
        lo = np.where(first > 0, grid[np.maximum(first - 1, 0)], 0.0)[todo]
        _, out[todo] = _bisect(lambda x0s, i: _fails(model, x0s, wind, T, dt, compensate, executor=executor),
                               d[todo], lo, grid[first[todo]], rtol)
    return out


@dataclass(frozen=True)
class FailureRadius(Record):
    """The smallest failure radius found (:func:`smallest_failure_radius`): an upper bound on the true one.

    Attributes
    ----------
    radius : float
        Along ``direction``, the run at this radius fails the claim by 2T (``inf``: no failure found
        up to ``r_max``); the true smallest failure radius over all directions is at most this.
    direction : ndarray (6,)
        A unit vector.
    runs : int
        Simulations spent (the bisections and the final check included).
    seconds : float
        Wall time.
    history : list of (int, float)
        (runs spent, radius) after each improvement.
    wind : SinusoidalWind or None
        The wind searched (``wind="V"``) or given (None: Section VI's).
    bracket : (float, float)
        The final bracket along ``direction``: the run at its lower end holds the claim, at its upper
        end (``radius``) fails it.
    checked : dict
        The runs at ``radius (1 + 1e-3)`` and ``radius (1 - 1e-3)``: their margins (the first
        negative, the second not).
    interrupted : bool
        Cut short (Ctrl-C): the best so far is kept.
    settings : dict
        What the search was run with.
    """

    radius: float
    direction: np.ndarray
    runs: int
    seconds: float
    history: list
    wind: SinusoidalWind | None = field(default=None, repr=False)
    bracket: tuple = (math.nan, math.nan)
    checked: dict = field(default_factory=dict)
    interrupted: bool = False
    settings: dict = field(default_factory=dict)

    @property
    def x0(self) -> np.ndarray:
        """The failing initial condition: ``radius (1 + CHECK_RTOL)`` along ``direction``."""
        return self.radius * (1 + CHECK_RTOL) * np.asarray(self.direction)

    def as_search(self) -> "Search":
        """The failing run as a :class:`Search` (its initial condition :attr:`x0`, its wind), for :func:`recheck`.

        Returns
        -------
        Search
            Its margin is the confirming run's (:attr:`checked`).
        """
        if not self.checked:
            raise ValueError("no failure was found (radius inf) or its check did not run: nothing to recheck")
        return Search(claim=self.settings["claim"], x0=self.x0, margin=self.checked["above"],
                      diverged=self.settings["claim"] == "stabilization", t_diverged=math.nan, runs=self.runs,
                      history=[], runs_to_counterexample=None, seconds=self.seconds, interrupted=self.interrupted,
                      wind=self.wind, settings=dict(self.settings))

    def as_dict(self) -> dict:
        """Its numbers as plain values, what a results file holds (wall times aside: build/timings/).

        Returns
        -------
        dict
            Lists, numbers and strings only.
        """
        out = {k: getattr(self, k) for k in ("radius", "runs", "history", "bracket", "checked", "interrupted",
                                              "settings")}
        out["direction"] = np.asarray(self.direction).tolist()
        if self.wind is not None:
            out["wind"] = {k: np.asarray(getattr(self.wind, k)).tolist() for k in ("offset", "amplitude", "omega", "phase")}
        return out


#: Relative distance of the two runs that confirm a failure radius (:attr:`FailureRadius.checked`).
CHECK_RTOL = 1e-3


def smallest_failure_radius(model: LinearModel, *, wind=None, T: float = 35.0, dt: float = 1e-4,
                            compensate: bool = True, budget: int = 4000, seed: int = 0, executor=None,
                            progress: bool = False, claim: str = "stabilization", seeds=None, r_max: float = 1.5,
                            rtol: float = 1e-4, popsize: int = 16, v0: float = 0.6, w0: float = 0.6,
                            n_modes: int = 4, omega_max: float = 20.0) -> FailureRadius:
    """The smallest |x0| from which the claim fails: min over unit directions d of the failure radius r(d).

    r(d) is a function on the 5-sphere (continuous wherever the failing set along d begins at one
    radius; notebook 09 draws it on a plane), and each evaluation of it is a bisection of runs.
    The search therefore descends the radius instead of evaluating r: at a radius rho just below
    the best failure radius r* found, CMA-ES (``cma``, a population of directions per generation, one
    ensemble each) minimizes the margin of the runs from rho d (:func:`margins`: the surviving runs
    ordered by how near they came to failing, the failing ones by how early they failed). Every
    point is one run, not a bisection; the margin's slope leads the search into the thin failing
    cap at rho, whose direction a bisection then turns into r(d) < rho: the new r*, and the next
    rho = r* (1 - eta). Where no failure turns up at rho within the generations' patience, eta
    halves; the search ends when eta is below ``rtol`` or the budget is spent. CMA-ES restarts from
    each improvement, so it follows the failing cap as it shrinks toward the direction of the
    smallest radius. The first population, evaluated at r_max, holds the twelve axis points, the
    ``seeds`` (the failing samples of a basin) and uniform directions; the best failing ones are
    bisected for the first r*. Its result is an upper bound on the true smallest failure radius
    (a search gives no proof that nothing smaller fails), confirmed by two runs: at radius (1 +
    1e-3) the claim fails, at radius (1 - 1e-3) it holds.

    Parameters
    ----------
    model : LinearModel
        The plant, observers' and controller's model.
    wind : None, SinusoidalWind or "V"
        Section VI's wind (None), a given one, or ``"V"``: the wind is searched jointly with the
        direction, over the winds :func:`wind_in_V` makes (``v0``, ``w0``, ``n_modes``,
        ``omega_max``), the first population holding single sines of full amplitude across the
        frequencies (:func:`worst_wind`'s seeds).
    T : float
        The claim's horizon; each run goes to 2T.
    dt : float
        The step.
    compensate : bool
        The compensated control u = u0 + u1 (True) or the nominal control u0 only.
    budget : int
        Simulations to spend (the final bisection and check may add a few dozen).
    seed : int
        Seed of the first population and of CMA-ES.
    executor : concurrent.futures.Executor, optional
        Runs each ensemble there (:func:`~stewart.ensemble.simulate_ensemble`).
    progress : bool
        A tqdm bar (Ctrl-C stops the search and keeps the best so far).
    claim : {"stabilization", "identification"}
        The claim whose failure is searched.
    seeds : array_like (k, 6), optional
        Directions for the first population (e.g. a basin's failing samples).
    r_max : float
        The radius of the first population, the largest searched.
    rtol : float
        Relative width of the final bracket, and the smallest eta.
    popsize : int
        Directions of each CMA-ES generation.
    v0, w0 : float
        The bounds of the set V searched with ``wind="V"`` (eq. (2)): |v_i| <= v0, |w_i| <= w0.
    n_modes : int
        Sinusoids per wind axis of the winds searched with ``wind="V"``.
    omega_max : float
        Largest angular frequency of a searched wind's mode (V itself sets none).

    Returns
    -------
    FailureRadius
        ``.radius``, ``.direction``, ``.runs``, ``.seconds``, ``.history`` (and ``.wind``).

    Raises
    ------
    RuntimeError
        The run at ``radius (1 - 1e-3)`` fails too and no smaller failing radius is found along the
        direction (a failing set with holes).
    """
    searched = isinstance(wind, str)
    if searched and wind != "V":
        raise ValueError(f"wind must be None, a SinusoidalWind or 'V', got {wind!r}")
    model, T, dt, compensate = _check_run(model, T, dt, compensate, None if searched else wind)
    budget, seed = check.integer("budget", budget, minimum=1), check.integer("seed", seed, minimum=0)
    progress, claim = check.boolean("progress", progress), check.choice("claim", claim, CLAIMS)
    executor = check.executor("executor", executor)
    r_max, rtol = check.positive("r_max", r_max), check.in_range("rtol", rtol, 0.0, CHECK_RTOL, closed=(False, True))
    popsize = check.integer("popsize", popsize, minimum=2)
    v0, w0 = check.positive("v0", v0), check.positive("w0", w0)
    n_modes, omega_max = check.integer("n_modes", n_modes, minimum=1), check.positive("omega_max", omega_max)
    extra = _check_seeds(seeds)
    _population(budget, 6 + (3 if searched else 0), popsize)
    counter = _Budget(budget, progress, f"smallest failure radius ({claim}{', wind in V' if searched else ''})")
    rng = np.random.default_rng(seed)
    # the spaces searched: z = (u, ...) -> (direction, wind); with wind="V" first single sines of full amplitude
    # (z = (u, frequency, phase_x, phase_y): the resonances a search must find), then every wind of n_modes
    spaces = {"directions": (6, lambda z: wind), "sines": (9, lambda z: _searched_wind(_sine_q(z[6:], n_modes), v0, w0,
                                                                                      omega_max)),
              "winds": (6 + 6 * n_modes, lambda z: _searched_wind(z[6:], v0, w0, omega_max))}

    def run(space, Z, radii, record=True):
        D = Z[:, :6] / np.linalg.norm(Z[:, :6], axis=1, keepdims=True)
        winds = [spaces[space][1](z) for z in Z] if searched else wind
        x0s = np.asarray(radii, dtype=float).reshape(-1, 1) * D
        res = _claim_runs(model, x0s, winds, T, dt, compensate, executor=executor)
        m = margins(res, T, claim)
        counter.take(m, x0s, res, winds if searched else None, record=record)
        return m

    best = {"r": math.inf, "z": None, "space": None, "bracket": (math.nan, math.nan)}
    history: list = []

    def radius_of(space, z, lo, hi, width):
        """Bisect search point z between lo (holds) and hi (fails), to the relative ``width``."""
        while lo > 0 and run(space, z[None], [lo], record=False)[0] < 0:  # the lower end fails too: step down
            hi, lo = lo, (lo * 0.5 if lo > 1e-3 * r_max else 0.0)
        d = z[None, :6] / np.linalg.norm(z[:6])
        lo, hi = _bisect(lambda x0s, i: run(space, np.repeat(z[None], len(i), 0), np.linalg.norm(x0s, axis=1),
                                            record=False) < 0, d, [lo], [hi], width)
        return float(lo[0]), float(hi[0])

    def improve(space, z, lo, hi, width):
        lo, hi = radius_of(space, z, lo, hi, width)
        if hi < best["r"]:
            best.update(r=hi, z=z.copy(), space=space, bracket=(lo, hi))
            history.append((counter.runs, hi))

    def descend(space, Z, stop_runs):
        """The first population Z at r_max (its earliest failures bisected), then CMA-ES at rho = r* (1 - eta)."""
        dim = spaces[space][0]
        lower, upper = np.r_[np.full(6, -np.inf), np.zeros(dim - 6)], np.r_[np.full(6, np.inf), np.ones(dim - 6)]
        if len(Z):
            m0 = run(space, Z, np.full(len(Z), min(r_max, best["r"])))
            failing = np.flatnonzero(m0 < 0)
            for i in failing[np.argsort(m0[failing], kind="stable")][:3]:  # the earliest failures
                improve(space, Z[i], 0.5 * min(r_max, best["r"]), min(r_max, best["r"]), 1e-2)
            if best["z"] is None:  # nothing fails at r_max yet: search there first
                z, f = _cma(lambda Zs: run(space, Zs, np.full(len(Zs), r_max)), _starts(Z, m0), 0.25, counter, rng,
                            popsize, lower=lower, upper=upper, stop_below=0.0)
                if z is not None and f < 0:
                    improve(space, z, 0.5 * r_max, r_max, 1e-2)
        eta = 0.03
        while best["z"] is not None and best["space"] == space and eta >= rtol and counter.runs + popsize <= stop_runs:
            rho = best["r"] * (1 - eta)
            z, f = _cma(lambda Zs: run(space, Zs, np.full(len(Zs), rho)), [best["z"]], 0.2, counter, rng, popsize,
                        lower=lower, upper=upper, stop_below=0.0)
            if z is not None and f < 0:
                improve(space, z, rho * (1 - 2 * eta), rho, max(rtol, min(eta, 1e-2) / 4))
            else:
                eta /= 2

    t0 = time.perf_counter()
    interrupted = False
    try:
        known = np.vstack([_axis_points(), *(() if extra is None else (extra,))])
        if not searched:
            descend("directions", _first_directions(known, popsize, rng), budget)
        else:  # single sines at 16 frequencies and 4 phases along the seeds' directions (or the axes), then every wind
            descend("sines", _first_sines(known[12:] if extra is not None else known, rng), int(0.6 * budget))
            if best["z"] is not None:
                best.update(z=np.r_[best["z"][:6], _sine_q(best["z"][6:], n_modes)], space="winds")
            descend("winds", np.zeros((0, spaces["winds"][0])), budget)
    except KeyboardInterrupt:
        interrupted = True
    checked = {}
    z, space, best_r, bracket = best["z"], best["space"], best["r"], best["bracket"]
    if z is not None and not interrupted:
        bracket, checked = _final_bracket(lambda lo, hi: radius_of(space, z, lo, hi, rtol),
                                          lambda Zs, radii: run(space, Zs, radii, record=False), z, bracket, rtol)
        best_r = bracket[1]
    counter.close()
    direction = np.full(6, np.nan) if z is None else z[:6] / np.linalg.norm(z[:6])
    found_wind = (spaces[space][1](z) if z is not None else None) if searched else wind
    settings = dict(T=T, dt=dt, compensate=compensate, budget=budget, seed=seed, claim=claim, r_max=r_max, rtol=rtol,
                    popsize=popsize, wind="V" if searched else ("Section VI" if wind is None else "given"),
                    **(dict(v0=v0, w0=w0, n_modes=n_modes, omega_max=omega_max) if searched else {}))
    return FailureRadius(radius=float(best_r), direction=direction, runs=counter.runs, seconds=time.perf_counter() - t0,
                         history=history, wind=found_wind, bracket=tuple(float(b) for b in bracket), checked=checked,
                         interrupted=interrupted, settings=settings)


def _first_directions(known, popsize: int, rng) -> np.ndarray:
    """The first population of a direction search: the ``known`` directions, then Gaussian (uniform on the sphere)."""
    first = _first_population(6, popsize)
    Z = rng.normal(size=(first, 6))
    Z[:min(first, len(known))] = known[:first]
    return Z


def _first_sines(directions, rng) -> np.ndarray:
    """The first population of a single-sine search: 16 frequencies x 4 random phases, along ``directions``."""
    freq = np.repeat(np.arange(1, 17) / 16, 4)
    return np.column_stack([np.resize(directions, (64, 6)), freq, rng.uniform(size=(64, 1)).repeat(2, axis=1)])


def _sine_q(f, n_modes: int) -> np.ndarray:
    """The search point q (:func:`_searched_wind`) of one sine of full amplitude on both axes.

    ``f`` = (frequency, phase_x, phase_y) in [0, 1]^3: the frequency on the searches' log scale, the
    phases as fractions of a turn; the other modes have zero amplitude.
    """
    q = np.full((2, 3, n_modes), 0.5)
    q[:, 0, 0] = 1.0
    q[:, 1, 0] = np.clip(f[0], 0.0, 1.0)
    q[:, 2, :] = 0.0
    q[:, 2, 0] = np.clip(f[1:3], 0.0, 1.0)
    return q.ravel()


def _final_bracket(radius_of, run, z, bracket, rtol):
    """The final bracket along search point z, to ``rtol``, and its confirmation (:func:`_confirm`).

    Where the run at radius (1 - CHECK_RTOL) fails too (holes along the ray: its failing set starts
    lower down), the ray is bisected again from 0; still failing there is refused.
    """
    if bracket[1] - bracket[0] > rtol * bracket[1]:
        bracket = radius_of(*bracket)
    checked = _confirm(run, z, bracket[1])
    if checked["below"] < 0:
        bracket = radius_of(0.0, bracket[1] * (1 - CHECK_RTOL))
        checked = _confirm(run, z, bracket[1])
        if checked["below"] < 0:
            raise RuntimeError(f"smallest_failure_radius: along the direction found the claim fails at "
                               f"{bracket[1] * (1 - CHECK_RTOL):.6g} too, with holes below it")
    return bracket, checked


def _confirm(run, z, r) -> dict:
    """The margins of the runs at r (1 + CHECK_RTOL) and r (1 - CHECK_RTOL) along search point z."""
    m = run(np.repeat(z[None], 2, 0), [r * (1 + CHECK_RTOL), r * (1 - CHECK_RTOL)])
    return {"above": float(m[0]), "below": float(m[1]), "rtol": CHECK_RTOL}
