"""Tests of sspe.viz.style: the book's settings and the displayed size of a figure's text."""

import matplotlib

matplotlib.use("Agg")

import matplotlib as mpl  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402

from sspe.viz import style  # noqa: E402


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


def _filled(width_in: float):
    """A figure whose one Axes covers it exactly (no ticks), with a 9 pt text in the middle; made
    outside pyplot, so that the book-figure check of ``conftest.py`` leaves the too-wide ones alone."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, 2.0))
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_axis_off()
    ax.text(0.5, 0.5, "nine points", fontsize=9, ha="center", transform=ax.transAxes)
    return fig


def test_displayed_size_against_the_formula():
    pad = 2 * float(mpl.rcParams["savefig.pad_inches"])
    for width in (3.0, 6.8, 13.6):
        sizes = style.displayed_text_pt(_filled(width), dpi=100)
        k = min(1.0, style.COLUMN_PX / ((width + pad) * 100))  # the image is the figure plus its padding
        assert sizes == [(pytest.approx(9 * 100 * k / 96, rel=1e-6), "nine points")]
    assert style.displayed_text_pt(_filled(13.6), dpi=100)[0][0] < style.MIN_DISPLAY_PT  # twice too wide


def test_a_legend_outside_the_axes_shrinks_the_displayed_text():
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    def figure(outside: bool):  # the axes fill the column; a legend placed beyond them spills over
        fig = Figure(figsize=(style.WIDTH_IN, 3.0))
        FigureCanvasAgg(fig)
        ax = fig.add_axes((0.1, 0.15, 0.85, 0.75))
        ax.plot([0, 1], label="a line with a long label")
        if outside:
            ax.legend(loc="center left", bbox_to_anchor=(1.02, 0.5), fontsize=9)
        else:
            ax.legend(fontsize=9)
        return fig

    inside, outside = (style.displayed_text_pt(figure(o))[0][0] for o in (False, True))
    assert inside >= style.MIN_DISPLAY_PT > outside  # the saved image is wider than the column


def test_panels_fill_the_column_and_reject_bad_input():
    fig, axes = style.panels(3, cols=2, height=2.0)
    assert len(axes) == 3 and len(fig.axes) == 3
    assert fig.get_figwidth() == pytest.approx(style.WIDTH_IN) and fig.get_figheight() == pytest.approx(4.0)
    for bad in ({"n": 0}, {"n": 2, "cols": 0}, {"n": 1.5}):
        with pytest.raises(ValueError, match="positive integers"):
            style.panels(**bad)
    with pytest.raises(ValueError, match="height"):
        style.panels(2, height=0)


def test_use_and_context_apply_the_settings():
    with style.context():
        assert mpl.rcParams["figure.figsize"] == [style.WIDTH_IN, 4.2]
        assert mpl.rcParams["axes.prop_cycle"].by_key()["color"] == list(style.PALETTE)
    with pytest.raises(ValueError, match="Figure"):
        style.displayed_text_pt("not a figure")
    with pytest.raises(ValueError, match="column_px"):
        style.displayed_text_pt(_filled(3.0), column_px=0)
