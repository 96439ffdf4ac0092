"""Collision checks of the arm's links (capsules) and the sensor body against the part, the
table top and the pedestal: a batch of configurations at once, the table plane, bounding
boxes and spheres first, coal only where those cannot decide."""

from __future__ import annotations

import dataclasses
import functools
import math
import weakref

import coal
import numpy as np

from core.model.viewpoint import Viewpoint, sensor_frame
from core.robot.arms import Arm, RobotSettings, arm, tool_transform
from core.robot.kinematics import chain_points


@functools.lru_cache(maxsize=8)
def _part_model(vertices: bytes, faces: bytes) -> coal.BVHModelOBBRSS:
    model = coal.BVHModelOBBRSS()
    v = np.frombuffer(vertices).reshape(-1, 3)
    f = np.frombuffer(faces, dtype=np.int64).reshape(-1, 3)
    model.beginModel(len(f), len(v))
    model.addVertices(v)
    model.addTriangles(f)
    model.endModel()
    return model


@dataclasses.dataclass(frozen=True, eq=False)
class PosedMesh:
    """A placed part moved rigidly without copying it: the collision checks use the
    geometry of ``mesh`` as built once (:func:`part_model`), placed at ``pose``. A search
    that tries many placements of one part, or a turntable's angles, builds the
    bounding-volume hierarchy once rather than per placement (0.7 s for 300 k triangles).

    Attributes
    ----------
    mesh : trimesh.Trimesh
        The part at one placement (mm).
    pose : (4, 4) float
        The rigid motion from there to where it stands now (base frame, mm).
    """

    mesh: object
    pose: np.ndarray


def part_model(mesh) -> coal.BVHModelOBBRSS:
    """The placed part as coal's bounding-volume hierarchy (mm), built once per mesh object
    (and once per distinct geometry): hashing the triangles on every check cost more than
    the check. A :class:`PosedMesh` has its mesh's (:func:`part_pose` places it)."""
    if isinstance(mesh, PosedMesh):
        return part_model(mesh.mesh)
    key = id(mesh)
    if key not in _BVH:
        _BVH[key] = _part_model(np.ascontiguousarray(mesh.vertices, float).tobytes(),
                                np.ascontiguousarray(mesh.faces, np.int64).tobytes())
        weakref.finalize(mesh, _BVH.pop, key, None)  # forgotten with the mesh
    return _BVH[key]


_BVH: dict = {}


def sensor_box(viewpoint: Viewpoint, settings: RobotSettings | None = None):
    """The sensor body as a box from the camera back to the flange, centred on the baseline's
    middle: its extents (3,) mm and its base-from-box pose (4, 4), mm."""
    settings = settings or RobotSettings()
    length, height = settings.sensor_box_mm
    depth = _sensor_depth(settings.tool_xyz_mm, settings.tool_rpy_deg)
    pose = sensor_frame(viewpoint)
    pose[:3, 3] = pose[:3, :3] @ [length / 2 - 45.0, 0.0, -depth / 2] + pose[:3, 3]
    return np.array([length, height, depth]), pose


@functools.lru_cache(maxsize=8)
def _sensor_depth(tool_xyz_mm, tool_rpy_deg) -> float:
    """How far the flange lies behind the camera along the view axis (mm, at least 1)."""
    tool = tool_transform(RobotSettings(tool_xyz_mm=tool_xyz_mm, tool_rpy_deg=tool_rpy_deg))
    return max(-float(np.linalg.inv(tool)[2, 3]), 1.0)


def _collides(shape, pose, other, other_pose=None) -> bool:
    """Whether ``shape`` at ``pose`` (4, 4) meets ``other`` (at ``other_pose``, a coal
    Transform3s; identity by default) (coal)."""
    request, result = coal.CollisionRequest(), coal.CollisionResult()
    coal.collide(shape, coal.Transform3s(pose[:3, :3], pose[:3, 3]), other,
                 other_pose or coal.Transform3s(), request, result)
    return result.isCollision()


def sensor_collides(viewpoint: Viewpoint, mesh, settings: RobotSettings | None = None,
                    table_z: float | None = None) -> bool:
    """Whether the sensor body and flange (:func:`sensor_box`) intersect the part (coal, the
    collision library that ships with Pinocchio) or reach below the table top. mm."""
    settings = settings or RobotSettings()
    extents, pose = sensor_box(viewpoint, settings)
    corners = (_CORNERS * extents) @ pose[:3, :3].T + pose[:3, 3]  # (8, 3) mm
    if table_z is not None and corners[:, 2].min() < table_z:
        return True
    if table_z is not None and _collides(coal.Box(*extents), pose, *pedestal(settings, table_z)):
        return True
    if mesh is None or not _boxes_meet(corners.min(axis=0), corners.max(axis=0),
                                       part_bounds(mesh)):
        return False
    return _collides(coal.Box(*extents), pose, part_model(mesh), part_pose(mesh))


_CORNERS = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])


def pedestal(settings: RobotSettings, table_z: float):
    """The robot's pedestal as coal sees it: a cylinder about the base axis from the table
    top up to the first joint (mm), and its pose (identity: it is given in the base frame)."""
    top = float(arm(settings).shoulder_m[2] * 1000.0)
    height = max(top - table_z, 1.0)
    return _pedestal(settings.pedestal_radius_mm, height, (top + table_z) / 2)


@functools.lru_cache(maxsize=8)
def _pedestal(radius: float, height: float, middle: float):
    column = coal.Cylinder(max(radius, 1e-3), height)
    return column, coal.Transform3s(np.eye(3), np.array([0.0, 0.0, middle]))


def _boxes_meet(low, high, bounds) -> bool:
    """Whether the axis-aligned box ``low``..``high`` (3,) overlaps ``bounds`` (2, 3)."""
    return bool((low <= bounds[1]).all() and (high >= bounds[0]).all())


def link_segments(joints_deg, robot: Arm | None = None) -> np.ndarray:
    """(s, 2, 3) float: the arm's links as segments between consecutive joint origins and on to
    the flange (base frame, mm), those shorter than 1 mm left out."""
    points = arm_points(joints_deg, robot)
    segments = np.stack([points[:-1], points[1:]], axis=1)
    return segments[np.linalg.norm(segments[:, 1] - segments[:, 0], axis=1) >= 1.0]


def part_pose(mesh) -> coal.Transform3s:
    """Where coal places the part's geometry (:func:`part_model`): a :class:`PosedMesh`'s
    pose, else the identity."""
    if isinstance(mesh, PosedMesh):
        return coal.Transform3s(np.asarray(mesh.pose[:3, :3], float),
                                np.asarray(mesh.pose[:3, 3], float))
    return _IDENTITY


def part_bounds(mesh) -> np.ndarray:
    """(2, 3) float: the placed part's axis-aligned bounds (mm), read once per mesh object
    (trimesh hashes the vertices on every read of ``bounds``); a :class:`PosedMesh`'s, the
    bounds of its mesh's bounding box as moved (they hold the part, a little loosely)."""
    key = id(mesh)
    if key not in _BOUNDS:
        if isinstance(mesh, PosedMesh):
            corners = (_CORNERS + 0.5) * np.ptp(part_bounds(mesh.mesh), axis=0) \
                + part_bounds(mesh.mesh)[0]
            moved = corners @ mesh.pose[:3, :3].T + mesh.pose[:3, 3]
            _BOUNDS[key] = np.array([moved.min(axis=0), moved.max(axis=0)])
        else:
            _BOUNDS[key] = np.array(mesh.bounds, float)
        weakref.finalize(mesh, _BOUNDS.pop, key, None)
    return _BOUNDS[key]


_BOUNDS: dict = {}
_REQUEST = coal.CollisionRequest()
MARGIN_MM = 1.0  # slack of the bounding-sphere rejects before coal: they never decide a hit


def _coal_meets(shape, rotation, translation, other, other_pose) -> bool:
    """Whether ``shape`` at (``rotation`` (3, 3), ``translation`` (3,)) mm meets ``other`` at
    ``other_pose`` (coal)."""
    result = coal.CollisionResult()
    coal.collide(shape, coal.Transform3s(rotation, translation), other, other_pose, _REQUEST,
                 result)
    return result.isCollision()


def _xy_distance(a, b) -> np.ndarray:
    """(...) float: the distance of the base axis from the segments ``a``-``b`` (..., 3) seen
    from above (mm)."""
    d = b[..., :2] - a[..., :2]
    length2 = np.maximum((d * d).sum(-1), 1e-12)
    t = np.clip(-(a[..., :2] * d).sum(-1) / length2, 0.0, 1.0)
    return np.linalg.norm(a[..., :2] + t[..., None] * d, axis=-1)


class _Scene:
    """What the configurations of one batch meet: the part's BVH and bounds, the pedestal
    (its column, pose, top and foot, mm) and the table top; the sizes of links and sensor."""

    def __init__(self, settings: RobotSettings, mesh, table_z):
        self.settings, self.table_z = settings, table_z
        self.part = part_model(mesh) if mesh is not None else None
        self.part_pose = part_pose(mesh) if mesh is not None else None
        self.bounds = part_bounds(mesh) if mesh is not None else None
        self.column = pedestal(settings, table_z) if table_z is not None else None
        self.top = float(arm(settings).shoulder_m[2] * 1000.0)
        length, height = settings.sensor_box_mm
        self.extents = np.array([length, height, _sensor_depth(settings.tool_xyz_mm,
                                                               settings.tool_rpy_deg)])
        self.offset = np.array([length / 2 - 45.0, 0.0, -self.extents[2] / 2])
        self.tool = tool_transform(settings)

    def near_column(self, low_z, high_z, distance, reach) -> np.ndarray:
        """Whether a body from ``low_z`` to ``high_z`` (mm) whose points lie within ``reach``
        of a point ``distance`` from the base axis may meet the pedestal (bool, ...)."""
        if self.table_z is None:
            return np.zeros(np.shape(distance), bool)
        slack = self.settings.pedestal_radius_mm + reach + MARGIN_MM
        return (distance <= slack) & (low_z <= self.top + reach + MARGIN_MM) & (
            high_z >= self.table_z - reach - MARGIN_MM)

    def near_part(self, low, high) -> np.ndarray:
        """Whether the boxes ``low``..``high`` (..., 3) mm overlap the part's bounds."""
        if self.bounds is None:
            return np.zeros(low.shape[:-1], bool)
        return (low <= self.bounds[1]).all(-1) & (high >= self.bounds[0]).all(-1)


def _scene(settings: RobotSettings, mesh, table_z) -> _Scene:
    """The :class:`_Scene` of a cell, made once per settings, mesh object and table."""
    key = (settings, id(mesh), table_z)
    if key not in _SCENES:
        if len(_SCENES) > 32:
            _SCENES.clear()
        _SCENES[key] = _Scene(settings, mesh, table_z)
        if mesh is not None:
            weakref.finalize(mesh, _SCENES.pop, key, None)  # forgotten with the mesh
    return _SCENES[key]


_SCENES: dict = {}


def _link_checks(scene: _Scene, points):
    """The links' checks at each configuration, in the order of the description list: per
    link the table top, the pedestal, the part. Returns (sure (n, 3s) bool, maybe (n, 3s)
    bool, descriptions, the capsules' segments (n, s, 2, 3) mm)."""
    r = scene.settings.link_radius_mm
    segments = np.stack([points[:, :-1], points[:, 1:]], axis=2)
    keep = np.linalg.norm(segments[0, :, 1] - segments[0, :, 0], axis=1) >= 1.0
    segments = segments[:, keep]
    a, b = segments[:, :, 0], segments[:, :, 1]
    low, high = np.minimum(a, b), np.maximum(a, b)
    radial_a, radial_b = np.linalg.norm(a[..., :2], axis=-1), np.linalg.norm(b[..., :2], axis=-1)
    table = np.zeros(a.shape[:2], bool) if scene.table_z is None else (
        (low[..., 2] - r < scene.table_z) & (np.maximum(radial_a, radial_b) > r))
    near_base = np.minimum(radial_a, radial_b) < scene.settings.pedestal_radius_mm
    column = ~near_base & scene.near_column(low[..., 2], high[..., 2], _xy_distance(a, b), r)
    part = scene.near_part(low - r, high + r)
    n, s = a.shape[:2]
    zeros = np.zeros((n, s), bool)
    sure = np.stack([table, zeros, zeros], axis=2).reshape(n, 3 * s)
    maybe = np.stack([zeros, column, part], axis=2).reshape(n, 3 * s)
    what = [f"link {i + 1} and the {thing}" for i in range(s)
            for thing in ("table", "pedestal", "part")]
    return sure, maybe, what, segments


def _sensor_checks(scene: _Scene, poses):
    """The sensor body's checks at each base-from-sensor pose ``poses`` (n, 4, 4) mm (the
    table top, the pedestal, the part, as :func:`sensor_collides`): (sure (n, 3) bool, maybe
    (n, 3) bool, the boxes' rotations (n, 3, 3) and centres (n, 3), mm)."""
    rotations = poses[:, :3, :3]
    centres = rotations @ scene.offset + poses[:, :3, 3]
    corners = (_CORNERS * scene.extents) @ rotations.transpose(0, 2, 1) + centres[:, None]
    low, high = corners.min(axis=1), corners.max(axis=1)
    n = len(poses)
    table = np.zeros(n, bool) if scene.table_z is None else low[:, 2] < scene.table_z
    half = float(np.linalg.norm(scene.extents)) / 2  # the box within a sphere this wide
    column = scene.near_column(centres[:, 2], centres[:, 2],
                               np.linalg.norm(centres[:, :2], axis=1), half)
    part = scene.near_part(low, high)
    zeros = np.zeros(n, bool)
    return (np.stack([table, zeros, zeros], 1), np.stack([zeros, column, part], 1),
            rotations, centres)


def _held_poses(scene: _Scene, flanges) -> np.ndarray:
    """(n, 4, 4) float: the base-from-sensor poses (mm) that flange poses (n, 4, 4) m hold."""
    poses = flanges.copy()
    poses[:, :3, 3] *= 1000.0
    return poses @ scene.tool


def _against(scene: _Scene, check: int):
    """What a check meets, as coal's (shape, pose): check 1 of a body the pedestal, 2 the
    part (0, the table top, needs no coal)."""
    return scene.column if check % 3 == 1 else (scene.part, scene.part_pose)


def sensor_hits(poses, settings: RobotSettings, mesh=None,
                table_z: float | None = None) -> np.ndarray:
    """(n,) bool: whether the sensor body at each base-from-sensor pose ``poses`` (n, 4, 4) mm
    meets the part, the table top or the pedestal: :func:`sensor_collides` of each, in one
    batch (the table top and the bounding boxes and spheres for all, coal where they cannot
    tell)."""
    scene = _scene(settings, mesh, table_z)
    sure, maybe, rotations, centres = _sensor_checks(scene, np.asarray(poses, float))
    hits = sure.any(axis=1)
    box = coal.Box(*scene.extents)
    for c in np.flatnonzero(~hits & maybe.any(axis=1)):  # the poses left open
        hits[c] = any(_coal_meets(box, rotations[c], centres[c], *_against(scene, k))
                      for k in np.flatnonzero(maybe[c]))
    return hits


def _batch_checks(joints_deg, settings: RobotSettings, mesh, table_z, sensor: bool):
    """The checks of :func:`collisions` for a batch of configurations (n, nq) deg, as far as
    the table top and the bounding boxes and spheres tell: (sure (n, m) bool, open (n, m)
    bool, descriptions (m,), and ``hit(c, k)``, coal's answer for check k of configuration
    c)."""
    robot = arm(settings)
    q = np.radians(np.atleast_2d(np.asarray(joints_deg, float)))
    points, flanges = chain_points(q, robot)
    scene = _scene(settings, mesh, table_z)
    sure, maybe, what, segments = _link_checks(scene, points * 1000.0)
    links = sure.shape[1]
    rotations = centres = None
    if sensor:
        sensor_sure, sensor_maybe, rotations, centres = _sensor_checks(
            scene, _held_poses(scene, flanges))
        sure, maybe = np.hstack([sure, sensor_sure]), np.hstack([maybe, sensor_maybe])
        what = what + ["the sensor and the part or table"] * 3

    def hit(c: int, k: int) -> bool:
        if sure[c, k]:
            return True
        if k < links:
            a, b = segments[c, k // 3]
            shape = coal.Capsule(max(settings.link_radius_mm, 1e-3),
                                 float(np.linalg.norm(b - a)))
            rotation, centre = _z_to((b - a) / np.linalg.norm(b - a)), (a + b) / 2
        else:
            shape = coal.Box(*scene.extents)
            rotation, centre = rotations[c], centres[c]
        return _coal_meets(shape, rotation, centre, *_against(scene, k))

    return sure, sure | maybe, what, hit


def collisions(joints_deg, settings: RobotSettings, mesh=None, table_z: float | None = None,
               sensor: bool = True, order=None) -> tuple[int, str] | None:
    """The first configuration of ``joints_deg`` (n, nq) deg, taken in ``order`` (indices;
    default as given), at which the arm's links or (with ``sensor``) the sensor body meet the
    part, the table top or the pedestal: (its index, what), or None where none does.

    The checks and their order are :func:`arm_collision`'s and then :func:`sensor_collides`'s
    of the sensor where the configuration holds it; what is "link i and the table" (or "...
    the pedestal", "... the part") or "the sensor and the part or table". Forward kinematics
    runs once for the batch (compiled), the table top and the bounding boxes and spheres that
    rule a check out are tested for all configurations at once, and coal answers only the
    checks they leave open, in order, stopping at the first hit.
    """
    if not len(np.atleast_2d(np.asarray(joints_deg, float))):
        return None
    _, open_, what, hit = _batch_checks(joints_deg, settings, mesh, table_z, sensor)
    for c in (range(len(open_)) if order is None else order):  # configurations, in order
        for k in np.flatnonzero(open_[c]):  # its open checks, in order
            if hit(int(c), int(k)):
                return int(c), what[k]
    return None


def each_collision(joints_deg, settings: RobotSettings, mesh=None,
                   table_z: float | None = None, sensor: bool = False) -> list:
    """What each configuration of ``joints_deg`` (n, nq) deg hits first: a list of n, each
    None or a description as :func:`collisions` gives it (the links only unless ``sensor``);
    the batch's forward kinematics and bounding tests at once, as there."""
    if not len(np.atleast_2d(np.asarray(joints_deg, float))):
        return []
    _, open_, what, hit = _batch_checks(joints_deg, settings, mesh, table_z, sensor)
    return [next((what[k] for k in np.flatnonzero(row) if hit(c, int(k))), None)
            for c, row in enumerate(open_)]  # a handful of configurations


_IDENTITY = coal.Transform3s()


def arm_collision(joints_deg, settings: RobotSettings, mesh=None,
                  table_z: float | None = None) -> str | None:
    """What the arm's links hit at ``joints_deg`` (nq,) deg: None, or "link i and the part"
    (or "... the table", "... the pedestal"). Links are capsules of ``robot.link_radius_mm``
    (coal) between joint origins, checked in order, each against the table top (below it,
    away from the pedestal's own column), the pedestal (a link not starting at its column)
    and the part; the base below the first joint is the pedestal and is not checked. One
    configuration of :func:`collisions`."""
    hit = collisions(np.asarray(joints_deg, float)[None], settings, mesh, table_z, sensor=False)
    return None if hit is None else hit[1]


def _z_to(direction) -> np.ndarray:
    """(3, 3) float: a rotation taking +z to the unit ``direction`` (columns x, y, z)."""
    dx, dy, dz = (float(v) for v in direction)
    # x = helper × direction, helper the base x (or y where direction is near x), normalised
    x = (0.0, -dz, dy) if abs(dx) < 0.9 else (dz, 0.0, -dx)
    norm = math.sqrt(x[0] ** 2 + x[1] ** 2 + x[2] ** 2)
    x = (x[0] / norm, x[1] / norm, x[2] / norm)
    y = (dy * x[2] - dz * x[1], dz * x[0] - dx * x[2], dx * x[1] - dy * x[0])
    return np.array([[x[0], y[0], dx], [x[1], y[1], dy], [x[2], y[2], dz]])


def arm_points(joints_deg, robot: Arm | None = None) -> np.ndarray:
    """(nq + 1, 3) float: the origins of the joint frames and of the flange at ``joints_deg``,
    in the base frame (mm), for drawing the arm as a chain of links (for the PUMA 560, joints
    1 and 2 sit at the shoulder, the base origin; 4-6 and the flange at the wrist centre)."""
    return chain_points(np.radians(np.asarray(joints_deg, float)), robot)[0][0] * 1000.0
