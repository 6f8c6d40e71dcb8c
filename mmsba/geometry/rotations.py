"""Rotation matrices and the named angle conventions of docs/conventions.md.

All angles are radians. Every matrix is an *active* rotation ``R_a_from_b`` that maps
coordinates in frame b to coordinates in frame a (x_a = R_a_from_b @ x_b).
Functions accept scalars or arrays of shape (N,) and return (3, 3) or (N, 3, 3).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

#: camera frame (x right, y down, z forward) from photo frame (x right, y up, z backward); self-inverse.
CAM_FROM_PHOTO = np.diag([1.0, -1.0, -1.0])
PHOTO_FROM_CAM = CAM_FROM_PHOTO
#: local ENU from local NED (self-inverse).
ENU_FROM_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
NED_FROM_ENU = ENU_FROM_NED


def _axis(angle, i: int, j: int) -> np.ndarray:
    a = np.asarray(angle, dtype=float)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    k = 3 - i - j
    R[..., k, k] = 1.0
    R[..., i, i] = c
    R[..., j, j] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    return R


def rot_x(a) -> np.ndarray:
    """Right-handed rotation by ``a`` rad about x."""
    return _axis(a, 1, 2)


def rot_y(a) -> np.ndarray:
    """Right-handed rotation by ``a`` rad about y."""
    return _axis(a, 2, 0)


def rot_z(a) -> np.ndarray:
    """Right-handed rotation by ``a`` rad about z."""
    return _axis(a, 0, 1)


def opk_to_matrix(omega, phi, kappa) -> np.ndarray:
    """Photogrammetric angles (rad) to ``R = Rx(omega) @ Ry(phi) @ Rz(kappa)``.

    With world-frame angles this is ``world_from_photo``; the photo frame is x right, y up,
    z backward (the camera frame with y and z negated).
    """
    return rot_x(omega) @ rot_y(phi) @ rot_z(kappa)


def matrix_to_opk(R) -> np.ndarray:
    """Inverse of :func:`opk_to_matrix`: returns (..., 3) = omega, phi, kappa in rad, phi in [-pi/2, pi/2]."""
    R = np.asarray(R, dtype=float)
    phi = np.arcsin(np.clip(R[..., 0, 2], -1.0, 1.0))
    omega = np.arctan2(-R[..., 1, 2], R[..., 2, 2])
    kappa = np.arctan2(-R[..., 0, 1], R[..., 0, 0])
    return np.stack([omega, phi, kappa], axis=-1)


def rpy_to_matrix(roll, pitch, heading) -> np.ndarray:
    """Roll, pitch, heading (rad) of an FRD body to ``ned_from_body = Rz(heading) @ Ry(pitch) @ Rx(roll)``."""
    return rot_z(heading) @ rot_y(pitch) @ rot_x(roll)


def matrix_to_rpy(R) -> np.ndarray:
    """Inverse of :func:`rpy_to_matrix`: (..., 3) = roll, pitch, heading in rad, heading in (-pi, pi]."""
    R = np.asarray(R, dtype=float)
    pitch = -np.arcsin(np.clip(R[..., 2, 0], -1.0, 1.0))
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    heading = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return np.stack([roll, pitch, heading], axis=-1)


def matrix_to_quat_xyzw(R) -> np.ndarray:
    """Rotation matrix (..., 3, 3) to unit quaternion [qx, qy, qz, qw] (COLMAP/Eigen order), qw >= 0.

    Shepperd's method in numpy: of the four ways to recover the quaternion the one with the largest divisor
    (trace or a diagonal element), so every rotation is as accurate as the others; ~50× faster than scipy's
    Rotation for one matrix (these conversions run per image)."""
    R = np.asarray(R, dtype=float)
    if R.shape == (3, 3):
        return _matrix_to_quat_one(R.tolist())
    m = R.reshape(-1, 3, 3)
    d0, d1, d2 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    choice = np.argmax(np.stack([d0 + d1 + d2, d0, d1, d2], axis=1), axis=1)
    q = np.empty((len(m), 4))
    a21, a12, a02, a20, a10, a01 = m[:, 2, 1], m[:, 1, 2], m[:, 0, 2], m[:, 2, 0], m[:, 1, 0], m[:, 0, 1]
    for c, (big, rest) in enumerate([
        (1.0 + d0 + d1 + d2, (a21 - a12, a02 - a20, a10 - a01)),  # w largest: (x, y, z)
        (1.0 + d0 - d1 - d2, (a21 - a12, a01 + a10, a02 + a20)),  # x largest: (w, y, z)
        (1.0 - d0 + d1 - d2, (a02 - a20, a01 + a10, a12 + a21)),  # y largest: (w, x, z)
        (1.0 - d0 - d1 + d2, (a10 - a01, a02 + a20, a12 + a21)),  # z largest: (w, x, y)
    ]):
        k = choice == c
        if not k.any():
            continue
        r = 2.0 * np.sqrt(np.maximum(big[k], 1e-300))  # 4 × the largest component
        big_q, o = 0.25 * r, [x[k] / r for x in rest]
        slots = {0: (3, 0, 1, 2), 1: (0, 3, 1, 2), 2: (1, 3, 0, 2), 3: (2, 3, 0, 1)}[c]
        q[k, slots[0]] = big_q
        q[k, slots[1]], q[k, slots[2]], q[k, slots[3]] = o
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q = np.where(q[:, 3:4] < 0, -q, q)
    return q.reshape(R.shape[:-2] + (4,))


def _matrix_to_quat_one(m: list) -> np.ndarray:
    """:func:`matrix_to_quat_xyzw` of one matrix (nested lists) in plain floats: the same branches."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = m
    cands = (a00 + a11 + a22, a00, a11, a22)
    c = cands.index(max(cands))
    if c == 0:
        r = 2.0 * math.sqrt(max(1.0 + a00 + a11 + a22, 1e-300))
        x, y, z, w = (a21 - a12) / r, (a02 - a20) / r, (a10 - a01) / r, 0.25 * r
    elif c == 1:
        r = 2.0 * math.sqrt(max(1.0 + a00 - a11 - a22, 1e-300))
        x, y, z, w = 0.25 * r, (a01 + a10) / r, (a02 + a20) / r, (a21 - a12) / r
    elif c == 2:
        r = 2.0 * math.sqrt(max(1.0 - a00 + a11 - a22, 1e-300))
        x, y, z, w = (a01 + a10) / r, 0.25 * r, (a12 + a21) / r, (a02 - a20) / r
    else:
        r = 2.0 * math.sqrt(max(1.0 - a00 - a11 + a22, 1e-300))
        x, y, z, w = (a02 + a20) / r, (a12 + a21) / r, 0.25 * r, (a10 - a01) / r
    n = math.sqrt(x * x + y * y + z * z + w * w) * (-1.0 if w < 0 else 1.0)
    return np.array([x / n, y / n, z / n, w / n])


def quat_xyzw_to_matrix(q) -> np.ndarray:
    """Unit quaternion [qx, qy, qz, qw] (..., 4) to rotation matrix (normalised first)."""
    q = np.asarray(q, dtype=float)
    x, y, z, w = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)
    R[..., 1, 0], R[..., 1, 1], R[..., 1, 2] = 2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)
    R[..., 2, 0], R[..., 2, 1], R[..., 2, 2] = 2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)
    return R


def exp_so3(rotvec) -> np.ndarray:
    """Rotation vector (rad, axis times angle) to matrix."""
    return Rotation.from_rotvec(np.asarray(rotvec, dtype=float)).as_matrix()


def log_so3(R) -> np.ndarray:
    """Matrix to rotation vector (rad)."""
    return Rotation.from_matrix(np.asarray(R, dtype=float)).as_rotvec()


def skew(v) -> np.ndarray:
    """Cross-product matrix: ``skew(a) @ b == np.cross(a, b)``."""
    v = np.asarray(v, dtype=float)
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def angle_between(R_a, R_b) -> np.ndarray:
    """Angle (rad) of the rotation ``R_a^T R_b``."""
    Rd = np.swapaxes(np.asarray(R_a), -1, -2) @ np.asarray(R_b)
    c = (np.trace(Rd, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))


def mean_rotation(Rs, weights=None) -> np.ndarray:
    """Chordal L2 mean on SO(3) of (N, 3, 3) matrices (scipy's quaternion mean)."""
    return Rotation.from_matrix(np.asarray(Rs)).mean(weights=weights).as_matrix()


def wrap_angle(a) -> np.ndarray:
    """Angle(s) (rad) wrapped to (-pi, pi]."""
    a = np.asarray(a, dtype=float)
    w = np.mod(a + np.pi, 2 * np.pi) - np.pi
    return np.where(w == -np.pi, np.pi, w)


def true_heading_from_wander(platform_heading, wander) -> np.ndarray:
    """Applanix SBET: true heading (rad, clockwise from north, of the FRD body) from the platform heading
    relative to the wander-azimuth frame and the wander angle, ``heading = platform_heading - wander``,
    wrapped to (-pi, pi]. (The wander frame's x axis lies at azimuth -wander; its x, y, z are north, west,
    up when wander = 0.)"""
    return wrap_angle(np.asarray(platform_heading, float) - np.asarray(wander, float))


def platform_heading_from_true(heading, wander) -> np.ndarray:
    """Inverse of :func:`true_heading_from_wander`: ``platform_heading = heading + wander``, wrapped."""
    return wrap_angle(np.asarray(heading, float) + np.asarray(wander, float))


def ned_velocity_from_wander(vx, vy, vz, wander) -> np.ndarray:
    """Applanix SBET velocity (wander frame x, y, z; north, west, up at wander = 0) to (..., 3) north, east,
    down (m/s): ``vN = vx cos a - vy sin a``, ``vE = -vx sin a - vy cos a``, ``vD = -vz``."""
    c, s = np.cos(wander), np.sin(wander)
    return np.stack([vx * c - vy * s, -vx * s - vy * c, -np.asarray(vz, float)], axis=-1)


#: angle units accepted at I/O, as radians per unit
ANGLE_UNITS = {"deg": np.pi / 180.0, "rad": 1.0, "arcmin": np.pi / 10800.0, "arcsec": np.pi / 648000.0}


#: |phi| above this (rad, 80°) is reported as near gimbal lock: omega and kappa turn about nearly the same
#: axis there, so their sigmas grow like 1 / cos(phi) while the rotation itself is just as well known.
GIMBAL_LOCK_WARN_RAD = np.radians(80.0)


def opk_rotvec_jacobian(opk, frame: str = "cam") -> np.ndarray:
    """Jacobian (..., 3, 3) of the small rotation about the moving frame's own axes per d(omega, phi, kappa).

    With ``R = Rx(omega) Ry(phi) Rz(kappa)`` (``a_from_photo``, docs/conventions.md) and its right
    perturbation ``R(opk + d) = R(opk) exp([J d]x)``: ``frame="photo"`` gives J about the photo axes,
    ``J = [Rz^T Ry^T e_x, Rz^T e_y, e_z]``; ``frame="cam"`` about the camera axes (x right, y down, z forward)
    of ``a_from_cam = R @ CAM_FROM_PHOTO``, ``J_cam = CAM_FROM_PHOTO @ J``. Well defined everywhere;
    its determinant is cos(phi), so the inverse (rotation vector → OPK) is singular at phi = ±90°.
    """
    opk = np.asarray(opk, dtype=float)
    ph, ka = opk[..., 1], opk[..., 2]
    Rzt = np.swapaxes(rot_z(ka), -1, -2)
    Ryt = np.swapaxes(rot_y(ph), -1, -2)
    J = np.empty(opk.shape[:-1] + (3, 3))
    J[..., :, 0] = (Rzt @ Ryt)[..., :, 0]
    J[..., :, 1] = Rzt[..., :, 1]
    J[..., :, 2] = np.array([0.0, 0.0, 1.0])
    if frame == "photo":
        return J
    if frame == "cam":
        return CAM_FROM_PHOTO @ J
    raise ValueError(f"frame must be 'cam' or 'photo', got {frame!r}")


def opk_cov_to_rotvec_cov(opk, cov_opk, frame: str = "cam") -> np.ndarray:
    """Covariance (..., 3, 3, rad²) of omega, phi, kappa → covariance of the small rotation about the
    frame's own axes (:func:`opk_rotvec_jacobian`), ``J C J^T``; no singularity."""
    J = opk_rotvec_jacobian(opk, frame)
    return J @ np.asarray(cov_opk, dtype=float) @ np.swapaxes(J, -1, -2)


def rotvec_cov_to_opk_cov(opk, cov_rotvec, frame: str = "cam") -> np.ndarray:
    """Inverse of :func:`opk_cov_to_rotvec_cov` (``J^-1 C J^-T``); grows like 1 / cos²(phi) and is
    undefined at phi = ±90° exactly (gimbal lock)."""
    Ji = np.linalg.inv(opk_rotvec_jacobian(opk, frame))
    return Ji @ np.asarray(cov_rotvec, dtype=float) @ np.swapaxes(Ji, -1, -2)


def near_gimbal_lock(opk, limit_rad: float = GIMBAL_LOCK_WARN_RAD) -> np.ndarray:
    """True where |phi| > ``limit_rad`` (default 80°): OPK sigmas of omega and kappa are not meaningful there."""
    return np.abs(np.asarray(opk, dtype=float)[..., 1]) > limit_rad
