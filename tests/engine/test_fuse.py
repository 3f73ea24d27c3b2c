"""The fused loop of a block of lanes (stewart._engine.fuse): the generic loop's numbers to the bit, and a
fusion that refuses what it cannot prove.

The rules are checked against an independent truth: each small program below runs in plain Python
before and after :func:`fuse_passes`, and a fused program must leave every array and local as the
original does; a program that breaks a rule must stay apart, with the reason named.
"""
from __future__ import annotations

import ast
import textwrap

import numpy as np
import pytest

from stewart import _engine as kernels
from stewart import disturbances, ensemble, runner, simulation
from stewart._engine.fuse import fuse_passes, fused_lanes_source
from stewart.control import paper_gains
from stewart.model import derived_model, paper_model
from stewart.observers import ExtendedHighGainObserver

PAPER = paper_model()
L = 4


def _fused(src: str):
    tree = ast.parse(textwrap.dedent(src))
    body, log = fuse_passes(tree.body, L)
    passes = sum(1 for n in ast.walk(ast.Module(body, [])) if isinstance(n, ast.For))
    return ast.unparse(ast.fix_missing_locations(ast.Module(body, []))), passes, log


def _run(code: str, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    env = {"A": rng.standard_normal(4 * L), "B": rng.standard_normal(4 * L), "k": 3, "t": 0.0, "w": 0}
    exec(code, {"max": max, "abs": abs}, env)
    return env


#: Programs whose passes may run as one: lane-wise rows, a private local, an integer max, a guard.
FUSABLE = {
    "rows of the lane": """
        for l in range(4):
            A[8 + l] = B[l] * 2.0
        for l in range(4):
            B[4 + l] = A[8 + l] + B[l]
    """,
    "a private local": """
        for l in range(4):
            t = A[l] * 3.0
            B[l] = t - 1.0
        for l in range(4):
            t = B[l] + A[4 + l]
            A[12 + l] = t * t
    """,
    "an integer max reduction": """
        w = 0
        for l in range(4):
            A[l] = A[l] * 0.5
        for l in range(4):
            w = max(w, int(abs(A[l]) * 1000) & 4095)
    """,
    "a guarded pass, unswitched": """
        for l in range(4):
            A[l] = A[l] + 1.0
        if k > 2:
            for l in range(4):
                B[l] = A[l] * B[4 + l]
    """,
}

#: Programs whose passes may not run as one, and the reason each must give.
APART = {
    "an element of another lane": ("""
        for l in range(4):
            A[l] = B[l] * 2.0
        for l in range(4):
            B[l] = A[1 + l]
    """, "is not its lane's element"),
    "a fixed element of a written array": ("""
        for l in range(4):
            A[l] = B[l] * 2.0
        for l in range(4):
            B[4 + l] = A[3]
    """, "written at a lane's element and read at a fixed one"),
    "an element every lane writes": ("""
        for l in range(4):
            A[l] = B[l]
        for l in range(4):
            A[0] = B[l]
    """, "is written by every lane"),
    "a local carried from the pass before": ("""
        for l in range(4):
            t = A[l]
        for l in range(4):
            B[l] = t
    """, "is read before a pass assigns it"),
    "a local read after the passes": ("""
        for l in range(4):
            A[l] = B[l]
        for l in range(4):
            t = A[l] * 2.0
        B[0] = t
    """, "is read after the passes"),
    "a condition on a reduction of the pass before": ("""
        w = 0
        for l in range(4):
            w = max(w, int(abs(A[l]) * 1000) & 4095)
        if w > 100:
            for l in range(4):
                B[l] = A[l]
    """, "a pass assigns what the condition reads"),
    "a call that may write memory": ("""
        for l in range(4):
            A[l] = B[l]
        for l in range(4):
            B[l] = np.dot(A, B)
    """, "is not known to write no memory"),
}


@pytest.mark.parametrize("name", FUSABLE)
def test_passes_that_may_run_as_one_do_and_leave_every_value_as_before(name):
    code, passes, log = _fused(FUSABLE[name])
    original = textwrap.dedent(FUSABLE[name])
    assert log == [], log
    before = ast.parse(original)
    n_before = sum(1 for n in ast.walk(before) if isinstance(n, ast.For))
    if name == "a guarded pass, unswitched":
        assert passes == 2 and code.count("if k > 2") == 1  # both variants: with the guarded pass, without
        for k in (1, 3):
            a, b = _run(original.replace("k > 2", f"{k} > 2")), _run(code.replace("k > 2", f"{k} > 2"))
            for key in ("A", "B"):
                np.testing.assert_array_equal(a[key], b[key])
        return
    assert passes == 1 < n_before
    a, b = _run(original), _run(code)
    for key in ("A", "B", "t", "w"):
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


@pytest.mark.parametrize("name", APART)
def test_passes_that_may_not_run_as_one_stay_apart_and_say_why(name):
    src, reason = APART[name]
    code, passes, log = _fused(src)
    assert passes == 2
    assert any(reason in why for why in log), log


# --- the generated loop against the generic one --------------------------------------------------------
def _block(model, x0, *, fused: bool, T=2.0, dt=1e-3, **kw):
    """The raw outputs of one block of FUSED_LANES runs through the fused loop or the generic loop."""
    spec = simulation.RunSpec.build(model, x0=x0[0], memory_budget_bytes=1 << 62, T=T, dt=dt,
                                    **{k: v for k, v in kw.items() if k not in ("wind", "noise", "every", "metrics")})
    klo, khi = ensemble._window_steps((T / 2, T), dt, spec.nsteps)
    n = len(x0)
    winds, noises = ensemble._winds(kw.get("wind"), n), ensemble._noises(kw.get("noise"), n)
    take = ensemble._Take(1e-2, klo, khi, kw.get("every"), kw.get("metrics", "all"))
    if fused:
        return ensemble._lanes(spec, list(x0), winds, take, noises, kernels.FUSED_LANES, ensemble._fused)
    return ensemble._lanes(spec, list(x0), winds, take, noises, kernels.LANES, ensemble._generic)


# each with its model's maker: the derived model is built when its test runs, not at collection (a cold
# SymPy derivation in every pytest worker before any test starts)
SCENARIOS = {
    # eq. (31), Section VI's wind, metrics on the fly, two lanes diverging at different steps
    "paper, diverging lanes": (paper_model, {}),
    # records, a wind in V per run (4 modes per axis), measurement noise per run, the third observer fed back
    "records, winds in V, noise, high-gain": (paper_model, dict(
        every=7, wind=ensemble.WindInV(v0=0.6, w0=0.6, seeds=np.arange(kernels.FUSED_LANES)),
        noise=[disturbances.UniformNoise(1e-3, seed=i) for i in range(kernels.FUSED_LANES)],
        observers={"hg": ExtendedHighGainObserver(eps=0.1)}, feedback="hg")),
    # the implicit scheme (its steps take work arrays: those passes stay apart) on the coupled derived model
    "implicit, derived model": (derived_model, dict(scheme="implicit", allow_unstable=True)),  # the printed gains
    # a search's runs: only what the margins read (the other metrics' rows as they start)
    "margins only, diverging lanes": (paper_model, dict(metrics="margins")),
    "peak only, diverging lanes": (paper_model, dict(metrics="peak")),
}


@pytest.mark.parametrize("name", SCENARIOS)
def test_the_fused_loop_equals_the_generic_loop_to_the_bit(name):
    make_model, kw = SCENARIOS[name]
    model = make_model()
    x0 = ensemble.sample_ball(0.5, kernels.FUSED_LANES, seed=5)
    if "diverging lanes" in name:
        x0[3, 1], x0[9, 1] = 2e5, 9e5  # diverge, at two steps
    fused, generic = _block(model, x0, fused=True, **kw), _block(model, x0, fused=False, **kw)
    keep = slice(0, kernels.FUSED_LANES)
    np.testing.assert_array_equal(fused["status"], generic["status"][:, keep])
    np.testing.assert_array_equal(fused["V"], generic["V"][:, keep])
    np.testing.assert_array_equal(fused["M"], generic["M"][:, keep])
    for a, b in zip(fused.get("records", []), generic.get("records", [])):
        np.testing.assert_array_equal(a, b[keep])
    if "diverging lanes" in name:
        assert (fused["status"][0] != 0).sum() == 2
    if "every" in kw:
        assert len(fused["records"]) > 0


def test_a_long_ensemble_takes_the_fused_loop_and_gives_the_generic_loops_numbers(monkeypatch):
    # 22 runs of 100,000 steps: a block of 16 through the fused loop, 6 more in a padded block (more than
    # SMALL_FUSED_BLOCK); the generic loop (STEWART_SPECIALIZE=0) must agree to the bit
    x0 = ensemble.sample_ball(0.5, 22, seed=8)
    kw = dict(T=10.0, dt=1e-4)
    assert round(kw["T"] / kw["dt"]) + 1 >= runner.SPECIALIZE_MIN_STEPS
    calls = []
    real = ensemble._fused
    monkeypatch.setattr(ensemble, "_fused", lambda spec, inputs: calls.append(1) or real(spec, inputs))
    fused = ensemble.simulate_ensemble(PAPER, x0, **kw)
    assert len(calls) == 2
    monkeypatch.setenv("STEWART_SPECIALIZE", "0")
    generic = ensemble.simulate_ensemble(PAPER, x0, **kw)
    for f in ("x_final", "peak", "t_diverged"):
        np.testing.assert_array_equal(getattr(fused, f), getattr(generic, f), err_msg=f)
    for name in fused.metrics:
        for f in ("identification", "identification_rms", "max_velocity_error", "convergence_t"):
            np.testing.assert_array_equal(getattr(fused.metrics[name], f), getattr(generic.metrics[name], f))


def test_the_paper_step_is_a_few_passes_where_unfused_it_is_over_a_hundred():
    maps = runner.linear_maps(PAPER, paper_gains(), lanes=kernels.FUSED_LANES)
    switches = dict(implicit=False, high_gain=False, recording=False, tracking=True, all_metrics=True, window_metrics=True, sampled_wind=False,
                    sampled_noise=False, uniform=False)

    def passes(text):  # loops over the lanes inside the step loop
        step = next(n for n in ast.walk(ast.parse(text)) if isinstance(n, ast.For) and getattr(n.target, "id", "") == "k")
        return sum(1 for n in ast.walk(step) if isinstance(n, ast.For) and n is not step)

    fused = fused_lanes_source(maps, 1, switches, kernels.FUSED_LANES)
    apart = fused_lanes_source(maps, 1, switches, kernels.FUSED_LANES, fused=False)
    assert passes(apart) > 100
    assert passes(fused) <= 8
    recorded = eval(next(line for line in fused.splitlines() if line.startswith("FUSION = ")).split(" = ", 1)[1])
    assert recorded[0] == passes(fused)


def test_an_added_observers_step_is_known_pure_and_fuses_with_the_paper_observers():
    # its equations live in its own kernels module (stewart._engine.high_gain), which the fusion resolves too
    spec = simulation.RunSpec.build(PAPER, T=1.0, dt=1e-3, observers={"hg": ExtendedHighGainObserver(eps=0.1)})
    switches = dict(implicit=False, high_gain=True, recording=False, tracking=True, all_metrics=True, window_metrics=True, sampled_wind=False,
                    sampled_noise=False, uniform=False)
    text = fused_lanes_source(spec.maps(lanes=kernels.FUSED_LANES), 1, switches, kernels.FUSED_LANES)
    passes, reasons = eval(next(line for line in text.splitlines() if line.startswith("FUSION = ")).split(" = ", 1)[1])
    assert not any("high_gain_step" in r for r in reasons), reasons
    assert passes <= 10
