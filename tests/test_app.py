"""The app through streamlit.testing.v1.AppTest: every page, its main clicks, bad input, and
two sessions side by side."""

import base64
import json
from pathlib import Path

import numpy as np
import pytest
from streamlit.testing.v1 import AppTest

APP = str(Path(__file__).resolve().parent.parent / "app.py")
QUICK = {"tc.resolution_px": (320, 256)}  # a small camera so whole plans take seconds


def plotly_figures(at):
    """The plotly figures on the page, as dicts (numpy arrays arrive base64-encoded)."""
    return [json.loads(el.proto.spec) for el in at.get("plotly_chart")]


def decoded(value):
    if isinstance(value, dict) and "bdata" in value:
        return np.frombuffer(base64.b64decode(value["bdata"]), dtype=value["dtype"])
    return np.asarray(value)


def metrics(at) -> dict:
    return {m.label: m.value for m in at.metric}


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
    assert any(t.get("name") == "PUMA 560" for t in cell["data"])
    assert any("6808 duplicate vertices merged" in m.value for m in app.markdown)


def test_choosing_another_sample_shows_it(app):
    app.selectbox(key="sample").select("step_block").run()
    assert metrics(app)["Triangles"] == "54"
    assert metrics(app)["Size (mm)"] == "240×160×110"


def test_moving_the_part_moves_it_in_the_cell(app):
    app.number_input(key="place_x").set_value(600.0).run()
    no_trouble(app)
    assert app.session_state["placement"][0] == 600.0
    assert any("mm from the PUMA 560's shoulder" in c.value for c in app.caption)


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
    at = opened("plan", QUICK)
    assert not at.error
    assert any("finished plan" in i.value for i in at.info)
    assert any("Switch K closed" in s.value for s in at.success)
    names = {t.get("name") for t in plotly_figures(at)[0]["data"]}
    assert {"M", "Pc (measured)", "V: initial"} <= names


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
    at = opened("error_map", QUICK)
    assert not at.error
    shown = metrics(at)
    assert int(shown["Points"].replace(",", "")) > 10_000
    assert float(shown["RMS vs truth (mm)"]) < 0.1  # the pillar's deviation is recovered
    figure, histogram = plotly_figures(at)
    assert any(t.get("name") == "worst deviations" for t in figure["data"])
    within = float(shown["Within ±0.2 mm"].rstrip("%"))
    at.slider(key="tolerance").set_value(0.5).run()
    assert float(metrics(at)["Within ±0.5 mm"].rstrip("%")) > within
    at.toggle(key="go_no_go").set_value(True).run()
    no_trouble(at)
    at.button(key="prepare").click().run()
    no_trouble(at)
    buttons = {b.proto.label for b in at.get("download_button")}
    assert buttons == {"report.json", "table1.csv", "viewpoints.csv", "error_map.ply",
                       "error_map.csv", "error_map.png"}
    report = json.loads(at.session_state["map_files"][1]["report.json"])
    assert report["error_map"]["tolerance_mm"] == 0.5  # the page's tolerance, not the default
    assert report["error_map"]["within_tolerance"] == pytest.approx(
        float(metrics(at)["Within ±0.5 mm"].rstrip("%")) / 100, abs=5e-4)
    assert all("reachable" in v for v in report["viewpoints"])


def test_how_it_works_shows_the_equations_with_live_values():
    at = opened("theory", {**QUICK, "tc.f_number": 16.0})
    assert not at.error
    latex = " ".join(el.value for el in at.latex)
    assert "D_1 = 454.9" in latex and "Q = \\sqrt" in latex


def test_two_sessions_side_by_side_stay_independent():
    first, second = opened(values=QUICK), opened(values=QUICK)
    first.selectbox(key="sample").select("step_block").run()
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
    at.multiselect(key="sweep_parts").set_value(["step_block"])
    at.text_input(key="sweep_values_1").set_value("1").run()
    assert len(at.dataframe[0].value) == 2
    at.button(key="sweep_run").click().run()
    assert not at.exception and not at.error
    assert {m.label: m.value for m in at.metric}["Points"] == "2"
    rows = at.dataframe[1].value
    assert list(rows["tc.standoff_mm"]) == [550.0, 650.0] and set(rows["status"]) == {"ok"}
    (figure,) = plotly_figures(at)
    names = [t.get("name") for t in figure["data"]]
    assert "step_block" in names and "step_block: Pareto front" in names
    assert at.get("download_button")[0].label == "Download sweep.csv"


def test_sweep_page_bad_value_shows_the_error_before_any_run():
    at = AppTest.from_file(APP, default_timeout=120)
    at.run()
    at.switch_page("pages/sweep.py").run()
    at.text_input(key="sweep_values_0").set_value("550,near").run()
    assert not at.exception
    assert any("tc.standoff_mm must be a number" in e.value for e in at.error)
    assert len(at.button) == 0  # nothing to run
