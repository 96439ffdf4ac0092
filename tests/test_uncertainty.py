"""The uncertainty budget u of the error map (issue 16), checked against the simulated truth."""

import numpy as np
import pytest
import scipy.sparse

from core import settings, uncertainty
from core.error_map import inspect
from core.evaluator import Fused, scan_disagreement
from core.loop import FeedbackLoop
from core.samples import load_sample


def budget_of(name, seed, extra=()):
    part, world = load_sample(name)
    values = settings.parse_assignments(["tc.resolution_px=320x256", *extra])
    loop = FeedbackLoop(part, world, values, seed=seed)
    loop.run()
    k = len(loop.records)
    _, emap, _ = inspect(loop.surf.mesh, loop.cloud_at(k), None, part.placement,
                         sigma=loop.sigma_at(k))
    budget = uncertainty.map_budget(emap, loop.surf, loop.evaluation, loop.frame_sigma_at(k))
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
    # the parts: the frame's pose error over √N, the noise the largest part
    n = len(loop.scans)
    assert budget["pose"] == pytest.approx(np.full(len(emap.points), loop.pose_sigma_mm
                                                   / np.sqrt(n)))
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
