"""The planner's predicted coverage: what a viewpoint should measure, from M, TC and the
nominal material alone (never the world's truth). Λ calls the same prediction "measurable".
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import open3d as o3d
import scipy.sparse
import scipy.spatial
import trimesh

from core.model import sensor as instrument
from core.runtime.compiled import jit
from core.model.part import Part
from core.planning.context import PlanContext
from core.model.viewpoint import Viewpoint, sensor_frame

ON_FIXTURE_MM = 0.5  # a face this close to the fixture plane, facing down, rests on it
MAX_SAMPLES = 60_000


@dataclasses.dataclass(frozen=True)
class Surface:
    """M in the robot cell as the planner sees it: area samples and a ray scene.

    Attributes
    ----------
    mesh : trimesh.Trimesh
        The CAD model placed in the base frame (mm).
    points, normals : (n, 3) float
        Area samples on M and their outward normals.
    face : (n,) int
        Triangle of each sample.
    weight : (n,) float
        Area each sample stands for (mm²).
    expected : (n,) bool
        False for samples on faces resting on the fixture plane (never to be measured).
    fixture_z : float or None
        Height of the fixture plane in the base frame (mm).
    scene : open3d.t.geometry.RaycastingScene
    """

    mesh: trimesh.Trimesh
    points: np.ndarray
    normals: np.ndarray
    face: np.ndarray
    weight: np.ndarray
    expected: np.ndarray
    fixture_z: float | None
    scene: o3d.t.geometry.RaycastingScene

    @functools.cached_property
    def tree(self) -> scipy.spatial.cKDTree:
        """scipy's KD-tree of :attr:`points`, built at the first use and kept (Λ matches
        every scan's points to the samples with it)."""
        return scipy.spatial.cKDTree(self.points)

    @property
    def spacing_mm(self) -> float:
        """The mean spacing of the samples (mm): the side of the area each stands for."""
        return float(np.sqrt(self.mesh.area / len(self.points)))

    @property
    def expected_area_mm2(self) -> float:
        return float(self.weight[self.expected].sum())


def resting_faces(mesh: trimesh.Trimesh, fixture_z: float | None) -> np.ndarray:
    """(n_faces,) bool: triangles lying on the fixture plane and facing down onto it."""
    if fixture_z is None:
        return np.zeros(len(mesh.faces), bool)
    on_plane = np.all(np.abs(mesh.triangles[:, :, 2] - fixture_z) < ON_FIXTURE_MM, axis=1)
    return on_plane & (mesh.face_normals[:, 2] < -0.9)


def surface(part: Part, fixture_z: float | None, spacing_mm: float = 3.0, seed: int = 0):
    """Sample M (placed) about every ``spacing_mm`` (at most MAX_SAMPLES samples)."""
    mesh = part.placed()
    count = int(min(MAX_SAMPLES, max(2_000, mesh.area / spacing_mm ** 2)))
    points, face = trimesh.sample.sample_surface(mesh, count, seed=seed)
    return Surface(mesh=mesh, points=points, normals=mesh.face_normals[face], face=face,
                   weight=np.full(count, mesh.area / count),
                   expected=~resting_faces(mesh, fixture_z)[face], fixture_z=fixture_z,
                   scene=ray_scene(mesh))


def ray_scene(mesh: trimesh.Trimesh) -> o3d.t.geometry.RaycastingScene:
    """Open3D's ray-casting scene (its BVH) of ``mesh``."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                        o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    return scene


def sample_graph(surf: Surface, radius_mm: float) -> scipy.sparse.csr_matrix:
    """(n, n) sparse adjacency of surface samples closer than ``radius_mm`` with normals on
    the same side.

    Finer than face adjacency where CAD triangles are large, the same however finely they
    are tessellated, and the normal test keeps the two sides of a thin wall apart.
    """
    pairs = surf.tree.query_pairs(radius_mm, output_type="ndarray")
    pairs = pairs[np.einsum("ij,ij->i", surf.normals[pairs[:, 0]], surf.normals[pairs[:, 1]]) > 0.5]
    n = len(surf.points)
    graph = scipy.sparse.coo_matrix((np.ones(len(pairs)), pairs.T), shape=(n, n))
    return (graph + graph.T).tocsr()


def unoccluded(scene, points, targets) -> np.ndarray:
    """(n,) bool: nothing of M lies between each point (n, 3) and its target (n, 3)."""
    span = targets - points
    length = np.linalg.norm(span, axis=1, keepdims=True)
    return clear_along(scene, points, span / length, length)


def clear_along(scene, points, unit, length) -> np.ndarray:
    """(n,) bool: nothing of M lies on the segment from each point (n, 3) along its unit
    vector ``unit`` (n, 3) for ``length`` (n, 1) mm (less 0.05 mm at each end)."""
    rays = np.hstack([points + 0.05 * unit, unit * (length - 0.1)]).astype(np.float32)
    return ~scene.test_occlusions(o3d.core.Tensor(rays), tnear=0.0, tfar=1.0).numpy()


PAIRS_PER_BATCH = 2_000_000  # view-sample pairs judged at once (memory: ~100 B a pair)


@jit
def _framed(q, qp, expected, camera, projector, near, far, ok):
    """ok (V, m) bool: sample b in view a's camera image and projector field, in focus and
    expected (``expected`` (m,) bool), from its coordinates in the sensor frame ``q`` and the
    projector's ``qp`` (V, m, 3) mm; ``camera`` and ``projector`` are (cx, cy, fx, fy, width,
    height) px, ``near`` and ``far`` the focus limits along the axis (mm)."""
    cx, cy, fx, fy, width, height = camera
    px, py, pfx, pfy, pwidth, pheight = projector
    for a in range(q.shape[0]):
        for b in range(q.shape[1]):
            depth, z = q[a, b, 2], qp[a, b, 2]
            u = cx + fx * q[a, b, 0] / depth
            v = cy + fy * q[a, b, 1] / depth
            xp = px + pfx * qp[a, b, 0] / z
            yp = py + pfy * qp[a, b, 1] / z
            ok[a, b] = (expected[b] and depth >= near and depth <= far and u >= 0
                        and u < width and v >= 0 and v < height and z > 0 and xp >= 0
                        and xp < pwidth and yp >= 0 and yp < pheight)


@jit
def _towards(points, view, origins, unit, length):
    """``unit`` (p, 3) and ``length`` (p, 1): from each of ``points`` (p, 3) to the origin of
    its view, ``origins[view]`` (V, 3) mm, as a unit vector and a distance (mm)."""
    for i in range(points.shape[0]):
        x = origins[view[i], 0] - points[i, 0]
        y = origins[view[i], 1] - points[i, 1]
        z = origins[view[i], 2] - points[i, 2]
        norm = math.sqrt(x * x + y * y + z * z)
        unit[i, 0], unit[i, 1], unit[i, 2] = x / norm, y / norm, z / norm
        length[i, 0] = norm


def _to(points, view, origins):
    """(unit (p, 3), length (p, 1)): :func:`_towards`."""
    unit, length = np.empty((len(points), 3)), np.empty((len(points), 1))
    _towards(points, view, np.ascontiguousarray(origins, float), unit, length)
    return unit, length


def _in_view(surf: Surface, viewpoints, ctx: PlanContext, index: np.ndarray):
    """The pairs (view, sample) of ``viewpoints`` (V) and samples ``index`` (m,) where the view
    sees the sample but for occlusion, all views at once in the sensor frames: view (p,) int,
    sample (p,) int, its point (p, 3) mm, and from it the unit vector and distance (mm) to
    the view's camera (p, 3), (p, 1), and to its projector."""
    tc, sensor = ctx.tc, ctx.sensor
    poses = np.array([sensor_frame(v) for v in viewpoints])  # (V, 4, 4)
    cam, proj = ctx.device.camera, ctx.device.projector
    cameras = poses[:, :3, 3]
    projectors = cameras + poses[:, :3, :3] @ proj.centre
    # every sample in every sensor frame, q = Rᵀ(p − c) (V, m, 3), and in its projector's
    points = np.asarray(surf.points)
    q = (points[index][None] - cameras[:, None]) @ poses[:, :3, :3]
    ok = np.empty(q.shape[:2], bool)
    _framed(q, (q - proj.centre) @ proj.rotation, surf.expected[index],
            (cam.cx, cam.cy, cam.fx, cam.fy, float(cam.width), float(cam.height)),
            (proj.cx, proj.cy, proj.fx, proj.fy, float(proj.width), float(proj.height)),
            *map(float, tc.focus_limits_mm), ok)
    view, at = np.nonzero(ok)
    sample = index[at]
    p, n = points[sample], surf.normals[sample]
    to_cam, camera_mm = _to(p, view, cameras)
    to_proj, distance = _to(p, view, projectors)
    cos2, cos1 = np.cos(np.radians([tc.theta2_deg, tc.theta1_deg]))
    facing = ((np.einsum("ij,ij->i", n, to_cam) >= cos2)
              & (np.einsum("ij,ij->i", n, to_proj) >= cos1))
    white = instrument.projector_light(n, to_proj, to_cam, distance[:, 0], ctx.material,
                                       ctx.device)
    # the room's light is the world's and unknown here: judge the projector's light alone
    keep = facing & (white / 2 >= sensor.min_modulation_dn) & (white < sensor.full_scale_dn)
    return (view[keep], sample[keep], p[keep], (to_cam[keep], camera_mm[keep]),
            (to_proj[keep], distance[keep]))


def measurable_many(surf: Surface, viewpoints, ctx: PlanContext,
                    subset: np.ndarray | None = None) -> np.ndarray:
    """(V, n) bool: samples the planner predicts each of ``viewpoints`` measures, from what
    ``ctx`` knows (TC, the sensor, the nominal material).

    With ``subset`` (m,) int, only those samples are judged and the result is (V, m).

    A sample counts when it lies in the camera's image and the projector's field, in focus
    (depth along the axis within D1..D2), within θ2 of the camera and θ1 of the projector
    (Eqn 2.3), seen by both (ray tests on M), and lit by the nominal material to a fringe
    modulation above the sensor's minimum without saturating the camera. The geometry is
    judged for all views and samples at once (compiled loops over the pairs); the ray tests
    go to Open3D in two batches (to the view's camera for every pair kept, then to its
    projector where the camera sees).
    """
    index = np.arange(len(surf.points)) if subset is None else np.asarray(subset, int)
    seen = np.zeros((len(viewpoints), len(index)), bool)
    if not len(viewpoints) or not len(index):
        return seen
    position = np.full(len(surf.points), -1)
    position[index] = np.arange(len(index))
    step = max(1, PAIRS_PER_BATCH // len(index))
    for first in range(0, len(viewpoints), step):  # a batch of views at a time
        view, sample, p, camera, projector = _in_view(
            surf, viewpoints[first:first + step], ctx, index)
        if not len(view):
            continue
        # the camera's rays first, then the projector's for the pairs whose camera sees
        sees = clear_along(surf.scene, p, *camera)
        lit = clear_along(surf.scene, p[sees], projector[0][sees], projector[1][sees])
        seen[first + view[sees][lit], position[sample[sees][lit]]] = True
    return seen


def measurable(surf: Surface, viewpoint: Viewpoint, ctx: PlanContext,
               subset: np.ndarray | None = None) -> np.ndarray:
    """(n,) bool: samples the planner predicts this viewpoint measures
    (:func:`measurable_many` for one view); with ``subset``, the result has its length."""
    return measurable_many(surf, [viewpoint], ctx, subset)[0]


def measured_by_any(surf: Surface, viewpoints, ctx: PlanContext, batch: int = 64) -> np.ndarray:
    """(n,) bool: samples some of ``viewpoints`` is predicted to measure, ``batch`` views per
    ray batch (memory stays at batch x n)."""
    covered = np.zeros(len(surf.points), bool)
    for start in range(0, len(viewpoints), batch):  # a few batches of many views each
        covered |= measurable_many(surf, viewpoints[start:start + batch], ctx).any(axis=0)
    return covered


def coverage(surf: Surface, viewpoints, ctx: PlanContext) -> tuple[np.ndarray, float]:
    """Samples some viewpoint measures, and their share of the expected area (0..1)."""
    covered = measured_by_any(surf, list(viewpoints), ctx)
    total = surf.expected_area_mm2
    return covered, float(surf.weight[covered].sum() / total) if total else 0.0


def light_problem(ctx: PlanContext) -> str | None:
    """Why no surface of the nominal material could be measured in any view, if the light
    is why: one line for a message, or None.

    Too dark: the brightest the projector can make it (face on at the near focus limit,
    diffuse and the specular peak, Eqn 2.11) gives a fringe modulation under
    ``sensor.min_modulation_dn``. Too bright:
    the dimmest admissible view (θ1 off the projector, at the far focus limit, off the
    specular lobe) still saturates the camera. Both are what :func:`measurable_many` judges.

    >>> from core.model.constraints import TaskConstraints
    >>> from core.model.sensor import SensorConfig
    >>> light_problem(PlanContext(TaskConstraints(), SensorConfig(exposure=100.0)))[:40]
    'even the dimmest view saturates the came'
    >>> light_problem(PlanContext()) is None
    True
    """
    sensor, material, device = ctx.sensor, ctx.material, ctx.device
    level = device.white_dn
    near, far = ctx.tc.focus_limits_mm

    def falloff(depth_mm):  # (d_ref/d)² of the projector's light at a depth (Eqn 2.11)
        return (device.reference_mm / math.hypot(sensor.baseline_mm, depth_mm)) ** 2

    brightest = level * falloff(near) * (material.kd * material.albedo
                                         + material.ks * (material.n + 2) / 2)
    dimmest = (level * falloff(far) * material.kd * material.albedo
               * math.cos(math.radians(ctx.tc.theta1_deg)))
    if brightest / 2 < sensor.min_modulation_dn:
        return (f"the nominal material's fringe modulation is {brightest / 2:.3g} DN at best, "
                f"under sensor.min_modulation_dn = {sensor.min_modulation_dn:g}: raise "
                "sensor.exposure or sensor.projector_dn")
    if dimmest >= sensor.full_scale_dn:
        return (f"even the dimmest view saturates the camera ({dimmest:.4g} DN of full white "
                f"at full scale {sensor.full_scale_dn:g} DN): lower sensor.exposure or "
                "sensor.projector_dn")
    return None
