"""Compiled code follows every edit: a fresh process sees an edited kernel helper, and its revert.

Numba's on-disk cache checks only the file that defines a cached function. The engine is a folder of
files (stewart/_engine/), so an edit of any of them must reach the next process: its own cached
kernels are stamped with the hash of the whole folder (stewart._engine.sources), and every loop that
runs is a generated module (the generic and one-lane loops of stewart._engine.generate, the nonlinear
one) named by a hash that covers every file of it, the added observers' kernels included. The tests
edit a temporary copy of the package, so the repository's own caches are never touched.
"""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

PROBE = (
    "import numpy as np;"
    "from stewart import model, simulation, symbolic;"
    "from stewart._engine import generate, signals;"
    "tr = simulation.simulate(model.paper_model(), T=0.05, dt=1e-3);"
    "spec = simulation.RunSpec.build(model.paper_model(), T=0.05, dt=1e-3);"
    "inp = spec.kernel_inputs(); inp.run(generate.one_lane(inp.maps, 1), spec);"  # the one-lane loop too
    "one = float(abs(inp.records.zeq).max());"
    "assert one == float(abs(tr.estimates['second'].zeq).max()), one;"
    # a cached kernel of one file (signals) calling a helper of another (elementary.sign): Numba's own trap
    "d = signals.differentiate_explicit(np.array([0.0, 1.0, 1.0]), 0.1, np.array([1.0, 1.0]), False, np.empty((3, 2)));"
    "print(one, d[2, 1], symbolic._module_key())"
)


def _env(pkg: Path) -> dict:
    """A fresh process's environment for the copy ``pkg``: its own cache (a copy outside a checkout keeps its
    generated code in the user's cache directory, which the tests must neither fill nor read from)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env.update(PYTHONPATH=str(pkg), XDG_CACHE_HOME=str(pkg / "cache"))
    return env


def _run(pkg: Path, probe: str = PROBE):
    env = _env(pkg)
    out = subprocess.run([sys.executable, "-c", probe], env=env, cwd=pkg, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    *values, key = out.stdout.split()
    return (*(float(v) for v in values), key) if len(values) > 1 else (float(values[0]), key)


@pytest.fixture()
def package_copy(tmp_path):
    shutil.copytree(ROOT / "stewart", tmp_path / "stewart", ignore=shutil.ignore_patterns("__pycache__"))
    return tmp_path


@pytest.fixture(scope="module")
def edited_copy(tmp_path_factory):
    """One copy, and its cache, for the two edit tests: each edits a file and puts it back, so the second
    finds the unedited package's loops compiled by the first (about 20 s of cold compiles fewer) and
    compiles only what it is about (its observer's loops). A test that fails midway still restores its file."""
    pkg = tmp_path_factory.mktemp("edited")
    shutil.copytree(ROOT / "stewart", pkg / "stewart", ignore=shutil.ignore_patterns("__pycache__"))
    return pkg


@pytest.fixture()
def restored():
    """Yields ``keep(path)``: the file's bytes are kept now and written back when the test ends, however it ends."""
    kept = {}
    yield lambda f: kept.setdefault(f, f.read_bytes())
    for f, data in kept.items():
        f.write_bytes(data)


#: The two edit tests share :func:`edited_copy`, so they run on one worker, one after the other.
edit_test = pytest.mark.xdist_group("stale-cache-edits")


@edit_test
def test_an_edited_kernel_helper_and_its_revert_reach_the_next_process(edited_copy, restored):
    kernels = edited_copy / "stewart" / "_engine" / "elementary.py"
    restored(kernels)
    original = kernels.read_text()
    edited = original.replace("return 1.0 if e > 0.0 else (-1.0 if e < 0.0 else 0.0)",
                              "return 0.5 if e > 0.0 else (-0.5 if e < 0.0 else 0.0)")
    assert edited != original, "the probe edit no longer matches kernels.sign"

    before, d_before, key_before = _run(edited_copy)  # compiles and fills the copy's cache
    assert before == pytest.approx(1.1)  # the injection (11) is alpha_1 sign(e), alpha_1 = 1.1
    # one Euler step of the 2-level differentiator from z = (0, 0) at e = 1: z1 = k1 sign(e) dt = 0.1
    assert d_before == pytest.approx(0.1)
    assert list((edited_copy / "stewart" / "_engine" / "__pycache__").glob("signals.*.nbi")), "nothing was cached"

    kernels.write_text(edited)
    after_edit, d_edit, key_edit = _run(edited_copy)
    assert after_edit == pytest.approx(0.55)  # the edited sign is served, not the cached one
    assert d_edit == pytest.approx(0.05)  # in signals.py's cached kernel too, though its own file is unchanged
    assert key_edit != key_before  # and the nonlinear module is regenerated

    kernels.write_text(original)
    after_revert, d_revert, key_revert = _run(edited_copy)
    assert (after_revert, d_revert) == (pytest.approx(1.1), pytest.approx(0.1))  # the revert is served, not the edited cache
    assert key_revert == key_before


PROBE_OBSERVER = (
    "from stewart import model, simulation;"
    "from stewart._engine import generate;"
    "from stewart.observers import ExtendedHighGainObserver;"
    "obs = {'hg': ExtendedHighGainObserver(eps=0.1)};"
    "tr = simulation.simulate(model.paper_model(), T=0.05, dt=1e-3, observers=obs);"
    "spec = simulation.RunSpec.build(model.paper_model(), T=0.05, dt=1e-3, observers=obs);"
    "inp = spec.kernel_inputs(); inp.run(generate.one_lane(inp.maps, 1), spec);"  # the one-lane loop too
    "one = float(abs(inp.records.z_ehgo).max());"
    "assert one == float(abs(tr.estimates['hg'].z).max()), one;"
    "print(one, generate.generic().__name__)"
)


@edit_test
def test_an_edited_observer_equation_in_its_own_file_and_its_revert_reach_the_next_process(edited_copy, restored):
    # the added observer's equations live in their own file (stewart/_engine/high_gain.py): the loops that inline
    # them are generated modules named by a hash of that file too, so Numba's per-file cache cannot serve them stale
    own = edited_copy / "stewart" / "_engine" / "high_gain.py"
    restored(own)
    original = own.read_text()
    edited = original.replace("fma(dt * l3, e, x3)", "fma(dt * (2.0 * l3), e, x3)")
    assert edited != original, "the probe edit no longer matches high_gain.high_gain_step"

    before, module_before = _run(edited_copy, PROBE_OBSERVER)
    own.write_text(edited)
    after_edit, module_edit = _run(edited_copy, PROBE_OBSERVER)
    assert after_edit != before and module_edit != module_before  # the edited equation is served, in a new module
    own.write_text(original)
    after_revert, module_revert = _run(edited_copy, PROBE_OBSERVER)
    assert after_revert == before and module_revert == module_before


PROBE_KEYS = (
    "from stewart import symbolic;"
    "from stewart._engine import generate, signals, sources;"
    "stamp = signals.differentiate_explicit._cache._impl.locator.get_source_stamp();"
    "assert stamp == sources.digest(), 'a cached kernel is not stamped with the whole engine';"
    "print(stamp, generate._key(''), symbolic._module_key())"
)
ENGINE_FILES = sorted(p.name for p in (ROOT / "stewart" / "_engine").glob("*.py"))


def _keys(pkg: Path) -> list:
    """What a fresh process of ``pkg`` stamps its cached kernels with and names its generated modules by."""
    out = subprocess.run([sys.executable, "-c", PROBE_KEYS], env=_env(pkg), cwd=pkg, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout.split()


@pytest.fixture(scope="module")
def keys_as_committed(tmp_path_factory):
    """The keys of an unedited copy of the package (another folder than each test's: the revert test below
    shows that the keys depend on the files' bytes alone, so each edit is compared with these)."""
    pkg = tmp_path_factory.mktemp("unedited")
    shutil.copytree(ROOT / "stewart", pkg / "stewart", ignore=shutil.ignore_patterns("__pycache__"))
    return _keys(pkg)


@pytest.mark.parametrize("name", ENGINE_FILES)
def test_an_edit_of_any_engine_file_restamps_every_cached_kernel_and_renames_every_generated_module(
        package_copy, name, keys_as_committed):
    # what the two tests above show for sign and the high-gain step, for every file: any edit changes the stamp
    # of every cached kernel of the engine (Numba then recompiles them) and the names of the generated modules
    f = package_copy / "stewart" / "_engine" / name
    f.write_text(f.read_text() + "\n# an edit\n")
    edited = _keys(package_copy)
    assert len(edited) == len(keys_as_committed) == 3
    assert all(a != b for a, b in zip(keys_as_committed, edited)), (name, keys_as_committed, edited)


def test_an_edit_and_its_revert_give_the_keys_of_the_unedited_package(package_copy, keys_as_committed):
    # in another folder, after an edit was seen by a process and reverted: nothing but the bytes enters the keys
    f = package_copy / "stewart" / "_engine" / "elementary.py"
    original = f.read_text()
    f.write_text(original + "\n# an edit\n")
    assert _keys(package_copy) != keys_as_committed
    f.write_text(original)
    assert _keys(package_copy) == keys_as_committed
