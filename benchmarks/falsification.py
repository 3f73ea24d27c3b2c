"""The falsification race of ``make bench``: a counterexample in |x0| <= mu, run for run and second for second.

The problem is Section VI's compensated loop (eq. (31), T = 35, dt = 1e-4, every run to 2T) and the
question a falsification tool asks: is there an x0 in the ball |x0| <= mu whose run diverges? For
each mu and seed, each method spends at most ``BUDGET`` runs and stops at its first counterexample:

* ours: :func:`stewart.falsify.worst_initial_condition` with ``stop_at_counterexample=True`` (CMA-ES on
  the peak margin from a first population that follows the plant's channels,
  :func:`stewart.falsify.structure_directions`; every population is one batched ensemble);
* ours without that structure (``seeds`` empty: the first population is uniform draws only), so
  the table shows what the search itself does and what the model's structure adds;
* uniform random sampling of the ball, in batches of the same ensemble engine;
* PSY-TaLiRo (``psy-taliro``) with its optimizers, one simulation per sample, as it asks for them: the
  same margin (:func:`stewart.falsify.margins`) of the same run (an ensemble of one run, which takes the
  one-lane loop written for it), x0 = :func:`stewart.falsify.ball_point` of u in [-1.5, 1.5]^6. Its trials
  run one per core in parallel processes, so its wall time per trial is that of one core.

A trial that finds nothing within the budget counts as a failure; the median runs to the first
counterexample is over all trials with failures counted above the budget (so it is "> BUDGET" when
fewer than half succeed), the median wall time over all trials.
"""
from __future__ import annotations

import concurrent.futures as cf
import importlib.metadata
import os
import time

import numpy as np

MUS = (0.62, 0.65, 0.67, 0.70)
SEEDS = (0, 1, 2, 3, 4)
BUDGET = 2000
T, DT = 35.0, 1e-4
#: Random sampling's batch: two blocks of 64 lanes, one per core.
BATCH = 128


def ours(mu: float, seed: int, structure: bool = True) -> tuple[int | None, float]:
    """Runs to the first counterexample (None: none within the budget) and the wall time."""
    from stewart import falsify
    from stewart.model import paper_model

    t0 = time.perf_counter()
    s = falsify.worst_initial_condition(paper_model(), mu, T=T, dt=DT, budget=BUDGET, seed=seed,
                                        stop_at_counterexample=True, seeds=None if structure else np.empty((0, 6)))
    return s.runs_to_counterexample, time.perf_counter() - t0


def random_sampling(mu: float, seed: int) -> tuple[int | None, float]:
    from stewart import ensemble, falsify
    from stewart.model import paper_model

    m = paper_model()
    t0 = time.perf_counter()
    x0 = ensemble.sample_ball(mu, BUDGET, seed=seed)
    for k in range(0, BUDGET, BATCH):
        res = ensemble.simulate_ensemble(m, x0[k:k + BATCH], T=2 * T, dt=DT, window=(T / 2, T))
        bad = np.flatnonzero(falsify.margins(res, T) < 0)
        if bad.size:
            return k + int(bad[0]) + 1, time.perf_counter() - t0
    return None, time.perf_counter() - t0


def taliro(optimizer: str, mu: float, seed: int) -> tuple[int | None, float]:
    """PSY-TaLiRo's ``optimizer`` ("DualAnnealing" or "UniformRandom") on the same margin, one run per sample."""
    import staliro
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

    opts = staliro.TestOptions(static_inputs={k: (-1.5, 1.5) for k in names}, iterations=BUDGET, runs=1,
                               seed=seed + 1)  # PSY-TaLiRo's seeds start at 1
    ensemble.simulate_ensemble(m, np.zeros((1, 6)), T=10 * DT, dt=DT)  # compiled before the clock starts
    t0 = time.perf_counter()
    try:
        staliro.staliro(margin, getattr(optimizers, optimizer)(), opts)
    except Found:
        pass
    return (len(costs) if costs and costs[-1] < 0 else None), time.perf_counter() - t0


def _median_runs(found: list) -> str:
    runs = sorted(BUDGET + 1 if r is None else r for r in found)
    med = float(np.median(runs))
    return f">{BUDGET}" if med > BUDGET else f"{med:.0f}"


def table() -> tuple[list[str], dict]:
    """The race's lines, and its numbers: ``{method: {mu: (found list, seconds list)}}``."""
    from stewart import ensemble
    from stewart.model import paper_model

    ensemble.simulate_ensemble(paper_model(), np.zeros((1, 6)), T=10 * DT, dt=DT)  # compiled before any clock
    out: dict = {"ours (CMA-ES, batched)": {}, "ours, no structure seeds": {}, "uniform random sampling": {}}
    for mu in MUS:
        out["ours (CMA-ES, batched)"][mu] = list(zip(*(ours(mu, s) for s in SEEDS)))
        out["ours, no structure seeds"][mu] = list(zip(*(ours(mu, s, structure=False) for s in SEEDS)))
        out["uniform random sampling"][mu] = list(zip(*(random_sampling(mu, s) for s in SEEDS)))
    version = importlib.metadata.version("psy-taliro")
    with cf.ProcessPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        for opt in ("DualAnnealing", "UniformRandom"):
            name = f"PSY-TaLiRo {version} {opt}"
            futures = {mu: [pool.submit(taliro, opt, mu, s) for s in SEEDS] for mu in MUS}
            out[name] = {mu: list(zip(*(f.result() for f in fs))) for mu, fs in futures.items()}
    lines = [f"falsification at |x0| <= mu (eq. (31), T = {T} to 2T, dt = {DT}), budget {BUDGET} runs, "
             f"{len(SEEDS)} seeds; each cell: successes, median runs to the first counterexample, median wall time",
             f"  {'method':34s}" + "".join(f"   mu = {mu:<17}" for mu in MUS)]
    for name, by_mu in out.items():
        cells = []
        for mu in MUS:
            found, secs = by_mu[mu]
            ok = sum(r is not None for r in found)
            cells.append(f"{ok}/{len(SEEDS)} {_median_runs(found):>6} {np.median(secs):6.1f} s")
        lines.append(f"  {name:34s}" + "".join(f"   {c:22s}" for c in cells))
    mine = out["ours (CMA-ES, batched)"]
    for mu in MUS:
        best_runs = min((float(np.median([BUDGET + 1 if r is None else r for r in by_mu[mu][0]])), name)
                        for name, by_mu in out.items() if name.startswith("PSY"))
        best_wall = min(float(np.median(by_mu[mu][1])) for name, by_mu in out.items() if name.startswith("PSY"))
        my_runs = float(np.median([BUDGET + 1 if r is None else r for r in mine[mu][0]]))
        lines.append(f"  -> mu = {mu}: ours / PSY-TaLiRo's best, median runs {my_runs / best_runs[0]:.2f} (aim <= 0.5; "
                     f"its best: {best_runs[1].split()[-1]}), median wall {np.median(mine[mu][1]) / best_wall:.2f} "
                     f"(aim <= 0.2); ours found one in every seed: {all(r is not None for r in mine[mu][0])}")
    return lines, out
