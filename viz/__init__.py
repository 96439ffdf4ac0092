"""The app's figures: plotly figures built from core's data. No module of core's library
imports this package; the command line (``python -m core sweep``) draws sweep.html with it."""
