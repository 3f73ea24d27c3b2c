"""A pytest plugin for ``make nbval``: keep the notebooks as nbval executed them, for the report.

nbval runs every cell of the clean source notebooks (defaults, outputs under ``STEWART_OUTPUT_DIR``)
but keeps what the cells printed and drew only to compare it. With ``-p tests.nbval_executed`` each
notebook whose every cell passed is written with those outputs to
``$STEWART_OUTPUT_DIR/build/notebooks/<name>.ipynb``, and ``results/summary.md`` is collected there,
so ``python -m stewart.report --from build/nbval`` builds the report from this run instead of
executing every notebook once more (``make reproduce``). A notebook with a failing cell leaves no copy.
"""
from __future__ import annotations

from pathlib import Path

_FAILED: set = set()


def _root() -> Path | None:
    from stewart import paths

    return paths.output_dir_from_env()


def pytest_runtest_logreport(report):
    if report.failed:
        _FAILED.add(report.nodeid.split("::")[0])


def pytest_sessionfinish(session, exitstatus):
    import nbformat
    from nbval.plugin import IPyNbCell

    from stewart import results

    root = _root()
    if root is None:
        return
    cells: dict = {}
    for item in session.items:
        if isinstance(item, IPyNbCell):
            cells.setdefault(item.parent, []).append(item)
    out = root / "build" / "notebooks"
    for nbfile, items in cells.items():
        name = Path(str(nbfile.fspath)).name
        target = out / name
        ran = all(i.test_outputs is not None for i in items)
        if not ran or nbfile.nodeid in _FAILED or any(i.nodeid.split("::")[0] in _FAILED for i in items):
            target.unlink(missing_ok=True)
            continue
        for count, item in enumerate(items, 1):  # nbval's cells are the code cells, in order
            item.cell.outputs = [nbformat.from_dict(o) for o in item.test_outputs]
            item.cell.execution_count = count
        results.atomic_write(target, nbformat.writes(nbfile.nb) + "\n")
    if not hasattr(session.config, "workerinput") and (root / "results").is_dir():  # the controller, once
        results.write_summary(root)

