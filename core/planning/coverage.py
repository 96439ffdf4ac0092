"""The planner's predicted coverage: what a viewpoint should measure, from M, TC and the
nominal material alone (never the world's truth). Λ calls the same prediction "measurable".
"""

from __future__ import annotations

import dataclasses

import numpy as np
import open3d as o3d
import trimesh

from core import sensor as instrument
from core.constraints import TaskConstraints
from core.part import Part
from core.reflectance import PhongMaterial
from core.sensor import SensorConfig
from core.viewpoint import Viewpoint, sensor_frame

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
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                        o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    return Surface(mesh, points, mesh.face_normals[face], face,
                   np.full(count, mesh.area / count), ~resting_faces(mesh, fixture_z)[face],
                   fixture_z, scene)


def unoccluded(scene, points, targets) -> np.ndarray:
    """(n,) bool: nothing of M lies between each point (n, 3) and its target (n, 3)."""
    span = targets - points
    length = np.linalg.norm(span, axis=1, keepdims=True)
    unit = span / length
    rays = np.hstack([points + 0.05 * unit, unit * (length - 0.1)]).astype(np.float32)
    return ~scene.test_occlusions(o3d.core.Tensor(rays), tnear=0.0, tfar=1.0).numpy()


def measurable(surf: Surface, viewpoint: Viewpoint, tc: TaskConstraints,
               sensor: SensorConfig | None = None, material: PhongMaterial | None = None,
               subset: np.ndarray | None = None) -> np.ndarray:
    """(n,) bool: samples the planner predicts this viewpoint measures.

    With ``subset`` (indices), only those samples are judged and the result has their length.

    A sample counts when it lies in the camera's image and the projector's field, in focus
    (depth along the axis within D1..D2), within θ2 of the camera and θ1 of the projector
    (Eqn 2.3), seen by both (ray tests on M), and lit by the nominal material to a fringe
    modulation above the sensor's minimum without saturating the camera.
    """
    sensor = sensor or SensorConfig()
    material = material or PhongMaterial()
    pose = sensor_frame(viewpoint)
    cam, proj = instrument.camera(tc), instrument.projector(tc, sensor)
    if subset is not None:
        surf = dataclasses.replace(surf, points=surf.points[subset], normals=surf.normals[subset],
                                   expected=surf.expected[subset])
    u, v, depth = instrument.project(surf.points, pose, cam)
    near, far = tc.focus_limits_mm
    ok = (depth >= near) & (depth <= far) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
    xp, yp, depth_p = instrument.project(surf.points, pose, proj)
    ok &= (depth_p > 0) & (xp >= 0) & (xp < proj.width) & (yp >= 0) & (yp < proj.height)
    camera_at = pose[:3, 3]
    projector_at = pose[:3, :3] @ proj.centre + pose[:3, 3]
    index = np.flatnonzero(ok & surf.expected)
    p, n = surf.points[index], surf.normals[index]
    to_cam = camera_at - p
    to_cam /= np.linalg.norm(to_cam, axis=1, keepdims=True)
    to_proj = projector_at - p
    distance = np.linalg.norm(to_proj, axis=1)
    to_proj /= distance[:, None]
    cos2, cos1 = np.cos(np.radians([tc.theta2_deg, tc.theta1_deg]))
    facing = (np.einsum("ij,ij->i", n, to_cam) >= cos2) & (np.einsum("ij,ij->i", n, to_proj) >= cos1)
    white = instrument.projector_light(n, to_proj, to_cam, distance, dataclasses.asdict(material),
                                       tc, sensor)
    # the room's light is the world's and unknown here: judge the projector's light alone
    bright = (white / 2 >= sensor.min_modulation_dn) & (white < sensor.full_scale_dn)
    keep = index[facing & bright]
    seen = np.zeros(len(surf.points), bool)
    if len(keep):
        both = (unoccluded(surf.scene, surf.points[keep], np.broadcast_to(camera_at, (len(keep), 3)))
                & unoccluded(surf.scene, surf.points[keep],
                              np.broadcast_to(projector_at, (len(keep), 3))))
        seen[keep[both]] = True
    return seen


def coverage(surf: Surface, viewpoints, tc: TaskConstraints, sensor: SensorConfig | None = None,
             material: PhongMaterial | None = None) -> tuple[np.ndarray, float]:
    """Samples some viewpoint measures, and their share of the expected area (0..1)."""
    covered = np.zeros(len(surf.points), bool)
    for viewpoint in viewpoints:  # one vectorised prediction per viewpoint
        covered |= measurable(surf, viewpoint, tc, sensor, material)
    total = surf.expected_area_mm2
    return covered, float(surf.weight[covered].sum() / total) if total else 0.0
