"""Scans from outside the loop (core.cli.scan_folder): a plan's scans written in the robot base
frame and read back give the plan's own coverage, Q and next views; scans without σ or cause
maps are judged from their points; bad folders exit 2 with one line.

The simulator is the outside sensor: the glossy dome (its glare is what a cause map tells)
planned at 320 x 256 with ``--save-scans``."""

import contextlib
import dataclasses
import json
import shutil
import subprocess
import types
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

from core.cli import scan_folder
from core.__main__ import main
from core.model.cell import turntable_of
from core.errors import InputError
from core.cli.export import write_png, write_points
from core.feedback.loop import FeedbackLoop
from core.model.samples import load_sample, resolve_part
from core.scanner import build_world_scene
from core.settings import Settings, build, parse_assignments
from core.model.viewpoint import looking_at

ROOT = Path(__file__).resolve().parent.parent
PART, SEED = "glossy_dome", 1
SMALL = ["--resolution", "320x256", "--seed", str(SEED)]


def run_here(capfd, *args):
    """``python -m core *args`` run by ``main`` in this process; its output at the file
    descriptors (what C libraries print too)."""
    capfd.readouterr()
    with contextlib.chdir(ROOT):
        code = main(list(args))
    out, err = capfd.readouterr()
    return subprocess.CompletedProcess(args, code, out, err)


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    """The dome planned with its scans saved: (report.json, the scans folder)."""
    folder = tmp_path_factory.mktemp("dome")
    code = main(["plan", PART, *SMALL, "--quiet", "--out", str(folder / "plan"),
                 "--save-scans", str(folder / "scans")])
    assert code == 0
    return json.loads((folder / "plan" / "report.json").read_text()), folder / "scans"


def read_back(scans: Path):
    """The folder read and stepped through the loop, as ``python -m core loop`` does."""
    header, values = scan_folder.read_header(scans)
    part, _ = resolve_part(PART, None, Settings.of(values))
    scan_folder.check_part(header, part)
    return part, scan_folder.read_scans(scans, header, values, part), values


def subset(scans: Path, to: Path, keep) -> Path:
    """A copy of the folder with only the scans ``keep(record)`` says, scans.json rewritten."""
    header = json.loads((scans / "scans.json").read_text())
    header["scans"] = [r for r in header["scans"] if keep(r)]
    to.mkdir()
    for record in header["scans"]:
        for name in (record["file"], record["causes"]):
            if name:
                shutil.copy(scans / name, to / name)
    (to / "scans.json").write_text(json.dumps(header))
    return to


def same_views(records, views) -> bool:
    """Report records and viewpoints name the same poses, shots and causes."""
    return len(records) == len(views) and all(
        np.allclose(r["position_mm"], v.position, atol=1e-4)
        and np.allclose(r["direction"], v.direction, atol=1e-6)
        and np.allclose(r["up"], v.up, atol=1e-6)
        and (r["shots"], r["cause"], r["k"]) == (v.shots, v.cause, v.k)
        for r, v in zip(records, views))


def test_saved_scans_are_in_the_base_frame_with_their_sigma_views_and_robot_poses(planned):
    report, scans = planned
    header = json.loads((scans / "scans.json").read_text())
    assert header["format"] == "core.scans" and header["version"] == 1
    assert header["part"]["name"] == PART and header["seed"] == SEED
    assert header["settings"]["tc.resolution_px"] == [320, 256]
    assert [r["viewpoint"]["id"] for r in header["scans"]] == \
        [v["id"] for v in report["viewpoints"]]
    assert [r["k"] for r in header["scans"]] == [v["k"] for v in report["viewpoints"]]
    for record, view in zip(header["scans"], report["viewpoints"]):
        assert record["viewpoint"]["position_mm"] == view["position_mm"]
        # the sensor pose the joints put it at is the view's (forward kinematics)
        pose = np.array(record["robot"]["sensor_pose_mm"])
        np.testing.assert_allclose(pose[:3, 3], view["position_mm"], atol=0.01)
        np.testing.assert_allclose(pose[:3, 2], view["direction"], atol=1e-4)
        assert record["robot"]["joints_deg"] == view["joints_deg"]
        cloud = o3d.t.io.read_point_cloud(str(scans / record["file"]))
        assert {"sigma_mm", "normals", "positions"} <= set(cloud.point)
        assert len(cloud.point.positions) == record["points"] > 1000
        assert cloud.point.positions.dtype == o3d.core.float64  # exact read-back


def test_read_back_gives_the_in_process_coverage_q_and_next_views(planned):
    report, scans = planned
    part, read, values = read_back(scans)
    assert [len(r) for r in read.rounds] == [
        sum(v["k"] == k for v in report["viewpoints"]) for k in range(len(read.rounds))]
    loop = FeedbackLoop(part, None, Settings.of(values), seed=SEED)  # no world: M alone
    assert same_views([v for v in report["viewpoints"] if v["k"] == 0], loop.pending)
    for k, round_ in enumerate(read.rounds):
        record = loop.step(round_)
        made = report["iterations"][k]
        assert record.coverage == pytest.approx(made["coverage"], abs=1e-6)
        assert record.q == pytest.approx(made["Q"], abs=1e-6)
        # every figure of Table 1 as report.json rounds it (to 1e-6), but the clock's and
        # the truth's (the loop reads none)
        row = {key: value for key, value in record.as_dict().items()
               if key not in ("time_s", "timing_s", "truth_rms_mm")}
        assert row == {key: made[key] for key in row}
        if loop.stop is None:  # g_k plans what the plan scanned next
            assert same_views([v for v in report["viewpoints"] if v["k"] == k + 1],
                              loop.pending)
    assert loop.stop == report["stop"] and loop.pending == []


def test_scans_in_another_order_take_their_planned_views_and_unplanned_ones_join_v(planned):
    _, scans = planned
    part, read, values = read_back(scans)
    loop = FeedbackLoop(part, None, Settings.of(values), seed=SEED)
    loop.step(read.rounds[0])
    first, second = loop.pending
    of_first, of_second = read.rounds[1]
    # the cell scanned the second view first, and held the first 5 mm off
    off = dataclasses.replace(of_first.viewpoint, position=of_first.viewpoint.position + 5.0,
                              id=99)
    loop.step([of_second, dataclasses.replace(of_first, viewpoint=off)])
    assert loop.viewpoints[1] is second  # the planned view, every bit of it
    assert loop.viewpoints[2] is off and len(loop.viewpoints) == len(loop.scans) == 3


def test_loop_command_after_a_round_writes_the_next_views_and_their_program(planned, tmp_path,
                                                                            capfd):
    report, scans = planned
    first = subset(scans, tmp_path / "k0", lambda r: r["k"] == 0)
    result = run_here(capfd, "loop", PART, "--scans", str(first), "--out", str(tmp_path / "o"))
    assert result.returncode == 0, result.stderr
    assert "K open at k=0" in result.stdout and "k=0:" in result.stderr
    out = json.loads((tmp_path / "o" / "report.json").read_text())
    assert out["stop"] is None and not out["switch"]["closed"]
    assert out["iterations"][0]["Q"] == pytest.approx(report["iterations"][0]["Q"], abs=1e-6)
    nexts = [v for v in report["viewpoints"] if v["k"] == 1]
    assert [v["position_mm"] for v in out["next_views"]] == [v["position_mm"] for v in nexts]
    rows = (tmp_path / "o" / "next_views.csv").read_text().splitlines()
    assert rows[0].startswith("id,k,cause,px_mm") and len(rows) == len(nexts) + 1
    program = (tmp_path / "o" / "next_program.csv").read_text().splitlines()
    assert program[0].startswith("order,viewpoint,k,cause,shots,j1_deg")
    assert len(program) == sum(v["reachable"] for v in nexts) + 1
    assert out["scans"]["judged_from"] == "the sensor's σ and cause maps"


def test_loop_command_on_every_round_says_the_switch_closed_and_maps_the_error(planned,
                                                                               tmp_path, capfd):
    report, scans = planned
    result = run_here(capfd, "loop", PART, "--scans", str(scans), "--out", str(tmp_path),
                      "--quiet")
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith(f"K closed at k={report['stop']['k']}: converged")
    out = json.loads((tmp_path / "report.json").read_text())
    assert out["stop"] == report["stop"] and out["switch"]["closed"]
    assert out["coverage"] == pytest.approx(report["coverage"], abs=1e-6)
    assert out["next_views"] == [] and len(
        (tmp_path / "next_views.csv").read_text().splitlines()) == 1
    assert out["error_map"]["points"] == report["error_map"]["points"]
    assert out["error_map"]["rms_vs_truth_mm"] is None  # the loop read no truth
    assert (tmp_path / "error_map.ply").stat().st_size > 1000


def points_only(scans: Path, to: Path) -> Path:
    """The folder as a sensor that gives points alone writes it: x, y, z, no σ, normals or
    cause maps."""
    header = json.loads((scans / "scans.json").read_text())
    to.mkdir()
    for record in header["scans"]:
        cloud = o3d.t.io.read_point_cloud(str(scans / record["file"]))
        write_points(to / record["file"], cloud.point.positions.numpy())
        record["causes"] = None
    (to / "scans.json").write_text(json.dumps(header))
    return to


def test_points_alone_give_a_measured_sigma_near_the_truth_and_holes_of_no_known_cause(
        planned, tmp_path):
    report, scans = planned
    part, read, values = read_back(points_only(scans, tmp_path / "bare"))
    assert all(line["sigma"] == line["normals"] == "local plane fit" and not line["cause_map"]
               for line in read.summary)
    assert scan_folder.scans_block(read)["judged_from"] == "the points alone"
    # the measured σ against the sensor's own and against the truth: the points' distance
    # to the as-built surface (robust spread), for V0's scan
    _, sensor, _ = read_back(scans)
    first, given = read.rounds[0][0], sensor.rounds[0][0]
    ws = build_world_scene(part, load_sample(PART)[1])
    closest = ws.scene.compute_closest_points(o3d.core.Tensor(first.points.astype(np.float32)))
    height = np.einsum("ij,ij->i", first.points - closest["points"].numpy(),
                       ws.mesh.face_normals[closest["primitive_ids"].numpy()])
    truth = 1.4826 * np.median(np.abs(height - np.median(height)))
    measured = np.median(first.sigma_normal_mm)
    assert 0.7 < measured / truth < 1.4
    assert 0.7 < measured / np.median(given.sigma_normal_mm) < 1.4
    # Λ runs on them; without cause maps it cannot tell the glare hole from any other
    loop = FeedbackLoop(part, None, Settings.of(values), seed=SEED)
    record = loop.step(read.rounds[0])
    made = report["iterations"][0]
    assert made["defects"]["reflection"] > 0 and record.defects["reflection"] == 0
    assert record.defects["uncovered"] > 0
    assert record.coverage == pytest.approx(made["coverage"], abs=0.01)
    assert all(v.cause != "reflection" for v in loop.pending)
    for round_ in read.rounds[1:]:  # the plan's next scans, views this loop did not plan
        if loop.stop is None:
            loop.step(round_)
    assert loop.records[-1].coverage > record.coverage


def test_a_turntable_scan_is_written_as_the_table_stood_and_read_back_in_the_table_frame(
        tmp_path):
    table = turntable_of(build("cell", {"cell.turntable": True}))  # its axis at the work point
    view = looking_at([600.0, 20.0, 0.0], [0.3, 0.0, -1.0], 600.0, table_deg=90.0, k=0)
    rng = np.random.default_rng(0)
    points = np.c_[rng.uniform(500, 700, (500, 2)), rng.normal(0, 0.05, 500)]
    normals = np.tile([0.0, 0.0, 1.0], (500, 1))
    scan = types.SimpleNamespace(viewpoint=view, points=points, normals=normals,
                                 sigma_mm=np.full(500, 0.05), modulation_dn=np.ones(500),
                                 pixels=np.arange(500), residual_mm=None, causes=None,
                                 n_points=500)
    loop = types.SimpleNamespace(turntable=table, reach=lambda v: None, robot=None)
    record = scan_folder.write_scan_files(tmp_path, 0, 0, scan, loop)
    written = o3d.t.io.read_point_cloud(str(tmp_path / record["file"])).point
    base = points @ table.transform(90.0)[:3, :3].T + table.transform(90.0)[:3, 3]
    np.testing.assert_allclose(written.positions.numpy(), base, atol=1e-9)
    np.testing.assert_allclose(written.normals.numpy(), normals @ table.transform(90.0)[:3, :3].T,
                               atol=1e-12)
    back, line = scan_folder.read_scan(tmp_path, record, table, (256, 320))
    np.testing.assert_allclose(back.points, points, atol=1e-9)
    np.testing.assert_allclose(back.normals, normals, atol=1e-12)
    assert back.viewpoint.table_deg == 90.0 and line["sigma"] == "sensor"
    with pytest.raises(InputError, match="no turntable"):
        scan_folder.read_scan(tmp_path, record, None, (256, 320))


def test_an_e57_scan_is_read_in_mm(tmp_path):
    pye57 = pytest.importorskip("pye57")
    rng = np.random.default_rng(1)
    points = rng.uniform(-300, 300, (200, 3))
    e57 = pye57.E57(str(tmp_path / "scan.e57"), mode="w")
    e57.write_scan_raw({"cartesianX": points[:, 0] / 1000, "cartesianY": points[:, 1] / 1000,
                        "cartesianZ": points[:, 2] / 1000})
    e57.close()
    arrays = scan_folder.read_points(tmp_path / "scan.e57")
    np.testing.assert_allclose(arrays["positions"], points, atol=1e-9)


def broken(scans: Path, tmp_path: Path, how: str) -> Path:
    """A copy of the scans folder broken one way."""
    folder = tmp_path / how
    shutil.copytree(scans, folder)
    header = json.loads((folder / "scans.json").read_text())
    if how == "json":
        (folder / "scans.json").write_text("{\"format\": \"core.scans\", ")
    elif how == "missing_ply":
        (folder / header["scans"][1]["file"]).unlink()
    elif how == "empty_ply":  # a header and no vertex (Open3D writes no empty cloud)
        (folder / header["scans"][0]["file"]).write_text(
            "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
            "property float z\nend_header\n")
    elif how == "cut_ply":  # a copy cut short
        path = folder / header["scans"][1]["file"]
        path.write_bytes(path.read_bytes()[:5000])
    elif how == "not_ply":
        (folder / header["scans"][0]["file"]).write_text("not a point cloud")
    elif how == "causes_size":
        write_png(folder / header["scans"][0]["causes"], np.zeros((10, 10), np.uint8))
    elif how == "gap":
        for record in header["scans"]:
            record["k"] *= 2
        (folder / "scans.json").write_text(json.dumps(header))
    elif how == "in_metres":
        for record in header["scans"]:
            cloud = o3d.t.io.read_point_cloud(str(folder / record["file"]))
            write_points(folder / record["file"], cloud.point.positions.numpy() / 1000)
        header["part"].pop("digest")
        (folder / "scans.json").write_text(json.dumps(header))
    return folder


@pytest.mark.parametrize("how, args, message", [
    ("none", ("--scans", "no/such/folder"), "does not exist"),
    ("json", (), "does not parse as JSON"),
    ("missing_ply", (), "scan-001.ply named in scans.json is missing"),
    ("empty_ply", (), "holds no points"),
    ("not_ply", (), "is not a PLY file"),
    ("cut_ply", (), "is cut short"),
    ("causes_size", (), "10x10 px; the camera (tc.resolution_px) is 320x256"),
    ("gap", (), "without a gap"),
    ("in_metres", (), "lie within 5 mm of glossy_dome"),
    ("other_part", (), "not of step_block"),
    ("other_placement", ("--set", "cell.turn_deg=30"), "as placed here"),
])
def test_bad_scans_exit_2_with_one_error_line(planned, tmp_path, capfd, how, args, message):
    _, scans = planned
    folder = scans if how in ("other_part", "other_placement") else broken(scans, tmp_path, how)
    part = "step_block" if how == "other_part" else PART
    result = run_here(capfd, "loop", part, "--scans", str(folder), *args,
                      "--out", str(tmp_path / "out"), "--quiet")
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and result.stdout == ""
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], lines


def test_save_scans_of_two_setups_is_refused_with_one_error_line(tmp_path, capfd):
    result = run_here(capfd, "plan", PART, *SMALL, "--set", "cell.setups=2", "--quiet",
                      "--out", str(tmp_path / "o"), "--save-scans", str(tmp_path / "s"))
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1 and "cell.setups = 1" in lines[0]


def test_settings_of_scans_json_read_back_exactly(planned):
    _, scans = planned
    header, values = scan_folder.read_header(scans)
    assert values == parse_assignments(["tc.resolution_px=320x256"])
