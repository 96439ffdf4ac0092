"""Files the command line writes: point clouds (PLY), cause maps and fringe images (PNG), JSON."""

from __future__ import annotations

import contextlib
import os
import shutil
import uuid
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d

from core import jsontext
from core.scanner import CAUSE_NAMES, Scan
from core.model.viewpoint import REPORTED_DECIMALS, Viewpoint, as_reported

# one colour per cause (RGB), in CAUSE_NAMES order
CAUSE_COLOURS = np.array([
    [46, 160, 67],    # valid: green
    [40, 40, 40],     # background: near black
    [70, 90, 200],    # shadow: blue
    [250, 220, 40],   # glare: yellow
    [200, 60, 200],   # low contrast: magenta
    [240, 130, 30],   # out of focus: orange
    [220, 40, 40],    # grazing: red
], np.uint8)


def write_points(path: str | Path, points, *, dtype=np.float32, **attributes) -> None:
    """Write points (n, 3) mm as a binary PLY with extra per-point scalar ``attributes`` (n,).

    An attribute named ``colors`` may be (n, 3) uint8, one named ``normals`` (n, 3) float
    (written as nx, ny, nz). ``dtype`` is the numbers' type in the file: float32, or float64
    where they must read back exactly (a scan that the loop reads again). No points (a view
    whose every pixel the sensor rejected) make a PLY of no vertices with the same properties.
    """
    if len(points) == 0:
        _write_empty_ply(path, dtype, attributes)
        return
    cloud = o3d.t.geometry.PointCloud(o3d.core.Tensor(np.asarray(points, dtype)))
    for name, values in attributes.items():
        values = np.asarray(values)
        if name == "colors":
            cloud.point["colors"] = o3d.core.Tensor(values.astype(np.uint8))
        elif name == "normals":
            cloud.point["normals"] = o3d.core.Tensor(values.astype(dtype).reshape(-1, 3))
        else:
            cloud.point[name] = o3d.core.Tensor(values.astype(dtype).reshape(-1, 1))
    if not o3d.t.io.write_point_cloud(str(path), cloud):
        raise OSError(f"could not write {path}")


def _write_empty_ply(path, dtype, attributes) -> None:
    """:func:`write_points` of no points: the header alone (Open3D writes no empty cloud)."""
    kind = "double" if np.dtype(dtype) == np.float64 else "float"
    names = ["x", "y", "z"]
    for name in attributes:
        names += {"colors": [], "normals": ["nx", "ny", "nz"]}.get(name, [name])
    lines = ["ply", "format binary_little_endian 1.0", "element vertex 0"]
    lines += [f"property {kind} {name}" for name in names]
    if "colors" in attributes:
        lines += [f"property uchar {c}" for c in ("red", "green", "blue")]
    Path(path).write_text("\n".join(lines + ["end_header"]) + "\n")


def cause_image(causes: np.ndarray, counts: dict[str, int] | None = None) -> np.ndarray:
    """(h, w + legend, 3) uint8 RGB: the cause map coloured, with a legend panel at the right.

    Examples
    --------
    >>> cause_image(np.zeros((64, 80), np.uint8)).shape
    (64, 300, 3)
    """
    h, w = causes.shape
    image = CAUSE_COLOURS[causes]
    panel = np.full((h, 220, 3), 255, np.uint8)
    scale = max(0.4, min(0.6, h / 900))
    for code, name in enumerate(CAUSE_NAMES):
        top = int(8 + code * (h - 16) / len(CAUSE_NAMES))
        size = max(6, min(18, int((h - 16) / len(CAUSE_NAMES)) - 4))
        cv2.rectangle(panel, (10, top), (10 + size, top + size), CAUSE_COLOURS[code].tolist(), -1)
        label = name.replace("_", " ")
        if counts is not None:
            label += f" {counts[name]:,}"
        cv2.putText(panel, label, (16 + size, top + size - 2), cv2.FONT_HERSHEY_SIMPLEX, scale,
                    (0, 0, 0), 1, cv2.LINE_AA)
    return np.hstack([image, panel])


def write_png(path: str | Path, rgb_or_grey: np.ndarray) -> None:
    """Write an RGB (h, w, 3) or grey (h, w) uint8 image as PNG."""
    image = rgb_or_grey if rgb_or_grey.ndim == 2 else cv2.cvtColor(rgb_or_grey, cv2.COLOR_RGB2BGR)
    if not cv2.imwrite(str(path), image):
        raise OSError(f"could not write {path}")


def write_json(path: str | Path, data: dict) -> None:
    Path(path).write_text(jsontext.dumps(data) + "\n")


VIEWPOINT_COLUMNS = ("id", "k", "cause", "px_mm", "py_mm", "pz_mm", "vx", "vy", "vz",
                     "ux", "uy", "uz", "standoff_mm", "shots", "table_deg")


def write_viewpoints(path: str | Path, viewpoints, setups=None) -> None:
    """Write viewpoints as CSV: id, k, cause, position (mm), direction, up, standoff, shots,
    the table angle (deg) and, given ``setups`` (one number per view), the setup of each.
    The pose is report.json's (:func:`~core.model.viewpoint.as_reported`), to the digit."""
    place, unit = REPORTED_DECIMALS
    rows = [",".join(VIEWPOINT_COLUMNS + (() if setups is None else ("setup",)))]
    for n, v in enumerate(viewpoints):
        shown = as_reported(v)
        numbers = np.concatenate([np.round(shown.position, place), np.round(shown.direction, unit),
                                  np.round(shown.up, unit)]) + 0.0  # (no -0)
        rows.append(",".join([str(v.id), str(v.k), v.cause, *(f"{x:.10g}" for x in numbers),
                              f"{v.standoff_mm:g}", str(v.shots), f"{v.table_deg:g}",
                              *(() if setups is None else (str(setups[n]),))]))
    Path(path).write_text("\n".join(rows) + "\n")


TABLE1_COLUMNS = ("k", "sigma_mm", "measured_sigma_mm", "truth_rms_mm", "time_s", "points", "Q",
                  "u", "hole_area_mm2", "v_mm", "change_rms_mm", "viewpoints",
                  "new_viewpoints", "coverage", "unreachable_share", "require_reach", "setup",
                  "cycle_time_s")


def write_table1(path: str | Path, records) -> None:
    """The paper's Table 1 (k, σ, time, points, Q) with u_k, v_k, the viewpoints and the
    cycle time of V_k (``cycle_time_s``, where known), as CSV; ``records`` are the loop's
    IterationRecord or report.json's iteration dicts."""
    rows = [",".join(TABLE1_COLUMNS)]
    for r in records:
        row = {"cycle_time_s": None, **(r if isinstance(r, dict) else r.as_dict())}
        rows.append(",".join(f"{row[c]:.6g}" if isinstance(row[c], float) else
                             str(row[c]).lower() if isinstance(row[c], bool) else
                             "" if row[c] is None else str(row[c])  # no truth known
                             for c in TABLE1_COLUMNS))
    Path(path).write_text("\n".join(rows) + "\n")


def viewpoint_record(v, reach=None) -> dict:
    """A viewpoint as report.json lists it, with the arm's reach of it (core.robot): its
    numbers are those of :func:`~core.model.viewpoint.as_reported`, the very pose whose reach the
    planner asked, so a re-check from them gets the same answer."""
    place, unit = REPORTED_DECIMALS
    shown = as_reported(v)
    out = {"id": v.id, "k": v.k, "position_mm": np.round(shown.position, place).tolist(),
           "direction": np.round(shown.direction, unit).tolist(),
           "up": np.round(shown.up, unit).tolist(),
           "standoff_mm": round(float(v.standoff_mm), 4), "shots": v.shots, "cause": v.cause,
           "table_deg": float(v.table_deg),
           "reachable": None, "joints_deg": None, "reach_reason": "not checked"}
    if reach is not None:
        out.update(reach.as_dict())
    return out


def viewpoint_from_record(record: dict) -> Viewpoint:
    """The viewpoint a report.json record (:func:`viewpoint_record`) describes, as a re-check
    reads it: bit for bit the pose whose reach the planner asked
    (:func:`~core.model.viewpoint.as_reported`), with its id, k, cause, shots and table angle."""
    return Viewpoint(record["position_mm"], record["direction"], record["up"],
                     standoff_mm=record["standoff_mm"], shots=record["shots"], id=record["id"],
                     k=record["k"], cause=record["cause"], table_deg=record.get("table_deg", 0.0))


def scan_summary(scan: Scan) -> dict:
    """The scan.json block: pixels per cause, points, σ, time, and the truth beside them."""
    truth, verdict = scan.true_causes, scan.causes
    lost = (truth != 0) & (truth != 1)
    return {
        "pixels": scan.counts(),
        "pixels_truth": scan.counts(truth=True),
        "cause_agreement": round(float((truth == verdict).mean()), 4),
        "lost_agreement": round(float((verdict[lost] != 0).mean()), 4) if lost.any() else None,
        "points": int(len(scan.points)),
        "sigma_mm": round(float(np.median(scan.sigma_mm)), 5) if len(scan.points) else None,
        "sigma_p90_mm": round(float(np.percentile(scan.sigma_mm, 90)), 5)
        if len(scan.points) else None,
        "time_s": round(scan.time_s, 3),
        "view": {"position_mm": np.round(scan.viewpoint.position, 4).tolist(),
                 "direction": np.round(scan.viewpoint.direction, 6).tolist(),
                 "up": np.round(scan.viewpoint.up, 6).tolist(),
                 "standoff_mm": scan.viewpoint.standoff_mm, "shots": scan.viewpoint.shots},
    }


STAGING: set[Path] = set()  # the staging folders of runs under way (a SIGTERM removes them)


@contextlib.contextmanager
def staged(out: str | Path, last: str):
    """A hidden staging folder beside ``out`` to write a run's files into; on leaving, they
    are moved into ``out`` one rename each, ``last`` (the run's summary, e.g. report.json)
    after the others and its old copy removed first. So a run killed at any point leaves
    ``out`` either as it was or without ``last``: never half-written files that look like a
    finished run. On an error the staging folder is removed and ``out`` is left as it was.

    >>> import tempfile, pathlib
    >>> out = pathlib.Path(tempfile.mkdtemp()) / "run"
    >>> with staged(out, last="report.json") as folder:
    ...     _ = (folder / "table.csv").write_text("k,Q")
    ...     _ = (folder / "report.json").write_text("{}")
    >>> sorted(p.name for p in out.iterdir())
    ['report.json', 'table.csv']
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    # named in STAGING before it exists, so that a SIGTERM at any moment finds it (a random
    # name of 128 bits, which no other run's folder has)
    folder = out / f".partial-{uuid.uuid4().hex}"
    STAGING.add(folder)
    folder.mkdir(mode=0o700)
    try:
        yield folder
        names = sorted(p.name for p in folder.iterdir() if p.name != last)
        (out / last).unlink(missing_ok=True)
        for name in names + ([last] if (folder / last).exists() else []):
            if (out / name).is_dir() and not (out / name).is_symlink():
                shutil.rmtree(out / name)
            os.replace(folder / name, out / name)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
        STAGING.discard(folder)


def write_scan(out_dir: str | Path, scan: Scan, extra: dict | None = None) -> dict:
    """Write scan.json, points.ply, causes.png and fringe.png into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = {**(extra or {}), **scan_summary(scan)}
    write_json(out / "scan.json", summary)
    write_points(out / "points.ply", scan.points, sigma_mm=scan.sigma_mm,
                 modulation_dn=scan.modulation_dn)
    write_png(out / "causes.png", cause_image(scan.causes, scan.counts()))
    if scan.fringe_image is not None:
        write_png(out / "fringe.png", scan.fringe_image)
    return summary


def deviation_colours(distance_mm, tolerance_mm: float, go_no_go: bool = False) -> np.ndarray:
    """(m, 3) uint8 RGB per deviation: a diverging scale over ±2 tolerances (matplotlib's
    RdBu_r, red proud, blue sunk), or Go/No-Go: green within ± tolerance, red above, blue
    below."""
    d = np.asarray(distance_mm, float)
    if go_no_go:
        colours = np.where((d > tolerance_mm)[:, None], [[214, 39, 40]],
                           np.where((d < -tolerance_mm)[:, None], [[31, 119, 180]],
                                    [[44, 160, 44]]))
        return colours.astype(np.uint8)
    from matplotlib import colormaps
    scaled = np.clip((d + 2 * tolerance_mm) / (4 * tolerance_mm), 0.0, 1.0)
    return (colormaps["RdBu_r"](scaled)[:, :3] * 255).astype(np.uint8)


DECISION_COLOURS = np.array([[214, 39, 40], [255, 170, 0], [44, 160, 44]], np.uint8)


def decision_colours(verdict) -> np.ndarray:
    """(m, 3) uint8 RGB per ISO 14253-1 verdict (m,) of :meth:`ErrorMap.decision`: green
    conforming (1), amber not proven (0), red non-conforming (−1).

    >>> decision_colours([1, 0, -1]).tolist()
    [[44, 160, 44], [255, 170, 0], [214, 39, 40]]
    """
    return DECISION_COLOURS[np.asarray(verdict, int) + 1]


def point_colours(emap, colours: str = "scale") -> np.ndarray:
    """(m, 3) uint8 RGB of the map's points in ``colours`` (``map.colours``): the scale,
    Go/No-Go against ± tolerance, or ISO 14253-1's decision (which needs the map's u)."""
    if colours == "decision":
        if emap.u_mm is None:
            raise ValueError("the decision colours need the map's uncertainty u")
        return decision_colours(emap.decision())
    return deviation_colours(emap.distance_mm, emap.tolerance_mm, colours == "go_no_go")


def render_error_map(path: str | Path, mesh, emap, worst: list[dict],
                     max_points: int = 400_000, colours: str = "scale") -> None:
    """The paper's Fig 16 as a PNG: M in grey where no data, the points coloured by their
    deviation with a colour bar in mm (or Go/No-Go against the tolerance, or ISO 14253-1's
    decision with U = k·u), and labels at the worst deviations (PyVista, off-screen)."""
    import pyvista as pv
    from vtkmodules.vtkCommonCore import vtkLogger

    # VTK warns on stderr that there is no X server before it renders off-screen without one;
    # that is expected here, so only its errors are let through
    vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_ERROR)
    tol = emap.tolerance_mm
    step = max(1, len(emap.points) // max_points)
    plotter = pv.Plotter(off_screen=True, window_size=(1400, 1000))
    faces = np.hstack([np.full((len(mesh.faces), 1), 3), mesh.faces]).ravel()
    plotter.add_mesh(pv.PolyData(np.asarray(mesh.vertices), faces), color="#c8c8c8")
    cloud = pv.PolyData(emap.points[::step])
    legends = {"go_no_go": [[f"within ±{tol:g} mm", "#2ca02c"], ["proud", "#d62728"],
                            ["sunk", "#1f77b4"]],
               "decision": [[f"conforming: |d| + {emap.coverage_factor:g}u ≤ {tol:g} mm",
                             "#2ca02c"], ["not proven", "#ffaa00"],
                            [f"non-conforming: |d| − {emap.coverage_factor:g}u > {tol:g} mm",
                             "#d62728"]]}
    if colours in legends:
        cloud["colour"] = point_colours(emap, colours)[::step]
        plotter.add_mesh(cloud, scalars="colour", rgb=True, point_size=3)
        plotter.add_legend(legends[colours], bcolor="white",
                           size=(0.2, 0.12) if colours == "go_no_go" else (0.36, 0.12))
    else:
        cloud["deviation (mm)"] = emap.distance_mm[::step]
        plotter.add_mesh(cloud, scalars="deviation (mm)", cmap="RdBu_r",
                         clim=(-2 * tol, 2 * tol), point_size=3,
                         scalar_bar_args={"title": "deviation (mm)", "n_labels": 5})
    if worst:
        plotter.add_point_labels(np.array([w["position_mm"] for w in worst]),
                                 [f"{w['deviation_mm']:+.3f} mm" for w in worst],
                                 font_size=14, point_size=8, point_color="black")
    plotter.view_isometric()
    plotter.screenshot(str(path))
    plotter.close()


def write_error_map(out_dir: str | Path, mesh, emap, worst: list[dict],
                    colours: str = "scale") -> None:
    """Write error_map.ply (points coloured as ``colours`` says, with ``distance_mm`` and,
    where the map has its uncertainty, ``u_mm`` and ISO 14253-1's ``decision``: 1
    conforming, 0 not proven, −1 non-conforming), error_map.csv (x, y, z, d[, u, decision])
    and error_map.png into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    extra = {} if emap.u_mm is None else {"u_mm": emap.u_mm, "decision": emap.decision()}
    write_points(out / "error_map.ply", emap.points, colors=point_colours(emap, colours),
                 distance_mm=emap.distance_mm, **extra)
    header = "x_mm,y_mm,z_mm,d_mm" + ("" if emap.u_mm is None else ",u_mm,decision")
    columns = [emap.points, emap.distance_mm, *extra.values()]
    np.savetxt(out / "error_map.csv", np.column_stack(columns),
               fmt=["%.4f"] * (4 + (emap.u_mm is not None)) + ["%d"] * (emap.u_mm is not None),
               delimiter=",", header=header, comments="")
    render_error_map(out / "error_map.png", mesh, emap, worst, colours=colours)
