"""Part page: choose a sample or upload a CAD mesh, see M in 3D, its repairs and TC's limits."""

import streamlit as st

from core import settings
from core.errors import InputError
from core.figures import part_figure
from core.part import FORMATS, load_part
from core.samples import load_sample, sample_names

st.title("Part M and task constraints TC")


@st.cache_resource(show_spinner=False)
def cached_sample(name):
    return load_sample(name)


@st.cache_resource(show_spinner=False, max_entries=4)
def cached_upload(data: bytes, filename: str, units: str | None):
    return load_part(data, name=filename.rsplit(".", 1)[0], file_type=filename.rsplit(".", 1)[-1],
                     units=units)


source = st.sidebar.radio("Part", ["Sample part", "Upload a CAD file"], key="source")
try:
    if source == "Sample part":
        name = st.sidebar.selectbox("Sample", sample_names(), key="sample")
        part, world = cached_sample(name)
        st.session_state["part"], st.session_state["world"] = part, world
    else:
        upload = st.sidebar.file_uploader("CAD mesh", type=sorted(f[1:] for f in FORMATS))
        unit = st.sidebar.selectbox("File unit", ["from file", "mm", "m", "in"], key="unit")
        if upload is not None:
            with st.spinner(f"Loading and repairing {upload.name}..."):
                part = cached_upload(upload.getvalue(), upload.name,
                                     None if unit == "from file" else unit)
            st.session_state["part"], st.session_state["world"] = part, None
except InputError as exc:
    st.error(str(exc))

part = st.session_state.get("part")
if part is None:
    st.info("Upload a mesh (STL, OBJ, PLY, OFF, GLB or STEP) or choose a sample part.")
    st.stop()

left, right = st.columns([3, 1])
with left:
    st.plotly_chart(part_figure(part), key="part_3d")
with right:
    x, y, z = part.bbox_mm
    st.metric("Triangles", f"{part.n_triangles:,}")
    st.metric("Surface area", f"{part.area_mm2 / 100:,.0f} cm²")
    st.metric("Size (mm)", f"{x:.0f}×{y:.0f}×{z:.0f}")
    st.caption(f"File unit: {part.unit}")
    with st.expander("Repairs (vertex adjusting)", expanded=True):
        for line in list(part.notes) + part.repair.lines():
            st.write("- " + line)

st.subheader("Task constraints TC")
defaults = settings.build("tc")
cols = st.columns(4)
standoff = cols[0].number_input("Standoff S (mm)", value=defaults.standoff_mm, step=10.0)
f_number = cols[1].number_input("f-number N", value=defaults.f_number, step=0.5)
theta1 = cols[2].number_input("θ1 projector (deg)", value=defaults.theta1_deg, step=1.0)
theta2 = cols[3].number_input("θ2 camera (deg)", value=defaults.theta2_deg, step=1.0)
try:
    tc = settings.build("tc", {"tc.standoff_mm": standoff, "tc.f_number": f_number,
                               "tc.theta1_deg": theta1, "tc.theta2_deg": theta2})
    st.session_state["tc"] = tc
    near, far = tc.focus_limits_mm
    st.write(f"Focus limits f_d: D1 = **{near:.0f} mm**, D2 = **{far:.0f} mm**; "
             f"point spacing {tc.point_spacing_mm:.3f} mm at the standoff; field "
             f"{tc.fov_mm[0]:.0f} × {tc.fov_mm[1]:.0f} mm.")
except InputError as exc:
    st.error(str(exc))
