"""The robot program: the plan's reachable viewpoints as joint targets in tour order, each move
between them checked for collision along its joint-space path.

The program is what the cell runs: for each target the joints (degrees), the sensor pose in
the base frame (mm) and the shots to take; for each move its joint travel and how it goes:

- ``free``: the straight joint-space path is clear of the part, the table and the pedestal,
  checked every ``STEP_DEG`` of the largest joint change (:func:`path_collision`);
- ``via``: it is not, but a chain of via points is, every leg checked the same way. The
  move's ``via_from`` says how they were found: ``"retract"``, the sensor backed off along
  its axis at both ends (``retract_mm``), by way of the cell's home pose if need be; or
  ``"planner"``, where the retracts do not clear it, a joint-space path planned by OMPL's
  RRTConnect (:func:`planned_path`) and simplified, its corners the via points. The program's
  ``moves_via`` counts both, ``moves_planned`` the planner's among them;
- ``collides``: neither clears it in the planner's bound: reported, never hidden.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import threading
import time
from importlib import metadata
from pathlib import Path

import numpy as np

from core import jsontext
from core.robot.cycle_time import exposure_time_s, leg_time_s, program_cycle_time, time_matrix
from core.errors import InputError
from core.robot import (PosedMesh, RobotSettings, arm, collisions, configurations,
                        flange_pose, reach, robot_block, tool_transform, tour)
from core.model.viewpoint import Viewpoint, as_reported

STEP_DEG = 2.0  # the largest joint change between two checked configurations of a move
RETRACTS_MM = (150.0, 300.0)  # how far via points back the sensor off along its axis
# the planner of moves the retracts do not clear: stops at leg_checks legs checked (or, as a
# safety against a hang, time_s seconds: 500 legs take 0.1-0.5 s, so the count decides even
# on a loaded machine, and the path does not follow the clock); RRTConnect extends range_deg
# at most, within box_deg of the ends
PLANNER = {"name": "RRTConnect (OMPL)", "time_s": 60.0, "leg_checks": 500, "seed": 1,
           "range_deg": 60.0, "box_deg": 90.0}
# held around every OMPL search: its random seed and its log level are global to the process,
# so two threads (two sessions of the app's server) searching at once would draw each other's
# random numbers and restore each other's log level
_OMPL_HELD = threading.Lock()


def sensor_at(joints_deg, settings: RobotSettings) -> Viewpoint:
    """The sensor pose that ``joints_deg`` (nq,) puts the camera at, as a viewpoint (mm):
    forward kinematics times the tool transform."""
    flange = flange_pose(np.radians(joints_deg), arm(settings))
    flange[:3, 3] *= 1000.0
    pose = flange @ tool_transform(settings)
    return Viewpoint(pose[:3, 3], pose[:3, 2], -pose[:3, 1])


def configuration_collision(joints_deg, settings: RobotSettings, mesh=None,
                            table_z: float | None = None) -> str | None:
    """What the arm or its sensor hits at ``joints_deg`` (nq,) deg: None, or a short
    description (:func:`core.robot.collisions` of the links, then the sensor body)."""
    hit = collisions(np.asarray(joints_deg, float)[None], settings, mesh, table_z)
    return None if hit is None else hit[1]


def _coarse_to_fine(n: int) -> np.ndarray:
    """(n,) int: the indices 0..n-1 of a move's checked steps, the middle first, then the
    quarters, the eighths, ...: a collision shows early, and a free move is checked whole."""
    j = np.arange(1, n + 1)
    return np.lexsort((j, -(j & -j)))


def path_collision(start_deg, end_deg, settings: RobotSettings, mesh=None,
                   table_z: float | None = None, step_deg: float = STEP_DEG, first: bool = True):
    """The first collision on the straight joint-space move from ``start_deg`` to ``end_deg``
    (nq,) deg, checked every ``step_deg`` of the largest joint change (the ends are the
    checked targets): None, or (fraction of the move, what collides).

    The steps are checked in one batch (:func:`core.robot.collisions`), coarse to fine; where
    one collides, the steps before it are checked in order for the first (unless ``first`` is
    False: then any collision found)."""
    start, end = np.asarray(start_deg, float), np.asarray(end_deg, float)
    steps = max(1, int(np.ceil(np.abs(end - start).max() / step_deg)))
    t = np.linspace(0.0, 1.0, steps + 1)[1:-1]
    configs = start + t[:, None] * (end - start)
    hit = collisions(configs, settings, mesh, table_z, order=_coarse_to_fine(len(t)))
    if hit is None:
        return None
    earlier = collisions(configs[:hit[0]], settings, mesh, table_z) if first else None
    k, what = earlier or hit
    return float(t[k]), what


def chain_clear(chain, settings: RobotSettings, mesh=None, table_z: float | None = None) -> bool:
    """Whether every leg of ``chain`` (configurations (nq,) deg, the move's ends first and
    last) is clear by :func:`path_collision`, and every via point between them too."""
    vias = np.asarray(chain[1:-1], float).reshape(-1, len(chain[0]))
    if len(vias) and collisions(vias, settings, mesh, table_z) is not None:
        return False
    return all(path_collision(p, q, settings, mesh, table_z, first=False) is None
               for p, q in zip(chain, chain[1:]))


def _retracted(joints_deg, settings, mesh, table_z, distance_mm):
    """Joints (deg) holding the sensor ``distance_mm`` further back along its axis from where
    ``joints_deg`` holds it, or None: of the configurations that hold it, the nearest
    ``joints_deg`` (:func:`core.robot.reach` with ``near``: the same arm configuration, as
    the retract is a short move along the axis)."""
    view = sensor_at(joints_deg, settings)
    back = dataclasses.replace(view, position=view.position - distance_mm * view.direction)
    result = reach(back, settings, mesh, table_z, rolls=False, near=joints_deg)
    return result.joints_deg if result.reachable else None


def _legs_deg(chain) -> float:
    """The joint travel of a chain of configurations (deg): the largest joint change, summed
    over its legs."""
    return float(np.abs(np.diff(np.asarray(chain, float), axis=0)).max(axis=1).sum())


def _retract_chain(start, end, settings, mesh, table_z, home):
    """Via points backing the sensor off at both ends (RETRACTS_MM), by way of ``home``
    (joints, deg) if need be: (chain, retract mm) of the first clear one, or None."""
    for distance in RETRACTS_MM:  # back off a little, then further
        a = _retracted(start, settings, mesh, table_z, distance)
        b = _retracted(end, settings, mesh, table_z, distance)
        if a is None or b is None:
            continue
        chains = [[start, a, b, end]]
        if home is not None:  # and, failing that, by way of the cell's home pose
            chains.append([start, a, list(home), b, end])
        chain = next((c for c in chains if chain_clear(c, settings, mesh, table_z)), None)
        if chain is not None:
            return chain, distance
    return None


def plan_move(start_deg, end_deg, settings: RobotSettings, mesh=None,
              table_z: float | None = None, home=None) -> dict:
    """One move of the program: the straight joint path if it is clear, else via points that
    back the sensor off at both ends (RETRACTS_MM), by way of ``home`` (joints, deg) too if
    given, else a path planned around the obstacle (:func:`planned_path`), else the
    collision, reported. Every chain is accepted only when :func:`chain_clear`."""
    start, end = list(map(float, start_deg)), list(map(float, end_deg))
    hit = path_collision(start, end, settings, mesh, table_z)
    travel = float(np.abs(np.subtract(end, start)).max())
    if hit is None:
        return {"status": "free", "via_deg": [], "travel_deg": round(travel, 4)}
    direct = {"at": round(hit[0], 4), "with": hit[1]}
    found = _retract_chain(start, end, settings, mesh, table_z, home)
    if found is not None:
        chain, distance = found
        return {"status": "via", "via_from": "retract", "via_deg": chain[1:-1],
                "travel_deg": round(_legs_deg(chain), 4), "retract_mm": distance,
                "direct_collision": direct}
    path, searched = planned_path(start, end, settings, mesh, table_z)
    if path is not None:
        return {"status": "via", "via_from": "planner", "via_deg": path[1:-1],
                "travel_deg": round(_legs_deg(path), 4), "planner": searched,
                "direct_collision": direct}
    return {"status": "collides", "via_deg": [], "travel_deg": round(travel, 4),
            "collision": direct, "planner": searched}


def _joints(state, dof: int) -> np.ndarray:
    """(dof,) float: an OMPL state's coordinates (joints, deg)."""
    return np.array([state[j] for j in range(dof)])


def _omplified(start, end, settings, mesh, table_z, bound):
    """OMPL's search for the move: the space (the joint limits' box, deg), the state check
    (:func:`configuration_collision`), the leg check (:func:`path_collision`, counted), the
    seeded planner and the problem. Returns (SimpleSetup, SpaceInformation, leg counter)."""
    ob, og, ou = _ompl()
    robot = arm(settings)
    dof = robot.dof
    ou.RNG.setSeed(bound["seed"])  # every move's search from the same seed: reproducible
    space = ob.RealVectorStateSpace(dof)
    limits = ob.RealVectorBounds(dof)
    ends = np.array([start, end], float)
    low = np.maximum(np.degrees(robot.model.lowerPositionLimit), ends.min(0) - bound["box_deg"])
    high = np.minimum(np.degrees(robot.model.upperPositionLimit), ends.max(0) + bound["box_deg"])
    for j in range(dof):
        limits.setLow(j, float(low[j]))
        limits.setHigh(j, float(high[j]))
    space.setBounds(limits)
    info = ob.SpaceInformation(space)
    info.setStateValidityChecker(lambda state: configuration_collision(
        _joints(state, dof), settings, mesh, table_z) is None)

    class Legs(ob.MotionValidator):
        """A leg is valid where :func:`path_collision` finds it clear (every STEP_DEG)."""

        def checkMotion(self, a, b):
            self.count += 1
            return path_collision(_joints(a, dof), _joints(b, dof), settings, mesh, table_z,
                                  first=False) is None

    legs = Legs(info)
    legs.count = 0
    info.setMotionValidator(legs)
    info.setup()
    setup = og.SimpleSetup(info)
    planner = og.RRTConnect(info)
    planner.setRange(bound["range_deg"])
    setup.setPlanner(planner)
    ends = [space.allocState(), space.allocState()]
    for state, joints in zip(ends, (start, end)):
        for j in range(dof):
            state[j] = float(joints[j])
    setup.setStartAndGoalStates(*ends)
    return setup, info, legs


def _ompl():
    """OMPL's Python modules (base, geometric, util), or what to install."""
    try:
        import ompl.base as ob
        import ompl.geometric as og
        import ompl.util as ou
    except ImportError:
        raise InputError("planning a move around the part needs OMPL's Python bindings; run "
                         "`make run` (or pip install -r requirements.txt)") from None
    return ob, og, ou


def _simplified(path, info, clear) -> list:
    """The planned path's corners (deg): OMPL's vertex reduction and partial shortcuts, then
    from each kept corner the farthest one a clear leg reaches (``clear(p, q)``)."""
    simplifier = _ompl()[1].PathSimplifier(info)
    for _ in range(3):  # a few rounds; each stops where it finds nothing to cut
        simplifier.reduceVertices(path)
        simplifier.partialShortcutPath(path)
    simplifier.reduceVertices(path)
    dof = info.getStateDimension()
    corners = [_joints(path.getState(i), dof) for i in range(path.getStateCount())]
    kept, i = [corners[0]], 0
    while i < len(corners) - 1:  # a handful of corners
        i = next(k for k in range(len(corners) - 1, i, -1)
                 if k == i + 1 or clear(corners[i], corners[k]))
        kept.append(corners[i])
    return kept


def planned_path(start_deg, end_deg, settings: RobotSettings, mesh=None,
                 table_z: float | None = None, bound: dict = PLANNER):
    """A joint-space path around what the straight move from ``start_deg`` to ``end_deg``
    (nq,) deg hits, planned with OMPL.

    RRTConnect searches the box of the joint limits (deg) for configurations where
    :func:`configuration_collision` finds nothing, joined by legs :func:`path_collision` finds
    clear (every STEP_DEG of the largest joint change), from the seed ``bound["seed"]``,
    extending at most ``bound["range_deg"]`` at a time, for ``bound["time_s"]`` or
    ``bound["leg_checks"]`` legs checked, what comes first. OMPL is seeded inside the call,
    and one search runs at a time in the process (its seed and log level are global), so a
    move's path is the same whatever else runs. The path found is simplified
    (:func:`_simplified`), rounded to 1e-4 deg within the limits and checked again leg by leg
    (:func:`chain_clear`).

    Returns
    -------
    path : list of list of float or None
        The configurations (deg) from start to end, the via points between them; None if the
        search found none in its bound (or the check again refused it).
    searched : dict
        The planner, its status, the legs it checked and the seconds it took.
    """
    ob, _, ou = _ompl()
    began = time.perf_counter()
    with _OMPL_HELD:  # OMPL's seed and log level are the process's: one search at a time
        level = ou.getLogLevel()
        ou.setLogLevel(ou.LOG_NONE)  # OMPL's own messages (the re-seeding note among them)
        try:
            setup, info, legs = _omplified(start_deg, end_deg, settings, mesh, table_z, bound)
            stop = ob.plannerOrTerminationCondition(
                ob.timedPlannerTerminationCondition(bound["time_s"]),
                ob.PlannerTerminationCondition(lambda: legs.count >= bound["leg_checks"]))
            status = setup.solve(stop).asString()
            path = None
            if setup.haveExactSolutionPath():
                path = _rounded(_simplified(setup.getSolutionPath(), info,
                                            lambda p, q: path_collision(
                                                p, q, settings, mesh, table_z,
                                                first=False) is None), settings)
        finally:
            ou.setLogLevel(level)
    if path is not None and not chain_clear(path, settings, mesh, table_z):
        status, path = "refused by the check again", None
    return path, {"name": bound["name"], "status": status, "legs_checked": legs.count,
                  "time_s": round(time.perf_counter() - began, 3)}


def _rounded(corners, settings) -> list:
    """The corners (deg) rounded to 1e-4 deg within the joint limits, the ends as given."""
    robot = arm(settings)
    low, high = np.degrees(robot.model.lowerPositionLimit), np.degrees(
        robot.model.upperPositionLimit)
    vias = np.clip(np.round(np.asarray(corners[1:-1], float).reshape(-1, robot.dof), 4), low,
                   high)
    return [list(map(float, corners[0])), *vias.tolist(), list(map(float, corners[-1]))]


def home_pose(settings: RobotSettings, mesh, table_z: float | None):
    """Joints (deg) holding the sensor high above the part's middle, looking down: the via
    point of last resort between targets on either side of the part; None if out of reach."""
    if mesh is None:
        return None
    low, high = mesh.bounds
    above = [(low[0] + high[0]) / 2, (low[1] + high[1]) / 2, high[2] + 2 * RETRACTS_MM[-1]]
    result = reach(Viewpoint(above, [0, 0, -1], [1, 0, 0]), settings, mesh, table_z)
    return result.joints_deg if result.reachable else None


TURNS_DEG = np.array([[a, b, c] for a in (-360.0, 0.0, 360.0) for b in (-360.0, 0.0, 360.0)
                      for c in (-360.0, 0.0, 360.0)])  # the arm joints' whole turns tried


def _turned(options, settings) -> np.ndarray:
    """(m, nq) float: the configurations ``options`` (c, nq) deg with their first three
    joints (those that place the wrist) at every whole turn within the joint limits, the
    wrist's as given; the same pose, another way for the shoulder and elbow to get there."""
    robot = arm(settings)
    low, high = np.degrees(robot.model.lowerPositionLimit), np.degrees(
        robot.model.upperPositionLimit)
    turned = np.repeat(options, len(TURNS_DEG), axis=0)
    turned[:, :3] += np.tile(TURNS_DEG, (len(options), 1))
    return turned[((turned >= low - 1e-9) & (turned <= high + 1e-9)).all(axis=1)]


def _target_joints(options, previous, fallback, settings, mesh, table_z) -> list:
    """Of the configurations ``options`` (c, nq) deg that hold a view, and their shoulder and
    elbow turned by whole turns (:func:`_turned`), the nearest the last target's ``previous``
    (the largest joint change) whose straight move from it is clear, else the nearest;
    ``fallback`` (nq,) deg where there is no last target (nor home pose) or no option.

    The nearest alone may lie across the shoulder's far side (the arm straight down, into
    the table and the pedestal), where a slightly longer move to another configuration of
    the same view, or the same one a whole turn round, is clear."""
    if previous is None or not len(options):
        return list(fallback)
    options = np.round(options, 4)
    candidates = np.vstack([options, _turned(options, settings)])
    nearest = np.argsort(np.abs(candidates - previous).max(axis=1), kind="stable")
    clear = next((k for k in nearest if path_collision(previous, candidates[k], settings, mesh,
                                                       table_z, first=False) is None),
                 nearest[0])
    return candidates[clear].tolist()


def table_sequence(angles_deg) -> list[float]:
    """The distinct table angles (deg) in the order the tour visits them: from 0° (where the
    table starts) out to the nearer end of the angles, then to the other end, each angle once;
    the table turns through at most twice its smaller excursion plus the larger."""
    distinct = sorted(set(float(a) for a in angles_deg))
    low = [a for a in distinct if a < 0][::-1]  # nearest 0 first
    high = [a for a in distinct if a >= 0]
    first, second = (low, high) if low and (not high or -low[-1] < high[-1]) else (high, low)
    return [a for a in high if a == 0.0] + [a for a in first + second if a != 0.0]


def tour_order(viewpoints, reaches, limits=None) -> list[int]:
    """The indices of the held views of ``viewpoints`` (their ``reaches`` reachable) in tour
    order: by table angle (:func:`table_sequence`: the table turns rarely), and at each angle
    by the moves' time under ``limits`` (:class:`~core.robot.cycle_time.MotionLimits`;
    :func:`core.robot.tour` on :func:`~core.robot.cycle_time.time_matrix`) or, without limits, by
    joint travel."""
    held = [i for i, r in enumerate(reaches) if r.reachable]
    order = []
    for angle in table_sequence([viewpoints[i].table_deg for i in held]):
        group = [i for i in held if viewpoints[i].table_deg == angle]
        joints = [reaches[i].joints_deg for i in group]
        at_angle, _ = tour(joints)
        if limits is not None:  # by time; the joint travel's tour where that is quicker still
            times = time_matrix(joints, limits)
            at_angle = min(tour(joints, times)[0], at_angle,
                           key=lambda o: times[o[:-1], o[1:]].sum())
        order += [group[j] for j in at_angle]
    return order


def _turn_move(start, end, settings, meshes, table_z, home, angles) -> dict:
    """The move from a target at one table angle to one at the next: the arm goes to the
    home pose (clear above the part) with the part as it stands, the table turns there, and
    the arm goes on to the target with the part turned; each leg as :func:`plan_move`. The
    move's ``turn_at`` is the index in its ``via_deg`` of the home pose, where the table
    turns (-1: no home pose; the table turns with the arm at the start)."""
    before, after = meshes(angles[0]), meshes(angles[1])
    if home is None:  # no pose above the part: the arm waits where it is while the table turns
        legs = [plan_move(start, end, settings, after, table_z)]
        chain, turn_at = [], -1
    else:
        legs = [plan_move(start, home, settings, before, table_z),
                plan_move(home, end, settings, after, table_z, home)]
        chain = legs[0]["via_deg"] + [list(map(float, home))] + legs[1]["via_deg"]
        turn_at = len(legs[0]["via_deg"])
    status = "collides" if any(leg["status"] == "collides" for leg in legs) else \
        "via" if chain else legs[0]["status"]
    return {"status": status, "via_from": "turntable", "via_deg": chain,
            "travel_deg": round(sum(leg["travel_deg"] for leg in legs), 4),
            "table_from_deg": angles[0], "table_to_deg": angles[1], "turn_at": turn_at,
            "legs": [leg["status"] for leg in legs]}


def robot_program(viewpoints, reaches, settings: RobotSettings, mesh=None,
                  table_z: float | None = None, placement=None, turntable=None,
                  limits=None) -> dict:
    """The program of a plan: its reachable viewpoints as joint targets in tour order.

    Parameters
    ----------
    viewpoints : list of Viewpoint
        The plan's viewpoints V (mm, the part's table frame) with their table angles.
    reaches : list of Reach
        The arm's reach of each (:func:`core.robot.reach`); the unreachable are left out.
    settings : RobotSettings
    mesh : trimesh.Trimesh, optional
        The placed part, for the moves' collision checks.
    table_z : float, optional
        The table top (mm).
    placement : (4, 4) float, optional
        The part's placement, recorded with the robot.
    turntable : Turntable, optional
        The rotary table under the part: its angle is the program's seventh axis, and the
        moves at an angle are checked against the part as turned.
    limits : MotionLimits, optional
        The joints' and the table's limits (:func:`core.robot.cycle_time.motion_limits`): the tour
        is ordered by the moves' time under them; without, by joint travel.

    Returns
    -------
    dict
        ``targets`` in order (joints_deg (nq,): of the configurations holding the view, the
        nearest the previous target's (the first's: the home pose's) with a clear straight
        move, else the nearest; ``turntable_deg`` with a turntable; the sensor pose in the
        base frame, shots, travel from the previous target), ``moves`` between consecutive
        targets (free / via / collides, a via move's ``via_from`` retract, planner or
        turntable: by way of the home pose while the table turns), their counts
        (``moves_planned`` among ``moves_via``), the total joint travel (deg, the largest
        joint change summed over moves) and the table's, how the moves were checked
        (``collision_check``), the ``axes`` and the robot block.
    """
    meshes: dict = {}

    def mesh_at(angle):
        if turntable is None or not angle or mesh is None:
            return mesh
        if angle not in meshes:  # the part's collision geometry built once, turned
            meshes[angle] = PosedMesh(mesh, turntable.transform(angle))
        return meshes[angle]

    order = tour_order(viewpoints, reaches, limits)
    targets, moves = [], []
    previous = None
    home = home_pose(settings, mesh, table_z) if order else None
    for n, i in enumerate(order):  # one target per reachable viewpoint
        view, result = viewpoints[i], reaches[i]
        # the pose as reported, whose reach the plan asked (core.planning.reachable)
        held = as_reported(view) if turntable is None else turntable.held(as_reported(view))
        at = mesh_at(view.table_deg)
        options = configurations(held, settings, at, table_z, near=previous)
        joints = _target_joints(options, home if previous is None else previous,
                                result.joints_deg, settings, at, table_z)
        previous = np.asarray(joints)
        result = dataclasses.replace(result, joints_deg=joints)
        pose = sensor_at(result.joints_deg, settings)
        targets.append({
            "order": n, "viewpoint": view.id, "k": view.k, "cause": view.cause,
            "shots": view.shots, "joints_deg": result.joints_deg,
            **({} if turntable is None else {"turntable_deg": float(view.table_deg)}),
            "position_mm": np.round(pose.position, 4).tolist(),
            "direction": np.round(pose.direction, 6).tolist(),
            "up": np.round(pose.up, 6).tolist(),
            "travel_deg": 0.0 if n == 0 else round(float(np.abs(np.subtract(
                result.joints_deg, targets[-1]["joints_deg"])).max()), 4)})
        if n:
            angles = (viewpoints[order[n - 1]].table_deg, view.table_deg)
            start = targets[-2]["joints_deg"]
            moves.append({"from": n - 1, "to": n, **(
                plan_move(start, result.joints_deg, settings, at, table_z, home)
                if angles[0] == angles[1] else
                _turn_move(start, result.joints_deg, settings, mesh_at, table_z, home, angles))})
    status = [m["status"] for m in moves]
    dof = arm(settings).dof
    program = {"robot": robot_block(settings, np.eye(4) if placement is None else placement),
               "axes": [f"j{j + 1}" for j in range(dof)]
               + ([] if turntable is None else ["turntable"]),
               "targets": targets, "moves": moves,
               "joint_travel_deg": round(sum(m["travel_deg"] for m in moves), 4),
               "moves_free": status.count("free"), "moves_via": status.count("via"),
               "moves_planned": sum(m.get("via_from") == "planner" for m in moves),
               "moves_colliding": status.count("collides"),
               "collision_check": collision_check_block(settings)}
    if turntable is not None:
        program["turntable"] = turntable.block()
        program["table_turns"] = sum(m.get("via_from") == "turntable" for m in moves)
        program["table_travel_deg"] = round(sum(abs(m["table_to_deg"] - m["table_from_deg"])
                                                for m in moves if "table_to_deg" in m)
                                            + (abs(targets[0]["turntable_deg"])
                                               if targets else 0.0), 4)
    return program


def timed(program: dict, limits, sensor) -> dict:
    """``program`` with its cycle time (:func:`core.robot.cycle_time.program_cycle_time`): each
    move's ``time_s`` (its ``arm_s`` and ``table_s``), each target's ``exposure_s``, and
    ``cycle_time_s`` with its parts in ``cycle_time``."""
    times = program_cycle_time(program, limits, sensor)
    for move, time_of in zip(program["moves"], times.pop("per_move")):
        move.update(time_of)
    for target, exposure in zip(program["targets"], times.pop("per_target_exposure_s")):
        target["exposure_s"] = exposure
    return {**program, "cycle_time_s": times["cycle_time_s"], "cycle_time": times}


def straight_cycle_time_s(viewpoints, reaches, limits, sensor) -> float:
    """The cycle time (s) of the held views of ``viewpoints`` in tour order
    (:func:`tour_order` under ``limits``) with every move straight from view to view at the
    configuration the arm's reach found: what a program of these views costs before its
    moves are checked (via points add to it). Table 1's ``cycle_time_s`` for each k."""
    order = tour_order(viewpoints, reaches, limits)
    if not order:
        return 0.0
    joints = np.array([reaches[i].joints_deg for i in order], float)
    angles = np.array([0.0] + [viewpoints[i].table_deg for i in order])
    arm_s = sum(leg_time_s(p, q, limits.speed_deg_s, limits.accel_deg_s2)
                for p, q in zip(joints, joints[1:]))
    turns_s = sum(leg_time_s([a], [b], [limits.table_speed_deg_s], [limits.table_accel_deg_s2])
                  for a, b in zip(angles, angles[1:]) if a != b)
    return float(arm_s + turns_s + limits.settle_s * len(order)
                 + sum(exposure_time_s(viewpoints[i].shots, sensor) for i in order))


def collision_check_block(settings: RobotSettings) -> dict:
    """program.json's ``collision_check``: how every move was checked and cleared."""
    return {"step_deg": STEP_DEG, "retracts_mm": list(RETRACTS_MM),
            "link_radius_mm": settings.link_radius_mm,
            "checked": "the arm's links (capsules) and the sensor body against the part, the "
                       "table top and the pedestal, every step_deg of the largest joint change",
            "via_from": {"retract": "via points backing the sensor off along its axis at both "
                                    "ends (retract_mm), by way of the home pose if need be",
                         "planner": "a joint-space path planned where the retracts do not "
                                    "clear the move: OMPL's RRTConnect over the joint limits "
                                    "(deg), states and legs checked as above, then simplified; "
                                    "its corners are the via points, every leg checked again"},
            "moves_via": "moves with via points from either; moves_planned: the planner's",
            "planner": {**PLANNER, "library": "OMPL " + _ompl_version()}}


def _ompl_version() -> str:

    try:
        return metadata.version("ompl")
    except metadata.PackageNotFoundError:
        return "(not installed)"


def program_csv(program: dict) -> str:
    """program.csv's text: a row per target in tour order, joints in degrees (and the
    turntable's angle, where there is one), the sensor pose (mm, base frame), the joint
    travel from the previous target and how the move to it goes (free, via, collides; its
    via points and where they came from: retract, planner or turntable)."""
    dof = len(program["targets"][0]["joints_deg"]) if program["targets"] else 6
    table = ["turntable_deg"] if "turntable" in program else []  # the seventh axis
    moves = {m["to"]: m for m in program["moves"]}
    handle = io.StringIO()
    out = csv.writer(handle, lineterminator="\n")
    out.writerow(["order", "viewpoint", "k", "cause", "shots",
                  *[f"j{j + 1}_deg" for j in range(dof)], *table, "x_mm", "y_mm", "z_mm",
                  "vx", "vy", "vz", "up_x", "up_y", "up_z", "travel_deg", "move", "via_points",
                  "via_from"])
    for t in program["targets"]:
        move = moves.get(t["order"], {"status": "start", "via_deg": []})
        out.writerow([t["order"], t["viewpoint"], t["k"], t["cause"], t["shots"],
                      *t["joints_deg"], *(t[name] for name in table), *t["position_mm"],
                      *t["direction"], *t["up"],
                      t["travel_deg"], move["status"], len(move["via_deg"]),
                      move.get("via_from", "")])
    return handle.getvalue()


def write_program(folder, program: dict, name: str = "program") -> None:
    """NAME.json (everything) and NAME.csv (a row per target) in ``folder``; for a timed
    program (:func:`timed`) also NAME.yaml (a ROS 2 JointTrajectory) and, for a UR arm,
    NAME.script (URScript): :mod:`core.robot.controller`."""
    from core.robot.controller import is_ur, joint_trajectory_yaml, urscript

    folder = Path(folder)
    (folder / f"{name}.json").write_text(jsontext.dumps(program, indent=1))
    (folder / f"{name}.csv").write_text(program_csv(program))
    if "cycle_time" in program:
        (folder / f"{name}.yaml").write_text(joint_trajectory_yaml(program))
        if is_ur(program):
            (folder / f"{name}.script").write_text(urscript(program))
