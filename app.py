"""The Streamlit app: ``streamlit run app.py`` (or ``make run``)."""

import os

import streamlit as st

from core.samples import sample_names
from pages import common

st.set_page_config(page_title="Feedback sensor planning", layout="wide")
# the sample parts' finished plans, computed ahead in the background (PLANNER_WARM_UP=none:
# not at all, e.g. for tests that time their own plans; a comma list: those parts)
warm = os.environ.get("PLANNER_WARM_UP", "all")
if warm != "none":
    names = sample_names()
    chosen = names if warm == "all" else [n for n in warm.split(",") if n in names]
    common.warm_up(tuple(sorted(chosen, key=lambda n: n != common.DEFAULT_SAMPLE)))
page = st.navigation([st.Page("pages/part.py", title="Part", default=True),
               st.Page("pages/sensor.py", title="Sensor and TC", url_path="sensor"),
               st.Page("pages/plan.py", title="Feedback planning", url_path="plan"),
               st.Page("pages/error_map.py", title="Error map", url_path="error-map"),
               st.Page("pages/calibration.py", title="Calibration", url_path="calibration"),
               st.Page("pages/theory.py", title="How it works", url_path="how-it-works"),
               st.Page("pages/sweep.py", title="Sweep", url_path="sweep")])
st.sidebar.caption(common.server_status())
page.run()
