"""The uncertainty budget u against the simulated truth, per part and seed, in one run.

The four sample parts (their worlds' as-built deviations are the truth) and real CAD files
of benchmarks/cad/ (planned as bench_real.py plans them; their truth is the CAD surface
itself), each planned at 320 x 256 with ``loop.max_iter = 5`` for seeds 1 and 2, then Δ with
its budget. Per plan: the error map's points, the RMS of u and of its parts, the share of
points with |D − D_true| ≤ 2u (0.95 if u is right; issue 16's target 0.93–0.97), the map's
RMS error over the RMS of u (target within 1.2x), and ISO 14253-1's shares at the default
tolerance.

    .venv/bin/python benchmarks/bench_uncertainty.py [--parts NAME,...] [--seeds 1,2]

Prints the Markdown table kept in RESULTS.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))
from core import settings  # noqa: E402
from core.evaluation import uncertainty  # noqa: E402
from core.feedback.loop import FeedbackLoop  # noqa: E402
from core.cli.report import measured_map  # noqa: E402
from core.model.samples import cell_defaults, placed_in_cell  # noqa: E402
from core.model.world import plain_world  # noqa: E402
from core.settings import Settings  # noqa: E402

DEFAULT = ("pillar,step_block,glossy_dome,two_tone_plate,featuretype_block,bearing_ring,"
           "forearm_housing,bed_plate_250")


def run(name, part, world, seed) -> dict:
    import bench_real

    values = settings.parse_assignments(["tc.resolution_px=320x256", "loop.max_iter=5"])
    chosen = Settings.of({**(cell_defaults(world) if world is not None else {}), **values,
                          **bench_real.placement(name)})
    placed = placed_in_cell(part, world, chosen)
    loop = FeedbackLoop(placed, world, chosen, seed=seed)
    loop.run()
    _, emap, _, budget = measured_map(loop, chosen.map)
    truth = world if world is not None else plain_world(loop.material)
    check = uncertainty.validate(emap, budget["u"], truth, placed.placement)
    return {"part": name, "seed": seed, "points": len(emap.points), "scans": len(loop.scans),
            **uncertainty.summary(budget), **check, **emap.decision_shares()}


def main(argv=None) -> None:
    import bench_real

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--parts", default=DEFAULT)
    parser.add_argument("--seeds", default="1,2")
    args = parser.parse_args(argv)
    names = args.parts.split(",")
    print("| part | seed | scans | points | RMS u (mm): all / noise / scans / pose | within 2u "
          "| RMS error / RMS u | conforming / not proven / non-conforming |")
    print("|---|---|---|---|---|---|---|---|")
    rows = []
    for name, part, world, _ in bench_real.parts(names):
        for seed in (int(s) for s in args.seeds.split(",")):
            r = run(name, part, world, seed)
            rows.append(r)
            p = r["parts_rms_mm"]
            print(f"| {name} | {seed} | {r['scans']} | {r['points']:,} | {r['rms_u_mm']:.4f} / "
                  f"{p['noise']:.4f} / {p['disagreement']:.4f} / {p['pose']:.4f} | "
                  f"{r['within_2u']:.3f} | {r['rms_error_over_rms_u']:.2f} | "
                  f"{r['conforming']:.3f} / {r['not_proven']:.3f} / {r['nonconforming']:.3f} |",
                  flush=True)
    within = np.array([r["within_2u"] for r in rows])
    ratio = np.array([r["rms_error_over_rms_u"] for r in rows])
    print(f"\nwithin 2u in 0.93–0.97: {int(((within >= 0.93) & (within <= 0.97)).sum())} of "
          f"{len(rows)}; RMS error / RMS u within 1/1.2–1.2: "
          f"{int(((ratio >= 1 / 1.2) & (ratio <= 1.2)).sum())} of {len(rows)}")


if __name__ == "__main__":
    main()
