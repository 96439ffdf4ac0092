"""Patches of M by triangle normal: the first step of the bounding-box planner f0 (Fig 4)."""

from __future__ import annotations

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph


def normal_seeds(normals, weights, angle_deg: float) -> np.ndarray:
    """(k, 3) float: unit directions such that every normal lies within ``angle_deg`` of one.

    Greedy farthest-point cover of the normal sphere: the first seed is the area-weighted mean
    normal's nearest face normal; each next seed is the normal farthest from all seeds so far,
    until none is farther than the angle. k is small (a box gives 6; a gently curved panel 1).
    """
    normals = np.asarray(normals, float)
    cos_limit = np.cos(np.radians(angle_deg))
    mean = (normals * np.asarray(weights)[:, None]).sum(axis=0)
    start = int(np.argmax(normals @ mean)) if np.linalg.norm(mean) > 1e-9 else 0
    seeds = [normals[start]]
    best = normals @ seeds[0]
    while best.min() < cos_limit:  # one pass per seed; each pass vectorised over faces
        seeds.append(normals[int(np.argmin(best))])
        best = np.maximum(best, normals @ seeds[-1])
    return np.array(seeds)


def segment(mesh, angle_deg: float = 25.0, faces=None) -> list[np.ndarray]:
    """Split triangles into patches: connected over shared edges, normals near one direction.

    Each face goes to its nearest seed direction (:func:`normal_seeds`); a patch is a
    connected group of faces with the same seed, so every normal in a patch lies within
    ``angle_deg`` of that seed (and within 2·angle_deg of any other normal of the patch).

    Parameters
    ----------
    mesh : trimesh.Trimesh
    angle_deg : float
        The normal-cone half angle of a patch (deg).
    faces : (m,) int, optional
        Restrict to these faces (default: all).

    Returns
    -------
    list of (p,) int
        Face indices of each patch, largest area first.
    """
    faces = np.arange(len(mesh.faces)) if faces is None else np.asarray(faces)
    if len(faces) == 0:
        return []
    normals, area = mesh.face_normals[faces], mesh.area_faces[faces]
    seeds = normal_seeds(normals, area, angle_deg)
    label = np.argmax(normals @ seeds.T, axis=1)
    # adjacency restricted to the chosen faces with the same seed
    local = np.full(len(mesh.faces), -1)
    local[faces] = np.arange(len(faces))
    pairs = local[mesh.face_adjacency]
    keep = (pairs >= 0).all(axis=1)
    pairs = pairs[keep]
    pairs = pairs[label[pairs[:, 0]] == label[pairs[:, 1]]]
    graph = scipy.sparse.coo_matrix((np.ones(len(pairs)), pairs.T), shape=(len(faces),) * 2)
    _, component = scipy.sparse.csgraph.connected_components(graph, directed=False)
    order = np.argsort(component, kind="stable")
    groups = np.split(order, np.flatnonzero(np.diff(component[order])) + 1)
    groups.sort(key=lambda g: -area[g].sum())
    return [faces[g] for g in groups]
