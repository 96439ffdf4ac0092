"""The uncertainty budget u of the error map E: a standard uncertainty (mm) per point, from
its parts, and its check against the simulated truth.

Each point of E (Eqn 2.16) is a thinned mean of measured points; its deviation D carries

- the fringe noise: the thinned point's σ along the normal (``ErrorMap.sigma_mm``);
- the disagreement of the overlapping scans beyond that noise: the noise inflated by the
  Birge ratio of the scans' heights about the fused surface near it (Λ's
  ``disagreement_ratio``);
- the calibration's residual along the normal where a calibration is used (Λ's
  ``residual_mm``);
- the robot's pose error of Pc's frame, seen along the normal (:func:`pose_sigma_mm`): the
  scans are aligned onto one another (:func:`core.evaluator.align`), and the frame they share
  is the mean of their poses (:func:`consensus`), so it is off by the pose error over √N.

u = sqrt(noise² + disagreement² + calibration² + pose²). The planner's knowledge only: the
arm's stated repeatability, the sensor's σ, the data; never the world's truth, which only
:func:`validate` reads.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.spatial
import trimesh

PARTS = ("noise", "disagreement", "calibration", "pose")


def pose_sigma_mm(repeatability_mm: float, repeatability_deg: float,
                  standoff_mm: float) -> float:
    """σ (mm) of one pose error seen along a surface normal.

    The position error (σ per axis) moves a point along any normal by its full σ; the
    rotation's (σ about a random axis through the sensor) moves a point at the standoff S
    by σ_θ·S across the line of sight, of which a surface tilted from the view sees a share:
    half its variance is taken, as on a face about 45° to the view.

    >>> round(pose_sigma_mm(0.03, 0.003, 600.0), 4)
    0.0373
    """
    rotation = math.radians(repeatability_deg) * standoff_mm
    return math.sqrt(repeatability_mm ** 2 + rotation ** 2 / 2)


def twist(transform: np.ndarray) -> np.ndarray:
    """(6,) float: a small rigid motion (4, 4) as (ω, τ): rotation vector (rad) and the
    translation (mm), to first order."""
    r = np.asarray(transform, float)
    omega = 0.5 * np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return np.r_[omega, r[:3, 3]]


def consensus(transforms) -> np.ndarray:
    """(4, 4) float: the frame of the mean pose of N aligned scans.

    Aligned onto one another, the scans all carry the first scan's pose error e_1, and the
    alignment of scan k undid e_k − e_1. The mean of those (0 for the first, and for a scan
    that was not aligned) estimates e_1 − ē, and ē, the mean of N independent pose errors, is
    the pose error over √N: undoing the mean alignment leaves that. ``transforms``: the
    alignment of each scan (None for the identity).

    >>> move = np.eye(4); move[2, 3] = 0.06
    >>> consensus([None, move, move])[2, 3].round(3)
    np.float64(-0.04)
    """
    motions = [twist(t) for t in transforms if t is not None]
    if not motions:
        return np.eye(4)
    mean = np.sum(motions, axis=0) / len(transforms)
    omega, tau = mean[:3], mean[3:]
    angle = float(np.linalg.norm(omega))
    out = trimesh.transformations.rotation_matrix(-angle, omega if angle > 0 else [0, 0, 1])
    out[:3, 3] = -tau
    return out


def map_budget(emap, surf, evaluation, frame_sigma_mm: float) -> dict[str, np.ndarray]:
    """Per point of ``emap``: the parts of u and u itself (mm), as a dict of (m,) float
    keyed by :data:`PARTS` and ``"u"``.

    Parameters
    ----------
    emap : core.error_map.ErrorMap
        With the thinned points' σ (``sigma_mm``).
    surf : core.planning.coverage.Surface
        The planner's samples of M; each point takes the disagreement and the calibration
        residual of the sample nearest its CAD foot.
    evaluation : core.evaluator.Evaluation
        Λ of the cloud the map was made from.
    frame_sigma_mm : float
        The pose error of Pc's frame along the normal (mm).
    """
    if emap.sigma_mm is None:
        raise ValueError("the error map needs its points' σ (inspect with sigma=...)")
    _, nearest = scipy.spatial.cKDTree(surf.points).query(emap.foot, workers=-1)
    ratio = np.nan_to_num(evaluation.disagreement_ratio[nearest], posinf=0.0)
    residual = np.nan_to_num(evaluation.residual_mm[nearest], posinf=0.0)
    parts = {"noise": np.asarray(emap.sigma_mm, float),
             "disagreement": ratio * emap.sigma_mm,
             "calibration": residual,
             "pose": np.full(len(emap.distance_mm), float(frame_sigma_mm))}
    parts["u"] = np.sqrt(sum(v ** 2 for v in parts.values()))
    return parts


def summary(budget: dict[str, np.ndarray]) -> dict:
    """The report's ``uncertainty`` block: the RMS of u and of each part (mm)."""
    return {"rms_u_mm": round(float(np.sqrt(np.mean(budget["u"] ** 2))), 5),
            "median_u_mm": round(float(np.median(budget["u"])), 5),
            "parts_rms_mm": {p: round(float(np.sqrt(np.mean(budget[p] ** 2))), 5)
                             for p in PARTS}}


def validate(emap, u_mm: np.ndarray, world, placement) -> dict:
    """How well u predicts the error, against the simulated truth: the share of points
    with |D − D_true| ≤ 2u (0.95 for a Gaussian error whose σ is u), and the map's RMS
    against the truth over the RMS of u (1 when u is right on average). Reads the truth,
    so only reports and tests call it."""
    from core.error_map import error_vs_truth

    error = error_vs_truth(emap, world, placement)
    return {"within_2u": round(float(np.mean(np.abs(error) <= 2 * u_mm)), 5),
            "rms_error_over_rms_u": round(float(np.sqrt(np.mean(error ** 2))
                                                / np.sqrt(np.mean(u_mm ** 2))), 5)}
