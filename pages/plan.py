"""Feedback planning page: plan V0 with f0, step Γ, Λ and g_k until the switch K closes, look
back at any iteration, see the surface the arm cannot reach, and check each viewpoint's reach
on the arm."""

import pandas as pd
import streamlit as st

from core.runtime import memory

from core import settings
from core.errors import InputError
from core.cli.export import TABLE1_COLUMNS
from core.feedback.loop import FeedbackLoop
from core.feedback.records import LABELS
from core.cli.report import iteration_rows
from core.feedback.setups import second_setup, unmeasured_share, wants_second, whole_block
from pages import common
from viz.figures import MAX_BROWSER_POINTS, convergence_figure, plan_figure, robot_figure
from core.settings import Settings

common.page_start()

st.title("Feedback planning: V = f0(M, TC) ∪ g_k(I)")
part, world, key = common.current()

with st.sidebar:
    st.subheader("Loop settings")
    q_tol = common.number("loop.q_tol", "Q tolerance", step=0.005, format="%.3f")
    w = common.number("loop.w", "w (mm): weight of u_k", step=0.5)
    max_iter = common.number("loop.max_iter", "k_max", step=1, min_value=0, max_value=100)
    require_reach = st.toggle(
        "Require reach (robot cell)", value=common.value("loop.require_reach"),
        key="w:loop.require_reach", help=settings.declarations()["loop.require_reach"].meaning
        + "; setting `loop.require_reach`")
    common.propose({"loop.q_tol": q_tol, "loop.w": w, "loop.max_iter": int(max_iter),
                    "loop.require_reach": bool(require_reach)}, sections=("loop",))
    st.session_state["seed"] = int(st.number_input(
        "Seed", value=common.seed(), min_value=0, step=1, key="w:seed",
        help="seed of the simulated noise and robot pose error: same seed, same run"))
    st.caption("TC and the material are on the Sensor page.")

buttons = st.columns(4)
if buttons[0].button("Plan V0 (f0)", type="primary", key="start",
                     help="place the initial viewpoints with the current settings"):
    try:
        with st.spinner("f0 and the measurable surface..."):
            st.session_state["loop"] = common.gated(lambda: FeedbackLoop(
                part, world, Settings.of(dict(common.values())), seed=common.seed()))
            st.session_state["loop_key"] = common.plan_key()
    except InputError as exc:
        st.error(str(exc))
if buttons[3].button("Reset", key="reset", help="drop this session's plan"):
    st.session_state.pop("loop", None)

try:
    loop, shared = common.current_plan()
except InputError as exc:
    st.error(str(exc))
    st.stop()

setups = common.setup_loops(loop)  # the part turned over for a second setup, if planned
if len(setups) > 1:
    shown = st.radio("Setup", [s.setup for s in setups], horizontal=True, key="setup_shown",
                     format_func=lambda n: f"setup {n}: resting pose "
                     f"{setups[n - 1].part.cell['pose']}", index=len(setups) - 1,
                     help="each setup is its own plan: its placement, views and program")
    loop = setups[shown - 1]
open_switch = loop.stop is None
title = loop.robot.title  # the arm this plan was made for
try:
    if buttons[1].button("Next iteration", disabled=not open_switch, key="step"):
        with st.status(f"Iteration k = {len(loop.records)}: Γ, Λ, g_k ...") as status:
            def step():
                record = loop.step()
                loop.spool_scans()  # the session keeps what the pages show
                return record

            record = common.gated(step)
            status.update(label=f"k = {record.k}: Q = {record.q:.4f}", state="complete")
    if buttons[2].button("Run to convergence", disabled=not open_switch, key="run"):
        known = (common.finished_if_known(st.session_state.get("loop_key"))
                 if not loop.records and loop.setup == 1 else None)
        if known is not None:  # this very run (same part, settings, seed) is on the server
            st.session_state["loop"] = loop = known
            st.toast("The server had run this very plan to the end (same part, settings and "
                     "seed): it is shown at once.")
        else:
            bar = st.progress(0.0, text="running ...")

            def run():  # the whole run holds its place: the first in line finishes first
                while loop.stop is None:
                    record = loop.step()
                    loop.spool_scans()
                    bar.progress(min(1.0, (record.k + 1) / (loop.settings.max_iter + 1)),
                                 text=f"k = {record.k}: Q = {record.q:.4f}, "
                                      f"{record.viewpoints} views")

            common.gated(run)
            bar.empty()
except InputError as exc:
    st.error(str(exc))

if shared:
    st.info(f"The finished plan of **{part.name}** with the current settings and seed "
            f"{loop.seed}, computed once and shared. Press **Plan V0 (f0)** to place V0 "
            f"yourself (seed {common.seed()}) and step the loop.")
changed = common.changed_settings(loop)
if changed and not shared:  # a shared plan has the current settings; its seed is said above
    st.warning("This plan was made before these changed: " + ", ".join(changed) + ". It is "
               "shown as it was made, with its own settings.")
    if st.button("Re-plan with the current settings", key="replan"):
        st.session_state.pop("loop", None)  # the shared finished plan of the new settings
        st.rerun()
if not loop.require_reach:
    st.warning(f"**Sensor-only study: reach not required.** Γ measures every view planned, "
               f"also those the {title} cannot reach (`loop.require_reach = false`); no surface "
               "counts as unreachable.")
if loop.stop:
    st.success(f"Switch K closed: **{loop.stop['reason'].replace('_', ' ')}** at k = "
               f"{loop.stop['k']}.")

mode = settings.build("cell", setups[0].values).setups
if mode != "1" and setups[0].stop is not None and len(setups) == 1:
    if not wants_second(setups[0], mode):
        st.info(f"`cell.setups = auto`: setup 1 leaves {unmeasured_share(setups[0]):.1%} of "
                "the surface unmeasured, within 2 %: no second setup.")
    elif st.button("Plan setup 2: turn the part over", key="setup2", type="primary",
                   help="the part on the resting pose that shows most of what setup 1 left "
                        "unmeasured (its resting face first), re-placed by hand and "
                        "registered onto setup 1's surface from its first scans"):
        try:
            with st.spinner("Setup 2: its resting pose, f0 and the measurable surface..."):
                second = common.gated(lambda: second_setup(
                    setups[0], setups[0].part, world, setups[0].chosen, setups[0].seed,
                    setups[0].calibration))
        except InputError as exc:
            st.error(str(exc))
        else:
            if second is None:
                st.warning("No other resting pose shows what setup 1 left unmeasured.")
            else:
                st.session_state["later_setups"] = (setups[0], [second])
                st.rerun()
if len(setups) > 1:
    whole = whole_block(setups)
    reasons = ", ".join(f"{LABELS[name]} {r['area_mm2']:,.0f} mm²"
                        for name, r in whole["unmeasured"]["reasons"].items())
    st.success(f"**The whole part, {len(setups)} setups:** coverage {whole['coverage']:.3f} "
               f"of all {whole['expected_area_mm2']:,.0f} mm² of M (measurable "
               f"{whole['measurable_coverage']:.3f}); unmeasured by reason: {reasons}.")

if loop.records:
    last = len(loop.records) - 1
    k = st.slider("Look at iteration k", 0, last, last) if last else 0
    record, evaluation = loop.records[k], loop.evaluations[k]
    views, cloud = loop.viewpoints_at(k), loop.cloud_at(k)
else:
    k, record, evaluation, views, cloud = 0, None, None, loop.viewpoints, None
    st.info("V0 is placed; press **Next iteration** to measure it (Γ) and evaluate it (Λ).")

table1 = common.memo(loop, ("table1", len(loop.records)), lambda: iteration_rows(loop))
metrics = st.columns(7)
metrics[0].metric("Viewpoints", len(views))
metrics[1].metric("Q", f"{record.q:.4f}" if record else "–",
                  help=f"|w·u_k + j·v_k|; the switch K closes below {loop.settings.q_tol:g}")
metrics[2].metric("σ (mm)", f"{record.sigma_mm:.4f}" if record else "–",
                  f"measured {record.measured_sigma_mm:.4f}" if record else None,
                  delta_color="off", delta_arrow="off",
                  help="the model's σ of the fused surface; below it, the points' measured "
                       "spread about the fused surface"
                       + ("" if record is None or record.truth_rms_mm is None else
                          f"; against the simulated truth the fused surface is off by "
                          f"{record.truth_rms_mm:.4f} mm RMS"))
metrics[3].metric("Coverage", f"{record.coverage:.3f}" if record else "–",
                  help=f"measurable: {loop.measurable_coverage:.3f} of the CAD area")
reaches = [loop.reach(v) for v in views]
metrics[4].metric(f"{title} reaches", f"{sum(r.reachable for r in reaches)}/{len(reaches)}")
metrics[6].metric("Cycle time (s)", f"{table1[k]['cycle_time_s']:.1f}" if record else "–",
                  help="V_k's views in a tour ordered by time, straight moves at the arm's "
                       "speed and acceleration, with each view's settling and exposure; the "
                       "program (Error map page) adds its via points")
lost = loop.unreachable_block
metrics[5].metric(
    "Unreachable surface", f"{lost['share']:.1%}", f"{lost['area_mm2']:,.0f} mm²",
    delta_color="off", delta_arrow="off",
    help=f"share of the expected area the sensor could measure from some view but from none "
         f"the {title} reaches (out of u_k)" if loop.require_reach else "sensor-only study: "
         "reach not required, so no surface is unreachable")

left, right = st.columns([3, 2])
with left:
    drawn = st.radio("Viewpoints drawn as", ["frustums", "view axes"], horizontal=True,
                     key="drawn")
    st.plotly_chart(plan_figure(loop.surf.mesh, views, loop.surf, evaluation, loop.tc.fov_mm,
                                reaches, cloud, frustums=drawn == "frustums",
                                unmeasured=loop.unmeasured_at(k), robot_title=title),
                    key="plan_3d")
    st.caption("Frustums: each viewpoint's field of view at its standoff (or its optical axis), "
               f"coloured by why it was planned; red crosses: the {title} cannot reach it. Dots "
               "on the part: the holes Λ found at this k, by defect type, the inaccuracy map "
               "IA, and the surface not measured by k, coloured by why (in purple what no "
               f"view the {title} reaches could measure).")
    reasons = ", ".join(f"{LABELS[name]} {area:,.0f} mm²"
                        for name, area in loop.unmeasured_areas_mm2(k).items())
    st.caption(f"Unmeasured at k = {k}, by reason: {reasons} (of "
               f"{loop.surf.weight.sum():,.0f} mm² of M; report.json's `unmeasured`).")
with right:
    if loop.records:
        st.plotly_chart(convergence_figure(loop.records, loop.settings.q_tol), key="q_plot")
        table = pd.DataFrame([{c: r[c] for c in TABLE1_COLUMNS} for r in table1])
        st.markdown("**Table 1** (the paper's columns, then Λ's terms, the unreachable "
                    "share and the cycle time of V_k's tour, as table1.csv)")
        st.dataframe(table, hide_index=True, key="table1")
        st.caption(f"Planner time: {loop.records[-1].time_s:.1f} s for this plan, f0 and its "
                   f"{len(loop.records)} iteration(s) (Table 1's time column)"
                   + (", when the server computed it." if shared else
                      ". What a wait took beyond it was the line.")
                   + (" f0 and the measurable surface were reused from an earlier plan of this "
                      "part, TC and arm (their time counted as they took)."
                      if loop.setup_reused else ""))

st.subheader(f"Viewpoints and their {title} reach")
rows = pd.DataFrame([{
    "id": v.id, "k": v.k, "cause": v.cause, "shots": v.shots,
    "position (mm)": ", ".join(f"{c:.0f}" for c in v.position),
    **({"table (deg)": v.table_deg} if loop.turntable is not None else {}),
    "reachable": r.reachable, "reach": r.reason,
    "joints (deg)": ", ".join(f"{q:.1f}" for q in r.joints_deg) if r.joints_deg else "",
    "limit margin (deg)": r.margin_deg, "roll used (deg)": r.roll_deg}
    for v, r in zip(views, reaches)])
st.dataframe(rows, hide_index=True, key="viewpoint_table")
choice = st.selectbox("Show the robot at viewpoint", [v.id for v in views], key="robot_view",
                      format_func=lambda i: f"#{i}: " + next(
                          r.reason for v, r in zip(views, reaches) if v.id == i))
view, result = next((v, r) for v, r in zip(views, reaches) if v.id == choice)
# the arm holds the view turned by its table angle, the part turned with the table
st.plotly_chart(robot_figure(loop.surf.mesh if loop.turntable is None else
                             loop.turntable.turned_mesh(loop.surf.mesh, view.table_deg),
                             loop.reach_test.held_pose(view), result.joints_deg, loop.robot,
                             loop.tc.fov_mm, common.cell_settings(loop.part, loop.values)),
                key="robot_3d")
if result.reachable:
    st.caption(f"Viewpoint #{view.id}: joints {', '.join(f'{q:.1f}' for q in result.joints_deg)}"
               + (f" deg with the turntable at {view.table_deg:g}°" if loop.turntable else " deg")
               + f", {result.margin_deg:.1f}° from the nearest joint limit, "
               f"{result.roll_deg:g}° of free roll about the view axis used; "
               f"{len(result.solutions_deg)} arm configuration(s) reach it.")
else:
    st.caption(f"Viewpoint #{view.id} is not reachable: {result.reason}. The sensor is drawn "
               "alone; the planner keeps the viewpoint, flagged.")
cloud_points = 0 if cloud is None else len(cloud)
st.caption(f"Pc at k = {k}: {cloud_points:,} points (the 3D view shows at most "
           f"{MAX_BROWSER_POINTS:,}, evenly spread).")
memory.trim()  # what building this page's figures freed goes back to the system (~0.1 s)
