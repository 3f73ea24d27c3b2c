"""The closed loop of Sections III-VI: one body, :func:`closed_loop`, and its divergence bookkeeping.

``lanes`` runs advance in lock-step (a compile-time constant: 1 for
:func:`stewart.simulation.simulate`, :data:`~stewart._engine.layout.LANES` for
:mod:`stewart.ensemble`). Every loop that runs is generated from this source
(:mod:`stewart._engine.generate`), with the added observers woven in where
:func:`added_observers` marks their place.
"""
from __future__ import annotations

import numba

from .sources import _JIT
from .elementary import constant, float_bits
from .layout import ABS_BITS, BLOWUP, BLOWUP_BITS, DIVERGENCE_ROWS, MAP_CONTROL, MAP_PLANT, MAP_WIND, NSTATE, NX, PLANT_FAILED, ROW_ONE, ROW_X, ROW_XT
from .plants import linear_plant
from .phases import advance, apply_maps, blow, clear_control_and_plant, filter_injection, hold_measurement, inject, measure, observe_explicit, observe_implicit, own_velocity_terms, record, track

__all__ = ["added_observers", "closed_loop", "diverged_lanes", "plant"]


@numba.njit(**_JIT)
def diverged_lanes(V, status, k, lanes):
    """Flag and zero the lanes whose state left |x| <= BLOWUP at step k; returns how many.

    The first offender in the order x, xhat_second, xhat_third, xhat_ehgo of each coordinate is recorded:
    ``status[:, l]`` = (code, k, index) with the codes of :data:`STATUS`. A lane already flagged
    is left alone.

    Parameters
    ----------
    V : ndarray
        The loop's flat array (NV x lanes).
    status : ndarray (3, lanes) int64
        Per-lane status, updated.
    k : int
        The step.
    lanes : int
    """
    lost = 0
    for l in range(lanes):
        if status[0, l] != 0:
            continue
        for i in range(NX):
            for code, row in DIVERGENCE_ROWS:
                if status[0, l] == 0 and not (abs(V[(row + i) * lanes + l]) <= BLOWUP):
                    status[0, l], status[1, l], status[2, l] = code, k, i
        if status[0, l] != 0:
            lost += 1
            for i in range(NSTATE):
                V[i * lanes + l] = 0.0
    return lost


@numba.njit(inline="always", **_JIT)
def added_observers(phase):
    """Where the added observers take part in a step: ``phase`` names what they do there.

    The loop as written runs the paper's two observers only; every loop that runs is generated
    (:mod:`stewart._engine.generate`), and there each such statement becomes, for each observer of
    :data:`ADDED_OBSERVERS`, ``if <its switch>: <its phase>(...)``: its own ``phase`` from its
    kernels module, or else the phase of this file named ``phase`` ("record_estimates",
    "track_observer", "share_known_terms"), its parameters bound by name. "check_divergence"
    repeats the statement before it over the observer's rows xhat.

    Parameters
    ----------
    phase : str
        A literal.
    """


@numba.njit(**_JIT)
def closed_loop(lanes, V, k_start, k_stop, cfg, maps, wind, noise, rec, met, status, wk, pdata):
    """Steps k_start .. k_stop - 1 of the closed loop of Section VI, for ``lanes`` runs at once.

    Plant (2) (or the nonlinear one), observers (7) and (14), filter (12), control (6)/(30), one
    phase each; the added observers of a run take part where :func:`added_observers` marks it (in the
    generated loops, which are what runs). Step k (t_k = k dt) measures y(k) (:func:`measure`); completes step k - 1 of the
    filter (:func:`filter_injection`) and the observers (:func:`observe_explicit`: explicit Euler with every right-hand side at
    k - 1; :func:`observe_implicit`: the Euler predictor of each observer's chain and one implicit
    correction at y(k)); checks for divergence; takes the wind (:func:`blow`), computes the control
    from the estimates, the plant's derivative and perturbation and the injection (11)
    (:func:`inject`); takes the sample (:func:`record` when k is a multiple of ``every``,
    :func:`track` when ``met.on``), and, unless k = nsteps, steps the plant by forward Euler and forms
    the observers' known terms of step k (:func:`advance`). Whatever a step leaves pending lives in
    V, so a run can be cut into chunks of steps at any k.

    The plant is the module-level name ``plant``, ``failed = plant(pdata, V, k, lanes, fail)`` (the
    number of lanes whose plant failed, each flagged in ``fail``), called after
    g and dx are zeroed and before the plant's triplets are added: here :func:`linear_plant`;
    the generated module of the nonlinear plant compiles this same source with
    ``plant = nonlinear_plant`` (a plant passed as an argument would make the loop uncacheable).

    Parameters
    ----------
    lanes : int (compile-time constant)
        Runs advanced in lock-step; the innermost loops run over them, so they vectorize.
    V : ndarray (NV, lanes)
        State and work rows of every lane (:data:`STATE_ROWS`), updated in place.
    k_start, k_stop : int
        The steps to take; the last chunk of a run has ``k_stop = nsteps + 1`` (its final sample).
    cfg, maps, wind, noise, rec, met
        :class:`LoopConfig`, :class:`LinearMaps`, :class:`WindState`, :class:`NoiseSpec`,
        :class:`Records`, :class:`Metrics`.
    status : ndarray (3, lanes) int64
        Per lane: a :data:`STATUS` code, the step at which it diverged, and the state index.
        A diverged lane is zeroed and carried along (the others go on); the call returns the
        number of lanes still running, 0 when all have diverged.
    wk : Work
        Scratch (:func:`work`).
    pdata : any
        The plant's own data (the parameter vector of the nonlinear plant; 0 for the linear one).
    """
    lanes = constant(lanes)
    # every field is taken out of its tuple once, before the loop
    dt, nsteps, every, tau = cfg.dt, cfg.nsteps, cfg.every, cfg.tau
    ks, kt, W2, W3, implicit = cfg.ks, cfg.kt, cfg.W2, cfg.W3, cfg.implicit
    ks0, ks1 = ks[0], ks[1]
    kt0, kt1, kt2 = kt[0], kt[1], kt[2]
    gain_f = dt / tau
    dst, src, scl, val, bnd = maps.dst, maps.src, maps.scale, maps.vals, maps.bounds
    w_off, w_modes, w_samples, w_k0 = wind.offset, wind.modes, wind.samples, wind.k0
    n_eps, n_seed, n_samples, n_k0 = noise.eps, noise.seed, noise.samples, noise.k0
    rx, ru, rg, rw, rxs, rzs, rzeq, rxt, rzt = rec.x, rec.u, rec.g, rec.w, rec.xs, rec.zs, rec.zeq, rec.xt, rec.zt
    recording = rx.shape[0] > 0
    tracking, tol, klo, khi, met_M = met.on, met.tol, met.klo, met.khi, met.M
    all_metrics = met.full
    window_metrics = met.window
    pred2, z2, pred3, z3, c2, h3, c3, h4 = wk.pred2, wk.z2, wk.pred3, wk.z3, wk.c2, wk.h3, wk.c3, wk.h4
    fail, T = wk.fail, wk.T
    sampled_wind = w_samples.shape[0] > 0
    sampled_noise = n_samples.shape[0] > 0
    uniform = n_eps.size > 0
    nm = wind.modes_per_axis
    added_observers("unpack")
    alive = 0
    k_bad = -1
    for l in range(lanes):
        V[ROW_ONE * lanes + l] = 1.0
        alive += status[0, l] == 0
    for k in range(k_start, k_stop):
        measure(V, k, lanes, sampled_noise, uniform, n_samples, n_k0, n_seed, n_eps)
        if k > 0:
            filter_injection(V, lanes, gain_f)
            if not implicit:
                observe_explicit(V, lanes, dt, ks0, kt0, kt1, kt2)
                added_observers("observe_explicit")
            else:
                observe_implicit(V, lanes, dt, ks, kt, W2, W3, pred2, z2, c2, h3, pred3, z3, c3, h4)
                added_observers("observe_implicit")
            # divergence: a non-finite state, or one beyond BLOWUP
            # |x| <= BLOWUP exactly when the bits of |x| are at most BLOWUP's (IEEE order), and a NaN's
            # are above: an integer max, which may be reassociated (a float max may not), so it
            # vectorizes over lanes and is a short tree for one lane
            worst = numba.uint64(0)
            for i in range(ROW_X, ROW_XT + NX):
                for l in range(lanes):
                    worst = max(worst, float_bits(V[i * lanes + l]) & numba.uint64(ABS_BITS))
            # an observer not run is not read: a block's working set stays in L1
            added_observers("check_divergence")
            if worst > numba.uint64(BLOWUP_BITS):
                # sorted out by a call, so the step's code stays small; one lane that gets here has
                # diverged (the test is exact, a dead lane's state is zero): sorted out after the loop
                if lanes == 1:
                    k_bad = k
                    break
                else:
                    alive -= diverged_lanes(V, status, k, lanes)
                    if alive == 0:
                        break
        hold_measurement(V, lanes)
        blow(V, k, lanes, dt, sampled_wind, w_samples, w_k0, w_off, w_modes, nm)
        # control (6), (30) u = K xhat - B^+ zhat; the plant's g and dx (eqs. (2), (4))
        clear_control_and_plant(V, lanes)
        apply_maps(V, dst, src, scl, val, bnd[MAP_CONTROL], bnd[MAP_CONTROL + 1], False, lanes, T)
        failed = plant(pdata, V, k, lanes, fail)
        apply_maps(V, dst, src, scl, val, bnd[MAP_WIND], bnd[MAP_WIND + 1], True, lanes, T)
        apply_maps(V, dst, src, scl, val, bnd[MAP_PLANT], bnd[MAP_PLANT + 1], False, lanes, T)
        if not implicit:
            inject(V, lanes, ks1)
        for l in range(lanes if failed > 0 else 0):  # the linear plant never fails: no test per step
            if fail[l] and status[0, l] == 0:
                status[0, l], status[1, l], status[2, l] = PLANT_FAILED, k, -1
                alive -= 1
                for i in range(NSTATE):
                    V[i * lanes + l] = 0.0
        if recording and numba.uint64(k) % numba.uint64(every) == numba.uint64(0):
            record(V, k, lanes, every, rx, ru, rg, rw, rxs, rzs, rzeq, rxt, rzt)
            added_observers("record_estimates")
        if tracking:
            track(V, k, lanes, tol, klo, khi, met_M, all_metrics, window_metrics)
            added_observers("track_observer")
        if k == nsteps or alive == 0:
            break
        advance(V, lanes, dt, dst, src, scl, val, bnd, T)
        added_observers("share_known_terms")
        own_velocity_terms(V, lanes, dst, src, scl, val, bnd, T)
    if lanes == 1 and k_bad >= 0:
        alive -= diverged_lanes(V, status, k_bad, lanes)
    return alive


#: The plant this module's closed loop calls (see :func:`closed_loop`).
plant = linear_plant
