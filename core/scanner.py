"""Γ (Eqn 2.12): the point cloud generator, a simulated structured-light measurement.

One call to :func:`measure` does what the instrument does at one viewpoint. The camera's rays
meet the as-built part (Open3D ray casting). A second cast toward the projector finds the
shadows. Phong shading with the true material and 1/d² fall-off gives each pixel's fringe
offset and amplitude, and defocus blur and the pixel aperture lower the amplitude. The
phase-shifted images of every fringe level get read and shot noise and are clipped and
quantised. The image processor then decodes and unwraps the phase, names a cause for every
pixel it rejects, and triangulates the rest with the *nominal* sensor pose. The world's truth
(true pose, true materials, deviation) is used only to make the images; the simulator's own
cause map is kept beside the sensor's so tests can measure how often the sensor is right.
"""

from __future__ import annotations

import dataclasses
import functools
import time

import cv2
import numba
import numpy as np
import open3d as o3d
import trimesh

from core import fringe, sensor as instrument
from core.compiled import in_ranges, jit, run_all, ufunc
from core.constraints import TaskConstraints
from core.errors import InputError
from core.part import Part, corner_normals
from core.reflectance import PhongMaterial
from core.sensor import SensorConfig
from core.viewpoint import Viewpoint, sensor_frame
from core.world import World, WorldSettings, plain_world

CAUSE_NAMES = ("valid", "background", "shadow", "glare", "low_contrast", "out_of_focus",
               "grazing")
VALID, BACKGROUND, SHADOW, GLARE, LOW_CONTRAST, OUT_OF_FOCUS, GRAZING = range(7)
NO_HIT = np.iinfo(np.uint32).max
PIECES = 4  # exposure runs in this many pieces (fixed, so a seed gives one scan everywhere)


@dataclasses.dataclass(frozen=True)
class WorldScene:
    """The as-built part placed in the cell, ready for ray casting; built once per world.

    Attributes
    ----------
    part : Part
        The CAD model M (nominal), for reference.
    world : World
    settings : WorldSettings
    mesh : trimesh.Trimesh
        The as-built surface in the robot base frame (mm).
    corner_normals : (n_faces, 3, 3) float32
        Shading normals at the triangle corners, base frame.
    scene : open3d.t.geometry.RaycastingScene
    part_from_base : (4, 4) float
    watertight : bool
    """

    part: Part
    world: World
    settings: WorldSettings
    mesh: trimesh.Trimesh
    corner_normals: np.ndarray
    scene: o3d.t.geometry.RaycastingScene
    part_from_base: np.ndarray
    watertight: bool


def build_world_scene(part: Part, world: World | None = None,
                      settings: WorldSettings | None = None,
                      material: PhongMaterial | None = None) -> WorldScene:
    """The ray scene of the as-built ``part`` in ``world`` (the CAD surface if there is none).

    ``material`` is the surface of a part without a world description (default: nominal).
    """
    settings = settings or WorldSettings()
    world = world or plain_world(material or PhongMaterial())
    built = world.as_built(part.mesh).apply_transform(part.placement)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(built.vertices.astype(np.float32)),
                        o3d.core.Tensor(built.faces.astype(np.uint32)))
    # one query commits the scene's BVH now, not lazily inside a later (threaded) call
    scene.cast_rays(o3d.core.Tensor(np.array([[0, 0, 0, 0, 0, 1]], np.float32)))
    return WorldScene(part, world, settings, built,
                      corner_normals(built, settings.crease_deg).astype(np.float32), scene,
                      np.linalg.inv(part.placement), bool(part.repair.watertight))


@dataclasses.dataclass(frozen=True)
class Scan:
    """One viewpoint's measurement.

    Attributes
    ----------
    viewpoint : Viewpoint
    points : (n, 3) float
        Measured points in the robot base frame (mm), reconstructed with the nominal pose.
    sigma_mm : (n,) float
        The sensor's estimate of each point's standard deviation along its camera ray (mm).
    modulation_dn : (n,) float
        Fringe modulation B of the finest level at each point (DN).
    normals : (n, 3) float
        Surface normals the sensor estimates from its depth map (unit, toward the camera);
        NaN rows where its neighbourhood is too sparse to tell.
    pixels : (n,) int
        Row-major pixel index of each point.
    causes : (h, w) uint8
        The image processor's verdict per pixel (index into ``CAUSE_NAMES``).
    true_causes : (h, w) uint8
        The simulator's truth per pixel, for tests only.
    true_pose : (4, 4) float
        Where the sensor really was (base-from-sensor), for tests only.
    fringe_image, white_image : (h, w) uint8 or None
        One fringe image (finest level, first step) and the full-white image.
    time_s : float
    column_px : (n,) float or None
        The decoded projector column x_p of each point (px), after the calibration's phase
        correction if there is one: the sensor's raw measurement.
    residual_mm : (n,) float or None
        The calibration's RMS residual at each point's pixel (mm, along the ray; its fit over
        the reference planes); None without a calibration.
    """

    viewpoint: Viewpoint
    points: np.ndarray
    sigma_mm: np.ndarray
    modulation_dn: np.ndarray
    normals: np.ndarray
    pixels: np.ndarray
    causes: np.ndarray
    true_causes: np.ndarray
    true_pose: np.ndarray
    fringe_image: np.ndarray | None
    white_image: np.ndarray | None
    time_s: float
    column_px: np.ndarray | None = None
    residual_mm: np.ndarray | None = None

    def along_normal(self, values: np.ndarray) -> np.ndarray:
        """(n,) float: ``values`` (n,) along the camera rays (mm) seen off the surface: times
        |cos α|, α between the ray and the sensor's normal estimate (1 where it has none;
        at least 0.2)."""
        if len(self.points) == 0:
            return np.zeros(0)
        ray = self.points - sensor_frame(self.viewpoint)[:3, 3]
        ray /= np.linalg.norm(ray, axis=1, keepdims=True)
        cos = np.abs(np.einsum("ij,ij->i", ray, self.normals))
        return values * np.clip(np.nan_to_num(cos, nan=1.0), 0.2, 1.0)

    @property
    def sigma_normal_mm(self) -> np.ndarray:
        """(n,) float: each point's σ off the surface, along its normal (mm).

        The sensor's σ is along the camera ray; a point moved along the ray by δ leaves the
        surface by δ·|cos α|, α between the ray and the surface normal (the sensor's own
        estimate; σ itself where it has none, |cos α| at least 0.2). Λ weights and Δ
        thins the points by it, since both read deviations along the normal.
        """
        return self.along_normal(self.sigma_mm)

    def counts(self, truth: bool = False) -> dict[str, int]:
        """Pixels per cause: the sensor's verdict, or the simulator's truth."""
        codes = np.bincount((self.true_causes if truth else self.causes).ravel(),
                            minlength=len(CAUSE_NAMES))
        return {name: int(n) for name, n in zip(CAUSE_NAMES, codes)}


@functools.lru_cache(maxsize=4)
def _sensor_rays(tc: TaskConstraints) -> np.ndarray:
    """(h * w, 3) float32: the camera's unit pixel rays in the sensor frame, cached per TC."""
    return instrument.pixel_rays(instrument.camera(tc)).astype(np.float32)


@functools.lru_cache(maxsize=4)
def _world_rays(tc: TaskConstraints, distortion: tuple) -> np.ndarray:
    """(h * w, 3) float32: the rays the camera really casts through its distorting lens
    (the world's truth), cached per TC and distortion; the nominal rays when there is none."""
    if not any(distortion):
        return _sensor_rays(tc)
    return instrument.lens_rays(instrument.camera(tc), distortion).astype(np.float32)


def _mounted(proj: instrument.Pinhole, settings: WorldSettings) -> instrument.Pinhole:
    """The projector where it really is: off along the baseline by the world's baseline
    error and turned about the sensor's y axis by its mounting error."""
    if not (settings.baseline_error_mm or settings.mount_error_deg):
        return proj
    turn = trimesh.transformations.rotation_matrix(np.radians(settings.mount_error_deg),
                                                   [0, 1, 0])[:3, :3]
    return dataclasses.replace(proj, rotation=turn @ proj.rotation,
                               centre=proj.centre + [settings.baseline_error_mm, 0.0, 0.0])


def _pose_error(settings: WorldSettings, rng: np.random.Generator) -> np.ndarray:
    """(4, 4) float: a random sensor-frame offset of the robot's pose (truth from nominal)."""
    axis = rng.normal(size=3)
    angle = np.radians(rng.normal() * settings.pose_error_deg)
    error = trimesh.transformations.rotation_matrix(angle, axis / np.linalg.norm(axis))
    error[:3, 3] = rng.normal(size=3) * settings.pose_error_mm
    return error


def _check_viewpoint(ws: WorldScene, viewpoint: Viewpoint) -> None:
    if ws.watertight:
        inside = ws.scene.compute_occupancy(
            o3d.core.Tensor(viewpoint.position[None].astype(np.float32))).numpy()[0]
        if inside > 0.5:
            raise InputError(f"the viewpoint at {np.round(viewpoint.position, 1).tolist()} mm "
                             "lies inside the part; move it out along the viewing direction")


def measure(ws: WorldScene, viewpoint: Viewpoint, tc: TaskConstraints,
            sensor: SensorConfig | None = None, *, rng: np.random.Generator | int | None = None,
            keep_images: bool = False, calibration=None) -> Scan:
    """Γ at one viewpoint (Eqn 2.12): simulate the fringe images and reconstruct the points.

    Parameters
    ----------
    ws : WorldScene
        The as-built part in the cell (:func:`build_world_scene`).
    viewpoint : Viewpoint
        The nominal pose; the world adds its robot pose error.
    tc : TaskConstraints
        Field of view, standoff, resolution, θ1/θ2 and the lens (focus limits).
    sensor : SensorConfig, optional
    rng : numpy Generator or int, optional
        Source of the pose error and the camera noise (a seed makes the scan repeatable).
    keep_images : bool
        Keep one fringe image and the white image for display.
    calibration : core.calibration.Calibration, optional
        The sensor's calibration: its camera rays, phase correction and per-pixel phase to
        depth (the reference-plane model). None reconstructs with the nominal pinhole pair.

    Returns
    -------
    Scan

    Raises
    ------
    InputError
        A viewpoint inside the part, or one that sees nothing of it; a calibration made for
        another camera or projector.
    """
    start = time.perf_counter()
    sensor = sensor or SensorConfig()
    rng = np.random.default_rng(rng)
    _check_viewpoint(ws, viewpoint)
    if calibration is not None:
        calibration.check(tc, sensor)
    cam, proj = instrument.camera(tc), instrument.projector(tc, sensor)
    shape = (cam.height, cam.width)
    nominal = sensor_frame(viewpoint)
    true_pose = nominal @ _pose_error(ws.settings, rng)

    light = _illuminate(ws, tc, sensor, cam, _mounted(proj, ws.settings), true_pose)
    if light is None:
        raise InputError(f"the view from {np.round(viewpoint.position, 1).tolist()} mm along "
                         f"{np.round(viewpoint.direction, 3).tolist()} sees nothing of the part; "
                         "point it at the part")
    pixels = light.pixels
    gamma = ws.settings.projector_gamma
    sums = _expose(light, sensor, viewpoint.shots, rng, gamma)
    images = (_display_images(light, sensor, rng, shape, gamma) if keep_images
              else (None, None))

    # the image processor: decode, judge each pixel from its own images, triangulate
    rays = _sensor_rays(tc) if calibration is None else calibration.rays
    seen = _process_images(sums, pixels, nominal, tc, sensor, proj, viewpoint.shots,
                           calibration)
    code = seen["code"]
    kept = np.flatnonzero(code == VALID)
    est_normals, grazing = _grazing(seen["depth"].take(kept), pixels.take(kept), shape, cam,
                                    proj, tc, nominal[:3, :3], rays=rays)
    code[kept[grazing]] = GRAZING

    # (indices, not boolean masks: taking rows by index is several times faster)
    flat = np.flatnonzero(~grazing)
    valid = kept.take(flat)
    causes = np.full(cam.height * cam.width, BACKGROUND, np.uint8)
    causes[pixels] = code
    true_causes = np.full(cam.height * cam.width, BACKGROUND, np.uint8)
    true_causes[pixels] = _true_causes(light, sums["peak"], tc, sensor)
    return Scan(viewpoint, seen["points"].take(valid, axis=0), seen["sigma_mm"].take(valid),
                seen["modulation_dn"].take(valid), est_normals.take(flat, axis=0),
                pixels.take(valid), causes.reshape(shape), true_causes.reshape(shape), true_pose,
                *images, time.perf_counter() - start, seen["column"].take(valid),
                None if calibration is None
                else calibration.residual_mm.ravel()[pixels.take(valid)].astype(float))


def white_frame(ws: WorldScene, viewpoint: Viewpoint, tc: TaskConstraints,
                sensor: SensorConfig | None = None, *,
                rng: np.random.Generator | int | None = None) -> np.ndarray:
    """The camera's full-white frame at one viewpoint, 8-bit (h, w) uint8: the instrument's
    picture of a calibration target (the same casts, shading and camera noise as Γ's).

    Raises
    ------
    InputError
        A view that sees nothing of the part.
    """
    sensor = sensor or SensorConfig()
    rng = np.random.default_rng(rng)
    cam, proj = instrument.camera(tc), instrument.projector(tc, sensor)
    pose = sensor_frame(viewpoint) @ _pose_error(ws.settings, rng)
    light = _illuminate(ws, tc, sensor, cam, _mounted(proj, ws.settings), pose)
    if light is None:
        raise InputError("the view sees nothing of the part; point it at the part")
    white = _frame(light.ambient + light.full_white, sensor, rng)
    return _to_image(white * (255.0 / sensor.full_scale_dn), light.pixels,
                     (cam.height, cam.width))


@dataclasses.dataclass(frozen=True)
class _Light:
    """What the world sends to each camera pixel that sees the part (arrays (n,), float32).

    ``ambient`` and ``full_white`` are the pixel's level under room light alone and the
    projector's full-white addition (DN); ``amplitude`` and ``phases`` (L, n) hold, per fringe
    level, the fringe amplitude b the camera resolves and the projected phase. The rest is
    the geometry the truth map is judged from.
    """

    pixels: np.ndarray
    ambient: np.ndarray
    full_white: np.ndarray
    amplitude: np.ndarray
    phases: np.ndarray
    lit: np.ndarray
    depth: np.ndarray
    cos_camera: np.ndarray
    cos_projector: np.ndarray


def _illuminate(ws: WorldScene, tc, sensor: SensorConfig, cam, proj, pose) -> _Light | None:
    """The world's side of Γ: cast, shade and blur, from where the sensor really is.

    The camera's rays meet the part (Open3D); :func:`_surface` finds, per hit pixel, the
    shading normal, the projector's direction and the projected pattern position; a second
    cast toward the projector finds the shadows; :func:`_shade` gives the Phong levels
    (Eqn 2.11) and each fringe level's amplitude after the pixel aperture and the blur.
    """
    rays = _world_rays(tc, ws.settings.distortion)
    origin = pose[:3, 3]
    camera_rays = np.empty((len(rays), 6), np.float32)
    in_ranges(_camera_rays, len(rays), origin, np.ascontiguousarray(pose[:3, :3]), rays,
              camera_rays)
    cast = ws.scene.cast_rays(o3d.core.Tensor.from_numpy(camera_rays))
    prim = cast["primitive_ids"].numpy()
    pixels = np.flatnonzero(prim != NO_HIT)
    if len(pixels) == 0:
        return None
    n = len(pixels)

    # the surface point of each pixel, and where the projector sees it from
    proj_centre = pose[:3, :3] @ proj.centre + pose[:3, 3]
    points = np.empty((n, 3))
    geometry = np.empty((5, n), np.float32)  # cos_camera, cos_projector, L·V, d_p, depth
    xp, in_frustum = np.empty(n), np.empty(n, np.bool_)
    towards_projector = np.empty((n, 6), np.float32)
    xp_image = np.full((cam.height, cam.width), np.nan)
    in_ranges(_surface, n, pixels, camera_rays, cast["t_hit"].numpy(),
              cast["primitive_uvs"].numpy(), prim, ws.corner_normals, origin, pose[:3, 2].copy(),
              proj_centre, *instrument.device_transform(pose, proj),
              np.array([proj.fx, proj.fy, proj.cx, proj.cy, proj.width, proj.height], float),
              points, geometry, xp, in_frustum, towards_projector, xp_image.reshape(-1))
    # shadow test: rays scaled to reach the projector at t = 1, started just off the surface
    blocked = ws.scene.test_occlusions(o3d.core.Tensor.from_numpy(towards_projector),
                                       tnear=0.0, tfar=1.0).numpy()

    # regions are in the part's frame; a one-region world needs no coordinates at all
    region = (ws.world.region_index(trimesh.transform_points(points, ws.part_from_base))
              if len(ws.world.regions) > 1 else np.zeros(n, np.int64))
    slope = np.empty(n)  # projector px per camera px
    in_ranges(_fringe_slope, n, pixels, xp_image, slope)
    # no neighbour on one side (the part's outline): the typical slope stands in
    missing = ~np.isfinite(slope)
    if missing.any():
        slope[missing] = np.nanmedian(slope) if not missing.all() else 1.0

    counts = np.array(sensor.fringe_counts, float)
    lit = np.empty(n, np.bool_)
    levels = np.empty((2, n), np.float32)  # ambient, full white
    amplitude, phases = np.empty((len(counts), n), np.float32), np.empty((len(counts), n),
                                                                          np.float32)
    in_ranges(_shade, n, geometry, in_frustum, blocked, region.astype(np.int64),
              ws.world.material_table(), slope, xp, counts, float(proj.width),
              ws.settings.ambient_dn * sensor.exposure, *instrument.projector_level(tc, sensor),
              np.array(instrument.lens(tc)), lit, levels, amplitude, phases)
    return _Light(pixels, levels[0], levels[1], amplitude, phases, lit, geometry[4], geometry[0],
                  np.clip(geometry[1], -1, 1))


@jit
def _camera_rays(start, stop, origin, rotation, rays, out):
    """Open3D rays [origin, direction] (N, 6) float32 of the camera's pixel rays (N, 3),
    turned into the base frame by ``rotation`` (3, 3)."""
    for i in range(start, stop):
        for k in range(3):
            out[i, k] = origin[k]
            out[i, 3 + k] = (rotation[k, 0] * rays[i, 0] + rotation[k, 1] * rays[i, 1]
                             + rotation[k, 2] * rays[i, 2])


@jit
def _surface(start, stop, pixels, camera_rays, t_hit, uvs, prim, corner_normals, origin, axis,
             proj_centre, proj_rotation, proj_translation, proj_intrinsics,
             points, geometry, xp, in_frustum, towards_projector, xp_image):
    """Per hit pixel (``pixels`` (n,) into the camera's rays): the surface point (mm), the
    shading normal N interpolated from the triangle's corners (turned toward the camera on a
    sheet's back), and from it ``geometry`` (5, n): cos(N, V), cos(N, L), L·V, the distance
    to the projector (mm) and the depth along the camera axis (mm), V and L unit vectors to
    camera and projector; the projector column x_p of the point and whether it lies in the
    projector's field; and the shadow ray toward the projector (Open3D, reaching it at t = 1).
    """
    fx, fy, cx, cy, width, height = proj_intrinsics
    for i in range(start, stop):
        p = pixels[i]
        d = (camera_rays[p, 3], camera_rays[p, 4], camera_rays[p, 5])
        t = t_hit[p]
        point = (origin[0] + t * d[0], origin[1] + t * d[1], origin[2] + t * d[2])
        u, v = uvs[p, 0], uvs[p, 1]
        c = corner_normals[prim[p]]
        normal, _ = _unit3(((1 - u - v) * c[0, 0] + u * c[1, 0] + v * c[2, 0],
                            (1 - u - v) * c[0, 1] + u * c[1, 1] + v * c[2, 1],
                            (1 - u - v) * c[0, 2] + u * c[1, 2] + v * c[2, 2]))
        cos_camera = -_dot3(normal, d)
        if cos_camera < 0:  # a sheet's back
            normal = (-normal[0], -normal[1], -normal[2])
            cos_camera = -cos_camera
        to_proj, distance = _unit3((proj_centre[0] - point[0], proj_centre[1] - point[1],
                                    proj_centre[2] - point[2]))
        x, y, depth_p = instrument.pinhole_pixel(point, proj_rotation, proj_translation, fx, fy,
                                                 cx, cy)
        in_frustum[i] = (depth_p > 0) & (x >= 0) & (x < width) & (y >= 0) & (y < height)
        xp[i] = x
        xp_image[p] = x
        for k in range(3):
            points[i, k] = point[k]
            towards_projector[i, k] = point[k] + 0.05 * to_proj[k]
            towards_projector[i, 3 + k] = to_proj[k] * (distance - 0.1)
        geometry[0, i] = cos_camera
        geometry[1, i] = _dot3(normal, to_proj)
        geometry[2, i] = -_dot3(to_proj, d)
        geometry[3, i] = distance
        geometry[4, i] = t * (d[0] * axis[0] + d[1] * axis[1] + d[2] * axis[2])


@jit
def _dot3(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@jit
def _unit3(a):
    """A 3-vector (tuple) scaled to unit length (left as it is if zero), and its length."""
    length = np.sqrt(_dot3(a, a))
    scale = 1.0 / length if length > 0 else 1.0
    return (a[0] * scale, a[1] * scale, a[2] * scale), length


@jit
def _fringe_slope(start, stop, pixels, image, slope):
    """|∇x_p| (projector px per camera px) at ``pixels`` of the x_p ``image`` (h, w), NaN
    where the part's outline leaves a pixel without a neighbour (as ``np.gradient``)."""
    h, w = image.shape
    for i in range(start, stop):
        r, c = divmod(pixels[i], w)
        gx = ((image[r, c + 1] - image[r, c - 1]) / 2 if 0 < c < w - 1
              else image[r, 1] - image[r, 0] if c == 0 else image[r, c] - image[r, c - 1])
        gy = ((image[r + 1, c] - image[r - 1, c]) / 2 if 0 < r < h - 1
              else image[1, c] - image[0, c] if r == 0 else image[r, c] - image[r - 1, c])
        slope[i] = np.hypot(gx, gy)


@jit
def _shade(start, stop, geometry, in_frustum, blocked, region, materials, slope, xp, counts,
           proj_width, ambient_dn, white_dn, reference_mm, lens, lit, levels, amplitude, phases):
    """Per hit pixel: whether the projector lights it, its ambient and full-white levels (DN,
    Phong with the region's true material, Eqn 2.11), and per fringe level (``counts`` across
    the projector) the amplitude b the camera keeps after the pixel aperture and the defocus
    blur of the thin lens, and the projected phase 2π·count·x_p/W."""
    focal, focus, aperture, pitch = lens
    for i in range(start, stop):
        cos_camera, cos_projector, l_dot_v, distance, depth = geometry[:, i]
        ka, kd, ks, n, albedo = materials[region[i]]
        lit[i] = in_frustum[i] & (not blocked[i]) & (cos_projector > 0)
        white = (instrument.projector_white(cos_projector, cos_camera, l_dot_v, distance, kd, ks,
                                            n, albedo, white_dn, reference_mm)
                 if lit[i] else 0.0)
        levels[0, i] = ambient_dn * ka * albedo
        levels[1, i] = white
        blur = instrument.blur_circle_px(depth, focal, focus, aperture, pitch)
        for level in range(len(counts)):
            frequency = counts[level] / proj_width
            amplitude[level, i] = white / 2 * instrument.pixel_and_disc_mtf(
                frequency * slope[i], blur)
            phases[level, i] = 2 * np.pi * frequency * xp[i]


def _process_images(sums: dict, pixels, nominal, tc: TaskConstraints, sensor: SensorConfig,
                    proj, shots: int, calibration=None) -> dict:
    """The image processor at each hit pixel: decode, unwrap, judge, triangulate (Eqn 2.5).

    Without a calibration the camera ray meets the plane of the decoded projector column of
    the nominal pinhole pair; with one, the phase is corrected by its look-up table, the ray
    is the calibrated camera's and the depth is the pixel's own fit of depth to column.

    Returns
    -------
    dict
        ``code`` (n,) uint8 (valid until focus; grazing is judged after), ``points`` (n, 3)
        measured with the ``nominal`` pose (mm, base frame), ``depth`` (n,) along the camera
        axis (mm), ``sigma_mm`` (n,) the estimated σ along the ray and ``modulation_dn`` (n,)
        the finest level's modulation B, ``column`` (n,) the decoded projector column (px).
    """
    n = len(pixels)
    out = {"code": np.empty(n, np.uint8), "points": np.empty((n, 3)), "depth": np.empty(n),
           "sigma_mm": np.empty(n), "modulation_dn": np.empty(n), "column": np.empty(n)}
    if calibration is None:
        rays, coefficients, lut = _sensor_rays(tc), np.empty((0, 3), np.float32), np.empty(0)
    else:
        rays, coefficients, lut = (calibration.rays, calibration.depth_coefficients,
                                   calibration.phase_lut)
    in_ranges(_decode_and_triangulate, n, pixels, rays, sums["black"], sums["white"],
              sums["level"], sums["sin"], sums["cos"], sums["saturated"],
              np.array(sensor.fringe_counts, float), sensor.phase_steps, shots,
              np.ascontiguousarray(nominal[:3, :3]), nominal[:3, 3].copy(),
              *instrument.projector_planes(nominal, proj), proj.cx, proj.fx, float(proj.width),
              _judgement(sensor), np.array(tc.focus_limits_mm, float),
              np.array(instrument.camera_noise(sensor)), coefficients, lut,
              out["code"], out["points"], out["depth"], out["sigma_mm"], out["modulation_dn"],
              out["column"])
    return out


@jit
def _decode_and_triangulate(start, stop, pixels, rays, black, white, level_sum, sin_sums,
                            cos_sums, saturated, counts, steps, shots, rotation, origin, x_axis,
                            z_axis, centre, proj_cx, proj_fx, proj_width, judgement, focus,
                            noise, coefficients, lut, code, points, depth, sigma_mm,
                            modulation_dn, columns):
    """Per hit pixel: wrapped phase per level and its modulation (N-step decoding), the finest
    phase unwrapped coarse to fine and corrected by the phase-error ``lut`` (if not empty),
    the cause (:func:`_pixel_cause`), the point on the camera ray at the decoded projector
    column (:func:`_ray_distance`, Eqn 2.5) and its σ along the ray from
    σ_φ = √2·σ_I/(√(M·N)·B) through the change of distance per projector column."""
    levels = len(counts)
    to_column = proj_width / (2 * np.pi * counts[-1])
    for i in range(start, stop):
        phase = fringe.wrapped_phase(sin_sums[0, i], cos_sums[0, i])
        residual = 0.0
        for level in range(1, levels):
            phase, off = fringe.finer_order(
                phase, fringe.wrapped_phase(sin_sums[level, i], cos_sums[level, i]),
                counts[level] / counts[level - 1])
            residual = max(residual, off)
        b = fringe.modulation(sin_sums[-1, i], cos_sums[-1, i], steps, shots)
        if len(lut) > 0:
            phase -= fringe.phase_error(lut, phase)
        column = phase * to_column
        columns[i] = column
        mean_level = level_sum[i] / (levels * steps * shots)
        modulation_dn[i] = b
        code[i] = _pixel_cause(b, residual, (white[i] - black[i]) / shots, mean_level,
                               saturated[i], *judgement)
        ray = rays[pixels[i]]
        direction = (rotation[0, 0] * ray[0] + rotation[0, 1] * ray[1] + rotation[0, 2] * ray[2],
                     rotation[1, 0] * ray[0] + rotation[1, 1] * ray[1] + rotation[1, 2] * ray[2],
                     rotation[2, 0] * ray[0] + rotation[2, 1] * ray[1] + rotation[2, 2] * ray[2])
        distance = _ray_distance(column, pixels[i], ray[2], coefficients, origin, direction,
                                 x_axis, z_axis, centre, proj_cx, proj_fx)
        for k in range(3):
            points[i, k] = origin[k] + distance * direction[k]
        depth[i] = distance * ray[2]
        if code[i] == VALID and not (focus[0] <= depth[i] <= focus[1]):
            code[i] = OUT_OF_FOCUS
        if code[i] != VALID:  # σ is for the points the sensor keeps
            sigma_mm[i] = np.nan
            continue
        sigma_column = instrument.phase_noise(
            b, instrument.noise_sigma_dn(mean_level, noise[0], noise[1], noise[2]), steps,
            shots) * to_column
        step = abs(_ray_distance(column + 0.5, pixels[i], ray[2], coefficients, origin,
                                 direction, x_axis, z_axis, centre, proj_cx, proj_fx)
                   - _ray_distance(column - 0.5, pixels[i], ray[2], coefficients, origin,
                                   direction, x_axis, z_axis, centre, proj_cx, proj_fx))
        sigma_mm[i] = step * sigma_column


@jit
def _ray_distance(column, pixel, ray_z, coefficients, origin, direction, x_axis, z_axis, centre,
                  proj_cx, proj_fx):
    """Distance (mm) along a camera ray to the point at projector column x_p.

    With per-pixel ``coefficients`` (h * w, 3) (a calibration), the pixel's own fit of depth
    to column, z = (c0 + c1·x_p)/(1 + c2·x_p) (the reference-plane model of Eqn 2.5, see
    :mod:`core.calibration`), divided by the ray's z; with none (0, 3), the nominal
    ray-plane triangulation.
    """
    if len(coefficients) == 0:
        return instrument.ray_plane_distance(origin, direction, column, x_axis, z_axis, centre,
                                             proj_cx, proj_fx)
    c = coefficients[pixel]
    return (c[0] + c[1] * column) / (1.0 + c[2] * column) / ray_z


def _judgement(sensor: SensorConfig) -> tuple[float, float, float, float]:
    """The image processor's thresholds: minimum modulation (DN), largest unwrapping
    disagreement (rad), shadow and background levels (DN)."""
    return (sensor.min_modulation_dn, sensor.max_unwrap_residual * np.pi, sensor.shadow_dn,
            sensor.background_dn)


@jit
def _pixel_cause(b_fine, residual, light, level, saturated, min_modulation_dn, max_residual,
                 shadow_dn, background_dn):
    """The image processor's cause at one pixel, from the pixel's own images only.

    Steps at full scale mean glare; no projector light (white minus black) means shadow, or
    background when nothing is lit at all; weak modulation, or fringe levels that disagree,
    mean low contrast. Focus and grazing are judged after triangulation.
    """
    if saturated > 0:
        return GLARE
    if light < shadow_dn:
        return BACKGROUND if level < background_dn else SHADOW
    if b_fine < min_modulation_dn or residual > max_residual:
        return LOW_CONTRAST
    return VALID


_causes = ufunc(_pixel_cause, 9, numba.uint8)


def _verdict(b_fine, residual, light, level, saturated, sensor: SensorConfig) -> np.ndarray:
    """(n,) uint8: :func:`_pixel_cause` at every pixel, from (n,) arrays of its images."""
    return _causes(b_fine, residual, light, level, saturated, *_judgement(sensor))


@jit
def _extreme_cosine(phase, steps):
    """max over the N steps of cos(φ + δ_k), the brightest step's share of b."""
    spacing = 2 * np.pi / steps
    r = phase - spacing * np.floor(phase / spacing)  # φ mod 2π/N
    return np.cos(min(r, spacing - r))


def _expose(light: _Light, sensor: SensorConfig, shots, rng, gamma: float = 1.0) -> dict:
    """Take M shots of the black, white and N-step fringe images; sum what decoding needs.

    A camera frame is the clean level plus read and shot noise, clipped at 0 and full scale and
    quantised to whole DN. The black and white frames, and the fringe frames of every pixel
    that some fringe frame brings within 4σ of full scale or 2σ of zero, are exposed frame by
    frame exactly so (:func:`_frames`). Elsewhere no frame clips, so the fringe sums over N
    steps and M shots are Gaussian with the frames' summed variance (rounding counted as its
    1/12 DN² variance) and are drawn directly (:func:`_sums`): the same distribution, at a
    cost that does not grow with M.

    Returns
    -------
    dict of (n,) float
        ``black``, ``white`` and ``level`` (sums over frames), ``sin`` and ``cos`` ((L, n): per
        level Σ I·sin δ, Σ I·cos δ), ``saturated`` (frames at full scale) and ``peak`` (the
        brightest noiseless fringe frame).
    """
    offset = light.ambient + light.full_white / 2
    n = len(offset)
    peak, near_limit = np.empty(n, np.float32), np.empty(n, np.bool_)
    in_ranges(_limits, n, offset, light.full_white, light.amplitude, light.phases,
              sensor.phase_steps, gamma, sensor.full_scale_dn,
              np.array(instrument.camera_noise(sensor)), peak, near_limit)
    out = {"peak": peak, "black": np.empty(n, np.float32), "white": np.empty(n, np.float32),
           **_new_sums(n, len(light.amplitude))}
    # each kind of exposure in pieces on the kernel threads, each piece with its own child
    # generator, each writing its own pixels of the sums
    fringes = (offset, light.amplitude, light.phases)
    response = {"white": light.full_white, "gamma": gamma}
    jobs = []
    for expose, pixels in (
            (functools.partial(_black_and_white, light.ambient, light.full_white), np.arange(n)),
            (functools.partial(_frames, *fringes, **response), np.flatnonzero(near_limit)),
            (functools.partial(_sums, *fringes, **response), np.flatnonzero(~near_limit))):
        jobs += [(index, expose) for index in np.array_split(pixels, PIECES // 2)]
    run_all([functools.partial(expose, sensor, shots, child, index, out)
             for (index, expose), child in zip(jobs, rng.spawn(len(jobs)))])
    return out


def _black_and_white(ambient, full_white, sensor: SensorConfig, shots, rng, index, out) -> None:
    """M shots of the black frame and the full-white frame at pixels ``index`` (m,), summed
    into ``out["black"]`` and ``out["white"]`` (n,) (DN)."""
    read_variance, gain, _ = instrument.camera_noise(sensor)
    _black_and_white_kernel(np.asarray(index, np.int64), ambient, full_white, shots, rng,
                            sensor.full_scale_dn, read_variance, gain, out["black"],
                            out["white"])


@jit
def _black_and_white_kernel(index, ambient, full_white, shots, rng, full_dn, read_variance,
                            gain, black, white):
    """:func:`_black_and_white`: frames read by :func:`_camera_dn`, noise drawn from ``rng``."""
    for j in range(len(index)):
        i = index[j]
        dark, lit = 0.0, 0.0
        for _ in range(shots):
            dark += _camera_dn(ambient[i], rng.standard_normal(), full_dn, read_variance, gain)
            lit += _camera_dn(ambient[i] + full_white[i], rng.standard_normal(), full_dn,
                              read_variance, gain)
        black[i], white[i] = dark, lit


@jit
def _limits(start, stop, offset, white, amplitude, phases, steps, gamma, full_dn, noise, peak,
            near_limit):
    """Per pixel: the brightest noiseless fringe frame (DN), and whether some frame comes
    within 4σ of full scale or 2σ of zero (where a frame can clip). The projector's response
    keeps the order of the steps, so the brightest and darkest are those of the cosine."""
    for i in range(start, stop):
        brightest, darkest = -np.inf, np.inf
        for level in range(len(amplitude)):
            b, p = amplitude[level, i], phases[level, i]
            bright = _extreme_cosine(p, steps)
            # with N even, φ + π is φ shifted by N/2 steps: the darkest step mirrors the brightest
            dark = bright if steps % 2 == 0 else _extreme_cosine(p + np.pi, steps)
            brightest = max(brightest,
                            instrument.fringe_level(offset[i], white[i], b, bright, gamma))
            darkest = min(darkest, instrument.fringe_level(offset[i], white[i], b, -dark, gamma))
        peak[i] = brightest
        # saturation must be seen where it can happen (4σ); clipping at 0 from 2σ away biases
        # a frame by under 0.01σ, far below its noise
        near_limit[i] = (
            brightest + 4 * instrument.noise_sigma_dn(brightest, noise[0], noise[1], noise[2])
            >= full_dn
            or darkest - 2 * instrument.noise_sigma_dn(darkest, noise[0], noise[1], noise[2])
            <= 0)


def _new_sums(n: int, levels: int) -> dict:
    """Room for the fringe sums of n pixels and ``levels`` fringe levels (float32), each pixel
    to be written by one exposure."""
    return {"level": np.empty(n, np.float32), "saturated": np.zeros(n, np.float32),
            "sin": np.empty((levels, n), np.float32), "cos": np.empty((levels, n), np.float32)}


@jit
def _camera_dn(clean, z, full_dn, read_variance, gain):
    """One camera reading (DN) of a ``clean`` level with standard normal noise ``z``: read
    and shot noise, clipped to [0, full scale], rounded (the rounding adds its own noise)."""
    noisy = clean + instrument.noise_sigma_dn(clean, read_variance, gain, 0.0) * z
    return np.rint(min(max(noisy, 0.0), full_dn))


_camera_reading = ufunc(_camera_dn, 5)


def _frame(clean, sensor: SensorConfig, rng) -> np.ndarray:
    """One camera frame: ``clean`` (n,) DN plus noise, clipped to [0, full scale], rounded."""
    read_variance, gain, _ = instrument.camera_noise(sensor)
    return _camera_reading(clean, rng.standard_normal(np.shape(clean), dtype=np.float32),
                           sensor.full_scale_dn, read_variance, gain)


def _frames(offset, amplitude, phases, sensor: SensorConfig, shots, rng, index=None,
            out=None, *, white=None, gamma: float = 1.0) -> dict:
    """The fringe sums of :func:`_expose`, frame by frame (noise, clipping, quantisation).

    Parameters
    ----------
    offset : (n,) float32
        Fringe offset a (DN).
    amplitude, phases : (L, n) float32, or L arrays (n,)
        Fringe amplitude b (DN) and projected phase φ (rad) per level.
    index : (m,) int, optional
        The pixels to expose (default all); ``out`` (from :func:`_new_sums`) receives them.
    white : (n,) float32, optional
        The projector's full white W (DN), needed only for a ``gamma`` other than 1.
    gamma : float
        The projector's response (:func:`core.sensor.fringe_level`).
    """
    offset, amplitude, phases, index, out = _sums_args(offset, amplitude, phases, index, out)
    white = _white(white, offset, gamma)
    read_variance, gain, _ = instrument.camera_noise(sensor)
    _frames_kernel(index, offset, amplitude, phases, fringe.shifts(sensor.phase_steps), shots,
                   rng, sensor.full_scale_dn, read_variance, gain, white, gamma, out["level"],
                   out["saturated"], out["sin"], out["cos"])
    return out


def _white(white, offset, gamma) -> np.ndarray:
    """Full white W (n,) float32 for the kernels (unused, and zero, for a linear projector)."""
    if gamma == 1.0 or white is None:
        if gamma != 1.0:
            raise ValueError("a projector gamma other than 1 needs the full white W")
        return np.zeros(len(offset), np.float32)
    return np.ascontiguousarray(white, np.float32)


def _sums_args(offset, amplitude, phases, index, out):
    offset = np.ascontiguousarray(offset, np.float32)
    amplitude = np.ascontiguousarray(amplitude, np.float32).reshape(-1, len(offset))
    phases = np.ascontiguousarray(phases, np.float32).reshape(-1, len(offset))
    index = np.arange(len(offset)) if index is None else np.asarray(index, np.int64)
    return offset, amplitude, phases, index, out or _new_sums(len(offset), len(amplitude))


@jit
def _frames_kernel(index, offset, amplitude, phases, deltas, shots, rng, full_dn, read_variance,
                   gain, white, gamma, level_sum, saturated, sin_sums, cos_sums):
    """For pixels ``index``: I = a + b·cos(φ + δ) per shot, level and step (through the
    projector's response, :func:`core.sensor.fringe_level`), read by
    :func:`_camera_dn` with noise drawn from ``rng``, summed into ``level_sum``, ``saturated``
    (frames at full scale), ``sin_sums`` and ``cos_sums`` (L, n) (Σ I·sin δ, Σ I·cos δ)."""
    levels, steps = len(amplitude), len(deltas)
    for j in range(len(index)):
        i = index[j]
        total, full = 0.0, 0.0
        for level in range(levels):
            b, c, s = amplitude[level, i], np.cos(phases[level, i]), np.sin(phases[level, i])
            sin_sum, cos_sum = 0.0, 0.0
            for _ in range(shots):
                for k in range(steps):
                    clean = instrument.fringe_level(
                        offset[i], white[i], b, c * np.cos(deltas[k]) - s * np.sin(deltas[k]),
                        gamma)
                    image = _camera_dn(clean, rng.standard_normal(), full_dn, read_variance,
                                       gain)
                    full += image >= full_dn
                    total += image
                    sin_sum += image * np.sin(deltas[k])
                    cos_sum += image * np.cos(deltas[k])
            sin_sums[level, i], cos_sums[level, i] = sin_sum, cos_sum
        level_sum[i], saturated[i] = total, full


def _sums(offset, amplitude, phases, sensor: SensorConfig, shots, rng, index=None,
          out=None, *, white=None, gamma: float = 1.0) -> dict:
    """The fringe sums of :func:`_expose` drawn as Gaussians, for pixels no frame clips.

    Σ_k I_k·sin δ_k over N steps and M shots has mean −(N·M/2)·b·sin φ and variance
    M·Σ_k σ²(I_k)·sin² δ_k; likewise for cos, with covariance M·Σ_k σ²(I_k)·sin δ_k·cos δ_k
    (zero unless N = 3). The level sum's small correlation with them is left out. Arguments
    as :func:`_frames`. A projector whose ``gamma`` is not 1 makes frames that are not
    cosines: their means and variances are then summed frame by frame
    (:func:`_sums_gamma_kernel`).
    """
    offset, amplitude, phases, index, out = _sums_args(offset, amplitude, phases, index, out)
    deltas = fringe.shifts(sensor.phase_steps)
    if gamma != 1.0:
        _sums_gamma_kernel(index, offset, _white(white, offset, gamma), amplitude, phases,
                           deltas, gamma, shots, rng, np.array(instrument.camera_noise(sensor)),
                           out["level"], out["sin"], out["cos"])
        return out
    # σ²(I) is affine in I, so each variance is that at the offset plus g·b times a
    # trigonometric sum over the steps: Σ w(δ)·cos(φ + δ) = cos φ·Σ w cos δ − sin φ·Σ w sin δ
    weights = np.array([np.sin(deltas) ** 2, np.cos(deltas) ** 2, np.sin(deltas) * np.cos(deltas)])
    trig = np.column_stack([weights.sum(axis=1), weights @ np.cos(deltas),
                            weights @ np.sin(deltas)])  # rows ss, cc, sc
    _sums_kernel(index, offset, amplitude, phases, trig, sensor.phase_steps, shots, rng,
                 np.array(instrument.camera_noise(sensor)), out["level"], out["sin"], out["cos"])
    return out


@jit
def _sums_kernel(index, offset, amplitude, phases, trig, steps, shots, rng, noise, level_sum,
                 sin_sums, cos_sums):
    """For pixels ``index``: the level sum and, per level, the correlated Gaussian pair
    (Σ I·sin δ, Σ I·cos δ) of :func:`_sums`, from standard normals drawn from ``rng``."""
    levels, n, m = len(amplitude), steps, shots
    gain = m * noise[1]  # M shots of σ²(I) = read² + g·I + 1/12
    for j in range(len(index)):
        i = index[j]
        base = m * instrument.noise_sigma_dn(offset[i], noise[0], noise[1], noise[2]) ** 2
        level_sum[i] = (levels * n * m * offset[i]
                        + np.sqrt(levels * n * base) * rng.standard_normal())
        for level in range(levels):
            b, c, s = amplitude[level, i], np.cos(phases[level, i]), np.sin(phases[level, i])
            v_ss = base * trig[0, 0] + gain * b * (c * trig[0, 1] - s * trig[0, 2])
            v_cc = base * trig[1, 0] + gain * b * (c * trig[1, 1] - s * trig[1, 2])
            v_sc = base * trig[2, 0] + gain * b * (c * trig[2, 1] - s * trig[2, 2])
            z1, z2 = rng.standard_normal(), rng.standard_normal()
            a = np.sqrt(v_ss)
            sin_sums[level, i] = -n * m / 2 * b * s + a * z1
            cos_sums[level, i] = (n * m / 2 * b * c + v_sc / a * z1
                                  + np.sqrt(max(v_cc - v_sc ** 2 / v_ss, 0.0)) * z2)


@jit
def _sums_gamma_kernel(index, offset, white, amplitude, phases, deltas, gamma, shots, rng, noise,
                       level_sum, sin_sums, cos_sums):
    """:func:`_sums_kernel` for frames through a non-linear projector: per pixel and level
    the means M·Σ I_k·sin δ_k, M·Σ I_k·cos δ_k of the clean frames I_k
    (:func:`core.sensor.fringe_level`), their variances M·Σ σ²(I_k)·sin² δ_k, ... and
    covariance, drawn as a correlated Gaussian pair (standard normals in the same order)."""
    levels, n, m = len(amplitude), len(deltas), shots
    clean = np.empty((levels, n))  # one pixel's clean frames
    for j in range(len(index)):
        i = index[j]
        total, variance = 0.0, 0.0
        for level in range(levels):
            for k in range(n):
                level_k = instrument.fringe_level(offset[i], white[i], amplitude[level, i],
                                                  np.cos(phases[level, i] + deltas[k]), gamma)
                clean[level, k] = level_k
                total += level_k
                variance += instrument.noise_sigma_dn(level_k, noise[0], noise[1], noise[2]) ** 2
        level_sum[i] = m * total + np.sqrt(m * variance) * rng.standard_normal()
        for level in range(levels):
            mean_s, mean_c, v_ss, v_cc, v_sc = 0.0, 0.0, 0.0, 0.0, 0.0
            for k in range(n):
                var = m * instrument.noise_sigma_dn(clean[level, k], noise[0], noise[1],
                                                    noise[2]) ** 2
                sd, cd = np.sin(deltas[k]), np.cos(deltas[k])
                mean_s += m * clean[level, k] * sd
                mean_c += m * clean[level, k] * cd
                v_ss += var * sd * sd
                v_cc += var * cd * cd
                v_sc += var * sd * cd
            z1, z2 = rng.standard_normal(), rng.standard_normal()
            a = np.sqrt(v_ss)
            sin_sums[level, i] = mean_s + a * z1
            cos_sums[level, i] = (mean_c + v_sc / a * z1
                                  + np.sqrt(max(v_cc - v_sc ** 2 / v_ss, 0.0)) * z2)


_fringe_levels = ufunc(instrument.fringe_level, 5)


def _display_images(light: _Light, sensor: SensorConfig, rng, shape, gamma: float = 1.0):
    """One fringe image (finest level, first step) and the white image, as a camera saw them."""
    offset = light.ambient + light.full_white / 2
    fine = _frame(_fringe_levels(offset, light.full_white, light.amplitude[-1],
                                 np.cos(light.phases[-1]), gamma), sensor, rng)
    white = _frame(light.ambient + light.full_white, sensor, rng)
    scale = 255.0 / sensor.full_scale_dn  # 8-bit pictures whatever the camera's depth
    return (_to_image(fine * scale, light.pixels, shape),
            _to_image(white * scale, light.pixels, shape))


def _to_image(values, pixels, shape) -> np.ndarray:
    image = np.zeros(shape[0] * shape[1], np.uint8)
    image[pixels] = np.clip(values, 0, 255).astype(np.uint8)
    return image.reshape(shape)


@jit
def _one_sided(behind, here, ahead, step):
    """Depth slope (mm per pixel) over ``step`` pixels at one pixel, on the pixel's own face.

    ``behind``, ``here``, ``ahead`` are the depths ``step`` pixels back, at the pixel and
    ``step`` pixels on (NaN where not measured). On a smooth surface the forward and backward
    slopes agree and their mean (a central difference) is used. Near an edge of the part they
    do not: one of the two crosses it, and the flatter one, which stays on the pixel's own
    face, is used, so creases and steps do not bend the normals of their neighbours. NaN where
    neither exists.
    """
    forward, backward = (ahead - here) / step, (here - behind) / step
    if np.isnan(forward):
        return backward
    if np.isnan(backward):
        return forward
    # noise alone moves a smoothed slope by a few hundredths of a mm per pixel
    if abs(forward - backward) <= 0.25 * max(abs(forward), abs(backward)) + 0.05:
        return (forward + backward) / 2
    return forward if abs(forward) <= abs(backward) else backward


def _grazing(depth, pixels, shape, cam, proj, tc: TaskConstraints, rotation,
             stride: int = 4, rays=None):
    """Normals from the sensor's own depth map, and whether they exceed θ1 or θ2.

    The depth image (distance along the optical axis) is smoothed over 5 x 5 measured pixels
    (normalised box filter), then differenced over ``stride`` pixels (about 1 mm at the
    defaults) along rows and columns, on the side that stays on the pixel's own face
    (:func:`_one_sided`). With the pinhole X = (u − cx)·z/fx, Y = (v − cy)·z/fy, Z = z the
    tangents follow, and the normal is their cross product.

    Parameters
    ----------
    depth : (m,) float
        Measured depth z (mm, sensor frame) at row-major ``pixels`` (m,) of an image ``shape``.
    rotation : (3, 3) float
        Base-from-sensor rotation the sensor believes (nominal).
    rays : (h * w, 3) float32, optional
        The camera's pixel rays the sensor believes (default: the nominal pinhole's).

    Returns
    -------
    normals : (m, 3) float
        Unit normals toward the camera, in the base frame; NaN where undefined.
    grazing : (m,) bool
    """
    h, w = shape
    z = np.zeros(h * w, np.float32)
    mask = np.zeros(h * w, np.float32)
    z[pixels] = depth
    mask[pixels] = 1.0
    z, mask = z.reshape(h, w), mask.reshape(h, w)
    # z is 0 where not measured; only measured pixels get a depth, the rest NaN
    smooth = np.full((h, w), np.nan, np.float32)
    np.divide(cv2.blur(z, (5, 5)), cv2.blur(mask, (5, 5)), out=smooth, where=mask > 0)
    normals, grazing = np.empty((len(pixels), 3)), np.empty(len(pixels), np.bool_)
    in_ranges(_depth_normals, len(pixels), pixels, smooth, stride,
              _sensor_rays(tc) if rays is None else rays,
              float(cam.fx), float(cam.fy), proj.centre.astype(float),
              np.cos(np.radians([tc.theta2_deg, tc.theta1_deg])), np.ascontiguousarray(rotation),
              normals, grazing)
    return normals, grazing


@jit
def _depth_normals(start, stop, pixels, smooth, stride, rays, fx, fy, proj_centre, cosines,
                   rotation, normals, grazing):
    """Per measured pixel: the normal of the smoothed depth map ``smooth`` (h, w) (mm, NaN
    where not measured) from its slopes (:func:`_one_sided`) and the pinhole tangents, turned
    toward the camera; grazing where it is beyond θ2 of the camera or θ1 of the projector
    (``cosines`` = cos θ2, cos θ1). The normal is kept turned into the base frame by
    ``rotation``."""
    h, w = smooth.shape
    for j in range(start, stop):
        r, c = divmod(pixels[j], w)
        zz = smooth[r, c]
        z_u = _one_sided(smooth[r, c - stride] if c >= stride else np.nan, zz,
                         smooth[r, c + stride] if c + stride < w else np.nan, stride)
        z_v = _one_sided(smooth[r - stride, c] if r >= stride else np.nan, zz,
                         smooth[r + stride, c] if r + stride < h else np.nan, stride)
        ray = (np.float64(rays[pixels[j], 0]), np.float64(rays[pixels[j], 1]),
               np.float64(rays[pixels[j], 2]))
        x, y = ray[0] / ray[2], ray[1] / ray[2]  # (u - cx)/fx and (v - cy)/fy
        tangent_u = (x * z_u + zz / fx, y * z_u, z_u)
        tangent_v = (x * z_v, y * z_v + zz / fy, z_v)
        normal, length = _unit3((tangent_v[1] * tangent_u[2] - tangent_v[2] * tangent_u[1],
                                 tangent_v[2] * tangent_u[0] - tangent_v[0] * tangent_u[2],
                                 tangent_v[0] * tangent_u[1] - tangent_v[1] * tangent_u[0]))
        if not (np.isfinite(z_u) and np.isfinite(z_v) and length > 0):
            for k in range(3):
                normals[j, k] = np.nan
            grazing[j] = False
            continue
        if _dot3(normal, ray) > 0:  # turned away from the camera
            normal = (-normal[0], -normal[1], -normal[2])
        to_proj, _ = _unit3((proj_centre[0] - ray[0] * zz / ray[2],  # zz: depth, not range
                             proj_centre[1] - ray[1] * zz / ray[2],
                             proj_centre[2] - ray[2] * zz / ray[2]))
        for k in range(3):
            normals[j, k] = (rotation[k, 0] * normal[0] + rotation[k, 1] * normal[1]
                             + rotation[k, 2] * normal[2])
        grazing[j] = (-_dot3(normal, ray) < cosines[0]) or (_dot3(normal, to_proj) < cosines[1])


def _true_causes(light: _Light, peak, tc: TaskConstraints, sensor: SensorConfig) -> np.ndarray:
    """The simulator's truth per hit pixel, in the same order of precedence as the sensor."""
    return _truths(light.lit, peak, light.amplitude[-1], light.depth, light.cos_camera,
                   light.cos_projector, sensor.full_scale_dn, sensor.min_modulation_dn,
                   *tc.focus_limits_mm, *np.cos(np.radians([tc.theta2_deg, tc.theta1_deg])))


@jit
def _true_cause(lit, peak, b_fine, depth, cos_camera, cos_projector, full_dn, min_modulation_dn,
                near, far, cos2, cos1):
    """Why one pixel is lost, from the world's truth: no projector light (shadow), a
    saturated fringe frame (glare), too little fringe amplitude, depth beyond the focus
    limits, or incidence beyond θ2 (camera) or θ1 (projector)."""
    if not lit:
        return SHADOW
    if peak >= full_dn:
        return GLARE
    if b_fine < min_modulation_dn:
        return LOW_CONTRAST
    if depth < near or depth > far:
        return OUT_OF_FOCUS
    if cos_camera < cos2 or cos_projector < cos1:
        return GRAZING
    return VALID


_truths = ufunc(_true_cause, 12, numba.uint8)
