"""The planner on real CAD: f0 by face direction, the candidate space and g_k's search.

f0's count follows the part's area and face directions, not its triangles; the batched
prediction is the one-view prediction; the candidate space sees a deep pocket's walls that
straight views miss, and the loop measures them; g_k splits a cluster wider than the field.
"""

import numpy as np
import pytest
import trimesh

from core import settings
from core.model.constraints import TaskConstraints
from core.feedback.loop import FeedbackLoop
from core.model.part import load_part
from core.planning.cone import cone_measurable, cone_views
from core.planning.context import PlanContext
from core.planning.coverage import coverage, measurable, measurable_many, surface
from core.planning.feedback import Cluster, split
from core.planning.initial import PlanSettings, initial_viewpoints
from core.planning.setcover import candidates
from core.model.samples import load_sample
from core.settings import Settings

TC = TaskConstraints()
POCKET_TC = TaskConstraints(fov_mm=(100.0, 80.0), standoff_mm=300.0, theta1_deg=45.0,
                            theta2_deg=45.0)
CTX, POCKET = PlanContext(TC), PlanContext(POCKET_TC)


def as_part(mesh, name="test"):
    return load_part(mesh.export(file_type="stl"), file_type="stl", name=name)


def f0(part, tc=TC):
    settings_ = PlanSettings()
    surf = surface(part, settings_.fixture_z(part))
    views, _ = initial_viewpoints(surf, PlanContext(tc), settings_)
    return surf, views


def pocket_box():
    """A 160 x 160 x 120 mm block with an 80 x 80 mm pocket 80 mm deep, and the pocket's
    four walls as a test on points (part frame, the block's base at z = 0)."""
    block = trimesh.creation.box((160.0, 160.0, 120.0)).apply_translation([0, 0, 60.0])
    pocket = trimesh.creation.box((80.0, 80.0, 80.0)).apply_translation([0, 0, 80.0 + 1e-3])
    mesh = block.difference(pocket, engine="manifold")

    def on_walls(points, normals):
        inside = (np.abs(points[:, :2]) <= 40.5).all(axis=1) & (points[:, 2] > 40.5)
        return inside & (np.abs(normals[:, 2]) < 0.1)

    return as_part(mesh, "pocket_box"), on_walls


def test_f0_plans_the_same_views_for_a_turned_ring_tessellated_ten_times_finer():
    counts, covered = [], []
    for sections in (48, 480):  # 384 and 3,840 triangles, the same ring
        ring = trimesh.creation.annulus(r_min=60.0, r_max=90.0, height=40.0, sections=sections)
        part = as_part(ring.apply_translation([0, 0, 20.0]))
        surf, views = f0(part)
        counts.append(len(views))
        covered.append(coverage(surf, views, CTX)[1])
    assert counts[0] == counts[1]
    assert min(covered) >= 0.9 and abs(covered[0] - covered[1]) < 0.05


def bored_plate(rows: int, columns: int):
    """A 300 x 200 x 12 mm plate with rows x columns through bores of 6 mm."""
    plate = trimesh.creation.box((300.0, 200.0, 12.0)).apply_translation([0, 0, 6.0])
    bores = [trimesh.creation.cylinder(radius=3.0, height=30.0, sections=32)
             .apply_translation([x, y, 6.0])
             for x in np.linspace(-120, 120, columns) for y in np.linspace(-75, 75, rows)]
    return as_part(plate.difference(trimesh.util.concatenate(bores), engine="manifold"))


def test_a_plate_with_many_small_bores_gets_views_by_area_not_one_per_bore():
    few, many = bored_plate(2, 2), bored_plate(5, 8)
    assert many.n_triangles > 4000  # 40 bores, each a ring of small faces
    (_, views_few), (surf, views_many) = f0(few), f0(many)
    # the top, the four sides and tilted views into the bores, which share their direction's
    # tiles: 36 bores more, fewer than one view more for every four of them
    assert len(views_many) <= 16 and len(views_many) - len(views_few) < 36 / 4
    assert coverage(surf, views_many, CTX)[1] >= 0.9


def test_the_batched_prediction_is_the_prediction_of_each_view_alone():
    part, _ = load_sample("step_block")
    surf = surface(part, PlanSettings().fixture_z(part))
    views = candidates(surf, TC, count=8) + cone_views(surf.points[0], surf.normals[0], TC)[:30]
    batch = measurable_many(surf, views, CTX)
    alone = np.array([measurable(surf, v, CTX) for v in views])
    np.testing.assert_array_equal(batch, alone)
    assert batch.sum() > 10_000  # the views see a good deal, so the check has teeth
    subset = np.arange(0, len(surf.points), 7)
    np.testing.assert_array_equal(measurable_many(surf, views, CTX, subset=subset),
                                  batch[:, subset])


def test_the_candidate_space_sees_a_deep_pockets_walls_that_straight_views_cannot():
    part, on_walls = pocket_box()
    surf = surface(part, PlanSettings().fixture_z(part))
    walls = np.flatnonzero(on_walls(surf.points, surf.normals))
    assert len(walls) > 300
    # straight down each wall sample's normal the camera stands inside the block: blind
    straight = candidates(surf, POCKET_TC, count=400, raise_deg=())
    seen_straight = measurable_many(surf, straight, POCKET, subset=walls).any(axis=0)
    seen_cone = cone_measurable(surf, walls, POCKET)
    assert seen_straight.mean() < 0.05
    # over the rim: the upper part of each 80 mm wall, seen from above within θ2 = 45° by
    # the camera and θ1 = 45° by the projector beside it
    assert 0.2 <= seen_cone.mean() <= 0.9
    height = surf.points[walls, 2]
    assert height[seen_cone].mean() > height[~seen_cone].mean() + 10.0


def test_the_loop_measures_the_pocket_walls_its_measurable_surface_counts():
    part, on_walls = pocket_box()
    values = settings.parse_assignments([
        "tc.fov_mm=100x80", "tc.standoff_mm=300", "tc.theta1_deg=45", "tc.theta2_deg=45",
        "tc.resolution_px=200x160", "loop.max_iter=3", "loop.require_reach=false"])
    loop = FeedbackLoop(part, None, Settings.of(values))
    loop.run()
    walls = on_walls(loop.surf.points, loop.surf.normals)
    measurable_walls = walls & loop.measurable
    assert measurable_walls.sum() > 0.2 * walls.sum()
    covered = loop.evaluation.covered
    # straight views measure next to none of them (above); the loop, what it predicted
    assert covered[measurable_walls].mean() >= 0.9
    assert covered[walls].mean() >= 0.25


def test_a_defect_cluster_wider_than_the_field_is_cut_into_field_sized_boxes():
    part = as_part(trimesh.creation.box((700.0, 200.0, 10.0)).apply_translation([0, 0, 5.0]))
    surf = surface(part, None)
    top = np.flatnonzero(surf.normals[:, 2] > 0.9)
    cluster = Cluster(top, surf.points[top].mean(axis=0), np.array([0.0, 0, 1]), "uncovered")
    parts = split(cluster, surf, TC)
    assert len(parts) >= 3  # 700 mm of top under a 320 mm field
    assert sum(len(p.samples) for p in parts) == len(top)
    for p in parts:
        span = np.ptp(surf.points[p.samples, :2], axis=0)
        assert (span <= np.array(TC.fov_mm) + 1e-6).all() or \
            (span <= np.array(TC.fov_mm)[::-1] + 1e-6).all()
        np.testing.assert_allclose(p.normal, [0, 0, 1], atol=1e-9)
    near = top[np.linalg.norm(surf.points[top, :2], axis=1) < 60.0]
    small = Cluster(near, surf.points[near].mean(axis=0), np.array([0.0, 0, 1]), "shadow")
    assert split(small, surf, TC) == [small]  # it fits one field: itself


@pytest.mark.parametrize("size_mm, setting", [(0.5, "--units"), (2.0, "tc.fov_mm"),
                                               (5000.0, "tc.fov_mm")])
def test_a_part_beyond_the_sensors_scale_is_refused_with_the_setting_to_change(size_mm, setting):
    with pytest.raises(Exception, match=setting.replace(".", r"\.")) as error:
        f0(as_part(trimesh.creation.box((size_mm,) * 3).apply_translation([0, 0, size_mm / 2])))
    assert type(error.value).__name__ == "InputError"
