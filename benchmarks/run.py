"""``make bench``: the closed loop per step against C baselines, the ensemble against C on all cores.

Every number is a minimum over repeats interleaved in one run, and only the ratios within a run
mean anything on a noisy machine.

* the fastest C written for eq. (31)'s closed loop (``fast_paper.c``: the engine's algorithm with
  the model's structure written out, no pow), at ``-O2 -march=native`` and ``-O3 -march=native``;
  the old literal translation (``closed_loop.c``: dense, ``pow``, precomputed wind) as a second line,
  and the fast loop with ``-ffp-contract=off`` (no fused multiply-adds) for what fusing is worth;
* the same loop with dense matrices (``dense.c``) for the derived, coupled model;
* ``simulate()`` end to end on both, recording every step like the C loops (fresh arrays each call):
  at T = 35 it takes the one-lane loop written for the run's structure (:mod:`stewart._engine.generate`);
  the generic one-body loop (``generate.generic().run_linear``: closed_loop, its phases substituted) is
  the line below it;
* ``simulate_ensemble``: 1,000 runs of T = 35 against the fastest C loop on all cores;
* the platform: the mechanism's lanes against the linear derived model's with the same gains, and a
  2,000-run nonlinear basin to 2T;
* the worst-case search (:func:`stewart.falsify.worst_initial_condition`): its runs per second against
  ``simulate_ensemble`` on populations of the same size;
* the falsification race (:mod:`benchmarks.falsification`): ours and PSY-TaLiRo's DualAnnealing, each
  with and without the same hints, at a radius where no hint fails, over 20 trials, counted run by run;
* ``solve_ivp``, Levant's differentiator against per-sample Python loops, and the first-call time.
"""
from __future__ import annotations

import ctypes
import functools
import hashlib
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from stewart import _engine as kernels
from stewart._engine import generate
from stewart import control, ensemble, paths
from stewart.model import derived_model, paper_model
from stewart.observers import ExtendedHighGainObserver, differentiate, nonrecursive_gains, second_order_gains, third_order_gains
from stewart.simulation import X0_PAPER, RunSpec, simulate

from . import falsification

HERE = Path(__file__).resolve().parent
#: The third observer of the "three observers" rows (its eps: notebook 08's at equal convergence time, rounded).
HG = {"ehgo": ExtendedHighGainObserver(eps=0.075)}
P = ctypes.POINTER(ctypes.c_double)


@functools.lru_cache(maxsize=None)
def _toolchain() -> bytes:
    """What a -march=native build depends on beside its source and flags: the compiler's version and this CPU."""
    gcc = subprocess.run(["gcc", "--version"], capture_output=True, check=True).stdout.splitlines()[0]
    cpu = sorted({line for line in Path("/proc/cpuinfo").read_text().splitlines()
                  if line.startswith(("model name", "flags"))})
    return b"\0".join([gcc, *(line.encode() for line in cpu)])


def _lib(name: str, flags: list[str], src: Path | None = None):
    """``<name>.c`` (or ``src``) built with ``flags``, once: the library is named by a hash of its source, the
    flags, the compiler and the CPU (an mtime alone served a build for another CPU, or by another gcc), and
    written under another name first, so a build interrupted or racing another is never loaded half written."""
    src = HERE / f"{name}.c" if src is None else src
    key = hashlib.sha256(b"\0".join([src.read_bytes(), " ".join(flags).encode(), _toolchain()])).hexdigest()[:16]
    out = paths.BUILD / "bench" / f"{name}-{key}.so"
    out.parent.mkdir(parents=True, exist_ok=True)
    if not out.exists():
        part = out.with_name(f"{out.stem}.{os.getpid()}.part.so")
        subprocess.run(["gcc", *flags, "-shared", "-fPIC", "-o", str(part), str(src), "-lm"], check=True)
        os.replace(part, out)
    lib = ctypes.CDLL(str(out))
    if hasattr(lib, "closed_loop"):
        lib.closed_loop.restype = ctypes.c_long
    if hasattr(lib, "closed_loop_metrics"):
        lib.closed_loop_metrics.restype = ctypes.c_long
    return lib


def _ptr(a):
    return a.ctypes.data_as(P)


@functools.lru_cache(maxsize=1)
def _paper_widths() -> tuple:
    """Widths of the records of a run of the paper's two observers (what the C loops write)."""
    return tuple(w for w in RunSpec.build(paper_model(), T=1.0, dt=0.5).record_widths() if w)


def _records(n_rec):
    return [np.empty((n_rec, w)) for w in _paper_widths()]


def _fast_params(m, K, dt):
    ks, kt = second_order_gains(1.0), third_order_gains(1.0)
    Bp = np.linalg.pinv(m.channel_input())
    return np.array([m.A[1, 0], m.A[3, 2], m.A[5, 4], m.B[1, 0], m.B[3, 1], m.B[5, 2], K[0, 1], K[1, 3], K[2, 1],
                     K[2, 3], K[2, 5], Bp[0, 0], Bp[1, 1], Bp[2, 2], m.Gwx[0, 1, 0], m.Gwx[1, 3, 4], m.Gw[3, 1],
                     m.Gwx[1, 5, 2], ks[0], ks[1], kt[0], kt[1], kt[2], math.sqrt(dt), 0.1, 0.5, 1.0, 0.0])


def _fast_call(lib, prm, dt, n, every):
    x0 = np.array(X0_PAPER)
    xf = np.empty(6)

    def call():
        rec = _records(n // every + 1 if every else 0)
        k = lib.closed_loop(_ptr(prm), _ptr(x0), ctypes.c_double(dt), ctypes.c_long(n), ctypes.c_long(every),
                            *(_ptr(r) for r in rec), _ptr(xf))
        assert k == 0, f"the C loop diverged at step {k}"
        return xf.copy()
    return call


def _dense_call(lib, m, K, dt, n, every):
    ks, kt = second_order_gains(1.0), third_order_gains(1.0)
    arrs = [np.ascontiguousarray(a, dtype=float) for a in
            (m.A, m.B, m.Gw, m.Gwx, K, np.linalg.pinv(m.channel_input()),
             np.r_[ks, kt, math.sqrt(dt), 0.1, 0.5, 1.0, 0.0], np.array(X0_PAPER))]
    xf = np.empty(6)

    def call():
        rec = _records(n // every + 1 if every else 0)
        k = lib.closed_loop(*(_ptr(a) for a in arrs), ctypes.c_double(dt), ctypes.c_long(n), ctypes.c_long(every),
                            *(_ptr(r) for r in rec), _ptr(xf))
        assert k == 0, f"the C loop diverged at step {k}"
        return xf.copy()
    return call


def _literal_call(lib, m, dt, n):
    """The old literal C translation: dense, pow, the wind as a precomputed array."""
    K = control.paper_gains()
    ks, kt = second_order_gains(1.0), third_order_gains(1.0)
    t = np.arange(n + 1) * dt
    w = np.stack([0.1 + 0.5 * np.sin(t)] * 2, axis=1)
    arrs = [np.ascontiguousarray(a, dtype=float) for a in (m.A, m.B, m.Gw, m.Gwx, K,
                                                           np.linalg.pinv(m.channel_input()), np.array(X0_PAPER), w)]
    where = np.zeros(2, dtype=np.int64)

    def call():
        rec = [np.empty((n + 1, k)) for k in (6, 3, 3, 6, 3, 3, 6, 3)]
        lib.closed_loop(*(_ptr(a) for a in arrs), ctypes.c_double(dt), ctypes.c_long(n), ctypes.c_long(1),
                        _ptr(np.ascontiguousarray(ks)), _ptr(np.ascontiguousarray(kt)), ctypes.c_double(math.sqrt(dt)),
                        ctypes.c_int(1), ctypes.c_int(1), *(_ptr(r) for r in rec),
                        where.ctypes.data_as(ctypes.POINTER(ctypes.c_long)))
    return call


def _generic_call(model, T, dt, K=None, record_every=1):
    """simulate()'s work through the generic loop instead of the specialized one (no Trajectory)."""
    spec = RunSpec.build(model, T=T, dt=dt, K=K, record_every=record_every)

    def call():
        spec.kernel_inputs().run(generate.generic().run_linear, spec)
    return call


def _c_on_all_cores(lib, prm, dt, n, cores, per_thread=24, repeat=3) -> float:
    """Seconds per run of the fastest C loop (no records) with ``cores`` threads running it at once.

    ctypes releases the GIL, so the threads run in parallel: the machine's real throughput on all
    its cores at this moment (a shared core counts as what it gives), the ensemble's fair baseline.
    """
    import concurrent.futures as cf

    calls = [_fast_call(lib, prm, dt, n, 0) for _ in range(cores)]

    def work(call):
        for _ in range(per_thread):
            call()

    best = math.inf
    with cf.ThreadPoolExecutor(max_workers=cores) as pool:
        list(pool.map(work, calls))  # warm-up
        for _ in range(repeat):
            t0 = time.perf_counter()
            list(pool.map(work, calls))
            best = min(best, time.perf_counter() - t0)
    return best / (per_thread * cores)


def _simd_lib():
    """simd_paper.c: fast_paper.c's loop, one run per lane of the CPU's widest vector register (8 with
    AVX-512, 4 with AVX2; None with neither); its ``lanes`` attribute says how many."""
    flags = set(Path("/proc/cpuinfo").read_text().split())
    if "avx512f" in flags:
        lanes, width = 8, ["-mprefer-vector-width=512"]
    elif "avx2" in flags:
        lanes, width = 4, []
    else:
        return None
    lib = _lib("simd_paper", ["-O3", "-march=native", *width, "-ffp-contract=off", f"-DLANES={lanes}"])
    lib.lanes = lanes
    return lib


def _simd_runs(lib, prm, dt, n, x0s, metrics=None):
    """Final states (N, 6) and divergence steps (N,) of the runs from ``x0s``, ``lib.lanes`` at a time (N a
    multiple of it). ``metrics`` (klo, khi, tol): the loop that tracks simulate_ensemble's metrics too, whose
    values (N, NMET, 6) come third."""
    xf, div, L = np.empty_like(x0s), np.zeros(len(x0s), dtype=np.int64), lib.lanes
    M = np.empty((len(x0s) // L, 6, 6, L))
    for g in range(0, len(x0s), L):
        args = (_ptr(prm), _ptr(x0s[g:g + L]), ctypes.c_double(dt), ctypes.c_long(n),
                div[g:].ctypes.data_as(ctypes.POINTER(ctypes.c_long)), _ptr(xf[g:g + L]))
        if metrics is None:
            lib.closed_loop(*args)
        else:
            klo, khi, tol = metrics
            lib.closed_loop_metrics(*args, ctypes.c_long(klo), ctypes.c_long(khi), ctypes.c_double(tol),
                                    _ptr(M[g // L]))
    if metrics is None:
        return xf, div
    return xf, div, M.transpose(0, 3, 1, 2).reshape(len(x0s), 6, 6)


def _simd_agrees(lib, prm, dt, n) -> str:
    """Whether simd_paper.c gives fast_paper.c's numbers to the bit, lane by lane (both -ffp-contract=off)."""
    scalar = _lib("fast_paper", ["-O3", "-march=native", "-ffp-contract=off"])
    x0s = np.ascontiguousarray(ensemble.sample_ball(0.9, 16, seed=1))
    xf, div = _simd_runs(lib, prm, dt, n, x0s)
    same = 0
    for i, x0 in enumerate(x0s):
        xs = np.empty(6)
        k = scalar.closed_loop(_ptr(prm), _ptr(np.ascontiguousarray(x0)), ctypes.c_double(dt), ctypes.c_long(n),
                               ctypes.c_long(0), *([None] * 9), _ptr(xs))
        same += k == div[i] and (k != 0 or np.array_equal(xs.view(np.uint64), xf[i].view(np.uint64)))
    return f"{same} of {len(x0s)} runs to the bit ({int(np.sum(div > 0))} diverging, at the same step)"


def _simd_metrics_agree(lib, prm, m, T, dt, n) -> str:
    """How closed_loop_metrics' metrics compare with simulate_ensemble's on 8 runs. The two loops are not
    equal to the bit (the C is fast_paper.c's, with no fused multiply-add), and chattering amplifies the
    difference, so the window maxima agree to a few per cent; the convergence steps agree exactly."""
    x0 = np.ascontiguousarray(ensemble.sample_ball(0.5, 8, seed=2))
    klo, khi = ensemble._window_steps((T / 2, T), dt, n)
    _, div, M = _simd_runs(lib, prm, dt, n, x0, (klo, khi, 1e-2))
    res = ensemble.simulate_ensemble(m, x0, T=T, dt=dt)
    worst, same = 0.0, True
    for o, name in enumerate(("second", "third")):
        mt, q = res.metrics[name], slice(3 * o, 3 * o + 3)
        for row, ours in ((2, mt.max_velocity_error), (3, mt.max_position_error), (4, mt.identification)):
            worst = max(worst, float(np.max(np.abs(M[:, row, q] / ours - 1))))
        same &= bool(np.array_equal((M[:, 0, q] + 1) * dt, mt.convergence_t))
    return (f"against simulate_ensemble on 8 runs: convergence steps {'equal' if same else 'DIFFER'}, window maxima "
            f"within {100 * worst:.0f} % ({int(np.sum(div > 0))} diverged)")


def _simd_on_all_cores(lib, prm, dt, n, x0s, cores, repeat=3, metrics=None) -> float:
    """Wall seconds for the runs from ``x0s`` with ``cores`` threads each taking groups of ``lib.lanes`` (ctypes
    drops the GIL); ``metrics`` as in :func:`_simd_runs`."""
    import concurrent.futures as cf

    L = lib.lanes
    parts = np.array_split(np.arange(len(x0s) // L), cores)
    best = math.inf
    with cf.ThreadPoolExecutor(max_workers=cores) as pool:
        for _ in range(repeat + 1):  # the first is the warm-up
            t0 = time.perf_counter()
            list(pool.map(lambda p: _simd_runs(lib, prm, dt, n, np.ascontiguousarray(x0s[p[0] * L:(p[-1] + 1) * L]),
                                               metrics) if len(p) else None, parts))
            best = min(best, time.perf_counter() - t0)
    return best


#: The SIMD C baseline of issue 40, run where it lives (never copied into the project): ``fast_lanes.c``
#: (8 runs per AVX-512 register, the state in registers) or its AVX2 port; ``STEWART_SIMD_BASELINE`` moves it.
SIMD_BASELINE = Path(os.environ.get("STEWART_SIMD_BASELINE", paths.ROOT.parent / "shared" / "baselines" / "simd"))


@functools.lru_cache(maxsize=None)
def _baseline_lib():
    """The shared baseline built for this CPU (``lib.source`` its file), or a string saying why there is none."""
    flags = set(Path("/proc/cpuinfo").read_text().split())
    name = "fast_lanes.c" if "avx512f" in flags else "fast_lanes_avx2.c" if "avx2" in flags else None
    if name is None:
        return "this CPU has neither AVX-512 nor AVX2"
    src = SIMD_BASELINE / name
    if not src.is_file():
        return f"{src} is not here (STEWART_SIMD_BASELINE names its folder)"
    lib = _lib(src.stem, ["-O3", "-march=native", "-fopenmp"], src=src)
    lib.ensemble.restype = ctypes.c_long
    lib.source = src
    return lib


def _baseline_runs(lib, prm, x0, dt, n, tol, klo, khi, threads):
    """The baseline's ensemble (its ``ensemble`` entry, as its common.py calls it): final states, status."""
    x0 = np.ascontiguousarray(x0, dtype=float)
    N = x0.shape[0]
    xf, M, st = np.empty((N, 6)), np.empty((N, 30)), np.empty((N, 3), dtype=np.int64)
    pl = ctypes.POINTER(ctypes.c_long)
    lib.ensemble(_ptr(prm), _ptr(x0), ctypes.c_long(N), ctypes.c_double(dt), ctypes.c_long(n), ctypes.c_double(tol),
                 ctypes.c_long(klo), ctypes.c_long(khi), ctypes.c_int(threads), _ptr(xf), _ptr(M), st.ctypes.data_as(pl))
    return xf, st


def _race(cands: dict, repeat: int) -> dict:
    """Minimum wall time of each candidate over ``repeat`` interleaved rounds (after one warm-up)."""
    for f in cands.values():
        f()
    best = {k: math.inf for k in cands}
    for _ in range(repeat):
        for k, f in cands.items():
            t0 = time.perf_counter()
            f()
            best[k] = min(best[k], time.perf_counter() - t0)
    return best


def _ivp_ns_per_step(T, dt):
    from scipy.integrate import solve_ivp

    m = paper_model()
    A, B, K = m.A, m.B, control.paper_gains()
    Bp = np.linalg.pinv(m.channel_input())
    a2, a1 = second_order_gains(1.0)
    k1, k2, k3 = third_order_gains(1.0)
    tau = math.sqrt(dt)

    def sp(e, p):
        return np.sign(e) * np.abs(e) ** p

    def rhs(t, s):
        x, xs, xt, zf, zt = s[:6], s[6:12], s[12:18], s[18:21], s[21:24]
        w = np.full(2, 0.1 + 0.5 * math.sin(t))
        y = x[::2]
        u = K @ xt - Bp @ zt
        g = m.perturbation(w, x)
        ds = np.empty(24)
        ds[:6] = A @ x + B @ u + g
        es, et = y - xs[::2], y - xt[::2]
        zeq = a1 * np.sign(es)
        F = A[1::2, ::2] @ y + B[1::2] @ u
        ds[6:12:2] = xs[1::2] + a2 * sp(es, 0.5)
        ds[7:12:2] = F + A[1::2, 1::2] @ xs[1::2] + zeq
        ds[12:18:2] = xt[1::2] + k1 * sp(et, 2 / 3)
        ds[13:18:2] = F + A[1::2, 1::2] @ xt[1::2] + k2 * sp(et, 1 / 3) + zt
        ds[18:21] = (zeq - zf) / tau
        ds[21:24] = k3 * np.sign(et)
        return ds

    s0 = np.zeros(24)
    s0[:6] = X0_PAPER
    s0[6:12:2] = s0[0:6:2]
    s0[12:18:2] = s0[0:6:2]
    t0 = time.perf_counter()
    solve_ivp(rhs, (0, T), s0, max_step=dt, rtol=1e-6, atol=1e-9)
    return (time.perf_counter() - t0) / (T / dt) * 1e9


def _differentiator_line():
    y = np.sin(np.arange(0, 5, 1e-4))
    t_d = _race({"d": lambda: differentiate(y, 1e-4, order=2)}, 5)["d"]
    k0, k1, k2 = (float(v) for v in nonrecursive_gains((2.0, 1.5, 1.1)))

    def py_loop(y, dt):  # the same explicit Euler, plain floats
        z0, z1, z2 = float(y[0]), 0.0, 0.0
        out = []
        for yj in y.tolist():
            out.append((z0, z1, z2))
            e = yj - z0
            s = 1.0 if e > 0 else (-1.0 if e < 0 else 0.0)
            ae = abs(e)
            z0, z1, z2 = (z0 + dt * (z1 + k0 * ae ** (2 / 3) * s), z1 + dt * (z2 + k1 * ae ** (1 / 3) * s),
                          z2 + dt * k2 * s)
        return out

    m = 5000
    t_py = _race({"p": lambda: py_loop(y[:m], 1e-4)}, 2)["p"] * y.size / m
    return (f"differentiate (order 2, {y.size} samples): {t_d / y.size * 1e9:.1f} ns/sample; a per-sample Python "
            f"loop: {t_py / y.size * 1e9:.0f} ns/sample ({t_py / t_d:.0f}x slower)")


def _compile_time():
    code = ("import time; t0 = time.perf_counter(); from stewart.model import paper_model; "
            "from stewart.simulation import simulate; t1 = time.perf_counter(); "
            "simulate(paper_model(), T=0.01, dt=1e-3); t2 = time.perf_counter(); "
            "print(t1 - t0, t2 - t1)")
    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ, NUMBA_CACHE_DIR=d)
        cold = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
        warm = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return [float(v) for v in cold.stdout.split()], [float(v) for v in warm.stdout.split()]


def _search_lines(T: float = 35.0, dt: float = 1e-4, mu: float = 0.67) -> list[str]:
    """The worst-case search's own rate against simulate_ensemble's on populations of the same sizes.

    Both at Section VI's conditions (runs to 2T = 70, dt = 1e-4), the search minimizing (not stopping
    at its first counterexample): its overhead is everything but the ensembles (CMA-ES, the margins,
    the bookkeeping).
    """
    from stewart import falsify

    m = paper_model()
    budget = 512
    ensemble.simulate_ensemble(m, np.zeros((1, 6)), T=10 * dt, dt=dt)  # the compiled loop loaded before any timing
    t0 = time.perf_counter()
    s = falsify.worst_initial_condition(m, mu, T=T, dt=dt, budget=budget, seed=0)
    t_search = time.perf_counter() - t0
    generations = len(s.history) - 1  # one entry per population: the first, then CMA-ES's of 16
    sizes = [s.runs - 16 * generations] + [16] * generations
    t_raw, t_all = 0.0, 0.0
    for k, n in enumerate(sizes):  # the same work as the search's (margins only), then every metric
        x0 = ensemble.sample_ball(mu, n, seed=100 + k)
        t0 = time.perf_counter()
        ensemble.simulate_ensemble(m, x0, T=2 * T, dt=dt, window=(T / 2, T), metrics="margins")
        t_raw += time.perf_counter() - t0
        t0 = time.perf_counter()
        ensemble.simulate_ensemble(m, x0, T=2 * T, dt=dt, window=(T / 2, T))
        t_all += time.perf_counter() - t0
    return [f"worst-case search (worst_initial_condition, |x0| <= {mu}, T = {T} to 2T, dt = {dt}, CMA-ES generations of 16):",
            f"  inside the search          {s.runs / t_search:7.1f} runs/s   ({s.runs} runs, {t_search:.1f} s)",
            f"  simulate_ensemble, same populations, random x0, margins only {sum(sizes) / t_raw:7.1f} runs/s   "
            f"({t_raw:.1f} s); every metric {sum(sizes) / t_all:7.1f} runs/s ({t_all:.1f} s): margins only / every "
            f"metric {t_raw / t_all:.2f}",
            f"  -> search overhead: {t_search / t_raw - 1:+.1%} (target <= +10%)"]


T_BENCH, DT_BENCH = 35.0, 1e-4  # Section VI's horizon and step


def _steps() -> tuple[int, int]:
    n = int(round(T_BENCH / DT_BENCH))
    return n, n + 1


@functools.lru_cache(maxsize=None)
def _fast_libs() -> dict:
    """The fastest C (``fast_paper.c``) at -O2 and -O3, built once per run and shared by the parts that use it."""
    return {f: _lib("fast_paper", ["-O2" if f == "O2" else "-O3", "-march=native"]) for f in ("O2", "O3")}


def _paper_params():
    return _fast_params(paper_model(), control.paper_gains(), DT_BENCH)


def part_paper() -> None:
    """eq. (31)'s closed loop per step: simulate(), the generic loop, against the C loops."""
    T, dt = T_BENCH, DT_BENCH
    n, steps = _steps()
    ns = lambda s: s / steps * 1e9  # noqa: E731
    m, prm, fast = paper_model(), _paper_params(), _fast_libs()
    unfused = _lib("fast_paper", ["-O3", "-march=native", "-ffp-contract=off"])
    literal = _lib("closed_loop", ["-O2"])
    print(f"closed loop of Section VI, {steps} steps (T = {T}, dt = {dt}), plant + both observers + filter + control;")
    print("end to end = fresh record arrays, every step recorded, as simulate() does by default")
    cands = {
        "C fast -O2 -march=native": _fast_call(fast["O2"], prm, dt, n, 1),
        "C fast -O3 -march=native": _fast_call(fast["O3"], prm, dt, n, 1),
        "C fast, no records (-O3)": _fast_call(fast["O3"], prm, dt, n, 0),
        "C fast -O3, -ffp-contract=off": _fast_call(unfused, prm, dt, n, 1),
        "C literal translation (-O2, pow)": _literal_call(literal, m, dt, n),
        "simulate() end to end": lambda: simulate(m, T=T, dt=dt),
        "simulate(), three observers": lambda: simulate(m, T=T, dt=dt, observers=HG),
        "compiled loop, no records": lambda: simulate(m, T=T, dt=dt, record_every=n),
        "generic loop end to end": _generic_call(m, T, dt),
        "generic loop, no records": _generic_call(m, T, dt, record_every=n),
    }
    t = _race(cands, 5)
    c_best = min(t["C fast -O2 -march=native"], t["C fast -O3 -march=native"])
    lit = t["C literal translation (-O2, pow)"]
    print("eq. (31), the paper's model:")
    for k, v in t.items():
        extra = ""
        if k not in ("C fast -O2 -march=native", "C fast -O3 -march=native"):
            extra = f"   {v / c_best:.2f}x fastest C, {v / lit:.2f}x literal C"
        print(f"  {k:36s} {ns(v):7.1f} ns/step{extra}")
    ratio_paper = t["simulate() end to end"] / c_best
    print(f"  -> simulate() / fastest C: {ratio_paper:.2f} (target <= 1.1); compute only (no records): "
          f"{t['compiled loop, no records'] / t['C fast, no records (-O3)']:.2f}; three observers / two "
          f"(the extended high-gain one added, its records too): {t['simulate(), three observers'] / t['simulate() end to end']:.2f}")
    xc = _fast_call(fast["O3"], prm, dt, n, 0)()
    xs = simulate(m, T=T, dt=dt, record_every=n).x[-1]
    print(f"  max |x(T) C - x(T) simulate()|: {np.abs(xc - xs).max():.1e} (gcc may contract to FMA; chattering "
          "amplifies ulps)")
    ivp = _ivp_ns_per_step(0.05, dt)
    print(f"solve_ivp (RK45, max_step=dt): {ivp:.0f} ns/step, {ivp / ns(c_best):.0f}x the fastest C (horizon 0.05)")


def part_derived() -> None:
    """The derived (coupled) model per step against dense C."""
    T, dt = T_BENCH, DT_BENCH
    n, steps = _steps()
    D = derived_model()
    KD = control.optimize_gains(D, "Q_tilde", seed=0, n_starts=2).K
    dense = {f: _lib("dense", ["-O2" if f == "O2" else "-O3", "-march=native"]) for f in ("O2", "O3")}
    cands = {
        "C dense -O2 -march=native": _dense_call(dense["O2"], D, KD, dt, n, 1),
        "C dense -O3 -march=native": _dense_call(dense["O3"], D, KD, dt, n, 1),
        "simulate() end to end": lambda: simulate(D, T=T, dt=dt, K=KD),
        "generic loop end to end": _generic_call(D, T, dt, K=KD),
    }
    t = _race(cands, 5)
    c_dense = min(t["C dense -O2 -march=native"], t["C dense -O3 -march=native"])
    print("derived (coupled) model, optimal Q~ gains:")
    for k, v in t.items():
        print(f"  {k:36s} {v / steps * 1e9:7.1f} ns/step   {v / c_dense:.2f}x dense C")
    print(f"  -> simulate() / dense C: {t['simulate() end to end'] / c_dense:.2f} (target <= 1.1)")


def part_ensemble() -> None:
    """simulate_ensemble against the scalar C loop on all cores, then against the SIMD C (simd_paper.c)."""
    T, dt = T_BENCH, DT_BENCH
    n, steps = _steps()
    m, prm, fast = paper_model(), _paper_params(), _fast_libs()
    N = 1000
    cores = os.cpu_count() or 1
    x0 = ensemble.sample_ball(1.0, N, seed=0)
    wind_V = ensemble.WindInV(v0=0.6, w0=0.6, seeds=np.arange(N))
    c_all = _c_on_all_cores(fast["O3"], prm, dt, n, cores) * N
    # the C loop's work is Section VI's wind (one sinusoid per axis); winds in V carry four, 1.3x the step's work
    t = _race({"paper wind": lambda: ensemble.simulate_ensemble(m, x0, T=T, dt=dt),
               "three observers": lambda: ensemble.simulate_ensemble(m, x0, T=T, dt=dt, observers=HG),
               "winds in V": lambda: ensemble.simulate_ensemble(m, x0, T=T, dt=dt, wind=wind_V)}, 1)
    print(f"ensemble: {N} runs of T = {T} at dt = {dt}, metrics on the fly, {kernels.LANES} lanes, {cores} threads")
    print(f"  fastest C loop (no records), {cores} threads at once, per {N} {c_all:5.2f} s   {N / c_all:7.1f} runs/s")
    for k, v in t.items():
        print(f"  simulate_ensemble, {k:16s}   {v:7.2f} s   {N / v:7.1f} runs/s   "
              f"{v / (N * steps) * 1e9 * cores:.1f} ns per run-step per core   {v / c_all:.2f}x fastest C")
    print(f"  -> ensemble / fastest C on all cores, the same loop (Section VI's wind): {t['paper wind'] / c_all:.2f} "
          f"(target <= 0.7, aim 0.5); winds in V (4 modes per axis): {t['winds in V'] / c_all:.2f}; "
          f"three observers / two: {t['three observers'] / t['paper wind']:.2f}")
    simd = _simd_lib()
    if simd is None:
        print("  SIMD C: this CPU has neither AVX-512 nor AVX2 (simd_paper.c not timed)")
    else:
        x512 = np.ascontiguousarray(ensemble.sample_ball(1.0, 512, seed=0))
        klo, khi = ensemble._window_steps((T / 2, T), dt, n)
        t_simd = _simd_on_all_cores(simd, prm, dt, n, x512, cores)
        t_simd_m = _simd_on_all_cores(simd, prm, dt, n, x512, cores, metrics=(klo, khi, 1e-2))
        t_ens = _race({"ens": lambda: ensemble.simulate_ensemble(m, x512, T=T, dt=dt)}, 2)["ens"]
        per = lambda s: s / (512 * steps) * 1e9 * cores  # noqa: E731
        isa = "AVX-512" if simd.lanes == 8 else "AVX2"
        print(f"  SIMD C (simd_paper.c: {simd.lanes} runs per {isa} register, state in registers), 512 runs on "
              f"{cores} threads: {t_simd:.2f} s, {per(t_simd):.1f} ns per lane-step per core; agrees with "
              f"fast_paper.c: {_simd_agrees(simd, prm, dt, n)}")
        print(f"  SIMD C with simulate_ensemble's metrics too (closed_loop_metrics): {t_simd_m:.2f} s, "
              f"{per(t_simd_m):.1f} ns per lane-step per core; {_simd_metrics_agree(simd, prm, m, T, dt, n)}")
        print(f"  simulate_ensemble, the same 512 runs (its metrics on the fly; blocks of {kernels.FUSED_LANES} lanes "
              f"in the fused loop): {t_ens:.2f} s, {per(t_ens):.1f} ns per lane-step per core")
        print(f"  -> ensemble / SIMD C on both cores, the same work (metrics in both): {t_ens / t_simd_m:.2f} "
              f"(target <= 1.25, goal 1.0); against the C without metrics: {t_ens / t_simd:.2f}")
    print("\n".join(_baseline_lines(m, prm, T, dt, n, steps, cores)))


def _baseline_lines(m, prm, T, dt, n, steps, cores) -> list[str]:
    """simulate_ensemble against the shared SIMD C baseline (issue 40), 256 runs, interleaved, and the margin-only
    mode a search runs (the same 256 runs, only what a margin reads)."""
    lib = _baseline_lib()
    if isinstance(lib, str):
        return [f"  shared SIMD baseline: not timed ({lib})"]
    N = 256
    x0 = ensemble.sample_ball(1.0, N, seed=0)
    klo, khi = ensemble._window_steps((T / 2, T), dt, n)
    out = {}
    t = _race({"C": lambda: out.__setitem__("C", _baseline_runs(lib, prm, x0, dt, n, 1e-2, klo, khi, cores)),
               "all": lambda: out.__setitem__("all", ensemble.simulate_ensemble(m, x0, T=T, dt=dt)),
               **{mode: (lambda mode=mode: out.__setitem__(mode, ensemble.simulate_ensemble(m, x0, T=T, dt=dt,
                                                                                               metrics=mode)))
                  for mode in ("margins", "peak")}}, 3)
    xf, st = out["C"]
    res = out["all"]
    div = st[:, 0] != 0
    per = lambda s: s / (N * steps) * 1e9 * cores  # noqa: E731
    agree = (np.array_equal(res.diverged, div) and np.array_equal(res.t_diverged[div], st[div, 1] * dt))
    gap = float(np.max(np.abs(res.x_final[~div] - xf[~div]))) if (~div).any() else 0.0
    return [f"  shared SIMD baseline ({lib.source}: its state in registers, {cores} threads), {N} runs: "
            f"{t['C']:.3f} s, {per(t['C']):.1f} ns per lane-step per core; the same runs diverge at the same "
            f"steps: {agree}; final states within {gap:.1g} (other fused multiply-adds, chattering-amplified)",
            f"  simulate_ensemble, the same {N} runs, every metric: {t['all']:.3f} s, {per(t['all']):.1f} ns per "
            f"lane-step per core; a search's runs, only what its margin reads: {t['margins']:.3f} s (metrics="
            f"'margins', the identification claim), {t['peak']:.3f} s ('peak', the stabilization and physical claims)",
            f"  -> ensemble / shared SIMD baseline: {t['all'] / t['C']:.2f} (target <= 1.25, goal 1.0); a search's "
            f"runs: {t['margins'] / t['C']:.2f} and {t['peak'] / t['C']:.2f}; against every metric: "
            f"{t['margins'] / t['all']:.2f} and {t['peak'] / t['all']:.2f}"]


def part_platform() -> None:
    """The mechanism's lanes against the linear derived model's with the same gains (issue 39's 10x goal), the
    margin modes on both, and a 2,000-run nonlinear basin to 2T (its 3-minute goal)."""
    from stewart import falsify

    T, dt = T_BENCH, DT_BENCH
    n, steps = _steps()
    cores = os.cpu_count() or 1
    D, K = derived_model(), control.corrected_gains()
    N = 256
    x0 = ensemble.sample_ball(0.5, N, seed=0)
    runs = {f"{plant} {mode}": (lambda plant=plant, mode=mode: ensemble.simulate_ensemble(
        D, x0, T=T, dt=dt, K=K, plant=plant, metrics=mode)) for plant in ("linear", "nonlinear")
        for mode in ("all", "peak")}
    t = _race(runs, 3)
    per = lambda s: s / (N * steps) * 1e9 * cores  # noqa: E731
    print(f"the platform: the derived model with the corrected gains (control.corrected_gains), {N} runs from "
          f"|x0| <= 0.5 to T = {T} at dt = {dt}, {cores} threads, interleaved")
    for k, v in t.items():
        print(f"  {k:18s} {v:7.3f} s   {per(v):7.1f} ns per run-step per core")
    print(f"  -> mechanism / linear derived model, the same gains and runs: every metric "
          f"{t['nonlinear all'] / t['linear all']:.2f}, a search's runs ('peak') "
          f"{t['nonlinear peak'] / t['linear peak']:.2f} (goal <= 10); the mechanism's 'peak' against every "
          f"metric: {t['nonlinear peak'] / t['nonlinear all']:.2f}")
    setup = falsify.ClaimSetup(D, K=K, T=T, dt=dt, plant="nonlinear")
    t0 = time.perf_counter()
    b = falsify.basin(setup, 0.9, 2000, seed=0, also=("physical",))
    wall = time.perf_counter() - t0
    print(f"  a nonlinear basin, 2,000 runs from |x0| <= 0.9 to 2T = {2 * T:g} (the divergence and the physical "
          f"claims): {wall:.1f} s (goal <= 180 s on 2 cores); fails {b.n_failed} of {b.n}, physically "
          f"{b.others['physical'].n_failed}")


def _held_out_directions(d0, rng, n: int, deg: float) -> np.ndarray:
    """``n`` unit directions uniform in the cap of ``deg`` degrees around the unit vector ``d0`` (deg >= 180: the
    whole sphere)."""
    if deg >= 180:
        d = rng.normal(size=(n, 6))
        return d / np.linalg.norm(d, axis=1, keepdims=True)
    v = rng.normal(size=(n, 6))
    v -= (v @ d0)[:, None] * d0
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    angle = np.radians(deg) * np.sqrt(rng.uniform(size=n))  # uniform over the cap's disc, to first order
    return np.cos(angle)[:, None] * d0 + np.sin(angle)[:, None] * v


def part_heldout() -> None:
    """Notebook 10's platform searches against held-out checks (issue 39's 0.5 %): sampling evidence, no bound.

    Rung (iv)'s compensated smallest failure radius (the mechanism, 400 runs, seed 0) against the failure
    radius along 256 uniform directions and 4 x 64 in caps of 1-20 degrees around the direction it found,
    drawn from seeds no search uses; rung (iii)'s wind (2,000 runs, seed 0) against three searches of 8,000
    runs from other seeds, their confirmed radii and the knife edges they passed over. About 10 minutes.
    """
    from stewart import falsify
    from stewart.parameters import PhysicalLimits

    D, K = derived_model(), control.corrected_gains()
    mech = falsify.ClaimSetup(D, K=K, T=35.0, dt=1e-4, plant="nonlinear", limits=PhysicalLimits(tilt_max_deg=90.0))
    found = falsify.smallest_failure_radius(mech, budget=400, seed=0, r_max=1.5, rtol=1e-3)
    r0, d0 = found.radius, found.direction
    print(f"held-out checks of notebook 10 (sampling evidence, not bounds); rung (iv), the mechanism, compensated: "
          f"the search's {r0:.5f} in {found.runs} runs")
    rng = np.random.default_rng(12345)  # no search draws from this seed
    for deg, n in ((180, 256), (1, 64), (3, 64), (8, 64), (20, 64)):
        d = _held_out_directions(d0, rng, n, deg)
        t0 = time.perf_counter()
        r = falsify.failure_radius(mech, d, r_max=1.2 if deg >= 180 else 1.2 * r0, rtol=1e-4,
                                   scan=12 if deg >= 180 else 6)
        least = float(np.min(r))
        where = "uniform on the sphere" if deg >= 180 else f"within {deg:g} deg of its direction"
        print(f"  {n} directions {where}: least {least:.5f} ({(r0 / least - 1) * 100:+.2f} % from the search's), "
              f"{int(np.isfinite(r).sum())} fail, {time.perf_counter() - t0:.0f} s")
    lin = falsify.ClaimSetup(D, K=K, T=35.0, dt=1e-4, margin="settle")
    wind = dict(wind="V", r_max=1.5, rtol=1e-3, n_modes=1)
    ours = falsify.smallest_failure_radius(lin, budget=2000, seed=0, **wind)
    print(f"rung (iii), the derived linear model, a wind in V: the search's {ours.radius:.5f} in {ours.runs} runs")
    for seed in (1, 2, 3):
        other = falsify.smallest_failure_radius(lin, budget=8000, seed=seed, **wind)
        edges = ", ".join(f"{e:.5f}" for e in other.knife_edges or ()) or "none"
        print(f"  8,000 runs, seed {seed}: {other.radius:.5f} ({(ours.radius / other.radius - 1) * 100:+.2f} % from "
              f"the search's), knife edges passed over: {edges}")


def part_search() -> None:
    """The worst-case search's runs per second against simulate_ensemble on the same populations."""
    print("\n".join(_search_lines(T_BENCH, DT_BENCH)))


def part_falsification() -> None:
    """The falsification race (benchmarks.falsification): ours and PSY-TaLiRo, with and without the same hints."""
    print("\n".join(falsification.table()[0]))


def part_startup() -> None:
    """Levant's differentiator against per-sample Python loops, and a fresh process's first call."""
    print(_differentiator_line())
    cold, warm = _compile_time()
    print(f"first call in a fresh process: import {cold[0]:.2f} s, compile + run {cold[1]:.2f} s (empty Numba cache); "
          f"with the cache warm: {warm[1]:.3f} s")


#: The parts of the bench, in the order a whole run prints them (``make bench PARTS="ensemble"``: some of them).
PARTS = {"paper": part_paper, "derived": part_derived, "ensemble": part_ensemble, "platform": part_platform,
         "heldout": part_heldout, "search": part_search, "falsification": part_falsification, "startup": part_startup}


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m benchmarks.run", description=__doc__.splitlines()[0].replace("``", ""))
    ap.add_argument("parts", nargs="*", metavar="PART",
                    help=f"parts to run, in their order ({', '.join(PARTS)}); all by default. Each part measures "
                         "its own baselines, so its ratios stand alone. The falsification race takes most of a "
                         "whole run (about 90 minutes on 2 cores); the ensemble part about a minute")
    args = ap.parse_args(argv)
    unknown = [p for p in args.parts if p not in PARTS]
    if unknown:
        ap.error(f"unknown part {', '.join(map(repr, unknown))}: choose from {', '.join(PARTS)}")
    for name, part in PARTS.items():
        if not args.parts or name in args.parts:
            part()
    return 0


if __name__ == "__main__":
    sys.exit(main())
