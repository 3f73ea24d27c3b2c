"""The derivation checked against independent truths: statics, hand closed forms, finite
differences of the nonlinear constrained equations, symmetry, and the printed eq. (31)."""
import math

import numpy as np
import pytest
import sympy as sp

from stewart import model, symbolic
from stewart.parameters import PlatformParameters

PAPER = PlatformParameters.paper()
OTHER = PlatformParameters(a=0.7, b=0.25, h0=0.3, m=5.0, r_x=0.09, r_y=0.06)


@pytest.fixture(scope="module")
def lin():
    return symbolic.linear_coefficients()


def test_static_equilibrium_of_leg_tensions(lin):
    # symbolic: generalized forces vanish at the equilibrium with f0 = m g / (3 sin g0)
    assert all(sp.simplify(e) == 0 for e in lin["residual"])
    # numeric, from the independent nonlinear constrained model, for two geometries
    for p in (PAPER, OTHER):
        acc = symbolic.nonlinear_dynamics(p).accelerations([0, 0, p.h0], [0, 0, 0])
        np.testing.assert_allclose(acc, 0, atol=1e-10)
        # one leg 1 % stronger lifts the platform: heave acceleration upward (negative z)
        acc = symbolic.nonlinear_dynamics(p).accelerations([0, 0, p.h0], [0, 0, 0], df=[0.01 * p.leg_tension] * 3)
        assert acc[2] == pytest.approx(-0.01 * p.g_r, rel=1e-9)


def test_heave_and_tilt_closed_forms_by_hand():
    # hand derivation: constant-tension strings give heave stiffness g cos^2 g0 / h0 (a3 = -cos^2 g0);
    # tilt stiffness -(b^2 cos^2 g0 + b(a-b)) / (6 r^2) on both axes
    for p in (PAPER, OTHER):
        d = model.derived_model(p)
        c2 = math.cos(p.gamma0_rad) ** 2
        assert d.A[5, 4] == pytest.approx(-c2, rel=1e-12)
        assert d.A[1, 0] == pytest.approx(-(p.b**2 * c2 + p.b * (p.a - p.b)) / (6 * p.r_y**2), rel=1e-12)
        assert d.A[3, 2] == pytest.approx(-(p.b**2 * c2 + p.b * (p.a - p.b)) / (6 * p.r_x**2), rel=1e-12)
        np.testing.assert_allclose(d.B[5], [-1 / 3] * 3, rtol=1e-12)
        # inputs: moments of vertical leg-force components; the heave input sums to -1 per unit u
        assert d.B[1].sum() == pytest.approx(0, abs=1e-12) and d.B[3].sum() == pytest.approx(0, abs=1e-12)


def test_tilt_is_isotropic_when_inertia_is(lin):
    p = PlatformParameters(a=0.5, b=0.3, h0=0.2, r_x=0.07, r_y=0.07)
    d = model.derived_model(p)
    assert d.A[1, 0] == pytest.approx(d.A[3, 2], rel=1e-12)
    # input authority on each tilt axis: sum of squares equal (3-fold symmetry)
    assert np.sum(d.B[1] ** 2) == pytest.approx(np.sum(d.B[3] ** 2), rel=1e-12)


@pytest.mark.parametrize("p", [PAPER, OTHER], ids=["paper", "other"])
def test_linearization_matches_finite_differences_of_nonlinear_model(p):
    r = model.linearization_check(p, step=1e-6)
    scale = np.max(np.abs(model.derived_model(p).A))
    assert r["max_abs_diff_K"] < 1e-6 * scale
    assert r["max_abs_diff_B"] < 1e-6 * scale
    assert r["max_abs_diff_Gwx"] < 1e-6 * scale
    assert r["max_abs_diff_Gw"] < 1e-9


def test_nonlinear_residual_shrinks_quadratically():
    # the linear model's error on the nonlinear accelerations is second order in the deviation
    p = PAPER
    nl = symbolic.nonlinear_dynamics(p)
    d = model.derived_model(p)
    S = np.diag([1, 1, 1 / p.h0])
    errs = []
    for eps in (1e-2, 5e-3, 2.5e-3):
        xpos = eps * np.array([1.0, -0.7, 0.5])
        acc = p.h0 / p.g_r * S @ nl.accelerations(np.array([0, 0, p.h0]) + np.linalg.solve(S, xpos), [0, 0, 0])
        errs.append(np.max(np.abs(acc - d.A[1::2, ::2] @ xpos)))
    slopes = np.diff(np.log(errs)) / np.diff(np.log([1e-2, 5e-3, 2.5e-3]))
    assert np.all(np.abs(slopes - 2) < 0.2)


def test_mass_matrix_symmetric_positive_definite():
    nl = symbolic.nonlinear_dynamics(PAPER)
    for pose in [(0.0, 0.0, 0.2), (0.1, -0.05, 0.21), (-0.2, 0.15, 0.18)]:
        M = nl.mass_matrix(*pose)
        np.testing.assert_allclose(M, M.T, atol=1e-14)
        assert np.all(np.linalg.eigvalsh(M) > 0)


def test_constraints_hold_on_solved_pose():
    nl = symbolic.nonlinear_dynamics(PAPER)
    q = nl.pose(0.2, -0.1, 0.19)
    res = np.asarray(nl._f["phi"](q, nl._p), float)
    assert np.max(np.abs(res)) < 1e-14
    # dependent coordinates are second order: halving the tilt quarters them
    q2 = nl.pose(0.1, -0.05, 0.19)
    np.testing.assert_allclose(q2[[0, 1, 3]] / q[[0, 1, 3]], 0.25, rtol=0.05)


def test_paper_model_is_eq31_as_printed():
    P = model.paper_model()
    expected_A = np.zeros((6, 6))
    for i, a in enumerate([-1.875, -0.3433, -0.25]):
        expected_A[2 * i, 2 * i + 1] = 1
        expected_A[2 * i + 1, 2 * i] = a
    np.testing.assert_array_equal(P.A, expected_A)
    np.testing.assert_array_equal(P.B[1::2], np.diag([-3.464, -0.2105, -0.3333]))
    x = np.array([0.15, -0.4, 0.2, 0.5, 0.35, 0.55])
    w = np.array([0.3, 0.6])
    g = P.perturbation(w, x)
    np.testing.assert_allclose(g, [0, 5.196 * 0.3 * 0.15, 0, 0.576 * 0.6 * 0.35 - 0.842 * 0.6, 0, -0.6 * 0.2])
    np.testing.assert_array_equal(P.C, [[1, 0, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0], [0, 0, 0, 0, 1, 0]])


def test_formula_model_with_inferred_radii_hits_printed_numbers():
    F = model.formula_model(PAPER)
    assert F.A[1, 0] == pytest.approx(-1.875, abs=5e-4)
    assert F.B[1, 2] == pytest.approx(3.464, abs=5e-4)  # = 2 b1, the u3 entry of the alpha row
    assert F.B[3, 0] == pytest.approx(0.2105, abs=5e-5)
    assert F.Gwx[0, 1, 0] == pytest.approx(5.196, abs=5e-4)
    assert F.Gwx[1, 3, 4] == pytest.approx(0.576, abs=5e-4)
    assert F.Gw[3, 1] == pytest.approx(-0.842, abs=5e-4)
    # and the one it cannot: the printed a2
    assert abs(F.A[3, 2] - (-0.3433)) > 0.05


def test_symbolic_comparison_flags_known_agreements(lin):
    rows = {r["name"]: r for r in symbolic.compare_with_printed()}
    assert rows["a3"]["agrees"] and rows["b1"]["agrees"] and rows["b3"]["agrees"]
    assert not rows["a1"]["agrees"] and not rows["a2"]["agrees"]
    h0, rx = symbolic.SYMBOLS["h0"], symbolic.SYMBOLS["r_x"]
    assert sp.simplify(rows["a2"]["ratio"] - (1 + h0**2 / rx**2)) == 0


def test_linear_model_validates_shapes():
    P = model.paper_model()
    with pytest.raises(ValueError, match="A must have shape"):
        model.LinearModel("bad", np.zeros((5, 5)), P.B, P.C, P.Gw, P.Gwx)
    with pytest.raises(ValueError, match="B must be finite"):
        model.LinearModel("bad", P.A, np.full((6, 3), np.nan), P.C, P.Gw, P.Gwx)
