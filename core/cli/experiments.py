"""The paper's own experiments, like for like, on its flat two-tone plate (section 3).

- ``fig9``: the deviation of the measured points against the image column, in a low- and a
  high-contrast region, one shot each from straight above at the standoff (Fig 9 a, b).
- ``fig10``: the low-contrast region again, one shot against the mean of M shots, at the
  standoff and closer (Fig 10 a, b; "compare Fig. 10(a) to Fig. 9(a)").
- ``table1``: the feedback run on the plate to the 0.025 set point, at most ten rows (V0's
  scan and nine feedback iterations), beside the paper's ten (Table 1, Fig 11), with the
  measured σ beside the model's; run once with each v_k of Q (``loop.v_definition``: the
  noise-aware change, and the paper's change of the fused cloud, noise and all).

Each gives a table (the CSV), a summary and a figure (:func:`experiment_png`). The deviation of a
point is its signed distance to M less the world's true deviation at its foot: the error of
the measurement, as the paper's flat-plate test reads it. The regions are the sample world's
paint regions (the experiment's set-up, not the planner's knowledge).
"""

from __future__ import annotations

import dataclasses
import io
import math
import time

import numpy as np
import trimesh

from core import settings as registry
from core.errors import InputError
from core.settings import Settings

EXPERIMENTS = {"fig9": "Fig 9: deviation against image column, low and high contrast",
               "fig10": "Fig 10: one shot against the mean of M shots, at the standoff and "
                        "closer",
               "table1": "Table 1: the flat-plate feedback run beside the paper's ten rows, "
                         "with the noise-aware v_k and with the paper's"}
PLATE = "two_tone_plate"
BAND_ROWS = 2  # image rows each side of the centre row whose points the column plots show
# the paper's Table 1: k, σ (mm), time (s), points, Q
PAPER_TABLE1 = ((1, 0.1934, 41.2, 243185, 0.1718), (2, 0.1387, 72.0, 363348, 0.1021),
                (3, 0.1113, 101.0, 356734, 0.0602), (4, 0.1011, 130.4, 365343, 0.0450),
                (5, 0.0975, 159.4, 375239, 0.0378), (6, 0.0951, 178.6, 364347, 0.0329),
                (7, 0.0944, 207.9, 353283, 0.0280), (8, 0.0931, 238.1, 345342, 0.0265),
                (9, 0.0928, 267.7, 364812, 0.0253), (10, 0.0921, 295.3, 345453, 0.0249))


@dataclasses.dataclass(frozen=True)
class Experiment:
    """One experiment's result.

    Attributes
    ----------
    name : str
        A key of :data:`EXPERIMENTS`.
    table : dict of str -> (r,) array
        The CSV's columns (a row per point shown, or per iteration for ``table1``; NaN where
        a row has no value).
    summary : dict
        The headline figures (mm, s), per case.
    """

    name: str
    table: dict
    summary: dict


def _plate(values: dict):
    from core.model.samples import resolve_part
    from core.scanner import build_world_scene

    part, world = resolve_part(PLATE, chosen=Settings.of(values))
    scene = build_world_scene(part, world, registry.build("world", values),
                              registry.build("material", values))
    return part, world, scene


def region_centres(part, world) -> dict[str, np.ndarray]:
    """The centre of each paint region on the plate's top face (base frame, mm)."""
    mesh = part.placed()
    points, face = trimesh.sample.sample_surface(mesh, 20_000, seed=0)
    top = mesh.face_normals[face, 2] > 0.9
    local = trimesh.transform_points(points[top], np.linalg.inv(part.placement))
    index = world.region_index(local)
    return {name: points[top][index == i].mean(axis=0)
            for i, (name, _, _) in enumerate(world.regions) if (index == i).any()}


def _shoot(part, world, scene, target, values, seed, shots=1, standoff_mm=None) -> dict:
    """One measurement of the plate straight down at ``target``: its points' image row and
    column and their deviation, and the σ the sensor states for them."""
    from core.evaluation.error_map import error_map, error_vs_truth
    from core.model.sensor import build_sensor
    from core.scanner import measure
    from core.model.viewpoint import looking_at

    tc, sensor = registry.build("tc", values), registry.build("sensor", values)
    view = looking_at(target, [0.0, 0.0, -1.0], standoff_mm or tc.standoff_mm,
                      up=(0.0, 1.0, 0.0), shots=shots)
    scan = measure(scene, view, build_sensor(tc, sensor), rng=seed)
    emap = error_map(part.placed(), scan.points)
    local = trimesh.transform_points(emap.foot, np.linalg.inv(part.placement))
    width = tc.resolution_px[0]
    return {"row": scan.pixels // width, "column": scan.pixels % width,
            "deviation": error_vs_truth(emap, world, part.placement),
            "region": world.region_index(local), "sigma": scan.sigma_normal_mm,
            "height": tc.resolution_px[1], "standoff_mm": view.standoff_mm, "shots": shots}


def _case(name: str, shot: dict, region: int, table: dict) -> dict:
    """The points of the image band through the centre, in one case's region, appended to
    the columns of ``table``; the case's summary figures over all its region's points."""
    mine = shot["region"] == region
    band = mine & (np.abs(shot["row"] - shot["height"] // 2) <= BAND_ROWS)
    for key, values in (("case", np.full(int(band.sum()), name)), ("row", shot["row"][band]),
                        ("column", shot["column"][band]),
                        ("deviation_mm", np.round(shot["deviation"][band], 5))):
        table[key] = np.concatenate([table.get(key, np.zeros(0, values.dtype)), values])
    d = shot["deviation"][mine]
    return {"points": int(mine.sum()), "std_mm": round(float(d.std()), 5),
            "mean_mm": round(float(d.mean()), 5),
            "model_sigma_mm": round(float(np.sqrt(np.mean(shot["sigma"][mine] ** 2))), 5),
            "standoff_mm": round(float(shot["standoff_mm"]), 1), "shots": shot["shots"]}


def fig9(values: dict, seed: int = 0) -> Experiment:
    """Fig 9: one shot straight down at the standoff on each paint, the points' deviation
    against the image column (a band of rows through the image centre), and the spread."""
    part, world, scene = _plate(values)
    table, summary = {}, {}
    for i, (name, centre) in enumerate(region_centres(part, world).items()):
        index = [n for n, _, _ in world.regions].index(name)
        contrast = "low" if world.material_table()[index, 4] < 0.5 else "high"
        shot = _shoot(part, world, scene, centre, values, seed + i)
        summary[f"{contrast} contrast ({name})"] = _case(f"{contrast} contrast", shot, index,
                                                         table)
    return Experiment("fig9", table, summary)


def fig10(values: dict, seed: int = 0, shots: int = 8) -> Experiment:
    """Fig 10: the low-contrast paint, one shot against the mean of ``shots`` shots, at the
    standoff and at the closer distance g_k takes for inaccuracy (D1 + ¼(S − D1))."""
    if not (isinstance(shots, int) and 2 <= shots <= 256):
        raise InputError(f"fig10 compares one shot with the mean of 2-256 (got {shots!r})")
    part, world, scene = _plate(values)
    tc = registry.build("tc", values)
    near = tc.focus_limits_mm[0]
    closer = near + 0.25 * (tc.standoff_mm - near)
    albedo = world.material_table()[:, 4]
    dark = int(np.argmin(albedo))
    centre = region_centres(part, world)[world.regions[dark][0]]
    table, summary = {}, {}
    for k, (standoff, m) in enumerate([(tc.standoff_mm, 1), (tc.standoff_mm, shots),
                                       (closer, 1), (closer, shots)]):
        name = f"{'one shot' if m == 1 else f'mean of {m} shots'} at {standoff:.0f} mm"
        shot = _shoot(part, world, scene, centre, values, seed + k, shots=m,
                      standoff_mm=standoff)
        summary[name] = _case(name, shot, dark, table)
    return Experiment("fig10", table, summary)


# loop.v_definition -> the suffix of its run's Table 1 columns and its summary's name
RUNS = {"noise_aware": ("", "ours"), "paper": ("_paper_v", "ours, paper's v_k")}


def table1(values: dict, seed: int = 0, progress=None) -> Experiment:
    """Table 1: the feedback loop on the plate to the set point (at most ten rows: V0's scan
    and nine feedback iterations), each beside the paper's row of the same index (its k = 1
    is our V0's scan, k = 0), once with each v_k of Q = |w·u_k + j·v_k| (Eqn 2.18,
    ``loop.v_definition``, set here whatever ``values`` says).

    The noise-aware run's columns are named as the CSV always named them (``sigma_mm``,
    ``Q``, ...); the run with the paper's v_k (the fused cloud's change, noise and all) has
    the same columns with the suffix ``_paper_v``. σ and v_k are in mm, time in s.
    ``progress(record)`` is called after each iteration of either run.
    """
    from core.feedback.loop import FeedbackLoop
    from core.model.samples import resolve_part

    part, world = resolve_part(PLATE, chosen=Settings.of(values))
    paper = np.array(PAPER_TABLE1, float)
    table = {"paper_k": paper[:, 0], "paper_sigma_mm": paper[:, 1], "paper_time_s": paper[:, 2],
             "paper_points": paper[:, 3], "paper_Q": paper[:, 4]}
    summary = {}
    ours = {"k": "k", "sigma_mm": "sigma_mm", "measured_sigma_mm": "measured_sigma_mm",
            "truth_rms_mm": "truth_rms_mm", "time_s": "time_s", "points": "points", "Q": "q",
            "u": "u", "v_mm": "v_mm", "viewpoints": "viewpoints"}
    for definition, (suffix, name) in RUNS.items():  # two loops, one after the other
        loop = FeedbackLoop(part, world, Settings.of({**values, "loop.max_iter": 9,
                                                      "loop.v_definition": definition}),
                            seed=seed)
        start = time.perf_counter()
        while loop.stop is None:
            record = loop.step()
            if progress:
                progress(record)
        for column, field in ours.items():  # ten rows: ours where the loop ran, NaN after
            column_values = np.full(len(PAPER_TABLE1), np.nan)
            shown = loop.records[:len(PAPER_TABLE1)]
            column_values[:len(shown)] = [getattr(r, field) for r in shown]
            table[column + suffix] = np.round(column_values, 5)
        first, last = loop.records[0], loop.records[-1]
        summary[name] = {"v_definition": definition, "iterations": len(loop.records),
                         "stop": loop.stop["reason"], "viewpoints": last.viewpoints,
                         "sigma_mm": round(last.sigma_mm, 5),
                         "sigma_reduction": round(first.sigma_mm / last.sigma_mm, 3),
                         "measured_sigma_mm": round(last.measured_sigma_mm, 5),
                         "truth_rms_mm": round(last.truth_rms_mm, 5), "Q": round(last.q, 5),
                         "time_s": round(time.perf_counter() - start + loop._setup_s, 1)}
    summary["paper"] = {"iterations": 10, "sigma_mm": 0.0921,
                        "sigma_reduction": round(PAPER_TABLE1[0][1] / PAPER_TABLE1[-1][1], 3),
                        "Q": 0.0249, "time_s": 295.3}
    return Experiment("table1", table, summary)


def run(name: str, values: dict | None = None, seed: int = 0, shots: int = 8,
        progress=None) -> Experiment:
    """The experiment ``name`` (a key of :data:`EXPERIMENTS`) with settings ``values``."""
    values = dict(values or {})
    if name not in EXPERIMENTS:
        raise InputError(f"no experiment {name!r}: choose one of {', '.join(EXPERIMENTS)}")
    if name == "fig9":
        return fig9(values, seed)
    if name == "fig10":
        return fig10(values, seed, shots)
    return table1(values, seed, progress)


def csv_text(experiment: Experiment) -> str:
    """The experiment's table as CSV (NaN as an empty field).

    >>> csv_text(Experiment("x", {"k": np.array([0.0, np.nan]), "n": np.array([2007900.0, 1])},
    ...                         {}))
    'k,n\\n0,2007900\\n,1\\n'
    """
    cells = [np.char.mod("%.10g", v) if np.asarray(v).dtype.kind in "fiu"
             else np.asarray(v, str) for v in experiment.table.values()]
    line = np.where(cells[0] == "nan", "", cells[0])
    for column in cells[1:]:  # a handful of columns, each joined over all rows at once
        line = np.char.add(np.char.add(line, ","), np.where(column == "nan", "", column))
    return "\n".join([",".join(experiment.table), *line.tolist()]) + "\n"


def experiment_png(experiment: Experiment) -> bytes:
    """The experiment drawn as the paper draws it (matplotlib, PNG bytes)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = experiment.table
    if experiment.name == "table1":
        fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4))
        ran = np.isfinite(t["k"])
        k = t["k"][ran] + 1  # the paper counts V0's scan as k = 1
        left.plot(t["paper_k"], t["paper_sigma_mm"], "k-o", label="paper σ")
        left.plot(k, t["sigma_mm"][ran], "b-s", label="ours, noise-aware v_k: model σ")
        left.plot(k, t["measured_sigma_mm"][ran], "g-^", label="ours: measured σ")
        left.plot(k, t["truth_rms_mm"][ran], "r-v", label="ours: RMS vs truth")
        right.plot(t["paper_k"], t["paper_Q"], "k-o", label="paper Q")
        right.plot(k, t["Q"][ran], "b-s", label="ours Q (noise-aware v_k)")
        if "k_paper_v" in t:  # the run with the paper's v_k, beside
            again = np.isfinite(t["k_paper_v"])
            k_paper_v = t["k_paper_v"][again] + 1
            left.plot(k_paper_v, t["sigma_mm_paper_v"][again], "m--D",
                      label="ours, paper's v_k: model σ")
            left.plot(k_paper_v, t["truth_rms_mm_paper_v"][again], "r--v", mfc="none",
                      label="ours, paper's v_k: RMS vs truth")
            right.plot(k_paper_v, t["Q_paper_v"][again], "m--D", label="ours Q (paper's v_k)")
        left.set(xlabel="iteration (paper's k; ours k + 1)", ylabel="mm", title="σ (Fig 11)")
        right.axhline(0.025, color="grey", ls="--", label="set point 0.025")
        right.set(xlabel="iteration (paper's k; ours k + 1)", ylabel="Q", title="Q")
        for axis in (left, right):
            axis.legend(fontsize=8)
            axis.grid(alpha=0.3)
    else:
        cases = list(dict.fromkeys(t["case"]))
        rows = math.ceil(len(cases) / 2)
        fig, axes = plt.subplots(rows, 2, figsize=(11, 3.6 * rows), squeeze=False,
                                 sharey=True)
        for axis, case in zip(axes.ravel(), cases):
            mine = t["case"] == case
            axis.plot(t["column"][mine], t["deviation_mm"][mine], ".", ms=2)
            stats = next(v for n, v in experiment.summary.items() if n.startswith(case))
            axis.set(title=f"{case}: σ {stats['std_mm']:.3f} mm", xlabel="image column (px)",
                     ylabel="deviation (mm)")
            axis.grid(alpha=0.3)
        for axis in axes.ravel()[len(cases):]:
            axis.set_visible(False)
    fig.suptitle(EXPERIMENTS[experiment.name], fontsize=10)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    plt.close(fig)
    return buffer.getvalue()
