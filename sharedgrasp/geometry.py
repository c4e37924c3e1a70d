"""Poses, rotations and quaternions: the one place the package's rigid-body geometry lives.

Conventions
-----------
- A pose is a 4x4 homogeneous transform ``T_a_b`` (shape (4, 4)) taking coordinates in frame
  ``b`` to frame ``a``; its rotation ``R_a_b = T_a_b[:3, :3]``, its position [m] ``T_a_b[:3, 3]``.
- A quaternion is (x, y, z, w), the pybullet and scipy order, of unit norm; ``q`` and ``-q`` are
  the same rotation (the double cover), :func:`quat_from_matrix` returns the one with w >= 0.
- A rotation vector [rad] is axis times angle, the logarithm of the rotation.

The small helpers here are written out in plain floats rather than through scipy: they are on the
per-tick paths (filter, mapping, logging), where one ``scipy.spatial.transform.Rotation`` call on
a single rotation costs about 100 us against a few microseconds here.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from sharedgrasp.errors import InputError

# A matrix is a rotation when ``R^T R`` is the identity within this (entry-wise) and det R > 0.
# Every rotation the package checks (a pose given by a caller, a calibration, a camera pose)
# is held to it.
ROTATION_TOL = 1e-6
# A quaternion whose norm is within this of 1 is renormalised (float32 round-off of a device
# driver is about 1e-7); anything further off is a corrupt pose.
QUAT_NORM_TOL = 1e-3
# Within this of pi [rad], a rotation's log takes its axis from the symmetric part of the matrix
# (at 1e-3 the skew-part formula was still 1.8e-9 off in the exp/log round trip, just outside it).
NEAR_PI_RAD = 1e-2
# The last row of a pose must be [0, 0, 0, 1] within this (it is built, never measured).
LAST_ROW_TOL = 1e-12


# -- checks ------------------------------------------------------------------------------------
def check_point(p: np.ndarray, name: str) -> np.ndarray:
    """``p`` as a float array if it is a finite position of shape (3,), else :class:`InputError`."""
    p = np.asarray(p, dtype=float)
    if p.shape != (3,) or not math.isfinite(p[0] + p[1] + p[2]):
        raise InputError(f"{name} must be a finite vector of shape (3,), got {p!r}")
    return p


def check_rotation(R: np.ndarray, name: str) -> np.ndarray:
    """``R`` as a float array if it is a rotation within :data:`ROTATION_TOL`, else :class:`InputError`."""
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise InputError(f"{name} must be a finite 3x3 rotation matrix, got shape {R.shape}")
    if np.abs(R.T @ R - np.eye(3)).max() > ROTATION_TOL or np.linalg.det(R) < 0:
        raise InputError(f"{name} is not a rotation (orthonormal within {ROTATION_TOL:g}, det +1)")
    return R


def check_pose(T: np.ndarray, name: str = "pose") -> np.ndarray:
    """``T`` as a float array if it is a finite homogeneous transform, else :class:`InputError`.

    Its rotation must pass :func:`check_rotation` and its last row be [0, 0, 0, 1].
    """
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4):
        raise InputError(f"{name} must be a 4x4 homogeneous matrix, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise InputError(f"{name} has non-finite entries (NaN or inf): {T.tolist()}")
    check_rotation(T[:3, :3], f"{name} rotation")
    if np.abs(T[3] - [0, 0, 0, 1]).max() > LAST_ROW_TOL:
        raise InputError(f"{name} last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    return T


def check_quat(q: np.ndarray, name: str) -> np.ndarray:
    """``q`` as a float array if it is a finite quaternion (x, y, z, w) of norm 1 within
    :data:`QUAT_NORM_TOL`, else :class:`InputError`. It is returned as given, not renormalised."""
    q = np.asarray(q, dtype=float)
    if q.shape != (4,):
        raise InputError(f"{name} must be a quaternion (x, y, z, w) of shape (4,), got {q!r}")
    x, y, z, w = q.tolist()
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if not math.isfinite(norm):
        raise InputError(f"{name} must be a finite quaternion (x, y, z, w), got {q!r}")
    if abs(norm - 1.0) > QUAT_NORM_TOL:
        raise InputError(f"{name} must be a unit quaternion, got norm {norm:.6g}")
    return q


# -- construction ------------------------------------------------------------------------------
def make_pose(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The pose with rotation ``R`` (3, 3) and position ``p`` (3,) [m]."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def pose_inverse(T_a_b: np.ndarray) -> np.ndarray:
    """``T_b_a``: the inverse of a rigid transform (transpose and back-rotated translation)."""
    R = T_a_b[:3, :3]
    return make_pose(R.T, -R.T @ T_a_b[:3, 3])


def rot_z(angle_rad: float) -> np.ndarray:
    """The rotation by ``angle_rad`` about z (3, 3)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def translate_along_approach(T_base_grasp: np.ndarray, offset_m: float) -> np.ndarray:
    """Shift a grasp pose along its own approach axis (grasp frame x); negative = back off."""
    T = T_base_grasp.copy()
    T[:3, 3] = T_base_grasp[:3, 3] + offset_m * T_base_grasp[:3, 0]
    return T


# -- re-orthonormalisation ---------------------------------------------------------------------
def nearest_rotation(R: np.ndarray) -> np.ndarray:
    """The rotation nearest a nearly orthonormal matrix (polar decomposition by SVD).

    A product of many rotations drifts off SO(3) by rounding; this brings it back.
    """
    U, _, Vt = np.linalg.svd(R)
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


def compose(*T: np.ndarray) -> np.ndarray:
    """The product ``T[0] @ T[1] @ ...`` of poses, its rotation re-orthonormalised.

    For poses composed again and again (a command built on the previous one), where the rounding
    of each product would otherwise add up.
    """
    out = T[0]
    for T_next in T[1:]:
        out = out @ T_next
    return make_pose(nearest_rotation(out[:3, :3]), out[:3, 3])


# -- quaternions (x, y, z, w) ------------------------------------------------------------------
def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of quaternions (x, y, z, w)."""
    ax, ay, az, aw = a.tolist()
    bx, by, bz, bw = b.tolist()
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def quat_conj(q: np.ndarray) -> np.ndarray:
    """The conjugate (the inverse of a unit quaternion)."""
    return np.array([-q[0], -q[1], -q[2], q[3]])


def quat_exp(rotvec: np.ndarray) -> np.ndarray:
    """Unit quaternion of a rotation vector [rad] (first-order below 1e-12 rad)."""
    x, y, z = rotvec.tolist()
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < 1e-12:
        return np.array([0.5 * x, 0.5 * y, 0.5 * z, 1.0])
    s = math.sin(0.5 * angle) / angle
    return np.array([s * x, s * y, s * z, math.cos(0.5 * angle)])


def quat_log(q: np.ndarray) -> np.ndarray:
    """Rotation vector [rad] (angle <= pi) of a unit quaternion of either sign."""
    x, y, z, w = q.tolist()
    if w < 0:
        x, y, z, w = -x, -y, -z, -w
    s = math.sqrt(x * x + y * y + z * z)
    k = 2.0 if s < 1e-12 else 2.0 * math.atan2(s, w) / s
    return np.array([k * x, k * y, k * z])


def quat_normalized(q: np.ndarray) -> np.ndarray:
    """``q`` scaled to unit norm."""
    x, y, z, w = q.tolist()
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    return np.array([x / norm, y / norm, z / norm, w / norm])


def matrix_from_quat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a unit quaternion (x, y, z, w) (not renormalised here)."""
    x, y, z, w = q.tolist()
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w), w >= 0, of a rotation matrix (Shepperd's method)."""
    m = R
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[3] >= 0 else -q


def pose_from_pos_quat(position: np.ndarray, quaternion_xyzw: np.ndarray) -> np.ndarray:
    """4x4 homogeneous transform from a position [m] and a quaternion (x, y, z, w).

    The quaternion is renormalised (pybullet's are single precision); one array is built from
    Python floats, as this is called per object and link every tick.
    """
    x, y, z, w = quaternion_xyzw
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    px, py, pz = (float(v) for v in position)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w), px],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w), py],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y), pz],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def pos_quat_from_pose(T: np.ndarray) -> tuple[list[float], list[float]]:
    """Position [m] and quaternion (x, y, z, w) of a pose, as pybullet takes them.

    The rotation must pass :func:`check_rotation`; scipy's conversion returns the quaternion of
    the nearest rotation, so the last bits of rounding do not reach the simulator.
    """
    from scipy.spatial.transform import Rotation

    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InputError(f"pose must be a finite 4x4 matrix, got shape {T.shape}")
    R = check_rotation(T[:3, :3], "pose rotation")
    return T[:3, 3].tolist(), Rotation.from_matrix(R).as_quat().tolist()


# -- rotation vectors (the exp and log maps of SO(3)) ------------------------------------------
def rotvec_matrix(rotvec: np.ndarray) -> np.ndarray:
    """``exp(rotvec)``: the rotation matrix of a rotation vector [rad]."""
    return matrix_from_quat(quat_exp(rotvec))


def matrix_rotvec(R: np.ndarray) -> np.ndarray:
    """``log(R)``: the rotation vector [rad] of a rotation matrix (angle in [0, pi]).

    The angle comes from the trace and the axis from the skew part, except within
    :data:`NEAR_PI_RAD` of pi: there the skew part is small and the trace's rounding makes
    ``angle / sin(angle)`` wrong by up to 1e-4 (relative), so the axis comes from the symmetric
    part and the angle from ``atan2(sin, cos)``, both accurate to rounding.
    """
    cos = min(max((np.trace(R) - 1.0) / 2.0, -1.0), 1.0)
    angle = math.acos(cos)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])  # 2 sin(angle) axis
    if angle < 1e-9:
        return 0.5 * w
    if angle > math.pi - NEAR_PI_RAD:
        # (R + R^T) / 2 - cos I = (1 - cos) axis axis^T: its largest column is the axis, up to sign.
        B = 0.5 * (R + R.T) - cos * np.eye(3)
        k = int(np.argmax(np.diag(B)))
        axis = B[:, k] / math.sqrt(B[k, k] * (1.0 - cos))
        if axis @ w < 0:
            axis = -axis
        return math.atan2(0.5 * float(np.linalg.norm(w)), cos) * axis
    return angle / (2.0 * math.sin(angle)) * w


# -- distances and interpolation ---------------------------------------------------------------
def rotation_angle(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Geodesic angle between two rotations [rad]."""
    cos = (np.trace(R_a.T @ R_b) - 1.0) / 2.0
    return float(np.arccos(np.clip(cos, -1.0, 1.0)))


def poses_within(T_a: np.ndarray, T_b: np.ndarray, tol_m: float, tol_rad: float) -> bool:
    """Whether two poses agree within ``tol_m`` [m] in position and ``tol_rad`` [rad] in rotation."""
    return bool(
        np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]) <= tol_m
        and rotation_angle(T_a[:3, :3], T_b[:3, :3]) <= tol_rad
    )


def slerp_rotation(R_a: np.ndarray, R_b: np.ndarray, s: float) -> np.ndarray:
    """Spherical linear interpolation from ``R_a`` (s = 0) to ``R_b`` (s = 1).

    The geodesic ``R_a exp(s log(R_a^T R_b))`` (Shoemake's SLERP written on SO(3)), with
    Pinocchio's exp/log maps: a few microseconds, against about 4 ms for scipy's ``Slerp`` on one
    pair (it is called once per tick of every automatic segment and of the blend, eq. 13).
    """
    s = float(np.clip(s, 0.0, 1.0))
    if s == 0.0:
        return R_a.copy()
    if s == 1.0:
        return R_b.copy()
    return R_a @ pin.exp3(s * pin.log3(R_a.T @ R_b))


def slerp_rotation_nearest(R_a: np.ndarray, R_b: np.ndarray, s: float, R_near: np.ndarray) -> np.ndarray:
    """``slerp_rotation(R_a, R_b, s)``, or the same interpolation the other way round (the
    rotation from ``R_a`` to ``R_b`` by ``2 pi - theta`` about the opposite axis) when that lands
    nearer ``R_near``.

    The geodesic's direction flips when ``R_a`` turns through the rotation opposite ``R_b``
    (theta passing pi), so a blend recomputed each tick from a turning ``R_a`` jumps there by up
    to ``2 pi s``; given the previous tick's result as ``R_near`` it stays on the side it was on
    and moves continuously (and keeps to it while ``R_a`` turns on, until the short way is the
    nearer again). Wherever the short way is the nearer, the result is ``slerp_rotation``'s, to
    the bit.
    """
    s = float(np.clip(s, 0.0, 1.0))
    if s == 0.0 or s == 1.0:
        return slerp_rotation(R_a, R_b, s)
    omega = pin.log3(R_a.T @ R_b)
    R_short = R_a @ pin.exp3(s * omega)  # slerp_rotation's arithmetic, the log computed once
    theta = float(np.linalg.norm(omega))
    if theta < 1e-9:  # the same rotation: no way round
        return R_short
    R_long = R_a @ pin.exp3(s * omega * (1.0 - 2.0 * math.pi / theta))
    return R_long if rotation_angle(R_long, R_near) < rotation_angle(R_short, R_near) else R_short


def interpolate_pose(T_a: np.ndarray, T_b: np.ndarray, s: float) -> np.ndarray:
    """Pose on the straight line / geodesic from ``T_a`` to ``T_b`` at fraction ``s``."""
    p = (1.0 - s) * T_a[:3, 3] + s * T_b[:3, 3]
    return make_pose(slerp_rotation(T_a[:3, :3], T_b[:3, :3], s), p)
