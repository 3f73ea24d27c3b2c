"""Each notebook once more with its non-default parameter set (``make params``, here as tests of the pool).

A papermill run with the set must succeed, record exactly those parameters in its results, write
under ``build/runs/<notebook>-<hash>/`` and leave the reproduction (``figures/``, ``results/``) byte
for byte as it was.

``make test`` runs these notebooks once more in its Lab stage, with the same sets, and that test
checks the same of its run (``tests/browser/test_lab_in_chromium.py``). Where the Lab stage will run
(a browser is present: the Makefile sets ``STEWART_LAB_RUNS_TEST_SETS=1``), the suite leaves those runs
to it instead of doing each twice; the notebooks Lab keeps at their defaults
(:data:`stewart.reproduction.pipeline.LAB_AT_DEFAULTS`) are run here either way. Where the destination logic of a
non-default papermill run is tested on its own: ``tests/pipeline/test_outputs.py``.
"""
import os

import pytest

from stewart import paths
from stewart.reproduction import pipeline


@pytest.mark.parametrize("notebook", sorted(p.name for p in paths.NOTEBOOKS.glob("*.ipynb")))
def test_a_non_default_run_honours_its_parameters_and_leaves_the_reproduction(notebook, monkeypatch):
    if os.environ.get("STEWART_LAB_RUNS_TEST_SETS") == "1" and notebook not in pipeline.LAB_AT_DEFAULTS:
        pytest.skip("make test's Lab stage runs this test set and checks the same (tests/browser)")
    monkeypatch.delenv("STEWART_OUTPUT_DIR", raising=False)
    monkeypatch.delenv("STEWART_STAGE_DIR", raising=False)
    before = pipeline.reproduction_snapshot()
    seconds, where = pipeline.param_run(paths.NOTEBOOKS / notebook)
    assert where.parent == paths.RUNS and (where / "results" / f"{notebook.removesuffix('.ipynb')}.json").exists()
    assert pipeline.reproduction_snapshot() == before
    print(f"{notebook}: {seconds:.1f} s")
