"""The sample parts of ``sample_parts/``: a CAD mesh and a world description each."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

from core.errors import InputError
from core.model.part import Part, load_part
from core.model.world import World, load_world
from core.settings import Settings, build

SAMPLE_DIR = Path(__file__).resolve().parents[2] / "sample_parts"


def sample_names() -> list[str]:
    """Names of the sample parts, in the order they are shown."""
    order = ["pillar", "step_block", "glossy_dome", "two_tone_plate"]
    found = {p.stem for p in SAMPLE_DIR.glob("*.json")}
    return [n for n in order if n in found] + sorted(found - set(order))


def load_sample(name: str) -> tuple[Part, World]:
    """The sample part ``name`` (placed in the cell as its world says) and its world."""
    if name not in sample_names():
        raise InputError(f"no sample part {name!r}; the samples are {', '.join(sample_names())}")
    world = load_world(SAMPLE_DIR / f"{name}.json")
    mesh_file = json.loads((SAMPLE_DIR / f"{name}.json").read_text())["mesh"]
    part = load_part(SAMPLE_DIR / mesh_file, units="mm", name=name, placement=world.placement)
    return dataclasses.replace(part, source=f"sample_parts/{mesh_file}"), world


def cell_defaults(world: World) -> dict:
    """The ``cell.*`` values that put a sample where its world file says (its table height,
    work point and turn); a user's own ``cell.*`` settings go over them."""
    matrix = world.placement
    turn = math.degrees(math.atan2(matrix[1, 0], matrix[0, 0]))
    return {"cell.table_z_mm": float(matrix[2, 3]),
            "cell.work_point_mm": (float(matrix[0, 3]), float(matrix[1, 3])),
            "cell.turn_deg": round(turn, 9)}


def placed_in_cell(part: Part, world: World | None, chosen: Settings | None = None) -> Part:
    """``part`` at its cell placement (:func:`core.model.cell.place`) under the ``chosen``
    settings' ``cell.*`` given, over a sample's own defaults."""
    from core.model.cell import place

    given = chosen.given if chosen is not None else {}
    defaults = cell_defaults(world) if world is not None and part.source.startswith(
        "sample_parts/") else {}
    return place(part, build("cell", {**defaults, **given}))


def resolve_part(spec: str, units: str | None = None,
                 chosen: Settings | None = None) -> tuple[Part, World | None]:
    """A part from a sample name or a mesh file path, placed in the cell by the ``chosen``
    settings' ``cell.*``; a file has no world (no known truth)."""
    if spec in sample_names() and not Path(spec).suffix:
        if units not in (None, "mm"):
            raise InputError(f"sample part {spec} is in mm; drop --units {units}")
        part, world = load_sample(spec)
    elif not Path(spec).suffix and not Path(spec).exists():
        raise InputError(f"{spec!r} is neither a sample part ({', '.join(sample_names())}) nor "
                         "a mesh file path")
    else:
        part, world = load_part(spec, units=units), None
    return placed_in_cell(part, world, chosen), world


def parts_table() -> str:
    """One line per sample part: name, triangles, size (mm) and what it demonstrates."""
    rows = []
    for name in sample_names():
        part, world = load_sample(name)
        x, y, z = part.bbox_mm
        rows.append((name, f"{part.n_triangles:,}", f"{x:.0f} x {y:.0f} x {z:.0f}",
                     world.demonstrates))
    widths = [max(len(r[i]) for r in rows + [("part", "triangles", "size mm")]) for i in range(3)]
    head = ("part", "triangles", "size mm", "demonstrates")
    return "\n".join(f"{a:<{widths[0]}}  {b:>{widths[1]}}  {c:<{widths[2]}}  {d}"
                     for a, b, c, d in [head] + rows)
