"""Calibration page: the instrument's systematic errors, and the calibration that removes them."""

import numpy as np
import streamlit as st

from core.model import sensor as instrument
from core.evaluation.calibration import TYPICAL_ERRORS
from core.errors import InputError
from pages import common
from pages.common import calibration_for
from viz.figures import residual_map_figure, ripple_figure

common.page_start()

st.title("Sensor calibration: the reference plane, pixel to pixel")
st.caption("A real sensor is not the ideal pinhole pair its software assumes. This one has a "
           "typical lens distortion, an uncompensated projector gamma and a baseline and "
           "mounting a little off (world.k1 ... world.mount_error_deg, the table below). The "
           "calibration, from the instrument's own images: a checkerboard at several poses "
           "gives the camera's intrinsics and distortion (OpenCV); a reference plane at seven "
           "known depths gives the phase-error look-up table and, per camera pixel, the "
           "projective fit of depth to projector column (the form of the paper's Eqn 2.5). "
           "Headless: "
           "`python -m core calibrate --out DIR`, then `scan`/`plan --calibration "
           "DIR/calib.json`.")

with st.sidebar:
    resolution = st.selectbox("Camera resolution ρ", ["320x256", "640x512", "1280x1024"],
                              key="calib_resolution",
                              help="low by default, so that calibrating takes seconds")
    seed = st.number_input("Seed", value=0, min_value=0, step=1, key="calib_seed")

try:
    with st.spinner("Calibrating: checkerboard poses, reference planes, the test plate..."):
        calibration, tc = calibration_for(resolution, int(seed))
except InputError as exc:
    st.error(str(exc))
    st.stop()

summary = calibration.summary
ratio = summary["flatness_before_mm"] / summary["flatness_after_mm"]
columns = st.columns(4)
columns[0].metric("Reprojection error", f"{summary['reprojection_px']:.3f} px")
columns[1].metric("Flatness before", f"{summary['flatness_before_mm']:.2f} mm")
columns[2].metric("Flatness after", f"{summary['flatness_after_mm']:.3f} mm",
                  f"{summary['flatness_after_mm'] - summary['flatness_before_mm']:.2f} mm, "
                  f"{ratio:.0f}x flatter", delta_color="inverse")
columns[3].metric("Gamma ripple (k = 4)", f"{summary['ripple_after_rad'] * 1e3:.2f} mrad",
                  f"{(summary['ripple_after_rad'] - summary['ripple_before_rad']) * 1e3:.1f} "
                  "mrad", delta_color="inverse",
                  help=f"before the phase correction: {summary['ripple_before_rad'] * 1e3:.1f} "
                       "mrad")

st.subheader("A flat plate, tilted 10°: its residual to the fitted plane")
st.caption(f"Averaged over {summary['flatness_block_px']} x {summary['flatness_block_px']} "
           "pixels; flatness is the map's peak-to-valley. Each map on its own scale.")
left, right = st.columns(2)
left.plotly_chart(residual_map_figure(calibration.maps["plate_before_mm"],
                                      "uncalibrated (nominal model)"), key="plate_before")
right.plotly_chart(residual_map_figure(calibration.maps["plate_after_mm"], "calibrated"),
                   key="plate_after")

left, right = st.columns(2)
with left:
    st.subheader("Pixel-to-pixel fit")
    st.caption(f"RMS residual of each pixel's fit over the {len(summary['heights_mm'])} "
               f"reference depths ({summary['fit_residual_rms_mm']:.4f} mm over the image): "
               "the planes' noise, averaged over 4 shots.")
    st.plotly_chart(residual_map_figure(calibration.residual_mm, "fit residual RMS (mm)"),
                    key="fit_residual")
with right:
    st.subheader("Projector gamma: the phase ripple")
    st.caption("The decoded phase's residual on the plate, as a spectrum over harmonics of "
               "the fringe; 4-step decoding puts a gamma's error at k = 4.")
    st.plotly_chart(ripple_figure(summary["ripple_spectrum_rad"]), key="ripple")

st.subheader("Camera: recovered against the world's lens")
true_k = instrument.opencv_matrix(instrument.build_sensor(tc).camera)
k = calibration.camera_matrix
rows = {"fx (px)": (true_k[0, 0], k[0, 0]), "fy (px)": (true_k[1, 1], k[1, 1]),
        "cx (px)": (true_k[0, 2], k[0, 2]), "cy (px)": (true_k[1, 2], k[1, 2])}
rows.update({name: (TYPICAL_ERRORS[f"world.{name}"], value)
             for name, value in zip(("k1", "k2", "p1", "p2"), calibration.distortion)})
table = {"parameter": list(rows), "world (true)": [f"{t:.5g}" for t, _ in rows.values()],
         "calibrated": [f"{c:.5g}" for _, c in rows.values()]}
for name, where in (("projector_gamma", "in the phase LUT"),
                    ("baseline_error_mm", "in the pixel fit"),
                    ("mount_error_deg", "in the pixel fit")):
    table["parameter"].append(name)
    table["world (true)"].append(f"{TYPICAL_ERRORS[f'world.{name}']:g}")
    table["calibrated"].append(where)
st.table(table)
st.caption(f"{summary['camera_views']} checkerboard views; per-view reprojection "
           f"{np.min(summary['per_view_px']):.3f}-{np.max(summary['per_view_px']):.3f} px. "
           f"Calibration took {summary['time_s']['total_s']:.1f} s.")
