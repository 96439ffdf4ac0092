"""One seed, one plan, whatever runs beside it: a plan's result (views, reach, Q, σ, coverage,
map and program) is a function of its inputs (part, settings, seed), the same cold, after
other plans, and in two processes at once; and every view its report calls reachable is
reachable when a fresh process checks it again from the report's own numbers."""

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from core import settings
from core.feedback.setup_cache import forget_setups, keep_setups_in
from core.cli.report import plan_report
from core.model.samples import resolve_part
from core.settings import Settings

ROOT = Path(__file__).resolve().parent.parent
PART, SEED = "pillar", 0  # the quickest sample to plan: about 5 s at this resolution
ARGS = ["--resolution", "160x128", "--max-iter", "1", "--seed", str(SEED)]
VALUES = settings.parse_assignments(["tc.resolution_px=160x128", "loop.max_iter=1"])
CLOCKS = {"time_s", "timing_s"}  # what a plan reads off the clock: all else must agree

# a plan as the command line makes it, but with f0 and the measurable surface computed in
# memory, not read from out/setups: a process that starts cold
COLD = ("import sys; from core.feedback.setup_cache import keep_setups_in; keep_setups_in(None); "
        "from core.__main__ import main; sys.exit(main(sys.argv[1:]))")


def recheck(report_path: str, part_name: str = PART, assignments=None, units=None) -> list:
    """Each view of the report at ``report_path`` (a plan of ``part_name``, a sample or a mesh
    file in ``units``, with the settings ``assignments``, "key=value" strings: the test's own
    by default) asked again in this process, cold: a fresh
    :class:`~core.planning.reachable.ReachTest` of the plan's cell and a bare
    :func:`core.robot.reach` of the pose it holds, from the report's numbers; and whether the
    joints of its target in program.json beside the report are, modulo whole turns, among the
    configurations that hold it (:func:`core.robot.configurations`, cold). A second setup's
    report (setup-2/report.json) is checked with the part where that setup placed it. One
    dict per view:
    the report's reach and joints, and the answers (benchmarks/bench_recheck.py asks it of
    every benchmark plan)."""
    from core.cli.export import viewpoint_from_record
    from core.planning.coverage import surface
    from core.planning.reachable import ReachTest
    from core.robot import configurations, reach
    from core.model.turntable import Turntable

    values = VALUES if assignments is None else settings.parse_assignments(assignments)
    part, _ = resolve_part(part_name, units, Settings.of(values))
    report = json.loads(Path(report_path).read_text())
    placement = np.array(report["robot"]["part_placement_mm"])
    if not np.allclose(placement, part.placement, atol=1e-6):  # a second setup's report
        part = dataclasses.replace(part, placement=placement)  # the part as it stands there
    plan, robot = settings.build("plan", values), settings.build("robot", values)
    mesh = surface(part, plan.fixture_z(part), plan.coverage_spacing_mm).mesh
    table_z = part.cell["table_z_mm"]
    test = ReachTest(robot, mesh, table_z, Turntable.of(part.cell.get("turntable")))
    program = json.loads((Path(report_path).parent / "program.json").read_text())
    targets = {t["viewpoint"]: np.array(t["joints_deg"]) for t in program["targets"]}
    out = []
    for record in report["viewpoints"]:
        view = viewpoint_from_record(record)
        fresh, bare = test.reach(view), reach(test.held_pose(view), robot, mesh, table_z,
                                              rolls=False)
        held = configurations(test.held_pose(view), robot, test.mesh_at(view.table_deg), table_z)
        target = targets.get(view.id, np.full(len(held[0]) if len(held) else 6, np.nan))
        turns = (target - held + 180.0) % 360.0 - 180.0  # (c, nq) deg
        out.append({"id": record["id"], "reported": [record["reachable"], record["joints_deg"]],
                    "fresh": [fresh.reachable, fresh.joints_deg, fresh.reason],
                    "bare": [bare.reachable, bare.joints_deg, bare.reason],
                    "target_held": bool((np.abs(turns).max(axis=1) < 1e-3).any())})
    return out


def without_clocks(data):
    """``data`` (a report or a program, as JSON reads it) without its clock readings."""
    if isinstance(data, dict):
        return {k: without_clocks(v) for k, v in data.items() if k not in CLOCKS}
    if isinstance(data, list):
        return [without_clocks(v) for v in data]
    return data


def read(folder: Path) -> dict:
    """A plan's report.json and program.json, without their clock readings."""
    return {name: without_clocks(json.loads((folder / f"{name}.json").read_text()))
            for name in ("report", "program")}


@pytest.fixture(scope="module")
def plans(tmp_path_factory):
    """The plan of PART at SEED made four ways: two processes at once (the command line, its
    setups shared through out/setups; and one that keeps none), and, meanwhile, this process
    cold (its own setups folder, empty), then after a plan of another part with another seed
    (its f0, measurable surface and V0's scans), then again (f0 and the measurable surface
    reused, with the arm's answers)."""
    root = tmp_path_factory.mktemp("plans")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    runs = {name: subprocess.Popen([sys.executable, *how, "plan", PART, *ARGS, "--quiet",
                                    "--out", str(root / name)], cwd=ROOT, env=env,
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            for name, how in (("cli", ["-m", "core"]), ("cold process", ["-c", COLD]))}
    before = keep_setups_in(root / "setups")
    forget_setups(files=False)
    try:
        part, world = resolve_part(PART, None, Settings.of(VALUES))
        plan_report(part, world, VALUES, seed=SEED, out=root / "cold")
        other, other_world = resolve_part("two_tone_plate", None, Settings.of(VALUES))
        plan_report(other, other_world, {**VALUES, "loop.max_iter": 0}, seed=3)
        plan_report(part, world, VALUES, seed=SEED, out=root / "after others")
    except BaseException:
        for run in runs.values():
            run.kill()
        raise
    finally:
        forget_setups(files=False)
        keep_setups_in(before)
    for name, run in runs.items():
        _, err = run.communicate(timeout=300)
        assert run.returncode == 0, (name, err)
    return {name: read(root / name)
            for name in ("cold", "after others", "cli", "cold process")}, root


def test_one_seed_gives_one_plan_cold_after_other_plans_and_in_two_processes_at_once(plans):
    made, _ = plans
    cold = made["cold"]
    assert len(cold["report"]["viewpoints"]) >= 5 and cold["program"]["targets"]
    for name in ("after others", "cli", "cold process"):
        other = made[name]
        report = other["report"]
        assert report["viewpoints"] == cold["report"]["viewpoints"], name  # views and reach
        assert [(r["Q"], r["sigma_mm"], r["coverage"]) for r in report["iterations"]] == [
            (r["Q"], r["sigma_mm"], r["coverage"]) for r in cold["report"]["iterations"]], name
        assert report == cold["report"], name  # and all else: the map, the program's figures
        assert other["program"] == cold["program"], name  # targets, moves, via points


def test_a_view_held_rolled_is_answered_as_a_fresh_reach_of_the_rolled_view_in_any_order():
    """With the camera off the flange's axis a roll about the view axis moves every joint, so
    the arm holds some views only rolled. The rolled view is what the plan scans and reports:
    its answer is a bare reach of it (no roll search's leftovers), and asking the same views
    in the other order, in another test, gives the same views held, with the same joints."""
    from core.planning.reachable import ReachTest
    from core.robot import RobotSettings, reach
    from core.model.samples import load_sample
    from core.model.viewpoint import as_reported, looking_at

    mesh = load_sample("step_block")[0].placed()
    robot = RobotSettings(tool_xyz_mm=(60.0, 0.0, 150.0), tool_rpy_deg=(0.0, 10.0, 0.0))
    rng = np.random.default_rng(5)
    centre = mesh.bounds.mean(axis=0)
    views = [looking_at(centre + rng.uniform(-150, 150, 3) * [1, 1, 0.2],
                        rng.normal(size=3) * [1, 1, 0.4] + [0, 0, -1.2], rng.uniform(300, 700),
                        up=rng.normal(size=3)) for _ in range(300)]
    forward, backward = ReachTest(robot, mesh, -500.0), ReachTest(robot, mesh, -500.0)
    held = [forward(v) for v in views]
    rolled = [h for v, h in zip(views, held) if h is not None and h is not v]
    assert len(rolled) >= 5  # 11 of the 142 held, at writing
    for view in rolled:
        bare = reach(as_reported(view), robot, mesh, -500.0, rolls=False)
        assert forward.reach(view) == bare and bare.reachable
    again = [backward(v) for v in views[::-1]][::-1]
    assert [None if h is None else ReachTest.key(h) for h in again] == [
        None if h is None else ReachTest.key(h) for h in held]
    assert [backward.reach(h) for h in again if h is not None] == [
        forward.reach(h) for h in held if h is not None]


def test_moves_planned_in_threads_at_once_are_the_moves_planned_alone():
    """OMPL's random seed and log level are the process's: the searches of two sessions of
    the app's server at once, each seeded, would draw each other's random numbers (without
    the lock around a search, about half the paths of eight threads at once differed)."""
    import threading

    from core.robot import program
    from core.robot import RobotSettings
    from core.model.viewpoint import Viewpoint
    from tests.test_program import CORNERED, block, held

    moves = []
    for model, top, footprint, y, z in CORNERED.values():  # the PUMA 560's and the UR5's
        robot, part = RobotSettings(model=model), block(top, footprint)
        qa, qb = (held(Viewpoint([600.0, s * y, z], [0, 0, -1], [0, 1, 0], 400.0), robot, part)
                  for s in (-1, 1))
        moves.append((qa, qb, robot, part, -500.0))
    alone = [program.planned_path(*move)[0] for move in moves]
    assert all(path is not None and len(path) > 2 for path in alone)
    paths = [None] * 8

    def plan(i):
        paths[i] = program.planned_path(*moves[i % 2])[0]

    threads = [threading.Thread(target=plan, args=(i,)) for i in range(8)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert paths == alone * 4


def test_every_view_a_report_calls_reachable_is_reachable_in_a_fresh_process(plans):
    _, root = plans
    code = ("import json, sys; from tests.test_determinism import recheck; "
            "print(json.dumps(recheck(sys.argv[1])))")
    run = subprocess.run([sys.executable, "-c", code, str(root / "cli" / "report.json")],
                         cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    checked = json.loads(run.stdout)
    assert checked and all(c["reported"][0] for c in checked)  # reach is required: all held
    for c in checked:  # the same answer, the same joints, asked either way
        assert c["fresh"][:2] == c["bare"][:2] == c["reported"], c
        assert c["target_held"], c  # the program's joints: a cold solution, none from warm IK

