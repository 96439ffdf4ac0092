"""Setups: the part turned over onto a second resting pose, re-placed by hand off its plan,
registered onto M, and the two fused over the whole surface of M."""

import numpy as np
import pytest

from core import settings
from core.model.samples import load_sample, placed_in_cell
from core.evaluation.registration import SetupRegistration
from core.cli.report import setups_report
from core.feedback.setups import plan_setups, registration_error, second_poses, whole_status
from core.settings import Settings

VALUES = ["tc.resolution_px=160x128", "loop.max_iter=2", "cell.setups=2", "cell.turntable=true"]


@pytest.fixture(scope="module")
def two_setups():
    """The step block in two setups on the turntable, seed 1, and their report."""
    part, world = load_sample("step_block")
    values = settings.parse_assignments(VALUES)
    placed = placed_in_cell(part, world, Settings.of(values))
    loops = plan_setups(placed, world, Settings.of(values), seed=1)
    return loops, setups_report(loops, world)


def test_the_second_setup_rests_on_another_face_and_measures_the_first_ones_resting_face(
        two_setups):
    loops, report = two_setups
    first, second = loops
    assert len(loops) == 2 and second.part.cell["pose"] != first.part.cell["pose"]
    # the first setup's resting face (its samples not expected) is measured in the whole
    from core.feedback.setups import whole_statuses

    underside = ~first.surf.expected
    assert first.surf.weight[underside].sum() > 30_000  # the block's 240 x 160 mm base
    status = whole_statuses(loops)
    assert (status[underside] == 0).mean() > 0.95
    assert (first.unmeasured[underside] == 1).mean() > 0.98  # alone: "on the table"
    # coverage is of the whole surface of M, and all but a little of it is measured
    assert report["expected_area_mm2"] == pytest.approx(first.surf.weight.sum(), rel=1e-6)
    assert report["coverage"] >= 0.95 * report["sensor_measurable_coverage"]
    assert report["unmeasured"]["reasons"]["on_table"]["area_mm2"] == 0.0
    reasons = report["unmeasured"]["reasons"]
    assert sum(r["area_mm2"] for r in reasons.values()) == pytest.approx(
        report["unmeasured"]["area_mm2"], abs=0.01)
    assert {v["setup"] for v in report["viewpoints"]} == {1, 2}
    assert {r["setup"] for r in report["iterations"]} == {1, 2}


def test_the_second_setups_registration_recovers_its_replacement_within_its_uncertainty(
        two_setups):
    loops, report = two_setups
    second = loops[1]
    truth = second.replacement_truth
    shift = np.hypot(*truth[:2, 3])
    assert shift > 0.5  # the operator's error is there to recover (mm)
    check = registration_error(second, truth)
    assert check["rms_mm"] < 0.1 and check["within_3_sigma"] >= 0.95
    block = report["setups"][1]["registration"]
    assert block["turn_deg"] == pytest.approx(abs(check["true_turn_deg"]), abs=0.01)


def test_the_fused_map_covers_both_setups_and_its_uncertainty_holds_against_the_truth(
        two_setups):
    loops, report = two_setups
    emap = report["error_map"]
    first, second = emap["points_per_setup"]
    assert second > 0.1 * first  # the second setup adds its faces to the map
    assert 0.93 <= emap["uncertainty"]["against_truth"]["within_2u"] <= 0.99
    assert emap["rms_vs_truth_mm"] < 0.15
    # the map shows the underside: setup 2's points on the faces setup 1 rested on
    from core.planning.coverage import resting_faces
    from core.cli.report import measured_map
    from core.feedback.setups import fused_map

    map_settings = settings.build("map", loops[0].values)
    fused, counts = fused_map(loops, [measured_map(loop, map_settings)[1] for loop in loops])
    base = np.flatnonzero(resting_faces(loops[0].surf.mesh, loops[0].surf.fixture_z))
    on_base = np.isin(fused.face, base)
    assert on_base[counts[0]:].sum() > 1000  # setup 1: a few points at its bottom edges only
    assert on_base[:counts[0]].mean() < 0.01
    np.testing.assert_allclose(fused.foot[on_base, 2], 0.0, atol=0.5)  # z = 0 in its frame


def test_the_whole_status_is_measured_where_any_setup_measured_else_the_nearest_reason():
    statuses = np.array([[0, 1, 1, 2, 4], [3, 0, 1, 3, 1]], np.int8)
    assert whole_status(statuses).tolist() == [0, 0, 1, 3, 4]


def test_the_second_pose_exposes_what_the_first_left_unmeasured():
    from core.model.cell import RestingPose

    # a cube's samples: its bottom (z = 0, facing down) unmeasured, the rest measured
    points = np.array([[0.5, 0.5, 0.0], [0.5, 0.5, 1.0], [0.0, 0.5, 0.5]])
    normals = np.array([[0, 0, -1.0], [0, 0, 1.0], [-1.0, 0, 0]])
    poses = [RestingPose(np.eye(3), 0.4, True, np.array([0, 0, -1.0])),
             RestingPose(np.eye(3), 0.3, False, np.array([0, 0, 1.0])),  # on its top
             RestingPose(np.eye(3), 0.3, False, np.array([-1.0, 0, 0]))]  # on its side
    lost = np.array([True, False, False])
    # on its top the bottom faces up, on its side it stands upright: both show it, in order
    assert second_poses(poses, 0, points, normals, np.ones(3), lost) == [1, 2]
    away = [poses[0], poses[1], RestingPose(np.eye(3), 0.3, False, np.array([0, 0, -1.0]))]
    assert second_poses(away, 0, points, normals, np.ones(3), lost) == [1]  # as pose 0: none
    assert second_poses(poses, 0, points, normals, np.ones(3), np.zeros(3, bool)) == []


def test_the_registrations_sigma_along_a_normal_follows_its_covariance():
    covariance = np.diag([0.0, 0.0, 0.0, 0.01, 0.04, 0.0])  # t: 0.1 mm in x, 0.2 in y
    reg = SetupRegistration(np.eye(4), covariance, np.zeros(3), 1.0, 0.0, 100)
    sigma = reg.sigma_along(np.zeros((2, 3)), np.array([[1.0, 0, 0], [0, 1.0, 0]]))
    np.testing.assert_allclose(sigma, [0.1, 0.2])


def test_auto_adds_a_second_setup_only_past_its_share(monkeypatch):
    import core.feedback.setups as setups

    part, world = load_sample("two_tone_plate")
    values = settings.parse_assignments(["tc.resolution_px=160x128", "loop.max_iter=0",
                                         "cell.setups=auto"])
    placed = placed_in_cell(part, world, Settings.of(values))
    monkeypatch.setattr(setups, "AUTO_SHARE", 1.0)  # nothing is too much: one setup
    assert len(plan_setups(placed, world, Settings.of(values))) == 1


def _faces_seen(mesh, normals, spacing_mm=2.0):
    """Points every ``spacing_mm`` on the faces of ``mesh`` whose normal is one of
    ``normals`` (what a setup's first scans would hold of them)."""
    import trimesh

    keep = np.isin(np.round(mesh.face_normals @ np.array(normals).T).max(axis=1), 1)
    faces = mesh.submesh([np.flatnonzero(keep)], append=True)
    points, _ = trimesh.sample.sample_surface_even(faces, int(faces.area / spacing_mm ** 2),
                                                   seed=0)
    return points


@pytest.mark.parametrize("faces, unfixed", [([(0, 0, 1)], 3),
                                            ([(0, 0, 1), (1, 0, 0), (0, 1, 0)], 0)])
def test_a_setup_registration_fixes_what_its_points_see_and_leaves_the_rest_at_the_placement(
        faces, unfixed):
    # the operator put the block 2 mm off, 1.5° turned and a little tilted; seen as the
    # middle of its flat top only, its slides and spin are free (ICP would drift along them):
    # they stay at the plan's placement with the operator's σ, and the height and tilts are
    # found
    import trimesh

    from core.evaluation.registration import register_setup

    block = trimesh.creation.box((200.0, 150.0, 40.0)).apply_translation([550.0, 0.0, -20.0])
    real = trimesh.transformations.concatenate_matrices(
        trimesh.transformations.translation_matrix([2.0, -1.5, 0.3]),
        trimesh.transformations.rotation_matrix(np.radians(1.5), [0, 0, 1], [550, 0, 0]),
        trimesh.transformations.rotation_matrix(np.radians(0.2), [1, 0, 0], [550, 0, 0]))
    top = _faces_seen(block, [(0, 0, 1)])
    if len(faces) == 1:  # the middle of the top, off its edges: a plane and nothing else
        top = top[(np.abs(top[:, 0] - 550.0) < 80.0) & (np.abs(top[:, 1]) < 55.0)]
    seen = trimesh.transform_points(np.vstack([top, _faces_seen(block, faces[1:])])
                                    if len(faces) > 1 else top, real)
    fit = register_setup(seen, block, 10.0)
    assert fit.unfixed == unfixed
    height = trimesh.transform_points(seen[:len(top)], fit.transform)[:, 2]
    assert np.sqrt(np.mean(height ** 2)) < 0.01  # the height and the tilts: found
    error = trimesh.transform_points(block.vertices, fit.transform @ real) - block.vertices
    sigma = np.sqrt(np.diag(fit.covariance))  # (ω rad, t mm) about its centre
    if unfixed:  # the slides are the operator's, not a drift; their σ says so
        assert np.abs(error[:, :2]).max() < 6.0
        assert np.all(np.abs(error[:, :2].mean(axis=0)) < 3 * sigma[3:5])
        assert sigma[3:5].min() == pytest.approx(10.0 / 3, rel=0.05)
    else:  # seen from three sides, all six found
        assert np.abs(error).max() < 0.02 and sigma[3:].max() < 0.1
