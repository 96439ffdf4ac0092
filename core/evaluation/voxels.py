"""Rows of integer keys (voxel indices, a face group beside them) grouped as one number each,
and points thinned to one per cell of a grid (:func:`grid_cells`).

``np.unique(keys, axis=0)`` sorts the rows as structured records, field by field. Packed
into one int64 each, in the same order, the rows sort as plain integers, over ten times
faster, and the groups, their order and every first index are the same. Only the inverse
wanted (:func:`grouped`), a stable sort of the packed rows does better still: points come
in scan order, in long runs of nearby voxels, which the stable sort (timsort) merges where
``np.unique``'s quicksort sorts them from scratch.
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


def grouped(keys) -> np.ndarray:
    """(n,) int64: each row's group among the distinct rows of ``keys`` (n, k) int, the groups
    numbered as the distinct rows sort (lexicographically):
    ``np.unique(keys, axis=0, return_inverse=True)[1]``, by a stable sort of
    :func:`packed_rows`.

    Examples
    --------
    >>> grouped([[0, 5], [-1, 7], [0, 4], [-1, 7]]).tolist()
    [2, 0, 1, 0]
    """
    flat = packed_rows(keys)
    order = np.argsort(flat, kind="stable")
    ordered = flat[order]
    starts = np.empty(len(flat), np.int64)
    starts[:1] = 1
    np.not_equal(ordered[1:], ordered[:-1], out=starts[1:])
    inverse = np.empty(len(flat), np.int64)
    inverse[order] = np.cumsum(starts) - 1
    return inverse


def grid_cells(points, cell_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """The cells of side ``cell_mm`` of ``points`` (m, 3) mm, numbered from 0 in the order of
    their first point: one point per cell (``points[first]``, in the points' order) stands
    for its cell.

    Returns
    -------
    cell : (m,) int
        The cell of each point.
    first : (c,) int
        Each cell's first point (its index in ``points``), in cell order: ascending.

    Examples
    --------
    >>> cell, first = grid_cells(np.array([[0.5, 0, 0], [3.0, 0, 0], [0.9, 0.2, 0]]), 2.0)
    >>> cell.tolist(), first.tolist()
    ([0, 1, 0], [0, 1])
    """
    key = packed_rows(np.floor(np.asarray(points, float).reshape(-1, 3) / cell_mm)
                      .astype(np.int64))
    _, first, cell = np.unique(key, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty(len(first), int)
    rank[order] = np.arange(len(first))
    return rank[cell.ravel()], first[order]
