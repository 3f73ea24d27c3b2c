"""The engine's data: counts, the observers' registry, the rows of the loop's array V, the typed tuples.

The one table every other file takes its counts from: the observers (the paper's two and those a
run may add, :data:`ADDED_OBSERVERS`, the one registration of an added observer), the rows of the
loop's flat array ``V`` (:data:`STATE_ROWS`), the metric rows, the status codes and the divergence
bound, and the typed tuples the loop takes (:class:`LoopConfig`, :class:`LinearMaps`,
:class:`WindState`, :class:`NoiseSpec`, :class:`Records`, :class:`Metrics`, :class:`Work`).
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np


__all__ = ["ABS_BITS", "ADDED_OBSERVERS", "AddedObserver", "BLOWUP", "BLOWUP_BITS", "CHANNELS", "DIVERGENCE_ROWS", "FUSED_LANES", "ID_OBSERVER", "LANES", "LinearMaps", "LoopConfig", "MAP_CONTROL", "MAP_KNOWN", "MAP_OWN", "MAP_PLANT", "MAP_WIND", "MET_FIELDS", "MET_ID", "MET_ID_SQ", "MET_LAST_BAD", "MET_PEAK", "MET_POS", "MET_VEL", "Metrics", "NMET", "NOBS", "NONLINEAR_LANES", "NPAPER", "NQ", "NSTATE", "NV", "NX", "NoiseSpec", "OBSERVERS", "PAPER_OBSERVERS", "PLANT_FAILED", "RECORD_FIELDS", "RESYNC", "ROW_PHYS", "ROW_DX", "ROW_FS", "ROW_FT", "ROW_G", "ROW_ONE", "ROW_U", "ROW_W", "ROW_X", "ROW_XS", "ROW_XT", "ROW_Y", "ROW_YNEW", "ROW_ZEQ", "ROW_ZS", "ROW_ZT", "Records", "SCRATCH_ROWS", "STATE_ROWS", "STATUS", "STATUS_OF", "WIND_AMP", "WIND_CD", "WIND_COS", "WIND_OMEGA", "WIND_PHASE", "WIND_SD", "WIND_SIN", "WindState", "Work", "work"]


#: Runs advanced in lock-step by the generic ensemble loop (short runs). The innermost loops run over them
#: in vectors; what is not vectorized (the triplets' index loads, loop control, the step's branches)
#: is paid once per step for all lanes, so more lanes are cheaper per run: measured per run-step
#: on an Intel machine with AVX-512, 16 lanes 50 ns, 32 43 ns, 64 33 ns, 128 28 ns; 64 keeps a block's
#: arrays within L1/L2 and wastes little on ensembles of a few hundred runs.
LANES = 64
#: Lanes of a block of the fused loop (:mod:`stewart._engine.fuse`), which long runs of an ensemble take: with
#: four passes over the lanes per step, a narrow block's rows stay in L1. Measured on eq. (31), 128 runs of
#: T = 35, one core of an AMD EPYC (AVX2), ns per lane-step: 8 lanes 50, 16 28, 32 30, 64 33.
FUSED_LANES = 16
#: Lanes of a block of the nonlinear plant's ensemble loop (:func:`stewart.symbolic.compiled_nonlinear`): the
#: mechanism's arithmetic, vectorized over them, is most of a step. Measured on a Zen 5 core (AVX-512), its
#: plant pass in ns per lane: 8 lanes 394 (fully unrolled, not vectorized), 16 66, 64 58; a whole ensemble of
#: eq. (2)'s derived model, 256 runs to T = 35: 116 ns per run-step with 16 lanes, 96 with 64. 16 lanes is one
#: search's population (popsize 16) without a lane to spare, and one compiled loop.
NONLINEAR_LANES = 16

# --- the counts, in one table: every other file takes them from here --------------------------------
#: An observer a run may add beside the paper's two: the :class:`LoopConfig` field that switches it on,
#: its own fields of :class:`LoopConfig` (its gains, its matrices), what its divergence message calls
#: it, the module of its compiled code (its equations and phases, woven into the generated loops by
#: :mod:`stewart._engine.generate`) and its class (``module.Name``, what ``simulate(observers=)`` takes).
AddedObserver = namedtuple("AddedObserver", ["switch", "fields", "title", "kernels", "cls"])
#: The observers a run may add, by kind, in the order of their rows, metric blocks and status codes:
#: the one registration of an added observer. Its rows of V, records, metrics, status code, loop
#: fields and switch follow from its entry, and the generated loops run its phases under its switch.
ADDED_OBSERVERS = {
    # ``ke`` (3,): alpha_i / eps^i; ``Me`` (9,): the backward-Euler matrix of the implicit scheme
    "ehgo": AddedObserver(switch="high_gain", fields=("ke", "Me"), title="extended high-gain observer",
                          kernels="stewart._engine.high_gain", cls="stewart.observers.ExtendedHighGainObserver"),
}
#: The loop's observers, in the order of their rows xhat, z and F, their metric rows (o = 0, 1, ...)
#: and their status codes: the paper's (7) and (14), which always run, then the added ones, each when
#: a run asks for it (its switch in :class:`LoopConfig`).
PAPER_OBSERVERS = ("second", "third")
OBSERVERS = PAPER_OBSERVERS + tuple(ADDED_OBSERVERS)
NOBS = len(OBSERVERS)
#: How many of OBSERVERS are the paper's, run by every loop (o = 0 .. NPAPER - 1).
NPAPER = len(PAPER_OBSERVERS)
#: The observer whose identification error the identification claim judges (observer (14)): its index.
ID_OBSERVER = OBSERVERS.index("third")
#: Channels: the legs, one measured position y_j = x_(2j) each.
CHANNELS = 3
#: Coordinates of the plant's state (position and velocity of each channel).
NX = 2 * CHANNELS
#: The metric quantities (MET_* rows of blocks of NQ = NOBS x CHANNELS rows).
MET_FIELDS = ("last_bad", "velocity", "position", "identification", "identification_sq", "peak")
NQ = NOBS * CHANNELS
NMET = len(MET_FIELDS) * NQ
#: The recorded fields and their widths, in the order of :class:`Records`: the plant's, the
#: super-twisting observer's (its injection too), then each other observer's xhat and z.
RECORD_FIELDS = {"x": NX, "u": CHANNELS, "g": CHANNELS, "w": 2, "xhat_second": NX, "z_second": CHANNELS,
                 "zeq_second": CHANNELS,
                 **{f"{f}_{o}": w for o in OBSERVERS[1:] for f, w in (("xhat", NX), ("z", CHANNELS))}}


def _rows(blocks) -> dict:
    """The first row of each block of rows (name, height), laid out one after the other."""
    starts = np.cumsum([0] + [height for _, height in blocks])
    return {name: int(at) for (name, _), at in zip(blocks, starts)}


#: Rows of the loop's array V (NV x lanes): the state of a run (NSTATE rows, carried from call
#: to call: the plant, each observer's estimates xhat (in the order of OBSERVERS, contiguous, so
#: that one pass checks them all for divergence), each one's perturbation estimate z, the
#: injection (11)), the nonlinear plant's record of the run (``physical``: the least physical
#: slack so far, the step it first fell to 0 or below, the limit it broke; carried too, and kept
#: when a lane diverges), then the work rows of a step: the measurements y(k) and y(k + 1), u, w,
#: a row of ones, g, dx and each observer's known term F_j.
_STATE_BLOCKS = (("x", NX), *((f"xhat_{o}", NX) for o in OBSERVERS), *((f"z_{o}", CHANNELS) for o in OBSERVERS),
                 ("zeq_second", CHANNELS))
_RECORD_BLOCKS = (("physical", 3),)
_WORK_BLOCKS = (("y", CHANNELS), ("y_next", CHANNELS), ("u", CHANNELS), ("w", 2), ("one", 1), ("g", NX), ("dx", NX),
                *((f"F_{o}", CHANNELS) for o in OBSERVERS))
STATE_ROWS = _rows(_STATE_BLOCKS + _RECORD_BLOCKS + _WORK_BLOCKS)
#: The rows of a run's state: what a lane that diverges or whose plant fails has zeroed.
NSTATE = STATE_ROWS["physical"]
NV = sum(height for _, height in _STATE_BLOCKS + _RECORD_BLOCKS + _WORK_BLOCKS)
#: Rows that every call writes before it reads them (y(k + 1), u, w, the ones, g, dx): nothing
#: carries them from one call to the next, so the one-lane loop keeps them in registers and does
#: not write them back (tests/unit/test_simulation.py poisons them between chunks). The rest of V, the
#: state and the pending y(k) and F_j, is what a call leaves for the next.
SCRATCH_ROWS = tuple(range(STATE_ROWS["y_next"], STATE_ROWS["dx"] + NX))
#: The wind's sinusoids are advanced by rotation and recomputed exactly every RESYNC steps, so
#: their rounding drift stays below ~1e-13 at any horizon.
RESYNC = 4096
#: The status code of a lane whose plant failed (the nonlinear plant at a singular pose: :func:`nonlinear_rhs`).
PLANT_FAILED = 4
#: Status codes of a run: what diverged (the added observers' from 5 on, in their order).
STATUS = {0: "ok", 1: "plant state x", 2: "second-order observer state xhat_second",
          3: "third-order observer state xhat_third", PLANT_FAILED: "nonlinear plant (a singular pose)",
          **{5 + i: f"{a.title} state xhat_{kind}" for i, (kind, a) in enumerate(ADDED_OBSERVERS.items())}}
#: The status code of each observer's state xhat.
STATUS_OF = {"second": 2, "third": 3, **{kind: 5 + i for i, kind in enumerate(ADDED_OBSERVERS)}}
#: A state (plant or observer) beyond this magnitude counts as divergence.
BLOWUP = 1e6
#: All but the sign bit of a float64, and the bits of BLOWUP: |x| <= BLOWUP exactly when
#: ``float_bits(x) & ABS_BITS <= BLOWUP_BITS``, NaN included (tests/unit/test_simulation.py).
ABS_BITS = 0x7FFFFFFFFFFFFFFF
BLOWUP_BITS = 0x412E848000000000

# --- the engine's data, as typed tuples ------------------------------------------------------------
#: Sparse linear maps of eq. (2) and of the control as (rows, cols, vals) triplets: only the
#: non-zero entries are multiplied, so eq. (31)'s mostly-zero matrices cost what they hold.
#: The linear algebra of one step as (destination, source, scale, value) triplets of the loop's
#: array V: ``V[dst] += value * V[src]``, times ``V[scale]`` (a wind row) in the MAP_WIND range
#: (the bilinear terms of eq. (4)). Consecutive ranges, bounds[i]:bounds[i + 1]: the control
#: (6)/(30); the plant's wind terms, then the rest of the plant (its perturbation g and
#: derivative dx); the known term F_j common to both observers, then each observer's own
#: velocity terms. Only non-zero entries are stored, so eq. (31)'s mostly-zero matrices cost what
#: they hold. Rows are stored as unsigned offsets row * lanes into the flat V, and the bounds are
#: unsigned too, so the loop does no index arithmetic and no negative-index handling for them.
LinearMaps = namedtuple("LinearMaps", ["dst", "src", "scale", "vals", "bounds"])
MAP_CONTROL, MAP_WIND, MAP_PLANT, MAP_KNOWN, MAP_OWN = 0, 1, 2, 3, 4
#: The run's settings, then each added observer's fields and its switch (:data:`ADDED_OBSERVERS`).
LoopConfig = namedtuple("LoopConfig", [
    "dt", "nsteps", "every", "tau", "ks", "kt", "W2", "W3", "compensate", "feedback_third", "implicit",
    *(name for a in ADDED_OBSERVERS.values() for name in (*a.fields, a.switch)),
])
#: Per-lane sinusoidal wind w_a = offset_a + sum_m amplitude_am sin(omega_am t + phase_am), a = x, y:
#: ``offset`` (2, lanes) and ``modes`` (7, 2, M, lanes) holding, by WIND_* row, the amplitudes,
#: frequencies, phases, the current sines and cosines and the rotation cos(omega dt), sin(omega dt).
#: ``samples`` (n, 2), when non-empty, replaces them (a user's wind, one chunk of steps at a time).
WindState = namedtuple("WindState", ["offset", "modes", "modes_per_axis", "samples", "k0"])
WIND_AMP, WIND_OMEGA, WIND_PHASE, WIND_SIN, WIND_COS, WIND_CD, WIND_SD = range(7)
#: Measurement noise: uniform in [-eps, eps] from a counter-based hash of (seed, step, channel)
#: per lane, or ``samples`` (n, 3) for one chunk of steps.
NoiseSpec = namedtuple("NoiseSpec", ["eps", "seed", "samples", "k0"])
#: Recorded samples, arrays (n_records, width, lanes); n_records = 0 records nothing.
Records = namedtuple("Records", ["x", "u", "g", "w", "xs", "zs", "zeq", "xt", "zt",
                                 *(f"{f}_{kind}" for kind in ADDED_OBSERVERS for f in ("xhat", "z"))])
#: Metrics on the fly, in one array ``M`` (NMET rows x lanes, flat): for each quantity q, observer
#: o (0 second, 1 third) and channel j, row q * NQ + o * CHANNELS + j holds MET_LAST_BAD the last step with
#: |velocity error| > tol (-1: none), MET_VEL/MET_POS/MET_ID the max velocity, position and
#: identification errors and MET_ID_SQ the summed squared identification errors over steps klo..khi,
#: and MET_PEAK the largest |x_i| or |xhat_i| of the channel over the whole run: what the divergence
#: test bounds by BLOWUP, so a run that survives has every MET_PEAK <= BLOWUP. ``full`` False keeps only
#: what the claims' margins read (a search's runs): MET_PEAK, and MET_ID too with ``window``; the other
#: rows stay as they start.
Metrics = namedtuple("Metrics", ["on", "tol", "klo", "khi", "M", "full", "window"])
MET_LAST_BAD, MET_VEL, MET_POS, MET_ID, MET_ID_SQ, MET_PEAK = range(6)


(ROW_X, ROW_XS, ROW_XT, ROW_ZS, ROW_ZT, ROW_ZEQ, ROW_PHYS, ROW_Y, ROW_YNEW, ROW_U, ROW_W, ROW_ONE, ROW_G, ROW_DX,
 ROW_FS, ROW_FT) = (
    STATE_ROWS[k] for k in ("x", "xhat_second", "xhat_third", "z_second", "z_third", "zeq_second", "physical", "y",
                            "y_next", "u", "w", "one", "g", "dx", "F_second", "F_third"))
#: (status code, first row) of each state whose divergence a lane reports: the plant's, then each observer's xhat.
DIVERGENCE_ROWS = ((1, ROW_X),) + tuple((STATUS_OF[o], STATE_ROWS[f"xhat_{o}"]) for o in OBSERVERS)
#: Scratch of a call: the implicit corrections' predictors and results (sizes 2, 2, 3, 3) and
#: work (2, 3, 3, 4), the plant's failure flags (lanes,) and a row of lanes for the triplets.
Work = namedtuple("Work", ["pred2", "z2", "pred3", "z3", "c2", "h3", "c3", "h4", "fail", "T"])


def work(lanes: int) -> Work:
    """Scratch arrays of :func:`closed_loop`, allocated by its caller.

    Arrays the loop's function allocates itself cost reference-count updates wherever they are
    handed on inside the loop (Numba's pruning of those gives up on a function this large), so
    the loop takes every array it uses as an argument and calls no helper with array arguments
    but :func:`implicit_step`.

    Parameters
    ----------
    lanes : int
        Runs per call.
    """
    e = np.empty
    return Work(pred2=e(2), z2=e(2), pred3=e(3), z3=e(3), c2=e(2), h3=e(3), c3=e(3), h4=e(4),
                fail=np.zeros(lanes, dtype=np.int64), T=np.zeros(lanes))


