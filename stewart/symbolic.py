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

Three routes from the same kinematics and loads:

* :func:`linear_coefficients` eliminates the dependent coordinates by a second-order series
  (exact for the linear model and for the bilinear wind terms), forms Lagrange's equations in
  (alpha, beta, h) and linearizes symbolically: closed-form a_i, b_i, g_i;
* :func:`nonlinear_dynamics` keeps all six coordinates with the constraints as ``hol_coneqs``
  (Lagrange multipliers) and returns a numeric right-hand side; it never uses the series, so a
  finite-difference Jacobian of it is an independent check of the linearization;
* :func:`compiled_nonlinear`, the plant the simulations step, solves the constraints in closed form
  (:func:`dependent_coordinates`: (px, py, psi) are functions of (alpha, beta)) and projects the free
  body's equations onto them, three equations in the minimal coordinates (alpha, beta, h), generated
  into compiled code; the multipliers' route checks it (tests/unit/test_nonlinear.py).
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
from sympy.printing.precedence import precedence
from sympy.printing.pycode import PythonCodePrinter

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
    "ALPHA",
    "BETA",
    "dependent_coordinates",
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
            head, _, text = f.read_text().partition("\n")
            if head == f"{_CHECKSUM}{hashlib.sha256(text.encode()).hexdigest()}":
                ns: dict = {}
                exec("from sympy import *", ns)
                return eval(text, ns)  # our own srepr, as written, checked by its sha256
            # edited by hand, damaged, or written by an older version without a checksum: never used as it is
            print(f"{f} does not match its checksum: deriving again", file=sys.stderr)
        text = sp.srepr(out := derive_linear())
        # whole or not at all, also where two unlocked processes write it; the first line is the rest's sha256
        paths.atomic_write(f, f"{_CHECKSUM}{hashlib.sha256(text.encode()).hexdigest()}\n{text}")
        return out


#: The first line of the cached derivation: the sha256 of the rest, which it must match to be used.
_CHECKSUM = "# sha256: "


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


#: The minimal coordinates' symbols: the rotations, and the arguments of the generated ``mechanism``.
ALPHA, BETA = sp.symbols("alpha beta", real=True)
_SA, _CA, _SB, _CB = sp.symbols("sa ca sb cb", real=True)
_H, _RATES = sp.Symbol("h", positive=True), sp.symbols("dalpha dbeta dh", real=True)


def dependent_coordinates():
    """The dependent pose coordinates (px, py, psi) in closed form: functions of (alpha, beta) alone.

    Vertex B_i = r0 + R_b R (cos theta_i, sin theta_i, 0) (R = Rz(psi) Ry(alpha) Rx(beta)) stays in the
    vertical plane through A_0 and A_i, n_i . B_i = 0 with n_i = (-sin theta_i, cos theta_i, 0); the
    height h does not enter. Summed over the three legs (sum n_i = 0, sum e_i n_i' = (3/2) [[0, 1],
    [-1, 0]] in the plane) the constraints say R_21 = R_12: the yaw closure
    tan psi = sin(alpha) sin(beta) / (cos(alpha) + cos(beta)). Then they are linear in (px, py), and
    sum n_i n_i' = (3/2) I gives p = -(2/3) R_b sum_i n_i (n_i . R e_i). (alpha, beta, h) are
    therefore minimal coordinates, as the paper takes them, and no Newton solve is needed.

    Returns
    -------
    dict
        ``p_x``, ``p_y``, ``psi``: SymPy expressions in :data:`ALPHA`, :data:`BETA` and the side ``b``.
    """
    ca, cb, sa, sb = sp.cos(ALPHA), sp.cos(BETA), sp.sin(ALPHA), sp.sin(BETA)
    rest = 1 + ca * cb  # the centre's drift, simplified from -(2/3) R_b sum_i n_i (n_i . R e_i)
    return {"p_x": sp.sqrt(3) * b * (2 * ca**2 - ca**2 * cb**2 - 1) / (6 * rest),
            "p_y": -sp.sqrt(3) * b * sa * ca * sb / (3 * rest),
            "psi": sp.atan2(sa * sb, ca + cb)}


@functools.lru_cache(maxsize=None)
def _free_body_equations():
    """Lagrange's equations of the platform as a free rigid body in its six pose coordinates: M6 q'' = F6.

    The loads (gravity, wind, leg tensions) of :func:`_lagrangian`, no constraint; in plain symbols q0..q5
    (px, py, h, psi, alpha, beta) and u0..u5 (their rates).
    """
    q = me.dynamicsymbols("p_x p_y h psi alpha beta")
    qd = [sp.diff(v, me.dynamicsymbols._t) for v in q]
    df = sp.symbols("df1:4")
    f0, _, _ = _f0()
    N, L, loads, _ = _lagrangian(q, [f0 + d for d in df], sp.symbols("w_x w_y"))
    lm = me.LagrangesMethod(L, q, forcelist=loads, frame=N)
    lm.form_lagranges_equations()
    sub = dict(zip(qd, sp.symbols("u0:6")))
    sub.update(dict(zip(q, sp.symbols("q0:6"))))
    return me.msubs(lm.mass_matrix, sub), me.msubs(lm.forcing, sub)


def _minimal_equations():
    """The reduced equations in (alpha, beta, h): (J' M6 J) q'' = J' (F6 - M6 J' q') with q6 = phi(q), J = d phi/d q.

    J spans the constraints' tangent space, so the constraint forces drop out of the projection: the
    same motion as the multipliers' 9x9 system (tests/unit/test_nonlinear.py compares them), in three
    equations. The sines and cosines of alpha and beta are the symbols ``sa``, ``ca``, ``sb``, ``cb``
    (the compiled plant takes them once per step), and psi's through the yaw closure.

    Returns
    -------
    list
        The upper triangle of J' M6 J (M00, M01, M02, M11, M12, M22), then J' (F6 - M6 J' q').
    """
    M6, F6 = _free_body_equations()
    qs, us = sp.symbols("q0:6"), sp.symbols("u0:6")
    dep = dependent_coordinates()
    q = (ALPHA, BETA, _H)
    phi = sp.Matrix([dep["p_x"], dep["p_y"], _H, dep["psi"], ALPHA, BETA])
    rates = sp.Matrix(_RATES)
    J = phi.jacobian(q)
    Jd_qd = (J * rates).jacobian(q) * rates
    trig = {sp.sin(ALPHA): _SA, sp.cos(ALPHA): _CA, sp.sin(BETA): _SB, sp.cos(BETA): _CB}
    r = sp.sqrt(_SA**2 * _SB**2 + (_CA + _CB) ** 2)  # sin psi, cos psi from the yaw closure
    pose = {qs[0]: dep["p_x"].xreplace(trig), qs[1]: dep["p_y"].xreplace(trig), qs[2]: _H,
            sp.sin(qs[3]): _SA * _SB / r, sp.cos(qs[3]): (_CA + _CB) / r, qs[4]: ALPHA, qs[5]: BETA}
    J, Jd_qd = J.xreplace(trig), Jd_qd.xreplace(trig)
    vel = dict(zip(us, J * rates))
    M, F = (E.xreplace(pose).xreplace(trig).xreplace(vel) for E in (M6, F6))
    Mr, Fr = J.T * M * J, J.T * (F - M * Jd_qd)
    return [Mr[0, 0], Mr[0, 1], Mr[0, 2], Mr[1, 1], Mr[1, 2], Mr[2, 2], *Fr]


class _VectorPrinter(PythonCodePrinter):
    """SymPy's Python printer for a loop body that must vectorize over the lanes.

    An integer power is written as its product (``x**-2`` would compile to a test for 0 and a
    ``ZeroDivisionError``, which stops a loop from vectorizing), a half-integer one through
    :func:`stewart._engine.sqrt` (``math.sqrt`` may set ``errno``, which does the same). A function the
    engine has no vectorizable lowering of is refused, by name, not printed.
    """

    def _print_Pow(self, expr, rational=False):
        base, e = expr.base, expr.exp
        b = self.parenthesize(base, precedence(expr))
        # a product in parentheses: SymPy prints a/x**2 by printing x**2 after "/", which a bare x*x would break
        if e.is_Integer and 0 < abs(int(e)) <= 8:
            prod = "*".join([b] * abs(int(e)))
        elif e.is_Rational and e.q == 2 and abs(e.p) <= 7:
            prod = "*".join([f"sqrt({self._print(base)})"] + [b] * (abs(e.p) // 2))
        else:
            raise ValueError(f"the mechanism's code printer has no vectorizable form of the power {expr}")
        return f"({prod})" if e > 0 else f"(1.0/({prod}))"

    def _print_Function(self, expr):
        raise ValueError(f"the mechanism's code printer has no vectorizable form of {expr.func.__name__}() in {expr}")

    _print_Atan2 = _print_sin = _print_cos = _print_tan = _print_exp = _print_log = _print_Function


def _nonlinear_source() -> str:
    """Python source (Numba-compilable) of the mechanism's reduced equations and the closed loop on it.

    ``mechanism(sa, ca, sb, cb, h, dalpha, dbeta, dh, df1, df2, df3, w_x, w_y, a, b, h_0, m, g_r, r_x,
    r_y, r_z)`` returns the upper triangle of the reduced mass matrix and the reduced forcing
    (:func:`_minimal_equations`), through ``sympy.cse`` and ``sympy.pycode``; the engine's
    ``mechanism_rhs``, ``nonlinear_rhs`` and ``nonlinear_plant`` are compiled against it, and the
    closed loop with its phases substituted against ``nonlinear_plant``: ``run`` (one lane) and
    ``run_lanes`` (:data:`stewart._engine.NONLINEAR_LANES` lanes).
    """
    params = (a, b, h0, m, g, rx, ry, rz)
    args = (_SA, _CA, _SB, _CB, _H, *_RATES, *sp.symbols("df1:4"), *sp.symbols("w_x w_y"), *params)
    repl, red = sp.cse(_minimal_equations(), symbols=sp.numbered_symbols("c"))
    jit = "@numba.njit(inline=\"always\", **_JIT)"
    src = ["# generated by stewart.symbolic._nonlinear_source: do not edit", f"# key {_module_key()}", "import math",
           "", "import numba", "import numpy as np", "", "from stewart._engine import *  # noqa: F403", "",
           '_JIT = dict(cache=True, error_model="numpy")', "", "", jit,
           f"def mechanism({', '.join(str(s) for s in args)}):",
           '    """(J\' M6 J) q\'\' = J\' (F6 - M6 J\' q\'): the reduced mass matrix\'s upper triangle and forcing."""']
    printer = _VectorPrinter()
    src += [f"    {s} = {printer.doprint(e)}" for s, e in repl]
    src += ["    return (" + ", ".join(printer.doprint(e) for e in red) + ")"]
    for fn in (kernels.mechanism_rhs, kernels.nonlinear_rhs, kernels.nonlinear_plant):
        src += ["", ""] + kernels.source_of(fn).rstrip().splitlines()
    # the loop with its phases substituted (specialize.inlined_closed_loop): one body, no calls that hand arrays on
    src += ["", "", inlined_closed_loop_imports(), "", "plant = nonlinear_plant", "", ""]
    src += inlined_closed_loop().splitlines()
    entry = ['', '', '@numba.njit(cache=True, nogil=True, error_model="numpy")',
             "def {name}(S, k_start, k_stop, cfg, maps, wind, noise, rec, met, status, wk, pdata):",
             "    return closed_loop({lanes}, S, k_start, k_stop, cfg, maps, wind, noise, rec, met, status, wk, pdata)"]
    src += [e.format(name="run", lanes=1) for e in entry] + [e.format(name="run_lanes", lanes="NONLINEAR_LANES")
                                                             for e in entry]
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
        The closed loop compiled against it, one lane (what :func:`stewart.simulation.simulate_nonlinear` calls).
    run_lanes : callable
        The same loop for :data:`stewart._engine.NONLINEAR_LANES` lanes (what an ensemble's blocks call).
    p : ndarray
        Its data vector (:func:`stewart._engine.plant_data`)."""

    #: ``rhs(x, u, w, p, dx)``: d x / d tau of the normalized state into ``dx``; 0, or 1 where the result is
    #: not finite (:func:`stewart._engine.nonlinear_rhs`).
    rhs: object
    #: ``run(...)``: :func:`stewart._engine.loop.closed_loop` with this plant, one lane.
    run: object
    #: ``run_lanes(...)``: the same, :data:`stewart._engine.NONLINEAR_LANES` lanes.
    run_lanes: object
    #: The data vector (a, b, h0, m, g_r, r_x, r_y, r_z, tilt_max, u_min) all three take.
    p: np.ndarray


def compiled_nonlinear(params: PlatformParameters, tilt_max: float = np.pi / 2, u_min: float = -1.0) -> CompiledPlant:
    """The nonlinear plant of Section II-A as compiled code in normalized units.

    x is the normalized state (alpha, alpha', beta, beta', (h - h0)/h0, h'/h0), u the normalized
    leg inputs (df_i = f0 u_i), w = (w_x, w_y). The reduced equations in the minimal coordinates
    (alpha, beta, h) are generated from the same Lagrangian as :func:`linear_coefficients` into
    ``build/cache/nonlinear_<hash>.py``, whose hash covers this file, :mod:`stewart._engine` (the
    closed loop it is compiled into) and the SymPy version: Numba's cache of that file can never be stale.

    Parameters
    ----------
    params : PlatformParameters
        The platform.
    tilt_max : float
        The largest tilt the physical record allows [rad] (:func:`stewart._engine.physical_slack`).
    u_min : float
        The least normalized leg input it allows (< 0; ``-inf``: no force limit).

    Returns
    -------
    CompiledPlant
        Compiled once per module and SymPy version (cached).
    """
    mod = _nonlinear_module()
    return CompiledPlant(rhs=mod.nonlinear_rhs, run=mod.run, run_lanes=mod.run_lanes,
                         p=kernels.plant_data(params, tilt_max, u_min))
