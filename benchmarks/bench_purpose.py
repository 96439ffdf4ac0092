"""Each sample part's lesson, in every plan: its defect class at k = 0 and g_k's view for it.

Per sample part, seed and camera resolution, at the command line's defaults (the part placed
in the cell as ``python -m core plan`` does): the defects of the sample's class that Λ finds
in V0's scans (their count; their area: the holes', with the inaccuracy map's samples for
inaccuracy), the views g_k plans for that cause at k = 1
(with their shots), and how the plan ends. The target (issue 36): the class appears at k = 0
and gets its view, for every part, seed and resolution.

    .venv/bin/python benchmarks/bench_purpose.py [--seeds 0,1,2]
                                                 [--resolutions 640x512,320x256]

Prints the Markdown table kept in RESULTS.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from core import settings  # noqa: E402
from core.feedback.loop import FeedbackLoop  # noqa: E402
from core.model.samples import resolve_part  # noqa: E402
from core.settings import Settings  # noqa: E402

# the defect each sample exists for, and the cause g_k answers it with (tests/test_loop.py)
PURPOSE = {"glossy_dome": "reflection", "step_block": "shadow", "two_tone_plate": "inaccuracy",
           "pillar": "inaccuracy"}


def row(name: str, seed: int, resolution: str) -> str:
    part, world = resolve_part(name)
    loop = FeedbackLoop(part, world, Settings.of(settings.parse_assignments(
        [f"tc.resolution_px={resolution}"])), seed=seed)
    loop.run()
    cause = PURPOSE[name]
    first_ev = loop.evaluations[0]
    area = sum(h.area_mm2 for h in first_ev.holes if h.cause == cause)
    if cause == "inaccuracy":  # with the covered samples of the inaccuracy map IA
        area += float(loop.surf.weight[first_ev.inaccurate].sum())
    views = [v for v in loop.viewpoints if v.k == 1 and v.cause == cause]
    first, last = loop.records[0], loop.records[-1]
    shown = bool(first.defects[cause]) and bool(views)
    return (f"| {name} | {cause} | {resolution} | {seed} | {first.new_viewpoints} | "
            f"{first.defects[cause]} | {area:.0f} | {len(views)} | "
            f"{max((v.shots for v in views), default=0)} | {last.q:.4f}, {loop.stop['reason']} "
            f"at k={loop.stop['k']} | {'yes' if shown else '**no**'} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--resolutions", default="640x512,320x256")
    args = parser.parse_args()
    print("| part | defect | camera | seed | V0 views | its defects at k=0 | their area (mm²) "
          "| its views at k=1 | most shots | Q, stop | shown |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name in PURPOSE:
        for resolution in args.resolutions.split(","):
            for seed in map(int, args.seeds.split(",")):
                print(row(name, seed, resolution), flush=True)


if __name__ == "__main__":
    main()
