"""Registration of the fused cloud Pc to M: the robot base frame first, then robust ICP.

The scans arrive in the robot base frame through the nominal poses (the paper's [11]); the
robot's pose error leaves them slightly off. Point-to-plane ICP against the CAD surface
(Open3D) with a robust Tukey kernel refines the fit without letting a region that really
stands proud (the pillar's left side) drag the whole cloud onto the CAD.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import open3d as o3d
import trimesh

from core.errors import InputError


@dataclasses.dataclass(frozen=True)
class Registration:
    """A rigid correction of Pc onto M.

    Attributes
    ----------
    transform : (4, 4) float
        Applied to the cloud's points (base frame, mm).
    fitness : float
        Share of the (thinned) points with a CAD correspondence within the search distance.
    rmse_mm : float
        RMS point-to-plane residual of those correspondences after the fit.
    method : str
        "robot frame only", "ICP (point-to-plane, Tukey)" or, on a datum box only, "ICP on
        the datum box (point-to-plane, Tukey)".
    """

    transform: np.ndarray
    fitness: float
    rmse_mm: float
    method: str

    def apply(self, points) -> np.ndarray:
        return trimesh.transform_points(np.asarray(points, float), self.transform)


def cad_cloud(mesh: trimesh.Trimesh, spacing_mm: float = 1.0, seed: int = 0):
    """M sampled about every ``spacing_mm`` as an Open3D cloud with the CAD's outward normals."""
    count = int(min(400_000, max(5_000, mesh.area / spacing_mm ** 2)))
    points, face = trimesh.sample.sample_surface(mesh, count, seed=seed)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.normals = o3d.utility.Vector3dVector(mesh.face_normals[face])
    return cloud


def register(points, mesh: trimesh.Trimesh, *, icp: bool = True, voxel_mm: float = 2.0,
             max_distance_mm: float = 3.0, tukey_mm: float = 0.3,
             iterations: int = 40, method: str = "ICP (point-to-plane, Tukey)") -> Registration:
    """Register measured points (n, 3) in the base frame to the placed CAD ``mesh``.

    Parameters
    ----------
    points : (n, 3) float
        Pc in the robot base frame (mm), from the nominal poses.
    mesh : trimesh.Trimesh
        M, placed (mm).
    icp : bool
        False: keep the robot frame (identity).
    voxel_mm : float
        The cloud is thinned on this grid for the fit.
    max_distance_mm : float
        Correspondences farther than this are ignored.
    tukey_mm : float
        Scale of the Tukey loss: residuals well past it (a real deviation) get no weight.
    iterations : int
    method : str
        The name the result reports.

    Raises
    ------
    InputError
        If there are no points to register.
    """
    points = np.asarray(points, float)
    if len(points) == 0:
        raise InputError("nothing was measured, so there is nothing to register; check the "
                         "viewpoints and the sensor settings")
    if not icp:
        return Registration(np.eye(4), 1.0, float("nan"), "robot frame only")
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)).voxel_down_sample(
        voxel_mm)
    target = cad_cloud(mesh)
    estimation = o3d.pipelines.registration.TransformationEstimationPointToPlane(
        o3d.pipelines.registration.TukeyLoss(k=tukey_mm))
    result = o3d.pipelines.registration.registration_icp(
        source, target, max_distance_mm, np.eye(4), estimation,
        o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=iterations))
    return Registration(np.asarray(result.transformation), float(result.fitness),
                        float(result.inlier_rmse), method)
