"""Freed memory goes back to the system after heavy work (core/memory.py)."""

import threading

import numpy as np
import psutil

from core import memory


def test_trim_returns_what_a_thread_freed_to_the_system():
    # 200 MB in 100 kB arrays (below glibc's mmap threshold: from a heap arena), made in a
    # thread as a session's script is; every 50th is kept, so the heap cannot simply shrink
    kept = []

    def work():
        arrays = [np.ones(100_000 // 8) for _ in range(2_000)]
        kept.extend(arrays[::50])

    process = psutil.Process()
    memory.trim()  # what earlier tests freed is given back first, so the work takes new pages
    before = process.memory_info().rss
    thread = threading.Thread(target=work)
    thread.start()
    thread.join()
    held = process.memory_info().rss - before
    assert held > 150e6  # the freed arrays' pages stay with the process
    assert memory.trim()
    after = process.memory_info().rss - before
    assert after < 0.3 * held, (held / 1e6, after / 1e6)
    assert sum(a.nbytes for a in kept) == 40 * 100_000  # what is still in use stays
