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

from core.model import sensor as instrument
from core.runtime.compiled import in_ranges, jit
from core.model.part import corner_normals
from core.model.sensor import Sensor

if typing.TYPE_CHECKING:
    from core.scanner.world_scene import WorldScene


NO_HIT = np.iinfo(np.uint32).max


class Cast(typing.NamedTuple):
    """The camera's cast (Open3D): its rays (h * w, 6) float32, and per ray the hit distance
    (mm), the barycentric coordinates (h * w, 2) and the triangle (NO_HIT where none)."""

    rays: np.ndarray
    t_hit: np.ndarray
    uvs: np.ndarray
    prim: np.ndarray


class Projector(typing.NamedTuple):
    """Where the projector really is: its centre (3,) mm, the base-to-device rotation (3, 3)
    and translation (3,), and fx, fy, cx, cy, width, height (6,) in px."""

    centre: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    intrinsics: np.ndarray


class Surfaced(typing.NamedTuple):
    """:func:`_surface`'s output per hit pixel (n,), written in place: the points (n, 3) mm,
    the geometry (5, n), the projector column x_p (px) and whether it is in the projector's
    field, the shadow rays (n, 6), and the x_p image (h * w,)."""

    points: np.ndarray
    geometry: np.ndarray
    xp: np.ndarray
    in_frustum: np.ndarray
    towards_projector: np.ndarray
    xp_image: np.ndarray


class Lit(typing.NamedTuple):
    """What :func:`_shade` reads per hit pixel (n,): the geometry (5, n), in the projector's
    field, shadowed, the world's region, the fringe slope (projector px per camera px) and
    x_p (px)."""

    geometry: np.ndarray
    in_frustum: np.ndarray
    blocked: np.ndarray
    region: np.ndarray
    slope: np.ndarray
    xp: np.ndarray


class Lighting(typing.NamedTuple):
    """The light's model: the regions' materials (r, 5) ka, kd, ks, n, albedo; the fringe
    counts (levels,) across the projector's width (px); the room's level, the projector's
    white level (DN) at ``reference_mm``; the lens (4,) focal, focus, aperture, pitch."""

    materials: np.ndarray
    counts: np.ndarray
    proj_width: float
    ambient_dn: float
    white_dn: float
    reference_mm: float
    lens: np.ndarray


class Shading(typing.NamedTuple):
    """:func:`_shade`'s output per hit pixel, written in place: lit (n,), the ambient and
    full-white levels (2, n) DN, and each level's amplitude and phase (levels, n)."""

    lit: np.ndarray
    levels: np.ndarray
    amplitude: np.ndarray
    phases: np.ndarray


def _world_rays(device: Sensor, distortion: tuple) -> np.ndarray:
    """(h * w, 3) float32: the rays the camera really casts through its distorting lens
    (the world's truth); the nominal rays when there is none."""
    if not any(distortion):
        return device.rays
    return _lens_rays(device, distortion)


@functools.lru_cache(maxsize=4)
def _lens_rays(device: Sensor, distortion: tuple) -> np.ndarray:
    """:func:`_world_rays` through a distorting lens, cached per sensor and distortion."""
    return instrument.lens_rays(device.camera, distortion).astype(np.float32)


@dataclasses.dataclass(frozen=True)
class Light:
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


def illuminate(ws: WorldScene, device: Sensor, proj, pose) -> Light | None:
    """The world's side of Γ: cast, shade and blur, from where the sensor really is
    (``pose`` (4, 4), base from sensor), its projector ``proj`` where the world mounts it.

    The camera's rays meet the part (Open3D); :func:`_surface` finds, per hit pixel, the
    shading normal, the projector's direction and the projected pattern position; a second
    cast toward the projector finds the shadows; :func:`_shade` gives the Phong levels
    (Eqn 2.11) and each fringe level's amplitude after the pixel aperture and the blur.
    """
    rays = _world_rays(device, ws.settings.distortion)
    cam = device.camera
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
    rotation, translation = instrument.device_transform(pose, proj)
    projector = Projector(
        centre=pose[:3, :3] @ proj.centre + pose[:3, 3], rotation=rotation,
        translation=translation,
        intrinsics=np.array([proj.fx, proj.fy, proj.cx, proj.cy, proj.width, proj.height], float))
    xp_image = np.full((cam.height, cam.width), np.nan)
    out = Surfaced(points=np.empty((n, 3)),
                   geometry=np.empty((5, n), np.float32),  # cos_c, cos_p, L·V, d_p, depth
                   xp=np.empty(n), in_frustum=np.empty(n, np.bool_),
                   towards_projector=np.empty((n, 6), np.float32), xp_image=xp_image.reshape(-1))
    in_ranges(_surface, n, pixels, Cast(rays=camera_rays, t_hit=cast["t_hit"].numpy(),
                                        uvs=cast["primitive_uvs"].numpy(), prim=prim),
              ws.corner_normals, origin, pose[:3, 2].copy(), projector, out)
    points, geometry, xp = out.points, out.geometry, out.xp
    # shadow test: rays scaled to reach the projector at t = 1, started just off the surface
    blocked = ws.scene.test_occlusions(o3d.core.Tensor.from_numpy(out.towards_projector),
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

    counts = np.array(device.config.fringe_counts, float)
    lighting = Lighting(materials=ws.world.material_table(), counts=counts,
                        proj_width=float(proj.width),
                        ambient_dn=float(ws.settings.ambient_dn * device.config.exposure),
                        white_dn=device.white_dn, reference_mm=device.reference_mm,
                        lens=np.array(device.lens))
    shading = Shading(lit=np.empty(n, np.bool_),
                      levels=np.empty((2, n), np.float32),  # ambient, full white
                      amplitude=np.empty((len(counts), n), np.float32),
                      phases=np.empty((len(counts), n), np.float32))
    in_ranges(_shade, n, Lit(geometry=geometry, in_frustum=out.in_frustum, blocked=blocked,
                             region=region.astype(np.int64), slope=slope, xp=xp),
              lighting, shading)
    levels = shading.levels
    return Light(pixels, levels[0], levels[1], shading.amplitude, shading.phases, shading.lit,
                  geometry[4], geometry[0], np.clip(geometry[1], -1, 1))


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
def _surface(start, stop, pixels, cast, corner_normals, origin, axis, projector, out):
    """Per hit pixel (``pixels`` (n,) into the camera's :class:`Cast`): the surface point (mm),
    the shading normal N interpolated from the triangle's ``corner_normals`` (turned toward the
    camera on a sheet's back), and from it the geometry (5, n): cos(N, V), cos(N, L), L·V, the
    distance to the :class:`Projector` (mm) and the depth along the camera ``axis`` (mm), V and
    L unit vectors to camera and projector; the projector column x_p of the point and whether
    it lies in the projector's field; and the shadow ray toward the projector (Open3D,
    reaching it at t = 1). Written into ``out`` (:class:`Surfaced`).
    """
    camera_rays, t_hit, uvs, prim = cast.rays, cast.t_hit, cast.uvs, cast.prim
    proj_centre, proj_rotation = projector.centre, projector.rotation
    proj_translation = projector.translation
    fx, fy, cx, cy, width, height = projector.intrinsics
    points, geometry, xp, in_frustum = out.points, out.geometry, out.xp, out.in_frustum
    towards_projector, xp_image = out.towards_projector, out.xp_image
    for i in range(start, stop):
        p = pixels[i]
        d = (camera_rays[p, 3], camera_rays[p, 4], camera_rays[p, 5])
        t = t_hit[p]
        point = (origin[0] + t * d[0], origin[1] + t * d[1], origin[2] + t * d[2])
        u, v = uvs[p, 0], uvs[p, 1]
        c = corner_normals[prim[p]]
        normal, _ = unit3(((1 - u - v) * c[0, 0] + u * c[1, 0] + v * c[2, 0],
                            (1 - u - v) * c[0, 1] + u * c[1, 1] + v * c[2, 1],
                            (1 - u - v) * c[0, 2] + u * c[1, 2] + v * c[2, 2]))
        cos_camera = -dot3(normal, d)
        if cos_camera < 0:  # a sheet's back
            normal = (-normal[0], -normal[1], -normal[2])
            cos_camera = -cos_camera
        to_proj, distance = unit3((proj_centre[0] - point[0], proj_centre[1] - point[1],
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
        geometry[1, i] = dot3(normal, to_proj)
        geometry[2, i] = -dot3(to_proj, d)
        geometry[3, i] = distance
        geometry[4, i] = t * (d[0] * axis[0] + d[1] * axis[1] + d[2] * axis[2])


@jit
def dot3(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@jit
def unit3(a):
    """A 3-vector (tuple) scaled to unit length (left as it is if zero), and its length."""
    length = np.sqrt(dot3(a, a))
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
def _shade(start, stop, seen, lighting, out):
    """Per hit pixel (``seen`` :class:`Lit`): whether the projector lights it, its ambient and
    full-white levels (DN, Phong with the region's true material, Eqn 2.11), and per fringe
    level (``lighting.counts`` across the projector) the amplitude b the camera keeps after
    the pixel aperture and the defocus blur of the thin lens, and the projected phase
    2π·count·x_p/W; written into ``out`` (:class:`Shading`)."""
    geometry, in_frustum, blocked = seen.geometry, seen.in_frustum, seen.blocked
    region, slope, xp = seen.region, seen.slope, seen.xp
    materials, counts, proj_width = lighting.materials, lighting.counts, lighting.proj_width
    ambient_dn, white_dn = lighting.ambient_dn, lighting.white_dn
    reference_mm = lighting.reference_mm
    lit, levels, amplitude, phases = out.lit, out.levels, out.amplitude, out.phases
    focal, focus, aperture, pitch = lighting.lens
    for i in range(start, stop):
        cos_camera, cos_projector, l_dot_v, distance, depth = geometry[:, i]
        ka, kd, ks, n, albedo = materials[region[i]]
        lit[i] = in_frustum[i] & (not blocked[i]) & (cos_projector > 0)
        white = (instrument.projector_white(cos_projector, cos_camera, l_dot_v, distance,
                                            (ka, kd, ks, n, albedo), white_dn, reference_mm)
                 if lit[i] else 0.0)
        levels[0, i] = ambient_dn * ka * albedo
        levels[1, i] = white
        blur = instrument.blur_circle_px(depth, focal, focus, aperture, pitch)
        for level in range(len(counts)):
            frequency = counts[level] / proj_width
            amplitude[level, i] = white / 2 * instrument.pixel_and_disc_mtf(
                frequency * slope[i], blur)
            phases[level, i] = 2 * np.pi * frequency * xp[i]
