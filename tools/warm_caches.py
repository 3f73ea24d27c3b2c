"""Compile the engine's common variants once, before ``make suite`` starts its pool of workers.

On an empty Numba cache (a fresh clone) every worker and every notebook kernel that needs a
compiled loop compiles it itself, at the same time as the others: the suite took 271 s with the
cache warm and 405-487 s cold. Here two processes compile the common variants (the generic and the
lanes loop, the one-lane loops of long runs with and without records, both schemes, noise, the
dense derived model, the nonlinear plant, the differentiator) once; the variants this misses compile
where they are first needed, as before. Run with the environment's python.

Usage: ``python tools/warm_caches.py`` (both halves in parallel) or ``python tools/warm_caches.py N``.
"""
from __future__ import annotations

import subprocess
import sys
import time


def half(n: int) -> None:
    import numpy as np

    from stewart import control, ensemble, observers
    from stewart.disturbances import UniformNoise
    from stewart.model import derived_model, paper_model
    from stewart.simulation import simulate, simulate_nonlinear

    m = paper_model()
    if n == 0:
        simulate(m, T=0.5, dt=1e-3)
        simulate(m, T=10.5, dt=1e-4)  # >= 100,000 steps: the one-lane loop, every step recorded
        simulate(m, T=10.5, dt=1e-4, record_every=105000)
        simulate(m, T=10.5, dt=1e-4, scheme="implicit")
        simulate(m, T=0.5, dt=1e-3, noise=UniformNoise(1e-4, 0))
        ensemble.simulate_ensemble(m, np.zeros((2, 6)), T=0.5, dt=1e-3)
        ensemble.simulate_ensemble(m, np.zeros((2, 6)), T=0.5, dt=1e-3,
                                   wind=ensemble.WindInV(0.6, 0.6, np.arange(2)))
    else:
        D = derived_model()
        K = control.optimize_gains(D, "Q_tilde", seed=0, n_starts=2).K
        simulate(D, T=10.5, dt=1e-4, K=K)
        simulate(m, T=0.5, dt=1e-3, scheme="implicit")
        simulate(m, T=10.5, dt=1e-4, noise=UniformNoise(1e-4, 0))
        simulate_nonlinear(D, T=0.5, dt=1e-3, K=K)
        observers.differentiate(np.sin(np.arange(2000) * 1e-3), 1e-3, order=2)
        observers.differentiate(np.sin(np.arange(2000) * 1e-3), 1e-3, order=3)


def main(argv: list[str]) -> int:
    if argv:
        half(int(argv[0]))
        return 0
    t0 = time.perf_counter()
    procs = [subprocess.Popen([sys.executable, __file__, str(n)]) for n in (0, 1)]
    codes = [p.wait() for p in procs]
    print(f"warm_caches: the engine's common variants compiled in {time.perf_counter() - t0:.1f} s", flush=True)
    return max(codes)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
