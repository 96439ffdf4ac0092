"""g_k (Eqn 2.10, Fig 5): the feedback planner, defect map I ↦ new viewpoints V_k.

Defect points are clustered (Open3D DBSCAN); a cluster wider than the field is cut into
field-sized boxes (the modified bounding box of Fig 5a). Each cluster's candidates are the
views of the planner's candidate space (:mod:`core.planning.cone`: a cone of directions
within θ2 of the cluster's mean CAD normal, the projector on each side), at the standoff or,
for inaccuracy, closer with more shots. Each candidate is scored by the area it is predicted
to measure anew (camera and projector both seeing it, :func:`measurable_many` in one ray
batch): the measurable holes it fills, or for inaccuracy the inaccurate area it measures
again. The best one the arm holds wins; what it will measure is then no longer counted for
the next cluster (a greedy cover, clusters with most area first). By cause:

- shadow and uncovered: the whole cone, so the projector moves to the side the occluder
  does not shade and the camera tilts over it;
- reflection: only views whose camera ray leaves the nominal Phong lobe of the projector's
  mirror direction;
- inaccuracy: closer, within the focus limits, with more shots, M = ceil((σ/σ_target)²).

The search is exhaustive over a small discrete space (76 views per cluster) rather than a
continuous optimiser: the score is a sum over samples of ray tests, piecewise constant in
the pose, so gradients are zero almost everywhere and a scipy optimiser would only sample it
more slowly.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import open3d as o3d

from core.model.constraints import TaskConstraints
from core.evaluation.evaluator import Evaluation
from core.planning.cone import cone_views
from core.planning.context import PlanContext
from core.planning.coverage import Surface, measurable, measurable_many
from core.planning.initial import patch_axes, tiles
from core.model.reflectance import PhongMaterial, reflect
from core.model.sensor import Sensor, SensorConfig
from core.model.viewpoint import Viewpoint, sensor_frame
from core.evaluation.voxels import packed_rows

SAME_POSITION_MM, SAME_DIRECTION_DEG = 20.0, 5.0


@dataclasses.dataclass(frozen=True)
class Cluster:
    """A cluster of defect samples: its samples, centre, mean CAD normal and cause."""

    samples: np.ndarray
    centre: np.ndarray
    normal: np.ndarray
    cause: str


def clusters(surf: Surface, samples: np.ndarray, cause: str, eps_mm: float,
             min_points: int = 4) -> list[Cluster]:
    """DBSCAN (Open3D) over defect samples after voxel thinning; noise points are dropped.

    Each cluster holds the thinned samples that DBSCAN grouped (one per voxel).
    """
    if len(samples) < min_points:
        return []
    # DBSCAN's memory grows with density: keep one sample per voxel of half the radius
    voxel = np.floor(surf.points[samples] / (eps_mm / 2)).astype(np.int64)
    representative = np.unique(packed_rows(voxel), return_index=True)[1]
    thin = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(surf.points[samples[representative]]))
    labels = np.asarray(thin.cluster_dbscan(eps=eps_mm, min_points=min_points))
    if (labels < 0).all():  # only scattered defects: let each neighbourhood be a cluster
        labels = np.asarray(thin.cluster_dbscan(eps=eps_mm, min_points=1))
    out = []
    for label in np.unique(labels[labels >= 0]):  # one pass per cluster, few of them
        members = samples[representative[labels == label]]
        normal = (surf.normals[members] * surf.weight[members, None]).sum(axis=0)
        if np.linalg.norm(normal) < 1e-9:
            continue
        out.append(Cluster(members, surf.points[members].mean(axis=0),
                           normal / np.linalg.norm(normal), cause))
    return out


def lobe_half_angle_deg(material: PhongMaterial, sensor: SensorConfig) -> float:
    """Angle between camera ray and mirror direction past which the nominal lobe no longer
    saturates: Ks·(n+2)/2·cosⁿ(α)·projector level < full scale (Eqn 2.11), the rule the
    coverage prediction uses. At least 10°: the world's gloss is unknown, so keep a margin."""
    peak = material.ks * (material.n + 2) / 2 * sensor.projector_dn * sensor.exposure
    if peak <= sensor.full_scale_dn:
        return 10.0
    return max(10.0, math.degrees(math.acos((sensor.full_scale_dn / peak) ** (1 / material.n))))


def mirror_angle_deg(surf: Surface, samples, view: Viewpoint, device: Sensor) -> np.ndarray:
    """(m,) float: angle between each sample's ray to the camera and the projector's mirror
    direction there (deg), the sensor ``device`` at ``view``; small means glare."""
    pose = sensor_frame(view)
    proj = device.projector
    p, n = surf.points[samples], surf.normals[samples]
    to_proj = pose[:3, :3] @ proj.centre + pose[:3, 3] - p
    to_proj /= np.linalg.norm(to_proj, axis=1, keepdims=True)
    to_cam = pose[:3, 3] - p
    to_cam /= np.linalg.norm(to_cam, axis=1, keepdims=True)
    cosine = np.einsum("ij,ij->i", reflect(to_proj, n), to_cam)
    return np.degrees(np.arccos(np.clip(cosine, -1, 1)))


def same_pose(view: Viewpoint, existing: list[Viewpoint]) -> list[Viewpoint]:
    """The viewpoints of ``existing`` at ``view``'s pose, within the tolerances."""
    cos_limit = math.cos(math.radians(SAME_DIRECTION_DEG))
    return [o for o in existing if np.linalg.norm(view.position - o.position) < SAME_POSITION_MM
            and view.direction @ o.direction > cos_limit]


def repeats(view: Viewpoint, existing: list[Viewpoint]) -> bool:
    """Whether ``view`` repeats a viewpoint of V: the same pose with no more shots."""
    return any(view.shots <= o.shots for o in same_pose(view, existing))


def split(cluster: Cluster, surf: Surface, tc: TaskConstraints) -> list[Cluster]:
    """``cluster`` cut into boxes the size of the field about its normal (Fig 5a): itself if
    it fits one field, else one cluster per non-empty tile
    (:func:`~core.planning.initial.tiles`)."""
    axes = patch_axes(cluster.normal, (1.0, 0, 0))
    span = np.ptp(surf.points[cluster.samples] @ axes[:2].T, axis=0)
    if (span <= np.asarray(tc.fov_mm)).all() or (span <= np.asarray(tc.fov_mm)[::-1]).all():
        return [cluster]
    out = []
    for tile in tiles(surf, cluster.samples, 0, axes, tc, overlap=0.0):
        normal = (surf.normals[tile.samples] * surf.weight[tile.samples, None]).sum(axis=0)
        if np.linalg.norm(normal) > 1e-9:
            out.append(Cluster(tile.samples, surf.points[tile.samples].mean(axis=0),
                               normal / np.linalg.norm(normal), cluster.cause))
    return out


def feedback_viewpoints(surf: Surface, evaluation: Evaluation, existing: list[Viewpoint], k: int,
                        ctx: PlanContext, *, sigma_target_mm: float = 0.1, max_shots: int = 16,
                        max_new: int = 12, witnesses=(),
                        measurable_mask=None) -> list[Viewpoint]:
    """g_k (Eqn 2.10): new viewpoints V_k from Λ's defect maps.

    Parameters
    ----------
    surf : Surface
    evaluation : Evaluation
        Λ of iteration k − 1: holes by cause and the inaccuracy map.
    existing : list of Viewpoint
        V so far; no candidate within tolerance of one of these is returned.
    k : int
        The iteration the new viewpoints belong to.
    ctx : PlanContext
        What the planner knows (task constraints, instrument, nominal material) and the
        arm's reach test: the best candidate the arm holds wins; with ``require_reach``, a
        cluster whose candidates the arm holds none of gets no view, otherwise the best
        candidate all the same.
    sigma_target_mm, max_shots : float, int
        Accuracy target and the cap on shots per viewpoint.
    max_new : int
        At most this many new viewpoints, the clusters with most area first.
    witnesses : list of Viewpoint
        Views that made the measurable surface what it is (the loop's candidates the arm
        holds): each cluster's candidates include those aimed at its region, so a hole the
        measurable surface counts always has a view that the search can find.
    measurable_mask : (n,) bool, optional
        The samples some admissible view could measure (the loop's measurable surface): the
        holes a candidate fills count only there. Default: all expected samples.

    Returns
    -------
    list of Viewpoint
        With ``k`` and ``cause`` set and ids following the existing ones.
    """
    tc, spacing = ctx.tc, surf.spacing_mm
    eps = 4.0 * spacing
    groups = []
    for cause in ("shadow", "reflection", "uncovered", "inaccuracy"):
        samples = [h.samples for h in evaluation.holes if h.cause == cause]
        if cause == "inaccuracy":
            samples.append(np.flatnonzero(evaluation.inaccurate))
        if samples:
            groups += [part for c in clusters(surf, np.concatenate(samples), cause, eps)
                       for part in split(c, surf, tc)]
    groups.sort(key=lambda c: -float(surf.weight[c.samples].sum()))
    near, far = tc.focus_limits_mm
    lobe = lobe_half_angle_deg(ctx.material, ctx.sensor)
    wanted = surf.expected if measurable_mask is None else measurable_mask & surf.expected
    holes = wanted & ~evaluation.covered  # what a view measuring anew fills
    inaccurate = evaluation.inaccurate.copy()
    reach_mm = 0.5 * math.hypot(*tc.fov_mm) * far / tc.standoff_mm  # the field at D2
    new: list[Viewpoint] = []
    for cluster in groups:  # a few dozen clusters, each with one batch of candidates
        if len(new) >= max_new:
            break
        shots, distance = 1, tc.standoff_mm
        if cluster.cause == "inaccuracy":
            sigma = evaluation.sigma_mm[cluster.samples]
            sigma = float(np.median(sigma[np.isfinite(sigma)])) if np.isfinite(sigma).any() \
                else 2 * sigma_target_mm
            distance = near + 0.25 * (tc.standoff_mm - near)  # σ grows about as depth²
            sigma *= (distance / tc.standoff_mm) ** 2
            shots = int(min(max_shots, max(1, math.ceil((sigma / sigma_target_mm) ** 2))))
        candidates = cone_views(cluster.centre, cluster.normal, tc, distance,
                                fixture_z=surf.fixture_z, k=k, cause=cluster.cause, shots=shots)
        aimed = [w for w in witnesses
                 if np.linalg.norm(w.target - cluster.centre) < 0.5 * max(tc.fov_mm)]
        candidates += [dataclasses.replace(w, k=k, cause=cluster.cause, shots=shots)
                       for w in aimed]
        fresh = [c for c in candidates if not repeats(c, existing + new)]
        if not fresh and cluster.cause == "inaccuracy":
            # the poses are taken: ask each for twice the shots it had, up to the cap
            fresh = [dataclasses.replace(c, shots=min(max_shots, 2 * max(
                o.shots for o in same_pose(c, existing + new)))) for c in candidates]
            fresh = [c for c in fresh if not repeats(c, existing + new)]
        candidates = fresh
        if cluster.cause == "reflection":
            clear = [c for c in candidates if np.median(mirror_angle_deg(
                surf, cluster.samples, c, ctx.device)) > lobe]
            candidates = clear or candidates
        if not candidates:
            continue
        goal = inaccurate if cluster.cause == "inaccuracy" else holes
        region = np.flatnonzero(goal & (np.linalg.norm(surf.points - cluster.centre, axis=1)
                                        < reach_mm))
        region = np.union1d(region, cluster.samples[goal[cluster.samples]])
        if not len(region):
            continue
        weight = surf.weight[region]
        gains = measurable_many(surf, candidates, ctx, region) @ weight

        def gain(view, region=region, weight=weight):
            return float(measurable(surf, view, ctx, region) @ weight)

        best = ctx.pick(list(zip(gains, candidates)), gain)
        if best is not None and not repeats(best, existing + new):
            new.append(dataclasses.replace(best, id=len(existing) + len(new)))
            seen = region[measurable(surf, best, ctx, region)]
            holes[seen] = False  # filled by this view: no longer counted for the next cluster
            inaccurate[seen] = False
    return new
