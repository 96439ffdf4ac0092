"""The whole plan on the pillar (and the two-tone plate, the paper's own experiment).

Per resolution: the total time, each iteration's time split into Γ, Λ and g_k, and the floor
of Γ (two bare cast_rays of the camera's ray count per viewpoint scanned), in one run. Then
each run's Table 1 as the paper prints it.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import open3d as o3d

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from core import settings  # noqa: E402
from core.feedback.loop import FeedbackLoop  # noqa: E402
from core.model.samples import resolve_part  # noqa: E402
from core.model.viewpoint import sensor_frame  # noqa: E402
from core.settings import Settings  # noqa: E402


def floor_per_view(loop) -> float:
    """Two bare casts of the camera's rays from V0's first viewpoint (s), best of 3."""
    pose = sensor_frame(loop.viewpoints[0])
    d = loop.ctx.device.rays @ pose[:3, :3].T.astype(np.float32)
    rays = o3d.core.Tensor(np.hstack([np.broadcast_to(pose[:3, 3].astype(np.float32),
                                                      d.shape), d]))
    best = np.inf
    for _ in range(3):
        start = time.perf_counter()
        loop._world.scene.cast_rays(rays)
        loop._world.scene.cast_rays(rays)
        best = min(best, time.perf_counter() - start)
    return best


def run(name, resolution):
    part, world = resolve_part(name)  # placed in the cell, as the command line does
    values = settings.parse_assignments([f"tc.resolution_px={resolution}"])
    start = time.perf_counter()
    loop = FeedbackLoop(part, world, Settings.of(values), seed=0)
    setup = time.perf_counter() - start
    loop.run()
    total = time.perf_counter() - start
    floor = floor_per_view(loop) * sum(r.new_viewpoints for r in loop.records)
    print(f"\n{name} at {resolution}: {total:.1f} s in all (setup {setup:.1f} s: f0 and the "
          f"measurable surface), stop {loop.stop['reason']} at k={loop.stop['k']}, "
          f"{len(loop.viewpoints)} viewpoints")
    gamma = sum(r.timing_s["gamma"] for r in loop.records)
    print(f"  Γ {gamma:.1f} s against its ray-casting floor {floor:.1f} s "
          f"(ratio {gamma / floor:.1f}); Λ {sum(r.timing_s['lambda'] for r in loop.records):.1f} s;"
          f" g_k {sum(r.timing_s['g'] for r in loop.records):.1f} s")
    print("  | k | σ (mm) | time (s) | points | Q | u_k | v_k (mm) | views (new) | coverage |"
          " Γ / Λ / g_k (s) |")
    print("  |---|---|---|---|---|---|---|---|---|---|")
    for r in loop.records:
        t = r.timing_s
        print(f"  | {r.k} | {r.sigma_mm:.4f} | {r.time_s:.1f} | {r.points:,} | {r.q:.4f} | "
              f"{r.u:.4f} | {r.v_mm:.4f} | {r.viewpoints} ({r.new_viewpoints}) | "
              f"{r.coverage:.3f} | {t['gamma']:.1f} / {t['lambda']:.1f} / {t['g']:.1f} |")


if __name__ == "__main__":
    for name, resolution in (("pillar", "640x512"), ("pillar", "1280x1024"),
                             ("two_tone_plate", "1280x1024")):
        run(name, resolution)
