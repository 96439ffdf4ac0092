"""Sensor page: the task constraints TC (Eqn 2.2-2.4), the Phong material (Eqn 2.11), and one
simulated measurement Γ from a viewpoint you choose: camera image, cause map, points, frustum."""

import numpy as np
import streamlit as st

from core import settings
from core.errors import InputError
from core.cli.export import cause_image
from core.scanner import CAUSE_NAMES, build_world_scene, measure
from core.model.sensor import build_sensor
from core.model.viewpoint import looking_at
from pages import common
from viz.figures import preview_figure

common.page_start()

st.title("Sensor and task constraints TC")
PRESETS = {  # (Ka, Kd, Ks, n, albedo)
    "matte paint": (0.1, 0.7, 0.02, 5.0, 0.8),
    "bare sheet metal": (0.1, 0.45, 0.25, 300.0, 0.75),
    "polished": (0.05, 0.15, 0.8, 1000.0, 0.9),
}
RESOLUTIONS = ["320x256", "640x512", "1280x1024"]
MATERIAL = ("material.ka", "material.kd", "material.ks", "material.n", "material.albedo")


def apply_preset():
    """Put a preset's coefficients into the session's settings and widgets."""
    chosen = st.session_state["preset"]
    if chosen in PRESETS:
        common.propose(dict(zip(MATERIAL, PRESETS[chosen])), sections=("material",))
        for name in MATERIAL:
            st.session_state.pop(f"w:{name}", None)
    st.session_state["preset"] = "(as set below)"


part, world, key = common.current()
st.caption(f"Part **{part.name}**. These settings are the planner's: TC and the nominal "
           "material it assumes. Every plan made after a change uses them.")

tc_col, material_col = st.columns(2)
with tc_col:
    st.subheader("Task constraints TC")
    a, b = st.columns(2)
    fov = common.value("tc.fov_mm")
    length = a.number_input("Field L (mm)", value=float(fov[0]), step=10.0, key="w:fov_l",
                            help="field of view along the baseline at the standoff; tc.fov_mm")
    width = b.number_input("Field W (mm)", value=float(fov[1]), step=10.0, key="w:fov_w",
                           help="field of view across the baseline; tc.fov_mm")
    standoff = common.number("tc.standoff_mm", "Standoff S (mm)", a, step=10.0)
    res = "x".join(map(str, common.value("tc.resolution_px")))
    resolution = b.selectbox("Resolution ρ (px)", RESOLUTIONS, key="w:tc.resolution_px",
                             index=RESOLUTIONS.index(res) if res in RESOLUTIONS else 1,
                             help="camera pixels; the app starts at 640x512 to plan quickly, "
                                  "the command line at 1280x1024")
    theta1 = common.number("tc.theta1_deg", "θ1 projector (deg)", a, step=1.0)
    theta2 = common.number("tc.theta2_deg", "θ2 camera (deg)", b, step=1.0)
    focal = common.number("tc.focal_length_mm", "Focal length f (mm)", a, step=0.5)
    f_number = common.number("tc.f_number", "f-number N", b, step=0.5)
    ok = common.propose({
        "tc.fov_mm": (length, width), "tc.standoff_mm": standoff,
        "tc.resolution_px": tuple(int(v) for v in resolution.split("x")),
        "tc.theta1_deg": theta1, "tc.theta2_deg": theta2, "tc.focal_length_mm": focal,
        "tc.f_number": f_number}, sections=("tc",))
    tc = settings.build("tc", common.values())
    near, far = tc.focus_limits_mm
    st.markdown(f"Focus limits f_d: D1 = **{near:.0f} mm**, D2 = **{far:.0f} mm** "
                f"(thin lens, circle of confusion {tc.coc_mm:g} mm); point spacing "
                f"**{tc.point_spacing_mm:.3f} mm** at S.")

with material_col:
    st.subheader("Phong material (nominal)")
    st.selectbox("Preset", ["(as set below)", *PRESETS], key="preset", on_change=apply_preset,
                 help="fills Ka, Kd, Ks, n and albedo")
    a, b = st.columns(2)
    ka = common.number("material.ka", "Ka ambient", a, step=0.05, min_value=0.0, max_value=1.0)
    kd = common.number("material.kd", "Kd diffuse", b, step=0.05, min_value=0.0, max_value=1.0)
    ks = common.number("material.ks", "Ks specular", a, step=0.05, min_value=0.0, max_value=1.0)
    n = common.number("material.n", "n shininess", b, step=5.0, min_value=1.0)
    albedo = common.number("material.albedo", "albedo (paint lightness)", a, step=0.05,
                           min_value=0.0, max_value=1.0)
    common.propose(dict(zip(MATERIAL, (ka, kd, ks, n, albedo))), sections=("material",))
    st.latex(r"I_r = K_a I_a + \frac{1}{d^2} K_d (\vec V\cdot\vec N) I_d + "
             r"K_s I_s \cos^n(\vec V\cdot\vec R)")

st.subheader("One measurement Γ")
controls, shown = st.columns([1, 3])
with controls:
    surface_kind = st.radio(
        "Surface measured", ["as built (true materials)", "nominal material everywhere"],
        key="preview_surface", disabled=world is None,
        help="The world's true materials and deviation, which the planner never sees; or "
             "the CAD surface in the material set above, to see what it does")
    tilt = st.slider("View tilt from vertical (deg)", 0, 70, 0, 5, key="preview_tilt")
    azimuth = st.slider("View azimuth (deg)", 0, 345, 0, 15, key="preview_azimuth")
    shots = st.number_input("Shots M", 1, 64, 1, key="preview_shots")


@st.cache_resource(show_spinner=False, max_entries=4)
def world_scene(part_key, _part, _world, world_key: tuple, material_key: tuple):
    values = dict(world_key + material_key)
    return build_world_scene(_part, _world, settings.build("world", values),
                             settings.build("material", values))


@st.cache_resource(show_spinner=False, max_entries=16)
def preview(part_key, _part, _world, settings_key, view_key, seed):
    values = dict(settings_key)
    tilt_deg, azimuth_deg, shot_count = view_key
    scene = world_scene(part_key, _part, _world,
                        common.frozen({k: v for k, v in values.items() if k.startswith("world.")}),
                        common.frozen({k: v for k, v in values.items()
                                       if k.startswith("material.")}))
    bounds = _part.placed().bounds
    target = [bounds[:, 0].mean(), bounds[:, 1].mean(), bounds[1, 2]]
    t, a = np.radians(tilt_deg), np.radians(azimuth_deg)
    direction = [-np.sin(t) * np.cos(a), -np.sin(t) * np.sin(a), -np.cos(t)]
    tc = settings.build("tc", values)
    view = looking_at(target, direction, tc.standoff_mm, shots=shot_count)
    return measure(scene, view, build_sensor(tc, settings.build("sensor", values)), rng=seed,
                   keep_images=True)


with shown:
    try:
        measured_world = world if surface_kind.startswith("as built") else None
        with st.spinner("Γ: casting rays, shading, exposing, decoding..."):
            scan = preview(key + (surface_kind,), part, measured_world,
                           common.frozen(common.values()), (tilt, azimuth, int(shots)),
                           common.seed())
    except InputError as exc:
        st.error(str(exc))
        st.stop()
    counts = {name: int((scan.causes == code).sum()) for code, name in enumerate(CAUSE_NAMES)}
    m = st.columns(4)
    m[0].metric("Valid points", f"{len(scan.points):,}")
    m[1].metric("Median σ (mm)", f"{np.median(scan.sigma_mm):.4f}" if len(scan.points) else "–")
    m[2].metric("Shadow px", f"{counts['shadow']:,}")
    m[3].metric("Glare px", f"{counts['glare']:,}")
    images = st.columns(3)
    images[0].image(scan.fringe_image, caption="camera: finest fringes, first phase step",
                    clamp=True)
    images[1].image(scan.white_image, caption="camera: full-white frame", clamp=True)
    grow = max(1, int(np.ceil(480 / scan.causes.shape[0])))  # a legend big enough to read
    images[2].image(cause_image(np.kron(scan.causes, np.ones((grow, grow), np.uint8)), counts),
                    caption="cause map: why each pixel gave no point")
    st.plotly_chart(preview_figure(part.placed(), scan, tc.fov_mm), key="preview_3d")
    where = ", ".join(f"{c:.0f}" for c in scan.viewpoint.position)
    along = ", ".join(f"{c + 0:.3f}" for c in np.round(scan.viewpoint.direction, 3))
    st.caption(f"The camera at ({where}) mm looks along ({along}); measured in "
               f"{scan.time_s:.2f} s at {tc.resolution_px[0]}×{tc.resolution_px[1]} px.")
if not ok:
    st.warning("The last valid task constraints are in use until the error above is fixed.")
