"""The compiled closed loop against a slow pure-Python reference, invariants and input checks."""
import math

import numpy as np
import pytest

from stewart import disturbances, model, runner, simulation as sim
from stewart.control import paper_gains
from stewart.observers import ExtendedHighGainObserver

PAPER = model.paper_model()


def _reference(mdl, T, dt, x0, L, compensate, feedback="third", K=None, eps=0.1, alpha=(3.0, 3.0, 1.0)):
    """The same equations as stewart.simulation, one plain Python statement at a time.

    With them an extended high-gain observer (eps, alpha), which feeds the control when
    ``feedback == "ehgo"``.
    """
    A, B, C = mdl.A, mdl.B, mdl.C
    K = paper_gains() if K is None else K
    a2, a1 = 1.5 * L**0.5, 1.1 * L
    k1, k2, k3 = 1.9 * L ** (1 / 3), 1.5 * math.sqrt(1.9) * L ** (2 / 3), 1.1 * L
    tau = math.sqrt(dt)
    Bp = np.linalg.pinv(B[1::2])
    n = int(round(T / dt))
    x = np.array(x0, float)
    xs = np.zeros(6); xt = np.zeros(6)
    xe = np.zeros(6); ze = np.zeros(3)
    xs[::2] = x[::2]; xt[::2] = x[::2]; xe[::2] = x[::2]
    l1, l2, l3 = alpha[0] / eps, alpha[1] / eps**2, alpha[2] / eps**3
    zf = np.zeros(3); zt = np.zeros(3)
    out = {k: [] for k in ("x", "xs", "xt", "zf", "zt", "xe", "ze", "u", "g")}
    sgn = lambda e: float(np.sign(e))  # noqa: E731
    for k in range(n + 1):
        tk = k * dt
        w = np.array([0.1 + 0.5 * math.sin(tk)] * 2)
        y = C @ x
        xh, zh = {"third": (xt, zt), "second": (xs, zf), "ehgo": (xe, ze)}[feedback]
        u = K @ xh - (Bp @ zh if compensate else 0.0)
        g = mdl.perturbation(w, x)
        for key, val in (("x", x), ("xs", xs), ("xt", xt), ("zf", zf), ("zt", zt), ("xe", xe), ("ze", ze), ("u", u),
                         ("g", g[1::2])):
            out[key].append(np.array(val, float))
        if k == n:
            break
        dx = A @ x + B @ u + g
        dxs = np.zeros(6); dxt = np.zeros(6); dzt = np.zeros(3); zeq = np.zeros(3)
        dxe = np.zeros(6); dze = np.zeros(3)
        for j in range(3):
            p, v = 2 * j, 2 * j + 1
            ys = np.zeros(6); ys[::2] = y
            Fs = A[v] @ np.where(np.arange(6) % 2 == 0, ys, xs) + B[v] @ u
            Ft = A[v] @ np.where(np.arange(6) % 2 == 0, ys, xt) + B[v] @ u
            es, et = y[j] - xs[p], y[j] - xt[p]
            zeq[j] = a1 * sgn(es)
            dxs[p] = xs[v] + a2 * abs(es) ** 0.5 * sgn(es)
            dxs[v] = Fs + zeq[j]
            dxt[p] = xt[v] + k1 * abs(et) ** (2 / 3) * sgn(et)
            dxt[v] = Ft + k2 * abs(et) ** (1 / 3) * sgn(et) + zt[j]
            dzt[j] = k3 * sgn(et)
            Fe = A[v] @ np.where(np.arange(6) % 2 == 0, ys, xe) + B[v] @ u
            ee = y[j] - xe[p]
            dxe[p] = xe[v] + l1 * ee
            dxe[v] = Fe + ze[j] + l2 * ee
            dze[j] = l3 * ee
        x = x + dt * dx; xs = xs + dt * dxs; xt = xt + dt * dxt; xe = xe + dt * dxe
        zf = zf + dt / tau * (zeq - zf); zt = zt + dt * dzt; ze = ze + dt * dze
    return {k: np.array(v) for k, v in out.items()}


# the models' makers: the derived one is built when its test runs, not in every pytest worker's collection
@pytest.mark.parametrize("make_model", [model.paper_model, model.derived_model], ids=["paper", "derived"])
@pytest.mark.parametrize("compensate, feedback", [(True, "third"), (False, "third"), (True, "second"),
                                                 (True, "ehgo")])
def test_engine_equals_pure_python_reference(make_model, compensate, feedback):
    mdl = make_model()
    T, dt, L = 0.3, 1e-3, 2.0
    x0 = (0.05, -0.1, 0.02, 0.1, 0.03, -0.05)  # small: the derived model with the printed K is unstable
    tr = sim.simulate(mdl, T=T, dt=dt, x0=x0, L=L, compensate=compensate, feedback=feedback,
                      observers={"ehgo": ExtendedHighGainObserver(eps=0.1)}, allow_unstable=True)
    ref = _reference(mdl, T, dt, x0, L, compensate, feedback, eps=0.1)
    hg = tr.estimates["ehgo"]
    for ours, theirs in ((tr.x, "x"), (tr.estimates["second"].xhat, "xs"), (tr.estimates["third"].xhat, "xt"), (tr.estimates["second"].z, "zf"),
                         (tr.estimates["third"].z, "zt"), (hg.xhat, "xe"), (hg.z, "ze"), (tr.u, "u"), (tr.g, "g")):
        np.testing.assert_allclose(ours, ref[theirs], rtol=0, atol=1e-10 if theirs == "ze" else 1e-12, err_msg=theirs)
    np.testing.assert_allclose(tr.t, np.arange(301) * dt, atol=1e-15)


def test_record_every_subsamples_exactly_and_deterministic():
    full = sim.simulate(PAPER, T=2.0, dt=1e-3)
    sub = sim.simulate(PAPER, T=2.0, dt=1e-3, record_every=7)
    again = sim.simulate(PAPER, T=2.0, dt=1e-3, record_every=7)
    assert sub.x.shape == (2000 // 7 + 1, 6)
    np.testing.assert_array_equal(sub.x, full.x[::7])
    np.testing.assert_array_equal(sub.estimates["third"].z, full.estimates["third"].z[::7])
    np.testing.assert_array_equal(sub.x, again.x)
    assert sub.sample_dt == pytest.approx(7e-3)
    assert not hasattr(sub, "dt")  # the old alias of sample_dt (it never was the step) is gone


def test_observers_converge_and_identify_in_closed_loop():
    tr = sim.simulate(PAPER, T=15.0, dt=1e-4, record_every=10)
    late = tr.t > 5.0
    ev2 = np.abs(tr.x[late][:, 1::2] - tr.estimates["second"].xhat[late][:, 1::2]).max()
    ev3 = np.abs(tr.x[late][:, 1::2] - tr.estimates["third"].xhat[late][:, 1::2]).max()
    ez3 = np.abs(tr.g[late] - tr.estimates["third"].z[late]).max()
    ez2 = np.abs(tr.g[late] - tr.estimates["second"].z[late]).max()
    assert ev2 < 1e-3 and ev3 < 1e-3
    assert ez3 < 1e-2
    # the filtered injection keeps a ripple of order a1 dt / tau = 1.1e-2 and a lag tau |g'|
    assert ez2 > ez3
    assert ez2 < 0.1
    # the injection (11) alternates between +-a1; its mean tracks g
    assert set(np.unique(np.abs(tr.estimates["second"].zeq[late]))) <= {0.0, 1.1}


def test_compensation_cancels_perturbation():
    on = sim.simulate(PAPER, T=35.0, dt=1e-4, record_every=100)
    off = sim.simulate(PAPER, T=35.0, dt=1e-4, record_every=100, compensate=False)
    end = on.t > 30
    assert np.abs(on.x[end]).max() < 1e-2 * np.abs(off.x[end]).max()


def test_wind_argument_and_its_shape():
    zero = sim.simulate(PAPER, T=1.0, dt=1e-3, wind=lambda t: np.zeros((t.size, 2)))
    assert np.all(zero.g == 0)
    arr = sim.paper_wind(np.arange(1001) * 1e-3)
    a = sim.simulate(PAPER, T=1.0, dt=1e-3, wind=arr)
    b = sim.simulate(PAPER, T=1.0, dt=1e-3)  # Section VI's wind, evaluated in the loop by rotation
    np.testing.assert_allclose(b.w, arr, rtol=0, atol=1e-14)
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-13)
    c = sim.simulate(PAPER, T=1.0, dt=1e-3, wind=sim.paper_wind)  # a callable, sampled chunk by chunk
    np.testing.assert_array_equal(a.x, c.x)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(T=0.0), r"T must be a finite number > 0, got 0.0"),
        (dict(T=-1.0), "T must be"),
        (dict(T=float("inf")), "T must be"),
        (dict(dt=0.0), "dt must be"),
        (dict(dt=float("nan")), "dt must be"),
        (dict(T=1.0, dt=1.0), "dt must be < T"),
        (dict(T=1.0, dt=0.3), r"T must be a whole number of steps dt: T/dt = 3.333\d*; use T = 0.9 or T = 1.2"),
        (dict(L=0.0), "L must be"),
        (dict(L=float("nan")), "L must be"),
        (dict(x0=(1, 2, 3)), r"x0 must have shape \(6,\), got shape \(3,\)"),
        (dict(x0=(0, 0, 0, 0, 0, float("nan"))), "x0 must be finite"),
        (dict(x0=5.0), r"x0 must have shape \(6,\)"),
        (dict(scheme="rk4"), "scheme must be one of"),
        (dict(record_every=0), "record_every must be an integer >= 1, got 0"),
        (dict(wind=np.zeros((10, 2))), r"wind must have shape"),
        (dict(K=np.zeros((3, 5))), r"K must have shape \(3, 6\)"),
        (dict(feedback="first"), "feedback must be"),
        (dict(T=1e3, record_every=1, memory_budget_bytes=10**6), "record_every=1 would record .* use record_every >= 2"),
    ],
)
def test_bad_values_raise_before_work(kw, match):
    args = dict(T=1.0, dt=1e-3)
    args.update(kw)
    with pytest.raises(ValueError, match=match):
        sim.simulate(PAPER, **args)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(T="1"), "T must be a real number, got str '1'"),
        (dict(dt=None), "dt must be a real number, got NoneType"),
        (dict(L=True), "L must be a real number, got bool"),
        (dict(record_every=1.5), "record_every must be an integer, got float 1.5"),
        (dict(compensate=1), "compensate must be True or False, got int 1"),
        (dict(scheme=1), "scheme must be one of"),
        (dict(x0="abc"), "x0 must be an array of numbers"),
    ],
)
def test_bad_types_raise_type_errors_naming_the_parameter(kw, match):
    args = dict(T=1.0, dt=1e-3)
    args.update(kw)
    with pytest.raises(TypeError, match=match):
        sim.simulate(PAPER, **args)


def test_memory_refusal_names_record_every_before_any_allocation():
    # T = 5000 at dt = 1e-4 records 50 million samples (14 GB at every step): refused up front
    with pytest.raises(ValueError, match="record_every=1 would record 50000001 samples") as info:
        sim.simulate(PAPER, T=5000.0, dt=1e-4, memory_budget_bytes=2 * 10**9)
    assert "record_every >= 8" in str(info.value)
    spec = sim.RunSpec.build(PAPER, T=5000.0, dt=1e-4, record_every=1000, memory_budget_bytes=2 * 10**9)
    assert spec.record_bytes == 50001 * sim.RECORD_BYTES < 2 * 10**9


def test_divergence_is_reported_with_time_and_state():
    K = np.zeros((3, 6))
    K[0, 1] = -20.0  # positive velocity feedback through B = -3.464: unstable
    with pytest.raises(sim.SimulationDiverged, match=r"diverged at t = [0-9.]+ .*\(x2\)"):
        sim.simulate(PAPER, T=50.0, dt=1e-3, K=K, compensate=False, allow_unstable=True)


def test_implicit_scheme_in_the_compensated_closed_loop():
    # the estimate feeds back into the plant: the implicit step must not fall into a one-step
    # oscillation. Chattering (half the spread of sample-to-sample increments) of every estimate
    # stays at the level of g's own increments, dt max|g'|, far below explicit Euler's
    from stewart import metrics

    dt = 1e-4
    imp = sim.simulate(PAPER, T=20.0, dt=dt, scheme="implicit")
    eul = sim.simulate(PAPER, T=20.0, dt=dt, scheme="euler")
    win = (8.0, 20.0)
    gdot = np.abs(np.diff(imp.g, axis=0) / dt).max()
    for z in (imp.estimates["third"].z, imp.estimates["second"].zeq):
        assert metrics.chattering_amplitude(imp.t, z, win).max() < 2 * dt * gdot
    assert metrics.chattering_amplitude(eul.t, eul.estimates["third"].z, win).max() > 2 * dt * gdot
    late = imp.t > 8
    assert np.abs(imp.g[late] - imp.estimates["third"].z[late]).max() < 3 * dt * gdot + 1e-6
    assert np.abs(imp.g[late] - imp.estimates["second"].zeq[late]).max() < 10 * dt * gdot + 1e-6  # no filter needed


def test_implicit_and_euler_agree_as_dt_shrinks():
    diffs = []
    for dt in (4e-4, 2e-4, 1e-4):
        a = sim.simulate(PAPER, T=6.0, dt=dt, scheme="implicit")
        b = sim.simulate(PAPER, T=6.0, dt=dt, scheme="euler")
        diffs.append(np.abs(a.x - b.x).max())
    assert diffs[0] > diffs[1] > diffs[2]
    slope = np.polyfit(np.log([4e-4, 2e-4, 1e-4]), np.log(diffs), 1)[0]
    assert slope > 0.5


def test_noise_enters_the_measurement_only():
    n = int(round(2.0 / 1e-3)) + 1
    noise = np.zeros((n, 3))
    a = sim.simulate(PAPER, T=2.0, dt=1e-3, noise=noise)
    b = sim.simulate(PAPER, T=2.0, dt=1e-3)
    np.testing.assert_array_equal(a.x, b.x)
    with pytest.raises(ValueError, match=r"noise must have shape \(2001, 3\)"):
        sim.simulate(PAPER, T=2.0, dt=1e-3, noise=np.zeros((5, 3)))


@pytest.mark.parametrize("module", ["observers", "simulation"])
def test_the_old_schemes_name_is_gone(module):
    import importlib

    with pytest.raises(AttributeError, match="no attribute 'SCHEMES'"):
        importlib.import_module(f"stewart.{module}").SCHEMES


def test_the_divergence_test_on_bits_is_the_test_on_magnitudes():
    # the loop flags |x| > BLOWUP or NaN through an integer max of the bits of |x|: the same set,
    # since positive float64 are ordered as their bit patterns, with inf and every NaN above
    from stewart import _engine as kernels

    B = kernels.BLOWUP
    rng = np.random.default_rng(0)
    x = np.concatenate([[0.0, -0.0, B, -B, np.nextafter(B, np.inf), np.nextafter(B, 0), np.inf, -np.inf, np.nan,
                         -np.nan, 5e-324, np.finfo(float).max],
                        rng.standard_normal(1000) * 10.0 ** rng.integers(-300, 300, 1000)])
    bits = x.view(np.uint64) & np.uint64(kernels.ABS_BITS)
    assert np.array_equal(bits <= np.uint64(kernels.BLOWUP_BITS), np.abs(x) <= B)
    assert np.float64(B).view(np.uint64) == kernels.BLOWUP_BITS


def test_linear_maps_are_keyed_on_values_and_owned_by_the_caller():
    K = paper_gains()
    m1 = runner.linear_maps(PAPER, K)
    m1.vals[:] = 0.0  # a caller's arrays are its own: the next call does not see this
    m2 = runner.linear_maps(PAPER, K.copy())
    assert np.all(m2.vals != 0.0)
    m3 = runner.linear_maps(PAPER, 2.0 * K)  # other values, same pattern: other triplet values
    np.testing.assert_array_equal(m3.dst, m2.dst)
    assert not np.array_equal(m3.vals, m2.vals)
    fresh = runner._build_maps(PAPER, K, "third", True, "linear", 1, ("second", "third"))
    for a, b in zip(m2, fresh):
        np.testing.assert_array_equal(a, b)
    assert len(runner._MAPS) <= runner._MAPS_KEPT


@pytest.mark.parametrize("kw", [dict(), dict(scheme="implicit"), dict(noise=disturbances.UniformNoise(1e-3, seed=1)),
                                dict(feedback="second", compensate=False),
                                dict(observers={"hg": ExtendedHighGainObserver(0.1)}, feedback="hg", scheme="implicit")],
                         ids=["euler", "implicit", "noise", "second", "ehgo"])
def test_no_call_reads_the_scratch_rows_a_previous_call_left(kw):
    # kernels.SCRATCH_ROWS may be left stale by a call (the one-lane loop does): poisoning them
    # with NaN before every call of a chunked run must change nothing
    from stewart import _engine as kernels
    from stewart._engine import generate

    run_linear = generate.generic().run_linear  # the generic loop that runs
    spec = sim.RunSpec.build(PAPER, T=0.5, dt=1e-3, **kw)
    whole = spec.kernel_inputs()
    whole.run(run_linear, spec)
    cut = spec.kernel_inputs()
    rows = np.array(kernels.SCRATCH_ROWS)
    for k0, k1 in ((0, 1), (1, 137), (137, 138), (138, spec.nsteps + 1)):
        cut.V[rows] = np.nan
        run_linear(cut.V, k0, k1, cut.config, cut.maps, cut.wind, cut.noise, cut.records, cut.metrics,
                           cut.status, cut.work, 0)
    assert not np.any(cut.status)
    carried = np.setdiff1d(np.arange(kernels.NV), rows)
    np.testing.assert_array_equal(cut.V[carried], whole.V[carried])
    for a, b in zip(cut.records, whole.records):
        np.testing.assert_array_equal(a, b)
    # and the poison test has teeth: a pending row (F_j of step k, read by the next step's observers) matters
    bad = spec.kernel_inputs()
    for k0, k1 in ((0, 137), (137, spec.nsteps + 1)):
        bad.V[kernels.STATE_ROWS["F_second"]] = np.nan
        run_linear(bad.V, k0, k1, bad.config, bad.maps, bad.wind, bad.noise, bad.records, bad.metrics,
                           bad.status, bad.work, 0)
    assert not np.array_equal(bad.records.x, whole.records.x, equal_nan=True)
