"""The searches over a wind in V against a resonant tone found apart from them.

The held-out tone is one sine of full amplitude (|w| = w0) at omega = 2.605 on the x axis, phase 0.85
of a turn, x0 at 32 degrees in the plane (x1, x2): a grid of 9,216 runs over the angle, omega and the
phase in channel 1's plane (docs/performance.md, "The wind searches against a held-out tone") put the
least margin there. Each test bisects that tone's failure radius itself.
"""
import math

import numpy as np
import pytest

from stewart import falsify
from stewart.falsify.claims import OMEGA_MIN, channels, searched_wind
from stewart.model import LinearModel, paper_model

T, DT = 35.0, 1e-4
HELD_OUT = dict(theta=math.radians(32.0), omega=2.605, phase_x=0.85)


def held_out_tone(omega_max=20.0):
    """The held-out tone's direction and wind (in V by construction: ``searched_wind``)."""
    d = np.zeros(6)
    d[0], d[1] = math.cos(HELD_OUT["theta"]), math.sin(HELD_OUT["theta"])
    q = np.full((2, 3, 1), 0.0)
    q[:, 0, 0] = 1.0  # full amplitude on both axes
    q[:, 1, 0] = math.log(HELD_OUT["omega"] / OMEGA_MIN) / math.log(omega_max / OMEGA_MIN)
    q[0, 2, 0] = HELD_OUT["phase_x"]
    return d, searched_wind(q.ravel(), 0.6, 0.6, omega_max)


def held_out_radius(setup, lo=0.3, hi=0.6, rtol=1e-4):
    """The held-out tone's failure radius, by bisection (its lower end holds, its upper end fails)."""
    d, wind = held_out_tone()
    fails = lambda r: setup.margins(r * d[None], [wind])[0] < 0  # noqa: E731
    assert fails(hi) and not fails(lo)
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if fails(mid) else (mid, hi)
    return hi


def test_channels_are_the_blocks_of_A():
    assert [list(b) for b in channels(paper_model())] == [[0, 1], [2, 3], [4, 5]]  # eq. (31): three (x, xdot) pairs
    m = paper_model()
    A = np.asarray(m.A).copy()
    A[1, 2] = 0.1  # one coupling joins the first two channels
    joined = LinearModel(name="joined", A=A, B=m.B, C=m.C, Gw=m.Gw, Gwx=m.Gwx)
    assert [list(b) for b in channels(joined)] == [[0, 1, 2, 3], [4, 5]]
    with pytest.raises(TypeError, match="model must be a LinearModel"):
        channels("paper")


def test_the_held_out_tone_is_in_V():
    _, wind = held_out_tone()
    t = np.linspace(0.0, 2 * T, 200001)
    w = wind(t)
    assert np.abs(w).max() == pytest.approx(0.6, rel=1e-6)  # |w| <= w0, reached
    assert np.abs(wind.amplitude / wind.omega).max() <= 0.6 + 1e-12  # |v| <= v0


def test_worst_wind_finds_the_resonance_that_a_tone_shows_fails_inside_the_ball():
    # the issue's case: before the tones in the channels' planes, 1,664 runs ended at margin +4.98
    setup = falsify.ClaimSetup(model=paper_model(), T=T, dt=DT)
    d, wind = held_out_tone()
    assert setup.margins(0.55 * d[None], [wind])[0] < 0  # a counterexample exists at mu = 0.55
    s = falsify.worst_wind(setup, 0.55, budget=600, seed=0, stop_at_counterexample=True)
    assert s.counterexample and np.linalg.norm(s.x0) <= 0.55 + 1e-12
    assert setup.margins(s.x0[None], [s.wind])[0] == pytest.approx(s.margin)  # a rerun fails as the search says


def test_smallest_failure_radius_in_V_is_within_half_a_percent_of_the_held_out_tone():
    setup = falsify.ClaimSetup(model=paper_model(), T=T, dt=DT)
    r_held_out = held_out_radius(setup)
    r = falsify.smallest_failure_radius(setup, wind="V", budget=3000, seed=0)  # notebook 09's budget
    assert r.checked["above"] < 0 <= r.checked["below"]  # an upper bound, confirmed
    assert r.radius <= 1.005 * r_held_out
