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

import concurrent.futures
import dataclasses
import functools
import os
import time

import cv2
import numpy as np
import open3d as o3d
import trimesh

from core import fringe, sensor as instrument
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
THREADS = max(1, min(PIECES, os.cpu_count() or 1))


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

    def counts(self, truth: bool = False) -> dict[str, int]:
        """Pixels per cause: the sensor's verdict, or the simulator's truth."""
        codes = np.bincount((self.true_causes if truth else self.causes).ravel(),
                            minlength=len(CAUSE_NAMES))
        return {name: int(n) for name, n in zip(CAUSE_NAMES, codes)}


@functools.lru_cache(maxsize=4)
def _sensor_rays(tc: TaskConstraints) -> np.ndarray:
    """(h * w, 3) float32: the camera's unit pixel rays in the sensor frame, cached per TC."""
    return instrument.pixel_rays(instrument.camera(tc)).astype(np.float32)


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
            keep_images: bool = False) -> Scan:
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

    Returns
    -------
    Scan

    Raises
    ------
    InputError
        A viewpoint inside the part, or one that sees nothing of it.
    """
    start = time.perf_counter()
    sensor = sensor or SensorConfig()
    rng = np.random.default_rng(rng)
    _check_viewpoint(ws, viewpoint)
    cam, proj = instrument.camera(tc), instrument.projector(tc, sensor)
    shape = (cam.height, cam.width)
    nominal = sensor_frame(viewpoint)
    true_pose = nominal @ _pose_error(ws.settings, rng)

    light = _illuminate(ws, tc, sensor, cam, proj, true_pose)
    if light is None:
        raise InputError(f"the view from {np.round(viewpoint.position, 1).tolist()} mm along "
                         f"{np.round(viewpoint.direction, 3).tolist()} sees nothing of the part; "
                         "point it at the part")
    pixels = light.pixels
    sums = _expose(light.ambient, light.full_white, light.amplitude, light.phases, sensor,
                   viewpoint.shots, rng)
    images = (_display_images(light, sensor, rng, shape) if keep_images else (None, None))

    # the image processor: decode, judge each pixel from its own images, triangulate
    n_steps, shots, counts = sensor.phase_steps, viewpoint.shots, sensor.fringe_counts
    wrapped, modulation = zip(*(fringe.decode_phase(s, c, n_steps, shots)
                                for s, c in zip(sums["sin"], sums["cos"])))
    phase, residual = fringe.unwrap(np.array(wrapped), counts)
    column = phase.astype(float) * proj.width / (2 * np.pi * counts[-1])
    level = sums["level"] / (len(counts) * n_steps * shots)
    b_fine = modulation[-1]
    code = _verdict(b_fine, residual, (sums["white"] - sums["black"]) / shots, level,
                    sums["saturated"], sensor)
    rays = _sensor_rays(tc)[pixels].astype(float)
    d_nominal = rays @ nominal[:3, :3].T
    distance = instrument.triangulate(nominal[:3, 3], d_nominal, column, nominal, proj)
    measured = nominal[:3, 3] + distance[:, None] * d_nominal
    depth = distance * rays[:, 2]
    near, far = tc.focus_limits_mm
    code[(code == VALID) & ~((depth >= near) & (depth <= far))] = OUT_OF_FOCUS
    kept = np.flatnonzero(code == VALID)
    est_normals, grazing = _grazing(depth[kept], pixels[kept], shape, cam, proj, tc)
    code[kept[grazing]] = GRAZING

    valid = code == VALID
    sigma_phase = instrument.phase_sigma(b_fine[valid], instrument.intensity_sigma_dn(
        level[valid], sensor), n_steps, shots)
    sigma_column = sigma_phase * proj.width / (2 * np.pi * counts[-1])
    step = np.abs(instrument.triangulate(nominal[:3, 3], d_nominal[valid], column[valid] + 0.5,
                                         nominal, proj)
                  - instrument.triangulate(nominal[:3, 3], d_nominal[valid], column[valid] - 0.5,
                                           nominal, proj))
    causes = np.full(cam.height * cam.width, BACKGROUND, np.uint8)
    causes[pixels] = code
    true_causes = np.full(cam.height * cam.width, BACKGROUND, np.uint8)
    true_causes[pixels] = _true_causes(light, sums["peak"], tc, sensor)
    return Scan(viewpoint, measured[valid], step * sigma_column, b_fine[valid],
                est_normals[~grazing] @ nominal[:3, :3].T, pixels[valid], causes.reshape(shape),
                true_causes.reshape(shape), true_pose, *images, time.perf_counter() - start)


@dataclasses.dataclass(frozen=True)
class _Light:
    """What the world sends to each camera pixel that sees the part (arrays (n,), float32).

    ``ambient`` and ``full_white`` are the pixel's level under room light alone and the
    projector's full-white addition (DN); ``amplitude`` and ``phases`` hold, per fringe
    level, the fringe amplitude b the camera resolves and the projected phase. The rest is
    the geometry the truth map is judged from.
    """

    pixels: np.ndarray
    ambient: np.ndarray
    full_white: np.ndarray
    amplitude: list
    phases: list
    lit: np.ndarray
    depth: np.ndarray
    cos_camera: np.ndarray
    cos_projector: np.ndarray


def _illuminate(ws: WorldScene, tc, sensor: SensorConfig, cam, proj, pose) -> _Light | None:
    """The world's side of Γ: cast, shade and blur, from where the sensor really is."""
    rays = _sensor_rays(tc)
    origin = pose[:3, 3]
    directions = rays @ pose[:3, :3].T.astype(np.float32)
    cast = ws.scene.cast_rays(o3d.core.Tensor(np.hstack(
        [np.broadcast_to(origin.astype(np.float32), directions.shape), directions])))
    prim = cast["primitive_ids"].numpy()
    pixels = np.flatnonzero(prim != NO_HIT)
    if len(pixels) == 0:
        return None
    prim = prim[pixels]
    d = directions[pixels]
    points = origin + cast["t_hit"].numpy()[pixels, None].astype(float) * d
    uv = cast["primitive_uvs"].numpy()[pixels]
    corners = ws.corner_normals[prim]
    normals, _ = _unit((1 - uv[:, :1] - uv[:, 1:]) * corners[:, 0] + uv[:, :1] * corners[:, 1]
                       + uv[:, 1:] * corners[:, 2])
    to_camera = -d
    cos_camera = np.einsum("ij,ij->i", normals, to_camera)
    normals *= np.where(cos_camera < 0, -1, 1).astype(np.float32)[:, None]  # a sheet's back
    cos_camera = np.abs(cos_camera)

    # the projector: where its light falls, how strongly, with which fringe phase
    proj_centre = pose[:3, :3] @ proj.centre + pose[:3, 3]
    to_proj, proj_distance = _unit((proj_centre - points).astype(np.float32))
    xp, yp, depth_p = instrument.project(points, pose, proj)
    in_frustum = (depth_p > 0) & (xp >= 0) & (xp < proj.width) & (yp >= 0) & (yp < proj.height)
    # shadow test: rays scaled to reach the projector at t = 1, started just off the surface
    blocked = ws.scene.test_occlusions(o3d.core.Tensor(np.hstack(
        [(points + 0.05 * to_proj).astype(np.float32), to_proj * (proj_distance[:, None] - 0.1)])),
        tnear=0.0, tfar=1.0).numpy()
    cos_projector = np.einsum("ij,ij->i", normals, to_proj)
    lit = in_frustum & ~blocked & (cos_projector > 0)

    # regions are in the part's frame; a one-region world needs no coordinates at all
    local = (trimesh.transform_points(points, ws.part_from_base) if len(ws.world.regions) > 1
             else points)
    m = {k: v.astype(np.float32) for k, v in ws.world.materials_at(local).items()}
    full_white = instrument.projector_light(normals, to_proj, to_camera, proj_distance, m, tc,
                                            sensor) * lit
    ambient = ws.settings.ambient_dn * sensor.exposure * m["ka"] * m["albedo"]

    # fringe amplitude per level after the pixel aperture and the defocus blur
    depth = ((points - origin) @ pose[:3, 2]).astype(np.float32)
    blur = instrument.defocus_blur_px(depth, tc).astype(np.float32)
    slope = _image_gradient(xp, pixels, shape=(cam.height, cam.width))  # proj px per cam px
    amplitude = [(full_white / 2 * instrument.modulation_transfer(c / proj.width * slope, blur)
                  ).astype(np.float32) for c in sensor.fringe_counts]
    phases = [(2 * np.pi * c / proj.width * xp).astype(np.float32) for c in sensor.fringe_counts]
    return _Light(pixels, ambient.astype(np.float32), full_white.astype(np.float32), amplitude,
                  phases, lit, depth, cos_camera, np.clip(cos_projector, -1, 1))


def _verdict(b_fine, residual, light, level, saturated, sensor: SensorConfig) -> np.ndarray:
    """The image processor's cause per pixel, from the pixel's own images only.

    Steps at full scale mean glare; no projector light (white minus black) means shadow, or
    background when nothing is lit at all; weak modulation, or fringe levels that disagree,
    mean low contrast. Focus and grazing are judged after triangulation.
    """
    code = np.full(len(b_fine), VALID, np.uint8)
    code[(b_fine < sensor.min_modulation_dn)
         | (residual > sensor.max_unwrap_residual * np.pi)] = LOW_CONTRAST
    no_light = light < sensor.shadow_dn
    code[no_light] = SHADOW
    code[no_light & (level < sensor.background_dn)] = BACKGROUND
    code[saturated > 0] = GLARE
    return code


def _image_gradient(values, pixels, shape) -> np.ndarray:
    """(n,) float: |∇values| over the image grid at ``pixels`` (values per pixel)."""
    image = np.full(shape[0] * shape[1], np.nan)
    image[pixels] = values
    image = image.reshape(shape)
    gy, gx = np.gradient(image)
    slope = np.hypot(gx, gy).ravel()[pixels]
    # no neighbour on one side (the part's outline): the typical slope stands in
    missing = ~np.isfinite(slope)
    if missing.any():
        slope[missing] = np.nanmedian(slope) if np.isfinite(slope).any() else 1.0
    return slope


def _extreme_cosine(phase, steps: int) -> np.ndarray:
    """(n,) float: max over the N steps of cos(φ + δ_k), the brightest step's share of b."""
    spacing = 2 * np.pi / steps
    r = np.mod(phase, spacing)
    return np.cos(np.minimum(r, spacing - r))


def _expose(ambient, full_white, amplitude, phases, sensor: SensorConfig, shots, rng) -> dict:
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
        ``black``, ``white`` and ``level`` (sums over frames), ``sin`` and ``cos`` (lists per
        level of Σ I·sin δ, Σ I·cos δ), ``saturated`` (frames at full scale) and ``peak`` (the
        brightest noiseless fringe frame).
    """
    full = sensor.full_scale_dn
    offset = ambient + full_white / 2
    peak = np.max([offset + b * _extreme_cosine(p, sensor.phase_steps)
                   for b, p in zip(amplitude, phases)], axis=0)
    trough = np.min([offset - b * _extreme_cosine(p + np.pi, sensor.phase_steps)
                     for b, p in zip(amplitude, phases)], axis=0)
    # saturation must be seen where it can happen (4σ); clipping at 0 from 2σ away biases a
    # frame by under 0.01σ, far below its noise
    near_limit = ((peak + 4 * instrument.intensity_sigma_dn(peak, sensor) >= full)
                  | (trough - 2 * instrument.intensity_sigma_dn(trough, sensor) <= 0))
    out = {"peak": peak, "black": 0.0, "white": 0.0}
    for _ in range(shots):  # the black and white frames, always exposed frame by frame
        out["black"] = out["black"] + _frame(ambient, sensor, rng)
        out["white"] = out["white"] + _frame(ambient + full_white, sensor, rng)
    # each kind of exposure in pieces on several threads (numpy releases the GIL in its loops),
    # each piece with its own child generator
    jobs = [(index, expose) for mask, expose in ((near_limit, _frames), (~near_limit, _sums))
            for index in np.array_split(np.flatnonzero(mask), PIECES // 2)]
    with concurrent.futures.ThreadPoolExecutor(THREADS) as pool:
        results = list(pool.map(
            lambda job: job[1](offset[job[0]], [b[job[0]] for b in amplitude],
                               [p[job[0]] for p in phases], sensor, shots, job[2]),
            [(index, expose, child) for (index, expose), child in zip(jobs, rng.spawn(len(jobs)))]))
    for (index, _), got in zip(jobs, results):
        for key, value in got.items():
            if isinstance(value, list):
                out.setdefault(key, [np.zeros(len(offset), np.float32) for _ in value])
                for whole, piece in zip(out[key], value):
                    whole[index] = piece
            else:
                out.setdefault(key, np.zeros(len(offset), np.float32))[index] = value
    return out


def _frame(clean, sensor: SensorConfig, rng) -> np.ndarray:
    """One camera frame: ``clean`` (n,) DN plus noise, clipped to [0, full scale], rounded."""
    # the rounding below adds the quantisation noise itself
    noisy = clean + instrument.intensity_sigma_dn(clean, sensor, quantised=False) * \
        rng.standard_normal(clean.shape, dtype=np.float32)
    return np.rint(np.clip(noisy, 0.0, sensor.full_scale_dn))


def _frames(offset, amplitude, phases, sensor: SensorConfig, shots, rng) -> dict:
    """The fringe sums of :func:`_expose`, frame by frame (noise, clipping, quantisation)."""
    deltas = fringe.shifts(sensor.phase_steps)
    cos_phase, sin_phase = [np.cos(p) for p in phases], [np.sin(p) for p in phases]
    zero = np.zeros(len(offset))
    out = {"level": zero, "saturated": zero, "sin": [zero] * len(phases),
           "cos": [zero] * len(phases)}
    for _ in range(shots):  # frames, not pixels: each line below is vectorised
        for level, (b, c, s) in enumerate(zip(amplitude, cos_phase, sin_phase)):
            for delta in deltas:
                image = _frame(offset + b * (c * np.cos(delta) - s * np.sin(delta)), sensor, rng)
                out["saturated"] = out["saturated"] + (image >= sensor.full_scale_dn)
                out["level"] = out["level"] + image
                out["sin"][level] = out["sin"][level] + image * np.sin(delta)
                out["cos"][level] = out["cos"][level] + image * np.cos(delta)
    return out


def _sums(offset, amplitude, phases, sensor: SensorConfig, shots, rng) -> dict:
    """The fringe sums of :func:`_expose` drawn as Gaussians, for pixels no frame clips.

    Σ_k I_k·sin δ_k over N steps and M shots has mean −(N·M/2)·b·sin φ and variance
    M·Σ_k σ²(I_k)·sin² δ_k; likewise for cos, with covariance M·Σ_k σ²(I_k)·sin δ_k·cos δ_k
    (zero unless N = 3). The level sum's small correlation with them is left out.
    """
    def gauss(mean, variance):
        return mean + np.sqrt(variance) * rng.standard_normal(mean.shape, dtype=np.float32)

    def var(clean):
        return shots * instrument.intensity_sigma_dn(clean, sensor) ** 2

    n, m = sensor.phase_steps, shots
    deltas = fringe.shifts(n)
    out = {"level": gauss(len(phases) * n * m * offset, len(phases) * n * var(offset)),
           "saturated": np.zeros(len(offset)), "sin": [], "cos": []}
    # σ²(I) is affine in I, so each variance is that at the offset plus g·b times a
    # trigonometric sum over the steps: Σ w(δ)·cos(φ + δ) = cos φ·Σ w cos δ − sin φ·Σ w sin δ
    gain = m * sensor.full_scale_dn / sensor.full_well_e
    base = var(offset)
    weights = {"ss": np.sin(deltas) ** 2, "cc": np.cos(deltas) ** 2,
               "sc": np.sin(deltas) * np.cos(deltas)}
    for b, p in zip(amplitude, phases):
        c, s = np.cos(p), np.sin(p)
        v_ss, v_cc, v_sc = (
            base * wt.sum() + gain * b * (c * (wt * np.cos(deltas)).sum()
                                          - s * (wt * np.sin(deltas)).sum())
            for wt in weights.values())
        z1 = rng.standard_normal(len(offset), dtype=np.float32)
        z2 = rng.standard_normal(len(offset), dtype=np.float32)
        a = np.sqrt(v_ss)
        out["sin"].append(-n * m / 2 * b * s + a * z1)
        out["cos"].append(n * m / 2 * b * c + v_sc / a * z1 + np.sqrt(
            np.maximum(v_cc - v_sc ** 2 / v_ss, 0.0)) * z2)
    return out


def _display_images(light: _Light, sensor: SensorConfig, rng, shape):
    """One fringe image (finest level, first step) and the white image, as a camera saw them."""
    offset = light.ambient + light.full_white / 2
    fine = _frame(offset + light.amplitude[-1] * np.cos(light.phases[-1]), sensor, rng)
    white = _frame(light.ambient + light.full_white, sensor, rng)
    scale = 255.0 / sensor.full_scale_dn  # 8-bit pictures whatever the camera's depth
    return (_to_image(fine * scale, light.pixels, shape),
            _to_image(white * scale, light.pixels, shape))


def _to_image(values, pixels, shape) -> np.ndarray:
    image = np.zeros(shape[0] * shape[1], np.uint8)
    image[pixels] = np.clip(values, 0, 255).astype(np.uint8)
    return image.reshape(shape)


def _unit(vectors):
    """(n, 3) vectors scaled to unit length, and their lengths (n,)."""
    length = np.sqrt(np.einsum("ij,ij->i", vectors, vectors))
    return vectors / np.where(length > 0, length, 1.0)[:, None], length


def _one_sided(z, known, step: int, axis: int):
    """Depth slope per pixel over ``step`` pixels along ``axis``, on the pixel's own face.

    On a smooth surface the forward and backward slopes agree and their mean (a central
    difference) is used. Near an edge of the part they do not: one of the two crosses it, and
    the flatter one, which stays on the pixel's own face, is used, so creases and steps do not
    bend the normals of their neighbours. Returns the slope (h, w) in mm per pixel and where
    it exists.
    """
    forward = np.full_like(z, np.nan)
    backward = np.full_like(z, np.nan)
    ahead = [slice(None)] * 2
    here = [slice(None)] * 2
    ahead[axis], here[axis] = slice(step, None), slice(None, -step)
    ahead, here = tuple(ahead), tuple(here)
    valid = np.where(known, z, np.nan)
    forward[here] = (valid[ahead] - valid[here]) / step
    backward[ahead] = (valid[ahead] - valid[here]) / step
    # noise alone moves a smoothed slope by a few hundredths of a mm per pixel
    agree = np.abs(forward - backward) <= 0.25 * np.maximum(np.abs(forward), np.abs(backward)) + 0.05
    flatter = np.where(np.abs(forward) <= np.abs(backward), forward, backward)
    flatter = np.where(np.isnan(forward), backward, np.where(np.isnan(backward), forward, flatter))
    slope = np.where(agree, (forward + backward) / 2, flatter)
    return slope, np.isfinite(slope)


def _grazing(depth, pixels, shape, cam, proj, tc: TaskConstraints, stride: int = 4):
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

    Returns
    -------
    normals : (m, 3) float
        Unit normals toward the camera, in the sensor frame; NaN where undefined.
    grazing : (m,) bool
    """
    h, w = shape
    z = np.zeros(h * w, np.float32)
    mask = np.zeros(h * w, np.float32)
    z[pixels] = depth
    mask[pixels] = 1.0
    z, mask = z.reshape(h, w), mask.reshape(h, w)
    weight = cv2.blur(mask, (5, 5))
    smooth = cv2.blur(z * mask, (5, 5)) / np.maximum(weight, 1e-6)
    z_u, ok_u = _one_sided(smooth, mask > 0, stride, axis=1)
    z_v, ok_v = _one_sided(smooth, mask > 0, stride, axis=0)
    ray = _sensor_rays(tc)[pixels]
    x, y = ray[:, 0] / ray[:, 2], ray[:, 1] / ray[:, 2]  # (u - cx)/fx and (v - cy)/fy
    zu, zv, zz = z_u.ravel()[pixels], z_v.ravel()[pixels], smooth.ravel()[pixels]
    tangent_u = np.column_stack([x * zu + zz / np.float32(cam.fx), y * zu, zu])
    tangent_v = np.column_stack([x * zv, y * zv + zz / np.float32(cam.fy), zv])
    normal, length = _unit(np.cross(tangent_v, tangent_u))
    ok = ok_u.ravel()[pixels] & ok_v.ravel()[pixels] & (length > 0)
    to_camera = -ray
    normal *= np.where(np.einsum("ij,ij->i", normal, to_camera) < 0, -1, 1).astype(
        np.float32)[:, None]
    point = ray * (zz / ray[:, 2])[:, None]  # zz is depth along the axis, not range
    to_proj, _ = _unit(proj.centre.astype(np.float32) - point)
    cos2, cos1 = np.cos(np.radians([tc.theta2_deg, tc.theta1_deg]))
    grazing = ok & ((np.einsum("ij,ij->i", normal, to_camera) < cos2)
                    | (np.einsum("ij,ij->i", normal, to_proj) < cos1))
    return np.where(ok[:, None], normal, np.nan), grazing


def _true_causes(light: _Light, peak, tc: TaskConstraints, sensor: SensorConfig) -> np.ndarray:
    """The simulator's truth per hit pixel, in the same order of precedence as the sensor."""
    near, far = tc.focus_limits_mm
    cos2, cos1 = np.cos(np.radians([tc.theta2_deg, tc.theta1_deg]))
    code = np.full(len(light.lit), VALID, np.uint8)
    code[(light.cos_camera < cos2) | (light.cos_projector < cos1)] = GRAZING
    code[(light.depth < near) | (light.depth > far)] = OUT_OF_FOCUS
    code[light.amplitude[-1] < sensor.min_modulation_dn] = LOW_CONTRAST
    code[~light.lit] = SHADOW
    code[light.lit & (peak >= sensor.full_scale_dn)] = GLARE
    return code
