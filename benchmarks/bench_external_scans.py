"""Scans from outside the loop: each plan's scans written to a scans folder and read back.

Per part, the simulator is the outside sensor: the plan runs in process with its scans saved
(:class:`core.cli.scan_folder.ScanWriter`, as ``plan --save-scans`` does), then a loop that knows
M alone reads them back and steps on them round by round (:func:`core.cli.scan_folder.replay`'s
path, as ``python -m core loop`` does). Printed per part: in-process against read-back
coverage and Q at the last k, their largest difference over every k, whether g_k's next
views after each round are the plan's own (bit for bit), and the same folder stripped to
points alone (no σ, normals or cause maps): its coverage and Q, and its measured σ over the
sensor's (medians over the scans). The parts: the four samples, two real CAD files of
benchmarks/cad/ (the featuretype block STL in inches, the bed plate STEP) at the default cell
placement, and the four samples on the turntable (``cell.turntable=true``; the views held at
another table angle are written in the base frame as the table stood), and the pillar and the
plate with the paper's v_k (``loop.v_definition=paper``: g_k adds views for several rounds).

    .venv/bin/python benchmarks/bench_external_scans.py [--parts NAME,...] [--max-iter 3]
                                                        [--resolution 320x256] [--no-turntable]

Prints the Markdown table kept in RESULTS.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import traceback
from pathlib import Path

import numpy as np
import open3d as o3d

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
from core.cli import scan_folder  # noqa: E402
from core import settings  # noqa: E402
from core.cli.export import write_points  # noqa: E402
from core.feedback.loop import FeedbackLoop  # noqa: E402
from core.model.samples import resolve_part, sample_names  # noqa: E402
from core.settings import Settings  # noqa: E402

CAD = [("benchmarks/cad/featuretype_block_in.stl", "in"),
       ("benchmarks/cad/bed_plate_250.step", None)]  # an STL in inches, a STEP


def same_view(a, b) -> bool:
    return (np.array_equal(a.position, b.position) and np.array_equal(a.direction, b.direction)
            and np.array_equal(a.up, b.up)
            and (a.shots, a.standoff_mm, a.cause, a.k, a.table_deg)
            == (b.shots, b.standoff_mm, b.cause, b.k, b.table_deg))


def points_only(folder: Path, to: Path) -> Path:
    """The folder as a sensor of points alone writes it (x, y, z; no σ, normals, causes)."""
    header = json.loads((folder / "scans.json").read_text())
    to.mkdir()
    for record in header["scans"]:
        cloud = o3d.t.io.read_point_cloud(str(folder / record["file"]))
        write_points(to / record["file"], cloud.point.positions.numpy(), dtype=np.float64)
        record["causes"] = None
    (to / "scans.json").write_text(json.dumps(header))
    return to


def read_back(spec, units, folder: Path, seed: int):
    """The loop on the folder's scans, round by round: (loop, what was read, next views after
    each round)."""
    header, values = scan_folder.read_header(folder)
    part, _ = resolve_part(spec, units, Settings.of(values))
    scan_folder.check_part(header, part)
    read = scan_folder.read_scans(folder, header, values, part)
    loop = FeedbackLoop(part, None, Settings.of(values), seed=seed)
    nexts = []
    for scans in read.rounds:
        if loop.stop is not None:
            break
        loop.step(scans)
        nexts.append(loop.pending)
    return loop, read, nexts


def run(spec, units, extra, values, seed, work: Path, label: str = "") -> dict:
    part, world = resolve_part(spec, units, Settings.of({**values, **extra}))
    start = time.perf_counter()
    made = FeedbackLoop(part, world, Settings.of({**values, **extra}), seed=seed)
    writer = scan_folder.ScanWriter(work / "scans", made, spec, units)
    (work / "scans").mkdir()
    made.run(measured=writer.add)
    writer.close()
    plan_s = time.perf_counter() - start
    start = time.perf_counter()
    loop, _, nexts = read_back(spec, units, work / "scans", seed)
    read_s = time.perf_counter() - start
    pairs = list(zip(made.records, loop.records))
    views_match = len(loop.records) == len(made.records) and all(
        len(after) == sum(v.k == k + 1 for v in made.viewpoints)
        and all(same_view(a, b) for a, b in zip(after, [v for v in made.viewpoints
                                                        if v.k == k + 1]))
        for k, after in enumerate(nexts))
    bare, read, _ = read_back(spec, units, points_only(work / "scans", work / "bare"), seed)
    sensor = [np.median(s.sigma_normal_mm) for s in made.scans]  # aligned: σ moves not
    measured = [line["median_sigma_mm"] for line in read.summary]
    return {"part": Path(spec).stem + (f" ({label})" if label else ""),
            "views": len(made.scans), "k": made.stop["k"], "stop": made.stop["reason"],
            "turned": sum(bool(v.table_deg) for v in made.viewpoints),
            "coverage": made.records[-1].coverage, "Q": made.records[-1].q,
            "read_coverage": loop.records[-1].coverage, "read_Q": loop.records[-1].q,
            "d_coverage": max(abs(a.coverage - b.coverage) for a, b in pairs),
            "d_Q": max(abs(a.q - b.q) for a, b in pairs),
            "same_stop": loop.stop == made.stop, "views_match": views_match,
            "bare_coverage": bare.records[-1].coverage, "bare_Q": bare.records[-1].q,
            "bare_stop": bare.stop, "sigma_ratio": float(np.median(np.divide(measured, sensor))),
            "plan_s": plan_s, "read_s": read_s}


def table(rows) -> str:
    lines = ["| part | views, stop | table-turned views | in process: coverage, Q | read back: "
             "coverage, Q | largest Δ over k: coverage, Q | next views, stop the same | points "
             "alone: coverage, Q | measured σ / sensor σ | plan s / read-back s |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['part']} | error: {r['error']} |")
            continue
        lines.append(
            f"| {r['part']} | {r['views']}, {r['stop']} at k={r['k']} | {r['turned']} | "
            f"{r['coverage']:.4f}, {r['Q']:.4f} | {r['read_coverage']:.4f}, {r['read_Q']:.4f} | "
            f"{r['d_coverage']:.1e}, {r['d_Q']:.1e} | "
            f"{'yes' if r['views_match'] and r['same_stop'] else 'NO'} | "
            f"{r['bare_coverage']:.4f}, {r['bare_Q']:.4f} | {r['sigma_ratio']:.2f} | "
            f"{r['plan_s']:.1f} / {r['read_s']:.1f} |")
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--parts", help="comma-separated names (default: all)")
    parser.add_argument("--max-iter", type=int, default=3)
    parser.add_argument("--resolution", default="320x256")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--no-turntable", action="store_true",
                        help="skip the samples on the turntable")
    args = parser.parse_args(argv)
    values = settings.parse_assignments([f"tc.resolution_px={args.resolution}",
                                         f"loop.max_iter={args.max_iter}"])
    turntable = settings.parse_assignments(["cell.turntable=true"])
    paper = settings.parse_assignments(["loop.v_definition=paper"])
    plans = [(name, None, {}, "") for name in sample_names()] + [(s, u, {}, "") for s, u in CAD]
    if not args.no_turntable:
        plans += [(name, None, turntable, "turntable") for name in sample_names()]
    # the paper's v_k: g_k goes on adding views for several rounds, each one checked
    plans += [(name, None, paper, "paper v_k") for name in ("pillar", "two_tone_plate")]
    wanted = None if not args.parts else set(args.parts.split(","))
    rows = []
    for spec, units, extra, label in plans:
        if wanted is not None and Path(spec).stem not in wanted:
            continue
        with tempfile.TemporaryDirectory() as folder:
            try:
                row = run(str(HERE.parent / spec) if "/" in spec else spec, units, extra,
                          values, args.seed, Path(folder), label)
            except Exception as exc:  # noqa: BLE001 - recorded in the table, not hidden
                traceback.print_exc()
                row = {"part": Path(spec).stem, "error": f"{type(exc).__name__}: {exc}"}
        rows.append(row)
        print(json.dumps(row, default=str), file=sys.stderr, flush=True)
    print(table(rows))


if __name__ == "__main__":
    main()
