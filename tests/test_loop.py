"""The feedback loop (Eqn 2.17-2.18, Fig 3, 5, 8) on the sample parts, at 640 x 512."""

import numpy as np
import pytest
import trimesh

from core import settings
from core.constraints import TaskConstraints
from core.evaluator import evaluate
from core.loop import FeedbackLoop, LoopSettings
from core.planning.coverage import surface
from core.planning.feedback import feedback_viewpoints, mirror_angle_deg
from core.reflectance import PhongMaterial
from core.samples import load_sample
from core.scanner import build_world_scene, measure
from core.sensor import SensorConfig
from core.viewpoint import looking_at

SMALL = settings.parse_assignments(["tc.resolution_px=640x512"])
STOPS = {"converged", "max_iterations", "no_new_viewpoints"}


@pytest.fixture(scope="module")
def runs():
    """Each sample planned once, at defaults but for the resolution."""
    out = {}
    for name in ("pillar", "step_block", "glossy_dome", "two_tone_plate"):
        part, world = load_sample(name)
        loop = FeedbackLoop(part, world, SMALL, seed=1)
        loop.run()
        out[name] = loop
    return out


def test_every_sample_stops_with_a_documented_reason(runs):
    for name, loop in runs.items():
        assert loop.stop["reason"] in STOPS, name
        assert loop.stop["k"] == loop.records[-1].k <= LoopSettings().max_iter
        assert [r.k for r in loop.records] == list(range(len(loop.records)))


def test_step_block_shadows_are_found_and_filled(runs):
    loop = runs["step_block"]
    first, last = loop.records[0], loop.records[-1]
    assert first.defects["shadow"] > 0
    assert any(v.cause == "shadow" for v in loop.viewpoints)
    assert last.coverage > first.coverage + 0.02


def test_pillar_q_falls_below_the_paper_set_point_with_more_coverage(runs):
    loop = runs["pillar"]
    q = [r.q for r in loop.records]
    assert min(q) < 0.025 and loop.stop["reason"] == "converged"
    assert len(q) <= 11  # V0 and at most ten feedback iterations
    assert loop.records[-1].coverage > loop.records[0].coverage
    assert loop.records[-1].sigma_mm < loop.records[0].sigma_mm


def test_pillar_q_never_rises_when_the_robot_is_exact():
    # with pose error the views disagree by it and v_k may rise for an iteration
    part, world = load_sample("pillar")
    values = {**SMALL, **settings.parse_assignments(["world.pose_error_mm=0",
                                                     "world.pose_error_deg=0"])}
    loop = FeedbackLoop(part, world, values, seed=2)
    loop.run()
    q = np.array([r.q for r in loop.records])
    assert loop.stop["reason"] == "converged"
    assert np.all(np.diff(q) <= 1e-9)


def test_two_tone_plate_dark_paint_gets_closer_views_with_more_shots(runs):
    loop = runs["two_tone_plate"]
    first = loop.records[0]
    assert first.defects["inaccuracy"] > 0
    added = [v for v in loop.viewpoints if v.k > 0 and v.cause == "inaccuracy"]
    assert added and all(v.shots > 1 or v.standoff_mm < 600 for v in added)
    # the dark half's top (part x < 0, base x < 550): its fused σ falls from V0's
    dark = (loop.surf.points[:, 0] < 540) & (loop.surf.points[:, 2] > -493)
    v0 = evaluate(loop.surf, loop.measurable, loop.scans[:first.new_viewpoints], loop.tc,
                  loop.sensor)
    assert np.median(loop.evaluation.sigma_mm[dark]) < 0.8 * np.median(v0.sigma_mm[dark])
    assert loop.records[-1].sigma_mm < 0.8 * first.sigma_mm


def test_glare_on_the_dome_becomes_a_reflection_defect_and_a_view_that_fills_it():
    part, world = load_sample("glossy_dome")
    tc = TaskConstraints(resolution_px=(640, 512))
    sensor, material = SensorConfig(), PhongMaterial()
    ws = build_world_scene(part, world)
    surf = surface(part, part.placed().bounds[0, 2])
    measurable = np.ones(len(surf.points), bool)
    top = part.placed().bounds[1]
    view = looking_at([550.0, 0.0, top[2]], [0, 0, -1], 600.0)
    scans = [measure(ws, view, tc, sensor, rng=3)]
    first = evaluate(surf, measurable & (surf.normals[:, 2] > 0.5), scans, tc, sensor)
    glare = [h for h in first.holes if h.cause == "reflection"]
    assert glare and max(h.area_mm2 for h in glare) > 100.0
    new = feedback_viewpoints(surf, first, [view], 1, tc, sensor, material)
    reflection = [v for v in new if v.cause == "reflection"]
    assert reflection
    spot = max(glare, key=lambda h: h.area_mm2).samples
    # the new view puts the camera out of the projector's mirror direction over the spot
    assert np.median(mirror_angle_deg(surf, spot, reflection[0], tc, sensor)) > \
        np.median(mirror_angle_deg(surf, spot, view, tc, sensor)) + 5
    scans.append(measure(ws, reflection[0], tc, sensor, rng=4))
    second = evaluate(surf, measurable & (surf.normals[:, 2] > 0.5), scans, tc, sensor, first)
    assert second.covered[spot].mean() > 0.9


def test_evaluation_of_a_perfect_plate_has_no_holes_and_sigma_from_the_points():
    box = trimesh.creation.box((300.0, 200.0, 10.0)).apply_translation([550, 0, -5.0])
    from core.part import load_part
    part = load_part(box.export(file_type="stl"), file_type="stl", name="plate")
    tc = TaskConstraints(resolution_px=(640, 512))
    from core.world import WorldSettings
    ws = build_world_scene(part, None, WorldSettings(pose_error_mm=0, pose_error_deg=0))
    surf = surface(part, -10.0)
    top = surf.normals[:, 2] > 0.9
    # the plate's 300 mm along the field's 320 mm side
    scan = measure(ws, looking_at([550.0, 0, 0], [0, 0, -1], 600.0, up=(0, 1, 0)), tc, rng=5)
    ev = evaluate(surf, top, [scan], tc, SensorConfig())
    assert ev.u < 0.01 and ev.covered[top].mean() > 0.99
    # one scan: the fused σ of a sample is the RMS point σ there
    assert ev.sigma == pytest.approx(np.sqrt(np.mean(scan.sigma_mm ** 2)), rel=0.1)
    assert abs(np.nanmedian(ev.height_mm[top])) < 0.01


@pytest.mark.parametrize("name", ["pillar", "glossy_dome"])
def test_the_error_map_at_defaults_matches_the_true_deviation_within_sensor_sigma(runs, name):
    from core.error_map import inspect

    loop = runs[name]
    part, world = load_sample(name)
    _, emap, _ = inspect(loop.surf.mesh, np.concatenate([s.points for s in loop.scans]))
    local = trimesh.transform_points(emap.foot, np.linalg.inv(part.placement))
    truth = world.deviation_at(local)
    # the sensor's σ at defaults: one shot at the standoff, as in V0's scans
    v0 = loop.scans[:loop.records[0].new_viewpoints]
    sensor_sigma = np.median(np.concatenate([s.sigma_mm for s in v0]))
    assert np.sqrt(np.mean((emap.distance_mm - truth) ** 2)) < sensor_sigma
    if name == "pillar":  # the proud left side stands out; the right side does not
        assert emap.distance_mm[local[:, 0] < -250].mean() > 0.3
        assert abs(emap.distance_mm[local[:, 0] > 0].mean()) < 0.05


def test_table1_carries_the_models_sigma_the_measured_spread_and_the_truth(runs):
    for name, loop in runs.items():
        first, last = loop.records[0], loop.records[-1]
        # the points' spread about the fused surface is noise at the level of a point: within
        # a factor 2 of the RMS of their own σ (how close the two are is issue 16's budget)
        point_sigma = np.sqrt(np.mean(np.concatenate([s.sigma_mm for s in loop.scans]) ** 2))
        assert 0.5 * point_sigma < last.measured_sigma_mm < 2.0 * point_sigma, name
        # the model's σ of the fused surface falls as scans are added; the spread does not
        assert last.sigma_mm < first.sigma_mm, name
        assert abs(last.measured_sigma_mm - first.measured_sigma_mm) < 0.3 * point_sigma, name
        # the truth is known for the samples: the fused surface's error, finite and small
        assert 0 < last.truth_rms_mm < last.measured_sigma_mm, name
        row = last.as_dict()
        assert {"sigma_mm", "measured_sigma_mm", "truth_rms_mm"} <= set(row)
