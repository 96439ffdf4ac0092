"""Rows of integer keys (voxel indices, a face group beside them) grouped as one number each.

``np.unique(keys, axis=0)`` sorts the rows as structured records, field by field: 6.6 s for
1.5 million rows of three voxel indices. Packed into one int64 each, in the same order, the
rows sort as plain integers: 0.5 s, and the groups, their order and every first index are
the same.
"""

from __future__ import annotations

import math

import numpy as np


def packed_rows(keys) -> np.ndarray:
    """One int64 per row of ``keys`` (n, k) int, ordered as the rows are (lexicographically),
    so that ``np.unique`` over it groups and orders the rows as ``np.unique(keys, axis=0)``
    does.

    Each column is offset by its minimum and the row read as a number in the mixed radix of
    the columns' spans. Where those spans multiply past int64 (keys spread over more than
    about 10^18 cells), the rows are ranked by ``np.unique(keys, axis=0)`` itself: slower,
    the same answer.

    Examples
    --------
    >>> packed_rows([[0, 5], [-1, 7], [0, 4], [-1, 7]]).tolist()
    [5, 3, 4, 3]
    """
    keys = np.asarray(keys, np.int64)
    if keys.ndim != 2:
        raise ValueError("keys must be an (n, k) array")
    if len(keys) == 0 or keys.shape[1] == 0:
        return np.zeros(len(keys), np.int64)
    low = keys.min(axis=0)
    span = keys.max(axis=0) - low + 1
    if math.prod(int(s) for s in span) >= 2 ** 63:
        return np.unique(keys, axis=0, return_inverse=True)[1].ravel().astype(np.int64)
    flat = keys[:, 0] - low[0]
    for column in range(1, keys.shape[1]):
        flat = flat * span[column] + (keys[:, column] - low[column])
    return flat
