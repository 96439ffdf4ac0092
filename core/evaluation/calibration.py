"""Sensor calibration: camera intrinsics and distortion, and the paper's pixel-to-pixel model.

A real sensor is not the ideal pinhole pair its software assumes (``world.k1`` ...
``world.mount_error_deg`` make Γ's instrument so). The calibration closes the gap the way the
paper's system does ("pixel-to-pixel calibration strategy [8]", the reference-plane model of
Eqn 2.5), in three steps, each from images the instrument itself takes:

1. the camera: a checkerboard at several poses, OpenCV's corner finder and
   ``calibrateCamera`` give the intrinsics K and the distortion (k1, k2, p1, p2);
2. the projector's gamma: on a reference plane the decoded phase is smooth but for a ripple
   that repeats with the wrapped phase; its mean by wrapped phase is the phase-error look-up
   table (the classic LUT method), subtracted from every decoded phase;
3. pixel to pixel: the reference plane at known depths z_j across D1-D2; along one camera
   pixel's ray, depth and projector column x_p are related by a projective map, the form of
   Eqn 2.5, z = (c0 + c1·x_p)/(1 + c2·x_p), fitted per pixel by least squares.

The sensor then measures with the calibrated camera's rays, the corrected phase and each
pixel's own depth map (:func:`core.scanner.measure` with ``calibration=``). The calibration rig
is a precision stage: the robot's pose error takes no part in it.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time
from pathlib import Path

import cv2
import numpy as np
import trimesh

from core import jsontext
from core.model import sensor as instrument
from core import settings as registry
from core.model.constraints import TaskConstraints
from core.errors import InputError
from core.model.sensor import Sensor, build_sensor
from core.model.viewpoint import looking_at
from core.model.world import WorldSettings, world_from_spec

# a real sensor's systematic errors: a 12.5 mm machine-vision lens, an uncompensated
# projector, a baseline and mounting a little off (what `python -m core calibrate` simulates)
TYPICAL_ERRORS = {"world.k1": -0.12, "world.k2": 0.08, "world.p1": 4e-4, "world.p2": -3e-4,
                  "world.projector_gamma": 2.2, "world.baseline_error_mm": 0.3,
                  "world.mount_error_deg": 0.08}
INSTRUMENT = tuple(TYPICAL_ERRORS)  # the world.* settings that belong to the sensor
MADE_FOR = ("tc.fov_mm", "tc.standoff_mm", "tc.resolution_px", "sensor.baseline_mm",
            "sensor.projector_px", "sensor.projector_margin", "sensor.fringe_count",
            "sensor.phase_steps")
BOARD = {"inner": (9, 7), "square_mm": 16.0}  # the checkerboard: inner corners, square side
MATTE = {"ka": 0.1, "kd": 0.8, "ks": 0.02, "n": 5.0, "albedo": 0.85}
BLOCK_PX = 8  # flatness is judged on the residual averaged over blocks of this many pixels
LUT_SIZE = 256
SUPERSAMPLE = 2  # rays per pixel and axis for the checkerboard's images


@dataclasses.dataclass(frozen=True)
class Calibration:
    """One sensor's calibration, as the sensor loads it.

    Attributes
    ----------
    source : str
        Where it came from: a file path, or ``"computed"``.
    made_for : dict
        The settings (dotted names, :data:`MADE_FOR`) the tables are valid for.
    instrument : dict
        The ``world.*`` errors of the simulated instrument it was made on (the simulation's
        stand-in for the sensor's serial number; the reconstruction never reads them).
    camera_matrix : (3, 3) float
        Calibrated K, OpenCV's convention (pixel centres at whole numbers).
    distortion : (5,) float
        Calibrated k1, k2, p1, p2, k3.
    phase_lut : (K,) float
        Phase error (rad) of the finest fringe at wrapped phase 2πk/K, subtracted on decoding.
    depth_coefficients : (h * w, 3) float
        Per pixel (row-major) c0, c1, c2 of z = (c0 + c1·x_p)/(1 + c2·x_p): depth along the
        camera axis (mm) from projector column x_p (px); NaN where a pixel has no fit.
    residual_mm : (h, w) float32
        RMS residual of each pixel's fit over the reference planes (mm).
    summary : dict
        ``reprojection_px``, ``flatness_before_mm``, ``flatness_after_mm`` and the rest of
        calib.json's figures.
    maps : dict of (h / 8, w / 8) float32
        ``plate_before_mm`` and ``plate_after_mm``: a tilted flat plate's residual to its
        fitted plane, block-averaged, measured without and with the calibration.
    """

    source: str
    made_for: dict
    instrument: dict
    camera_matrix: np.ndarray
    distortion: np.ndarray
    phase_lut: np.ndarray
    depth_coefficients: np.ndarray
    residual_mm: np.ndarray
    summary: dict
    maps: dict

    @functools.cached_property
    def rays(self) -> np.ndarray:
        """(h * w, 3) float32: the calibrated camera's unit pixel rays (sensor frame)."""
        w, h = self.made_for["tc.resolution_px"]
        cam = instrument.Pinhole(1.0, 1.0, 0.0, 0.0, int(w), int(h), np.eye(3), np.zeros(3))
        return instrument.lens_rays(cam, self.distortion, self.camera_matrix).astype(np.float32)

    def check(self, device: Sensor) -> None:
        """Raise :class:`InputError` unless the tables fit this camera and projector."""
        now = _made_for(device)
        wrong = [k for k in MADE_FOR if tuple(np.ravel(now[k])) != tuple(
            np.ravel(self.made_for[k]))]
        if wrong:
            raise InputError(
                f"the calibration {self.source} was made for "
                + ", ".join(f"{k}={registry.format_value(_tupled(self.made_for[k]))}"
                            for k in wrong)
                + "; use those settings or run `python -m core calibrate` with these")

    def block(self) -> dict:
        """The ``calibration`` block of a report: where it came from and its figures."""
        keys = ("reprojection_px", "flatness_before_mm", "flatness_after_mm",
                "fit_residual_rms_mm")
        return {"source": self.source, **{k: self.summary[k] for k in keys},
                "instrument": self.instrument}

    def save(self, folder) -> Path:
        """Write ``folder``/calib.json and its tables ``calib_tables.npz``; the json's path."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(folder / "calib_tables.npz",
                            depth_coefficients=self.depth_coefficients,
                            residual_mm=self.residual_mm, **self.maps)
        doc = {**self.summary,
               "camera": {"matrix": self.camera_matrix.tolist(),
                          "distortion": self.distortion.tolist()},
               "phase_lut_rad": np.round(self.phase_lut, 7).tolist(),
               "made_for": {k: _listed(v) for k, v in self.made_for.items()},
               "instrument": self.instrument, "tables": "calib_tables.npz"}
        (folder / "calib.json").write_text(jsontext.dumps(doc, indent=1))
        return folder / "calib.json"


def _tupled(value):
    return tuple(value) if isinstance(value, (list, tuple)) else value


def _listed(value):
    return list(value) if isinstance(value, tuple) else value


def _made_for(device: Sensor) -> dict:
    values = {**registry.as_dict(device.tc), **registry.as_dict(device.config)}
    return {k: values[k] for k in MADE_FOR}


def load_calibration(path) -> Calibration:
    """Read a calibration written by :meth:`Calibration.save` (calib.json and its tables).

    Raises
    ------
    InputError
        A missing or unreadable file, or one that is not a calibration.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
        tables = np.load(path.parent / doc["tables"])
        w, h = doc["made_for"]["tc.resolution_px"]
        coefficients = np.asarray(tables["depth_coefficients"], float)
        calibration = Calibration(
            str(path), {k: _tupled(v) for k, v in doc["made_for"].items()}, doc["instrument"],
            np.asarray(doc["camera"]["matrix"], float).reshape(3, 3),
            np.asarray(doc["camera"]["distortion"], float).reshape(5),
            np.asarray(doc["phase_lut_rad"], float), coefficients,
            np.asarray(tables["residual_mm"], np.float32),
            {k: v for k, v in doc.items() if k not in (
                "camera", "phase_lut_rad", "made_for", "instrument", "tables")},
            {k: np.asarray(tables[k]) for k in ("plate_before_mm", "plate_after_mm")})
    except FileNotFoundError as exc:
        raise InputError(f"calibration file {exc.filename or path} does not exist; write one "
                         "with `python -m core calibrate --out DIR`") from None
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, ValueError,
            OSError) as exc:
        raise InputError(f"{path} is not a calibration file ({type(exc).__name__}: {exc}); "
                         "write one with `python -m core calibrate --out DIR`") from None
    if coefficients.shape != (w * h, 3) or len(calibration.phase_lut) < 2:
        raise InputError(f"{path}: its tables do not match its {w}x{h} camera; recalibrate")
    return calibration


# --- what the calibration rig measures ---------------------------------------------------


def _plate(size=(900.0, 800.0), checker: bool = False):
    """A flat matte plate (mm) with its top at z = 0; a checkerboard on it if ``checker``."""
    from core.model.part import load_part

    box = trimesh.creation.box((*size, 5.0)).apply_translation([0, 0, -2.5])
    part = load_part(box.export(file_type="stl"), file_type="stl", name="plate")
    materials = [{"name": "white", "material": MATTE}]
    if checker:
        (nx, ny), s = BOARD["inner"], BOARD["square_mm"]
        half = np.array([(nx + 1) * s / 2, (ny + 1) * s / 2])
        materials.append({"name": "black", "material": {**MATTE, "albedo": 0.08},
                          "region": {"type": "checker", "min_mm": [*-half, -1.0],
                                     "max_mm": [*half, 1.0], "square_mm": s}})
    return part, world_from_spec({"materials": materials})


def _rig(settings: WorldSettings) -> WorldSettings:
    """The instrument on the calibration stage: its errors, none of the robot's."""
    return dataclasses.replace(settings, pose_error_mm=0.0, pose_error_deg=0.0)


def board_corners() -> np.ndarray:
    """(n, 3) float32: the checkerboard's inner corners in the board's frame (mm), row by row
    as OpenCV's corner finder returns them."""
    (nx, ny), s = BOARD["inner"], BOARD["square_mm"]
    x, y = np.meshgrid((np.arange(nx) - (nx - 1) / 2) * s, (np.arange(ny) - (ny - 1) / 2) * s)
    return np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)]).astype(np.float32)


def board_poses(tc: TaskConstraints, count: int = 15, seed: int = 0) -> list:
    """``count`` viewpoints of the checkerboard: tilted up to 25°, turned about the axis,
    shifted across the field and spread over the depth of field, so that its corners reach
    the image's edges (where the distortion is)."""
    rng = np.random.default_rng(seed)
    near, far = tc.focus_limits_mm
    views = []
    for k in range(count):
        tilt = np.radians(rng.uniform(8, 25))
        azimuth = 2 * np.pi * (k / count) + rng.uniform(-0.3, 0.3)
        direction = np.array([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth),
                              -np.cos(tilt)])
        spin = rng.uniform(-0.5, 0.5)
        up = np.array([np.cos(spin), np.sin(spin), 0.0])
        distance = rng.uniform(near + 0.15 * (far - near), far - 0.2 * (far - near))
        shift = 0.24 * np.array(tc.fov_mm) * rng.uniform(-1, 1, 2)
        views.append(looking_at([*shift, 0.0], direction, distance, up=up))
    return views


def calibrate_camera(device: Sensor, world: WorldSettings, poses: int = 15,
                     seed: int = 0) -> dict:
    """Step 1: K and distortion from the instrument's own images of a checkerboard.

    The instrument's white frame of each pose (:func:`core.scanner.white_frame`, rendered
    at SUPERSAMPLE² rays a pixel), ``cv2.findChessboardCorners`` and ``cornerSubPix``, then
    ``cv2.calibrateCamera`` (k3 fixed at 0).

    Returns
    -------
    dict
        ``matrix`` (3, 3), ``distortion`` (5,), ``reprojection_px`` (RMS), ``views`` (poses
        whose corners were found) and ``per_view_px`` (RMS per view).
    """
    from core.scanner import build_world_scene, white_frame

    part, board = _plate((320.0, 260.0), checker=True)
    ws = build_world_scene(part, board, _rig(world))
    inner = BOARD["inner"]
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    tc = device.tc
    w, h = tc.resolution_px
    # each camera pixel integrates light over its area: rendered at SUPERSAMPLE² rays a
    # pixel and averaged, so that the squares' edges fall between pixels as on a real sensor
    fine = build_sensor(dataclasses.replace(tc, resolution_px=(SUPERSAMPLE * w, SUPERSAMPLE * h)),
                        device.config)
    image_points, object_points = [], []
    for k, view in enumerate(board_poses(tc, poses, seed)):
        image = white_frame(ws, view, fine, rng=seed * 1000 + k)
        image = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)
        found, corners = cv2.findChessboardCorners(
            image, inner, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        if not found:
            continue
        corners = cv2.cornerSubPix(image, corners, (9, 9), (-1, -1), criteria)
        image_points.append(corners)
        object_points.append(board_corners())
    if len(image_points) < 5:
        raise InputError(f"the checkerboard was found in only {len(image_points)} of {poses} "
                         "poses; check tc.fov_mm and tc.standoff_mm")
    rms, matrix, distortion, _, _, _, _, per_view = cv2.calibrateCameraExtended(
        object_points, image_points, (w, h), instrument.opencv_matrix(device.camera),
        np.zeros(5), flags=cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_K3)
    per_view = np.ravel(per_view).tolist()
    return {"matrix": matrix, "distortion": np.ravel(distortion)[:5], "reprojection_px": rms,
            "views": len(image_points), "per_view_px": per_view}


def reference_planes(device: Sensor, world: WorldSettings, heights: int = 7, shots: int = 4,
                     seed: int = 0):
    """The reference plane at ``heights`` known depths across D1-D2, face on to the camera.

    Returns
    -------
    depths : (J,) float
        The planes' depths along the camera axis (mm).
    columns : (J, h * w) float
        Decoded projector column x_p per pixel and plane (px), NaN where not measured.
    """
    from core.scanner import build_world_scene, measure

    part, world_ = _plate()
    ws = build_world_scene(part, world_, _rig(world))
    near, far = device.tc.focus_limits_mm
    margin = 0.03 * (far - near)
    depths = np.linspace(near + margin, far - margin, heights)
    w, h = device.tc.resolution_px
    columns = np.full((heights, w * h), np.nan)
    for j, depth in enumerate(depths):
        scan = measure(ws, looking_at([0, 0, 0], [0, 0, -1], depth, shots=shots), device,
                       rng=seed * 1000 + 500 + j)
        columns[j, scan.pixels] = scan.column_px
    return depths, columns


def _powers(x, degree: int) -> np.ndarray:
    """(degree + 1, n) float: x⁰ … x^degree of ``x`` (n,), by products (no float powers)."""
    out = np.ones((degree + 1, len(x)))
    for a in range(1, degree + 1):
        out[a] = out[a - 1] * x
    return out


def _exponents(degree: int) -> list[tuple[int, int]]:
    """The (a, b) of the monomials u^a·v^b, a + b <= ``degree``, in the fit's order."""
    return [(a, b) for a in range(degree + 1) for b in range(degree + 1 - a)]


def smooth_residual(values, shape, degree: int = 5, stride: int = 3) -> np.ndarray:
    """(h * w,) float: ``values`` (h * w,) (NaN where missing) minus their least-squares 2D
    polynomial of total ``degree`` in the normalised pixel coordinates over the image
    (fitted on every ``stride``-th pixel). The fitted polynomial is evaluated on the whole
    image as V · C · Uᵀ, the rows' powers of v by the coefficients by the columns' of u.

    >>> h, w = 40, 60
    >>> v, u = np.mgrid[0:h, 0:w]
    >>> plane = 3.0 + 0.5 * u - 0.25 * v + 1e-3 * u * v  # a polynomial: nothing left
    >>> bool(np.abs(smooth_residual(plane.ravel(), (h, w))).max() < 1e-9)
    True
    """
    h, w = shape
    cu, cv = (np.arange(w) - w / 2) / (w / 2), (np.arange(h) - h / 2) / (h / 2)
    known = np.isfinite(values).reshape(h, w)
    grid = np.zeros((h, w), bool)
    grid[::stride, ::stride] = True
    rows, cols = np.nonzero(known & grid)
    pu, pv = _powers(cu[cols], degree), _powers(cv[rows], degree)
    terms = _exponents(degree)
    design = np.column_stack([pu[a] * pv[b] for a, b in terms])
    coeffs, *_ = np.linalg.lstsq(design, values.reshape(h, w)[rows, cols], rcond=None)
    c = np.zeros((degree + 1, degree + 1))  # c[a, b]: the coefficient of u^a·v^b
    c[tuple(np.transpose(terms))] = coeffs
    smooth = _powers(cv, degree).T @ c.T @ _powers(cu, degree)
    return values - smooth.ravel()


def phase_lut(columns, device: Sensor, size: int = LUT_SIZE, lut=None) -> np.ndarray:
    """Step 2: the phase-error look-up table from the reference planes' decoded columns.

    On a plane the column map is smooth (a degree-5 polynomial of the pixel holds the
    projective map and the lens distortion); what is left repeats with the wrapped phase of
    the finest fringe. Its mean per bin of wrapped phase is the table. ``lut`` (a first
    estimate) is added back where the columns were already corrected by it.

    Parameters
    ----------
    columns : (J, h * w) float
        Decoded projector columns (px), NaN where not measured.

    Returns
    -------
    (size,) float
        Phase error (rad) at wrapped phase 2πk/size, mean zero.
    """
    w, h = device.tc.resolution_px
    to_phase = device.radians_per_column
    wrapped, error = [], []
    for plane in columns:
        known = np.isfinite(plane)
        residual = smooth_residual(plane, (h, w))[known] * to_phase
        wrapped.append(np.mod(plane[known] * to_phase, 2 * np.pi))
        error.append(residual)
    wrapped, error = np.concatenate(wrapped), np.concatenate(error)
    bins = np.minimum((wrapped / (2 * np.pi) * size).astype(np.int64), size - 1)
    # the bin mean sits at the bin's centre; the table's samples are at its left edges
    mean = np.bincount(bins, error, size) / np.maximum(np.bincount(bins, minlength=size), 1)
    centres = (np.arange(size) + 0.5) / size * 2 * np.pi
    table = np.interp(np.arange(size) / size * 2 * np.pi, centres, mean, period=2 * np.pi)
    return table - table.mean()


def fit_pixels(depths, columns) -> tuple[np.ndarray, np.ndarray]:
    """Step 3, pixel to pixel: per pixel z = (c0 + c1·x)/(1 + c2·x) through the planes.

    The projective form is linear in c as z = c0 + c1·x − c2·x·z; the 3 x 3 normal equations
    of every pixel are solved at once (columns scaled for conditioning). A pixel needs four
    planes.

    Parameters
    ----------
    depths : (J,) float
        Plane depths (mm).
    columns : (J, n) float
        Corrected projector columns (px), NaN where not measured.

    Returns
    -------
    coefficients : (n, 3) float
        c0 (mm), c1 (mm/px), c2 (1/px); NaN where the pixel has fewer than four planes.
    residual_mm : (n,) float
        RMS of z_j minus the fit over the pixel's planes (mm).
    """
    z = np.asarray(depths, float)[:, None] * np.ones_like(columns)
    known = np.isfinite(columns)
    x = np.where(known, columns, 0.0)
    scale = np.array([1.0, np.nanmedian(columns) or 1.0, np.nanmedian(columns) * z.mean()])
    design = np.stack([np.ones_like(x), x, -x * z], axis=-1) / scale * known[..., None]
    target = z * known
    normal = np.einsum("jni,jnk->nik", design, design)
    rhs = np.einsum("jni,jn->ni", design, target)
    enough = known.sum(axis=0) >= 4
    coefficients = np.full((columns.shape[1], 3), np.nan)
    coefficients[enough] = np.linalg.solve(normal[enough], rhs[enough][..., None])[..., 0] / scale
    model = (coefficients[None, :, 0] + coefficients[None, :, 1] * x) / (
        1 + coefficients[None, :, 2] * x)
    squares = np.where(known, (z - model) ** 2, 0.0)
    residual = np.sqrt(squares.sum(axis=0) / np.maximum(known.sum(axis=0), 1))
    residual[~enough] = np.nan
    return coefficients, residual


def flatness(scan, tc: TaskConstraints, block: int = BLOCK_PX) -> tuple[float, np.ndarray]:
    """Flatness error of a flat plate's scan: the peak-to-valley (mm) of its residual to the
    least-squares plane, the residual averaged over ``block`` x ``block`` pixels (half of a
    block measured at least), and that map (h / block, w / block) float32 (NaN unmeasured).
    """
    p = scan.points
    normal = np.linalg.svd(p - p.mean(axis=0), full_matrices=False)[2][2]
    residual = (p - p.mean(axis=0)) @ normal  # distance to the plane of least squares
    w, h = tc.resolution_px
    total, count = np.zeros(h * w), np.zeros(h * w)
    total[scan.pixels], count[scan.pixels] = residual, 1.0
    shape = (h // block, block, w // block, block)
    sums = total[:h // block * block * w].reshape(h // block * block, w)[:, :w // block * block]
    counts = count[:h // block * block * w].reshape(h // block * block, w)[:, :w // block * block]
    sums, counts = sums.reshape(shape).sum(axis=(1, 3)), counts.reshape(shape).sum(axis=(1, 3))
    blocks = np.where(counts >= block * block / 2, sums / np.maximum(counts, 1), np.nan)
    return float(np.nanmax(blocks) - np.nanmin(blocks)), blocks.astype(np.float32)


def ripple(scan, device: Sensor, harmonics: int = 12) -> dict:
    """The phase ripple of a flat plate's scan: the spectrum of its decoded phase's residual
    (minus a smooth fit over the image) against the wrapped phase of the finest fringe.

    A non-linear projector's error repeats with the wrapped phase φ; harmonic k of the fringe
    has amplitude 2·|mean(r·e^(−ikφ))| over the plate's pixels (a Fourier series in φ, whose
    noise floor falls with the square root of the pixel count). N-step decoding moves it to
    the harmonic k = N.

    Returns
    -------
    dict
        ``harmonic`` (1 .. harmonics,), ``amplitude_rad`` (same) and ``peak_rad``, the
        amplitude at k = N (``sensor.phase_steps``).
    """
    w, h = device.tc.resolution_px
    column = np.full(h * w, np.nan)
    column[scan.pixels] = scan.column_px
    to_phase = device.radians_per_column
    residual = smooth_residual(column, (h, w)) * to_phase
    known = np.isfinite(residual)
    phase, residual = np.mod(column[known] * to_phase, 2 * np.pi), residual[known]
    k = np.arange(1, harmonics + 1)
    amplitude = np.array([2 * abs(np.mean(residual * np.exp(-1j * n * phase))) for n in k])
    return {"harmonic": k, "amplitude_rad": amplitude,
            "peak_rad": float(amplitude[device.config.phase_steps - 1])}


def judging_view(tc: TaskConstraints):
    """The flat plate the calibration is judged on: tilted 10°, between two reference depths."""
    tilt = np.radians(10.0)
    return looking_at([0, 0, 0], [0, np.sin(tilt), -np.cos(tilt)], tc.standoff_mm + 9.0)


def calibrate(device: Sensor | None = None, world: WorldSettings | None = None, *,
              seed: int = 0, poses: int = 15, heights: int = 7,
              progress=None) -> Calibration:
    """Calibrate the instrument of ``world`` for this sensor: steps 1-3 and the test.

    Parameters
    ----------
    device : Sensor, optional
        The camera and projector (:func:`~core.model.sensor.build_sensor`; default: TC's
        and ``sensor.*``'s defaults).
    world : WorldSettings, optional
        The instrument's true errors (default: :data:`TYPICAL_ERRORS`).
    seed : int
        Seed of the poses and the camera noise.
    poses, heights : int
        Checkerboard poses and reference-plane depths.
    progress : callable, optional
        ``progress(line)`` per step.

    Returns
    -------
    Calibration
        With ``summary``: reprojection_px, flatness_before_mm, flatness_after_mm (a tilted
        plate measured without and with the calibration), fit_residual_rms_mm, the plate's
        noise, the ripple peak before and after and the time per step.
    """
    from core.scanner import build_world_scene, measure

    device = device or build_sensor(TaskConstraints())
    tc = device.tc
    world = world or registry.build("world", TYPICAL_ERRORS)
    say = progress or (lambda text: None)
    times = {}
    start = time.perf_counter()
    say(f"calibrate: camera from {poses} checkerboard poses ...")
    camera = calibrate_camera(device, world, poses, seed)
    times["camera_s"] = time.perf_counter() - start
    say(f"  K fx={camera['matrix'][0, 0]:.2f} fy={camera['matrix'][1, 1]:.2f} px, distortion "
        f"{np.round(camera['distortion'][:4], 5).tolist()}, reprojection "
        f"{camera['reprojection_px']:.3f} px ({camera['views']} views)")

    mark = time.perf_counter()
    say(f"  reference plane at {heights} depths ...")
    depths, columns = reference_planes(device, world, heights, seed=seed)
    to_phase = device.radians_per_column
    lut = phase_lut(columns, device)
    # the table, subtracted, leaves the polynomial fit a cleaner map: estimate it once more
    corrected = columns - _lut_at(lut, columns * to_phase) / to_phase
    lut = lut + phase_lut(corrected, device)
    corrected = columns - _lut_at(lut, columns * to_phase) / to_phase
    coefficients, residual = fit_pixels(depths, corrected)
    times["pixels_s"] = time.perf_counter() - mark
    w, h = tc.resolution_px

    calibration = Calibration(
        "computed", _made_for(device),
        {k: getattr(world, k.split(".")[1]) for k in INSTRUMENT},
        np.asarray(camera["matrix"], float), np.asarray(camera["distortion"], float), lut,
        coefficients, residual.reshape(h, w).astype(np.float32), {}, {})
    mark = time.perf_counter()
    say("  judging it on a tilted flat plate ...")
    part, plate = _plate()
    ws = build_world_scene(part, plate, _rig(world))
    view = judging_view(tc)
    before = measure(ws, view, device, rng=seed * 1000 + 900)
    after = measure(ws, view, device, rng=seed * 1000 + 900, calibration=calibration)
    flat_before, map_before = flatness(before, tc)
    flat_after, map_after = flatness(after, tc)
    times["judge_s"] = time.perf_counter() - mark
    times["total_s"] = time.perf_counter() - start
    ripples = [ripple(scan, device) for scan in (before, after)]
    true_matrix = instrument.opencv_matrix(device.camera)
    summary = {
        "reprojection_px": round(float(camera["reprojection_px"]), 5),
        "flatness_before_mm": round(flat_before, 5),
        "flatness_after_mm": round(flat_after, 5),
        "flatness_block_px": BLOCK_PX,
        "plate_sigma_mm": round(float(np.median(after.sigma_mm)), 5),
        "fit_residual_rms_mm": round(float(np.sqrt(np.nanmean(residual ** 2))), 5),
        "ripple_before_rad": round(ripples[0]["peak_rad"], 6),
        "ripple_after_rad": round(ripples[1]["peak_rad"], 6),
        "ripple_spectrum_rad": {"harmonic": ripples[0]["harmonic"].tolist(),
                                "before": np.round(ripples[0]["amplitude_rad"], 6).tolist(),
                                "after": np.round(ripples[1]["amplitude_rad"], 6).tolist()},
        "camera_views": camera["views"], "per_view_px": np.round(camera["per_view_px"],
                                                                  4).tolist(),
        "heights_mm": np.round(depths, 4).tolist(), "seed": seed,
        "nominal_matrix": true_matrix.tolist(),
        "time_s": {k: round(v, 3) for k, v in times.items()},
    }
    say(f"  flatness {flat_before:.4f} mm before, {flat_after:.4f} mm after "
        f"({flat_before / flat_after:.0f}x); fit residual {summary['fit_residual_rms_mm']} mm "
        f"RMS; {times['total_s']:.1f} s")
    return dataclasses.replace(calibration, summary=summary,
                               maps={"plate_before_mm": map_before, "plate_after_mm": map_after})


def _lut_at(lut, phase) -> np.ndarray:
    """The table's phase error (rad) at ``phase`` (any shape; NaN stays NaN), interpolated
    as the decoding kernel's :func:`core.model.fringe.phase_error` does."""
    out = np.full(np.shape(phase), np.nan)
    known = np.isfinite(phase)
    size = len(lut)
    x = np.mod(phase[known] / (2 * np.pi) * size, size)
    out[known] = np.interp(x, np.arange(size + 1), np.append(lut, lut[0]))
    return out
