"""Registration of the fused cloud Pc to M: the robot base frame first, then robust ICP.

The scans arrive in the robot base frame through the nominal poses (the paper's [11]); the
robot's pose error leaves them slightly off. Point-to-plane ICP against the CAD surface
(Open3D) with a robust Tukey kernel refines the fit without letting a region that really
stands proud (the pillar's left side) drag the whole cloud onto the CAD.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import threading

import numpy as np
import open3d as o3d
import scipy.linalg
import scipy.sparse
import scipy.spatial
import trimesh
from scipy.spatial.transform import Rotation

from core.errors import InputError
from core.evaluation.voxels import grid_cells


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


def voxel_thinned(points, voxel_mm: float) -> np.ndarray:
    """(m, 3) float: ``points`` (n, 3) mm averaged per cell of a ``voxel_mm`` grid
    (Open3D's voxel down-sampling), as :func:`register` thins what it fits."""
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, float)))
    return np.asarray(cloud.voxel_down_sample(voxel_mm).points)


def register(points, mesh: trimesh.Trimesh, *, icp: bool = True, voxel_mm: float | None = 2.0,
             max_distance_mm: float = 3.0, tukey_mm: float = 0.3,
             iterations: int = 40, method: str = "ICP (point-to-plane, Tukey)",
             init=None, target=None) -> Registration:
    """Register measured points (n, 3) in the base frame to the placed CAD ``mesh``.

    Parameters
    ----------
    points : (n, 3) float
        Pc in the robot base frame (mm), from the nominal poses.
    mesh : trimesh.Trimesh
        M, placed (mm).
    icp : bool
        False: keep the robot frame (identity).
    voxel_mm : float or None
        The cloud is thinned on this grid for the fit (:func:`voxel_thinned`); None: the
        points are fitted as given (thinned already).
    max_distance_mm : float
        Correspondences farther than this are ignored.
    tukey_mm : float
        Scale of the Tukey loss: residuals well past it (a real deviation) get no weight.
    iterations : int
    method : str
        The name the result reports.
    init : (4, 4) float, optional
        The transform ICP starts from (default: the identity).
    target : open3d.geometry.PointCloud, optional
        The surface to fit onto, with normals (default: M sampled, :func:`cad_cloud`).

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
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(
        points if voxel_mm is None else voxel_thinned(points, voxel_mm)))
    target = cad_cloud(mesh) if target is None else target
    estimation = o3d.pipelines.registration.TransformationEstimationPointToPlane(
        o3d.pipelines.registration.TukeyLoss(k=tukey_mm))
    with one_thread():
        result = o3d.pipelines.registration.registration_icp(
            source, target, max_distance_mm,
            np.eye(4) if init is None else np.asarray(init, float), estimation,
            o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=iterations))
    return Registration(np.asarray(result.transformation), float(result.fitness),
                        float(result.inlier_rmse), method)



_ONE_THREAD = threading.Lock()


@contextlib.contextmanager
def one_thread():
    """Open3D on one thread for the block: its ICP sums the normal equations over threads
    in whatever order they finish, so that two fits of the same points differ in their last
    bits; on one thread the sum, and the fit, are the same every time (a plan depends on
    its inputs alone). A lock keeps two fits from restoring each other's thread count."""
    with _ONE_THREAD:
        before = o3d.utility.get_max_threads()
        o3d.utility.set_max_threads(1)
        try:
            yield
        finally:
            o3d.utility.set_max_threads(before)


@dataclasses.dataclass(frozen=True)
class Alignment:
    """A scan's rigid correction onto the fused surface of the scans before it.

    Attributes
    ----------
    transform : (4, 4) float
        Applied to the scan's points (base frame, mm); the identity when not aligned.
    overlap : int
        Surface samples both measured, that the fit used.
    rank : int
        Degrees of freedom the overlap fixes better than the arm's repeatability does (0-6):
        a plane fixes at most three (its height and two tilts); the others stay as they are.
    residual_mm : float
        Weighted RMS height difference on the overlap after the fit.
    shift_mm : float
        Largest move of a point of the overlap (mm).
    """

    transform: np.ndarray
    overlap: int
    rank: int
    residual_mm: float
    shift_mm: float


def height_jacobian(points: np.ndarray, normals: np.ndarray, centre) -> np.ndarray:
    """(n, 6) float: how the heights along ``normals`` at ``points`` (n, 3) change with a
    small motion (ω, t) about ``centre``: ((p − centre) × n, n)."""
    return np.hstack([np.cross(points - centre, normals), normals])


def motion(omega, t, centre) -> np.ndarray:
    """(4, 4) float: the rigid transform that moves points by −(ω × (p − centre) + t), ω
    (3,) rad and t (3,) mm small."""
    angle = float(np.linalg.norm(omega))
    transform = trimesh.transformations.rotation_matrix(
        -angle, omega if angle > 0 else [0, 0, 1], centre)
    transform[:3, 3] -= t
    return transform


def tukey_weights(residual: np.ndarray, base: np.ndarray, among=None) -> np.ndarray:
    """``base`` weights times Tukey's biweight of ``residual`` (in units of the expected
    spread), c = 4.685 robust σ (1.4826 × the median absolute residual, over ``among``, a
    mask, if given)."""
    spread = np.abs(residual if among is None else residual[among])
    c = 4.685 * max(1.4826 * float(np.median(spread)), 1e-12)
    return base * np.clip(1 - (residual / c) ** 2, 0, None) ** 2


def align_heights(points: np.ndarray, normals: np.ndarray, height: np.ndarray,
                  weight: np.ndarray, reference_height: np.ndarray,
                  reference_weight: np.ndarray, *, prior_mm: float = 0.03,
                  prior_deg: float = 0.003, min_overlap: int = 30,
                  max_shift_mm: float = 0.5, iterations: int = 4) -> Alignment:
    """The small rigid motion that brings one scan's surface onto a reference surface, both
    given as heights along the normals at the same samples (a point-to-plane step of ICP on
    the planner's samples, with the matching already done).

    For the overlap's samples p_i (normals n_i), with height difference r_i = h_i − h_ref,i
    and the small motion (ω, t) about the overlap's centre, r_i ≈ (p_i × n_i)·ω + n_i·t. The
    estimate is the posterior mode under the arm's pose error: weighted least squares,
    w_i = 1/(1/W_i + 1/W_ref,i), with a Gaussian prior of σ ``√2·prior_mm`` per axis on t
    and ``√2·prior_deg`` on ω (two poses' errors between the scan and the reference), and a
    Tukey re-weighting (c = 4.685 robust σ) so that a region where the two really differ
    does not tilt the fit. Directions the overlap does not constrain stay at the prior's 0;
    a bias of the data that only a motion far beyond the arm's error would explain is left
    as it is rather than fitted. The points then move by −(ω × p + t).

    Parameters
    ----------
    points, normals : (n, 3) float
        The samples (mm, base frame) and their unit normals.
    height, weight : (n,) float
        The scan's height along the normal (mm; NaN where it has none) and Σ 1/σ² there.
    reference_height, reference_weight : (n,) float
        The same for the reference surface.
    prior_mm, prior_deg : float
        The arm's pose repeatability per pose (σ; position per axis, rotation).
    min_overlap : int
        Fewer common samples: no correction.
    max_shift_mm : float
        A correction that moves a point of the overlap farther than this (along the surface
        or off it) is not a pose error's: no correction.

    Returns
    -------
    Alignment

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> p = np.c_[rng.uniform(-50, 50, (500, 2)), np.zeros(500)]
    >>> n = np.tile([0.0, 0.0, 1.0], (500, 1))
    >>> h = 0.04 + 1e-5 * p[:, 0]           # 0.04 mm high and tilted by 1e-5 rad
    >>> a = align_heights(p, n, h, np.full(500, 1e4), np.zeros(500), np.full(500, 1e4))
    >>> a.rank, round(a.residual_mm, 4)
    (3, 0.0)
    """
    both = (weight > 0) & (reference_weight > 0) & np.isfinite(height) \
        & np.isfinite(reference_height)
    index = np.flatnonzero(both)
    identity = Alignment(np.eye(4), len(index), 0, float("nan"), 0.0)
    if len(index) < min_overlap or prior_mm + prior_deg <= 0:
        return identity
    p, n = points[index], normals[index]
    centre = p.mean(axis=0)
    arm = p - centre
    jacobian = height_jacobian(p, n, centre)  # (m, 6): d(height)/d(ω, t)
    residual = height[index] - reference_height[index]
    base = 1.0 / (1.0 / weight[index] + 1.0 / reference_weight[index])
    # the prior's information, two poses' errors: (√2 σ)^-2 per component (0 sigma: fixed)
    sigma = np.sqrt(2.0) * np.r_[np.full(3, np.radians(prior_deg)), np.full(3, prior_mm)]
    prior = 1.0 / np.maximum(sigma, 1e-12) ** 2
    w = base.copy()
    x = np.zeros(6)
    for _ in range(iterations):  # IRLS with Tukey's biweight
        normal = (jacobian * w[:, None]).T @ jacobian + np.diag(prior)
        x = np.linalg.solve(normal, jacobian.T @ (w * residual))
        r = (residual - jacobian @ x) * np.sqrt(base)  # in units of the expected spread
        w = tukey_weights(r, base)
    # degrees of freedom the data fix better than the prior does
    scaled = np.linalg.eigvalsh((jacobian * w[:, None]).T @ jacobian / prior[:, None] ** 0.5
                                / prior[None, :] ** 0.5)
    rank = int((scaled > 1.0).sum())
    omega, t = x[:3], x[3:]
    # the largest move of a point of the overlap, along the surface too
    shift = float(np.linalg.norm(np.cross(omega, arm) + t, axis=1).max())
    if rank == 0 or shift > max_shift_mm or not np.isfinite(shift):
        return identity
    transform = motion(omega, t, centre)
    after = residual - jacobian @ x
    rms = float(np.sqrt((w * after ** 2).sum() / max(w.sum(), 1e-300)))
    return Alignment(transform, len(index), rank, rms, shift)


@dataclasses.dataclass(frozen=True)
class JointAlignment:
    """Every scan's rigid correction at once, and how sure the fit is of it.

    Attributes
    ----------
    transforms : (N, 4, 4) float
        Applied to each scan's points (base frame, mm).
    twists : (N, 6) float
        The corrections as small motions (ω rad, t mm) about ``centre``: points move by
        −(ω × (p − centre) + t).
    covariance : (6N, 6N) float
        The posterior covariance of the twists' error (the pose errors left after the fit).
    centre : (3,) float
    overlap : int
        Samples two scans or more measured, that the fit used.
    """

    transforms: np.ndarray
    twists: np.ndarray
    covariance: np.ndarray
    centre: np.ndarray
    overlap: int

    def height_sigma_mm(self, normals, points, shares) -> np.ndarray:
        """(n,) float: σ (mm) along the normal at samples ``points`` (n, 3) with ``normals``
        of a fused surface whose scans weigh in by ``shares`` (N, n) (each column summing
        to 1, a scan's Σ 1/σ² share): sqrt(aᵀ Σ a), a the scans' weighted height Jacobians.
        """
        jacobian = height_jacobian(points, normals, self.centre)  # (n, 6)
        shares = np.asarray(shares, float)
        out = np.zeros(len(points))
        for first in range(0, len(points), 4096):  # (chunk, 6N) at a time
            part = slice(first, first + 4096)
            a = (shares[:, part].T[:, :, None] * jacobian[part, None, :]).reshape(
                len(jacobian[part]), -1)
            out[part] = ((a @ self.covariance) * a).sum(axis=1)
        return np.sqrt(np.maximum(out, 0.0))


def _scan_pairs(seen: np.ndarray) -> tuple[scipy.sparse.csr_matrix, np.ndarray]:
    """The samples each two scans share, for the coupling terms of :func:`align_jointly`.

    ``seen`` (N, m) bool: scan s has sample j. Returns a sparse (N², m) matrix with an entry
    at row s·N + t, column j for every pair s ≤ t of the scans that have sample j, its values
    to be set (``data``), and (2, nnz) int32, the s and t of each entry in ``data``'s order.
    With values W_sj W_tj / T_j, its product with the samples' J_jᵀ J_j (m, 36) is every
    block Σ_j W_sj W_tj / T_j J_jᵀ J_j with s ≤ t at once, one pass over the pairs (about
    c_j²/2 for the c_j scans that have sample j: 16 bytes each), where a product of two
    (N, m) matrices for each entry of the 6 × 6 block went over every sample 21 times.
    """
    count, m = seen.shape
    sample, scan = np.nonzero(seen.T)  # by sample, then scan: each sample's scans together
    per_sample = np.bincount(sample, minlength=m)
    start = np.concatenate([[0], np.cumsum(per_sample)[:-1]])
    repeat = per_sample[sample] - (np.arange(len(sample)) - start[sample])  # itself and after
    first = np.repeat(np.arange(len(sample), dtype=np.int32), repeat)
    second = first + (np.arange(len(first), dtype=np.int32)
                      - np.repeat((np.cumsum(repeat) - repeat).astype(np.int32), repeat))
    s, t = scan[first].astype(np.int32), scan[second].astype(np.int32)
    del second
    row = s * count + t
    # by row, the samples in order within each (they come by sample): a stable sort, the
    # radix sort of small integers where the rows fit them
    order = np.argsort(row.astype(np.int16) if count * count <= 2 ** 15 else row, kind="stable")
    pairs = scipy.sparse.csr_matrix(
        (np.zeros(len(order)), sample[first][order].astype(np.int32),
         np.concatenate([[0], np.cumsum(np.bincount(row, minlength=count * count))])),
        shape=(count * count, m))
    return pairs, np.stack([s[order], t[order]])


def align_jointly(points: np.ndarray, normals: np.ndarray, heights: np.ndarray,
                  weights: np.ndarray, origins: np.ndarray, *, prior_mm: float = 0.03,
                  prior_deg: float = 0.003, min_overlap: int = 30, iterations: int = 4,
                  centre: np.ndarray | None = None) -> JointAlignment:
    """All scans' rigid corrections in one fit: each scan's heights along the normals brought
    onto those of the others where they overlap, every scan's pose error with its prior.

    Scan s has height h_sj (mm, along the normal n_j; NaN where it has no point) and weight
    W_sj (Σ 1/σ²) at sample p_j. A small motion ξ_s = (ω_s, t_s) about the samples' centre c
    changes its heights by J_j ξ_s, J_j = ((p_j − c) × n_j, n_j). The fit minimises

        Σ_j Σ_s W_sj (h_sj − J_j ξ_s − H_j)² + Σ_s ξ_sᵀ P_s⁻¹ ξ_s

    over the motions and the surface H (eliminated in closed form, so a sample adds only
    where two scans or more have it: a real deviation of the part, common to every scan,
    moves none of them). P_s is the arm's pose error about the scan's sensor origin o_s,
    rotation σ ``prior_deg`` about a random axis (σ/√3 per component) and position
    ``prior_mm`` per axis, moved to c: t_c = t_o + ω × (c − o_s). The prior fixes the frame
    the scans share (their mean pose error, over √N) and the motions the overlaps do not
    constrain. Tukey re-weighting (c = 4.685 robust σ) of each scan's residual about H keeps
    an edge or a glare spot from pulling the fit. The posterior covariance (the inverse of
    the normal matrix at the last weights) is what the fit leaves of the pose errors.

    Parameters
    ----------
    points, normals : (n, 3) float
        The samples (mm, base frame) and their unit normals.
    heights, weights : (N, n) float
        Each scan's height along the normal and Σ 1/σ² per sample (weight 0: none).
    origins : (N, 3) float
        Each scan's sensor origin (mm, base frame).
    prior_mm, prior_deg : float
        The arm's pose repeatability (σ).
    min_overlap : int
        Fewer samples shared by two scans: no correction (the prior alone).
    centre : (3,) float, optional
        The point the motions turn about (default: the samples' mean).

    Returns
    -------
    JointAlignment

    Examples
    --------
    Two scans of a plane, one 0.05 mm high: the fit splits the difference, each scan moving
    by about half of it, as their equal priors say.

    >>> rng = np.random.default_rng(0)
    >>> p = np.c_[rng.uniform(-50, 50, (800, 2)), np.zeros(800)]
    >>> n = np.tile([0.0, 0.0, 1.0], (800, 1))
    >>> h = np.vstack([np.zeros(800), np.full(800, 0.05)])
    >>> fit = align_jointly(p, n, h, np.full((2, 800), 1e4), np.array([[0, 0, 600.0]] * 2))
    >>> fit.twists[:, 5].round(3)
    array([-0.025,  0.025])
    """
    heights = np.asarray(heights, float)
    weights = np.where(np.isfinite(heights), np.asarray(weights, float), 0.0)
    count, n = weights.shape
    if centre is None:
        centre = points.mean(axis=0) if len(points) else np.zeros(3)
    shared = (weights > 0).sum(axis=0) >= 2
    index = np.flatnonzero(shared)
    # the prior about each sensor origin, moved to the centre: ξ_c = T ξ_o
    sigma_omega = np.radians(prior_deg) / np.sqrt(3.0)
    prior_cov = np.zeros((count, 6, 6))
    for s, origin in enumerate(np.asarray(origins, float)):  # a 6 x 6 per scan
        lever = centre - origin
        cross = np.array([[0, -lever[2], lever[1]], [lever[2], 0, -lever[0]],
                          [-lever[1], lever[0], 0]])
        move = np.block([[np.eye(3), np.zeros((3, 3))], [-cross, np.eye(3)]])
        base = np.diag(np.r_[np.full(3, sigma_omega ** 2), np.full(3, prior_mm ** 2)])
        prior_cov[s] = move @ base @ move.T
    prior_info = scipy.linalg.block_diag(*[np.linalg.pinv(c) for c in prior_cov])
    twists = np.zeros((count, 6))
    if len(index) < min_overlap:
        covariance = scipy.linalg.block_diag(*prior_cov)
        return JointAlignment(np.tile(np.eye(4), (count, 1, 1)), twists, covariance, centre,
                              len(index))
    p, nrm = points[index], normals[index]
    jacobian = height_jacobian(p, nrm, centre)  # (m, 6)
    outer = jacobian[:, :, None] * jacobian[:, None, :]  # (m, 6, 6)
    h = np.nan_to_num(heights[:, index])
    w = weights[:, index].copy()
    base_w = w.copy()
    pairs, pair_scans = _scan_pairs(base_w > 0)
    for _ in range(iterations):  # IRLS with Tukey's biweight on each scan's residual
        total = w.sum(axis=0)
        share = np.divide(w, total, out=np.zeros_like(w), where=total > 0)
        # the normal matrix: Σ_j (diag(W_j) − W_j W_jᵀ / T_j) ⊗ J_jᵀ J_j, plus the prior
        diagonal = np.einsum("sj,jkl->skl", w, outer)
        scaled = share * np.sqrt(total)  # W_sj / √T_j
        pairs.data = scaled[pair_scans[0], pairs.indices] * scaled[pair_scans[1], pairs.indices]
        upper = (pairs @ outer.reshape(-1, 36)).reshape(count, count, 6, 6)  # s ≤ t
        coupled = upper + upper.transpose(1, 0, 2, 3)  # block (t, s) is block (s, t)
        coupled[np.arange(count), np.arange(count)] -= upper[np.arange(count), np.arange(count)]
        normal = -coupled
        normal[np.arange(count), np.arange(count)] += diagonal
        normal = normal.transpose(0, 2, 1, 3).reshape(6 * count, 6 * count) + prior_info
        mean = (share * h).sum(axis=0)
        rhs = ((w * (h - mean))[:, :, None] * jacobian[None]).sum(axis=1).ravel()
        twists = np.linalg.solve(normal, rhs).reshape(count, 6)
        moved = h - twists @ jacobian.T  # (N, m)
        surface = np.divide((w * moved).sum(axis=0), w.sum(axis=0),
                            out=np.zeros(len(index)), where=w.sum(axis=0) > 0)
        r = (moved - surface) * np.sqrt(base_w)
        w = tukey_weights(r, base_w, among=base_w > 0)
    covariance = np.linalg.inv(normal)
    transforms = np.array([motion(omega, t, centre) for omega, t in zip(twists[:, :3],
                                                                          twists[:, 3:])])
    return JointAlignment(transforms, twists, covariance, centre, len(index))


CORRELATION_MM = 20.0  # the as-built surface's errors are alike over about this distance
SEARCH_STEPS_MM = (1.0, 0.4)  # ICP's later search distances, after the tolerance (x 3 mm)
TARGET_MM = 1.5  # the spacing of the surface a setup is fitted onto
# a motion the setup's points fix this much less (in variance, rotations at the points'
# radius) than the motion they fix best is left where the operator put the part
WEAK = 1e-2


@dataclasses.dataclass(frozen=True)
class SetupRegistration:
    """A setup's correction onto M: where its part really stands against the plan's
    placement, as its first scans show it.

    Attributes
    ----------
    transform : (4, 4) float
        Applied to the setup's measured points (base frame, mm): nominal-placement frame
        from measured.
    covariance : (6, 6) float
        Of the correction's small motion (ω rad, t mm) about ``centre``.
    centre : (3,) float
        The points' centre (mm, base frame).
    fitness, rmse_mm : float
        ICP's share of points with a CAD correspondence, and their RMS residual (mm).
    points : int
        Points the fit used.
    unfixed : int
        Motions (of six) the points do not fix (a plane leaves three: its two slides and its
        spin): left at the plan's placement, their σ the operator's, ``tolerance_mm`` / 3.
    """

    transform: np.ndarray
    covariance: np.ndarray
    centre: np.ndarray
    fitness: float
    rmse_mm: float
    points: int
    unfixed: int = 0

    def sigma_along(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """(n,) float: the correction's σ along ``normals`` at ``points`` (n, 3) mm."""
        jac = height_jacobian(np.asarray(points, float), np.asarray(normals, float),
                              self.centre)
        return np.sqrt(np.einsum("ij,jk,ik->i", jac, self.covariance, jac))

    def block(self) -> dict:
        """The report's ``registration`` of a setup: the move it found, its σ and the fit."""
        rotation = self.transform[:3, :3]
        turn = math.degrees(math.acos(np.clip((np.trace(rotation) - 1) / 2, -1.0, 1.0)))
        sigma = np.sqrt(np.diag(self.covariance))
        return {"method": "ICP onto M (point-to-plane, Tukey), coarse to fine",
                "shift_mm": np.round(self.transform[:3, 3] + rotation @ self.centre
                                     - self.centre, 4).tolist(),
                "turn_deg": round(turn, 5),
                "sigma_shift_mm": np.round(sigma[3:], 5).tolist(),
                "sigma_turn_deg": np.round(np.degrees(sigma[:3]), 6).tolist(),
                "fitness": round(self.fitness, 5), "rmse_mm": round(self.rmse_mm, 5),
                "points": self.points, "motions_not_fixed": self.unfixed}


def register_setup(points: np.ndarray, mesh: trimesh.Trimesh, tolerance_mm: float,
                   voxel_mm: float = 2.0, pose_sigma=(0.0, 0.0, 0.0), scans: int = 1,
                   reference=None) -> SetupRegistration:
    """Register a setup's first measured points onto the placed CAD ``mesh``: ICP from the
    plan's placement, its search distance ``tolerance_mm`` (how far the operator may have
    put the part) and then 3 and 1.2 mm. A motion the points do not fix (:func:`_weak`: a
    flat face seen alone leaves its slides and spin free, and ICP would drift along them) is
    taken out of each stage's fit and left where the operator put the part, with the
    operator's σ, ``tolerance_mm`` / 3 (a turn: that at the points' RMS radius).

    The covariance is the spread of the point-to-plane fit over the thinned points with a
    CAD correspondence (J: :func:`core.evaluation.registration.height_jacobian`), bootstrapped over
    patches of CORRELATION_MM (:func:`_patch_bootstrap`: their residuals — the part's own
    deviation from M, above all — are alike within a patch, not independent), plus the mean
    of the scans' pose errors, which moves all their points together.

    Parameters
    ----------
    points : (n, 3) float
        The setup's measured points (base frame, mm), at the nominal poses.
    mesh : trimesh.Trimesh
        M at the setup's planned placement (mm).
    tolerance_mm : float
        The largest misplacement to search (mm).
    voxel_mm : float
        The points are thinned on this grid for the fit.
    pose_sigma : (3,) float
        One scan's pose σ as the arm states it: position (mm), rotation (deg) and the
        standoff (mm) at which the rotation moves the points.
    scans : int
        The scans the points come from: each stands where its pose error put it, and the fit
        of them all keeps their mean error.
    reference : (m, 3) float, optional
        The earlier setups' fused surface, in this setup's planned frame (mm): fitted onto
        where it lies (the part as built, its deviation from M and all), M elsewhere.

    Returns
    -------
    SetupRegistration
    """
    points = np.asarray(points, float)
    if len(points) < 100:
        raise InputError("the setup's first scans hold too few points to find where the part "
                         "stands; check the second setup's views (cell.setups)")
    transform = np.eye(4)
    target = _target(mesh, reference)
    seen = points[grid_cells(points, voxel_mm)[1]]  # one point per voxel, as measured
    _, gap, face = _closest(mesh, seen)
    near = gap < tolerance_mm
    centre, length = seen[near].mean(axis=0), _radius(seen[near])
    weak = _weak(height_jacobian(seen[near], mesh.face_normals[face[near]], centre), length)
    source = voxel_thinned(points, voxel_mm)  # what each stage fits, thinned once
    for distance in (tolerance_mm, *(3.0 * s for s in SEARCH_STEPS_MM)):
        # the loss as wide as the stage's search: a narrow one would ignore the walls a
        # misplacement of mm moves, and fit the faces it slides along alone
        fit = register(source, mesh, max_distance_mm=max(distance, 1.0), voxel_mm=None,
                       tukey_mm=max(0.3, distance / 2), init=transform, iterations=60,
                       target=target)
        transform = fit.transform if not weak.shape[1] else _without(fit.transform, weak,
                                                                     centre, length)
    # the fit's correspondences, to say how well they fix the six degrees of freedom
    thinned = trimesh.transform_points(seen, transform)
    closest, _, face = _closest(mesh, thinned)
    normals = mesh.face_normals[face]
    residual = np.einsum("ij,ij->i", thinned - closest, normals)
    near = np.linalg.norm(thinned - closest, axis=1) < 3.0 * SEARCH_STEPS_MM[-1]
    p, n, r = thinned[near], normals[near], residual[near]
    centre = p.mean(axis=0)
    covariance = _patch_bootstrap(height_jacobian(p, n, centre), r, p)
    if weak.shape[1]:  # what the points leave free: the operator's placement, its σ
        free = _weak(height_jacobian(p, n, centre), length)
        scale = np.array([length] * 3 + [1.0] * 3)
        covariance = covariance + (tolerance_mm / 3.0) ** 2 * (free @ free.T) / np.outer(
            scale, scale)
    # the scans' own pose errors, which the fit averages: a turn about the sensor moves the
    # part by the turn times the standoff
    position_mm, rotation_deg, standoff_mm = pose_sigma
    turn = math.radians(rotation_deg)
    covariance = covariance + np.diag([turn ** 2] * 3 + [position_mm ** 2
                                                         + (turn * standoff_mm) ** 2] * 3) / scans
    return SetupRegistration(transform, covariance, centre, fit.fitness, fit.rmse_mm, len(p),
                             int(weak.shape[1]))


def _radius(points: np.ndarray) -> float:
    """The RMS distance (mm) of ``points`` (n, 3) from their centre: how far a small turn
    about it moves them, per radian."""
    return float(np.sqrt(np.mean(np.sum((points - points.mean(axis=0)) ** 2, axis=1))))


def _weak(jac: np.ndarray, length: float) -> np.ndarray:
    """(6, w) float: the motions a point-to-plane fit with Jacobian ``jac`` (m, 6) leaves
    free, as orthonormal columns in (ω · ``length``, t) mm: the eigenvectors of JᵀJ whose
    eigenvalue is below WEAK of the largest (none for a part seen from several sides)."""
    scaled = jac / np.array([length] * 3 + [1.0] * 3)
    values, vectors = np.linalg.eigh(scaled.T @ scaled / len(scaled))
    return vectors[:, values < WEAK * values.max()]


def _without(transform: np.ndarray, weak: np.ndarray, centre, length: float) -> np.ndarray:
    """(4, 4) float: ``transform`` with its motion along ``weak`` (:func:`_weak`) taken
    out: its rotation vector and shift about ``centre`` as (ω, t) of :func:`motion`,
    projected off the weak columns."""
    rotation = transform[:3, :3]
    omega = -Rotation.from_matrix(rotation).as_rotvec()
    shift = np.asarray(centre) - rotation @ centre - transform[:3, 3]
    scaled = np.concatenate([omega * length, shift])
    kept = scaled - weak @ (weak.T @ scaled)
    return motion(kept[:3] / length, kept[3:], centre)


def _target(mesh: trimesh.Trimesh, reference):
    """The surface a setup is fitted onto, as an Open3D cloud with normals: the earlier
    setups' measured points (thinned to TARGET_MM; M's normals at their closest triangles)
    where they lie, M sampled every TARGET_MM (:func:`core.evaluation.registration.cad_cloud`)
    farther than two of those from them."""
    cad = cad_cloud(mesh, TARGET_MM)
    if reference is None or len(reference) == 0:
        return cad
    reference = np.asarray(reference, float)
    measured = reference[grid_cells(reference, TARGET_MM)[1]]
    _, distance, face = _closest(mesh, measured)
    measured, face = measured[distance < 3.0], face[distance < 3.0]  # the part, not strays
    points = np.asarray(cad.points)
    away = ~np.isfinite(scipy.spatial.cKDTree(measured).query(
        points, distance_upper_bound=2 * TARGET_MM, workers=-1)[0])  # none within two
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(
        np.vstack([measured, points[away]])))
    target.normals = o3d.utility.Vector3dVector(
        np.vstack([mesh.face_normals[face], np.asarray(cad.normals)[away]]))
    return target


def _patch_bootstrap(jac: np.ndarray, residual: np.ndarray, points: np.ndarray,
                     draws: int = 400, seed: int = 0) -> np.ndarray:
    """(6, 6) float: the covariance of a point-to-plane fit's motion (ω, t) from its
    correspondences (Jacobian ``jac`` (m, 6), residuals (m,) mm at ``points`` (m, 3)), by a
    bootstrap over patches of CORRELATION_MM: the residuals within a patch (the part's own
    deviation from M, above all) are alike, so patches, not points, are the independent
    pieces. Each draw re-weights the patches (multinomial) and solves the fit's normal
    equations again; the spread of the solutions is the covariance."""
    _, patch = np.unique(np.floor(points / CORRELATION_MM).astype(np.int64), axis=0,
                         return_inverse=True)
    patch = patch.ravel()
    count = int(patch.max()) + 1
    # per patch: JᵀJ (count, 6, 6) and Jᵀr (count, 6), each entry summed by bincount
    products = np.column_stack([(jac[:, :, None] * jac[:, None, :]).reshape(-1, 36),
                                jac * residual[:, None]])
    sums = np.stack([np.bincount(patch, column, minlength=count) for column in products.T],
                    axis=1)
    normal, moment = sums[:, :36].reshape(count, 6, 6), sums[:, 36:]
    rng = np.random.default_rng(seed)
    weights = rng.multinomial(count, np.full(count, 1.0 / count), size=draws).astype(float)
    solutions = np.linalg.solve(np.einsum("dp,pij->dij", weights, normal)
                                + 1e-9 * np.eye(6),
                                np.einsum("dp,pi->di", weights, moment)[:, :, None])[:, :, 0]
    return np.cov(solutions, rowvar=False)


def _closest(mesh: trimesh.Trimesh, points: np.ndarray):
    """The closest points of ``mesh`` to ``points`` (n, 3), their distances and triangles
    (Open3D's ray scene)."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                        o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    answer = scene.compute_closest_points(o3d.core.Tensor(points.astype(np.float32)))
    closest = answer["points"].numpy().astype(float)
    face = answer["primitive_ids"].numpy().astype(np.int64)
    return closest, np.linalg.norm(points - closest, axis=1), face
