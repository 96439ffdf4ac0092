"""Λ (Eqn 2.14, Fig 8): the viewpoint evaluator, judging the fused cloud Pc against M.

From the scans so far and the planner's model of M (its area samples) it finds what is
covered, the holes and their causes (the defect maps IS, IR and IA of Eqn 2.6-2.7), the hole
fraction u_k, the measurement change v_k, the cost Q = |w·u_k + j·v_k| (Eqn 2.18) and the
deviation σ of Table 1. It reads the scans' points and the sensor's own cause maps, never the
world's truth.

A real sensor may give points alone. Λ then measures each point's σ from the points
(:func:`core.evaluation.local_fit.local_plane_sigma`) and judges density, holes against M, u_k, v_k
and Q as before; what it cannot tell is why a hole is a hole (glare, shadow, low contrast and out of
focus look alike without a cause map: every such hole is "uncovered"), nor noise from curvature
within a few point spacings.
"""

from __future__ import annotations

import dataclasses
import typing

import numpy as np
import open3d as o3d
import scipy.sparse
import scipy.sparse.csgraph
import scipy.spatial
import trimesh

from core.model import sensor as instrument
from core.planning.coverage import Surface, sample_graph, unoccluded
from core.evaluation.registration import align_heights, align_jointly, height_jacobian
from core.scanner import (BACKGROUND, GLARE, GRAZING, LOW_CONTRAST, OUT_OF_FOCUS, SHADOW,
                          VALID, Scan)
from core.model.sensor import Sensor
from core.model.viewpoint import sensor_frame

DEFECTS = ("shadow", "reflection", "inaccuracy", "uncovered")
# what v_k of Q (Eqn 2.18) measures (loop.v_definition): only the fused surface's change
# beyond what the points' noise explains, or the paper's change of the fused cloud from k − 1
# to k, noise and all (Evaluation.v_mm)
V_DEFINITIONS = ("noise_aware", "paper")
ALIGN_POINTS = 20_000  # points of a scan its alignment onto Pc is fitted to, at most
OFFSET_MM = 2.0  # farther from the CAD surface than any as-built deviation this tool expects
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
        Per sample, the σ-weighted mean signed distance of its points to M (NaN uncovered).
    change_mm : (n,) float
        Per sample, how far the fused surface moved since the previous iteration where new
        points fell on it (NaN where it was not re-measured, and at k = 0).
    holes : list of Hole
    inaccurate : (n,) bool
        The inaccuracy map IA: covered samples whose σ exceeds the accuracy target, or
        whose fused surface moved by more than it, and by more than three times what noise
        would move it, since the previous iteration (the clouds there disagree, as the
        paper's error evaluator compares them).
    defect_points : dict of str -> (m, 3) float
        IS ("shadow"), IR ("reflection"), IA ("inaccuracy") and "uncovered" points (mm).
    u : float
        Hole area over the measurable area (u_k).
    v_mm : float
        v_k (mm), by ``loop.v_definition`` (:data:`V_DEFINITIONS`). ``noise_aware`` (the
        default): how far the fused surface moved since the previous iteration beyond what
        the points' noise moves it, over the area the new scans re-measured: the root of the
        area-weighted mean of change² − (s_old² − s_new²), s a sample's ``height_sigma_mm``
        (0 if that is negative, or if they re-measured none); at k = 0, σ. A surface the new
        scans confirm has v_k near 0 however noisy its points; one they contradict (the scans
        disagree by more than their noise: a pose error, glare, a systematic error) does not.
        ``paper``: the paper's measurement error, the difference between the fused cloud at
        k and at k − 1 at the scale of its points: the root of the mean, over the cloud (the
        area covered at both; 0 where no new point fell), of change² − (s_old² − s_new²) +
        (σ_old² − σ_new²), σ a sample's ``sigma_mm`` (a fused point's σ, Table 1's). It holds
        the noise-aware excess and the noise's own change at a point, so it falls as
        redundant points average the noise (about σ_0·(k(k+1))^-1/2 when each iteration
        adds one more view's worth). A sample's cell averages tens to hundreds of points, so
        its plain change (``change_rms_mm``) is several times smaller than a point's and
        falls below the set point one iteration after a good view lands.
    q : float
        |w·u + j·v| (Eqn 2.18).
    sigma : float
        Table 1's σ: the RMS, over the covered area, of the fused surface's per-sample σ.
    points : int
        Points in Pc.
    measurable_area_mm2, hole_area_mm2, covered_area_mm2 : float
    measured_sigma_mm : float
        The measured σ: the points' spread about the fused surface (:func:`measured_spread`).
    height_sigma_mm : (n,) float
        Per sample, the σ of its height as the σ-weighted mean of its points,
        (Σ 1/σ²)^-1/2 over them (mm; inf where uncovered): the fringe noise's share of its
        uncertainty.
    change_rms_mm : float
        The plain RMS of the change over the re-measured area (mm), noise and all; at k = 0, σ.
    disagreement_ratio : (n,) float
        The scans' disagreement beyond their noise, as a share of it (:func:`scan_disagreement`).
    residual_mm : (n,) float
        The calibration's residual along the normal (0 without one), mm.
    u_mm : (n,) float
        The standard uncertainty of each sample's fused height (mm): the root sum of squares
        of ``height_sigma_mm``, the disagreement (``disagreement_ratio`` times it),
        ``residual_mm`` and the pose error of Pc's frame (:func:`evaluate`'s
        ``frame_sigma_mm``); inf where uncovered.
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
    height_sigma_mm: np.ndarray | None = None
    change_rms_mm: float = float("nan")
    disagreement_ratio: np.ndarray | None = None
    residual_mm: np.ndarray | None = None
    u_mm: np.ndarray | None = None

    def defect_counts(self) -> dict[str, int]:
        """Holes per defect class, and the inaccurate region as one entry."""
        counts = {d: 0 for d in DEFECTS}
        for hole in self.holes:
            counts[hole.cause] += 1
        counts["inaccuracy"] += int(self.inaccurate.any())
        return counts


def closest_on_m(surf: Surface, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """M's closest point to each of ``points`` (m, 3) (mm) and its triangle, from Open3D's
    BVH: (m, 3) float32 (mm) and (m,) int. Each point's answer is its own, whatever others
    are asked with it, so a query of a scan's points serves any subset of them."""
    if len(points) == 0:
        return np.zeros((0, 3), np.float32), np.zeros(0, np.int64)
    closest = surf.scene.compute_closest_points(o3d.core.Tensor(points.astype(np.float32)))
    return closest["points"].numpy(), closest["primitive_ids"].numpy().astype(np.int64)


def signed_distance(surf: Surface, points: np.ndarray, closest=None) -> np.ndarray:
    """(m,) float: each point's signed distance to M (mm; + outside, by the closest
    triangle's outward normal); ``closest``: their :func:`closest_on_m`, if known."""
    if len(points) == 0:
        return np.zeros(0)
    foot, face = closest_on_m(surf, points) if closest is None else closest
    gap = points - foot
    side = np.einsum("ij,ij->i", gap, surf.mesh.face_normals[face])
    return np.linalg.norm(gap, axis=1) * np.where(side < 0, -1.0, 1.0)


def cell_sums(surf: Surface, points: np.ndarray, normals: np.ndarray, sigma_mm: np.ndarray,
              radius_mm: float, closest=None):
    """Points matched to the surface samples they measure.

    Each point goes to its nearest surface sample if that lies within ``radius_mm``, on the
    same face: its offset along the sample's normal under ``OFFSET_MM`` and its own normal
    (the sensor's estimate, NaN where it has none) within 45° of the sample's. Points just
    across an edge are so kept from bending the fused surface of the face next to it. A
    point's height is its signed distance to M itself, not to the sample's tangent plane: on a
    fillet of a few mm radius the plane lies up to a tenth of a mm off the surface within one
    sample's cell, and scans that cover the cell differently would disagree by that.

    Parameters
    ----------
    surf : Surface
    points, normals : (m, 3) float
        Measured points and their estimated normals (mm, base frame).
    sigma_mm : (m,) float
    radius_mm : float
    closest : ((m, 3) float, (m,) int), optional
        The points' :func:`closest_on_m`, if known.

    Returns
    -------
    hit : (h,) int
        The matched points.
    cell : (h,) int
        Their samples.
    height : (h,) float
        Their signed distances to M (mm).
    weight : (h,) float
        1/σ² (mm^-2).
    """
    distance, nearest = surf.tree.query(points, distance_upper_bound=radius_mm, workers=-1)
    hit = np.flatnonzero(np.isfinite(distance))
    cell = nearest[hit]
    offset = np.einsum("ij,ij->i", points[hit] - surf.points[cell], surf.normals[cell])
    agree = np.einsum("ij,ij->i", np.nan_to_num(normals[hit]), surf.normals[cell])
    same_face = (np.abs(offset) < OFFSET_MM) & ((agree > 0.7) | np.isnan(normals[hit, 0]))
    hit, cell = hit[same_face], cell[same_face]
    on_m = None if closest is None else (closest[0][hit], closest[1][hit])
    return hit, cell, signed_distance(surf, points[hit], on_m), \
        1.0 / sigma_mm[hit].astype(float) ** 2


def scan_heights(surf: Surface, scan: Scan, radius_mm: float, stride: int = 1):
    """(n,) float twice: one scan's Σ 1/σ² per sample and its σ-weighted height there (mm
    along the normal; NaN where it has no point), matched as :func:`cell_sums` does, from
    every ``stride``-th point."""
    n = len(surf.points)
    if len(scan.points) == 0:
        return np.zeros(n), np.full(n, np.nan)
    _, cell, height, w = cell_sums(surf, scan.points[::stride], scan.normals[::stride],
                                   scan.sigma_normal_mm[::stride], radius_mm)
    weight = np.bincount(cell, w, minlength=n)
    with np.errstate(invalid="ignore", divide="ignore"):
        return weight, np.bincount(cell, w * height, minlength=n) / weight


# the rows of a scan's contribution (:func:`contribution`), summed over scans by fuse
ROWS = ("mean_inverse_variance", "weight", "weighted_height", "count", "height_sum",
        "height_squares", "scan_squares", "scans", "residual_squares")
ROW = {name: i for i, name in enumerate(ROWS)}


def contribution(surf: Surface, scan: Scan, radius_mm: float, closest=None) -> np.ndarray:
    """(len(ROWS), n) float: one scan's share of the fused surface per sample.

    Rows (:data:`ROWS`), over the scan's points in the sample's cell, d a point's signed
    distance to M and σ its σ along the normal:
    Σ 1/σ² over their count (the scan's mean inverse variance there), W = Σ 1/σ²,
    Σ d/σ²; for the measured spread the count, Σ d and Σ d² (unweighted); for the scans'
    disagreement W·h² (h the scan's own height there, Σ d/σ² / W) and 1 (a scan that has
    the sample); Σ r², r the calibration's residual along the normal (0 without one).
    Points are matched to samples by :func:`cell_sums`; ``closest``: the scan's points'
    :func:`closest_on_m`, if known.
    """
    n = len(surf.points)
    out = np.zeros((len(ROWS), n))
    if len(scan.points) == 0:
        return out
    hit, cell, height, w = cell_sums(surf, scan.points, scan.normals, scan.sigma_normal_mm,
                                     radius_mm, closest)
    count = np.bincount(cell, minlength=n)
    weight = np.bincount(cell, w, minlength=n)
    weighted = np.bincount(cell, w * height, minlength=n)
    has = weight > 0
    out[ROW["weight"]] = weight
    out[ROW["mean_inverse_variance"]] = weight / np.maximum(count, 1)
    out[ROW["weighted_height"]] = weighted
    out[ROW["count"]] = count
    out[ROW["height_sum"]] = np.bincount(cell, height, minlength=n)
    out[ROW["height_squares"]] = np.bincount(cell, height ** 2, minlength=n)
    out[ROW["scan_squares"], has] = weighted[has] ** 2 / weight[has]
    out[ROW["scans"]] = has
    if scan.residual_mm is not None:
        residual = scan.along_normal(scan.residual_mm)[hit]
        out[ROW["residual_squares"]] = np.bincount(cell, residual ** 2, minlength=n)
    return out


class Share(typing.NamedTuple):
    """A scan's share of the fused surface as Λ's cache keeps it (by the scan's identity).

    Attributes
    ----------
    scan : Scan
        The scan itself (its identity is the key while it lives).
    has : (h,) int
        The samples it has points in.
    columns : (len(ROWS), h) float
        Its :func:`contribution` at those samples.
    faces : (m,) int32 or None
        M's closest triangle to each of its points (:func:`closest_on_m`), for
        :func:`sigma_along_m`; None once the scan is spooled.
    """

    scan: Scan
    has: np.ndarray
    columns: np.ndarray
    faces: np.ndarray | None


def _totals(surf: Surface, scans: list[Scan], radius_mm: float, cache: dict | None):
    """(len(ROWS), n) float: the :func:`contribution` of ``scans`` summed, each computed once
    and kept in ``cache`` as its :class:`Share`."""
    cache = {} if cache is None else cache
    total = np.zeros((len(ROWS), len(surf.points)))
    for scan in scans:  # one vectorised pass per scan not seen before
        if id(scan) not in cache:
            closest = closest_on_m(surf, scan.points)
            share = contribution(surf, scan, radius_mm, closest)
            has = np.flatnonzero(share[ROW["count"]])
            cache[id(scan)] = Share(scan, has, share[:, has], closest[1].astype(np.int32))
        entry = cache[id(scan)]
        total[:, entry.has] += entry.columns
    return total


@dataclasses.dataclass(frozen=True)
class Fused:
    """The fused surface of some scans, per sample (all (n,) float but ``covered``).

    Attributes
    ----------
    covered : (n,) bool
    sigma_mm : the model's σ, (Σ_scans 1/σ_scan²)^-1/2 (inf uncovered)
    height_mm : σ-weighted mean signed distance of its points to M (NaN uncovered)
    height_sigma_mm : that mean's σ from the points' noise, (Σ 1/σ²)^-1/2 (inf uncovered)
    chi2, dof : the scans' disagreement: Σ_s W_s (h_s − h)² over the scans that have the
        sample, and their number less one
    residual_mm : RMS of the calibration's residual along the normal over its points
    spread : (3, n) count, Σ d, Σ d² for the measured spread
    """

    covered: np.ndarray
    sigma_mm: np.ndarray
    height_mm: np.ndarray
    height_sigma_mm: np.ndarray
    chi2: np.ndarray
    dof: np.ndarray
    residual_mm: np.ndarray
    spread: np.ndarray


def fuse(surf: Surface, scans: list[Scan], radius_mm: float, cache: dict | None = None
         ) -> Fused:
    """The fused surface of ``scans`` on the samples of ``surf`` (:class:`Fused`).

    A scan's :func:`contribution` is kept in ``cache`` (by the scan's identity), so each scan
    is matched to the samples once however many iterations follow.
    """
    t = _totals(surf, scans, radius_mm, cache)
    weight = t[ROW["weight"]]
    covered = t[ROW["mean_inverse_variance"]] > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma = np.where(covered, 1.0 / np.sqrt(t[ROW["mean_inverse_variance"]]), np.inf)
        height = np.where(covered, t[ROW["weighted_height"]] / weight, np.nan)
        height_sigma = np.where(covered, 1.0 / np.sqrt(weight), np.inf)
        chi2 = np.where(covered, t[ROW["scan_squares"]] - t[ROW["weighted_height"]] ** 2
                        / weight, 0.0)
        residual = np.where(covered, np.sqrt(t[ROW["residual_squares"]]
                                             / np.maximum(t[ROW["count"]], 1)), 0.0)
    return Fused(covered=covered, sigma_mm=sigma, height_mm=height,
                 height_sigma_mm=height_sigma, chi2=np.maximum(chi2, 0.0),
                 dof=np.maximum(t[ROW["scans"]] - 1, 0), residual_mm=residual,
                 spread=t[[ROW["count"], ROW["height_sum"], ROW["height_squares"]]])


def align(surf: Surface, scan: Scan, scans: list[Scan], radius_mm: float,
          cache: dict | None = None, *, prior_mm: float = 0.03, prior_deg: float = 0.003):
    """Register ``scan`` onto the fused surface of ``scans`` (the scans before it) where the
    two overlap, before it joins Pc: (the moved Scan, its Alignment).

    The robot's pose error gives each scan its own small rigid offset; fused unaligned,
    overlapping scans disagree by it, and the fused surface moves by it whenever a view is
    added, which v_k would read as a measurement change. The fit is
    :func:`core.evaluation.registration.align_heights` on the samples both measure (heights along
    the normals, each side weighted by its Σ 1/σ²), with the arm's pose repeatability
    (``prior_mm`` per axis, ``prior_deg``) as its prior; the points and normals move with it.
    """
    total = _totals(surf, scans, radius_mm, cache)
    # a 6-parameter fit over thousands of samples needs no more than 20,000 of its points
    weight, height = scan_heights(surf, scan, radius_mm,
                                  stride=max(1, len(scan.points) // ALIGN_POINTS))
    with np.errstate(invalid="ignore", divide="ignore"):
        reference = total[ROW["weighted_height"]] / total[ROW["weight"]]
    fit = align_heights(surf.points, surf.normals, height, weight, reference,
                        total[ROW["weight"]],
                        prior_mm=prior_mm, prior_deg=prior_deg)
    if fit.rank == 0:
        return scan, fit
    normals = scan.normals @ fit.transform[:3, :3].T  # NaN rows stay NaN
    return dataclasses.replace(scan, points=trimesh.transform_points(scan.points, fit.transform),
                               normals=normals), fit


def fused_sigma(surf: Surface, sigma_mm: np.ndarray, samples: np.ndarray) -> float:
    """Table 1's σ (mm): the area-weighted RMS of the fused σ ``sigma_mm`` (n,) over
    ``samples`` (n,) bool (:func:`evaluate`: the covered expected ones); inf over none.

    >>> from types import SimpleNamespace
    >>> surf = SimpleNamespace(weight=np.array([1.0, 3.0, 5.0]))
    >>> round(fused_sigma(surf, np.array([0.2, 0.1, np.inf]), np.array([True, True, False])), 4)
    0.1323
    """
    area = surf.weight[samples]
    if area.sum() <= 0:
        return float("inf")
    return float(np.sqrt((area * sigma_mm[samples] ** 2).sum() / area.sum()))


def sigma_along_m(surf: Surface, points: np.ndarray, camera: np.ndarray,
                  sigma_mm: np.ndarray, faces: np.ndarray | None = None) -> np.ndarray:
    """(n,) float: σ along the camera rays ``sigma_mm`` (n,) of ``points`` (n, 3) seen off
    M: times |cos α|, α between each point's ray from ``camera`` (3,) (its scan's optical
    centre, mm) and M's normal at the point's closest point on M (|cos α| at least 0.2, as
    :meth:`core.scanner.Scan.along_normal`).

    The sensor's own normal estimate (what :attr:`core.scanner.Scan.sigma_normal_mm` uses)
    is noisy, and where the view grazes the surface, |cos α| of a noisy normal is biased up:
    the σ it gives overstates the error of the sensor's noisiest points about 1.5× (raw
    points of the sample parts, the top 3 % of σ, benchmarks/RESULTS.md). Λ and Δ know M,
    and M's normal at the point is what its deviation is measured along. ``faces`` (n,) int:
    the points' closest triangles (:func:`closest_on_m`), if known.
    """
    points = np.asarray(points, float)
    if not len(points):
        return np.zeros(0)
    normals = surf.mesh.face_normals[closest_on_m(surf, points)[1] if faces is None else faces]
    ray = points - np.asarray(camera, float)
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    cos = np.abs(np.einsum("ij,ij->i", ray, normals))
    return np.asarray(sigma_mm, float) * np.clip(cos, 0.2, 1.0)


def alignment_twist(alignment, centre) -> np.ndarray:
    """(6,) float: an :class:`~core.evaluation.registration.Alignment`'s correction as the small
    motion (ω, t) about ``centre`` (3,) that :func:`~core.evaluation.registration.align_jointly`
    fits: points moved by −(ω × (p − centre) + t); zeros for none."""
    if alignment is None or alignment.rank == 0:
        return np.zeros(6)
    r = alignment.transform
    spin = 0.5 * np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return -np.r_[spin, np.cross(spin, centre) + r[:3, 3]]


def joint_alignment(surf: Surface, scans: list[Scan], alignments: list, cache: dict, *,
                    prior_mm: float, prior_deg: float):
    """Λ's scans aligned all at once (:func:`~core.evaluation.registration.align_jointly`), from
    each scan's share of the fused surface as Λ keeps it (``cache``, :func:`_totals`).

    :func:`align` fits each scan onto the scans before it, as it arrives: a scan then takes
    on the error of those it was fitted to in the directions only some surfaces fix (a wall's
    across the view), and the frame the scans share is the first ones' rather than their
    mean. The joint fit undoes each sequential correction (its heights moved back by the
    correction's own J ξ, to first order) and fits every scan's pose error at once, each
    with the arm's prior. Returns the :class:`~core.evaluation.registration.JointAlignment` of the
    scans as Γ measured them, and (n,) float: the σ (mm) along the normal that the pose
    errors left by the fit give the fused surface at each sample (at a sample no scan has,
    that of the nearest sample one has: a point mapped there came from the scans near it).
    """
    n = len(surf.points)
    centre = surf.points.mean(axis=0)
    jacobian = height_jacobian(surf.points, surf.normals, centre)
    weights, heights = np.zeros((len(scans), n)), np.full((len(scans), n), np.nan)
    for s, (scan, fit) in enumerate(zip(scans, alignments)):  # a scan's samples at a time
        has, columns = cache[id(scan)].has, cache[id(scan)].columns
        weight = columns[ROW["weight"]]
        kept = weight > 0
        has, weight = has[kept], weight[kept]
        weights[s, has] = weight
        heights[s, has] = (columns[ROW["weighted_height"]][kept] / weight
                           + jacobian[has] @ alignment_twist(fit, centre))
    origins = np.array([scan.viewpoint.position for scan in scans]).reshape(-1, 3)
    joint = align_jointly(surf.points, surf.normals, heights, weights, origins,
                          prior_mm=prior_mm, prior_deg=prior_deg, centre=centre)
    total = weights.sum(axis=0)
    shares = np.divide(weights, total, out=np.zeros_like(weights), where=total > 0)
    sigma = joint.height_sigma_mm(surf.normals, surf.points, shares)
    has = total > 0
    if has.any() and not has.all():
        _, nearest = scipy.spatial.cKDTree(surf.points[has]).query(surf.points[~has])
        sigma[~has] = sigma[has][nearest]
    return joint, sigma


def scan_disagreement(fused: Fused, graph) -> np.ndarray:
    """(n,) float: how far the scans that measured a sample disagree beyond their noise, as
    a share of that noise (0 where they agree, or where one scan alone has it).

    Where k scans have a sample, their heights h_s (weights W_s = Σ 1/σ²) should scatter
    about the fused h with χ² = Σ_s W_s (h_s − h)² of k − 1 degrees of freedom. χ² and the
    degrees of freedom are pooled over the sample and its neighbours in ``graph`` (two
    sample spacings), and the Birge ratio r = χ²/dof gives the share sqrt(max(r − 1, 0)): the
    noise times it is the disagreement's standard uncertainty.
    """
    near = graph + scipy.sparse.identity(graph.shape[0], format="csr")
    chi2, dof = near @ fused.chi2, near @ fused.dof
    ratio = np.divide(chi2, dof, out=np.ones_like(chi2), where=dof > 0)
    return np.where(fused.covered, np.sqrt(np.maximum(ratio - 1.0, 0.0)), 0.0)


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


def hole_causes(surf: Surface, samples: np.ndarray, scans: list[Scan],
                device: Sensor) -> np.ndarray:
    """(m,) int: per hole sample, the sensor's most frequent verdict among scans that looked.

    A scan looked at a sample when the sample falls in its image and no part of M stands
    between (a ray test on M); its verdict is the cause map's code at that pixel. -1 where no
    scan looked. A scan without a cause map (``causes`` None: a sensor that gives points
    alone) has no verdict: a hole only such scans looked at is "uncovered".
    """
    votes = np.zeros((len(samples), 7), int)
    cam = device.camera
    for scan in scans:  # one vectorised projection per scan
        if scan.causes is None:
            continue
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


def evaluate(surf: Surface, measurable: np.ndarray, scans: list[Scan], device: Sensor,
             previous: Evaluation | None = None, *, w: float = 1.0,
             sigma_target_mm: float = 0.1, radius_mm: float | None = None,
             graph: scipy.sparse.csr_matrix | None = None, cache: dict | None = None,
             frame_sigma_mm: float = 0.0, v_definition: str = "noise_aware") -> Evaluation:
    """Λ (Eqn 2.14): judge the fused cloud Pc of ``scans`` against M.

    Parameters
    ----------
    surf : Surface
        The planner's samples of M (mm, base frame).
    measurable : (n,) bool
        Samples some admissible viewpoint could measure (the planner's prediction).
    scans : list of Scan
        Γ's output for every viewpoint of V so far; points in the base frame (nominal poses).
    device : Sensor
        The instrument the scans were made with (its camera, for the holes' causes).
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
    frame_sigma_mm : float
        The pose error of Pc's frame along the normal (mm), the pose term of the budget u.
    v_definition : str
        One of :data:`V_DEFINITIONS`, what v_k of Q (Eqn 2.18) measures
        (:attr:`Evaluation.v_mm`): ``"noise_aware"``, the RMS change of the fused surface
        beyond what the points' noise explains, over the area the new scans re-measured (0
        once the scans agree, however noisy: the loop stops when the holes are filled);
        ``"paper"``, the paper's measurement error, the RMS difference of the fused cloud at
        k and at k − 1 at the scale of its points (mm), which keeps falling as redundant
        points average the noise. At k = 0 both are σ.

    Returns
    -------
    Evaluation
    """
    if v_definition not in V_DEFINITIONS:
        raise ValueError(f"v_definition must be one of {', '.join(V_DEFINITIONS)} "
                         f"(got {v_definition!r})")
    spacing = surf.spacing_mm
    radius = radius_mm or 1.5 * spacing
    graph = graph if graph is not None else sample_graph(surf, 2.0 * spacing)
    fused = fuse(surf, scans, radius, cache)
    covered, sigma, height = fused.covered, fused.sigma_mm, fused.height_mm
    height_sigma = fused.height_sigma_mm
    wanted = measurable & surf.expected
    missing = wanted & ~covered

    # holes: connected uncovered measurable samples, each with its cause and boundary
    holes = []
    index = np.flatnonzero(missing)
    if len(index):
        sub = graph[index][:, index]
        count, label = scipy.sparse.csgraph.connected_components(sub, directed=False)
        causes = hole_causes(surf, index, scans, device)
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
    expected = np.zeros(len(covered))  # the variance of the change the points' noise explains
    if previous is not None:
        # re-measured: covered before, and new points since (they always lower its σ)
        again = covered & previous.covered & (sigma < previous.sigma_mm * (1 - 1e-9))
        change[again] = height[again] - previous.height_mm[again]
        # one more independent measurement moves a mean by s_old² − s_new² in variance
        expected[again] = np.maximum(previous.height_sigma_mm[again] ** 2
                                     - height_sigma[again] ** 2, 0.0)
    with np.errstate(invalid="ignore"):
        # unsettled: moved by more than the accuracy target, and by more than noise would
        unsettled = (np.abs(change) > sigma_target_mm) & (change ** 2 > 9 * expected)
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
    table_sigma = fused_sigma(surf, sigma, covered & surf.expected)
    u = hole_area / measurable_area if measurable_area > 0 else 0.0
    again = np.isfinite(change) & surf.expected
    raw = v = 0.0
    if previous is None:
        raw = v = table_sigma  # nothing to compare yet: the noise level
    elif again.any():
        area = surf.weight[again]
        raw = float(np.sqrt((area * change[again] ** 2).sum() / area.sum()))
        excess = (area * (change[again] ** 2 - expected[again])).sum() / area.sum()
        v = float(np.sqrt(max(excess, 0.0)))
        if v_definition == "paper":  # a point of the cloud moves by its noise too
            point = previous.sigma_mm[again] ** 2 - sigma[again] ** 2
            cloud = surf.weight[covered & previous.covered & surf.expected].sum()
            v = float(np.sqrt(max((area * (change[again] ** 2 - expected[again] + point)).sum()
                                  / cloud, 0.0)))
    ratio = scan_disagreement(fused, graph)
    with np.errstate(invalid="ignore"):
        disagreement = np.where(covered, ratio * height_sigma, 0.0)
    budget = np.sqrt(height_sigma ** 2 + disagreement ** 2 + fused.residual_mm ** 2
                     + frame_sigma_mm ** 2)
    return Evaluation(covered=covered, sigma_mm=sigma, height_mm=height, change_mm=change,
                      holes=holes, inaccurate=inaccurate, defect_points=defect_points, u=u,
                      v_mm=v, q=float(abs(complex(w * u, v))), sigma=table_sigma,
                      points=int(sum(s.n_points for s in scans)),
                      measurable_area_mm2=measurable_area, hole_area_mm2=hole_area,
                      covered_area_mm2=float(covered_area.sum()),
                      measured_sigma_mm=measured_spread(surf, fused.spread),
                      height_sigma_mm=height_sigma, change_rms_mm=raw,
                      disagreement_ratio=ratio, residual_mm=fused.residual_mm, u_mm=budget)


def point_cloud(scans: list[Scan], voxel_mm: float | None = None) -> o3d.geometry.PointCloud:
    """Pc (Eqn 2.13) as one Open3D cloud, optionally thinned on a voxel grid (mm)."""
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(
        np.concatenate([s.points for s in scans]) if scans else np.zeros((0, 3))))
    return cloud.voxel_down_sample(voxel_mm) if voxel_mm else cloud
