"""The search harness: a budget of runs, CMA-ES over batched objectives, and the result of a search."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..disturbances import SinusoidalWind
from ..progress import Progress
from ..records import Record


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
