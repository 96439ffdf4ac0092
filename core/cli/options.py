"""The command line's shared options and their checks: settings from --config,
--resolution and --set, the calibration file, views, placements and output folders."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

from core.errors import InputError
from core import settings


def at_least(least: int):
    """An argparse type: a whole number, ``least`` or more (a seed, a count of placements)."""
    def whole(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < least:
            raise argparse.ArgumentTypeError(f"must be a whole number, {least} or more (got "
                                             f"{text!r})")
        return value
    return whole


def calibration_option(parser) -> None:
    parser.add_argument("--calibration", metavar="FILE",
                        help="a calib.json from `calibrate`: Γ's sensor is the instrument it "
                             "was made on, reconstructing with it (default: the ideal "
                             "instrument and the nominal model)")


def calibrated(args, values: dict):
    """The calibration of ``--calibration`` (or None) and the settings with its instrument's
    ``world.*`` errors under the user's own."""
    if not getattr(args, "calibration", None):
        return None, values
    from core.evaluation.calibration import load_calibration
    calibration = load_calibration(args.calibration)
    return calibration, {**calibration.instrument, **values}


def common_options(parser, out_default: str = "out/<part>") -> None:
    parser.add_argument("--units", choices=["mm", "m", "in"], help="the mesh file's unit")
    parser.add_argument("--resolution", metavar="WxH", help="camera resolution (tc.resolution_px)")
    parser.add_argument("--set", action="append", default=[], metavar="key=value",
                        help="any setting by its dotted name (`python -m core config`)")
    parser.add_argument("--config", metavar="FILE", help="a TOML file of settings")
    parser.add_argument("--seed", type=at_least(0), default=0, help="seed of the simulated noise")
    parser.add_argument("--out", metavar="DIR", help=f"output folder (default {out_default})")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")


def settings_of(args) -> dict:
    """Every setting's value: defaults, then the config file, then --resolution, then --set."""
    values = settings.load_config(args.config) if args.config else {}
    if args.resolution:
        values.update(settings.parse_assignments([f"tc.resolution_px={args.resolution}"]))
    values.update(settings.parse_assignments(args.set))
    return values


def parse_view(text: str) -> tuple[np.ndarray, np.ndarray]:
    try:
        numbers = np.array([float(v) for v in text.split(",")])
    except ValueError:
        numbers = np.array([])
    if numbers.shape != (6,) or not np.isfinite(numbers).all():
        raise InputError(f"--view takes six numbers px,py,pz,vx,vy,vz (got {text!r})")
    return numbers[:3], numbers[3:]


def check_settings(values: dict) -> None:
    """Every bad setting, and an arm that does not load, reported before any work."""
    from core.robot import arm

    for section in settings.SECTIONS:
        settings.build(section, values)
    arm(settings.build("robot", values))


def placement_file(path: str) -> dict:
    """The ``cell.*`` settings of a placement.toml (any other setting in it is refused)."""

    found = settings.load_config(path)
    other = sorted(k for k in found if not k.startswith("cell."))
    if other:
        raise InputError(f"--place {path} may hold cell.* settings only (found "
                         f"{', '.join(other)}); give the rest with --config")
    return found


def check_out(out: Path) -> None:
    """Say in one line why the output folder ``out`` could not be made or written, before
    any work (and without making it)."""
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} is a file, not a folder; name a folder")
    parent = out
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"--out {out} lies under {parent}, which is a file; name a folder")
    if not os.access(parent, os.W_OK):
        raise InputError(f"--out {out}: {parent} is not writable; name another folder")


def writable_folder(out: Path) -> None:
    """Make the output folder ``out`` (:func:`check_out` has vetted it), or say in one line
    why it cannot be."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot make the output folder {out}: {exc.strerror}") from None
