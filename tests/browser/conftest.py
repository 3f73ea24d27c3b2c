"""JupyterLab and the report in headless Chromium (Debian's chromium and chromium-driver, via selenium).

``make test-browser`` runs these, on two workers (pytest-xdist), each with its own Lab server, browser
and work directory. Nothing here downloads a browser: the driver is ``/usr/bin/chromedriver`` and the
browser ``/usr/bin/chromium``. The Lab server serves a copy of the notebooks (Lab saves what it runs),
each with its non-default test parameter set injected after its parameters cell as papermill injects
it (the explorer keeps its defaults, which its slider test starts from): nbval has just run every
notebook with its defaults, and what Lab adds (every cell run, every picture shown, no error on
screen) does not depend on the parameters. Their outputs go under ``build/browser/``; server and
browser are stopped at the end, also on failure. Screenshots go to ``build/screenshots/``.
"""
from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from stewart import paths
from stewart.reproduction import lab, pipeline

CHROMIUM = Path(os.environ.get("STEWART_CHROMIUM", "/usr/bin/chromium"))
CHROMEDRIVER = Path(os.environ.get("STEWART_CHROMEDRIVER", "/usr/bin/chromedriver"))
SCREENSHOTS = paths.BUILD / "screenshots"
WORK = paths.BUILD / "browser" / (os.environ.get("PYTEST_XDIST_WORKER") or "main")
#: Notebooks Lab runs at their defaults: the explorer's slider test moves from them.
AT_DEFAULTS = pipeline.LAB_AT_DEFAULTS


def _with_test_parameters(notebook: Path) -> None:
    """Inject the notebook's non-default test set after its parameters cell (papermill's own injection)."""
    import json

    import nbformat
    from papermill.iorw import load_notebook_node
    from papermill.parameterize import parameterize_notebook

    table = json.loads(pipeline.TEST_PARAMETERS_FILE.read_text())
    nb = load_notebook_node(str(notebook))  # as papermill reads it (every cell given its tags list)
    nb = parameterize_notebook(nb, pipeline.test_parameters(notebook, table), kernel_name="stewart", language="python")
    nbformat.write(nb, notebook)


#: Tests that take long whatever the notebook (the explorer's slider test: 25-33 s), started first after the
#: longest notebook's run.
LONG = ("test_the_explorer_redraws_in_place",)
#: The notebook whose test set takes longest in Lab (notebook 09's searches on a LocalCluster: 60-87 s; the
#: others 12-28 s). Not "heavy" as such: notebook 05 is heavy at its defaults, light at its test set.
LONGEST_NOTEBOOK = "09_worst_case.ipynb"


def _longest_first(item) -> int:
    """0 for the longest notebook's run, 1 for a long test, 2 for the rest (12-28 s each)."""
    name = getattr(item, "callspec", None) and item.callspec.params.get("name")
    if name == LONGEST_NOTEBOOK:
        return 0
    return 1 if item.originalname in LONG else 2


def pytest_collection_modifyitems(config, items):
    # the longest first, so that none starts last while the other worker idles (it was 19 s of the Lab stage).
    # pytest-xdist hands each worker its first two items as one chunk: notebook 09's run and then the explorer's
    # slider test on one worker, one after the other, so the explorer's latency is measured beside light
    # notebooks, not beside notebook 09's cluster on both cores (median 0.51 s then, against 0.33-0.40 s)
    items.sort(key=_longest_first)  # stable: the rest keep their order
    if CHROMIUM.exists() and CHROMEDRIVER.exists():
        return
    if os.environ.get("STEWART_REQUIRE_BROWSER") == "1":
        raise pytest.UsageError(f"browser tests required but {CHROMIUM} or {CHROMEDRIVER} is missing")
    skip = pytest.mark.skip(reason=f"no {CHROMIUM} / {CHROMEDRIVER}")
    for item in items:
        item.add_marker(skip)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="session")
def screenshots():
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    return SCREENSHOTS


@pytest.fixture(scope="session")
def lab_server():
    """JupyterLab as ``make lab`` starts it, on a free port with a random token, serving a copy."""
    shutil.rmtree(WORK, ignore_errors=True)
    root = WORK / "notebooks"
    shutil.copytree(paths.NOTEBOOKS, root)
    for nb in sorted(root.glob("*.ipynb")):
        if nb.name not in AT_DEFAULTS:
            _with_test_parameters(nb)
    argv, env, url = lab.command(port=_free_port(), root=root, python=sys.executable)
    env = dict(env, STEWART_OUTPUT_DIR=str((WORK / "out").relative_to(paths.ROOT)),
               JUPYTERLAB_WORKSPACES_DIR=str(WORK / "workspaces"), JUPYTER_RUNTIME_DIR=str(WORK / "runtime"))
    log = open(WORK / "lab.log", "w")
    proc = subprocess.Popen(argv, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    base, token = url.split("/lab?token=")
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                urllib.request.urlopen(f"{base}/api/status?token={token}", timeout=2)
                break
            except OSError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"JupyterLab did not start: see {WORK / 'lab.log'}")
                time.sleep(0.3)
        yield dict(base=base, token=token, root=root, proc=proc, out=WORK / "out",
                   before=pipeline.reproduction_snapshot())
    finally:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=20)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            os.killpg(proc.pid, signal.SIGKILL)
        log.close()


@pytest.fixture(scope="session")
def driver():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = str(CHROMIUM)
    for a in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1400,1000",
              "--disable-gpu", "--no-first-run", "--disable-extensions"):
        opts.add_argument(a)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    d = webdriver.Chrome(options=opts, service=Service(executable_path=str(CHROMEDRIVER)))
    try:
        yield d
    finally:
        d.quit()
