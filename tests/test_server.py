"""What lets one server carry a class: the planner gate, uploads loaded in a child process
with limits, spooled plans that step on as before, finished plans kept on disk, bounded memos."""

import os
import pickle
import runpy
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from core.runtime import kept_files, plan_cache
from core.errors import InputError
from core.runtime.gate import Gate
from core.feedback.loop import FeedbackLoop
from core.feedback.setup_cache import KeptScan
from core.model.part import load_isolated, load_part
from core.model.samples import load_sample, placed_in_cell
from core.settings import Settings

QUICK = {"tc.resolution_px": (320, 256)}


def test_the_gate_lets_its_slots_in_at_once_and_the_rest_in_the_order_they_came():
    gate, lock = Gate(slots=2), threading.Lock()
    entered, inside, most = [], [0], [0]

    def worker(n):
        with gate.hold(poll_s=0.05):
            with lock:
                entered.append(n)
                inside[0] += 1
                most[0] = max(most[0], inside[0])
            time.sleep(0.15)
            with lock:
                inside[0] -= 1

    threads = []
    for n in range(6):
        threads.append(threading.Thread(target=worker, args=(n,)))
        threads[-1].start()
        time.sleep(0.02)  # they arrive in this order
    for t in threads:
        t.join(10)
    assert most[0] == 2 and entered == list(range(6))
    assert gate.running == 0 and gate.waiting == 0


def test_a_waiter_hears_of_its_place_when_the_line_moves_not_at_every_look():
    gate = Gate(slots=1)
    release, heard = threading.Event(), {1: [], 2: []}

    def holder():
        with gate.hold():
            release.wait(5)

    def waiter(n):
        with gate.hold(lambda place, running: heard[n].append((place, running)),
                       poll_s=0.02, heartbeat_s=60):
            time.sleep(0.3 if n == 1 else 0)

    threads = [threading.Thread(target=holder)] + [
        threading.Thread(target=waiter, args=(n,)) for n in (1, 2)]
    for t in threads:
        t.start()
        time.sleep(0.05)
    time.sleep(0.5)  # 25 looks each at an unchanged line
    release.set()
    for t in threads:
        t.join(5)
    assert heard[1] == [(1, 1)]  # next, behind the holder, until its turn
    # second; then next, behind the first waiter (and it may hear the moment between the
    # holder leaving and the first waiter going in: second, none running)
    assert heard[2] in ([(2, 1), (1, 1)], [(2, 1), (2, 0), (1, 1)])


def test_a_waiter_that_goes_away_gives_up_its_place_and_the_line_moves_on():
    gate = Gate(slots=1)
    places, release = [], threading.Event()

    def holder():
        with gate.hold():
            release.wait(5)

    first = threading.Thread(target=holder)
    first.start()
    time.sleep(0.05)

    def leave(place, running):
        places.append((place, running))
        raise KeyboardInterrupt  # the browser went away

    with pytest.raises(KeyboardInterrupt):
        with gate.hold(leave):
            pass
    assert places == [(1, 1)] and gate.waiting == 0
    release.set()
    first.join(5)
    with gate.hold():  # nobody is left holding a place
        assert gate.running == 1


def test_an_upload_is_loaded_in_a_child_within_its_time_and_triangle_limits():
    box = trimesh.creation.box((40, 30, 20)).export(file_type="stl")
    part = load_isolated(box, name="box", file_type="stl")
    assert part.n_triangles == load_part(box, name="box", file_type="stl").n_triangles == 12
    with pytest.raises(InputError, match="more than the 10"):
        load_isolated(box, name="box", file_type="stl", max_triangles=10)
    with pytest.raises(InputError, match="is not a STL mesh file"):
        load_isolated(b"solid? no", name="junk", file_type="stl")
    fine = trimesh.creation.icosphere(subdivisions=6, radius=50).export(file_type="stl")
    start = time.perf_counter()
    with pytest.raises(InputError, match="took over 0.05 s and was stopped"):
        load_isolated(fine, name="sphere", file_type="stl", timeout_s=0.05)
    assert time.perf_counter() - start < 10


def test_a_child_of_the_server_runs_none_of_the_app():
    # the server's __main__ is app.py; multiprocessing's children (uploads, Dask workers)
    # run it as __mp_main__ before their work (runpy.run_path, as multiprocessing.spawn
    # does): before, every child imported Streamlit and ran the Part page, 1-3 s each
    names = runpy.run_path(str(Path(__file__).parent.parent / "app.py"), run_name="__mp_main__")
    assert not {name for name in names if not name.startswith("__")}, sorted(names)


@pytest.fixture(scope="module")
def plate():
    part, world = load_sample("two_tone_plate")
    return placed_in_cell(part, world, Settings.of(QUICK)), world


def test_a_slim_plan_keeps_a_fifth_of_the_arrays_in_files_and_steps_on_exactly_as_before(plate):
    values = {**QUICK, "loop.q_tol": 1e-6, "loop.max_iter": 2}
    full = FeedbackLoop(*plate, Settings.of(values), seed=3)
    full.step()
    full.step()
    slim = FeedbackLoop(*plate, Settings.of(values), seed=3)
    slim.step()
    before = sum(a.nbytes for s in slim.scans for a in vars(s).values()
                 if isinstance(a, np.ndarray))
    measured = [(s.points, s.sigma_mm, s.causes) for s in slim.scans]
    slim.spool_scans()
    spooled = sum(sum(s.spooled.sizes) for s in slim.scans)
    assert all(isinstance(s, KeptScan) for s in slim.scans) and spooled < 0.3 * before
    assert not any(isinstance(a, np.ndarray) for s in slim.scans for a in vars(s).values())
    for s, (points, sigma, causes) in zip(slim.scans, measured):  # in the spool's files
        assert s.spooled.path.is_file() and s.n_points == len(points)
        assert np.array_equal(s.points, points.astype(np.float32))
        assert np.array_equal(s.sigma_mm, sigma.astype(np.float32))
        assert np.array_equal(s.causes, causes)
    again = pickle.loads(pickle.dumps(slim))  # as the disk cache keeps it
    record = again.step()
    assert record.q == full.records[1].q and record.viewpoints == full.records[1].viewpoints
    assert np.allclose(again.cloud_at(1), full.cloud_at(1), atol=1e-4)
    assert np.allclose(again.sigma_at(1), full.sigma_at(1), rtol=1e-6)


def test_a_finished_plan_is_written_once_and_read_back_the_same(plate, tmp_path,
                                                                monkeypatch):
    values = {**QUICK, "loop.max_iter": 0}
    (tmp_path / "plate-0123456789-0000000000000000.pkl").write_bytes(b"of other code")
    first = plan_cache.finished(*plate, Settings.of(values), 0, tmp_path)
    (path,) = tmp_path.glob("*.pkl")  # written, and the plan of other code deleted
    assert not list(tmp_path.glob(".*"))  # no temporary file is left
    monkeypatch.setattr("core.feedback.loop.FeedbackLoop.run",
                        lambda self: pytest.fail("planned again"))
    second = plan_cache.finished(*plate, Settings.of(values), 0, tmp_path)
    assert [r.q for r in second.records] == [r.q for r in first.records]
    assert second.stop == first.stop and len(second.viewpoints) == len(first.viewpoints)
    other = plan_cache.plan_name(plate[0], Settings.of(values), 1)
    assert other != path.name  # another seed is another plan
    # and another version of a library the plan comes from: the cached file is not read
    versions = plan_cache.library_versions()
    assert versions["numba"] != "absent" and versions["open3d-cpu"] != "absent"
    monkeypatch.setattr(kept_files, "library_versions", lambda: {**versions, "numba": "0.1"})
    plan_cache.fingerprint.cache_clear()
    try:
        assert plan_cache.plan_name(plate[0], Settings.of(values), 0) != path.name
    finally:
        monkeypatch.undo()
        plan_cache.fingerprint.cache_clear()
    assert plan_cache.plan_name(plate[0], Settings.of(values), 0) == path.name


def test_the_plan_folder_drops_plans_of_other_code_and_the_least_recently_used(tmp_path):
    import os

    current = [tmp_path / f"pillar-{plan_cache.fingerprint()[:10]}-{k:016x}.pkl"
               for k in range(4)]
    stale = [tmp_path / "pillar-0070f2af838ca2e8.pkl",  # named before names held the code's
             tmp_path / "pillar-0123456789-0000000000000000.pkl"]  # of other code
    for age, path in enumerate(current + stale):  # current[0] the newest
        path.write_bytes(b"x" * 1000)
        os.utime(path, (1e9 - age, 1e9 - age))
    (tmp_path / "notes.txt").write_text("not a plan")
    gone = plan_cache.prune(tmp_path, max_bytes=2500)
    assert sorted(gone) == sorted(stale + current[2:])  # 2,000 bytes kept, newest first
    assert sorted(tmp_path.iterdir()) == sorted([*current[:2], tmp_path / "notes.txt"])
    assert plan_cache.prune(tmp_path, max_bytes=10) == [current[1]]  # the newest always stays


def test_the_pages_memo_keeps_the_last_few_results_of_each_plan():
    from pages import common

    class Plan:  # a stand-in owner (weak-referenceable)
        pass

    owner, calls = Plan(), []
    for key in range(common.MEMO_ENTRIES + 3):
        common.memo(owner, key, lambda: calls.append(1) or np.zeros(10))
    assert len(common._MEMO[owner]) == common.MEMO_ENTRIES
    common.memo(owner, common.MEMO_ENTRIES + 2, lambda: pytest.fail("computed again"))
    del owner
    assert not any(isinstance(o, Plan) for o in common._MEMO.keys())


def test_the_servers_start_resolution_is_read_and_a_bad_one_stops_make_run_in_one_line():
    assert plan_cache.app_defaults({"PLANNER_RESOLUTION": " 320x256 "}) == QUICK
    assert plan_cache.app_defaults({}) == {"tc.resolution_px": (640, 512)}
    with pytest.raises(InputError, match="PLANNER_RESOLUTION='10x10'.*too small to measure"):
        plan_cache.app_defaults({"PLANNER_RESOLUTION": "10x10"})
    # `make run` plans the samples first (python -m core.runtime.plan_cache): it stops there, exit 2
    result = subprocess.run([sys.executable, "-m", "core.runtime.plan_cache"],
                            cwd=Path(__file__).resolve().parent.parent, capture_output=True,
                            text=True, timeout=120,
                            env={**os.environ, "PLANNER_RESOLUTION": "1280"})
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1, result.stderr
    assert lines[0].startswith("error: PLANNER_RESOLUTION='1280'") and "e.g. 320x256" in lines[0]
