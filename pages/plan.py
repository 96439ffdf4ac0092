"""Feedback loop page: plan V0 with f0, then step Γ, Λ and g_k until the switch K closes."""

import pandas as pd
import streamlit as st

from core import settings
from core.errors import InputError
from core.figures import convergence_figure, plan_figure
from core.loop import FeedbackLoop
from core.samples import load_sample

st.title("Feedback loop: V = f0(M, TC) ∪ g_k(I)")

if "part" not in st.session_state:  # opened directly: start on the first sample part
    st.session_state["part"], st.session_state["world"] = load_sample("pillar")
part, world = st.session_state["part"], st.session_state.get("world")
st.caption(f"Part **{part.name}** ({part.n_triangles:,} triangles); choose another on the "
           "Part page. The planner sees only M, TC and the nominal material; Γ measures the "
           "simulated as-built part" + ("." if world else " (here: the CAD surface itself)."))

with st.sidebar:
    resolution = st.selectbox("Camera resolution ρ", ["320x256", "640x512", "1280x1024"],
                              index=1, key="plan_resolution")
    standoff = st.number_input("Standoff S (mm)", value=600.0, step=10.0, key="plan_standoff")
    q_tol = st.number_input("Q tolerance", value=0.025, step=0.005, format="%.3f",
                            key="plan_q_tol")
    max_iter = st.number_input("k_max", value=10, min_value=0, max_value=100, step=1,
                               key="plan_max_iter")
    seed = st.number_input("Seed", value=0, min_value=0, step=1, key="plan_seed")

columns = st.columns(3)
if columns[0].button("Plan V0 (f0)", type="primary", key="start"):
    try:
        values = settings.parse_assignments([
            f"tc.resolution_px={resolution}", f"tc.standoff_mm={standoff}",
            f"loop.q_tol={q_tol}", f"loop.max_iter={int(max_iter)}"])
        with st.spinner("f0 and the measurable surface..."):
            st.session_state["loop"] = FeedbackLoop(part, world, values, seed=int(seed))
    except InputError as exc:
        st.error(str(exc))

loop = st.session_state.get("loop")
if loop is None or loop.part is not part:
    st.info("Press **Plan V0 (f0)** to place the initial viewpoints, then step the loop.")
    st.stop()

open_switch = loop.stop is None
if columns[1].button("Step one iteration", disabled=not open_switch, key="step"):
    with st.status(f"Iteration k = {len(loop.records)}: Γ, Λ, g_k ...") as status:
        record = loop.step()
        status.update(label=f"k = {record.k}: Q = {record.q:.4f}", state="complete")
if columns[2].button("Run to the switch K", disabled=not open_switch, key="run"):
    bar = st.progress(0.0, text="running ...")
    while loop.stop is None:
        record = loop.step()
        bar.progress(min(1.0, (record.k + 1) / (loop.settings.max_iter + 1)),
                     text=f"k = {record.k}: Q = {record.q:.4f}")
    bar.empty()

if loop.stop:
    st.success(f"Switch K closed: **{loop.stop['reason'].replace('_', ' ')}** at k = "
               f"{loop.stop['k']}.")
metrics = st.columns(4)
last = loop.records[-1] if loop.records else None
metrics[0].metric("Viewpoints V", len(loop.viewpoints))
metrics[1].metric("Q", f"{last.q:.4f}" if last else "–")
metrics[2].metric("σ (mm)", f"{last.sigma_mm:.4f}" if last else "–")
metrics[3].metric("Coverage", f"{last.coverage:.3f}" if last else "–",
                  help=f"measurable: {loop.measurable_coverage:.3f} of the CAD area")

left, right = st.columns([3, 2])
with left:
    st.plotly_chart(plan_figure(loop.surf.mesh, loop.viewpoints, loop.surf, loop.evaluation),
                    key="plan_3d")
with right:
    if loop.records:
        st.plotly_chart(convergence_figure(loop.records, loop.settings.q_tol), key="q_plot")
        table = pd.DataFrame([{"k": r.k, "σ (mm)": r.sigma_mm, "time (s)": r.time_s,
                               "points": r.points, "Q": r.q, "u_k": r.u, "v_k (mm)": r.v_mm,
                               "views": r.viewpoints, "new": r.new_viewpoints}
                              for r in loop.records])
        st.dataframe(table, hide_index=True, key="table1")
