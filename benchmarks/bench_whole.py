"""The whole part: the paper's cell against the same cell with a turntable and a second setup,
on the sample parts and the real CAD files of benchmarks/cad/, side by side in one run.

Per part, with the plan command's defaults (``python -m core plan PART``: the part at its
cell placement, the PUMA 560) at 320 x 256, ``loop.max_iter = 3``, seed 1:

- ``paper``: the default cell, one setup, no turntable. Coverage is of the surface above the
  table (the expected area), as report.json has always given it.
- ``whole``: ``cell.turntable=true`` (its plate ``--plate`` mm across) and ``cell.setups=2``:
  coverage, the share any admissible view could measure and the share the arm holds a view
  of, all of the whole surface of M; their ratio (the target: at least 0.95 on every part,
  median 0.98); every scanned view reachable and no move colliding; the plan's time against
  3 x its Γ time + 10 s; the second setup's registration against the truth's re-placement.
  A part the cell refuses with the work point its footprint needs is planned again there.

    .venv/bin/python benchmarks/bench_whole.py [--parts NAME,...] [--plate 800]
                                               [--resolution 320x256] [--max-iter 3]
                                               [--out FILE | --out -]

Writes benchmarks/whole_results.json (unless ``--out -``) and prints the Markdown table kept
in RESULTS.md.
"""

from __future__ import annotations

import json
import re
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
from core.errors import InputError  # noqa: E402
from core.feedback.setup_cache import forget_setups, keep_setups_in  # noqa: E402
from core.cli.report import plan_report  # noqa: E402
from core.model.samples import placed_in_cell  # noqa: E402
from common import named_parts, part_parser, plan_values, save_json, table_head  # noqa: E402
from core.settings import Settings  # noqa: E402


def parts(names=None):
    from bench_cell import parts as cell_parts

    return cell_parts(names)


def plan(part, world, values: dict, seed: int) -> dict:
    """One plan's figures: its report, its time and its Γ time (s), cold: f0 and the
    measurable surface computed, not read from an earlier plan's setup."""
    forget_setups(files=False)
    placed = placed_in_cell(part, world, Settings.of(values))
    start = time.perf_counter()
    report = plan_report(placed, world, values, seed=seed)
    seconds = time.perf_counter() - start
    gamma = sum(r["timing_s"]["gamma"] for r in report["iterations"])
    programs = [s["program"] for s in report.get("setups", [])] or [report["program"]]
    return {"coverage": report["coverage"],
            "sensor_measurable_coverage": report["sensor_measurable_coverage"],
            "measurable_coverage": report["measurable_coverage"],
            "expected_area_mm2": report.get("expected_area_mm2"),
            "reachable": all(v["reachable"] for v in report["viewpoints"]),
            "views": len(report["viewpoints"]),
            "colliding": sum(p["moves_colliding"] for p in programs),
            "unmeasured": {k: v["area_mm2"] for k, v in report["unmeasured"]["reasons"].items()},
            "registration": next((s["registration"]["against_truth"] for s in
                                  report.get("setups", []) if "registration" in s
                                  and "against_truth" in s["registration"]), None),
            "within_2u": report["error_map"].get("uncertainty", {}).get(
                "against_truth", {}).get("within_2u"),
            "setups": len(report.get("setups", [])) or 1,
            "table_angles": sorted({v.get("table_deg", 0.0) for v in report["viewpoints"]}),
            "plan_s": round(seconds, 2), "gamma_s": round(gamma, 2)}


def main(argv=None):
    parser = part_parser(__doc__, HERE / "whole_results.json", max_iter=3)
    parser.add_argument("--plate", type=float, default=800.0, help="turntable diameter (mm)")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)
    keep_setups_in(None)  # every plan computes its own (memory only, forgotten before each)
    cells = {"paper": plan_values(args.resolution, args.max_iter),
             "whole": plan_values(args.resolution, args.max_iter, "cell.turntable=true",
                                  f"cell.turntable_diameter_mm={args.plate:g}", "cell.setups=2")}
    rows = []
    for name, part, world, kind in named_parts(parts, args.parts):
        row = {"part": name, "kind": kind, "triangles": part.n_triangles,
               "bbox_mm": [round(float(v), 1) for v in part.bbox_mm]}
        for cell, values in cells.items():
            try:
                row[cell] = plan(part, world, values, args.seed)
            except InputError as exc:  # a part this cell cannot take: recorded, not hidden
                row[cell] = {"error": str(exc)}
                moved = re.search(r"cell\.work_point_mm = (\d+)x(\d+)", str(exc))
                if moved and cell == "whole":  # the message says where it fits: try there
                    point = {"cell.work_point_mm": (float(moved[1]), float(moved[2]))}
                    try:
                        row[cell] = {**plan(part, world, {**values, **point}, args.seed),
                                     "refused_first": str(exc),
                                     "work_point_mm": list(point["cell.work_point_mm"])}
                    except InputError as again:
                        row[cell]["then"] = str(again)
        rows.append(row)
        print(json.dumps(row), file=sys.stderr, flush=True)
    save_json(args.out, rows)
    print(*table_head("| part | kind | paper: coverage (of the surface above the table) | whole: "
                      "coverage (of all of M) | any view could | ratio | views, setups, table "
                      "angles | reached, colliding | setup 2 registration rms (mm), within 3σ | "
                      "map within 2u | plan s | 3 Γ + 10 s |"), sep="\n")
    ratios = []
    for r in rows:
        paper, whole = r["paper"], r["whole"]
        first = f"{paper['coverage']:.3f}" if "error" not in paper else "refused"
        if "error" in whole:
            print(f"| {r['part']} | {r['kind']} | {first} | error: {whole['error']} |")
            continue
        ratio = whole["coverage"] / max(whole["sensor_measurable_coverage"], 1e-9)
        ratios.append(ratio)
        reg = whole["registration"]
        moved = (f" (work point {whole['work_point_mm'][0]:g} mm out, as its refusal at 550 "
                 "said)" if "work_point_mm" in whole else "")
        print(f"| {r['part']}{moved} | {r['kind']} | {first} | {whole['coverage']:.3f} | "
              f"{whole['sensor_measurable_coverage']:.3f} | {ratio:.3f} | {whole['views']}, "
              f"{whole['setups']}, {len(whole['table_angles'])} | "
              f"{'all' if whole['reachable'] else 'NOT all'}, {whole['colliding']} | "
              + (f"{reg['rms_mm']:.3f}, {reg['within_3_sigma']:.2f}" if reg else "-")
              + f" | {whole['within_2u'] if whole['within_2u'] is not None else '-'} | "
              f"{whole['plan_s']:.1f} | {3 * whole['gamma_s'] + 10:.1f} |")
    if ratios:
        print(f"\nratio measured / measurable: min {min(ratios):.3f}, median "
              f"{statistics.median(ratios):.3f} over {len(ratios)} parts")


if __name__ == "__main__":
    main()
