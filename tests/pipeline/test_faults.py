"""Every fault of the output path and of the inputs ends one way: the reproduction untouched or wholly
replaced, no staging left, one clear line naming the cause.

Each test reproduces one fault found from a fresh clone (issue 18); the pipeline ones run on a copy of
the package with toy notebooks (``tests/pipeline/test_outputs.py``'s ``project`` fixture).
"""
import errno
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import nbformat
import numpy as np
import pytest

from stewart import paths
from stewart.reproduction import results
from test_outputs import _pipeline, _tree, project  # noqa: F401  (project is a fixture)

ROOT = Path(__file__).resolve().parents[2]


def _mount_tmpfs(where: Path, size: str) -> bool:
    where.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        return False
    return subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
                          capture_output=True).returncode == 0


@pytest.fixture()
def tmpfs(tmp_path):
    """A small tmpfs of its own (another filesystem than the repository's); skipped where mount is refused."""
    where = tmp_path / "tmpfs"
    if not _mount_tmpfs(where, "4m"):
        pytest.skip("mounting a tmpfs needs root and a mount namespace that allows it")
    yield where
    subprocess.run(["umount", "-l", str(where)], capture_output=True)


# --- one run, in process ------------------------------------------------------------------------------
def test_an_output_dir_on_another_filesystem_commits_and_leaves_no_staging(tmpfs, monkeypatch):
    assert os.stat(tmpfs).st_dev != os.stat(paths.ROOT).st_dev
    monkeypatch.setenv("STEWART_OUTPUT_DIR", str(tmpfs / "out"))
    run = results.start("01_observation", paths.notebook_defaults("01_observation"))
    run.write({"x": 1.0})
    run.commit()  # was: OSError [Errno 18] Invalid cross-device link, the staging left in build/staging
    assert json.loads((tmpfs / "out" / "results" / "01_observation.json").read_text())["results"]["x"] == 1.0
    assert not run.staging.exists() and not (tmpfs / "out" / ".staging").exists()


def test_an_unwritable_results_dir_is_refused_before_any_work_even_if_the_root_is_writable(tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    (out / "results").write_text("")  # a file where results/ should be: not writable, whoever runs
    monkeypatch.setenv("STEWART_OUTPUT_DIR", str(out))
    with pytest.raises(PermissionError, match=r"out/results is not writable"):
        results.start("07_noise_sensitivity", paths.notebook_defaults("07_noise_sensitivity"))
    assert not (out / "figures").exists() or not list((out / "figures").iterdir())


def test_a_commit_that_fails_half_way_puts_everything_back(tmp_path):
    src, dst = tmp_path / "stage", tmp_path / "dst"
    for rel, text in (("figures/a.png", "new a"), ("figures/b.png", "new b"), ("results/r.json", "new r")):
        (src / rel).parent.mkdir(parents=True, exist_ok=True)
        (src / rel).write_text(text)
    (dst / "figures").mkdir(parents=True)
    (dst / "figures" / "a.png").write_text("old a")
    (dst / "results").mkdir()
    (dst / "results" / "r.json").write_text("old r")
    (dst / "results" / "r.json").chmod(0o644)
    real = os.replace
    calls = []

    def failing(a, b):
        calls.append((a, b))
        if str(b).endswith("r.json") and "stage" in str(a) and ".backup-" not in str(a):
            raise OSError(errno.EIO, "injected failure on the results file")
        return real(a, b)

    try:
        os.replace = failing
        with pytest.raises(OSError, match="injected"):
            results.move_tree(src, dst)
    finally:
        os.replace = real
    assert (dst / "figures" / "a.png").read_text() == "old a" and not (dst / "figures" / "b.png").exists()
    assert (dst / "results" / "r.json").read_text() == "old r"
    assert sorted(p.name for p in src.rglob("*") if p.is_file()) == ["a.png", "b.png", "r.json"]  # back in staging


def test_outputs_get_the_usual_modes(tmp_path):
    old = os.umask(0o022)
    try:
        f = results.atomic_write(tmp_path / "results" / "x.json", "{}\n")
    finally:
        os.umask(old)
    assert (f.stat().st_mode & 0o777) == 0o644  # was 0600, from mkstemp


def test_concurrent_writers_of_one_cache_file_all_succeed(tmp_path):
    import threading

    f, errors = tmp_path / "linear-key.txt", []

    def writer(i):
        try:
            for _ in range(50):
                paths.atomic_write(f, f"writer {i}\n" * 200)
        except Exception as exc:  # was: FileNotFoundError in tmp.replace (one shared '.tmp' name)
            errors.append(exc)
    threads = [threading.Thread(target=writer, args=(i,)) for i in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors and re.fullmatch(r"(writer \d\n)+", f.read_text()) and not list(tmp_path.glob(".*tmp"))


def test_the_derivation_cache_is_written_through_a_unique_temporary_name(tmp_path, monkeypatch):
    import sympy as sp

    from stewart import symbolic

    monkeypatch.setattr(paths, "CACHE", tmp_path)
    monkeypatch.setattr(symbolic, "derive_linear", lambda: {"a": sp.Integer(3)})
    written = []
    real = paths.atomic_write
    monkeypatch.setattr(paths, "atomic_write", lambda f, text: written.append(f) or real(f, text))
    symbolic.linear_coefficients.cache_clear()
    try:
        assert symbolic.linear_coefficients() == {"a": 3}
        assert written and written[0].parent == tmp_path
        written[0].write_text("{'a': Integer(3")  # damaged: derived again, not a SyntaxError forever
        symbolic.linear_coefficients.cache_clear()
        assert symbolic.linear_coefficients() == {"a": 3} and len(written) == 2
    finally:
        symbolic.linear_coefficients.cache_clear()


@pytest.mark.parametrize("damage", ["truncated", "garbage", "hand-edited"])
def test_a_damaged_generated_module_is_written_again_and_said(damage, tmp_path, monkeypatch, capsys):
    from stewart._engine import generate

    monkeypatch.setattr(paths, "CACHE", tmp_path)
    stem = f"probe_{damage.replace('-', '_')}_{os.getpid()}"
    text = "VALUE = 1\n\n\ndef run():\n    return VALUE\n"
    assert generate.load_generated(stem, lambda: text).run() == 1
    f = tmp_path / f"{stem}.py"
    body = f.read_text()
    f.write_text({"truncated": body[: len(body) // 2], "garbage": "\x00\x01 not python",
                  "hand-edited": body.replace("VALUE = 1", "VALUE = 2")}[damage])
    sys.modules.pop(f"stewart_generated_{stem}")  # a later process
    assert generate.load_generated(stem, lambda: text).run() == 1
    assert f"{stem}.py does not match its checksum" in capsys.readouterr().err
    assert f.read_text() == body


# --- the report's inputs -------------------------------------------------------------------------------
def _report_tree(root: Path):
    from stewart.reproduction import report

    (root / "notebooks").mkdir(parents=True)
    src = root / "notebooks" / "00_a.ipynb"
    nbformat.write(nbformat.v4.new_notebook(), src)
    (root / "build" / "notebooks").mkdir(parents=True)
    nbformat.write(nbformat.v4.new_notebook(), root / "build" / "notebooks" / "00_a.ipynb")
    (root / "results").mkdir()
    claim = results.Claim("a claim", 1.0, 2.0)
    (root / "results" / "00_a.json").write_text(results.results_json("00_a", {}, [claim]))
    (root / "results" / "summary.md").write_text("# Paper vs reproduction\n")
    (root / "figures").mkdir()
    from PIL import Image

    pixels = np.random.default_rng(0).integers(0, 256, (30, 40, 3), dtype=np.uint8)
    Image.fromarray(pixels).save(root / "figures" / "fig_a.png")  # noise: a few kB, well beyond 100 bytes
    return report, [src], {src: [("fig_a", "caption")]}


def _results_with(root: Path, **changes) -> str:
    data = json.loads((root / "results" / "00_a.json").read_text())
    for key, value in changes.items():
        if key.startswith("claim_"):
            data["claims"][0][key[len("claim_"):]] = value
        else:
            data[key] = value
    return json.dumps(data)


@pytest.mark.parametrize("damage, named", [
    ("results/00_a.json:", "results/00_a.json is not valid JSON"),
    ("results/00_a.json:{", "results/00_a.json is not valid JSON"),
    ("results/00_a.json:[1]", "results/00_a.json is not this notebook's results file"),
    ("results/00_a.json:=claims=None", "results/00_a.json does not follow the results schema ('claims' is not a list)"),
    ("results/00_a.json:=claim_reproduced=abc", "claims[0].reproduced must be a number, got 'abc'"),
    ("results/00_a.json:=claim_log=1", "claims[0].log must be bool, got 1"),
    ("figures/fig_a.png:truncate", "figures/fig_a.png is not a whole PNG"),
    ("build/timings/reproduce.json:{oops", "build/timings/reproduce.json is not valid JSON"),
    ("results/summary.md", "results/summary.md is missing or empty"),
    ("figures/fig_a.png", "figures/fig_a.png is missing or not a PNG"),
    ("build/notebooks/00_a.ipynb:{\"cells\": [", "build/notebooks/00_a.ipynb is not a whole notebook"),
])
def test_the_report_refuses_damaged_inputs_by_name(damage, named, tmp_path):
    report, sources, figures = _report_tree(tmp_path)
    assert report.check_inputs(sources, figures, tmp_path) == {}
    rel, _, text = damage.partition(":")
    f = tmp_path / rel
    if text == "truncate":  # cut to 100 bytes: the signature intact, the pixels gone
        f.write_bytes(f.read_bytes()[:100])
    elif text.startswith("="):
        key, _, value = text[1:].partition("=")
        f.write_text(_results_with(tmp_path, **{key: {"None": None, "abc": "abc", "1": 1}[value]}))
    elif ":" in damage:
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(text)
    else:
        f.unlink()
    with pytest.raises(report.ReportInputError, match=re.escape(named) + r".*run make reproduce"):
        report.check_inputs(sources, figures, tmp_path)


def test_a_missing_summary_makes_the_reproduction_stale(tmp_path):
    from stewart.reproduction import executions

    report, sources, _ = _report_tree(tmp_path)
    for src in sources:  # the tree as a reproduction leaves it: each notebook's manifest
        executions.write_manifest(src.stem, executions.execution_key(src, tmp_path), tmp_path,
                                  [f"results/{src.stem}.json", f"build/notebooks/{src.name}"])
    assert report.stale(tmp_path) == []
    (tmp_path / "results" / "summary.md").unlink()
    assert report.stale(tmp_path) == ["summary"]


def test_make_report_with_a_corrupt_results_file_says_so_in_one_line(tmp_path):
    proj = tmp_path / "proj"
    shutil.copytree(ROOT / "stewart", proj / "stewart", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(ROOT / "notebooks", proj / "notebooks")
    shutil.copy(ROOT / "environment.lock", proj)
    for d in ("build/notebooks", "results", "figures"):
        (proj / d).mkdir(parents=True)
    for src in sorted((proj / "notebooks").glob("*.ipynb")):  # every input present and fresh ...
        nbformat.write(nbformat.v4.new_notebook(), proj / "build" / "notebooks" / src.name)
        (proj / "results" / f"{src.stem}.json").write_text(results.results_json(src.stem, {}))
    (proj / "results" / "summary.md").write_text("# Paper vs reproduction\n")
    (proj / "results" / "02_identification.json").write_text("")  # ... but one results file is empty
    env = dict(os.environ, PYTHONPATH=str(proj))
    # from a given tree (--from): a reproduction's own tree with a damaged output is stale instead, and rerun
    p = subprocess.run([sys.executable, "-m", "stewart.reproduction.report", "--from", str(proj)], cwd=proj, env=env,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 1 and "Traceback" not in p.stderr, p.stderr
    assert p.stderr.strip().splitlines() == [p.stderr.strip()]
    assert "results/02_identification.json is not valid JSON" in p.stderr or "figures/" in p.stderr


# --- the batch -----------------------------------------------------------------------------------------
def test_two_reproductions_are_byte_identical(project):  # noqa: F811
    nbs = ["notebooks/toy_a.ipynb", "notebooks/toy_b.ipynb"]
    digest = []
    for _ in range(2):
        assert _pipeline(project, "reproduce", *nbs)[0] == 0
        digest.append({k: hashlib.sha256(v).hexdigest() for k, v in _tree(project).items()
                       if k.startswith(("results/", "figures/"))})
    assert digest[0] == digest[1] and "results/summary.md" in digest[0]
    assert not (project / "results" / "timings.json").exists()  # wall times go to build/timings/
    timings = json.loads((project / "build" / "timings" / "reproduce.json").read_text())
    assert set(timings["wall_seconds"]) == {"toy_a", "toy_b"}


def test_a_misspelled_knob_is_refused_by_name_before_any_work(project):  # noqa: F811
    env = {k: v for k, v in os.environ.items() if not k.startswith(("STEWART_", "NUMBA_"))}
    env["PYTHONPATH"] = str(project)
    (project / "build").mkdir()
    p = subprocess.run([sys.executable, "-m", "papermill", "notebooks/toy_a.ipynb", "build/toy_a_out.ipynb", "-k",
                        "stewart", "-p", "valeu", "3.0", "--cwd", "notebooks"], cwd=project, env=env,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode != 0  # was: a warning, rc 0, and a commit into figures/ and results/ as a default run
    assert "valeu: not a parameter of notebooks/toy_a.ipynb" in p.stderr
    assert not (project / "figures").exists() and not (project / "results").exists()
    assert not (project / "build" / "runs").exists()


def _patch_move(project: Path, hook: str) -> None:
    """Run ``hook`` inside move_tree, after its first file moved (the copy of the package only)."""
    f = project / "stewart" / "reproduction" / "results.py"
    text = f.read_text()
    anchor = "            done.append((f, target, old))\n"
    assert anchor in text
    f.write_text(text.replace(anchor, anchor + f"            {hook}\n", 1))


def test_sigterm_during_the_final_move_lets_it_finish_whole(project):  # noqa: F811
    nbs = ["notebooks/toy_a.ipynb", "notebooks/toy_b.ipynb"]
    assert _pipeline(project, "reproduce", *nbs)[0] == 0
    nb = nbformat.read(project / "notebooks" / "toy_b.ipynb", 4)
    nb.cells[0].source = nb.cells[0].source.replace("value: float = 1.0", "value: float = 2.0")
    nbformat.write(nb, project / "notebooks" / "toy_b.ipynb")
    _patch_move(project, "os.kill(os.getpid(), 15) if len(done) == 1 and src.name == 'all' else None")
    rc, out, err = _pipeline(project, "reproduce", *nbs)
    assert rc == 128 + 15, err  # was: killed mid-move (rc 143 too), new copies beside old results, no INCOMPLETE
    assert "came during the final move, which completed" in err
    assert json.loads((project / "results" / "toy_b.json").read_text())["results"]["value"] == 2.0
    assert "value: float = 2.0" in (project / "build" / "notebooks" / "toy_b.ipynb").read_text()
    assert not (project / "results" / "INCOMPLETE").exists()
    assert not list((project / "build" / "staging").iterdir())


def test_a_final_move_that_fails_restores_the_old_reproduction(project):  # noqa: F811
    nbs = ["notebooks/toy_a.ipynb", "notebooks/toy_b.ipynb"]
    assert _pipeline(project, "reproduce", *nbs)[0] == 0
    good = _tree(project)
    nb = nbformat.read(project / "notebooks" / "toy_b.ipynb", 4)
    nb.cells[0].source = nb.cells[0].source.replace("value: float = 1.0", "value: float = 2.0")
    nbformat.write(nb, project / "notebooks" / "toy_b.ipynb")
    _patch_move(project, "(_ for _ in ()).throw(OSError(5, 'injected')) if len(done) == 3 and "
                         "src.name == 'all' else None")
    rc, out, err = _pipeline(project, "reproduce", *nbs)
    assert rc == 1 and "the final move failed" in err
    after = _tree(project)
    assert "the final move failed: injected" in after.pop("results/INCOMPLETE").decode()
    assert after == good
    assert not list((project / "build" / "staging").iterdir())


def _failing_toy_b(project: Path) -> None:
    nb = nbformat.read(project / "notebooks" / "toy_b.ipynb", 4)
    nb.cells[0].source = nb.cells[0].source.replace("fail: bool = False", "fail: bool = True")
    nbformat.write(nb, project / "notebooks" / "toy_b.ipynb")


def test_reproduce_under_an_output_dir_is_all_or_nothing_there(project, tmp_path):  # noqa: F811
    nbs = ["notebooks/toy_a.ipynb", "notebooks/toy_b.ipynb"]
    out = tmp_path / "elsewhere"
    (project / "build").mkdir()  # where the toy notebooks leave their marker files
    _failing_toy_b(project)
    rc, stdout, err = _pipeline(project, "reproduce", *nbs, STEWART_OUTPUT_DIR=str(out))
    assert rc == 1 and "INCOMPLETE: " in stdout, err
    # was: toy_a's figures and results in the output dir and toy_b's .staging/toy_b-* beside them
    left = sorted(str(f.relative_to(out)) for f in out.rglob("*") if f.is_file())
    assert [f for f in left if not f.endswith(".failed.ipynb")] == ["results/INCOMPLETE"], left
    assert "build/notebooks/toy_b.failed.ipynb" in left  # the failed notebook's copy, named as a failure
    assert not (project / "results").exists() and not (project / "figures").exists()
    nb = nbformat.read(project / "notebooks" / "toy_b.ipynb", 4)
    nb.cells[0].source = nb.cells[0].source.replace("fail: bool = True", "fail: bool = False")
    nbformat.write(nb, project / "notebooks" / "toy_b.ipynb")
    rc, stdout, err = _pipeline(project, "reproduce", *nbs, STEWART_OUTPUT_DIR=str(out))
    assert rc == 0, err
    # was: toy_a's and toy_b's results in the output dir, and a summary of neither in the repository's results/
    assert sorted(p.name for p in (out / "results").iterdir()) == ["summary.md", "toy_a.json", "toy_b.json"]
    assert (out / "build" / "notebooks" / "toy_a.ipynb").exists() and not (out / ".staging").exists()
    assert not (project / "results").exists() and not (project / "figures").exists()
    assert _pipeline(project, "reproduce", *nbs)[0] == 0  # the same reproduction, into the repository
    mine = {k: v for k, v in _tree(project).items() if k.startswith(("results/", "figures/"))}
    assert mine == {k: v for k, v in _tree(out).items() if k.startswith(("results/", "figures/"))}


def test_reproduce_help_is_help_and_touches_nothing(project):  # noqa: F811
    (project / "results").mkdir()
    (project / "results" / "INCOMPLETE").write_text("an earlier run's record\n")
    rc, out, err = _pipeline(project, "reproduce", "--help")
    assert rc == 0 and out.startswith("usage: python -m stewart.reproduction.pipeline reproduce"), err
    assert (project / "results" / "INCOMPLETE").read_text() == "an earlier run's record\n"  # was: overwritten
    rc, out, err = _pipeline(project, "reproduce", "notebooks/no_such.ipynb")
    assert rc == 1 and "not a notebook file: notebooks/no_such.ipynb" in err
    assert (project / "results" / "INCOMPLETE").read_text() == "an earlier run's record\n"
    rc, out, err = _pipeline(project, "--help")
    assert rc == 0 and all(c in out for c in ("reproduce", "params", "record", "strip", "clean-filter"))


def test_a_cause_outside_the_cells_reaches_incomplete(project):  # noqa: F811
    # papermill's own write of the executed copy fails with a full disk: no cell to name, so the cause must
    f = project / "stewart" / "reproduction" / "pipeline.py"
    text = f.read_text()
    anchor = "    os.replace(partial, dst)\n    return time.perf_counter() - t0\n"
    assert anchor in text
    f.write_text(text.replace(anchor, "    if src.stem == 'toy_b':\n        raise NotebookFailed(_describe_failure("
                              "OSError(28, 'No space left on device'), None, src.name))\n" + anchor))
    rc, out, err = _pipeline(project, "reproduce", "notebooks/toy_a.ipynb", "notebooks/toy_b.ipynb")
    assert rc == 1 and "No space left on device" in err
    first = (project / "results" / "INCOMPLETE").read_text().splitlines()[0]
    assert "outside the notebook's cells" in first and "No space left on device" in first, first


def test_a_full_disk_leaves_the_reproduction_and_says_where_incomplete_went(tmp_path):
    where = tmp_path / "disk"
    if not _mount_tmpfs(where, "16m"):
        pytest.skip("mounting a tmpfs needs root and a mount namespace that allows it")
    try:
        proj = where / "proj"
        shutil.copytree(ROOT / "stewart", proj / "stewart", ignore=shutil.ignore_patterns("__pycache__", "templates"))
        (proj / "notebooks").mkdir()
        from test_outputs import _toy_notebook

        for name in ("toy_a", "toy_b"):
            _toy_notebook(proj / "notebooks" / f"{name}.ipynb", name)
        assert _pipeline(proj, "reproduce", "notebooks/toy_a.ipynb", "notebooks/toy_b.ipynb")[0] == 0
        good = _tree(proj)
        nb = nbformat.read(proj / "notebooks" / "toy_b.ipynb", 4)
        nb.cells[0].source = nb.cells[0].source.replace("value: float = 1.0", "value: float = 2.0")
        nbformat.write(nb, proj / "notebooks" / "toy_b.ipynb")
        free = shutil.disk_usage(where).free
        with open(where / "filler", "wb") as f:  # leave a few kB: the figures cannot be staged
            f.write(b"\0" * max(0, free - 8192))
        rc, out, err = _pipeline(proj, "reproduce", "notebooks/toy_a.ipynb", "notebooks/toy_b.ipynb")
        assert rc == 1, err
        assert "Traceback" not in err and "No space left on device" in err, err
        assert "before any cell" not in err
        after = _tree(proj)
        after.pop("results/INCOMPLETE", None)  # written if it fitted; said on stderr if not
        if not (proj / "results" / "INCOMPLETE").exists():
            assert "could not write results/INCOMPLETE" in err
        assert after == good
        assert not [p for p in (proj / "build" / "staging").iterdir()]
        for failed in (proj / "build" / "notebooks").glob("*.failed.ipynb"):
            nbformat.read(failed, as_version=4)  # whole, or not kept at all
    finally:
        subprocess.run(["umount", "-l", str(where)], capture_output=True)


# --- inputs ----------------------------------------------------------------------------------------------
def test_records_of_a_diverged_lane_are_nan_from_its_divergence_on():
    from stewart.disturbances import SinusoidalWind
    from stewart.ensemble import simulate_ensemble
    from stewart.model import paper_model

    w = SinusoidalWind.paper()
    res = simulate_ensemble(paper_model(), [[0.15, -0.4, 0.2, 0.5, 0.35, 0.55]] * 3, T=12.0, dt=1e-3,
                            wind=[w, w.scaled(10.0), w], record_every=100)
    assert list(res.diverged) == [False, True, False]
    t, td = res.records["t"], res.t_diverged[1]
    for name in ("x", "xhat_third", "z_second", "g"):
        r = res.records[name]
        assert np.isfinite(r[[0, 2]]).all()
        assert np.isnan(r[1][t >= td]).all()  # was: zeros, or a run restarted from zero
        assert np.isfinite(r[1][t < td]).all()


def test_an_ensemble_too_large_for_the_memory_budget_is_refused_naming_n(monkeypatch):
    from stewart.ensemble import simulate_ensemble
    from stewart.model import paper_model

    monkeypatch.setenv("STEWART_MEMORY_BUDGET", str(int(0.5e9)))
    x0 = np.zeros((10**6, 6))
    with pytest.raises(ValueError, match=r"x0 holds N = 1000000 runs, which would take 2.7 GB"):
        simulate_ensemble(paper_model(), x0, T=1.0, dt=1e-3)  # was: 2.33 GB peak, no word
    with pytest.raises(ValueError, match=r"N = 1000 runs.*record_every"):
        simulate_ensemble(paper_model(), x0[:1000], T=35.0, dt=1e-4, record_every=1)


@pytest.mark.parametrize("N, per_run_wind, every, T", [(8000, False, None, 0.01), (8000, True, None, 0.01),
                                                    (1000, False, 1, 0.1), (1000, True, 10, 0.1)],
                         ids=["shared-wind", "winds-in-V", "records", "winds-in-V-records"])
def test_the_memory_estimate_is_the_measured_peak_within_ten_percent(N, per_run_wind, every, T):
    import tracemalloc

    from stewart import ensemble
    from stewart.model import paper_model
    from stewart.simulation import RunSpec

    model = paper_model()
    ensemble.simulate_ensemble(model, np.zeros((2, 6)), T=0.01, dt=1e-3)  # compiled and imported before measuring
    wind = ensemble.WindInV(0.6, 0.6, np.arange(N), 4) if per_run_wind else None
    x0 = np.zeros((N, 6))
    tracemalloc.start()
    try:
        res = ensemble.simulate_ensemble(model, x0, T=T, dt=1e-3, wind=wind, record_every=every)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    spec = RunSpec.build(model, T=T, dt=1e-3)
    estimate = ensemble.memory_estimate(N, spec.nsteps, every, sum(spec.record_widths()), ensemble.wind_bytes(wind))
    assert res.n == N and abs(estimate / peak - 1) <= 0.10, (estimate, peak)  # was: 1 kB a run short with winds in V


def test_executors_and_complex_states_are_refused_by_name():
    from stewart.ensemble import simulate_ensemble
    from stewart.model import paper_model
    from stewart.simulation import simulate

    with pytest.raises(TypeError, match=r"executor must be None or an executor with a submit\(\) method"):
        simulate_ensemble(paper_model(), np.zeros((2, 6)), T=1.0, dt=1e-3, executor=object())
    with pytest.raises(TypeError, match="x0 must be real"):
        simulate(paper_model(), T=1.0, dt=1e-3, x0=[0.1 + 5j, 0, 0, 0, 0, 0])
    with pytest.raises(TypeError, match="x0 must be real"):
        simulate_ensemble(paper_model(), np.zeros((2, 6)) + 1j, T=1.0, dt=1e-3)


@pytest.mark.parametrize("call, error, message", [
    ("monte_carlo(paper_model(), np.zeros((2, 6)), None, T=1.0, dt=1e-3, window=(0.5, 1.0), id_tol='1e-2')",
     TypeError, "id_tol must be a real number"),
    ("monte_carlo(paper_model(), np.zeros((2, 6)), None, T=1.0, dt=1e-3, window=(0.5, 1.0), id_tol=float('nan'))",
     ValueError, "id_tol must be a finite number > 0"),
    ("monte_carlo(paper_model(), np.zeros((2, 6)), None, T=1.0, dt=1e-3, window=(0.5, 1.0), id_tol=-1)",
     ValueError, "id_tol must be a finite number > 0"),
    ("explore_run(dt=0)", ValueError, r"dt must be in \(0, 10\)"),
    ("explore_run(T='10')", TypeError, "T must be a real number"),
    ("explore_run(T=float('nan'))", ValueError, "T must be a finite number > 0"),
    ("nonlinear_point(1.0, None)", TypeError, "K must be an array of numbers with shape"),
    ("monte_carlo_point(-1, mu=0.5, v0=0.6, w0=0.6)", ValueError, "i must be an integer >= 0"),
    ("sample_ball(0.5, -1)", ValueError, "n must be an integer >= 0"),
    ("sample_ball(-0.5, 3)", ValueError, "mu must be a finite number > 0"),
    ("alpha_axis_scan([0.1], T=0)", ValueError, "T must be a finite number > 0"),
    ("fit_slopes([1, 2], [1, -2])", ValueError, "ys must be positive"),
    ("error_point(1e-3, 'explicit')", ValueError, "scheme must be one of"),
])
def test_studies_check_their_arguments_before_any_work(call, error, message):
    from stewart import studies
    from stewart.model import paper_model

    ns = dict(vars(studies), paper_model=paper_model, np=np)
    with pytest.raises(error, match=message):
        eval(call, ns)
