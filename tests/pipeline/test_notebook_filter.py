"""Exploring in JupyterLab never dirties the committed notebooks (git's clean filter, set-up installed).

A temporary git repository holds a copy of a notebook with the project's ``.gitattributes`` and
the filter configured as the set-up configures it. Then the notebook is saved the way JupyterLab
saves it: run for real by a kernel, with other counts, images, widget state, cell and kernel
metadata, even other checked numbers. There must be nothing to commit. ``make record``'s path
(``STEWART_RECORD=1``) is the one way the checked numbers change.
"""
import io
import shutil
import subprocess
import sys

import nbformat
import pytest

from stewart import paths
from stewart.reproduction import pipeline


def _git(repo, *args, **kw):
    return subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True, text=True, **kw).stdout


@pytest.fixture
def repo(tmp_path):
    (tmp_path / "notebooks").mkdir()
    shutil.copy(paths.ROOT / ".gitattributes", tmp_path)
    shutil.copy(paths.NOTEBOOKS / "explore.ipynb", tmp_path / "notebooks")
    _git(tmp_path, "init", "-q")
    _git(tmp_path, "config", "user.email", "t@example.org")
    _git(tmp_path, "config", "user.name", "t")
    _git(tmp_path, "config", "filter.stewart-notebook.clean", f"{sys.executable} -m stewart.reproduction.pipeline clean-filter %f")
    _git(tmp_path, "add", ".")
    _git(tmp_path, "commit", "-qm", "clean")
    return tmp_path


@pytest.fixture(scope="module")
def executed():
    """The explorer notebook run for real by a kernel (once for this module); outputs go to build/."""
    import os

    from nbclient import NotebookClient

    nb = nbformat.read(paths.NOTEBOOKS / "explore.ipynb", as_version=4)
    old = os.environ.get("STEWART_OUTPUT_DIR")
    os.environ["STEWART_OUTPUT_DIR"] = "build/test-filter"
    try:
        NotebookClient(nb, kernel_name=pipeline.KERNEL, timeout=600, kernel_manager_class=pipeline.kernel_manager_class(),
                       resources={"metadata": {"path": str(paths.NOTEBOOKS)}}).execute()
    finally:
        os.environ.pop("STEWART_OUTPUT_DIR") if old is None else os.environ.__setitem__("STEWART_OUTPUT_DIR", old)
    return nb


def _lab_save(nb_path, executed, check_text=None):
    """Save the executed notebook with what JupyterLab adds to a saved file."""
    import copy

    nb = copy.deepcopy(executed)
    for k, cell in enumerate(nb.cells):
        cell.metadata.update(scrolled=True, collapsed=False, trusted=True)
        if cell.cell_type == "code":
            cell.execution_count = 40 + k
            if check_text is not None and pipeline.CHECK in cell.source:
                cell.outputs = [nbformat.v4.new_output("stream", name="stdout", text=check_text)]
    nb.metadata["widgets"] = {"application/vnd.jupyter.widget-state+json": {"state": {}, "version_major": 2}}
    nb.metadata["language_info"] = {"name": "python", "version": "3.99.0", "mimetype": "text/x-python"}
    nb.metadata["kernelspec"]["display_name"] = "Python 3 (ipykernel)"
    nbformat.write(nb, nb_path)
    return nb


def test_a_notebook_run_and_saved_in_lab_stays_clean(repo, executed):
    f = repo / "notebooks" / "explore.ipynb"
    nb = _lab_save(f, executed, check_text="axes drawn: 4\n")  # a session's other number must not land either
    widget = "application/vnd.jupyter.widget-view+json"
    assert any(widget in o.get("data", {}) for c in nb.cells for o in c.get("outputs", []))
    # git status may still list the file (its size changed: git does not filter to compare sizes),
    # but there is nothing to commit: no diff, and once added, nothing staged and a clean status
    assert _git(repo, "diff") == ""
    _git(repo, "add", ".")
    assert _git(repo, "diff", "--cached", "--stat") == ""
    assert _git(repo, "status", "--porcelain") == ""


def test_recording_is_the_way_checked_numbers_change(repo, executed):
    f = repo / "notebooks" / "explore.ipynb"
    _lab_save(f, executed, check_text="axes drawn: 4\n")
    subprocess.run(["git", "-C", str(repo), "add", "notebooks"], check=True, env={**__import__("os").environ,
                                                                                  "STEWART_RECORD": "1"})
    diff = _git(repo, "diff", "--cached")
    assert "+      \"axes drawn: 4\\n\"" in diff and "-      \"axes drawn: 9\\n\"" in diff
    # and only that: no image, no count but the fresh run's, no session metadata
    assert "image/png" not in diff and "3.99.0" not in diff and "scrolled" not in diff


def test_every_committed_notebook_is_a_fixed_point_of_the_filter(monkeypatch, capsys):
    # the filter as git runs it (a process, the notebook on stdin) for the first notebook; the same function
    # in this process for every notebook (a process each cost about 3 s of imports)
    first, *_ = notebooks = sorted(paths.NOTEBOOKS.glob("*.ipynb"))
    out = subprocess.run([sys.executable, "-m", "stewart.reproduction.pipeline", "clean-filter", str(first.relative_to(paths.ROOT))],
                         input=first.read_text(), capture_output=True, text=True, check=True, cwd=paths.ROOT).stdout
    assert out == first.read_text(), first.name
    monkeypatch.chdir(paths.ROOT)
    for f in notebooks:
        monkeypatch.setattr(sys, "stdin", io.StringIO(f.read_text()))
        assert pipeline.main(["clean-filter", str(f.relative_to(paths.ROOT))]) == 0
        assert capsys.readouterr().out == f.read_text(), f.name


def test_every_checked_cell_of_a_committed_notebook_records_what_it_printed():
    """A checked cell with no recorded output checks nothing under nbval (04's and 07's did, until make
    reproduce compared them with the paper-scale run): each must hold the output make record took."""
    empty = []
    for f in sorted(paths.NOTEBOOKS.glob("*.ipynb")):
        for k, cell in enumerate(c for c in nbformat.read(f, as_version=4).cells if c.cell_type == "code"):
            if pipeline.CHECK in cell.source and not any(o.get("text") or o.get("data") for o in cell.outputs):
                empty.append(f"{f.name} code cell {k}")
    assert not empty, f"checked cells without a recorded output (make record NOTEBOOKS=...): {empty}"


def test_the_set_up_installs_the_filter_in_a_fresh_clone_with_its_venv_as_made(tmp_path):
    # a fresh clone, its .venv made the way tools/setup_venv.py makes it (uv venv, or venv where uv cannot
    # run): bin/python is a symlink to the base interpreter, outside the clone (was: resolved, then skipped)
    import importlib.util
    import os
    import sysconfig

    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "-q", str(paths.ROOT), str(clone)], check=True)
    uv = paths.ROOT / "build" / "bootstrap" / "bin" / "uv"
    if uv.exists():
        subprocess.run([str(uv), "venv", "--quiet", "--python", sys.executable, str(clone / ".venv")], check=True)
    else:
        subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(clone / ".venv")], check=True)
    assert (clone / ".venv" / "bin" / "python").is_symlink()
    # the clone's venv sees this environment's packages and the clone's own stewart, as its editable install would
    site = next((clone / ".venv" / "lib").glob("python*/site-packages"))
    (site / "stewart-test.pth").write_text(f"{clone}\n{sysconfig.get_paths()['purelib']}\n")
    spec = importlib.util.spec_from_file_location("clone_setup_venv", clone / "tools" / "setup_venv.py")
    setup = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(setup)
    setup.install_git_filter(clone / ".venv")
    assert _git(clone, "config", "filter.stewart-notebook.clean").strip() == \
        ".venv/bin/python -m stewart.reproduction.pipeline clean-filter %f"
    # a notebook saved with outputs and counts, as Lab saves it: nothing to commit
    f = clone / "notebooks" / "explore.ipynb"
    nb = nbformat.read(f, as_version=4)
    for k, cell in enumerate(nb.cells):
        if cell.cell_type == "code" and pipeline.CHECK not in cell.source:
            cell.execution_count = 7 + k
            cell.outputs = [nbformat.v4.new_output("display_data", data={"image/png": "iVBORw0KGgo=", "text/plain": "x"})]
    nbformat.write(nb, f)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    rel = "notebooks/explore.ipynb"  # one path: a fresh clone's racily clean index would run the filter on every file
    assert _git(clone, "diff", "--stat", "--", rel, env=env) == ""
    _git(clone, "add", "--", rel, env=env)
    assert _git(clone, "diff", "--cached", "--stat", env=env) == ""  # git commit -a would commit nothing
    assert "image/png" in f.read_text()  # the file itself keeps what Lab saved
