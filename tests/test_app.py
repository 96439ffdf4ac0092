"""The app through streamlit.testing.v1.AppTest: the part page shows M, its repairs and TC."""

import base64
import json
from pathlib import Path

import numpy as np
import pytest
from streamlit.testing.v1 import AppTest

APP = str(Path(__file__).resolve().parent.parent / "app.py")


def plotly_figures(at):
    """The plotly figures on the page, as dicts (numpy arrays arrive base64-encoded)."""
    return [json.loads(el.proto.spec) for el in at.get("plotly_chart")]


def decoded(value):
    if isinstance(value, dict) and "bdata" in value:
        return np.frombuffer(base64.b64decode(value["bdata"]), dtype=value["dtype"])
    return np.asarray(value)


@pytest.fixture
def app():
    at = AppTest.from_file(APP, default_timeout=120)
    at.run()
    assert not at.exception, [e.message for e in at.exception]
    return at


def test_part_page_opens_on_the_pillar_in_3d(app):
    assert not app.error
    metrics = {m.label: m.value for m in app.metric}
    assert metrics["Triangles"] == "2,768"
    (figure,) = plotly_figures(app)
    (trace,) = figure["data"]
    assert trace["type"] == "mesh3d" and len(decoded(trace["i"])) == 2768
    assert any("6808 duplicate vertices merged" in m.value for m in app.markdown)


def test_choosing_another_sample_shows_it(app):
    app.selectbox(key="sample").select("step_block").run()
    assert {m.label: m.value for m in app.metric}["Triangles"] == "54"
    assert {m.label: m.value for m in app.metric}["Size (mm)"] == "240×160×110"


def test_bad_constraint_shows_a_clear_error_and_keeps_the_part(app):
    app.number_input[3].set_value(95.0).run()  # θ2 camera
    assert not app.exception
    assert any("tc.theta2_deg must lie strictly between 0 and 90" in e.value for e in app.error)
    assert {m.label: m.value for m in app.metric}["Triangles"] == "2,768"
    assert len(plotly_figures(app)) == 1


def test_focus_limits_follow_the_f_number(app):
    app.number_input[1].set_value(16.0).run()
    text = " ".join(m.value for m in app.markdown)
    # A = 12.5/16 = 0.78125 mm: D1 = 5859.375/(9.765625 + 3.11375) = 454.9,
    # D2 = 5859.375/(9.765625 - 3.11375) = 880.9
    assert "D1 = **455 mm**" in text and "D2 = **881 mm**" in text


def test_plan_page_plans_v0_steps_and_runs_to_the_switch():
    at = AppTest.from_file(APP, default_timeout=300)
    at.run()
    at.switch_page("pages/plan.py").run()
    assert any("Plan V0" in i.value for i in at.info)
    at.selectbox(key="plan_resolution").select("320x256")
    at.button(key="start").click().run()
    assert not at.exception and not at.error
    views = int({m.label: m.value for m in at.metric}["Viewpoints V"])
    assert views >= 3  # V0 of the pillar
    at.button(key="step").click().run()
    assert len(at.dataframe) == 1 and len(at.dataframe[0].value) == 1  # Table 1, k = 0
    (figure_3d, convergence) = plotly_figures(at)
    names = {t.get("name") for t in figure_3d["data"]}
    assert "M" in names and "V: initial" in names
    assert any(t.get("name") == "Q" for t in convergence["data"])
    at.button(key="run").click().run()
    assert any("Switch K closed" in s.value for s in at.success)
    q = at.dataframe[0].value["Q"].to_numpy()
    assert q[-1] < q[0]


def test_plan_page_bad_setting_shows_the_error_and_keeps_the_page():
    at = AppTest.from_file(APP, default_timeout=120)
    at.run()
    at.switch_page("pages/plan.py").run()
    at.number_input(key="plan_q_tol").set_value(0.0)
    at.button(key="start").click().run()
    assert not at.exception
    assert any("loop.q_tol" in e.value for e in at.error)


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
