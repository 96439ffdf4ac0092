"""The feedback iteration (Eqn 2.17): V ≐ f0(M, TC) ∪ g_k(I), Pc ≐ Γ(V), until the switch K.

:class:`FeedbackLoop` is the one place that holds state over time: the viewpoints V, the
scans that make up Pc, Λ's last evaluation and the Table 1 record of every iteration. Step
it one iteration at a time (the app does) or run it to the switch K.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import time
from pathlib import Path

import numpy as np
import trimesh

from core.settings import Settings
from core.evaluation.error_map import fused_rms_vs_truth
from core.errors import InputError
from core.evaluation.evaluator import align, evaluate, joint_alignment, sigma_along_m
from core.evaluation.registration import register_setup
from core.planning.cone import ROLLS_DEG, cone_measurable, cone_views
from core.planning.context import PlanContext
from core.planning.coverage import (light_problem, measurable, measurable_many, measured_by_any,
                                    ray_scene, sample_graph, surface)
from core.planning.feedback import feedback_viewpoints
from core.planning.initial import initial_viewpoints
from core.planning.placement import arms_that_reach
from core.planning.setcover import farthest_points
from core.planning.reachable import ReachTest
from core.planning.residual import THIN
from core.robot import ARM_TITLES, Reach
from core.scanner import build_world_scene, measure
from core.model.turntable import Turntable
from core.evaluation.uncertainty import pose_sigma_mm
from core.evaluation.voxels import grid_cells
from core.feedback.records import IterationRecord, REASONS, status_areas_mm2, unmeasured_status
from core.feedback.setup_cache import KeptScan, Setup, SETUPS, kept_scan

ANCHORS = 120  # cones of candidate views per round of the measurable surface's prediction
ROUNDS = 10  # rounds of anchors at most (two or three on every part tried)
REACH_TRIES = 12  # directions of each cone tried on the arm, best first
TRIES_PER_SAMPLE = 3  # cones aimed near a sample, none held, before it is unreachable


def _urdf_digest(robot) -> str:
    """A digest of the URDF file of ``robot.model`` urdf ("" for a built-in arm): a setup
    kept on disk is of the arm as the file is now."""
    if robot.model != "urdf":
        return ""
    try:
        return hashlib.sha1(Path(robot.urdf).expanduser().read_bytes()).hexdigest()
    except OSError:
        return ""


class FeedbackLoop:
    """The planning system of Fig 3 for one part: f0, then Γ, Λ and g_k until K closes.

    Parameters
    ----------
    part : Part
        M, placed in the cell.
    world : World or None
        The simulated truth Γ measures (None: the CAD surface with the nominal material).
    settings : core.settings.Settings, optional
        Every section's settings (:meth:`~core.settings.Settings.of`; default: the defaults).
    seed : int
        Seed of the world's noise and pose error: the same seed gives the same run.
    calibration : core.evaluation.calibration.Calibration, optional
        The sensor's calibration Γ reconstructs with (None: the nominal pinhole pair).
    setup : int
        Which setup of the part on the table this plan is (1 the first;
        :mod:`core.feedback.setups`); a later one draws its noise from its own stream of ``seed``.
    true_placement : (4, 4) float, optional
        Where the part really stands (base-from-part, mm), for Γ only: a re-placed setup's
        part stands off its planned ``part.placement``. None: as planned.
    setup_tolerance_mm : float, optional
        Register the first scans onto M (:func:`core.evaluation.registration.register_setup`,
        searching this far) and carry every scan by that correction before Λ: a setup whose
        part an operator placed. None: the part stands where the plan says.
    setup_reference : (m, 3) float, optional
        The earlier setups' fused surface in this plan's base frame (mm), which that
        registration fits onto where it lies (M elsewhere).

    Attributes
    ----------
    chosen : core.settings.Settings
        The settings this plan was made with; ``values`` (dict) holds those given, by dotted
        name, as a report lists them.
    ctx : PlanContext
        What f0, g_k and the measurable surface know: TC, the sensor (``ctx.device``, built
        once), the nominal material, the arm's reach test and ``loop.require_reach`` (each
        also read as ``loop.tc``, ``loop.sensor``, ...).
    setup_reused : bool
        Whether f0 and the measurable surface came from an earlier plan (of this process, or
        of another through ``out/setups``) with the same part, cell, TC, sensor, nominal
        material, plan settings and arm (:class:`Setup`); Table 1's time counts them as they
        took when computed.
    """

    def __init__(self, part, world=None, settings: Settings | None = None, seed: int = 0, *,
                 calibration=None, setup: int = 1, true_placement=None,
                 setup_tolerance_mm: float | None = None, setup_reference=None):
        settings = settings or Settings.of()
        self.calibration = calibration
        self.chosen = settings  # the settings this plan was made with
        self.seed = seed
        self.setup, self.setup_tolerance_mm = setup, setup_tolerance_mm
        self._setup_reference = setup_reference
        self.setup_registration = None  # where a placed setup's part stands (after k = 0)
        self._true_placement = true_placement
        tc, sensor, material = settings.tc, settings.sensor, settings.material
        self.plan = settings.plan
        self.settings = settings.loop
        world_settings = settings.world
        self.robot = settings.robot
        self.part = part
        start = time.perf_counter()
        # the world, for Γ only; everything else below is the planner's own knowledge
        self._world = build_world_scene(self._as_built_at(part), world, world_settings,
                                        material)
        self._truth = world  # for Table 1's truth column only: f0, Λ and g_k never read it
        # the planner's samples of M do not follow the world's noise seed: one TC, one f0
        self.surf = surface(part, self.plan.fixture_z(part), self.plan.coverage_spacing_mm)
        table_z = part.cell["table_z_mm"] if part.cell else None
        self.turntable = Turntable.of((part.cell or {}).get("turntable"))
        self.ctx = PlanContext(tc, sensor, material,
                               ReachTest(self.robot, self.surf.mesh, table_z, self.turntable),
                               self.settings.require_reach)
        key = hashlib.sha1(repr((part.digest(), tc, sensor, material, self.plan, self.robot,
                                 _urdf_digest(self.robot), self.require_reach)).encode())
        known, self.setup_reused = SETUPS.get_or_make(key.hexdigest(), self._setup)
        if self.setup_reused:  # the arm's answers and time as the setup left them
            self.reach_test.take_answers(*known.reach)
            self.reach_test.time_s = known.robot_s
        self.viewpoints, self.witnesses = list(known.viewpoints), list(known.witnesses)
        self.sensor_measurable, self.measurable = known.sensor_measurable, known.measurable
        # Table 1's time counts f0 and the measurable surface as they took when computed
        self._setup_s = time.perf_counter() - start + (known.time_s if self.setup_reused else 0)
        self.setup_robot_s = known.robot_s  # the arm's share of f0 and measurable
        self.scans = []
        self.alignments: list = []  # per scan, its Alignment onto the scans before it (or None)
        self.records: list[IterationRecord] = []
        self.evaluation = None
        self.evaluations: list = []  # Λ's result at every k, to look back at
        self.stop: dict | None = None
        self._pending = list(self.viewpoints)
        self._rng = np.random.default_rng(seed if setup == 1 else [seed, setup])
        self._elapsed = self._setup_s
        self._graph = sample_graph(self.surf, 2.0 * self.surf.spacing_mm)
        self._fused: dict = {}  # id(scan) -> its Share of the fused surface, computed once
        self._joint: dict = {}  # (k, scans) -> the joint fit of those scans (joint_at)

    values = property(lambda self: dict(self.chosen.given),
                      doc="The settings given for this plan, by dotted name (as reports list).")
    tc = property(lambda self: self.ctx.tc, doc="TaskConstraints the plan is for.")
    sensor = property(lambda self: self.ctx.sensor, doc="SensorConfig the plan is for.")
    material = property(lambda self: self.ctx.material, doc="The nominal PhongMaterial.")
    reach_test = property(lambda self: self.ctx.reach_test, doc="The arm's ReachTest.")
    require_reach = property(lambda self: self.ctx.require_reach,
                             doc="Only views the arm holds are planned (loop.require_reach).")

    def reach(self, viewpoint) -> Reach:
        """The arm's reach of ``viewpoint`` with its sensor, clear of the part and the table,
        computed once per pose (a sensor-only study's views may be reached rolled)."""
        return self.reach_test.reach(viewpoint, rolls=not self.require_reach)

    def viewpoints_at(self, k: int) -> list:
        """The viewpoints scanned by iteration ``k`` (V0 ∪ V1 ∪ … ∪ Vk)."""
        return [v for v in self.viewpoints[:len(self.scans)] if v.k <= k]

    def cloud_at(self, k: int) -> np.ndarray:
        """(n, 3) float: Pc as it stood at iteration ``k`` (mm, base frame): with
        ``loop.align_scans``, each scan at its pose of the joint fit (:meth:`joint_at`)."""
        scans = [s for s in self.scans if s.viewpoint.k <= k]
        if not scans:
            return np.zeros((0, 3))
        if not self.settings.align_scans:
            return np.concatenate([s.points for s in scans]).astype(float)
        joint, _ = self.joint_at(k)
        return np.concatenate([
            trimesh.transform_points(scan.points, move @ np.linalg.inv(fit.transform))
            if fit is not None and fit.rank > 0 else trimesh.transform_points(scan.points, move)
            for scan, fit, move in zip(scans, self.alignments, joint.transforms)])

    def joint_at(self, k: int):
        """The scans of iteration ``k`` aligned all at once, computed once
        (:func:`core.evaluation.evaluator.joint_alignment`): the JointAlignment of the scans as
        measured, and (n,) float, the σ (mm) along the normal that the pose errors left give each
        sample."""
        count = sum(s.viewpoint.k <= k for s in self.scans)
        if (k, count) not in self._joint:
            self._joint[(k, count)] = joint_alignment(
                self.surf, self.scans[:count], self.alignments[:count], self._fused,
                prior_mm=self.pose_prior[0], prior_deg=self.pose_prior[1])
        return self._joint[(k, count)]

    def __getstate__(self) -> dict:
        """The loop without its ray scenes (Open3D's do not pickle); see :meth:`__setstate__`."""
        state = dict(vars(self))
        state["_world"] = None
        state["surf"] = dataclasses.replace(self.surf, scene=None)
        return state

    def __setstate__(self, state: dict) -> None:
        """A pickled loop with its ray scenes built again and Λ's cache keyed by its scans."""
        self.__dict__.update(state)
        self.surf = dataclasses.replace(self.surf, scene=ray_scene(self.surf.mesh))
        self._world = build_world_scene(self._as_built_at(self.part), self._truth,
                                        self.chosen.world, self.material)
        self._fused = {id(entry.scan): entry for entry in self._fused.values()}

    def _as_built_at(self, part):
        """The part where it really stands, for Γ's world (as planned, unless re-placed)."""
        placement = getattr(self, "_true_placement", None)
        return part if placement is None else dataclasses.replace(
            part.with_placement(placement), cell=part.cell)

    def spool_scans(self) -> None:
        """Keep of each scan only what later iterations and the pages read (:class:`KeptScan`,
        about a fifth of a scan's arrays, in a spool file rather than in memory): a server
        with many plans holds them for hours.

        Λ's fused surface is kept as it is, so stepping on gives the same results; what goes is
        each scan's normals, modulation, pixel indices, projector columns, images and the
        simulator's truth (the Sensor page scans its own view for those).
        """
        kept = [s if isinstance(s, KeptScan) else kept_scan(s) for s in self.scans]
        for old, new in zip(self.scans, kept):
            if old is not new and id(old) in self._fused:  # its closest triangles go too
                self._fused[id(new)] = self._fused.pop(id(old))._replace(scan=new, faces=None)
        self.scans = kept

    @property
    def pose_prior(self) -> tuple[float, float]:
        """The stated σ of one view's pose, position (mm) and rotation (deg): the arm's
        repeatability, and the turntable's angle error where the part stands on one (its
        lever the part's reach from the table's axis plus the standoff)."""
        arm = (self.robot.repeatability_mm, self.robot.repeatability_deg)
        if self.turntable is None:
            return arm
        lever = float(np.linalg.norm(self.surf.points[:, :2] - self.turntable.axis_mm,
                                     axis=1).max())
        return self.turntable.pose_prior(*arm, lever + self.tc.standoff_mm)

    @property
    def pose_sigma_mm(self) -> float:
        """σ (mm) of one pose seen along a surface normal, from the stated repeatability of
        the arm (and of the turntable: :attr:`pose_prior`;
        :func:`core.evaluation.uncertainty.pose_sigma_mm`)."""
        return pose_sigma_mm(*self.pose_prior, self.tc.standoff_mm)

    def pose_sigma_at(self, k: int) -> np.ndarray:
        """(n,) float: the pose error of :meth:`cloud_at` along the normal at each sample
        (mm): what the joint fit leaves (:meth:`joint_at`) when the scans are aligned, one
        pose's (:attr:`pose_sigma_mm`) when not; with a re-placed setup's registration's
        error beside it (:attr:`setup_registration`)."""
        pose = np.full(len(self.surf.points), self.pose_sigma_mm) \
            if not self.settings.align_scans else self.joint_at(k)[1]
        if self.setup_registration is None:
            return pose
        # a re-placed setup's points carry its registration's error too
        return np.hypot(pose, self.setup_registration.sigma_along(self.surf.points,
                                                                  self.surf.normals))

    def sigma_at(self, k: int) -> np.ndarray:
        """(n,) float: the σ of each point of :meth:`cloud_at` ``k`` along M's normal (mm,
        :func:`core.evaluation.evaluator.sigma_along_m`), in its order."""
        scans = [s for s in self.scans if s.viewpoint.k <= k]
        faces = [entry.faces if (entry := self._fused.get(id(s))) else None for s in scans]
        return np.concatenate([sigma_along_m(self.surf, s.points, s.viewpoint.position,
                                             s.sigma_mm, f) for s, f in zip(scans, faces)]) \
            if scans else np.zeros(0)

    def _setup(self) -> Setup:
        """f0 and the measurable surface, computed."""
        start = time.perf_counter()
        viewpoints, _ = initial_viewpoints(self.surf, self.ctx, self.plan)
        if not viewpoints and (problem := light_problem(self.ctx)):
            raise InputError(f"f0 found no viewpoint for {self.part.name}: {problem}")
        if not viewpoints:
            reaches = f" that the {self.robot.title} reaches" if self.require_reach else ""
            others = arms_that_reach(self.surf, self.chosen, self.reach_test.table_z,
                                     self.turntable, self.robot.model) \
                if self.require_reach else []
            raise InputError(
                f"f0 found no viewpoint for {self.part.name}{reaches} under these task "
                "constraints; check tc.fov_mm, tc.standoff_mm, plan.fixture"
                + (" and the cell (python -m core place PART finds a placement in reach, or "
                   "--set loop.require_reach=false plans for the sensor alone)"
                   if self.require_reach else "")
                + "".join(f"; the {ARM_TITLES.get(model, model)} holds {held} of {count} "
                          f"candidate views here (robot.model = {model})"
                          for model, held, count in others[:2]))
        self.viewpoints = viewpoints
        sensor_seen, reach_seen = self._measurable()
        for mask in (sensor_seen, reach_seen):
            mask.flags.writeable = False  # shared by every plan that reuses this setup
        return Setup(viewpoints=tuple(viewpoints), witnesses=tuple(self.witnesses),
                     sensor_measurable=sensor_seen, measurable=reach_seen,
                     reach=self.reach_test.answers(), time_s=time.perf_counter() - start,
                     robot_s=self.reach_test.time_s)

    def _measurable(self) -> tuple[np.ndarray, np.ndarray]:
        """(n,) bool twice: samples some admissible viewpoint could measure, and those some
        view the arm holds could (with ``loop.require_reach``; else the same).

        "Admissible" is g_k's own candidate space (:mod:`core.planning.cone`): a sample is
        measurable when V0 or a view of the cone aimed at it is predicted to measure it
        (:func:`~core.planning.cone.cone_measurable`, every sample at once). For the arm, up
        to ANCHORS samples spread over what is measurable but not yet by a held view get
        their cone judged on the samples within half a field of them (one ray batch each);
        its directions that add most are tried on the arm, REACH_TRIES at most, until one is
        held (:meth:`_witness`), from the standoff and, if none is, from the closer distance
        g_k's inaccuracy views take (D1 + ¼(S − D1), where a far reach may still be held):
        what it measures is reachable, and it is a witness g_k may use. Only the views that
        see the anchor itself are judged on the rest. A cone that gives no held view counts
        as tried for the samples near its anchor (within the anchors' spacing), and a sample
        that TRIES_PER_SAMPLE cones gave none for is no longer judged.

        The anchors come in rounds, each spread over the samples still open that no cone has
        been tried near, until there are none: every sample called out of reach has had a
        cone aimed near it (in one round 80 % of a housing's open area had not, and counted
        as out of reach all the same). Each anchor is tried near or measured, and a round's
        anchors spread over what is open, so the rounds end soon: two or three on the real
        CAD of ``benchmarks/`` and the awkward parts tried (ROUNDS at most).
        """
        surf, tc = self.surf, self.tc
        reach_seen = measured_by_any(surf, self.viewpoints, self.ctx)
        sensor_seen = reach_seen.copy()
        open_ = np.flatnonzero(surf.expected & ~reach_seen)
        sensor_seen[open_] = cone_measurable(surf, open_, self.ctx)
        self.witnesses = []  # views (held by the arm) that first made samples measurable
        if not self.require_reach:
            return sensor_seen, sensor_seen
        tries = np.zeros(len(surf.points), int)  # cones aimed near a sample, none held
        near = tc.focus_limits_mm[0]
        distances = (tc.standoff_mm, near + 0.25 * (tc.standoff_mm - near))
        for _ in range(ROUNDS):
            open_ = np.flatnonzero(sensor_seen & ~reach_seen & (tries == 0))
            if not len(open_):
                break
            anchors = open_[farthest_points(surf.points[open_], ANCHORS)]
            aimed = max(2 * self.surf.spacing_mm,
                        math.sqrt(surf.weight[open_].sum() / len(anchors)))
            for a in anchors:  # one cone of candidates per anchor, a batch of ray tests each
                undecided = sensor_seen & ~reach_seen & (tries < TRIES_PER_SAMPLE)
                if not undecided[a]:
                    continue
                distance = np.linalg.norm(surf.points - surf.points[a], axis=1)
                region = np.flatnonzero(undecided & (distance < 0.5 * min(tc.fov_mm)))
                held = None
                for standoff in distances:  # the standoff first, then g_k's closer views
                    held, seen_held = self._witness(a, region, standoff)
                    if held is not None:
                        reach_seen[region] |= seen_held
                        self.witnesses.append(held)
                        break
                if held is None:
                    tries[region[distance[region] < aimed]] += 1
                elif not reach_seen[a]:  # held rolled, the view misses its anchor
                    tries[a] += 1
        return sensor_seen, reach_seen

    def _witness(self, anchor: int, region: np.ndarray, standoff_mm: float):
        """A view of the cone aimed at sample ``anchor`` from ``standoff_mm`` that the arm
        holds, and what it measures of ``region`` ((m,) bool); (None, None) if none is.

        The cone's views that see the anchor itself are scored on ``region`` thinned to one
        sample per cell of THIN sample spacings, each standing for its cell (one ray batch),
        and the best roll of each direction (the arm tries the other rolls itself) goes to
        the arm, the REACH_TRIES directions that add most in turn. The held view is then
        predicted on the whole region.
        """
        surf, tc = self.surf, self.tc
        views = cone_views(surf.points[anchor], surf.normals[anchor], tc, standoff_mm,
                           fixture_z=surf.fixture_z, cause="uncovered")
        sees_anchor = measurable_many(surf, views, self.ctx, [anchor])[:, 0]
        cell, first = grid_cells(surf.points[region], THIN * surf.spacing_mm)
        seen = np.zeros((len(views), len(first)), bool)  # judged for those that see it
        seen[sees_anchor] = measurable_many(surf, [v for v, s in zip(views, sees_anchor) if s],
                                            self.ctx, region[first])
        gains = seen @ np.bincount(cell, surf.weight[region], len(first))
        per_direction = gains.reshape(len(ROLLS_DEG), -1)
        best_roll = per_direction.argmax(axis=0)
        order = np.argsort(-per_direction.max(axis=0))[:REACH_TRIES]
        for i in best_roll[order] * per_direction.shape[1] + order:
            if gains[i] <= 0:
                break
            held = self.reach_test(views[i])
            if held is not None:
                return held, measurable(surf, held, self.ctx, region)
        return None, None

    def _share(self, mask) -> float:
        expected = self.surf.expected
        return float(self.surf.weight[mask & expected].sum() / self.surf.weight[expected].sum())

    @property
    def measurable_coverage(self) -> float:
        """Share of the expected area that some admissible viewpoint could measure (that the
        arm holds, with ``loop.require_reach``)."""
        return self._share(self.measurable)

    @property
    def unreachable(self) -> np.ndarray:
        """(n,) bool: samples the sensor could measure from some admissible view but from no
        view the arm is predicted to reach, and that no scan has measured (none without
        ``loop.require_reach``); out of u_k."""
        out = self.sensor_measurable & ~self.measurable & self.surf.expected
        if self.evaluation is not None:  # what a held view did measure was within reach
            out &= ~self.evaluation.covered
        return out

    @property
    def unreachable_block(self) -> dict:
        """The report's ``unreachable`` term: area (mm²) and share of the expected area."""
        return {"area_mm2": round(float(self.surf.weight[self.unreachable].sum()), 3),
                "share": round(self._share(self.unreachable), 6),
                "require_reach": self.require_reach,
                "study": "robot cell: only views the arm reaches are measured"
                if self.require_reach else "sensor-only: reach not required, views the arm "
                "cannot reach are measured too"}

    def unmeasured_at(self, k: int | None = None) -> np.ndarray:
        """(n,) int8: each sample's status at iteration ``k`` (None: now), an index into
        STATUSES (:func:`unmeasured_status`): measured by the scans of k or one reason why
        not. Before the first scan (``k`` not yet evaluated) nothing is measured."""
        if k is not None and k < 0:
            raise ValueError(f"iteration k must be 0 or more (got {k})")
        if k is None:
            evaluation = self.evaluation
        else:  # an iteration not yet evaluated: the page's k = 0 before the first scan
            evaluation = self.evaluations[k] if k < len(self.evaluations) else None
        return unmeasured_status(self.surf.expected, self.sensor_measurable, self.measurable,
                                 None if evaluation is None else evaluation.covered)

    @property
    def unmeasured(self) -> np.ndarray:
        """(n,) int8: each sample's status now (:meth:`unmeasured_at`); the codes name
        STATUSES, 0 measured, 1-4 the reasons of :data:`REASONS`."""
        return self.unmeasured_at()

    def unmeasured_areas_mm2(self, k: int | None = None) -> dict:
        """The area (mm²) of each reason of :data:`REASONS` at iteration ``k`` (None: now),
        by name; they sum to the surface area less the measured."""
        areas = status_areas_mm2(self.surf.weight, self.unmeasured_at(k))
        return {name: areas[name] for name in REASONS}

    @property
    def unmeasured_block(self) -> dict:
        """The report's ``unmeasured`` term: every unmeasured mm² of M with its one reason.

        ``area_mm2`` (the whole sampled surface less what Λ found measured) and ``share`` of
        the whole surface area (mm², :attr:`Surface.weight` summed, the table's faces too),
        the same per reason with its meaning, and ``stop`` the reason the loop stopped (None
        while it runs), which the ``loop_stopped`` surface waits on.
        """
        areas = self.unmeasured_areas_mm2()
        total = float(self.surf.weight.sum())
        stop = None if self.stop is None else self.stop["reason"]
        meaning = dict(REASONS)
        meaning["loop_stopped"] += (" (the loop is still running)" if stop is None else
                                    f" ({stop.replace('_', ' ')} at k={self.stop['k']})")
        if not self.require_reach:  # a sensor-only study scans views the arm cannot hold
            meaning["loop_stopped"] = meaning["loop_stopped"].replace("the arm holds ", "")
        unmeasured = sum(areas.values())
        return {"area_mm2": round(unmeasured, 3),
                "share": round(unmeasured / total, 6) if total else 0.0,
                "reasons": {name: {"area_mm2": round(area, 3),
                                   "share": round(area / total, 6) if total else 0.0,
                                   "meaning": meaning[name]}
                            for name, area in areas.items()},
                "stop": stop}

    @property
    def pending(self) -> list:
        """V_k: the viewpoints the next :meth:`step` scans (f0's V0 before the first, then
        g_k's), none once the switch K is closed."""
        return [] if self.stop is not None else list(self._pending)

    def measure(self, views: list) -> list:
        """Γ (Eqn 2.12) for ``views``: one simulated scan each, from the loop's noise stream
        (the same seed gives the same scans)."""
        return [measure(self._world, view, self.ctx.device, rng=rng,
                        calibration=self.calibration)
                for view, rng in zip(views, self._rng.spawn(len(views)))]

    def step(self, scans: list | None = None, measured=None) -> IterationRecord:
        """One iteration: the pending viewpoints measured, Λ, the switch K, and g_k if open.

        Parameters
        ----------
        scans : list of Scan, optional
            The pending views' scans made outside the loop (a real sensor's, read by
            :mod:`core.cli.scan_folder`), points in the part's table frame (mm) as measured,
            before any alignment. None: Γ measures them (:meth:`measure`). Either way Λ, K
            and g_k then run the same code on them.
        measured : callable, optional
            ``measured(k, scans)`` with this iteration's scans as Γ made them, before they
            are aligned onto Pc (to write them out); its time is not the plan's.
        """
        if self.stop is not None:
            raise RuntimeError("the switch K is closed; the loop has stopped")
        k = len(self.records)
        t0 = time.perf_counter()
        robot_s = self.reach_test.time_s
        loop = self.settings
        if scans is None:
            new = self._pending
            if self.require_reach:  # f0 and g_k plan held views; Γ never scans one out of reach
                assert all(self.reach(v).reachable for v in new), \
                    "an unreachable view was planned"
            scans = self.measure(new)  # one Γ per viewpoint
        else:
            scans = self._as_planned(scans)
            new = [scan.viewpoint for scan in scans]
        t1 = time.perf_counter()
        if measured is not None:
            measured(k, scans)
        paused = time.perf_counter() - t1
        t1 += paused
        if self.setup_tolerance_mm is not None:  # where the operator put the part, from V0
            scans = self._registered(scans)  # (Λ's time: it judges the clouds against M)
        for scan in scans:  # each onto Pc as it stands, in turn (Λ's time)
            fit = None
            if loop.align_scans and self.scans:
                prior_mm, prior_deg = self.pose_prior
                scan, fit = align(self.surf, scan, self.scans, 1.5 * self.surf.spacing_mm,
                                  self._fused, prior_mm=prior_mm, prior_deg=prior_deg)
            self.alignments.append(fit)
            self.scans.append(scan)
        self.evaluation = evaluate(self.surf, self.measurable, self.scans, self.ctx.device,
                                   self.evaluation, w=loop.w,
                                   sigma_target_mm=loop.sigma_target_mm, graph=self._graph,
                                   cache=self._fused, frame_sigma_mm=self.pose_sigma_mm,
                                   v_definition=loop.v_definition)
        t2 = time.perf_counter()
        ev = self.evaluation
        self.evaluations.append(ev)
        if ev.q < loop.q_tol:
            self.stop = {"reason": "converged", "k": k}
        elif k >= loop.max_iter:
            self.stop = {"reason": "max_iterations", "k": k}
        else:
            self._pending = self._feedback(ev, k + 1)
            self.viewpoints = self.viewpoints + self._pending
            if not self._pending:
                self.stop = {"reason": "no_new_viewpoints", "k": k}
        t3 = time.perf_counter()
        self._elapsed += t3 - t0 - paused
        expected = self.surf.expected
        record = IterationRecord(
            k=k, viewpoints=len(self.scans),
            new_viewpoints=len(new), points=ev.points, hole_area_mm2=ev.hole_area_mm2, u=ev.u,
            v_mm=ev.v_mm, q=ev.q, sigma_mm=ev.sigma, time_s=self._elapsed,
            coverage=float(self.surf.weight[ev.covered & expected].sum()
                           / self.surf.weight[expected].sum()),
            defects=ev.defect_counts(),
            timing_s={"gamma": t1 - paused - t0, "lambda": t2 - t1, "g": t3 - t2,
                      "robot": self.reach_test.time_s - robot_s},
            unreachable_mm2=float(self.surf.weight[self.unreachable].sum()),
            unreachable_share=self._share(self.unreachable), require_reach=self.require_reach,
            measured_sigma_mm=ev.measured_sigma_mm, change_rms_mm=ev.change_rms_mm,
            setup=self.setup,
            truth_rms_mm=None if self._truth is None else fused_rms_vs_truth(
                self.surf, ev, self._truth, self.part.placement))
        self.records.append(record)
        return record

    def _feedback(self, ev, k: int) -> list:
        """g_k (Eqn 2.10): the viewpoints V_k from Λ's evaluation ``ev`` of iteration k − 1.

        With ``loop.v_definition`` paper the loop averages the noise over its iterations, as
        the paper's Table 1 does, and Q's v_k (the cloud's change, noise and all) says when
        to stop: each inaccuracy view takes one shot, redundant points that a later view
        adds to (the noise-aware Q cannot see noise, so there g_k asks at once for the M
        shots that reach the accuracy target). When g_k finds nothing for the holes and IA
        while Q is above the set point, it is asked for views over the noisier half of the
        rest of the measurable covered surface (σ above its area-weighted median), the
        paper's views that average the noise.
        """
        loop, surf = self.settings, self.surf
        paper = loop.v_definition == "paper"

        def plan(evaluation):
            return feedback_viewpoints(
                surf, evaluation, self.viewpoints, k, self.ctx,
                sigma_target_mm=loop.sigma_target_mm, max_shots=1 if paper else loop.max_shots,
                max_new=loop.max_new, witnesses=self.witnesses, measurable_mask=self.measurable)

        new = plan(ev)
        if new or not paper:
            return new
        rest = ev.covered & self.measurable & surf.expected & ~ev.inaccurate
        if not rest.any():
            return new
        sigma, weight = ev.sigma_mm[rest], surf.weight[rest]
        order = np.argsort(sigma)
        median = sigma[order][np.searchsorted(np.cumsum(weight[order]), 0.5 * weight.sum())]
        noisy = rest.copy()
        noisy[rest] = sigma > median
        return plan(dataclasses.replace(ev, holes=[], inaccurate=noisy)) if noisy.any() else []

    def _registered(self, scans: list) -> list:
        """``scans`` carried by the setup's registration onto M (found from the first ones:
        :func:`core.evaluation.registration.register_setup`), their points and normals."""
        if self.setup_registration is None:
            self.setup_registration = register_setup(
                np.concatenate([s.points for s in scans]), self.surf.mesh,
                self.setup_tolerance_mm, pose_sigma=(*self.pose_prior, self.tc.standoff_mm),
                scans=len(scans), reference=self._setup_reference)
        move = self.setup_registration.transform
        return [dataclasses.replace(s, points=trimesh.transform_points(s.points, move),
                                    normals=s.normals @ move[:3, :3].T) for s in scans]

    def _as_planned(self, scans: list) -> list:
        """Scans made outside the loop as this iteration's: a scan of a pending view (the same
        pose to 0.01 mm and 1e-5, the same shots) takes the view as planned, every bit of it
        (a file carries its numbers rounded); a scan of a view the loop did not plan keeps its
        own. V's pending views become the scanned ones (a view the cell skipped leaves V)."""
        def same(a, b) -> bool:
            return (np.abs(a.position - b.position).max() <= 0.01
                    and np.abs(a.direction - b.direction).max() <= 1e-5
                    and np.abs(a.up - b.up).max() <= 1e-5
                    and a.shots == b.shots and a.table_deg == b.table_deg)

        planned, out = list(self._pending), []
        for scan in scans:
            match = next((i for i, v in enumerate(planned) if same(v, scan.viewpoint)), None)
            if match is not None:
                scan = dataclasses.replace(scan, viewpoint=planned.pop(match))
            out.append(scan)
        scanned = [scan.viewpoint for scan in out]
        self.viewpoints = self.viewpoints[:len(self.viewpoints) - len(self._pending)] + scanned
        self._pending = scanned
        return out

    def run(self, progress=None, measured=None) -> dict:
        """Step until the switch K closes; ``progress(record)`` is called after each step,
        ``measured(k, scans)`` with each iteration's scans as Γ made them (:meth:`step`)."""
        while self.stop is None:
            record = self.step(measured=measured)
            if progress:
                progress(record)
        return self.stop
