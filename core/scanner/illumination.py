"""Γ's illumination: the camera's rays meet the as-built part (Open3D ray casting), a second
cast toward the projector finds the shadows, and Phong shading with the true material and
1/d² fall-off gives each lit pixel's fringe offset and amplitude (Eqn 2.11), in DN, with the
defocus blur and pixel aperture's loss of amplitude. Arrays are per pixel hit (mm, DN)."""

from __future__ import annotations

import dataclasses
import functools
import typing

import numpy as np
import open3d as o3d
import trimesh

from core import sensor as instrument
from core.compiled import in_ranges, jit
from core.constraints import TaskConstraints
from core.part import corner_normals
from core.sensor import SensorConfig

if typing.TYPE_CHECKING:
    from core.scanner.scene import WorldScene


NO_HIT = np.iinfo(np.uint32).max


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
