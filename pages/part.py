"""Part page: a sample or an uploaded CAD file, its unit, its placement in the robot cell, the
mesh in 3D with its normal patches, and what the loader repaired."""

import numpy as np
import streamlit as st

from core.errors import InputError
from core.figures import part_figure, robot_figure
from core.part import FORMATS
from core.planning.patches import segment
from core.robot import NAMED_DEG, RobotSettings
from core.samples import sample_names
from pages import common

st.title("Part M: the CAD model and its place in the robot cell")


@st.cache_data(show_spinner=False, max_entries=16)
def patches(_part, part_key, angle_deg: float):
    return segment(_part.mesh, angle_deg)


with st.sidebar:
    kind = st.radio("Part", ["Sample part", "Upload a CAD file"], key="kind",
                    index=0 if common.part_source_kind() == "sample" else 1)
    try:
        if kind == "Sample part":
            names = sample_names()
            now = st.session_state.get("source", ("sample", common.DEFAULT_SAMPLE))
            name = st.selectbox("Sample", names, key="sample",
                                index=names.index(now[1]) if now[0] == "sample" else 0)
            if now != ("sample", name):
                st.session_state["source"] = ("sample", name)
                st.session_state.pop("placement", None)
        else:
            file = st.file_uploader("CAD mesh", type=sorted(f[1:] for f in FORMATS),
                                    help=f"STL, OBJ, PLY, OFF, GLB/glTF or STEP, up to "
                                         f"{common.MAX_UPLOAD_MB} MB")
            unit = st.selectbox("File unit", ["from file", "mm", "m", "in"], key="unit",
                                help="STEP and glTF carry their unit; STL, OBJ, PLY and OFF "
                                     "do not (mm unless you say otherwise)")
            if file is not None:
                data = file.getvalue()
                if len(data) > common.MAX_UPLOAD_MB * 2 ** 20:
                    raise InputError(f"{file.name} is {len(data) / 2 ** 20:.0f} MB; the app "
                                     f"takes up to {common.MAX_UPLOAD_MB} MB. Decimate the mesh "
                                     "(e.g. to under 1 M triangles) or use the command line")
                units = None if unit == "from file" else unit
                with st.spinner(f"Loading and repairing {file.name}..."):
                    common.upload(data, file.name, units)  # raises on a bad file
                source = ("upload", data, file.name, units)
                if st.session_state.get("source") != source:
                    st.session_state["source"] = source
                    st.session_state.pop("placement", None)
    except InputError as exc:
        st.error(str(exc))

part, world, key = common.current()
if kind != "Sample part" and common.part_source_kind() == "sample":
    st.info(f"Upload a mesh in the sidebar; until then the session keeps **{part.name}**.")

left, right = st.columns([3, 1])
with right:
    x, y, z = part.bbox_mm
    st.metric("Triangles", f"{part.n_triangles:,}")
    st.metric("Surface area", f"{part.area_mm2 / 100:,.0f} cm²")
    st.metric("Size (mm)", f"{x:.0f}×{y:.0f}×{z:.0f}")
    st.caption(f"File unit: {part.unit}. " + ("The simulated world holds its true materials "
               "and as-built deviation." if world else "No world file: Γ measures the CAD "
               "surface itself with the nominal material."))
    with st.expander("Repairs (the paper's vertex adjusting)", expanded=True):
        for line in list(part.notes) + part.repair.lines():
            st.write("- " + line)
with left:
    angle = common.value("plan.patch_angle_deg")
    faces = patches(part, key, angle)
    st.plotly_chart(part_figure(part, faces), key="part_3d")
    st.caption(f"{len(faces)} normal patches (normals within {angle:g}° of their patch's "
               "direction, `plan.patch_angle_deg`), each in its own colour: f0 tiles each "
               "patch's bounding box with fields of view.")

st.subheader("Placement in the robot cell")
translation = part.placement[:3, 3]
turn = float(np.degrees(np.arctan2(part.placement[1, 0], part.placement[0, 0])))
cols = st.columns([1, 1, 1, 1, 1])
place = [cols[i].number_input(f"{axis} (mm)", value=float(round(translation[i], 3)), step=10.0,
                              key=f"place_{axis}") for i, axis in enumerate("xyz")]
place.append(cols[3].number_input("turn about z (deg)", value=round(turn, 3), step=5.0,
                                  key="place_rz"))
if cols[4].button("Default placement", key="place_reset"):
    st.session_state.pop("placement", None)
    for axis in ("x", "y", "z", "rz"):
        st.session_state.pop(f"place_{axis}", None)
    st.rerun()
if not np.allclose(place, [*translation, turn], atol=1e-6):
    if np.isfinite(place).all():
        st.session_state["placement"] = tuple(float(v) for v in place)
        st.rerun()
    st.error("The placement must be finite numbers (mm and degrees).")
shoulder = np.linalg.norm(part.placed().bounds.mean(axis=0))
st.caption(f"The part's centre is {shoulder:.0f} mm from the PUMA 560's shoulder (the base "
           "frame's origin; reach about 860 mm to the wrist centre). The part's rotation "
           "about x and y stays as its file or world gives it.")
st.plotly_chart(robot_figure(part.placed(), None, NAMED_DEG["qr"], RobotSettings()),
                key="cell_3d")
st.caption("The PUMA 560 at its ready pose qr beside the placed part (base frame, mm).")
