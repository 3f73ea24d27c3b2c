"""The closed loop of Sections III-VI: plant, both observers, the filter (12) and the control (6), (30).

:func:`simulate` (the linear plant (2)) and :func:`simulate_nonlinear` (the constrained Lagrangian
plant) return a :class:`Trajectory`. A run's settings and their defaults are defined once, as the
keywords of :meth:`RunSpec.build`, and described once (:data:`SETTING_DOCS`); :func:`run_settings`
gives them to both and to :func:`stewart.ensemble.simulate_ensemble`. Each validates its arguments
once into a frozen :class:`RunSpec`, hands the compiled loop (:func:`stewart._engine.loop.closed_loop`)
its arguments through :meth:`RunSpec.kernel_inputs`, and ends in the same tail.

Memory is that of the records: the wind and the noise are evaluated inside the loop (or, for a
user's callable or array, one chunk of :data:`CHUNK` steps at a time), and a run whose records
would exceed the memory budget is refused before it starts.
"""
from __future__ import annotations

import dataclasses
import functools
import importlib
import inspect
import keyword
import math
import os
import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from . import _validate as check
from . import _engine as kernels
from .control import paper_gains
from .disturbances import SinusoidalWind, UniformNoise, paper_wind
from .docfill import fill_parameters
from .model import LinearModel, derived_model, to_seconds
from .observers import deadbeat_weights, second_order_gains, third_order_gains
from .parameters import PhysicalLimits, PlatformParameters
from ._engine.generate import ensure_compiled, generic, one_lane

__all__ = ["simulate", "simulate_nonlinear", "trajectory_of", "Trajectory", "Estimate", "RunSpec", "SimulationDiverged", "paper_wind",
           "run_settings", "SETTING_DOCS", "X0_PAPER", "LOOP_SCHEMES", "FEEDBACK", "EXTRA_OBSERVERS", "BLOWUP",
           "RECORD_BYTES", "memory_budget", "whole_steps", "GONE", "gone_message", "PLANTS", "check_stabilizes",
           "spectral_abscissa"]

#: Initial condition of Section VI.
X0_PAPER = (0.15, -0.4, 0.2, 0.5, 0.35, 0.55)
#: Discretizations of the closed loop (:func:`simulate`'s ``scheme``).
LOOP_SCHEMES = ("euler", "implicit")
#: The paper's observers, which every run runs; the first feeds the control by default (Section VI).
FEEDBACK = ("third", "second")
#: The observers a run may add beside the paper's two (``observers=``), by their kind in the loop: the
#: classes their entries of :data:`stewart._engine.ADDED_OBSERVERS` (the one place a new observer
#: registers) name.
EXTRA_OBSERVERS = {kind: getattr(importlib.import_module(entry.cls.rpartition(".")[0]), entry.cls.rpartition(".")[2])
                   for kind, entry in kernels.ADDED_OBSERVERS.items()}
BLOWUP = kernels.BLOWUP
#: Steps per call of the compiled loop when a wind or noise is a user's callable or array.
CHUNK = 1 << 16
#: Widths of the recorded arrays, in the order of :class:`stewart._engine.Records`.
RECORD_WIDTHS = tuple(kernels.RECORD_FIELDS.values())
#: The recorded fields of each added observer's kind: its estimates and its perturbation estimate.
_KIND_FIELDS = {kind: (f"xhat_{kind}", f"z_{kind}") for kind in EXTRA_OBSERVERS}


def _record_widths(extra_kinds) -> tuple:
    """Widths of the records, in the order of :class:`stewart._engine.Records`; 0 for an observer not run."""
    off = {f for kind, fields in _KIND_FIELDS.items() if kind not in extra_kinds for f in fields}
    return tuple(0 if name in off else w for name, w in kernels.RECORD_FIELDS.items())


#: Bytes per recorded sample of a run of the paper's two observers: t and the records.
RECORD_BYTES = 8 * (1 + sum(_record_widths(())))


class SimulationDiverged(RuntimeError):
    """The closed loop blew up: the message says at which time and in which state.

    Parameters
    ----------
    message : str
        What diverged, when and where.
    t : float
        Normalized time of the divergence.
    t_seconds : float
        The same in seconds.
    state : str
        What diverged (``"plant state x"``, ...).
    index : int
        The state's coordinate (0-based).

    Attributes
    ----------
    t : float
        Normalized time of the divergence.
    t_seconds : float
        The same in seconds.
    state : str
        What diverged (``"plant state x"``, ...).
    index : int
        Index of the state component, -1 when it does not apply.
    """

    def __init__(self, message, *, t=math.nan, t_seconds=math.nan, state="", index=-1):
        super().__init__(message)
        self.t, self.t_seconds, self.state, self.index = t, t_seconds, state, index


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


@dataclass(frozen=True)
class Trajectory:
    """Recorded closed-loop run; every array is sampled at ``t`` (normalized time).

    Attributes
    ----------
    t : ndarray (n,)
        Normalized time tau of eq. (1); :attr:`t_seconds` converts.
    x : ndarray (n, 6)
        Plant state.
    u : ndarray (n, 3)
        Applied control u = u0 + u1 over [t_k, t_k + dt).
    g : ndarray (n, 3)
        True perturbation (g1, g2, g3) (rows 2, 4, 6 of g(w, x), eq. (4)); for the nonlinear plant,
        everything the linear model does not predict.
    w : ndarray (n, 2)
        Wind (w_x, w_y).
    estimates : dict of str to Estimate
        Every observer of the run under one shape, by name: ``"second"``, observer (7) (``z`` its
        filtered equivalent output injection (12), ``zeq`` the unfiltered injection (11)),
        ``"third"``, observer (14) (``z`` its perturbation estimate (17)), and the observers the run
        added (``observers=``). The one shape, as python-control's ``TimeResponseData`` is one: a
        field per observer (``xhat_third``, ...) is gone, and asking for one says what to use.
    settings : dict
        The arguments of the run (dt, L, gains, tau, ...), plain values.
    spec : RunSpec
        The validated run itself.
    diverged : bool
        Whether the run diverged (only with ``throw=False``: otherwise it raised).
    t_diverged : float
        When (normalized time; NaN: it did not).
    diverged_state : str
        What diverged ("" when nothing did).
    physical_slack, t_physical, physical_limit : float, float, str
        The mechanism's physical record (``plant="nonlinear"``; None for the linear plant), as
        :class:`~stewart.ensemble.EnsembleResult` has it per run.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    g: np.ndarray
    w: np.ndarray
    estimates: dict = field(default_factory=dict, repr=False)
    settings: dict = field(default_factory=dict)
    spec: "RunSpec | None" = field(default=None, repr=False, compare=False)
    diverged: bool = False
    t_diverged: float = math.nan
    diverged_state: str = ""
    physical_slack: float | None = None
    t_physical: float | None = None
    physical_limit: str | None = None

    @property
    def t_seconds(self) -> np.ndarray:
        """Time in seconds, by eq. (1) with the model's (or Section VI's) h0 and g_r."""
        return to_seconds(self.t, self.settings.get("params"))

    def __getattr__(self, name):
        raise AttributeError(gone_message("Trajectory", "tr", name))

    @property
    def sample_dt(self) -> float:
        """Spacing of the recorded samples: the step dt times ``record_every`` (normalized time)."""
        return float(self.settings["dt"]) * int(self.settings["record_every"])


@dataclass(frozen=True)
class Estimate:
    """One observer's records: the same shape for every observer of a run.

    Attributes
    ----------
    xhat : ndarray (n, 6)
        Estimates of the plant's state (positions xhat_(2j-1), velocities xhat_(2j)).
    z : ndarray (n, 3)
        Estimates of the perturbation (g1, g2, g3).
    zeq : ndarray (n, 3) or None
        The super-twisting observer's unfiltered injection (11), alpha_1j sign(e_j) (None for the others).
    """

    xhat: np.ndarray
    z: np.ndarray
    zeq: np.ndarray | None = None


#: The per-observer fields of one run and of an ensemble that the one shape replaced: name -> what to use.
GONE = {**{f"{f}_{o}": f"{{v}}.estimates[{o!r}].{f}" for o in ("second", "third") for f in ("xhat", "z")},
        "zeq_second": "{v}.estimates['second'].zeq",
        **{f"{f}_{o}": f"{{v}}.metrics[{o!r}].{f}" for o in ("second", "third")
           for f in ("convergence_t", "identification", "identification_rms", "max_velocity_error",
                     "max_position_error")}}


def gone_message(kind: str, var: str, name: str) -> str:
    """The message for a missing attribute ``name`` of a ``kind``: where its numbers went, if the one shape moved them.

    Parameters
    ----------
    kind : str
        The result's class ("Trajectory" or "EnsembleResult").
    var : str
        What the message calls an instance ("tr", "res").
    name : str
        The attribute asked for.

    Returns
    -------
    str
        The AttributeError's message.
    """
    hint = GONE.get(name)
    if hint is not None and (kind != "Trajectory" or ".estimates" in hint):
        return f"{kind}.{name} is gone (one result shape): use {hint.format(v=var)}"
    return f"{kind!r} object has no attribute {name!r}"


def _interleave(triplets):
    """Round-robin over the destinations: the first term of every row, then the second, ...

    Consecutive updates of one row wait on each other through memory; interleaved, the rows'
    chains overlap. Each row still sums its terms in column order, so the numbers do not change.
    """
    rank, seen = [], {}
    for t in triplets:
        rank.append(seen.get(t[0], 0))
        seen[t[0]] = rank[-1] + 1
    return [t for _, _, t in sorted(zip(rank, range(len(triplets)), triplets))]


def linear_maps(model: LinearModel, K, *, feedback: str = "third", compensate: bool = True,
                plant: str = "linear", lanes: int = 1, kinds=kernels.PAPER_OBSERVERS) -> kernels.LinearMaps:
    """One step's linear algebra as triplets of the loop's array V (:class:`stewart._engine.LinearMaps`).

    * control: u = K xhat - B^+ zhat (eqs. (6), (30)), the estimates of the ``feedback`` observer,
      the compensation only when ``compensate``;
    * plant, ``"linear"``: g = Gw w + w_x Gwx0 x + w_y Gwx1 x (eq. (4)) and dx = A x + B u + g
      (eq. (2)); ``"nonlinear"``: g -= A x + B u (the nonlinear plant sets dx and g = dx first);
    * known terms: F_j = (A xhat + B u)_(2j) with measured positions and each observer's
      estimated velocities (the common part, then the velocity terms of each observer of ``kinds``,
      the loop's names of the run's observers; ``feedback`` is one of them).

    Only non-zero entries are kept; rows are stored as offsets row * lanes into the loop's flat V.
    The triplets of the last few (model, gains, settings) are kept, keyed on the matrices' values:
    built anew they cost about 0.1 ms, up to 0.5 ms right after a long run has streamed its records
    through the caches, 1.5 ns per step of a T = 35 run. Each call returns arrays of its own.
    """
    if plant not in ("linear", "nonlinear"):
        raise ValueError(f"plant must be 'linear' or 'nonlinear', got {plant!r}")
    mats = tuple(np.asarray(M, dtype=float) for M in (model.A, model.B, model.Gw, model.Gwx, K))
    kinds = tuple(kinds)
    if feedback not in kinds or not set(kinds) <= set(kernels.OBSERVERS):
        raise ValueError(f"feedback {feedback!r} must be one of kinds {kinds}, all of {kernels.OBSERVERS}")
    key = (feedback, bool(compensate), plant, int(lanes), kinds) + tuple((M.shape, M.tobytes()) for M in mats)
    with _MAPS_LOCK:  # searches run side by side in threads: one of them updates the cache at a time
        maps = _MAPS.get(key)
        if maps is None:
            maps = _MAPS[key] = _build_maps(model, mats[-1], feedback, compensate, plant, lanes, kinds)
            while len(_MAPS) > _MAPS_KEPT:
                _MAPS.popitem(last=False)
        else:
            _MAPS.move_to_end(key)
        return kernels.LinearMaps(*(a.copy() for a in maps))


_MAPS: "OrderedDict[tuple, kernels.LinearMaps]" = OrderedDict()
_MAPS_KEPT = 32
_MAPS_LOCK = threading.Lock()


def _build_maps(model, K, feedback, compensate, plant, lanes, kinds) -> kernels.LinearMaps:
    R = kernels.STATE_ROWS
    one = R["one"]
    xh, zh = R[f"xhat_{feedback}"], R[f"z_{feedback}"]
    A, B = np.asarray(model.A, float), np.asarray(model.B, float)

    def block(M, dst0, src0, scale=one, dst_step=1, src_step=1, sign=1.0):
        M = np.asarray(M, dtype=float)
        r, c = np.nonzero(M)
        return [(dst0 + dst_step * i, src0 + src_step * j, scale, sign * M[i, j]) for i, j in zip(r, c)]

    control = block(K, R["u"], xh)
    if compensate:
        control += block(np.linalg.pinv(model.channel_input()), R["u"], zh, sign=-1.0)
    if plant == "linear":
        wind = [t for dst in (R["g"], R["dx"]) for M, scale in ((model.Gwx[0], R["w"]), (model.Gwx[1], R["w"] + 1))
                for t in block(M, dst, R["x"], scale)]
        rest = [t for dst in (R["g"], R["dx"]) for t in block(model.Gw, dst, R["w"])]
        rest += block(A, R["dx"], R["x"]) + block(B, R["dx"], R["u"])
    else:  # "nonlinear"
        wind = []
        rest = block(A, R["g"], R["x"], sign=-1.0) + block(B, R["g"], R["u"], sign=-1.0)
    known = block(A[1::2, 0::2], R["F_second"], R["y"]) + block(B[1::2], R["F_second"], R["u"])
    own = [t for kind in kinds for t in block(A[1::2, 1::2], R[f"F_{kind}"], R[f"xhat_{kind}"] + 1, src_step=2)]
    ranges = tuple(_interleave(r) for r in (control, wind, rest, known, own))  # the order of kernels.MAP_*
    triplets = [t for r in ranges for t in r]
    bounds = np.cumsum([0] + [len(r) for r in ranges])
    cols = list(zip(*triplets)) if triplets else [(), (), (), ()]
    offsets = [np.array(c, dtype=np.uint64) * np.uint64(lanes) for c in cols[:3]]
    return kernels.LinearMaps(dst=offsets[0], src=offsets[1], scale=offsets[2], vals=np.array(cols[3], dtype=float),
                              bounds=bounds.astype(np.uint64))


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
    "third"), at most one of each kind of :data:`EXTRA_OBSERVERS`, e.g.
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
    each run's state); :func:`memory_budget` by default.""",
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
        The observers' and the controller's model (and the plant of :func:`simulate`).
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
        """Each observer's name in :attr:`Trajectory.estimates` and its loop kind.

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
        """The run's arguments as plain values (what :attr:`Trajectory.settings` holds).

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
        """The model's matrices and the gains as sparse triplets (:func:`linear_maps`).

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


#: Runs of at least this many steps take the one-lane loop written for their map structure
#: (:mod:`stewart._engine.generate`: the same numbers to the last bit, about a fifth faster); shorter ones
#: the generic loop, since a structure met for the first time compiles for about 7 s (once per
#: machine: the compiled module is cached), which a run of under 100,000 steps (~10 ms) never repays.
SPECIALIZE_MIN_STEPS = 100_000


def one_run_kernel(spec: RunSpec, inputs: "KernelInputs"):
    """The compiled loop :func:`simulate` calls for ``spec``: specialized to its inputs when the run is long.

    Parameters
    ----------
    spec : RunSpec
        The run (its number of steps decides, see :data:`SPECIALIZE_MIN_STEPS`).
    inputs : KernelInputs
        Its kernel inputs (:meth:`RunSpec.kernel_inputs`): their maps' structure and their wind's
        number of modes make the specialized loop.

    Returns
    -------
    callable
        The generic loop (:func:`stewart._engine.generate.generic`: :func:`stewart._engine.loop.closed_loop` with the
        added observers woven in and its phases substituted) or :func:`stewart._engine.generate.one_lane` of those inputs;
        always the former when the environment sets ``STEWART_SPECIALIZE=0``.
    """
    if spec.plant == "nonlinear":
        return nonlinear_kernels(spec).run
    return _one_lane_kernel(spec, inputs) if written_for_structure(spec) else generic().run_linear


def nonlinear_kernels(spec: RunSpec):
    """The nonlinear plant's compiled loops for ``spec``'s platform (:func:`stewart.symbolic.compiled_nonlinear`).

    Parameters
    ----------
    spec : RunSpec
        A run with ``plant="nonlinear"``.

    Returns
    -------
    CompiledPlant
        ``run`` (one lane) and ``run_lanes`` (:data:`stewart._engine.NONLINEAR_LANES` lanes).
    """
    from .symbolic import compiled_nonlinear  # SymPy: imported only for the nonlinear plant

    return compiled_nonlinear(spec.params, spec.limits.tilt_max, spec.limits.u_min)


def written_for_structure(spec: RunSpec) -> bool:
    """Do the runs of ``spec`` take the loops written for their structure (one lane, or fused lanes)?

    They do when they are long (:data:`SPECIALIZE_MIN_STEPS`), unless ``STEWART_SPECIALIZE=0`` keeps
    the specializer out of the way (the generic loop only). :func:`simulate` and
    :func:`stewart.ensemble.simulate_ensemble` decide by this one rule.

    Parameters
    ----------
    spec : RunSpec
        The run, or a block's runs (what they share).

    Returns
    -------
    bool
    """
    return os.environ.get("STEWART_SPECIALIZE", "1") != "0" and spec.nsteps + 1 >= SPECIALIZE_MIN_STEPS


def _one_lane_kernel(spec: RunSpec, inputs: "KernelInputs"):
    """The one-lane loop written for this run: its maps' structure, wind modes and switches.

    Parameters
    ----------
    spec : RunSpec
        The run.
    inputs : KernelInputs
        Its kernel inputs, as they will be passed (records and metrics included).

    Returns
    -------
    callable
        :func:`stewart._engine.generate.one_lane` with every switch of :data:`stewart._engine.generate.SWITCHES`
        decided (:func:`run_switches`).
    """
    return one_lane(inputs.maps, inputs.wind.modes_per_axis, **run_switches(spec, inputs))


def run_switches(spec: RunSpec, inputs: "KernelInputs") -> dict:
    """The value of every run-time switch of the closed loop (:data:`stewart._engine.weave.SWITCHES`) for these inputs.

    Parameters
    ----------
    spec : RunSpec
        The run (or a block's runs: what they share).
    inputs : KernelInputs
        Its kernel inputs, as they will be passed (records and metrics included).

    Returns
    -------
    dict
        Switch name to bool: what a loop written for these inputs decides in its source.
    """
    return dict(implicit=bool(inputs.config.implicit),
                **{a.switch: bool(getattr(inputs.config, a.switch)) for a in kernels.ADDED_OBSERVERS.values()},
                recording=inputs.records.x.shape[0] > 0, tracking=bool(inputs.metrics.on),
                sampled_wind=spec.wind_sampled, sampled_noise=spec.noise_sampled,
                uniform=inputs.noise.eps.size > 0)


def initial_state(x0s) -> np.ndarray:
    """The loop's array V for one run per initial state: the plant at x0, the observers at y(0)
    with zero velocities, z and filter at 0 (Section VI's conventions), the physical record empty."""
    R = kernels.STATE_ROWS
    V = np.zeros((kernels.NV, len(x0s)))
    V[R["physical"]] = np.inf  # the least physical slack so far (the nonlinear plant keeps it), none failed yet
    V[R["physical"] + 1] = -1.0
    for l, x0 in enumerate(x0s):
        V[R["x"]:R["x"] + 6, l] = x0
        for row in (R[f"xhat_{kind}"] for kind in kernels.OBSERVERS):
            V[row:row + 6:2, l] = x0[0::2]
    return V.ravel()  # the loop indexes V[row * lanes + lane]


@dataclass
class KernelInputs:
    """The arguments of a compiled loop call, in order (see :func:`stewart._engine.loop.closed_loop`)."""

    V: np.ndarray
    config: kernels.LoopConfig
    maps: kernels.LinearMaps
    wind: kernels.WindState
    noise: kernels.NoiseSpec
    records: kernels.Records
    metrics: kernels.Metrics
    status: np.ndarray
    work: kernels.Work

    def run(self, kernel, spec_or_specs, pdata=0) -> int:
        """Call ``kernel`` over the run's chunks, sampling a callable or array wind/noise per chunk."""
        specs = spec_or_specs if isinstance(spec_or_specs, (list, tuple)) else [spec_or_specs]
        first = specs[0]
        alive = 1
        compiled = False
        for k0, k1 in first.chunks():
            wind = self.wind
            noise = self.noise
            if first.wind_sampled:
                wind = wind._replace(samples=_sample(first.wind, "wind", k0, k1, first, 2), k0=k0)
            if first.noise_sampled:
                noise = noise._replace(samples=_sample(first.noise, "noise", k0, min(k1 + 1, first.nsteps + 1),
                                                       first, 3), k0=k0)
            args = (self.V, k0, k1, self.config, self.maps, wind, noise, self.records, self.metrics, self.status,
                    self.work, pdata)
            if not compiled and hasattr(kernel, "overloads"):  # a dispatcher: compiled once per machine
                ensure_compiled(kernel, args)
                compiled = True
            alive = kernel(*args)
            if alive == 0:
                break
        return alive


def _sample(signal, name, k0, k1, spec, width):
    """The rows k0..k1-1 of a callable's or an array's samples on the step grid."""
    if callable(signal):
        t = np.arange(k0, k1) * spec.dt
        out = np.ascontiguousarray(signal(t), dtype=float)
        if out.shape != (k1 - k0, width) or not np.all(np.isfinite(out)):
            raise ValueError(f"{name}(t) must return finite values of shape (len(t), {width}); "
                             f"got shape {out.shape} for t = k dt, k = {k0}..{k1 - 1}")
        return out
    # a copy, not the read-only view: Numba types a read-only array apart, and the loop compiled for the
    # callable's (writable) samples would be compiled a second time, cold, for the same run with an array
    return np.array(signal[k0:k1], dtype=float, order="C")


def wind_state(winds, dt) -> kernels.WindState:
    """The loop's wind input for one run per entry of ``winds`` (lanes = len(winds))."""
    lanes = len(winds)
    sin = [w if isinstance(w, SinusoidalWind) else SinusoidalWind.zero() for w in winds]
    m = max(w.modes for w in sin)
    off = np.zeros((2, lanes))
    modes = np.zeros((7, 2, m, lanes))
    for l, w in enumerate(sin):
        off[:, l] = w.offset
        modes[kernels.WIND_AMP, :, :w.modes, l] = w.amplitude
        modes[kernels.WIND_OMEGA, :, :w.modes, l] = w.omega
        modes[kernels.WIND_PHASE, :, :w.modes, l] = w.phase
    modes[kernels.WIND_CD] = np.cos(modes[kernels.WIND_OMEGA] * dt)
    modes[kernels.WIND_SD] = np.sin(modes[kernels.WIND_OMEGA] * dt)
    return kernels.WindState(offset=off.ravel(), modes=modes.ravel(), modes_per_axis=m, samples=np.zeros((0, 2)),
                             k0=0)


def noise_spec(noises) -> kernels.NoiseSpec:
    """The loop's noise input for one run per entry of ``noises`` (None or UniformNoise per lane)."""
    uni = [n if isinstance(n, UniformNoise) else None for n in noises]
    if all(n is None for n in uni):
        return kernels.NoiseSpec(eps=np.zeros(0), seed=np.zeros(0, dtype=np.int64), samples=np.zeros((0, 3)), k0=0)
    return kernels.NoiseSpec(eps=np.array([n.eps if n else 0.0 for n in uni]),
                             seed=np.array([n.seed if n else 0 for n in uni], dtype=np.int64),
                             samples=np.zeros((0, 3)), k0=0)


def no_metrics(lanes) -> kernels.Metrics:
    """Metrics switched off (a single run computes them afterwards from its records)."""
    return kernels.Metrics(on=False, tol=0.0, klo=0, khi=-1, M=np.zeros(0))


def trajectory_of(spec: RunSpec, inp: KernelInputs, label: str, params, throw: bool = True) -> Trajectory:
    """The shared tail of every single run: its records as a :class:`Trajectory`, or its divergence.

    Parameters
    ----------
    spec : RunSpec
        The run.
    inp : KernelInputs
        Its kernel inputs after the loop ran (records, status, V).
    label : str
        What the trajectory's settings call the model.
    params : PlatformParameters or None
        The platform (for seconds).
    throw : bool
        Raise :class:`SimulationDiverged` on a divergence (True); or return the diverged run, its
        records NaN from the divergence on, ``diverged`` True and ``t_diverged`` its time.

    Returns
    -------
    Trajectory
        The recorded run.

    Raises
    ------
    SimulationDiverged
        The run diverged and ``throw`` is True.
    """
    code, k, idx = (int(v) for v in inp.status[:, 0])
    what = kernels.STATUS[code]
    t_div = k * spec.dt if code else math.nan
    if code and throw:
        where = f"{what}[{idx}] (x{idx + 1})" if idx >= 0 else what
        ts = float(to_seconds(t_div, params))
        raise SimulationDiverged(f"simulation diverged at t = {t_div:.6g} (normalized; {ts:.4g} s): {where} is "
                                 f"non-finite, exceeds {BLOWUP:g} or failed", t=t_div, t_seconds=ts, state=what,
                                 index=idx)
    rec = {name: a.reshape(spec.n_records, -1) for name, a in zip(kernels.RECORD_FIELDS, inp.records) if a.size}
    if code:  # a diverged run's records from its divergence on are not the run: NaN, as an ensemble's are
        for a in rec.values():
            a[np.arange(spec.n_records) * spec.record_every >= k] = np.nan
    estimates = {name: Estimate(xhat=rec[f"xhat_{kind}"], z=rec[f"z_{kind}"], zeq=rec.get(f"zeq_{kind}"))
                 for name, kind in spec.estimate_names().items()}
    settings = spec.settings()
    settings.update(model=label, params=params)
    physical = {}
    if spec.plant == "nonlinear":  # the mechanism's physical record, as an ensemble reports it
        least, first, which = inp.V[kernels.ROW_PHYS:kernels.ROW_PHYS + 3]
        physical = dict(physical_slack=float(least), t_physical=float(first * spec.dt) if first >= 0 else math.nan,
                        physical_limit=kernels.LIMITS[int(which)])
    return Trajectory(t=spec.t_record(), x=rec["x"], u=rec["u"], g=rec["g"], w=rec["w"], estimates=estimates,
                      settings=settings, spec=spec, diverged=bool(code), t_diverged=t_div,
                      diverged_state=what if code else "", **physical)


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


@run_settings
def simulate(model: LinearModel, *, throw: bool = True, **settings) -> Trajectory:
    """Simulate the closed loop of Section VI: plant (2), observers (7) and (14), filter (12), control.

    Parameters
    ----------
    model : LinearModel
        Plant and observer model (A, B, g); the observers' known term is F_j = (A xhat + B u)_(2j),
        with measured positions and estimated velocities.
    %(run_settings)s
    throw : bool
        Raise :class:`SimulationDiverged` when the run diverges (the default); False returns the
        diverged run as data (``diverged``, ``t_diverged``, its records NaN from then on).

    Returns
    -------
    Trajectory
        The recorded run.

    Raises
    ------
    TypeError, ValueError
        Bad arguments, before any work (:meth:`RunSpec.build`).
    SimulationDiverged
        The state of the plant or of an observer became non-finite or exceeded 1e6 (``throw=True``).

    Notes
    -----
    Conventions (the paper is silent on them): both observers watch the same plant in the same run;
    they start at xhat_odd = y(0), xhat_even = 0, z = 0, filter at 0. Forward Euler with every
    right-hand side at step k, t_k = k dt for k = 0..round(T/dt); sample k is recorded before the
    update. g = B gamma is matched, so u1 = -B^+ z cancels gamma; the printed "u_1i = -z_eqi" ignores
    B's scale. Gains: (7) uses (1.5 L^(1/2), 1.1 L); (14) uses Levant's error-driven gains
    equivalent to Section VI's recursive constants (1.9, 1.5, 1.1) (:func:`third_order_gains`).

    Examples
    --------
    >>> from stewart.model import paper_model
    >>> tr = simulate(paper_model(), T=1.0, dt=1e-3)
    >>> tr.x.shape
    (1001, 6)
    """
    throw = check.boolean("throw", throw)
    spec = RunSpec.build(model, **settings)
    inp = spec.kernel_inputs()
    inp.run(one_run_kernel(spec, inp), spec, spec.plant_data())
    if spec.plant == "nonlinear":
        return trajectory_of(spec, inp, f"nonlinear plant, observers on {model.name}", spec.params, throw)
    return trajectory_of(spec, inp, model.name, model.params, throw)


@run_settings
def simulate_nonlinear(model: LinearModel | None = None, *, plant: str = "nonlinear", params=None,
                       **settings) -> Trajectory:
    """The closed loop of :func:`simulate` with the nonlinear plant of Section II-A: ``simulate(..., plant="nonlinear")``.

    The plant is the mechanism in its minimal coordinates (alpha, beta, h) (the constraints solved in
    closed form, :func:`stewart.symbolic.compiled_nonlinear`), stepped by forward Euler in normalized
    time; observers, filter and control are those of :func:`simulate`, designed on ``model``. ``g``
    records everything the linear model does not predict (wind and nonlinearity).

    Parameters
    ----------
    model : LinearModel, optional
        The observers' and controller's model; ``derived_model(params)`` by default.
    K : array_like (3, 6)
        Gains on the leg inputs of ``model``. There is no default: the printed gains are gains on
        eq. (31)'s virtual inputs and destabilize the derived model (see notebook 03).
    %(run_settings)s
    plant : {"nonlinear"}
        The mechanism (another plant is :func:`simulate`'s).
    params : PlatformParameters, optional
        The plant's parameters: ``model.params``, else Section VI's platform.

    Returns
    -------
    Trajectory
        The recorded run, ``g`` what the linear model does not predict.
    """
    if model is not None and not isinstance(model, LinearModel):
        raise TypeError(f"model must be a LinearModel (the plant's parameters go in params=), got {type(model).__name__}")
    if params is not None and not isinstance(params, PlatformParameters):
        raise TypeError(f"params must be a PlatformParameters, got {type(params).__name__}")
    if plant != "nonlinear":
        raise ValueError(f"simulate_nonlinear runs plant='nonlinear', got plant={plant!r}: use simulate()")
    params = params or (model.params if model is not None and model.params is not None else PlatformParameters.paper())
    return simulate(model or derived_model(params), plant="nonlinear", params=params, **settings)
