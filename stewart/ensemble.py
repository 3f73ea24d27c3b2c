"""Many closed loops at once: :func:`simulate_ensemble` advances N runs of Section VI in lock-step.

The runs go through the same compiled body as :func:`stewart.simulation.simulate`
(:func:`stewart._engine.loop.closed_loop`), in blocks of :data:`stewart._engine.LANES` lanes whose
innermost loops vectorize across runs, one block per worker thread (the kernel releases the GIL)
or per task of any ``concurrent.futures`` executor (a dask cluster's included). Metrics are
computed on the fly; memory is O(N) unless records are asked for. A lane of a block performs
exactly the floating-point operations of a single run, so each run's numbers are those of
``simulate()`` of the same run.
"""
from __future__ import annotations

import concurrent.futures as cf
import math
import os
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from . import _validate as check
from . import _engine as kernels
from .disturbances import SinusoidalWind, UniformNoise
from .metrics import ObserverMetrics
from .model import LinearModel, to_seconds
from .runner import (KernelInputs, initial_state, noise_spec, nonlinear_kernels, one_run_kernel, run_switches,
                     wind_state, written_for_structure)
from .settings import RunSpec, memory_budget, run_settings
from .simulation import Estimate
from ._engine.generate import ensure_compiled, fused_lanes, generic

__all__ = ["simulate_ensemble", "EnsembleResult", "WindInV", "sample_ball", "METRICS"]

#: What an ensemble tracks of each run (:func:`simulate_ensemble`'s ``metrics``): every metric; what any
#: claim's margin reads (the peak and observer (14)'s identification errors); what the stabilization and
#: physical claims read (the peak).
METRICS = ("all", "margins", "peak")


@dataclass(frozen=True)
class WindInV:
    """Per-run winds in the set V of eq. (2): run i gets ``SinusoidalWind.in_V(v0, w0, seeds[i])``.

    Only the seeds are stored; each block draws its runs' sinusoid parameters (a few numbers per
    run) when it starts, and the kernel evaluates them step by step.

    Parameters
    ----------
    v0, w0 : float
        Bounds |v_i| <= v0, |w_i| <= w0.
    seeds : array_like of int, shape (N,)
        One per run: the seed of its sinusoids (:meth:`SinusoidalWind.in_V`).
    n_modes : int
        Sinusoids per axis.
    """

    v0: float
    w0: float
    seeds: np.ndarray
    n_modes: int = 4

    def __post_init__(self):
        object.__setattr__(self, "v0", check.positive("v0", self.v0))
        object.__setattr__(self, "w0", check.positive("w0", self.w0))
        seeds = np.asarray(self.seeds)
        if seeds.ndim != 1 or seeds.size == 0 or not np.issubdtype(seeds.dtype, np.integer) or np.any(seeds < 0):
            raise ValueError(f"seeds must be a non-empty 1-D array of integers >= 0, got {self.seeds!r}")
        object.__setattr__(self, "seeds", seeds.astype(np.int64))
        object.__setattr__(self, "n_modes", check.integer("n_modes", self.n_modes, minimum=1))

    def __len__(self):
        return self.seeds.size

    def wind(self, i: int) -> SinusoidalWind:
        """Run ``i``'s wind.

        Parameters
        ----------
        i : int
            The run.

        Returns
        -------
        SinusoidalWind
            In V by construction.
        """
        return SinusoidalWind.in_V(v0=self.v0, w0=self.w0, seed=int(self.seeds[i]), n_modes=self.n_modes)


def sample_ball(mu: float, n: int, seed: int = 0, dim: int = 6) -> np.ndarray:
    """Points uniform in the ball |x| <= mu of R^dim (direction Gaussian, radius mu U^(1/dim)).

    Parameters
    ----------
    mu : float
        Radius.
    n : int
        Number of points.
    seed : int
        Seed of the draws.
    dim : int
        Dimension.

    Returns
    -------
    ndarray (n, dim)
        The points.
    """
    mu, n = check.positive("mu", mu), check.integer("n", n, minimum=0)
    seed, dim = check.integer("seed", seed, minimum=0), check.integer("dim", dim, minimum=1)
    need, budget = 8 * n * (2 * dim + 1), memory_budget()  # the draws and the points, before any of them
    if need > budget:
        raise ValueError(f"n = {n} points of dimension {dim} would take {need / 1e9:.3g} GB, more than the memory "
                         f"budget of {budget / 1e9:.3g} GB (STEWART_MEMORY_BUDGET): use n <= {budget // (8 * (2 * dim + 1))}")
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, dim))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * (mu * rng.uniform(size=(n, 1)) ** (1.0 / dim))


@dataclass(frozen=True)
class EnsembleResult:
    """The metrics of every run of an ensemble (arrays over runs i = 0..N-1, channels j = 1..3).

    The definitions are those of :func:`stewart.metrics.observer_report` on a run recorded at
    every step; a diverged run has NaN metrics and final state.

    Attributes
    ----------
    x_final : ndarray (N, 6)
        Plant state at T.
    peak : ndarray (N,)
        The largest |x_i| or |xhat_i| over the run, the plant's state and every observer's estimates:
        what the divergence test bounds by 1e6 (``inf`` for a run that diverged).
    diverged : ndarray (N,) bool
    t_diverged : ndarray (N,)
        Normalized time of the divergence (NaN for runs that did not diverge).
    diverged_state : list of str
        What diverged (``""`` for runs that did not).
    x0 : ndarray (N, 6)
    records : dict or None
        With ``record_every``: ``t`` (n,) and the loop's records, arrays (N, n, width) by the loop's
        names (``x``, ``u``, ``g``, ``w``, and each observer's by its kind, ``xhat_third``, ...).
    metrics : dict of str to ObserverMetrics
        Every observer's numbers keyed by the name the run gives it (the paper's two and the added
        ones), as :func:`stewart.metrics.observer_report` gives one run's: ``res.metrics["third"]
        .identification`` (N, 3), the one shape of every observer.
    estimates : dict of str to Estimate
        With ``record_every``: every observer's records by the name the run gives it, as
        :attr:`Trajectory.estimates <stewart.simulation.Trajectory.estimates>` has them, ``xhat``
        (N, n, 6) and ``z`` (N, n, 3) (views of :attr:`records`); empty without records.
    settings : dict
        The shared run settings (T, dt, L, scheme, window, tol, ...) and the wall time.
    physical_slack : ndarray (N,)
        The nonlinear plant's least physical slack over the run (:func:`stewart._engine.physical_slack`:
        1 at rest, <= 0 past a limit of :class:`~stewart.parameters.PhysicalLimits`), up to its
        divergence; NaN for the linear plant.
    t_physical : ndarray (N,)
        When the slack first fell to 0 or below (normalized time; NaN: never, or the linear plant).
    physical_limit : list of str
        The limit it broke then ("tilt", "vertex", "force"; "" for none).
    """

    x_final: np.ndarray
    peak: np.ndarray
    diverged: np.ndarray
    t_diverged: np.ndarray
    diverged_state: list
    x0: np.ndarray
    records: dict | None = None
    metrics: dict = field(default_factory=dict, repr=False)
    estimates: dict = field(default_factory=dict, repr=False)
    settings: dict = field(default_factory=dict)
    physical_slack: np.ndarray = field(default=None, repr=False)
    t_physical: np.ndarray = field(default=None, repr=False)
    physical_limit: list = field(default=None, repr=False)

    @property
    def n(self) -> int:
        """Runs (N)."""
        return self.x0.shape[0]

    @property
    def t_diverged_seconds(self) -> np.ndarray:
        """The divergence times in seconds (NaN for runs that did not diverge)."""
        return to_seconds(self.t_diverged, self.settings.get("params"))


_FIELDS = tuple(kernels.RECORD_FIELDS)


#: A block of at most this many runs goes through the one-lane loop, one run at a time: a block of
#: LANES lanes costs the same for one run as for 64, so a handful of runs (a counterexample's
#: rechecks, a bisection over a few directions, an ensemble's last partial block) is cheaper one
#: lane at a time, in the loop written for the run's structure (:func:`~stewart.simulation.simulate`'s).
#: Measured on eq. (31) to 2T = 70 at dt = 1e-4 with metrics, one thread, 2026-12-21: one run 0.056-0.073 s
#: (the generic one-lane loop 0.097-0.13 s), a block of LANES lanes 2.05 s whatever it holds: crossover
#: near 32 runs. A lane performs the same floating-point operations either way (tests/unit/test_ensemble.py).
SMALL_BLOCK = 32
#: The same crossover for long runs' blocks of FUSED_LANES lanes in the fused loop (:func:`_block`). Measured
#: the same way, 2026-12-22 (AMD EPYC, AVX2): a block of 16 lanes 0.32 s whatever it holds, one run 0.057 s.
SMALL_FUSED_BLOCK = 5
#: The same for the nonlinear plant's blocks of NONLINEAR_LANES lanes. Measured the same way with the
#: vectorized sines (`elementary.sincos`), 2026-12-25 (Zen 5), runs to T = 35 from |x0| = 0.3 on one thread:
#: one run 0.13 s, a block of 16 lanes 0.65 s (4.9-5.0x): up to 4 runs go one at a time.
SMALL_NONLINEAR_BLOCK = 4


class _Take(NamedTuple):
    """What each block takes of its runs besides their state: the metrics' tolerance and window, the records."""

    tol: float
    klo: int
    khi: int
    every: int | None
    metrics: str  # what is tracked (METRICS)


def _block(spec: RunSpec, x0s, winds, take: _Take, noises):
    """Run one block of <= LANES runs; returns its raw outputs (rows x runs).

    Long runs (:func:`~stewart.runner.written_for_structure`) go FUSED_LANES at a time through the
    fused loop written for their structure (:func:`stewart._engine.generate.fused_lanes`), the others
    LANES at a time through the generic loop; a few runs go one lane at a time (:data:`SMALL_BLOCK`, :data:`SMALL_FUSED_BLOCK`).
    Every lane performs the same floating-point operations whichever loop runs it.
    """
    def one(xs, ws, ns):  # a run at a time, each in the loop simulate() takes for it
        return [_lanes(spec, [x], [w], take, [nz], 1, None) for x, w, nz in zip(xs, ws, ns)]
    if spec.plant == "nonlinear":  # blocks of NONLINEAR_LANES lanes: the mechanism's arithmetic vectorizes over them
        F, parts = kernels.NONLINEAR_LANES, []
        for i in range(0, len(x0s), F):
            xs, ws, ns = x0s[i:i + F], winds[i:i + F], noises[i:i + F]
            parts += one(xs, ws, ns) if len(xs) <= SMALL_NONLINEAR_BLOCK else [
                _lanes(spec, xs, ws, take, ns, F, _nonlinear)]
        return _joined(parts)
    if not written_for_structure(spec):
        if len(x0s) <= SMALL_BLOCK:
            return _joined(one(x0s, winds, noises))
        return _lanes(spec, x0s, winds, take, noises, kernels.LANES, _generic)
    F, parts = kernels.FUSED_LANES, []
    for i in range(0, len(x0s), F):
        xs, ws, ns = x0s[i:i + F], winds[i:i + F], noises[i:i + F]
        parts += one(xs, ws, ns) if len(xs) <= SMALL_FUSED_BLOCK else [_lanes(spec, xs, ws, take, ns, F, _fused)]
    return _joined(parts)


def _joined(parts):
    """The raw outputs of consecutive blocks as one (rows x runs)."""
    out = {key: np.concatenate([p[key] for p in parts], axis=1) for key in ("V", "M", "status")}
    if "records" in parts[0]:
        out["records"] = [np.concatenate([p["records"][i] for p in parts], axis=0) for i in range(len(_FIELDS))]
    return out


def _generic(spec: RunSpec, inputs: KernelInputs):
    """The generic loop of LANES lanes."""
    return generic().run_linear_lanes


def _fused(spec: RunSpec, inputs: KernelInputs):
    """The fused loop of FUSED_LANES lanes written for these inputs (their structure, wind modes, switches)."""
    return fused_lanes(inputs.maps, inputs.wind.modes_per_axis, kernels.FUSED_LANES, **run_switches(spec, inputs))


def _nonlinear(spec: RunSpec, inputs: KernelInputs):
    """The nonlinear plant's loop of NONLINEAR_LANES lanes (:func:`stewart.symbolic.compiled_nonlinear`)."""
    return nonlinear_kernels(spec).run_lanes


def _lanes(spec: RunSpec, x0s, winds, take: _Take, noises, L, kernel):
    """Run <= L runs through a loop of L lanes, ``kernel(spec, inputs)``; returns its raw outputs.

    ``kernel`` None (one lane): the loop :func:`~stewart.simulation.simulate` would take for the run, the
    one written for its structure and switches when it is long (the same numbers, to the bit).
    """
    n = len(x0s)
    pad = L - n  # the last block is padded with copies of its last run, then dropped
    x0s = list(x0s) + [x0s[-1]] * pad
    winds = list(winds) + [winds[-1]] * pad
    noises = list(noises) + [noises[-1]] * pad
    Vv = initial_state(x0s)
    M = np.zeros(kernels.NMET * L)
    M[kernels.MET_LAST_BAD * kernels.NQ * L:(kernels.MET_LAST_BAD + 1) * kernels.NQ * L] = -1.0
    met = kernels.Metrics(on=True, tol=float(take.tol), klo=int(take.klo), khi=int(take.khi), M=M,
                          full=take.metrics == "all", window=take.metrics != "peak")
    every = take.every
    n_rec = (spec.nsteps // every + 1) if every else 0
    widths = spec.record_widths()
    rec = kernels.Records(*(np.empty(n_rec * w * L) for w in widths))
    cfg = spec.config()._replace(every=every or spec.nsteps + 1)
    status = np.zeros((3, L), dtype=np.int64)
    inputs = KernelInputs(V=Vv, config=cfg, maps=spec.maps(spec.plant, lanes=L), wind=wind_state(winds, spec.dt),
                          noise=noise_spec(noises), records=rec, metrics=met, status=status, work=kernels.work(L))
    run = (one_run_kernel if kernel is None else kernel)(spec, inputs)
    args = (inputs.V, 0, spec.nsteps + 1, inputs.config, inputs.maps, inputs.wind, inputs.noise, rec, met, status,
            inputs.work, spec.plant_data())
    ensure_compiled(run, args)  # once per machine: the first process compiles, the others load it
    run(*args)
    keep = slice(0, n)
    out = {"V": Vv.reshape(kernels.NV, L)[:, keep].copy(), "M": M.reshape(kernels.NMET, L)[:, keep].copy(),
           "status": status[:, keep].copy()}
    if n_rec:
        out["records"] = [r.reshape(n_rec, w, L)[:, :, keep].transpose(2, 0, 1).copy() for r, w in zip(rec, widths)]
    return out


def _chunk(spec: RunSpec, x0s, winds, take: _Take, noises):
    """Blocks of one chunk of runs, in order (a task of an executor: module-level, picklable)."""
    L = kernels.LANES
    return [_block(spec, x0s[i:i + L], winds[i:i + L], take, noises[i:i + L])
            for i in range(0, len(x0s), L)]


def _window_steps(window, dt, nsteps):
    """The steps k with window[0] <= k dt <= window[1], exactly as metrics.window_errors selects samples."""
    lo, hi = window
    klo = max(0, math.ceil(lo / dt) - 1)
    while klo * dt < lo:
        klo += 1
    khi = min(nsteps, math.floor(hi / dt) + 1)
    while khi * dt > hi:
        khi -= 1
    if klo > khi:
        raise ValueError(f"window {tuple(window)} contains no step of the grid k dt, dt = {dt:g}")
    return klo, khi


@run_settings
def simulate_ensemble(model: LinearModel, x0, *, wind=None, noise=None, record_every=None, tol=1e-2, window=None,
                      metrics="all", workers=None, executor=None, chunk_runs=None, **settings) -> EnsembleResult:
    """N closed loops of :func:`~stewart.simulation.simulate` at once, with their metrics.

    Takes the run settings of :func:`~stewart.simulation.simulate`, shared by every run, except the
    four that are per run here (``x0``, ``wind``, ``noise``, ``record_every``).

    Parameters
    ----------
    model : LinearModel
        The plant, observers' and controller's model of every run.
    x0 : array_like, shape (N, 6)
        One initial state per run.
    %(run_settings)s
    wind : None, SinusoidalWind, sequence of N SinusoidalWind, or WindInV
        None: Section VI's wind in every run; one wind for all; one per run; or per-run winds in
        the set V drawn from seeds (:class:`WindInV`). Every wind is evaluated in the loop.
    noise : None, UniformNoise or sequence of N UniformNoise
        Measurement noise, drawn in the loop from its seed: the same for every run, or one per run;
        a sampled noise (a callable or an array) is one run's: :func:`~stewart.simulation.simulate`.
    record_every : int, optional
        Also record every ``record_every``-th step of every run (memory N x T/(dt record_every)):
        :attr:`EnsembleResult.records`, and each observer's under its name in
        :attr:`EnsembleResult.estimates`.
    tol : float
        Velocity-error tolerance of the convergence times.
    window : (float, float), optional
        Window of the steady errors; the second half of the horizon by default.
    metrics : {"all", "margins", "peak"}
        "all": every observer metric. "margins": only what the claims' margins read
        (:func:`stewart.falsify.margins`: the peak, observer (14)'s identification errors, the divergence
        and the physical record, the same numbers as with "all"); "peak": the same without the
        identification errors (what the stabilization and physical claims read). What is not tracked is NaN. A search
        runs the least its claim reads, for less work per step (:data:`METRICS`).
    workers : int, optional
        Threads (one block of runs each at a time); the machine's cores by default.
    executor : concurrent.futures.Executor, optional
        Run chunks of the ensemble as tasks of this executor instead (for example
        ``distributed.Client(...).get_executor()``); ``workers`` is then ignored.
    chunk_runs : int, optional
        Runs per task, rounded up to a multiple of LANES; with an executor, about N / 4 by default.

    Returns
    -------
    EnsembleResult
        Every run's metrics (and records, with ``record_every``).

    Notes
    -----
    A diverging run (a state beyond 1e6 or not finite) is flagged in ``diverged`` with its time,
    and the others go on. Each run's numbers are those of ``simulate()`` of the same run followed
    by :func:`stewart.metrics.observer_report` with ``record_every=1``: a lane performs exactly the
    floating-point operations of a single run.

    Examples
    --------
    >>> from stewart.model import paper_model
    >>> res = simulate_ensemble(paper_model(), [[0.1, 0, 0, 0, 0, 0], [0, 0, 0.1, 0, 0, 0]], T=4.0, dt=1e-3)
    >>> res.x_final.shape, bool(res.diverged.any())
    ((2, 6), False)
    """
    t0 = time.perf_counter()
    x0 = check.array("x0", x0, (None, 6))
    N = x0.shape[0]
    if N == 0:
        raise ValueError("x0 must hold at least one run, got shape (0, 6)")
    # the shared settings, checked as simulate() checks them (the ensemble's memory is checked below)
    budget = settings.pop("memory_budget_bytes", None)
    spec = RunSpec.build(model, x0=x0[0], memory_budget_bytes=1 << 62, **settings)
    noises = _noises(noise, N)
    tol = check.positive("tol", tol)
    metrics = check.choice("metrics", metrics, METRICS)
    window = (0.5 * spec.T, spec.T) if window is None else check.interval("window", window, within=(0.0, spec.T))
    klo, khi = _window_steps(window, spec.dt, spec.nsteps)
    every = None if record_every is None else check.integer("record_every", record_every, minimum=1)
    executor = check.executor("executor", executor)
    workers = (os.cpu_count() or 1) if workers is None else check.integer("workers", workers, minimum=1)
    _check_memory(N, spec.nsteps, every, sum(spec.record_widths()),
                  memory_budget() if budget is None else check.integer("memory_budget_bytes", budget, minimum=1),
                  wind_bytes(wind))
    winds = _winds(wind, N)
    LN = kernels.LANES
    if chunk_runs is None:  # an executor gets about 4 tasks, threads one block each at a time
        if executor is not None:
            chunk = max(LN, math.ceil(N / (4 * LN)) * LN)
        else:  # fewer runs than the threads' blocks: shared out, so that no core idles on a search's population
            chunk = LN if N > LN * workers else math.ceil(N / workers)
            if spec.plant == "nonlinear":  # a block of NONLINEAR_LANES costs the same half-filled: never split one
                chunk = max(chunk, kernels.NONLINEAR_LANES)
    else:
        chunk = math.ceil(check.integer("chunk_runs", chunk_runs, minimum=1) / LN) * LN
    generic()  # the loop generated and imported here, before any worker thread asks for it
    starts = list(range(0, N, chunk))
    take = _Take(tol, klo, khi, every, metrics)
    args = [(spec, [x0[i] for i in range(s, min(s + chunk, N))], winds[s:s + chunk], take, noises[s:s + chunk])
            for s in starts]
    if executor is not None:
        futures = [executor.submit(_chunk, *a) for a in args]
        blocks = [b for f in futures for b in f.result()]
    elif workers == 1 or len(args) == 1:
        blocks = [b for a in args for b in _chunk(*a)]
    else:
        with cf.ThreadPoolExecutor(max_workers=workers) as pool:
            blocks = [b for chunk_blocks in pool.map(lambda a: _chunk(*a), args) for b in chunk_blocks]
    return _assemble(blocks, spec, x0, take, window, workers if executor is None else None, time.perf_counter() - t0)


#: Bytes one run holds without records and with a wind shared by every run: its slice of every metric
#: array and the assembled copies. Measured as tracemalloc's peak over N = 2e4 and 4e4 runs under Section
#: VI's wind: 2.65 kB a run, rounded up. Per-run winds add what :func:`wind_bytes` counts.
RUN_BYTES = 2700


def wind_bytes(wind) -> int:
    """The bytes the ensemble allocates per run for the winds ``wind`` (as :func:`simulate_ensemble` takes them).

    A shared wind costs nothing per run; a list of winds, one reference each (the caller holds the
    winds); a :class:`WindInV` draws one :class:`SinusoidalWind` per run, counted as its object, its
    ``__dict__`` and its four arrays take (``sys.getsizeof``, data included): about 1 kB with four modes.

    Parameters
    ----------
    wind : None, SinusoidalWind, sequence of SinusoidalWind or WindInV

    Returns
    -------
    int
    """
    import sys

    if isinstance(wind, WindInV):
        w = wind.wind(0)
        return sys.getsizeof(w) + sys.getsizeof(vars(w)) + sum(
            sys.getsizeof(getattr(w, f)) for f in ("offset", "amplitude", "omega", "phase"))
    if isinstance(wind, (list, tuple)):
        return 8
    return 0


def memory_estimate(N: int, nsteps: int, every: int | None, width: int, per_wind: int = 0) -> int:
    """Bytes an ensemble of N runs allocates (what :func:`simulate_ensemble` checks against its budget).

    Parameters
    ----------
    N : int
        Runs.
    nsteps : int
        Steps of each run.
    every : int or None
        Its ``record_every`` (None: no records).
    width : int
        Values recorded per sample.
    per_wind : int
        :func:`wind_bytes` of its winds.

    Returns
    -------
    int
    """
    # records twice: each block's copy, then the assembled arrays they are concatenated into
    return N * (RUN_BYTES + per_wind + (2 * (nsteps // every + 1) * width * 8 if every else 0))


def _check_memory(N: int, nsteps: int, every: int | None, width: int, budget: int, per_wind: int = 0) -> None:
    """Refuse, before any work, an ensemble whose memory (records of ``width`` values a step, or none) exceeds ``budget``."""

    need = memory_estimate(N, nsteps, every, width, per_wind)
    if need > budget:
        hint = "use a larger record_every or fewer runs" if every else "split x0 into smaller ensembles"
        raise ValueError(f"x0 holds N = {N} runs, which would take {need / 1e9:.3g} GB ({need // N} bytes a run), "
                         f"more than the memory budget of {budget / 1e9:.3g} GB (STEWART_MEMORY_BUDGET): {hint}")


def _noises(noise, N):
    """One UniformNoise (or None) per run."""
    if noise is None or isinstance(noise, UniformNoise):
        return [noise] * N
    if isinstance(noise, (list, tuple)) and len(noise) == N and all(isinstance(n, UniformNoise) for n in noise):
        return list(noise)
    raise TypeError(f"noise must be None, a UniformNoise or a sequence of N = {N} UniformNoise, got "
                    f"{type(noise).__name__}{f' of length {len(noise)}' if hasattr(noise, '__len__') else ''}; "
                    "a sampled noise (callable or array) is one run's: use simulate()")


def _winds(wind, N):
    if wind is None:
        return [SinusoidalWind.paper()] * N
    if isinstance(wind, SinusoidalWind):
        return [wind] * N
    if isinstance(wind, WindInV):
        if len(wind) != N:
            raise ValueError(f"wind must give one seed per run: {len(wind)} seeds for {N} runs")
        return [wind.wind(i) for i in range(N)]
    if isinstance(wind, (list, tuple)) and all(isinstance(w, SinusoidalWind) for w in wind):
        if len(wind) != N:
            raise ValueError(f"wind must give one SinusoidalWind per run: {len(wind)} winds for {N} runs")
        return list(wind)
    raise TypeError(f"wind must be None, a SinusoidalWind, a sequence of them, or a WindInV, got "
                    f"{type(wind).__name__}")


def _assemble(blocks, spec, x0, take, window, workers, wall):
    R = kernels.STATE_ROWS
    Vall = np.concatenate([b["V"] for b in blocks], axis=1)
    M = np.concatenate([b["M"] for b in blocks], axis=1)
    status = np.concatenate([b["status"] for b in blocks], axis=1)
    N = x0.shape[0]
    diverged = status[0] != 0
    dt, nsteps = spec.dt, spec.nsteps
    n_win = _window_steps(window, dt, nsteps)
    n_in = n_win[1] - n_win[0] + 1

    nq, shape = kernels.NQ, (kernels.NOBS, kernels.CHANNELS, N)

    def q(row):  # (observers, channels, N) -> (observers, N, channels), NaN for the diverged runs
        a = M[row * nq:(row + 1) * nq].reshape(shape).transpose(0, 2, 1).copy()
        a[:, diverged] = np.nan
        return a

    last = M[kernels.MET_LAST_BAD * nq:(kernels.MET_LAST_BAD + 1) * nq].reshape(shape).transpose(0, 2, 1)
    conv = np.where(last < 0, 0.0, (last + 1) * dt)
    conv = np.where(last >= nsteps, np.nan, conv)
    conv[:, diverged] = np.nan
    vel, pos, ide, sq = (q(r) for r in (kernels.MET_VEL, kernels.MET_POS, kernels.MET_ID, kernels.MET_ID_SQ))
    if take.metrics != "all":  # not tracked: never numbers that look like metrics
        conv, vel, pos, sq = (np.full_like(a, np.nan) for a in (conv, vel, pos, sq))
    if take.metrics != "all":  # the identification claim reads observer (14)'s; "peak" no identification at all
        others = [o for o in range(kernels.NOBS) if o != kernels.ID_OBSERVER or take.metrics == "peak"]
        ide[others] = np.nan
    peak = M[kernels.MET_PEAK * nq:(kernels.MET_PEAK + 1) * nq].max(axis=0)
    peak[diverged] = np.inf
    x_final = Vall[R["x"]:R["x"] + 6].T.copy()
    x_final[diverged] = np.nan
    t_div = np.where(diverged, status[1] * dt, np.nan)
    records = None
    every, tol = take.every, take.tol
    if every:
        parts = [b["records"] for b in blocks]
        records = {"t": np.arange(0, nsteps + 1, every) * dt}
        # a diverged lane is zeroed and goes on with the others: what it records from then on is not
        # the run, so from its divergence step each of its records is NaN (never zeros, never a restart)
        after = np.arange(0, nsteps + 1, every)[None, :] >= np.where(diverged, status[1], nsteps + 1)[:, None]
        for i, (name, width) in enumerate(zip(_FIELDS, spec.record_widths())):
            if width:  # an observer the runs did not run records nothing
                records[name] = np.concatenate([p[i] for p in parts], axis=0)
                records[name][after] = np.nan
    settings = dict(spec.settings(), tol=tol, window=tuple(window), n_runs=N, lanes=kernels.LANES, workers=workers,
                    wall_seconds=wall)
    settings.pop("x0", None)
    if take.metrics != "all":
        settings["metrics"] = take.metrics
    rms = np.sqrt(sq / n_in)
    params = spec.model.params
    metrics = {name: ObserverMetrics(convergence_t=conv[o], convergence_t_seconds=to_seconds(conv[o], params),
                                     identification=ide[o], identification_rms=rms[o], max_velocity_error=vel[o],
                                     max_position_error=pos[o])
               for name, o in ((name, kernels.OBSERVERS.index(kind)) for name, kind in spec.estimate_names().items())}
    # the run's names for its observers, as one run's Trajectory.estimates: records are kept by kind
    estimates = {} if records is None else {
        name: Estimate(xhat=records[f"xhat_{kind}"], z=records[f"z_{kind}"], zeq=records.get(f"zeq_{kind}"))
        for name, kind in spec.estimate_names().items()}
    least, first, which = Vall[R["physical"]:R["physical"] + 3]  # kept when a lane diverges
    if spec.plant == "nonlinear":
        physical = dict(physical_slack=least.copy(), t_physical=np.where(first >= 0, first * dt, np.nan),
                        physical_limit=[kernels.LIMITS[int(c)] for c in which])
    else:  # the linear plant keeps no physical record
        physical = dict(physical_slack=np.full(N, np.nan), t_physical=np.full(N, np.nan), physical_limit=[""] * N)
    return EnsembleResult(
        x_final=x_final, peak=peak, diverged=diverged, t_diverged=t_div,
        diverged_state=[kernels.STATUS[int(c)] if c else "" for c in status[0]], x0=x0.copy(), records=records,
        metrics=metrics, estimates=estimates, settings=settings, **physical)

