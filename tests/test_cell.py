"""The robot cell: resting poses on the table, the placement they give, and auto-placement."""

import numpy as np
import pytest
import trimesh

from core import settings
from core.model.cell import CellSettings, place, stable_poses
from core.errors import InputError
from core.model.part import load_part
from core.model.samples import load_sample, resolve_part, sample_names
from core.settings import Settings


def plate(transform=None):
    """A 200 x 100 x 10 mm plate as a loaded part, optionally exported turned."""
    mesh = trimesh.creation.box(extents=(200.0, 100.0, 10.0))
    if transform is not None:
        mesh.apply_transform(transform)
    return load_part(mesh.export(file_type="stl"), file_type="stl", name="plate")


def test_a_flat_plate_keeps_its_own_orientation_centred_on_the_work_point():
    part = place(plate(), CellSettings())
    placed = part.placed()
    np.testing.assert_allclose(placed.bounds[0, 2], -500.0, atol=1e-9)  # on the table
    np.testing.assert_allclose(placed.bounds.mean(axis=0)[:2], [550.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(part.placement[:3, :3], np.eye(3), atol=1e-12)
    assert part.cell["file_orientation"] and part.cell["how"].startswith("the file's own")


def test_a_plate_exported_on_its_edge_is_laid_flat_on_its_most_stable_pose():
    edge = plate(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    poses = stable_poses(edge.mesh)
    probabilities = [p.probability for p in poses]
    assert probabilities == sorted(probabilities, reverse=True) and sum(probabilities) <= 1 + 1e-9
    part = place(edge, CellSettings())
    np.testing.assert_allclose(part.placed().extents, [200.0, 100.0, 10.0], atol=1e-6)
    assert part.cell["pose"] == 0 and not part.cell["file_orientation"]
    # the down direction of pose 0 is the plate's thin axis, which the export turned to y
    assert abs(abs(poses[0].down[1]) - 1.0) < 1e-6


def test_turn_and_offset_move_the_part_on_the_table():
    part = place(plate(), CellSettings(turn_deg=90.0, offset_mm=(-50.0, 100.0),
                                       table_z_mm=-420.0))
    placed = part.placed()
    np.testing.assert_allclose(placed.extents, [100.0, 200.0, 10.0], atol=1e-9)
    np.testing.assert_allclose(placed.bounds.mean(axis=0), [500.0, 100.0, -415.0], atol=1e-9)


@pytest.mark.parametrize("changes, message", [
    ({"offset_mm": (700.0, 0.0)}, "does not fit on the"),
    ({"work_point_mm": (150.0, 0.0), "table_mm": (2000.0, 2000.0)}, "keep-out radius"),
    ({"pose": 7}, "resting pose"),
])
def test_a_placement_off_the_table_or_inside_the_arm_is_refused_with_what_to_do(changes,
                                                                               message):
    with pytest.raises(InputError, match=message):
        place(plate(), CellSettings(**changes))


def test_cell_settings_work_from_the_command_line_syntax():
    values = settings.parse_assignments(["cell.turn_deg=30", "cell.offset_mm=10x-20",
                                         "cell.pose=0"])
    part, _ = resolve_part("step_block", chosen=Settings.of(values))
    assert part.cell["turn_deg"] == 30.0 and part.cell["offset_mm"] == [10.0, -20.0]
    with pytest.raises(InputError, match="cell.pose"):
        settings.build("cell", settings.parse_assignments(["cell.pose=-3"]))


def test_every_sample_lands_where_its_world_file_places_it():
    for name in sample_names():
        loaded, world = load_sample(name)
        placed, _ = resolve_part(name)
        np.testing.assert_allclose(placed.placement, world.placement, atol=1e-9)


@pytest.mark.parametrize("name", sample_names())
def test_auto_placement_puts_every_sample_on_the_table_in_reach(name):
    from core.planning.placement import auto_place

    part, _ = load_sample(name)
    ranked = auto_place(part)
    best = ranked[0]
    chosen = place(part, settings.build("cell", best.values()))  # raises if off the table
    low, high = chosen.placed().bounds
    assert abs(low[2] - CellSettings().table_z_mm) < 1e-6
    # the arm reaches views measuring most of what any candidate view could (the far side of
    # a block 550 mm out is past the PUMA 560's reach at a 600 mm standoff)
    assert best.reachable >= 4 and best.coverage > 0.8 * best.sensor_coverage, best
    # best to 0.01; a pose the part hardly rests in must earn 0.05 more
    assert all(best.coverage >= s.coverage - 0.01 for s in ranked if s.probability >= 0.05)


def bare_sheet(curved: bool):
    """A sheet-metal part exported as a bare surface (no thickness), 200 mm long, as a loaded
    part: flat (100 mm wide), or a quarter of a 150 mm cylinder, convex side up."""
    across = np.radians(np.linspace(-45, 45, 31)) if curved else np.linspace(-50, 50, 31)
    a, x = np.meshgrid(across, np.linspace(0.0, 200.0, 21))
    vertices = (np.c_[x.ravel(), 150 * np.sin(a).ravel(), 150 * np.cos(a).ravel()] if curved
                else np.c_[x.ravel(), a.ravel(), np.zeros(a.size)])
    i, j = np.meshgrid(np.arange(20), np.arange(30), indexing="ij")
    corner = (i * 31 + j).ravel()
    faces = np.r_[np.c_[corner, corner + 31, corner + 32], np.c_[corner, corner + 32, corner + 1]]
    return load_part(trimesh.Trimesh(vertices, faces).export(file_type="stl"), file_type="stl",
                     name="sheet")


@pytest.mark.timeout(120)  # before, trimesh's pose search on a NaN centre of mass never ended
@pytest.mark.parametrize("curved", [False, True])
def test_a_sheet_with_no_thickness_rests_on_the_table_and_is_measured(curved):
    from core.feedback.loop import FeedbackLoop

    sheet = bare_sheet(curved)
    poses = stable_poses(sheet.mesh)
    probabilities = [p.probability for p in poses]
    assert np.isfinite(probabilities).all() and sum(probabilities) == pytest.approx(1.0)
    if not curved:  # a flat sheet lies on either side, even odds; the file's own side up first
        assert probabilities == [0.5, 0.5] and poses[0].file_orientation
        np.testing.assert_allclose([p.down for p in poses], [[0, 0, -1], [0, 0, 1]], atol=1e-12)
    part = place(sheet, CellSettings())
    assert part.cell["file_orientation"]  # the file's z-up: front up, convex side up
    np.testing.assert_allclose(part.placed().bounds[0, 2], -500.0, atol=1e-9)  # on the table
    loop = FeedbackLoop(part, None, Settings.of(settings.parse_assignments(
        ["tc.resolution_px=160x128", "loop.max_iter=0"])))
    loop.run()
    assert loop.records[0].coverage > 0.9  # V0 measures the sheet's front from above


def test_a_shell_with_no_stable_pose_rests_on_its_file_orientation_or_its_largest_flat(
        monkeypatch):
    """An industrial open shell (one side of a sheet part) for which trimesh's pose search
    returns no pose (its probabilities are NaN: "invalid value encountered in sqrt"): here a
    hat-section shell, turned 30° in its file, with the search answering as it did there."""
    section = trimesh.creation.box(extents=(300.0, 80.0, 40.0))
    section.update_faces(section.face_normals[:, 2] > -0.5)  # no bottom: an open hat
    section.remove_unreferenced_vertices()
    section.apply_transform(trimesh.transformations.rotation_matrix(np.radians(30), [1, 0, 0]))
    shell = load_part(section.export(file_type="stl"), file_type="stl", name="hat-shell")
    assert not shell.repair.watertight
    monkeypatch.setattr(trimesh.poses, "compute_stable_poses",
                        lambda mesh, *a, **k: (np.zeros((0, 4, 4)), np.zeros(0)))
    from core.model.cell import stable_poses_cached

    stable_poses_cached.cache_clear()
    try:
        poses = stable_poses(shell.mesh)
        assert [p.basis for p in poses] == ["file", "largest flat"]
        assert np.isnan([p.probability for p in poses]).all()
        part = place(shell, CellSettings())
        assert part.cell["pose"] == 0 and "no stable resting pose" in part.cell["how"]
        np.testing.assert_allclose(part.placement[:3, :3], np.eye(3), atol=1e-12)
        flat = place(shell, CellSettings(pose=1))  # on the hat's top, the hull's largest facet
        assert "largest flat facet" in flat.cell["how"]
        assert flat.placed().extents[2] == pytest.approx(40.0)  # the hat's height, upright
        np.testing.assert_allclose(flat.placed().bounds[0, 2], -500.0, atol=1e-9)
    finally:
        stable_poses_cached.cache_clear()


@pytest.mark.timeout(60)  # before, the search never ended
def test_a_centre_of_mass_outside_the_hull_is_never_handed_to_trimeshs_sampler(monkeypatch):
    """trimesh samples centres until one falls inside the hull: given one outside it waits
    forever. The area centroid of the shell (inside) is used then."""
    from core.model.cell import trimesh_poses

    cap = trimesh.creation.icosphere(2, 50.0)
    cap.update_faces(cap.face_normals[:, 2] > 0.3)  # an open cap, 8-50 mm high
    cap.remove_unreferenced_vertices()
    monkeypatch.setattr(trimesh.Trimesh, "center_mass",  # an open shell's volume: far above it
                        property(lambda self: np.array([0.0, 0.0, 500.0])))
    transforms, probabilities = trimesh_poses(cap)
    assert len(probabilities) and np.isfinite(probabilities).all()
    assert probabilities.sum() == pytest.approx(1.0)


@pytest.mark.timeout(120)  # before, trimesh's search took minutes on this sphere
def test_a_finely_tessellated_round_part_gets_its_resting_poses_from_a_thinned_hull():
    from core.model.cell import MAX_RESTING_FACES, stable_faces, thinned_for_poses

    sphere = trimesh.creation.icosphere(6, 80.0)  # 81,920 faces, every one a resting face
    assert stable_faces(sphere.convex_hull, sphere.center_mass) == len(sphere.faces)
    thin = thinned_for_poses(sphere.convex_hull, sphere.center_mass)
    assert len(thin.faces) <= 2 * MAX_RESTING_FACES
    # the thinned hull lies within a grid cell of the sphere
    assert np.abs(np.linalg.norm(thin.vertices, axis=1) - 80.0).max() < 1e-9
    poses = stable_poses(sphere)
    assert len(poses) == 8 and all(0 < p.probability < 0.02 for p in poses)
    # a part of the benchmarks keeps its own hull, and so its poses
    pillar = load_sample("pillar")[0].mesh
    assert thinned_for_poses(pillar.convex_hull, pillar.center_mass) is None


def test_a_part_with_nothing_to_measure_off_the_table_is_placed_without_a_traceback():
    from core.planning.placement import auto_place
    from core.planning.setcover import farthest_points

    assert farthest_points(np.zeros((0, 3)), 10).shape == (0,)
    triangle = trimesh.Trimesh([[0, 0, 0], [100, 0, 0], [0, 100, 0]], [[0, 1, 2]])
    part = load_part(triangle.export(file_type="stl"), file_type="stl", name="triangle")
    ranked = auto_place(part)  # (one of its sides rests on the table: nothing to aim at)
    assert ranked and all(0.0 <= s.coverage <= 1.0 for s in ranked)


@pytest.mark.parametrize("extents, changes, says", [
    ((680.0, 860.0, 50.0), {}, "turned to cell.turn_deg = 90 it fits"),
    ((160.0, 160.0, 50.0), {"offset_mm": (500.0, 0.0)}, "cell.offset_mm = 0x0) and it fits"),
    ((1200.0, 900.0, 50.0), {}, "enlarge the table (cell.table_mm) to at least 1200 x 900"),
])
def test_a_part_off_the_table_is_told_the_turn_offset_or_table_that_would_fit(extents, changes,
                                                                             says):
    part = load_part(trimesh.creation.box(extents=extents).export(file_type="stl"),
                     file_type="stl", name="slab")
    with pytest.raises(InputError, match="does not fit on the") as refused:
        place(part, CellSettings(**changes))
    assert says in str(refused.value)
    if "turn_deg" in says:  # and so it does
        place(part, CellSettings(turn_deg=90.0, **changes))


@pytest.mark.parametrize("turntable", [False, True])
def test_a_part_inside_the_arms_keep_out_is_told_the_work_point_that_clears_it(turntable):
    import re

    cell = CellSettings(work_point_mm=(150.0, 0.0), table_mm=(2000.0, 2000.0),
                        turntable=turntable)
    with pytest.raises(InputError, match="keep-out radius") as refused:
        place(plate(), cell)
    x = float(re.search(r"cell\.work_point_mm = ([\d.]+)x0", str(refused.value))[1])
    moved = place(plate(), CellSettings(work_point_mm=(x, 0.0), table_mm=(2000.0, 2000.0),
                                        turntable=turntable))  # there it fits
    with pytest.raises(InputError, match="keep-out radius"):  # and not a few mm short of it
        place(plate(), CellSettings(work_point_mm=(x - 3.0, 0.0), table_mm=(2000.0, 2000.0),
                                    turntable=turntable))
    assert moved.cell["work_point_mm"] == [x, 0.0]


def test_with_two_setups_auto_placement_ranks_by_what_the_pair_measures_of_the_whole_part():
    from core.planning.placement import PAIRED, auto_place

    part, world = load_sample("step_block")
    values = settings.parse_assignments(["tc.resolution_px=320x256", "cell.setups=2"])
    ranked = auto_place(part, Settings.of(values))
    paired = ranked[:PAIRED]
    assert all(s.second_pose is not None and s.second_pose != s.pose for s in paired)
    wholes = [round(s.whole_coverage, 2) for s in paired]
    assert wholes == sorted(wholes, reverse=True)
    # a second setup shows the block's base, which no placement of one setup can
    alone = auto_place(part, Settings.of(settings.parse_assignments(["tc.resolution_px=320x256"])))
    base = 240.0 * 160.0 / part.area_mm2  # the base's share of the whole surface
    assert paired[0].whole_coverage > alone[0].coverage * (1 - base) + 0.5 * base
    assert "predicted_whole_coverage" in paired[0].as_dict()
