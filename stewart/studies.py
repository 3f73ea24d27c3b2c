"""Studies beyond the paper: discretization, noise, gain scale, Monte Carlo over the uncertainty sets.

Each study point is a plain function of its parameters returning a dataclass of numbers (with
``as_dict`` for the results file), so a sweep can map it over a grid with any executor
(:mod:`stewart.sweep`) and plotting reads fields, never display labels.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from . import _validate as check
from . import metrics
from .records import Record, unsaved
from .disturbances import SinusoidalWind, UniformNoise, wind_in_V, wind_potential
from .ensemble import sample_ball, simulate_ensemble
from .model import by_name, derived_model
from .observers import ExtendedHighGainObserver, second_order_gains, theorem1
from .settings import LOOP_SCHEMES, X0_PAPER
from .simulation import SimulationDiverged, simulate, simulate_nonlinear

__all__ = ["ERRORS", "LABELS", "THEORY", "Errors", "Chattering", "ErrorPoint", "error_point", "fit_slopes",
           "GainScaleRow", "gain_scale_rows", "MonteCarloSummary", "monte_carlo", "NonlinearPoint",
           "nonlinear_point", "AxisPoint", "alpha_axis_scan", "axis_point", "wind_in_V", "wind_potential", "monte_carlo_point",
           "explore_run"]


@dataclass(frozen=True)
class Errors(Record):
    """Steady errors of one run: max over the window and the channels.

    Attributes
    ----------
    velocity_second, velocity_third : float
        |x_2j - xhat_2j| of observers (7) and (14).
    identification_filtered : float
        |g - z~| of the filtered injection (12) (the standard procedure).
    identification_third : float
        |g - zhat| of the third-order estimate (17) (the extended order approach).
    identification_raw : float
        |g - z_eq| of the unfiltered injection (11).
    """

    velocity_second: float
    velocity_third: float
    identification_filtered: float
    identification_third: float
    identification_raw: float

    #: How tables and figures name each field (a class attribute, not a field: figures read it off the
    #: records they draw, so that stewart.plotting need not import this module and the engine with it).
    LABELS: ClassVar[dict] = {"velocity_second": "velocity, 2nd order", "velocity_third": "velocity, 3rd order",
                              "identification_filtered": "identification, filtered (12)",
                              "identification_third": "identification, 3rd order (17)",
                              "identification_raw": "identification, raw injection"}


#: The fields of :class:`Errors` and how tables and figures name them.
LABELS = Errors.LABELS
ERRORS = tuple(LABELS)

#: Expected orders in dt of the steady errors, by scheme and quantity (see notebook 04).
THEORY = {
    "euler": {"velocity_second": 1.0, "velocity_third": 2.0, "identification_filtered": 0.5,
              "identification_third": 1.0},
    "implicit": {"velocity_second": 1.0, "velocity_third": 2.0, "identification_filtered": 0.5,
                 "identification_raw": 1.0, "identification_third": 1.0},
}


@dataclass(frozen=True)
class Chattering(Record):
    """Chattering amplitude of each estimate over the window (:func:`metrics.chattering_amplitude`).

    Attributes
    ----------
    filtered, third, raw : float
        Of the filtered injection (12), the estimate (17) and the raw injection (11).
    """

    filtered: float
    third: float
    raw: float


@dataclass(frozen=True)
class ErrorPoint(Record):
    """One closed-loop run of :func:`error_point`.

    Attributes
    ----------
    dt, L, noise_eps : float
    scheme : str
    errors : Errors
    chattering : Chattering
    convergence_t_second, convergence_t_third : float
        Convergence time of the slowest channel (normalized; NaN when a channel never settles).
    final_deviation : float
        max |x(T)|.
    f_plus : list of float
        max_t |g_j| per channel (the bound of condition (9) on this run).
    max_gdot : float
        max |dg/dtau| over the run and the channels.
    """

    dt: float
    scheme: str
    L: float
    noise_eps: float
    errors: Errors
    chattering: Chattering
    convergence_t_second: float
    convergence_t_third: float
    final_deviation: float
    f_plus: list
    max_gdot: float


def _horizon(T, dt, window=None):
    """T > 0, 0 < dt < T and a window inside [0, T], named in the message: checked before any work."""
    T = check.positive("T", T)
    dt = check.in_range("dt", dt, 0.0, T)
    return T, dt, None if window is None else check.interval("window", window, within=(0.0, T))


def _slowest(ct) -> float:
    return float(np.max(ct)) if np.all(np.isfinite(ct)) else math.nan


def error_point(dt: float, scheme: str, *, T: float = 20.0, window=(8.0, 20.0), L: float = 1.0,
                model_name: str = "paper", x0=X0_PAPER, noise_eps: float = 0.0, seed: int = 0,
                tol: float = 1e-2) -> ErrorPoint:
    """Steady errors, chattering and convergence times of one closed-loop run.

    Parameters
    ----------
    dt : float
        Step (normalized time); the filter constant is sqrt(dt) as in Section VI.
    scheme : {"euler", "implicit"}
    T : float
        Horizon (normalized time).
    window : (float, float)
        Window of the steady errors.
    L : float
        Gain scale of both observers.
    model_name : {"paper", "formula", "derived"}
    x0 : sequence of 6 floats
        Initial state; Section VI's by default.
    noise_eps : float
        Amplitude of uniform measurement noise on y (0: none), drawn from ``seed``.
    seed : int
        Seed of the noise.
    tol : float
        Velocity-error tolerance of the convergence times.

    Returns
    -------
    ErrorPoint
        The errors, chattering and convergence times of both observers.
    """
    T, dt, window = _horizon(T, dt, window)
    check.choice("scheme", scheme, LOOP_SCHEMES)
    check.positive("L", L), check.positive("tol", tol), check.integer("seed", seed, minimum=0)
    noise = UniformNoise(noise_eps, seed) if check.nonnegative("noise_eps", noise_eps) > 0 else None
    tr = simulate(by_name(model_name), T=T, dt=dt, L=L, x0=x0, scheme=scheme, noise=noise)
    rep = metrics.observer_report(tr, tol, window)
    errors = Errors(
        velocity_second=float(rep["second"].max_velocity_error.max()),
        velocity_third=float(rep["third"].max_velocity_error.max()),
        identification_filtered=float(rep["second"].identification.max()),
        identification_third=float(rep["third"].identification.max()),
        identification_raw=float(metrics.window_errors(tr.t, tr.g - tr.estimates["second"].zeq, window)["max"].max()))
    chat = Chattering(*(float(metrics.chattering_amplitude(tr.t, z, window).max())
                        for z in (tr.estimates["second"].z, tr.estimates["third"].z, tr.estimates["second"].zeq)))
    return ErrorPoint(dt=float(dt), scheme=scheme, L=float(L), noise_eps=float(noise_eps), errors=errors,
                      chattering=chat, convergence_t_second=_slowest(rep["second"].convergence_t),
                      convergence_t_third=_slowest(rep["third"].convergence_t),
                      final_deviation=float(np.abs(tr.x[-1]).max()), f_plus=np.abs(tr.g).max(axis=0).tolist(),
                      max_gdot=float(np.abs(np.diff(tr.g, axis=0) / dt).max()))


def fit_slopes(xs, ys) -> float:
    """Least-squares slope of log(ys) against log(xs).

    Parameters
    ----------
    xs, ys : array_like
        Positive data.

    Returns
    -------
    float
        The least-squares slope of log ys against log xs.
    """
    xs, ys = check.array("xs", xs, (None,), positive=True), check.array("ys", ys, (None,), positive=True)
    if xs.size != ys.size or xs.size < 2:
        raise ValueError(f"xs and ys must hold the same number (>= 2) of points, got {xs.size} and {ys.size}")
    return float(np.polyfit(np.log(xs), np.log(ys), 1)[0])


@dataclass(frozen=True)
class GainScaleRow(Record):
    """One gain scale L of the gain-scale study (notebook 05).

    Attributes
    ----------
    L : float
    convergence_t_second, convergence_t_third : float
        Slowest channel (normalized time; NaN: does not settle).
    velocity_error_second, identification_error_third : float
        Steady errors over the window.
    theorem1_channels : int
        Channels on which the cited Theorem 1 holds with f+ measured on the run.
    gdot_within_L : bool
        max |dg/dtau| <= L (the third-order observer's requirement).
    """

    L: float
    convergence_t_second: float
    convergence_t_third: float
    velocity_error_second: float
    identification_error_third: float
    theorem1_channels: int
    gdot_within_L: bool


def gain_scale_rows(points, p: float = 0.1) -> list[GainScaleRow]:
    """The gain-scale table from error points at several L (Theorem 1 checked per channel).

    Parameters
    ----------
    points : list of ErrorPoint
        One per gain scale.
    p : float
        Theorem 1's constant.

    Returns
    -------
    list of GainScaleRow
        One per point, with Theorem 1 at its L.
    """

    p = check.in_range("p", p, 0.0, 1.0)
    rows = []
    for pt in points:
        a_root, a_sign = second_order_gains(pt.L)
        holds = sum(theorem1(a_root, a_sign, f, p=p).cited_holds for f in pt.f_plus)
        rows.append(GainScaleRow(L=pt.L, convergence_t_second=pt.convergence_t_second,
                                 convergence_t_third=pt.convergence_t_third,
                                 velocity_error_second=pt.errors.velocity_second,
                                 identification_error_third=pt.errors.identification_third,
                                 theorem1_channels=int(holds), gdot_within_L=bool(pt.max_gdot <= pt.L)))
    return rows


@dataclass(frozen=True)
class MonteCarloSummary(Record):
    """Outcome of :func:`monte_carlo`: which runs succeed, with a confidence interval.

    A run succeeds when it does not diverge, every channel of the third-order observer converges
    (velocity error <= ``tol`` to the end) and its identification error over the window stays
    below ``id_tol``.

    Attributes
    ----------
    n, n_success, n_diverged : int
    fraction : float
        n_success / n.
    ci : (float, float)
        95 % Clopper-Pearson interval of the success probability (``scipy.stats.binomtest``).
    success : ndarray (n,) bool
    worst : int
        The run with the largest identification error (the diverged ones excepted).
    worst_x0 : list of float
    worst_identification, worst_convergence_t : float
    failures : list of dict
        Up to 20 failing runs: index, |x0|, |x1(0)|, the channels that fail, divergence time.
    criterion : str
    ensemble : EnsembleResult
        Every run's metrics (not written to the results file).
    """

    n: int
    n_success: int
    n_diverged: int
    fraction: float
    ci: tuple
    success: np.ndarray = unsaved()
    worst: int
    worst_x0: list
    worst_identification: float
    worst_convergence_t: float
    failures: list
    criterion: str
    ensemble: object = unsaved(repr=False, compare=False)


def monte_carlo(model, x0, wind, *, T: float, dt: float, window, tol: float = 1e-2, id_tol: float = 1e-2,
                workers=None, executor=None) -> MonteCarloSummary:
    """Run :func:`stewart.ensemble.simulate_ensemble` over the samples and summarize its successes.

    Parameters
    ----------
    model : LinearModel
        The plant, observers' and controller's model.
    x0 : array_like (n, 6)
        The samples' initial states.
    wind : None, SinusoidalWind, sequence or WindInV
        As :func:`stewart.ensemble.simulate_ensemble` takes it.
    T, dt : float
        Horizon and step (normalized time).
    window : (float, float)
        Window of the steady errors.
    tol : float
        Velocity-error tolerance of convergence.
    id_tol : float
        Largest identification error counted as a success.
    workers : int, optional
        Threads of the ensemble (this machine's cores by default).
    executor : concurrent.futures.Executor, optional
        Runs the ensemble's chunks there instead (a dask cluster's ``Client(...).get_executor()``).

    Returns
    -------
    MonteCarloSummary
        The successes, their interval and the worst sample.
    """
    from scipy.stats import binomtest


    T, dt, window = _horizon(T, dt, window)
    tol, id_tol = check.positive("tol", tol), check.positive("id_tol", id_tol)
    res = simulate_ensemble(model, x0, T=T, dt=dt, wind=wind, window=window, tol=tol, workers=workers,
                            executor=check.executor("executor", executor))
    conv = np.all(np.isfinite(res.metrics["third"].convergence_t), axis=1)
    ident = np.nanmax(np.where(np.isnan(res.metrics["third"].identification), np.inf, res.metrics["third"].identification), axis=1)
    success = ~res.diverged & conv & (ident < id_tol)
    n, k = success.size, int(success.sum())
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="exact")
    finite = np.where(res.diverged, -np.inf, ident)
    worst = int(np.argmax(finite))
    failures = []
    for i in np.flatnonzero(~success)[:20]:
        failures.append({"index": int(i), "x0_norm": float(np.linalg.norm(res.x0[i])), "abs_x1_0": abs(float(res.x0[i, 0])),
                         "channels_not_converged": [j + 1 for j in range(3)
                                                    if not np.isfinite(res.metrics["third"].convergence_t[i, j])],
                         "identification": float(ident[i]), "diverged": bool(res.diverged[i]),
                         "t_diverged": float(res.t_diverged[i])})
    return MonteCarloSummary(
        n=n, n_success=k, n_diverged=int(res.diverged.sum()), fraction=k / n, ci=(float(ci.low), float(ci.high)),
        success=success, worst=worst, worst_x0=res.x0[worst].tolist(), worst_identification=float(ident[worst]),
        worst_convergence_t=float(np.nanmax(res.metrics["third"].convergence_t[worst])) if conv[worst] else math.nan,
        failures=failures, ensemble=res,
        criterion=f"no divergence, third-order velocity errors <= {tol:g} to the end, identification < {id_tol:g} "
                  f"over {tuple(res.settings['window'])}")


def monte_carlo_point(i: int, *, mu: float, v0: float, w0: float, seed: int = 0, T: float = 20.0,
                      dt: float = 1e-4, window=(10.0, 20.0), scheme: str = "euler", tol: float = 1e-2) -> dict:
    """Sample ``i`` of a Monte Carlo, one ``simulate()``: x0 uniform in |x0| <= mu and a wind in V, from (seed, i).

    :func:`monte_carlo` runs thousands of these at once; this single-run form is what it is tested against.

    Parameters
    ----------
    i : int
        Sample index.
    mu : float
        Radius of the ball.
    v0, w0 : float
        Bounds of the set V.
    seed : int
        Seed of the sample's x0 and wind (with ``i``).
    T, dt : float
        Horizon and step (normalized time).
    window : (float, float)
        Window of the steady errors.
    scheme : {"euler", "implicit"}
        The discretization.
    tol : float
        Velocity-error tolerance.

    Returns
    -------
    dict
        The sample's x0 norm, success, divergence and errors.
    """
    i, seed = check.integer("i", i, minimum=0), check.integer("seed", seed, minimum=0)
    mu, v0, w0 = check.positive("mu", mu), check.positive("v0", v0), check.positive("w0", w0)
    T, dt, window = _horizon(T, dt, window)
    check.choice("scheme", scheme, LOOP_SCHEMES), check.positive("tol", tol)
    x0 = sample_ball(mu, 1, seed=seed * 100003 + i)[0]
    w = SinusoidalWind.in_V(v0=v0, w0=w0, seed=seed * 100003 + i)
    tr = simulate(by_name("paper"), T=T, dt=dt, x0=x0, wind=w, scheme=scheme, record_every=10)
    rep = metrics.observer_report(tr, tol, window)
    return {"i": i, "x0": x0.tolist(), "x0_norm": float(np.linalg.norm(x0)),
            "convergence_t_third": float(np.nanmax(rep["third"].convergence_t)),
            "convergence_t_second": float(np.nanmax(rep["second"].convergence_t)),
            "identification_third": float(rep["third"].identification.max()),
            "identification_filtered": float(rep["second"].identification.max()),
            "final_deviation": float(np.abs(tr.x[-1]).max())}


def explore_run(*, L: float = 1.0, dt: float = 1e-4, scheme: str = "euler", wind_scale: float = 1.0,
                noise_eps: float = 0.0, compensate: bool = True, T: float = 10.0, seed: int = 0,
                ehgo_eps: float = 0.0):
    """The closed loop behind ``notebooks/explore.ipynb``: Section VI's run with its knobs exposed.

    ``wind_scale`` multiplies Section VI's wind 0.1 + 0.5 sin(t); ``noise_eps`` adds uniform noise to y;
    ``ehgo_eps`` > 0 runs the extended high-gain observer beside the paper's two (``"ehgo"``).

    Parameters
    ----------
    L : float
        Gain scale of both observers.
    dt : float
        Step (normalized time).
    scheme : {"euler", "implicit"}
        The discretization.
    wind_scale : float
        Factor on Section VI's wind (>= 0).
    noise_eps : float
        Uniform noise amplitude on y (>= 0).
    compensate : bool
        The compensated control u = u0 + u1 (True) or the nominal one.
    T : float
        Horizon (normalized time).
    seed : int
        Seed of the noise.
    ehgo_eps : float
        The eps of an :class:`~stewart.observers.ExtendedHighGainObserver` run beside the paper's two
        (it feeds nothing); 0: not run.

    Returns
    -------
    Trajectory
        The run (:class:`~stewart.simulation.SimulationDiverged` where it diverges).
    """
    T, dt, _ = _horizon(T, dt)
    check.positive("L", L), check.choice("scheme", scheme, LOOP_SCHEMES), check.boolean("compensate", compensate)
    wind_scale = check.nonnegative("wind_scale", wind_scale)
    noise_eps = check.nonnegative("noise_eps", noise_eps)
    seed = check.integer("seed", seed, minimum=0)
    ehgo_eps = check.nonnegative("ehgo_eps", ehgo_eps)
    n = int(round(T / dt)) + 1
    noise = UniformNoise(noise_eps, seed) if noise_eps > 0 else None
    added = {"ehgo": ExtendedHighGainObserver(eps=ehgo_eps)} if ehgo_eps > 0 else None
    return simulate(by_name("paper"), T=T, dt=dt, L=L, scheme=scheme, compensate=compensate,
                    wind=SinusoidalWind.paper().scaled(wind_scale), noise=noise, observers=added,
                    record_every=max(1, n // 20000))


@dataclass(frozen=True)
class NonlinearPoint(Record):
    """Section VI's run from ``scale`` times its x0 on the nonlinear plant (:func:`nonlinear_point`).

    Attributes
    ----------
    scale, x0_norm : float
    diverged : bool
    message : str
        The divergence message ("" when it did not diverge).
    gap : float
        max |x_nonlinear - x_linear| (NaN when diverged).
    convergence_t_third, identification_third, final_deviation, final_deviation_linear : float
    """

    scale: float
    x0_norm: float
    diverged: bool
    message: str = ""
    gap: float = math.nan
    convergence_t_third: float = math.nan
    identification_third: float = math.nan
    final_deviation: float = math.nan
    final_deviation_linear: float = math.nan


def nonlinear_point(scale: float, K, *, T: float = 20.0, dt: float = 1e-4, window=(10.0, 20.0),
                    scheme: str = "euler", tol: float = 1e-2) -> NonlinearPoint:
    """Section VI's run from ``scale`` times its initial condition, nonlinear plant vs linear model.

    Returns the largest gap between the two plants' trajectories, the nonlinear run's convergence
    time, identification error and final deviation, or ``diverged`` with the message.

    Parameters
    ----------
    scale : float
        Multiple of Section VI's x0.
    K : array_like (3, 6)
        Gains on the derived model's leg inputs.
    T, dt : float
        Horizon and step (normalized time).
    window : (float, float)
        Window of the steady errors.
    scheme : {"euler", "implicit"}
    tol : float
        Velocity-error tolerance.

    Returns
    -------
    NonlinearPoint
        Its divergence, convergence and errors.
    """

    scale, K = check.positive("scale", scale), check.array("K", K, (3, 6))
    T, dt, window = _horizon(T, dt, window)
    check.choice("scheme", scheme, LOOP_SCHEMES), check.positive("tol", tol)
    x0 = scale * np.asarray(X0_PAPER)
    D = derived_model()
    lin = simulate(D, T=T, dt=dt, x0=x0, K=K, scheme=scheme, record_every=10)
    base = dict(scale=float(scale), x0_norm=float(np.linalg.norm(x0)))
    try:
        nl = simulate_nonlinear(D, T=T, dt=dt, x0=x0, K=K, scheme=scheme, record_every=10)
    except SimulationDiverged as exc:
        return NonlinearPoint(diverged=True, message=str(exc), **base)
    rep = metrics.observer_report(nl, tol, window)
    return NonlinearPoint(diverged=False, gap=float(np.abs(nl.x - lin.x).max()),
                          convergence_t_third=float(np.nanmax(rep["third"].convergence_t)),
                          identification_third=float(rep["third"].identification.max()),
                          final_deviation=float(np.abs(nl.x[-1]).max()),
                          final_deviation_linear=float(np.abs(lin.x[-1]).max()), **base)


@dataclass(frozen=True)
class AxisPoint(Record):
    """Section VI's closed loop from an initial alpha deviation alone (:func:`alpha_axis_scan`).

    Attributes
    ----------
    alpha0 : float
        x1(0); every other state starts at 0.
    convergence_t_alpha : float
        Convergence time of the alpha channel's velocity estimate, observer (14) (NaN: never).
    identification_alpha : float
        Max |g1 - zhat_1| over the window.
    max_gdot_alpha : float
        max |dg1/dtau| over the first 2 units of normalized time (the transient), against the
        observer's design bound L.
    max_alpha : float
        max |x1| over the run.
    """

    alpha0: float
    convergence_t_alpha: float
    identification_alpha: float
    max_gdot_alpha: float
    max_alpha: float


def alpha_axis_scan(amplitudes, *, T: float = 15.0, dt: float = 2e-4, window=None, tol: float = 1e-2,
                    executor=None):
    """Section VI's run (its wind, the printed gains) from x0 = (a, 0, 0, 0, 0, 0) for each amplitude a.

    The third-order observer needs |dg/dtau| <= L; the alpha channel's perturbation
    g1 = 5.196 w_x x1 grows with the deviation, so a large enough initial alpha outruns it.

    Parameters
    ----------
    amplitudes : sequence of float
        Initial alpha deviations.
    T, dt : float
        Horizon and step (normalized time).
    window : (float, float), optional
        The second half of the horizon by default.
    tol : float
        Velocity-error tolerance of convergence.
    executor : concurrent.futures.Executor, optional
        Runs the amplitudes' runs there (one task each); in this process, one after the other, by default.

    Returns
    -------
    list of AxisPoint
        One per amplitude, in their order.
    """
    amplitudes = check.array("amplitudes", amplitudes, (None,))
    T, dt, window = _horizon(T, dt, window)
    window = (T / 2, T) if window is None else window
    tol = check.positive("tol", tol)
    executor = check.executor("executor", executor)
    if executor is None:
        return [axis_point(float(a), T=T, dt=dt, window=window, tol=tol) for a in amplitudes]
    futures = [executor.submit(axis_point, float(a), T=T, dt=dt, window=window, tol=tol) for a in amplitudes]
    return [f.result() for f in futures]


def axis_point(a: float, *, T: float, dt: float, window, tol: float) -> AxisPoint:
    """One run of :func:`alpha_axis_scan` from x0 = (a, 0, 0, 0, 0, 0) (a task of an executor: module-level).

    Parameters
    ----------
    a : float
        The initial alpha deviation.
    T, dt : float
        Horizon and step (normalized time).
    window : (float, float)
        The window of the steady errors.
    tol : float
        Velocity-error tolerance of convergence.

    Returns
    -------
    AxisPoint
        Its convergence time, identification error and rates.
    """
    tr = simulate(by_name("paper"), T=T, dt=dt, x0=(float(a), 0, 0, 0, 0, 0))
    rep = metrics.observer_report(tr, tol, window)
    early = tr.t <= 2.0
    gdot = np.abs(np.diff(tr.g[early, 0])) / dt
    return AxisPoint(alpha0=float(a), convergence_t_alpha=float(rep["third"].convergence_t[0]),
                     identification_alpha=float(rep["third"].identification[0]),
                     max_gdot_alpha=float(gdot.max()), max_alpha=float(np.abs(tr.x[:, 0]).max()))
