"""Section V against independent truths: the Gramian integral, finite differences, the worst-case
identity by ODE integration, hand closed forms, and the printed numbers."""
import numpy as np
import pytest
from scipy import integrate, linalg

from stewart import control as c
from stewart import model

P31 = model.paper_model()
F2 = model.formula_model()
KP = c.paper_gains()


def test_P_equals_integrated_gramian():
    A1 = P31.A + P31.B @ KP
    G = np.diag([1.0, 2.0, 0.5, 1.0, 3.0, 1.0])
    gram, err = integrate.quad_vec(lambda t: linalg.expm(A1.T * t) @ G @ linalg.expm(A1 * t), 0, 120,
                                   epsabs=1e-11, epsrel=1e-11)
    np.testing.assert_allclose(c.lyapunov_P(A1, G), gram, rtol=1e-8, atol=1e-9)


def test_P_of_one_channel_in_closed_form():
    # A1 = [[0, 1], [a, cc]]: A1'P + P A1 = -I solved by hand
    a, cc = -0.25, -1.12
    p2 = -1 / (2 * a)
    p3 = (-0.5 - p2) / cc
    p1 = -a * p3 - cc * p2
    np.testing.assert_allclose(c.lyapunov_P(np.array([[0, 1], [a, cc]]), np.eye(2)), [[p1, p2], [p2, p3]], rtol=1e-12)


@pytest.mark.parametrize("structure", ["printed", "Q_tilde"])
def test_gradient_matches_finite_differences(structure):
    rng = np.random.default_rng(3)
    mdl = P31 if structure == "printed" else F2
    E = c.structure_matrix(structure)
    for _ in range(3):
        while True:
            th = rng.uniform(-4, 4, E.shape[0])
            K = c.gains_from_theta(structure, th)
            if np.linalg.eigvals(mdl.A + mdl.B @ K).real.max() < -0.05:
                break
        nu, grad, gap = c.nu_max_gradient(mdl, K)
        assert gap > 1e-3
        h = 1e-6
        for i in range(3):
            for j in (1, 3, 5):
                Kp, Km = K.copy(), K.copy()
                Kp[i, j] += h
                Km[i, j] -= h
                fd = (c.nu_max(mdl, Kp) - c.nu_max(mdl, Km)) / (2 * h)
                assert grad[i, j] == pytest.approx(fd, rel=1e-5, abs=1e-7)


def test_costliest_initial_condition_identity():
    wc = c.check_worst_case(P31, KP, mu=2.0)
    assert wc.integral == pytest.approx(wc.predicted, rel=1e-8)
    assert wc.tail_bound < 1e-12 * wc.predicted
    assert np.linalg.norm(wc.x0) == pytest.approx(2.0)
    assert all(v < wc.predicted for v in wc.random_starts)
    assert wc.predicted == pytest.approx(4.0 * c.nu_max(P31, KP))
    assert list(wc.as_dict()) == ["integral", "predicted", "tail_bound", "T", "x0", "random_starts"]


@pytest.mark.parametrize("k0", [0.0, 0.2])
def test_optimum_respects_margin_and_beats_printed(k0):
    r = c.optimize_gains(P31, "printed", k0=k0, seed=0, n_starts=4)
    assert r.eigenvalues.real.max() <= -k0 + 1e-9
    assert r.nu_max <= c.nu_max(P31, KP) + 1e-12
    if k0 == 0.0:
        # smooth optimum: stationary, top eigenvalue simple; set by the heave channel alone, whose
        # one-channel optimum is found here by a scalar scan written out independently
        assert r.top_gap > 1e-3 and r.gradient_norm < 1e-5
        ks = np.linspace(2.5, 4.5, 20001)
        vals = []
        for k in ks:
            a, cc = -0.25, -0.3333 * k
            p2 = -1 / (2 * a); p3 = (-0.5 - p2) / cc; p1 = -a * p3 - cc * p2
            vals.append(np.linalg.eigvalsh([[p1, p2], [p2, p3]])[-1])
        assert r.nu_max == pytest.approx(min(vals), rel=1e-7)
        assert r.theta[4] == pytest.approx(ks[int(np.argmin(vals))], abs=2e-4)


def test_optimal_set_is_not_a_point():
    r = c.optimize_gains(P31, "printed", seed=0, n_starts=3)
    rng = {d["name"]: d for d in c.optimal_ranges(P31, r)}
    assert rng["k_u01_x2"]["high"] - rng["k_u01_x2"]["low"] > 1.0
    assert rng["k_u03_x6"]["high"] - rng["k_u03_x6"]["low"] < 0.1
    # moving within the interval leaves nu_max unchanged to the requested 1e-6
    th = r.theta.copy()
    th[0] = 0.5 * (rng["k_u01_x2"]["low"] + rng["k_u01_x2"]["high"])
    assert c.nu_max(P31, c.gains_from_theta("printed", th)) <= r.nu_max * (1 + 1e-6)


def test_virtual_inputs_and_Q_tilde_membership():
    # B of eq. (2) is eq. (31)'s B times T, to eq. (31)'s rounding
    np.testing.assert_allclose(F2.channel_input(), P31.channel_input() @ c.VIRTUAL_INPUTS, atol=2e-4)
    assert not c.in_Q_tilde(KP, atol=1e-3).member
    legs = np.linalg.solve(c.VIRTUAL_INPUTS, KP)
    assert c.in_Q_tilde(legs, atol=1e-3).member
    # the same closed loop on eq. (2) with the leg gains (up to a2 and the rounding of B)
    np.testing.assert_allclose((F2.B @ legs)[1::2], (P31.B @ KP)[1::2], atol=2e-3)


def test_printed_gains_reconstruction():
    pc = c.per_channel_gains(P31)
    recon = c.q_tilde_virtual_gains(pc[0], c.channel_optimum(-0.3433, -0.2497), pc[2])
    for (i, j) in ((0, 1), (1, 3), (2, 1), (2, 3), (2, 5)):
        assert recon[i, j] == pytest.approx(KP[i, j], rel=5e-3)
    # and with eq. (31)'s own b2 the beta gain is not reproduced
    assert abs(pc[1] - 4.6767) > 0.5


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: c.nu_max(P31, KP, k0=-0.1), "k0 must be"),
        (lambda: c.nu_max(P31, KP, k0=0.5), "K is not in Q"),
        (lambda: c.nu_max(P31, np.zeros((3, 6))), "K is not in Q"),
        (lambda: c.nu_max(P31, np.zeros((3, 5))), r"K must have shape \(3, 6\), got shape \(3, 5\)"),
        (lambda: c.cost(P31, KP, mu=0.0), "mu must be"),
        (lambda: c.nu_max(P31, KP, G=np.triu(np.ones((6, 6)))), "G must be symmetric"),
        (lambda: c.nu_max(P31, KP, G=-np.eye(6)), "positive semi-definite"),
        (lambda: c.optimize_gains(P31, "diagonal"), "structure must be one of"),
        (lambda: c.optimize_gains(P31, "printed", k0=-1.0), "k0 must be"),
        (lambda: c.optimize_gains(P31, "printed", mu=-1.0), "mu must be"),
    ],
)
def test_bad_input(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_bad_types_and_the_old_positional_k0():
    with pytest.raises(TypeError, match="mu must be a real number, got str"):
        c.cost(P31, KP, mu="1")
    with pytest.raises(TypeError, match="seed must be an integer, got float"):
        c.optimize_gains(P31, "printed", seed=0.5)
    with pytest.raises(TypeError, match="positional"):  # k0 and seed by keyword only, as nu_max takes k0
        c.optimize_gains(P31, "printed", 0.0, 0, n_starts=2)


def test_named_results_still_unpack():
    nu, grad, gap = c.nu_max_gradient(P31, KP)
    r = c.nu_max_gradient(P31, KP)
    assert (r.nu_max, r.gap) == (nu, gap) and r.gradient.shape == (3, 6)
    theta, member, resid = c.theta_from_gains("printed", KP)
    assert c.theta_from_gains("printed", KP).member is member is True and resid < 1e-12
