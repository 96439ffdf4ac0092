"""Finished plans kept on disk, so a server that starts (or starts again) has them at once.

A finished plan (:class:`~core.feedback.loop.FeedbackLoop` run to the switch K and slimmed) is named
by everything that made it: the code and sample data (:func:`fingerprint`), the part's mesh
and placement, the settings and the seed. A file is written under a temporary name and then
renamed, so a plan killed half-way leaves nothing that looks finished. The folder is bounded
(:func:`prune`): plans of other code or libraries go, and the least recently used beyond
:data:`MAX_BYTES`.

    .venv/bin/python -m core.runtime.plan_cache    # the sample parts at the app's starting settings
"""

from __future__ import annotations

import hashlib
import os
import pickle
import sys
from pathlib import Path

from core.errors import InputError
from core.runtime.kept_files import (MAX_BYTES, ROOT, fingerprint, locked,  # noqa: F401
                                     library_versions, prune, prune_with_locks,  # noqa: F401
                                     read_kept, write_atomic)  # noqa: F401
from core.feedback.loop import FeedbackLoop
from core.settings import Settings, build, parse_assignments

FOLDER = ROOT / "out" / "plans"  # the app's cache of finished plans
START_RESOLUTION = "640x512"  # the app's camera (the command line's default is 1280x1024)


def app_defaults(environ=os.environ) -> dict:
    """The settings the app starts with: ``tc.resolution_px`` 640 x 512, or the server's
    ``PLANNER_RESOLUTION`` (320x256, say: a class on a small server, the browser tests).

    >>> app_defaults({"PLANNER_RESOLUTION": "320x256"})
    {'tc.resolution_px': (320, 256)}

    Raises
    ------
    InputError
        A value that is not a resolution the sensor can use.
    """
    text = environ.get("PLANNER_RESOLUTION", "").strip() or START_RESOLUTION
    try:
        values = parse_assignments([f"tc.resolution_px={text}"])
        build("tc", values)
    except InputError as exc:
        raise InputError(f"PLANNER_RESOLUTION={text!r}: {exc}") from None
    return values


try:
    APP_DEFAULTS, START_ERROR = app_defaults(), None
except InputError as exc:  # said by `make run` (main) and on every page
    APP_DEFAULTS, START_ERROR = app_defaults({}), f"{exc}; unset it or give WxH, e.g. 320x256"


def plan_name(part, chosen: Settings, seed: int) -> str:
    """The file name of the finished plan of ``part`` (placed) with the ``chosen`` settings
    (by those given) and ``seed``."""
    digest = hashlib.sha1(fingerprint().encode())
    digest.update(part.digest().encode())
    digest.update(repr((sorted(chosen.given.items()), int(seed))).encode())
    return f"{part.name}-{fingerprint()[:10]}-{digest.hexdigest()[:16]}.pkl"


def finished(part, world, chosen: Settings, seed: int = 0, folder: Path | None = FOLDER,
             spool: bool = True):
    """The finished plan of ``part`` in ``world`` (its scans spooled:
    :meth:`~core.feedback.loop.FeedbackLoop.spool_scans`; whole, every scan in memory, with
    ``spool`` False): read from ``folder`` if it holds it,
    else planned (f0, then Γ, Λ, g_k to the switch K) and written there. A process or thread
    that asks for a plan being planned waits for it on the plan's lock file, then reads it.
    ``folder`` None: no disk."""
    if folder is None:
        return _planned(part, world, chosen, seed, spool)
    path = Path(folder) / plan_name(part, chosen, seed)
    with locked(path):
        if (loop := read_kept(path)) is not None:
            return loop
        loop = _planned(part, world, chosen, seed, spool)
        write_atomic(path, pickle.dumps(loop, protocol=pickle.HIGHEST_PROTOCOL))
    prune_with_locks(path.parent)
    return loop


def _planned(part, world, chosen: Settings, seed: int, spool: bool):
    loop = FeedbackLoop(part, world, chosen, seed=seed)
    loop.run()
    if spool:
        loop.spool_scans()
    return loop


def app_start(name: str):
    """(Part placed, World) of the sample ``name`` as the app starts with it."""
    from core.model.samples import load_sample, placed_in_cell

    part, world = load_sample(name)
    return placed_in_cell(part, world, Settings.of(APP_DEFAULTS)), world


def main() -> int:
    from core.model.samples import sample_names

    if START_ERROR:
        print(f"error: {START_ERROR}", file=sys.stderr)
        return 2
    for name in sample_names():
        part, world = app_start(name)
        chosen = Settings.of(APP_DEFAULTS)
        path = FOLDER / plan_name(part, chosen, 0)
        if not path.is_file():
            print(f"planning {name} at the app's starting settings (once) ...", file=sys.stderr)
        finished(part, world, chosen, 0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
