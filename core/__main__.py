"""Command line: ``python -m core parts | config | part PART``.

Exit 0 on success; exit 2 on bad input with one line on stderr starting ``error:``.
"""

from __future__ import annotations

import argparse
import json
import sys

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
    return parser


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
