"""Compiled per-pixel code: how numba compiles it, and how a kernel runs over pixels on threads.

Each formula of the instrument is written once, as a scalar function compiled by :func:`jit`.
Γ's kernels call it inside their loops over pixels; :func:`ufunc` turns the same source into a
numpy ufunc for callers that hold arrays (the planner, the tests). Compiled code is cached
on disk, so the compile cost is paid once per machine (and again after the source changes).
"""

from __future__ import annotations

import concurrent.futures
import hashlib
import os
from pathlib import Path

import numba
import numpy as np

THREADS = max(1, min(4, os.cpu_count() or 1))
_POOL = concurrent.futures.ThreadPoolExecutor(THREADS, thread_name_prefix="kernel")


def _cache_dir() -> str:
    """numba's cache folder, named for the source of every module with compiled code.

    A kernel has the scalar formulas it calls from other modules compiled into it, and numba
    checks only the kernel's own file for changes; a folder per source version keeps a
    changed formula from running stale.
    """
    here = Path(__file__).parent
    digest = hashlib.sha1(Path(__file__).read_bytes())
    for path in sorted(here.rglob("*.py")):
        if b"core.compiled" in (source := path.read_bytes()):
            digest.update(source)
    return os.path.join(numba.config.CACHE_DIR or here / "__pycache__",
                        f"numba-{digest.hexdigest()[:12]}")


numba.config.CACHE_DIR = _cache_dir()


def jit(function):
    """Compile ``function`` (nopython, cached, releasing the GIL, numpy's float semantics:
    a division by zero gives inf or NaN, as it does for arrays)."""
    return numba.njit(cache=True, nogil=True, error_model="numpy")(function)


def ufunc(scalar, arguments: int, result=numba.float64):
    """A numpy ufunc of the compiled scalar function ``scalar`` (float64 in, ``result`` out)."""
    return numba.vectorize([result(*[numba.float64] * arguments)], cache=True)(scalar.py_func)


def in_ranges(kernel, n: int, *arguments) -> None:
    """Run ``kernel(start, stop, *arguments)`` over [0, n) in one range per thread.

    The kernel writes its results into arrays among ``arguments``, each range its own rows,
    so the result does not depend on how many threads there are.
    """
    bounds = np.linspace(0, n, THREADS + 1).astype(np.int64)
    if THREADS == 1 or n < 20_000:  # too little work to share
        kernel(0, n, *arguments)
        return
    for done in [_POOL.submit(kernel, bounds[k], bounds[k + 1], *arguments)
                 for k in range(THREADS)]:
        done.result()


def run_all(jobs) -> list:
    """Run callables ``jobs`` on the kernel threads; their results in order."""
    return [done.result() for done in [_POOL.submit(job) for job in jobs]]
