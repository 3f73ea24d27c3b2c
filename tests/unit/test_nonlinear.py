"""The compiled nonlinear plant against the lambdified constrained model, and the nonlinear loop."""
import numpy as np
import pytest

from stewart import model, simulation as sim, symbolic
from stewart.ensemble import SMALL_NONLINEAR_BLOCK
from stewart.control import optimize_gains
from stewart.parameters import PlatformParameters

P = PlatformParameters.paper()


@pytest.fixture(scope="module")
def K():
    return optimize_gains(model.derived_model(P), "Q_tilde", seed=0, n_starts=2).K


def test_compiled_plant_equals_constrained_lagrangian():
    """The minimal coordinates' three equations against the multipliers' 9x9 system, far from equilibrium too."""
    plant = symbolic.compiled_nonlinear(P)
    ref = symbolic.nonlinear_dynamics(P)
    s = np.sqrt(P.g_r / P.h0)
    rng = np.random.default_rng(2)
    for scale in (0.2, 0.8):  # near the equilibrium, and tilts of up to 46 degrees
        for _ in range(6):
            x = rng.uniform(-scale, scale, 6)
            u = rng.uniform(-0.5, 0.5, 3)
            w = rng.uniform(-0.5, 0.5, 2)
            dx = np.empty(6)
            assert plant.rhs(x, u, w, plant.p, dx) == 0
            acc = ref.accelerations([x[0], x[2], P.h0 * (1 + x[4])], [x[1] * s, x[3] * s, x[5] * P.h0 * s],
                                    df=P.leg_tension * u, w=w)
            want = [acc[0] / s**2, acc[1] / s**2, acc[2] / (P.h0 * s**2)]
            np.testing.assert_allclose(dx[1::2], want, rtol=1e-11, atol=1e-12 * np.max(np.abs(want)))
            np.testing.assert_allclose(dx[0::2], x[1::2])


def test_the_closed_forms_of_the_dependent_coordinates_solve_the_constraints():
    import sympy as sp

    dep = symbolic.dependent_coordinates()
    f = sp.lambdify((symbolic.ALPHA, symbolic.BETA, symbolic.SYMBOLS["b"]), [dep["p_x"], dep["p_y"], dep["psi"]])
    ref = symbolic.nonlinear_dynamics(P)
    for alpha, beta in ((0.1, 0.2), (0.5, -0.3), (1.0, 0.8), (-1.3, 1.1)):
        pose = ref.pose(alpha, beta, P.h0)  # Newton on the three constraints
        np.testing.assert_allclose(f(alpha, beta, P.b), pose[[0, 1, 3]], rtol=1e-12, atol=1e-15)
    # near the equilibrium: psi = alpha beta / 2 + O(3), the centre's drift of second order
    a, b_ = 1e-3, 2e-3
    assert f(a, b_, P.b)[2] == pytest.approx(a * b_ / 2, rel=1e-5)


def test_each_lane_of_a_nonlinear_ensemble_is_the_one_run_of_simulate_nonlinear(K):
    from stewart.ensemble import sample_ball, simulate_ensemble

    D = model.derived_model(P)
    x0s = sample_ball(1.3, 70, seed=5)  # more than a block of lanes: a full block and a part, some diverge
    res = simulate_ensemble(D, x0s, T=6.0, dt=2e-4, K=K, plant="nonlinear")
    assert 0 < res.diverged.sum() < len(x0s)
    for i in (0, 13, 64, 69, *np.flatnonzero(res.diverged)[:2]):
        try:
            tr = sim.simulate_nonlinear(D, T=6.0, dt=2e-4, x0=x0s[i], K=K, record_every=1000)
        except sim.SimulationDiverged as exc:
            assert res.diverged[i] and exc.t == pytest.approx(res.t_diverged[i], abs=1e-12)
            continue
        assert not res.diverged[i]
        np.testing.assert_allclose(res.x_final[i], tr.x[-1], rtol=0, atol=1e-12)


def test_the_physical_record_is_the_least_slack_over_the_recorded_steps(K):
    """The engine's running minimum against the slack computed afterwards from every recorded step."""
    from stewart.ensemble import simulate_ensemble

    D = model.derived_model(P)
    # one run that breaks no limit, then one that breaks each of them first: the tilt, a leg force, a vertex
    x0s = np.array([0.3 * np.asarray(sim.X0_PAPER), [1.45, 0, 0, 0, 0, 0], [-0.972, -0.215, -0.636, 0.79, 0.052, -0.386],
                    [0.569, -0.693, 0.591, -0.013, -0.808, -0.203]])
    # enough runs for a block of lanes (a few go one lane at a time): the vectorized plant's record is checked
    x0s = np.vstack([x0s, np.tile(x0s[:1], (max(0, SMALL_NONLINEAR_BLOCK + 1 - len(x0s)), 1))])
    res = simulate_ensemble(D, x0s, T=3.0, dt=2e-4, K=K, plant="nonlinear", record_every=1)
    x, u = res.records["x"], res.records["u"]
    r_b = P.b / np.sqrt(3)
    alpha, beta, h = x[..., 0], x[..., 2], P.h0 * (1 + x[..., 4])
    th = np.array([2 * np.pi / 3, 4 * np.pi / 3, 0.0])
    z = h[..., None] + r_b * (-np.sin(alpha)[..., None] * np.cos(th) + (np.cos(alpha) * np.sin(beta))[..., None] * np.sin(th))
    limits = np.stack([1 - np.maximum(np.abs(alpha), np.abs(beta)) / (np.pi / 2), z.min(axis=-1) / P.h0,
                       1 + u.min(axis=-1)])
    slack = limits.min(axis=0)
    alive = ~res.diverged
    assert alive.all() and res.physical_limit[:4] == ["", "tilt", "force", "vertex"]
    np.testing.assert_allclose(res.physical_slack[alive], np.nanmin(slack[alive], axis=1), rtol=1e-12)
    broke = slack <= 0
    first = np.where(broke.any(axis=1), broke.argmax(axis=1) * 2e-4, np.nan)
    np.testing.assert_allclose(res.t_physical[alive], first[alive], rtol=1e-12)
    for i in range(1, 4):  # the limit nearest at that step
        k = int(round(first[i] / 2e-4))
        assert ("tilt", "vertex", "force")[int(limits[:, i, k].argmin())] == res.physical_limit[i]


def test_nonlinear_loop_approaches_the_linear_one_near_equilibrium(K):
    D = model.derived_model(P)
    gaps = []
    for scale in (0.01, 0.02, 0.04):
        x0 = scale * np.asarray(sim.X0_PAPER)
        a = sim.simulate_nonlinear(D, T=6.0, dt=2e-4, x0=x0, K=K)
        b = sim.simulate(D, T=6.0, dt=2e-4, x0=x0, K=K)
        gaps.append(np.abs(a.x - b.x).max() / scale)  # relative to the deviation itself
        # the third-order observer identifies the lumped perturbation (nonlinearity + wind)
        late = a.t > 4
        assert np.abs(a.g[late] - a.estimates["third"].z[late]).max() < 5e-3
    # the relative gap vanishes as the deviation does
    assert gaps[0] < gaps[1] < gaps[2]
    assert gaps[0] < 0.05


def test_nonlinear_needs_gains_and_reports_divergence(K):
    with pytest.raises(ValueError, match="K must be given"):
        sim.simulate_nonlinear(params=P, T=1.0, dt=1e-3)
    with pytest.raises(ValueError, match=r"x0 must have shape \(6,\)"):
        sim.simulate_nonlinear(params=P, T=1.0, dt=1e-3, K=K, x0=(1, 2))
    with pytest.raises(sim.SimulationDiverged, match="diverged at t ="):
        sim.simulate_nonlinear(params=P, T=20.0, dt=1e-4, K=K, x0=2.0 * np.asarray(sim.X0_PAPER))



def test_a_singular_pose_is_reported_by_name_and_only_its_lane_stops(K):
    # alpha = pi, beta = 0: cos(alpha) + cos(beta) = 0 = sin(alpha) sin(beta), where the yaw closure has no
    # value, and 1 + cos(alpha) cos(beta) = 0, the centre's drift's denominator: the reduced equations are NaN
    from stewart import _engine as kernels
    from stewart.ensemble import simulate_ensemble

    singular = [np.pi, 0, 0, 0, 0, 0]
    D = model.derived_model(P)
    others = [0.1 * np.asarray(sim.X0_PAPER)] * SMALL_NONLINEAR_BLOCK  # with it, a block of lanes (not one at a time)
    res = simulate_ensemble(D, [singular, *others], T=1.0, dt=1e-3, K=K, plant="nonlinear")
    assert res.diverged.tolist() == [True] + [False] * len(others) and res.t_diverged[0] == 0.0
    assert res.diverged_state[0] == kernels.STATUS[kernels.PLANT_FAILED] == "nonlinear plant (a singular pose)"
    with pytest.raises(sim.SimulationDiverged, match=r"at t = 0 .*nonlinear plant \(a singular pose\) is"):
        sim.simulate_nonlinear(D, T=1.0, dt=1e-3, K=K, x0=singular)


def test_parameters_as_the_first_argument_are_refused_by_name(K):
    with pytest.raises(TypeError, match=r"model must be a LinearModel \(the plant's parameters go in params=\)"):
        sim.simulate_nonlinear(P, T=0.5, dt=1e-3, K=K)


def test_the_nonlinear_module_finds_every_name_its_loop_uses():
    # the generated module takes the loop's constants and equations by `from stewart._engine import *` and
    # the added observers' by the lines of generate.inlined_closed_loop_imports(): a name of the woven loop
    # found by neither is a NameError only when Numba compiles it
    import importlib

    from stewart import _engine as kernels
    from stewart._engine import generate, weave

    fn = generate._inlined_loop()
    observers = {n for e in kernels.ADDED_OBSERVERS.values() for n in importlib.import_module(e.kernels).__all__}
    missing = weave._free_names(fn) - set(weave.ARGS) - {"lanes", "plant"} - set(kernels.__all__)
    assert not missing - observers, f"add to stewart._engine.__all__: {sorted(missing - observers)}"
    assert "from stewart._engine.high_gain import high_gain_implicit_step, high_gain_step" in \
        generate.inlined_closed_loop_imports()


def test_the_nonlinear_plant_runs_the_added_observer(K):
    from stewart.observers import ExtendedHighGainObserver

    tr = sim.simulate_nonlinear(T=2.0, dt=1e-3, K=K, x0=np.array(sim.X0_PAPER) * 0.2,
                                       observers={"hg": ExtendedHighGainObserver(eps=0.1)}, feedback="hg")
    hg = tr.estimates["hg"]
    assert np.abs(hg.xhat[-1, 0::2] - tr.x[-1, 0::2]).max() < 1e-3  # it tracks the measured positions
