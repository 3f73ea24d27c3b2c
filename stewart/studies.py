"""Studies beyond the paper: discretization, noise, gain scale, Monte Carlo over the uncertainty sets.

Each study point is a plain function of its parameters returning a dict of numbers, so a sweep can
map it over a grid with any executor (:mod:`stewart.sweep`).
"""
from __future__ import annotations

import numpy as np

from . import metrics
from .disturbances import SinusoidalWind, UniformNoise, wind_in_V, wind_potential
from .model import by_name
from .simulation import X0_PAPER, simulate

__all__ = ["THEORY", "error_point", "fit_slopes", "bounded_noise", "wind_in_V", "sample_ball",
           "monte_carlo_point", "explore_run", "wind_potential", "nonlinear_point"]

#: Expected orders in dt of the steady errors, by scheme and quantity (see notebook 04).
THEORY = {
    "euler": {"velocity, 2nd order": 1.0, "velocity, 3rd order": 2.0, "identification, filtered (12)": 0.5,
              "identification, 3rd order (17)": 1.0},
    "implicit": {"velocity, 2nd order": 1.0, "velocity, 3rd order": 2.0, "identification, filtered (12)": 0.5,
                 "identification, raw injection": 1.0, "identification, 3rd order (17)": 1.0},
}


def error_point(dt: float, scheme: str, *, T: float = 20.0, window=(8.0, 20.0), L: float = 1.0,
                model_name: str = "paper", x0=X0_PAPER, noise_eps: float = 0.0, seed: int = 0,
                tol: float = 1e-2) -> dict:
    """Steady errors, chattering and convergence times of one closed-loop run.

    Parameters
    ----------
    dt : float
        Step (normalized time); the filter constant is sqrt(dt) as in Section VI.
    scheme : {"euler", "implicit"}
    noise_eps : float
        Amplitude of uniform measurement noise on y (0: none), drawn from ``seed``.

    Returns
    -------
    dict
        ``errors`` (max over the window and channels) per quantity, ``chattering`` per estimate,
        ``convergence_t`` (slowest channel, normalized) per observer, ``final_deviation`` max|x(T)|.
    """
    noise = UniformNoise(noise_eps, seed) if noise_eps > 0 else None
    tr = simulate(by_name(model_name), T=T, dt=dt, L=L, x0=x0, scheme=scheme, noise=noise)
    rep = metrics.observer_report(tr, tol, window)
    err = {
        "velocity, 2nd order": float(rep["second"]["velocity"]["max"].max()),
        "velocity, 3rd order": float(rep["third"]["velocity"]["max"].max()),
        "identification, filtered (12)": float(rep["second"]["perturbation"]["max"].max()),
        "identification, 3rd order (17)": float(rep["third"]["perturbation"]["max"].max()),
        "identification, raw injection": float(metrics.window_errors(tr.t, tr.g - tr.zeq_second, window)["max"].max()),
    }
    chat = {name: float(metrics.chattering_amplitude(tr.t, z, window).max())
            for name, z in (("filtered (12)", tr.z_second), ("3rd order (17)", tr.z_third),
                            ("raw injection", tr.zeq_second))}
    return {"dt": dt, "scheme": scheme, "L": L, "noise_eps": noise_eps, "errors": err, "chattering": chat,
            "convergence_t": {k: float(np.nanmax(rep[k]["convergence_t"])) if np.all(np.isfinite(rep[k]["convergence_t"]))
                              else float("nan") for k in ("second", "third")},
            "final_deviation": float(np.abs(tr.x[-1]).max()),
            "f_plus": np.abs(tr.g).max(axis=0).tolist(),
            "max_gdot": float(np.abs(np.diff(tr.g, axis=0) / dt).max())}


def fit_slopes(xs, ys) -> float:
    """Least-squares slope of log(ys) against log(xs)."""
    xs, ys = np.asarray(xs, float), np.asarray(ys, float)
    return float(np.polyfit(np.log(xs), np.log(ys), 1)[0])


def bounded_noise(n: int, eps: float, seed: int = 0) -> np.ndarray:
    """Deprecated: ``UniformNoise(eps, seed).samples(n)`` (the engine draws it in the loop)."""
    import warnings

    warnings.warn("studies.bounded_noise is deprecated: pass noise=disturbances.UniformNoise(eps, seed) to "
                  "simulate (drawn in the loop, no array); the alias goes in the next release",
                  DeprecationWarning, stacklevel=2)
    return UniformNoise(eps, seed).samples(n)


def sample_ball(mu: float, n: int, seed: int = 0, dim: int = 6) -> np.ndarray:
    """n points uniform in the ball |x| <= mu of R^dim (direction Gaussian, radius mu U^(1/dim))."""
    if not mu > 0:
        raise ValueError(f"mu must be > 0, got {mu!r}")
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, dim))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * (mu * rng.uniform(size=(n, 1)) ** (1.0 / dim))


def monte_carlo_point(i: int, *, mu: float, v0: float, w0: float, seed: int = 0, T: float = 20.0,
                      dt: float = 1e-4, window=(10.0, 20.0), scheme: str = "euler", tol: float = 1e-2) -> dict:
    """Sample ``i`` of the Monte Carlo: x0 uniform in |x0| <= mu, a wind in V, both from (seed, i)."""
    x0 = sample_ball(mu, 1, seed=seed * 100003 + i)[0]
    w = SinusoidalWind.in_V(v0=v0, w0=w0, seed=seed * 100003 + i)
    tr = simulate(by_name("paper"), T=T, dt=dt, x0=x0, wind=w, scheme=scheme, record_every=10)
    rep = metrics.observer_report(tr, tol, window)
    return {"i": i, "x0": x0.tolist(), "x0_norm": float(np.linalg.norm(x0)),
            "convergence_t_third": float(np.nanmax(rep["third"]["convergence_t"])),
            "convergence_t_second": float(np.nanmax(rep["second"]["convergence_t"])),
            "identification_third": float(rep["third"]["perturbation"]["max"].max()),
            "identification_filtered": float(rep["second"]["perturbation"]["max"].max()),
            "final_deviation": float(np.abs(tr.x[-1]).max())}


def explore_run(*, L: float = 1.0, dt: float = 1e-4, scheme: str = "euler", wind_scale: float = 1.0,
                noise_eps: float = 0.0, compensate: bool = True, T: float = 10.0, seed: int = 0):
    """The closed loop behind ``notebooks/explore.ipynb``: Section VI's run with its knobs exposed.

    ``wind_scale`` multiplies Section VI's wind 0.1 + 0.5 sin(t); ``noise_eps`` adds uniform noise to y.
    """
    if not (wind_scale >= 0 and noise_eps >= 0):
        raise ValueError(f"wind_scale and noise_eps must be >= 0, got {wind_scale!r}, {noise_eps!r}")
    n = int(round(T / dt)) + 1
    noise = UniformNoise(noise_eps, seed) if noise_eps > 0 else None
    return simulate(by_name("paper"), T=T, dt=dt, L=L, scheme=scheme, compensate=compensate,
                    wind=SinusoidalWind.paper().scaled(wind_scale), noise=noise, record_every=max(1, n // 20000))


def nonlinear_point(scale: float, K, *, T: float = 20.0, dt: float = 1e-4, window=(10.0, 20.0),
                    scheme: str = "euler", tol: float = 1e-2) -> dict:
    """Section VI's run from ``scale`` times its initial condition, nonlinear plant vs linear model.

    Returns the largest gap between the two plants' trajectories, the nonlinear run's convergence
    time, identification error and final deviation, or ``diverged`` with the time it happened.
    """
    from .model import derived_model
    from .simulation import SimulationDiverged, simulate_nonlinear

    x0 = scale * np.asarray(X0_PAPER)
    D = derived_model()
    lin = simulate(D, T=T, dt=dt, x0=x0, K=K, scheme=scheme, record_every=10)
    out = {"scale": scale, "x0_norm": float(np.linalg.norm(x0)), "diverged": False}
    try:
        nl = simulate_nonlinear(model=D, T=T, dt=dt, x0=x0, K=K, scheme=scheme, record_every=10)
    except SimulationDiverged as exc:
        out.update(diverged=True, message=str(exc))
        return out
    rep = metrics.observer_report(nl, tol, window)
    out.update(gap=float(np.abs(nl.x - lin.x).max()),
               convergence_t_third=float(np.nanmax(rep["third"]["convergence_t"])),
               identification_third=float(rep["third"]["perturbation"]["max"].max()),
               final_deviation=float(np.abs(nl.x[-1]).max()),
               final_deviation_linear=float(np.abs(lin.x[-1]).max()))
    return out
