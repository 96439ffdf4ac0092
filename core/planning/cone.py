"""The planner's candidate space: views of a target from a cone of directions about its normal.

g_k (Eqn 2.10) searches it for each defect cluster, and the loop's measurable surface is what
some view of it could measure, so a wall that a tilted view sees is a wall the planner both
counts and can fill. A view of the cone looks at the target from the standoff along a
direction within θ2 of the target's normal (the camera's limit of Eqn 2.3; the projector's
θ1 is judged by the prediction itself), rolled about its axis so that the projector stands on
each side of the camera.
"""

from __future__ import annotations

import math

import numpy as np

from core.model import sensor as instrument
from core.model.constraints import TaskConstraints
from core.planning.context import PlanContext
from core.planning.coverage import Surface, unoccluded
from core.model.viewpoint import Viewpoint

POLAR_SHARES = (0.0, 1 / 3, 2 / 3, 0.9)  # tilts from the normal, as shares of θ2
AZIMUTHS = 6  # directions around the normal at each tilt but the first
ROLLS_DEG = (0.0, 90.0, 180.0, 270.0)  # the projector to each side of the camera


def _frames(normals):
    """(m, 3) float twice: two unit vectors across each unit normal of ``normals`` (m, 3)."""
    helper = np.where(np.abs(normals[:, :1]) < 0.9, [[1.0, 0, 0]], [[0.0, 1, 0]])
    e1 = np.cross(normals, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(normals, e1)


def cone_directions_many(normals, theta_deg: float, polar_shares=POLAR_SHARES,
                         azimuths: int = AZIMUTHS) -> np.ndarray:
    """(m, D, 3) float: for each of ``normals`` (m, 3), the unit viewing directions (looking
    at the surface, against the normal) tilted from it by ``polar_shares`` of ``theta_deg``,
    ``azimuths`` around at each tilt above zero; D = 1 + azimuths·(tilts above zero)."""
    n = np.asarray(normals, float).reshape(-1, 3)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    e1, e2 = _frames(n)
    tilts = np.radians([s * theta_deg for s in polar_shares if s > 0])
    turn = np.arange(azimuths) * 2 * math.pi / azimuths
    tilt, phi = (a.ravel() for a in np.meshgrid(tilts, turn, indexing="ij"))
    around = np.cos(phi)[None, :, None] * e1[:, None] + np.sin(phi)[None, :, None] * e2[:, None]
    out = np.cos(tilt)[None, :, None] * n[:, None] + np.sin(tilt)[None, :, None] * around
    if 0.0 in polar_shares:
        out = np.concatenate([n[:, None], out], axis=1)
    return -out


def cone_directions(normal, theta_deg: float, polar_shares=POLAR_SHARES,
                    azimuths: int = AZIMUTHS) -> np.ndarray:
    """(D, 3) float: :func:`cone_directions_many` of one ``normal`` (3,).

    >>> cone_directions([0, 0, 1], 60.0).shape
    (19, 3)
    """
    return cone_directions_many([normal], theta_deg, polar_shares, azimuths)[0]


def ups(directions) -> np.ndarray:
    """(..., 3) float: a unit up across each of ``directions`` (..., 3): world z made
    perpendicular to it, or world x where the direction is vertical."""
    d = np.asarray(directions, float)
    up = np.array([0.0, 0, 1]) - d[..., 2:] * d
    flat = np.linalg.norm(up, axis=-1) < 1e-6
    up[flat] = np.array([1.0, 0, 0]) - d[flat][..., :1] * d[flat]
    return up / np.linalg.norm(up, axis=-1, keepdims=True)


def cone_views(target, normal, tc: TaskConstraints, standoff_mm: float | None = None,
               rolls_deg=ROLLS_DEG, fixture_z: float | None = None, **kwargs) -> list[Viewpoint]:
    """Views of ``target`` (3,) mm from :func:`cone_directions` about ``normal`` (3,) at
    ``standoff_mm`` (default S), in each roll of ``rolls_deg``; none whose camera is below
    the fixture plane ``fixture_z`` (mm). ``kwargs`` go to each Viewpoint (k, cause, shots).

    >>> len(cone_views([0, 0, 0], [0, 0, 1], TaskConstraints()))
    76
    """
    distance = tc.standoff_mm if standoff_mm is None else standoff_mm
    directions = cone_directions(normal, tc.theta2_deg)
    positions = np.asarray(target, float) - distance * directions
    up = ups(directions)  # then turned by each roll
    side = np.cross(directions, up)
    keep = np.ones(len(directions), bool) if fixture_z is None else positions[:, 2] >= fixture_z
    out = []
    for roll in np.radians(rolls_deg):  # a handful of rolls, each over all directions
        turned = math.cos(roll) * up + math.sin(roll) * side
        out += [Viewpoint(p, d, u, standoff_mm=distance, **kwargs)
                for p, d, u in zip(positions[keep], directions[keep], turned[keep])]
    return out


def cone_measurable(surf: Surface, index, ctx: PlanContext) -> np.ndarray:
    """(m,) bool: whether some view of its own cone (:func:`cone_views` aimed at it, at the
    standoff) is predicted to measure each sample of ``index`` (m,) int.

    Aimed at the sample, each view has it at the middle of the image, in focus and in the
    projector's field, within θ2 of the camera; what is left to judge is the projector's
    angle θ1, the nominal light (Eqn 2.11) and the two ray tests, all pairs (sample, view) at
    once: m x 76 pairs and up to two rays each in one batch.
    """
    tc, sensor = ctx.tc, ctx.sensor
    index = np.asarray(index, int)
    if not len(index):
        return np.zeros(0, bool)
    points, normals = surf.points[index], surf.normals[index]
    directions = cone_directions_many(normals, tc.theta2_deg)  # (m, D, 3)
    proj = ctx.device.projector
    up = ups(directions)
    right = np.cross(-up, directions)  # the sensor frame's x = y × z, y = −up
    offsets = []
    for roll in np.radians(ROLLS_DEG):  # the projector at (b, 0, 0) of each rolled frame
        x = math.cos(roll) * right + math.sin(roll) * np.cross(directions, right)
        offsets.append(proj.centre[0] * x)
    offsets = np.stack(offsets, axis=2)  # (m, D, R, 3)
    cameras = points[:, None] - tc.standoff_mm * directions  # (m, D, 3)
    projectors = cameras[:, :, None] + offsets  # (m, D, R, 3)
    to_proj = projectors - points[:, None, None]
    distance = np.linalg.norm(to_proj, axis=-1)
    to_proj /= distance[..., None]
    ok = np.einsum("mdrj,mj->mdr", to_proj, normals) >= math.cos(math.radians(tc.theta1_deg))
    if surf.fixture_z is not None:
        ok &= (cameras[..., 2] >= surf.fixture_z)[..., None]
    sample, d, r = np.nonzero(ok & surf.expected[index][:, None, None])
    to_cam = -directions[sample, d]
    white = instrument.projector_light(normals[sample], to_proj[sample, d, r], to_cam,
                                       distance[sample, d, r], ctx.material, ctx.device)
    bright = (white / 2 >= sensor.min_modulation_dn) & (white < sensor.full_scale_dn)
    sample, d, r = sample[bright], d[bright], r[bright]
    seen_camera = unoccluded(surf.scene, points[sample], cameras[sample, d])
    sample, d, r = sample[seen_camera], d[seen_camera], r[seen_camera]
    seen = unoccluded(surf.scene, points[sample], projectors[sample, d, r])
    out = np.zeros(len(index), bool)
    out[sample[seen]] = True
    return out
