"""The Streamlit app: ``streamlit run app.py`` (or ``make run``)."""

import streamlit as st

st.set_page_config(page_title="Feedback sensor planning", layout="wide")
st.navigation([st.Page("pages/part.py", title="Part", default=True),
               st.Page("pages/plan.py", title="Feedback loop"),
               st.Page("pages/sweep.py", title="Sweep")]).run()
