"""The package installs from its wheel and works outside the checkout.

The wheel is built from this checkout (its templates ship as package data) and installed into a
scratch virtual environment (the lock's packages, then the wheel without dependencies). From a
directory outside the checkout, that environment imports stewart, runs one simulation (its compiled
code in the user's cache directory, here a scratch one), refuses to write an output without a root
(``STEWART_ROOT``), and with one builds the report of a small reproduction tree.
"""
import json
import os
import subprocess
import sys
import zipfile

import nbformat
import pytest

from stewart import paths
from stewart.reproduction import results

UV = paths.ROOT / "build" / "bootstrap" / "bin" / "uv"


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    if not UV.exists():
        pytest.skip("uv is built by the set-up (make kernel): build/bootstrap/bin/uv is missing")
    where = tmp_path_factory.mktemp("wheel")
    run = lambda *cmd: subprocess.run([str(c) for c in cmd], check=True, capture_output=True, text=True)  # noqa: E731
    run(UV, "build", "--wheel", "--no-build-isolation", "--python", sys.executable, "--out-dir", where / "dist",
        paths.ROOT)
    wheel = next((where / "dist").glob("stewart-*.whl"))
    venv = where / "venv"
    run(UV, "venv", "--quiet", "--python", sys.executable, venv)
    env = dict(os.environ, VIRTUAL_ENV=str(venv))
    subprocess.run([str(UV), "pip", "install", "--quiet", "--python", str(venv / "bin" / "python"), "--require-hashes",
                    "-r", str(paths.ROOT / "environment.lock")], check=True, env=env, capture_output=True)
    subprocess.run([str(UV), "pip", "install", "--quiet", "--python", str(venv / "bin" / "python"), "--no-deps",
                    str(wheel)], check=True, env=env, capture_output=True)
    return wheel, venv, where


def _python(venv, where, code, **extra):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("STEWART_", "PYTHONPATH", "NUMBA_"))}
    env.update(XDG_CACHE_HOME=str(where / "cache"), MPLBACKEND="agg", **extra)
    return subprocess.run([str(venv / "bin" / "python"), "-c", code], cwd=where, env=env, capture_output=True,
                          text=True, timeout=600)


def test_the_wheel_holds_the_package_and_its_templates(installed):
    wheel, _, _ = installed
    names = zipfile.ZipFile(wheel).namelist()
    assert "stewart/simulation.py" in names and "stewart/_engine/loop.py" in names
    assert any(n.startswith("stewart/reproduction/templates/report/") for n in names)  # was: left out, make report broke
    assert not any(n.startswith(("notebooks/", "tests/")) for n in names)


def test_installed_outside_the_checkout_it_simulates_and_refuses_an_output_without_a_root(installed):
    _, venv, where = installed
    p = _python(venv, where, "import stewart, stewart.paths as p; tr = stewart.simulate(stewart.paper_model(), T=1.0, "
                             "dt=1e-3); print(tr.x.shape, p.INSTALLED, str(p.CACHE).startswith(%r))" % str(where))
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["(1001,", "6)", "True", "True"]  # compiled into the scratch cache, not site-packages
    p = _python(venv, where, "from stewart.reproduction import results; results.start('00_model', {})")
    assert p.returncode != 0 and "installed outside a checkout" in p.stderr and "STEWART_ROOT" in p.stderr


def test_installed_it_builds_a_report_under_an_explicit_root(installed, tmp_path):
    _, venv, where = installed
    root = tmp_path / "root"
    for d in ("notebooks", "results", "figures", "build/notebooks"):
        (root / d).mkdir(parents=True)
    nb = nbformat.v4.new_notebook()
    nb.metadata["kernelspec"] = {"name": "stewart", "display_name": "Python (stewart)", "language": "python"}
    nb.cells = [nbformat.v4.new_markdown_cell("# 00 · A toy\n\nOne figure."),
                nbformat.v4.new_code_cell('run.savefig(fig, "fig_toy")')]
    nbformat.write(nb, root / "notebooks" / "00_toy.ipynb")
    nbformat.write(nb, root / "build" / "notebooks" / "00_toy.ipynb")
    (root / "results" / "00_toy.json").write_text(results.results_json("00_toy", {"x": 1.0},
                                                                       [results.Claim("a toy claim", 1.0, 1.0)]))
    (root / "results" / "summary.md").write_text(results.summary_text([root / "results" / "00_toy.json"]))
    from PIL import Image

    Image.new("RGB", (64, 48), "white").save(root / "figures" / "fig_toy.png")
    p = _python(venv, where, "import sys; from stewart.reproduction import report; sys.exit(report.main(['--from', %r]))" % str(root),
                STEWART_ROOT=str(root))
    assert p.returncode == 0, p.stderr
    index = root / "build" / "report" / "index.html"
    assert index.exists() and "a toy claim" in index.read_text() and (root / "build" / "report" / "00_toy.html").exists()
    assert json.loads((root / "results" / "00_toy.json").read_text())["notebook"] == "00_toy"


def test_installed_the_key_covers_the_installed_package_and_the_report_says_what_to_set(installed, tmp_path):
    _, venv, where = installed
    root = tmp_path / "root"
    (root / "notebooks").mkdir(parents=True)
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell("x = 1")]
    nbformat.write(nb, root / "notebooks" / "00_toy.ipynb")
    code = ("from pathlib import Path; from stewart.reproduction import executions; import stewart; "
            "print(executions.execution_key(Path(%r))); print(Path(stewart.__file__).parent)") % str(root / "notebooks" / "00_toy.ipynb")
    first = _python(venv, where, code, STEWART_ROOT=str(root))
    assert first.returncode == 0, first.stderr
    key, package = first.stdout.split()
    target = __import__("pathlib").Path(package) / "metrics.py"
    assert "site-packages" in package
    original = target.read_text()
    try:
        target.write_text(original + "\n# an edit of the installed package\n")
        second = _python(venv, where, code, STEWART_ROOT=str(root))
        assert second.stdout.split()[0] != key  # before, only <root>/environment.lock was hashed: the key stood still
    finally:
        target.write_text(original)
    p = _python(venv, where, "import sys; from stewart.reproduction import report; sys.exit(report.main([]))")
    assert p.returncode == 2 and "STEWART_ROOT" in p.stderr and "Traceback" not in p.stderr
