"""Δ (Eqn 2.15-2.16): signed distances, thinning, registration, and the map of the pillar."""

import numpy as np
import open3d as o3d
import pytest
import trimesh

from core import settings
from core.evaluation.error_map import MapSettings, curvature_deg, error_map, inspect, thin
from core.errors import InputError
from core.cli.export import deviation_colours
from core.evaluation.registration import register
from core.model.samples import load_sample
from tests.plans import exact_v0


def test_signed_distance_matches_the_closed_form_of_a_triangle():
    tri = trimesh.Trimesh([[0, 0, 0], [10, 0, 0], [0, 10, 0]], [[0, 1, 2]], process=False)
    points = np.array([[2.0, 2.0, 0.5], [1.0, 1.0, -0.25], [12.0, 0.0, 0.0], [5.0, 5.0, 3.0]])
    d = error_map(tri, points).distance_mm
    # above and below the face; 2 mm beyond the corner (10, 0, 0) in its plane (counted as
    # outside); above the hypotenuse's midpoint
    np.testing.assert_allclose(d[:2], [0.5, -0.25], atol=1e-5)
    assert d[2] == pytest.approx(2.0, abs=1e-5)
    assert d[3] == pytest.approx(3.0, abs=1e-5)


def test_the_sign_reads_proud_as_positive_on_an_open_sheet():
    mesh = load_sample("pillar")[0].placed()
    top = mesh.face_normals[:, 2] > 0.99
    centres = mesh.triangles_center[top][:50]
    normals = mesh.face_normals[top][:50]
    d = error_map(mesh, np.vstack([centres + 0.3 * normals, centres - 0.3 * normals])).distance_mm
    np.testing.assert_allclose(d, np.r_[np.full(50, 0.3), np.full(50, -0.3)], atol=1e-4)


def test_thinning_keeps_more_points_where_the_surface_bends():
    mesh = load_sample("pillar")[0].placed()
    # denser than the finest voxel, so the voxels and not the input set the density
    points, face = trimesh.sample.sample_surface(mesh, 1_500_000, seed=0)
    kept, _ = thin(points, points, face, mesh, 1.0)  # the samples lie on M: their own feet
    faces = error_map(mesh, kept).face
    bend = curvature_deg(mesh) >= 22.5
    density = [np.isin(faces, np.flatnonzero(sel)).sum() / mesh.area_faces[sel].sum()
               for sel in (bend, ~bend)]
    assert density[0] > 2.0 * density[1]
    assert len(kept) < 0.5 * len(points)


def test_thinning_never_averages_two_faces_of_a_sharp_edge_into_a_point_off_both():
    # points exactly on a box, dense along its edges: every thinned point is still on M
    # (a voxel at an edge that mixed the two faces would put its point inside the box)
    mesh = trimesh.creation.box((100.0, 80.0, 60.0))
    points, face = trimesh.sample.sample_surface(mesh, 400_000, seed=0)
    kept, _ = thin(points, points, face, mesh, 1.0)
    assert len(kept) < 0.2 * len(points)
    assert np.abs(error_map(mesh, kept).distance_mm).max() < 1e-3  # 0.22 mm mixing the faces


def test_icp_removes_a_known_rigid_offset():
    mesh = load_sample("step_block")[0].placed()
    rng = np.random.default_rng(0)
    points, face = trimesh.sample.sample_surface(mesh, 200_000, seed=1)
    points = points + rng.normal(0, 0.03, (len(points), 1)) * mesh.face_normals[face]
    offset = trimesh.transformations.rotation_matrix(np.radians(0.1), [1, 1, 0],
                                                     points.mean(axis=0))
    offset[:3, 3] += [0.4, -0.3, 0.5]
    moved = trimesh.transform_points(points, offset)
    before = error_map(mesh, moved).distance_mm
    fit = register(moved, mesh)
    after = error_map(mesh, fit.apply(moved)).distance_mm
    assert np.sqrt(np.mean(before ** 2)) > 0.3
    assert np.sqrt(np.mean(after ** 2)) < 0.05  # back to the 0.03 mm noise
    np.testing.assert_allclose(fit.transform @ offset, np.eye(4), atol=2e-3)
    robot = register(moved, mesh, icp=False)
    assert robot.method == "robot frame only" and np.allclose(robot.transform, np.eye(4))


def test_the_same_points_give_the_same_fit_to_the_last_bit():
    # Open3D's ICP on two threads sums in the order they finish; a plan depends on its
    # inputs alone, so the fit runs on one (and leaves Open3D's thread count as it was)
    mesh = trimesh.creation.icosphere(4, 100.0)
    rng = np.random.default_rng(0)
    points = mesh.sample(100_000, seed=1) + rng.normal(0, 0.05, (100_000, 3)) + [0.3, -0.2, 0.1]
    threads = o3d.utility.get_max_threads()
    fits = [register(points, mesh, voxel_mm=1.0).transform for _ in range(4)]
    assert all(np.array_equal(fits[0], fit) for fit in fits[1:])
    assert o3d.utility.get_max_threads() == threads


def test_summary_worst_and_go_no_go_colours():
    mesh = trimesh.Trimesh([[0, 0, 0], [500, 0, 0], [0, 500, 0]], [[0, 1, 2]], process=False)
    xy = np.random.default_rng(2).uniform(0, 200, (5000, 2))
    z = np.where(xy[:, 0] < 100, 0.05, 0.5)
    emap = error_map(mesh, np.column_stack([xy, z]), tolerance_mm=0.2)
    summary = emap.summary()
    assert summary["within_tolerance"] == pytest.approx(np.mean(xy[:, 0] < 100), abs=1e-9)
    assert summary["max_mm"] == pytest.approx(0.5, abs=1e-5)
    worst = emap.worst(count=3, separation_mm=30.0)
    assert len(worst) == 3 and all(w["deviation_mm"] == pytest.approx(0.5, abs=1e-4)
                                   for w in worst)
    spots = np.array([w["position_mm"] for w in worst])
    assert min(np.linalg.norm(spots[0] - spots[1:], axis=1)) >= 30.0
    hist = emap.histogram(bins=6)  # ±0.6 mm in 0.2 mm bins
    assert sum(hist["counts"]) == 5000 and hist["counts"][3] == int((xy[:, 0] < 100).sum())
    colours = deviation_colours([0.0, 0.3, -0.3], 0.2, go_no_go=True)
    assert colours.tolist() == [[44, 160, 44], [214, 39, 40], [31, 119, 180]]
    scale = deviation_colours([-0.4, 0.0, 0.4], 0.2)
    assert scale[0, 2] > scale[0, 0] and scale[2, 0] > scale[2, 2]  # blue sunk, red proud


def test_nothing_measured_says_so():
    mesh = load_sample("step_block")[0].placed()
    with pytest.raises(InputError, match="nothing was measured"):
        inspect(mesh, np.zeros((0, 3)))
    with pytest.raises(InputError, match="map.outlier_mm"):
        MapSettings(outlier_mm=0.1)


@pytest.fixture(scope="module")
def pillar_v0_map():
    """V0's scans of the pillar with an exact robot, and their error map."""
    part, world, loop = exact_v0("pillar", "640x512", seed=3)
    _, emap, outliers = inspect(loop.surf.mesh, np.concatenate([s.points for s in loop.scans]))
    local = trimesh.transform_points(emap.foot, np.linalg.inv(part.placement))
    return loop, emap, world.deviation_at(local), local


def test_the_pillar_proud_left_side_is_found(pillar_v0_map):
    _, emap, truth, local = pillar_v0_map
    left, right = local[:, 0] < -250, local[:, 0] > 0
    assert emap.distance_mm[left].mean() == pytest.approx(0.4, abs=0.05)
    assert abs(emap.distance_mm[right].mean()) < 0.03


def test_the_map_matches_the_true_deviation_within_the_sensor_sigma(pillar_v0_map):
    loop, emap, truth, _ = pillar_v0_map
    rms_vs_truth = np.sqrt(np.mean((emap.distance_mm - truth) ** 2))
    sensor_sigma = np.median(np.concatenate([s.sigma_mm for s in loop.scans]))
    assert rms_vs_truth < sensor_sigma


def test_best_fit_icp_is_dragged_by_the_ramp_and_a_datum_box_is_not(pillar_v0_map):
    """The pillar's proud side is a ramp along its length: a best fit over the whole part
    tilts and slides to absorb some of it, as any best fit absorbs form error that looks like
    a rigid motion. Aligned on a datum box over its true right half, ICP leaves it alone and
    still removes a rigid offset of the cloud."""
    loop, _, _, _ = pillar_v0_map
    part, world = load_sample("pillar")
    cloud = np.concatenate([s.points for s in loop.scans])
    offset = trimesh.transformations.rotation_matrix(np.radians(0.1), [1, 1, 0],
                                                     cloud.mean(axis=0))
    offset[:3, 3] += [0.3, -0.4, 0.3]
    moved = trimesh.transform_points(cloud, offset)
    sigma = np.median(np.concatenate([s.sigma_mm for s in loop.scans]))

    def vs_truth(values):
        reg, emap, _ = inspect(loop.surf.mesh, moved, settings.build("map", values),
                               placement=part.placement)
        local = trimesh.transform_points(emap.foot, np.linalg.inv(part.placement))
        truth = world.deviation_at(local)
        left = local[:, 0] < -250
        return reg, np.sqrt(np.mean((emap.distance_mm - truth) ** 2)), emap.distance_mm[left]

    _, best_fit, _ = vs_truth({"map.registration": "icp"})
    reg, datum, left = vs_truth({"map.registration": "icp",
                                 "map.datum_mm": (0.0, -150.0, -50.0, 300.0, 150.0, 150.0)})
    assert reg.method.startswith("ICP on the datum box")
    assert datum < sigma < best_fit
    assert left.mean() == pytest.approx(0.4, abs=0.05)


def test_a_datum_box_off_the_part_says_so():
    mesh = load_sample("step_block")[0].placed()
    points = trimesh.sample.sample_surface(mesh, 20_000, seed=1)[0]
    with pytest.raises(InputError, match="map.datum_mm"):
        inspect(mesh, points, MapSettings(registration="icp",
                                          datum_mm=(5000, 0, 0, 6000, 10, 10)))
    with pytest.raises(InputError, match="min below its max"):
        MapSettings(datum_mm=(10, 0, 0, 0, 10, 10))


def test_the_map_combines_overlapping_points_by_their_sigma_as_lambda_does():
    plate = trimesh.creation.box((100.0, 100.0, 10.0))
    rng = np.random.default_rng(2)
    good = np.column_stack([rng.uniform(-45, 45, (40_000, 2)), np.full(40_000, 5.0)])
    bad = np.column_stack([rng.uniform(-45, 45, (40_000, 2)), np.full(40_000, 5.3)])
    cloud = np.vstack([good, bad])  # a good scan on the top and a poor one 0.3 mm proud
    sigma = np.r_[np.full(40_000, 0.02), np.full(40_000, 0.3)]
    _, plain, _ = inspect(plate, cloud)
    _, weighted, _ = inspect(plate, cloud, sigma=sigma)
    assert plain.sigma_mm is None and 0.1 < plain.distance_mm.mean() < 0.2
    assert abs(weighted.distance_mm.mean()) < 0.01  # the poor scan barely moves the map
    # each thinned point's σ: its voxel's points combined, below the best of them where
    # several good points meet; only a few voxels hold poor points alone
    assert len(weighted.sigma_mm) == len(weighted.points)
    assert np.median(weighted.sigma_mm) < 0.02 and weighted.sigma_mm.max() <= 0.3
    assert np.mean(weighted.sigma_mm > 0.05) < 0.02
