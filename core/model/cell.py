"""The robot cell: the table the part rests on and where on it the part is placed.

A part's placement (base-from-part, mm) is chosen here, never by hand-typed matrices: one of
its resting poses on the table (trimesh's ``compute_stable_poses``, most stable first; the
file's own orientation when it is one of them), turned about the vertical, centred on the
cell's work point plus an offset, its lowest point on the table top. ``cell.*`` settings say
which; :func:`place` does it and records how, for report.json.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import scipy.spatial
import trimesh

from core.errors import InputError
from core.settings import need, need_finite, setting
from core.model.turntable import Turntable, table_angles

FILE_POSE_TOLERANCE_DEG = 1.0  # a stable pose this close to the file's z-up is the file's own
FILE_POSE_MIN_PROBABILITY = 0.05  # ... and is kept only when it is this likely (not on an edge)
MAX_POSES = 8  # resting poses offered, most stable first
# trimesh's stable poses take time that grows with the hull's faces and with the faces the
# part can rest on (a 14 k-face housing with 18 of them: 3 s; an 82 k-face sphere, every face
# one: minutes). A hull with more is thinned first (:func:`thinned_hull`); every part of the
# benchmarks (14,238 faces and 511 resting faces at most) keeps its own
MAX_HULL_FACES = 20_000
MAX_RESTING_FACES = 1_000


@dataclasses.dataclass(frozen=True)
class CellSettings:
    """Settings ``cell.*``: the table and the part's place on it (base frame, mm).

    The defaults are the paper's cell: a table 500 mm below the PUMA 560's shoulder, the work
    point 550 mm in front of it.
    """

    table_z_mm: float = setting(-500.0, "mm", "height of the table top in the base frame")
    table_mm: tuple[float, float] = setting(
        (1000.0, 800.0), "mm", "table top size along base x and y, centred on the work point")
    work_point_mm: tuple[float, float] = setting(
        (550.0, 0.0), "mm", "the cell's work point on the table (base x, y)")
    offset_mm: tuple[float, float] = setting(
        (0.0, 0.0), "mm", "the part's bounding-box centre relative to the work point (x, y)")
    turn_deg: float = setting(0.0, "deg", "the part's turn about the vertical on the table")
    pose: int = setting(
        -1, "", "resting pose on the table: -1 automatic (the file's own orientation when it "
        "is stable, else the most stable), or an index of the stable poses, most stable first")
    keep_out_mm: float = setting(
        250.0, "mm", "radius about the robot base's vertical axis that no part may enter")
    turntable: bool = setting(
        False, "", "true: a rotary table under the part turns it about the vertical through the "
        "work point (a seventh axis); its plate replaces the table top under the part, its top "
        "at cell.table_z_mm")
    turntable_range_deg: tuple[float, float] = setting(
        (-180.0, 180.0), "deg", "the turntable's travel, lowest to highest angle")
    turntable_step_deg: float = setting(
        45.0, "deg", "the turntable angles the planner tries for a view the arm cannot hold "
        "unturned: every this many degrees within the travel, nearest 0 first")
    turntable_speed_deg_s: float = setting(30.0, "deg/s", "the turntable's turning speed")
    turntable_accel_deg_s2: float = setting(
        60.0, "deg/s²", "the turntable's acceleration (the cycle time's turns)")
    turntable_diameter_mm: float = setting(
        600.0, "mm", "the turntable's plate diameter: the part's footprint must fit on it")
    turntable_height_mm: float = setting(
        150.0, "mm", "the turntable's body below its top (it stands on the cell's floor plate)")
    turntable_repeatability_deg: float = setting(
        0.003, "deg", "the turntable's stated angle repeatability (a standard deviation), the "
        "planner's prior of its error (the simulated truth is world.turntable_error_deg)")

    setups: str = setting(
        "1", "", "setups of the part on the table: 1; 2 (the part turned onto a second resting "
        "pose that shows what the first cannot, its resting face first); auto (a second only "
        "when the first leaves over 2 % of the surface unmeasured)", choices=("1", "2", "auto"))
    setup_tolerance_mm: float = setting(
        10.0, "mm", "how far from its planned placement an operator may put the part back for "
        "a second setup: the search distance of that setup's registration onto M")

    def __post_init__(self):
        need_finite(self, "cell")
        need(self.setup_tolerance_mm > 0, "cell.setup_tolerance_mm must be positive (mm)")
        need(min(self.table_mm) > 0, "cell.table_mm must be positive (the table's size, mm)")
        low, high = self.turntable_range_deg
        need(high > low, f"cell.turntable_range_deg {low:g}..{high:g} is empty; give the lowest "
             "angle first, e.g. -180x180")
        need(high - low <= 720.0, "cell.turntable_range_deg may span two turns at most")
        need(self.turntable_step_deg > 0, "cell.turntable_step_deg must be positive (deg)")
        need(self.turntable_speed_deg_s > 0 and self.turntable_accel_deg_s2 > 0,
             "cell.turntable_speed_deg_s and cell.turntable_accel_deg_s2 must be positive")
        need(self.turntable_diameter_mm > 0, "cell.turntable_diameter_mm must be positive (mm)")
        need(self.turntable_height_mm >= 0 and self.turntable_repeatability_deg >= 0,
             "cell.turntable_height_mm and cell.turntable_repeatability_deg must be zero or "
             "positive")
        need(isinstance(self.pose, int) and -1 <= self.pose < MAX_POSES,
             f"cell.pose must be -1 (automatic) or a pose index 0-{MAX_POSES - 1}")
        need(self.keep_out_mm >= 0, "cell.keep_out_mm must be zero or positive")


@dataclasses.dataclass(frozen=True)
class RestingPose:
    """One way the part can rest on the table.

    Attributes
    ----------
    rotation : (3, 3) float
        Table-from-part rotation (the part's own frame turned onto the table).
    probability : float
        trimesh's estimate that the part, dropped, comes to rest this way.
        NaN where trimesh found no stable pose and this is a fallback (``basis``).
    file_orientation : bool
        True for the file's own z-up orientation (rotation is then the identity).
    down : (3,) float
        The part-frame direction that points down onto the table.
    basis : str
        "stable" (trimesh's estimate), or the fallback this pose is where trimesh finds none:
        "file" (the file's own orientation) or "largest flat" (resting on the largest flat
        facet of the part's convex hull).
    """

    rotation: np.ndarray
    probability: float
    file_orientation: bool
    down: np.ndarray
    basis: str = "stable"


def stable_poses(mesh: trimesh.Trimesh) -> list[RestingPose]:
    """The part's resting poses on a plane, most stable first (at most MAX_POSES).

    Poses whose down directions lie within 1° of each other are one pose (a finely
    tessellated rim gives dozens of near-copies); their probabilities add up. A flat part (a
    sheet with no thickness: every vertex in one plane) rests on either side, even odds; a
    part with no volume to speak of (an open sheet whose enclosed volume trimesh cannot
    centre) has its mass spread over its area (the area-weighted centroid).
    """
    return list(stable_poses_cached(np.ascontiguousarray(mesh.vertices).tobytes(),
                              np.ascontiguousarray(mesh.faces, np.int64).tobytes()))


@functools.lru_cache(maxsize=16)
def stable_poses_cached(vertices: bytes, faces: bytes) -> tuple[RestingPose, ...]:
    mesh = trimesh.Trimesh(np.frombuffer(vertices).reshape(-1, 3),
                           np.frombuffer(faces, np.int64).reshape(-1, 3), process=False)
    normal = _flat_normal(mesh.vertices)
    if normal is not None:  # qhull finds no hull of a plane, trimesh no centre of its volume
        transforms = np.array([trimesh.geometry.align_vectors(side, [0.0, 0.0, -1.0])
                               for side in (-normal, normal)])
        probabilities = np.array([0.5, 0.5])
    else:
        transforms, probabilities = trimesh_poses(mesh)
        if not len(probabilities):
            return _fallback_poses(mesh)
    # the part-frame direction each pose turns to -z (the table's normal, down)
    downs = np.einsum("nji,j->ni", transforms[:, :3, :3], [0.0, 0.0, -1.0])
    cos_merge = math.cos(math.radians(FILE_POSE_TOLERANCE_DEG))
    kept: list[int] = []
    total: list[float] = []
    for i in np.argsort(-probabilities, kind="stable"):  # a few dozen poses at most
        same = [j for j, k in enumerate(kept) if downs[k] @ downs[i] > cos_merge]
        if same:
            total[same[0]] += float(probabilities[i])
        else:
            kept.append(int(i))
            total.append(float(probabilities[i]))
    order = np.argsort(-np.array(total), kind="stable")[:MAX_POSES]
    poses = []
    for n in order:
        down = downs[kept[n]]
        own = down @ [0.0, 0.0, -1.0] > cos_merge
        rotation = np.eye(3) if own else transforms[kept[n], :3, :3]
        poses.append(RestingPose(rotation, total[n], bool(own), down))
    return tuple(poses)


def trimesh_poses(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """trimesh's stable poses (n, 4, 4) and probabilities (n,) of ``mesh`` about its centre
    of mass (its area centroid where the volume gives none inside the hull); none where the
    hull is degenerate or its probabilities are not numbers."""
    try:
        hull = mesh.convex_hull
        with np.errstate(divide="ignore", invalid="ignore"):  # no volume: no centre
            centres = [mesh.center_mass, mesh.centroid]
        # trimesh's sampler waits forever for a centre inside the hull: give it only such
        inside = [c for c in centres if np.isfinite(c).all() and (np.einsum(
            "ij,ij->i", c - hull.triangles_center, hull.face_normals) < 0).all()]
        if not inside:
            return np.zeros((0, 4, 4)), np.zeros(0)
        thin = thinned_for_poses(hull, inside[0])
        with np.errstate(invalid="ignore", divide="ignore"):  # sliver facets: NaN, dropped
            transforms, probabilities = trimesh.poses.compute_stable_poses(
                mesh if thin is None else thin, inside[0])
    except (ValueError, IndexError, scipy.spatial.QhullError):  # qhull: no hull of it
        return np.zeros((0, 4, 4)), np.zeros(0)
    keep = np.isfinite(probabilities) & (probabilities > 0)
    return np.asarray(transforms).reshape(-1, 4, 4)[keep], np.asarray(probabilities)[keep]


def thinned_hull(hull: trimesh.Trimesh, faces: int = MAX_HULL_FACES) -> trimesh.Trimesh:
    """``hull`` itself if it has at most ``faces`` faces, else the convex hull of one of its
    vertices per cell of a grid coarse enough to leave about half as many vertices as
    ``faces`` (a hull's faces are about twice its vertices): the resting poses of a finely
    tessellated round part (a sphere of 82 k facets) from a hull within a cell of it.

    >>> sphere = trimesh.creation.icosphere(6, 80.0)
    >>> thin = thinned_hull(sphere.convex_hull, 2000)
    >>> bool(len(thin.faces) <= 2000 < len(sphere.faces))
    True
    """
    if len(hull.faces) <= faces:
        return hull
    vertices = hull.vertices
    span = float(np.ptp(vertices, axis=0).max())
    cell = span * math.sqrt(2.0 / faces)  # a sphere's surface over cells of this side
    while True:  # a few rounds: each coarser by a quarter
        keys = np.floor((vertices - vertices.min(axis=0)) / cell).astype(np.int64)
        _, first = np.unique(keys, axis=0, return_index=True)
        thin = trimesh.convex.convex_hull(vertices[np.sort(first)])
        if len(thin.faces) <= faces:
            return thin
        cell *= 1.25


def stable_faces(hull: trimesh.Trimesh, centre) -> int:
    """How many faces of ``hull`` the part can rest on: those the foot of the centre of mass
    ``centre`` (3,) on their plane falls within (each a stable pose of trimesh's)."""
    triangles, normals = hull.triangles, hull.face_normals
    foot = centre - np.einsum("ij,ij->i", centre - triangles[:, 0], normals)[:, None] * normals
    with np.errstate(invalid="ignore", divide="ignore"):  # sliver faces: not inside
        inside = (trimesh.triangles.points_to_barycentric(triangles, foot) >= -1e-9).all(axis=1)
    return int(inside.sum())


def thinned_for_poses(hull: trimesh.Trimesh, centre) -> trimesh.Trimesh | None:
    """``hull`` thinned (:func:`thinned_hull`) for trimesh's stable poses where it has over
    MAX_HULL_FACES faces or over MAX_RESTING_FACES faces to rest on, and ``centre`` stays
    inside the thinned one; None where the part's own mesh serves (as it always did)."""
    thin = thinned_hull(hull)
    if stable_faces(thin, centre) > MAX_RESTING_FACES:
        thin = thinned_hull(thin, 2 * MAX_RESTING_FACES)
    if thin is hull or not (np.einsum("ij,ij->i", centre - thin.triangles_center,
                                      thin.face_normals) < 0).all():
        return None  # (a thin part's centre left outside: its own mesh, slow but right)
    return thin


def _fallback_poses(mesh: trimesh.Trimesh) -> tuple[RestingPose, ...]:
    """The poses offered where trimesh finds no stable one: the file's own orientation, and
    the part resting on the largest flat facet of its convex hull (the face a fixture would
    lay it on), unless that is the file's own. Their probability is unknown (NaN)."""
    poses = [RestingPose(np.eye(3), float("nan"), True, np.array([0.0, 0.0, -1.0]), "file")]
    try:
        hull = mesh.convex_hull
        facet = int(np.argmax(hull.facets_area)) if len(hull.facets) else None
        normal = hull.facets_normal[facet] if facet is not None else \
            hull.face_normals[int(np.argmax(hull.area_faces))]
    except (ValueError, IndexError, scipy.spatial.QhullError):
        return tuple(poses)
    down = np.asarray(normal, float) / np.linalg.norm(normal)
    if down @ [0.0, 0.0, -1.0] < math.cos(math.radians(FILE_POSE_TOLERANCE_DEG)):
        rotation = trimesh.geometry.align_vectors(down, [0.0, 0.0, -1.0])[:3, :3]
        poses.append(RestingPose(rotation, float("nan"), False, down, "largest flat"))
    return tuple(poses)


def _flat_normal(vertices: np.ndarray) -> np.ndarray | None:
    """(3,) float: the unit normal of the plane that holds every vertex (n, 3), oriented to
    +z where it can be; None if the vertices span a volume (thicker than a millionth of
    their extent)."""
    centred = vertices - vertices.mean(axis=0)
    normal = np.linalg.svd(centred, full_matrices=False)[2][-1]
    if np.ptp(centred @ normal) > 1e-6 * np.ptp(vertices, axis=0).max():
        return None
    return -normal if normal[2] < 0 else normal


def choose_pose(poses: list[RestingPose], index: int) -> tuple[int, str]:
    """The pose index for ``cell.pose`` and why it was chosen."""
    if index >= 0:
        if index >= len(poses):
            raise InputError(f"cell.pose = {index}, but the part has only {len(poses)} resting "
                             f"pose(s) (0-{len(poses) - 1}); `python -m core place` lists them")
        return index, f"cell.pose = {index}" + _FALLBACK_WHY.get(poses[index].basis, "")
    if poses and poses[0].basis != "stable":
        return 0, "the file's own orientation" + _FALLBACK_WHY["file"]
    own = [i for i, p in enumerate(poses)
           if p.file_orientation and p.probability >= FILE_POSE_MIN_PROBABILITY]
    if own:
        return own[0], "the file's own orientation, a stable resting pose"
    return 0, "the most stable resting pose (the file's own orientation is not a stable one)"


_FALLBACK_WHY = {
    "file": " (trimesh finds no stable resting pose for this mesh, an open shell or a "
            "degenerate hull; cell.pose = 1 rests it on its largest flat facet)",
    "largest flat": ", resting on the largest flat facet of its hull (trimesh finds no stable "
                    "resting pose for this mesh)",
}


def rz(turn_deg: float) -> np.ndarray:
    """(3, 3) float: rotation about the vertical by ``turn_deg``."""
    c, s = math.cos(math.radians(turn_deg)), math.sin(math.radians(turn_deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def placement_for(mesh: trimesh.Trimesh, rotation, cell: CellSettings) -> np.ndarray:
    """(4, 4) float: base-from-part for a table-from-part ``rotation`` (3, 3): turned by
    ``cell.turn_deg``, bounding box centred on work point + offset, lowest point on the table."""
    turned = rz(cell.turn_deg) @ np.asarray(rotation, float)
    vertices = mesh.vertices @ turned.T
    low, high = vertices.min(axis=0), vertices.max(axis=0)
    centre = np.add(cell.work_point_mm, cell.offset_mm)
    matrix = np.eye(4)
    matrix[:3, :3] = turned
    matrix[:3, 3] = [centre[0] - (low[0] + high[0]) / 2, centre[1] - (low[1] + high[1]) / 2,
                     cell.table_z_mm - low[2]]
    return matrix


def turntable_of(cell: CellSettings) -> Turntable | None:
    """The cell's rotary table (``cell.turntable``), its axis through the work point; or None."""
    if not cell.turntable:
        return None
    return Turntable(tuple(cell.work_point_mm),
                     table_angles(cell.turntable_range_deg, cell.turntable_step_deg),
                     tuple(cell.turntable_range_deg), cell.turntable_speed_deg_s,
                     cell.turntable_diameter_mm, cell.turntable_height_mm,
                     cell.turntable_repeatability_deg)


def check_on_turntable(placed: trimesh.Trimesh, cell: CellSettings) -> None:
    """Raise :class:`InputError` unless the placed part's footprint lies on the turntable's
    plate and, turned any way, stays outside the keep-out cylinder about the robot base."""
    axis = np.asarray(cell.work_point_mm, float)
    radius = float(np.linalg.norm(placed.vertices[:, :2] - axis, axis=1).max())
    if radius > cell.turntable_diameter_mm / 2 + 1e-6:
        raise InputError(f"the part's footprint reaches {radius:.0f} mm from the turntable's "
                         f"axis, beyond its {cell.turntable_diameter_mm:g} mm plate; set "
                         f"cell.turntable_diameter_mm to at least {math.ceil(2 * radius)} or "
                         "centre the part on it (cell.offset_mm)")
    clear = float(np.linalg.norm(axis)) - radius
    if clear < cell.keep_out_mm:
        reach = math.ceil(radius + cell.keep_out_mm)  # the work point's least distance
        raise InputError(f"turned on the turntable the part sweeps to within {clear:.0f} mm of "
                         f"the robot base's axis, inside the arm's keep-out radius of "
                         f"{cell.keep_out_mm:g} mm; move the work point at least {reach} mm "
                         f"from the robot (cell.work_point_mm = {reach}x0)")


def _what_fits(placed: trimesh.Trimesh, cell: CellSettings) -> str:
    """What to change so that the placed part's footprint fits the table: centring it
    (cell.offset_mm = 0), a turn in 5° steps that fits (cell.turn_deg, the one that leaves
    the most room), both, or the table size it needs, whichever is the first that works."""
    corners = placed.vertices[:, :2] if len(placed.vertices) < 4 else \
        placed.vertices[scipy.spatial.ConvexHull(placed.vertices[:, :2]).vertices, :2]
    centre = (corners.min(axis=0) + corners.max(axis=0)) / 2
    turns = np.radians(np.arange(0.0, 180.0, 5.0))
    c, s = np.cos(turns)[:, None], np.sin(turns)[:, None]
    x = (corners[:, 0] - centre[0]) * c - (corners[:, 1] - centre[1]) * s  # (turns, corners)
    y = (corners[:, 0] - centre[0]) * s + (corners[:, 1] - centre[1]) * c
    size = np.stack([np.ptp(x, axis=1), np.ptp(y, axis=1)], axis=1)  # (turns, 2) mm
    fits = (size <= np.asarray(cell.table_mm) + 1e-6).all(axis=1)
    centred = np.allclose(cell.offset_mm, 0.0)
    if fits[0] and not centred:
        return "centre it on the work point (cell.offset_mm = 0x0) and it fits"
    # the turn that leaves the most room: the one to take, or the table it needs
    best = int(np.argmax((np.asarray(cell.table_mm) - size).min(axis=1)))
    turn = (cell.turn_deg + np.degrees(turns[best])) % 360.0
    if fits.any():
        return (f"turned to cell.turn_deg = {turn:g}" + ("" if centred else
                                                           " and centred (cell.offset_mm = 0x0)")
                + " it fits")
    return (f"no turn fits it: enlarge the table (cell.table_mm) to at least "
            f"{math.ceil(size[best, 0])} x {math.ceil(size[best, 1])} mm (at cell.turn_deg = "
            f"{turn:g})")


def check_in_cell(placed: trimesh.Trimesh, cell: CellSettings) -> None:
    """Raise :class:`InputError` unless the placed part lies on the table (the turntable's
    plate, with ``cell.turntable``), outside the keep-out cylinder about the robot base."""
    if cell.turntable:
        return check_on_turntable(placed, cell)
    low, high = placed.bounds
    table_low = np.subtract(cell.work_point_mm, np.divide(cell.table_mm, 2))
    table_high = np.add(cell.work_point_mm, np.divide(cell.table_mm, 2))
    if (low[:2] < table_low - 1e-6).any() or (high[:2] > table_high + 1e-6).any():
        size = high[:2] - low[:2]
        raise InputError(f"the part's footprint {size[0]:.0f} x {size[1]:.0f} mm at "
                         f"x {low[0]:.0f}..{high[0]:.0f}, y {low[1]:.0f}..{high[1]:.0f} mm does "
                         f"not fit on the {cell.table_mm[0]:g} x {cell.table_mm[1]:g} mm table "
                         f"around the work point; {_what_fits(placed, cell)}")
    radial = np.linalg.norm(placed.vertices[:, :2], axis=1).min()
    if radial < cell.keep_out_mm:
        # the least move along the base's x that takes every vertex out of the keep-out
        x, y = placed.vertices[:, 0], placed.vertices[:, 1]
        inside = np.abs(y) < cell.keep_out_mm
        short = math.ceil(float(np.max(np.sqrt(cell.keep_out_mm ** 2 - y[inside] ** 2)
                                       - x[inside])))
        raise InputError(f"the part comes within {radial:.0f} mm of the robot base's axis, "
                         f"inside the arm's keep-out radius of {cell.keep_out_mm:g} mm; move it "
                         f"at least {short} mm away from the robot (cell.work_point_mm = "
                         f"{cell.work_point_mm[0] + short:g}x{cell.work_point_mm[1]:g}, or "
                         "cell.offset_mm)")


def place(part, cell: CellSettings | None = None):
    """The part at its cell placement (a new Part) with ``part.cell`` saying how it was chosen.

    Parameters
    ----------
    part : Part
        M in its own frame (its current placement is replaced).
    cell : CellSettings, optional

    Returns
    -------
    Part
        ``placement`` (4, 4) base-from-part, mm; ``cell`` the report's placement block.

    Raises
    ------
    InputError
        A pose index the part does not have, or a placement off the table or inside the arm.
    """
    cell = cell or CellSettings()
    turntable = turntable_of(cell)
    poses = stable_poses(part.mesh)
    index, why = choose_pose(poses, cell.pose)
    placement = placement_for(part.mesh, poses[index].rotation, cell)
    placed = part.with_placement(placement)
    check_in_cell(placed.placed(), cell)
    block = {
        "pose": index, "pose_probability": round(poses[index].probability, 4),
        "file_orientation": poses[index].file_orientation, "how": why,
        "turn_deg": cell.turn_deg, "offset_mm": list(cell.offset_mm),
        "work_point_mm": list(cell.work_point_mm), "table_z_mm": cell.table_z_mm,
        "turntable": None if turntable is None else turntable.block(),
        "poses": [{"pose": i, "probability": round(p.probability, 4),
                   "down_in_part_frame": np.round(p.down, 4).tolist(),
                   "file_orientation": p.file_orientation, "basis": p.basis}
                  for i, p in enumerate(poses)],
    }
    return dataclasses.replace(placed, cell=block)
