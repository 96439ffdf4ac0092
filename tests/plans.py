"""Plans that more than one test checks, planned once for every worker of the suite.

A sample's plan at given settings and seed is the same wherever it is computed (Γ's noise
follows the seed, on any number of threads: tests/test_scanner.py), so the tests that check
the same plan (tests/test_loop.py, tests/test_uncertainty.py) read it from
``out/test-plans/``. A plan is named as the app's finished plans are
(:func:`core.plan_cache.plan_name`: the code's fingerprint, the part, the settings, the seed)
and kept whole, every scan with it. The first worker to ask plans it; one that asks
meanwhile waits for it on the plan's lock.
"""

from __future__ import annotations

import fcntl
import pickle

from core import plan_cache
from core.loop import FeedbackLoop
from core.samples import load_sample

FOLDER = plan_cache.ROOT / "out" / "test-plans"
MAX_BYTES = 2 ** 30


def planned(name: str, values: dict, seed: int) -> FeedbackLoop:
    """The sample ``name`` planned with ``values`` and ``seed`` to its stop (read if kept)."""
    part, world = load_sample(name)
    path = FOLDER / plan_cache.plan_name(part, values, seed)
    FOLDER.mkdir(parents=True, exist_ok=True)
    with open(path.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        loop = plan_cache.read_kept(path)
        if loop is None:
            loop = FeedbackLoop(part, world, values, seed=seed)
            loop.run()
            plan_cache.write_atomic(path, pickle.dumps(loop, protocol=pickle.HIGHEST_PROTOCOL))
            for gone in plan_cache.prune(FOLDER, MAX_BYTES):
                gone.with_suffix(".lock").unlink(missing_ok=True)
    return loop
