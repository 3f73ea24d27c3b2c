"""What a run is: its settings, defined once, validated once into a frozen :class:`RunSpec`.

The keywords of :meth:`RunSpec.build` are every run's settings and their defaults, described once in
:data:`SETTING_DOCS`; :func:`run_settings` gives them to :func:`stewart.simulation.simulate`,
:func:`stewart.simulation.simulate_nonlinear` and :func:`stewart.ensemble.simulate_ensemble`. A spec
hands the compiled loop its arguments (:meth:`RunSpec.kernel_inputs`, through :mod:`stewart.runner`).
Also here: the refusal of gains that do not stabilize the model (:func:`check_stabilizes`), the
memory budget a run's records must fit (:func:`memory_budget`), and the whole-steps rule for a
horizon (:func:`whole_steps`).
"""
from __future__ import annotations

import dataclasses
import functools
import importlib
import inspect
import keyword
import math
import os
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from . import _validate as check
from . import _engine as kernels
from .control import paper_gains
from .disturbances import SinusoidalWind, UniformNoise
from .docfill import fill_parameters
from .model import LinearModel
from .observers import deadbeat_weights, second_order_gains, third_order_gains
from .parameters import PhysicalLimits, PlatformParameters
from .runner import CHUNK, KernelInputs, initial_state, linear_maps, no_metrics, noise_spec, wind_state

__all__ = ["RunSpec", "run_settings", "SETTING_DOCS", "X0_PAPER", "LOOP_SCHEMES", "FEEDBACK", "EXTRA_OBSERVERS",
           "PLANTS", "RECORD_WIDTHS", "RECORD_BYTES", "memory_budget", "whole_steps", "check_stabilizes",
           "spectral_abscissa"]


#: Initial condition of Section VI.
X0_PAPER = (0.15, -0.4, 0.2, 0.5, 0.35, 0.55)


#: Discretizations of the closed loop (:func:`~stewart.simulation.simulate`'s ``scheme``).
LOOP_SCHEMES = ("euler", "implicit")


#: The paper's observers, which every run runs; the first feeds the control by default (Section VI).
FEEDBACK = ("third", "second")


#: The observers a run may add beside the paper's two (``observers=``), by their kind in the loop: the
#: classes their entries of :data:`stewart._engine.ADDED_OBSERVERS` (the one place a new observer
#: registers) name.
EXTRA_OBSERVERS = {kind: getattr(importlib.import_module(entry.cls.rpartition(".")[0]), entry.cls.rpartition(".")[2])
                   for kind, entry in kernels.ADDED_OBSERVERS.items()}


#: The recorded fields of each added observer's kind: its estimates and its perturbation estimate.
_KIND_FIELDS = {kind: (f"xhat_{kind}", f"z_{kind}") for kind in EXTRA_OBSERVERS}


def _record_widths(extra_kinds) -> tuple:
    """Widths of the records, in the order of :class:`stewart._engine.Records`; 0 for an observer not run."""
    off = {f for kind, fields in _KIND_FIELDS.items() if kind not in extra_kinds for f in fields}
    return tuple(0 if name in off else w for name, w in kernels.RECORD_FIELDS.items())


#: Widths of the recorded arrays, in the order of :class:`stewart._engine.Records`.
RECORD_WIDTHS = tuple(kernels.RECORD_FIELDS.values())


#: Bytes per recorded sample of a run of the paper's two observers: t and the records.
RECORD_BYTES = 8 * (1 + sum(_record_widths(())))


def memory_budget() -> int:
    """Default record budget of a run [bytes]: ``STEWART_MEMORY_BUDGET``, else half the available memory.

    Returns
    -------
    int
        Bytes.
    """
    env = os.environ.get("STEWART_MEMORY_BUDGET")
    if env:
        try:
            value = float(env)
        except ValueError:
            raise ValueError(f"STEWART_MEMORY_BUDGET must be a number of bytes >= 1, got {env!r}") from None
        if not (math.isfinite(value) and value >= 1):
            raise ValueError(f"STEWART_MEMORY_BUDGET must be a number of bytes >= 1, got {env!r}")
        return int(value)
    avail = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
                    break
    except OSError:
        pass
    if avail is None:
        avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    return avail // 2


#: What each run setting means, written once: the numpydoc entry of each keyword of
#: :meth:`RunSpec.build` (where the settings and their defaults are defined), which :func:`run_settings`
#: fills into every entry point's docstring.
SETTING_DOCS = {
    "T": """T : float
    Horizon in normalized time (> dt); a whole number of steps (within 1e-9).""",
    "dt": """dt : float
    Euler step in normalized time (> 0); also the sampling step Delta of the filter.""",
    "x0": """x0 : sequence of 6 floats
    Initial plant state; Section VI's by default.""",
    "L": """L : float
    Gain scale of both observers (Section VI: L = 1).""",
    "compensate": """compensate : bool
    Apply u1 = -B^+ zhat (True) or the nominal control only (False).""",
    "scheme": """scheme : {"euler", "implicit"}
    "euler": forward Euler of every equation. "implicit": the plant steps by Euler; each observer
    takes the Euler predictor of its own chain (the one the plant follows over the step, with
    the input held) and one implicit correction at the new measurement, its sign term
    set-valued (Acary & Brogliato 2010; Brogliato, Polyakov & Efimov, IEEE TAC 2020 for the
    super-twisting case), with deadbeat correction shapes (:func:`stewart.observers.deadbeat_weights`,
    chain "euler"). The scalar implicit equation per channel and step is solved by
    :func:`stewart._engine.implicit_solve`. The injection (11) is then the Sgn selection
    alpha_1 sigma, already smooth; filter (12) still runs on it.""",
    "record_every": """record_every : int
    Keep every ``record_every``-th step (>= 1).""",
    "wind": """wind : SinusoidalWind, callable or array_like, optional
    Evaluated in the loop when a :class:`~stewart.disturbances.SinusoidalWind`; otherwise
    w(t) -> (n, 2) on the step grid (called one chunk of steps at a time), or an array of shape
    (round(T/dt) + 1, 2). Default: Section VI's wind, ``SinusoidalWind.paper()``.""",
    "K": """K : array_like (3, 6), optional
    Nominal gain of u0 = K xhat (eq. (30)); the printed gains of Section VI by default.""",
    "tau": """tau : float, optional
    Filter constant of (12); sqrt(dt) by default (Section VI).""",
    "feedback": """feedback : str
    The name of the observer that feeds the control: "third" (eq. (30)), "second" or one of
    ``observers``.""",
    "gains_second": """gains_second : array_like (2,), optional
    Override (alpha_2, alpha_1) of (7).""",
    "gains_third": """gains_third : array_like (3,), optional
    Override (k1, k2, k3) of (14).""",
    "noise": """noise : UniformNoise, callable or array_like, optional
    Measurement noise added to y: a :class:`~stewart.disturbances.UniformNoise` (drawn in the
    loop), n(t) -> (n, 3) on the step grid, or an array of shape (round(T/dt) + 1, 3).
    None: exact measurements.""",
    "observers": """observers : dict of str to observer, optional
    Observers to run beside the paper's two, by a name of the user's (not "second" or
    "third"), at most one of each kind of :data:`~stewart.settings.EXTRA_OBSERVERS`, e.g.
    ``{"ehgo": ExtendedHighGainObserver(eps=0.05)}``; each watches the same plant with the
    same known term F_j (its own velocity estimates), and its records (in an ensemble, its
    metrics) are under that name.""",
    "plant": """plant : {"linear", "nonlinear"}
    What the loop runs on: ``"linear"``, the model's own eq. (2); ``"nonlinear"``, the mechanism
    of Section II-A in its minimal coordinates (:func:`stewart.symbolic.compiled_nonlinear`), the
    observers and the control designed on ``model`` (its gains ``K`` must then be given).""",
    "params": """params : PlatformParameters, optional
    The mechanism's platform (``plant="nonlinear"``): ``model.params``, else Section VI's.""",
    "limits": """limits : PhysicalLimits, optional
    What the mechanism cannot survive (``plant="nonlinear"``; the physical claim of
    :func:`stewart.falsify.margins`): :class:`~stewart.parameters.PhysicalLimits` by default.""",
    "allow_unstable": """allow_unstable : bool
    Run gains that do not stabilize the model's own linear loop (max Re eig(A + B K) >= 0), on
    purpose (a figure of the instability); refused otherwise, before any work.""",
    "memory_budget_bytes": """memory_budget_bytes : int, optional
    Refuse, before any work, what would need more memory (the records; in an ensemble also
    each run's state); :func:`~stewart.settings.memory_budget` by default.""",
}


#: Keywords of :meth:`RunSpec.build` that are the entry points' business, not a user's setting.
_BUILD_ONLY = ()


#: The plants a run may step (:meth:`RunSpec.build`'s ``plant``).
PLANTS = ("linear", "nonlinear")


def whole_steps(T: float, dt: float, name: str = "T") -> int:
    """The number of steps dt in the horizon T, which must be a whole number of them (within 1e-9).

    Parameters
    ----------
    T : float
        The horizon (normalized time).
    dt : float
        The step (normalized time).
    name : str
        What the message calls the horizon.

    Returns
    -------
    int
        The steps, round(T / dt).

    Raises
    ------
    ValueError
        T / dt is not a whole number.
    """
    nsteps = int(round(T / dt))
    if abs(nsteps * dt - T) > 1e-9 * T:
        lo, hi = math.floor(T / dt) * dt, math.ceil(T / dt) * dt
        raise ValueError(f"{name} must be a whole number of steps dt: {name}/dt = {T / dt:.6g}; "
                         f"use {name} = {lo:.10g} or {name} = {hi:.10g} (or another dt)")
    return nsteps


def spectral_abscissa(model: LinearModel, K) -> float:
    """The spectral abscissa max Re eig(A + B K) of the model's own linear loop u = K x (eqs. (18), (20)).

    Parameters
    ----------
    model : LinearModel
        The model.
    K : array_like (3, 6)
        The gains.

    Returns
    -------
    float
        Negative when the gains stabilize the model.
    """
    return float(np.linalg.eigvals(np.asarray(model.A) + np.asarray(model.B) @ np.asarray(K, dtype=float)).real.max())


def check_stabilizes(model: LinearModel, K, allow_unstable: bool = False) -> float:
    """Refuse, before any run, gains that do not stabilize the model's own linear loop (eq. (20)).

    Parameters
    ----------
    model : LinearModel
        The observers' and controller's model.
    K : array_like (3, 6)
        The gains of u0 = K xhat.
    allow_unstable : bool
        Let them pass (a figure of the instability, on purpose).

    Returns
    -------
    float
        The spectral abscissa (:func:`spectral_abscissa`).

    Raises
    ------
    ValueError
        The spectral abscissa is >= 0 and ``allow_unstable`` is False.
    """
    abscissa = spectral_abscissa(model, K)
    if abscissa >= 0 and not allow_unstable:
        raise ValueError(f"K does not stabilize the model's own linear loop: the spectral abscissa max Re eig(A + B K) "
                         f"of {model.name!r} is {abscissa:+.4g}, it must be < 0 (the printed gains act on eq. (31)'s "
                         "virtual inputs; give gains designed on this model, or allow_unstable=True to run them on "
                         "purpose)")
    return abscissa


@dataclass(frozen=True, eq=False)
class RunSpec:
    """One closed-loop run, validated: the engine's settings, matrices and inputs.

    Built by :meth:`build` (which every simulation entry point calls with its keywords);
    :meth:`kernel_inputs` gives the compiled loop its arguments. Frozen: a spec never changes
    after its checks passed.

    Attributes
    ----------
    model : LinearModel
        The observers' and the controller's model (and the plant of :func:`~stewart.simulation.simulate`).
    T, dt : float
        Horizon and step, normalized time; ``T`` is ``nsteps`` steps exactly.
    nsteps : int
    x0 : ndarray (6,)
    L : float
    compensate : bool
    scheme : str
    record_every : int
    wind : SinusoidalWind, ndarray (nsteps + 1, 2) or callable
    K : ndarray (3, 6)
    tau : float
    feedback : str
        The name of the observer that feeds the control.
    observers : tuple of (str, observer)
        The observers added beside the paper's two, by name (at most one of each kind of
        :data:`EXTRA_OBSERVERS`).
    gains_second : ndarray (2,)
        (alpha_2, alpha_1) of (7).
    gains_third : ndarray (3,)
        (k1, k2, k3) of (14).
    noise : None, UniformNoise, ndarray (nsteps + 1, 3) or callable
    plant : {"linear", "nonlinear"}
        What the loop steps (:data:`PLANTS`).
    params : PlatformParameters or None
        The mechanism's platform (``plant="nonlinear"``; None for the linear plant).
    limits : PhysicalLimits
        What the mechanism cannot survive (its physical record).
    """

    model: LinearModel
    T: float
    dt: float
    nsteps: int
    x0: np.ndarray
    L: float
    compensate: bool
    scheme: str
    record_every: int
    wind: object
    K: np.ndarray
    tau: float
    feedback: str
    gains_second: np.ndarray
    gains_third: np.ndarray
    noise: object
    observers: tuple = ()
    plant: str = "linear"
    params: PlatformParameters | None = None
    limits: PhysicalLimits = field(default_factory=PhysicalLimits)

    @classmethod
    def build(cls, model, *, T=35.0, dt=1e-4, x0=X0_PAPER, L=1.0, compensate=True, scheme="euler",
              record_every=1, wind=None, K=None, tau=None, feedback="third", gains_second=None,
              gains_third=None, noise=None, observers=None, plant="linear", params=None, limits=None,
              allow_unstable=False, memory_budget_bytes=None) -> "RunSpec":
        """Check every setting of a run (``TypeError``/``ValueError`` naming it), before any work.

        The run settings and their defaults are defined here, once; every entry point takes them
        as its keywords (:func:`run_settings`).

        Parameters
        ----------
        model : LinearModel
            The observers' and the controller's model.
        %(run_settings)s
        """

        if not isinstance(model, LinearModel):
            raise TypeError(f"model must be a LinearModel, got {type(model).__name__}")
        T = check.positive("T", T)
        dt = check.positive("dt", dt)
        if dt >= T:
            raise ValueError(f"dt must be < T, got dt={dt!r}, T={T!r}")
        nsteps = whole_steps(T, dt)
        L = check.positive("L", L)
        x0 = check.array("x0", x0, (6,))
        compensate = check.boolean("compensate", compensate)
        scheme = check.choice("scheme", scheme, LOOP_SCHEMES)
        observers = cls._check_observers(observers)
        feedback = check.choice("feedback", feedback, FEEDBACK + tuple(name for name, _ in observers))
        every = check.integer("record_every", record_every, minimum=1)
        plant = check.choice("plant", plant, PLANTS)
        if params is not None and not isinstance(params, PlatformParameters):
            raise TypeError(f"params must be a PlatformParameters, got {type(params).__name__}")
        if limits is not None and not isinstance(limits, PhysicalLimits):
            raise TypeError(f"limits must be a PhysicalLimits, got {type(limits).__name__}")
        if K is None and plant == "nonlinear":
            raise ValueError("K must be given for the nonlinear plant (3x6 gains on the leg inputs of the model)")
        K = paper_gains() if K is None else check.array("K", K, (3, 6))
        check_stabilizes(model, K, check.boolean("allow_unstable", allow_unstable))
        tau = math.sqrt(dt) if tau is None else check.positive("tau", tau)
        if tau <= dt:
            raise ValueError(f"tau must be > dt (filter (12) needs Delta << tau), got tau={tau!r}, dt={dt!r}")
        ks = second_order_gains(L) if gains_second is None else check.array("gains_second", gains_second, (2,),
                                                                         positive=True)
        kt = third_order_gains(L) if gains_third is None else check.array("gains_third", gains_third, (3,),
                                                                       positive=True)
        wind = cls._check_signal("wind", wind, nsteps, 2)
        noise = cls._check_signal("noise", noise, nsteps, 3)
        n_rec = nsteps // every + 1
        budget = memory_budget() if memory_budget_bytes is None else check.integer(
            "memory_budget_bytes", memory_budget_bytes, minimum=1)
        per_sample = 8 * (1 + sum(_record_widths(tuple(o.kind for _, o in observers))))
        if n_rec * per_sample > budget:
            need = math.ceil(nsteps * per_sample / budget)
            raise ValueError(f"record_every={every} would record {n_rec} samples ({n_rec * per_sample / 1e9:.3g} GB), "
                             f"more than the memory budget of {budget / 1e9:.3g} GB (half the available memory; "
                             f"STEWART_MEMORY_BUDGET overrides it): use record_every >= {need}")
        for arr in (x0, K, ks, kt):
            arr.setflags(write=False)
        if plant == "nonlinear":
            params = params or model.params or PlatformParameters.paper()
        return cls(model=model, T=T, dt=dt, nsteps=nsteps, x0=x0, L=L, compensate=compensate, scheme=scheme,
                   record_every=every, wind=wind, K=K, tau=tau, feedback=feedback, gains_second=ks,
                   gains_third=kt, noise=noise, observers=observers, plant=plant, params=params,
                   limits=limits or PhysicalLimits())

    @staticmethod
    def _check_observers(observers) -> tuple:
        """``observers=`` as (name, observer) pairs: a mapping of new names to registered observers."""
        if observers is None:
            return ()
        if not isinstance(observers, dict):
            raise TypeError(f"observers must be a dict of names to observers (e.g. {{'ehgo': "
                            f"ExtendedHighGainObserver(eps=0.05)}}), got {type(observers).__name__}")
        kinds = tuple(EXTRA_OBSERVERS.values())
        seen = {}
        for name, obs in observers.items():
            if not isinstance(name, str) or not name.isidentifier():
                raise TypeError(f"observers: each name must be an identifier string, got {name!r}")
            if keyword.iskeyword(name):
                raise ValueError(f"observers: each name must be an identifier that is not a Python keyword, got {name!r}")
            if name in FEEDBACK:
                raise ValueError(f"observers: {name!r} is one of the paper's observers {FEEDBACK}, which every run "
                                 "runs: give the added observer another name")
            if not isinstance(obs, kinds):
                raise TypeError(f"observers[{name!r}] must be one of {[k.__name__ for k in kinds]}, got "
                                f"{type(obs).__name__}")
            if obs.kind in seen:
                raise ValueError(f"observers: {seen[obs.kind]!r} and {name!r} are both {type(obs).__name__}s; the loop "
                                 "runs one observer of each kind (run one at a time, or an ensemble per setting)")
            seen[obs.kind] = name
        return tuple(observers.items())

    @staticmethod
    def _check_signal(name, value, nsteps, width):
        if value is None:
            return SinusoidalWind.paper() if name == "wind" else None
        if isinstance(value, (SinusoidalWind if name == "wind" else UniformNoise)):
            return value
        if callable(value):
            return value
        arr = check.array(name, value, (nsteps + 1, width))
        arr.setflags(write=False)
        return arr

    # -- derived quantities -----------------------------------------------------------------------
    @property
    def n_records(self) -> int:
        """Samples the run records (one every ``record_every`` steps, the last step's included)."""
        return self.nsteps // self.record_every + 1

    @property
    def record_bytes(self) -> int:
        """Memory of the run's records [bytes]."""
        return self.n_records * 8 * (1 + sum(self.record_widths()))

    @property
    def kinds(self) -> tuple:
        """The loop's names (:data:`stewart._engine.OBSERVERS`) of the run's observers, the paper's first."""
        return kernels.PAPER_OBSERVERS + tuple(obs.kind for _, obs in self.observers)

    @property
    def feedback_kind(self) -> str:
        """The loop's name of the observer that feeds the control."""
        return dict(self.observers)[self.feedback].kind if self.feedback not in FEEDBACK else self.feedback

    def record_widths(self) -> tuple:
        """Widths of the records this run keeps, in the order of :class:`stewart._engine.Records` (0: not run).

        Returns
        -------
        tuple of int
            One per record field.
        """
        return _record_widths(self.kinds[2:])

    def estimate_names(self) -> dict:
        """Each observer's name in :attr:`~stewart.simulation.Trajectory.estimates` and its loop kind.

        Returns
        -------
        dict of str to str
            Name -> kind (:data:`stewart._engine.OBSERVERS`).
        """
        return {**{kind: kind for kind in kernels.PAPER_OBSERVERS}, **{name: obs.kind for name, obs in self.observers}}

    def t_record(self) -> np.ndarray:
        """Normalized times of the records (k dt for the recorded steps k).

        Returns
        -------
        ndarray (n_records,)
            Exactly k dt.
        """
        return kernels.record_times(self.n_records, self.record_every, self.dt)

    def settings(self) -> dict:
        """The run's arguments as plain values (what :attr:`~stewart.simulation.Trajectory.settings` holds).

        Returns
        -------
        dict
            Numbers, lists and strings (and the model's parameters).
        """
        out = dict(model=self.model.name, params=self.model.params, T=self.T, dt=self.dt, x0=self.x0.tolist(),
                   L=self.L, noise=self.noise is not None, compensate=self.compensate, scheme=self.scheme,
                   record_every=self.record_every, tau=self.tau, feedback=self.feedback, K=self.K.tolist(),
                   gains_second=self.gains_second.tolist(), gains_third=self.gains_third.tolist())
        if self.observers:
            out["observers"] = {name: obs.settings() for name, obs in self.observers}
        if self.plant != "linear":  # a linear run's settings are what they were before the plant was a setting
            out.update(plant=self.plant, params=self.params, limits=dataclasses.asdict(self.limits))
        return out

    def plant_data(self):
        """What the plant takes besides V: 0 for the linear plant, the data vector of the nonlinear one.

        Returns
        -------
        int or ndarray
            :func:`stewart._engine.plant_data` of the run's platform and limits for ``plant="nonlinear"``.
        """
        if self.plant == "linear":
            return 0
        return kernels.plant_data(self.params, self.limits.tilt_max, self.limits.u_min)

    def config(self) -> kernels.LoopConfig:
        """The loop's scalar settings and gains (:class:`stewart._engine.LoopConfig`).

        Each added observer gives its own fields (its ``loop_config``); a kind the run does not add,
        its class's ``loop_off``.

        Returns
        -------
        LoopConfig
            What the compiled loop reads of the run.
        """
        own = {}
        for kind, cls in EXTRA_OBSERVERS.items():
            obs = next((o for _, o in self.observers if o.kind == kind), None)
            own.update(obs.loop_config(self.dt) if obs is not None else cls.loop_off())
        return kernels.LoopConfig(
            dt=self.dt, nsteps=self.nsteps, every=self.record_every, tau=self.tau,
            ks=np.array(self.gains_second), kt=np.array(self.gains_third),
            W2=deadbeat_weights(1, "euler"), W3=deadbeat_weights(2, "euler"), compensate=self.compensate,
            feedback_third=self.feedback == "third", implicit=self.scheme == "implicit", **own)

    def maps(self, plant: str = "linear", lanes: int = 1) -> kernels.LinearMaps:
        """The model's matrices and the gains as sparse triplets (:func:`~stewart.runner.linear_maps`).

        Parameters
        ----------
        plant : {"linear", "nonlinear"}
            Whether the plant's own triplets are the model's (the nonlinear plant computes its own).
        lanes : int
            Runs of the loop the offsets are for.

        Returns
        -------
        LinearMaps
            The triplets and their bounds.
        """
        return linear_maps(self.model, self.K, feedback=self.feedback_kind, compensate=self.compensate, plant=plant,
                           lanes=lanes, kinds=self.kinds)

    def kernel_inputs(self, *, record: bool = True) -> "KernelInputs":
        """Everything the compiled loop takes for this run, allocated once (records included).

        Parameters
        ----------
        record : bool
            Allocate the records (False: none).

        Returns
        -------
        KernelInputs
            The loop's arguments, in order.
        """
        n = self.n_records if record else 0
        rec = kernels.Records(*(np.empty(n * width) for width in self.record_widths()))
        return KernelInputs(V=initial_state([self.x0]), config=self.config(), maps=self.maps(self.plant),
                            wind=wind_state([self.wind], self.dt), noise=noise_spec([self.noise]), records=rec,
                            metrics=no_metrics(1), status=np.zeros((3, 1), dtype=np.int64), work=kernels.work(1))

    @property
    def wind_sampled(self) -> bool:
        """The wind is a callable or an array, sampled per chunk (not sinusoids advanced in the loop)."""
        return not isinstance(self.wind, SinusoidalWind)

    @property
    def noise_sampled(self) -> bool:
        """The noise is a callable or an array, sampled per chunk (not None, not uniform from its seed)."""
        return self.noise is not None and not isinstance(self.noise, UniformNoise)

    def chunks(self):
        """The (k_start, k_stop) of each call: one call unless a callable or array must be sampled.

        Returns
        -------
        list of (int, int)
            Consecutive ranges of steps covering the run.
        """
        step = CHUNK if self.wind_sampled or self.noise_sampled else self.nsteps + 1
        return [(k, min(k + step, self.nsteps + 1)) for k in range(0, self.nsteps + 1, step)]


def run_settings(fn: Callable) -> Callable:
    """Give an entry point the run settings of :meth:`RunSpec.build` as its keywords, defined there once.

    ``fn`` declares its own parameters and ``**settings``; each keyword of :meth:`RunSpec.build`
    it does not declare itself (as :func:`stewart.ensemble.simulate_ensemble` declares its per-run
    ``x0``, ``wind``, ``noise`` and ``record_every``) joins its signature as a keyword-only
    parameter with :meth:`RunSpec.build`'s default (what ``help()`` and :func:`inspect.signature`
    show), and the ``%(run_settings)s`` line of its docstring becomes their :data:`SETTING_DOCS`
    entries. A keyword that is neither is a ``TypeError`` naming ``fn`` and the keyword, before
    any work.

    Parameters
    ----------
    fn : callable
        ``fn(..., **settings)``, which passes ``settings`` on to :meth:`RunSpec.build`.

    Returns
    -------
    callable
        ``fn`` with the full signature and docstring.
    """
    own = inspect.signature(fn)
    if not any(p.kind is p.VAR_KEYWORD for p in own.parameters.values()):
        raise TypeError(f"run_settings: {fn.__name__} must take **settings to pass on to RunSpec.build")
    mine = [p for p in own.parameters.values() if p.kind is not p.VAR_KEYWORD]
    declared = {p.name for p in mine}
    shared = [p for name, p in inspect.signature(RunSpec.build).parameters.items()
              if p.kind is p.KEYWORD_ONLY and name not in declared and name not in _BUILD_ONLY]
    sig = own.replace(parameters=[p for p in mine if p.kind is not p.KEYWORD_ONLY] + shared
                      + [p for p in mine if p.kind is p.KEYWORD_ONLY])
    accepted = frozenset(sig.parameters)

    @functools.wraps(fn)
    def entry(*args, **kwargs):
        unknown = [k for k in kwargs if k not in accepted]
        if unknown:
            raise TypeError(f"{fn.__name__}() got an unexpected keyword argument {unknown[0]!r} (its keywords: "
                            f"{', '.join(p.name for p in sig.parameters.values() if p.kind is p.KEYWORD_ONLY)})")
        return fn(*args, **kwargs)

    entry.__signature__ = sig
    entry.__doc__ = fill_parameters(fn.__doc__, "%(run_settings)s", {p.name: SETTING_DOCS[p.name] for p in shared},
                                    list(sig.parameters))
    return entry


RunSpec.build.__func__.__doc__ = fill_parameters(
    RunSpec.build.__doc__, "%(run_settings)s",
    {name: SETTING_DOCS[name] for name, p in inspect.signature(RunSpec.build).parameters.items()
     if p.kind is p.KEYWORD_ONLY and name not in _BUILD_ONLY}, list(inspect.signature(RunSpec.build).parameters))
