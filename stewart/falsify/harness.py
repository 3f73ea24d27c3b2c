"""The search harness: a budget of runs, its population rule, CMA-ES over batched objectives, and a search's result.

Every search spends a budget of runs (:class:`Budget`): a first population of known points and
uniform draws (its size :func:`first_population`, the budget checked once by :func:`check_budget`),
then CMA-ES (:func:`cma_minimize`), each generation one ensemble of runs. :func:`minimize` is the
whole of that for a search over a box; :class:`Search` is what it finds.
"""
from __future__ import annotations

import concurrent.futures as cf
import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..disturbances import SinusoidalWind
from ..progress import Progress
from ..records import Record, optional, unsaved
from .setup import ClaimSetup

__all__ = ["Search", "Budget", "cma_minimize", "check_budget", "first_population", "best_starts", "minimize", "side_by_side"]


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
        Simulations spent up to the first run whose margin went negative, counted run by run in the order
        each population was drawn (not whole populations), as a tool that runs one simulation at a time counts.
    seconds : float
        Wall time of the search (not saved: build/timings/).
    interrupted : bool
        Cut short (Ctrl-C): the best so far is kept.
    wind : SinusoidalWind or None
        The wind of the worst run: the one searched (:func:`~stewart.falsify.worst_wind`) or the one
        given (None: Section VI's).
    settings : dict
        The search's own knobs and the set-up's, as plain values.
    setup : ClaimSetup
        The claim set-up it searched (not saved): what a recheck reruns.
    """

    claim: str
    x0: np.ndarray
    margin: float
    diverged: bool
    t_diverged: float
    runs: int
    history: list
    runs_to_counterexample: int | None
    seconds: float = unsaved()
    interrupted: bool = False
    wind: SinusoidalWind | None = optional(default=None, repr=False)
    settings: dict = field(default_factory=dict)
    setup: ClaimSetup | None = unsaved(default=None, repr=False, compare=False)

    @property
    def counterexample(self) -> bool:
        """Whether the worst run found fails the claim (a negative margin)."""
        return self.margin < 0


class Budget:
    """Counts simulations, keeps the best run, and records the best margin after each population.

    Parameters
    ----------
    budget : int
        Simulations to spend.
    progress : bool
        A tqdm bar.
    desc : str
        The bar's label.
    """

    def __init__(self, budget: int, progress: bool, desc: str):
        self.budget, self.runs, self.best, self.history, self.first = budget, 0, None, [], None
        self.bar = Progress(budget, desc, progress)

    @property
    def left(self) -> int:
        """Simulations left."""
        return self.budget - self.runs

    def take(self, margin, x0s, res, winds=None, record: bool = True):
        """Count a population's runs; with ``record``, keep its best run if it is the best so far.

        Parameters
        ----------
        margin : ndarray (n,)
            The runs' margins.
        x0s : ndarray (n, 6)
            Their initial states.
        res : EnsembleResult
            The runs.
        winds : sequence of SinusoidalWind, optional
            Their winds, when searched.
        record : bool
            Whether the runs compete for the best (a bisection's do not).
        """
        self.runs += len(margin)
        if record:
            i = int(np.argmin(margin))
            if self.best is None or margin[i] < self.best[0]:
                self.best = (float(margin[i]), x0s[i].copy(), bool(res.diverged[i]), float(res.t_diverged[i]),
                             None if winds is None else winds[i])
            if self.first is None and self.best[0] < 0:  # counted run by run, as a one-run-at-a-time tool counts
                self.first = self.runs - len(margin) + int(np.flatnonzero(np.asarray(margin) < 0)[0]) + 1
            self.history.append(self.best[0])
        self.bar.update(len(margin), "" if self.best is None else f"best margin {self.best[0]:.3g}")

    def close(self):
        """End the progress bar."""
        self.bar.close()


def cma_minimize(objective, starts, sigma0: float, counter: Budget, rng, popsize: int, *, lower=None, upper=None,
                 patience: int = 6, stop_below: float | None = None, stds=None, stop_runs: int | None = None,
                 spread: list | None = None):
    """Minimize a batched ``objective`` with CMA-ES (``cma``), from each start in turn.

    Each generation is one call ``objective(Z)`` on a population Z (popsize, n): one ensemble of
    runs. A start's run ends when its best value has not improved by 1e-3 in ``patience``
    generations (or CMA-ES stops on its own); the next start follows while the budget lasts. With
    ``stop_below``, the search ends at the first value below it (a counterexample).

    Parameters
    ----------
    objective : callable
        Z (popsize, n) -> values (popsize,).
    starts : sequence of ndarray (n,)
        Where CMA-ES starts, in turn.
    sigma0 : float
        Its first step size.
    counter : Budget
        What it spends.
    rng : numpy.random.Generator
        Its draws.
    popsize : int
        Points of a generation.
    lower, upper : array_like (n,), optional
        The box.
    patience : int
        Generations without an improvement of 1e-3 before the next start.
    stop_below : float, optional
        End at the first value below it.
    stds : array_like (n,), optional
        Each coordinate's first step relative to ``sigma0`` (``cma``'s ``CMA_stds``): the scale of
        the feature that coordinate must resolve.
    stop_runs : int, optional
        No generation starts once the counter has spent this many runs (a stage's share).
    spread : list, optional
        Set to ``[stds]``: the per-coordinate spread (relative to ``sigma0``) of the CMA-ES run when
        it reached its best point, for a descent to start its next run from.

    Returns
    -------
    (ndarray or None, float)
        The best point seen and its value (None, inf when no generation ran).
    """
    import cma

    best_z, best_f = None, math.inf
    lo = None if lower is None else list(lower)
    hi = None if upper is None else list(upper)
    cap = counter.budget if stop_runs is None else min(stop_runs, counter.budget)

    def room():
        return cap - counter.runs >= popsize

    for z0 in starts:
        if not room():
            break
        opts = {"popsize": popsize, "seed": np.nan, "verbose": -9, "randn": lambda *shape: rng.standard_normal(shape),
                "bounds": [lo, hi], "maxfevals": counter.left}
        if stds is not None:
            opts["CMA_stds"] = list(stds)
        es = cma.CMAEvolutionStrategy(list(np.clip(z0, lower, upper) if lower is not None else z0), sigma0, opts)
        stall, run_best = 0, math.inf
        while room() and not es.stop():
            Z = np.array(es.ask())
            f = np.asarray(objective(Z), dtype=float)
            es.tell(list(Z), list(f))
            i = int(np.argmin(f))
            if f[i] < best_f:
                best_z, best_f = Z[i].copy(), float(f[i])
                if spread is not None:
                    spread[:] = [np.asarray(es.result.stds, dtype=float) / sigma0]
            if stop_below is not None and best_f < stop_below:
                return best_z, best_f
            stall = 0 if f[i] < run_best - 1e-3 else stall + 1
            run_best = min(run_best, float(f[i]))
            if stall >= patience:
                break
    return best_z, best_f


def first_population(dim: int, popsize: int, n_known: int = 12) -> int:
    """Seeds and uniform draws evaluated before CMA-ES starts.

    The ``n_known`` seeds (the twelve axis points by default) and at least twelve uniform draws; with
    a wind searched (dim > 6), room for single sines at 16 frequencies and three phases each.

    Parameters
    ----------
    dim : int
        Dimension of the search.
    popsize : int
        Points of a CMA-ES generation.
    n_known : int
        Seeds.

    Returns
    -------
    int
    """
    return max(2 * popsize, 24, n_known + 12) if dim <= 6 else max(4 * popsize, 64, n_known + 12)


def check_budget(budget: int, dim: int, popsize: int, n_known: int = 12) -> int:
    """Refuse, before any run, a budget that does not allow the first population and one generation.

    Parameters
    ----------
    budget : int
        Simulations to spend.
    dim, popsize, n_known : int
        As :func:`first_population` takes them.

    Returns
    -------
    int
        The first population's size.
    """
    first = first_population(dim, popsize, n_known)
    if budget < first + popsize:
        raise ValueError(f"budget must allow the first population and one generation, at least {first + popsize} "
                         f"runs ({first} in the first population, {popsize} a generation), got {budget}")
    return first


def best_starts(Z, f, n: int = 8) -> list:
    """The ``n`` points of a population with the smallest values, best first: CMA-ES's starts.

    Parameters
    ----------
    Z : ndarray (m, dim)
        The points.
    f : ndarray (m,)
        Their values.
    n : int
        How many.

    Returns
    -------
    list of ndarray
    """
    return [Z[i] for i in np.argsort(f, kind="stable")[:n]]


def minimize(objective, known, bounds, budget, seed, popsize, counter, setup: ClaimSetup, settings, *, sigma0=0.25,
             stop_below=None, n_known: int = 12, prelude=None) -> Search:
    """A search over a box: the first population, then CMA-ES from its best points in turn.

    The first population holds the ``known`` points, then uniform draws in ``bounds`` (its size
    :func:`first_population` with ``n_known``); CMA-ES (:func:`cma_minimize`) starts from its best
    points. Ctrl-C ends it with the best run so far.

    Parameters
    ----------
    objective : callable
        Z -> margins, counting its runs on ``counter``.
    known : ndarray (k, dim) or None
        The seeds.
    bounds : sequence of (float, float)
        The box.
    budget, seed, popsize : int
        The search's knobs.
    counter : Budget
        Its budget.
    setup : ClaimSetup
        The claim set-up searched.
    settings : dict
        The knobs, for the result.
    sigma0 : float
        CMA-ES's first step size.
    stop_below : float, optional
        End at the first margin below it.
    n_known : int
        Seeds the first population makes room for.
    prelude : callable, optional
        ``prelude(rng) -> ndarray (j, dim)``: a first stage (its runs counted on ``counter``) whose
        points go before the ``known`` ones.

    Returns
    -------
    Search
    """
    lo, hi = np.array(bounds, dtype=float).T
    rng = np.random.default_rng(seed)
    first = check_budget(budget, len(bounds), popsize, n_known)
    Z = rng.uniform(lo, hi, size=(first, len(bounds)))
    t0 = time.perf_counter()
    interrupted = False

    def done():
        return stop_below is not None and counter.best is not None and counter.best[0] < stop_below

    try:
        if prelude is not None:
            found = prelude(rng)
            known = found if known is None else np.vstack([found, known])
        if not done():
            if known is not None:
                Z[:min(len(known), first)] = known[:first]
            f = np.asarray(objective(Z), dtype=float)
            if not done():
                cma_minimize(objective, best_starts(Z, f), sigma0, counter, rng, popsize, lower=lo, upper=hi,
                             stop_below=stop_below)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        counter.close()
    if counter.best is None:
        raise KeyboardInterrupt("the search was interrupted before its first population")
    m, x0, div, td, w = counter.best
    return Search(claim=setup.claim, x0=x0, margin=m, diverged=div, t_diverged=td, runs=counter.runs,
                  history=counter.history, runs_to_counterexample=counter.first,
                  seconds=time.perf_counter() - t0, interrupted=interrupted, wind=w, settings=settings, setup=setup)


def side_by_side(search, calls: dict, *, workers: int = 2) -> dict:
    """Independent searches at once, each on one thread: ``{name: search(*args, **kw)}`` for ``calls[name] = (args, kw)``.

    A search asks for one population at a time (16 runs, one block of lanes), so on its own it leaves a
    core idle or shares a block between two threads; ``workers`` searches side by side fill the cores
    instead, each ensemble of theirs on one thread (``workers=1`` of the set-up: the engine releases the
    GIL). A lane performs the same operations whichever thread runs it, so every result is the one the
    search gives alone, to the bit.

    Parameters
    ----------
    search : callable
        A search of :mod:`stewart.falsify` (it takes a set-up's ``workers``).
    calls : dict of str to (tuple, dict)
        Each call's positional and keyword arguments, by name.
    workers : int
        Searches at once.

    Returns
    -------
    dict
        Each call's result, by name, in the order of ``calls``.
    """
    if workers == 1:
        return {name: search(*args, **kw) for name, (args, kw) in calls.items()}
    with cf.ThreadPoolExecutor(max_workers=workers) as pool:
        futures = {name: pool.submit(search, *args, **{**kw, "workers": 1}) for name, (args, kw) in calls.items()}
        return {name: f.result() for name, f in futures.items()}
