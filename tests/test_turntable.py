"""The rotary table: views the arm holds after the table turns, measured in the part's table
frame, and a program whose seventh axis is the table."""

import math

import numpy as np
import pytest
import trimesh

from core import settings
from core.model.cell import CellSettings, place, turntable_of
from core.feedback.loop import FeedbackLoop
from core.model.part import load_part
from core.robot.program import sensor_at, table_sequence
from core.cli.report import loop_report
from core.model.turntable import table_angles, turn_about
from core.model.viewpoint import looking_at
from core.settings import Settings

FAST = ["tc.resolution_px=160x128"]


def tall_box():
    """A 160 x 160 x 200 mm box: the PUMA 560 reaches no view of its far side (x > 630 mm)."""
    mesh = trimesh.creation.box(extents=(160.0, 160.0, 200.0))
    return load_part(mesh.export(file_type="stl"), file_type="stl", name="tall-box")


def test_table_angles_start_at_zero_and_go_outwards_within_the_travel():
    assert table_angles((-180.0, 180.0), 90.0) == (0.0, 90.0, -90.0, 180.0)
    assert table_angles((-90.0, 90.0), 45.0) == (0.0, 45.0, -45.0, 90.0, -90.0)
    assert table_angles((30.0, 120.0), 45.0) == (45.0, 90.0)  # 0 is out of its travel
    assert table_sequence([90.0, 0.0, -45.0, 45.0, 0.0]) == [0.0, -45.0, 45.0, 90.0]
    turn = turn_about(90.0, (550.0, 0.0))
    np.testing.assert_allclose(turn @ [550.0, 0.0, 7.0, 1.0], [550.0, 0.0, 7.0, 1.0])  # on axis
    np.testing.assert_allclose(turn @ [650.0, 0.0, 0.0, 1.0], [550.0, 100.0, 0.0, 1.0])


def test_a_view_of_the_far_side_is_held_after_the_table_turns():
    part = place(tall_box(), CellSettings(turntable=True))
    loop = FeedbackLoop(part, None,
                        Settings.of(settings.parse_assignments(FAST + ["loop.max_iter=0"])))
    far = looking_at([630.0, 0.0, -400.0], [-1.0, 0.0, 0.0], 300.0, up=[0.0, 0.0, 1.0])
    assert loop.reach(far).reason == "beyond reach"  # at 0°, 930 mm out
    held = loop.reach_test(far)
    assert held is not None and abs(held.table_deg) >= 90.0
    np.testing.assert_allclose(held.position, far.position)  # in the table frame, unmoved
    result = loop.reach(held)
    assert result.reachable
    # the arm holds the view turned by the table's angle about its axis
    pose = sensor_at(result.joints_deg, loop.robot)
    turned = loop.turntable.held(held)
    np.testing.assert_allclose(pose.position, turned.position, atol=0.1)
    assert pose.direction @ turned.direction > math.cos(math.radians(0.05))


@pytest.fixture(scope="module")
def planned():
    """The tall box planned with and without the table (f0 and the measurable surface)."""
    fixed = FeedbackLoop(place(tall_box(), CellSettings()), None,
                         Settings.of(settings.parse_assignments(FAST + ["loop.max_iter=0"])))
    values = settings.parse_assignments(FAST + ["loop.max_iter=2", "cell.turntable=true"])
    part = place(tall_box(), settings.build("cell", values))
    turning = FeedbackLoop(part, None, Settings.of(values), seed=1)
    turning.run()
    return fixed, turning, loop_report(turning, None)


def test_the_turntable_covers_what_one_placement_leaves_out_of_reach(planned):
    fixed, turning, report = planned
    # without it, a fifth of the box above the table is out of reach (its far side)
    assert fixed.measurable_coverage < 0.85 and fixed._share(fixed.unreachable) > 0.15
    assert turning.measurable_coverage > 0.99 and turning._share(turning.unreachable) < 0.01
    assert report["coverage"] > 0.95
    angles = {v["table_deg"] for v in report["viewpoints"]}
    assert len(angles) >= 2 and 0.0 in angles
    assert all(v["reachable"] for v in report["viewpoints"])
    assert report["program"]["moves_colliding"] == 0


def test_the_programs_forward_kinematics_with_the_table_angle_give_every_view(planned):
    _, turning, _ = planned
    from core.robot.program import robot_program

    reaches = [turning.reach(v) for v in turning.viewpoints]
    program = robot_program(turning.viewpoints, reaches, turning.robot, turning.surf.mesh,
                            -500.0, turning.part.placement, turning.turntable)
    assert program["axes"][-1] == "turntable" and len(program["axes"]) == 7
    views = {v.id: v for v in turning.viewpoints}
    for target in program["targets"]:
        view = views[target["viewpoint"]]
        assert target["turntable_deg"] == view.table_deg
        pose = sensor_at(target["joints_deg"], turning.robot)  # base frame
        back = turn_about(-target["turntable_deg"], turning.turntable.axis_mm)  # table frame
        position = back[:3, :3] @ pose.position + back[:3, 3]
        assert np.linalg.norm(position - view.position) < 0.1
        for ours, theirs in ((back[:3, :3] @ pose.direction, view.direction),
                             (back[:3, :3] @ pose.up, view.up)):
            assert ours @ theirs > math.cos(math.radians(0.05))
    # the tour turns the table once per angle, 0° first
    turns = [t["turntable_deg"] for t in program["targets"]]
    assert turns[0] == 0.0 and program["table_turns"] == len(set(turns)) - 1
    assert program["table_travel_deg"] <= 2 * 360.0


def test_the_tables_angle_error_turns_the_sensor_about_the_tables_axis():
    from core.scanner.scene import table_error

    part = place(tall_box(), CellSettings(turntable=True))
    ws = type("World", (), {"part": part, "settings": settings.build(
        "world", {"world.turntable_error_deg": 0.2})})()
    rng = np.random.default_rng(0)
    errors = np.array([table_error(ws, rng) for _ in range(2000)])
    angles = np.degrees(np.arctan2(errors[:, 1, 0], errors[:, 0, 0]))
    assert np.std(angles) == pytest.approx(0.2, rel=0.1)
    np.testing.assert_allclose(errors[:, :3, :3] @ [0, 0, 1.0], np.tile([0, 0, 1.0], (2000, 1)))
    axis = np.array([550.0, 0.0, -500.0, 1.0])  # a point on the axis stays put
    np.testing.assert_allclose(errors @ axis, np.tile(axis, (2000, 1)), atol=1e-9)
    plain = place(tall_box(), CellSettings())  # no table: no error and no draw
    ws.part = plain
    before = rng.bit_generator.state
    np.testing.assert_array_equal(table_error(ws, rng), np.eye(4))
    assert rng.bit_generator.state == before


def test_a_part_too_wide_for_the_turntable_is_refused_with_the_size_it_needs():
    from core.errors import InputError

    with pytest.raises(InputError, match="at least 227"):  # the box's diagonal, 226.3 mm
        place(tall_box(), CellSettings(turntable=True, turntable_diameter_mm=200.0))
    assert turntable_of(CellSettings()) is None
