"""The platform's pose from its minimal coordinates, in closed form: where the vertices, the anchors and the legs are.

The same closed forms as :func:`stewart.symbolic.dependent_coordinates` (the yaw closure and the
centre's drift that keep each vertex in its leg's radial plane), evaluated with NumPy, so that a
figure, a physics engine's model or a check of the physical limits needs no SymPy. Frame: the
base's centre A_0 at the origin, z pointing down (h > 0 is the depth of B_0), vertex i at the
angle theta_i = (120, 240, 0) degrees, orientation R = Rz(psi) Ry(alpha) Rx(beta).
"""
from __future__ import annotations

import math

import numpy as np

from . import _validate as check
from .parameters import PlatformParameters

__all__ = ["THETA", "rotation", "dependent", "pose", "anchors", "platform_points", "vertices", "legs", "state_pose"]

#: The vertices' angles around the vertical axis [rad] (:data:`stewart.symbolic.THETA`).
THETA = (2 * math.pi / 3, 4 * math.pi / 3, 0.0)


def rotation(psi, alpha, beta) -> np.ndarray:
    """The platform's orientation R = Rz(psi) Ry(alpha) Rx(beta) (body axes x', y' as the paper's).

    Parameters
    ----------
    psi, alpha, beta : float
        Yaw, and the rotations about y' and x' [rad].

    Returns
    -------
    ndarray (3, 3)
        Columns: the body axes in the base frame.
    """
    cp, sp, ca, sa, cb, sb = math.cos(psi), math.sin(psi), math.cos(alpha), math.sin(alpha), math.cos(beta), math.sin(beta)
    Rz = np.array([[cp, -sp, 0.0], [sp, cp, 0.0], [0.0, 0.0, 1.0]])
    Ry = np.array([[ca, 0.0, sa], [0.0, 1.0, 0.0], [-sa, 0.0, ca]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cb, -sb], [0.0, sb, cb]])
    return Rz @ Ry @ Rx


def dependent(alpha: float, beta: float, b: float) -> tuple:
    """The dependent coordinates (px, py, psi) of a platform of side b at the rotations (alpha, beta).

    tan psi = sin(alpha) sin(beta) / (cos(alpha) + cos(beta)) (the yaw closure), and the centre's drift
    px = sqrt(3) b (2 cos^2 alpha - cos^2 alpha cos^2 beta - 1) / (6 (1 + cos alpha cos beta)),
    py = -sqrt(3) b sin alpha cos alpha sin beta / (3 (1 + cos alpha cos beta)).

    Parameters
    ----------
    alpha, beta : float
        The rotations [rad].
    b : float
        The platform's side [m].

    Returns
    -------
    (float, float, float)
        The centre's drift px, py [m] and the yaw psi [rad].
    """
    ca, sa, cb, sb = math.cos(alpha), math.sin(alpha), math.cos(beta), math.sin(beta)
    rest = 1.0 + ca * cb
    return (math.sqrt(3.0) * b * (2 * ca * ca - ca * ca * cb * cb - 1.0) / (6.0 * rest),
            -math.sqrt(3.0) * b * sa * ca * sb / (3.0 * rest), math.atan2(sa * sb, ca + cb))


def pose(alpha: float, beta: float, h: float, params: PlatformParameters | None = None) -> np.ndarray:
    """The full pose (px, py, h, psi, alpha, beta) that meets the three constraints.

    Parameters
    ----------
    alpha, beta : float
        The rotations [rad].
    h : float
        The depth of B_0 below A_0 [m].
    params : PlatformParameters, optional
        Section VI's platform by default.

    Returns
    -------
    ndarray (6,)
        (px, py, h, psi, alpha, beta).
    """
    p = params or PlatformParameters.paper()
    px, py, psi = dependent(alpha, beta, p.b)
    return np.array([px, py, h, psi, alpha, beta])


def state_pose(x, params: PlatformParameters | None = None) -> np.ndarray:
    """The full pose of the normalized state x = (alpha, alpha', beta, beta', (h - h0)/h0, h'/h0).

    Parameters
    ----------
    x : array_like (6,)
        The normalized state.
    params : PlatformParameters, optional
        Section VI's platform by default.

    Returns
    -------
    ndarray (6,)
        (px, py, h, psi, alpha, beta).
    """
    p = params or PlatformParameters.paper()
    x = check.array("x", x, (6,))
    return pose(x[0], x[2], p.h0 * (1.0 + x[4]), p)


def anchors(params: PlatformParameters | None = None) -> np.ndarray:
    """The legs' hinges A_i on the base, circumradius a / sqrt(3) (rows i = 1, 2, 3).

    Parameters
    ----------
    params : PlatformParameters, optional
        Section VI's platform by default.

    Returns
    -------
    ndarray (3, 3)
        Positions [m].
    """
    p = params or PlatformParameters.paper()
    r = p.a / math.sqrt(3.0)
    return np.array([[r * math.cos(t), r * math.sin(t), 0.0] for t in THETA])


def platform_points(params: PlatformParameters | None = None) -> np.ndarray:
    """The vertices B_i in the platform's own frame, circumradius b / sqrt(3) (rows i = 1, 2, 3).

    Parameters
    ----------
    params : PlatformParameters, optional
        Section VI's platform by default.

    Returns
    -------
    ndarray (3, 3)
        Positions [m] relative to B_0.
    """
    p = params or PlatformParameters.paper()
    r = p.b / math.sqrt(3.0)
    return np.array([[r * math.cos(t), r * math.sin(t), 0.0] for t in THETA])


def vertices(q, params: PlatformParameters | None = None) -> np.ndarray:
    """The vertices B_i in the base frame at the pose q = (px, py, h, psi, alpha, beta).

    Parameters
    ----------
    q : array_like (6,)
        A pose (:func:`pose`).
    params : PlatformParameters, optional
        Section VI's platform by default.

    Returns
    -------
    ndarray (3, 3)
        Positions [m] (rows i = 1, 2, 3).
    """
    q = check.array("q", q, (6,))
    R = rotation(q[3], q[4], q[5])
    return q[:3] + platform_points(params) @ R.T


def legs(q, params: PlatformParameters | None = None) -> tuple:
    """The legs at the pose q: their lengths and their angles with the base plane.

    Parameters
    ----------
    q : array_like (6,)
        A pose (:func:`pose`).
    params : PlatformParameters, optional
        Section VI's platform by default.

    Returns
    -------
    (ndarray (3,), ndarray (3,))
        Lengths l_i [m] and angles gamma_i [rad] (gamma0 at the wished position; 0 with a leg in the base plane).
    """
    d = vertices(q, params) - anchors(params)
    length = np.linalg.norm(d, axis=1)
    return length, np.arcsin(np.clip(d[:, 2] / length, -1.0, 1.0))
