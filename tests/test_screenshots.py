"""Screenshot smoke tests: the real server in headless Chromium, every page opened straight
from its URL, the main clicks, no exception box, and no blank 3D canvas."""

import pytest
from playwright.sync_api import TimeoutError as PlaywrightTimeout

from tests.browser import (SHOTS, app_server, browser_page, full_page_shot, image_spread,
                           painted, wait_until_idle)

PAGES = {  # url path -> a text the page must show
    "": "Part M: the CAD model",
    "sensor": "One measurement Γ",
    "plan": "Feedback planning",
    "error-map": "Error map E",
    "calibration": "Sensor calibration",
    "how-it-works": "How it works",
    "sweep": "Parameter sweep",
}
DRAWN_3D = {"", "sensor", "plan", "error-map"}  # pages whose first view has 3D canvases


@pytest.fixture(scope="module")
def server():
    # the app started at 160 x 128: what is checked is the pages in the browser, not the
    # plans; a page 3,000 px tall holds the tallest (2,760 px), so no full-page shot resizes
    # it and has its figures laid out and drawn again
    with app_server(resolution="160x128") as url, browser_page(height=3000) as page:
        yield url, page


def canvases_drawn(page, name: str) -> list[float]:
    """The grey-level spread of every plotly WebGL canvas on the page (0 for a blank one),
    once plotly has made the first: on a busy machine it makes a 3D scene's canvases a
    moment after the plot is laid out."""
    try:
        page.wait_for_selector(".js-plotly-plot .gl-container canvas", timeout=60_000)
    except PlaywrightTimeout:
        return []  # no 3D drawn in a minute: the caller's check fails on it
    painted(page)
    canvases = page.locator(".js-plotly-plot .gl-container canvas")
    return [image_spread(canvases.nth(i).screenshot(path=str(SHOTS / f"{name}_3d_{i}.png")))
            for i in range(canvases.count())]


@pytest.mark.parametrize("path", list(PAGES))
def test_every_page_opened_by_its_url_shows_real_content(server, path):
    url, page = server
    SHOTS.mkdir(parents=True, exist_ok=True)
    name = path or "part"
    page.goto(f"{url}/{path}")
    wait_until_idle(page, timeout_ms=300_000)
    full_page_shot(page, SHOTS / f"{name}.png")
    assert page.locator("[data-testid='stException']").count() == 0
    assert page.get_by_text(PAGES[path]).first.is_visible()
    if path in DRAWN_3D:
        spreads = canvases_drawn(page, name)
        # a drawn, shaded mesh has many grey levels; a blank WebGL canvas has one
        assert spreads and min(spreads) > 5.0, spreads


def test_plan_page_plans_v0_and_steps_in_the_browser(server):
    url, page = server
    page.goto(f"{url}/plan")
    wait_until_idle(page, timeout_ms=300_000)
    page.get_by_role("button", name="Plan V0 (f0)").click()
    wait_until_idle(page)
    assert page.get_by_text("V0 is placed").first.is_visible()
    page.get_by_role("button", name="Next iteration").click()
    wait_until_idle(page, timeout_ms=300_000)
    full_page_shot(page, SHOTS / "plan_stepped.png")
    assert page.locator("[data-testid='stException']").count() == 0
    assert page.locator("[data-testid='stDataFrame']").count() == 2  # Table 1, viewpoints
    spreads = canvases_drawn(page, "plan_stepped")
    assert len(spreads) == 2 and min(spreads) > 5.0, spreads


def test_sweep_page_shows_the_grid_and_after_a_run_the_pareto_plot(server):
    url, page = server
    page.goto(f"{url}/sweep")
    wait_until_idle(page)
    assert page.get_by_text("Parameter sweep: one plan per point, on Dask").is_visible()
    full_page_shot(page, SHOTS / "sweep.png")
    values = page.get_by_role("textbox", name="Values 2")
    values.fill("1")
    values.press("Enter")
    wait_until_idle(page)
    page.get_by_role("button", name="Run 2 plan(s) on 2 worker(s)").click()
    page.wait_for_selector("[data-testid='stDownloadButton']", timeout=240_000)
    wait_until_idle(page)
    full_page_shot(page, SHOTS / "sweep_run.png")
    assert page.locator("[data-testid='stException']").count() == 0
    plot = page.locator(".js-plotly-plot").first
    assert image_spread(plot.screenshot(path=str(SHOTS / "sweep_plot.png"))) > 5.0
    assert page.locator(".js-plotly-plot .scatterlayer .point").count() == 2
