"""PUMA 560 inverse kinematics: time per viewpoint (all solutions, free roll included)."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from core.constraints import TaskConstraints  # noqa: E402
from core.planning.coverage import surface  # noqa: E402
from core.planning.initial import PlanSettings, initial_viewpoints  # noqa: E402
from core.robot import reach  # noqa: E402
from core.samples import load_sample, sample_names  # noqa: E402


def main():
    tc, plan = TaskConstraints(), PlanSettings()
    for name in sample_names():
        part, _ = load_sample(name)
        # f0 as the loop runs it: preferring viewpoints the robot reaches
        views, _ = initial_viewpoints(surface(part, plan.fixture_z(part)), tc, plan,
                                      reachable=lambda v: reach(v).reachable)
        times, results = [], []
        for view in views:
            start = time.perf_counter()
            results.append(reach(view))
            times.append(time.perf_counter() - start)
        reachable = sum(r.reachable for r in results)
        print(f"{name:<15} V0 {len(views):>2} viewpoints, {reachable} reachable; IK median "
              f"{np.median(times) * 1000:.1f} ms, max {max(times) * 1000:.1f} ms per viewpoint")


if __name__ == "__main__":
    main()
