"""The explore notebook's redraw, headless: it draws what the engine computed, fast enough to be live."""
import matplotlib

matplotlib.use("agg")

import numpy as np  # noqa: E402

from stewart import plotting, studies  # noqa: E402


def test_redraw_plots_the_trajectory():
    tr = studies.explore_run(T=3.0, dt=2e-4, scheme="implicit", wind_scale=0.5, noise_eps=1e-6)
    fig = plotting.explore_figure(tr)
    assert len(fig.axes) == 9
    # the bottom-left panel holds x2 as computed by the engine (decimated)
    line = fig.axes[6].get_lines()[0]
    s = max(1, tr.t.size // 1500)
    np.testing.assert_array_equal(line.get_ydata(), tr.x[::s, 1])
    # reusing the figure does not pile up axes, and the lines show the new run
    tr2 = studies.explore_run(T=3.0, dt=2e-4, compensate=False)
    plotting.explore_figure(tr2, fig)
    assert len(fig.axes) == 9
    np.testing.assert_array_equal(line.get_ydata(), tr2.x[::s, 1])


def test_knobs_reach_the_simulation():
    a = studies.explore_run(T=2.0, dt=2e-4, wind_scale=0.0)
    assert np.all(a.g == 0)
    b = studies.explore_run(T=2.0, dt=2e-4, wind_scale=2.0)
    c = studies.explore_run(T=2.0, dt=2e-4, wind_scale=1.0)
    assert np.abs(b.g).max() > 1.5 * np.abs(c.g).max()


def _explorer(**kw):
    from stewart.explorer import Explorer

    args = dict(L=1.0, dt=4e-4, scheme="euler", wind_scale=1.0, noise_eps=0.0, compensate=True, T=10.0)
    args.update(kw)
    return Explorer(**args)


def test_a_control_change_replaces_the_picture_in_place():
    ex = _explorer()
    before, line = ex.image.value, ex.figure.axes[6].get_lines()[0]
    ex.controls["L"].value = 3.16
    assert ex.image.value != before and ex.image.value[:4] == b"\x89PNG"
    tr = studies.explore_run(L=3.16, dt=4e-4, T=10.0)
    s = max(1, tr.t.size // 1500)
    np.testing.assert_array_equal(line.get_ydata(), tr.x[::s, 1])
    assert len(ex.figure.axes) == 9 and not any(c.disabled for c in ex.controls.values())
    ex.controls["scheme"].value = "implicit"
    assert "scheme=implicit" in ex.status.value


def test_a_diverging_setting_shows_a_message_not_a_traceback():
    ex = _explorer()
    good = ex.image.value
    ex.controls["wind_scale"].value = 10.0  # ten times Section VI's wind: the loop diverges
    assert ex.image.layout.display == "none" and ex.message.layout.display is None
    assert "No figure for this setting: simulation diverged at t =" in ex.message.value
    assert not any(c.disabled for c in ex.controls.values())
    ex.controls["wind_scale"].value = 1.0
    assert ex.message.layout.display == "none" and ex.image.layout.display is None
    assert ex.image.value[:4] == b"\x89PNG" and len(ex.image.value) > 0.5 * len(good)


def test_the_leftmost_noise_is_none_and_bad_starts_are_refused():
    import pytest

    ex = _explorer(noise_eps=0.0)
    assert ex.values()["noise_eps"] == 0.0
    ex.controls["noise_eps"].value = 1e-6
    assert ex.values()["noise_eps"] == pytest.approx(1e-6)
    with pytest.raises(ValueError, match="dt must be one of"):
        _explorer(dt=3e-4)
    with pytest.raises(ValueError, match=r"noise_eps must be 0 or in \[1e-09, 0.01\]"):
        _explorer(noise_eps=0.5)


def test_an_added_observer_is_drawn_beside_the_paper_two():
    """The explorer draws every observer of the run: with ehgo_eps > 0 a third velocity error and z."""
    tr = studies.explore_run(T=3.0, dt=2e-4, ehgo_eps=0.075)
    assert list(tr.estimates) == ["second", "third", "ehgo"]
    fig = plotting.explore_figure(tr)
    s = max(1, tr.t.size // 1500)
    for j in range(3):
        err, ident = fig.axes[j].get_lines(), fig.axes[3 + j].get_lines()
        assert [ln.get_label() for ln in err] == ["2nd (7)", "3rd (14)", "ehgo"]
        assert [ln.get_label() for ln in ident] == ["g", "filtered (12)", "z_hat (17)", "z_hat ehgo"]
        v = 2 * j + 1
        np.testing.assert_array_equal(err[2].get_ydata(), np.abs(tr.x[::s, v] - tr.estimates["ehgo"].xhat[::s, v]) + 1e-16)
        np.testing.assert_array_equal(ident[3].get_ydata(), tr.estimates["ehgo"].z[::s, j])
    # the same figure back to the paper's two: built anew, nine panels, no stale third line
    plotting.explore_figure(studies.explore_run(T=3.0, dt=2e-4), fig)
    assert len(fig.axes) == 9 and len(fig.axes[0].get_lines()) == 2


def test_the_high_gain_slider_reaches_the_run_and_none_is_off():
    import pytest

    ex = _explorer(T=4.0)
    assert ex.values()["ehgo_eps"] == 0.0 and len(ex.figure.axes[0].get_lines()) == 2
    ex.controls["ehgo_eps"].value = 0.1
    assert ex.values()["ehgo_eps"] == pytest.approx(0.1)
    assert len(ex.figure.axes[0].get_lines()) == 3 and "ehgo_eps=0.1" in ex.status.value
    with pytest.raises(ValueError, match=r"ehgo_eps must be 0 or in \[0.00316, 0.316\]"):
        _explorer(ehgo_eps=1.0)
