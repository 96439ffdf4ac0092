"""Several students at once on one real server in real headless Chromium: every one
finishes, none sees another's data, and one who leaves mid-plan takes nothing down."""

import json
import re
import subprocess
import sys

import pytest

from tests.browser import SERVER_PIDS, app_server, browser_page, wait_until_idle
from tests.load import Sampler, run_class


@pytest.fixture(scope="module")
def class_of_four():
    # a server started at 160 x 128: seeds 0, 0 and 3 plan to the end; a fourth student runs
    # their own plan (seed 5) and closes the browser 3 s later; their session is dropped 5 s
    # after that. The browsers draw no 3D (software WebGL would take the two cores from the
    # server whose sessions are under test; the server sends the same figures)
    with app_server(options=("--server.disconnectedSessionTTL", "5"),
                    resolution="160x128") as url:
        with Sampler(SERVER_PIDS[url]) as memory:
            rows = run_class(url, [0, 0, 3], timeout_s=500, leavers=[(5, 3.0)], webgl=False)
        print("class of four:", rows, f"peak {memory.peak_mb:.0f} MB, browsers "
              f"{memory.browser_cpu_s:.0f} CPU s")
        with browser_page(webgl=False) as page:  # a fifth visitor, until the planner is idle again
            for _ in range(30):
                page.goto(f"{url}/plan")
                wait_until_idle(page, timeout_ms=300_000)
                status = page.get_by_text(re.compile("^Server: ")).first.inner_text()
                if status.startswith("Server: 0 plan(s) running, 0 waiting"):
                    break
                page.wait_for_timeout(5_000)
        yield rows, memory, status


def test_every_student_finishes_with_a_converged_plan(class_of_four):
    rows, _, _ = class_of_four
    finished = [r for r in rows if "metrics" in r]
    assert len(finished) == 3
    assert all(r["converged"] and r["exceptions"] == 0 for r in finished)
    assert all(int(r["metrics"]["Viewpoints"]) >= 5 for r in finished)


def test_students_see_their_own_seed_and_nobody_elses(class_of_four):
    rows, _, _ = class_of_four
    by_seed = [(r["seed"], r["metrics"]) for r in rows if "metrics" in r]
    (s0, a), (s1, b), (s3, c) = by_seed
    assert (s0, s1, s3) == (0, 0, 3)
    assert a == b  # the same seed gives the same plan
    assert (c["Q"], c["σ (mm)"], c["Viewpoints"]) != (a["Q"], a["σ (mm)"], a["Viewpoints"])


def test_a_students_plan_is_the_command_lines_at_the_same_settings_and_seed(class_of_four,
                                                                           tmp_path):
    # a server that has planned for others gives the plan a fresh command line gives: the
    # default part, the server's camera, seed 0 (DESIGN.md: one seed, one plan)
    rows, _, _ = class_of_four
    shown = next(r["metrics"] for r in rows if r["seed"] == 0 and "metrics" in r)
    subprocess.run([sys.executable, "-m", "core", "plan", "pillar", "--resolution", "160x128",
                    "--seed", "0", "--out", str(tmp_path), "--quiet"], check=True, timeout=600)
    report = json.loads(next(tmp_path.rglob("report.json")).read_text())
    last = report["iterations"][-1]
    assert shown["Viewpoints"] == str(len(report["viewpoints"]))
    assert (shown["Q"], shown["σ (mm)"], shown["Coverage"]) == (
        f"{last['Q']:.4f}", f"{last['sigma_mm']:.4f}", f"{last['coverage']:.3f}")


def test_a_student_who_leaves_mid_plan_leaves_the_server_up_and_its_planner_drains(
        class_of_four):
    rows, memory, status = class_of_four
    (left,) = [r for r in rows if "left_s" in r]
    assert left["seed"] == 5
    running, waiting = map(int, re.match(r"Server: (\d+) plan\(s\) running, (\d+) waiting",
                                         status).groups())
    assert (running, waiting) == (0, 0), status
    assert memory.peak_mb < 3000  # four sessions, two planning at a time
