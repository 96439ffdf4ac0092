"""Plotly figure builders for the app: plain functions from core data to figures."""

from __future__ import annotations

import numpy as np
import plotly.graph_objects as go

MAX_BROWSER_TRIANGLES = 200_000  # beyond this the figure JSON grows past ~10 MB


def part_figure(part, color: str = "#8fa8c8", title: str | None = None) -> go.Figure:
    """One merged ``Mesh3d`` of the part M in its own frame (mm), flat shaded.

    Meshes above ``MAX_BROWSER_TRIANGLES`` are decimated for display only.
    """
    mesh = part.mesh
    if len(mesh.faces) > MAX_BROWSER_TRIANGLES:
        mesh = mesh.simplify_quadric_decimation(face_count=MAX_BROWSER_TRIANGLES)
    x, y, z = np.asarray(mesh.vertices, float).T
    i, j, k = np.asarray(mesh.faces).T
    trace = go.Mesh3d(x=x, y=y, z=z, i=i, j=j, k=k, color=color, flatshading=True,
                      lighting={"ambient": 0.45, "diffuse": 0.8, "specular": 0.2,
                                "facenormalsepsilon": 0, "vertexnormalsepsilon": 0},
                      lightposition={"x": 1000, "y": 500, "z": 2000}, name=part.name,
                      hovertemplate="x %{x:.1f} mm<br>y %{y:.1f} mm<br>z %{z:.1f} mm<extra></extra>")
    fig = go.Figure(trace)
    fig.update_layout(
        title=title, margin={"l": 0, "r": 0, "t": 30 if title else 0, "b": 0}, height=520,
        scene={"aspectmode": "data", "xaxis_title": "x (mm)", "yaxis_title": "y (mm)",
               "zaxis_title": "z (mm)", "camera": {"eye": {"x": 1.7, "y": -1.7, "z": 1.2}}},
    )
    return fig
