"""Tours through configurations: nearest neighbour, then 2-opt and or-opt on a move's cost
(joint travel or time)."""

from __future__ import annotations


import numpy as np


def tour(joints_deg, cost=None) -> tuple[list[int], float]:
    """Order configurations (m, nq) deg into a tour from the first: nearest neighbour, then
    2-opt (reverse a stretch) and or-opt (move a stretch of one to three elsewhere, either
    way round) until neither shortens it. ``cost`` (m, m) is a move's cost (e.g. its time,
    :func:`core.robot.cycle_time.time_matrix`); by default its joint travel, the largest joint
    change (deg, as the joints move together). Returns the order and its total cost.

    >>> tour(np.outer([0.0, 30, 10, 20], np.ones(6)))
    ([0, 2, 3, 1], 30.0)
    """
    q = np.asarray(joints_deg, float)
    if len(q) == 0:
        return [], 0.0
    if cost is None:
        cost = np.abs(q[:, None, :] - q[None, :, :]).max(axis=2)  # (m, m) pairwise moves
    cost = np.asarray(cost, float)
    order, left = [0], set(range(1, len(q)))
    while left:  # one pass per configuration
        nxt = min(left, key=lambda j: (cost[order[-1], j], j))
        order.append(nxt)
        left.remove(nxt)

    while (change := _best_change(order, cost)) is not None:  # the best change, until none
        order = change
    return order, float(cost[order[:-1], order[1:]].sum()) if len(order) > 1 else 0.0


def _best_change(order: list[int], cost: np.ndarray) -> list[int] | None:
    """The tour one 2-opt or or-opt change from ``order`` (its first stop kept first) that
    shortens it most, by the change's cost alone (``cost`` symmetric); None if none does."""
    o = np.asarray(order)
    n = len(o)
    after = np.append(cost[o[:-1], o[1:]], 0.0)  # (n,) the edge out of each stop (none last)
    best, change = -1e-9, None
    # 2-opt, the stretch i..j reversed: edges (i-1, i) and (j, j+1) become (i-1, j), (i, j+1)
    i, j = np.triu_indices(n, 1)
    keep = i >= 1
    i, j = i[keep], j[keep]
    nxt = np.where(j + 1 < n, o[np.minimum(j + 1, n - 1)], -1)
    gain = (cost[o[i - 1], o[i]] + after[j]
            - cost[o[i - 1], o[j]] - np.where(nxt >= 0, cost[o[i], np.maximum(nxt, 0)], 0.0))
    if len(gain) and gain.max() > -best:
        k = int(np.argmax(gain))
        best = -gain[k]
        change = order[:i[k]] + order[i[k]:j[k] + 1][::-1] + order[j[k] + 1:]
    # or-opt: a stretch of one to three taken out and put back elsewhere, either way round
    for size in (1, 2, 3):
        for start in range(1, n - size + 1):
            stretch = order[start:start + size]
            rest = order[:start] + order[start + size:]
            r = np.asarray(rest)
            before, beyond = o[start - 1], (o[start + size] if start + size < n else -1)
            removed = cost[before, stretch[0]] + (after[start + size - 1] if beyond >= 0 else 0.0)
            removed -= cost[before, beyond] if beyond >= 0 else 0.0
            at = np.arange(1, len(rest) + 1)  # put in before rest[at] (at len(rest): last)
            old = np.append(cost[r[:-1], r[1:]], 0.0)
            has_next = at < len(rest)
            follow = r[np.minimum(at, len(rest) - 1)]
            for first, last, piece in ((stretch[0], stretch[-1], stretch),
                                       (stretch[-1], stretch[0], stretch[::-1])):
                added = (cost[r[at - 1], first] + np.where(has_next, cost[last, follow], 0.0)
                         - old[at - 1])
                gain = removed - added
                gain[at == start] = 0.0  # back where it was
                k = int(np.argmax(gain))
                if gain[k] > -best:
                    best = -gain[k]
                    change = rest[:at[k]] + piece + rest[at[k]:]
    return change
