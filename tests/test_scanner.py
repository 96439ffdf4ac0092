"""Γ (Eqn 2.12): the simulated sensor against closed forms and independent ray tests."""

import numpy as np
import open3d as o3d
import pytest
import trimesh

from core.model import sensor as instrument
from core.model.constraints import TaskConstraints
from core.errors import InputError
from core.model.fringe import decode_phase, shifts
from core.model.part import load_part
from core.model.samples import load_sample
from core.scanner import (BACKGROUND, GLARE, SHADOW, VALID, frame_sums, gaussian_sums,
                          pixel_verdicts, build_world_scene, measure)
from core.model.sensor import SensorConfig, build_sensor
from core.model.viewpoint import looking_at, sensor_frame
from core.model.world import WorldSettings, world_from_spec

EXACT = WorldSettings(pose_error_mm=0.0, pose_error_deg=0.0)  # the instrument alone
TC = TaskConstraints(resolution_px=(640, 512))
DEVICE = build_sensor(TC)
LIGHT = {"ka": 0.1, "kd": 0.8, "ks": 0.02, "n": 5.0, "albedo": 0.85}


def plate_scene(material=LIGHT, settings=EXACT):
    """A matte plate 900 x 800 mm, its top at z = 0, larger than any field at the standoff."""
    box = trimesh.creation.box((900.0, 800.0, 10.0)).apply_translation([0, 0, -5.0])
    part = load_part(box.export(file_type="stl"), file_type="stl", name="plate")
    return build_world_scene(part, world_from_spec({"materials": [{"material": material}]}),
                             settings)


def down_at(distance, target=(0.0, 0.0, 0.0), shots=1):
    return looking_at(target, [0, 0, -1], distance, shots=shots)


def central(scan, tc=TC, half=40):
    """Heights (z, mm) of the valid points in a (2·half)² pixel window at the image centre."""
    w, h = tc.resolution_px
    row, col = np.divmod(scan.pixels, w)
    inside = (np.abs(row - h / 2) < half) & (np.abs(col - w / 2) < half)
    return scan.points[inside, 2], scan.sigma_mm[inside]


def predicted_sigma(distance, material=LIGHT, tc=TC, sensor=SensorConfig(), shots=1):
    """σ_z at the image centre from σ_φ = √2·σ_I/(√(M·N)·B), through the triangulation.

    Computed from the instrument's geometry alone: the plate's irradiance at the centre pixel
    (Lambert, 1/d²), its fringe modulation after the pixel aperture and the defocus blur,
    and the change of triangulated depth per projector column there.
    """
    cam, proj = instrument.camera(tc), instrument.projector(tc, sensor)
    pose = sensor_frame(down_at(distance))
    point = np.array([[0.0, 0.0, 0.0]])
    centre = pose[:3, :3] @ proj.centre + pose[:3, 3]
    to_proj = (centre - point) / np.linalg.norm(centre - point)
    d_proj = np.linalg.norm(centre - point)
    reference = np.hypot(sensor.baseline_mm, tc.standoff_mm)
    white = (sensor.projector_dn * material["kd"] * material["albedo"] * to_proj[0, 2]
             * (reference / d_proj) ** 2)
    ambient = WorldSettings().ambient_dn * material["ka"] * material["albedo"]
    # fringe frequency on the camera: projector columns per camera pixel at the centre
    x0 = instrument.project(point, pose, proj)[0][0]
    x1 = instrument.project(point + [[distance / cam.fx, 0, 0]], pose, proj)[0][0]
    nu = sensor.fringe_counts[-1] / proj.width * abs(x1 - x0)
    b = white / 2 * instrument.modulation_transfer(nu, instrument.defocus_blur_px(distance, tc))
    sigma_phase = instrument.phase_sigma(b, instrument.intensity_sigma_dn(
        ambient + white / 2, sensor), sensor.phase_steps, shots)
    sigma_column = sigma_phase * proj.width / (2 * np.pi * sensor.fringe_counts[-1])
    ray = np.array([[0.0, 0.0, -1.0]])
    s = [instrument.triangulate(pose[:3, 3], ray, np.array([x0 + dx]), pose, proj)[0]
         for dx in (-0.5, 0.5)]
    return float(abs(s[1] - s[0]) * sigma_column)


def test_flat_plate_at_the_standoff_is_unbiased_with_the_predicted_noise():
    ws = plate_scene()
    scan = measure(ws, down_at(600.0), DEVICE, rng=0)
    assert scan.counts()["valid"] > 0.95 * 640 * 512
    assert abs(scan.points[:, 2].mean()) < 0.01  # the plate's top is z = 0
    heights, sigma = central(scan)
    expected = predicted_sigma(600.0)
    assert 0.75 * expected < heights.std() < 1.25 * expected
    # the sensor's own per-point estimate agrees with the closed form too
    assert np.median(sigma) == pytest.approx(expected, rel=0.25)


def test_sigma_falls_as_inverse_sqrt_of_shots():
    ws = plate_scene()
    spread = [central(measure(ws, down_at(600.0, shots=m), DEVICE, rng=m))[0].std()
              for m in (1, 4, 16)]
    assert spread[0] / spread[1] == pytest.approx(2.0, rel=0.15)
    assert spread[0] / spread[2] == pytest.approx(4.0, rel=0.15)


def test_closer_is_better_and_outside_the_focus_limits_points_are_lost():
    ws = plate_scene()
    near, far = TC.focus_limits_mm  # 517 and 714 mm
    at_standoff = central(measure(ws, down_at(600.0), DEVICE, rng=1))[0].std()
    closer = central(measure(ws, down_at(near + 15), DEVICE, rng=2))[0].std()
    assert closer < 0.9 * at_standoff
    for distance in (near - 30, far + 40):
        counts = measure(ws, down_at(distance), DEVICE, rng=3).counts()
        assert counts["out_of_focus"] > 0.9 * (640 * 512 - counts["background"])


def test_dark_paint_is_noisier_than_light_paint_at_the_same_pose():
    part, world = load_sample("two_tone_plate")
    ws = build_world_scene(part, world, EXACT)
    top = part.placed().bounds[1, 2]
    scan = measure(ws, down_at(600.0, (550.0, 0.0, top)), DEVICE, rng=4)
    x = scan.points[:, 0] - 550.0
    dark, light = scan.points[x < -20, 2] - top, scan.points[x > 20, 2] - top
    robust = [np.median(np.abs(h - np.median(h))) for h in (dark, light)]  # outliers aside
    assert robust[0] > 3 * robust[1]
    assert np.median(scan.sigma_mm[x < -20]) > 3 * np.median(scan.sigma_mm[x > 20])


def test_unwrapping_fails_into_wrong_fringe_orders_at_low_modulation():
    part, world = load_sample("two_tone_plate")
    ws = build_world_scene(part, world, EXACT)
    top = part.placed().bounds[1, 2]
    dim = SensorConfig(exposure=0.6)
    scan = measure(ws, down_at(600.0, (550.0, 0.0, top)), build_sensor(TC, dim), rng=5)
    x = scan.points[:, 0] - 550.0
    # a wrong order moves a point by a whole fringe's depth: millimetres, not tenths
    outlier = np.abs(scan.points[:, 2] - top) > 2.0
    assert outlier[x < -20].sum() > 5 and outlier[x > 20].sum() == 0


def test_shadows_on_the_step_block_are_where_the_projector_is_occluded():
    part, world = load_sample("step_block")
    ws = build_world_scene(part, world, EXACT)
    bounds = part.placed().bounds
    view = down_at(600.0, (bounds[:, 0].mean(), bounds[:, 1].mean(), bounds[1, 2]))
    tc = TaskConstraints()
    scan = measure(ws, view, build_sensor(tc), rng=6)
    # independently: from the projector, is each surface point the first thing hit?
    cam, proj = instrument.camera(tc), instrument.projector(tc, SensorConfig())
    pose = scan.true_pose
    rays = instrument.pixel_rays(cam) @ pose[:3, :3].T
    hit = ws.scene.cast_rays(o3d.core.Tensor(np.hstack(
        [np.broadcast_to(pose[:3, 3], rays.shape), rays]).astype(np.float32)))
    t = hit["t_hit"].numpy()
    seen = np.isfinite(t)
    points = pose[:3, 3] + t[seen, None] * rays[seen]
    source = pose[:3, :3] @ proj.centre + pose[:3, 3]
    towards = points - source
    distance = np.linalg.norm(towards, axis=1)
    first = ws.scene.cast_rays(o3d.core.Tensor(np.hstack(
        [np.broadcast_to(source, points.shape), towards / distance[:, None]]).astype(
            np.float32)))
    # occluded by another surface, or a face turned away from the projector (attached shadow)
    facing = np.einsum("ij,ij->i", hit["primitive_normals"].numpy()[seen], towards) > 0
    occluded = (first["t_hit"].numpy() < distance - 0.5) | facing
    shadow = scan.causes.ravel()[seen] == SHADOW
    assert occluded.sum() > 5_000  # the walls and the pocket do cast shadows here
    assert (shadow == occluded).mean() > 0.98
    # and nowhere else, but where light arrives so obliquely (beyond θ1) it is all but gone
    incidence = -np.einsum("ij,ij->i", hit["primitive_normals"].numpy()[seen],
                           towards / distance[:, None])
    oblique = incidence < np.cos(np.radians(tc.theta1_deg))
    assert (shadow & ~occluded & ~oblique).sum() < 0.02 * shadow.sum()


def _mirror_point(centre, radius, camera, projector):
    """The point of a sphere whose normal bisects the directions to camera and projector."""
    normal = np.array([0.0, 0.0, 1.0])
    for _ in range(50):
        p = centre + radius * normal
        bisector = ((camera - p) / np.linalg.norm(camera - p)
                    + (projector - p) / np.linalg.norm(projector - p))
        normal = bisector / np.linalg.norm(bisector)
    return centre + radius * normal


def test_glare_on_the_dome_sits_at_the_mirror_point_and_needs_specular_light():
    part, world = load_sample("glossy_dome")
    ws = build_world_scene(part, world, EXACT)
    top = part.placed().bounds[1]
    tc = TaskConstraints()
    view = down_at(600.0, (550.0, 0.0, top[2]))
    scan = measure(ws, view, build_sensor(tc), rng=7)
    glare = np.argwhere(scan.causes == GLARE)
    assert len(glare) > 200
    # the dome: a sphere of radius (120² + 30²)/(2·30) = 255 mm, its top at the part's top
    radius = (120.0 ** 2 + 30.0 ** 2) / 60.0
    centre = np.array([550.0, 0.0, top[2] - radius])
    pose = scan.true_pose
    proj = instrument.projector(tc, SensorConfig())
    mirror = _mirror_point(centre, radius, pose[:3, 3], pose[:3, :3] @ proj.centre + pose[:3, 3])
    u, v, _ = instrument.project(mirror[None], pose, instrument.camera(tc))
    row, col = glare.mean(axis=0)
    assert np.hypot(col - u[0], row - v[0]) < 10.0  # pixels: 2.5 mm on the dome
    matte = world_from_spec({"materials": [{"material": {
        "ka": 0.1, "kd": 0.15, "ks": 0.0, "n": 300.0, "albedo": 0.9}}]})
    matte_scan = measure(build_world_scene(part, matte, EXACT), view, build_sensor(tc),
                         rng=7)
    assert matte_scan.counts()["glare"] == 0


def _height_over_cad(part, points):
    """Signed distance (mm) of base-frame points from the placed CAD surface, + outward."""
    placed = part.placed()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(placed.vertices.astype(np.float32)),
                        o3d.core.Tensor(placed.faces.astype(np.uint32)))
    closest = scene.compute_closest_points(o3d.core.Tensor(points.astype(np.float32)))
    normal = placed.face_normals[closest["primitive_ids"].numpy()]
    return np.einsum("ij,ij->i", points - closest["points"].numpy(), normal)


def test_the_pillar_proud_left_side_is_measured_within_3_sigma():
    part, world = load_sample("pillar")
    ws = build_world_scene(part, world, EXACT)
    # the pillar lies along the robot's y (part x -> base y); its left end is at base y < 0
    left_end = trimesh.transform_points([[-230.0, 0.0, 0.0]], part.placement)[0]
    top = part.placed().bounds[1, 2]
    scan = measure(ws, down_at(600.0, (left_end[0], left_end[1], top)),
                   build_sensor(TaskConstraints()), rng=8)
    local = trimesh.transform_points(scan.points, np.linalg.inv(part.placement))
    truth = world.deviation_at(local)
    height = _height_over_cad(part, scan.points)
    proud = truth > 0.35
    assert proud.sum() > 10_000
    error = height[proud] - truth[proud]
    assert abs(np.median(error)) < 3 * np.median(scan.sigma_mm[proud]) / np.sqrt(proud.sum()) + 0.01
    assert np.mean(np.abs(error) < 3 * scan.sigma_mm[proud]) > 0.97
    assert np.median(height[proud]) > 0.3  # the proud side stands out of the noise


def test_the_sensor_names_the_cause_of_most_lost_pixels():
    part, world = load_sample("step_block")
    ws = build_world_scene(part, world, EXACT)
    bounds = part.placed().bounds
    scan = measure(ws, down_at(600.0, (bounds[:, 0].mean(), 0.0, bounds[1, 2])),
                   build_sensor(TaskConstraints()), rng=9)
    truth, verdict = scan.true_causes, scan.causes
    lost = (truth != VALID) & (truth != BACKGROUND)
    assert (verdict[lost] != VALID).mean() > 0.9  # lost where the physics loses it
    for cause in (SHADOW, GLARE):
        assert (verdict[truth == cause] == cause).mean() > 0.95
    assert (verdict == truth).mean() > 0.98


def test_pixels_that_see_nothing_read_as_background():
    zero = np.zeros(100_000, np.float32)
    sensor = SensorConfig()
    rng = np.random.default_rng(10)
    sums = frame_sums(zero, [zero] * 4, [zero] * 4, sensor, 1, rng)
    black, white = (np.rint(np.clip(rng.normal(0, 1.04, zero.shape), 0, 255)) for _ in "bw")
    _, b = decode_phase(sums["sin"][-1], sums["cos"][-1], sensor.phase_steps)
    level = sums["level"] / (4 * sensor.phase_steps)
    verdict = pixel_verdicts(b, np.zeros_like(b), white - black, level, sums["saturated"], sensor)
    assert (verdict == BACKGROUND).mean() > 0.999


def test_gaussian_sums_match_frame_by_frame_exposure():
    n = 200_000
    rng = np.random.default_rng(11)
    phase = rng.uniform(0, 2 * np.pi, n).astype(np.float32)
    offset = np.full(n, 100.0, np.float32)
    b = np.full(n, 40.0, np.float32)
    sensor = SensorConfig()
    for shots in (1, 4):
        errors = []
        for expose in (frame_sums, gaussian_sums):
            sums = expose(offset, [b], [phase], sensor, shots, rng)
            decoded, _ = decode_phase(sums["sin"][0], sums["cos"][0], 4, shots)
            errors.append(np.angle(np.exp(1j * (decoded - phase))).std())
        closed_form = instrument.phase_sigma(40.0, instrument.intensity_sigma_dn(100.0, sensor),
                                             4, shots)
        assert errors[0] == pytest.approx(closed_form, rel=0.03)
        assert errors[1] == pytest.approx(errors[0], rel=0.03)


def test_phase_shifts_decode_exactly_without_noise():
    d = shifts(5)
    phase = np.linspace(0, 2 * np.pi, 7, endpoint=False)
    images = 80 + 30 * np.cos(phase[:, None] + d[None])
    got, b = decode_phase(images @ np.sin(d), images @ np.cos(d), 5)
    np.testing.assert_allclose(np.angle(np.exp(1j * (got - phase))), 0.0, atol=1e-12)
    np.testing.assert_allclose(b, 30.0)


def test_bad_views_raise_the_clear_error():
    ws = plate_scene()
    with pytest.raises(InputError, match="sees nothing"):
        measure(ws, looking_at([0, 0, 2600.0], [0, 0, 1], 600.0), DEVICE)  # above it, looking up
    with pytest.raises(InputError, match="inside the part"):
        measure(ws, looking_at([0, 0, -8.0], [0, 0, -1], 1.0), DEVICE)
    with pytest.raises(InputError, match="shots"):
        down_at(600.0, shots=-2)


def test_the_same_seed_gives_the_same_scan_on_any_number_of_threads(monkeypatch):
    from core.runtime import compiled

    part, world = load_sample("step_block")
    ws = build_world_scene(part, world)
    bounds = part.placed().bounds
    view = down_at(600.0, (bounds[:, 0].mean(), 0.0, bounds[1, 2]))
    scans = []
    for threads in (1, 2, 3):
        monkeypatch.setattr(compiled, "THREADS", threads)
        scans.append(measure(ws, view, DEVICE, rng=12))
    for scan in scans[1:]:
        np.testing.assert_array_equal(scan.causes, scans[0].causes)
        np.testing.assert_array_equal(scan.points, scans[0].points)
        np.testing.assert_array_equal(scan.sigma_mm, scans[0].sigma_mm)
        np.testing.assert_array_equal(scan.normals, scans[0].normals)


def test_warming_compiles_the_kernels_once_and_then_leaves_them(monkeypatch, tmp_path):
    import numba

    from core.runtime import warm

    made = []
    monkeypatch.setattr(warm, "warm", lambda: made.append(1) or 0.0)
    monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path))  # a fresh checkout's
    assert warm.cached() == [] and warm.main() == 0 and made == [1]
    (tmp_path / "kernel.nbi").write_bytes(b"")  # what numba writes beside a compiled kernel
    assert warm.main() == 0 and made == [1]
