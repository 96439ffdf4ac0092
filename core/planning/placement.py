"""Auto-placement: the resting pose, turn and position on the table where the arm reaches views
that the planner predicts to measure the most of the part.

The search is a grid, reasoned as follows. What a view measures depends on the part alone,
not on where the part stands: a placement moves the part and its candidate views together,
turning about the vertical and sliding on the table, so the table stays below both. So for
each resting pose the candidate views' predicted coverage (a views x samples matrix, the
planner's own prediction :func:`core.planning.coverage.measurable`) is computed once, and a
placement is scored by the coverage of the candidates the arm reaches there (reach is binary
per view, which makes the score piecewise constant: a gradient-free optimiser would stall on
its plateaus, a grid does not). The grid is coarse to fine: every pose at eight turns on the
work point; then positions on the table around the best two; then half-steps of turn around
the best.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.spatial
import trimesh

from core.settings import Settings
from core.model.cell import place, stable_poses, turntable_of
from core.errors import InputError
from core.planning.context import PlanContext
from core.planning.coverage import measurable_many, surface
from core.planning.reachable import ReachTest
from core.planning.setcover import candidates
from core.robot import ARMS, PosedMesh
from core.model.viewpoint import Viewpoint

TURNS_DEG = tuple(range(0, 360, 45))
POSES = 3  # the most stable poses searched (and the file's own orientation)
UNLIKELY_POSE, UNLIKELY_PENALTY = 0.05, 0.05  # a plate on its edge must earn its place
CANDIDATES = 30  # surface samples whose normal views score a placement (x 2 rolls)


@dataclasses.dataclass(frozen=True)
class PlacementScore:
    """One placement tried: its ``cell.*`` values and the predicted reachable coverage.

    Attributes
    ----------
    pose, turn_deg, offset_mm
        The placement (``cell.pose``, ``cell.turn_deg``, ``cell.offset_mm``).
    coverage : float
        Share of the expected area that candidate views the arm reaches are predicted to
        measure (0..1).
    reachable, views : int
        Candidate views the arm reaches there, of all.
    sensor_coverage : float
        The share all the candidate views are predicted to measure, reach or not: what the
        sensor could do with an arm that reaches everywhere (the ceiling of ``coverage``).
    probability : float
        The resting pose's probability.
    second_pose, whole_coverage : int or None, float or None
        With ``cell.setups`` 2 or auto: the resting pose a second setup at the same turn and
        offset would best take, and the share of the whole surface of M (its resting faces
        too) that the two setups' reachable candidates are predicted to measure.
    """

    pose: int
    turn_deg: float
    offset_mm: tuple[float, float]
    coverage: float
    reachable: int
    views: int
    probability: float
    sensor_coverage: float = 1.0
    second_pose: int | None = None
    whole_coverage: float | None = None

    def values(self) -> dict:
        """The placement as settings by dotted name."""
        return {"cell.pose": self.pose, "cell.turn_deg": float(self.turn_deg),
                "cell.offset_mm": tuple(float(v) for v in self.offset_mm)}

    def as_dict(self) -> dict:
        return {**{k.split(".")[1]: v for k, v in self.values().items()},
                "predicted_reachable_coverage": round(self.coverage, 4),
                "sensor_coverage": round(self.sensor_coverage, 4),
                "reachable_views": self.reachable, "views": self.views,
                "pose_probability": round(self.probability, 4),
                **({} if self.second_pose is None else {
                    "second_pose": self.second_pose,
                    "predicted_whole_coverage": round(self.whole_coverage, 4)})}


def _moved(view: Viewpoint, motion) -> Viewpoint:
    rotation, shift = motion[:3, :3], motion[:3, 3]
    return dataclasses.replace(view, position=rotation @ view.position + shift,
                               direction=rotation @ view.direction, up=rotation @ view.up)


def auto_place(part, chosen: Settings | None = None, progress=None) -> list[PlacementScore]:
    """Search resting poses, turns and positions on the table (the module's grid).

    Parameters
    ----------
    part : Part
        M in its own frame (its placement is replaced).
    chosen : Settings, optional
        The cell (table, work point), the robot, TC, sensor and the nominal material
        (default: the defaults); ``cell.pose``, ``cell.turn_deg`` and ``cell.offset_mm`` are
        searched.
    progress : callable, optional
        ``progress(done, total)`` after each placement tried.

    Returns
    -------
    list of PlacementScore
        Every placement tried that fits on the table, best first (:func:`_ranked`): most
        predicted reachable coverage, then the more stable pose, the smaller turn and offset.

    Raises
    ------
    InputError
        When no placement fits on the table outside the arm's keep-out radius.
    """
    chosen = chosen or Settings.of()
    cell = chosen.cell
    ctx = PlanContext(chosen.tc, chosen.sensor, chosen.material)
    plan, robot = chosen.plan, chosen.robot
    poses = stable_poses(part.mesh)
    searched = list(range(min(POSES, len(poses))))
    searched += [i for i, p in enumerate(poses) if p.file_orientation and i not in searched]
    tried: dict = {}
    masks: dict = {}  # placement key -> (n,) bool: the samples its held candidates measure
    prepared = {}
    total = len(searched) * len(TURNS_DEG) + 18 + 2 \
        + (PAIRED * (len(searched) - 1) if cell.setups != "1" else 0)
    say = progress or (lambda done, count: None)

    def score(pose, turn, offset):
        key = (pose, round(turn % 360, 6), tuple(np.round(offset, 6)))
        if key in tried:
            return tried[key]
        try:
            placed = place(part, dataclasses.replace(cell, pose=pose, turn_deg=key[1],
                                                     offset_mm=key[2]))
        except InputError:
            tried[key] = None
            return None
        reference, views, matrix, weights, mesh, _, _ = prepared[pose]
        motion = placed.placement @ np.linalg.inv(reference.placement)
        # the part's collision geometry built once per pose, moved (robot.PosedMesh); with
        # a turntable, a view is held at any of its angles (the search's turn still sets
        # where the part's features face at 0°, so fewer views need a turn)
        test = ReachTest(robot, PosedMesh(mesh, motion), cell.table_z_mm, turntable_of(cell))
        held = np.array([test(_moved(v, motion)) is not None for v in views], bool)
        seen = matrix[held].any(axis=0) if held.any() else np.zeros(matrix.shape[1], bool)
        masks[key] = seen
        result = PlacementScore(pose, key[1], key[2], float(weights[seen].sum() / weights.sum()),
                                int(held.sum()), len(views), poses[pose].probability,
                                float(weights[matrix.any(axis=0)].sum() / weights.sum()))
        tried[key] = result
        say(len(tried), total)
        return result

    for pose in searched:  # a handful of poses: one prediction matrix each
        try:
            reference = place(part, dataclasses.replace(cell, pose=pose, turn_deg=0.0,
                                                        offset_mm=(0.0, 0.0)))
        except InputError:
            reference = None
            for turn in TURNS_DEG[1:]:  # the pose may fit the table only turned
                try:
                    reference = place(part, dataclasses.replace(cell, pose=pose, turn_deg=turn,
                                                                offset_mm=(0.0, 0.0)))
                    break
                except InputError:
                    continue
            if reference is None:
                continue
        surf = surface(reference, cell.table_z_mm, plan.coverage_spacing_mm)
        # one roll per view: the reach test tries the others itself
        views = candidates(surf, ctx.tc, count=CANDIDATES, rotations_deg=(0.0,))
        if not views:  # nothing of it faces up off the table
            continue
        matrix = measurable_many(surf, views, ctx)
        prepared[pose] = (reference, views, matrix, np.where(surf.expected, surf.weight, 0.0),
                          surf.mesh, surf.weight, surf.points)
        for turn in TURNS_DEG:
            score(pose, turn, (0.0, 0.0))
    ranked = _ranked(tried)
    if not ranked:
        raise InputError(f"no resting pose of {part.name} fits on the {cell.table_mm[0]:g} x "
                         f"{cell.table_mm[1]:g} mm table outside the arm's keep-out radius; "
                         "enlarge the table (cell.table_mm) or move the work point "
                         "(cell.work_point_mm)")
    # positions on the table around the best two (pose, turn): half the slack each way
    for best in ranked[:2]:
        placed = place(part, dataclasses.replace(cell, pose=best.pose, turn_deg=best.turn_deg))
        footprint = np.ptp(placed.placed().vertices[:, :2], axis=0)
        slack = np.maximum((np.asarray(cell.table_mm) - footprint) / 2, 0.0) / 2
        for dx in (-slack[0], 0.0, slack[0]):
            for dy in (-slack[1], 0.0, slack[1]):
                score(best.pose, best.turn_deg, (dx, dy))
    best = _ranked(tried)[0]
    for turn in (best.turn_deg - 22.5, best.turn_deg + 22.5):  # half a step of turn
        score(best.pose, turn, best.offset_mm)
    ranked = _ranked(tried)
    if cell.setups != "1":  # rank by what the best second setup adds to each
        ranked = _with_second_setups(ranked, score, masks, prepared)
    say(total, total)
    return ranked


PAIRED = 6  # the best placements a second setup is sought for (cell.setups 2 or auto)


def _with_second_setups(ranked, score, masks, prepared) -> list[PlacementScore]:
    """The PAIRED best placements with the resting pose a second setup at their turn and
    offset would best take, ranked by the share of the whole surface of M the two are
    predicted to measure (ties kept in ``ranked``'s order), then the rest as they were.

    The poses' samples are matched in the part's own frame (each pose samples M afresh), and
    the whole surface counts every sample, resting faces too: what rests on the table in one
    setup is what the other may see."""
    first = next(iter(prepared))
    samples = _part_samples(prepared[first])  # the first pose's samples index the whole
    maps = {pose: scipy.spatial.cKDTree(_part_samples(entry)).query(samples, workers=-1)[1]
            for pose, entry in prepared.items()}
    weight = prepared[first][5]  # every sample's area, the resting faces' too
    paired = []
    for s in ranked[:PAIRED]:
        mine = masks[(s.pose, round(s.turn_deg % 360, 6), tuple(np.round(s.offset_mm, 6)))]
        best = (None, float(weight[mine[maps[s.pose]]].sum() / weight.sum()))
        for pose in prepared:  # each other resting pose at the same turn and offset
            if pose == s.pose or (other := score(pose, s.turn_deg, s.offset_mm)) is None:
                continue
            theirs = masks[(other.pose, round(other.turn_deg % 360, 6),
                            tuple(np.round(other.offset_mm, 6)))]
            union = mine[maps[s.pose]] | theirs[maps[pose]]
            share = float(weight[union].sum() / weight.sum())
            if share > best[1] + 1e-9:
                best = (pose, share)
        paired.append(dataclasses.replace(s, second_pose=best[0], whole_coverage=best[1]))
    order = sorted(range(len(paired)), key=lambda i: (-round(paired[i].whole_coverage, 2), i))
    return [paired[i] for i in order] + ranked[PAIRED:]


def _part_samples(entry) -> np.ndarray:
    """(n, 3) float: a prepared pose's surface samples in the part's own frame (mm)."""
    return trimesh.transform_points(entry[6], np.linalg.inv(entry[0].placement))


def arms_that_reach(surf, chosen: Settings, table_z, turntable, current: str
                    ) -> list[tuple[str, int, int]]:
    """The built-in arms (``robot.model``, :data:`core.robot.ARMS`) other than ``current``
    that hold some of the part's candidate views where it stands (CANDIDATES normal views of
    ``surf``, one roll each; the arm tries the others): (model, views held, views), the most
    held first, under the ``chosen`` settings. For the message of a plan whose arm holds none.
    """
    tc = chosen.tc
    views = candidates(surf, tc, count=CANDIDATES, rotations_deg=(0.0,))
    found = []
    for model in ARMS:  # a handful of arms, each its candidates' reach
        if model == current:
            continue
        robot = chosen.but({"robot.model": model, "robot.urdf": ""}).robot
        test = ReachTest(robot, surf.mesh, table_z, turntable)
        held = sum(test(view) is not None for view in views)
        if held:
            found.append((model, held, len(views)))
    return sorted(found, key=lambda row: -row[1])


def _ranked(tried: dict) -> list[PlacementScore]:
    """Best first: predicted reachable coverage to 0.01, a pose a part hardly rests in (under
    UNLIKELY_POSE) counted UNLIKELY_PENALTY less; then the more stable pose, the smaller turn
    and offset."""
    found = [s for s in tried.values() if s is not None]
    return sorted(found, key=lambda s: (
        -round(s.coverage - (UNLIKELY_PENALTY if s.probability < UNLIKELY_POSE else 0.0), 2),
        -s.probability, min(s.turn_deg, 360 - s.turn_deg), float(np.hypot(*s.offset_mm)),
        -s.coverage))


def placement_toml(score: PlacementScore, part_name: str) -> str:
    """The chosen placement as a TOML settings file for ``plan --config`` (or ``--place``)."""
    x, y = score.offset_mm
    return (f"# placement of {part_name} found by `python -m core place`: predicted reachable "
            f"coverage {score.coverage:.3f}\n[cell]\npose = {score.pose}\n"
            f"turn_deg = {score.turn_deg:g}\noffset_mm = [{x:g}, {y:g}]\n")
