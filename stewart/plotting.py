"""One function per figure: each takes the computed objects, draws, and returns the figure.

Nothing here computes a result or writes a file: a notebook saves a figure with
:meth:`stewart.reproduction.results.Run.savefig`. Figures are drawn in this module's fixed :func:`style` (a
``matplotlib.style.context``), so they do not depend on a user's matplotlibrc, and importing the
module changes no global setting. This is the only module that imports matplotlib.
"""
from __future__ import annotations

import contextlib
import functools

import matplotlib
import matplotlib.ticker
import matplotlib.pyplot as plt
import numpy as np

from . import kinematics

__all__ = ["STYLE", "style", "model_coefficients", "fig3_velocity_errors", "fig4_identification",
           "filter_tradeoff", "fig5_compensation", "error_vs_dt", "noise_scaling", "gain_scale", "monte_carlo_outcomes",
           "explore_figure", "nonlinear_validity", "margin_slices", "margin_profiles", "wind_rate_bound", "high_gain_matching",
           "high_gain_transient", "high_gain_noise", "high_gain_closed_loop", "detached_figure", "png_bytes",
           "legibility_problems", "IllegibleFigure"]

#: Fixed style: figures do not depend on a user's matplotlibrc.
STYLE = {
    "figure.figsize": (7.0, 4.0),
    "figure.dpi": 100,
    "savefig.dpi": 120,
    "font.size": 9,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "lines.linewidth": 1.2,
    "legend.fontsize": 8,
    "svg.hashsalt": "stewart",
    "pdf.compression": 6,
    "path.simplify": False,
}


@contextlib.contextmanager
def style():
    """Context manager applying :data:`STYLE` (``matplotlib.style.context``).

    Interactive mode is carried out of the context: a kernel's inline backend turns it on when it
    is first activated (at the first figure), and restoring it with the other rcParams would mean
    that no later figure is shown, only the first one.

    Yields
    ------
    None
        Inside, every figure drawn takes :data:`STYLE`.
    """
    interactive = matplotlib.is_interactive()
    try:
        with plt.style.context(STYLE):
            try:
                yield
            finally:
                interactive = matplotlib.is_interactive()
    finally:
        matplotlib.interactive(interactive)


class IllegibleFigure(ValueError):
    """A figure that would be saved with colliding tick labels or non-finite data drawn as points."""


#: The least space between two tick labels of one axis, in points: labels closer than this read as
#: one ("3x10^-24x10^-2"), though their boxes do not intersect.
TICK_LABEL_GAP_PT = 2.0


def legibility_problems(fig) -> list[str]:
    """What makes ``fig`` hard to read: colliding tick labels, non-finite data in a plotted series.

    Tick labels of one axis collide when their drawn boxes overlap or come closer than
    :data:`TICK_LABEL_GAP_PT` (ticks outside the view are not drawn and not counted). A series
    drawn with markers, or a scatter, with a NaN or infinite value has a point matplotlib
    silently leaves out: the figure must filter such points and mark them itself (a "not
    converged" legend entry, say). A line without markers may use NaN as a gap.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        A drawn figure.

    Returns
    -------
    list of str
        One line per problem, naming the axes (its title or index) and the labels or series.
    """
    fig.canvas.draw()
    gap = TICK_LABEL_GAP_PT * fig.dpi / 72.0  # in the pixels of the drawn boxes
    problems = []
    for i, ax in enumerate(fig.axes):
        name = f"axes {i}" + (f" ({ax.get_title()})" if ax.get_title() else "")
        box = ax.get_window_extent()
        for which, axis in (("x", ax.xaxis), ("y", ax.yaxis)):
            labels = []
            for lab in axis.get_ticklabels(minor=False) + axis.get_ticklabels(minor=True):
                if not (lab.get_visible() and lab.get_text().strip()):
                    continue
                b = lab.get_window_extent()
                centre = (b.x0 + b.x1) / 2 if which == "x" else (b.y0 + b.y1) / 2
                lo, hi = (box.x0, box.x1) if which == "x" else (box.y0, box.y1)
                if lo - 1.0 <= centre <= hi + 1.0:  # a tick outside the view is not drawn
                    labels.append((lab.get_text(), b))
            labels.sort(key=(lambda t: t[1].x0) if which == "x" else (lambda t: t[1].y0))
            for (ta, a), (tb, b) in zip(labels, labels[1:]):
                if min(a.x1, b.x1) - max(a.x0, b.x0) > -gap and min(a.y1, b.y1) - max(a.y0, b.y0) > -gap:
                    problems.append(f"{name}: {which} tick labels {ta!r} and {tb!r} overlap or touch (less than "
                                    f"{TICK_LABEL_GAP_PT:g} pt apart)")
        for line in ax.get_lines():
            if line.get_marker() in (None, "None", "", " "):
                continue  # a plain line: NaN is a gap, not a point
            xy = np.asarray(line.get_xydata(), dtype=float)
            if xy.size and not np.all(np.isfinite(xy)):
                bad = int((~np.isfinite(xy)).any(axis=1).sum())
                problems.append(f"{name}: series {line.get_label()!r} has {bad} non-finite point(s)")
        for coll in ax.collections:
            offsets = np.asarray(coll.get_offsets(), dtype=float)
            if offsets.size and not np.all(np.isfinite(offsets)):
                problems.append(f"{name}: scatter {coll.get_label()!r} has non-finite point(s)")
    return problems


def detached_figure(figsize) -> "matplotlib.figure.Figure":
    """A figure pyplot does not know: never shown by a backend on its own, freed with its last reference.

    Parameters
    ----------
    figsize : (float, float)
        Width and height in inches.

    Returns
    -------
    matplotlib.figure.Figure
        Not registered with pyplot: never shown twice, freed with its last reference.
    """
    from matplotlib.figure import Figure

    return Figure(figsize=figsize)


def png_bytes(fig, dpi: int = 100) -> bytes:
    """The figure as PNG bytes (for an ``ipywidgets.Image``), drawn in :func:`style`.

    Parameters
    ----------
    fig : matplotlib Figure
        The figure.
    dpi : int
        Dots per inch.

    Returns
    -------
    bytes
        The PNG file's content.
    """
    import io

    buf = io.BytesIO()
    with style():
        fig.savefig(buf, format="png", dpi=dpi, bbox_inches=None)  # one draw: "tight" would draw twice
    return buf.getvalue()


def _styled(func):
    """Draw the figure inside :func:`style`."""
    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        with style():
            return func(*args, **kwargs)
    return wrapper


@_styled
def model_coefficients(models):
    """Bar chart of a_i and the input entries of rows 2, 4, 6 of B for several LinearModels.

    Parameters
    ----------
    models : sequence of LinearModel
        The models side by side.

    Returns
    -------
    matplotlib.figure.Figure
        Not saved: :meth:`stewart.reproduction.results.Run.savefig` saves it.
    """
    fig, axes = plt.subplots(1, 2, figsize=(8.0, 3.2), constrained_layout=True)
    width = 0.8 / len(models)
    labels_a = ["a1 (alpha)", "a2 (beta)", "a3 (heave)"]
    for k, mdl in enumerate(models):
        axes[0].bar(np.arange(3) + k * width, mdl.a, width, label=mdl.name)
        axes[1].bar(np.arange(9) + k * width, mdl.B[1::2].ravel(), width, label=mdl.name)
    axes[0].set_xticks(np.arange(3) + width * (len(models) - 1) / 2, labels_a)
    axes[0].set_title("stiffness a_i (A[2j, 2j-1])")
    axes[1].set_xticks(np.arange(9) + width * (len(models) - 1) / 2,
                       [f"B{2 * i + 2},{j + 1}" for i in range(3) for j in range(3)], rotation=60)
    axes[1].set_title("input entries of B (rows 2, 4, 6)")
    axes[0].legend()
    return fig


CHANNELS = ("alpha (x1, x2)", "beta (x3, x4)", "h (x5, x6)")


def _every(traj, max_points=20000):
    return max(1, traj.t.size // max_points)


@_styled
def fig3_velocity_errors(traj, t_zoom=5.0, tol=None):
    """Fig. 3: velocity estimation errors x_(2j) - xhat_(2j) of both observers, per channel.

    Top row: linear scale on [0, t_zoom]; bottom row: |error| on a log scale over the whole run.

    Parameters
    ----------
    traj : Trajectory
        A run recorded at every step (Section VI's).
    t_zoom : float
        Horizon of the linear-scale panels.
    tol : float, optional
        Tolerance line on the log panels.

    Returns
    -------
    matplotlib.figure.Figure
        Not saved: :meth:`stewart.reproduction.results.Run.savefig` saves it.
    """
    s = _every(traj)
    t = traj.t[::s]
    fig, axes = plt.subplots(2, 3, figsize=(10, 5.2), constrained_layout=True)
    for j in range(3):
        e2 = (traj.x[:, 2 * j + 1] - traj.estimates["second"].xhat[:, 2 * j + 1])[::s]
        e3 = (traj.x[:, 2 * j + 1] - traj.estimates["third"].xhat[:, 2 * j + 1])[::s]
        m = t <= t_zoom
        axes[0, j].plot(t[m], e2[m], label="2nd order (7)")
        axes[0, j].plot(t[m], e3[m], label="3rd order (14)")
        axes[0, j].set_title(CHANNELS[j])
        axes[1, j].semilogy(t, np.abs(e2) + 1e-16, label="2nd order (7)")
        axes[1, j].semilogy(t, np.abs(e3) + 1e-16, label="3rd order (14)")
        if tol is not None:
            axes[1, j].axhline(tol, color="k", ls=":", lw=0.8, label=f"tol {tol:g}")
        axes[1, j].set_xlabel("normalized time tau")
    axes[0, 0].set_ylabel("velocity error")
    axes[1, 0].set_ylabel("|velocity error|")
    axes[0, 0].legend()
    axes[1, 0].legend()
    return fig


@_styled
def fig4_identification(traj, t_zoom=(0.0, 10.0)):
    """Fig. 4: (a) filtered injection (12) and (b) third-order estimate (17) against the true g.

    Parameters
    ----------
    traj : Trajectory
        A run recorded at every step (Section VI's).
    t_zoom : (float, float)
        Time span shown.

    Returns
    -------
    matplotlib.figure.Figure
        Not saved: :meth:`stewart.reproduction.results.Run.savefig` saves it.
    """
    s = _every(traj)
    t = traj.t[::s]
    m = (t >= t_zoom[0]) & (t <= t_zoom[1])
    fig, axes = plt.subplots(3, 3, figsize=(10, 7.0), constrained_layout=True, sharex=True)
    for j in range(3):
        g = traj.g[::s, j]
        axes[0, j].plot(t[m], traj.estimates["second"].z[::s, j][m], label="(a) filtered z_eq (12)")
        axes[0, j].plot(t[m], g[m], "k--", lw=0.8, label="true g")
        axes[1, j].plot(t[m], traj.estimates["third"].z[::s, j][m], label="(b) z_hat (17)", color="C1")
        axes[1, j].plot(t[m], g[m], "k--", lw=0.8, label="true g")
        axes[2, j].semilogy(t[m], np.abs(traj.estimates["second"].z[::s, j] - g)[m] + 1e-16, label="(a) error")
        axes[2, j].semilogy(t[m], np.abs(traj.estimates["third"].z[::s, j] - g)[m] + 1e-16, label="(b) error", color="C1")
        axes[0, j].set_title(f"g{j + 1}: {CHANNELS[j]}")
        axes[2, j].set_xlabel("normalized time tau")
    for ax in axes[:, 0]:
        ax.legend()
    return fig


@_styled
def filter_tradeoff(trade):
    """Steady error of the filtered injection against the filter constant tau, with ripple + lag.

    Parameters
    ----------
    trade : dict
        :func:`stewart.metrics.filter_tradeoff`'s result.

    Returns
    -------
    matplotlib.figure.Figure
        Not saved: :meth:`stewart.reproduction.results.Run.savefig` saves it.
    """
    fig, ax = plt.subplots(figsize=(5.5, 3.6), constrained_layout=True)
    ax.loglog(trade["tau"], trade["max"], "o-", label="measured max |g - z~| (worst channel)")
    ax.loglog(trade["tau"], trade["predicted"], "k--", label="a1 dt/tau + tau max|g'|")
    ax.axvline(trade["tau_star"], color="C2", ls=":", label=f"tau* = {trade['tau_star']:.3g}")
    ax.set_xlabel("filter constant tau (normalized time)")
    ax.set_ylabel("steady identification error")
    ax.legend()
    return fig


@_styled
def fig5_compensation(runs: dict):
    """Fig. 5: velocities and their third-order estimates, compensated (C) vs nominal only (NC).

    Parameters
    ----------
    runs : dict
        ``{row label: {"C": Trajectory, "NC": Trajectory}}``; one row of three channels per label.

    Returns
    -------
    matplotlib.figure.Figure
        Not saved: :meth:`stewart.reproduction.results.Run.savefig` saves it.
    """
    rows = list(runs)
    fig, axes = plt.subplots(len(rows), 3, figsize=(10, 2.8 * len(rows)), constrained_layout=True,
                             squeeze=False, sharex=True)
    for r, label in enumerate(rows):
        for j in range(3):
            ax = axes[r, j]
            for key, color in (("C", "C0"), ("NC", "C3")):
                tr = runs[label][key]
                s = _every(tr)
                ax.plot(tr.t[::s], tr.x[::s, 2 * j + 1], color=color, lw=1.0, label=f"x{2 * j + 2} ({key})")
                ax.plot(tr.t[::s], tr.estimates["third"].xhat[::s, 2 * j + 1], color=color, lw=0.8, ls="--",
                        label=f"xhat{2 * j + 2} ({key})")
            ax.set_title(f"{label}: {CHANNELS[j]}")
            if r == len(rows) - 1:
                ax.set_xlabel("normalized time tau (35 = 5.0 s)")
        axes[r, 0].legend(ncol=2)
    return fig


# The figure functions share a shape (styled, a numpydoc docstring, draw, return the figure) by design.
@_styled
def error_vs_dt(points, theory):
    """Log-log steady errors against dt per scheme, with reference slopes, and chattering.

    Parameters
    ----------
    points : list of stewart.studies.ErrorPoint
        One per step and scheme (:func:`stewart.studies.error_point`).
    theory : dict
        ``{scheme: {Errors field: expected order}}`` (:data:`stewart.studies.THEORY`).

    Returns
    -------
    matplotlib.figure.Figure
        Not saved: :meth:`stewart.reproduction.results.Run.savefig` saves it.
    """

    schemes = sorted({p.scheme for p in points})
    fig, axes = plt.subplots(1, len(schemes) + 1, figsize=(4.2 * (len(schemes) + 1), 3.8), constrained_layout=True)
    # one colour per quantity in every panel, and a legend in each: the schemes report different sets
    quantities = list(dict.fromkeys(q for scheme in schemes for q in theory[scheme]))
    for ax, scheme in zip(axes, schemes):
        pts = sorted((p for p in points if p.scheme == scheme), key=lambda p: p.dt)
        dts = np.array([p.dt for p in pts])
        for q, order in theory[scheme].items():
            i = quantities.index(q)
            c = f"C{i}"
            e = np.array([getattr(p.errors, q) for p in pts])
            label = pts[0].errors.LABELS[q]
            # a marker per quantity too: two that coincide (the implicit scheme's raw and (17)) stay visible
            ax.loglog(dts, e, "-", marker="osDv^"[i % 5], mfc="none" if i % 2 else c, color=c, label=label)
            ax.loglog(dts, e[-1] * (dts / dts[-1]) ** order, ":", color=c, lw=0.8)
        ax.set_title(f"{scheme}: steady errors (dotted: dt^order)")
        ax.set_xlabel("dt (normalized)")
        ax.legend(fontsize=7)
    ax = axes[-1]
    for k, scheme in enumerate(schemes):
        pts = sorted((p for p in points if p.scheme == scheme), key=lambda p: p.dt)
        dts = np.array([p.dt for p in pts])
        for j, (q, label) in enumerate((("third", "3rd order (17)"), ("raw", "raw injection"))):
            ax.loglog(dts, [getattr(p.chattering, q) for p in pts], ["o-", "s--"][j], color=f"C{k}",
                      label=f"{scheme}: {label}")
    ax.set_title("chattering amplitude of the estimates")
    ax.set_xlabel("dt (normalized)")
    ax.legend(fontsize=7)
    for ax in axes:
        _label_dt_ticks(ax, dts)
    return fig


def _label_dt_ticks(ax, dts):
    """Ticks at the step sizes run, labelled '1e-04'; on a span of about a decade matplotlib's own
    log ticks label the minor ticks too, and those labels overlap."""
    ax.set_xticks(dts, [f"{d:.0e}" for d in dts])
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())


@_styled
def noise_scaling(points, theory):
    """Steady errors against the noise amplitude, with the eps^order references.

    Parameters
    ----------
    points : list of stewart.studies.ErrorPoint
        One per noise amplitude (:func:`stewart.studies.error_point`).
    theory : dict
        ``{Errors field: expected order in eps}``.

    Returns
    -------
    matplotlib.figure.Figure
        Not saved: :meth:`stewart.reproduction.results.Run.savefig` saves it.
    """

    eps = np.array([p.noise_eps for p in points])
    fig, ax = plt.subplots(figsize=(5.5, 3.8), constrained_layout=True)
    for k, (q, order) in enumerate(theory.items()):
        e = np.array([getattr(p.errors, q) for p in points])
        ax.loglog(eps, e, "o-", color=f"C{k}", label=points[0].errors.LABELS[q])
        ax.loglog(eps, e[-1] * (eps / eps[-1]) ** order, ":", color=f"C{k}", lw=0.8)
    ax.set_xlabel("noise amplitude eps on y")
    ax.set_ylabel("steady error (max over window)")
    ax.set_title("dotted: eps^((n+1-i)/(n+1))")
    ax.legend(fontsize=7)
    return fig


def _log_ticks(axis, values=None) -> None:
    """Log-axis labels that never collide: at ``values`` (the points run) or at 1, 2, 5 x 10^k.

    Matplotlib labels the minor ticks of a span under a decade (3x10^-1, 4x10^-1, 6x10^-1 side by
    side); here the minor ticks stay unlabelled.
    """
    if values is not None:
        axis.set_major_locator(matplotlib.ticker.FixedLocator(values))
        axis.set_major_formatter(matplotlib.ticker.FixedFormatter([f"{v:g}" for v in values]))
    else:
        axis.set_major_locator(matplotlib.ticker.LogLocator(subs=(1.0, 2.0, 5.0)))
        axis.set_major_formatter(matplotlib.ticker.LogFormatterSciNotation(labelOnlyBase=False))
    axis.set_minor_formatter(matplotlib.ticker.NullFormatter())


@_styled
def gain_scale(rows):
    """Convergence time and steady errors against the gain scale L (rows: stewart.studies.GainScaleRow).

    A gain scale at which an observer does not settle within the run (NaN convergence time) has no
    convergence time to draw and no steady error to speak of: it is marked on the axis ("does not
    settle") instead of plotted as if it were a value.

    Parameters
    ----------
    rows : list of stewart.studies.GainScaleRow
        One per gain scale (:func:`stewart.studies.gain_scale_rows`).

    Returns
    -------
    matplotlib.figure.Figure
        Not saved: :meth:`stewart.reproduction.results.Run.savefig` saves it.
    """
    L = np.array([r.L for r in rows])
    fig, axes = plt.subplots(1, 2, figsize=(8.5, 3.5), constrained_layout=True)
    series = [("2nd order (7)", "o", "C0", np.array([r.convergence_t_second for r in rows]),
               np.array([r.velocity_error_second for r in rows]), "velocity, 2nd order"),
              ("3rd order (14)", "s", "C1", np.array([r.convergence_t_third for r in rows]),
               np.array([r.identification_error_third for r in rows]), "identification, 3rd order")]
    for label, marker, colour, conv, err, err_label in series:
        ok = np.isfinite(conv)
        axes[0].plot(L[ok], conv[ok], marker + "-", color=colour, label=label)
        axes[1].plot(L[ok], err[ok], marker + "-", color=colour, label=err_label)
        if (~ok).any():
            for ax in axes:  # an open marker on the bottom edge: the L values where it never settles
                ax.plot(L[~ok], np.zeros((~ok).sum()), marker, mfc="none", color=colour, clip_on=False,
                        transform=ax.get_xaxis_transform(), label=f"{label.split(' (')[0]}: does not settle")
    axes[0].set_xscale("log")
    axes[1].set_xscale("log")
    axes[1].set_yscale("log")
    for ax in axes:
        _log_ticks(ax.xaxis, L)
    _log_ticks(axes[1].yaxis)
    axes[0].set_xlabel("L")
    axes[0].set_ylabel("convergence time (normalized)")
    axes[0].legend(fontsize=7)
    for r in rows:
        if r.theorem1_channels == 3:
            axes[1].axvline(r.L, color="k", ls=":", lw=0.8, label="Theorem 1 holds from here")
            break
    axes[1].set_xlabel("L")
    axes[1].set_ylabel("steady error over the window")
    axes[1].legend(fontsize=7)
    return fig


@_styled
def monte_carlo_outcomes(*summaries, labels=None):
    """Monte Carlo outcomes: identification error against |x1(0)|, success in colour, per summary.

    Parameters
    ----------
    *summaries : stewart.studies.MonteCarloSummary
        One panel each.
    labels : sequence of str, optional
        One title per summary.

    Returns
    -------
    matplotlib.figure.Figure
        Not saved: :meth:`stewart.reproduction.results.Run.savefig` saves it.
    """
    fig, axes = plt.subplots(1, len(summaries), figsize=(4.6 * len(summaries), 3.6), constrained_layout=True,
                             squeeze=False)
    for ax, summ, label in zip(axes[0], summaries, labels or [""] * len(summaries)):
        res = summ.ensemble
        ident = np.nanmax(res.metrics["third"].identification, axis=1)
        x1 = np.abs(res.x0[:, 0])
        ok = summ.success
        ax.semilogy(x1[ok], ident[ok], ".", ms=2, color="C0", alpha=0.5, label=f"succeeds ({ok.sum()})")
        ax.semilogy(x1[~ok], ident[~ok], "x", ms=4, color="C3", label=f"fails ({(~ok).sum()})")
        ax.set_xlabel("|x1(0)| (initial alpha deviation)")
        ax.set_ylabel("identification error of (17), window max")
        ax.set_title(f"{label}: {summ.n_success}/{summ.n} succeed", fontsize=8)
        ax.legend(fontsize=7)
    return fig


#: The explorer's legend entries of the paper's observers: (velocity error, perturbation estimate).
#: Any other observer of the run is drawn too, under its own name.
_EXPLORE_LABELS = {"second": ("2nd (7)", "filtered (12)"), "third": ("3rd (14)", "z_hat (17)")}


def _explore_series(traj):
    """Per panel, column by column: velocity errors, identification and velocities of channel j.

    One velocity error and one perturbation estimate per observer of the run (``traj.estimates``).
    """
    s = _every(traj, 1500)  # ~2 points per pixel of a panel: a redraw stays interactive
    t = traj.t[::s]
    est = traj.estimates.values()
    out = []
    for j in range(3):
        v = 2 * j + 1
        out.append([(t, np.abs(traj.x[::s, v] - e.xhat[::s, v]) + 1e-16) for e in est])
        out.append([(t, traj.g[::s, j])] + [(t, e.z[::s, j]) for e in est])
        out.append([(t, traj.x[::s, v]), (t, traj.estimates["third"].xhat[::s, v])])
    return out


def _explore_styles(names):
    """(label, format, scale) of each series of a panel row, for the observers ``names``."""
    labels = [_EXPLORE_LABELS.get(n, (n, f"z_hat {n}")) for n in names]
    return ([(lab[0], "-", "log") for lab in labels],
            [("g", "k--", "lin")] + [(lab[1], "-", "lin") for lab in labels],
            [("x", "-", "lin"), ("xhat (14)", "--", "lin")])


@_styled
def explore_figure(traj, fig=None):
    """Figs. 3-5 of one run in one figure (velocity errors, identification, velocities), for widgets.

    The first call on ``fig`` builds the nine panels; later calls only replace the lines' data and
    rescale, so a slider change redraws in a fraction of a second (a run with other observers than
    the last builds them anew). Every observer of the run is drawn: the paper's two and each one
    added (``traj.estimates``). Never writes a file.

    Parameters
    ----------
    traj : Trajectory
        The explorer's run.
    fig : matplotlib Figure, optional
        The figure to update in place.

    Returns
    -------
    matplotlib.figure.Figure
        Not saved: :meth:`stewart.reproduction.results.Run.savefig` saves it.
    """
    if fig is None:
        fig = plt.figure(figsize=(10, 7))
    series = _explore_series(traj)
    lines = getattr(fig, "_stewart_lines", None)
    names = tuple(traj.estimates)
    if lines is None or getattr(fig, "_stewart_observers", None) != names:
        fig.clf()
        axes = fig.subplots(3, 3, sharex=True)
        lines = []
        styles = _explore_styles(names)
        for j in range(3):
            for row in range(3):
                ax = axes[row, j]
                panel = []
                for (t, y), (label, style, scale) in zip(series[3 * j + row], styles[row]):
                    (ln,) = (ax.semilogy if scale == "log" else ax.plot)(t, y, style, lw=0.8, label=label)
                    panel.append(ln)
                lines.append((ax, panel))
            # a fixed title height spares a redraw the search for overlapping tick labels
            axes[0, j].set_title(f"|velocity error| {CHANNELS[j]}", fontsize=8, y=1.0)
            axes[1, j].set_title(f"identification g{j + 1}", fontsize=8, y=1.0)
            axes[2, j].set_xlabel("normalized time tau")
        for row in range(3):
            axes[row, 0].legend(fontsize=7)
        for ax in axes[0]:
            # plain "1e-05" labels: mathtext would be parsed anew for every new decade, at every redraw
            ax.yaxis.set_major_formatter(matplotlib.ticker.LogFormatter(labelOnlyBase=True))
        fig.set_layout_engine("constrained")
        fig._stewart_lines, fig._stewart_observers = lines, names
        return fig
    for (ax, panel), data in zip(lines, series):
        for ln, (t, y) in zip(panel, data):
            ln.set_data(t, y)
        ax.relim()
        ax.autoscale_view()
    return fig


@_styled
def nonlinear_validity(points):
    """Gap between nonlinear and linear plants, identification error and final deviation vs the scale.

    Parameters
    ----------
    points : list of stewart.studies.NonlinearPoint
        One per scale of the initial deviation (:func:`stewart.studies.nonlinear_point`).

    Returns
    -------
    matplotlib.figure.Figure
        Not saved: :meth:`stewart.reproduction.results.Run.savefig` saves it.
    """
    ok = [p for p in points if not p.diverged]
    s = np.array([p.scale for p in ok])
    fig, ax = plt.subplots(figsize=(6.0, 3.8), constrained_layout=True)
    ax.loglog(s, [p.gap for p in ok], "o-", label="max |x_nonlinear - x_linear|")
    ax.loglog(s, [p.identification_third for p in ok], "s-", label="identification error (17)")
    ax.loglog(s, [p.final_deviation for p in ok], "^-", label="final deviation |x(T)|")
    if len(s) >= 2:
        ax.loglog(s, ok[0].gap * (s / s[0]) ** 2, "k:", lw=0.8, label="scale^2")
    for p in points:
        if p.diverged:
            ax.axvline(p.scale, color="C3", ls="--", lw=0.8)
            ax.text(p.scale, ax.get_ylim()[1], " diverges", color="C3", fontsize=7, va="top")
            break
    ax.set_xlabel("initial deviation (multiple of Section VI's x0)")
    ax.legend(fontsize=7)
    return fig


@_styled
def margin_slices(slices, titles, radii, points=None, mu=None):
    """Stabilization margins on planes of initial conditions, side by side (stewart.falsify.Slice).

    Each panel: the peak margin of the surviving runs in colour, on the scale of their own range
    (so that its descent toward the failing set shows), the failing runs (margin < 0: divergence by
    2T) in solid grey, the failing boundary (margin 0) as a black line, the failure radius along
    ``d1`` as a cross and the ``points`` (e.g. the paper's x0) projected on the plane.

    Parameters
    ----------
    slices : sequence of stewart.falsify.Slice
        The planes.
    titles : sequence of str
        One per panel.
    radii : sequence of float
        Failure radius along each slice's ``d1`` (inf: none).
    points : dict of str -> array_like (6,), optional
        Points on the planes, labelled.
    mu : float, optional
        The ball's radius, drawn dashed (the plane cuts the ball in a disc of that radius).

    Returns
    -------
    matplotlib.figure.Figure
        Not saved: :meth:`stewart.reproduction.results.Run.savefig` saves it.
    """
    fig, axes = plt.subplots(1, len(slices), figsize=(4.4 * len(slices) + 0.8, 3.9), constrained_layout=True,
                             squeeze=False)
    alive = np.concatenate([sl.margin[sl.margin >= 0] for sl in slices])
    lo, hi = (float(alive.min()), float(alive.max())) if alive.size else (0.0, 1.0)
    im = None
    for ax, sl, title, r in zip(axes[0], slices, titles, radii):
        im = ax.pcolormesh(sl.a, sl.b, np.ma.masked_less(sl.margin, 0.0), cmap="viridis", vmin=lo, vmax=max(hi, lo + 1e-9),
                           shading="nearest")
        if (sl.margin < 0).any():
            ax.pcolormesh(sl.a, sl.b, np.ma.masked_greater_equal(sl.margin, 0.0), cmap=matplotlib.colors.ListedColormap(
                ["0.55"]), shading="nearest")
        if (sl.margin < 0).any() and (sl.margin >= 0).any():
            ax.contour(sl.a, sl.b, sl.margin, levels=[0.0], colors="k", linewidths=1.0)
        for k, (label, x) in enumerate((points or {}).items()):
            x = np.asarray(x, dtype=float)
            ax.plot(x @ sl.d1, x @ sl.d2, "*", ms=10, color="k", mfc="w", label=label)
        if mu is not None:
            t = np.linspace(0.0, 2.0 * np.pi, 200)
            ax.plot(mu * np.cos(t), mu * np.sin(t), "--", color="k", lw=0.8, label=f"|x0| = {mu:g}")
        if np.isfinite(r):
            ax.plot([r], [0.0], "P", ms=9, color="C3", mec="k", label=f"failure radius {r:.4f}")
        ax.set_aspect("equal")
        ax.set_xlabel("a: along the worst direction d1")
        ax.set_ylabel("b: along d2 (in the plane of x0)")
        ax.set_title(title, fontsize=8)
        ax.legend(fontsize=7, loc="lower left")
    fig.colorbar(im, ax=axes[0].tolist(), label="peak margin of the surviving runs (grey: diverges by 2T)")
    return fig


@_styled
def margin_profiles(profiles, labels, radii):
    """Both stabilization margins along rays of initial conditions (stewart.falsify.Profile).

    The peak margin (solid) against the final-state margin (dashed), each ray's failure radius as a
    dotted vertical line: the peak margin descends toward failure where the final one is flat.

    Parameters
    ----------
    profiles : sequence of stewart.falsify.Profile
        One ray each.
    labels : sequence of str
        One per ray.
    radii : sequence of float
        The failure radius along each ray.

    Returns
    -------
    matplotlib.figure.Figure
        Not saved: :meth:`stewart.reproduction.results.Run.savefig` saves it.
    """
    fig, ax = plt.subplots(figsize=(7.0, 3.8), constrained_layout=True)
    for k, (pr, label, r) in enumerate(zip(profiles, labels, radii)):
        ax.plot(pr.radii, pr.margin, "-", color=f"C{k}", label=f"{label}: peak margin")
        ax.plot(pr.radii, pr.margin_final, "--", color=f"C{k}", label=f"{label}: final-state margin")
        if np.isfinite(r):
            ax.axvline(r, ls=":", color=f"C{k}", lw=1.0)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel("|x0| along the direction of the smallest failure radius")
    ax.set_ylabel("stabilization margin (< 0: diverges by 2T)")
    ax.legend(fontsize=7, loc="center left")
    return fig


@_styled
def wind_rate_bound(omegas, margins_by_omega, w0, assumption=None):
    """The worst identification margin over V against the winds' largest frequency.

    Parameters
    ----------
    omegas : sequence of float
        ``omega_max`` of each search.
    margins_by_omega : sequence of float
        The worst margin each search found (< 0: a counterexample).
    w0 : float
        V's bound on |w|; a wind of frequencies up to omega_max has |dw/dtau| <= w0 omega_max.
    assumption : float, optional
        The rate the observer's assumption |dg/dtau| <= L allows, drawn as a vertical line.

    Returns
    -------
    matplotlib.figure.Figure
        Not saved: :meth:`stewart.reproduction.results.Run.savefig` saves it.
    """
    om = np.asarray(omegas, dtype=float)
    m = np.asarray(margins_by_omega, dtype=float)
    fig, ax = plt.subplots(figsize=(5.6, 3.6), constrained_layout=True)
    ax.plot(w0 * om, m, "o-", color="C0", label="worst margin found in V")
    ax.plot(w0 * om[m < 0], m[m < 0], "x", ms=8, color="C3", label="counterexample")
    ax.axhline(0.0, color="k", lw=0.8)
    if assumption is not None:
        ax.axvline(assumption, color="C2", ls=":", label=f"|dg2/dtau| <= L needs |dw_y/dtau| <= {assumption:.2f}")
    ax.set_xlabel("bound on |dw/dtau| of the searched winds (w0 x omega_max)")
    ax.set_ylabel("identification margin log10(1e-2 / error)")
    ax.legend(fontsize=7)
    return fig


@_styled
def high_gain_matching(matching, t_max=None):
    """The high-gain observer's convergence time against eps, where Brent's method evaluated it.

    Parameters
    ----------
    matching : stewart.comparison.Matching
        The matched eps (:func:`stewart.comparison.match_eps`).
    t_max : float, optional
        Where a run that never converged is drawn (default: twice the largest finite time).

    Returns
    -------
    matplotlib.figure.Figure
        Not saved: :meth:`stewart.reproduction.results.Run.savefig` saves it.
    """
    eps, t = (np.array(v, dtype=float) for v in zip(*sorted(matching.tried)))
    finite = np.isfinite(t) & (t < 1e3)
    t_max = t_max or 2.0 * float(t[finite].max())
    fig, ax = plt.subplots(figsize=(5.5, 3.6), constrained_layout=True)
    ax.semilogx(eps[finite], t[finite], "o-", label="extended high-gain: slowest channel")
    if not finite.all():
        ax.semilogx(eps[~finite], np.full((~finite).sum(), t_max), "x", color="C0", label="never within tol")
    ax.axhline(matching.t_third, color="C1", ls="--", label=f"third-order (14), L3 = {matching.L3:g}")
    ax.axvline(matching.eps, color="k", ls=":", lw=0.8, label=f"root: eps = {matching.eps:.4f}")
    ax.set_xlabel("eps of the high-gain observer (normalized time)")
    ax.set_ylabel("convergence time tau")
    ax.legend(fontsize=7)
    return fig


@_styled
def high_gain_transient(traj, name="hg", channel=1, t_max=2.0):
    """One channel's perturbation estimates and velocity errors of (14) and the high-gain observer.

    Parameters
    ----------
    traj : Trajectory
        A run with both observers (``traj.estimates``).
    name : str
        The high-gain observer's name in ``traj.estimates``.
    channel : int
        0, 1 or 2.
    t_max : float
        Horizon shown.

    Returns
    -------
    matplotlib.figure.Figure
        Not saved: :meth:`stewart.reproduction.results.Run.savefig` saves it.
    """
    m = traj.t <= t_max
    t, j = traj.t[m], channel
    fig, axes = plt.subplots(1, 2, figsize=(9.5, 3.6), constrained_layout=True)
    axes[0].plot(t, traj.g[m, j], "k--", lw=0.9, label=f"true g{j + 1}")
    for key, color, label in (("third", "C1", "third-order (14)"), (name, "C0", "extended high-gain")):
        est = traj.estimates[key]
        axes[0].plot(t, est.z[m, j], color=color, label=label)
        axes[1].semilogy(t, np.abs(traj.x[m, 2 * j + 1] - est.xhat[m, 2 * j + 1]) + 1e-16, color=color, label=label)
    axes[0].set_ylabel(f"perturbation estimate z{j + 1}")
    axes[1].set_ylabel(f"|velocity error| x{2 * j + 2}")
    for ax in axes:
        ax.set_xlabel("normalized time tau")
        ax.legend(fontsize=7)
    return fig


@_styled
def high_gain_noise(points_eps, points_noise, slopes):
    """Steady error floors under noise: against eps at one amplitude, and against the amplitude at one eps.

    Parameters
    ----------
    points_eps : list of stewart.comparison.PairPoint
        One noise amplitude, the high-gain observer's eps varied.
    points_noise : list of stewart.comparison.PairPoint
        One eps, the amplitude varied.
    slopes : dict
        Fitted slopes for the legend, keys ``"<quantity>_<observer>_<eps|noise>"``, quantity
        identification or velocity, observer third or hg (missing keys: not fitted).

    Returns
    -------
    matplotlib.figure.Figure
        Not saved: :meth:`stewart.reproduction.results.Run.savefig` saves it.
    """
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.9), constrained_layout=True)
    eps = np.array([p.eps for p in points_eps])
    noise = np.array([p.noise for p in points_noise])
    for k, q in enumerate(("identification", "velocity")):
        s = slopes.get(f"{q}_hg_eps")
        e = np.array([getattr(p, f"{q}_hg") for p in points_eps])
        axes[0].loglog(eps, e, "o-", color=f"C{2 * k}",
                       label=f"high-gain {q}" + (f", slope {s:.2f}" if s is not None else ""))
        axes[0].axhline(getattr(points_eps[0], f"{q}_third"), color=f"C{2 * k}", ls="--", lw=0.8,
                        label=f"third-order (14) {q}")
        for obs, marker, ls in (("third", "s", "--"), ("hg", "o", "-")):
            s = slopes.get(f"{q}_{obs}_noise")
            e = np.array([getattr(p, f"{q}_{obs}") for p in points_noise])
            axes[1].loglog(noise, e, marker=marker, ls=ls, color=f"C{2 * k}",
                           label=f"{'third-order' if obs == 'third' else 'high-gain'} {q}"
                                 + (f", slope {s:.2f}" if s is not None else ""))
    _log_ticks(axes[0].xaxis, eps)  # at the eps run: matplotlib would label 2, 3, 4, 6 x 10^-2 side by side
    axes[0].set_xlabel("eps of the high-gain observer")
    axes[0].set_title(f"noise amplitude {points_eps[0].noise:g}")
    axes[1].set_xlabel("noise amplitude on y")
    axes[1].set_title(f"eps = {points_noise[0].eps:.4f}, L3 = {points_noise[0].L3:g}")
    for ax in axes:
        ax.set_ylabel("steady error (max over window)")
        ax.legend(fontsize=6.5)
    return fig


@_styled
def high_gain_closed_loop(rows, labels=None):
    """The platform's largest position |x_(2j-1)| over time, compensated by each observer.

    Parameters
    ----------
    rows : list of stewart.comparison.ClosedLoopRow
        The loops fed by each observer (:func:`stewart.comparison.closed_loop_rows`).
    labels : list of str, optional
        One per row (default: the feedback's name and the noise).

    Returns
    -------
    matplotlib.figure.Figure
        Not saved: :meth:`stewart.reproduction.results.Run.savefig` saves it.
    """
    fig, ax = plt.subplots(figsize=(6.5, 3.6), constrained_layout=True)
    feedbacks = list(dict.fromkeys(row.feedback for row in rows))
    noises = sorted({row.noise for row in rows})
    for k, row in enumerate(rows):
        tr = row.trajectory
        s = _every(tr, 5000)
        label = labels[k] if labels else f"feedback {row.feedback}, noise {row.noise:g}"
        # colour by observer, line style by noise: equal curves (the linear loop barely sees a small noise) stay visible
        ax.semilogy(tr.t[::s], np.abs(tr.x[::s, 0::2]).max(axis=1) + 1e-16, color=f"C{feedbacks.index(row.feedback)}",
                    ls=("-", "--", ":", "-.")[noises.index(row.noise) % 4], lw=1.0, label=label)
    ax.set_xlabel("normalized time tau")
    ax.set_ylabel("max_j |x_(2j-1)|")
    ax.legend(fontsize=7)
    return fig


@_styled
def platform_frames(traj, instants, params=None, title=None):
    """The platform, its legs and its top, in 3-D at a few instants of a run (the base above, z down).

    Parameters
    ----------
    traj : Trajectory
        A run (its normalized states ``x`` at ``t``).
    instants : sequence of float
        Normalized times to draw (the nearest recorded sample of each).
    params : PlatformParameters, optional
        Section VI's platform by default.
    title : str, optional
        The figure's title.

    Returns
    -------
    matplotlib.figure.Figure
        Not saved: :meth:`stewart.reproduction.results.Run.savefig` saves it.
    """
    A = kinematics.anchors(params)
    fig = plt.figure(figsize=(2.6 * len(instants), 3.2), constrained_layout=True)
    for n, t in enumerate(instants):
        k = int(np.argmin(np.abs(traj.t - t)))
        x = traj.x[k]
        ax = fig.add_subplot(1, len(instants), n + 1, projection="3d")
        if np.all(np.isfinite(x)):
            B = kinematics.vertices(kinematics.state_pose(x, params), params)
            top = np.vstack([B, B[:1]])
            ax.plot(top[:, 0], top[:, 1], -top[:, 2], color="C1", lw=2)
            ax.plot_trisurf(B[:, 0], B[:, 1], -B[:, 2], color="C1", alpha=0.35)
            for a, b in zip(A, B):
                ax.plot([a[0], b[0]], [a[1], b[1]], [-a[2], -b[2]], color="0.35", lw=1.5)
        base = np.vstack([A, A[:1]])
        ax.plot(base[:, 0], base[:, 1], -base[:, 2], color="C0", lw=2)
        r = float(np.max(np.abs(A)))
        ax.set(xlim=(-r, r), ylim=(-r, r), zlim=(-1.6 * r, 0.2 * r), xticks=[], yticks=[], zticks=[])
        ax.set_title(f"t = {traj.t[k]:.3g}\nalpha {np.degrees(x[0]):.0f}, beta {np.degrees(x[2]):.0f} deg", fontsize=8)
        ax.view_init(elev=18, azim=-60)
    if title:
        fig.suptitle(title, fontsize=9)
    return fig


@_styled
def plants_side_by_side(ours, theirs, labels=("project's plant", "MuJoCo"), t_part=None):
    """alpha, beta and the height over time in two plants from the same initial state.

    Parameters
    ----------
    ours, theirs : Trajectory
        The two runs, recorded at the same times.
    labels : (str, str)
        Their names.
    t_part : float, optional
        Where they part (a vertical line).

    Returns
    -------
    matplotlib.figure.Figure
        Not saved: :meth:`stewart.reproduction.results.Run.savefig` saves it.
    """
    fig, axes = plt.subplots(3, 1, figsize=(6.4, 5.6), sharex=True, constrained_layout=True)
    for ax, i, name in zip(axes, (0, 2, 4), ("alpha [rad]", "beta [rad]", "(h - h0)/h0")):
        ax.plot(ours.t, ours.x[:, i], color="C0", lw=1.4, label=labels[0])
        ax.plot(theirs.t, theirs.x[:, i], color="C3", lw=1.0, ls="--", label=labels[1])
        if t_part is not None and np.isfinite(t_part):
            ax.axvline(t_part, color="0.5", lw=0.8, ls=":")
        ax.set_ylabel(name)
    axes[0].legend(fontsize=7)
    axes[-1].set_xlabel("normalized time tau")
    return fig
