"""The area sensor: camera and projector pinholes on a baseline, and triangulation (Eqn 2.5).

Sensor frame (see :func:`core.model.viewpoint.sensor_frame`): origin at the camera's optical centre,
+z along the viewing vector, +x toward the projector. The projector sits at (b, 0, 0) and its
axis crosses the camera's at the standoff S. Its fringes run along its columns, so a decoded
phase names a projector column x_p, and a camera ray meets the plane of that column in one
point. That is the triangulation the paper's Eqn 2.5 expresses on a reference plane, in its
general form.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import cv2
import llvmlite.binding
import numba
import numpy as np
from numba.extending import get_cython_function_address

from core.runtime.compiled import elementwise, jit
from core.model.constraints import TaskConstraints
from core.model.reflectance import PhongMaterial, phong_level
from core.settings import need, need_finite, setting

# scipy's Bessel J1 (Cephes), called by symbol name so that numba can cache the code calling it
llvmlite.binding.add_symbol("scipy_special_j1", get_cython_function_address(
    "scipy.special.cython_special", "j1"))
_bessel_j1 = numba.types.ExternalFunction("scipy_special_j1",
                                          numba.types.float64(numba.types.float64))


@dataclasses.dataclass(frozen=True)
class SensorConfig:
    """The instrument's settings ``sensor.*``: projector, fringe code, camera electronics."""

    baseline_mm: float = setting(250.0, "mm", "camera-projector baseline b")
    projector_px: tuple[int, int] = setting((1280, 800), "px", "projector resolution W x H")
    projector_margin: float = setting(
        1.2, "", "how much wider than the camera field the projected field is at S")
    fringe_count: int = setting(
        64, "", "fringes across the projector width at the finest level (period = W/count)")
    unwrap_ratio: int = setting(
        4, "", "fringe-count ratio between levels of the multi-frequency phase unwrapping")
    phase_steps: int = setting(4, "", "N: phase-shifted images per fringe level")
    bit_depth: int = setting(8, "bit", "camera bit depth; full scale is 2^bits - 1 DN")
    full_well_e: float = setting(10000.0, "e-", "electrons at full scale (sets shot noise)")
    read_noise_dn: float = setting(1.0, "DN", "camera read noise, standard deviation")
    projector_dn: float = setting(
        180.0, "DN", "full white on an ideal white matte surface, face on at S, exposure 1")
    exposure: float = setting(1.0, "", "exposure relative to the nominal one")
    frame_rate_hz: float = setting(
        30.0, "Hz", "camera frames per second: a shot's black, white and fringe images take "
        "their count over this (the cycle time's exposures)")
    min_modulation_dn: float = setting(
        2.0, "DN", "image processor: below this fringe modulation a pixel is rejected")
    shadow_dn: float = setting(
        5.0, "DN", "image processor: white minus black below this means no projector light")
    background_dn: float = setting(
        1.5, "DN", "image processor: mean level below this means nothing is there")
    max_unwrap_residual: float = setting(
        0.5, "π rad", "image processor: a larger phase disagreement between levels rejects")

    def __post_init__(self):
        need_finite(self, "sensor")
        need(self.baseline_mm > 0, f"sensor.baseline_mm must be positive (got "
             f"{self.baseline_mm:g}); 200-400 mm is typical")
        need(min(self.projector_px) >= 64, "sensor.projector_px must be at least 64 x 64")
        need(self.projector_margin >= 1.0, "sensor.projector_margin must be at least 1")
        need(isinstance(self.fringe_count, int)
             and 1 <= self.fringe_count <= self.projector_px[0] / 4,
             f"sensor.fringe_count must be a whole number from 1 to {self.projector_px[0] // 4} "
             "(at least 4 projector pixels per fringe)")
        need(isinstance(self.unwrap_ratio, int) and self.unwrap_ratio >= 2,
             "sensor.unwrap_ratio must be a whole number of at least 2")
        need(isinstance(self.phase_steps, int) and 3 <= self.phase_steps <= 16,
             f"sensor.phase_steps must be 3-16 (got {self.phase_steps!r})")
        need(self.bit_depth in (8, 10, 12, 16), "sensor.bit_depth must be 8, 10, 12 or 16")
        for name in ("full_well_e", "projector_dn", "exposure", "max_unwrap_residual",
                     "frame_rate_hz"):
            need(getattr(self, name) > 0, f"sensor.{name} must be positive")
        for name in ("read_noise_dn", "min_modulation_dn", "shadow_dn", "background_dn"):
            need(getattr(self, name) >= 0, f"sensor.{name} must not be negative")

    @property
    def full_scale_dn(self) -> float:
        return float(2 ** self.bit_depth - 1)

    @property
    def fringe_counts(self) -> tuple[int, ...]:
        """Fringes across the projector per level, coarse to fine; the coarsest has one."""
        counts = [self.fringe_count]
        while counts[-1] > 1:
            counts.append(max(1, counts[-1] // self.unwrap_ratio))
        return tuple(reversed(counts))

    @property
    def fringe_period_px(self) -> float:
        """The finest fringe period in projector pixels."""
        return self.projector_px[0] / self.fringe_count


@dataclasses.dataclass(frozen=True)
class Pinhole:
    """A pinhole in the sensor frame: intrinsics (px) and its pose (sensor-from-device)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    rotation: np.ndarray  # (3, 3): device axes as columns, in the sensor frame
    centre: np.ndarray  # (3,) mm, in the sensor frame


def camera(tc: TaskConstraints) -> Pinhole:
    """The camera: resolution ρ, intrinsics set so that the field at S is L x W."""
    w, h = tc.resolution_px
    s = tc.standoff_mm
    return Pinhole(w * s / tc.fov_mm[0], h * s / tc.fov_mm[1], w / 2, h / 2, w, h,
                   np.eye(3), np.zeros(3))


def projector(tc: TaskConstraints, sensor: SensorConfig) -> Pinhole:
    """The projector at (b, 0, 0), looking at (0, 0, S), its field ``margin`` x the camera's."""
    b, s = sensor.baseline_mm, tc.standoff_mm
    centre = np.array([b, 0.0, 0.0])
    z = np.array([-b, 0.0, s]) / math.hypot(b, s)
    y = np.array([0.0, 1.0, 0.0])  # image down, as the camera's
    x = np.cross(y, z)
    distance = math.hypot(b, s)
    w, h = sensor.projector_px
    f = min(w / (sensor.projector_margin * tc.fov_mm[0]),
            h / (sensor.projector_margin * tc.fov_mm[1])) * distance
    return Pinhole(f, f, w / 2, h / 2, w, h, np.column_stack([x, y, z]), centre)


@dataclasses.dataclass(frozen=True, eq=False)
class Sensor:
    """The instrument built once from TC and ``sensor.*`` (:func:`build_sensor`): what Γ
    measures with and what the planner predicts with, in one record.

    Attributes
    ----------
    tc : TaskConstraints
    config : SensorConfig
    camera, projector : Pinhole
        The nominal pinhole pair in the sensor frame.
    lens : (4,) tuple of float
        Focal length f, focused distance s, aperture diameter A = f/N and pixel pitch (mm).
    noise : (3,) tuple of float
        The camera's read noise variance (DN²), gain (DN per electron) and rounding
        variance (DN², 1/12) (:func:`camera_noise`).
    white_dn, reference_mm : float
        The projector's full white (DN) and the distance it holds at (mm)
        (:func:`projector_level`).

    A sensor pickles as its two settings records and is rebuilt on the other side, so
    sending one to a worker process costs bytes, not its rays.

    Examples
    --------
    >>> device = build_sensor(TaskConstraints(resolution_px=(64, 48)))
    >>> device.rays.shape, device is build_sensor(TaskConstraints(resolution_px=(64, 48)))
    ((3072, 3), True)
    """

    tc: TaskConstraints
    config: SensorConfig
    camera: Pinhole
    projector: Pinhole
    lens: tuple[float, float, float, float]
    noise: tuple[float, float, float]
    white_dn: float
    reference_mm: float

    @property
    def rays(self) -> np.ndarray:
        """(h * w, 3) float32, read-only: the camera's unit pixel rays in the sensor frame
        (:func:`pixel_rays`), made once per TC."""
        return _camera_rays(self.tc)

    @property
    def shape(self) -> tuple[int, int]:
        """The camera image's (height, width) in px."""
        return self.camera.height, self.camera.width

    @property
    def radians_per_column(self) -> float:
        """The finest fringe's phase per projector column, 2π·count/W (rad/px)."""
        return 2 * np.pi * self.config.fringe_counts[-1] / self.config.projector_px[0]

    def __reduce__(self):
        return build_sensor, (self.tc, self.config)


@functools.lru_cache(maxsize=8)
def build_sensor(tc: TaskConstraints, config: SensorConfig | None = None) -> Sensor:
    """The :class:`Sensor` of TC and ``config`` (default :class:`SensorConfig`), built once
    per pair in a process."""
    config = SensorConfig() if config is None else config
    white_dn, reference_mm = projector_level(tc, config)
    return Sensor(tc=tc, config=config, camera=camera(tc), projector=projector(tc, config),
                  lens=lens(tc), noise=camera_noise(config), white_dn=float(white_dn),
                  reference_mm=float(reference_mm))


@functools.lru_cache(maxsize=4)
def _camera_rays(tc: TaskConstraints) -> np.ndarray:
    rays = pixel_rays(camera(tc)).astype(np.float32)
    rays.setflags(write=False)
    return rays


def pixel_rays(cam: Pinhole) -> np.ndarray:
    """(height * width, 3) float: unit ray directions through pixel centres, sensor frame.

    Row-major: pixel (row v, column u) is entry v * width + u.
    """
    u = (np.arange(cam.width) + 0.5 - cam.cx) / cam.fx
    v = (np.arange(cam.height) + 0.5 - cam.cy) / cam.fy
    uu, vv = np.meshgrid(u, v)
    rays = np.stack([uu, vv, np.ones_like(uu)], axis=-1).reshape(-1, 3)
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def opencv_matrix(cam: Pinhole) -> np.ndarray:
    """(3, 3) float: the camera matrix K in OpenCV's convention (pixel centres at whole
    numbers, so the principal point is half a pixel less than ours)."""
    return np.array([[cam.fx, 0.0, cam.cx - 0.5], [0.0, cam.fy, cam.cy - 0.5], [0.0, 0.0, 1.0]])


def lens_rays(cam: Pinhole, distortion, camera_matrix=None) -> np.ndarray:
    """(height * width, 3) float: unit pixel rays of a camera whose lens distorts.

    The ray of a pixel is the one the lens maps onto the pixel's centre: its undistorted
    normalised coordinates (OpenCV's radial k1, k2, k3 and tangential p1, p2 model), found by
    iterating OpenCV's undistortion to convergence. With no distortion these are
    :func:`pixel_rays`.

    Parameters
    ----------
    cam : Pinhole
        Resolution (and intrinsics, unless ``camera_matrix`` is given).
    distortion : (5,) float
        k1, k2, p1, p2, k3.
    camera_matrix : (3, 3) float, optional
        K in OpenCV's convention (default: :func:`opencv_matrix` of ``cam``).
    """
    matrix = opencv_matrix(cam) if camera_matrix is None else np.asarray(camera_matrix, float)
    u, v = np.meshgrid(np.arange(cam.width, dtype=float), np.arange(cam.height, dtype=float))
    centres = np.stack([u.ravel(), v.ravel()], axis=-1)[:, None, :]
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    xy = cv2.undistortPoints(centres, matrix, np.asarray(distortion, float),
                             criteria=criteria).reshape(-1, 2)
    rays = np.column_stack([xy, np.ones(len(xy))])
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def project(points, pose: np.ndarray, device: Pinhole):
    """Pixel coordinates of base-frame ``points`` (n, 3) in a device of the sensor at ``pose``.

    Returns
    -------
    x, y : (n,) float
        Continuous pixel coordinates (pixel j spans [j, j + 1)).
    depth : (n,) float
        Distance along the device's axis (mm); not positive means behind it.
    """
    points = np.ascontiguousarray(points, float).reshape(-1, 3)
    out = np.empty((3, len(points)))
    _project_points(points, *device_transform(pose, device), device.fx, device.fy, device.cx,
                    device.cy, out)
    return out[0], out[1], out[2]


def device_transform(pose: np.ndarray, device: Pinhole):
    """(3, 3) and (3,) float: device-from-base rotation and translation, q = R·p + t (mm)."""
    rotation = device.rotation.T @ pose[:3, :3].T
    return rotation, -rotation @ pose[:3, 3] - device.rotation.T @ device.centre


@jit
def pinhole_pixel(point, rotation, translation, fx, fy, cx, cy):
    """Pinhole projection of one base-frame ``point`` (3,): pixel x, y and depth (mm)."""
    q0 = rotation[0, 0] * point[0] + rotation[0, 1] * point[1] + rotation[0, 2] * point[2]
    q1 = rotation[1, 0] * point[0] + rotation[1, 1] * point[1] + rotation[1, 2] * point[2]
    q2 = rotation[2, 0] * point[0] + rotation[2, 1] * point[1] + rotation[2, 2] * point[2]
    depth = q2 + translation[2]
    return cx + fx * (q0 + translation[0]) / depth, cy + fy * (q1 + translation[1]) / depth, depth


@jit
def _project_points(points, rotation, translation, fx, fy, cx, cy, out):
    for i in range(len(points)):
        out[0, i], out[1, i], out[2, i] = pinhole_pixel(points[i], rotation, translation, fx, fy,
                                                        cx, cy)


def triangulate(origin, directions, column, pose: np.ndarray, proj: Pinhole):
    """Intersect camera rays with the projector planes of decoded columns x_p (Eqn 2.5).

    Parameters
    ----------
    origin : (3,) float
        Camera centre in the base frame (mm).
    directions : (n, 3) float
        Unit camera rays in the base frame.
    column : (n,) float
        Decoded projector column x_p (px).
    pose : (4, 4) float
        Base-from-sensor transform the reconstruction believes (nominal).
    proj : Pinhole

    Returns
    -------
    (n,) float
        Distance along each ray to the point (mm); the point is ``origin + s * direction``.
    """
    directions = np.ascontiguousarray(directions, float).reshape(-1, 3)
    column = np.ascontiguousarray(column, float).reshape(-1)
    out = np.empty(len(directions))
    _triangulate_rays(np.asarray(origin, float), directions, column,
                      *projector_planes(pose, proj), proj.cx, proj.fx, out)
    return out


def projector_planes(pose: np.ndarray, proj: Pinhole):
    """The projector's x and z axes and its centre in the base frame, (3,) float each."""
    rotation = pose[:3, :3] @ proj.rotation
    return (np.ascontiguousarray(rotation[:, 0]), np.ascontiguousarray(rotation[:, 2]),
            pose[:3, :3] @ proj.centre + pose[:3, 3])


@jit
def ray_plane_distance(origin, direction, column, x_axis, z_axis, centre, cx, fx):
    """Distance (mm) along one camera ray to the plane of projector column x_p (Eqn 2.5).

    The column's plane is x − t·z = 0 in projector coordinates, t = (x_p − cx)/fx; its normal
    in the base frame is x_axis − t·z_axis.
    """
    t = (column - cx) / fx
    reach = 0.0
    along = 0.0
    for k in range(3):
        normal = x_axis[k] - t * z_axis[k]
        reach += normal * (centre[k] - origin[k])
        along += normal * direction[k]
    return reach / along


@jit
def _triangulate_rays(origin, directions, column, x_axis, z_axis, centre, cx, fx, out):
    for i in range(len(directions)):
        out[i] = ray_plane_distance(origin, directions[i], column[i], x_axis, z_axis, centre,
                                    cx, fx)


@jit
def fringe_level(offset, white, amplitude, cosine, gamma):
    """Clean camera level (DN) of one fringe frame: I = a + b·cos(φ + δ), ``cosine`` the
    cos(φ + δ), a linear projector (``gamma`` 1).

    A projector with a non-linear response emits its sent level (½ + ½·cos) raised to γ;
    with W = 2·(a − ambient) its full white and b/W the share the camera resolves,
    I = a − W/2 + W·(½ + (b/W)·cos)^γ (the blur taken before the response: exact where the
    fringe is sharp). Its harmonics put a ripple of N times the fringe frequency on an N-step
    phase.
    """
    if gamma == 1.0 or white <= 0.0:
        return offset + amplitude * cosine
    return offset + white * (max(0.5 + amplitude / white * cosine, 0.0) ** gamma - 0.5)


def defocus_blur_px(depth_mm, tc: TaskConstraints) -> np.ndarray:
    """Diameter of the camera's blur circle (px) for objects at ``depth_mm`` (thin lens).

    c(z) = A·f·|z − s| / (z·(s − f)), A = f/N, divided by the pixel pitch; it equals the
    circle of confusion exactly at the focus limits D1 and D2 (Eqn 2.4).
    """
    return _blur_circle(depth_mm, *lens(tc))


def lens(tc: TaskConstraints) -> tuple[float, float, float, float]:
    """Focal length f, focused distance s, aperture diameter A = f/N (mm) and pixel pitch (mm)."""
    return (tc.focal_length_mm, tc.focus_distance_mm, tc.focal_length_mm / tc.f_number,
            tc.pixel_pitch_mm)


@jit
def blur_circle_px(depth_mm, focal_mm, focus_mm, aperture_mm, pitch_mm):
    """c(z) of :func:`defocus_blur_px` at one depth (px)."""
    return (aperture_mm * focal_mm * abs(depth_mm - focus_mm)
            / (depth_mm * (focus_mm - focal_mm)) / pitch_mm)


@jit
def _blur_circle_each(out, c):
    """:func:`blur_circle_px` at each element of the columns c."""
    for i in range(out.size):
        out[i] = blur_circle_px(c[0][i], c[1][i], c[2][i], c[3][i], c[4][i])


_blur_circle = elementwise(_blur_circle_each)


def modulation_transfer(frequency, blur_px) -> np.ndarray:
    """Fraction of fringe amplitude a camera pixel keeps at ``frequency`` (cycles/px).

    The product of the pixel's box aperture (sinc) and a uniform defocus disc of diameter
    ``blur_px`` (2·J1(πbν)/(πbν)); aliasing and blur both lower modulation.
    """
    return _modulation(frequency, blur_px)


@jit
def pixel_and_disc_mtf(frequency, blur_px):
    """:func:`modulation_transfer` at one frequency (cycles/px) and blur diameter (px)."""
    nu = abs(frequency)
    x = np.pi * blur_px * nu
    disc = 2 * _bessel_j1(x) / x if x > 1e-6 else 1.0
    box = np.sin(np.pi * nu) / (np.pi * nu) if nu != 0 else 1.0
    return abs(box * disc)


@jit
def _modulation_each(out, c):
    """:func:`pixel_and_disc_mtf` at each element of the columns c."""
    for i in range(out.size):
        out[i] = pixel_and_disc_mtf(c[0][i], c[1][i])


_modulation = elementwise(_modulation_each)


def intensity_sigma_dn(level_dn, sensor: SensorConfig, quantised: bool = True) -> np.ndarray:
    """σ_I (DN) of one frame at mean ``level_dn``: read and shot noise, and the rounding to
    whole DN (variance 1/12) unless ``quantised`` is False."""
    return _noise(level_dn, *camera_noise(sensor, quantised))


def camera_noise(sensor: SensorConfig, quantised: bool = True) -> tuple[float, float, float]:
    """Read noise variance (DN²), gain (DN per electron) and rounding variance (DN²)."""
    return (sensor.read_noise_dn ** 2, sensor.full_scale_dn / sensor.full_well_e,
            1 / 12 if quantised else 0.0)


@jit
def noise_sigma_dn(level_dn, read_variance, gain, rounding_variance):
    """σ_I of :func:`intensity_sigma_dn` at one level (DN)."""
    return np.sqrt(read_variance + max(level_dn, 0.0) * gain + rounding_variance)


@jit
def _noise_each(out, c):
    """:func:`noise_sigma_dn` at each element of the columns c."""
    for i in range(out.size):
        out[i] = noise_sigma_dn(c[0][i], c[1][i], c[2][i], c[3][i])


_noise = elementwise(_noise_each)


def phase_sigma(modulation_dn, sigma_dn, steps: int, shots: int) -> np.ndarray:
    """σ_φ = √2·σ_I / (√(M·N)·B): phase noise of N-step phase shifting, M shots (Surrel 1997)."""
    return _phase_noise(modulation_dn, sigma_dn, steps, shots)


@jit
def phase_noise(modulation_dn, sigma_dn, steps, shots):
    """σ_φ of :func:`phase_sigma` at one pixel (rad)."""
    return np.sqrt(2.0) * sigma_dn / (np.sqrt(shots * steps) * modulation_dn)


@jit
def _phase_noise_each(out, c):
    """:func:`phase_noise` at each element of the columns c."""
    for i in range(out.size):
        out[i] = phase_noise(c[0][i], c[1][i], c[2][i], c[3][i])


_phase_noise = elementwise(_phase_noise_each)


def projector_light(normals, to_projector, to_camera, distance_mm, material: PhongMaterial,
                    device: Sensor):
    """Camera levels (DN) the projector's full white adds at surface points (Eqn 2.11).

    Phong with the specular lobe energy-normalised by (n + 2)/2 (so a narrow lobe is a bright
    one) and the 1/d² fall-off referred to the distance from the projector to the point on
    the camera axis at S. Where the light is behind the surface it adds nothing.

    Parameters
    ----------
    normals, to_projector, to_camera : (n, 3) float
        Unit vectors at the points.
    distance_mm : (n,) float
        Projector to point (mm).
    material : PhongMaterial
        The surface (its ``ka`` unused here).
    device : Sensor
        The projector's level and reference distance.

    Returns
    -------
    (n,) float
        The white-minus-black level, before the camera's noise.
    """
    return _projector_white(np.einsum("ij,ij->i", normals, to_projector),
                            np.einsum("ij,ij->i", normals, to_camera),
                            np.einsum("ij,ij->i", to_projector, to_camera), distance_mm,
                            *material.coefficients, device.white_dn, device.reference_mm)


def projector_level(tc: TaskConstraints, sensor: SensorConfig) -> tuple[float, float]:
    """Full white (DN on an ideal white matte surface, face on) and its reference distance
    (mm), from the projector to the point on the camera axis at S."""
    return (sensor.projector_dn * sensor.exposure,
            float(np.hypot(sensor.baseline_mm, tc.standoff_mm)))


@jit
def projector_white(n_dot_l, n_dot_v, l_dot_v, distance_mm, material, level, reference_mm):
    """:func:`projector_light` at one point, from the cosines between N, L (to the projector)
    and V (to the camera), the ``material`` (ka, kd, ks, n, albedo), the projector's
    ``level`` (DN) and its ``reference_mm``."""
    _, kd, ks, n, albedo = material
    return phong_level(n_dot_l, n_dot_v, l_dot_v, distance_mm, (0.0, kd, ks, n, albedo),
                       (0.0, level, level * (n + 2) / 2, reference_mm))


@jit
def _projector_white_each(out, c):
    """:func:`projector_white` at each element of the columns c."""
    for i in range(out.size):
        out[i] = projector_white(c[0][i], c[1][i], c[2][i], c[3][i],
                                 (c[4][i], c[5][i], c[6][i], c[7][i], c[8][i]), c[9][i],
                                 c[10][i])


_projector_white = elementwise(_projector_white_each)
