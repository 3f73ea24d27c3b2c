"""Nothing stale, nothing orphaned: what make reproduce records is what ran, and it leaves nothing behind.

Each test reproduces one fault that the code of 2026-12-24 (5e8efff) let through: an edit during a run
recorded under the old key, a notebook's renamed figure and a removed notebook's results kept, tags outside
the key, a .pyc served after an edit that kept its file's size and mtime, sizes and environment knobs
refused only after work began, damaged notebooks and caches, kernels' socket folders left in /tmp.
"""
import importlib
import importlib.util
import os
import py_compile
import sys

from pathlib import Path

import nbformat
import pytest

from test_outputs import _pipeline, _toy_notebook, project  # noqa: F401  (project is a fixture)

from stewart.reproduction import executions, pipeline

NBS = ["notebooks/toy_a.ipynb", "notebooks/toy_b.ipynb"]

def _with_cell(path: Path, code: str, at: int = -1):
    nb = nbformat.read(path, as_version=4)
    nb.cells.insert(at if at >= 0 else len(nb.cells) - 1, nbformat.v4.new_code_cell(code))
    nbformat.write(nb, path)

def test_a_run_whose_sources_changed_under_it_is_not_recorded(project):  # noqa: F811
    # the notebook edits the package while it runs, as a person saving a file during make reproduce does
    target = project / "stewart" / "metrics.py"
    _with_cell(project / "notebooks" / "toy_a.ipynb",
               f"p = {str(target)!r}\nopen(p, 'a').write('\\n# edited during the run\\n')")
    rc, out, err = _pipeline(project, "reproduce", *NBS)
    assert rc == 1 and "SOURCES CHANGED during the run" in err
    assert not (project / "results").exists() or not list((project / "results").glob("*.json"))
    assert "the sources changed during the run" in (project / "results" / "INCOMPLETE").read_text()

def test_a_notebooks_commit_replaces_its_earlier_outputs_and_a_removed_notebook_leaves(project):  # noqa: F811
    assert _pipeline(project, "reproduce", *NBS)[0] == 0
    assert (project / "figures" / "fig_toy_a.png").exists()
    nb = project / "notebooks" / "toy_a.ipynb"
    text = nb.read_text().replace("run.savefig(fig, 'fig_' + run.notebook)", "run.savefig(fig, 'renamed_' + run.notebook)")
    nb.write_text(text)  # the figure renamed in code
    assert _pipeline(project, "reproduce", *NBS)[0] == 0
    assert (project / "figures" / "renamed_toy_a.png").exists()
    assert not (project / "figures" / "fig_toy_a.png").exists() and not (project / "figures" / "fig_toy_a.pdf").exists()
    (project / "notebooks" / "toy_b.ipynb").unlink()  # a notebook removed: its claims and files go with it
    nb.write_text(text.replace("value: float = 1.0", "value: float = 2.0"))
    assert _pipeline(project, "reproduce", NBS[0])[0] == 0
    assert not (project / "results" / "toy_b.json").exists() and not (project / "figures" / "fig_toy_b.png").exists()
    assert "toy_b" not in (project / "results" / "summary.md").read_text()
    assert not (project / "build" / "notebooks" / "toy_b.key.json").exists()

def test_the_key_holds_the_tags_execution_obeys(tmp_path):
    nb = tmp_path / "n.ipynb"
    _toy_notebook(nb, "n")
    before = executions.execution_key(nb)
    book = nbformat.read(nb, as_version=4)
    book.cells[2].metadata["tags"] = ["skip-execution"]
    nbformat.write(book, nb)
    assert executions.execution_key(nb) != before

def test_bytecode_is_checked_against_its_source_not_its_mtime(tmp_path, monkeypatch):
    mod = tmp_path / "pkg_probe.py"
    mod.write_text("VALUE = 1\n")
    stamp = (mod.stat().st_atime, mod.stat().st_mtime)
    py_compile.compile(str(mod), invalidation_mode=py_compile.PycInvalidationMode.CHECKED_HASH)
    mod.write_text("VALUE = 2\n")  # the same size, the same mtime: a timestamp pyc would be served
    os.utime(mod, stamp)
    monkeypatch.syspath_prepend(str(tmp_path))
    sys.modules.pop("pkg_probe", None)
    assert importlib.import_module("pkg_probe").VALUE == 2
    # and the batch compiles the package so: every pyc of stewart/ checked-hash (flags 0b11 in its header)
    pipeline.checked_bytecode()
    pycs = list((executions.PACKAGE / "__pycache__").glob("simulation.*.pyc"))
    if pycs:  # a read-only installation writes none
        assert int.from_bytes(pycs[0].read_bytes()[4:8], "little") == 0b11
        assert pipeline.checked_bytecode() == 0  # current pycs are left alone, not rewritten each run
    # the header test itself: the checked pyc of the probe's old bytes is not checked against its new ones
    pyc = Path(importlib.util.cache_from_source(str(mod)))
    py_compile.compile(str(mod), invalidation_mode=py_compile.PycInvalidationMode.CHECKED_HASH)
    assert pipeline._checked_against(pyc, b"VALUE = 2\n") and not pipeline._checked_against(pyc, b"VALUE = 1\n")
    py_compile.compile(str(mod), invalidation_mode=py_compile.PycInvalidationMode.TIMESTAMP)
    assert not pipeline._checked_against(pyc, b"VALUE = 2\n")

def test_environment_knobs_are_refused_by_name_before_any_work(project, monkeypatch):  # noqa: F811
    for name, value in (("STEWART_JOBS", "-1"), ("STEWART_INTERRUPT_GRACE", "abc"), ("STEWART_MEMORY_BUDGET", "abc")):
        monkeypatch.setenv(name, value)
        with pytest.raises(ValueError, match=f"{name} must be"):
            pipeline.environment_knobs()
        monkeypatch.delenv(name)
        rc, out, err = _pipeline(project, "reproduce", *NBS, **{name: value})
        assert rc == 2 and f"{name} must be" in err and "Traceback" not in err
        assert not (project / "build" / "staging").exists() or not any((project / "build" / "staging").iterdir())

def test_sizes_are_refused_by_name_before_any_allocation(monkeypatch):
    from stewart import falsify
    from stewart.ensemble import sample_ball
    from stewart.model import paper_model

    with pytest.raises(ValueError, match=r"n = 1000000000 points .* memory budget"):
        sample_ball(0.5, 10**9)
    with pytest.raises(ValueError, match=r"n = 1000000000 points"):
        falsify.basin(paper_model(), 0.5, 10**9, T=1.0, dt=1e-2)

def test_a_damaged_notebook_is_named_in_one_line(project):  # noqa: F811
    nb = project / "notebooks" / "toy_a.ipynb"
    nb.write_text("<<<<<<< HEAD\n" + nb.read_text() + "=======\n>>>>>>> other\n")
    rc, out, err = _pipeline(project, "reproduce", *NBS)
    assert rc == 2 and "toy_a.ipynb: it holds merge-conflict markers" in err and "Traceback" not in err
    nb.write_text('{"cells": [')
    rc, out, err = _pipeline(project, "reproduce", *NBS)
    assert rc == 2 and "toy_a.ipynb: it is not a notebook's JSON" in err

def test_a_derivation_cache_edited_by_hand_is_not_used(tmp_path, monkeypatch, capsys):
    from stewart import paths, symbolic

    real = paths.CACHE / f"linear-{symbolic._cache_key()}.txt"
    symbolic.linear_coefficients()  # the cache exists (derived once per machine)
    monkeypatch.setattr(paths, "CACHE", tmp_path)
    tampered = tmp_path / real.name
    text = real.read_text()
    assert "Integer(1)" in text
    tampered.write_text(text.replace("Integer(1)", "Integer(2)", 1))  # an entry of A changed by hand
    out = symbolic.linear_coefficients.__wrapped__()
    assert "does not match its checksum: deriving again" in capsys.readouterr().err
    assert out["A"] == symbolic.linear_coefficients()["A"]  # the derivation's, not the edit's
    head, _, body = tampered.read_text().partition("\n")
    assert head.startswith("# sha256: ")  # written anew, whole, under its checksum

def test_a_run_leaves_no_kernel_sockets_behind(project):  # noqa: F811
    import shutil
    import tempfile

    # the batch's own TMPDIR (other tests' kernels come and go in the shared one), short: a socket's path has 107 bytes
    private = Path(tempfile.mkdtemp(prefix="sk-", dir="/tmp"))
    try:
        rc, out, err = _pipeline(project, "reproduce", *NBS, TMPDIR=str(private))
        assert rc == 0, err
        assert not list(private.glob("stewart-kernel-*"))
    finally:
        shutil.rmtree(private, ignore_errors=True)
