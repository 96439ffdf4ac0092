"""The app's figures: plotly figures built from core's data (core never imports this package)."""
