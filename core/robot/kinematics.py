"""Forward kinematics, compiled for serial chains of revolute joints (numba), and inverse
kinematics: the PUMA 560's closed form (all eight configurations) and damped least squares
for any other arm, from seeds fixed per arm."""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pinocchio as pin

from core.runtime.compiled import jit
from core.robot.arms import ABANDON_AFTER, Arm, DH, arm


def flange_pose(q, robot: Arm | None = None) -> np.ndarray:
    """(4, 4) float: the flange in the base frame (m) at joint angles ``q`` (nq,) rad."""
    return chain_points(q, robot)[1][0]
# --- compiled kinematics of a serial chain of revolute joints (metres, radians) -------------
# Pinocchio answers one configuration per call from Python, and the IK's few dozen steps per
# seed, the reach test's thousands of poses and the program's move checks made the call
# overhead the robot's main cost; these kernels do the same algebra compiled
# (core.runtime.compiled).


@jit
def _times(a, b, out):
    """``out`` (4, 4) = a @ b for rigid transforms (4, 4), written out (no BLAS call)."""
    for r in range(3):
        for c in range(4):
            out[r, c] = a[r, 0] * b[0, c] + a[r, 1] * b[1, c] + a[r, 2] * b[2, c]
        out[r, 3] += a[r, 3]
    out[3, :3] = 0.0
    out[3, 3] = 1.0


@jit
def _joint_frames(placements, axes, q, frames):
    """Fill ``frames`` (nq, 4, 4) with each joint's frame in the base frame at ``q`` (nq,)
    rad: the parent's frame times the joint's placement (nq, 4, 4) times its turn about its
    unit axis (nq, 3) (Rodrigues)."""
    turn, local = np.eye(4), np.empty((4, 4))
    for i in range(q.shape[0]):  # six or seven joints
        x, y, z = axes[i, 0], axes[i, 1], axes[i, 2]
        c, s = math.cos(q[i]), math.sin(q[i])
        v = 1.0 - c
        turn[0, 0], turn[0, 1], turn[0, 2] = c + x * x * v, x * y * v - z * s, x * z * v + y * s
        turn[1, 0], turn[1, 1], turn[1, 2] = y * x * v + z * s, c + y * y * v, y * z * v - x * s
        turn[2, 0], turn[2, 1], turn[2, 2] = z * x * v - y * s, z * y * v + x * s, c + z * z * v
        _times(placements[i], turn, local)
        if i == 0:
            frames[0] = local
        else:
            _times(frames[i - 1], local, frames[i])


@jit
def _chain_points(placements, axes, tip, tip_joint, qs, points, flanges):
    """For each configuration of ``qs`` (n, nq) rad: the joint origins and the flange's
    (``points`` (n, nq + 1, 3), m) and the flange's pose (``flanges`` (n, 4, 4), m); the
    flange is ``tip`` (4, 4) in joint ``tip_joint``'s frame."""
    frames = np.empty((qs.shape[1], 4, 4))
    for n in range(qs.shape[0]):  # configurations
        _joint_frames(placements, axes, qs[n], frames)
        _times(frames[tip_joint], tip, flanges[n])
        points[n, :-1] = frames[:, :3, 3]
        points[n, -1] = flanges[n, :3, 3]


@jit
def _log6(pose, out):
    """``out`` (6,): the twist (linear, angular) of ``pose`` (4, 4), as Pinocchio's log6
    gives it; the angle in [0, π], its axis from the symmetric part near a half turn."""
    cosine = min(max((pose[0, 0] + pose[1, 1] + pose[2, 2] - 1.0) / 2.0, -1.0), 1.0)
    t = math.acos(cosine)
    sx, sy, sz = pose[2, 1] - pose[1, 2], pose[0, 2] - pose[2, 0], pose[1, 0] - pose[0, 1]
    if t < 1e-4:  # skew = 2 sin(t) axis
        f = 0.5 * (1.0 + t * t / 6.0)
        wx, wy, wz = f * sx, f * sy, f * sz
    elif t < math.pi - 1e-3:
        f = t / (2.0 * math.sin(t))
        wx, wy, wz = f * sx, f * sy, f * sz
    else:  # near a half turn: a row of (1 - cos) a aᵀ, its sign from skew
        k = 0
        for i in range(1, 3):
            if pose[i, i] > pose[k, k]:
                k = i
        ax = (pose[k, 0] + pose[0, k]) / 2.0 - (cosine if k == 0 else 0.0)
        ay = (pose[k, 1] + pose[1, k]) / 2.0 - (cosine if k == 1 else 0.0)
        az = (pose[k, 2] + pose[2, k]) / 2.0 - (cosine if k == 2 else 0.0)
        f = t / math.sqrt(ax * ax + ay * ay + az * az)
        if ax * sx + ay * sy + az * sz < 0.0:
            f = -f
        wx, wy, wz = f * ax, f * ay, f * az
    px, py, pz = pose[0, 3], pose[1, 3], pose[2, 3]
    t2 = wx * wx + wy * wy + wz * wz
    t = math.sqrt(t2)
    if t < 1e-4:
        alpha, beta = 1.0 - t2 / 12.0 - t2 * t2 / 720.0, 1.0 / 12.0 + t2 / 720.0
    else:
        st, ct = math.sin(t), math.cos(t)
        alpha, beta = t * st / (2.0 * (1.0 - ct)), 1.0 / t2 - st / (2.0 * t * (1.0 - ct))
    dot = beta * (wx * px + wy * py + wz * pz)
    out[0] = alpha * px - 0.5 * (wy * pz - wz * py) + dot * wx
    out[1] = alpha * py - 0.5 * (wz * px - wx * pz) + dot * wy
    out[2] = alpha * pz - 0.5 * (wx * py - wy * px) + dot * wz
    out[3], out[4], out[5] = wx, wy, wz


@jit
def _local_jacobian(frames, axes, flange, tip_joint, jac):
    """``jac`` (6, nq): the flange's Jacobian in its own frame (linear rows, then angular), as
    Pinocchio's LOCAL frame Jacobian; joints past ``tip_joint`` do not move it."""
    jac[:] = 0.0
    for j in range(tip_joint + 1):  # the joints that carry the flange
        f, a = frames[j], axes[j]  # the joint's axis w in the base frame, its lever r
        wx = f[0, 0] * a[0] + f[0, 1] * a[1] + f[0, 2] * a[2]
        wy = f[1, 0] * a[0] + f[1, 1] * a[1] + f[1, 2] * a[2]
        wz = f[2, 0] * a[0] + f[2, 1] * a[1] + f[2, 2] * a[2]
        rx, ry, rz = flange[0, 3] - f[0, 3], flange[1, 3] - f[1, 3], flange[2, 3] - f[2, 3]
        vx, vy, vz = wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx
        for r in range(3):  # in the flange's frame: its rotation's transpose
            jac[r, j] = flange[0, r] * vx + flange[1, r] * vy + flange[2, r] * vz
            jac[3 + r, j] = flange[0, r] * wx + flange[1, r] * wy + flange[2, r] * wz


@jit
def _damped_step(jac, error, step):
    """``step`` (nq,) = Jᵀ (J Jᵀ + 1e-8 I)⁻¹ e for ``jac`` (6, nq) and ``error`` (6,): the
    6 x 6 system by Cholesky, written out."""
    a = np.empty((6, 6))
    for r in range(6):
        for c in range(r + 1):
            a[r, c] = jac[r] @ jac[c] + (1e-8 if r == c else 0.0)
    for c in range(6):  # a = L Lᵀ, L in the lower triangle
        for r in range(c):
            a[c, c] -= a[c, r] * a[c, r]
        a[c, c] = math.sqrt(a[c, c])
        for r in range(c + 1, 6):
            for k in range(c):
                a[r, c] -= a[r, k] * a[c, k]
            a[r, c] /= a[c, c]
    x = error.copy()
    for r in range(6):  # L y = e, then Lᵀ x = y
        for k in range(r):
            x[r] -= a[r, k] * x[k]
        x[r] /= a[r, r]
    for r in range(5, -1, -1):
        for k in range(r + 1, 6):
            x[r] -= a[k, r] * x[k]
        x[r] /= a[r, r]
    for j in range(step.shape[0]):
        step[j] = jac[0, j] * x[0] + jac[1, j] * x[1] + jac[2, j] * x[2] + jac[3, j] * x[
            3] + jac[4, j] * x[4] + jac[5, j] * x[5]


@jit
def _dls(placements, axes, tip, tip_joint, goal, q, iterations, tolerance, abandon_after):
    """Damped least squares from ``q`` (nq,) rad towards the flange pose ``goal`` (4, 4) m:
    (True, q) at a solution, else (False, q). The scheme of :func:`_solve`'s Pinocchio loop."""
    nq = q.shape[0]
    q = q.copy()
    frames, flange, inverse, off = (np.empty((nq, 4, 4)), np.empty((4, 4)), np.eye(4),
                                    np.empty((4, 4)))
    error, jac, step = np.empty(6), np.empty((6, nq)), np.empty(nq)
    for i in range(iterations):  # a few to a few dozen steps of a 6 x 6 solve
        _joint_frames(placements, axes, q, frames)
        _times(frames[tip_joint], tip, flange)
        for r in range(3):  # the flange's inverse, then the goal in the flange's frame
            for c in range(3):
                inverse[r, c] = flange[c, r]
            inverse[r, 3] = -(flange[0, r] * flange[0, 3] + flange[1, r] * flange[1, 3]
                              + flange[2, r] * flange[2, 3])
        _times(inverse, goal, off)
        _log6(off, error)
        size = error @ error
        if size < tolerance ** 2:
            return True, q
        if i == abandon_after and size > 1e-4:  # still far: a pose it will not reach
            return False, q
        _local_jacobian(frames, axes, flange, tip_joint, jac)
        _damped_step(jac, error, step)
        q += step
    return False, q


@dataclasses.dataclass(frozen=True, eq=False)
class Chain:
    """An arm as the compiled kinematics see it: revolute joints in series.

    Attributes
    ----------
    placements : (nq, 4, 4) float
        Each joint's frame in its parent's at zero angle (m).
    axes : (nq, 3) float
        Each joint's unit axis in its own frame.
    tip : (4, 4) float
        The flange in the frame of joint ``tip_joint`` (m).
    tip_joint : int
        The joint (0-based) the flange sits on.
    """

    placements: np.ndarray
    axes: np.ndarray
    tip: np.ndarray
    tip_joint: int


@functools.lru_cache(maxsize=8)
def chain(robot: Arm) -> Chain | None:
    """The arm as a serial chain of revolute joints (:class:`Chain`), or None where its model
    is not one (a prismatic or branching joint): Pinocchio computes it then. Checked against
    Pinocchio's forward kinematics at a few configurations."""
    m = robot.model
    if any(m.parents[i] != i - 1 for i in range(1, m.njoints)):
        return None
    data = m.createData()
    zero = np.zeros(m.nq)
    pin.forwardKinematics(m, data, zero)
    rest = [data.oMi[i].homogeneous.copy() for i in range(1, m.njoints)]
    axes = []
    for j in range(m.nq):  # turn each joint alone by 1 rad: its frame turns about its axis
        pin.forwardKinematics(m, data, np.eye(m.nq)[j])
        turn = np.linalg.inv(rest[j]) @ data.oMi[j + 1].homogeneous
        axes.append(pin.log3(turn[:3, :3]))
        if abs(np.linalg.norm(axes[-1]) - 1.0) > 1e-9 or np.abs(turn[:3, 3]).max() > 1e-9:
            return None
    frame = m.frames[robot.flange]
    out = Chain(np.array([m.jointPlacements[i].homogeneous for i in range(1, m.njoints)]),
                np.array(axes), frame.placement.homogeneous.copy(), frame.parentJoint - 1)
    if out.tip_joint < 0:
        return None
    rng = np.random.default_rng(0)
    for q in rng.uniform(-math.pi, math.pi, (5, m.nq)):  # the same as Pinocchio's, or unused
        points, flanges = _compiled_points(out, q[None])
        pin.framesForwardKinematics(m, data, q)
        expected = [data.oMi[i].translation for i in range(1, m.njoints)]
        if np.abs(points[0, :-1] - expected).max() > 1e-9 or np.abs(
                flanges[0] - data.oMf[robot.flange].homogeneous).max() > 1e-9:
            return None
    return out


def _compiled_points(kin: Chain, qs) -> tuple[np.ndarray, np.ndarray]:
    """Joint origins and flange (n, nq + 1, 3) and the flange's pose (n, 4, 4), m, at ``qs``
    (n, nq) rad, by the compiled kernel."""
    qs = np.ascontiguousarray(qs, float)
    points, flanges = np.empty((len(qs), qs.shape[1] + 1, 3)), np.empty((len(qs), 4, 4))
    _chain_points(kin.placements, kin.axes, kin.tip, kin.tip_joint, qs, points, flanges)
    return points, flanges


def chain_points(qs, robot: Arm | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(n, nq + 1, 3) float: the joint origins and the flange's at each configuration of
    ``qs`` (n, nq) rad, and (n, 4, 4) float the flange's pose; base frame, m."""
    robot = robot or arm()
    qs = np.atleast_2d(np.asarray(qs, float))
    kin = chain(robot)
    if kin is not None:
        return _compiled_points(kin, qs)
    points, flanges = [], []
    for q in qs:  # Pinocchio, one configuration at a time
        data = robot.forward(q)
        points.append([data.oMi[j].translation for j in range(1, robot.model.njoints)]
                      + [data.oMf[robot.flange].translation])
        flanges.append(data.oMf[robot.flange].homogeneous)
    return np.array(points).reshape(len(qs), -1, 3), np.array(flanges).reshape(-1, 4, 4)


def _solve(robot: Arm, data, goal: pin.SE3, q, iterations: int, tolerance: float):
    """Damped least squares from ``q`` (the upstream example's scheme): q or None; compiled
    (:func:`_dls`) for a serial revolute chain, else Pinocchio's loop."""
    kin = chain(robot)
    if kin is not None:
        found, q = _dls(kin.placements, kin.axes, kin.tip, kin.tip_joint, goal.homogeneous,
                        np.asarray(q, float), iterations, tolerance, ABANDON_AFTER)
        return q if found else None
    m, frame = robot.model, robot.flange
    q = np.array(q, float)
    for i in range(iterations):  # a few to a few dozen steps of a 6x6 solve
        pin.framesForwardKinematics(m, data, q)
        error = pin.log6(data.oMf[frame].actInv(goal)).vector
        if error @ error < tolerance ** 2:
            return q
        if i == ABANDON_AFTER and error @ error > 1e-4:  # still far: a pose it will not reach
            return None
        jac = pin.computeFrameJacobian(m, data, q, frame, pin.ReferenceFrame.LOCAL)
        step = jac.T @ np.linalg.solve(jac @ jac.T + 1e-8 * np.eye(6), error)
        q = pin.integrate(m, q, step)
    return None


def inverse_kinematics(target, iterations: int = 300, tolerance: float = 1e-10,
                       robot: Arm | None = None, first=None):
    """Distinct joint solutions (rad) that put the flange at ``target`` (4, 4), metres:
    numerically, for any arm.

    Damped least squares on Pinocchio's frame Jacobian with the SE(3) log error, from each of
    the arm's own seeds in turn (fixed per arm: the answer is a function of the pose alone,
    never of poses asked before). Limits are not applied here; see :func:`_judged`.
    With ``first(q) -> bool``, stop at the first solution it accepts. The PUMA 560's reach
    uses its closed form instead (:func:`puma560_ik`, every solution at once).
    """
    robot = robot or arm()
    data = robot.model.createData()
    goal = pin.SE3(np.asarray(target, float))
    found = []
    for q in robot.seeds:  # a dozen or two seeds
        q = _solve(robot, data, goal, q, iterations, tolerance)
        if q is None:
            continue
        q = np.mod(q + math.pi, 2 * math.pi) - math.pi
        if all(np.abs(np.angle(np.exp(1j * (q - other)))).max() > 1e-4 for other in found):
            found.append(q)
            if first is not None and first(q):
                break
    return found


# the eight branches of the closed form, in their fixed order: shoulder (θ1 = φ + asin, or
# φ + π − asin), elbow (θ3 = −ψ ± acos), wrist (sin θ5 ≥ 0, or ≤ 0: the flip)
_BRANCHES = np.array([[s, e, w] for s in (1.0, -1.0) for e in (1.0, -1.0) for w in (1.0, -1.0)])


def puma560_ik(targets) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form inverse kinematics of the PUMA 560 (standard DH of :data:`DH`, no
    pedestal; Paul & Zhang 1986, as in Corke's ``ikine560``): the eight configurations that
    put the flange at each pose, shoulder left/right x elbow up/down x wrist flip.

    The wrist centre p is the flange's origin (d5 = d6 = a4 = a5 = a6 = 0). With
    X = a2·c2 + a3·c23 − d4·s23 and Y = a2·s2 + a3·s23 + d4·c23 (frame 1's plane):

    - shoulder: px·s1 − py·c1 = d3, so θ1 = atan2(py, px) + asin(d3 / r) or
      atan2(py, px) + π − asin(d3 / r), r = √(px² + py²) (none where r < d3);
    - elbow: X² + Y² = a2² + a3² + d4² + 2·a2·(a3·c3 − d4·s3) with X = c1·px + s1·py and
      Y = pz, so θ3 = −atan2(d4, a3) ± acos(K / √(a3² + d4²)),
      K = (X² + Y² − a2² − a3² − d4²) / (2·a2) (none where |K| exceeds the root);
    - shoulder pitch: (X, Y) is (a2 + a3·c3 − d4·s3, a3·s3 + d4·c3) turned by θ2, so
      θ2 = atan2(Y, X) − atan2(a3·s3 + d4·c3, a2 + a3·c3 − d4·s3);
    - wrist: R03 = Rz(θ1)·Ry(−θ23) and R36 = R03ᵀ·R = Rz(θ4)·Ry(−θ5)·Rz(θ6) (ZYZ with the
      middle angle negated), so θ5 = atan2(±√(r13² + r23²), r33),
      θ4 = atan2(∓r23, ∓r13), and θ6 the angle of the turn about z that Rz(θ4)·Ry(−θ5)
      leaves of R36 (exact however near the wrist singularity θ5 = 0, where only θ4 + θ6
      is fixed and θ4 follows the rounding).

    Parameters
    ----------
    targets : (4, 4) or (n, 4, 4) float
        Flange poses in the base frame (m).

    Returns
    -------
    solutions : (8, 6) or (n, 8, 6) float
        Joint angles (rad, each in [−π, π); no joint limits applied), branch by branch in
        the fixed order of :data:`_BRANCHES`. Coincident branches (at a singularity) repeat.
    valid : (8,) or (n, 8) bool
        Whether the branch exists (the wrist centre within the shoulder's and the elbow's
        reach); an invalid branch's angles are meaningless.

    Examples
    --------
    >>> q = np.radians([20.0, 60.0, -100.0, 30.0, 45.0, 40.0])
    >>> solutions, valid = puma560_ik(flange_pose(q))
    >>> bool(valid.all()), bool(np.abs(solutions - q).max(axis=1).min() < 1e-9)
    (True, True)
    """
    t = np.asarray(targets, float)
    single = t.ndim == 2
    t = t.reshape(-1, 1, 4, 4)  # (n, 1): broadcast over the eight branches
    (_, _, _), (_, a2, _), (d3, a3, _), (d4, _, _) = DH[:4]
    shoulder, elbow, wrist = _BRANCHES.T  # (8,) each
    px, py, pz = t[..., 0, 3], t[..., 1, 3], t[..., 2, 3]  # (n, 1)
    ratio = d3 / np.maximum(np.hypot(px, py), 1e-300)
    lean = np.arcsin(np.minimum(ratio, 1.0))
    q1 = np.arctan2(py, px) + np.where(shoulder > 0, lean, math.pi - lean)  # (n, 8)
    c1, s1 = np.cos(q1), np.sin(q1)
    x = c1 * px + s1 * py
    k = (x * x + pz * pz - a2 * a2 - a3 * a3 - d4 * d4) / (2.0 * a2 * math.hypot(a3, d4))
    valid = (ratio <= 1.0 + 1e-12) & (np.abs(k) <= 1.0 + 1e-12)  # a hair over: the boundary
    q3 = elbow * np.arccos(np.clip(k, -1.0, 1.0)) - math.atan2(d4, a3)
    c3, s3 = np.cos(q3), np.sin(q3)
    q2 = np.arctan2(pz, x) - np.arctan2(a3 * s3 + d4 * c3, a2 + a3 * c3 - d4 * s3)
    c23, s23 = np.cos(q2 + q3), np.sin(q2 + q3)
    r = t[..., :3, :3]  # (n, 1, 3, 3)
    # R36 = R03ᵀ R, R03 = [[c1 c23, −s1, −c1 s23], [s1 c23, c1, −s1 s23], [s23, 0, c23]]
    rows = np.stack([np.stack([c1 * c23, s1 * c23, s23], -1), np.stack([-s1, c1, 0 * c1], -1),
                     np.stack([-c1 * s23, -s1 * s23, c23], -1)], -2)  # R03ᵀ, (n, 8, 3, 3)
    r36 = rows @ r
    s5 = wrist * np.hypot(r36[..., 0, 2], r36[..., 1, 2])
    q5 = np.arctan2(s5, r36[..., 2, 2])
    q4 = np.arctan2(-wrist * r36[..., 1, 2], -wrist * r36[..., 0, 2])
    c4, s4, c5, s5 = np.cos(q4), np.sin(q4), np.cos(q5), np.sin(q5)
    # Rz(θ6) = Ry(θ5)·Rz(−θ4)·R36: its first column's x and y give θ6
    first = r36[..., :, 0]
    q6 = np.arctan2(-s4 * first[..., 0] + c4 * first[..., 1],
                    c5 * (c4 * first[..., 0] + s4 * first[..., 1]) + s5 * first[..., 2])
    q = np.stack([q1, q2, q3, q4, q5, q6], -1)
    q = np.mod(q + math.pi, 2 * math.pi) - math.pi
    return (q[0], valid[0]) if single else (q, valid)
