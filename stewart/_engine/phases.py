"""The phases of one step of the closed loop: each moves a lane's values out of V, calls the equations, moves them back.

Measure (:func:`measure`), filter (:func:`filter_injection`), observe (:func:`observe_explicit`,
:func:`observe_implicit`), the wind (:func:`blow`), the control and plant (:func:`apply_maps`,
:func:`inject`, :func:`advance`), records and metrics (:func:`record`, :func:`track`). Each is
``inline="always"``: Numba inlines it into the loop, and :mod:`stewart._engine.weave` substitutes
the same body into the generated loops' source, refusing by name what it cannot substitute exactly.
"""
from __future__ import annotations

import math

import numba

from .sources import _JIT
from .elementary import fma
from .layout import CHANNELS, ID_OBSERVER, MAP_KNOWN, MAP_OWN, MET_ID, MET_ID_SQ, MET_LAST_BAD, MET_PEAK, MET_POS, MET_VEL, NPAPER, NQ, NX, RESYNC, ROW_DX, ROW_FS, ROW_FT, ROW_G, ROW_U, ROW_W, ROW_X, ROW_XS, ROW_XT, ROW_Y, ROW_YNEW, ROW_ZEQ, ROW_ZS, ROW_ZT, WIND_AMP, WIND_CD, WIND_COS, WIND_OMEGA, WIND_PHASE, WIND_SD, WIND_SIN
from .equations import euler, injection, lowpass_step, rotate, super_twisting_implicit_step, super_twisting_step, third_order_implicit_step, third_order_step
from .signals import uniform_noise

__all__ = ["advance", "apply_maps", "blow", "clear_control_and_plant", "filter_injection", "hold_measurement", "inject", "measure", "observe_explicit", "observe_implicit", "own_velocity_terms", "record", "record_estimates", "share_known_terms", "track", "track_observer"]


# --- the phases of one step ----------------------------------------------------------------------------
# Each phase moves the lanes' values out of V, calls the equations above and moves the results
# back. They are compiled inline (Numba substitutes their bodies into closed_loop), and the one-lane
# loop of stewart._engine.generate substitutes the same bodies in its source, refusing any phase it cannot
# substitute exactly: a phase takes positional names, never rebinds them and returns nothing.
@numba.njit(inline="always", **_JIT)
def apply_maps(V, dst, src, scl, val, lo, hi, scaled, lanes, T):
    """V[d + l] += v * V[s + l] (times V[c + l] when ``scaled``), one :func:`fma`, for the triplets lo..hi-1.

    Several lanes go through the scratch T (all loads, then all stores), because the compiler
    cannot prove that a triplet's destination and source rows differ and would not vectorize the
    read-modify-write; one lane updates V directly.

    Parameters
    ----------
    V : ndarray
        The loop's flat array.
    dst, src, scl : ndarray of uint64
        The triplets' offsets (row * lanes).
    val : ndarray
        The triplets' values.
    lo, hi : uint64
        The range of triplets.
    scaled : bool
        Multiply by V[scale] too (the wind terms).
    lanes : int
        Compile-time constant.
    T : ndarray (lanes,)
        Scratch.
    """
    for n in range(lo, hi):
        d = dst[n]
        s = src[n]
        c = scl[n]
        v = val[n]
        if lanes == 1:
            V[d] = fma(v * V[s], V[c], V[d]) if scaled else fma(v, V[s], V[d])
        else:
            for l in range(lanes):
                ul = numba.uint64(l)
                T[l] = fma(v * V[s + ul], V[c + ul], V[d + ul]) if scaled else fma(v, V[s + ul], V[d + ul])
            for l in range(lanes):
                V[d + numba.uint64(l)] = T[l]


@numba.njit(inline="always", **_JIT)
def measure(V, k, lanes, sampled_noise, uniform, n_samples, n_k0, n_seed, n_eps):
    """y(k) = C x(k) plus the measurement noise (eq. (3)): the rows y_next of every lane.

    Parameters
    ----------
    V : ndarray
        The loop's flat array (NV x lanes).
    k : int
        The step.
    lanes : int
    sampled_noise, uniform : bool
        The noise is a chunk's samples ``n_samples`` (from step ``n_k0``), or uniform in
        [-n_eps, n_eps] from the seeds ``n_seed`` (:func:`uniform_noise`), or none.
    n_samples, n_k0, n_seed, n_eps
        The fields of :class:`NoiseSpec`.
    """
    for j in range(CHANNELS):
        for l in range(lanes):
            V[(ROW_YNEW + j) * lanes + l] = V[(ROW_X + 2 * j) * lanes + l]
            if sampled_noise:
                V[(ROW_YNEW + j) * lanes + l] += n_samples[k - n_k0, j]
            elif uniform:
                V[(ROW_YNEW + j) * lanes + l] += uniform_noise(n_seed[l], k, j, n_eps[l])


@numba.njit(inline="always", **_JIT)
def filter_injection(V, lanes, gain_f):
    """Step k - 1 of the filter (12) of the super-twisting observer's injection, every channel.

    Parameters
    ----------
    V : ndarray
        The loop's flat array.
    lanes : int
    gain_f : float
        Delta / tau.
    """
    for j in range(CHANNELS):
        for l in range(lanes):
            V[(ROW_ZS + j) * lanes + l] = lowpass_step(V[(ROW_ZS + j) * lanes + l], V[(ROW_ZEQ + j) * lanes + l], gain_f)


@numba.njit(inline="always", **_JIT)
def observe_explicit(V, lanes, dt, ks0, kt0, kt1, kt2):
    """Step k - 1 of the observers (7) and (14), explicit Euler, every channel.

    Parameters
    ----------
    V : ndarray
        The loop's flat array.
    lanes : int
    dt : float
        The step Delta.
    ks0 : float
        The super-twisting observer's k1 (its k2 is in the injection, :func:`inject`).
    kt0, kt1, kt2 : float
        The third-order observer's gains.
    """
    for j in range(CHANNELS):
        pos = 2 * j
        for l in range(lanes):
            y = V[(ROW_Y + j) * lanes + l]
            V[(ROW_XS + pos) * lanes + l], V[(ROW_XS + pos + 1) * lanes + l] = super_twisting_step(
                y, V[(ROW_XS + pos) * lanes + l], V[(ROW_XS + pos + 1) * lanes + l],
                V[(ROW_FS + j) * lanes + l], V[(ROW_ZEQ + j) * lanes + l], ks0, dt)
            V[(ROW_XT + pos) * lanes + l], V[(ROW_XT + pos + 1) * lanes + l], V[(ROW_ZT + j) * lanes + l] = \
                third_order_step(y, V[(ROW_XT + pos) * lanes + l], V[(ROW_XT + pos + 1) * lanes + l],
                                 V[(ROW_ZT + j) * lanes + l], V[(ROW_FT + j) * lanes + l], kt0, kt1, kt2, dt)


@numba.njit(inline="always", **_JIT)
def observe_implicit(V, lanes, dt, ks, kt, W2, W3, pred2, z2, c2, h3, pred3, z3, c3, h4):
    """Step k - 1 of the observers (7) and (14), implicit, at y(k), every channel.

    Parameters
    ----------
    V : ndarray
        The loop's flat array.
    lanes : int
    dt : float
        The step Delta.
    ks, kt : ndarray
        The observers' gains.
    W2, W3 : ndarray
        Their correction shapes.
    pred2, z2, c2, h3, pred3, z3, c3, h4 : ndarray
        Work arrays (:class:`Work`).
    """
    for j in range(CHANNELS):
        pos = 2 * j
        for l in range(lanes):
            y = V[(ROW_YNEW + j) * lanes + l]
            V[(ROW_XS + pos) * lanes + l], V[(ROW_XS + pos + 1) * lanes + l], V[(ROW_ZEQ + j) * lanes + l] = \
                super_twisting_implicit_step(y, V[(ROW_XS + pos) * lanes + l], V[(ROW_XS + pos + 1) * lanes + l],
                                             V[(ROW_FS + j) * lanes + l], ks, W2, dt, pred2, z2, c2, h3)
            V[(ROW_XT + pos) * lanes + l], V[(ROW_XT + pos + 1) * lanes + l], V[(ROW_ZT + j) * lanes + l] = \
                third_order_implicit_step(y, V[(ROW_XT + pos) * lanes + l], V[(ROW_XT + pos + 1) * lanes + l],
                                          V[(ROW_ZT + j) * lanes + l], V[(ROW_FT + j) * lanes + l], kt, W3, dt,
                                          pred3, z3, c3, h4)


@numba.njit(inline="always", **_JIT)
def hold_measurement(V, lanes):
    """y(k) becomes the measurement step k of the observers completes at k + 1.

    Parameters
    ----------
    V : ndarray
        The loop's flat array.
    lanes : int
    """
    for j in range(CHANNELS):
        for l in range(lanes):
            V[(ROW_Y + j) * lanes + l] = V[(ROW_YNEW + j) * lanes + l]


@numba.njit(inline="always", **_JIT)
def blow(V, k, lanes, dt, sampled_wind, w_samples, w_k0, w_off, w_modes, nm):
    """The wind w(t_k) of every lane: a chunk's samples, or the sinusoids advanced by one :func:`rotate`.

    Parameters
    ----------
    V : ndarray
        The loop's flat array.
    k : int
        The step.
    lanes : int
    dt : float
    sampled_wind : bool
        The wind is ``w_samples`` (n, 2) from step ``w_k0``; else the sinusoids of ``w_off`` and
        ``w_modes`` (:class:`WindState`), ``nm`` of them per axis, recomputed exactly every
        :data:`RESYNC` steps.
    w_samples, w_k0, w_off, w_modes, nm
        The fields of :class:`WindState`.
    """
    if sampled_wind:
        for a in range(2):
            for l in range(lanes):
                V[(ROW_W + a) * lanes + l] = w_samples[k - w_k0, a]
    else:
        if k % RESYNC == 0:
            for a in range(2):
                for m in range(nm):
                    for l in range(lanes):
                        ph = w_modes[((WIND_OMEGA * 2 + a) * nm + m) * lanes + l] * (k * dt) + w_modes[((WIND_PHASE * 2 + a) * nm + m) * lanes + l]
                        w_modes[((WIND_SIN * 2 + a) * nm + m) * lanes + l] = math.sin(ph)
                        w_modes[((WIND_COS * 2 + a) * nm + m) * lanes + l] = math.cos(ph)
        for a in range(2):
            for l in range(lanes):
                V[(ROW_W + a) * lanes + l] = w_off[a * lanes + l]
            for m in range(nm):
                for l in range(lanes):
                    sn = w_modes[((WIND_SIN * 2 + a) * nm + m) * lanes + l]
                    cs = w_modes[((WIND_COS * 2 + a) * nm + m) * lanes + l]
                    cd = w_modes[((WIND_CD * 2 + a) * nm + m) * lanes + l]
                    sd = w_modes[((WIND_SD * 2 + a) * nm + m) * lanes + l]
                    V[(ROW_W + a) * lanes + l] = fma(w_modes[((WIND_AMP * 2 + a) * nm + m) * lanes + l], sn, V[(ROW_W + a) * lanes + l])
                    w_modes[((WIND_SIN * 2 + a) * nm + m) * lanes + l], w_modes[((WIND_COS * 2 + a) * nm + m) * lanes + l] = \
                        rotate(sn, cs, cd, sd)


@numba.njit(inline="always", **_JIT)
def clear_control_and_plant(V, lanes):
    """u, g and dx set to zero, for the triplets of the control (6)/(30) and of the plant (2) to sum into.

    Parameters
    ----------
    V : ndarray
        The loop's flat array.
    lanes : int
    """
    for i in range(ROW_U, ROW_U + 3):
        for l in range(lanes):
            V[i * lanes + l] = 0.0
    for i in range(ROW_G, ROW_DX + 6):
        for l in range(lanes):
            V[i * lanes + l] = 0.0


@numba.njit(inline="always", **_JIT)
def inject(V, lanes, ks1):
    """The injection (11) of the explicit super-twisting observer at y(k), every channel.

    Parameters
    ----------
    V : ndarray
        The loop's flat array.
    lanes : int
    ks1 : float
        The observer's k2.
    """
    for j in range(CHANNELS):
        for l in range(lanes):
            V[(ROW_ZEQ + j) * lanes + l] = injection(V[(ROW_Y + j) * lanes + l], V[(ROW_XS + 2 * j) * lanes + l], ks1)


@numba.njit(inline="always", **_JIT)
def record(V, k, lanes, every, rx, ru, rg, rw, rxs, rzs, rzeq, rxt, rzt):
    """Step k's sample of every lane into the records (:class:`Records`), k a multiple of ``every``.

    Parameters
    ----------
    V : ndarray
        The loop's flat array.
    k, lanes, every : int
    rx, ru, rg, rw, rxs, rzs, rzeq, rxt, rzt : ndarray
        The fields of :class:`Records` of the plant and the paper's observers, flat.
    """
    # unsigned record offsets: a signed index costs a negative-index test on each store
    r = numba.uint64(k) // numba.uint64(every)
    r6, r3, r2 = r * numba.uint64(NX * lanes), r * numba.uint64(CHANNELS * lanes), r * numba.uint64(2 * lanes)
    for l in range(lanes):
        for i in range(NX):
            ro = r6 + numba.uint64(i * lanes + l)
            rx[ro] = V[(ROW_X + i) * lanes + l]
            rxs[ro] = V[(ROW_XS + i) * lanes + l]
            rxt[ro] = V[(ROW_XT + i) * lanes + l]
        for j in range(CHANNELS):
            ro = r3 + numba.uint64(j * lanes + l)
            ru[ro] = V[(ROW_U + j) * lanes + l]
            rg[ro] = V[(ROW_G + 2 * j + 1) * lanes + l]
            rzs[ro] = V[(ROW_ZS + j) * lanes + l]
            rzeq[ro] = V[(ROW_ZEQ + j) * lanes + l]
            rzt[ro] = V[(ROW_ZT + j) * lanes + l]
        rw[r2 + numba.uint64(l)] = V[ROW_W * lanes + l]
        rw[r2 + numba.uint64(lanes + l)] = V[(ROW_W + 1) * lanes + l]


@numba.njit(inline="always", **_JIT)
def record_estimates(V, k, lanes, every, rxa, rza, xrow, zrow):
    """Step k's estimates xhat and z of an added observer into its records, k a multiple of ``every``.

    Parameters
    ----------
    V : ndarray
        The loop's flat array.
    k, lanes, every : int
    rxa, rza : ndarray
        Its fields of :class:`Records`, flat.
    xrow, zrow : int
        Its first rows of xhat and z.
    """
    r = numba.uint64(k) // numba.uint64(every)
    r6, r3 = r * numba.uint64(NX * lanes), r * numba.uint64(CHANNELS * lanes)
    for l in range(lanes):
        for i in range(NX):
            rxa[r6 + numba.uint64(i * lanes + l)] = V[(xrow + i) * lanes + l]
        for j in range(CHANNELS):
            rza[r3 + numba.uint64(j * lanes + l)] = V[(zrow + j) * lanes + l]


@numba.njit(inline="always", **_JIT)
def track(V, k, lanes, tol, klo, khi, met_M, all_metrics, window_metrics):
    """The metrics of step k (:class:`Metrics`) of the paper's two observers (:func:`track_observer`).

    Parameters
    ----------
    V : ndarray
        The loop's flat array.
    k, lanes : int
    tol : float
    klo, khi : int
    met_M : ndarray
        :attr:`Metrics.M`, flat.
    all_metrics : bool
        Every metric (:attr:`Metrics.full`), or only the peak (and with ``window_metrics`` the
        identification error).
    window_metrics : bool
        The identification error over the window, when not every metric (:attr:`Metrics.window`).
    """
    for o in range(NPAPER):
        track_observer(V, k, lanes, tol, klo, khi, met_M, o, all_metrics, window_metrics)


@numba.njit(inline="always", **_JIT)
def track_observer(V, k, lanes, tol, klo, khi, met_M, o, all_metrics, window_metrics):
    """The metrics of step k of observer o, branch-free per lane so that the lanes vectorize.

    For each channel: the last step with |velocity error| > tol and the largest |x| or |xhat| of the
    channel so far (the run's peak, which the divergence test bounds), and over the window
    klo <= k <= khi the largest velocity, position and identification (z against g) errors and the sum
    of the squared identification errors. Without ``all_metrics`` only what the claims' margins read
    (:func:`stewart.falsify.margins`): the peak, and with ``window_metrics`` the largest identification
    error of observer (14) (:data:`ID_OBSERVER`), the same numbers as with every metric.

    Parameters
    ----------
    V : ndarray
        The loop's flat array.
    k, lanes : int
    tol : float
    klo, khi : int
    met_M : ndarray
        :attr:`Metrics.M`, flat.
    o : int
        The observer's index in :data:`OBSERVERS` (its rows of V and of ``met_M``).
    all_metrics : bool
        Track every metric (a switch: decided in the source of a generated loop).
    window_metrics : bool
        Without every metric, still observer (14)'s identification error over the window (a switch too).
    """
    inwin = klo <= k <= khi
    xh = ROW_XS + NX * o  # the estimates xhat and z of the observers are blocks in their order
    zh = ROW_ZS + CHANNELS * o
    for j in range(CHANNELS):
        q = o * CHANNELS + j
        for l in range(lanes):
            if all_metrics:
                ev = abs(V[(ROW_X + 2 * j + 1) * lanes + l] - V[(xh + 2 * j + 1) * lanes + l])
                i_last = (MET_LAST_BAD * NQ + q) * lanes + l
                met_M[i_last] = met_M[i_last] if ev <= tol else float(k)
            i_peak = (MET_PEAK * NQ + q) * lanes + l
            met_M[i_peak] = max(met_M[i_peak], abs(V[(ROW_X + 2 * j) * lanes + l]),
                                abs(V[(ROW_X + 2 * j + 1) * lanes + l]), abs(V[(xh + 2 * j) * lanes + l]),
                                abs(V[(xh + 2 * j + 1) * lanes + l]))
        if inwin and (all_metrics or (window_metrics and o == ID_OBSERVER)):
            for l in range(lanes):
                ez = abs(V[(ROW_G + 2 * j + 1) * lanes + l] - V[(zh + j) * lanes + l])
                i_id = (MET_ID * NQ + q) * lanes + l
                met_M[i_id] = max(met_M[i_id], ez)
                if all_metrics:
                    ev = abs(V[(ROW_X + 2 * j + 1) * lanes + l] - V[(xh + 2 * j + 1) * lanes + l])
                    ep = abs(V[(ROW_X + 2 * j) * lanes + l] - V[(xh + 2 * j) * lanes + l])
                    i_vel = (MET_VEL * NQ + q) * lanes + l
                    i_pos = (MET_POS * NQ + q) * lanes + l
                    met_M[i_vel] = max(met_M[i_vel], ev)
                    met_M[i_pos] = max(met_M[i_pos], ep)
                    met_M[(MET_ID_SQ * NQ + q) * lanes + l] += ez * ez


@numba.njit(inline="always", **_JIT)
def advance(V, lanes, dt, dst, src, scl, val, bnd, T):
    """The plant's forward Euler step to k + 1, then the known term F_j of step k common to the observers.

    F_j (measured positions, estimated velocities, u) is the MAP_KNOWN triplets, common to the
    observers (the paper's two here, the added ones by :func:`share_known_terms`), plus each
    observer's own velocity terms (:func:`own_velocity_terms`), used when step k completes.

    Parameters
    ----------
    V : ndarray
        The loop's flat array.
    lanes : int
    dt : float
    dst, src, scl, val, bnd
        The fields of :class:`LinearMaps`.
    T : ndarray (lanes,)
        Scratch of :func:`apply_maps`.
    """
    for i in range(NX):
        for l in range(lanes):
            V[(ROW_X + i) * lanes + l] = euler(V[(ROW_X + i) * lanes + l], V[(ROW_DX + i) * lanes + l], dt)
    for i in range(ROW_FS, ROW_FS + 3):
        for l in range(lanes):
            V[i * lanes + l] = 0.0
    apply_maps(V, dst, src, scl, val, bnd[MAP_KNOWN], bnd[MAP_KNOWN + 1], False, lanes, T)
    share_known_terms(V, lanes, ROW_FT)


@numba.njit(inline="always", **_JIT)
def share_known_terms(V, lanes, frow):
    """An observer's F_j rows (from ``frow``) start as the common known term of :func:`advance`.

    Parameters
    ----------
    V : ndarray
        The loop's flat array.
    lanes : int
    frow : int
        The observer's first row of F_j.
    """
    for i in range(CHANNELS):
        for l in range(lanes):
            V[(frow + i) * lanes + l] = V[(ROW_FS + i) * lanes + l]


@numba.njit(inline="always", **_JIT)
def own_velocity_terms(V, lanes, dst, src, scl, val, bnd, T):
    """Each observer's own velocity terms of F_j (the MAP_OWN triplets), added once every F_j is shared.

    Parameters
    ----------
    V : ndarray
        The loop's flat array.
    lanes : int
    dst, src, scl, val, bnd
        The fields of :class:`LinearMaps`.
    T : ndarray (lanes,)
        Scratch of :func:`apply_maps`.
    """
    apply_maps(V, dst, src, scl, val, bnd[MAP_OWN], bnd[MAP_OWN + 1], False, lanes, T)


