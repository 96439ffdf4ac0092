"""The PUMA 560 that carries the sensor: a Pinocchio model from standard DH, and inverse
kinematics for a viewpoint.

Standard DH parameters (Corke & Armstrong-Hélouvry, ICRA 1994), without the pedestal: the
base frame's origin is at the shoulder. Joint limits: Corke's MATLAB toolbox, after Wang &
Chen 1991. Metres and radians inside this module; mm and degrees at its interface.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import coal
import numpy as np
import pinocchio as pin

from core.settings import need, need_finite, setting
from core.viewpoint import Viewpoint, sensor_frame

# (d, a, alpha) per joint, metres and radians
DH = ((0.0, 0.0, math.pi / 2), (0.0, 0.4318, 0.0), (0.15005, 0.0203, -math.pi / 2),
      (0.4318, 0.0, math.pi / 2), (0.0, 0.0, -math.pi / 2), (0.0, 0.0, 0.0))
LIMITS_DEG = ((-160, 160), (-45, 225), (-225, 45), (-110, 170), (-100, 100), (-266, 266))
LIMIT_SET = "Corke MATLAB toolbox (after Wang & Chen 1991)"
REACH_M = 0.4318 + math.hypot(0.4318, 0.0203)  # shoulder to wrist centre, fully stretched


@dataclasses.dataclass(frozen=True)
class RobotSettings:
    """Settings ``robot.*``: how the sensor sits on the flange."""

    tool_xyz_mm: tuple[float, float, float] = setting(
        (0.0, 0.0, 150.0), "mm", "tool transform, translation: the camera's optical centre "
        "in the flange frame")
    tool_rpy_deg: tuple[float, float, float] = setting(
        (0.0, 0.0, 0.0), "deg", "tool transform, rotation: the sensor frame in the flange frame "
        "as roll, pitch, yaw about the flange's fixed x, y, z (R = Rz·Ry·Rx)")
    roll_step_deg: float = setting(
        30.0, "deg", "steps of the free rotation about the view axis tried to reach a pose")
    wrist_singular_deg: float = setting(
        2.0, "deg", "a pose with joint 5 this close to 0 (wrist axes 4 and 6 aligned) is a "
        "wrist singularity and counts as unreachable")
    sensor_box_mm: tuple[float, float] = setting(
        (340.0, 120.0), "mm", "sensor body for the collision check: length along the baseline "
        "x height; it reaches from the camera back to the flange")

    def __post_init__(self):
        need_finite(self, "robot")
        need(math.dist(self.tool_xyz_mm, (0, 0, 0)) <= 1000,
             "robot.tool_xyz_mm must put the camera within 1000 mm of the flange")
        need(0 <= self.wrist_singular_deg < 90, "robot.wrist_singular_deg must lie in [0, 90)")
        need(1 <= self.roll_step_deg <= 180, "robot.roll_step_deg must lie between 1 and 180")
        need(min(self.sensor_box_mm) > 0, "robot.sensor_box_mm must be positive")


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


def flange_pose(q) -> np.ndarray:
    """(4, 4) float: the flange in the base frame (m) at joint angles ``q`` (6,) rad."""
    m, frame = model()
    data = m.createData()
    pin.framesForwardKinematics(m, data, np.asarray(q, float))
    return data.oMf[frame].homogeneous.copy()


NAMED_DEG = {"qz": (0, 0, 0, 0, 0, 0), "qr": (0, 90, -90, 0, 0, 0), "qs": (0, 0, -90, 0, 0, 0),
             "qn": (0, 45, 180, 0, 45, 0)}


def _seeds() -> np.ndarray:
    """Starting configurations: the named poses, and the shoulder/elbow/wrist combinations
    (the eight arm configurations of the analytic solution) around a middle pose."""
    combos = [(s1, e, w) for s1 in (0.0, math.pi) for e in (-0.6, 0.6) for w in (-1.0, 1.0)]
    seeds = [np.radians(q) for q in NAMED_DEG.values()]
    seeds += [np.array([s1, 0.6, -math.pi / 2 + e, 0.3, w, 0.0]) for s1, e, w in combos]
    return np.array(seeds)


def _within_limits(q) -> np.ndarray | None:
    """q moved by whole turns into the joint limits, or None if some joint cannot be."""
    m, _ = model()
    out = np.array(q, float)
    for j in range(6):  # six joints
        for turn in (0.0, -2 * math.pi, 2 * math.pi, -4 * math.pi, 4 * math.pi):
            if m.lowerPositionLimit[j] <= out[j] + turn <= m.upperPositionLimit[j]:
                out[j] += turn
                break
        else:
            return None
    return out


def inverse_kinematics(target, iterations: int = 300, tolerance: float = 1e-10):
    """All distinct joint solutions (rad) that put the flange at ``target`` (4, 4), metres.

    Damped least squares on Pinocchio's frame Jacobian with the SE(3) log error (the
    upstream example's scheme), from every seed of :func:`_seeds`. Limits are not applied
    here; see :func:`_within_limits`.
    """
    m, frame = model()
    data = m.createData()
    goal = pin.SE3(np.asarray(target, float))
    found = []
    for q in _seeds():  # a dozen seeds, each a short iteration over 6 joints
        q = q.copy()
        for _ in range(iterations):
            pin.framesForwardKinematics(m, data, q)
            error = pin.log6(data.oMf[frame].actInv(goal)).vector
            if error @ error < tolerance ** 2:
                break
            jac = pin.computeFrameJacobian(m, data, q, frame, pin.ReferenceFrame.LOCAL)
            step = jac.T @ np.linalg.solve(jac @ jac.T + 1e-8 * np.eye(6), error)
            q = pin.integrate(m, q, step)
        else:
            continue
        q = np.mod(q + math.pi, 2 * math.pi) - math.pi
        if all(np.abs(np.angle(np.exp(1j * (q - other)))).max() > 1e-4 for other in found):
            found.append(q)
    return found


@dataclasses.dataclass(frozen=True)
class Reach:
    """Whether the robot can put the sensor at a viewpoint, and how."""

    reachable: bool
    joints_deg: list | None
    solutions_deg: list
    roll_deg: float
    margin_deg: float | None
    reason: str

    def as_dict(self) -> dict:
        return {"reachable": self.reachable, "joints_deg": self.joints_deg,
                "reach_reason": self.reason, "roll_deg": self.roll_deg,
                "limit_margin_deg": self.margin_deg, "other_solutions_deg": [
                    q for q in self.solutions_deg if q != self.joints_deg]}


def tool_transform(settings: RobotSettings) -> np.ndarray:
    """(4, 4) float: flange-from-sensor (mm), from ``robot.tool_xyz_mm`` and
    ``robot.tool_rpy_deg``; by default the camera 150 mm out on the flange's z axis, looking
    along it."""
    matrix = np.eye(4)
    matrix[:3, :3] = pin.rpy.rpyToMatrix(np.radians(settings.tool_rpy_deg))
    matrix[:3, 3] = settings.tool_xyz_mm
    return matrix


@functools.lru_cache(maxsize=8)
def _part_model(vertices: bytes, faces: bytes) -> coal.BVHModelOBBRSS:
    model = coal.BVHModelOBBRSS()
    v = np.frombuffer(vertices).reshape(-1, 3)
    f = np.frombuffer(faces, dtype=np.int64).reshape(-1, 3)
    model.beginModel(len(f), len(v))
    model.addVertices(v)
    model.addTriangles(f)
    model.endModel()
    return model


def sensor_box(viewpoint: Viewpoint, settings: RobotSettings | None = None):
    """The sensor body as a box from the camera back to the flange, centred on the baseline's
    middle: its extents (3,) mm and its base-from-box pose (4, 4), mm."""
    settings = settings or RobotSettings()
    length, height = settings.sensor_box_mm
    flange = np.linalg.inv(tool_transform(settings))[:3, 3]  # the flange in the sensor frame
    depth = max(-flange[2], 1.0)
    pose = sensor_frame(viewpoint)
    pose[:3, 3] = pose[:3, :3] @ [length / 2 - 45.0, 0.0, -depth / 2] + pose[:3, 3]
    return np.array([length, height, depth]), pose


def sensor_collides(viewpoint: Viewpoint, mesh, settings: RobotSettings | None = None) -> bool:
    """Whether the sensor body and flange (:func:`sensor_box`) intersect the part (coal, the
    collision library that ships with Pinocchio). mm."""
    part = _part_model(np.ascontiguousarray(mesh.vertices, float).tobytes(),
                       np.ascontiguousarray(mesh.faces, np.int64).tobytes())
    extents, pose = sensor_box(viewpoint, settings)
    request, result = coal.CollisionRequest(), coal.CollisionResult()
    coal.collide(coal.Box(*extents), coal.Transform3s(pose[:3, :3], pose[:3, 3]), part,
                 coal.Transform3s(), request, result)
    return result.isCollision()


def arm_points(joints_deg) -> np.ndarray:
    """(7, 3) float: the origins of joint frames 1-6 and of the flange at ``joints_deg`` (6,),
    in the base frame (mm), for drawing the arm as a chain of links (joints 1 and 2 sit at
    the shoulder, the base origin; 4-6 and the flange at the wrist centre)."""
    m, frame = model()
    data = m.createData()
    pin.framesForwardKinematics(m, data, np.radians(np.asarray(joints_deg, float)))
    origins = [data.oMi[j].translation for j in range(1, 7)] + [data.oMf[frame].translation]
    return np.array(origins) * 1000.0


def reach(viewpoint: Viewpoint, settings: RobotSettings | None = None, mesh=None) -> Reach:
    """Inverse kinematics for a viewpoint (mm, base frame), the free roll about its axis used
    where needed, joint limits respected; the reason when no configuration reaches it.

    The reason is "ok", "beyond reach", "joint limit of joint j", "wrist singularity (joint 5
    within ...° of 0)" (the roll about the view axis turns joint 6 only, so it cannot help
    there) or, with the part's placed ``mesh``, "collision of the sensor with the part".
    """
    settings = settings or RobotSettings()
    if mesh is not None and sensor_collides(viewpoint, mesh, settings):
        return Reach(False, None, [], 0.0, None, "collision of the sensor with the part")
    m, _ = model()
    flange_from_sensor = tool_transform(settings)
    base_from_sensor = sensor_frame(viewpoint)
    low, high = m.lowerPositionLimit, m.upperPositionLimit
    rolls = [0.0]
    step = settings.roll_step_deg
    rolls += [s * k * step for k in range(1, int(180 / step) + 1) for s in (1, -1)]
    violated = np.zeros(6, int)
    any_solution = wrist_singular = False
    for roll in rolls:  # a dozen rolls about the view axis at most
        turn = np.eye(4)
        turn[:3, :3] = pin.utils.rotate("z", math.radians(roll))
        flange = base_from_sensor @ turn @ np.linalg.inv(flange_from_sensor)
        flange[:3, 3] /= 1000.0  # mm -> m
        if np.linalg.norm(flange[:3, 3]) > math.hypot(REACH_M, 0.15005) + 1e-3:
            return Reach(False, None, [], 0.0, None, "beyond reach")
        solutions = inverse_kinematics(flange)
        any_solution |= bool(solutions)
        inside = [q for q in (_within_limits(s) for s in solutions) if q is not None]
        turns = 2 * math.pi * np.arange(-2, 3)
        for s in solutions:  # which joints no whole turn brings inside its limits
            shifted = s[:, None] + turns[None, :]
            violated += ~((shifted >= low[:, None]) & (shifted <= high[:, None])).any(axis=1)
        regular = [q for q in inside if abs(math.degrees(q[4])) >= settings.wrist_singular_deg]
        wrist_singular |= len(regular) < len(inside)
        inside = regular
        if inside:
            margins = [float(np.degrees(np.minimum(q - low, high - q).min())) for q in inside]
            best = int(np.argmax(margins))
            return Reach(True, np.round(np.degrees(inside[best]), 4).tolist(),
                         [np.round(np.degrees(q), 4).tolist() for q in inside], roll,
                         round(margins[best], 3), "ok")
    if not any_solution:
        return Reach(False, None, [], 0.0, None, "beyond reach")
    if wrist_singular:
        return Reach(False, None, [], 0.0, None, "wrist singularity (joint 5 within "
                     f"{settings.wrist_singular_deg:g}° of 0)")
    return Reach(False, None, [], 0.0, None, f"joint limit of joint {int(np.argmax(violated)) + 1}")


def robot_block(settings: RobotSettings, placement) -> dict:
    """What report.json says of the robot, enough to recompute FK from the joints."""
    return {"model": "PUMA 560, standard DH (Corke & Armstrong-Hélouvry 1994)",
            "limit_set": LIMIT_SET, "pedestal_m": 0.0,
            "dh_d_a_alpha": [[d, a, round(math.degrees(al), 6)] for d, a, al in DH],
            "limits_deg": [list(x) for x in LIMITS_DEG],
            "tool_transform_mm": tool_transform(settings).tolist(),
            "part_placement_mm": np.round(np.asarray(placement), 6).tolist()}


def tour(joints_deg) -> tuple[list[int], float]:
    """Order configurations (m, 6) deg into a tour: nearest neighbour in joint space from the
    first, then 2-opt until no swap shortens it. Returns the order and the total joint travel
    (deg, the sum over moves of the largest joint change, as the joints move together)."""
    q = np.asarray(joints_deg, float)
    if len(q) == 0:
        return [], 0.0
    cost = np.abs(q[:, None, :] - q[None, :, :]).max(axis=2)  # (m, m) pairwise moves
    order, left = [0], set(range(1, len(q)))
    while left:  # one pass per configuration
        nxt = min(left, key=lambda j: cost[order[-1], j])
        order.append(nxt)
        left.remove(nxt)
    improved = True
    while improved:  # 2-opt: reverse a stretch whenever that shortens the tour
        improved = False
        for i in range(1, len(order) - 1):
            for j in range(i + 1, len(order)):
                a, b, c = order[i - 1], order[i], order[j]
                d = order[j + 1] if j + 1 < len(order) else None
                old = cost[a, b] + (cost[c, d] if d is not None else 0.0)
                new = cost[a, c] + (cost[b, d] if d is not None else 0.0)
                if new < old - 1e-9:
                    order[i:j + 1] = order[i:j + 1][::-1]
                    improved = True
    travel = float(sum(cost[order[k], order[k + 1]] for k in range(len(order) - 1)))
    return order, travel
