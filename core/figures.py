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


PART_SYMBOLS = ("circle", "square", "diamond", "triangle-up", "x", "cross", "star", "hexagon")


def sweep_figure(rows, colour_by: str | None = None) -> go.Figure:
    """A sweep's points as viewpoints against coverage, coloured by one swept setting, with
    each part's Pareto front (fewest viewpoints for the most coverage) as a line.

    Parameters
    ----------
    rows : list of dict
        The sweep's rows (``core.sweep.point_row``); failed points are left out.
    colour_by : str, optional
        The row column (a setting's dotted name) that colours the markers; numbers get a
        colour scale, text a colour per value. None: one colour per part.
    """
    from core.sweep import pareto_front

    ok = [r for r in rows if r["status"] == "ok"]
    parts = list(dict.fromkeys(r["part"] for r in ok))
    swept = [c for c in (rows[0] if rows else {}) if "." in c]  # settings' dotted names
    numeric = colour_by is not None and all(isinstance(r[colour_by], (int, float)) for r in ok)
    levels = list(dict.fromkeys(str(r[colour_by]) for r in ok)) if colour_by else []
    palette = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2",
               "#17becf")
    fig = go.Figure()
    for p, part in enumerate(parts):
        chosen = [r for r in ok if r["part"] == part]
        if numeric:
            colour = [r[colour_by] for r in chosen]
        elif colour_by:
            colour = [palette[levels.index(str(r[colour_by])) % len(palette)] for r in chosen]
        else:
            colour = palette[p % len(palette)]
        text = ["<br>".join([f"#{r['index']} {part}"] + [f"{k} = {r[k]}" for k in swept]
                            + [f"Q = {r['Q']:.4f}, σ = {r['sigma_mm']:.4f} mm",
                               f"{r['iterations']} iteration(s), {r['stop']}"])
                for r in chosen]
        marker = {"size": 11, "color": colour, "symbol": PART_SYMBOLS[p % len(PART_SYMBOLS)],
                  "line": {"width": 1, "color": "#263238"}}
        if numeric:
            marker.update(colorscale="Viridis", cmin=min(r[colour_by] for r in ok),
                          cmax=max(r[colour_by] for r in ok), showscale=p == 0,
                          colorbar={"title": {"text": colour_by}})
        fig.add_trace(go.Scatter(x=[r["viewpoints"] for r in chosen],
                                 y=[r["coverage"] for r in chosen], mode="markers",
                                 marker=marker, name=part, text=text,
                                 hovertemplate="%{text}<br>%{x} viewpoints, coverage %{y:.3f}"
                                               "<extra></extra>"))
        front = pareto_front(chosen)
        fig.add_trace(go.Scatter(x=[r["viewpoints"] for r in front],
                                 y=[r["coverage"] for r in front], mode="lines",
                                 line={"shape": "hv", "dash": "dot", "color": "#455a64"},
                                 name=f"{part}: Pareto front", hoverinfo="skip"))
    if colour_by and not numeric:  # a legend entry per value of the colouring setting
        for value in levels:
            fig.add_trace(go.Scatter(x=[None], y=[None], mode="markers", name=f"{colour_by} = "
                                     f"{value}", marker={"size": 11, "color": palette[
                                         levels.index(value) % len(palette)]}))
    views = [r["viewpoints"] for r in ok] or [0]
    fig.update_layout(height=460, margin={"l": 10, "r": 10, "t": 30, "b": 10},
                      xaxis={"title": "viewpoints |V|", "tick0": 0,  # whole numbers of views
                             "dtick": max(1, (max(views) - min(views)) // 8)},
                      yaxis_title="coverage of the CAD area",
                      title={"text": "Sweep: viewpoints against coverage", "font": {"size": 14}},
                      legend={"itemsizing": "constant", "orientation": "h", "y": -0.18})
    return fig
