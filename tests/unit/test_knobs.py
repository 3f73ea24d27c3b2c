"""Every notebook's knobs are checked before any work, types and values, naming the knob."""
import pytest

from stewart import knobs, paths
from stewart.parameters import PlatformParameters


def _defaults(nb):
    return paths.notebook_defaults(nb)


@pytest.mark.parametrize("nb, check", [("00_model", knobs.model), ("01_observation", knobs.observation),
                                       ("02_identification", knobs.identification),
                                       ("03_minmax_control", knobs.minmax_control),
                                       ("04_discretization", knobs.discretization),
                                       ("05_robustness", knobs.robustness), ("06_nonlinear", knobs.nonlinear),
                                       ("explore", knobs.explore)])
def test_the_defaults_pass_and_are_recorded_as_given(nb, check):
    d = _defaults(nb)
    out = check(**d)
    assert set(out) == set(d) and paths.is_default(nb, out)


@pytest.mark.parametrize("nb, check, change, error, match", [
    ("03_minmax_control", knobs.minmax_control, dict(structure="nosuch"), ValueError, "structure must be one of"),
    ("05_robustness", knobs.robustness, dict(n_samples=0), ValueError, "n_samples must be an integer >= 1, got 0"),
    ("05_robustness", knobs.robustness, dict(n_samples=10.5), TypeError, "n_samples must be an integer, got float"),
    ("05_robustness", knobs.robustness, dict(scheduler="localhost:8786"), ValueError, "scheduler must be None"),
    ("00_model", knobs.model, dict(fd_step=0.0), ValueError, r"fd_step must be in \(0, 0.01\), got 0.0"),
    ("01_observation", knobs.observation, dict(p=-1.0), ValueError, r"p must be in \(0, 1\)"),
    ("01_observation", knobs.observation, dict(T="12"), TypeError, "T must be a real number, got str"),
    ("01_observation", knobs.observation, dict(T=1.0, dt=0.3, window=[0.5, 1.0]), ValueError, "T must be a whole number"),
    ("01_observation", knobs.observation, dict(window=[6.0, 90.0]), ValueError, r"window must lie in \[0, 35\]"),
    ("02_identification", knobs.identification, dict(taus=[1e-5]), ValueError, r"taus\[0\] must be > dt"),
    ("04_discretization", knobs.discretization, dict(schemes=["rk4"]), ValueError, r"schemes\[0\] must be one of"),
    ("06_nonlinear", knobs.nonlinear, dict(scales="1.0"), TypeError, "scales must be a list"),
    ("explore", knobs.explore, dict(compensate="yes"), TypeError, "compensate must be True or False"),
])
def test_bad_knobs_are_refused_naming_them(nb, check, change, error, match):
    with pytest.raises(error, match=match):
        check(**dict(_defaults(nb), **change))


def test_platform_parameters_refuse_strings():
    with pytest.raises(TypeError, match="m must be a real number, got str '3'"):
        PlatformParameters(a=0.5, b=0.3, h0=0.2, m="3")
    assert isinstance(PlatformParameters(a=0.5, b=0.3, h0=0.2, m=3).m, float)
