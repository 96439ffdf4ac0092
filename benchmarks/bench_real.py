"""The planner on real CAD: f0, the feedback loop and their time, per part, in one run.

The four sample parts, the real CAD files of benchmarks/cad/ and one of them (the Thor
forearm housing, a STEP) tessellated again 3x and 8.5x finer by OpenCASCADE, each at the cell
placement that ``bench_cell.py`` chose for the PUMA 560 (benchmarks/cell_results.json; the finer
ones at exactly the coarse file's placement), planned
with reach required at 320 x 256 and ``loop.max_iter = 5``, seed 0. Per part: triangles, size,
f0's views, the final views, coverage, the measurable share, the coverage of the measurable
surface, Q and the stop, iterations, the plan's time and its split (f0 with the measurable
surface, Γ, Λ, g_k; the arm's reach tests inside those), and beside it the greedy set-cover
baseline (``core.planning.setcover``, its candidates the arm holds) at the predicted coverage
of our final plan.

    .venv/bin/python benchmarks/bench_real.py [--parts NAME,...] [--max-iter 5]
                                              [--resolution 320x256] [--out FILE]

Writes benchmarks/real_results.json (unless ``--out -``) and prints the Markdown table kept in
RESULTS.md.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
from core.model.part import load_part  # noqa: E402
from core.model.samples import cell_defaults, placed_in_cell  # noqa: E402
from core.settings import Settings  # noqa: E402
from core.feedback.setup_cache import forget_setups, keep_setups_in  # noqa: E402
from common import (named_parts, part_parser, plan_values, recorded, save_json,  # noqa: E402
                    table_head)

FINER = {"forearm_housing_x3": 0.002, "forearm_housing_x8": 0.0005}  # tol_linear (file unit)


def retessellated(step: Path, tol_linear: float, name: str):
    """The STEP part tessellated again by OpenCASCADE (cascadio) with ``tol_linear``."""
    scene = trimesh.load_scene(str(step), file_type="step", tol_linear=tol_linear,
                               tol_angular=0.5)
    data = trimesh.exchange.stl.export_stl(trimesh.util.concatenate(scene.dump()))
    return load_part(data, file_type="stl", units="m", name=name)


def parts(names=None):
    """(name, Part, World or None, kind) for the samples, the CAD files and the finer ones."""
    from bench_cell import parts as cell_parts

    out = list(cell_parts(names))
    for name, tol in FINER.items():
        if names is None or name in names:
            out.append((name, retessellated(HERE / "cad" / "forearm_housing.step", tol, name),
                        None, "STEP, finer"))
    return out


def placement(name: str) -> dict:
    """The cell.* values bench_cell chose for ``name`` with the PUMA 560 (none if absent)."""
    rows = json.loads((HERE / "cell_results.json").read_text())
    base = name.split("_x")[0] if name in FINER else name
    for row in rows:
        if row["part"] == base and row["arm"] == "puma560" and "placement" in row:
            p = row["placement"]
            return {"cell.pose": p["pose"], "cell.turn_deg": p["turn_deg"],
                    "cell.offset_mm": tuple(p["offset_mm"])}
    return {}


def run(name, part, world, values, baseline=True) -> dict:
    from core.feedback.loop import FeedbackLoop
    from core.planning.coverage import coverage
    from core.planning.setcover import set_cover_viewpoints

    chosen = Settings.of({**(cell_defaults(world) if world is not None else {}), **values,
                          **placement(name)})
    if name in FINER:  # the pose the coarser file rests in (stable poses' order can change)
        base = placed_in_cell(load_part(HERE / "cad" / "forearm_housing.step"), None, chosen)
        placed = dataclasses.replace(part, placement=base.placement, cell=base.cell)
    else:
        placed = placed_in_cell(part, world, chosen)
    forget_setups(files=False)
    start = time.perf_counter()
    loop = FeedbackLoop(placed, world, chosen)
    setup_s = time.perf_counter() - start
    f0_views = len(loop.viewpoints)
    loop.run()
    plan_s = time.perf_counter() - start
    split = {key: round(sum(r.timing_s[key] for r in loop.records), 2)
             for key in ("gamma", "lambda", "g", "robot")}
    last, ev = loop.records[-1], loop.evaluation
    wanted = loop.measurable & loop.surf.expected
    row = {"part": name, "triangles": part.n_triangles,
           "bbox_mm": [round(float(v), 1) for v in part.bbox_mm], "f0_views": f0_views,
           "views": len(loop.scans), "coverage": round(last.coverage, 4),
           "measurable_share": round(loop.measurable_coverage, 4),
           "sensor_measurable_share": round(loop._share(loop.sensor_measurable), 4),
           "coverage_of_measurable": round(float(loop.surf.weight[wanted & ev.covered].sum()
                                                 / loop.surf.weight[wanted].sum()), 4),
           "Q": round(last.q, 4), "u": round(last.u, 4), "v_mm": round(last.v_mm, 4),
           "stop": loop.stop["reason"], "k": loop.stop["k"], "plan_s": round(plan_s, 2),
           "setup_s": round(setup_s, 2), "setup_robot_s": round(loop.setup_robot_s, 2), **split}
    if baseline:  # greedy set cover to our final plan's predicted coverage, same cell
        start = time.perf_counter()
        _, ours = coverage(loop.surf, loop.viewpoints, loop.ctx)
        views, reached = set_cover_viewpoints(loop.surf, loop.ctx, target=ours)
        row.update({"predicted_coverage": round(ours, 4), "set_cover_views": len(views),
                    "set_cover_coverage": round(reached, 4),
                    "set_cover_s": round(time.perf_counter() - start, 2)})
    return row


def table(rows) -> str:
    lines = table_head("| part | triangles | size mm | f0 | views | coverage | measurable | of "
                       "measurable | Q, stop | plan s (f0+meas / Γ / Λ / g_k; robot) | set "
                       "cover: views, coverage |")
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['part']} | error: {r['error']} |")
            continue
        size = " × ".join(f"{v:.0f}" for v in r["bbox_mm"])
        base = (f"{r['set_cover_views']}, {r['set_cover_coverage']:.3f} (ours "
                f"{r['predicted_coverage']:.3f})" if "set_cover_views" in r else "")
        lines.append(
            f"| {r['part']} | {r['triangles']:,} | {size} | {r['f0_views']} | {r['views']} | "
            f"{r['coverage']:.3f} | {r['measurable_share']:.3f} | "
            f"{r['coverage_of_measurable']:.3f} | {r['Q']:.4f}, {r['stop']} at k={r['k']} | "
            f"{r['plan_s']:.1f} ({r['setup_s']:.1f} / {r['gamma']:.1f} / {r['lambda']:.1f} / "
            f"{r['g']:.1f}; {r['setup_robot_s'] + r['robot']:.1f}) | {base} |")
    return "\n".join(lines)


def main(argv=None):
    parser = part_parser(__doc__, HERE / "real_results.json", max_iter=5,
                         out_help="the results' JSON file; - for none")
    parser.add_argument("--no-baseline", action="store_true", help="skip the set-cover baseline")
    args = parser.parse_args(argv)
    values = plan_values(args.resolution, args.max_iter)
    keep_setups_in(None)  # f0 and the measurable surface computed in each plan, timed there
    rows = [recorded(lambda: run(name, part, world, values, baseline=not args.no_baseline),
                     {"part": name}, kind)
            for name, part, world, kind in named_parts(parts, args.parts)]
    save_json(args.out, rows)
    print(table(rows))
    done = [r for r in rows if "error" not in r]
    if done:
        converged = sum(r["stop"] == "converged" for r in done)
        print(f"\nconverged within {args.max_iter}: {converged} of {len(done)}; coverage of the "
              f"measurable surface: median "
              f"{np.median([r['coverage_of_measurable'] for r in done]):.3f}")


if __name__ == "__main__":
    main()
