"""A class on one server: twenty students planning the pillar at once, in real Chromium.

One app server (`streamlit run app.py`, the pillar's finished plan warmed up as `make run`
does) and one headless Chromium on the same machine; each student is a browser context of
its own (its own Streamlit session) that opens the Feedback planning page, sets its seed,
plans V0 and runs to convergence at the app's resolution (``tests/load.py``). Distinct seeds
are the worst case: no two students can share a finished plan (seed 0 is the warmed one).

Per student: the first page, the wait from asking for V0 to the finished plan, the planner's
own time in it (the page's "Planner time", Table 1's last time: the rest was the line), the
views, Q.
For the server: resident memory every second (peak, and before the class), and with every
student's page left open and idle at the end, what the sessions hold over the server before
the class (an upper bound per idle session: caches and the allocator's slack count in it).
The browsers' CPU seconds show what they took of the same two cores. By default the
browsers draw no 3D figures (``--disable-3d-apis``; the server builds and sends them all the
same): twenty software-WebGL contexts of the plan's 3D figures took over 20 GB on this
24 GB machine, which a class's own computers would each draw for themselves.

    .venv/bin/python benchmarks/bench_class.py [--sessions 20 | --seeds 1,2,3,4 --per-seed 5]
                                               [--resolution 640x512]
                                               [--timeout 1200] [--webgl] [--nice-browsers N]
                                               [--out FILE]

Writes benchmarks/class_results.json (unless ``--out -``) and prints the Markdown rows kept
in RESULTS.md.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
from tests.browser import SERVER_PIDS, app_server, browser_page, wait_until_idle  # noqa: E402
from tests.load import Sampler, run_class  # noqa: E402
from common import save_json, table_head  # noqa: E402


def warm(url: str, timeout_s: float) -> float:
    """Open the planning page once and wait until the warm-up's plan is finished; its
    seconds."""
    start = time.monotonic()
    with browser_page() as page:
        while time.monotonic() - start < timeout_s:
            page.goto(f"{url}/plan")
            wait_until_idle(page, timeout_ms=int(timeout_s * 1000))
            status = page.get_by_text(re.compile("^Server: ")).first.inner_text()
            if status.startswith("Server: 0 plan(s) running, 0 waiting"):
                break
            page.wait_for_timeout(3_000)
    return time.monotonic() - start


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sessions", type=int, default=20)
    parser.add_argument("--seeds", metavar="S1,S2,...",
                        help="the seeds planned, each by --per-seed students at once "
                             "(default: seeds 0 to sessions − 1, one student each)")
    parser.add_argument("--per-seed", type=int, default=1, metavar="N")
    parser.add_argument("--resolution", default=None,
                        help="picked on the Sensor page first (default: the app's, 640x512)")
    parser.add_argument("--timeout", type=float, default=1200.0, help="per step (s)")
    parser.add_argument("--webgl", action="store_true",
                        help="let the browsers draw the 3D figures (software WebGL: about "
                             "1 GB of memory per student on the same machine)")
    parser.add_argument("--nice-browsers", type=int, default=0, metavar="N",
                        help="run the browsers at niceness N (1-19): the server first on the "
                             "shared cores, as with the browsers on the students' machines")
    parser.add_argument("--out", default=str(HERE / "class_results.json"))
    args = parser.parse_args(argv)
    if args.sessions < 1 or args.per_seed < 1:
        print("error: --sessions and --per-seed must be at least 1", file=sys.stderr)
        return 2
    try:
        seeds = ([int(s) for s in args.seeds.split(",") for _ in range(args.per_seed)]
                 if args.seeds else list(range(args.sessions)))
    except ValueError:
        print(f"error: --seeds {args.seeds!r} is not a comma-separated list of whole numbers",
              file=sys.stderr)
        return 2
    args.sessions = len(seeds)
    if not 0 <= args.nice_browsers <= 19:
        print("error: --nice-browsers must be a niceness from 0 to 19", file=sys.stderr)
        return 2
    with app_server(warm_up="pillar") as url:
        warm_s = warm(url, args.timeout)
        idle = {}
        with Sampler(SERVER_PIDS[url], browsers_nice=args.nice_browsers) as memory:
            before_mb = memory.rss_mb()

            def when_idle():  # every student's page open, idle, with its plan
                time.sleep(5.0)
                idle["rss_mb"] = memory.rss_mb()

            start = time.monotonic()
            rows = run_class(url, seeds, timeout_s=args.timeout,
                             resolution=args.resolution, when_idle=when_idle,
                             webgl=args.webgl)
            wall_s = time.monotonic() - start
    done = [r for r in rows if "plan_s" in r]  # finished, its planner time read
    waits = [r["wait_s"] for r in done]
    result = {
        "sessions": args.sessions, "resolution": args.resolution or "640x512 (the app's)",
        "cores": os.cpu_count(), "webgl": args.webgl, "browsers_nice": args.nice_browsers,
        "warm_up_s": round(warm_s, 1),
        "wall_s": round(wall_s, 1),
        "finished": len(done),
        "converged": sum(bool(r.get("converged")) for r in done),
        "errors": [r for r in rows if "error" in r],
        "wait_s": {"median": round(statistics.median(waits), 1) if waits else None,
                   "max": round(max(waits), 1) if waits else None},
        "first_page_s": {"median": round(statistics.median(r["first_page_s"] for r in done), 1)
                         if done else None},
        "plan_s": {"median": round(statistics.median(r["plan_s"] for r in done), 1)
                   if done else None,
                   "max": round(max(r["plan_s"] for r in done), 1) if done else None},
        "server_rss_mb": {"before": round(before_mb), "peak": round(memory.peak_mb),
                          "idle_all": round(idle.get("rss_mb", float("nan"))),
                          "idle_per_session": round((idle.get("rss_mb", float("nan"))
                                                     - before_mb) / args.sessions, 1)},
        "browser_cpu_s": round(memory.browser_cpu_s),
        "server_cpu_s": round(memory.server_cpu_s),
        "rss_series": [(round(t), round(mb)) for t, mb in memory.samples[::5]],
        "students": [{k: (round(v, 1) if isinstance(v, float) else v) for k, v in r.items()}
                     for r in rows],
    }
    seeds_same = len({r["metrics"].get("Viewpoints") for r in done if "metrics" in r})
    shown = {}  # seed -> the distinct metrics its students saw (where the page showed them)
    for r in done:
        if r.get("metrics"):
            shown.setdefault(r["seed"], set()).add(json.dumps(r["metrics"], sort_keys=True))
    result["seeds_identical"] = sum(len(m) == 1 for m in shown.values())
    result["metrics_read"] = sum(bool(r.get("metrics")) for r in done)
    result["total_s_max"] = round(max((r["total_s"] for r in done), default=float("nan")), 1)
    save_json(args.out, result)
    print(*table_head("| sessions | finished, converged | wait s (median / max) | planner s "
                      "(median / max) | first page s (median) | wall s | server RSS MB (before "
                      "/ peak / all idle) | idle per session MB | browsers' CPU s | server's "
                      "CPU s |"), sep="\n")
    w, rss = result["wait_s"], result["server_rss_mb"]
    print(f"| {args.sessions} | {result['finished']}, {result['converged']} | {w['median']} / "
          f"{w['max']} | {result['plan_s']['median']} / {result['plan_s']['max']} | "
          f"{result['first_page_s']['median']} | {result['wall_s']} | "
          f"{rss['before']} / {rss['peak']} / {rss['idle_all']} | {rss['idle_per_session']} | "
          f"{result['browser_cpu_s']} | {result['server_cpu_s']} |")
    print(f"distinct view counts among the finished plans: {seeds_same}; seeds whose students "
          f"all saw identical metrics: {result['seeds_identical']} of {len(shown)} (metrics read "
          f"on {result['metrics_read']} of {len(done)} pages); the longest session "
          f"{result['total_s_max']} s")
    for row in result["errors"]:
        print(f"student with seed {row['seed']}: {row['error']}", file=sys.stderr)
    return 0 if len(done) == args.sessions else 1


if __name__ == "__main__":
    sys.exit(main())
