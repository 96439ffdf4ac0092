"""The inspection report: a plan's folder read back and written as one printable report.html.

:func:`inspection_html` reads what ``python -m core plan`` wrote into a folder (report.json,
table1.csv, viewpoints.csv, program.csv, error_map.png and, with ``cell.setups = 2``, the
setup-1/ and setup-2/ folders beside them) and lays it out as one self-contained HTML page:
the part and its placement, the settings, Table 1 and Fig 11, the views and the robot
program, the error map E with its histogram, ISO 14253-1's decision, the per-patch statistics
and the uncertainty budget, and the unmeasured surface by reason. The figures are inline
(SVG drawn with matplotlib, the map's PNG as base64); the page asks the network for nothing
and prints on A4.
"""

from __future__ import annotations

import base64
import csv
import dataclasses
import datetime
import json
import re
import subprocess
from pathlib import Path

import numpy as np

from core.errors import InputError
from core.cli.html_page import (RawHTML, escape, fig11_svg, fmt_number, fmt_share, fmt_vector,
                                histogram_svg, html_facts, html_figure, html_matrix, html_table,
                                trimmed_png)
from core import settings

REPORT_FILE = "report.html"
ROOT = Path(__file__).resolve().parents[2]
# ISO 14253-1's verdicts: report.json's key, the name shown, the colour of the map's decision
VERDICTS = (("conforming", "conformance proven", "#2ca02c"),
            ("not_proven", "undecided", "#ffaa00"),
            ("nonconforming", "non-conformance proven", "#d62728"))
# what each part of the uncertainty budget is (core.evaluation.uncertainty)
BUDGET = {"noise": "the fringe noise of the thinned point, along the normal",
          "disagreement": "the overlapping scans' disagreement beyond their noise",
          "calibration": "the calibration's residual along the normal",
          "pose": "the robot's pose errors the scans' joint alignment leaves"}


@dataclasses.dataclass(frozen=True)
class PlanFolder:
    """A plan's folder as read back.

    Attributes
    ----------
    folder : Path
        Where it is.
    report : dict
        report.json.
    table1, viewpoints, program : list of dict
        The rows of table1.csv, viewpoints.csv and program.csv, each a dict of str by column
        ([] for a file the folder does not hold).
    map_png : bytes or None
        error_map.png.
    setups : list of PlanFolder
        The setup-N/ folders of a plan in two setups, each a plan folder of its own ([] for
        one setup).
    """

    folder: Path
    report: dict
    table1: list
    viewpoints: list
    program: list
    map_png: bytes | None
    setups: list


def read_plan(folder: str | Path) -> PlanFolder:
    """The plan ``python -m core plan`` wrote into ``folder``.

    Raises
    ------
    InputError
        ``folder`` is not a folder, holds no report.json, or one that is not JSON.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder} is not a folder: give the folder `python -m core plan "
                         "PART --out DIR` wrote (DIR)")
    path = folder / "report.json"
    if not path.is_file():
        raise InputError(f"{folder} holds no report.json, so it is not a plan's folder: plan "
                         f"into it first (`python -m core plan PART --out {folder}`), or give "
                         "the folder that holds report.json")
    try:
        report = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        raise InputError(f"{path} is not JSON ({exc}): plan again into {folder}") from None
    if not isinstance(report, dict) or "part" not in report or "error_map" not in report:
        raise InputError(f"{path} is not a plan's report (no part or error_map in it): plan "
                         f"again into {folder}")
    png = folder / "error_map.png"
    setups = [read_plan(sub) for sub in sorted(folder.glob("setup-*"))
              if (sub / "report.json").is_file()]
    return PlanFolder(folder, report, _rows(folder / "table1.csv"),
                      _rows(folder / "viewpoints.csv"), _rows(folder / "program.csv"),
                      png.read_bytes() if png.is_file() else None, setups)


def _rows(path: Path) -> list:
    """The rows of a CSV file as dicts of str by column ([] if there is no such file)."""
    if not path.is_file():
        return []
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def software_version() -> str:
    """This checkout's version: ``git describe`` (``-dirty`` with uncommitted changes), or,
    outside git, the fingerprint of the code and the libraries that plans are named by
    (:func:`core.runtime.kept_files.fingerprint`)."""
    if (ROOT / ".git").exists():
        try:
            done = subprocess.run(["git", "-C", str(ROOT), "describe", "--always", "--dirty",
                                   "--tags"], capture_output=True, text=True, timeout=10)
            if done.returncode == 0 and done.stdout.strip():
                return f"git {done.stdout.strip()}"
        except (OSError, subprocess.SubprocessError):
            pass  # no git installed: the fingerprint below
    from core.runtime.kept_files import fingerprint

    return f"code fingerprint {fingerprint()[:10]} (not a git checkout)"


# ---------------------------------------------------------------------------------------------
# the sections


def _stopped(report: dict, short: bool = False) -> str:
    """Why and when the loop stopped: report.json's ``stop``, or each setup's (``short``:
    one reason and the setups' k where they share it)."""
    stop = report.get("stop")
    setups = report.get("setups") or []
    if len(setups) > 1:
        reasons = {str(s.get("stop", {}).get("reason")) for s in setups}
        if short and len(reasons) == 1:
            return (f"{reasons.pop().replace('_', ' ')} at k = "
                    + ", ".join(str(s["stop"].get("k")) for s in setups))
        return ", ".join(f"setup {s['setup']}: {_stopped(s)}" for s in setups)
    if isinstance(stop, dict):
        return f"{stop.get('reason', '?').replace('_', ' ')} at k = {stop.get('k', '?')}"
    return str(stop)


def _decision_bar(decision: dict) -> str:
    spans = "".join(f'<span style="width:{100 * decision.get(key, 0):.3f}%;background:{colour}"'
                    f' title="{name}"></span>' for key, name, colour in VERDICTS)
    return f'<div class="bar">{spans}</div>'


def _summary(plan: PlanFolder) -> str:
    r = plan.report
    e, tol = r["error_map"], _tolerance(r)
    decision = e.get("decision")
    views = r.get("viewpoints", [])
    held = sum(bool(v.get("reachable")) for v in views)
    cards = [("points in the map", fmt_number(e.get("points"), 0)),
             ("coverage of M", fmt_share(r.get("coverage"), 2)),
             ("RMS deviation", f"{fmt_number(e.get('rms_mm'))} mm"),
             (f"within ±{tol:g} mm", fmt_share(e.get("within_tolerance"), 1)),
             ("views (the arm holds)", f"{len(views)} ({held})"),
             ("loop stopped", _stopped(r, short=True))]
    if e.get("uncertainty", {}).get("rms_u_mm") is not None:
        cards.append(("RMS u", f"{fmt_number(e['uncertainty']['rms_u_mm'])} mm"))
    if e.get("rms_vs_truth_mm") is not None:
        cards.append(("RMS against the simulated truth", f"{fmt_number(e['rms_vs_truth_mm'])} mm"))
    cycle = _cycle_time(r)
    if cycle is not None:
        cards.append(("cycle time", f"{fmt_number(cycle, 1)} s"))
    if "unmeasured" in r:
        cards.append(("unmeasured", f"{fmt_number(r['unmeasured']['area_mm2'], 0)} mm²"))
    out = ['<div class="cards">'] + [f'<div class="card"><div class="value">{escape(v)}</div>'
                                     f'<div class="label">{escape(k)}</div></div>'
                                     for k, v in cards] + ["</div>"]
    if decision:
        out.append(f"<p>ISO 14253-1 at ±{tol:g} mm with U = {_coverage_factor(decision)}u, of "
                   "the points: " + ", ".join(f"{name} for <b>{fmt_share(decision[key], 1)}</b>"
                                              for key, name, _ in VERDICTS)
                   + ".</p>" + _decision_bar(decision))
    return "\n".join(out)


def _tolerance(report: dict) -> float:
    """The error map's ± tolerance (mm): its own, else the plan's ``map.tolerance_mm``."""
    if report["error_map"].get("tolerance_mm") is not None:
        return float(report["error_map"]["tolerance_mm"])

    return float(report.get("settings", {}).get(
        "map.tolerance_mm", settings.declarations()["map.tolerance_mm"].default))


def _coverage_factor(decision: dict) -> str:
    found = re.search(r"U = ([0-9.]+)u", decision.get("rule", ""))
    return found.group(1) if found else "k·"


def _cycle_time(report: dict):
    """The program's cycle time (s) where the report has one (``cycle_time_s``, at its top or
    in its ``program`` block), else None."""
    value = report.get("cycle_time_s", report.get("program", {}).get("cycle_time_s"))
    return value if isinstance(value, (int, float)) else None


def _part_section(plan: PlanFolder) -> str:
    r = plan.report
    part = r["part"]
    repaired = ", ".join(f"{k.replace('_', ' ')} {fmt_number(v, 0)}"
                         for k, v in part.get("repair", {}).items() if v and k != "bodies")
    out = [html_facts([
        ("name", part["name"]), ("source", part.get("source")), ("unit on load", part.get("unit")),
        ("triangles", fmt_number(part["triangles"], 0)),
        ("area", f"{fmt_number(part['area_mm2'], 0)} mm²"),
        ("bounding box", " × ".join(fmt_number(v, 1) for v in part["bbox_mm"]) + " mm"),
        ("closed (watertight)", fmt_number(part.get("watertight"))),
        ("repaired on load", repaired or "nothing"),
        ("notes", "; ".join(part.get("notes", [])) or None)], ident="part")]
    setups = r.get("setups") or []
    if len(setups) > 1:
        out.append(f"<p>The part is measured in {len(setups)} setups: turned over on the table "
                   "between them. Each setup's placement (part frame → robot base frame, "
                   "mm):</p>")
        rows = []
        for s in setups:
            reg = s.get("registration")
            truth = (reg or {}).get("against_truth")
            found = (None if reg is None else
                     f"{reg.get('method', '')}: shift {fmt_vector(reg.get('shift_mm', []), 3)} mm, "
                     f"turn {fmt_number(reg.get('turn_deg'), 3)}°, residual "
                     f"{fmt_number(reg.get('rmse_mm'))} mm" + ("" if not truth else
                                                         f"; {fmt_number(truth['rms_mm'])} mm RMS "
                                                         "from the simulated truth"))
            rows.append([s["setup"], f"pose {s.get('pose')}: {s.get('how', '')}",
                         html_matrix(s["placement_mm"]), found or "the cell's own frame"])
        out.append(html_table(["setup", "resting pose", "placement (mm)", "registered by"], rows,
                          "setups"))
    else:
        place = part.get("placement", {})
        out.append(html_facts([
            ("how placed", place.get("how")),
            ("resting pose", None if "pose" not in place else
             f"{place['pose']} (probability {fmt_number(place.get('pose_probability'), 3)})"),
            ("turn on the table", None if "turn_deg" not in place else
             f"{fmt_number(place['turn_deg'], 1)}°"),
            ("offset", None if "offset_mm" not in place else
             f"{fmt_vector(place['offset_mm'], 1)} mm"),
            ("work point", None if "work_point_mm" not in place else
             f"{fmt_vector(place['work_point_mm'], 1)} mm"),
            ("table top", None if place.get("table_z_mm") is None else
             f"z = {fmt_number(place['table_z_mm'], 1)} mm"),
            ("turntable", None if not place.get("turntable") else str(place["turntable"])),
            ("placement (part → base, mm)", html_matrix(part["placement_mm"]))], ident="placement"))
    return "\n".join(out)


def _cell_section(plan: PlanFolder) -> str:
    r = plan.report
    robot, calibration = r.get("robot", {}), r.get("calibration", {})
    return ('<div class="whole"><h3>The robot cell</h3>' + html_facts([
        ("arm", robot.get("model")),
        ("tool (flange → camera, mm)", None if "tool_transform_mm" not in robot else
         html_matrix(robot["tool_transform_mm"])),
        ("views the arm holds", fmt_share(robot.get("reachable_fraction"), 1)),
        ("sensor calibration", calibration.get("source")
         if calibration.get("source") != "default"
         else f"default ({calibration.get('model', 'nominal')})"),
        ("what was studied", r.get("study")),
        ("seed of the simulated noise", r.get("seed"))]) + "</div>")


def _settings_section(plan: PlanFolder) -> str:
    chosen = plan.report.get("settings", {})
    if not chosen:
        return "<p>Every setting at its default (the appendix lists them).</p>"

    declared = settings.declarations()
    rows = [[name, value, declared[name].unit if name in declared else "",
             declared[name].meaning if name in declared else "(not a setting of this version)"]
            for name, value in chosen.items()]
    return ("<p>The settings this plan was given (report.json's <code>settings</code>); every "
            "other one at its default, as the appendix lists them.</p>"
            + html_table(["setting", "value", "unit", "meaning"], rows, "settings"))


def _all_settings(plan: PlanFolder) -> str:

    chosen = plan.report.get("settings", {})
    rows = [[RawHTML(f"<b>{escape(name)}</b>") if name in chosen else name,
             chosen.get(name, settings.format_value(d.default)), d.unit, d.meaning]
            for name, d in settings.declarations().items()]
    return ("<p>Every setting by its dotted name (the same in <code>--set</code>, config files, "
            "the app and sweeps), in bold those this plan was given; the others at the "
            "defaults of the software that wrote this report.</p>"
            + html_table(["setting", "value", "unit", "meaning"], rows, "all-settings", "small"))


TABLE1 = (("setup", "setup", 0), ("k", "k", 0), ("sigma_mm", "σ model (mm)", None),
          ("measured_sigma_mm", "σ measured (mm)", None),
          ("truth_rms_mm", "RMS vs truth (mm)", None), ("time_s", "time (s)", None),
          ("points", "points", 0), ("Q", "Q", None), ("u", "u_k", None),
          ("hole_area_mm2", "hole area (mm²)", None), ("v_mm", "v_k (mm)", None),
          ("change_rms_mm", "RMS change (mm)", None), ("viewpoints", "views", 0),
          ("new_viewpoints", "new", 0), ("coverage", "coverage", None),
          ("cycle_time_s", "cycle time of V_k (s)", None))


def _loop_section(plan: PlanFolder) -> str:

    rows = plan.table1
    if not rows:
        return "<p>This folder holds no table1.csv.</p>"
    columns = [c for c in TABLE1 if c[0] in rows[0]
               and (c[0] != "setup" or len({row[c[0]] for row in rows}) > 1)
               and any(row[c[0]] != "" for row in rows)]
    # the CSV's own figures (six significant digits), integers thousands-separated
    cells = [[fmt_number(row[name], 0) if digits == 0 else (row[name] or "—")
              for name, _, digits in columns] for row in rows]
    values = plan.report.get("settings", {})
    q_tol = float(values.get("loop.q_tol", settings.declarations()["loop.q_tol"].default))
    reach = ("" if all(row.get("require_reach", "true") == "true" for row in rows) else
             " A sensor-only study: views the arm cannot hold were measured too.")
    return (f"<p>Each iteration k of the loop (Eqn 2.17): Γ measures the views V, Λ judges "
            f"the fused cloud Pc (u_k the share of M still a hole, v_k the change of Pc since "
            f"k − 1, Q = |w·u_k + j·v_k|), and g_k adds views until Q falls below the set "
            f"point {q_tol:g} (loop.q_tol). k = 0 is V0's scan, planned by f0. σ is one "
            f"point's noise (mm): the model's, the measured spread and, for a sample part, "
            f"the RMS against its simulated truth. Times in s.{reach}</p>"
            + html_table([label for _, label, _ in columns], cells, "table1", "small")
            + html_figure(fig11_svg(rows, q_tol),
                      "Fig 11: σ, the cost Q (logarithmic above a tenth of its set point, "
                      "linear below) and its parts "
                      "u_k and v_k against the iteration k."))


def _views_section(plan: PlanFolder) -> str:
    records = {(str(v.get("setup", "1")), str(v["id"])): v
               for v in plan.report.get("viewpoints", [])}
    rows, two = [], any("setup" in row for row in plan.viewpoints)
    for row in plan.viewpoints:
        reach = records.get((row.get("setup", "1"), row["id"]), {})
        joints = reach.get("joints_deg")
        rows.append(([row["setup"]] if two else []) + [
            row["id"], row["k"], row["cause"],
            fmt_vector([row["px_mm"], row["py_mm"], row["pz_mm"]], 1),
            fmt_vector([row["vx"], row["vy"], row["vz"]], 3), fmt_number(row["standoff_mm"], 0),
            row["shots"], fmt_number(row.get("table_deg", 0), 1),
            reach.get("reach_reason", "—"), "—" if joints is None else fmt_vector(joints, 1)])
    head = (["setup"] if two else []) + ["id", "k", "cause", "position (mm)", "direction",
                                         "standoff (mm)", "shots", "table (°)", "reach",
                                         "joints 1-6 (°)"]
    views = (html_table(head, rows, "viewpoints", "small") if rows else
             "<p>This folder holds no viewpoints.csv.</p>")
    out = ["<p>Every viewpoint Ψ = (p, v) of V, in the robot's base frame: the camera's "
           "optical centre p (mm), the viewing vector v, the standoff along it (mm) and the "
           "shots averaged; <i>cause</i> is what called for it (f0's initial views, or the "
           "defect g_k answered); <i>reach</i> is whether the arm holds it (ok, or why not), "
           "with the joints the program drives to.</p>", views,
           "<h3>The robot program</h3>", _program_table(plan)]
    return "\n".join(out)


def _program_table(plan: PlanFolder) -> str:
    """The program summary: a column per setup (report.json's ``program`` of each)."""
    setups = plan.report.get("setups") or []
    if plan.setups:  # each setup's own folder
        blocks = [(p.report.get("program", {}), p.program) for p in plan.setups]
        heads = [f"setup {p.folder.name.split('-')[-1]}" for p in plan.setups]
    elif len(setups) > 1:  # the setups' folders are not beside it: report.json's word alone
        blocks = [(s.get("program", {}), []) for s in setups]
        heads = [f"setup {s['setup']}" for s in setups]
    else:
        blocks, heads = [(plan.report.get("program", {}), plan.program)], ["program"]

    def row(label, get):
        return [label] + [get(block, targets) for block, targets in blocks]

    rows = [row("targets", lambda b, t: fmt_number(len(t), 0) if t else "—"),
            row("moves free", lambda b, t: fmt_number(b.get("moves_free"), 0)),
            row("moves with via points", lambda b, t: fmt_number(b.get("moves_via"), 0)),
            row("of which paths planned", lambda b, t: fmt_number(b.get("moves_planned"), 0)),
            row("moves colliding", lambda b, t: fmt_number(b.get("moves_colliding"), 0)),
            row("joint travel (°)", lambda b, t: fmt_number(b.get("joint_travel_deg"), 1))]
    if any(isinstance(b.get("cycle_time_s"), (int, float)) for b, _ in blocks):
        rows.append(row("cycle time (s)", lambda b, t: fmt_number(b.get("cycle_time_s"), 1)))
        for part, label in (("moves_s", "of which moving (s)"), ("turns_s", "turning (s)"),
                            ("settle_s", "settling (s)"), ("exposure_s", "exposing (s)")):
            if any(part in b for b, _ in blocks):
                rows.append(row(label, lambda b, t, part=part: fmt_number(b.get(part), 1)))
    rows.append(row("time to make it (s)", lambda b, t: fmt_number(b.get("time_s"), 2)))
    total = plan.report.get("cycle_time_s")
    note = ("" if not (len(blocks) > 1 and isinstance(total, (int, float))) else
            f"<p>Cycle time of the whole part: <b>{fmt_number(total, 1)} s</b>.</p>")
    return (html_table([""] + heads, rows, "program")
            + "<p>The reachable views as joint targets in tour order (program.csv). A move "
              "is free when the straight joint path is clear of the part and the table; "
              "otherwise via points back the sensor off, or a path is planned around the "
              "part; a colliding move is one none of these clears, reported, never hidden. "
              "Joint travel: the largest joint change summed over the moves.</p>" + note)


def _map_section(plan: PlanFolder, level: str = "h3") -> str:
    """The error map of one plan folder: its image, statistics, histogram, ISO 14253-1's
    decision, worst deviations, per-patch statistics, uncertainty budget and registration
    (each where report.json has it)."""
    e, tol = plan.report["error_map"], _tolerance(plan.report)
    tag = plan.folder.name if plan.folder.name.startswith("setup-") else "map"
    out = []
    if plan.map_png is not None:
        image = base64.b64encode(trimmed_png(plan.map_png)).decode()
        out.append(html_figure(
            f'<img class="map" alt="error map" src="data:image/png;base64,{image}">',
            "The error map E (error_map.png): M in grey where there are no points; the points "
            "coloured as the image's colour bar or legend says (map.colours: by the deviation "
            f"over ±{2 * tol:g} mm, red proud of M and blue sunk; Go/No-Go at ±{tol:g} mm; "
            "or ISO 14253-1's decision); labels at the worst deviations (mm)."))
    out.append(html_facts([
        ("points", fmt_number(e.get("points"), 0)),
        ("frame", e.get("frame", "the robot's base frame (mm)")),
        ("points per setup", None if "points_per_setup" not in e else
         ", ".join(fmt_number(n, 0) for n in e["points_per_setup"])),
        ("mean ± std",
         f"{fmt_number(e.get('mean_mm'), 4, True)} ± {fmt_number(e.get('std_mm'))} mm"),
        ("RMS", f"{fmt_number(e.get('rms_mm'))} mm"),
        ("min, 5 %, median, 95 %, max", ", ".join(
            fmt_number(e.get(k), 4, True) for k in ("min_mm", "p5_mm", "median_mm", "p95_mm",
                                              "max_mm")) + " mm"),
        (f"within ±{tol:g} mm", fmt_share(e.get("within_tolerance"))),
        ("outliers dropped", None if "outliers" not in e else fmt_number(e["outliers"], 0)),
        ("RMS against the simulated truth", None if e.get("rms_vs_truth_mm") is None else
         f"{fmt_number(e['rms_vs_truth_mm'])} mm")], ident=f"{tag}-statistics"))
    if "histogram" in e:
        out.append(html_figure(histogram_svg(e["histogram"], tol, f"{tag}-histogram"),
                           f"The deviations' histogram over ±{3 * tol:g} mm (three tolerances; "
                           "the end bins hold every point beyond), coloured as the map's "
                           f"scale; dashed: ±{tol:g} mm."))
    if e.get("decision"):
        out.append(f'<div class="whole"><{level}>ISO 14253-1\'s decision at ±{tol:g} mm'
                   f"</{level}>{_decision_table(e, tag)}</div>")
    if e.get("worst"):
        out.append(f'<div class="whole"><{level}>The worst deviations</{level}>' + html_table(
            ["deviation (mm)", "x, y, z (mm)"],
            [[fmt_number(w["deviation_mm"], 4, True), fmt_vector(w["position_mm"], 1)]
             for w in e["worst"]], f"{tag}-worst") + "</div>")
    if e.get("regions"):
        out.append(f"<{level}>Per patch</{level}><p>M's normal patches (the planner's patches, "
                   "by their normals): their points, mean and RMS deviation (mm), and "
                   "ISO 14253-1's shares. A patch is proven in tolerance only where every "
                   "point conforms, proven out where some point is proven not to.</p>"
                   + _regions_table(e["regions"], tag))
    if e.get("uncertainty"):
        out.append(f'<div class="whole"><{level}>The uncertainty budget</{level}>'
                   f'{_budget(e["uncertainty"], tag)}</div>')
    reg = e.get("registration")
    if reg:
        out.append(f'<div class="whole"><{level}>Registration of Pc onto M</{level}>' + html_facts([
            ("method", reg.get("method")), ("fitness", fmt_number(reg.get("fitness"), 3)),
            ("residual",
             None if reg.get("rmse_mm") is None else f"{fmt_number(reg['rmse_mm'])} mm"),
            ("transform applied (mm)", html_matrix(reg.get("transform_mm", np.eye(4)), 4))])
            + "</div>")
    return "\n".join(out)


def _decision_table(e: dict, tag: str) -> str:
    decision, tol, points = e["decision"], e["tolerance_mm"], e["points"]
    k = _coverage_factor(decision)
    rules = {"conforming": f"|d| + {k}u ≤ {tol:g} mm",
             "not_proven": f"neither: U = {k}u straddles ±{tol:g} mm",
             "nonconforming": f"|d| − {k}u > {tol:g} mm"}
    rows = [[RawHTML(f'<span class="swatch" style="background:{colour}"></span>{escape(name)}'),
             rules[key],
             RawHTML(f'<span data-share="{decision[key]}">{fmt_share(decision[key])}</span>'),
             f"≈ {fmt_number(round(decision[key] * points), 0)}"] for key, name, colour in VERDICTS]
    rms_u = e.get("uncertainty", {}).get("rms_u_mm")
    typical = ("" if rms_u is None else
               f" With the map's RMS u of {fmt_number(rms_u)} mm, U is about "
               f"{fmt_number(float(k) * rms_u if k != 'k·' else None)} mm.")
    return (f"<p>Each point's deviation d against the tolerance ±{tol:g} mm with its expanded "
            f"uncertainty U = {k}u (u: the point's standard uncertainty, below; {k} gives about "
            f"95 %).{typical}</p>"
            + html_table(["verdict", "rule", "share of the points", "points"], rows,
                     f"{tag}-decision") + _decision_bar(decision))


def _regions_table(regions: list, tag: str) -> str:
    keys = [key for key, _, _ in VERDICTS if key in regions[0]]
    rows = [[r["region"], fmt_number(r["points"], 0), fmt_number(r["mean_mm"], 4, True),
             fmt_number(r["rms_mm"]),
             fmt_share(r["within_tolerance"], 1), *(fmt_share(r[k], 1) for k in keys),
             r.get("verdict", "—")] for r in regions]
    return html_table(["patch", "points", "mean (mm)", "RMS (mm)", "within tolerance",
                   *(name for key, name, _ in VERDICTS if key in keys), "verdict"], rows,
                  f"{tag}-regions")


def _budget(block: dict, tag: str) -> str:
    rows = [[part, BUDGET.get(part, ""), fmt_number(value)]
            for part, value in block.get("parts_rms_mm", {}).items()]
    rows.append([RawHTML("<b>u</b>"), "combined: √(noise² + disagreement² + calibration² + "
                 "pose²)" if rows else "combined",
                 RawHTML(f"<b>{fmt_number(block['rms_u_mm'])}</b>")])
    text = (f"<p>Each point's standard uncertainty u (mm) from its parts, as RMS over the "
            f"points; the median u is {fmt_number(block.get('median_u_mm'))} mm. The planner's "
            "knowledge only: the arm's stated repeatability, the sensor's σ, the data.</p>")
    truth = block.get("against_truth")
    if truth:
        text_truth = (f"<p>Against the simulated truth (a sample part's, which neither the "
                      f"planner nor Δ sees): {fmt_share(truth['within_2u'], 1)} of the points lie "
                      f"within 2u of it (95 % if u is right), and the map's RMS error is "
                      f"{fmt_number(truth['rms_error_over_rms_u'], 2)} × the RMS of u (1 if u is "
                      "right).</p>")
    else:
        text_truth = ""
    return text + html_table(["part", "what", "RMS (mm)"], rows, f"{tag}-budget") + text_truth


def _unmeasured_section(plan: PlanFolder) -> str:
    r = plan.report
    block = r.get("unmeasured")
    if not block:
        return "<p>This report says nothing of the unmeasured surface.</p>"
    rows = [[name.replace("_", " "), fmt_number(reason["area_mm2"], 1),
             fmt_share(reason["share"], 3),
             reason.get("meaning", "")] for name, reason in block["reasons"].items()]
    rows.append([RawHTML("<b>unmeasured</b>"),
                 RawHTML(f"<b>{fmt_number(block['area_mm2'], 1)}</b>"),
                 RawHTML(f"<b>{fmt_share(block['share'], 3)}</b>"), ""])
    of = r.get("coverage_of", "M less the faces resting on the table")
    stop = _stopped(r)
    return (f"<div class=\"whole\"><p>Of the whole surface of M "
            f"({fmt_number(r.get('surface_area_mm2'), 0)} mm²) every "
            f"unmeasured mm² has one reason. Coverage: {fmt_share(r.get('coverage'), 2)} of "
            f"{escape(of)} ({fmt_number(r.get('expected_area_mm2'), 0)} mm²); views the arm holds "
            f"could measure {fmt_share(r.get('measurable_coverage'), 2)} of it, any admissible "
            f"view of the sensor {fmt_share(r.get('sensor_measurable_coverage'), 2)}. The loop "
            f"stopped: {escape(stop)}.</p>"
            + html_table(["reason", "area (mm²)", "share", "meaning"], rows, "unmeasured")
            + "</div>")


STYLE = """
:root { --ink: #1b1f24; --soft: #57606a; --rule: #d0d7de; --band: #f6f8fa; }
* { box-sizing: border-box; }
body { font: 10.5pt/1.45 "DejaVu Sans", "Helvetica Neue", Arial, sans-serif; color: var(--ink);
       max-width: 60rem; margin: 1.5rem auto; padding: 0 1.2rem; }
h1 { font-size: 1.7em; margin: 0 0 .2em; }
h2 { font-size: 1.3em; border-bottom: 2px solid var(--ink); padding-bottom: .15em;
     margin-top: 1.8em; }
h3 { font-size: 1.05em; margin: 1.3em 0 .4em; }
p { margin: .45em 0; }
.meta { color: var(--soft); margin: 0; }
code { font-size: .92em; background: var(--band); padding: 0 .2em; }
table { border-collapse: collapse; margin: .5em 0 .8em; font-size: 9pt; }
th, td { border-bottom: 1px solid var(--rule); padding: .18em .5em; text-align: left;
         vertical-align: top; }
thead th { background: var(--band); border-bottom: 1.5px solid var(--soft); }
th.n { text-align: right; }
td.n { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
table.small { font-size: 8pt; }
table.facts { min-width: 32rem; }
table.facts th { font-weight: normal; color: var(--soft); padding-right: 1.5em; width: 15rem; }
table.matrix td { border: none; padding: 0 .45em; text-align: right; font-size: 8pt;
                  font-variant-numeric: tabular-nums; }
img, svg.chart { max-width: 100%; height: auto; display: block; }
svg.chart { width: 100%; }
figure { margin: .8em 0; }
figcaption { color: var(--soft); font-size: 9pt; margin-top: .3em; }
.cards { display: grid; grid-template-columns: repeat(auto-fill, minmax(10.5rem, 1fr));
         gap: .5rem; margin: .8em 0; }
.card { border: 1px solid var(--rule); border-radius: 4px; padding: .4em .6em; }
.card .value { font-size: 1.2em; font-weight: bold; }
.card .label { color: var(--soft); font-size: 8.5pt; }
.bar { display: flex; height: .9em; border: 1px solid var(--soft); margin: .3em 0 .8em; }
.bar span { display: block; height: 100%; }
.swatch { display: inline-block; width: .8em; height: .8em; margin-right: .4em;
          vertical-align: -.05em; border: 1px solid var(--soft); }
.bar, .swatch, .card, thead th { -webkit-print-color-adjust: exact; print-color-adjust: exact; }
.convention { border-left: 3px solid var(--soft); padding: .3em .8em; background: var(--band); }
footer { margin-top: 2.5em; color: var(--soft); font-size: 8.5pt;
         border-top: 1px solid var(--rule); padding-top: .5em; }
@page { size: A4; margin: 16mm 14mm 18mm 14mm;
        @bottom-right { content: counter(page) " / " counter(pages); font-size: 8pt;
                        color: #57606a; } }
@media print {
  body { max-width: none; margin: 0; padding: 0; font-size: 9.5pt; }
  section.major { break-before: page; }
  h2, h3 { break-after: avoid; }
  tr, figure, img, svg.chart, .cards, .card, table.matrix, .whole { break-inside: avoid; }
  thead { display: table-header-group; }
  img.map { max-height: 120mm; width: auto; margin: 0 auto; }
  .cards { grid-template-columns: repeat(5, 1fr); gap: .35rem; }
  .card .value { font-size: 1.05em; }
  table { font-size: 8pt; }
  table.small { font-size: 7pt; }
  a { color: inherit; text-decoration: none; }
}
"""


def inspection_html(folder: str | Path, now: datetime.datetime | None = None) -> str:
    """The inspection report of the plan in ``folder`` as one self-contained HTML page.

    Parameters
    ----------
    folder : str or Path
        A folder ``python -m core plan`` wrote (report.json, table1.csv, viewpoints.csv,
        program.csv, error_map.png; setup-1/ and setup-2/ with ``cell.setups = 2``).
    now : datetime, optional
        The date the report is made (default: now, local time).

    Returns
    -------
    str
        The page: figures inline (SVG, the map's PNG as base64), no script, nothing from the
        network, a print stylesheet for A4. Lengths in mm, angles in degrees, times in s.

    Raises
    ------
    InputError
        The folder does not hold a plan's report.json.

    Examples
    --------
    >>> import tempfile
    >>> inspection_html(tempfile.mkdtemp())  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    core.errors.InputError: ... holds no report.json, so it is not a plan's folder: plan into ...
    """
    plan = read_plan(folder)
    r = plan.report
    now = (now or datetime.datetime.now()).astimezone()
    written = datetime.datetime.fromtimestamp((plan.folder / "report.json").stat().st_mtime)
    name, version = r["part"]["name"], software_version()
    setups = r.get("setups") or []
    maps = ['<section id="error-map" class="major"><h2>5 The error map E = Δ(M, Pc)</h2>',
            '<p class="convention">Each point of E is a measured point (thinned, registered '
            "onto M) with its deviation d = D(p, M), its signed distance to the closest "
            "triangle of the CAD model, in mm: <b>positive where the measured surface lies "
            "outside the nominal along its outward normal</b> (it stands proud), negative "
            "where it is sunk (Eqn 2.15-2.16).</p>"]
    if plan.setups:
        maps += [f"<p>The {len(plan.setups)} setups' maps fused in the part's own frame: the "
                 "whole part.</p>", _map_section(plan)]
        for n, sub in enumerate(plan.setups):
            maps += [f'<h2 class="sub">5.{n + 1} Setup {sub.folder.name.split("-")[-1]}\'s '
                     "own map</h2>", _map_section(sub)]
    else:
        maps.append(_map_section(plan))
    maps.append("</section>")
    body = [
        f"<header><h1>Inspection report: {escape(name)}</h1>",
        f'<p class="meta">Feedback-based, CAD-guided area sensor planning (f0, Γ, Λ, g_k) and '
        f"the error map Δ. Made {now:%Y-%m-%d %H:%M %Z} from the plan written "
        f"{written:%Y-%m-%d %H:%M}; software {escape(version)}.</p>",
        '<p class="meta">Lengths in mm, angles in degrees, times in s; the robot\'s base frame '
        "unless said otherwise.</p></header>",
        f'<section id="summary"><h2>At a glance</h2>{_summary(plan)}</section>',
        '<section id="part"><h2>1 The part and its placement</h2>'
        + f"{_part_section(plan)}</section>",
        '<section id="settings-used" class="major"><h2>2 The cell and the settings</h2>'
        f"{_cell_section(plan)}<h3>The settings</h3>{_settings_section(plan)}</section>",
        '<section id="loop"><h2>3 The feedback loop: Table 1 and Fig 11</h2>'
        f"{_loop_section(plan)}</section>",
        '<section id="views"><h2>4 The views and the robot program</h2>'
        f"{_views_section(plan)}</section>",
        *maps,
        '<section id="unmeasured-surface"><h2>6 The unmeasured surface</h2>'
        f"{_unmeasured_section(plan)}</section>",
        '<section id="appendix" class="major"><h2>Appendix: every setting</h2>'
        f"{_all_settings(plan)}</section>",
        f"<footer>Inspection report of {escape(name)}, made {now:%Y-%m-%d %H:%M %Z} with "
        f"software {escape(version)} from report.json, table1.csv, viewpoints.csv, "
        "program.csv and error_map.png.</footer>"]
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>Inspection report: {escape(name)}</title><style>{STYLE}</style></head>\n"
            "<body>\n" + "\n".join(body) + "\n</body></html>\n")


def write_inspection_report(folder: str | Path) -> Path:
    """Write ``folder``/report.html, the inspection report of the plan in ``folder``
    (:func:`inspection_html`); its path.

    Raises
    ------
    InputError
        The folder does not hold a plan's report.json.
    """
    text = inspection_html(folder)
    path = Path(folder) / REPORT_FILE
    path.write_text(text, encoding="utf-8")
    return path
