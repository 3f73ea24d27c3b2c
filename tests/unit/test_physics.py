"""MuJoCo checks the nonlinear plant: the MJCF of the same parameters, its states both ways, its dynamics, the loop.

MuJoCo's constraints are soft. A ``connect`` row is enforced at the acceleration level to within its
impedance: d = 0.9999 (``physics.SOLIMP``), so 1 - d = 1e-4 of the row's own acceleration is left to the
row's reference (Todorov 2014; MuJoCo's documentation, "Soft constraints"). The accelerations of the top
therefore agree with the project's rigid Lagrangian to a relative 1e-4 times the ratio of the
regularization's inverse weight to the row's true one, of order 1 once the legs are conditioned
(``physics.condition``): the tolerance below is 5e-4 of the largest acceleration, and the test that the
gap grows as 1 - d does shows it is MuJoCo's softness, not a difference of models.
"""
import math

import mujoco
import numpy as np
import pytest

from stewart import model, physics, simulation as sim, symbolic
from stewart.control import corrected_gains
from stewart.parameters import PlatformParameters

P = PlatformParameters.paper()
RTOL = 5e-4


def _states(n, amp, seed=0):
    rng = np.random.default_rng(seed)
    return [(rng.uniform(-amp, amp, 6), rng.uniform(-0.5, 0.5, 3), rng.uniform(-0.5, 0.5, 2)) for _ in range(n)]


def _gap(mj, data, states):
    plant = symbolic.compiled_nonlinear(P)
    worst = 0.0
    for x, u, w in states:
        a = physics.accelerations(x, u, w, P, model=mj, data=data)
        dx = np.empty(6)
        assert plant.rhs(x, u, w, plant.p, dx) == 0
        np.testing.assert_array_equal(a[0::2], x[1::2])
        worst = max(worst, np.abs(a - dx)[1::2].max() / np.abs(dx[1::2]).max())
    return worst


@pytest.fixture(scope="module")
def loaded():
    return physics.load(P)


def test_the_mjcf_is_the_papers_platform():
    mj = mujoco.MjModel.from_xml_string(physics.mjcf(P))
    assert (mj.nq, mj.nv, mj.nu, mj.neq) == (13, 12, 3, 3)  # a free top, a hinge and a slide per leg, three balls
    assert mj.body("platform").mass[0] == pytest.approx(P.m)
    np.testing.assert_allclose(mj.body("platform").inertia, P.m * np.array([P.r_x, P.r_y, P.r_z]) ** 2)
    assert mj.opt.timestep == pytest.approx(1e-4 / P.time_scale)  # MuJoCo's time in seconds
    np.testing.assert_allclose(mj.opt.gravity, [0, 0, -P.g_r])
    for i, th in enumerate((2 * math.pi / 3, 4 * math.pi / 3, 0.0), start=1):
        # the hinge's axis is horizontal and perpendicular to A_i A_0 (z up here, the project's y flipped)
        np.testing.assert_allclose(mj.joint(f"hinge{i}").axis, [-math.sin(th), -math.cos(th), 0.0], atol=1e-15)
        assert mj.actuator(f"leg{i}").gainprm[0] == pytest.approx(-P.leg_tension)  # f_i = f0 (1 + u_i), a tension


def test_the_state_maps_both_ways_and_meets_the_constraints(loaded):
    mj, data = loaded
    for x, _, _ in _states(8, 0.6, seed=1):
        qpos, qvel = physics.to_mujoco(x, P)
        np.testing.assert_allclose(physics.from_mujoco(qpos, qvel, P), x, rtol=0, atol=1e-12)
        data.qpos[:], data.qvel[:] = qpos, qvel
        mujoco.mj_forward(mj, data)
        assert np.abs(data.efc_pos[:data.ne]).max() < 1e-14  # positions on the constraints
        assert np.abs(data.efc_vel[:data.ne]).max() < 1e-13  # velocities tangent to them
    # and from MuJoCo's side: a state MuJoCo stepped to, mapped to x and back, is the same state
    data.qpos[:], data.qvel[:] = physics.to_mujoco(_states(1, 0.3, seed=2)[0][0], P)
    for _ in range(50):
        mujoco.mj_step(mj, data)
    drift = np.abs(data.efc_pos[:data.ne]).max()  # MuJoCo's soft constraints let the vertices leave their planes a little
    x = physics.from_mujoco(data.qpos, data.qvel, P)
    qpos, qvel = physics.to_mujoco(x, P)  # back on the constraints: the top moves by about that drift
    assert 0 < drift < 1e-7
    np.testing.assert_allclose(qpos[:7], data.qpos[:7], atol=10 * drift)
    np.testing.assert_allclose(qvel[:6], data.qvel[:6], atol=1e-6)


def test_mujocos_accelerations_are_the_plants_within_its_softness(loaded):
    mj, data = loaded
    assert _gap(mj, data, _states(25, 0.4)) < RTOL
    assert _gap(mj, data, _states(10, 0.9, seed=3)) < 2 * RTOL  # tilts of 50 degrees, fast motions


def test_the_gap_is_mujocos_softness():
    """The gap grows as 1 - d (the impedance): a tenfold softer constraint, a tenfold gap."""
    states = _states(6, 0.4, seed=4)
    gaps = []
    for d in (0.9999, 0.999):
        mj = mujoco.MjModel.from_xml_string(physics.mjcf(P).replace(physics._fmt(physics.SOLIMP),
                                                                    physics._fmt((d, d, 0.001, 0.5, 2.0))))
        physics.condition(mj)
        gaps.append(_gap(mj, mujoco.MjData(mj), states))
    assert 5 < gaps[1] / gaps[0] < 20


def test_the_legs_mass_does_not_matter_at_the_tolerance():
    states = _states(6, 0.4, seed=5)
    acc = []
    for m in (physics.LEG_MASS, 10 * physics.LEG_MASS):
        text = physics.mjcf(P).replace(f'mass="{physics.LEG_MASS:g}"', f'mass="{m:g}"')
        mj = mujoco.MjModel.from_xml_string(text)
        physics.condition(mj)
        data = mujoco.MjData(mj)
        acc.append(np.array([physics.accelerations(x, u, w, P, model=mj, data=data) for x, u, w in states]))
    assert np.abs(acc[1] - acc[0]).max() < 0.1 * RTOL * np.abs(acc[0]).max()


def test_unconditioned_the_loops_through_the_legs_are_soft():
    # why physics.condition exists: plainly loaded, the 1e-6 kg legs' inverse weight sets the regularization
    mj = mujoco.MjModel.from_xml_string(physics.mjcf(P))
    assert _gap(mj, mujoco.MjData(mj), _states(5, 0.4)) > 100 * RTOL


def test_mujoco_as_the_plant_in_the_loop_follows_simulate_nonlinear_to_first_order():
    """Both plants step with first-order schemes (Euler; MuJoCo's semi-implicit Euler): over one normalized
    second their gap is O(dt), so it halves with dt, above a floor of MuJoCo's softness."""
    D, K = model.derived_model(P), corrected_gains(P)
    x0 = 0.3 * np.asarray(sim.X0_PAPER)
    gaps = []
    for dt in (4e-4, 2e-4):
        tr, constraint = physics.simulate_mujoco(D, K=K, T=1.0, dt=dt, x0=x0)
        ref = sim.simulate_nonlinear(D, T=1.0, dt=dt, x0=x0, K=K)
        gaps.append(np.abs(tr.x - ref.x).max())
        assert constraint.max() < 1e-6  # MuJoCo's constraint drift stays below a micrometre [m]
        assert np.abs(tr.estimates["third"].xhat[-1, 0::2] - tr.x[-1, 0::2]).max() < 1e-3  # the observers track MuJoCo
    assert gaps[1] < 0.65 * gaps[0] and gaps[1] < 1e-3


def test_a_run_that_tips_over_does_so_in_both_plants():
    D, K = model.derived_model(P), corrected_gains(P)
    x0 = np.array([1.45, 0, 0, 0, 0, 0])  # breaks the tilt limit at t = 1.29
    ours = sim.simulate_nonlinear(D, T=1.5, dt=2e-4, x0=x0, K=K, record_every=50)
    theirs, _ = physics.simulate_mujoco(D, K=K, T=1.5, dt=2e-4, x0=x0, record_every=50)
    assert ours.physical_limit == theirs.physical_limit == "tilt"
    assert theirs.t_physical == pytest.approx(ours.t_physical, abs=0.01)
    # the positions agree through the swing to alpha = -89 degrees, where the Euler angles are singular (beta' reaches
    # 70 per unit of normalized time in both): the rates are compared there in no coordinates that mean anything
    assert np.abs(theirs.x[:, 0::2] - ours.x[:, 0::2]).max() < 0.05


def test_a_geometry_that_does_not_close_is_refused_by_name_before_mujoco():
    with pytest.raises(ValueError, match="h0 must be a finite number > 0"):
        physics.mjcf(PlatformParameters(a=0.5, b=0.3, h0=-0.2))
    with pytest.raises(ValueError, match="a must be > b"):
        physics.mjcf(PlatformParameters(a=0.3, b=0.5, h0=0.2))
    with pytest.raises(TypeError, match="params must be a PlatformParameters"):
        physics.mjcf({"a": 0.5})
    with pytest.raises(ValueError, match=r"x must have shape \(6,\)"):
        physics.to_mujoco([0.0, 1.0], P)
