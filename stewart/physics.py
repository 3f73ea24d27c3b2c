"""The platform in MuJoCo: its MJCF from the same parameters, the map of states both ways, and MuJoCo as the plant.

An independent physics engine checks the project's own Lagrangian (:func:`stewart.symbolic.compiled_nonlinear`):

* :func:`mjcf` writes the paper's platform as MJCF (SI units, seconds): the fixed base; three legs, each a
  hinge at A_i whose axis is horizontal and perpendicular to A_i A_0 (the paper's cylindrical joint), then a
  slide along the leg (the prismatic actuator); the top, a free body of mass m and radii of gyration r_x,
  r_y, r_z, tied to each leg's tip at its vertex B_i by a ``connect`` equality (the spherical joint). Each
  actuator's ``ctrl`` is the normalized input u_i: its force is the tension f_i = f0 (1 + u_i) along the leg.
* :func:`to_mujoco` and :func:`from_mujoco` map the normalized state x = (alpha, alpha', beta, beta',
  (h - h0)/h0, h'/h0) to a MuJoCo state (qpos, qvel) that meets the constraints, and back.
* :func:`accelerations` is MuJoCo's forward dynamics as d x / d tau; :func:`simulate_mujoco` runs the
  project's observers and controller on MuJoCo's state, with MuJoCo stepping the plant.

Frames: the project's base frame has z down (h > 0 is the depth of B_0); MuJoCo's world has z up. The
map is the rotation F = diag(1, -1, -1) (180 degrees about x): a point p is F p in MuJoCo, an orientation
R is F R F, so the body frame keeps its axes x' (beta), y' (alpha) up to that same flip.
"""
from __future__ import annotations

import math

import numpy as np

from pathlib import Path

from . import _engine as kernels
from . import _validate as check
from . import kinematics, paths
from .parameters import PlatformParameters
from .runner import nonlinear_kernels
from .settings import X0_PAPER, RunSpec
from .simulation import trajectory_of

__all__ = ["LEG_MASS", "SOLREF", "SOLIMP", "mjcf", "write_mjcf", "to_mujoco", "from_mujoco", "load", "condition",
           "accelerations", "euler_rates", "simulate_mujoco", "main"]

#: The flip between the project's base frame (z down) and MuJoCo's world (z up).
F = np.diag([1.0, -1.0, -1.0])
#: Each leg's mass [kg]: the paper's legs are massless, MuJoCo needs a moving body to have some.
#: tests/unit/test_physics.py shows that 1e-6 kg moves the accelerations by less than the tolerance used.
LEG_MASS = 1e-6
#: The connect constraints' reference (time constant [s], damping ratio): MuJoCo's default.
SOLREF = (0.02, 1.0)
#: The connect constraints' impedance (d0, d_width, width, midpoint, power): d = 0.9999 at every violation,
#: so a constraint's acceleration is enforced to within 1 - d = 1e-4 of itself (tests/unit/test_physics.py).
SOLIMP = (0.9999, 0.9999, 0.001, 0.5, 2.0)


def _params(params) -> PlatformParameters:
    if params is None:
        return PlatformParameters.paper()
    if not isinstance(params, PlatformParameters):
        raise TypeError(f"params must be a PlatformParameters, got {type(params).__name__}")
    return params


def _fmt(v) -> str:
    return " ".join(f"{float(c):.17g}" for c in np.atleast_1d(v))


def mjcf(params: PlatformParameters | None = None, *, timestep: float | None = None) -> str:
    """The MJCF text of the platform (SI units, MuJoCo's time in seconds).

    The parameters are :class:`~stewart.parameters.PlatformParameters`, whose checks refuse a geometry that
    does not close (``h0 <= 0``, ``a <= b``, a ``gamma0`` the legs cannot reach) before any text is written.

    Parameters
    ----------
    params : PlatformParameters, optional
        Section VI's platform by default.
    timestep : float, optional
        MuJoCo's step [s]; the project's dt = 1e-4 (normalized) by default.

    Returns
    -------
    str
        An MJCF document: ``mujoco.MjModel.from_xml_string`` loads it, ``python -m mujoco.viewer --mjcf=FILE``
        shows it.

    Examples
    --------
    >>> text = mjcf()
    >>> text.count("<connect"), text.count("<general")
    (3, 3)
    """
    p = _params(params)
    dt = 1e-4 / p.time_scale if timestep is None else check.positive("timestep", timestep)
    A = kinematics.anchors(p) @ F  # rows: F A_i (F is symmetric)
    B0 = kinematics.vertices(kinematics.state_pose(np.zeros(6), p), p) @ F
    Bp = kinematics.platform_points(p) @ F
    center = F @ np.array([0.0, 0.0, p.h0])
    f0 = p.leg_tension
    body_inertia = p.m * np.array([p.r_x, p.r_y, p.r_z]) ** 2
    legs, sites, eqs, acts = [], [], [], []
    for i, th in enumerate(kinematics.THETA, start=1):
        axis = F @ np.array([-math.sin(th), math.cos(th), 0.0])  # horizontal, perpendicular to A_i A_0
        d = B0[i - 1] - A[i - 1]
        length = float(np.linalg.norm(d))
        legs.append(f"""    <body name="leg{i}" pos="{_fmt(A[i - 1])}">
      <joint name="hinge{i}" type="hinge" axis="{_fmt(axis)}"/>
      <inertial pos="{_fmt(d / 2)}" mass="{LEG_MASS:g}" diaginertia="{_fmt([LEG_MASS * 1e-4] * 3)}"/>
      <body name="rod{i}">
        <joint name="slide{i}" type="slide" axis="{_fmt(d / length)}"/>
        <inertial pos="{_fmt(d)}" mass="{LEG_MASS:g}" diaginertia="{_fmt([LEG_MASS * 1e-4] * 3)}"/>
        <geom type="capsule" fromto="0 0 0 {_fmt(d)}" size="0.005" rgba="0.6 0.6 0.65 1"/>
        <site name="tip{i}" pos="{_fmt(d)}" size="0.006"/>
      </body>
    </body>""")
        sites.append(f'      <site name="vertex{i}" pos="{_fmt(Bp[i - 1])}" size="0.008"/>')
        eqs.append(f'    <connect name="ball{i}" site1="tip{i}" site2="vertex{i}" solref="{_fmt(SOLREF)}" '
                   f'solimp="{_fmt(SOLIMP)}"/>')
        # the slide's force pushes the tip away from A_i: a tension is its negative, f_i = f0 (1 + u_i)
        acts.append(f'    <general name="leg{i}" joint="slide{i}" gainprm="{-f0:.17g}" biastype="affine" '
                    f'biasprm="{-f0:.17g} 0 0"/>')
    base = kinematics.anchors(p) @ F
    top = "\n".join(sites)
    return f"""<mujoco model="inverted Stewart platform (a={p.a:g} m, b={p.b:g} m, h0={p.h0:g} m)">
  <!-- generated by stewart.physics.mjcf from PlatformParameters: SI units, time in seconds; z up
       (the project's base frame has z down: a point p is diag(1, -1, -1) p here). The legs weigh
       {LEG_MASS:g} kg (the paper's are massless): MuJoCo regularizes each connect row by the bodies'
       body_invweight0, so set the legs' and rods' to the platform's after loading
       (stewart.physics.condition) for accelerations within 2e-4 of the rigid mechanism's; without it
       the loops through the legs are soft (175 %). Actuator i: ctrl = u_i, leg tension f0 (1 + u_i). -->
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{dt:.17g}" gravity="0 0 {-p.g_r:.17g}" integrator="Euler" solver="Newton" tolerance="1e-12"
          iterations="200">
    <flag contact="disable"/>
  </option>
  <visual><global offwidth="1280" offheight="960"/></visual>
  <worldbody>
    <light pos="0 0 1.5" dir="0 0 -1"/>
    <geom name="base" type="cylinder" size="{p.a / math.sqrt(3):.6g} 0.004" pos="0 0 0.004" rgba="0.3 0.35 0.45 0.6"
          contype="0" conaffinity="0"/>
    <site name="A1" pos="{_fmt(base[0])}" size="0.01"/>
    <site name="A2" pos="{_fmt(base[1])}" size="0.01"/>
    <site name="A3" pos="{_fmt(base[2])}" size="0.01"/>
    <body name="platform" pos="{_fmt(center)}">
      <freejoint name="top"/>
      <inertial pos="0 0 0" mass="{p.m:.17g}" diaginertia="{_fmt(body_inertia)}"/>
      <geom type="cylinder" size="{p.b / math.sqrt(3):.6g} 0.003" rgba="0.85 0.55 0.2 1" contype="0" conaffinity="0"/>
{top}
    </body>
{chr(10).join(legs)}
  </worldbody>
  <equality>
{chr(10).join(eqs)}
  </equality>
  <actuator>
{chr(10).join(acts)}
  </actuator>
</mujoco>
"""


def write_mjcf(path, params: PlatformParameters | None = None) -> str:
    """Write :func:`mjcf` to ``path`` whole (a temporary name, then renamed), and return the path.

    Parameters
    ----------
    path : str or Path
        Where.
    params : PlatformParameters, optional
        Section VI's platform by default.

    Returns
    -------
    str
        The path written.
    """
    paths.atomic_write(Path(path), mjcf(params))
    return str(path)


def _euler_matrix(psi: float, alpha: float) -> np.ndarray:
    """W with omega (base frame) = W (psi', alpha', beta') for R = Rz(psi) Ry(alpha) Rx(beta)."""
    Rz = kinematics.rotation(psi, 0.0, 0.0)
    Rzy = kinematics.rotation(psi, alpha, 0.0)
    return np.column_stack([[0.0, 0.0, 1.0], Rz[:, 1], Rzy[:, 0]])


def _dependent_partials(alpha: float, beta: float, b: float) -> np.ndarray:
    """d(px, py, psi)/d(alpha, beta) of the closed forms (:func:`stewart.kinematics.dependent`), rows px, py, psi."""
    ca, sa, cb, sb = math.cos(alpha), math.sin(alpha), math.cos(beta), math.sin(beta)
    k = math.sqrt(3.0) * b / 6.0
    G, Ga, Gb = 1.0 + ca * cb, -sa * cb, -ca * sb
    E, Ea, Eb = 2 * ca * ca - ca * ca * cb * cb - 1.0, 2 * ca * sa * (cb * cb - 2.0), 2 * ca * ca * cb * sb
    H, Ha, Hb = sa * ca * sb, (ca * ca - sa * sa) * sb, sa * ca * cb
    den = (sa * sb) ** 2 + (ca + cb) ** 2
    return np.array([[k * (Ea * G - E * Ga) / G**2, k * (Eb * G - E * Gb) / G**2],
                     [-2 * k * (Ha * G - H * Ga) / G**2, -2 * k * (Hb * G - H * Gb) / G**2],
                     [sb * G / den, sa * G / den]])


def _velocity(x, p):
    """The pose q, the rates of (px, py, h), and the angular velocity (base frame) of the normalized state x."""
    s = p.time_scale
    q = kinematics.state_pose(x, p)
    da, db, dh = x[1] * s, x[3] * s, x[5] * p.h0 * s
    dpx, dpy, dpsi = _dependent_partials(q[4], q[5], p.b) @ np.array([da, db])
    omega = _euler_matrix(q[3], q[4]) @ np.array([dpsi, da, db])
    return q, np.array([dpx, dpy, dh]), omega


def _quat(R: np.ndarray) -> np.ndarray:
    """The unit quaternion (w, x, y, z) of a rotation matrix, by Shepperd's method (w >= 0).

    The largest of the four components is taken from the diagonal and the others from the
    off-diagonal terms divided by it, so none is the square root of a small difference.
    """
    t = np.array([R[0, 0] + R[1, 1] + R[2, 2], R[0, 0], R[1, 1], R[2, 2]])
    i = int(np.argmax(t))
    if i == 0:
        w = math.sqrt(1.0 + t[0]) / 2.0
        qv = np.array([w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)])
    elif i == 1:
        x = math.sqrt(1.0 + 2 * R[0, 0] - t[0]) / 2.0
        qv = np.array([(R[2, 1] - R[1, 2]) / (4 * x), x, (R[0, 1] + R[1, 0]) / (4 * x), (R[0, 2] + R[2, 0]) / (4 * x)])
    elif i == 2:
        y = math.sqrt(1.0 + 2 * R[1, 1] - t[0]) / 2.0
        qv = np.array([(R[0, 2] - R[2, 0]) / (4 * y), (R[0, 1] + R[1, 0]) / (4 * y), y, (R[1, 2] + R[2, 1]) / (4 * y)])
    else:
        z = math.sqrt(1.0 + 2 * R[2, 2] - t[0]) / 2.0
        qv = np.array([(R[1, 0] - R[0, 1]) / (4 * z), (R[0, 2] + R[2, 0]) / (4 * z), (R[1, 2] + R[2, 1]) / (4 * z), z])
    qv = qv if qv[0] >= 0 else -qv
    return qv / np.linalg.norm(qv)


def _matrix(qv) -> np.ndarray:
    w, x, y, z = np.asarray(qv, dtype=float) / np.linalg.norm(qv)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def to_mujoco(x, params: PlatformParameters | None = None) -> tuple:
    """The MuJoCo state (qpos, qvel) of the normalized state x, meeting the constraints.

    qpos = (the top's position (3), its quaternion (4), then per leg its hinge angle and its slide's
    extension from the rest length); qvel = (the top's linear velocity in the world frame, its angular
    velocity in its own frame, then per leg its hinge and slide rates), as MuJoCo orders a free joint's.
    The dependent coordinates and their rates come from the closed forms (:mod:`stewart.kinematics`).

    Parameters
    ----------
    x : array_like (6,)
        (alpha, alpha', beta, beta', (h - h0)/h0, h'/h0), rates in normalized time.
    params : PlatformParameters, optional
        Section VI's platform by default.

    Returns
    -------
    (ndarray (13,), ndarray (12,))
        MuJoCo's qpos and qvel (SI units, seconds).
    """
    p = _params(params)
    x = check.array("x", x, (6,))
    q, rate, omega = _velocity(x, p)
    R = kinematics.rotation(q[3], q[4], q[5])
    B = kinematics.vertices(q, p)
    A = kinematics.anchors(p)
    B_rest = kinematics.vertices(kinematics.state_pose(np.zeros(6), p), p)
    qpos, qvel = [*(F @ q[:3]), *_quat(F @ R @ F)], [*(F @ rate), *(F @ (R.T @ omega))]
    for i, th in enumerate(kinematics.THETA):
        n = np.array([-math.sin(th), math.cos(th), 0.0])  # the hinge's axis (the radial plane's normal)
        d0, d = B_rest[i] - A[i], B[i] - A[i]
        # the hinge turns the leg about n, measured in MuJoCo's frame about F n: the same angle
        angle = math.atan2(np.dot(np.cross(F @ d0, F @ d), F @ n), np.dot(d0, d))
        v = rate + np.cross(omega, B[i] - q[:3])  # the vertex's velocity
        qpos += [angle, np.linalg.norm(d) - np.linalg.norm(d0)]
        qvel += [np.dot(np.cross(F @ d, F @ v), F @ n) / np.dot(d, d), np.dot(d, v) / np.linalg.norm(d)]
    return np.array(qpos), np.array(qvel)


def _angles(R: np.ndarray, near=None) -> tuple:
    """(psi, alpha, beta) with R = Rz(psi) Ry(alpha) Rx(beta), on the branch nearest ``near`` = (alpha, beta).

    Every rotation has two such triples, (psi, alpha, beta) and (psi + pi, pi - alpha, beta + pi); past
    a tilt of 90 degrees the one with |alpha| <= 90 degrees jumps, so a run follows the nearer one.
    """
    alpha = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    beta, psi = math.atan2(R[2, 1], R[2, 2]), math.atan2(R[1, 0], R[0, 0])
    if near is None:
        return psi, alpha, beta
    wrap = lambda a, ref: ref + (a - ref + math.pi) % (2 * math.pi) - math.pi  # noqa: E731
    pick = []
    for ps, al, be in ((psi, alpha, beta), (psi + math.pi, math.pi - alpha, beta + math.pi)):
        al, be = wrap(al, near[0]), wrap(be, near[1])
        pick.append(((al - near[0]) ** 2 + (be - near[1]) ** 2, ps, al, be))
    return min(pick)[1:]


def from_mujoco(qpos, qvel, params: PlatformParameters | None = None, *, near=None) -> np.ndarray:
    """The normalized state x of a MuJoCo state (qpos, qvel) (:func:`to_mujoco`'s layout).

    Parameters
    ----------
    qpos : array_like (13,)
        The top's position and quaternion, then the legs'.
    qvel : array_like (12,)
        The top's linear (world) and angular (own frame) velocity, then the legs'.
    params : PlatformParameters, optional
        Section VI's platform by default.
    near : array_like (6,), optional
        A state x nearby (a run's previous one): its angles choose between the two Euler triples of the
        top's orientation, which differ past a tilt of 90 degrees; none: |alpha| <= 90 degrees.

    Returns
    -------
    ndarray (6,)
        (alpha, alpha', beta, beta', (h - h0)/h0, h'/h0), rates in normalized time.
    """
    p = _params(params)
    qpos, qvel = check.array("qpos", qpos, (13,)), check.array("qvel", qvel, (12,))
    R = F @ _matrix(qpos[3:7]) @ F
    psi, alpha, beta = _angles(R, None if near is None else (near[0], near[2]))
    h = (F @ qpos[:3])[2]
    rates = np.linalg.solve(_euler_matrix(psi, alpha), R @ (F @ qvel[3:6]))  # (psi', alpha', beta')
    s = p.time_scale
    return np.array([alpha, rates[1] / s, beta, rates[2] / s, h / p.h0 - 1.0, (F @ qvel[:3])[2] / (p.h0 * s)])


def load(params: PlatformParameters | None = None, *, timestep: float | None = None):
    """MuJoCo's model and data of :func:`mjcf` (``import mujoco``: the ``physics`` extra).

    Parameters
    ----------
    params : PlatformParameters, optional
        Section VI's platform by default.
    timestep : float, optional
        MuJoCo's step [s].

    Returns
    -------
    (mujoco.MjModel, mujoco.MjData)
        The compiled model and its data, at rest.
    """
    import mujoco

    model = mujoco.MjModel.from_xml_string(mjcf(params, timestep=timestep))
    condition(model)
    return model, mujoco.MjData(model)


def condition(model) -> None:
    """Regularize the loops through the legs at the top's weight (``model.body_invweight0``), in place.

    MuJoCo's constraints are soft: each row's regularization is (1 - d)/d times an estimate of its
    inverse inertia, the two bodies' ``body_invweight0``, the same in the three directions of a
    ``connect``. A leg of 1e-6 kg makes that estimate a million times the top's, so the radial plane's
    normal, which the hinge holds and only the top's inertia resists, turns soft: accelerations 175 %
    off the project's plant. Set to the top's inverse weight, the legs' rows are regularized as the
    top's: 1.8e-4 (tests/unit/test_physics.py). The model's dynamics are unchanged; only the solver's
    regularization is.

    Parameters
    ----------
    model : mujoco.MjModel
        A model of :func:`mjcf`.
    """
    top = model.body("platform").id
    for i in (1, 2, 3):
        for name in (f"leg{i}", f"rod{i}"):
            model.body_invweight0[model.body(name).id] = model.body_invweight0[top]


def _wind_force(w, p) -> np.ndarray:
    """The wind's force on the top (the project's m g_r (w_x, w_y, 0) at B_0), in MuJoCo's frame."""
    return F @ (p.m * p.g_r * np.array([w[0], w[1], 0.0]))


def euler_rates(qvel, qacc, qpos, params: PlatformParameters | None = None) -> np.ndarray:
    """The second derivatives (alpha'', beta'', h'') [SI] of the top's MuJoCo motion.

    omega' (base frame) = R omega'_body; with omega = W(psi, alpha) (psi', alpha', beta'), the Euler
    accelerations are W^-1 (omega' - W' (psi', alpha', beta')).

    Parameters
    ----------
    qvel, qacc, qpos : array_like
        MuJoCo's velocities, accelerations and positions (:func:`to_mujoco`'s layout).
    params : PlatformParameters, optional
        Section VI's platform by default.

    Returns
    -------
    ndarray (3,)
        The accelerations alpha'', beta'' [rad/s^2] and h'' [m/s^2].
    """
    _params(params)
    R = F @ _matrix(qpos[3:7]) @ F
    psi, alpha, _ = _angles(R)
    W = _euler_matrix(psi, alpha)
    e = np.linalg.solve(W, R @ (F @ np.asarray(qvel[3:6])))  # (psi', alpha', beta')
    c2, c3 = W[:, 1], W[:, 2]
    dW = e[1] * np.cross(e[0] * W[:, 0], c2) + e[2] * np.cross(e[0] * W[:, 0] + e[1] * c2, c3)
    acc = np.linalg.solve(W, R @ (F @ np.asarray(qacc[3:6])) - dW)
    return np.array([acc[1], acc[2], (F @ np.asarray(qacc[:3]))[2]])


def accelerations(x, u, w, params: PlatformParameters | None = None, *, model=None, data=None) -> np.ndarray:
    """MuJoCo's forward dynamics at the normalized state x with leg inputs u and wind w, as d x / d tau.

    Parameters
    ----------
    x : array_like (6,)
        The normalized state.
    u : array_like (3,)
        The normalized leg inputs (MuJoCo's ``ctrl``).
    w : array_like (2,)
        The wind (w_x, w_y), in units of g_r.
    params : PlatformParameters, optional
        Section VI's platform by default.
    model, data : mujoco.MjModel, mujoco.MjData, optional
        Of :func:`load` (loaded here when not given).

    Returns
    -------
    ndarray (6,)
        The state's derivative d x / d tau, normalized as :func:`stewart._engine.nonlinear_rhs` gives it.
    """
    import mujoco

    p = _params(params)
    if model is None:
        model, data = load(p)
    qpos, qvel = to_mujoco(x, p)
    data.qpos[:], data.qvel[:], data.ctrl[:] = qpos, qvel, check.array("u", u, (3,))
    data.xfrc_applied[:] = 0.0
    data.xfrc_applied[model.body("platform").id, :3] = _wind_force(check.array("w", w, (2,)), p)
    mujoco.mj_forward(model, data)
    acc = euler_rates(data.qvel, data.qacc, data.qpos, p)
    s2 = p.time_scale ** 2
    return np.array([x[1], acc[0] / s2, x[3], acc[1] / s2, x[5], acc[2] / (p.h0 * s2)])


def simulate_mujoco(model, *, K, T: float = 1.0, dt: float = 1e-4, x0=None, wind=None, compensate: bool = True,
                    params: PlatformParameters | None = None, limits=None, record_every: int = 1,
                    throw: bool = True) -> tuple:
    """The closed loop with MuJoCo as the plant: the project's observers and controller on MuJoCo's state.

    Each step k runs one step of the project's own compiled loop on the nonlinear plant (what
    :func:`stewart.simulation.simulate` with ``plant="nonlinear"`` runs: measurement, observers (7) and
    (14), filter, control, the physical record), takes the control u(k) it applied and the wind w(k),
    steps MuJoCo by dt (in seconds) under them, and writes MuJoCo's new state back as x(k + 1): the
    project's plant only proposes a step that MuJoCo's replaces.

    Parameters
    ----------
    model : LinearModel
        The observers' and controller's model.
    K : array_like (3, 6)
        Its gains on the leg inputs.
    T, dt : float
        Horizon and step (normalized time).
    x0 : array_like (6,), optional
        Section VI's by default.
    wind : SinusoidalWind, optional
        Section VI's by default.
    compensate : bool
        The compensated control (True) or the nominal one.
    params : PlatformParameters, optional
        The platform: ``model.params``, else Section VI's.
    limits : PhysicalLimits, optional
        The physical record's limits (:class:`~stewart.parameters.PhysicalLimits` by default).
    record_every : int
        Keep every ``record_every``-th step.
    throw : bool
        Raise on a divergence, as :func:`~stewart.simulation.simulate` does (False: return it as data).

    Returns
    -------
    (Trajectory, ndarray (n,))
        The run, with MuJoCo's states as ``x`` and the physical record of them; and at each recorded
        step the largest violation of the connect constraints [m].
    """
    import mujoco

    p = _params(params or model.params)
    spec = RunSpec.build(model, T=T, dt=dt, x0=X0_PAPER if x0 is None else x0, K=K, wind=wind, compensate=compensate,
                         plant="nonlinear", params=p, limits=limits, record_every=record_every)
    mj, data = load(p, timestep=dt / p.time_scale)
    inp = spec.kernel_inputs()
    run, pdata, rx, ru, rw = nonlinear_kernels(spec).run, spec.plant_data(), kernels.ROW_X, kernels.ROW_U, kernels.ROW_W
    data.qpos[:], data.qvel[:] = to_mujoco(spec.x0, p)
    mujoco.mj_forward(mj, data)
    top = mj.body("platform").id
    gaps = []
    x = spec.x0
    for k in range(spec.nsteps + 1):
        x = inp.V[rx:rx + 6] = from_mujoco(data.qpos, data.qvel, p, near=x)
        if k % record_every == 0:
            gaps.append(float(np.abs(data.efc_pos[:data.ne]).max()) if data.ne else 0.0)
        run(inp.V, k, k + 1, inp.config, inp.maps, inp.wind, inp.noise, inp.records, inp.metrics, inp.status, inp.work,
            pdata)
        if inp.status[0, 0] or k == spec.nsteps:
            break
        data.ctrl[:] = inp.V[ru:ru + 3]  # u(k) and w(k), as the project's step applied them
        data.xfrc_applied[top, :3] = _wind_force(inp.V[rw:rw + 2], p)
        mujoco.mj_step(mj, data)
        if not (np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))):
            inp.status[:, 0] = (kernels.PLANT_FAILED, k + 1, -1)
            break
    tr = trajectory_of(spec, inp, f"MuJoCo, observers on {model.name}", p, throw)
    return tr, np.array(gaps)


def main(argv=None) -> int:
    """``python -m stewart.physics [PATH]``: write the MJCF of Section VI's platform (``build/platform.xml``).

    Parameters
    ----------
    argv : list of str, optional
        The command's arguments (``sys.argv[1:]``).

    Returns
    -------
    int
        The exit status.
    """
    import argparse

    parser = argparse.ArgumentParser(prog="python -m stewart.physics",
                                     description="Write the MJCF of the paper's platform (open it with "
                                                 "python -m mujoco.viewer --mjcf=PATH).")
    parser.add_argument("path", nargs="?", default=str(paths.ROOT / "build" / "platform.xml"))
    path = write_mjcf(parser.parse_args(argv).path)
    print(f"wrote {path}: python -m mujoco.viewer --mjcf={path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
