"""The closed loop of Sections III-VI: plant, both observers, the filter (12) and the control (6), (30).

:func:`simulate` (the linear plant (2), or the mechanism with ``plant="nonlinear"``) and
:func:`simulate_nonlinear` return a :class:`Trajectory`, or raise :class:`SimulationDiverged`
(``throw=False``: the diverged run as data). A run's settings are :mod:`stewart.settings`' (defined
once as the keywords of :meth:`RunSpec.build`, documented once); each entry point validates them
once into a frozen :class:`RunSpec`, hands the compiled loop its arguments (:mod:`stewart.runner`)
and ends in the same tail, :func:`trajectory_of`.

Memory is that of the records: the wind and the noise are evaluated inside the loop (or, for a
user's callable or array, one chunk of steps at a time), and a run whose records would exceed the
memory budget is refused before it starts.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import _validate as check
from . import _engine as kernels
from .disturbances import paper_wind
from .model import LinearModel, derived_model, to_seconds
from .parameters import PlatformParameters
from .runner import BLOWUP, KernelInputs, one_run_kernel
from .settings import (EXTRA_OBSERVERS, FEEDBACK, LOOP_SCHEMES, PLANTS, RECORD_BYTES, SETTING_DOCS, X0_PAPER, RunSpec,
                       check_stabilizes, memory_budget, run_settings, spectral_abscissa, whole_steps)

__all__ = ["simulate", "simulate_nonlinear", "trajectory_of", "Trajectory", "Estimate", "SimulationDiverged",
           # the settings of every run, defined in stewart.settings, are the face's too
           "RunSpec", "run_settings", "SETTING_DOCS", "X0_PAPER", "LOOP_SCHEMES", "FEEDBACK", "EXTRA_OBSERVERS",
           "PLANTS", "BLOWUP", "RECORD_BYTES", "memory_budget", "whole_steps", "check_stabilizes", "spectral_abscissa",
           "paper_wind"]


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
        added (``observers=``). The one shape, as python-control's ``TimeResponseData`` is one.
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
