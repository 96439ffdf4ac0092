"""Λ (Eqn 2.14, Fig 8): the viewpoint evaluator, judging the fused cloud Pc against M.

From the scans so far and the planner's model of M (its area samples) it finds what is
covered, the holes and their causes (the defect maps IS, IR and IA of Eqn 2.6-2.7), the hole
fraction u_k, the measurement change v_k, the cost Q = |w·u_k + j·v_k| (Eqn 2.18) and the
deviation σ of Table 1. It reads the scans' points and the sensor's own cause maps, never the
world's truth.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import open3d as o3d
import scipy.sparse
import scipy.sparse.csgraph
import scipy.spatial

from core import sensor as instrument
from core.constraints import TaskConstraints
from core.planning.coverage import Surface, sample_graph, unoccluded
from core.scanner import (BACKGROUND, GLARE, GRAZING, LOW_CONTRAST, OUT_OF_FOCUS, SHADOW,
                          VALID, Scan)
from core.sensor import SensorConfig
from core.viewpoint import sensor_frame

DEFECTS = ("shadow", "reflection", "inaccuracy", "uncovered")
OFFSET_MM = 2.0  # farther from the CAD surface than any as-built deviation this tool expects
SPREAD_POINTS = 50_000  # points of a scan the measured spread is pooled from
# the sensor's cause of a lost pixel -> the defect class g_k answers it with
DEFECT_OF_CAUSE = {SHADOW: "shadow", GRAZING: "shadow", GLARE: "reflection",
                   LOW_CONTRAST: "inaccuracy", OUT_OF_FOCUS: "uncovered",
                   BACKGROUND: "uncovered"}


@dataclasses.dataclass(frozen=True)
class Hole:
    """A connected uncovered region of the measurable surface.

    Attributes
    ----------
    samples : (m,) int
        Its surface samples (indices into the planner's Surface).
    boundary : (b,) int
        Its samples next to covered ones: the defect map points of Eqn 2.6-2.7.
    area_mm2 : float
    cause : str
        One of DEFECTS, from the cause maps of the scans that looked there ("uncovered" when
        none had it in view).
    """

    samples: np.ndarray
    boundary: np.ndarray
    area_mm2: float
    cause: str


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """What Λ reports for iteration k.

    Attributes
    ----------
    covered : (n,) bool
        Surface samples with valid points on them.
    sigma_mm : (n,) float
        Per sample, the σ of the fused surface there: the scans that measured it combined as
        (Σ_scans 1/σ_scan²)^-1/2, σ_scan = (mean of 1/σ² over that scan's points in the
        sample's cell)^-1/2, a typical point σ that good points dominate; inf where uncovered.
    height_mm : (n,) float
        Per sample, the σ-weighted mean offset of its points along the normal (NaN uncovered).
    change_mm : (n,) float
        Per sample, how far the fused surface moved since the previous iteration where new
        points fell on it (NaN where it was not re-measured, and at k = 0).
    holes : list of Hole
    inaccurate : (n,) bool
        The inaccuracy map IA: covered samples whose σ exceeds the accuracy target, or
        whose fused surface moved by more than it since the previous iteration (the clouds
        there disagree, as the paper's error evaluator compares them).
    defect_points : dict of str -> (m, 3) float
        IS ("shadow"), IR ("reflection"), IA ("inaccuracy") and "uncovered" points (mm).
    u : float
        Hole area over the measurable area (u_k).
    v_mm : float
        v_k: the RMS change of the fused surface since the previous iteration, over the area
        the new scans re-measured (0 if they re-measured none); at k = 0, σ.
    q : float
        |w·u + j·v| (Eqn 2.18).
    sigma : float
        Table 1's σ: the RMS, over the covered area, of the fused surface's per-sample σ.
    points : int
        Points in Pc.
    measurable_area_mm2, hole_area_mm2, covered_area_mm2 : float
    measured_sigma_mm : float
        The measured σ: the points' spread about the fused surface (:func:`measured_spread`).
    """

    covered: np.ndarray
    sigma_mm: np.ndarray
    height_mm: np.ndarray
    change_mm: np.ndarray
    holes: list
    inaccurate: np.ndarray
    defect_points: dict
    u: float
    v_mm: float
    q: float
    sigma: float
    points: int
    measurable_area_mm2: float
    hole_area_mm2: float
    covered_area_mm2: float
    measured_sigma_mm: float = float("nan")

    def defect_counts(self) -> dict[str, int]:
        """Holes per defect class, and the inaccurate region as one entry."""
        counts = {d: 0 for d in DEFECTS}
        for hole in self.holes:
            counts[hole.cause] += 1
        counts["inaccuracy"] += int(self.inaccurate.any())
        return counts


def contribution(surf: Surface, scan: Scan, radius_mm: float, tree=None) -> np.ndarray:
    """(6, n) float: one scan's share of the fused surface per sample.

    Rows: Σ over the scan's points in the cell of 1/σ² divided by their count (the scan's
    mean inverse variance there), Σ 1/σ², Σ offset/σ² (offset along the sample's normal);
    then, for the measured spread, the count, Σ d and Σ d² of up to SPREAD_POINTS of its
    points, d the point's signed distance to M (unweighted).
    Each point goes to its nearest surface sample if that lies within ``radius_mm``, on the
    same face: its offset along the sample's normal under ``OFFSET_MM`` and its own normal
    (the sensor's estimate, where it has one) within 45° of the sample's. Points just across
    an edge are so kept from bending the fused surface of the face next to it.
    """
    n = len(surf.points)
    out = np.zeros((6, n))
    if len(scan.points) == 0:
        return out
    tree = tree or scipy.spatial.cKDTree(surf.points)
    distance, nearest = tree.query(scan.points, distance_upper_bound=radius_mm, workers=-1)
    hit = np.flatnonzero(np.isfinite(distance))
    cell = nearest[hit]
    offset = np.einsum("ij,ij->i", scan.points[hit] - surf.points[cell], surf.normals[cell])
    agree = np.einsum("ij,ij->i", np.nan_to_num(scan.normals[hit]), surf.normals[cell])
    same_face = (np.abs(offset) < OFFSET_MM) & ((agree > 0.7) | np.isnan(scan.normals[hit, 0]))
    hit, cell, offset = hit[same_face], cell[same_face], offset[same_face]
    w = 1.0 / scan.sigma_mm[hit].astype(float) ** 2
    count = np.bincount(cell, minlength=n)
    out[1] = np.bincount(cell, w, minlength=n)
    out[0] = out[1] / np.maximum(count, 1)
    out[2] = np.bincount(cell, w * offset, minlength=n)
    # the measured spread: each point's signed distance to M itself (not to the sample's
    # tangent plane, which a curved face would bend away from), on a spread-out subsample
    pick = np.arange(0, len(hit), max(1, len(hit) // SPREAD_POINTS))
    closest = surf.scene.compute_closest_points(
        o3d.core.Tensor(scan.points[hit[pick]].astype(np.float32)))
    gap = scan.points[hit[pick]] - closest["points"].numpy()
    side = np.einsum("ij,ij->i", gap, surf.mesh.face_normals[
        closest["primitive_ids"].numpy().astype(np.int64)])
    distance = np.linalg.norm(gap, axis=1) * np.where(side < 0, -1.0, 1.0)
    out[3] = np.bincount(cell[pick], minlength=n)
    out[4] = np.bincount(cell[pick], distance, minlength=n)
    out[5] = np.bincount(cell[pick], distance ** 2, minlength=n)
    return out


def fuse(surf: Surface, scans: list[Scan], radius_mm: float, cache: dict | None = None):
    """Per sample: covered, fused σ and σ-weighted height of the points of all scans, and the
    sums of the measured spread (count, Σ offset, Σ offset²; rows of (3, n)).

    A scan's :func:`contribution` is kept in ``cache`` (by the scan's identity), so each scan
    is matched to the samples once however many iterations follow.
    """
    cache = {} if cache is None else cache
    tree = None
    total = np.zeros((6, len(surf.points)))
    for scan in scans:  # one vectorised pass per scan not seen before
        if id(scan) not in cache:
            tree = tree or scipy.spatial.cKDTree(surf.points)
            cache[id(scan)] = (scan, contribution(surf, scan, radius_mm, tree))
        total += cache[id(scan)][1]
    inv_var, weight_sum, height_sum = total[:3]
    covered = inv_var > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma = np.where(covered, 1.0 / np.sqrt(inv_var), np.inf)
        height = np.where(covered, height_sum / weight_sum, np.nan)
    return covered, sigma, height, total[3:]


def measured_spread(surf: Surface, sums) -> float:
    """The measured σ (mm): the spread of the points about the fused surface, pooled over the
    expected samples with two points or more, sqrt(Σ_s Σ_i (d_i − d̄_s)² / Σ_s (n_s − 1)),
    d the points' signed distances to M (``sums``: count, Σ d, Σ d² per sample); the paper's
    "standard deviation of points all over the point cloud", where Table 1's σ is the
    model's. NaN with too few points.

    It holds the noise the data show, and the disagreement of overlapping scans (the robot's
    pose error between views), which the model's σ does not."""
    count, total, squares = sums
    use = surf.expected & (count >= 2)
    if not use.any():
        return float("nan")
    residual = squares[use] - total[use] ** 2 / count[use]
    return float(np.sqrt(max(residual.sum(), 0.0) / (count[use] - 1).sum()))


def hole_causes(surf: Surface, samples: np.ndarray, scans: list[Scan], tc: TaskConstraints,
                sensor: SensorConfig) -> np.ndarray:
    """(m,) int: per hole sample, the sensor's most frequent verdict among scans that looked.

    A scan looked at a sample when the sample falls in its image and no part of M stands
    between (a ray test on M); its verdict is the cause map's code at that pixel. -1 where no
    scan looked.
    """
    votes = np.zeros((len(samples), 7), int)
    cam = instrument.camera(tc)
    for scan in scans:  # one vectorised projection per scan
        pose = sensor_frame(scan.viewpoint)
        u, v, depth = instrument.project(surf.points[samples], pose, cam)
        inside = (depth > 0) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
        index = np.flatnonzero(inside)
        if len(index) == 0:
            continue
        seen = unoccluded(surf.scene, surf.points[samples[index]],
                           np.broadcast_to(pose[:3, 3], (len(index), 3)))
        index = index[seen]
        code = scan.causes[v[index].astype(int), u[index].astype(int)]
        np.add.at(votes, (index, code), 1)
    votes[:, VALID] = 0  # a valid pixel there gave points elsewhere (an edge): not a cause
    return np.where(votes.sum(axis=1) > 0, np.argmax(votes, axis=1), -1)


def evaluate(surf: Surface, measurable: np.ndarray, scans: list[Scan], tc: TaskConstraints,
             sensor: SensorConfig, previous: Evaluation | None = None, *, w: float = 1.0,
             sigma_target_mm: float = 0.1, radius_mm: float | None = None,
             graph: scipy.sparse.csr_matrix | None = None, cache: dict | None = None
             ) -> Evaluation:
    """Λ (Eqn 2.14): judge the fused cloud Pc of ``scans`` against M.

    Parameters
    ----------
    surf : Surface
        The planner's samples of M (mm, base frame).
    measurable : (n,) bool
        Samples some admissible viewpoint could measure (the planner's prediction).
    scans : list of Scan
        Γ's output for every viewpoint of V so far; points in the base frame (nominal poses).
    tc : TaskConstraints
    sensor : SensorConfig
    previous : Evaluation, optional
        Λ of iteration k − 1, for v_k.
    w : float
        The weight of u_k in Q (mm).
    sigma_target_mm : float
        Accuracy target: covered samples with a larger fused σ form the inaccuracy map IA.
    radius_mm : float, optional
        How far a point may lie from a sample to cover it; default 1.5 x the sample spacing.
    graph : sparse matrix, optional
        :func:`sample_graph`, if already built.
    cache : dict, optional
        Kept between calls, it spares matching a scan's points to the samples again.

    Returns
    -------
    Evaluation
    """
    spacing = surf.spacing_mm
    radius = radius_mm or 1.5 * spacing
    graph = graph if graph is not None else sample_graph(surf, 2.0 * spacing)
    covered, sigma, height, sums = fuse(surf, scans, radius, cache)
    wanted = measurable & surf.expected
    missing = wanted & ~covered

    # holes: connected uncovered measurable samples, each with its cause and boundary
    holes = []
    index = np.flatnonzero(missing)
    if len(index):
        sub = graph[index][:, index]
        count, label = scipy.sparse.csgraph.connected_components(sub, directed=False)
        causes = hole_causes(surf, index, scans, tc, sensor)
        near_covered = np.asarray(graph[index][:, np.flatnonzero(covered)].sum(axis=1)).ravel() > 0
        area = np.bincount(label, surf.weight[index], minlength=count)
        votes = np.zeros((count, 7), int)
        looked = causes >= 0
        np.add.at(votes, (label[looked], causes[looked]), 1)
        defect_of = np.array([DEFECT_OF_CAUSE.get(c, "uncovered") for c in range(7)])
        cause = np.where(votes.sum(axis=1) > 0, defect_of[votes.argmax(axis=1)], "uncovered")
        order = np.argsort(label, kind="stable")
        groups = np.split(order, np.flatnonzero(np.diff(label[order])) + 1)
        holes = [Hole(index[g], index[g][near_covered[g]], float(area[h]), str(cause[h]))
                 for h, g in enumerate(groups)]  # one small record per hole
    change = np.full(len(covered), np.nan)
    if previous is not None:
        # re-measured: covered before, and new points since (they always lower its σ)
        again = covered & previous.covered & (sigma < previous.sigma_mm * (1 - 1e-9))
        change[again] = height[again] - previous.height_mm[again]
    with np.errstate(invalid="ignore"):
        unsettled = np.abs(change) > sigma_target_mm
    inaccurate = covered & wanted & ((sigma > sigma_target_mm) | unsettled)
    defect_points = {d: np.zeros((0, 3)) for d in DEFECTS}
    for d in ("shadow", "reflection", "uncovered"):
        chosen = [h.boundary if len(h.boundary) else h.samples for h in holes if h.cause == d]
        if chosen:
            defect_points[d] = surf.points[np.concatenate(chosen)]
    inaccurate_holes = [h.samples for h in holes if h.cause == "inaccuracy"]
    defect_points["inaccuracy"] = surf.points[np.concatenate(
        [np.flatnonzero(inaccurate)] + inaccurate_holes)]

    measurable_area = float(surf.weight[wanted].sum())
    hole_area = float(surf.weight[missing].sum())
    covered_area = surf.weight[covered & surf.expected]
    sig = sigma[covered & surf.expected]
    table_sigma = float(np.sqrt((covered_area * sig ** 2).sum() / covered_area.sum())) \
        if covered_area.sum() > 0 else float("inf")
    u = hole_area / measurable_area if measurable_area > 0 else 0.0
    again = np.isfinite(change) & surf.expected
    if previous is None:
        v = table_sigma  # nothing to compare yet: the noise level
    elif again.any():
        v = float(np.sqrt((surf.weight[again] * change[again] ** 2).sum()
                          / surf.weight[again].sum()))
    else:
        v = 0.0
    return Evaluation(covered, sigma, height, change, holes, inaccurate, defect_points, u, v,
                      float(abs(complex(w * u, v))), table_sigma,
                      int(sum(len(s.points) for s in scans)), measurable_area, hole_area,
                      float(covered_area.sum()),
                      measured_sigma_mm=measured_spread(surf, sums))


def point_cloud(scans: list[Scan], voxel_mm: float | None = None) -> o3d.geometry.PointCloud:
    """Pc (Eqn 2.13) as one Open3D cloud, optionally thinned on a voxel grid (mm)."""
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(
        np.concatenate([s.points for s in scans]) if scans else np.zeros((0, 3))))
    return cloud.voxel_down_sample(voxel_mm) if voxel_mm else cloud
