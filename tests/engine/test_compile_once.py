"""Compiled once per machine: processes that start at once compile a generated loop, and derive the model,
once between them.

Each generated loop costs 6 to 36 s to compile cold. Two fresh processes on an empty cache (a copy of
the package, so the repository's caches are untouched) run the same simulation at once; Numba's own
statistics say which of them compiled the loop (a cache miss) and which loaded it (a hit): one miss
between them, where each would otherwise have compiled it. The SymPy derivation (about 10 s cold) is
counted the same way, with a slow stand-in for it that logs each call.
"""
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

PROBE = (
    "import sys; from stewart import model, simulation; from stewart._engine import generate;"
    "sys.stdin.readline();"  # both processes imported: start together
    "simulation.simulate(model.paper_model(), T=0.05, dt=1e-3);"
    "run = generate.generic().run_linear;"
    "print(sum(run.stats.cache_misses.values()), sum(run.stats.cache_hits.values()))"
)


DERIVE_PROBE = """
import sys, time
import sympy as sp
from stewart import symbolic

def counted():  # stands in for the derivation: slow enough that, unlocked, both processes would run it
    with open(sys.argv[1], "a") as log:
        log.write("derived\\n")
    time.sleep(2)
    return {"A": sp.Matrix([[1, sp.Symbol("h0")]])}

symbolic.derive_linear = counted
sys.stdin.readline()  # both processes imported: start together
print(sp.srepr(symbolic.linear_coefficients()))
"""


def _two_at_once(tmp_path, code, *args):
    """Two fresh processes on a copy of the package with an empty cache, released together; their stdout."""
    shutil.copytree(ROOT / "stewart", tmp_path / "stewart", ignore=shutil.ignore_patterns("__pycache__"))
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "STEWART_"))}
    env["PYTHONPATH"] = str(tmp_path)
    env["XDG_CACHE_HOME"] = str(tmp_path / "cache")  # a copy outside a checkout caches its generated code there
    procs = [subprocess.Popen([sys.executable, "-c", code, *map(str, args)], env=env, cwd=tmp_path,
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    for p in procs:  # both imported (they read the line only then): go at once
        p.stdin.write("go\n")
        p.stdin.flush()
    outs = [p.communicate(timeout=900) for p in procs]
    assert all(p.returncode == 0 for p in procs), [err[-2000:] for _, err in outs]
    return [out for out, _ in outs]


def test_two_processes_at_once_compile_the_loop_once(tmp_path):
    misses, hits = zip(*(tuple(int(v) for v in out.split()) for out in _two_at_once(tmp_path, PROBE)))
    assert sum(misses) == 1 and sum(hits) == 1, (misses, hits)


def test_two_processes_at_once_derive_the_model_once(tmp_path):
    # pytest's workers each derived it cold at collection (tests built the derived model at import): 30 s of
    # both cores before the first test; now the second process waits for the first one's file and reads it
    log = tmp_path / "derivations.log"
    outs = _two_at_once(tmp_path, DERIVE_PROBE, log)
    assert log.read_text().count("derived") == 1
    assert outs[0] == outs[1] and "h0" in outs[0], outs


def test_a_sampled_wind_or_noise_reuses_the_loop_compiled_for_a_callable_one():
    # an array signal is stored read-only, and Numba types a read-only array apart: its chunks once reached the
    # loop as read-only views, and the same loop was compiled a second and a third time, cold, for them
    import numpy as np

    from stewart import model, simulation
    from stewart._engine import generate

    T, dt = 0.05, 1e-3
    t = np.arange(round(T / dt) + 1) * dt
    wind = np.column_stack([0.1 + 0.5 * np.sin(t), 0.1 + 0.5 * np.sin(t)])
    noise = 1e-4 * np.column_stack([np.sin(3 * t), np.cos(5 * t), np.sin(7 * t)])
    as_arrays = simulation.simulate(model.paper_model(), T=T, dt=dt, wind=wind, noise=noise)
    as_callables = simulation.simulate(model.paper_model(), T=T, dt=dt, wind=lambda s: np.interp(
        s, t, wind[:, 0])[:, None].repeat(2, axis=1), noise=lambda s: noise[np.rint(s / dt).astype(int)])
    assert np.array_equal(as_arrays.x, as_callables.x)  # the same samples either way
    run = generate.generic().run_linear
    assert run.signatures and not [s for s in run.signatures if "readonly" in str(s)], run.signatures
