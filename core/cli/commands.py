"""The command line's subcommands, one handler each (``handler(args)``), registered with
the parser by name (:data:`HANDLERS`, :mod:`core.cli.main`)."""

from __future__ import annotations

import contextlib
import json
import signal
import sys
import time
from pathlib import Path

import numpy as np

from core import jsontext
from core.errors import InputError
from core.cli.report import calibration_block, part_summary
from core.cli.console import OPEN_LINE, progress_line
from core.cli.options import (calibrated, check_settings, check_out, parse_view, placement_file,
                              settings_of, writable_folder)
from core import settings
from core.settings import Settings, config_markdown, config_table


def plan_command(args) -> None:
    from core.cli.export import staged
    from core.cli.inspection_report import write_inspection_report
    from core.cli.report import plan_report
    from core.model.samples import resolve_part
    from core.cli.scan_folder import ScanWriter

    if args.save_scans:  # a folder that cannot be written fails now, not at the end
        check_out(Path(args.save_scans))
    values = settings_of(args)
    if args.max_iter is not None:
        values.update(settings.parse_assignments([f"loop.max_iter={args.max_iter}"]))
    if args.place and args.place != "auto":
        values = {**values, **placement_file(args.place)}
    check_settings(values)
    calibration, values = calibrated(args, values)
    part, world = resolve_part(args.part, args.units, Settings.of(values))
    out = Path(args.out or Path("out") / part.name)
    if args.place == "auto":
        chosen = search_placement(part, world, values, out, args.quiet, top=3)
        values = {**values, **chosen.values()}
        part, world = resolve_part(args.part, args.units, Settings.of(values))
    saved = Path(args.save_scans) if args.save_scans else None
    with staged(out, last="report.json") as folder, \
            (staged(saved, last="scans.json") if saved else contextlib.nullcontext()) as scans:
        writer = None if saved is None else (
            lambda loop: ScanWriter(scans, loop, args.part, args.units))
        plan_report(part, world, values, seed=args.seed, out=folder,
                    progress=None if args.quiet else progress_line, calibration=calibration,
                    scans_writer=writer)
        write_inspection_report(folder)
    if not args.quiet:
        progress_line(f"  -> {out}: report.json, report.html, table1.csv, viewpoints.csv, "
             "program.csv/json/yaml, the error map"
             + (f"; scans -> {saved}: scans.json and "
                f"{len(json.loads((saved / 'scans.json').read_text())['scans'])} scans"
                if saved else ""))


def loop_command(args) -> None:
    """``loop PART --scans DIR``: Λ, Q, K and g_k on the folder's scans
    (:func:`core.cli.scan_folder.replay`), the next views and their program, or the stop."""
    from core.cli import scan_folder
    from core.cli.export import staged
    from core.model.samples import resolve_part

    header, values = scan_folder.read_header(Path(args.scans))
    if args.config:
        values.update(settings.load_config(args.config))
    values.update(settings.parse_assignments(args.set))
    check_settings(values)
    # M alone: the loop reads no truth
    part, _ = resolve_part(args.part, args.units, Settings.of(values))
    scan_folder.check_part(header, part)
    read = scan_folder.read_scans(args.scans, header, values, part)
    say = (lambda text: None) if args.quiet else progress_line
    say(f"loop {part.name}: {len(read.summary)} scans of k = 0..{len(read.rounds) - 1} from "
        f"{args.scans} ({scan_folder.scans_block(read)['judged_from']}) ...")
    loop = scan_folder.replay(part, read, seed=header.get("seed", 0))
    for r in loop.records:
        say(f"  k={r.k}: {r.viewpoints} in V, {r.points:,} points, u={r.u:.4f} "
            f"v={r.v_mm:.4f} mm Q={r.q:.4f} σ={r.sigma_mm:.4f} mm, coverage {r.coverage:.3f}")
    out = Path(args.out or Path("out") / part.name / "loop")
    with staged(out, last="report.json") as folder:
        report = scan_folder.round_report(loop, read, folder, say)
    switch = report["switch"]
    if switch["closed"]:
        print(f"K closed at k={switch['k']}: {switch['reason'].replace('_', ' ')} "
              f"({switch['why']}); coverage {report['coverage']:.3f} -> {out}/report.json, "
              "error_map.*")
    else:
        print(f"K open at k={switch['k']}: {switch['why']}; coverage {report['coverage']:.3f} "
              f"-> {out}/next_views.csv, next_program.csv")


def search_placement(part, world, values: dict, out: Path, quiet: bool, top: int = 5):
    """Auto-placement (:func:`core.planning.placement.auto_place`): print the best ``top``, write
    the chosen one to out/placement.toml and placement.json; return it."""
    from core.cli.export import staged
    from core.planning.placement import auto_place, placement_toml
    from core.model.samples import cell_defaults

    defaults = cell_defaults(world) if world is not None else {}
    values = {**defaults, **values}
    say = (lambda text: None) if quiet else progress_line
    say(f"place {part.name}: resting poses, turns and positions on the table ...")

    def progress(done, total):
        if not quiet:
            OPEN_LINE[0] = True
            sys.stderr.write(f"\r  {done}/{total} placements tried")
            sys.stderr.flush()

    ranked = auto_place(part, Settings.of(values), progress)
    if not quiet:
        say("")
    paired = ranked[0].second_pose is not None  # cell.setups: with the best second setup
    print(f"{'rank':>4}  {'pose':>4}  {'p':>6}  {'turn°':>6}  {'offset mm':>16}  "
          f"{'reachable views':>15}  predicted reachable coverage"
          + ("  setup 2 pose  predicted whole coverage" if paired else ""))
    for n, s in enumerate(ranked[:top]):
        print(f"{n + 1:>4}  {s.pose:>4}  {s.probability:>6.3f}  {s.turn_deg:>6.1f}  "
              f"{s.offset_mm[0]:>7.1f},{s.offset_mm[1]:>7.1f}  {s.reachable:>7}/{s.views:<7}  "
              f"{s.coverage:>28.3f}"
              + ("" if not paired or s.whole_coverage is None else
                 f"  {'-' if s.second_pose is None else s.second_pose:>12}  "
                 f"{s.whole_coverage:>24.3f}"))
    with staged(out, last="placement.json") as folder:
        (folder / "placement.toml").write_text(placement_toml(ranked[0], part.name))
        (folder / "placement.json").write_text(jsontext.dumps(
            {"part": part.name, "method": "grid (core.planning.placement): poses x 8 turns, then "
             "3 x 3 positions around the best two, then half-steps of turn",
             "chosen": ranked[0].as_dict(), "tried": [s.as_dict() for s in ranked]}, indent=1))
    say(f"  chosen: pose {ranked[0].pose}, turn {ranked[0].turn_deg:g}°, offset "
        f"{ranked[0].offset_mm[0]:.0f},{ranked[0].offset_mm[1]:.0f} mm -> "
        f"{out / 'placement.toml'}")
    return ranked[0]


def place_command(args) -> None:
    from core.model.samples import resolve_part

    values = settings_of(args)
    check_settings(values)
    part, world = resolve_part(args.part, args.units, Settings.of(values))
    search_placement(part, world, values, Path(args.out or Path("out") / part.name),
                      args.quiet, args.top)


def sweep_command(args) -> None:


    from core.cli import sweep
    from core.cli.export import staged

    if args.scheduler and args.workers is not None:
        raise InputError("--workers sizes the LocalCluster; a cluster given by --scheduler "
                         "has its own workers: drop one of the two")
    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers must be at least 1 (got {args.workers})")
    grid, values = sweep.parse_grid(args.grid), settings_of(args)
    points = sweep.sweep_points(args.parts, grid, values, seed=args.seed, units=args.units)
    out = Path(args.out or Path("out") / "sweep")
    workers = args.workers or sweep.default_workers(len(points))
    where = args.scheduler or f"a LocalCluster of {workers} worker(s)"
    say = (lambda text: None) if args.quiet else progress_line

    def progress(done, total, row):
        params = " ".join(f"{k}={settings.format_value(row[k])}" for k in grid)
        result = (f"{row['viewpoints']} viewpoints, coverage {row['coverage']:.3f}, "
                  f"Q {row['Q']:.4f}, σ {row['sigma_mm']:.4f} mm" if row["status"] == "ok"
                  else f"failed: {row['error']}")
        say(f"  [{done}/{total}] #{row['index']} {row['part']} {params}: {result}, "
            f"{row['time_s'] or 0:.1f} s")

    start = time.perf_counter()
    previous = signal.signal(signal.SIGTERM, raise_interrupt)  # the cluster closes on the way
    try:
        with sweep.dask_client(workers, args.scheduler) as client:  # unreachable: exit 2
            say(f"sweep: {len(points)} point(s) on {where} ...")
            rows = sweep.run_sweep(points, progress=progress, client=client)
    finally:
        signal.signal(signal.SIGTERM, previous)
    wall = time.perf_counter() - start
    meta = {"parts": args.parts, "seed": args.seed, "scheduler": where, "wall_s": round(wall, 3),
            "grid": {k: [settings.format_value(v) for v in vs] for k, vs in grid.items()},
            "settings": {k: settings.format_value(v) for k, v in values.items()}}
    with staged(out, last="sweep.json") as folder:
        sweep.write_sweep(folder, rows, meta)
        from viz.figures import write_sweep_html  # the figures layer draws the Pareto plot

        write_sweep_html(folder / "sweep.html", rows, colour_by=next(iter(grid), None))
    failed = sum(r["status"] != "ok" for r in rows)
    say(f"  {len(rows)} point(s), {failed} failed, {wall:.1f} s -> {out}/sweep.csv, "
        "sweep.json, sweep.html")


def calibrate_command(args) -> None:
    from core.evaluation.calibration import TYPICAL_ERRORS, calibrate
    from core.cli.export import staged
    from core.model.sensor import build_sensor

    values = {**TYPICAL_ERRORS, **settings_of(args)}  # a typical sensor's errors unless set
    tc, sensor = settings.build("tc", values), settings.build("sensor", values)
    world = settings.build("world", values)
    for section in settings.SECTIONS:
        settings.build(section, values)
    calibration = calibrate(build_sensor(tc, sensor), world, seed=args.seed,
                            progress=None if args.quiet else progress_line)
    out = Path(args.out or Path("out") / "calibration")
    with staged(out, last="calib.json") as folder:
        calibration.save(folder)
    path = out / "calib.json"
    if not args.quiet:
        progress_line(f"  -> {path}")


def views_command(args) -> None:

    from core.cli.export import staged, write_viewpoints
    from core.planning.context import PlanContext
    from core.planning.coverage import coverage, surface
    from core.planning.initial import initial_viewpoints
    from core.planning.reachable import ReachTest
    from core.planning.setcover import set_cover_viewpoints
    from core.model.samples import resolve_part

    values = settings_of(args)
    tc, plan = settings.build("tc", values), settings.build("plan", values)
    sensor, material = settings.build("sensor", values), settings.build("material", values)
    # the planner gets M, never the world
    part, _ = resolve_part(args.part, args.units, Settings.of(values))
    surf = surface(part, plan.fixture_z(part), plan.coverage_spacing_mm, seed=args.seed)
    start = time.perf_counter()
    require = settings.build("loop", values).require_reach
    test = ReachTest(settings.build("robot", values), surf.mesh, part.cell["table_z_mm"])
    ctx = PlanContext(tc, sensor, material, test, require)
    views, tiles = initial_viewpoints(surf, ctx, plan)
    elapsed = time.perf_counter() - start
    _, fraction = coverage(surf, views, ctx)
    out = Path(args.out or Path("out") / part.name)
    with staged(out, last="viewpoints.csv") as folder:
        write_viewpoints(folder / "viewpoints.csv", views)
    print(f"{part.name}: V0 = {len(views)} viewpoints on {len({t.patch for t in tiles})} "
          f"patches, predicted coverage {fraction:.3f}, f0 {elapsed:.2f} s"
          + ("" if require else " (sensor-only: reach not required)")
          + f" -> {out / 'viewpoints.csv'}")
    if args.baseline:
        start = time.perf_counter()
        baseline, covered = set_cover_viewpoints(surf, PlanContext(tc, sensor, material),
                                                 target=fraction, seed=args.seed)
        print(f"  set cover: {len(baseline)} viewpoints, predicted coverage {covered:.3f}, "
              f"{time.perf_counter() - start:.2f} s")


def scan_command(args) -> None:
    from core.cli.export import staged, write_scan
    from core.model.samples import resolve_part
    from core.model.sensor import build_sensor
    from core.scanner import build_world_scene, measure
    from core.model.viewpoint import Viewpoint, looking_at

    calibration, values = calibrated(args, settings_of(args))
    tc, sensor = settings.build("tc", values), settings.build("sensor", values)
    world_settings = settings.build("world", values)
    part, world = resolve_part(args.part, args.units, Settings.of(values))
    if args.view:
        position, direction = parse_view(args.view)
        view = Viewpoint(position, direction, (1.0, 0.0, 0.0) if abs(direction[0]) < 0.9 * (
            np.linalg.norm(direction) or 1) else (0.0, 1.0, 0.0), tc.standoff_mm, args.shots)
    else:
        bounds = part.placed().bounds
        target = [bounds[:, 0].mean(), bounds[:, 1].mean(), bounds[1, 2]]
        view = looking_at(target, [0, 0, -1], tc.standoff_mm, shots=args.shots)
    out = Path(args.out or Path("out") / part.name)
    if not args.quiet:
        w, h = tc.resolution_px
        print(f"scan {part.name}: {w}x{h} px, {args.shots} shot(s), "
              f"view from {np.round(view.position, 1).tolist()} mm ...", file=sys.stderr)
    ws = build_world_scene(part, world, world_settings, settings.build("material", values))
    scan = measure(ws, view, build_sensor(tc, sensor), rng=args.seed, keep_images=True,
                   calibration=calibration)
    with staged(out, last="scan.json") as folder:
        summary = write_scan(folder, scan, {
            "part": part_summary(part), "seed": args.seed,
            "settings": {k: settings.format_value(v) for k, v in values.items()},
            "calibration": calibration_block(calibration)})
    if not args.quiet:
        print(f"  {summary['points']:,} points, median σ {summary['sigma_mm']} mm, "
              f"{scan.time_s:.2f} s -> {out}", file=sys.stderr)


def experiment_command(args) -> None:
    from core.cli import experiments
    from core.cli.export import staged

    values = settings_of(args)
    if args.name not in experiments.EXPERIMENTS:
        raise InputError(f"no experiment {args.name!r}: choose one of "
                         f"{', '.join(experiments.EXPERIMENTS)}")
    out = Path(args.out or Path("out") / "experiments")
    writable_folder(out)
    if not args.quiet:
        print(f"experiment {args.name}: {experiments.EXPERIMENTS[args.name]} ...",
              file=sys.stderr)

    def progress(record):
        if not args.quiet:
            print(f"  k={record.k}: {record.viewpoints} viewpoints, σ {record.sigma_mm:.4f} mm "
                  f"(measured {record.measured_sigma_mm:.4f}), Q {record.q:.4f}",
                  file=sys.stderr)

    result = experiments.run(args.name, values, args.seed, args.shots, progress)
    with staged(out, last=f"{args.name}.json") as folder:
        (folder / f"{args.name}.csv").write_text(experiments.csv_text(result))
        (folder / f"{args.name}.png").write_bytes(experiments.experiment_png(result))
        (folder / f"{args.name}.json").write_text(jsontext.dumps(
            {"experiment": args.name, "title": experiments.EXPERIMENTS[args.name],
             "seed": args.seed, "summary": result.summary}, indent=2))
    for case, figures in result.summary.items():
        print(f"{case}: " + ", ".join(f"{k} {v}" for k, v in figures.items()))
    if not args.quiet:
        progress_line(f"  -> {out / args.name}.csv, .png, .json")


def raise_interrupt(signum, frame):
    raise KeyboardInterrupt  # SIGTERM during a sweep: its Dask cluster is closed on the way


def parts_command(args) -> None:
    """``parts``: the sample parts, what each is for."""
    from core.model.samples import parts_table

    print(parts_table())


def config_command(args) -> None:
    """``config``: every setting with its default, unit and meaning (as Markdown tables with
    ``--markdown``, docs/settings.md's)."""
    print(config_markdown() if args.markdown else config_table())


def part_command(args) -> None:
    """``part PART``: the part loaded, its size, its unit and what its repair did."""
    from core.model.samples import resolve_part

    part, _ = resolve_part(args.part, args.units)
    summary = part_summary(part)
    if args.json:
        print(jsontext.dumps(summary))
        return
    x, y, z = summary["bbox_mm"]
    print(f"{part.name}: {part.n_triangles:,} triangles, {part.area_mm2:,.0f} mm², "
          f"{x:.1f} x {y:.1f} x {z:.1f} mm (file unit: {part.unit})")
    for line in list(part.notes) + part.repair.lines():
        print(f"  {line}")


HANDLERS = {"parts": parts_command, "config": config_command, "part": part_command,
            "scan": scan_command, "views": views_command, "place": place_command,
            "plan": plan_command, "loop": loop_command, "sweep": sweep_command,
            "experiment": experiment_command, "calibrate": calibrate_command}
