"""Lagrangian derivation of the inverted 3-DOF Stewart platform with ``sympy.physics.mechanics``.

The mechanism (Section II-A; Lee & Shah, ref. [13]): an equilateral base of side ``a`` above an
equilateral mobile platform of side ``b``. Each leg is hinged at the base vertex A_i by a revolute
joint whose axis is horizontal and perpendicular to A_i A_0, so the leg, and the platform vertex
B_i at its other (spherical) end, stays in the vertical plane through A_0 and A_i. The platform is a
rigid body with six pose coordinates ``(px, py, h, psi, alpha, beta)`` (orientation
``Rz(psi) Ry(alpha) Rx(beta)``, so alpha is about y' and beta about x', as in the paper) subject to
the three holonomic constraints "B_i lies in its radial plane": three degrees of freedom remain,
the paper's generalized coordinates (alpha, beta, h).

Modelling choices the paper does not state (each is a choice of this project):

* the z axis points *down* from A_0, so h > 0 is the depth of B_0 below the base;
* the legs are massless prismatic actuators whose *force* (tension) is the control; the
  equilibrium tension is f0 = m g_r / (3 sin gamma0) and the normalized input is u_i = df_i / f0;
* vertex i sits at angle theta_i = (120, 240, 0) deg, which gives the input patterns of the paper's
  B matrix ((-1, -1, 2) on alpha and (1, -1, 0) on beta);
* the wind acts on the platform as the body force m g_r w at B_0, w = (w_x, w_y, 0) dimensionless
  (in units of g_r); whether it pushes the platform or accelerates the base only flips its sign;
* the base is an inertial frame (the balloon's own motion is the wind term).

Two routes from the same kinematics and loads:

* :func:`linear_coefficients` eliminates the dependent coordinates by a second-order series
  (exact for the linear model and for the bilinear wind terms), forms Lagrange's equations in
  (alpha, beta, h) and linearizes symbolically: closed-form a_i, b_i, g_i;
* :func:`nonlinear_dynamics` keeps all six coordinates with the constraints as ``hol_coneqs``
  (Lagrange multipliers) and returns a numeric right-hand side; it never uses the series, so a
  finite-difference Jacobian of it is an independent check of the linearization.
"""
from __future__ import annotations

import functools
import hashlib
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np
import sympy as sp
from sympy.physics import mechanics as me

from . import _engine as kernels
from ._engine import generate as specialize
from . import paths
from .parameters import PlatformParameters
from ._engine.generate import inlined_closed_loop, inlined_closed_loop_imports, load_generated

__all__ = [
    "SYMBOLS",
    "THETA",
    "linear_coefficients",
    "derive_linear",
    "printed_coefficients",
    "compare_with_printed",
    "nonlinear_dynamics",
    "NonlinearPlatform",
    "CompiledPlant",
    "compiled_nonlinear",
]

a, b, h0, m, g, rx, ry, rz = sp.symbols("a b h_0 m g_r r_x r_y r_z", positive=True)
gamma0 = sp.symbols("gamma_0", positive=True)
SYMBOLS = dict(a=a, b=b, h0=h0, m=m, g_r=g, r_x=rx, r_y=ry, r_z=rz, gamma0=gamma0)
#: Angular positions of the vertices around the vertical axis [rad].
THETA = (2 * sp.pi / 3, 4 * sp.pi / 3, sp.Integer(0))

_R_a = a / sp.sqrt(3)  # circumradius of the base triangle
_R_b = b / sp.sqrt(3)  # circumradius of the platform triangle


def _geometry(pose, frame_N):
    """Platform frame, centre point and vertex/anchor vectors for a pose (px, py, h, psi, al, be)."""
    px, py, hh, psi, al, be = pose
    B = frame_N.orientnew("B", "Body", [psi, al, be], "ZYX")
    r0 = px * frame_N.x + py * frame_N.y + hh * frame_N.z
    verts, anchors, normals = [], [], []
    for th in THETA:
        verts.append(r0 + _R_b * (sp.cos(th) * B.x + sp.sin(th) * B.y))
        anchors.append(_R_a * (sp.cos(th) * frame_N.x + sp.sin(th) * frame_N.y))
        normals.append(-sp.sin(th) * frame_N.x + sp.cos(th) * frame_N.y)
    return B, r0, verts, anchors, normals


def _f0():
    cos_g = (_R_a - _R_b) / sp.sqrt((_R_a - _R_b) ** 2 + h0**2)
    sin_g = h0 / sp.sqrt((_R_a - _R_b) ** 2 + h0**2)
    return m * g / (3 * sin_g), cos_g, sin_g


def _loads(frame_N, center, vert_points, verts, anchors, forces, wind):
    """Gravity and wind at B_0, leg tensions along B_i -> A_i."""
    loads = [(center, m * g * frame_N.z + m * g * (wind[0] * frame_N.x + wind[1] * frame_N.y))]
    for P, rB, rA, f in zip(vert_points, verts, anchors, forces):
        leg = rA - rB
        loads.append((P, f * leg / leg.magnitude()))
    return loads


def _inertia(B):
    return me.inertia(B, m * rx**2, m * ry**2, m * rz**2)


def _lagrangian(pose, tensions, wind):
    """Frame, Lagrangian, loads and constraint expressions of the platform at a symbolic pose."""
    N = me.ReferenceFrame("N")
    A0 = me.Point("A0")
    A0.set_vel(N, 0)
    B, r0, verts, anchors, normals = _geometry(pose, N)
    center = A0.locatenew("B0", r0)
    center.set_vel(N, r0.dt(N))
    pts = []
    for i, rv in enumerate(verts):
        P = A0.locatenew(f"B{i + 1}", rv)
        P.set_vel(N, rv.dt(N))
        pts.append(P)
    body = me.RigidBody("platform", center, B, m, (_inertia(B), center))
    L = me.Lagrangian(N, body)
    loads = _loads(N, center, pts, verts, anchors, tensions, wind)
    phi = [v.dot(n) for v, n in zip(verts, normals)]
    return N, L, loads, phi


def _dependent_series(order_vars):
    """px, py, psi as second-order polynomials in (alpha, beta, dh) solving the constraints."""
    al, be, dh = order_vars
    px, py, psi = sp.symbols("p_x p_y psi")
    N = me.ReferenceFrame("N")
    _, _, verts, _, normals = _geometry((px, py, h0 + dh, psi, al, be), N)
    phi = sp.Matrix([v.dot(n) for v, n in zip(verts, normals)])
    allv = [al, be, dh, px, py, psi]
    at0 = {v: 0 for v in allv}
    J = phi.jacobian(allv)
    J0 = J.subs(at0)
    H = [sp.hessian(phi[i], allv).subs(at0) for i in range(3)]
    Jdep = J0[:, 3:]
    dep = sp.zeros(3, 1)
    # Newton-like fixed point on the second-order Taylor polynomial, truncated at order 2.
    for _ in range(3):
        delta = sp.Matrix([al, be, dh, *dep])
        taylor = J0 * delta + sp.Matrix([(delta.T * H[i] * delta)[0] / 2 for i in range(3)])
        dep = dep - Jdep.inv() * taylor
        dep = dep.applyfunc(lambda e: _truncate(sp.expand(e), (al, be, dh), 2))
    return dep


def _truncate(expr, variables, order):
    eps = sp.Symbol("eps")
    scaled = expr.subs({v: eps * v for v in variables}, simultaneous=True)
    poly = sp.Poly(sp.expand(scaled), eps)
    return sp.Add(*[c * eps**k for (k,), c in poly.terms() if k <= order]).subs(eps, 1)


def derive_linear():
    """Closed-form linear model in deviations, normalized by eq. (1).

    Lagrange's equations in (alpha, beta, h) with the dependent coordinates eliminated to second
    order, linearized at alpha = beta = 0, h = h0 with the leg tensions f0 = m g_r/(3 sin gamma0),
    then normalized: x = (alpha, alpha', beta, beta', (h - h0)/h0, h'/h0) in tau = t sqrt(g_r/h0),
    u_i = df_i / f0, w in units of g_r. This is the project's own counterpart of eqs. (2)-(4).

    Returns
    -------
    dict
        ``A`` (6x6), ``B`` (6x3) SymPy matrices; ``Gw`` (6x2) the w-proportional part of
        g(w, x) and ``Gwx`` a pair of 6x6 matrices, g(w, x) = Gw w + sum_k w_k Gwx[k] x;
        ``a`` and ``b`` the diagonal a_i and the B rows; ``residual`` the forcing at the
        equilibrium (zero: the static balance of the leg tensions); ``dependent`` the series
        px, py, psi; ``mass_matrix`` at the equilibrium.
    """
    t = me.dynamicsymbols._t
    al, be, dh = me.dynamicsymbols("alpha beta dh")
    ua, ub, udh = me.dynamicsymbols("alpha beta dh", 1)
    sa, sb, sh = sp.symbols("alpha_s beta_s dh_s")
    dep = _dependent_series((sa, sb, sh)).subs({sa: al, sb: be, sh: dh}, simultaneous=True)
    df = sp.symbols("df1:4")
    wx, wy = sp.symbols("w_x w_y")
    f0, cos_g, sin_g = _f0()

    N, L, loads, _ = _lagrangian((dep[0], dep[1], h0 + dh, dep[2], al, be), [f0 + d for d in df], (wx, wy))
    lm = me.LagrangesMethod(L, [al, be, dh], forcelist=loads, frame=N)
    lm.form_lagranges_equations()

    q = [al, be, dh]
    qd = [ua, ub, udh]
    qdd = [sp.diff(v, t) for v in qd]
    sym = sp.symbols("q1:4 qd1:4")
    to_sym = dict(zip(qdd, [0, 0, 0]))
    to_sym.update(dict(zip(qd, sym[3:])))
    to_sym.update(dict(zip(q, sym[:3])))
    # xreplace, not subs: every key is a symbol or a whole derivative, replaced where it stands; subs' matching
    # machinery took 17 of the derivation's 27 s, for the same expressions (their srepr equal byte for byte)
    Mm = lm.mass_matrix.xreplace(to_sym)
    F = lm.forcing.xreplace(to_sym)
    zero = {s: 0 for s in sym}
    zero.update({d: 0 for d in df})
    zero.update({wx: 0, wy: 0})
    M0 = sp.simplify(Mm.xreplace(zero))
    residual = sp.simplify(F.xreplace(zero))
    M0inv = M0.inv()
    Fq = F.jacobian(sym[:3])
    Fqd = F.jacobian(sym[3:])
    Ff = F.jacobian(df)
    Fw = F.jacobian([wx, wy])

    S = sp.diag(1, 1, 1 / h0)  # positions -> normalized positions (alpha, beta, dh/h0)
    Sinv = S.inv()
    scale = h0 / g  # d^2/dtau^2 = (h0/g) d^2/dt^2

    def simp(Mx):
        return Mx.applyfunc(lambda e: sp.simplify(sp.factor(e)))

    Kpos = simp(scale * S * M0inv * Fq.xreplace(zero) * Sinv)
    Dpos = simp(S * M0inv * Fqd.xreplace(zero) * Sinv * sp.sqrt(h0 / g))
    Bpos = simp(scale * S * M0inv * Ff.xreplace(zero) * f0)
    Wpos = simp(scale * S * M0inv * Fw.xreplace(zero))
    bil = []
    for k, wk in enumerate((wx, wy)):
        dF = Fq.diff(wk).xreplace(zero)
        bil.append(simp(scale * S * M0inv * dF * Sinv))

    A6 = sp.zeros(6, 6)
    B6 = sp.zeros(6, 3)
    Gw = sp.zeros(6, 2)
    Gwx = [sp.zeros(6, 6), sp.zeros(6, 6)]
    for i in range(3):
        A6[2 * i, 2 * i + 1] = 1
        for j in range(3):
            A6[2 * i + 1, 2 * j] = Kpos[i, j]
            A6[2 * i + 1, 2 * j + 1] = Dpos[i, j]
            B6[2 * i + 1, j] = Bpos[i, j]
            for k in range(2):
                Gwx[k][2 * i + 1, 2 * j] = bil[k][i, j]
        for k in range(2):
            Gw[2 * i + 1, k] = Wpos[i, k]
    return {
        "A": A6,
        "B": B6,
        "Gw": Gw,
        "Gwx": Gwx,
        "a": [Kpos[i, i] for i in range(3)],
        "b": [list(Bpos.row(i)) for i in range(3)],
        "residual": residual,
        "dependent": dep,
        "mass_matrix": M0,
        "f0": f0,
    }


def _cache_key() -> str:
    """Key of the cached derivation: this file and the SymPy version."""
    src = Path(__file__).read_bytes() + sp.__version__.encode()
    return hashlib.sha256(src).hexdigest()[:16]


def _module_key() -> str:
    """Key of the generated nonlinear module: the derivation's key and every file of the engine it is compiled
    with (the kernels, the added observers' and the weaver that substitutes their phases)."""
    src = _cache_key().encode() + b"".join(f.read_bytes() for f in specialize.source_files())
    return hashlib.sha256(src).hexdigest()[:16]


@functools.lru_cache(maxsize=None)
def linear_coefficients():
    """Closed-form linear model in deviations, normalized by eq. (1) (cached derivation).

    The derivation (:func:`derive_linear`) takes ~10 s; its result is cached in ``build/cache``
    keyed by the hash of this file and the SymPy version, so a change to the derivation or to
    SymPy re-derives. It is derived once per machine: processes that start at once (pytest's
    workers, the notebooks' kernels) wait for the first one's file (:func:`stewart.paths.exclusive`).
    See :func:`derive_linear` for the returned fields.
    """

    f = paths.CACHE / f"linear-{_cache_key()}.txt"
    with paths.exclusive(f.with_suffix(".lock")):  # once per machine: a second process waits, then reads the file
        if f.exists():
            ns: dict = {}
            exec("from sympy import *", ns)
            try:
                return eval(f.read_text(), ns)  # our own srepr, written whole by atomic_write
            except Exception as exc:  # damaged by hand or a crash of an older writer: derive again
                print(f"{f} is unreadable ({type(exc).__name__}): deriving again", file=sys.stderr)
        out = derive_linear()
        paths.atomic_write(f, sp.srepr(out))  # whole or not at all, also where two unlocked processes write it
        return out


def printed_coefficients():
    """The a_i, b_i and g_i formulas as printed under eq. (2) and in eq. (4), as SymPy expressions.

    Returns
    -------
    dict
        ``a`` (a1, a2, a3), ``b`` (b1, b2, b3) and ``g`` with the printed g_1, g_2, g_3 written as
        ``{"x1*wx": ..., "x5*wy": ..., "wy": ..., "x3*wy": ...}`` coefficients.
    """
    c2 = sp.cos(gamma0) ** 2
    a1 = (b**2 * c2 - b * (a - b)) / (6 * ry**2)
    b1 = b * h0 / (6 * sp.sqrt(3) * ry**2)
    a2 = -(b**2 * c2 + b * (a - b)) / (6 * (h0**2 + rx**2))
    b2 = b * h0 / (6 * (h0**2 + rx**2))
    a3 = -c2
    b3 = -sp.Rational(1, 3)
    s = h0**2 / (h0**2 + rx**2)
    g = {
        "g1: x1*wx": h0 * b / (2 * sp.sqrt(3) * ry**2),
        "g2: x5*wy": -(s - 2 * h0**4 / (h0**2 + rx**2) ** 2),
        "g2: wy": -s,
        "g3: x3*wy": sp.Integer(-1),
    }
    return {"a": (a1, a2, a3), "b": (b1, b2, b3), "g": g}


def _gamma_of_geometry(expr):
    """Rewrite a, b, h0 expressions with cos(gamma0) where the geometry fixes it."""
    return expr.subs(a, b + sp.sqrt(3) * h0 / sp.tan(gamma0))


def compare_with_printed():
    """Term-by-term symbolic comparison of the derived and the printed coefficients.

    Both sides are written in (b, h0, gamma0, r_x, r_y) using tan(gamma0) = sqrt(3) h0/(a - b);
    for each coefficient the derived and printed expressions and their simplified ratio are given.

    Returns
    -------
    list of dict
        ``name``, ``printed``, ``derived`` (SymPy), ``ratio`` (derived/printed, simplified) and
        ``agrees`` (ratio == 1).
    """
    lin = linear_coefficients()
    pr = printed_coefficients()
    derived_a = [_gamma_of_geometry(e) for e in lin["a"]]
    # the paper's b_i are the magnitudes of the input pattern: alpha row (-b1,-b1,2b1),
    # beta row (b2,-b2,0), heave row (b3,b3,b3)
    derived_b = [
        _gamma_of_geometry(lin["b"][0][2] / 2),
        _gamma_of_geometry(lin["b"][1][0]),
        _gamma_of_geometry(lin["b"][2][0]),
    ]
    Gwx = lin["Gwx"]
    derived_g = {
        "g1: x1*wx": Gwx[0][1, 0],
        "g2: x5*wy": Gwx[1][3, 4],
        "g2: wy": lin["Gw"][3, 1],
        "g3: x3*wy": Gwx[1][5, 2],
    }
    rows = []
    pairs = [(f"a{i + 1}", pr["a"][i], derived_a[i]) for i in range(3)]
    pairs += [(f"b{i + 1}", pr["b"][i], derived_b[i]) for i in range(3)]
    pairs += [(k, pr["g"][k], derived_g[k]) for k in pr["g"]]
    for name, p, d in pairs:
        p2 = sp.simplify(_gamma_of_geometry(p))
        d2 = sp.simplify(d)
        if p2 == 0:
            ratio = sp.nan if d2 != 0 else sp.Integer(1)
        else:
            ratio = sp.simplify(sp.trigsimp(d2 / p2))
        rows.append({"name": name, "printed": p2, "derived": d2, "ratio": ratio,
                     "agrees": bool(ratio == 1)})
    return rows


@functools.lru_cache(maxsize=None)
def _constrained_equations():
    """Lagrange's equations of the 6-coordinate platform with the constraints as multipliers.

    ``mass_matrix_full`` / ``forcing_full`` act on (q', q'', lambda), in plain symbols q0..q5
    (px, py, h, psi, alpha, beta) and u0..u5 (their rates).
    """
    q = me.dynamicsymbols("p_x p_y h psi alpha beta")
    qd = [sp.diff(v, me.dynamicsymbols._t) for v in q]
    df = sp.symbols("df1:4")
    wx, wy = sp.symbols("w_x w_y")
    f0, _, _ = _f0()
    N, L, loads, phi = _lagrangian(q, [f0 + d for d in df], (wx, wy))
    lm = me.LagrangesMethod(L, q, hol_coneqs=phi, forcelist=loads, frame=N)
    lm.form_lagranges_equations()
    qs = sp.symbols("q0:6")
    us = sp.symbols("u0:6")
    sub = dict(zip(qd, us))
    sub.update(dict(zip(q, qs)))
    return {"M": me.msubs(lm.mass_matrix_full, sub), "F": me.msubs(lm.forcing_full, sub),
            "Phi": sp.Matrix(phi).subs(sub), "qs": qs, "us": us, "df": df, "w": (wx, wy)}


@functools.lru_cache(maxsize=None)
def _nonlinear_symbolic():
    eq = _constrained_equations()
    Mf, Ff, Phi, qs, us, df, (wx, wy) = (eq[k] for k in ("M", "F", "Phi", "qs", "us", "df", "w"))
    params = (a, b, h0, m, g, rx, ry, rz)
    args = (qs, us, df, (wx, wy), params)
    return {
        "M": sp.lambdify(args, Mf, cse=True, modules="numpy"),
        "F": sp.lambdify(args, Ff, cse=True, modules="numpy"),
        "phi": sp.lambdify((qs, params), Phi, cse=True, modules="numpy"),
        "J": sp.lambdify((qs, params), Phi.jacobian(qs), cse=True, modules="numpy"),
    }


class NonlinearPlatform:
    """Numeric nonlinear dynamics from the 6-coordinate constrained Lagrangian.

    Parameters
    ----------
    params : PlatformParameters
        The platform.

    Notes
    -----
    Physical units (SI, seconds); ``accelerations`` works in the independent coordinates
    (alpha, beta, h) and solves the constraints for (px, py, psi) by Newton's method.
    """

    def __init__(self, params: PlatformParameters):
        self.params = params
        self._f = _nonlinear_symbolic()
        p = params
        self._p = (p.a, p.b, p.h0, p.m, p.g_r, p.r_x, p.r_y, p.r_z)

    def pose(self, alpha, beta, h):
        """Full pose (px, py, h, psi, alpha, beta) satisfying the constraints.

        Parameters
        ----------
        alpha, beta : float
            The rotations [rad].
        h : float
            The height [m].

        Returns
        -------
        ndarray (6,)
            The pose, its dependent coordinates solved by Newton's method.
        """
        dep = np.zeros(3)
        for _ in range(50):
            qfull = np.array([dep[0], dep[1], h, dep[2], alpha, beta])
            r = np.asarray(self._f["phi"](qfull, self._p), float).ravel()
            if np.max(np.abs(r)) < 1e-15:
                break
            J = np.asarray(self._f["J"](qfull, self._p), float)[:, [0, 1, 3]]
            dep = dep - np.linalg.solve(J, r)
        else:
            raise RuntimeError("constraint solve did not converge")
        return np.array([dep[0], dep[1], h, dep[2], alpha, beta])

    def mass_matrix(self, alpha, beta, h) -> np.ndarray:
        """The 6x6 mass matrix of the pose coordinates (px, py, h, psi, alpha, beta) at a pose.

        Parameters
        ----------
        alpha, beta : float
            The rotations [rad].
        h : float
            The height [m].

        Returns
        -------
        ndarray (6, 6)
            Symmetric positive definite.
        """
        qfull = self.pose(alpha, beta, h)
        M = np.asarray(self._f["M"](qfull, np.zeros(6), np.zeros(3), np.zeros(2), self._p), float)
        return M[6:12, 6:12]

    def accelerations(self, z, zdot, df=(0.0, 0.0, 0.0), w=(0.0, 0.0)):
        """The accelerations (alpha'', beta'', h'') in SI units for independent coordinates z = (alpha, beta, h).

        Parameters
        ----------
        z, zdot : array_like, shape (3,)
            (alpha, beta, h) [rad, rad, m] and their time derivatives [per second].
        df : array_like, shape (3,)
            Leg tension deviations from f0 [N].
        w : array_like, shape (2,)
            Wind acceleration (w_x, w_y) in units of g_r.

        Returns
        -------
        ndarray (3,)
            The independent coordinates' second derivatives [rad/s^2, rad/s^2, m/s^2].
        """
        qfull = self.pose(*z)
        J = np.asarray(self._f["J"](qfull, self._p), float)
        # dependent velocities from J qdot = 0
        ind = [4, 5, 2]
        depi = [0, 1, 3]
        qd = np.zeros(6)
        qd[ind] = zdot
        qd[depi] = -np.linalg.solve(J[:, depi], J[:, ind] @ np.asarray(zdot, float))
        M = np.asarray(self._f["M"](qfull, qd, df, w, self._p), float)
        F = np.asarray(self._f["F"](qfull, qd, df, w, self._p), float).ravel()
        sol = np.linalg.solve(M, F)
        qdd = sol[6:12]
        return qdd[ind]


def nonlinear_dynamics(params: PlatformParameters) -> NonlinearPlatform:
    """The nonlinear plant of Section II-A from the same kinematics and loads as the linear model.

    Parameters
    ----------
    params : PlatformParameters
        The platform.

    Returns
    -------
    NonlinearPlatform
        Its nonlinear equations, numerically evaluable.
    """
    return NonlinearPlatform(params)


def _nonlinear_source() -> str:
    """Python source (Numba-compilable) of the constrained 6-coordinate equations.

    ``augmented(q, u, df, w, p, M, F)`` fills the 9x9 system [M Phi_q'; Phi_q 0] [q''; lambda] = F
    and ``constraints(q, p, phi, J)`` the constraints and their Jacobian; both come from the same
    Lagrangian as :func:`linear_coefficients`, through ``sympy.cse`` and ``sympy.pycode``.
    """
    eq = _constrained_equations()
    qs, us, Phi = eq["qs"], eq["us"], eq["Phi"]
    M9 = eq["M"][6:, 6:]
    F9 = eq["F"][6:, 0]
    J = Phi.jacobian(qs)
    params = (a, b, h0, m, g, rx, ry, rz)
    pnames = [str(s) for s in params]

    def body(exprs, outs):
        repl, red = sp.cse(exprs, symbols=sp.numbered_symbols("c"))
        lines = [f"    {s} = {sp.pycode(e, fully_qualified_modules=True)}" for s, e in repl]
        lines += [f"    {o} = {sp.pycode(e, fully_qualified_modules=True)}" for o, e in zip(outs, red)]
        return lines

    head = ["    " + ", ".join(str(s) for s in qs) + " = q[0], q[1], q[2], q[3], q[4], q[5]",
            "    " + ", ".join(pnames) + " = p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7]"]
    jit = "@numba.njit(**_JIT)"
    src = ["# generated by stewart.symbolic._nonlinear_source: do not edit", f"# key {_module_key()}", "import math",
           "", "import numba", "import numpy as np", "", "from stewart._engine import *  # noqa: F403", "",
           '_JIT = dict(cache=True, error_model="numpy")', "", "", jit, "def augmented(q, u, df, w, p, M, F):"]
    src += head
    src += ["    " + ", ".join(str(s) for s in us) + " = u[0], u[1], u[2], u[3], u[4], u[5]",
            "    df1, df2, df3 = df[0], df[1], df[2]", "    w_x, w_y = w[0], w[1]"]
    outs = [f"M[{i}, {j}]" for i in range(9) for j in range(9)] + [f"F[{i}]" for i in range(9)]
    src += body(list(M9) + list(F9), outs)
    src += ["", "", jit, "def constraints(q, p, phi, J):"] + head
    outs = [f"phi[{i}]" for i in range(3)] + [f"J[{i}, {j}]" for i in range(3) for j in range(6)]
    src += body(list(Phi) + list(J), outs)
    # the kernels' own sources, compiled here against these equations: one closed-loop body

    for fn in (kernels.nonlinear_rhs, kernels.nonlinear_plant):
        src += ["", ""] + kernels.source_of(fn).rstrip().splitlines()
    # the loop with its phases substituted (specialize.inlined_closed_loop): one body, no calls that hand arrays on
    src += ["", "", inlined_closed_loop_imports(), "", "plant = nonlinear_plant", "", ""]
    src += inlined_closed_loop().splitlines()
    src += ["", "", '@numba.njit(cache=True, nogil=True, error_model="numpy")',
            "def run(S, k_start, k_stop, cfg, maps, wind, noise, rec, met, status, wk, pdata):",
            "    return closed_loop(1, S, k_start, k_stop, cfg, maps, wind, noise, rec, met, status, wk, pdata)"]
    return "\n".join(src) + "\n"


@functools.lru_cache(maxsize=None)
def _nonlinear_module():

    return load_generated(f"nonlinear_{_module_key()}", _nonlinear_source)


class CompiledPlant(NamedTuple):
    """The nonlinear plant of Section II-A, compiled (see :func:`compiled_nonlinear`).

    Attributes
    ----------
    rhs : callable
        Its right-hand side, compiled (the generated module's ``nonlinear_rhs``).
    run : callable
        The closed loop compiled against it (the generated module's one-lane loop).
    p : ndarray
        Its parameter vector."""

    #: ``rhs(x, u, w, p, work, dx)``: d x / d tau of the normalized state into ``dx``; 0, or 1 when
    #: its solve fails (:func:`stewart._engine.nonlinear_rhs`); ``work`` (3,) is the warm start of
    #: (px, py, psi), updated in place.
    rhs: object
    #: ``run(...)``: :func:`stewart._engine.loop.closed_loop` with this plant (what
    #: :func:`stewart.simulation.simulate_nonlinear` calls).
    run: object
    #: The parameter vector (a, b, h0, m, g_r, r_x, r_y, r_z) both take.
    p: np.ndarray


def compiled_nonlinear(params: PlatformParameters) -> CompiledPlant:
    """The nonlinear plant of Section II-A as compiled code in normalized units.

    x is the normalized state (alpha, alpha', beta, beta', (h - h0)/h0, h'/h0), u the normalized
    leg inputs (df_i = f0 u_i), w = (w_x, w_y). The equations are generated from the same
    Lagrangian as :func:`linear_coefficients` into ``build/cache/nonlinear_<hash>.py``, whose hash
    covers this file, :mod:`stewart._engine` (the closed loop it is compiled into) and the SymPy
    version: Numba's cache of that file can never be stale.

    Parameters
    ----------
    params : PlatformParameters
        The platform.

    Returns
    -------
    CompiledPlant
        Compiled once per platform, module and SymPy version (cached).
    """
    mod = _nonlinear_module()
    pr = params
    p = np.array([pr.a, pr.b, pr.h0, pr.m, pr.g_r, pr.r_x, pr.r_y, pr.r_z], dtype=float)
    return CompiledPlant(rhs=mod.nonlinear_rhs, run=mod.run, p=p)
