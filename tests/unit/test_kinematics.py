"""The closed-form pose (stewart.kinematics) against Newton on the constraints and the mechanism's geometry."""
import math

import numpy as np
import pytest

from stewart import kinematics, symbolic
from stewart.parameters import PlatformParameters

P = PlatformParameters.paper()


@pytest.mark.parametrize("alpha, beta, h", [(0.1, 0.2, 0.2), (0.5, -0.3, 0.15), (1.0, 0.8, 0.3), (-1.3, 1.1, 0.05)])
def test_the_closed_form_pose_is_newtons_on_the_constraints(alpha, beta, h):
    q = kinematics.pose(alpha, beta, h, P)
    np.testing.assert_allclose(q, symbolic.nonlinear_dynamics(P).pose(alpha, beta, h), rtol=1e-12, atol=1e-15)
    # and each vertex lies in the vertical plane through A_0 and its anchor A_i
    B = kinematics.vertices(q, P)
    for Bi, th in zip(B, kinematics.THETA):
        assert abs(-math.sin(th) * Bi[0] + math.cos(th) * Bi[1]) < 1e-15


def test_at_rest_the_legs_are_at_gamma0_with_the_static_geometry():
    q = kinematics.state_pose(np.zeros(6), P)
    length, angle = kinematics.legs(q, P)
    np.testing.assert_allclose(angle, math.radians(P.gamma0), rtol=1e-12)
    np.testing.assert_allclose(length, math.hypot((P.a - P.b) / math.sqrt(3), P.h0), rtol=1e-12)
    assert np.allclose(kinematics.rotation(0, 0, 0), np.eye(3))


def test_the_vertex_depths_are_those_the_physical_record_takes():
    # the engine's physical slack writes z_i = h + R_b (-sin(alpha) cos(theta_i) + cos(alpha) sin(beta) sin(theta_i))
    rng = np.random.default_rng(3)
    r_b = P.b / math.sqrt(3)
    for _ in range(5):
        alpha, beta, h = rng.uniform(-1.2, 1.2), rng.uniform(-1.2, 1.2), rng.uniform(0.05, 0.3)
        z = kinematics.vertices(kinematics.pose(alpha, beta, h, P), P)[:, 2]
        th = np.array(kinematics.THETA)
        want = h + r_b * (-math.sin(alpha) * np.cos(th) + math.cos(alpha) * math.sin(beta) * np.sin(th))
        np.testing.assert_allclose(z, want, rtol=1e-13)
