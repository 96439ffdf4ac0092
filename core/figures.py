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


CAUSE_COLOURS = {"initial": "#2e7d32", "shadow": "#3f51b5", "reflection": "#f9a825",
                 "inaccuracy": "#c2185b", "uncovered": "#ef6c00", "manual": "#616161"}
HOLE_COLOURS = {"shadow": "#3f51b5", "reflection": "#f9a825", "inaccuracy": "#c2185b",
                "uncovered": "#ef6c00"}


def plan_figure(mesh, viewpoints, surf=None, evaluation=None, axis_mm: float = 80.0):
    """The placed part, each viewpoint as a line along its view colour-coded by cause, and
    (with an evaluation) the holes' samples coloured by cause. Base frame, mm."""
    x, y, z = np.asarray(mesh.vertices, float).T
    i, j, k = np.asarray(mesh.faces).T
    traces = [go.Mesh3d(x=x, y=y, z=z, i=i, j=j, k=k, color="#b0bec5", flatshading=True,
                        opacity=1.0, name="M", hoverinfo="skip",
                        lighting={"ambient": 0.5, "diffuse": 0.8, "facenormalsepsilon": 0,
                                  "vertexnormalsepsilon": 0})]
    for cause, colour in CAUSE_COLOURS.items():
        chosen = [v for v in viewpoints if v.cause == cause]
        if not chosen:
            continue
        start = np.array([v.position for v in chosen])
        end = start + axis_mm * np.array([v.direction for v in chosen])
        line = np.full((3 * len(chosen), 3), np.nan)
        line[0::3], line[1::3] = start, end
        traces.append(go.Scatter3d(x=line[:, 0], y=line[:, 1], z=line[:, 2], mode="lines",
                                   line={"color": colour, "width": 5}, name=f"V: {cause}",
                                   hoverinfo="skip"))
        traces.append(go.Scatter3d(
            x=start[:, 0], y=start[:, 1], z=start[:, 2], mode="markers",
            marker={"size": 4, "color": colour}, showlegend=False,
            text=[f"#{v.id} k={v.k} {v.cause}, {v.shots} shot(s)" for v in chosen],
            hovertemplate="%{text}<extra></extra>"))
    if evaluation is not None and surf is not None:
        for hole_cause, colour in HOLE_COLOURS.items():
            index = [h.samples for h in evaluation.holes if h.cause == hole_cause]
            if hole_cause == "inaccuracy":
                index.append(np.flatnonzero(evaluation.inaccurate))
            index = np.concatenate(index) if index else np.array([], int)
            if len(index):
                p = surf.points[index]
                traces.append(go.Scatter3d(x=p[:, 0], y=p[:, 1], z=p[:, 2], mode="markers",
                                           marker={"size": 2, "color": colour},
                                           name=f"hole: {hole_cause}", hoverinfo="skip"))
    fig = go.Figure(traces)
    fig.update_layout(margin={"l": 0, "r": 0, "t": 0, "b": 0}, height=560,
                      legend={"itemsizing": "constant"},
                      scene={"aspectmode": "data", "xaxis_title": "x (mm)",
                             "yaxis_title": "y (mm)", "zaxis_title": "z (mm)"})
    return fig


def convergence_figure(records, q_tol: float) -> go.Figure:
    """Q, u_k, v_k and σ over the iterations k, with the tolerance of the switch K (Fig 11)."""
    k = [r.k for r in records]
    fig = go.Figure()
    for name, values, dash in (("Q", [r.q for r in records], "solid"),
                               ("σ (mm)", [r.sigma_mm for r in records], "dot"),
                               ("v_k (mm)", [r.v_mm for r in records], "dash"),
                               ("u_k", [r.u for r in records], "dashdot")):
        fig.add_trace(go.Scatter(x=k, y=values, mode="lines+markers", name=name,
                                 line={"dash": dash}))
    fig.add_hline(y=q_tol, line={"color": "grey", "dash": "dot"},
                  annotation_text=f"Q tolerance {q_tol:g}")
    fig.update_layout(height=340, margin={"l": 10, "r": 10, "t": 10, "b": 10},
                      xaxis_title="iteration k", yaxis_title="value", xaxis={"dtick": 1})
    return fig
