"""``import stewart`` is the front door: fast, headless, and every name of its API resolves on use."""
import subprocess
import sys

import pytest

import stewart


def test_import_stewart_imports_nothing_else_of_ours():
    code = "import sys, stewart; print(sorted(m for m in sys.modules if m.startswith('stewart')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "['stewart']"  # and so no numba, no matplotlib: the rest is imported on use


@pytest.mark.parametrize("name", stewart.__all__)
def test_every_name_of_the_api_resolves(name):
    assert getattr(stewart, name) is not None


def test_the_api_is_the_modules_own_objects_and_a_short_run_works():
    from stewart import simulation

    assert stewart.simulate is simulation.simulate and stewart.falsify.__name__ == "stewart.falsify"
    tr = stewart.simulate(stewart.paper_model(), T=1.0, dt=1e-3)
    assert tr.x.shape == (1001, 6) and set(tr.estimates) == {"second", "third"}
    with pytest.raises(AttributeError, match="no attribute 'simulat'; its API: "):
        stewart.simulat
