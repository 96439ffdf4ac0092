"""A real app server and headless Chromium, for the screenshot smoke tests."""

from __future__ import annotations

import contextlib
import io
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = "/usr/bin/chromium"
SHOTS = ROOT / "out" / "screenshots"
# WebGL on Mesa's llvmpipe through ANGLE (libgl1-mesa-dri, which `make test` installs): the
# same pictures as Chromium's own SwiftShader for about 40 % less CPU (RESULTS.md), drawn
# without multisampling (a third less GPU-process CPU on top of STILL; edges are aliased);
# the page composited by Chromium's software compositor rather than through GL on llvmpipe
# (WebGL stays on the GPU process): the screenshot file's Chromium a quarter less CPU
LAUNCH_ARGS = ["--no-sandbox", "--disable-background-networking", "--disable-component-update",
               "--disable-sync", "--no-first-run", "--use-angle=gl-egl",
               "--ignore-gpu-blocklist", "--enable-gpu", "--webgl-antialiasing-mode=none",
               "--webgl-msaa-sample-count=0", "--disable-gpu-compositing"]
# a browser that draws no 3D composites in software too: no GPU process on llvmpipe at all
NO_3D = ["--disable-3d-apis", "--disable-gpu"]

# the page's CSS animations and transitions off (Streamlit's skeletons, spinners and fades),
# as Playwright's own screenshots do: each of their frames is composited in software, which
# took half of Chromium's GPU-process CPU on the pages with 3D figures (RESULTS.md)
STILL = """document.addEventListener("DOMContentLoaded", () => {
    const style = document.createElement("style");
    style.textContent = "*, *::before, *::after { animation: none !important; "
        + "transition: none !important; }";
    document.head.appendChild(style);
});"""

SERVER_PIDS: dict[str, int] = {}  # url -> the app server's process, for memory readings


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def app_server(timeout_s: float = 90.0, warm_up: str = "none", options=(),
               resolution: str | None = None):
    """Run ``streamlit run app.py`` on a free loopback port; yield its URL; stop it after.

    ``warm_up`` is the app's PLANNER_WARM_UP (none: no background plans of its own);
    ``options`` more ``--server.x value`` pairs; ``resolution`` ("320x256") the camera the
    app starts with (PLANNER_RESOLUTION; else the app's own)."""
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "streamlit", "run", "app.py", "--server.headless", "true",
         "--server.port", str(port), "--server.address", "127.0.0.1",
         "--browser.gatherUsageStats", "false", "--server.fileWatcherType", "none",
         *options],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True,
        env={**os.environ, "MALLOC_ARENA_MAX": "2", "PLANNER_WARM_UP": warm_up,  # as make run
             **({"PLANNER_RESOLUTION": resolution} if resolution else {})})
    url = f"http://127.0.0.1:{port}"
    SERVER_PIDS[url] = proc.pid
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                with urllib.request.urlopen(f"{url}/_stcore/health", timeout=2) as reply:
                    if reply.read().decode() == "ok":
                        break
            except OSError:
                pass
            if proc.poll() is not None or time.monotonic() > deadline:
                out = proc.stdout.read().decode(errors="replace") if proc.poll() is not None else ""
                raise RuntimeError(f"the app server did not come up on {url}: {out[-2000:]}")
            time.sleep(0.3)
        yield url
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


@contextlib.contextmanager
def browser_page(width: int = 1400, height: int = 1000, webgl: bool = True):
    """A Playwright page in Debian's headless Chromium (never a downloaded browser); without
    ``webgl`` it draws no 3D figures (the server sends them all the same)."""
    from playwright.sync_api import sync_playwright

    if not Path(CHROMIUM).exists():
        raise RuntimeError(f"{CHROMIUM} is missing: `make test` installs Debian's chromium")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True,
                                    args=LAUNCH_ARGS + ([] if webgl else NO_3D))
        try:
            page = browser.new_page(viewport={"width": width, "height": height})
            page.add_init_script(STILL)
            yield page
        finally:
            browser.close()


# every Streamlit plotly chart on the page holds a plot that plotly has laid out and shown
# (Streamlit hides a chart until it knows its width, and loads plotly's code on first use)
PLOTS_LAID_OUT = """() => Array.from(document.querySelectorAll("[data-testid='stPlotlyChart']"))
    .every(chart => {
        const plot = chart.querySelector('.js-plotly-plot');
        return plot && plot._fullLayout && getComputedStyle(plot).visibility !== 'hidden';
    })"""
TWO_FRAMES = "() => new Promise(done => requestAnimationFrame(() => requestAnimationFrame(done)))"


def painted(page, timeout_ms: int = 90_000) -> None:
    """Wait until every plotly chart is laid out and the page has painted two frames since:
    plotly draws its WebGL canvases after the script ends, which can hold the page's main
    thread for many seconds (software WebGL), so a click after this is not timed out by it."""
    page.wait_for_function(PLOTS_LAID_OUT, timeout=timeout_ms)
    page.evaluate(TWO_FRAMES)


def wait_until_idle(page, timeout_ms: int = 90_000) -> None:
    """Wait until the Streamlit script has finished running and the page has painted."""
    page.wait_for_timeout(800)  # a click's rerun starts a moment after the click
    page.wait_for_selector("[data-testid='stApp'][data-test-script-state='notRunning']",
                           timeout=timeout_ms)
    painted(page, timeout_ms)


def full_page_shot(page, path) -> None:
    """A screenshot of the whole page: Streamlit scrolls inside its own container, so the
    viewport is stretched to the content's height for the shot and put back after."""
    size = page.viewport_size
    height = page.evaluate("() => Math.max(...Array.from(document.querySelectorAll("
                           "'[data-testid=stMain], [data-testid=stAppViewContainer]'), "
                           "e => e.scrollHeight))")
    if height <= size["height"]:  # all of it in view: no resize, so nothing is drawn again
        page.screenshot(path=str(path), clip={"x": 0, "y": 0, "width": size["width"],
                                              "height": height})
        return
    page.set_viewport_size({"width": size["width"], "height": max(size["height"], height)})
    painted(page)  # the charts keep their width; the newly shown part of the page is painted
    page.screenshot(path=str(path), full_page=True)
    page.set_viewport_size(size)
    painted(page)


def image_spread(png: bytes) -> float:
    """Standard deviation of the grey levels of a PNG: about 0 for a blank area."""
    grey = np.asarray(Image.open(io.BytesIO(png)).convert("L"), float)
    return float(grey.std())
