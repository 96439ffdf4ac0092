"""Finished plans kept on disk, so a server that starts (or starts again) has them at once.

A finished plan (:class:`~core.loop.FeedbackLoop` run to the switch K and slimmed) is named
by everything that made it: the code and sample data (:func:`fingerprint`), the part's mesh
and placement, the settings and the seed. A file is written under a temporary name and then
renamed, so a plan killed half-way leaves nothing that looks finished. The folder is bounded
(:func:`prune`): plans of other code or libraries go, and the least recently used beyond
:data:`MAX_BYTES`.

    .venv/bin/python -m core.plan_cache      # the sample parts at the app's starting settings
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import hashlib
import importlib.metadata
import os
import pickle
import sys
import tempfile
from pathlib import Path

from core.errors import InputError

ROOT = Path(__file__).resolve().parent.parent
FOLDER = ROOT / "out" / "plans"  # the app's cache of finished plans
START_RESOLUTION = "640x512"  # the app's camera (the command line's default is 1280x1024)
MAX_BYTES = 2 ** 30  # the folder's plans, newest read or written first (each 10-25 MB)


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
    from core import settings

    text = environ.get("PLANNER_RESOLUTION", "").strip() or START_RESOLUTION
    try:
        values = settings.parse_assignments([f"tc.resolution_px={text}"])
        settings.build("tc", values)
    except InputError as exc:
        raise InputError(f"PLANNER_RESOLUTION={text!r}: {exc}") from None
    return values


try:
    APP_DEFAULTS, START_ERROR = app_defaults(), None
except InputError as exc:  # said by `make run` (main) and on every page
    APP_DEFAULTS, START_ERROR = app_defaults({}), f"{exc}; unset it or give WxH, e.g. 320x256"


def library_versions() -> dict[str, str]:
    """The installed version of every library requirements.txt names ("absent" for one
    that is not installed): a plan depends on them as much as on our code."""
    names = [line.split("==")[0].split("[")[0].strip()
             for line in (ROOT / "requirements.txt").read_text().splitlines()
             if line.strip() and not line.lstrip().startswith("#")]
    out = {}
    for name in names:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "absent"
    return out


@functools.lru_cache(maxsize=1)
def fingerprint() -> str:
    """A digest of what plans come from: the code and sample data (``core/`` and
    ``sample_parts/``) and the libraries' versions (:func:`library_versions`); a plan
    cached by other code or other libraries is not read back."""
    digest = hashlib.sha1(repr(sorted(library_versions().items())).encode())
    for path in sorted([*ROOT.glob("core/**/*.py"), *ROOT.glob("sample_parts/*.*")]):
        digest.update(path.relative_to(ROOT).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def plan_name(part, values: dict, seed: int) -> str:
    """The file name of the finished plan of ``part`` (placed) with ``values`` and ``seed``."""
    digest = hashlib.sha1(fingerprint().encode())
    digest.update(part.digest().encode())
    digest.update(repr((sorted(values.items()), int(seed))).encode())
    return f"{part.name}-{fingerprint()[:10]}-{digest.hexdigest()[:16]}.pkl"


def prune(folder: Path, max_bytes: int = MAX_BYTES) -> list[Path]:
    """Delete the kept files in ``folder`` (finished plans, or :mod:`core.loop`'s setups)
    that cannot be read again (made by other code or other libraries: another
    :func:`fingerprint` in the name) and, of the rest, the least recently used beyond
    ``max_bytes`` in all; the deleted files, in that order."""
    current = f"-{fingerprint()[:10]}-"
    plans = sorted(Path(folder).glob("*.pkl"), key=lambda p: p.stat().st_mtime, reverse=True)
    stale = [p for p in plans if current not in p.name]
    kept, total = [], 0
    for path in (p for p in plans if current in p.name):
        total += path.stat().st_size
        kept.append((path, total))
    gone = stale + [path for path, running in kept[1:] if running > max_bytes]
    for path in gone:
        path.unlink(missing_ok=True)
    return gone


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in its folder and a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part",
                                         dir=path.parent)
    try:
        with os.fdopen(handle, "wb") as out:
            out.write(data)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def read_kept(path: Path):
    """The object pickled in ``path``, which is marked used now (the last to be pruned); None
    if there is none, or if it cannot be read (cut short, or written by other library
    versions: then the file is deleted, and the caller computes it again)."""
    if not path.is_file():
        return None
    try:
        kept = pickle.loads(path.read_bytes())
        os.utime(path)
        return kept
    except Exception:
        path.unlink(missing_ok=True)
        return None


@contextlib.contextmanager
def held(path: Path):
    """Hold the lock file beside ``path`` (``path`` with the suffix .lock) for the ``with``
    block: one process or thread at a time computes what ``path`` is to hold, and the others
    wait, then read it. Yields whether it holds the lock: a folder that cannot be written
    (read-only, full) has no lock file, and nothing is held."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        lock = open(path.with_suffix(".lock"), "w")
    except OSError:
        yield False
        return
    with lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        yield True


def prune_with_locks(folder: Path, max_bytes: int = MAX_BYTES) -> list[Path]:
    """:func:`prune`, and the lock files (:func:`held`) of the files it deleted."""
    gone = prune(folder, max_bytes)
    for path in gone:
        path.with_suffix(".lock").unlink(missing_ok=True)
    return gone


def finished(part, world, values: dict, seed: int = 0, folder: Path | None = FOLDER,
             slim: bool = True):
    """The finished plan of ``part`` in ``world`` (slimmed: :meth:`~core.loop.FeedbackLoop.
    slim`; whole, every scan kept, with ``slim`` False): read from ``folder`` if it holds it,
    else planned (f0, then Γ, Λ, g_k to the switch K) and written there. A process or thread
    that asks for a plan being planned waits for it on the plan's lock file, then reads it.
    ``folder`` None: no disk."""
    if folder is None:
        return _planned(part, world, values, seed, slim)
    path = Path(folder) / plan_name(part, values, seed)
    with held(path):
        if (loop := read_kept(path)) is not None:
            return loop
        loop = _planned(part, world, values, seed, slim)
        write_atomic(path, pickle.dumps(loop, protocol=pickle.HIGHEST_PROTOCOL))
    prune_with_locks(path.parent)
    return loop


def _planned(part, world, values: dict, seed: int, slim: bool):
    from core.loop import FeedbackLoop

    loop = FeedbackLoop(part, world, dict(values), seed=seed)
    loop.run()
    if slim:
        loop.slim()
    return loop


def app_start(name: str):
    """(Part placed, World) of the sample ``name`` as the app starts with it."""
    from core.samples import load_sample, placed_in_cell

    part, world = load_sample(name)
    return placed_in_cell(part, world, APP_DEFAULTS), world


def main() -> int:
    from core.samples import sample_names

    if START_ERROR:
        print(f"error: {START_ERROR}", file=sys.stderr)
        return 2
    for name in sample_names():
        part, world = app_start(name)
        path = FOLDER / plan_name(part, APP_DEFAULTS, 0)
        if not path.is_file():
            print(f"planning {name} at the app's starting settings (once) ...", file=sys.stderr)
        finished(part, world, APP_DEFAULTS, 0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
