"""Helpers shared by the benchmarks over the sample parts and the CAD files: their command
line, their planning values, their rows and results file, and their Markdown tables.

The benchmark puts the project root on ``sys.path`` before it imports this module.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from core import settings
from core.errors import InputError


def part_parser(doc: str, out: Path, max_iter: int | None = None,
                out_help: str | None = None) -> argparse.ArgumentParser:
    """A part benchmark's command line, described by the first line of ``doc``: ``--parts``,
    ``--resolution`` (320x256), ``--max-iter`` (only when ``max_iter``, its default, is given)
    and ``--out`` (default ``out``); the benchmark adds its own options to it."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--parts", help="comma-separated names (default: all)")
    parser.add_argument("--resolution", default="320x256")
    if max_iter is not None:
        parser.add_argument("--max-iter", type=int, default=max_iter)
    parser.add_argument("--out", default=str(out), help=out_help)
    return parser


def plan_values(resolution: str, max_iter: int, *more: str) -> dict:
    """The settings a part is planned with: the camera's ``resolution``, the loop's
    ``max_iter`` and any ``more`` ``key=value`` assignments."""
    return settings.parse_assignments([f"tc.resolution_px={resolution}",
                                       f"loop.max_iter={max_iter}", *more])


def named_parts(parts, names: str | None) -> list:
    """``parts()`` of the comma-separated ``names`` (the ``--parts`` option), or of all."""
    return parts(names.split(",") if names else None)


def recorded(run, row: dict, kind: str) -> dict:
    """The row ``run()`` returns, or ``row`` with the error when it raises an InputError (a
    part the cell cannot take: recorded, not hidden); ``kind`` set in it, and the row
    echoed to stderr as JSON."""
    try:
        result = run()
    except InputError as exc:
        result = {**row, "error": str(exc)}
    result["kind"] = kind
    print(json.dumps(result), file=sys.stderr, flush=True)
    return result


def save_json(out: str, data, end: str = "") -> None:
    """Write ``data`` as JSON (indent 1, then ``end``) to the file ``out``, unless it is ``-``."""
    if out != "-":
        Path(out).write_text(json.dumps(data, indent=1) + end)


def table_head(header: str) -> list[str]:
    """A Markdown table's header row and its separator row: one ``---`` per column."""
    return [header, "|" + "---|" * (header.count("|") - 1)]
