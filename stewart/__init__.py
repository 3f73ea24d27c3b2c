"""stewart: an executable reproduction of "Position Stabilization of a Stewart Platform:
High-Order Sliding Mode Observers Based Approach".

Modules: ``parameters`` (PlatformParameters), ``symbolic`` (SymPy Lagrangian, nonlinear plant),
``model`` (LinearModel, paper/formula/derived models, time conversion), ``observers`` (gains,
differentiate, lowpass, Theorem 1), ``simulation`` (simulate, simulate_nonlinear, Trajectory),
``control`` (nu_max, optimize_gains), ``metrics``, ``studies``, ``sweep``, ``errata``, ``results``,
``paths``, ``plotting`` (the only module importing matplotlib), ``falsify`` (worst cases of the claims),
``ensemble``. The engine's insides are private: ``_kernels`` (every compiled function and the loop's
memory layout) and ``_specialize`` (the one-lane and generic loops written from its source).
Submodules are imported on use so that ``import stewart`` stays fast and headless.
"""

__version__ = "0.1.0"
