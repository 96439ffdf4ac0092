"""The quantities tests/test_loop.py asserts, at the tests' 320 x 256 and at 640 x 512, side by
side: each sample planned to its stop with seed 1 (the tests' own), then every quantity with
its limit, so RESULTS can show the margin each test has at both resolutions.

    .venv/bin/python benchmarks/bench_loop_tests.py [--resolutions 320x256,640x512]

Prints the Markdown table kept in RESULTS.md ("The loop tests at 320 × 256").
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from core import settings  # noqa: E402
from core.cli.report import measured_map  # noqa: E402
from core.evaluation import uncertainty  # noqa: E402
from core.evaluation.evaluator import evaluate, fused_sigma  # noqa: E402
from core.feedback.loop import FeedbackLoop  # noqa: E402
from core.model.samples import load_sample  # noqa: E402
from core.settings import Settings  # noqa: E402

SAMPLES = ("pillar", "step_block", "glossy_dome", "two_tone_plate")


def planned(name: str, resolution: str) -> FeedbackLoop:
    loop = FeedbackLoop(*load_sample(name), Settings.of(settings.parse_assignments(
        [f"tc.resolution_px={resolution}"])), seed=1)
    loop.run()
    return loop


def v0_sigma_ratio(loop) -> float:
    """The fused σ (area RMS) over the samples V0 measured, last over V0's."""
    first = loop.records[0]
    v0 = evaluate(loop.surf, loop.measurable, loop.scans[:first.new_viewpoints],
                  loop.ctx.device)
    seen = v0.covered & loop.surf.expected
    return fused_sigma(loop.surf, loop.evaluation.sigma_mm, seen) / fused_sigma(
        loop.surf, v0.sigma_mm, seen)


def figures(resolution: str) -> dict:
    """Each quantity of the table at ``resolution``, as text."""
    loops = {name: planned(name, resolution) for name in SAMPLES}
    step, pillar, plate = loops["step_block"], loops["pillar"], loops["two_tone_plate"]
    out = {"step block: hole area last / first (< 0.5)":
           f"{step.records[-1].hole_area_mm2 / step.records[0].hole_area_mm2:.3f}",
           "pillar: min Q (< 0.025), stop":
           f"{min(r.q for r in pillar.records):.4f}, {pillar.stop['reason']} at k = "
           f"{pillar.stop['k']}"}
    dark = (plate.surf.points[:, 0] < 540) & (plate.surf.points[:, 2] > -493)
    first = plate.records[0]
    v0 = evaluate(plate.surf, plate.measurable, plate.scans[:first.new_viewpoints],
                  plate.ctx.device)
    out["two-tone plate: dark half's median σ against V0's (< 0.8); overall σ (< 0.8)"] = (
        f"{np.median(plate.evaluation.sigma_mm[dark]) / np.median(v0.sigma_mm[dark]):.2f}; "
        f"{plate.records[-1].sigma_mm / first.sigma_mm:.2f}")
    checks, sides = [], ""
    for name in ("pillar", "glossy_dome"):
        loop = loops[name]
        part, world = load_sample(name)
        _, emap, _, budget = measured_map(loop, settings.build("map", loop.values))
        check = uncertainty.validate(emap, budget["u"], world, part.placement)
        checks.append(f"{check['within_2u']:.3f} / {check['rms_error_over_rms_u']:.2f}")
        if name == "pillar":
            local = trimesh.transform_points(emap.foot, np.linalg.inv(part.placement))
            sides = (f"{emap.distance_mm[local[:, 0] < -250].mean():.3f}; "
                     f"{abs(emap.distance_mm[local[:, 0] > 0].mean()):.3f}")
    out["error map within 2u (0.93–0.97) / RMS error over RMS u (0.83–1.2): pillar; dome"] = \
        "; ".join(checks)
    out["pillar: proud side's mean (> 0.3 mm); right side's (< 0.05 mm)"] = sides
    spread, truth, falls = [], [], []
    for name in SAMPLES:
        loop, last = loops[name], loops[name].records[-1]
        point = np.sqrt(np.mean(np.concatenate([s.sigma_mm for s in loop.scans]) ** 2))
        spread.append(f"{last.measured_sigma_mm / point:.2f}")
        truth.append(f"{last.truth_rms_mm / last.measured_sigma_mm:.2f}")
        falls.append(f"{v0_sigma_ratio(loop):.2f}")
    out["measured σ / point σ (0.5–2): pillar, step, dome, plate"] = ", ".join(spread)
    out["truth RMS / measured σ (< 1): pillar, step, dome, plate"] = ", ".join(truth)
    out["σ over what V0 measured, last / V0 (< 1): pillar, step, dome, plate"] = \
        ", ".join(falls)
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolutions", default="640x512,320x256")
    args = parser.parse_args(argv)
    resolutions = args.resolutions.split(",")
    columns = [figures(r) for r in resolutions]
    print("| quantity (limit) | " + " | ".join(r.replace("x", " × ") for r in resolutions)
          + " |")
    print("|---|" + "---|" * len(resolutions))
    for quantity in columns[0]:
        print(f"| {quantity} | " + " | ".join(c[quantity] for c in columns) + " |")


if __name__ == "__main__":
    main()
