"""Outputs are all-or-nothing and say what they are.

The pipeline tests run on a copy of the package in a temporary directory with two toy notebooks,
so the repository's own figures/ and results/ are never touched: a late failure and an interrupt
leave the previous reproduction byte-identical, a non-default run writes under build/runs/, and
``results/INCOMPLETE`` says what a partial reproduction is missing.
"""
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import nbformat
import pytest

from stewart import paths
from stewart.reproduction import results

ROOT = Path(__file__).resolve().parents[2]


# --- the Run object, in process --------------------------------------------------------------------
def test_a_run_that_fails_before_commit_leaves_the_destination_untouched(tmp_path, monkeypatch):
    monkeypatch.setenv("STEWART_OUTPUT_DIR", str(tmp_path / "out"))
    run = results.start("01_observation", paths.notebook_defaults("01_observation"))
    run.write({"x": 1.0})
    assert run.destination == tmp_path / "out"
    # staged only, on the destination's filesystem (out/.staging); figures/ and results/ were only proven writable
    assert not [f for d in ("figures", "results") for f in (tmp_path / "out" / d).rglob("*")]
    run.commit()
    data = json.loads((tmp_path / "out" / "results" / "01_observation.json").read_text())
    assert data["results"]["x"] == 1.0 and data["results"]["parameters"]["T"] == 35.0
    assert not run.staging.exists()


def test_non_default_parameters_go_to_their_own_run_directory(monkeypatch):
    monkeypatch.delenv("STEWART_OUTPUT_DIR", raising=False)
    monkeypatch.delenv("STEWART_STAGE_DIR", raising=False)
    p = paths.notebook_defaults("01_observation")
    dest, default = paths.destination("01_observation", p)
    assert (dest, default) == (paths.ROOT, True)
    p2 = dict(p, T=12.0)
    dest2, default2 = paths.destination("01_observation", p2)
    assert not default2 and dest2 == paths.RUNS / f"01_observation-{paths.parameters_hash(p2)}"
    assert paths.parameters_hash(dict(p, T=12)) == paths.parameters_hash(p2)  # 12 and 12.0 alike
    assert paths.parameters_hash(dict(p, T=13.0)) != paths.parameters_hash(p2)


def test_relative_output_dir_is_relative_to_the_repository_root(monkeypatch):
    monkeypatch.setenv("STEWART_OUTPUT_DIR", "build/some-out")
    monkeypatch.chdir(paths.NOTEBOOKS)  # where notebooks run
    assert paths.output_dir_from_env() == paths.ROOT / "build" / "some-out"


def test_unwritable_output_dir_is_refused_before_any_work(tmp_path, monkeypatch):
    if os.geteuid() == 0:
        blocker = tmp_path / "file"  # root writes anywhere: a path under a regular file cannot be created
        blocker.write_text("")
        target = blocker / "out"
    else:
        target = tmp_path / "ro"
        target.mkdir()
        target.chmod(0o500)
    monkeypatch.setenv("STEWART_OUTPUT_DIR", str(target))
    with pytest.raises(PermissionError, match="is not writable"):
        results.start("01_observation", paths.notebook_defaults("01_observation"))


def test_atomic_write_never_shows_a_partial_file(tmp_path):
    f = tmp_path / "r.json"
    results.atomic_write(f, json.dumps({"a": list(range(1000))}))
    seen = []

    def reader():
        for _ in range(2000):
            seen.append(json.loads(f.read_text()))  # never a JSONDecodeError

    import threading

    t = threading.Thread(target=reader)
    t.start()
    for i in range(300):
        results.atomic_write(f, json.dumps({"a": list(range(1000 + i))}))
    t.join()
    assert seen and all("a" in s for s in seen)
    assert not list(tmp_path.glob(".*.tmp"))


def test_a_failing_check_fails_the_run():
    with pytest.raises(results.CheckFailed, match="linearization"):
        results.require(False, "linearization check failed")


# --- the pipeline, on a copy of the project -------------------------------------------------------------
TOY = '''# toy notebook for tests/pipeline/test_outputs.py
'''


def _toy_notebook(path: Path, name: str, sleep_s: float = 0.0):
    nb = nbformat.v4.new_notebook()
    nb.metadata["kernelspec"] = {"name": "stewart", "display_name": "Python (stewart)", "language": "python"}
    params = nbformat.v4.new_code_cell("value: float = 1.0  # a knob\nfail: bool = False  # fail late\n"
                                       f"sleep: float = {sleep_s}  # seconds before the end\n"
                                       "deaf: bool = False  # ignore interrupts while asleep")
    params.metadata["tags"] = ["parameters"]
    nb.cells = [
        params,
        nbformat.v4.new_code_cell(f"import signal, time\nimport matplotlib\nmatplotlib.use('agg')\n"
                                  f"import matplotlib.pyplot as plt\nfrom stewart.reproduction import results\n"
                                  "def asleep():  # tells the test that the sleep has begun\n"
                                  f"    open({str(path.parent.parent / 'build' / ('asleep_' + name))!r}, 'w').close()\n"
                                  "def deaf_sleep(s):  # SIGINT ignored meanwhile (ipykernel restores its handler after the cell)\n"
                                  "    signal.signal(signal.SIGINT, signal.SIG_IGN)\n    asleep()\n    time.sleep(s)\n"
                                  f"run = results.start({name!r}, dict(value=value, fail=fail, sleep=sleep, deaf=deaf))"),
        nbformat.v4.new_code_cell("fig = plt.figure(); plt.plot([0, value]); run.savefig(fig, 'fig_' + run.notebook)"),
        nbformat.v4.new_code_cell("(asleep(), time.sleep(sleep)) if not deaf else deaf_sleep(sleep)\nif fail:\n    raise ValueError('late failure, on purpose')"),
        nbformat.v4.new_code_cell("run.write({'value': value})\nrun.commit()"),
    ]
    nbformat.write(nb, path)


@pytest.fixture()
def project(tmp_path):
    shutil.copytree(ROOT / "stewart", tmp_path / "stewart", ignore=shutil.ignore_patterns("__pycache__"))
    (tmp_path / "notebooks").mkdir()
    for name in ("toy_a", "toy_b"):
        _toy_notebook(tmp_path / "notebooks" / f"{name}.ipynb", name)
    return tmp_path


def _pipeline(project, *args, wait=True, **extra_env):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("STEWART_", "NUMBA_"))}
    env.update(extra_env)
    env["PYTHONPATH"] = str(project)
    cmd = [sys.executable, "-m", "stewart.reproduction.pipeline", *args]
    p = subprocess.Popen(cmd, cwd=project, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if not wait:
        return p
    out, err = p.communicate(timeout=600)
    return p.returncode, out, err


def _tree(project):
    """figures/, results/ and the executed copies that describe them."""
    return {str(f.relative_to(project)): f.read_bytes() for d in ("figures", "results", "build/notebooks")
            for f in sorted((project / d).rglob("*")) if f.is_file() and ".failed." not in f.name}


def test_reproduce_is_all_or_nothing_on_a_late_failure(project):
    nbs = ["notebooks/toy_a.ipynb", "notebooks/toy_b.ipynb"]
    rc, out, err = _pipeline(project, "reproduce", *nbs)
    assert rc == 0, err
    assert "summary: results/summary.md" in out.splitlines()[-1]
    good = _tree(project)
    assert "results/toy_a.json" in good and "figures/fig_toy_b.png" in good

    # toy_b now fails in its last-but-one cell, after saving its figure
    nb = nbformat.read(project / "notebooks" / "toy_b.ipynb", 4)
    nb.cells[0].source = nb.cells[0].source.replace("value: float = 1.0", "value: float = 2.0").replace(
        "fail: bool = False", "fail: bool = True")
    nbformat.write(nb, project / "notebooks" / "toy_b.ipynb")
    rc, out, err = _pipeline(project, "reproduce", *nbs)
    assert rc == 1
    lines = err.splitlines()  # the notebook, the failing cell's first line, the exception, the copy
    assert lines[0] == "FAILED toy_b.ipynb: cell 4: (asleep(), time.sleep(sleep)) if not deaf else deaf_sleep(sleep)"
    assert lines[1].strip() == "ValueError: late failure, on purpose"
    assert lines[2].strip() == "executed copy: build/notebooks/toy_b.failed.ipynb"
    assert re.match(r"INCOMPLETE: [01] of 2 notebooks reproduced; nothing moved", out.splitlines()[-1])
    after = _tree(project)
    incomplete = after.pop("results/INCOMPLETE").decode()
    assert after == good  # byte-identical: the new toy_a was not moved in either
    assert re.search(r"not reproduced: (toy_a, )?toy_b\n", incomplete)
    assert (project / "build" / "notebooks" / "toy_b.failed.ipynb").exists()


def _interrupt_toy_b_asleep(project, deaf=False, **extra_env):
    """Reproduce both toys with toy_b asleep in its last-but-one cell, SIGTERM it there: (rc, out, err)."""
    nbs = ["notebooks/toy_a.ipynb", "notebooks/toy_b.ipynb"]
    assert _pipeline(project, "reproduce", *nbs)[0] == 0
    good = _tree(project)
    nb = nbformat.read(project / "notebooks" / "toy_b.ipynb", 4)
    nb.cells[0].source = nb.cells[0].source.replace("sleep: float = 0.0", "sleep: float = 600.0").replace(
        "deaf: bool = False", f"deaf: bool = {deaf}")
    nbformat.write(nb, project / "notebooks" / "toy_b.ipynb")
    (project / "build" / "asleep_toy_b").unlink()  # the first run's
    p = _pipeline(project, "reproduce", *nbs, wait=False, **extra_env)
    deadline = time.time() + 120
    while not (project / "build" / "asleep_toy_b").exists():  # toy_b is in its sleep (deaf, if asked)
        assert time.time() < deadline and p.poll() is None
        time.sleep(0.2)
    p.send_signal(signal.SIGTERM)
    # toy_b sleeps 600 s: a pipeline that waited for the cell to end would hit this hang guard
    out, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    # two notebooks run at a time: toy_a may or may not have finished when the signal came
    assert re.match(r"INCOMPLETE: [01] of 2 notebooks reproduced; nothing moved", out.splitlines()[-1])
    after = _tree(project)
    assert re.search(r"interrupted during (toy_a, )?toy_b", after.pop("results/INCOMPLETE").decode())
    assert after == good
    return p.returncode, out, err


def test_reproduce_interrupted_changes_nothing_but_says_so(project):
    _interrupt_toy_b_asleep(project)


def test_a_kernel_that_ignores_the_interrupt_is_killed_after_the_grace(project):
    # the same state a lost interrupt leaves (ipykernel: "KeyboardInterrupt caught in kernel.", no reply)
    _, _, err = _interrupt_toy_b_asleep(project, deaf=True, STEWART_INTERRUPT_GRACE="2")
    assert re.search(r"kernel \d+ did not answer the interrupt within 2 s: killed", err), err


def test_papermill_run_with_other_parameters_writes_under_build_runs(project):
    assert _pipeline(project, "reproduce", "notebooks/toy_a.ipynb")[0] == 0
    good = _tree(project)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("STEWART_", "NUMBA_"))}
    env["PYTHONPATH"] = str(project)
    subprocess.run([sys.executable, "-m", "papermill", "notebooks/toy_a.ipynb", "build/toy_a_out.ipynb", "-k",
                    "stewart", "-p", "value", "3.0", "--cwd", "notebooks"], cwd=project, env=env, check=True,
                   capture_output=True)
    assert _tree(project) == good
    runs = list((project / "build" / "runs").glob("toy_a-*/results/toy_a.json"))
    assert len(runs) == 1 and json.loads(runs[0].read_text())["results"]["value"] == 3.0
