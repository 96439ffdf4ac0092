"""Generate the sample parts: a CAD mesh (binary STL, mm) and a world description (JSON) each.

Run ``python sample_parts/generate.py`` from the project root; the output is deterministic, and
a test checks that the committed files are what this script writes.

- pillar: a stamped hat-section pillar, curved, with flanges and holes; left side proud.
- step_block: a stepped block with a deep pocket (self-occlusion, shadows).
- glossy_dome: a polished spherical dome (glossy spots).
- two_tone_plate: a flat plate painted dark and light (low contrast).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import trimesh

HERE = Path(__file__).resolve().parent

# Materials (Phong, Eqn 2.11, with the specular lobe energy-normalised by (n + 2)/2 in Γ).
# Bare sheet steel is bright with a sharp lobe that saturates in spots; a polished dome has
# little diffuse light and a strong lobe; machined aluminium is satin; paints are matte.
STEEL = {"ka": 0.1, "kd": 0.45, "ks": 0.25, "n": 300.0, "albedo": 0.75}
POLISHED = {"ka": 0.1, "kd": 0.15, "ks": 0.8, "n": 300.0, "albedo": 0.9}
MACHINED = {"ka": 0.1, "kd": 0.6, "ks": 0.15, "n": 20.0, "albedo": 0.7}
LIGHT_PAINT = {"ka": 0.1, "kd": 0.8, "ks": 0.02, "n": 5.0, "albedo": 0.85}
DARK_PAINT = {"ka": 0.1, "kd": 0.8, "ks": 0.02, "n": 5.0, "albedo": 0.06}
# On a table in front of the robot, 500 mm below the shoulder (PUMA 560 without pedestal).
CELL = {"translation_mm": [550.0, 0.0, -500.0], "rotation_deg_xyz": [0.0, 0.0, 0.0]}


def _spec(name, description, demonstrates, materials, deviation=(), placement=CELL):
    """A sample's world description, in the JSON's key order: its name, what it is and what it
    demonstrates, its mesh ``NAME.stl``, its materials, deviations and placement."""
    return {"name": name, "description": description, "demonstrates": demonstrates,
            "mesh": f"{name}.stl", "materials": materials, "deviation": list(deviation),
            "placement": placement}


def _hat_profile(height):
    """(m, 2) float: the pillar's hat section (y, z) in mm, flange to flange, bends rounded."""
    corners = np.array([[-100.0, 0], [-70, 0], [-40, height], [40, height], [70, 0], [100, 0]])
    # intervals per straight run (flange, wall, top, wall, flange); two per rounded bend
    runs, radius, points = (3, 4, 6, 4, 3), 8.0, []
    starts, ends = [corners[0]], []
    for k in range(1, 5):  # cut each bend back by the fillet size along both legs
        a, b, c = corners[k - 1], corners[k], corners[k + 1]
        ends.append(b + (a - b) / np.linalg.norm(a - b) * radius)
        starts.append(b + (c - b) / np.linalg.norm(c - b) * radius)
    ends.append(corners[5])
    for k, n in enumerate(runs):
        seg = starts[k] + np.linspace(0, 1, n + 1)[:, None] * (ends[k] - starts[k])
        points.extend(seg if k == 0 else seg[1:])
        if k < 4:  # a quadratic Bézier through the bend, two intervals
            t = np.array([0.5, 1.0])[:, None]
            b = corners[k + 1]
            points.extend((1 - t) ** 2 * ends[k] + 2 * (1 - t) * t * b + t ** 2 * starts[k + 1])
    return np.array(points), np.cumsum(runs) + 2 * np.arange(1, 6)


def pillar():
    """An automotive pillar-like stamped hat section (about 2,700 triangles, 560 mm long).

    Swept along x over an arch (40 mm sag), its section height tapering from 70 mm (left, x<0)
    to 50 mm (right); holes in the top and the flanges. An open sheet: normals point to the
    outside of the hat, the side the sensor measures.
    """
    n_s, length = 48, 560.0
    s = np.linspace(-length / 2, length / 2, n_s + 1)
    height = 60.0 - 10.0 * s / (length / 2)
    arch = 40.0 * (1 - (s / (length / 2)) ** 2)
    profiles = [_hat_profile(h)[0] for h in height]
    _, run_ends = _hat_profile(60.0)
    n_u = len(profiles[0]) - 1
    grid = np.array([[[s[j], y, z + arch[j]] for y, z in prof] for j, prof in enumerate(profiles)])
    vertices = grid.reshape(-1, 3)  # vertex (j, i) at j * (n_u + 1) + i

    def node(i, j):
        return j * (n_u + 1) + i

    top0 = run_ends[1]  # first node of the top run
    flange_left, flange_right = 0, run_ends[3] + 1  # first nodes of the flanges' hole blocks
    holes = [(top0 + 1, j) for j in (8, 23, 38)] + [(flange_left + 1, 14), (flange_right, 33)]
    cut = np.zeros((n_u, n_s), bool)
    for i0, j0 in holes:
        cut[i0:i0 + 2, j0:j0 + 2] = True

    i, j = np.nonzero(~cut)
    a, b, c, d = node(i, j), node(i + 1, j), node(i + 1, j + 1), node(i, j + 1)
    faces = [np.column_stack([a, c, b]), np.column_stack([a, d, c])]
    for i0, j0 in holes:  # a ring of 24 triangles from the 2x2 cell block's rim to a circle
        rim = [node(i0 + di, j0 + dj) for di, dj in
               [(0, 0), (1, 0), (2, 0), (2, 1), (2, 2), (1, 2), (0, 2), (0, 1)]]
        centre = vertices[node(i0 + 1, j0 + 1)]
        # the circle lies in the block's plane, radius 0.4 of its smaller half-size
        e_u = vertices[node(i0 + 2, j0 + 1)] - vertices[node(i0, j0 + 1)]
        e_s = vertices[node(i0 + 1, j0 + 2)] - vertices[node(i0 + 1, j0)]
        radius = 0.4 * min(np.linalg.norm(e_u), np.linalg.norm(e_s))
        e_u, e_s = e_u / np.linalg.norm(e_u), e_s / np.linalg.norm(e_s)
        offsets = vertices[rim] - centre
        angle = np.arctan2(offsets @ e_s, offsets @ e_u)
        half = angle + 0.5 * ((np.roll(angle, -1) - angle + np.pi) % (2 * np.pi) - np.pi)
        phis = np.column_stack([angle, half]).ravel()
        circle = centre + radius * (np.cos(phis)[:, None] * e_u + np.sin(phis)[:, None] * e_s)
        first = len(vertices)
        vertices = np.vstack([vertices, circle])
        k = np.arange(8)
        p, q = np.array(rim), np.roll(rim, -1)
        c0, c1, c2 = first + 2 * k, first + 2 * k + 1, first + (2 * k + 2) % 16
        # wound like the grid cells above (clockwise in u, s)
        faces += [np.column_stack([p, c1, q]), np.column_stack([p, c0, c1]),
                  np.column_stack([q, c1, c2])]
    faces = np.vstack(faces)
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    top = mesh.triangles_center[:, 2] > arch.max() + 40
    if mesh.face_normals[top, 2].mean() < 0:  # wound so that the top faces up
        mesh = trimesh.Trimesh(vertices, faces[:, ::-1], process=False)
    spec = _spec(
        "pillar", "stamped sheet-metal pillar, hat section with flanges and five holes",
        "the paper's m32510 case: glossy bare steel, curved, a proud left side",
        [{"name": "bare steel", "material": STEEL}],
        # the left side (x < 0) is squeezed up: +0.4 mm at the left end, none past x = -20 mm
        [{"type": "ramp", "axis": [1, 0, 0], "full_at_mm": -250.0, "zero_at_mm": -20.0,
          "amplitude_mm": 0.4}],
        {"translation_mm": [550.0, 0.0, -500.0], "rotation_deg_xyz": [0, 0, 90]})
    return mesh, spec


def step_block():
    """A stepped block (240 x 160 mm, steps at 60, 85 and 110 mm) with a 45 mm deep pocket."""
    def box(lo, hi):
        lo, hi = np.array(lo, float), np.array(hi, float)
        return trimesh.creation.box(hi - lo, trimesh.transformations.translation_matrix(
            (lo + hi) / 2))

    solid = trimesh.boolean.union([box((-120, -80, 0), (120, 80, 60)),
                                   box((-120, -80, 0), (-40, 80, 110)),
                                   box((-40, -80, 0), (-15, 80, 85))], engine="manifold")
    mesh = trimesh.boolean.difference([solid, box((10, -35, 15), (80, 35, 61))],
                                      engine="manifold")
    spec = _spec("step_block", "machined block with three steps and a 70 x 70 x 45 mm pocket",
                 "self-occlusion: walls and the pocket shadow the projector",
                 [{"name": "machined aluminium", "material": MACHINED}])
    return mesh, spec


def glossy_dome():
    """A shallow polished spherical cap, 240 mm across and 30 mm high, on the table: one view
    from above sees all of it (its foot slopes 28°), and glares where the cap mirrors the
    projector into the camera."""
    base_radius, height = 120.0, 30.0
    sphere = (base_radius ** 2 + height ** 2) / (2 * height)
    angle = np.linspace(0, np.arcsin(base_radius / sphere), 25)
    cap = np.column_stack([sphere * np.sin(angle), sphere * np.cos(angle) - sphere + height])
    profile = np.vstack([cap, [[0.0, 0.0]]])  # the cap's foot, then across its flat base
    # revolve wants the profile ending on the axis at both ends, going round counter-clockwise
    mesh = trimesh.creation.revolve(profile[::-1], sections=64)
    spec = _spec("glossy_dome", "shallow polished steel dome, 240 mm across and 30 mm high",
                 "glossy spots: specular glare where the projector mirrors into the camera",
                 [{"name": "polished steel", "material": POLISHED}],
                 [{"type": "gaussian", "center_mm": [45.0, 20.0, 25.0], "sigma_mm": 15.0,
                   "amplitude_mm": -0.15}])
    return mesh, spec


def two_tone_plate():
    """A flat 300 x 200 x 8 mm plate, its left half painted dark and its right half light."""
    mesh = trimesh.creation.box((300.0, 200.0, 8.0))
    mesh.apply_translation([0, 0, 4.0])
    spec = _spec("two_tone_plate",
                 "flat plate, dark paint on the left half, light paint on the right",
                 "low contrast: dark paint weakens fringe modulation and raises noise",
                 [{"name": "light paint", "material": LIGHT_PAINT},
                  {"name": "dark paint", "material": DARK_PAINT,
                   "region": {"type": "halfspace", "point_mm": [0, 0, 0], "normal": [-1, 0, 0]}}])
    return mesh, spec


SAMPLES = {"pillar": pillar, "step_block": step_block, "glossy_dome": glossy_dome,
           "two_tone_plate": two_tone_plate}


def generate(out_dir: Path = HERE) -> dict[str, Path]:
    """Write every sample's STL and JSON into ``out_dir``; return the STL paths by name."""
    paths = {}
    for name, make in SAMPLES.items():
        mesh, spec = make()
        paths[name] = out_dir / f"{name}.stl"
        mesh.export(paths[name], file_type="stl")
        (out_dir / f"{name}.json").write_text(json.dumps(spec, indent=2) + "\n")
    return paths


if __name__ == "__main__":
    for name, path in generate().items():
        print(f"{name}: {path.name}")
