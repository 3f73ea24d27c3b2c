"""The claims as signed margins, and the maps a search runs over (the ball, the set V).

A claim of the paper becomes a signed *margin* of one run (:func:`margins`): positive when it holds,
with room; negative when it fails. :func:`ball_point` maps a search's box into the ball of initial
conditions, :func:`wind_in_V` a search's parameters into the set V of eq. (2), and
:func:`structure_directions` gives the plant's own structure as first guesses.
"""
from __future__ import annotations

import math

import numpy as np

from .. import _validate as check
from ..disturbances import SinusoidalWind
from .._engine import BLOWUP, PAPER_OBSERVERS
from ..metrics import observer_report
from ..model import LinearModel
from ..simulation import Trajectory


#: The claims a margin can be computed for.
CLAIMS = ("stabilization", "identification", "physical")


#: Identification tolerance (notebook 05's).
ID_TOL = 1e-2


#: Offset of a diverged run's identification margin: below any run that did not diverge.
DIVERGED_ID = -20.0


#: What a surviving run's stabilization margin measures (:func:`margins`).
MARGIN_KINDS = ("peak", "final", "settle")


def margins(res, T: float, claim: str = "stabilization", id_tol: float = ID_TOL, kind: str = "peak") -> np.ndarray:
    """The signed margin of each run of an ensemble run to 2T (module docstring).

    The stabilization claim is the falsification tools' "always |x| < B" with B = ``BLOWUP``:

    * ``kind="peak"`` (what every search uses): ``log10(BLOWUP / peak)`` for a run that survives,
      with ``peak`` the largest |x_i| or |xhat_i| over the run (:attr:`EnsembleResult.peak
      <stewart.ensemble.EnsembleResult.peak>`, the very quantity the divergence test bounds), so it
      orders the survivors by how near they came to the bound; ``-(1 - t_d / 2T)`` for a run that
      diverges at t_d. Both sides meet at 0: a survivor's peak tends to BLOWUP as its divergence time
      tends to 2T. Near the basin's boundary (a separatrix) the two sides meet only within a sliver
      of x0 that shrinks exponentially with the time a run lingers there, so along a ray the margin
      falls from about log10(BLOWUP / 2) to below 0 in one step of any grid (notebook 09, section 3);
      away from it the margin descends toward the failing set where the final one is flat.
    * ``kind="settle"``: for a run that survives, ``(1 - t_s / 2T) min(1, log10(BLOWUP / peak) / log10(BLOWUP))``,
      t_s the latest convergence time of the observers' velocity errors (2T where one has not
      converged: the least positive margin); a diverged run's as for ``"peak"``. It needs runs that track every metric
      (``metrics="all"``). A run near the basin's boundary lingers there before it settles, so t_s
      grows toward 2T as x0 nears the failing set, and the margin falls toward 0 from above. Where the
      wind enters only through the state (Gw = 0: the derived model, whose wind is parametric), the
      survivors' peaks do not rank them, and t_s does: along a failing tone's ray t_s grows 2.8, 4.5,
      6.8, 9.1, 11.6, 14.1 as r goes 0.20 ... 0.297, and the run diverges by 0.298 (docs/performance.md).
      Under an additive wind a run need not settle at all; there ``"peak"`` is the margin.
    * ``kind="final"`` (the margin before): ``log10(BLOWUP / |x(2T)|_inf)`` for a survivor, the same
      for a diverged run. A converging run's final size says nothing of how near it came to failing:
      most of the ball sits on a plateau at its top (log10(BLOWUP / 1e-300) is capped by the decay).

    The identification claim's margin is ``log10(id_tol / e)``, e the largest identification error of
    observer (14) over the window (T/2, T); a diverged run gets ``DIVERGED_ID`` plus its
    stabilization margin, below any run that did not.

    The physical claim (the mechanism survives: the nonlinear plant's record,
    :attr:`EnsembleResult.physical_slack <stewart.ensemble.EnsembleResult.physical_slack>`) sits beside
    the divergence test: its margin is the run's least physical slack (1 at rest, 0 at a limit of
    :class:`~stewart.parameters.PhysicalLimits`) for a run that breaks no limit and does not diverge,
    and ``-(1 - t / 2T)`` with t the earlier of the first broken limit and the divergence otherwise.

    Parameters
    ----------
    res : EnsembleResult or Trajectory
        From :func:`~stewart.ensemble.simulate_ensemble` with horizon ``2 T`` (and, for
        identification, ``window=(T / 2, T)``); or one run of :func:`~stewart.simulation.simulate`
        to 2T, read as an ensemble of one (``throw=False`` for a run that diverges).
    T : float
        The claim's horizon.
    claim : {"stabilization", "identification", "physical"}
        The claim judged.
    id_tol : float
        The identification tolerance.
    kind : {"peak", "final", "settle"}
        What a surviving run's stabilization margin measures (above).

    Returns
    -------
    ndarray (N,)
        Positive where the claim holds, negative where it fails.
    """
    check.choice("claim", claim, CLAIMS)
    kind = check.choice("kind", kind, MARGIN_KINDS)
    T, id_tol = check.positive("T", T), check.positive("id_tol", id_tol)
    runs = _readings(res, T, claim, kind)
    # a run that diverged at its very last step fails too: its margin is the negative number nearest 0
    late = np.minimum(-(1.0 - np.nan_to_num(runs["t_diverged"], nan=2 * T) / (2 * T)), -np.nextafter(0.0, 1.0))
    size = np.nan_to_num(np.asarray(runs["size"], dtype=float), nan=BLOWUP, posinf=BLOWUP)
    stab = np.where(runs["diverged"], late, math.log10(BLOWUP) - np.log10(np.maximum(size, 1e-300)))
    if kind == "settle":  # the peak's margin scaled to (0, 1], times the share of 2T left after settling
        settled = 1.0 - np.minimum(np.nan_to_num(runs["t_settled"], nan=2 * T), 2 * T) / (2 * T)
        held = np.maximum(settled * np.clip(stab / math.log10(BLOWUP), 0.0, 1.0), np.nextafter(0.0, 1.0))
        stab = np.where(runs["diverged"], late, held)
    if claim == "stabilization":
        return stab
    if claim == "physical":
        t = np.fmin(runs["t_physical"], runs["t_diverged"])  # the earlier failure; NaN where neither happened
        broken = np.minimum(-(1.0 - np.nan_to_num(t, nan=2 * T) / (2 * T)), -np.nextafter(0.0, 1.0))
        return np.where(np.isnan(t), runs["physical_slack"], broken)
    with np.errstate(divide="ignore"):  # a diverged run's infinite error: replaced just below
        ident = np.log10(id_tol / np.maximum(runs["identification"], 1e-300))
    return np.where(runs["diverged"], DIVERGED_ID + late, ident)


def _readings(res, T, claim, kind) -> dict:
    """What a margin reads of runs, as arrays over them: of an ensemble's runs, or of one trajectory's.

    A :class:`~stewart.simulation.Trajectory` (a run to 2T, ``throw=False`` for a diverged one) is read
    off its records: its peak is the largest |x_i| or |xhat_i| among them (the ensemble's, every step's,
    when it records every step), its identification error observer (14)'s over (T/2, T).
    """
    if isinstance(res, Trajectory):
        if kind == "settle":
            raise ValueError("kind 'settle' reads an ensemble's convergence times: runs of simulate_ensemble with "
                             "metrics='all'")
        diverged = np.array([res.diverged])
        if kind == "peak":
            size = [np.nanmax(np.abs(np.concatenate([res.x] + [e.xhat for e in res.estimates.values()], axis=1)))]
        else:
            size = [np.max(np.abs(res.x[-1]))]
        out = dict(diverged=diverged, t_diverged=np.array([res.t_diverged]), size=np.where(diverged, BLOWUP, size))
        if claim == "identification":
            out["identification"] = np.array([np.inf if res.diverged else np.max(
                observer_report(res, ID_TOL, (T / 2, T))["third"].identification)])
        if claim == "physical":
            if res.physical_slack is None:
                raise ValueError("claim 'physical' needs the nonlinear plant's physical record: a run with "
                                 "plant='nonlinear'")
            out.update(physical_slack=np.array([res.physical_slack]),
                       t_physical=np.array([np.nan if res.t_physical is None else res.t_physical]))
        return out
    if not all(hasattr(res, a) for a in ("diverged", "t_diverged", "x_final", "peak", "metrics")):
        raise TypeError(f"res must be an EnsembleResult of simulate_ensemble or a Trajectory, got {type(res).__name__}")
    size = res.peak if kind in ("peak", "settle") else np.max(np.abs(np.nan_to_num(res.x_final, nan=BLOWUP)), axis=1)
    out = dict(diverged=res.diverged, t_diverged=res.t_diverged, size=size)
    if kind == "settle":
        if res.settings.get("metrics", "all") != "all":
            raise ValueError(f"kind 'settle' reads the observers' convergence times: runs with metrics='all', got "
                             f"metrics={res.settings['metrics']!r}")
        t = np.stack([res.metrics[o].convergence_t for o in PAPER_OBSERVERS], axis=1).reshape(len(size), -1)
        # not converged by 2T: NaN in a survivor (2T here); a diverged run's NaNs are not read
        out["t_settled"] = np.where(np.isnan(t), np.inf, t).max(axis=1)
    if claim == "identification":
        out["identification"] = np.max(np.nan_to_num(res.metrics["third"].identification, nan=np.inf), axis=1)
    if claim == "physical":
        slack = getattr(res, "physical_slack", None)
        if slack is None or np.isnan(slack).any():
            raise ValueError("claim 'physical' needs the nonlinear plant's physical record: runs with plant='nonlinear'")
        out.update(physical_slack=slack, t_physical=res.t_physical)
    return out


def ball_point(u, mu: float) -> np.ndarray:
    """Points of the box [-1, 1]^6 mapped into the ball |x0| <= mu: u mu / max(1, |u|).

    Inside the unit ball a point is kept as it is; outside it is projected onto the sphere, where
    the worst cases of a growing instability lie, so the optimizer's box covers the ball.

    Parameters
    ----------
    u : array_like (..., 6)
        Finite.
    mu : float
        The ball's radius, > 0.

    Returns
    -------
    ndarray (..., 6)
        The points, each of norm at most ``mu``.
    """
    mu = check.positive("mu", mu)
    u = check.array("u", u, (None,) * max(np.ndim(u), 1))
    if u.shape[-1] != 6:
        raise ValueError(f"u must have shape (..., 6), got shape {u.shape}")
    return mu * u / np.maximum(1.0, np.linalg.norm(u, axis=-1, keepdims=True))


def wind_in_V(p, v0: float, w0: float, omega_max: float) -> SinusoidalWind:
    """The wind of parameters ``p`` in [0, 1]^(6 M) mapped onto the set V of eq. (2), by construction.

    Per axis, v(t) = s sum_m a_m sin(Omega_m t + phi_m) with a_m in [-1, 1], Omega_m in
    [0, omega_max] and phi_m in [0, 2 pi]; the scale s = min(v0 / sum|a|, w0 / sum |a| Omega)
    makes |v| <= v0 and |w| = |dv/dt| <= w0 hold at every instant. V bounds v and w but not
    dw/dt: Omega up to ``omega_max`` lets the search find what that admits.

    Parameters
    ----------
    p : array_like (6 M,)
        (a, Omega, phi) of the x modes, then of the y modes, each scaled to [0, 1].
    v0, w0 : float
        The bounds of V.
    omega_max : float
        Largest angular frequency (per unit of normalized time).

    Returns
    -------
    SinusoidalWind
        M sinusoids per axis, no constant part: its v and w = dv/dt stay within v0 and w0.
    """
    v0, w0, omega_max = check.positive("v0", v0), check.positive("w0", w0), check.positive("omega_max", omega_max)
    p = check.array("p", p, (None,))
    if p.size == 0 or p.size % 6 or np.any((p < 0) | (p > 1)):
        raise ValueError(f"p must hold 6 M numbers in [0, 1] (M modes per axis), got {p.size} numbers "
                         f"in [{p.min(initial=np.nan):g}, {p.max(initial=np.nan):g}]")
    p = p.reshape(2, 3, -1)
    a = 2.0 * p[:, 0] - 1.0
    om = omega_max * p[:, 1]
    ph = 2.0 * np.pi * p[:, 2]
    s1 = np.abs(a).sum(axis=1, keepdims=True)
    s2 = (np.abs(a) * om).sum(axis=1, keepdims=True)
    s = np.minimum(v0 / np.maximum(s1, 1e-300), w0 / np.maximum(s2, 1e-300))
    c = s * a  # v = sum c sin(Om t + phi), so w = sum (c Om) sin(Om t + phi + pi/2)
    return SinusoidalWind(offset=np.zeros(2), amplitude=c * om, omega=om, phase=ph + np.pi / 2)


def axis_points() -> np.ndarray:
    """The system's own structure as first guesses: each state axis, both signs, on the sphere."""
    eye = np.eye(6)
    return np.vstack([eye, -eye])


def structure_directions(model: LinearModel, n_angles: int = 12) -> np.ndarray:
    """Unit directions that follow the plant's own structure: each decoupled channel's plane, all round.

    The channels are the blocks of A's coupling graph (states i and j in one block when A_ij or
    A_ji is nonzero; SciPy's ``connected_components``). In the paper's model (eq. (31)) they are
    the three (position, rate) pairs (x1, x2), (x3, x4), (x5, x6). A growing instability starts
    in one channel before the wind's bilinear terms (``Gwx``) carry it to the others, so its worst
    initial conditions lie near one channel's plane. Each two-state channel gets ``n_angles``
    directions evenly round its circle (the axes among them). Any other block gets its axes with
    both signs.

    Parameters
    ----------
    model : LinearModel
        The plant.
    n_angles : int
        Directions round each two-state channel's circle, a multiple of 4 (so the axes are
        among them), at least 4.

    Returns
    -------
    ndarray (k, 6)
        Unit vectors, channel by channel, angle 2 pi j / n_angles from the channel's first state
        toward its second.
    """
    n_angles = check.integer("n_angles", n_angles, minimum=4)
    if n_angles % 4:
        raise ValueError(f"n_angles must be a multiple of 4 (the axes among the directions), got {n_angles}")
    n = len(np.asarray(model.A))
    rows = []
    for block in channels(model):
        if len(block) == 2:
            angle = 2.0 * np.pi * np.arange(n_angles) / n_angles
            d = np.zeros((n_angles, n))
            d[:, block[0]], d[:, block[1]] = np.cos(angle), np.sin(angle)
        else:
            d = np.vstack([np.eye(n)[block], -np.eye(n)[block]])
        rows.append(d)
    return np.vstack(rows)


def channels(model: LinearModel) -> list:
    """The plant's decoupled channels: the blocks of A's coupling graph, in the order of their first state.

    States i and j share a block when A_ij or A_ji is nonzero (SciPy's ``connected_components``).
    In the paper's model (eq. (31)) the blocks are the three (position, rate) pairs (x1, x2),
    (x3, x4), (x5, x6); the wind's bilinear terms (``Gwx``) couple them only through the wind.

    Parameters
    ----------
    model : LinearModel
        The plant.

    Returns
    -------
    list of ndarray of int
        The states of each block, ascending.
    """
    from scipy.sparse.csgraph import connected_components

    if not isinstance(model, LinearModel):
        raise TypeError(f"model must be a LinearModel, got {type(model).__name__}")
    A = np.asarray(model.A)
    _, label = connected_components((A != 0) | (A.T != 0), directed=False)
    return [np.flatnonzero(label == b) for b in np.unique(label)]


#: The lowest frequency a searched wind's mode takes: the searches place frequencies on a log scale from
#: here to omega_max, so that a resonance's few per cent of width is as easy to hit at 2 as at 20.
OMEGA_MIN = 0.05


def searched_wind(q, v0: float, w0: float, omega_max: float) -> SinusoidalWind:
    """The wind of search point ``q`` in [0, 1]^(6 M): :func:`wind_in_V` with each frequency on a log scale.

    ``q`` has :func:`wind_in_V`'s layout; its frequency entries q_f give Omega = OMEGA_MIN (omega_max /
    OMEGA_MIN)^q_f (the mode's frequency fraction p_f = Omega / omega_max), the others pass as they are.
    """
    p = np.clip(np.asarray(q, dtype=float), 0.0, 1.0).reshape(2, 3, -1).copy()
    lo = min(OMEGA_MIN, omega_max) / omega_max
    p[:, 1] = lo ** (1.0 - p[:, 1])
    return wind_in_V(p.ravel(), v0, w0, omega_max)


def check_seeds(seeds):
    """Seed directions as unit vectors (k, 6), or None."""
    if seeds is None:
        return None
    d = check.array("seeds", seeds, (None, 6))
    if np.any(np.linalg.norm(d, axis=1) == 0):
        raise ValueError("seeds must be non-zero directions")
    return d / np.linalg.norm(d, axis=1)[:, None]
