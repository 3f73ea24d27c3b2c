"""Every notebook's knobs, checked in its first code cell before any work.

One function per notebook whose checks need more than a few lines (a new notebook may just call
:mod:`stewart._validate` in its first cell); each takes the notebook's parameters as keywords,
checks every knob with :mod:`stewart._validate` (``TypeError`` for a wrong type, ``ValueError`` for
a wrong value, each naming the knob, what is allowed and what was given), checks the simulation
knobs together the way :func:`stewart.simulation.simulate` will (:meth:`RunSpec.build`), and
returns the parameters as plain values for the results file.

>>> observation(model_name="paper", T=12.0, dt=2e-4, L=1.0, x0=[0.1, 0, 0, 0, 0, 0], tol=1e-2,
...             window=[6.0, 12.0], t_zoom=5.0, p=0.1)["T"]
12.0
>>> observation(model_name="paper", T=12.0, dt=2e-4, L=1.0, x0=[0.1, 0, 0, 0, 0, 0], tol=1e-2,
...             window=[6.0, 20.0], t_zoom=5.0, p=0.1)
Traceback (most recent call last):
...
ValueError: window must lie in [0, 12], got [6.0, 20.0]
"""
from __future__ import annotations

from . import _validate as check
from .control import STRUCTURES
from .model import MODELS, paper_model
from .parameters import PhysicalLimits, PlatformParameters
from .settings import LOOP_SCHEMES, X0_PAPER, RunSpec

__all__ = ["model", "observation", "identification", "minmax_control", "discretization", "robustness",
           "nonlinear", "platform", "explore", "DT_OPTIONS", "NOISE_OFF", "EHGO_OFF", "EHGO_EPS_MAX"]

#: Options of the explorer's step slider (normalized time); the notebook's dt must be one of them.
DT_OPTIONS = (4e-4, 2e-4, 1e-4, 5e-5)
#: The explorer's noise slider's leftmost position, shown as "none": noise 0.
NOISE_OFF = 1e-9
#: The explorer's high-gain slider's leftmost position, shown as "none": the observer not run; and
#: its rightmost (eps = 0.3: slower than (14) at L = 1 by an order, notebook 08).
EHGO_OFF, EHGO_EPS_MAX = 10**-2.5, 10**-0.5


def _window(window, T, name="window"):
    return list(check.interval(name, window, within=(0.0, T)))


def _run(T, dt, x0=None, L=1.0, **kw):
    """The simulation knobs, checked as simulate() checks them (no run, no allocation)."""

    RunSpec.build(paper_model(), T=T, dt=dt, x0=X0_PAPER if x0 is None else x0, L=L, **kw)


def model(*, a, b, h0, m, g_r, r_x, r_y, fd_step) -> dict:
    """Knobs of 00_model: the platform's geometry and the finite-difference step of the check.

    Parameters
    ----------
    a : float
        Side of the base triangle [m], > b.
    b : float
        Side of the mobile platform [m].
    h0 : float
        Wished depth of B0 below A0 [m].
    m : float
        Platform mass [kg] (cancels from the normalized model).
    g_r : float
        Gravity [m/s^2].
    r_x : float, optional
        Radius of inertia about x' [m]; None: inferred from eq. (31).
    r_y : float, optional
        Radius of inertia about y' [m]; None: inferred from eq. (31).
    fd_step : float
        Finite-difference step of the linearization check, in (0, 0.01).

    Returns
    -------
    dict
        The knobs as plain values, for the results file.
    """

    out = dict(a=check.positive("a", a), b=check.positive("b", b), h0=check.positive("h0", h0), m=check.positive("m", m),
               g_r=check.positive("g_r", g_r), r_x=check.optional(check.positive, "r_x", r_x),
               r_y=check.optional(check.positive, "r_y", r_y), fd_step=check.in_range("fd_step", fd_step, 0.0, 1e-2))
    PlatformParameters(a=out["a"], b=out["b"], h0=out["h0"], m=out["m"], g_r=out["g_r"],
                       **{k: out[k] for k in ("r_x", "r_y") if out[k] is not None})
    return out


def _simulation_knobs(model_name, T, dt, L, x0, window):

    out = dict(model_name=check.choice("model_name", model_name, tuple(MODELS)), T=check.positive("T", T),
               dt=check.positive("dt", dt), L=check.positive("L", L), x0=check.array("x0", x0, (6,)).tolist())
    out["window"] = _window(window, out["T"])
    _run(out["T"], out["dt"], out["x0"], out["L"])
    return out


# The functions below share a shape (a docstring naming the notebook's knobs, the shared simulation
# knobs, then the notebook's own): one function per notebook keeps each first cell a single call.
def observation(*, model_name, T, dt, L, x0, tol, window, t_zoom, p) -> dict:
    """Knobs of 01_observation.

    Parameters
    ----------
    model_name : str
        "paper" (eq. 31), "formula" or "derived".
    T : float
        Horizon, normalized time.
    dt : float
        Euler step, normalized time.
    L : float
        Observer gain scale.
    x0 : list
        Initial state of Section VI.
    tol : float
        Velocity-error tolerance of the convergence time.
    window : list
        Normalized-time window of the steady errors.
    t_zoom : float
        Horizon of the linear-scale panels of Fig. 3.
    p : float
        Constant p of Theorem 1, in (0, 1).

    Returns
    -------
    dict
        The knobs as plain values, for the results file.
    """
    out = _simulation_knobs(model_name, T, dt, L, x0, window)
    out.update(tol=check.positive("tol", tol), t_zoom=check.in_range("t_zoom", t_zoom, 0.0, out["T"], closed=(False, True)),
               p=check.in_range("p", p, 0.0, 1.0))
    return out


def identification(*, model_name, T, dt, L, x0, tau, window, t_zoom, taus) -> dict:
    """Knobs of 02_identification.

    Parameters
    ----------
    model_name : str
        "paper" (eq. 31), "formula" or "derived".
    T : float
        Horizon, normalized time.
    dt : float
        Euler step, also the sampling step Delta of the filter.
    L : float
        Observer gain scale.
    x0 : list
        Initial state of Section VI.
    tau : float, optional
        Filter constant; None means Delta^(1/2) (Section VI).
    window : list
        Steady-error window, normalized time.
    t_zoom : list
        Horizon of Fig. 4.
    taus : list
        Offline sweep of the filter constant.

    Returns
    -------
    dict
        The knobs as plain values, for the results file.
    """
    out = _simulation_knobs(model_name, T, dt, L, x0, window)
    out["tau"] = check.optional(check.positive, "tau", tau)
    if out["tau"] is not None:
        _run(out["T"], out["dt"], out["x0"], out["L"], tau=out["tau"])
    out["t_zoom"] = _window(t_zoom, out["T"], "t_zoom")
    out["taus"] = check.each("taus", taus, check.positive)
    for i, t in enumerate(out["taus"]):
        if not t > out["dt"]:
            raise ValueError(f"taus[{i}] must be > dt = {out['dt']:g} (filter (12) needs Delta << tau), got {t!r}")
    return out


def minmax_control(*, structure, k0, mu, seed, n_starts, T, dt, record_every) -> dict:
    """Knobs of 03_minmax_control.

    Parameters
    ----------
    structure : str
        Gain structure optimized on eq. (31): "printed" or "Q_tilde".
    k0 : float
        Stability margin of the set Q, nonnegative.
    mu : float
        Radius of the ball of initial conditions.
    seed : int
        Seed of the random starts.
    n_starts : int
        Starts per optimization.
    T : float
        Horizon of Fig. 5, normalized time (> 5).
    dt : float
        Euler step, normalized time.
    record_every : int
        Keep every n-th step of the Fig. 5 runs.

    Returns
    -------
    dict
        The knobs as plain values, for the results file.
    """

    out = dict(structure=check.choice("structure", structure, tuple(STRUCTURES)), k0=check.nonnegative("k0", k0),
               mu=check.positive("mu", mu), seed=check.integer("seed", seed, minimum=0),
               n_starts=check.integer("n_starts", n_starts, minimum=1), T=check.positive("T", T), dt=check.positive("dt", dt),
               record_every=check.integer("record_every", record_every, minimum=1))
    if out["T"] <= 5.0:
        raise ValueError(f"T must be > 5 (the residual is measured over the last 5 tau), got {out['T']!r}")
    _run(out["T"], out["dt"], record_every=out["record_every"])
    return out


def discretization(*, dts, schemes, T, window, L, workers, progress) -> dict:
    """Knobs of 04_discretization.

    Parameters
    ----------
    dts : list
        Steps, normalized time.
    schemes : list
        Discretizations compared.
    T : float
        Horizon, normalized time.
    window : list
        Steady-error window, normalized time.
    L : float
        Observer gain scale.
    workers : int
        Process-pool size of the sweep.
    progress : bool
        Show a progress bar.

    Returns
    -------
    dict
        The knobs as plain values, for the results file.
    """

    out = dict(dts=check.each("dts", dts, check.positive), schemes=check.each("schemes", schemes, check.choice, options=LOOP_SCHEMES),
               T=check.positive("T", T), L=check.positive("L", L), workers=check.integer("workers", workers, minimum=1),
               progress=check.boolean("progress", progress))
    if len(out["dts"]) < 2:
        raise ValueError(f"dts must hold at least 2 steps (a slope is fitted), got {out['dts']!r}")
    out["window"] = _window(window, out["T"])
    for dt in out["dts"]:
        _run(out["T"], dt, L=out["L"])
    return out


def robustness(*, scheme, dt, T, window, eps_list, L_list, n_samples, mu, v0, w0, mc_T, mc_dt, vi_mu, vi_samples,
               seed, workers, progress, scheduler=None) -> dict:
    """Knobs of 05_robustness.

    Parameters
    ----------
    scheme : str
        "euler" or "implicit" (noise and gain-scale studies).
    dt : float
        Euler step, normalized time.
    T : float
        Horizon, normalized time.
    window : list
        Steady-error window, normalized time.
    eps_list : list
        Noise amplitudes on y (above the floor set by dt).
    L_list : list
        Gain scales.
    n_samples : int
        Monte Carlo samples over the ball and the winds in V.
    mu : float
        Radius of the ball of initial conditions (the x0 of Section VI has norm 0.95).
    v0 : float
        Bound on the wind potential v.
    w0 : float
        Bound on the wind w (the wind of Section VI reaches 0.6).
    mc_T : float
        Horizon of the Monte Carlo runs; their window is its last third.
    mc_dt : float
        Step of the Monte Carlo runs.
    vi_mu : float
        Radius of the ball for the runs with the wind of Section VI.
    vi_samples : int
        Samples with the wind of Section VI.
    seed : int
        Seed of the noise and of the Monte Carlo draws.
    workers : int
        Processes of the sweeps, threads of the ensembles.
    progress : bool
        Show progress bars.
    scheduler : str or None
        Where the sweeps and ensembles run: None (this machine), "local" (a dask LocalCluster here) or a
        dask scheduler address (:func:`stewart.sweep.scheduler_executor`).

    Returns
    -------
    dict
        The knobs as plain values, for the results file.
    """

    out = dict(scheme=check.choice("scheme", scheme, LOOP_SCHEMES), dt=check.positive("dt", dt), T=check.positive("T", T),
               eps_list=check.each("eps_list", eps_list, check.positive), L_list=check.each("L_list", L_list, check.positive),
               n_samples=check.integer("n_samples", n_samples, minimum=1), mu=check.positive("mu", mu),
               v0=check.positive("v0", v0), w0=check.positive("w0", w0), mc_T=check.positive("mc_T", mc_T),
               mc_dt=check.positive("mc_dt", mc_dt), vi_mu=check.positive("vi_mu", vi_mu),
               vi_samples=check.integer("vi_samples", vi_samples, minimum=1), seed=check.integer("seed", seed, minimum=0),
               workers=check.integer("workers", workers, minimum=1), progress=check.boolean("progress", progress),
               scheduler=check.scheduler("scheduler", scheduler))
    if len(out["eps_list"]) < 2:
        raise ValueError(f"eps_list must hold at least 2 amplitudes (a slope is fitted), got {out['eps_list']!r}")
    out["window"] = _window(window, out["T"])
    _run(out["T"], out["dt"], scheme=out["scheme"])
    _run(out["mc_T"], out["mc_dt"])
    return out


def nonlinear(*, scales, T, dt, window, scheme, seed) -> dict:
    """Knobs of 06_nonlinear.

    Parameters
    ----------
    scales : list
        Multiples of the x0 of Section VI (norm 0.95).
    T : float
        Horizon, normalized time.
    dt : float
        Euler step, normalized time.
    window : list
        Steady-error window, normalized time.
    scheme : str
        "euler" or "implicit".
    seed : int
        Seed of the gain optimization.

    Returns
    -------
    dict
        The knobs as plain values, for the results file.
    """

    out = dict(scales=check.each("scales", scales, check.positive), T=check.positive("T", T), dt=check.positive("dt", dt),
               scheme=check.choice("scheme", scheme, LOOP_SCHEMES), seed=check.integer("seed", seed, minimum=0))
    out["window"] = _window(window, out["T"])
    _run(out["T"], out["dt"], scheme=out["scheme"])
    return out


def platform(*, T, dt, mu, n_basin, radius_budget, wind_budget, mechanism_budget, r_max, rtol, v0, w0, n_modes,
             omega_max, tilt_max_deg, u_min, mujoco_dt, seed, progress) -> dict:
    """Knobs of 10_platform.

    Parameters
    ----------
    T : float
        The claims' horizon, normalized time; every run goes to 2T.
    dt : float
        Euler step, normalized time.
    mu : float
        Radius of the basins' ball.
    n_basin : int
        Uniform samples of each basin.
    radius_budget : int
        Simulations of each radius search on the linear rungs.
    wind_budget : int
        Simulations of each search over x0 and a wind in V on the linear rungs.
    mechanism_budget : int
        Simulations of each search on the mechanism.
    r_max : float
        Largest radius searched.
    rtol : float
        Relative width of the failure radii's brackets, in (0, 1e-3].
    v0, w0 : float
        The set V of eq. (2).
    n_modes : int
        Sines per wind axis after the single sines.
    omega_max : float
        Largest frequency of a searched wind.
    tilt_max_deg : float
        The physical claim's largest tilt [deg].
    u_min : float
        The least normalized leg input, < 0.
    mujoco_dt : float
        Step of the run in both plants, normalized time.
    seed : int
        Seed of the samples and searches.
    progress : bool
        Progress bars.

    Returns
    -------
    dict
        The knobs as plain values, for the results file.
    """
    out = dict(T=check.positive("T", T), mu=check.positive("mu", mu), n_basin=check.integer("n_basin", n_basin, minimum=1),
               radius_budget=check.integer("radius_budget", radius_budget, minimum=80),
               wind_budget=check.integer("wind_budget", wind_budget, minimum=80),
               mechanism_budget=check.integer("mechanism_budget", mechanism_budget, minimum=80),
               r_max=check.positive("r_max", r_max), rtol=check.in_range("rtol", rtol, 0.0, 1e-3, closed=(False, True)),
               v0=check.positive("v0", v0), w0=check.positive("w0", w0), n_modes=check.integer("n_modes", n_modes, minimum=1),
               omega_max=check.positive("omega_max", omega_max), seed=check.integer("seed", seed, minimum=0),
               progress=check.boolean("progress", progress))
    out["dt"] = check.in_range("dt", dt, 0.0, out["T"])
    out["mujoco_dt"] = check.in_range("mujoco_dt", mujoco_dt, 0.0, out["T"])
    limits = PhysicalLimits(tilt_max_deg=tilt_max_deg, u_min=u_min)
    out.update(tilt_max_deg=limits.tilt_max_deg, u_min=limits.u_min)
    _run(2 * out["T"], out["dt"])
    return out


def explore(*, L, dt, scheme, wind_scale, noise_eps, compensate, T, ehgo_eps=0.0) -> dict:
    """Knobs of explore.

    Parameters
    ----------
    L : float
        Observer gain scale.
    dt : float
        Step, normalized time.
    scheme : str
        "euler" or "implicit".
    wind_scale : float
        Factor on the wind of Section VI.
    noise_eps : float
        Uniform noise amplitude on y.
    compensate : bool
        Apply u1 (True) or the nominal control only.
    T : float
        Horizon, normalized time.
    ehgo_eps : float
        Eps of the extended high-gain observer drawn beside the two (0: not run).

    Returns
    -------
    dict
        The knobs as plain values, for the results file.
    """

    out = dict(L=check.positive("L", L), dt=check.positive("dt", dt), scheme=check.choice("scheme", scheme, LOOP_SCHEMES),
               wind_scale=check.nonnegative("wind_scale", wind_scale), noise_eps=check.nonnegative("noise_eps", noise_eps),
               compensate=check.boolean("compensate", compensate), T=check.positive("T", T),
               ehgo_eps=check.nonnegative("ehgo_eps", ehgo_eps))
    check.choice("dt", out["dt"], DT_OPTIONS)  # the step slider's positions
    if out["noise_eps"] and not NOISE_OFF <= out["noise_eps"] <= 1e-2:
        raise ValueError(f"noise_eps must be 0 or in [{NOISE_OFF:g}, 0.01], got {noise_eps!r}")
    if out["ehgo_eps"] and not EHGO_OFF <= out["ehgo_eps"] <= EHGO_EPS_MAX:
        raise ValueError(f"ehgo_eps must be 0 or in [{EHGO_OFF:.3g}, {EHGO_EPS_MAX:.3g}] (the explorer's slider), "
                         f"got {ehgo_eps!r}")
    _run(out["T"], out["dt"], L=out["L"], scheme=out["scheme"], compensate=out["compensate"])
    return out
