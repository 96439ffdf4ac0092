"""The arms: the paper's PUMA 560 (a Pinocchio model from standard DH) and any revolute
arm from a URDF (example-robot-data's UR3/5/10 and xArm7 by name, or a file), the settings
``robot.*``, the tool transform and the robot block of a report. Metres and radians inside,
mm and degrees at the interface."""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
import os
import sys
from importlib import metadata
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import pinocchio as pin

from core.errors import InputError
from core.settings import need, need_finite, setting


# (d, a, alpha) per joint, metres and radians
DH = ((0.0, 0.0, math.pi / 2), (0.0, 0.4318, 0.0), (0.15005, 0.0203, -math.pi / 2),
      (0.4318, 0.0, math.pi / 2), (0.0, 0.0, -math.pi / 2), (0.0, 0.0, 0.0))
LIMITS_DEG = ((-160, 160), (-45, 225), (-225, 45), (-110, 170), (-100, 100), (-266, 266))
LIMIT_SET = "Corke MATLAB toolbox (after Wang & Chen 1991)"
ABANDON_AFTER = 20  # IK iterations after which a seed still 0.01 (m, rad) off is dropped
REACH_M = 0.4318 + math.hypot(0.4318, 0.0203)  # shoulder to wrist centre, fully stretched
ARMS = {  # robot.model -> the URDF in example-robot-data's robots/ folder (None: built here)
    "puma560": None,
    "ur3": "ur_description/urdf/ur3_robot.urdf",
    "ur5": "ur_description/urdf/ur5_robot.urdf",
    "ur10": "ur_description/urdf/ur10_robot.urdf",
    "ur3_limited": "ur_description/urdf/ur3_joint_limited_robot.urdf",
    "ur5_limited": "ur_description/urdf/ur5_joint_limited_robot.urdf",
    "ur10_limited": "ur_description/urdf/ur10_joint_limited_robot.urdf",
    "xarm7": "xarm_description/urdf/xarm7.urdf",
}
ARM_TITLES = {"puma560": "PUMA 560", "ur3": "UR3", "ur5": "UR5", "ur10": "UR10",
              "ur3_limited": "UR3 (joints ±180°)", "ur5_limited": "UR5 (joints ±180°)",
              "ur10_limited": "UR10 (joints ±180°)", "xarm7": "xArm7"}


@dataclasses.dataclass(frozen=True)
class RobotSettings:
    """Settings ``robot.*``: which arm carries the sensor, and how the sensor sits on it."""

    model: str = setting(
        "puma560", "", "the arm: the paper's PUMA 560, an arm of example-robot-data by name, or "
        "urdf (the file robot.urdf)", choices=(*ARMS, "urdf"))
    urdf: str = setting("", "", "a URDF file of the arm when robot.model = urdf")
    flange_frame: str = setting(
        "", "", "the URDF frame the tool mounts on (empty: tool0 if the URDF has it, else its "
        "last frame)")
    link_radius_mm: float = setting(
        60.0, "mm", "the arm's links as capsules of this radius between joint origins, for the "
        "collision check against the part and the table")
    pedestal_radius_mm: float = setting(
        150.0, "mm", "the robot's pedestal: a column of this radius about the base axis from "
        "the table top up to the first joint, which the sensor and the forearm must miss")
    tool_xyz_mm: tuple[float, float, float] = setting(
        (0.0, 0.0, 150.0), "mm", "tool transform, translation: the camera's optical centre "
        "in the flange frame")
    tool_rpy_deg: tuple[float, float, float] = setting(
        (0.0, 0.0, 0.0), "deg", "tool transform, rotation: the sensor frame in the flange frame "
        "as roll, pitch, yaw about the flange's fixed x, y, z (R = Rz·Ry·Rx)")
    roll_step_deg: float = setting(
        30.0, "deg", "steps of the free rotation about the view axis tried to reach a pose")
    wrist_singular_deg: float = setting(
        2.0, "deg", "a pose this close to a wrist singularity (PUMA 560: joint 5 within this of "
        "0; other arms: the Jacobian's smallest singular value under its sine) is unreachable")
    repeatability_mm: float = setting(
        0.03, "mm", "the arm's stated pose repeatability, position, as a standard deviation per "
        "axis (the PUMA 560's ±0.1 mm as 3σ): what the planner assumes when it aligns scans "
        "and budgets uncertainty (the simulated truth is world.pose_error_mm)")
    repeatability_deg: float = setting(
        0.003, "deg", "the arm's stated pose repeatability, rotation, as a standard deviation")
    joint_speed_deg_s: float = setting(
        60.0, "deg/s", "each joint's speed in the program's moves (at most its URDF velocity "
        "limit): the cycle time's, and URScript movej's v")
    joint_accel_deg_s2: float = setting(
        80.0, "deg/s²", "each joint's acceleration in the program's moves: the cycle time's, "
        "and URScript movej's a")
    settle_s: float = setting(
        0.2, "s", "the arm's settling at each view before the sensor's exposure")
    sensor_box_mm: tuple[float, float] = setting(
        (340.0, 120.0), "mm", "sensor body for the collision check: length along the baseline "
        "x height; it reaches from the camera back to the flange")

    def __post_init__(self):
        need_finite(self, "robot")
        need(self.joint_speed_deg_s > 0 and self.joint_accel_deg_s2 > 0,
             "robot.joint_speed_deg_s and robot.joint_accel_deg_s2 must be positive")
        need(self.settle_s >= 0, "robot.settle_s must be zero or positive (s)")
        need(math.dist(self.tool_xyz_mm, (0, 0, 0)) <= 1000,
             "robot.tool_xyz_mm must put the camera within 1000 mm of the flange")
        need(0 <= self.wrist_singular_deg < 90, "robot.wrist_singular_deg must lie in [0, 90)")
        need(1 <= self.roll_step_deg <= 180, "robot.roll_step_deg must lie between 1 and 180")
        need(min(self.sensor_box_mm) > 0, "robot.sensor_box_mm must be positive")
        need(self.link_radius_mm >= 0, "robot.link_radius_mm must be zero or positive")
        need(self.pedestal_radius_mm >= 0, "robot.pedestal_radius_mm must be zero or positive")
        need(self.repeatability_mm >= 0 and self.repeatability_deg >= 0,
             "robot.repeatability_mm and robot.repeatability_deg must be zero or positive")
        need(self.model != "urdf" or bool(self.urdf.strip()),
             "robot.model = urdf needs the file: --set robot.urdf=PATH")

    @property
    def title(self) -> str:
        """The arm's name for people (``"PUMA 560"``, ``"UR5"``, the URDF's robot name)."""
        return arm(self).title


def dh_matrix(theta, d, a, alpha) -> np.ndarray:
    """The standard DH link transform Rz(θ)·Tz(d)·Tx(a)·Rx(α), (4, 4)."""
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st],
                     [0, sa, ca, d], [0, 0, 0, 1.0]])


@functools.lru_cache(maxsize=1)
def model() -> tuple[pin.Model, int]:
    """The PUMA 560 as a Pinocchio model and the id of its flange frame.

    Joint i turns about its own z; it sits at the fixed part Tz(d)·Tx(a)·Rx(α) of link i−1.
    """
    m = pin.Model()
    parent = 0
    placement = pin.SE3.Identity()
    for i, (d, a, alpha) in enumerate(DH):
        parent = m.addJoint(parent, pin.JointModelRZ(), placement, f"joint{i + 1}")
        m.appendBodyToJoint(parent, pin.Inertia.Random(), pin.SE3.Identity())
        placement = pin.SE3(dh_matrix(0.0, d, a, alpha))
    frame = m.addFrame(pin.Frame("flange", parent, 0, placement, pin.FrameType.OP_FRAME))
    m.lowerPositionLimit = np.radians([lo for lo, _ in LIMITS_DEG])
    m.upperPositionLimit = np.radians([hi for _, hi in LIMITS_DEG])
    return m, frame


NAMED_DEG = {"qz": (0, 0, 0, 0, 0, 0), "qr": (0, 90, -90, 0, 0, 0), "qs": (0, 0, -90, 0, 0, 0),
             "qn": (0, 45, 180, 0, 45, 0)}


@dataclasses.dataclass(frozen=True, eq=False)
class Arm:
    """A serial arm as Pinocchio sees it, with what reach needs of it.

    Attributes
    ----------
    name, title : str
        ``robot.model`` and the arm's name for people.
    model : pinocchio.Model
        Revolute joints only, one coordinate each (nq = nv); limits in rad.
    flange : int
        The frame the tool mounts on.
    seeds : (s, nq) float
        Starting configurations of the IK (rad).
    reach_m : float
        No flange pose farther than this from ``shoulder_m`` is reachable (the chain's
        stretched length: a quick reject before any IK).
    shoulder_m : (3,) float
        The first joint's origin that moves with the arm (base frame, m).
    ready_deg : (nq,) float
        A pose to draw the arm in when it holds nothing (the PUMA 560's qr).
    source : str
        Where the model comes from (DH table, example-robot-data URDF, a file).
    roll_is_last_joint : bool
        The last joint turns about the flange's own z axis through its origin (the PUMA 560,
        the URs): a roll of the tool about that axis moves the last joint alone.
    """

    name: str
    title: str
    model: pin.Model
    flange: int
    seeds: np.ndarray
    reach_m: float
    shoulder_m: np.ndarray
    ready_deg: np.ndarray
    source: str
    roll_is_last_joint: bool = False

    @property
    def dof(self) -> int:
        return self.model.nq

    def forward(self, q) -> pin.Data:
        """Pinocchio data after forward kinematics (joints and frames) at ``q`` (nq,) rad."""
        data = self.model.createData()
        pin.framesForwardKinematics(self.model, data, np.asarray(q, float))
        return data


def _last_joint_rolls_flange(m: pin.Model, flange: int) -> bool:
    """Whether turning the last joint spins the flange about its own z through its origin."""
    data = m.createData()
    q = pin.neutral(m)
    pin.framesForwardKinematics(m, data, q)
    before = data.oMf[flange].homogeneous.copy()
    q[-1] += 0.1
    pin.framesForwardKinematics(m, data, q)
    change = np.linalg.inv(before) @ data.oMf[flange].homogeneous
    axis = pin.log3(change[:3, :3])
    return bool(np.linalg.norm(change[:3, 3]) < 1e-9 and abs(abs(axis[2]) - 0.1) < 1e-9)


def _chain_reach(m: pin.Model, flange: int) -> tuple[float, np.ndarray]:
    """The stretched length of the chain from its first moving joint to the flange (m), an
    upper bound of the flange's distance from that joint, and that joint's origin."""
    data = m.createData()
    pin.framesForwardKinematics(m, data, pin.neutral(m))
    origins = [data.oMi[j].translation for j in range(1, m.njoints)]
    origins.append(data.oMf[flange].translation)
    lengths = np.linalg.norm(np.diff(origins, axis=0), axis=1)
    return float(lengths.sum()), np.array(origins[0])


def _puma() -> Arm:
    m, frame = model()
    combos = [(s1, e, w) for s1 in (0.0, math.pi) for e in (-0.6, 0.6) for w in (-1.0, 1.0)]
    seeds = [np.radians(q) for q in NAMED_DEG.values()]
    seeds += [np.array([s1, 0.6, -math.pi / 2 + e, 0.3, w, 0.0]) for s1, e, w in combos]
    return Arm("puma560", "PUMA 560", m, frame, np.array(seeds), math.hypot(REACH_M, 0.15005),
               np.zeros(3), np.array(NAMED_DEG["qr"], float),
               "standard DH (Corke & Armstrong-Hélouvry 1994), limits " + LIMIT_SET,
               _last_joint_rolls_flange(m, frame))


def robots_folder():
    """example-robot-data's ``robots/`` folder (the package ships URDFs, no Python module)."""
    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        raise InputError("robot models other than the PUMA 560 need the example-robot-data "
                         "package; run `make run` (or pip install -r requirements.txt)") from None
    return Path(dist.locate_file("cmeel.prefix/share/example-robot-data/robots"))


@contextlib.contextmanager
def _stderr_to_null():
    """Silence the C++ URDF parser's own messages on file descriptor 2 (ours say it better)."""
    sys.stderr.flush()
    saved = os.dup(2)
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 2)
    try:
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _urdf_arm(name: str, path: Path, flange_frame: str, title: str | None = None) -> Arm:
    try:
        ElementTree.parse(path)
    except (ElementTree.ParseError, OSError) as exc:
        raise InputError(f"the URDF {path} does not load: it is not valid XML ({exc}); give a "
                         "valid robot description (robot.urdf)") from None
    try:
        with _stderr_to_null():
            m = pin.buildModelFromUrdf(str(path))
    except (RuntimeError, ValueError, OSError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"the URDF {path} does not load: {first}; give a valid robot "
                         "description (robot.urdf)") from None
    if m.nq == 0:
        raise InputError(f"the URDF {path} has no joints; it is not an arm")
    if m.nq != m.nv or any(j.nq != 1 for j in m.joints[1:]):
        raise InputError(f"the URDF {path} has joints of more than one coordinate (continuous "
                         "or floating); reach handles revolute arms only")
    names = [f.name for f in m.frames]
    if flange_frame:
        if flange_frame not in names:
            raise InputError(f"the URDF {path} has no frame {flange_frame!r} for "
                             f"robot.flange_frame; its last frames are {', '.join(names[-4:])}")
        frame = m.getFrameId(flange_frame)
    else:
        frame = m.getFrameId("tool0") if "tool0" in names else len(m.frames) - 1
    # revolute limits past ±360° (or none given) are clipped: whole turns are tried anyway
    m.lowerPositionLimit = np.maximum(m.lowerPositionLimit, -2 * math.pi)
    m.upperPositionLimit = np.minimum(m.upperPositionLimit, 2 * math.pi)
    low, high = np.maximum(m.lowerPositionLimit, -math.pi), np.minimum(m.upperPositionLimit,
                                                                       math.pi)
    rng = np.random.default_rng(0)  # fixed: the same arm always gets the same seeds
    seeds = np.vstack([np.clip(pin.neutral(m), low, high), (low + high) / 2,
                       rng.uniform(low, high, (10, m.nq))])
    reach_m, shoulder = _chain_reach(m, frame)
    ready = np.degrees(np.clip(np.zeros(m.nq), m.lowerPositionLimit, m.upperPositionLimit))
    return Arm(name, title or m.name or path.stem, m, frame, seeds, reach_m, shoulder, ready,
               f"URDF {path.name}" + (f" ({path.parent.parent.name} in example-robot-data)"
                                      if title else ""), _last_joint_rolls_flange(m, frame))


@functools.lru_cache(maxsize=8)
def _arm(name: str, urdf: str, flange_frame: str) -> Arm:
    if name == "puma560":
        return _puma()
    if name == "urdf":
        path = Path(urdf).expanduser()
        if not path.is_file():
            raise InputError(f"robot.urdf = {urdf!r} is not a file; give the path of the arm's "
                             "URDF")
        return _urdf_arm("urdf", path, flange_frame)
    if name not in ARMS:
        raise InputError(f"no robot model {name!r}; choose one of {', '.join(ARMS)} or urdf")
    return _urdf_arm(name, robots_folder() / ARMS[name], flange_frame, ARM_TITLES[name])


def arm(settings: RobotSettings | None = None) -> Arm:
    """The arm of ``robot.model`` (and ``robot.urdf``, ``robot.flange_frame``), loaded once."""
    settings = settings or RobotSettings()
    return _arm(settings.model, settings.urdf, settings.flange_frame)


def tool_transform(settings: RobotSettings) -> np.ndarray:
    """(4, 4) float: flange-from-sensor (mm), from ``robot.tool_xyz_mm`` and
    ``robot.tool_rpy_deg``; by default the camera 150 mm out on the flange's z axis, looking
    along it."""
    matrix = np.eye(4)
    matrix[:3, :3] = pin.rpy.rpyToMatrix(np.radians(settings.tool_rpy_deg))
    matrix[:3, 3] = settings.tool_xyz_mm
    return matrix


def robot_block(settings: RobotSettings, placement) -> dict:
    """What report.json says of the robot, enough to recompute FK from the joints."""
    robot = arm(settings)
    block = {"model": robot.title if robot.name != "puma560" else
             "PUMA 560, standard DH (Corke & Armstrong-Hélouvry 1994)",
             "robot_model": settings.model, "source": robot.source,
             "limits_deg": np.round(np.degrees(np.column_stack(
                 [robot.model.lowerPositionLimit, robot.model.upperPositionLimit])), 4).tolist(),
             "joint_names": list(robot.model.names)[1:],
             "tool_transform_mm": tool_transform(settings).tolist(),
             "link_radius_mm": settings.link_radius_mm,
             "part_placement_mm": np.round(np.asarray(placement), 6).tolist()}
    if robot.name == "puma560":
        block.update({"limit_set": LIMIT_SET, "pedestal_m": 0.0,
                      "dh_d_a_alpha": [[d, a, round(math.degrees(al), 6)] for d, a, al in DH]})
    if settings.model == "urdf":
        block["urdf"] = settings.urdf
    return block
