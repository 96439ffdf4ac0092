"""The Streamlit app: ``streamlit run app.py`` (or ``make run``).

Streamlit runs this file as ``__main__``. The server's child processes (the loader of an
uploaded mesh, a sweep's Dask workers: multiprocessing's forkserver children) run their
parent's main script again, as ``__mp_main__``, before their work; they run none of the app.
"""

if __name__ == "__main__":
    import streamlit as st

    st.set_page_config(page_title="Feedback sensor planning", layout="wide")
    st.navigation([st.Page("pages/part.py", title="Part", default=True),
                   st.Page("pages/sensor.py", title="Sensor and TC", url_path="sensor"),
                   st.Page("pages/plan.py", title="Feedback planning", url_path="plan"),
                   st.Page("pages/error_map.py", title="Error map", url_path="error-map"),
                   st.Page("pages/calibration.py", title="Calibration",
                           url_path="calibration"),
                   st.Page("pages/theory.py", title="How it works", url_path="how-it-works"),
                   st.Page("pages/sweep.py", title="Sweep", url_path="sweep")]).run()
