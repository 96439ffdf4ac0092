"""The cycle time: the tour ordered by time against the tour ordered by joint travel, and the
modelled cycle time against a step-by-step simulation of the same profiles, side by side on
the sample parts and the real CAD files of benchmarks/cad/.

Per part, the plan command's defaults (the part at its cell placement, the PUMA 560) at
320 x 256, ``loop.max_iter = 2``, seed 1; then the plan's program built twice from the same
views and reaches (:func:`core.robot.program.robot_program`): its tour ordered by joint travel (as
before the cycle time) and by the moves' time (as ``plan`` orders it now), each move checked
and timed (:func:`core.robot.program.timed`). The time-ordered program's ``cycle_time_s`` is set
beside the sum of its legs simulated in 1 ms steps
(:func:`core.robot.cycle_time.simulated_leg_time_s`) plus its table turns, settling and exposures
(the target: within 10 %).

    .venv/bin/python benchmarks/bench_cycle.py [--parts NAME,...] [--resolution 320x256]
                                               [--out FILE | --out -]

Writes benchmarks/cycle_results.json (unless ``--out -``) and prints the Markdown table kept
in RESULTS.md.
"""

from __future__ import annotations

import statistics
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
from core.robot.cycle_time import simulated_leg_time_s  # noqa: E402
from core.feedback.loop import FeedbackLoop  # noqa: E402
from core.robot.program import robot_program, timed  # noqa: E402
from core.cli.report import loop_limits  # noqa: E402
from core.model.samples import placed_in_cell  # noqa: E402
from common import named_parts, part_parser, plan_values, save_json, table_head  # noqa: E402
from core.settings import Settings  # noqa: E402


def simulated_s(program: dict, limits) -> float:
    """The program's time with every arm leg simulated step by step; the table's turns,
    settling and exposures as the program states them."""
    targets, total = program["targets"], 0.0
    for move in program["moves"]:
        chain = [targets[move["from"]]["joints_deg"], *move["via_deg"],
                 targets[move["to"]]["joints_deg"]]
        total += sum(simulated_leg_time_s(p, q, limits.speed_deg_s, limits.accel_deg_s2)
                     for p, q in zip(chain, chain[1:]))
    parts = program["cycle_time"]
    return total + parts["turns_s"] + parts["settle_s"] + parts["exposure_s"]


def run(name, part, world, values: dict, seed: int) -> dict:
    placed = placed_in_cell(part, world, Settings.of(values))
    loop = FeedbackLoop(placed, world, Settings.of(values), seed=seed)
    loop.run()
    limits = loop_limits(loop)
    reaches = [loop.reach(v) for v in loop.viewpoints]
    table_z = placed.cell["table_z_mm"] if placed.cell else None
    programs = {order: timed(robot_program(loop.viewpoints, reaches, loop.robot, loop.surf.mesh,
                                           table_z, placed.placement, loop.turntable,
                                           limits if order == "time" else None),
                             limits, loop.sensor)
                for order in ("travel", "time")}
    by_time, by_travel = programs["time"], programs["travel"]
    simulated = simulated_s(by_time, limits)
    return {"part": name, "targets": len(by_time["targets"]),
            "travel_ordered_s": by_travel["cycle_time_s"],
            "time_ordered_s": by_time["cycle_time_s"],
            "saving": round(1 - by_time["cycle_time_s"] / by_travel["cycle_time_s"], 4)
            if by_travel["cycle_time_s"] else 0.0,
            "moves_via": [by_travel["moves_via"], by_time["moves_via"]],
            "parts_s": {k: by_time["cycle_time"][k] for k in
                        ("moves_s", "turns_s", "settle_s", "exposure_s")},
            "simulated_s": round(simulated, 3),
            "model_vs_simulated": round(by_time["cycle_time_s"] / simulated, 4)
            if simulated else 1.0}


def table(rows) -> str:
    lines = table_head("| part | targets | by joint travel (s) | by time (s) | saving | moves "
                       "via (travel → time) | moves / settle / exposure (s) | simulated (s) | "
                       "model ÷ simulated |")
    for r in rows:
        p = r["parts_s"]
        lines.append(f"| {r['part']} | {r['targets']} | {r['travel_ordered_s']:.1f} | "
                     f"{r['time_ordered_s']:.1f} | {r['saving']:.1%} | "
                     f"{r['moves_via'][0]} → {r['moves_via'][1]} | {p['moves_s']:.1f} / "
                     f"{p['settle_s']:.1f} / {p['exposure_s']:.1f} | {r['simulated_s']:.1f} | "
                     f"{r['model_vs_simulated']:.4f} |")
    savings = [r["saving"] for r in rows]
    lines.append(f"\nTime-ordered no slower on {sum(s >= 0 for s in savings)} of {len(rows)} "
                 f"parts; median saving {statistics.median(savings):.1%}, largest "
                 f"{max(savings):.1%}; model ÷ simulated "
                 f"{min(r['model_vs_simulated'] for r in rows):.4f}–"
                 f"{max(r['model_vs_simulated'] for r in rows):.4f}.")
    return "\n".join(lines)


def main(argv=None):
    from bench_cell import parts

    args = part_parser(__doc__, HERE / "cycle_results.json").parse_args(argv)
    values = plan_values(args.resolution, 2)
    rows = []
    for name, part, world, _ in named_parts(parts, args.parts):
        rows.append(run(name, part, world, values, seed=1))
        r = rows[-1]
        print(f"{name}: {r['targets']} targets, {r['travel_ordered_s']:.1f} s by travel, "
              f"{r['time_ordered_s']:.1f} s by time, model/sim {r['model_vs_simulated']:.4f}",
              file=sys.stderr, flush=True)
    save_json(args.out, rows, end="\n")
    print(table(rows))


if __name__ == "__main__":
    main()
