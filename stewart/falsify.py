"""Where the paper's universal claims break: signed margins, and worst-case searches over them.

The paper claims, for *every* x0 in the ball |x0| <= mu and *every* wind w in the set V of eq. (2),
that the compensated loop of Section VI stabilizes the platform and that observer (14) identifies
the perturbation (eq. (17)). A claim becomes a signed *margin* of one run: positive when it holds,
with room; negative when it fails. The searches here minimize a margin over the ball (and over V)
with an optimizer that asks for a whole population at once, and each population is one call of
:func:`stewart.ensemble.simulate_ensemble`, so a search costs what its simulations cost.

Margins (:func:`margins`), for a run to 2T (twice the claim's horizon, so that a slow converger is
not mistaken for a failure):

* *stabilization*: ``log10(BLOWUP / peak)`` when the run stays below ``BLOWUP``, with ``peak`` the
  largest |x_i| or |xhat_i| over the run (``kind="peak"``, what every search uses; ``kind="final"``
  takes |x(2T)|_inf instead); when it diverges at t_d, ``-(1 - t_d / 2T)``, in (-1, 0]: the earlier,
  the worse.
* *identification*: ``log10(id_tol / e)`` with e the largest identification error of observer (14)
  over the steady window (T/2, T) of eq. (17); a run that diverges gets ``DIVERGED_ID`` plus its
  stabilization margin, below any run that does not.

Searches: :func:`worst_initial_condition` (x0 in the ball, CMA-ES from a first population that follows
the plant's structure, :func:`structure_directions`), :func:`worst_wind` (x0 and a wind that lies in V
by construction, jointly),
:func:`failure_radius` (the smallest diverging radius along given directions, batched bisection),
:func:`basin` (failing fraction of uniform samples with a Clopper-Pearson interval) and
:func:`recheck` (a counterexample rerun at dt/2, with the implicit scheme, on the nonlinear plant).
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from . import _validate as check
from . import metrics
from .control import optimize_gains
from .disturbances import SinusoidalWind
from .ensemble import sample_ball, simulate_ensemble
from ._engine import BLOWUP
from .model import LinearModel, derived_model
from .progress import Progress
from .records import Record
from .simulation import SimulationDiverged, simulate, simulate_nonlinear, whole_steps

__all__ = ["CLAIMS", "MARGIN_KINDS", "DIVERGED_ID", "ID_TOL", "Search", "Basin", "SafeRadius", "Slice", "margins", "ball_point",
           "wind_in_V", "structure_directions", "worst_initial_condition", "worst_wind", "failure_radius",
           "smallest_failure_radius",
           "FailureRadius", "CHECK_RTOL", "Profile", "margin_profile", "basin", "longer_horizon",
           "largest_safe_radius", "margin_slice", "perturbation_rate", "recheck"]

#: The claims a margin can be computed for.
CLAIMS = ("stabilization", "identification")
#: Identification tolerance (notebook 05's).
ID_TOL = 1e-2
#: Offset of a diverged run's identification margin: below any run that did not diverge.
DIVERGED_ID = -20.0


@dataclass(frozen=True)
class Search(Record):
    """The outcome of a worst-case search (the run with the smallest margin it found).

    Attributes
    ----------
    claim : str
    x0 : ndarray (6,)
        The worst initial condition found.
    margin : float
        Its margin (negative: a counterexample).
    diverged : bool
        Whether that run diverges by 2T.
    t_diverged : float
        When (normalized time; NaN when it does not).
    runs : int
        Simulations spent.
    history : list of float
        Best margin after each population.
    runs_to_counterexample : int or None
        Simulations spent when the margin first went negative.
    seconds : float
        Wall time of the search.
    interrupted : bool
        Cut short (Ctrl-C): the best so far is kept.
    wind : SinusoidalWind or None
        The wind of the worst run: the one searched (:func:`worst_wind`) or the one given (None:
        Section VI's).
    settings : dict
    """

    claim: str
    x0: np.ndarray
    margin: float
    diverged: bool
    t_diverged: float
    runs: int
    history: list
    runs_to_counterexample: int | None
    seconds: float
    interrupted: bool = False
    wind: SinusoidalWind | None = field(default=None, repr=False)
    settings: dict = field(default_factory=dict)

    @property
    def counterexample(self) -> bool:
        """Whether the worst run found fails the claim (a negative margin)."""
        return self.margin < 0

    def as_dict(self) -> dict:
        """Its numbers as plain values, what a results file holds (wall times aside: build/timings/).

        Returns
        -------
        dict
            Lists, numbers and strings only.
        """
        out = {k: getattr(self, k) for k in ("claim", "margin", "diverged", "t_diverged", "runs", "history",
                                              "runs_to_counterexample", "interrupted", "settings")}
        out["x0"] = np.asarray(self.x0).tolist()
        if self.wind is not None:
            out["wind"] = {k: np.asarray(getattr(self.wind, k)).tolist() for k in ("offset", "amplitude", "omega", "phase")}
        return out


def _check_model(model):
    if not isinstance(model, LinearModel):
        raise TypeError(f"model must be a LinearModel, got {type(model).__name__}")
    return model


def _check_run(model, T, dt, compensate, wind=None):
    """The arguments every search shares, checked before any run (T a whole number of steps: runs go to 2T)."""
    _check_model(model)
    T = check.positive("T", T)
    dt = check.in_range("dt", dt, 0.0, T)
    whole_steps(T, dt)
    _check_wind(wind)
    return model, T, dt, check.boolean("compensate", compensate)


def _check_wind(wind):
    if wind is not None and not isinstance(wind, SinusoidalWind):
        raise TypeError(f"wind must be None (Section VI's) or a SinusoidalWind, got {type(wind).__name__}")
    return wind


#: What a surviving run's stabilization margin measures (:func:`margins`).
MARGIN_KINDS = ("peak", "final")


def margins(res, T: float, claim: str = "stabilization", id_tol: float = ID_TOL, kind: str = "peak") -> np.ndarray:
    """The signed margin of each run of an ensemble run to 2T (module docstring).

    The stabilization claim is the falsification tools' "always |x| < B" with B = ``BLOWUP``:

    * ``kind="peak"`` (what every search uses): ``log10(BLOWUP / peak)`` for a run that survives,
      with ``peak`` the largest |x_i| or |xhat_i| over the run (:attr:`EnsembleResult.peak
      <stewart.ensemble.EnsembleResult.peak>`, the very quantity the divergence test bounds), so it
      orders the survivors by how near they came to the bound; ``-(1 - t_d / 2T)`` for a run that
      diverges at t_d. Both sides meet at 0: a survivor's peak tends to BLOWUP as its divergence time
      tends to 2T. Near the basin's boundary (a separatrix) the two sides meet only within a sliver
      of x0 that shrinks exponentially with the time a run lingers there, so along a ray the margin
      falls from about log10(BLOWUP / 2) to below 0 in one step of any grid (notebook 09, section 3);
      away from it the margin descends toward the failing set where the final one is flat.
    * ``kind="final"`` (the margin before): ``log10(BLOWUP / |x(2T)|_inf)`` for a survivor, the same
      for a diverged run. A converging run's final size says nothing of how near it came to failing:
      most of the ball sits on a plateau at its top (log10(BLOWUP / 1e-300) is capped by the decay).

    The identification claim's margin is ``log10(id_tol / e)``, e the largest identification error of
    observer (14) over the window (T/2, T); a diverged run gets ``DIVERGED_ID`` plus its
    stabilization margin, below any run that did not.

    Parameters
    ----------
    res : EnsembleResult
        From :func:`~stewart.ensemble.simulate_ensemble` with horizon ``2 T`` (and, for
        identification, ``window=(T / 2, T)``).
    T : float
        The claim's horizon.
    claim : {"stabilization", "identification"}
        The claim judged.
    id_tol : float
        The identification tolerance.
    kind : {"peak", "final"}
        What a surviving run's stabilization margin measures (above).

    Returns
    -------
    ndarray (N,)
        Positive where the claim holds, negative where it fails.
    """
    check.choice("claim", claim, CLAIMS)
    kind = check.choice("kind", kind, MARGIN_KINDS)
    T, id_tol = check.positive("T", T), check.positive("id_tol", id_tol)
    if not all(hasattr(res, a) for a in ("diverged", "t_diverged", "x_final", "peak", "metrics")):
        raise TypeError(f"res must be an EnsembleResult of simulate_ensemble, got {type(res).__name__}")
    # a run that diverged at its very last step fails too: its margin is the negative number nearest 0
    late = np.minimum(-(1.0 - np.nan_to_num(res.t_diverged, nan=2 * T) / (2 * T)), -np.nextafter(0.0, 1.0))
    if kind == "peak":
        size = np.nan_to_num(np.asarray(res.peak, dtype=float), nan=BLOWUP, posinf=BLOWUP)
    else:
        size = np.max(np.abs(np.nan_to_num(res.x_final, nan=BLOWUP)), axis=1)
    stab = np.where(res.diverged, late, math.log10(BLOWUP) - np.log10(np.maximum(size, 1e-300)))
    if claim == "stabilization":
        return stab
    err = np.max(np.nan_to_num(res.metrics["third"].identification, nan=np.inf), axis=1)
    with np.errstate(divide="ignore"):  # a diverged run's infinite error: replaced just below
        ident = np.log10(id_tol / np.maximum(err, 1e-300))
    return np.where(res.diverged, DIVERGED_ID + late, ident)


def ball_point(u, mu: float) -> np.ndarray:
    """Points of the box [-1, 1]^6 mapped into the ball |x0| <= mu: u mu / max(1, |u|).

    Inside the unit ball a point is kept as it is; outside it is projected onto the sphere, where
    the worst cases of a growing instability lie, so the optimizer's box covers the ball.

    Parameters
    ----------
    u : array_like (..., 6)
        Finite.
    mu : float
        The ball's radius, > 0.

    Returns
    -------
    ndarray (..., 6)
        The points, each of norm at most ``mu``.
    """
    mu = check.positive("mu", mu)
    u = check.array("u", u, (None,) * max(np.ndim(u), 1))
    if u.shape[-1] != 6:
        raise ValueError(f"u must have shape (..., 6), got shape {u.shape}")
    return mu * u / np.maximum(1.0, np.linalg.norm(u, axis=-1, keepdims=True))


def wind_in_V(p, v0: float, w0: float, omega_max: float) -> SinusoidalWind:
    """The wind of parameters ``p`` in [0, 1]^(6 M) mapped onto the set V of eq. (2), by construction.

    Per axis, v(t) = s sum_m a_m sin(Omega_m t + phi_m) with a_m in [-1, 1], Omega_m in
    [0, omega_max] and phi_m in [0, 2 pi]; the scale s = min(v0 / sum|a|, w0 / sum |a| Omega)
    makes |v| <= v0 and |w| = |dv/dt| <= w0 hold at every instant. V bounds v and w but not
    dw/dt: Omega up to ``omega_max`` lets the search find what that admits.

    Parameters
    ----------
    p : array_like (6 M,)
        (a, Omega, phi) of the x modes, then of the y modes, each scaled to [0, 1].
    v0, w0 : float
        The bounds of V.
    omega_max : float
        Largest angular frequency (per unit of normalized time).

    Returns
    -------
    SinusoidalWind
        M sinusoids per axis, no constant part: its v and w = dv/dt stay within v0 and w0.
    """
    v0, w0, omega_max = check.positive("v0", v0), check.positive("w0", w0), check.positive("omega_max", omega_max)
    p = check.array("p", p, (None,))
    if p.size == 0 or p.size % 6 or np.any((p < 0) | (p > 1)):
        raise ValueError(f"p must hold 6 M numbers in [0, 1] (M modes per axis), got {p.size} numbers "
                         f"in [{p.min(initial=np.nan):g}, {p.max(initial=np.nan):g}]")
    p = p.reshape(2, 3, -1)
    a = 2.0 * p[:, 0] - 1.0
    om = omega_max * p[:, 1]
    ph = 2.0 * np.pi * p[:, 2]
    s1 = np.abs(a).sum(axis=1, keepdims=True)
    s2 = (np.abs(a) * om).sum(axis=1, keepdims=True)
    s = np.minimum(v0 / np.maximum(s1, 1e-300), w0 / np.maximum(s2, 1e-300))
    c = s * a  # v = sum c sin(Om t + phi), so w = sum (c Om) sin(Om t + phi + pi/2)
    return SinusoidalWind(offset=np.zeros(2), amplitude=c * om, omega=om, phase=ph + np.pi / 2)


class _Budget:
    """Counts simulations, keeps the best run, and records the best margin after each population."""

    def __init__(self, budget: int, progress: bool, desc: str):
        self.budget, self.runs, self.best, self.history, self.first = budget, 0, None, [], None
        self.bar = Progress(budget, desc, progress)

    @property
    def left(self) -> int:
        return self.budget - self.runs

    def take(self, margin, x0s, res, winds=None, record: bool = True):
        """Count a population's runs; with ``record``, keep its best run if it is the best so far."""
        self.runs += len(margin)
        if record:
            i = int(np.argmin(margin))
            if self.best is None or margin[i] < self.best[0]:
                self.best = (float(margin[i]), x0s[i].copy(), bool(res.diverged[i]), float(res.t_diverged[i]),
                             None if winds is None else winds[i])
            if self.first is None and self.best[0] < 0:
                self.first = self.runs
            self.history.append(self.best[0])
        self.bar.update(len(margin), "" if self.best is None else f"best margin {self.best[0]:.3g}")

    def close(self):
        self.bar.close()


def _cma(objective, starts, sigma0: float, counter: _Budget, rng, popsize: int, *, lower=None, upper=None,
         patience: int = 6, stop_below: float | None = None):
    """Minimize a batched ``objective`` with CMA-ES (``cma``), from each start in turn.

    Each generation is one call ``objective(Z)`` on a population Z (popsize, n): one ensemble of
    runs. A start's run ends when its best value has not improved by 1e-3 in ``patience``
    generations (or CMA-ES stops on its own); the next start follows while the budget lasts. With
    ``stop_below``, the search ends at the first value below it (a counterexample).

    Returns
    -------
    (z, value) of the best point seen (None, inf when no generation ran).
    """
    import cma

    best_z, best_f = None, math.inf
    lo = None if lower is None else list(lower)
    hi = None if upper is None else list(upper)
    for z0 in starts:
        if counter.left < popsize:
            break
        opts = {"popsize": popsize, "seed": np.nan, "verbose": -9, "randn": lambda *shape: rng.standard_normal(shape),
                "bounds": [lo, hi], "maxfevals": counter.left}
        es = cma.CMAEvolutionStrategy(list(np.clip(z0, lower, upper) if lower is not None else z0), sigma0, opts)
        stall, run_best = 0, math.inf
        while counter.left >= popsize and not es.stop():
            Z = np.array(es.ask())
            f = np.asarray(objective(Z), dtype=float)
            es.tell(list(Z), list(f))
            i = int(np.argmin(f))
            if f[i] < best_f:
                best_z, best_f = Z[i].copy(), float(f[i])
            if stop_below is not None and best_f < stop_below:
                return best_z, best_f
            stall = 0 if f[i] < run_best - 1e-3 else stall + 1
            run_best = min(run_best, float(f[i]))
            if stall >= patience:
                break
    return best_z, best_f


def _population(budget: int, dim: int, popsize: int, n_known: int = 12) -> tuple[int, int]:
    """The first population's size and how many CMA-ES generations of ``popsize`` the rest of the budget allows."""
    first = _first_population(dim, popsize, n_known)
    if budget < first + popsize:
        raise ValueError(f"budget must allow the first population and one generation, at least {first + popsize} "
                         f"runs ({first} in the first population, {popsize} a generation), got {budget}")
    return first, (budget - first) // popsize


def _first_population(dim: int, popsize: int, n_known: int = 12) -> int:
    """Seeds and uniform draws evaluated before CMA-ES starts: the ``n_known`` seeds (the twelve axis points
    by default) and at least twelve uniform draws; with a wind searched (dim > 6), room for single sines
    at 16 frequencies and three phases each."""
    return max(2 * popsize, 24, n_known + 12) if dim <= 6 else max(4 * popsize, 64, n_known + 12)


def _axis_points() -> np.ndarray:
    """The system's own structure as first guesses: each state axis, both signs, on the sphere."""
    eye = np.eye(6)
    return np.vstack([eye, -eye])


def structure_directions(model: LinearModel, n_angles: int = 12) -> np.ndarray:
    """Unit directions that follow the plant's own structure: each decoupled channel's plane, all round.

    The channels are the blocks of A's coupling graph (states i and j in one block when A_ij or
    A_ji is nonzero; SciPy's ``connected_components``). In the paper's model (eq. (31)) they are
    the three (position, rate) pairs (x1, x2), (x3, x4), (x5, x6). A growing instability starts
    in one channel before the wind's bilinear terms (``Gwx``) carry it to the others, so its worst
    initial conditions lie near one channel's plane. Each two-state channel gets ``n_angles``
    directions evenly round its circle (the axes among them). Any other block gets its axes with
    both signs.

    Parameters
    ----------
    model : LinearModel
        The plant.
    n_angles : int
        Directions round each two-state channel's circle, a multiple of 4 (so the axes are
        among them), at least 4.

    Returns
    -------
    ndarray (k, 6)
        Unit vectors, channel by channel, angle 2 pi j / n_angles from the channel's first state
        toward its second.
    """
    from scipy.sparse.csgraph import connected_components

    model = _check_model(model)
    n_angles = check.integer("n_angles", n_angles, minimum=4)
    if n_angles % 4:
        raise ValueError(f"n_angles must be a multiple of 4 (the axes among the directions), got {n_angles}")
    A = np.asarray(model.A)
    _, label = connected_components((A != 0) | (A.T != 0), directed=False)
    rows = []
    for block in (np.flatnonzero(label == b) for b in np.unique(label)):
        if len(block) == 2:
            angle = 2.0 * np.pi * np.arange(n_angles) / n_angles
            d = np.zeros((n_angles, len(A)))
            d[:, block[0]], d[:, block[1]] = np.cos(angle), np.sin(angle)
        else:
            d = np.vstack([np.eye(len(A))[block], -np.eye(len(A))[block]])
        rows.append(d)
    return np.vstack(rows)


def _starts(Z, f, n: int = 8) -> list:
    """The ``n`` points of a population with the smallest values, best first: CMA-ES's starts."""
    return [Z[i] for i in np.argsort(f, kind="stable")[:n]]


def _minimize(objective, known, bounds, budget, seed, popsize, counter, claim, settings, *, sigma0=0.25,
              stop_below=None, n_known: int = 12):
    """The first population (the ``known`` points, then uniform draws in ``bounds``; its size
    :func:`_first_population` with ``n_known``), then CMA-ES from its best points in turn (:func:`_cma`).
    Ctrl-C ends it with the best run so far."""
    lo, hi = np.array(bounds, dtype=float).T
    rng = np.random.default_rng(seed)
    first, _ = _population(budget, len(bounds), popsize, n_known)
    Z = rng.uniform(lo, hi, size=(first, len(bounds)))
    if known is not None:
        Z[:min(len(known), first)] = known[:first]
    t0 = time.perf_counter()
    interrupted = False
    try:
        f = np.asarray(objective(Z), dtype=float)
        if stop_below is None or f.min() >= stop_below:
            _cma(objective, _starts(Z, f), sigma0, counter, rng, popsize, lower=lo, upper=hi, stop_below=stop_below)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        counter.close()
    if counter.best is None:
        raise KeyboardInterrupt("the search was interrupted before its first population")
    m, x0, div, td, w = counter.best
    return Search(claim=claim, x0=x0, margin=m, diverged=div, t_diverged=td, runs=counter.runs,
                  history=counter.history, runs_to_counterexample=counter.first,
                  seconds=time.perf_counter() - t0, interrupted=interrupted, wind=w, settings=settings)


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


#: The lowest frequency a searched wind's mode takes: the searches place frequencies on a log scale from
#: here to omega_max, so that a resonance's few per cent of width is as easy to hit at 2 as at 20.
OMEGA_MIN = 0.05


def _searched_wind(q, v0: float, w0: float, omega_max: float) -> SinusoidalWind:
    """The wind of search point ``q`` in [0, 1]^(6 M): :func:`wind_in_V` with each frequency on a log scale.

    ``q`` has :func:`wind_in_V`'s layout; its frequency entries q_f give Omega = OMEGA_MIN (omega_max /
    OMEGA_MIN)^q_f (the mode's frequency fraction p_f = Omega / omega_max), the others pass as they are.
    """
    p = np.clip(np.asarray(q, dtype=float), 0.0, 1.0).reshape(2, 3, -1).copy()
    lo = min(OMEGA_MIN, omega_max) / omega_max
    p[:, 1] = lo ** (1.0 - p[:, 1])
    return wind_in_V(p.ravel(), v0, w0, omega_max)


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


def _claim_runs(model, x0s, wind, T, dt, compensate, horizon: float = 2.0, **kw):
    """The runs a claim of horizon T is judged on: to ``horizon`` T, steady window (T/2, T)."""
    return simulate_ensemble(model, x0s, T=horizon * T, dt=dt, wind=wind, compensate=compensate, window=(T / 2, T),
                             **kw)


def _fails(model, x0s, wind, T, dt, compensate, claim="stabilization", executor=None) -> np.ndarray:
    """Which runs from ``x0s`` fail ``claim`` (a negative margin: for stabilization, divergence by 2T)."""
    return margins(_claim_runs(model, x0s, wind, T, dt, compensate, executor=executor), T, claim) < 0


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


def _check_seeds(seeds):
    """Seed directions as unit vectors (k, 6), or None."""
    if seeds is None:
        return None
    d = check.array("seeds", seeds, (None, 6))
    if np.any(np.linalg.norm(d, axis=1) == 0):
        raise ValueError("seeds must be non-zero directions")
    return d / np.linalg.norm(d, axis=1)[:, None]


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
