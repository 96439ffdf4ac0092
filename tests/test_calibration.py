"""Calibration: the instrument's systematic errors, and the pixel-to-pixel model that
removes them."""

import dataclasses
import json

import numpy as np
import pytest

from core.evaluation import calibration as calib
from core import settings
from core.model import sensor as instrument
from core.model.constraints import TaskConstraints
from core.errors import InputError
from core.scanner import build_world_scene, measure
from core.model.sensor import SensorConfig, build_sensor

TC = TaskConstraints(resolution_px=(640, 512))
SENSOR = SensorConfig()
DEVICE = build_sensor(TC, SENSOR)
WORLD = settings.build("world", calib.TYPICAL_ERRORS)


@pytest.fixture(scope="module")
def calibration():
    return calib.calibrate(DEVICE, WORLD, seed=0)


@pytest.fixture(scope="module")
def plate_scans(calibration):
    """The tilted flat plate: the erring instrument without and with its calibration, and an
    ideal instrument, all with the same noise."""
    part, plate = calib._plate()
    view = calib.judging_view(TC)
    ws = build_world_scene(part, plate, calib._rig(WORLD))
    ideal = build_world_scene(part, plate, calib._rig(settings.build("world", {})))
    return (measure(ws, view, DEVICE, rng=7), measure(ws, view, DEVICE, rng=7,
                                                           calibration=calibration),
            measure(ideal, view, DEVICE, rng=7))


def test_recovered_intrinsics_and_distortion_match_the_worlds_lens(calibration):
    true_k = instrument.opencv_matrix(instrument.camera(TC))
    k = calibration.camera_matrix
    assert calibration.summary["reprojection_px"] < 0.2
    assert abs(k[0, 0] / true_k[0, 0] - 1) < 0.005 and abs(k[1, 1] / true_k[1, 1] - 1) < 0.005
    assert abs(k[0, 2] - true_k[0, 2]) < 5.0 and abs(k[1, 2] - true_k[1, 2]) < 5.0
    k1, k2, p1, p2, _ = calibration.distortion
    assert abs(k1 - WORLD.k1) < 0.01 and abs(k2 - WORLD.k2) < 0.05
    assert abs(p1 - WORLD.p1) < 1e-3 and abs(p2 - WORLD.p2) < 1e-3
    # what matters: the calibrated rays point where the true lens's do, everywhere in the
    # image, to within one pixel's angle once the camera frame's own small turn
    # (the principal point's freedom against the tangential terms) is taken out
    cam = instrument.camera(TC)
    truth = instrument.lens_rays(cam, WORLD.distortion)
    u, _, vt = np.linalg.svd(calibration.rays.T.astype(float) @ truth)
    turned = calibration.rays.astype(float) @ (u @ vt)
    angle = np.arccos(np.clip(np.sum(turned * truth, axis=1), -1, 1))
    assert angle.max() * cam.fx < 1.0


def test_flat_plate_is_five_times_flatter_after_calibration_and_within_noise(plate_scans):
    before, after, ideal = plate_scans
    flat_before, _ = calib.flatness(before, TC)
    flat_after, blocks = calib.flatness(after, TC)
    flat_ideal, _ = calib.flatness(ideal, TC)
    assert flat_before > 1.0  # uncalibrated, the plate measures curved: millimetres
    assert flat_after * 5 <= flat_before
    # the noise of one block's mean, and the flatness an ideal instrument measures
    sigma_block = np.median(after.sigma_mm) / calib.BLOCK_PX
    assert flat_after <= flat_ideal + 3 * sigma_block
    assert np.nanstd(blocks) < 1.25 * sigma_block  # what is left is the noise


def test_gamma_ripple_is_gone_after_the_phase_correction(plate_scans):
    before, after, _ = plate_scans
    rippled, corrected = (calib.ripple(s, DEVICE) for s in (before, after))
    # 4-step decoding puts a gamma's harmonics at 4 x the fringe frequency
    assert int(np.argmax(rippled["amplitude_rad"])) + 1 == SENSOR.phase_steps
    assert rippled["peak_rad"] > 0.005
    assert corrected["peak_rad"] * 10 <= rippled["peak_rad"]


def test_an_ideal_instrument_is_unchanged_by_the_new_errors_at_their_defaults():
    assert settings.build("world", {}).distortion == (0.0,) * 5
    assert settings.build("world", {}).projector_gamma == 1.0


def test_pixel_fit_recovers_a_projective_depth_map_exactly():
    depths = np.linspace(540.0, 660.0, 7)
    c = np.array([[500.0, 0.2, 1e-4], [700.0, -0.1, -2e-4]])
    # columns from the inverse of z = (c0 + c1 x)/(1 + c2 x): x = (z - c0)/(c1 - c2 z)
    columns = (depths[:, None] - c[:, 0]) / (c[:, 1] - c[:, 2] * depths[:, None])
    fitted, residual = calib.fit_pixels(depths, columns)
    assert np.allclose(fitted, c, rtol=1e-6)
    assert residual.max() < 1e-6


def test_calibration_round_trips_through_its_file(calibration, tmp_path):
    path = calibration.save(tmp_path)
    loaded = calib.load_calibration(path)
    assert np.array_equal(loaded.depth_coefficients, calibration.depth_coefficients)
    assert np.allclose(loaded.rays, calibration.rays)
    for key in ("reprojection_px", "flatness_before_mm", "flatness_after_mm"):
        assert loaded.summary[key] == calibration.summary[key]
    assert loaded.block()["source"] == str(path)


def test_a_calibration_for_another_camera_is_refused(calibration):
    part, plate = calib._plate()
    ws = build_world_scene(part, plate, calib._rig(WORLD))
    other = dataclasses.replace(TC, resolution_px=(320, 256))
    with pytest.raises(InputError, match="made for tc.resolution_px=640x512"):
        measure(ws, calib.judging_view(other), build_sensor(other, SENSOR),
                calibration=calibration)


def test_bad_calibration_files_are_input_errors(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        calib.load_calibration(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(InputError, match="not a calibration file"):
        calib.load_calibration(tmp_path / "bad.json")


def test_cli_calibrates_and_plans_with_the_file(tmp_path, capfd):
    from tests.test_cli import run_here, strict_json, written

    result = run_here(capfd, "calibrate", "--resolution", "320x256", "--out",
                      str(tmp_path / "cal"), "--quiet")
    assert result.returncode == 0, result.stderr
    assert {path.name for path in (tmp_path / "cal").iterdir()} == written(capfd, "calibrate")
    doc = strict_json(tmp_path / "cal" / "calib.json")
    for key in ("reprojection_px", "flatness_before_mm", "flatness_after_mm", "camera",
                "phase_lut_rad", "made_for", "instrument"):
        assert key in doc
    assert doc["flatness_after_mm"] * 5 <= doc["flatness_before_mm"]
    calib_file = str(tmp_path / "cal" / "calib.json")
    result = run_here(capfd, "plan", "two_tone_plate", "--resolution", "320x256", "--max-iter",
                      "0", "--quiet", "--out", str(tmp_path / "plan"), "--calibration",
                      calib_file)
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "plan" / "report.json").read_text())
    assert report["calibration"]["source"] == calib_file
    assert report["settings"]["world.projector_gamma"] == "2.2"  # the instrument it was made on
    result = run_here(capfd, "plan", "two_tone_plate", "--resolution", "320x256", "--max-iter",
                      "0", "--quiet", "--out", str(tmp_path / "default"))
    assert json.loads((tmp_path / "default" / "report.json").read_text())["calibration"][
        "source"] == "default"


@pytest.mark.parametrize("command", ["scan", "plan"])
def test_cli_bad_calibration_file_exits_2_with_one_error_line(command, tmp_path, capfd):
    from tests.test_cli import run_here

    (tmp_path / "calib.json").write_text('{"camera": 1}')
    result = run_here(capfd, command, "two_tone_plate", "--quiet", "--calibration",
                 str(tmp_path / "calib.json"))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "calibration" in lines[0]
