"""Γ's image processor: the phase decoded and unwrapped from the frames' sums, a verdict
(:data:`CAUSE_NAMES`) for every pixel (valid, or why it is rejected), triangulation of the
valid ones with the *nominal* sensor pose, grazing views found from the depth map's normals;
and the simulator's own true cause of every pixel, kept beside the sensor's for the tests."""

from __future__ import annotations

import typing

import cv2
import numpy as np

from core.model import fringe, sensor as instrument
from core.runtime.compiled import elementwise, in_ranges, jit
from core.scanner.illumination import Light, dot3, unit3
from core.model.sensor import Sensor, SensorConfig


CAUSE_NAMES = ("valid", "background", "shadow", "glare", "low_contrast", "out_of_focus",
               "grazing")
VALID, BACKGROUND, SHADOW, GLARE, LOW_CONTRAST, OUT_OF_FOCUS, GRAZING = range(7)


class FrameSums(typing.NamedTuple):
    """What the exposure leaves per hit pixel (:func:`core.scanner.exposure.take_shots`), in DN:
    the black and white frames (n,), the sum of every level's frames (n,), the sines and
    cosines of each level's phase steps (levels, n), and the saturated flag (n,)."""

    black: np.ndarray
    white: np.ndarray
    level: np.ndarray
    sin: np.ndarray
    cos: np.ndarray
    saturated: np.ndarray


class Fringes(typing.NamedTuple):
    """The fringe code: periods across the projector per level (levels,) float, phase
    steps N and shots M."""

    counts: np.ndarray
    steps: int
    shots: int


class Camera(typing.NamedTuple):
    """The nominal camera the processor triangulates with: its rotation (3, 3) and origin (3,)
    in the base frame (mm), its focus limits D1, D2 (2,) mm and its noise model (3,)
    (:func:`core.model.sensor.camera_noise`)."""

    rotation: np.ndarray
    origin: np.ndarray
    focus: np.ndarray
    noise: np.ndarray


class Calibrated(typing.NamedTuple):
    """A calibration's per-pixel depth coefficients (h * w, 3) and phase look-up table; both
    empty without one."""

    coefficients: np.ndarray
    lut: np.ndarray


class Planes(typing.NamedTuple):
    """The nominal projector for triangulation: its x and z axes and centre in the base
    frame (3,) float each (mm), and its principal point, focal length and width (px)."""

    x_axis: np.ndarray
    z_axis: np.ndarray
    centre: np.ndarray
    cx: float
    fx: float
    width: float


class Judgement(typing.NamedTuple):
    """The image processor's thresholds: minimum modulation (DN), largest unwrapping
    disagreement (rad), shadow and background levels (DN)."""

    min_modulation_dn: float
    max_residual: float
    shadow_dn: float
    background_dn: float


class DepthView(typing.NamedTuple):
    """What the depth map's normals are judged with: the camera's pixel rays (h * w, 3), its
    focal lengths fx, fy (px), the projector's centre in the camera frame (3,) mm, the
    cosines of θ2 and θ1 (2,) and the base-from-sensor rotation (3, 3)."""

    rays: np.ndarray
    fx: float
    fy: float
    proj_centre: np.ndarray
    cosines: np.ndarray
    rotation: np.ndarray


class DepthNormals(typing.NamedTuple):
    """Per measured pixel (m,): the depth map's unit normal (m, 3) in the base frame (NaN
    where undefined), and whether it is beyond θ2 of the camera or θ1 of the projector."""

    normals: np.ndarray
    grazing: np.ndarray


class Decoded(typing.NamedTuple):
    """The processor's output per hit pixel (n,), written in place: cause code (uint8),
    points (n, 3) mm, depth along the camera axis (mm), σ along the ray (mm), the finest
    level's modulation (DN) and the decoded projector column (px)."""

    code: np.ndarray
    points: np.ndarray
    depth: np.ndarray
    sigma_mm: np.ndarray
    modulation_dn: np.ndarray
    column: np.ndarray


def process_images(sums: dict, pixels, nominal, device: Sensor, shots: int,
                   calibration=None) -> dict:
    """The image processor at each hit pixel: decode, unwrap, judge, triangulate (Eqn 2.5).

    ``pixels`` (n,) index the camera image; ``nominal`` (4, 4) is the pose the sensor
    believes. Without a calibration the camera ray meets the plane of the decoded projector
    column of ``device``'s nominal pinhole pair; with one, the phase is corrected by its
    look-up table, the ray is the calibrated camera's and the depth is the pixel's own fit of
    depth to column.

    Returns
    -------
    dict
        ``code`` (n,) uint8 (valid until focus; grazing is judged after), ``points`` (n, 3)
        measured with the ``nominal`` pose (mm, base frame), ``depth`` (n,) along the camera
        axis (mm), ``sigma_mm`` (n,) the estimated σ along the ray and ``modulation_dn`` (n,)
        the finest level's modulation B, ``column`` (n,) the decoded projector column (px).
    """
    n = len(pixels)
    out = Decoded(code=np.empty(n, np.uint8), points=np.empty((n, 3)), depth=np.empty(n),
                  sigma_mm=np.empty(n), modulation_dn=np.empty(n), column=np.empty(n))
    tc, sensor, proj = device.tc, device.config, device.projector
    if calibration is None:
        rays, coefficients, lut = device.rays, np.empty((0, 3), np.float32), np.empty(0)
    else:
        rays, coefficients, lut = (calibration.rays, calibration.depth_coefficients,
                                   calibration.phase_lut)
    frames = FrameSums(black=sums["black"], white=sums["white"], level=sums["level"],
                       sin=sums["sin"], cos=sums["cos"], saturated=sums["saturated"])
    fringes = Fringes(counts=np.array(sensor.fringe_counts, float),
                      steps=int(sensor.phase_steps), shots=int(shots))
    x_axis, z_axis, centre = instrument.projector_planes(nominal, proj)
    planes = Planes(x_axis=x_axis, z_axis=z_axis, centre=centre, cx=float(proj.cx),
                    fx=float(proj.fx), width=float(proj.width))
    camera = Camera(rotation=np.ascontiguousarray(nominal[:3, :3]), origin=nominal[:3, 3].copy(),
                    focus=np.array(tc.focus_limits_mm, float),
                    noise=np.array(device.noise))
    in_ranges(_decode_and_triangulate, n, pixels, rays, frames, fringes, camera, planes,
              _judgement(sensor), Calibrated(coefficients=coefficients, lut=lut), out)
    return out._asdict()


@jit
def _decode_and_triangulate(start, stop, pixels, rays, frames, fringes, camera, planes, judgement,
                            calibrated, out):
    """Per hit pixel: wrapped phase per level and its modulation (N-step decoding), the finest
    phase unwrapped coarse to fine and corrected by the phase-error ``lut`` (if not empty),
    the cause (:func:`_pixel_cause`), the point on the camera ray at the decoded projector
    column (:func:`_ray_distance`, Eqn 2.5) and its σ along the ray from
    σ_φ = √2·σ_I/(√(M·N)·B) through the change of distance per projector column.

    ``pixels`` (n,) index the camera's ``rays`` (h * w, 3); ``frames`` :class:`FrameSums`,
    ``fringes`` :class:`Fringes`, ``camera`` :class:`Camera`, ``planes`` :class:`Planes`,
    ``judgement`` :class:`Judgement`, ``calibrated`` :class:`Calibrated`; the results go to
    ``out`` (:class:`Decoded`).
    """
    black, white, level_sum = frames.black, frames.white, frames.level
    sin_sums, cos_sums, saturated = frames.sin, frames.cos, frames.saturated
    counts, steps, shots = fringes.counts, fringes.steps, fringes.shots
    code, points, depth, sigma_mm = out.code, out.points, out.depth, out.sigma_mm
    modulation_dn, columns = out.modulation_dn, out.column
    rotation, origin, focus, noise = camera.rotation, camera.origin, camera.focus, camera.noise
    coefficients, lut = calibrated.coefficients, calibrated.lut
    levels = len(counts)
    to_column = planes.width / (2 * np.pi * counts[-1])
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
                               saturated[i], judgement.min_modulation_dn,
                               judgement.max_residual, judgement.shadow_dn,
                               judgement.background_dn)
        ray = rays[pixels[i]]
        direction = (rotation[0, 0] * ray[0] + rotation[0, 1] * ray[1] + rotation[0, 2] * ray[2],
                     rotation[1, 0] * ray[0] + rotation[1, 1] * ray[1] + rotation[1, 2] * ray[2],
                     rotation[2, 0] * ray[0] + rotation[2, 1] * ray[1] + rotation[2, 2] * ray[2])
        distance = _ray_distance(column, pixels[i], ray[2], coefficients, origin, direction,
                                 planes)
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
                                 direction, planes)
                   - _ray_distance(column - 0.5, pixels[i], ray[2], coefficients, origin,
                                   direction, planes))
        sigma_mm[i] = step * sigma_column


@jit
def _ray_distance(column, pixel, ray_z, coefficients, origin, direction, planes):
    """Distance (mm) along a camera ray to the point at projector column x_p.

    With per-pixel ``coefficients`` (h * w, 3) (a calibration), the pixel's own fit of depth
    to column, z = (c0 + c1·x_p)/(1 + c2·x_p) (the reference-plane model of Eqn 2.5, see
    :mod:`core.evaluation.calibration`), divided by the ray's z; with none (0, 3), the nominal
    ray-plane triangulation with the projector's :class:`Planes`.
    """
    if len(coefficients) == 0:
        return instrument.ray_plane_distance(origin, direction, column, planes.x_axis,
                                             planes.z_axis, planes.centre, planes.cx, planes.fx)
    c = coefficients[pixel]
    return (c[0] + c[1] * column) / (1.0 + c[2] * column) / ray_z


def _judgement(sensor: SensorConfig) -> Judgement:
    """The image processor's thresholds (:class:`Judgement`) of ``sensor``."""
    return Judgement(min_modulation_dn=float(sensor.min_modulation_dn),
                     max_residual=float(sensor.max_unwrap_residual * np.pi),
                     shadow_dn=float(sensor.shadow_dn), background_dn=float(sensor.background_dn))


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


@jit
def _causes_each(out, c):
    """:func:`_pixel_cause` at each element of the columns c."""
    for i in range(out.size):
        out[i] = _pixel_cause(c[0][i], c[1][i], c[2][i], c[3][i], c[4][i], c[5][i], c[6][i],
                              c[7][i], c[8][i])


_causes = elementwise(_causes_each, np.uint8)


def pixel_verdicts(b_fine, residual, light, level, saturated, sensor: SensorConfig) -> np.ndarray:
    """(n,) uint8: :func:`_pixel_cause` at every pixel, from (n,) arrays of its images."""
    return _causes(b_fine, residual, light, level, saturated, *_judgement(sensor))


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


def depth_normals(depth, pixels, device: Sensor, rotation, stride: int = 4, rays=None):
    """Normals from the sensor's own depth map, and whether they exceed θ1 or θ2.

    The depth image (distance along the optical axis) is smoothed over 5 x 5 measured pixels
    (normalised box filter), then differenced over ``stride`` pixels (about 1 mm at the
    defaults) along rows and columns, on the side that stays on the pixel's own face
    (:func:`_one_sided`). With the pinhole X = (u − cx)·z/fx, Y = (v − cy)·z/fy, Z = z the
    tangents follow, and the normal is their cross product.

    Parameters
    ----------
    depth : (m,) float
        Measured depth z (mm, sensor frame) at row-major ``pixels`` (m,) of ``device``'s
        camera image.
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
    tc, cam, proj = device.tc, device.camera, device.projector
    h, w = device.shape
    z = np.zeros(h * w, np.float32)
    mask = np.zeros(h * w, np.float32)
    z[pixels] = depth
    mask[pixels] = 1.0
    z, mask = z.reshape(h, w), mask.reshape(h, w)
    # z is 0 where not measured; only measured pixels get a depth, the rest NaN
    smooth = np.full((h, w), np.nan, np.float32)
    np.divide(cv2.blur(z, (5, 5)), cv2.blur(mask, (5, 5)), out=smooth, where=mask > 0)
    view = DepthView(device.rays if rays is None else rays, float(cam.fx), float(cam.fy),
                     proj.centre.astype(float), np.cos(np.radians([tc.theta2_deg, tc.theta1_deg])),
                     np.ascontiguousarray(rotation))
    out = DepthNormals(np.empty((len(pixels), 3)), np.empty(len(pixels), np.bool_))
    in_ranges(_depth_normals, len(pixels), pixels, smooth, stride, view, out)
    return out.normals, out.grazing


@jit
def _depth_normals(start, stop, pixels, smooth, stride, view, out):
    """Per measured pixel: the normal of the smoothed depth map ``smooth`` (h, w) (mm, NaN
    where not measured) from its slopes (:func:`_one_sided`) and the pinhole tangents of
    ``view`` (:class:`DepthView`), turned toward the camera; grazing where it is beyond θ2
    of the camera or θ1 of the projector. The normal is kept turned into the base frame by
    the view's rotation; both go to ``out`` (:class:`DepthNormals`)."""
    rays, fx, fy, proj_centre = view.rays, view.fx, view.fy, view.proj_centre
    cosines, rotation, normals, grazing = view.cosines, view.rotation, out.normals, out.grazing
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
        normal, length = unit3((tangent_v[1] * tangent_u[2] - tangent_v[2] * tangent_u[1],
                                 tangent_v[2] * tangent_u[0] - tangent_v[0] * tangent_u[2],
                                 tangent_v[0] * tangent_u[1] - tangent_v[1] * tangent_u[0]))
        if not (np.isfinite(z_u) and np.isfinite(z_v) and length > 0):
            for k in range(3):
                normals[j, k] = np.nan
            grazing[j] = False
            continue
        if dot3(normal, ray) > 0:  # turned away from the camera
            normal = (-normal[0], -normal[1], -normal[2])
        to_proj, _ = unit3((proj_centre[0] - ray[0] * zz / ray[2],  # zz: depth, not range
                             proj_centre[1] - ray[1] * zz / ray[2],
                             proj_centre[2] - ray[2] * zz / ray[2]))
        for k in range(3):
            normals[j, k] = (rotation[k, 0] * normal[0] + rotation[k, 1] * normal[1]
                             + rotation[k, 2] * normal[2])
        grazing[j] = (-dot3(normal, ray) < cosines[0]) or (dot3(normal, to_proj) < cosines[1])


def simulated_causes(light: Light, peak, device: Sensor) -> np.ndarray:
    """The simulator's truth per hit pixel, in the same order of precedence as the sensor."""
    tc, sensor = device.tc, device.config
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


@jit
def _truths_each(out, c):
    """:func:`_true_cause` at each element of the columns c."""
    for i in range(out.size):
        out[i] = _true_cause(c[0][i], c[1][i], c[2][i], c[3][i], c[4][i], c[5][i], c[6][i],
                             c[7][i], c[8][i], c[9][i], c[10][i], c[11][i])


_truths = elementwise(_truths_each, np.uint8)
