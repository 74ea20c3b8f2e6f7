"""The studies' figures (needle_gym.studies.figures): what each axes draws (the lines' data, styles and labels)
checked against the arrays it was given, and the PNG each writes."""

import numpy as np
import pytest

from needle_gym.studies import figures


@pytest.fixture
def drawn(monkeypatch):
    """The figures a call hands to ``save_png`` (kept open, not written)."""
    out = []

    def keep(fig, path):
        out.append(fig)
        return path

    monkeypatch.setattr(figures, "save_png", keep)
    yield out
    for fig in out:
        figures.pyplot().close(fig)


def _data(rng, runs=3, steps=5):
    t = np.arange(steps) * 0.5
    truth = rng.normal(size=(runs, steps))
    return t, truth, truth + rng.normal(scale=0.1, size=(runs, steps))


def test_estimate_figure_draws_one_run_and_the_rms_error_over_runs(drawn):
    rng = np.random.default_rng(0)
    t, truth_a, est_a = _data(rng)
    _, truth_b, est_b = _data(rng)
    figures.estimate_figure("unused.png", t, {"A": (est_a, truth_a), "B": (est_b, truth_b)}, "T", run=1)
    (fig,) = drawn
    left, right = fig.axes  # two panels side by side, no more
    assert right.get_position().x0 > left.get_position().x1
    np.testing.assert_array_equal(left.lines[1].get_ydata(), est_a[1])  # run 1, not run 0
    np.testing.assert_array_equal(left.lines[3].get_ydata(), est_b[1])
    assert [ln.get_label() for ln in right.lines] == ["A", "B"]
    for ln, (est, truth) in zip(right.lines, [(est_a, truth_a), (est_b, truth_b)]):
        rms = np.array([np.sqrt(np.mean([(est[r, k] - truth[r, k]) ** 2 for r in range(3)])) for k in range(5)])
        np.testing.assert_allclose(ln.get_ydata(), rms, rtol=1e-12)
        np.testing.assert_array_equal(ln.get_xdata(), t)
    # every curve of the figure drawn at one weight: none stands out
    assert len({ln.get_linewidth() for ax in fig.axes for ln in ax.lines}) == 1


def test_states_figure_draws_truth_and_estimate_of_each_state_in_display_units(drawn):
    rng = np.random.default_rng(1)
    t = np.arange(4) * 0.5
    truth3, est3 = rng.normal(size=(2, 4, 3)), rng.normal(size=(2, 4, 3))
    figures.states_figure("unused.png", t, truth3, est3, "S")
    (fig,) = drawn
    assert len(fig.axes) == 3
    to_deg = 180.0 / np.pi
    for i, (ax, unit) in enumerate(zip(fig.axes, [1.0, to_deg, to_deg])):
        true_line, est_line = ax.lines
        assert (true_line.get_label(), est_line.get_label()) == ("true", "estimate")
        assert est_line.get_linewidth() < true_line.get_linewidth()  # the dashed estimate drawn over the truth
        np.testing.assert_allclose(true_line.get_ydata(), truth3[0, :, i] * unit, rtol=1e-12)  # run 0 by default
        np.testing.assert_allclose(est_line.get_ydata(), est3[0, :, i] * unit, rtol=1e-12)
        assert ax.get_xlabel() == "t (s)"
        assert ax.get_ylabel() == ["x (mm)", "beta (deg)", "gamma (deg)"][i]


def test_error_figure_draws_one_run_and_the_mean_absolute_error(drawn):
    rng = np.random.default_rng(2)
    t = np.arange(6) * 0.5
    errors = {"UKF": rng.normal(size=(3, 6)), "AUKF": rng.normal(size=(3, 6))}
    figures.error_figure("unused.png", t, errors, "E", run=2)
    (fig,) = drawn
    one, mean = fig.axes  # one row of two panels
    assert mean.get_position().x0 > one.get_position().x1
    for k, (name, e) in enumerate(errors.items()):
        np.testing.assert_array_equal(one.lines[k].get_ydata(), e[2])
        np.testing.assert_allclose(mean.lines[k].get_ydata(), np.abs(e).sum(axis=0) / 3, rtol=1e-12)
        assert one.lines[k].get_label() == mean.lines[k].get_label() == name


def _page_wide_two_panels(fig):
    """At most a page wide at the 110 dpi of the PNG (the docs show it at its size), two panels side by side."""
    w, h = fig.get_size_inches() * 110
    assert 800 <= w <= 1400 and 1.8 < w / h < 4.5


def test_the_two_panel_figures_are_a_page_wide(drawn):
    rng = np.random.default_rng(3)
    t, truth, est = _data(rng)
    figures.estimate_figure("unused.png", t, {"A": (est, truth)}, "T")
    figures.error_figure("unused.png", t, {"A": est - truth}, "T")
    for fig in drawn:
        _page_wide_two_panels(fig)


def test_a_figure_is_written_as_a_png_of_its_size(tmp_path):
    """The PNG is really written: its bytes decode, and at 110 dpi it is about as wide as the figure."""
    import matplotlib.image

    rng = np.random.default_rng(3)
    t, truth, est = _data(rng)
    path = str(tmp_path / "f.png")
    figures.error_figure(path, t, {"A": est - truth}, "T")
    with open(path, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    h, w = matplotlib.image.imread(path).shape[:2]
    assert 800 <= w <= 1400 and 1.8 < w / h < 4.5  # 11 x 3.6 in at 110 dpi, trimmed to its content
