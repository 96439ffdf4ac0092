"""The command line on random input (hypothesis): every failure the user can cause is one
``error:`` line and exit 2, and anything else gets through to the work itself.

The work each subcommand does once its input is accepted (plan, scan, f0, the placement
search, a sweep, a calibration, an experiment) is replaced by a stand-in that raises
``Accepted``: what is checked is the input's way there, on every subcommand, in seconds. The
stand-in first reads what the work reads first, the seed (numpy refuses one below 0) and every
section of the settings, so a value that only the work would trip over is found too.
"""

import contextlib
import functools
import importlib
import inspect
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, example, given, settings, strategies as st

from core import settings as registry
from core.__main__ import main

ROOT = Path(__file__).resolve().parent.parent


class Accepted(Exception):
    """The input got through to the subcommand's work."""


def accepted(*args, **kwargs):
    raise Accepted


@functools.cache  # made once, from the real work, before any example has replaced it
def stand_in(name: str):
    """A stand-in for the work ``name`` that reads what it reads first, then raises
    ``Accepted``."""
    module, attribute = name.rsplit(".", 1)
    signature = inspect.signature(getattr(importlib.import_module(module), attribute))

    def work(*args, **kwargs):
        given = signature.bind(*args, **kwargs).arguments
        seed = given.get("seed", given.get("rng"))
        if isinstance(seed, int):
            np.random.default_rng(seed)
        if isinstance(given.get("values"), dict):
            for section in registry.SECTIONS:
                registry.build(section, given["values"])
        raise Accepted
    return work


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Paths of every kind a user may name: folders, files of the wrong kind, good meshes."""
    root = tmp_path_factory.mktemp("cli")
    box = trimesh.creation.box((60, 40, 30))
    (root / "folder").mkdir()
    (root / "box.stl").write_bytes(box.export(file_type="stl"))
    (root / "box_in_m.stl").write_bytes(box.apply_scale(0.001).export(file_type="stl"))
    (root / "empty.stl").write_bytes(b"")
    (root / "junk.stl").write_bytes(b"solid junk\n this is not a mesh\n")
    (root / "notes.txt").write_text("a mesh? no")
    (root / "junk.step").write_text("ISO-10303-21;\nnothing here\n")
    (root / "good.toml").write_text('[tc]\nstandoff_mm = 520\n')
    (root / "bad_value.toml").write_text('[tc]\nstandoff_mm = -5\n')
    (root / "junk.toml").write_text('[tc\nstandoff_mm = = 5\n')
    (root / "unknown.toml").write_text('[nosuch]\nthing = 1\n')
    (root / "afile").write_text("not a folder")
    return root


STUBS = {"core.cli.report.plan_report": accepted, "core.scanner.measure": accepted,
         "core.planning.initial.initial_viewpoints": accepted,
         "core.planning.placement.auto_place": accepted, "core.cli.sweep.run_sweep": accepted,
         "core.cli.sweep.dask_client": lambda *a, **k: contextlib.nullcontext(None),
         "core.evaluation.calibration.calibrate": accepted, "core.cli.experiments.run": accepted}

PART_COMMANDS = ("part", "scan", "views", "place", "plan")
PARTS = ("pillar", "two_tone_plate", "nosuchpart", "<folder>", "<box.stl>", "<box_in_m.stl>",
         "<empty.stl>", "<junk.stl>", "<notes.txt>", "<junk.step>", "<missing.stl>",
         "<folder>/missing.obj")
KEYS = sorted(registry.declarations())
VALUES = st.one_of(
    st.integers(-10**6, 10**6).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(["", "nan", "inf", "-0", "1x2", "320x256", "0x0", "true", "maybe", "[1,2]",
                     "1,2,3", "a=b", "1e400", "puma560", "ur5", "bottom", "none", "mm"]),
    st.text(max_size=8))
SET = st.tuples(st.sampled_from(KEYS + ["nosuch.key", "tc", "", "tc.", ".x"]), VALUES).map(
    lambda kv: ("--set", f"{kv[0]}={kv[1]}"))
OPTIONS = st.one_of(
    SET,
    st.sampled_from(["320x256", "0x0", "-5x3", "abc", "99999x99999", "nanx3", "3"]).map(
        lambda r: ("--resolution", r)),
    st.sampled_from(["mm", "m", "in", "ft", ""]).map(lambda u: ("--units", u)),
    st.sampled_from(["<folder>", "<afile>", "<afile>/sub", "<folder>/new"]).map(
        lambda o: ("--out", o)),
    st.sampled_from(["<folder>", "<missing.toml>", "<junk.toml>", "<good.toml>",
                     "<bad_value.toml>", "<unknown.toml>", "<notes.txt>"]).map(
        lambda c: ("--config", c)),
    st.one_of(st.integers(-3, 2**40).map(str), st.sampled_from(["x", "1.5", ""])).map(
        lambda s: ("--seed", s)))


@st.composite
def command_lines(draw):
    command = draw(st.sampled_from(PART_COMMANDS + ("sweep", "calibrate", "experiment",
                                                    "config", "parts")))
    argv = [command]
    if command in PART_COMMANDS:
        argv.append(draw(st.sampled_from(PARTS)))
    elif command == "sweep":
        argv += [draw(st.sampled_from(PARTS)), "--grid",
                 draw(st.sampled_from(["tc.standoff_mm=500,600", "tc.standoff_mm=-1",
                                       "nosuch=1,2", "loop.w=", "tc.fov_mm=5x4,320x256"]))]
    elif command == "experiment":
        argv.append(draw(st.sampled_from(["fig9", "fig10", "table1", "fig11", ""])))
    if command not in ("config", "parts"):
        for flag, value in draw(st.lists(OPTIONS, max_size=4)):
            if command == "calibrate" and flag == "--units":
                continue
            argv += [flag, value]
        argv.append("--quiet")
    return argv


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(argv=command_lines())
@example(argv=["part", "pillar", "--set", "cell.keep_out_mm=\x1e", "--quiet"])  # splitlines
@example(argv=["plan", "pillar", "--seed", "-1", "--quiet"])  # numpy refuses it in the work
def test_any_command_line_is_accepted_or_refused_in_one_error_line(argv, files, monkeypatch,
                                                                   capsys):
    for name, stub in STUBS.items():
        monkeypatch.setattr(name, stand_in(name) if stub is accepted else stub)
    argv = [re.sub(r"<([^>]+)>", lambda m: str(files / m.group(1)), a) for a in argv]
    capsys.readouterr()
    try:
        code = main(argv)
    except Accepted:
        return
    except SystemExit as exc:  # argparse's own usage errors
        code = exc.code
    err = capsys.readouterr().err
    if code == 0:
        assert argv[0] in ("part", "config", "parts"), argv  # the others do work
        return
    lines = err.strip().splitlines()
    assert code == 2, (argv, err)
    assert len(lines) == 1 and lines[0].startswith("error: "), (argv, err)


def test_a_bug_still_shows_its_traceback_and_exits_1(monkeypatch, capsys):
    monkeypatch.setattr("core.model.samples.parts_table", lambda: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        main(["parts"])


def test_a_plan_stopped_or_killed_midway_leaves_no_output_that_looks_finished(tmp_path, capfd):
    from tests.test_cli import run_here

    out = tmp_path / "run"
    plan = ["plan", "two_tone_plate", "--resolution", "160x128", "--max-iter", "2", "--out",
            str(out)]
    command = [sys.executable, "-m", "core", *plan]
    done = run_here(capfd, *plan)  # the finished run the stopped ones must not spoil
    assert done.returncode == 0, done.stderr
    finished = sorted(p.name for p in out.iterdir())
    assert "report.json" in finished and not [n for n in finished if n.startswith(".")]
    before = {n: (out / n).read_bytes() for n in finished}
    def staging(files_in_it: int):  # the run's hidden folder, once it holds that many files
        return [p for p in out.glob(".partial-*") if len(list(p.iterdir())) >= files_in_it]

    # stopped while it plans, killed while it plans, killed while it writes its files
    for stop, files_in_it in ((signal.SIGTERM, 0), (signal.SIGKILL, 0), (signal.SIGKILL, 1)):
        run = subprocess.Popen(command + ["--seed", "5"], cwd=ROOT, stderr=subprocess.PIPE,
                               text=True)
        while run.poll() is None and not staging(files_in_it):
            time.sleep(0.01)
        run.send_signal(stop)
        _, err = run.communicate(timeout=60)
        if run.returncode == 0:  # it finished first: then it is whole, and the new "before"
            before = {n: (out / n).read_bytes() for n in finished}
            continue
        if stop == signal.SIGTERM:
            lines = err.strip().splitlines()
            assert run.returncode == 2 and lines[-1].startswith("error: interrupted"), err
            assert not [p for p in out.iterdir() if p.name.startswith(".")]  # cleaned up
        for left in out.glob(".partial-*"):  # a killed run's hidden folder, as a user finds it
            shutil.rmtree(left)
        names = sorted(p.name for p in out.iterdir() if not p.name.startswith("."))
        # the earlier run's files, whole, or (killed while moving in) no report.json
        assert names == finished or "report.json" not in names
        assert all((out / n).read_bytes() == before[n] for n in names if n in before
                   and "report.json" in names)


def test_a_stop_the_moment_the_staging_folder_is_made_finds_it_named(tmp_path, monkeypatch):
    # the SIGTERM handler removes the folders STAGING names: one made before it was named
    # was left behind by a stop in between (the suite caught it once)
    from core.cli import export

    named_when_stopped = []
    make = Path.mkdir

    def make_then_stop(path, *args, **kwargs):
        make(path, *args, **kwargs)
        if path.name.startswith(".partial-"):
            os.kill(os.getpid(), signal.SIGTERM)  # the stop arrives as the folder exists

    previous = signal.signal(signal.SIGTERM,
                             lambda *_: named_when_stopped.append(set(export.STAGING)))
    monkeypatch.setattr(Path, "mkdir", make_then_stop)
    try:
        with export.staged(tmp_path / "run", last="report.json") as folder:
            (folder / "report.json").write_text("{}")
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert named_when_stopped == [{folder}]
    assert not export.STAGING and not folder.exists()
