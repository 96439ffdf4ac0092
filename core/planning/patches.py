"""Patches of M by triangle normal: the first step of the bounding-box planner f0 (Fig 4)."""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph


def ring_directions(angle_deg: float, azimuth_deg: float = 0.0) -> np.ndarray:
    """(k, 3) float: unit directions in rings of latitude about +z, such that every direction
    of the sphere lies within ``angle_deg`` of one; the rings' first directions at azimuth
    ``azimuth_deg``.

    Rings every Δ of polar angle, each with the fewest directions its circumference needs;
    Δ and the spacing shrink until the cover holds (checked on a fine Fibonacci lattice).

    >>> len(ring_directions(35.0))
    19
    """
    lattice = _fibonacci(4000)
    for shrink in np.linspace(0.95, 0.5, 10):  # the first that covers (usually the first few)
        step = 2 * angle_deg * shrink
        rings = max(1, math.ceil(180.0 / step))
        out = []
        for polar in np.radians(np.linspace(0.0, 180.0, rings + 1)):
            count = max(1, math.ceil(360.0 * math.sin(polar) / step - 1e-9))
            phi = np.radians(azimuth_deg) + np.arange(count) * 2 * math.pi / count
            out.append(np.column_stack([np.sin(polar) * np.cos(phi), np.sin(polar) * np.sin(phi),
                                        np.full(count, math.cos(polar))]))
        out = np.vstack(out)
        if (lattice @ out.T).max(axis=1).min() >= math.cos(math.radians(angle_deg)):
            return out
    raise AssertionError("ring directions did not cover the sphere")  # 0.5 always covers


def _fibonacci(count: int) -> np.ndarray:
    """(count, 3) float: unit directions spread evenly over the sphere."""
    i = np.arange(count) + 0.5
    z = 1 - 2 * i / count
    phi = np.pi * (1 + 5 ** 0.5) * i
    r = np.sqrt(1 - z ** 2)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def main_azimuth_deg(normals, weights) -> float:
    """The azimuth (deg) of the part's dominant wall direction, or 0 where it has none.

    The area of the faces within 45° of horizontal is binned by azimuth in 1° bins. Where,
    smoothed over ±15°, its largest value is not 1.5× its mean (a turned part's walls face
    every way), there is no dominant wall and the answer is 0, so the seeds do not follow
    the tessellation's facets; else it is the peak smoothed over ±3°.
    """
    normals = np.asarray(normals, float)
    wall = np.abs(normals[:, 2]) < math.sqrt(0.5)
    if not wall.any():
        return 0.0
    azimuth = np.degrees(np.arctan2(normals[wall, 1], normals[wall, 0])) % 360.0
    area = np.bincount(azimuth.astype(int) % 360, np.asarray(weights, float)[wall], 360)
    wide = sum(np.roll(area, shift) for shift in range(-15, 16))
    if wide.max() < 1.5 * wide.mean():
        return 0.0
    narrow = sum(np.roll(area, shift) for shift in range(-3, 4))
    return float(np.argmax(narrow)) + 0.5


def normal_seeds(normals, weights, angle_deg: float) -> np.ndarray:
    """(k, 3) float: unit directions such that every normal lies within ``angle_deg`` of one.

    A fixed cover of the sphere in rings about the cell's up (:func:`ring_directions`),
    turned so that one seed faces the part's dominant wall direction where it has one
    (:func:`main_azimuth_deg`), keeping the seeds some normal is nearest to. Fixed rather
    than fitted to the normals, the seeds of a curved face do not change when it is
    tessellated finer; k is small (a box gives 6, a gently curved panel 1).
    """
    normals = np.asarray(normals, float)
    seeds = ring_directions(angle_deg, main_azimuth_deg(normals, weights))
    used = np.unique(np.argmax(normals @ seeds.T, axis=1))
    return seeds[used]


def direction_groups(normals, weights, angle_deg: float, graph=None) -> list[np.ndarray]:
    """Items (faces or samples) grouped by direction: each goes to its nearest seed
    (:func:`normal_seeds`), so every normal of a group lies within ``angle_deg`` of its seed;
    with ``graph`` ((m, m) sparse adjacency of the items), each group split into its
    connected parts.

    Parameters
    ----------
    normals : (m, 3) float
    weights : (m,) float
        Area of each item (mm²).
    angle_deg : float
    graph : scipy.sparse matrix, optional

    Returns
    -------
    list of (p,) int
        Item indices of each group, largest area first.
    """
    normals, weights = np.asarray(normals, float), np.asarray(weights, float)
    if len(normals) == 0:
        return []
    seeds = normal_seeds(normals, weights, angle_deg)
    label = np.argmax(normals @ seeds.T, axis=1)
    if graph is not None:  # the same seed and connected
        graph = scipy.sparse.coo_matrix(graph)
        same = label[graph.row] == label[graph.col]
        graph = scipy.sparse.coo_matrix((np.ones(same.sum()), (graph.row[same], graph.col[same])),
                                        shape=(len(label),) * 2)
        _, label = scipy.sparse.csgraph.connected_components(graph, directed=False)
    order = np.argsort(label, kind="stable")
    groups = np.split(order, np.flatnonzero(np.diff(label[order])) + 1)
    groups.sort(key=lambda g: -weights[g].sum())
    return groups


def segment(mesh, angle_deg: float = 25.0, faces=None, connected: bool = True) -> list[np.ndarray]:
    """Split triangles into patches: normals near one direction, connected over shared edges
    (:func:`direction_groups` of the faces, with the face adjacency).

    Parameters
    ----------
    mesh : trimesh.Trimesh
    angle_deg : float
        The normal-cone half angle of a patch (deg).
    faces : (m,) int, optional
        Restrict to these faces (default: all).
    connected : bool
        Split each direction's faces into connected groups (default) or keep them as one.

    Returns
    -------
    list of (p,) int
        Face indices of each patch, largest area first.
    """
    faces = np.arange(len(mesh.faces)) if faces is None else np.asarray(faces)
    if len(faces) == 0:
        return []
    graph = None
    if connected:  # adjacency restricted to the chosen faces
        local = np.full(len(mesh.faces), -1)
        local[faces] = np.arange(len(faces))
        pairs = local[mesh.face_adjacency]
        pairs = pairs[(pairs >= 0).all(axis=1)]
        graph = scipy.sparse.coo_matrix((np.ones(len(pairs)), pairs.T), shape=(len(faces),) * 2)
    groups = direction_groups(mesh.face_normals[faces], mesh.area_faces[faces], angle_deg, graph)
    return [faces[g] for g in groups]
