import math

import numpy as np
import pytest

from stewart.model import to_normalized, to_seconds
from stewart.parameters import PlatformParameters


def test_paper_values():
    p = PlatformParameters.paper()
    assert (p.a, p.b, p.h0, p.m, p.g_r) == (0.5, 0.3, 0.2, 3.0, 9.81)
    # Section VI's 60 deg is exactly the angle the geometry imposes: tan g0 = sqrt(3) h0/(a-b)
    assert p.gamma0 == pytest.approx(60.0, abs=1e-12)
    assert math.degrees(math.atan(math.sqrt(3) * 0.2 / 0.2)) == pytest.approx(60.0)
    assert p.leg_tension == pytest.approx(3 * 9.81 / (3 * math.sin(math.pi / 3)))


def test_gamma0_derived_when_omitted():
    p = PlatformParameters(a=0.6, b=0.3, h0=0.1)
    assert math.tan(p.gamma0_rad) == pytest.approx(math.sqrt(3) * 0.1 / 0.3)


@pytest.mark.parametrize(
    "kw, name",
    [
        (dict(a=0.3, b=0.3, h0=0.2), "a must be > b"),
        (dict(a=0.2, b=0.3, h0=0.2), "a must be > b"),
        (dict(a=0.5, b=0.0, h0=0.2), "b must be"),
        (dict(a=0.5, b=0.3, h0=0.0), "h0 must be"),
        (dict(a=0.5, b=0.3, h0=-1.0), "h0 must be"),
        (dict(a=0.5, b=0.3, h0=float("nan")), "h0 must be"),
        (dict(a=0.5, b=0.3, h0=0.2, gamma0=95.0), r"gamma0 must be in \(0, 90\)"),
        (dict(a=0.5, b=0.3, h0=0.2, gamma0=0.0), r"gamma0 must be in \(0, 90\)"),
        (dict(a=0.5, b=0.3, h0=0.2, gamma0=45.0), "inconsistent"),
        (dict(a=0.5, b=0.3, h0=0.2, m=0.0), "m must be"),
        (dict(a=0.5, b=0.3, h0=0.2, r_x=-0.1), "r_x must be"),
        (dict(a=0.5, b=0.3, h0=0.2, r_y=0.0), "r_y must be"),
        (dict(a=0.5, b=0.3, h0=0.2, r_z=0.0), "r_z must be"),
        (dict(a=0.5, b=0.3, h0=0.2, g_r=0.0), "g_r must be"),
    ],
)
def test_bad_parameters_name_the_parameter(kw, name):
    with pytest.raises(ValueError, match=name):
        PlatformParameters(**kw)


def test_time_conversion_eq1():
    p = PlatformParameters.paper()
    # eq. (1): tau = t sqrt(g/h0); sqrt(9.81/0.2) = 7.0036
    assert to_seconds(35.0, p) == pytest.approx(35.0 / math.sqrt(9.81 / 0.2))
    t = np.linspace(0, 3, 7)
    np.testing.assert_allclose(to_seconds(to_normalized(t, p), p), t, rtol=1e-15)
    assert to_normalized(1.0, p) == pytest.approx(math.sqrt(49.05))
