"""Γ's :func:`measure` (Eqn 2.12): the :class:`Scan` a measurement returns, and the one call
that does what the instrument does at one viewpoint in the world's scene
(:class:`~core.scanner.world_scene.WorldScene`: illumination, exposure, processing in turn),
with the robot's pose error and the projector's mounting as the world has them."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import open3d as o3d
import trimesh

from core.model import sensor as instrument
from core.errors import InputError
from core.scanner.exposure import display_images, take_shots, noisy_frame, to_image
from core.scanner.illumination import illuminate
from core.scanner.processing import (BACKGROUND, CAUSE_NAMES, GRAZING, VALID, depth_normals,
                                     process_images, simulated_causes)
from core.scanner.world_scene import WorldScene, build_world_scene  # noqa: F401
from core.model.sensor import Sensor
from core.model.turntable import turn_about
from core.model.viewpoint import Viewpoint, sensor_frame
from core.model.world import WorldSettings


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

    @property
    def n_points(self) -> int:
        """n, the number of points (as :attr:`core.feedback.setup_cache.KeptScan.n_points`, which
        reads none)."""
        return len(self.points)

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


def table_error(ws: WorldScene, rng: np.random.Generator) -> np.ndarray:
    """(4, 4) float: where the turntable's true angle puts the sensor in the part's table
    frame, from where the nominal angle does: a turn by its error about the table's axis
    (identity without a turntable, and no draw from ``rng``: a plan without one is as
    before)."""
    turntable = (ws.part.cell or {}).get("turntable")
    if not turntable:
        return np.eye(4)
    return turn_about(rng.normal() * ws.settings.turntable_error_deg, turntable["axis_mm"])


def _check_viewpoint(ws: WorldScene, viewpoint: Viewpoint) -> None:
    """Refuse a viewpoint that no sensor could measure from: under the table top the part
    sits on (the scene holds the part only, so its rays would pass through the table), or
    inside a closed part."""
    table_z = (ws.part.cell or {}).get("table_z_mm")
    if table_z is not None and viewpoint.position[2] < table_z:
        raise InputError(f"the viewpoint at {np.round(viewpoint.position, 1).tolist()} mm is "
                         f"under the table top (z = {table_z:g} mm), which hides the part from "
                         "it; put the camera above the table")
    if ws.watertight:
        inside = ws.scene.compute_occupancy(
            o3d.core.Tensor(viewpoint.position[None].astype(np.float32))).numpy()[0]
        if inside > 0.5:
            raise InputError(f"the viewpoint at {np.round(viewpoint.position, 1).tolist()} mm "
                             "lies inside the part; move it out along the viewing direction")


def measure(ws: WorldScene, viewpoint: Viewpoint, device: Sensor, *,
            rng: np.random.Generator | int | None = None, keep_images: bool = False,
            calibration=None) -> Scan:
    """Γ at one viewpoint (Eqn 2.12): simulate the fringe images and reconstruct the points.

    Parameters
    ----------
    ws : WorldScene
        The as-built part in the cell (:func:`build_world_scene`).
    viewpoint : Viewpoint
        The nominal pose; the world adds its robot pose error.
    device : Sensor
        The instrument (:func:`core.model.sensor.build_sensor`): TC's field of view,
        standoff, resolution, θ1/θ2 and lens, its pinholes and its noise model.
    rng : numpy Generator or int, optional
        Source of the pose error and the camera noise (a seed makes the scan repeatable).
    keep_images : bool
        Keep one fringe image and the white image for display.
    calibration : core.evaluation.calibration.Calibration, optional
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
    rng = np.random.default_rng(rng)
    _check_viewpoint(ws, viewpoint)
    if calibration is not None:
        calibration.check(device)
    cam, shape = device.camera, device.shape
    nominal = sensor_frame(viewpoint)
    true_pose = table_error(ws, rng) @ nominal @ _pose_error(ws.settings, rng)

    light = illuminate(ws, device, _mounted(device.projector, ws.settings), true_pose)
    if light is None:
        raise InputError(f"the view from {np.round(viewpoint.position, 1).tolist()} mm along "
                         f"{np.round(viewpoint.direction, 3).tolist()} sees nothing of the part; "
                         "point it at the part")
    pixels = light.pixels
    gamma = ws.settings.projector_gamma
    sums = take_shots(light, device, viewpoint.shots, rng, gamma)
    fringe_image, white_image = (display_images(light, device.config, rng, shape, gamma)
                                 if keep_images else (None, None))

    # the image processor: decode, judge each pixel from its own images, triangulate
    rays = device.rays if calibration is None else calibration.rays
    seen = process_images(sums, pixels, nominal, device, viewpoint.shots, calibration)
    code = seen["code"]
    kept = np.flatnonzero(code == VALID)
    est_normals, grazing = depth_normals(seen["depth"].take(kept), pixels.take(kept), device,
                                         nominal[:3, :3], rays=rays)
    code[kept[grazing]] = GRAZING

    # (indices, not boolean masks: taking rows by index is several times faster)
    flat = np.flatnonzero(~grazing)
    valid = kept.take(flat)
    causes = np.full(cam.height * cam.width, BACKGROUND, np.uint8)
    causes[pixels] = code
    true_causes = np.full(cam.height * cam.width, BACKGROUND, np.uint8)
    true_causes[pixels] = simulated_causes(light, sums["peak"], device)
    return Scan(viewpoint=viewpoint, points=seen["points"].take(valid, axis=0),
                sigma_mm=seen["sigma_mm"].take(valid),
                modulation_dn=seen["modulation_dn"].take(valid),
                normals=est_normals.take(flat, axis=0), pixels=pixels.take(valid),
                causes=causes.reshape(shape), true_causes=true_causes.reshape(shape),
                true_pose=true_pose, fringe_image=fringe_image, white_image=white_image,
                time_s=time.perf_counter() - start, column_px=seen["column"].take(valid),
                residual_mm=None if calibration is None
                else calibration.residual_mm.ravel()[pixels.take(valid)].astype(float))


def white_frame(ws: WorldScene, viewpoint: Viewpoint, device: Sensor, *,
                rng: np.random.Generator | int | None = None) -> np.ndarray:
    """The camera's full-white frame at one viewpoint, 8-bit (h, w) uint8: the instrument's
    picture of a calibration target (the same casts, shading and camera noise as Γ's).

    Raises
    ------
    InputError
        A view that sees nothing of the part.
    """
    rng = np.random.default_rng(rng)
    pose = sensor_frame(viewpoint) @ _pose_error(ws.settings, rng)
    light = illuminate(ws, device, _mounted(device.projector, ws.settings), pose)
    if light is None:
        raise InputError("the view sees nothing of the part; point it at the part")
    white = noisy_frame(light.ambient + light.full_white, device.config, rng)
    return to_image(white * (255.0 / device.config.full_scale_dn), light.pixels, device.shape)
