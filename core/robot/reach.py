"""The arm's reach of a viewpoint: every IK solution judged (joint limits, the wrist
singularity, collisions), the free roll about the view axis tried, and the configurations
that hold a view."""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pinocchio as pin

from core.model.viewpoint import Viewpoint, sensor_frame
from core.robot.arms import Arm, RobotSettings, arm, tool_transform
from core.robot.kinematics import inverse_kinematics, puma560_ik
from core.robot.collision import each_collision, sensor_collides, sensor_hits


@dataclasses.dataclass(frozen=True)
class Reach:
    """Whether the robot can put the sensor at a viewpoint, and how."""

    reachable: bool
    joints_deg: list | None
    solutions_deg: list
    roll_deg: float
    margin_deg: float | None
    reason: str

    def as_dict(self) -> dict:
        return {"reachable": self.reachable, "joints_deg": self.joints_deg,
                "reach_reason": self.reason, "roll_deg": self.roll_deg,
                "limit_margin_deg": self.margin_deg, "other_solutions_deg": [
                    q for q in self.solutions_deg if q != self.joints_deg]}


def unreachable(reason: str) -> Reach:
    return Reach(reachable=False, joints_deg=None, solutions_deg=[], roll_deg=0.0,
                 margin_deg=None, reason=reason)


def _singular(robot: Arm, q, settings: RobotSettings) -> bool:
    """Whether ``q`` (rad) is within ``robot.wrist_singular_deg`` of a wrist singularity."""
    if robot.name == "puma560":
        return abs(math.degrees(q[4])) < settings.wrist_singular_deg
    data = robot.forward(q)
    jac = pin.computeFrameJacobian(robot.model, data, q, robot.flange, pin.ReferenceFrame.LOCAL)
    jac[:3] /= robot.reach_m  # metres per radian at full stretch, like the angular rows
    return np.linalg.svd(jac, compute_uv=False)[-1] < math.sin(
        math.radians(settings.wrist_singular_deg))


@dataclasses.dataclass(frozen=True)
class _Verdict:
    """The IK solutions of one flange pose, judged for reach (:func:`_judged`).

    Attributes
    ----------
    held : (c, nq) float
        Each solution with its joints moved by whole turns into their limits where they can
        be (rad).
    good : (c,) bool
        Within the limits, clear of a wrist singularity and of the part and table.
    violated : (nq,) int
        How many solutions break each joint's limit (no whole-turn equivalent inside it).
    singular : bool
        Some solution within the limits is singular.
    blocked : str or None
        What the first solution within the limits and clear of a singularity hits.
    rescuable : bool
        Some solution fails by its last joint's limit alone: a roll about the view axis,
        which turns only that joint, may bring it in.
    """

    held: np.ndarray
    good: np.ndarray
    violated: np.ndarray
    singular: bool
    blocked: str | None
    rescuable: bool


def _judged(qs, robot: Arm, settings: RobotSettings, mesh, table_z, near=None) -> _Verdict:
    """IK solutions ``qs`` (c, nq) rad of one flange pose judged for reach, all at once: the
    whole-turn equivalents inside the limits (each joint the one nearest ``near`` (nq,) rad,
    else the fewest turns away), the wrist singularity, the links against the part, the
    table and the pedestal (:func:`each_collision`)."""
    qs = np.asarray(qs, float).reshape(-1, robot.dof)
    m = robot.model
    shifted = qs[:, :, None] + 2 * math.pi * np.array([0, -1, 1, -2, 2])  # (c, nq, 5)
    inside = (shifted >= m.lowerPositionLimit[:, None]) & (
        shifted <= m.upperPositionLimit[:, None])
    has = inside.any(axis=2)  # (c, nq): the joint has an equivalent within its limits
    if near is None:
        pick = np.argmax(inside, axis=2)  # columns go 0, ∓1, ∓2 turns
    else:
        pick = np.argmin(np.where(inside, np.abs(shifted - np.asarray(near)[:, None]), np.inf),
                         axis=2)
    held = np.take_along_axis(shifted, pick[..., None], axis=2)[..., 0]
    arm_ok = has[:, :-1].all(axis=1)  # every joint but the last within its limits
    within = arm_ok & has[:, -1]
    singular = np.zeros(len(qs), bool)
    singular[arm_ok] = _singular_many(robot, held[arm_ok], settings)
    checked = np.flatnonzero(arm_ok & ~singular)
    hits = [None] * len(qs)
    for c, hit in zip(checked, each_collision(np.degrees(held[checked]), settings, mesh,
                                              table_z)):
        hits[c] = hit
    clear = np.array([h is None for h in hits], bool)
    blocked = next((hits[c] for c in checked if within[c] and hits[c] is not None), None)
    return _Verdict(held, within & ~singular & clear, (~has).sum(axis=0),
                    bool((within & singular).any()), blocked,
                    bool((arm_ok & ~within & ~singular & clear).any()))


def _singular_many(robot: Arm, qs, settings: RobotSettings) -> np.ndarray:
    """(c,) bool: :func:`_singular` of each configuration of ``qs`` (c, nq) rad."""
    if robot.name == "puma560":
        return np.abs(np.degrees(qs[:, 4])) < settings.wrist_singular_deg
    return np.array([_singular(robot, q, settings) for q in qs], bool)  # a few solutions


def _verdict(flange, robot: Arm, settings: RobotSettings, mesh, table_z, near=None,
             first: bool = True) -> _Verdict | None:
    """The IK solutions of the flange pose ``flange`` (4, 4) m judged (:func:`_judged`), or
    None where the arm has none. A function of the pose, the arm and the cell alone.

    PUMA 560: every solution of the closed form (:func:`puma560_ik`), in its fixed order.
    Other arms: the numeric IK from the arm's own fixed seeds (:func:`inverse_kinematics`),
    with ``first`` stopping at the first good solution (the seeds' order decides which)."""
    if robot.name == "puma560":
        solutions, valid = puma560_ik(flange)
        qs = _distinct(solutions[valid])
        return _judged(qs, robot, settings, mesh, table_z, near) if len(qs) else None
    verdicts = []

    def accept(q):
        verdicts.append(_judged(q[None], robot, settings, mesh, table_z, near))
        return bool(verdicts[-1].good[0])

    if first:
        inverse_kinematics(flange, 100, robot=robot, first=accept)
    else:
        for q in inverse_kinematics(flange, 100, robot=robot):  # a handful of solutions
            accept(q)
    if not verdicts:
        return None
    return _Verdict(np.vstack([v.held for v in verdicts]),
                    np.concatenate([v.good for v in verdicts]),
                    np.sum([v.violated for v in verdicts], axis=0),
                    any(v.singular for v in verdicts),
                    next((v.blocked for v in verdicts if v.blocked), None),
                    any(v.rescuable for v in verdicts))


def _distinct(qs) -> np.ndarray:
    """(d, nq) float: the configurations of ``qs`` (c, nq) rad, a repeat (every joint within
    1e-9 rad of an earlier one's, modulo a turn: coincident branches) left out."""
    if len(qs) < 2:
        return qs
    gap = np.abs(np.angle(np.exp(1j * (qs[:, None] - qs[None])))).max(axis=2)  # (c, c)
    return qs[~np.tril(gap < 1e-9, -1).any(axis=1)]


def reach(viewpoint: Viewpoint, settings: RobotSettings | None = None, mesh=None,
          table_z: float | None = None, rolls: bool = True, near=None) -> Reach:
    """Inverse kinematics for a viewpoint (mm, base frame), joint limits respected, the arm
    and sensor clear of the part and the table; the reason when no configuration reaches it.

    A pure function of the view, the arm and the cell: the PUMA 560's IK is its closed form
    (:func:`puma560_ik`, all eight configurations), any other arm's the numeric IK from its
    own fixed seeds, never from poses asked before. A flange pose beyond the chain's
    stretched length is rejected before any IK. With ``rolls``, the free rotation about the
    view axis (``robot.roll_step_deg`` steps, to ±180°) is tried where the view's own roll is
    out of reach; the roll moves the projector, so a planner asks with ``rolls=False`` and
    tries rolled views itself. Of the configurations that hold the view, ``joints_deg`` is
    the one farthest inside the joint limits or, given ``near`` (nq,) deg, the one nearest it
    (the largest joint change; each joint the whole-turn equivalent nearest it).

    The reason is "ok", "beyond reach", "joint limit of joint j", "wrist singularity (...)",
    "collision of the sensor with the part" (or "... with the table or the pedestal") or
    "collision of link i and the part" (or "... and the table", "... and the pedestal").
    """
    settings = settings or RobotSettings()
    robot = arm(settings)
    if mesh is not None and sensor_collides(viewpoint, mesh, settings):
        return unreachable("collision of the sensor with the part")
    if table_z is not None and sensor_collides(viewpoint, None, settings, table_z):
        return unreachable("collision of the sensor with the table or the pedestal")
    m = robot.model
    sensor_from_flange, last_only = _tool_inverse(settings, robot.roll_is_last_joint)
    base_from_sensor = sensor_frame(viewpoint)
    low, high = m.lowerPositionLimit, m.upperPositionLimit
    goal = None if near is None else np.radians(np.asarray(near, float))
    angles, turns = _roll_turns(settings.roll_step_deg, rolls)
    violated = np.zeros(m.nq, int)
    any_solution = singular = False
    blocked = None
    turned = None
    for k, roll in enumerate(angles):  # a dozen rolls about the view axis at most
        if roll and turned is None:  # every roll's sensor body checked at once, when asked
            turned = sensor_hits(base_from_sensor @ _z_turns(angles), settings, mesh, table_z)
        if roll and turned[k]:
            continue  # turned, the sensor body meets the part or the table
        flange = base_from_sensor @ turns[k] @ sensor_from_flange
        flange[:3, 3] /= 1000.0  # mm -> m
        gap = flange[:3, 3] - robot.shoulder_m
        if math.sqrt(gap @ gap) > robot.reach_m + 1e-3:  # the norm, as np.linalg.norm has it
            if roll == 0.0 and not rolls:
                return unreachable("beyond reach")
            continue
        verdict = _verdict(flange, robot, settings, mesh, table_z, goal)
        if verdict is None:
            if last_only and roll == 0.0:
                break  # the wrist centre is out of reach at any roll
            continue
        any_solution = True
        violated += verdict.violated
        singular |= verdict.singular
        blocked = blocked or verdict.blocked
        if verdict.good.any():
            good = verdict.held[verdict.good]
            margins = np.degrees(np.minimum(good - low, high - good).min(axis=1))
            best = int(np.argmax(margins)) if goal is None else int(
                np.argmin(np.abs(good - goal).max(axis=1)))
            return Reach(reachable=True, joints_deg=np.round(np.degrees(good[best]), 4).tolist(),
                         solutions_deg=np.round(np.degrees(good), 4).tolist(),
                         roll_deg=roll, margin_deg=round(float(margins[best]), 3), reason="ok")
        if last_only and not verdict.rescuable:
            break  # what fails is not the last joint's limit alone: no roll changes it
    if not any_solution:
        return unreachable("beyond reach")
    if blocked:
        return unreachable(f"collision of {blocked}")
    if singular:
        return unreachable(f"wrist singularity (joint 5 within {settings.wrist_singular_deg:g}° "
                           "of 0)" if robot.name == "puma560" else
                           f"wrist singularity (within {settings.wrist_singular_deg:g}° of one)")
    return unreachable(f"joint limit of joint {int(np.argmax(violated)) + 1}")


@functools.lru_cache(maxsize=16)
def _tool_inverse(settings: RobotSettings, roll_is_last_joint: bool) -> tuple[np.ndarray, bool]:
    """Sensor-from-flange (4, 4) mm, read-only, and whether a roll about the view axis turns
    the last joint alone: the camera on the flange's axis, looking along it, and the arm's
    last joint rolling the flange about that axis (a roll then helps only where that joint's
    limit fails). Computed once per tool and arm."""
    flange_from_sensor = tool_transform(settings)
    inverse = np.linalg.inv(flange_from_sensor)
    inverse.flags.writeable = False
    last_only = roll_is_last_joint and bool(np.abs(flange_from_sensor[:2, 3]).max() <= 1e-8) \
        and abs(flange_from_sensor[2, 2]) > 1 - 1e-9
    return inverse, last_only


@functools.lru_cache(maxsize=16)
def _roll_turns(step_deg: float, rolls: bool) -> tuple[tuple, tuple]:
    """The rolls :func:`reach` tries in turn (deg: 0, then ±step, ±2 step, … to ±180° with
    ``rolls``) and each one's turn about z (4, 4), read-only; computed once per step."""
    angles = [0.0] + ([s * k * step_deg for k in range(1, int(180 / step_deg) + 1)
                       for s in (1, -1)] if rolls else [])
    turns = []
    for roll in angles:
        turn = np.eye(4)
        turn[:3, :3] = pin.utils.rotate("z", math.radians(roll))
        turn.flags.writeable = False
        turns.append(turn)
    return tuple(angles), tuple(turns)


def _z_turns(angles_deg) -> np.ndarray:
    """(n, 4, 4) float: turns about z by ``angles_deg`` (n,), as rigid transforms."""
    a = np.radians(np.asarray(angles_deg, float))
    turns = np.zeros((len(a), 4, 4))
    turns[:, 0, 0], turns[:, 0, 1], turns[:, 1, 0], turns[:, 1, 1] = (
        np.cos(a), -np.sin(a), np.sin(a), np.cos(a))
    turns[:, 2, 2] = turns[:, 3, 3] = 1.0
    return turns


def configurations(viewpoint: Viewpoint, settings: RobotSettings | None = None, mesh=None,
                   table_z: float | None = None, near=None) -> np.ndarray:
    """(c, nq) float: the configurations (deg) that hold the sensor at ``viewpoint`` as it is
    (no roll): one per IK solution (the PUMA 560's closed form: all of them; another arm's
    numeric IK from its fixed seeds), each joint the whole-turn equivalent inside its limits
    nearest ``near`` (nq,) deg (or the fewest turns away), clear of wrist singularities and of
    the part and the table. Empty when none does. A function of the view, the arm and the
    cell: the same solutions as :func:`reach` judges."""
    settings = settings or RobotSettings()
    robot = arm(settings)
    flange = sensor_frame(viewpoint) @ _tool_inverse(settings, robot.roll_is_last_joint)[0]
    flange[:3, 3] /= 1000.0
    goal = None if near is None else np.radians(np.asarray(near, float))
    verdict = _verdict(flange, robot, settings, mesh, table_z, goal, first=False)
    if verdict is None:
        return np.zeros((0, robot.dof))
    return np.degrees(verdict.held[verdict.good])
