"""The uncertainty budget u of the error map (issue 16), checked against the simulated truth."""

import numpy as np
import pytest
import scipy.sparse
import trimesh

from core import settings

from core.evaluation import uncertainty
from core.evaluation.error_map import error_map, inspect
from core.evaluation.evaluator import Fused, scan_disagreement, sigma_along_m
from core.evaluation.registration import align_jointly
from core.model.samples import load_sample
from tests.plans import exact_v0, planned


def budget_of(name, seed, extra=()):
    part, world = load_sample(name)
    loop = planned(name, settings.parse_assignments(["tc.resolution_px=320x256", *extra]), seed)
    k = len(loop.records)
    _, emap, _ = inspect(loop.surf.mesh, loop.cloud_at(k), None, part.placement,
                         sigma=loop.sigma_at(k))
    budget = uncertainty.map_budget(emap, loop.surf, loop.evaluation, loop.pose_sigma_at(k))
    return loop, emap, budget, uncertainty.validate(emap, budget["u"], world, part.placement)


@pytest.mark.parametrize("name", ["pillar", "two_tone_plate"])
@pytest.mark.parametrize("seed", [1, 2])
def test_u_predicts_the_error_against_the_truth(name, seed):
    loop, emap, budget, check = budget_of(name, seed)
    # about 95 % of the points lie within 2u of the truth, as a Gaussian error of σ u would
    assert 0.93 <= check["within_2u"] <= 0.97, check
    # and u is not optimistic on average: the map's RMS error is within 1.2x of the RMS of u
    assert check["rms_error_over_rms_u"] <= 1.2, check
    if name == "pillar":  # nor much too cautious where the points are far from edges
        assert check["rms_error_over_rms_u"] >= 1 / 1.2, check
    # the parts: the pose errors the joint fit leaves, about one pose's over √N where many
    # scans overlap and never above one pose's, the noise the largest part
    n, pose = len(loop.scans), budget["pose"]
    assert 0 < pose.min() and pose.max() < loop.pose_sigma_mm
    assert 0.5 < np.median(pose) / (loop.pose_sigma_mm / np.sqrt(n)) < 2
    rms = uncertainty.summary(budget)["parts_rms_mm"]
    assert rms["noise"] == max(rms.values()) and rms["calibration"] == 0.0


def test_u_grows_where_the_scans_disagree_beyond_their_noise():
    # unaligned views off by 0.1 mm each: the scans' heights scatter more than their noise,
    # and the Birge ratio puts that scatter into u
    _, _, aligned, _ = budget_of("pillar", 3, ["world.pose_error_mm=0.1"])
    _, _, unaligned, _ = budget_of("pillar", 3, ["world.pose_error_mm=0.1",
                                                 "loop.align_scans=false"])
    rms = [uncertainty.summary(b)["parts_rms_mm"]["disagreement"] for b in (aligned, unaligned)]
    assert rms[1] > 2 * rms[0]


def test_the_birge_ratio_of_scans_that_agree_within_their_noise_is_near_zero():
    rng = np.random.default_rng(0)
    n, scans = 2000, 3
    sigma = 0.02
    heights = rng.normal(0.0, sigma, (scans, n))  # three scans of each sample, W = 1/σ²
    weight = np.full(n, scans / sigma ** 2)
    mean = heights.mean(axis=0)
    chi2 = ((heights - mean) ** 2).sum(axis=0) / sigma ** 2
    ring = scipy.sparse.diags([np.ones(n - 1), np.ones(n - 1)], [-1, 1], format="csr")
    fused = Fused(np.ones(n, bool), np.full(n, sigma), mean, 1 / np.sqrt(weight), chi2,
                  np.full(n, scans - 1.0), np.zeros(n), np.zeros((3, n)))
    agree = scan_disagreement(fused, ring)
    assert np.median(agree) < 0.3
    fused = Fused(np.ones(n, bool), np.full(n, sigma), mean, 1 / np.sqrt(weight), 9 * chi2,
                  np.full(n, scans - 1.0), np.zeros(n), np.zeros((3, n)))
    # scans that scatter three times their noise: a share of about sqrt(9 − 1)
    assert np.median(scan_disagreement(fused, ring)) == pytest.approx(np.sqrt(8), rel=0.15)


def box_samples(count=3000, seed=0):
    """Samples on a 200 x 200 x 100 mm box's top and four walls: points, normals (n, 3) and
    the face of each (n,) int, 0 the top."""
    rng = np.random.default_rng(seed)
    face = rng.integers(0, 5, count)
    uv = rng.uniform(-1, 1, (count, 2))
    points = np.zeros((count, 3))
    normals = np.zeros((count, 3))
    top = face == 0
    points[top] = np.c_[100 * uv[top], np.full(top.sum(), 100.0)]
    normals[top] = [0, 0, 1]
    for f, (axis, sign) in enumerate([(0, 1), (0, -1), (1, 1), (1, -1)], start=1):
        on = face == f
        points[on, axis] = sign * 100.0
        points[on, 1 - axis] = 100 * uv[on, 0]
        points[on, 2] = 50 + 50 * uv[on, 1]
        normals[on, axis] = sign
    return points, normals, face


def test_the_joint_fits_covariance_is_the_spread_of_its_pose_errors():
    # eight scans of a box, each of its top and two walls, with pose errors drawn as the
    # prior says: the fit's error, measured against those true errors in its own
    # covariance, is chi-squared with 6N degrees of freedom, and the frame the scans share
    # is fixed to about one pose's error over √N
    points, normals, face = box_samples()
    rng = np.random.default_rng(1)
    scans, sigma_h, prior_mm, prior_deg = 8, 0.01, 0.03, 0.003
    origins = np.c_[rng.uniform(-300, 300, (scans, 2)), np.full(scans, 700.0)]
    centre = points.mean(axis=0)
    jacobian = np.hstack([np.cross(points - centre, normals), normals])
    statistic, common = [], []
    for _ in range(20):
        omega = rng.normal(0, np.radians(prior_deg) / np.sqrt(3), (scans, 3))
        t_origin = rng.normal(0, prior_mm, (scans, 3))
        t_centre = t_origin + np.cross(omega, centre - origins)
        truth = np.c_[omega, t_centre]
        seen = np.zeros((scans, len(points)), bool)
        for s in range(scans):
            walls = rng.choice([1, 2, 3, 4], 2, replace=False)
            seen[s] = (face == 0) | np.isin(face, walls)
        heights = np.where(seen, truth @ jacobian.T + rng.normal(0, sigma_h, seen.shape), np.nan)
        fit = align_jointly(points, normals, heights, np.where(seen, sigma_h ** -2, 0.0),
                            origins, prior_mm=prior_mm, prior_deg=prior_deg, centre=centre)
        error = (fit.twists - truth).ravel()
        statistic.append(error @ np.linalg.solve(fit.covariance, error))
        common.append(np.abs((fit.twists - truth)[:, 3:].mean(axis=0)))
    dof = 6 * scans
    # the mean of 20 chi-squared draws of 48 dof: 48 ± 3σ (σ = sqrt(2·48/20))
    assert abs(np.mean(statistic) - dof) < 3 * np.sqrt(2 * dof / 20), np.mean(statistic)
    # the shared frame's position: about the prior over √N, far under one pose's error
    assert np.sqrt(np.mean(np.square(common))) < 2 * prior_mm / np.sqrt(scans)


def test_the_sigma_along_ms_normal_is_the_raw_points_error_in_every_band():
    # the step block's raw points without pose error: their true error along M's normal over
    # their σ is about 1 from the quietest to the noisiest 3 %, which the sensor's own
    # normal estimate overstates (about 0.65 there: grazing views)
    part, world, loop = exact_v0("step_block", "320x256", seed=1)
    error, ours, sensors = [], [], []
    for scan in loop.scans:
        emap = error_map(loop.surf.mesh, scan.points, 0.2)
        error.append(emap.distance_mm - world.deviation_at(
            trimesh.transform_points(emap.foot, np.linalg.inv(part.placement))))
        ours.append(sigma_along_m(loop.surf, scan.points, scan.viewpoint.position,
                                  scan.sigma_mm))
        sensors.append(scan.sigma_normal_mm)
    error, ours, sensors = map(np.concatenate, (error, ours, sensors))
    for sigma, low, high in ((ours, 0.85, 1.15), (sensors, 0.0, 0.8)):
        top = sigma >= np.quantile(sigma, 0.97)
        ratio = np.sqrt(np.mean(error[top] ** 2) / np.mean(sigma[top] ** 2))
        assert low <= ratio <= high, ratio
    for lo, hi in zip(*np.quantile(ours, [[0, 0.5, 0.9], [0.5, 0.9, 0.97]])):
        band = (ours >= lo) & (ours < hi)
        assert 0.9 <= np.sqrt(np.mean(error[band] ** 2) / np.mean(ours[band] ** 2)) <= 1.1
