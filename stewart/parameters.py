"""Physical parameters of the inverted 3-DOF Stewart platform P (Section II-A, Section VI).

Parameters are plain validated data: this module imports nothing of the package but its validators.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from . import _validate as check

__all__ = ["PlatformParameters", "PhysicalLimits", "R_Y_SQUARED_INFERRED", "R_X_SQUARED_INFERRED"]

#: r_y**2 [m**2] inferred from eq. (31): the printed a_1 = -1.875 with the printed a_1 formula
#: gives r_y**2 = 0.0375 / (6 * 1.875) = 1/300; the printed g_1 coefficient 5.196 gives the same
#: value independently (h0 b / (2 sqrt(3) r_y**2) = 5.196 -> r_y**2 = 1/300). Equals b**2 / 27.
R_Y_SQUARED_INFERRED = 1.0 / 300.0
#: r_x**2 [m**2] inferred from eq. (31): b_2 = 0.2105, the g_2 coefficients 0.576 and 0.842 all give
#: h0**2 + r_x**2 = 0.0475, r_x**2 = 0.0075 (= b**2 / 12). The printed a_2 = -0.3433 is not
#: reproduced by it (the formula gives -0.2895): see the errata table.
R_X_SQUARED_INFERRED = 0.0075


@dataclass(frozen=True)
class PlatformParameters:
    """Geometry and inertia of the inverted Stewart platform P.

    Parameters
    ----------
    a : float
        Side of the (upper) equilateral base platform [m]; must satisfy ``a > b``.
    b : float
        Side of the (lower) equilateral mobile platform [m], ``b > 0``.
    h0 : float
        Wished vertical distance from the base centre A0 down to the platform centre B0 [m], > 0.
    gamma0 : float
        Angle between each leg and the base plane at the wished position [deg], in (0, 90).
        The legs lie in the radial planes, so ``tan(gamma0) = sqrt(3) h0 / (a - b)``: gamma0 is
        fixed by (a, b, h0). If omitted it is computed; if given it must agree to 1e-6 rad, otherwise
        the legs at that angle cannot reach h0 and a ``ValueError`` is raised.
    m : float
        Mass of the mobile platform [kg], > 0 (it cancels from the normalized linear model).
    g_r : float
        Gravity acceleration [m/s**2], > 0.
    r_x, r_y : float
        Radii of inertia of the mobile platform about its x' and y' axes [m], > 0. The paper does
        not state them; :meth:`paper` uses the values inferred from eq. (31).
    r_z : float
        Radius of inertia about the normal axis [m], > 0; enters only the nonlinear model (yaw
        is a second-order motion of this mechanism). Defaults to ``sqrt(r_x**2 + r_y**2)``
        (perpendicular-axis theorem for a thin plate).

    References
    ----------
    Section II-A (geometry) and Section VI (numbers) of the paper; K.-M. Lee and D. K. Shah,
    "Kinematic analysis of a three-degrees-of-freedom in-parallel actuated manipulator",
    IEEE J. Robotics and Automation 4(3), 1988 (ref. [13]).

    Examples
    --------
    >>> p = PlatformParameters.paper()
    >>> round(p.gamma0, 6)
    60.0
    """

    a: float
    b: float
    h0: float
    gamma0: float | None = None
    m: float = 3.0
    g_r: float = 9.81
    r_x: float = math.sqrt(R_X_SQUARED_INFERRED)
    r_y: float = math.sqrt(R_Y_SQUARED_INFERRED)
    r_z: float | None = field(default=None)

    def __post_init__(self) -> None:
        for name in ("a", "b", "h0", "m", "g_r", "r_x", "r_y"):
            object.__setattr__(self, name, check.positive(name, getattr(self, name)))
        a, b, h0 = self.a, self.b, self.h0
        if not a > b:
            raise ValueError(f"a must be > b (the base is the larger triangle), got a={a!r}, b={b!r}")
        reach = math.degrees(math.atan2(math.sqrt(3.0) * h0, a - b))
        if self.gamma0 is None:
            object.__setattr__(self, "gamma0", reach)
        else:
            g0 = check.in_range("gamma0", self.gamma0, 0.0, 90.0)
            if abs(math.radians(g0) - math.radians(reach)) > 1e-6:
                raise ValueError(
                    f"gamma0={g0!r} deg is inconsistent with a={a}, b={b}, h0={h0}: legs in the "
                    f"radial planes reach depth h0 only at gamma0 = atan(sqrt(3) h0/(a-b)) = "
                    f"{reach:.6f} deg (allowed: that value within 1e-6 rad)"
                )
            object.__setattr__(self, "gamma0", g0)
        if self.r_z is None:
            object.__setattr__(self, "r_z", math.hypot(self.r_x, self.r_y))
        else:
            object.__setattr__(self, "r_z", check.positive("r_z", self.r_z))

    @classmethod
    def paper(cls) -> "PlatformParameters":
        """Section VI's platform: a = 0.5 m, b = 0.3 m, h0 = 0.2 m, gamma0 = 60 deg, m = 3 kg.

        r_x and r_y are not printed; they are inferred from eq. (31) (``R_X_SQUARED_INFERRED``,
        ``R_Y_SQUARED_INFERRED``).
        """
        return cls(a=0.5, b=0.3, h0=0.2, gamma0=60.0, m=3.0, g_r=9.81)

    @property
    def gamma0_rad(self) -> float:
        """The actuators' angle gamma0 with the base in the wished position [rad]."""
        return math.radians(self.gamma0)

    @property
    def time_scale(self) -> float:
        """The scale sqrt(g_r / h0) [1/s] of eq. (1): normalized time = t_seconds * time_scale."""
        return math.sqrt(self.g_r / self.h0)

    @property
    def leg_tension(self) -> float:
        """Equilibrium tension of each leg, f0 = m g_r / (3 sin gamma0) [N]."""
        return self.m * self.g_r / (3.0 * math.sin(self.gamma0_rad))

    def as_dict(self) -> dict:
        """The platform's numbers as plain values.

        Returns
        -------
        dict
            The sides a, b, h0, gamma0, m, g_r and the radii of inertia.
        """
        return {k: getattr(self, k) for k in ("a", "b", "h0", "gamma0", "m", "g_r", "r_x", "r_y", "r_z")}


@dataclass(frozen=True)
class PhysicalLimits:
    """What the mechanism cannot survive: the limits of the physical claim (:func:`stewart.falsify.margins`).

    The paper states no limit of its platform; these are this project's, each read off its geometry:

    * **tilt**: the platform turns over past ``tilt_max_deg`` about either axis. 90 degrees by default:
      the platform's plane is then vertical, the camera it carries no longer looks down, and the
      mechanism's yaw closure tan psi = sin(alpha) sin(beta) / (cos(alpha) + cos(beta))
      (:func:`stewart.symbolic.dependent_coordinates`) is singular where cos(alpha) + cos(beta) = 0,
      which needs a tilt of 90 degrees about both axes at once;
    * **vertex**: a vertex B_i reaches the base plane (the platform hangs below it): its leg would
      lie in the base, and the hinge at A_i would have to swing it through the base;
    * **force**: a leg must give less than f0 (1 + ``u_min``) (``u_min = -1`` by default: the legs hold
      the hanging platform in tension and a leg that would have to push goes slack; ``-inf`` for legs
      that push as well as pull).

    Parameters
    ----------
    tilt_max_deg : float
        The largest tilt about x' or y' [deg], in (0, 180).
    u_min : float
        The least normalized leg input u_i = df_i / f0, < 0 (``-inf``: no force limit).
    """

    tilt_max_deg: float = 90.0
    u_min: float = -1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "tilt_max_deg", check.in_range("tilt_max_deg", self.tilt_max_deg, 0.0, 180.0))
        u = self.u_min
        if isinstance(u, bool) or not isinstance(u, (int, float)):
            raise TypeError(f"u_min must be a number < 0 (-inf: no force limit), got {type(u).__name__}")
        if math.isnan(u) or not u < 0:
            raise ValueError(f"u_min must be a number < 0 (-inf: no force limit), got {u!r}")
        object.__setattr__(self, "u_min", float(u))

    @property
    def tilt_max(self) -> float:
        """The largest tilt [rad]."""
        return math.radians(self.tilt_max_deg)
