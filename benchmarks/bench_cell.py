"""Plans a robot cell can execute: the four sample parts and the real CAD files of
benchmarks/cad/, each auto-placed (``python -m core place``) and planned with reach required,
on the PUMA 560 and on a UR-class arm, in one run.

Per part and arm: the placement chosen, viewpoints, the share of them the arm reaches (must
be 1), coverage, the unreachable share, Q and the stop, the plan's time and the arm's share of
it (IK, collision checks, the program's move checks), the program's moves.

    .venv/bin/python benchmarks/bench_cell.py [--arms puma560,ur5] [--resolution 320x256]
                                              [--max-iter 3] [--parts NAME,...]
                                              [--out FILE | --out -]

Writes benchmarks/cell_results.json (or ``--out FILE``; ``--out -`` writes no file, for a run
over a few parts) and prints the Markdown table kept in RESULTS.md.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
from core.model.part import load_part  # noqa: E402
from core.planning.placement import auto_place  # noqa: E402
from core.cli.report import loop_report  # noqa: E402
from core.model.samples import (cell_defaults, load_sample, placed_in_cell,  # noqa: E402
                                sample_names)
from common import (named_parts, part_parser, plan_values, recorded, save_json,  # noqa: E402
                    table_head)
from core.settings import Settings  # noqa: E402
from core.feedback.setup_cache import forget_setups, keep_setups_in  # noqa: E402


def parts(names=None):
    """(name, Part, World or None, what it is) for the samples and the CAD files."""
    out = [(n, *load_sample(n), "sample") for n in sample_names()]
    for entry in json.loads((HERE / "cad" / "parts.json").read_text()):
        part = load_part(HERE / "cad" / entry["file"], units=entry["units"])
        kind = f"{Path(entry['file']).suffix[1:].upper()}, {entry['units'] or 'file unit'}"
        out.append((Path(entry["file"]).stem, part, None, kind))
    return [p for p in out if names is None or p[0] in names]


def run(name, part, world, arm, values):
    from core.feedback.loop import FeedbackLoop

    values = {**values, "robot.model": arm}
    start = time.perf_counter()
    defaults = cell_defaults(world) if world is not None else {}
    ranked = auto_place(part, Settings.of({**defaults, **values}))
    place_s = time.perf_counter() - start
    chosen = Settings.of({**values, **ranked[0].values()})
    placed = placed_in_cell(part, world, chosen)
    forget_setups(files=False)
    start = time.perf_counter()
    loop = FeedbackLoop(placed, world, chosen)
    loop.run()
    loop_s = time.perf_counter() - start
    report = loop_report(loop, world)
    plan_s = time.perf_counter() - start
    robot_s = loop.reach_test.time_s + report["program"]["time_s"]  # IK, collisions, moves
    gamma_s = sum(r.timing_s["gamma"] for r in loop.records)
    last = loop.records[-1]
    return {"part": name, "arm": arm, "triangles": part.n_triangles,
            "bbox_mm": [round(float(v), 1) for v in part.bbox_mm],
            "placement": ranked[0].as_dict(), "place_s": round(place_s, 2),
            "viewpoints": len(loop.scans),
            "reachable_fraction": report["robot"]["reachable_fraction"],
            "coverage": round(last.coverage, 4),
            "measurable_coverage": report["measurable_coverage"],
            "sensor_measurable_coverage": report["sensor_measurable_coverage"],
            "unreachable_share": report["unreachable"]["share"],
            "Q": round(last.q, 4), "stop": loop.stop["reason"], "k": loop.stop["k"],
            "plan_s": round(plan_s, 2), "loop_s": round(loop_s, 2), "gamma_s": round(gamma_s, 2),
            "robot_s": round(robot_s, 2), "robot_share": round(robot_s / plan_s, 4),
            "program": report["program"]}


def main(argv=None):
    parser = part_parser(__doc__, HERE / "cell_results.json", max_iter=3,
                         out_help="the results' JSON file; - for none (a partial run)")
    parser.add_argument("--arms", default="puma560,ur5")
    args = parser.parse_args(argv)
    values = plan_values(args.resolution, args.max_iter)
    keep_setups_in(None)  # f0 and the measurable surface computed in each plan, timed there
    rows = [recorded(lambda: run(name, part, world, arm, values), {"part": name, "arm": arm},
                     kind)
            for name, part, world, kind in named_parts(parts, args.parts)
            for arm in args.arms.split(",")]
    save_json(args.out, rows)
    print(*table_head("| part | kind | arm | placement (pose, turn, offset mm) | views | reached "
                      "| coverage | unreachable | Q, stop | plan s | robot share | moves "
                      "free/via (planned)/colliding |"), sep="\n")
    for r in rows:
        if "error" in r:
            print(f"| {r['part']} | {r['kind']} | {r['arm']} | error: {r['error']} |")
            continue
        p, m = r["placement"], r["program"]
        print(f"| {r['part']} | {r['kind']} | {r['arm']} | {p['pose']}, {p['turn_deg']:g}°, "
              f"{p['offset_mm'][0]:.0f},{p['offset_mm'][1]:.0f} | {r['viewpoints']} | "
              f"{r['reachable_fraction']:.0%} | {r['coverage']:.3f} | "
              f"{r['unreachable_share']:.3f} | {r['Q']:.4f}, {r['stop']} at k={r['k']} | "
              f"{r['plan_s']:.1f} | {r['robot_share']:.1%} | {m['moves_free']}/{m['moves_via']} "
              f"({m.get('moves_planned', 0)})/{m['moves_colliding']} |")


if __name__ == "__main__":
    main()
