"""Γ at one viewpoint against its floor: two bare cast_rays calls of the same size.

The floor is what any ray-cast sensor simulation pays: the camera cast and the projector
cast, on the same scene, with the same number of rays. Each configuration alternates the two
in one run (best of several repeats), so the ratio is not skewed by a busy machine. Peak
memory is the largest Python/numpy allocation during one `measure` (tracemalloc).
"""

from __future__ import annotations

import sys
import tracemalloc
from pathlib import Path

import numpy as np
import open3d as o3d

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from timing import best_of  # noqa: E402
from core.model.constraints import TaskConstraints  # noqa: E402
from core.model.samples import load_sample  # noqa: E402
from core.model.sensor import build_sensor  # noqa: E402
from core.scanner import build_world_scene, measure  # noqa: E402
from core.model.viewpoint import looking_at, sensor_frame  # noqa: E402


def main(repeats: int = 5):
    part, world = load_sample("pillar")
    ws = build_world_scene(part, world)
    bounds = part.placed().bounds
    view = looking_at([bounds[:, 0].mean(), bounds[:, 1].mean(), bounds[1, 2]], [0, 0, -1], 600.0)
    print(f"part: pillar, view from above at 600 mm; best of {repeats}")
    print(f"{'resolution':>11}  {'hit px':>8}  {'measure s':>9}  {'floor s':>8}  {'ratio':>5}  "
          f"{'peak MB':>7}")
    for resolution in ((640, 512), (1280, 1024)):
        device = build_sensor(TaskConstraints(resolution_px=resolution))
        pose = sensor_frame(view)
        d = device.rays @ pose[:3, :3].T.astype(np.float32)
        rays = o3d.core.Tensor(np.hstack([np.broadcast_to(pose[:3, 3].astype(np.float32),
                                                          d.shape), d]))

        def floor():
            ws.scene.cast_rays(rays)
            ws.scene.cast_rays(rays)

        scan = measure(ws, view, device, rng=0)  # warm caches
        t_floor, t_measure = [], []
        for k in range(repeats):
            t_floor.append(best_of(floor, 1))
            t_measure.append(best_of(lambda: measure(ws, view, device, rng=k), 1))
        tracemalloc.start()
        measure(ws, view, device, rng=0)
        peak = tracemalloc.get_traced_memory()[1] / 2 ** 20
        tracemalloc.stop()
        hits = int((scan.causes != 1).sum())
        ratio = min(t_measure) / min(t_floor)
        print(f"{resolution[0]:>5}x{resolution[1]:<5}  {hits:>8,}  {min(t_measure):>9.3f}  "
              f"{min(t_floor):>8.3f}  {ratio:>5.1f}  {peak:>7.0f}")


if __name__ == "__main__":
    main()
