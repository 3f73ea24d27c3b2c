"""The third-order HOSM observer (14) against Khalil's extended high-gain observer (notebook 08).

Not in the paper. Both observers watch the same closed loop of Section VI (the high-gain one added
with ``observers=``, under the name :data:`NAME`); the comparison is made at equal convergence time
(:func:`match_eps` finds the high-gain observer's eps for the third-order observer's gain scale
L3), without and with measurement noise (:func:`pair_point`) and with each one's compensation in
the loop (:func:`closed_loop_rows`); :func:`ball_convergence` repeats the matching's premise over
initial states of a ball, through :func:`stewart.ensemble.simulate_ensemble`.

The linear theory the numbers are checked against: with e3 = g - xhat_3, the high-gain observer's
error transfer is e3 / g = s (s^2 + l1 s + l2) / p(s), p(s) = s^3 + l1 s^2 + l2 s + l3, l_i =
alpha_i / eps^i, so a slow perturbation leaves e3 = c1 g' + c2 g'' + ... with c1 = (alpha_2 / alpha_3)
eps and c2 = (alpha_1 / alpha_3 - alpha_2^2 / alpha_3^2) eps^2 (:func:`perturbation_bias`). From the
measurement, xhat_3 / y = l3 s^2 / p(s) and xhat_2 / y = (l2 s^2 + l3 s) / p(s): scaled by s = sigma /
eps they are eps^-2 and eps^-1 times functions of sigma, so white noise of spectral density sigma_n^2
dt gives standard deviations proportional to sigma_n sqrt(dt) eps^-5/2 and eps^-3/2
(:data:`WHITE_NOISE_ORDERS`), against the worst-case eps^-3 and eps^-2 of a bounded noise
(:data:`WORST_CASE_ORDERS`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq

from . import _validate as check
from . import metrics
from .disturbances import UniformNoise
from .ensemble import sample_ball, simulate_ensemble
from .model import by_name
from .observers import ExtendedHighGainObserver, third_order_gains
from .records import Record, unsaved
from .simulation import simulate

__all__ = ["NAME", "WHITE_NOISE_ORDERS", "WORST_CASE_ORDERS", "LEVANT_ORDERS", "PairPoint", "pair_point",
           "Matching", "match_eps", "ClosedLoopRow", "closed_loop_rows",
           "BallConvergence", "ball_convergence", "perturbation_bias", "ratio_text"]

#: The added observer's name in this module's runs (``Trajectory.estimates[NAME]``).
NAME = "hg"
#: Orders in eps of the high-gain observer's noise floors under white noise (module docstring).
WHITE_NOISE_ORDERS = {"identification": -2.5, "velocity": -1.5}
#: Orders in eps of its worst-case noise floors, a bounded noise |n| <= N: N eps^-3 and N eps^-2.
WORST_CASE_ORDERS = {"identification": -3.0, "velocity": -2.0}
#: Levant's worst-case orders in the noise amplitude of the third-order observer (n = 2, ref. [14]):
#: N^(1/3) for the perturbation (its second derivative), N^(2/3) for the velocity.
LEVANT_ORDERS = {"identification": 1 / 3, "velocity": 2 / 3}


def _settings(T, dt, window, tol, model_name):
    """The shared knobs, checked before any work (names in the messages)."""
    T = check.positive("T", T)
    dt = check.in_range("dt", dt, 0.0, T)
    window = check.interval("window", window, within=(0.0, T))
    return T, dt, window, check.positive("tol", tol), by_name(model_name)


def _seeds(seeds) -> tuple:
    seeds = tuple(check.each("seeds", seeds, check.integer, minimum=0))
    if not seeds:
        raise ValueError("seeds must hold at least one seed, got ()")
    return seeds


def _run(mdl, eps, L3, *, T, dt, noise=0.0, seed=0, feedback="third", record_every=1, alpha=(3.0, 3.0, 1.0)):
    """One closed loop with both observers: (14) at gain scale L3 and the high-gain one at eps."""
    return simulate(mdl, T=T, dt=dt, gains_third=third_order_gains(L3), feedback=feedback, record_every=record_every,
                    noise=UniformNoise(noise, seed) if noise > 0 else None,
                    observers={NAME: ExtendedHighGainObserver(eps=eps, alpha=alpha)})


def _slowest(ct) -> float:
    return float(np.max(ct)) if np.all(np.isfinite(ct)) else math.inf


def perturbation_bias(t, g, eps: float, alpha=(3.0, 3.0, 1.0)) -> np.ndarray:
    """The high-gain observer's error e3 = g - xhat_3 of a slow perturbation, c1 g' + c2 g'' (per channel).

    c1 = (alpha_2 / alpha_3) eps and c2 = (alpha_1 / alpha_3 - alpha_2^2 / alpha_3^2) eps^2, the first
    two terms of e3 / g at s -> 0 (module docstring); g' and g'' by finite differences of the samples.

    Parameters
    ----------
    t : ndarray (n,)
        Times (normalized).
    g : ndarray (n, 3)
        The true perturbation, sampled at t.
    eps : float
        The observer's time constant.
    alpha : sequence of 3 floats
        Its gains' constants.

    Returns
    -------
    ndarray (n, 3)
        The error c1 g' + c2 g'' (3 eps g' - 6 eps^2 g'' for the default alpha).
    """
    a1, a2, a3 = ExtendedHighGainObserver(eps=eps, alpha=alpha).alpha
    gdot = np.gradient(g, t, axis=0)
    return (a2 / a3) * eps * gdot + (a1 / a3 - (a2 / a3) ** 2) * eps**2 * np.gradient(gdot, t, axis=0)


def ratio_text(r: float) -> str:
    """A ratio as a checked output prints it: by its integer part from 2 up, else to one decimal.

    Sliding-mode trajectories differ in their last bits across CPUs; the integer part of a large
    ratio does not move with them, where its first decimal might.

    Parameters
    ----------
    r : float
        A positive ratio.

    Returns
    -------
    str
        The ratio in words.

    Examples
    --------
    >>> ratio_text(27.63), ratio_text(4.54), ratio_text(0.81)
    ('27x or more', '4x or more', '0.8x')
    """
    return f"{int(r)}x or more" if r >= 2 else f"{r:.1f}x"


@dataclass(frozen=True)
class PairPoint(Record):
    """Both observers on one closed loop (the worst over the noise seeds), fed back by (14).

    Attributes
    ----------
    eps, L3, noise : float
        The high-gain observer's eps, (14)'s gain scale, the noise amplitude on y.
    convergence_third, convergence_hg : float
        Slowest channel's convergence time (normalized; inf: never within tol).
    identification_third, identification_hg : float
        Max |g - z| over the window and the channels.
    velocity_third, velocity_hg : float
        Max velocity error over the window and the channels.
    peak_z_third, peak_z_hg : float
        Max |z| over the whole run (the transient's peaking; max |g| is ``peak_g``).
    peak_g : float
    bias_hg : float
        The linear theory's max over the window of |c1 g' + c2 g''| (:func:`perturbation_bias`).
    """

    eps: float
    L3: float
    noise: float
    convergence_third: float
    convergence_hg: float
    identification_third: float
    identification_hg: float
    velocity_third: float
    velocity_hg: float
    peak_z_third: float
    peak_z_hg: float
    peak_g: float
    bias_hg: float


def pair_point(eps: float, *, L3: float = 10.0, noise: float = 0.0, seeds=(0,), T: float = 10.0, dt: float = 1e-4,
               window=(5.0, 10.0), tol: float = 1e-2, model_name: str = "paper") -> PairPoint:
    """Convergence times, steady errors and peaks of both observers on Section VI's closed loop.

    Parameters
    ----------
    eps : float
        The high-gain observer's time constant.
    L3 : float
        Gain scale of the third-order observer (14) (:func:`stewart.observers.third_order_gains`).
    noise : float
        Amplitude of uniform noise on y (0: none); with noise, the worst over ``seeds``.
    seeds : sequence of int
        Seeds of the noise (the worst over them is kept).
    T, dt : float
        Horizon and step (normalized time).
    window : (float, float)
        Window of the steady errors.
    tol : float
        Velocity-error tolerance of the convergence times.
    model_name : {"paper", "formula", "derived"}
        The model.

    Returns
    -------
    PairPoint
        Both observers' convergence times and steady errors.
    """
    T, dt, window, tol, mdl = _settings(T, dt, window, tol, model_name)
    eps, L3 = check.positive("eps", eps), check.positive("L3", L3)
    noise = check.nonnegative("noise", noise)
    seeds = _seeds(seeds) if noise > 0 else (0,)
    worst: dict[str, float] = {}
    for seed in seeds:
        tr = _run(mdl, eps, L3, T=T, dt=dt, noise=noise, seed=seed)
        m = metrics.observer_report(tr, tol, window)
        inw = (tr.t >= window[0]) & (tr.t <= window[1])
        row = {"convergence_third": _slowest(m["third"].convergence_t), "convergence_hg": _slowest(m[NAME].convergence_t),
               "identification_third": float(m["third"].identification.max()),
               "identification_hg": float(m[NAME].identification.max()),
               "velocity_third": float(m["third"].max_velocity_error.max()),
               "velocity_hg": float(m[NAME].max_velocity_error.max()),
               "peak_z_third": float(np.abs(tr.estimates["third"].z).max()), "peak_z_hg": float(np.abs(tr.estimates[NAME].z).max()),
               "peak_g": float(np.abs(tr.g).max()),
               "bias_hg": float(np.abs(perturbation_bias(tr.t, tr.g, eps)[inw]).max())}
        worst = {k: max(v, worst.get(k, -math.inf)) for k, v in row.items()}
    return PairPoint(eps=float(eps), L3=float(L3), noise=float(noise), **worst)


@dataclass(frozen=True)
class Matching(Record):
    """The high-gain observer's eps at which its convergence time equals that of (14) at L3.

    Attributes
    ----------
    eps : float
    L3 : float
    t_third, t_hg : float
        The slowest channel's convergence times at the root (normalized).
    tried : list of (float, float)
        Every (eps, t_hg) the root finder evaluated, in order.
    """

    eps: float
    L3: float
    t_third: float
    t_hg: float
    tried: list = field(default_factory=list)


def match_eps(L3: float = 10.0, *, bracket=(0.01, 0.085), T: float = 10.0, dt: float = 1e-4, window=(5.0, 10.0),
              tol: float = 1e-2, model_name: str = "paper", xtol: float = 1e-3) -> Matching:
    """Brent's method on log eps for t_hg(eps) = t_third(L3), without noise.

    The high-gain observer's convergence time grows with eps until its steady velocity error,
    about 3 eps^2 |g'|, reaches ``tol``; beyond that it never converges. The bracket must lie where
    it does, with t_hg below t_third at its low end and above at its high end.

    Parameters
    ----------
    L3 : float
        Gain scale of (14).
    bracket : (float, float)
        Interval of eps searched, 0 < low < high.
    T, dt : float
        Horizon and step (normalized time).
    window : (float, float)
        Window of the steady errors.
    tol : float
        Velocity-error tolerance of the convergence times.
    model_name : {"paper", "formula", "derived"}
        The model.
    xtol : float
        Absolute tolerance on log10 eps.

    Returns
    -------
    Matching
        The eps found, both convergence times and the bracket's ends.

    Raises
    ------
    ValueError
        The bracket does not enclose a root (the message gives both ends' times).
    """
    T, dt, window, tol, mdl = _settings(T, dt, window, tol, model_name)
    L3, xtol = check.positive("L3", L3), check.positive("xtol", xtol)
    lo, hi = check.interval("bracket", bracket, within=(0.0, math.inf))
    if lo <= 0:
        raise ValueError(f"bracket must lie in (0, inf), got {tuple(bracket)}")
    runs: dict[float, tuple] = {}  # eps -> (t_third, t_hg): each eps is run once

    def times(eps):
        if eps not in runs:
            m = metrics.observer_report(_run(mdl, eps, L3, T=T, dt=dt), tol, window)
            runs[eps] = (_slowest(m["third"].convergence_t), _slowest(m[NAME].convergence_t))
        return runs[eps]

    log_lo, log_hi = math.log10(lo), math.log10(hi)
    t_third = times(10.0**log_lo)[0]  # (14) is the same in every run: the plant does not see eps

    def gap(log_eps):
        return min(times(10.0**log_eps)[1], 10 * T) - t_third  # inf (never converged) as a finite "too slow"

    g_lo, g_hi = gap(log_lo), gap(log_hi)  # brentq starts at these two: they are run once
    if not (g_lo < 0 < g_hi):
        raise ValueError(f"bracket {tuple(bracket)} does not enclose t_hg = t_third = {t_third:.4g}: t_hg is "
                         f"{t_third + g_lo:.4g} at eps = {lo:g} and {t_third + g_hi:.4g} at eps = {hi:g}")
    eps = 10.0 ** brentq(gap, log_lo, log_hi, xtol=xtol)
    return Matching(eps=float(eps), L3=float(L3), t_third=float(t_third), t_hg=float(times(eps)[1]),
                    tried=[(float(e), float(t[1])) for e, t in runs.items()])


@dataclass(frozen=True)
class ClosedLoopRow(Record):
    """Section VI's closed loop with one observer's compensation u = K xhat - B^+ z (eq. (30)).

    Attributes
    ----------
    feedback : str
        "third" or the high-gain observer's name.
    noise : float
    residual : float
        Max |position| (x1, x3, x5) over the window: what the compensation leaves.
    final_deviation : float
        Max |x(T)|.
    peak_u : float
        Max |u| over the first ``transient`` time units (the estimates' peaking reaches the legs).
    identification : float
        The feeding observer's max |g - z| over the window.
    trajectory : Trajectory
        The run (records every ``record_every`` steps), for the figure.
    """

    feedback: str
    noise: float
    residual: float
    final_deviation: float
    peak_u: float
    identification: float
    trajectory: object = unsaved(repr=False, compare=False)


def closed_loop_rows(eps: float, *, L3: float = 10.0, noise: float = 0.0, seed: int = 0, T: float = 35.0,
                     dt: float = 1e-4, window=(17.5, 35.0), transient: float = 2.0, record_every: int = 10,
                     model_name: str = "paper") -> list[ClosedLoopRow]:
    """Section VI's run (its wind, the printed K) compensated by (14), then by the high-gain observer.

    Parameters
    ----------
    eps, L3 : float
        The observers' settings (both run in each loop; one feeds the control).
    noise : float
        Uniform noise on y (0: none), from ``seed``.
    seed : int
        Seed of the noise.
    T, dt : float
        Horizon and step (normalized time).
    window : (float, float)
        Window of the residuals.
    transient : float
        The initial stretch over which the control's peak is taken.
    record_every : int
        Keep every ``record_every``-th step.
    model_name : {"paper", "formula", "derived"}
        The model.

    Returns
    -------
    list of ClosedLoopRow
        Fed by "third", then by :data:`NAME`.
    """
    T, dt, window, _, mdl = _settings(T, dt, window, 1.0, model_name)
    eps, L3 = check.positive("eps", eps), check.positive("L3", L3)
    noise, seed = check.nonnegative("noise", noise), check.integer("seed", seed, minimum=0)
    transient = check.in_range("transient", transient, 0.0, T, closed=(False, True))
    every = check.integer("record_every", record_every, minimum=1)
    rows = []
    for feedback in ("third", NAME):
        tr = _run(mdl, eps, L3, T=T, dt=dt, noise=noise, seed=seed, feedback=feedback, record_every=every)
        inw = (tr.t >= window[0]) & (tr.t <= window[1])
        est = tr.estimates[feedback]
        rows.append(ClosedLoopRow(feedback=feedback, noise=float(noise),
                                  residual=float(np.abs(tr.x[inw][:, 0::2]).max()),
                                  final_deviation=float(np.abs(tr.x[-1]).max()),
                                  peak_u=float(np.abs(tr.u[tr.t <= transient]).max()),
                                  identification=float(np.abs(tr.g[inw] - est.z[inw]).max()), trajectory=tr))
    return rows


@dataclass(frozen=True)
class BallConvergence(Record):
    """Both observers' slowest convergence times over initial states drawn in a ball (an ensemble).

    Attributes
    ----------
    mu, eps, L3 : float
        The ball's radius, the observers' settings.
    t_third, t_hg : list of float
        Per run, the slowest channel's convergence time (inf: never within tol).
    diverged : int
        Runs that diverged (their times are inf).
    """

    mu: float
    eps: float
    L3: float
    t_third: list
    t_hg: list
    diverged: int

    @property
    def ratio(self) -> np.ndarray:
        """The ratio t_hg / t_third per run."""
        return np.asarray(self.t_hg) / np.asarray(self.t_third)


def ball_convergence(eps: float, *, L3: float = 10.0, mu: float = 0.5, n: int = 64, seed: int = 0,
                     T: float = 10.0, dt: float = 1e-4, window=(5.0, 10.0), tol: float = 1e-2,
                     model_name: str = "paper") -> BallConvergence:
    """:func:`stewart.ensemble.simulate_ensemble` over ``n`` initial states uniform in |x0| <= mu, both observers.

    Parameters
    ----------
    eps, L3 : float
        The high-gain observer's time constant and the gain scale of (14).
    mu : float
        Radius of the ball of initial states.
    n, seed : int
        Runs, and the seed of their draw (:func:`stewart.ensemble.sample_ball`).
    T, dt : float
        Horizon and step (normalized time).
    window : (float, float)
        Window of the steady errors.
    tol : float
        Velocity-error tolerance of the convergence times.
    model_name : {"paper", "formula", "derived"}
        The model.

    Returns
    -------
    BallConvergence
        Both observers' convergence time per run and their ratio.
    """
    T, dt, window, tol, mdl = _settings(T, dt, window, tol, model_name)
    eps, L3, mu = check.positive("eps", eps), check.positive("L3", L3), check.positive("mu", mu)
    n, seed = check.integer("n", n, minimum=1), check.integer("seed", seed, minimum=0)
    res = simulate_ensemble(mdl, sample_ball(mu, n, seed=seed), T=T, dt=dt, window=window, tol=tol,
                            gains_third=third_order_gains(L3), observers={NAME: ExtendedHighGainObserver(eps=eps)})

    def slowest(ct):
        return [math.inf if d or not np.all(np.isfinite(c)) else float(c.max()) for c, d in zip(ct, res.diverged)]

    return BallConvergence(mu=float(mu), eps=float(eps), L3=float(L3),
                           t_third=slowest(res.metrics["third"].convergence_t),
                           t_hg=slowest(res.metrics[NAME].convergence_t), diverged=int(res.diverged.sum()))
