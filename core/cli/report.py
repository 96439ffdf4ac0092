"""The plan's report: f0, the feedback loop to the switch K, Δ and the robot, as report.json.

:func:`plan_report` is the one implementation behind ``python -m core plan`` and each point of
``python -m core sweep``: it takes a part, its world and settings by dotted name, and returns
the report dict of DESIGN.md (writing the plan's files only when given a folder).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from core import settings
from core.errors import InputError
from core.settings import Settings


def plan_report(part, world, values: dict | None = None, seed: int = 0, out=None,
                progress=None, calibration=None, scans_writer=None) -> dict:
    """Plan ``part``: f0, then Γ, Λ and g_k until K closes, then Δ and the arm's program.

    Parameters
    ----------
    part : Part
        M, placed in the cell.
    world : World or None
        The simulated truth Γ measures (None: the CAD surface with the nominal material).
    values : dict, optional
        Settings by dotted name (``core.settings``); defaults for the rest.
    seed : int
        Seed of the simulated noise: the same part, values and seed give the same report.
    out : str or Path, optional
        Folder for report.json, table1.csv, viewpoints.csv and the error map's files; None
        writes nothing (a sweep's point).
    progress : callable, optional
        ``progress(line)`` with one line of text per stage and per iteration.
    calibration : core.evaluation.calibration.Calibration, optional
        The sensor's calibration (None: the default, the nominal pinhole pair).
    scans_writer : callable, optional
        ``scans_writer(loop)`` before the loop runs, giving what each iteration's scans are
        written to as Γ makes them (``add(k, scans)``, then ``close()`` when K has closed:
        :class:`core.cli.scan_folder.ScanWriter`); one setup only.

    Returns
    -------
    dict
        report.json's content: part, iterations, stop, coverage, measurable_coverage,
        expected_area_mm2, surface_area_mm2, unmeasured (every unmeasured mm² by its reason),
        viewpoints, robot, error_map, seed and settings.
    """
    from core.feedback.loop import FeedbackLoop

    values = dict(values or {})
    say = progress or (lambda text: None)
    if settings.build("cell", values).setups != "1":  # the part turned over for a second
        from core.feedback.setups import plan_setups

        if scans_writer is not None:
            raise InputError("the scans written are one setup's loop; plan with cell.setups "
                             "= 1 (each setup on its own) to save them")

        say(f"plan {part.name} in setups (cell.setups = "
            f"{settings.build('cell', values).setups}) ...")
        loops = plan_setups(part, world, Settings.of(values), seed, calibration, say)
        return setups_report(loops, world, out, say)
    say(f"plan {part.name}: f0 and the measurable surface ...")
    loop = FeedbackLoop(part, world, Settings.of(values), seed=seed, calibration=calibration)
    say(f"  V0: {len(loop.viewpoints)} viewpoints; measurable {loop.measurable_coverage:.3f}")
    writer = None if scans_writer is None else scans_writer(loop)
    loop.run(lambda r: say(
        f"  k={r.k}: {r.new_viewpoints} new, {r.viewpoints} in V, {r.points:,} points, "
        f"u={r.u:.4f} v={r.v_mm:.4f} mm Q={r.q:.4f} σ={r.sigma_mm:.4f} mm "
        f"(measured {r.measured_sigma_mm:.4f} mm), "
        f"coverage {r.coverage:.3f}, {r.time_s:.1f} s"),
        measured=None if writer is None else writer.add)
    if writer is not None:
        writer.close()
    return loop_report(loop, world, out, say)


def loop_report(loop, world, out=None, progress=None, map_settings=None,
                measured=None) -> dict:
    """The report of a plan that has run (:class:`~core.feedback.loop.FeedbackLoop`): Δ of its Pc,
    the arm's reach of every viewpoint, its program (:mod:`core.robot.program`), Table 1; written to
    ``out`` (with program.csv and program.json) if given.

    ``world`` is the truth the loop measured (None: the CAD surface), for ``rms_vs_truth_mm``;
    ``map_settings`` replaces the plan's own ``map.*`` settings for Δ; ``measured`` is Δ
    made already with them (:func:`measured_map`), to be used rather than made again.
    """
    from core.cli.export import viewpoint_record, write_json, write_table1, write_viewpoints
    from core.robot import robot_block
    from core.robot.program import write_program

    say = progress or (lambda text: None)
    values, part = loop.values, loop.part
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
    say("  Δ: registering Pc onto M and mapping its deviation ...")
    error_block = error_map_block(loop, world, map_settings or loop.chosen.map, out,
                                  measured)
    reaches = [loop.reach(v) for v in loop.viewpoints]
    records = iteration_rows(loop)
    start = time.perf_counter()
    program = loop_program(loop)
    program["time_s"] = round(time.perf_counter() - start, 4)
    report = {
        "part": part_summary(part),
        "iterations": records,
        "stop": loop.stop,
        "coverage": records[-1]["coverage"],
        "measurable_coverage": round(loop.measurable_coverage, 6),
        "sensor_measurable_coverage": round(loop._share(loop.sensor_measurable), 6),
        "unreachable": loop.unreachable_block,
        "study": loop.unreachable_block["study"],
        # the area ``coverage`` is a share of, and the whole sampled surface of M with it
        "expected_area_mm2": round(loop.surf.expected_area_mm2, 3),
        "surface_area_mm2": round(float(loop.surf.weight.sum()), 3),
        "unmeasured": loop.unmeasured_block,
        "viewpoints": [viewpoint_record(v, r) for v, r in zip(loop.viewpoints, reaches)],
        "robot": {**robot_block(loop.robot, part.placement),
                  "reachable_fraction": round(sum(r.reachable for r in reaches)
                                              / len(reaches), 4),
                  "time_s": round(loop.reach_test.time_s, 4),
                  **tour_block(program, loop.viewpoints, reaches)},
        "program": {k: program[k] for k in ("joint_travel_deg", "moves_free", "moves_via",
                                            "moves_planned", "moves_colliding", "cycle_time_s",
                                            "time_s")},
        "cycle_time_s": program["cycle_time_s"],
        "error_map": error_block,
        "seed": loop.seed,
        "settings": {k: settings.format_value(v) for k, v in values.items()},
        "calibration": calibration_block(getattr(loop, "calibration", None)),
    }
    if out is not None:
        write_json(out / "report.json", report)
        write_table1(out / "table1.csv", records)
        write_viewpoints(out / "viewpoints.csv", loop.viewpoints)
        write_program(out, program)
    unreachable = report["unreachable"]
    say(f"  stop: {loop.stop['reason']} at k={loop.stop['k']}; the {loop.robot.title} reaches "
        f"{report['robot']['reachable_fraction']:.0%} of the viewpoints; unreachable surface "
        f"{unreachable['share']:.3f}; program: {program['moves_free']} free moves, "
        f"{program['moves_via']} with via points ({program['moves_planned']} planned), "
        f"{program['moves_colliding']} colliding, cycle time {program['cycle_time_s']:.1f} s"
        + ("" if loop.require_reach else " (sensor-only study: reach not required)"))
    say(unmeasured_line(report))
    return report


def unmeasured_line(report: dict) -> str:
    """The summary's line of every unmeasured mm² by its reason (report.json's
    ``unmeasured``, of ``surface_area_mm2``)."""
    from core.feedback.records import LABELS

    block = report["unmeasured"]
    reasons = ", ".join(f"{LABELS[name]} {reason['area_mm2']:,.0f}"
                        for name, reason in block["reasons"].items())
    return (f"  unmeasured {block['area_mm2']:,.0f} mm² of {report['surface_area_mm2']:,.0f}: "
            f"{reasons}")


def measured_map(loop, map_settings):
    """Δ of the loop's finished Pc with its uncertainty: (registration, the ErrorMap with u
    and the decision rule's coverage factor, outliers dropped, the budget's parts per point
    (:func:`core.evaluation.uncertainty.map_budget`))."""
    from core.evaluation import uncertainty
    from core.evaluation.error_map import inspect

    k = len(loop.records)
    registration, emap, outliers = inspect(loop.surf.mesh, loop.cloud_at(k), map_settings,
                                           loop.part.placement, loop.sigma_at(k))
    budget = uncertainty.map_budget(emap, loop.surf, loop.evaluation, loop.pose_sigma_at(k))
    emap = dataclasses.replace(emap, u_mm=budget["u"],
                               coverage_factor=map_settings.coverage_factor)
    return registration, emap, outliers, budget


def error_map_block(loop, world, map_settings, out=None, measured=None) -> dict:
    """Δ of the loop's Pc and the report block (with the truth where known); the error map's
    files go to ``out`` unless it is None. ``measured``: Δ as :func:`measured_map` made it
    already with ``map_settings`` (None: made here)."""
    from core.evaluation import uncertainty
    from core.evaluation.error_map import rms_vs_truth
    from core.cli.export import write_error_map
    from core.planning.patches import segment

    mesh = loop.surf.mesh
    registration, emap, outliers, budget = measured or measured_map(loop, map_settings)
    worst = emap.worst()
    if out is not None:
        write_error_map(out, mesh, emap, worst, colours=map_settings.colours)
    labels = np.zeros(len(mesh.faces), int)
    for r, faces in enumerate(segment(mesh, loop.plan.patch_angle_deg)):
        labels[faces] = r
    truth = None
    check = {"uncertainty": uncertainty.summary(budget)}
    if world is not None:  # the simulated truth, to say how right the map and its u are
        truth = round(rms_vs_truth(emap, world, loop.part.placement), 5)
        check["uncertainty"]["against_truth"] = uncertainty.validate(
            emap, budget["u"], world, loop.part.placement)
    return {**emap.summary(), "rms_vs_truth_mm": truth, "outliers": outliers, **check,
            "histogram": emap.histogram(), "worst": worst,
            "regions": emap.regions(labels),
            "registration": {"method": registration.method,
                             "fitness": round(registration.fitness, 5),
                             "rmse_mm": round(registration.rmse_mm, 5),
                             "transform_mm": np.round(registration.transform, 6).tolist()}}


def loop_program(loop, viewpoints=None) -> dict:
    """The robot program of a plan (:func:`core.robot.program.robot_program`): its reachable
    viewpoints (or those of ``viewpoints``: g_k's next ones, say) as joint targets, the tour
    ordered by time, every move checked, timed (:func:`core.robot.program.timed`:
    ``cycle_time_s``)."""
    from core.robot.program import robot_program, timed

    views = loop.viewpoints if viewpoints is None else viewpoints
    limits = loop_limits(loop)
    table_z = loop.part.cell["table_z_mm"] if loop.part.cell else None
    program = robot_program(views, [loop.reach(v) for v in views], loop.robot, loop.surf.mesh,
                            table_z, loop.part.placement, loop.turntable, limits)
    return timed(program, limits, loop.sensor)


def iteration_rows(loop) -> list[dict]:
    """Table 1 of a plan: its iteration records as report.json lists them, each with
    ``cycle_time_s``, the cycle time of V_k's views in a time-ordered tour with straight
    moves (:func:`core.robot.program.straight_cycle_time_s`)."""
    from core.robot.program import straight_cycle_time_s

    limits = loop_limits(loop)
    rows = []
    for record in loop.records:
        views = loop.viewpoints_at(record.k)
        rows.append({**record.as_dict(), "cycle_time_s": round(straight_cycle_time_s(
            views, [loop.reach(v) for v in views], limits, loop.sensor), 3)})
    return rows


def loop_limits(loop):
    """The motion limits of a loop's arm and cell (:func:`core.robot.cycle_time.motion_limits`):
    its ``robot.*`` and ``cell.*`` settings and the arm's URDF velocity limits."""
    from core.robot.cycle_time import motion_limits
    from core.robot import arm

    return motion_limits(loop.robot, loop.chosen.cell,
                         arm(loop.robot).model.velocityLimit)


def tour_block(program: dict, viewpoints, reaches) -> dict:
    """The tour the ``program`` runs (its targets' viewpoint ids in order: by table angle,
    then the moves' time, :func:`core.robot.program.tour_order`), and its joint travel
    between the configurations the arm's ``reaches`` of ``viewpoints`` found (deg, the
    largest joint change summed over moves)."""
    reach_of = {v.id: r for v, r in zip(viewpoints, reaches)}
    order = [t["viewpoint"] for t in program["targets"]]
    joints = np.array([reach_of[i].joints_deg for i in order], float).reshape(len(order), -1)
    travel = float(np.abs(np.diff(joints, axis=0)).max(axis=1).sum()) if len(order) > 1 else 0.0
    return {"tour": order, "joint_travel_deg": round(travel, 3)}


def calibration_block(calibration) -> dict:
    """The ``calibration`` block of a report: the file's source and figures, or the default
    (the nominal pinhole pair, exact for the ideal instrument of the default ``world.*``)."""
    if calibration is None:
        return {"source": "default", "model": "nominal pinhole pair"}
    return calibration.block()


def part_summary(part) -> dict:
    """The ``part`` block of report.json (DESIGN.md) plus what the loader repaired."""
    return {
        "name": part.name,
        "triangles": part.n_triangles,
        "area_mm2": round(part.area_mm2, 3),
        "bbox_mm": [round(float(v), 3) for v in part.bbox_mm],
        "unit": part.unit,
        "source": part.source,
        "watertight": part.repair.watertight,
        "repair": {k: v for k, v in vars(part.repair).items() if k != "watertight"},
        "notes": list(part.notes),
        "placement_mm": np.round(part.placement, 6).tolist(),
        "placement": part.cell or {"how": "given as a matrix"},
    }


def setups_report(loops, world, out=None, progress=None) -> dict:
    """The report of a part's setups (:func:`core.feedback.setups.plan_setups`): one setup's is the
    plan's report (:func:`loop_report`) with its ``setups`` block; two setups' each go to
    ``out/setup-N/`` whole (its report, Table 1, views, program, map), and report.json
    beside them speaks for the whole part: coverage, the measurable shares and the reasons
    of every unmeasured mm² of the whole surface of M (the first setup's resting face
    included), Table 1 and the views of both (``setup`` in each row), and the error map of
    both fused in the part's frame (:func:`core.feedback.setups.fused_map`), with its truth
    check."""
    from core.evaluation import uncertainty
    from core.evaluation.error_map import rms_vs_truth
    from core.cli.export import write_error_map, write_json, write_table1, write_viewpoints
    from core.feedback.setups import fused_map, setup_block, whole_block

    say = progress or (lambda text: None)
    if len(loops) == 1:
        report = loop_report(loops[0], world, out, say)
        report["setups"] = [setup_block(loops[0], report)]
        if out is not None:
            write_json(Path(out) / "report.json", report)
        return report
    out = None if out is None else Path(out)
    map_settings = loops[0].chosen.map
    reports, maps = [], []
    for loop in loops:
        say(f"  setup {loop.setup}:")
        maps.append(measured_map(loop, map_settings))  # Δ once: its report's and the fused
        reports.append(loop_report(loop, world, None if out is None else
                                   out / f"setup-{loop.setup}", say, map_settings, maps[-1]))
    emap, counts = fused_map(loops, [m[1] for m in maps])
    error_block = {**emap.summary(), "points_per_setup": counts,
                   "frame": "the part's own frame (mm)", "histogram": emap.histogram(),
                   "worst": emap.worst(),
                   "uncertainty": {"rms_u_mm": round(float(np.sqrt(np.mean(emap.u_mm ** 2))), 5),
                                   "median_u_mm": round(float(np.median(emap.u_mm)), 5)}}
    identity = np.eye(4)
    if world is not None:  # the simulated truth, to say how right the fused map and its u are
        error_block["rms_vs_truth_mm"] = round(rms_vs_truth(emap, world, identity), 5)
        error_block["uncertainty"]["against_truth"] = uncertainty.validate(
            emap, emap.u_mm, world, identity)
    else:
        error_block["rms_vs_truth_mm"] = None
    report = dict(reports[0])
    report.update({
        **whole_block(loops),
        "iterations": [row for r in reports for row in r["iterations"]],
        "viewpoints": [{**v, "setup": loop.setup} for loop, r in zip(loops, reports)
                       for v in r["viewpoints"]],
        "error_map": error_block,
        "setups": [setup_block(loop, r) for loop, r in zip(loops, reports)],
        # both setups' programs, one after the other (the operator's turning the part over
        # between them is not counted)
        "cycle_time_s": round(sum(r["cycle_time_s"] for r in reports), 3),
    })
    if out is not None:
        write_json(out / "report.json", report)
        write_table1(out / "table1.csv", report["iterations"])
        write_viewpoints(out / "viewpoints.csv", [v for loop in loops for v in loop.viewpoints],
                         [loop.setup for loop in loops for _ in loop.viewpoints])
        write_error_map(out, loops[0].part.mesh, emap, emap.worst(),
                        colours=map_settings.colours)
    say(f"  whole part, {len(loops)} setups: coverage {report['coverage']:.3f} of its whole "
        f"surface (measurable {report['measurable_coverage']:.3f})")
    say(unmeasured_line(report))
    return report
