"""The command line: listings exit 0; bad input exits 2 with one `error:` line."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def run(*args):
    return subprocess.run([sys.executable, "-m", "core", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)


def test_parts_lists_every_sample_with_triangles_and_size():
    result = run("parts")
    assert result.returncode == 0, result.stderr
    lines = result.stdout.strip().splitlines()
    assert len(lines) == 5  # header and four parts
    assert lines[1].split()[:2] == ["pillar", "2,768"]


def test_config_prints_every_setting_with_default_and_unit():
    result = run("config")
    assert result.returncode == 0
    assert "tc.standoff_mm" in result.stdout and "600" in result.stdout
    assert "loop.q_tol" in result.stdout and "0.025" in result.stdout


def test_part_reports_size_and_repairs_as_json():
    result = run("part", "glossy_dome", "--json")
    assert result.returncode == 0
    summary = json.loads(result.stdout)
    assert summary["triangles"] == 3200 and summary["watertight"]
    assert summary["bbox_mm"] == pytest.approx([240, 240, 65], abs=0.01)


@pytest.mark.parametrize("args, message", [
    (("part", "no_such_part"), "neither a sample part"),
    (("part", "missing.stl"), "no such file"),
    (("part", "pillar", "--units", "ft"), "invalid choice"),
    (("part", "pillar", "--units", "m"), "sample part pillar is in mm"),
    (("explode",), "invalid choice"),
    ((), "required"),
])
def test_bad_input_exits_2_with_one_error_line(args, message):
    result = run(*args)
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
