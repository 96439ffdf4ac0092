"""The arm's reach: time per viewpoint of V0 (IK with the free roll, collision checks of the
sensor and the links against the part and the table), PUMA 560 and UR5."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from core.constraints import TaskConstraints  # noqa: E402
from core.planning.context import PlanContext  # noqa: E402
from core.planning.coverage import surface  # noqa: E402
from core.planning.initial import PlanSettings, initial_viewpoints  # noqa: E402
from core.planning.reachable import ReachTest  # noqa: E402
from core.robot import RobotSettings, reach  # noqa: E402
from core.samples import resolve_part, sample_names  # noqa: E402


def main():
    tc, plan = TaskConstraints(), PlanSettings()
    for model in ("puma560", "ur5"):
        robot = RobotSettings(model=model)
        for name in sample_names():
            part, _ = resolve_part(name)
            surf = surface(part, plan.fixture_z(part))
            table_z = part.cell["table_z_mm"]
            test = ReachTest(robot, surf.mesh, table_z)
            # f0 as the loop runs it: only views the arm reaches
            views, _ = initial_viewpoints(surf, PlanContext(tc, reach_test=test, require_reach=True),
                                          plan)
            times, results = [], []
            for view in views:  # timed afresh, without the planner's cache
                start = time.perf_counter()
                results.append(reach(view, robot, surf.mesh, table_z, rolls=False))
                times.append(time.perf_counter() - start)
            reachable = sum(r.reachable for r in results)
            print(f"{model:<8} {name:<15} V0 {len(views):>2} viewpoints, {reachable} reachable; "
                  f"reach median {np.median(times) * 1000:.1f} ms, max "
                  f"{max(times) * 1000:.1f} ms per viewpoint; f0's reach tests "
                  f"{test.calls} in {test.time_s:.2f} s")


if __name__ == "__main__":
    main()
