"""stewart: an executable reproduction of "Position Stabilization of a Stewart Platform:
High-Order Sliding Mode Observers Based Approach".

The user API is here, imported on first use (as SciPy's ``__getattr__`` does), so that ``import
stewart`` stays fast and headless::

    import stewart
    tr = stewart.simulate(stewart.paper_model(), T=35.0)           # one closed loop of Section VI
    res = stewart.simulate_ensemble(stewart.paper_model(), x0s)     # N of them in lock-step
    stewart.falsify.smallest_failure_radius(stewart.paper_model())  # where the claims break

Modules: ``parameters`` (PlatformParameters), ``symbolic`` (SymPy Lagrangian, nonlinear plant),
``model`` (LinearModel, paper/formula/derived models, time conversion), ``observers`` (gains,
differentiate, lowpass, Theorem 1), ``settings`` (RunSpec: every run's settings, defined once),
``simulation`` (simulate, simulate_nonlinear, Trajectory),
``ensemble`` (simulate_ensemble), ``kinematics`` (the pose in closed form), ``physics`` (the platform in
MuJoCo: its MJCF and the state map), ``control`` (nu_max, optimize_gains), ``metrics``, ``studies``,
``sweep``, ``errata``, ``paths``, ``plotting`` (the only module importing matplotlib),
``falsify`` (worst cases of the claims), ``ladder`` (notebook 10's rungs), ``progress``. The reproduction
tooling (staged outputs, ``make reproduce``, the report, ``make lab``) is ``reproduction/``, apart. The engine's insides are private:
``_engine/``, one file per concern (the paper's step equations, the elementary functions, the layout,
the phases, the loop, the added observers' kernels, and the weaver, specializer and generator of the
loops that run).
"""
import importlib

__version__ = "0.1.0"

#: The functions and classes ``stewart.<name>`` gives, by the module that defines them.
_API = {
    "simulation": ("simulate", "simulate_nonlinear", "Trajectory", "Estimate", "SimulationDiverged", "X0_PAPER"),
    "ensemble": ("simulate_ensemble", "EnsembleResult", "WindInV", "sample_ball"),
    "model": ("LinearModel", "paper_model", "formula_model", "derived_model", "to_seconds", "to_normalized"),
    "observers": ("ExtendedHighGainObserver", "differentiate", "lowpass", "theorem1"),
    "disturbances": ("SinusoidalWind", "UniformNoise"),
    "control": ("nu_max", "optimize_gains", "paper_gains"),
    "parameters": ("PlatformParameters",),
    "metrics": ("observer_report", "ObserverMetrics"),
    "physics": ("mjcf", "to_mujoco", "from_mujoco"),
}
#: The modules ``stewart.<module>`` gives.
_MODULES = ("parameters", "symbolic", "kinematics", "model", "disturbances", "observers", "control", "settings",
            "simulation", "ensemble", "physics", "metrics", "studies", "comparison", "falsify", "ladder", "sweep",
            "errata", "paths", "plotting", "progress", "reproduction")
_WHERE = {name: module for module, names in _API.items() for name in names}

__all__ = sorted(_WHERE) + list(_MODULES) + ["__version__"]


def __getattr__(name):
    if name in _WHERE:
        value = getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
    elif name in _MODULES:
        value = importlib.import_module(f"{__name__}.{name}")
    else:
        raise AttributeError(f"module 'stewart' has no attribute {name!r}; its API: {', '.join(__all__)}")
    globals()[name] = value  # looked up once
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
