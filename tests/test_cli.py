"""The command line: listings exit 0; bad input exits 2 with one `error:` line."""

import contextlib
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from core.__main__ import main

ROOT = Path(__file__).resolve().parent.parent


def run(*args):
    """``python -m core *args`` in a process of its own: the real process, its exit code, its
    signals and everything its libraries print. Each pays 2-5 s of imports and of loading
    the compiled kernels, so the suite keeps these to the checks of the process itself: a
    plan and a scan each run here too (a second process gives the same report), a refusal
    with every library loaded and argparse's own, the files no library can read, a quiet
    plan's empty stderr, a sweep's worker processes, and the runs that are killed."""
    return subprocess.run([sys.executable, "-m", "core", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)


def run_here(capfd, *args):
    """The same command line run by ``core.__main__.main`` in this process, its output read
    at the file descriptors (``capfd``: what C libraries write too), its exit code what
    ``main`` returns: a new process would spend its seconds importing the libraries."""
    capfd.readouterr()
    with contextlib.chdir(ROOT):
        code = main(list(args))
    out, err = capfd.readouterr()
    return subprocess.CompletedProcess(args, code, out, err)


def written(capfd, command: str) -> set[str]:
    """The files that ``command --help`` says the command writes into its folder."""
    with pytest.raises(SystemExit):
        run_here(capfd, command, "--help")
    page = " ".join(capfd.readouterr().out.split())
    names = re.sub(r" \(.*?\)", "", re.search(r"; writes DIR/(.+?)\. ", page).group(1))
    return set(re.split(r", | and ", names))


def strict_json(path: Path):
    """A JSON file read as the standard has it: a NaN or Infinity in it fails the test."""
    def refuse(word):
        raise AssertionError(f"{path.name} holds {word}, which JSON does not have")
    return json.loads(path.read_text(), parse_constant=refuse)


def test_parts_lists_every_sample_with_triangles_and_size(capfd):
    result = run_here(capfd, "parts")
    assert result.returncode == 0, result.stderr
    lines = result.stdout.strip().splitlines()
    assert len(lines) == 5  # header and four parts
    assert lines[1].split()[:2] == ["pillar", "2,768"]


def test_help_names_every_command_and_the_exit_codes(capfd):
    with pytest.raises(SystemExit) as stop:  # argparse prints the help, then exits 0
        run_here(capfd, "--help")
    out = capfd.readouterr().out
    assert stop.value.code == 0
    summary = " ".join(out.split())  # argparse wraps the lines at the terminal's width
    named = summary.split("Command line: python -m core ")[1].split(".")[0].split(" | ")
    commands = re.search(r"\{([a-z,]+)\}", out).group(1).split(",")  # argparse's own list
    assert sorted(named) == sorted(commands) and len(commands) == 11
    assert "exit 2 on bad input with one line on stderr starting error:" in summary


def test_config_prints_every_setting_with_default_and_unit(capfd):
    result = run_here(capfd, "config")
    assert result.returncode == 0
    assert "tc.standoff_mm" in result.stdout and "600" in result.stdout
    assert "loop.q_tol" in result.stdout and "0.025" in result.stdout
    tables = run_here(capfd, "config", "--markdown")
    assert tables.returncode == 0 and tables.stdout.startswith("## `tc.*`: TaskConstraints")
    assert "| `loop.q_tol` | 0.025 |" in tables.stdout


def test_a_reader_that_left_ends_the_listing_quietly():
    # `python -m core config | head -1`, the reader gone before the table is written
    read_end, write_end = os.pipe()
    os.close(read_end)
    process = subprocess.Popen([sys.executable, "-m", "core", "config"], cwd=ROOT,
                               stdout=write_end, stderr=subprocess.PIPE)
    os.close(write_end)
    _, err = process.communicate(timeout=120)
    assert process.returncode == 1 and err == b"", err.decode()


def test_part_reports_size_and_repairs_as_json(capfd):
    result = run_here(capfd, "part", "glossy_dome", "--json")
    assert result.returncode == 0
    summary = json.loads(result.stdout)
    assert summary["triangles"] == 3072 and summary["watertight"]
    assert summary["bbox_mm"] == pytest.approx([240, 240, 30], abs=0.01)


@pytest.mark.parametrize("args, message, process", [
    (("part", "no_such_part"), "neither a sample part", True),  # with every library loaded
    (("part", "missing.stl"), "no such file", False),
    (("part", "pillar", "--units", "ft"), "invalid choice", False),
    (("part", "pillar", "--units", "m"), "sample part pillar is in mm", False),
    (("explode",), "invalid choice", False),
    (("plan", "pillar", "--seed", "-1"), "--seed: must be a whole number, 0 or more", False),
    (("calibrate", "--seed", "x"), "--seed: must be a whole number, 0 or more", False),
    (("place", "pillar", "--top", "0"), "--top: must be a whole number, 1 or more", False),
    ((), "required", True),  # argparse's own refusal
])
def test_bad_input_exits_2_with_one_error_line(args, message, process, capfd):
    result = run(*args) if process else run_here(capfd, *args)
    assert result.returncode == 2
    assert result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0]


def test_wrong_unit_file_suggests_the_right_one(tmp_path):
    import trimesh
    path = tmp_path / "metres.stl"
    path.write_bytes(trimesh.creation.box((0.4, 0.2, 0.1)).export(file_type="stl"))
    result = run("part", str(path))
    assert result.returncode == 2 and "pass --units m" in result.stderr
    assert run("part", str(path), "--units", "m").returncode == 0


def test_scan_writes_its_report_cloud_and_images(tmp_path, capfd):
    import cv2
    import open3d as o3d

    out = tmp_path / "scan"
    result = run_here(capfd, "scan", "step_block", "--resolution", "320x256", "--shots", "2",
                      "--seed", "3", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert "points" in result.stderr  # the progress line
    report = strict_json(out / "scan.json")
    pixels = report["pixels"]
    assert set(pixels) == {"valid", "background", "shadow", "glare", "low_contrast",
                           "out_of_focus", "grazing"}
    assert sum(pixels.values()) == 320 * 256
    assert pixels["shadow"] > 0 and report["points"] == pixels["valid"]
    assert 0 < report["sigma_mm"] < 0.5 and report["time_s"] > 0
    assert (report["view"]["shots"] == 2
            and report["part"]["source"] == "sample_parts/step_block.stl")
    cloud = o3d.t.io.read_point_cloud(str(out / "points.ply"))
    assert len(cloud.point.positions) == report["points"]
    assert "sigma_mm" in cloud.point
    causes = cv2.imread(str(out / "causes.png"))
    assert causes.shape[0] == 256 and causes.shape[1] > 320
    assert cv2.imread(str(out / "fringe.png"), 0).shape == (256, 320)
    assert {path.name for path in out.iterdir()} == written(capfd, "scan")  # as its --help says


def test_a_scan_that_keeps_no_point_writes_its_files_and_says_why(tmp_path, capfd):
    import open3d as o3d

    # 5 m above the pillar: the sensor sees the part but keeps no pixel of it
    out = tmp_path / "far"
    result = run_here(capfd, "scan", "pillar", "--view", "0,0,5000,0,0,-1", "--resolution",
                      "160x128", "--out", str(out))
    assert result.returncode == 0, result.stderr
    report = strict_json(out / "scan.json")
    assert report["points"] == report["pixels"]["valid"] == 0 and report["sigma_mm"] is None
    assert sum(report["pixels"].values()) - report["pixels"]["background"] > 0  # and why
    cloud = o3d.t.io.read_point_cloud(str(out / "points.ply"))
    assert len(cloud.point.positions) == 0 and "sigma_mm" in cloud.point


def test_scan_is_repeatable_with_a_seed(tmp_path, capfd):
    reports = []
    for k, runner in enumerate((run, lambda *args: run_here(capfd, *args))):  # two processes
        assert runner("scan", "two_tone_plate", "--resolution", "160x128", "--quiet", "--seed",
                      "5", "--out", str(tmp_path / str(k))).returncode == 0
        report = json.loads((tmp_path / str(k) / "scan.json").read_text())
        reports.append((report["pixels"], report["sigma_mm"]))
    assert reports[0] == reports[1]


@pytest.mark.parametrize("args, message", [
    (("--view", "550,0,2000,0,0,1"), "sees nothing of the part"),
    (("--view", "550,0,-470,0,0,-1"), "inside the part"),
    (("--view", "1,2,3"), "six numbers"),
    (("--shots", "-3"), "shots per viewpoint"),
    (("--set", "sensor.phase_steps=2"), "sensor.phase_steps"),
    (("--set", "world.pose_error_mm=-1"), "world.pose_error_mm"),
    (("--resolution", "10x10"), "too small to measure"),
    (("--resolution", "100000x100000"), "10,000 million pixels, more than the 33.6 million"),
    # the world holds the part alone: a camera under the table would see it through the table
    (("--view", "550,0,-1100,0,0,1"), "under the table top (z = -500 mm)"),
])
def test_scan_bad_input_exits_2_with_one_error_line(args, message, capfd):
    result = run_here(capfd, "scan", "step_block", "--quiet", *args)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0]


def test_views_writes_v0_and_compares_with_the_baseline(tmp_path, capfd):
    result = run_here(capfd, "views", "two_tone_plate", "--baseline", "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    # V0 holds only views the PUMA 560 reaches: the top and tilted views of the sides (the
    # straight side views 600 mm out are beyond its reach)
    assert "V0 = 3 viewpoints" in result.stdout and "set cover: 4 viewpoints" in result.stdout
    rows = (tmp_path / "viewpoints.csv").read_text().strip().splitlines()
    assert rows[0].startswith("id,k,cause,px_mm") and len(rows) == 4
    standoffs = [float(r.split(",")[12]) for r in rows[1:]]  # within the focus range D1..D2
    assert all(517.0 <= s <= 714.0 for s in standoffs) and 600.0 in standoffs
    assert {path.name for path in tmp_path.iterdir()} == written(capfd, "views")


def test_views_with_a_field_needing_thousands_of_views_says_how_to_fix_it(capfd):
    result = run_here(capfd, "views", "pillar", "--set", "tc.fov_mm=5x4")
    assert result.returncode == 2 and "plan.max_viewpoints" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_plan_writes_report_table1_and_viewpoints_and_repeats_with_a_seed(tmp_path, capfd):
    reports = []
    for k, runner in enumerate((run, lambda *args: run_here(capfd, *args))):  # two processes
        out = tmp_path / str(k)
        result = runner("plan", "two_tone_plate", "--resolution", "160x128", "--seed", "7",
                     "--max-iter", "3", "--out", str(out))
        assert result.returncode == 0, result.stderr
        assert "k=0:" in result.stderr and "stop:" in result.stderr  # progress lines
        reports.append(strict_json(out / "report.json"))
    assert {path.name for path in out.iterdir()} == written(capfd, "plan")  # as its --help says
    report = reports[0]
    for key in ("part", "iterations", "stop", "coverage", "measurable_coverage", "viewpoints",
                "error_map"):
        assert key in report
    first = report["iterations"][0]
    for key in ("k", "viewpoints", "new_viewpoints", "points", "hole_area_mm2", "u", "v_mm",
                "Q", "sigma_mm", "time_s", "defects"):
        assert key in first
    assert set(first["defects"]) >= {"shadow", "reflection", "inaccuracy"}
    assert report["stop"]["reason"] in {"converged", "max_iterations", "no_new_viewpoints"}
    assert report["stop"]["k"] <= 3 and len(report["iterations"]) == report["stop"]["k"] + 1
    view = report["viewpoints"][0]
    assert set(view) >= {"id", "k", "position_mm", "direction", "up", "standoff_mm", "shots",
                         "cause", "reachable", "joints_deg", "reach_reason"}
    # the top view of the plate is within the PUMA 560's reach; its joints recompute its pose
    top = [v for v in report["viewpoints"] if v["direction"][2] < -0.99][0]
    assert top["reachable"] and len(top["joints_deg"]) == 6
    robot = report["robot"]
    assert {"model", "limit_set", "pedestal_m", "tool_transform_mm",
            "part_placement_mm"} <= set(robot)
    import numpy as np
    from core.robot import flange_pose
    flange = flange_pose(np.radians(top["joints_deg"]))
    camera = flange[:3, :3] @ (np.array(robot["tool_transform_mm"])[:3, 3] / 1000) + flange[:3, 3]
    np.testing.assert_allclose(camera * 1000, top["position_mm"], atol=0.01)
    block = report["error_map"]
    for key in ("points", "mean_mm", "std_mm", "min_mm", "max_mm", "rms_vs_truth_mm",
                "within_tolerance"):
        assert key in block
    assert block["points"] > 1000 and block["rms_vs_truth_mm"] is not None
    for name in ("error_map.ply", "error_map.png", "error_map.csv"):
        assert (tmp_path / "0" / name).stat().st_size > 1000
    # u per point, its parts and its check against the truth; ISO 14253-1's shares
    budget = block["uncertainty"]
    assert 0 < budget["rms_u_mm"] < 0.3 and set(budget["parts_rms_mm"]) == {
        "noise", "disagreement", "calibration", "pose"}
    assert 0.5 < budget["against_truth"]["within_2u"] <= 1.0
    decision = block["decision"]
    assert decision["rule"] == "ISO 14253-1, U = 2u"
    assert sum(decision[k] for k in ("conforming", "nonconforming", "not_proven")) == \
        pytest.approx(1.0, abs=1e-4)
    assert all("verdict" in r for r in block["regions"])
    csv = (tmp_path / "0" / "error_map.csv").read_text().splitlines()
    assert csv[0] == "x_mm,y_mm,z_mm,d_mm,u_mm,decision" and len(csv) == block["points"] + 1
    assert set(int(line.rsplit(",", 1)[1]) for line in csv[1:]) <= {-1, 0, 1}
    table = (tmp_path / "0" / "table1.csv").read_text().splitlines()
    assert table[0].startswith("k,sigma_mm,measured_sigma_mm,truth_rms_mm,time_s,points,Q")
    last = dict(zip(table[0].split(","), table[-1].split(",")))  # the pillar has a truth
    assert 0 < float(last["sigma_mm"]) < 1.0 and 0 < float(last["measured_sigma_mm"]) < 1.0
    assert 0 < float(last["truth_rms_mm"]) < 1.0
    assert len(table) == len(report["iterations"]) + 1
    rows = (tmp_path / "0" / "viewpoints.csv").read_text().splitlines()[1:]
    assert len(rows) == len(report["viewpoints"])
    for row, view in zip(rows, report["viewpoints"]):  # the report's pose, to the digit
        numbers = [float(x) for x in row.split(",")[3:12]]
        assert numbers == view["position_mm"] + view["direction"] + view["up"]
    strip = [{k: v for k, v in it.items() if k not in ("time_s", "timing_s")}
             for it in report["iterations"]]
    again = [{k: v for k, v in it.items() if k not in ("time_s", "timing_s")}
             for it in reports[1]["iterations"]]
    assert strip == again and report["viewpoints"] == reports[1]["viewpoints"]
    # the cell: placement stated, every view reached, the unreachable term, the program
    assert report["part"]["placement"]["how"].startswith("the file's own orientation")
    assert report["robot"]["reachable_fraction"] == 1.0 and report["unreachable"]["require_reach"]
    assert 0 <= report["unreachable"]["share"] < 1 and "unreachable_share" in table[0]
    program = strict_json(tmp_path / "0" / "program.json")
    assert len(program["targets"]) == len(report["viewpoints"])
    assert program["moves_colliding"] + program["moves_via"] + program["moves_free"] == len(
        program["moves"]) == len(program["targets"]) - 1
    csv_rows = (tmp_path / "0" / "program.csv").read_text().splitlines()
    assert csv_rows[0].startswith("order,viewpoint,k,cause,shots,j1_deg") and len(
        csv_rows) == len(program["targets"]) + 1


@pytest.mark.parametrize("args, message", [
    (("pillar", "--max-iter", "-1"), "loop.max_iter"),
    (("pillar", "--set", "loop.q_tol=0"), "loop.q_tol"),
    (("pillar", "--set", "tc.theta1_deg=95"), "tc.theta1_deg"),
    (("missing.stl",), "no such file"),
    (("pillar", "--set", "robot.model=kuka"), "robot.model must be one of"),
    (("pillar", "--set", "robot.model=urdf"), "robot.urdf"),
    (("pillar", "--set", "robot.model=urdf", "--set", "robot.urdf=nothere.urdf"),
     "is not a file"),
    (("pillar", "--set", "cell.offset_mm=0x900"), "does not fit on the"),
    (("pillar", "--set", "cell.work_point_mm=100x0", "--set", "cell.table_mm=3000x3000"),
     "keep-out radius"),
    (("pillar", "--set", "loop.require_reach=maybe"), "true or false"),
    (("pillar", "--place", "nothere.toml"), "does not exist"),
    (("pillar", "--set", "map.coverage_factor=0"), "map.coverage_factor"),
    (("pillar", "--set", "map.tolerance_mm=-0.1"), "map.tolerance_mm"),
    (("pillar", "--set", "map.colours=rainbow"), "map.colours"),
    (("pillar", "--set", "cell.turntable=true", "--set", "cell.turntable_range_deg=90x-90"),
     "cell.turntable_range_deg 90..-90 is empty"),
    (("pillar", "--set", "cell.turntable=true", "--set", "cell.turntable_diameter_mm=200"),
     "set cell.turntable_diameter_mm to at least"),
    (("pillar", "--set", "cell.setups=0"), "cell.setups"),
    (("step_block", "--set", "cell.work_point_mm=1900x0", "--set", "cell.table_mm=5000x1000",
      "--resolution", "160x128"), "the UR10 holds"),  # beyond the PUMA 560, within a UR10
    # the light, not the geometry: said so
    (("pillar", "--set", "sensor.exposure=100", "--resolution", "160x128"),
     "saturates the camera"),
    (("pillar", "--set", "sensor.exposure=0.001", "--resolution", "160x128"),
     "raise sensor.exposure or sensor.projector_dn"),
])
def test_plan_bad_input_exits_2_with_one_error_line(args, message, capfd):
    result = run_here(capfd, "plan", *args, "--quiet")
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0]


def test_plan_of_a_mesh_file_has_no_truth_to_compare(tmp_path):
    result = run("plan", "sample_parts/two_tone_plate.stl", "--resolution", "160x128",
                 "--max-iter", "0", "--quiet", "--out", str(tmp_path),
                 "--set", "map.colours=go_no_go")
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""  # --quiet: no progress, and no VTK warning about X either
    block = strict_json(tmp_path / "report.json")["error_map"]
    assert block["rms_vs_truth_mm"] is None and block["points"] > 100
    assert sum(block["histogram"]["counts"]) == block["points"]
    assert (tmp_path / "error_map.png").stat().st_size > 1000


def test_a_urdf_that_does_not_load_exits_2_with_one_error_line(tmp_path):
    bad = tmp_path / "arm.urdf"
    bad.write_text("<robot name='broken'><joint name='j' type='revolute'>")
    result = run("plan", "pillar", "--quiet", "--set", "robot.model=urdf",
                 "--set", f"robot.urdf={bad}")
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1 and "does not load" in lines[0]


def test_place_prints_the_best_placements_and_plan_uses_the_chosen_one(tmp_path, capfd):
    result = run_here(capfd, "place", "two_tone_plate", "--out", str(tmp_path), "--top", "3",
                      "--quiet")
    assert result.returncode == 0, result.stderr
    rows = result.stdout.strip().splitlines()
    assert rows[0].split()[:2] == ["rank", "pose"] and len(rows) == 4
    coverages = [float(r.split()[-1]) for r in rows[1:]]
    # best first to 0.01 (ties go to the more stable pose, the smaller turn and offset)
    assert coverages[0] >= max(coverages) - 0.01 and coverages[0] > 0.9
    assert {path.name for path in tmp_path.iterdir()} == written(capfd, "place")
    chosen = strict_json(tmp_path / "placement.json")["chosen"]
    result = run_here(capfd, "plan", "two_tone_plate", "--place", str(tmp_path / "placement.toml"),
                 "--resolution", "160x128", "--max-iter", "0", "--quiet", "--out",
                 str(tmp_path / "plan"))
    assert result.returncode == 0, result.stderr
    placement = json.loads((tmp_path / "plan" / "report.json").read_text())["part"]["placement"]
    assert placement["turn_deg"] == chosen["turn_deg"] and placement["pose"] == chosen["pose"]
    assert placement["offset_mm"] == pytest.approx(chosen["offset_mm"], abs=1e-3)


def test_experiment_fig9_and_fig10_reproduce_the_papers_flat_plate_findings(tmp_path, capfd):
    for name in ("fig9", "fig10"):
        result = run_here(capfd, "experiment", name, "--resolution", "320x256", "--quiet",
                     "--out", str(tmp_path))
        assert result.returncode == 0, result.stderr
        assert (tmp_path / f"{name}.png").stat().st_size > 10_000
        lines = (tmp_path / f"{name}.csv").read_text().splitlines()
        assert lines[0] == "case,row,column,deviation_mm" and len(lines) > 500
    assert {path.name for path in tmp_path.iterdir()} == {
        file.replace("NAME", name) for file in written(capfd, "experiment")
        for name in ("fig9", "fig10")}
    fig9 = strict_json(tmp_path / "fig9.json")["summary"]
    low, high = fig9["low contrast (dark paint)"], fig9["high contrast (light paint)"]
    # Fig 9: the dark paint's deviation spreads several times wider than the light paint's,
    # and each spread is what the sensor states for its points
    assert low["std_mm"] > 3 * high["std_mm"]
    for case in (low, high):
        assert case["std_mm"] == pytest.approx(case["model_sigma_mm"], rel=0.15)
    fig10 = strict_json(tmp_path / "fig10.json")["summary"]
    one, mean = fig10["one shot at 600 mm"], fig10["mean of 8 shots at 600 mm"]
    closer = next(v for k, v in fig10.items() if k.startswith("one shot") and v is not one)
    # Fig 10: averaging 8 shots divides the spread by about √8, closer lowers it too
    assert one["std_mm"] / mean["std_mm"] == pytest.approx(np.sqrt(8), rel=0.2)
    assert closer["std_mm"] < 0.9 * one["std_mm"] and closer["standoff_mm"] < 600


def test_experiment_table1_runs_to_the_set_point_beside_the_papers_rows(tmp_path, capfd):
    result = run_here(capfd, "experiment", "table1", "--resolution", "320x256",
                      "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    assert "k=0:" in result.stderr  # the progress lines
    lines = (tmp_path / "table1.csv").read_text().splitlines()
    head = lines[0].split(",")
    assert head[:5] == ["paper_k", "paper_sigma_mm", "paper_time_s", "paper_points", "paper_Q"]
    assert {"sigma_mm", "measured_sigma_mm", "truth_rms_mm", "Q"} <= set(head)
    assert len(lines) == 11  # the paper's ten rows
    ours = [dict(zip(head, line.split(","))) for line in lines[1:]]
    ran = [row for row in ours if row["k"]]
    assert float(ran[-1]["Q"]) < 0.025 and float(ran[-1]["sigma_mm"]) < float(ran[0]["sigma_mm"])
    assert float(ours[9]["paper_Q"]) == 0.0249


@pytest.mark.parametrize("args, message", [
    (("fig11",), "no experiment 'fig11'"),
    (("fig10", "--shots", "1"), "mean of 2-256"),
    (("fig9", "--set", "tc.standoff_mm=-5"), "tc.standoff_mm"),
])
def test_experiment_bad_input_exits_2_with_one_error_line(args, message, capfd):
    result = run_here(capfd, "experiment", *args, "--quiet")
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0]


@pytest.mark.parametrize("command", [("plan", "pillar"), ("scan", "pillar"), ("views", "pillar"),
                                     ("place", "pillar"), ("calibrate",),
                                     ("experiment", "fig9")])
def test_paths_that_cannot_be_used_exit_2_with_one_error_line(command, tmp_path, capfd):
    # a file where a folder belongs, and a folder where a file belongs: one line, exit 2,
    # before any work, for every subcommand
    afile = tmp_path / "afile"
    afile.write_text("not a folder")
    for args, message in ((("--out", str(afile)), "is a file, not a folder"),
                          (("--out", str(afile / "sub")), "which is a file"),
                          (("--config", str(tmp_path)), "is a folder; name a TOML file")):
        result = run_here(capfd, *command, *args, "--quiet")
        lines = result.stderr.strip().splitlines()
        assert result.returncode == 2, (command, args, result.stderr)
        assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0]
