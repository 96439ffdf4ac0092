"""Γ's compiled kernels made once, into numba's cache, before several processes need them.

numba compiles a kernel at its first call in a process and writes it to its cache (the
folder ``core/runtime/compiled.py`` names). Processes that start together on a fresh
checkout (a test run's workers, a server and a command line) would each compile the same
kernels. ``python -m core.runtime.warm`` compiles them in one process first: a small plan of
the pillar (its mesh repair, f0, Γ at 160 × 128, Λ) and one scan through a calibration.
With the cache already made it only checks and leaves.

    .venv/bin/python -m core.runtime.warm      # `make test` runs it before the suite
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from core import settings
from core.settings import Settings


def cached() -> list[Path]:
    """The index files of numba's cache folder for this source (empty before a compile)."""
    import numba

    # it names the folder (for the source of the files that import it, which this one does
    # not: a change here leaves the compiled kernels alone)
    from core.runtime import compiled  # noqa: F401

    return sorted(Path(numba.config.CACHE_DIR).rglob("*.nbi"))


def warm() -> float:
    """Compile every kernel a plan and a calibrated scan call; the seconds it took."""
    from core.evaluation.calibration import calibrate
    from core.model.constraints import TaskConstraints
    from core.feedback.loop import FeedbackLoop
    from core.model.samples import load_sample
    from core.scanner import measure
    from core.model.sensor import build_sensor

    start = time.perf_counter()
    part, world = load_sample("pillar")
    values = settings.parse_assignments(["tc.resolution_px=160x128", "loop.max_iter=0"])
    loop = FeedbackLoop(part, world, Settings.of(values), seed=0)
    loop.run()
    device = build_sensor(TaskConstraints(resolution_px=(160, 128)))
    calibration = calibrate(device, settings.build("world", {}), seed=0)
    measure(loop._world, loop.viewpoints[0], device, rng=0, calibration=calibration)
    return time.perf_counter() - start


def main() -> int:
    if cached():
        return 0
    print("compiling Γ's kernels once (numba's cache) ...", file=sys.stderr)
    print(f"  done in {warm():.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
