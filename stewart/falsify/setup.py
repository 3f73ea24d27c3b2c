"""One claim set-up: what every run of a claim shares, validated once, and the runs that judge it.

A search, a basin or a recheck asks the same question of many runs: does ``claim`` hold for this x0
(and wind) on this plant, with these gains, at this horizon? :class:`ClaimSetup` holds the answer's
settings (model, plant, gains, T, dt, wind, compensation, claim, executor), checks them once, and
runs and scores a batch (:meth:`ClaimSetup.runs`, :meth:`ClaimSetup.margins`). Every search takes one,
or builds one from the same keywords (:func:`claim_setup`), and every result keeps it, so a recheck
needs nothing but the result.
"""
from __future__ import annotations

import dataclasses
import functools
import inspect
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .. import _validate as check
from ..disturbances import SinusoidalWind
from ..docfill import fill_parameters
from ..ensemble import EnsembleResult, simulate_ensemble
from ..model import LinearModel
from ..parameters import PhysicalLimits, PlatformParameters
from ..settings import PLANTS, RunSpec, whole_steps
from .claims import CLAIMS, margins

__all__ = ["ClaimSetup", "claim_setup", "SETUP_DOCS"]

#: What each setting of a claim means, written once: :func:`claim_setup` fills these entries into the
#: docstring of every search that takes them.
SETUP_DOCS = {
    "model": """model : LinearModel or ClaimSetup
    The observers' and controller's model (and the plant, with ``plant="linear"``); or a whole
    :class:`ClaimSetup`, whose settings the keywords below then override.""",
    "plant": """plant : {"linear", "nonlinear"}
    What the runs step: the model's own eq. (2), or the mechanism of Section II-A (its gains
    ``K`` must then be given).""",
    "K": """K : array_like (3, 6), optional
    The nominal gains of u0 = K xhat (eq. (30)); the printed gains of Section VI by default (the
    linear plant only). Gains that do not stabilize the model's own loop are refused.""",
    "T": """T : float
    The claim's horizon (normalized time); each run goes to 2T.""",
    "dt": """dt : float
    The step (normalized time).""",
    "wind": """wind : None or SinusoidalWind
    Section VI's wind by default.""",
    "compensate": """compensate : bool
    The compensated control u = u0 + u1 (True) or the nominal control u0 only.""",
    "claim": """claim : {"stabilization", "identification", "physical"}
    The claim judged (:func:`stewart.falsify.margins`); "physical" needs ``plant="nonlinear"``.""",
    "executor": """executor : concurrent.futures.Executor, optional
    Runs each ensemble there (:func:`~stewart.ensemble.simulate_ensemble`).""",
    "params": """params : PlatformParameters, optional
    The mechanism's platform (``plant="nonlinear"``): the model's, else Section VI's.""",
    "limits": """limits : PhysicalLimits, optional
    What the mechanism cannot survive (the physical claim); :class:`~stewart.parameters.PhysicalLimits`
    by default.""",
    "allow_unstable": """allow_unstable : bool
    Run gains that do not stabilize the model's own linear loop, on purpose.""",
    "margin": """margin : {"peak", "settle"}
    What ranks the runs that survive the stabilization claim (:func:`stewart.falsify.margins`' kind):
    their peak, or also how long they took to settle (``"settle"``: for a wind that enters only
    through the state, where the peaks do not rank them; its runs track every metric).""",
    "workers": """workers : int, optional
    Threads of each ensemble (the machine's cores by default; 1 where searches run side by side).""",
}


@dataclass(frozen=True, eq=False)
class ClaimSetup:
    """What every run of a claim shares, validated once (``TypeError``/``ValueError`` naming the setting).

    Frozen, in the spirit of :class:`~stewart.settings.RunSpec` and of diffrax's grouped options:
    a search takes one (or builds it from its keywords, :func:`claim_setup`) and its result keeps it
    (``.setup``), so that :func:`~stewart.falsify.recheck` and :func:`~stewart.falsify.longer_horizon`
    need nothing else.

    Parameters
    ----------
    model : LinearModel
        The observers' and controller's model (and the plant, with ``plant="linear"``).
    plant : {"linear", "nonlinear"}
        What the runs step.
    K : array_like (3, 6), optional
        The nominal gains; the printed gains by default (the linear plant only).
    T : float
        The claim's horizon; each run goes to 2T.
    dt : float
        The step.
    wind : None or SinusoidalWind
        Section VI's wind by default.
    compensate : bool
        The compensated control (True) or the nominal one.
    claim : {"stabilization", "identification", "physical"}
        The claim judged.
    executor : concurrent.futures.Executor, optional
        Where the ensembles run.
    params : PlatformParameters, optional
        The mechanism's platform (``plant="nonlinear"``).
    limits : PhysicalLimits, optional
        What the mechanism cannot survive.
    allow_unstable : bool
        Let gains that do not stabilize the model's own loop run.
    workers : int, optional
        Threads of each ensemble (the machine's cores by default; 1 where searches run side by side).
    margin : {"peak", "settle"}
        What ranks the surviving runs of the stabilization claim (:func:`~stewart.falsify.margins`' kind).

    Examples
    --------
    >>> from stewart.model import paper_model
    >>> s = ClaimSetup(paper_model(), T=2.0, dt=1e-3)
    >>> s.margins([[0.1, 0, 0, 0, 0, 0]]) > 0
    array([ True])
    """

    model: LinearModel
    plant: str = "linear"
    K: np.ndarray | None = None
    T: float = 35.0
    dt: float = 1e-4
    wind: SinusoidalWind | None = None
    compensate: bool = True
    claim: str = "stabilization"
    executor: object = field(default=None, repr=False)
    params: PlatformParameters | None = None
    limits: PhysicalLimits | None = None
    allow_unstable: bool = False
    workers: int | None = field(default=None, repr=False)
    margin: str = "peak"

    def __post_init__(self):
        if not isinstance(self.model, LinearModel):
            raise TypeError(f"model must be a LinearModel, got {type(self.model).__name__}")
        T = check.positive("T", self.T)
        dt = check.in_range("dt", self.dt, 0.0, T)
        whole_steps(T, dt)
        if self.wind is not None and not isinstance(self.wind, SinusoidalWind):
            raise TypeError(f"wind must be None (Section VI's) or a SinusoidalWind, got {type(self.wind).__name__}")
        claim = check.choice("claim", self.claim, CLAIMS)
        plant = check.choice("plant", self.plant, PLANTS)
        margin = check.choice("margin", self.margin, ("peak", "settle"))
        if margin == "settle" and claim != "stabilization":
            raise ValueError(f"margin 'settle' ranks the runs of the stabilization claim; claim {claim!r} has its own "
                             "margin (margin='peak')")
        if claim == "physical" and plant != "nonlinear":
            raise ValueError("claim 'physical' judges the mechanism itself: it needs plant='nonlinear' (the linear plant "
                             "keeps no physical record)")
        # the run settings, checked as every run will take them (the gains' stability among them)
        spec = RunSpec.build(self.model, T=2 * T, dt=dt, K=self.K, compensate=self.compensate, plant=plant,
                             params=self.params, limits=self.limits, allow_unstable=self.allow_unstable)
        for name, value in (("T", T), ("dt", dt), ("claim", claim), ("plant", plant), ("K", spec.K),
                            ("compensate", spec.compensate), ("params", spec.params), ("limits", spec.limits),
                            ("allow_unstable", check.boolean("allow_unstable", self.allow_unstable)), ("margin", margin),
                            ("executor", check.executor("executor", self.executor)),
                            ("workers", check.optional(check.integer, "workers", self.workers, minimum=1))):
            object.__setattr__(self, name, value)

    def replace(self, **changes) -> "ClaimSetup":
        """This set-up with some settings changed, validated again.

        Parameters
        ----------
        **changes
            Settings of :class:`ClaimSetup`.

        Returns
        -------
        ClaimSetup
            A new set-up; this one is unchanged.
        """
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise TypeError(f"ClaimSetup has no setting {sorted(unknown)[0]!r} (its settings: "
                            f"{', '.join(f.name for f in dataclasses.fields(self))})")
        return dataclasses.replace(self, **changes)

    def runs(self, x0s, winds=None, *, horizon: float = 2.0, dt: float | None = None, scheme: str = "euler",
             record_every=None) -> EnsembleResult:
        """The runs the claim is judged on: from each x0, to ``horizon`` T, steady window (T/2, T).

        They track only what the claim's margin reads (``metrics="margins"`` of
        :func:`~stewart.ensemble.simulate_ensemble` for the identification claim, ``"all"`` for
        ``margin="settle"``, which reads the convergence times, ``"peak"`` for the others): a search
        pays for nothing it does not read.

        Parameters
        ----------
        x0s : array_like (N, 6)
            The initial states.
        winds : None, SinusoidalWind or sequence of N SinusoidalWind
            The winds (None: the set-up's).
        horizon : float
            In units of T.
        dt : float, optional
            Another step (a recheck's dt/2); the set-up's by default.
        scheme : {"euler", "implicit"}
            The discretization.
        record_every : int, optional
            Records, as :func:`~stewart.ensemble.simulate_ensemble` keeps them.

        Returns
        -------
        EnsembleResult
            The runs, with what the margins read (and the physical record on the mechanism).
        """
        return simulate_ensemble(self.model, x0s, T=horizon * self.T, dt=self.dt if dt is None else dt,
                                 metrics=self.metrics,
                                 wind=self.wind if winds is None else winds, compensate=self.compensate, K=self.K,
                                 plant=self.plant, params=self.params, limits=self.limits,
                                 allow_unstable=self.allow_unstable, window=(self.T / 2, self.T), scheme=scheme,
                                 record_every=record_every, executor=self.executor, workers=self.workers)

    @property
    def metrics(self) -> str:
        """What the runs track (:meth:`runs`): ``simulate_ensemble``'s ``metrics``."""
        if self.claim == "identification":
            return "margins"
        return "all" if self.margin == "settle" else "peak"

    def score(self, res: EnsembleResult) -> np.ndarray:
        """The margin of the set-up's claim of each run of ``res`` (:func:`~stewart.falsify.margins`).

        Parameters
        ----------
        res : EnsembleResult
            Runs of :meth:`runs`.

        Returns
        -------
        ndarray (N,)
            Positive where the claim holds, negative where it fails.
        """
        return margins(res, self.T, self.claim, kind=self.margin)

    def margins(self, x0s, winds=None) -> np.ndarray:
        """The claim's margin of the run from each x0 (:meth:`runs`, then :meth:`score`).

        Parameters
        ----------
        x0s : array_like (N, 6)
            The initial states.
        winds : None, SinusoidalWind or sequence of N SinusoidalWind
            Their winds (None: the set-up's).

        Returns
        -------
        ndarray (N,)
            Positive where the claim holds.
        """
        return self.score(self.runs(x0s, winds))

    def fails(self, x0s, winds=None) -> np.ndarray:
        """Which runs fail the claim (a negative margin).

        Parameters
        ----------
        x0s : array_like (N, 6)
            The initial states.
        winds : None, SinusoidalWind or sequence of N SinusoidalWind
            Their winds (None: the set-up's).

        Returns
        -------
        ndarray (N,) of bool
            True where the run fails the claim.
        """
        return self.margins(x0s, winds) < 0

    @property
    def wind_label(self) -> str:
        """What a results file calls the set-up's wind."""
        return "Section VI" if self.wind is None else "given"

    def describe(self) -> dict:
        """The set-up as plain values (the executor aside), what a results file holds of it.

        Returns
        -------
        dict
            The model's name, the plant, the gains, T, dt, the wind, the compensation and the claim.
        """
        out = dict(model=self.model.name, plant=self.plant, K=np.asarray(self.K).tolist(), T=self.T, dt=self.dt,
                   wind=self.wind_label, compensate=self.compensate, claim=self.claim)
        if self.plant == "nonlinear":
            out.update(params=self.params.as_dict(), limits=dataclasses.asdict(self.limits))
        if self.margin != "peak":
            out["margin"] = self.margin
        return out


#: The settings :func:`claim_setup` gives a search, in their order (the fields of ClaimSetup but the model).
_SETTINGS = tuple(f.name for f in dataclasses.fields(ClaimSetup))[1:]


def claim_setup(fn: Callable = None, **defaults) -> Callable:
    """Give a search the claim set-up as its first argument, built from a :class:`ClaimSetup` or its keywords.

    ``fn(setup, ...)`` takes a :class:`ClaimSetup` first. The search it becomes takes either a
    ``ClaimSetup`` (whose settings any setting keyword then overrides) or a ``LinearModel`` and the
    settings as keywords, each with ClaimSetup's default or the one given here (``@claim_setup(dt=2e-4)``);
    they join its signature as keyword-only parameters (what ``help()`` shows), and the
    ``%(claim_setup)s`` line of its docstring becomes their :data:`SETUP_DOCS` entries. A keyword
    ``fn`` declares itself is its own (``smallest_failure_radius``'s ``wind``, which may be ``"V"``).
    An unknown keyword is a ``TypeError`` naming ``fn`` and the keyword, before any work.

    Parameters
    ----------
    fn : callable
        The search, ``fn(setup, *args, **knobs)``.
    **defaults
        Defaults of settings that differ from ClaimSetup's for this search.

    Returns
    -------
    callable
        The search, taking a set-up or a model and the settings.
    """
    if fn is None:
        return functools.partial(claim_setup, **defaults)
    own = inspect.signature(fn)
    params = list(own.parameters.values())
    mine = {p.name for p in params[1:]}
    names = [n for n in _SETTINGS if n not in mine]
    base = {f.name: f.default for f in dataclasses.fields(ClaimSetup) if f.name in names}
    base.update(defaults)
    shared = [inspect.Parameter(n, inspect.Parameter.KEYWORD_ONLY, default=base[n]) for n in names]
    first = inspect.Parameter("model", inspect.Parameter.POSITIONAL_OR_KEYWORD)
    positional = [p for p in params[1:] if p.kind is not p.KEYWORD_ONLY]
    keyword = [p for p in params[1:] if p.kind is p.KEYWORD_ONLY]
    sig = own.replace(parameters=[first, *positional, *shared, *keyword])
    accepted = frozenset(sig.parameters)

    @functools.wraps(fn)
    def search(model, *args, **kwargs):
        unknown = [k for k in kwargs if k not in accepted]
        if unknown:
            raise TypeError(f"{fn.__name__}() got an unexpected keyword argument {unknown[0]!r}")
        given = {n: kwargs.pop(n) for n in names if n in kwargs}
        if isinstance(model, ClaimSetup):
            setup = model.replace(**given) if given else model
        else:
            setup = ClaimSetup(model, **{**{n: base[n] for n in names}, **given})
        return fn(setup, *args, **kwargs)

    search.__signature__ = sig
    search.__doc__ = fill_parameters(fn.__doc__, "%(claim_setup)s", {n: SETUP_DOCS[n] for n in ["model", *names]},
                                     list(sig.parameters))
    return search

