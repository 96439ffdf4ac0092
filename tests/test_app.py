"""The app through streamlit.testing.v1.AppTest: every page, its main clicks, bad input, and
two sessions side by side."""

import base64
import json
import os
from pathlib import Path

import functools

import numpy as np
import pytest
from streamlit.components.v2 import manifest_scanner
from streamlit.testing.v1 import AppTest

from core.planning.placement import UNLIKELY_PENALTY, UNLIKELY_POSE

APP = str(Path(__file__).resolve().parent.parent / "app.py")
os.environ["PLANNER_WARM_UP"] = "none"  # no background plans of the app's own while testing
QUICK = {"tc.resolution_px": (160, 128)}  # a small camera so whole plans take seconds
# the error map's physics (its RMS against the truth) wants the points of 320 x 256
MAPPED = {"tc.resolution_px": (320, 256)}
# each new AppTest has Streamlit look for custom components in the metadata of every
# installed package, about a second of CPU; the installed packages do not change while the
# tests run, so they are read once
manifest_scanner.scan_component_manifests = functools.cache(
    manifest_scanner.scan_component_manifests)


def plotly_figures(at):
    """The plotly figures on the page, as dicts (numpy arrays arrive base64-encoded)."""
    return [json.loads(el.proto.spec) for el in at.get("plotly_chart")]


def decoded(value):
    if isinstance(value, dict) and "bdata" in value:
        return np.frombuffer(base64.b64decode(value["bdata"]), dtype=value["dtype"])
    return np.asarray(value)


def metrics(at) -> dict:
    return {m.label: m.value for m in at.metric}


def table_with(at, column: str):
    """The one dataframe on the page that has ``column``."""
    (table,) = [d.value for d in at.dataframe if column in d.value.columns]
    return table


def no_trouble(at):
    assert not at.exception, [e.message for e in at.exception]


def opened(page: str | None = None, values: dict | None = None, timeout: int = 300) -> AppTest:
    """A fresh session on ``page`` (the Part page by default) with settings ``values``."""
    at = AppTest.from_file(APP, default_timeout=timeout)
    if values is not None:
        at.session_state["values"] = dict(values)
    at.run()
    if page:
        at.switch_page(f"pages/{page}.py").run()
    no_trouble(at)
    return at


@pytest.fixture
def app():
    return opened()


def test_part_page_opens_on_the_pillar_in_3d_with_its_patches(app):
    assert not app.error
    assert metrics(app)["Triangles"] == "2,768"
    part_3d, cell = plotly_figures(app)
    (trace,) = part_3d["data"]
    assert trace["type"] == "mesh3d" and len(decoded(trace["i"])) == 2768
    assert len(set(trace["facecolor"])) > 3  # the normal patches, each in its colour
    names = {t.get("name") for t in cell["data"]}
    assert {"M", "table", "PUMA 560", "pedestal (drawn, not modelled)"} <= names
    assert any("6808 duplicate vertices merged" in m.value for m in app.markdown)


def test_choosing_another_sample_shows_it(app):
    app.selectbox(key="sample").select("step_block").run()
    assert metrics(app)["Triangles"] == "54"
    assert metrics(app)["Size (mm)"] == "240×160×110"


def placed_part(at) -> np.ndarray:
    """(n, 3) float: the part's vertices as the cell figure draws them (base frame, mm)."""
    (mesh,) = [t for t in plotly_figures(at)[1]["data"] if t.get("name") == "M"]
    return np.column_stack([decoded(mesh[axis]) for axis in "xyz"]).astype(float)


def test_part_page_lists_the_pillars_resting_poses_with_their_probabilities(app):
    from core.model.cell import stable_poses
    from core.model.samples import load_sample

    poses = stable_poses(load_sample("pillar")[0].mesh)
    table = table_with(app, "probability")
    assert list(table["pose"]) == list(range(len(poses))) and len(poses) >= 2
    assert np.allclose(table["probability"], [p.probability for p in poses], atol=5e-4)
    assert (np.diff(table["probability"]) <= 0).all()  # most stable first
    own = [i for i, p in enumerate(poses) if p.file_orientation]
    assert list(table.index[table["file's own"] == "✓"]) == own
    # automatic: the pillar's own orientation is a stable pose, so it is the one chosen
    assert list(table.index[table["chosen"] != ""]) == own
    assert any("the file's own orientation" in c.value for c in app.caption)


def test_choosing_another_resting_pose_changes_the_parts_placement(app):
    before = placed_part(app)
    app.selectbox(key="w:cell.pose").select(0).run()
    no_trouble(app)
    assert not app.error and app.session_state["values"]["cell.pose"] == 0
    assert table_with(app, "probability")["chosen"].iloc[0] != ""
    after = placed_part(app)
    assert after.shape == before.shape and not np.allclose(after, before, atol=1.0)
    assert after[:, 2].min() == pytest.approx(-500.0)  # still resting on the table top


def test_moving_the_part_on_the_table_moves_it_in_the_cell(app):
    before = placed_part(app)
    app.number_input(key="w:offset_x").set_value(100.0).run()
    no_trouble(app)
    assert app.session_state["values"]["cell.offset_mm"] == (100.0, 0.0)
    assert np.allclose(placed_part(app) - before, [100.0, 0.0, 0.0], atol=1e-6)


def test_the_turntable_draws_its_plate_and_a_too_small_one_is_refused(app):
    app.checkbox(key="w:cell.turntable").check().run()
    no_trouble(app)
    assert app.session_state["values"]["cell.turntable"] is True
    cell = next(f for f in plotly_figures(app) if any(
        t.get("name", "").startswith("turntable") for t in f["data"]))
    plate = next(t for t in cell["data"] if t.get("name", "").startswith("turntable"))
    x, y = decoded(plate["x"]), decoded(plate["y"])
    assert np.hypot(x[1:] - 550.0, y[1:]).max() == pytest.approx(300.0)  # ⌀ 600 mm
    assert any("turntable" in c.value for c in app.caption)
    app.number_input(key="w:cell.turntable_diameter_mm").set_value(100.0).run()
    no_trouble(app)
    assert any("set cell.turntable_diameter_mm to at least" in e.value for e in app.error)
    assert "cell.turntable_diameter_mm" not in app.session_state["values"]


def test_a_bad_offset_shows_the_error_and_keeps_the_placement(app):
    before = placed_part(app)
    app.number_input(key="w:offset_x").set_value(2000.0).run()
    no_trouble(app)
    assert any("does not fit on the 1000 x 800 mm table" in e.value for e in app.error)
    assert "cell.offset_mm" not in app.session_state["values"]
    assert np.allclose(placed_part(app), before)


def test_a_urdf_that_is_not_there_shows_the_error_and_keeps_the_arm(app):
    app.text_input(key="w:robot.urdf").set_value("no_such_arm.urdf").run()
    app.selectbox(key="w:robot.model").select("urdf").run()
    no_trouble(app)
    assert any("robot.urdf" in e.value and "is not a file" in e.value for e in app.error)
    assert app.session_state["values"].get("robot.model", "puma560") == "puma560"
    assert any(t.get("name") == "PUMA 560" for t in plotly_figures(app)[1]["data"])


def test_choosing_the_ur5_draws_it_in_the_cell_and_the_reach_table_names_it():
    at = opened(values={**QUICK, "loop.max_iter": 0})  # V0's scan only: the UR5's IK is slower
    at.selectbox(key="w:robot.model").select("ur5").run()
    no_trouble(at)
    names = {t.get("name") for t in plotly_figures(at)[1]["data"]}
    assert "UR5" in names and "PUMA 560" not in names
    assert "pedestal (drawn, not modelled)" not in names  # the PUMA's own pedestal only
    at.switch_page("pages/plan.py").run()
    no_trouble(at)
    assert any(h.value == "Viewpoints and their UR5 reach" for h in at.subheader)
    assert "UR5 reaches" in metrics(at)
    joints = table_with(at, "joints (deg)")["joints (deg)"]
    assert all(len(j.split(", ")) == 6 for j in joints if j)


def test_finding_the_best_placement_lists_the_best_five_and_applies_the_first(app):
    app.button(key="auto_place").click().run()  # the one AppTest that runs the search
    no_trouble(app)
    assert not app.error and any("Applied the best" in s.value for s in app.success)
    best = table_with(app, "predicted reachable coverage")
    # ranked by coverage to 0.01 (a pose the part hardly rests in counted 0.05 less), then
    # by the pose's probability (core.planning.placement._ranked)
    unlikely = np.where(best["pose probability"] < UNLIKELY_POSE, UNLIKELY_PENALTY, 0.0)
    ranked = (best["predicted reachable coverage"] - unlikely).round(2)
    assert len(best) == 5 and (np.diff(ranked) <= 0).all()
    chosen = app.session_state["values"]
    assert chosen["cell.pose"] == best["pose"].iloc[0]
    assert chosen["cell.turn_deg"] == best["turn (deg)"].iloc[0]
    assert app.selectbox(key="w:cell.pose").value == best["pose"].iloc[0]  # widgets follow


def test_a_bad_upload_shows_the_message_and_keeps_the_part(app):
    app.radio(key="kind").set_value("Upload a CAD file").run()
    app.file_uploader[0].set_value(("broken.stl", b"this is not a mesh", "model/stl")).run()
    no_trouble(app)
    assert app.error and "STL" in app.error[0].value
    assert metrics(app)["Triangles"] == "2,768"  # the pillar stays


def test_a_good_upload_replaces_the_part(app):
    import trimesh
    box = trimesh.creation.box(extents=(200.0, 100.0, 50.0))
    app.radio(key="kind").set_value("Upload a CAD file").run()
    app.file_uploader[0].set_value(("box.stl", box.export(file_type="stl"), "model/stl")).run()
    no_trouble(app)
    assert not app.error
    assert metrics(app)["Triangles"] == "12" and metrics(app)["Size (mm)"] == "200×100×50"


def test_sensor_page_bad_constraint_shows_a_clear_error_and_keeps_the_last_good_one():
    at = opened("sensor", QUICK)
    at.number_input(key="w:tc.theta2_deg").set_value(95.0).run()
    no_trouble(at)
    assert any("tc.theta2_deg must lie strictly between 0 and 90" in e.value for e in at.error)
    assert at.session_state["values"].get("tc.theta2_deg", 60.0) == 60.0
    assert int(metrics(at)["Valid points"].replace(",", "")) > 1000  # the preview stays


def test_sensor_page_focus_limits_follow_the_f_number():
    at = opened("sensor", QUICK)
    at.number_input(key="w:tc.f_number").set_value(16.0).run()
    text = " ".join(m.value for m in at.markdown)
    # A = 12.5/16 = 0.78125 mm: D1 = 5859.375/(9.765625 + 3.11375) = 454.9,
    # D2 = 5859.375/(9.765625 - 3.11375) = 880.9
    assert "D1 = **455 mm**" in text and "D2 = **881 mm**" in text


def test_sensor_preview_shows_fringes_causes_and_points_and_polish_makes_glare():
    at = opened("sensor", QUICK)
    assert len(at.get("image")) == 3 and len(plotly_figures(at)) == 1  # fringes, white, causes
    (figure,) = plotly_figures(at)
    assert {"M", "frustum"} <= {t.get("name") for t in figure["data"]}
    at.radio(key="preview_surface").set_value("nominal material everywhere").run()
    at.selectbox(key="preset").select("matte paint").run()
    matte = int(metrics(at)["Glare px"].replace(",", ""))
    at.selectbox(key="preset").select("polished").run()
    no_trouble(at)
    assert at.session_state["values"]["material.ks"] == 0.8
    assert int(metrics(at)["Glare px"].replace(",", "")) > matte + 100


def test_plan_page_opened_directly_shows_a_finished_plan():
    from core.cli.export import TABLE1_COLUMNS

    # the pillar at the far end of a longer table: some of its far side is out of reach
    at = opened("plan", {**QUICK, "cell.work_point_mm": (850.0, 0.0),
                         "cell.table_mm": (1600.0, 800.0)})
    assert not at.error and not at.warning
    assert any("finished plan" in i.value for i in at.info)
    assert any("Switch K closed" in s.value for s in at.success)
    names = {t.get("name") for t in plotly_figures(at)[0]["data"]}
    assert {"M", "Pc (measured)", "V: initial"} <= names
    assert list(table_with(at, "unreachable_share").columns) == list(TABLE1_COLUMNS)
    (unreachable,) = [m for m in at.metric if m.label == "Unreachable surface"]
    share = float(unreachable.value.rstrip("%")) / 100
    assert 0 < share < 0.5 and unreachable.proto.delta.endswith("mm²")
    # the unmeasured surface a trace per reason, named with its area; out of reach is the
    # unreachable surface of the metric
    assert f"out of reach, {unreachable.proto.delta}" in names
    from core.feedback.records import LABELS
    drawn = [name for name in names if name and name.split(",")[0] in LABELS.values()]
    assert all(name.endswith(" mm²") and name.split(", ")[1] != "0 mm²" for name in drawn)
    (caption,) = [c.value for c in at.caption if c.value.startswith("Unmeasured at k = ")]
    assert f"out of reach {unreachable.proto.delta}" in caption
    (reached,) = [m.value for m in at.metric if m.label == "PUMA 560 reaches"]
    assert reached.split("/")[0] == reached.split("/")[1]  # only views in reach are planned


def test_plan_page_sensor_only_study_says_so_and_counts_nothing_unreachable():
    far = {"cell.work_point_mm": (850.0, 0.0), "cell.table_mm": (1600.0, 800.0)}
    at = opened("plan", {**QUICK, "loop.max_iter": 0, **far})  # the pillar at the far edge
    assert metrics(at)["Unreachable surface"] != "0.0%"
    at.toggle(key="w:loop.require_reach").set_value(False).run()
    no_trouble(at)
    assert at.session_state["values"]["loop.require_reach"] is False
    assert any("Sensor-only study: reach not required" in w.value for w in at.warning)
    assert metrics(at)["Unreachable surface"] == "0.0%"
    assert not table_with(at, "unreachable_share")["require_reach"].iloc[0]


def test_plan_page_plans_a_second_setup_and_shows_the_whole_part():
    at = opened(None, {"tc.resolution_px": (160, 128), "loop.max_iter": 1})
    at.selectbox(key="sample").select("step_block").run()  # setup 2 shows its resting face
    at.selectbox(key="w:cell.setups").select("2").run()
    no_trouble(at)
    assert at.session_state["values"]["cell.setups"] == "2"
    assert any("a second setup turns the part" in c.value for c in at.caption)
    at.switch_page("pages/plan.py").run()
    no_trouble(at)
    assert not any("whole part" in s.value for s in at.success)
    at.button(key="setup2").click().run()
    no_trouble(at)
    assert at.radio(key="setup_shown").value == 2
    at.button(key="run").click().run()
    no_trouble(at)
    (whole,) = [s.value for s in at.success if "The whole part, 2 setups" in s.value]
    coverage = float(whole.split("coverage ")[1].split()[0])
    assert coverage > 0.85 and "on the table 0 mm²" in whole
    at.radio(key="setup_shown").set_value(1).run()  # setup 1 is kept as it was
    no_trouble(at)
    assert "resting pose 0" in at.radio(key="setup_shown").options[0]
    at.switch_page("pages/error_map.py").run()  # both maps, and the two fused
    no_trouble(at)
    assert at.radio(key="map_setup").value == 2
    (fused,) = [i.value for i in at.info if "2 setups fused in the part's frame" in i.value]
    assert int(fused.split("fused in the part's frame:** ")[1].split()[0].replace(",", "")) > 0


def test_plan_page_plans_v0_steps_looks_back_and_runs_to_the_switch():
    at = opened("plan", QUICK)
    at.button(key="start").click().run()
    no_trouble(at)
    assert not at.error and any("V0 is placed" in i.value for i in at.info)
    views = int(metrics(at)["Viewpoints"])
    assert views >= 3  # V0 of the pillar
    at.button(key="step").click().run()
    assert len(at.dataframe[0].value) == 1  # Table 1 at k = 0
    figure_3d, convergence, robot = plotly_figures(at)
    assert {"M", "V: initial", "Pc (measured)"} <= {t.get("name") for t in figure_3d["data"]}
    assert any(t.get("name") == "Q" for t in convergence["data"])
    assert any(t.get("name") in ("PUMA 560", "sensor body") for t in robot["data"])
    table = at.dataframe[1].value
    assert len(table) == views and {"reachable", "reach", "joints (deg)"} <= set(table.columns)
    at.button(key="run").click().run()
    no_trouble(at)
    assert any("Switch K closed" in s.value for s in at.success)
    q = at.dataframe[0].value["Q"].to_numpy()
    assert len(q) >= 2 and q[-1] < q[0]
    cycle = at.dataframe[0].value["cycle_time_s"].to_numpy()  # V_k grows: so does its time
    assert (np.diff(cycle) > 0).all()
    assert float(metrics(at)["Cycle time (s)"]) == pytest.approx(cycle[-1], abs=0.05)
    at.slider[0].set_value(0).run()  # look back at k = 0
    assert int(metrics(at)["Viewpoints"]) == views


def test_plan_page_bad_setting_shows_the_error_and_keeps_the_page():
    at = opened("plan", QUICK)
    at.number_input(key="w:loop.q_tol").set_value(0.0).run()
    no_trouble(at)
    assert any("loop.q_tol" in e.value for e in at.error)
    assert len(plotly_figures(at)) == 3  # the plan is still shown


def test_changing_tc_after_a_plan_marks_it_stale():
    at = opened("plan", QUICK)
    at.button(key="start").click().run()
    at.switch_page("pages/sensor.py").run()
    at.number_input(key="w:tc.standoff_mm").set_value(580.0).run()
    at.switch_page("pages/plan.py").run()
    no_trouble(at)
    assert any("tc.standoff_mm" in w.value for w in at.warning)
    at.button(key="replan").click().run()
    no_trouble(at)
    assert not at.warning and any("finished plan" in i.value for i in at.info)


def test_error_map_page_renders_and_follows_the_tolerance():
    at = opened("error_map", MAPPED)
    assert not at.error
    shown = metrics(at)
    assert int(shown["Points"].replace(",", "")) > 10_000
    assert float(shown["RMS vs truth (mm)"]) < 0.1  # the pillar's deviation is recovered
    figure, histogram = plotly_figures(at)
    assert any(t.get("name") == "worst deviations" for t in figure["data"])
    within = float(shown["Within ±0.2 mm"].rstrip("%"))
    at.slider(key="tolerance").set_value(0.5).run()
    assert float(metrics(at)["Within ±0.5 mm"].rstrip("%")) > within
    at.radio(key="colours").set_value("decision").run()
    no_trouble(at)
    shown = metrics(at)  # ISO 14253-1's three shares add up, and u is shown
    assert sum(float(shown[m].rstrip("%")) for m in ("Conforming", "Not proven",
                                                      "Non-conforming")) == pytest.approx(100,
                                                                                          abs=0.2)
    assert 0 < float(shown["RMS u (mm)"]) < 0.2
    at.button(key="prepare").click().run()
    no_trouble(at)
    buttons = {b.proto.label for b in at.get("download_button")}
    assert buttons == {"report.json", "table1.csv", "viewpoints.csv", "error_map.ply",
                       "error_map.csv", "error_map.png", "report.html"}
    report = json.loads(at.session_state["map_files"][1]["report.json"])
    page = at.session_state["map_files"][1]["report.html"].decode()  # made from those files
    assert "ISO 14253-1's decision at ±0.5 mm" in page
    assert f'data-share="{report["error_map"]["decision"]["conforming"]}"' in page
    assert report["error_map"]["tolerance_mm"] == 0.5  # the page's tolerance, not the default
    assert report["error_map"]["decision"]["conforming"] == pytest.approx(
        float(metrics(at)["Conforming"].rstrip("%")) / 100, abs=5e-4)
    assert report["error_map"]["within_tolerance"] == pytest.approx(
        float(metrics(at)["Within ±0.5 mm"].rstrip("%")) / 100, abs=5e-4)
    assert all("reachable" in v for v in report["viewpoints"])


def test_error_map_page_offers_the_robot_program_with_its_summary():
    at = opened("error_map", QUICK)  # the finished plan of the tests above, cached
    at.button(key="prepare_program").click().run()
    no_trouble(at)
    assert {"program.csv", "program.json", "program.yaml"} <= {
        b.proto.label for b in at.get("download_button")}  # the PUMA 560: no URScript
    _, program, table = at.session_state["program"]
    lines = table.splitlines()
    assert lines[0].startswith("order,viewpoint,k,cause,shots,j1_deg,")
    shown = metrics(at)
    assert len(lines) == 1 + int(shown["Targets"]) == 1 + len(program["targets"])
    moves = [int(shown[name]) for name in ("Moves free", "Moves via", "Moves colliding")]
    assert sum(moves) == int(shown["Targets"]) - 1  # one move between consecutive targets
    assert [line.split(",")[0] for line in lines[1:]] == [str(n) for n in range(len(lines) - 1)]
    # the cycle time shown is the program's: at least its views' settling and exposures
    assert float(shown["Cycle time (s)"]) == pytest.approx(program["cycle_time_s"], abs=0.05)
    assert program["cycle_time_s"] >= 0.8 * len(program["targets"])


def test_how_it_works_shows_the_equations_with_live_values():
    at = opened("theory", {**QUICK, "tc.f_number": 16.0})
    assert not at.error
    latex = " ".join(el.value for el in at.latex)
    assert "D_1 = 454.9" in latex and "Q = \\sqrt" in latex
    assert "\\text{non-conforming}" in latex  # ISO 14253-1, a backslash before text


def test_how_it_works_runs_the_papers_fig10_and_shows_it():
    at = opened("theory", QUICK)
    at.radio(key="experiment").set_value("fig10").run()
    at.button(key="run_experiment").click().run()
    no_trouble(at)
    assert any(type(e).__name__ == "Image" for e in at.main)  # the figure
    summary = next(d.value for d in at.dataframe if "one shot at 600 mm" in d.value.index)
    rows = {name: row for name, row in summary.iterrows()}
    one, mean = rows["one shot at 600 mm"], rows["mean of 8 shots at 600 mm"]
    assert mean["std_mm"] < one["std_mm"] / 2  # √8 ≈ 2.8 in the model


def test_two_sessions_side_by_side_stay_independent():
    first, second = opened(values=QUICK), opened(values=QUICK)
    first.selectbox(key="sample").select("two_tone_plate").run()  # the quickest f0
    first.switch_page("pages/plan.py").run()
    first.button(key="start").click().run()
    second.run()
    assert metrics(second)["Triangles"] == "2,768"
    assert "loop" not in second.session_state and "loop" in first.session_state
    second.switch_page("pages/sensor.py").run()
    second.number_input(key="w:tc.standoff_mm").set_value(590.0).run()
    assert first.session_state["values"].get("tc.standoff_mm", 600.0) == 600.0


def test_sweep_page_opened_directly_shows_the_default_grid_ready_to_run():
    at = AppTest.from_file(APP, default_timeout=120)
    at.run()
    at.switch_page("pages/sweep.py").run()
    assert not at.exception and not at.error
    (points,) = at.dataframe
    table = points.value
    assert list(table.columns) == ["point", "part", "tc.standoff_mm", "loop.w"]
    assert len(table) == 4 and set(table["part"]) == {"two_tone_plate"}
    assert at.button(key="sweep_run").label == "Run 4 plan(s) on 2 worker(s)"
    assert at.selectbox(key="sweep_resolution").value == "160x128"


def test_sweep_page_runs_a_small_sweep_with_its_table_plot_and_download():
    at = AppTest.from_file(APP, default_timeout=300)
    at.run()
    at.switch_page("pages/sweep.py").run()
    at.multiselect(key="sweep_parts").set_value(["pillar"])
    at.text_input(key="sweep_values_1").set_value("1").run()
    assert len(at.dataframe[0].value) == 2
    at.button(key="sweep_run").click().run()
    assert not at.exception and not at.error
    assert {m.label: m.value for m in at.metric}["Points"] == "2"
    rows = at.dataframe[1].value
    assert list(rows["tc.standoff_mm"]) == [550.0, 650.0] and set(rows["status"]) == {"ok"}
    (figure,) = plotly_figures(at)
    names = [t.get("name") for t in figure["data"]]
    assert "pillar" in names and "pillar: Pareto front" in names
    assert at.get("download_button")[0].label == "Download sweep.csv"


def test_sweep_page_bad_value_shows_the_error_before_any_run():
    at = AppTest.from_file(APP, default_timeout=120)
    at.run()
    at.switch_page("pages/sweep.py").run()
    at.text_input(key="sweep_values_0").set_value("550,near").run()
    assert not at.exception
    assert any("tc.standoff_mm must be a number" in e.value for e in at.error)
    assert len(at.button) == 0  # nothing to run
