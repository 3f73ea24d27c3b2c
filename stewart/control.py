"""Min-max stabilization of Section V: Lyapunov cost, nu_max, gain structures, optimization.

J(K) = max_{|x0| <= mu} int_0^inf x'Gx dt = mu^2 nu_max(P), with A1' P + P A1 = -G, A1 = A + B K
(eqs. (21)-(29)). This module never touches the simulation internals.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from scipy import linalg, optimize

from . import _validate as check
from .model import LinearModel, derived_model
from .records import Record

__all__ = [
    "paper_gains",
    "VIRTUAL_INPUTS",
    "printed_leg_gains",
    "corrected_gains",
    "lyapunov_P",
    "nu_max",
    "cost",
    "nu_max_gradient",
    "NuMaxGradient",
    "ThetaFit",
    "STRUCTURES",
    "structure_matrix",
    "gains_from_theta",
    "theta_from_gains",
    "in_Q_tilde",
    "QTildeMembership",
    "optimize_gains",
    "OptimizationResult",
    "optimal_ranges",
    "costliest_initial_condition",
    "check_worst_case",
    "WorstCaseCheck",
    "per_channel_gains",
    "channel_optimum",
    "q_tilde_virtual_gains",
]

#: Eq. (31) writes eq. (2) in virtual channel inputs v = T u: v1 = (u1 + u2 - 2 u3)/2 drives alpha,
#: v2 = u2 - u1 drives beta, v3 = u1 + u2 + u3 drives the heave. With it, B of eq. (2) equals
#: diag(-2 b1, -b2, b3) T, i.e. eq. (31)'s B, exactly.
VIRTUAL_INPUTS = np.array([[0.5, 0.5, -1.0], [-1.0, 1.0, 0.0], [1.0, 1.0, 1.0]])


def paper_gains() -> np.ndarray:
    """The gains printed in Section VI as a 3x6 matrix K, u0 = K x (eqs. (18), (19)).

    u01 = 0.6843 x2, u02 = 4.6767 x4, u03 = 1.368 x2 + 7.0149 x4 + 3.36 x6, for the inputs of eq. (31).

    Returns
    -------
    ndarray (3, 6)
        The printed gains.
    """
    K = np.zeros((3, 6))
    K[0, 1] = 0.6843
    K[1, 3] = 4.6767
    K[2, 1], K[2, 3], K[2, 5] = 1.368, 7.0149, 3.36
    return K


def printed_leg_gains() -> np.ndarray:
    """The printed gains mapped to the leg inputs of eq. (2), T^-1 K (notebook 03's mapping).

    Eq. (31) is eq. (2) in the virtual inputs v = T u (:data:`VIRTUAL_INPUTS`), so the printed
    u0 = K x, a law for v, asks the legs for u = T^-1 K x.

    Returns
    -------
    ndarray (3, 6)
        T^-1 K of the printed K.
    """
    return np.linalg.solve(VIRTUAL_INPUTS, paper_gains())


@functools.lru_cache(maxsize=8)
def _corrected(params) -> np.ndarray:
    K = optimize_gains(derived_model(params), "Q_tilde", seed=0, n_starts=4).K
    K.setflags(write=False)
    return K


def corrected_gains(params=None) -> np.ndarray:
    """The corrected design: the paper's own min-max (eq. (29)) over Q~, applied to the derived model.

    ``optimize_gains(derived_model(params), "Q_tilde", seed=0, n_starts=4).K``, notebook 06's gains
    on the leg inputs; computed once per platform.

    Parameters
    ----------
    params : PlatformParameters, optional
        Section VI's platform by default.

    Returns
    -------
    ndarray (3, 6)
        A copy of the gains.
    """
    return np.array(_corrected(params))


def _check_G(G, n=6):
    G = np.eye(n) if G is None else check.array("G", G, (n, n))
    if not np.allclose(G, G.T, atol=1e-12):
        raise ValueError("G must be symmetric (G = G' >= 0, eq. (21))")
    if np.linalg.eigvalsh(G).min() < -1e-12:
        raise ValueError("G must be positive semi-definite (G = G' >= 0, eq. (21))")
    return G


def _check_K(K):
    return check.array("K", K, (3, 6))


def lyapunov_P(A1, G=None) -> np.ndarray:
    """Solution P of A1' P + P A1 = -G (eq. (25)), by ``scipy.linalg.solve_continuous_lyapunov``.

    Parameters
    ----------
    A1 : array_like (n, n)
        The closed-loop matrix A + B K (Hurwitz).
    G : array_like (n, n), optional
        Weight of eq. (21); identity by default.

    Returns
    -------
    ndarray (n, n)
        Symmetric positive definite for a Hurwitz A1 and G > 0.
    """
    G = _check_G(G, A1.shape[0])
    P = linalg.solve_continuous_lyapunov(A1.T, -G)
    return 0.5 * (P + P.T)


def _spectrum(model, K):
    """A1 = A + B K, its eigenvalues and its spectral abscissa."""
    A1 = model.A + model.B @ K
    ev = np.linalg.eigvals(A1)
    return A1, ev, float(ev.real.max())


def nu_max(model: LinearModel, K, *, G=None, k0: float = 0.0) -> float:
    """Largest eigenvalue nu_max of P (eqs. (25), (28)) for u0 = K x.

    Parameters
    ----------
    model : LinearModel
        The plant's model (its A and B).
    K : array_like (3, 6)
        Gains of u0 = K x.
    G : array_like (6, 6), optional
        Weight of eq. (21), symmetric positive semi-definite; identity by default (the paper's).
    k0 : float
        Required stability margin, Re(lambda_i(A + B K)) <= -k0 (the set Q of eq. (18)); k0 >= 0.

    Returns
    -------
    float
        The largest eigenvalue of P.

    Raises
    ------
    ValueError
        When K is not in Q: the closed loop is not stable by the margin k0 (P would not exist or
        the criterion (21) would be infinite).
    """
    K = _check_K(K)
    k0 = check.nonnegative("k0", k0)
    A1, ev, abscissa = _spectrum(model, K)
    if not abscissa < 0 or abscissa > -k0:
        raise ValueError(f"K is not in Q: max Re(lambda(A + B K)) = {abscissa:.6g}, required <= -k0 = {-k0:g} "
                         "(and < 0)")
    return float(np.linalg.eigvalsh(lyapunov_P(A1, G))[-1])


def cost(model: LinearModel, K, *, mu: float = 1.0, G=None, k0: float = 0.0) -> float:
    """J(K) = mu^2 nu_max (eqs. (26)-(29)); ``mu`` > 0 is the radius of the ball of initial conditions.

    Parameters
    ----------
    model : LinearModel
        The plant's model (its A and B).
    K : array_like (3, 6)
        Gains of u0 = K x.
    mu : float
        Radius of the ball of initial conditions.
    G : array_like (6, 6), optional
        Weight of eq. (21).
    k0 : float
        Stability margin of Q.

    Returns
    -------
    float
        The worst-case cost over the ball.
    """
    mu = check.positive("mu", mu)
    return mu**2 * nu_max(model, K, G=G, k0=k0)


class NuMaxGradient(NamedTuple):
    """:func:`nu_max_gradient`'s result (a tuple, so ``nu, grad, gap = ...`` still unpacks).

    Attributes
    ----------
    nu_max : float
        The largest eigenvalue of P.
    gradient : ndarray (3, 6)
        Its gradient with respect to K.
    gap : float
        The gap to the second eigenvalue (the gradient is exact where it is positive).
    """

    #: The largest eigenvalue of P.
    nu_max: float
    #: d nu_max / d K, shape (3, 6).
    gradient: np.ndarray
    #: Gap between the two largest eigenvalues of P (0 where they cross: the gradient is then one
    #: element of the Clarke subdifferential).
    gap: float


def nu_max_gradient(model: LinearModel, K, *, G=None) -> NuMaxGradient:
    """The largest eigenvalue nu_max of P and its exact gradient with respect to K.

    With v the unit top eigenvector of P and Y the solution of the adjoint Lyapunov equation
    A1 Y + Y A1' = -v v', d nu_max / dK = 2 B' P Y. Valid where the top eigenvalue is simple; at a
    crossing it is one element of the Clarke subdifferential.

    Parameters
    ----------
    model : LinearModel
        The plant's model (its A and B).
    K : array_like (3, 6)
        Gains of u0 = K x.
    G : array_like (6, 6), optional
        Weight of eq. (21); identity by default.

    Returns
    -------
    NuMaxGradient
        The value nu_max, d nu_max / dK (3, 6) and the gap to the second eigenvalue.
    """
    K = _check_K(K)
    A1 = model.A + model.B @ K
    P = lyapunov_P(A1, G)
    w, vecs = np.linalg.eigh(P)
    v = vecs[:, -1]
    Y = linalg.solve_continuous_lyapunov(A1, -np.outer(v, v))
    return NuMaxGradient(float(w[-1]), 2.0 * model.B.T @ P @ Y, float(w[-1] - w[-2]))


# --- gain structures -------------------------------------------------------------------------
def _printed_basis():
    E = []
    for (r, c) in ((0, 1), (1, 3), (2, 1), (2, 3), (2, 5)):
        M = np.zeros((3, 6))
        M[r, c] = 1.0
        E.append(M)
    return np.array(E)


def _q_tilde_basis():
    # theta = (k11 = k21, k31, k12, k22, k13 = k23 = k33) with k32 = (k12 + k22)/2; k_ij = K[i-1, 2j-1]
    E = np.zeros((5, 3, 6))
    E[0, 0, 1] = E[0, 1, 1] = 1.0
    E[1, 2, 1] = 1.0
    E[2, 0, 3] = 1.0
    E[2, 2, 3] = 0.5
    E[3, 1, 3] = 1.0
    E[3, 2, 3] = 0.5
    E[4, 0, 5] = E[4, 1, 5] = E[4, 2, 5] = 1.0
    return E


#: Parameterizations K = sum_i theta_i E_i of the gain sets Section VI states.
STRUCTURES = {
    "printed": {"basis": _printed_basis(),
                "names": ("k_u01_x2", "k_u02_x4", "k_u03_x2", "k_u03_x4", "k_u03_x6"),
                "doc": "the five gains printed in Section VI (u01 on x2, u02 on x4, u03 on x2, x4, x6)"},
    "Q_tilde": {"basis": _q_tilde_basis(),
                "names": ("k11=k21", "k31", "k12", "k22", "k13=k23=k33"),
                "doc": "the set Q~ of Section VI: k11 = k21, k12 + k22 = 2 k32, k13 = k23 = k33"},
}


def structure_matrix(structure: str) -> np.ndarray:
    """Basis (p, 3, 6) of a structure: K = sum_i theta_i basis[i].

    Parameters
    ----------
    structure : {"printed", "Q_tilde"}
        See :data:`STRUCTURES`.

    Returns
    -------
    ndarray (p, 3, 6)
        One basis matrix per parameter.
    """
    check.choice("structure", structure, tuple(STRUCTURES))
    return STRUCTURES[structure]["basis"]


def gains_from_theta(structure: str, theta) -> np.ndarray:
    """K = sum_i theta_i basis[i] in a structure.

    Parameters
    ----------
    structure : {"printed", "Q_tilde"}
        See :data:`STRUCTURES`.
    theta : array_like (p,)
        Structure parameters.

    Returns
    -------
    ndarray (3, 6)
        The gains.
    """
    E = structure_matrix(structure)
    theta = np.asarray(theta, dtype=float)
    if theta.shape != (E.shape[0],):
        raise ValueError(f"theta must have {E.shape[0]} entries for structure {structure!r}, got {theta.shape}")
    return np.tensordot(theta, E, axes=1)


class ThetaFit(NamedTuple):
    """:func:`theta_from_gains`'s result (a tuple, so ``theta, member, resid = ...`` still unpacks).

    Attributes
    ----------
    theta : ndarray (p,)
        The least-squares structure parameters.
    member : bool
        Whether K lies in the structure (residual <= atol).
    residual : float
        The largest entry of K - sum theta_i basis[i].
    """

    #: Least-squares structure parameters of K.
    theta: np.ndarray
    #: Whether K lies in the structure (residual <= atol).
    member: bool
    #: Largest entry of K - sum_i theta_i basis[i].
    residual: float


def theta_from_gains(structure: str, K, atol: float = 1e-9) -> ThetaFit:
    """Least-squares theta of K in a structure, and whether K lies in it (residual <= atol).

    Parameters
    ----------
    structure : {"printed", "Q_tilde"}
        See :data:`STRUCTURES`.
    K : array_like (3, 6)
        Gains of u0 = K x.
    atol : float
        Membership tolerance.

    Returns
    -------
    ThetaFit
        Theta, membership and residual.
    """
    E = structure_matrix(structure)
    K = _check_K(K)
    M = E.reshape(E.shape[0], -1).T
    theta, *_ = np.linalg.lstsq(M, K.ravel(), rcond=None)
    resid = float(np.max(np.abs(M @ theta - K.ravel())))
    return ThetaFit(theta, resid <= atol, resid)


@dataclass(frozen=True)
class QTildeMembership(Record):
    """Whether gains belong to Q~ (:func:`in_Q_tilde`).

    Attributes
    ----------
    residuals : dict of str to float
        Each condition of Q~ (and the zero position columns of (19)) by its formula: its residual.
    member : bool
        Every residual within the tolerance.
    """

    residuals: dict
    member: bool


def in_Q_tilde(K, atol: float = 1e-9) -> QTildeMembership:
    """The three conditions of Q~ for K (3x6) with k_ij = K[i-1, 2j-1], and the zero pattern of (19).

    Parameters
    ----------
    K : array_like (3, 6)
        Gains of u0 = K x.
    atol : float
        Tolerance of each condition.

    Returns
    -------
    QTildeMembership
        Each condition's residual, and whether all hold.
    """
    K = _check_K(K)
    k = K[:, 1::2]
    c = {
        "k11 = k21": float(k[0, 0] - k[1, 0]),
        "k12 + k22 = 2 k32": float(k[0, 1] + k[1, 1] - 2 * k[2, 1]),
        "k13 = k23": float(k[0, 2] - k[1, 2]),
        "k23 = k33": float(k[1, 2] - k[2, 2]),
        "position columns zero (19)": float(np.max(np.abs(K[:, 0::2]))),
    }
    return QTildeMembership(residuals=c, member=all(abs(v) <= atol for v in c.values()))


# --- optimization ----------------------------------------------------------------------------
@dataclass(frozen=True)
class OptimizationResult:
    """Outcome of :func:`optimize_gains`.

    Attributes
    ----------
    K : ndarray (3, 6)
        Best gain found.
    theta : ndarray (p,)
        Its structure parameters.
    nu_max, J : float
        nu_max and J = mu^2 nu_max at K.
    eigenvalues : ndarray (6,)
        Closed-loop eigenvalues of A + B K.
    structure, model : str
    k0, mu : float
    starts : list of dict
        Every start: its initial theta, final theta, nu_max and the optimizer's message.
    method : str
        How the optimum was found.
    top_gap : float
        Gap between the two largest eigenvalues of P at K (near 0: a nonsmooth point).
    gradient_norm : float
        Norm of the structured gradient at K (meaningful where ``top_gap`` > 0).
    """

    K: np.ndarray
    theta: np.ndarray
    nu_max: float
    J: float
    eigenvalues: np.ndarray
    structure: str
    model: str
    k0: float
    mu: float
    starts: list = field(default_factory=list)
    method: str = ""
    top_gap: float = 0.0
    gradient_norm: float = 0.0

    def as_dict(self) -> dict:
        """Its numbers as plain values, what a results file holds.

        Returns
        -------
        dict
            Lists, numbers and strings only.
        """
        return {"K": self.K.tolist(), "theta": self.theta.tolist(), "nu_max": self.nu_max, "J": self.J,
                "eigenvalues_real": np.sort(self.eigenvalues.real).tolist(), "structure": self.structure,
                "model": self.model, "k0": self.k0, "mu": self.mu, "method": self.method,
                "top_gap": self.top_gap, "gradient_norm": self.gradient_norm,
                "starts": [{k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in s.items()}
                           for s in self.starts]}


def _objective(model, E, G, k0):
    def f(theta):
        K = np.tensordot(theta, E, axes=1)
        A1 = model.A + model.B @ K
        ab = np.linalg.eigvals(A1).real.max()
        if not ab < 0 or ab > -k0:
            return math.inf, np.zeros_like(theta)
        nu, grad, _ = nu_max_gradient(model, K, G=G)
        return nu, np.tensordot(E, grad, axes=([1, 2], [0, 1]))
    return f


def optimize_gains(model: LinearModel, structure: str, *, k0: float = 0.0, seed: int = 0,
                   mu: float = 1.0, G=None, n_starts: int = 12, scale: float = 5.0) -> OptimizationResult:
    """Minimize mu^2 nu_max (eq. (29)) over a gain structure, from several starts.

    Parameters
    ----------
    model : LinearModel
        The plant's model (its A and B).
    structure : {"printed", "Q_tilde"}
        See :data:`STRUCTURES`.
    k0 : float
        Stability margin of Q (>= 0); gains violating it have infinite cost.
    seed : int
        Seed of the random starts (reproducible).
    mu : float
        Radius of the ball of initial conditions (> 0); it scales J only.
    G : array_like, optional
        Weight matrix (identity).
    n_starts : int
        Number of starts: the paper's gains projected on the structure (when stable), then random
        stable starts with entries uniform in [-scale, scale].
    scale : float
        Half-width of the uniform distribution of the random starts.

    Returns
    -------
    OptimizationResult
        The best gains found, their cost and every start's end.

    Notes
    -----
    Each start runs BFGS with the exact gradient (:func:`nu_max_gradient`), then Nelder-Mead from
    its end (nu_max is not differentiable where the top eigenvalue of P is multiple, and BFGS stalls
    there). Nothing here certifies a global optimum of this non-convex, nonsmooth problem; the
    spread over starts is reported so a user can judge.
    """
    k0 = check.nonnegative("k0", k0)
    mu = check.positive("mu", mu)
    seed = check.integer("seed", seed, minimum=0)
    scale = check.positive("scale", scale)
    E = structure_matrix(structure)
    G = _check_G(G)
    n_starts = check.integer("n_starts", n_starts, minimum=1)
    f = _objective(model, E, G, k0)
    rng = np.random.default_rng(seed)
    starts = []
    th_paper, _, _ = theta_from_gains(structure, _project(structure, paper_gains()))
    if math.isfinite(f(th_paper)[0]):
        starts.append(th_paper)
    tries = 0
    while len(starts) < n_starts and tries < 200 * n_starts:
        tries += 1
        th = rng.uniform(-scale, scale, E.shape[0])
        if math.isfinite(f(th)[0]):
            starts.append(th)
    if not starts:
        raise RuntimeError(f"no stabilizing start found for structure {structure!r} with k0={k0}")
    runs = []
    for th0 in starts:
        r1 = optimize.minimize(lambda t: f(t)[0], th0, jac=lambda t: f(t)[1], method="BFGS",
                               options={"gtol": 1e-10, "maxiter": 2000})
        x1 = r1.x if math.isfinite(r1.fun) else th0
        r2 = optimize.minimize(lambda t: f(t)[0], x1, method="Nelder-Mead",
                               options={"xatol": 1e-10, "fatol": 1e-13, "maxiter": 20000, "maxfev": 40000})
        best = r2 if r2.fun <= r1.fun else r1
        runs.append({"theta0": th0, "theta": best.x, "nu_max": float(best.fun),
                     "message": f"BFGS: {r1.message}; Nelder-Mead: {r2.message}"})
    ibest = int(np.argmin([r["nu_max"] for r in runs]))
    theta = runs[ibest]["theta"]
    K = np.tensordot(theta, E, axes=1)
    nu, grad, gap = nu_max_gradient(model, K, G=G)
    g_theta = np.tensordot(E, grad, axes=([1, 2], [0, 1]))
    return OptimizationResult(
        K=K, theta=theta, nu_max=nu, J=mu**2 * nu, eigenvalues=np.linalg.eigvals(model.A + model.B @ K),
        structure=structure, model=model.name, k0=k0, mu=float(mu), starts=runs,
        method=f"{len(starts)} starts (seed {seed}); BFGS with the exact gradient, then Nelder-Mead",
        top_gap=gap, gradient_norm=float(np.linalg.norm(g_theta)))


def _project(structure, K):
    """The printed gains expressed for ``structure``: as printed, or mapped to leg inputs for Q~."""
    if structure == "Q_tilde":
        return np.linalg.solve(VIRTUAL_INPUTS, K)
    return K


def optimal_ranges(model: LinearModel, result: OptimizationResult, *, rel: float = 1e-6, G=None,
                   span: float = 50.0, n: int = 401) -> list[dict]:
    """Range of each structure parameter over which nu_max stays within (1 + rel) of the optimum.

    One parameter is moved at a time (the others at the optimum): a wide interval means that
    parameter does not set the top eigenvalue of P, so the optimal gain is a set, not a point.

    Parameters
    ----------
    model : LinearModel
        The plant's model (its A and B).
    result : OptimizationResult
        The optimum to explore around.
    rel : float
        Relative rise of nu_max that ends a range.
    G : array_like (6, 6), optional
        Weight of eq. (21); identity by default.
    span : float
        Largest distance searched on each side.
    n : int
        Grid points of the bracketing search.

    Returns
    -------
    list of dict
        ``name``, ``optimum``, ``low``, ``high`` (bracketed on a grid of +-``span`` then bisected).
    """
    E = structure_matrix(result.structure)
    G = _check_G(G)
    f = _objective(model, E, G, result.k0)
    target = result.nu_max * (1 + rel)
    out = []
    for i, name in enumerate(STRUCTURES[result.structure]["names"]):
        def ok(v, i=i):
            th = result.theta.copy()
            th[i] = v
            return f(th)[0] <= target

        c = result.theta[i]
        ends = []
        for direction in (-1.0, 1.0):
            grid = c + direction * span * np.linspace(0, 1, n) ** 2
            inside = c
            outside = None
            for v in grid[1:]:
                if ok(v):
                    inside = v
                else:
                    outside = v
                    break
            if outside is None:
                ends.append(direction * math.inf)
                continue
            for _ in range(60):
                mid = 0.5 * (inside + outside)
                inside, outside = (mid, outside) if ok(mid) else (inside, mid)
            ends.append(inside)
        out.append({"name": name, "optimum": float(c), "low": float(ends[0]), "high": float(ends[1])})
    return out


def costliest_initial_condition(model: LinearModel, K, *, mu: float = 1.0, G=None):
    """The initial condition x0* = mu v_top(P) on |x0| = mu that attains J = mu^2 nu_max (eq. (27)): the costliest.

    Closed form, for the cost J of eq. (21) on the linear loop; the search for a failing initial
    condition of the closed loop with observers is :func:`stewart.falsify.worst_initial_condition`.

    Parameters
    ----------
    model : LinearModel
        The plant's model (its A and B).
    K : array_like (3, 6)
        Gains of u0 = K x.
    mu : float
        Radius of the ball.
    G : array_like (6, 6), optional
        Weight of eq. (21); identity by default.

    Returns
    -------
    ndarray (6,)
        The worst initial condition (its sign is arbitrary).
    """
    mu = check.positive("mu", mu)
    K = _check_K(K)
    P = lyapunov_P(model.A + model.B @ K, G)
    w, vecs = np.linalg.eigh(P)
    v = vecs[:, -1]
    return mu * v * np.sign(v[np.argmax(np.abs(v))])


@dataclass(frozen=True)
class WorstCaseCheck(Record):
    """Section V's argument checked by integration (:func:`check_worst_case`).

    Attributes
    ----------
    integral : float
        int_0^T x' G x dt from x0*.
    predicted : float
        mu^2 nu_max (eq. (27)).
    tail_bound : float
        What [T, inf) can still add: x(T)' P x(T).
    T : float
        The horizon integrated.
    x0 : ndarray (6,)
        The costliest initial condition x0* = mu v_top(P).
    random_starts : list of float
        The integrals from five random points of the sphere |x0| = mu, which must not exceed ``predicted``.
    """

    integral: float
    predicted: float
    tail_bound: float
    T: float
    x0: np.ndarray
    random_starts: list


def check_worst_case(model: LinearModel, K, *, mu: float = 1.0, G=None, T: float | None = None,
                     rtol: float = 1e-10, atol: float = 1e-13) -> WorstCaseCheck:
    """Section V's argument checked by integration: from x0* = mu v_top(P), int_0^T x'Gx dt -> mu^2 nu_max.

    The closed loop x' = (A + B K) x and the running integral are integrated with
    ``scipy.integrate.solve_ivp`` (DOP853); nothing of the Lyapunov solution is used but x0*.

    Parameters
    ----------
    model : LinearModel
        The plant's model (its A and B).
    K : array_like (3, 6)
        Stabilizing gains.
    mu : float
        Radius of the ball.
    G : array_like (6, 6), optional
        Weight of eq. (21); identity by default.
    T : float, optional
        Integration horizon; 40 / |spectral abscissa| by default.
    rtol, atol : float
        Tolerances of ``solve_ivp``.

    Returns
    -------
    WorstCaseCheck
        The integral from x0*, its prediction, the tail bound and the random starts.
    """
    from scipy.integrate import solve_ivp

    K = _check_K(K)
    G = _check_G(G)
    A1 = model.A + model.B @ K
    abscissa = float(np.linalg.eigvals(A1).real.max())
    if not abscissa < 0:
        raise ValueError(f"K is not stabilizing: max Re(lambda) = {abscissa:.4g}")
    T = float(T) if T is not None else 40.0 / -abscissa
    x0 = costliest_initial_condition(model, K, mu=mu, G=G)
    P = lyapunov_P(A1, G)

    def rhs(t, s):
        x = s[:6]
        return np.concatenate([A1 @ x, [x @ G @ x]])

    def integral(x0):
        sol = solve_ivp(rhs, (0, T), np.concatenate([x0, [0.0]]), method="DOP853", rtol=rtol, atol=atol)
        return float(sol.y[6, -1]), sol.y[:6, -1]

    val, xT = integral(x0)
    rng = np.random.default_rng(0)
    others = []
    for _ in range(5):
        d = rng.normal(size=6)
        others.append(integral(mu * d / np.linalg.norm(d))[0])
    return WorstCaseCheck(integral=val, predicted=float(mu**2 * np.linalg.eigvalsh(P)[-1]),
                          tail_bound=float(xT @ P @ xT), T=T, x0=x0, random_starts=others)


def channel_optimum(a: float, b: float) -> float:
    """Velocity gain k minimizing nu_max of one channel x' = v, v' = a x + b k v (G = I).

    Parameters
    ----------
    a : float
        Stiffness a_j (< 0 for the hanging platform).
    b : float
        Input coefficient of the channel (non-zero).

    Returns
    -------
    float
        The velocity gain k.
    """
    if not (math.isfinite(a) and math.isfinite(b)) or b == 0:
        raise ValueError(f"a must be finite and b finite and non-zero, got a={a!r}, b={b!r}")

    def f(k):
        A1 = np.array([[0.0, 1.0], [a, b * k]])
        if np.linalg.eigvals(A1).real.max() >= 0:
            return math.inf
        return float(np.linalg.eigvalsh(lyapunov_P(A1, np.eye(2)))[-1])

    sign = -1.0 if b > 0 else 1.0  # the stabilizing sign of k
    lo, hi = sorted((sign * 1e-9, sign * 100.0 / abs(b)))
    r = optimize.minimize_scalar(f, bounds=(lo, hi), method="bounded", options={"xatol": 1e-12})
    return float(r.x)


def per_channel_gains(model: LinearModel) -> np.ndarray:
    """:func:`channel_optimum` of each channel of a diagonal-input model such as eq. (31).

    Used to test how Section VI's gains could have been obtained.

    Parameters
    ----------
    model : LinearModel
        A model with decoupled inputs (rows 2, 4, 6 of B diagonal).

    Returns
    -------
    ndarray (3,)
        The velocity gain of each channel.
    """
    return np.array([channel_optimum(model.A[2 * j + 1, 2 * j], model.B[2 * j + 1, j]) for j in range(3)])


def q_tilde_virtual_gains(k_alpha, k_beta, k_heave, k31=0.0, k12=0.0) -> np.ndarray:
    """Gains in eq. (31)'s virtual inputs for K in Q~ with channel gains and the free k31, k12.

    The alpha and beta channels see only their own velocity (that is what Q~ buys); the heave input
    v3 = u1 + u2 + u3 sees (2 k11 + k31) x2 + 1.5 (k12 + k22) x4 + 3 k13 x6.

    Parameters
    ----------
    k_alpha, k_beta, k_heave : float
        The channels' velocity gains on eq. (31)'s inputs.
    k31, k12 : float
        The free entries of Q~.

    Returns
    -------
    ndarray (3, 6)
        The gains on eq. (31)'s virtual inputs.
    """
    k11 = k_alpha + k31          # v1 = (u1 + u2 - 2 u3)/2 -> (k11 - k31) x2
    k22 = k_beta + k12           # v2 = u2 - u1 -> (k22 - k12) x4
    k13 = k_heave / 3.0
    theta = np.array([k11, k31, k12, k22, k13])
    return VIRTUAL_INPUTS @ gains_from_theta("Q_tilde", theta)
