"""The falsification race of ``make bench``: a counterexample in |x0| <= mu, counted run by run.

The problem is Section VI's compensated loop (eq. (31), T = 35, dt = 1e-4, every run to 2T) and the
question a falsification tool asks: is there an x0 in the ball |x0| <= mu whose run diverges? The race
is held where the hints cannot win it: at radii where none of the 36 channel-plane directions
(:func:`stewart.falsify.structure_directions`) fails, so that a counterexample takes a descent. Both tools
run with and without the same hints, for ``TRIALS`` seeds each, at most ``BUDGET`` runs each, and stop at
their first counterexample:

* ours: :func:`stewart.falsify.worst_initial_condition` with ``stop_at_counterexample=True`` (CMA-ES on
  the peak margin; every population one batched ensemble), its first population the hints and 12
  uniform draws, or (no hints) uniform draws only;
* PSY-TaLiRo (``psy-taliro``) DualAnnealing, one simulation per sample, as it asks for them: the same
  margin (:func:`stewart.falsify.margins`) of the same run, x0 = :func:`stewart.falsify.ball_point` of u
  in [-1.5, 1.5]^6; with the hints, it runs them first, one by one, then SciPy's dual annealing as
  PSY-TaLiRo calls it, from the best of them. Its trials run one per core in parallel processes.

Runs are counted the same way for both: one by one, up to the first that fails (ours counts within a
population in the order drawn). A trial that finds nothing counts above the budget; each cell gives the
successes with a Clopper-Pearson interval and the median runs with an order-statistics interval.
"""
from __future__ import annotations

import concurrent.futures as cf
import importlib.metadata
import os
import time

import numpy as np

#: Radii where no hint fails: the 36 structure directions fail from 0.6094 at best (channel 1's plane at
#: 150 degrees), and the smallest failure radius found is 0.6029, so only the descent can win there.
MUS = (0.605, 0.607)
#: Trials per method and radius (each its own seed).
TRIALS = tuple(range(20))
BUDGET = 2000
T, DT = 35.0, 1e-4


def hints() -> np.ndarray:
    """The hints both tools get: the plant's channel planes all round (:func:`stewart.falsify.structure_directions`)."""
    from stewart import falsify
    from stewart.model import paper_model

    return falsify.structure_directions(paper_model())


def hints_fail(mu: float) -> int:
    """How many hints fail at radius mu (the race is run only where none does)."""
    from stewart import ensemble, falsify
    from stewart.model import paper_model

    res = ensemble.simulate_ensemble(paper_model(), mu * hints(), T=2 * T, dt=DT, window=(T / 2, T))
    return int(np.sum(falsify.margins(res, T) < 0))


def ours(mu: float, seed: int, structure: bool = True) -> tuple[int | None, float]:
    """Runs to the first counterexample, counted run by run (None: none within the budget), and the wall time."""
    from stewart import falsify
    from stewart.model import paper_model

    t0 = time.perf_counter()
    s = falsify.worst_initial_condition(paper_model(), mu, T=T, dt=DT, budget=BUDGET, seed=seed,
                                        stop_at_counterexample=True, seeds=hints() if structure else np.empty((0, 6)))
    return s.runs_to_counterexample, time.perf_counter() - t0


def taliro(mu: float, seed: int, structure: bool = False) -> tuple[int | None, float]:
    """PSY-TaLiRo's DualAnnealing on the same margin, one run per sample; with ``structure``, the same hints first.

    Given the hints, it runs them one by one (each counted), then SciPy's dual annealing, as PSY-TaLiRo
    calls it, from the best of them (``x0``) with the budget left.
    """
    import staliro
    from scipy import optimize
    from staliro import optimizers

    from stewart import ensemble, falsify
    from stewart.model import paper_model

    m = paper_model()
    names = [f"u{i}" for i in range(6)]
    costs: list[float] = []

    class Found(Exception):
        pass

    @staliro.costfunc
    def margin(inputs):
        x0 = falsify.ball_point(np.array([inputs.static[k] for k in names]), mu)
        res = ensemble.simulate_ensemble(m, x0[None], T=2 * T, dt=DT, window=(T / 2, T), workers=1)
        costs.append(float(falsify.margins(res, T)[0]))
        if costs[-1] < 0:
            raise Found  # the first counterexample ends the trial, as ours ends
        return costs[-1]

    @optimizers.UserOptimizer
    def hinted(func, params):
        seeds = hints()
        values = [func.eval_sample(optimizers.Sample(u)) for u in seeds]
        optimize.dual_annealing(lambda u: func.eval_sample(optimizers.Sample(u)),
                                bounds=[b.as_tuple() for b in params.input_bounds], rng=params.seed,
                                maxfun=params.budget - len(seeds), no_local_search=True,
                                x0=seeds[int(np.argmin(values))])

    opts = staliro.TestOptions(static_inputs={k: (-1.5, 1.5) for k in names}, iterations=BUDGET, runs=1,
                               seed=seed + 1)  # PSY-TaLiRo's seeds start at 1
    ensemble.simulate_ensemble(m, np.zeros((1, 6)), T=10 * DT, dt=DT)  # compiled before the clock starts
    t0 = time.perf_counter()
    try:
        staliro.staliro(margin, hinted if structure else optimizers.DualAnnealing(), opts)
    except Found:
        pass
    return (len(costs) if costs and costs[-1] < 0 else None), time.perf_counter() - t0


def _counts(found: list) -> list[int]:
    """Runs to the first counterexample, a trial that found none counted above the budget."""
    return [BUDGET + 1 if r is None else r for r in found]


def _cell(found: list, secs: list) -> str:
    """Successes with their 95 % interval (Clopper-Pearson), the median runs with its 95 % interval (order
    statistics, :func:`scipy.stats.quantile_test`), the median wall time."""
    from scipy.stats import binomtest, quantile_test

    ok = sum(r is not None for r in found)
    ci = binomtest(ok, len(found)).proportion_ci()
    runs = _counts(found)
    med = float(np.median(runs))
    lo, hi = quantile_test(runs, q=med, p=0.5).confidence_interval(0.95)
    show = lambda r: f">{BUDGET}" if r > BUDGET else f"{r:.0f}"  # noqa: E731
    return (f"{ok:2d}/{len(found)} [{ci.low:.2f}, {ci.high:.2f}]   {show(med):>6} [{show(lo)}, {show(hi)}]   "
            f"{np.median(secs):6.1f} s")


#: The race's entrants: (name, runner, hinted), each run on every radius and trial.
METHODS = (("ours (CMA-ES, batched), with the hints", "ours", True), ("ours, no hints", "ours", False),
           ("PSY-TaLiRo {v} DualAnnealing, with the same hints", "taliro", True),
           ("PSY-TaLiRo {v} DualAnnealing, no hints", "taliro", False))


def table() -> tuple[list[str], dict]:
    """The race's lines, and its numbers: ``{method: {mu: (found list, seconds list)}}``."""
    from stewart import ensemble
    from stewart.model import paper_model

    ensemble.simulate_ensemble(paper_model(), np.zeros((1, 6)), T=10 * DT, dt=DT)  # compiled before any clock
    version = importlib.metadata.version("psy-taliro")
    out: dict = {}
    with_hints = []  # ours, then PSY-TaLiRo's, both given the hints
    failing_hints = {mu: hints_fail(mu) for mu in MUS}
    for name, runner, hinted in METHODS:
        name = name.format(v=version)
        if hinted:
            with_hints.append(name)
        if runner == "ours":
            out[name] = {mu: list(zip(*(ours(mu, s, structure=hinted) for s in TRIALS))) for mu in MUS}
        else:  # one trial per core, each one run at a time
            with cf.ProcessPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
                futures = {mu: [pool.submit(taliro, mu, s, hinted) for s in TRIALS] for mu in MUS}
                out[name] = {mu: list(zip(*(f.result() for f in fs))) for mu, fs in futures.items()}
    lines = [f"falsification at |x0| <= mu (eq. (31), T = {T} to 2T, dt = {DT}), budget {BUDGET} runs, {len(TRIALS)} "
             "trials; the hints: the 36 directions of the channel planes (falsify.structure_directions), failing at mu: "
             + ", ".join(f"{failing_hints[mu]} at {mu}" for mu in MUS),
             "  each cell: successes [95 % CI], median runs to the first counterexample, counted run by run "
             "[95 % CI], median wall time"]
    for mu in MUS:
        lines.append(f"  mu = {mu}")
        for name, by_mu in out.items():
            lines.append(f"    {name:52s} {_cell(*by_mu[mu])}")
        mine, theirs = (float(np.median(_counts(out[n][mu][0]))) for n in with_hints)
        lines.append(f"  -> mu = {mu}, both with the hints: ours / PSY-TaLiRo, median runs {mine / theirs:.2f}")
    return lines, out
