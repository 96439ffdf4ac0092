"""Setups: the part turned over onto another resting pose for a second plan, so that what one
placement cannot show (the face it rests on, what the arm cannot reach) is measured, and the
setups' results fused in the part's own frame.

An operator re-places the part by hand, so the second setup's part stands a few mm and
degrees from where its plan expects it (``world.setup_error_mm``, ``world.setup_error_deg``:
the truth, which only Γ reads). The second loop registers its first scans onto M
(:func:`core.evaluation.registration.register_setup`: ICP onto the CAD surface, coarse to fine from
``cell.setup_tolerance_mm``) and carries every scan of the setup by that correction before Λ
judges it; the correction's uncertainty along the normals joins the pose part of the map's
budget. Coverage, the reasons for what stays unmeasured and the error map are then of the
whole surface of M: a sample counts as measured when any setup measured it.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import scipy.spatial
import trimesh

from core.settings import Settings
from core.model.cell import stable_poses
from core.evaluation.error_map import ErrorMap
from core.errors import InputError
from core.feedback.loop import FeedbackLoop
from core.feedback.records import REASONS, status_areas_mm2
from core.model.samples import placed_in_cell

AUTO_SHARE = 0.02  # cell.setups = auto: a second setup where the first leaves more unmeasured


def replacement_error(world_settings, rng: np.random.Generator, centre) -> np.ndarray:
    """(4, 4) float: how far from its planned placement an operator puts the part back on
    the table, as the truth knows it: a slide in x and y (σ ``setup_error_mm`` each) and a
    turn about the vertical through ``centre`` (3,) mm (σ ``setup_error_deg``); resting on
    a face, it cannot tilt."""
    shift = rng.normal(size=2) * world_settings.setup_error_mm
    turn = trimesh.transformations.rotation_matrix(
        math.radians(rng.normal() * world_settings.setup_error_deg), [0.0, 0.0, 1.0], centre)
    turn[:2, 3] += shift
    return turn


def second_poses(poses, first: int, points, normals, weight, unmeasured) -> list[int]:
    """The resting poses setup 2 may take, best first: of ``poses``
    (:func:`core.model.cell.stable_poses`) other than ``first``, those that expose some of what
    setup 1 left unmeasured, the most first, ties to the more stable.

    A sample (part frame: ``points``, ``normals`` (n, 3), ``weight`` (n,) mm²) is exposed in
    a pose when it faces no more than 10° below the horizontal there and does not lie on the
    pose's resting face.
    """
    points, normals = np.asarray(points, float), np.asarray(normals, float)
    lost = np.asarray(unmeasured, bool)
    gains = []
    for i, pose in enumerate(poses):  # at most MAX_POSES
        if i == first:
            continue
        down = np.asarray(pose.down, float)
        height = points @ down  # along down: the resting face is the largest
        resting = (height > height.max() - 0.5) & (normals @ down > 0.9)
        exposed = (normals @ down < math.sin(math.radians(10.0))) & ~resting
        gain = float(weight[lost & exposed].sum())
        if gain > 0:
            gains.append((-round(gain, 6), i))
    return [i for _, i in sorted(gains)]  # poses come most stable first: ties keep that order


def whole_status(statuses) -> np.ndarray:
    """(n,) int8: each sample's status over all setups (codes of
    :data:`core.feedback.records.STATUSES`, (s, n) given): measured (0) where any setup measured it,
    else the reason of the setup that came nearest (loop stopped, then out of reach, then no view,
    then on the table)."""
    statuses = np.asarray(statuses, np.int8)
    return np.where((statuses == 0).any(axis=0), 0, statuses.max(axis=0)).astype(np.int8)


def matched(reference_points, points) -> np.ndarray:
    """(n,) int: for each of ``points`` (n, 3), the index of the nearest of
    ``reference_points`` (m, 3) (scipy's KD-tree): the same sample of M in two setups."""
    return scipy.spatial.cKDTree(reference_points).query(points, workers=-1)[1]


def part_frame(loop) -> tuple[np.ndarray, np.ndarray]:
    """The loop's surface samples and normals (n, 3) in the part's own frame (mm)."""
    inverse = np.linalg.inv(loop.part.placement)
    return (trimesh.transform_points(loop.surf.points, inverse),
            loop.surf.normals @ inverse[:3, :3].T)


def unmeasured_share(loop) -> float:
    """The share of the whole surface of M that ``loop`` left unmeasured (0..1)."""
    lost = loop.unmeasured != 0
    return float(loop.surf.weight[lost].sum() / loop.surf.weight.sum())


def wants_second(first, mode: str) -> bool:
    """Whether ``cell.setups`` = ``mode`` asks for a second setup after ``first`` (run):
    always with 2, with auto when it left over AUTO_SHARE of the surface unmeasured."""
    return mode == "2" or mode == "auto" and unmeasured_share(first) > AUTO_SHARE


def second_setup(first, part, world, chosen: Settings, seed: int = 0, calibration=None):
    """The second setup's loop, not yet run: the part (``part``, as placed for ``first``)
    turned onto the resting pose that exposes most of what ``first`` (run) left unmeasured
    (:func:`second_poses`, the best that fits the cell), re-placed by the operator off its
    plan by the world's setup error, to be registered onto ``first``'s fused surface and M
    from its first scans, under the ``chosen`` settings. None when no other resting pose
    exposes any of it."""
    cell = chosen.cell
    points, normals = part_frame(first)
    ranked = second_poses(stable_poses(part.mesh), part.cell["pose"], points, normals,
                          first.surf.weight, first.unmeasured != 0)
    if not ranked:
        return None
    placed, refusals = None, []
    for pose in ranked:  # the best pose that fits the cell
        try:
            placed = placed_in_cell(_unplaced(part), world, chosen.but({"cell.pose": pose}))
            break
        except InputError as exc:
            refusals.append(f"pose {pose}: {exc}")
    if placed is None:
        raise InputError(f"no resting pose for a second setup of {part.name} fits the cell "
                         f"({refusals[0]})")
    error = replacement_error(chosen.world,
                              np.random.default_rng([seed, 2, 0]),
                              placed.placed().bounds.mean(axis=0))
    # setup 1's fused surface, where setup 2's plan expects it: the registration's target
    reference = trimesh.transform_points(first.cloud_at(len(first.records)), placed.placement
                                         @ np.linalg.inv(first.part.placement))
    second = FeedbackLoop(placed, world, chosen, seed=seed, calibration=calibration, setup=2,
                          true_placement=error @ placed.placement,
                          setup_tolerance_mm=cell.setup_tolerance_mm,
                          setup_reference=reference)
    second.replacement_truth = error  # for the report's check against the truth only
    return second


def plan_setups(part, world, chosen: Settings, seed: int = 0, calibration=None,
                say=None) -> list:
    """The part's setups planned under the ``chosen`` settings, each to its switch K: the
    first at its placement; with
    ``cell.setups`` 2 (or auto, when the first leaves over AUTO_SHARE of the surface
    unmeasured) a second (:func:`second_setup`).

    Returns
    -------
    list of FeedbackLoop
        One per setup, run.

    Raises
    ------
    InputError
        cell.setups = 2 asks for a second setup that no other resting pose can give.
    """
    say = say or (lambda text: None)
    mode = chosen.cell.setups
    first = FeedbackLoop(part, world, chosen, seed=seed, calibration=calibration)
    say(f"  setup 1: V0 {len(first.viewpoints)} viewpoints; measurable "
        f"{first.measurable_coverage:.3f}")
    first.run(lambda r: say(f"  setup 1, k={r.k}: {r.viewpoints} in V, coverage "
                            f"{r.coverage:.3f}, Q={r.q:.4f}"))
    if not wants_second(first, mode):
        return [first]
    second = second_setup(first, part, world, chosen, seed, calibration)
    if second is None:
        if mode == "auto":
            return [first]
        raise InputError(f"cell.setups = 2, but no other resting pose of {part.name} shows "
                         f"what the first setup leaves unmeasured "
                         f"({unmeasured_share(first):.1%} of its surface); plan one setup "
                         "(cell.setups = 1)")
    say(f"  setup 2: the part turned onto resting pose {second.part.cell['pose']}; "
        f"{unmeasured_share(first):.1%} of its surface was left unmeasured by setup 1")
    second.run(lambda r: say(f"  setup 2, k={r.k}: {r.viewpoints} in V, coverage "
                             f"{r.coverage:.3f}, Q={r.q:.4f}"))
    return [first, second]


def _unplaced(part):
    """The part in its own frame, ready to be placed again."""
    return dataclasses.replace(part.with_placement(np.eye(4)), cell=None)


def on_reference(loops, arrays) -> np.ndarray:
    """(s, n): per setup, ``arrays(loop)`` (n_setup,) read at each sample of the first
    setup's surface (n): the same samples of M matched in the part's frame (:func:`matched`)."""
    reference, _ = part_frame(loops[0])
    out = [np.asarray(arrays(loops[0]))]
    for loop in loops[1:]:
        points, _ = part_frame(loop)
        out.append(np.asarray(arrays(loop))[matched(points, reference)])
    return np.array(out)


def whole_statuses(loops) -> np.ndarray:
    """(n,) int8: the status of each sample of the first setup's surface over all setups
    (:func:`whole_status`)."""
    return whole_status(on_reference(loops, lambda loop: loop.unmeasured))


def fused_map(loops, maps):
    """The error maps of the setups (:func:`core.cli.report.measured_map`'s, each in its own
    setup's base frame) as one map of M in the part's own frame: the first setup's points,
    and each later setup's where no setup before it measured M (the surface it adds: its
    resting face, what it reached that they could not), as Λ judged each sample measured.

    Returns
    -------
    (ErrorMap, list of int)
        The fused map, and how many of its points each setup gave (in that order).
    """
    measured = on_reference(loops, lambda loop: loop.unmeasured == 0)  # (s, n) samples
    first = loops[0]
    parts = []
    for n, (loop, emap) in enumerate(zip(loops, maps)):
        inverse = np.linalg.inv(loop.part.placement)
        points = trimesh.transform_points(emap.points, inverse)
        foot = trimesh.transform_points(emap.foot, inverse)
        keep = np.ones(len(foot), bool)
        if n:  # the first setup's sample nearest each foot: measured before this setup?
            at = first.surf.tree.query(trimesh.transform_points(foot, first.part.placement),
                                       workers=-1)[1]
            keep = ~measured[:n].any(axis=0)[at]
        parts.append((points[keep], emap.distance_mm[keep], emap.face[keep], foot[keep],
                      emap.sigma_mm[keep], emap.u_mm[keep]))
    points, distance, face, foot, sigma, u = (np.concatenate(column) for column in zip(*parts))
    head = maps[0]
    return ErrorMap(points, distance, face, foot, head.tolerance_mm, sigma, u,
                    head.coverage_factor), [int(len(p[0])) for p in parts]


def setup_block(loop, report: dict) -> dict:
    """What report.json says of one setup: its resting pose and placement, its views, its
    coverage (of its own expected surface) and, for a re-placed setup, its registration
    beside the truth's re-placement."""
    block = {"setup": loop.setup, "pose": loop.part.cell["pose"], "how": loop.part.cell["how"],
             "placement_mm": np.round(loop.part.placement, 6).tolist(),
             "viewpoints": len(loop.viewpoints), "coverage": report["coverage"],
             "measurable_coverage": report["measurable_coverage"],
             "expected_area_mm2": report["expected_area_mm2"], "stop": loop.stop,
             "program": report["program"]}
    if loop.setup_registration is not None:
        block["registration"] = loop.setup_registration.block()
        truth = getattr(loop, "replacement_truth", None)
        if truth is not None:  # the simulated truth, to say how right the registration is
            block["registration"]["against_truth"] = registration_error(loop, truth)
    return block


def registration_error(loop, truth: np.ndarray) -> dict:
    """How far the setup's registration is from undoing the truth's re-placement ``truth``
    (4, 4), along the normals at the surface samples: its RMS and largest (mm), and the
    share within 3 stated σ (:meth:`core.evaluation.registration.SetupRegistration.sigma_along`).
    Reads the truth: for reports and tests only."""
    reg = loop.setup_registration
    left = reg.transform @ truth  # the identity where the registration undoes the truth
    moved = trimesh.transform_points(loop.surf.points, left) - loop.surf.points
    along = np.einsum("ij,ij->i", moved, loop.surf.normals)
    sigma = reg.sigma_along(loop.surf.points, loop.surf.normals)
    return {"rms_mm": round(float(np.sqrt(np.mean(along ** 2))), 5),
            "max_mm": round(float(np.abs(along).max()), 5),
            "within_3_sigma": round(float(np.mean(np.abs(along) <= 3 * sigma)), 5),
            "true_shift_mm": np.round(truth[:3, 3] + truth[:3, :3] @ reg.centre - reg.centre,
                                      4).tolist(),
            "true_turn_deg": round(math.degrees(math.atan2(truth[1, 0], truth[0, 0])), 5)}


def whole_block(loops) -> dict:
    """What report.json says of the whole part over the setups ``loops`` (run): coverage,
    the share the arm holds a view of and the share any admissible view could measure, all
    of the whole surface of M (``expected_area_mm2``, every face, the resting ones too), and
    the reasons for every unmeasured mm² of it (:func:`whole_statuses`)."""
    weight = loops[0].surf.weight
    total = float(weight.sum())
    areas = status_areas_mm2(weight, whole_statuses(loops))
    seen = on_reference(loops, lambda loop: loop.sensor_measurable).any(axis=0)
    held = on_reference(loops, lambda loop: loop.measurable).any(axis=0)
    stops = ", ".join(f"setup {loop.setup}: " + ("running" if loop.stop is None else
                                                 f"{loop.stop['reason'].replace('_', ' ')} "
                                                 f"at k={loop.stop['k']}") for loop in loops)
    unmeasured = total - areas["measured"]
    return {
        "coverage": round(areas["measured"] / total, 6),
        "measurable_coverage": round(float(weight[held].sum()) / total, 6),
        "sensor_measurable_coverage": round(float(weight[seen].sum()) / total, 6),
        "expected_area_mm2": round(total, 3), "surface_area_mm2": round(total, 3),
        "coverage_of": "the whole surface of M, every face (the resting faces too)",
        "unmeasured": {"area_mm2": round(unmeasured, 3),
                       "share": round(unmeasured / total, 6),
                       "reasons": {name: {"area_mm2": round(areas[name], 3),
                                          "share": round(areas[name] / total, 6),
                                          "meaning": meaning + (f" ({stops})" if name ==
                                                                "loop_stopped" else "")
                                          + (" in every setup" if name == "on_table" else "")}
                                   for name, meaning in REASONS.items()},
                       "stop": stops}}
