"""The Calibration page through AppTest: it calibrates, and shows the figures it promises."""

from tests.test_app import metrics, opened, plotly_figures


def test_calibration_page_shows_reprojection_flatness_and_residual_maps():
    at = opened("calibration")
    shown = metrics(at)
    assert float(shown["Reprojection error"].split()[0]) < 0.2
    before = float(shown["Flatness before"].split()[0])
    after = float(shown["Flatness after"].split()[0])
    assert after * 5 <= before
    figures = plotly_figures(at)
    assert sum(f["data"][0]["type"] == "heatmap" for f in figures) == 3  # plate x 2, fit
    assert any(f["data"][0]["type"] == "bar" for f in figures)  # the ripple spectrum
    assert len(at.table) == 1
