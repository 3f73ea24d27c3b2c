"""The engine adapter: a run's arguments for the compiled loop, and which compiled loop runs it.

:func:`linear_maps` writes one step's linear algebra as sparse triplets of the loop's array V;
:func:`initial_state`, :func:`wind_state` and :func:`noise_spec` the loop's state and signals;
:class:`KernelInputs` calls a loop over a run's chunks. :func:`one_run_kernel` chooses the loop a
single run takes (the generic loop, the one written for its structure, or the mechanism's), by the
one rule :func:`written_for_structure`, which :func:`stewart.ensemble.simulate_ensemble` follows too.
Everything here reads a :class:`~stewart.settings.RunSpec`; nothing here validates.
"""
from __future__ import annotations

import os
import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from . import _engine as kernels
from .disturbances import SinusoidalWind, UniformNoise
from .model import LinearModel
from ._engine.generate import ensure_compiled, generic, one_lane

if TYPE_CHECKING:  # the layer above, named in annotations only
    from .settings import RunSpec

__all__ = ["linear_maps", "KernelInputs", "initial_state", "wind_state", "noise_spec", "no_metrics", "one_run_kernel",
           "nonlinear_kernels", "written_for_structure", "run_switches", "SPECIALIZE_MIN_STEPS", "CHUNK", "BLOWUP"]

#: A state component beyond this size is a divergence (:data:`stewart._engine.BLOWUP`).
BLOWUP = kernels.BLOWUP
#: Steps per call of the compiled loop when a wind or noise is a user's callable or array.
CHUNK = 1 << 16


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

    Parameters
    ----------
    model : LinearModel
        A, B, Gw, Gwx of eqs. (2), (4) and the channel input of the compensation.
    K : array_like (3, 6)
        The nominal gains of u0 = K xhat.
    feedback : str
        The loop's name of the observer that feeds the control.
    compensate : bool
        Whether u1 = -B^+ zhat is applied.
    plant : {"linear", "nonlinear"}
        Whether the plant's triplets are the model's (the nonlinear plant computes its own dx).
    lanes : int
        The runs of the loop the row offsets are for.
    kinds : tuple of str
        The loop's names of the run's observers.

    Returns
    -------
    LinearMaps
        The triplets (destination, source and scale offsets, values) and their ranges' bounds.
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


#: Runs of at least this many steps take the one-lane loop written for their map structure
#: (:mod:`stewart._engine.generate`: the same numbers to the last bit, about a fifth faster); shorter ones
#: the generic loop, since a structure met for the first time compiles for about 7 s (once per
#: machine: the compiled module is cached), which a run of under 100,000 steps (~10 ms) never repays.
SPECIALIZE_MIN_STEPS = 100_000


def one_run_kernel(spec: RunSpec, inputs: "KernelInputs"):
    """The compiled loop :func:`~stewart.simulation.simulate` calls for ``spec``: specialized to its inputs when the run is long.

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
    """Whether the runs of ``spec`` take the loops written for their structure (one lane, or fused lanes).

    They do when they are long (:data:`SPECIALIZE_MIN_STEPS`), unless ``STEWART_SPECIALIZE=0`` keeps
    the specializer out of the way (the generic loop only). :func:`~stewart.simulation.simulate` and
    :func:`stewart.ensemble.simulate_ensemble` decide by this one rule.

    Parameters
    ----------
    spec : RunSpec
        The run, or a block's runs (what they share).

    Returns
    -------
    bool
        True for the loops written for the structure.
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
                all_metrics=bool(inputs.metrics.full), window_metrics=bool(inputs.metrics.window),
                sampled_wind=spec.wind_sampled, sampled_noise=spec.noise_sampled,
                uniform=inputs.noise.eps.size > 0)


def initial_state(x0s) -> np.ndarray:
    """The loop's array V for one run per initial state (Section VI's conventions).

    The plant at x0, the observers at y(0) with zero velocities, z and filter at 0, the physical
    record empty.

    Parameters
    ----------
    x0s : sequence of array_like (6,)
        One initial plant state per lane.

    Returns
    -------
    ndarray (NV * lanes,)
        V flat, indexed ``V[row * lanes + lane]``.
    """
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
    """The arguments of a compiled loop call, in order (see :func:`stewart._engine.loop.closed_loop`).

    Attributes
    ----------
    V : ndarray
        The loop's state, all lanes (:func:`initial_state`).
    config : LoopConfig
        The run's scalar settings and gains.
    maps : LinearMaps
        One step's linear algebra (:func:`linear_maps`).
    wind : WindState
        The wind's sinusoids, or its samples (:func:`wind_state`).
    noise : NoiseSpec
        The measurement noise (:func:`noise_spec`).
    records : Records
        The recorded arrays (empty: none).
    metrics : Metrics
        The metrics computed on the fly (:func:`no_metrics`: none).
    status : ndarray (3, lanes) of int64
        Per lane: the divergence code, its step and the diverged state's index.
    work : Work
        The loop's scratch rows.
    """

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
        """Call ``kernel`` over the run's chunks, sampling a callable or array wind/noise per chunk.

        Parameters
        ----------
        kernel : callable
            A compiled loop (:func:`one_run_kernel`).
        spec_or_specs : RunSpec or sequence of RunSpec
            The run (or a block's runs, which share their chunks: the first's are taken).
        pdata : int or ndarray
            The plant's data (:meth:`~stewart.settings.RunSpec.plant_data`).

        Returns
        -------
        int
            The loop's last return: 0 once every lane diverged.
        """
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
    """The loop's wind input for one run per entry of ``winds`` (lanes = len(winds)).

    Parameters
    ----------
    winds : sequence
        Per lane a :class:`~stewart.disturbances.SinusoidalWind` (advanced in the loop by rotation)
        or anything else (a callable or an array, sampled per chunk: no sinusoids).
    dt : float
        The step, for each mode's rotation by omega dt.

    Returns
    -------
    WindState
        Offsets and modes (amplitude, omega, phase, cos and sin of omega dt) per lane.
    """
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
    """The loop's noise input for one run per entry of ``noises`` (None or UniformNoise per lane).

    Parameters
    ----------
    noises : sequence
        Per lane None, a :class:`~stewart.disturbances.UniformNoise` (drawn in the loop from its
        seed) or a callable or array (sampled per chunk).

    Returns
    -------
    NoiseSpec
        Each lane's bound and seed (none when no lane draws noise in the loop).
    """
    uni = [n if isinstance(n, UniformNoise) else None for n in noises]
    if all(n is None for n in uni):
        return kernels.NoiseSpec(eps=np.zeros(0), seed=np.zeros(0, dtype=np.int64), samples=np.zeros((0, 3)), k0=0)
    return kernels.NoiseSpec(eps=np.array([n.eps if n else 0.0 for n in uni]),
                             seed=np.array([n.seed if n else 0 for n in uni], dtype=np.int64),
                             samples=np.zeros((0, 3)), k0=0)


def no_metrics(lanes) -> kernels.Metrics:
    """Metrics switched off (a single run computes them afterwards from its records).

    Parameters
    ----------
    lanes : int
        The lanes of the loop (the same for any number: nothing is computed).

    Returns
    -------
    Metrics
        ``on`` False.
    """
    return kernels.Metrics(on=False, tol=0.0, klo=0, khi=-1, M=np.zeros(0), full=True, window=True)
