"""make reproduce computes each notebook once: reused while its execution key holds, rerun when it changes.

On a copy of the package with toy notebooks (``tests/pipeline/test_outputs.py``'s ``project`` fixture): a second
reproduction runs nothing and changes no file; an edit under ``stewart/`` reruns them and makes the
report's inputs stale; ``--force`` reruns everything; a checked cell whose output changed fails the
reproduction by name, and ``make record`` takes its numbers from the run that found it.
"""
import json
import os

import nbformat

from stewart.reproduction import executions, pipeline
from test_outputs import _pipeline, _tree, project  # noqa: F401  (project is a fixture)

NBS = ["notebooks/toy_a.ipynb", "notebooks/toy_b.ipynb"]


def _stamps(root):
    """Every file of the reproduction with its bytes and modification time."""
    return {k: (v, os.stat(root / k).st_mtime_ns) for k, v in _tree(root).items()}


def test_a_second_reproduction_reuses_everything_and_changes_no_file(project):  # noqa: F811
    rc, out, err = _pipeline(project, "reproduce", *NBS)
    assert rc == 0, err
    assert all(executions.read_manifest(n, project)["outputs"] for n in ("toy_a", "toy_b"))
    before = _stamps(project)
    rc, out, err = _pipeline(project, "reproduce", *NBS)
    assert rc == 0, err
    assert out.count("reused: unchanged since its last run") == 2 and "all reused" in out
    assert _stamps(project) == before  # not a byte, not a modification time
    assert not (project / "results" / "INCOMPLETE").exists()


def test_an_edit_under_stewart_reruns_the_notebooks_and_makes_the_report_stale(project):  # noqa: F811
    from test_outputs import _toy_notebook

    for f in (project / "notebooks").glob("*.ipynb"):
        f.unlink()
    for name in ("01_toy", "02_toy"):  # named as the report's notebooks are (NN_*.ipynb)
        _toy_notebook(project / "notebooks" / f"{name}.ipynb", name)
    nbs = ["notebooks/01_toy.ipynb", "notebooks/02_toy.ipynb"]
    assert _pipeline(project, "reproduce", *nbs)[0] == 0
    check = ("import sys; sys.path.insert(0, {root!r}); from stewart.reproduction import report; from pathlib import Path; "
             "print(report.stale(Path({root!r})))").format(root=str(project))
    env = {k: v for k, v in os.environ.items() if not k.startswith("STEWART_")}
    import subprocess
    import sys

    stale = lambda: subprocess.run([sys.executable, "-c", check], cwd=project, env=env, capture_output=True,  # noqa: E731
                                   text=True, check=True).stdout.strip()
    assert stale() == "[]"
    f = project / "stewart" / "falsify" / "claims.py"
    f.write_text(f.read_text() + "\n# an edit\n")
    assert stale() == "['01_toy', '02_toy']"  # was: built from the old results, as their mtimes were newer
    rc, out, err = _pipeline(project, "reproduce", *nbs)
    assert rc == 0, err
    assert "reused:" not in out and "(2 run, 0 reused)" in out
    assert stale() == "[]"


def test_force_reruns_what_is_unchanged(project):  # noqa: F811
    assert _pipeline(project, "reproduce", *NBS)[0] == 0
    rc, out, err = _pipeline(project, "reproduce", "--force", *NBS)
    assert rc == 0, err
    assert "reused:" not in out and "(2 run, 0 reused)" in out


def _with_check(project, recorded: str):
    """toy_b with a checked cell printing its value, whose committed output says ``recorded``."""
    f = project / "notebooks" / "toy_b.ipynb"
    nb = nbformat.read(f, as_version=4)
    cell = nbformat.v4.new_code_cell("# NBVAL_CHECK_OUTPUT\nprint('value is', value)")
    cell.outputs = [nbformat.v4.new_output("stream", name="stdout", text=recorded)]
    cell.execution_count = 4
    nb.cells.insert(3, cell)
    nbformat.write(nb, f)


def _record(project, nb):
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if not k.startswith("STEWART_")}
    env["PYTHONPATH"] = str(project)
    p = subprocess.run([sys.executable, "-c", f"import sys; from stewart.reproduction import pipeline; sys.exit(pipeline.record([{nb!r}]))"],
                       cwd=project, env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    return p.stdout


def test_a_changed_checked_finding_fails_by_name_and_record_takes_it_without_a_run(project):  # noqa: F811
    _with_check(project, "value is 1.0\n")
    assert _pipeline(project, "reproduce", *NBS)[0] == 0  # the recorded finding holds
    good = _tree(project)
    f = project / "notebooks" / "toy_b.ipynb"  # the code changes the finding: value 2.0
    nb = nbformat.read(f, as_version=4)
    nb.cells[0].source = nb.cells[0].source.replace("value: float = 1.0", "value: float = 2.0")
    nbformat.write(nb, f)
    rc, out, err = _pipeline(project, "reproduce", *NBS)
    assert rc == 1 and "toy_a.ipynb" in out and "reused" in out
    assert "CHANGED toy_b.ipynb: checked cell 4 (print('value is', value)) printed" in err
    assert "'value is 2.0\\n'" in err and "'value is 1.0\\n'" in err  # what it printed, what is recorded
    after = _tree(project)
    assert "checked findings changed in toy_b" in after.pop("results/INCOMPLETE").decode()
    kept = sorted(k for k in after if ".changed." in k)  # the run that found it, named as such
    assert kept == ["build/notebooks/toy_b.changed.ipynb", "build/notebooks/toy_b.changed.key.json"]
    assert {k: v for k, v in after.items() if k not in kept} == good  # nothing moved
    assert "not run again" in _record(project, "notebooks/toy_b.ipynb")  # the numbers of the run that found it
    assert nbformat.read(f, as_version=4).cells[3].outputs[0]["text"] == "value is 2.0\n"
    rc, out, err = _pipeline(project, "reproduce", *NBS)
    assert rc == 0, err
    assert not (project / "results" / "INCOMPLETE").exists()
    # the held-back run is adopted, not run again: its outputs are those of value 2.0, and nothing is pending
    assert "toy_b.ipynb" in out and "adopted: the held-back run" in out and "(0 run, 1 reused, 1 adopted)" in out
    assert json.loads((project / "results" / "toy_b.json").read_text())["results"]["parameters"]["value"] == 2.0
    assert not (project / "build" / "staging" / "pending").exists()
    rc, out, err = _pipeline(project, "reproduce", *NBS)  # and it is then in place like any other
    assert rc == 0 and "all reused" in out, err


def test_a_held_back_run_is_not_adopted_once_its_key_is_outdated_or_its_findings_still_differ(project):  # noqa: F811
    _with_check(project, "value is 1.0\n")
    assert _pipeline(project, "reproduce", *NBS)[0] == 0
    f = project / "notebooks" / "toy_b.ipynb"
    nb = nbformat.read(f, as_version=4)
    nb.cells[0].source = nb.cells[0].source.replace("value: float = 1.0", "value: float = 2.0")
    nbformat.write(nb, f)
    assert _pipeline(project, "reproduce", *NBS)[0] == 1  # CHANGED: held back
    assert (project / "build" / "staging" / "pending" / "toy_b").is_dir()
    rc, out, err = _pipeline(project, "reproduce", *NBS)  # not recorded: the findings still differ, so it runs
    assert rc == 1 and "adopted" not in out and "CHANGED toy_b.ipynb" in err
    _record(project, "notebooks/toy_b.ipynb")
    (project / "stewart" / "extra_module.py").write_text("# an edit under stewart/: every key changes\n")
    rc, out, err = _pipeline(project, "reproduce", *NBS)
    assert rc == 0 and "adopted" not in out and "(2 run, 0 reused)" in out, err


def test_a_committed_finding_the_outputs_in_place_contradict_fails_the_reproduction(project):  # noqa: F811
    _with_check(project, "value is 1.0\n")
    assert _pipeline(project, "reproduce", *NBS)[0] == 0
    f = project / "notebooks" / "toy_b.ipynb"
    nb = nbformat.read(f, as_version=4)
    nb.cells[3].outputs[0]["text"] = "value is 3.0\n"  # the recorded number edited: the code (the key) is the same
    nbformat.write(nb, f)
    rc, out, err = _pipeline(project, "reproduce", *NBS)
    assert rc == 1 and out.count("reused:") == 2 and "CHANGED toy_b.ipynb: checked cell 4" in err
    assert "not run again" in _record(project, "notebooks/toy_b.ipynb")  # from the executed copy in place
    assert _pipeline(project, "reproduce", *NBS)[0] == 0


def test_checked_differences_compares_the_sanitized_text_cell_by_cell(tmp_path):
    def nb(text):
        out = nbformat.v4.new_notebook()
        c = nbformat.v4.new_code_cell("# NBVAL_CHECK_OUTPUT\nprint(x)")
        c.outputs = [nbformat.v4.new_output("stream", name="stdout", text=text)]
        out.cells = [nbformat.v4.new_code_cell("x = 1"), c]
        return out
    for name, text in (("src", "took 3.2 s (wall) and x = 0x7ff1\n"), ("ran", "took 9 ms (wall) and x = 0xab\n"),
                       ("other", "took 9 ms (wall) and x = 2\n")):
        nbformat.write(nb(text), tmp_path / f"{name}.ipynb")
    assert pipeline.checked_differences(tmp_path / "src.ipynb", tmp_path / "ran.ipynb") == []
    diff = pipeline.checked_differences(tmp_path / "src.ipynb", tmp_path / "other.ipynb")
    assert [(d[0], d[1], d[2]) for d in diff] == [("src", 2, "print(x)")]
    assert json.dumps(diff)  # plain data: said on the terminal and in INCOMPLETE


def test_heavy_notebooks_never_start_beside_each_other_and_light_ones_fill_the_slots():
    a, b, c, d, e = (pipeline.Path(f"{n}.ipynb") for n in "abcde")
    heavies = {b, d}
    # two free slots, nothing running: the first light one and the first heavy one, in order
    assert pipeline._startable([a, b, c, d, e], [], 2, heavies) == [a, b]
    # a heavy one running: the next heavy is passed over for the light ones behind it
    assert pipeline._startable([c, d, e], [b], 1, heavies) == [c]
    assert pipeline._startable([d, e], [b], 1, heavies) == [e]
    assert pipeline._startable([d], [b], 1, heavies) == []
    # only light ones running: a heavy one may start, but one at a time
    assert pipeline._startable([b, d, e], [a], 1, heavies) == [b]
    assert pipeline._startable([b, d, e], [], 3, heavies) == [b, e]
    assert pipeline._startable([a, c], [a], 0, heavies) == []


def test_the_notebooks_flagged_heavy_are_those_whose_default_run_fills_the_machine():
    flagged = {src.stem for src in sorted(pipeline.paths.NOTEBOOKS.glob("*.ipynb")) if pipeline.heavy(nbformat.read(src, as_version=4))}
    assert flagged == {"05_robustness", "09_worst_case", "10_platform"}
