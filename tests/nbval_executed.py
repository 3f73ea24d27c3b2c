"""A pytest plugin for nbval in ``make test``: the notebooks' outputs in ``build/nbval``, their cells on
one worker, and their executed copies kept for the report.

* Only the notebooks' kernels see ``STEWART_OUTPUT_DIR=build/nbval`` (``STEWART_NBVAL_DIR``): it is
  set while nbval starts a kernel, so unit tests in the same run (and worker) do not inherit it.
* Under pytest-xdist with ``--dist loadgroup`` every cell of a notebook is in one group (one worker,
  in order: nbval keeps one kernel per notebook), and the notebooks and the slowest test modules
  start first, so that no long item is left for the end while the other worker idles.
* A notebook whose default run is heavy (``"heavy": true`` in its ``stewart`` metadata: notebook 09's
  paper-horizon searches, notebook 05's Monte Carlo of 12,000 runs) runs here at its test set
  (``stewart.test_parameters``), injected after its parameters cell as papermill injects it, and its
  checked cells are not compared (the summary names the notebooks that ran so): their recorded numbers
  are the paper-scale run's, which ``make reproduce`` compares cell by cell
  (:func:`stewart.reproduction.pipeline.checked_differences`). Every notebook still runs in ``make test``.
* nbval keeps what the cells printed and drew only to compare it; here each notebook whose every
  cell passed is written with those outputs to ``build/nbval/build/notebooks/<name>.ipynb``, and
  ``results/summary.md`` is collected there, so ``python -m stewart.reproduction.report --from build/nbval``
  builds the report from this run instead of executing every notebook once more. A notebook with
  a failing cell leaves no copy.
"""
from __future__ import annotations

from pathlib import Path

import os

import pytest

_FAILED: set = set()
_RAN: set = set()  # the items this process ran (an xdist worker collects every item, runs some)
#: Test modules that take the longest (kernels, fresh processes): scheduled first, with the notebooks.
SLOW_FIRST = ("test_parameter_runs.py", "test_stale_cache.py", "test_outputs.py", "test_faults.py", "test_notebook_filter.py",
              "test_wheel.py", "test_reproduce_cache.py",
              "test_ensemble.py", "test_nonlinear.py")


def _root() -> Path:
    from stewart import paths

    return paths.resolve(os.environ.get("STEWART_NBVAL_DIR", "build/nbval"))


def pytest_configure(config):
    from nbval import kernel

    start = kernel.RunningKernel.__init__

    def with_output_dir(self, *args, **kwargs):
        saved = os.environ.get("STEWART_OUTPUT_DIR")
        os.environ["STEWART_OUTPUT_DIR"] = str(_root())
        try:
            start(self, *args, **kwargs)
        finally:
            if saved is None:
                os.environ.pop("STEWART_OUTPUT_DIR", None)
            else:
                os.environ["STEWART_OUTPUT_DIR"] = saved
    kernel.RunningKernel.__init__ = with_output_dir

    from nbval import plugin

    collect = plugin.IPyNbFile.collect

    def gated_collect(self):  # nbval reads the notebook in collect(): a heavy one is read gated
        real = plugin.nbformat

        class Reader:
            def __getattr__(self, name):
                return getattr(real, name)

            @staticmethod
            def read(*args, **kwargs):
                return _gate(real.read(*args, **kwargs))
        plugin.nbformat = Reader()
        try:
            yield from collect(self)
        finally:
            plugin.nbformat = real
    plugin.IPyNbFile.collect = gated_collect


def _gate(nb):
    """A heavy notebook as ``make test`` runs it: its test set injected, its checked cells unchecked."""
    import nbformat

    from stewart.reproduction.pipeline import heavy

    if not heavy(nb):
        return nb
    own = nb.metadata["stewart"]
    at = next(i for i, c in enumerate(nb.cells) if "parameters" in c.metadata.get("tags", []))
    lines = ["# Parameters (make test: this heavy notebook at its test set; make reproduce checks its defaults)"]
    lines += [f"{k} = {v!r}" for k, v in own["test_parameters"].items()]
    cell = nbformat.v4.new_code_cell("\n".join(lines), metadata={"tags": ["injected-parameters"]})
    nb.cells.insert(at + 1, cell)
    for c in nb.cells:
        if c.cell_type == "code":
            c.source = c.source.replace("# NBVAL_CHECK_OUTPUT", "# (checked at its defaults by make reproduce)")
    return nb


def pytest_collection_modifyitems(config, items):
    from nbval.plugin import IPyNbCell

    def rank(item):
        if isinstance(item, IPyNbCell):
            return 0
        return 1 if Path(str(item.fspath)).name in SLOW_FIRST else 2
    for item in items:
        if isinstance(item, IPyNbCell):
            item.add_marker(pytest.mark.xdist_group(Path(str(item.fspath)).name))
    items.sort(key=rank)  # stable: a notebook's cells keep their order


def pytest_runtest_logreport(report):
    _RAN.add(report.nodeid)
    if report.failed:
        _FAILED.add(report.nodeid.split("::")[0])


def pytest_sessionfinish(session, exitstatus):
    import nbformat
    from nbval.plugin import IPyNbCell

    from stewart import paths
    from stewart.reproduction import pipeline, results

    root = _root()
    cells: dict = {}
    for item in session.items:
        if isinstance(item, IPyNbCell):
            cells.setdefault(item.parent, []).append(item)
    out = root / "build" / "notebooks"
    for nbfile, items in cells.items():
        if not any(i.nodeid in _RAN for i in items):
            continue  # another worker's notebook: its copy is that worker's to write
        target = out / Path(str(nbfile.fspath)).name
        ran = all(i.test_outputs is not None for i in items)
        if not ran or nbfile.nodeid in _FAILED or any(i.nodeid.split("::")[0] in _FAILED for i in items):
            target.unlink(missing_ok=True)
            continue
        for count, item in enumerate(items, 1):  # nbval's cells are the code cells, in order
            item.cell.outputs = [nbformat.from_dict(o) for o in item.test_outputs]
            item.cell.execution_count = count
        results.atomic_write(target, nbformat.writes(nbfile.nb) + "\n")
    if not hasattr(session.config, "workerinput") and (root / "results").is_dir():  # the controller, once
        sources = (paths.NOTEBOOKS / f"{r.stem}.ipynb" for r in sorted((root / "results").glob("*.json")))
        heavy = [src.stem for src in sources if src.is_file() and pipeline.heavy(nbformat.read(src, as_version=4))]
        at = f"; at their test sets: {', '.join(heavy)}" if heavy else ""
        results.write_summary(root, made_by=f"nbval in `make test` (the notebooks at their defaults{at})")


