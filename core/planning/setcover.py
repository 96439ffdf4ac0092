"""A baseline to beat: greedy set cover over candidate viewpoints sampled around the part.

The standard formulation of the view-planning literature (Scott, Roth & Rivest 2003, "View
planning for automated three-dimensional object reconstruction and inspection"): candidates
look straight down the normals of surface samples at the standoff, in several rotations
about their axis; a measurability matrix (candidates x samples) is predicted; views are
taken greedily, each the one adding the most uncovered area. Not the main path: f0 is.
"""

from __future__ import annotations

import math

import numpy as np

from core.model.constraints import TaskConstraints
from core.planning.context import PlanContext
from core.planning.coverage import Surface, measurable_many
from core.planning.initial import rotate
from core.model.viewpoint import Viewpoint, looking_at


def farthest_points(points, count: int, seed: int = 0) -> np.ndarray:
    """(count,) int: indices of points (m, 3) spread evenly by farthest-point sampling (at
    most m; none of no points)."""
    if len(points) == 0 or count <= 0:
        return np.zeros(0, int)
    rng = np.random.default_rng(seed)
    chosen = [int(rng.integers(len(points)))]
    distance = np.linalg.norm(points - points[chosen[0]], axis=1)
    for _ in range(min(count, len(points)) - 1):  # one vectorised pass per chosen point
        chosen.append(int(np.argmax(distance)))
        distance = np.minimum(distance, np.linalg.norm(points - points[chosen[-1]], axis=1))
    return np.array(chosen)


def raised(direction, angle_deg: float) -> np.ndarray | None:
    """(3,) float: a viewing direction turned ``angle_deg`` toward looking straight down (the
    camera rises above the surface it looks at), or None for one that already looks within
    ``angle_deg`` of down or looks up."""
    axis = np.cross(direction, [0.0, 0.0, -1.0])
    if np.linalg.norm(axis) < 1e-6 or direction[2] > 0.5:
        return None
    if math.degrees(math.acos(np.clip(-direction[2], -1, 1))) <= angle_deg:
        return None
    return rotate(direction, axis / np.linalg.norm(axis), angle_deg)


def candidates(surf: Surface, tc: TaskConstraints, count: int = 300,
               rotations_deg=(0.0, 90.0), seed: int = 0, raise_deg=(30.0, 50.0)) -> list[Viewpoint]:
    """Candidate viewpoints: at S along the normals of ``count`` spread samples, rotated; and,
    for normals that do not face up, the same target seen from higher by ``raise_deg`` (a
    wall seen at an angle from above, where the arm and sensor keep clear of the table)."""
    index = np.flatnonzero(surf.expected)
    picked = index[farthest_points(surf.points[index], count, seed)]
    out = []
    for i in picked:
        directions = [-surf.normals[i]] + [d for d in (raised(-surf.normals[i], a)
                                                        for a in raise_deg) if d is not None]
        for direction in directions:
            base = looking_at(surf.points[i], direction, tc.standoff_mm, up=(0, 0, 1))
            for angle in rotations_deg:
                view = looking_at(surf.points[i], direction, tc.standoff_mm,
                                  up=rotate(base.up, base.direction, angle), id=len(out))
                if surf.fixture_z is None or view.position[2] >= surf.fixture_z:
                    out.append(view)
    return out


def greedy_cover(matrix: np.ndarray, weights: np.ndarray, target: float | None = None,
                 min_gain: float = 1e-3) -> list[int]:
    """Rows of a (c, n) bool matrix chosen greedily to cover the weighted columns.

    Stops when the covered weight reaches ``target`` (a fraction of the coverable weight
    when None: all of it), or when the best row adds under ``min_gain`` of the total.
    """
    total = float(weights.sum())
    coverable = float(weights[matrix.any(axis=0)].sum())
    goal = coverable if target is None else min(target * total, coverable)
    covered = np.zeros(matrix.shape[1], bool)
    chosen: list[int] = []
    gain_matrix = matrix.astype(np.float32) * weights.astype(np.float32)
    while float(weights[covered].sum()) < goal - 1e-9:  # one vectorised pass per chosen view
        gains = gain_matrix @ (~covered).astype(np.float32)
        best = int(np.argmax(gains))
        if gains[best] < min_gain * total:
            break
        chosen.append(best)
        covered |= matrix[best]
    return chosen


def set_cover_viewpoints(surf: Surface, ctx: PlanContext, target: float | None = None,
                         count: int = 300, seed: int = 0):
    """The baseline plan: greedy set cover of the candidates' predicted coverage.

    ``ctx.reach_test``, if set, keeps only the candidates the arm holds, as it holds them:
    the baseline of a plan that requires reach.

    Returns
    -------
    viewpoints : list of Viewpoint
    fraction : float
        Predicted coverage of the expected area (0..1).
    """
    views = candidates(surf, ctx.tc, count, seed=seed, raise_deg=())  # the literature's own set
    if ctx.reach_test is not None:
        views = [h for h in map(ctx.reach_test, views) if h is not None]
    weights = np.where(surf.expected, surf.weight, 0.0)
    matrix = measurable_many(surf, views, ctx)
    chosen = greedy_cover(matrix, weights, target)
    covered = matrix[chosen].any(axis=0) if chosen else np.zeros(len(weights), bool)
    return [views[i] for i in chosen], float(weights[covered].sum() / weights.sum())
