"""Plans the cell can execute: only reachable views scanned, any URDF arm, the robot program."""

import math

import numpy as np
import pytest
import trimesh

from core.robot import program as prog
from core import settings
from core.errors import InputError
from core.feedback.loop import FeedbackLoop
from core.planning.context import PlanContext
from core.planning.coverage import surface
from core.planning.initial import PlanSettings, initial_viewpoints
from core.planning.reachable import ReachTest
from core.robot.program import (RETRACTS_MM, chain_clear, configuration_collision, path_collision,
                          plan_move, program_csv, robot_program, sensor_at)
from core.robot import (RobotSettings, arm, chain, chain_points, configurations, flange_pose,
                        inverse_kinematics, reach)
from core.model.samples import resolve_part
from core.model.viewpoint import Viewpoint
from core.settings import Settings

SMALL = settings.parse_assignments(["tc.resolution_px=320x256"])


def angle_deg(a, b) -> float:
    return math.degrees(math.acos(float(np.clip(np.dot(a, b), -1.0, 1.0))))


@pytest.fixture(scope="module")
def step_block_plan():
    part, world = resolve_part("step_block")
    loop = FeedbackLoop(part, world, Settings.of({**SMALL, "loop.max_iter": 2}), seed=0)
    loop.run()
    return loop


def test_a_plan_never_scans_a_view_the_arm_cannot_reach(step_block_plan):
    loop = step_block_plan
    assert loop.require_reach and len(loop.scans) >= 3
    fresh = ReachTest(loop.robot, loop.surf.mesh, loop.part.cell["table_z_mm"])
    m = arm(loop.robot).model
    for scan in loop.scans:  # checked again from scratch, without the loop's cache
        result = fresh.reach(scan.viewpoint)
        assert result.reachable, (scan.viewpoint.id, result.reason)
        q = np.radians(result.joints_deg)
        assert np.all(q >= m.lowerPositionLimit - 1e-9) and np.all(q <= m.upperPositionLimit + 1e-9)


def test_surface_no_reachable_view_measures_is_its_own_term_out_of_u(step_block_plan):
    loop = step_block_plan
    record = loop.records[-1]
    block = loop.unreachable_block
    assert block["require_reach"] and 0.0 <= block["share"] < 0.5
    assert record.unreachable_share == pytest.approx(block["share"], abs=1e-6)
    # what Λ counts as measurable excludes it
    assert not (loop.measurable & loop.unreachable).any()
    area = float(loop.surf.weight[loop.surf.expected].sum())
    assert record.unreachable_mm2 == pytest.approx(block["share"] * area, rel=1e-3)


def test_a_part_moved_to_the_far_edge_of_the_table_has_more_unreachable_surface():
    near, world = resolve_part("two_tone_plate")
    # 1.15..1.45 m out: beyond the wrist's reach, the top is held only from tilted views
    far, _ = resolve_part("two_tone_plate", chosen=Settings.of({
        "cell.work_point_mm": (1300.0, 0.0), "cell.table_mm": (2600.0, 800.0)}))
    loops = [FeedbackLoop(p, world, Settings.of({**SMALL, "loop.max_iter": 0}))
             for p in (near, far)]
    near_share, far_share = (loop.unreachable_block["share"] for loop in loops)
    assert far_share > max(1.5 * near_share, near_share + 0.01)  # 0.025 and 0.075 at writing
    for loop in loops:
        loop.run()
        assert all(loop.reach(s.viewpoint).reachable for s in loop.scans)


def test_a_sensor_only_study_measures_views_out_of_reach_and_says_so():
    part, world = resolve_part("two_tone_plate", chosen=Settings.of({
        "cell.work_point_mm": (850.0, 0.0), "cell.table_mm": (1600.0, 800.0)}))
    values = {**SMALL, "loop.max_iter": 0, "loop.require_reach": False}
    loop = FeedbackLoop(part, world, Settings.of(values))
    loop.run()
    assert any(not loop.reach(s.viewpoint).reachable for s in loop.scans)
    assert loop.unreachable_block["share"] == 0.0
    assert "sensor-only" in loop.unreachable_block["study"]
    assert not loop.records[-1].require_reach


def test_program_joint_targets_put_the_camera_at_its_viewpoints_by_forward_kinematics():
    part, _ = resolve_part("step_block")
    plan = PlanSettings()
    surf = surface(part, plan.fixture_z(part))
    robot = RobotSettings()
    test = ReachTest(robot, surf.mesh, -500.0)
    views, _ = initial_viewpoints(surf, PlanContext(reach_test=test, require_reach=True), plan)
    reaches = [test.reach(v) for v in views]
    program = robot_program(views, reaches, robot, surf.mesh, -500.0)
    assert len(program["targets"]) == len(views) >= 3
    by_id = {v.id: v for v in views}
    for target in program["targets"]:
        view = by_id[target["viewpoint"]]
        held = sensor_at(target["joints_deg"], robot)  # FK of the joints times the tool
        assert np.linalg.norm(held.position - view.position) < 0.1
        assert angle_deg(held.direction, view.direction) < 0.05
        assert angle_deg(held.up, view.up) < 0.05
    assert sorted(t["viewpoint"] for t in program["targets"]) == sorted(by_id)
    table = program_csv(program)
    assert table.startswith("order,viewpoint,k,cause,shots,j1_deg")
    assert table.splitlines()[0].endswith(",move,via_points,via_from")
    assert program["joint_travel_deg"] >= sum(t["travel_deg"] for t in program["targets"]) - 1e-6
    moves = program["moves"]
    assert program["moves_free"] + program["moves_via"] + program["moves_colliding"] == len(
        moves) == len(views) - 1
    assert program["moves_planned"] == sum(m.get("via_from") == "planner" for m in moves) <= \
        program["moves_via"]
    assert program["collision_check"]["planner"]["library"].startswith("OMPL 2.")
    # the same plan gives the same program, via points and all
    assert robot_program(views, reaches, robot, surf.mesh, -500.0) == program


def block(top_mm: float, extents_mm=(400.0, 20.0)) -> trimesh.Trimesh:
    """A block of ``extents_mm`` (x, y) standing on the table (z = -500) at x = 600 mm, up to
    ``top_mm``: by default a wall 400 mm long and 20 mm thick."""
    return trimesh.creation.box(extents=(*extents_mm, top_mm + 500.0),
                                transform=trimesh.transformations.translation_matrix(
                                    [600.0, 0.0, (top_mm - 500.0) / 2]))


def wall(top_mm: float) -> trimesh.Trimesh:
    """A wall 400 mm long, 20 mm thick, standing on the table (z = -500) up to ``top_mm``."""
    return block(top_mm)


def held(view: Viewpoint, robot: RobotSettings, part) -> np.ndarray:
    """(nq,) deg: of the configurations holding ``view``, the one farthest from the joint
    limits (independent of which IK seed found which)."""
    options = configurations(view, robot, part, -500.0)
    m = arm(robot).model
    low, high = np.degrees(m.lowerPositionLimit), np.degrees(m.upperPositionLimit)
    return options[np.argmax(np.minimum(options - low, high - options).min(axis=1))]


def test_a_move_across_a_wall_collides_and_gets_via_points_that_clear_it():
    robot = RobotSettings()
    part = wall(100.0)
    # both views look down beside the wall; the straight joint move swings the sensor through it
    a = Viewpoint([600.0, -150.0, 0.0], [0, 0, -1], [0, 1, 0], 400.0)
    b = Viewpoint([600.0, 150.0, 0.0], [0, 0, -1], [0, 1, 0], 400.0)
    assert reach(a, robot, part, -500.0).reachable and reach(b, robot, part, -500.0).reachable
    qa, qb = held(a, robot, part), held(b, robot, part)
    hit = path_collision(qa, qb, robot, part, -500.0)
    assert hit is not None and 0 < hit[0] < 1
    move = plan_move(qa, qb, robot, part, -500.0)
    assert move["status"] == "via" and move["via_from"] == "retract"
    assert len(move["via_deg"]) == 2 and move["retract_mm"] == RETRACTS_MM[0]
    chain = [qa, *move["via_deg"], qb]
    for p, q in zip(chain, chain[1:]):
        assert path_collision(p, q, robot, part, -500.0) is None
    # without the wall the same move is free
    assert plan_move(qa, qb, robot, None, -500.0)["status"] == "free"


def test_path_collision_is_the_first_colliding_step_in_order():
    robot = RobotSettings()
    part = wall(100.0)
    qa = held(Viewpoint([600.0, -150.0, 0.0], [0, 0, -1], [0, 1, 0], 400.0), robot, part)
    qb = held(Viewpoint([600.0, 150.0, 0.0], [0, 0, -1], [0, 1, 0], 400.0), robot, part)
    steps = int(np.ceil(np.abs(qb - qa).max() / prog.STEP_DEG))
    # one configuration at a time, in order, as the move runs
    hits = [(t, configuration_collision(qa + t * (qb - qa), robot, part, -500.0))
            for t in np.linspace(0.0, 1.0, steps + 1)[1:-1]]
    first = next((t, what) for t, what in hits if what is not None)
    assert path_collision(qa, qb, robot, part, -500.0) == (pytest.approx(first[0]), first[1])
    assert path_collision(qa, qb, robot, part, -500.0, first=False) is not None
    assert sum(what is not None for _, what in hits) >= 3  # found coarse to fine, reported first


CORNERED = {  # a move the retracts cannot clear: (arm, block top mm and footprint, view y, z)
    "puma560": ("puma560", 350.0, (200.0, 40.0), 180.0, 0.0),
    "ur5": ("ur5", 250.0, (400.0, 20.0), 200.0, -50.0),
}


@pytest.mark.parametrize("case", sorted(CORNERED))
def test_a_move_the_retracts_cannot_clear_gets_a_planned_path_clear_leg_by_leg(case, monkeypatch):
    model, top, footprint, y, z = CORNERED[case]
    robot, part = RobotSettings(model=model), block(top, footprint)
    qa = held(Viewpoint([600.0, -y, z], [0, 0, -1], [0, 1, 0], 400.0), robot, part)
    qb = held(Viewpoint([600.0, y, z], [0, 0, -1], [0, 1, 0], 400.0), robot, part)
    hit = path_collision(qa, qb, robot, part, -500.0)
    assert hit is not None and 0 < hit[0] < 1
    for distance in RETRACTS_MM:  # backing off does not clear it: out of reach, or still hits
        backs = [prog._retracted(q, robot, part, -500.0, distance) for q in (qa, qb)]
        assert None in backs or not chain_clear([qa, *backs, qb], robot, part, -500.0)
    move = plan_move(qa, qb, robot, part, -500.0)
    assert move["status"] == "via" and move["via_from"] == "planner", move
    assert move["planner"]["status"] == "Exact solution"
    assert 1 <= len(move["via_deg"]) <= 6 and move["planner"]["legs_checked"] < 500
    chain = [qa, *map(np.array, move["via_deg"]), qb]
    for p, q in zip(chain, chain[1:]):  # every leg clear, checked every 2 degrees
        assert path_collision(p, q, robot, part, -500.0) is None
    m = arm(robot).model
    for q in chain[1:-1]:  # every via point clear and within the limits
        assert configuration_collision(q, robot, part, -500.0) is None
        assert np.all(np.radians(q) >= m.lowerPositionLimit - 1e-9)
        assert np.all(np.radians(q) <= m.upperPositionLimit + 1e-9)
    legs = np.abs(np.diff(np.array(chain), axis=0)).max(axis=1).sum()
    assert move["travel_deg"] == pytest.approx(legs, abs=1e-3) and legs >= np.abs(qb - qa).max()
    # seeded: the same move plans the same path
    assert plan_move(qa, qb, robot, part, -500.0)["via_deg"] == move["via_deg"]
    # a search cut short finds nothing: the move is reported as colliding, with the search
    monkeypatch.setitem(prog.PLANNER, "leg_checks", 1)
    short = plan_move(qa, qb, robot, part, -500.0)
    assert short["status"] == "collides" and short["via_deg"] == []
    assert short["collision"]["with"] == hit[1] and short["planner"]["legs_checked"] <= 2


@pytest.mark.parametrize("name", ["puma560", "ur5", "xarm7"])
def test_compiled_kinematics_are_pinocchios(name):
    import pinocchio as pin

    robot = arm(RobotSettings(model=name))
    assert chain(robot) is not None
    m, data = robot.model, robot.model.createData()
    qs = np.random.default_rng(3).uniform(-math.pi, math.pi, (20, m.nq))
    points, flanges = chain_points(qs, robot)
    assert points.shape == (20, m.nq + 1, 3) and flanges.shape == (20, 4, 4)
    for q, at, flange in zip(qs, points, flanges):
        pin.framesForwardKinematics(m, data, q)
        np.testing.assert_allclose(at[:-1], [data.oMi[j].translation for j in range(1, m.njoints)],
                                   atol=1e-12)
        np.testing.assert_allclose(flange, data.oMf[robot.flange].homogeneous, atol=1e-12)


def test_an_arm_link_through_the_part_makes_a_view_unreachable():
    tall = wall(300.0)  # the forearm would pass through it to reach the far side
    view = Viewpoint([600.0, 200.0, 0.0], [0, 0, -1], [0, 1, 0], 400.0)
    result = reach(view, RobotSettings(), tall, -500.0)
    assert not result.reachable and result.reason.startswith("collision of link")


@pytest.mark.parametrize("name", ["ur5", "ur10_limited", "xarm7"])
def test_urdf_arms_load_by_name_and_their_ik_round_trips(name):
    robot = arm(RobotSettings(model=name))
    m = robot.model
    assert robot.dof == m.nq >= 6 and np.all(m.lowerPositionLimit < m.upperPositionLimit)
    rng = np.random.default_rng(2)
    low, high = np.maximum(m.lowerPositionLimit, -math.pi), np.minimum(m.upperPositionLimit,
                                                                       math.pi)
    for _ in range(10):
        q = rng.uniform(low, high)
        target = flange_pose(q, robot)
        solutions = inverse_kinematics(target, robot=robot)
        assert solutions
        best = min(solutions, key=lambda s: np.abs(flange_pose(s, robot) - target).max())
        assert np.abs(flange_pose(best, robot) - target).max() < 1e-6


def test_a_plan_with_a_ur10_reaches_every_view_it_scans():
    part, world = resolve_part("two_tone_plate")
    loop = FeedbackLoop(part, world,
                        Settings.of({**SMALL, "loop.max_iter": 1, "robot.model": "ur10"}))
    loop.run()
    assert loop.scans and all(loop.reach(s.viewpoint).reachable for s in loop.scans)
    assert all(len(loop.reach(s.viewpoint).joints_deg) == 6 for s in loop.scans)


def test_bad_robots_are_refused_with_what_to_do(tmp_path):
    with pytest.raises(InputError, match="one of"):
        settings.build("robot", settings.parse_assignments(["robot.model=kuka"]))
    with pytest.raises(InputError, match="robot.urdf"):
        RobotSettings(model="urdf")
    with pytest.raises(InputError, match="is not a file"):
        arm(RobotSettings(model="urdf", urdf=str(tmp_path / "missing.urdf")))
    broken = tmp_path / "broken.urdf"
    broken.write_text("<robot name='x'><link name='a'/><joint name='j' type='revolute'>")
    with pytest.raises(InputError, match="does not load"):
        arm(RobotSettings(model="urdf", urdf=str(broken)))
    with pytest.raises(InputError, match="no frame"):
        arm(RobotSettings(model="ur5", flange_frame="nowhere"))


@pytest.mark.parametrize("roll", [30.0, -90.0, 180.0])
def test_a_rolled_view_is_the_sensor_frame_turned_about_its_axis(roll):
    import pinocchio as pin

    from core.model.viewpoint import rolled, sensor_frame

    view = Viewpoint([500.0, 40.0, 100.0], [0.2, -0.1, -1.0], [1.0, 0.3, 0.0], 600.0)
    turn = np.eye(4)
    turn[:3, :3] = pin.utils.rotate("z", math.radians(roll))
    np.testing.assert_allclose(sensor_frame(rolled(view, roll)), sensor_frame(view) @ turn,
                               atol=1e-12)


def test_a_sensor_against_the_robots_own_pedestal_is_unreachable():
    # looking out from beside the base axis, 300 mm below the shoulder: the body meets the column
    view = Viewpoint([60.0, 0.0, -300.0], [1, 0, 0], [0, 0, 1], 600.0)
    result = reach(view, RobotSettings(), None, -500.0)
    assert not result.reachable and "pedestal" in result.reason
    out = Viewpoint([400.0, 0.0, -300.0], [1, 0, 0], [0, 0, 1], 600.0)  # 400 mm further out
    assert "pedestal" not in reach(out, RobotSettings(), None, -500.0).reason
