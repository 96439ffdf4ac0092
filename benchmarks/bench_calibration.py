"""Calibration: its time per step, the flatness it buys, and what it costs Γ per view.

One run calibrates the typical instrument (``core.evaluation.calibration.TYPICAL_ERRORS``) at each
resolution, then times Γ at one view of a flat plate three ways, alternating in one loop
(best of several repeats): the ideal instrument reconstructed with the nominal model (the
default world), the erring instrument with the nominal model, and the erring instrument with
its calibration. The ratios to the first are what the errors and the calibration cost.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from timing import best_of  # noqa: E402
from core.evaluation import calibration as calib  # noqa: E402
from core import settings  # noqa: E402
from core.model.constraints import TaskConstraints  # noqa: E402
from core.scanner import build_world_scene, measure  # noqa: E402
from core.model.sensor import SensorConfig, build_sensor  # noqa: E402


def main(repeats: int = 3):
    sensor, world = SensorConfig(), settings.build("world", calib.TYPICAL_ERRORS)
    part, plate = calib._plate()
    ideal = build_world_scene(part, plate, calib._rig(settings.build("world", {})))
    erring = build_world_scene(part, plate, calib._rig(world))
    print(f"{'resolution':>11}  {'camera s':>8}  {'pixels s':>8}  {'total s':>7}  "
          f"{'reproj px':>9}  {'flat before':>11}  {'flat after':>10}  {'ratio':>5}  "
          f"{'ripple k=4 before/after rad':>27}")
    timings = []
    for resolution in ((640, 512), (1280, 1024)):
        tc = TaskConstraints(resolution_px=resolution)
        device = build_sensor(tc, sensor)
        cal = calib.calibrate(device, world)
        s, t = cal.summary, cal.summary["time_s"]
        print(f"{resolution[0]:>5}x{resolution[1]:<5}  {t['camera_s']:>8.1f}  "
              f"{t['pixels_s']:>8.1f}  {t['total_s']:>7.1f}  {s['reprojection_px']:>9.3f}  "
              f"{s['flatness_before_mm']:>11.4f}  {s['flatness_after_mm']:>10.4f}  "
              f"{s['flatness_before_mm'] / s['flatness_after_mm']:>5.0f}  "
              f"{s['ripple_before_rad']:>13.5f} / {s['ripple_after_rad']:.6f}")
        view = calib.judging_view(tc)
        runs = {"ideal, nominal": lambda: measure(ideal, view, device, rng=1),
                "erring, nominal": lambda: measure(erring, view, device, rng=1),
                "erring, calibrated": lambda: measure(erring, view, device, rng=1,
                                                      calibration=cal)}
        for run in runs.values():
            run()  # warm caches (rays, compiled code)
        best = {name: min(best_of(run, 1) for _ in range(repeats)) for name, run in
                runs.items()}
        timings.append((resolution, best))
    print(f"\nΓ at one view of the plate, best of {repeats} (s, and ratio to the ideal one)")
    for resolution, best in timings:
        base = best["ideal, nominal"]
        print(f"{resolution[0]:>5}x{resolution[1]:<5}  " + "  ".join(
            f"{name} {t:.3f} ({t / base:.2f}x)" for name, t in best.items()))


if __name__ == "__main__":
    main()
