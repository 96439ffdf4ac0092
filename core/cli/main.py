"""Command line: ``python -m core parts | config | part | views | scan | place | plan | loop |
sweep | calibrate | experiment``.

Exit 0 on success; exit 2 on bad input with one line on stderr starting ``error:``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import sys
from pathlib import Path

from core.errors import InputError
from core.cli.console import INTERRUPTED, OPEN_LINE, error_line
from core.cli.options import at_least, calibration_option, check_out, common_options
from core.cli.commands import HANDLERS


class _Parser(argparse.ArgumentParser):
    """argparse whose usage errors are one ``error:`` line and exit 2, like bad input."""

    def error(self, message):
        raise InputError(f"{message} (see `{self.prog} --help`)")


def _parser() -> argparse.ArgumentParser:
    summary, exits = (" ".join(part.replace("``", "").split())
                      for part in __doc__.strip().split("\n\n"))
    parser = _Parser(prog="python -m core", description=summary, epilog=exits)
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def command(name: str, does: str, writes: str = ""):
        """A subcommand: ``does`` in the list of commands; with what it writes, on its own
        --help page; its handler (:data:`core.cli.commands.HANDLERS`) registered with it."""
        page = does[0].upper() + does[1:] + (f"; writes {writes}" if writes else "") + "."
        sub = commands.add_parser(name, help=does, description=page)
        sub.set_defaults(handler=HANDLERS[name])
        return sub

    command("parts", "list the sample parts")
    config = command("config", "print every setting with its default, unit and meaning")
    config.add_argument("--markdown", action="store_true",
                        help="as Markdown tables, a section each (docs/settings.md)")
    part = command("part", "load a part and report its size and repairs")
    part.add_argument("part", help="a sample part's name or a mesh file path")
    part.add_argument("--units", choices=["mm", "m", "in"], help="the file's unit")
    part.add_argument("--json", action="store_true", help="print the summary as JSON")

    scan = command("scan", "measure the part from one viewpoint (Γ)",
                   "DIR/scan.json, points.ply, causes.png and fringe.png")
    scan.add_argument("part", help="a sample part's name or a mesh file path")
    scan.add_argument("--view", metavar="px,py,pz,vx,vy,vz",
                      help="camera position (mm, base frame) and viewing direction; default: "
                           "above the part's bounding-box centre at the standoff, looking down")
    scan.add_argument("--shots", type=int, default=1, help="measurements averaged (M)")
    calibration_option(scan)
    common_options(scan)

    views = command("views", "plan the initial viewpoints V0 with f0", "DIR/viewpoints.csv")
    views.add_argument("part", help="a sample part's name or a mesh file path")
    views.add_argument("--baseline", action="store_true",
                       help="also plan by greedy set cover, for comparison")
    common_options(views)

    place = command("place", "search the part's placement in the cell (resting pose, turn, "
                    "position) where the arm reaches the most of it",
                    "DIR/placement.toml (for `plan --place`) and placement.json")
    place.add_argument("part", help="a sample part's name or a mesh file path")
    place.add_argument("--top", type=at_least(1), default=5, help="placements listed (default 5)")
    common_options(place)

    plan = command("plan", "plan V0, run the feedback loop to the switch K, map the error (Δ)",
                   "DIR/report.json, report.html, table1.csv, viewpoints.csv, error_map.ply, "
                   "error_map.csv, error_map.png, program.json, program.csv and program.yaml "
                   "(report.html: the inspection report to file; program.yaml: a ROS 2 "
                   "JointTrajectory; for a UR arm, program.script in URScript too; with "
                   "cell.setups = 2: the report, Table 1, views and fused map of the whole "
                   "part, and in setup-1/ and setup-2/ each setup's own files, its program "
                   "among them)")
    plan.add_argument("part", help="a sample part's name or a mesh file path")
    plan.add_argument("--place", metavar="auto|FILE",
                      help="the part's placement: auto (search it first, as `place` does) or a "
                           "placement.toml that `place` wrote (default: cell.* settings)")
    plan.add_argument("--max-iter", type=int, metavar="K", help="feedback iterations at most "
                      "(loop.max_iter)")
    plan.add_argument("--save-scans", metavar="DIR",
                      help="also write every scan the loop made to DIR (PLY in the robot base "
                           "frame with σ per point, cause maps, scans.json), as `loop` reads "
                           "them")
    calibration_option(plan)
    common_options(plan)

    loop = command("loop", "run Λ, Q, the switch K and g_k on scans a sensor wrote (a real "
                   "cell's step after each round of scans)",
                   "OUT/report.json, table1.csv, next_views.csv, next_program.csv and "
                   "next_program.json (g_k's views next and their program; none once K is "
                   "closed, when the plan's error map, views and program are written too)")
    loop.add_argument("part", help="the part the scans are of: a sample part's name or a mesh "
                                   "file path")
    loop.add_argument("--scans", metavar="DIR", required=True,
                      help="the scans folder: scans.json beside PLY (or E57) scans, as "
                           "`plan --save-scans` writes it")
    loop.add_argument("--units", choices=["mm", "m", "in"], help="the mesh file's unit")
    loop.add_argument("--set", action="append", default=[], metavar="key=value",
                      help="a setting over scans.json's (e.g. loop.q_tol=0.05)")
    loop.add_argument("--config", metavar="FILE", help="a TOML file of settings over scans.json's")
    loop.add_argument("--out", metavar="OUT", help="output folder (default out/<part>/loop)")
    loop.add_argument("--quiet", action="store_true", help="no progress lines")

    sweep = command("sweep", "plan every point of settings grids over parts, as Dask tasks",
                    "DIR/sweep.csv, sweep.json and sweep.html")
    sweep.add_argument("parts", nargs="+", metavar="PART",
                       help="sample parts' names or mesh file paths")
    sweep.add_argument("--grid", action="append", default=[], metavar="key=v1,v2,...",
                       help="a setting and its values (pairs as AxB); the sweep is the "
                            "cartesian product of the grids over the parts")
    sweep.add_argument("--scheduler", metavar="ADDRESS",
                       help="an existing Dask scheduler (tcp://host:8786); default: a "
                            "LocalCluster on this machine")
    sweep.add_argument("--workers", type=int, metavar="N",
                       help="the LocalCluster's worker processes (default: one per core)")
    common_options(sweep, out_default="out/sweep")

    experiment = command("experiment", "the paper's own experiments on its flat two-tone "
                         "plate: fig9, fig10 or table1", "DIR/NAME.csv, NAME.png and NAME.json")
    experiment.add_argument("name", help="fig9, fig10 or table1")
    experiment.add_argument("--shots", type=int, default=8,
                            help="fig10: the shots averaged against one (M)")
    experiment.add_argument("--resolution", metavar="WxH",
                            help="camera resolution (tc.resolution_px)")
    experiment.add_argument("--set", action="append", default=[], metavar="key=value",
                            help="any setting by its dotted name (`python -m core config`)")
    experiment.add_argument("--config", metavar="FILE", help="a TOML file of settings")
    experiment.add_argument("--seed", type=at_least(0), default=0,
                            help="seed of the simulated noise")
    experiment.add_argument("--out", metavar="DIR", help="output folder (default out/experiments)")
    experiment.add_argument("--quiet", action="store_true", help="no progress lines")

    calibrate = command("calibrate", "calibrate the sensor: checkerboard camera calibration "
                        "and the pixel-to-pixel reference-plane model",
                        "DIR/calib.json and calib_tables.npz (its per-pixel tables, which "
                        "--calibration reads beside it)")
    calibrate.add_argument("--resolution", metavar="WxH",
                           help="camera resolution (tc.resolution_px)")
    calibrate.add_argument("--set", action="append", default=[], metavar="key=value",
                           help="any setting; world.k1 ... world.mount_error_deg are the "
                                "instrument's errors (default: a typical sensor's)")
    calibrate.add_argument("--config", metavar="FILE", help="a TOML file of settings")
    calibrate.add_argument("--seed", type=at_least(0), default=0, help="seed of poses and noise")
    calibrate.add_argument("--out", metavar="DIR", help="output folder (default out/calibration)")
    calibrate.add_argument("--quiet", action="store_true", help="no progress lines")
    return parser


def _run(args) -> None:
    if getattr(args, "out", None):  # a folder that cannot be written fails now, not at the end
        check_out(Path(args.out))
    args.handler(args)


def _interrupted(signum, frame):
    """SIGTERM: remove the run's staged output and leave at once, with the one ``error:``
    line and exit 2.

    Raising KeyboardInterrupt instead, as Ctrl-C does, can land in a finaliser of the
    compiler's, where it is swallowed and leaves a lock held: a plan stopped while it loaded
    its compiled kernels waited on that lock for good. Nothing is unwound here, so nothing
    waits; the line is written straight to the file descriptor."""
    export = sys.modules.get("core.cli.export")
    for folder in list(getattr(export, "STAGING", ())):
        shutil.rmtree(folder, ignore_errors=True)
    os.write(2, (("\n" if OPEN_LINE[0] else "") + f"error: {INTERRUPTED}\n").encode())
    os._exit(2)


def main(argv=None) -> int:
    """Run one subcommand: 0 when it worked; 2 with one ``error:`` line for what the user can
    change (bad input, a path that cannot be read or written, an interrupted run); a bug
    still shows its traceback (exit 1)."""
    previous = signal.signal(signal.SIGTERM, _interrupted)
    try:
        _run(_parser().parse_args(argv))
    except InputError as exc:
        error_line(str(exc))
        return 2
    except KeyboardInterrupt:
        error_line(INTERRUPTED)
        return 2
    except BrokenPipeError:
        # the reader of our output left (`python -m core config | head`): stop quietly, and
        # keep Python's flush at exit from writing to the closed pipe again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except OSError as exc:
        if exc.filename is None:
            raise
        error_line(f"{exc.filename}: {exc.strerror or exc}; check the path, its permissions and "
               "the free disk space")
        return 2
    finally:
        signal.signal(signal.SIGTERM, previous)
    return 0


if __name__ == "__main__":
    sys.exit(main())
