"""Plans that more than one test checks, planned once for every worker of the suite.

A sample's plan at given settings and seed is the same wherever it is computed (Γ's noise
follows the seed, on any number of threads: tests/test_scanner.py), so the tests that check
the same plan (tests/test_loop.py, tests/test_uncertainty.py) read it from
``out/test-plans/``. A plan is named as the app's finished plans are
(:func:`core.runtime.plan_cache.plan_name`: the code's fingerprint, the part, the settings, the
seed) and kept whole, every scan with it. The first worker to ask plans it; one that asks
meanwhile waits for it on the plan's lock (bounded at 1 GB, as the app's plans are). V0's scans
with an exact robot (:func:`exact_v0`) are quick and made afresh in each test that asks.
"""

from __future__ import annotations

from core import settings
from core.runtime import plan_cache
from core.feedback.loop import FeedbackLoop
from core.model.samples import load_sample
from core.settings import Settings

FOLDER = plan_cache.ROOT / "out" / "test-plans"


def planned(name: str, values: dict, seed: int) -> FeedbackLoop:
    """The sample ``name`` planned with ``values`` and ``seed`` to its stop, whole (read if
    kept: :func:`core.runtime.plan_cache.finished`)."""
    return plan_cache.finished(*load_sample(name), Settings.of(values), seed, FOLDER,
                               spool=False)


def exact_v0(name: str, resolution: str, seed: int):
    """The sample ``name`` scanned from V0 alone (``loop.max_iter=0``) at ``resolution`` by an
    exact robot (no pose error) with ``seed``, computed here: its part, world and loop."""
    part, world = load_sample(name)
    values = settings.parse_assignments([f"tc.resolution_px={resolution}", "loop.max_iter=0",
                                         "world.pose_error_mm=0", "world.pose_error_deg=0"])
    loop = FeedbackLoop(part, world, Settings.of(values), seed=seed)
    loop.run()
    return part, world, loop
