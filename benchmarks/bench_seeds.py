"""Seed robustness: the pillar and the two-tone plate planned over ten noise seeds, in one run.

The seed draws the camera noise and the robot's pose error of every scan; the planner's own
samples of M do not follow it. Per part, at the app's resolution (640 x 512) and defaults:
viewpoints, iterations, Q, coverage and the fused surface's RMS against the simulated truth,
as median and range over the seeds, with the scans aligned onto Pc (the default) and, side
by side, without (``loop.align_scans=false``). The target (issue 16): the viewpoint count
within ±25 % of its median across seeds, with Q under the set point.

    .venv/bin/python benchmarks/bench_seeds.py [--parts pillar,two_tone_plate] [--seeds 10]
                                               [--resolution 640x512]

Prints the Markdown table kept in RESULTS.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from core import settings  # noqa: E402
from core.feedback.loop import FeedbackLoop  # noqa: E402
from core.model.samples import resolve_part  # noqa: E402
from core.settings import Settings  # noqa: E402


def run(name: str, seed: int, values: dict) -> dict:
    part, world = resolve_part(name)  # placed in the cell, as the command line does
    loop = FeedbackLoop(part, world, Settings.of(values), seed=seed)
    loop.run()
    last = loop.records[-1]
    return {"views": len(loop.viewpoints), "k": loop.stop["k"], "Q": last.q,
            "coverage": last.coverage, "truth_rms_mm": last.truth_rms_mm,
            "converged": loop.stop["reason"] == "converged"}


def spread(values) -> str:
    values = np.asarray(values, float)
    return f"{np.median(values):.4g} ({values.min():.4g}–{values.max():.4g})"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--parts", default="pillar,two_tone_plate")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--resolution", default="640x512")
    args = parser.parse_args(argv)
    print("| part | scans aligned | viewpoints | within ±25 % of median | iterations | Q | "
          "converged | coverage | fused RMS vs truth (mm) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name in args.parts.split(","):
        for align in ("true", "false"):
            values = settings.parse_assignments([f"tc.resolution_px={args.resolution}",
                                                 f"loop.align_scans={align}"])
            rows = [run(name, seed, values) for seed in range(args.seeds)]
            print(f"  {name} align={align}: views " + ", ".join(str(r["views"]) for r in rows),
                  file=sys.stderr, flush=True)
            views = np.array([r["views"] for r in rows])
            median = np.median(views)
            inside = int((np.abs(views - median) <= 0.25 * median).sum())
            print(f"| {name} | {'yes' if align == 'true' else 'no'} | {spread(views)} | "
                  f"{inside} of {len(rows)} | {spread([r['k'] for r in rows])} | "
                  f"{spread([r['Q'] for r in rows])} | "
                  f"{sum(r['converged'] for r in rows)} of {len(rows)} | "
                  f"{spread([r['coverage'] for r in rows])} | "
                  f"{spread([r['truth_rms_mm'] for r in rows])} |", flush=True)


if __name__ == "__main__":
    main()
