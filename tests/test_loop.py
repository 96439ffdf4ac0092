"""The feedback loop (Eqn 2.17-2.18, Fig 3, 5, 8) on the sample parts, planned at 320 x 256
(each assertion holds there with about the margin it has at 640 x 512: RESULTS.md, "The loop
tests at 320 × 256"); single scans at 640 x 512."""

import time

import numpy as np
import pytest
import trimesh

from core import settings
from core.model.constraints import TaskConstraints
from core.errors import InputError
from core.evaluation.evaluator import evaluate, fused_sigma
from core.feedback.loop import FeedbackLoop
from core.feedback.setup_cache import forget_setups, keep_setups_in
from core.feedback.records import LoopSettings
from core.planning.context import PlanContext
from core.planning.coverage import surface
from core.planning.feedback import feedback_viewpoints, mirror_angle_deg
from core.model.reflectance import PhongMaterial
from core.model.samples import load_sample
from core.scanner import build_world_scene, measure
from core.model.sensor import SensorConfig, build_sensor
from core.model.viewpoint import looking_at
from tests.plans import planned
from core.settings import Settings

SMALL = settings.parse_assignments(["tc.resolution_px=320x256"])
STOPS = {"converged", "max_iterations", "no_new_viewpoints"}


@pytest.fixture(scope="module")
def runs():
    """Each sample planned once, at defaults but for the resolution."""
    return {name: planned(name, SMALL, 1)
            for name in ("pillar", "step_block", "glossy_dome", "two_tone_plate")}


def test_every_sample_stops_with_a_documented_reason(runs):
    for name, loop in runs.items():
        assert loop.stop["reason"] in STOPS, name
        assert loop.stop["k"] == loop.records[-1].k <= LoopSettings().max_iter
        assert [r.k for r in loop.records] == list(range(len(loop.records)))


def test_step_block_shadows_are_found_and_filled(runs):
    loop = runs["step_block"]
    first, last = loop.records[0], loop.records[-1]
    assert first.defects["shadow"] > 0
    assert any(v.cause == "shadow" for v in loop.viewpoints)
    # filled: the measurable area still in holes falls to under half, the coverage grows
    assert last.hole_area_mm2 < 0.5 * first.hole_area_mm2
    assert last.coverage > first.coverage


def test_pillar_q_falls_below_the_paper_set_point_with_more_coverage(runs):
    loop = runs["pillar"]
    q = [r.q for r in loop.records]
    assert min(q) < 0.025 and loop.stop["reason"] == "converged"
    assert len(q) <= 11  # V0 and at most ten feedback iterations
    assert loop.records[-1].coverage > loop.records[0].coverage
    assert loop.records[-1].sigma_mm < loop.records[0].sigma_mm


def test_pillar_q_never_rises_when_the_robot_is_exact():
    # with pose error the views disagree by it and v_k may rise for an iteration
    part, world = load_sample("pillar")
    values = {**SMALL, **settings.parse_assignments(["world.pose_error_mm=0",
                                                     "world.pose_error_deg=0"])}
    loop = FeedbackLoop(part, world, Settings.of(values), seed=2)
    loop.run()
    q = np.array([r.q for r in loop.records])
    assert loop.stop["reason"] == "converged"
    assert np.all(np.diff(q) <= 1e-9)


def test_two_tone_plate_dark_paint_gets_closer_views_with_more_shots(runs):
    loop = runs["two_tone_plate"]
    first = loop.records[0]
    assert first.defects["inaccuracy"] > 0
    added = [v for v in loop.viewpoints if v.k > 0 and v.cause == "inaccuracy"]
    assert added and all(v.shots > 1 or v.standoff_mm < 600 for v in added)
    # the dark half's top (part x < 0, base x < 550): its fused σ falls from V0's
    dark = (loop.surf.points[:, 0] < 540) & (loop.surf.points[:, 2] > -493)
    v0 = evaluate(loop.surf, loop.measurable, loop.scans[:first.new_viewpoints],
                  loop.ctx.device)
    assert np.median(loop.evaluation.sigma_mm[dark]) < 0.8 * np.median(v0.sigma_mm[dark])
    assert loop.records[-1].sigma_mm < 0.8 * first.sigma_mm


# each sample's defect class (DESIGN.md, the sample parts), and the cause g_k answers it with
PURPOSE = {"glossy_dome": "reflection", "step_block": "shadow", "two_tone_plate": "inaccuracy",
           "pillar": "inaccuracy"}


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("name", list(PURPOSE))
def test_each_sample_shows_the_defect_it_exists_for_and_gets_its_view(name, seed):
    # at k = 0 Λ finds the sample's defect in the real world's scans, and g_k answers it
    loop = planned(name, SMALL, seed)  # seed 1 is the plan the other tests check
    first, cause = loop.records[0], PURPOSE[name]
    assert first.defects[cause] > 0, (name, seed, first.defects)
    answered = [v for v in loop.viewpoints if v.k == 1 and v.cause == cause]
    assert answered, (name, seed, [(v.k, v.cause) for v in loop.viewpoints])
    assert loop.stop["reason"] == "converged" and loop.records[-1].q < 0.025, (name, seed)
    if name == "glossy_dome":
        # the planner's nominal material is matte: f0 is one view, whose glare spot no other
        # view of V0 measures; the view g_k adds for it leaves no reflection hole
        assert first.new_viewpoints == 1 and loop.records[1].defects["reflection"] == 0
    if name == "two_tone_plate":  # the dark paint's noise: several shots averaged
        assert max(v.shots for v in answered) > 1
    if name == "pillar":  # m32510: the proud left side (0.4 mm) stands out of the fused map
        part, _ = load_sample(name)
        local = trimesh.transform_points(loop.surf.points, np.linalg.inv(part.placement))
        left = (local[:, 0] < -250) & loop.evaluation.covered
        assert np.nanmean(loop.evaluation.height_mm[left]) > 0.3


def test_glare_on_the_dome_becomes_a_reflection_defect_and_a_view_that_fills_it():
    part, world = load_sample("glossy_dome")
    tc = TaskConstraints(resolution_px=(640, 512))
    sensor, material = SensorConfig(), PhongMaterial()
    ws = build_world_scene(part, world)
    surf = surface(part, part.placed().bounds[0, 2])
    measurable = np.ones(len(surf.points), bool)
    top = part.placed().bounds[1]
    view = looking_at([550.0, 0.0, top[2]], [0, 0, -1], 600.0)
    scans = [measure(ws, view, build_sensor(tc, sensor), rng=3)]
    first = evaluate(surf, measurable & (surf.normals[:, 2] > 0.5), scans, build_sensor(tc, sensor))
    glare = [h for h in first.holes if h.cause == "reflection"]
    assert glare and max(h.area_mm2 for h in glare) > 100.0
    new = feedback_viewpoints(surf, first, [view], 1, PlanContext(tc, sensor, material))
    reflection = [v for v in new if v.cause == "reflection"]
    assert reflection
    spot = max(glare, key=lambda h: h.area_mm2).samples
    # the new view puts the camera out of the projector's mirror direction over the spot
    assert np.median(mirror_angle_deg(surf, spot, reflection[0], build_sensor(tc, sensor))) > \
        np.median(mirror_angle_deg(surf, spot, view, build_sensor(tc, sensor))) + 5
    scans.append(measure(ws, reflection[0], build_sensor(tc, sensor), rng=4))
    second = evaluate(surf, measurable & (surf.normals[:, 2] > 0.5), scans,
                      build_sensor(tc, sensor), first)
    assert second.covered[spot].mean() > 0.9


def flat_plate(pose_error_mm: float = 0.0, pose_error_deg: float = 0.0):
    """A 300 x 200 x 10 mm plate on the table, its world scene and its samples."""
    from core.model.part import load_part
    from core.model.world import WorldSettings

    box = trimesh.creation.box((300.0, 200.0, 10.0)).apply_translation([550, 0, -5.0])
    part = load_part(box.export(file_type="stl"), file_type="stl", name="plate")
    ws = build_world_scene(part, None, WorldSettings(pose_error_mm=pose_error_mm,
                                                     pose_error_deg=pose_error_deg))
    return part, ws, surface(part, -10.0)


def test_evaluation_of_a_perfect_plate_has_no_holes_and_sigma_from_the_points():
    part, ws, surf = flat_plate()
    tc = TaskConstraints(resolution_px=(640, 512))
    top = surf.normals[:, 2] > 0.9
    # the plate's 300 mm along the field's 320 mm side
    scan = measure(ws, looking_at([550.0, 0, 0], [0, 0, -1], 600.0, up=(0, 1, 0)),
                   build_sensor(tc), rng=5)
    ev = evaluate(surf, top, [scan], build_sensor(tc, SensorConfig()))
    assert ev.u < 0.01 and ev.covered[top].mean() > 0.99
    # one scan: the fused σ of a sample is the RMS point σ there
    assert ev.sigma == pytest.approx(np.sqrt(np.mean(scan.sigma_mm ** 2)), rel=0.1)
    assert abs(np.nanmedian(ev.height_mm[top])) < 0.01


@pytest.mark.parametrize("name", ["pillar", "glossy_dome"])
def test_the_error_map_at_defaults_matches_the_true_deviation_within_its_uncertainty(runs, name):
    # the map's error against the truth goes by its budget u (noise, scans, pose,
    # calibration), not by Table 1's σ, which is the noise of one point alone
    from core.evaluation import uncertainty
    from core.cli.report import measured_map

    loop = runs[name]
    part, world = load_sample(name)
    _, emap, _, budget = measured_map(loop, settings.build("map", loop.values))
    check = uncertainty.validate(emap, budget["u"], world, part.placement)
    assert 0.93 <= check["within_2u"] <= 0.97, check  # a Gaussian error of σ u: 95 %
    assert 1 / 1.2 <= check["rms_error_over_rms_u"] <= 1.2, check
    if name == "pillar":  # the proud left side stands out; the right side does not
        local = trimesh.transform_points(emap.foot, np.linalg.inv(part.placement))
        assert emap.distance_mm[local[:, 0] < -250].mean() > 0.3
        assert abs(emap.distance_mm[local[:, 0] > 0].mean()) < 0.05


def test_table1_carries_the_models_sigma_the_measured_spread_and_the_truth(runs):
    for name, loop in runs.items():
        first, last = loop.records[0], loop.records[-1]
        # the points' spread about the fused surface is noise at the level of a point: within
        # a factor 2 of the RMS of their own σ (how close the two are is issue 16's budget)
        point_sigma = np.sqrt(np.mean(np.concatenate([s.sigma_mm for s in loop.scans]) ** 2))
        assert 0.5 * point_sigma < last.measured_sigma_mm < 2.0 * point_sigma, name
        # the model's σ of the fused surface falls where scans are added, over what V0
        # measured (the table's σ is over what is measured by then: views into the hard
        # places it adds may raise it, as the step block's k = 1 does); the spread does not
        v0 = evaluate(loop.surf, loop.measurable, loop.scans[:first.new_viewpoints],
                      loop.ctx.device)
        seen = v0.covered & loop.surf.expected
        rms = [fused_sigma(loop.surf, e.sigma_mm, seen) for e in (v0, loop.evaluation)]
        assert rms[0] == pytest.approx(first.sigma_mm, rel=0.02), name  # as the table has it
        assert rms[1] < rms[0], name
        assert abs(last.measured_sigma_mm - first.measured_sigma_mm) < 0.3 * point_sigma, name
        # the truth is known for the samples: the fused surface's error, finite and small
        assert 0 < last.truth_rms_mm < last.measured_sigma_mm, name
        row = last.as_dict()
        assert {"sigma_mm", "measured_sigma_mm", "truth_rms_mm"} <= set(row)


def test_align_heights_recovers_a_small_rigid_motion_on_a_curved_surface():
    from core.evaluation.registration import align_heights

    part, _ = load_sample("glossy_dome")
    surf = surface(part, None)
    p, n = surf.points, surf.normals
    omega, t = np.array([2e-4, -1e-4, 3e-4]), np.array([0.03, -0.02, 0.04])  # rad, mm
    centre = p.mean(axis=0)
    height = np.einsum("ij,ij->i", np.cross(omega, p - centre) + t, n)
    rng = np.random.default_rng(0)
    noisy = height + rng.normal(0, 0.005, len(p))
    fit = align_heights(p, n, noisy, np.full(len(p), 4e4), np.zeros(len(p)),
                        np.full(len(p), 4e4))
    moved = trimesh.transform_points(p + height[:, None] * n, fit.transform)
    left = np.einsum("ij,ij->i", moved - p, n)
    # a surface of revolution: its spin about the axis moves no point off it, so the fit has
    # five directions it can see, and what it cannot see moves nothing along the normals
    assert fit.rank == 5 and fit.overlap == len(p)
    assert np.sqrt(np.mean(left ** 2)) < 0.003  # from 0.05 mm down to the noise's share
    # a patch where the surface really differs does not tilt the fit (Tukey)
    noisy[p[:, 0] > np.percentile(p[:, 0], 90)] += 0.5
    robust = align_heights(p, n, noisy, np.full(len(p), 4e4), np.zeros(len(p)),
                           np.full(len(p), 4e4))
    moved = trimesh.transform_points(p + height[:, None] * n, robust.transform)
    assert np.sqrt(np.mean(np.einsum("ij,ij->i", moved - p, n) ** 2)) < 0.005
    # too little overlap, or a jump no pose error makes: left as it is
    few = np.zeros(len(p))
    few[:10] = 1.0
    assert align_heights(p, n, noisy, few, np.zeros(len(p)), few).rank == 0
    assert align_heights(p, n, 2.0 * n[:, 2], np.ones(len(p)), np.zeros(len(p)),
                         np.ones(len(p))).rank == 0  # 2 mm up


def test_overlapping_scans_agree_once_aligned_though_the_robot_misplaced_them():
    from core.evaluation.evaluator import align, scan_heights

    part, ws, surf = flat_plate(0.15, 0.01)
    tc = TaskConstraints(resolution_px=(320, 256))
    device = build_sensor(tc)
    a = measure(ws, looking_at([520.0, 0, 0], [0, 0, -1], 600.0, up=(0, 1, 0)), device, rng=1)
    b = measure(ws, looking_at([580.0, 20, 0], [0.2, 0, -1], 600.0, up=(0, 1, 0)), device, rng=2)
    radius = 1.5 * surf.spacing_mm
    (wa, ha), wb = scan_heights(surf, a, radius), scan_heights(surf, b, radius)[0]
    both = (wa > 0) & (wb > 0) & (surf.normals[:, 2] > 0.9)
    noise = np.sqrt(np.mean(1 / wa[both] + 1 / wb[both]))  # the cells' means differ by this

    def gap(scan):
        return np.sqrt(np.nanmean((scan_heights(surf, scan, radius)[1] - ha)[both] ** 2))

    moved, fit = align(surf, b, [a], radius)
    assert fit.rank == 3  # a plane fixes its height and two tilts
    before, after = gap(b), gap(moved)
    assert before > 2 * noise  # the robot's error, 0.15 mm and 0.01° per view
    assert after < 1.3 * noise  # what is left is the noise of the cells' means
    # the truth agrees: the moved scan lies where the first one does, not off by the pose
    assert abs(np.nanmedian(scan_heights(surf, moved, radius)[1][both])
               - np.nanmedian(ha[both])) < 0.01


@pytest.fixture
def own_setups(tmp_path):
    """Setups kept in a folder of this test's own (no other process writes one there)."""
    before = keep_setups_in(tmp_path / "setups")
    forget_setups()
    yield tmp_path / "setups"
    forget_setups()
    keep_setups_in(before)


def test_the_view_count_does_not_follow_the_noise_seed(own_setups):
    # v_k reads the surface, not the robot's pose offsets between views, so the seed of the
    # noise and the pose error leaves the plan's size within ±25 % of its median (issue 16)
    part, world = load_sample("pillar")
    counts, first = [], set()
    for seed in (0, 1, 2):
        forget_setups()  # each f0 computed, not reused: the same whatever the seed
        fresh = FeedbackLoop(part, world, Settings.of(SMALL), seed=seed)
        assert not fresh.setup_reused
        loop = planned("pillar", SMALL, seed)  # the whole plan, shared with other tests
        assert loop.stop["reason"] == "converged" and loop.records[-1].q < 0.025, seed
        counts.append(len(loop.viewpoints))
        for views in (fresh.viewpoints, loop.viewpoints):
            first.add(tuple(tuple(np.round(v.position, 6)) for v in views if v.k == 0))
    assert len(first) == 1  # f0 is the same plan whatever the seed
    median = np.median(counts)
    assert all(abs(c - median) <= 0.25 * median for c in counts), counts


def test_v_k_reads_scans_that_disagree_not_the_noise_they_agree_within():
    # the robot misplaces each view by 0.1 mm: unaligned, the re-measured surface moves by
    # it and v_k says so; aligned onto Pc, what moves it is the points' noise, which v_k
    # takes out, while the plain RMS change still holds that noise
    part, world = load_sample("pillar")
    v = {}
    for align in ("false", "true"):
        values = settings.parse_assignments([
            "tc.resolution_px=320x256", "loop.max_iter=1", "world.pose_error_mm=0.1",
            f"loop.align_scans={align}"])
        loop = FeedbackLoop(part, world, Settings.of(values), seed=3)
        loop.run()
        v[align] = loop.records[1]
    assert v["false"].v_mm > 0.03
    assert v["true"].v_mm < 0.01
    assert v["true"].change_rms_mm > 2 * v["true"].v_mm


def test_a_plan_that_reuses_f0_and_its_measurable_surface_is_the_plan_computed_afresh(
        own_setups):
    # f0 and the measurable surface read the part, TC, sensor, material, plan settings and
    # arm; not the seed, the world or the loop's settings, so they are computed once
    part, world = load_sample("pillar")
    values = settings.parse_assignments(["tc.resolution_px=160x128", "loop.max_iter=1"])
    own_setups.mkdir()
    (own_setups / "setup-0123456789-of-other-code.pkl").write_bytes(b"")
    fresh = FeedbackLoop(part, world, Settings.of(values), seed=4)
    again = FeedbackLoop(part, world, Settings.of(values), seed=4)
    other = FeedbackLoop(part, world, Settings.of({**values, "loop.w": 0.5,
                                                   "world.pose_error_mm": 0.05}), seed=5)
    closer = FeedbackLoop(part, world, Settings.of({**values, "tc.standoff_mm": 560.0}), seed=4)
    assert (fresh.setup_reused, again.setup_reused, other.setup_reused,
            closer.setup_reused) == (False, True, True, False)
    # one file per setup, for any process; a file of other code is deleted
    assert len(list(own_setups.glob("*.pkl"))) == 2
    assert not (own_setups / "setup-0123456789-of-other-code.pkl").exists()
    forget_setups(files=False)  # as a new process: nothing in memory, the files there
    read = FeedbackLoop(part, world, Settings.of(values), seed=4)
    assert read.setup_reused and not read.measurable.flags.writeable
    for loop in (fresh, again, read):
        loop.run()

    def untimed(loop):
        return [{k: v for k, v in r.as_dict().items() if k not in ("time_s", "timing_s")}
                for r in loop.records]
    assert untimed(again) == untimed(fresh) == untimed(read)
    assert [v.position.tolist() for v in again.viewpoints] == [
        v.position.tolist() for v in fresh.viewpoints]
    assert np.array_equal(again.measurable, fresh.measurable)
    assert not again.measurable.flags.writeable  # shared: no plan may change it
    # Table 1's time counts f0 as it took when computed; the arm's share likewise
    assert again._setup_s > 0.5 * fresh._setup_s  # f0 and the measurable surface dominate
    assert again.setup_robot_s == fresh.setup_robot_s > 0
    assert [v.position.tolist() for v in closer.viewpoints] != [
        v.position.tolist() for v in fresh.viewpoints]


def test_plans_that_start_together_compute_their_setup_once(own_setups):
    # a class pressing "Plan V0" at once: one session computes f0, the others wait for it
    from concurrent.futures import ThreadPoolExecutor

    part, world = load_sample("pillar")
    values = settings.parse_assignments(["tc.resolution_px=160x128", "loop.max_iter=0"])
    with ThreadPoolExecutor(3) as pool:
        loops = list(pool.map(
            lambda seed: FeedbackLoop(part, world, Settings.of(values), seed=seed), range(3)))
    assert sorted(loop.setup_reused for loop in loops) == [False, True, True]
    assert len({tuple(map(id, loop.viewpoints)) for loop in loops}) == 1
    assert len({len(loop.reach_test.answers()[0]) for loop in loops}) == 1


def test_processes_that_ask_for_one_setup_at_once_compute_it_once(tmp_path):
    # two processes' setups (each its own memory) on one folder, as a sweep's two workers:
    # the second waits on the key's lock file for the first, then reads its file
    import threading

    from core.feedback.setup_cache import Setup, SetupCache

    made = []

    def make():
        made.append(threading.get_ident())
        time.sleep(0.5)  # long enough for the other to ask meanwhile
        return Setup(viewpoints=(), witnesses=(), sensor_measurable=np.zeros(4, bool),
                     measurable=np.ones(4, bool), reach=(), time_s=0.5, robot_s=0.0)

    workers = [SetupCache(8, tmp_path) for _ in range(2)]
    got = [None, None]
    threads = [threading.Thread(target=lambda i=i: got.__setitem__(
        i, workers[i].get_or_make("pillar-key", make))) for i in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert len(made) == 1
    assert sorted(kept for _, kept in got) == [False, True]
    assert all(setup.measurable.all() and not setup.sensor_measurable.any() for setup, _ in got)
    assert len(list(tmp_path.glob("setup-*-pillar-key.pkl"))) == 1
    # a folder that cannot be written (here a path through a file): no lock and no file,
    # the setup computed and kept in memory all the same
    (tmp_path / "a-file").write_text("")
    unwritable = SetupCache(8, tmp_path / "a-file" / "setups")
    assert [unwritable.get_or_make("k", make)[1] for _ in range(2)] == [False, True]
    assert len(made) == 2


def test_f0_that_finds_no_view_says_what_to_check(monkeypatch, own_setups):
    import core.feedback.loop

    monkeypatch.setattr(core.feedback.loop, "initial_viewpoints", lambda *args: ([], None))
    part, world = load_sample("pillar")
    values = settings.parse_assignments(["tc.resolution_px=160x128"])
    with pytest.raises(InputError, match=r"for pillar that the PUMA 560 reaches under these "
                       r"task constraints; check tc.fov_mm, tc.standoff_mm, plan.fixture and "
                       r"the cell \(python -m core place PART finds a placement in reach"):
        FeedbackLoop(part, world, Settings.of(values))
    with pytest.raises(InputError, match=r"for pillar under these task constraints; check "
                       r"tc.fov_mm, tc.standoff_mm, plan.fixture$"):
        FeedbackLoop(part, world, Settings.of({**values, "loop.require_reach": False}))
