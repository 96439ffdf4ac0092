"""The scans folder: a loop's scans on disk in the robot base frame, read back for Λ and g_k.

A plan writes each scan Γ made there (``python -m core plan PART --save-scans DIR``); a real
cell's sensor writes its own in the same layout, and ``python -m core loop PART --scans DIR``
runs Λ, Q, the switch K and g_k on them (:func:`replay`: :meth:`FeedbackLoop.step
<core.feedback.loop.FeedbackLoop.step>` given the scans, the one implementation of the loop). The
layout, format ``core.scans`` version 1:

``DIR/scans.json``
    ``format``, ``version``, ``frame`` and ``units`` (mm); the ``part`` (name, how it was
    given, its unit, and the digest of M as placed in the cell); ``seed`` and ``settings``
    (by dotted name, the values the plan ran with); ``turntable`` (its block, or null); and
    ``scans``, one record each: ``file`` (PLY, or E57 in metres), ``causes`` (its cause map,
    or null), ``k`` (the iteration it belongs to: 0 for V0's scans), ``viewpoint``
    (report.json's record of the view scanned: :func:`core.cli.export.viewpoint_record`) and
    ``robot`` (the joints and the sensor's base-from-sensor pose where the arm reached it).
``DIR/scan-NNN.ply``
    x, y, z in mm in the robot base frame; optionally nx, ny, nz (the sensor's normal
    estimate, toward the camera), ``sigma_mm`` (the sensor's σ of each point along its camera
    ray, mm), ``modulation_dn``, ``pixel`` (row-major camera pixel) and ``residual_mm``
    (a calibration's residual). Without ``sigma_mm`` Λ measures σ from the points
    (:func:`core.evaluation.local_fit.local_plane_sigma`), without normals it fits them.
``DIR/scan-NNN-causes.png``
    Optionally, the sensor's verdict per camera pixel: one byte each, a code of
    :data:`core.scanner.CAUSE_NAMES` (0 valid, 2 shadow, 3 glare, ...), the camera's size.

The frame: the robot base frame, where the arm's joints put the sensor. With a turntable
the points are in the base frame as the table stood for the scan (at its viewpoint's
``table_deg``); the reader turns them back by −table_deg about the table's axis into the
part's table frame (the base frame with the table at 0°), where M, V and Pc are
(:mod:`core.model.turntable`).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import trimesh

from core import settings as registry
from core.errors import InputError
from core.evaluation.local_fit import local_plane_sigma
from core.cli.export import viewpoint_from_record, viewpoint_record, write_json, write_png, \
    write_points
from core.scanner import CAUSE_NAMES, Scan
from core.model.turntable import Turntable
from core.model.viewpoint import sensor_frame
from core.settings import Settings

FORMAT, VERSION = "core.scans", 1
FRAME = ("robot base frame (mm): with a turntable, the base frame as the table stood for the "
         "scan (at its viewpoint's table_deg); the reader turns the points back by -table_deg "
         "about the table's axis into the part's table frame (the base frame at 0 deg)")
ON_PART_MM = 5.0  # a point this near M lies on the part
ON_PART_SHARE = 0.05  # a folder with fewer of its points on M was made of another part
CHECKED_POINTS = 2_000  # points of each scan that check it lies on the part, at most
PLY_BYTES = {"char": 1, "int8": 1, "uchar": 1, "uint8": 1, "short": 2, "int16": 2,
             "ushort": 2, "uint16": 2, "int": 4, "int32": 4, "uint": 4, "uint32": 4,
             "float": 4, "float32": 4, "double": 8, "float64": 8}  # a PLY property's bytes


def table_motion(turntable: Turntable | None, table_deg: float) -> np.ndarray:
    """(4, 4) float: base-from-table-frame for a scan taken with the table at ``table_deg``
    (identity at 0° or without a turntable)."""
    if not table_deg:
        return np.eye(4)
    if turntable is None:
        raise InputError(f"a scan was taken at table angle {table_deg:g} deg, but the cell has "
                         "no turntable; plan with --set cell.turntable=true as the scans were")
    return turntable.transform(table_deg)


def robot_pose(reach, robot) -> dict:
    """The ``robot`` record of a scan: the arm's joints (deg) and the sensor's base-from-sensor
    pose (4, 4; mm) they put it at (forward kinematics: :func:`core.robot.program.sensor_at`), both
    null where the arm does not reach the view (a sensor-only study)."""
    from core.robot.program import sensor_at

    if reach is None or not reach.reachable:
        return {"joints_deg": None, "sensor_pose_mm": None}
    held = sensor_at(reach.joints_deg, robot)
    return {"joints_deg": list(reach.joints_deg),
            "sensor_pose_mm": np.round(sensor_frame(held), 6).tolist()}


def write_scan_files(folder: Path, n: int, k: int, scan: Scan, loop) -> dict:
    """Write scan ``n`` (of iteration ``k``) as scan-NNN.ply and scan-NNN-causes.png in
    ``folder``, its points in the robot base frame (mm, float64 so they read back exactly);
    return its record for scans.json."""
    name = f"scan-{n:03d}"
    view = scan.viewpoint
    motion = table_motion(loop.turntable, view.table_deg)
    attributes = {"normals": scan.normals @ motion[:3, :3].T, "sigma_mm": scan.sigma_mm,
                  "modulation_dn": scan.modulation_dn, "pixel": scan.pixels}
    if scan.residual_mm is not None:
        attributes["residual_mm"] = scan.residual_mm
    write_points(folder / f"{name}.ply", trimesh.transform_points(scan.points, motion)
                 if view.table_deg else scan.points, dtype=np.float64, **attributes)
    causes = None
    if scan.causes is not None:
        causes = f"{name}-causes.png"
        write_png(folder / causes, scan.causes)
    reach = loop.reach(view)
    return {"file": f"{name}.ply", "causes": causes, "k": k, "points": scan.n_points,
            "viewpoint": viewpoint_record(view, reach), "robot": robot_pose(reach, loop.robot)}


class ScanWriter:
    """Writes a loop's scans into ``folder`` as Γ makes them, each round as it comes
    (``loop.run(measured=writer.add)``), and scans.json when closed (:meth:`close`).

    Parameters
    ----------
    folder : Path
    loop : FeedbackLoop
    part_spec : str
        The part as the command line was given it (a sample's name or a file's path).
    units : str, optional
        The file's unit as given (``--units``).
    """

    def __init__(self, folder, loop, part_spec: str, units: str | None = None):
        self.folder, self.loop = Path(folder), loop
        self.part_spec, self.units = part_spec, units
        self.records: list[dict] = []

    def add(self, k: int, scans: list) -> None:
        """Write the scans of iteration ``k``."""
        for scan in scans:
            self.records.append(write_scan_files(self.folder, len(self.records), k, scan,
                                                 self.loop))

    def close(self) -> dict:
        """Write scans.json (last: a folder without it holds no finished set); return it."""
        loop = self.loop
        header = {
            "format": FORMAT, "version": VERSION, "frame": FRAME, "units": "mm",
            "part": {"name": loop.part.name, "spec": self.part_spec, "units": self.units,
                     "digest": loop.part.digest(), "triangles": loop.part.n_triangles,
                     "bbox_mm": [round(float(v), 3) for v in loop.part.bbox_mm]},
            "seed": loop.seed,
            "settings": dict(loop.values),
            "turntable": None if loop.turntable is None else loop.turntable.block(),
            "camera_px": list(loop.tc.resolution_px),
            "scans": self.records,
        }
        write_json(self.folder / "scans.json", header)
        return header


def read_header(folder) -> tuple[dict, dict]:
    """scans.json of ``folder``, checked, and its settings typed by dotted name.

    Raises
    ------
    InputError
        A folder that is missing, a scans.json that is missing, does not parse, is of another
        format or a later version, or names a setting that does not exist.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"--scans {folder} " + ("is a file, not a folder" if folder.exists()
                                                 else "does not exist") +
                         "; name the folder that holds scans.json")
    path = folder / "scans.json"
    if not path.is_file():
        raise InputError(f"{path} does not exist; a scans folder holds scans.json beside its "
                         "scans (`python -m core plan PART --save-scans DIR` writes one)")
    try:
        header = json.loads(path.read_text())
    except UnicodeDecodeError:
        raise InputError(f"{path} is not text; it should be JSON") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path} does not parse as JSON: {exc.msg} at line {exc.lineno}, "
                         f"column {exc.colno}") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise InputError(f"{path} is not a scans file: it needs \"format\": \"{FORMAT}\"")
    version = header.get("version")
    if not isinstance(version, int) or not 1 <= version <= VERSION:
        raise InputError(f"{path} is version {version!r}; this reader reads version {VERSION}")
    if not isinstance(header.get("part", {}), dict):
        raise InputError(f"{path}: \"part\" must be an object (name, digest, ...)")
    seed = header.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise InputError(f"{path}: \"seed\" must be a whole number, 0 or more (got {seed!r})")
    if not isinstance(header.get("scans"), list) or not header["scans"]:
        raise InputError(f"{path} lists no scans; give \"scans\": [one record per scan]")
    block = header.get("settings") or {}
    if not isinstance(block, dict):
        raise InputError(f"{path}: \"settings\" must be an object of dotted names")
    declared = registry.declarations()
    unknown = sorted(set(block) - set(declared))
    if unknown:
        raise InputError(f"{path} names settings that do not exist: {', '.join(unknown)} "
                         "(`python -m core config` lists them)")
    return header, {name: registry.coerce(declared[name], value)
                    for name, value in block.items()}


def check_part(header: dict, part) -> None:
    """Refuse a part other than the one the scans were made of: another M, another unit or
    another placement in the cell (scans.json's digest), or, without a digest, another
    name."""
    made_of = header.get("part") or {}
    digest, name = made_of.get("digest"), made_of.get("name")
    if digest is not None and digest != part.digest():
        raise InputError(f"the scans were made of {name or 'another part'} "
                         f"({made_of.get('triangles', '?')} triangles) as placed then, not of "
                         f"{part.name} ({part.n_triangles:,} triangles) as placed here: give the "
                         "same part, --units and cell.* settings as the plan had")
    if digest is None and name is not None and name != part.name:
        raise InputError(f"the scans were made of {name}, not of {part.name}; give that part")


@dataclasses.dataclass(frozen=True)
class ScanFolder:
    """A scans folder as read.

    Attributes
    ----------
    path : Path
    header : dict
        scans.json.
    values : dict
        The settings to run the loop with, by dotted name.
    rounds : list of list of Scan
        ``rounds[k]``: the scans of iteration k, points (n, 3) float in the part's table
        frame (mm), σ along the camera ray (mm), normals toward the camera.
    summary : list of dict
        Per scan, in scans.json's order: file, k, points, what σ and normals came from,
        its median σ along the normal (mm), its point spacing (mm, where measured), and
        whether it has a cause map.
    """

    path: Path
    header: dict
    values: dict
    rounds: list
    summary: list


def read_points(path: Path) -> dict:
    """The arrays of a point file: ``positions`` (n, 3) float (mm) and, as the file has them,
    ``normals`` (n, 3) and per-point attributes (n,), all float64. A PLY is read with Open3D;
    an E57 (points in metres, as the standard has them) with pye57, its scans' own poses
    applied.

    Raises
    ------
    InputError
        A missing file, one that does not read, or one without points.
    """
    try:
        found = path.is_file()
    except (OSError, ValueError):  # a name no file system has (a NUL in it, say)
        found = False
    if not found:
        raise InputError(f"{path} named in scans.json is missing; write it or drop its record")
    if path.suffix.lower() == ".e57":
        arrays = _read_e57(path)
    elif path.suffix.lower() == ".ply":
        _check_ply(path)  # RPly says what it refuses on stderr, and reads a cut file as zeros
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            cloud = o3d.t.io.read_point_cloud(str(path))
        if "positions" not in cloud.point:
            raise InputError(f"{path} is empty or not a PLY point cloud; a scan is a PLY of "
                             "points x, y, z in mm")
        arrays = {name: cloud.point[name].numpy().astype(float) for name in cloud.point}
    else:
        raise InputError(f"{path}: a scan file is .ply (or .e57); got {path.suffix or 'none'}")
    if len(arrays["positions"]) == 0:
        raise InputError(f"{path} holds no points; a view that measured nothing has no scan "
                         "file: drop its record")
    return {name: a.reshape(len(a), -1) if name in ("positions", "normals") else a.ravel()
            for name, a in arrays.items()}


def _check_ply(path: Path) -> None:
    """Refuse a file that is not PLY, or a binary PLY of vertices alone that is shorter than
    its header says (a copy cut short)."""
    with open(path, "rb") as f:
        head = f.read(65_536)
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        raise InputError(f"{path} is not a PLY file (no PLY header); a scan is a PLY of points "
                         "x, y, z in mm")
    lines = head[:end].decode("ascii", "replace").split("\n")
    words = [line.split() for line in lines if line.strip()]
    elements = [w for w in words if w[0] == "element"]
    binary = any(w[:2] == ["format", "binary_little_endian"] or
                 w[:2] == ["format", "binary_big_endian"] for w in words)
    if not binary or len(elements) != 1 or elements[0][1] != "vertex":
        return  # ASCII, or a mesh's faces after the vertices: Open3D's reader judges it
    sizes = [PLY_BYTES.get(w[1]) for w in words if w[0] == "property"]
    if None in sizes:  # a list property, or a type PLY does not have
        return
    start = end + len(b"end_header") + (2 if head[end + 10:end + 12] == b"\r\n" else 1)
    wanted = start + int(elements[0][2]) * sum(sizes)
    if path.stat().st_size < wanted:
        raise InputError(f"{path} is cut short: {path.stat().st_size:,} bytes of the "
                         f"{wanted:,} its header promises; copy it again")


def _read_e57(path: Path) -> dict:
    """An E57 file's points (mm, every scan of it, each at its own pose) as arrays."""
    try:
        import pye57
    except ImportError:
        raise InputError(f"{path}: reading E57 needs pye57 (pip install pye57==0.4.19), or "
                         "convert the scan to PLY") from None
    try:
        e57 = pye57.E57(str(path))
        data = [e57.read_scan(i, ignore_missing_fields=True) for i in range(e57.scan_count)]
    except Exception as exc:  # libE57Format's own errors: the file, not a bug of ours
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise InputError(f"{path} does not read as E57: {first}") from None
    if not data or any("cartesianX" not in d for d in data):
        raise InputError(f"{path} has no cartesian points (x, y, z); export them from the "
                         "sensor's software")
    positions = np.concatenate([np.column_stack([d["cartesianX"], d["cartesianY"],
                                                 d["cartesianZ"]]) for d in data])
    return {"positions": 1000.0 * positions.astype(float)}  # E57 is in metres


def _cause_map(path: Path, shape: tuple[int, int]) -> np.ndarray:
    """(h, w) uint8: a scan's cause map, one code of CAUSE_NAMES per camera pixel."""
    if not path.is_file():
        raise InputError(f"{path} named in scans.json is missing; write it or set the scan's "
                         "\"causes\" to null (then Λ judges its holes from the points alone)")
    causes = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if causes is None or causes.ndim != 2 or causes.dtype != np.uint8:
        raise InputError(f"{path} is not a one-byte-per-pixel PNG of cause codes")
    if causes.shape != shape:
        raise InputError(f"{path} is {causes.shape[1]}x{causes.shape[0]} px; the camera "
                         f"(tc.resolution_px) is {shape[1]}x{shape[0]}")
    if causes.max() >= len(CAUSE_NAMES):
        raise InputError(f"{path} holds code {int(causes.max())}; the codes are 0-"
                         f"{len(CAUSE_NAMES) - 1} ({', '.join(CAUSE_NAMES)})")
    return causes


def read_scan(folder: Path, record: dict, turntable, shape) -> tuple[Scan, dict]:
    """One scan of scans.json read into the part's table frame: the :class:`Scan` Λ judges
    and its line of the summary (:attr:`ScanFolder.summary`).

    What the file lacks Λ measures from the points (:func:`local_plane_sigma`): σ off a
    local plane fit (the sensor's σ along the ray is that over |cos α|, α between the ray and
    the normal, as :meth:`Scan.along_normal` counts it back) and, without the sensor's
    normals, the plane's normals. Points that are not finite (an organised cloud's empty
    pixels) are dropped. ``modulation_dn`` and ``pixel`` are NaN and −1 where unknown; the
    simulator's truth (true causes, true pose) is None.
    """
    try:  # the view of the iteration the scan belongs to
        view = dataclasses.replace(viewpoint_from_record(record["viewpoint"]), k=record["k"])
    except InputError as exc:
        raise InputError(f"scans.json's record of {record['file']}: {exc}") from None
    except (KeyError, TypeError, AttributeError, ValueError) as exc:
        raise InputError(f"scans.json's record of {record['file']}: its viewpoint is not "
                         f"report.json's viewpoint record ({type(exc).__name__}: {exc}); give "
                         "id, k, position_mm, direction, up, standoff_mm, shots, cause") from None
    arrays = read_points(folder / str(record["file"]))
    points = arrays.pop("positions")
    keep = np.isfinite(points).all(axis=1)
    if not keep.any():
        raise InputError(f"{folder / record['file']} holds no finite points")
    arrays = {name: a[keep] for name, a in arrays.items()}
    motion = np.linalg.inv(table_motion(turntable, view.table_deg))
    points = trimesh.transform_points(points[keep], motion) if view.table_deg else points[keep]
    n = len(points)
    normals = arrays.get("normals")
    if normals is not None:
        normals = normals @ motion[:3, :3].T
    sigma = arrays.get("sigma_mm")
    if sigma is not None and not (np.isfinite(sigma) & (sigma > 0)).all():
        raise InputError(f"{folder / record['file']}: sigma_mm must be positive and finite at "
                         "every point; drop the attribute to have Λ measure σ from the points")
    spacing = None
    if sigma is None or normals is None:
        if n < 4:
            raise InputError(f"{folder / record['file']} has {n} point(s), too few to measure "
                             "σ from; give each point's sigma_mm")
        measured, fitted, spacing = local_plane_sigma(points, view.position)
        normals = fitted if normals is None else normals
    causes = None if record.get("causes") is None else _cause_map(
        folder / str(record["causes"]), shape)
    scan = Scan(viewpoint=view, points=points, sigma_mm=np.ones(n) if sigma is None else sigma,
                modulation_dn=arrays.get("modulation_dn", np.full(n, np.nan)),
                normals=normals, pixels=arrays.get("pixel", np.full(n, -1.0)).astype(np.int64),
                causes=causes, true_causes=None, true_pose=None, fringe_image=None,
                white_image=None, time_s=0.0, residual_mm=arrays.get("residual_mm"))
    if sigma is None:  # σ along the ray, so that σ off the surface is the fit's
        scan = dataclasses.replace(scan, sigma_mm=measured / scan.along_normal(np.ones(n)))
    line = {"file": str(record["file"]), "k": int(record["k"]), "points": n,
            "dropped": int((~keep).sum()),
            "sigma": "sensor" if sigma is not None else "local plane fit",
            "normals": "sensor" if "normals" in arrays else "local plane fit",
            "median_sigma_mm": round(float(np.median(scan.sigma_normal_mm)), 5),
            "spacing_mm": None if spacing is None else round(spacing, 4),
            "cause_map": causes is not None}
    return scan, line


def read_scans(folder, header: dict, values: dict, part) -> ScanFolder:
    """Every scan of a scans folder read and checked (:func:`read_scan`), grouped by k.

    Raises
    ------
    InputError
        A record without its file, k or viewpoint; the iterations not 0, 1, ... without a
        gap; a file that is missing, empty or unreadable; a cause map of another size; or
        scans that lie off the part (another part, unit or placement).
    """
    folder = Path(folder)
    tc = registry.build("tc", values)
    turntable = Turntable.of((part.cell or {}).get("turntable"))
    shape = tuple(reversed(tc.resolution_px))
    scans, summary = [], []
    for n, record in enumerate(header["scans"]):
        if not isinstance(record, dict) or not {"file", "k", "viewpoint"} <= set(record):
            raise InputError(f"scans.json's scan {n} needs \"file\", \"k\" and \"viewpoint\" "
                             "(report.json's viewpoint record)")
        if not isinstance(record["k"], int) or isinstance(record["k"], bool) or record["k"] < 0:
            raise InputError(f"scans.json's scan {n}: k is the iteration, 0 or more "
                             f"(got {record['k']!r})")
        scan, line = read_scan(folder, record, turntable, shape)
        scans.append((record["k"], scan))
        summary.append(line)
    ks = sorted({k for k, _ in scans})
    if ks != list(range(len(ks))):
        raise InputError(f"scans.json has scans of iterations {ks}; they must run 0, 1, 2, ... "
                         "without a gap (k = 0: V0's scans)")
    rounds = [[scan for k, scan in scans if k == i] for i in ks]
    _check_on_part(part, [scan for _, scan in scans], folder)
    return ScanFolder(folder, header, values, rounds, summary)


def _check_on_part(part, scans: list, folder: Path) -> None:
    """Refuse scans whose points do not lie on M: of another part, in another frame or
    unit."""
    mesh = part.placed()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                        o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    checked = np.concatenate([s.points[::max(1, len(s.points) // CHECKED_POINTS)]
                              for s in scans])
    distance = scene.compute_distance(o3d.core.Tensor(checked.astype(np.float32))).numpy()
    share = float((distance < ON_PART_MM).mean())
    if share < ON_PART_SHARE:
        raise InputError(f"only {share:.1%} of the points in {folder} lie within {ON_PART_MM:g} "
                         f"mm of {part.name} as placed: scans of another part, in another frame "
                         "than the robot base frame, or not in mm")


def replay(part, read: ScanFolder, seed: int = 0):
    """The feedback loop stepped on the folder's scans, iteration by iteration: f0 as the
    plan had it, then for each k its scans through :meth:`FeedbackLoop.step
    <core.feedback.loop.FeedbackLoop.step>` (Λ, Q, K, g_k), with no world (the loop knows M alone).

    Raises
    ------
    InputError
        Scans of an iteration after the switch K closed.
    """
    from core.feedback.loop import FeedbackLoop

    if registry.build("cell", read.values).setups != "1":
        raise InputError("the loop reads the scans of one setup; run it with cell.setups = 1")
    loop = FeedbackLoop(part, None, Settings.of(read.values), seed=seed)
    for k, scans in enumerate(read.rounds):
        if loop.stop is not None:
            stop = loop.stop
            raise InputError(f"the folder has scans of k={k}, but the switch K closed at "
                             f"k={stop['k']} ({stop['reason'].replace('_', ' ')}); drop them, "
                             "or run with the settings they were planned with")
        loop.step(scans)
    return loop


def switch_block(loop) -> dict:
    """The switch K after the last iteration: open (g_k's views next) or closed, and why."""
    last, q_tol = loop.records[-1], loop.settings.q_tol
    stop = loop.stop
    if stop is None:
        why = (f"Q = {last.q:.4g} ≥ loop.q_tol = {q_tol:g}: g_k plans {len(loop.pending)} "
               "view(s) next")
    else:
        why = {"converged": f"Q = {last.q:.4g} < loop.q_tol = {q_tol:g}",
               "max_iterations": f"k = {stop['k']} is loop.max_iter = {loop.settings.max_iter}",
               "no_new_viewpoints": "g_k found no new viewpoint for what is left"}[stop["reason"]]
    return {"closed": stop is not None, "reason": None if stop is None else stop["reason"],
            "k": last.k, "Q": round(last.q, 6), "q_tol": q_tol, "why": why}


def scans_block(read: ScanFolder) -> dict:
    """The report's ``scans``: where they came from and what Λ judged them with."""
    given = [line["cause_map"] and line["sigma"] == "sensor" for line in read.summary]
    bare = [not line["cause_map"] and line["sigma"] != "sensor" for line in read.summary]
    judged = ("the sensor's σ and cause maps" if all(given) else "the points alone"
              if all(bare) else "the sensor's σ and cause maps where given, the points "
              "alone elsewhere")
    return {"folder": str(read.path), "format": FORMAT, "version": read.header["version"],
            "count": len(read.summary), "iterations": len(read.rounds), "judged_from": judged,
            "per_scan": read.summary}


def round_report(loop, read: ScanFolder, out, progress=None) -> dict:
    """What ``python -m core loop`` writes into ``out`` after the folder's scans: report.json
    (Table 1 so far, the switch K, the views scanned and g_k's next ones with the scans' own
    block), next_views.csv (:func:`core.cli.export.write_viewpoints`) and next_program.csv and
    .json, .yaml and (a UR arm) .script (their robot program, timed:
    :func:`core.cli.report.loop_program`), empty once K is closed.
    With K closed, the plan's own files come first (:func:`core.cli.report.loop_report`: Δ's
    error map, Table 1, the program of every view), report.json holding the plan's report.

    Returns
    -------
    dict
        report.json's content.
    """
    from core.cli.export import write_table1, write_viewpoints
    from core.robot.program import write_program
    from core.cli.report import iteration_rows, loop_program, loop_report, part_summary

    out = Path(out)
    part, stop = loop.part, loop.stop
    pending = loop.pending
    reaches = [loop.reach(v) for v in pending]
    program = loop_program(loop, pending)
    if stop is not None:  # K closed: Δ and the plan's files, as `plan` writes them
        report = loop_report(loop, None, out, progress)
    else:
        records = iteration_rows(loop)
        report = {
            "part": part_summary(part), "iterations": records, "stop": None,
            "coverage": records[-1]["coverage"],
            "measurable_coverage": round(loop.measurable_coverage, 6),
            "sensor_measurable_coverage": round(loop._share(loop.sensor_measurable), 6),
            "unreachable": loop.unreachable_block,
            "expected_area_mm2": round(loop.surf.expected_area_mm2, 3),
            "surface_area_mm2": round(float(loop.surf.weight.sum()), 3),
            "unmeasured": loop.unmeasured_block,
            "viewpoints": [viewpoint_record(v, loop.reach(v)) for v in loop.viewpoints],
            "seed": loop.seed,
            "settings": {k: registry.format_value(v) for k, v in loop.values.items()},
        }
        write_table1(out / "table1.csv", records)
    report.update({
        "switch": switch_block(loop),
        "next_views": [viewpoint_record(v, r) for v, r in zip(pending, reaches)],
        "next_program": {k: program[k] for k in ("joint_travel_deg", "moves_free", "moves_via",
                                                 "moves_planned", "moves_colliding",
                                                 "cycle_time_s")},
        "scans": scans_block(read),
    })
    write_viewpoints(out / "next_views.csv", pending)
    write_program(out, program, "next_program")
    write_json(out / "report.json", report)
    return report
