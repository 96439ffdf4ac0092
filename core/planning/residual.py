"""f0's second step: the views that measure what the bounding-box tiles leave unmeasured.

The tiles of f0 (Fig 4) look straight down their patches' mean normals. What those views
leave unmeasured but some admissible view could measure (a pocket's walls, a bore, faces too
oblique for their patch) is covered by one greedy weighted set cover over views aimed at it:

1. **Anchors.** The residual samples are binned in cubes of half the field's shorter side
   and, in each cube, by normal direction (a fixed cover of the sphere); each bin's anchor is
   its sample nearest the bin's centroid, with the bin's mean normal. A bin of under
   ANCHOR_SHARE of what a view must add (``stop_share`` of the expected area) gets no candidates
   of its own: its samples are scored by those of the bins around it.
2. **Candidates.** For each anchor, views from the standoff along the directions of a fixed
   SPHERE_STEP_DEG cover of the sphere within CONE_SHARE·θ2 of its normal (and the normal
   itself), each in the four rolls of :data:`~core.planning.cone.ROLLS_DEG`, none below the
   fixture plane; judged on the residual samples within the field's half diagonal of the
   anchor, one sample per cell of THIN sample spacings standing for its cell, one ray batch
   per anchor.
3. **Cover.** Greedy on the sparse candidates x samples matrix: the candidate that adds most
   residual area, the first of the best few that the arm holds (:meth:`PlanContext.pick`),
   re-predicted on the whole residual as held; until what is left is under ``stop_share`` of
   the expected area, or no candidate adds that much.

Fixed directions and fixed cubes, not the triangles: the same part tessellated finer gets the
same candidates, and the count of views grows with the residual area and its directions.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse
import scipy.spatial

from core.model.constraints import TaskConstraints
from core.planning.cone import ROLLS_DEG, ups
from core.planning.context import PlanContext
from core.planning.coverage import Surface, measurable, measurable_many
from core.planning.patches import _fibonacci
from core.model.viewpoint import Viewpoint
from core.evaluation.voxels import grid_cells, grouped

SPHERE_STEP_DEG = 15.0  # spacing of the candidate directions
GROUP_STEP_DEG = 30.0  # spacing of the normal bins that anchors are grouped by
CONE_SHARE = 0.9  # candidate directions lie within this share of θ2 of the anchor's normal
BEST_FEW = 24  # candidates offered to the arm per choice, best first
CUBE_SHARE = 0.5  # anchors' cubes: this share of the field's shorter side
ANCHOR_SHARE = 0.25  # bins under this share of a view's least gain get no candidates of their own
THIN = 2.0  # candidates are scored on one sample per cell of this many sample spacings


def sphere_cover(step_deg: float) -> np.ndarray:
    """(k, 3) float: unit directions spread evenly over the sphere about ``step_deg`` apart.

    >>> len(sphere_cover(15.0))
    183
    """
    return _fibonacci(max(12, round(4 * math.pi / math.radians(step_deg) ** 2)))


def anchors(points, normals, weights, cube_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Anchors of samples ``points`` (m, 3) mm with unit ``normals`` (m, 3) and ``weights``
    (m,) mm²: one per cube of side ``cube_mm`` and normal bin (:data:`GROUP_STEP_DEG`).

    Returns
    -------
    index : (a,) int
        The anchors, as rows of ``points``: each bin's sample nearest its weighted centroid.
    normal : (a, 3) float
        Each bin's unit weighted mean normal.
    area : (a,) float
        Each bin's weight (mm²).
    """
    bins = np.argmax(normals @ sphere_cover(GROUP_STEP_DEG).T, axis=1)
    key = np.column_stack([np.floor(points / cube_mm).astype(np.int64), bins])
    group = grouped(key)
    total = np.bincount(group, weights)
    centroid = np.column_stack([np.bincount(group, weights * points[:, j]) for j in range(3)])
    normal = np.column_stack([np.bincount(group, weights * normals[:, j]) for j in range(3)])
    centroid /= total[:, None]
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    distance = np.linalg.norm(points - centroid[group], axis=1)
    order = np.lexsort((distance, group))  # by group, nearest first
    first = order[np.r_[0, np.flatnonzero(np.diff(group[order])) + 1]]
    return first, normal[group[first]], total[group[first]]


def aimed_views(target, normal, tc: TaskConstraints, fixture_z: float | None = None,
                **kwargs) -> list[Viewpoint]:
    """Views of ``target`` (3,) mm from the standoff along the normal (3,) and the
    :func:`sphere_cover` directions within CONE_SHARE·θ2 of it, in each roll of ROLLS_DEG;
    none whose camera is below ``fixture_z`` (mm). ``kwargs`` go to each Viewpoint.

    >>> len(aimed_views([0, 0, 0], [0, 0, 1], TaskConstraints()))
    156
    """
    normal = np.asarray(normal, float) / np.linalg.norm(normal)
    sphere = sphere_cover(SPHERE_STEP_DEG)
    within = sphere[sphere @ normal >= math.cos(math.radians(CONE_SHARE * tc.theta2_deg))]
    directions = -np.vstack([normal, within])
    positions = np.asarray(target, float) - tc.standoff_mm * directions
    keep = np.ones(len(directions), bool) if fixture_z is None else positions[:, 2] >= fixture_z
    directions, positions = directions[keep], positions[keep]
    up = ups(directions)
    side = np.cross(directions, up)
    out = []
    for roll in np.radians(ROLLS_DEG):  # four rolls, each over all directions
        turned = math.cos(roll) * up + math.sin(roll) * side
        out += [Viewpoint(p, d, u, standoff_mm=tc.standoff_mm, **kwargs)
                for p, d, u in zip(positions, directions, turned)]
    return out


def candidate_matrix(surf: Surface, index, ctx: PlanContext, min_area_mm2: float = 0.0):
    """The candidates aimed at the anchors of samples ``index`` (m,) int and what each is
    predicted to measure of them, judged on one sample per cell of THIN x the samples'
    spacing (each standing for its cell). Anchors whose bins hold under ``min_area_mm2``
    get no candidates of their own.

    Returns
    -------
    views : list of Viewpoint
        ``cause="initial"``, ``k=0``.
    matrix : scipy.sparse.csr_matrix, (len(views), c) bool
        Each view's predicted measurement of the cells' samples within the field's half
        diagonal of its anchor (:func:`~core.planning.coverage.measurable_many`, a batch
        per anchor).
    cell : (m,) int
        The cell (column of ``matrix``) of each of ``index``.
    """
    tc, points = ctx.tc, surf.points[index]
    chosen, normals, area = anchors(points, surf.normals[index], surf.weight[index],
                                    CUBE_SHARE * min(tc.fov_mm))
    big = area >= min_area_mm2
    chosen, normals = chosen[big], normals[big]
    cell, first = grid_cells(points, THIN * surf.spacing_mm)
    tree = scipy.spatial.cKDTree(points[first])
    reach = 0.5 * math.hypot(*tc.fov_mm)
    views, rows, columns = [], [], []
    for a, normal in zip(chosen, normals):  # one ray batch per anchor
        aimed = aimed_views(points[a], normal, tc, surf.fixture_z, k=0, cause="initial")
        near = np.asarray(tree.query_ball_point(points[a], reach), int)
        row, column = np.nonzero(measurable_many(surf, aimed, ctx, index[first[near]]))
        rows.append(row + len(views))
        columns.append(near[column])
        views += aimed
    rows, columns = (np.concatenate(x) if x else np.zeros(0, int) for x in (rows, columns))
    matrix = scipy.sparse.csr_matrix((np.ones(len(rows), bool), (rows, columns)),
                                     shape=(len(views), len(first)))
    return views, matrix, cell


def residual_viewpoints(surf: Surface, index, ctx: PlanContext, stop_share: float = 0.01,
                        limit: int = 400) -> tuple[list[Viewpoint], np.ndarray]:
    """Greedy weighted set cover of the residual samples ``index`` (m,) int by views aimed at
    them (the module's steps 1-3).

    Parameters
    ----------
    ctx : PlanContext
        What the views are predicted with, and the arm's reach test; without
        ``ctx.require_reach``, a view the arm holds none of the best few of is taken unheld
        (a sensor-only study).
    stop_share : float
        Stop when the residual left, or the best candidate's gain, is under this share of
        the expected area.
    limit : int
        At most this many views.

    Returns
    -------
    views : list of Viewpoint
        As the arm holds them, in the order chosen.
    matrix : (len(views), n) bool
        What each is predicted to measure of the whole surface (of ``index`` and beyond).
    """
    index = np.asarray(index, int)
    total = float(surf.weight[surf.expected].sum())
    left = np.where(surf.expected[index], surf.weight[index], 0.0)
    if not len(index) or left.sum() < stop_share * total:
        return [], np.zeros((0, len(surf.points)), bool)
    views, matrix, cell = candidate_matrix(surf, index, ctx, ANCHOR_SHARE * stop_share * total)
    alive = np.ones(len(views), bool)
    chosen, rows = [], []

    def seen(view):
        return measurable(surf, view, ctx, index)

    while left.sum() >= stop_share * total and len(chosen) < limit and alive.any():
        gains = np.where(alive, matrix @ np.bincount(cell, left, matrix.shape[1]), -1.0)
        best = np.argsort(-gains, kind="stable")[:BEST_FEW]
        best = best[gains[best] >= stop_share * total]
        if not len(best):
            break
        held = ctx.pick([(gains[i], views[i]) for i in best], lambda v: float(seen(v) @ left))
        if held is None:  # the arm holds none of these: the next best few
            alive[best] = False
            continue
        whole = measurable(surf, held, ctx)
        row = whole[index]
        # the held view is one of these, maybe rolled: its direction is done with
        same = [np.allclose(views[i].position, held.position) for i in best]
        alive[best[same]] = False
        if row @ left <= 0:
            continue
        chosen.append(held)
        rows.append(whole)
        left[row] = 0.0
    return chosen, (np.array(rows) if rows else np.zeros((0, len(surf.points)), bool))
