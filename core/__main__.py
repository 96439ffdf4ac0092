"""Command line: ``python -m core parts | config | part PART | views PART | scan PART | plan PART``.

Exit 0 on success; exit 2 on bad input with one line on stderr starting ``error:``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from core.errors import InputError


class _Parser(argparse.ArgumentParser):
    """argparse whose usage errors are one ``error:`` line and exit 2, like bad input."""

    def error(self, message):
        raise InputError(f"{message} (see `{self.prog} --help`)")


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="python -m core", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    commands.add_parser("parts", help="list the sample parts")
    commands.add_parser("config", help="print every setting with its default, unit and meaning")
    part = commands.add_parser("part", help="load a part and report its size and repairs")
    part.add_argument("part", help="a sample part's name or a mesh file path")
    part.add_argument("--units", choices=["mm", "m", "in"], help="the file's unit")
    part.add_argument("--json", action="store_true", help="print the summary as JSON")

    scan = commands.add_parser("scan", help="measure the part from one viewpoint (Γ)")
    scan.add_argument("part", help="a sample part's name or a mesh file path")
    scan.add_argument("--view", metavar="px,py,pz,vx,vy,vz",
                      help="camera position (mm, base frame) and viewing direction; default: "
                           "above the part's bounding-box centre at the standoff, looking down")
    scan.add_argument("--shots", type=int, default=1, help="measurements averaged (M)")
    _common_options(scan)

    views = commands.add_parser("views", help="plan the initial viewpoints V0 with f0")
    views.add_argument("part", help="a sample part's name or a mesh file path")
    views.add_argument("--baseline", action="store_true",
                       help="also plan by greedy set cover, for comparison")
    _common_options(views)

    plan = commands.add_parser("plan", help="plan V0, run the feedback loop to the switch K")
    plan.add_argument("part", help="a sample part's name or a mesh file path")
    plan.add_argument("--max-iter", type=int, metavar="K", help="feedback iterations at most "
                      "(loop.max_iter)")
    _common_options(plan)
    return parser


def _common_options(parser) -> None:
    parser.add_argument("--units", choices=["mm", "m", "in"], help="the mesh file's unit")
    parser.add_argument("--resolution", metavar="WxH", help="camera resolution (tc.resolution_px)")
    parser.add_argument("--set", action="append", default=[], metavar="key=value",
                        help="any setting by its dotted name (`python -m core config`)")
    parser.add_argument("--config", metavar="FILE", help="a TOML file of settings")
    parser.add_argument("--seed", type=int, default=0, help="seed of the simulated noise")
    parser.add_argument("--out", metavar="DIR", help="output folder (default out/<part>)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")


def _settings(args) -> dict:
    """Every setting's value: defaults, then the config file, then --resolution, then --set."""
    from core import settings
    values = settings.load_config(args.config) if args.config else {}
    if args.resolution:
        values.update(settings.parse_assignments([f"tc.resolution_px={args.resolution}"]))
    values.update(settings.parse_assignments(args.set))
    return values


def _parse_view(text: str) -> tuple[np.ndarray, np.ndarray]:
    try:
        numbers = np.array([float(v) for v in text.split(",")])
    except ValueError:
        numbers = np.array([])
    if numbers.shape != (6,) or not np.isfinite(numbers).all():
        raise InputError(f"--view takes six numbers px,py,pz,vx,vy,vz (got {text!r})")
    return numbers[:3], numbers[3:]


def _plan(args) -> None:
    from core import settings
    from core.export import viewpoint_record, write_json, write_table1, write_viewpoints
    from core.loop import FeedbackLoop
    from core.samples import resolve_part

    values = _settings(args)
    if args.max_iter is not None:
        values.update(settings.parse_assignments([f"loop.max_iter={args.max_iter}"]))
    for section in settings.SECTIONS:  # every bad setting is reported before any work
        settings.build(section, values)
    part, world = resolve_part(args.part, args.units)
    out = Path(args.out or Path("out") / part.name)

    def say(text):
        if not args.quiet:
            print(text, file=sys.stderr, flush=True)

    say(f"plan {part.name}: f0 and the measurable surface ...")
    loop = FeedbackLoop(part, world, values, seed=args.seed)
    say(f"  V0: {len(loop.viewpoints)} viewpoints; measurable {loop.measurable_coverage:.3f}")
    loop.run(lambda r: say(
        f"  k={r.k}: {r.new_viewpoints} new, {r.viewpoints} in V, {r.points:,} points, "
        f"u={r.u:.4f} v={r.v_mm:.4f} mm Q={r.q:.4f} σ={r.sigma_mm:.4f} mm, "
        f"coverage {r.coverage:.3f}, {r.time_s:.1f} s"))
    out.mkdir(parents=True, exist_ok=True)
    say("  Δ: registering Pc onto M and mapping its deviation ...")
    error_block = _error_map(loop, world, settings.build("map", values), out)
    from core.robot import reach, robot_block
    robot_settings = settings.build("robot", values)
    reaches = [reach(v, robot_settings, loop.surf.mesh) for v in loop.viewpoints]
    records = [r.as_dict() for r in loop.records]
    report = {
        "part": part_summary(part),
        "iterations": records,
        "stop": loop.stop,
        "coverage": records[-1]["coverage"],
        "measurable_coverage": round(loop.measurable_coverage, 6),
        "viewpoints": [viewpoint_record(v, r) for v, r in zip(loop.viewpoints, reaches)],
        "robot": {**robot_block(robot_settings, part.placement),
                  "reachable_fraction": round(sum(r.reachable for r in reaches)
                                              / len(reaches), 4),
                  **_tour(loop.viewpoints, reaches)},
        "error_map": error_block,
        "seed": args.seed,
        "settings": {k: settings.format_value(v) for k, v in values.items()},
    }
    write_json(out / "report.json", report)
    write_table1(out / "table1.csv", loop.records)
    write_viewpoints(out / "viewpoints.csv", loop.viewpoints)
    say(f"  stop: {loop.stop['reason']} at k={loop.stop['k']}; PUMA 560 reaches "
        f"{report['robot']['reachable_fraction']:.0%} of the viewpoints -> {out}")


def _error_map(loop, world, map_settings, out) -> dict:
    """Δ of the loop's Pc, its files, and the report block (with the truth where known)."""
    import trimesh

    from core.error_map import inspect
    from core.export import write_error_map
    from core.planning.patches import segment

    mesh = loop.surf.mesh
    cloud = np.concatenate([s.points for s in loop.scans])
    registration, emap, outliers = inspect(mesh, cloud, map_settings, loop.part.placement)
    worst = emap.worst()
    write_error_map(out, mesh, emap, worst, go_no_go=map_settings.colours == "go_no_go")
    labels = np.zeros(len(mesh.faces), int)
    for r, faces in enumerate(segment(mesh, loop.plan.patch_angle_deg)):
        labels[faces] = r
    truth = None
    if world is not None:  # the simulated truth, to say how right the map is
        local = trimesh.transform_points(emap.foot, np.linalg.inv(loop.part.placement))
        truth = round(float(np.sqrt(np.mean((emap.distance_mm
                                             - world.deviation_at(local)) ** 2))), 5)
    return {**emap.summary(), "rms_vs_truth_mm": truth, "outliers": outliers,
            "histogram": emap.histogram(), "worst": worst,
            "regions": emap.regions(labels),
            "registration": {"method": registration.method,
                             "fitness": round(registration.fitness, 5),
                             "rmse_mm": round(registration.rmse_mm, 5),
                             "transform_mm": np.round(registration.transform, 6).tolist()}}


def _tour(viewpoints, reaches) -> dict:
    """The reachable viewpoints ordered into a tour, and its joint travel."""
    from core.robot import tour

    reachable = [(v, r) for v, r in zip(viewpoints, reaches) if r.reachable]
    order, travel = tour([r.joints_deg for _, r in reachable])
    return {"tour": [reachable[i][0].id for i in order], "joint_travel_deg": round(travel, 3)}


def _views(args) -> None:
    import time

    from core import settings
    from core.export import write_viewpoints
    from core.planning.coverage import coverage, surface
    from core.planning.initial import initial_viewpoints
    from core.planning.setcover import set_cover_viewpoints
    from core.samples import resolve_part

    values = _settings(args)
    tc, plan = settings.build("tc", values), settings.build("plan", values)
    sensor, material = settings.build("sensor", values), settings.build("material", values)
    part, _ = resolve_part(args.part, args.units)  # the planner is given M, never the world
    surf = surface(part, plan.fixture_z(part), plan.coverage_spacing_mm, seed=args.seed)
    start = time.perf_counter()
    views, tiles = initial_viewpoints(surf, tc, plan, sensor, material)
    elapsed = time.perf_counter() - start
    _, fraction = coverage(surf, views, tc, sensor, material)
    out = Path(args.out or Path("out") / part.name)
    out.mkdir(parents=True, exist_ok=True)
    write_viewpoints(out / "viewpoints.csv", views)
    print(f"{part.name}: V0 = {len(views)} viewpoints on {len({t.patch for t in tiles})} "
          f"patches, predicted coverage {fraction:.3f}, f0 {elapsed:.2f} s -> "
          f"{out / 'viewpoints.csv'}")
    if args.baseline:
        start = time.perf_counter()
        baseline, covered = set_cover_viewpoints(surf, tc, sensor, material, target=fraction,
                                                 seed=args.seed)
        print(f"  set cover: {len(baseline)} viewpoints, predicted coverage {covered:.3f}, "
              f"{time.perf_counter() - start:.2f} s")


def _scan(args) -> None:
    from core import settings
    from core.export import write_scan
    from core.samples import resolve_part
    from core.scanner import build_world_scene, measure
    from core.viewpoint import Viewpoint, looking_at

    values = _settings(args)
    tc, sensor = settings.build("tc", values), settings.build("sensor", values)
    world_settings = settings.build("world", values)
    part, world = resolve_part(args.part, args.units)
    if args.view:
        position, direction = _parse_view(args.view)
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
    scan = measure(ws, view, tc, sensor, rng=args.seed, keep_images=True)
    summary = write_scan(out, scan, {"part": part_summary(part), "seed": args.seed,
                                     "settings": {k: settings.format_value(v) for k, v in
                                                  values.items()}})
    if not args.quiet:
        print(f"  {summary['points']:,} points, median σ {summary['sigma_mm']} mm, "
              f"{scan.time_s:.2f} s -> {out}", file=sys.stderr)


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
    }


def _run(args) -> None:
    if args.command == "parts":
        from core.samples import parts_table
        print(parts_table())
    elif args.command == "config":
        from core.settings import config_table
        print(config_table())
    elif args.command == "scan":
        _scan(args)
    elif args.command == "views":
        _views(args)
    elif args.command == "plan":
        _plan(args)
    elif args.command == "part":
        from core.samples import resolve_part
        part, _ = resolve_part(args.part, args.units)
        summary = part_summary(part)
        if args.json:
            print(json.dumps(summary, indent=2))
            return
        x, y, z = summary["bbox_mm"]
        print(f"{part.name}: {part.n_triangles:,} triangles, {part.area_mm2:,.0f} mm², "
              f"{x:.1f} x {y:.1f} x {z:.1f} mm (file unit: {part.unit})")
        for line in list(part.notes) + part.repair.lines():
            print(f"  {line}")


def main(argv=None) -> int:
    try:
        _run(_parser().parse_args(argv))
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
