"""Saved figures are legible: no two tick labels of an axis overlap or touch, no non-finite value drawn as a point.

:meth:`stewart.reproduction.results.Run.savefig` refuses a figure that fails :func:`stewart.plotting.legibility_problems`,
so every figure of every notebook is checked whenever nbval or ``make reproduce`` runs it; these tests
show the check catches each defect, and that notebook 05's gain-scale figure (which had both) passes.
"""
import contextlib

import matplotlib

matplotlib.use("agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from stewart import paths, plotting  # noqa: E402
from stewart.reproduction import results
from stewart.studies import GainScaleRow  # noqa: E402


def _fig():
    return plotting.detached_figure((4.0, 3.0))


def test_minor_log_labels_that_collide_are_caught():
    fig = plotting.detached_figure((2.2, 2.0))  # a panel as narrow as notebook 05's was
    ax = fig.add_subplot()
    ax.semilogx([0.3, 0.95], [1.0, 2.0])  # under a decade: matplotlib labels 3, 4, 5, 6 x 10^-1 side by side
    ax.xaxis.set_minor_formatter(matplotlib.ticker.LogFormatterSciNotation(labelOnlyBase=False))
    found = plotting.legibility_problems(fig)
    assert any("x tick labels" in p and "overlap" in p for p in found), found


def test_a_nan_drawn_as_a_marker_is_caught_and_a_gap_in_a_line_is_not():
    fig = _fig()
    ax = fig.add_subplot()
    ax.plot([1, 2, 3], [1.0, np.nan, 2.0], "o-", label="conv")
    ax.plot([1, 2, 3], [1.0, np.nan, 2.0], "-", label="gap")
    found = plotting.legibility_problems(fig)
    assert found == ["axes 0: series 'conv' has 1 non-finite point(s)"]


def _rows(Ls, unsettled):
    return [GainScaleRow(L=L, convergence_t_second=np.nan if L in unsettled else 1 / L,
                         convergence_t_third=np.nan if L in unsettled else 2 / L,
                         velocity_error_second=1e-3 * L, identification_error_third=1e-6 * L**2,
                         theorem1_channels=3 if L >= 1 else 1, gdot_within_L=True) for L in Ls]


def test_the_gain_scale_figure_is_legible_and_marks_what_does_not_settle():
    with plotting.style():
        fig = plotting.gain_scale(_rows([0.25, 0.35, 0.5, 0.7, 1.0, 1.4, 2.0, 3.0, 4.0, 6.0], {0.25}))
        assert plotting.legibility_problems(fig) == []
    labels = [t.get_text() for t in fig.axes[0].legend_.get_texts()]
    assert "3rd order: does not settle" in labels
    drawn = [x for line in fig.axes[1].get_lines() if "does not settle" not in line.get_label()
             for x in line.get_xdata()]
    assert 0.25 not in drawn  # its window error is not plotted as if it were a steady value


def test_savefig_refuses_an_illegible_figure(tmp_path, monkeypatch):
    monkeypatch.setenv("STEWART_OUTPUT_DIR", str(tmp_path / "out"))
    run = results.start("01_observation", paths.notebook_defaults("01_observation"))
    fig = _fig()
    fig.add_subplot().plot([0, 1], [np.inf, 1.0], "x")
    with pytest.raises(plotting.IllegibleFigure, match="figure bad: .*non-finite"):
        run.savefig(fig, "bad")
    assert not list(run.staging.rglob("*.png"))


#: What plotting exports that is not a figure of a notebook.
_NOT_FIGURES = {"STYLE", "style", "detached_figure", "png_bytes", "legibility_problems", "IllegibleFigure"}


def test_every_figure_is_drawn_in_the_projects_style(monkeypatch):
    # a figure drawn outside STYLE depends on the user's matplotlibrc (the gain-scale figure was, once a
    # helper was inserted between it and its decorator); each figure function enters style() itself
    entered = []

    @contextlib.contextmanager
    def spy():
        entered.append(True)
        yield

    monkeypatch.setattr(plotting, "style", spy)
    figures = [n for n in plotting.__all__ if n not in _NOT_FIGURES]
    assert "gain_scale" in figures and "high_gain_noise" in figures
    unstyled = []
    for name in figures:
        entered.clear()
        try:
            getattr(plotting, name)()  # no arguments: the style is entered before the figure's own work
        except Exception:
            pass
        if not entered:
            unstyled.append(name)
    assert unstyled == []


def test_tick_labels_that_touch_are_caught_as_well_as_overlapping_ones():
    # the eps axis of notebook 08's noise figure had '3x10^-2' and '4x10^-2' 0-1 px apart: their boxes
    # did not intersect, and they read as one label
    fig = plotting.detached_figure((5.0, 2.0))
    ax = fig.add_subplot()
    ax.set_xlim(0.0, 1.0)
    ax.set_xticks([0.2], ["AAAA"])
    fig.canvas.draw()
    w, W, pt = ax.get_xticklabels()[0].get_window_extent().width, ax.get_window_extent().width, fig.dpi / 72

    def apart(px):  # two equal labels whose boxes are px apart (negative: overlapping)
        ax.set_xticks([0.2, 0.2 + (w + px) / W], ["AAAA", "AAAA"])
        return plotting.legibility_problems(fig)

    assert apart(2 * plotting.TICK_LABEL_GAP_PT * pt) == []
    for px in (1.0, -3.0):
        found = apart(px)
        assert len(found) == 1 and "overlap or touch" in found[0], (px, found)
