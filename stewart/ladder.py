"""The ladder every robustness finding stands on (notebook 10): eq. (31) with the printed gains, the derived
model with the printed gains mapped to the legs, the derived linear model with the corrected gains, and the
nonlinear mechanism with them.

Each rung with a stabilizing design is searched with the same searches at the same budgets (:func:`rung`):
the basin at the paper's horizon, the smallest failure radius with and without compensation, the
smallest failure radius over x0 and a wind in V, the identification error of observer (14), and every
counterexample rechecked at dt/2 and with the implicit scheme. The rung whose gains do not stabilize
their own model (:func:`unstable_rung`) gets its eigenvalues and its divergence on the mechanism.
"""
from __future__ import annotations

import concurrent.futures as cf
import math
from dataclasses import dataclass, field

import numpy as np

from . import _validate as check
from . import falsify, physics
from .control import printed_leg_gains
from .metrics import observer_report
from .model import LinearModel
from .records import Record, unsaved
from .settings import X0_PAPER, spectral_abscissa
from .simulation import simulate

__all__ = ["Rung", "UnstableRung", "rung", "unstable_rung", "ladder_rows", "counterexample_run", "both_plants"]


@dataclass(frozen=True)
class Rung(Record):
    """One rung of the ladder whose gains stabilize their model (:func:`rung`).

    Attributes
    ----------
    name : str
        The rung's label ("(i) eq. (31), printed gains", ...).
    abscissa : float
        The spectral abscissa max Re eig(A + B K) of the model's own linear loop.
    basin : Basin
        The failing fraction of the ball at the paper's horizon (sampling evidence), compensated;
        with the physical claim on the same runs under ``others`` on the mechanism.
    smallest : FailureRadius
        The smallest failure radius, compensated (an upper bound; its counterexample at ``.x0``).
    smallest_nominal : FailureRadius
        The same without the compensation.
    wind : FailureRadius
        The smallest failure radius over x0 and a wind in V, compensated.
    identification : float
        The largest identification error of observer (14) over (T/2, T) from Section VI's x0 under
        Section VI's wind (NaN: that run diverges).
    rechecks : dict of str to Recheck
        Each counterexample rerun alone, at dt/2 and with the implicit scheme (and, from a linear
        plant, on the mechanism).
    settings : dict
        The budgets.
    setup : ClaimSetup
        The rung's claim set-up (not saved).
    """

    name: str
    abscissa: float
    basin: falsify.Basin
    smallest: falsify.FailureRadius
    smallest_nominal: falsify.FailureRadius
    wind: falsify.FailureRadius
    identification: float
    rechecks: dict
    settings: dict = field(default_factory=dict)
    setup: falsify.ClaimSetup | None = unsaved(default=None, repr=False, compare=False)


def rung(name: str, setup: falsify.ClaimSetup, *, mu: float, n_basin: int, radius_budget: int, wind_budget: int,
         r_max: float = 1.5, rtol: float = 1e-3, v0: float = 0.6, w0: float = 0.6, n_modes: int = 1,
         omega_max: float = 20.0, seed: int = 0, workers: int = 2, progress: bool = False) -> Rung:
    """Search one rung: its basin, its smallest failure radii (compensated, nominal, with a wind in V), its
    identification, every counterexample rechecked.

    The four searches are independent, and each of the smaller ones is a call of one population at a
    time: ``workers`` of them run side by side in threads (the engine releases the GIL).

    Parameters
    ----------
    name : str
        The rung's label.
    setup : ClaimSetup
        Its model, plant, gains, T and dt (the claim stabilization, the compensation on).
    mu : float
        The basin's ball.
    n_basin : int
        Its samples.
    radius_budget : int
        Simulations of each smallest-failure-radius search under Section VI's wind.
    wind_budget : int
        Simulations of the search over x0 and a wind in V.
    r_max, rtol : float
        The radius searches' largest radius and final bracket.
    v0, w0 : float
        The set V of eq. (2).
    n_modes : int
        Sines per axis of the winds searched after the single sines.
    omega_max : float
        Their largest frequency.
    seed : int
        Seed of the samples and the searches.
    workers : int
        Searches run side by side.
    progress : bool
        Progress bars.

    Returns
    -------
    Rung
        The rung's numbers and the searches that gave them.
    """
    if not isinstance(setup, falsify.ClaimSetup):
        raise TypeError(f"setup must be a falsify.ClaimSetup, got {type(setup).__name__}")
    workers = check.integer("workers", workers, minimum=1)
    radius = dict(budget=radius_budget, seed=seed, r_max=r_max, rtol=rtol, progress=progress)
    also = ("physical",) if setup.plant == "nonlinear" else ()
    # side by side, each search's populations (16 runs) fill one block of lanes on one thread
    alone = setup.replace(workers=1) if workers > 1 else setup
    # a wind that enters only through the state (Gw = 0, the derived model's) leaves the survivors' peaks flat: their
    # settling times rank them (falsify.margins, kind "settle"; docs/performance.md)
    windy = alone.replace(margin="settle") if not np.any(setup.model.Gw) and setup.claim == "stabilization" else alone
    jobs = {"smallest": lambda: falsify.smallest_failure_radius(alone, **radius),
            "smallest_nominal": lambda: falsify.smallest_failure_radius(alone, compensate=False, **radius),
            "wind": lambda: falsify.smallest_failure_radius(windy, wind="V", v0=v0, w0=w0, n_modes=n_modes,
                                                            omega_max=omega_max, **dict(radius, budget=wind_budget)),
            "basin": lambda: falsify.basin(setup, mu, n_basin, seed=seed, also=also)}
    with cf.ThreadPoolExecutor(max_workers=workers) as pool:
        futures = {k: pool.submit(job) for k, job in jobs.items()}
        found = {k: f.result() for k, f in futures.items()}
    rechecks = {k: falsify.recheck(found[k]) for k in ("smallest", "smallest_nominal", "wind") if found[k].checked}
    tr = simulate(setup.model, T=setup.T, dt=setup.dt, x0=X0_PAPER, K=setup.K, plant=setup.plant, params=setup.params,
                  record_every=10, throw=False)
    ident = math.nan if tr.diverged else float(np.max(observer_report(tr, 1e-2, (setup.T / 2, setup.T))["third"].identification))
    return Rung(name=name, abscissa=spectral_abscissa(setup.model, setup.K), identification=ident, rechecks=rechecks,
                settings=dict(mu=mu, n_basin=n_basin, radius_budget=radius_budget, wind_budget=wind_budget, r_max=r_max,
                              rtol=rtol, seed=seed, plant=setup.plant, model=setup.model.name),
                setup=setup, **found)


@dataclass(frozen=True)
class UnstableRung(Record):
    """The rung whose gains do not stabilize their own model: the printed gains on the derived model's legs.

    Attributes
    ----------
    name : str
    eigenvalues : ndarray (6,)
        Of A + B K, sorted by their real parts (complex; not saved).
    abscissa : float
        The largest real part.
    eigenvalues_real, eigenvalues_imag : list of float
        Their parts, as a results file holds them.
    t_diverged : dict of str to float
        On the mechanism, from each initial state (normalized time; NaN: no divergence by the horizon).
    t_physical : dict of str to float
        When the mechanism first broke a physical limit from each.
    physical_limit : dict of str to str
        Which.
    horizon : float
        The runs' horizon (normalized time).
    """

    name: str
    eigenvalues: np.ndarray = unsaved(repr=False)
    abscissa: float = math.nan
    eigenvalues_real: list = field(default_factory=list)
    eigenvalues_imag: list = field(default_factory=list)
    t_diverged: dict = field(default_factory=dict)
    t_physical: dict = field(default_factory=dict)
    physical_limit: dict = field(default_factory=dict)
    horizon: float = math.nan


def unstable_rung(name: str, model: LinearModel, *, T: float, dt: float, starts: dict | None = None) -> UnstableRung:
    """The printed gains mapped to the legs (:func:`stewart.control.printed_leg_gains`) on ``model``: their
    eigenvalues, and how soon the mechanism diverges under them.

    Parameters
    ----------
    name : str
        The rung's label.
    model : LinearModel
        The derived model.
    T, dt : float
        The runs' horizon (2T: the claims' horizon) and step.
    starts : dict of str to array_like (6,), optional
        The initial states: x0 = 0, Section VI's, and half of it by default.

    Returns
    -------
    UnstableRung
        The instability's numbers and the runs that show it.
    """
    K = printed_leg_gains()
    ev = np.linalg.eigvals(model.A + model.B @ K)
    ev = ev[np.argsort(ev.real)]
    starts = starts or {"x0 = 0": np.zeros(6), "Section VI's x0": np.asarray(X0_PAPER),
                        "half of it": 0.5 * np.asarray(X0_PAPER)}
    t_div, t_phys, limit = {}, {}, {}
    for label, x0 in starts.items():
        tr = simulate(model, T=2 * T, dt=dt, x0=x0, K=K, plant="nonlinear", record_every=1000, allow_unstable=True,
                      throw=False)
        t_div[label], t_phys[label], limit[label] = tr.t_diverged, tr.t_physical, tr.physical_limit
    return UnstableRung(name=name, eigenvalues=ev, abscissa=float(ev.real.max()), eigenvalues_real=ev.real.tolist(),
                        eigenvalues_imag=ev.imag.tolist(), t_diverged=t_div, t_physical=t_phys, physical_limit=limit,
                        horizon=2 * T)


def ladder_rows(paper: Rung, unstable: UnstableRung, linear: Rung, mechanism: Rung) -> list:
    """The ladder side by side: one row per rung, the numbers a reader compares.

    Parameters
    ----------
    paper, unstable, linear, mechanism : Rung, UnstableRung, Rung, Rung
        The rungs (i) to (iv).

    Returns
    -------
    list of dict
        Table rows.
    """
    rows = []
    for r in (paper, unstable, linear, mechanism):
        if isinstance(r, UnstableRung):
            rows.append({"rung": r.name, "max Re eig(A + BK)": r.abscissa,
                         "basin: failing fraction [95 % CI]": "1 (unstable)",
                         "smallest failure radius (nominal)": f"0 (0): the mechanism diverges from rest at t = "
                                                              f"{r.t_diverged['x0 = 0']:.3g}"})
            continue
        b = r.basin
        row = {"rung": r.name, "max Re eig(A + BK)": r.abscissa,
               "basin: failing fraction [95 % CI]": f"{b.fraction:.3f} [{b.ci[0]:.3f}, {b.ci[1]:.3f}]",
               "smallest failure radius (nominal)": f"{r.smallest.radius:.4f} ({r.smallest_nominal.radius:.4f})",
               "some wind in V: from |x0| =": r.wind.radius,
               "identification error (14)": r.identification,
               "counterexamples survive dt/2 and implicit": all(c.half_dt.fails and c.implicit.fails
                                                                for c in r.rechecks.values())}
        if b.others and "physical" in b.others:
            p = b.others["physical"]
            row["physical: failing fraction [95 % CI]"] = f"{p.fraction:.3f} [{p.ci[0]:.3f}, {p.ci[1]:.3f}]"
        rows.append(row)
    return rows


def counterexample_run(found: falsify.FailureRadius, *, record_every: int = 50, until: float | None = None):
    """The run of a failure radius's counterexample on its own set-up, recorded (``throw=False``).

    Parameters
    ----------
    found : FailureRadius
        A confirmed failure radius.
    record_every : int
        Keep every ``record_every``-th step.
    until : float, optional
        The horizon (normalized time, up to a whole number of steps); 2T by default.

    Returns
    -------
    Trajectory
        The recorded run (``throw=False``: diverged or not).
    """
    s = found.setup
    until = 2 * s.T if until is None else math.ceil(check.positive("until", until) / s.dt - 1e-9) * s.dt
    return simulate(s.model, T=until, dt=s.dt, x0=found.x0, wind=found.wind, K=s.K,
                    compensate=s.compensate, plant=s.plant, params=s.params, record_every=record_every, throw=False)


def both_plants(found: falsify.FailureRadius, *, dt: float, until: float, record_every: int = 10,
                part: float = 1e-2) -> tuple:
    """A counterexample of the mechanism run in the project's plant and in MuJoCo, side by side.

    Both runs take the counterexample's set-up (its model, gains, wind, compensation) at the step ``dt``;
    in MuJoCo the project's observers and controller act on MuJoCo's state (:func:`stewart.physics.simulate_mujoco`).

    Parameters
    ----------
    found : FailureRadius
        A confirmed failure radius of the mechanism (``plant="nonlinear"``).
    dt : float
        The step of both runs (normalized time).
    until : float
        Their horizon (normalized time; up to a whole number of steps).
    record_every : int
        Keep every ``record_every``-th step.
    part : float
        Where they part: the first recorded time at which alpha, beta or (h - h0)/h0 differ by more.

    Returns
    -------
    (Trajectory, Trajectory, ndarray, float)
        The project's run, MuJoCo's, MuJoCo's largest constraint violation at each record [m], and the time
        they part (NaN: they do not by ``until``).
    """
    s = found.setup
    if s is None or s.plant != "nonlinear":
        raise ValueError("found must be a failure radius of the mechanism (plant='nonlinear')")
    until = math.ceil(check.positive("until", until) / dt - 1e-9) * dt  # a whole number of steps
    ours = simulate(s.model, T=until, dt=dt, x0=found.x0, wind=found.wind, K=s.K, compensate=s.compensate,
                    plant="nonlinear", params=s.params, limits=s.limits, record_every=record_every, throw=False)
    theirs, constraint = physics.simulate_mujoco(s.model, K=s.K, T=until, dt=dt, x0=found.x0, wind=found.wind,
                                                 compensate=s.compensate, params=s.params, limits=s.limits,
                                                 record_every=record_every, throw=False)
    gap = np.nanmax(np.abs(ours.x[:, 0::2] - theirs.x[:, 0::2]), axis=1)
    apart = np.flatnonzero(~(gap <= part))
    return ours, theirs, constraint, float(ours.t[apart[0]]) if apart.size else math.nan
