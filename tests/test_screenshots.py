"""Screenshot smoke tests: the real server in headless Chromium, the 3D canvas not blank."""

import pytest

from tests.browser import SHOTS, app_server, browser_page, image_spread, wait_until_idle


@pytest.fixture(scope="module")
def page():
    with app_server() as url, browser_page() as page:
        page.goto(url)
        wait_until_idle(page)
        yield page


def test_part_page_draws_the_part_in_3d(page):
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOTS / "part.png"), full_page=True)
    assert page.get_by_text("Part M and task constraints TC").is_visible()
    assert page.locator("[data-testid='stException']").count() == 0
    canvas = page.locator(".js-plotly-plot .gl-container canvas").first
    canvas.wait_for(timeout=30_000)
    shot = canvas.screenshot(path=str(SHOTS / "part_3d.png"))
    # a drawn, shaded mesh has many grey levels; a blank WebGL canvas has one
    assert image_spread(shot) > 5.0


def test_part_page_lists_the_repairs(page):
    assert page.get_by_text("duplicate vertices merged").first.is_visible()
    assert page.get_by_text("Focus limits f_d").is_visible()


def test_plan_page_draws_viewpoints_and_convergence_after_a_step(page):
    page.get_by_role("link", name="Feedback loop").click()
    wait_until_idle(page)
    page.get_by_role("button", name="Plan V0 (f0)").click()
    wait_until_idle(page)
    page.get_by_role("button", name="Step one iteration").click()
    page.wait_for_selector("[data-testid='stDataFrame']", timeout=120_000)
    wait_until_idle(page)
    page.screenshot(path=str(SHOTS / "plan.png"), full_page=True)
    assert page.locator("[data-testid='stException']").count() == 0
    canvas = page.locator(".js-plotly-plot .gl-container canvas").first
    canvas.wait_for(timeout=30_000)
    assert image_spread(canvas.screenshot(path=str(SHOTS / "plan_3d.png"))) > 5.0
    assert page.locator("[data-testid='stDataFrame']").count() == 1


def test_sweep_page_shows_the_grid_and_after_a_run_the_pareto_plot(page):
    page.get_by_role("link", name="Sweep").click()
    wait_until_idle(page)
    assert page.get_by_text("Parameter sweep: one plan per point, on Dask").is_visible()
    page.screenshot(path=str(SHOTS / "sweep.png"), full_page=True)
    values = page.get_by_role("textbox", name="Values 2")
    values.fill("1")
    values.press("Enter")
    wait_until_idle(page)
    page.get_by_role("button", name="Run 2 plan(s) on 2 worker(s)").click()
    page.wait_for_selector("[data-testid='stDownloadButton']", timeout=240_000)
    wait_until_idle(page)
    page.screenshot(path=str(SHOTS / "sweep_run.png"), full_page=True)
    assert page.locator("[data-testid='stException']").count() == 0
    plot = page.locator(".js-plotly-plot").first
    assert image_spread(plot.screenshot(path=str(SHOTS / "sweep_plot.png"))) > 5.0
    assert page.locator(".js-plotly-plot .scatterlayer .point").count() == 2
