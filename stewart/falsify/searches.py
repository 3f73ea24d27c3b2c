"""The worst-case searches: over the ball, over the ball and V jointly, along given directions, and for the
smallest failure radius.

Each takes a claim set-up (:class:`~stewart.falsify.ClaimSetup`, or a model and its keywords) and its
own knobs, and returns a result that keeps the set-up.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .. import _validate as check
from ..control import paper_gains
from ..disturbances import SinusoidalWind
from ..records import Record, optional, unsaved
from .claims import axis_points, ball_point, channels, check_seeds, searched_wind, structure_directions
from .harness import Budget, Search, check_budget, cma_minimize, first_population, best_starts, minimize
from .setup import ClaimSetup, claim_setup

__all__ = ["worst_initial_condition", "worst_wind", "failure_radius", "FailureRadius", "CHECK_RTOL",
           "smallest_failure_radius", "setup_settings"]


def setup_settings(setup: ClaimSetup) -> dict:
    """What a result's ``settings`` add of a set-up beyond the paper's (the plant, the gains), as plain values.

    A run of eq. (2) with the printed gains adds nothing (the results of those runs are what they were
    before the plant and the gains were settings); any other adds its plant and its gains.

    Parameters
    ----------
    setup : ClaimSetup
        The set-up of the result.

    Returns
    -------
    dict
        Empty, or ``plant`` and ``K``, and ``margin`` where it is not the peak's.
    """
    out = {} if setup.margin == "peak" else dict(margin=setup.margin)
    if setup.plant == "linear" and np.array_equal(setup.K, paper_gains()):
        return out
    return dict(plant=setup.plant, K=np.asarray(setup.K).tolist(), **out)


@claim_setup
def worst_initial_condition(setup: ClaimSetup, mu: float, *, budget: int = 4000, seed: int = 0, popsize: int = 16,
                            progress: bool = False, stop_at_counterexample: bool = False, seeds=None) -> Search:
    """The x0 in |x0| <= mu with the smallest margin of the claim (a counterexample when negative).

    The search runs over u in [-1.5, 1.5]^6, x0 = :func:`ball_point` (u, mu) (inside the unit ball as
    it is, outside projected onto the sphere, where a growing instability's worst cases lie). Its
    first population holds the ``seeds`` on the sphere (by default the plant's own structure,
    :func:`structure_directions`: each channel's plane all round), then at least twelve uniform
    draws; CMA-ES (``cma``: covariance-matrix adaptation, a population per generation, so one
    :func:`~stewart.ensemble.simulate_ensemble` each) then starts from its best points in turn. The
    margin (:func:`margins`, ``kind="peak"``) orders the surviving runs by how near they came to
    the divergence bound, so it has a slope toward the thin failing cones of the ball; CMA-ES, a
    local search that adapts its step and its metric to that slope, descends it where differential
    evolution over the plateau of the final-state margin sampled the cones no better than chance.

    Parameters
    ----------
    %(claim_setup)s
    mu : float
        Radius of the ball of initial conditions.
    budget : int
        Simulations to spend (at least the first population and one generation).
    seed : int
        Seed of the first population and of CMA-ES.
    popsize : int
        Runs of each CMA-ES generation.
    progress : bool
        A tqdm bar (Ctrl-C stops the search and keeps the best so far).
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
        The worst run found, with the wind it ran under and the set-up.

    Notes
    -----
    The structure pays: in the paper's model the channel plane (x1, x2) at 150 degrees (and 330)
    fails from r = 0.609. In the race of ``make bench`` the first population therefore holds a
    counterexample at every mu >= 0.61. Below r(150 degrees), CMA-ES descends from that point to the
    thinner cone around the smallest failure radius.
    """
    mu = check.positive("mu", mu)
    known = structure_directions(setup.model) if seeds is None else check_seeds(seeds)
    budget, seed = check.integer("budget", budget, minimum=1), check.integer("seed", seed, minimum=0)
    popsize = check.integer("popsize", popsize, minimum=2)
    progress = check.boolean("progress", progress)
    stop = check.boolean("stop_at_counterexample", stop_at_counterexample)
    check_budget(budget, 6, popsize, len(known))
    counter = Budget(budget, progress, f"worst x0 ({setup.claim})")

    def objective(U):
        x0s = ball_point(U, mu)
        res = setup.runs(x0s)
        m = setup.score(res)
        counter.take(m, x0s, res, [setup.wind] * len(x0s))  # a rerun needs the wind it failed under
        return m

    settings = dict(mu=mu, T=setup.T, dt=setup.dt, compensate=setup.compensate, budget=budget, seed=seed,
                    popsize=popsize, wind=setup.wind_label, seeds="structure" if seeds is None else f"{len(known)} given",
                    **setup_settings(setup))
    return minimize(objective, known, [(-1.5, 1.5)] * 6, budget, seed, popsize, counter, setup, settings,
                    stop_below=0.0 if stop else None, n_known=len(known))


@claim_setup(dt=2e-4)
def worst_wind(setup: ClaimSetup, mu: float, *, v0: float = 0.6, w0: float = 0.6, n_modes: int = 4,
               budget: int = 4000, seed: int = 0, omega_max: float = 20.0, popsize: int = 16, progress: bool = False,
               x0_guess=None, n_seeds: int = 40, stop_at_counterexample: bool = False) -> Search:
    """The x0 in |x0| <= mu and the wind in V with the smallest margin of the claim, searched jointly.

    The search runs over (u, p) in [-1.5, 1.5]^6 x [0, 1]^(6 n_modes): x0 = :func:`ball_point` (u, mu)
    and the wind :func:`wind_in_V` (p), which lies in V whatever p is. Its first population holds
    the system's own structure: ``n_seeds`` single-sine winds of full amplitude on both axes,
    their frequencies spread over (0, omega_max] (the parametric term w_x x1 of g1 resonates at
    some of them), with x0 on the sphere along ``x0_guess`` (or the state axes in turn); the rest
    is uniform. CMA-ES then starts from its best points in turn (as :func:`worst_initial_condition`).
    Random multi-mode winds spread their amplitude over the modes and rarely come near a resonance.
    So with mu > 0 a first stage (40 % of the budget) searches single tones with x0 on the sphere
    in each channel's plane (:func:`~stewart.falsify.channels`): 16 frequencies, then CMA-ES from
    the best of each frequency. Its best tones go first in the first population. The set-up's own
    wind is not used: the wind is what is searched.

    Parameters
    ----------
    %(claim_setup)s
    mu : float
        Radius of the ball of initial conditions; 0 searches the wind alone from x0 = 0.
    v0, w0 : float
        The bounds of V (eq. (2)): |v_i| <= v0, |w_i| <= w0.
    n_modes : int
        Sinusoids per wind axis.
    budget : int
        Simulations to spend (at least the first population and one generation).
    seed : int
        Seed of the first population and of CMA-ES.
    omega_max : float
        Largest angular frequency of a mode (V itself sets none).
    popsize : int
        Runs of each CMA-ES generation.
    progress : bool
        A tqdm bar (Ctrl-C stops the search and keeps the best so far).
    x0_guess : array_like (6,), optional
        A direction of initial conditions for the seeded points (e.g. the worst one found by
        :func:`worst_initial_condition`).
    n_seeds : int
        Seeded points of the first population (at most its size; 0: uniform only).
    stop_at_counterexample : bool
        End at the first negative margin instead of minimizing on.

    Returns
    -------
    Search
        With ``.wind``, a :class:`SinusoidalWind` in V.
    """
    mu = check.nonnegative("mu", mu)
    v0, w0 = check.positive("v0", v0), check.positive("w0", w0)
    n_modes, omega_max = check.integer("n_modes", n_modes, minimum=1), check.positive("omega_max", omega_max)
    budget, seed = check.integer("budget", budget, minimum=1), check.integer("seed", seed, minimum=0)
    popsize = check.integer("popsize", popsize, minimum=2)
    n_seeds = check.integer("n_seeds", n_seeds, minimum=0)
    progress = check.boolean("progress", progress)
    stop = check.boolean("stop_at_counterexample", stop_at_counterexample)
    guess = None if x0_guess is None else check.array("x0_guess", x0_guess, (6,))
    if guess is not None and not np.linalg.norm(guess) > 0:
        raise ValueError("x0_guess must be a non-zero direction")
    first = check_budget(budget, 6 + 6 * n_modes, popsize)
    known = _wind_seeds(min(n_seeds, first), n_modes, guess) if n_seeds else None
    counter = Budget(budget, progress, f"worst wind in V ({setup.claim})")

    def objective(P):
        x0s = ball_point(P[:, :6], mu) if mu > 0 else np.zeros((len(P), 6))
        winds = [searched_wind(p[6:], v0, w0, omega_max) for p in P]
        res = setup.runs(x0s, winds)
        m = setup.score(res)
        counter.take(m, x0s, res, winds)
        return m

    planes = _tone_planes(setup.model) if mu > 0 and n_seeds else {}
    share = int(0.4 * budget) // max(len(planes), 1)  # each plane's share of the tones stage
    if share < 64 + popsize:
        planes = {}

    def tones(rng):
        return _tones_on_sphere(setup, mu, planes, share, counter, rng, popsize=popsize, stop=stop, n_modes=n_modes,
                                v0=v0, w0=w0, omega_max=omega_max)

    settings = dict(mu=mu, v0=v0, w0=w0, n_modes=n_modes, omega_max=omega_max, T=setup.T, dt=setup.dt,
                    compensate=setup.compensate, budget=budget, seed=seed, popsize=popsize, **setup_settings(setup))
    bounds = [(-1.5, 1.5)] * 6 + [(0.0, 1.0)] * (6 * n_modes)
    return minimize(objective, known, bounds, budget, seed, popsize, counter, setup, settings,
                    stop_below=0.0 if stop else None, prelude=tones if planes else None)


def _tones_on_sphere(setup, mu, planes, share, counter, rng, *, popsize, stop, n_modes, v0, w0, omega_max):
    """:func:`worst_wind`'s first stage: tones with x0 on the sphere |x0| = mu in each channel's plane.

    Each plane spends ``share`` runs: its 64 tones (:func:`_first_tones`), then CMA-ES from the best
    tone of each frequency. Returns the best tone of each plane as a point (u, q) of the joint search,
    best first (with ``stop``, the planes end at the first counterexample).
    """
    lifted = []
    for block in planes.values():
        def margin(Z, block=block):
            D = _tone_directions(block, Z)
            x0s = mu * D / np.linalg.norm(D, axis=1, keepdims=True)
            winds = [_tone_wind(z, n_modes, v0, w0, omega_max) for z in Z]
            res = setup.runs(x0s, winds)
            m = setup.score(res)
            counter.take(m, x0s, res, winds)
            return m

        stop_runs = counter.runs + share
        Z = _first_tones(rng)
        m = margin(Z)
        starts = sorted(_best_of_each_frequency(m), key=lambda i: m[i])
        best, f = Z[starts[0]], m[starts[0]]
        if not (stop and f < 0):
            z, fz = cma_minimize(margin, [Z[i] for i in starts], 0.2, counter, rng, popsize, lower=TONE_LOWER,
                                 upper=TONE_UPPER, stop_below=0.0 if stop else None, stds=TONE_STEPS, stop_runs=stop_runs)
            if z is not None and fz < f:
                best, f = z, fz
        d = _tone_directions(block, best[None])[0]
        lifted.append((f, np.r_[d / np.linalg.norm(d), _sine_q(_tone_sine(best), n_modes)]))
        if stop and f < 0:
            break
    return np.array([q for _, q in sorted(lifted, key=lambda c: c[0])]).reshape(-1, 6 + 6 * n_modes)


def _wind_seeds(n: int, n_modes: int, guess) -> np.ndarray:
    """Search points (u, q) of single-sine winds of full amplitude, their frequencies spread on a log scale.

    In q's layout (axis, (a, Omega, phi), mode), scaled to [0, 1] as :func:`searched_wind` reads it: a = 1 for
    the first mode and 0 for the others (0.5), frequencies OMEGA_MIN (omega_max / OMEGA_MIN)^(k / n) for
    k = 1..n, phase 0 on both axes; u is ``guess`` on the unit sphere or each axis in turn.
    """
    u = np.tile(axis_points(), (n // 12 + 1, 1))[:n] if guess is None else np.tile(guess / np.linalg.norm(guess), (n, 1))
    q = np.full((n, 2, 3, n_modes), 0.5)
    q[:, :, 0, 0] = 1.0
    q[:, :, 1, 0] = (np.arange(1, n + 1) / n)[:, None]
    q[:, :, 2, :] = 0.0
    return np.hstack([u, q.reshape(n, -1)])


def bisect(fails, d, lo, hi, rtol: float):
    """Narrow each bracket [lo_i, hi_i] along direction d_i, hi_i failing and lo_i not, to a relative width ``rtol``.

    Parameters
    ----------
    fails : callable
        ``fails(x0s, index)``: which of the runs from ``x0s`` (the directions ``index`` at their
        midpoints) fail; every direction still too wide is one run of each call.
    d : ndarray (M, 6)
        Unit directions.
    lo, hi : array_like (M,)
        The brackets.
    rtol : float
        Their final relative width.

    Returns
    -------
    (ndarray, ndarray)
        The final brackets' lower and upper ends.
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


@claim_setup
def failure_radius(setup: ClaimSetup, directions, *, r_max: float = 1.5, rtol: float = 1e-4,
                   scan: int = 16) -> np.ndarray:
    """Along each unit direction, the smallest radius whose run fails the claim by 2T (``inf``: none up to r_max).

    A scan of ``scan`` radii up to ``r_max`` finds the first failing one (failure need not be
    monotone along a ray: the scan guards against bisecting over a stable island), then bisection
    narrows [previous, first] to a relative width ``rtol``, every direction of the batch in one
    ensemble call per step. With the stabilization claim a run fails when it diverges.

    Parameters
    ----------
    %(claim_setup)s
    directions : array_like (M, 6)
        Normalized here.
    r_max : float
        The largest radius scanned.
    rtol : float
        Relative width of the final bracket; its upper end is returned.
    scan : int
        Radii of the first scan.

    Returns
    -------
    ndarray (M,)
        The upper end of each final bracket (a radius whose run fails), ``inf`` where none did.
    """
    d = check.array("directions", directions, (None, 6))
    norms = np.linalg.norm(d, axis=1)
    if d.shape[0] == 0 or np.any(norms == 0):
        raise ValueError("directions must hold at least one non-zero direction")
    d = d / norms[:, None]
    r_max, rtol = check.positive("r_max", r_max), check.in_range("rtol", rtol, 0.0, 1.0)
    scan = check.integer("scan", scan, minimum=1)
    M = d.shape[0]
    grid = r_max * np.arange(1, scan + 1) / scan
    # the whole scan is one ensemble: a call of few lanes costs nearly what a call of many does
    div = setup.fails((grid[:, None, None] * d[None]).reshape(-1, 6)).reshape(scan, M)
    first = np.where(div.any(axis=0), div.argmax(axis=0), -1)
    out = np.full(M, np.inf)
    todo = np.flatnonzero(first >= 0)
    if todo.size:
        lo = np.where(first > 0, grid[np.maximum(first - 1, 0)], 0.0)[todo]
        _, out[todo] = bisect(lambda x0s, i: setup.fails(x0s), d[todo], lo, grid[first[todo]], rtol)
    return out


#: Relative distance of the two runs that confirm a failure radius (:attr:`FailureRadius.checked`).
CHECK_RTOL = 1e-3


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
        Wall time (not saved: build/timings/).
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
    knife_edges : tuple of float, optional
        Smaller radii the search found failing whose run at ``(1 + 1e-3)`` of them holds: failing
        sets along a ray thinner than the check, passed over for the best confirmed one (None:
        there were none).
    interrupted : bool
        Cut short (Ctrl-C): the best so far is kept.
    settings : dict
        What the search was run with.
    setup : ClaimSetup
        The claim set-up it searched (not saved): what a recheck reruns.
    """

    radius: float
    direction: np.ndarray
    runs: int
    seconds: float = unsaved()
    history: list = field(default_factory=list)
    wind: SinusoidalWind | None = optional(default=None, repr=False)
    bracket: tuple = (math.nan, math.nan)
    checked: dict = field(default_factory=dict)
    knife_edges: tuple | None = optional(default=None)
    interrupted: bool = False
    settings: dict = field(default_factory=dict)
    setup: ClaimSetup | None = unsaved(default=None, repr=False, compare=False)

    @property
    def x0(self) -> np.ndarray:
        """The failing initial condition: ``radius (1 + CHECK_RTOL)`` along ``direction``."""
        return self.radius * (1 + CHECK_RTOL) * np.asarray(self.direction)

    @property
    def claim(self) -> str:
        """The claim whose failure was searched."""
        return self.settings["claim"]

    @property
    def margin(self) -> float:
        """The margin of the run at :attr:`x0` (:attr:`checked`'s ``above``; NaN when no failure was found)."""
        return self.checked.get("above", math.nan)

    @property
    def counterexample(self) -> bool:
        """Whether a failing run was found and confirmed."""
        return bool(self.checked) and self.margin < 0


@claim_setup
def smallest_failure_radius(setup: ClaimSetup, *, wind=None, budget: int = 4000, seed: int = 0,
                            progress: bool = False, seeds=None, r_max: float = 1.5, rtol: float = 1e-4,
                            popsize: int = 16, v0: float = 0.6, w0: float = 0.6, n_modes: int = 4,
                            omega_max: float = 20.0) -> FailureRadius:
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

    With ``wind="V"`` the search runs in three stages, each from the best point of the one before.
    The worst wind of eq. (31) is one resonant tone: the parametric term w_x x1 of g1 pumps channel
    (x1, x2) near twice its frequency, in a band a few tenths of a per cent wide at the edge. So
    the first stage, 70 % of the budget, searches single tones of full amplitude with x0 in one
    channel's plane (:func:`~stewart.falsify.channels`; five coordinates instead of nine), and
    races its best starting frequencies by successive halving. The second, to 85 %, searches a
    single sine with any direction. The last searches every wind of ``n_modes`` sines per axis.
    Each descent's first step is scaled per coordinate: a frequency step of a few per cent, a
    phase step of a tenth of a turn. After each failure found, the next step starts from twice the
    spread that found it.

    Where one equation is driven by both wind axes (the derived model: alpha'' = -5.196 (w_x x1 +
    w_y x3), and its wind enters only through the state), the worst wind has a frequency per axis,
    and at one radius the failing winds are a few in thousands with the survivors' peaks flat
    between them (docs/performance.md). There the first stage, 80 % of the budget, searches tones
    with a frequency per axis in the plane of the states the wind multiplies, ranked first by the
    least of a few radii at which each fails (:meth:`_RadiusSearch.screen_pairs`), and the last
    searches every wind. With ``margin="settle"`` in the set-up the survivors are ranked by how
    long they took to settle as well (:func:`margins`).

    Parameters
    ----------
    %(claim_setup)s
    wind : None, SinusoidalWind or "V"
        The set-up's wind (None), a given one, or ``"V"``: the wind is searched jointly with the
        direction, over the winds :func:`wind_in_V` makes (``v0``, ``w0``, ``n_modes``,
        ``omega_max``), the first population holding single sines of full amplitude across the
        frequencies (:func:`worst_wind`'s seeds).
    budget : int
        Simulations to spend (the final bisection and check may add a few dozen).
    seed : int
        Seed of the first population and of CMA-ES.
    progress : bool
        A tqdm bar (Ctrl-C stops the search and keeps the best so far).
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
    if not searched and wind is not None:
        setup = setup.replace(wind=wind)
    search = _RadiusSearch(setup, searched, budget=check.integer("budget", budget, minimum=1),
                           seed=check.integer("seed", seed, minimum=0), progress=check.boolean("progress", progress),
                           r_max=check.positive("r_max", r_max),
                           rtol=check.in_range("rtol", rtol, 0.0, CHECK_RTOL, closed=(False, True)),
                           popsize=check.integer("popsize", popsize, minimum=2), v0=check.positive("v0", v0),
                           w0=check.positive("w0", w0), n_modes=check.integer("n_modes", n_modes, minimum=1),
                           omega_max=check.positive("omega_max", omega_max), extra=check_seeds(seeds))
    return search.run()


@dataclass
class _Front:
    """One descent of :class:`_RadiusSearch`: its space, best point, radius and eta."""

    space: str
    z: np.ndarray
    r: float
    eta: float = 0.03
    stds: np.ndarray | None = None


class _RadiusSearch:
    """:func:`smallest_failure_radius`'s state: the best failure radius so far, and the spaces it descends.

    The spaces are maps z = (u, ...) -> (direction, wind): ``directions`` (the set-up's wind), and with the
    wind searched first the ``tones<k>`` of each two-state channel (z = (a, b, frequency, phase_x,
    phase_y): x0 along a e_i + b e_j, one sine of full amplitude on both axes: the resonances a search
    must find), then ``sines`` (the same tone with any direction u), then ``winds`` (every wind of
    n_modes sines per axis). Where one equation is driven by both wind axes, the tones spaces are
    ``pair<i><j>`` instead, one per plane of :func:`_two_axis_planes` (z = (a, b, f_x, f_y, phase_x,
    phase_y): a frequency per axis), followed by ``winds``.
    """

    def __init__(self, setup, searched, *, budget, seed, progress, r_max, rtol, popsize, v0, w0, n_modes, omega_max,
                 extra):
        self.setup, self.searched, self.extra = setup, searched, extra
        self.budget, self.seed, self.r_max, self.rtol, self.popsize = budget, seed, r_max, rtol, popsize
        self.v0, self.w0, self.n_modes, self.omega_max = v0, w0, n_modes, omega_max
        check_budget(budget, 6 + (3 if searched else 0), popsize)
        self.counter = Budget(budget, progress,
                              f"smallest failure radius ({setup.claim}{', wind in V' if searched else ''})")
        self.rng = np.random.default_rng(seed)
        self.r, self.z, self.space, self.bracket, self.history = math.inf, None, None, (math.nan, math.nan), []
        self.found = []  # every improvement: (space, z, bracket), the final check's fallbacks
        self.dims = {"directions": 6, "sines": 9, "winds": 6 + 6 * n_modes}
        # a tone in a channel's plane: z = (a, b, frequency, phase_x, phase_y), x0 along a e_i + b e_j; where one
        # equation is driven by both wind axes, a frequency per axis, z = (a, b, f_x, f_y, phase_x, phase_y), in the
        # planes of the states the wind multiplies there instead
        cross = _two_axis_planes(setup.model)
        self.per_axis = bool(cross)
        self.planes = {f"pair{i}{j}": (i, j) for i, j in cross} if cross else _tone_planes(setup.model)
        self.dims.update(dict.fromkeys(self.planes, 6 if self.per_axis else 5))

    def direction_of(self, space, Z):
        """The (unnormalized) directions of search points Z (m, dim) in ``space``."""
        if space in self.planes:
            return _tone_directions(self.planes[space], Z)
        return Z[:, :6]

    def unit_direction(self, space, z) -> np.ndarray:
        """The unit direction of search point z in ``space``."""
        d = self.direction_of(space, z[None])[0]
        return d / np.linalg.norm(d)

    def lift(self, space, z):
        """Search point z of a tones space as the same point of the sines space (its phases wrapped into [0, 1)),
        or, with a frequency per axis, of the winds space."""
        if self.per_axis:
            return np.r_[self.direction_of(space, z[None])[0], _tone_q(z, self.n_modes)]
        return np.r_[self.direction_of(space, z[None])[0], _tone_sine(z)]

    def wind_of(self, space, z):
        """The wind of search point z in ``space`` (the set-up's, unless the wind is searched)."""
        if space == "directions":
            return self.setup.wind
        if space in self.planes:
            return _tone_wind(z, self.n_modes, self.v0, self.w0, self.omega_max)
        q = _sine_q(z[6:], self.n_modes) if space == "sines" else z[6:]
        return searched_wind(q, self.v0, self.w0, self.omega_max)

    def margins(self, space, Z, radii, record=True):
        """The margins of the runs from radii * direction(Z), each under its wind; counted on the budget."""
        D = self.direction_of(space, Z)
        D = D / np.linalg.norm(D, axis=1, keepdims=True)
        winds = [self.wind_of(space, z) for z in Z] if self.searched else None
        x0s = np.asarray(radii, dtype=float).reshape(-1, 1) * D
        res = self.setup.runs(x0s, winds)
        m = self.setup.score(res)
        self.counter.take(m, x0s, res, winds, record=record)
        return m

    def radius_of(self, space, z, lo, hi, width):
        """Bisect search point z between lo (holds) and hi (fails), to the relative ``width``."""
        while lo > 0 and self.margins(space, z[None], [lo], record=False)[0] < 0:  # the lower end fails too
            hi, lo = lo, (lo * 0.5 if lo > 1e-3 * self.r_max else 0.0)
        d = self.unit_direction(space, z)[None]
        lo, hi = bisect(lambda x0s, i: self.margins(space, np.repeat(z[None], len(i), 0), np.linalg.norm(x0s, axis=1),
                                                    record=False) < 0, d, [lo], [hi], width)
        return float(lo[0]), float(hi[0])

    def improve(self, space, z, lo, hi, width, front=None):
        """Bisect z; keep it as ``front``'s best (a :class:`_Front`) and the search's when its radius is smaller."""
        lo, hi = self.radius_of(space, z, lo, hi, width)
        if front is not None and hi < front.r:
            front.z, front.r = z.copy(), hi
        if hi < self.r:
            self.r, self.z, self.space, self.bracket = hi, z.copy(), space, (lo, hi)
            self.history.append((self.counter.runs, hi))
            self.found.append((space, self.z, self.bracket))

    def bounds(self, space):
        """The box of ``space``: directions and wrapped phases free, the rest in [0, 1]."""
        if space in self.planes:
            return (PAIR_LOWER, PAIR_UPPER) if self.per_axis else (TONE_LOWER, TONE_UPPER)
        dim = self.dims[space]
        return np.r_[np.full(6, -np.inf), np.zeros(dim - 6)], np.r_[np.full(6, np.inf), np.ones(dim - 6)]

    def steps(self, space):
        """CMA-ES's first step per coordinate of ``space``, relative to 0.2: the directions 1, a wind's
        coordinates as :data:`TONE_STEPS` scales them (amplitudes 0.5)."""
        if space in self.planes:
            return PAIR_STEPS if self.per_axis else TONE_STEPS
        if space == "directions":
            return np.ones(6)
        if space == "sines":
            return np.r_[np.ones(6), TONE_STEPS[2:]]
        return np.r_[np.ones(6), np.tile(np.repeat([0.5, TONE_STEPS[2], TONE_STEPS[3]], self.n_modes), 2)]

    def advance(self, front, stop_runs):
        """Descend ``front``: CMA-ES at rho = r (1 - eta) from its point; a failure found there is bisected for
        its new r, none halves eta. Ends when eta < rtol or at ``stop_runs``.

        CMA-ES's first step is 0.2 times :meth:`steps`. After a failure is found, the next step
        starts from twice the spread that found it, within 1 % to 100 % of :meth:`steps`, so the
        next radius does not relearn a resonance's width from scratch.
        """
        space, popsize = front.space, self.popsize
        lower, upper = self.bounds(space)
        base = self.steps(space)
        while front.eta >= self.rtol and self.counter.runs + popsize <= stop_runs:
            rho = front.r * (1 - front.eta)
            spread = []
            stds = front.stds if front.stds is not None else base
            z, f = cma_minimize(lambda Zs: self.margins(space, Zs, np.full(len(Zs), rho)), [front.z], 0.2, self.counter,
                                self.rng, popsize, lower=lower, upper=upper, stop_below=0.0, stds=stds,
                                stop_runs=stop_runs, spread=spread)
            if z is not None and f < 0:  # the next rho starts from twice the spread that found this failure
                front.stds = np.clip(2.0 * spread[0], 0.01 * base, base)
                self.improve(space, z, rho * (1 - 2 * front.eta), rho, max(self.rtol, min(front.eta, 1e-2) / 4), front)
            else:
                front.eta /= 2

    def descend(self, space, Z, stop_runs):
        """The first population Z at r_max (its earliest failures bisected), then :meth:`advance` from the best."""
        r_max, popsize = self.r_max, self.popsize
        lower, upper = self.bounds(space)
        if len(Z):
            m0 = self.margins(space, Z, np.full(len(Z), min(r_max, self.r)))
            failing = np.flatnonzero(m0 < 0)
            for i in failing[np.argsort(m0[failing], kind="stable")][:3]:  # the earliest failures
                self.improve(space, Z[i], 0.5 * min(r_max, self.r), min(r_max, self.r), 1e-2)
            if self.z is None:  # nothing fails at r_max yet: search there first
                z, f = cma_minimize(lambda Zs: self.margins(space, Zs, np.full(len(Zs), r_max)), best_starts(Z, m0),
                                    0.25, self.counter, self.rng, popsize, lower=lower, upper=upper, stop_below=0.0,
                                    stop_runs=stop_runs)
                if z is not None and f < 0:
                    self.improve(space, z, 0.5 * r_max, r_max, 1e-2)
        if self.z is not None and self.space == space:
            self.advance(_Front(space, self.z, self.r), stop_runs)

    def tones(self, stop_runs):
        """Single tones in the planes of :meth:`screen_tones` or :meth:`screen_pairs`, raced by successive halving.

        A resonance is narrow and the plant has several (a tone near a channel's frequency, one near
        twice it), and the one that fails earliest at r_max need not fail from the smallest radius;
        so the best points of the screen are bisected, and the smallest of them are descended
        (:meth:`advance`) side by side in rounds, the worse half dropped after each, the last until
        the stage's ``stop_runs``: up to four, one for each 200 runs left after the screen (a descent
        needs a few hundred runs to find a resonance's floor).
        """
        screened = self.screen_pairs(stop_runs) if self.per_axis else self.screen_tones(stop_runs)
        n_fronts = min(4, max(1, (stop_runs - self.counter.runs) // 200))
        fronts = []
        for _, space, z, lo, hi in sorted(screened, key=lambda c: c[0])[:2 * n_fronts]:
            front = _Front(space, z, math.inf)
            self.improve(space, z, lo, hi, 1e-2, front)
            fronts.append(front)
        fronts = sorted(fronts, key=lambda f: f.r)[:n_fronts]
        while fronts:
            share = (stop_runs - self.counter.runs) // (len(fronts) if len(fronts) == 1 else 2 * len(fronts))
            for front in fronts:
                self.advance(front, min(stop_runs, self.counter.runs + share))
            fronts = sorted(fronts, key=lambda f: f.r)[:len(fronts) // 2]
        if self.space in self.planes:
            self.z, self.space = self.lift(self.space, self.z), "winds" if self.per_axis else "sines"

    def screen_tones(self, stop_runs) -> list:
        """One tone shared by both axes in each channel's plane (:func:`~stewart.falsify.channels`).

        Each plane's first population (:func:`_first_tones`: 16 frequencies) runs at r_max, and the
        earliest failure of each frequency is kept: ``(margin, space, z, r_max / 2, r_max)``.
        """
        screened = []
        for space in self.planes:
            if self.counter.runs + 64 > stop_runs:  # a small budget screens the first planes only
                break
            Z = _first_tones(self.rng)
            m = self.margins(space, Z, np.full(len(Z), self.r_max))
            screened += [(float(m[i]), space, Z[i], 0.5 * self.r_max, self.r_max)
                         for i in _best_of_each_frequency(m) if m[i] < 0]
        return screened

    def screen_pairs(self, stop_runs) -> list:
        """Tones with a frequency per axis in each plane of the states the wind multiplies, ranked by radius.

        Where the wind enters only through the state, one (x0, wind) fails from a radius that varies
        with the tones' frequencies and phases over a factor of several, and at one radius the
        failing ones are a few in thousands (docs/performance.md): a margin at r_max does not say
        which will fail from the smallest. So each of :data:`PAIR_SCREEN_SHARE` of the budget's
        uniform points (its direction in the plane, two frequencies, two phases) runs at each of
        :data:`PAIR_SCREEN_RADII` (times r_max), all in one ensemble per plane, and each failing
        point is ranked by the least radius at which it fails, then by its margin there: ``((r,
        margin), space, z, the radius below, r)``. Where the wind enters only through the state (Gw = 0)
        the loop is odd in (x, x-hat), so directions d and -d are one, and the angle in the plane is
        drawn in [0, pi); in [0, 2 pi) otherwise.
        """
        radii = self.r_max * PAIR_SCREEN_RADII
        span = np.pi if not np.any(self.setup.model.Gw) else 2.0 * np.pi
        screened = []
        for space in self.planes:
            n = min(int(PAIR_SCREEN_SHARE * self.budget), stop_runs - self.counter.runs) // len(radii)
            if n < 1:
                break
            angle = self.rng.uniform(0.0, span, n)
            Z = np.column_stack([np.cos(angle), np.sin(angle), self.rng.uniform(size=(n, 4))])
            m = self.margins(space, np.repeat(Z, len(radii), axis=0), np.tile(radii, n)).reshape(n, len(radii))
            for i in np.flatnonzero(np.any(m < 0, axis=1)):
                j = int(np.argmax(m[i] < 0))
                screened.append(((radii[j], float(m[i, j])), space, Z[i], radii[j - 1] if j else 0.5 * radii[0],
                                 radii[j]))
        return screened

    def confirm(self, space, z, r) -> dict:
        """The margins of the runs at r (1 + CHECK_RTOL) and r (1 - CHECK_RTOL) along search point z."""
        m = self.margins(space, np.repeat(z[None], 2, 0), [r * (1 + CHECK_RTOL), r * (1 - CHECK_RTOL)], record=False)
        return {"above": float(m[0]), "below": float(m[1]), "rtol": CHECK_RTOL}

    def final_bracket(self):
        """The final bracket along the best point, to ``rtol``, its confirmation (:meth:`confirm`), and the
        knife edges passed over.

        Where the run at radius (1 - CHECK_RTOL) fails too (holes along the ray: its failing set
        starts lower down), the ray is bisected again from 0; still failing there is refused. Where
        the run at radius (1 + CHECK_RTOL) holds, the failing set along the ray is thinner than the
        check (a knife edge: the counterexample, the run at radius (1 + CHECK_RTOL), would hold), and the
        improvements before it are tried in turn, best first; the first confirmed one is the result
        (none: the best, unconfirmed).
        """
        edges, best = [], None
        for space, z, bracket in reversed(self.found):
            if bracket[1] - bracket[0] > self.rtol * bracket[1]:
                bracket = self.radius_of(space, z, *bracket, self.rtol)
            checked = self.confirm(space, z, bracket[1])
            if checked["below"] < 0:
                bracket = self.radius_of(space, z, 0.0, bracket[1] * (1 - CHECK_RTOL), self.rtol)
                checked = self.confirm(space, z, bracket[1])
                if checked["below"] < 0:
                    raise RuntimeError(f"smallest_failure_radius: along the direction found the claim fails at "
                                       f"{bracket[1] * (1 - CHECK_RTOL):.6g} too, with holes below it")
            best = best or (space, z, bracket, checked)
            if checked["above"] < 0:
                self.space, self.z = space, z
                return bracket, checked, tuple(edges) or None
            edges.append(bracket[1])
        self.space, self.z, bracket, checked = best  # none is confirmed: the best, as it stands
        return bracket, checked, None

    def run(self) -> FailureRadius:
        """The search, then its final bracket and check (Ctrl-C keeps the best so far, unchecked)."""
        t0 = time.perf_counter()
        interrupted = False
        try:
            known = np.vstack([axis_points(), *(() if self.extra is None else (self.extra,))])
            if not self.searched:
                self.descend("directions", _first_directions(known, self.popsize, self.rng), self.budget)
            elif self.per_axis:  # tones with a frequency per axis in the planes, then every wind
                self.tones(int(0.8 * self.budget))
                self.descend("winds", np.zeros((0, self.dims["winds"])), self.budget)
            else:  # tones in the channels' planes; single sines along the seeds (or the axes); then every wind
                self.tones(int(0.7 * self.budget))
                self.descend("sines", _first_sines(known[12:] if self.extra is not None else known, self.rng),
                             int(0.85 * self.budget))
                if self.z is not None:
                    self.z, self.space = np.r_[self.z[:6], _sine_q(self.z[6:], self.n_modes)], "winds"
                self.descend("winds", np.zeros((0, self.dims["winds"])), self.budget)
        except KeyboardInterrupt:
            interrupted = True
        checked, radius, bracket, edges = {}, self.r, self.bracket, None
        if self.z is not None and not interrupted:
            bracket, checked, edges = self.final_bracket()
            radius = bracket[1]
        self.counter.close()
        z, setup = self.z, self.setup
        settings = dict(T=setup.T, dt=setup.dt, compensate=setup.compensate, budget=self.budget, seed=self.seed,
                        claim=setup.claim, r_max=self.r_max, rtol=self.rtol, popsize=self.popsize,
                        wind="V" if self.searched else setup.wind_label,
                        **(dict(v0=self.v0, w0=self.w0, n_modes=self.n_modes, omega_max=self.omega_max)
                           if self.searched else {}), **setup_settings(setup))
        direction = np.full(6, np.nan) if z is None else self.unit_direction(self.space, z)
        return FailureRadius(radius=float(radius), direction=direction,
                             runs=self.counter.runs, seconds=time.perf_counter() - t0, history=self.history,
                             wind=self.wind_of(self.space, z) if z is not None else setup.wind,
                             bracket=tuple(float(b) for b in bracket), checked=checked, interrupted=interrupted,
                             knife_edges=None if edges is None else tuple(float(e) for e in edges),
                             settings=settings, setup=setup)


def _first_directions(known, popsize: int, rng) -> np.ndarray:
    """The first population of a direction search: the ``known`` directions, then Gaussian (uniform on the sphere)."""
    first = first_population(6, popsize)
    Z = rng.normal(size=(first, 6))
    Z[:min(first, len(known))] = known[:first]
    return Z


#: CMA-ES's first step in a tones space, per coordinate, relative to its 0.2: the direction in the plane (a, b),
#: the frequency on its log scale (a unit there spans omega_max / OMEGA_MIN = 400 in omega, so 0.1 x 0.2 is
#: about 13 % of omega: the few per cent of a resonance's width), the two phases (0.1 of a turn).
TONE_STEPS = np.array([1.0, 1.0, 0.1, 0.5, 0.5])
#: The box of a tones space: the direction and the wrapped phases free, the frequency in [0, 1].
TONE_LOWER, TONE_UPPER = np.array([-np.inf, -np.inf, 0.0, -np.inf, -np.inf]), np.array([np.inf, np.inf, 1.0, np.inf, np.inf])
#: The same with a frequency per axis, z = (a, b, f_x, f_y, phase_x, phase_y).
PAIR_STEPS = np.array([1.0, 1.0, 0.1, 0.1, 0.5, 0.5])
PAIR_LOWER = np.array([-np.inf, -np.inf, 0.0, 0.0, -np.inf, -np.inf])
PAIR_UPPER = np.array([np.inf, np.inf, 1.0, 1.0, np.inf, np.inf])
#: The radii (times r_max) at which :meth:`_RadiusSearch.screen_pairs` runs each point, and the share of the
#: budget its points take.
PAIR_SCREEN_RADII = np.geomspace(0.25, 1.0, 5)
PAIR_SCREEN_SHARE = 0.32


def _tone_planes(model) -> dict:
    """The tones spaces of a model: ``{"tones<k>": (i, j)}`` for each two-state channel (:func:`channels`)."""
    return {f"tones{k}": block for k, block in enumerate(b for b in channels(model) if len(b) == 2)}


def _tone_directions(block, Z) -> np.ndarray:
    """The (unnormalized) directions a e_i + b e_j of tones points Z (m, 5) in the plane ``block`` = (i, j)."""
    D = np.zeros((len(Z), 6))
    D[:, block] = Z[:, :2]
    return D


def _tone_wind(z, n_modes: int, v0: float, w0: float, omega_max: float) -> SinusoidalWind:
    """The wind of tones point z: one sine of full amplitude on both axes."""
    return searched_wind(_tone_q(z, n_modes), v0, w0, omega_max)


def _tone_q(z, n_modes: int) -> np.ndarray:
    """The search point q (:func:`searched_wind`) of tones point z: one frequency (5 coordinates) or one per axis
    (6: z = (a, b, f_x, f_y, phase_x, phase_y)), full amplitude, the phases wrapped into [0, 1)."""
    if len(z) == 5:
        return _sine_q(_tone_sine(z), n_modes)
    q = np.full((2, 3, n_modes), 0.5)
    q[:, 0, 0] = 1.0
    q[:, 1, 0] = np.clip(z[2:4], 0.0, 1.0)
    q[:, 2, :] = 0.0
    q[:, 2, 0] = z[4:6] % 1.0
    return q.ravel()


def _two_axis_planes(model) -> list:
    """The planes (i, j) of the states the wind multiplies in an equation driven by both axes.

    Where one equation reads w_x x_i + w_y x_j (eq. (2)'s bilinear part Gwx, i != j), the two axes'
    frequencies beat in it, and the worst wind need not be one tone shared by both: the derived model's
    alpha'' = -5.196 (w_x x1 + w_y x3). Eq. (31) has no such equation (each is driven by one axis).
    """
    planes = set()
    for row in range(model.Gwx.shape[1]):
        cx, cy = np.flatnonzero(model.Gwx[0, row]), np.flatnonzero(model.Gwx[1, row])
        planes.update((min(i, j), max(i, j)) for i in cx for j in cy if i != j)
    return sorted((int(i), int(j)) for i, j in planes)


def _tone_sine(z) -> np.ndarray:
    """A tones point's sine (frequency, phase_x, phase_y) as :func:`_sine_q` reads it, its phases wrapped into [0, 1)."""
    return np.r_[z[2], z[3:5] % 1.0]


def _best_of_each_frequency(m) -> list:
    """The index of the least margin among each frequency's four points of a :func:`_first_tones` population."""
    return [k + int(np.argmin(m[k:k + 4])) for k in range(0, len(m), 4)]


def _first_tones(rng) -> np.ndarray:
    """The first population of a tones space: 16 frequencies, each at 4 random angles in the plane and phases."""
    angle = rng.uniform(0.0, 2.0 * np.pi, 64)
    return np.column_stack([np.cos(angle), np.sin(angle), np.repeat(np.arange(1, 17) / 16, 4), rng.uniform(size=(64, 2))])


def _first_sines(directions, rng) -> np.ndarray:
    """The first population of a single-sine search: 16 frequencies x 4 random phases, along ``directions``."""
    freq = np.repeat(np.arange(1, 17) / 16, 4)
    return np.column_stack([np.resize(directions, (64, 6)), freq, rng.uniform(size=(64, 1)).repeat(2, axis=1)])


def _sine_q(f, n_modes: int) -> np.ndarray:
    """The search point q (:func:`searched_wind`) of one sine of full amplitude on both axes.

    ``f`` = (frequency, phase_x, phase_y) in [0, 1]^3: the frequency on the searches' log scale, the
    phases as fractions of a turn; the other modes have zero amplitude.
    """
    q = np.full((2, 3, n_modes), 0.5)
    q[:, 0, 0] = 1.0
    q[:, 1, 0] = np.clip(f[0], 0.0, 1.0)
    q[:, 2, :] = 0.0
    q[:, 2, 0] = np.clip(f[1:3], 0.0, 1.0)
    return q.ravel()
