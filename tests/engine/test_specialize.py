"""The one-lane loop written from closed_loop's source does what closed_loop does, to the last bit.

The reference is the generic compiled loop itself (:func:`stewart._engine.generate.generic`, equal to the bit
to the same woven loop with its phases left to Numba's inlining: tested here), which the
engine-vs-pure-Python tests of test_simulation.py check independently: whatever the specialized
loop computes differently, in any branch (scheme, noise, wind, divergence, chunks, records,
metrics), shows as a differing bit here.
"""
import ast

import numpy as np
import pytest

from stewart import _engine as kernels
from stewart._engine import generate, sources, specialize, weave
from stewart import control, runner, settings, simulation
from stewart.disturbances import SinusoidalWind, UniformNoise
from stewart.model import derived_model, paper_model
from stewart.observers import ExtendedHighGainObserver

PAPER = paper_model()


def _both(spec, metrics=False, switches=True):
    """(generic, specialized) kernel inputs after running ``spec`` through each loop.

    ``switches``: the specialized loop has the run's switches decided in its source (what
    simulate() takes), or keeps them as run-time branches.
    """
    out = []
    for one in (False, True):
        inp = spec.kernel_inputs()
        if metrics:
            M = np.zeros(kernels.NMET)
            M[kernels.MET_LAST_BAD * kernels.NQ:(kernels.MET_LAST_BAD + 1) * kernels.NQ] = -1.0
            inp.metrics = kernels.Metrics(on=True, tol=1e-2, klo=spec.nsteps // 2, khi=spec.nsteps, M=M, full=True, window=True)
        if not one:  # the generic loop that runs (its equality to closed_loop compiled as written: below)
            kern = generate.generic().run_linear
        elif switches:
            kern = runner._one_lane_kernel(spec, inp)
        else:
            kern = generate.one_lane(inp.maps, inp.wind.modes_per_axis)
        inp.run(kern, spec)
        out.append(inp)
    return out


def _assert_identical(a, b, samples=None):
    """Same state, status, metrics and records (the first ``samples`` of them: the rest is unwritten).

    V's scratch rows are left out: the one-lane loop does not write them back (no call reads them
    from the last; tests/unit/test_simulation.py checks that).
    """
    carried = np.setdiff1d(np.arange(kernels.NV), kernels.SCRATCH_ROWS)
    assert set(range(kernels.NSTATE)) <= set(carried)  # the state is always compared
    assert np.array_equal(a.V[carried], b.V[carried], equal_nan=True)
    assert np.array_equal(a.status, b.status)
    assert np.array_equal(a.metrics.M, b.metrics.M)
    for name, ra, rb, width in zip(kernels.RECORD_FIELDS, a.records, b.records, settings.RECORD_WIDTHS):
        if ra.size == rb.size == 0 and name.rsplit("_", 1)[-1] in kernels.ADDED_OBSERVERS:
            continue  # an observer the run did not add records nothing
        n = ra.size if samples is None else samples * width
        assert n > 0 and np.array_equal(ra[:n], rb[:n], equal_nan=True)


@pytest.mark.parametrize("kw", [
    dict(),
    dict(scheme="implicit"),
    dict(noise=UniformNoise(1e-3, seed=3)),
    dict(noise=lambda t: 1e-3 * np.sin(np.outer(t, [1.0, 2.0, 3.0]))),  # sampled per chunk
    dict(wind=SinusoidalWind.in_V(v0=0.6, w0=0.6, seed=2)),  # four modes per axis
    dict(wind=lambda t: np.stack([np.sin(t), np.cos(2 * t)], axis=1)),  # sampled per chunk
    dict(feedback="second", compensate=False, record_every=7),
    dict(L=3.0, tau=0.05),
    dict(observers={"hg": ExtendedHighGainObserver(eps=0.05)}, noise=UniformNoise(1e-3, seed=3)),
    dict(observers={"hg": ExtendedHighGainObserver(eps=0.05)}, feedback="hg", scheme="implicit"),
], ids=["paper", "implicit", "uniform-noise", "noise-callable", "wind-in-V", "wind-callable",
        "second-uncompensated", "L-tau", "ehgo-noise", "ehgo-feedback-implicit"])
def test_specialized_loop_is_bit_identical_to_the_generic_one(kw):
    spec = simulation.RunSpec.build(PAPER, T=8.0, dt=1e-4, **kw)
    _assert_identical(*_both(spec))


@pytest.mark.parametrize("kw", [dict(), dict(scheme="implicit", noise=UniformNoise(1e-3, seed=3))],
                         ids=["paper", "implicit-uniform-noise"])
def test_with_its_switches_left_to_run_time_too(kw):
    spec = simulation.RunSpec.build(PAPER, T=3.0, dt=1e-4, **kw)
    _assert_identical(*_both(spec, switches=False))


def test_specialized_loop_with_on_the_fly_metrics_on_the_dense_derived_model():
    D = derived_model()
    K = control.optimize_gains(D, "Q_tilde", seed=0, n_starts=1).K  # dense: every triplet present
    spec = simulation.RunSpec.build(D, T=6.0, dt=1e-4, K=K)
    a, b = _both(spec, metrics=True)
    assert np.isfinite(a.metrics.M).all() and (a.metrics.M[kernels.MET_VEL * kernels.NQ:kernels.MET_VEL * kernels.NQ + 6] > 0).all()
    _assert_identical(a, b)


def test_specialized_loop_reports_the_same_divergence():
    K = np.zeros((3, 6))
    K[0, 1] = -20.0  # positive velocity feedback: unstable (test_simulation's case)
    spec = simulation.RunSpec.build(PAPER, T=50.0, dt=1e-3, K=K, compensate=False, allow_unstable=True)
    a, b = _both(spec)
    assert a.status[0, 0] == 1 and a.status[2, 0] == 1  # the plant, x2
    _assert_identical(a, b, samples=int(a.status[1, 0]))  # recorded: the samples before the diverged step


def test_the_source_has_no_array_state_and_one_term_per_triplet():
    maps = runner.linear_maps(PAPER, control.paper_gains())
    src = specialize.one_lane_source(maps)
    fn = next(n for n in ast.parse(src).body if isinstance(n, ast.FunctionDef))
    loop = next(n for n in ast.walk(fn) if isinstance(n, ast.For) and getattr(n.target, "id", "") == "k")
    in_loop = [n for n in ast.walk(loop) if isinstance(n, ast.Subscript) and getattr(n.value, "id", "") == "V"]
    assert in_loop == []  # V is read before the loop and written after it, never inside
    wind = [n for n in ast.walk(loop) if isinstance(n, ast.Subscript) and getattr(n.value, "id", "") in ("w_modes", "w_off")]
    assert wind == []  # nor the wind's sinusoids
    terms = [n for n in ast.walk(loop) if isinstance(n, ast.Name) and n.id.startswith("val")]
    # every apply_maps call of the loop body, once per triplet; the known terms' and own maps twice (F_s, F_t)
    assert {int(n.id[3:]) for n in terms} == set(range(len(maps.vals)))
    assert "lanes" not in {n.id for n in ast.walk(fn) if isinstance(n, ast.Name)}


def test_a_different_zero_pattern_is_a_different_module_and_values_are_not_baked_in():
    K = control.paper_gains()
    m1 = runner.linear_maps(PAPER, K)
    m2 = runner.linear_maps(PAPER, 2.0 * K)  # same pattern, other values
    K3 = K.copy()
    K3[0, 0] = 0.5  # one more triplet
    m3 = runner.linear_maps(PAPER, K3)
    assert generate.one_lane(m1) is generate.one_lane(m2)
    assert generate.one_lane(m1) is not generate.one_lane(m3)
    assert specialize.one_lane_source(m1) == specialize.one_lane_source(m2)
    assert repr(float(K[0, 1])) not in specialize.one_lane_source(m1)


def test_simulate_takes_the_specialized_loop_only_for_long_runs(monkeypatch):
    monkeypatch.delenv("STEWART_SPECIALIZE", raising=False)  # the default choice, also in a suite run with it 0
    short = simulation.RunSpec.build(PAPER, T=1.0, dt=1e-4)
    long = simulation.RunSpec.build(PAPER, T=10.0, dt=1e-4)
    assert short.nsteps + 1 < runner.SPECIALIZE_MIN_STEPS <= long.nsteps + 1
    assert runner.one_run_kernel(short, short.kernel_inputs()) is generate.generic().run_linear
    inp = long.kernel_inputs()
    assert runner.one_run_kernel(long, inp) is runner._one_lane_kernel(long, inp) is generate.one_lane(
        long.maps(), 1, implicit=False, high_gain=False, recording=True, tracking=False, all_metrics=True, window_metrics=True,
        sampled_wind=False, sampled_noise=False, uniform=False)


def test_a_loop_written_for_one_wind_refuses_another():
    spec = simulation.RunSpec.build(PAPER, T=0.1, dt=1e-3, wind=SinusoidalWind.in_V(v0=0.6, w0=0.6))
    inp = spec.kernel_inputs()
    assert inp.wind.modes_per_axis == 4
    with pytest.raises(ValueError, match="this loop was written for nm = 1"):
        inp.run(generate.one_lane(inp.maps, 1), spec)


def test_a_loop_written_for_one_scheme_refuses_the_other():
    spec = simulation.RunSpec.build(PAPER, T=0.1, dt=1e-3, scheme="implicit")
    inp = spec.kernel_inputs()
    with pytest.raises(ValueError, match="this loop was written for implicit = False"):
        inp.run(generate.one_lane(inp.maps, 1, implicit=False), spec)
    with pytest.raises(ValueError, match=r"switches: \['scheme'\] are not among"):
        specialize.one_lane_source(inp.maps, 1, {"scheme": True})
    with pytest.raises(TypeError, match=r"switches\['implicit'\] must be"):
        specialize.one_lane_source(inp.maps, 1, {"implicit": "yes"})
    with pytest.raises(ValueError, match="modes_per_axis"):
        specialize.one_lane_source(inp.maps, -1)


def test_a_loop_that_cannot_be_specialized_is_refused_by_name():
    tree = ast.parse("def f(V, i):\n    V[i] = 1.0\n    return 0\n").body[0]
    sp = specialize._Specializer(((), (), (), (0,) * 12), {"lanes": 1})
    with pytest.raises(weave.SpecializationRefused, match=r"index not a constant\): V indexed by 'i'"):
        sp.block(tree.body)


# --- what the specializer refuses, each by name: edits of closed_loop that would otherwise give
# other numbers (a, b, c) or a misleading error (d, e)
import inspect  # noqa: E402
from pathlib import Path  # noqa: E402

_LOOP = inspect.getsource(kernels.closed_loop.py_func)
_INJECTION = "            inject(V, lanes, ks1)\n"
_STEP = "    for k in range(k_start, k_stop):\n"


def _edited(old, new, count=1):
    assert _LOOP.count(old) >= 1, old
    return _LOOP.replace(old, new, count)


EDITS = {
    # (a) the injection moved into a helper that takes V, inside the step loop: it would read stale memory
    "reaches a call inside the step loop": _edited(_INJECTION, "            inject_elsewhere(V, ks1, lanes)\n"),
    # ... likewise a compiled helper of kernels.py that is not a phase (not compiled inline)
    "reaches a call inside the step loop (not a phase)": _edited(_INJECTION, "            diverged_lanes(V, status, k, lanes)\n"),
    # (b) a run-time local named like a module-level integer of kernels.py: it would become the constant
    "local shadows a module constant": _edited(_STEP, "    PLANT_FAILED = max(1, (k_stop - k_start) // 64)\n" + _STEP),
    # ... and one a phase reads (blow's RESYNC): substituted, the phase would read the loop's local
    "name capture": _edited(_STEP, "    RESYNC = max(1, (k_stop - k_start) // 64)\n" + _STEP),
    "local shadows a module constant (NV)": _edited(_STEP, "    NV = 3\n    x = NV + 1\n" + _STEP),
    # (c) a flag set before the loop and again under a run-time if: propagated as the value it starts with
    "constant local reassigned under a condition": _edited(_STEP, "    gain_on = 1\n" + _STEP + "        if k == 1000:\n"
                                                           "            gain_on = 0\n").replace(
        _INJECTION, "            ks1_on = gain_on * ks1\n            inject(V, lanes, ks1_on)\n"),
    # a phase given an expression: substituted for each use of its parameter, it would be evaluated each time
    "phase argument not a name": _edited(_INJECTION, "            inject(V, lanes, 2.0 * ks1)\n"),
    "phase call form": _edited(_INJECTION, "            inject(V, lanes, ks1=ks1)\n"),
    # (d) the loop variable renamed: the step loop is found by its name
    "one step loop over k": _LOOP.replace(_STEP, "    for step in range(k_start, k_stop):\n"),
    # (e) a statement before the docstring: the rewrite drops the first statement
    "docstring first": _edited('    """Steps k_start', '    lanes = lanes\n    """Steps k_start'),
    # the added observers' place marked in another way, a name the woven code binds taken, the divergence
    # marker away from the pass it repeats: the woven loop would not be the one the marks describe
    "added_observers marker": _edited('added_observers("observe_explicit")', 'added_observers("observe_sideways")'),
    "added_observers marker (not a literal)": _edited('added_observers("observe_explicit")',
                                                      'added_observers(str("observe_explicit"))'),
    "woven name taken": _edited(_STEP, "    ehgo_xrow = 0\n" + _STEP),
    "divergence pass": _edited('            added_observers("check_divergence")\n', "").replace(
        "            worst = numba.uint64(0)\n",
        "            worst = numba.uint64(0)\n            added_observers(\"check_divergence\")\n"),
    # apply_maps with its bounds by keyword: read as positional arguments
    "apply_maps called in another form": _edited(
        "apply_maps(V, dst, src, scl, val, bnd[MAP_CONTROL], bnd[MAP_CONTROL + 1], False, lanes, T)",
        "apply_maps(V, dst, src, scl, val, bnd[MAP_CONTROL], bnd[MAP_CONTROL + 1], False, lanes=lanes, T=T)"),
}


@pytest.mark.parametrize("rule", sorted(EDITS))
def test_an_edit_it_cannot_prove_is_refused_by_name(rule):
    maps = runner.linear_maps(PAPER, control.paper_gains())
    with pytest.raises(weave.SpecializationRefused, match=rule.split(" (")[0].replace("(", r"\(")) as err:
        specialize.one_lane_source(maps, 1, loop_source=EDITS[rule])
    assert rule.split(" (")[0] in err.value.rule


_PHASE = inspect.getsource(kernels.inject.py_func)
#: Edits of a phase (kernels.inject) that inlined would not be the call it replaces.
PHASE_EDITS = {
    "phase rebinds a parameter": _PHASE.replace("    for j in range(CHANNELS):", "    ks1 = 2.0 * ks1\n    for j in range(CHANNELS):"),
    "phase returns": _PHASE.replace("    for j in range(CHANNELS):", "    if ks1 == 0.0:\n        return\n    for j in range(CHANNELS):"),
    "phase breaks out": _PHASE.replace("    for j in range(CHANNELS):", "    if ks1 == 0.0:\n        break\n    for j in range(CHANNELS):"),
    "phase defines names": _PHASE.replace("    for j in range(CHANNELS):", "    import math\n    for j in range(CHANNELS):"),
    "phase signature": _PHASE.replace("def inject(V, lanes, ks1):", "def inject(V, lanes, ks1=1.0):"),
}


@pytest.mark.parametrize("rule", sorted(PHASE_EDITS))
def test_a_phase_it_cannot_substitute_exactly_is_refused_by_name(rule):
    maps = runner.linear_maps(PAPER, control.paper_gains())
    with pytest.raises(weave.SpecializationRefused, match=rule) as err:
        specialize.one_lane_source(maps, 1, phase_sources={"inject": PHASE_EDITS[rule]})
    assert err.value.rule == rule


def test_a_woven_phase_whose_parameter_the_loop_lacks_is_refused_by_name():
    from stewart._engine import high_gain as _high_gain
    maps = runner.linear_maps(PAPER, control.paper_gains())
    own = inspect.getsource(_high_gain.observe_explicit.py_func)
    edited = own.replace("def observe_explicit(V, lanes, dt, ke, xrow, zrow, frow):",
                         "def observe_explicit(V, lanes, dt, ke, xrow, zrow, frow, bogus):")
    assert edited != own
    with pytest.raises(weave.SpecializationRefused, match=r"ehgo_observe_explicit takes \['bogus'\]") as err:
        specialize.one_lane_source(maps, 1, phase_sources={"ehgo_observe_explicit": edited})
    assert err.value.rule == "woven parameter unknown"


def test_an_added_observer_without_its_step_phases_is_refused_by_name(monkeypatch):
    from types import SimpleNamespace

    from stewart._engine import high_gain as _high_gain
    half = SimpleNamespace(__name__="stewart._half", __file__=_high_gain.__file__,
                           observe_explicit=_high_gain.observe_explicit)  # no observe_implicit
    monkeypatch.setattr(weave, "_observer_modules", lambda: {"ehgo": (half, "0" * 64)})
    with pytest.raises(weave.SpecializationRefused, match="has no observe_implicit phase") as err:
        weave._woven_phases.__wrapped__()
    assert err.value.rule == "added observer's phases"


def test_a_name_from_nowhere_is_refused_not_imported():
    with pytest.raises(weave.SpecializationRefused, match=r"\['no_such_kernel'\]") as err:
        weave._imports({"fma", "no_such_kernel"})
    assert err.value.rule == "unknown name"


def test_an_observer_kernels_file_edited_since_import_is_refused_not_copied(monkeypatch):
    from stewart._engine import high_gain as _high_gain
    monkeypatch.setattr(weave, "_observer_modules", lambda: {"ehgo": (_high_gain, "0" * 64)})
    with pytest.raises(RuntimeError, match="high_gain.py changed since this process imported it"):
        weave._observer_source(_high_gain, _high_gain.observe_explicit)


def test_the_generated_modules_are_keyed_on_the_observers_files_too(tmp_path, monkeypatch):
    from stewart._engine import high_gain as _high_gain
    assert generate.source_files() == sources.files() and Path(_high_gain.__file__) in sources.files()
    copy = tmp_path / "high_gain.py"
    copy.write_bytes(Path(_high_gain.__file__).read_bytes())
    monkeypatch.setattr(generate, "source_files", lambda: [Path(kernels.__file__), copy])
    before = generate._key("the same text")
    copy.write_bytes(copy.read_bytes() + b"# an edit\n")
    assert generate._key("the same text") != before


def test_the_woven_loop_names_no_added_observer_in_closed_loop_and_runs_each_under_its_switch():
    assert "high_gain" not in _LOOP and "ehgo" not in _LOOP
    text = generate.inlined_loop_source(substitute=False)
    for kind, entry in kernels.ADDED_OBSERVERS.items():
        for phase in weave._OWN_PHASES + weave._SHARED_PHASES:
            call = next(line for line in text.splitlines() if f"{kind}_{phase}(" in line and "import" not in line)
            before = text.splitlines()[text.splitlines().index(call) - 1]
            assert before.strip() == f"if {entry.switch}:", (phase, before)
    assert "added_observers(" not in text


def test_a_phase_is_substituted_with_its_parameters_renamed_and_its_locals_its_own():
    # a phase of the loop's source given as an edited copy: the rewrite inlines exactly the copy
    maps = runner.linear_maps(PAPER, control.paper_gains())
    doubled = _PHASE.replace("ks1)\n", "ks1 + ks1)\n")
    assert doubled != _PHASE
    text = specialize.one_lane_source(maps, 1, phase_sources={"inject": doubled})
    y, xs = kernels.STATE_ROWS["y"], kernels.STATE_ROWS["xhat_second"]
    assert f"injection(V{y}, V{xs}, ks1 + ks1)" in text and f"injection(V{y}, V{xs}, ks1)" not in text
    assert "inject(" not in text.replace("injection(", "")  # no call of the phase is left
    tree = weave._inline_phases(ast.parse("def f(V, lanes, ks1):\n    inject(V, lanes, ks1)\n").body[0])
    assert {n.id for n in ast.walk(tree) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store)} == \
        {"_inject_j", "_inject_l"}


def test_the_loop_as_written_is_accepted_from_its_own_source():
    maps = runner.linear_maps(PAPER, control.paper_gains())
    assert specialize.one_lane_source(maps, 1, loop_source=_LOOP) == specialize.one_lane_source(maps, 1)


SNAPSHOT = Path(__file__).parent / "snapshots" / "one_lane_eq31.py"
#: simulate()'s switches for Section VI's run on eq. (31) (Euler, every step recorded, no metrics); the added
#: observers' switches are left to run time, so that the snapshot shows their woven code too.
DEFAULT_SWITCHES = dict(implicit=False, recording=True, tracking=False, all_metrics=True, window_metrics=True, sampled_wind=False, sampled_noise=False,
                        uniform=False)


def test_the_generated_loop_for_eq31_is_the_reviewed_snapshot():
    # what runs for simulate(paper_model()), kept for a reviewer; after an intended change of
    # closed_loop or the specializer, review the diff and write it again with
    #   python -c "from tests.engine.test_specialize import write_snapshot; write_snapshot()"
    got = specialize.one_lane_source(runner.linear_maps(PAPER, control.paper_gains()), 1, DEFAULT_SWITCHES)
    assert got == SNAPSHOT.read_text(), "the generated one-lane loop changed: review it, then write_snapshot()"


def write_snapshot():
    SNAPSHOT.write_text(specialize.one_lane_source(runner.linear_maps(PAPER, control.paper_gains()), 1,
                                                   DEFAULT_SWITCHES))


def test_STEWART_SPECIALIZE_0_runs_the_generic_loop_with_the_same_numbers(monkeypatch):
    monkeypatch.delenv("STEWART_SPECIALIZE", raising=False)
    spec = simulation.RunSpec.build(PAPER, T=10.0, dt=1e-4)
    inp = spec.kernel_inputs()
    assert runner.one_run_kernel(spec, inp) is not generate.generic().run_linear
    fast = simulation.simulate(PAPER, T=10.0, dt=1e-4, record_every=100)
    monkeypatch.setenv("STEWART_SPECIALIZE", "0")
    assert runner.one_run_kernel(spec, inp) is generate.generic().run_linear
    slow = simulation.simulate(PAPER, T=10.0, dt=1e-4, record_every=100)
    np.testing.assert_array_equal(fast.x, slow.x)
    np.testing.assert_array_equal(fast.estimates["third"].z, slow.estimates["third"].z)


def test_a_kernels_file_edited_since_import_is_refused_not_copied(monkeypatch):
    # inspect reads the file anew at the import's line numbers: after an edit a running process would
    # copy the wrong lines into a module named by the new file's hash
    monkeypatch.setattr(sources, "_IMPORTED", {name: "0" * 64 for name in sources._IMPORTED})
    monkeypatch.setattr(weave, "_loop_tree", weave._loop_tree.__wrapped__)
    with pytest.raises(RuntimeError, match="changed since this process imported it.*restart"):
        specialize.one_lane_source(runner.linear_maps(PAPER, control.paper_gains()), 1)


@pytest.mark.parametrize("lanes", [1, kernels.LANES])
def test_the_generic_loop_with_its_phases_substituted_equals_numba_inlining_them(lanes):
    # what runs (generate.generic: the phases substituted in the source) against the same woven loop with its
    # phases left to Numba's inlining: two independent inlinings, the same numbers to the last bit
    x0s = [np.asarray(simulation.X0_PAPER) * (1 + 0.1 * i) for i in range(lanes)]
    spec = simulation.RunSpec.build(PAPER, T=3.0, dt=1e-3, observers={"hg": ExtendedHighGainObserver(eps=0.1)})
    out = []
    for module in (generate.generic(), generate.generic(substitute=False)):
        run = module.run_linear if lanes == 1 else module.run_linear_lanes
        V = runner.initial_state(x0s)
        M = np.zeros(kernels.NMET * lanes)
        met = kernels.Metrics(on=True, tol=1e-2, klo=1000, khi=3000, M=M, full=True, window=True)
        n_rec = spec.nsteps // 10 + 1
        rec = kernels.Records(*(np.empty(n_rec * w * lanes) for w in spec.record_widths()))
        status = np.zeros((3, lanes), dtype=np.int64)
        winds = [SinusoidalWind.paper()] * lanes
        run(V, 0, spec.nsteps + 1, spec.config()._replace(every=10), spec.maps(lanes=lanes),
            runner.wind_state(winds, spec.dt),
            runner.noise_spec([UniformNoise(1e-3, seed=1)] * lanes), rec, met, status,
            kernels.work(lanes), 0)
        out.append((V, M, rec, status))
    for a, b in zip(out[0][:2] + (out[0][3],), out[1][:2] + (out[1][3],)):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(out[0][2], out[1][2]):
        np.testing.assert_array_equal(a, b)
    assert "inject(" not in generate.inlined_closed_loop().replace("injection(", "")


def test_threads_asking_for_one_generated_module_at_once_all_get_it_whole(tmp_path, monkeypatch):
    # the ensemble's worker threads ask for the generic loop at once; sys.modules holds a module before
    # it has run, so without the lock a second thread got it half-imported (no attribute run_linear_lanes)
    import threading
    import uuid

    from stewart import paths

    monkeypatch.setattr(paths, "CACHE", tmp_path)
    stem = f"probe_{uuid.uuid4().hex}"
    text = "import time\ntime.sleep(0.3)\nready = 1\n"
    got, errors = [], []

    def ask():
        try:
            got.append(generate.load_generated(stem, lambda: text).ready)
        except Exception as exc:  # noqa: BLE001 - the test reports any failure of a thread
            errors.append(repr(exc))
    threads = [threading.Thread(target=ask) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors and got == [1, 1, 1, 1]


def test_the_generic_loop_is_parsed_and_generated_under_the_lock(monkeypatch):
    # CI: two ensemble threads generating the loop at once hit CPython 3.11's shared AST recursion counter
    # ("SystemError: AST constructor recursion depth mismatch", gh-106905): every parse goes under the lock
    parse, seen = ast.parse, []

    def checked(*a, **kw):
        seen.append(generate._IMPORTING._is_owned())
        return parse(*a, **kw)
    monkeypatch.setattr(weave.ast, "parse", checked)
    generate.generic.cache_clear()
    weave._loop_tree.cache_clear()
    weave._phase_tree.cache_clear()
    try:
        generate.generic()
    finally:
        weave._loop_tree.cache_clear()
        weave._phase_tree.cache_clear()
    assert seen and all(seen)


# --- hygiene: a phase substituted into the loop reads what it reads in Python, in the generic loop too
def _phase_globals() -> set:
    """The module-level constants (numbers) that the phases of closed_loop read, woven ones included."""
    from stewart._engine import high_gain as _high_gain

    names = {n for n in dir(kernels) if weave._phase(n) is not None} | set(weave._woven_phases())
    out = set()
    for name in names:
        tree = weave._phase_tree(name)
        if any(isinstance(n, ast.Return) for n in ast.walk(tree)):
            continue  # an equation (it returns its value): called in expressions, compiled by Numba, not substituted
        params = {a.arg for a in tree.args.args}
        for n in ast.walk(tree):
            if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Load) and n.id not in params:
                value = getattr(kernels, n.id, getattr(_high_gain, n.id, None))
                if isinstance(value, (int, float)) and not isinstance(value, bool):
                    out.add(n.id)
    return out


def test_the_phases_read_module_constants():
    assert {"RESYNC", "ROW_X", "NX", "CHANNELS"} <= _phase_globals()  # what the next test goes through


def test_an_unused_local_named_like_a_constant_of_a_phase_is_refused_by_the_generic_loop_too():
    # the edit: the generic loop (STEWART_SPECIALIZE=0) bound blow's RESYNC to this local and gave
    # other numbers, while Python (the pure-Python reference) reads the module's
    edited = _edited(_STEP, "    RESYNC = 1024\n" + _STEP)
    with pytest.raises(weave.SpecializationRefused, match=r"phase blow reads the module-level \['RESYNC'\]") as err:
        weave._expanded_loop(edited)  # what generic() and one_lane() both compile
    assert err.value.rule == "name capture"
    assert "RESYNC = 1024" not in generate.inlined_loop_source()  # the loop as written still generates


@pytest.mark.parametrize("name", sorted(_phase_globals()))
def test_a_local_shadowing_any_constant_a_phase_reads_is_refused_by_name(name):
    edited = _edited(_STEP, f"    {name} = 0\n" + _STEP)
    with pytest.raises(weave.SpecializationRefused, match=rf"\['{name}'\]") as err:
        weave._expanded_loop(edited)
    assert err.value.rule == "name capture"


def test_a_phase_local_renamed_onto_a_name_of_the_loop_is_refused_by_name():
    # inject's loop variable j becomes _inject_j: a loop that already has one would share it
    edited = _edited(_STEP, "    _inject_j = 0\n" + _STEP)
    with pytest.raises(weave.SpecializationRefused, match=r"renamed \['_inject_j'\]") as err:
        weave._expanded_loop(edited)
    assert err.value.rule == "name capture"
